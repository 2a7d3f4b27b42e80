//! Frames end to end: the baked file, the relight identity through the renderer, and what
//! each kind of frame does (checked through its statistics, not timings).

use glam::Vec3;
use render::Change;
use tests::*;

/// bake → write → load → render equals rendering from the in-memory cache, bit for bit.
#[test]
fn rendering_from_the_file_equals_rendering_from_memory() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (_, cache) = bake(&scene);
    let dir = temp_dir("file");
    let path = dir.join("a.relume");
    cache::file::save(&cache, &scene, &path).unwrap();
    let loaded = cache::file::load(&path, &scene).unwrap();
    let mut from_memory = renderer(&scene, cache);
    let mut from_file = renderer(&scene, loaded);
    let camera = camera(&scene);
    from_memory.render(&camera, scene.lights()).unwrap();
    from_file.render(&camera, scene.lights()).unwrap();
    assert!(from_memory.image().is_finite());
    assert_eq!(from_memory.image(), from_file.image());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Moving the light: the frame from the relit cache equals a frame rendered from the same
/// placement with every gather ray traced anew under the moved light.
#[test]
fn relit_frame_equals_freshly_gathered_frame() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (bvh, cache) = bake(&scene);
    let fresh_cache = cache.regather(&scene, &bvh);
    let camera = camera(&scene);
    let moved = scene
        .lights()
        .with_changed(0, |l| l.kind = geometry::LightKind::Point { position: Vec3::new(0.1, 0.3, 0.45) })
        .unwrap();

    let mut relit = renderer(&scene, cache);
    relit.render(&camera, scene.lights()).unwrap();
    let before = relit.image().clone();
    let stats = relit.render(&camera, &moved).unwrap();
    assert_eq!(stats.change, Some(Change::Lights));
    assert!(stats.cache_points_relit > 0);

    let mut fresh = renderer(&scene, fresh_cache);
    fresh.render(&camera, &moved).unwrap();
    // The relit frame's view stayed, so its edges are resolved; the fresh one's as well.
    assert!(fresh.resolve_edges() > 0);
    assert_eq!(relit.image(), fresh.image());
    assert_ne!(relit.image(), &before, "the light did move");
}

#[test]
fn each_kind_of_frame_does_only_its_work() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (_, cache) = bake(&scene);
    let mut r = renderer(&scene, cache);
    let a = camera(&scene);
    let mut b = a.clone();
    b.eye += Vec3::new(0.05, 0.02, 0.0);

    let first = r.render(&a, scene.lights()).unwrap();
    assert_eq!(first.change, Some(Change::First));
    assert!(first.photon_map_rebuilt && !first.gbuffer_reused);
    // The first frame resolves its edges; a camera move's does not (every camera move would
    // pay for it).
    assert!(first.edge_pixels > 1000, "{} edge pixels", first.edge_pixels);

    let camera_only = r.render(&b, scene.lights()).unwrap();
    assert_eq!(camera_only.change, Some(Change::Camera));
    assert_eq!((camera_only.edge_pixels, camera_only.edges_ms), (0, 0.0));
    assert!(!camera_only.photon_map_rebuilt, "a camera move does no photon work");
    assert_eq!(camera_only.photons_ms, 0.0);

    // Back to a view whose cache points are all lit: nothing to relight.
    let back = r.render(&a, scene.lights()).unwrap();
    assert_eq!(back.change, Some(Change::Camera));
    assert!(!back.photon_map_rebuilt);
    assert_eq!(back.cache_points_relit, 0);
    assert_eq!(back.holes_filled, 0);

    let moved = scene
        .lights()
        .with_changed(0, |l| l.kind = geometry::LightKind::Point { position: Vec3::new(0.2, 0.35, 0.2) })
        .unwrap();
    let light_only = r.render(&a, &moved).unwrap();
    assert_eq!(light_only.change, Some(Change::Lights));
    assert!(light_only.photon_map_rebuilt && light_only.gbuffer_reused);
    assert_eq!(light_only.gbuffer_ms, 0.0);
    // The view stays: its edges are found once and resolved in this frame and the next
    // light changes'.
    assert!(light_only.edge_pixels > 1000, "{} edge pixels", light_only.edge_pixels);
    let again = r.render(&a, scene.lights()).unwrap();
    assert_eq!(again.change, Some(Change::Lights));
    assert_eq!((again.edge_pixels, again.edges_ms), (light_only.edge_pixels, 0.0));
    let light_only = r.render(&a, &moved).unwrap();
    // Only what visible pixels use is relit.
    assert_eq!(light_only.cache_points_relit, light_only.cache_points_used);
    assert!(light_only.cache_points_used < r.cache().n_points());

    let nothing = r.render(&a, &moved).unwrap();
    assert_eq!(nothing.change, Some(Change::Nothing));
    assert!(!nothing.photon_map_rebuilt && nothing.cache_points_relit == 0);
    assert_eq!(nothing.unfilled_pixels, 0);
}

/// At rest, once the larger map is built, each pass of a scene with a caustic pass traces an
/// independent caustic map: the main photons and the global grid stay (the cache's lighting
/// reads only them), the caustic photons are new, and the mean holds every pass. Without
/// progressive caustics the map on screen stays. Scene c (a mirror and a glass sphere).
#[test]
fn passes_at_rest_average_independent_caustic_maps() {
    let scene = geometry::builtin_scene("cornell-specular").unwrap();
    let (_, cache) = bake(&scene);
    let a = camera(&scene);
    let caustic_photons = |r: &render::Renderer| {
        let c = r.photon_map().unwrap().caustic.as_ref().unwrap().clone();
        (0..c.len() as u32).map(|i| c.photon(i).position).collect::<Vec<_>>()
    };
    for progressive in [true, false] {
        let settings = render::RenderSettings { progressive_caustics: progressive, ..quick_settings() };
        let mut r = renderer_with(&scene, cache.clone(), settings);
        r.render(&a, scene.lights()).unwrap();
        r.refine_to(2);
        let (global, caustic) = (r.photon_map().unwrap().global.clone(), caustic_photons(&r));
        assert!(!caustic.is_empty());
        for subframes in [3, 4] {
            r.refine_to(subframes);
            let map = r.photon_map().unwrap();
            assert!(std::sync::Arc::ptr_eq(&global, &map.global), "the global grid stays");
            assert_eq!(caustic_photons(&r) != caustic, progressive, "{subframes} sub-frames");
        }
        assert_eq!(r.subframes(), 4);
    }
}

/// At rest the first refinement pass lights the frame from a map of `rest_photon_factor`
/// times the photons, whose indirect light replaces (not joins) the sub-frames lit by the
/// smaller map; a camera move keeps the larger map (no photon work), a light move goes back
/// to the moving frames' count, and the next larger map takes the unmoved lights' photons
/// from the one before.
#[test]
fn refinement_at_rest_lights_the_frame_with_more_photons() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (bvh, cache) = bake(&scene);
    let mut r = renderer(&scene, cache.clone());
    let (base, factor) = (r.settings().photons.emitted, r.settings().rest_photon_factor);
    assert!(factor > 1);
    let a = camera(&scene);
    r.render(&a, scene.lights()).unwrap();
    assert_eq!(r.photons_emitted(), base);
    let never = std::sync::atomic::AtomicBool::new(false);
    let pass = r.refine(&never).expect("a refinement pass");
    assert_eq!((pass.photons_emitted, r.photons_emitted()), (base * factor as usize, base * factor as usize));
    r.refine_to(4);
    let rested = r.indirect_image();

    // A renderer whose moving frames already use the larger map (nothing rebuilt at rest)
    // has the same jittered sub-frames 1–3 and a pixel-centre one lit by the larger map; the
    // rested frame's indirect light is the mean of those three alone (the smaller map's
    // centre sub-frame left out): (4 · mean of 4 − centre) / 3, pixel by pixel.
    let mut settings = r.settings().clone();
    settings.photons.emitted = base * factor as usize;
    settings.photons.filter = photons::Filter::Box; // the estimate of the map at rest
    settings.rest_photon_factor = 1;
    let mut big = renderer_with(&scene, cache, settings);
    big.render(&a, scene.lights()).unwrap();
    let centre = big.indirect_image();
    big.refine_to(4);
    let four = big.indirect_image();
    let scale = four.iter().map(|p| p.max_element()).fold(0.0f32, f32::max);
    for (i, ((got, all), c)) in rested.iter().zip(&four).zip(&centre).enumerate() {
        let want = (*all * 4.0 - *c) / 3.0;
        assert!((*got - want).abs().max_element() <= 1e-4 * scale, "pixel {i}: {got} vs {want}");
    }

    let mut b = a.clone();
    b.eye += Vec3::new(0.05, 0.02, 0.0);
    let camera_only = r.render(&b, scene.lights()).unwrap();
    assert!(!camera_only.photon_map_rebuilt);
    assert_eq!(r.photons_emitted(), base * factor as usize);
    let moved = scene
        .lights()
        .with_changed(0, |l| l.kind = geometry::LightKind::Point { position: Vec3::new(0.2, 0.35, 0.2) })
        .unwrap();
    r.render(&b, &moved).unwrap();
    assert_eq!(r.photons_emitted(), base);

    // The next pass at rest builds the larger map again, with the photons of the light that
    // did not move (the area light) taken from the larger map before: the same map as one
    // traced afresh under the moved lights, photon for photon.
    r.refine(&never).expect("a refinement pass");
    let map = r.photon_map().expect("rendered");
    let rest = &r.settings().photons;
    let params = photons::PhotonParams {
        emitted: rest.emitted * factor as usize,
        caustic_candidates: rest.caustic_candidates * factor as usize,
        filter: photons::Filter::Box,
        ..rest.clone()
    };
    let fresh = photons::PhotonMap::build(&scene, &moved, &bvh, &params).unwrap();
    assert!(0 < map.report.photons_reused && map.report.photons_reused < map.report.emitted);
    assert_eq!(map.global.len(), fresh.global.len());
    assert!((0..map.global.len() as u32).all(|i| map.global.photon(i) == fresh.global.photon(i)));
}

#[test]
fn no_pixel_is_left_without_indirect_light() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (_, cache) = bake(&scene);
    let mut r = renderer(&scene, cache);
    let stats = r.render(&camera(&scene), scene.lights()).unwrap();
    assert_eq!(stats.unfilled_pixels, 0);
    assert!(r.image().is_finite());
    // Every pixel that sees a surface is lit; the only black pixels are those that see past
    // the box's open front.
    let gbuffer = r.gbuffer().unwrap();
    let surfaces = gbuffer.pixels.iter().filter(|p| p.surface.is_some()).count();
    assert!(surfaces > 64 * 64 * 9 / 10);
    let dark = r
        .image()
        .pixels
        .iter()
        .zip(&gbuffer.pixels)
        .filter(|(l, g)| g.surface.is_some() && l.max_element() <= 0.0)
        .count();
    assert_eq!(dark, 0, "{dark} black pixels on surfaces");
}

/// Shadow refinement (without jitter) adds shadow samples and narrows the ratio filter: a
/// raised cancel flag changes nothing; passes accumulate to exactly what one pass of as many
/// samples per pixel gives (the same low-discrepancy samples), the filter narrows to the
/// pixel itself, and the direct light converges to a many-sample render; a new frame
/// starts over.
#[test]
fn shadow_refinement_converges_and_is_cancellable() {
    let scene = scene_a_with_bulb(Vec3::new(0.0, 1.5, 0.0));
    let (_, cache) = bake(&scene);
    let camera = camera(&scene);
    let settings = render::RenderSettings { jitter_refinement: false, ..quick_settings() };
    let with = |s: render::RenderSettings| renderer_with(&scene, cache.clone(), s);
    let mut renderer = with(settings.clone());
    renderer.render(&camera, scene.lights()).unwrap();
    let samples = settings.area_light_samples;
    let first = samples as f32 / (settings.moving_shadow_block * settings.moving_shadow_block) as f32;
    assert_eq!(renderer.area_samples_per_pixel(), first);
    let one_pass = renderer.direct_image();

    let cancel = std::sync::atomic::AtomicBool::new(true);
    assert!(renderer.refine(&cancel).is_none());
    assert_eq!(renderer.direct_image(), one_pass, "a cancelled pass must change nothing");
    cancel.store(false, std::sync::atomic::Ordering::Relaxed);
    // The reference: every pixel's own ratio from 4096 samples (filter radius 0).
    let exact = {
        let mut r =
            with(render::RenderSettings { area_light_samples: 4096, moving_shadow_block: 1, ..settings.clone() });
        r.render(&camera, scene.lights()).unwrap();
        assert_eq!(r.shadow_filter_radius(), 0);
        r.direct_image()
    };
    let error = |d: &[Vec3]| d.iter().zip(&exact).map(|(a, b)| (*a - *b).length_squared() as f64).sum::<f64>();
    let mut errors = vec![error(&one_pass)];
    let passes = 256 / samples;
    for pass in 1..=passes {
        let r = renderer.refine(&cancel).expect("the scene has an area light");
        assert_eq!(r.area_samples_per_pixel, first + (pass * samples) as f32);
        assert_eq!(r.subframes, 1 + pass);
        if pass.is_power_of_two() {
            errors.push(error(&renderer.direct_image()));
        }
    }
    assert!(renderer.image().is_finite());
    assert_eq!(renderer.shadow_filter_radius(), 0);
    // The error falls as samples accumulate and the filter narrows.
    assert!(errors.windows(2).all(|w| w[1] < 1.05 * w[0]), "the error must keep falling: {errors:?}");
    assert!(
        errors[errors.len() - 1] < 0.02 * errors[0],
        "256 samples should be near the 4096-sample reference: {errors:?}"
    );

    // Accumulated passes are one pass of as many samples: the same samples (sample j of a
    // pixel is the same point whichever pass draws it), summed in another order.
    let mut one_go =
        with(render::RenderSettings { area_light_samples: 256, moving_shadow_block: 1, ..settings.clone() });
    one_go.render(&camera, scene.lights()).unwrap();
    let mut in_passes = with(render::RenderSettings { moving_shadow_block: 1, ..settings.clone() });
    in_passes.render(&camera, scene.lights()).unwrap();
    in_passes.refine_to(256 / samples);
    assert_eq!(in_passes.area_samples_per_pixel(), 256.0);
    let largest = one_go
        .direct_image()
        .iter()
        .zip(in_passes.direct_image())
        .map(|(a, b)| ((*a - b).abs().max_element() / a.max_element().max(1e-6)) as f64)
        .fold(0.0, f64::max);
    assert!(largest < 1e-4, "256 samples in passes differ from one pass of 256 by {largest}");

    // A camera move starts over, carrying the shadow samples of the surfaces both views see
    // (at most `shadow_history` per pixel): the moved frame is closer to the converged
    // shadows than a frame without them.
    let mut moved = camera.clone();
    moved.eye += Vec3::new(0.05, 0.0, 0.0);
    renderer.render(&moved, scene.lights()).unwrap();
    assert_eq!(renderer.subframes(), 1);
    let carried = renderer.area_samples_per_pixel();
    assert!(
        carried > first + 0.5 * settings.shadow_history as f32 && carried <= first + settings.shadow_history as f32,
        "{carried} samples per pixel after the move"
    );
    let mut forgetful = with(render::RenderSettings { shadow_history: 0, ..settings.clone() });
    forgetful.render(&camera, scene.lights()).unwrap();
    forgetful.refine_to(1 + passes);
    forgetful.render(&moved, scene.lights()).unwrap();
    assert_eq!(forgetful.area_samples_per_pixel(), first);
    let exact_moved = {
        let mut r =
            with(render::RenderSettings { area_light_samples: 4096, moving_shadow_block: 1, ..settings.clone() });
        r.render(&moved, scene.lights()).unwrap();
        r.direct_image()
    };
    let error = |d: &[Vec3]| d.iter().zip(&exact_moved).map(|(a, b)| (*a - *b).length_squared() as f64).sum::<f64>();
    let (with_history, without) = (error(&renderer.direct_image()), error(&forgetful.direct_image()));
    eprintln!(
        "direct light after a 5 cm move, squared error: {with_history:.3e} with carried samples, {without:.3e} without"
    );
    assert!(with_history < 0.5 * without, "carried samples should help: {with_history} vs {without}");
}

/// Jittered refinement: each pass is a sub-frame of the box filter (the frame's primary
/// rays spread over the pixel), a cancelled pass changes nothing, a light-only move keeps
/// the area light's sub-frames and restarts the rest, and a camera move starts over.
#[test]
fn jittered_refinement_accumulates_subframes() {
    let scene = scene_a_with_bulb(Vec3::new(0.0, 1.5, 0.0));
    let (_, cache) = bake(&scene);
    let camera = camera(&scene);
    let mut renderer = renderer(&scene, cache);
    renderer.render(&camera, scene.lights()).unwrap();
    let centre = renderer.image().clone();
    let cancel = std::sync::atomic::AtomicBool::new(true);
    assert!(renderer.refine(&cancel).is_none());
    assert_eq!(*renderer.image(), centre, "a cancelled pass must change nothing");
    assert_eq!(renderer.subframes(), 1);
    cancel.store(false, std::sync::atomic::Ordering::Relaxed);
    for pass in 1..=7 {
        assert_eq!(renderer.refine(&cancel).unwrap().subframes, 1 + pass);
    }
    assert!(renderer.image().is_finite());
    assert_ne!(*renderer.image(), centre);
    let samples = renderer.area_samples_per_pixel();
    let lights = scene
        .lights()
        .with_changed(0, |l| l.kind = geometry::LightKind::Point { position: Vec3::new(0.1, 1.4, 0.0) })
        .unwrap();
    let stats = renderer.render(&camera, &lights).unwrap();
    assert_eq!(stats.area_direct_ms, 0.0, "a light-only move keeps the area light");
    assert_eq!(renderer.area_samples_per_pixel(), samples);
    assert_eq!(renderer.subframes(), 1);
    let mut moved = camera.clone();
    moved.eye += Vec3::new(0.05, 0.0, 0.0);
    renderer.render(&moved, &lights).unwrap();
    assert_eq!(renderer.subframes(), 1);
}

/// Anti-aliasing: along the area light's edge (pixels it partly covers), 64 jittered
/// sub-frames agree with the path tracer's box-filtered pixels, far better than the
/// pixel-centre frame, whose edge is a staircase of all-or-nothing pixels.
#[test]
fn jittered_edges_agree_with_the_reference_box_filter() {
    let scene = scene_a_with_bulb(Vec3::new(0.0, 1.5, 0.0));
    let (bvh, cache) = bake(&scene);
    let camera = camera(&scene);
    let size = 128;
    let settings = render::RenderSettings { width: size, height: size, ..quick_settings() };
    let mut renderer = renderer_with(&scene, cache, settings);
    renderer.render(&camera, scene.lights()).unwrap();
    let centre = renderer.image().clone();
    renderer.refine_to(64);
    let mut reference = render::pathtracer::Progressive::new(size, size);
    // Depth 1: emission seen only, so the reference converges at the edge in few samples.
    reference.refine(
        &scene,
        scene.lights(),
        &bvh,
        &camera,
        &render::pathtracer::PathSettings { max_depth: 1, ..Default::default() },
        256,
    );
    let reference = reference.image();
    // Edge pixels: partly covered in the reference (neither dark nor the full emission).
    let full = reference.pixels.iter().map(|p| p.max_element()).fold(0.0f32, f32::max);
    let edge: Vec<usize> = (0..reference.pixels.len())
        .filter(|&i| (0.1 * full..0.9 * full).contains(&reference.pixels[i].max_element()))
        .collect();
    assert!(edge.len() >= 16, "{} edge pixels", edge.len());
    let emission_error = |img: &render::Image| {
        edge.iter().map(|&i| ((img.pixels[i] - reference.pixels[i]).abs().max_element() / full) as f64).sum::<f64>()
            / edge.len() as f64
    };
    let (aliased, filtered) = (emission_error(&centre), emission_error(renderer.image()));
    eprintln!(
        "emitter edge, mean |error| / emission: centre {aliased:.3}, 64 sub-frames {filtered:.3} ({} pixels)",
        edge.len()
    );
    assert!(filtered < 0.35 * aliased && filtered < 0.1, "centre {aliased}, jittered {filtered}");
}

/// Moving objects: the frame after the move equals the frame a renderer makes from scratch
/// in the moved scene, from the same points with every gather ray traced anew — bit for bit,
/// after each of several moves (back and forth, the area light's panel too).
#[test]
fn moved_frame_equals_a_frame_of_the_regathered_cache() {
    use geometry::Pose;
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (_, cache) = bake(&scene);
    let camera = camera(&scene);
    let mut r = renderer(&scene, cache);
    r.render(&camera, scene.lights()).unwrap();
    let front = scene.find_object("front sphere").unwrap();
    let light = scene.find_object("light").unwrap();
    let shifted = |o: usize, by: Vec3| {
        let p = scene.objects()[o].pose;
        Pose { translation: p.translation + by, ..p }
    };
    let moves = [
        vec![(front, shifted(front, Vec3::new(0.1, 0.0, 0.0)))],
        vec![(light, shifted(light, Vec3::new(-0.1, 0.0, 0.05)))],
        vec![(front, scene.objects()[front].pose), (light, scene.objects()[light].pose)],
    ];
    for (m, poses) in moves.iter().enumerate() {
        let report = r.move_objects(poses).unwrap();
        assert!(report.rays_retraced > 0 && report.rays_retraced < report.rays_total, "{report:?}");
        // The cache the moves left, before the frame fills holes in it.
        let moved_scene = r.scene().clone();
        let fresh_cache = r.cache().regathered(&moved_scene, r.bvh());
        let stats = r.render(&camera, scene.lights()).unwrap();
        assert_eq!(stats.change, Some(Change::Objects));
        assert_eq!(stats.moved, Some(report));

        let mut fresh = renderer(&moved_scene, fresh_cache);
        fresh.render(&camera, scene.lights()).unwrap();
        // The moved frame's view stayed: its edges are resolved (after the first move, those
        // of the view before kept where the moves cannot reach them), as found afresh.
        assert_eq!(stats.edge_pixels, fresh.resolve_edges(), "move {m}");
        // The camera stayed: only the pixels whose rays the moves reach were traced again,
        // and the G-buffer is the one the moved scene gives.
        let pixels = r.gbuffer().unwrap().pixels.len();
        assert!(
            stats.pixels_retraced.is_some_and(|p| p > 0 && p < pixels / 2),
            "move {m}: {:?}",
            stats.pixels_retraced
        );
        assert!(r.gbuffer().unwrap().pixels == fresh.gbuffer().unwrap().pixels, "move {m}: the G-buffers differ");
        // ... and the pixels the moves cannot shadow kept their visibility of the bulb.
        assert!(stats.visibility_carried > pixels / 4, "move {m}: {} carried", stats.visibility_carried);
        assert!(r.image() == fresh.image(), "move {m}: the frames differ");
    }
}

/// A frame that cannot be made (no light left to emit photons) is an error that leaves the
/// frame on screen as it was: the next frame with the old lights has nothing to do.
#[test]
fn a_failed_frame_keeps_the_frame_on_screen() {
    let mut scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    for m in 0..scene.materials().len() {
        scene.set_emission(m, Vec3::ZERO).unwrap();
    }
    let (_, cache) = bake(&scene);
    let mut r = renderer(&scene, cache);
    let camera = camera(&scene);
    r.render(&camera, scene.lights()).unwrap();
    let before = r.image().clone();
    let mut moved = camera.clone();
    moved.eye += Vec3::new(0.02, 0.0, 0.0);
    assert!(matches!(r.render(&moved, &geometry::Lights::none()), Err(render::RenderError::Photons(_))));
    assert_eq!(r.image(), &before);
    let stats = r.render(&camera, scene.lights()).unwrap();
    assert_eq!(stats.change, Some(Change::Nothing));
    assert_eq!(r.image(), &before);
}

/// A camera move carries the light that does not depend on the view (indirect and unshadowed
/// area irradiance, punctual visibility) at the surfaces both views see: most pixels take it
/// over, and the frame agrees with one computed afresh from the same cache and shadow samples;
/// a light change carries no indirect light or visibility; with carrying off, nothing is
/// carried.
#[test]
fn a_camera_move_carries_what_does_not_depend_on_the_view() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (_, cache) = bake(&scene);
    let settings = render::RenderSettings { width: 128, height: 128, ..quick_settings() };
    let new = |cache, carry_shading| {
        let settings = render::RenderSettings { carry_shading, ..settings.clone() };
        renderer_with(&scene, cache, settings)
    };
    let (mut carrying, mut fresh) = (new(cache.clone(), true), new(cache, false));
    let orbit = render::Shots::orbit_camera(&scene, &camera(&scene), 9);
    let mut lights = scene.lights().clone();
    for (i, shot) in orbit.frames.iter().enumerate() {
        let mut cam = camera(&scene);
        shot.apply(i, &mut cam, &mut lights).unwrap();
        let (a, b) = (carrying.render(&cam, &lights).unwrap(), fresh.render(&cam, &lights).unwrap());
        assert_eq!((b.shading_carried, b.visibility_carried), (0, 0));
        if i == 0 {
            continue;
        }
        let seen = carrying.gbuffer().unwrap().pixels.iter().filter(|p| p.surface.is_some()).count();
        assert!(a.shading_carried * 2 > seen && a.visibility_carried * 2 > seen, "{a:?}");
        // The same cache (hole filling differs where pixels were carried) and no carrying:
        // the reference for this frame.
        let mut reference = new(carrying.cache().clone(), false);
        reference.render(&cam, &lights).unwrap();
        let (x, y) = (carrying.indirect_image(), reference.indirect_image());
        let sum = |v: &[Vec3]| v.iter().map(|l| l.element_sum() as f64).sum::<f64>();
        let (sx, sy) = (sum(&x), sum(&y));
        assert!((sx / sy - 1.0).abs() < 0.003, "indirect mean ratio {}", sx / sy);
        let d: f64 = x.iter().zip(&y).map(|(a, b)| (*a - *b).abs().element_sum() as f64).sum();
        // (2.2% measured with neighbour clamping, whose denser points near contacts make
        // the irradiance vary over shorter distances than a carried pixel's reprojection
        // error.)
        assert!(d / sy < 0.025, "mean |difference| {:.4} of the mean", d / sy);
        // Direct light: the punctual part is exact where visibility was carried (away from
        // shadow edges), and the shadow samples are the same in both renderers.
        let (x, y) = (carrying.direct_image(), fresh.direct_image());
        let d: f64 = x.iter().zip(&y).map(|(a, b)| (*a - *b).abs().element_sum() as f64).sum();
        assert!(d / sum(&y) < 0.01, "direct: mean |difference| {:.4} of the mean", d / sum(&y));
    }
    let moved = lights
        .with_changed(0, |l| l.kind = geometry::LightKind::Point { position: Vec3::new(0.2, 0.35, 0.2) })
        .unwrap();
    let mut cam = camera(&scene);
    cam.eye += Vec3::new(0.01, 0.0, 0.0);
    let both = carrying.render(&cam, &moved).unwrap();
    assert_eq!(both.change, Some(Change::CameraAndLights));
    assert_eq!(both.visibility_carried, 0);
    assert!(both.cache_points_used > 0, "indirect light is interpolated again");
}

/// Pixels of `r`'s last frame whose surface has no cache point usable at a_render.
fn hole_pixels(r: &render::Renderer) -> Vec<usize> {
    let (cache, a) = (r.cache(), r.cache().params().a_render);
    let gbuffer = r.gbuffer().unwrap();
    (0..gbuffer.pixels.len())
        .filter(|&i| {
            gbuffer.pixels[i].surface.is_some_and(|s| {
                let mut usable = false;
                cache.for_each_usable(s.position, s.shading_normal, a, |_, _| usable = true);
                !usable
            })
        })
        .collect()
}

/// A frame after a change leaves the holes its cache covers at the stand-in threshold to
/// the refinement passes: it gathers fewer points than a frame that fills every hole, its
/// deferred pixels are lit from the stand-in (none dark, the image's mean as the strict
/// frame's), and the passes at rest gather where they were.
#[test]
fn covered_holes_wait_for_the_pass_at_rest() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (_, cache) = bake(&scene);
    let camera = camera(&scene);
    let strict_settings = render::RenderSettings { defer_covered_holes: false, ..quick_settings() };
    let mut strict = renderer_with(&scene, cache.clone(), strict_settings);
    let mut deferring = renderer(&scene, cache);
    let filled = strict.render(&camera, scene.lights()).unwrap();
    let deferred = deferring.render(&camera, scene.lights()).unwrap();
    assert_eq!(filled.deferred_pixels, 0);
    assert!(deferred.deferred_pixels > 0, "the view has covered holes");
    assert!(deferred.holes_filled < filled.holes_filled);
    assert_eq!(deferred.unfilled_pixels, 0);
    let waiting = hole_pixels(&deferring);
    assert_eq!(waiting.len(), deferred.deferred_pixels);
    let indirect = deferring.indirect_image();
    assert!(waiting.iter().all(|&i| indirect[i].max_element() > 0.0), "stand-ins light the deferred pixels");
    let mean = |image: &[Vec3]| image.iter().map(|l| l.element_sum() as f64).sum::<f64>() / image.len() as f64;
    let ratio = mean(&indirect) / mean(&strict.indirect_image());
    assert!((ratio - 1.0).abs() < 0.01, "indirect mean ratio {ratio}");

    let points = deferring.cache().n_points();
    deferring.refine(&std::sync::atomic::AtomicBool::new(false)).unwrap();
    assert!(deferring.cache().n_points() > points, "the pass at rest gathers at its holes");
    // The passes gather at their own (jittered) holes; those cover most of the centres'.
    deferring.refine_to(4);
    let left = hole_pixels(&deferring).len();
    assert!(left * 3 <= waiting.len(), "{left} of {} holes left after 3 passes at rest", waiting.len());
}

/// A view with more holes than a pass may fill: every hole left waiting that some cache
/// point covers at the widest stand-in threshold is lit from it — also right after the
/// lights changed, when every point must be relit first.
#[test]
fn holes_past_the_budget_are_lit_from_relit_stand_ins() {
    let scene = scene_a_with_bulb(Vec3::new(0.3, 0.4, 0.3));
    let (_, cache) = bake(&scene);
    let settings = render::RenderSettings { max_new_points_per_pass: Some(1), ..quick_settings() };
    let mut r = renderer_with(&scene, cache, settings);
    let camera = camera(&scene);
    let moved = scene
        .lights()
        .with_changed(0, |l| l.kind = geometry::LightKind::Point { position: Vec3::new(0.1, 0.3, 0.45) })
        .unwrap();
    let mut near = camera.clone();
    near.eye += 0.3 * camera.forward;
    for (view, lights) in [(&camera, scene.lights()), (&near, &moved)] {
        let stats = r.render(view, lights).unwrap();
        assert!(stats.deferred_pixels > 0, "the budget leaves holes waiting");
        let widest = 2.0 * render::STAND_IN_THRESHOLD * r.cache().params().a_render;
        let (indirect, gbuffer) = (r.indirect_image(), r.gbuffer().unwrap());
        // (Emitters left out: a cache point in the gap between the Cornell light's panel and
        // the ceiling, whose rays all meet the panel's unlit back, has E = 0 and may stand
        // in for a pixel of the panel.)
        let dark_but_covered = gbuffer
            .pixels
            .iter()
            .zip(&indirect)
            .filter(|(px, _)| px.emitted == Vec3::ZERO)
            .filter(|(px, l)| {
                px.surface.is_some_and(|s| {
                    let mut covered = false;
                    r.cache().for_each_usable(s.position, s.shading_normal, widest, |_, _| covered = true);
                    covered && l.max_element() <= 0.0
                })
            })
            .count();
        assert_eq!(dark_but_covered, 0, "pixels with a stand-in left dark");
    }
}
