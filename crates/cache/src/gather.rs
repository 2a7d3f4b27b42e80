//! Final gathering at a cache point: N gather rays in the paper's quasi-Monte Carlo
//! directions (docs/METHOD.md eqs. 1–6), recorded as hit records.

use crate::point::HitRecord;
use crate::ward::harmonic_mean_distance;
use geometry::Bvh;
use geometry::sampling::{Frame, GatherOffset, Rng, gather_direction_local};
use glam::Vec3;

/// How gather directions are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GatherPattern {
    /// N, the gather rays per cache point.
    pub n: u32,
    /// e0 = i/N (the paper's) or (i + ½)/N.
    pub offset: GatherOffset,
    /// Rotate φ of the pattern by a per-point random turn (decorrelates neighbouring points).
    pub rotate: bool,
}

/// Stream for per-point pattern rotations.
const ROTATION_STREAM: u64 = 0x6761_7468_6572; // "gather"

/// A point where gathering happens: position and normals turned to the gathered side.
#[derive(Clone, Copy, Debug)]
pub struct GatherSite {
    pub position: Vec3,
    /// Unit geometric normal on the gathered side.
    pub geometric_normal: Vec3,
    /// Unit shading normal on the gathered side (the hemisphere's axis).
    pub shading_normal: Vec3,
    /// The scene triangle under the point.
    pub triangle: u32,
}

/// The result of gathering: the hit records (sample fields still unset) and the raw
/// harmonic mean distance, m.
pub struct Gathered {
    pub hits: Vec<HitRecord>,
    pub harmonic_mean_distance: f32,
}

/// Traces the N gather rays at `site`. `seed` (the placement candidate's index) picks the
/// pattern rotation, so the same seed always traces the same rays.
pub fn gather(bvh: &Bvh, site: &GatherSite, pattern: &GatherPattern, seed: u32) -> Gathered {
    let rotation = if pattern.rotate { Rng::for_index(ROTATION_STREAM, seed as u64).next_f32() } else { 0.0 };
    let frame = Frame::from_normal(site.shading_normal);
    let ng = site.geometric_normal;
    let mut hits = Vec::with_capacity(pattern.n as usize);
    let mut distances = Vec::with_capacity(pattern.n as usize);
    for i in 0..pattern.n {
        let mut direction = frame.to_world(gather_direction_local(i, pattern.n, pattern.offset, rotation));
        // A direction above the shading hemisphere but below the geometric tangent plane
        // (possible where shading and geometric normals differ) is mirrored back above it.
        let below = direction.dot(ng);
        if below < 0.0 {
            direction -= 2.0 * below * ng;
        }
        let direction = direction.try_normalize().unwrap_or(site.shading_normal);
        // The paper's ray i = 0 lies in the tangent plane: spawn_ray offsets it to the
        // gathered side, so it neither hits its own surface nor produces a NaN.
        let ray = bvh.spawn_ray(site.position, ng, direction);
        match bvh.closest_hit(&ray) {
            Some(hit) => {
                hits.push(HitRecord::new(hit.triangle, hit.b1, hit.b2));
                distances.push(hit.t);
            }
            None => {
                hits.push(HitRecord::miss());
                distances.push(f32::INFINITY);
            }
        }
    }
    Gathered { hits, harmonic_mean_distance: harmonic_mean_distance(distances) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The grazing ray i = 0 on the floor of the Cornell box: finite, not a self-hit.
    #[test]
    fn grazing_gather_ray_is_handled() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let bvh = Bvh::build(&scene);
        let site = GatherSite {
            position: Vec3::new(0.3, 0.0, 0.3),
            geometric_normal: Vec3::Y,
            shading_normal: Vec3::Y,
            triangle: 0,
        };
        let pattern = GatherPattern { n: 64, offset: GatherOffset::Paper, rotate: false };
        let g = gather(&bvh, &site, &pattern, 0);
        assert_eq!(g.hits.len(), 64);
        // Floor triangles are 0 and 1: no gather ray hits the floor it leaves.
        assert!(g.hits.iter().all(|h| h.triangle > 1));
        assert!(g.harmonic_mean_distance.is_finite() && g.harmonic_mean_distance > 0.0);
    }
}
