//! Ward's error criterion and weights (docs/METHOD.md, "Ward's error criterion and interpolation").

use glam::Vec3;

/// √(1 − n·n_k), with the rounding of n·n_k for equal unit normals (which leaves up to
/// ~1e-7, i.e. a term of ~3e-4 after the square root) taken as zero.
#[inline]
fn normal_term(n: Vec3, n_k: Vec3) -> f32 {
    let c = 1.0 - n.dot(n_k);
    if c < 1e-6 { 0.0 } else { c.sqrt() }
}

/// Ward's weight of cache point k (position `p_k`, unit normal `n_k`, harmonic mean
/// distance `r_k`) at a point `p` with unit normal `n`:
/// w = 1 / (|p − p_k| / R_k + √(1 − n·n_k)). Infinite at the cache point itself.
#[inline]
pub fn ward_weight(p: Vec3, n: Vec3, p_k: Vec3, n_k: Vec3, r_k: f32) -> f32 {
    let distance_term = (p - p_k).length() / r_k;
    1.0 / (distance_term + normal_term(n, n_k))
}

/// Whether cache point k may be used at (p, n) with error threshold `a`: w > 1/a, i.e.
/// |p − p_k|/R_k + √(1 − n·n_k) < a, and k does not lie in front of p (Ward's test
/// (p − p_k)·(n + n_k)/2 ≥ −ε, which keeps a point from extrapolating into a concave corner
/// it cannot see). Returns the weight when usable.
#[inline]
pub fn usable_weight(p: Vec3, n: Vec3, p_k: Vec3, n_k: Vec3, r_k: f32, a: f32) -> Option<f32> {
    usable_weight_inv(p, n, p_k, n_k, 1.0 / r_k, a)
}

/// [`usable_weight`] with 1/R_k precomputed; rejects by squared distance before any square
/// root (the hot loop of every frame).
#[inline]
pub fn usable_weight_inv(p: Vec3, n: Vec3, p_k: Vec3, n_k: Vec3, inv_r_k: f32, a: f32) -> Option<f32> {
    let offset = p - p_k;
    let scaled2 = offset.length_squared() * (inv_r_k * inv_r_k);
    if scaled2 >= a * a {
        return None;
    }
    let error = scaled2.sqrt() + normal_term(n, n_k);
    if error >= a {
        return None;
    }
    // In front: the cache point is more than 1% of its radius ahead of p along the normals.
    if offset.dot(n + n_k) * 0.5 * inv_r_k < -0.01 {
        return None;
    }
    Some(if error > 0.0 { 1.0 / error } else { f32::MAX })
}

/// The harmonic mean distance of gather-ray hit distances: N / Σ 1/d_i, where a miss has
/// d = ∞ (adds nothing). Infinite if every ray missed.
pub fn harmonic_mean_distance(distances: impl IntoIterator<Item = f32>) -> f32 {
    let (mut n, mut sum_inverse) = (0usize, 0.0f64);
    for d in distances {
        n += 1;
        if d.is_finite() && d > 0.0 {
            sum_inverse += 1.0 / d as f64;
        }
    }
    if sum_inverse > 0.0 { (n as f64 / sum_inverse) as f32 } else { f32::INFINITY }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::{prop_assert, prop_assume, proptest};

    fn unit(x: f32, y: f32, z: f32) -> Option<Vec3> {
        Vec3::new(x, y, z).try_normalize()
    }

    proptest! {
        /// Symmetric in the two points when their radii are equal.
        #[test]
        fn weight_is_symmetric(px in -1.0f32..1.0, py in -1.0f32..1.0, qx in -1.0f32..1.0, qz in -1.0f32..1.0,
                               nx in -1.0f32..1.0, ny in 0.1f32..1.0, mx in -1.0f32..1.0, my in 0.1f32..1.0, r in 0.01f32..2.0) {
            let (Some(n), Some(m)) = (unit(nx, ny, 0.2), unit(mx, my, -0.1)) else { return Ok(()) };
            let p = Vec3::new(px, py, 0.0);
            let q = Vec3::new(qx, 0.0, qz);
            let a = ward_weight(p, n, q, m, r);
            let b = ward_weight(q, m, p, n, r);
            prop_assert!((a - b).abs() <= 1e-5 * a.abs().max(1.0));
        }

        /// Decreasing with distance along the surface.
        #[test]
        fn weight_falls_with_distance(d in 0.001f32..1.0, r in 0.01f32..2.0) {
            let near = ward_weight(Vec3::new(d, 0.0, 0.0), Vec3::Y, Vec3::ZERO, Vec3::Y, r);
            let far = ward_weight(Vec3::new(2.0 * d, 0.0, 0.0), Vec3::Y, Vec3::ZERO, Vec3::Y, r);
            prop_assert!(near > far);
        }

        /// Usable exactly when w > 1/a (for points not in front).
        #[test]
        fn usable_iff_weight_exceeds_inverse_threshold(x in -0.5f32..0.5, z in -0.5f32..0.5, a in 0.05f32..1.0, r in 0.1f32..1.0, tilt in 0.0f32..0.5) {
            let p = Vec3::new(x, 0.0, z);
            let n = Vec3::new(tilt, 1.0, 0.0).normalize();
            let w = ward_weight(p, n, Vec3::ZERO, Vec3::Y, r);
            prop_assume!((w - 1.0 / a).abs() > 1e-3 * w);
            let usable = usable_weight(p, n, Vec3::ZERO, Vec3::Y, r, a);
            // On the plane y = 0 with tilted n, the "in front" term is (p)·(n + Y)/2 = x·tilt/2·…;
            // restrict the check to points not in front.
            if p.dot(n + Vec3::Y) * 0.5 >= -0.01 * r {
                prop_assert!(usable.is_some() == (w > 1.0 / a));
            }
        }
    }

    #[test]
    fn opposite_normals_are_never_usable() {
        assert!(usable_weight(Vec3::ZERO, Vec3::Y, Vec3::ZERO, -Vec3::Y, 1.0, 1.0).is_none());
        assert_eq!(usable_weight(Vec3::ZERO, Vec3::Y, Vec3::ZERO, Vec3::Y, 1.0, 0.1), Some(f32::MAX));
    }

    #[test]
    fn a_point_in_front_is_not_usable() {
        // A cache point 1 cm above a floor point along their shared normal, within reach.
        assert!(usable_weight(Vec3::ZERO, Vec3::Y, Vec3::new(0.0, 0.05, 0.0), Vec3::Y, 1.0, 0.5).is_none());
        assert!(usable_weight(Vec3::new(0.0, 0.05, 0.0), Vec3::Y, Vec3::ZERO, Vec3::Y, 1.0, 0.5).is_some());
    }

    #[test]
    fn harmonic_mean() {
        assert_eq!(harmonic_mean_distance([1.0, 1.0]), 1.0);
        assert!((harmonic_mean_distance([1.0, 3.0]) - 1.5).abs() < 1e-6);
        // A miss adds nothing to Σ 1/d but counts in N.
        assert!((harmonic_mean_distance([1.0, f32::INFINITY]) - 2.0).abs() < 1e-6);
        assert_eq!(harmonic_mean_distance([f32::INFINITY; 4]), f32::INFINITY);
    }
}
