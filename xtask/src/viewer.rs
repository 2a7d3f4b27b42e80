//! The viewer on a virtual display (Xvfb, driven by xdotool through XTEST, as in the
//! viewer's end-to-end test):
//! - `cargo xtask screenshot`: screenshots of its views, written to docs/;
//! - `cargo xtask bench view [--json] [--threads N]`: frames per second and per-frame GI and
//!   total ms while a held key moves a light, then the camera, on scenes a and b at 512².

use crate::measure::{Options, median};
use crate::{PAPER_SCENES, workspace_root};
use anyhow::{Context, Result, anyhow, bail};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};
use tests::xvfb::{Display, Viewer};

/// Builds the relume binary and bakes the cache of builtin scene `name` (paper parameters)
/// into target/screenshot; returns the binary and the cache.
fn prepare(name: &str) -> Result<(PathBuf, PathBuf)> {
    if let Some(tool) = tests::xvfb::missing_tool() {
        bail!("{tool} is not installed (Debian: apt-get install xvfb xdotool x11-apps)");
    }
    let root = workspace_root();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo).args(["build", "--release", "--bin", "relume"]).current_dir(&root).status()?;
    if !status.success() {
        bail!("building relume failed");
    }
    let exe = root.join("target/release/relume");
    let work = root.join("target/screenshot");
    std::fs::create_dir_all(&work)?;
    let cache = work.join(format!("{name}.relume"));
    let out = Command::new(&exe).args(["bake", &format!("builtin:{name}"), "--out"]).arg(&cache).output()?;
    if !out.status.success() {
        bail!("relume bake failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok((exe, cache))
}

pub fn screenshots() -> Result<()> {
    let (exe, cache) = prepare("cornell-spheres")?;
    let work = cache.parent().expect("in target/screenshot").to_owned();
    let root = workspace_root();
    let display = Display::start(800, 600).map_err(|e| anyhow!(e))?;
    let cache_arg = cache.to_string_lossy().into_owned();
    let out_arg = work.to_string_lossy().into_owned();
    let args = [
        "view",
        "builtin:cornell-spheres",
        "--cache",
        &cache_arg,
        "--size",
        "512x512",
        "--out",
        &out_arg,
        "--max-spp",
        "64",
    ];
    let mut viewer = Viewer::start(&exe, &args, &[], &display, Duration::from_secs(60)).map_err(|e| anyhow!(e))?;
    let docs = root.join("docs");
    let save = |shot: tests::xvfb::Screenshot, name: &str| -> Result<()> {
        let path = docs.join(name);
        geometry::fs::write_atomic(&path, &shot.encode_png()).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} ({}×{})", path.display(), shot.width, shot.height);
        Ok(())
    };
    save(
        viewer.settled_screenshot(&display, " first:", Duration::from_secs(120)).map_err(|e| anyhow!(e))?,
        "viewer.png",
    )?;
    // The cache points (fig. 5) and the Ward weight sums: V three and four times.
    // Keys go to the focused window through XTEST (synthetic events sent to a window are
    // ignored by winit, as by most programs).
    display.xdotool(&["windowfocus", "--sync", &viewer.window]).map_err(|e| anyhow!(e))?;
    for (presses, name) in [(3, "viewer-cache-points.png"), (1, "viewer-weights.png")] {
        for _ in 0..presses {
            display.xdotool(&["key", "v"]).map_err(|e| anyhow!(e))?;
        }
        // Switching views logs nothing: give the redisplay time.
        std::thread::sleep(Duration::from_millis(1500));
        save(viewer.screenshot(&display).map_err(|e| anyhow!(e))?, name)?;
    }
    Ok(())
}

/// Per-frame figures parsed from the viewer's log line
/// "frame N change: GI x ms, total y ms, …".
fn parse_frame(line: &str) -> Option<(String, f64, f64)> {
    let rest = line.strip_prefix("frame ")?;
    let (_, rest) = rest.split_once(' ')?;
    let (change, rest) = rest.split_once(": GI ")?;
    let (gi, rest) = rest.split_once(" ms, total ")?;
    let (total, _) = rest.split_once(" ms")?;
    Some((change.to_owned(), gi.parse().ok()?, total.parse().ok()?))
}

/// What one held-key phase measured.
struct Phase {
    frames: usize,
    fps: f64,
    gi_ms: f64,
    total_ms: f64,
}

/// Holds each of `keys` in turn for `hold`, and measures the frames of kind `change` that
/// arrive meanwhile.
fn phase(display: &Display, viewer: &mut Viewer, keys: &[&str], hold: Duration, change: &str) -> Result<Phase> {
    let mut lines = Vec::new();
    for key in keys {
        display.xdotool(&["keydown", key]).map_err(|e| anyhow!(e))?;
        lines.extend(viewer.collect(hold));
        display.xdotool(&["keyup", key]).map_err(|e| anyhow!(e))?;
    }
    lines.extend(viewer.collect(Duration::from_millis(300)));
    let frames: Vec<(Instant, f64, f64)> =
        lines.iter().filter_map(|(t, l)| parse_frame(l).filter(|f| f.0 == change).map(|f| (*t, f.1, f.2))).collect();
    if frames.len() < 3 {
        bail!("only {} {change} frames arrived while keys were held", frames.len());
    }
    let span = frames.last().expect("3 frames").0.duration_since(frames[0].0).as_secs_f64();
    Ok(Phase {
        frames: frames.len(),
        fps: (frames.len() - 1) as f64 / span,
        gi_ms: median(frames.iter().map(|f| f.1).collect()),
        total_ms: median(frames.iter().map(|f| f.2).collect()),
    })
}

pub fn bench(options: &Options) -> Result<()> {
    let display = Display::start(800, 600).map_err(|e| anyhow!(e))?;
    if !options.json {
        println!(
            "relume view at 512×512, {} threads: frames arriving while a held key moves the light (Right then Left, 1.5 s each) and the camera (W then S); medians",
            options.threads
        );
        println!(
            "{:<6} {:>10} {:>10} {:>10} {:>11} {:>11} {:>11}",
            "scene", "light fps", "light GI", "light tot.", "camera fps", "camera GI", "camera tot."
        );
    }
    for (label, name) in PAPER_SCENES {
        let (exe, cache) = prepare(name)?;
        let cache_arg = cache.to_string_lossy().into_owned();
        let scene = format!("builtin:{name}");
        let args = [
            "view",
            &scene,
            "--cache",
            &cache_arg,
            "--size",
            "512x512",
            "--no-overlay",
            "--max-spp",
            "8",
            "--out",
            "target/screenshot",
        ];
        let threads = options.threads.to_string();
        let mut viewer =
            Viewer::start(&exe, &args, &[("RAYON_NUM_THREADS", &threads)], &display, Duration::from_secs(60))
                .map_err(|e| anyhow!(e))?;
        viewer.wait_for("converged", Duration::from_secs(120)).map_err(|e| anyhow!(e))?;
        display.xdotool(&["windowfocus", "--sync", &viewer.window]).map_err(|e| anyhow!(e))?;
        let hold = Duration::from_millis(1500);
        let light = phase(&display, &mut viewer, &["Right", "Left"], hold, "lights")?;
        viewer.wait_for("converged", Duration::from_secs(120)).map_err(|e| anyhow!(e))?;
        let camera = phase(&display, &mut viewer, &["w", "s"], hold, "camera")?;
        if options.json {
            println!(
                "{}",
                serde_json::json!({
                    "bench": "view", "scene": label, "size": 512, "threads": options.threads,
                    "light_fps": light.fps, "light_gi_ms": light.gi_ms, "light_total_ms": light.total_ms, "light_frames": light.frames,
                    "camera_fps": camera.fps, "camera_gi_ms": camera.gi_ms, "camera_total_ms": camera.total_ms, "camera_frames": camera.frames,
                })
            );
        } else {
            println!(
                "{:<6} {:>10.1} {:>7.1} ms {:>7.1} ms {:>11.1} {:>8.1} ms {:>8.1} ms",
                label, light.fps, light.gi_ms, light.total_ms, camera.fps, camera.gi_ms, camera.total_ms
            );
        }
    }
    Ok(())
}
