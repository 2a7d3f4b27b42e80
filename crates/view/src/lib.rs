//! relume's interactive viewer (`relume view`): a window in which the camera and the lights
//! move and global illumination follows, frame by frame, as fast as the renderer makes them.
//!
//! Three parts, one per module:
//! - [`controls`]: the user's gestures → camera and lights (pure, unit-tested);
//! - [`worker`]: the render thread: renders the newest request, refines the frame while
//!   nothing moves (more area-light samples), drops refinement at once when input arrives;
//! - `window` (winit + softbuffer): events in, pictures out, the overlay ([`overlay`]) on top.
//!   [`frame`] turns the renderer's buffers into the picture of each view.
//!
//! Depends on `render` (and through it on the rest); the CLI calls [`run`].

pub mod controls;
pub mod frame;
pub mod overlay;
mod window;
pub mod worker;

use controls::Controls;
use frame::Picture;
use geometry::{Camera, Light};
use render::{Renderer, Shot, Shots};
use std::path::{Path, PathBuf};

/// How the viewer starts.
#[derive(Clone, Debug)]
pub struct ViewOptions {
    /// Shown in the title bar and the overlay.
    pub scene_name: String,
    /// Of the rendered image (the window starts at this size).
    pub width: u32,
    pub height: u32,
    /// Where saved pictures and the shots file go.
    pub out: PathBuf,
    /// Exposure multiplier; `None` uses the first frame's automatic exposure throughout.
    pub exposure: Option<f32>,
    /// Show the overlay at start.
    pub overlay: bool,
    /// Refinement at rest stops at this many area-light samples per pixel.
    pub max_spp: u32,
    /// Lights of the scene as loaded (the others were added by the viewer).
    pub n_scene_lights: usize,
}

/// Why the viewer could not run.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(
        "no display to open a window on ({0}); `relume view` needs an X11 or Wayland display — without one, `relume render` writes the frames to files"
    )]
    NoDisplay(String),
    #[error("window: {0}")]
    Window(String),
    #[error("{0}")]
    Render(String),
}

/// A connection to the display, made before any slow work so that a missing display is
/// reported at once.
pub struct Display {
    event_loop: winit::event_loop::EventLoop<window::PictureReady>,
}

/// Connects to the X11 or Wayland display named in the environment.
pub fn connect() -> Result<Display, ViewError> {
    let has = |var: &str| std::env::var_os(var).is_some_and(|v| !v.is_empty());
    if !has("DISPLAY") && !has("WAYLAND_DISPLAY") && !has("WAYLAND_SOCKET") {
        return Err(ViewError::NoDisplay("neither DISPLAY nor WAYLAND_DISPLAY is set".into()));
    }
    // winit reports a display it cannot reach as an error; a missing system library can
    // still panic inside it, which is the same problem for the user.
    let event_loop =
        std::panic::catch_unwind(|| winit::event_loop::EventLoop::<window::PictureReady>::with_user_event().build())
            .map_err(|_| ViewError::NoDisplay("the windowing system could not be initialised".into()))?
            .map_err(|e| ViewError::NoDisplay(e.to_string()))?;
    Ok(Display { event_loop })
}

/// Opens the window on `display` and runs until it is closed. The camera starts at
/// `camera`; the lights are [`initial_lights`].
pub fn run(display: Display, renderer: Renderer, camera: &Camera, options: ViewOptions) -> Result<(), ViewError> {
    let event_loop = display.event_loop;
    let proxy = event_loop.create_proxy();
    let scene = renderer.scene();
    let bounds = scene.bounds();
    let controls = Controls::new(camera, initial_lights(scene), scene.poses(), bounds.center(), bounds.extent());
    let picker = controls::Picker::new(scene.clone());
    let settings = worker::WorkerSettings { exposure: options.exposure, max_spp: options.max_spp, log: true };
    let worker = worker::Worker::spawn(renderer, settings, move || {
        let _ = proxy.send_event(window::PictureReady);
    });
    window::run(event_loop, window::App::new(worker, controls, picker, options))
}

/// The lights the viewer starts with: the scene's, plus a point light to move (the orbit
/// shots' bulb) when the scene has none with a position.
pub fn initial_lights(scene: &geometry::Scene) -> Vec<Light> {
    let mut lights = scene.lights().clone();
    if !lights.iter().any(|l| l.position().is_some()) {
        let mut camera = Camera::look_at("unused", glam::Vec3::ZERO, glam::Vec3::Z, glam::Vec3::Y, 1.0).expect("valid");
        Shots::orbit_light(scene, 1).frames[0].apply(0, &mut camera, &mut lights).expect("the orbit's bulb is valid");
    }
    lights.to_vec()
}

/// Writes `picture` as `out/view-NNN.png` (what is on screen, without the overlay) and
/// `out/view-NNN.exr` (the linear quantity behind it), NNN the first unused number.
pub fn save_picture(out: &Path, picture: &Picture) -> std::io::Result<(PathBuf, PathBuf)> {
    std::fs::create_dir_all(out)?;
    let n = (0..)
        .find(|n| !out.join(format!("view-{n:03}.png")).exists() && !out.join(format!("view-{n:03}.exr")).exists())
        .expect("a free number");
    let (png, exr) = (out.join(format!("view-{n:03}.png")), out.join(format!("view-{n:03}.exr")));
    geometry::fs::write_atomic(
        &png,
        &render::image_out::encode_png_rgb8(picture.width, picture.height, &picture.rgb8()),
    )?;
    picture.linear.save_exr(&exr)?;
    Ok((png, exr))
}

/// Name of the shots file the viewer appends views to, in its output directory.
pub const SHOTS_FILE: &str = "view-shots.json";

/// Appends the view (camera and every light) as a frame of `out/view-shots.json`, creating
/// it if needed; returns the file and the frame's number. A file that is not a shots file is
/// left alone and reported.
pub fn append_shot(
    out: &Path,
    camera: &Camera,
    lights: &[Light],
    n_scene_lights: usize,
    objects: &[(usize, geometry::Pose)],
) -> Result<(PathBuf, usize), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let path = out.join(SHOTS_FILE);
    let mut shots = match std::fs::read_to_string(&path) {
        Ok(text) => Shots::parse(&text).map_err(|e| format!("{}: {e}; not overwritten", path.display()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Shots::default(),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    let mut shot = Shot::from_view(camera, lights, n_scene_lights);
    shot.objects = objects
        .iter()
        .map(|&(o, pose)| render::ObjectSpec {
            index: Some(o),
            translation: Some(pose.translation.to_array()),
            rotation: Some(pose.rotation.to_array()),
            scale: Some(pose.scale),
            ..Default::default()
        })
        .collect();
    shots.frames.push(shot);
    geometry::fs::write_atomic(&path, shots.to_json().as_bytes()).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((path, shots.frames.len() - 1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shots_entries_append_and_a_foreign_file_is_not_overwritten() {
        let dir = std::env::temp_dir().join(format!("relume-view-shots-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let camera =
            Camera::look_at("c", glam::Vec3::new(0.0, 0.5, -2.0), glam::Vec3::new(0.0, 0.5, 0.0), glam::Vec3::Y, 0.7)
                .unwrap();
        let lights = vec![Light {
            name: "bulb".into(),
            intensity: glam::Vec3::ONE,
            kind: geometry::LightKind::Point { position: glam::Vec3::Y },
        }];
        assert_eq!(append_shot(&dir, &camera, &lights, 0, &[]).unwrap().1, 0);
        let moved = geometry::Pose::from_translation(glam::Vec3::new(0.1, 0.0, 0.2));
        let (path, frame) = append_shot(&dir, &camera, &lights, 0, &[(3, moved)]).unwrap();
        assert_eq!(frame, 1);
        let shots = Shots::parse(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(shots.frames.len(), 2);
        assert_eq!(shots.frames[1].lights[0].kind.as_deref(), Some("point"));
        assert_eq!(shots.frames[1].objects[0].index, Some(3));
        assert_eq!(shots.frames[1].objects[0].translation, Some([0.1, 0.0, 0.2]));
        std::fs::write(&path, "not json").unwrap();
        assert!(append_shot(&dir, &camera, &lights, 0, &[]).unwrap_err().contains("not overwritten"));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "not json");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_scene_without_a_movable_light_gets_the_bulb() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        assert!(scene.lights().is_empty());
        let lights = initial_lights(&scene);
        assert_eq!(lights.len(), 1);
        assert_eq!(lights[0].name, render::shots::BULB);
    }
}
