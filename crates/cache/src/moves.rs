//! The cache under moving objects: each cache point knows the gather rays it traced and where
//! they ended, so after a move only the rays the move can have changed are traced again.
//!
//! A gather ray of a point that did not move is re-traced when
//! - its record's hit is on a moved object (the hit is gone or elsewhere; a ray whose
//!   segment crossed the object without hitting it never met it);
//! - or its stored segment (origin to its first surface, or to infinity for a miss) meets a
//!   moved object's triangles at their new pose (it may be blocked now): the segment is
//!   tested against the moved object's own BVH, for the rays whose line enters its new box;
//! - or its record does not tell its segment: it went through mirrors or glass (the record
//!   holds the chain's last surface, not its first), or, in a scene with specular surfaces,
//!   it is a miss (which may be a chain that left the scene).
//!
//! Every other ray meets exactly the surfaces it met before: nothing on its segment moved.
//! Its first surface's distance — needed for R_k — is recomputed bit for bit by the
//! watertight test on the recorded triangle, which the BVH ran to find it. Points on a moved
//! object move with it and gather again. Then R_k of every point that re-traced a ray, and
//! the candidate index follow; where the object came near, points around it now cover less
//! (smaller R_k), so where a surface near its old or new place was covered at the bake's
//! `a_pre` and is not any more, points are placed as the bake places them; then the
//! irradiance samples follow. **Identity:** the result equals
//! [`Cache::regathered`] (all rays of all points traced again in the moved scene), bit for
//! bit, which the tests check after sequences of moves.
//!
//! Candidates are found by testing every stored segment, in parallel over points, a whole
//! point skipped when the moved boxes lie below its tangent plane (docs/CHOICES.md has the
//! measurements).

use crate::gather::{GatherRays, feature_length};
use crate::{Cache, CachePoint, ChainRecord, HitRecord, harmonic_mean_distance, point_site, samples};
use geometry::bvh::intersect_triangle;
use geometry::{Bounds, Bvh, Pose, Ray, Scene};
use glam::Vec3;
use rayon::prelude::*;

/// One object's move, as the cache needs to know it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectMove {
    pub object: usize,
    /// Its pose before and after.
    pub from: Pose,
    pub to: Pose,
    /// Its world box before and after.
    pub old_bounds: Bounds,
    pub new_bounds: Bounds,
}

/// What following a move did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MoveStats {
    /// Finding the rays to trace again and tracing them, ms.
    pub retrace_ms: f64,
    /// Irradiance samples assigned anew, ms.
    pub samples_ms: f64,
    /// Candidate index and its packed blocks rebuilt, ms.
    pub index_ms: f64,
    /// Gather rays traced again (all rays of moved points, the candidates of the others).
    pub rays_retraced: usize,
    pub rays_total: usize,
    /// Cache points on moved objects (moved and gathered again).
    pub points_moved: usize,
    /// Other cache points with at least one ray traced again.
    pub points_touched: usize,
    /// Cache points placed where the move left the surfaces around the object sparser than
    /// the bake's threshold allows.
    pub points_added: usize,
    /// Placing them, ms.
    pub densify_ms: f64,
}

/// A point's new rays: hit records (all N), chains (hit = flat index), R_k.
struct Regathered {
    hits: Vec<HitRecord>,
    chains: Vec<ChainRecord>,
    r0: f32,
    retraced: usize,
}

impl Cache {
    /// Follows `moves` (already made in `scene` and `bvh`): moves the points on moved objects
    /// and gathers them again, re-traces the other points' gather rays the moves can have
    /// changed, and updates R_k, the irradiance samples and the candidate index. A
    /// [`crate::Lighting`] of this cache must then be invalidated (the photon map changed
    /// too).
    pub fn follow_move(&mut self, scene: &Scene, bvh: &Bvh, moves: &[ObjectMove]) -> MoveStats {
        let start = std::time::Instant::now();
        let n = self.params.gather_rays as usize;
        let mut moved_object = vec![false; scene.objects().len()];
        for m in moves {
            moved_object[m.object] = true;
        }
        // Margins: the boxes grown by what a ray origin or a hit may be off by.
        let margin = 1e-5 * self.extent.max(scene.bounds().extent());
        let boxes: Vec<Bounds> =
            moves.iter().flat_map(|m| [m.old_bounds.grown(margin), m.new_bounds.grown(margin)]).collect();
        let new_boxes: Vec<(usize, Bounds)> = moves.iter().map(|m| (m.object, m.new_bounds.grown(margin))).collect();
        let mut stats = MoveStats { rays_total: self.hits.len(), ..Default::default() };

        // Points on moved objects go with them.
        for point in &mut self.points {
            let object = scene.object_of(point.triangle);
            if let Some(m) = moves.iter().rev().find(|m| m.object == object) {
                move_point(point, &m.from, &m.to);
                stats.points_moved += 1;
            }
        }

        let specular_misses = scene.has_specular();
        let params = self.placement_params();
        let table = params.pattern.local_directions();
        let cache = &*self;
        let regathered: Vec<Option<Regathered>> = (0..cache.points.len())
            .into_par_iter()
            .map(|k| {
                let point = &cache.points[k];
                let site = point_site(scene, point);
                let rays = GatherRays::with_table(&site, &params.pattern, point.gather_seed, table.as_deref());
                let hits = &cache.hits[k * n..(k + 1) * n];
                let chains = cache.chains_of(k as u32);
                let on_moved = moved_object[scene.object_of(point.triangle)];
                let reachable = on_moved || boxes.iter().any(|b| above_plane(b, site.position, site.geometric_normal));
                let first_hit = (k * n) as u32;
                let chained = |i: usize| chains.binary_search_by_key(&(first_hit + i as u32), |c| c.hit).is_ok();
                let distance = |ray: &Ray, hit: &HitRecord| {
                    if hit.is_miss() { f32::INFINITY } else { first_distance(scene, ray, hit) }
                };
                // Whether ray i must be traced again, and its first surface's distance if the
                // test needed it (kept for R_k).
                let stale = |i: usize, ray: &Ray| -> (bool, Option<f32>) {
                    let hit = &hits[i];
                    if chained(i) || (hit.is_miss() && specular_misses) {
                        return (true, None);
                    }
                    if !hit.is_miss() && moved_object[scene.object_of(hit.triangle)] {
                        return (true, None);
                    }
                    // Blocked now? Only rays whose line enters a moved object's new box can be.
                    let mut end = None;
                    let blocked = new_boxes.iter().any(|&(object, ref b)| {
                        if slab_entry(b, ray).is_none() {
                            return false;
                        }
                        let end = *end.get_or_insert_with(|| distance(ray, hit));
                        // The closed segment: a new triangle exactly at the old hit's t may win
                        // the tie.
                        let segment = Ray { t_max: end.next_up(), ..*ray };
                        bvh.occluded_by_object(object, &segment).unwrap_or(true)
                    });
                    (blocked, end)
                };
                let fates: Vec<(bool, Option<f32>)> = if on_moved {
                    vec![(true, None); n]
                } else if !reachable && chains.is_empty() && !(specular_misses && hits.iter().any(HitRecord::is_miss)) {
                    return None;
                } else {
                    (0..n).map(|i| stale(i, &rays.ray(bvh, i as u32))).collect()
                };
                if !fates.iter().any(|&(again, _)| again) {
                    return None;
                }
                let mut new_hits = Vec::with_capacity(n);
                let mut new_chains = Vec::new();
                let mut distances = Vec::with_capacity(n);
                let mut retraced = 0;
                for (i, &(again, end)) in fates.iter().enumerate() {
                    if again {
                        let traced = rays.trace(scene, bvh, i as u32);
                        distances.push(traced.first_distance);
                        new_hits.push(traced.hit);
                        new_chains.extend(traced.chain.map(|c| ChainRecord { hit: first_hit + c.hit, ..c }));
                        retraced += 1;
                    } else {
                        // Not a chain (those are re-traced): the record is its first surface.
                        let hit = hits[i];
                        distances.push(end.unwrap_or_else(|| distance(&rays.ray(bvh, i as u32), &hit)));
                        new_hits.push(HitRecord { sample: HitRecord::MISS, ..hit });
                    }
                }
                let harmonic_mean = harmonic_mean_distance(distances.iter().copied());
                let feature = feature_length(scene, point.triangle, &new_hits, &distances, harmonic_mean);
                let r0 = params.clamp.radius(harmonic_mean, feature).0;
                Some(Regathered { hits: new_hits, chains: new_chains, r0, retraced })
            })
            .collect();

        // Splice the new rays in, point by point (chains stay sorted by hit index).
        let mut chains = Vec::with_capacity(self.chains.len());
        for (k, new) in regathered.into_iter().enumerate() {
            match new {
                None => chains.extend_from_slice(self.chains_of(k as u32)),
                Some(new) => {
                    self.hits[k * n..(k + 1) * n].copy_from_slice(&new.hits);
                    chains.extend(new.chains);
                    self.points[k].r0 = new.r0;
                    stats.rays_retraced += new.retraced;
                    let on_moved = moves.iter().any(|m| m.object == scene.object_of(self.points[k].triangle));
                    stats.points_touched += !on_moved as usize;
                }
            }
        }
        self.chains = chains;
        stats.retrace_ms = start.elapsed().as_secs_f64() * 1e3;

        // Where the object came near, the points around it now have smaller R_k and cover
        // less: where a surface near its old or new place was covered at the bake's a_pre
        // before the move and is not now, points are placed as the bake places them (Ward's
        // criterion at a_pre), so the cache keeps the bake's density.
        let t = std::time::Instant::now();
        let reach = params.clamp.r_max;
        let regions: Vec<Bounds> =
            moves.iter().flat_map(|m| [m.old_bounds.grown(reach), m.new_bounds.grown(reach)]).collect();
        let near = |t: u32| regions.iter().any(|r| r.overlaps(&Bounds::from_points(scene.vertices(t))));
        let (mut near_area, mut total_area) = (0.0f64, 0.0f64);
        for t in 0..scene.n_triangles() as u32 {
            let area = scene.triangle_area(t) as f64;
            total_area += area;
            if near(t) {
                near_area += area;
            }
        }
        // The bake's density of coverage samples.
        let n_sites = (self.params.coverage_samples as f64 * near_area / total_area.max(f64::MIN_POSITIVE)).ceil();
        let sites = crate::placement::area_samples_where(scene, n_sites as usize, DENSIFY_STREAM, near);
        let a_pre = self.params.a_pre;
        // The index and its packed blocks are still the ones from before the move.
        let covered_before: Vec<bool> = sites.par_iter().map(|site| self.covered(site, a_pre)).collect();
        let densify_ms = t.elapsed().as_secs_f64() * 1e3;
        stats.index_ms = self.rebuild_index(scene);
        let t = std::time::Instant::now();
        let lost: Vec<_> = sites
            .iter()
            .zip(&covered_before)
            .filter(|&(site, &before)| before && !self.covered(site, a_pre))
            .map(|(site, _)| *site)
            .collect();
        stats.points_added = self.add_points_at(scene, bvh, &lost, usize::MAX, a_pre).added;
        stats.densify_ms = densify_ms + t.elapsed().as_secs_f64() * 1e3;
        if stats.points_added > 0 {
            stats.index_ms += self.rebuild_index(scene);
        }
        stats.samples_ms = self.rebuild_samples(scene);
        stats
    }

    /// The same cache points (those on moved objects as [`Cache::follow_move`] carried them)
    /// with every gather ray traced again in `scene`, R_k recomputed from them, the samples
    /// and the index rebuilt: what [`Cache::follow_move`] must equal.
    pub fn regathered(&self, scene: &Scene, bvh: &Bvh) -> Cache {
        let params = self.placement_params();
        let gathered: Vec<crate::gather::Gathered> = self
            .points
            .par_iter()
            .map(|point| {
                crate::gather::gather(scene, bvh, &point_site(scene, point), &params.pattern, point.gather_seed)
            })
            .collect();
        let mut cache = self.clone();
        cache.hits.clear();
        cache.chains.clear();
        for (point, g) in cache.points.iter_mut().zip(gathered) {
            point.r0 = params.clamp.radius_of(&g);
            crate::placement::push_chains(&mut cache.chains, cache.hits.len() as u32, &g.chains);
            cache.hits.extend(g.hits);
        }
        cache.rebuild_samples(scene);
        cache.rebuild_index(scene);
        cache
    }

    /// The irradiance samples of all hits, assigned as a bake assigns them. Returns the ms
    /// it took.
    fn rebuild_samples(&mut self, scene: &Scene) -> f64 {
        let start = std::time::Instant::now();
        let n = self.params.gather_rays as usize;
        let spacing = self.params.sample_spacing_fraction * self.extent;
        self.samples = samples::assign_samples(scene, &self.points, &mut self.hits, &self.chains, n, spacing);
        self.sample_keys = None;
        start.elapsed().as_secs_f64() * 1e3
    }

    /// The candidate index and its packed blocks over every point, as a bake makes them
    /// (points added at render time are indexed like the others from now on). Returns the ms
    /// it took.
    fn rebuild_index(&mut self, scene: &Scene) -> f64 {
        let start = std::time::Instant::now();
        let params = self.placement_params();
        let mut index = crate::empty_index(scene, &params);
        for (id, p) in self.points.iter().enumerate() {
            index.insert(id as u32, p.position(), params.a_render * p.r0);
        }
        let index = index.freeze();
        let (blocks, block_offsets) = crate::pack(&self.points, &index);
        (self.index, self.blocks, self.block_offsets) = (index, blocks, block_offsets);
        self.extra = Vec::new();
        start.elapsed().as_secs_f64() * 1e3
    }
}

/// Stream of the surface samples where a move places new points.
const DENSIFY_STREAM: u64 = 0x0064_656e_7369_6679; // "densify"

/// Carries a cache point with its object from pose `from` to pose `to`.
fn move_point(point: &mut CachePoint, from: &Pose, to: &Pose) {
    let local = from.inverse_transform_point(point.position());
    point.position = to.transform_point(local).to_array();
    let normal = to.rotation * (from.rotation.inverse() * point.normal());
    point.normal = normal.normalize_or_zero().to_array();
}

/// The distance along `ray` to the recorded hit's triangle: the watertight test the BVH ran
/// when it found it (the same ray, the same vertices: the same bits).
fn first_distance(scene: &Scene, ray: &Ray, hit: &HitRecord) -> f32 {
    intersect_triangle(scene, ray, hit.triangle).map_or(
        // Not hit again (the triangle moved: such rays are re-traced before asking).
        f32::INFINITY,
        |h| h.t,
    )
}

/// Whether any corner of the box lies on the front side of the plane through `p` with
/// normal `n` (else no ray leaving the plane's front side can reach the box).
fn above_plane(b: &Bounds, p: Vec3, n: Vec3) -> bool {
    if b.is_empty() {
        return false;
    }
    // The corner furthest along n.
    let corner = Vec3::select(n.cmpge(Vec3::ZERO), b.max, b.min);
    (corner - p).dot(n) >= 0.0
}

/// Where the ray enters the (closed) box, `t ≥ 0`, if it does.
fn slab_entry(b: &Bounds, ray: &Ray) -> Option<f32> {
    if b.is_empty() {
        return None;
    }
    let inv = ray.direction.recip();
    let t0 = (b.min - ray.origin) * inv;
    let t1 = (b.max - ray.origin) * inv;
    // NaN (0 · ∞ for an origin on a slab face, parallel ray) counts as inside that slab.
    let near = t0.min(t1);
    let far = t0.max(t1);
    let near = [near.x, near.y, near.z].into_iter().filter(|t| !t.is_nan()).fold(0.0f32, f32::max);
    let far = [far.x, far.y, far.z].into_iter().filter(|t| !t.is_nan()).fold(f32::INFINITY, f32::min);
    (near <= far).then_some(near)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slab_entry_finds_the_box() {
        let b = Bounds { min: Vec3::splat(1.0), max: Vec3::splat(2.0) };
        let ray = Ray::new(Vec3::ZERO, Vec3::ONE.normalize(), f32::INFINITY);
        assert!((slab_entry(&b, &ray).unwrap() - 3f32.sqrt()).abs() < 1e-5);
        let away = Ray::new(Vec3::ZERO, -Vec3::ONE.normalize(), f32::INFINITY);
        assert_eq!(slab_entry(&b, &away), None);
        // Axis-parallel, inside two slabs.
        let along = Ray::new(Vec3::new(0.0, 1.5, 1.5), Vec3::X, f32::INFINITY);
        assert!((slab_entry(&b, &along).unwrap() - 1.0).abs() < 1e-6);
        let beside = Ray::new(Vec3::new(0.0, 2.5, 1.5), Vec3::X, f32::INFINITY);
        assert_eq!(slab_entry(&b, &beside), None);
        // From inside: at 0.
        let inside = Ray::new(Vec3::splat(1.5), Vec3::Y, f32::INFINITY);
        assert_eq!(slab_entry(&b, &inside), Some(0.0));
    }

    #[test]
    fn boxes_below_the_plane_are_out_of_reach() {
        let b = Bounds { min: Vec3::new(-1.0, -2.0, -1.0), max: Vec3::new(1.0, -1.0, 1.0) };
        assert!(!above_plane(&b, Vec3::ZERO, Vec3::Y));
        assert!(above_plane(&b, Vec3::ZERO, -Vec3::Y));
        assert!(above_plane(&b, Vec3::new(0.0, -1.5, 0.0), Vec3::Y));
    }
}
