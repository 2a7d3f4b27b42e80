//! Irradiance sample points: where a relight evaluates the photon map on behalf of the hit
//! records near it.
//!
//! Hit records are visited in (cache point, ray) order; each lands in a key (the cube of
//! side `spacing` containing it, and which of the six axis directions its normal — turned
//! towards the cache point — is closest to). The first hit in a key becomes that key's
//! sample point, and every hit in the key reads that sample. A hit is at most
//! `spacing·√3` from its sample; with `spacing` below the photon estimate's radius this adds
//! little blur to what the density estimate blurs anyway (measured in the cache bench).

use crate::point::{CachePoint, ChainRecord, HitRecord, SamplePoint};
use geometry::Scene;
use glam::{IVec3, Vec3};
use rayon::prelude::*;

fn normal_bucket(n: Vec3) -> u8 {
    let a = n.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    axis * 2 + (n[axis as usize] < 0.0) as u8
}

/// A sample's key: the cube of side `spacing` a hit lies in, and its normal's direction.
pub type SampleKey = (IVec3, u8);

/// Which sample serves each key.
pub type SampleKeys = ahash::AHashMap<SampleKey, u32>;

fn key(position: Vec3, normal: Vec3, spacing: f32) -> SampleKey {
    ((position / spacing).floor().as_ivec3(), normal_bucket(normal))
}

/// The keys of existing samples (each sample is the first hit of its key, so its own
/// position and normal give the key back).
pub fn sample_keys(samples: &[SamplePoint], spacing: f32) -> SampleKeys {
    samples.iter().enumerate().map(|(i, s)| (key(s.position(), s.normal(), spacing), i as u32)).collect()
}

/// Assigns each hit record its sample (`hit.sample`), creating samples for new keys.
pub fn assign_samples(
    scene: &Scene,
    points: &[CachePoint],
    hits: &mut [HitRecord],
    chains: &[ChainRecord],
    gather_rays: usize,
    spacing: f32,
) -> Vec<SamplePoint> {
    let mut samples = Vec::new();
    assign_samples_to(scene, points, hits, (0, chains), gather_rays, spacing, &mut SampleKeys::new(), &mut samples);
    samples
}

/// [`assign_samples`] continuing existing `samples` with their `keys`: new hits read
/// existing samples where their key has one. `chains` = (flat index of `hits[0]`, the chains
/// of these hits, sorted): a hit reached through mirrors or glass reads the side its chain
/// arrived on, any other the side facing its cache point.
#[allow(clippy::too_many_arguments)]
pub fn assign_samples_to(
    scene: &Scene,
    points: &[CachePoint],
    hits: &mut [HitRecord],
    chains: (u32, &[ChainRecord]),
    gather_rays: usize,
    spacing: f32,
    keys: &mut SampleKeys,
    samples: &mut Vec<SamplePoint>,
) {
    let (first_hit, chains) = chains;
    // Each hit's key and the surface it reads (the bulk of the work) in parallel, a chunk at
    // a time (bounded memory); then the first hit of each key, in (point, ray) order, becomes
    // its sample.
    const CHUNK: usize = 1 << 16;
    for (c, chunk) in hits.chunks_mut(CHUNK).enumerate() {
        let keyed: Vec<Option<(SampleKey, Vec3, Vec3)>> = chunk
            .par_iter()
            .enumerate()
            .map(|(j, hit)| {
                if hit.is_miss() {
                    return None;
                }
                let j = c * CHUNK + j;
                let index = first_hit + j as u32;
                let point = &points[j / gather_rays];
                let (b1, b2) = hit.barycentrics();
                let at = scene.surface_point(hit.triangle, b1, b2);
                let front = match chains.binary_search_by_key(&index, |c| c.hit) {
                    Ok(c) => chains[c].front != 0,
                    Err(_) => at.geometric_normal.dot(point.position() - at.position) >= 0.0,
                };
                let normal = if front { at.geometric_normal } else { -at.geometric_normal };
                Some((key(at.position, normal, spacing), at.position, normal))
            })
            .collect();
        for (hit, keyed) in chunk.iter_mut().zip(keyed) {
            hit.sample = match keyed {
                None => HitRecord::MISS,
                Some((k, position, normal)) => *keys.entry(k).or_insert_with(|| {
                    samples.push(SamplePoint { position: position.to_array(), normal: normal.to_array() });
                    samples.len() as u32 - 1
                }),
            };
        }
    }
}
