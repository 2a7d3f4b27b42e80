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

/// Side of a dragon's floor cell, m.
const CELL: f32 = 0.6;
/// Height of the hall, m.
const HEIGHT: f32 = 1.2;

/// A closed hall with K dragons on a square grid of cells (each turned and scaled by its
/// index), a ceiling light panel over every 2×2 cells, and the camera inside by the front
/// wall, looking in.
pub fn hall(k: usize) -> Scene {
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
    let mut light = Material::diffuse("light", Vec3::splat(0.78));
    light.emission = Vec3::new(17.0, 12.0, 4.0);
    let materials = vec![
        Material::diffuse("white", Vec3::new(0.725, 0.71, 0.68)),
        Material::diffuse("red", Vec3::new(0.63, 0.065, 0.05)),
        Material::diffuse("green", Vec3::new(0.14, 0.45, 0.091)),
        light,
    ];
    let mut parts = SceneParts { name: format!("hall-{k}"), materials, ..Default::default() };
    // The room: six inward-facing quads (left wall red, right wall green).
    let first = parts.triangles.len() as u32;
    let (x1, y1, z1) = (size, HEIGHT, size);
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
            let c = Vec2::new(0.2 + (2 * i + 1).min(side) as f32 * CELL, 0.2 + (2 * j + 1).min(side) as f32 * CELL);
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
        let at = Vec3::new(0.2 + (i as f32 + 0.5) * CELL, 0.0, 0.2 + (j as f32 + 0.5) * CELL);
        let pose = Pose::new(at, Quat::from_rotation_y(turn), scale).expect("a valid pose");
        parts.objects.push(ObjectPart {
            name: format!("dragon {n}"),
            triangles: first..parts.triangles.len() as u32,
            pose,
        });
    }
    parts.uvs = vec![Vec2::ZERO; parts.positions.len()];
    let eye = Vec3::new(0.5 * size, 0.55 * HEIGHT, 0.05);
    let target = Vec3::new(0.5 * size, 0.2, 0.5 * size);
    parts.cameras.push(Camera::look_at("hall", eye, target, Vec3::Y, 60f32.to_radians()).expect("a valid camera"));
    Scene::from_parts(parts, NonFinitePolicy::Reject).expect("the hall is valid").0
}

fn add_quad(parts: &mut SceneParts, q: [Vec3; 4], material: u32) {
    let base = parts.positions.len() as u32;
    let n = (q[1] - q[0]).cross(q[2] - q[0]).normalize();
    parts.positions.extend(q);
    parts.normals.extend([n; 4]);
    parts.triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
    parts.material_ids.extend([material, material]);
}

/// The bulb the light-move frames move, at `t` ∈ [0, 1) of its circle.
fn bulb(scene: &Scene, t: f32) -> Lights {
    let b = scene.bounds();
    let (c, r) = (b.center(), 0.3 * b.diagonal().x);
    let angle = std::f32::consts::TAU * t;
    let position = Vec3::new(c.x + r * angle.cos(), 0.7 * HEIGHT, c.z + r * angle.sin());
    let mut light = render::shots::bulb(position);
    light.intensity *= (b.diagonal().x / 0.556).powi(2);
    Lights::new(vec![light]).expect("a valid bulb")
}

/// The process's peak resident memory so far, MB (`None` where /proc is not there).
fn peak_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 =
        status.lines().find_map(|l| l.strip_prefix("VmHWM:"))?.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb / 1024.0)
}

/// `scale-one K bake|render DIR`: one phase of one hall, its figures as one JSON object.
pub fn one(k: usize, phase: &str, dir: &Path) -> Result<()> {
    let cache_path = dir.join(format!("hall-{k}.relume"));
    let scene = hall(k);
    match phase {
        "bake" => {
            let start = Instant::now();
            let bvh = Bvh::build(&scene);
            let params = cache::BakeParams::paper();
            let baked = cache::Cache::bake(&scene, &bvh, &params, &|_, _, _| {})?;
            let bake_s = start.elapsed().as_secs_f64();
            let bytes = cache::file::save(&baked, &scene, &cache_path)?;
            let (r_min, r_max) = (params.r_min_fraction * baked.extent, params.r_max_fraction * baked.extent);
            let clamped = baked.points().iter().filter(|p| p.r0 <= r_min || p.r0 >= r_max).count();
            println!(
                "{}",
                serde_json::json!({
                    "triangles": scene.n_triangles(), "bake_s": bake_s, "bake_peak_mb": peak_mb(),
                    "file_mb": bytes as f64 / 1e6, "cache_points": baked.n_points(),
                    "clamped_fraction": clamped as f64 / baked.n_points().max(1) as f64,
                    "clamped_min_fraction": baked.points().iter().filter(|p| p.r0 <= r_min).count() as f64 / baked.n_points().max(1) as f64,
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
            let first = renderer.render(&camera, &bulb(&scene, 0.0))?;
            let png = dir.join(format!("hall-{k}.png"));
            renderer
                .image()
                .save_png(&png, render::Exposure::Auto)
                .with_context(|| format!("writing {}", png.display()))?;
            let orbit = render::Shots::orbit_camera(&scene, &camera, 5);
            let (mut cam, mut lights) = (camera.clone(), bulb(&scene, 0.0));
            let mut camera_ms = Vec::new();
            for (i, shot) in orbit.frames.iter().enumerate() {
                shot.apply(i, &mut cam, &mut lights)?;
                camera_ms.push(renderer.render(&cam, &lights)?.total_ms);
            }
            let light_ms: Vec<f64> = (1..5)
                .map(|i| renderer.render(&cam, &bulb(&scene, i as f32 / 5.0)).map(|s| s.total_ms))
                .collect::<Result<_, _>>()?;
            println!(
                "{}",
                serde_json::json!({
                    "load_ms": load_ms, "render_peak_mb": peak_mb(), "holes_first_frame": first.holes_filled,
                    "first_frame_ms": first.total_ms,
                    "camera_frame_ms": median(camera_ms[1..].to_vec()), "light_frame_ms": median(light_ms),
                })
            );
        }
        other => bail!("scale-one: unknown phase {other} (bake, render)"),
    }
    Ok(())
}

/// Runs both phases of every hall up to `max_k` dragons in child processes; one JSON object
/// per hall a line with `--json`.
pub fn bench(options: &Options, max_k: usize) -> Result<()> {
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
    for &k in HALL_SIZES.iter().filter(|&&k| k <= max_k) {
        let mut row = serde_json::json!({ "scene": format!("hall-{k}"), "dragons": k, "threads": options.threads });
        for phase in ["bake", "render"] {
            let out = std::process::Command::new(&exe)
                .args(["scale-one", &k.to_string(), phase, &dir.to_string_lossy()])
                .env("RAYON_NUM_THREADS", options.threads.to_string())
                .output()?;
            if !out.status.success() {
                bail!("hall-{k} {phase}: {}", String::from_utf8_lossy(&out.stderr));
            }
            let text = String::from_utf8_lossy(&out.stdout);
            let figures: serde_json::Value =
                serde_json::from_str(text.lines().last().unwrap_or("{}")).context("a child's figures")?;
            for (key, value) in figures.as_object().into_iter().flatten() {
                row[key] = value.clone();
            }
        }
        if options.json {
            println!("{row}");
        } else {
            let f = |key: &str| row[key].as_f64().unwrap_or(f64::NAN);
            println!(
                "hall-{k}: {} triangles | bake {:.1} s, peak {:.0} MB, file {:.1} MB, {} points ({:.0}% clamped) | load {:.0} ms, render peak {:.0} MB, first frame {:.0} ms ({} holes), camera {:.0} ms, light {:.0} ms",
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
        }
        rows.push(row);
    }
    if rows.len() > 1 {
        write_plot(&rows)?;
    }
    // Kept for `--replot`-like reuse and for docs/SCALING.md.
    let lines: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
    geometry::fs::write_atomic(&dir.join("scale.json"), (lines.join("\n") + "\n").as_bytes())?;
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
    let triangles = |r: &serde_json::Value| r["triangles"].as_f64().unwrap_or(f64::NAN);
    let series: Vec<crate::report::Series> = costs
        .iter()
        .map(|&(key, label)| {
            let points: Vec<(f64, f64, String)> = rows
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
