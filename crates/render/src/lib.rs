//! relume's renderer: frames planned from what changed since the last one, direct light,
//! indirect light interpolated from the extended irradiance cache, image output.
//!
//! The principal type is [`Renderer`]. [`Renderer::render`] takes the frame's camera and
//! lights and does only the work the change needs (paper sec. 3.4):
//! - camera moved → primary visibility (G-buffer), direct light, indirect interpolation;
//! - a light changed → photon map rebuild, cache flags reset, lazy relight of the cache
//!   points visible pixels use, direct light, interpolation; the G-buffer is reused;
//! - nothing changed → the previous image.
//!
//! Every frame relights lazily: a cache point is recomputed the first time a pixel uses it
//! after a light change. A pixel no cache point covers gets a new cache point gathered on the
//! spot (never a black hole).
//!
//! Depends on `geometry`, `photons` and `cache`; the CLI and the harness sit on top of it.

pub mod area;
pub mod carry;
pub mod direct;
pub mod figures;
pub mod gbuffer;
pub mod image_out;
pub mod paper;
pub mod pathtracer;
pub mod shadow;
pub mod shots;

pub use gbuffer::{GBuffer, GPixel, Surface};
pub use image_out::{Exposure, Image};
pub use shots::{ObjectSpec, Shot, Shots, ShotsError};

use area::AreaLights;
use cache::{Cache, GatherSite, Lighting};
use carry::Shading;
use geometry::{Bvh, Camera, Lights, Scene};
use glam::Vec3;
use photons::{PhotonMap, PhotonParams};
use rayon::prelude::*;
use serde::Serialize;
use shadow::{Guide, ShadowSums};
use std::f32::consts::PI;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// How frames are rendered.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    pub width: u32,
    pub height: u32,
    /// Area-light shadow samples per pixel in a frame after a camera move, and added by each
    /// [`Renderer::refine`] pass (0: area lights unshadowed). Area light itself is exact
    /// ([`area`]); the samples only estimate the shadows' visibility ratio ([`shadow`]).
    pub area_light_samples: u32,
    /// The frame after a camera move traces the shadow samples of one pixel in each block of
    /// `moving_shadow_block`² pixels (1: of every pixel) — where its carried history is thin,
    /// else one frame in [`shadow::REFRESH_FRAMES`]; refinement passes sample every pixel.
    pub moving_shadow_block: u32,
    /// Refinement passes are jittered sub-frames (box-filtered pixels: anti-aliased edges,
    /// direct and indirect light per sub-sample); without, they add shadow samples only.
    pub jitter_refinement: bool,
    /// A camera move carries the shadow samples of surface points the previous view saw
    /// over to the new view, up to this many per pixel (0: none). The visibility of a static
    /// area light does not depend on the view, so a moving camera's shadows converge.
    pub shadow_history: u32,
    /// Jittered sub-frames look indirect light up at their own surfaces; without, the
    /// pixel-centre lookup stands for the whole pixel (cheaper, wrong at edges).
    pub indirect_per_subframe: bool,
    /// Mirror/glass bounces followed from the camera to the first diffuse surface.
    pub max_specular_depth: u32,
    pub photons: PhotonParams,
    /// Ward threshold for interpolation; `None` uses the cache's a_render.
    pub a_render: Option<f32>,
    /// Most cache points one pass gathers at holes (`None`: every hole is filled before the
    /// frame is shown, as `relume render` wants). The viewer bounds it so a view full of
    /// holes does not stall one frame: pixels still uncovered are lit from the points usable
    /// at a relaxed threshold meanwhile, and the next passes (refinement at rest, or the next
    /// frame) fill the rest.
    pub max_new_points_per_pass: Option<usize>,
    /// A frame after a change (not a refinement pass) leaves the holes that the cache covers
    /// at a relaxed threshold to the refinement passes: a pixel with no usable cache point
    /// at a_render but some at [`STAND_IN_THRESHOLD`]·a_render (isolated pixels of curved
    /// surfaces, mostly, whose normals turn away from every point near them) is lit from
    /// those meanwhile, and is not carried to the next view; only holes without such a
    /// stand-in are gathered before the frame is shown. The first jittered pass at rest
    /// gathers at its own holes, and its indirect light joins the mean. Only with jittered,
    /// per-sub-frame indirect refinement (the passes that recompute indirect light); off,
    /// every hole is filled before the frame is shown (`relume render`).
    pub defer_covered_holes: bool,
    /// Interpolation turns each cache point's irradiance to the pixel's normal with its
    /// rotational gradient, computed from the hit records at every relight
    /// ([`cache::Lighting::rotational_gradients`]); without, Ward's plain weighted mean.
    pub rotational_gradients: bool,
    /// Interpolation also carries each cache point's irradiance to the pixel's position with
    /// its translational gradient ([`cache::Lighting::translational_gradients`]).
    pub translational_gradients: bool,
    /// While nothing moves, the first refinement pass rebuilds the photon map with this many
    /// times `photons.emitted` (and its caustic candidates), relights the cache points the
    /// view uses and restarts the indirect light's mean: the rested frame's density estimates
    /// blur less (1: never). Only with jittered, per-sub-frame indirect refinement (which
    /// recomputes indirect light every pass).
    pub rest_photon_factor: u32,
    /// A camera move takes over, from the previous view, the light at surface points both
    /// views see that does not depend on the view ([`carry`]): indirect and unshadowed area
    /// irradiance computed within 1.5 pixel extents, punctual visibility away from shadow
    /// edges. Without, every camera move computes every pixel afresh.
    pub carry_shading: bool,
    /// The first frame, and a pixel-centre frame whose view stays — after a light change or
    /// an object move under the same camera, or refined without jitter — resolve their
    /// geometric edges from sub-pixel samples ([`gbuffer::EdgeCoverage`], found once per
    /// view: a few ray/triangle tests per sample). A camera move's frame does not: it would
    /// cost 60% of its G-buffer, every frame.
    pub resolve_edges: bool,
    /// At rest, once the map of `rest_photon_factor` times the photons is built, each further
    /// pass traces an independent caustic map (another `PhotonParams::caustic_seed`, the
    /// main photons kept), so the caustics' noise falls with the passes like the pixels'
    /// sampling does, instead of staying the one map's. Scenes without a caustic pass do no
    /// extra work.
    pub progressive_caustics: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            width: 512,
            height: 512,
            area_light_samples: 1,
            moving_shadow_block: 2,
            jitter_refinement: true,
            shadow_history: 16,
            indirect_per_subframe: true,
            max_specular_depth: 8,
            // Twice the photons (and caustic candidates) of 2026-12-15's moving frames, so the
            // map at rest (×4) is the same: the moving frames' block bias fell by a quarter
            // for 10–15 ms of scene b's light move (docs/CHOICES.md).
            photons: PhotonParams { emitted: 100_000, caustic_candidates: 13_000, ..PhotonParams::default() },
            a_render: None,
            max_new_points_per_pass: None,
            defer_covered_holes: true,
            rotational_gradients: true,
            translational_gradients: true,
            rest_photon_factor: 4,
            carry_shading: true,
            resolve_edges: true,
            progressive_caustics: true,
        }
    }
}

/// The relaxed Ward threshold, as a multiple of a_render, whose usable points stand in at
/// holes that wait for a later pass ([`RenderSettings::defer_covered_holes`],
/// [`RenderSettings::max_new_points_per_pass`]; the latter falls back to twice this).
pub const STAND_IN_THRESHOLD: f32 = 2.0;

/// What changed since the previous frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Change {
    First,
    Camera,
    Lights,
    CameraAndLights,
    /// Objects moved ([`Renderer::move_objects`]): everything is made anew, from the cache
    /// updated by the move.
    Objects,
    Nothing,
}

/// Per-frame figures: what changed, where the time went, what the cache did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FrameStats {
    pub frame: usize,
    pub change: Option<Change>,
    pub photons_ms: f64,
    pub relight_ms: f64,
    pub gbuffer_ms: f64,
    /// Of a camera move: pairing the new view's pixels with the previous view's and taking
    /// over what they computed ([`carry::matches`], [`carry::carried`]), ms.
    pub carry_ms: f64,
    /// Direct light: `punctual_ms` + `area_direct_ms`.
    pub direct_ms: f64,
    /// Of which the punctual and directional lights' (with their shadow rays).
    pub punctual_ms: f64,
    /// Of which the area lights' (unshadowed in closed form, shadow samples, the ratio
    /// filter); zero on light-only frames, which keep it.
    pub area_direct_ms: f64,
    pub indirect_ms: f64,
    pub total_ms: f64,
    /// Refinement after the frame (not in `total_ms`): `relume render`'s passes to its
    /// shadow samples per pixel.
    pub refine_ms: f64,
    /// photons + relight + indirect: the quantity of the paper's table 1.
    pub gi_ms: f64,
    pub photon_map_rebuilt: bool,
    pub gbuffer_reused: bool,
    pub photons_stored: usize,
    pub caustic_photons_stored: usize,
    pub cache_points: usize,
    /// Cache points the frame's interpolations used (pixels whose indirect light a camera
    /// move carried over use none).
    pub cache_points_used: usize,
    pub cache_points_relit: usize,
    pub samples_estimated: usize,
    /// Cache points gathered this frame where no cached point was usable.
    pub holes_filled: usize,
    /// Of `relight_ms`: gathering the new points at holes and relighting them, ms.
    pub hole_filling_ms: f64,
    /// After objects moved under an unchanged camera, the pixels whose camera rays were
    /// traced again ([`GBuffer::follow_moves`]; the others kept what they saw).
    pub pixels_retraced: Option<usize>,
    /// Edge pixels the frame resolved from sub-pixel samples ([`gbuffer::EdgeCoverage`]), and
    /// the ms it took to find them (0 where the view had them already; after object moves,
    /// those of the view before are kept where the moves cannot reach,
    /// [`gbuffer::EdgeCoverage::followed`]).
    pub edge_pixels: usize,
    pub edges_ms: f64,
    /// Pixels whose holes wait for a later pass, lit from points usable at a relaxed
    /// threshold meanwhile: covered holes ([`RenderSettings::defer_covered_holes`]) and
    /// those past `max_new_points_per_pass`.
    pub deferred_pixels: usize,
    /// Pixels left without indirect light (only if hole filling failed; normally 0).
    pub unfilled_pixels: usize,
    /// Pixels whose indirect and unshadowed area irradiance a camera move carried over from
    /// the previous view ([`RenderSettings::carry_shading`]).
    pub shading_carried: usize,
    /// Pixels whose punctual visibility it carried over (no shadow ray traced).
    pub visibility_carried: usize,
    /// After objects moved: what the move did to the cache (in the frame after the move).
    pub moved: Option<MoveReport>,
}

/// What [`Renderer::move_objects`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MoveReport {
    /// Gather rays traced again, of all the cache's.
    pub rays_retraced: usize,
    /// Of those, rays of moved points traced past their own object only (its hit on them
    /// known, [`cache::MoveStats::rays_own_known`]).
    pub rays_own_known: usize,
    pub rays_total: usize,
    /// Cache points on moved objects, carried and gathered again.
    pub points_moved: usize,
    /// Other cache points with a ray traced again.
    pub points_touched: usize,
    /// The scene's, BVH's and cache's update, ms (the photon map is rebuilt in the frame;
    /// the points the moves' surroundings lost are placed at rest,
    /// [`Renderer::fill_lost_cover`]).
    pub update_ms: f64,
    /// Of which: the BVH; finding and re-tracing gather rays; noting where cover may be lost
    /// (at the first move, the spots it is tested at); the irradiance samples; the candidate
    /// index.
    pub bvh_ms: f64,
    pub retrace_ms: f64,
    pub densify_ms: f64,
    pub samples_ms: f64,
    pub index_ms: f64,
}

/// Why a renderer cannot be made or a frame not rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("the cache was baked for another scene (cache fingerprint {cache:016x}, scene {scene:016x})")]
    SceneMismatch { cache: u64, scene: u64 },
    #[error("image size {0}×{1} is invalid")]
    BadSize(u32, u32),
    #[error("photon map: {0}")]
    Photons(#[from] photons::EmitError),
    #[error("{0}")]
    Scene(#[from] geometry::SceneError),
}

/// What one [`Renderer::refine`] pass did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refinement {
    /// Area-light shadow samples per pixel now in the direct light, on average.
    pub area_samples_per_pixel: f32,
    /// Sub-frames now in the picture ([`Renderer::subframes`]).
    pub subframes: u32,
    /// Photons emitted for the photon map now lighting the picture.
    pub photons_emitted: usize,
    pub ms: f64,
}

/// The state carried from frame to frame.
pub struct Renderer {
    scene: Scene,
    bvh: Bvh,
    cache: Cache,
    lighting: Lighting,
    settings: RenderSettings,
    area_lights: AreaLights,
    /// The frame on screen and what it was made of: `None` before the first frame, and
    /// after objects moved (all of it was of the old scene).
    current: Option<Current>,
    /// The last move, until the frame after it reports it.
    moved: Option<MoveReport>,
    /// What the frame before the last moves saw, for the frame after them.
    before_move: Option<BeforeMove>,
    /// Which pixels a camera move's area-light pass samples ([`shadow::MovingPattern`]).
    moving_pattern: shadow::MovingPattern,
    image: Image,
    frame: usize,
}

/// What the picture on screen is made of: its lights, its view and its sub-frames. Each
/// part is replaced only when what it depends on changes.
struct Current {
    lit: Lit,
    view: View,
    subframes: Subframes,
    /// The cache points the last sub-frame's pixels used: when only the lights change, the
    /// same pixels use the same points, so they are relit up front and one pass interpolates.
    /// (Pixels whose indirect light a camera move carried used none.)
    last_used: Vec<u32>,
    /// The view-independent light at the pixels of `view` (pixel centres), for the next
    /// camera move to carry over; its indirect part only while `indirect_carriable` (a new
    /// photon map at rest makes it stale).
    shading: Vec<Shading>,
    indirect_carriable: bool,
}

/// What a new frame takes from the frame before it.
struct Previous {
    view: View,
    subframes: Subframes,
    last_used: Vec<u32>,
    shading: Vec<Shading>,
    indirect_carriable: bool,
    /// The lights are the new frame's (the visibility and indirect light hold).
    lights_kept: bool,
}

/// The end of a frame's pass over `gbuffer`, in one sweep: `punctual` and `indirect`, the
/// reflected radiances at the pixels' first diffuse surfaces, become what the camera sees of
/// them ([`seen_in_place`]), and the view-independent light of the pixels is returned:
/// where the irradiances were computed (`base`'s origin where the frame took them over, else
/// the pixel's point), the frame's visibility masks and indirect irradiance (NaN: not to be
/// carried), and its area-light irradiance (`None`: the view's, kept in `base`).
fn finish_frame_pixels(
    gbuffer: &GBuffer,
    punctual: &mut [Vec3],
    indirect: &mut [Vec3],
    base: Option<&[Shading]>,
    visibility: &[direct::Visibility],
    area: Option<&[Vec3]>,
    indirect_irradiance: &[Vec3],
) -> Vec<Shading> {
    punctual
        .par_iter_mut()
        .zip(indirect.par_iter_mut())
        .zip(&gbuffer.pixels)
        .enumerate()
        .map(|(i, ((punctual, indirect), px))| {
            *punctual = seen(px, *punctual, true);
            *indirect = seen(px, *indirect, false);
            let Some(s) = px.surface.as_ref() else { return Shading::NONE };
            let base = base.map_or(Shading::NONE, |b| b[i]);
            Shading {
                origin: if base.has_irradiance() { base.origin } else { s.position },
                area: area.map_or(base.area, |a| a[i]),
                indirect: indirect_irradiance[i],
                visibility: visibility[i],
            }
        })
        .collect()
}

/// The view of the frame before objects moved: the frame after them, if its camera is the
/// same, relights up front the cache points it used (most are still what the view uses), as
/// after a light change, and traces again only the pixels whose camera rays the moves can
/// have changed ([`GBuffer::follow_moves`]), carrying the rest of what it can
/// ([`carried_after_moves`]).
struct BeforeMove {
    view: View,
    used: Vec<u32>,
    /// Its shading and lights: a pixel the frame after keeps takes its unshadowed area
    /// irradiance (if no emitter moved) and its punctual lights' visibility (if the lights
    /// are the same and no moved box lies between it and any of them).
    shading: Vec<Shading>,
    lights: Lights,
    /// The objects moved since, their world boxes before and after each move, and whether
    /// an emitter was among them.
    moved: Vec<bool>,
    boxes: Vec<geometry::Bounds>,
    emitters_moved: bool,
}

/// What the frame after moves carries over from `before` ([`BeforeMove::shading`]) to the
/// pixels of its G-buffer, followed through the moves, that it kept (`retraced` false), lit
/// by `lights`: never the indirect light (the cache changed).
fn carried_after_moves(before: &BeforeMove, retraced: &[bool], lights: &Lights) -> Vec<Shading> {
    let positions: Option<Vec<Vec3>> =
        (*lights == before.lights).then(|| lights.iter().map(geometry::Light::position).collect()).flatten();
    let clear_to = |p: Vec3, light: Vec3| {
        let to = light - p;
        let ray = geometry::Ray { origin: p, direction: to.normalize_or_zero(), t_max: f32::INFINITY };
        let reach = to.length() * (1.0 + 1e-5);
        !before.boxes.iter().any(|b| b.ray_entry(&ray).is_some_and(|t| t <= reach))
    };
    before
        .view
        .gbuffer
        .pixels
        .par_iter()
        .zip(retraced)
        .zip(&before.shading)
        .map(|((px, &retraced), old)| {
            let Some(s) = px.surface.as_ref().filter(|_| !retraced) else { return Shading::NONE };
            let clear = positions.as_ref().is_some_and(|lights| lights.iter().all(|&l| clear_to(s.position, l)));
            Shading {
                origin: if before.emitters_moved { Vec3::NAN } else { old.origin },
                area: old.area,
                indirect: Vec3::NAN,
                visibility: if clear { old.visibility } else { direct::UNKNOWN_VISIBILITY },
            }
        })
        .collect()
}

/// The current camera's G-buffer through pixel centres (the frame right after a move is
/// made from it, refinement passes add jittered sub-frames) and its pixels' guides for the
/// shadow filter and for carrying light to the next view (empty when neither is needed).
struct View {
    gbuffer: GBuffer,
    guides: Vec<Guide>,
    /// Its edge pixels' sub-pixel samples, once a frame needed them
    /// ([`RenderSettings::resolve_edges`]).
    edges: Option<gbuffer::EdgeCoverage>,
}

/// The picture as an average over sub-frames (pixel centre, then jittered), of three parts,
/// each W/(m²·sr) as seen by the camera (specular throughput applied).
struct Subframes {
    /// Σ emitted + punctual and directional lights' reflected radiance, over `lit_frames`
    /// sub-frames since the lights or camera last changed;
    punctual_sum: Vec<Vec3>,
    /// Σ indirect radiance (cache + caustics), over `indirect_frames` sub-frames;
    indirect_sum: Vec<Vec3>,
    lit_frames: u32,
    indirect_frames: u32,
    /// The photon map changed since `indirect_sum` was summed: the next sub-frame's indirect
    /// light replaces it.
    indirect_outdated: bool,
    /// the area lights' part (kept by a light-only change);
    area: AreaSubframes,
    /// Refinement passes since the last change.
    refinements: u32,
}

/// Σ area lights' unshadowed reflected radiance over `frames` sub-frames since the camera
/// last changed, times the visibility ratio of the shadow samples; all empty without area
/// lights.
#[derive(Default)]
struct AreaSubframes {
    sum: Vec<Vec3>,
    frames: u32,
    /// Per pixel, the sums of its shadow-ray estimates, weighted by the reflectance they
    /// are seen with (so a pixel that mixes surfaces gets their ratio in proportion).
    shadow_sums: Vec<ShadowSums>,
    /// Shadow samples per pixel in `shadow_sums`, on average.
    shadow_samples: f32,
    /// The filtered visibility ratio of `shadow_sums`.
    ratio: Vec<Vec3>,
}

impl AreaSubframes {
    /// Adds one sub-frame's area light (`pass`, [`Renderer::area_pass`]'s): its shadow sums
    /// to the pixels' (`spp`: the shadow samples per pixel it brings, on average, per
    /// `samples` per pass), the visibility ratio filtered again with `guides`, and its
    /// unshadowed light as a new sub-frame if `new_subframe`. The new sums and ratio are
    /// made first (the filter is cancellable): `false`, and nothing changed, when cancelled.
    #[allow(clippy::too_many_arguments)]
    fn add(
        &mut self,
        guides: &[Guide],
        width: usize,
        pass: &[AreaPixel],
        new_subframe: bool,
        spp: f32,
        samples: u32,
        cancel: Option<&AtomicBool>,
    ) -> bool {
        let combined: Vec<ShadowSums> = pass
            .par_iter()
            .zip(&self.shadow_sums)
            .map(|(new, old)| {
                let mut sums = new.sums;
                sums += *old;
                sums
            })
            .collect();
        let mut ratio = par_vec(combined.len(), Vec3::ONE);
        if !shadow::visibility_ratio(&combined, guides, width, &mut ratio, cancel) {
            return false;
        }
        (self.shadow_sums, self.ratio) = (combined, ratio);
        self.shadow_samples += spp * samples as f32;
        if new_subframe {
            self.sum.par_iter_mut().zip(pass).for_each(|(a, p)| *a += p.radiance);
            self.frames += 1;
        }
        true
    }
}

/// One pixel of an area-light pass ([`Renderer::area_pass`]).
#[derive(Clone, Copy, Default)]
struct AreaPixel {
    /// Unshadowed reflected radiance as the camera sees it, W/(m²·sr).
    radiance: Vec3,
    /// The pass's shadow samples.
    sums: ShadowSums,
    /// Unshadowed irradiance, W/m².
    irradiance: Vec3,
}

/// The lights of the frames since they last changed, and what was made for them: they are
/// replaced together, so the photon map is always the lights'.
struct Lit {
    lights: Lights,
    photon_map: PhotonMap,
    /// The map's photons as a multiple of `RenderSettings::photons` (refinement at rest
    /// raises it).
    photon_factor: u32,
    /// The map of `RenderSettings::photons` when refinement replaced it, whose photons the
    /// next light change reuses for the lights it leaves as they are.
    base_map: Option<PhotonMap>,
    /// The last map of `rest_photon_factor` times the photons, made under earlier lights of
    /// the same scene, while refinement has not made one for these: the next one takes the
    /// photons of the lights that stayed as they were from it (after a light move, the
    /// first pass at rest traces only the moved light's photons).
    rest_map_before: Option<PhotonMap>,
    /// The irradiance `photon_map` gives the glass branches, by key ([`add_branches`]).
    branch_irradiance: BranchIrradiance,
}

/// Irradiance of the photon map at glass branches' surfaces, W/m², by [`branch_key`]: the
/// estimate at the first branch surface of each key, kept while the photon map is the same.
type BranchIrradiance = std::collections::HashMap<(glam::IVec3, u8), Vec3>;

/// The key of a branch surface at `position` with unit normal `normal`: the cube of side
/// `spacing` holding it, and which of the six axis directions the normal is nearest.
fn branch_key(position: Vec3, normal: Vec3, spacing: f32) -> (glam::IVec3, u8) {
    ((position / spacing).floor().as_ivec3(), cache::samples::normal_bucket(normal))
}

/// What the camera sees at pixel `px` of the radiance `reflected` (W/(m²·sr)) at its first
/// diffuse surface: through the specular throughput, plus (with `emitted`) the emission seen
/// on the way.
#[inline]
fn seen(px: &GPixel, reflected: Vec3, emitted: bool) -> Vec3 {
    let reflected = if px.surface.is_some() { px.throughput * reflected } else { Vec3::ZERO };
    if emitted { px.emitted + reflected } else { reflected }
}

/// [`seen`] at every pixel of `gbuffer`, turning the reflected radiances `radiance` into what
/// the camera sees of them.
fn seen_in_place(gbuffer: &GBuffer, radiance: &mut [Vec3], emitted: bool) {
    radiance.par_iter_mut().zip(&gbuffer.pixels).for_each(|(l, px)| *l = seen(px, *l, emitted));
}

/// Adds the light of `gbuffer`'s glass branches ([`gbuffer::Branch`]) to `seen`, the
/// indirect radiance the camera sees at each pixel, W/(m²·sr): each branch's throughput
/// times (ρ/π)·E, E the photon map's estimate near its surface, W/m² — direct and indirect
/// light in one, since the global map stores every diffuse hit of a photon.
///
/// A branch weighs a Fresnel factor (4% of the light of clear glass seen straight on), so a
/// smoother estimate will do: branches whose surfaces share a key — a cube of the estimate's
/// radius, and a normal direction — share the estimate at the first of them, kept in `lit`
/// for the next frames of the same photon map (a camera move, a sub-frame) to read. So a
/// branch reads light at most 1.7 radii from its surface (the estimate itself blurs over one
/// radius), and what a frame estimates depends on the frames of the same map before it.
fn add_branches(gbuffer: &GBuffer, lit: &mut Lit, seen: &mut [Vec3]) {
    if gbuffer.branches.is_empty() {
        return;
    }
    let map = &lit.photon_map;
    let spacing = map.estimate.max_radius / 2.0;
    let key = |s: &Surface| branch_key(s.position, s.geometric_normal, spacing);
    let known = &mut lit.branch_irradiance;
    let mut missing = std::collections::HashSet::new();
    let new: Vec<(&Surface, (glam::IVec3, u8))> = gbuffer
        .branches
        .iter()
        .map(|b| (&b.surface, key(&b.surface)))
        .filter(|(_, k)| !known.contains_key(k) && missing.insert(*k))
        .collect();
    let estimates: Vec<Vec3> = new.par_iter().map(|(s, _)| map.irradiance(s.position, s.geometric_normal)).collect();
    known.extend(new.iter().map(|(_, k)| *k).zip(estimates));
    let known = &*known;
    gbuffer.add_branch_light(seen, |s| known[&key(s)]);
}

impl Subframes {
    /// Whether every part holds the pixel-centre sub-frame alone (the frame after a change,
    /// or shadow samples added to it).
    fn at_centres(&self) -> bool {
        self.lit_frames == 1 && self.indirect_frames <= 1 && self.area.frames <= 1
    }
}

/// The image of `frames`: the mean of each part over its sub-frames, the area lights'
/// (`has_area`) times the visibility ratio; non-finite pixels are black.
fn compose(frames: &Subframes, has_area: bool) -> Vec<Vec3> {
    let (lit, indirect, area) = (
        1.0 / frames.lit_frames.max(1) as f32,
        1.0 / frames.indirect_frames.max(1) as f32,
        1.0 / frames.area.frames.max(1) as f32,
    );
    (0..frames.punctual_sum.len())
        .into_par_iter()
        .map(|i| {
            let mut radiance = frames.punctual_sum[i] * lit + frames.indirect_sum[i] * indirect;
            if has_area {
                radiance += frames.area.sum[i] * area * frames.area.ratio[i];
            }
            if radiance.is_finite() { radiance } else { Vec3::ZERO }
        })
        .collect()
}

/// Side of the square tiles pixels are computed in.
pub const TILE: usize = 16;

/// Pixel indices of a `width`×`height` image in `tile`×`tile` tiles (row-major tiles, each
/// row-major): consecutive pixels stay close, so cache lookups reuse the same voxel lists.
/// With `tile` = [`TILE`] it is the order one thread of [`fill_tiled`] computes a band in
/// (`cargo xtask bench lookups` replays it).
pub fn tile_order(width: u32, height: u32, tile: u32) -> Vec<usize> {
    let mut order = Vec::with_capacity((width * height) as usize);
    for ty in (0..height).step_by(tile as usize) {
        for tx in (0..width).step_by(tile as usize) {
            for y in ty..(ty + tile).min(height) {
                for x in tx..(tx + tile).min(width) {
                    order.push((y * width + x) as usize);
                }
            }
        }
    }
    order
}

/// `n` copies of `value`, written in parallel: a frame's per-pixel buffers are tens of MB,
/// and `vec![value; n]` would fault in and fill every page on one thread.
pub(crate) fn par_vec<T: Clone + Send + Sync>(n: usize, value: T) -> Vec<T> {
    (0..n).into_par_iter().map(|_| value.clone()).collect()
}

/// Sets `out[i] = f(i)` for every pixel i of a row-major image `width` pixels wide, in
/// parallel over bands of [`TILE`] rows and, within a band, tile by tile, so that pixels
/// computed together are neighbours in both directions: their rays and cache lookups reuse
/// what the processor's caches hold. The order of evaluation never changes a value (each
/// pixel depends only on its index). Returns `false`, with `out` partly written, when
/// `cancel` was raised (checked before each band).
pub(crate) fn fill_tiled<T: Send>(
    out: &mut [T],
    width: usize,
    cancel: Option<&AtomicBool>,
    f: impl Fn(usize) -> T + Sync,
) -> bool {
    fill_tiled_with(out, width, cancel, || (), |_, i| f(i)).is_some()
}

/// [`fill_tiled`] where each band also has a state of its own (`init()`, passed to `f`):
/// returns the bands' states, or `None` when cancelled.
pub(crate) fn fill_tiled_with<T: Send, S: Send>(
    out: &mut [T],
    width: usize,
    cancel: Option<&AtomicBool>,
    init: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize) -> T + Sync,
) -> Option<Vec<S>> {
    fill_tiled_runs(out, width, cancel, init, |state, first, run| {
        for (k, out) in run.iter_mut().enumerate() {
            *out = f(state, first + k);
        }
    })
}

/// [`fill_tiled_with`] handing `f` a tile's row at a time: `f(state, first, run)` sets
/// `run[k]` for pixel `first + k` (at most [`TILE`] pixels of one image row). Work on a run
/// can go in stages over all its pixels (all camera rays, then all hits, …), so the
/// processor overlaps the long dependency chains of neighbouring pixels.
pub(crate) fn fill_tiled_runs<T: Send, S: Send>(
    out: &mut [T],
    width: usize,
    cancel: Option<&AtomicBool>,
    init: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize, &mut [T]) + Sync,
) -> Option<Vec<S>> {
    out.par_chunks_mut(width * TILE)
        .enumerate()
        .map(|(band, rows)| {
            if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                return None;
            }
            let mut state = init();
            let first = band * TILE * width;
            for x0 in (0..width).step_by(TILE) {
                let x1 = (x0 + TILE).min(width);
                for y in 0..rows.len() / width {
                    f(&mut state, first + y * width + x0, &mut rows[y * width + x0..y * width + x1]);
                }
            }
            Some(state)
        })
        .collect()
}

/// [`fill_tiled`] over the tiles `tile_needed(tile)` (tiles numbered row-major, [`TILE`]
/// pixels square) only: the other tiles keep what `out` holds. `false` when cancelled.
pub(crate) fn fill_tiles_where<T: Send>(
    out: &mut [T],
    width: usize,
    cancel: Option<&AtomicBool>,
    tile_needed: impl Fn(usize) -> bool + Sync,
    f: impl Fn(usize) -> T + Sync,
) -> bool {
    let tiles_x = width.div_ceil(TILE);
    out.par_chunks_mut(width * TILE).enumerate().all(|(band, rows)| {
        if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return false;
        }
        let first = band * TILE * width;
        for (tx, x0) in (0..width).step_by(TILE).enumerate() {
            if !tile_needed(band * tiles_x + tx) {
                continue;
            }
            for y in 0..rows.len() / width {
                for x in x0..(x0 + TILE).min(width) {
                    rows[y * width + x] = f(first + y * width + x);
                }
            }
        }
        true
    })
}

/// A lighting of `cache` with nothing computed yet, as `settings` ask.
fn new_lighting(cache: &Cache, settings: &RenderSettings) -> Lighting {
    let mut lighting = Lighting::new(cache);
    lighting.rotational_gradients = settings.rotational_gradients;
    lighting.translational_gradients = settings.translational_gradients;
    lighting
}

impl Renderer {
    /// A renderer for `scene` with a cache baked for it.
    pub fn new(scene: Scene, bvh: Bvh, cache: Cache, settings: RenderSettings) -> Result<Renderer, RenderError> {
        if cache.fingerprint != scene.fingerprint() {
            return Err(RenderError::SceneMismatch { cache: cache.fingerprint, scene: scene.fingerprint() });
        }
        if settings.width == 0 || settings.height == 0 || settings.width as u64 * settings.height as u64 > 1 << 28 {
            return Err(RenderError::BadSize(settings.width, settings.height));
        }
        let lighting = new_lighting(&cache, &settings);
        let area_lights = AreaLights::new(&scene);
        let image = Image::new(settings.width, settings.height);
        let (width, height) = (settings.width as usize, settings.height as usize);
        let moving_pattern = shadow::MovingPattern::new(width, height, settings.moving_shadow_block as usize);
        Ok(Renderer {
            scene,
            bvh,
            cache,
            lighting,
            settings,
            area_lights,
            current: None,
            moved: None,
            before_move: None,
            moving_pattern,
            image,
            frame: 0,
        })
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }
    pub fn bvh(&self) -> &Bvh {
        &self.bvh
    }
    pub fn cache(&self) -> &Cache {
        &self.cache
    }
    pub fn lighting(&self) -> &Lighting {
        &self.lighting
    }
    pub fn photon_map(&self) -> Option<&PhotonMap> {
        self.current.as_ref().map(|c| &c.lit.photon_map)
    }
    pub fn gbuffer(&self) -> Option<&GBuffer> {
        self.current.as_ref().map(|c| &c.view.gbuffer)
    }
    pub fn image(&self) -> &Image {
        &self.image
    }
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }

    /// Moves objects (`(object, pose)`, validated first: on an error nothing moved): the
    /// scene, the BVH (top level) and the cache follow ([`cache::Cache::follow_move_only`]:
    /// the points on moved objects gather again, the other points re-trace only the gather
    /// rays the move can have changed; the points the move's surroundings now lack are
    /// placed once at rest, [`Renderer::fill_lost_cover`]). The next frame rebuilds the
    /// photon map, the G-buffer and the direct light, and relights the cache as after a light
    /// move.
    pub fn move_objects(&mut self, poses: &[(usize, geometry::Pose)]) -> Result<MoveReport, RenderError> {
        let start = Instant::now();
        let before: Vec<(usize, geometry::Pose, geometry::Bounds)> = poses
            .iter()
            .filter_map(|&(o, pose)| {
                self.scene.objects().get(o).filter(|ob| ob.pose != pose).map(|ob| (o, ob.pose, ob.bounds))
            })
            .collect();
        // All or nothing: a bad pose is refused before anything moved.
        self.scene.set_poses(poses)?;
        let emissive_moved = before.iter().any(|&(o, ..)| self.scene.objects()[o].emissive);
        let t = Instant::now();
        let mut moves = Vec::new();
        for &(object, from, old_bounds) in &before {
            self.bvh.set_pose(&self.scene, object);
            let (to, new_bounds) = (self.scene.objects()[object].pose, self.scene.objects()[object].bounds);
            moves.push(cache::ObjectMove { object, from, to, old_bounds, new_bounds });
        }
        let bvh_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut report = MoveReport { bvh_ms, ..Default::default() };
        if !moves.is_empty() {
            // Points where the moves took the bake's density away are placed at the first
            // pass at rest ([`Renderer::fill_lost_cover`]), not during a drag.
            let stats = self.cache.follow_move_only(&self.scene, &self.bvh, &moves);
            report.rays_retraced = stats.rays_retraced;
            report.rays_own_known = stats.rays_own_known;
            report.rays_total = stats.rays_total;
            report.points_moved = stats.points_moved;
            report.points_touched = stats.points_touched;
            (report.retrace_ms, report.samples_ms, report.index_ms) =
                (stats.retrace_ms, stats.samples_ms, stats.index_ms);
            report.densify_ms = stats.densify_ms;
            self.lighting.follow_cache_change(&self.scene, &self.cache, &stats.moved_points, &stats.changed_rays);
            if emissive_moved {
                self.area_lights = AreaLights::new(&self.scene);
            }
            // Everything seen, lit and carried over is of the old scene: the next frame is made
            // as a first one, from what the view before saw where the moves did not reach.
            if let Some(c) = self.current.take() {
                self.before_move = Some(BeforeMove {
                    view: c.view,
                    used: c.last_used,
                    shading: c.shading,
                    lights: c.lit.lights,
                    moved: vec![false; self.scene.objects().len()],
                    boxes: Vec::new(),
                    emitters_moved: false,
                });
            }
            if let Some(before) = self.before_move.as_mut() {
                let margin = 1e-5 * self.scene.bounds().extent().max(f32::MIN_POSITIVE);
                for m in &moves {
                    before.moved[m.object] = true;
                    before.boxes.extend([m.old_bounds.grown(margin), m.new_bounds.grown(margin)]);
                }
                before.emitters_moved |= emissive_moved;
            }
            report.update_ms = start.elapsed().as_secs_f64() * 1e3;
            self.moved = Some(report);
        }
        Ok(report)
    }

    /// Places the cache points that the moves since the last call left surfaces near the
    /// moved objects wanting ([`cache::Cache::fill_lost_cover`]), and relights every point
    /// if it placed any (their radii changed; the indirect light's mean restarts). The first
    /// pass at rest does it; a caller rendering moves without passes at rest (`relume
    /// render --spp 1`, the demo) calls it after each move.
    pub fn fill_lost_cover(&mut self) -> cache::CoverFill {
        let mut current = self.current.take();
        let fill = self.fill_lost_cover_of(current.as_mut());
        self.current = current;
        fill
    }

    fn fill_lost_cover_of(&mut self, current: Option<&mut Current>) -> cache::CoverFill {
        let fill = self.cache.fill_lost_cover(&self.scene, &self.bvh);
        if fill.points_added > 0 {
            // The points there keep their records: only the added ones are new.
            self.lighting.follow_cache_change(&self.scene, &self.cache, &[], &[]);
            if let Some(c) = current {
                c.indirect_carriable = false;
                c.subframes.indirect_outdated = true;
            }
        }
        fill
    }

    /// Renders a frame with `camera` and `lights` (and the scene's emissive surfaces), doing
    /// only what the change needs.
    pub fn render(&mut self, camera: &Camera, lights: &Lights) -> Result<FrameStats, RenderError> {
        let start = Instant::now();
        let mut stats = FrameStats { frame: self.frame, ..Default::default() };
        self.frame += 1;
        let camera_changed = self.current.as_ref().is_none_or(|c| c.view.gbuffer.camera != *camera);
        let lights_changed = self.current.as_ref().is_none_or(|c| c.lit.lights != *lights);
        stats.moved = self.moved.take();
        let mut before_move = self.before_move.take().filter(|b| b.view.gbuffer.camera == *camera);
        let used_before_move = before_move.as_mut().map(|b| std::mem::take(&mut b.used));
        stats.change = Some(match (self.current.is_none(), camera_changed, lights_changed) {
            _ if stats.moved.is_some() => Change::Objects,
            (true, _, _) => Change::First,
            (false, true, true) => Change::CameraAndLights,
            (false, true, false) => Change::Camera,
            (false, false, true) => Change::Lights,
            (false, false, false) => Change::Nothing,
        });
        stats.cache_points = self.cache.n_points();
        if !camera_changed && !lights_changed {
            stats.gbuffer_reused = true;
            stats.total_ms = start.elapsed().as_secs_f64() * 1e3;
            return Ok(stats);
        }

        // The lights: kept, or new ones with their photon map (an error leaves the frame on
        // screen as it was).
        let (lit, previous) = match self.current.take() {
            Some(current) if !lights_changed => {
                let Current { lit, view, subframes, last_used, shading, indirect_carriable } = current;
                (lit, Some(Previous { view, subframes, last_used, shading, indirect_carriable, lights_kept: true }))
            }
            previous => {
                let t = Instant::now();
                // The lights that did not change keep their photons (when the scene did not
                // change either: a move makes a scene of a new generation).
                let kept = previous.as_ref().map(|c| c.lit.base_map.as_ref().unwrap_or(&c.lit.photon_map));
                let params = &self.settings.photons;
                match PhotonMap::build_cancellable(&self.scene, lights, &self.bvh, params, kept, None)
                    .map(|m| m.expect("not cancellable"))
                {
                    Ok(photon_map) => {
                        self.lighting.invalidate();
                        stats.photons_ms = t.elapsed().as_secs_f64() * 1e3;
                        stats.photon_map_rebuilt = true;
                        let mut rest_map_before = None;
                        let previous = previous.map(|c| {
                            rest_map_before = match c.lit.photon_factor {
                                1 => c.lit.rest_map_before,
                                _ => Some(c.lit.photon_map),
                            };
                            Previous {
                                view: c.view,
                                subframes: c.subframes,
                                last_used: c.last_used,
                                shading: c.shading,
                                indirect_carriable: false,
                                lights_kept: false,
                            }
                        });
                        let lit = Lit {
                            lights: lights.clone(),
                            photon_map,
                            photon_factor: 1,
                            base_map: None,
                            rest_map_before,
                            branch_irradiance: BranchIrradiance::new(),
                        };
                        (lit, previous)
                    }
                    Err(e) => {
                        self.current = previous;
                        return Err(e.into());
                    }
                }
            }
        };
        stats.photons_stored = lit.photon_map.report.stored_global;
        stats.caustic_photons_stored = lit.photon_map.report.stored_caustic;

        // The view: kept, or a new G-buffer with what it takes over from the previous view
        // (its pixels matched to the new view's, for the shadow samples, and the carried
        // shading).
        let carry = self.settings.carry_shading;
        let (view, matches, previous_subframes, same_view_used, kept, carried) = match previous {
            Some(p) if !camera_changed => {
                stats.gbuffer_reused = true;
                // The same pixels: their area-light irradiance is the one they had.
                (p.view, None, Some(p.subframes), Some(p.last_used), Some(p.shading), None)
            }
            previous => {
                let t = Instant::now();
                let s = &self.settings;
                let mut carried_after_move = None;
                // The edges the view before the moves had, and the pixels the moves may have
                // changed.
                let mut edges_before = None;
                let followed = before_move.and_then(|mut b| {
                    let (scene, bvh) = (&self.scene, &self.bvh);
                    let (retraced, looked_at) =
                        b.view.gbuffer.follow_moves(scene, bvh, &b.moved, &b.boxes, s.max_specular_depth)?;
                    stats.pixels_retraced = Some(retraced.iter().filter(|&&r| r).count());
                    if carry {
                        carried_after_move = Some(carried_after_moves(&b, &retraced, lights));
                    }
                    edges_before = b.view.edges.take().map(|e| (e, looked_at));
                    Some(b.view.gbuffer)
                });
                let gbuffer = followed.unwrap_or_else(|| {
                    GBuffer::build(&self.scene, &self.bvh, camera, s.width, s.height, s.max_specular_depth)
                });
                let guides = if self.area_lights.is_empty() && !carry {
                    Vec::new()
                } else {
                    shadow::guides(&self.scene, &gbuffer)
                };
                stats.gbuffer_ms = t.elapsed().as_secs_f64() * 1e3;
                let edges = edges_before.map(|(before, looked_at)| {
                    let t = Instant::now();
                    let edges = before.followed(&self.scene, &self.bvh, &gbuffer, s.max_specular_depth, &looked_at);
                    stats.edges_ms = t.elapsed().as_secs_f64() * 1e3;
                    edges
                });
                let view = View { gbuffer, guides, edges };
                match previous {
                    Some(p) if !p.view.guides.is_empty() && !view.guides.is_empty() => {
                        let previous = carry::PreviousView {
                            gbuffer: &p.view.gbuffer,
                            guides: &p.view.guides,
                            shading: &p.shading,
                            indirect_valid: p.indirect_carriable,
                            visibility_valid: p.lights_kept,
                        };
                        let t = Instant::now();
                        let matches = carry::matches(previous.gbuffer, previous.guides, &view.guides);
                        let carried = carry.then(|| carry::carried(&previous, &matches, &view.gbuffer, &view.guides));
                        stats.carry_ms = t.elapsed().as_secs_f64() * 1e3;
                        (view, Some(matches), Some(p.subframes), None, None, carried)
                    }
                    p => (view, None, p.map(|p| p.subframes), None, None, carried_after_move),
                }
            }
        };
        let gbuffer = &view.gbuffer;
        let (kept, carried) = (kept.as_deref(), carried.as_deref());

        // Direct light: the punctual lights' after either change; the area lights' (which
        // depend on the visible surfaces only) after a camera change.
        let t = Instant::now();
        let (mut punctual, visibility) = self.punctual_pass(&lit, gbuffer, carried, None).expect("not cancellable");
        stats.punctual_ms = t.elapsed().as_secs_f64() * 1e3;
        let (area, area_irradiance) = match previous_subframes {
            Some(previous) if !camera_changed => (previous.area, None),
            previous => {
                let t = Instant::now();
                let previous = matches.as_deref().zip(previous.map(|p| p.area));
                let (area, irradiance) = self.area_subframe(&view, previous, carried);
                stats.area_direct_ms = t.elapsed().as_secs_f64() * 1e3;
                (area, Some(irradiance))
            }
        };
        stats.direct_ms = t.elapsed().as_secs_f64() * 1e3;

        // The points the same view used before are relit up front after a light change or a
        // move.
        let same_view_used = same_view_used.or(used_before_move);
        let (mut indirect, last_used, indirect_irradiance) =
            self.indirect(&lit, same_view_used.as_deref(), gbuffer, carried, self.defers_covered_holes(), &mut stats);
        if let Some(c) = carried {
            (stats.shading_carried, stats.visibility_carried) = c
                .par_iter()
                .map(|c| (c.has_irradiance() as usize, (c.visibility != direct::UNKNOWN_VISIBILITY) as usize))
                .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        }
        let shading = finish_frame_pixels(
            gbuffer,
            &mut punctual,
            &mut indirect,
            carried.or(kept),
            &visibility,
            area_irradiance.as_deref(),
            &indirect_irradiance,
        );
        let t = Instant::now();
        let mut lit = lit;
        add_branches(gbuffer, &mut lit, &mut indirect);
        stats.indirect_ms += t.elapsed().as_secs_f64() * 1e3;
        let subframes = Subframes {
            punctual_sum: punctual,
            indirect_sum: indirect,
            lit_frames: 1,
            indirect_frames: 1,
            indirect_outdated: false,
            area,
            refinements: 0,
        };
        let mut current = Current { lit, view, subframes, last_used, shading, indirect_carriable: true };
        if matches!(stats.change, Some(Change::First | Change::Lights | Change::Objects)) {
            let (pixels, ms) = self.find_edges(&mut current);
            (stats.edge_pixels, stats.edges_ms) = (pixels, stats.edges_ms + ms);
        }
        self.image.pixels = self.picture(&current);
        self.current = Some(current);
        stats.gi_ms = stats.photons_ms + stats.relight_ms + stats.indirect_ms;
        stats.total_ms = start.elapsed().as_secs_f64() * 1e3;
        Ok(stats)
    }

    /// The area lights' first sub-frame of a new view: exact unshadowed light at every pixel
    /// (the irradiance `carried` holds, else computed), the previous view's shadow samples
    /// where it saw the same surfaces (`previous`: the pixel matches, [`carry::matches`], and
    /// its area sub-frames), and shadow samples at one pixel of each `moving_shadow_block`² block.
    /// Also returns the unshadowed irradiance per pixel, W/m². Empty without area lights.
    fn area_subframe(
        &self,
        view: &View,
        previous: Option<(&[u32], AreaSubframes)>,
        carried: Option<&[Shading]>,
    ) -> (AreaSubframes, Vec<Vec3>) {
        let n = view.gbuffer.pixels.len();
        if self.area_lights.is_empty() {
            return (AreaSubframes::default(), par_vec(n, Vec3::ZERO));
        }
        // The shadow samples carried over from the previous view, else none; the sums (and
        // the ratio) are made by `add` below.
        let (shadow_sums, shadow_samples) = match previous {
            Some((matches, old_area)) if self.settings.shadow_history > 0 && old_area.shadow_sums.len() == n => {
                shadow::reproject(&old_area.shadow_sums, matches, &view.guides, self.settings.shadow_history)
            }
            _ => (par_vec(n, ShadowSums::default()), 0.0),
        };
        let mut area = AreaSubframes { sum: Vec::new(), frames: 0, shadow_sums, shadow_samples, ratio: Vec::new() };
        let (block, width) = (self.settings.moving_shadow_block as usize, view.gbuffer.width as usize);
        let height = view.gbuffer.height as usize;
        let pattern = &self.moving_pattern;
        let pattern = if pattern.fits(width, height, block) {
            std::borrow::Cow::Borrowed(pattern)
        } else {
            std::borrow::Cow::Owned(shadow::MovingPattern::new(width, height, block))
        };
        let (history, frame, carried_sums) = (self.settings.shadow_history, self.frame as u64, &area.shadow_sums);
        let sampled = |i| pattern.sampled(i, carried_sums[i].count, history, frame);
        let (pass, n_sampled) =
            self.area_pass(&view.gbuffer, &area.shadow_sums, sampled, carried, None).expect("not cancellable");
        // The share of pixels the pass sampled.
        let spp = n_sampled as f32 / n.max(1) as f32;
        area.add(&view.guides, width, &pass, false, spp, self.settings.area_light_samples, None);
        // The pass's unshadowed light is the first sub-frame.
        let irradiance;
        (area.sum, irradiance) = pass.par_iter().map(|p| (p.radiance, p.irradiance)).unzip();
        area.frames = 1;
        (area, irradiance)
    }

    /// Reflected radiance of `lit`'s punctual and directional lights per pixel of `gbuffer`,
    /// W/(m²·sr), and the pixels' visibility masks (taken from `carried` where it knows
    /// them); `None` when cancelled.
    fn punctual_pass(
        &self,
        lit: &Lit,
        gbuffer: &GBuffer,
        carried: Option<&[Shading]>,
        cancel: Option<&AtomicBool>,
    ) -> Option<(Vec<Vec3>, Vec<direct::Visibility>)> {
        let n = gbuffer.pixels.len();
        let lights = &lit.lights;
        if lights.is_empty() {
            return Some((par_vec(n, Vec3::ZERO), par_vec(n, 0)));
        }
        let mut punctual = par_vec(n, (Vec3::ZERO, direct::UNKNOWN_VISIBILITY));
        let bvh = &self.bvh;
        fill_tiled(&mut punctual, gbuffer.width as usize, cancel, |i| {
            let Some(s) = gbuffer.pixels[i].surface.as_ref() else { return (Vec3::ZERO, direct::UNKNOWN_VISIBILITY) };
            let known = carried.map_or(direct::UNKNOWN_VISIBILITY, |c| c[i].visibility);
            let (p, ng, ns) = (s.position, s.geometric_normal, s.shading_normal);
            let (e, visibility) = direct::punctual_irradiance_with_visibility(lights, bvh, p, ng, ns, known);
            (s.albedo / PI * e, visibility)
        })
        .then(|| punctual.into_par_iter().unzip())
    }

    /// The area lights at the surfaces of `gbuffer`, per pixel ([`AreaPixel`]): the
    /// unshadowed reflected radiance as the camera sees it (exact; from the irradiance
    /// `carried` holds where it holds one and the pixel takes no sample), the
    /// `area_light_samples` shadow samples where `sampled(pixel)` — their estimates weighted
    /// by the same reflectance, numbered on from the pixels' counts in `sums` — and the
    /// unshadowed irradiance; and how many pixels were `sampled`. `None` when cancelled.
    fn area_pass(
        &self,
        gbuffer: &GBuffer,
        sums: &[ShadowSums],
        sampled: impl Fn(usize) -> bool + Sync,
        carried: Option<&[Shading]>,
        cancel: Option<&AtomicBool>,
    ) -> Option<(Vec<AreaPixel>, usize)> {
        let (lights, bvh, samples) = (&self.area_lights, &self.bvh, self.settings.area_light_samples);
        let single_group = lights.groups().len() == 1;
        let mut pass = par_vec(gbuffer.pixels.len(), AreaPixel::default());
        let bands = fill_tiled_with(
            &mut pass,
            gbuffer.width as usize,
            cancel,
            || (Vec::new(), Vec::new(), 0),
            |(by_group, weights, n_sampled), i| {
                let is_sampled = sampled(i);
                *n_sampled += is_sampled as usize;
                let px = &gbuffer.pixels[i];
                let Some(s) = px.surface.as_ref() else { return AreaPixel::default() };
                let reflectance = px.throughput * s.albedo / PI;
                let count = if is_sampled { samples } else { 0 };
                let known = carried.map(|c| c[i]).filter(|c| c.has_irradiance());
                // The samples need the irradiance per group (to choose among groups); with
                // one group it is the carried total.
                let unshadowed = match known {
                    Some(c) if count == 0 => c.area,
                    Some(c) if single_group => {
                        by_group.clear();
                        by_group.push(c.area);
                        c.area
                    }
                    _ => {
                        lights.irradiance_by_group(s.position, s.shading_normal, by_group);
                        by_group.iter().sum()
                    }
                };
                let radiance = reflectance * unshadowed;
                if unshadowed == Vec3::ZERO || count == 0 {
                    return AreaPixel { radiance, sums: ShadowSums::default(), irradiance: unshadowed };
                }
                let mut sums =
                    shadow::shadow_samples(lights, bvh, s, by_group, weights, i as u64, sums[i].count as u64, count);
                (sums.shadowed, sums.unshadowed) = (sums.shadowed * reflectance, sums.unshadowed * reflectance);
                AreaPixel { radiance, sums, irradiance: unshadowed }
            },
        )?;
        Some((pass, bands.iter().map(|band| band.2).sum()))
    }

    /// Progressive refinement while nothing moves: one more sub-frame — with
    /// `jitter_refinement`, a jittered G-buffer (box-filtered pixels: anti-aliasing) and its
    /// direct and indirect light; otherwise shadow samples only — adding
    /// `area_light_samples` shadow samples to every pixel, the visibility ratio filtered
    /// again with the narrower radius, and the image recomposed. Returns `None` (and changes
    /// nothing) when there is nothing to refine — no frame yet; without jitter, no area
    /// light or no samples asked — or when `cancel` was raised during the pass, so a new
    /// frame never waits for a whole refinement pass.
    pub fn refine(&mut self, cancel: &AtomicBool) -> Option<Refinement> {
        let jitter = self.settings.jitter_refinement;
        let shadows = !self.area_lights.is_empty() && self.settings.area_light_samples > 0;
        if !(jitter || shadows) {
            return None;
        }
        let t = Instant::now();
        let mut current = self.current.take()?;
        let refined = self.refine_current(&mut current, jitter, shadows, cancel);
        if refined.is_some() {
            self.find_edges(&mut current);
            self.image.pixels = self.picture(&current);
        }
        self.current = Some(current);
        refined?;
        Some(Refinement {
            area_samples_per_pixel: self.area_samples_per_pixel(),
            subframes: self.subframes(),
            photons_emitted: self.photons_emitted(),
            ms: t.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// [`Renderer::refine`]'s pass over the frame `current`; `None`, with the picture's sums
    /// unchanged, when cancelled.
    fn refine_current(
        &mut self,
        current: &mut Current,
        jitter: bool,
        shadows: bool,
        cancel: &AtomicBool,
    ) -> Option<()> {
        if self.cache.has_lost_cover() {
            self.fill_lost_cover_of(Some(current));
        }
        if jitter && self.settings.indirect_per_subframe {
            self.refine_photons(current, cancel);
        }
        let (centre, s) = (&current.view.gbuffer, &self.settings);
        let subframe = if jitter {
            Some(GBuffer::build_jittered(
                &self.scene,
                &self.bvh,
                &centre.camera,
                s.width,
                s.height,
                s.max_specular_depth,
                gbuffer::Jitter::Subframe(current.subframes.area.frames.max(1)),
                Some(cancel),
            )?)
        } else {
            None
        };
        let gbuffer = subframe.as_ref().unwrap_or(centre);
        let area = if self.area_lights.is_empty() {
            None
        } else {
            let sums = &current.subframes.area.shadow_sums;
            Some(self.area_pass(gbuffer, sums, |_| shadows, None, Some(cancel))?.0)
        };
        let lit = match &subframe {
            Some(g) => Some(self.punctual_pass(&current.lit, g, None, Some(cancel))?.0),
            None => None,
        };
        if let Some(pass) = area {
            // Without jitter the sub-frame is the centre again: its unshadowed light is
            // already in the mean, only the shadow samples are new.
            let (guides, width, samples) =
                (&current.view.guides, self.settings.width as usize, self.settings.area_light_samples);
            let area = &mut current.subframes.area;
            if !area.add(guides, width, &pass, jitter, 1.0, samples, Some(cancel)) {
                return None;
            }
        }
        if let (Some(g), Some(punctual)) = (subframe, lit) {
            let frames = &mut current.subframes;
            frames
                .punctual_sum
                .par_iter_mut()
                .zip(&punctual)
                .zip(&g.pixels)
                .for_each(|((a, l), px)| *a += seen(px, *l, true));
            frames.lit_frames += 1;
            if self.settings.indirect_per_subframe {
                let (indirect, used, _) =
                    self.indirect(&current.lit, Some(&current.last_used), &g, None, false, &mut FrameStats::default());
                let (mut l, frames) = (indirect, &mut current.subframes);
                seen_in_place(&g, &mut l, false);
                add_branches(&g, &mut current.lit, &mut l);
                if frames.indirect_outdated {
                    (frames.indirect_sum, frames.indirect_frames, frames.indirect_outdated) = (l, 1, false);
                } else {
                    frames.indirect_sum.par_iter_mut().zip(&l).for_each(|(a, b)| *a += *b);
                    frames.indirect_frames += 1;
                }
                current.last_used = used;
            }
        }
        current.subframes.refinements += 1;
        Some(())
    }

    /// The photon map of `rest_photon_factor` times the photons, if it is not built yet (at
    /// once: a mean restarted later would hold fewer sub-frames): the lighting is invalidated
    /// (the pass relights what it uses) and the indirect light's mean restarts with the pass.
    /// Once it is built, a scene with a caustic pass gets an independent caustic map each
    /// pass ([`RenderSettings::progressive_caustics`]), nothing else changed. A map that
    /// fails to build, or whose build `cancel` stopped, leaves the current one (a later pass
    /// at rest tries again).
    fn refine_photons(&mut self, current: &mut Current, cancel: &AtomicBool) {
        let lit = &mut current.lit;
        let factor = self.settings.rest_photon_factor;
        let base = &self.settings.photons;
        // The box estimate at rest: with 8× the photons the disks are √8 times smaller, so
        // the box's darkening along edges is small, and the hull's area, which makes the lit
        // side of a shadow's edge exact but leaves its dark side lit, adds light where
        // shadows are many (hall-64's rested mean 1.010 → 1.011; docs/CHOICES.md).
        let params = PhotonParams {
            emitted: base.emitted * factor as usize,
            caustic_candidates: base.caustic_candidates * factor as usize,
            filter: photons::Filter::Box,
            ..base.clone()
        };
        if lit.photon_factor >= factor {
            if self.settings.progressive_caustics && lit.photon_map.has_caustic_pass() {
                // An independent caustic map for this pass (the main photons, and the global
                // grid, taken from the map on screen): the passes' mean averages caustic maps
                // the way it averages pixel positions. The cache's lighting reads the global
                // map only and stays valid.
                let params = PhotonParams { caustic_seed: current.subframes.refinements as u64 + 1, ..params };
                let previous = Some(&lit.photon_map);
                if let Ok(Some(map)) =
                    PhotonMap::build_cancellable(&self.scene, &lit.lights, &self.bvh, &params, previous, Some(cancel))
                {
                    debug_assert!(std::sync::Arc::ptr_eq(&map.global, &lit.photon_map.global));
                    lit.photon_map = map;
                }
            }
            return;
        }
        let before = lit.rest_map_before.as_ref();
        if let Ok(Some(map)) =
            PhotonMap::build_cancellable(&self.scene, &lit.lights, &self.bvh, &params, before, Some(cancel))
        {
            lit.rest_map_before = None;
            let base = std::mem::replace(&mut lit.photon_map, map);
            lit.branch_irradiance.clear();
            lit.base_map = lit.base_map.take().or(Some(base));
            lit.photon_factor = factor;
            self.lighting.invalidate();
            current.indirect_carriable = false;
            current.subframes.indirect_outdated = true;
        }
    }

    /// Photons emitted for the photon map on screen (more after refinement at rest).
    pub fn photons_emitted(&self) -> usize {
        self.current.as_ref().map_or(0, |c| self.settings.photons.emitted * c.lit.photon_factor as usize)
    }

    /// Refines (without cancellation) until the frame holds `subframes` sub-frames (with
    /// jittered refinement: samples per pixel of the box filter; without, shadow passes):
    /// the rested frame `relume render` writes. Returns the time the passes took, ms.
    pub fn refine_to(&mut self, subframes: u32) -> f64 {
        let never = AtomicBool::new(false);
        let mut ms = 0.0;
        while self.subframes() < subframes {
            match self.refine(&never) {
                Some(r) => ms += r.ms,
                None => break,
            }
        }
        ms
    }

    /// Sub-frames in the picture: the frame after the last change and the refinement passes
    /// since (0 before the first frame).
    pub fn subframes(&self) -> u32 {
        self.current.as_ref().map_or(0, |c| 1 + c.subframes.refinements)
    }

    /// Resolves the geometric edges of the picture on screen if it is a pixel-centre one
    /// (a camera move's frame does not, [`RenderSettings::resolve_edges`]): for a frame that is
    /// the result (`relume render --spp 1`), or compared with one that resolved them. Returns
    /// the edge pixels resolved.
    pub fn resolve_edges(&mut self) -> usize {
        let Some(mut current) = self.current.take() else { return 0 };
        let (n, _) = self.find_edges(&mut current);
        if n > 0 {
            self.image.pixels = self.picture(&current);
        }
        self.current = Some(current);
        n
    }

    /// Finds the edge pixels of `current`'s view if its picture is a pixel-centre one and
    /// they are not known yet ([`RenderSettings::resolve_edges`]); returns how many it has
    /// and the ms it took.
    fn find_edges(&self, current: &mut Current) -> (usize, f64) {
        if !self.settings.resolve_edges || !current.subframes.at_centres() {
            return (0, 0.0);
        }
        let view = &mut current.view;
        if let Some(edges) = &view.edges {
            return (edges.pixels.len(), 0.0);
        }
        let t = Instant::now();
        let edges =
            gbuffer::EdgeCoverage::find(&self.scene, &self.bvh, &view.gbuffer, self.settings.max_specular_depth);
        let n = edges.pixels.len();
        view.edges = Some(edges);
        (n, t.elapsed().as_secs_f64() * 1e3)
    }

    /// The picture of `current`: its sub-frames composed, the edge pixels of a pixel-centre
    /// frame resolved from their sub-pixel samples where the view has them
    /// ([`Renderer::find_edges`]; the jittered sub-frames box-filter the pixels themselves).
    fn picture(&self, current: &Current) -> Vec<Vec3> {
        let mut pixels = compose(&current.subframes, !self.area_lights.is_empty());
        if current.subframes.at_centres()
            && let Some(edges) = &current.view.edges
        {
            edges.resolve(&mut pixels);
        }
        pixels
    }

    /// Area-light shadow samples per pixel in the current direct light, on average.
    pub fn area_samples_per_pixel(&self) -> f32 {
        match &self.current {
            Some(c) if !self.area_lights.is_empty() => c.subframes.area.shadow_samples,
            _ => 0.0,
        }
    }

    /// The visibility-ratio filter's radius in pixels for the current samples per pixel
    /// (each pixel's own follows its own count).
    pub fn shadow_filter_radius(&self) -> usize {
        let samples = self.area_samples_per_pixel();
        if samples > 0.0 { shadow::filter_radius(samples) } else { 0 }
    }

    /// Direct radiance per pixel as the camera sees it (emission seen, punctual and area
    /// lights reflected, through the specular throughput), W/(m²·sr), averaged over the
    /// sub-frames; empty before the first frame.
    pub fn direct_image(&self) -> Vec<Vec3> {
        let Some(c) = &self.current else { return Vec::new() };
        let f = &c.subframes;
        let (lit, area) = (1.0 / f.lit_frames.max(1) as f32, 1.0 / f.area.frames.max(1) as f32);
        let has_area = !self.area_lights.is_empty();
        (0..f.punctual_sum.len())
            .into_par_iter()
            .map(|i| {
                f.punctual_sum[i] * lit + if has_area { f.area.sum[i] * area * f.area.ratio[i] } else { Vec3::ZERO }
            })
            .collect()
    }

    /// Indirect radiance per pixel as the camera sees it (cache + caustics, through the
    /// specular throughput, and the glass branches' light from the photon map), W/(m²·sr),
    /// averaged over the sub-frames; empty before the first frame.
    pub fn indirect_image(&self) -> Vec<Vec3> {
        let Some(c) = &self.current else { return Vec::new() };
        let scale = 1.0 / c.subframes.indirect_frames.max(1) as f32;
        c.subframes.indirect_sum.par_iter().map(|l| *l * scale).collect()
    }

    /// The cache points the last frame's pixels used (sorted), if a frame was rendered.
    pub fn cache_points_used(&self) -> Option<&[u32]> {
        self.current.as_ref().map(|c| c.last_used.as_slice())
    }

    /// Per pixel of the last frame, the sum of the Ward weights of the usable cache points
    /// at a_render (0 for the background, or where no point is usable).
    pub fn ward_weight_sums(&self) -> Vec<f32> {
        let Some(gbuffer) = self.gbuffer() else { return Vec::new() };
        let a = self.settings.a_render.unwrap_or(self.cache.params().a_render);
        gbuffer
            .pixels
            .par_iter()
            .map(|px| {
                let Some(s) = px.surface.as_ref() else { return 0.0 };
                let mut sum = 0.0f32;
                self.cache.for_each_usable(s.position, s.shading_normal, a, |_, w| sum += w.min(1e30));
                sum
            })
            .collect()
    }

    /// Whether a frame after a change leaves covered holes to the refinement passes
    /// ([`RenderSettings::defer_covered_holes`]: only where those recompute indirect light).
    fn defers_covered_holes(&self) -> bool {
        let s = &self.settings;
        s.defer_covered_holes && s.jitter_refinement && s.indirect_per_subframe
    }

    /// Indirect radiance per pixel, (ρ/π)·E from the cache: interpolate where every usable
    /// point is fresh; relight the stale ones used; gather new points at holes; interpolate
    /// the rest.
    /// Returns the radiance, the cache points the pixels used (sorted) and the irradiance
    /// (cache and caustic map, W/m²). `same_view_used`: the points the previous sub-frame of
    /// the same view used, relit before the pass, so that the pass finds them fresh and no
    /// pixel waits for a second pass. Pixels whose irradiance `carried` holds take it (and
    /// use no point). `defer_covered`: holes with a stand-in wait for a later pass
    /// ([`RenderSettings::defer_covered_holes`]); their irradiance is returned as NaN, so
    /// that no view carries it.
    fn indirect(
        &mut self,
        lit: &Lit,
        same_view_used: Option<&[u32]>,
        gbuffer: &GBuffer,
        carried: Option<&[Shading]>,
        defer_covered: bool,
        stats: &mut FrameStats,
    ) -> (Vec<Vec3>, Vec<u32>, Vec<Vec3>) {
        let map = &lit.photon_map;
        let mut early_relight_ms = 0.0;
        if let Some(ids) = same_view_used {
            let t = Instant::now();
            let relit = self.lighting.relight(&self.cache, &self.scene, map, ids);
            stats.cache_points_relit += relit.points_relit;
            stats.samples_estimated += relit.samples_estimated;
            early_relight_ms = t.elapsed().as_secs_f64() * 1e3;
        }
        let t = Instant::now();
        let a = self.settings.a_render.unwrap_or(self.cache.params().a_render);
        let words = self.cache.n_points().div_ceil(64);

        #[derive(Clone, Copy, PartialEq)]
        enum Pass {
            /// Irradiance from the cache.
            Done(Vec3),
            /// Irradiance carried over, caustics included.
            Carried(Vec3),
            Stale,
            Hole,
            /// A hole left to a later pass, lit from the points usable at the stand-in
            /// threshold (marked used, so that they are relit).
            StandIn,
            /// Its stand-in's irradiance, not to be carried.
            StoodIn(Vec3),
            Background,
        }
        let (cache, lighting) = (&self.cache, &self.lighting);
        let has_budget = self.settings.max_new_points_per_pass.is_some();
        let mut first = par_vec(gbuffer.pixels.len(), Pass::Background);
        // Each band marks the cache points its pixels use in a bitset of its own.
        let marks = fill_tiled_with(
            &mut first,
            gbuffer.width as usize,
            None,
            || vec![0u64; words],
            |used, i| {
                let Some(s) = gbuffer.pixels[i].surface.as_ref() else { return Pass::Background };
                if let Some(e) = carried.and_then(|c| c[i].known_indirect()) {
                    return Pass::Carried(e);
                }
                let g = cache.gather_usable(lighting, s.position, s.shading_normal, a, used.as_mut_slice());
                // The points usable at a relaxed threshold `k`·a, marked used (so that they are
                // relit): whether there are any.
                let usable_at = |k: f32, used: &mut Vec<u64>| {
                    cache.gather_usable(lighting, s.position, s.shading_normal, k * a, used.as_mut_slice()).n_used > 0
                };
                match (g.n_used > 0, g.stale) {
                    (false, _) if defer_covered && usable_at(STAND_IN_THRESHOLD, used) => Pass::StandIn,
                    (false, _) => {
                        // A hole the budget may leave waiting: its stand-ins are relit too.
                        if has_budget {
                            usable_at(2.0 * STAND_IN_THRESHOLD, used);
                        }
                        Pass::Hole
                    }
                    (true, true) => Pass::Stale,
                    (true, false) => Pass::Done(g.weighted_irradiance / g.weight_sum),
                }
            },
        )
        .expect("not cancellable");
        let mut used = vec![0u64; words];
        for band in &marks {
            used.iter_mut().zip(band).for_each(|(u, b)| *u |= b);
        }
        let first_ms = t.elapsed().as_secs_f64() * 1e3;

        // Relight the stale points pixels use.
        let t = Instant::now();
        let mut used_ids: Vec<u32> =
            (0..self.cache.n_points() as u32).filter(|&k| used[(k >> 6) as usize] >> (k & 63) & 1 == 1).collect();
        stats.cache_points_used = used_ids.len();
        let relit = self.lighting.relight(&self.cache, &self.scene, map, &used_ids);
        stats.cache_points_relit += relit.points_relit;
        stats.samples_estimated += relit.samples_estimated;

        // Holes: gather new cache points there (in pixel order: deterministic).
        let holes: Vec<GatherSite> = first
            .par_iter()
            .zip(&gbuffer.pixels)
            .filter(|(p, _)| **p == Pass::Hole)
            .filter_map(|(_, px)| {
                px.surface.map(|s| GatherSite {
                    position: s.position,
                    geometric_normal: s.geometric_normal,
                    shading_normal: s.shading_normal,
                    triangle: s.triangle,
                })
            })
            .collect();
        let mut budgeted = false;
        let before = self.cache.n_points();
        if !holes.is_empty() {
            let filling = Instant::now();
            let budget = self.settings.max_new_points_per_pass.unwrap_or(usize::MAX);
            stats.holes_filled = self.cache.add_points(&self.scene, &self.bvh, &holes, budget).added;
            budgeted = stats.holes_filled >= budget;
            self.lighting.grow(&self.cache);
            let new: Vec<u32> = (before as u32..self.cache.n_points() as u32).collect();
            let relit = self.lighting.relight(&self.cache, &self.scene, map, &new);
            used_ids.extend(&new);
            stats.cache_points_relit += relit.points_relit;
            stats.samples_estimated += relit.samples_estimated;
            stats.cache_points = self.cache.n_points();
            stats.hole_filling_ms = filling.elapsed().as_secs_f64() * 1e3;
        }
        stats.relight_ms = early_relight_ms + t.elapsed().as_secs_f64() * 1e3;

        // Second pass, over the pixels that had to wait, and those the points just added
        // reach (the first pass interpolated them without: as if they had waited, so the
        // frame does not depend on which points happened to be fresh).
        let t = Instant::now();
        let (cache, lighting) = (&self.cache, &self.lighting);
        let added = cache.n_points() > before;
        let waiting: Vec<usize> = first
            .par_iter()
            .enumerate()
            .filter(|&(i, p)| match p {
                Pass::Stale | Pass::Hole | Pass::StandIn => true,
                Pass::Done(_) if added => gbuffer.pixels[i]
                    .surface
                    .as_ref()
                    .is_some_and(|s| cache.added_point_usable(s.position, s.shading_normal, a, before as u32)),
                _ => false,
            })
            .map(|(i, _)| i)
            .collect();
        let late: Vec<Option<(Vec3, bool)>> = waiting
            .par_iter()
            .map(|&i| {
                let s = gbuffer.pixels[i].surface.as_ref().expect("waiting pixels see a surface");
                let exact = cache.interpolate(lighting, s.position, s.shading_normal, a);
                // A covered hole, or one deferred by the budget: the points usable at 2a
                // (a covered hole's, relit above), else at 4a, stand in.
                let stand_in = || {
                    [STAND_IN_THRESHOLD, 2.0 * STAND_IN_THRESHOLD]
                        .into_iter()
                        .find_map(|k| cache.interpolate(lighting, s.position, s.shading_normal, k * a))
                };
                match (exact, budgeted || first[i] == Pass::StandIn) {
                    (Some(e), _) => Some((e.irradiance, false)),
                    (None, true) => stand_in().map(|e| (e.irradiance, true)),
                    (None, false) => None,
                }
            })
            .collect();
        // The waiting pixels' irradiance goes into `first`, so that one pass makes both
        // outputs.
        for (&i, l) in waiting.iter().zip(&late) {
            first[i] = match l {
                Some((e, true)) => Pass::StoodIn(*e),
                Some((e, false)) => Pass::Done(*e),
                None => Pass::Done(Vec3::ZERO),
            };
        }
        stats.deferred_pixels = late.iter().filter(|l| l.is_some_and(|(_, deferred)| deferred)).count();
        stats.unfilled_pixels = late.iter().filter(|l| l.is_none()).count();
        // Irradiance: the cache's plus the caustic map's, or the carried sum; and the
        // reflected radiance.
        let (radiance, irradiance): (Vec<Vec3>, Vec<Vec3>) = first
            .par_iter()
            .zip(&gbuffer.pixels)
            .map(|(p, px)| {
                let Some(s) = px.surface.as_ref() else { return (Vec3::ZERO, Vec3::ZERO) };
                let e = match p {
                    Pass::Done(e) => *e + map.caustic_irradiance(s.position, s.geometric_normal),
                    Pass::Carried(e) => *e,
                    Pass::StoodIn(e) => {
                        let e = *e + map.caustic_irradiance(s.position, s.geometric_normal);
                        return (s.albedo / PI * e, Vec3::NAN);
                    }
                    _ => Vec3::ZERO,
                };
                (s.albedo / PI * e, e)
            })
            .unzip();
        stats.indirect_ms = first_ms + t.elapsed().as_secs_f64() * 1e3;
        (radiance, used_ids, irradiance)
    }
}
