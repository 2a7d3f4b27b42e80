//! Photon maps checked against closed forms: emitted flux, a point light over a plane, the
//! white furnace; and the stiff cases (albedo 0.99, a light touching a wall, an enclosed
//! light, no lights, NaN lights), determinism across thread counts.

use geometry::{Bvh, Light, LightKind, Lights, Material, NonFinitePolicy, Scene, SceneParts, Specular, SpotCone};
use glam::Vec3;
use photons::{CausticStatus, Emission, EmitError, PhotonMap, PhotonParams};
use std::f32::consts::PI;

fn point_light(position: Vec3, intensity: f32) -> Light {
    Light { name: "point".into(), intensity: Vec3::splat(intensity), kind: LightKind::Point { position } }
}

fn furnace(albedo: f32) -> Scene {
    let mut parts =
        SceneParts { materials: vec![Material::diffuse("wall", Vec3::splat(albedo))], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    parts.lights.push(point_light(Vec3::new(0.31, 0.52, 0.47), 1.0));
    Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0
}

#[test]
fn box_normals_point_inwards() {
    let scene = furnace(0.5);
    for t in 0..scene.n_triangles() as u32 {
        let p = scene.surface_point(t, 0.3, 0.3);
        assert!(p.geometric_normal.dot(Vec3::splat(0.5) - p.position) > 0.0, "triangle {t}");
    }
}

/// Every light kind at once: the flux of all emitted photons adds up to the lights' power.
#[test]
fn emitted_flux_equals_light_power() {
    let scene = geometry::builtin_scene("cornell-spheres").unwrap();
    let lights = Lights::new(vec![
        point_light(Vec3::new(0.2, 0.3, 0.2), 0.7),
        Light {
            name: "spot".into(),
            intensity: Vec3::new(1.0, 2.0, 3.0),
            kind: LightKind::Spot {
                position: Vec3::new(0.3, 0.5, 0.3),
                direction: -Vec3::Y,
                cone: SpotCone { inner_cone: 0.2, outer_cone: 0.6 },
            },
        },
        Light {
            name: "sun".into(),
            intensity: Vec3::splat(2.0),
            kind: LightKind::Directional { direction: Vec3::new(0.1, -1.0, 0.2).normalize() },
        },
    ])
    .unwrap();
    let bvh = Bvh::build(&scene);
    for n in [1_000usize, 33_333] {
        let emission = Emission::plan(&scene, &lights, n).unwrap();
        assert_eq!(emission.n_photons(), n);
        let mut total = glam::DVec3::ZERO;
        for i in 0..n {
            let mut rng = geometry::sampling::Rng::for_index(7, i as u64);
            let photon = emission.emit(&scene, &bvh, i, &mut rng);
            assert!(photon.ray.direction.is_normalized() && photon.flux.is_finite());
            total += photon.flux.as_dvec3();
        }
        let expected = (emission.total_power - emission.unrepresented_power).as_dvec3();
        assert!(((total - expected) / expected).abs().max_element() < 1e-5, "n = {n}: {total} vs {expected}");
        assert_eq!(emission.unrepresented_power, Vec3::ZERO);
    }
    // The power the plan adds up: 4πI, I·∫falloff, E·πR², π·L_e·A.
    let cone = SpotCone { inner_cone: 0.2, outer_cone: 0.6 };
    let radius = 0.5 * scene.bounds().extent();
    let area: Vec3 = scene.emitters().iter().map(|e| e.radiance * PI * e.area).sum();
    let expected = Vec3::splat(0.7 * 4.0 * PI)
        + Vec3::new(1.0, 2.0, 3.0) * cone.solid_angle()
        + Vec3::splat(2.0 * PI * radius * radius)
        + area;
    let planned = Emission::plan(&scene, &lights, 10).unwrap().total_power;
    assert!(((planned - expected) / expected).abs().max_element() < 1e-5);
}

/// A point light of intensity I at height h over a black plane: E(x) = I·h / (h² + x²)^{3/2}.
/// Fixed-radius estimates on rings of 16 disjoint disks at x = h/2, h, 2h.
fn plane_errors(emitted: usize) -> Vec<f32> {
    let h = 1.0f32;
    let mut parts = SceneParts { materials: vec![Material::diffuse("black", Vec3::ZERO)], ..Default::default() };
    parts.positions = vec![
        Vec3::new(-100.0, 0.0, -100.0),
        Vec3::new(100.0, 0.0, -100.0),
        Vec3::new(100.0, 0.0, 100.0),
        Vec3::new(-100.0, 0.0, 100.0),
    ];
    parts.triangles = vec![[0, 2, 1], [0, 3, 2]];
    parts.material_ids = vec![0, 0];
    parts.lights.push(point_light(Vec3::new(0.0, h, 0.0), 1.0));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted, ..Default::default() }).unwrap();
    // Half the photons go down and land once; the others escape.
    let stored = map.report.stored_global as f32 / emitted as f32;
    assert!((stored - 0.5).abs() < 0.01, "{stored}");
    let r = 0.05f32;
    let mut errors = Vec::new();
    for x in [0.5f32, 1.0, 2.0] {
        let exact = h / (h * h + x * x).powf(1.5);
        let mut ring = 0.0;
        for k in 0..16 {
            let angle = 2.0 * PI * k as f32 / 16.0;
            let p = Vec3::new(x * angle.cos(), 0.0, x * angle.sin());
            let flux: Vec3 =
                map.global.within_radius(p, Vec3::Y, r, 0.7).iter().map(|&(_, i)| map.global.photon(i).flux).sum();
            let e = flux.x / (PI * r * r);
            errors.push((e - exact) / exact);
            ring += e / 16.0;
        }
        let ring_error = (ring - exact) / exact;
        if emitted >= 2_000_000 {
            assert!(ring_error.abs() < 0.03, "x = {x}: estimate {ring}, exact {exact}, error {ring_error}");
        }
    }
    errors
}

#[test]
fn point_light_over_a_plane_matches_the_closed_form_and_converges() {
    let mean_abs = |e: &[f32]| e.iter().map(|x| x.abs()).sum::<f32>() / e.len() as f32;
    let coarse = mean_abs(&plane_errors(125_000));
    let fine = mean_abs(&plane_errors(2_000_000));
    // 16× the photons: the noise of each disk falls about 4×.
    assert!(fine < 0.5 * coarse, "mean |error| {coarse} at 125k photons, {fine} at 2M");
}

/// The white furnace: in a closed diffuse box of albedo ρ, every photon is stored at each
/// bounce with unchanged flux, so the stored flux per area is Φ / (A (1 − ρ)).
fn furnace_error(albedo: f32, emitted: usize) -> (f32, photons::PhotonReport) {
    let scene = furnace(albedo);
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted, ..Default::default() }).unwrap();
    let area = scene.surface_area();
    let phi = 4.0 * PI;
    let expected = phi / (area * (1.0 - albedo));
    let measured = map.global.total_flux().x / area;
    assert_eq!(map.report.paths.escaped, 0, "the box is closed");
    // The estimate at a wall point is finite and positive.
    let e = map.irradiance(Vec3::new(0.5, 0.0, 0.5), Vec3::Y);
    assert!(e.is_finite() && e.x > 0.0);
    ((measured - expected) / expected, map.report)
}

#[test]
fn white_furnace() {
    for albedo in [0.5f32, 0.9] {
        let (error, report) = furnace_error(albedo, 100_000);
        assert!(error.abs() < 0.02, "ρ = {albedo}: relative error {error}");
        assert_eq!(report.paths.truncated_paths, 0);
    }
    // The stiff case: ~100 bounces per path on average.
    let (error, report) = furnace_error(0.99, 100_000);
    let mean_bounces = report.paths.bounces as f64 / report.emitted as f64;
    eprintln!(
        "white furnace ρ = 0.99: relative error {error:+.4}, mean bounces {mean_bounces:.1} (expected ρ/(1−ρ) = 99), \
         longest path {}, truncated paths {} carrying {:.3e} W",
        report.paths.max_bounces, report.paths.truncated_paths, report.paths.truncated_flux.x
    );
    assert!(error.abs() < 0.05, "ρ = 0.99: relative error {error}");
    assert!((mean_bounces - 99.0).abs() < 3.0, "{mean_bounces}");
}

/// A bounce cap that bites is reported, with the flux it stopped.
#[test]
fn bounce_cap_is_reported() {
    let scene = furnace(0.9);
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(
        &scene,
        scene.lights(),
        &bvh,
        &PhotonParams { emitted: 20_000, max_bounces: 3, ..Default::default() },
    )
    .unwrap();
    let p = &map.report.paths;
    // P(path survives 3 bounces) = 0.9³ ≈ 0.73.
    let fraction = p.truncated_paths as f32 / 20_000.0;
    assert!((fraction - 0.729).abs() < 0.02, "{fraction}");
    assert!(p.truncated_flux.x > 0.0);
}

#[test]
fn light_touching_a_wall() {
    // 1e-3 of the box size from the floor, walls black: every photon lands exactly once.
    let mut parts = SceneParts { materials: vec![Material::diffuse("black", Vec3::ZERO)], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    parts.lights.push(point_light(Vec3::new(0.5, 1e-3, 0.5), 1.0));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 50_000, ..Default::default() })
        .unwrap();
    assert_eq!(map.report.stored_global, 50_000);
    assert!((map.global.total_flux().x - 4.0 * PI).abs() < 1e-3);
    // Half the power lands right under the light.
    let under = map.irradiance(Vec3::new(0.5, 0.0, 0.5), Vec3::Y);
    assert!(under.is_finite() && under.x > 0.0);
}

#[test]
fn enclosed_light_stays_inside() {
    // A point light inside a small closed grey box inside a big white room: no photon escapes
    // the small box, nothing lands on the room.
    let mut parts = SceneParts {
        materials: vec![Material::diffuse("grey", Vec3::splat(0.5)), Material::diffuse("white", Vec3::splat(0.8))],
        ..Default::default()
    };
    parts.add_box(Vec3::splat(0.4), Vec3::splat(0.6), 0, false);
    parts.add_box(Vec3::ZERO, Vec3::ONE, 1, true);
    parts.lights.push(point_light(Vec3::splat(0.5), 1.0));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 20_000, ..Default::default() })
        .unwrap();
    assert!(map.report.stored_global >= 20_000);
    for i in 0..map.global.len() as u32 {
        let p = map.global.photon(i).position;
        assert!(
            p.cmpge(Vec3::splat(0.4 - 1e-4)).all() && p.cmple(Vec3::splat(0.6 + 1e-4)).all(),
            "photon escaped to {p}"
        );
    }
    assert_eq!(map.irradiance(Vec3::new(0.5, 0.0, 0.5), Vec3::Y), Vec3::ZERO);
}

#[test]
fn no_lights_is_a_clear_error_and_bad_lights_are_refused() {
    let mut parts = SceneParts { materials: vec![Material::diffuse("white", Vec3::ONE)], ..Default::default() };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let err = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams::default()).unwrap_err();
    assert_eq!(err, EmitError::NoLights);
    assert!(err.to_string().contains("no light"));
    // A light moved to NaN after loading cannot even be handed over.
    let err = Lights::new(vec![point_light(Vec3::new(f32::NAN, 0.5, 0.5), 1.0)]).unwrap_err();
    assert!(err.to_string().contains("position NaN") || err.to_string().contains("not finite"), "{err}");
    // A dark light gives an empty, finite map.
    let dark = Lights::new(vec![point_light(Vec3::splat(0.5), 0.0)]).unwrap();
    let map = PhotonMap::build(&scene, &dark, &bvh, &PhotonParams::default()).unwrap();
    assert_eq!(map.report.stored_global, 0);
    assert_eq!(map.irradiance(Vec3::new(0.5, 0.0, 0.5), Vec3::Y), Vec3::ZERO);
}

#[test]
fn caustic_map_only_for_specular_scenes() {
    let scene = geometry::builtin_scene("cornell-spheres").unwrap();
    let bvh = Bvh::build(&scene);
    let map =
        PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 5_000, ..Default::default() }).unwrap();
    assert_eq!(map.report.caustic, CausticStatus::SkippedNoSpecular);
    assert!(map.caustic.is_none());

    // A mirror wall (z = 0) beside a point light: light it reflects onto the room is a caustic.
    let mut parts = SceneParts {
        materials: vec![
            Material::diffuse("white", Vec3::splat(0.5)),
            Material { specular: Specular::Mirror, ..Material::diffuse("mirror", Vec3::splat(0.9)) },
        ],
        ..Default::default()
    };
    parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
    parts.material_ids[0] = 1;
    parts.material_ids[1] = 1;
    parts.lights.push(point_light(Vec3::splat(0.5), 1.0));
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    assert!(scene.has_specular());
    let bvh = Bvh::build(&scene);
    let map = PhotonMap::build(&scene, scene.lights(), &bvh, &PhotonParams { emitted: 20_000, ..Default::default() })
        .unwrap();
    assert_eq!(map.report.caustic, CausticStatus::Built);
    assert!(map.report.stored_caustic > 10_000, "{}", map.report.stored_caustic);
    // No photon is stored on the mirror itself.
    let on_mirror = (0..map.global.len() as u32).filter(|&i| map.global.photon(i).position.z == 0.0).count();
    assert_eq!(on_mirror, 0);
    // The light is inside the mirror's sphere: the caustic pass cannot aim, and its photons,
    // split, carry the caustic flux the main pass's do.
    let main_pass = PhotonParams { emitted: 400_000, caustic_candidates: 0, ..Default::default() };
    let main_pass = PhotonMap::build(&scene, scene.lights(), &bvh, &main_pass).unwrap();
    let (split, main) = (map.caustic.as_ref().unwrap().total_flux(), main_pass.caustic.as_ref().unwrap().total_flux());
    let relative = ((split - main).abs() / main).max_element();
    assert!(relative < 0.03, "caustic flux {split} (split) against {main} (main pass)");
}

/// The caustic pass (photons aimed at the mirrors and glass, traced on only when their first
/// hit is specular) carries the caustic flux the main pass carries — the same light, by more
/// photons — and is the same on one and two threads. Scene c: a mirror and a glass sphere under the Cornell area light.
#[test]
fn caustic_pass_carries_the_main_pass_caustic_flux() {
    let scene = geometry::builtin_scene("cornell-specular").unwrap();
    let bvh = Bvh::build(&scene);
    let build = |candidates: usize, threads: usize| {
        let params = PhotonParams { emitted: 200_000, caustic_candidates: candidates, ..Default::default() };
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| PhotonMap::build(&scene, scene.lights(), &bvh, &params).unwrap())
    };
    let (main, pass) = (build(0, 2), build(20_000, 2));
    let (main_flux, pass_flux) =
        (main.caustic.as_ref().unwrap().total_flux(), pass.caustic.as_ref().unwrap().total_flux());
    assert!(
        pass.report.stored_caustic > 2 * main.report.stored_caustic / 3,
        "{} vs {}",
        pass.report.stored_caustic,
        main.report.stored_caustic
    );
    let relative = (pass_flux - main_flux).abs() / main_flux;
    assert!(relative.max_element() < 0.05, "caustic flux {pass_flux} (pass) vs {main_flux} (main)");
    // The global map is the main pass's either way.
    assert_eq!(main.global.total_flux(), pass.global.total_flux());
    let one = build(20_000, 1);
    assert_eq!(one.caustic.as_ref().unwrap().total_flux(), pass_flux);
    assert_eq!(one.report.stored_caustic, pass.report.stored_caustic);
}

#[test]
fn photon_map_is_identical_for_one_and_two_threads() {
    let scene = geometry::builtin_scene("cornell-spheres").unwrap();
    let bvh = Bvh::build(&scene);
    let params = PhotonParams { emitted: 30_000, ..Default::default() };
    let build = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| PhotonMap::build(&scene, scene.lights(), &bvh, &params).unwrap())
    };
    let (one, two) = (build(1), build(2));
    assert_eq!(one.global.len(), two.global.len());
    for i in 0..one.global.len() as u32 {
        assert_eq!(one.global.photon(i), two.global.photon(i), "photon {i}");
    }
    assert_eq!(one.report.paths, two.report.paths);
}

/// A raised cancel flag gives up the build; a lowered one builds the same map as `build`.
#[test]
fn a_cancelled_build_gives_up() {
    let scene = furnace(0.5);
    let bvh = Bvh::build(&scene);
    let params = PhotonParams { emitted: 20_000, ..Default::default() };
    let raised = std::sync::atomic::AtomicBool::new(true);
    let map = PhotonMap::build_cancellable(&scene, scene.lights(), &bvh, &params, None, Some(&raised)).unwrap();
    assert!(map.is_none());
    let lowered = std::sync::atomic::AtomicBool::new(false);
    let map =
        PhotonMap::build_cancellable(&scene, scene.lights(), &bvh, &params, None, Some(&lowered)).unwrap().unwrap();
    let plain = PhotonMap::build(&scene, scene.lights(), &bvh, &params).unwrap();
    assert_eq!(map.report.stored_global, plain.report.stored_global);
    let p = Vec3::new(0.5, 0.0, 0.5);
    assert_eq!(map.irradiance(p, Vec3::Y), plain.irradiance(p, Vec3::Y));
}

fn same_photons(a: &photons::PhotonGrid, b: &photons::PhotonGrid) -> bool {
    a.len() == b.len() && (0..a.len() as u32).all(|i| a.photon(i) == b.photon(i))
}

/// A rebuild for lights of which one moved takes the photons of the others (here the area
/// light, in the main and the caustic pass) from the previous map, and equals a fresh build
/// for the new lights photon for photon; a moved object, or other parameters, reuse nothing.
#[test]
fn a_rebuild_reuses_the_photons_of_the_lights_that_stayed() {
    let mut scene = geometry::builtin_scene("cornell-specular").unwrap();
    let bvh = Bvh::build(&scene);
    let params = PhotonParams { emitted: 20_000, caustic_candidates: 40_000, ..Default::default() };
    let bulb = |x: f32| Lights::new(vec![point_light(Vec3::new(x, 0.45, 0.3), 0.05)]).unwrap();
    let before = PhotonMap::build(&scene, &bulb(0.2), &bvh, &params).unwrap();
    let rebuilt =
        PhotonMap::build_cancellable(&scene, &bulb(0.3), &bvh, &params, Some(&before), None).unwrap().unwrap();
    let fresh = PhotonMap::build(&scene, &bulb(0.3), &bvh, &params).unwrap();
    assert_eq!(before.report.photons_reused, 0);
    assert!(same_photons(&rebuilt.global, &fresh.global));
    assert!(same_photons(rebuilt.caustic.as_ref().unwrap(), fresh.caustic.as_ref().unwrap()));
    assert_eq!(rebuilt.report.paths, fresh.report.paths);
    // The area light's share of both passes (43% of the power here), not the bulb's photons:
    // the same bulb again reuses every photon.
    let (reused, all) = (rebuilt.report.photons_reused, params.emitted + params.caustic_candidates);
    assert!(reused > all / 3 && reused < all / 2, "{reused} of {all}");
    let again = PhotonMap::build_cancellable(&scene, &bulb(0.3), &bvh, &params, Some(&rebuilt), None).unwrap().unwrap();
    assert_eq!(again.report.photons_reused, params.emitted + params.caustic_candidates);
    assert!(same_photons(&again.global, &fresh.global));

    let other_seed = PhotonParams { seed: 5, ..params.clone() };
    let reseeded = PhotonMap::build_cancellable(&scene, &bulb(0.3), &bvh, &other_seed, Some(&fresh), None);
    assert_eq!(reseeded.unwrap().unwrap().report.photons_reused, 0);
    let pose = geometry::Pose { translation: Vec3::new(0.0, 0.0, 0.01), ..scene.objects()[1].pose };
    scene.set_pose(1, pose).unwrap();
    let bvh = Bvh::build(&scene);
    let moved = PhotonMap::build_cancellable(&scene, &bulb(0.3), &bvh, &params, Some(&fresh), None).unwrap().unwrap();
    assert_eq!(moved.report.photons_reused, 0);
}

/// A rebuild with another caustic seed traces an independent caustic pass of the same light
/// — its own photons, the same flux within their noise — and takes everything else from the
/// previous map: the main photons, and the global grid itself (shared, not built again).
/// Going back to the first seed gives the first caustic map, photon for photon. Scene c.
#[test]
fn another_caustic_seed_traces_only_an_independent_caustic_map() {
    let scene = geometry::builtin_scene("cornell-specular").unwrap();
    let bvh = Bvh::build(&scene);
    let params = PhotonParams { emitted: 20_000, caustic_candidates: 20_000, ..Default::default() };
    let first = PhotonMap::build(&scene, scene.lights(), &bvh, &params).unwrap();
    let build = |seed: u64, previous: &PhotonMap| {
        let params = PhotonParams { caustic_seed: seed, ..params.clone() };
        PhotonMap::build_cancellable(&scene, scene.lights(), &bvh, &params, Some(previous), None).unwrap().unwrap()
    };
    let second = build(1, &first);
    assert!(std::sync::Arc::ptr_eq(&first.global, &second.global), "the global grid is shared");
    assert_eq!(second.report.photons_reused, params.emitted);
    assert!(first.has_caustic_pass() && second.has_caustic_pass());
    let (a, b) = (first.caustic.as_ref().unwrap(), second.caustic.as_ref().unwrap());
    let differing = (0..a.len().min(b.len()) as u32).filter(|&i| a.photon(i) != b.photon(i)).count();
    assert!(differing > a.len() * 9 / 10, "{differing} of {} caustic photons differ", a.len());
    let relative = ((a.total_flux() - b.total_flux()).abs() / a.total_flux()).max_element();
    assert!(relative < 0.05, "caustic flux {} against {}", b.total_flux(), a.total_flux());

    let back = build(0, &second);
    let c = back.caustic.as_ref().unwrap();
    assert_eq!(c.len(), a.len());
    assert!((0..a.len() as u32).all(|i| a.photon(i) == c.photon(i)));
    assert!(std::sync::Arc::ptr_eq(&first.global, &back.global));
}
