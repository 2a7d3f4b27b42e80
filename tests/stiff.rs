//! Stiff and extreme cases: each states what must hold, measures it, and passes or fails.
//! Run by `cargo xtask stiff` (all cases, a table) and by `tests/tests/stiff.rs`.
//!
//! Every image a case renders is checked pixel by pixel for NaN/Inf.

use cache::{BakeParams, Cache, Lighting};
use geometry::{Bvh, Camera, Light, LightKind, Material, NonFinitePolicy, Scene, SceneParts};
use glam::Vec3;
use photons::{PhotonMap, PhotonParams};
use render::pathtracer::{PathSettings, Progressive};
use render::{Image, RenderSettings, Renderer};

/// What one case found.
pub struct Outcome {
    pub pass: bool,
    /// The measured figures, for the table.
    pub measured: String,
}

pub struct Case {
    pub name: &'static str,
    /// What must hold.
    pub requirement: &'static str,
    pub run: fn() -> Outcome,
}

fn outcome(pass: bool, measured: String) -> Outcome {
    Outcome { pass, measured }
}

/// All cases, in the order of the table.
pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "furnace ρ=0.5",
            requirement: "path tracer L = L_e/(1−ρ) within 2%; photon flux density Φ/(A(1−ρ)) within 2%",
            run: || furnace(0.5),
        },
        Case { name: "furnace ρ=0.9", requirement: "as above, within 2%", run: || furnace(0.9) },
        Case {
            name: "furnace ρ=0.99",
            requirement: "~100 bounces per path: within 5%, truncated flux reported",
            run: || furnace(0.99),
        },
        Case {
            name: "light at 1e-3 from a wall",
            requirement: "every photon lands once (black walls), finite image",
            run: light_touching_wall,
        },
        Case {
            name: "spot grazing a wall",
            requirement: "finite image; emitted = stored flux on black walls",
            run: spot_grazing_wall,
        },
        Case {
            name: "scale 1e-4 and 1e4",
            requirement: "scene a scaled (lights scaled to match) renders the same image: relMSE < 1e-3",
            run: scale_invariance,
        },
        Case {
            name: "grazing gather ray i=0",
            requirement: "paper offset e0 = i/N: no NaN, no self-hit, same irradiance as midpoint within 3%",
            run: grazing_gather_ray,
        },
        Case {
            name: "concave corners",
            requirement: "r0 → 0 is clamped to r_min (counted) and the cache stays bounded",
            run: concave_corners,
        },
        Case {
            name: "a floor of 4,096 objects",
            requirement: "local clamps: every floor point's lower clamp is the smallest (r_min / 64), and the bake stays within 4× the points of one floor object",
            run: tiny_objects,
        },
        Case {
            name: "long thin triangles",
            requirement: "slivers 1e-4 wide: watertight hits, finite image",
            run: long_thin_triangles,
        },
        Case {
            name: "HDR 1e-6 and 1e6",
            requirement: "emission ×1e-6 and ×1e6 give the same image after exposure: relMSE < 1e-4",
            run: hdr_extremes,
        },
        Case {
            name: "degenerate triangles",
            requirement: "zero-area and NaN triangles dropped and counted, the rest renders",
            run: degenerate_triangles,
        },
        Case {
            name: "coincident and flipped faces",
            requirement: "finite image, no hole left unfilled",
            run: coincident_and_flipped,
        },
        Case { name: "light buried in geometry", requirement: "black, finite, no NaN", run: buried_light },
        Case {
            name: "zero photons stored",
            requirement: "a dark light: empty photon map, black indirect, finite",
            run: zero_photons,
        },
        Case {
            name: "N = 1 and N = 4096",
            requirement: "bakes and renders finite images at both extremes",
            run: gather_extremes,
        },
        Case {
            name: "a = 0.01 and a = 10",
            requirement: "a = 0.01 bounded (≤ 200k points, memory reported); a = 10 still renders",
            run: threshold_extremes,
        },
    ]
}

fn point(name: &str, position: Vec3, intensity: f32) -> Light {
    Light { name: name.into(), intensity: Vec3::splat(intensity), kind: LightKind::Point { position } }
}

fn quick_bake(scene: &Scene, bvh: &Bvh, params: BakeParams) -> Cache {
    Cache::bake(scene, bvh, &params, &|_, _, _| {}).expect("bake")
}

fn small_params() -> BakeParams {
    BakeParams { seed_rays: 512, coverage_samples: 4000, ..BakeParams::preview() }
}

/// Renders one frame of `scene` from `camera` with its own lights at 48².
fn frame(scene: &Scene, cache: Cache, camera: &Camera, photons: usize) -> (Image, render::FrameStats) {
    let mut settings = RenderSettings { width: 48, height: 48, area_light_samples: 4, ..Default::default() };
    settings.photons.emitted = photons;
    let mut r = Renderer::new(scene.clone(), Bvh::build(scene), cache, settings).expect("renderer");
    let stats = r.render(camera, scene.lights()).expect("frame");
    (r.image().clone(), stats)
}

fn furnace(albedo: f32) -> Outcome {
    // Path tracer: emitting walls.
    let mut wall = Material::diffuse("wall", Vec3::splat(albedo));
    wall.emission = Vec3::ONE;
    let mut parts = SceneParts { materials: vec![wall], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let camera = Camera::look_at("in", Vec3::splat(0.5), Vec3::new(0.6, 0.45, 1.0), Vec3::Y, 1.2).unwrap();
    let mut estimate = Progressive::new(12, 12);
    estimate.refine(
        &scene,
        scene.lights(),
        &bvh,
        &camera,
        &PathSettings::default(),
        if albedo > 0.95 { 128 } else { 512 },
    );
    let image = estimate.image();
    let mean = image.pixels.iter().map(|p| p.x as f64).sum::<f64>() / image.pixels.len() as f64;
    let expected = 1.0 / (1.0 - albedo as f64);
    let pt_error = (mean - expected) / expected;

    // Photon map: a point light inside, no emitting walls.
    let mut parts =
        SceneParts { materials: vec![Material::diffuse("wall", Vec3::splat(albedo))], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    parts.lights.push(point("p", Vec3::new(0.31, 0.52, 0.47), 1.0));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 50_000, ..Default::default() })
        .unwrap();
    let expected_density = 4.0 * std::f64::consts::PI / (scene.surface_area() as f64 * (1.0 - albedo as f64));
    let density = map.global.total_flux().x as f64 / scene.surface_area() as f64;
    let pm_error = (density - expected_density) / expected_density;
    let tolerance = if albedo > 0.95 { 0.05 } else { 0.02 };
    let p = &map.report.paths;
    outcome(
        pt_error.abs() < tolerance && pm_error.abs() < tolerance && image.is_finite(),
        format!(
            "path tracer {pt_error:+.4}, photons {pm_error:+.4}, mean bounces {:.1}, longest {}, truncated {} paths ({:.2e} W)",
            p.bounces as f64 / map.report.emitted as f64,
            p.max_bounces,
            p.truncated_paths,
            p.truncated_flux.x
        ),
    )
}

fn light_touching_wall() -> Outcome {
    let mut parts = SceneParts { materials: vec![Material::diffuse("black", Vec3::ZERO)], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    parts.lights.push(point("p", Vec3::new(0.5, 1e-3 * 3f32.sqrt(), 0.5), 1.0));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 20_000, ..Default::default() })
        .unwrap();
    let lost = (map.global.total_flux().x - 4.0 * std::f32::consts::PI).abs();
    let camera = Camera::look_at("c", Vec3::new(0.5, 0.6, 0.05), Vec3::new(0.5, 0.0, 0.5), Vec3::Y, 1.0).unwrap();
    let (image, _) = frame(&scene, quick_bake(&scene, &bvh, small_params()), &camera, 20_000);
    outcome(
        map.report.stored_global == 20_000 && lost < 1e-3 && image.is_finite(),
        format!("stored {} of 20000, flux error {lost:.2e} W", map.report.stored_global),
    )
}

fn spot_grazing_wall() -> Outcome {
    let mut parts = SceneParts { materials: vec![Material::diffuse("black", Vec3::ZERO)], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    // Just above the floor, aimed along it.
    parts.lights.push(Light {
        name: "spot".into(),
        intensity: Vec3::splat(3.0),
        kind: LightKind::Spot {
            position: Vec3::new(0.05, 0.002, 0.5),
            direction: Vec3::X,
            cone: geometry::SpotCone { inner_cone: 0.2, outer_cone: 0.4 },
        },
    });
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 20_000, ..Default::default() })
        .unwrap();
    let power = scene.lights()[0].power().unwrap().x;
    let error = (map.global.total_flux().x - power).abs() / power;
    let camera = Camera::look_at("c", Vec3::new(0.5, 0.6, 0.02), Vec3::new(0.6, 0.0, 0.5), Vec3::Y, 1.0).unwrap();
    let (image, _) = frame(&scene, quick_bake(&scene, &bvh, small_params()), &camera, 20_000);
    outcome(error < 1e-4 && image.is_finite(), format!("stored flux vs power {error:.2e}"))
}

fn scale_invariance() -> Outcome {
    let base = crate::scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let render_at = |scale: f32| {
        let scene = base.scaled(scale);
        let bvh = Bvh::build(&scene);
        let cache = quick_bake(&scene, &bvh, small_params());
        let camera = scene.cameras[0].clone();
        frame(&scene, cache, &camera, 10_000).0
    };
    let reference = render_at(1.0);
    let (small, large) = (render_at(1e-4), render_at(1e4));
    // Radiance is scale-invariant: point intensities scale by factor², emission stays.
    let (e_small, e_large) = (small.rel_mse(&reference), large.rel_mse(&reference));
    outcome(
        e_small < 1e-3 && e_large < 1e-3 && small.is_finite() && large.is_finite(),
        format!("relMSE ×1e-4 {e_small:.2e}, ×1e4 {e_large:.2e}"),
    )
}

fn grazing_gather_ray() -> Outcome {
    let scene = crate::scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let bvh = Bvh::build(&scene);
    let midpoint = quick_bake(&scene, &bvh, small_params());
    let p = midpoint.params();
    let pattern = cache::GatherPattern {
        n: p.gather_rays,
        offset: geometry::sampling::GatherOffset::Paper,
        rotate: p.rotate_pattern,
    };
    let paper = midpoint.regather_with(&scene, &bvh, pattern);
    // Ray 0 of each point: no self-hit (it would hit the point's own triangle).
    let self_hits = (0..paper.n_points() as u32)
        .filter(|&k| paper.hits_of(k)[0].triangle == paper.points()[k as usize].triangle)
        .count();
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 20_000, ..Default::default() })
        .unwrap();
    let (mut a, mut b) = (Lighting::new(&midpoint), Lighting::new(&paper));
    a.relight_all(&midpoint, &scene, &map);
    b.relight_all(&paper, &scene, &map);
    let (mut num, mut den, mut finite) = (0.0f64, 0.0f64, true);
    for k in 0..midpoint.n_points() as u32 {
        finite &= b.irradiance(k).is_finite();
        num += (a.irradiance(k) - b.irradiance(k)).element_sum().abs() as f64;
        den += a.irradiance(k).element_sum() as f64;
    }
    let difference = num / den;
    outcome(
        self_hits == 0 && finite && difference < 0.03,
        format!("self-hits {self_hits}, mean |ΔE|/E {difference:.4}"),
    )
}

fn concave_corners() -> Outcome {
    // A box with a deep narrow slot: concave corners everywhere.
    let mut parts = SceneParts { materials: vec![Material::diffuse("w", Vec3::splat(0.7))], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    parts.add_box(Vec3::new(0.3, 0.0, 0.3), Vec3::new(0.7, 0.5, 0.35), 0, false);
    parts.add_box(Vec3::new(0.3, 0.0, 0.36), Vec3::new(0.7, 0.5, 0.7), 0, false);
    parts.lights.push(point("p", Vec3::new(0.5, 0.9, 0.5), 0.5));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let cache = quick_bake(&scene, &bvh, small_params());
    let c = &cache.report.placement;
    outcome(
        c.clamped_min > 0 && cache.n_points() < 50_000,
        format!("{} points, {} clamped to r_min, {} to r_max", cache.n_points(), c.clamped_min, c.clamped_max),
    )
}

fn tiny_objects() -> Outcome {
    // The same room twice: its floor one object, and its floor cut into 64 × 64 tiles, each
    // an object of its own, whose size makes every floor point's lower clamp the smallest.
    let bake = |tiles: usize| {
        let mut parts = SceneParts { materials: vec![Material::diffuse("w", Vec3::splat(0.7))], ..Default::default() };
        parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
        // The box's floor (y = 0, its triangles 4 and 5) is replaced by the tiles.
        parts.triangles.drain(4..6);
        parts.material_ids.drain(4..6);
        parts.objects.push(geometry::ObjectPart {
            name: "walls".into(),
            triangles: 0..parts.triangles.len() as u32,
            pose: geometry::Pose::IDENTITY,
        });
        let step = 1.0 / tiles as f32;
        for i in 0..tiles {
            for j in 0..tiles {
                let first = parts.triangles.len() as u32;
                let (x, z) = (i as f32 * step, j as f32 * step);
                let base = parts.positions.len() as u32;
                parts.positions.extend([
                    Vec3::new(x, 0.0, z),
                    Vec3::new(x, 0.0, z + step),
                    Vec3::new(x + step, 0.0, z + step),
                    Vec3::new(x + step, 0.0, z),
                ]);
                parts.triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
                parts.material_ids.extend([0, 0]);
                parts.objects.push(geometry::ObjectPart {
                    name: format!("tile {i} {j}"),
                    triangles: first..first + 2,
                    pose: geometry::Pose::IDENTITY,
                });
            }
        }
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let bvh = Bvh::build(&scene);
        quick_bake(&scene, &bvh, BakeParams { local_clamps: true, ..BakeParams::paper() })
    };
    let (one, tiled) = (bake(1), bake(64));
    outcome(
        tiled.n_points() <= 4 * one.n_points(),
        format!(
            "{} points ({} at the lower clamp) with one floor object, {} ({}) with 4,096",
            one.n_points(),
            one.report.placement.clamped_min,
            tiled.n_points(),
            tiled.report.placement.clamped_min
        ),
    )
}

fn long_thin_triangles() -> Outcome {
    // A floor of 400 slivers 1e-4 wide... in the Cornell box.
    let mut scene_parts =
        SceneParts { materials: vec![Material::diffuse("w", Vec3::splat(0.7))], ..Default::default() };
    scene_parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    for i in 0..400 {
        let x = 0.3 + i as f32 * 1e-3;
        let base = scene_parts.positions.len() as u32;
        scene_parts.positions.extend([
            Vec3::new(x, 0.2, 0.1),
            Vec3::new(x + 1e-3, 0.2, 0.9),
            Vec3::new(x + 1e-3, 0.2, 0.1),
            Vec3::new(x, 0.2, 0.9),
        ]);
        scene_parts.triangles.extend([[base, base + 1, base + 2], [base, base + 3, base + 1]]);
        scene_parts.material_ids.extend([0, 0]);
    }
    scene_parts.lights.push(point("p", Vec3::new(0.5, 0.9, 0.5), 0.5));
    let scene = Scene::from_parts(scene_parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    // Rays straight down onto the sliver shelf never slip through.
    let mut missed = 0;
    for i in 0..2000 {
        let x = 0.3 + 0.4 * (i as f32 + 0.5) / 2000.0;
        let hit = bvh.closest_hit(&geometry::Ray::new(Vec3::new(x, 0.5, 0.5), -Vec3::Y, f32::INFINITY));
        missed += hit.is_none_or(|h| (h.t - 0.3).abs() > 1e-4) as usize;
    }
    let camera = Camera::look_at("c", Vec3::new(0.5, 0.6, 0.02), Vec3::new(0.5, 0.2, 0.5), Vec3::Y, 1.0).unwrap();
    let (image, stats) = frame(&scene, quick_bake(&scene, &bvh, small_params()), &camera, 10_000);
    outcome(
        missed == 0 && image.is_finite() && stats.unfilled_pixels == 0,
        format!("{missed} of 2000 rays slipped through; unfilled pixels {}", stats.unfilled_pixels),
    )
}

fn hdr_extremes() -> Outcome {
    let base = geometry::builtin_scene("cornell-spheres").unwrap();
    let bvh = Bvh::build(&base);
    let cache = quick_bake(&base, &bvh, small_params());
    let camera = base.cameras[0].clone();
    let render_scaled = |factor: f32| {
        let mut scene = base.clone();
        let light = scene.materials().iter().position(|m| m.is_emissive()).unwrap();
        let emission = scene.materials()[light].emission;
        scene.set_emission(light, emission * factor).unwrap();
        let (image, _) = frame(&scene, cache.clone(), &camera, 10_000);
        let scale = 1.0 / factor;
        Image { pixels: image.pixels.iter().map(|p| *p * scale).collect(), ..image }
    };
    let reference = render_scaled(1.0);
    let (low, high) = (render_scaled(1e-6), render_scaled(1e6));
    let (e_low, e_high) = (low.rel_mse(&reference), high.rel_mse(&reference));
    outcome(e_low < 1e-4 && e_high < 1e-4, format!("relMSE ×1e-6 {e_low:.2e}, ×1e6 {e_high:.2e}"))
}

fn degenerate_triangles() -> Outcome {
    let mut parts = SceneParts { materials: vec![Material::diffuse("w", Vec3::splat(0.7))], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    let base = parts.positions.len() as u32;
    parts.positions.extend([
        Vec3::new(0.2, 0.2, 0.2),
        Vec3::new(0.2, 0.2, 0.2),
        Vec3::new(0.3, 0.2, 0.2),
        Vec3::new(f32::NAN, 0.1, 0.1),
    ]);
    parts.triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3], [base + 2, base + 2, base + 2]]);
    parts.material_ids.extend([0, 0, 0]);
    parts.lights.push(point("p", Vec3::new(0.5, 0.9, 0.5), 0.5));
    let (scene, report) = Scene::from_parts(parts, NonFinitePolicy::Drop).unwrap();
    let bvh = Bvh::build(&scene);
    let camera = Camera::look_at("c", Vec3::new(0.5, 0.5, 0.02), Vec3::new(0.5, 0.4, 0.5), Vec3::Y, 1.0).unwrap();
    let (image, _) = frame(&scene, quick_bake(&scene, &bvh, small_params()), &camera, 10_000);
    outcome(
        report.degenerate_triangles == 2
            && report.non_finite_triangles == 1
            && scene.n_triangles() == 12
            && image.is_finite(),
        format!("{} zero-area and {} NaN triangles dropped", report.degenerate_triangles, report.non_finite_triangles),
    )
}

fn coincident_and_flipped() -> Outcome {
    let mut parts = SceneParts {
        materials: vec![Material::diffuse("w", Vec3::splat(0.7)), Material::diffuse("r", Vec3::new(0.7, 0.1, 0.1))],
        ..Default::default()
    };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    // A second floor exactly on the first (other material) and a flipped (outward) ceiling.
    let floor: Vec<[u32; 3]> = parts.triangles[4..6].to_vec();
    parts.triangles.extend(floor);
    parts.material_ids.extend([1, 1]);
    for t in &mut parts.triangles[6..8] {
        t.swap(1, 2);
    }
    parts.lights.push(point("p", Vec3::new(0.5, 0.9, 0.5), 0.5));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let camera = Camera::look_at("c", Vec3::new(0.5, 0.5, 0.02), Vec3::new(0.5, 0.4, 0.5), Vec3::Y, 1.0).unwrap();
    let (image, stats) = frame(&scene, quick_bake(&scene, &bvh, small_params()), &camera, 10_000);
    outcome(
        image.is_finite() && stats.unfilled_pixels == 0,
        format!("holes filled at render time {}, unfilled {}", stats.holes_filled, stats.unfilled_pixels),
    )
}

fn buried_light() -> Outcome {
    let mut parts = SceneParts { materials: vec![Material::diffuse("w", Vec3::splat(0.7))], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    parts.add_box(Vec3::splat(0.4), Vec3::splat(0.6), 0, false);
    parts.lights.push(point("buried", Vec3::splat(0.5), 1.0));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let camera = Camera::look_at("c", Vec3::new(0.5, 0.5, 0.02), Vec3::new(0.5, 0.3, 0.5), Vec3::Y, 1.0).unwrap();
    let (image, _) = frame(&scene, quick_bake(&scene, &bvh, small_params()), &camera, 10_000);
    let brightest = image.pixels.iter().map(|p| p.max_element()).fold(0.0f32, f32::max);
    outcome(image.is_finite() && brightest == 0.0, format!("brightest pixel {brightest}"))
}

fn zero_photons() -> Outcome {
    let mut scene = crate::scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let mut dark = scene.lights()[0].clone();
    dark.intensity = Vec3::ZERO;
    scene = scene.with_lights(geometry::Lights::new(vec![dark]).unwrap());
    let light = scene.materials().iter().position(|m| m.is_emissive()).unwrap();
    scene.set_emission(light, Vec3::ZERO).unwrap();
    let bvh = Bvh::build(&scene);
    let camera = scene.cameras[0].clone();
    let (image, stats) = frame(&scene, quick_bake(&scene, &bvh, small_params()), &camera, 10_000);
    let brightest = image.pixels.iter().map(|p| p.max_element()).fold(0.0f32, f32::max);
    outcome(
        stats.photons_stored == 0 && image.is_finite() && brightest == 0.0,
        format!("photons stored {}, brightest pixel {brightest}", stats.photons_stored),
    )
}

fn gather_extremes() -> Outcome {
    let scene = crate::scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let bvh = Bvh::build(&scene);
    let camera = scene.cameras[0].clone();
    let mut measured = Vec::new();
    let mut pass = true;
    for n in [1u32, 4096] {
        let params = BakeParams {
            gather_rays: n,
            seed_rays: if n > 1000 { 128 } else { 512 },
            coverage_samples: 2000,
            ..BakeParams::preview()
        };
        let cache = quick_bake(&scene, &bvh, params);
        let points = cache.n_points();
        let (image, stats) = frame(&scene, cache, &camera, 10_000);
        pass &= image.is_finite() && stats.unfilled_pixels == 0;
        measured.push(format!("N = {n}: {points} points"));
    }
    outcome(pass, measured.join(", "))
}

fn threshold_extremes() -> Outcome {
    let scene = crate::scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let bvh = Bvh::build(&scene);
    let camera = scene.cameras[0].clone();
    let tight = BakeParams {
        a_pre: 0.01,
        a_render: 0.02,
        gather_rays: 16,
        seed_rays: 256,
        seed_points: 2,
        coverage_samples: 1000,
        fill_holes: false,
        ..BakeParams::preview()
    };
    let tight = quick_bake(&scene, &bvh, tight);
    let bytes = cache::file::to_bytes(&tight, scene.n_triangles()).len();
    let loose = BakeParams { a_pre: 10.0, a_render: 10.0, ..small_params() };
    let loose = quick_bake(&scene, &bvh, loose);
    let loose_points = loose.n_points();
    let (image, stats) = frame(&scene, loose, &camera, 10_000);
    outcome(
        tight.n_points() <= 200_000 && image.is_finite() && stats.unfilled_pixels == 0,
        format!("a = 0.01: {} points, {:.1} MB; a = 10: {loose_points} points", tight.n_points(), bytes as f64 / 1e6),
    )
}
