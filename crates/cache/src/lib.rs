//! relume's extended irradiance cache (Yue, Onoue, Nishita, sec. 3).
//!
//! The principal types are [`Cache`] — cache points placed over the whole scene, each with the
//! hit records of its N gather rays, and the candidate index that finds the usable ones at a
//! point — and [`Lighting`], the cache's state under the current lights (each point's
//! irradiance and the paper's flag). A light move rebuilds the photon map, calls
//! [`Lighting::invalidate`], and the next frame relights only the cache points its pixels use,
//! from their hit records: **no ray is traced**.
//!
//! The bake ([`Cache::bake`]) needs no photon map at all: placement uses Ward's criterion,
//! which is geometric, so the baked cache is independent of the lights and of the view.
//! The baked file ([`file`]) stores it; `docs/FORMAT.md` documents the bytes.
//!
//! Depends on `geometry` and `photons`; knows nothing of frames, images or the CLI.
//!
//! ```
//! use cache::{BakeParams, Cache, Lighting};
//! let scene = geometry::builtin_scene("cornell-spheres").unwrap();
//! let bvh = geometry::Bvh::build(&scene);
//! let cache = Cache::bake(&scene, &bvh, &BakeParams::preview(), &|_, _, _| {}).unwrap();
//! let map = photons::PhotonMap::build(&scene, scene.lights(), &bvh, &photons::PhotonParams::default()).unwrap();
//! let mut lighting = Lighting::new(&cache);
//! lighting.relight_all(&cache, &scene, &map);
//! // Indirect irradiance on the floor, interpolated from usable cache points.
//! let e = cache.interpolate(&lighting, glam::Vec3::new(0.28, 0.0, 0.28), glam::Vec3::Y, cache.params().a_render);
//! assert!(e.is_some_and(|e| e.irradiance.min_element() > 0.0));
//! ```

pub mod file;
pub mod gather;
pub mod index;
pub mod moves;
pub mod neighbours;
pub mod placement;
pub mod point;
pub mod relight;
pub mod samples;
pub mod ward;

pub use gather::{GatherPattern, GatherSite};
pub use index::CandidateIndex;
pub use moves::{CoverFill, MoveStats, ObjectMove};
pub use point::{CachePoint, ChainRecord, HitRecord, SamplePoint};
pub use relight::{HitLookup, Lighting, RelightStats};
pub use ward::{harmonic_mean_distance, usable_weight, ward_weight};

use geometry::sampling::GatherOffset;
use geometry::{Bvh, Scene};
use glam::{IVec3, Vec3, Vec4};
use placement::{Candidate, Placement, PlacementCounts, PlacementParams};
use rayon::prelude::*;
use std::collections::HashMap;
use std::time::Instant;

/// Everything that decides a bake. Lengths are fractions of the scene extent (the diagonal
/// of its bounds) so one set of parameters fits scenes of any scale.
#[derive(Clone, Debug, PartialEq)]
pub struct BakeParams {
    /// N, gather rays per cache point.
    pub gather_rays: u32,
    pub gather_offset: GatherOffset,
    /// Rotate each point's gather pattern by a per-point random turn.
    pub rotate_pattern: bool,
    // The defaults (midpoint, not rotated) measured best in `cargo xtask bench cache`
    // (docs/CHOICES.md). The paper's i/N is kept as an option; its ray 0 grazes the surface
    // (handled, but it contributes nothing).
    /// Ward's threshold in the preprocess (smaller → more cache points).
    pub a_pre: f32,
    /// Ward's threshold when rendering (larger than `a_pre`, so every visible point finds
    /// usable cache points).
    pub a_render: f32,
    /// Seed points chosen automatically when `seeds` is empty.
    pub seed_points: u32,
    /// Seed points given by the user, m.
    pub seeds: Vec<Vec3>,
    /// Placement rays shot from each seed point.
    pub seed_rays: u32,
    /// Clamp of R_k = r0: [r_min, r_max] × extent.
    pub r_min_fraction: f32,
    pub r_max_fraction: f32,
    /// R_k's lower clamp follows the local features: r_min_fraction × the size of the
    /// smallest object near the point instead of × the scene's extent
    /// ([`placement::RadiusClamp`]). Off by default: measured no more accurate on any
    /// scene, halls and growing rooms included (docs/CHOICES.md).
    pub local_clamps: bool,
    /// Spacing of irradiance sample points × extent: the side of the coarsest cube that
    /// groups hit records into samples ([`samples::SampleGrid`]).
    pub sample_spacing_fraction: f32,
    /// Finer cubes for hits near their cache point beside an object small against the
    /// coarsest cube, each level half the one before ([`samples::SampleGrid::levels`]).
    pub sample_levels: u8,
    /// Points sampled by area for the coverage measure.
    pub coverage_samples: u32,
    /// Also `coverage_samples` coverage sites spread by triangle count (one on every
    /// triangle when there are fewer, [`placement::triangle_samples`]), so that fine detail
    /// is covered at the bake, not at the first frame that sees it.
    pub coverage_per_triangle: bool,
    /// Gather new cache points at the holes the coverage measure finds.
    pub fill_holes: bool,
    /// Lower each R_k to no more than its neighbours' plus their distance (Křivánek et al.
    /// 2006, [`neighbours`]), so that points grow denser towards contacts and creases
    /// instead of reaching across them. Not in the paper; on by default (docs/CHOICES.md).
    pub neighbour_clamping: bool,
}

/// [`BakeParams::sample_levels`] by default: cubes down to a quarter of the coarsest
/// (docs/CHOICES.md).
pub const SAMPLE_LEVELS: u8 = 2;
/// The most [`BakeParams::sample_levels`] a bake takes: cubes of 1/256 of the coarsest.
pub const MAX_SAMPLE_LEVELS: u8 = 8;

impl BakeParams {
    /// The cubes that key hit records to samples in a scene of this `extent` (m).
    pub fn sample_grid(&self, extent: f32) -> samples::SampleGrid {
        samples::SampleGrid { spacing: self.sample_spacing_fraction * extent, levels: self.sample_levels }
    }

    /// Whether a bake can take these parameters: at least one gather ray, positive finite
    /// thresholds, clamps (r_min ≤ r_max) and sample spacing, at most [`MAX_SAMPLE_LEVELS`].
    /// The one check for a bake and for a file's parameters.
    pub fn in_range(&self) -> bool {
        let ok = |x: f32| x.is_finite() && x > 0.0;
        self.gather_rays > 0
            && ok(self.a_pre)
            && ok(self.a_render)
            && ok(self.r_min_fraction)
            && ok(self.r_max_fraction)
            && self.r_min_fraction <= self.r_max_fraction
            && ok(self.sample_spacing_fraction)
            && self.sample_levels <= MAX_SAMPLE_LEVELS
    }

    /// The paper's setting: N = 200.
    pub fn paper() -> BakeParams {
        BakeParams {
            gather_rays: 200,
            gather_offset: GatherOffset::Midpoint,
            rotate_pattern: false,
            a_pre: 0.15,
            a_render: 0.3,
            seed_points: 8,
            seeds: Vec::new(),
            seed_rays: 4096,
            r_min_fraction: 0.02,
            r_max_fraction: 0.2,
            local_clamps: false,
            sample_spacing_fraction: 0.01,
            sample_levels: SAMPLE_LEVELS,
            coverage_samples: 100_000,
            coverage_per_triangle: true,
            fill_holes: true,
            neighbour_clamping: true,
        }
    }

    /// A quick bake for tests and previews: N = 64, fewer seed rays.
    pub fn preview() -> BakeParams {
        BakeParams { gather_rays: 64, seed_rays: 1024, seed_points: 4, coverage_samples: 4000, ..BakeParams::paper() }
    }
}

impl Default for BakeParams {
    fn default() -> Self {
        BakeParams::paper()
    }
}

/// Why a bake could not run.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BakeError {
    #[error("no seed point in free space was found inside the scene (give seed points explicitly)")]
    NoSeedPoints,
    #[error("the scene has no triangles")]
    EmptyScene,
    #[error("invalid bake parameters: {0}")]
    BadParams(String),
}

/// What a bake did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BakeReport {
    pub placement: PlacementCounts,
    pub seed_points: usize,
    /// Fraction of area-sampled surface points with no usable cache point at a_render,
    /// before and after filling holes.
    pub holes_before_fill: f32,
    pub holes_fraction: f32,
    pub bake_seconds: f64,
}

/// The baked extended irradiance cache.
///
/// **Invariants:** `hits.len() == points.len() × gather_rays`; every hit's triangle is a
/// scene triangle or [`HitRecord::MISS`], and its sample is in range (or MISS for a miss);
/// every candidate in the index names an existing point.
#[derive(Clone, Debug)]
pub struct Cache {
    /// Private: the hit records are sliced by `params.gather_rays` ([`Cache::hits_of`]).
    params: BakeParams,
    /// `Scene::fingerprint` of the scene baked.
    pub fingerprint: u64,
    /// The scene's extent when baked, m.
    pub extent: f32,
    points: Vec<CachePoint>,
    hits: Vec<HitRecord>,
    /// The specular chains of the hits that have one, sorted by hit index.
    chains: Vec<ChainRecord>,
    samples: Vec<SamplePoint>,
    index: CandidateIndex,
    /// The index's candidate lists with their points' data inline, in blocks of four
    /// (structure of arrays, so Ward's test runs on four candidates at once; derived, not
    /// stored). Slot s's blocks are `blocks[block_offsets[s]..block_offsets[s + 1]]`.
    blocks: Vec<Block4>,
    block_offsets: Vec<u32>,
    /// Per index slot, cache points added at render time ([`Cache::add_points`]) — the
    /// frozen lists stay untouched. Empty until the first addition. Saved caches keep such
    /// points but do not index them.
    extra: Vec<Vec<PackedCandidate>>,
    /// The samples' keys, built on the first [`Cache::add_points`].
    sample_keys: Option<samples::SampleKeys>,
    /// Where [`Cache::fill_lost_cover`] tests whether the surfaces near moved objects lost
    /// their cover: the same spots at every fill, drawn at the first move.
    densify_spots: Option<Vec<placement::SurfaceSpot>>,
    /// The objects moved since the last [`Cache::fill_lost_cover`], each with its world box
    /// before the first of those moves: around it and around the object's box now (grown by
    /// r_max), surfaces may be less covered than the bake's threshold.
    lost_cover_regions: Vec<(usize, geometry::Bounds)>,
    /// Per point, its gather site in its object's rest space: where its rays leave from,
    /// wherever the object is ([`geometry::Object::to_rest`]; the point itself while the
    /// object is at rest, as in every cache file).
    rest_sites: Vec<RestSite>,
    /// Per hit record, its ray's closest hit on its point's own object
    /// ([`gather::Gathered::own`]: found when the object had a BVH of its own, never stale,
    /// since it depends on the object's own shape alone); empty while none is known. A
    /// memo for moves, not part of what the cache says.
    own_hits: Vec<u32>,
    /// Per hit record, the world distance to its ray's first surface (m; infinite for a
    /// miss), NaN where not known yet; empty while none is known. A memo for moves: R_k of a
    /// point with some rays traced again reads its other rays' distances from here instead
    /// of testing their recorded triangles again (the same bits: the memo holds what that
    /// test or the trace gave).
    first_distances: Vec<f32>,
    /// Points `0..clamped_points` have their R_k clamped to one another's
    /// ([`neighbours`]); those after, added at render time since, keep their gathered
    /// radius (clamping them would change radii frames have interpolated with) until the
    /// next move clamps all.
    clamped_points: usize,
    pub report: BakeReport,
}

/// A cache point's gather site in its object's rest space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RestSite {
    /// m.
    pub position: Vec3,
    /// Unit shading normal, turned to the gathered side.
    pub normal: Vec3,
}

impl RestSite {
    pub(crate) fn of(site: &GatherSite) -> RestSite {
        RestSite { position: site.position, normal: site.shading_normal }
    }
}

/// A candidate added at render time, with what Ward's test needs.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PackedCandidate {
    position: Vec3,
    inv_r0: f32,
    normal: Vec3,
    id: u32,
}

/// Four candidates, field by field. Unused lanes have `id = u32::MAX` and a position at
/// infinity, which fails every test.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(16))]
struct Block4 {
    x: [f32; 4],
    y: [f32; 4],
    z: [f32; 4],
    nx: [f32; 4],
    ny: [f32; 4],
    nz: [f32; 4],
    inv_r0: [f32; 4],
    id: [u32; 4],
}

const EMPTY_LANE: u32 = u32::MAX;

fn pack(points: &[CachePoint], index: &CandidateIndex) -> (Vec<Block4>, Vec<u32>) {
    const EMPTY: Block4 = Block4 {
        x: [f32::INFINITY; 4],
        y: [f32::INFINITY; 4],
        z: [f32::INFINITY; 4],
        nx: [0.0; 4],
        ny: [0.0; 4],
        nz: [0.0; 4],
        inv_r0: [1.0; 4],
        id: [EMPTY_LANE; 4],
    };
    let n_slots = index.surface().len();
    // One allocation: block offsets first, then every slot fills its own blocks in parallel.
    let mut offsets = Vec::with_capacity(n_slots + 1);
    offsets.push(0u32);
    for s in 0..n_slots {
        let blocks = index.slot_range(s).len().div_ceil(4) as u32;
        offsets.push(offsets[s] + blocks);
    }
    let mut blocks = vec![EMPTY; *offsets.last().unwrap() as usize];
    let mut per_slot: Vec<(usize, &mut [Block4])> = Vec::with_capacity(n_slots);
    let mut rest = blocks.as_mut_slice();
    for s in 0..n_slots {
        let (mine, tail) = rest.split_at_mut((offsets[s + 1] - offsets[s]) as usize);
        per_slot.push((s, mine));
        rest = tail;
    }
    per_slot.into_par_iter().for_each(|(s, out)| {
        for (b, chunk) in out.iter_mut().zip(index.entries()[index.slot_range(s)].chunks(4)) {
            for (j, &id) in chunk.iter().enumerate() {
                let p = &points[id as usize];
                (b.x[j], b.y[j], b.z[j]) = (p.position[0], p.position[1], p.position[2]);
                (b.nx[j], b.ny[j], b.nz[j]) = (p.normal[0], p.normal[1], p.normal[2]);
                b.inv_r0[j] = 1.0 / p.r0;
                b.id[j] = id;
            }
        }
    });
    (blocks, offsets)
}

/// The packed candidates' 1/R_k (`blocks` and the `extra` lists) set from `points` again,
/// after R_k changed but the index's slots still hold each point where it may be usable.
fn refresh_packed_radii(points: &[CachePoint], blocks: &mut [Block4], extra: &mut [Vec<PackedCandidate>]) {
    blocks.par_iter_mut().for_each(|b| {
        for (inv_r0, &id) in b.inv_r0.iter_mut().zip(&b.id) {
            if id != EMPTY_LANE {
                *inv_r0 = 1.0 / points[id as usize].r0;
            }
        }
    });
    extra.par_iter_mut().flatten().for_each(|c| c.inv_r0 = 1.0 / points[c.id as usize].r0);
}

/// Ward's test (`ward::usable_weight_inv`) on the four candidates of a block at once, in
/// SIMD lanes (glam's `Vec4`). Returns the weights, 0 for lanes not usable.
#[inline(always)]
fn block_weights(b: &Block4, p: Vec3, n: Vec3, a: f32) -> Vec4 {
    let (bx, by, bz) = (Vec4::from_array(b.x), Vec4::from_array(b.y), Vec4::from_array(b.z));
    let (bnx, bny, bnz) = (Vec4::from_array(b.nx), Vec4::from_array(b.ny), Vec4::from_array(b.nz));
    let ir = Vec4::from_array(b.inv_r0);
    let (dx, dy, dz) = (Vec4::splat(p.x) - bx, Vec4::splat(p.y) - by, Vec4::splat(p.z) - bz);
    let scaled2 = (dx * dx + dy * dy + dz * dz) * (ir * ir);
    let c = Vec4::ONE - (bnx * n.x + bny * n.y + bnz * n.z);
    // √(1 − n·n_k), with the rounding of equal normals taken as zero (as `ward::normal_term`).
    let normal_term = Vec4::select(c.cmplt(Vec4::splat(1e-6)), Vec4::ZERO, c.max(Vec4::ZERO).sqrt());
    let error = scaled2.sqrt() + normal_term;
    let front = (dx * (bnx + n.x) + dy * (bny + n.y) + dz * (bnz + n.z)) * ir * 0.5;
    let usable = scaled2.cmplt(Vec4::splat(a * a)) & error.cmplt(Vec4::splat(a)) & front.cmpge(Vec4::splat(-0.01));
    // Zero error (a query exactly at a cache point) weighs f32::MAX, as the scalar test.
    let weight = Vec4::select(error.cmpgt(Vec4::ZERO), error.recip(), Vec4::splat(f32::MAX));
    Vec4::select(usable, weight, Vec4::ZERO)
}

/// A cache point's irradiance (xyz, W/m²) carried to the query with its gradients — turned
/// by the rotation `delta` (= n_k × n) and moved by `offset` (= p − p_k):
/// E_k + δ · ∇_r E_k + (p − p_k) · ∇_t E_k per channel, no lower than zero; and its flag (w).
#[inline(always)]
fn extrapolated_state(lighting: &Lighting, id: u32, delta: Vec3, offset: Vec3) -> Vec4 {
    let state = lighting.state(id);
    let ([r, g, b], [tr, tg, tb]) = (lighting.rotation(id), lighting.translation(id));
    let change =
        Vec3::new(delta.dot(*r) + offset.dot(*tr), delta.dot(*g) + offset.dot(*tg), delta.dot(*b) + offset.dot(*tb));
    (state.truncate() + change).max(Vec3::ZERO).extend(state.w)
}

/// What [`Cache::gather_usable`] summed at a point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Gathered {
    /// Σ w_k E_k over the usable points, W/m² (weighted).
    pub weighted_irradiance: Vec3,
    pub weight_sum: f32,
    pub n_used: u32,
    /// Some usable point's irradiance is not fresh (it needs a relight).
    pub stale: bool,
}

/// Where [`Cache::gather_usable`] records the cache points it used.
pub trait UsedPoints {
    fn mark(&mut self, point: u32, used: bool);
}

/// Records nothing.
impl UsedPoints for () {
    #[inline(always)]
    fn mark(&mut self, _: u32, _: bool) {}
}

/// One bit per cache point (`point / 64`, bit `point % 64`); the slice must cover every point.
impl UsedPoints for [u64] {
    #[inline(always)]
    fn mark(&mut self, point: u32, used: bool) {
        self[(point >> 6) as usize] |= (used as u64) << (point & 63);
    }
}

/// The result of interpolating at a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Interpolated {
    /// E(p) = Σ w_k E_k / Σ w_k, W/m².
    pub irradiance: Vec3,
    pub weight_sum: f32,
    pub n_used: u32,
}

/// Streams of the bake's random numbers.
const COVERAGE_STREAM: u64 = 0xc0fe;

impl Cache {
    /// The parameters the cache was baked with.
    pub fn params(&self) -> &BakeParams {
        &self.params
    }

    /// Places cache points over the whole scene and gathers at each (no photon map needed).
    /// `progress(stage, done, total)` reports long work.
    pub fn bake(
        scene: &Scene,
        bvh: &Bvh,
        params: &BakeParams,
        progress: &(dyn Fn(&str, usize, usize) + Sync),
    ) -> Result<Cache, BakeError> {
        let start = Instant::now();
        if scene.n_triangles() == 0 {
            return Err(BakeError::EmptyScene);
        }
        if !params.in_range() {
            return Err(BakeError::BadParams(format!("{params:?}")));
        }
        let extent = scene.bounds().extent();
        let mut placement = empty_placement(scene, bvh, placement_params(params, extent));

        let seeds = if params.seeds.is_empty() {
            placement::automatic_seed_points(scene, bvh, params.seed_points as usize)
        } else {
            params.seeds.clone()
        };
        if seeds.is_empty() {
            return Err(BakeError::NoSeedPoints);
        }
        let candidates = placement::placement_candidates(scene, bvh, &seeds, params.seed_rays);
        placement.run(&candidates, &|done, total| progress("placing", done, total));
        placement.clamp_to_neighbours();

        // Coverage, and filling the holes it finds. The holes' fraction is measured on the
        // sites sampled by area (a fraction of the surface); the sites of the triangles
        // only add where to fill.
        let mut coverage_sites = placement::area_samples(scene, params.coverage_samples as usize, COVERAGE_STREAM);
        let by_area = coverage_sites.len();
        if params.coverage_per_triangle {
            coverage_sites.extend(placement::triangle_samples(
                scene,
                params.coverage_samples as usize,
                COVERAGE_STREAM ^ 2,
            ));
        }
        let holes = |placement: &Placement| -> Vec<usize> {
            let a = placement.params.a_render;
            let flags: Vec<bool> = coverage_sites.par_iter().map(|s| !placement.covered(s, a)).collect();
            flags.iter().enumerate().filter(|(_, h)| **h).map(|(i, _)| i).collect()
        };
        let fraction = |ids: &[usize]| {
            if by_area == 0 { 0.0 } else { ids.iter().filter(|&&i| i < by_area).count() as f32 / by_area as f32 }
        };
        let mut hole_ids = holes(&placement);
        let holes_before_fill = fraction(&hole_ids);
        // Neighbour clamping lowers radii, which opens holes again: a few rounds.
        let rounds = if params.neighbour_clamping { FILL_ROUNDS } else { 1 };
        for _ in 0..rounds {
            if !params.fill_holes || hole_ids.is_empty() {
                break;
            }
            // The area's holes as placement places points (a_pre), then the triangles' as a
            // frame would fill them (a_render): fine detail gets the points the first frame
            // to see it would add, not the preprocess's density. A site gathered at once is
            // covered by its own point for good, so no seed is gathered twice.
            let first_seed = candidates.len() as u32;
            let fill = |ids: &mut dyn Iterator<Item = usize>| -> Vec<Candidate> {
                ids.map(|i| Candidate { site: coverage_sites[i], seed: first_seed + i as u32 }).collect()
            };
            let by_area_holes = fill(&mut hole_ids.iter().copied().filter(|&i| i < by_area));
            placement.run(&by_area_holes, &|done, total| progress("filling holes", done, total));
            let triangle_holes = fill(&mut hole_ids.iter().copied().filter(|&i| i >= by_area));
            let a_render = placement.params.a_render;
            placement.run_at(&triangle_holes, a_render, &|done, total| progress("covering detail", done, total));
            placement.clamp_to_neighbours();
            hole_ids = holes(&placement);
        }
        let holes_fraction = fraction(&hole_ids);

        let report = BakeReport { seed_points: seeds.len(), holes_before_fill, holes_fraction, ..Default::default() };
        Ok(Cache::from_placement(scene, placement, params.clone(), extent, report, start))
    }

    /// The cache a finished placement makes: its hits assigned to irradiance samples, its
    /// counts and the time since `start` in `report`.
    fn from_placement(
        scene: &Scene,
        placement: Placement,
        params: BakeParams,
        extent: f32,
        report: BakeReport,
        start: Instant,
    ) -> Cache {
        let placement_params = placement.params;
        let Placement { points, rest_sites, mut hits, chains, index, counts, .. } = placement;
        // The candidate lists of the radii the points ended with (placement's spheres were
        // those they came with, before their neighbours clamped them).
        let index = if placement_params.neighbour_clamping {
            frozen_index(scene, &placement_params, &points)
        } else {
            index.freeze()
        };
        let samples = samples::assign_samples(
            scene,
            &points,
            &mut hits,
            &chains,
            params.gather_rays as usize,
            params.sample_grid(extent),
        );
        let report = BakeReport { placement: counts, bake_seconds: start.elapsed().as_secs_f64(), ..report };
        let fingerprint = scene.fingerprint();
        let mut cache = Cache::from_parts(params, fingerprint, extent, points, hits, chains, samples, index, report);
        cache.rest_sites = rest_sites;
        cache
    }

    pub fn n_points(&self) -> usize {
        self.points.len()
    }

    /// How many points, from the first, have R_k clamped to one another's (the rest were
    /// added at render time since the bake or the last move).
    pub fn clamped_points(&self) -> usize {
        self.clamped_points
    }

    /// Sets how many points have clamped radii (a loaded file's, checked by the loader).
    pub(crate) fn set_clamped_points(&mut self, n: usize) {
        self.clamped_points = n.min(self.points.len());
    }
    pub fn gather_rays(&self) -> u32 {
        self.params.gather_rays
    }
    pub fn points(&self) -> &[CachePoint] {
        &self.points
    }
    pub fn hits(&self) -> &[HitRecord] {
        &self.hits
    }
    /// The N hit records of cache point `k`.
    #[inline]
    pub fn hits_of(&self, k: u32) -> &[HitRecord] {
        let n = self.params.gather_rays as usize;
        &self.hits[k as usize * n..(k as usize + 1) * n]
    }
    /// Every hit record's specular chain, for the hits that have one, sorted by hit index.
    pub fn chains(&self) -> &[ChainRecord] {
        &self.chains
    }
    /// The specular chains of cache point `k`'s hit records (`hit` is the flat index,
    /// k·N + i).
    #[inline]
    pub fn chains_of(&self, k: u32) -> &[ChainRecord] {
        let n = self.params.gather_rays;
        let (first, end) = (k * n, (k + 1) * n);
        let start = self.chains.partition_point(|c| c.hit < first);
        let len = self.chains[start..].partition_point(|c| c.hit < end);
        &self.chains[start..start + len]
    }
    pub fn samples(&self) -> &[SamplePoint] {
        &self.samples
    }
    pub fn index(&self) -> &CandidateIndex {
        &self.index
    }

    /// Calls `visit(k, w_k)` for every cache point usable at (p, n) with threshold `a`.
    #[inline]
    pub fn for_each_usable(&self, p: Vec3, n: Vec3, a: f32, mut visit: impl FnMut(u32, f32)) {
        let Some(slot) = self.index.slot(p) else { return };
        let blocks = &self.blocks[self.block_offsets[slot] as usize..self.block_offsets[slot + 1] as usize];
        for b in blocks {
            let w = block_weights(b, p, n, a);
            let mask = w.cmpgt(Vec4::ZERO).bitmask();
            if mask != 0 {
                for (j, (&id, w)) in b.id.iter().zip(w.to_array()).enumerate() {
                    if mask & (1 << j) != 0 {
                        visit(id, w);
                    }
                }
            }
        }
        for c in self.extra.get(slot).map_or(&[][..], Vec::as_slice) {
            if let Some(w) = ward::usable_weight_inv(p, n, c.position, c.normal, c.inv_r0, a) {
                visit(c.id, w);
            }
        }
    }

    /// Whether some cache point is usable at `site` with threshold `a`.
    pub fn covered(&self, site: &GatherSite, a: f32) -> bool {
        let mut covered = false;
        self.for_each_usable(site.position, site.shading_normal, a, |_, _| covered = true);
        covered
    }

    /// Ward interpolation of the irradiance at (p, n) from the usable, fresh cache points;
    /// `None` where no point is usable (a hole) or a usable point is not fresh.
    pub fn interpolate(&self, lighting: &Lighting, p: Vec3, n: Vec3, a: f32) -> Option<Interpolated> {
        let g = self.gather_usable(lighting, p, n, a, &mut ());
        (g.n_used > 0 && !g.stale).then(|| Interpolated {
            irradiance: g.weighted_irradiance / g.weight_sum,
            weight_sum: g.weight_sum,
            n_used: g.n_used,
        })
    }

    /// Whether a point added at render time with id `since` or later (still in the extra
    /// lists) is usable at (p, n) with threshold `a`: whether an interpolation there made
    /// before those points were added is out of date.
    pub fn added_point_usable(&self, p: Vec3, n: Vec3, a: f32, since: u32) -> bool {
        let Some(slot) = self.index.slot(p) else { return false };
        self.extra.get(slot).is_some_and(|extra| {
            extra
                .iter()
                .any(|c| c.id >= since && ward::usable_weight_inv(p, n, c.position, c.normal, c.inv_r0, a).is_some())
        })
    }

    /// Σ w_k E_k and Σ w_k over the cache points usable at (p, n) with threshold `a`, marking
    /// each in `used` (see [`UsedPoints`]). The inner loop over a block's four lanes has no
    /// data-dependent branch: unusable lanes weigh 0.
    #[inline]
    pub fn gather_usable(
        &self,
        lighting: &Lighting,
        p: Vec3,
        n: Vec3,
        a: f32,
        used: &mut (impl UsedPoints + ?Sized),
    ) -> Gathered {
        let mut g = Gathered::default();
        let Some(slot) = self.index.slot(p) else { return g };
        let blocks = &self.blocks[self.block_offsets[slot] as usize..self.block_offsets[slot + 1] as usize];
        let last = lighting.n_points().saturating_sub(1) as u32;
        let (mut sum, mut weights, mut count, mut stale) = (Vec4::ZERO, Vec4::ZERO, 0u32, false);
        for b in blocks {
            let w = block_weights(b, p, n, a);
            let usable = w.cmpgt(Vec4::ZERO);
            let mask = usable.bitmask();
            if mask == 0 {
                continue;
            }
            // An exact hit on a cache point has w = MAX; keep the sum finite.
            let w = w.min(Vec4::splat(1e30));
            // The rotation turning each lane's normal to n, δ = n_k × n, and the offset p − p_k.
            let (bnx, bny, bnz) = (Vec4::from_array(b.nx), Vec4::from_array(b.ny), Vec4::from_array(b.nz));
            let (rx, ry, rz) = (bny * n.z - bnz * n.y, bnz * n.x - bnx * n.z, bnx * n.y - bny * n.x);
            let (dx, dy, dz) = (
                Vec4::splat(p.x) - Vec4::from_array(b.x),
                Vec4::splat(p.y) - Vec4::from_array(b.y),
                Vec4::splat(p.z) - Vec4::from_array(b.z),
            );
            for j in 0..4 {
                // Empty lanes (id u32::MAX) read a valid state and weigh 0 (their position is
                // not finite: no gradient is applied to them).
                let id = b.id[j].min(last);
                let lane_usable = mask & (1 << j) != 0;
                let state = if lane_usable {
                    extrapolated_state(lighting, id, Vec3::new(rx[j], ry[j], rz[j]), Vec3::new(dx[j], dy[j], dz[j]))
                } else {
                    lighting.state(id)
                };
                used.mark(id, lane_usable);
                stale |= lane_usable & (state.w == 0.0);
                sum += state * w[j];
            }
            weights += w;
            count += mask.count_ones();
        }
        g.weighted_irradiance = sum.truncate();
        g.weight_sum = weights.element_sum();
        g.n_used = count;
        g.stale = stale;
        for c in self.extra.get(slot).map_or(&[][..], Vec::as_slice) {
            if let Some(w) = ward::usable_weight_inv(p, n, c.position, c.normal, c.inv_r0, a) {
                let state = extrapolated_state(lighting, c.id, c.normal.cross(n), p - c.position);
                used.mark(c.id, true);
                g.stale |= state.w == 0.0;
                let w = w.min(1e30);
                g.weighted_irradiance += state.truncate() * w;
                g.weight_sum += w;
                g.n_used += 1;
            }
        }
        g
    }

    /// Fraction of `n_samples` surface points (uniform by area, fixed stream) with no usable
    /// cache point at threshold `a`.
    pub fn holes_fraction(&self, scene: &Scene, n_samples: usize, a: f32) -> f32 {
        let sites = placement::area_samples(scene, n_samples, COVERAGE_STREAM ^ 1);
        if sites.is_empty() {
            return 0.0;
        }
        let holes = sites.par_iter().filter(|s| {
            let mut found = false;
            self.for_each_usable(s.position, s.shading_normal, a, |_, _| found = true);
            !found
        });
        holes.count() as f32 / sites.len() as f32
    }

    /// The same cache points with their gather rays traced again (what Ward's method must do
    /// after a light move, and the reference of the relight identity).
    pub fn regather(&self, scene: &Scene, bvh: &Bvh) -> Cache {
        self.regather_with(scene, bvh, self.placement_params().pattern)
    }

    /// The same cache points gathered again with another gather pattern (N, offset,
    /// rotation): the measurement of which pattern to bake with (`cargo xtask bench cache`).
    pub fn regather_with(&self, scene: &Scene, bvh: &Bvh, pattern: GatherPattern) -> Cache {
        let params = BakeParams {
            gather_rays: pattern.n,
            gather_offset: pattern.offset,
            rotate_pattern: pattern.rotate,
            ..self.params.clone()
        };
        let gathered: Vec<gather::Gathered> = self
            .points
            .par_iter()
            .enumerate()
            .map(|(k, point)| {
                gather::gather_at_rest(scene, bvh, &self.rest_site(scene, k), &pattern, point.gather_seed)
            })
            .collect();
        let (mut hits, mut chains) = (Vec::with_capacity(self.points.len() * pattern.n as usize), Vec::new());
        for g in gathered {
            placement::push_chains(&mut chains, hits.len() as u32, &g.chains);
            hits.extend(g.hits);
        }
        let samples = samples::assign_samples(
            scene,
            &self.points,
            &mut hits,
            &chains,
            params.gather_rays as usize,
            params.sample_grid(self.extent),
        );
        Cache { hits, chains, samples, params, ..self.clone() }
    }

    /// Fills holes at render time: new cache points at `sites` (in pixel order) until every
    /// site has a usable point at `a_render`, or `budget` points were added.
    ///
    /// A hole is usually many pixels on a surface that one or a few points cover, so sites
    /// are neither gathered one by one nor all at once (thousands of gathers for a hundred
    /// points). Rounds instead: the still uncovered sites (checked
    /// in parallel) are thinned to a Poisson-disk set in pixel order — a site is taken unless
    /// one already taken lies within the round's spacing and faces the same way — whose
    /// gathers run in parallel; the points are then added in that order, each only where
    /// the points added before it leave its site uncovered. The spacing starts at
    /// a·r_max/2 and halves each round down to a·r/2 for the smallest lower clamp r, within
    /// which a new point always covers its neighbour's site. Every round covers at
    /// least its first site, so the rounds end; the result depends only on `sites`' order,
    /// not on the thread count. The frozen candidate lists are not rebuilt: new points go to
    /// per-slot extra lists. A [`Lighting`] must then [`Lighting::grow`].
    pub fn add_points(&mut self, scene: &Scene, bvh: &Bvh, sites: &[GatherSite], budget: usize) -> HoleFill {
        let a = self.params.a_render;
        self.add_points_at(scene, bvh, sites, budget, a)
    }

    /// [`Cache::add_points`] with Ward's threshold `a` (the bake's `a_pre` places points as
    /// densely as the bake did).
    pub fn add_points_at(&mut self, scene: &Scene, bvh: &Bvh, sites: &[GatherSite], budget: usize, a: f32) -> HoleFill {
        let before = self.points.len();
        let n = self.params.gather_rays as usize;
        let params = self.placement_params();
        // Seeds past every bake candidate, one per site.
        let first_seed = (u32::MAX / 2).wrapping_add(before as u32);
        if self.extra.is_empty() {
            self.extra = vec![Vec::new(); self.index.surface().len()];
        }
        let (mut new_hits, mut new_chains, mut new_own) = (Vec::new(), Vec::new(), Vec::new());
        let mut gathered_sites = 0;
        let mut uncovered: Vec<usize> = (0..sites.len()).collect();
        let mut spacing = 0.5 * a * params.clamp.r_max;
        let min_spacing = 0.5 * a * params.clamp.smallest_lower();
        while self.points.len() - before < budget {
            let cache = &*self;
            uncovered = uncovered.into_par_iter().filter(|&i| !cache.covered(&sites[i], a)).collect();
            if uncovered.is_empty() {
                break;
            }
            let taken = poisson_disk(sites, &uncovered, spacing, budget - (self.points.len() - before));
            gathered_sites += taken.len();
            let gathered: Vec<gather::Gathered> = taken
                .par_iter()
                .map(|&i| gather::gather(scene, bvh, &sites[i], &params.pattern, first_seed.wrapping_add(i as u32)))
                .collect();
            for (&i, g) in taken.iter().zip(gathered) {
                if self.covered(&sites[i], a) {
                    continue;
                }
                // Not clamped to its neighbours: that would change theirs, which frames
                // have interpolated with (the next move or bake clamps it).
                let r0 = params.clamp.radius_of(&g);
                let id = self.points.len() as u32;
                // Where the point is: its rest-space site carried into the world (the site
                // itself at rest).
                let site = &g.site;
                let point = CachePoint {
                    position: site.position.to_array(),
                    normal: site.shading_normal.to_array(),
                    r0,
                    r_gathered: r0,
                    gather_seed: first_seed.wrapping_add(i as u32),
                    triangle: site.triangle,
                };
                self.points.push(point);
                self.rest_sites.push(RestSite::of(&g.rest_site));
                placement::push_chains(&mut new_chains, (self.hits.len() + new_hits.len()) as u32, &g.chains);
                new_hits.extend(g.hits);
                new_own.extend(g.own);
                let packed =
                    PackedCandidate { position: site.position, inv_r0: 1.0 / r0, normal: site.shading_normal, id };
                let extra = &mut self.extra;
                self.index.for_each_slot_within(site.position, params.a_render * r0, |slot| extra[slot].push(packed));
            }
            spacing = (0.5 * spacing).max(min_spacing);
        }
        // New hits read existing samples where there are some, else new ones (appended).
        let grid = self.params.sample_grid(self.extent);
        let keys = self.sample_keys.get_or_insert_with(|| samples::sample_keys(&self.samples, grid));
        let first_hit = self.hits.len() as u32;
        samples::assign_samples_to(
            scene,
            &self.points[before..],
            &mut new_hits,
            (first_hit, &new_chains),
            n,
            grid,
            keys,
            &mut self.samples,
        );
        let first_hit = self.hits.len();
        self.hits.extend(new_hits);
        self.chains.extend(new_chains);
        self.remember_own(first_hit, &new_own);
        HoleFill { added: self.points.len() - before, gathered: gathered_sites }
    }

    fn placement_params(&self) -> PlacementParams {
        placement_params(&self.params, self.extent)
    }

    /// The gather-direction pattern of every cache point.
    pub fn pattern(&self) -> GatherPattern {
        self.placement_params().pattern
    }

    /// Where point `k` gathers from, in its object's rest space (its rays are
    /// [`gather::GatherRays::leaving`] it): position and normals, turned to its gathered
    /// side.
    pub fn rest_site(&self, scene: &Scene, k: usize) -> GatherSite {
        let rest = &self.rest_sites[k];
        GatherSite::at_rest(scene, rest.position, rest.normal, self.points[k].triangle)
    }

    /// Notes the own-object hits of hit records `first..` ([`Cache::own_hits`]).
    fn remember_own(&mut self, first: usize, own: &[u32]) {
        if self.own_hits.is_empty() && own.iter().all(|&o| o == gather::OWN_UNKNOWN) {
            return;
        }
        self.own_hits.resize(self.hits.len(), gather::OWN_UNKNOWN);
        self.own_hits[first..first + own.len()].copy_from_slice(own);
    }

    /// Notes the first-surface distances of hit records `first..` ([`Cache::first_distances`]).
    fn remember_distances(&mut self, first: usize, distances: &[f32]) {
        if self.first_distances.len() < first + distances.len() {
            self.first_distances.resize(self.hits.len().max(first + distances.len()), f32::NAN);
        }
        self.first_distances[first..first + distances.len()].copy_from_slice(distances);
    }

    /// Hit record `h`'s first-surface distance, if known ([`Cache::first_distances`]).
    fn first_distance(&self, h: usize) -> Option<f32> {
        self.first_distances.get(h).copied().filter(|d| !d.is_nan())
    }

    /// Hit record `h`'s own-object hit code ([`gather::OWN_UNKNOWN`] when not known).
    fn own_hit(&self, h: usize) -> u32 {
        self.own_hits.get(h).copied().unwrap_or(gather::OWN_UNKNOWN)
    }

    /// Ward's own method, the baseline: a cache filled from one view's visible points
    /// (`sites`, in pixel order), with a single threshold `params.a_render`, and no
    /// placement over the rest of the scene. After a light move it must [`Cache::regather`].
    pub fn ward_screen_space(scene: &Scene, bvh: &Bvh, params: &BakeParams, sites: &[GatherSite]) -> Cache {
        let start = Instant::now();
        let extent = scene.bounds().extent();
        // Ward's method has one threshold.
        let single = BakeParams { a_pre: params.a_render, ..params.clone() };
        let mut placement = empty_placement(scene, bvh, placement_params(&single, extent));
        let candidates: Vec<Candidate> =
            sites.iter().enumerate().map(|(i, &site)| Candidate { site, seed: i as u32 }).collect();
        placement.run(&candidates, &|_, _| {});
        Cache::from_placement(scene, placement, single, extent, BakeReport::default(), start)
    }

    /// Builds a cache from its parts (the bake, the file loader); the parts' invariants are
    /// the caller's to check.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_parts(
        params: BakeParams,
        fingerprint: u64,
        extent: f32,
        points: Vec<CachePoint>,
        hits: Vec<HitRecord>,
        chains: Vec<ChainRecord>,
        samples: Vec<SamplePoint>,
        index: CandidateIndex,
        report: BakeReport,
    ) -> Cache {
        let (blocks, block_offsets) = pack(&points, &index);
        let rest_sites = points.iter().map(|p| RestSite { position: p.position(), normal: p.normal() }).collect();
        let n_points = points.len();
        Cache {
            params,
            fingerprint,
            extent,
            points,
            hits,
            chains,
            samples,
            index,
            blocks,
            block_offsets,
            extra: Vec::new(),
            sample_keys: None,
            densify_spots: None,
            lost_cover_regions: Vec::new(),
            rest_sites,
            own_hits: Vec::new(),
            first_distances: Vec::new(),
            clamped_points: n_points,
            report,
        }
    }
}

/// What [`Cache::add_points`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HoleFill {
    /// Cache points added.
    pub added: usize,
    /// Sites gathered (each traces `gather_rays` rays); at least `added`.
    pub gathered: usize,
}

/// Of the sites `candidates` (indices into `sites`, in order), those taken in order when a
/// site is skipped if one taken before it lies within `spacing` with a normal within 60° of
/// its own; at most `limit`. A hash grid of cells `spacing` wide holds the taken sites.
fn poisson_disk(sites: &[GatherSite], candidates: &[usize], spacing: f32, limit: usize) -> Vec<usize> {
    let cell = |p: Vec3| (p / spacing).floor().as_ivec3();
    let mut grid: HashMap<IVec3, Vec<usize>> = HashMap::new();
    let mut taken = Vec::new();
    for &i in candidates {
        if taken.len() >= limit {
            break;
        }
        let site = &sites[i];
        let c = cell(site.position);
        let near = (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                (-1..=1).any(|dz| {
                    grid.get(&(c + IVec3::new(dx, dy, dz))).is_some_and(|cell| {
                        cell.iter().any(|&j| {
                            let other = &sites[j];
                            other.position.distance_squared(site.position) < spacing * spacing
                                && other.shading_normal.dot(site.shading_normal) > 0.5
                        })
                    })
                })
            })
        });
        if !near {
            grid.entry(c).or_default().push(i);
            taken.push(i);
        }
    }
    taken
}

/// What placement needs from the bake parameters, for a scene of `extent` m.
fn placement_params(params: &BakeParams, extent: f32) -> PlacementParams {
    PlacementParams {
        pattern: GatherPattern { n: params.gather_rays, offset: params.gather_offset, rotate: params.rotate_pattern },
        a_pre: params.a_pre,
        a_render: params.a_render.max(params.a_pre),
        clamp: placement::RadiusClamp {
            r_min: params.r_min_fraction * extent,
            local_fraction: params.local_clamps.then_some(params.r_min_fraction),
            r_max: params.r_max_fraction * extent,
        },
        neighbour_clamping: params.neighbour_clamping,
    }
}

/// Rounds of hole filling at the bake when neighbour clamping re-opens holes.
pub(crate) const FILL_ROUNDS: usize = 4;

/// Edge of the index's voxels in units of the smallest sphere of influence.
const VOXEL_PER_MIN_INFLUENCE: f32 = 2.0;

/// A placement with no points yet, over the scene's surface voxels.
fn empty_placement<'a>(scene: &'a Scene, bvh: &'a Bvh, params: PlacementParams) -> Placement<'a> {
    let index = empty_index(scene, &params);
    Placement::new(scene, bvh, params, index)
}

/// The candidate index of `points` over the scene's surfaces, as inserting them one by one
/// makes it (built at once, [`index::GrowingIndex::freeze_with`]).
fn frozen_index(scene: &Scene, params: &PlacementParams, points: &[CachePoint]) -> CandidateIndex {
    let spheres: Vec<_> =
        points.iter().enumerate().map(|(id, p)| (id as u32, p.position(), params.a_render * p.r0)).collect();
    empty_index(scene, params).freeze_with(&spheres)
}

/// An empty candidate index over the scene's surfaces.
fn empty_index(scene: &Scene, params: &PlacementParams) -> index::GrowingIndex {
    let b = scene.bounds();
    // Voxels of twice the smallest sphere of influence (a_render · r_min), the fastest
    // lookups measured (docs/CHOICES.md).
    let grid = index::VoxelGrid::new(b.min, b.max, VOXEL_PER_MIN_INFLUENCE * params.a_render * params.clamp.r_min);
    let surface = index::surface_voxels(scene, &grid);
    index::GrowingIndex::new(grid, surface)
}
