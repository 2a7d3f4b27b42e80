//! `cargo xtask report [--size N] [--ref-spp N]`: error against run time for scenes a, b, c.
//!
//! Each point is a measured (time, relMSE) pair against a path-traced reference of the same
//! view: this method (sweeping N, the thresholds and the photon count; camera-move and
//! light-move frames), Ward's screen-space irradiance caching (re-gathered after a light
//! move), final gathering at every pixel without a cache, and the path tracer at increasing
//! samples per pixel. At 512² and 1024 spp the references are the regression suite's
//! (`assets/refs`, the same scenes, lights and views), else they are rendered. Scene c has
//! no bulb (see [`tests::regress::RegressCase`]), so no light-move frame. Writes
//! `docs/REPORT.md`, `docs/report/*.svg` (log–log plots), `docs/report/points.csv` and the
//! figs. 5/6 analog `docs/report/*-points.png`.

use anyhow::Result;
use cache::{BakeParams, Cache, GatherSite, Lighting};
use geometry::{Bvh, LightKind, Scene};
use glam::Vec3;
use render::pathtracer::{PathSettings, Progressive};
use render::{Exposure, Image, RenderSettings, Renderer};
use std::fmt::Write as _;
use std::time::Instant;

const AWAY: Vec3 = Vec3::new(0.15, 0.35, 0.40);

/// The report's scenes: label, built-in scene, the regression case of its reference view.
const SCENES: [(&str, &str, &str); 3] =
    [("a", "cornell-spheres", "a-rest"), ("b", "cornell-dragon", "b-rest"), ("c", "cornell-specular", "c-rest")];

struct Point {
    scene: &'static str,
    method: &'static str,
    setting: String,
    seconds: f64,
    rel_mse: f64,
}

/// The default settings at `size`², interpolating with the irradiance gradients or (off)
/// Ward's weighted mean of the points' irradiance.
pub(crate) fn settings_with_gradients(size: u32, gradients: bool) -> RenderSettings {
    RenderSettings {
        width: size,
        height: size,
        rotational_gradients: gradients,
        translational_gradients: gradients,
        ..Default::default()
    }
}

fn median3(mut f: impl FnMut() -> f64) -> f64 {
    crate::measure::median(vec![f(), f(), f()])
}

/// Our method at one setting: (bake s, camera-move frame s, the light-move frame's s and
/// error if the scene has a bulb, the camera frame's error). The camera frame returns to the
/// reference view from another; the light frame moves the bulb (the last light) back to its
/// reference position.
fn ours(
    scene: &Scene,
    bvh: &Bvh,
    params: &BakeParams,
    photons: usize,
    size: u32,
    reference: &Image,
) -> (f64, f64, Option<(f64, f64)>, f64, Cache) {
    let start = Instant::now();
    let cache = Cache::bake(scene, bvh, params, &|_, _, _| {}).expect("bake");
    let bake = start.elapsed().as_secs_f64();
    let mut settings = RenderSettings { width: size, height: size, ..Default::default() };
    settings.photons.emitted = photons;
    let camera = scene.cameras[0].clone();
    let mut other = camera.clone();
    other.eye += Vec3::new(0.04, 0.0, 0.0);
    // The renderer owns its BVH.
    let mut renderer = Renderer::new(scene.clone(), Bvh::build(scene), cache.clone(), settings).expect("renderer");
    let lights = scene.lights().clone();
    renderer.render(&camera, &lights).unwrap();
    let camera_s = median3(|| {
        renderer.render(&other, &lights).unwrap();
        renderer.render(&camera, &lights).unwrap().total_ms / 1e3
    });
    let camera_error = renderer.image().rel_mse(reference);
    let light = (!lights.is_empty()).then(|| {
        let away = lights.with_changed(lights.len() - 1, |l| l.kind = LightKind::Point { position: AWAY }).unwrap();
        let light_s = median3(|| {
            renderer.render(&camera, &away).unwrap();
            renderer.render(&camera, &lights).unwrap().total_ms / 1e3
        });
        (light_s, renderer.image().rel_mse(reference))
    });
    (bake, camera_s, light, camera_error, renderer.cache().clone())
}

/// The camera's visible surface points in pixel order.
fn view_sites(scene: &Scene, bvh: &Bvh, size: u32) -> Vec<Option<GatherSite>> {
    let g = render::GBuffer::build(scene, bvh, &scene.cameras[0], size, size, 8);
    g.pixels
        .iter()
        .map(|px| {
            px.surface.map(|s| GatherSite {
                position: s.position,
                geometric_normal: s.geometric_normal,
                shading_normal: s.shading_normal,
                triangle: s.triangle,
            })
        })
        .collect()
}

/// The reference view shaded like the renderer — emission, direct light (16 area samples),
/// and (ρ/π)·E with E from `irradiance(pixel, surface)` — for the baselines.
pub(crate) fn shade_view(
    scene: &Scene,
    bvh: &Bvh,
    map: &photons::PhotonMap,
    size: u32,
    irradiance: impl Fn(usize, &render::Surface) -> Vec3 + Sync,
) -> Image {
    use rayon::prelude::*;
    let g = render::GBuffer::build(scene, bvh, &scene.cameras[0], size, size, 8);
    let emitters = render::direct::EmitterSampler::new(scene);
    let mut pixels: Vec<Vec3> = g
        .pixels
        .par_iter()
        .enumerate()
        .map(|(i, px)| {
            let reflected = px.surface.map_or(Vec3::ZERO, |s| {
                let direct = render::direct::direct_radiance(
                    scene,
                    scene.lights(),
                    bvh,
                    &emitters,
                    &s,
                    16,
                    0x00d1_2ec7,
                    i as u64,
                );
                direct + s.albedo / std::f32::consts::PI * irradiance(i, &s)
            });
            px.emitted + px.throughput * reflected
        })
        .collect();
    // The glass branches, lit from `map` as the frame lights them (without its keyed estimates).
    g.add_branch_light(&mut pixels, |s| map.irradiance(s.position, s.geometric_normal));
    Image { width: size, height: size, pixels }
}

/// The indirect light of a G-buffer's pixels' own surfaces as the camera sees it,
/// W/(m²·sr): (ρ/π)·E through the specular throughput, E from `irradiance(pixel, surface)`
/// (not the glass branches').
pub(crate) fn shade_indirect(
    g: &render::GBuffer,
    irradiance: impl Fn(usize, &render::Surface) -> Vec3 + Sync,
) -> Vec<Vec3> {
    use rayon::prelude::*;
    g.pixels
        .par_iter()
        .enumerate()
        .map(|(i, px)| {
            px.surface.map_or(Vec3::ZERO, |s| px.throughput * s.albedo / std::f32::consts::PI * irradiance(i, &s))
        })
        .collect()
}

/// An image from a given cache and lighting, and the caustic map of `map`.
pub(crate) fn image_from_cache(
    scene: &Scene,
    bvh: &Bvh,
    cache: &Cache,
    lighting: &Lighting,
    map: &photons::PhotonMap,
    size: u32,
) -> Image {
    let a = cache.params().a_render;
    shade_view(scene, bvh, map, size, |_, s| {
        cache.interpolate(lighting, s.position, s.shading_normal, a).map_or(Vec3::ZERO, |e| e.irradiance)
            + map.caustic_irradiance(s.position, s.geometric_normal)
    })
}

/// The irradiance of final gathering at a pixel's surface, no cache: N gather rays, radiance
/// at the hits from the photon map (direct density estimates), plus its caustic map's, W/m².
fn final_gather(scene: &Scene, bvh: &Bvh, map: &photons::PhotonMap, n: u32, i: usize, s: &render::Surface) -> Vec3 {
    let pattern = cache::GatherPattern { n, offset: geometry::sampling::GatherOffset::Midpoint, rotate: true };
    let site = GatherSite {
        position: s.position,
        geometric_normal: s.geometric_normal,
        shading_normal: s.shading_normal,
        triangle: s.triangle,
    };
    let g = cache::gather::gather(scene, bvh, &site, &pattern, i as u32);
    cache::relight::chained_mean(&g.hits, &g.chains, 0, |h, chain| {
        cache::relight::hit_albedo_irradiance(scene, map, s.position, h, chain)
    }) + map.caustic_irradiance(s.position, s.geometric_normal)
}

/// Final gathering at every pixel, no cache (see [`final_gather`]), shaded like the baselines.
pub(crate) fn final_gather_image(scene: &Scene, bvh: &Bvh, map: &photons::PhotonMap, n: u32, size: u32) -> Image {
    shade_view(scene, bvh, map, size, |i, s| final_gather(scene, bvh, map, n, i, s))
}

/// The indirect light of final gathering at every pixel of `g` (see [`final_gather`]).
pub(crate) fn final_gather_image_with(
    g: &render::GBuffer,
    scene: &Scene,
    bvh: &Bvh,
    map: &photons::PhotonMap,
    n: u32,
) -> Vec<Vec3> {
    shade_indirect(g, |i, s| final_gather(scene, bvh, map, n, i, s))
}

/// Cache points visible from the camera drawn as dots on the image (the paper's figs. 5/6).
fn overlay_points(scene: &Scene, bvh: &Bvh, cache: &Cache, image: &Image, exposure: Exposure) -> Vec<u8> {
    let mut rgb = image.to_srgb8(exposure);
    for (x, y) in render::figures::visible_cache_points(bvh, cache, &scene.cameras[0], image.width, image.height) {
        let i = ((y * image.width + x) * 3) as usize;
        rgb[i..i + 3].copy_from_slice(&[20, 40, 255]);
    }
    rgb
}

/// A log–log plot of error against time, one polyline per method, as SVG.
fn svg_plot(title: &str, points: &[&Point]) -> String {
    let mut methods: Vec<&str> = points.iter().map(|p| p.method).collect();
    methods.sort();
    methods.dedup();
    let series: Vec<Series> = methods
        .iter()
        .map(|method| {
            let mut s: Vec<(f64, f64, String)> = points
                .iter()
                .filter(|p| p.method == *method)
                .map(|p| {
                    (p.seconds, p.rel_mse, format!("{} {}: {:.3} s, {:.2e}", p.method, p.setting, p.seconds, p.rel_mse))
                })
                .collect();
            s.sort_by(|a, b| a.0.total_cmp(&b.0));
            (method.to_string(), s)
        })
        .collect();
    svg_loglog(title, ("time per frame (s)", " s"), "relMSE", &series, false)
}

/// One polyline of a plot: its name and its points (x, y, tooltip), in x order.
pub type Series = (String, Vec<(f64, f64, String)>);

/// A log–log plot of `series` as SVG: `x` is (axis label, unit after each decade's label);
/// the legend in the top right corner, or the top left with `legend_left`.
pub fn svg_loglog(title: &str, x: (&str, &str), y_label: &str, series: &[Series], legend_left: bool) -> String {
    let (w, h, margin) = (720.0, 480.0, 70.0);
    let lx = |s: f64| s.max(1e-9).log10();
    let ly = |e: f64| e.max(1e-9).log10();
    let all = series.iter().flat_map(|(_, points)| points);
    let (x0, x1) = all.clone().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(lx(p.0)), b.max(lx(p.0))));
    let (y0, y1) = all.fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(ly(p.1)), b.max(ly(p.1))));
    let (x0, x1, y0, y1) = (x0.floor(), x1.ceil().max(x0.floor() + 1.0), y0.floor(), y1.ceil().max(y0.floor() + 1.0));
    // A legend on the left gets a decade of its own above the data.
    let y1 = if legend_left { y1 + 1.0 } else { y1 };
    let px = |s: f64| margin + (lx(s) - x0) / (x1 - x0) * (w - 2.0 * margin);
    let py = |e: f64| h - margin - (ly(e) - y0) / (y1 - y0) * (h - 2.0 * margin);
    let mut svg = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='13'>\n<rect width='100%' height='100%' fill='white'/>\n"
    );
    let _ = writeln!(svg, "<text x='{}' y='24' text-anchor='middle' font-size='16'>{title}</text>", w / 2.0);
    for k in x0 as i32..=x1 as i32 {
        let xk = margin + (k as f64 - x0) / (x1 - x0) * (w - 2.0 * margin);
        let _ = writeln!(
            svg,
            "<line x1='{xk}' y1='{}' x2='{xk}' y2='{}' stroke='#ddd'/><text x='{xk}' y='{}' text-anchor='middle'>1e{k}{}</text>",
            margin,
            h - margin,
            h - margin + 18.0,
            x.1
        );
    }
    for k in y0 as i32..=y1 as i32 {
        let yk = h - margin - (k as f64 - y0) / (y1 - y0) * (h - 2.0 * margin);
        let _ = writeln!(
            svg,
            "<line x1='{margin}' y1='{yk}' x2='{}' y2='{yk}' stroke='#ddd'/><text x='{}' y='{}' text-anchor='end'>1e{k}</text>",
            w - margin,
            margin - 6.0,
            yk + 4.0
        );
    }
    let _ = writeln!(
        svg,
        "<text x='{}' y='{}' text-anchor='middle'>{}</text><text x='16' y='{}' transform='rotate(-90 16 {})' text-anchor='middle'>{y_label}</text>",
        w / 2.0,
        h - 20.0,
        x.0,
        h / 2.0,
        h / 2.0
    );
    let colours = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#7f7f7f"];
    let legend_x = if legend_left { margin + 10.0 } else { w - margin - 230.0 };
    for (m, (name, points)) in series.iter().enumerate() {
        let c = colours[m % colours.len()];
        let path: Vec<String> = points.iter().map(|p| format!("{:.1},{:.1}", px(p.0), py(p.1))).collect();
        let _ = writeln!(svg, "<polyline fill='none' stroke='{c}' stroke-width='2' points='{}'/>", path.join(" "));
        for p in points {
            let _ = writeln!(
                svg,
                "<circle cx='{:.1}' cy='{:.1}' r='4' fill='{c}'><title>{}</title></circle>",
                px(p.0),
                py(p.1),
                p.2
            );
        }
        let _ = writeln!(
            svg,
            "<rect x='{}' y='{}' width='12' height='12' fill='{c}'/><text x='{}' y='{}'>{name}</text>",
            legend_x,
            margin + 18.0 * m as f64,
            legend_x + 18.0,
            margin + 18.0 * m as f64 + 11.0
        );
    }
    svg.push_str("</svg>\n");
    svg
}

/// The SVG rasterised to PNG (resvg), with the system's fonts for the labels (without any,
/// the plot is drawn without text).
pub fn svg_to_png(svg: &str) -> Result<Vec<u8>> {
    let mut options = resvg::usvg::Options::default();
    let fonts = options.fontdb_mut();
    fonts.load_system_fonts();
    // The generic "sans-serif" maps to Arial by default; use a sans face that is there.
    let families: Vec<String> = fonts.faces().flat_map(|f| f.families.iter().map(|(name, _)| name.clone())).collect();
    if let Some(family) = families.iter().find(|f| f.contains("Sans") && !f.contains("Mono")).or(families.first()) {
        fonts.set_sans_serif_family(family.clone());
    }
    let tree = resvg::usvg::Tree::from_str(svg, &options)?;
    let size = tree.size().to_int_size();
    let mut pixmap =
        resvg::tiny_skia::Pixmap::new(size.width(), size.height()).ok_or_else(|| anyhow::anyhow!("empty plot"))?;
    resvg::render(&tree, resvg::tiny_skia::Transform::default(), &mut pixmap.as_mut());
    Ok(pixmap.encode_png()?)
}

/// Writes `docs/report/{scene}-error-vs-time.svg` and `.png` from the points.
fn write_plots(dir: &std::path::Path, points: &[Point], size: u32) -> Result<()> {
    for (label, name, _) in &SCENES {
        let scene_points: Vec<&Point> =
            points.iter().filter(|p| p.scene == *label && p.method != "ours, bake").collect();
        if scene_points.is_empty() {
            continue;
        }
        let svg = svg_plot(&format!("scene {label} ({name}), {size}²: relMSE against time per frame"), &scene_points);
        geometry::fs::write_atomic(&dir.join(format!("{label}-error-vs-time.svg")), svg.as_bytes())?;
        geometry::fs::write_atomic(&dir.join(format!("{label}-error-vs-time.png")), &svg_to_png(&svg)?)?;
    }
    Ok(())
}

/// Redraws the plots from `docs/report/points.csv` (no rendering); `size` is for the titles.
pub fn replot(size: u32) -> Result<()> {
    let dir = crate::workspace_root().join("docs/report");
    let text = std::fs::read_to_string(dir.join("points.csv"))?;
    let mut points = Vec::new();
    for line in text.lines().skip(1) {
        // scene,method,"setting",seconds,rel_mse
        let (head, rest) = line.split_once(",\"").ok_or_else(|| anyhow::anyhow!("bad CSV line {line}"))?;
        let (setting, tail) = rest.split_once("\",").ok_or_else(|| anyhow::anyhow!("bad CSV line {line}"))?;
        let (scene, method) = head.split_once(',').ok_or_else(|| anyhow::anyhow!("bad CSV line {line}"))?;
        let (seconds, rel_mse) = tail.split_once(',').ok_or_else(|| anyhow::anyhow!("bad CSV line {line}"))?;
        let scene: &'static str = SCENES
            .iter()
            .find(|(label, ..)| *label == scene)
            .map(|(label, ..)| *label)
            .ok_or_else(|| anyhow::anyhow!("unknown scene in CSV line {line}"))?;
        let method: &'static str = Box::leak(method.to_owned().into_boxed_str());
        points.push(Point {
            scene,
            method,
            setting: setting.to_owned(),
            seconds: seconds.parse()?,
            rel_mse: rel_mse.parse()?,
        });
    }
    write_plots(&dir, &points, size)
}

pub fn report(size: u32, ref_spp: u32) -> Result<()> {
    let root = crate::workspace_root();
    let dir = root.join("docs/report");
    std::fs::create_dir_all(&dir)?;
    let mut points: Vec<Point> = Vec::new();
    let mut md = String::new();
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_default();
    let threads = rayon::current_num_threads();
    let committed_references = size == tests::regress::FULL_SIZE && ref_spp == tests::regress::REFERENCE_SPP;
    let _ = writeln!(
        md,
        "# Error against run time\n\nMeasured by `cargo xtask report --size {size} --ref-spp {ref_spp}` on {cpu}, {threads} threads. Times are wall-clock: this method's frames are medians of 3 runs; Ward's, per-pixel final gathering and the path tracer are single runs (seconds long); errors are relMSE (ε = 1e-2) against a path-traced reference of the same view ({ref_spp} spp{}). Scenes: the paper's a and b with the Cornell area light and a point light (`bulb`, 0.05 W/sr), the light-move frame moving the bulb back to its reference position; and c, the Cornell box with a mirror and a glass sphere, lit by its area light alone (a path tracer cannot find a bulb's caustics, so c has no bulb and no light-move frame).\n",
        if committed_references { ", the regression suite's `assets/refs`" } else { "" }
    );
    let mut table1 = String::new();
    let mut table2 = String::new();
    let mut left_out = String::new();
    let mut rest_table = String::new();
    for (label, _, case_name) in &SCENES {
        let case = tests::regress::cases().into_iter().find(|c| c.name == *case_name).expect("a regression case");
        let scene = tests::regress::case_scene(&case, case.bulb);
        let bvh = Bvh::build(&scene);
        let start = Instant::now();
        let reference = if committed_references {
            tests::regress::load_reference(&case, size).map_err(anyhow::Error::msg)?
        } else {
            tests::regress::render_reference(&case, size, ref_spp)
        };
        println!("scene {label}: reference {ref_spp} spp in {:.1} s", start.elapsed().as_secs_f64());
        reference.save_exr(&root.join(format!("target/report-{label}-reference.exr")))?;
        let exposure = Exposure::Fixed(reference.exposure_scale(Exposure::Auto));

        // This method: N, thresholds, photons.
        let mut paper_run = None;
        // The moving frames' photon count, and half and twice it.
        let moving_photons = RenderSettings::default().photons.emitted;
        for (n, a_pre, a_render, photons) in [
            (50, 0.15, 0.3, moving_photons),
            (100, 0.15, 0.3, moving_photons),
            (200, 0.15, 0.3, moving_photons),
            (400, 0.15, 0.3, moving_photons),
            (200, 0.3, 0.5, moving_photons),
            (200, 0.1, 0.2, moving_photons),
            (200, 0.15, 0.3, moving_photons / 2),
            (200, 0.15, 0.3, moving_photons * 2),
        ] {
            let params = BakeParams { gather_rays: n, a_pre, a_render, ..BakeParams::paper() };
            let (bake, cam_s, light, cam_e, cache) = ours(&scene, &bvh, &params, photons, size, &reference);
            let setting = format!("N={n} a={a_pre}/{a_render} photons={photons}");
            let light_text = light.map_or("no bulb".to_owned(), |(s, e)| format!("{s:.3} s ({e:.2e})"));
            println!(
                "scene {label} ours {setting}: bake {bake:.2} s, camera {cam_s:.3} s ({cam_e:.2e}), light {light_text}"
            );
            points.push(Point {
                scene: label,
                method: "ours, camera move",
                setting: setting.clone(),
                seconds: cam_s,
                rel_mse: cam_e,
            });
            if let Some((light_s, light_e)) = light {
                points.push(Point {
                    scene: label,
                    method: "ours, light move",
                    setting: setting.clone(),
                    seconds: light_s,
                    rel_mse: light_e,
                });
            }
            points.push(Point { scene: label, method: "ours, bake", setting, seconds: bake, rel_mse: cam_e });
            if n == 200 && a_pre == 0.15 && photons == moving_photons {
                paper_run = Some((bake, cam_s, light, cam_e, cache));
            }
        }
        let (bake, cam_s, light, cam_e, cache) = paper_run.expect("the paper's setting ran");

        // The frame right after a move, then at rest: jittered sub-frames accumulate; and
        // the same without the irradiance gradients (Ward's weighted mean).
        for gradients in [true, false] {
            let settings = settings_with_gradients(size, gradients);
            let (method, state) = if gradients {
                ("ours, at rest (sub-frames)", "")
            } else {
                ("ours, at rest, no gradients", ", no gradients")
            };
            let mut renderer =
                Renderer::new(scene.clone(), Bvh::build(&scene), cache.clone(), settings).expect("renderer");
            let camera = scene.cameras[0].clone();
            let mut other = camera.clone();
            other.eye += Vec3::new(0.04, 0.0, 0.0);
            renderer.render(&other, scene.lights()).unwrap();
            let start = Instant::now();
            renderer.render(&camera, scene.lights()).unwrap();
            let mask = tests::regress::emitter_mask(renderer.gbuffer().expect("rendered"));
            let save_frame = |r: &Renderer, what: &str| {
                crate::save_png(&dir.join(format!("{label}-{what}.png")), size, size, &r.image().to_srgb8(exposure))
            };
            let mut at_one_second = None;
            for spp in [1u32, 2, 4, 8, 16, 32, 64] {
                renderer.refine_to(spp);
                let seconds = start.elapsed().as_secs_f64();
                let (m, _) = tests::regress::compare(renderer.image(), &reference, &mask);
                println!(
                    "scene {label} {method}, {spp} spp: {seconds:.3} s, relMSE {:.2e}, rRMSE masked {:.4}, block bias {:.2}%",
                    m.rel_mse,
                    m.rrmse_masked,
                    100.0 * m.block_bias_rms
                );
                points.push(Point { scene: label, method, setting: format!("{spp} spp"), seconds, rel_mse: m.rel_mse });
                let row = |frame: &str| {
                    format!(
                        "| {label} | {frame} | {spp} | {:.2} | {:.0} ms | {:.2e} | {:.4} | {:.2}% | {:.2}% | {:.4} |",
                        renderer.area_samples_per_pixel(),
                        seconds * 1e3,
                        m.rel_mse,
                        m.rrmse_masked,
                        100.0 * m.block_bias_rms,
                        100.0 * m.block_bias_p99,
                        m.mean_ratio
                    )
                };
                // The last picture shown within 1 s of the move (the moving frame itself when
                // the first pass at rest takes longer).
                if spp == 1 || seconds <= 1.0 {
                    at_one_second = Some(row(&format!("at rest{state}, last within 1 s")));
                }
                if gradients && (spp == 1 || spp == 64) {
                    let frame = if spp == 1 { "right after a move" } else { "at rest" };
                    let _ = writeln!(rest_table, "{}", row(frame));
                }
                if gradients && spp == 1 {
                    save_frame(&renderer, "moving")?;
                }
            }
            if let Some(row) = at_one_second {
                let _ = writeln!(rest_table, "{row}");
            }
            if gradients {
                save_frame(&renderer, "rested")?;
            }
        }

        // Ward's screen-space cache; after a light move every gather ray is traced again.
        let sites: Vec<GatherSite> = view_sites(&scene, &bvh, size).into_iter().flatten().collect();
        let map = photons::PhotonMap::build(&scene, scene.lights(), &bvh, &RenderSettings::default().photons).unwrap();
        let mut ward_cache = None;
        for n in [50u32, 100, 200] {
            let params = BakeParams { gather_rays: n, ..BakeParams::paper() };
            let start = Instant::now();
            let ward = Cache::ward_screen_space(&scene, &bvh, &params, &sites);
            let mut lighting = Lighting::new(&ward);
            lighting.lookup = cache::HitLookup::Direct;
            lighting.relight_all(&ward, &scene, &map);
            let image = image_from_cache(&scene, &bvh, &ward, &lighting, &map, size);
            let first = start.elapsed().as_secs_f64();
            let start = Instant::now();
            let again = ward.regather(&scene, &bvh);
            let mut lighting = Lighting::new(&again);
            lighting.lookup = cache::HitLookup::Direct;
            lighting.relight_all(&again, &scene, &map);
            let _ = image_from_cache(&scene, &bvh, &again, &lighting, &map, size);
            let light_s = start.elapsed().as_secs_f64() + map.report.trace_ms / 1e3 + map.report.build_ms / 1e3;
            let e = image.rel_mse(&reference);
            println!(
                "scene {label} Ward N={n}: first frame {first:.2} s, light move {light_s:.2} s, error {e:.2e}, {} points",
                ward.n_points()
            );
            points.push(Point {
                scene: label,
                method: "Ward, light move (re-gather)",
                setting: format!("N={n}"),
                seconds: light_s,
                rel_mse: e,
            });
            if n == 200 {
                ward_cache = Some((ward, image));
            }
        }

        // Final gathering at every pixel.
        for n in [16u32, 64, 200] {
            let start = Instant::now();
            let image = final_gather_image(&scene, &bvh, &map, n, size);
            let s = start.elapsed().as_secs_f64();
            let e = image.rel_mse(&reference);
            println!("scene {label} final gathering N={n}: {s:.2} s, error {e:.2e}");
            points.push(Point {
                scene: label,
                method: "final gathering, no cache",
                setting: format!("N={n}"),
                seconds: s,
                rel_mse: e,
            });
        }

        // The path tracer at increasing spp.
        let mut progressive = Progressive::new(size, size);
        let mut spent = 0.0;
        let mut pt_at_15s = None;
        for spp in [1u32, 2, 4, 8, 16, 32, 64, 128] {
            let start = Instant::now();
            progressive.refine(
                &scene,
                scene.lights(),
                &bvh,
                &scene.cameras[0],
                &PathSettings { seed: 0x0005_eed0_fa11, ..Default::default() },
                spp - progressive.spp,
            );
            spent += start.elapsed().as_secs_f64();
            let e = progressive.image().rel_mse(&reference);
            println!("scene {label} path tracer {spp} spp: {spent:.2} s, error {e:.2e}");
            points.push(Point {
                scene: label,
                method: "path tracer",
                setting: format!("{spp} spp"),
                seconds: spent,
                rel_mse: e,
            });
            if spent <= 15.0 {
                pt_at_15s = Some((spp, spent, e));
            }
        }

        // Figures.
        let ours_image = {
            let settings = RenderSettings { width: size, height: size, ..Default::default() };
            let mut r = Renderer::new(scene.clone(), Bvh::build(&scene), cache.clone(), settings).unwrap();
            r.render(&scene.cameras[0], scene.lights()).unwrap();
            r.image().clone()
        };
        crate::save_png(&dir.join(format!("{label}-reference.png")), size, size, &reference.to_srgb8(exposure))?;
        crate::save_png(&dir.join(format!("{label}-ours.png")), size, size, &ours_image.to_srgb8(exposure))?;
        crate::save_png(
            &dir.join(format!("{label}-ours-points.png")),
            size,
            size,
            &overlay_points(&scene, &bvh, &cache, &ours_image, exposure),
        )?;
        let (ward, ward_image) = ward_cache.expect("Ward's N = 200 ran");
        crate::save_png(
            &dir.join(format!("{label}-ward-points.png")),
            size,
            size,
            &overlay_points(&scene, &bvh, &ward, &ward_image, exposure),
        )?;

        let paper = match *label {
            "a" => ("1.3 s", "2.7 s", "7,382"),
            "b" => ("1.7 s", "7.4 s", "13,092"),
            _ => ("—", "—", "—"),
        };
        let light_ms = light.map_or("— (no bulb)".to_owned(), |(s, _)| format!("{:.1} ms", s * 1e3));
        let _ = writeln!(table1, "| {label} | {:.1} ms | {light_ms} | {} | {} |", cam_s * 1e3, paper.0, paper.1);
        let _ = writeln!(
            table2,
            "| {label} | {} | {} | {} | {:.2} s | {:.2}% |",
            cache.gather_rays(),
            cache.n_points(),
            paper.2,
            bake,
            100.0 * cache.report.holes_fraction
        );
        let _ = writeln!(
            left_out,
            "- scene {label}: caustic map {}; camera-move frames trace no photon and relight only newly seen cache points; light-move frames reuse the G-buffer and relight only the visible cache points the view uses (of {}).",
            if scene.has_specular() { "built (mirror and glass)" } else { "left out (no specular material)" },
            cache.n_points()
        );
        if let Some((spp, s, e)) = pt_at_15s {
            let _ = writeln!(
                left_out,
                "  - the path tracer reaches relMSE {e:.2e} in {s:.1} s ({spp} spp); our camera-move frame has {cam_e:.2e} in {:.0} ms.",
                cam_s * 1e3
            );
        }
    }

    let mut csv = String::from("scene,method,setting,seconds,rel_mse\n");
    for p in &points {
        let _ = writeln!(csv, "{},{},\"{}\",{:.6},{:.6e}", p.scene, p.method, p.setting, p.seconds, p.rel_mse);
    }
    geometry::fs::write_atomic(&dir.join("points.csv"), csv.as_bytes())?;
    write_plots(&dir, &points, size)?;

    let _ = writeln!(
        md,
        "## Error against time\n\n![scene a](report/a-error-vs-time.png)\n\n![scene b](report/b-error-vs-time.png)\n\n![scene c](report/c-error-vs-time.png)\n\n(Also as SVG, with each point's setting as a tooltip: `report/a-error-vs-time.svg`, `report/b-error-vs-time.svg`, `report/c-error-vs-time.svg`.) \"ours, at rest, no gradients\" is the same frame interpolating Ward's weighted mean of the cache points' irradiance instead of carrying each with its rotational and translational gradients.\n\nEvery point is in `report/points.csv`.\n"
    );
    let _ = writeln!(
        md,
        "## Table 1: time per frame ({size}², point + area light, whole frame)\n\n| scene | camera moving | light moving | paper, camera | paper, light |\n| --- | --- | --- | --- | --- |\n{table1}\nThe paper's times are GI only on a 2007 PC; ours are whole frames (G-buffer, direct light — the area light exact, its shadows from one sample per 2×2 pixels — and GI). `cargo xtask bench frames` splits GI from the rest.\n"
    );
    let _ = writeln!(
        md,
        "## The frame right after a move, and at rest\n\nThe frame the camera arrives at (pixel centres; area-light shadows from one sample per 2×2 pixels, visibility ratio filtered over 8 px), then refined at rest: each pass a jittered sub-frame (box-filtered pixels) adding a shadow sample per pixel as the shadow filter narrows. Time from the start of the frame; errors against the reference: relMSE, `rrmse_masked` (pixels seeing the emitter, grown by 4 px, left out), block bias (relative difference of 16×16-pixel mean luminance, rms and 99th percentile), mean ratio. The curve is the series \"ours, at rest\" on the plots above.\n\n| scene | frame | spp | shadow spp | time | relMSE | rRMSE masked | block bias rms | p99 | mean ratio |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n{rest_table}\n![scene a right after a move](report/a-moving.png) ![scene a at rest](report/a-rested.png)\n\n![scene b right after a move](report/b-moving.png) ![scene b at rest](report/b-rested.png)\n\n![scene c right after a move](report/c-moving.png) ![scene c at rest](report/c-rested.png)\n"
    );
    let _ = writeln!(
        md,
        "## Table 2: cache size\n\n| scene | N | cache points | paper | bake | holes |\n| --- | --- | --- | --- | --- | --- |\n{table2}"
    );
    let _ = writeln!(
        md,
        "## Figs. 5 and 6: cache points on the image\n\n| scene | this method | Ward's (screen space) | reference |\n| --- | --- | --- | --- |\n| a | ![](report/a-ours-points.png) | ![](report/a-ward-points.png) | ![](report/a-reference.png) |\n| b | ![](report/b-ours-points.png) | ![](report/b-ward-points.png) | ![](report/b-reference.png) |\n| c | ![](report/c-ours-points.png) | ![](report/c-ward-points.png) | ![](report/c-reference.png) |\n\nBlue dots: cache points visible from the camera. Coverage (holes: surface points with no usable cache point at a_render, after filling) is in table 2.\n"
    );
    let _ = writeln!(
        md,
        "## Block bias, before and after\n\nThe relative difference of each 16×16-pixel block's mean luminance to the reference, indirect light alone (a path-traced direct-light image under every variant), red too bright, blue too dark, full colour at ±10%: left, the interpolation before the indirect-accuracy work (Ward's weighted mean, no neighbour clamping); right, the frame (gradients from the hit records, neighbour clamping). Made by `cargo xtask stages`; `docs/STAGES.md` has the figures and every stage between.\n\n| scene | before | after |\n| --- | --- | --- |\n| a | ![](report/stages-a-9.png) | ![](report/stages-a-0.png) |\n| b | ![](report/stages-b-9.png) | ![](report/stages-b-0.png) |\n| c | ![](report/stages-c-9.png) | ![](report/stages-c-0.png) |\n"
    );
    let _ = writeln!(md, "## What each scene left out\n\n{left_out}");
    let _ = writeln!(
        md,
        "## Scale\n\n![cost against scene size](report/scale.png)\n\nHalls of 1 to 64 dragons (48k to 3M triangles), each baked and rendered in a process of its own: `cargo xtask bench scale` (figures in `report/scale.csv`; what they mean for one machine and past it: `docs/SCALING.md`).\n"
    );
    geometry::fs::write_atomic(&root.join("docs/REPORT.md"), md.as_bytes())?;
    println!("wrote docs/REPORT.md and docs/report/");
    Ok(())
}
