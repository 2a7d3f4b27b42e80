//! Photon emission from every light kind of the scene model.
//!
//! Photons are allocated to *sources* — each punctual/directional light is one source, all
//! emissive triangles together are one — in proportion to their power (largest-remainder
//! rounding), and inside a source every photon carries the same flux, so the emitted flux
//! adds up to each light's power exactly (up to float rounding):
//! - point: uniform on the sphere, Φ = 4π·I;
//! - spot: cos θ importance-sampled from glTF's falloff, Φ = I·∫falloff dω;
//! - directional: from a disk perpendicular to the light that covers the scene's bounding
//!   sphere, Φ = E·(disk area);
//! - area: emitters picked by power with stratified numbers, position uniform on the
//!   triangle, direction cosine-weighted; emitter k's photons carry Φ_k / n_k.

use geometry::sampling::{
    Frame, Rng, concentric_disk, cosine_hemisphere, uniform_cone, uniform_sphere, uniform_triangle,
};
use geometry::{Bvh, LightKind, Lights, Ray, Scene};
use glam::Vec3;
use std::f32::consts::PI;

/// Why photons cannot be emitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EmitError {
    #[error("the scene has no light: no punctual or directional light and no emissive surface")]
    NoLights,
}

/// A photon leaving a light: its ray and its flux Φ in W (RGB).
#[derive(Clone, Copy, Debug)]
pub struct EmittedPhoton {
    pub ray: Ray,
    pub flux: Vec3,
}

#[derive(Clone, Debug)]
enum SourceKind {
    Light(usize),
    /// All emissive triangles: a stratified pick by power.
    Area {
        cdf: Vec<f32>,
        counts: Vec<u32>,
    },
}

/// What a source's photons are made of, given the scene: its light (`None`: the scene's
/// emissive triangles, planned from the scene alone) and its photon indices.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SourceKey {
    light: Option<geometry::Light>,
    pub photons: std::ops::Range<usize>,
}

/// One unit of photon allocation.
#[derive(Clone, Debug)]
struct Source {
    kind: SourceKind,
    /// First global photon index of this source.
    first: usize,
    n_photons: usize,
}

/// The emission plan for a scene's current lights: which photon index comes from which
/// light with which flux. Building it is cheap (no ray is traced).
#[derive(Clone, Debug)]
pub struct Emission {
    sources: Vec<Source>,
    n_photons: usize,
    /// Bounding sphere of the scene, for directional lights.
    scene_centre: Vec3,
    scene_radius: f32,
    /// Power of the lights, W (RGB): what the emitted flux must add up to.
    pub total_power: Vec3,
    /// Power of emitters that received no photon (too small for the photon count), W.
    pub unrepresented_power: Vec3,
    /// The punctual and directional lights planned for.
    lights: Lights,
}

/// Scalar "size" of an RGB power used for allocation: the channel mean.
fn scalar(power: Vec3) -> f64 {
    power.element_sum() as f64 / 3.0
}

impl Emission {
    /// The plan for `lights` and the scene's emitters (area lights).
    pub fn plan(scene: &Scene, lights: &Lights, n_photons: usize) -> Result<Emission, EmitError> {
        if lights.is_empty() && scene.emitters().is_empty() {
            return Err(EmitError::NoLights);
        }
        let bounds = scene.bounds();
        let scene_centre = bounds.center();
        let scene_radius = (0.5 * bounds.extent()).max(f32::MIN_POSITIVE);
        let mut powers: Vec<(SourceKind, Vec3)> = Vec::new();
        for (index, light) in lights.iter().enumerate() {
            let power = light.power().unwrap_or(light.intensity * PI * scene_radius * scene_radius);
            powers.push((SourceKind::Light(index), power));
        }
        let area_power: Vec3 = scene.emitters().iter().map(|e| e.power()).sum();
        if !scene.emitters().is_empty() {
            powers.push((SourceKind::Area { cdf: Vec::new(), counts: Vec::new() }, area_power));
        }
        let total_power: Vec3 = powers.iter().map(|(_, p)| *p).sum();
        let total = scalar(total_power);

        // Largest-remainder allocation of n_photons over the sources by power.
        let mut counts: Vec<usize> = Vec::with_capacity(powers.len());
        let mut remainders: Vec<(f64, usize)> = Vec::new();
        for (i, (_, p)) in powers.iter().enumerate() {
            let share = if total > 0.0 { scalar(*p) / total * n_photons as f64 } else { 0.0 };
            counts.push(share.floor() as usize);
            remainders.push((share - share.floor(), i));
        }
        let mut left = n_photons.saturating_sub(counts.iter().sum());
        remainders.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for &(r, i) in &remainders {
            if left == 0 || r <= 0.0 {
                break;
            }
            counts[i] += 1;
            left -= 1;
        }

        let mut sources = Vec::new();
        let mut first = 0;
        let mut unrepresented_power = Vec3::ZERO;
        for ((kind, power), n) in powers.into_iter().zip(counts) {
            if n == 0 {
                unrepresented_power += power;
                continue;
            }
            let kind = match kind {
                SourceKind::Area { .. } => {
                    let (cdf, emitter_counts) = area_plan(scene, n);
                    for (e, &c) in scene.emitters().iter().zip(&emitter_counts) {
                        if c == 0 {
                            unrepresented_power += e.power();
                        }
                    }
                    SourceKind::Area { cdf, counts: emitter_counts }
                }
                other => other,
            };
            sources.push(Source { kind, first, n_photons: n });
            first += n;
        }
        Ok(Emission {
            sources,
            n_photons: first,
            scene_centre,
            scene_radius,
            total_power,
            unrepresented_power,
            lights: lights.clone(),
        })
    }

    /// Photons actually planned (the request, less nothing unless every light is dark).
    pub fn n_photons(&self) -> usize {
        self.n_photons
    }

    /// Each source's key (its light and photon indices), in index order. In one scene (one
    /// [`Scene::generation`]), photon i of two plans is the same photon wherever the source
    /// holding it has the same key: its ray comes from that light and the index alone.
    pub(crate) fn sources(&self) -> impl Iterator<Item = SourceKey> + '_ {
        self.sources.iter().map(|s| {
            let light = match s.kind {
                SourceKind::Light(l) => Some(self.lights[l].clone()),
                SourceKind::Area { .. } => None,
            };
            SourceKey { light, photons: s.first..s.first + s.n_photons }
        })
    }

    /// The source of photon `index`, its photon count, and the photon's index within it.
    fn source_of(&self, index: usize) -> (&Source, f32, usize) {
        let source = &self.sources[self.sources.partition_point(|s| s.first + s.n_photons <= index)];
        (source, source.n_photons as f32, index - source.first)
    }

    /// Photon `index` of the plan, drawing its numbers from `rng` (seeded by the index).
    pub fn emit(&self, scene: &Scene, bvh: &Bvh, index: usize, rng: &mut Rng) -> EmittedPhoton {
        let (source, n, local) = self.source_of(index);
        match &source.kind {
            SourceKind::Light(l) => {
                let light = &self.lights[*l];
                match light.kind {
                    LightKind::Point { position } => {
                        let flux = light.intensity * (4.0 * PI) / n;
                        EmittedPhoton { ray: Ray::new(position, uniform_sphere(rng.next_vec2()), f32::INFINITY), flux }
                    }
                    LightKind::Spot { position, direction, cone } => {
                        let cos_theta = cone.sample_cos_angle(rng.next_f32());
                        let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
                        let phi = 2.0 * PI * rng.next_f32();
                        let local_dir = Vec3::new(sin_theta * phi.cos(), sin_theta * phi.sin(), cos_theta);
                        let dir = Frame::from_normal(direction).to_world(local_dir).normalize();
                        let flux = light.intensity * cone.solid_angle() / n;
                        EmittedPhoton { ray: Ray::new(position, dir, f32::INFINITY), flux }
                    }
                    LightKind::Directional { direction } => {
                        let frame = Frame::from_normal(direction);
                        let d = concentric_disk(rng.next_vec2()) * self.scene_radius;
                        // Start outside the bounding sphere, on the side the light comes from.
                        let origin = self.scene_centre - direction * (self.scene_radius * 1.01)
                            + frame.tangent * d.x
                            + frame.bitangent * d.y;
                        let area = PI * self.scene_radius * self.scene_radius;
                        EmittedPhoton {
                            ray: Ray::new(origin, direction, f32::INFINITY),
                            flux: light.intensity * area / n,
                        }
                    }
                }
            }
            SourceKind::Area { cdf, counts } => {
                let (p, normal, flux) = area_origin(scene, cdf, counts, local, source.n_photons, rng);
                let dir = Frame::from_normal(normal).to_world(cosine_hemisphere(rng.next_vec2())).normalize();
                let ray = bvh.spawn_ray(p.position, p.geometric_normal, dir);
                EmittedPhoton { ray, flux }
            }
        }
    }

    /// Photon `index` of the plan aimed at `targets`, or `None` where it cannot be aimed (no
    /// targets, a directional light, or a point the light leaves from inside a target, which
    /// can send light anywhere): from a point light, a spot or an area light's sampled point,
    /// the direction is drawn from the cones the targets subtend there ([`Aim`]) and the flux
    /// weighted by the light's own direction density over the cones' — an estimate of the
    /// same light along every direction that meets a target, and of none along the others. A
    /// photon whose direction the light does not emit into carries zero flux.
    pub fn emit_aimed(
        &self,
        scene: &Scene,
        bvh: &Bvh,
        index: usize,
        rng: &mut Rng,
        targets: &[Target],
    ) -> Option<EmittedPhoton> {
        let (source, n, local) = self.source_of(index);
        match &source.kind {
            SourceKind::Light(l) => {
                let light = &self.lights[*l];
                match light.kind {
                    LightKind::Point { position } => {
                        let (dir, pdf) = Aim::new(position, targets)?.sample(rng);
                        // Φ = 4π·I over n photons, times the density 1/(4π) over the cones'.
                        Some(EmittedPhoton {
                            ray: Ray::new(position, dir, f32::INFINITY),
                            flux: light.intensity / (n * pdf),
                        })
                    }
                    LightKind::Spot { position, direction, cone } => {
                        let (dir, pdf) = Aim::new(position, targets)?.sample(rng);
                        // Φ = I·∫falloff dω over n photons, times the density falloff / ∫falloff dω.
                        let flux = light.intensity * cone.falloff(dir.dot(direction)) / (n * pdf);
                        Some(EmittedPhoton { ray: Ray::new(position, dir, f32::INFINITY), flux })
                    }
                    LightKind::Directional { .. } => None,
                }
            }
            SourceKind::Area { cdf, counts } => {
                let (p, normal, flux) = area_origin(scene, cdf, counts, local, source.n_photons, rng);
                let (dir, pdf) = Aim::new(p.position, targets)?.sample(rng);
                // Φ_k / n_k, times the density cos θ / π over the cones' (zero behind the side).
                let flux = flux * (dir.dot(normal).max(0.0) / PI / pdf);
                Some(EmittedPhoton { ray: bvh.spawn_ray(p.position, p.geometric_normal, dir), flux })
            }
        }
    }
}

/// A sphere bounding the mirrors and glass of an object: where the caustic pass aims.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target {
    pub centre: Vec3,
    /// m.
    pub radius: f32,
}

/// The directions from a point towards targets: the mixture of the cones they subtend,
/// target j drawn with probability Ω_j / ΣΩ (its cone's solid angle), the direction uniform
/// in its cone. Its density at a direction is (the number of cones holding it) / ΣΩ.
struct Aim {
    /// Per target: its axis (unit), cos of the cone's half-angle, and the cone's solid angle.
    cones: Vec<(Vec3, f32, f32)>,
    total: f32,
}

impl Aim {
    /// `None` without targets, or from a point inside one (every direction can meet it).
    fn new(origin: Vec3, targets: &[Target]) -> Option<Aim> {
        if targets.is_empty() {
            return None;
        }
        let mut cones = Vec::with_capacity(targets.len());
        for t in targets {
            let to = t.centre - origin;
            let d2 = to.length_squared();
            let r2 = t.radius * t.radius;
            // Inside (or NaN): no cone.
            if d2.is_nan() || d2 <= r2 {
                return None;
            }
            let cos_max = (1.0 - r2 / d2).sqrt();
            // 1 − cos θ_max without cancellation for far targets.
            let omega = 2.0 * PI * (r2 / d2) / (1.0 + cos_max);
            cones.push((to / d2.sqrt(), cos_max, omega));
        }
        let total = cones.iter().map(|c| c.2).sum::<f32>();
        (total > 0.0 && total.is_finite()).then_some(Aim { cones, total })
    }

    /// A direction and its density (per steradian).
    fn sample(&self, rng: &mut Rng) -> (Vec3, f32) {
        let mut u = rng.next_f32() * self.total;
        let j = self
            .cones
            .iter()
            .position(|c| {
                u -= c.2;
                u < 0.0
            })
            .unwrap_or(self.cones.len() - 1);
        let (axis, cos_max, _) = self.cones[j];
        let dir = Frame::from_normal(axis).to_world(uniform_cone(rng.next_vec2(), cos_max)).normalize();
        // The cone drawn from holds it whatever the rounding; the others if they contain it.
        let holding = 1 + self.cones.iter().enumerate().filter(|&(k, c)| k != j && dir.dot(c.0) >= c.1).count();
        (dir, holding as f32 / self.total)
    }
}

/// Where photon `local` of an area source's `n` leaves from: its emitter's point, the side it
/// leaves on (a double-sided emitter's drawn), and its flux Φ_k / n_k, W.
fn area_origin(
    scene: &Scene,
    cdf: &[f32],
    counts: &[u32],
    local: usize,
    n: usize,
    rng: &mut Rng,
) -> (geometry::SurfacePoint, Vec3, Vec3) {
    let k = pick_emitter(cdf, local, n);
    let emitter = &scene.emitters()[k];
    let b = uniform_triangle(rng.next_vec2());
    let p = scene.surface_point(emitter.triangle, b.x, b.y);
    let mut normal = p.geometric_normal;
    if emitter.double_sided && rng.next_f32() < 0.5 {
        normal = -normal;
    }
    (p, normal, emitter.power() / counts[k].max(1) as f32)
}

/// The emitters' power CDF and how many of `n` photons each receives.
fn area_plan(scene: &Scene, n: usize) -> (Vec<f32>, Vec<u32>) {
    let powers: Vec<f64> = scene.emitters().iter().map(|e| scalar(e.power())).collect();
    let total: f64 = powers.iter().sum();
    let mut running = 0.0;
    let cdf: Vec<f32> = powers
        .iter()
        .map(|p| {
            running += p;
            if total > 0.0 { (running / total) as f32 } else { 1.0 }
        })
        .collect();
    let mut counts = vec![0u32; powers.len()];
    for j in 0..n {
        counts[pick_emitter(&cdf, j, n)] += 1;
    }
    (cdf, counts)
}

/// Photon `j` of `n` takes emitter at the stratum midpoint (j + ½)/n of the power CDF:
/// deterministic, so the per-emitter counts (and fluxes Φ_k / n_k) are known before tracing.
fn pick_emitter(cdf: &[f32], j: usize, n: usize) -> usize {
    let u = ((j as f64 + 0.5) / n as f64) as f32;
    cdf.partition_point(|&c| c <= u).min(cdf.len() - 1)
}
