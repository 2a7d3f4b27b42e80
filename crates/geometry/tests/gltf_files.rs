//! glTF import on the committed scenes and on hand-made bad files: every bad file is an
//! error that names the file and the problem, never a panic.

use geometry::{ImportOptions, NonFinitePolicy, builtin_scene, import_gltf};
use std::path::{Path, PathBuf};

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

/// A fresh directory for one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("relume-gltf-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn committed_scenes_match_the_builtin_ones() {
    for &name in geometry::BUILTIN_SCENES {
        let path = assets().join(format!("{name}.glb"));
        let (scene, report) = import_gltf(&path, ImportOptions::default()).unwrap();
        let builtin = builtin_scene(name).unwrap();
        assert_eq!(report.degenerate_triangles, 0, "{name}");
        assert!(report.warnings.is_empty(), "{name}: {:?}", report.warnings);
        assert_eq!(scene.n_triangles(), builtin.n_triangles(), "{name}");
        // `cargo xtask assets` regenerates the files; a stale file fails here.
        assert_eq!(
            scene.fingerprint(),
            builtin.fingerprint(),
            "{name}: assets/{name}.glb is stale, run `cargo xtask assets`"
        );
        assert_eq!(scene.emitters().len(), 2);
        assert_eq!(scene.cameras.len(), 1);
        assert!((scene.cameras[0].yfov.to_degrees() - 39.3077).abs() < 1e-3);
    }
}

/// A minimal `.gltf` with one triangle whose buffer is embedded as base64, built from the
/// given positions and indices; `extra` is merged into the top-level object.
fn gltf_json(positions: &[[f32; 3]], indices: &[u32], extra: serde_json::Value) -> String {
    let mut bytes: Vec<u8> = positions.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    let index_offset = bytes.len();
    bytes.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
    let base64 = base64_encode(&bytes);
    let mut doc = serde_json::json!({
        "asset": { "version": "2.0" },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "mesh": 0 }],
        "meshes": [{ "name": "tri", "primitives": [{ "attributes": { "POSITION": 0 }, "indices": 1 }] }],
        "accessors": [
            { "bufferView": 0, "componentType": 5126, "count": positions.len(), "type": "VEC3",
              "min": [-10.0, -10.0, -10.0], "max": [10.0, 10.0, 10.0] },
            { "bufferView": 1, "componentType": 5125, "count": indices.len(), "type": "SCALAR" }
        ],
        "bufferViews": [
            { "buffer": 0, "byteOffset": 0, "byteLength": index_offset },
            { "buffer": 0, "byteOffset": index_offset, "byteLength": indices.len() * 4 }
        ],
        "buffers": [{ "byteLength": bytes.len(), "uri": format!("data:application/octet-stream;base64,{base64}") }]
    });
    if let serde_json::Value::Object(extra) = extra {
        for (k, v) in extra {
            doc[k] = v;
        }
    }
    doc.to_string()
}

fn base64_encode(bytes: &[u8]) -> String {
    const ALPHABET: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

const TRIANGLE: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

/// Writes `text` as `name` in a fresh directory and imports it, expecting an error whose
/// message contains the file name and every one of `expected`.
fn check_error(test: &str, name: &str, contents: &[u8], expected: &[&str]) {
    let dir = temp_dir(test);
    let path = dir.join(name);
    std::fs::write(&path, contents).unwrap();
    let message = match import_gltf(&path, ImportOptions::default()) {
        Ok(_) => panic!("{name} imported, expected an error mentioning {expected:?}"),
        Err(e) => e.to_string(),
    };
    assert!(message.contains(name), "message does not name the file: {message}");
    for e in expected {
        assert!(message.contains(e), "message lacks \"{e}\": {message}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_good_hand_made_file_imports() {
    let dir = temp_dir("good");
    let path = dir.join("tri.gltf");
    std::fs::write(&path, gltf_json(&TRIANGLE, &[0, 1, 2], serde_json::json!({}))).unwrap();
    let (scene, report) = import_gltf(&path, ImportOptions::default()).unwrap();
    assert_eq!(scene.n_triangles(), 1);
    // No material: white diffuse, with a warning.
    assert_eq!(scene.materials()[0].albedo, glam::Vec3::ONE);
    assert!(report.warnings.iter().any(|w| w.contains("no material")));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_external_buffer() {
    let mut doc: serde_json::Value =
        serde_json::from_str(&gltf_json(&TRIANGLE, &[0, 1, 2], serde_json::json!({}))).unwrap();
    doc["buffers"][0]["uri"] = serde_json::json!("geometry.bin");
    check_error("missing-buffer", "scene.gltf", doc.to_string().as_bytes(), &["buffer 0", "geometry.bin"]);
}

#[test]
fn unsupported_required_extension() {
    let extra = serde_json::json!({ "extensionsUsed": ["KHR_draco_mesh_compression"], "extensionsRequired": ["KHR_draco_mesh_compression"] });
    check_error(
        "extension",
        "draco.gltf",
        gltf_json(&TRIANGLE, &[0, 1, 2], extra).as_bytes(),
        &["KHR_draco_mesh_compression"],
    );
}

#[test]
fn nan_vertex() {
    let positions = [[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]];
    check_error(
        "nan",
        "nan.gltf",
        gltf_json(&positions, &[0, 1, 2], serde_json::json!({})).as_bytes(),
        &["mesh tri", "vertex 1", "non-finite"],
    );
}

#[test]
fn nan_vertex_dropped_when_asked() {
    let dir = temp_dir("nan-drop");
    let path = dir.join("nan.gltf");
    let positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [f32::INFINITY, 0.0, 0.0]];
    std::fs::write(&path, gltf_json(&positions, &[0, 1, 2, 0, 3, 2], serde_json::json!({}))).unwrap();
    let (scene, report) = import_gltf(&path, ImportOptions { non_finite: NonFinitePolicy::Drop }).unwrap();
    assert_eq!((scene.n_triangles(), report.non_finite_triangles), (1, 1));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn index_out_of_range() {
    check_error(
        "index",
        "index.gltf",
        gltf_json(&TRIANGLE, &[0, 1, 7], serde_json::json!({})).as_bytes(),
        &["index 7", "out of range"],
    );
}

/// The structure the glTF crate's validation leaves out and its reader panics on (found by
/// the fuzz targets of `tests/fuzz.rs`): each must be a clear error.
#[test]
fn malformed_accessors_are_errors_not_panics() {
    let with_primitive = |primitive: serde_json::Value| {
        let mut doc: serde_json::Value =
            serde_json::from_str(&gltf_json(&TRIANGLE, &[0, 1, 2], serde_json::json!({}))).unwrap();
        doc["meshes"][0]["primitives"][0] = primitive;
        doc.to_string()
    };
    let cases = [
        (
            "position",
            with_primitive(serde_json::json!({ "attributes": { "POSITION": 2147483647 }, "indices": 1 })),
            "accessor 2147483647 does not exist",
        ),
        (
            "indices-float",
            with_primitive(serde_json::json!({ "attributes": { "POSITION": 0 }, "indices": 0 })),
            "indices accessor 0 is not of unsigned",
        ),
        (
            "indices-missing",
            with_primitive(serde_json::json!({ "attributes": { "POSITION": 0 }, "indices": 9 })),
            "accessor 9 does not exist",
        ),
    ];
    for (test, text, expected) in cases {
        check_error(test, "bad.gltf", text.as_bytes(), &["mesh 0 primitive 0", expected]);
    }
    // A count far beyond the buffer: refused before anything is allocated for it.
    let mut doc: serde_json::Value =
        serde_json::from_str(&gltf_json(&TRIANGLE, &[0, 1, 2], serde_json::json!({}))).unwrap();
    doc["accessors"][0]["count"] = serde_json::json!(1u64 << 40);
    doc["meshes"][0]["primitives"][0] = serde_json::json!({ "attributes": { "POSITION": 0 } });
    check_error("huge-count", "huge.gltf", doc.to_string().as_bytes(), &["accessor 0", "do not fit its buffer view"]);
}

#[test]
fn degenerate_triangles_are_dropped_and_counted() {
    let dir = temp_dir("degenerate");
    let path = dir.join("degenerate.gltf");
    let positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0]];
    std::fs::write(&path, gltf_json(&positions, &[0, 1, 2, 0, 1, 3, 2, 2, 2], serde_json::json!({}))).unwrap();
    let (scene, report) = import_gltf(&path, ImportOptions::default()).unwrap();
    assert_eq!((scene.n_triangles(), report.degenerate_triangles), (1, 2));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn not_gltf_at_all() {
    check_error("garbage", "garbage.gltf", b"this is not json", &["cannot read or parse"]);
    check_error("empty", "empty.glb", b"", &["cannot read or parse"]);
}

#[test]
fn truncated_glb() {
    let bytes = std::fs::read(assets().join("cornell-spheres.glb")).unwrap();
    for cut in [12, 20, 100, bytes.len() / 2, bytes.len() - 1] {
        check_error(&format!("truncated-{cut}"), "cut.glb", &bytes[..cut], &["cut.glb"]);
    }
}

#[test]
fn missing_file() {
    let path = Path::new("/nonexistent/relume/scene.glb");
    let message = import_gltf(path, ImportOptions::default()).err().unwrap().to_string();
    assert!(message.contains("/nonexistent/relume/scene.glb"), "{message}");
}

#[test]
fn lights_and_cameras_follow_node_transforms() {
    let extra = serde_json::json!({
        "extensionsUsed": ["KHR_lights_punctual"],
        "extensions": { "KHR_lights_punctual": { "lights": [
            { "type": "spot", "color": [1.0, 0.5, 0.25], "intensity": 8.0, "spot": { "innerConeAngle": 0.1, "outerConeAngle": 0.4 } },
            { "type": "directional", "intensity": 3.0 }
        ] } },
        "cameras": [{ "type": "perspective", "perspective": { "yfov": 0.8, "znear": 0.01 } }],
        "scenes": [{ "nodes": [0, 1] }],
        "nodes": [
            { "mesh": 0 },
            { "translation": [1.0, 2.0, 3.0], "children": [2, 3, 4] },
            // Rotated 90° about +X: local −Z becomes world +Y... then the parent's translation.
            { "rotation": [std::f32::consts::FRAC_1_SQRT_2, 0.0, 0.0, std::f32::consts::FRAC_1_SQRT_2], "extensions": { "KHR_lights_punctual": { "light": 0 } } },
            { "rotation": [std::f32::consts::FRAC_1_SQRT_2, 0.0, 0.0, std::f32::consts::FRAC_1_SQRT_2], "extensions": { "KHR_lights_punctual": { "light": 1 } } },
            { "translation": [0.0, 0.0, 5.0], "camera": 0 }
        ]
    });
    let dir = temp_dir("lights");
    let path = dir.join("lights.gltf");
    std::fs::write(&path, gltf_json(&TRIANGLE, &[0, 1, 2], extra)).unwrap();
    let (scene, _) = import_gltf(&path, ImportOptions::default()).unwrap();
    use geometry::LightKind;
    assert_eq!(scene.lights().len(), 2);
    match scene.lights()[0].kind {
        LightKind::Spot { position, direction, cone } => {
            assert!((position - glam::Vec3::new(1.0, 2.0, 3.0)).length() < 1e-6);
            assert!((direction - glam::Vec3::Y).length() < 1e-5, "{direction}");
            assert_eq!((cone.inner_cone, cone.outer_cone), (0.1, 0.4));
        }
        other => panic!("{other:?}"),
    }
    assert!((scene.lights()[0].intensity - glam::Vec3::new(8.0, 4.0, 2.0)).length() < 1e-6);
    assert!(
        matches!(scene.lights()[1].kind, LightKind::Directional { direction } if (direction - glam::Vec3::Y).length() < 1e-5)
    );
    let camera = &scene.cameras[0];
    assert!((camera.eye - glam::Vec3::new(1.0, 2.0, 8.0)).length() < 1e-6);
    assert!((camera.forward - -glam::Vec3::Z).length() < 1e-6);
    assert_eq!(camera.yfov, 0.8);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every built-in object is a node of its own: the file reads back with the same objects at
/// the same poses, and a pose set before export is the node's transform after import.
#[test]
fn objects_and_poses_round_trip_through_glb() {
    use geometry::Pose;
    use glam::{Quat, Vec3};
    let mut scene = builtin_scene("cornell-dragon").unwrap();
    let names: Vec<&str> = scene.objects().iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["box", "light", "dragon"]);
    let dragon = scene.find_object("dragon").unwrap();
    let pose = Pose::new(Vec3::new(0.3, 0.01, 0.25), Quat::from_rotation_y(0.5), 0.9).unwrap();
    scene.set_pose(dragon, pose).unwrap();
    let dir = temp_dir("objects");
    let path = dir.join("posed.glb");
    std::fs::write(&path, geometry::export_glb(&scene)).unwrap();
    let (back, _) = import_gltf(&path, ImportOptions::default()).unwrap();
    assert_eq!(back.objects().len(), 3);
    for (a, b) in scene.objects().iter().zip(back.objects()) {
        assert_eq!((&a.name, &a.triangles, a.pose), (&b.name, &b.triangles, b.pose));
    }
    // World space at the pose is a function of object space and pose only: bit for bit.
    let first_difference = |a: &[glam::Vec3], b: &[glam::Vec3]| a.iter().zip(b).position(|(p, q)| p != q);
    assert_eq!(back.positions().len(), scene.positions().len());
    let (world, local) = (back.positions(), back.local_positions());
    assert_eq!(first_difference(local, scene.local_positions()), None);
    assert_eq!(
        first_difference(world, scene.positions()),
        None,
        "{:?}",
        first_difference(world, scene.positions()).map(|i| (world[i], scene.positions()[i]))
    );
}

/// A node whose transform is not a similarity (non-uniform scale, under a rotated parent)
/// keeps the rigid part as its pose and its vertices get the rest: the world positions are
/// the node transform's.
#[test]
fn non_uniform_node_transforms_are_split_into_pose_and_vertices() {
    let positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let extra = serde_json::json!({
        "scenes": [{ "nodes": [1] }],
        "nodes": [
            { "mesh": 0, "scale": [2.0, 1.0, 0.5] },
            { "children": [0], "translation": [1.0, 2.0, 3.0], "rotation": [0.0, 0.38268343, 0.0, 0.9238795] }
        ]
    });
    let dir = temp_dir("nonuniform");
    let path = dir.join("n.gltf");
    std::fs::write(&path, gltf_json(&positions, &[0, 1, 2], extra)).unwrap();
    let (scene, _) = import_gltf(&path, ImportOptions::default()).unwrap();
    assert_eq!(scene.objects().len(), 1);
    let m = glam::Mat4::from_rotation_translation(
        glam::Quat::from_xyzw(0.0, 0.38268343, 0.0, 0.9238795),
        glam::Vec3::new(1.0, 2.0, 3.0),
    ) * glam::Mat4::from_scale(glam::Vec3::new(2.0, 1.0, 0.5));
    for (p, q) in positions.iter().zip(scene.positions()) {
        let expected = m.transform_point3(glam::Vec3::from(*p));
        assert!((expected - *q).length() < 1e-5, "{expected} vs {q}");
    }
    let pose = scene.objects()[0].pose;
    assert!((pose.translation - glam::Vec3::new(1.0, 2.0, 3.0)).length() < 1e-5);
    assert_eq!(pose.scale, 1.0);
}
