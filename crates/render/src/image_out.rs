//! Images: linear HDR radiance, tone-mapped sRGB PNG and OpenEXR output, written atomically.

use glam::Vec3;
use std::path::Path;

/// A linear RGB image of radiance, W/(m²·sr), row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Vec3>,
}

/// How radiance maps to display values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Exposure {
    /// Scale so the log-average luminance maps to 0.18 (Reinhard's key value).
    Auto,
    /// Multiply radiance by this factor.
    Fixed(f32),
}

impl Image {
    /// relMSE against `reference` (same size): the mean over pixels and colour channels of
    /// (x − r)² / (r² + 0.01), the error measure of the paper's comparisons and of the report.
    pub fn rel_mse(&self, reference: &Image) -> f64 {
        assert_eq!(self.pixels.len(), reference.pixels.len(), "relMSE of images of different sizes");
        self.pixels
            .iter()
            .zip(&reference.pixels)
            .map(|(x, r)| ((*x - *r).powf(2.0) / (*r * *r + Vec3::splat(1e-2))).element_sum() as f64 / 3.0)
            .sum::<f64>()
            / self.pixels.len().max(1) as f64
    }
}

fn luminance(c: Vec3) -> f32 {
    c.dot(Vec3::new(0.2126, 0.7152, 0.0722))
}

fn linear_to_srgb(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 { v * 12.92 } else { 1.055 * v.powf(1.0 / 2.4) - 0.055 }
}

impl Image {
    pub fn new(width: u32, height: u32) -> Image {
        Image { width, height, pixels: vec![Vec3::ZERO; (width * height) as usize] }
    }

    /// Whether every pixel is finite (no NaN or Inf reaches an image).
    pub fn is_finite(&self) -> bool {
        self.pixels.iter().all(|p| p.is_finite())
    }

    /// The factor [`Exposure`] applies.
    pub fn exposure_scale(&self, exposure: Exposure) -> f32 {
        match exposure {
            Exposure::Fixed(f) => f,
            Exposure::Auto => {
                let (sum, n) = self
                    .pixels
                    .iter()
                    .map(|&p| luminance(p))
                    .filter(|l| l.is_finite() && *l > 0.0)
                    .fold((0.0f64, 0usize), |(s, n), l| (s + (l as f64).ln(), n + 1));
                if n == 0 {
                    return 1.0;
                }
                let log_average = (sum / n as f64).exp() as f32;
                0.18 / log_average
            }
        }
    }

    /// 8-bit sRGB after exposure (clamped).
    pub fn to_srgb8(&self, exposure: Exposure) -> Vec<u8> {
        let scale = self.exposure_scale(exposure);
        self.pixels
            .iter()
            .flat_map(|&p| {
                let c = if p.is_finite() { p * scale } else { Vec3::ZERO };
                [c.x, c.y, c.z].map(|v| (linear_to_srgb(v) * 255.0 + 0.5) as u8)
            })
            .collect()
    }

    pub fn encode_png(&self, exposure: Exposure) -> Vec<u8> {
        encode_png_rgb8(self.width, self.height, &self.to_srgb8(exposure))
    }

    /// Linear radiance as 32-bit float OpenEXR.
    pub fn encode_exr(&self) -> Vec<u8> {
        let data: Vec<f32> = self.pixels.iter().flat_map(|p| p.to_array()).collect();
        let buffer = image::Rgb32FImage::from_raw(self.width, self.height, data).expect("sizes agree");
        let mut bytes = Vec::new();
        image::DynamicImage::ImageRgb32F(buffer)
            .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::OpenExr)
            .expect("encoding an EXR to memory cannot fail");
        bytes
    }

    pub fn save_png(&self, path: &Path, exposure: Exposure) -> std::io::Result<()> {
        geometry::fs::write_atomic(path, &self.encode_png(exposure))
    }

    pub fn save_exr(&self, path: &Path) -> std::io::Result<()> {
        geometry::fs::write_atomic(path, &self.encode_exr())
    }

    /// Reads a linear EXR written by [`Image::save_exr`] (references in the regression suite).
    pub fn load_exr(path: &Path) -> Result<Image, String> {
        let image = image::open(path).map_err(|e| format!("{}: {e}", path.display()))?.into_rgb32f();
        let (width, height) = image.dimensions();
        let pixels = image.pixels().map(|p| Vec3::new(p[0], p[1], p[2])).collect();
        Ok(Image { width, height, pixels })
    }
}

/// An 8-bit sRGB picture (`rgb`: 3 bytes a pixel, row-major) as PNG.
pub fn encode_png_rgb8(width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::new();
    image::write_buffer_with_format(
        &mut std::io::Cursor::new(&mut bytes),
        rgb,
        width,
        height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .expect("encoding a PNG to memory cannot fail");
    bytes
}
