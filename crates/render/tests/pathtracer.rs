//! The reference path tracer against closed forms, and the photon-mapping renderer against
//! the path tracer on scene a.

use geometry::{Bvh, Camera, Light, LightKind, Material, NonFinitePolicy, Scene, SceneParts};
use glam::Vec3;
use render::pathtracer::{PathSettings, Progressive};
use std::f32::consts::PI;

/// The white furnace: a closed box whose walls all emit L_e (inwards) and reflect ρ has
/// L = L_e / (1 − ρ) everywhere inside.
#[test]
fn white_furnace() {
    for albedo in [0.5f32, 0.9] {
        let mut wall = Material::diffuse("wall", Vec3::splat(albedo));
        wall.emission = Vec3::ONE;
        let mut parts = SceneParts { materials: vec![wall], ..Default::default() };
        parts.add_box(Vec3::ZERO, Vec3::ONE, 0, true);
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let bvh = Bvh::build(&scene);
        let camera = Camera::look_at("in", Vec3::splat(0.5), Vec3::new(0.6, 0.45, 1.0), Vec3::Y, 1.2).unwrap();
        let mut estimate = Progressive::new(16, 16);
        estimate.refine(&scene, scene.lights(), &bvh, &camera, &PathSettings::default(), 64);
        let image = estimate.image();
        let mean = image.pixels.iter().map(|p| p.x as f64).sum::<f64>() / image.pixels.len() as f64;
        let expected = 1.0 / (1.0 - albedo as f64);
        assert!(((mean - expected) / expected).abs() < 0.02, "ρ = {albedo}: {mean} vs {expected}");
        assert!(image.is_finite());
    }
}

/// A point light of intensity I at height h over a diffuse plane of albedo ρ, seen from
/// above: L = (ρ/π)·I·h / (h² + x²)^{3/2} at distance x from the foot of the light.
#[test]
fn point_light_over_a_plane() {
    let (h, rho, intensity) = (1.0f32, 0.5f32, 2.0f32);
    let mut parts = SceneParts { materials: vec![Material::diffuse("plane", Vec3::splat(rho))], ..Default::default() };
    parts.positions = vec![
        Vec3::new(-50.0, 0.0, -50.0),
        Vec3::new(50.0, 0.0, -50.0),
        Vec3::new(50.0, 0.0, 50.0),
        Vec3::new(-50.0, 0.0, 50.0),
    ];
    parts.triangles = vec![[0, 2, 1], [0, 3, 2]];
    parts.material_ids = vec![0, 0];
    parts.lights.push(Light {
        name: "p".into(),
        intensity: Vec3::splat(intensity),
        kind: LightKind::Point { position: Vec3::new(0.0, h, 0.0) },
    });
    let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
    let bvh = Bvh::build(&scene);
    let camera = Camera::look_at("top", Vec3::new(0.0, 3.0, 0.0), Vec3::ZERO, Vec3::Z, 1.6).unwrap();
    let size = 32u32;
    let mut estimate = Progressive::new(size, size);
    // Progressive: two calls add up to one of 256.
    estimate.refine(&scene, scene.lights(), &bvh, &camera, &PathSettings::default(), 64);
    estimate.refine(&scene, scene.lights(), &bvh, &camera, &PathSettings::default(), 192);
    let image = estimate.image();
    let (mut worst, mut sum, mut signed) = (0.0f32, 0.0f32, 0.0f32);
    for y in 0..size {
        for x in 0..size {
            // The exact radiance averaged over the pixel (8×8 sub-samples).
            let mut exact = 0.0;
            for sy in 0..8 {
                for sx in 0..8 {
                    let ndc = glam::Vec2::new(
                        (x as f32 + (sx as f32 + 0.5) / 8.0) / size as f32,
                        (y as f32 + (sy as f32 + 0.5) / 8.0) / size as f32,
                    );
                    let d = camera.direction(ndc, 1.0);
                    let p = camera.eye + d * (-camera.eye.y / d.y);
                    let r2 = h * h + p.x * p.x + p.z * p.z;
                    exact += rho / PI * intensity * h / r2.powf(1.5) / 64.0;
                }
            }
            let got = image.pixels[(y * size + x) as usize].x;
            let error = (got - exact) / exact;
            worst = worst.max(error.abs());
            sum += error.abs();
            signed += error;
        }
    }
    // Only the sub-pixel positions are random: the estimate converges fast (256 jittered
    // samples per pixel against the exact pixel average); no bias on average.
    let n = (size * size) as f32;
    let (mean, bias) = (sum / n, signed / n);
    assert!(
        mean < 0.005 && worst < 0.03 && bias.abs() < 0.001,
        "relative error: mean {mean}, bias {bias}, worst {worst}"
    );
}

/// The photon-mapping renderer agrees with the path tracer on scene a with a point light,
/// within the bias of photon mapping + irradiance caching.
#[test]
fn renderer_agrees_with_the_path_tracer_on_scene_a() {
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    scene.add_light(render::shots::bulb(Vec3::new(0.278, 0.4, 0.28))).expect("a valid light");
    let bvh = Bvh::build(&scene);
    let size = 48;
    let camera = scene.cameras[0].clone();
    let mut reference = Progressive::new(size, size);
    reference.refine(&scene, scene.lights(), &bvh, &camera, &PathSettings::default(), 256);
    let reference = reference.image();

    let cache = cache::Cache::bake(&scene, &bvh, &cache::BakeParams::paper(), &|_, _, _| {}).unwrap();
    let settings = render::RenderSettings { width: size, height: size, area_light_samples: 4, ..Default::default() };
    let mut renderer = render::Renderer::new(scene.clone(), Bvh::build(&scene), cache, settings).unwrap();
    renderer.render(&camera, scene.lights()).unwrap();
    renderer.refine_to(16);
    let ours = renderer.image();

    // Compare reflected light: leave out pixels at or next to the area light, whose
    // emission (17 W/(m²·sr)) would dominate the means.
    let g = renderer.gbuffer().unwrap();
    let s = size as i32;
    let near_light = |x: i32, y: i32| {
        (-1..=1).any(|dy| {
            (-1..=1).any(|dx| {
                let (u, v) = (x + dx, y + dy);
                (0..s).contains(&u) && (0..s).contains(&v) && g.pixels[(v * s + u) as usize].emitted.max_element() > 0.0
            })
        })
    };
    let mask: Vec<bool> = (0..s * s).map(|i| !near_light(i % s, i / s)).collect();
    let n = mask.iter().filter(|&&m| m).count() as f64;
    let mean = |img: &render::Image| {
        img.pixels.iter().zip(&mask).filter(|(_, m)| **m).map(|(p, _)| p.as_dvec3()).sum::<glam::DVec3>() / n
    };
    let (m_ref, m_ours) = (mean(&reference), mean(ours));
    let relative = ((m_ours - m_ref) / m_ref).abs().max_element();
    // relMSE with ε = 1e-2 over the compared pixels.
    let rel_mse = ours
        .pixels
        .iter()
        .zip(&reference.pixels)
        .zip(&mask)
        .filter(|(_, m)| **m)
        .map(|((a, b), _)| ((*a - *b).powf(2.0) / (*b * *b + Vec3::splat(1e-2))).element_sum() as f64 / 3.0)
        .sum::<f64>()
        / n;
    eprintln!(
        "scene a 48²: mean radiance ours {m_ours:.4} vs path tracer {m_ref:.4} (relative {relative:.3}), relMSE {rel_mse:.4}"
    );
    // Measured: 1.0% and 0.006.
    assert!(relative < 0.03, "mean radiance differs by {relative}");
    assert!(rel_mse < 0.015, "relMSE {rel_mse}");
}
