//! Writes a [`Scene`] as a binary glTF (`.glb`) that [`crate::import_gltf`] reads back to the
//! same scene: one node per object carrying its pose, with one mesh in object space (one
//! primitive per material, sharing the vertex arrays), the
//! materials, the textures as PNG, `KHR_lights_punctual` lights and perspective cameras.
//! `cargo xtask assets` uses it to write `assets/cornell-spheres.glb` and
//! `assets/cornell-dragon.glb`.

use crate::scene::{LightKind, Scene, Specular};
use glam::{Mat3, Quat, Vec3};
use serde_json::{Value, json};

/// The scene as `.glb` bytes.
pub fn export_glb(scene: &Scene) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let mut views: Vec<Value> = Vec::new();
    let mut accessors: Vec<Value> = Vec::new();
    let mut push_view = |bin: &mut Vec<u8>, bytes: &[u8], target: Option<u32>| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let mut view = json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len() });
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        bin.extend_from_slice(bytes);
        views.push(view);
        views.len() - 1
    };
    const ARRAY_BUFFER: u32 = 34962;
    const ELEMENT_ARRAY_BUFFER: u32 = 34963;
    const FLOAT: u32 = 5126;
    const UNSIGNED_INT: u32 = 5125;

    // One mesh per object, in its own space, on a node carrying its pose; one primitive per
    // run of triangles with the same material, so that the import reads the triangles back
    // in the same order.
    let mut meshes = Vec::new();
    let mut nodes = Vec::new();
    for (o, object) in scene.objects().iter().enumerate() {
        let vertices = object.vertices.start as usize..object.vertices.end as usize;
        let n_vertices = vertices.len();
        let positions = &scene.local_positions()[vertices.clone()];
        let bounds = crate::scene::Bounds::from_points(positions.iter().copied());
        let first = accessors.len();
        let v = push_view(&mut bin, bytemuck::cast_slice(positions), Some(ARRAY_BUFFER));
        accessors.push(json!({ "bufferView": v, "componentType": FLOAT, "count": n_vertices, "type": "VEC3",
            "min": bounds.min.to_array(), "max": bounds.max.to_array() }));
        let v = push_view(&mut bin, bytemuck::cast_slice(&scene.local_normals()[vertices.clone()]), Some(ARRAY_BUFFER));
        accessors.push(json!({ "bufferView": v, "componentType": FLOAT, "count": n_vertices, "type": "VEC3" }));
        let v = push_view(&mut bin, bytemuck::cast_slice(&scene.uvs()[vertices]), Some(ARRAY_BUFFER));
        accessors.push(json!({ "bufferView": v, "componentType": FLOAT, "count": n_vertices, "type": "VEC2" }));

        let mut primitives = Vec::new();
        let (end, ids) = (object.triangles.end as usize, scene.material_ids());
        let mut start = object.triangles.start as usize;
        while start < end {
            let material = ids[start];
            let run = start + ids[start..end].iter().position(|&m| m != material).unwrap_or(end - start);
            let indices: Vec<[u32; 3]> =
                scene.triangles()[start..run].iter().map(|t| t.map(|i| i - object.vertices.start)).collect();
            let v = push_view(&mut bin, bytemuck::cast_slice(&indices), Some(ELEMENT_ARRAY_BUFFER));
            accessors.push(
                json!({ "bufferView": v, "componentType": UNSIGNED_INT, "count": indices.len() * 3, "type": "SCALAR" }),
            );
            primitives.push(json!({ "attributes": { "POSITION": first, "NORMAL": first + 1, "TEXCOORD_0": first + 2 },
                "indices": accessors.len() - 1, "material": material, "mode": 4 }));
            start = run;
        }
        meshes.push(json!({ "name": object.name, "primitives": primitives }));
        let mut node = json!({ "name": object.name, "mesh": o });
        let pose = object.pose;
        if pose.translation != Vec3::ZERO {
            node["translation"] = json!(pose.translation.to_array());
        }
        if pose.rotation != Quat::IDENTITY {
            node["rotation"] = json!(pose.rotation.to_array());
        }
        if pose.scale != 1.0 {
            node["scale"] = json!([pose.scale, pose.scale, pose.scale]);
        }
        nodes.push(node);
    }

    let mut images = Vec::new();
    for texture in scene.textures() {
        let png = encode_png(texture);
        let v = push_view(&mut bin, &png, None);
        images.push(json!({ "bufferView": v, "mimeType": "image/png" }));
    }
    let textures: Vec<Value> = (0..images.len()).map(|i| json!({ "source": i })).collect();

    let mut extensions_used: Vec<&str> = Vec::new();
    let mut use_extension = |name: &'static str| {
        if !extensions_used.contains(&name) {
            extensions_used.push(name);
        }
    };
    let materials: Vec<Value> = scene
        .materials()
        .iter()
        .map(|m| {
            let (metallic, roughness) = if m.specular == Specular::Mirror { (1.0, 0.0) } else { (0.0, 1.0) };
            let mut pbr = json!({ "baseColorFactor": [m.albedo.x, m.albedo.y, m.albedo.z, 1.0],
                "metallicFactor": metallic, "roughnessFactor": roughness });
            if let Some(t) = m.albedo_texture {
                pbr["baseColorTexture"] = json!({ "index": t });
            }
            let mut material = json!({ "name": m.name, "pbrMetallicRoughness": pbr, "doubleSided": m.double_sided });
            let mut extensions = serde_json::Map::new();
            if m.is_emissive() {
                // glTF keeps emissiveFactor in [0, 1]; the rest goes into the strength.
                let strength = m.emission.max_element();
                material["emissiveFactor"] = json!((m.emission / strength).to_array());
                if strength != 1.0 {
                    extensions
                        .insert("KHR_materials_emissive_strength".into(), json!({ "emissiveStrength": strength }));
                    use_extension("KHR_materials_emissive_strength");
                }
            }
            if let Specular::Dielectric { ior } = m.specular {
                extensions.insert("KHR_materials_transmission".into(), json!({ "transmissionFactor": 1.0 }));
                extensions.insert("KHR_materials_ior".into(), json!({ "ior": ior }));
                use_extension("KHR_materials_transmission");
                use_extension("KHR_materials_ior");
            }
            if !extensions.is_empty() {
                material["extensions"] = Value::Object(extensions);
            }
            material
        })
        .collect();

    let mut lights = Vec::new();
    for light in scene.lights().iter() {
        // glTF lights shine along −Z and are white-coloured with a scalar intensity.
        let strength = light.intensity.max_element();
        let color = if strength > 0.0 { light.intensity / strength } else { Vec3::ONE };
        let mut l = json!({ "name": light.name, "color": color.to_array(), "intensity": strength });
        let (position, direction) = match light.kind {
            LightKind::Point { position } => {
                l["type"] = json!("point");
                (position, None)
            }
            LightKind::Spot { position, direction, cone } => {
                l["type"] = json!("spot");
                l["spot"] = json!({ "innerConeAngle": cone.inner_cone, "outerConeAngle": cone.outer_cone });
                (position, Some(direction))
            }
            LightKind::Directional { direction } => {
                l["type"] = json!("directional");
                (Vec3::ZERO, Some(direction))
            }
        };
        lights.push(l);
        let mut node = json!({ "name": light.name, "translation": position.to_array(),
            "extensions": { "KHR_lights_punctual": { "light": lights.len() - 1 } } });
        if let Some(direction) = direction {
            node["rotation"] = json!(Quat::from_rotation_arc(-Vec3::Z, direction).to_array());
        }
        nodes.push(node);
        use_extension("KHR_lights_punctual");
    }
    let mut cameras = Vec::new();
    for (i, camera) in scene.cameras.iter().enumerate() {
        cameras.push(json!({ "name": camera.name, "type": "perspective",
            "perspective": { "yfov": camera.yfov, "znear": 0.001 } }));
        // Local axes: +X right, +Y up, −Z forward.
        let rotation = Quat::from_mat3(&Mat3::from_cols(camera.right(), camera.up, -camera.forward));
        nodes.push(json!({ "name": camera.name, "camera": i, "translation": camera.eye.to_array(), "rotation": rotation.to_array() }));
    }

    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut document = json!({
        "asset": { "version": "2.0", "generator": "relume" },
        "scene": 0,
        "scenes": [{ "name": scene.name(), "nodes": (0..nodes.len()).collect::<Vec<_>>() }],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{ "byteLength": bin.len() }],
    });
    if !images.is_empty() {
        document["images"] = json!(images);
        document["textures"] = json!(textures);
    }
    if !cameras.is_empty() {
        document["cameras"] = json!(cameras);
    }
    if !lights.is_empty() {
        document["extensions"] = json!({ "KHR_lights_punctual": { "lights": lights } });
    }
    if !extensions_used.is_empty() {
        document["extensionsUsed"] = json!(extensions_used);
    }
    let json = serde_json::to_vec(&document).expect("a JSON value serialises");
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: json.into(),
        bin: Some(bin.into()),
    };
    glb.to_vec().expect("writing to memory cannot fail")
}

fn encode_png(texture: &crate::scene::Texture) -> Vec<u8> {
    let linear_to_srgb = |v: f32| {
        let v = v.clamp(0.0, 1.0);
        let s = if v <= 0.003_130_8 { v * 12.92 } else { 1.055 * v.powf(1.0 / 2.4) - 0.055 };
        (s * 255.0 + 0.5) as u8
    };
    let pixels: Vec<u8> = texture.texels.iter().flat_map(|t| t.map(linear_to_srgb)).collect();
    let mut png = Vec::new();
    image::write_buffer_with_format(
        &mut std::io::Cursor::new(&mut png),
        &pixels,
        texture.width,
        texture.height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .expect("encoding a PNG to memory cannot fail");
    png
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gltf_import::{ImportOptions, import_gltf_slice};
    use crate::scene::{Light, SpotCone};

    #[test]
    fn export_then_import_is_the_same_scene() {
        let lights = crate::Lights::new(vec![
            Light {
                name: "key".into(),
                intensity: Vec3::new(2.0, 1.0, 0.5),
                kind: LightKind::Point { position: Vec3::new(0.2, 0.4, 0.3) },
            },
            Light {
                name: "spot".into(),
                intensity: Vec3::splat(3.0),
                kind: LightKind::Spot {
                    position: Vec3::new(0.1, 0.5, 0.1),
                    direction: Vec3::new(0.3, -1.0, 0.2).normalize(),
                    cone: SpotCone { inner_cone: 0.2, outer_cone: 0.6 },
                },
            },
        ])
        .unwrap();
        let scene = crate::builtin::cornell_spheres().with_lights(lights);
        let bytes = export_glb(&scene);
        let (back, report) = import_gltf_slice(&bytes, "memory.glb", ImportOptions::default()).unwrap();
        assert_eq!(report.degenerate_triangles, 0);
        assert_eq!(back.n_triangles(), scene.n_triangles());
        // Bit-identical geometry and materials: the fingerprint survives the round trip.
        assert_eq!(back.positions().len(), scene.positions().len());
        if let Some(i) = (0..scene.positions().len()).find(|&i| back.positions()[i] != scene.positions()[i]) {
            panic!("position {i}: {} vs {}", back.positions()[i], scene.positions()[i]);
        }
        assert_eq!(back.triangles(), scene.triangles());
        if let Some(i) = (0..scene.normals().len()).find(|&i| back.normals()[i] != scene.normals()[i]) {
            panic!("normal {i}: {} vs {}", back.normals()[i], scene.normals()[i]);
        }
        assert_eq!(back.uvs(), scene.uvs());
        assert_eq!(back.material_ids(), scene.material_ids());
        assert_eq!(back.materials(), scene.materials());
        assert_eq!(back.fingerprint(), scene.fingerprint());
        for (a, b) in back.materials().iter().zip(scene.materials()) {
            assert_eq!(a.albedo, b.albedo);
            assert!((a.emission - b.emission).length() < 1e-5);
        }
        assert_eq!(back.lights().len(), 2);
        for (a, b) in back.lights().iter().zip(scene.lights().iter()) {
            assert!((a.intensity - b.intensity).length() < 1e-5);
            match (a.kind, b.kind) {
                (LightKind::Point { position: p }, LightKind::Point { position: q }) => {
                    assert!((p - q).length() < 1e-6)
                }
                (
                    LightKind::Spot { position: p, direction: d, cone: c },
                    LightKind::Spot { position: q, direction: e, cone: f },
                ) => {
                    assert!((p - q).length() < 1e-6 && (d - e).length() < 1e-5 && c == f)
                }
                other => panic!("light kinds differ: {other:?}"),
            }
        }
        let (c, d) = (&back.cameras[0], &scene.cameras[0]);
        assert!(
            (c.eye - d.eye).length() < 1e-6 && (c.forward - d.forward).length() < 1e-5 && (c.up - d.up).length() < 1e-5
        );
    }
}
