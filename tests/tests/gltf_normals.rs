//! glTF normals, end to end: a primitive without `NORMAL` gets flat normals (the glTF spec
//! says a client must use them), so a cube whose faces share corner vertices renders as the
//! same cube written with explicit flat normals.

use geometry::{Bvh, ImportOptions, Light, LightKind, Scene};
use glam::Vec3;
use render::pathtracer::{PathSettings, Progressive};

/// A `.glb` of the unit cube: with `explicit_normals`, four vertices per face carrying the
/// face's normal; without, the eight corners shared by the faces and no `NORMAL`. The
/// triangles come in the same order, with the same corners, either way.
fn cube_glb(explicit_normals: bool) -> Vec<u8> {
    let corner = |i: u32| [(i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32];
    // Counter-clockwise seen from outside.
    let faces: [[u32; 4]; 6] = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let (mut positions, mut normals, mut indices) = (Vec::new(), Vec::new(), Vec::new());
    if explicit_normals {
        for quad in faces {
            let p = quad.map(|i| Vec3::from(corner(i)));
            let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize();
            let base = positions.len() as u32;
            positions.extend(p.map(|v| v.to_array()));
            normals.extend([n.to_array(); 4]);
            indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
        }
    } else {
        positions.extend((0..8).map(corner));
        for q in faces {
            indices.extend([q[0], q[1], q[2], q[0], q[2], q[3]]);
        }
    }
    let floats = |v: &[[f32; 3]]| -> Vec<u8> { v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect() };
    let mut bin = floats(&positions);
    let normal_offset = bin.len();
    bin.extend(floats(&normals));
    let index_offset = bin.len();
    bin.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
    let mut attributes = serde_json::json!({ "POSITION": 0 });
    let mut accessors = vec![
        serde_json::json!({ "bufferView": 0, "componentType": 5126, "count": positions.len(), "type": "VEC3", "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0] }),
    ];
    let mut views = vec![serde_json::json!({ "buffer": 0, "byteOffset": 0, "byteLength": normal_offset })];
    if explicit_normals {
        attributes["NORMAL"] = serde_json::json!(2);
    }
    accessors
        .push(serde_json::json!({ "bufferView": 1, "componentType": 5125, "count": indices.len(), "type": "SCALAR" }));
    views.push(serde_json::json!({ "buffer": 0, "byteOffset": index_offset, "byteLength": indices.len() * 4 }));
    accessors
        .push(serde_json::json!({ "bufferView": 2, "componentType": 5126, "count": normals.len(), "type": "VEC3" }));
    views.push(
        serde_json::json!({ "buffer": 0, "byteOffset": normal_offset, "byteLength": index_offset - normal_offset }),
    );
    let json = serde_json::json!({
        "asset": { "version": "2.0" },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "mesh": 0 }],
        "meshes": [{ "name": "cube", "primitives": [{ "attributes": attributes, "indices": 1 }] }],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{ "byteLength": bin.len() }]
    });
    tests::fuzz::glb_pack(json.to_string().into_bytes(), bin)
}

fn import(explicit_normals: bool) -> Scene {
    let (mut scene, _) =
        geometry::import_gltf_slice(&cube_glb(explicit_normals), "cube.glb", ImportOptions::default()).unwrap();
    scene
        .add_light(Light {
            name: "key".into(),
            intensity: Vec3::splat(2.0),
            kind: LightKind::Point { position: Vec3::new(2.0, 3.0, 2.5) },
        })
        .expect("a valid light");
    scene
}

#[test]
fn a_cube_without_normals_is_shaded_flat() {
    let (flat, explicit) = (import(false), import(true));
    assert_eq!(flat.n_triangles(), 12);
    for scene in [&flat, &explicit] {
        for t in 0..scene.n_triangles() as u32 {
            // At a corner the shared vertex would have carried an averaged normal.
            for (b1, b2) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0 / 3.0, 1.0 / 3.0)] {
                let point = scene.surface_point(t, b1, b2);
                assert!(point.shading_normal.abs_diff_eq(point.geometric_normal, 1e-6), "triangle {t}: {point:?}");
            }
        }
    }
    // The same picture: a path-traced view of both, seen from a corner so three faces show.
    let camera = geometry::Camera::look_at("view", Vec3::new(2.2, 1.8, 2.6), Vec3::splat(0.5), Vec3::Y, 0.8).unwrap();
    let render = |scene: &Scene| {
        let mut progressive = Progressive::new(24, 24);
        progressive.refine(scene, scene.lights(), &Bvh::build(scene), &camera, &PathSettings::default(), 4);
        progressive.image()
    };
    let (a, b) = (render(&flat), render(&explicit));
    assert!(a.pixels.iter().any(|p| p.max_element() > 0.0), "the cube is lit");
    for (i, (x, y)) in a.pixels.iter().zip(&b.pixels).enumerate() {
        assert!(x.abs_diff_eq(*y, 1e-6 * y.max_element().max(1e-3)), "pixel {i}: {x} without normals, {y} with");
    }
}
