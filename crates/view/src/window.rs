//! The window: winit events → [`Controls`] → requests to the render thread; pictures from it
//! → softbuffer, with the overlay drawn on top.

use crate::controls::{Controls, Key, Picker, ViewMode, window_to_picture};
use crate::overlay;
use crate::worker::{Origin, Request, Shown, Worker};
use crate::{ViewError, ViewOptions};
use std::collections::VecDeque;
use std::num::NonZeroU32;
use std::rc::Rc;
use std::time::{Duration, Instant};
use winit::application::ApplicationHandler;
use winit::dpi::{PhysicalPosition, PhysicalSize};
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{KeyCode, ModifiersState, PhysicalKey};
use winit::window::{Window, WindowId};

/// The render thread has a picture.
#[derive(Debug)]
pub(crate) struct PictureReady;

/// Interval of the held-key motion updates.
const TICK: Duration = Duration::from_millis(10);

pub(crate) struct App {
    worker: Worker,
    controls: Controls,
    picker: Picker,
    /// Where the left button went down (a release nearby is a click).
    pressed_at: Option<PhysicalPosition<f64>>,
    options: ViewOptions,
    mode: ViewMode,
    ev: f32,
    overlay: bool,
    help: bool,
    window: Option<Rc<Window>>,
    surface: Option<softbuffer::Surface<Rc<Window>, Rc<Window>>>,
    cursor: Option<PhysicalPosition<f64>>,
    buttons: [bool; 3],
    modifiers: ModifiersState,
    last_tick: Instant,
    last_request: Option<Request>,
    shown: Option<Shown>,
    frame_times: VecDeque<Instant>,
    message: Option<String>,
    pub(crate) error: Option<ViewError>,
}

impl App {
    pub(crate) fn new(worker: Worker, controls: Controls, picker: Picker, options: ViewOptions) -> App {
        let overlay = options.overlay;
        let app = App {
            worker,
            controls,
            picker,
            pressed_at: None,
            options,
            mode: ViewMode::Full,
            ev: 0.0,
            overlay,
            help: false,
            window: None,
            surface: None,
            cursor: None,
            buttons: [false; 3],
            modifiers: ModifiersState::empty(),
            last_tick: Instant::now(),
            last_request: None,
            shown: None,
            frame_times: VecDeque::new(),
            message: None,
            error: None,
        };
        app.worker.submit(app.request());
        app
    }

    fn request(&self) -> Request {
        Request {
            camera: self.controls.camera(),
            lights: self.controls.lights.clone(),
            poses: self.controls.poses.clone(),
            mode: self.mode,
            ev: self.ev,
        }
    }

    /// Sends the current camera, lights and view if they changed.
    fn submit(&mut self) {
        let request = self.request();
        if self.last_request.as_ref() != Some(&request) {
            self.worker.submit(request.clone());
            self.last_request = Some(request);
        }
    }

    fn fail(&mut self, event_loop: &ActiveEventLoop, error: ViewError) {
        self.error.get_or_insert(error);
        event_loop.exit();
    }

    fn image_height(&self) -> f32 {
        self.window.as_ref().map_or(self.options.height as f32, |w| w.inner_size().height as f32)
    }

    fn key(&mut self, code: KeyCode, pressed: bool, event_loop: &ActiveEventLoop) {
        let held = match code {
            KeyCode::KeyW => Some(Key::W),
            KeyCode::KeyA => Some(Key::A),
            KeyCode::KeyS => Some(Key::S),
            KeyCode::KeyD => Some(Key::D),
            KeyCode::KeyQ => Some(Key::Q),
            KeyCode::KeyE => Some(Key::E),
            KeyCode::ArrowUp => Some(Key::Up),
            KeyCode::ArrowDown => Some(Key::Down),
            KeyCode::ArrowLeft => Some(Key::Left),
            KeyCode::ArrowRight => Some(Key::Right),
            KeyCode::PageUp => Some(Key::PageUp),
            KeyCode::PageDown => Some(Key::PageDown),
            KeyCode::KeyI => Some(Key::I),
            KeyCode::KeyJ => Some(Key::J),
            KeyCode::KeyK => Some(Key::K),
            KeyCode::KeyL => Some(Key::L),
            KeyCode::ShiftLeft | KeyCode::ShiftRight => Some(Key::Shift),
            _ => None,
        };
        if let Some(key) = held {
            if pressed {
                if !self.controls.moving() {
                    self.last_tick = Instant::now();
                }
                self.controls.key_down(key);
            } else {
                self.controls.key_up(key);
            }
            return;
        }
        if !pressed {
            return;
        }
        match code {
            KeyCode::Escape => event_loop.exit(),
            KeyCode::Tab => self.controls.select_next_light(),
            KeyCode::Home => self.controls.reset_camera(),
            KeyCode::KeyV => self.mode = self.mode.next(),
            KeyCode::KeyH => self.overlay = !self.overlay,
            KeyCode::F1 => {
                self.help = !self.help;
                self.overlay |= self.help;
            }
            KeyCode::Equal | KeyCode::NumpadAdd => self.ev += 0.5,
            KeyCode::Minus | KeyCode::NumpadSubtract => self.ev -= 0.5,
            KeyCode::KeyP => self.message = Some(self.save_picture()),
            KeyCode::KeyC => self.message = Some(self.save_shot()),
            code => {
                let digits = [
                    KeyCode::Digit1,
                    KeyCode::Digit2,
                    KeyCode::Digit3,
                    KeyCode::Digit4,
                    KeyCode::Digit5,
                    KeyCode::Digit6,
                    KeyCode::Digit7,
                    KeyCode::Digit8,
                    KeyCode::Digit9,
                ];
                if let Some(i) = digits.iter().position(|&d| d == code)
                    && !self.controls.select_light(i)
                {
                    self.message =
                        Some(format!("there is no light {} (the view has {})", i + 1, self.controls.lights.len()));
                }
            }
        }
        self.redraw();
    }

    /// A left click: selects the object under the cursor, or (on nothing) the lights again.
    fn click(&mut self, at: PhysicalPosition<f64>) {
        let size = self.window.as_ref().map(|w| w.inner_size());
        let (w, h) = (self.options.width as usize, self.options.height as usize);
        let Some(size) = size else { return };
        let Some(ndc) = window_to_picture(at.x, at.y, w, h, size.width as usize, size.height as usize) else { return };
        self.picker.follow(&self.controls.poses);
        let picked = self.picker.pick(&self.controls.camera(), ndc, w as f32 / h.max(1) as f32);
        self.controls.select_object(picked);
        self.message = Some(match picked {
            Some(o) => format!(
                "object \"{}\" selected: arrows, PgUp/PgDn, middle drag move it, J/L turn it; Tab: back to the lights",
                self.picker.object_name(o)
            ),
            None => "no object there: the keys move the light".into(),
        });
        self.redraw();
    }

    fn save_picture(&self) -> String {
        let Some(shown) = &self.shown else { return "nothing to save yet".into() };
        match crate::save_picture(&self.options.out, &shown.picture) {
            Ok((png, exr)) => {
                let message = format!("saved {} and {}", png.display(), exr.display());
                println!("{message}");
                message
            }
            Err(e) => format!("cannot save: {e}"),
        }
    }

    fn save_shot(&self) -> String {
        match crate::append_shot(
            &self.options.out,
            &self.controls.camera(),
            &self.controls.lights,
            self.options.n_scene_lights,
            &self.picker.moved(&self.controls.poses),
        ) {
            Ok((path, frame)) => {
                let message = format!("wrote frame {frame} of {}", path.display());
                println!("{message}");
                message
            }
            Err(e) => format!("cannot write the shots entry: {e}"),
        }
    }

    fn redraw(&self) {
        if let Some(w) = &self.window {
            w.request_redraw();
        }
    }

    fn fps(&self) -> Option<f64> {
        let (first, last) = (self.frame_times.front()?, self.frame_times.back()?);
        let span = last.duration_since(*first).as_secs_f64();
        (self.frame_times.len() >= 2 && span > 0.0 && last.elapsed() < Duration::from_secs(1))
            .then(|| (self.frame_times.len() - 1) as f64 / span)
    }

    fn overlay_lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        let o = &self.options;
        lines.push(format!("relume - {} - {}x{} - view: {} [V]", o.scene_name, o.width, o.height, self.mode.label()));
        if let Some(shown) = &self.shown {
            let s = &shown.stats;
            let fps = self.fps().map_or("  - fps".into(), |f| format!("{f:5.1} fps"));
            let change = s.change.map_or("-".into(), |c| format!("{c:?}").to_lowercase());
            lines.push(format!("{fps} - GI {:.1} ms - total {:.1} ms ({change})", s.gi_ms, s.total_ms));
            lines.push(format!(
                "cache points {} used / {} relit of {} - photons {}k emitted",
                s.cache_points_used,
                s.cache_points_relit,
                s.cache_points,
                shown.photons_emitted / 1000
            ));
            let state = if shown.converged { "converged" } else { "refining" };
            lines.push(format!(
                "{} spp - area shadows {:.1} spp, filter {} px - {state}",
                shown.subframes, shown.area_samples_per_pixel, shown.shadow_filter_radius
            ));
            if s.change == Some(render::Change::Camera) && s.shading_carried > 0 {
                let pixels = (o.width as usize * o.height as usize).max(1);
                lines.push(format!(
                    "carried from the last view: light at {:.0}%, visibility at {:.0}% of the pixels",
                    100.0 * s.shading_carried as f64 / pixels as f64,
                    100.0 * s.visibility_carried as f64 / pixels as f64
                ));
            }
            if let Some(m) = &s.moved {
                lines.push(format!(
                    "object move: {} of {} gather rays re-traced ({:.1}%), update {:.1} ms",
                    m.rays_retraced,
                    m.rays_total,
                    100.0 * m.rays_retraced as f64 / m.rays_total.max(1) as f64,
                    m.update_ms
                ));
            }
        } else {
            lines.push("rendering the first frame...".into());
        }
        let light = match self.controls.selected_light() {
            _ if self.controls.object.is_some() => {
                let o = self.controls.object.unwrap_or(0);
                format!("object \"{}\" (click another, Tab: lights)", self.picker.object_name(o))
            }
            Some(l) => {
                let kind = match l.kind {
                    geometry::LightKind::Point { .. } => "point",
                    geometry::LightKind::Spot { .. } => "spot",
                    geometry::LightKind::Directional { .. } => "directional",
                };
                format!(
                    "light {}/{} \"{}\" ({kind}) [Tab, 1-9]",
                    self.controls.selected.unwrap_or(0) + 1,
                    self.controls.lights.len(),
                    l.name
                )
            }
            None => "no punctual light to move".into(),
        };
        lines.push(format!("{light} - exposure {:+.1} EV [+/-]", self.ev));
        if self.help {
            lines.extend(
                [
                    "left drag: orbit - right drag: pan - wheel: zoom - Home: reset",
                    "W A S D: fly - Q E: down, up - Shift: faster",
                    "arrows, PgUp PgDn: move the light (or the object clicked)",
                    "middle or Ctrl+left drag: drag the light (the object over the floor)",
                    "click: select an object - J L: turn it - Tab: back to the lights",
                    "I K J L: tilt, turn a spot or directional light",
                    "P: save PNG + EXR - C: append a shots entry",
                    "H: overlay on/off - Esc: quit",
                ]
                .map(String::from),
            );
        } else {
            lines.push("F1 help - H overlay - P save - C shots entry".into());
        }
        if let Some(m) = &self.message {
            lines.push(m.clone());
        }
        lines
    }

    fn present(&mut self) -> Result<(), String> {
        let lines = if self.overlay { self.overlay_lines() } else { Vec::new() };
        let (Some(window), Some(surface)) = (&self.window, &mut self.surface) else { return Ok(()) };
        let size = window.inner_size();
        let (Some(w), Some(h)) = (NonZeroU32::new(size.width), NonZeroU32::new(size.height)) else { return Ok(()) };
        surface.resize(w, h).map_err(|e| e.to_string())?;
        let mut buffer = surface.buffer_mut().map_err(|e| e.to_string())?;
        let (dw, dh) = (size.width as usize, size.height as usize);
        match &self.shown {
            Some(shown) => blit(
                &shown.picture.pixels,
                shown.picture.width as usize,
                shown.picture.height as usize,
                &mut buffer,
                dw,
                dh,
            ),
            None => buffer.fill(0),
        }
        if !lines.is_empty() {
            let scale = if dw >= 1000 { 2 } else { 1 };
            overlay::draw_lines(&mut buffer, dw, dh, &lines, scale);
        }
        buffer.present().map_err(|e| e.to_string())
    }
}

/// Copies a `sw`×`sh` picture into a `dw`×`dh` buffer, scaled by nearest neighbour to fit,
/// centred, the margins black.
pub fn blit(src: &[u32], sw: usize, sh: usize, dst: &mut [u32], dw: usize, dh: usize) {
    dst.fill(0);
    if sw == 0 || sh == 0 || dw == 0 || dh == 0 {
        return;
    }
    let scale = (dw as f64 / sw as f64).min(dh as f64 / sh as f64);
    let (w, h) =
        (((sw as f64 * scale).round() as usize).clamp(1, dw), ((sh as f64 * scale).round() as usize).clamp(1, dh));
    let (x0, y0) = ((dw - w) / 2, (dh - h) / 2);
    for y in 0..h {
        let sy = (y * sh / h).min(sh - 1);
        let row = &src[sy * sw..(sy + 1) * sw];
        let out = &mut dst[(y0 + y) * dw + x0..(y0 + y) * dw + x0 + w];
        for (x, o) in out.iter_mut().enumerate() {
            *o = row[(x * sw / w).min(sw - 1)];
        }
    }
}

impl ApplicationHandler<PictureReady> for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.window.is_some() {
            return;
        }
        let attributes = Window::default_attributes()
            .with_title(format!("relume - {}", self.options.scene_name))
            .with_inner_size(PhysicalSize::new(self.options.width, self.options.height));
        let window = match event_loop.create_window(attributes) {
            Ok(w) => Rc::new(w),
            Err(e) => return self.fail(event_loop, ViewError::Window(e.to_string())),
        };
        let surface = softbuffer::Context::new(window.clone())
            .and_then(|context| softbuffer::Surface::new(&context, window.clone()));
        match surface {
            Ok(s) => self.surface = Some(s),
            Err(e) => return self.fail(event_loop, ViewError::Window(e.to_string())),
        }
        self.window = Some(window);
        self.redraw();
    }

    fn user_event(&mut self, event_loop: &ActiveEventLoop, _: PictureReady) {
        if let Some(e) = self.worker.failure() {
            return self.fail(event_loop, ViewError::Render(e));
        }
        if let Some(shown) = self.worker.take() {
            if shown.origin == Origin::Frame {
                let now = Instant::now();
                self.frame_times.push_back(now);
                while self.frame_times.front().is_some_and(|t| now.duration_since(*t) > Duration::from_secs(2)) {
                    self.frame_times.pop_front();
                }
            }
            self.shown = Some(shown);
            self.redraw();
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _: WindowId, event: WindowEvent) {
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
            WindowEvent::RedrawRequested => {
                if let Err(e) = self.present() {
                    self.fail(event_loop, ViewError::Window(format!("cannot draw into the window: {e}")));
                }
            }
            WindowEvent::Resized(_) => self.redraw(),
            WindowEvent::Focused(false) => {
                self.controls.release_all();
                self.buttons = [false; 3];
            }
            WindowEvent::ModifiersChanged(m) => self.modifiers = m.state(),
            WindowEvent::KeyboardInput { event, .. } => {
                if let PhysicalKey::Code(code) = event.physical_key {
                    self.key(code, event.state == ElementState::Pressed, event_loop);
                }
            }
            WindowEvent::MouseInput { state, button, .. } => {
                let i = match button {
                    MouseButton::Left => 0,
                    MouseButton::Right => 1,
                    MouseButton::Middle => 2,
                    _ => return,
                };
                self.buttons[i] = state == ElementState::Pressed;
                if button == MouseButton::Left {
                    match state {
                        ElementState::Pressed => self.pressed_at = self.cursor,
                        ElementState::Released => {
                            let click = self.pressed_at.take().zip(self.cursor).filter(|(a, b)| {
                                (a.x - b.x).abs() + (a.y - b.y).abs() < 4.0
                                    && !self.modifiers.control_key()
                                    && !self.modifiers.shift_key()
                            });
                            if let Some((_, at)) = click {
                                self.click(at);
                            }
                        }
                    }
                }
            }
            WindowEvent::CursorMoved { position, .. } => {
                if let Some(last) = self.cursor.replace(position) {
                    let (dx, dy) = ((position.x - last.x) as f32, (position.y - last.y) as f32);
                    let height = self.image_height();
                    let ctrl = self.modifiers.control_key();
                    match self.buttons {
                        [true, _, _] if ctrl => self.controls.drag_light(dx, dy, height),
                        [_, _, true] => self.controls.drag_light(dx, dy, height),
                        [true, _, _] if self.modifiers.shift_key() => self.controls.pan(dx, dy, height),
                        [true, _, _] => self.controls.orbit(dx, dy),
                        [_, true, _] => self.controls.pan(dx, dy, height),
                        _ => {}
                    }
                }
            }
            WindowEvent::CursorLeft { .. } => self.cursor = None,
            WindowEvent::MouseWheel { delta, .. } => {
                let steps = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y,
                    MouseScrollDelta::PixelDelta(p) => (p.y / 40.0) as f32,
                };
                self.controls.zoom(steps);
            }
            _ => {}
        }
        self.submit();
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        if let Some(e) = self.worker.failure() {
            return self.fail(event_loop, ViewError::Render(e));
        }
        if self.controls.moving() {
            let now = Instant::now();
            let dt = now.duration_since(self.last_tick).as_secs_f32();
            self.last_tick = now;
            self.controls.update(dt);
            self.submit();
            event_loop.set_control_flow(ControlFlow::WaitUntil(now + TICK));
        } else {
            event_loop.set_control_flow(ControlFlow::Wait);
        }
    }
}

/// Runs the event loop until the window closes.
pub(crate) fn run(event_loop: EventLoop<PictureReady>, mut app: App) -> Result<(), ViewError> {
    event_loop.run_app(&mut app).map_err(|e| ViewError::Window(e.to_string()))?;
    match app.error.take() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blit_scales_to_fit_and_centres() {
        let src: Vec<u32> = (0..4).collect(); // 2×2
        let mut dst = vec![9; 6 * 4];
        blit(&src, 2, 2, &mut dst, 6, 4);
        // 4×4 picture centred in 6×4: one black column each side.
        assert_eq!(&dst[0..6], &[0, 0, 0, 1, 1, 0]);
        assert_eq!(&dst[18..24], &[0, 2, 2, 3, 3, 0]);
        let mut same = vec![9; 4];
        blit(&src, 2, 2, &mut same, 2, 2);
        assert_eq!(same, src);
    }
}
