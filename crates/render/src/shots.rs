//! Shots files: a sequence of frames, each a camera and per-light overrides (documented with
//! an example in `docs/SHOTS.md`). Frames are cumulative: what a frame does not mention stays
//! as the previous frame left it.

use geometry::{Camera, Light, LightKind, Lights, SpotCone};
use glam::Vec3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shots {
    pub frames: Vec<Shot>,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shot {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraSpec>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lights: Vec<LightSpec>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub objects: Vec<ObjectSpec>,
}

/// An object to place (by `name` — its glTF node's — or `index`): its pose in the world, as
/// glTF's node transform; what is omitted stays as it was.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<usize>,
    /// m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation: Option<[f32; 3]>,
    /// Unit quaternion (x, y, z, w), as glTF writes it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation: Option<[f32; 4]>,
    /// The rotation as yaw (about +Y), pitch (about +X) and roll (about +Z), degrees, applied
    /// roll first: R = R_y(yaw) · R_x(pitch) · R_z(roll). Not with `rotation`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_pitch_roll_deg: Option<[f32; 3]>,
    /// Uniform scale.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f32>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub eye: [f32; 3],
    pub target: [f32; 3],
    #[serde(default = "default_up")]
    pub up: [f32; 3],
    /// Vertical field of view, degrees; the previous camera's when omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f32>,
}

fn default_up() -> [f32; 3] {
    [0.0, 1.0, 0.0]
}

/// A light to change (by `name` or `index`) or, with a `type` and a new name, to add.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<usize>,
    /// "point", "spot" or "directional" (needed to add a light; changes the kind otherwise).
    #[serde(default, rename = "type", skip_serializing_if = "Option::is_none")]
    pub kind: Option<String>,
    /// m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<[f32; 3]>,
    /// Unit direction the light shines along (spot, directional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<[f32; 3]>,
    /// W/sr (point, spot) or W/m² (directional), RGB.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intensity: Option<[f32; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inner_cone_deg: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outer_cone_deg: Option<f32>,
}

/// A shots file or frame that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ShotsError {
    #[error("not a valid shots file: {0}")]
    Parse(#[from] serde_json::Error),
    #[error("frame {frame}: {message}")]
    Frame { frame: usize, message: String },
}

/// Name of the point light the orbit shots add when a scene has no punctual light.
pub const BULB: &str = "bulb";

/// Radiant intensity of the white bulb the tests, benches and report add to the built-in
/// scenes, W/sr (and of the orbit shots' bulb in a scene without area lights).
pub const DEFAULT_BULB_INTENSITY: f32 = 0.05;

/// A white point light [`BULB`] of [`DEFAULT_BULB_INTENSITY`] at `position` (m).
pub fn bulb(position: Vec3) -> geometry::Light {
    geometry::Light {
        name: BULB.into(),
        intensity: Vec3::splat(DEFAULT_BULB_INTENSITY),
        kind: geometry::LightKind::Point { position },
    }
}

/// A bulb as powerful as the scene's area lights together (Φ = 4π·I), white;
/// [`DEFAULT_BULB_INTENSITY`] in a scene without any.
pub fn bulb_intensity(scene: &geometry::Scene) -> Vec3 {
    let area: f32 = scene.emitters().iter().map(|e| e.power().element_sum() / 3.0).sum();
    Vec3::splat(if area > 0.0 { area / (4.0 * std::f32::consts::PI) } else { DEFAULT_BULB_INTENSITY })
}

/// The camera for a scene that has none: on the side of the bounds from which most of what
/// is seen is the front of surfaces — +Z first (glTF's front, where an open-fronted room
/// exported from the usual tools is open), then −Z, ±X, +Y — framing the bounds' face
/// towards it with a 40° field of view. Each side is judged by 32×32 rays towards the bounds: a camera
/// outside a closed room sees the back of its walls. `None` for a scene without triangles.
pub fn default_camera(scene: &geometry::Scene, bvh: &geometry::Bvh) -> Option<Camera> {
    let bounds = scene.bounds();
    if bounds.is_empty() || scene.n_triangles() == 0 {
        return None;
    }
    let (centre, half) = (bounds.center(), (0.5 * bounds.diagonal()).max(Vec3::splat(1e-6)));
    let yfov = 40f32.to_radians();
    let sides = [(Vec3::Z, Vec3::Y), (-Vec3::Z, Vec3::Y), (Vec3::X, Vec3::Y), (-Vec3::X, Vec3::Y), (Vec3::Y, -Vec3::Z)];
    let cameras = sides.iter().filter_map(|&(side, up)| {
        // Far enough that the bounds' face towards the camera fills the (square) view with a
        // 5% margin.
        let across = (half * (Vec3::ONE - side.abs())).max_element();
        let distance = (half * side.abs()).max_element() + 1.05 * across / (0.5 * yfov).tan();
        Camera::look_at("default", centre + side * distance, centre, up, yfov)
    });
    let score = |camera: &Camera| {
        let n = 32;
        (0..n * n)
            .filter(|i| {
                let ndc = glam::Vec2::new(((i % n) as f32 + 0.5) / n as f32, ((i / n) as f32 + 0.5) / n as f32);
                let ray = geometry::Ray::new(camera.eye, camera.direction(ndc, 1.0), f32::INFINITY);
                bvh.closest_hit(&ray).is_some_and(|hit| {
                    scene.geometric_normal(hit.triangle).dot(-ray.direction) > 0.0
                        || scene.material(hit.triangle).double_sided
                })
            })
            .count()
    };
    // The first side with the most front faces (a strict improvement is needed to move on).
    cameras.map(|c| (score(&c), c)).reduce(|best, next| if next.0 > best.0 { next } else { best }).map(|(_, c)| c)
}

impl Shots {
    pub fn parse(text: &str) -> Result<Shots, ShotsError> {
        Ok(serde_json::from_str(text)?)
    }

    /// `n` frames of the camera swinging from −12° to +12° around the vertical axis through
    /// the scene's centre (small enough to stay inside the open side of a Cornell box).
    pub fn orbit_camera(scene: &geometry::Scene, start: &Camera, n: usize) -> Shots {
        let centre = scene.bounds().center();
        let offset = start.eye - centre;
        let frames = (0..n)
            .map(|i| {
                let t = if n > 1 { i as f32 / (n - 1) as f32 } else { 0.5 };
                let yaw = (-12.0 + 24.0 * t).to_radians();
                let eye = centre + glam::Quat::from_rotation_y(yaw) * offset;
                let target = eye + glam::Quat::from_rotation_y(yaw) * start.forward;
                Shot {
                    camera: Some(CameraSpec {
                        eye: eye.to_array(),
                        target: target.to_array(),
                        up: start.up.to_array(),
                        fov_deg: Some(start.yfov.to_degrees()),
                    }),
                    ..Default::default()
                }
            })
            .collect();
        Shots { frames }
    }

    /// `n` frames of a point light circling (radius 27% of the scene's width) at 73% of the
    /// scene's height around its vertical axis: the scene's first punctual light, or a
    /// [`BULB`] added with the power of the scene's area lights ([`bulb_intensity`]).
    pub fn orbit_light(scene: &geometry::Scene, n: usize) -> Shots {
        let b = scene.bounds();
        let centre = b.center();
        let size = b.diagonal();
        let radius = 0.27 * size.x.min(size.z);
        let height = b.min.y + 0.73 * size.y;
        let existing = scene.lights().iter().position(|l| l.position().is_some());
        let frames = (0..n)
            .map(|i| {
                let angle = 2.0 * std::f32::consts::PI * i as f32 / n.max(1) as f32;
                let position = Vec3::new(centre.x + radius * angle.cos(), height, centre.z + radius * angle.sin());
                let spec = match existing {
                    Some(index) => {
                        LightSpec { index: Some(index), position: Some(position.to_array()), ..Default::default() }
                    }
                    None => LightSpec {
                        name: Some(BULB.into()),
                        kind: Some("point".into()),
                        position: Some(position.to_array()),
                        intensity: Some(bulb_intensity(scene).to_array()),
                        ..Default::default()
                    },
                };
                Shot { lights: vec![spec], ..Default::default() }
            })
            .collect();
        Shots { frames }
    }

    /// `n` frames of an object turning once about the vertical axis through the centre of its
    /// box (a turntable; a file's node origin may lie anywhere, often at the world's), from
    /// its current pose; `None` when the scene has no object `object` (a name or an index).
    pub fn orbit_object(scene: &geometry::Scene, object: &str, n: usize) -> Option<Shots> {
        let o = scene.find_object(object)?;
        let (pose, centre) = (scene.objects()[o].pose, scene.objects()[o].bounds.center());
        let frames = (0..n)
            .map(|i| {
                let turn = glam::Quat::from_rotation_y(2.0 * std::f32::consts::PI * i as f32 / n.max(1) as f32);
                let rotation = (turn * pose.rotation).normalize();
                // The node's origin turned about the axis through the centre.
                let translation = centre + turn * (pose.translation - centre);
                let spec = ObjectSpec {
                    index: Some(o),
                    rotation: Some(rotation.to_array()),
                    translation: Some(translation.to_array()),
                    ..Default::default()
                };
                Shot { objects: vec![spec], ..Default::default() }
            })
            .collect();
        Some(Shots { frames })
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("shots serialise")
    }
}

fn finite(v: [f32; 3]) -> Option<Vec3> {
    let v = Vec3::from(v);
    v.is_finite().then_some(v)
}

impl LightSpec {
    /// Everything about `light`: its kind, position, direction, intensity and cone.
    pub fn describe(light: &Light) -> LightSpec {
        let (kind, position, direction, cone) = match light.kind {
            LightKind::Point { position } => ("point", Some(position), None, None),
            LightKind::Spot { position, direction, cone } => ("spot", Some(position), Some(direction), Some(cone)),
            LightKind::Directional { direction } => ("directional", None, Some(direction), None),
        };
        LightSpec {
            name: Some(light.name.clone()),
            index: None,
            kind: Some(kind.into()),
            position: position.map(|p| p.to_array()),
            direction: direction.map(|d| d.to_array()),
            intensity: Some(light.intensity.to_array()),
            inner_cone_deg: cone.map(|c| c.inner_cone.to_degrees()),
            outer_cone_deg: cone.map(|c| c.outer_cone.to_degrees()),
        }
    }
}

impl Shot {
    /// A frame that sets `camera` and every one of `lights`, so that applied to the scene as
    /// loaded it reproduces this view: the first `n_scene_lights` lights (the scene's own) are
    /// named by index, the others by name and type, so they are added.
    pub fn from_view(camera: &Camera, lights: &[Light], n_scene_lights: usize) -> Shot {
        let camera = CameraSpec {
            eye: camera.eye.to_array(),
            target: (camera.eye + camera.forward).to_array(),
            up: camera.up.to_array(),
            fov_deg: Some(camera.yfov.to_degrees()),
        };
        let lights = lights
            .iter()
            .enumerate()
            .map(|(i, light)| LightSpec { index: (i < n_scene_lights).then_some(i), ..LightSpec::describe(light) })
            .collect();
        Shot { camera: Some(camera), lights, objects: Vec::new() }
    }

    /// Applies this frame's object placements to `poses` (one per object of `scene`, the
    /// current ones): the objects it names get their new poses, validated.
    pub fn apply_objects(
        &self,
        frame: usize,
        scene: &geometry::Scene,
        poses: &mut [geometry::Pose],
    ) -> Result<(), ShotsError> {
        let error = |message: String| ShotsError::Frame { frame, message };
        for spec in &self.objects {
            let o = match (&spec.name, spec.index) {
                (_, Some(i)) if i < scene.objects().len() => i,
                (_, Some(i)) => {
                    return Err(error(format!(
                        "object index {i} does not exist (the scene has {} objects)",
                        scene.objects().len()
                    )));
                }
                (Some(name), None) => scene.find_object(name).ok_or_else(|| {
                    let names: Vec<&str> = scene.objects().iter().map(|o| o.name.as_str()).collect();
                    error(format!("no object \"{name}\" (the scene's objects: {})", names.join(", ")))
                })?,
                (None, None) => return Err(error("an object needs a name or an index".into())),
            };
            let name = &scene.objects()[o].name;
            let mut pose = poses[o];
            if let Some(t) = spec.translation {
                pose.translation =
                    finite(t).ok_or_else(|| error(format!("object \"{name}\": translation is not finite")))?;
            }
            match (spec.rotation, spec.yaw_pitch_roll_deg) {
                (Some(_), Some(_)) => {
                    return Err(error(format!("object \"{name}\": give rotation or yaw_pitch_roll_deg, not both")));
                }
                (Some(q), None) => {
                    let q = glam::Quat::from_array(q);
                    if !q.is_finite() || q.length() < 1e-6 {
                        return Err(error(format!("object \"{name}\": rotation must be a finite non-zero quaternion")));
                    }
                    pose.rotation = q.normalize();
                }
                (None, Some([yaw, pitch, roll])) => {
                    if !(yaw.is_finite() && pitch.is_finite() && roll.is_finite()) {
                        return Err(error(format!("object \"{name}\": yaw_pitch_roll_deg is not finite")));
                    }
                    pose.rotation = glam::Quat::from_euler(
                        glam::EulerRot::YXZ,
                        yaw.to_radians(),
                        pitch.to_radians(),
                        roll.to_radians(),
                    );
                }
                (None, None) => {}
            }
            if let Some(scale) = spec.scale {
                pose.scale = scale;
            }
            poses[o] = geometry::Pose::new(pose.translation, pose.rotation, pose.scale)
                .map_err(|e| error(format!("object \"{name}\": {e}")))?;
        }
        Ok(())
    }

    /// Applies this frame's changes to the current camera and lights (checked as [`Lights`]
    /// check every light: an error names the frame, and nothing changes).
    pub fn apply(&self, frame: usize, camera: &mut Camera, current: &mut Lights) -> Result<(), ShotsError> {
        let error = |message: String| ShotsError::Frame { frame, message };
        let mut lights = current.to_vec();
        let mut new_camera = camera.clone();
        self.apply_to(frame, &mut new_camera, &mut lights)?;
        *current = Lights::new(lights).map_err(|e| error(e.to_string()))?;
        *camera = new_camera;
        Ok(())
    }

    fn apply_to(&self, frame: usize, camera: &mut Camera, lights: &mut Vec<Light>) -> Result<(), ShotsError> {
        let error = |message: String| ShotsError::Frame { frame, message };
        if let Some(spec) = &self.camera {
            let (Some(eye), Some(target), Some(up)) = (finite(spec.eye), finite(spec.target), finite(spec.up)) else {
                return Err(error("camera has a non-finite eye, target or up".into()));
            };
            let yfov = spec.fov_deg.map_or(camera.yfov, f32::to_radians);
            if !(yfov > 0.0 && yfov < std::f32::consts::PI) {
                return Err(error(format!("camera fov_deg must be in (0, 180), got {:?}", spec.fov_deg)));
            }
            *camera = Camera::look_at(&camera.name, eye, target, up, yfov)
                .ok_or_else(|| error("camera eye equals target, or up is parallel to the view".into()))?;
        }
        for spec in &self.lights {
            let found = match (&spec.name, spec.index) {
                (_, Some(i)) if i < lights.len() => Some(i),
                (_, Some(i)) => {
                    return Err(error(format!(
                        "light index {i} does not exist (the scene has {} lights)",
                        lights.len()
                    )));
                }
                (Some(name), None) => lights.iter().position(|l| &l.name == name),
                (None, None) => return Err(error("a light needs a name or an index".into())),
            };
            let light = match found {
                Some(i) => &mut lights[i],
                None => {
                    let name = spec.name.clone().unwrap_or_default();
                    let kind = spec
                        .kind
                        .as_deref()
                        .ok_or_else(|| error(format!("light \"{name}\" is not in the scene; give a type to add it")))?;
                    let kind = match kind {
                        "point" => LightKind::Point { position: Vec3::ZERO },
                        "spot" => LightKind::Spot {
                            position: Vec3::ZERO,
                            direction: -Vec3::Y,
                            cone: SpotCone { inner_cone: 0.3, outer_cone: 0.5 },
                        },
                        "directional" => LightKind::Directional { direction: -Vec3::Y },
                        other => {
                            return Err(error(format!("unknown light type \"{other}\" (point, spot, directional)")));
                        }
                    };
                    lights.push(Light { name, intensity: Vec3::ONE, kind });
                    lights.last_mut().unwrap()
                }
            };
            apply_light(spec, light).map_err(error)?;
        }
        Ok(())
    }
}

fn apply_light(spec: &LightSpec, light: &mut Light) -> Result<(), String> {
    let name = light.name.clone();
    if let Some(i) = spec.intensity {
        let i = finite(i)
            .filter(|i| i.min_element() >= 0.0)
            .ok_or(format!("light \"{name}\": intensity must be finite and non-negative"))?;
        light.intensity = i;
    }
    let position =
        spec.position.map(|p| finite(p).ok_or(format!("light \"{name}\": position is not finite"))).transpose()?;
    let direction = spec
        .direction
        .map(|d| {
            finite(d)
                .and_then(Vec3::try_normalize)
                .ok_or(format!("light \"{name}\": direction must be finite and non-zero"))
        })
        .transpose()?;
    if let Some(kind) = spec.kind.as_deref() {
        let (p, d) = (light.position().unwrap_or(Vec3::ZERO), current_direction(&light.kind));
        light.kind = match kind {
            "point" => LightKind::Point { position: p },
            "spot" => {
                LightKind::Spot { position: p, direction: d, cone: SpotCone { inner_cone: 0.3, outer_cone: 0.5 } }
            }
            "directional" => LightKind::Directional { direction: d },
            other => return Err(format!("unknown light type \"{other}\" (point, spot, directional)")),
        };
    }
    match &mut light.kind {
        LightKind::Point { position: p } => {
            if let Some(q) = position {
                *p = q;
            }
        }
        LightKind::Spot { position: p, direction: d, cone } => {
            if let Some(q) = position {
                *p = q;
            }
            if let Some(e) = direction {
                *d = e;
            }
            if let Some(inner) = spec.inner_cone_deg {
                cone.inner_cone = inner.to_radians();
            }
            if let Some(outer) = spec.outer_cone_deg {
                cone.outer_cone = outer.to_radians();
            }
            if !(cone.inner_cone.is_finite()
                && cone.outer_cone.is_finite()
                && 0.0 <= cone.inner_cone
                && cone.inner_cone <= cone.outer_cone
                && cone.outer_cone <= std::f32::consts::PI)
            {
                return Err(format!("light \"{name}\": cone angles must satisfy 0 ≤ inner ≤ outer ≤ 180°"));
            }
        }
        LightKind::Directional { direction: d } => {
            if let Some(e) = direction {
                *d = e;
            }
        }
    }
    Ok(())
}

fn current_direction(kind: &LightKind) -> Vec3 {
    match *kind {
        LightKind::Spot { direction, .. } | LightKind::Directional { direction } => direction,
        LightKind::Point { .. } => -Vec3::Y,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        Camera::look_at("c", Vec3::new(0.0, 0.0, -1.0), Vec3::ZERO, Vec3::Y, 0.7).unwrap()
    }

    #[test]
    fn frames_change_camera_and_lights() {
        let shots = Shots::parse(
            r#"{ "frames": [
                { "camera": { "eye": [1, 2, 3], "target": [0, 0, 0] } },
                { "lights": [ { "name": "bulb", "type": "point", "position": [0.1, 0.2, 0.3], "intensity": [1, 1, 1] } ] },
                { "lights": [ { "name": "bulb", "position": [0.5, 0.2, 0.3] } ] }
            ] }"#,
        )
        .unwrap();
        let (mut cam, mut lights) = (camera(), Lights::none());
        shots.frames[0].apply(0, &mut cam, &mut lights).unwrap();
        assert_eq!(cam.eye, Vec3::new(1.0, 2.0, 3.0));
        assert_eq!(cam.yfov, 0.7);
        shots.frames[1].apply(1, &mut cam, &mut lights).unwrap();
        shots.frames[2].apply(2, &mut cam, &mut lights).unwrap();
        assert_eq!(lights.len(), 1);
        assert_eq!(lights[0].position(), Some(Vec3::new(0.5, 0.2, 0.3)));
        // Round trip through JSON.
        assert_eq!(Shots::parse(&shots.to_json()).unwrap(), shots);
    }

    #[test]
    fn objects_are_placed_by_name_or_index_and_checked() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let shots = Shots::parse(
            r#"{ "frames": [
                { "objects": [ { "name": "front sphere", "translation": [0.2, 0.1, 0.2], "yaw_pitch_roll_deg": [90, 0, 0] } ] },
                { "objects": [ { "index": 1, "rotation": [0, 0, 0, 2], "scale": 0.5 } ] }
            ] }"#,
        )
        .unwrap();
        let mut poses = scene.poses();
        shots.frames[0].apply_objects(0, &scene, &mut poses).unwrap();
        let front = scene.find_object("front sphere").unwrap();
        assert_eq!(poses[front].translation, Vec3::new(0.2, 0.1, 0.2));
        // Yaw 90° about +Y takes +Z to +X.
        assert!((poses[front].rotation * Vec3::Z - Vec3::X).length() < 1e-6);
        shots.frames[1].apply_objects(1, &scene, &mut poses).unwrap();
        assert_eq!((poses[1].rotation, poses[1].scale), (glam::Quat::IDENTITY, 0.5));
        assert_eq!(Shots::parse(&shots.to_json()).unwrap(), shots);

        let bad = |json: &str| {
            let shot: Shot = serde_json::from_str(json).unwrap();
            shot.apply_objects(3, &scene, &mut scene.poses()).unwrap_err().to_string()
        };
        assert!(
            bad(r#"{ "objects": [ { "name": "chair" } ] }"#)
                .contains("no object \"chair\" (the scene's objects: box, light")
        );
        assert!(bad(r#"{ "objects": [ { "index": 9 } ] }"#).contains("object index 9 does not exist"));
        assert!(bad(r#"{ "objects": [ { "index": 0, "scale": 0 } ] }"#).starts_with("frame 3: object \"box\""));
        assert!(
            bad(r#"{ "objects": [ { "index": 0, "rotation": [0, 0, 0, 1], "yaw_pitch_roll_deg": [1, 2, 3] } ] }"#)
                .contains("not both")
        );
        // A turntable: whole turns about +Y, the first frame at the current pose.
        let turntable = Shots::orbit_object(&scene, "front sphere", 4).unwrap();
        let mut poses = scene.poses();
        turntable.frames[1].apply_objects(1, &scene, &mut poses).unwrap();
        assert!((poses[front].rotation * Vec3::X - -Vec3::Z).length() < 1e-6);
        assert!(Shots::orbit_object(&scene, "chair", 4).is_none());
        // It turns in place, also when its node's origin lies far from it (here the world's
        // origin, as many exporters write it): its box keeps its centre.
        let mut parts = scene.to_parts();
        let offset = scene.objects()[front].pose.translation;
        let vertices = scene.objects()[front].vertices.clone();
        parts.positions[vertices.start as usize..vertices.end as usize].iter_mut().for_each(|p| *p += offset);
        parts.objects[front].pose.translation -= offset;
        let (far, _) = geometry::Scene::from_parts(parts, geometry::NonFinitePolicy::Reject).unwrap();
        let mut poses = far.poses();
        Shots::orbit_object(&far, "front sphere", 4).unwrap().frames[1].apply_objects(1, &far, &mut poses).unwrap();
        let mut turned = far.clone();
        turned.set_pose(front, poses[front]).unwrap();
        let (before, after) = (far.objects()[front].bounds.center(), turned.objects()[front].bounds.center());
        assert!((before - after).length() < 1e-4 * far.bounds().extent(), "{before} → {after}");
    }

    #[test]
    fn a_view_written_as_a_shot_reproduces_itself() {
        let scene_lights = vec![Light {
            name: "key".into(),
            intensity: Vec3::new(1.0, 2.0, 3.0),
            kind: LightKind::Point { position: Vec3::new(0.1, 0.9, 0.2) },
        }];
        let mut lights = scene_lights.clone();
        lights[0].kind = LightKind::Spot {
            position: Vec3::new(0.3, 0.8, 0.1),
            direction: Vec3::new(0.0, -0.6, 0.8),
            cone: SpotCone { inner_cone: 0.2, outer_cone: 0.6 },
        };
        lights.push(Light {
            name: "sun".into(),
            intensity: Vec3::splat(5.0),
            kind: LightKind::Directional { direction: Vec3::new(0.6, -0.8, 0.0) },
        });
        let view = Camera::look_at("c", Vec3::new(0.2, 0.5, -2.0), Vec3::new(0.1, 0.4, 0.0), Vec3::Y, 0.9).unwrap();
        let lights = Lights::new(lights).unwrap();
        let shot = Shot::from_view(&view, &lights, scene_lights.len());
        let json = Shots { frames: vec![shot] }.to_json();
        let (mut cam, mut got) = (camera(), Lights::new(scene_lights).unwrap());
        Shots::parse(&json).unwrap().frames[0].apply(0, &mut cam, &mut got).unwrap();
        assert!(
            (cam.eye - view.eye).length() < 1e-6
                && (cam.forward - view.forward).length() < 1e-6
                && (cam.up - view.up).length() < 1e-6
        );
        assert!((cam.yfov - view.yfov).abs() < 1e-6);
        assert_eq!(got.len(), 2);
        for (a, b) in got.iter().zip(&lights) {
            assert_eq!(a.name, b.name);
            assert_eq!(a.intensity, b.intensity);
            match (a.kind, b.kind) {
                (
                    LightKind::Spot { position: p, direction: d, cone: c },
                    LightKind::Spot { position: q, direction: e, cone: f },
                ) => {
                    assert!((p - q).length() < 1e-6 && (d - e).length() < 1e-6);
                    assert!((c.inner_cone - f.inner_cone).abs() < 1e-6 && (c.outer_cone - f.outer_cone).abs() < 1e-6);
                }
                (LightKind::Directional { direction: d }, LightKind::Directional { direction: e }) => {
                    assert!((d - e).length() < 1e-6)
                }
                (x, y) => panic!("{x:?} ≠ {y:?}"),
            }
        }
    }

    #[test]
    fn bad_shots_are_clear_errors() {
        assert!(Shots::parse("{ nope").unwrap_err().to_string().contains("not a valid shots file"));
        assert!(Shots::parse(r#"{ "frames": [ { "camra": {} } ] }"#).unwrap_err().to_string().contains("camra"));
        let bad = |json: &str| {
            let shots = Shots::parse(json).unwrap();
            shots.frames[0].apply(0, &mut camera(), &mut Lights::none()).unwrap_err().to_string()
        };
        assert!(bad(r#"{ "frames": [ { "camera": { "eye": [0,0,0], "target": [0,0,0] } } ] }"#).contains("frame 0"));
        assert!(bad(r#"{ "frames": [ { "lights": [ { "name": "x" } ] } ] }"#).contains("give a type"));
        assert!(bad(r#"{ "frames": [ { "lights": [ { "index": 3 } ] } ] }"#).contains("index 3"));
        assert!(bad(r#"{ "frames": [ { "lights": [ { "name": "s", "type": "spot", "inner_cone_deg": 50, "outer_cone_deg": 20 } ] } ] }"#).contains("cone"));
        assert!(
            bad(r#"{ "frames": [ { "lights": [ { "name": "p", "type": "point", "intensity": [-1, 0, 0] } ] } ] }"#)
                .contains("intensity")
        );
    }
}
