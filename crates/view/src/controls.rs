//! Input → camera and lights: pure functions of the user's gestures, no window involved, so
//! every mapping is unit-tested.
//!
//! Camera: an orbit around a target point (yaw and pitch about the world's +Y, a distance),
//! turned by dragging with the left button (the scene follows the mouse), panned with the
//! right button (the point under the cursor stays under it), zoomed with the wheel, flown
//! with W/A/S/D (forward, left, back, right) and Q/E (down, up). Lights: Tab or 1–9 select
//! one; the arrow keys move it over the floor plan as seen from the camera (left/right,
//! away/towards), PageUp/PageDown move it up/down, a middle-button (or Ctrl + left) drag
//! moves it in the image plane, and I/K/J/L tilt and turn spot and directional lights.
//! Objects: a left click selects the object under the cursor (a click on nothing, Tab or a
//! number key goes back to the lights); the same keys and drag then move it over the floor
//! plan and up/down, and J/L turn it about its vertical axis.
//! Held keys move at a speed (scene extents per second), so motion does not depend on the
//! keyboard's repeat rate.

use geometry::{Camera, Light, LightKind, Pose};
use glam::{Quat, Vec3};
use std::collections::BTreeSet;

/// The keys the viewer reacts to (the window maps its own key codes onto these).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Key {
    W,
    A,
    S,
    D,
    Q,
    E,
    Up,
    Down,
    Left,
    Right,
    PageUp,
    PageDown,
    I,
    J,
    K,
    L,
    Shift,
}

/// What is on screen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ViewMode {
    /// Direct + indirect light: the renderer's image.
    #[default]
    Full,
    DirectOnly,
    IndirectOnly,
    /// The full image with the visible cache points as dots (the paper's fig. 5).
    CachePoints,
    /// False colour of the Ward weight summed at each pixel.
    WardWeights,
}

impl ViewMode {
    pub const ALL: [ViewMode; 5] =
        [ViewMode::Full, ViewMode::DirectOnly, ViewMode::IndirectOnly, ViewMode::CachePoints, ViewMode::WardWeights];

    pub fn next(self) -> ViewMode {
        let i = ViewMode::ALL.iter().position(|&v| v == self).expect("listed");
        ViewMode::ALL[(i + 1) % ViewMode::ALL.len()]
    }

    pub fn label(self) -> &'static str {
        match self {
            ViewMode::Full => "full",
            ViewMode::DirectOnly => "direct only",
            ViewMode::IndirectOnly => "indirect only",
            ViewMode::CachePoints => "cache points",
            ViewMode::WardWeights => "Ward weights",
        }
    }
}

/// Radians of orbit per pixel of drag.
pub const ORBIT_PER_PIXEL: f32 = 0.006;
/// Fly speed, scene extents per second (×4 with Shift held).
pub const FLY_SPEED: f32 = 0.4;
/// Light speed, scene extents per second (×4 with Shift held).
pub const LIGHT_SPEED: f32 = 0.3;
/// Spot/directional rotation speed, radians per second.
pub const TURN_SPEED: f32 = 1.2;
/// Zoom factor per wheel step.
pub const ZOOM_PER_STEP: f32 = 0.9;
const MAX_PITCH: f32 = 1.55;

/// The camera as an orbit: the eye at `distance` from `target`, looking at it from the
/// direction given by `yaw` (about +Y, 0 = looking along +Z) and `pitch` (positive = looking up).
#[derive(Clone, Debug, PartialEq)]
pub struct Orbit {
    pub target: Vec3,
    pub distance: f32,
    pub yaw: f32,
    pub pitch: f32,
    /// Vertical field of view, radians.
    pub yfov: f32,
}

impl Orbit {
    /// The orbit that reproduces `camera`, turning about a target at `distance` in front of it.
    pub fn from_camera(camera: &Camera, distance: f32) -> Orbit {
        let f = camera.forward;
        Orbit {
            target: camera.eye + f * distance,
            distance,
            yaw: f.x.atan2(f.z),
            pitch: f.y.clamp(-1.0, 1.0).asin().clamp(-MAX_PITCH, MAX_PITCH),
            yfov: camera.yfov,
        }
    }

    /// Unit viewing direction.
    pub fn forward(&self) -> Vec3 {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        Vec3::new(sy * cp, sp, cy * cp)
    }

    pub fn eye(&self) -> Vec3 {
        self.target - self.forward() * self.distance
    }

    pub fn camera(&self) -> Camera {
        Camera::look_at("view", self.eye(), self.target, Vec3::Y, self.yfov).expect("distance > 0 and |pitch| < 90°")
    }
}

/// The user's camera and lights, and which light the keys move.
#[derive(Clone, Debug)]
pub struct Controls {
    pub orbit: Orbit,
    pub lights: Vec<Light>,
    /// Index into `lights` of the light the keys and the middle button move.
    pub selected: Option<usize>,
    /// The scene's objects' poses.
    pub poses: Vec<Pose>,
    /// The object the keys and the middle button move instead of the light, if one is
    /// selected.
    pub object: Option<usize>,
    /// The scene's extent (diagonal of its bounds), m: the unit of all speeds.
    pub extent: f32,
    held: BTreeSet<Key>,
    home: Orbit,
}

impl Controls {
    /// Controls starting at `camera`, orbiting about the point in front of it nearest to
    /// `centre` (the scene's centre).
    pub fn new(camera: &Camera, lights: Vec<Light>, poses: Vec<Pose>, centre: Vec3, extent: f32) -> Controls {
        let extent = if extent.is_finite() && extent > 0.0 { extent } else { 1.0 };
        let distance = (centre - camera.eye).dot(camera.forward).max(0.05 * extent);
        let orbit = Orbit::from_camera(camera, distance);
        let selected = (!lights.is_empty()).then_some(0);
        Controls { home: orbit.clone(), orbit, lights, selected, poses, object: None, extent, held: BTreeSet::new() }
    }

    /// Selects object `object` (a click on it), or goes back to the lights (`None`).
    pub fn select_object(&mut self, object: Option<usize>) {
        self.object = object.filter(|&o| o < self.poses.len());
    }

    /// Moves the selected object by `delta` m.
    fn translate_object(&mut self, delta: Vec3) {
        if let Some(pose) = self.object.and_then(|o| self.poses.get_mut(o)) {
            pose.translation += delta;
        }
    }

    /// Turns the selected object about the world's +Y through its origin, radians.
    fn turn_object(&mut self, turn: f32) {
        if let Some(pose) = self.object.and_then(|o| self.poses.get_mut(o)) {
            pose.rotation = (Quat::from_rotation_y(turn) * pose.rotation).normalize();
        }
    }

    pub fn camera(&self) -> Camera {
        self.orbit.camera()
    }

    /// Back to the starting camera.
    pub fn reset_camera(&mut self) {
        self.orbit = self.home.clone();
    }

    /// Left-button drag by (dx, dy) pixels (x right, y down): the scene turns with the mouse
    /// like a grabbed globe, so the eye swings the other way around the target (drag right →
    /// the eye goes left; drag down → the eye rises).
    pub fn orbit(&mut self, dx: f32, dy: f32) {
        self.orbit.yaw -= dx * ORBIT_PER_PIXEL;
        self.orbit.pitch = (self.orbit.pitch - dy * ORBIT_PER_PIXEL).clamp(-MAX_PITCH, MAX_PITCH);
    }

    /// Right-button drag by (dx, dy) pixels in a window `height` pixels high: the point at
    /// the target's depth under the cursor stays under it.
    pub fn pan(&mut self, dx: f32, dy: f32, height: f32) {
        let camera = self.camera();
        let metres_per_pixel = 2.0 * (0.5 * self.orbit.yfov).tan() * self.orbit.distance / height.max(1.0);
        self.orbit.target += (-camera.right() * dx + camera.up * dy) * metres_per_pixel;
    }

    /// Wheel by `steps` (positive = towards the scene): the distance to the target shrinks
    /// by [`ZOOM_PER_STEP`] per step, within [10⁻³, 10] scene extents.
    pub fn zoom(&mut self, steps: f32) {
        let d = self.orbit.distance * ZOOM_PER_STEP.powf(steps);
        self.orbit.distance = d.clamp(1e-3 * self.extent, 10.0 * self.extent);
    }

    /// Selects the next light (Tab), wrapping around.
    pub fn select_next_light(&mut self) {
        self.object = None;
        if !self.lights.is_empty() {
            self.selected = Some(self.selected.map_or(0, |i| (i + 1) % self.lights.len()));
        }
    }

    /// Selects light `index` (0-based) if it exists (the number keys: key 1 → index 0).
    pub fn select_light(&mut self, index: usize) -> bool {
        let exists = index < self.lights.len();
        if exists {
            self.selected = Some(index);
            self.object = None;
        }
        exists
    }

    pub fn selected_light(&self) -> Option<&Light> {
        self.selected.and_then(|i| self.lights.get(i))
    }

    pub fn key_down(&mut self, key: Key) {
        self.held.insert(key);
    }

    pub fn key_up(&mut self, key: Key) {
        self.held.remove(&key);
    }

    /// Forget every held key (the window lost focus).
    pub fn release_all(&mut self) {
        self.held.clear();
    }

    /// Whether a held key moves something: the window must keep calling [`Controls::update`].
    pub fn moving(&self) -> bool {
        self.held.iter().any(|k| *k != Key::Shift)
    }

    fn held(&self, key: Key) -> f32 {
        if self.held.contains(&key) { 1.0 } else { 0.0 }
    }

    /// Moves what the held keys move for `dt` seconds. Returns whether anything moved.
    pub fn update(&mut self, dt: f32) -> bool {
        if !self.moving() || dt.is_nan() || dt <= 0.0 {
            return false;
        }
        let dt = dt.min(0.25);
        let boost = if self.held.contains(&Key::Shift) { 4.0 } else { 1.0 };
        let camera = self.camera();
        let fly = camera.forward * (self.held(Key::W) - self.held(Key::S))
            + camera.right() * (self.held(Key::D) - self.held(Key::A))
            + Vec3::Y * (self.held(Key::E) - self.held(Key::Q));
        self.orbit.target += fly * (FLY_SPEED * boost * self.extent * dt);

        let (across, away, up) = (
            self.held(Key::Right) - self.held(Key::Left),
            self.held(Key::Up) - self.held(Key::Down),
            self.held(Key::PageUp) - self.held(Key::PageDown),
        );
        let (tilt, turn) = (self.held(Key::I) - self.held(Key::K), self.held(Key::J) - self.held(Key::L));
        let (horizontal_right, horizontal_forward) = floor_axes(&camera);
        let step = (horizontal_right * across + horizontal_forward * away + Vec3::Y * up)
            * (LIGHT_SPEED * boost * self.extent * dt);
        if self.object.is_some() {
            if step != Vec3::ZERO {
                self.translate_object(step);
            }
            if turn != 0.0 {
                self.turn_object(turn * TURN_SPEED * dt);
            }
            return true;
        }
        if step != Vec3::ZERO {
            self.translate_light(step);
        }
        if tilt != 0.0 || turn != 0.0 {
            self.rotate_light(tilt * TURN_SPEED * dt, turn * TURN_SPEED * dt);
        }
        true
    }

    /// Middle-button (or Ctrl + left) drag by (dx, dy) pixels in a window `height` pixels
    /// high: a point or spot light moves in the image plane at its depth, following the
    /// mouse; a directional light turns (as [`Controls::rotate_light`], 1 rad per 170 px).
    /// With an object selected, it moves over the floor plan instead: right/left across the
    /// view, up/down away from and towards the camera, at its depth.
    pub fn drag_light(&mut self, dx: f32, dy: f32, height: f32) {
        let camera = self.camera();
        if let Some(pose) = self.object.and_then(|o| self.poses.get(o)) {
            let depth = (pose.translation - camera.eye).dot(camera.forward).max(1e-3 * self.extent);
            let metres_per_pixel = 2.0 * (0.5 * camera.yfov).tan() * depth / height.max(1.0);
            let (right, forward) = floor_axes(&camera);
            self.translate_object((right * dx - forward * dy) * metres_per_pixel);
            return;
        }
        let Some(light) = self.selected_light() else { return };
        match light.position() {
            Some(p) => {
                let depth = (p - camera.eye).dot(camera.forward).max(1e-3 * self.extent);
                let metres_per_pixel = 2.0 * (0.5 * camera.yfov).tan() * depth / height.max(1.0);
                self.translate_light((camera.right() * dx - camera.up * dy) * metres_per_pixel);
            }
            None => self.rotate_light(-dy * ORBIT_PER_PIXEL, -dx * ORBIT_PER_PIXEL),
        }
    }

    /// Moves the selected light by `delta` m (lights without a position do not move).
    pub fn translate_light(&mut self, delta: Vec3) {
        let Some(light) = self.selected.and_then(|i| self.lights.get_mut(i)) else { return };
        match &mut light.kind {
            LightKind::Point { position } | LightKind::Spot { position, .. } => *position += delta,
            LightKind::Directional { .. } => {}
        }
    }

    /// Tilts (about the horizontal axis across the light's direction; positive raises the
    /// beam) and turns (about +Y) the selected spot or directional light, radians.
    pub fn rotate_light(&mut self, tilt: f32, turn: f32) {
        let Some(light) = self.selected.and_then(|i| self.lights.get_mut(i)) else { return };
        let direction = match &mut light.kind {
            LightKind::Spot { direction, .. } | LightKind::Directional { direction } => direction,
            LightKind::Point { .. } => return,
        };
        let d = *direction;
        let across = d.cross(Vec3::Y).try_normalize().unwrap_or(Vec3::X);
        // Keep the beam off the poles so the "across" axis stays defined.
        let pitch = d.y.clamp(-1.0, 1.0).asin();
        let tilt = (pitch + tilt).clamp(-MAX_PITCH, MAX_PITCH) - pitch;
        let rotated = Quat::from_rotation_y(turn) * (Quat::from_axis_angle(across, tilt) * d);
        *direction = rotated.normalize();
    }
}

/// What a click picks: the scene as the viewer's objects place it, with its own BVH (the
/// render thread owns the renderer's), kept at the controls' poses.
pub struct Picker {
    scene: geometry::Scene,
    bvh: geometry::Bvh,
}

impl Picker {
    pub fn new(scene: geometry::Scene) -> Picker {
        let bvh = geometry::Bvh::build(&scene);
        Picker { scene, bvh }
    }

    /// Follows `poses` (one per object).
    pub fn follow(&mut self, poses: &[Pose]) {
        for (o, &pose) in poses.iter().enumerate() {
            if self.scene.objects().get(o).is_some_and(|ob| ob.pose != pose) && self.scene.set_pose(o, pose).is_ok() {
                self.bvh.set_pose(&self.scene, o);
            }
        }
    }

    /// The object seen through `ndc` ((0, 0) top left, (1, 1) bottom right of the picture)
    /// of `camera` with the picture's `aspect`, if any.
    pub fn pick(&self, camera: &Camera, ndc: glam::Vec2, aspect: f32) -> Option<usize> {
        let ray = geometry::Ray::new(camera.eye, camera.direction(ndc, aspect), f32::INFINITY);
        self.bvh.closest_hit(&ray).map(|hit| self.scene.object_of(hit.triangle))
    }

    /// The objects of `poses` away from the scene's rest poses, with their poses.
    pub fn moved(&self, poses: &[Pose]) -> Vec<(usize, Pose)> {
        let rest = self.scene.objects().iter().map(|o| o.rest);
        poses.iter().zip(rest).enumerate().filter(|(_, (p, r))| *p != r).map(|(o, (p, _))| (o, *p)).collect()
    }

    pub fn object_name(&self, object: usize) -> &str {
        self.scene.objects().get(object).map_or("", |o| o.name.as_str())
    }
}

/// Where window pixel (x, y) falls in a `sw`×`sh` picture shown by [`crate::window::blit`]
/// in a `dw`×`dh` window: its picture coordinates in [0, 1]², or `None` in the margins.
pub fn window_to_picture(x: f64, y: f64, sw: usize, sh: usize, dw: usize, dh: usize) -> Option<glam::Vec2> {
    if sw == 0 || sh == 0 || dw == 0 || dh == 0 {
        return None;
    }
    let scale = (dw as f64 / sw as f64).min(dh as f64 / sh as f64);
    let (w, h) =
        (((sw as f64 * scale).round()).clamp(1.0, dw as f64), ((sh as f64 * scale).round()).clamp(1.0, dh as f64));
    let (x0, y0) = (((dw as f64 - w) / 2.0).floor(), ((dh as f64 - h) / 2.0).floor());
    let (u, v) = ((x - x0) / w, (y - y0) / h);
    ((0.0..1.0).contains(&u) && (0.0..1.0).contains(&v)).then(|| glam::Vec2::new(u as f32, v as f32))
}

/// The camera's right and forward directions projected onto the floor (y = const), unit.
fn floor_axes(camera: &Camera) -> (Vec3, Vec3) {
    let right = Vec3::new(camera.right().x, 0.0, camera.right().z).try_normalize().unwrap_or(Vec3::X);
    (right, Vec3::Y.cross(right))
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::SpotCone;

    fn controls() -> Controls {
        let camera = Camera::look_at("c", Vec3::new(0.0, 0.5, -2.0), Vec3::new(0.0, 0.5, 0.0), Vec3::Y, 0.7).unwrap();
        let lights = vec![
            Light {
                name: "bulb".into(),
                intensity: Vec3::ONE,
                kind: LightKind::Point { position: Vec3::new(0.0, 0.9, 0.0) },
            },
            Light {
                name: "spot".into(),
                intensity: Vec3::ONE,
                kind: LightKind::Spot {
                    position: Vec3::new(0.2, 0.9, 0.0),
                    direction: -Vec3::Y,
                    cone: SpotCone { inner_cone: 0.3, outer_cone: 0.5 },
                },
            },
            Light {
                name: "sun".into(),
                intensity: Vec3::ONE,
                kind: LightKind::Directional { direction: Vec3::new(0.0, -0.8, 0.6) },
            },
        ];
        Controls::new(&camera, lights, vec![Pose::IDENTITY; 2], Vec3::new(0.0, 0.5, 0.0), 2.0)
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).length() < 1e-5
    }

    #[test]
    fn the_orbit_reproduces_the_starting_camera() {
        let c = controls();
        let camera = c.camera();
        assert!(close(camera.eye, Vec3::new(0.0, 0.5, -2.0)), "{}", camera.eye);
        assert!(close(camera.forward, Vec3::Z));
        assert!((c.orbit.distance - 2.0).abs() < 1e-6);
    }

    #[test]
    fn dragging_right_turns_the_scene_right_about_the_target() {
        let mut c = controls();
        let before = c.camera();
        c.orbit(50.0, 0.0);
        let after = c.camera();
        // Same distance to the target, which stays put and stays in the centre of the view.
        assert!(((after.eye - c.orbit.target).length() - 2.0).abs() < 1e-5);
        assert!(close(after.eye + after.forward * 2.0, before.eye + before.forward * 2.0));
        // The eye swings to the camera's left, so the scene appears to move right.
        assert!((after.eye - before.eye).dot(before.right()) < -0.1);
        // Dragging down raises the eye above the target, and the pitch stops short of the pole.
        c.orbit(0.0, 100.0);
        assert!(c.camera().eye.y > after.eye.y);
        c.orbit(0.0, 1e6);
        assert!(c.orbit.pitch <= MAX_PITCH && c.camera().forward.is_finite());
    }

    #[test]
    fn panning_keeps_the_grabbed_point_under_the_cursor() {
        let mut c = controls();
        let before = c.camera();
        let height = 512.0;
        c.pan(100.0, 0.0, height);
        let after = c.camera();
        // The target point (at depth 2) was at the image centre; it must now be 100 px right.
        let old_target = before.eye + before.forward * 2.0;
        let ndc = after.project(old_target, 1.0).unwrap();
        assert!((ndc.x * height - (0.5 * height + 100.0)).abs() < 0.05, "{ndc}");
        assert!((ndc.y - 0.5).abs() < 1e-5);
        assert!(close(after.forward, before.forward));
    }

    #[test]
    fn zoom_approaches_the_target_within_limits() {
        let mut c = controls();
        c.zoom(1.0);
        assert!((c.orbit.distance - 2.0 * ZOOM_PER_STEP).abs() < 1e-6);
        c.zoom(-1.0);
        assert!((c.orbit.distance - 2.0).abs() < 1e-5);
        c.zoom(1e4);
        assert!((c.orbit.distance - 2e-3).abs() < 1e-6);
        c.zoom(-1e4);
        assert!((c.orbit.distance - 20.0).abs() < 1e-4);
        assert!(c.camera().eye.is_finite());
    }

    #[test]
    fn held_keys_fly_at_a_speed_and_stop_when_released() {
        let mut c = controls();
        let before = c.camera();
        c.key_down(Key::W);
        assert!(c.moving());
        assert!(c.update(0.2));
        let after = c.camera();
        assert!(close(after.eye - before.eye, Vec3::Z * (FLY_SPEED * 2.0 * 0.2)), "{}", after.eye - before.eye);
        c.key_up(Key::W);
        c.key_down(Key::A);
        c.key_down(Key::Shift);
        c.update(0.25);
        assert!(close(c.camera().eye - after.eye, -after.right() * (4.0 * FLY_SPEED * 2.0 * 0.25)));
        c.release_all();
        assert!(!c.moving() && !c.update(1.0));
    }

    #[test]
    fn a_selected_object_moves_instead_of_the_light() {
        let mut c = controls();
        let light_before = c.lights.clone();
        c.select_object(Some(1));
        assert_eq!(c.object, Some(1));
        c.key_down(Key::Right);
        c.update(0.1);
        c.key_up(Key::Right);
        let moved = c.poses[1].translation;
        assert!(moved.length() > 0.0 && moved.y == 0.0, "{moved}");
        assert_eq!(c.lights, light_before, "the light stays");
        assert_eq!(c.poses[0], Pose::IDENTITY);
        // J turns it about +Y; a drag moves it over the floor.
        c.key_down(Key::J);
        c.update(0.1);
        c.key_up(Key::J);
        assert!((c.poses[1].rotation * Vec3::Y - Vec3::Y).length() < 1e-6);
        assert!(c.poses[1].rotation != glam::Quat::IDENTITY);
        let before = c.poses[1].translation;
        c.drag_light(0.0, -20.0, 400.0);
        let step = c.poses[1].translation - before;
        assert!(step.y == 0.0 && step.dot(floor_axes(&c.camera()).1) > 0.0, "{step}");
        // Tab goes back to the lights; an object that does not exist is not selected.
        c.select_next_light();
        assert_eq!(c.object, None);
        c.select_object(Some(9));
        assert_eq!(c.object, None);
    }

    #[test]
    fn a_click_picks_the_object_under_it() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let camera = scene.cameras[0].clone();
        let mut picker = Picker::new(scene.clone());
        let front = scene.find_object("front sphere").unwrap();
        // The front sphere's centre, projected.
        let centre = scene.objects()[front].pose.translation;
        let ndc = camera.project(centre, 1.0).unwrap();
        assert_eq!(picker.pick(&camera, ndc, 1.0), Some(front));
        assert_eq!(picker.object_name(front), "front sphere");
        // Moved away, the box's floor or wall is there instead; it follows the poses.
        let mut poses = scene.poses();
        poses[front].translation += Vec3::new(0.0, 0.3, 0.0);
        picker.follow(&poses);
        assert_ne!(picker.pick(&camera, ndc, 1.0), Some(front));
        // Window to picture: a 512² picture in an 800×600 window sits 600 px wide, centred.
        let uv = window_to_picture(400.0, 300.0, 512, 512, 800, 600).unwrap();
        assert!((uv - glam::Vec2::splat(0.5)).length() < 1e-3, "{uv}");
        assert_eq!(window_to_picture(50.0, 300.0, 512, 512, 800, 600), None);
    }

    #[test]
    fn lights_are_selected_by_tab_and_number_keys() {
        let mut c = controls();
        assert_eq!(c.selected, Some(0));
        c.select_next_light();
        c.select_next_light();
        assert_eq!(c.selected_light().unwrap().name, "sun");
        c.select_next_light();
        assert_eq!(c.selected, Some(0));
        assert!(c.select_light(1));
        assert!(!c.select_light(7));
        assert_eq!(c.selected, Some(1));
        let mut none = Controls::new(&c.camera(), Vec::new(), Vec::new(), Vec3::ZERO, 1.0);
        none.select_next_light();
        none.key_down(Key::Left);
        none.update(0.1);
        none.drag_light(10.0, 10.0, 100.0);
        assert_eq!(none.selected, None);
    }

    #[test]
    fn arrow_keys_move_the_light_over_the_floor_as_seen_from_the_camera() {
        let mut c = controls();
        let p0 = c.lights[0].position().unwrap();
        c.key_down(Key::Left);
        c.update(0.2);
        c.key_up(Key::Left);
        // The camera looks along +Z with +Y up, so its right is −X: Left moves towards +X.
        let moved = c.lights[0].position().unwrap() - p0;
        assert!(close(moved, -c.camera().right() * (LIGHT_SPEED * 2.0 * 0.2)), "{moved}");
        let p1 = c.lights[0].position().unwrap();
        c.key_down(Key::Up);
        c.key_down(Key::PageUp);
        c.update(0.2);
        let moved = c.lights[0].position().unwrap() - p1;
        assert!((moved.z - 0.12).abs() < 1e-5 && (moved.y - 0.12).abs() < 1e-5 && moved.x.abs() < 1e-6, "{moved}");
        // The camera does not move with the light keys.
        assert!(close(c.camera().eye, Vec3::new(0.0, 0.5, -2.0)));
    }

    #[test]
    fn dragging_a_light_keeps_it_under_the_cursor() {
        let mut c = controls();
        c.select_light(1);
        let camera = c.camera();
        let p0 = c.lights[1].position().unwrap();
        let before = camera.project(p0, 1.0).unwrap();
        c.drag_light(-40.0, 25.0, 400.0);
        let after = camera.project(c.lights[1].position().unwrap(), 1.0).unwrap();
        assert!(
            ((after - before) * 400.0 - glam::Vec2::new(-40.0, 25.0)).length() < 0.05,
            "{}",
            (after - before) * 400.0
        );
        // Depth unchanged.
        assert!(((c.lights[1].position().unwrap() - p0).dot(camera.forward)).abs() < 1e-5);
    }

    #[test]
    fn spot_and_directional_lights_turn_and_stay_unit() {
        let mut c = controls();
        c.select_light(2);
        let LightKind::Directional { direction: d0 } = c.lights[2].kind else { unreachable!() };
        c.key_down(Key::J);
        c.update(0.2);
        c.key_up(Key::J);
        let LightKind::Directional { direction: d1 } = c.lights[2].kind else { unreachable!() };
        assert!((d1.length() - 1.0).abs() < 1e-5 && (d1.y - d0.y).abs() < 1e-5, "a turn keeps the elevation");
        let yaw = |d: Vec3| d.x.atan2(d.z);
        assert!((yaw(d1) - yaw(d0) - 0.24).abs() < 1e-4, "J turns by 1.2 rad/s about +Y");
        c.key_down(Key::I);
        c.update(0.2);
        c.key_up(Key::I);
        let LightKind::Directional { direction: d2 } = c.lights[2].kind else { unreachable!() };
        assert!(d2.y > d1.y, "I raises the beam");
        // Tilting without end stays short of straight up and finite.
        c.rotate_light(100.0, 0.0);
        let LightKind::Directional { direction: d3 } = c.lights[2].kind else { unreachable!() };
        assert!(d3.is_finite() && d3.y < 1.0 && d3.y > 0.99);
        // A point light does not turn; a spot straight down (a pole) turns into a defined direction.
        c.select_light(0);
        let before = c.lights[0].clone();
        c.rotate_light(0.3, 0.3);
        assert_eq!(c.lights[0], before);
        c.select_light(1);
        c.rotate_light(0.2, 0.0);
        let LightKind::Spot { direction, .. } = c.lights[1].kind else { unreachable!() };
        assert!(direction.is_finite() && (direction.length() - 1.0).abs() < 1e-5 && direction.y > -1.0);
    }

    #[test]
    fn views_cycle_through_all() {
        let mut v = ViewMode::default();
        for expected in ViewMode::ALL.iter().skip(1).chain([&ViewMode::Full]) {
            v = v.next();
            assert_eq!(v, *expected);
        }
    }
}
