//! Shadow rays towards a point or spot light without the BVH: a cube of texel lists around
//! the light, each listing every triangle whose projection from the light touches the texel
//! (conservatively: the triangle's bounding rectangle on the face, grown by a texel),
//! sorted by a lower bound of its distance from the light.
//!
//! A shadow ray towards the light lies on a line through the light (within the ray-origin
//! offset δ), so every triangle it can cross is in the list of the texel its origin projects
//! to — except within a distance of order δ·resolution of the light, where the offset turns
//! the direction by more than the texel margin: triangles that near are tested for every ray. [`LightGrid::occluded`]
//! runs the same watertight ray/triangle test as [`Bvh::occluded`](crate::bvh::Bvh::occluded)
//! on that list (stopping at the first triangle farther than the ray's origin), so it gives
//! the same answer; it is faster because the list is short and built once per light
//! position, so camera moves reuse it.

use crate::bvh::{Ray, WatertightRay};
use crate::scene::Scene;
use glam::{Vec3, Vec3A};
use rayon::prelude::*;

/// Texels by which a triangle's rectangle is grown.
const MARGIN: f32 = 0.25;

/// A candidate occluder in a texel's list.
#[derive(Clone, Copy, Debug)]
struct Entry {
    /// Distance from the light to the triangle's plane: no point of it is nearer, m.
    min_distance: f32,
    triangle: u32,
}

/// The texel rectangles (face, [u0, u1, v0, v1], inclusive) a triangle touches: at most one
/// per face.
#[derive(Clone, Copy, Default)]
struct Rects {
    list: [(usize, [usize; 4]); 6],
    n: usize,
}

impl Rects {
    fn iter(&self) -> impl Iterator<Item = &(usize, [usize; 4])> {
        self.list[..self.n].iter()
    }
}

/// The texel lists of one light position.
pub struct LightGrid {
    light: Vec3,
    resolution: u32,
    /// CSR: texel t's entries are `entries[offsets[t]..offsets[t + 1]]`, texel
    /// t = (face · resolution + row) · resolution + column.
    offsets: Vec<u32>,
    entries: Vec<Entry>,
    /// Triangles near enough to the light to be missed by the texel lists: tested always.
    near: Vec<u32>,
    /// The scene's triangles, by scene id.
    vertices: Vec<[Vec3A; 3]>,
}

/// The cube face of direction `d` (from the light) and its coordinates on the face in
/// [−1, 1]²: face = 2·axis + (component < 0), coordinates along the next two axes.
#[inline]
fn face_coordinates(d: Vec3) -> (usize, f32, f32) {
    let a = d.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    let major = d[axis];
    let face = 2 * axis + (major < 0.0) as usize;
    let inv = 1.0 / major.abs();
    (face, d[(axis + 1) % 3] * inv, d[(axis + 2) % 3] * inv)
}

impl LightGrid {
    /// The grid of a light at `light`, `resolution`² texels per cube face.
    pub fn build(scene: &Scene, light: Vec3, resolution: u32) -> LightGrid {
        let res = resolution.max(1) as usize;
        let vertices: Vec<[Vec3A; 3]> =
            (0..scene.n_triangles() as u32).map(|t| scene.vertices(t).map(Vec3A::from)).collect();
        let near = scene.bounds().extent() * 1e-7;
        // Per triangle: the texel rectangles it touches on each face, and its distance bound.
        let rects: Vec<(f32, Rects)> = vertices
            .par_iter()
            .map(|v| {
                let v = v.map(|p| Vec3::from(p) - light);
                // Lower bounds of the distance from the light: to the plane, to the box.
                let normal = (v[1] - v[0]).cross(v[2] - v[0]);
                let to_plane = normal.try_normalize().map_or(0.0, |n| n.dot(v[0]).abs());
                let (lo, hi) = (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]));
                let to_box = (lo.max(Vec3::ZERO) + (-hi).max(Vec3::ZERO)).length();
                let min_distance = to_plane.max(to_box);
                let mut faces = Rects::default();
                for face in 0..6 {
                    let (axis, sign) = (face / 2, if face % 2 == 0 { 1.0 } else { -1.0 });
                    let depth = |p: Vec3| sign * p[axis];
                    // The triangle's part in front of this face's plane (depth ≥ near).
                    let (mut poly, mut n) = ([Vec3::ZERO; 4], 0);
                    for i in 0..3 {
                        let (p, q) = (v[i], v[(i + 1) % 3]);
                        let (dp, dq) = (depth(p), depth(q));
                        if dp >= near {
                            poly[n] = p;
                            n += 1;
                        }
                        if (dp >= near) != (dq >= near) {
                            poly[n] = p + (q - p) * ((near - dp) / (dq - dp));
                            n += 1;
                        }
                    }
                    if n == 0 {
                        continue;
                    }
                    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
                    for p in &poly[..n] {
                        let z = depth(*p).max(near);
                        let uv = [p[(axis + 1) % 3] / z, p[(axis + 2) % 3] / z];
                        for k in 0..2 {
                            lo[k] = lo[k].min(uv[k]);
                            hi[k] = hi[k].max(uv[k]);
                        }
                    }
                    if lo[0] > 1.0 || lo[1] > 1.0 || hi[0] < -1.0 || hi[1] < -1.0 {
                        continue;
                    }
                    // Texel range of the rectangle grown by MARGIN texels (rounding at texel
                    // and face edges, and the turn of a ray passing the light off-centre).
                    let texel = |x: f32| {
                        ((((x + 1.0) * 0.5 * res as f32).floor()) as isize).clamp(0, res as isize - 1) as usize
                    };
                    let m = 2.0 * MARGIN / res as f32;
                    let (u0, v0, u1, v1) = (texel(lo[0] - m), texel(lo[1] - m), texel(hi[0] + m), texel(hi[1] + m));
                    faces.list[faces.n] = (face, [u0, u1, v0, v1]);
                    faces.n += 1;
                }
                (min_distance, faces)
            })
            .collect();
        // How far a shadow ray's line may pass from the light: the origin offset of
        // `Bvh::offset_origin` (2^-18 of the coordinates plus 2^-18 of the extent) plus the
        // rounding of its direction. Points of the ray nearer than `near_radius` to the light
        // may project outside the origin's texel grown by the margin (an angle of at least
        // 2·MARGIN/(3·resolution) rad: a texel is 2/resolution of face coordinate, which
        // turns at least a third as fast as the angle).
        let b = scene.bounds();
        let coordinates = b.min.abs().max(b.max.abs()).max_element().max(light.abs().max_element());
        let delta = 4e-6 * (coordinates + b.extent()) + 1e-6 * b.extent();
        let near_radius = 2.0 * delta * 3.0 * res as f32 / (2.0 * MARGIN);
        let near: Vec<u32> =
            rects.iter().enumerate().filter(|(_, r)| r.0 < near_radius).map(|(t, _)| t as u32).collect();
        let n_texels = 6 * res * res;
        let mut counts = vec![0u32; n_texels + 1];
        for (_, faces) in &rects {
            for &(face, [u0, u1, v0, v1]) in faces.iter() {
                for row in v0..=v1 {
                    for texel in &mut counts[(face * res + row) * res + u0..=(face * res + row) * res + u1] {
                        *texel += 1;
                    }
                }
            }
        }
        let mut offsets = Vec::with_capacity(n_texels + 1);
        let mut sum = 0u32;
        for c in &counts[..n_texels] {
            offsets.push(sum);
            sum += c;
        }
        offsets.push(sum);
        let mut entries = vec![Entry { min_distance: 0.0, triangle: 0 }; sum as usize];
        let mut next: Vec<u32> = offsets[..n_texels].to_vec();
        for (t, (min_distance, faces)) in rects.iter().enumerate() {
            for &(face, [u0, u1, v0, v1]) in faces.iter() {
                for row in v0..=v1 {
                    for column in u0..=u1 {
                        let texel = (face * res + row) * res + column;
                        entries[next[texel] as usize] = Entry { min_distance: *min_distance, triangle: t as u32 };
                        next[texel] += 1;
                    }
                }
            }
        }
        // Sort each list by distance bound (texels own disjoint ranges of `entries`).
        let mut lists: Vec<&mut [Entry]> = Vec::with_capacity(n_texels);
        let mut rest = entries.as_mut_slice();
        for t in 0..n_texels {
            let (mine, tail) = rest.split_at_mut((offsets[t + 1] - offsets[t]) as usize);
            lists.push(mine);
            rest = tail;
        }
        lists.into_par_iter().for_each(|l| l.sort_unstable_by(|a, b| a.min_distance.total_cmp(&b.min_distance)));
        LightGrid { light, resolution: res as u32, offsets, entries, near, vertices }
    }

    /// The light position the grid was built for.
    pub fn light(&self) -> Vec3 {
        self.light
    }

    /// Entries in all lists (for statistics).
    pub fn n_entries(&self) -> usize {
        self.entries.len()
    }

    /// Whether anything lies on `ray` with `0 < t < ray.t_max`, for a ray whose line passes
    /// through the light (a shadow ray from a surface towards it, as `Bvh::spawn_ray_to`
    /// makes): the same answer as `Bvh::occluded`.
    #[inline]
    pub fn occluded(&self, ray: &Ray) -> bool {
        let d = ray.origin - self.light;
        let res = self.resolution as usize;
        let (face, u, v) = face_coordinates(d);
        let texel = |x: f32| (((x + 1.0) * 0.5 * res as f32) as usize).min(res - 1);
        let t = (face * res + texel(v)) * res + texel(u);
        // No point of the ray is farther from the light than its origin.
        let far = d.length() * (1.0 + 1e-5);
        let test = WatertightRay::new(ray);
        let hits = |t: u32| test.intersect(&self.vertices[t as usize], ray.t_max).is_some();
        if self.near.iter().any(|&t| hits(t)) {
            return true;
        }
        let list = &self.entries[self.offsets[t] as usize..self.offsets[t + 1] as usize];
        list.iter().take_while(|e| e.min_distance <= far).any(|e| hits(e.triangle))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bvh::Bvh;
    use crate::sampling::Rng;

    /// On both paper scenes, the grid answers every shadow ray exactly as the BVH does.
    #[test]
    fn shadow_rays_agree_with_the_bvh() {
        for name in ["cornell-spheres", "cornell-dragon"] {
            let scene = crate::builtin_scene(name).unwrap();
            let bvh = Bvh::build(&scene);
            let b = scene.bounds();
            let mut rng = Rng::for_index(7, 0);
            // Three lights in the open, one 10⁻⁴ extents in front of the back wall (its
            // triangles are in the grid's always-tested near list).
            let mut lights: Vec<Vec3> = (0..3)
                .map(|i| {
                    b.min
                        + (b.max - b.min) * Vec3::new(0.2 + 0.3 * i as f32, 0.9 - 0.2 * i as f32, 0.3 + 0.2 * i as f32)
                })
                .collect();
            lights.push(Vec3::new(0.5 * (b.min.x + b.max.x), 0.5 * (b.min.y + b.max.y), b.max.z - 1e-4 * b.extent()));
            for (light_index, &light) in lights.iter().enumerate() {
                let grid = LightGrid::build(&scene, light, 128);
                if light_index == 3 {
                    assert!(!grid.near.is_empty(), "{name}: the wall is near the light");
                }
                let (mut occluded, mut n) = (0, 0);
                for _ in 0..20_000 {
                    // A point on a random triangle, towards the light.
                    let t = (rng.next_f32() * scene.n_triangles() as f32) as u32 % scene.n_triangles() as u32;
                    let (mut b1, mut b2) = (rng.next_f32(), rng.next_f32());
                    if b1 + b2 > 1.0 {
                        (b1, b2) = (1.0 - b1, 1.0 - b2);
                    }
                    let p = scene.surface_point(t, b1, b2);
                    let Some(ray) = bvh.spawn_ray_to(p.position, p.geometric_normal, light) else { continue };
                    let expected = bvh.occluded(&ray);
                    assert_eq!(grid.occluded(&ray), expected, "{name}, light {light}, point {}", p.position);
                    occluded += expected as usize;
                    n += 1;
                }
                if light_index < 3 {
                    assert!(
                        occluded > n / 20 && occluded < n * 19 / 20,
                        "{name}: a mix of lit and shadowed points ({occluded} of {n})"
                    );
                }
            }
        }
    }

    #[test]
    fn faces_cover_all_directions() {
        for d in [
            Vec3::X,
            -Vec3::X,
            Vec3::Y,
            -Vec3::Y,
            Vec3::Z,
            -Vec3::Z,
            Vec3::new(1.0, 1.0, 1.0),
            Vec3::new(-0.3, 0.2, -0.9),
        ] {
            let (face, u, v) = face_coordinates(d);
            assert!(face < 6 && (-1.0..=1.0).contains(&u) && (-1.0..=1.0).contains(&v), "{d}");
        }
    }
}
