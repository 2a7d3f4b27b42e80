//! relume's end-to-end tests live in `tests/` beside this file; this library holds what
//! they share.

use cache::{BakeParams, Cache};
use geometry::{Bvh, Camera, Scene};
use glam::Vec3;
use render::{RenderSettings, Renderer};

/// Scene a with a point light "bulb" added.
pub fn scene_a_with_bulb(position: Vec3) -> Scene {
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    scene.add_light(render::shots::bulb(position)).expect("a valid light");
    scene
}

/// A small, quick bake.
pub fn quick_params() -> BakeParams {
    BakeParams { seed_rays: 512, coverage_samples: 4000, ..BakeParams::preview() }
}

pub fn quick_settings() -> RenderSettings {
    let mut s = RenderSettings { width: 64, height: 64, area_light_samples: 2, ..RenderSettings::default() };
    s.photons.emitted = 10_000;
    s
}

pub fn bake(scene: &Scene) -> (Bvh, Cache) {
    let bvh = Bvh::build(scene);
    let cache = Cache::bake(scene, &bvh, &quick_params(), &|_, _, _| {}).unwrap();
    (bvh, cache)
}

pub fn renderer(scene: &Scene, cache: Cache) -> Renderer {
    renderer_with(scene, cache, quick_settings())
}

/// A renderer of `scene` with `settings`.
pub fn renderer_with(scene: &Scene, cache: Cache, settings: RenderSettings) -> Renderer {
    Renderer::new(scene.clone(), Bvh::build(scene), cache, settings).unwrap()
}

pub fn camera(scene: &Scene) -> Camera {
    scene.cameras[0].clone()
}

/// A temporary directory for one test.
pub fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("relume-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub mod fuzz;
pub mod regress;
pub mod stiff;
pub mod xvfb;
