//! The regression suite: fixed cameras and light moves on scenes a, b and c, compared with
//! committed path-traced references (`assets/refs/*.exr`, made by `cargo xtask refs`) by
//! relMSE (ε = 1e-2) and mean FLIP, against the thresholds in `assets/refs/thresholds.json`.
//! Run by `cargo xtask regress [--full]`; the scene-a cases at the CI size run in the tests.

use cache::{BakeParams, Cache};
use geometry::{Bvh, Scene};
use glam::Vec3;
use render::pathtracer::{PathSettings, Progressive};
use render::{Exposure, Image, RenderSettings, Renderer};
use std::path::{Path, PathBuf};

/// The size the references are committed at (the suite's CI size).
pub const CI_SIZE: u32 = 128;
/// The paper's size (`--full`; references made on demand).
pub const FULL_SIZE: u32 = 512;

/// Samples per pixel of the committed references (`cargo xtask refs`' default).
pub const REFERENCE_SPP: u32 = 1024;

/// One regression case: a scene, the bulb where the frame is rendered (if any), and whether
/// the frame comes from a light move (relit from the bulb's rest position).
///
/// Scene c has no bulb: the reference path tracer cannot find paths that reach a point light
/// through a mirror or glass (a delta light is never hit by a sampled direction), so its
/// image of a bulb in scene c lacks the bulb's caustics and everything they light, which
/// photon mapping has — ours came out 4.8 % brighter than it there, and within 0.2 % with the
/// Cornell area light alone. A light move in c waits for moving area lights (issue 13).
///
/// A case with `object` moves that object after the first frame (the cache follows the move);
/// its `fresh` twin bakes the moved scene instead, for the comparison: the same reference.
#[derive(Clone, Copy, Debug)]
pub struct RegressCase {
    pub name: &'static str,
    pub scene: &'static str,
    pub bulb: Option<Vec3>,
    pub moved_from: Option<Vec3>,
    pub object: Option<ObjectMove>,
    /// Baked in the moved scene (not moved after the bake).
    pub fresh: bool,
}

/// An object of a case's scene moved by `by`, m.
#[derive(Clone, Copy, Debug)]
pub struct ObjectMove {
    pub object: &'static str,
    pub by: Vec3,
}

const REST: Vec3 = Vec3::new(0.278, 0.40, 0.28);
const MOVED: Vec3 = Vec3::new(0.15, 0.35, 0.40);

pub fn cases() -> Vec<RegressCase> {
    let case =
        |name, scene, bulb, moved_from| RegressCase { name, scene, bulb, moved_from, object: None, fresh: false };
    let object_move = |name, scene, object, by: [f32; 3], fresh| RegressCase {
        object: Some(ObjectMove { object, by: Vec3::from(by) }),
        fresh,
        ..case(name, scene, Some(REST), None)
    };
    vec![
        case("a-rest", "cornell-spheres", Some(REST), None),
        case("a-moved", "cornell-spheres", Some(MOVED), Some(REST)),
        object_move("a-sphere", "cornell-spheres", "front sphere", [0.1, 0.0, 0.0], false),
        object_move("a-sphere-fresh", "cornell-spheres", "front sphere", [0.1, 0.0, 0.0], true),
        case("b-rest", "cornell-dragon", Some(REST), None),
        case("b-moved", "cornell-dragon", Some(MOVED), Some(REST)),
        object_move("b-dragon", "cornell-dragon", "dragon", [0.1, 0.0, 0.0], false),
        object_move("b-dragon-fresh", "cornell-dragon", "dragon", [0.1, 0.0, 0.0], true),
        object_move("b-panel", "cornell-dragon", "light", [0.1, 0.0, 0.0], false),
        object_move("b-panel-fresh", "cornell-dragon", "light", [0.1, 0.0, 0.0], true),
        case("c-rest", "cornell-specular", None, None),
    ]
}

/// The scene of a case with its bulb at `position`, if any (the Cornell area light stays on),
/// its objects at rest.
pub fn case_scene(case: &RegressCase, position: Option<Vec3>) -> Scene {
    let mut scene = geometry::builtin_scene(case.scene).expect("built-in scene");
    if let Some(position) = position {
        scene.add_light(render::shots::bulb(position)).expect("a valid bulb");
    }
    scene
}

/// The object a case moves and its pose after the move, in `scene`.
pub fn moved_pose(case: &RegressCase, scene: &Scene) -> Option<(usize, geometry::Pose)> {
    let m = case.object?;
    let o = scene.find_object(m.object).expect("the case's object exists");
    let pose = scene.objects()[o].pose;
    Some((o, geometry::Pose { translation: pose.translation + m.by, ..pose }))
}

pub fn refs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/refs")
}

/// A fresh twin shares its case's reference.
pub fn reference_path(case: &RegressCase, size: u32) -> PathBuf {
    refs_dir().join(format!("{}-{size}.exr", case.name.trim_end_matches("-fresh")))
}

/// Where the second, independent reference of a case goes (`cargo xtask refs --second`):
/// what the committed one's own noise is told apart by. Those of a-rest and c-rest at 512²,
/// the cases whose rRMSE the indirect-accuracy issue sets a target for, are committed.
pub fn second_reference_path(case: &RegressCase, size: u32) -> PathBuf {
    refs_dir().join("second").join(format!("{}-{size}.exr", case.name.trim_end_matches("-fresh")))
}

/// The seed of the second references' paths (xor the reference path tracer's).
pub const SECOND_REFERENCE_SEED: u64 = 0x5ec0_2d00_0000;

/// The path-traced reference of a case (of the scene after its moves).
pub fn render_reference(case: &RegressCase, size: u32, spp: u32) -> Image {
    render_reference_seeded(case, size, spp, PathSettings::default().seed)
}

/// [`render_reference`] from another seed: an independent estimate of the same image.
pub fn render_reference_seeded(case: &RegressCase, size: u32, spp: u32, seed: u64) -> Image {
    let mut scene = case_scene(case, case.bulb);
    if let Some((o, pose)) = moved_pose(case, &scene) {
        scene.set_pose(o, pose).expect("a valid pose");
    }
    let bvh = Bvh::build(&scene);
    let mut estimate = Progressive::new(size, size);
    estimate.refine(&scene, scene.lights(), &bvh, &scene.cameras[0], &PathSettings { seed, ..Default::default() }, spp);
    estimate.image()
}

/// Our frame's own error and the committed reference's own noise, told apart by the second,
/// independent reference of the case (`cargo xtask refs --second`) — `None` without one.
///
/// A frame's `rrmse_masked`² against the reference is its error against the true image²
/// plus the reference's noise² (the two are independent), so no frame measures below that
/// noise. With three images whose errors are independent — ours (e), the reference (n₁),
/// the second reference (n₂) — the three pairwise differences give each one's share (the
/// "three-cornered hat" of clock comparisons): d(ours, ref)² = e² + n₁², d(ours, second)² =
/// e² + n₂², d(ref, second)² = n₁² + n₂², so e² = (d(ours, ref)² + d(ours, second)² −
/// d(ref, second)²) / 2. Unlike d(ref, second)/√2, this does not assume the two references
/// equally noisy (a-rest's committed reference holds 0.028 of noise, its second 0.020). The
/// same for `block_bias_rms`, a root mean square over blocks too.
pub fn separate_reference_noise(
    case: &RegressCase,
    size: u32,
    ours: &Image,
    emitter_mask: &[bool],
) -> Option<Separated> {
    let reference = load_reference(case, size).ok()?;
    let second = Image::load_exr(&second_reference_path(case, size)).ok()?;
    separate(ours, &reference, &second, emitter_mask)
}

/// [`separate_reference_noise`] of these images; `None` when their sizes differ.
pub fn separate(ours: &Image, reference: &Image, second: &Image, emitter_mask: &[bool]) -> Option<Separated> {
    let size = |i: &Image| (i.width, i.height);
    if size(second) != size(reference) || size(ours) != size(reference) {
        return None;
    }
    let (to_reference, _) = compare(ours, reference, emitter_mask);
    let (to_second, _) = compare(ours, second, emitter_mask);
    let (between, _) = compare(second, reference, emitter_mask);
    // Each share from its three pairwise figures (clamped at 0: the estimate is noisy too).
    let shares = |f: fn(&Metrics) -> f64| {
        let (a, b, c) = (f(&to_reference).powi(2), f(&to_second).powi(2), f(&between).powi(2));
        (((a + b - c) / 2.0).max(0.0).sqrt(), ((a - b + c) / 2.0).max(0.0).sqrt())
    };
    let (rrmse_own, rrmse_reference_noise) = shares(|m| m.rrmse_masked);
    let (block_bias_own, block_bias_reference_noise) = shares(|m| m.block_bias_rms);
    Some(Separated { rrmse_own, rrmse_reference_noise, block_bias_own, block_bias_reference_noise })
}

/// What [`separate_reference_noise`] finds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Separated {
    /// Our frame's `rrmse_masked` against the true image.
    pub rrmse_own: f64,
    /// The committed reference's share of `rrmse_masked`.
    pub rrmse_reference_noise: f64,
    /// Our frame's `block_bias_rms` against the true image.
    pub block_bias_own: f64,
    /// The committed reference's share of `block_bias_rms`.
    pub block_bias_reference_noise: f64,
}

/// Which frame of a case is compared.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rest {
    /// The frame right after the move (the camera arriving, or the light moved): what a
    /// user sees while moving.
    Moving,
    /// Refined at rest to this many samples per pixel (jittered sub-frames, each adding
    /// shadow samples; deterministic).
    Samples(u32),
    /// Refined at rest for this long, s (what `cargo xtask regress` reports: the figure
    /// depends on the machine).
    Seconds(f64),
}

impl Rest {
    /// The label in reports and threshold keys.
    pub fn label(self) -> String {
        match self {
            Rest::Moving => "moving".into(),
            Rest::Samples(n) => format!("{n}spp"),
            Rest::Seconds(s) => format!("rest{s}s"),
        }
    }
}

/// Our frame of a case and what the metrics need of it.
pub struct Frame {
    pub image: Image,
    /// Pixels that see an emitter (directly or through mirrors), grown by
    /// [`EMITTER_MARGIN`] pixels: left out of the masked metrics.
    pub emitter_mask: Vec<bool>,
    /// Samples per pixel (sub-frames) in the image.
    pub samples_per_pixel: u32,
    /// Area-light shadow samples per pixel in the image.
    pub shadow_samples_per_pixel: f32,
    /// The frame's own time (render + refinement), ms.
    pub ms: f64,
}

/// Pixels around an emitter left out of the masked metrics (the reference's box-filtered
/// emitter edge against our point-sampled one).
pub const EMITTER_MARGIN: usize = 4;

/// Our frame of a case: bake (the paper's parameters), render; a moved case renders at
/// the rest position first, then relights; then refines as `rest` says.
pub fn render_ours(case: &RegressCase, size: u32, rest: Rest) -> Frame {
    let mut scene = case_scene(case, case.moved_from.or(case.bulb));
    let moved = moved_pose(case, &scene);
    if case.fresh
        && let Some((o, pose)) = moved
    {
        // The moved scene as a file of it would give it: the moved pose is its rest pose.
        scene.set_pose(o, pose).expect("a valid pose");
        scene = Scene::from_parts(scene.to_parts(), geometry::NonFinitePolicy::Reject).expect("a valid scene").0;
    }
    let bvh = Bvh::build(&scene);
    let cache = Cache::bake(&scene, &bvh, &BakeParams::paper(), &|_, _, _| {}).expect("bake");
    let settings = RenderSettings { width: size, height: size, ..Default::default() };
    let camera = scene.cameras[0].clone();
    let mut renderer = Renderer::new(scene.clone(), bvh, cache, settings).expect("renderer");
    let mut stats = renderer.render(&camera, scene.lights()).expect("frame");
    if case.moved_from.is_some() {
        // At rest before the light moves (the area light's sub-frames are kept).
        if let Rest::Samples(n) = rest {
            renderer.refine_to(n);
        }
        let moved = case_scene(case, case.bulb);
        stats = renderer.render(&camera, moved.lights()).expect("frame");
    }
    if !case.fresh
        && let Some(m) = moved
    {
        // At rest before the object moves, as before a light move.
        if let Rest::Samples(n) = rest {
            renderer.refine_to(n);
        }
        renderer.move_objects(&[m]).expect("a valid move");
        stats = renderer.render(&camera, scene.lights()).expect("frame");
    }
    let mut ms = stats.total_ms;
    match rest {
        Rest::Moving => {}
        Rest::Samples(n) => ms += renderer.refine_to(n),
        Rest::Seconds(seconds) => {
            let never = std::sync::atomic::AtomicBool::new(false);
            let start = std::time::Instant::now();
            while start.elapsed().as_secs_f64() < seconds {
                if renderer.refine(&never).is_none() {
                    break;
                }
            }
            ms += start.elapsed().as_secs_f64() * 1e3;
        }
    }
    Frame {
        image: renderer.image().clone(),
        emitter_mask: emitter_mask(renderer.gbuffer().expect("rendered")),
        samples_per_pixel: renderer.subframes(),
        shadow_samples_per_pixel: renderer.area_samples_per_pixel(),
        ms,
    }
}

/// The pixels that see an emitter (directly or through mirrors), grown by
/// [`EMITTER_MARGIN`] pixels: what the masked metrics leave out.
pub fn emitter_mask(gbuffer: &render::GBuffer) -> Vec<bool> {
    let sees_emitter: Vec<bool> = gbuffer.pixels.iter().map(|p| p.emitted != Vec3::ZERO).collect();
    grow(&sees_emitter, gbuffer.width as usize, EMITTER_MARGIN)
}

/// `mask` grown by `margin` pixels (a square neighbourhood).
pub fn grow(mask: &[bool], width: usize, margin: usize) -> Vec<bool> {
    let height = mask.len() / width;
    let mut out = vec![false; mask.len()];
    for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        let (x, y) = (i % width, i / width);
        for yy in y.saturating_sub(margin)..(y + margin + 1).min(height) {
            for xx in x.saturating_sub(margin)..(x + margin + 1).min(width) {
                out[yy * width + xx] = true;
            }
        }
    }
    out
}

/// How far an image is from its reference.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Metrics {
    /// Mean over pixels and channels of (x − r)² / (r² + ε), ε = 1e-2.
    pub rel_mse: f64,
    /// Mean FLIP error of the tone-mapped images (both with the reference's exposure).
    pub flip: f64,
    /// sqrt(mean((x − r)²)) / mean(r) over the channels of pixels outside the emitter mask.
    pub rrmse_masked: f64,
    /// RMS over 16×16-pixel blocks of the relative difference of their mean luminance
    /// (blocks touching the emitter mask, or black in the reference, left out): the
    /// structured error that noise does not explain.
    pub block_bias_rms: f64,
    /// 99th percentile of the blocks' |relative difference|.
    pub block_bias_p99: f64,
    /// Mean luminance over the pixels outside the mask, ours / the reference's.
    pub mean_ratio: f64,
}

/// Side of the blocks of [`Metrics::block_bias_rms`].
pub const BIAS_BLOCK: usize = 16;

fn luminance(c: Vec3) -> f64 {
    (0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z) as f64
}

/// The metrics, and the FLIP error map (magma colours) as sRGB bytes. `emitter_mask` marks
/// the pixels the masked metrics leave out (empty: none).
pub fn compare(ours: &Image, reference: &Image, emitter_mask: &[bool]) -> (Metrics, Vec<u8>) {
    let rel_mse = ours.rel_mse(reference);
    let masked = |i: usize| emitter_mask.get(i).copied().unwrap_or(false);
    let (mut squared, mut sum_ref, mut lum_ours, mut lum_ref, mut n) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0usize);
    for (i, (a, b)) in ours.pixels.iter().zip(&reference.pixels).enumerate().filter(|(i, _)| !masked(*i)) {
        let _ = i;
        squared += (*a - *b).powf(2.0).element_sum() as f64;
        sum_ref += b.element_sum() as f64;
        lum_ours += luminance(*a);
        lum_ref += luminance(*b);
        n += 3;
    }
    let rrmse_masked = if sum_ref > 0.0 { (squared / n as f64).sqrt() / (sum_ref / n as f64) } else { 0.0 };
    let biases: Vec<f64> = block_biases(ours, reference, emitter_mask).into_iter().flatten().collect();
    let block_bias_rms =
        if biases.is_empty() { 0.0 } else { (biases.iter().map(|b| b * b).sum::<f64>() / biases.len() as f64).sqrt() };
    let mut magnitudes: Vec<f64> = biases.iter().map(|b| b.abs()).collect();
    magnitudes.sort_by(f64::total_cmp);
    let block_bias_p99 =
        magnitudes.get(((magnitudes.len() as f64 * 0.99).ceil() as usize).saturating_sub(1)).copied().unwrap_or(0.0);
    let mean_ratio = if lum_ref > 0.0 { lum_ours / lum_ref } else { 1.0 };
    let exposure = Exposure::Fixed(reference.exposure_scale(Exposure::Auto));
    let to_flip = |img: &Image| nv_flip::FlipImageRgb8::with_data(img.width, img.height, &img.to_srgb8(exposure));
    let error = nv_flip::flip(to_flip(reference), to_flip(ours), nv_flip::DEFAULT_PIXELS_PER_DEGREE);
    let flip = nv_flip::FlipPool::from_image(&error).mean() as f64;
    let map = error.apply_color_lut(&nv_flip::magma_lut()).to_vec();
    (Metrics { rel_mse, flip, rrmse_masked, block_bias_rms, block_bias_p99, mean_ratio }, map)
}

/// Per [`BIAS_BLOCK`]² block, row by row (`width.div_ceil(BIAS_BLOCK)` a row), the relative
/// difference of its mean luminance to the reference's; `None` for blocks touching
/// `emitter_mask` (empty: none) or black in the reference.
pub fn block_biases(ours: &Image, reference: &Image, emitter_mask: &[bool]) -> Vec<Option<f64>> {
    let masked = |i: usize| emitter_mask.get(i).copied().unwrap_or(false);
    let (width, height) = (ours.width as usize, ours.height as usize);
    let mut biases = Vec::new();
    for by in (0..height).step_by(BIAS_BLOCK) {
        for bx in (0..width).step_by(BIAS_BLOCK) {
            let pixels: Vec<usize> = (by..(by + BIAS_BLOCK).min(height))
                .flat_map(|y| (bx..(bx + BIAS_BLOCK).min(width)).map(move |x| y * width + x))
                .collect();
            let (o, r): (f64, f64) = pixels
                .iter()
                .map(|&i| (luminance(ours.pixels[i]), luminance(reference.pixels[i])))
                .fold((0.0, 0.0), |s, x| (s.0 + x.0, s.1 + x.1));
            let left_out = pixels.iter().any(|&i| masked(i)) || r <= 1e-6 * pixels.len() as f64;
            biases.push((!left_out).then(|| (o - r) / r));
        }
    }
    biases
}

/// Thresholds per case, frame and size, from `assets/refs/thresholds.json`:
/// `{ "a-rest-16spp-128": { "rel_mse": …, "flip": … }, … }`.
pub fn thresholds() -> Result<serde_json::Value, String> {
    let path = refs_dir().join("thresholds.json");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// The reference image of a case.
pub fn load_reference(case: &RegressCase, size: u32) -> Result<Image, String> {
    let path = reference_path(case, size);
    let reference = Image::load_exr(&path).map_err(|e| format!("no reference ({e}); run `cargo xtask refs`"))?;
    if (reference.width, reference.height) != (size, size) {
        return Err(format!("{} is {}×{}, expected {size}²", path.display(), reference.width, reference.height));
    }
    Ok(reference)
}

/// Compares one frame of a case with its reference: Ok((metrics, error map)) or a reason.
pub fn measure(case: &RegressCase, size: u32, ours: &Frame) -> Result<(Metrics, Vec<u8>), String> {
    let reference = load_reference(case, size)?;
    if !ours.image.is_finite() {
        return Err("the image has a NaN or Inf pixel".into());
    }
    Ok(compare(&ours.image, &reference, &ours.emitter_mask))
}

/// Checks metrics of a case's frame against the thresholds of `{case}-{rest}-{size}` in
/// `assets/refs/thresholds.json` (the fields present there, each an upper bound).
pub fn within_thresholds(case: &RegressCase, size: u32, rest: Rest, metrics: &Metrics) -> Result<(), String> {
    let all = thresholds()?;
    let key = format!("{}-{}-{size}", case.name, rest.label());
    let limits = all.get(&key).and_then(|t| t.as_object()).ok_or(format!("thresholds.json has no {key}"))?;
    let value = serde_json::to_value(metrics).map_err(|e| e.to_string())?;
    let mut over = Vec::new();
    for (field, limit) in limits {
        let (Some(got), Some(limit)) = (value.get(field).and_then(|v| v.as_f64()), limit.as_f64()) else {
            return Err(format!("thresholds.json: {key}.{field} is not a metric with a number"));
        };
        if got > limit {
            over.push(format!("{field} {got:.5} (limit {limit})"));
        }
    }
    if over.is_empty() { Ok(()) } else { Err(over.join(", ")) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grey image with each pixel offset by `amplitude` × ±1 as `sign(x, y)` says.
    fn perturbed(amplitude: f32, sign: impl Fn(u32, u32) -> bool) -> Image {
        let (width, height) = (32, 32);
        let pixels = (0..width * height)
            .map(|i| Vec3::splat(1.0 + if sign(i % width, i / width) { amplitude } else { -amplitude }))
            .collect();
        Image { width, height, pixels }
    }

    /// Three images whose offsets from the same grey are mutually orthogonal (zero-mean
    /// checkers along x, along y, and along both in 2×2 cells): the three-cornered hat gets
    /// each one's error back exactly, however unequal the two references' noise.
    #[test]
    fn separation_recovers_each_images_error() {
        let (e, n1, n2) = (0.01, 0.03, 0.02);
        let ours = perturbed(e, |x, _| x % 2 == 0);
        let reference = perturbed(n1, |_, y| y % 2 == 0);
        let second = perturbed(n2, |x, y| (x / 2 + y / 2) % 2 == 0);
        let s = separate(&ours, &reference, &second, &[]).expect("same sizes");
        assert!((s.rrmse_own - e as f64).abs() < 1e-6, "{s:?}");
        assert!((s.rrmse_reference_noise - n1 as f64).abs() < 1e-6, "{s:?}");
        // Each 16-px block averages the checkers out: no block bias anywhere.
        assert!(s.block_bias_own < 1e-6 && s.block_bias_reference_noise < 1e-6, "{s:?}");
        let other = Image { width: 8, ..ours.clone() };
        assert!(separate(&other, &reference, &second, &[]).is_none());
    }
}
