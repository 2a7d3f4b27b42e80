//! What a camera move carries over from the view before it.
//!
//! Under resting lights, most of what a frame computes at a pixel's first diffuse surface
//! depends on that surface point and not on the camera: which punctual lights it sees, the
//! area lights' unshadowed irradiance, the indirect irradiance (cache and caustic map), and
//! the area lights' shadow samples. A camera move finds, for each new pixel, the pixel of
//! the previous view that saw the same surface ([`matches`]: reprojection, then the same
//! material, normal and position tests as the shadow filter), and takes over
//! - the shadow samples ([`crate::shadow::reproject`]);
//! - the irradiances ([`Shading`]), where the point they were computed at lies within
//!   [`CARRY_FOOTPRINTS`] pixel extents of the new pixel's point, on its tangent plane, and
//!   the two pixels' normals agree to [`CARRY_MIN_NORMAL_COSINE`] — the error is the
//!   irradiance's change over less than the pixel's own extent, and the bound is on the
//!   distance to where the value was *computed*, so values carried frame after frame never
//!   drift;
//! - the punctual lights' visibility mask, where the previous pixel and its 8 neighbours
//!   all had the same mask (a shadow edge is never carried: it is traced again, so edges
//!   stay where the rays put them).
//!
//! Everything else is computed as in any frame; reflectances (textures) are always the new
//! pixel's own. A carried indirect irradiance is the cache's as it was when computed: cache
//! points gathered at holes since (elsewhere in the view) are not in it, so a moving camera's
//! frame can differ from one computed afresh by what such a point would add to the
//! interpolation there (`tests/tests/frames.rs` bounds the difference).
//! Carried pixels use no cache point, so they are not in the frame's
//! [`crate::FrameStats::cache_points_used`].

use crate::direct::{UNKNOWN_VISIBILITY, Visibility};
use crate::gbuffer::GBuffer;
use crate::shadow::Guide;
use glam::Vec3;
use rayon::prelude::*;

/// No pixel of the previous view saw the new pixel's surface.
pub const NO_MATCH: u32 = u32::MAX;

/// How far (in pixel extents along the surface at the new pixel: its footprint over the
/// view's cosine) the point a value was computed at may lie from the point it is carried
/// to.
pub const CARRY_FOOTPRINTS: f32 = 1.5;

/// The least cosine between the shading normals of the pixel a value is carried from and
/// the pixel it is carried to (irradiance turns with the normal).
pub const CARRY_MIN_NORMAL_COSINE: f32 = 0.995;

/// The view's cosine below which a pixel's extent along the surface is taken as
/// footprint / this (grazing views).
const MIN_VIEW_COSINE: f32 = 0.5;

/// Per pixel of a view: the view-independent light computed at (or carried to) its surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    /// Where `area` and `indirect` were computed, m (NaN: nothing to carry).
    pub origin: Vec3,
    /// Unshadowed irradiance from the area lights, W/m².
    pub area: Vec3,
    /// Indirect irradiance (cache interpolation and caustic map), W/m².
    pub indirect: Vec3,
    /// The punctual lights the surface sees ([`UNKNOWN_VISIBILITY`]: not known).
    pub visibility: Visibility,
}

impl Shading {
    pub const NONE: Shading =
        Shading { origin: Vec3::NAN, area: Vec3::ZERO, indirect: Vec3::ZERO, visibility: UNKNOWN_VISIBILITY };

    /// Whether `area` and `indirect` hold values.
    pub fn has_irradiance(&self) -> bool {
        !self.origin.x.is_nan()
    }

    /// The indirect irradiance, if known (a carried one is NaN when the photon map or the
    /// lights changed since it was computed).
    pub fn known_indirect(&self) -> Option<Vec3> {
        (self.has_irradiance() && !self.indirect.x.is_nan()).then_some(self.indirect)
    }
}

/// Where the previous view's camera sees a point: [`geometry::Camera::project`] with the
/// camera's basis and scale worked out once.
struct Reprojection<'a> {
    previous: &'a GBuffer,
    previous_guides: &'a [Guide],
    right: Vec3,
    /// Half the image per unit of x/z and y/z.
    scale: (f32, f32),
}

impl<'a> Reprojection<'a> {
    fn new(previous: &'a GBuffer, previous_guides: &'a [Guide]) -> Reprojection<'a> {
        let camera = &previous.camera;
        let (w, h) = (previous.width as f32, previous.height as f32);
        let tan_half = (0.5 * camera.yfov).tan();
        Reprojection {
            previous,
            previous_guides,
            right: camera.right(),
            scale: (0.5 / (tan_half * w / h), 0.5 / tan_half),
        }
    }

    /// The pixel of the previous view that saw the surface of the new pixel whose guide is
    /// `g` (which holds the pixel's point: the passes read the guides, a third of a G-buffer
    /// pixel's bytes), or [`NO_MATCH`].
    #[inline]
    fn find(&self, g: &Guide) -> u32 {
        if !g.has_surface() {
            return NO_MATCH;
        }
        let (w, h) = (self.previous.width as usize, self.previous.height as usize);
        let camera = &self.previous.camera;
        let d = g.position - camera.eye;
        let z = d.dot(camera.forward);
        if z.is_nan() || z <= 0.0 {
            return NO_MATCH;
        }
        let (u, v) = (0.5 + self.scale.0 * d.dot(self.right) / z, 0.5 - self.scale.1 * d.dot(camera.up) / z);
        let (x, y) = ((u * w as f32).floor(), (v * h as f32).floor());
        if !(x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h) {
            return NO_MATCH;
        }
        let j = y as usize * w + x as usize;
        let old = &self.previous_guides[j];
        // The same surface: within a footprint of the old pixel's plane (the pixel
        // containing the projection is next to the point along the surface).
        let same = old.has_surface()
            && old.material == g.material
            && old.normal.dot(g.normal) > 0.95
            && (g.position - old.position).dot(old.normal).abs() * old.inv_footprint <= 1.0;
        if same { j as u32 } else { NO_MATCH }
    }
}

/// For each pixel of the current view (its guides, [`crate::shadow::guides`]), the pixel of
/// `previous` that saw the same surface point — the pixel it projects into in the previous
/// camera, with the same material, normal within ~18° and within a pixel footprint of that
/// pixel's tangent plane — or [`NO_MATCH`].
pub fn matches(previous: &GBuffer, previous_guides: &[Guide], current_guides: &[Guide]) -> Vec<u32> {
    let reprojection = Reprojection::new(previous, previous_guides);
    current_guides.par_iter().map(|g| reprojection.find(g)).collect()
}

/// What a new view can take over from the previous one.
pub struct PreviousView<'a> {
    pub gbuffer: &'a GBuffer,
    pub guides: &'a [Guide],
    pub shading: &'a [Shading],
    /// The photon map the previous view was lit by is still the one.
    pub indirect_valid: bool,
    /// The punctual lights are still the previous view's.
    pub visibility_valid: bool,
}

impl PreviousView<'_> {
    /// What the new pixel whose guide is `g` (seen from `eye`) takes over from the previous
    /// pixel `j` ([`matches`]): see [`carried`].
    #[inline]
    fn carry(&self, j: u32, g: &Guide, eye: Vec3) -> Shading {
        if j == NO_MATCH || !g.has_surface() {
            return Shading::NONE;
        }
        let (width, shading) = (self.gbuffer.width as usize, self.shading);
        let height = shading.len() / width.max(1);
        let old = shading[j as usize];
        let mut carried = Shading::NONE;
        // A pixel's extent along the surface: the footprint over the view's cosine.
        let to_eye = (eye - g.position).normalize_or_zero();
        let inv_extent = g.inv_footprint * g.normal.dot(to_eye).abs().max(MIN_VIEW_COSINE);
        let d = old.origin - g.position;
        let near = d.length() * inv_extent <= CARRY_FOOTPRINTS
            && d.dot(g.normal).abs() * g.inv_footprint <= 0.5
            && self.guides[j as usize].normal.dot(g.normal) >= CARRY_MIN_NORMAL_COSINE;
        if old.has_irradiance() && near {
            carried.origin = old.origin;
            carried.area = old.area;
            carried.indirect = if self.indirect_valid { old.indirect } else { Vec3::NAN };
        }
        let (x, y) = (j as usize % width, j as usize / width);
        let uniform = self.visibility_valid
            && old.visibility != UNKNOWN_VISIBILITY
            && x > 0
            && y > 0
            && x + 1 < width
            && y + 1 < height
            && (y - 1..=y + 1)
                .all(|yy| (x - 1..=x + 1).all(|xx| shading[yy * width + xx].visibility == old.visibility));
        if uniform {
            carried.visibility = old.visibility;
        }
        carried
    }
}

/// What each pixel of `current` takes over from the pixel of `previous` that `matches`
/// names: its irradiances where they were computed within [`CARRY_FOOTPRINTS`] of the
/// pixel's point (the indirect one only while valid), its visibility where the previous
/// pixel's 3×3 neighbourhood agreed (while valid). A pixel that takes nothing gets
/// [`Shading::NONE`].
pub fn carried(previous: &PreviousView, matches: &[u32], current: &GBuffer, current_guides: &[Guide]) -> Vec<Shading> {
    debug_assert_eq!(current.pixels.len(), current_guides.len());
    let eye = current.camera.eye;
    matches.par_iter().zip(current_guides).map(|(&j, g)| previous.carry(j, g, eye)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shadow::guides;

    /// The same view matches every pixel with a surface to itself; a view of the other side
    /// of the scene matches almost none.
    #[test]
    fn matches_find_what_both_views_see() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let bvh = geometry::Bvh::build(&scene);
        let camera = scene.cameras[0].clone();
        let gbuffer = GBuffer::build(&scene, &bvh, &camera, 64, 64, 8);
        let g = guides(&scene, &gbuffer);
        let same = matches(&gbuffer, &g, &g);
        let seen = gbuffer.pixels.iter().filter(|p| p.surface.is_some()).count();
        let matched = same.iter().enumerate().filter(|&(i, &j)| j as usize == i).count();
        assert!(matched as f64 > 0.99 * seen as f64, "{matched} of {seen} matched");
        assert!(same.iter().zip(&gbuffer.pixels).all(|(&j, p)| p.surface.is_some() || j == NO_MATCH));

        let behind = geometry::Camera::look_at(
            "behind",
            Vec3::new(0.28, 0.27, 1.2),
            Vec3::new(0.28, 0.27, 0.0),
            Vec3::Y,
            camera.yfov,
        )
        .unwrap();
        let other = GBuffer::build(&scene, &bvh, &behind, 64, 64, 8);
        let m = matches(&gbuffer, &g, &guides(&scene, &other));
        let kept = m.iter().filter(|&&j| j != NO_MATCH).count();
        assert!(kept * 20 < seen, "{kept} pixels matched in an unrelated view");
    }

    /// Irradiance is carried only within the footprint bound of where it was computed;
    /// visibility only from a uniform neighbourhood.
    #[test]
    fn carrying_respects_the_origin_bound_and_shadow_edges() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let bvh = geometry::Bvh::build(&scene);
        let camera = scene.cameras[0].clone();
        let (w, h) = (64, 64);
        let gbuffer = GBuffer::build(&scene, &bvh, &camera, w, h, 8);
        let g = guides(&scene, &gbuffer);
        let shading: Vec<Shading> = gbuffer
            .pixels
            .iter()
            .enumerate()
            .map(|(i, p)| match p.surface {
                // Left half sees light 0, right half does not; pixel 0's value was computed
                // far away.
                Some(s) => Shading {
                    origin: if i % w as usize == 20 { s.position + Vec3::splat(0.1) } else { s.position },
                    area: Vec3::splat(i as f32),
                    indirect: Vec3::splat(2.0 * i as f32),
                    visibility: u32::from(i % (w as usize) < w as usize / 2),
                },
                None => Shading::NONE,
            })
            .collect();
        let m = matches(&gbuffer, &g, &g);
        let previous = |indirect_valid, visibility_valid| PreviousView {
            gbuffer: &gbuffer,
            guides: &g,
            shading: &shading,
            indirect_valid,
            visibility_valid,
        };
        let c = carried(&previous(true, true), &m, &gbuffer, &g);
        for (i, (c, s)) in c.iter().zip(&shading).enumerate() {
            let (x, y) = (i % w as usize, i / w as usize);
            if m[i] as usize != i {
                continue;
            }
            if x == 20 {
                assert!(!c.has_irradiance(), "carried from 0.17 m away");
            } else {
                assert_eq!((c.origin, c.area, c.indirect), (s.origin, s.area, s.indirect));
            }
            let interior = x > 0 && y > 0 && x + 1 < w as usize && y + 1 < h as usize;
            let neighbours_agree = interior
                && (y - 1..=y + 1)
                    .all(|yy| (x - 1..=x + 1).all(|xx| shading[yy * w as usize + xx].visibility == s.visibility));
            assert_eq!(c.visibility == s.visibility, neighbours_agree, "pixel {x},{y}");
            if x == w as usize / 2 || x + 1 == w as usize / 2 {
                assert_eq!(c.visibility, UNKNOWN_VISIBILITY, "the shadow edge is traced again");
            }
        }
        // Without a valid photon map the indirect part is not carried; with other lights, no
        // visibility.
        let c = carried(&previous(false, false), &m, &gbuffer, &g);
        assert!(c.iter().filter(|c| c.has_irradiance()).all(|c| c.known_indirect().is_none()));
        assert!(c.iter().all(|c| c.visibility == UNKNOWN_VISIBILITY));
    }
}
