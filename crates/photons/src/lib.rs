//! relume's photon layer: emission from every light kind, photon tracing, and the grid
//! photon map whose density estimates give the radiance a gather ray finds where it lands.
//!
//! The principal type is [`PhotonMap`]: [`PhotonMap::build`] emits and traces photons for the
//! scene's current lights and sorts them into a [`PhotonGrid`]; [`PhotonMap::irradiance`] is
//! the density estimate E = Σ Φ_p / (π r²) in W/m², which a caller turns into reflected
//! radiance L = (ρ/π)·E at a diffuse point. The map is rebuilt whenever a light changes, so
//! its rebuild time is the floor of a light-move frame.
//!
//! A **global** map stores every diffuse hit (direct included: a gather ray's hit reads
//! direct + indirect from it). A **caustic** map (paths L S+ D) is built only when the scene
//! has a specular material; otherwise it is skipped and the report says so.
//!
//! Deterministic: photon i draws from `Rng::for_index(seed, i)` and batches are joined in
//! photon order, so the map is bit-identical whatever the thread count.
//!
//! Depends on `geometry` only; knows nothing of caches or images.
//!
//! ```
//! use photons::{PhotonMap, PhotonParams};
//! let scene = geometry::builtin_scene("cornell-spheres").unwrap();
//! let bvh = geometry::Bvh::build(&scene);
//! let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 20_000, ..Default::default() }).unwrap();
//! assert!(map.report.stored_global > 20_000);
//! // The floor under the light is lit: E > 0 W/m².
//! let e = map.irradiance(glam::Vec3::new(0.28, 0.0, 0.28), glam::Vec3::Y);
//! assert!(e.min_element() > 0.0);
//! ```

pub mod emit;
pub mod grid;
pub mod trace;

use emit::SourceKey;
pub use emit::{Emission, EmitError, EmittedPhoton};
pub use grid::{Neighbours, Photon, PhotonGrid};
pub use trace::PathStats;

use geometry::sampling::Rng;
use geometry::{Bvh, Lights, Scene};
use glam::{Vec2, Vec3};
use rayon::prelude::*;
use std::f32::consts::PI;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// Whether to build a caustic map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CausticMode {
    /// Only when the scene has a specular material (the default: leave out what the scene
    /// does not need).
    #[default]
    Auto,
    Off,
}

/// Parameters of a photon map build.
#[derive(Clone, Debug, PartialEq)]
pub struct PhotonParams {
    /// Photons emitted from all lights together (allocated by power).
    pub emitted: usize,
    /// Bounces after which a path is stopped; the flux it still carried is reported.
    pub max_bounces: u32,
    /// Seed of the photon sequences; photon i uses `Rng::for_index(seed, i)`.
    pub seed: u64,
    pub caustics: CausticMode,
    /// Photons of the caustic pass (with a caustic map): aimed at the mirrors and glass
    /// (`caustic_photons`), each traced on only if its first hit is one of them, stored in
    /// the caustic map only. A caustic is light from the few photons that meet a specular
    /// object first, so an aimed pass resolves it many times better than the main photons
    /// would (those then store no caustic photons): on scene c, 6,500 aimed candidates give
    /// 5,800 caustic photons, where 100,000 emitted like the main pass gave 6,000
    /// (docs/CHOICES.md). 0: caustic photons come from the main pass.
    pub caustic_candidates: usize,
    /// Seed of the caustic pass's photon sequences, beside `seed` (xored into it): a map
    /// built again with another takes the main pass's photons from the previous map and
    /// traces an independent caustic map (a frame at rest averages one per pass).
    pub caustic_seed: u64,
    /// Density-estimate parameters; `None` derives them from the scene's surface area and the
    /// number of photons stored ([`EstimateParams::for_scene`]).
    pub estimate: Option<EstimateParams>,
    /// The density estimate's kernel where `estimate` is `None`.
    pub filter: Filter,
}

impl Default for PhotonParams {
    fn default() -> Self {
        PhotonParams {
            emitted: 40_000,
            max_bounces: 1024,
            seed: 0x9e37_79b9,
            caustics: CausticMode::Auto,
            caustic_candidates: 6_500,
            caustic_seed: 0,
            estimate: None,
            filter: Filter::Hull,
        }
    }
}

/// The kernel of the density estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Filter {
    /// Every photon in the disk weighs the same: E = Σ Φ / (π r²).
    Box,
    /// Jensen's cone filter: w = 1 − d/(k r), normalised by (1 − 2/(3k)) so a uniform density
    /// is estimated without bias; sharper edges (caustics) at more variance. k ≥ 1.
    Cone { k: f32 },
    /// Every photon weighs the same, over the area the photons cover instead of the whole
    /// disk: E = c_m Σ Φ / A, A the area of the convex hull of the m = k − 1 photons inside
    /// the disk and the query point, mapped to the query's tangent plane by Lambert's
    /// azimuthal equal-area projection (areas of a sphere kept, as the box's π r² keeps
    /// them), c_m what makes it unbiased for photons uniform around the query
    /// ([`hull_calibration`]). Where part of the disk
    /// holds no surface that faces like the query's — within r of a wall's edge or corner,
    /// or of a contact — the box estimate divides by area that cannot receive photons (half
    /// the disk at a straight edge: 50% low, a quarter at a corner: 75% low); the hull
    /// measures the area the photons came from. The query point is part of the hull, so the
    /// estimate still falls off away from where the photons are (at a shadow's edge the
    /// light does too; without it the hull would carry the lit side's density into the
    /// shadow), and photons spread all around the query or over a surface that is not flat
    /// keep the box ([`lopsided`], [`HULL_MIN_COS`]): photons
    /// uniform up to a straight edge are estimated 10% low at the edge, 18% at a corner
    /// (`hull_estimate_is_unbiased_up_to_edges_and_corners`). At most 4× the
    /// box estimate (a quarter disk); with fewer than k photons within `max_radius`, the box
    /// estimate. Not for a caustic map, where a caustic's edge is sharp and the hull spreads
    /// its full strength towards it (scene c's moving frame: block bias 3.6% → 6.9%), and
    /// not where shadows are many and photons plenty (the renderer's map at rest,
    /// docs/CHOICES.md).
    Hull,
}

/// How the density estimate gathers photons: the k nearest within `max_radius`.
///
/// The bias/variance trade-off: the estimate averages flux over a disk of radius r (the k-th
/// neighbour's distance), so a larger `k` lowers the noise (relative standard deviation
/// ≈ 1/√k) but blurs light over a larger disk — bias where irradiance changes within r, and
/// underestimates near edges and corners, where part of the disk lies off the surface. A
/// larger `max_radius` keeps k photons in dim regions at the price of more blur there; where
/// fewer than k photons lie within it, the estimate uses `max_radius` and is noisier.
/// Photons are only counted when their surface faces like the query's (`min_cos`), which
/// keeps light from leaking through thin walls and around corners; on a curved or finely
/// detailed surface the test also drops photons of the surface itself (the disk's area is
/// still counted), so a strict test darkens it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimateParams {
    pub k: usize,
    /// m.
    pub max_radius: f32,
    pub filter: Filter,
    /// Minimum cosine between a photon's surface normal and the query normal.
    pub min_cos: f32,
}

impl EstimateParams {
    /// k = 24, photons within 60° of the query's normal (cos 0.5), `max_radius` twice the
    /// radius that holds k photons at the scene's mean photon density (`n_stored` photons over
    /// `surface_area` m²), and the hull's area ([`Filter::Hull`]). Chosen against the
    /// path-traced references (`cargo xtask stages`, docs/CHOICES.md): with k = 64 and 45°
    /// the dragon of scene b came out 1.9% too dark; with the estimate unbiased (the k-th
    /// photon left out) smaller k blurs less; the hull's area takes most of the moving
    /// frames' darkening along edges and contacts away (scene b's moving frame: mean 0.987 →
    /// 0.990; [`PhotonParams::filter`] picks the kernel of a map's estimate).
    pub fn for_scene(surface_area: f32, n_stored: usize) -> EstimateParams {
        EstimateParams::for_scene_k(surface_area, n_stored, 24)
    }

    /// [`EstimateParams::for_scene`] with `k` photons per estimate.
    pub fn for_scene_k(surface_area: f32, n_stored: usize, k: usize) -> EstimateParams {
        let density = n_stored.max(1) as f32 / surface_area.max(f32::MIN_POSITIVE);
        let radius_for_k = (k as f32 / (PI * density)).sqrt();
        // The hull's calibration found here, once per k, not in the first estimate.
        hull_calibration(k.saturating_sub(1));
        EstimateParams { k, max_radius: 2.0 * radius_for_k, filter: Filter::Hull, min_cos: 0.5 }
    }
}

/// Whether the caustic map was built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CausticStatus {
    Built,
    /// The scene has no specular material: no L S+ D path exists.
    SkippedNoSpecular,
    Off,
}

/// What a build did, for the user and the benchmarks.
#[derive(Clone, Debug, PartialEq)]
pub struct PhotonReport {
    pub emitted: usize,
    /// Of the photons emitted (main and caustic pass), those taken from the previous map
    /// instead of being traced (their light had not changed).
    pub photons_reused: usize,
    pub stored_global: usize,
    pub stored_caustic: usize,
    pub caustic: CausticStatus,
    pub paths: PathStats,
    /// Power of the lights, W (RGB).
    pub total_power: Vec3,
    /// Power of emitters too small to receive a photon, W (RGB).
    pub unrepresented_power: Vec3,
    pub trace_ms: f64,
    pub build_ms: f64,
}

/// The photon maps for the scene's current lights.
#[derive(Clone, Debug)]
pub struct PhotonMap {
    /// Shared with the map a rebuild took all its main photons from.
    pub global: Arc<PhotonGrid>,
    pub caustic: Option<PhotonGrid>,
    pub estimate: EstimateParams,
    pub report: PhotonReport,
    /// The photons per source, for a rebuild that reuses them.
    traced: Traced,
}

/// Photons per parallel batch: fixed, so batch boundaries (and the joined order) never
/// depend on the thread count.
const BATCH: usize = 512;

/// Whether `cancel` is raised.
fn cancelled(cancel: Option<&AtomicBool>) -> bool {
    cancel.is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed))
}

/// Seed stream of the caustic pass (xored into `PhotonParams::seed`).
const CAUSTIC_STREAM: u64 = 0x6361_7573_7469_6373; // "caustics"

/// Seed stream of the caustic pass's photons that cannot be aimed.
const UNAIMED_STREAM: u64 = 0x756e_6169_6d65_6421; // "unaimed!"

/// A caustic candidate that cannot be aimed (a directional light, or a light inside the
/// sphere of a mirror or glass, a large mirror or window) is emitted as this many photons of
/// that share of its flux: about the aimed candidates' yield of caustic photons over the
/// unaimed ones' on scene c (90% against 6.6%), so the pass resolves such a caustic as it
/// resolves the others.
const UNAIMED_SPLIT: usize = 14;

/// Past this many objects holding mirrors or glass, the caustic pass traces every candidate's
/// first ray instead of testing it against their boxes first.
const MAX_SPECULAR_BOXES: usize = 32;

/// Per object holding mirror or glass triangles, the world box of those triangles, grown by
/// a margin far above the slab test's rounding (a ray that meets one of them first enters its
/// box), and a sphere holding them (centred on the box, as wide as their farthest vertex):
/// what the caustic pass tests its photons against and aims them at. Empty when there are
/// more than [`MAX_SPECULAR_BOXES`] such objects.
fn specular_bounds(scene: &Scene) -> (Vec<geometry::Bounds>, Vec<emit::Target>) {
    let margin = 1e-5 * scene.bounds().extent();
    let (mut boxes, mut targets) = (Vec::new(), Vec::new());
    for o in scene.objects() {
        let specular = || o.triangles.clone().filter(|&t| scene.material(t).specular != geometry::Specular::None);
        let b = geometry::Bounds::from_points(specular().flat_map(|t| scene.vertices(t)));
        if !b.is_empty() {
            let grown = b.grown(margin + 1e-6 * b.min.abs().max(b.max.abs()).max_element());
            let centre = b.center();
            let reach = specular().flat_map(|t| scene.vertices(t)).map(|v| v.distance(centre)).fold(0.0, f32::max);
            // Grown like the box: a ray that meets a vertex's triangle enters the sphere.
            let radius = reach + (grown.max - b.max).max_element();
            boxes.push(grown);
            targets.push(emit::Target { centre, radius });
        }
    }
    if boxes.len() > MAX_SPECULAR_BOXES { (Vec::new(), Vec::new()) } else { (boxes, targets) }
}

/// The photons one source of an emission plan stored (global and caustic) and its paths'
/// statistics, kept with the map so that a rebuild traces only the sources that changed.
#[derive(Clone, Debug)]
struct TracedSource {
    key: SourceKey,
    global: Arc<[Photon]>,
    caustic: Arc<[Photon]>,
    stats: PathStats,
    /// Taken from the previous map by the build that made this one.
    reused: bool,
}

/// What a map's photons were traced from, beside the lights: the scene's generation and the
/// parameters that make the paths.
#[derive(Clone, Debug, PartialEq)]
struct Provenance {
    scene: u64,
    seed: u64,
    max_bounces: u32,
    caustics: CausticStatus,
    caustic_pass: bool,
}

/// Every source's photons, of the main pass and of the caustic pass.
#[derive(Clone, Debug)]
struct Traced {
    provenance: Provenance,
    /// [`PhotonParams::caustic_seed`] of the caustic pass.
    caustic_seed: u64,
    main: Vec<TracedSource>,
    caustic_pass: Vec<TracedSource>,
}

/// Traces photon `index` into `global` and `caustic`.
type TraceOne<'a> = dyn Fn(usize, &mut Vec<Photon>, &mut Vec<Photon>, &mut PathStats) + Sync + 'a;

/// The photons of every source of `emission`: those whose key `kept` holds are taken from
/// it, the others traced by `trace_one` in parallel batches of [`BATCH`] indices (each photon
/// seeded by its index, so neither the batches nor the threads change a photon). `None` when
/// `cancel` is raised.
fn trace_sources(
    emission: &Emission,
    kept: &[TracedSource],
    cancel: Option<&AtomicBool>,
    trace_one: &TraceOne,
) -> Option<Vec<TracedSource>> {
    let keys: Vec<SourceKey> = emission.sources().collect();
    let reused: Vec<Option<&TracedSource>> = keys.iter().map(|k| kept.iter().find(|t| t.key == *k)).collect();
    // The batches of the sources to trace, as (source, indices).
    let batches: Vec<(usize, std::ops::Range<usize>)> = keys
        .iter()
        .enumerate()
        .filter(|(s, _)| reused[*s].is_none())
        .flat_map(|(s, k)| k.photons.clone().step_by(BATCH).map(move |b| (s, b..(b + BATCH).min(k.photons.end))))
        .collect();
    let traced: Vec<(Vec<Photon>, Vec<Photon>, PathStats)> = batches
        .par_iter()
        .map(|(_, range)| {
            let (mut global, mut caustic, mut stats) =
                (Vec::with_capacity(BATCH * 3), Vec::new(), PathStats::default());
            if !cancelled(cancel) {
                for i in range.clone() {
                    trace_one(i, &mut global, &mut caustic, &mut stats);
                }
            }
            (global, caustic, stats)
        })
        .collect();
    if cancelled(cancel) {
        return None;
    }
    let mut traced = batches.iter().map(|b| b.0).zip(traced).peekable();
    let sources = keys
        .into_iter()
        .zip(reused)
        .enumerate()
        .map(|(s, (key, reused))| match reused {
            Some(t) => TracedSource { reused: true, ..t.clone() },
            None => {
                let (mut global, mut caustic, mut stats) = (Vec::new(), Vec::new(), PathStats::default());
                while let Some((_, (g, c, st))) = traced.next_if(|(source, _)| *source == s) {
                    global.extend_from_slice(&g);
                    caustic.extend_from_slice(&c);
                    stats.add(&st);
                }
                TracedSource { key, global: global.into(), caustic: caustic.into(), stats, reused: false }
            }
        })
        .collect();
    Some(sources)
}

/// The caustic pass: `params.caustic_candidates` photons from an emission plan of that many
/// (so each carries its light's power over that count), aimed at the spheres holding the
/// scene's mirrors and glass ([`specular_bounds`], [`Emission::emit_aimed`]: drawn from the
/// cones they subtend, the flux weighted by the light's own density there over the cones';
/// one that cannot be aimed is split in [`UNAIMED_SPLIT`] photons emitted as the main pass
/// emits). Those whose first hit is specular are traced on, and their L S+ D hits are the
/// caustic map. Unbiased: a ray that meets a mirror or glass first lies in its sphere's cone,
/// and a photon whose first hit is diffuse can never be a caustic photon, so dropping it
/// after one ray loses nothing. A candidate whose ray enters no mirror's or glass's box is
/// dropped without tracing that ray, and a path kept ends at its first diffuse hit. Aimed,
/// about 90% of scene c's candidates meet a sphere first, against 6.6% emitted as the main
/// pass emits. Sources `kept` holds are not traced again.
fn caustic_photons(
    scene: &Scene,
    lights: &Lights,
    bvh: &Bvh,
    params: &PhotonParams,
    kept: &[TracedSource],
    cancel: Option<&AtomicBool>,
) -> Result<Option<Vec<TracedSource>>, EmitError> {
    let emission = Emission::plan(scene, lights, params.caustic_candidates)?;
    let (boxes, targets) = specular_bounds(scene);
    let may_meet_specular = |ray: &geometry::Ray| boxes.is_empty() || boxes.iter().any(|b| b.ray_entry(ray).is_some());
    let trace_one = |i: usize, _: &mut Vec<Photon>, caustic: &mut Vec<Photon>, stats: &mut PathStats| {
        let mut rng = Rng::for_index(params.seed ^ params.caustic_seed ^ CAUSTIC_STREAM, i as u64);
        let mut trace = |photon: emit::EmittedPhoton, rng: &mut Rng| {
            let first_specular = photon.flux.max_element() > 0.0
                && may_meet_specular(&photon.ray)
                && bvh
                    .closest_hit(&photon.ray)
                    .is_some_and(|hit| scene.material(hit.triangle).specular != geometry::Specular::None);
            if first_specular {
                let (ray, flux, bounces) = (photon.ray, photon.flux, params.max_bounces);
                trace::trace_photon(scene, bvh, ray, flux, rng, bounces, None, Some(caustic), stats);
            }
        };
        match emission.emit_aimed(scene, bvh, i, &mut rng, &targets) {
            Some(photon) => trace(photon, &mut rng),
            // Emitted as the main pass emits, in UNAIMED_SPLIT photons of that share of its flux.
            None => {
                for m in 0..UNAIMED_SPLIT {
                    let mut rng = Rng::for_index(
                        params.seed ^ params.caustic_seed ^ UNAIMED_STREAM,
                        (i * UNAIMED_SPLIT + m) as u64,
                    );
                    let mut photon = emission.emit(scene, bvh, i, &mut rng);
                    photon.flux /= UNAIMED_SPLIT as f32;
                    trace(photon, &mut rng);
                }
            }
        }
    };
    Ok(trace_sources(&emission, kept, cancel, &trace_one))
}

impl PhotonMap {
    /// Emits `params.emitted` photons from `lights` and the scene's emissive surfaces and
    /// traces them.
    pub fn build(scene: &Scene, lights: &Lights, bvh: &Bvh, params: &PhotonParams) -> Result<PhotonMap, EmitError> {
        Ok(PhotonMap::build_cancellable(scene, lights, bvh, params, None, None)?.expect("not cancellable"))
    }

    /// [`PhotonMap::build`], giving up (`Ok(None)`) when `cancel` is raised: each batch of
    /// photons checks it before it is traced. With `previous` (a map of the same scene, not
    /// moved or changed since), the photons of every light that is as it was there (the
    /// scene's emissive triangles count as one) are taken from it instead of being traced
    /// again: the same photons, so the same map, bit for bit.
    pub fn build_cancellable(
        scene: &Scene,
        lights: &Lights,
        bvh: &Bvh,
        params: &PhotonParams,
        previous: Option<&PhotonMap>,
        cancel: Option<&AtomicBool>,
    ) -> Result<Option<PhotonMap>, EmitError> {
        let start = Instant::now();
        let emission = Emission::plan(scene, lights, params.emitted)?;
        let caustic_status = match params.caustics {
            CausticMode::Off => CausticStatus::Off,
            CausticMode::Auto if scene.has_specular() => CausticStatus::Built,
            CausticMode::Auto => CausticStatus::SkippedNoSpecular,
        };
        let with_caustics = caustic_status == CausticStatus::Built;
        let caustic_pass = with_caustics && params.caustic_candidates > 0;
        let provenance = Provenance {
            scene: scene.generation(),
            seed: params.seed,
            max_bounces: params.max_bounces,
            caustics: caustic_status,
            caustic_pass,
        };
        let kept = previous.map(|p| &p.traced).filter(|t| t.provenance == provenance);
        let trace_one = |i: usize, global: &mut Vec<Photon>, caustic: &mut Vec<Photon>, stats: &mut PathStats| {
            let mut rng = Rng::for_index(params.seed, i as u64);
            let photon = emission.emit(scene, bvh, i, &mut rng);
            let caustic_out = if with_caustics && !caustic_pass { Some(caustic) } else { None };
            let (ray, flux, bounces) = (photon.ray, photon.flux, params.max_bounces);
            trace::trace_photon(scene, bvh, ray, flux, &mut rng, bounces, Some(global), caustic_out, stats);
        };
        let Some(main) = trace_sources(&emission, kept.map_or(&[], |k| &k.main), cancel, &trace_one) else {
            return Ok(None);
        };
        let caustic_sources = match caustic_pass {
            true => match caustic_photons(
                scene,
                lights,
                bvh,
                params,
                kept.filter(|k| k.caustic_seed == params.caustic_seed).map_or(&[], |k| &k.caustic_pass),
                cancel,
            )? {
                Some(sources) => sources,
                None => return Ok(None),
            },
            false => Vec::new(),
        };
        // Every main photon taken from `previous` (the same photons in the same order): its
        // global grid is this map's too, shared rather than built again (a rebuild for
        // another caustic seed).
        let n_global: usize = main.iter().map(|s| s.global.len()).sum();
        let estimate = params.estimate.unwrap_or_else(|| EstimateParams {
            filter: params.filter,
            ..EstimateParams::for_scene(scene.surface_area(), n_global)
        });
        let same_global = previous
            .filter(|p| kept.is_some() && main.iter().all(|s| s.reused) && p.estimate == estimate)
            .map(|p| Arc::clone(&p.global));
        let mut stats = PathStats::default();
        let mut global = Vec::with_capacity(if same_global.is_some() { 0 } else { n_global });
        let mut caustic = Vec::new();
        for s in &main {
            if same_global.is_none() {
                global.extend_from_slice(&s.global);
            }
            caustic.extend_from_slice(&s.caustic);
            stats.add(&s.stats);
        }
        if caustic_pass {
            caustic = caustic_sources.iter().flat_map(|s| s.caustic.iter().copied()).collect();
        }
        let photons_reused =
            main.iter().chain(&caustic_sources).filter(|s| s.reused).map(|s| s.key.photons.len()).sum();
        let trace_ms = start.elapsed().as_secs_f64() * 1e3;

        let start = Instant::now();
        let global_grid =
            same_global.unwrap_or_else(|| Arc::new(PhotonGrid::build(&global, 0.5 * estimate.max_radius)));
        let caustic_grid = with_caustics.then(|| PhotonGrid::build(&caustic, 0.5 * estimate.max_radius));
        let build_ms = start.elapsed().as_secs_f64() * 1e3;
        let report = PhotonReport {
            emitted: emission.n_photons(),
            photons_reused,
            stored_global: global_grid.len(),
            stored_caustic: caustic_grid.as_ref().map_or(0, |g| g.len()),
            caustic: caustic_status,
            paths: stats,
            total_power: emission.total_power,
            unrepresented_power: emission.unrepresented_power,
            trace_ms,
            build_ms,
        };
        let traced = Traced { provenance, caustic_seed: params.caustic_seed, main, caustic_pass: caustic_sources };
        Ok(Some(PhotonMap { global: global_grid, caustic: caustic_grid, estimate, report, traced }))
    }

    /// Whether its caustic map comes from an aimed caustic pass
    /// ([`PhotonParams::caustic_candidates`]), which [`PhotonParams::caustic_seed`] reseeds.
    pub fn has_caustic_pass(&self) -> bool {
        self.traced.provenance.caustic_pass
    }

    /// Irradiance E at surface point `p` with unit normal `n` (turned to the side being
    /// lit), estimated from the global map, W/m². Reflected radiance is (ρ/π)·E.
    #[inline]
    pub fn irradiance(&self, p: Vec3, n: Vec3) -> Vec3 {
        density_estimate(&self.global, p, n, &self.estimate)
    }

    /// Irradiance from caustic paths (L S+ D) only, W/m²; zero without a caustic map.
    pub fn caustic_irradiance(&self, p: Vec3, n: Vec3) -> Vec3 {
        let estimate = match self.estimate.filter {
            Filter::Hull => EstimateParams { filter: Filter::Box, ..self.estimate },
            _ => self.estimate,
        };
        self.caustic.as_ref().map_or(Vec3::ZERO, |c| density_estimate(c, p, n, &estimate))
    }
}

/// E = Σ w_p Φ_p / (norm · π r²) over the photons inside the disk of the k nearest, W/m².
pub fn density_estimate(grid: &PhotonGrid, p: Vec3, n: Vec3, params: &EstimateParams) -> Vec3 {
    thread_local! {
        static FOUND: std::cell::RefCell<Vec<(f32, u32)>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    FOUND.with_borrow_mut(|found| density_estimate_with(grid, p, n, params, found))
}

/// [`density_estimate`] with a caller-owned scratch buffer.
pub fn density_estimate_with(
    grid: &PhotonGrid,
    p: Vec3,
    n: Vec3,
    params: &EstimateParams,
    found: &mut Vec<(f32, u32)>,
) -> Vec3 {
    let r2 = grid.k_nearest_into(p, n, params.k, params.max_radius, params.min_cos, found);
    if found.is_empty() || r2 <= 0.0 {
        return Vec3::ZERO;
    }
    // When the k-th nearest photon sets the radius, it lies on the disk's edge and is left
    // out: (k − 1) / (π r_k²) is the unbiased k-nearest density (Loftsgaarden & Quesenberry
    // 1965), k / (π r_k²) is high by k / (k − 1) — 2% at k = 48, the bias that grew with the
    // photon count as the blur that offset it shrank (docs/CHOICES.md). Within `max_radius`
    // with fewer than k photons, every photon is inside.
    let inside = |d2: f32| found.len() < params.k || d2 < r2;
    match params.filter {
        Filter::Box => {
            let sum: Vec3 = found.iter().filter(|x| inside(x.0)).map(|&(_, i)| grid.flux(i)).sum();
            sum / (PI * r2)
        }
        Filter::Hull => {
            let (mut sum, mut offsets, mut m, mut flat) = (Vec3::ZERO, Vec3::ZERO, 0, true);
            for &(_, i) in found.iter().filter(|x| inside(x.0)) {
                (sum, offsets, m) = (sum + grid.flux(i), offsets + (grid.position(i) - p), m + 1);
                flat &= grid.normal(i).dot(n) >= HULL_MIN_COS;
            }
            let calibration = (found.len() >= params.k).then(|| hull_calibration(params.k - 1)).flatten();
            let (Some(c), true) = (calibration, flat && lopsided(offsets - n * offsets.dot(n), m, r2)) else {
                return sum / (PI * r2);
            };
            let frame = geometry::sampling::Frame::from_normal(n);
            // Lambert's azimuthal equal-area map of the photon around the query: its direction
            // on the tangent plane, at its distance; on a sphere it keeps areas (the cap
            // within chord r has the area π r²), so a curved surface is not shrunk to its
            // projection.
            let on_plane = |&(d2, i): &(f32, u32)| {
                let d = grid.position(i) - p;
                let q = Vec2::new(d.dot(frame.tangent), d.dot(frame.bitangent));
                q * (d2 / q.length_squared()).sqrt().min(1e6)
            };
            let area = HULL_SCRATCH.with_borrow_mut(|(points, hull)| {
                points.clear();
                points.extend(found.iter().filter(|x| inside(x.0)).map(on_plane));
                points.push(Vec2::ZERO);
                hull_area(points, hull)
            });
            sum * (c / area).min(4.0 / (PI * r2))
        }
        Filter::Cone { k } => {
            let k = k.max(1.0);
            let r = r2.sqrt();
            let sum: Vec3 =
                found.iter().filter(|x| inside(x.0)).map(|&(d2, i)| grid.flux(i) * (1.0 - d2.sqrt() / (k * r))).sum();
            sum / ((1.0 - 2.0 / (3.0 * k)) * PI * r2)
        }
    }
}

thread_local! {
    /// [`Filter::Hull`]'s points and hull.
    static HULL_SCRATCH: std::cell::RefCell<(Vec<Vec2>, Vec<Vec2>)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// The area of the convex hull of `points` (Andrew's monotone chain; `points` is sorted, `hull`
/// scratch), m² for points in m; 0 for fewer than three points not on a line.
fn hull_area(points: &mut [Vec2], hull: &mut Vec<Vec2>) -> f32 {
    points.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    hull.clear();
    // The lower chain left to right, then the upper one back; each drops its last point (the
    // other chain's first).
    for pass in [false, true] {
        let start = hull.len();
        let mut add = |q: Vec2| {
            while hull.len() >= start + 2
                && (hull[hull.len() - 1] - hull[hull.len() - 2]).perp_dot(q - hull[hull.len() - 2]) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        };
        if pass {
            points.iter().rev().for_each(|&q| add(q));
        } else {
            points.iter().for_each(|&q| add(q));
        }
        hull.pop();
    }
    let m = hull.len();
    if m < 3 {
        return 0.0;
    }
    0.5 * (0..m).map(|i| hull[i].perp_dot(hull[(i + 1) % m])).sum::<f32>().abs()
}

/// Whether m photons, whose offsets from the query sum to `offsets` along the surface, lie
/// off to one side of it: their centroid further from the query than twice its standard
/// deviation for photons uniform in the disk of squared radius `r2` (r / (2√m) along each
/// axis). Only then does [`Filter::Hull`] measure their hull; photons all around the query
/// cover the disk, and the box's area is exact there and adds no noise (the hull's spread
/// about its mean is a fifth more than the box's at k = 24). The gate reads the photons'
/// positions around the query only, which for a uniform density do not depend on the
/// radius: the box estimates it keeps are unbiased, and the hull's calibration is taken
/// over the point sets it passes.
fn lopsided(offsets: Vec3, m: usize, r2: f32) -> bool {
    let m = m as f32;
    (offsets / m).length_squared() * m > r2
}

/// The least cosine between the query's normal and every photon's for [`Filter::Hull`] to
/// measure the photons' hull (8°): on a flat neighbourhood — a wall, a floor up to its edges,
/// corners and contacts — the hull is the area the photons came from; on a finely detailed
/// or thin surface (a dragon's scales and claws, where photons are few against the detail)
/// the photons accepted by the normal test cover more surface than their map shows, and the
/// hull would make it bright (hall-64 at rest with the hull on every surface: mean 1.010 →
/// 1.019), so such neighbourhoods keep the
/// box.
const HULL_MIN_COS: f32 = 0.99;

/// Photon counts up to which [`hull_calibration`] is known.
const MAX_HULL_PHOTONS: usize = 256;

/// c_m of [`Filter::Hull`] for m photons: 1 / (π E[1/H_m | lopsided]), H_m the area of the
/// hull of m points uniform in a unit disk and its centre, over the point sets [`lopsided`]
/// passes. Given the disk's radius r (the k-th photon's distance), the m photons inside are
/// uniform in it for a uniform density, independently of r, so E[c_m Σ Φ / (r² H_m) |
/// lopsided] = m Φ / (π r²), the unbiased box estimate's mean. Found once per m by 2^17
/// deterministic Monte Carlo trials (about 2^14 of them lopsided: the mean to about 0.2%;
/// 43 ms on 2 threads, when [`EstimateParams::for_scene_k`] first plans an estimate of that
/// k); `None` for m < 3 or m > [`MAX_HULL_PHOTONS`].
fn hull_calibration(m: usize) -> Option<f32> {
    static CALIBRATION: [std::sync::OnceLock<f32>; MAX_HULL_PHOTONS + 1] =
        [const { std::sync::OnceLock::new() }; MAX_HULL_PHOTONS + 1];
    let cell = CALIBRATION.get(m).filter(|_| m >= 3)?;
    Some(*cell.get_or_init(|| {
        let trials = 1u64 << 17;
        // Summed in trial order, so the figure does not depend on the threads.
        let inverse_areas: Vec<Option<f64>> = (0..trials)
            .into_par_iter()
            .map_init(
                || (Vec::new(), Vec::new()),
                |(points, hull), trial| {
                    let mut rng = Rng::for_index(HULL_CALIBRATION_STREAM ^ m as u64, trial);
                    points.clear();
                    points.extend((0..m).map(|_| {
                        let (r, phi) = (rng.next_f32().sqrt(), 2.0 * PI * rng.next_f32());
                        Vec2::new(r * phi.cos(), r * phi.sin())
                    }));
                    let offsets = points.iter().copied().sum::<Vec2>().extend(0.0);
                    if !lopsided(offsets, m, 1.0) {
                        return None;
                    }
                    points.push(Vec2::ZERO);
                    Some(1.0 / hull_area(points, hull).max(1e-6) as f64)
                },
            )
            .collect();
        let (n, sum) = inverse_areas.iter().flatten().fold((0u32, 0.0), |(n, s), x| (n + 1, s + x));
        (n as f64 / (std::f64::consts::PI * sum)) as f32
    }))
}

/// The random stream of [`hull_calibration`]'s trials.
const HULL_CALIBRATION_STREAM: u64 = 0x4011_ca11;

#[cfg(test)]
mod tests {
    use super::*;
    use grid::{Photon, PhotonGrid};

    /// The caustic pass drops candidates whose ray enters no specular box untraced, and aims
    /// them at the spheres: every emitted ray that meets a mirror or glass first does enter
    /// its box and its sphere (scene c: a mirror and a glass sphere under an area light).
    #[test]
    fn rays_meeting_mirrors_or_glass_first_enter_their_boxes_and_spheres() {
        let scene = geometry::builtin_scene("cornell-specular").unwrap();
        let bvh = Bvh::build(&scene);
        let (boxes, targets) = specular_bounds(&scene);
        assert_eq!((boxes.len(), targets.len()), (2, 2));
        let n = 40_000;
        let emission = Emission::plan(&scene, scene.lights(), n).unwrap();
        let mut specular_first = 0;
        for i in 0..n {
            let photon = emission.emit(&scene, &bvh, i, &mut Rng::for_index(3, i as u64));
            let hit = bvh.closest_hit(&photon.ray);
            if let Some(h) = hit.filter(|h| scene.material(h.triangle).specular != geometry::Specular::None) {
                specular_first += 1;
                assert!(boxes.iter().any(|b| b.ray_entry(&photon.ray).is_some()), "photon {i}");
                let at = photon.ray.origin + photon.ray.direction * h.t;
                assert!(targets.iter().any(|t| t.centre.distance(at) <= t.radius), "photon {i}");
            }
        }
        // About 6% of them.
        assert!(specular_first > n / 40, "{specular_first}");
    }

    /// Aimed at the spheres, the caustic pass carries the light the unaimed one does: the
    /// caustic map's flux, and its irradiance over the floor under the glass sphere, agree
    /// within their noise (scene c).
    #[test]
    fn aimed_caustic_photons_carry_the_unaimed_ones_light() {
        let scene = geometry::builtin_scene("cornell-specular").unwrap();
        let bvh = Bvh::build(&scene);
        let (boxes, targets) = specular_bounds(&scene);
        let n = 200_000;
        let emission = Emission::plan(&scene, scene.lights(), n).unwrap();
        // Σ flux of the photons whose first hit is specular: what the caustic paths start with.
        let first_specular_flux = |aim: &[emit::Target]| -> (Vec3, usize) {
            (0..n)
                .into_par_iter()
                .map(|i| {
                    let mut rng = Rng::for_index(5, i as u64);
                    let photon = match aim {
                        [] => emission.emit(&scene, &bvh, i, &mut rng),
                        targets => emission
                            .emit_aimed(&scene, &bvh, i, &mut rng, targets)
                            .expect("the panel is outside the spheres"),
                    };
                    let hits = photon.flux.max_element() > 0.0
                        && boxes.iter().any(|b| b.ray_entry(&photon.ray).is_some())
                        && bvh
                            .closest_hit(&photon.ray)
                            .is_some_and(|h| scene.material(h.triangle).specular != geometry::Specular::None);
                    if hits { (photon.flux, 1) } else { (Vec3::ZERO, 0) }
                })
                .reduce(|| (Vec3::ZERO, 0), |a, b| (a.0 + b.0, a.1 + b.1))
        };
        let (unaimed, n_unaimed) = first_specular_flux(&[]);
        let (aimed, n_aimed) = first_specular_flux(&targets);
        assert!(n_aimed > 4 * n_unaimed, "aimed {n_aimed}, unaimed {n_unaimed} meet a sphere first");
        // The unaimed estimate's relative noise is about 1/√n_unaimed (1%).
        let relative = ((aimed - unaimed).abs() / unaimed).max_element();
        assert!(relative < 0.03, "aimed {aimed}, unaimed {unaimed}");
    }

    #[test]
    fn hull_area_of_known_shapes() {
        let (mut hull, v) = (Vec::new(), |x, y| Vec2::new(x, y));
        // A unit square with points inside and on its edges.
        let mut square = [v(0., 0.), v(1., 0.), v(0.5, 0.5), v(1., 1.), v(0., 1.), v(0.5, 0.), v(0.2, 0.7)];
        assert_eq!(hull_area(&mut square, &mut hull), 1.0);
        assert_eq!(hull_area(&mut [v(0., 0.), v(2., 0.), v(0., 1.)], &mut hull), 1.0);
        assert_eq!(hull_area(&mut [v(0., 0.), v(1., 1.), v(2., 2.)], &mut hull), 0.0);
        assert_eq!(hull_area(&mut [v(3., 1.)], &mut hull), 0.0);
    }

    /// Photons of 1 W each, uniform on 400 separate square tiles (0.1 m, 0.05 m apart): the
    /// hull's estimate is the density inside a tile and close to it at the middle of its
    /// edges and at its corners (a half and a quarter of the disk on the tile), where the box
    /// estimate is a half and a quarter of it; averaged over four spots of each kind on every
    /// tile.
    #[test]
    fn hull_estimate_is_unbiased_up_to_edges_and_corners() {
        let (tiles, side, pitch, per_tile) = (20, 0.1f32, 0.15f32, 1000);
        let tile_corner = |t: usize| Vec3::new((t % tiles) as f32, 0.0, (t / tiles) as f32) * pitch;
        let photons: Vec<Photon> = (0..tiles * tiles * per_tile)
            .map(|i| {
                let mut rng = Rng::for_index(11, i as u64);
                let position = tile_corner(i / per_tile) + Vec3::new(rng.next_f32(), 0.0, rng.next_f32()) * side;
                Photon { position, normal: Vec3::Y, flux: Vec3::ONE }
            })
            .collect();
        let density = per_tile as f64 / (side * side) as f64;
        let hull = EstimateParams { k: 24, max_radius: 0.04, filter: Filter::Hull, min_cos: 0.5 };
        let boxed = EstimateParams { filter: Filter::Box, ..hull };
        let grid = PhotonGrid::build(&photons, 0.5 * hull.max_radius);
        let mean = |params: &EstimateParams, spots: &[[f32; 2]]| {
            let sum: f64 = (0..tiles * tiles)
                .flat_map(|t| spots.iter().map(move |s| tile_corner(t) + Vec3::new(s[0], 0.0, s[1]) * side))
                .map(|p| density_estimate(&grid, p, Vec3::Y, params).x as f64)
                .sum();
            sum / (tiles * tiles * spots.len()) as f64 / density
        };
        let inside = [[0.35, 0.35], [0.65, 0.35], [0.35, 0.65], [0.65, 0.65]];
        let edges = [[0.0, 0.5], [1.0, 0.5], [0.5, 0.0], [0.5, 1.0]];
        let corners = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]];
        // The query point is part of the hull, which therefore reaches past the photons to
        // the tile's edge, and the few sets at an edge that do not look lopsided keep the
        // box: 10% and 18% low there, against 50% and 75% in the box.
        for (spots, area, low) in [(inside, 1.0, 0.02), (edges, 0.5, 0.14), (corners, 0.25, 0.22)] {
            let (h, b) = (mean(&hull, &spots), mean(&boxed, &spots));
            assert!(h > 1.0 - low && h < 1.02, "hull at {spots:?}: {h}");
            assert!((b - area).abs() < 0.02, "box at {spots:?}: {b}");
        }
    }

    /// Photons of 1 W each, uniform on the unit square: the density estimate's mean over the
    /// inner square equals the density, not k / (k − 1) times it.
    #[test]
    fn k_nearest_estimate_is_unbiased_on_a_uniform_density() {
        let n = 400_000;
        let photons: Vec<Photon> = (0..n)
            .map(|i| {
                let mut rng = Rng::for_index(7, i as u64);
                Photon { position: Vec3::new(rng.next_f32(), 0.0, rng.next_f32()), normal: Vec3::Y, flux: Vec3::ONE }
            })
            .collect();
        let density = n as f32; // photons (W) per m²
        let params = EstimateParams::for_scene_k(1.0, n, 48);
        let grid = PhotonGrid::build(&photons, params.max_radius);
        // 50 × 50 queries 10 mm apart over the inner half (each disk ~12 mm across): ~0.3% noise.
        let mut sum = 0.0f64;
        for i in 0..50 {
            for j in 0..50 {
                let p = Vec3::new(0.25 + 0.01 * i as f32, 0.0, 0.25 + 0.01 * j as f32);
                sum += density_estimate(&grid, p, Vec3::Y, &params).x as f64;
            }
        }
        let ratio = sum / 2500.0 / density as f64;
        assert!((ratio - 1.0).abs() < 0.01, "mean estimate / density = {ratio}");
    }
}
