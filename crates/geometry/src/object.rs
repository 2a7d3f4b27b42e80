//! Objects: the parts of a scene that move as one (a glTF mesh node), and their poses.
//!
//! An object owns a contiguous run of the scene's triangles and vertices, stored in its own
//! space; its [`Pose`] (a rigid transform with uniform scale) places them in the world. The
//! scene keeps the world-space arrays of the current poses as well (every ray query and
//! shading point reads world space), and recomputes an object's part of them when its pose
//! changes: world = pose(object space), always from the object-space values, so a pose set
//! back gives back the same bits.

use crate::scene::Bounds;
use glam::{Quat, Vec3};
use std::ops::Range;

/// A rigid placement with uniform scale: `world = translation + rotation · (scale · p)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// m.
    pub translation: Vec3,
    /// Unit quaternion.
    pub rotation: Quat,
    /// Uniform scale factor, > 0.
    pub scale: f32,
}

/// Why a pose was refused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error("a pose needs a finite translation, a finite non-zero rotation and a scale in [1e-6, 1e6] (got {0:?})")]
pub struct BadPose(pub Pose);

impl Pose {
    pub const IDENTITY: Pose = Pose { translation: Vec3::ZERO, rotation: Quat::IDENTITY, scale: 1.0 };

    /// A validated pose; the rotation is normalised.
    pub fn new(translation: Vec3, rotation: Quat, scale: f32) -> Result<Pose, BadPose> {
        let raw = Pose { translation, rotation, scale };
        let length = rotation.length();
        if !rotation.is_finite() || length <= 1e-6 {
            return Err(BadPose(raw));
        }
        let rotation = if rotation.is_normalized() { rotation } else { rotation.normalize() };
        if !translation.is_finite() || !(1e-6..=1e6).contains(&scale) {
            return Err(BadPose(raw));
        }
        Ok(Pose { translation, rotation, scale })
    }

    /// A translation.
    pub fn from_translation(translation: Vec3) -> Pose {
        Pose { translation, ..Pose::IDENTITY }
    }

    pub fn is_identity(&self) -> bool {
        *self == Pose::IDENTITY
    }

    /// Whether [`Pose::new`] would accept it unchanged (up to the rotation's normalisation).
    pub fn is_valid(&self) -> bool {
        Pose::new(self.translation, self.rotation, self.scale).is_ok() && self.rotation.is_normalized()
    }

    /// Object space → world, m. The identity returns `p` itself (not `p + 0`, which would
    /// turn −0 into +0), so an object at the identity pose is bit for bit as given.
    #[inline]
    pub fn transform_point(&self, p: Vec3) -> Vec3 {
        if self.is_identity() { p } else { self.translation + self.rotation * (self.scale * p) }
    }

    /// A direction (a normal, with uniform scale) from object space to the world, unit if
    /// `n` is.
    #[inline]
    pub fn transform_normal(&self, n: Vec3) -> Vec3 {
        if self.rotation == Quat::IDENTITY { n } else { (self.rotation * n).normalize_or_zero() }
    }

    /// World → object space.
    #[inline]
    pub fn inverse_transform_point(&self, p: Vec3) -> Vec3 {
        if self.is_identity() { p } else { self.rotation.inverse() * (p - self.translation) / self.scale }
    }

    /// A world direction in object space, scaled by 1/scale: a ray `o + t·d` in the world is
    /// `o' + t·d'` in object space with the same `t`.
    #[inline]
    pub fn inverse_transform_vector(&self, d: Vec3) -> Vec3 {
        if self.is_identity() { d } else { self.rotation.inverse() * d / self.scale }
    }

    /// The pose that undoes this one.
    pub fn inverse(&self) -> Pose {
        let rotation = self.rotation.inverse();
        Pose { translation: -(rotation * self.translation) / self.scale, rotation, scale: 1.0 / self.scale }
    }

    /// `self` after `first`: the pose that applies `first`, then `self`.
    pub fn after(&self, first: &Pose) -> Pose {
        Pose {
            translation: self.transform_point(first.translation),
            rotation: (self.rotation * first.rotation).normalize(),
            scale: self.scale * first.scale,
        }
    }

    /// The world box of an object-space box under this pose (the box of its eight corners).
    pub fn transform_bounds(&self, b: &Bounds) -> Bounds {
        if b.is_empty() || self.is_identity() {
            return *b;
        }
        Bounds::from_points((0..8).map(|i| {
            let corner = Vec3::new(
                if i & 1 == 0 { b.min.x } else { b.max.x },
                if i & 2 == 0 { b.min.y } else { b.max.y },
                if i & 4 == 0 { b.min.z } else { b.max.z },
            );
            self.transform_point(corner)
        }))
    }
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

/// One object of a scene as an importer or builder hands it over: its triangles (a range of
/// the parts' triangles, objects in order and together covering all of them) in object space,
/// and the pose that places them.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectPart {
    pub name: String,
    pub triangles: Range<u32>,
    pub pose: Pose,
}

/// An object of a validated scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    pub name: String,
    /// Its triangles in the scene's arrays.
    pub triangles: Range<u32>,
    /// The vertices its triangles use (no other object's triangle uses them).
    pub vertices: Range<u32>,
    /// The pose the scene was made with (the file's): part of the scene's fingerprint.
    pub rest: Pose,
    /// The current pose.
    pub pose: Pose,
    /// World box of its triangles at the current pose.
    pub bounds: Bounds,
    /// Object-space box of its triangles.
    pub local_bounds: Bounds,
    /// Whether any of its triangles emits (it is, or carries, an area light).
    pub emissive: bool,
    /// Surface area of its triangles at the current pose, m².
    pub area: f64,
}

impl Object {
    /// Its size: the diagonal of its object-space box times its scale, m. Unlike the world
    /// box's diagonal it does not change when the object turns.
    pub fn size(&self) -> f32 {
        self.local_bounds.extent() * self.pose.scale
    }

    /// Whether it is at its rest pose: its world space is then its rest space, bit for bit.
    pub fn at_rest(&self) -> bool {
        self.pose == self.rest
    }

    /// World → its **rest space** (the world as it was at its rest pose), `None` at rest. A
    /// moved object's triangles are tested against rays carried into its rest space, and a
    /// cache keeps its points' gather sites there, so what an object's own surface does to
    /// the rays leaving it does not change when it moves ([`crate::Bvh`]).
    pub fn to_rest(&self) -> Option<Pose> {
        (!self.at_rest()).then(|| self.rest.after(&self.pose.inverse()))
    }

    /// Its rest space → world, `None` at rest.
    pub fn from_rest(&self) -> Option<Pose> {
        (!self.at_rest()).then(|| self.pose.after(&self.rest.inverse()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trips_and_composes() {
        let pose = Pose::new(Vec3::new(1.0, -2.0, 0.5), Quat::from_rotation_y(0.7), 1.5).unwrap();
        let p = Vec3::new(0.3, 0.2, -0.9);
        let back = pose.inverse_transform_point(pose.transform_point(p));
        assert!((back - p).length() < 1e-6, "{back}");
        let second = Pose::new(Vec3::X, Quat::from_rotation_x(-0.4), 0.5).unwrap();
        let both = second.after(&pose);
        assert!((both.transform_point(p) - second.transform_point(pose.transform_point(p))).length() < 1e-5);
        // The same t along a ray in both spaces.
        let (o, d, t) = (Vec3::new(2.0, 1.0, 0.0), Vec3::new(0.0, 0.6, 0.8), 1.7);
        let local = pose.inverse_transform_point(o) + t * pose.inverse_transform_vector(d);
        assert!((pose.transform_point(local) - (o + t * d)).length() < 1e-5);
    }

    #[test]
    fn identity_keeps_bits_and_bad_poses_are_refused() {
        let p = Vec3::new(-0.0, 1e-30, 3.0);
        assert_eq!(Pose::IDENTITY.transform_point(p).to_array().map(f32::to_bits), p.to_array().map(f32::to_bits));
        assert!(Pose::new(Vec3::NAN, Quat::IDENTITY, 1.0).is_err());
        assert!(Pose::new(Vec3::ZERO, Quat::from_xyzw(0.0, 0.0, 0.0, 0.0), 1.0).is_err());
        assert!(Pose::new(Vec3::ZERO, Quat::IDENTITY, 0.0).is_err());
        assert!(Pose::new(Vec3::ZERO, Quat::IDENTITY, f32::INFINITY).is_err());
        let r = Pose::new(Vec3::ZERO, Quat::from_xyzw(0.0, 2.0, 0.0, 0.0), 1.0).unwrap();
        assert!(r.rotation.is_normalized());
    }

    #[test]
    fn bounds_contain_the_transformed_box() {
        let b = Bounds { min: Vec3::new(-1.0, 0.0, -0.5), max: Vec3::new(1.0, 2.0, 0.5) };
        let pose = Pose::new(Vec3::new(3.0, 0.0, 0.0), Quat::from_rotation_z(0.9), 2.0).unwrap();
        let w = pose.transform_bounds(&b);
        for i in 0..100 {
            let f = Vec3::new((i % 5) as f32 / 4.0, (i / 5 % 5) as f32 / 4.0, (i / 25) as f32 / 3.0);
            let p = pose.transform_point(b.min + f * (b.max - b.min));
            assert!(p.cmpge(w.min - 1e-5).all() && p.cmple(w.max + 1e-5).all());
        }
    }
}
