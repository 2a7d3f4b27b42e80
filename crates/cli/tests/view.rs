//! `relume view` end to end: the real binary in a window on a virtual X display (Xvfb),
//! driven by xdotool (keys and mouse through XTEST, as a person's input arrives), judged by
//! screenshots of the window (xwd).
//!
//! Needs Xvfb, xdotool and xwd (Debian: xvfb, xdotool, x11-apps; `.ci/run` installs them).
//! Without them the test says so and passes, unless RELUME_REQUIRE_XVFB=1 (set by `.ci/run`),
//! where it fails.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;
use tests::xvfb::{Display, Screenshot, Viewer};

const TIMEOUT: Duration = Duration::from_secs(120);

fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_relume"))
}

/// Luminance-weighted centroid x of where `after` is brighter than `before`, and of where it
/// is darker, in pixels.
fn centroids_of_change(before: &Screenshot, after: &Screenshot) -> (f64, f64, f64) {
    let (a, b) = (before.luminance(), after.luminance());
    let (mut brighter, mut darker) = ((0.0, 0.0), (0.0, 0.0));
    let mut total = 0.0;
    for (i, (x0, x1)) in a.iter().zip(&b).enumerate() {
        let d = (*x1 - *x0) as f64;
        let x = (i % before.width) as f64;
        total += d.abs();
        if d > 0.0 {
            brighter = (brighter.0 + d * x, brighter.1 + d);
        } else {
            darker = (darker.0 - d * x, darker.1 - d);
        }
    }
    (brighter.0 / brighter.1.max(1e-9), darker.0 / darker.1.max(1e-9), total / a.len() as f64)
}

/// The horizontal shift (pixels, positive = right) that best maps the column profile of
/// `before` onto that of `after`.
fn horizontal_shift(before: &Screenshot, after: &Screenshot) -> i64 {
    let profile = |s: &Screenshot| -> Vec<f64> {
        let l = s.luminance();
        (0..s.width).map(|x| (0..s.height).map(|y| l[y * s.width + x] as f64).sum::<f64>() / s.height as f64).collect()
    };
    let (p, q) = (profile(before), profile(after));
    let w = p.len() as i64;
    (-60..=60i64)
        .map(|s| {
            let xs = (s.max(0)..(w + s.min(0))).map(|x| (q[x as usize] - p[(x - s) as usize]).powi(2));
            let n = (w - s.abs()) as f64;
            (s, xs.sum::<f64>() / n)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("shifts")
        .0
}

#[test]
fn the_viewer_follows_keys_and_mouse() {
    if let Some(tool) = tests::xvfb::missing_tool() {
        let required = std::env::var("RELUME_REQUIRE_XVFB").is_ok_and(|v| v == "1");
        assert!(
            !required,
            "{tool} is not installed, and RELUME_REQUIRE_XVFB=1 requires this test to run (apt-get install xvfb xdotool x11-apps)"
        );
        eprintln!(
            "SKIPPED the viewer end-to-end test: {tool} is not installed (apt-get install xvfb xdotool x11-apps)"
        );
        return;
    }
    let dir = tests::temp_dir("view");
    let cache = dir.join("a.relume");
    let status = Command::new(exe())
        .args(["bake", "builtin:cornell-spheres", "--gather-rays", "64", "--seed-rays", "512", "--out"])
        .arg(&cache)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());

    let display = Display::start(640, 480).unwrap();
    let (cache_arg, out_arg) = (cache.to_string_lossy().into_owned(), dir.to_string_lossy().into_owned());
    let args = [
        "view",
        "builtin:cornell-spheres",
        "--cache",
        &cache_arg,
        "--size",
        "256x256",
        "--no-overlay",
        "--max-spp",
        "8",
        "--photons",
        "20000",
        "--out",
        &out_arg,
    ];
    let mut viewer = Viewer::start(&exe(), &args, &[], &display, TIMEOUT).unwrap();
    let at_rest = viewer.settled_screenshot(&display, " first:", TIMEOUT).unwrap();
    assert_eq!((at_rest.width, at_rest.height), (256, 256));
    let mean = at_rest.luminance().iter().sum::<f32>() / (256.0 * 256.0);
    assert!(mean > 20.0, "the window shows the scene, not a black frame (mean luminance {mean})");

    display.xdotool(&["windowfocus", "--sync", &viewer.window]).unwrap();

    // Hold the Right arrow: the bulb (which starts left of the middle, 0.13 m from the red
    // wall and 0.43 m from the green one) moves right as seen from the camera, ~0.2 m in
    // 0.7 s, so the lit region moves right.
    display.xdotool(&["keydown", "Right"]).unwrap();
    std::thread::sleep(Duration::from_millis(700));
    display.xdotool(&["keyup", "Right"]).unwrap();
    let light_moved = viewer.settled_screenshot(&display, " lights:", TIMEOUT).unwrap();
    let (brighter, darker, change) = centroids_of_change(&at_rest, &light_moved);
    eprintln!("light moved: mean |Δ| {change:.2}, brighter at x = {brighter:.1}, darker at x = {darker:.1}");
    assert!(change > 1.0, "moving the light changed the picture (mean |Δ| {change:.2} of 255)");
    assert!(
        brighter > darker + 10.0,
        "the picture got brighter right of where it got darker: brighter at x = {brighter:.1}, darker at x = {darker:.1}"
    );
    let light_frames = viewer.log.iter().filter(|l| l.contains(" lights:")).count();
    assert!(light_frames >= 2, "held keys give a stream of frames, not one jump: {light_frames} light frames");

    // Drag with the right button: the scene pans right with the mouse.
    let (x, y, _, _) = viewer.geometry(&display).unwrap();
    let (cx, cy) = ((x + 128).to_string(), (y + 128).to_string());
    display.xdotool(&["mousemove", &cx, &cy, "mousedown", "3"]).unwrap();
    for _ in 0..6 {
        display.xdotool(&["mousemove_relative", "--", "5", "0"]).unwrap();
        std::thread::sleep(Duration::from_millis(30));
    }
    display.xdotool(&["mouseup", "3"]).unwrap();
    let panned = viewer.settled_screenshot(&display, " camera:", TIMEOUT).unwrap();
    let shift = horizontal_shift(&light_moved, &panned);
    eprintln!("panned: picture moved {shift} px");
    assert!(
        (15..=60).contains(&shift),
        "a 30-pixel drag right moves the picture right by about that much: measured {shift} px"
    );

    // P saves the picture as PNG and EXR, C appends the view to a shots file.
    display.xdotool(&["key", "p", "c"]).unwrap();
    viewer.wait_for("saved", TIMEOUT).unwrap();
    viewer.wait_for("view-shots.json", TIMEOUT).unwrap();
    assert!(dir.join("view-000.png").is_file() && dir.join("view-000.exr").is_file());
    let shots = render::Shots::parse(&std::fs::read_to_string(dir.join("view-shots.json")).unwrap()).unwrap();
    assert_eq!(shots.frames.len(), 1);
    assert_eq!(shots.frames[0].lights[0].name.as_deref(), Some("bulb"));

    // Escape closes the window and the program ends.
    display.xdotool(&["key", "Escape"]).unwrap();
    let start = std::time::Instant::now();
    while viewer.running() && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(!viewer.running(), "Escape quits");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn without_a_display_the_viewer_says_so() {
    let out = Command::new(exe())
        .args(["view", "builtin:cornell-spheres", "--cache", "/nonexistent.relume"])
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .env_remove("WAYLAND_SOCKET")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no display") && stderr.contains("relume render") && !stderr.contains("panicked"),
        "{stderr}"
    );
    // A display that is named but does not exist is the same clear error.
    let out = Command::new(exe())
        .args(["view", "builtin:cornell-spheres", "--cache", "/nonexistent.relume"])
        .env("DISPLAY", ":149")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("no display") && stderr.contains("Failed to open connection") && !stderr.contains("panicked"),
        "{stderr}"
    );
}
