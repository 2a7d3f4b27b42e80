//! `cargo xtask bench scale [--json] [--max-k K]`: how every cost grows with the scene, on
//! halls holding K copies of scene b's dragon (K = 1, 4, 16, 64: 48k → 3M triangles) at
//! varied poses and scales. Each hall is baked in a process of its own and rendered in
//! another (`cargo xtask scale-one K bake|render DIR`), so each phase's peak memory is the
//! process's own high-water mark (`VmHWM`).

use crate::measure::{Options, median};
use anyhow::{Context, Result, bail};
use geometry::{Bvh, Camera, Lights, Material, NonFinitePolicy, ObjectPart, Pose, Scene, SceneParts};
use glam::{Quat, Vec2, Vec3};
use std::path::Path;
use std::time::Instant;

/// The dragon counts the bench runs.
pub const HALL_SIZES: [usize; 4] = [1, 4, 16, 64];
/// How many times wider and taller than hall-1 the rooms around its one dragon are: the
/// scenes whose extent grows while their detail does not.
pub const ROOM_SIZES: [usize; 3] = [2, 4, 8];

/// Side of a dragon's floor cell, m.
const CELL: f32 = 0.6;
/// Height of the hall, m.
const HEIGHT: f32 = 1.2;

/// A bench scene: a hall of dragons, or one dragon in a room that grows around it.
pub struct Hall {
    pub scene: Scene,
    /// Where the dragons stand: the square [origin, origin + side]² of the floor (x, z), m.
    origin: Vec2,
    side: f32,
}

/// The scenes `bench scale` measures, by name: `hall-K` (K dragons, the room just holding
/// them) and `room-F` (hall-1's dragon, lights and camera in a room F times as wide and tall).
pub fn scene_named(name: &str) -> Result<Hall> {
    let number = |prefix: &str| name.strip_prefix(prefix).and_then(|n| n.parse::<usize>().ok()).filter(|&n| n >= 1);
    match (number("hall-"), number("room-")) {
        (Some(k), _) => Ok(hall(k, 1.0)),
        (_, Some(f)) => Ok(hall(1, f as f32)),
        _ => bail!("unknown scale scene {name} (hall-K or room-F)"),
    }
}

/// A closed hall with K dragons on a square grid of cells (each turned and scaled by its
/// index), a light panel 5 mm under the hall's ceiling over every 2×2 cells, and the camera
/// inside by the front wall, looking in; the room around them `grow` times as wide, deep and
/// tall (everything else in its middle, where it was).
pub fn hall(k: usize, grow: f32) -> Hall {
    let dragon_scene = geometry::builtin_scene("cornell-dragon").expect("built-in");
    let d = dragon_scene.find_object("dragon").expect("scene b has a dragon");
    let dragon = &dragon_scene.objects()[d];
    let vertices = dragon.vertices.start as usize..dragon.vertices.end as usize;
    let local = &dragon_scene.local_positions()[vertices.clone()];
    let normals = &dragon_scene.local_normals()[vertices];
    let triangles: Vec<[u32; 3]> = dragon_scene.triangles()
        [dragon.triangles.start as usize..dragon.triangles.end as usize]
        .iter()
        .map(|t| t.map(|i| i - dragon.vertices.start))
        .collect();

    let side = (k as f64).sqrt().ceil() as usize;
    let size = side as f32 * CELL + 0.4;
    // The room, and where the hall's content stands in it.
    let (room, room_height) = (grow * size, grow * HEIGHT);
    let origin = Vec2::splat(0.5 * (room - size));
    let at = |x: f32, y: f32, z: f32| Vec3::new(origin.x + x, y, origin.y + z);
    let mut light = Material::diffuse("light", Vec3::splat(0.78));
    light.emission = Vec3::new(17.0, 12.0, 4.0);
    let materials = vec![
        Material::diffuse("white", Vec3::new(0.725, 0.71, 0.68)),
        Material::diffuse("red", Vec3::new(0.63, 0.065, 0.05)),
        Material::diffuse("green", Vec3::new(0.14, 0.45, 0.091)),
        light,
    ];
    let name = if grow == 1.0 { format!("hall-{k}") } else { format!("room-{grow}") };
    let mut parts = SceneParts { name, materials, ..Default::default() };
    // The room: six inward-facing quads (left wall red, right wall green).
    let first = parts.triangles.len() as u32;
    let (x1, y1, z1) = (room, room_height, room);
    let corner = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
    let quads = [
        ([corner(0.0, 0.0, 0.0), corner(0.0, 0.0, z1), corner(x1, 0.0, z1), corner(x1, 0.0, 0.0)], 0), // floor
        ([corner(0.0, y1, 0.0), corner(x1, y1, 0.0), corner(x1, y1, z1), corner(0.0, y1, z1)], 0),     // ceiling
        ([corner(0.0, 0.0, z1), corner(0.0, y1, z1), corner(x1, y1, z1), corner(x1, 0.0, z1)], 0),     // back
        ([corner(0.0, 0.0, 0.0), corner(x1, 0.0, 0.0), corner(x1, y1, 0.0), corner(0.0, y1, 0.0)], 0), // front
        ([corner(0.0, 0.0, 0.0), corner(0.0, y1, 0.0), corner(0.0, y1, z1), corner(0.0, 0.0, z1)], 1), // x = 0
        ([corner(x1, 0.0, 0.0), corner(x1, 0.0, z1), corner(x1, y1, z1), corner(x1, y1, 0.0)], 2),     // x = size
    ];
    for (q, material) in quads {
        add_quad(&mut parts, q, material);
    }
    parts.objects.push(ObjectPart {
        name: "hall".into(),
        triangles: first..parts.triangles.len() as u32,
        pose: Pose::IDENTITY,
    });
    // Light panels, 0.2 m square, 5 mm under the ceiling, over every 2×2 cells.
    let first = parts.triangles.len() as u32;
    let panels = side.div_ceil(2);
    for i in 0..panels {
        for j in 0..panels {
            let c = origin
                + Vec2::new(0.2 + (2 * i + 1).min(side) as f32 * CELL, 0.2 + (2 * j + 1).min(side) as f32 * CELL);
            let y = HEIGHT - 0.005;
            let h = 0.1;
            let q = [
                Vec3::new(c.x - h, y, c.y - h),
                Vec3::new(c.x + h, y, c.y - h),
                Vec3::new(c.x + h, y, c.y + h),
                Vec3::new(c.x - h, y, c.y + h),
            ];
            add_quad(&mut parts, q, 3);
        }
    }
    parts.objects.push(ObjectPart {
        name: "lights".into(),
        triangles: first..parts.triangles.len() as u32,
        pose: Pose::IDENTITY,
    });
    // The dragons.
    for n in 0..k {
        let (i, j) = (n % side, n / side);
        let base = parts.positions.len() as u32;
        let first = parts.triangles.len() as u32;
        parts.positions.extend_from_slice(local);
        parts.normals.extend_from_slice(normals);
        parts.triangles.extend(triangles.iter().map(|t| t.map(|v| v + base)));
        parts.material_ids.resize(parts.triangles.len(), 0);
        let turn = (n as f32 * 2.399_963).rem_euclid(std::f32::consts::TAU);
        let scale = 0.8 + 0.4 * ((n as f32 * 0.618_034).fract());
        let place = at(0.2 + (i as f32 + 0.5) * CELL, 0.0, 0.2 + (j as f32 + 0.5) * CELL);
        let pose = Pose::new(place, Quat::from_rotation_y(turn), scale).expect("a valid pose");
        parts.objects.push(ObjectPart {
            name: format!("dragon {n}"),
            triangles: first..parts.triangles.len() as u32,
            pose,
        });
    }
    parts.uvs = vec![Vec2::ZERO; parts.positions.len()];
    let eye = at(0.5 * size, 0.55 * HEIGHT, 0.05);
    let target = at(0.5 * size, 0.2, 0.5 * size);
    parts.cameras.push(Camera::look_at("hall", eye, target, Vec3::Y, 60f32.to_radians()).expect("a valid camera"));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).expect("the hall is valid").0;
    Hall { scene, origin, side: size }
}

fn add_quad(parts: &mut SceneParts, q: [Vec3; 4], material: u32) {
    let base = parts.positions.len() as u32;
    let n = (q[1] - q[0]).cross(q[2] - q[0]).normalize();
    parts.positions.extend(q);
    parts.normals.extend([n; 4]);
    parts.triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
    parts.material_ids.extend([material, material]);
}

/// The bulb the light-move frames move, at `t` ∈ [0, 1) of its circle over the dragons.
fn bulb(hall: &Hall, t: f32) -> Lights {
    let (c, r) = (hall.origin + Vec2::splat(0.5 * hall.side), 0.3 * hall.side);
    let angle = std::f32::consts::TAU * t;
    let position = Vec3::new(c.x + r * angle.cos(), 0.7 * HEIGHT, c.y + r * angle.sin());
    let mut light = render::shots::bulb(position);
    light.intensity *= (hall.side / 0.556).powi(2);
    Lights::new(vec![light]).expect("a valid bulb")
}

/// The process's peak resident memory so far, MB (`None` where /proc is not there).
fn peak_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 =
        status.lines().find_map(|l| l.strip_prefix("VmHWM:"))?.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb / 1024.0)
}

/// `scale-one NAME bake|render|accuracy|primary DIR [--local-clamps] [--photons N]
/// [--second-reference] [--size N]`: one phase of one hall, its figures as one JSON object.
/// `photons` cuts the accuracy phase's sweep to that one count; `second_reference` also
/// measures the reference's own noise against an independent one; `size` is the primary
/// phase's image side (512 by default; that phase reads nothing from `dir`).
pub fn one(
    name: &str,
    phase: &str,
    dir: &Path,
    local_clamps: bool,
    photons: Option<usize>,
    second_reference: bool,
    size: Option<u32>,
) -> Result<()> {
    let cache_path = dir.join(format!("{name}.relume"));
    let hall = scene_named(name)?;
    let scene = hall.scene.clone();
    match phase {
        "bake" => {
            let start = Instant::now();
            let bvh = Bvh::build(&scene);
            let params = cache::BakeParams { local_clamps, ..cache::BakeParams::paper() };
            let baked = cache::Cache::bake(&scene, &bvh, &params, &|_, _, _| {})?;
            let bake_s = start.elapsed().as_secs_f64();
            let bytes = cache::file::save(&baked, &scene, &cache_path)?;
            // Every point of a bake went through placement, which counts the clamps.
            let counts = &baked.report.placement;
            let fraction = |n: u64| n as f64 / baked.n_points().max(1) as f64;
            println!(
                "{}",
                serde_json::json!({
                    "triangles": scene.n_triangles(), "bake_s": bake_s, "bake_peak_mb": peak_mb(),
                    "file_mb": bytes as f64 / 1e6, "cache_points": baked.n_points(),
                    "clamped_fraction": fraction(counts.clamped_min + counts.clamped_max),
                    "clamped_min_fraction": fraction(counts.clamped_min),
                })
            );
        }
        "render" => {
            let bvh = Bvh::build(&scene);
            let start = Instant::now();
            let loaded =
                cache::file::load(&cache_path, &scene).with_context(|| format!("loading {}", cache_path.display()))?;
            let load_ms = start.elapsed().as_secs_f64() * 1e3;
            let settings = render::RenderSettings { width: 512, height: 512, ..Default::default() };
            let mut renderer = render::Renderer::new(scene.clone(), bvh, loaded, settings)?;
            let camera = scene.cameras[0].clone();
            let first = renderer.render(&camera, &bulb(&hall, 0.0))?;
            let png = dir.join(format!("{name}.png"));
            renderer
                .image()
                .save_png(&png, render::Exposure::Auto)
                .with_context(|| format!("writing {}", png.display()))?;
            // The camera and the bulb move as in `bench frames` (the same angles), so that
            // the frames compare with scene b's.
            let n = crate::bench::ORBIT_FRAMES;
            let orbit = render::Shots::orbit_camera(&scene, &camera, n);
            let (mut cam, mut lights) = (camera.clone(), bulb(&hall, 0.0));
            let mut camera = Vec::new();
            for (i, shot) in orbit.frames.iter().enumerate() {
                shot.apply(i, &mut cam, &mut lights)?;
                camera.push(renderer.render(&cam, &lights)?);
            }
            // Where a camera move's time goes (the first move left out, as in the total).
            let stage = |f: fn(&render::FrameStats) -> f64| median(camera[1..].iter().map(f).collect());
            let camera_ms: Vec<f64> = camera.iter().map(|s| s.total_ms).collect();
            let light: Vec<render::FrameStats> =
                (1..n).map(|i| renderer.render(&cam, &bulb(&hall, i as f32 / n as f32))).collect::<Result<_, _>>()?;
            let light_stage = |f: fn(&render::FrameStats) -> f64| median(light.iter().map(f).collect());
            let light_ms: Vec<f64> = light.iter().map(|s| s.total_ms).collect();
            println!(
                "{}",
                serde_json::json!({
                    "load_ms": load_ms, "render_peak_mb": peak_mb(), "holes_first_frame": first.holes_filled, "deferred_pixels_first_frame": first.deferred_pixels,
                    "first_frame_ms": first.total_ms,
                    "camera_frame_ms": median(camera_ms[1..].to_vec()), "light_frame_ms": median(light_ms),
                    "camera_gbuffer_ms": stage(|s| s.gbuffer_ms), "camera_punctual_ms": stage(|s| s.punctual_ms),
                    "camera_area_direct_ms": stage(|s| s.area_direct_ms), "camera_relight_ms": stage(|s| s.relight_ms),
                    "camera_indirect_ms": stage(|s| s.indirect_ms), "camera_hole_filling_ms": stage(|s| s.hole_filling_ms),
                    "camera_holes_filled": stage(|s| s.holes_filled as f64),
                    "camera_deferred_pixels": stage(|s| s.deferred_pixels as f64),
                    "camera_shading_carried": stage(|s| s.shading_carried as f64),
                    "camera_visibility_carried": stage(|s| s.visibility_carried as f64),
                    "camera_points_relit": stage(|s| s.cache_points_relit as f64),
                    "camera_samples_estimated": stage(|s| s.samples_estimated as f64),
                    "light_points_relit": light_stage(|s| s.cache_points_relit as f64),
                    "light_samples_estimated": light_stage(|s| s.samples_estimated as f64),
                    "light_photons_stored": light_stage(|s| s.photons_stored as f64),
                    "light_photons_ms": light_stage(|s| s.photons_ms), "light_relight_ms": light_stage(|s| s.relight_ms),
                    "light_direct_ms": light_stage(|s| s.direct_ms), "light_indirect_ms": light_stage(|s| s.indirect_ms),
                })
            );
        }
        "accuracy" => {
            let counts = photons.map_or(PHOTON_COUNTS.to_vec(), |n| vec![n]);
            let figures = accuracy(&hall, &cache_path, dir, &counts, second_reference)?;
            println!("{figures}");
        }
        "primary" => println!("{}", primary_visibility(&scene, size.unwrap_or(512))),
        other => bail!("scale-one: unknown phase {other} (bake, render, accuracy, primary)"),
    }
    Ok(())
}

/// The primary-visibility phase: the first hits of camera 0's `size`² rays at pixel centres
/// found both ways the G-buffer can, each timed as a median of 5 runs, ms — every object in
/// view rasterised and each candidate verified (`raster::visible_triangles` +
/// `raster::primary_hit`), and every ray traced (`Bvh::closest_hit`) — and which way the
/// G-buffer takes (`raster::rasterising_pays`). The figures behind
/// `raster::MAX_RASTER_TRIANGLES_PER_PIXEL`.
fn primary_visibility(scene: &Scene, size: u32) -> serde_json::Value {
    use geometry::raster::{primary_hit, rasterising_pays, visible_triangles};
    use rayon::prelude::*;
    let bvh = Bvh::build(scene);
    let camera = &scene.cameras[0];
    let rays = crate::bench::primary_rays(scene, size);
    let rasterised_ms = 1e3
        * crate::measure::median_seconds(5, || {
            let candidates = visible_triangles(scene, camera, size, size);
            let hits = rays.par_iter().zip(&candidates).filter(|(r, c)| primary_hit(scene, &bvh, r, **c).0.is_some());
            std::hint::black_box(hits.count());
        });
    let traced_ms = 1e3
        * crate::measure::median_seconds(5, || {
            std::hint::black_box(rays.par_iter().filter(|r| bvh.closest_hit(r).is_some()).count());
        });
    serde_json::json!({
        "triangles": scene.n_triangles(), "size": size,
        "triangles_per_pixel": scene.n_triangles() as f64 / (size as f64 * size as f64),
        "rasterised_ms": rasterised_ms, "traced_ms": traced_ms,
        "gbuffer_rasterises": rasterising_pays(scene, camera, size, size),
    })
}

/// Side of the accuracy phase's images, pixels.
const ACCURACY_SIZE: u32 = 256;
/// Samples per pixel of a hall's path-traced reference.
const REFERENCE_SPP: u32 = 512;
/// The photon counts the accuracy phase tries, smallest first.
const PHOTON_COUNTS: [usize; 4] = [50_000, 200_000, 800_000, 3_200_000];
/// The 16-px block bias the scale issue asks of every scene.
const BLOCK_BIAS_TARGET: f64 = 0.03;

/// The accuracy phase: the hall's first camera with the bulb, our frame refined at rest to
/// 16 samples per pixel against a path-traced reference (cached in `dir`), once per photon
/// count of `photon_counts` (smallest first; [`PHOTON_COUNTS`] by default); the figures at the
/// first count are the row's. With `second_reference`, an independent reference (another
/// seed, cached too) measures the first one's noise: `reference_noise` holds the first
/// against the second, and the first count's frame's and the first reference's own shares
/// of the error, told apart by the three pairwise differences (`regress::separate`).
fn accuracy(
    hall: &Hall,
    cache_path: &Path,
    dir: &Path,
    photon_counts: &[usize],
    second_reference: bool,
) -> Result<serde_json::Value> {
    let scene = &hall.scene;
    let name = scene.name();
    let bvh = Bvh::build(scene);
    let lights = bulb(hall, 0.0);
    let camera = scene.cameras[0].clone();
    let reference_seeded = |what: &str, seed: u64| -> Result<render::Image> {
        let path = dir.join(format!("{name}-{what}-{ACCURACY_SIZE}.exr"));
        match render::Image::load_exr(&path) {
            Ok(image) if image.width == ACCURACY_SIZE && image.height == ACCURACY_SIZE => Ok(image),
            _ => {
                let start = Instant::now();
                let mut estimate = render::pathtracer::Progressive::new(ACCURACY_SIZE, ACCURACY_SIZE);
                let settings = render::pathtracer::PathSettings { seed, ..Default::default() };
                estimate.refine(scene, &lights, &bvh, &camera, &settings, REFERENCE_SPP);
                let image = estimate.image();
                image.save_exr(&path)?;
                eprintln!("{name}: {what} ({REFERENCE_SPP} spp) in {:.0} s", start.elapsed().as_secs_f64());
                Ok(image)
            }
        }
    };
    let seed = render::pathtracer::PathSettings::default().seed;
    let reference = reference_seeded("reference", seed)?;
    let second = second_reference
        .then(|| reference_seeded("reference-second", seed ^ tests::regress::SECOND_REFERENCE_SEED))
        .transpose()?;
    let mut reference_noise = serde_json::Value::Null;
    let mut rows = Vec::new();
    for &photons in photon_counts {
        let cache =
            cache::file::load(cache_path, scene).with_context(|| format!("loading {}", cache_path.display()))?;
        let mut settings = render::RenderSettings { width: ACCURACY_SIZE, height: ACCURACY_SIZE, ..Default::default() };
        settings.photons.emitted = photons;
        let mut renderer = render::Renderer::new(scene.clone(), Bvh::build(scene), cache, settings)?;
        let stats = renderer.render(&camera, &lights)?;
        renderer.refine_to(16);
        let mask = tests::regress::emitter_mask(renderer.gbuffer().expect("rendered"));
        let (m, _) = tests::regress::compare(renderer.image(), &reference, &mask);
        if let (Some(second), true) = (&second, reference_noise.is_null()) {
            let (n, _) = tests::regress::compare(&reference, second, &mask);
            // Each image's own error, from the three pairwise differences.
            let separated = tests::regress::separate(renderer.image(), &reference, second, &mask);
            reference_noise = serde_json::json!({
                "mean_ratio": n.mean_ratio, "block_bias_rms": n.block_bias_rms, "rrmse_masked": n.rrmse_masked,
                "rrmse_own": separated.map(|s| s.rrmse_own),
                "rrmse_reference_noise": separated.map(|s| s.rrmse_reference_noise),
                "block_bias_own": separated.map(|s| s.block_bias_own),
                "block_bias_reference_noise": separated.map(|s| s.block_bias_reference_noise),
            });
        }
        if photons == photon_counts[0] {
            // The two pictures, at the reference's exposure.
            let exposure = render::Exposure::Fixed(reference.exposure_scale(render::Exposure::Auto));
            for (image, what) in [(renderer.image(), "ours"), (&reference, "reference")] {
                let png = dir.join(format!("{name}-{what}-{ACCURACY_SIZE}.png"));
                image.save_png(&png, exposure).with_context(|| format!("writing {}", png.display()))?;
            }
            renderer.image().save_exr(&dir.join(format!("{name}-ours-{ACCURACY_SIZE}.exr")))?;
        }
        rows.push(serde_json::json!({
            "photons": photons, "photons_ms": stats.photons_ms, "mean_ratio": m.mean_ratio,
            "block_bias_rms": m.block_bias_rms, "rrmse_masked": m.rrmse_masked,
        }));
    }
    let first = &rows[0];
    Ok(serde_json::json!({
        "mean_ratio": first["mean_ratio"], "block_bias_rms": first["block_bias_rms"],
        "rrmse_masked": first["rrmse_masked"], "photon_sweep": rows, "reference_noise": reference_noise,
    }))
}

/// The smallest photon count of a row's sweep whose block bias is at most `target`.
fn photons_for(row: &serde_json::Value, target: f64) -> Option<u64> {
    row["photon_sweep"].as_array()?.iter().find(|r| r["block_bias_rms"].as_f64().is_some_and(|b| b <= target))?["photons"]
        .as_u64()
}

/// What `bench scale` runs besides the costs.
#[derive(Clone, Copy, Debug)]
pub struct ScaleOptions {
    /// Bake with R_k's lower clamp from the objects near each point (the comparison run).
    pub local_clamps: bool,
    /// Run the accuracy phase (a path-traced reference per hall, cached; photon sweep).
    pub accuracy: bool,
}

/// Runs the phases of every hall up to `max_k` dragons in child processes; one JSON object
/// per hall a line with `--json`.
pub fn bench(options: &Options, max_k: usize, scale: ScaleOptions) -> Result<()> {
    let dir = crate::workspace_root().join("target/scale");
    std::fs::create_dir_all(&dir)?;
    let exe = std::env::current_exe()?;
    if !options.json {
        println!(
            "bench scale — halls of K dragons, 512² frames, {} threads; bake and render each in its own process",
            options.threads
        );
    }
    let mut rows = Vec::new();
    let halls = HALL_SIZES.iter().filter(|&&k| k <= max_k).map(|&k| (format!("hall-{k}"), k, 1));
    let rooms = ROOM_SIZES.iter().map(|&f| (format!("room-{f}"), 1, f));
    for (name, dragons, grow) in halls.chain(rooms) {
        let mut row = serde_json::json!({
            "scene": name, "dragons": dragons, "room_scale": grow, "threads": options.threads,
            "local_clamps": scale.local_clamps,
        });
        let phases: &[&str] = if scale.accuracy { &["bake", "render", "accuracy"] } else { &["bake", "render"] };
        for &phase in phases {
            let mut args = vec!["scale-one".to_owned(), name.clone(), phase.to_owned(), dir.to_string_lossy().into()];
            if scale.local_clamps {
                args.push("--local-clamps".into());
            }
            let out = std::process::Command::new(&exe)
                .args(&args)
                .env("RAYON_NUM_THREADS", options.threads.to_string())
                .output()?;
            if !out.status.success() {
                bail!("{name} {phase}: {}", String::from_utf8_lossy(&out.stderr));
            }
            let text = String::from_utf8_lossy(&out.stdout);
            let figures: serde_json::Value =
                serde_json::from_str(text.lines().last().unwrap_or("{}")).context("a child's figures")?;
            for (key, value) in figures.as_object().into_iter().flatten() {
                row[key] = value.clone();
            }
        }
        if scale.accuracy {
            // Photons for the block bias, and to keep the smallest hall's (at the
            // first count, +10%).
            let keep = rows.first().unwrap_or(&row)["block_bias_rms"].as_f64().map(|b| 1.1 * b);
            row["photons_for_target"] = photons_for(&row, BLOCK_BIAS_TARGET).into();
            row["photons_to_keep_hall_1"] = keep.and_then(|b| photons_for(&row, b)).into();
        }
        if options.json {
            println!("{row}");
        } else {
            let f = |key: &str| row[key].as_f64().unwrap_or(f64::NAN);
            println!(
                "{name}: {} triangles | bake {:.1} s, peak {:.0} MB, file {:.1} MB, {} points ({:.0}% clamped) | load {:.0} ms, render peak {:.0} MB, first frame {:.0} ms ({} holes), camera {:.0} ms, light {:.0} ms",
                row["triangles"],
                f("bake_s"),
                f("bake_peak_mb"),
                f("file_mb"),
                row["cache_points"],
                100.0 * f("clamped_fraction"),
                f("load_ms"),
                f("render_peak_mb"),
                f("first_frame_ms"),
                row["holes_first_frame"],
                f("camera_frame_ms"),
                f("light_frame_ms")
            );
            if scale.accuracy {
                let sweep: Vec<String> = row["photon_sweep"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|r| {
                        format!(
                            "{}k {:.2}%",
                            r["photons"].as_u64().unwrap_or(0) / 1000,
                            100.0 * r["block_bias_rms"].as_f64().unwrap_or(f64::NAN)
                        )
                    })
                    .collect();
                println!(
                    "  against a path-traced view ({ACCURACY_SIZE}², 16 spp at rest, {}k photons): mean ratio {:.4}, block bias {:.2}%, rRMSE masked {:.3}; block bias by photons: {}; photons for ≤ {:.0}%: {}, to keep hall-1's: {}",
                    PHOTON_COUNTS[0] / 1000,
                    f("mean_ratio"),
                    100.0 * f("block_bias_rms"),
                    f("rrmse_masked"),
                    sweep.join(", "),
                    100.0 * BLOCK_BIAS_TARGET,
                    row["photons_for_target"],
                    row["photons_to_keep_hall_1"]
                );
            }
        }
        rows.push(row);
    }
    // Kept for `--replot` and for docs/SCALING.md; a run with local clamps is the
    // comparison, kept beside it and not plotted.
    let lines: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
    let file = if scale.local_clamps { "scale-local-clamps.json" } else { "scale.json" };
    geometry::fs::write_atomic(&dir.join(file), (lines.join("\n") + "\n").as_bytes())?;
    if !scale.local_clamps && rows.len() > 1 {
        write_plot(&rows)?;
    }
    Ok(())
}

/// `bench scale --replot`: the plot again from the last run's `target/scale/scale.json`.
pub fn replot() -> Result<()> {
    let path = crate::workspace_root().join("target/scale/scale.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{} (run `cargo xtask bench scale`)", path.display()))?;
    let rows: Vec<serde_json::Value> = text.lines().map(serde_json::from_str).collect::<Result<_, _>>()?;
    write_plot(&rows)
}

/// Each cost against the triangle count, log–log, with the slope between the two largest
/// halls in its legend: `docs/report/scale.{svg,png,csv}`.
fn write_plot(rows: &[serde_json::Value]) -> Result<()> {
    let costs = [
        ("bake_s", "bake, s"),
        ("bake_peak_mb", "bake peak memory, MB"),
        ("render_peak_mb", "render peak memory, MB"),
        ("file_mb", "file, MB"),
        ("load_ms", "load, ms"),
        ("camera_frame_ms", "camera-move frame, ms"),
        ("light_frame_ms", "light-move frame, ms"),
    ];
    // The halls: the rooms have one dragon's triangles each.
    let halls: Vec<&serde_json::Value> =
        rows.iter().filter(|r| r["room_scale"].as_u64().is_none_or(|f| f == 1)).collect();
    let triangles = |r: &serde_json::Value| r["triangles"].as_f64().unwrap_or(f64::NAN);
    let series: Vec<crate::report::Series> = costs
        .iter()
        .map(|&(key, label)| {
            let points: Vec<(f64, f64, String)> = halls
                .iter()
                .filter_map(|r| r[key].as_f64().map(|y| (triangles(r), y, format!("{}: {label} {y:.3}", r["scene"]))))
                .collect();
            let slope = match points.as_slice() {
                [.., a, b] => (b.1 / a.1).ln() / (b.0 / a.0).ln(),
                _ => f64::NAN,
            };
            (format!("{label} (slope {slope:.2})"), points)
        })
        .collect();
    let svg = crate::report::svg_loglog(
        "Cost against scene size (halls of dragons)",
        ("triangles", ""),
        "cost",
        &series,
        true,
    );
    let dir = crate::workspace_root().join("docs/report");
    std::fs::create_dir_all(&dir)?;
    geometry::fs::write_atomic(&dir.join("scale.svg"), svg.as_bytes())?;
    geometry::fs::write_atomic(&dir.join("scale.png"), &crate::report::svg_to_png(&svg)?)?;
    let keys = [
        "scene",
        "room_scale",
        "triangles",
        "bake_s",
        "bake_peak_mb",
        "render_peak_mb",
        "file_mb",
        "load_ms",
        "cache_points",
        "clamped_fraction",
        "holes_first_frame",
        "first_frame_ms",
        "camera_frame_ms",
        "light_frame_ms",
        "mean_ratio",
        "block_bias_rms",
        "photons_for_target",
        "photons_to_keep_hall_1",
    ];
    let mut csv = keys.join(",") + "\n";
    for r in rows {
        let line: Vec<String> = keys.iter().map(|k| r[*k].to_string().trim_matches('"').to_string()).collect();
        csv += &(line.join(",") + "\n");
    }
    geometry::fs::write_atomic(&dir.join("scale.csv"), csv.as_bytes())?;
    println!("wrote docs/report/scale.png, scale.svg, scale.csv");
    Ok(())
}
