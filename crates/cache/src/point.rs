//! The cache's plain data: cache points, hit records, irradiance sample points. All are
//! `#[repr(C)]` and `Pod`, so the baked file stores them as byte blobs (`docs/FORMAT.md`).

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

/// One gather ray's record of what it hit: everything a relight needs, in 12 bytes.
///
/// Layout (little-endian): `triangle: u32` (scene triangle, or [`HitRecord::MISS`]),
/// `b1, b2: u16` (barycentric weights of vertices 1 and 2, in units of 1/65535),
/// `sample: u32` (the irradiance sample point whose irradiance this hit reads; see
/// [`SamplePoint`]). Position, shading normal, albedo and texture lookup follow from
/// (triangle, b1, b2) and the scene.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct HitRecord {
    pub triangle: u32,
    pub b1: u16,
    pub b2: u16,
    pub sample: u32,
}

const _: () = assert!(std::mem::size_of::<HitRecord>() == 12);

impl HitRecord {
    /// Marker of a triangle/sample field for a gather ray that left the scene.
    pub const MISS: u32 = u32::MAX;

    pub fn miss() -> HitRecord {
        HitRecord { triangle: Self::MISS, b1: 0, b2: 0, sample: Self::MISS }
    }

    pub fn is_miss(&self) -> bool {
        self.triangle == Self::MISS
    }

    /// Quantises barycentrics to 16 bits each (position error ≤ edge length / 65535).
    pub fn new(triangle: u32, b1: f32, b2: f32) -> HitRecord {
        let q = |b: f32| (b.clamp(0.0, 1.0) * 65535.0).round() as u16;
        HitRecord { triangle, b1: q(b1), b2: q(b2), sample: Self::MISS }
    }

    /// The barycentrics (b1, b2), with b1 + b2 ≤ 1.
    pub fn barycentrics(&self) -> (f32, f32) {
        let b1 = self.b1 as f32 / 65535.0;
        let b2 = (self.b2 as f32 / 65535.0).min(1.0 - b1);
        (b1, b2)
    }
}

/// A gather ray that reached its hit through mirrors and glass: the hit record holds the first
/// diffuse surface at the chain's end, this record what the chain did on the way. Only such
/// rays have one (a scene without specular surfaces has none), sorted by `hit`.
///
/// The chain depends on geometry and materials only (glass chooses reflection or refraction
/// by a number drawn from the ray's index, with the Fresnel probability), so a relight reads
/// it as it reads the hit: the relight identity holds through it.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ChainRecord {
    /// The hit record's index in the cache's flat array (point k's ray i: k·N + i).
    pub hit: u32,
    /// Product of the specular reflectances along the chain (a mirror's albedo; glass's
    /// albedo, its Fresnel choice weighing 1), linear RGB: the hit's radiance times this is
    /// what arrives at the cache point.
    pub throughput: [f32; 3],
    /// 1 when the chain's last segment arrived on the side the hit triangle's geometric
    /// normal points to, 0 from behind: the side whose irradiance the hit reads.
    pub front: u32,
}

const _: () = assert!(std::mem::size_of::<ChainRecord>() == 20);

impl ChainRecord {
    pub fn throughput(&self) -> Vec3 {
        Vec3::from(self.throughput)
    }
}

/// A cache point: the paper's struct without the lighting-dependent fields. Irradiance and
/// the "relit for the current lights" flag live in [`crate::Lighting`], so a point never
/// changes once made (render-time hole filling only appends points; only the bake and a
/// move clamp R_k to the neighbours') and one cache can be lit by several light
/// configurations.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct CachePoint {
    /// m.
    pub position: [f32; 3],
    /// Unit shading normal, turned to the side the point was placed from.
    pub normal: [f32; 3],
    /// R_k, m: `r_gathered`, lowered to no more than any other point's `r_gathered` plus
    /// their distance ([`crate::neighbours`]) where the bake's `neighbour_clamping` is on —
    /// by the bake and by moves, over all points; a point added at render time keeps its
    /// `r_gathered` (its neighbours theirs) until the next move.
    pub r0: f32,
    /// The harmonic mean distance of its gather rays, clamped to the bake's
    /// [r_min, r_max], m: R_k before neighbour clamping.
    pub r_gathered: f32,
    /// Seed of the per-point rotation of the gather pattern (the placement candidate's
    /// index), so a re-gather traces the same rays.
    pub gather_seed: u32,
    /// The scene triangle the point lies on.
    pub triangle: u32,
}

const _: () = assert!(std::mem::size_of::<CachePoint>() == 40);

impl CachePoint {
    pub fn position(&self) -> Vec3 {
        Vec3::from(self.position)
    }
    pub fn normal(&self) -> Vec3 {
        Vec3::from(self.normal)
    }
}

/// A point where the photon map's irradiance is evaluated on behalf of all hit records
/// nearby (Christensen's precomputed irradiance, at points fixed by the bake): a relight
/// evaluates each sample a relit cache point needs once, and each hit reads its sample.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct SamplePoint {
    /// m.
    pub position: [f32; 3],
    /// Unit geometric normal, turned to the side the gather rays arrived from.
    pub normal: [f32; 3],
    /// The level of its key's cube ([`crate::samples::SampleGrid`]): 0 the coarsest.
    pub level: u32,
}

impl SamplePoint {
    pub fn position(&self) -> Vec3 {
        Vec3::from(self.position)
    }
    pub fn normal(&self) -> Vec3 {
        Vec3::from(self.normal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::{prop_assert, proptest};

    proptest! {
        #[test]
        fn barycentric_quantisation_error(b1 in 0.0f32..1.0, b2 in 0.0f32..1.0) {
            let (b1, b2) = if b1 + b2 > 1.0 { (1.0 - b1, 1.0 - b2) } else { (b1, b2) };
            let (c1, c2) = HitRecord::new(0, b1, b2).barycentrics();
            prop_assert!((c1 - b1).abs() <= 1.0 / 65535.0 && (c2 - b2).abs() <= 1.0 / 65535.0 + 1e-6);
            prop_assert!(c1 + c2 <= 1.0);
        }
    }
}
