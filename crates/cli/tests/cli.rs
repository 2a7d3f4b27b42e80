//! The `relume` binary run as a process: its main job and every error a user can cause
//! (one clear line, non-zero exit, never a panic).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn relume(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_relume")).args(args).output().expect("the binary runs")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("relume-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn fails_with(output: &Output, expected: &[&str]) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "expected failure, got success; stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "panicked: {stderr}");
    for e in expected {
        assert!(stderr.contains(e), "stderr lacks \"{e}\": {stderr}");
    }
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn bake_info_render_round_trip() {
    let dir = temp_dir("round-trip");
    let cache = dir.join("a.relume");
    let out =
        relume(&["bake", "builtin:cornell-spheres", "-o", path(&cache), "--gather-rays", "32", "--seed-rays", "256"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("cache points"));
    let info = relume(&["info", path(&cache)]);
    assert!(info.status.success());
    assert!(String::from_utf8_lossy(&info.stdout).contains("N = 32"));
    let frames = dir.join("frames");
    let stats = dir.join("stats.json");
    // `relume render` of the baked cache at 48×32 with 5,000 photons, statistics to `stats`.
    let render = |shots: &[&str]| {
        let common = ["render", "builtin:cornell-spheres", "--cache", path(&cache), "--size", "48x32"];
        let output = ["--out", path(&frames), "--stats", path(&stats), "--photons", "5000"];
        let args: Vec<&str> = common.iter().chain(shots).chain(&output).copied().collect();
        relume(&args)
    };
    let out = render(&["--orbit-light", "2", "--exr", "--spp", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["frame-000.png", "frame-001.png", "frame-000.exr"] {
        assert!(frames.join(f).is_file(), "{f} missing");
    }
    let json = std::fs::read_to_string(&stats).unwrap();
    assert!(json.contains("\"change\": \"lights\""), "{json}");
    // The front sphere on a turntable: object moves, reported.
    let out = render(&["--orbit-object", "front sphere", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = std::fs::read_to_string(&stats).unwrap();
    assert!(json.contains("\"change\": \"objects\"") && json.contains("\"rays_retraced\""), "{json}");
    let out = relume(&["render", "builtin:cornell-spheres", "--cache", path(&cache), "--orbit-object", "chair", "2"]);
    fails_with(&out, &["no object \"chair\"", "front sphere"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn demo_runs_on_the_builtin_scene() {
    let dir = temp_dir("demo");
    let out = relume(&["demo", "--out", path(&dir), "--frames", "2", "--size", "32x32"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("table 1") && stdout.contains("camera moving"), "{stdout}");
    assert!(dir.join("demo-000.png").is_file());
    // A second run reuses the cache it baked.
    let again = relume(&["demo", "--out", path(&dir), "--frames", "2", "--size", "32x32"]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("reusing"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn user_errors_are_one_clear_line() {
    let dir = temp_dir("errors");
    fails_with(&relume(&["bake", "/nonexistent/scene.glb", "-o", "x.relume"]), &["/nonexistent/scene.glb"]);
    fails_with(&relume(&["bake", "builtin:nope", "-o", "x.relume"]), &["no built-in scene", "nope"]);
    let bad_scene = dir.join("bad.gltf");
    std::fs::write(&bad_scene, "{ not json").unwrap();
    fails_with(&relume(&["bake", path(&bad_scene), "-o", "x.relume"]), &["bad.gltf"]);

    // A cache for scene a used with scene b.
    let cache = dir.join("a.relume");
    assert!(
        relume(&["bake", "builtin:cornell-spheres", "-o", path(&cache), "--gather-rays", "16", "--seed-rays", "128"])
            .status
            .success()
    );
    fails_with(
        &relume(&["render", "builtin:cornell-dragon", "--cache", path(&cache), "--out", path(&dir)]),
        &["baked for another scene"],
    );
    fails_with(
        &relume(&["render", "builtin:cornell-spheres", "--cache", "/nonexistent/c.relume", "--out", path(&dir)]),
        &["/nonexistent/c.relume"],
    );
    let garbage = dir.join("garbage.relume");
    std::fs::write(&garbage, b"garbage").unwrap();
    fails_with(&relume(&["info", path(&garbage)]), &["not a relume cache"]);

    let shots = dir.join("shots.json");
    std::fs::write(&shots, r#"{ "frames": [ { "camera": { "eye": [0, 0, 0] } } ] }"#).unwrap();
    fails_with(
        &relume(&[
            "render",
            "builtin:cornell-spheres",
            "--cache",
            path(&cache),
            "--shots",
            path(&shots),
            "--out",
            path(&dir),
        ]),
        &["shots.json", "target"],
    );
    fails_with(
        &relume(&["render", "builtin:cornell-spheres", "--cache", path(&cache), "--size", "0x5", "--out", path(&dir)]),
        &["--size"],
    );

    // An output directory that cannot be made (a file is in the way).
    let blocker = dir.join("file");
    std::fs::write(&blocker, b"").unwrap();
    let out_dir = blocker.join("frames");
    fails_with(
        &relume(&["render", "builtin:cornell-spheres", "--cache", path(&cache), "--out", path(&out_dir)]),
        &["cannot create output directory"],
    );
    fails_with(
        &relume(&[
            "bake",
            "builtin:cornell-spheres",
            "-o",
            path(&out_dir.join("x.relume")),
            "--gather-rays",
            "8",
            "--seed-rays",
            "64",
        ]),
        &["x.relume"],
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A glTF without triangles is one clear error for every command, before any work (it used
/// to panic in `render` while framing a default camera on empty bounds).
#[test]
fn a_scene_without_triangles_is_refused_by_every_command() {
    let dir = temp_dir("empty");
    let empty = dir.join("empty.gltf");
    std::fs::write(&empty, r#"{ "asset": { "version": "2.0" }, "scenes": [ { "nodes": [] } ], "scene": 0 }"#).unwrap();
    let cache = dir.join("c.relume");
    for args in [
        vec!["bake", path(&empty), "-o", path(&cache)],
        vec!["render", path(&empty), "--cache", path(&cache), "--orbit-camera", "3", "--out", path(&dir)],
        vec!["view", path(&empty), "--cache", path(&cache)],
    ] {
        let out = relume(&args);
        // `view` may stop earlier for want of a display; either way one clear line, no panic.
        if args[0] == "view" && String::from_utf8_lossy(&out.stderr).contains("no display") {
            fails_with(&out, &["no display"]);
        } else {
            fails_with(&out, &["empty.gltf", "no triangles"]);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A Cornell box exported without its camera renders lit from the default camera: it looks
/// in through the open side instead of at the back of a wall.
#[test]
fn a_camera_less_room_is_seen_from_its_open_side() {
    let dir = temp_dir("no-camera");
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    scene.cameras.clear();
    let file = dir.join("box.glb");
    std::fs::write(&file, geometry::export_glb(&scene)).unwrap();
    let cache = dir.join("box.relume");
    assert!(
        relume(&["bake", path(&file), "-o", path(&cache), "--gather-rays", "16", "--seed-rays", "128"])
            .status
            .success()
    );
    let frames = dir.join("frames");
    let out = relume(&[
        "render",
        path(&file),
        "--cache",
        path(&cache),
        "--size",
        "32x32",
        "--spp",
        "1",
        "--exr",
        "--out",
        path(&frames),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("is black"), "{stderr}");
    let image = render::Image::load_exr(&frames.join("frame-000.exr")).unwrap();
    let lit = image.pixels.iter().filter(|p| p.max_element() > 0.0).count();
    assert!(lit * 2 > image.pixels.len(), "only {lit} of {} pixels lit", image.pixels.len());
    std::fs::remove_dir_all(&dir).unwrap();
}
