//! `cargo xtask refs` and `cargo xtask regress`: see `tests/regress.rs`.

use anyhow::{Result, bail};
use render::{Exposure, Image};
use std::fmt::Write as _;
use tests::regress::{self, CI_SIZE, FULL_SIZE};

fn size(full: bool) -> u32 {
    if full { FULL_SIZE } else { CI_SIZE }
}

/// Renders the path-traced references (EXR) for every case.
pub fn refs(full: bool, spp: u32) -> Result<()> {
    let size = size(full);
    std::fs::create_dir_all(regress::refs_dir())?;
    for case in regress::cases() {
        let start = std::time::Instant::now();
        let image = regress::render_reference(&case, size, spp);
        if !image.is_finite() {
            bail!("{}: the reference has a non-finite pixel", case.name);
        }
        let path = regress::reference_path(&case, size);
        image.save_exr(&path)?;
        println!("{}: {} ({size}², {spp} spp) in {:.1} s", case.name, path.display(), start.elapsed().as_secs_f64());
    }
    Ok(())
}


/// Compares every case with its reference, checks the identities, writes
/// `target/regress/report.md` with the images side by side; fails on any failure.
pub fn regress(full: bool) -> Result<()> {
    let size = size(full);
    let out = crate::workspace_root().join("target/regress");
    std::fs::create_dir_all(&out)?;
    let mut report = format!("# Regression report ({size}²)\n\n| case | relMSE | mean FLIP | result |\n| --- | --- | --- | --- |\n");
    let mut images = String::new();
    let mut failures = Vec::new();
    println!("{:<10} {:>10} {:>10}  result", "case", "relMSE", "FLIP");
    for case in regress::cases() {
        let ours = regress::render_ours(&case, size);
        match regress::check(&case, size, &ours) {
            Ok((m, map)) => {
                println!("{:<10} {:>10.5} {:>10.4}  pass", case.name, m.rel_mse, m.flip);
                writeln!(report, "| {} | {:.5} | {:.4} | pass |", case.name, m.rel_mse, m.flip)?;
                let reference = Image::load_exr(&regress::reference_path(&case, size)).map_err(anyhow::Error::msg)?;
                let exposure = Exposure::Fixed(reference.exposure_scale(Exposure::Auto));
                crate::save_png(&out.join(format!("{}-ref.png", case.name)), size, size, &reference.to_srgb8(exposure))?;
                crate::save_png(&out.join(format!("{}-ours.png", case.name)), size, size, &ours.to_srgb8(exposure))?;
                crate::save_png(&out.join(format!("{}-flip.png", case.name)), size, size, &map)?;
                writeln!(images, "### {}\n\n| reference | ours | FLIP error |\n| --- | --- | --- |\n| ![]({0}-ref.png) | ![]({0}-ours.png) | ![]({0}-flip.png) |\n", case.name)?;
            }
            Err(reason) => {
                println!("{:<10} {:>10} {:>10}  FAIL: {reason}", case.name, "-", "-");
                writeln!(report, "| {} | - | - | FAIL: {reason} |", case.name)?;
                failures.push(format!("{}: {reason}", case.name));
            }
        }
    }
    // The identities, on scene a.
    let identities = identities();
    for (name, ok) in &identities {
        println!("identity: {name}: {}", if *ok { "holds" } else { "BROKEN" });
        writeln!(report, "\nidentity — {name}: {}", if *ok { "holds" } else { "**broken**" })?;
        if !ok {
            failures.push(format!("identity broken: {name}"));
        }
    }
    report.push('\n');
    report.push_str(&images);
    geometry::fs::write_atomic(&out.join("report.md"), report.as_bytes())?;
    println!("wrote {}", out.join("report.md").display());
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
    let frame = |cache: cache::Cache, lights: &[geometry::Light]| {
        let mut r = tests::renderer(&scene, cache);
        r.render(&camera, lights).unwrap();
        r.image().clone()
    };
    let in_memory = frame(cache.clone(), &scene.lights);
    let bytes = cache::file::to_bytes(&cache, scene.n_triangles());
    let loaded = cache::file::load_bytes(&bytes, "memory", &scene).unwrap();
    let file_ok = frame(loaded, &scene.lights) == in_memory;

    let mut moved = scene.lights.clone();
    moved[0].kind = geometry::LightKind::Point { position: glam::Vec3::new(0.1, 0.3, 0.45) };
    let mut relit = tests::renderer(&scene, cache.clone());
    relit.render(&camera, &scene.lights).unwrap();
    relit.render(&camera, &moved).unwrap();
    let relight_ok = *relit.image() == frame(cache.regather(&scene, &bvh), &moved);

    let in_pool = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let c = cache::Cache::bake(&scene, &Bvh::build(&scene), &tests::quick_params(), &|_, _, _| {}).unwrap();
            frame(c, &scene.lights)
        })
    };
    let threads_ok = in_pool(1) == in_pool(2);
    vec![("bake → file → load → render == in-memory", file_ok), ("relit == regathered under the moved light", relight_ok), ("1 thread == 2 threads", threads_ok)]
}
