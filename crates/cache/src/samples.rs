//! Irradiance sample points: where a relight evaluates the photon map on behalf of the hit
//! records near it.
//!
//! Hit records are visited in (cache point, ray) order; each lands in a key (the cube of
//! side `spacing` containing it, and which of the six axis directions its normal — turned
//! towards the cache point — is closest to). The first hit in a key becomes that key's
//! sample point, and every hit in the key reads that sample. A hit is at most
//! `spacing·√3` from its sample; with `spacing` below the photon estimate's radius this adds
//! little blur to what the density estimate blurs anyway (measured in the cache bench).

use crate::point::{CachePoint, HitRecord, SamplePoint};
use geometry::Scene;
use glam::{IVec3, Vec3};
use std::collections::HashMap;

fn normal_bucket(n: Vec3) -> u8 {
    let a = n.abs();
    let axis = if a.x >= a.y && a.x >= a.z { 0 } else if a.y >= a.z { 1 } else { 2 };
    axis * 2 + (n[axis as usize] < 0.0) as u8
}

/// Assigns each hit record its sample (`hit.sample`) and returns the sample points.
pub fn assign_samples(scene: &Scene, points: &[CachePoint], hits: &mut [HitRecord], gather_rays: usize, spacing: f32) -> Vec<SamplePoint> {
    let mut keys: HashMap<(IVec3, u8), u32> = HashMap::new();
    let mut samples = Vec::new();
    for (point, point_hits) in points.iter().zip(hits.chunks_mut(gather_rays)) {
        for hit in point_hits.iter_mut() {
            if hit.is_miss() {
                hit.sample = HitRecord::MISS;
                continue;
            }
            let (b1, b2) = hit.barycentrics();
            let at = scene.surface_point(hit.triangle, b1, b2);
            let towards = point.position() - at.position;
            let normal = if at.geometric_normal.dot(towards) >= 0.0 { at.geometric_normal } else { -at.geometric_normal };
            let key = ((at.position / spacing).floor().as_ivec3(), normal_bucket(normal));
            hit.sample = *keys.entry(key).or_insert_with(|| {
                samples.push(SamplePoint { position: at.position.to_array(), normal: normal.to_array() });
                samples.len() as u32 - 1
            });
        }
    }
    samples
}
