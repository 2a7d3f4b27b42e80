//! The regression suite: fixed cameras and light moves on scenes a and b, compared with
//! committed path-traced references (`assets/refs/*.exr`, made by `cargo xtask refs`) by
//! relMSE (ε = 1e-2) and mean FLIP, against the thresholds in `assets/refs/thresholds.json`.
//! Run by `cargo xtask regress [--full]`; the scene-a cases at the CI size run in the tests.

use cache::{BakeParams, Cache};
use geometry::{Bvh, Light, LightKind, Scene};
use glam::Vec3;
use render::pathtracer::{PathSettings, Progressive};
use render::{Exposure, Image, RenderSettings, Renderer};
use std::path::{Path, PathBuf};

/// The size the references are committed at (the suite's CI size).
pub const CI_SIZE: u32 = 128;
/// The paper's size (`--full`; references made on demand).
pub const FULL_SIZE: u32 = 512;

/// One regression case: a scene, the bulb where the frame is rendered, and whether the
/// frame comes from a light move (relit from the bulb's rest position).
#[derive(Clone, Copy, Debug)]
pub struct RegressCase {
    pub name: &'static str,
    pub scene: &'static str,
    pub bulb: Vec3,
    pub moved_from: Option<Vec3>,
}

const REST: Vec3 = Vec3::new(0.278, 0.40, 0.28);
const MOVED: Vec3 = Vec3::new(0.15, 0.35, 0.40);

pub fn cases() -> Vec<RegressCase> {
    vec![
        RegressCase { name: "a-rest", scene: "cornell-spheres", bulb: REST, moved_from: None },
        RegressCase { name: "a-moved", scene: "cornell-spheres", bulb: MOVED, moved_from: Some(REST) },
        RegressCase { name: "b-rest", scene: "cornell-dragon", bulb: REST, moved_from: None },
        RegressCase { name: "b-moved", scene: "cornell-dragon", bulb: MOVED, moved_from: Some(REST) },
    ]
}

/// The scene of a case with its bulb at `position` (the Cornell area light stays on).
pub fn case_scene(case: &RegressCase, position: Vec3) -> Scene {
    let mut scene = geometry::builtin_scene(case.scene).expect("built-in scene");
    scene.lights.push(Light { name: "bulb".into(), intensity: Vec3::splat(0.05), kind: LightKind::Point { position } });
    scene
}

pub fn refs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/refs")
}

pub fn reference_path(case: &RegressCase, size: u32) -> PathBuf {
    refs_dir().join(format!("{}-{size}.exr", case.name))
}

/// The path-traced reference of a case.
pub fn render_reference(case: &RegressCase, size: u32, spp: u32) -> Image {
    let scene = case_scene(case, case.bulb);
    let bvh = Bvh::build(&scene);
    let mut estimate = Progressive::new(size, size);
    estimate.refine(&scene, &bvh, &scene.cameras[0], &PathSettings::default(), spp);
    estimate.image()
}

/// Our frame of a case: bake (the paper's parameters), render; a moved case renders at
/// the rest position first, then relights.
pub fn render_ours(case: &RegressCase, size: u32) -> Image {
    let scene = case_scene(case, case.moved_from.unwrap_or(case.bulb));
    let bvh = Bvh::build(&scene);
    let cache = Cache::bake(&scene, &bvh, &BakeParams::paper(), &|_, _, _| {}).expect("bake");
    let settings = RenderSettings { width: size, height: size, area_light_samples: 16, ..Default::default() };
    let camera = scene.cameras[0].clone();
    let mut renderer = Renderer::new(scene.clone(), bvh, cache, settings).expect("renderer");
    renderer.render(&camera, &scene.lights).expect("frame");
    if case.moved_from.is_some() {
        let moved = case_scene(case, case.bulb);
        renderer.render(&camera, &moved.lights).expect("frame");
    }
    renderer.image().clone()
}

/// How far an image is from its reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Metrics {
    /// Mean over pixels and channels of (x − r)² / (r² + ε), ε = 1e-2.
    pub rel_mse: f64,
    /// Mean FLIP error of the tone-mapped images (both with the reference's exposure).
    pub flip: f64,
}

/// The metrics, and the FLIP error map (magma colours) as sRGB bytes.
pub fn compare(ours: &Image, reference: &Image) -> (Metrics, Vec<u8>) {
    let rel_mse = ours
        .pixels
        .iter()
        .zip(&reference.pixels)
        .map(|(a, b)| ((*a - *b).powf(2.0) / (*b * *b + Vec3::splat(1e-2))).element_sum() as f64 / 3.0)
        .sum::<f64>()
        / ours.pixels.len() as f64;
    let exposure = Exposure::Fixed(reference.exposure_scale(Exposure::Auto));
    let to_flip = |img: &Image| nv_flip::FlipImageRgb8::with_data(img.width, img.height, &img.to_srgb8(exposure));
    let error = nv_flip::flip(to_flip(reference), to_flip(ours), nv_flip::DEFAULT_PIXELS_PER_DEGREE);
    let flip = nv_flip::FlipPool::from_image(&error).mean() as f64;
    let map = error.apply_color_lut(&nv_flip::magma_lut()).to_vec();
    (Metrics { rel_mse, flip }, map)
}

/// Thresholds per case and size, from `assets/refs/thresholds.json`:
/// `{ "a-rest-128": { "rel_mse": …, "flip": … }, … }`.
pub fn thresholds() -> Result<serde_json::Value, String> {
    let path = refs_dir().join("thresholds.json");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Checks one case against its reference and thresholds: Ok((metrics, error map)) or a
/// reason.
pub fn check(case: &RegressCase, size: u32, ours: &Image) -> Result<(Metrics, Vec<u8>), String> {
    let path = reference_path(case, size);
    let reference = Image::load_exr(&path).map_err(|e| format!("no reference ({e}); run `cargo xtask refs`"))?;
    if (reference.width, reference.height) != (ours.width, ours.height) {
        return Err(format!("{} is {}×{}, expected {size}²", path.display(), reference.width, reference.height));
    }
    if !ours.is_finite() {
        return Err("the image has a NaN or Inf pixel".into());
    }
    let (metrics, map) = compare(ours, &reference);
    let all = thresholds()?;
    let key = format!("{}-{size}", case.name);
    let limit = |field: &str| all.get(&key).and_then(|t| t.get(field)).and_then(|v| v.as_f64()).ok_or(format!("thresholds.json has no {key}.{field}"));
    let (max_rel_mse, max_flip) = (limit("rel_mse")?, limit("flip")?);
    if metrics.rel_mse > max_rel_mse || metrics.flip > max_flip {
        return Err(format!("relMSE {:.5} (limit {max_rel_mse}), FLIP {:.4} (limit {max_flip})", metrics.rel_mse, metrics.flip));
    }
    Ok((metrics, map))
}
