//! Primary visibility: per pixel, the first diffuse surface seen (through up to
//! `max_specular_depth` mirror/glass bounces), with what shading needs.

use geometry::sampling::{Rng, radical_inverse};
use geometry::{Bvh, Camera, Hit, Ray, Scene, Specular};
use glam::{Vec2, Vec3};
use photons::trace::{fresnel_dielectric, reflect, refract};
use rayon::prelude::*;
use std::sync::atomic::AtomicBool;

/// The diffuse surface a pixel sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    pub position: Vec3,
    /// Unit geometric normal, turned towards the viewer.
    pub geometric_normal: Vec3,
    /// Unit shading normal, turned towards the viewer.
    pub shading_normal: Vec3,
    pub triangle: u32,
    /// Diffuse albedo ρ.
    pub albedo: Vec3,
}

/// What one pixel sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GPixel {
    pub surface: Option<Surface>,
    /// Emitted radiance seen along the path (area lights seen directly or in a mirror),
    /// W/(m²·sr), already weighted by `throughput`.
    pub emitted: Vec3,
    /// Product of the specular reflectances on the way to `surface`.
    pub throughput: Vec3,
}

/// The G-buffer of one camera at one size.
#[derive(Clone, Debug)]
pub struct GBuffer {
    pub camera: Camera,
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<GPixel>,
}

/// Where in its pixel each camera ray of a G-buffer goes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Jitter {
    /// Through the pixel centre: the frame right after a move.
    Centre,
    /// Sub-frame `j` ≥ 1 of a box-filtered pixel: point j of the Halton (2, 3) sequence, the
    /// same in every pixel (so primary visibility is still rasterised), stratifying each
    /// pixel's area over the sub-frames.
    Subframe(u32),
}

/// Stream of the glass choices of jittered sub-frames.
const GLASS_STREAM: u64 = 0x0067_6c61_7373; // "glass"

impl Jitter {
    /// The numbers pixel `i` draws its glass choices from: none through pixel centres; per
    /// sub-frame and pixel otherwise (deterministic).
    fn glass_choices(self, i: usize) -> Option<Rng> {
        match self {
            Jitter::Centre => None,
            Jitter::Subframe(j) => Some(Rng::for_index(GLASS_STREAM ^ ((j as u64) << 32), i as u64)),
        }
    }

    /// The ray's position in its pixel, in [0, 1)².
    pub fn offset(self) -> Vec2 {
        match self {
            Jitter::Centre => Vec2::splat(0.5),
            Jitter::Subframe(j) => Vec2::new(radical_inverse(2, j as u64) as f32, radical_inverse(3, j as u64) as f32)
                .min(Vec2::splat(1.0 - f32::EPSILON)),
        }
    }
}

impl GBuffer {
    /// The G-buffer through pixel centres.
    pub fn build(
        scene: &Scene,
        bvh: &Bvh,
        camera: &Camera,
        width: u32,
        height: u32,
        max_specular_depth: u32,
    ) -> GBuffer {
        GBuffer::build_jittered(scene, bvh, camera, width, height, max_specular_depth, Jitter::Centre, None)
            .expect("not cancellable")
    }

    /// The G-buffer with rays placed in their pixels by `jitter`; `None` when `cancel` was
    /// raised.
    #[allow(clippy::too_many_arguments)]
    pub fn build_jittered(
        scene: &Scene,
        bvh: &Bvh,
        camera: &Camera,
        width: u32,
        height: u32,
        max_specular_depth: u32,
        jitter: Jitter,
        cancel: Option<&AtomicBool>,
    ) -> Option<GBuffer> {
        let plane = camera.image_plane(width as f32 / height as f32);
        // The first hit of each camera ray: the rasteriser's candidate triangle (the nearest
        // covering the ray's point of the pixel), verified with the exact ray/triangle test,
        // or the BVH where it has none or the test fails — or the BVH's for every ray, where
        // the view holds too many triangles for rasterising to pay.
        let offset = jitter.offset();
        let candidates = geometry::raster::rasterising_pays(scene, camera, width, height)
            .then(|| geometry::raster::visible_triangles_at(scene, camera, width, height, offset));
        let mut pixels = crate::par_vec(
            (width * height) as usize,
            GPixel { surface: None, emitted: Vec3::ZERO, throughput: Vec3::ONE },
        );
        // In stages over a tile's row of pixels: the chains of divisions and memory loads of
        // one pixel's ray, hit and surface are long, and independent of its neighbours'.
        let done = crate::fill_tiled_runs(
            &mut pixels,
            width as usize,
            cancel,
            || (),
            |_, first, run| {
                let n = run.len();
                let mut rays = [Ray::new(Vec3::ZERO, Vec3::Z, 0.0); crate::TILE];
                for (k, ray) in rays[..n].iter_mut().enumerate() {
                    *ray = camera_ray(camera, &plane, width, height, offset, first + k);
                }
                let mut hits = [None; crate::TILE];
                for (k, hit) in hits[..n].iter_mut().enumerate() {
                    *hit = match &candidates {
                        Some(candidates) => {
                            geometry::raster::primary_hit(scene, bvh, &rays[k], candidates[first + k]).0
                        }
                        None => bvh.closest_hit(&rays[k]),
                    };
                }
                for (k, px) in run.iter_mut().enumerate() {
                    *px = trace_primary(
                        scene,
                        bvh,
                        rays[k],
                        hits[k],
                        max_specular_depth,
                        jitter.glass_choices(first + k),
                    );
                }
            },
        )
        .is_some();
        done.then(|| GBuffer { camera: camera.clone(), width, height, pixels })
    }

    /// This G-buffer (through pixel centres, [`GBuffer::build`]'s) made to follow the moves
    /// of the objects flagged in `moved` within `boxes` (their world boxes before and after,
    /// grown by a margin), in the moved `scene`: a pixel whose camera ray went straight to a
    /// surface of an object that did not move, its path there meeting no moved box — or,
    /// having seen nothing, meeting none anywhere — sees what it saw; the others are traced
    /// again. Only pixels within the boxes' outlines on the screen are looked at. Then equal
    /// to [`GBuffer::build`] in the moved scene, bit for bit (its hits are the ray tracer's,
    /// and nothing on a kept path changed). Returns which pixels were traced again; `None`,
    /// and nothing changed, in a scene with mirrors or glass, whose paths are not straight.
    pub fn follow_moves(
        &mut self,
        scene: &Scene,
        bvh: &Bvh,
        moved: &[bool],
        boxes: &[geometry::Bounds],
        max_specular_depth: u32,
    ) -> Option<Vec<bool>> {
        if scene.has_specular() {
            return None;
        }
        let (width, height) = (self.width, self.height);
        let aspect = width as f32 / height as f32;
        let camera = &self.camera;
        let plane = camera.image_plane(aspect);
        // Each box's outline on the screen, in pixels (two of margin), or the whole screen
        // when a corner is not in front of the camera.
        let outlines: Vec<[f32; 4]> = boxes
            .iter()
            .filter(|b| !b.is_empty())
            .map(|b| {
                let corners = (0..8).map(|k| {
                    let pick = |bit: u32, lo: f32, hi: f32| if k & bit == 0 { lo } else { hi };
                    Vec3::new(pick(1, b.min.x, b.max.x), pick(2, b.min.y, b.max.y), pick(4, b.min.z, b.max.z))
                });
                let projected: Option<Vec<Vec2>> = corners.map(|c| camera.project(c, aspect)).collect();
                match projected {
                    Some(points) => {
                        let (lo, hi) = points
                            .iter()
                            .fold((Vec2::INFINITY, Vec2::NEG_INFINITY), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
                        let scale = Vec2::new(width as f32, height as f32);
                        let (lo, hi) = (lo * scale - 2.0, hi * scale + 2.0);
                        [lo.x, hi.x, lo.y, hi.y]
                    }
                    None => [f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY],
                }
            })
            .collect();
        let offset = Jitter::Centre.offset();
        let mut retraced = crate::par_vec(self.pixels.len(), false);
        self.pixels.par_iter_mut().zip(&mut retraced).enumerate().for_each(|(i, (px, retraced))| {
            let centre = Vec2::new((i as u32 % width) as f32 + offset.x, (i as u32 / width) as f32 + offset.y);
            let inside = |o: &[f32; 4]| (o[0]..=o[1]).contains(&centre.x) && (o[2]..=o[3]).contains(&centre.y);
            if !outlines.iter().any(inside) {
                return;
            }
            let ray = camera_ray(camera, &plane, width, height, offset, i);
            let reach = match px.surface.as_ref() {
                Some(s) if !moved[scene.object_of(s.triangle)] => (s.position - ray.origin).length() * (1.0 + 1e-5),
                Some(_) => -1.0,
                None => f32::INFINITY,
            };
            if reach >= 0.0 && !boxes.iter().any(|b| b.ray_entry(&ray).is_some_and(|t| t <= reach)) {
                return;
            }
            *retraced = true;
            let first = bvh.closest_hit(&ray);
            *px = trace_primary(scene, bvh, ray, first, max_specular_depth, None);
        });
        Some(retraced)
    }
}

/// The camera ray of pixel `i` of a `width`×`height` image through the point `offset` of
/// its pixel.
#[inline]
fn camera_ray(camera: &Camera, plane: &geometry::ImagePlane, width: u32, height: u32, offset: Vec2, i: usize) -> Ray {
    let (x, y) = (i as u32 % width, i as u32 / width);
    let ndc = Vec2::new((x as f32 + offset.x) / width as f32, (y as f32 + offset.y) / height as f32);
    Ray::new(camera.eye, plane.direction(ndc), f32::INFINITY)
}

/// Follows a camera ray to its first diffuse surface. At glass, with `choices` (a sub-frame's
/// numbers), the ray reflects with the Fresnel probability and refracts otherwise, weight 1
/// either way, so the sub-frames average both branches; without (the frame right after a
/// move: one path per pixel, deterministic) it refracts, weighted by 1 − F, and the reflected
/// branch is left out. `first` is the camera ray's closest hit, already found.
///
/// The emission each branch meets first is not left to the choice: in a scene with
/// emitters, the branch not taken is traced one segment and its emission added with its
/// Fresnel weight, and the taken branch's with its own (F or 1 − F, not the choice's weight
/// 1). So an area light reflected in glass — a small, bright highlight — is in every sub-frame
/// with weight F instead of at full brightness in a fraction F of them (at 16 sub-frames and
/// F ≈ 0.05, in none or one), and in the frame right after a move too. The estimate's mean
/// is unchanged: the sum of each branch's emission times its weight is what the choice
/// averages to.
fn trace_primary(
    scene: &Scene,
    bvh: &Bvh,
    mut ray: Ray,
    first: Option<Hit>,
    max_specular_depth: u32,
    mut choices: Option<Rng>,
) -> GPixel {
    let mut throughput = Vec3::ONE;
    // What the emission at the next hit is weighted by: `throughput`, but after a glass
    // split the taken branch's Fresnel weight in place of the choice's.
    let mut emission_weight = Vec3::ONE;
    let mut emitted = Vec3::ZERO;
    let split_emission = !scene.emitters().is_empty();
    let mut next = first;
    for bounce in 0..=max_specular_depth {
        if bounce > 0 {
            next = bvh.closest_hit(&ray);
        }
        let Some(hit) = next else { break };
        let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
        let wo = -ray.direction;
        emitted += emission_weight * scene.emitted_radiance(hit.triangle, wo);
        let front = point.geometric_normal.dot(wo) >= 0.0;
        let (ng, ns) = if front {
            (point.geometric_normal, point.shading_normal)
        } else {
            (-point.geometric_normal, -point.shading_normal)
        };
        let material = scene.material(hit.triangle);
        let albedo = scene.albedo(&point);
        let direction = match material.specular {
            Specular::None => {
                let surface = Surface {
                    position: point.position,
                    geometric_normal: ng,
                    shading_normal: ns,
                    triangle: hit.triangle,
                    albedo,
                };
                return GPixel { surface: Some(surface), emitted, throughput };
            }
            Specular::Mirror => {
                throughput *= albedo;
                emission_weight = throughput;
                reflect(ray.direction, ns)
            }
            Specular::Dielectric { ior } => {
                let eta = if front { 1.0 / ior } else { ior };
                let fresnel = fresnel_dielectric(wo.dot(ns).clamp(0.0, 1.0), eta);
                let reflected = reflect(ray.direction, ns);
                match refract(ray.direction, ns, eta) {
                    None => {
                        // Total internal reflection.
                        throughput *= albedo;
                        emission_weight = throughput;
                        reflected
                    }
                    Some(refracted) => {
                        let u = choices.as_mut().map(Rng::next_f32);
                        // (direction taken, its Fresnel weight, the other direction, its weight)
                        let (taken, taken_weight, other, other_weight) = match u {
                            Some(u) if u < fresnel => (reflected, fresnel, refracted, 1.0 - fresnel),
                            _ => (refracted, 1.0 - fresnel, reflected, fresnel),
                        };
                        let before = throughput * albedo;
                        if split_emission && let Some(other) = other.try_normalize() {
                            let other_ray = bvh.spawn_ray(point.position, point.geometric_normal, other);
                            if let Some(h) = bvh.closest_hit(&other_ray) {
                                emitted += before * other_weight * scene.emitted_radiance(h.triangle, -other);
                            }
                        }
                        // The choice's weight (F / F, or (1 − F) / (1 − F)) or, without choices,
                        // 1 − F.
                        throughput = if u.is_some() { before } else { before * taken_weight };
                        emission_weight = if split_emission { before * taken_weight } else { throughput };
                        taken
                    }
                }
            }
        };
        let Some(direction) = direction.try_normalize() else { break };
        ray = bvh.spawn_ray(point.position, point.geometric_normal, direction);
    }
    GPixel { surface: None, emitted, throughput }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The expected emission along a camera ray, every glass split followed both ways with
    /// its Fresnel weight (what the sub-frames' choices average to).
    fn expected_emitted(scene: &Scene, bvh: &Bvh, ray: Ray, depth: u32) -> Vec3 {
        let Some(hit) = bvh.closest_hit(&ray) else { return Vec3::ZERO };
        let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
        let wo = -ray.direction;
        let emitted = scene.emitted_radiance(hit.triangle, wo);
        if depth == 0 {
            return emitted;
        }
        let front = point.geometric_normal.dot(wo) >= 0.0;
        let ns = if front { point.shading_normal } else { -point.shading_normal };
        let albedo = scene.albedo(&point);
        let follow = |d: Vec3| {
            d.try_normalize().map_or(Vec3::ZERO, |d| {
                expected_emitted(scene, bvh, bvh.spawn_ray(point.position, point.geometric_normal, d), depth - 1)
            })
        };
        emitted
            + match scene.material(hit.triangle).specular {
                Specular::None => Vec3::ZERO,
                Specular::Mirror => albedo * follow(reflect(ray.direction, ns)),
                Specular::Dielectric { ior } => {
                    let eta = if front { 1.0 / ior } else { ior };
                    let f = fresnel_dielectric(wo.dot(ns).clamp(0.0, 1.0), eta);
                    let r = follow(reflect(ray.direction, ns));
                    match refract(ray.direction, ns, eta) {
                        Some(t) => albedo * (f * r + (1.0 - f) * follow(t)),
                        None => albedo * r,
                    }
                }
            }
    }

    /// Camera rays of scene c (64², pixel centres) whose first hit is glass and whose
    /// reflection there goes straight to the emitter: the panel's highlight on the sphere.
    fn highlight_rays(scene: &Scene, bvh: &Bvh) -> Vec<Ray> {
        let camera = &scene.cameras[0];
        let plane = camera.image_plane(1.0);
        (0..64 * 64)
            .map(|i| camera_ray(camera, &plane, 64, 64, Vec2::splat(0.5), i))
            .filter(|ray| {
                let Some(hit) = bvh.closest_hit(ray) else { return false };
                if !matches!(scene.material(hit.triangle).specular, Specular::Dielectric { .. }) {
                    return false;
                }
                let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
                let r = reflect(ray.direction, point.shading_normal).normalize();
                let out = bvh.spawn_ray(point.position, point.geometric_normal, r);
                bvh.closest_hit(&out).is_some_and(|h| scene.emitted_radiance(h.triangle, -r) != Vec3::ZERO)
            })
            .collect()
    }

    #[test]
    fn an_emitter_reflected_in_glass_is_in_every_subframe() {
        let scene = geometry::builtin_scene("cornell-specular").unwrap();
        let bvh = Bvh::build(&scene);
        let rays = highlight_rays(&scene, &bvh);
        assert!(!rays.is_empty(), "scene c shows the panel's highlight on the glass sphere");
        for ray in rays {
            let hit = bvh.closest_hit(&ray).unwrap();
            let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
            let Specular::Dielectric { ior } = scene.material(hit.triangle).specular else { unreachable!() };
            let f = fresnel_dielectric((-ray.direction).dot(point.shading_normal).clamp(0.0, 1.0), 1.0 / ior);
            let r = reflect(ray.direction, point.shading_normal).normalize();
            let out = bvh.closest_hit(&bvh.spawn_ray(point.position, point.geometric_normal, r)).unwrap();
            let highlight = scene.albedo(&point) * f * scene.emitted_radiance(out.triangle, -r);
            // The frame right after a move, and 64 sub-frames whichever way they turn.
            let centre = trace_primary(&scene, &bvh, ray, Some(hit), 8, None);
            assert!(centre.emitted.cmpge(highlight * 0.999).all(), "{} < {highlight}", centre.emitted);
            for j in 1..=64u32 {
                let px = trace_primary(&scene, &bvh, ray, Some(hit), 8, Jitter::Subframe(j).glass_choices(7));
                assert!(px.emitted.cmpge(highlight * 0.999).all(), "sub-frame {j}: {} < {highlight}", px.emitted);
            }
        }
    }

    #[test]
    fn glass_choices_average_to_both_branches_emission() {
        let scene = geometry::builtin_scene("cornell-specular").unwrap();
        let bvh = Bvh::build(&scene);
        let camera = &scene.cameras[0];
        let plane = camera.image_plane(1.0);
        // Camera rays that meet glass first (a 32² grid over the image).
        let glass: Vec<Ray> = (0..32 * 32)
            .map(|i| camera_ray(camera, &plane, 32, 32, Vec2::splat(0.5), i))
            .filter(|ray| {
                bvh.closest_hit(ray)
                    .is_some_and(|h| matches!(scene.material(h.triangle).specular, Specular::Dielectric { .. }))
            })
            .collect();
        assert!(glass.len() > 10);
        let n = 40_000u32;
        let (mut sum, mut expected) = (Vec3::ZERO, Vec3::ZERO);
        for (k, ray) in glass.iter().enumerate() {
            let hit = bvh.closest_hit(ray);
            for j in 1..=n {
                sum += trace_primary(&scene, &bvh, *ray, hit, 8, Jitter::Subframe(j).glass_choices(k)).emitted;
            }
            expected += expected_emitted(&scene, &bvh, *ray, 8);
        }
        let mean = sum / n as f32;
        assert!(expected.x > 0.0, "some glass pixel sees the emitter");
        let relative = ((mean - expected).abs() / expected).max_element();
        assert!(relative < 0.02, "choices average {mean}, both branches {expected}");
    }
}
