//! `cargo xtask bench …`: measured figures, medians of several runs, on a pool of exactly
//! the thread count the targets are stated for (2).

use crate::measure::{BENCH_SCENES, Options, median, median_seconds};
use anyhow::{Result, bail};
use geometry::sampling::{Rng, uniform_sphere};
use geometry::{Bvh, Ray, Scene};
use glam::{Vec2, Vec3};
use rayon::prelude::*;
use std::time::Instant;

pub fn run(what: &str, options: &Options) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(options.threads).build()?;
    pool.install(|| match what {
        "rays" => rays(options),
        "photons" => photons(options),
        "cache" => cache_bench(options),
        "frames" => frames_bench(options),
        "lookups" => lookups_bench(options),
        "area" => area_bench(options),
        "move" => move_bench(options),
        other => bail!("unknown benchmark {other} (known: rays, photons, cache, frames, lookups, area, move, view)"),
    })
}

fn load(name: &str) -> Scene {
    geometry::builtin_scene(name).expect("built-in scene")
}

/// Incoherent rays: origins uniform in the scene bounds, directions uniform on the sphere.
fn incoherent_rays(scene: &Scene, n: usize) -> Vec<Ray> {
    let b = scene.bounds();
    (0..n)
        .map(|i| {
            let mut rng = Rng::for_index(0xbe7c, i as u64);
            let o = b.min + (b.max - b.min) * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
            Ray::new(o, uniform_sphere(rng.next_vec2()), f32::INFINITY)
        })
        .collect()
}

/// Shadow-ray-like segments between two random points in the scene bounds.
fn segments(scene: &Scene, n: usize) -> Vec<Ray> {
    let b = scene.bounds();
    (0..n)
        .filter_map(|i| {
            let mut rng = Rng::for_index(0x5e6, i as u64);
            let mut point = || b.min + (b.max - b.min) * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
            let (p, q) = (point(), point());
            let d = (q - p).try_normalize()?;
            Some(Ray::new(p, d, (q - p).length()))
        })
        .collect()
}

/// Camera 0's rays through the pixel centres of a `size`² image, row by row.
pub(crate) fn primary_rays(scene: &Scene, size: u32) -> Vec<Ray> {
    let camera = &scene.cameras[0];
    (0..size * size)
        .map(|i| {
            let (x, y) = (i % size, i / size);
            let ndc = Vec2::new((x as f32 + 0.5) / size as f32, (y as f32 + 0.5) / size as f32);
            Ray::new(camera.eye, camera.direction(ndc, 1.0), f32::INFINITY)
        })
        .collect()
}

fn mrays_per_second(rays: &[Ray], mut trace: impl FnMut(&[Ray]) -> usize) -> (f64, usize) {
    let mut hits = 0;
    let seconds = median_seconds(5, || hits = trace(rays));
    (rays.len() as f64 / seconds / 1e6, hits)
}

fn rays(options: &Options) -> Result<()> {
    if !options.json {
        println!("bench rays — {} threads, medians of 5 runs", options.threads);
        println!(
            "{:<6} {:>9} {:>9} {:>9} {:>12} {:>12} {:>12} {:>11} {:>12} {:>9}",
            "scene",
            "triangles",
            "nodes",
            "build ms",
            "closest Mr/s",
            "occl. Mr/s",
            "primary Mr/s",
            "visits/ray",
            "occl. visits",
            "occluded"
        );
    }
    for (label, name) in options.scenes() {
        let scene = load(name);
        let build_ms = median_seconds(5, || drop(Bvh::build(&scene))) * 1e3;
        let bvh = Bvh::build(&scene);
        let incoherent = incoherent_rays(&scene, 1 << 20);
        let shadow = segments(&scene, 1 << 20);
        let primary = primary_rays(&scene, 512);
        let closest = |rays: &[Ray]| rays.par_iter().filter(|r| bvh.closest_hit(r).is_some()).count();
        let (closest_mrays, closest_hits) = mrays_per_second(&incoherent, closest);
        let (occlusion_mrays, _) =
            mrays_per_second(&shadow, |rays| rays.par_iter().filter(|r| bvh.occluded(r)).count());
        let (primary_mrays, primary_hits) = mrays_per_second(&primary, closest);
        let visits: u64 = incoherent.par_iter().map(|r| bvh.closest_hit_counting(r).1 as u64).sum();
        let node_visits_per_ray = visits as f64 / incoherent.len() as f64;
        let (occluded, occlusion_visits) = shadow
            .par_iter()
            .map(|r| bvh.occluded_counting(r))
            .map(|(o, v)| (o as u64, v as u64))
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        let occlusion_visits_per_ray = occlusion_visits as f64 / shadow.len() as f64;
        let occluded_fraction = occluded as f64 / shadow.len() as f64;
        // Sanity: rays from inside a closed box all hit something.
        debug_assert!(closest_hits > incoherent.len() * 9 / 10 && primary_hits > 0);
        if options.json {
            println!(
                "{}",
                serde_json::json!({
                    "scene": label, "name": name, "triangles": scene.n_triangles(), "threads": options.threads,
                    "nodes": bvh.n_nodes(), "build_ms": build_ms, "closest_mrays": closest_mrays,
                    "occlusion_mrays": occlusion_mrays, "primary_mrays": primary_mrays,
                    "node_visits_per_ray": node_visits_per_ray, "occlusion_visits_per_ray": occlusion_visits_per_ray,
                    "occluded_fraction": occluded_fraction,
                })
            );
        } else {
            println!(
                "{:<6} {:>9} {:>9} {:>9.1} {:>12.2} {:>12.2} {:>12.2} {:>11.1} {:>12.1} {:>9.3}",
                label,
                scene.n_triangles(),
                bvh.n_nodes(),
                build_ms,
                closest_mrays,
                occlusion_mrays,
                primary_mrays,
                node_visits_per_ray,
                occlusion_visits_per_ray,
                occluded_fraction
            );
        }
    }
    Ok(())
}

/// Photons emitted so that about `target` are stored, from a calibration build.
fn emitted_for_stored(scene: &Scene, bvh: &Bvh, target: usize) -> usize {
    let probe = 20_000;
    let map = photons::PhotonMap::build(
        scene,
        scene.lights(),
        bvh,
        &photons::PhotonParams { emitted: probe, ..Default::default() },
    )
    .expect("scene has lights");
    let per_photon = map.report.stored_global as f64 / probe as f64;
    (target as f64 / per_photon).round() as usize
}

fn photons(options: &Options) -> Result<()> {
    if !options.json {
        println!(
            "bench photons — {} threads, full rebuild (emit + trace + grid) at ~100,000 stored photons, medians of 9 runs",
            options.threads
        );
        println!(
            "{:<6} {:>8} {:>8} {:>9} {:>9} {:>11} {:>10} {:>14} {:>14}",
            "scene",
            "emitted",
            "stored",
            "trace ms",
            "build ms",
            "rebuild ms",
            "caustics",
            "lookups/s k=50",
            "lookups/s k=100"
        );
    }
    for (label, name) in options.scenes() {
        let scene = load(name);
        let bvh = Bvh::build(&scene);
        let emitted = emitted_for_stored(&scene, &bvh, 100_000);
        let params = photons::PhotonParams { emitted, ..Default::default() };
        let mut reports = Vec::new();
        let rebuild_ms = median_seconds(9, || {
            reports.push(photons::PhotonMap::build(&scene, scene.lights(), &bvh, &params).unwrap().report)
        }) * 1e3;
        let trace_ms = median(reports.iter().map(|r| r.trace_ms).collect());
        let build_ms = median(reports.iter().map(|r| r.build_ms).collect());
        let map = photons::PhotonMap::build(&scene, scene.lights(), &bvh, &params).unwrap();
        // Queries where gather rays land: at stored photons' positions, facing their normals.
        let queries: Vec<(Vec3, Vec3)> = (0..200_000u32)
            .map(|i| {
                let p = map.global.photon((i as u64 * 7919 % map.global.len() as u64) as u32);
                (p.position, p.normal)
            })
            .collect();
        let lookups = |k: usize| {
            let estimate = photons::EstimateParams { k, ..map.estimate };
            let seconds = median_seconds(5, || {
                let sum: f32 =
                    queries.par_iter().map(|&(p, n)| photons::density_estimate(&map.global, p, n, &estimate).x).sum();
                assert!(sum.is_finite());
            });
            queries.len() as f64 / seconds
        };
        let (lookups_50, lookups_100) = (lookups(50), lookups(100));
        let caustics = format!("{:?}", map.report.caustic);
        if options.json {
            println!(
                "{}",
                serde_json::json!({
                    "scene": label, "name": name, "threads": options.threads, "emitted": map.report.emitted,
                    "stored": map.report.stored_global, "stored_caustic": map.report.stored_caustic, "caustic_map": caustics,
                    "trace_ms": trace_ms, "build_ms": build_ms, "rebuild_ms": rebuild_ms,
                    "lookups_per_s": lookups_50, "lookups_per_s_k100": lookups_100,
                    "k_default": map.estimate.k, "max_radius_m": map.estimate.max_radius,
                })
            );
        } else {
            println!(
                "{:<6} {:>8} {:>8} {:>9.1} {:>9.1} {:>11.1} {:>10} {:>14.0} {:>14.0}",
                label,
                map.report.emitted,
                map.report.stored_global,
                trace_ms,
                build_ms,
                rebuild_ms,
                caustics.replace("SkippedNoSpecular", "skipped"),
                lookups_50,
                lookups_100
            );
        }
    }
    Ok(())
}

/// The visible surface points of the scene's camera at `size`², turned to the viewer, in
/// pixel order (`None` where the ray leaves the scene).
pub fn visible_sites(scene: &Scene, bvh: &Bvh, size: u32) -> Vec<Option<cache::GatherSite>> {
    primary_rays(scene, size)
        .par_iter()
        .map(|ray| {
            let hit = bvh.closest_hit(ray)?;
            cache::placement::candidate_site(scene, hit.triangle, hit.b1, hit.b2, ray.direction).or_else(|| {
                // A back face seen by the camera: shade its seen side.
                let p = scene.surface_point(hit.triangle, hit.b1, hit.b2);
                Some(cache::GatherSite {
                    position: p.position,
                    geometric_normal: -p.geometric_normal,
                    shading_normal: -p.shading_normal,
                    triangle: hit.triangle,
                })
            })
        })
        .collect()
}

fn cache_bench(options: &Options) -> Result<()> {
    if !options.json {
        println!(
            "bench cache — {} threads, N = 200 (BakeParams::paper), lookups and relight medians of 5 runs",
            options.threads
        );
        println!(
            "{:<6} {:>8} {:>8} {:>10} {:>8} {:>10} {:>8} {:>10} {:>11} {:>12} {:>7}",
            "scene",
            "points",
            "paper",
            "hits",
            "bake s",
            "file MB",
            "load ms",
            "samples",
            "lookup ms",
            "relight ms",
            "holes"
        );
    }
    for (label, name) in options.scenes() {
        let scene = load(name);
        let bvh = Bvh::build(&scene);
        let params = cache::BakeParams::paper();
        let start = Instant::now();
        let baked = cache::Cache::bake(&scene, &bvh, &params, &|_, _, _| {})?;
        let bake_s = start.elapsed().as_secs_f64();
        let dir = std::env::temp_dir().join(format!("relume-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let path = dir.join(format!("{name}.relume"));
        let file_bytes = cache::file::save(&baked, &scene, &path)?;
        let load_ms = median_seconds(5, || drop(cache::file::load(&path, &scene).unwrap())) * 1e3;
        std::fs::remove_dir_all(&dir)?;

        let emitted = emitted_for_stored(&scene, &bvh, 100_000);
        let map = photons::PhotonMap::build(
            &scene,
            scene.lights(),
            &bvh,
            &photons::PhotonParams { emitted, ..Default::default() },
        )
        .unwrap();
        let mut lighting = cache::Lighting::new(&baked);
        let relight_all_ms = median_seconds(5, || {
            lighting.invalidate();
            lighting.relight_all(&baked, &scene, &map);
        }) * 1e3;
        let sites: Vec<cache::GatherSite> = visible_sites(&scene, &bvh, 512).into_iter().flatten().collect();
        let a = params.a_render;
        let mut misses = 0;
        let lookup_512_ms = median_seconds(5, || {
            misses = sites
                .par_iter()
                .filter(|s| baked.interpolate(&lighting, s.position, s.shading_normal, a).is_none())
                .count();
        }) * 1e3;
        let variants = gather_variant_errors(&scene, &bvh, &baked, &map);
        let holes = baked.report.holes_fraction;
        let mean_candidates =
            sites.iter().map(|s| baked.index().candidates(s.position).len()).sum::<usize>() as f64 / sites.len() as f64;
        let mean_usable = sites
            .iter()
            .map(|s| {
                let mut n = 0;
                baked.for_each_usable(s.position, s.shading_normal, a, |_, _| n += 1);
                n
            })
            .sum::<usize>() as f64
            / sites.len() as f64;
        let paper = render::paper::scene(label).map_or(0, |p| p.cache_points);
        if options.json {
            println!(
                "{}",
                serde_json::json!({
                    "scene": label, "name": name, "threads": options.threads, "gather_rays": params.gather_rays,
                    "cache_points": baked.n_points(), "paper_cache_points": paper, "hit_records": baked.hits().len(),
                    "samples": baked.samples().len(), "bake_s": bake_s, "file_bytes": file_bytes, "load_ms": load_ms,
                    "lookup_512_ms": lookup_512_ms, "lookup_misses": misses, "relight_all_ms": relight_all_ms,
                    "holes_fraction": holes, "holes_before_fill": baked.report.holes_before_fill,
                    "mean_candidates": mean_candidates, "mean_usable": mean_usable, "index_entries": baked.index().entries().len(),
                    "gather_variant_rel_rms": variants.iter().map(|(name, e)| (name.to_string(), serde_json::json!(e))).collect::<serde_json::Map<_, _>>(),
                    "gathers": baked.report.placement.gathers, "discarded_gathers": baked.report.placement.discarded_gathers,
                    "clamped_min": baked.report.placement.clamped_min, "clamped_max": baked.report.placement.clamped_max,
                })
            );
        } else {
            println!(
                "{:<6} {:>8} {:>8} {:>10} {:>8.2} {:>10.1} {:>8.1} {:>10} {:>11.2} {:>12.1} {:>6.2}%",
                label,
                baked.n_points(),
                paper,
                baked.hits().len(),
                bake_s,
                file_bytes as f64 / 1e6,
                load_ms,
                baked.samples().len(),
                lookup_512_ms,
                relight_all_ms,
                100.0 * holes
            );
            let c = &baked.report.placement;
            println!(
                "       candidates {}, gathers {} ({} discarded), R clamped to min {} / max {}, holes before filling {:.2}%, 512² lookups without a usable point {}",
                c.candidates,
                c.gathers,
                c.discarded_gathers,
                c.clamped_min,
                c.clamped_max,
                100.0 * baked.report.holes_before_fill,
                misses
            );
            println!(
                "       per lookup: {mean_candidates:.1} candidates, {mean_usable:.1} usable; index {} entries",
                baked.index().entries().len()
            );
            let listed: Vec<String> = variants.iter().map(|(name, e)| format!("{name} {:.2}%", 100.0 * e)).collect();
            println!(
                "       gather pattern, relative RMS error of E_k at N = 200 against N = 2048: {}",
                listed.join(", ")
            );
        }
    }
    Ok(())
}

fn percentile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return 0.0;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Median and (10th, 90th) percentiles of one stat over frames.
struct Spread {
    median: f64,
    p10: f64,
    p90: f64,
}

fn spread(frames: &[&render::FrameStats], f: impl Fn(&render::FrameStats) -> f64) -> Spread {
    let v: Vec<f64> = frames.iter().map(|s| f(s)).collect();
    Spread { median: median(v.clone()), p10: percentile(&v, 0.1), p90: percentile(&v, 0.9) }
}

/// Camera orbit then light orbit, at `size`², with the scene's area lights switched off
/// (`point_only`) or kept, a moving point light in both; camera moves carry shading over
/// (`carry_shading`) or not.
fn frame_run(
    scene: &Scene,
    baked: &cache::Cache,
    size: u32,
    point_only: bool,
    carry_shading: bool,
    n: usize,
) -> Result<Vec<render::FrameStats>> {
    let mut scene = scene.clone();
    if point_only {
        for m in 0..scene.materials().len() {
            scene.set_emission(m, Vec3::ZERO)?;
        }
    }
    let settings = render::RenderSettings { width: size, height: size, carry_shading, ..Default::default() };
    let mut renderer = render::Renderer::new(scene.clone(), Bvh::build(&scene), baked.clone(), settings)?;
    let camera = scene.cameras[0].clone();
    let mut shots = render::Shots::orbit_camera(&scene, &camera, n);
    // The light is placed in the first frame, then the camera moves, then the light.
    let lights = render::Shots::orbit_light(&scene, n);
    shots.frames[0].lights = lights.frames[0].lights.clone();
    shots.frames.extend(lights.frames[1..].iter().cloned());
    let mut cam = camera;
    let mut scene_lights = scene.lights().clone();
    let mut all = Vec::new();
    for (i, shot) in shots.frames.iter().enumerate() {
        shot.apply(i, &mut cam, &mut scene_lights)?;
        all.push(renderer.render(&cam, &scene_lights)?);
    }
    Ok(all)
}

/// Runs of each configuration of `bench frames` (each a fresh renderer on the same bake).
const RUNS: usize = 3;

/// Frames of `bench frames`' camera orbit and light orbit (its first frame places the
/// light): the same moves `bench scale` compares the halls' frames with.
pub const ORBIT_FRAMES: usize = 9;

fn frames_bench(options: &Options) -> Result<()> {
    let size = 512;
    let n = ORBIT_FRAMES;
    if !options.json {
        println!(
            "bench frames — {size}×{size}, {} threads, {RUNS} runs of {n} camera-move and {} light-move frames, medians over the runs [p10–p90]",
            options.threads,
            n - 1
        );
        let [a, b] = render::paper::TABLE_1;
        println!(
            "paper's table 1 (GI per frame): a {} s camera / {} s light; b {} s / {} s. Targets: camera GI ≤ 10 ms, camera total ≤ 60 ms (area light + bulb), light GI ≤ 100 ms.",
            a.camera_gi_s, a.light_gi_s, b.camera_gi_s, b.light_gi_s
        );
    }
    for (label, name) in options.scenes() {
        let scene = load(name);
        let bvh = Bvh::build(&scene);
        let baked = cache::Cache::bake(&scene, &bvh, &cache::BakeParams::paper(), &|_, _, _| {})?;
        // Each configuration runs RUNS times, the runs of all three interleaved, so that a
        // slow spell of a shared machine spreads over them instead of falling on one.
        let configurations = [(true, true), (false, true), (false, false)];
        let mut runs: Vec<Vec<render::FrameStats>> = vec![Vec::new(); configurations.len()];
        for _ in 0..RUNS {
            for (&(point_only, carry), stats) in configurations.iter().zip(&mut runs) {
                stats.extend(frame_run(&scene, &baked, size, point_only, carry, n)?);
            }
        }
        for (&(point_only, carry), stats) in configurations.iter().zip(&runs) {
            let camera: Vec<&render::FrameStats> =
                stats.iter().filter(|s| s.change == Some(render::Change::Camera)).collect();
            let light: Vec<&render::FrameStats> =
                stats.iter().filter(|s| s.change == Some(render::Change::Lights)).collect();
            let (cg, ct) = (spread(&camera, |s| s.gi_ms), spread(&camera, |s| s.total_ms));
            let (lg, lt) = (spread(&light, |s| s.gi_ms), spread(&light, |s| s.total_ms));
            let stage = |frames: &[&render::FrameStats], f: fn(&render::FrameStats) -> f64| spread(frames, f).median;
            let lights = if point_only { "point" } else { "point+area" };
            let (shading_carried, visibility_carried) =
                (stage(&camera, |s| s.shading_carried as f64), stage(&camera, |s| s.visibility_carried as f64));
            let (p_cam, p_light) = render::paper::scene(label).map_or((0.0, 0.0), |p| (p.camera_gi_s, p.light_gi_s));
            let paper = render::paper::scene(label)
                .map_or(String::new(), |p| format!(" | paper {} s / {} s", p.camera_gi_s, p.light_gi_s));
            if options.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "scene": label, "name": name, "size": size, "threads": options.threads, "lights": lights, "runs": RUNS,
                        "carry_shading": carry, "camera_shading_carried": shading_carried, "camera_visibility_carried": visibility_carried,
                        "cache_points": baked.n_points(),
                        "camera_gi_ms": cg.median, "camera_total_ms": ct.median, "light_gi_ms": lg.median, "light_total_ms": lt.median,
                        "camera_gi_p10_ms": cg.p10, "camera_gi_p90_ms": cg.p90, "light_gi_p10_ms": lg.p10, "light_gi_p90_ms": lg.p90,
                        "camera_gbuffer_ms": stage(&camera, |s| s.gbuffer_ms), "camera_direct_ms": stage(&camera, |s| s.direct_ms),
                        "camera_indirect_ms": stage(&camera, |s| s.indirect_ms), "camera_relight_ms": stage(&camera, |s| s.relight_ms),
                        "light_photons_ms": stage(&light, |s| s.photons_ms), "light_relight_ms": stage(&light, |s| s.relight_ms),
                        "light_indirect_ms": stage(&light, |s| s.indirect_ms), "light_direct_ms": stage(&light, |s| s.direct_ms),
                        "camera_area_direct_ms": stage(&camera, |s| s.area_direct_ms), "camera_carry_ms": stage(&camera, |s| s.carry_ms), "light_area_direct_ms": stage(&light, |s| s.area_direct_ms),
                        "camera_punctual_ms": stage(&camera, |s| s.punctual_ms), "light_punctual_ms": stage(&light, |s| s.punctual_ms),
                        "paper_camera_s": p_cam, "paper_light_s": p_light,
                    })
                );
            } else {
                println!(
                    "scene {label} ({lights}{}): camera GI {:.1} [{:.1}–{:.1}] ms, total {:.1} [{:.1}–{:.1}] ms | light GI {:.1} [{:.1}–{:.1}] ms, total {:.1} [{:.1}–{:.1}] ms{paper}",
                    if carry { "" } else { ", carrying nothing" },
                    cg.median,
                    cg.p10,
                    cg.p90,
                    ct.median,
                    ct.p10,
                    ct.p90,
                    lg.median,
                    lg.p10,
                    lg.p90,
                    lt.median,
                    lt.p10,
                    lt.p90
                );
                println!(
                    "    camera frame: gbuffer {:.1}, carry {:.1}, direct {:.1} (area {:.1}), relight {:.1}, indirect {:.1} ms, pixels carried {:.0} (visibility {:.0}) | light frame: photons {:.1}, relight {:.1}, indirect {:.1}, direct {:.1} ms",
                    stage(&camera, |s| s.gbuffer_ms),
                    stage(&camera, |s| s.carry_ms),
                    stage(&camera, |s| s.direct_ms),
                    stage(&camera, |s| s.area_direct_ms),
                    stage(&camera, |s| s.relight_ms),
                    stage(&camera, |s| s.indirect_ms),
                    shading_carried,
                    visibility_carried,
                    stage(&light, |s| s.photons_ms),
                    stage(&light, |s| s.relight_ms),
                    stage(&light, |s| s.indirect_ms),
                    stage(&light, |s| s.direct_ms)
                );
            }
        }
    }
    Ok(())
}

/// The relative RMS error of the cache points' irradiance with each gather pattern at the
/// bake's N, against the same points gathered with N = 2048 (midpoint, rotated), all lit by
/// the same photon map with direct lookups: the measurement behind the default pattern.
fn gather_variant_errors(
    scene: &Scene,
    bvh: &Bvh,
    baked: &cache::Cache,
    map: &photons::PhotonMap,
) -> Vec<(&'static str, f64)> {
    use geometry::sampling::GatherOffset;
    let irradiance = |offset: GatherOffset, rotate: bool, n: u32| -> Vec<Vec3> {
        let c = baked.regather_with(scene, bvh, cache::GatherPattern { n, offset, rotate });
        let mut lighting = cache::Lighting::new(&c);
        lighting.lookup = cache::HitLookup::Direct;
        lighting.relight_all(&c, scene, map);
        (0..c.n_points() as u32).map(|k| lighting.irradiance(k)).collect()
    };
    let reference = irradiance(GatherOffset::Midpoint, true, 2048);
    let n = baked.gather_rays();
    [
        ("paper i/N", GatherOffset::Paper, false),
        ("paper i/N rotated", GatherOffset::Paper, true),
        ("midpoint", GatherOffset::Midpoint, false),
        ("midpoint rotated", GatherOffset::Midpoint, true),
    ]
    .into_iter()
    .map(|(name, offset, rotate)| {
        let e = irradiance(offset, rotate, n);
        let (num, den): (f64, f64) = e
            .iter()
            .zip(&reference)
            .map(|(a, r)| (((a - *r).element_sum() as f64).powi(2), (r.element_sum() as f64).powi(2)))
            .fold((0.0, 0.0), |acc, x| (acc.0 + x.0, acc.1 + x.1));
        (name, (num / den.max(1e-30)).sqrt())
    })
    .collect()
}

/// Only the 512² cache lookups of scene b, repeated (a target for a profiler).
fn lookups_bench(options: &Options) -> Result<()> {
    let scene = load("cornell-dragon");
    let bvh = Bvh::build(&scene);
    let baked = cache::Cache::bake(&scene, &bvh, &cache::BakeParams::paper(), &|_, _, _| {})?;
    let map = photons::PhotonMap::build(&scene, scene.lights(), &bvh, &photons::PhotonParams::default()).unwrap();
    let mut lighting = cache::Lighting::new(&baked);
    lighting.relight_all(&baked, &scene, &map);
    let all = visible_sites(&scene, &bvh, 512);
    // In the order a frame's pixels are computed.
    let sites: Vec<cache::GatherSite> =
        render::tile_order(512, 512, render::TILE as u32).iter().filter_map(|&i| all[i]).collect();
    let a = baked.params().a_render;
    let ms = median_seconds(41, || {
        let n = sites
            .par_iter()
            .filter(|s| baked.interpolate(&lighting, s.position, s.shading_normal, a).is_some())
            .count();
        assert!(n > 0);
    }) * 1e3;
    if options.json {
        println!("{}", serde_json::json!({ "scene": "b", "lookup_512_ms": ms, "threads": options.threads }));
    } else {
        println!("scene b: 512² lookups {ms:.2} ms (median of 41)");
    }
    Ok(())
}

/// The cost of the area lights' exact unshadowed irradiance per receiver for emitters of
/// growing triangle count: the Cornell panel of scene b, the same panel tessellated (one
/// coplanar group: the cost stays that of its boundary) and an emissive sphere (curved: one
/// group per triangle, the cost grows with the triangles), at scene b's 512² visible points.
fn area_bench(options: &Options) -> Result<()> {
    use geometry::scene::{Material, NonFinitePolicy, SceneParts};
    let base = load("cornell-dragon");
    let bvh = Bvh::build(&base);
    let gbuffer = render::GBuffer::build(&base, &bvh, &base.cameras[0], 512, 512, 8);
    let receivers: Vec<(Vec3, Vec3)> =
        gbuffer.pixels.iter().filter_map(|p| p.surface.map(|s| (s.position, s.shading_normal))).collect();
    let emitter_scene = |triangles: Vec<[Vec3; 3]>| -> Result<Scene> {
        let mut light = Material::diffuse("light", Vec3::splat(0.78));
        light.emission = Vec3::new(17.0, 12.0, 4.0);
        let mut parts = SceneParts { materials: vec![light], ..Default::default() };
        for t in triangles {
            let i = parts.positions.len() as u32;
            parts.positions.extend(t);
            parts.triangles.push([i, i + 1, i + 2]);
            parts.material_ids.push(0);
        }
        Ok(Scene::from_parts(parts, NonFinitePolicy::Reject)?.0)
    };
    // The Cornell panel: its emissive triangles from scene b.
    let panel: Vec<[Vec3; 3]> = base.emitters().iter().map(|e| base.vertices(e.triangle)).collect();
    let (a, b, c) = (panel[0][0], panel[0][1], panel[0][2]);
    let d = panel.iter().flatten().copied().find(|v| *v != a && *v != b && *v != c).unwrap_or(c);
    let tessellated = |k: usize| -> Vec<[Vec3; 3]> {
        // The panel's quad (a, b, c, d) as a k×k grid, wound like the original.
        let corners = [a, b, c, d];
        let lerp = |u: f32, v: f32| {
            let (p, q) = (corners[0].lerp(corners[1], u), corners[3].lerp(corners[2], u));
            p.lerp(q, v)
        };
        let mut out = Vec::new();
        for i in 0..k {
            for j in 0..k {
                let (u0, u1, v0, v1) =
                    (i as f32 / k as f32, (i + 1) as f32 / k as f32, j as f32 / k as f32, (j + 1) as f32 / k as f32);
                out.push([lerp(u0, v0), lerp(u1, v0), lerp(u1, v1)]);
                out.push([lerp(u0, v0), lerp(u1, v1), lerp(u0, v1)]);
            }
        }
        out
    };
    let sphere = |rings: usize| -> Vec<[Vec3; 3]> {
        let centre = base.bounds().center() + Vec3::new(0.0, 0.15, 0.0);
        let at = |i: usize, j: usize| {
            let (theta, phi) = (
                std::f32::consts::PI * i as f32 / rings as f32,
                2.0 * std::f32::consts::PI * j as f32 / (2 * rings) as f32,
            );
            centre + 0.05 * Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin())
        };
        let mut out = Vec::new();
        for i in 0..rings {
            for j in 0..2 * rings {
                let (p00, p10, p01, p11) = (at(i, j), at(i + 1, j), at(i, j + 1), at(i + 1, j + 1));
                // Wound so the normals point outwards (the side that emits).
                if i > 0 {
                    out.push([p00, p10, p01]);
                }
                if i + 1 < rings {
                    out.push([p10, p11, p01]);
                }
            }
        }
        out
    };
    let cases: Vec<(String, Vec<[Vec3; 3]>)> = vec![
        ("Cornell panel".into(), panel.clone()),
        ("panel 16×16".into(), tessellated(16)),
        ("panel 64×64".into(), tessellated(64)),
        ("sphere 8 rings".into(), sphere(8)),
        ("sphere 16 rings".into(), sphere(16)),
    ];
    if !options.json {
        println!(
            "bench area — exact unshadowed irradiance at scene b's {} visible points (512²), {} threads, median of 5",
            receivers.len(),
            options.threads
        );
        println!(
            "{:<16} {:>9} {:>7} {:>6} {:>9} {:>12}",
            "emitter", "triangles", "groups", "edges", "ms", "ns/receiver"
        );
    }
    for (name, triangles) in cases {
        let scene = emitter_scene(triangles)?;
        let lights = render::area::AreaLights::new(&scene);
        let ms = median_seconds(5, || {
            let total: Vec3 = receivers.par_iter().map(|&(p, n)| lights.irradiance(p, n)).sum();
            assert!(total.is_finite());
        }) * 1e3;
        let ns = ms * 1e6 / receivers.len() as f64 * options.threads as f64;
        if options.json {
            println!(
                "{}",
                serde_json::json!({ "emitter": name, "triangles": scene.n_triangles(), "groups": lights.groups().len(), "boundary_edges": lights.n_boundary_edges(), "ms": ms, "ns_per_receiver_thread": ns, "threads": options.threads, "receivers": receivers.len() })
            );
        } else {
            println!(
                "{:<16} {:>9} {:>7} {:>6} {:>9.2} {:>12.0}",
                name,
                scene.n_triangles(),
                lights.groups().len(),
                lights.n_boundary_edges(),
                ms,
                ns
            );
        }
    }
    Ok(())
}

/// The cases of `bench move`: (scene label, object, case name, translation m, turn about +y °).
const MOVE_CASES: &[(&str, &str, &str, [f32; 3], f32)] = &[
    ("b", "dragon", "dragon moved 1 cm", [0.01, 0.0, 0.0], 0.0),
    ("b", "dragon", "dragon moved 10 cm", [0.1, 0.0, 0.0], 0.0),
    // Half out of the box, towards the camera: the scene's bounds grow.
    ("b", "dragon", "dragon moved 50 cm", [0.0, 0.0, -0.5], 0.0),
    ("b", "dragon", "dragon turned 30°", [0.0, 0.0, 0.0], 30.0),
    ("b", "light", "light panel moved 10 cm", [0.1, 0.0, 0.0], 0.0),
    ("a", "front sphere", "sphere moved 10 cm", [0.1, 0.0, 0.0], 0.0),
];

/// Moving objects at 512², the scene's area light and the bulb: an object moved away from
/// its rest pose and back, five moves, each followed by its frame and by the object at rest
/// (the points the move left wanting placed, timed apart); against a full re-bake of the
/// moved scene and its first frame, in the same run.
fn move_bench(options: &Options) -> Result<()> {
    let size = 512;
    let moves = 5;
    if !options.json {
        println!(
            "bench move — {size}×{size}, {} threads, area light + bulb, medians of {moves} moves (away and back); \
             update = BVH + cache + photon map, frame = the rest of the frame after it. Targets: dragon 10 cm ≤ 300 ms, light panel ≤ 150 ms",
            options.threads
        );
    }
    let mut baked: Vec<(&str, Scene, cache::Cache)> = Vec::new();
    for &(label, object, case, by, turn_deg) in MOVE_CASES {
        if options.scene.as_deref().is_some_and(|s| s != label) {
            continue;
        }
        let name = BENCH_SCENES.iter().find(|(l, _)| *l == label).expect("a bench scene").1;
        if !baked.iter().any(|(l, ..)| *l == label) {
            let mut scene = load(name);
            scene.add_light(render::shots::bulb(Vec3::new(0.3, 0.4, 0.3))).expect("a valid light");
            let bvh = Bvh::build(&scene);
            let cache = cache::Cache::bake(&scene, &bvh, &cache::BakeParams::paper(), &|_, _, _| {})?;
            baked.push((label, scene, cache));
        }
        let (_, scene, cache) = baked.iter().find(|(l, ..)| *l == label).expect("baked above");
        let o = scene.find_object(object).ok_or_else(|| anyhow::anyhow!("scene {label} has no object {object}"))?;
        let rest = scene.objects()[o].pose;
        let away = geometry::Pose {
            translation: rest.translation + Vec3::from(by),
            rotation: glam::Quat::from_rotation_y(turn_deg.to_radians()) * rest.rotation,
            ..rest
        };
        let settings = render::RenderSettings { width: size, height: size, ..Default::default() };
        let mut renderer = render::Renderer::new(scene.clone(), Bvh::build(scene), cache.clone(), settings.clone())?;
        let camera = scene.cameras[0].clone();
        renderer.render(&camera, scene.lights())?;
        let (mut updates, mut frames, mut retraced, mut own_known) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut stages: [Vec<f64>; 8] = Default::default();
        let mut first_update = 0.0;
        let mut rays_total = 0;
        for m in 0..moves {
            let pose = if m % 2 == 0 { away } else { rest };
            let report = renderer.move_objects(&[(o, pose)])?;
            let frame = renderer.render(&camera, scene.lights())?;
            // Then the object rests: the first pass at rest places the points the move left
            // wanting (timed here alone, not part of the move).
            let fill_start = std::time::Instant::now();
            let fill = renderer.fill_lost_cover();
            let fill_ms = fill_start.elapsed().as_secs_f64() * 1e3;
            let update = report.update_ms + frame.photons_ms;
            if m == 0 {
                first_update = update;
            }
            updates.push(update);
            frames.push(frame.total_ms - frame.photons_ms);
            retraced.push(report.rays_retraced as f64);
            own_known.push(report.rays_own_known as f64);
            for (v, x) in stages.iter_mut().zip([
                report.bvh_ms,
                report.retrace_ms,
                report.densify_ms,
                report.samples_ms,
                report.index_ms,
                frame.photons_ms,
                fill.points_added as f64,
                fill_ms,
            ]) {
                v.push(x);
            }
            rays_total = report.rays_total;
        }
        let (update_ms, frame_ms) = (median(updates), median(frames));
        let [bvh_ms, retrace_ms, densify_ms, samples_ms, index_ms, photons_ms, points_added, fill_ms] =
            stages.map(median);
        let rays_retraced = median(retraced) as usize;
        let rays_own_known = median(own_known) as usize;

        // A full re-bake of the moved scene and its first frame — the scene as a file of the
        // moved scene would give it, the moved pose its rest pose (a BVH of one group).
        let mut moved = scene.clone();
        moved.set_pose(o, away)?;
        let (moved, _) = Scene::from_parts(moved.to_parts(), geometry::NonFinitePolicy::Reject)?;
        let start = std::time::Instant::now();
        let bvh = Bvh::build(&moved);
        let rebaked = cache::Cache::bake(&moved, &bvh, &cache::BakeParams::paper(), &|_, _, _| {})?;
        let rebake_ms = start.elapsed().as_secs_f64() * 1e3;
        let mut fresh = render::Renderer::new(moved.clone(), bvh, rebaked, settings)?;
        let rebake_frame_ms = fresh.render(&camera, moved.lights())?.total_ms;
        let total = update_ms + frame_ms;
        let rebake_total = rebake_ms + rebake_frame_ms;
        if options.json {
            println!(
                "{}",
                serde_json::json!({
                    "scene": label, "case": case, "object": object, "size": size, "threads": options.threads,
                    "update_ms": update_ms, "first_update_ms": first_update, "frame_ms": frame_ms, "total_ms": total,
                    "rays_retraced": rays_retraced, "rays_own_known": rays_own_known, "rays_total": rays_total,
                    "rebake_ms": rebake_ms, "rebake_frame_ms": rebake_frame_ms, "speedup": rebake_total / total,
                    "bvh_ms": bvh_ms, "retrace_ms": retrace_ms, "densify_ms": densify_ms, "samples_ms": samples_ms,
                    "index_ms": index_ms, "photons_ms": photons_ms, "points_added": points_added, "fill_at_rest_ms": fill_ms,
                })
            );
        } else {
            println!(
                "scene {label}, {case}: update {update_ms:.1} ms (first {first_update:.1}) + frame {frame_ms:.1} ms = {total:.1} ms; \
                 {rays_retraced} of {rays_total} gather rays re-traced ({:.1}%; {rays_own_known} past their own object only) | re-bake {rebake_ms:.0} ms + frame {rebake_frame_ms:.0} ms: {:.1}× slower",
                100.0 * rays_retraced as f64 / rays_total.max(1) as f64,
                rebake_total / total
            );
            println!(
                "    update: BVH {bvh_ms:.1}, find + re-trace rays {retrace_ms:.1}, note regions {densify_ms:.1}, samples {samples_ms:.1}, index {index_ms:.1}, photons {photons_ms:.1} ms | at rest: place {points_added:.0} points {fill_ms:.1} ms"
            );
        }
    }
    Ok(())
}
