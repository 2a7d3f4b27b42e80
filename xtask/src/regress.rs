//! `cargo xtask refs` and `cargo xtask regress`: see `tests/regress.rs`.

use anyhow::{Result, bail};
use render::Exposure;
use std::fmt::Write as _;
use tests::regress::{self, CI_SIZE, FULL_SIZE, Rest};

fn size(full: bool) -> u32 {
    if full { FULL_SIZE } else { CI_SIZE }
}

/// Renders the path-traced references (EXR) for every case, or the cases whose name starts
/// with `only`; with `second`, the independent second references instead (another seed,
/// into `assets/refs/second`), which `regress` tells the references' own noise apart by.
pub fn refs(full: bool, spp: u32, only: Option<&str>, second: bool) -> Result<()> {
    let size = size(full);
    // A fresh twin shares its case's reference.
    for case in regress::cases().into_iter().filter(|c| !c.fresh && only.is_none_or(|o| c.name.starts_with(o))) {
        let start = std::time::Instant::now();
        let (image, path) = if second {
            let seed = render::pathtracer::PathSettings::default().seed ^ regress::SECOND_REFERENCE_SEED;
            (regress::render_reference_seeded(&case, size, spp, seed), regress::second_reference_path(&case, size))
        } else {
            (regress::render_reference(&case, size, spp), regress::reference_path(&case, size))
        };
        if !image.is_finite() {
            bail!("{}: the reference has a non-finite pixel", case.name);
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        image.save_exr(&path)?;
        println!("{}: {} ({size}², {spp} spp) in {:.1} s", case.name, path.display(), start.elapsed().as_secs_f64());
    }
    Ok(())
}

/// The frames of a case the suite compares: right after the move, refined to 16 samples
/// per pixel (both checked against thresholds), and after 1 s of refinement at rest (reported:
/// how far it gets depends on the machine).
const RESTS: [Rest; 3] = [Rest::Moving, Rest::Samples(16), Rest::Seconds(1.0)];

/// Compares every case's frames with its reference, checks the identities, writes
/// `target/regress/report.md` with the images side by side; fails on any failure. With
/// `json`, prints one JSON object per case and frame a line instead of the table.
pub fn regress(full: bool, json: bool) -> Result<()> {
    let size = size(full);
    let out = crate::workspace_root().join("target/regress");
    std::fs::create_dir_all(&out)?;
    let mut report = format!(
        "# Regression report ({size}²)\n\n| case | frame | spp | ms | relMSE | rRMSE masked | block bias rms | p99 | mean ratio | mean FLIP | result |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    );
    let mut images = String::new();
    let mut failures = Vec::new();
    if !json {
        println!(
            "{:<9} {:<9} {:>6} {:>8} {:>9} {:>8} {:>8} {:>7} {:>7} {:>7}  result",
            "case", "frame", "spp", "ms", "relMSE", "rRMSE-m", "bias rms", "p99", "mean", "FLIP"
        );
    }
    for case in regress::cases() {
        let reference = regress::load_reference(&case, size).map_err(anyhow::Error::msg)?;
        let exposure = Exposure::Fixed(reference.exposure_scale(Exposure::Auto));
        crate::save_png(&out.join(format!("{}-ref.png", case.name)), size, size, &reference.to_srgb8(exposure))?;
        let mut row = format!("| ![]({}-ref.png) ", case.name);
        for rest in RESTS {
            let ours = regress::render_ours(&case, size, rest);
            let label = rest.label();
            match regress::measure(&case, size, &ours) {
                Ok((m, map)) => {
                    // Our error and the reference's noise apart, where a second reference
                    // was made.
                    let separated = regress::separate_reference_noise(&case, size, &ours.image, &ours.emitter_mask);
                    let result = match rest {
                        Rest::Seconds(_) => "reported".to_owned(),
                        _ => match regress::within_thresholds(&case, size, rest, &m) {
                            Ok(()) => "pass".to_owned(),
                            Err(reason) => {
                                failures.push(format!("{} {label}: {reason}", case.name));
                                format!("FAIL: {reason}")
                            }
                        },
                    };
                    if json {
                        println!(
                            "{}",
                            serde_json::json!({
                                "case": format!("{}-{label}", case.name), "scene_case": case.name, "frame": label, "size": size,
                                "samples_per_pixel": ours.samples_per_pixel, "shadow_samples_per_pixel": ours.shadow_samples_per_pixel, "ms": ours.ms,
                                "rel_mse": m.rel_mse, "rrmse_masked": m.rrmse_masked, "block_bias_rms": m.block_bias_rms,
                                "block_bias_p99": m.block_bias_p99, "mean_ratio": m.mean_ratio, "flip": m.flip, "result": result,
                                "rrmse_reference_noise": separated.map(|s| s.rrmse_reference_noise),
                                "rrmse_beyond_reference_noise": separated.map(|s| s.rrmse_own),
                                "block_bias_rms_reference_noise": separated.map(|s| s.block_bias_reference_noise),
                                "block_bias_rms_beyond_reference_noise": separated.map(|s| s.block_bias_own),
                            })
                        );
                    } else {
                        println!(
                            "{:<9} {:<9} {:>6} {:>8.0} {:>9.5} {:>8.4} {:>7.2}% {:>6.2}% {:>7.4} {:>7.4}  {result}",
                            case.name,
                            label,
                            ours.samples_per_pixel,
                            ours.ms,
                            m.rel_mse,
                            m.rrmse_masked,
                            100.0 * m.block_bias_rms,
                            100.0 * m.block_bias_p99,
                            m.mean_ratio,
                            m.flip
                        );
                    }
                    writeln!(
                        report,
                        "| {} | {label} | {} | {:.0} | {:.5} | {:.4} | {:.2}% | {:.2}% | {:.4} | {:.4} | {result} |",
                        case.name,
                        ours.samples_per_pixel,
                        ours.ms,
                        m.rel_mse,
                        m.rrmse_masked,
                        100.0 * m.block_bias_rms,
                        100.0 * m.block_bias_p99,
                        m.mean_ratio,
                        m.flip
                    )?;
                    crate::save_png(
                        &out.join(format!("{}-{label}.png", case.name)),
                        size,
                        size,
                        &ours.image.to_srgb8(exposure),
                    )?;
                    crate::save_png(&out.join(format!("{}-{label}-flip.png", case.name)), size, size, &map)?;
                    write!(row, "| ![]({0}-{label}.png) ![]({0}-{label}-flip.png) ", case.name)?;
                }
                Err(reason) => {
                    if json {
                        println!(
                            "{}",
                            serde_json::json!({ "case": format!("{}-{label}", case.name), "result": format!("FAIL: {reason}") })
                        );
                    } else {
                        println!("{:<9} {:<9} FAIL: {reason}", case.name, label);
                    }
                    writeln!(report, "| {} | {label} | | | | | | | | | FAIL: {reason} |", case.name)?;
                    failures.push(format!("{} {label}: {reason}", case.name));
                }
            }
        }
        writeln!(
            images,
            "### {}\n\n| reference | {} |\n| --- | --- | --- | --- |\n{row}|\n",
            case.name,
            RESTS.map(|r| format!("{} (image, FLIP)", r.label())).join(" | ")
        )?;
    }
    // The identities, on scene a.
    let identities = identities();
    for (name, ok) in &identities {
        if json {
            println!("{}", serde_json::json!({ "identity": name, "holds": ok }));
        } else {
            println!("identity: {name}: {}", if *ok { "holds" } else { "BROKEN" });
        }
        writeln!(report, "\nidentity — {name}: {}", if *ok { "holds" } else { "**broken**" })?;
        if !ok {
            failures.push(format!("identity broken: {name}"));
        }
    }
    report.push('\n');
    report.push_str(&images);
    geometry::fs::write_atomic(&out.join("report.md"), report.as_bytes())?;
    if !json {
        println!("wrote {}", out.join("report.md").display());
    }
    if !failures.is_empty() {
        bail!("{} regression failure(s):\n{}", failures.len(), failures.join("\n"));
    }
    Ok(())
}

/// bake → load → render == in-memory; relit == regathered; 1 thread == 2 threads.
fn identities() -> Vec<(&'static str, bool)> {
    use geometry::Bvh;
    let scene = tests::scene_a_with_bulb(glam::Vec3::new(0.3, 0.4, 0.3));
    let (bvh, cache) = tests::bake(&scene);
    let camera = tests::camera(&scene);
    // Its edges resolved, as those of a relit frame (whose view stayed) are.
    let frame = |cache: cache::Cache, lights: &geometry::Lights| {
        let mut r = tests::renderer(&scene, cache);
        r.render(&camera, lights).unwrap();
        r.resolve_edges();
        r.image().clone()
    };
    let in_memory = frame(cache.clone(), scene.lights());
    let bytes = cache::file::to_bytes(&cache, scene.n_triangles());
    let loaded = cache::file::load_bytes(&bytes, "memory", &scene).unwrap();
    let file_ok = frame(loaded, scene.lights()) == in_memory;

    let moved = scene
        .lights()
        .with_changed(0, |l| l.kind = geometry::LightKind::Point { position: glam::Vec3::new(0.1, 0.3, 0.45) })
        .unwrap();
    let mut relit = tests::renderer(&scene, cache.clone());
    relit.render(&camera, scene.lights()).unwrap();
    relit.render(&camera, &moved).unwrap();
    let relight_ok = *relit.image() == frame(cache.regather(&scene, &bvh), &moved);

    let in_pool = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let c = cache::Cache::bake(&scene, &Bvh::build(&scene), &tests::quick_params(), &|_, _, _| {}).unwrap();
            frame(c, scene.lights())
        })
    };
    let threads_ok = in_pool(1) == in_pool(2);
    vec![
        ("bake → file → load → render == in-memory", file_ok),
        ("relit == regathered under the moved light", relight_ok),
        ("1 thread == 2 threads", threads_ok),
    ]
}
