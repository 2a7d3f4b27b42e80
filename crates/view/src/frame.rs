//! What the window shows of a rendered frame, per [`ViewMode`]: the pixels to display
//! (0x00RRGGBB, tone-mapped) and the linear image behind them (written as EXR).

use crate::controls::ViewMode;
use glam::Vec3;
use render::{Exposure, Image, Renderer};

/// One displayed picture.
pub struct Picture {
    pub width: u32,
    pub height: u32,
    /// 0x00RRGGBB, row-major, top row first.
    pub pixels: Vec<u32>,
    /// The linear quantity shown: radiance W/(m²·sr) for the full, direct-only, indirect-only
    /// and cache-point views; the Ward weight sum (in all three channels) for the weight view.
    pub linear: Image,
}

/// Colour of the cache-point dots (the report's figs. 5/6 use the same blue).
const POINT_COLOUR: u32 = 0x0014_28ff;

/// The picture of the renderer's last frame in `mode`, tone-mapped with `exposure` (a
/// multiplier on radiance). `cache_points` are the pixels where a cache point is visible
/// (see `render::figures::visible_cache_points`), `weight_sums` the frame's
/// `Renderer::ward_weight_sums`; only the cache-point and the weight view use them.
pub fn picture(
    renderer: &Renderer,
    mode: ViewMode,
    exposure: f32,
    cache_points: &[(u32, u32)],
    weight_sums: &[f32],
) -> Picture {
    let full = renderer.image();
    let (width, height) = (full.width, full.height);
    let mut linear = Image::new(width, height);
    let mut weights = false;
    linear.pixels = match mode {
        ViewMode::Full | ViewMode::CachePoints => full.pixels.clone(),
        ViewMode::DirectOnly => renderer.direct_image(),
        ViewMode::IndirectOnly => renderer.indirect_image(),
        ViewMode::WardWeights => {
            weights = true;
            weight_sums.iter().map(|&w| Vec3::splat(w)).collect()
        }
    };
    let pixels: Vec<u32> = if weights {
        linear
            .pixels
            .iter()
            .map(|w| {
                pack(
                    render::figures::weight_false_colour(w.x).map(|c| (c * 255.0 + 0.5).clamp(0.0, 255.0) as u8 as f32),
                )
            })
            .collect()
    } else {
        linear
            .to_srgb8(Exposure::Fixed(exposure))
            .chunks_exact(3)
            .map(|c| u32::from(c[0]) << 16 | u32::from(c[1]) << 8 | u32::from(c[2]))
            .collect()
    };
    let mut picture = Picture { width, height, pixels, linear };
    if mode == ViewMode::CachePoints {
        for &(x, y) in cache_points {
            picture.pixels[(y * width + x) as usize] = POINT_COLOUR;
        }
    }
    picture
}

fn pack(c: Vec3) -> u32 {
    (c.x as u32) << 16 | (c.y as u32) << 8 | c.z as u32
}

impl Picture {
    /// The displayed pixels as 8-bit RGB (for the PNG of what is on screen).
    pub fn rgb8(&self) -> Vec<u8> {
        self.pixels.iter().flat_map(|p| [(p >> 16) as u8, (p >> 8) as u8, *p as u8]).collect()
    }
}
