//! The paper's two scenes, built in code from the source data kept in `assets/source/`
//! (embedded in the binary, so `builtin:cornell-spheres` needs no files at all).
//!
//! - **scene a**, [`cornell_spheres`]: the measured Cornell box (without its blocks) with two
//!   diffuse spheres, ≈ 18,000 triangles (the paper's count).
//! - **scene b**, [`cornell_dragon`]: the same box with the Stanford dragon standing on the
//!   floor, 47,794 + 12 triangles.
//! - **scene c**, [`cornell_specular`] (not the paper's): scene a with the back sphere a
//!   mirror and the front one glass — caustics, and gather rays through specular chains.
//!
//! Each is made of objects that can move: "box", "light" (the panel), and "back sphere" and
//! "front sphere" or "dragon", each centred at its origin (the dragon at the middle of its
//! base).
//!
//! Both use the published Cornell camera (39.3077° field of view) and the Cornell area
//! light, lowered 0.5 mm below the ceiling so the two are not coplanar. Lengths are metres
//! (the published millimetres / 1000).

use crate::object::{ObjectPart, Pose};
use crate::scene::{Camera, Material, NonFinitePolicy, Scene, SceneParts};
use glam::{Vec2, Vec3};
use std::f32::consts::PI;

const CORNELL_OBJ: &str = include_str!("../../../assets/source/cornell_box_official.obj");
const DRAGON_PLY: &str = include_str!("../../../assets/source/dragon_vrip_res3.ply");

/// The names `builtin:NAME` accepts.
pub const BUILTIN_SCENES: &[&str] = &["cornell-spheres", "cornell-dragon", "cornell-specular"];

/// `builtin:cornell-spheres` → scene a, `builtin:cornell-dragon` → scene b,
/// `builtin:cornell-specular` → scene c.
pub fn builtin_scene(name: &str) -> Option<Scene> {
    match name {
        "cornell-spheres" => Some(cornell_spheres()),
        "cornell-dragon" => Some(cornell_dragon()),
        "cornell-specular" => Some(cornell_specular()),
        _ => None,
    }
}

/// Slices and stacks of each UV sphere: 2·67·66 + 2·67 = 8,978 triangles per sphere.
const SPHERE_SLICES: u32 = 67;
const SPHERE_STACKS: u32 = 68;

/// Scene a: the Cornell box with two white diffuse spheres, placed as in McGuire's
/// "CornellBox-Sphere" (Jensen's sphere box) mapped into the measured box.
pub fn cornell_spheres() -> Scene {
    let mut parts = cornell_box_parts("cornell-spheres");
    let white = material_index(&parts, "white");
    for (centre, name) in SPHERE_CENTRES.into_iter().zip(SPHERE_NAMES) {
        add_sphere_object(&mut parts, name, centre, white);
    }
    build(parts)
}

/// Scene a's spheres: McGuire's box is 2 units wide, 0.278 m per unit, x and z mirrored into
/// Cornell's frame. The first is at the back, the second in front.
const SPHERE_CENTRES: [Vec3; 2] = [Vec3::new(0.3952, 0.0924, 0.3574), Vec3::new(0.1541, 0.0924, 0.1749)];
const SPHERE_RADIUS: f32 = 0.325 * 0.278;
/// Their object names.
const SPHERE_NAMES: [&str; 2] = ["back sphere", "front sphere"];

/// Scene c: scene a's box and spheres, the back sphere an ideal mirror (reflectance 0.95) and
/// the front one clear glass (index 1.5): caustics on the floor, and light that reaches the
/// walls only through the spheres.
pub fn cornell_specular() -> Scene {
    let mut parts = cornell_box_parts("cornell-specular");
    let mut mirror = Material::diffuse("mirror", Vec3::splat(0.95));
    mirror.specular = crate::scene::Specular::Mirror;
    let mut glass = Material::diffuse("glass", Vec3::ONE);
    glass.specular = crate::scene::Specular::Dielectric { ior: 1.5 };
    for ((centre, name), material) in SPHERE_CENTRES.into_iter().zip(SPHERE_NAMES).zip([mirror, glass]) {
        parts.materials.push(material);
        let id = parts.materials.len() as u32 - 1;
        add_sphere_object(&mut parts, name, centre, id);
    }
    build(parts)
}

/// Scene b: the Cornell box with the Stanford dragon (`dragon_vrip_res3`, 47,794 triangles),
/// scaled ×2 (0.41 m long), standing on the floor at the box's centre. Its stored normals are
/// not unit length, so shading normals are recomputed from the faces.
pub fn cornell_dragon() -> Scene {
    let mut parts = cornell_box_parts("cornell-dragon");
    let white = material_index(&parts, "white");
    let dragon = parse_ply(DRAGON_PLY).expect("the embedded dragon PLY parses (checked by a test)");
    let bounds = crate::scene::Bounds::from_points(dragon.positions.iter().copied());
    let scale = 2.0;
    let floor_centre = Vec3::new(0.278, 0.0, 0.2796);
    // Object space: metres, the origin at the middle of its base.
    let base_centre = Vec3::new(bounds.center().x, bounds.min.y, bounds.center().z);
    let base = parts.positions.len() as u32;
    let first_triangle = parts.triangles.len() as u32;
    parts.positions.extend(dragon.positions.iter().map(|&p| (p - base_centre) * scale));
    parts.normals.resize(parts.positions.len(), Vec3::ZERO);
    parts.uvs.resize(parts.positions.len(), Vec2::ZERO);
    parts.triangles.extend(dragon.triangles.iter().map(|t| t.map(|i| i + base)));
    parts.material_ids.resize(parts.triangles.len(), white);
    let triangles = first_triangle..parts.triangles.len() as u32;
    parts.objects.push(ObjectPart { name: "dragon".into(), triangles, pose: Pose::from_translation(floor_centre) });
    build(parts)
}

fn build(parts: SceneParts) -> Scene {
    Scene::from_parts(parts, NonFinitePolicy::Reject).expect("built-in scenes are valid (checked by a test)").0
}

fn material_index(parts: &SceneParts, name: &str) -> u32 {
    parts.materials.iter().position(|m| m.name == name).expect("material exists") as u32
}

/// A sphere of [`SPHERE_RADIUS`] as an object of its own, centred at its origin, placed at
/// `centre`.
fn add_sphere_object(parts: &mut SceneParts, name: &str, centre: Vec3, material: u32) {
    let first = parts.triangles.len() as u32;
    add_uv_sphere(parts, Vec3::ZERO, SPHERE_RADIUS, SPHERE_SLICES, SPHERE_STACKS, material);
    let triangles = first..parts.triangles.len() as u32;
    parts.objects.push(ObjectPart { name: name.into(), triangles, pose: Pose::from_translation(centre) });
}

/// The empty measured Cornell box with its camera: two objects, "box" (floor, ceiling,
/// three walls) and "light" (the panel, centred at its origin).
fn cornell_box_parts(name: &str) -> SceneParts {
    let white = Vec3::new(0.725, 0.71, 0.68);
    let mut light = Material::diffuse("light", Vec3::splat(0.78));
    light.emission = Vec3::new(17.0, 12.0, 4.0);
    let materials = vec![
        Material::diffuse("white", white),
        Material::diffuse("green", Vec3::new(0.14, 0.45, 0.091)),
        Material::diffuse("red", Vec3::new(0.63, 0.065, 0.05)),
        light,
    ];
    let mut parts = SceneParts { name: name.to_owned(), materials, ..Default::default() };
    let mut object = String::new();
    let mut material = 0u32;
    let mut obj_vertices: Vec<Vec3> = Vec::new();
    for line in CORNELL_OBJ.lines() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("o") => object = words.next().unwrap_or_default().to_owned(),
            Some("usemtl") => {
                let name = words.next().unwrap_or_default();
                material = parts.materials.iter().position(|m| m.name == name).expect("known Cornell material") as u32;
            }
            Some("v") => {
                let v: Vec<f32> = words.map(|w| w.parse().expect("Cornell OBJ numbers")).collect();
                obj_vertices.push(Vec3::new(v[0], v[1], v[2]) / 1000.0);
            }
            Some("f") if object != "shortBlock" && object != "tallBlock" => {
                let base = parts.positions.len() as u32;
                for w in words {
                    let index: usize = w.parse().expect("Cornell OBJ indices");
                    let mut p = obj_vertices[index - 1];
                    if object == "light" {
                        // 0.5 mm below the ceiling: no coplanar faces.
                        p.y -= 0.0005;
                    }
                    parts.positions.push(p);
                }
                parts.triangles.push([base, base + 1, base + 2]);
                parts.material_ids.push(material);
            }
            _ => {}
        }
    }
    parts.normals = vec![Vec3::ZERO; parts.positions.len()];
    parts.uvs = vec![Vec2::ZERO; parts.positions.len()];
    // The light's triangles come last in the OBJ.
    let light = material_index(&parts, "light");
    let first_light = parts.material_ids.iter().position(|&m| m == light).expect("the box has a light") as u32;
    assert!(parts.material_ids[first_light as usize..].iter().all(|&m| m == light));
    let light_vertices = parts.triangles[first_light as usize][0] as usize..parts.positions.len();
    let centre = crate::scene::Bounds::from_points(parts.positions[light_vertices.clone()].iter().copied()).center();
    for p in &mut parts.positions[light_vertices] {
        *p -= centre;
    }
    let n = parts.triangles.len() as u32;
    parts.objects = vec![
        ObjectPart { name: "box".into(), triangles: 0..first_light, pose: Pose::IDENTITY },
        ObjectPart { name: "light".into(), triangles: first_light..n, pose: Pose::from_translation(centre) },
    ];
    let yfov = 2.0 * (0.0125f32 / 0.035).atan();
    parts.cameras.push(
        Camera::look_at("cornell", Vec3::new(0.278, 0.273, -0.8), Vec3::new(0.278, 0.273, 0.0), Vec3::Y, yfov).unwrap(),
    );
    parts
}

/// A UV sphere with exact normals; caps are triangle fans around the poles.
fn add_uv_sphere(parts: &mut SceneParts, centre: Vec3, radius: f32, slices: u32, stacks: u32, material: u32) {
    let base = parts.positions.len() as u32;
    // Rings 1..stacks-1 of `slices` vertices, then the two poles.
    for j in 1..stacks {
        let theta = PI * j as f32 / stacks as f32;
        for i in 0..slices {
            let phi = 2.0 * PI * i as f32 / slices as f32;
            let n = Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin());
            parts.positions.push(centre + n * radius);
            parts.normals.push(n);
            parts.uvs.push(Vec2::new(i as f32 / slices as f32, j as f32 / stacks as f32));
        }
    }
    let north = parts.positions.len() as u32;
    for n in [Vec3::Y, -Vec3::Y] {
        parts.positions.push(centre + n * radius);
        parts.normals.push(n);
        parts.uvs.push(Vec2::ZERO);
    }
    let south = north + 1;
    let ring = |j: u32, i: u32| base + (j - 1) * slices + (i % slices);
    let mut push = |t: [u32; 3]| {
        parts.triangles.push(t);
        parts.material_ids.push(material);
    };
    for i in 0..slices {
        // Counter-clockwise seen from outside.
        push([north, ring(1, i + 1), ring(1, i)]);
        for j in 1..stacks - 1 {
            push([ring(j, i), ring(j, i + 1), ring(j + 1, i)]);
            push([ring(j, i + 1), ring(j + 1, i + 1), ring(j + 1, i)]);
        }
        push([south, ring(stacks - 1, i), ring(stacks - 1, i + 1)]);
    }
}

/// Vertices and triangles of a PLY mesh.
pub struct PlyMesh {
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
}

/// Reads an ASCII PLY 1.0 mesh (vertex x y z among any float properties, faces as
/// `list uchar int`), fan-splitting polygons. Only what the shipped dragon needs.
pub fn parse_ply(text: &str) -> Result<PlyMesh, String> {
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err("not a PLY file (no \"ply\" magic)".into());
    }
    let (mut n_vertices, mut n_faces) = (0usize, 0usize);
    let mut vertex_properties: Vec<String> = Vec::new();
    let mut element = "";
    for line in lines.by_ref() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "ascii", "1.0"] => {}
            ["format", other, ..] => return Err(format!("PLY format {other} is not supported (ascii only)")),
            ["element", "vertex", n] => {
                element = "vertex";
                n_vertices = n.parse().map_err(|_| "bad vertex count")?;
            }
            ["element", "face", n] => {
                element = "face";
                n_faces = n.parse().map_err(|_| "bad face count")?;
            }
            ["element", ..] => element = "other",
            ["property", _, name] if element == "vertex" => vertex_properties.push((*name).to_owned()),
            ["end_header"] => break,
            _ => {}
        }
    }
    let axis =
        |name: &str| vertex_properties.iter().position(|p| p == name).ok_or(format!("PLY vertices have no {name}"));
    let (ix, iy, iz) = (axis("x")?, axis("y")?, axis("z")?);
    let mut positions = Vec::with_capacity(n_vertices);
    for k in 0..n_vertices {
        let line = lines.next().ok_or(format!("PLY ends at vertex {k} of {n_vertices}"))?;
        let values: Vec<f32> = line
            .split_whitespace()
            .map(|w| w.parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("vertex {k}: {e}"))?;
        if values.len() < vertex_properties.len() {
            return Err(format!("vertex {k} has {} values, expected {}", values.len(), vertex_properties.len()));
        }
        positions.push(Vec3::new(values[ix], values[iy], values[iz]));
    }
    let mut triangles = Vec::with_capacity(n_faces);
    for k in 0..n_faces {
        let line = lines.next().ok_or(format!("PLY ends at face {k} of {n_faces}"))?;
        let values: Vec<u32> = line
            .split_whitespace()
            .map(|w| w.parse::<u32>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("face {k}: {e}"))?;
        let (&count, indices) = values.split_first().ok_or(format!("face {k} is empty"))?;
        if indices.len() != count as usize || count < 3 {
            return Err(format!("face {k} is malformed"));
        }
        if let Some(&bad) = indices.iter().find(|&&i| i as usize >= n_vertices) {
            return Err(format!("face {k} refers to vertex {bad} of {n_vertices}"));
        }
        for i in 2..indices.len() {
            triangles.push([indices[0], indices[i - 1], indices[i]]);
        }
    }
    Ok(PlyMesh { positions, triangles })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_a_has_the_papers_triangle_count() {
        let scene = cornell_spheres();
        // 12 box + light triangles and two 8,978-triangle spheres.
        assert_eq!(scene.n_triangles(), 12 + 2 * 8978);
        assert_eq!(scene.emitters().len(), 2);
        assert!(scene.emitters().iter().all(|e| (scene.geometric_normal(e.triangle) - -Vec3::Y).length() < 1e-5));
        let area: f32 = scene.emitters().iter().map(|e| e.area).sum();
        assert!((area - 0.130 * 0.105).abs() < 1e-6);
        assert_eq!(scene.cameras.len(), 1);
        assert!((scene.cameras[0].yfov.to_degrees() - 39.3077).abs() < 1e-3);
        // Sphere normals point outwards: shading and geometric normals agree.
        for t in 12..scene.n_triangles() as u32 {
            let p = scene.surface_point(t, 1.0 / 3.0, 1.0 / 3.0);
            let n = scene.normals()[scene.triangles()[t as usize][0] as usize];
            assert!(p.geometric_normal.dot(n) > 0.9, "triangle {t}");
        }
        // Box normals point into the room.
        let centre = Vec3::new(0.278, 0.274, 0.28);
        for t in 0..12 {
            let p = scene.surface_point(t, 0.3, 0.3);
            assert!(p.geometric_normal.dot(centre - p.position) > 0.0, "triangle {t}");
        }
    }

    #[test]
    fn scene_b_stands_the_dragon_on_the_floor() {
        let scene = cornell_dragon();
        assert_eq!(scene.n_triangles(), 12 + 47_794);
        let dragon =
            crate::scene::Bounds::from_points((12..scene.n_triangles() as u32).flat_map(|t| scene.vertices(t)));
        assert!(dragon.min.y.abs() < 1e-6);
        assert!(dragon.min.x > 0.0 && dragon.max.x < 0.556 && dragon.min.z > 0.0 && dragon.max.z < 0.559);
        assert!(scene.normals().iter().all(|n| n.is_normalized()));
    }
}
