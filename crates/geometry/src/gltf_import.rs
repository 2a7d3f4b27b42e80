//! glTF 2.0 import (`.gltf` with external or embedded buffers, and `.glb`) into a [`Scene`].
//!
//! Mapping (see also `docs/SCENES.md` and `docs/CONVENTIONS.md`):
//! - each mesh node of the default scene (or the first) is an object: its mesh in object space
//!   and the rigid part of its transform as its pose (the rest of the transform, if any, is
//!   applied to the vertices);
//!   a mirroring transform flips the winding so the front face stays the front face;
//! - a primitive without `NORMAL` is shaded flat, as the glTF spec requires (each triangle
//!   gets vertices of its own with its face normal);
//! - `baseColorFactor` × `baseColorTexture` (sRGB → linear) is the diffuse albedo;
//! - `emissiveFactor` × `KHR_materials_emissive_strength` is emitted radiance, W/(m²·sr);
//! - `KHR_materials_transmission` factor ≥ 0.5 makes a smooth dielectric with
//!   `KHR_materials_ior` (default 1.5); otherwise metallic ≥ 0.5 with roughness ≤ 0.05 makes
//!   an ideal mirror; everything else is Lambertian (roughness and metalness are otherwise
//!   ignored, with a warning);
//! - `KHR_lights_punctual` intensities are taken as W/sr (point, spot) and W/m²
//!   (directional), with no photometric conversion; `range` is ignored;
//! - perspective cameras keep their `yfov`; orthographic cameras are skipped with a warning.

use crate::object::{ObjectPart, Pose};
use crate::scene::{
    Camera, ImportReport, Light, LightKind, Material, NonFinitePolicy, Scene, SceneError, SceneParts, Specular,
    SpotCone, Texture,
};
use glam::{Affine3A, Mat3, Mat4, Quat, Vec2, Vec3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The glTF extensions relume understands; a file that *requires* any other is refused.
pub const SUPPORTED_EXTENSIONS: &[&str] =
    &["KHR_lights_punctual", "KHR_materials_emissive_strength", "KHR_materials_ior", "KHR_materials_transmission"];

/// A glTF file relume cannot use, with the file's path.
#[derive(Debug, thiserror::Error)]
#[error("{}: {kind}", path.display())]
pub struct ImportError {
    pub path: PathBuf,
    pub kind: ImportErrorKind,
}

#[derive(Debug, thiserror::Error)]
pub enum ImportErrorKind {
    #[error("cannot read or parse the glTF: {0}")]
    Gltf(#[from] gltf::Error),
    #[error("buffer {buffer} refers to \"{uri}\", which cannot be read: {reason}")]
    MissingBuffer { buffer: usize, uri: String, reason: String },
    #[error("the file requires the extension {0}, which relume does not support (supported: {supported})", supported = SUPPORTED_EXTENSIONS.join(", "))]
    UnsupportedExtension(String),
    #[error("mesh {mesh} primitive {primitive}: {problem}")]
    BadAccessor { mesh: usize, primitive: usize, problem: String },
    #[error("mesh {mesh} primitive {primitive} has no POSITION attribute")]
    MissingPositions { mesh: String, primitive: usize },
    #[error("mesh {mesh} primitive {primitive}: index {index} is out of range ({n_vertices} vertices)")]
    IndexOutOfRange { mesh: String, primitive: usize, index: u32, n_vertices: usize },
    #[error("mesh {mesh} primitive {primitive}: vertex {vertex} has a non-finite position {position}")]
    NonFiniteVertex { mesh: String, primitive: usize, vertex: usize, position: Vec3 },
    #[error("node \"{node}\" has a non-finite or singular transform")]
    BadTransform { node: String },
    #[error("no built-in scene is called \"{name}\" (there are: {})", crate::BUILTIN_SCENES.join(", "))]
    UnknownBuiltin { name: String },
    #[error("the file has no scene to render")]
    NoScene,
    #[error(transparent)]
    Scene(#[from] SceneError),
}

/// Options of [`import_gltf`].
#[derive(Clone, Copy, Debug, Default)]
pub struct ImportOptions {
    pub non_finite: NonFinitePolicy,
}

/// Reads a `.gltf` or `.glb` file.
pub fn import_gltf(path: &Path, options: ImportOptions) -> Result<(Scene, ImportReport), ImportError> {
    let error = |kind: ImportErrorKind| ImportError { path: path.to_owned(), kind };
    let bytes = std::fs::read(path).map_err(|e| error(ImportErrorKind::Gltf(gltf::Error::Io(e))))?;
    let gltf = parse(&bytes).map_err(error)?;
    let base = path.parent().unwrap_or(Path::new("."));
    import_document(gltf, Some(base), options).map_err(error)
}

/// Reads a `.glb` (or self-contained `.gltf`) from memory; `name` is used in error messages.
pub fn import_gltf_slice(
    bytes: &[u8],
    name: &str,
    options: ImportOptions,
) -> Result<(Scene, ImportReport), ImportError> {
    let error = |kind: ImportErrorKind| ImportError { path: PathBuf::from(name), kind };
    let gltf = parse(bytes).map_err(error)?;
    import_document(gltf, None, options).map_err(error)
}

/// Parses and validates a `.gltf` or `.glb`. The glTF crate's own validation indexes some
/// arrays before checking the indices and its reader assumes what the validation leaves
/// out (both panic on a malformed file; the fuzz targets in `tests/fuzz.rs` found them), so
/// the primitives' accessors are checked here first ([`check_primitives`]).
fn parse(bytes: &[u8]) -> Result<gltf::Gltf, ImportErrorKind> {
    let gltf::Gltf { document, blob } = gltf::Gltf::from_slice_without_validation(bytes)?;
    let json = document.into_json();
    check_primitives(&json)?;
    Ok(gltf::Gltf { document: gltf::Document::from_json(json)?, blob })
}

/// Every accessor relume reads from a mesh primitive (POSITION, NORMAL, TEXCOORD_0, indices) exists, has a buffer view, and lies within the
/// view and the view within its buffer (so no count can make the reader allocate beyond the
/// file's own byte lengths); index accessors are unsigned integer scalars.
fn check_primitives(root: &gltf::json::Root) -> Result<(), ImportErrorKind> {
    use gltf::json::accessor::{ComponentType, Type};
    use gltf::json::mesh::Semantic;
    use gltf::json::validation::Checked;
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let bad = |problem: String| ImportErrorKind::BadAccessor { mesh: m, primitive: p, problem };
            // The attributes relume reads, and the indices.
            let read = primitive
                .attributes
                .iter()
                .filter(|(semantic, _)| {
                    matches!(semantic, Checked::Valid(Semantic::Positions | Semantic::Normals | Semantic::TexCoords(0)))
                })
                .map(|(_, a)| (a.value(), false))
                .chain(primitive.indices.iter().map(|a| (a.value(), true)));
            for (a, is_indices) in read {
                let accessor = root
                    .accessors
                    .get(a)
                    .ok_or_else(|| bad(format!("accessor {a} does not exist ({} accessors)", root.accessors.len())))?;
                let (Checked::Valid(component), Checked::Valid(kind)) = (&accessor.component_type, &accessor.type_)
                else {
                    return Err(bad(format!("accessor {a} has an invalid component type or type")));
                };
                if is_indices
                    && !(matches!(component.0, ComponentType::U8 | ComponentType::U16 | ComponentType::U32)
                        && *kind == Type::Scalar)
                {
                    return Err(bad(format!("indices accessor {a} is not of unsigned byte, short or int scalars")));
                }
                let view_index = accessor
                    .buffer_view
                    .ok_or_else(|| bad(format!("accessor {a} has no buffer view (not supported)")))?
                    .value();
                let view = root
                    .buffer_views
                    .get(view_index)
                    .ok_or_else(|| bad(format!("accessor {a}: buffer view {view_index} does not exist")))?;
                let buffer = root.buffers.get(view.buffer.value()).ok_or_else(|| {
                    bad(format!("buffer view {view_index}: buffer {} does not exist", view.buffer.value()))
                })?;
                let view_end = view.byte_offset.map_or(0, |o| o.0).checked_add(view.byte_length.0);
                if view_end.is_none_or(|end| end > buffer.byte_length.0) {
                    return Err(bad(format!(
                        "buffer view {view_index} reaches beyond its buffer ({} bytes)",
                        buffer.byte_length.0
                    )));
                }
                let element = (component.0.size() * kind.multiplicity()) as u64;
                let stride = view.byte_stride.map_or(element, |s| s.0 as u64);
                let count = accessor.count.0;
                let need = match count {
                    0 => Some(0),
                    _ => (count - 1)
                        .checked_mul(stride)
                        .and_then(|b| b.checked_add(element))
                        .and_then(|b| b.checked_add(accessor.byte_offset.map_or(0, |o| o.0))),
                };
                if need.is_none_or(|need| need > view.byte_length.0) {
                    return Err(bad(format!(
                        "accessor {a}: {count} elements do not fit its buffer view ({} bytes)",
                        view.byte_length.0
                    )));
                }
            }
        }
    }
    Ok(())
}

fn import_document(
    gltf: gltf::Gltf,
    base: Option<&Path>,
    options: ImportOptions,
) -> Result<(Scene, ImportReport), ImportErrorKind> {
    let gltf::Gltf { document, blob } = gltf;
    for required in document.extensions_required() {
        if !SUPPORTED_EXTENSIONS.contains(&required) {
            return Err(ImportErrorKind::UnsupportedExtension(required.to_owned()));
        }
    }
    // Name a missing external buffer precisely before the generic import reads them.
    if let Some(base) = base {
        for buffer in document.buffers() {
            if let gltf::buffer::Source::Uri(uri) = buffer.source()
                && !uri.starts_with("data:")
            {
                let file = base.join(uri);
                if let Err(e) = std::fs::metadata(&file) {
                    return Err(ImportErrorKind::MissingBuffer {
                        buffer: buffer.index(),
                        uri: uri.to_owned(),
                        reason: e.to_string(),
                    });
                }
            }
        }
    }
    let buffers = gltf::import_buffers(&document, base, blob)?;

    let mut report = ImportReport::default();
    let mut parts = SceneParts::default();
    let gltf_scene = document.default_scene().or_else(|| document.scenes().next()).ok_or(ImportErrorKind::NoScene)?;
    parts.name = gltf_scene.name().unwrap_or("scene").to_owned();

    // Materials in document order, plus a default white one for primitives without.
    let mut texture_of_image: HashMap<usize, u32> = HashMap::new();
    let mut images: Option<Vec<gltf::image::Data>> = None;
    for material in document.materials() {
        let converted = convert_material(&material, &mut report);
        let mut converted = converted;
        if let Some(info) = material.pbr_metallic_roughness().base_color_texture() {
            if info.tex_coord() != 0 {
                report.warnings.push(format!(
                    "material \"{}\" uses TEXCOORD_{}; relume reads TEXCOORD_0",
                    converted.name,
                    info.tex_coord()
                ));
            }
            let image = info.texture().source().index();
            let texture = match texture_of_image.get(&image) {
                Some(&t) => t,
                None => {
                    let images = match &mut images {
                        Some(images) => images,
                        None => images.insert(gltf::import_images(&document, base, &buffers)?),
                    };
                    let t = parts.textures.len() as u32;
                    parts.textures.push(convert_image(&images[image]));
                    texture_of_image.insert(image, t);
                    t
                }
            };
            converted.albedo_texture = Some(texture);
        }
        parts.materials.push(converted);
    }
    // Appended after the document's materials if some primitive has none.
    let default_material = parts.materials.len() as u32;
    let mut used_default = false;

    let mut vertex_bases = HashMap::new();
    // Depth-first in document order (the stack holds siblings reversed), so lights and
    // cameras keep the order of the file.
    let mut stack: Vec<(gltf::Node, Mat4)> = gltf_scene.nodes().map(|n| (n, Mat4::IDENTITY)).collect();
    stack.reverse();
    while let Some((node, parent)) = stack.pop() {
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        let node_name = node.name().map_or_else(|| format!("#{}", node.index()), str::to_owned);
        if !world.is_finite() {
            return Err(ImportErrorKind::BadTransform { node: node_name });
        }
        let first_child = stack.len();
        stack.extend(node.children().map(|child| (child, world)));
        stack[first_child..].reverse();
        if let Some(mesh) = node.mesh() {
            // The node is an object: its pose is the rigid part of its transform, the rest
            // (a non-uniform scale, a mirror, a shear) goes into its object-space vertices.
            let (pose, residual) = object_pose(&node, parent, world);
            let first_triangle = parts.triangles.len() as u32;
            let mesh_name = mesh.name().map_or_else(|| format!("#{}", mesh.index()), str::to_owned);
            for (p, primitive) in mesh.primitives().enumerate() {
                let material = primitive.material().index().map_or_else(
                    || {
                        used_default = true;
                        default_material
                    },
                    |i| i as u32,
                );
                add_primitive(
                    &mut parts,
                    &mut vertex_bases,
                    node.index(),
                    &primitive,
                    &buffers,
                    residual,
                    material,
                    &mesh_name,
                    p,
                    options,
                    &mut report,
                )?;
            }
            let triangles = first_triangle..parts.triangles.len() as u32;
            parts.objects.push(ObjectPart { name: node_name.clone(), triangles, pose });
        }
        let affine = Affine3A::from_mat4(world);
        if let Some(light) = node.light() {
            let name = light.name().map_or_else(|| format!("light #{}", light.index()), str::to_owned);
            let intensity = Vec3::from(light.color()) * light.intensity();
            let position = Vec3::from(affine.translation);
            let direction = Vec3::from(affine.transform_vector3a(-glam::Vec3A::Z)).try_normalize();
            let kind = match light.kind() {
                gltf::khr_lights_punctual::Kind::Point => Some(LightKind::Point { position }),
                gltf::khr_lights_punctual::Kind::Directional => {
                    direction.map(|direction| LightKind::Directional { direction })
                }
                gltf::khr_lights_punctual::Kind::Spot { inner_cone_angle, outer_cone_angle } => {
                    direction.map(|direction| LightKind::Spot {
                        position,
                        direction,
                        cone: SpotCone { inner_cone: inner_cone_angle, outer_cone: outer_cone_angle },
                    })
                }
            };
            match kind {
                Some(kind) => parts.lights.push(Light { name, intensity, kind }),
                None => return Err(ImportErrorKind::BadTransform { node: node_name.clone() }),
            }
            if light.range().is_some() {
                report.warnings.push(format!(
                    "light \"{}\": range is ignored (light falls off as 1/d²)",
                    parts.lights.last().unwrap().name
                ));
            }
        }
        if let Some(camera) = node.camera() {
            let name = camera.name().map_or_else(|| format!("camera #{}", camera.index()), str::to_owned);
            match camera.projection() {
                gltf::camera::Projection::Perspective(perspective) => {
                    match Camera::from_transform(&name, affine, perspective.yfov()) {
                        Some(c) => parts.cameras.push(c),
                        None => return Err(ImportErrorKind::BadTransform { node: node_name }),
                    }
                }
                gltf::camera::Projection::Orthographic(_) => report.warnings.push(format!(
                    "camera \"{name}\" is orthographic; relume renders perspective cameras only, skipped"
                )),
            }
        }
    }
    if used_default {
        parts.materials.push(Material::diffuse("default", Vec3::ONE));
        report.warnings.push("some primitives have no material: white diffuse (albedo 1) used".to_owned());
    }
    let (scene, scene_report) = Scene::from_parts(parts, options.non_finite)?;
    report.degenerate_triangles += scene_report.degenerate_triangles;
    report.non_finite_triangles += scene_report.non_finite_triangles;
    report.warnings.extend(scene_report.warnings);
    Ok((scene, report))
}

fn convert_material(material: &gltf::Material, report: &mut ImportReport) -> Material {
    let name = material.name().map_or_else(|| format!("material #{}", material.index().unwrap_or(0)), str::to_owned);
    let pbr = material.pbr_metallic_roughness();
    let [r, g, b, _] = pbr.base_color_factor();
    let emission = Vec3::from(material.emissive_factor()) * material.emissive_strength().unwrap_or(1.0);
    if material.emissive_texture().is_some() {
        report.warnings.push(format!("material \"{name}\": emissiveTexture is ignored (emissiveFactor used)"));
    }
    let transmission = material.transmission().map_or(0.0, |t| t.transmission_factor());
    let specular = if transmission >= 0.5 {
        Specular::Dielectric { ior: material.ior().unwrap_or(1.5) }
    } else if pbr.metallic_factor() >= 0.5 && pbr.roughness_factor() <= 0.05 {
        Specular::Mirror
    } else {
        Specular::None
    };
    Material {
        name,
        albedo: Vec3::new(r, g, b),
        albedo_texture: None,
        emission,
        double_sided: material.double_sided(),
        specular,
    }
}

/// sRGB-encoded 8/16-bit image → linear RGB texels.
fn convert_image(image: &gltf::image::Data) -> Texture {
    use gltf::image::Format;
    let (channels, bytes_per_channel) = match image.format {
        Format::R8 => (1, 1),
        Format::R8G8 => (2, 1),
        Format::R8G8B8 => (3, 1),
        Format::R8G8B8A8 => (4, 1),
        Format::R16 => (1, 2),
        Format::R16G16 => (2, 2),
        Format::R16G16B16 => (3, 2),
        Format::R16G16B16A16 => (4, 2),
        Format::R32G32B32FLOAT => (3, 4),
        Format::R32G32B32A32FLOAT => (4, 4),
    };
    let texel_bytes = channels * bytes_per_channel;
    let channel = |bytes: &[u8]| -> f32 {
        match bytes_per_channel {
            1 => srgb_to_linear(bytes[0] as f32 / 255.0),
            2 => srgb_to_linear(u16::from_le_bytes([bytes[0], bytes[1]]) as f32 / 65535.0),
            // Float images are already linear.
            _ => f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
        }
    };
    let texels = image
        .pixels
        .chunks_exact(texel_bytes)
        .map(|px| {
            let c = |k: usize| channel(&px[k.min(channels - 1) * bytes_per_channel..]);
            if channels <= 2 { [c(0); 3] } else { [c(0), c(1), c(2)] }
        })
        .map(|t| t.map(|v| if v.is_finite() { v.max(0.0) } else { 0.0 }))
        .collect();
    Texture { width: image.width, height: image.height, texels }
}

/// The sRGB transfer function, inverted.
/// The pose of a mesh node with world transform `world` (its parent's: `parent`), and the
/// transform left for its object-space vertices: the node's own translation, rotation and
/// uniform scale exactly as written when it has no parent transform (so a file relume wrote
/// reads back bit for bit), else the rigid part of `world` with the rest left over.
fn object_pose(node: &gltf::Node, parent: Mat4, world: Mat4) -> (Pose, Mat4) {
    if parent == Mat4::IDENTITY
        && let gltf::scene::Transform::Decomposed { translation, rotation, scale } = node.transform()
        && scale[0] > 0.0
        && scale[0] == scale[1]
        && scale[1] == scale[2]
        && let Ok(pose) = Pose::new(Vec3::from(translation), Quat::from_array(rotation), scale[0])
        && pose.rotation == Quat::from_array(rotation)
    {
        return (pose, Mat4::IDENTITY);
    }
    let (scale, rotation, translation) = world.to_scale_rotation_translation();
    let uniform = scale.min_element() > 0.0 && scale.max_element() - scale.min_element() <= 1e-6 * scale.max_element();
    let pose = Pose::new(translation, rotation, if uniform { scale.x } else { 1.0 })
        .or_else(|_| Pose::new(translation, Quat::IDENTITY, 1.0))
        .unwrap_or(Pose::IDENTITY);
    let pose_matrix = Mat4::from_scale_rotation_translation(Vec3::splat(pose.scale), pose.rotation, pose.translation);
    let residual = pose_matrix.inverse() * world;
    let near_identity = (residual - Mat4::IDENTITY).to_cols_array().iter().all(|x| x.abs() <= 1e-6);
    (pose, if near_identity { Mat4::IDENTITY } else { residual })
}

pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) }
}

/// Which vertex arrays a primitive reads, in which node: primitives that share them (one
/// mesh split by material, as relume's own exporter writes) share vertices in the scene too.
type VertexKey = (usize, usize, Option<usize>, Option<usize>);

#[allow(clippy::too_many_arguments)]
fn add_primitive(
    parts: &mut SceneParts,
    vertex_bases: &mut HashMap<VertexKey, u32>,
    node: usize,
    primitive: &gltf::Primitive,
    buffers: &[gltf::buffer::Data],
    world: Mat4,
    material: u32,
    mesh: &str,
    p: usize,
    options: ImportOptions,
    report: &mut ImportReport,
) -> Result<(), ImportErrorKind> {
    use gltf::Semantic;
    use gltf::mesh::Mode;
    let reader = primitive.reader(|b| Some(&buffers[b.index()]));
    let position_accessor = primitive
        .get(&Semantic::Positions)
        .ok_or_else(|| ImportErrorKind::MissingPositions { mesh: mesh.to_owned(), primitive: p })?;
    let n = position_accessor.count();
    let key = (
        node,
        position_accessor.index(),
        primitive.get(&Semantic::Normals).map(|a| a.index()),
        primitive.get(&Semantic::TexCoords(0)).map(|a| a.index()),
    );
    let indices: Vec<u32> = match reader.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..n as u32).collect(),
    };
    if let Some(&index) = indices.iter().find(|&&i| i as usize >= n) {
        return Err(ImportErrorKind::IndexOutOfRange { mesh: mesh.to_owned(), primitive: p, index, n_vertices: n });
    }
    let triangles: Vec<[u32; 3]> = match primitive.mode() {
        Mode::Triangles => indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
        Mode::TriangleStrip => (2..indices.len())
            .map(|i| {
                if i % 2 == 0 {
                    [indices[i - 2], indices[i - 1], indices[i]]
                } else {
                    [indices[i - 1], indices[i - 2], indices[i]]
                }
            })
            .collect(),
        Mode::TriangleFan => (2..indices.len()).map(|i| [indices[0], indices[i - 1], indices[i]]).collect(),
        other => {
            report.warnings.push(format!("mesh {mesh} primitive {p}: mode {other:?} is not triangles, skipped"));
            return Ok(());
        }
    };
    let mirrored = Mat3::from_mat4(world).determinant() < 0.0;
    let triangles: Vec<[u32; 3]> =
        triangles.into_iter().map(|t| if mirrored { [t[0], t[2], t[1]] } else { t }).collect();
    // The identity is applied by not applying it, so that a file relume wrote reads back bit
    // for bit.
    let identity = world == Mat4::IDENTITY;
    let read_positions = || -> Result<Vec<Vec3>, ImportErrorKind> {
        let positions: Vec<Vec3> = reader
            .read_positions()
            .ok_or_else(|| ImportErrorKind::MissingPositions { mesh: mesh.to_owned(), primitive: p })?
            .map(Vec3::from)
            .collect();
        if options.non_finite == NonFinitePolicy::Reject
            && let Some(vertex) = positions.iter().position(|v| !v.is_finite())
        {
            return Err(ImportErrorKind::NonFiniteVertex {
                mesh: mesh.to_owned(),
                primitive: p,
                vertex,
                position: positions[vertex],
            });
        }
        Ok(if identity { positions } else { positions.iter().map(|&v| world.transform_point3(v)).collect() })
    };
    // Missing uvs are zero: every vertex array stays as long as `positions`.
    let read_uvs = || -> Vec<Vec2> {
        match reader.read_tex_coords(0).map(|t| t.into_f32().map(Vec2::from).collect::<Vec<_>>()) {
            Some(uvs) if uvs.len() == n => uvs,
            _ => vec![Vec2::ZERO; n],
        }
    };

    let Some(normals) = reader.read_normals().map(|n| n.map(Vec3::from).collect::<Vec<_>>()) else {
        // No NORMAL: the glTF spec says flat normals, so every triangle gets vertices of its
        // own carrying its face normal (the winding's, after the transform).
        let (positions, uvs) = (read_positions()?, read_uvs());
        for t in triangles {
            let base = parts.positions.len() as u32;
            let corners = t.map(|i| positions[i as usize]);
            let face = (corners[1] - corners[0]).cross(corners[2] - corners[0]).normalize_or_zero();
            parts.positions.extend(corners);
            parts.normals.extend([face; 3]);
            parts.uvs.extend(t.map(|i| uvs[i as usize]));
            parts.triangles.push([base, base + 1, base + 2]);
            parts.material_ids.push(material);
        }
        return Ok(());
    };
    let base = match vertex_bases.get(&key) {
        Some(&base) => base,
        None => {
            let base = parts.positions.len() as u32;
            parts.positions.extend(read_positions()?);
            // Normals of the wrong count are zero: the scene builder recomputes them from
            // the faces.
            let normal_matrix = Mat3::from_mat4(world).inverse().transpose();
            match normals.len() == n {
                true if identity => parts.normals.extend(normals),
                true => parts.normals.extend(normals.iter().map(|&v| (normal_matrix * v).normalize_or_zero())),
                false => parts.normals.resize(base as usize + n, Vec3::ZERO),
            }
            parts.uvs.extend(read_uvs());
            vertex_bases.insert(key, base);
            base
        }
    };
    for t in triangles {
        parts.triangles.push(t.map(|i| base + i));
        parts.material_ids.push(material);
    }
    Ok(())
}
