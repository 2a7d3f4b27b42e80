//! Diagnostic pictures of the cache: where its points are on the image (the paper's figs. 5
//! and 6) and how much Ward weight a pixel's interpolation gathers. The viewer and the
//! report draw them.

use cache::Cache;
use geometry::{Bvh, Camera, Ray};
use glam::Vec3;

/// Pixels (x, y) of a `width`×`height` image from `camera` where a cache point is seen: in
/// front of the camera, facing it, not hidden behind other geometry.
pub fn visible_cache_points(bvh: &Bvh, cache: &Cache, camera: &Camera, width: u32, height: u32) -> Vec<(u32, u32)> {
    let aspect = width as f32 / height as f32;
    cache
        .points()
        .iter()
        .filter_map(|p| {
            let position = p.position();
            let d = position - camera.eye;
            if p.normal().dot(-d) <= 0.0 {
                return None;
            }
            let ndc = camera.project(position, aspect)?;
            let (x, y) = (ndc.x * width as f32, ndc.y * height as f32);
            if !(x >= 0.0 && y >= 0.0 && x < width as f32 && y < height as f32) {
                return None;
            }
            let ray = bvh.spawn_ray_to(camera.eye, camera.forward, position)?;
            let hidden = bvh.occluded(&Ray::new(camera.eye, ray.direction, d.length() * 0.999));
            (!hidden).then_some((x as u32, y as u32))
        })
        .collect()
}

/// False colour for a Ward weight sum: log₁₀ of the sum from 10⁰ (dark blue) to 10⁴ (yellow
/// white), through purple and orange; black where no weight was gathered. Interpolation is
/// well supported where the sum is large; a small sum means one point barely reached.
pub fn weight_false_colour(weight_sum: f32) -> Vec3 {
    if weight_sum.is_nan() || weight_sum <= 0.0 {
        return Vec3::ZERO;
    }
    let t = (weight_sum.log10() / WEIGHT_DECADES).clamp(0.0, 1.0);
    // A short "inferno"-like ramp: stops at t = 0, 1/3, 2/3, 1.
    const STOPS: [Vec3; 4] = [
        Vec3::new(0.05, 0.03, 0.35),
        Vec3::new(0.55, 0.1, 0.55),
        Vec3::new(0.95, 0.45, 0.1),
        Vec3::new(1.0, 1.0, 0.75),
    ];
    let x = t * 3.0;
    let i = (x as usize).min(2);
    STOPS[i].lerp(STOPS[i + 1], x - i as f32)
}

/// Decades of weight sum the false colour spans (10⁰ … 10^WEIGHT_DECADES).
pub const WEIGHT_DECADES: f32 = 4.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn false_colour_is_monotone_in_brightness_and_black_without_weight() {
        assert_eq!(weight_false_colour(0.0), Vec3::ZERO);
        assert_eq!(weight_false_colour(f32::NAN), Vec3::ZERO);
        let mut last = -1.0;
        for k in 0..=40 {
            let c = weight_false_colour(10f32.powf(k as f32 / 10.0));
            let luminance = c.dot(Vec3::new(0.2126, 0.7152, 0.0722));
            assert!(luminance > last, "not brighter at 10^{}", k as f32 / 10.0);
            last = luminance;
        }
    }
}
