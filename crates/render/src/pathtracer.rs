//! The reference path tracer: unbiased, progressive, every light kind, next-event estimation
//! and Russian roulette, the same materials and camera as the renderer. It is the ground
//! truth every error figure is measured against, so it is validated against closed forms
//! (white furnace, point light over a plane) in its tests.
//!
//! Emission is counted where a camera ray or a specular bounce lands on an emitter; at
//! diffuse vertices area lights are sampled explicitly (one sample by power), so each light
//! path is counted exactly once. Punctual lights can only be reached by explicit sampling.

use crate::direct::{self, EmitterSampler};
use crate::image_out::Image;
use geometry::sampling::{Frame, Rng, cosine_hemisphere};
use geometry::{Bvh, Camera, Lights, Ray, Scene, Specular};
use glam::{Vec2, Vec3};
use photons::trace::{fresnel_dielectric, reflect, refract};
use rayon::prelude::*;
use std::f32::consts::PI;

/// Path tracer settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathSettings {
    /// Path segments from the camera at most (docs/CONVENTIONS.md: 2 = direct light only).
    pub max_depth: u32,
    /// Diffuse vertices a path may have at most: at the last one it takes the lights'
    /// direct light (next-event estimation) and ends. 1 gives the frame's direct light as it
    /// sees it — emitters and what the first diffuse surface after mirrors and glass receives
    /// straight from the lights (paths L D S* E) — whatever the specular chain's length.
    pub max_diffuse_vertices: u32,
    /// Segments after which Russian roulette starts.
    pub roulette_depth: u32,
    pub seed: u64,
}

impl Default for PathSettings {
    fn default() -> Self {
        // 4096 segments: even at albedo 0.99 the energy past the cap is 0.99^4096 ≈ 1e-18.
        PathSettings { max_depth: 4096, max_diffuse_vertices: u32::MAX, roulette_depth: 4, seed: 0x7a7e }
    }
}

/// A progressive estimate: the sum of `spp` samples per pixel.
#[derive(Clone, Debug)]
pub struct Progressive {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    sum: Vec<glam::DVec3>,
}

impl Progressive {
    pub fn new(width: u32, height: u32) -> Progressive {
        Progressive { width, height, spp: 0, sum: vec![glam::DVec3::ZERO; (width * height) as usize] }
    }

    /// The mean of the samples so far, W/(m²·sr).
    pub fn image(&self) -> Image {
        let n = self.spp.max(1) as f64;
        Image { width: self.width, height: self.height, pixels: self.sum.iter().map(|s| (*s / n).as_vec3()).collect() }
    }

    /// Adds `spp` samples per pixel (sample indices continue from the previous call, so the
    /// result does not depend on how the samples were split into calls).
    pub fn refine(
        &mut self,
        scene: &Scene,
        lights: &Lights,
        bvh: &Bvh,
        camera: &Camera,
        settings: &PathSettings,
        spp: u32,
    ) {
        let emitters = EmitterSampler::new(scene);
        let (width, height, first) = (self.width, self.height, self.spp);
        let aspect = width as f32 / height as f32;
        self.sum.par_iter_mut().enumerate().for_each(|(i, sum)| {
            let (x, y) = (i as u32 % width, i as u32 / width);
            for s in first..first + spp {
                let mut rng = Rng::for_index(settings.seed ^ ((s as u64) << 40), i as u64);
                let jitter = rng.next_vec2();
                let ndc = Vec2::new((x as f32 + jitter.x) / width as f32, (y as f32 + jitter.y) / height as f32);
                let ray = Ray::new(camera.eye, camera.direction(ndc, aspect), f32::INFINITY);
                let l = radiance(scene, lights, bvh, &emitters, ray, settings, &mut rng);
                if l.is_finite() {
                    *sum += l.as_dvec3();
                }
            }
        });
        self.spp += spp;
    }
}

/// One path's estimate of the radiance arriving along `ray`, lit by `lights` and the scene's
/// emissive surfaces.
pub fn radiance(
    scene: &Scene,
    lights: &Lights,
    bvh: &Bvh,
    emitters: &EmitterSampler,
    mut ray: Ray,
    settings: &PathSettings,
    rng: &mut Rng,
) -> Vec3 {
    let mut l = Vec3::ZERO;
    let mut throughput = Vec3::ONE;
    let mut count_emission = true;
    let mut diffuse_vertices = 0u32;
    for depth in 1..=settings.max_depth {
        let Some(hit) = bvh.closest_hit(&ray) else { break };
        let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
        let wo = -ray.direction;
        if count_emission {
            l += throughput * scene.emitted_radiance(hit.triangle, wo);
        }
        if depth == settings.max_depth {
            break;
        }
        let front = point.geometric_normal.dot(wo) >= 0.0;
        let (ng, ns) = if front {
            (point.geometric_normal, point.shading_normal)
        } else {
            (-point.geometric_normal, -point.shading_normal)
        };
        let albedo = scene.albedo(&point);
        let material = scene.material(hit.triangle);
        let direction = match material.specular {
            Specular::None => {
                // Next-event estimation: every punctual light, one area-light sample.
                l += throughput * albedo / PI
                    * direct_irradiance(scene, lights, bvh, emitters, point.position, ng, ns, rng);
                diffuse_vertices += 1;
                if diffuse_vertices >= settings.max_diffuse_vertices {
                    break;
                }
                count_emission = false;
                throughput *= albedo;
                Frame::from_normal(ns).to_world(cosine_hemisphere(rng.next_vec2()))
            }
            Specular::Mirror => {
                count_emission = true;
                throughput *= albedo;
                reflect(ray.direction, ns)
            }
            Specular::Dielectric { ior } => {
                count_emission = true;
                throughput *= albedo;
                let eta = if front { 1.0 / ior } else { ior };
                match refract(ray.direction, ns, eta) {
                    Some(t) if rng.next_f32() >= fresnel_dielectric(wo.dot(ns).clamp(0.0, 1.0), eta) => t,
                    _ => reflect(ray.direction, ns),
                }
            }
        };
        if depth >= settings.roulette_depth {
            // Survive with the throughput's largest channel and divide by it: the weight stays
            // ≈ 1, so roulette adds no variance where albedo is grey (the furnace).
            let survive = throughput.max_element().min(1.0);
            if survive <= 0.0 || rng.next_f32() >= survive {
                break;
            }
            throughput /= survive;
        }
        let Some(direction) = direction.try_normalize() else { break };
        // A diffuse bounce below the geometric surface (shading normals) carries nothing.
        if material.specular == Specular::None && direction.dot(ng) <= 0.0 {
            break;
        }
        ray = bvh.spawn_ray(point.position, point.geometric_normal, direction);
    }
    l
}

/// Irradiance at a diffuse point from all lights, W/m²: punctual lights exactly (one shadow
/// ray each), area lights by one power-proportional sample.
#[allow(clippy::too_many_arguments)]
fn direct_irradiance(
    scene: &Scene,
    lights: &Lights,
    bvh: &Bvh,
    emitters: &EmitterSampler,
    p: Vec3,
    ng: Vec3,
    ns: Vec3,
    rng: &mut Rng,
) -> Vec3 {
    let (u_pick, u_point) = (rng.next_f32(), rng.next_vec2());
    direct::punctual_irradiance(lights, bvh, p, ng, ns)
        + direct::area_irradiance_sample(scene, bvh, emitters, p, ng, ns, u_pick, u_point)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(name: &str, settings: &PathSettings) -> Image {
        let scene = geometry::builtin_scene(name).unwrap();
        let bvh = Bvh::build(&scene);
        let mut estimate = Progressive::new(24, 24);
        estimate.refine(&scene, scene.lights(), &bvh, &scene.cameras[0], settings, 4);
        estimate.image()
    }

    /// Without mirrors or glass, one diffuse vertex is two segments: the same paths, the same
    /// random numbers up to where they stop, the same image bit for bit.
    #[test]
    fn one_diffuse_vertex_is_two_segments_without_specular_surfaces() {
        let two_segments = image("cornell-spheres", &PathSettings { max_depth: 2, ..Default::default() });
        let one_vertex = image("cornell-spheres", &PathSettings { max_diffuse_vertices: 1, ..Default::default() });
        assert_eq!(two_segments.pixels, one_vertex.pixels);
    }

    /// Through a mirror the direct light needs three segments: one diffuse vertex keeps it,
    /// two segments lose it; and it is less than the full path tracer's light.
    #[test]
    fn one_diffuse_vertex_follows_mirrors_and_glass() {
        let luminance = |i: &Image| i.pixels.iter().map(|p| p.dot(Vec3::splat(1.0 / 3.0)) as f64).sum::<f64>();
        let two_segments = luminance(&image("cornell-specular", &PathSettings { max_depth: 2, ..Default::default() }));
        let one_vertex =
            luminance(&image("cornell-specular", &PathSettings { max_diffuse_vertices: 1, ..Default::default() }));
        let full = luminance(&image("cornell-specular", &PathSettings::default()));
        assert!(one_vertex > 1.02 * two_segments, "one diffuse vertex {one_vertex}, two segments {two_segments}");
        assert!(one_vertex < full, "one diffuse vertex {one_vertex}, full {full}");
    }
}
