//! Direct light with shadows: one shadow ray per point, spot and directional light;
//! stratified samples over the emissive triangles for area lights.

use crate::gbuffer::Surface;
use geometry::sampling::{Rng, uniform_triangle};
use geometry::{Bvh, LightKind, Lights, Scene};
use glam::Vec3;
use std::f32::consts::PI;

/// Power-proportional choice among the emissive triangles.
#[derive(Clone, Debug, Default)]
pub struct EmitterSampler {
    cdf: Vec<f32>,
    /// Probability of each emitter.
    pdf: Vec<f32>,
}

impl EmitterSampler {
    pub fn new(scene: &Scene) -> EmitterSampler {
        let powers: Vec<f64> = scene.emitters().iter().map(|e| e.power().element_sum() as f64).collect();
        let total: f64 = powers.iter().sum();
        if total <= 0.0 {
            return EmitterSampler::default();
        }
        let mut running = 0.0;
        let cdf = powers
            .iter()
            .map(|p| {
                running += p;
                (running / total) as f32
            })
            .collect();
        EmitterSampler { cdf, pdf: powers.iter().map(|p| (p / total) as f32).collect() }
    }

    pub fn is_empty(&self) -> bool {
        self.cdf.is_empty()
    }

    fn pick(&self, u: f32) -> usize {
        self.cdf.partition_point(|&c| c <= u).min(self.cdf.len() - 1)
    }
}

impl EmitterSampler {
    /// An emitter for a uniform `u` in [0, 1), with its probability; `None` without emitters.
    pub fn sample(&self, u: f32) -> Option<(usize, f32)> {
        if self.is_empty() {
            return None;
        }
        let k = self.pick(u);
        Some((k, self.pdf[k]))
    }
}

/// Irradiance at a diffuse point (position `p`, geometric and shading normals on the lit
/// side) from the punctual and directional `lights`, W/m², with one shadow ray each:
/// E = I·cos θ/d² (× the spot falloff) or E_⊥·cos θ.
pub fn punctual_irradiance(lights: &Lights, bvh: &Bvh, p: Vec3, ng: Vec3, ns: Vec3) -> Vec3 {
    punctual_irradiance_with_visibility(lights, bvh, p, ng, ns, UNKNOWN_VISIBILITY).0
}

/// A visibility mask of punctual lights: bit `l` set when light `l` lights the point (an
/// unoccluded shadow ray). Only lights `0..MAX_MASKED_LIGHTS` have bits.
pub type Visibility = u32;

/// No light's visibility known: every shadow ray is traced.
pub const UNKNOWN_VISIBILITY: Visibility = u32::MAX;

/// The lights a [`Visibility`] mask can hold; with more, no mask is known.
pub const MAX_MASKED_LIGHTS: usize = 31;

/// [`punctual_irradiance`] with the lights' visibility taken from `known` (a mask of a
/// point the caller knows sees the same lights) instead of shadow rays, unless it is
/// [`UNKNOWN_VISIBILITY`]. Returns the irradiance and the visibility mask (unknown with
/// more than [`MAX_MASKED_LIGHTS`] lights).
pub fn punctual_irradiance_with_visibility(
    lights: &Lights,
    bvh: &Bvh,
    p: Vec3,
    ng: Vec3,
    ns: Vec3,
    known: Visibility,
) -> (Vec3, Visibility) {
    let masked = lights.len() <= MAX_MASKED_LIGHTS;
    let known = if masked { known } else { UNKNOWN_VISIBILITY };
    let mut visibility = 0;
    let mut irradiance = Vec3::ZERO;
    for (index, light) in lights.iter().enumerate() {
        let (towards, distance2, intensity) = match light.kind {
            LightKind::Point { position } => (position - p, (position - p).length_squared(), light.intensity),
            LightKind::Spot { position, direction, cone } => {
                let d = position - p;
                (d, d.length_squared(), light.intensity * cone.falloff((-d).normalize_or_zero().dot(direction)))
            }
            LightKind::Directional { direction } => (-direction, 1.0, light.intensity),
        };
        if intensity.max_element() <= 0.0 || distance2 <= 0.0 {
            continue;
        }
        let Some(wi) = towards.try_normalize() else { continue };
        let cos = ns.dot(wi);
        if cos <= 0.0 || ng.dot(wi) <= 0.0 {
            continue;
        }
        let visible = if known != UNKNOWN_VISIBILITY {
            known >> index & 1 == 1
        } else {
            match light.kind {
                LightKind::Directional { .. } => !bvh.occluded(&bvh.spawn_ray(p, ng, wi)),
                _ => bvh.spawn_ray_to(p, ng, p + towards).is_some_and(|ray| !bvh.occluded(&ray)),
            }
        };
        if visible {
            irradiance += intensity * (cos / distance2);
            visibility |= 1 << index.min(MAX_MASKED_LIGHTS);
        }
    }
    (irradiance, if masked { visibility } else { UNKNOWN_VISIBILITY })
}

#[allow(clippy::too_many_arguments)]
pub fn area_irradiance_sample(
    scene: &Scene,
    bvh: &Bvh,
    emitters: &EmitterSampler,
    p: Vec3,
    ng: Vec3,
    ns: Vec3,
    u_pick: f32,
    u_point: glam::Vec2,
) -> Vec3 {
    let Some((k, pdf)) = emitters.sample(u_pick) else { return Vec3::ZERO };
    let emitter = &scene.emitters()[k];
    let b = uniform_triangle(u_point);
    let q = scene.surface_point(emitter.triangle, b.x, b.y);
    let d = q.position - p;
    let distance2 = d.length_squared();
    let Some(wi) = d.try_normalize() else { return Vec3::ZERO };
    let cos = ns.dot(wi);
    let cos_light = if emitter.double_sided { q.geometric_normal.dot(-wi).abs() } else { q.geometric_normal.dot(-wi) };
    if cos <= 0.0 || cos_light <= 0.0 || ng.dot(wi) <= 0.0 || distance2 <= 0.0 {
        return Vec3::ZERO;
    }
    match bvh.spawn_ray_to(p, ng, q.position) {
        Some(ray) if !bvh.occluded(&ray) => emitter.radiance * (cos * cos_light * emitter.area / (distance2 * pdf)),
        _ => Vec3::ZERO,
    }
}

/// Reflected direct radiance L_o at a diffuse surface (the same in every direction),
/// W/(m²·sr): (ρ/π)·E with E from every punctual light and `area_samples` stratified
/// samples of the area lights, drawn from `Rng::for_index(seed, pixel)`.
#[allow(clippy::too_many_arguments)]
pub fn direct_radiance(
    scene: &Scene,
    lights: &Lights,
    bvh: &Bvh,
    emitters: &EmitterSampler,
    surface: &Surface,
    area_samples: u32,
    seed: u64,
    pixel: u64,
) -> Vec3 {
    let (p, ng, ns) = (surface.position, surface.geometric_normal, surface.shading_normal);
    let irradiance = punctual_irradiance(lights, bvh, p, ng, ns)
        + area_irradiance(scene, bvh, emitters, surface, area_samples, seed, pixel);
    surface.albedo / PI * irradiance
}

/// The area lights' irradiance at a diffuse surface, W/m²: the mean of `area_samples`
/// samples stratified in the emitter choice (random on the triangle), drawn from
/// `Rng::for_index(seed, pixel)`; zero without samples or emitters.
pub fn area_irradiance(
    scene: &Scene,
    bvh: &Bvh,
    emitters: &EmitterSampler,
    surface: &Surface,
    area_samples: u32,
    seed: u64,
    pixel: u64,
) -> Vec3 {
    if area_samples == 0 || emitters.is_empty() {
        return Vec3::ZERO;
    }
    let (p, ng, ns) = (surface.position, surface.geometric_normal, surface.shading_normal);
    let mut rng = Rng::for_index(seed, pixel);
    let mut sum = Vec3::ZERO;
    for s in 0..area_samples {
        let u = (s as f32 + rng.next_f32()) / area_samples as f32;
        sum += area_irradiance_sample(scene, bvh, emitters, p, ng, ns, u.min(1.0 - f32::EPSILON), rng.next_vec2());
    }
    sum / area_samples as f32
}
