//! Sampling utilities shared by the photon tracer, the cache and the renderer.
//!
//! Everything here is a pure function of its inputs: the per-index RNG [`Rng::for_index`]
//! is how photon i and cache point k get their own random sequence, so that results never
//! depend on thread count or scheduling.

use glam::{Vec2, Vec3};
use std::f32::consts::PI;

/// The radical inverse of `i` in `base` (docs/METHOD.md eqs. 3–4): the base-`base` digits of `i`
/// mirrored about the radix point. `radical_inverse(2, 1) = 0.5`, `(2, 2) = 0.25`,
/// `(2, 3) = 0.75`. Always in `[0, 1)`.
pub fn radical_inverse(base: u32, i: u64) -> f64 {
    debug_assert!(base >= 2);
    if base == 2 {
        return radical_inverse_base2(i);
    }
    let inv_base = 1.0 / base as f64;
    let mut result = 0.0;
    let mut weight = inv_base;
    let mut rest = i;
    while rest > 0 {
        let next = rest / base as u64;
        let digit = rest - next * base as u64;
        result += digit as f64 * weight;
        weight *= inv_base;
        rest = next;
    }
    // Rounding can reach exactly 1.0 for huge i; keep the range half-open.
    result.min(1.0 - f64::EPSILON / 2.0)
}

/// Base-2 radical inverse by bit reversal: exact for every `u64`.
pub fn radical_inverse_base2(i: u64) -> f64 {
    // The top 53 bits of the reversed integer are exact in an f64 and never round up to 1.
    (i.reverse_bits() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// An orthonormal frame (tangent, bitangent, normal) built from a unit normal, without a
/// branch on a singular axis (Duff et al. 2017, "Building an Orthonormal Basis, Revisited").
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub tangent: Vec3,
    pub bitangent: Vec3,
    pub normal: Vec3,
}

impl Frame {
    /// `normal` must be unit length.
    pub fn from_normal(normal: Vec3) -> Frame {
        let sign = 1.0f32.copysign(normal.z);
        let a = -1.0 / (sign + normal.z);
        let b = normal.x * normal.y * a;
        let tangent = Vec3::new(1.0 + sign * normal.x * normal.x * a, sign * b, -sign * normal.x);
        let bitangent = Vec3::new(b, sign + normal.y * normal.y * a, -normal.y);
        Frame { tangent, bitangent, normal }
    }

    /// Local (x, y, z) with z along the normal → world.
    #[inline]
    pub fn to_world(&self, local: Vec3) -> Vec3 {
        self.tangent * local.x + self.bitangent * local.y + self.normal * local.z
    }

    /// World → local (z along the normal).
    #[inline]
    pub fn to_local(&self, world: Vec3) -> Vec3 {
        Vec3::new(world.dot(self.tangent), world.dot(self.bitangent), world.dot(self.normal))
    }
}

/// How the paper's stratified coordinate e0 = i/N (eq. 1) is placed in its stratum.
///
/// The paper's `i / N` puts ray 0 exactly in the tangent plane (θ = 90°); `(i + ½) / N`
/// centres every stratum, so no ray grazes. Which one the cache uses by default is decided
/// by measured error in the cache crate, not here.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GatherOffset {
    /// e0 = i / N, exactly docs/METHOD.md eq. 1.
    Paper,
    /// e0 = (i + ½) / N, the stratum midpoints.
    Midpoint,
}

/// Gather direction i of n in the local frame (z = normal), docs/METHOD.md eqs. 1–6:
/// e0 = i/N (or (i+½)/N), e1 = radical_inverse(2, i), θ = acos √e0, φ = 2π e1 (+ `rotation`,
/// a per-point rotation of the pattern in [0, 1) turns). Cosine-distributed: pdf = cos θ / π.
///
/// For i = 0 with [`GatherOffset::Paper`] the direction has z = 0 exactly (tangent plane);
/// callers that trace it must spawn the ray off the surface (see `Bvh::spawn_ray`).
#[inline]
pub fn gather_direction_local(i: u32, n: u32, offset: GatherOffset, rotation: f32) -> Vec3 {
    debug_assert!(i < n);
    let e0 = match offset {
        GatherOffset::Paper => i as f32 / n as f32,
        GatherOffset::Midpoint => (i as f32 + 0.5) / n as f32,
    };
    let e1 = radical_inverse_base2(i as u64) as f32 + rotation;
    // θ = acos √e0 ⇒ cos θ = √e0, sin θ = √(1 − e0).
    let cos_theta = e0.sqrt();
    let sin_theta = (1.0 - e0).max(0.0).sqrt();
    let phi = 2.0 * PI * e1;
    let (sin_phi, cos_phi) = phi.sin_cos();
    Vec3::new(sin_theta * cos_phi, sin_theta * sin_phi, cos_theta)
}

/// Cosine-weighted hemisphere direction (z up) from two uniform numbers; pdf = cos θ / π.
#[inline]
pub fn cosine_hemisphere(u: Vec2) -> Vec3 {
    let r = u.x.sqrt();
    let phi = 2.0 * PI * u.y;
    let (s, c) = phi.sin_cos();
    Vec3::new(r * c, r * s, (1.0 - u.x).max(0.0).sqrt())
}

/// Uniform direction on the unit sphere; pdf = 1 / (4π).
#[inline]
pub fn uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    let (s, c) = phi.sin_cos();
    Vec3::new(r * c, r * s, z)
}

/// Uniform direction in the cone around +z with cos θ ≥ `cos_theta_max`;
/// pdf = 1 / (2π (1 − cos_theta_max)).
#[inline]
pub fn uniform_cone(u: Vec2, cos_theta_max: f32) -> Vec3 {
    let cos_theta = 1.0 - u.x * (1.0 - cos_theta_max);
    let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    let (s, c) = phi.sin_cos();
    Vec3::new(sin_theta * c, sin_theta * s, cos_theta)
}

/// Uniform point on a triangle as barycentrics (b1, b2) (weights of v1 and v2), by the
/// square-root warp; the density is 1 / area.
#[inline]
pub fn uniform_triangle(u: Vec2) -> Vec2 {
    let su = u.x.sqrt();
    Vec2::new(su * (1.0 - u.y), su * u.y)
}

/// Uniform point on the unit disk (concentric mapping, Shirley–Chiu).
#[inline]
pub fn concentric_disk(u: Vec2) -> Vec2 {
    let o = 2.0 * u - Vec2::ONE;
    if o == Vec2::ZERO {
        return Vec2::ZERO;
    }
    let (r, theta) = if o.x.abs() > o.y.abs() {
        (o.x, (PI / 4.0) * (o.y / o.x))
    } else {
        (o.y, PI / 2.0 - (PI / 4.0) * (o.x / o.y))
    };
    let (s, c) = theta.sin_cos();
    Vec2::new(r * c, r * s)
}

/// SplitMix64 finaliser: a bijective 64-bit mix, used to turn (stream, index) into a seed.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A small PCG32 generator (O'Neill 2014), seeded per work item so that item k's numbers
/// depend only on (stream, k), never on which thread ran it.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
    increment: u64,
}

impl Rng {
    /// The generator for work item `index` of `stream` (e.g. stream = "photons of light pass
    /// 3", index = photon number).
    pub fn for_index(stream: u64, index: u64) -> Rng {
        let seed = mix64(stream ^ mix64(index.wrapping_add(0x9e37_79b9_7f4a_7c15)));
        let increment = (mix64(index ^ stream.rotate_left(17)) << 1) | 1;
        let mut rng = Rng { state: 0, increment };
        rng.next_u32();
        rng.state = rng.state.wrapping_add(seed);
        rng.next_u32();
        rng
    }

    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(self.increment);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        xorshifted.rotate_right(rot)
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        // 24 random mantissa bits: exactly representable, strictly below 1.
        (self.next_u32() >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    #[inline]
    pub fn next_vec2(&mut self) -> Vec2 {
        Vec2::new(self.next_f32(), self.next_f32())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::{any, prop_assert, prop_assert_eq, prop_assume, proptest};

    #[test]
    fn radical_inverse_first_values() {
        assert_eq!(radical_inverse(2, 0), 0.0);
        assert_eq!(radical_inverse(2, 1), 0.5);
        assert_eq!(radical_inverse(2, 2), 0.25);
        assert_eq!(radical_inverse(2, 3), 0.75);
        assert_eq!(radical_inverse(2, 6), 0.375);
        assert!((radical_inverse(3, 1) - 1.0 / 3.0).abs() < 1e-15);
        assert!((radical_inverse(3, 5) - (2.0 / 3.0 + 1.0 / 9.0)).abs() < 1e-15);
    }

    proptest! {
        #[test]
        fn radical_inverse_in_unit_interval(base in 2u32..40, i in any::<u64>()) {
            let r = radical_inverse(base, i);
            prop_assert!((0.0..1.0).contains(&r));
        }

        #[test]
        fn radical_inverse_base2_matches_generic(i in 0u64..(1 << 40)) {
            let generic = {
                let mut r = 0.0f64;
                let mut f = 0.5;
                let mut b = i;
                while b > 0 { r += (b & 1) as f64 * f; f *= 0.5; b >>= 1; }
                r
            };
            prop_assert_eq!(radical_inverse(2, i), generic);
        }

        /// The first 2^k values of the base-2 sequence are a permutation of j / 2^k.
        #[test]
        fn radical_inverse_stratifies(k in 1u32..12) {
            let n = 1u64 << k;
            let mut seen: Vec<u64> = (0..n).map(|i| (radical_inverse(2, i) * n as f64) as u64).collect();
            seen.sort_unstable();
            prop_assert_eq!(seen, (0..n).collect::<Vec<_>>());
        }

        #[test]
        fn frame_is_orthonormal(x in -1.0f32..1.0, y in -1.0f32..1.0, z in -1.0f32..1.0) {
            let n = Vec3::new(x, y, z);
            prop_assume!(n.length() > 1e-3);
            let n = n.normalize();
            let f = Frame::from_normal(n);
            prop_assert!((f.tangent.length() - 1.0).abs() < 1e-4);
            prop_assert!((f.bitangent.length() - 1.0).abs() < 1e-4);
            prop_assert!(f.tangent.dot(n).abs() < 1e-4);
            prop_assert!(f.bitangent.dot(n).abs() < 1e-4);
            prop_assert!(f.tangent.dot(f.bitangent).abs() < 1e-4);
            let v = Vec3::new(0.3, -0.5, 0.8);
            prop_assert!((f.to_local(f.to_world(v)) - v).length() < 1e-4);
        }

        #[test]
        fn gather_directions_unit_and_in_hemisphere(n in 1u32..2000, rotation in 0.0f32..1.0) {
            for offset in [GatherOffset::Paper, GatherOffset::Midpoint] {
                for i in 0..n {
                    let d = gather_direction_local(i, n, offset, rotation);
                    prop_assert!(d.is_finite());
                    prop_assert!((d.length() - 1.0).abs() < 1e-5);
                    prop_assert!(d.z >= 0.0);
                }
            }
        }
    }

    /// Cosine-distributed directions have E[cos θ] = ∫ cos θ · cos θ/π dω = 2/3.
    #[test]
    fn gather_directions_are_cosine_distributed() {
        for n in [200u32, 1000, 4096] {
            for offset in [GatherOffset::Paper, GatherOffset::Midpoint] {
                let mean_cos: f64 =
                    (0..n).map(|i| gather_direction_local(i, n, offset, 0.0).z as f64).sum::<f64>() / n as f64;
                // Stratified in e0: the error of the mean is O(1/N).
                assert!((mean_cos - 2.0 / 3.0).abs() < 1.0 / n as f64, "n={n} {offset:?}: {mean_cos}");
            }
        }
        // E[cos² θ] = 1/2 checks the shape beyond the mean.
        let n = 4096;
        let mean_cos2: f64 =
            (0..n).map(|i| (gather_direction_local(i, n, GatherOffset::Midpoint, 0.0).z as f64).powi(2)).sum::<f64>()
                / n as f64;
        assert!((mean_cos2 - 0.5).abs() < 1e-3, "{mean_cos2}");
    }

    /// The paper's i = 0 ray lies exactly in the tangent plane.
    #[test]
    fn paper_gather_ray_zero_is_tangent() {
        let d = gather_direction_local(0, 200, GatherOffset::Paper, 0.0);
        assert_eq!(d.z, 0.0);
        assert_eq!(d, Vec3::new(1.0, 0.0, 0.0));
    }

    #[test]
    fn rng_depends_only_on_stream_and_index() {
        let a: Vec<u32> = (0..8).map(|_| 0).scan(Rng::for_index(7, 42), |r, _: u32| Some(r.next_u32())).collect();
        let b: Vec<u32> = (0..8).map(|_| 0).scan(Rng::for_index(7, 42), |r, _: u32| Some(r.next_u32())).collect();
        let c: Vec<u32> = (0..8).map(|_| 0).scan(Rng::for_index(7, 43), |r, _: u32| Some(r.next_u32())).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mut r = Rng::for_index(1, 2);
        let mean: f64 = (0..100_000).map(|_| r.next_f32() as f64).sum::<f64>() / 100_000.0;
        assert!((mean - 0.5).abs() < 0.005);
    }

    #[test]
    fn sampling_warps_stay_in_domain() {
        let mut r = Rng::for_index(3, 3);
        for _ in 0..10_000 {
            let u = r.next_vec2();
            assert!((uniform_sphere(u).length() - 1.0).abs() < 1e-5);
            assert!(cosine_hemisphere(u).z >= 0.0);
            let b = uniform_triangle(u);
            assert!(b.x >= 0.0 && b.y >= 0.0 && b.x + b.y <= 1.0 + 1e-6);
            assert!(concentric_disk(u).length() <= 1.0 + 1e-5);
            assert!(uniform_cone(u, 0.5).z >= 0.5 - 1e-6);
        }
    }
}
