//! relume's harness, run as `cargo xtask <command>`:
//!
//! - `assets` — regenerates `assets/cornell-spheres.glb` and `assets/cornell-dragon.glb` from
//!   the source data in `assets/source/`;
//! - `bench rays|photons|cache|frames|lookups|area|move|view [--json]` — measured figures on the paper's
//!   scenes (see `bench.rs`; `view` in `viewer.rs`);
//! - `refs [--full] [--spp N] [--case PREFIX] [--second]`, `regress [--full] [--json]` — the regression suite (`tests/regress.rs`);
//! - `report [--size N] [--ref-spp N]` — error against run time (`report.rs`), docs/REPORT.md;
//! - `screenshot` — runs `relume view` on a virtual display (Xvfb) and writes the
//!   screenshots in docs/ (`viewer.rs`);
//! - `fuzz [--cases N] [--seed S]` — the fuzz targets of `tests/fuzz.rs` (mutated cache and
//!   `.glb` files) with more cases than the test suite runs;
//! - `stiff` — the stiff and extreme cases (`tests/stiff.rs`), pass/fail with the measured
//!   error; exits non-zero if any fails.
//!
//! Every `bench` prints a table for people and, with `--json`, one JSON object per scene a
//! line, so figures can be compared across commits.

mod bench;
mod measure;
mod regress;
mod report;
mod scale;
mod stages;
mod viewer;

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

fn main() {
    if let Err(e) = geometry::process::cpu_supported() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
    geometry::process::keep_freed_memory();
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// The number after `flag` in `args`, if `flag` is there; an error if what follows is not one.
fn number_after<T: std::str::FromStr>(args: &[&str], flag: &str) -> Result<Option<T>> {
    args.iter()
        .position(|a| *a == flag)
        .map(|i| args.get(i + 1).and_then(|n| n.parse().ok()).ok_or_else(|| anyhow::anyhow!("{flag} needs a number")))
        .transpose()
}

/// `cargo xtask fuzz`: the test suite's fuzz targets with `--cases` per reader.
fn fuzz(args: &[&str]) -> Result<()> {
    let cases: u32 = number_after(args, "--cases")?.unwrap_or(20_000);
    let seed: u64 = number_after(args, "--seed")?.unwrap_or(0x5eed);
    let status = std::process::Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["test", "--release", "-p", "tests", "--test", "fuzz", "--", "--nocapture", "--test-threads", "1"])
        .env("RELUME_FUZZ_CASES", cases.to_string())
        .env("RELUME_FUZZ_SEED", seed.to_string())
        .current_dir(workspace_root())
        .status()
        .context("running cargo test")?;
    if !status.success() {
        bail!("the fuzz targets failed (cases {cases}, seed {seed})");
    }
    Ok(())
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let words: Vec<&str> = args.iter().map(String::as_str).collect();
    match words.as_slice() {
        ["assets"] => assets(),
        ["stiff"] => stiff(),
        ["refs", rest @ ..] => {
            let full = rest.contains(&"--full");
            let spp = number_after(rest, "--spp")?.unwrap_or(tests::regress::REFERENCE_SPP);
            let only = rest.iter().position(|a| *a == "--case").and_then(|i| rest.get(i + 1)).copied();
            regress::refs(full, spp, only, rest.contains(&"--second"))
        }
        ["regress", rest @ ..] => regress::regress(rest.contains(&"--full"), rest.contains(&"--json")),
        ["report", "--replot"] => report::replot(512),
        ["report", rest @ ..] => {
            let number = |flag: &str, default: u32| -> Result<u32> { Ok(number_after(rest, flag)?.unwrap_or(default)) };
            let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build()?;
            pool.install(|| report::report(number("--size", 512)?, number("--ref-spp", tests::regress::REFERENCE_SPP)?))
        }
        ["stages", rest @ ..] => {
            let size = match rest {
                ["--size", n] => n.parse().map_err(|_| anyhow::anyhow!("--size needs a number"))?,
                [] => 512,
                _ => anyhow::bail!("usage: cargo xtask stages [--size N]"),
            };
            let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build()?;
            pool.install(|| stages::run(size))
        }
        ["screenshot"] => viewer::screenshots(),
        ["fuzz", rest @ ..] => fuzz(rest),
        ["bench", "view", rest @ ..] => viewer::bench(&measure::Options::parse(rest)?),
        ["bench", "scale", "--replot"] => scale::replot(),
        ["bench", "scale", rest @ ..] => {
            let mut rest = rest.to_vec();
            let mut flag = |name: &str| rest.iter().position(|a| *a == name).map(|i| rest.remove(i)).is_some();
            let scale = scale::ScaleOptions { local_clamps: flag("--local-clamps"), accuracy: !flag("--no-accuracy") };
            let max_k = match rest.iter().position(|a| *a == "--max-k") {
                Some(i) => {
                    let k = rest
                        .get(i + 1)
                        .and_then(|k| k.parse().ok())
                        .ok_or_else(|| anyhow::anyhow!("--max-k needs a number"))?;
                    rest.drain(i..i + 2);
                    k
                }
                None => usize::MAX,
            };
            scale::bench(&measure::Options::parse(&rest)?, max_k, scale)
        }
        ["scale-one", name, phase, dir, rest @ ..] => {
            let (photons, size) = (number_after(rest, "--photons")?, number_after(rest, "--size")?);
            let (local_clamps, second) = (rest.contains(&"--local-clamps"), rest.contains(&"--second-reference"));
            scale::one(name, phase, std::path::Path::new(dir), local_clamps, photons, second, size)
        }
        ["bench", what, rest @ ..] => bench::run(what, &measure::Options::parse(rest)?),
        _ => bail!(
            "usage: cargo xtask <command>\n\
             commands:\n  assets                 regenerate assets/*.glb from assets/source\n  \
             bench rays|photons|cache|frames|lookups|area|move|view [--json]   measured figures on scenes a, b and c (view: a and b)\n  \
             bench scale [--json] [--max-k K] [--local-clamps] [--no-accuracy] | --replot   halls of K = 1, 4, 16, 64 dragons (48k to 3M triangles): every cost, and the error against a path-traced view, against size\n  \
             scale-one NAME bake|render|accuracy|primary DIR [--local-clamps] [--photons N] [--second-reference] [--size N]   one phase of one generated scene (hall-K, room-F); --photons: the accuracy phase at that count only; --second-reference: and the reference's own noise; primary: camera rays' first hits rasterised and traced, at --size (512)\n  \
             fuzz [--cases N] [--seed S]   mutated cache and .glb files (default 20000 cases per reader)\n  \
             stiff                  the stiff and extreme cases, pass/fail with what was measured\n  \
             refs [--full] [--spp N] [--case PREFIX] [--second]   path-traced references for the regression suite (assets/refs; --second: independent ones in assets/refs/second, to tell the references' noise apart)\n  \
             regress [--full] [--json]  the regression suite against the references; report in target/regress\n  \
             report [--size N] [--ref-spp N]   error against run time, docs/REPORT.md\n  \
             screenshot             the viewer under Xvfb: docs/viewer*.png"
        ),
    }
}

/// The workspace root (xtask lives one level below it).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask is inside the workspace").to_owned()
}

/// The paper's scenes as (name, file stem).
pub const PAPER_SCENES: &[(&str, &str)] = &[
    (render::paper::TABLE_1[0].label, render::paper::TABLE_1[0].builtin),
    (render::paper::TABLE_1[1].label, render::paper::TABLE_1[1].builtin),
];

fn assets() -> Result<()> {
    let dir = workspace_root().join("assets");
    for (label, name) in PAPER_SCENES.iter().chain(&[("c", "cornell-specular")]) {
        let scene = geometry::builtin_scene(name).context("built-in scene")?;
        let path = dir.join(format!("{name}.glb"));
        let bytes = geometry::export_glb(&scene);
        geometry::fs::write_atomic(&path, &bytes).with_context(|| format!("writing {}", path.display()))?;
        println!(
            "scene {label}: {} — {} triangles, {} emissive, fingerprint {:016x}, {} bytes",
            path.display(),
            scene.n_triangles(),
            scene.emitters().len(),
            scene.fingerprint(),
            bytes.len()
        );
    }
    Ok(())
}

fn stiff() -> Result<()> {
    println!("{:<30} {:<5} {:>7}  measured (requirement below)", "case", "", "time");
    let mut failed = 0;
    for case in tests::stiff::cases() {
        let start = std::time::Instant::now();
        let outcome = (case.run)();
        failed += !outcome.pass as usize;
        println!(
            "{:<30} {:<5} {:>6.1}s  {}",
            case.name,
            if outcome.pass { "pass" } else { "FAIL" },
            start.elapsed().as_secs_f64(),
            outcome.measured
        );
        println!("{:<30} {:<5} {:>7}  must hold: {}", "", "", "", case.requirement);
    }
    if failed > 0 {
        bail!("{failed} stiff case(s) failed");
    }
    println!("all {} stiff cases pass", tests::stiff::cases().len());
    Ok(())
}

/// Writes 8-bit RGB pixels as a PNG, atomically.
pub fn save_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    geometry::fs::write_atomic(path, &render::image_out::encode_png_rgb8(width, height, rgb))?;
    Ok(())
}
