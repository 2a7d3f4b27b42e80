//! A virtual X display (Xvfb) for end-to-end tests of the viewer: start one, drive windows on
//! it with xdotool, take screenshots with xwd (parsed here, so no image tool is needed).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The programs the viewer's end-to-end test needs (Debian: xvfb, xdotool, x11-apps).
pub const TOOLS: [&str; 3] = ["Xvfb", "xdotool", "xwd"];

/// The first of [`TOOLS`] not on the PATH.
pub fn missing_tool() -> Option<&'static str> {
    TOOLS.into_iter().find(|tool| {
        let found = std::env::var_os("PATH")
            .is_some_and(|path| std::env::split_paths(&path).any(|dir| dir.join(tool).is_file()));
        !found
    })
}

/// A running Xvfb server; killed on drop.
pub struct Display {
    pub number: u32,
    server: Child,
}

impl Display {
    /// Starts Xvfb with one `width`×`height`×24 screen on the first free display number ≥ 50.
    pub fn start(width: u32, height: u32) -> Result<Display, String> {
        for number in 50..150 {
            let socket = format!("/tmp/.X11-unix/X{number}");
            if Path::new(&socket).exists() || Path::new(&format!("/tmp/.X{number}-lock")).exists() {
                continue;
            }
            let mut server = Command::new("Xvfb")
                .args([
                    format!(":{number}"),
                    "-screen".into(),
                    "0".into(),
                    format!("{width}x{height}x24"),
                    "-nolisten".into(),
                    "tcp".into(),
                ])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .map_err(|e| format!("cannot start Xvfb: {e}"))?;
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(10) {
                if let Ok(Some(_)) = server.try_wait() {
                    break; // lost a race for this number: try the next
                }
                if Path::new(&socket).exists() {
                    return Ok(Display { number, server });
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = server.kill();
            let _ = server.wait();
        }
        Err("no free X display number in :50 … :149".into())
    }

    /// The value of DISPLAY for programs on this server.
    pub fn name(&self) -> String {
        format!(":{}", self.number)
    }

    /// Runs xdotool with `args` on this display; its stdout.
    pub fn xdotool(&self, args: &[&str]) -> Result<String, String> {
        let out = Command::new("xdotool")
            .args(args)
            .env("DISPLAY", self.name())
            .output()
            .map_err(|e| format!("cannot run xdotool: {e}"))?;
        if !out.status.success() {
            return Err(format!("xdotool {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr)));
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    /// A screenshot of the whole screen.
    pub fn screenshot(&self) -> Result<Screenshot, String> {
        let out = Command::new("xwd")
            .args(["-root", "-silent"])
            .env("DISPLAY", self.name())
            .output()
            .map_err(|e| format!("cannot run xwd: {e}"))?;
        if !out.status.success() {
            return Err(format!("xwd: {}", String::from_utf8_lossy(&out.stderr)));
        }
        Screenshot::from_xwd(&out.stdout)
    }
}

impl Drop for Display {
    fn drop(&mut self) {
        let _ = self.server.kill();
        let _ = self.server.wait();
    }
}

/// An 8-bit RGB picture, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Screenshot {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[u8; 3]>,
}

impl Screenshot {
    /// Parses an XWD file (X Window Dump, as `xwd` writes it) of a TrueColor ZPixmap with
    /// 24 or 32 bits per pixel.
    pub fn from_xwd(bytes: &[u8]) -> Result<Screenshot, String> {
        let field = |i: usize| -> Result<u32, String> {
            bytes
                .get(4 * i..4 * i + 4)
                .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
                .ok_or("XWD header is truncated".to_owned())
        };
        let (header_size, version, format) = (field(0)? as usize, field(1)?, field(2)?);
        if version != 7 || format != 2 {
            return Err(format!("XWD version {version}, format {format}: only version 7 ZPixmap is read"));
        }
        let (width, height) = (field(4)? as usize, field(5)? as usize);
        let (byte_order, bits_per_pixel, bytes_per_line) = (field(7)?, field(11)? as usize, field(12)? as usize);
        let (red, green, blue) = (field(14)?, field(15)?, field(16)?);
        let ncolors = field(19)? as usize;
        if bits_per_pixel != 32 && bits_per_pixel != 24 {
            return Err(format!("XWD with {bits_per_pixel} bits per pixel is not read"));
        }
        let data = header_size + 12 * ncolors;
        if bytes.len() < data + bytes_per_line * height {
            return Err("XWD pixel data is truncated".into());
        }
        let channel = |pixel: u32, mask: u32| -> u8 {
            if mask == 0 {
                return 0;
            }
            let v = (pixel & mask) >> mask.trailing_zeros();
            let max = mask >> mask.trailing_zeros();
            (v * 255 / max) as u8
        };
        let step = bits_per_pixel / 8;
        let mut rgb = Vec::with_capacity(width * height);
        for y in 0..height {
            let row = &bytes[data + y * bytes_per_line..];
            for x in 0..width {
                let b = &row[x * step..x * step + step];
                let pixel = match (step, byte_order) {
                    (4, 0) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                    (4, _) => u32::from_be_bytes([b[0], b[1], b[2], b[3]]),
                    (_, 0) => u32::from_le_bytes([b[0], b[1], b[2], 0]),
                    (_, _) => u32::from_be_bytes([0, b[0], b[1], b[2]]),
                };
                rgb.push([channel(pixel, red), channel(pixel, green), channel(pixel, blue)]);
            }
        }
        Ok(Screenshot { width, height, rgb })
    }

    /// The `w`×`h` region at (x, y).
    pub fn crop(&self, x: usize, y: usize, w: usize, h: usize) -> Screenshot {
        let rgb = (y..y + h)
            .flat_map(|row| self.rgb[row * self.width + x..row * self.width + x + w].iter().copied())
            .collect();
        Screenshot { width: w, height: h, rgb }
    }

    /// Luminance (Rec. 709 weights on the 8-bit values) per pixel.
    pub fn luminance(&self) -> Vec<f32> {
        self.rgb.iter().map(|p| 0.2126 * p[0] as f32 + 0.7152 * p[1] as f32 + 0.0722 * p[2] as f32).collect()
    }

    pub fn encode_png(&self) -> Vec<u8> {
        let flat: Vec<u8> = self.rgb.iter().flatten().copied().collect();
        render::image_out::encode_png_rgb8(self.width as u32, self.height as u32, &flat)
    }
}

/// A `relume view` process on a [`Display`], its stdout read line by line (the viewer logs
/// a line per frame and one when refinement ends); killed on drop.
pub struct Viewer {
    process: Child,
    lines: std::sync::mpsc::Receiver<String>,
    /// Every line read so far.
    pub log: Vec<String>,
    pub window: String,
}

impl Viewer {
    /// Starts `relume` (the binary at `exe`) with `args` and the environment variables `env`
    /// on `display` and waits (up to `timeout`) for its window to appear.
    pub fn start(
        exe: &Path,
        args: &[&str],
        env: &[(&str, &str)],
        display: &Display,
        timeout: Duration,
    ) -> Result<Viewer, String> {
        let mut process = Command::new(exe)
            .args(args)
            .envs(env.iter().copied())
            .env("DISPLAY", display.name())
            .env_remove("WAYLAND_DISPLAY")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
        let stdout = process.stdout.take().expect("piped");
        let (send, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
                if send.send(line).is_err() {
                    break;
                }
            }
        });
        let mut viewer = Viewer { process, lines, log: Vec::new(), window: String::new() };
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(status)) = viewer.process.try_wait() {
                return Err(format!("relume view exited with {status} before its window appeared"));
            }
            if let Ok(ids) = display.xdotool(&["search", "--name", "^relume"])
                && let Some(id) = ids.split_whitespace().next()
            {
                viewer.window = id.to_owned();
                return Ok(viewer);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Err("the viewer's window did not appear".into())
    }

    /// Waits for a log line containing `pattern` (lines before it are consumed); the line.
    pub fn wait_for(&mut self, pattern: &str, timeout: Duration) -> Result<String, String> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.log.push(line.clone());
                    if line.contains(pattern) {
                        return Ok(line);
                    }
                }
                Err(_) => {
                    return Err(format!(
                        "no line with \"{pattern}\" within {timeout:?}; log so far:\n{}",
                        self.log.join("\n")
                    ));
                }
            }
        }
    }

    /// Every log line that arrives within `duration`, with the time it arrived.
    pub fn collect(&mut self, duration: Duration) -> Vec<(Instant, String)> {
        let deadline = Instant::now() + duration;
        let mut lines = Vec::new();
        while let Ok(line) = self.lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            self.log.push(line.clone());
            lines.push((Instant::now(), line));
        }
        lines
    }

    /// The window's position and size on the screen: (x, y, width, height).
    pub fn geometry(&self, display: &Display) -> Result<(usize, usize, usize, usize), String> {
        let text = display.xdotool(&["getwindowgeometry", "--shell", &self.window])?;
        let get = |key: &str| -> Result<usize, String> {
            text.lines()
                .find_map(|l| l.strip_prefix(key)?.strip_prefix('=')?.parse().ok())
                .ok_or(format!("no {key} in xdotool's geometry: {text}"))
        };
        Ok((get("X")?, get("Y")?, get("WIDTH")?, get("HEIGHT")?))
    }

    /// A screenshot of the window alone.
    pub fn screenshot(&self, display: &Display) -> Result<Screenshot, String> {
        let (x, y, w, h) = self.geometry(display)?;
        let screen = display.screenshot()?;
        if x + w > screen.width || y + h > screen.height {
            return Err(format!(
                "window {w}×{h} at ({x}, {y}) is not inside the {}×{} screen",
                screen.width, screen.height
            ));
        }
        Ok(screen.crop(x, y, w, h))
    }

    /// Waits for a frame whose log line contains `change` (e.g. " lights:") and for the
    /// refinement after it to end, then photographs the window.
    pub fn settled_screenshot(
        &mut self,
        display: &Display,
        change: &str,
        timeout: Duration,
    ) -> Result<Screenshot, String> {
        self.wait_for(change, timeout)?;
        self.wait_for("converged", timeout)?;
        // The window presents the last picture just after the render thread logs it.
        std::thread::sleep(Duration::from_millis(500));
        self.screenshot(display)
    }

    /// Whether the process is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.process.try_wait(), Ok(None))
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        let _ = self.process.kill();
        let _ = self.process.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xwd_of_a_little_endian_truecolor_screen_is_read() {
        // Header of 100 bytes + "x\0\0\0" name, no colours, a 2×1 image, 32 bpp, LSB first.
        let mut header = [0u32; 25];
        header[0] = 104;
        header[1] = 7;
        header[2] = 2;
        header[3] = 24;
        (header[4], header[5]) = (2, 1);
        header[7] = 0;
        header[11] = 32;
        header[12] = 8;
        (header[14], header[15], header[16]) = (0xff0000, 0x00ff00, 0x0000ff);
        let mut bytes: Vec<u8> = header.iter().flat_map(|v| v.to_be_bytes()).collect();
        bytes.extend(b"x\0\0\0");
        bytes.extend(0x00102030u32.to_le_bytes());
        bytes.extend(0x00ff0080u32.to_le_bytes());
        let shot = Screenshot::from_xwd(&bytes).unwrap();
        assert_eq!((shot.width, shot.height), (2, 1));
        assert_eq!(shot.rgb, vec![[0x10, 0x20, 0x30], [0xff, 0x00, 0x80]]);
        assert!(Screenshot::from_xwd(&bytes[..bytes.len() - 1]).unwrap_err().contains("truncated"));
    }
}
