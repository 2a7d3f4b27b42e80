//! The cache under moving objects: each cache point knows the gather rays it traced and where
//! they ended, so after a move only the rays the move can have changed are traced again.
//!
//! A gather ray of a point that did not move is re-traced when
//! - its record's hit is on a moved object (the hit is gone or elsewhere; a ray whose
//!   segment crossed the object without hitting it never met it);
//! - or its stored segment (origin to its first surface, or to infinity for a miss) meets a
//!   moved object's triangles at their new pose (it is blocked now): the segment is tested
//!   against the moved object's own BVH, for the rays whose line enters its new box, and the
//!   nearest hit there is the ray's new first surface (the record was the nearest of all that
//!   did not move, so it is what a trace would find: only a chain through mirrors or glass
//!   from it is traced);
//! - or its record does not tell its segment: it went through mirrors or glass (the record
//!   holds the chain's last surface, not its first), or, in a scene with specular surfaces,
//!   it is a miss (which may be a chain that left the scene).
//!
//! Every other ray meets exactly the surfaces it met before: nothing on its segment moved.
//! Its first surface's distance — needed for R_k — is the memo's (`Cache::first_distances`,
//! filled by every move for the points it touched; 4 bytes a hit record once filled) or
//! recomputed bit for bit by the watertight test on the recorded triangle, which the BVH ran
//! to find it.
//!
//! Points on a moved object move with it and gather again — but their sites and rays live in
//! the object's rest space ([`Cache::rest_site`], [`GatherRays::leaving`]), where the object's
//! triangles are tested too ([`Bvh::closest_hit_leaving`]), so each ray's hit on the object
//! itself is the same as before the move, bit for bit: taken from the record when the object
//! was the ray's first surface, else from the memo of own hits (`Cache::own_hits`, filled
//! by every gather on an object with a BVH group of its own), and only the rest of the scene
//! is traversed. The first move of an object after a bake learns what its points' records do
//! not tell (the rays that left it). Then R_k of every point that re-traced a ray, and
//! the candidate index follow; where the object came near, points around it now cover less
//! (smaller R_k), so where a surface near its old or new place was covered at the bake's
//! `a_pre` (when the first move began, at spots fixed for the cache's life) and is not any
//! more, points are placed as the bake places them; then the
//! irradiance samples follow. **Identity:** the result equals
//! [`Cache::regathered`] (all rays of all points traced again in the moved scene), bit for
//! bit, which the tests check after sequences of moves.
//!
//! Candidates are found by testing every stored segment, in parallel over points, a whole
//! point skipped when the moved boxes lie below its tangent plane (docs/CHOICES.md has the
//! measurements).

use crate::gather::{GatherRays, GatherSite, feature_length, own_code, own_hint};
use crate::{Cache, ChainRecord, HitRecord, harmonic_mean_distance, samples};
use geometry::bvh::{WatertightRay, intersect_triangle};
use geometry::{Bounds, Bvh, Hit, Pose, Ray, Scene};
use glam::{Vec3, Vec3A};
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
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MoveStats {
    /// The cache points on moved objects (their sites moved), ascending.
    pub moved_points: Vec<u32>,
    /// The gather rays made anew (flat indices, ascending; all those of moved points among
    /// them). With `moved_points`, what a [`crate::Lighting`] kept through the move must
    /// update ([`crate::Lighting::follow_cache_change`]).
    pub changed_rays: Vec<u32>,
    /// Finding the rays to trace again and tracing them, ms.
    pub retrace_ms: f64,
    /// Irradiance samples assigned anew, ms.
    pub samples_ms: f64,
    /// Candidate index and its packed blocks rebuilt, ms.
    pub index_ms: f64,
    /// Gather rays traced again (all rays of moved points, the candidates of the others).
    pub rays_retraced: usize,
    /// Of those, rays of moved points whose hit on their own object was known (kept from
    /// the record or the memo): only the rest of the scene was traversed for them.
    pub rays_own_known: usize,
    pub rays_total: usize,
    /// Cache points on moved objects (moved and gathered again).
    pub points_moved: usize,
    /// Other cache points with at least one ray traced again.
    pub points_touched: usize,
    /// Cache points placed where the move left the surfaces around the object sparser than
    /// the bake's threshold allows ([`Cache::follow_move`]; 0 from
    /// [`Cache::follow_move_only`], which leaves that to [`Cache::fill_lost_cover`]).
    pub points_added: usize,
    /// Placing them, or noting where to ([`Cache::follow_move_only`]), ms.
    pub densify_ms: f64,
}

/// A point's new rays: hit records (all N; those traced again without a sample yet),
/// chains (hit = flat index), own-object hits ([`crate::gather::Gathered::own`]), R_k; the
/// rays traced (flat indices), and how many of those were traced with their own-object hit
/// known.
struct Regathered {
    hits: Vec<HitRecord>,
    /// World distances to the first surfaces (all N).
    distances: Vec<f32>,
    chains: Vec<ChainRecord>,
    own: Vec<u32>,
    r0: f32,
    retraced_rays: Vec<u32>,
    own_known: usize,
}

/// What filling the cover a move lost did ([`Cache::fill_lost_cover`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CoverFill {
    /// Cache points placed.
    pub points_added: usize,
    /// Testing the spots and placing the points, ms.
    pub densify_ms: f64,
    /// Candidate index rebuilt after each round that placed points, ms.
    pub index_ms: f64,
    /// Irradiance samples renumbered, ms.
    pub samples_ms: f64,
}

impl Cache {
    /// Follows `moves` (already made in `scene` and `bvh`): [`Cache::follow_move_only`], then
    /// [`Cache::fill_lost_cover`]. A [`crate::Lighting`] of this cache must then follow
    /// ([`crate::Lighting::follow_cache_change`]; the photon map changed too).
    pub fn follow_move(&mut self, scene: &Scene, bvh: &Bvh, moves: &[ObjectMove]) -> MoveStats {
        let mut stats = self.follow_move_only(scene, bvh, moves);
        let fill = self.fill_lost_cover(scene, bvh);
        stats.points_added = fill.points_added;
        stats.densify_ms += fill.densify_ms;
        stats.index_ms += fill.index_ms;
        stats.samples_ms += fill.samples_ms;
        stats
    }

    /// Follows `moves` (already made in `scene` and `bvh`): moves the points on moved objects
    /// and gathers them again, re-traces the other points' gather rays the moves can have
    /// changed, and updates R_k, the irradiance samples and the candidate index. Where the
    /// moves left surfaces near the objects less covered than the bake's threshold, nothing
    /// is placed yet: the regions are noted for [`Cache::fill_lost_cover`], which a renderer
    /// runs once the objects are at rest (a drag then places points only where its last pose
    /// needs them). Until then the cache equals [`Cache::regathered`] all the same. A
    /// [`crate::Lighting`] of this cache must then follow
    /// ([`crate::Lighting::follow_cache_change`] with [`MoveStats::moved_points`] and
    /// [`MoveStats::changed_rays`]; the photon map changed too).
    pub fn follow_move_only(&mut self, scene: &Scene, bvh: &Bvh, moves: &[ObjectMove]) -> MoveStats {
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

        // Points on moved objects go with them: their rest-space sites carried to the new pose.
        for k in 0..self.points.len() {
            let object = scene.object_of(self.points[k].triangle);
            if moved_object[object] {
                let world = self.rest_site(scene, k).from_rest(scene);
                let point = &mut self.points[k];
                point.position = world.position.to_array();
                point.normal = world.shading_normal.to_array();
                stats.points_moved += 1;
            }
        }

        // Whether a triangle is on a moved object (the objects' triangles are ranges of ids).
        let moved_triangles: Vec<std::ops::Range<u32>> =
            moves.iter().map(|m| scene.objects()[m.object].triangles.clone()).collect();
        let on_moved = |t: u32| moved_triangles.iter().any(|r| r.contains(&t));
        let specular_misses = scene.has_specular();
        let params = self.placement_params();
        let table = params.pattern.local_directions();
        let unrotated = params.pattern.unrotated_directions();
        let cache = &*self;
        let regathered: Vec<Option<Regathered>> = (0..cache.points.len())
            .into_par_iter()
            .map(|k| {
                let point = &cache.points[k];
                let site = cache.rest_site(scene, k);
                let rays = GatherRays::leaving(scene, &site, &params.pattern, point.gather_seed, table.as_deref());
                let object = rays.object();
                let hits = &cache.hits[k * n..(k + 1) * n];
                let chains = cache.chains_of(k as u32);
                let first_hit = (k * n) as u32;
                let chained = |i: usize| chains.binary_search_by_key(&(first_hit + i as u32), |c| c.hit).is_ok();
                if moved_object[object] {
                    // Its rays are the same rays in its object's rest space, and so are their
                    // hits on the object itself: known from the record where the object was
                    // the ray's first surface, or from the memo; then only the rest of the
                    // scene is traversed.
                    let own = |i: usize| {
                        let hit = &hits[i];
                        if !chained(i) && !hit.is_miss() && scene.object_of(hit.triangle) == object {
                            Some(Some(hit.triangle))
                        } else {
                            own_hint(cache.own_hit(k * n + i))
                        }
                    };
                    return Some(regather_point(
                        scene,
                        bvh,
                        hits,
                        &rays,
                        &params,
                        first_hit,
                        |_| None,
                        |i| (Fate::Trace, own(i as usize)),
                    ));
                }
                let world_site = site.from_rest(scene);
                let reachable = boxes.iter().any(|b| above_plane(b, world_site.position, world_site.geometric_normal));
                if !reachable && chains.is_empty() && !(specular_misses && hits.iter().any(HitRecord::is_miss)) {
                    return None;
                }
                // The rays that can enter a moved object's new box: a cone test on the ball
                // around it (the rays' spawn offset added) before a ray is made.
                let offset = bvh.offset_distance(site.position);
                let balls: Vec<_> = new_boxes
                    .iter()
                    .map(|(_, b)| rays.ball_filter(b.center(), 0.5 * b.diagonal().length() + 2.0 * offset))
                    .collect();
                // The rays' own-object hits, which the move leaves as they are.
                let own = |i: usize| own_hint(cache.own_hit(k * n + i));
                // What becomes of ray i.
                let fate = |i: usize| -> Fate {
                    let hit = &hits[i];
                    if chained(i) || (hit.is_miss() && specular_misses) {
                        return Fate::Trace;
                    }
                    if !hit.is_miss() && on_moved(hit.triangle) {
                        return Fate::Trace;
                    }
                    // Blocked now? Only rays whose line enters a moved object's new box can be.
                    if !balls.iter().any(|ball| rays.may_enter(ball, i as u32, &unrotated)) {
                        return Fate::Keep;
                    }
                    let ray = rays.world_ray(bvh, i as u32);
                    let mut end = None;
                    // Nothing else on the ray changed, and its record is the nearest of all
                    // that did not move: the nearest of it and the moved objects' hits on
                    // the closed segment up to it (a new triangle exactly at the old hit's t
                    // may win the tie, to the lower triangle id) is what a trace finds.
                    let mut nearest: Option<Hit> = None;
                    for &(moved, ref b) in &new_boxes {
                        if b.ray_entry(&ray).is_none() {
                            continue;
                        }
                        let end = *end.get_or_insert_with(|| hit_t(scene, bvh, &rays, i as u32, hit));
                        let segment = Ray { t_max: geometry::bvh::tie_limit(end), ..ray };
                        match bvh.closest_hit_on_object(moved, &segment) {
                            None => return Fate::Trace,
                            Some(Some(h)) if nearest.is_none_or(|b| (h.t, h.triangle) < (b.t, b.triangle)) => {
                                nearest = Some(h)
                            }
                            Some(_) => {}
                        }
                    }
                    match (nearest, end) {
                        // Its own-object hit is reported as a trace would report it: the
                        // memo's for an object with a BVH group of its own (every gather on it
                        // fills the memo), none for the others.
                        (Some(h), Some(end)) if (h.t, h.triangle) < (end, hit.triangle) => {
                            if own(i).is_none() && bvh.has_group_of_its_own(object) {
                                Fate::Trace
                            } else {
                                Fate::First(h, ray)
                            }
                        }
                        _ => Fate::Keep,
                    }
                };
                let fates: Vec<Fate> = (0..n).map(fate).collect();
                if fates.iter().all(|f| matches!(f, Fate::Keep)) {
                    return None;
                }
                let known = |i: u32| cache.first_distance(k * n + i as usize);
                Some(regather_point(scene, bvh, hits, &rays, &params, first_hit, known, |i| {
                    let i = i as usize;
                    (fates[i], own(i))
                }))
            })
            .collect();

        // Splice the new rays in, point by point (chains stay sorted by hit index).
        let mut chains = Vec::with_capacity(self.chains.len());
        let mut changed = Vec::new();
        for (k, new) in regathered.into_iter().enumerate() {
            match new {
                None => chains.extend_from_slice(self.chains_of(k as u32)),
                Some(new) => {
                    self.hits[k * n..(k + 1) * n].copy_from_slice(&new.hits);
                    self.remember_own(k * n, &new.own);
                    self.remember_distances(k * n, &new.distances);
                    chains.extend(new.chains);
                    self.points[k].r_gathered = new.r0;
                    self.points[k].r0 = new.r0;
                    stats.rays_retraced += new.retraced_rays.len();
                    changed.extend(&new.retraced_rays);
                    if moved_object[scene.object_of(self.points[k].triangle)] {
                        stats.rays_own_known += new.own_known;
                        stats.moved_points.push(k as u32);
                    } else {
                        stats.points_touched += 1;
                    }
                }
            }
        }
        self.chains = chains;
        stats.retrace_ms = start.elapsed().as_secs_f64() * 1e3;

        // Where the object came near, the points around it now have smaller R_k and cover
        // less: where a surface near its old or new place was covered at the bake's a_pre
        // and is not now, points are to be placed as the bake places them (Ward's criterion
        // at a_pre), so the cache keeps the bake's density ([`Cache::fill_lost_cover`]).
        // "Covered" is tested at spots fixed for the cache's life, at the bake's density of
        // coverage samples, and "at the bake" means when the first move began: every later
        // fill compares with that, not with the pose before it (which made the result depend
        // on the path: a spot left a hole on the way out gained a point on the way back), so
        // a pose the object comes back to adds nothing. Spots on objects away from their rest
        // pose are left out: the points there move with them.
        let t = std::time::Instant::now();
        if self.densify_spots.is_none() {
            // The index and its packed blocks are still the ones from before the move, and
            // the spots kept lie on objects that did not move in it.
            let spots = crate::placement::area_spots_where(
                scene,
                self.params.coverage_samples as usize,
                DENSIFY_STREAM,
                |_| true,
            );
            let a_pre = self.params.a_pre;
            let at_rest = |t: u32| scene.objects()[scene.object_of(t)].at_rest();
            let kept: Vec<bool> =
                spots.par_iter().map(|s| at_rest(s.triangle) && self.covered(&s.site(scene), a_pre)).collect();
            self.densify_spots = Some(spots.into_iter().zip(kept).filter(|&(_, k)| k).map(|(s, _)| s).collect());
        }
        // Each moved object's box before its first move since the last fill: with its box
        // then, where it is not any more, and its box now, where it is (the poses in between
        // left nothing behind), it bounds where cover can be lost however long the drag.
        for m in moves {
            if !self.lost_cover_regions.iter().any(|&(o, _)| o == m.object) {
                self.lost_cover_regions.push((m.object, m.old_bounds));
            }
        }
        stats.densify_ms = t.elapsed().as_secs_f64() * 1e3;
        // All points, those added at render time too: the move changes radii anyway.
        self.clamp_to_neighbours(self.points.len());
        stats.index_ms = self.rebuild_index(scene);
        // The samples: found again from the records kept where few changed, else assigned
        // anew (the same result either way).
        stats.samples_ms = if 2 * changed.len() < self.hits.len() {
            self.reassign_samples(scene, &changed)
        } else {
            self.rebuild_samples(scene)
        };
        stats.changed_rays = changed;
        stats
    }

    /// Whether moves since the last [`Cache::fill_lost_cover`] left regions to look at.
    pub fn has_lost_cover(&self) -> bool {
        !self.lost_cover_regions.is_empty()
    }

    /// Places points where the moves since the last call left a surface near a moved
    /// object (where it was before them, or where it is) that was covered at the bake's `a_pre` when the first
    /// move began, and is not now — as the bake fills holes: the points placed clamp their
    /// neighbours' radii, which may uncover spots again, so a few rounds leave every spot
    /// covered, and coming back to this pose finds nothing to do. Then the irradiance
    /// samples are numbered as a bake numbers them. A [`crate::Lighting`] of this cache must
    /// then be made anew if points were added.
    pub fn fill_lost_cover(&mut self, scene: &Scene, bvh: &Bvh) -> CoverFill {
        let mut fill = CoverFill::default();
        if self.lost_cover_regions.is_empty() {
            return fill;
        }
        let t = std::time::Instant::now();
        let reach = self.placement_params().clamp.r_max;
        let regions: Vec<Bounds> = std::mem::take(&mut self.lost_cover_regions)
            .into_iter()
            .flat_map(|(o, before)| [before.grown(reach), scene.objects()[o].bounds.grown(reach)])
            .collect();
        let near = |t: u32| {
            let triangle = Bounds::from_points(scene.vertices(t));
            regions.iter().any(|r| r.overlaps(&triangle))
        };
        let at_rest = |t: u32| scene.objects()[scene.object_of(t)].at_rest();
        let spots = self.densify_spots.as_deref().unwrap_or_default();
        let sites: Vec<GatherSite> =
            spots.par_iter().filter(|s| near(s.triangle) && at_rest(s.triangle)).map(|s| s.site(scene)).collect();
        let a_pre = self.params.a_pre;
        for _ in 0..crate::FILL_ROUNDS {
            let lost: Vec<_> = sites.iter().filter(|site| !self.covered(site, a_pre)).copied().collect();
            let added = self.add_points_at(scene, bvh, &lost, usize::MAX, a_pre).added;
            if added == 0 {
                break;
            }
            fill.points_added += added;
            // The new points clamp their neighbours (the terms they add: the same radii as
            // clamping all points again), and the next round's coverage test needs the radii
            // that leaves. They only shrink, so the index's slots, made for the larger
            // spheres, still hold every point usable there: the packed radii are brought up
            // to date instead of rebuilding the index each round.
            let before: Vec<f32> = self.points.iter().map(|p| p.r0).collect();
            self.clamp_added_to_neighbours();
            if self.points.iter().zip(&before).all(|(p, &r)| p.r0 <= r) {
                crate::refresh_packed_radii(&self.points, &mut self.blocks, &mut self.extra);
            } else {
                fill.index_ms += self.rebuild_index(scene);
            }
            if !self.params.neighbour_clamping {
                break;
            }
        }
        if fill.points_added > 0 {
            fill.index_ms += self.rebuild_index(scene);
        }
        fill.densify_ms = t.elapsed().as_secs_f64() * 1e3 - fill.index_ms;
        if fill.points_added > 0 {
            // The new points' records read samples appended after the others: numbered by
            // first record again, as a bake numbers them.
            fill.samples_ms = self.reassign_samples(scene, &[]);
        }
        fill
    }

    /// The same cache points (those on moved objects as [`Cache::follow_move`] carried them)
    /// with every gather ray traced again in `scene`, R_k recomputed from them, the samples
    /// and the index rebuilt: what [`Cache::follow_move`] must equal.
    pub fn regathered(&self, scene: &Scene, bvh: &Bvh) -> Cache {
        let params = self.placement_params();
        let gathered: Vec<crate::gather::Gathered> = (0..self.points.len())
            .into_par_iter()
            .map(|k| {
                let seed = self.points[k].gather_seed;
                crate::gather::gather_at_rest(scene, bvh, &self.rest_site(scene, k), &params.pattern, seed)
            })
            .collect();
        let mut cache = self.clone();
        cache.hits.clear();
        cache.chains.clear();
        let mut own = Vec::with_capacity(self.hits.len());
        for (point, g) in cache.points.iter_mut().zip(gathered) {
            point.r_gathered = params.clamp.radius_of(&g);
            crate::placement::push_chains(&mut cache.chains, cache.hits.len() as u32, &g.chains);
            cache.hits.extend(g.hits);
            own.extend(g.own);
        }
        cache.own_hits = Vec::new();
        cache.first_distances = Vec::new();
        cache.remember_own(0, &own);
        // Clamped as far as this cache is (points added at render time since the last move
        // keep their gathered radius here too).
        cache.clamp_to_neighbours(self.clamped_points);
        cache.rebuild_samples(scene);
        cache.rebuild_index(scene);
        cache
    }

    /// R_k from the gathered radii: the first `upto` points clamped to one another's if the
    /// bake's parameters say so, the rest their gathered radius. The index must then be
    /// rebuilt.
    fn clamp_to_neighbours(&mut self, upto: usize) {
        let (clamped, rest) = self.points.split_at_mut(upto);
        crate::neighbours::clamp_points(clamped, self.params.neighbour_clamping);
        for p in rest {
            p.r0 = p.r_gathered;
        }
        self.clamped_points = upto;
    }

    /// [`Cache::clamp_to_neighbours`] of all points, from a cache whose first
    /// `clamped_points` are clamped among themselves: only the terms the others add are
    /// computed ([`crate::neighbours::clamp_added`]).
    fn clamp_added_to_neighbours(&mut self) {
        if self.params.neighbour_clamping {
            crate::neighbours::clamp_added(&mut self.points, self.clamped_points);
        } else {
            crate::neighbours::clamp_points(&mut self.points, false);
        }
        self.clamped_points = self.points.len();
    }

    /// The irradiance samples found again from the current ones, the records `changed` (flat
    /// indices, ascending) keyed anew ([`samples::reassign_samples`]: equal to assigning them
    /// all). Returns the ms it took.
    fn reassign_samples(&mut self, scene: &Scene, changed: &[u32]) -> f64 {
        let start = std::time::Instant::now();
        let n = self.params.gather_rays as usize;
        let grid = self.params.sample_grid(self.extent);
        let keys = self.sample_keys.get_or_insert_with(Default::default);
        samples::reassign_samples(
            scene,
            &self.points,
            &mut self.hits,
            &self.chains,
            n,
            grid,
            &mut self.samples,
            keys,
            changed,
        );
        start.elapsed().as_secs_f64() * 1e3
    }

    /// The irradiance samples of all hits, assigned as a bake assigns them. Returns the ms
    /// it took.
    fn rebuild_samples(&mut self, scene: &Scene) -> f64 {
        let start = std::time::Instant::now();
        let n = self.params.gather_rays as usize;
        let grid = self.params.sample_grid(self.extent);
        self.samples = samples::assign_samples(scene, &self.points, &mut self.hits, &self.chains, n, grid);
        self.sample_keys = None;
        start.elapsed().as_secs_f64() * 1e3
    }

    /// The candidate index and its packed blocks over every point, as a bake makes them
    /// (points added at render time are indexed like the others from now on). Returns the ms
    /// it took.
    fn rebuild_index(&mut self, scene: &Scene) -> f64 {
        let start = std::time::Instant::now();
        let index = crate::frozen_index(scene, &self.placement_params(), &self.points);
        let (blocks, block_offsets) = crate::pack(&self.points, &index);
        (self.index, self.blocks, self.block_offsets) = (index, blocks, block_offsets);
        self.extra = Vec::new();
        start.elapsed().as_secs_f64() * 1e3
    }
}

/// Stream of the surface samples where a move places new points.
const DENSIFY_STREAM: u64 = 0x0064_656e_7369_6679; // "densify"

/// What a move makes of one gather ray.
#[derive(Clone, Copy)]
enum Fate {
    /// It meets what it met: its record stays.
    Keep,
    /// Traced again.
    Trace,
    /// Its first surface is this hit on a moved object, found on the ray in the world (also
    /// given, as [`Bvh::closest_hit_leaving`] would have): only the rest of its path is
    /// traced, its own-object hit reported as given.
    First(Hit, Ray),
}

/// A point's rays made anew where `fate(i)` says so — traced, each with its own-object hit
/// if known ([`Bvh::closest_hit_leaving`]), or from a given first surface — the others kept
/// from `old` (its hit records), with their first surfaces' distances from `known` where it
/// knows them ([`Cache::first_distances`]); R_k from the first surfaces.
#[allow(clippy::too_many_arguments)]
fn regather_point(
    scene: &Scene,
    bvh: &Bvh,
    old: &[HitRecord],
    rays: &GatherRays,
    params: &crate::placement::PlacementParams,
    first_hit: u32,
    known: impl Fn(u32) -> Option<f32>,
    fate: impl Fn(u32) -> (Fate, Option<Option<u32>>),
) -> Regathered {
    let n = old.len();
    let mut new = Regathered {
        distances: Vec::new(),
        hits: Vec::with_capacity(n),
        chains: Vec::new(),
        own: Vec::with_capacity(n),
        r0: 0.0,
        retraced_rays: Vec::new(),
        own_known: 0,
    };
    let mut distances = Vec::with_capacity(n);
    for (i, hit) in old.iter().enumerate() {
        let (fate, own) = fate(i as u32);
        let traced = match fate {
            Fate::Keep => None,
            Fate::Trace => Some(rays.trace(scene, bvh, i as u32, own)),
            Fate::First(first, world) => Some(rays.traced_from(scene, bvh, i as u32, Some(first), world, own)),
        };
        if let Some(traced) = traced {
            distances.push(traced.first_distance);
            new.hits.push(traced.hit);
            new.chains.extend(traced.chain.map(|c| ChainRecord { hit: first_hit + c.hit, ..c }));
            new.own.push(own_code(traced.own));
            new.retraced_rays.push(first_hit + i as u32);
            new.own_known += own.is_some() as usize;
        } else {
            // Not a chain (those are re-traced): the record is its first surface, and it
            // still reads its sample.
            distances
                .push(known(i as u32).unwrap_or_else(|| rays.world_distance(hit_t(scene, bvh, rays, i as u32, hit))));
            new.hits.push(*hit);
            new.own.push(own_code(own));
        }
    }
    let harmonic_mean = harmonic_mean_distance(distances.iter().copied());
    let feature = match params.clamp.local_fraction {
        Some(_) => feature_length(scene, rays.site_triangle(), &new.hits, &distances, harmonic_mean),
        None => f32::INFINITY, // not read: the lower clamp is r_min
    };
    new.r0 = params.clamp.radius(harmonic_mean, feature).0;
    new.distances = distances;
    new
}

/// The distance `t` along gather ray `i` of `rays` to the recorded hit's triangle: the
/// watertight test the BVH ran when it found it (the same ray, the same vertices: the same
/// bits) — in the rest space of the rays' own object for a hit on it, else in the world.
/// Infinite for a miss, or a triangle not hit again (it moved: such rays are re-traced
/// before asking).
fn hit_t(scene: &Scene, bvh: &Bvh, rays: &GatherRays, i: u32, hit: &HitRecord) -> f32 {
    if hit.is_miss() {
        return f32::INFINITY;
    }
    let found = if scene.object_of(hit.triangle) == rays.object() {
        let ray = rays.ray(bvh, i);
        WatertightRay::new(&ray).intersect(&scene.rest_vertices(hit.triangle).map(Vec3A::from), ray.t_max).map(|h| h.0)
    } else {
        intersect_triangle(scene, &rays.world_ray(bvh, i), hit.triangle).map(|h| h.t)
    };
    found.unwrap_or(f32::INFINITY)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_below_the_plane_are_out_of_reach() {
        let b = Bounds { min: Vec3::new(-1.0, -2.0, -1.0), max: Vec3::new(1.0, -1.0, 1.0) };
        assert!(!above_plane(&b, Vec3::ZERO, Vec3::Y));
        assert!(above_plane(&b, Vec3::ZERO, -Vec3::Y));
        assert!(above_plane(&b, Vec3::new(0.0, -1.5, 0.0), Vec3::Y));
    }
}
