//! Lighting a cache: the radiance at every hit record from the current photon map, the
//! cache points' irradiance, and the paper's flags (sec. 3.4).
//!
//! When the photon map changes, [`Lighting::invalidate`] sets every flag to 0; a frame then
//! calls [`Lighting::relight`] with the cache points its pixels use, and only those whose
//! flag is 0 are recomputed — from their stored hit records, without tracing a ray.

use crate::Cache;
use crate::gather::{GatherRays, GradientTable};
use crate::point::{ChainRecord, HitRecord};
use geometry::Scene;
use glam::{Vec3, Vec4};
use photons::PhotonMap;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// Where a hit record reads its irradiance from the photon map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum HitLookup {
    /// From the irradiance sample point it was assigned at bake time (each sample is
    /// estimated once per relight): Christensen's precomputed irradiance at fixed points.
    #[default]
    Samples,
    /// A density estimate at the hit point itself (the paper's literal re-look-up; slower).
    Direct,
}

/// What a relight did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RelightStats {
    /// Cache points recomputed (their flag was 0).
    pub points_relit: usize,
    /// Irradiance samples estimated from the photon map.
    pub samples_estimated: usize,
    /// Hit records read.
    pub hits_read: usize,
}

/// The lighting-dependent state of a cache: per cache point its irradiance E (W/m²,
/// indirect: reflected radiance of the surfaces its gather rays hit, from the photon map;
/// emission of area lights is direct light, computed by the renderer) and its flag.
#[derive(Clone, Debug)]
pub struct Lighting {
    /// Per cache point, what the interpolation loop reads of it.
    state: Vec<PointState>,
    /// Per cache point, once it has been relit with translational gradients: the inverse
    /// distances of its gather rays' first surfaces ([`first_surface_inv_distances`]). They
    /// depend only on a point's site and records, so a light move reuses them all, and a
    /// cache change keeps those of the points it left as they were (holes filled or cover
    /// filled: all; objects moved: all but those of the points it moved, the records it
    /// made anew recomputed — [`Lighting::follow_cache_change`]).
    inv_distances: Vec<Option<Box<[f32]>>>,
    sample_irradiance: Vec<Vec3>,
    sample_fresh: Vec<bool>,
    pub lookup: HitLookup,
    /// Whether relights compute rotational gradients (else they stay zero and the
    /// interpolation is Ward's plain weighted mean).
    pub rotational_gradients: bool,
    /// Whether relights compute translational gradients (else they stay zero).
    pub translational_gradients: bool,
}

/// A cache point's lighting, two cache lines.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
struct PointState {
    /// Irradiance (xyz, W/m²) and the flag (w = 1 when fresh).
    irradiance: Vec4,
    /// The irradiance's rotational gradient ∇_r E per colour channel (world space, W/m² per
    /// radian; zero when `rotational_gradients` is off): E(n) ≈ E_k + (n_k × n) · ∇_r E_k
    /// near the point's normal n_k.
    rotation: [Vec3; 3],
    /// Its translational gradient ∇_t E per colour channel (W/m³; zero when
    /// `translational_gradients` is off): E(p) ≈ E_k + (p − p_k) · ∇_t E_k.
    translation: [Vec3; 3],
}

/// Diffuse albedo ρ where a hit record landed: the material's, times its texture if any.
#[inline]
pub fn hit_albedo(scene: &Scene, hit: &HitRecord) -> Vec3 {
    let material = scene.material(hit.triangle);
    match material.albedo_texture {
        None => material.albedo,
        Some(_) => {
            let (b1, b2) = hit.barycentrics();
            scene.albedo(&scene.surface_point(hit.triangle, b1, b2))
        }
    }
}

/// ρ·E at a hit record, the photon map's density estimate at the hit point itself on the
/// side facing `from` (the point that gathered) — or, for a hit reached through a specular
/// chain, the side the chain arrived on; (ρ/π)·E is the radiance the ray carries back.
pub fn hit_albedo_irradiance(
    scene: &Scene,
    photons: &PhotonMap,
    from: Vec3,
    hit: &HitRecord,
    chain: Option<&ChainRecord>,
) -> Vec3 {
    let (b1, b2) = hit.barycentrics();
    let at = scene.surface_point(hit.triangle, b1, b2);
    let front = match chain {
        Some(c) => c.front != 0,
        None => at.geometric_normal.dot(from - at.position) >= 0.0,
    };
    let ng = if front { at.geometric_normal } else { -at.geometric_normal };
    scene.albedo(&at) * photons.irradiance(at.position, ng)
}

/// (1/N) Σ_i T_i · v_i over one point's N hit records, misses contributing nothing: v_i =
/// `value(hit, its chain)`, T_i the chain's throughput (1 without one). `chains` are the
/// point's, sorted, their `hit` counted from `first_hit` (k·N in a cache; 0 for a fresh
/// [`crate::gather::Gathered`]).
pub fn chained_mean(
    hits: &[HitRecord],
    chains: &[ChainRecord],
    first_hit: u32,
    value: impl Fn(&HitRecord, Option<&ChainRecord>) -> Vec3,
) -> Vec3 {
    let mut sum = Vec3::ZERO;
    for_each_chained(hits, chains, first_hit, value, |_, v| sum += v);
    sum / hits.len().max(1) as f32
}

/// A cache point's irradiance and its gradients from its hit records.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PointLighting {
    /// E, W/m² ([`chained_mean`]).
    pub irradiance: Vec3,
    /// ∇_r E per colour channel, W/m² per radian: (1/N) Σ_i T_i v_i w_i with w_i ray i's
    /// rotational weight ([`GatherRays::rotational_gradient`]).
    pub rotation: [Vec3; 3],
    /// ∇_t E per colour channel, W/m³ ([`GatherRays::translational_gradient`]; zero unless
    /// asked for).
    pub translation: [Vec3; 3],
}

impl PointLighting {
    /// The gradients limited so that, per colour channel, the first-order change they predict
    /// is at most E over the point's radius `r0` (m) or over a radian of normal rotation:
    /// pixels use a point within a·R_k of it and within ~25° of its normal (Ward's test at
    /// a ≤ 0.3), so no extrapolated value falls below zero or grows past (1 + a)·E. Gradient
    /// estimates are noisy where a ray's first surface is very near (1/r); the limit bounds
    /// what that noise can do.
    pub fn limited(self, r0: f32) -> PointLighting {
        let limit = |g: [Vec3; 3], scale: f32| {
            std::array::from_fn(|c| {
                let (g, most) = (g[c], self.irradiance[c].max(0.0) * scale);
                let length = g.length();
                if length > most { g * (most / length) } else { g }
            })
        };
        PointLighting {
            irradiance: self.irradiance,
            rotation: limit(self.rotation, 1.0),
            translation: limit(self.translation, 1.0 / r0.max(f32::MIN_POSITIVE)),
        }
    }
}

/// 1 / the distance from `origin` to each hit record's point, 1/m: the first surfaces of the
/// gather rays, which the translational gradient needs; 0 for a miss and for a ray through
/// a specular chain (its record holds the chain's last surface, not its first).
pub fn first_surface_inv_distances(
    scene: &Scene,
    hits: &[HitRecord],
    chains: &[ChainRecord],
    first_hit: u32,
    origin: Vec3,
) -> Vec<f32> {
    let mut chains = chains.iter().peekable();
    hits.iter()
        .enumerate()
        .map(|(i, h)| {
            let chained = chains.next_if(|c| c.hit == first_hit + i as u32).is_some();
            first_surface_inv_distance(scene, h, chained, origin)
        })
        .collect()
}

/// One record's [`first_surface_inv_distances`]: `chained` when its ray went through a chain.
#[inline]
fn first_surface_inv_distance(scene: &Scene, hit: &HitRecord, chained: bool, origin: Vec3) -> f32 {
    if hit.is_miss() || chained {
        return 0.0;
    }
    let (b1, b2) = hit.barycentrics();
    1.0 / (scene.position_at(hit.triangle, b1, b2) - origin).length().max(f32::MIN_POSITIVE)
}

/// [`chained_mean`] with the estimate's gradients ([`PointLighting`]): `rays` are the point's
/// gather rays and `table` their pattern's ([`crate::GatherPattern::gradient_table`]);
/// `inv_distances` ([`first_surface_inv_distances`]) are needed for the translational
/// gradient, which is zero without them (empty).
pub fn chained_mean_and_gradients(
    hits: &[HitRecord],
    chains: &[ChainRecord],
    first_hit: u32,
    rays: &GatherRays,
    table: &GradientTable,
    inv_distances: &[f32],
    value: impl Fn(&HitRecord, Option<&ChainRecord>) -> Vec3,
) -> PointLighting {
    let n = hits.len();
    let mut values = vec![Vec3::ZERO; n];
    for_each_chained(hits, chains, first_hit, value, |i, v| values[i] = v);
    let irradiance = values.iter().sum::<Vec3>() / n.max(1) as f32;
    let translational = inv_distances.len() == n && n > 0;
    let translation =
        if translational { rays.translational_gradient(table, &values, inv_distances) } else { [Vec3::ZERO; 3] };
    PointLighting { irradiance, rotation: rays.rotational_gradient(table, &values), translation }
}

/// Calls `f(i, T_i · v_i)` for each hit record i that is not a miss (see [`chained_mean`]).
fn for_each_chained(
    hits: &[HitRecord],
    chains: &[ChainRecord],
    first_hit: u32,
    value: impl Fn(&HitRecord, Option<&ChainRecord>) -> Vec3,
    mut f: impl FnMut(usize, Vec3),
) {
    let mut chains = chains.iter().peekable();
    for (i, h) in hits.iter().enumerate() {
        let chain = chains.next_if(|c| c.hit == first_hit + i as u32);
        if !h.is_miss() {
            let v = value(h, chain);
            f(i, chain.map_or(v, |c| c.throughput() * v));
        }
    }
}

impl Lighting {
    /// All flags 0: nothing computed yet.
    pub fn new(cache: &Cache) -> Lighting {
        Lighting {
            state: vec![PointState::default(); cache.n_points()],
            inv_distances: vec![None; cache.n_points()],
            sample_irradiance: vec![Vec3::ZERO; cache.samples().len()],
            sample_fresh: vec![false; cache.samples().len()],
            lookup: HitLookup::default(),
            rotational_gradients: true,
            translational_gradients: true,
        }
    }

    /// The photon map changed: every cache point and sample must be recomputed before use.
    pub fn invalidate(&mut self) {
        for s in &mut self.state {
            s.irradiance.w = 0.0;
        }
        self.sample_fresh.fill(false);
    }

    /// Follows a change of its cache in `scene`: points whose sites moved (`moved`), hit
    /// records made anew (`changed_rays`, flat indices), points added, samples renumbered,
    /// R_k changed (a move, a fill of the cover it lost). Every flag is 0 (the gradients'
    /// limits follow R_k, and the samples' numbers changed); of the inverse distances kept,
    /// the moved points' are dropped and the new records' recomputed in place, so the rest —
    /// most of them, after a move — need not be read from the hit points again, and each is
    /// what a fresh lighting would compute (a relight equals the fresh lighting's, bit for
    /// bit).
    pub fn follow_cache_change(&mut self, scene: &Scene, cache: &Cache, moved: &[u32], changed_rays: &[u32]) {
        self.grow(cache);
        self.invalidate();
        for &k in moved {
            self.inv_distances[k as usize] = None;
        }
        let n = cache.gather_rays() as usize;
        for &j in changed_rays {
            let (k, i) = (j as usize / n, j as usize % n);
            if let Some(kept) = self.inv_distances[k].as_mut() {
                let chained = cache.chains_of(k as u32).binary_search_by_key(&j, |c| c.hit).is_ok();
                kept[i] =
                    first_surface_inv_distance(scene, &cache.hits()[j as usize], chained, cache.points()[k].position());
            }
        }
    }

    /// Makes room for cache points added after this lighting was created (flag 0).
    pub fn grow(&mut self, cache: &Cache) {
        self.state.resize(cache.n_points(), PointState::default());
        self.inv_distances.resize(cache.n_points(), None);
        self.sample_irradiance.resize(cache.samples().len(), Vec3::ZERO);
        self.sample_fresh.resize(cache.samples().len(), false);
    }

    #[inline]
    pub fn is_fresh(&self, point: u32) -> bool {
        self.state[point as usize].irradiance.w != 0.0
    }

    /// Irradiance of a cache point, W/m² (meaningful when fresh).
    #[inline]
    pub fn irradiance(&self, point: u32) -> Vec3 {
        self.state[point as usize].irradiance.truncate()
    }

    /// Irradiance (xyz, W/m²) and flag (w: 1 fresh, 0 stale) of a cache point.
    #[inline]
    pub fn state(&self, point: u32) -> Vec4 {
        self.state[point as usize].irradiance
    }

    /// The rotational gradient of a cache point's irradiance per colour channel, W/m² per
    /// radian (meaningful when fresh; zero without `rotational_gradients`).
    #[inline]
    pub fn rotation(&self, point: u32) -> &[Vec3; 3] {
        &self.state[point as usize].rotation
    }

    /// The translational gradient of a cache point's irradiance per colour channel, W/m³
    /// (meaningful when fresh; zero without `translational_gradients`).
    #[inline]
    pub fn translation(&self, point: u32) -> &[Vec3; 3] {
        &self.state[point as usize].translation
    }

    /// Cache points this lighting has a state for.
    pub fn n_points(&self) -> usize {
        self.state.len()
    }

    pub fn n_fresh(&self) -> usize {
        self.state.iter().filter(|s| s.irradiance.w != 0.0).count()
    }

    /// Recomputes every cache point.
    pub fn relight_all(&mut self, cache: &Cache, scene: &Scene, photons: &PhotonMap) -> RelightStats {
        let all: Vec<u32> = (0..cache.n_points() as u32).collect();
        self.relight(cache, scene, photons, &all)
    }

    /// Recomputes those of `points` whose flag is 0 (duplicates allowed), then sets their
    /// flags. Traces no ray.
    pub fn relight(&mut self, cache: &Cache, scene: &Scene, photons: &PhotonMap, points: &[u32]) -> RelightStats {
        // The stale points, each once, in ascending order.
        let mut stale: Vec<u32> = points.iter().copied().filter(|&k| !self.is_fresh(k)).collect();
        stale.sort_unstable();
        stale.dedup();
        let n = cache.gather_rays() as usize;
        let mut stats = RelightStats { points_relit: stale.len(), hits_read: stale.len() * n, ..Default::default() };
        if stale.is_empty() {
            return stats;
        }
        let (sample_irradiance, sample_fresh) = (&mut self.sample_irradiance, &mut self.sample_fresh);
        let sample_value = match self.lookup {
            HitLookup::Samples => {
                // The samples these points read that are not estimated yet, each once: marked
                // in a flag array (no sort), then listed in ascending order.
                let marks: Vec<AtomicBool> = (0..cache.samples().len()).map(|_| AtomicBool::new(false)).collect();
                stale.par_iter().for_each(|&k| {
                    for h in cache.hits_of(k) {
                        if h.sample != HitRecord::MISS && !sample_fresh[h.sample as usize] {
                            marks[h.sample as usize].store(true, Ordering::Relaxed);
                        }
                    }
                });
                let needed: Vec<u32> = marks
                    .iter()
                    .enumerate()
                    .filter(|(_, m)| m.load(Ordering::Relaxed))
                    .map(|(s, _)| s as u32)
                    .collect();
                stats.samples_estimated = needed.len();
                let estimates: Vec<Vec3> = needed
                    .par_iter()
                    .map(|&s| {
                        let sample = &cache.samples()[s as usize];
                        photons.irradiance(sample.position(), sample.normal())
                    })
                    .collect();
                for (&s, e) in needed.iter().zip(estimates) {
                    sample_irradiance[s as usize] = e;
                    sample_fresh[s as usize] = true;
                }
                true
            }
            HitLookup::Direct => false,
        };
        let sample_irradiance = &self.sample_irradiance;
        // ρ·E at hit record h of point k: from its sample, or the photon map at the hit.
        let value = |k: u32, h: &HitRecord, chain: Option<&ChainRecord>| {
            if sample_value {
                hit_albedo(scene, h) * sample_irradiance[h.sample as usize]
            } else {
                hit_albedo_irradiance(scene, photons, cache.points()[k as usize].position(), h, chain)
            }
        };
        let (rotational, translational) = (self.rotational_gradients, self.translational_gradients);
        let (pattern, table) = (cache.pattern(), cache.pattern().local_directions());
        let gradients = pattern.gradient_table();
        let known = &self.inv_distances;
        let values: Vec<(PointLighting, Option<Box<[f32]>>)> = stale
            .par_iter()
            .map(|&k| {
                let (hits, chains, first) = (cache.hits_of(k), cache.chains_of(k), k * n as u32);
                if !(rotational || translational) {
                    let irradiance = chained_mean(hits, chains, first, |h, c| value(k, h, c));
                    return (PointLighting { irradiance, ..Default::default() }, None);
                }
                let point = &cache.points()[k as usize];
                let site = cache.rest_site(scene, k as usize);
                let rays = GatherRays::leaving(scene, &site, &pattern, point.gather_seed, table.as_deref());
                let computed = (translational && known[k as usize].is_none()).then(|| {
                    first_surface_inv_distances(scene, hits, chains, first, point.position()).into_boxed_slice()
                });
                let inv_distances: &[f32] = match translational {
                    true => computed.as_deref().or(known[k as usize].as_deref()).unwrap_or_default(),
                    false => &[],
                };
                let mut lit =
                    chained_mean_and_gradients(hits, chains, first, &rays, &gradients, inv_distances, |h, c| {
                        value(k, h, c)
                    });
                if !rotational {
                    lit.rotation = [Vec3::ZERO; 3];
                }
                (lit, computed)
            })
            .collect();
        // E = (π/N) Σ L_i with L_i = (ρ_i/π) E_i, i.e. (1/N) Σ ρ_i E_i.
        for (&k, (lit, computed)) in stale.iter().zip(values) {
            if computed.is_some() {
                self.inv_distances[k as usize] = computed;
            }
            let finite =
                lit.irradiance.is_finite() && lit.rotation.iter().chain(&lit.translation).all(|r| r.is_finite());
            let lit = if finite { lit.limited(cache.points()[k as usize].r0) } else { PointLighting::default() };
            self.state[k as usize] = PointState {
                irradiance: lit.irradiance.extend(1.0),
                rotation: lit.rotation,
                translation: lit.translation,
            };
        }
        stats
    }
}
