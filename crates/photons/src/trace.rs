//! Photon tracing: diffuse bounces with Russian roulette by albedo, mirror and dielectric
//! (Fresnel) bounces, storage at diffuse hits.
//!
//! Russian roulette is unbiased without scaling flux down: a photon survives a bounce with
//! probability P = max(ρ) and its flux is multiplied by ρ / P (per channel, ≤ 1), so for a
//! grey albedo the flux is unchanged and the expected stored flux is Φ·Σρ^k.

use crate::grid::Photon;
use geometry::sampling::{Frame, Rng, cosine_hemisphere};
use geometry::{Bvh, Ray, Scene, Specular};
use glam::Vec3;

/// What happened to the photons of one batch: the report's raw numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PathStats {
    /// Diffuse and specular bounces, summed over photons.
    pub bounces: u64,
    /// The longest path, in bounces.
    pub max_bounces: u32,
    /// Photons whose path reached the bounce cap while still alive.
    pub truncated_paths: u64,
    /// Flux those photons still carried when the cap stopped them, W (RGB): energy the cap
    /// removed, reported rather than lost silently.
    pub truncated_flux: Vec3,
    /// Photons that left the scene.
    pub escaped: u64,
    /// Paths stopped because a value became non-finite (never stored).
    pub non_finite: u64,
}

impl PathStats {
    pub fn add(&mut self, other: &PathStats) {
        self.bounces += other.bounces;
        self.max_bounces = self.max_bounces.max(other.max_bounces);
        self.truncated_paths += other.truncated_paths;
        self.truncated_flux += other.truncated_flux;
        self.escaped += other.escaped;
        self.non_finite += other.non_finite;
    }
}

/// Traces one photon from `ray` with `flux`, appending diffuse hits to `global` and, for
/// L S+ D paths, to `caustic` (when given). Without `global` (the caustic pass) the path ends
/// at its first diffuse hit: no later hit can be a caustic's.
#[allow(clippy::too_many_arguments)]
pub fn trace_photon(
    scene: &Scene,
    bvh: &Bvh,
    mut ray: Ray,
    mut flux: Vec3,
    rng: &mut Rng,
    max_bounces: u32,
    mut global: Option<&mut Vec<Photon>>,
    mut caustic: Option<&mut Vec<Photon>>,
    stats: &mut PathStats,
) {
    // Only specular bounces so far, and at least one: the next diffuse hit is a caustic.
    let mut specular_only = true;
    let mut n_specular = 0u32;
    let mut bounces = 0u32;
    loop {
        let Some(hit) = bvh.closest_hit(&ray) else {
            stats.escaped += 1;
            break;
        };
        let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
        let material = scene.material(hit.triangle);
        let wi = -ray.direction;
        // Both sides reflect: turn the normals towards the side the photon came from.
        let (ng, ns) = if point.geometric_normal.dot(wi) >= 0.0 {
            (point.geometric_normal, point.shading_normal)
        } else {
            (-point.geometric_normal, -point.shading_normal)
        };
        let albedo = scene.albedo(&point);
        let direction = match material.specular {
            Specular::None => {
                let photon = Photon { position: point.position, normal: ng, flux };
                if specular_only
                    && n_specular > 0
                    && let Some(caustic) = caustic.as_deref_mut()
                {
                    caustic.push(photon);
                }
                let Some(global) = global.as_deref_mut() else { break };
                global.push(photon);
                specular_only = false;
                Frame::from_normal(ns).to_world(cosine_hemisphere(rng.next_vec2()))
            }
            Specular::Mirror => {
                n_specular += 1;
                reflect(ray.direction, ns)
            }
            Specular::Dielectric { ior } => {
                n_specular += 1;
                // Entering when the photon arrives on the front (geometric normal) side.
                let entering = point.geometric_normal.dot(wi) >= 0.0;
                let eta = if entering { 1.0 / ior } else { ior };
                let cos_i = wi.dot(ns).clamp(0.0, 1.0);
                match refract(ray.direction, ns, eta) {
                    Some(t) if rng.next_f32() >= fresnel_dielectric(cos_i, eta) => t,
                    _ => reflect(ray.direction, ns),
                }
            }
        };
        if bounces == max_bounces {
            // Stored, but not continued: what it carries on is reported, not lost silently.
            stats.truncated_paths += 1;
            stats.truncated_flux += flux * albedo;
            break;
        }
        // Russian roulette by albedo: survive with P = max(ρ), flux × ρ/P.
        let survive = albedo.max_element().min(1.0);
        if survive <= 0.0 || rng.next_f32() >= survive {
            break;
        }
        flux *= albedo / survive;
        bounces += 1;
        let Some(direction) = direction.try_normalize() else {
            stats.non_finite += 1;
            break;
        };
        if !flux.is_finite() {
            stats.non_finite += 1;
            break;
        }
        ray = bvh.spawn_ray(point.position, point.geometric_normal, direction);
    }
    stats.bounces += bounces as u64;
    stats.max_bounces = stats.max_bounces.max(bounces);
}

/// Mirror reflection of the travel direction `d` about the unit normal `n`.
#[inline]
pub fn reflect(d: Vec3, n: Vec3) -> Vec3 {
    d - 2.0 * d.dot(n) * n
}

/// Refraction of the travel direction `d` through a surface with unit normal `n` facing the
/// incoming side, with relative index `eta` = n_incident / n_transmitted; `None` on total
/// internal reflection.
#[inline]
pub fn refract(d: Vec3, n: Vec3, eta: f32) -> Option<Vec3> {
    let cos_i = -d.dot(n);
    let sin2_t = eta * eta * (1.0 - cos_i * cos_i).max(0.0);
    if sin2_t >= 1.0 {
        return None;
    }
    let cos_t = (1.0 - sin2_t).sqrt();
    Some(eta * d + (eta * cos_i - cos_t) * n)
}

/// Unpolarised Fresnel reflectance of a dielectric interface for incidence cosine `cos_i`
/// and relative index `eta` = n_incident / n_transmitted.
pub fn fresnel_dielectric(cos_i: f32, eta: f32) -> f32 {
    let sin2_t = eta * eta * (1.0 - cos_i * cos_i).max(0.0);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin2_t).sqrt();
    let r_parallel = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    let r_perpendicular = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    0.5 * (r_parallel * r_parallel + r_perpendicular * r_perpendicular)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fresnel_limits() {
        // Normal incidence glass: ((1 − 1.5)/(1 + 1.5))² = 0.04.
        assert!((fresnel_dielectric(1.0, 1.0 / 1.5) - 0.04).abs() < 1e-5);
        assert!((fresnel_dielectric(0.0, 1.0 / 1.5) - 1.0).abs() < 1e-5);
        // Total internal reflection from inside glass past the critical angle.
        assert_eq!(fresnel_dielectric(0.3, 1.5), 1.0);
    }

    #[test]
    fn refraction_obeys_snell() {
        let n = Vec3::Y;
        let d = Vec3::new(0.6, -0.8, 0.0);
        let t = refract(d, n, 1.0 / 1.5).unwrap();
        assert!((t.length() - 1.0).abs() < 1e-5);
        let sin_i = 0.6f32;
        let sin_t = t.x;
        assert!((sin_i - 1.5 * sin_t).abs() < 1e-5);
        assert!(refract(Vec3::new(0.9, -0.43589, 0.0), n, 1.5).is_none());
    }
}
