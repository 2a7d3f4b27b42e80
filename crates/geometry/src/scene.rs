//! The scene model: objects (triangles in their own space, and a pose), flattened to world
//! space for the current poses; materials, lights, cameras.
//!
//! Units (see `docs/CONVENTIONS.md`, which relume follows):
//! - lengths in metres, as written in the file;
//! - point/spot light `intensity` in W/sr (glTF's candela taken as the number written, no
//!   683 lm/W factor), so a point light's power is Φ = 4π·I W;
//! - directional light `intensity` = irradiance in W/m² on a surface facing the light;
//! - material `emission` = emitted radiance in W/(m²·sr);
//! - material `albedo` = diffuse reflectance ρ (BRDF ρ/π), linear RGB.

use crate::object::{Object, ObjectPart, Pose};
use glam::{Affine3A, Vec2, Vec3};
use std::f32::consts::PI;

/// Index of a triangle in [`Scene`]'s flat arrays.
pub type TriangleId = u32;

/// A surface's specular behaviour. Specular surfaces carry no photons (no density estimate
/// on them) and are the reason a scene gets a caustic map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Specular {
    /// Lambertian only.
    None,
    /// Ideal mirror; reflectance = the material's albedo.
    Mirror,
    /// Smooth dielectric (glass) with index of refraction `ior`; Fresnel-weighted reflection
    /// and refraction, tinted by the albedo.
    Dielectric { ior: f32 },
}

/// A material. `albedo` × the texture (decoded from sRGB to linear) is the diffuse
/// reflectance ρ, so the BRDF is ρ/π.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    /// Diffuse reflectance factor ρ, linear RGB in [0, 1].
    pub albedo: Vec3,
    /// Index into [`Scene::textures`], multiplied with `albedo`.
    pub albedo_texture: Option<u32>,
    /// Emitted radiance L_e, W/(m²·sr), linear RGB. Zero for non-emitters.
    pub emission: Vec3,
    /// Emission from both faces (glTF `doubleSided`); otherwise only the front face (the side
    /// the counter-clockwise geometric normal points to) emits.
    pub double_sided: bool,
    pub specular: Specular,
}

impl Material {
    pub fn diffuse(name: &str, albedo: Vec3) -> Material {
        Material {
            name: name.to_owned(),
            albedo,
            albedo_texture: None,
            emission: Vec3::ZERO,
            double_sided: false,
            specular: Specular::None,
        }
    }

    pub fn is_emissive(&self) -> bool {
        self.emission.max_element() > 0.0
    }
}

/// An RGB texture in linear colour (decoded from sRGB at import), sampled bilinearly with
/// repeat wrapping.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    /// Row-major, top row first, linear RGB.
    pub texels: Vec<[f32; 3]>,
}

impl Texture {
    /// Bilinear lookup at `uv` (glTF convention: (0, 0) is the top-left of the image).
    pub fn sample(&self, uv: Vec2) -> Vec3 {
        let (w, h) = (self.width as i64, self.height as i64);
        let x = uv.x * self.width as f32 - 0.5;
        let y = uv.y * self.height as f32 - 0.5;
        if !x.is_finite() || !y.is_finite() {
            return Vec3::ONE;
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let texel = |xi: i64, yi: i64| -> Vec3 {
            let xi = xi.rem_euclid(w) as usize;
            let yi = yi.rem_euclid(h) as usize;
            Vec3::from(self.texels[yi * self.width as usize + xi])
        };
        let (x0, y0) = (x0 as i64, y0 as i64);
        let top = texel(x0, y0).lerp(texel(x0 + 1, y0), fx);
        let bottom = texel(x0, y0 + 1).lerp(texel(x0 + 1, y0 + 1), fx);
        top.lerp(bottom, fy)
    }
}

/// glTF's spot cone falloff (docs/CONVENTIONS.md): a smoothstep-like curve in cos θ, not a linear
/// ramp in angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpotCone {
    /// Inner cone half-angle, radians: full intensity inside.
    pub inner_cone: f32,
    /// Outer cone half-angle, radians: zero outside.
    pub outer_cone: f32,
}

impl SpotCone {
    fn scale_offset(&self) -> (f32, f32) {
        let cos_outer = self.outer_cone.cos();
        let scale = 1.0 / (self.inner_cone.cos() - cos_outer).max(0.001);
        (scale, -cos_outer * scale)
    }

    /// The falloff factor in [0, 1] at `cos_angle` = cos of the angle to the spot axis.
    pub fn falloff(&self, cos_angle: f32) -> f32 {
        let (scale, offset) = self.scale_offset();
        let t = (cos_angle * scale + offset).clamp(0.0, 1.0);
        t * t
    }

    /// Draws cos θ with density ∝ falloff(cos θ) on [cos outer, 1] from a uniform `u` in
    /// [0, 1): importance sampling of the falloff, so photons of a spot light all carry the
    /// same flux Φ/n.
    pub fn sample_cos_angle(&self, u: f32) -> f32 {
        let (scale, _) = self.scale_offset();
        let cos_outer = self.outer_cone.cos();
        let c1 = (cos_outer + 1.0 / scale).min(1.0);
        let flat = 1.0 - c1;
        let ramp = scale * scale * (c1 - cos_outer).powi(3) / 3.0;
        let x = u * (flat + ramp);
        if x < flat {
            1.0 - x
        } else {
            // Invert scale²(c − cos_o)³/3 = x − flat.
            (cos_outer + (3.0 * (x - flat) / (scale * scale)).cbrt()).min(c1)
        }
    }

    /// ∫ falloff(cos θ) dω over the sphere, in sr: the factor that turns intensity into power.
    pub fn solid_angle(&self) -> f32 {
        // falloff = ((c − cos_o)·scale)² for cos_o ≤ c ≤ c1 = cos_o + 1/scale, then 1.
        let (scale, _) = self.scale_offset();
        let cos_outer = self.outer_cone.cos();
        let c1 = (cos_outer + 1.0 / scale).min(1.0);
        let ramp = scale * scale * (c1 - cos_outer).powi(3) / 3.0;
        2.0 * PI * (ramp + (1.0 - c1))
    }
}

/// The kinds of punctual and distant light (area lights are emissive triangles, see
/// [`Scene::emitters`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightKind {
    /// Emits uniformly in all directions from `position` (m).
    Point { position: Vec3 },
    /// Emits around the unit axis `direction` from `position`, with glTF's cone falloff.
    Spot { position: Vec3, direction: Vec3, cone: SpotCone },
    /// Light arriving from infinitely far along the unit `direction` it travels in.
    Directional { direction: Vec3 },
}

/// A punctual or directional light.
#[derive(Clone, Debug, PartialEq)]
pub struct Light {
    pub name: String,
    /// Point/spot: radiant intensity I, W/sr (RGB). Directional: irradiance E, W/m² (RGB),
    /// on a surface facing the light.
    pub intensity: Vec3,
    pub kind: LightKind,
}

impl Light {
    /// Emitted power Φ in W (RGB). Directional lights have no finite power of their own; the
    /// photon tracer uses `intensity × area` of the disk it emits from.
    pub fn power(&self) -> Option<Vec3> {
        match self.kind {
            LightKind::Point { .. } => Some(self.intensity * 4.0 * PI),
            LightKind::Spot { cone, .. } => Some(self.intensity * cone.solid_angle()),
            LightKind::Directional { .. } => None,
        }
    }

    /// The light's position, if it has one.
    pub fn position(&self) -> Option<Vec3> {
        match self.kind {
            LightKind::Point { position } | LightKind::Spot { position, .. } => Some(position),
            LightKind::Directional { .. } => None,
        }
    }
}

/// The punctual and directional lights of a frame, validated once, here: finite, non-negative
/// intensities, finite positions, unit directions, spot cones with 0 ≤ inner ≤ outer ≤ π.
/// Passed explicitly to everything that lights (photon emission, direct light, the
/// renderer); a [`Scene`] keeps the ones its file brought ([`Scene::lights`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Lights(Vec<Light>);

impl Lights {
    /// No light.
    pub fn none() -> Lights {
        Lights(Vec::new())
    }

    /// Checks every light; the error names the first bad one.
    pub fn new(lights: Vec<Light>) -> Result<Lights, SceneError> {
        for (i, l) in lights.iter().enumerate() {
            if let Err(reason) = check_light(l) {
                return Err(SceneError::BadLight { light: i, name: l.name.clone(), reason });
            }
        }
        Ok(Lights(lights))
    }

    /// These lights and `light` (checked).
    pub fn with(&self, light: Light) -> Result<Lights, SceneError> {
        let mut all = self.0.clone();
        all.push(light);
        Lights::new(all)
    }

    /// These lights with light `index` changed by `change` (checked; an index out of range
    /// changes nothing).
    pub fn with_changed(&self, index: usize, change: impl FnOnce(&mut Light)) -> Result<Lights, SceneError> {
        let mut all = self.0.clone();
        if let Some(light) = all.get_mut(index) {
            change(light);
        }
        Lights::new(all)
    }

    pub fn to_vec(&self) -> Vec<Light> {
        self.0.clone()
    }

    /// Every length × `factor` and point/spot intensities × factor², so that the irradiance
    /// they cause at scaled distances stays the same.
    pub fn scaled(&self, factor: f32) -> Lights {
        let mut lights = self.0.clone();
        for l in &mut lights {
            match &mut l.kind {
                LightKind::Point { position } | LightKind::Spot { position, .. } => {
                    *position *= factor;
                    l.intensity *= factor * factor;
                }
                LightKind::Directional { .. } => {}
            }
        }
        Lights(lights)
    }
}

impl<'a> IntoIterator for &'a Lights {
    type Item = &'a Light;
    type IntoIter = std::slice::Iter<'a, Light>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

impl std::ops::Deref for Lights {
    type Target = [Light];
    fn deref(&self) -> &[Light] {
        &self.0
    }
}

/// Why a light cannot be used, if it cannot.
fn check_light(l: &Light) -> Result<(), String> {
    if !l.intensity.is_finite() || l.intensity.min_element() < 0.0 {
        return Err(format!("intensity {} must be finite and non-negative", l.intensity));
    }
    match l.kind {
        LightKind::Point { position } | LightKind::Spot { position, .. } if !position.is_finite() => {
            return Err(format!("position {position} is not finite"));
        }
        LightKind::Spot { direction, .. } | LightKind::Directional { direction } if !direction.is_normalized() => {
            return Err(format!("direction {direction} is not a unit vector"));
        }
        LightKind::Spot { cone, .. }
            if !(cone.inner_cone >= 0.0 && cone.inner_cone <= cone.outer_cone && cone.outer_cone <= PI) =>
        {
            return Err(format!(
                "spot cone angles must satisfy 0 ≤ inner ≤ outer ≤ 180° (got {}° and {}°)",
                cone.inner_cone.to_degrees(),
                cone.outer_cone.to_degrees()
            ));
        }
        _ => {}
    }
    Ok(())
}

/// A perspective pinhole camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub name: String,
    pub eye: Vec3,
    /// Unit viewing direction.
    pub forward: Vec3,
    /// Unit up vector, orthogonal to `forward`.
    pub up: Vec3,
    /// Vertical field of view, radians.
    pub yfov: f32,
}

impl Camera {
    /// A camera at `eye` looking at `target`; `up` need not be orthogonal to the view.
    /// Returns `None` when `eye == target` or `up` is parallel to the view.
    pub fn look_at(name: &str, eye: Vec3, target: Vec3, up: Vec3, yfov: f32) -> Option<Camera> {
        let forward = (target - eye).try_normalize()?;
        let right = forward.cross(up).try_normalize()?;
        let up = right.cross(forward);
        Some(Camera { name: name.to_owned(), eye, forward, up, yfov })
    }

    /// From a glTF-style transform: the camera looks along its local −Z with +Y up.
    pub fn from_transform(name: &str, world_from_camera: Affine3A, yfov: f32) -> Option<Camera> {
        let eye = Vec3::from(world_from_camera.translation);
        let forward = world_from_camera.transform_vector3(-Vec3::Z).try_normalize()?;
        let up = world_from_camera.transform_vector3(Vec3::Y);
        Camera::look_at(name, eye, eye + forward, up, yfov)
    }

    pub fn right(&self) -> Vec3 {
        self.forward.cross(self.up)
    }

    /// The unit direction through image-plane point `ndc` ∈ [0, 1]² ((0, 0) = top-left) for
    /// an image of `aspect` = width / height.
    pub fn direction(&self, ndc: Vec2, aspect: f32) -> Vec3 {
        self.image_plane(aspect).direction(ndc)
    }

    /// The image plane at distance 1 for an image of `aspect` = width / height: computed once
    /// per frame, it makes [`Camera::direction`] a few multiply-adds per pixel.
    pub fn image_plane(&self, aspect: f32) -> ImagePlane {
        let tan_half = (0.5 * self.yfov).tan();
        ImagePlane { forward: self.forward, right: self.right() * (tan_half * aspect), up: self.up * tan_half }
    }

    /// The image-plane point ([0, 1]², (0, 0) = top-left) where `p` appears, the inverse of
    /// [`Camera::direction`]; `None` for points not in front of the camera.
    pub fn project(&self, p: Vec3, aspect: f32) -> Option<Vec2> {
        let d = p - self.eye;
        let z = d.dot(self.forward);
        if z.is_nan() || z <= 0.0 {
            return None;
        }
        let tan_half = (0.5 * self.yfov).tan();
        let x = d.dot(self.right()) / (z * tan_half * aspect);
        let y = d.dot(self.up) / (z * tan_half);
        Some(Vec2::new(0.5 * (x + 1.0), 0.5 * (1.0 - y)))
    }
}

/// A camera's image plane: the view direction and the half-extents of the plane at distance 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImagePlane {
    pub forward: Vec3,
    /// Camera right × tan(yfov/2) × aspect.
    pub right: Vec3,
    /// Camera up × tan(yfov/2).
    pub up: Vec3,
}

impl ImagePlane {
    /// The unit direction through `ndc` ∈ [0, 1]² ((0, 0) = top-left).
    #[inline]
    pub fn direction(&self, ndc: Vec2) -> Vec3 {
        (self.forward + self.right * (2.0 * ndc.x - 1.0) + self.up * (1.0 - 2.0 * ndc.y)).normalize()
    }
}

/// An emissive triangle: one piece of an area light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Emitter {
    pub triangle: TriangleId,
    /// Emitted radiance L_e, W/(m²·sr).
    pub radiance: Vec3,
    /// Area in m².
    pub area: f32,
    pub double_sided: bool,
}

impl Emitter {
    /// Emitted power Φ = π · L_e · A (· 2 when double-sided), W: a Lambertian emitter's
    /// radiance integrated over the hemisphere with the cosine gives π.
    pub fn power(&self) -> Vec3 {
        let sides = if self.double_sided { 2.0 } else { 1.0 };
        self.radiance * PI * self.area * sides
    }
}

/// What the import found and changed, for the user to see.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportReport {
    /// Zero-area triangles dropped.
    pub degenerate_triangles: usize,
    /// Triangles with a non-finite vertex dropped (only when import is asked to drop them).
    pub non_finite_triangles: usize,
    /// Human-readable notes (unsupported features ignored, defaults applied).
    pub warnings: Vec<String>,
}

/// Raw scene content before validation: what an importer or a builder produces.
#[derive(Clone, Debug, Default)]
pub struct SceneParts {
    pub name: String,
    /// Vertex positions in the space of their object (the world when `objects` is empty).
    pub positions: Vec<Vec3>,
    /// Per-vertex shading normals, in object space like the positions; empty means "use face
    /// normals".
    pub normals: Vec<Vec3>,
    /// Per-vertex texture coordinates; empty means all zero.
    pub uvs: Vec<Vec2>,
    pub triangles: Vec<[u32; 3]>,
    pub material_ids: Vec<u32>,
    pub materials: Vec<Material>,
    pub textures: Vec<Texture>,
    pub lights: Vec<Light>,
    pub cameras: Vec<Camera>,
    /// The objects, in triangle order, covering all triangles; empty means one object, named
    /// after the scene, at the identity pose.
    pub objects: Vec<ObjectPart>,
}

impl SceneParts {
    /// Appends the axis-aligned box [lo, hi]: six faces of two triangles each, four
    /// vertices a face, facing in (`inward`) or out, all of `material`. Adds no object.
    pub fn add_box(&mut self, lo: Vec3, hi: Vec3, material: u32, inward: bool) {
        let corner = |i: u32| {
            Vec3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            )
        };
        // Faces as corner quads, counter-clockwise seen from outside.
        for quad in [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]] {
            let base = self.positions.len() as u32;
            self.positions.extend(quad.map(corner));
            let (a, b) = if inward { ([0, 2, 1], [0, 3, 2]) } else { ([0, 1, 2], [0, 2, 3]) };
            self.triangles.extend([a.map(|i| base + i), b.map(|i| base + i)]);
            self.material_ids.extend([material, material]);
        }
    }
}

/// Why [`Scene::from_parts`] refused its input.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("triangle {triangle} refers to vertex {index}, but there are only {n_vertices} vertices")]
    IndexOutOfRange { triangle: usize, index: u32, n_vertices: usize },
    #[error("triangle {triangle} refers to material {material}, but there are only {n_materials} materials")]
    MaterialOutOfRange { triangle: usize, material: u32, n_materials: usize },
    #[error("vertex {vertex} has a non-finite position {position}")]
    NonFiniteVertex { vertex: usize, position: Vec3 },
    #[error("{what} arrays disagree in length: {a} vs {b}")]
    LengthMismatch { what: &'static str, a: usize, b: usize },
    #[error("material {material} (\"{name}\") has a non-finite or negative value")]
    BadMaterial { material: usize, name: String },
    #[error("light {light} (\"{name}\"): {reason}")]
    BadLight { light: usize, name: String, reason: String },
    #[error("texture {texture} has {texels} texels, expected {width}×{height}")]
    BadTexture { texture: usize, texels: usize, width: u32, height: u32 },
    #[error("objects: {0}")]
    BadObjects(String),
    #[error("object {object} (\"{name}\"): {reason}")]
    BadPose { object: usize, name: String, reason: String },
}

/// How [`Scene::from_parts`] treats a triangle with a non-finite vertex.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum NonFinitePolicy {
    /// Refuse the scene (the default for files: a NaN vertex means the file is broken).
    #[default]
    Reject,
    /// Drop such triangles and count them in the report.
    Drop,
}

/// A validated scene, flattened to world space.
///
/// **Invariants** (established by [`Scene::from_parts`], relied on everywhere):
/// every triangle has three in-range, finite vertices and non-zero area; every triangle has
/// an in-range material; shading normals are unit length and finite; `uvs.len() ==
/// positions.len()`; materials and lights are finite and non-negative.
#[derive(Clone, Debug)]
pub struct Scene {
    name: String,
    /// World space at the current poses (derived from the object-space arrays).
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    /// Object space, as given.
    local_positions: Vec<Vec3>,
    local_normals: Vec<Vec3>,
    objects: Vec<Object>,
    uvs: Vec<Vec2>,
    triangles: Vec<[u32; 3]>,
    material_ids: Vec<u32>,
    materials: Vec<Material>,
    textures: Vec<Texture>,
    emitters: Vec<Emitter>,
    /// The punctual and directional lights the file brought (a frame's lights are passed
    /// to the renderer on their own: [`Lights`]).
    lights: Lights,
    pub cameras: Vec<Camera>,
    bounds: Bounds,
    /// Unit geometric normal per triangle (derived from the vertices; cached because every
    /// hit needs it).
    face_normals: Vec<Vec3>,
    /// Whether a triangle has a mirror or glass material (materials other than their
    /// emission never change, so it is found once: [`Scene::has_specular`] is asked per
    /// frame and per photon-map build, and scanning millions of triangles cost ms).
    has_specular: bool,
    /// See [`Scene::generation`].
    generation: u64,
}

/// A generation no scene has had yet in this process.
fn new_generation() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    pub min: Vec3,
    pub max: Vec3,
}

impl Bounds {
    pub const EMPTY: Bounds = Bounds { min: Vec3::INFINITY, max: Vec3::NEG_INFINITY };

    /// Where `ray` (its line from the origin on, `t ≥ 0`, whatever its `t_max`) enters the
    /// closed box, if it does.
    pub fn ray_entry(&self, ray: &crate::Ray) -> Option<f32> {
        if self.is_empty() {
            return None;
        }
        let inv = ray.direction.recip();
        let t0 = (self.min - ray.origin) * inv;
        let t1 = (self.max - ray.origin) * inv;
        // NaN (0 · ∞ for an origin on a slab face, parallel ray) counts as inside that slab.
        let near = t0.min(t1);
        let far = t0.max(t1);
        let near = [near.x, near.y, near.z].into_iter().filter(|t| !t.is_nan()).fold(0.0f32, f32::max);
        let far = [far.x, far.y, far.z].into_iter().filter(|t| !t.is_nan()).fold(f32::INFINITY, f32::min);
        (near <= far).then_some(near)
    }

    pub fn from_points(points: impl IntoIterator<Item = Vec3>) -> Bounds {
        points.into_iter().fold(Bounds::EMPTY, |b, p| Bounds { min: b.min.min(p), max: b.max.max(p) })
    }

    pub fn is_empty(&self) -> bool {
        self.min.cmpgt(self.max).any()
    }

    pub fn diagonal(&self) -> Vec3 {
        if self.is_empty() { Vec3::ZERO } else { self.max - self.min }
    }

    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    /// The length of the diagonal: the scene's characteristic size, m.
    pub fn extent(&self) -> f32 {
        self.diagonal().length()
    }

    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    pub fn union(&self, other: &Bounds) -> Bounds {
        Bounds { min: self.min.min(other.min), max: self.max.max(other.max) }
    }

    /// Whether the two boxes share a point (closed boxes).
    pub fn overlaps(&self, other: &Bounds) -> bool {
        self.min.cmple(other.max).all() && other.min.cmple(self.max).all()
    }

    /// The box grown by `margin` on every side.
    pub fn grown(&self, margin: f32) -> Bounds {
        if self.is_empty() { *self } else { Bounds { min: self.min - margin, max: self.max + margin } }
    }
}

impl Scene {
    /// Validates `parts` and builds the scene: drops zero-area triangles (counted in the
    /// report), normalises or recomputes shading normals, finds the emissive triangles.
    pub fn from_parts(parts: SceneParts, policy: NonFinitePolicy) -> Result<(Scene, ImportReport), SceneError> {
        let SceneParts {
            name,
            positions,
            mut normals,
            mut uvs,
            triangles,
            material_ids,
            materials,
            textures,
            lights,
            cameras,
            objects,
        } = parts;
        let mut report = ImportReport::default();
        if triangles.len() != material_ids.len() {
            return Err(SceneError::LengthMismatch {
                what: "triangle and material-id",
                a: triangles.len(),
                b: material_ids.len(),
            });
        }
        if !normals.is_empty() && normals.len() != positions.len() {
            return Err(SceneError::LengthMismatch {
                what: "position and normal",
                a: positions.len(),
                b: normals.len(),
            });
        }
        if !uvs.is_empty() && uvs.len() != positions.len() {
            return Err(SceneError::LengthMismatch { what: "position and uv", a: positions.len(), b: uvs.len() });
        }
        for (i, m) in materials.iter().enumerate() {
            let ok = |v: Vec3| v.is_finite() && v.min_element() >= 0.0;
            let ior_ok = match m.specular {
                Specular::Dielectric { ior } => ior.is_finite() && ior > 0.0,
                _ => true,
            };
            if !ok(m.albedo)
                || !ok(m.emission)
                || !ior_ok
                || m.albedo_texture.is_some_and(|t| t as usize >= textures.len())
            {
                return Err(SceneError::BadMaterial { material: i, name: m.name.clone() });
            }
        }
        for (i, t) in textures.iter().enumerate() {
            if t.width == 0 || t.height == 0 || t.texels.len() != t.width as usize * t.height as usize {
                return Err(SceneError::BadTexture {
                    texture: i,
                    texels: t.texels.len(),
                    width: t.width,
                    height: t.height,
                });
            }
        }
        let lights = Lights::new(lights)?;

        // Objects: given ones must tile the triangles in order; none means one for all.
        let objects = if objects.is_empty() {
            vec![ObjectPart { name: name.clone(), triangles: 0..triangles.len() as u32, pose: Pose::IDENTITY }]
        } else {
            objects
        };
        let mut next = 0u32;
        for (i, o) in objects.iter().enumerate() {
            if o.triangles.start != next || o.triangles.end < o.triangles.start {
                return Err(SceneError::BadObjects(format!(
                    "object {i} (\"{}\") has triangles {:?}; objects must cover the triangles in order from {next}",
                    o.name, o.triangles
                )));
            }
            if !o.pose.is_valid() {
                return Err(SceneError::BadPose { object: i, name: o.name.clone(), reason: format!("{:?}", o.pose) });
            }
            next = o.triangles.end;
        }
        if next as usize != triangles.len() {
            return Err(SceneError::BadObjects(format!("the objects cover {next} triangles of {}", triangles.len())));
        }

        // Each object owns the run of vertices from the first to the last its triangles use;
        // runs must not overlap, so that a pose moves its own vertices only.
        let mut vertex_ranges = Vec::with_capacity(objects.len());
        for part in &objects {
            let (mut lo, mut hi) = (u32::MAX, 0u32);
            for t in part.triangles.clone() {
                for &index in &triangles[t as usize] {
                    if index as usize >= positions.len() {
                        return Err(SceneError::IndexOutOfRange {
                            triangle: t as usize,
                            index,
                            n_vertices: positions.len(),
                        });
                    }
                    (lo, hi) = (lo.min(index), hi.max(index));
                }
            }
            vertex_ranges.push(if lo == u32::MAX { 0..0 } else { lo..hi + 1 });
        }
        let mut by_start: Vec<usize> = (0..objects.len()).filter(|&o| !vertex_ranges[o].is_empty()).collect();
        by_start.sort_by_key(|&o| vertex_ranges[o].start);
        for pair in by_start.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            if vertex_ranges[a].end > vertex_ranges[b].start {
                return Err(SceneError::BadObjects(format!(
                    "objects {a} (\"{}\") and {b} (\"{}\") share vertices ({:?} and {:?}); each object's vertices must be a run of its own",
                    objects[a].name, objects[b].name, vertex_ranges[a], vertex_ranges[b]
                )));
            }
        }
        let mut vertex_pose = vec![Pose::IDENTITY; positions.len()];
        for (part, range) in objects.iter().zip(&vertex_ranges) {
            vertex_pose[range.start as usize..range.end as usize].fill(part.pose);
        }
        let pose_of = |v: usize| vertex_pose[v];
        let world: Vec<Vec3> = positions.iter().enumerate().map(|(v, &p)| pose_of(v).transform_point(p)).collect();

        let mut kept_triangles = Vec::with_capacity(triangles.len());
        let mut kept_materials = Vec::with_capacity(triangles.len());
        let mut kept_objects = Vec::with_capacity(objects.len());
        for (o, part) in objects.iter().enumerate() {
            let first = kept_triangles.len() as u32;
            for t in part.triangles.clone() {
                let (tri, material) = (triangles[t as usize], material_ids[t as usize]);
                if material as usize >= materials.len() {
                    return Err(SceneError::MaterialOutOfRange {
                        triangle: t as usize,
                        material,
                        n_materials: materials.len(),
                    });
                }
                if let Some(bad) =
                    tri.iter().find(|&&i| !positions[i as usize].is_finite() || !world[i as usize].is_finite())
                {
                    match policy {
                        NonFinitePolicy::Reject => {
                            return Err(SceneError::NonFiniteVertex {
                                vertex: *bad as usize,
                                position: world[*bad as usize],
                            });
                        }
                        NonFinitePolicy::Drop => {
                            report.non_finite_triangles += 1;
                            continue;
                        }
                    }
                }
                let [a, b, c] = tri.map(|i| world[i as usize]);
                if is_degenerate(a, b, c) {
                    report.degenerate_triangles += 1;
                    continue;
                }
                kept_triangles.push(tri);
                kept_materials.push(material);
            }
            let kept = first..kept_triangles.len() as u32;
            if kept.is_empty() {
                continue;
            }
            kept_objects.push(Object {
                name: part.name.clone(),
                triangles: kept,
                vertices: vertex_ranges[o].clone(),
                rest: part.pose,
                pose: part.pose,
                bounds: Bounds::EMPTY,
                local_bounds: Bounds::EMPTY,
                emissive: false,
                area: 0.0,
            });
        }
        // Shading normals, in object space: keep given ones that are usable (normalised),
        // else the area-weighted average of the faces around the vertex.
        let face_normals = vertex_normals_from_faces(&positions, &kept_triangles);
        if normals.is_empty() {
            normals = face_normals;
        } else {
            let mut fixed = 0usize;
            for (n, face) in normals.iter_mut().zip(&face_normals) {
                if n.is_finite() && n.is_normalized() {
                    continue;
                }
                match n.try_normalize() {
                    Some(unit) => *n = unit,
                    None => {
                        // A zero normal means "none given"; a non-finite one is worth a warning.
                        fixed += !n.is_finite() as usize;
                        *n = *face;
                    }
                }
            }
            if fixed > 0 {
                report.warnings.push(format!("{fixed} vertex normals were non-finite; recomputed from the faces"));
            }
        }
        if uvs.is_empty() {
            uvs = vec![Vec2::ZERO; positions.len()];
        }
        if let Some(bad) = uvs.iter().position(|uv| !uv.is_finite()) {
            report.warnings.push(format!("vertex {bad} (and maybe others) has a non-finite uv; set to 0"));
            for uv in &mut uvs {
                if !uv.is_finite() {
                    *uv = Vec2::ZERO;
                }
            }
        }

        let world_normals = normals.iter().enumerate().map(|(v, &n)| pose_of(v).transform_normal(n)).collect();
        let mut scene = Scene {
            name,
            positions: world,
            normals: world_normals,
            local_positions: positions,
            local_normals: normals,
            objects: kept_objects,
            uvs,
            triangles: kept_triangles,
            material_ids: kept_materials,
            materials,
            textures,
            emitters: Vec::new(),
            lights,
            cameras,
            bounds: Bounds::EMPTY,
            face_normals: Vec::new(),
            has_specular: false,
            generation: new_generation(),
        };
        scene.face_normals = scene.compute_face_normals();
        scene.has_specular = scene.material_ids.iter().any(|&m| scene.materials[m as usize].specular != Specular::None);
        scene.emitters = scene.find_emitters();
        for o in 0..scene.objects.len() {
            scene.update_object_bounds(o);
        }
        scene.bounds = scene.objects.iter().fold(Bounds::EMPTY, |b, o| b.union(&o.bounds));
        Ok((scene, report))
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn n_triangles(&self) -> usize {
        self.triangles.len()
    }
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }
    pub fn normals(&self) -> &[Vec3] {
        &self.normals
    }
    /// Vertex positions in the space of their object.
    pub fn local_positions(&self) -> &[Vec3] {
        &self.local_positions
    }
    /// Shading normals in the space of their object.
    pub fn local_normals(&self) -> &[Vec3] {
        &self.local_normals
    }
    pub fn uvs(&self) -> &[Vec2] {
        &self.uvs
    }
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }
    pub fn material_ids(&self) -> &[u32] {
        &self.material_ids
    }
    pub fn materials(&self) -> &[Material] {
        &self.materials
    }
    pub fn textures(&self) -> &[Texture] {
        &self.textures
    }
    /// The emissive triangles (area lights), in triangle order.
    pub fn emitters(&self) -> &[Emitter] {
        &self.emitters
    }
    pub fn bounds(&self) -> Bounds {
        self.bounds
    }

    /// The punctual and directional lights the scene's file brought.
    pub fn lights(&self) -> &Lights {
        &self.lights
    }

    /// The scene as a file bringing `lights` would load (for export, and for tests and tools
    /// that add a light to a built-in scene).
    pub fn with_lights(mut self, lights: Lights) -> Scene {
        self.lights = lights;
        self
    }

    /// Adds `light` (checked) to the lights the scene brings, as a file with it would.
    pub fn add_light(&mut self, light: Light) -> Result<(), SceneError> {
        self.lights = self.lights.with(light)?;
        self.generation = new_generation();
        Ok(())
    }

    /// An id of the scene's content, O(1) to compare: new at construction and after every
    /// change through `&mut self`, kept by a clone. Two scenes of the same generation are the
    /// same scene (what is derived from one, a photon path say, holds for the other).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The objects, in triangle order.
    pub fn objects(&self) -> &[Object] {
        &self.objects
    }

    /// The object a triangle belongs to.
    pub fn object_of(&self, t: TriangleId) -> usize {
        self.objects.partition_point(|o| o.triangles.end <= t)
    }

    /// The object named `name`, or numbered `name` (its index, as `#3` or `3`).
    pub fn find_object(&self, name: &str) -> Option<usize> {
        if let Some(i) = self.objects.iter().position(|o| o.name == name) {
            return Some(i);
        }
        let index: usize = name.strip_prefix('#').unwrap_or(name).parse().ok()?;
        (index < self.objects.len()).then_some(index)
    }

    /// Places object `object` at `pose`: its world-space vertices, normals and bounds follow
    /// (computed from object space, so the same pose always gives the same bits), and so do
    /// the emitters it carries. The cache, BVH and photon map built on the scene do not:
    /// `Bvh::set_pose` and the cache's move update follow a move.
    pub fn set_pose(&mut self, object: usize, pose: Pose) -> Result<(), SceneError> {
        self.check_pose(object, &pose)?;
        let o = &self.objects[object];
        let range = o.vertices.start as usize..o.vertices.end as usize;
        let moved: Vec<Vec3> = self.local_positions[range.clone()].iter().map(|&p| pose.transform_point(p)).collect();
        self.positions[range.clone()].copy_from_slice(&moved);
        for (w, &n) in self.normals[range.clone()].iter_mut().zip(&self.local_normals[range]) {
            *w = pose.transform_normal(n);
        }
        let triangles = self.objects[object].triangles.clone();
        for t in triangles {
            let [a, b, c] = self.vertices(t);
            self.face_normals[t as usize] = (b - a).cross(c - a).normalize_or_zero();
        }
        self.objects[object].pose = pose;
        self.update_object_bounds(object);
        self.generation = new_generation();
        self.bounds = self.objects.iter().fold(Bounds::EMPTY, |b, o| b.union(&o.bounds));
        if self.objects[object].emissive {
            self.emitters = self.find_emitters();
        }
        Ok(())
    }

    /// The scene as parts again (object space, objects at their current poses), to build a
    /// changed scene from.
    pub fn to_parts(&self) -> SceneParts {
        SceneParts {
            name: self.name.clone(),
            positions: self.local_positions.clone(),
            normals: self.local_normals.clone(),
            uvs: self.uvs.clone(),
            triangles: self.triangles.clone(),
            material_ids: self.material_ids.clone(),
            materials: self.materials.clone(),
            textures: self.textures.clone(),
            lights: self.lights.to_vec(),
            cameras: self.cameras.clone(),
            objects: self
                .objects
                .iter()
                .map(|o| ObjectPart { name: o.name.clone(), triangles: o.triangles.clone(), pose: o.pose })
                .collect(),
        }
    }

    /// Places several objects, all or none: every pose is checked before any is set.
    pub fn set_poses(&mut self, poses: &[(usize, Pose)]) -> Result<(), SceneError> {
        for (object, pose) in poses {
            self.check_pose(*object, pose)?;
        }
        for &(object, pose) in poses {
            self.set_pose(object, pose)?;
        }
        Ok(())
    }

    /// Whether `object` exists and `pose` is a valid pose that keeps its vertices finite
    /// (its object-space box's corners, and so every vertex inside it).
    fn check_pose(&self, object: usize, pose: &Pose) -> Result<(), SceneError> {
        let Some(o) = self.objects.get(object) else {
            return Err(SceneError::BadObjects(format!("no object {object} (the scene has {})", self.objects.len())));
        };
        let bad = |reason: String| SceneError::BadPose { object, name: o.name.clone(), reason };
        if !pose.is_valid() {
            return Err(bad(format!("{pose:?} is not a valid pose")));
        }
        let world = pose.transform_bounds(&o.local_bounds);
        if !(world.min.is_finite() && world.max.is_finite()) {
            return Err(bad(format!("{pose:?} takes vertices to non-finite positions")));
        }
        Ok(())
    }

    /// The current poses, one per object.
    pub fn poses(&self) -> Vec<Pose> {
        self.objects.iter().map(|o| o.pose).collect()
    }

    fn update_object_bounds(&mut self, object: usize) {
        let o = &self.objects[object];
        let corners = self.triangles[o.triangles.start as usize..o.triangles.end as usize].iter().flatten();
        let world = Bounds::from_points(corners.clone().map(|&i| self.positions[i as usize]));
        let local = Bounds::from_points(corners.map(|&i| self.local_positions[i as usize]));
        let emissive = o.triangles.clone().any(|t| self.material(t).is_emissive());
        let area = o.triangles.clone().map(|t| self.triangle_area(t) as f64).sum();
        let o = &mut self.objects[object];
        (o.bounds, o.local_bounds, o.emissive, o.area) = (world, local, emissive, area);
    }

    /// Changes the emitted radiance of material `material` (W/(m²·sr)): area lights are
    /// lights, free to change like punctual ones. Negative or non-finite values are refused.
    pub fn set_emission(&mut self, material: usize, emission: Vec3) -> Result<(), SceneError> {
        let name = self.materials.get(material).map(|m| m.name.clone()).unwrap_or_default();
        if material >= self.materials.len() || !emission.is_finite() || emission.min_element() < 0.0 {
            return Err(SceneError::BadMaterial { material, name });
        }
        self.materials[material].emission = emission;
        self.emitters = self.find_emitters();
        self.generation = new_generation();
        for o in 0..self.objects.len() {
            self.update_object_bounds(o);
        }
        Ok(())
    }

    fn compute_face_normals(&self) -> Vec<Vec3> {
        (0..self.triangles.len() as u32)
            .map(|t| {
                let [a, b, c] = self.vertices(t);
                (b - a).cross(c - a).normalize_or_zero()
            })
            .collect()
    }

    fn find_emitters(&self) -> Vec<Emitter> {
        (0..self.triangles.len() as u32)
            .filter_map(|t| {
                let m = self.material(t);
                m.is_emissive().then(|| Emitter {
                    triangle: t,
                    radiance: m.emission,
                    area: self.triangle_area(t),
                    double_sided: m.double_sided,
                })
            })
            .collect()
    }

    pub fn material(&self, t: TriangleId) -> &Material {
        &self.materials[self.material_ids[t as usize] as usize]
    }

    pub fn vertices(&self, t: TriangleId) -> [Vec3; 3] {
        self.triangles[t as usize].map(|i| self.positions[i as usize])
    }

    /// Triangle `t`'s vertices in its object's rest space ([`Object::to_rest`]): the world
    /// vertices while the object is at rest, bit for bit (both are the rest pose applied to
    /// the object-space vertices).
    pub fn rest_vertices(&self, t: TriangleId) -> [Vec3; 3] {
        let object = &self.objects[self.object_of(t)];
        if object.at_rest() {
            return self.vertices(t);
        }
        self.triangles[t as usize].map(|i| object.rest.transform_point(self.local_positions[i as usize]))
    }

    /// The geometric normal of triangle `t` in its object's rest space (the world one at rest).
    pub fn rest_geometric_normal(&self, t: TriangleId) -> Vec3 {
        if self.objects[self.object_of(t)].at_rest() {
            return self.geometric_normal(t);
        }
        let [a, b, c] = self.rest_vertices(t);
        (b - a).cross(c - a).normalize_or_zero()
    }

    pub fn triangle_area(&self, t: TriangleId) -> f32 {
        let [a, b, c] = self.vertices(t);
        0.5 * (b - a).cross(c - a).length()
    }

    /// The unit geometric normal of the counter-clockwise winding (the front face).
    #[inline]
    pub fn geometric_normal(&self, t: TriangleId) -> Vec3 {
        self.face_normals[t as usize]
    }

    /// Whether any material is specular: the scene then needs a caustic map.
    pub fn has_specular(&self) -> bool {
        self.has_specular
    }

    /// The position at barycentrics (b1, b2) of triangle `t`, m: [`Scene::surface_point`]'s,
    /// without the normals.
    #[inline]
    pub fn position_at(&self, t: TriangleId, b1: f32, b2: f32) -> Vec3 {
        let [i0, i1, i2] = self.triangles[t as usize];
        let v = &self.positions;
        v[i0 as usize] * (1.0 - b1 - b2) + v[i1 as usize] * b1 + v[i2 as usize] * b2
    }

    /// The surface at barycentrics (b1, b2) (weights of vertices 1 and 2) of triangle `t`.
    pub fn surface_point(&self, t: TriangleId, b1: f32, b2: f32) -> SurfacePoint {
        let [i0, i1, i2] = self.triangles[t as usize];
        let b0 = 1.0 - b1 - b2;
        let p = |v: &[Vec3]| v[i0 as usize] * b0 + v[i1 as usize] * b1 + v[i2 as usize] * b2;
        let position = self.position_at(t, b1, b2);
        let geometric_normal = self.geometric_normal(t);
        let mut shading_normal = p(&self.normals).try_normalize().unwrap_or(geometric_normal);
        // Shading normals on the other side of the face than the geometric normal (bad files,
        // mirroring transforms) would flip lighting: keep them on the geometric side.
        if shading_normal.dot(geometric_normal) < 0.0 {
            shading_normal = -shading_normal;
        }
        let uv = self.uvs[i0 as usize] * b0 + self.uvs[i1 as usize] * b1 + self.uvs[i2 as usize] * b2;
        SurfacePoint { triangle: t, position, geometric_normal, shading_normal, uv }
    }

    /// Diffuse reflectance ρ at a surface point (albedo × texture), linear RGB.
    pub fn albedo(&self, point: &SurfacePoint) -> Vec3 {
        let m = self.material(point.triangle);
        match m.albedo_texture {
            Some(tex) => m.albedo * self.textures[tex as usize].sample(point.uv),
            None => m.albedo,
        }
    }

    /// Emitted radiance L_e leaving the surface of triangle `t` towards direction `wo` (unit,
    /// pointing away from the surface), W/(m²·sr).
    pub fn emitted_radiance(&self, t: TriangleId, wo: Vec3) -> Vec3 {
        let m = self.material(t);
        if !m.is_emissive() {
            return Vec3::ZERO;
        }
        if m.double_sided || self.geometric_normal(t).dot(wo) > 0.0 { m.emission } else { Vec3::ZERO }
    }

    /// Total surface area of all triangles, m² (kept per object, so O(objects): the photon
    /// map reads it at every build).
    pub fn surface_area(&self) -> f32 {
        self.objects.iter().map(|o| o.area).sum::<f64>() as f32
    }

    /// A hash of geometry (object space and the objects' rest poses, not their current
    /// poses) and reflective materials — not lights, not cameras, not emission — so that a
    /// baked cache can be checked against the scene it was made for while the lights
    /// (punctual ones and the emission of area lights) and the objects' poses stay free to
    /// change.
    pub fn fingerprint(&self) -> u64 {
        use xxhash_rust::xxh3::Xxh3;
        let mut h = Xxh3::new();
        h.update(b"relume-scene-fingerprint-v2");
        h.update(bytemuck::cast_slice(&self.local_positions));
        h.update(bytemuck::cast_slice(&self.local_normals));
        for o in &self.objects {
            h.update(&o.triangles.start.to_le_bytes());
            h.update(&o.triangles.end.to_le_bytes());
            h.update(bytemuck::bytes_of(&o.rest.translation));
            h.update(bytemuck::bytes_of(&o.rest.rotation));
            h.update(&o.rest.scale.to_le_bytes());
        }
        h.update(bytemuck::cast_slice(&self.uvs));
        h.update(bytemuck::cast_slice(&self.triangles));
        h.update(bytemuck::cast_slice(&self.material_ids));
        for m in &self.materials {
            h.update(bytemuck::bytes_of(&m.albedo));
            h.update(&m.albedo_texture.map_or(u32::MAX, |t| t).to_le_bytes());
            // Emission is light, not geometry: free to change after a bake.
            h.update(&[m.double_sided as u8]);
            match m.specular {
                Specular::None => h.update(&[0]),
                Specular::Mirror => h.update(&[1]),
                Specular::Dielectric { ior } => {
                    h.update(&[2]);
                    h.update(&ior.to_le_bytes());
                }
            }
        }
        for t in &self.textures {
            h.update(&t.width.to_le_bytes());
            h.update(&t.height.to_le_bytes());
            h.update(bytemuck::cast_slice(&t.texels));
        }
        h.digest()
    }

    /// A copy of the scene with every length multiplied by `factor` (positions, cameras,
    /// light positions), and light intensities scaled so that the image stays the same:
    /// point/spot intensity × factor² keeps the irradiance I/d² unchanged.
    pub fn scaled(&self, factor: f32) -> Scene {
        let mut s = self.clone();
        for p in &mut s.local_positions {
            *p *= factor;
        }
        for o in &mut s.objects {
            o.rest.translation *= factor;
            o.pose.translation *= factor;
        }
        for o in 0..s.objects.len() {
            let range = s.objects[o].vertices.start as usize..s.objects[o].vertices.end as usize;
            let pose = s.objects[o].pose;
            for v in range {
                s.positions[v] = pose.transform_point(s.local_positions[v]);
            }
            s.update_object_bounds(o);
        }
        for e in &mut s.emitters {
            e.area *= factor * factor;
        }
        for c in &mut s.cameras {
            c.eye *= factor;
        }
        s.lights = self.lights.scaled(factor);
        s.bounds = s.objects.iter().fold(Bounds::EMPTY, |b, o| b.union(&o.bounds));
        s.generation = new_generation();
        s
    }
}

/// A point on a surface, in world space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    pub triangle: TriangleId,
    pub position: Vec3,
    /// Unit normal of the counter-clockwise winding.
    pub geometric_normal: Vec3,
    /// Unit interpolated shading normal, on the same side as `geometric_normal`.
    pub shading_normal: Vec3,
    pub uv: Vec2,
}

/// Zero area up to rounding: the cross product is negligible against the edge lengths, or
/// not finite.
fn is_degenerate(a: Vec3, b: Vec3, c: Vec3) -> bool {
    let e1 = b - a;
    let e2 = c - a;
    let cross = e1.cross(e2).length();
    let scale = e1.length_squared().max(e2.length_squared()).max((c - b).length_squared());
    !(cross.is_finite() && cross > scale * 1e-12)
}

fn vertex_normals_from_faces(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut sums = vec![Vec3::ZERO; positions.len()];
    for tri in triangles {
        let [a, b, c] = tri.map(|i| positions[i as usize]);
        // Unnormalised cross product: weighted by twice the area.
        let n = (b - a).cross(c - a);
        for &i in tri {
            sums[i as usize] += n;
        }
    }
    sums.into_iter().map(|n| n.try_normalize().unwrap_or(Vec3::Z)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_entry_finds_the_box() {
        let b = Bounds { min: Vec3::splat(1.0), max: Vec3::splat(2.0) };
        let ray = crate::Ray::new(Vec3::ZERO, Vec3::ONE.normalize(), f32::INFINITY);
        assert!((b.ray_entry(&ray).unwrap() - 3f32.sqrt()).abs() < 1e-5);
        let away = crate::Ray::new(Vec3::ZERO, -Vec3::ONE.normalize(), f32::INFINITY);
        assert_eq!(b.ray_entry(&away), None);
        // Axis-parallel, inside two slabs.
        let along = crate::Ray::new(Vec3::new(0.0, 1.5, 1.5), Vec3::X, f32::INFINITY);
        assert!((b.ray_entry(&along).unwrap() - 1.0).abs() < 1e-6);
        let beside = crate::Ray::new(Vec3::new(0.0, 2.5, 1.5), Vec3::X, f32::INFINITY);
        assert_eq!(b.ray_entry(&beside), None);
        // From inside: at 0.
        let inside = crate::Ray::new(Vec3::splat(1.5), Vec3::Y, f32::INFINITY);
        assert_eq!(b.ray_entry(&inside), Some(0.0));
    }

    fn quad_parts() -> SceneParts {
        SceneParts {
            name: "quad".into(),
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y, Vec3::new(2.0, 0.0, 0.0)],
            triangles: vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]],
            material_ids: vec![0, 0, 0],
            materials: vec![Material::diffuse("white", Vec3::splat(0.5))],
            ..Default::default()
        }
    }

    /// A clone keeps the generation, every change makes a new one; the surface area kept
    /// per object follows a scaling pose and equals the sum over the triangles.
    #[test]
    fn generation_changes_with_the_scene_and_area_follows_the_pose() {
        let (mut scene, _) = Scene::from_parts(quad_parts(), NonFinitePolicy::Reject).unwrap();
        let (other, _) = Scene::from_parts(quad_parts(), NonFinitePolicy::Reject).unwrap();
        assert_ne!(scene.generation(), other.generation());
        let copy = scene.clone();
        assert_eq!(copy.generation(), scene.generation());
        let sum = |s: &Scene| (0..s.n_triangles() as u32).map(|t| s.triangle_area(t) as f64).sum::<f64>() as f32;
        assert_eq!(scene.surface_area(), sum(&scene));
        scene.set_pose(0, crate::Pose::new(Vec3::X, glam::Quat::IDENTITY, 2.0).unwrap()).unwrap();
        assert_ne!(scene.generation(), copy.generation());
        assert!((scene.surface_area() - 4.0 * copy.surface_area()).abs() < 1e-5);
        assert_eq!(scene.surface_area(), sum(&scene));
        let before = scene.generation();
        scene.set_emission(0, Vec3::ONE).unwrap();
        assert_ne!(scene.generation(), before);
        assert_ne!(scene.scaled(2.0).generation(), scene.generation());
    }

    #[test]
    fn project_inverts_direction() {
        let camera = Camera::look_at("c", Vec3::new(1.0, 2.0, 3.0), Vec3::new(-0.5, 1.0, -2.0), Vec3::Y, 0.7).unwrap();
        for (ndc, aspect) in [(Vec2::new(0.5, 0.5), 1.0), (Vec2::new(0.1, 0.9), 1.5), (Vec2::new(0.97, 0.02), 0.75)] {
            let p = camera.eye + camera.direction(ndc, aspect) * 4.2;
            let back = camera.project(p, aspect).unwrap();
            assert!((back - ndc).length() < 1e-5, "{ndc} → {back}");
        }
        assert_eq!(camera.project(camera.eye - camera.forward, 1.0), None);
    }

    #[test]
    fn degenerate_triangles_are_dropped_and_counted() {
        let (scene, report) = Scene::from_parts(quad_parts(), NonFinitePolicy::Reject).unwrap();
        assert_eq!(scene.n_triangles(), 2);
        assert_eq!(report.degenerate_triangles, 1);
        assert!((scene.geometric_normal(0) - Vec3::Z).length() < 1e-6);
        assert!((scene.normals()[0] - Vec3::Z).length() < 1e-6);
    }

    #[test]
    fn bad_indices_and_nan_are_errors() {
        let mut parts = quad_parts();
        parts.triangles[1] = [0, 2, 9];
        assert!(matches!(
            Scene::from_parts(parts, NonFinitePolicy::Reject),
            Err(SceneError::IndexOutOfRange { index: 9, .. })
        ));
        let mut parts = quad_parts();
        parts.positions[3] = Vec3::new(f32::NAN, 0.0, 0.0);
        assert!(matches!(
            Scene::from_parts(parts.clone(), NonFinitePolicy::Reject),
            Err(SceneError::NonFiniteVertex { vertex: 3, .. })
        ));
        let (scene, report) = Scene::from_parts(parts, NonFinitePolicy::Drop).unwrap();
        assert_eq!((scene.n_triangles(), report.non_finite_triangles), (1, 1));
    }

    #[test]
    fn fingerprint_ignores_lights_and_emission_but_not_geometry() {
        let (a, _) = Scene::from_parts(quad_parts(), NonFinitePolicy::Reject).unwrap();
        let mut parts = quad_parts();
        parts.lights.push(Light {
            name: "l".into(),
            intensity: Vec3::ONE,
            kind: LightKind::Point { position: Vec3::Z },
        });
        let (b, _) = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap();
        assert_eq!(a.fingerprint(), b.fingerprint());
        let mut parts = quad_parts();
        parts.positions[2].z = 0.01;
        let (c, _) = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap();
        assert_ne!(a.fingerprint(), c.fingerprint());
        let mut parts = quad_parts();
        parts.materials[0].albedo.x = 0.6;
        let (d, _) = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap();
        assert_ne!(a.fingerprint(), d.fingerprint());
    }

    fn two_object_parts() -> SceneParts {
        let mut parts = quad_parts();
        parts.triangles = vec![[0, 1, 2], [0, 2, 3], [5, 6, 7]];
        parts.positions.extend([Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 1.0)]);
        parts.material_ids = vec![0; 3];
        let pose = Pose::from_translation(Vec3::new(0.0, 0.0, 0.5));
        parts.objects = vec![
            ObjectPart { name: "quad".into(), triangles: 0..2, pose: Pose::IDENTITY },
            ObjectPart { name: "tri".into(), triangles: 2..3, pose },
        ];
        parts
    }

    #[test]
    fn a_pose_moves_its_object_and_back_to_the_same_bits() {
        let (mut scene, _) = Scene::from_parts(two_object_parts(), NonFinitePolicy::Reject).unwrap();
        assert_eq!(scene.objects().len(), 2);
        assert_eq!(scene.positions()[5], Vec3::new(0.0, 0.0, 1.5));
        assert_eq!((scene.object_of(0), scene.object_of(1), scene.object_of(2)), (0, 0, 1));
        assert_eq!(scene.find_object("tri"), Some(1));
        assert_eq!(scene.find_object("#0"), Some(0));
        assert_eq!(scene.find_object("nothing"), None);
        let (before, fingerprint) = (scene.clone(), scene.fingerprint());
        let turned =
            Pose::new(Vec3::new(1.0, 0.0, 0.0), glam::Quat::from_rotation_x(std::f32::consts::FRAC_PI_2), 2.0).unwrap();
        scene.set_pose(1, turned).unwrap();
        // Object space z = 1 turned about x by 90° and doubled: y = −2, at x + 1.
        assert!((scene.positions()[5] - Vec3::new(1.0, -2.0, 0.0)).length() < 1e-6);
        assert!((scene.geometric_normal(2) - -Vec3::Y).length() < 1e-6);
        assert!(scene.bounds().min.y < -1.9 && scene.objects()[1].bounds.max.x > 1.9);
        assert_eq!(&scene.positions()[..5], &before.positions()[..5]);
        assert_eq!(scene.fingerprint(), fingerprint, "a pose is not part of the fingerprint");
        scene.set_pose(1, before.objects()[1].pose).unwrap();
        assert_eq!(scene.positions(), before.positions());
        assert_eq!(scene.normals(), before.normals());
        assert_eq!(scene.bounds(), before.bounds());
        let bad = Pose { scale: -1.0, ..Pose::IDENTITY };
        assert!(matches!(scene.set_pose(1, bad), Err(SceneError::BadPose { object: 1, .. })));
        assert!(matches!(scene.set_pose(7, Pose::IDENTITY), Err(SceneError::BadObjects(_))));
    }

    #[test]
    fn objects_must_tile_the_triangles_and_own_their_vertices() {
        let mut parts = two_object_parts();
        parts.objects[1].triangles = 2..2;
        assert!(matches!(Scene::from_parts(parts, NonFinitePolicy::Reject), Err(SceneError::BadObjects(_))));
        let mut parts = two_object_parts();
        parts.triangles[2] = [0, 6, 7];
        let err = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap_err();
        assert!(err.to_string().contains("share vertices"), "{err}");
        let mut parts = two_object_parts();
        parts.objects[1].pose.scale = 0.0;
        assert!(matches!(Scene::from_parts(parts, NonFinitePolicy::Reject), Err(SceneError::BadPose { .. })));
        // The rest pose is part of the fingerprint.
        let (a, _) = Scene::from_parts(two_object_parts(), NonFinitePolicy::Reject).unwrap();
        let mut parts = two_object_parts();
        parts.objects[1].pose.translation.z = 0.6;
        let (b, _) = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap();
        assert_ne!(a.fingerprint(), b.fingerprint());
    }

    /// The closed-form solid angle of glTF's spot falloff against a midpoint-rule integral.
    #[test]
    fn spot_solid_angle_matches_quadrature() {
        for (inner, outer) in [(0.2f32, 0.5f32), (0.0, 0.8), (0.5, 0.5), (0.3, 1.5), (1.0, 3.1)] {
            let cone = SpotCone { inner_cone: inner, outer_cone: outer };
            let n = 200_000;
            let quadrature: f64 = (0..n)
                .map(|i| {
                    let c = -1.0 + 2.0 * (i as f64 + 0.5) / n as f64;
                    cone.falloff(c as f32) as f64 * 2.0 / n as f64
                })
                .sum::<f64>()
                * 2.0
                * std::f64::consts::PI;
            let closed = cone.solid_angle() as f64;
            assert!(
                (closed - quadrature).abs() < 1e-3 * closed.max(1e-3),
                "({inner}, {outer}): qmc {quadrature} closed-form {closed}"
            );
        }
    }

    /// Sampled cos θ follows the falloff: the histogram matches falloff / ∫ falloff.
    #[test]
    fn spot_falloff_sampling_matches_the_falloff() {
        let cone = SpotCone { inner_cone: 0.3, outer_cone: 0.7 };
        let (lo, n_bins, n) = (cone.outer_cone.cos(), 20usize, 400_000usize);
        let mut bins = vec![0usize; n_bins];
        for i in 0..n {
            let c = cone.sample_cos_angle((i as f32 + 0.5) / n as f32);
            assert!((lo..=1.0).contains(&c));
            bins[(((c - lo) / (1.0 - lo)) * n_bins as f32).min(n_bins as f32 - 1.0) as usize] += 1;
        }
        let total = cone.solid_angle() / (2.0 * PI);
        for (b, &count) in bins.iter().enumerate() {
            let c = lo + (b as f32 + 0.5) / n_bins as f32 * (1.0 - lo);
            let expected = cone.falloff(c) / total * (1.0 - lo) / n_bins as f32;
            assert!(
                (count as f32 / n as f32 - expected).abs() < 0.01,
                "bin {b}: {} vs {expected}",
                count as f32 / n as f32
            );
        }
    }

    #[test]
    fn camera_directions() {
        let cam = Camera::look_at("c", Vec3::ZERO, Vec3::Z, Vec3::Y, 90f32.to_radians()).unwrap();
        assert!((cam.direction(Vec2::splat(0.5), 1.0) - Vec3::Z).length() < 1e-6);
        // Top-left corner at 90° fov: (−x right because right = forward × up = −X).
        let d = cam.direction(Vec2::ZERO, 1.0);
        assert!((d - Vec3::new(1.0, 1.0, 1.0).normalize()).length() < 1e-5, "{d}");
    }

    #[test]
    fn texture_bilinear_and_wrap() {
        let t = Texture { width: 2, height: 1, texels: vec![[0.0; 3], [1.0; 3]] };
        assert!((t.sample(Vec2::new(0.5, 0.5)).x - 0.5).abs() < 1e-6);
        assert!((t.sample(Vec2::new(0.25, 0.5)).x - 0.0).abs() < 1e-6);
        assert!((t.sample(Vec2::new(1.25, 0.5)).x - 0.0).abs() < 1e-6);
    }
}
