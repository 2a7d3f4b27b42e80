//! Placing cache points over the whole scene (paper sec. 3.3, fig. 4), deterministically and
//! in parallel.
//!
//! Seed points e_i in free space shoot rays over the whole sphere; each ray continues through
//! every surface it meets until it leaves the scene, and every crossing is a *candidate*
//! (on the side the ray arrives from: front faces, and both faces of double-sided
//! materials; never specular surfaces, which have no diffuse irradiance to cache).
//! Candidates are processed in a fixed order, in batches:
//! 1. in parallel, test each candidate against the points accepted so far (Ward's criterion
//!    at a_pre);
//! 2. in parallel, final-gather at every candidate not covered;
//! 3. in order, accept a gathered candidate unless a point accepted earlier in the batch now
//!    covers it.
//!
//! Batch boundaries are fixed, so the result does not depend on the thread count; the
//! price is the occasional gather thrown away in step 3 (counted in the report).

use crate::gather::{GatherPattern, GatherSite, Gathered, gather};
use crate::index::GrowingIndex;
use crate::point::{CachePoint, ChainRecord, HitRecord};
use crate::ward::usable_weight;
use geometry::sampling::{Rng, radical_inverse, uniform_sphere};
use geometry::{Bvh, Ray, Scene, Specular};
use glam::{Vec2, Vec3};
use rayon::prelude::*;

/// A surface point where a cache point may be made.
#[derive(Clone, Copy, Debug)]
pub struct Candidate {
    pub site: GatherSite,
    /// Stable identity (its position in the candidate order): seeds the gather pattern.
    pub seed: u32,
}

/// The side of a surface a ray arriving along `direction` sees, if a cache point may be
/// placed there.
pub fn candidate_site(scene: &Scene, triangle: u32, b1: f32, b2: f32, direction: Vec3) -> Option<GatherSite> {
    let material = scene.material(triangle);
    if material.specular != Specular::None {
        return None;
    }
    let point = scene.surface_point(triangle, b1, b2);
    let front = point.geometric_normal.dot(direction) < 0.0;
    if !front && !material.double_sided {
        return None;
    }
    let sign = if front { 1.0 } else { -1.0 };
    Some(GatherSite {
        position: point.position,
        geometric_normal: point.geometric_normal * sign,
        shading_normal: point.shading_normal * sign,
        triangle,
    })
}

/// Whether a point inside the bounds is in free space: fewer than half of 14 probe rays
/// (axes and diagonals) first meet the back of a single-sided surface, and at least one
/// meets anything.
pub fn is_free_space(scene: &Scene, bvh: &Bvh, p: Vec3) -> bool {
    let mut directions: Vec<Vec3> = vec![Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0f32, 1.0] {
                directions.push(Vec3::new(sx, sy, sz).normalize());
            }
        }
    }
    let (mut hits, mut inside) = (0, 0);
    for d in directions {
        if let Some(hit) = bvh.closest_hit(&Ray::new(p, d, f32::INFINITY)) {
            hits += 1;
            let material = scene.material(hit.triangle);
            if !material.double_sided && scene.geometric_normal(hit.triangle).dot(d) > 0.0 {
                inside += 1;
            }
        }
    }
    hits > 0 && 2 * inside < hits
}

/// `count` seed points in free space: a Halton sequence over the central 80% of the bounds,
/// keeping the points that pass [`is_free_space`].
pub fn automatic_seed_points(scene: &Scene, bvh: &Bvh, count: usize) -> Vec<Vec3> {
    let b = scene.bounds();
    let lo = b.min + 0.1 * b.diagonal();
    let size = 0.8 * b.diagonal();
    (1..=64 * count as u64)
        .map(|i| {
            lo + size
                * Vec3::new(radical_inverse(2, i) as f32, radical_inverse(3, i) as f32, radical_inverse(5, i) as f32)
        })
        .filter(|&p| is_free_space(scene, bvh, p))
        .take(count)
        .collect()
}

/// Every surface crossing of `rays_per_seed` rays from each seed point, in (seed, ray,
/// crossing) order. Ray directions are a Halton (2, 3) pattern over the sphere, rotated per
/// seed.
pub fn placement_candidates(scene: &Scene, bvh: &Bvh, seeds: &[Vec3], rays_per_seed: u32) -> Vec<Candidate> {
    let per_ray: Vec<Vec<GatherSite>> = (0..seeds.len() * rays_per_seed as usize)
        .into_par_iter()
        .map(|r| {
            let (s, j) = (r / rays_per_seed as usize, r % rays_per_seed as usize);
            let rotation = Rng::for_index(0x5eed, s as u64).next_vec2();
            let u =
                Vec2::new(radical_inverse(2, j as u64 + 1) as f32, radical_inverse(3, j as u64 + 1) as f32) + rotation;
            let direction = uniform_sphere(u.fract());
            let mut ray = Ray::new(seeds[s], direction, f32::INFINITY);
            let mut sites = Vec::new();
            // Through every surface until the ray leaves the scene (bounded for safety).
            for _ in 0..256 {
                let Some(hit) = bvh.closest_hit(&ray) else { break };
                let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
                if let Some(site) = candidate_site(scene, hit.triangle, hit.b1, hit.b2, direction) {
                    sites.push(site);
                }
                ray = bvh.spawn_ray(point.position, point.geometric_normal, direction);
            }
            sites
        })
        .collect();
    per_ray.into_iter().flatten().enumerate().map(|(i, site)| Candidate { site, seed: i as u32 }).collect()
}

/// What placement needs to know.
#[derive(Clone, Copy, Debug)]
pub struct PlacementParams {
    pub pattern: GatherPattern,
    /// Ward's threshold for "can be interpolated" during placement.
    pub a_pre: f32,
    /// The render threshold: sets the candidate lists' reach (a_render · R_k).
    pub a_render: f32,
    pub clamp: RadiusClamp,
    /// R_k clamped to the neighbours' ([`crate::neighbours`]).
    pub neighbour_clamping: bool,
}

/// How R_k follows from a point's gather: its harmonic mean distance clamped to
/// [lower, r_max]. The upper clamp is the scene's (open space is as open as the room is
/// large); the lower one, which stops the points from crowding ever closer into concave
/// corners, is either the scene's too (r_min = r_min_fraction × scene extent, the paper's)
/// or **local**: r_min_fraction × the point's [`crate::gather::feature_length`] (the
/// smallest object that makes its R_k small), never above r_min nor below
/// r_min / [`FEATURE_RANGE`]. With local clamps the cache around an object is the same in
/// a small box and in a large hall.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadiusClamp {
    /// The lower clamp at the scene's scale, m: the largest lower clamp (and the scale of
    /// the candidate index's voxels).
    pub r_min: f32,
    /// r_min_fraction when the lower clamp follows the local features.
    pub local_fraction: Option<f32>,
    /// m.
    pub r_max: f32,
}

/// The smallest local lower clamp is the scene's divided by this: a budget guard for scenes
/// cut into many tiny objects.
pub const FEATURE_RANGE: f32 = 64.0;

/// Which clamp, if any, set a point's R_k.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clamped {
    No,
    /// Raised to the lower clamp (a concave corner, a contact).
    Min,
    /// Lowered to r_max (open space).
    Max,
}

impl RadiusClamp {
    /// The smallest lower clamp any point can have, m.
    pub fn smallest_lower(&self) -> f32 {
        if self.local_fraction.is_some() { self.r_min / FEATURE_RANGE } else { self.r_min }
    }

    /// The lower clamp of a point whose features are `feature_length` m large.
    pub fn lower(&self, feature_length: f32) -> f32 {
        match self.local_fraction {
            Some(fraction) => (fraction * feature_length).clamp(self.smallest_lower(), self.r_min),
            None => self.r_min,
        }
    }

    /// R_k, m, and which clamp set it.
    pub fn radius(&self, harmonic_mean_distance: f32, feature_length: f32) -> (f32, Clamped) {
        let lower = self.lower(feature_length);
        if harmonic_mean_distance < lower {
            (lower, Clamped::Min)
        } else if harmonic_mean_distance > self.r_max {
            (self.r_max, Clamped::Max)
        } else {
            (harmonic_mean_distance, Clamped::No)
        }
    }

    /// R_k of a gather.
    pub fn radius_of(&self, gathered: &Gathered) -> f32 {
        self.radius(gathered.harmonic_mean_distance, gathered.feature_length).0
    }
}

/// Counters of a placement run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlacementCounts {
    pub candidates: u64,
    /// Final gathers traced (accepted or thrown away).
    pub gathers: u64,
    /// Gathers thrown away because a point accepted earlier in the same batch covered them.
    pub discarded_gathers: u64,
    /// Points whose R_k was raised to its lower clamp (concave corners, contacts) or lowered
    /// to r_max (open space).
    pub clamped_min: u64,
    pub clamped_max: u64,
}

/// The growing cache during placement: points, their hit records (N each), the index.
pub struct Placement<'a> {
    pub params: PlacementParams,
    pub points: Vec<CachePoint>,
    /// Their gather sites in their objects' rest spaces.
    pub rest_sites: Vec<crate::RestSite>,
    pub hits: Vec<HitRecord>,
    /// The specular chains of the hits, sorted by hit index.
    pub chains: Vec<ChainRecord>,
    pub index: GrowingIndex,
    pub counts: PlacementCounts,
    scene: &'a Scene,
    bvh: &'a Bvh,
}

/// Appends the chains of one gathered point whose hit records start at `first_hit`.
pub fn push_chains(chains: &mut Vec<ChainRecord>, first_hit: u32, gathered: &[ChainRecord]) {
    chains.extend(gathered.iter().map(|c| ChainRecord { hit: first_hit + c.hit, ..*c }));
}

/// Candidates per batch: fixed, so results do not depend on the thread count.
const BATCH: usize = 256;

impl<'a> Placement<'a> {
    pub fn new(scene: &'a Scene, bvh: &'a Bvh, params: PlacementParams, index: GrowingIndex) -> Placement<'a> {
        Placement {
            params,
            points: Vec::new(),
            rest_sites: Vec::new(),
            hits: Vec::new(),
            chains: Vec::new(),
            index,
            counts: PlacementCounts::default(),
            scene,
            bvh,
        }
    }

    /// Whether some accepted point is usable at the site with threshold `a`.
    pub fn covered(&self, site: &GatherSite, a: f32) -> bool {
        self.index.candidates(site.position).iter().any(|&k| {
            let point = &self.points[k as usize];
            usable_weight(site.position, site.shading_normal, point.position(), point.normal(), point.r0, a).is_some()
        })
    }

    /// Runs the batch procedure over `candidates` (in order) with Ward's threshold `a_pre`.
    /// `progress(done, total)` is called after each batch.
    pub fn run(&mut self, candidates: &[Candidate], progress: &(dyn Fn(usize, usize) + Sync)) {
        self.run_at(candidates, self.params.a_pre, progress)
    }

    /// [`Placement::run`] with threshold `a_pre` (the render threshold places only the points
    /// a frame would add).
    pub fn run_at(&mut self, candidates: &[Candidate], a_pre: f32, progress: &(dyn Fn(usize, usize) + Sync)) {
        self.counts.candidates += candidates.len() as u64;
        for (b, batch) in candidates.chunks(BATCH).enumerate() {
            let uncovered: Vec<&Candidate> = {
                let flags: Vec<bool> = batch.par_iter().map(|c| !self.covered(&c.site, a_pre)).collect();
                batch.iter().zip(flags).filter(|(_, f)| *f).map(|(c, _)| c).collect()
            };
            let gathered: Vec<_> = uncovered
                .par_iter()
                .map(|c| gather(self.scene, self.bvh, &c.site, &self.params.pattern, c.seed))
                .collect();
            self.counts.gathers += gathered.len() as u64;
            for (candidate, result) in uncovered.iter().zip(gathered) {
                // Points accepted earlier in this batch are in the index already.
                if self.covered(&candidate.site, a_pre) {
                    self.counts.discarded_gathers += 1;
                    continue;
                }
                self.accept(candidate, result);
            }
            progress(((b + 1) * BATCH).min(candidates.len()), candidates.len());
        }
    }

    fn accept(&mut self, candidate: &Candidate, gathered: Gathered) {
        let (r0, clamped) = self.params.clamp.radius(gathered.harmonic_mean_distance, gathered.feature_length);
        self.counts.clamped_min += (clamped == Clamped::Min) as u64;
        self.counts.clamped_max += (clamped == Clamped::Max) as u64;
        let id = self.points.len() as u32;
        // Where the point is: its rest-space site carried into the world (the candidate's
        // site itself at rest).
        let site = &gathered.site;
        let point = CachePoint {
            position: site.position.to_array(),
            normal: site.shading_normal.to_array(),
            r0,
            r_gathered: r0,
            gather_seed: candidate.seed,
            triangle: site.triangle,
        };
        self.points.push(point);
        self.rest_sites.push(crate::RestSite::of(&gathered.rest_site));
        push_chains(&mut self.chains, self.hits.len() as u32, &gathered.chains);
        self.hits.extend(gathered.hits);
        self.index.insert(id, site.position, self.params.a_render * r0);
    }

    /// Every point's R_k from its gathered radius, clamped to its neighbours' if the
    /// parameters say so (the index keeps the spheres the points came with: as large or
    /// larger, so its candidate lists still hold every usable point).
    pub fn clamp_to_neighbours(&mut self) {
        crate::neighbours::clamp_points(&mut self.points, self.params.neighbour_clamping);
    }

    /// The scene this placement runs in.
    pub fn scene(&self) -> &Scene {
        self.scene
    }
}

/// `n` points uniformly by area on the surfaces a cache point could be placed on (front
/// faces of non-specular triangles, both faces of double-sided ones), for the coverage
/// measure. Deterministic in `stream`.
pub fn area_samples(scene: &Scene, n: usize, stream: u64) -> Vec<GatherSite> {
    area_samples_where(scene, n, stream, |_| true)
}

/// Points spread by triangle count rather than by area over the triangles a cache point
/// could be placed on: one on every triangle when there are at most `n`, else `n` stratified
/// over them in triangle order (at a random spot of the triangle, on a random side of a
/// double-sided one). With the [`area_samples`], the bake's coverage sites, so that finely
/// tessellated detail, whose area is small but whose triangles are many, is covered before
/// any view looks at it; `n` bounds what it costs in a scene of millions of triangles.
/// Deterministic in `stream`.
pub fn triangle_samples(scene: &Scene, n: usize, stream: u64) -> Vec<GatherSite> {
    let eligible: Vec<u32> = (0..scene.n_triangles() as u32)
        .filter(|&t| scene.material(t).specular == Specular::None && scene.triangle_area(t) > 0.0)
        .collect();
    let count = eligible.len().min(n);
    (0..count)
        .into_par_iter()
        .map(|i| {
            let mut rng = Rng::for_index(stream, i as u64);
            let k = if count == eligible.len() {
                i
            } else {
                (((i as f64 + rng.next_f32() as f64) / count as f64 * eligible.len() as f64) as usize)
                    .min(eligible.len() - 1)
            };
            let t = eligible[k];
            let b = geometry::sampling::uniform_triangle(rng.next_vec2());
            site_on(scene, t, b, scene.material(t).double_sided && rng.next_f32() < 0.5)
        })
        .collect()
}

/// The gather site at barycentrics `b` of triangle `t`, on its back if `back`.
fn site_on(scene: &Scene, t: u32, b: Vec2, back: bool) -> GatherSite {
    let point = scene.surface_point(t, b.x, b.y);
    let sign = if back { -1.0 } else { 1.0 };
    GatherSite {
        position: point.position,
        geometric_normal: point.geometric_normal * sign,
        shading_normal: point.shading_normal * sign,
        triangle: t,
    }
}

/// [`area_samples`] on the triangles `keep` keeps.
pub fn area_samples_where(scene: &Scene, n: usize, stream: u64, keep: impl Fn(u32) -> bool) -> Vec<GatherSite> {
    area_spots_where(scene, n, stream, keep).iter().map(|s| s.site(scene)).collect()
}

/// Where on the scene's surfaces a sample lies: a triangle, barycentrics and the side — a
/// spot that stays on its surface when its object moves ([`SurfaceSpot::site`] is where it
/// is now).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceSpot {
    pub triangle: u32,
    pub barycentrics: Vec2,
    /// On the back of a double-sided triangle.
    pub back: bool,
}

impl SurfaceSpot {
    /// The gather site at the spot, in the scene's current pose.
    pub fn site(&self, scene: &Scene) -> GatherSite {
        site_on(scene, self.triangle, self.barycentrics, self.back)
    }
}

/// The spots of [`area_samples_where`]: `n` stratified by area (each side of a
/// double-sided triangle counted) over the non-specular triangles `keep` keeps.
/// Deterministic in `stream`.
pub fn area_spots_where(scene: &Scene, n: usize, stream: u64, keep: impl Fn(u32) -> bool) -> Vec<SurfaceSpot> {
    let eligible: Vec<u32> =
        (0..scene.n_triangles() as u32).filter(|&t| scene.material(t).specular == Specular::None && keep(t)).collect();
    let mut cdf = Vec::with_capacity(eligible.len());
    let mut total = 0.0f64;
    for &t in &eligible {
        let sides = if scene.material(t).double_sided { 2.0 } else { 1.0 };
        total += scene.triangle_area(t) as f64 * sides;
        cdf.push(total);
    }
    if eligible.is_empty() || total <= 0.0 {
        return Vec::new();
    }
    (0..n)
        .map(|i| {
            let mut rng = Rng::for_index(stream, i as u64);
            let x = (i as f64 + rng.next_f32() as f64) / n as f64 * total;
            let k = cdf.partition_point(|&c| c <= x).min(eligible.len() - 1);
            let triangle = eligible[k];
            let barycentrics = geometry::sampling::uniform_triangle(rng.next_vec2());
            SurfaceSpot { triangle, barycentrics, back: scene.material(triangle).double_sided && rng.next_f32() < 0.5 }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::{Material, NonFinitePolicy, ObjectPart, Pose, SceneParts};

    /// A cuboid's six faces as one object, facing in or out.
    fn cuboid(parts: &mut SceneParts, name: &str, lo: Vec3, hi: Vec3, inward: bool) {
        let first = parts.triangles.len() as u32;
        parts.add_box(lo, hi, 0, inward);
        parts.objects.push(ObjectPart {
            name: name.into(),
            triangles: first..parts.triangles.len() as u32,
            pose: Pose::IDENTITY,
        });
    }

    /// A 10 cm cube on the floor of a cubic room `side` m wide.
    fn cube_in_room(side: f32) -> Scene {
        let mut parts = SceneParts { materials: vec![Material::diffuse("w", Vec3::splat(0.7))], ..Default::default() };
        cuboid(&mut parts, "room", Vec3::ZERO, Vec3::splat(side), true);
        let c = 0.5 * side;
        cuboid(&mut parts, "cube", Vec3::new(c - 0.05, 0.0, c - 0.05), Vec3::new(c + 0.05, 0.1, c + 0.05), false);
        Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0
    }

    fn clamp(scene: &Scene, local: bool) -> RadiusClamp {
        let extent = scene.bounds().extent();
        RadiusClamp { r_min: 0.02 * extent, local_fraction: local.then_some(0.02), r_max: 0.2 * extent }
    }

    #[test]
    fn the_lower_clamp_stays_within_its_range() {
        let c = RadiusClamp { r_min: 0.1, local_fraction: Some(0.02), r_max: 1.0 };
        assert_eq!(c.lower(100.0), 0.1);
        assert_eq!(c.lower(1.0), 0.02);
        assert_eq!(c.lower(1e-9), 0.1 / FEATURE_RANGE);
        assert_eq!(RadiusClamp { local_fraction: None, ..c }.lower(1.0), 0.1);
        assert_eq!(c.radius(0.0, 1.0), (0.02, Clamped::Min));
        assert_eq!(c.radius(0.5, 1.0), (0.5, Clamped::No));
        assert_eq!(c.radius(f32::INFINITY, 1.0), (1.0, Clamped::Max));
    }

    /// In the crease where the cube meets the floor, the lower clamp is the cube's, so it is
    /// the same in a 1 m room and a 4 m one; the scene-wide clamp grows with the room.
    #[test]
    fn local_clamps_do_not_grow_with_the_room() {
        let pattern = GatherPattern { n: 128, offset: geometry::sampling::GatherOffset::Midpoint, rotate: false };
        let radii: Vec<(f32, f32)> = [1.0f32, 4.0]
            .iter()
            .map(|&side| {
                let scene = cube_in_room(side);
                let bvh = Bvh::build(&scene);
                let c = 0.5 * side;
                let position = Vec3::new(c + 0.0505, 0.0, c);
                let hit = bvh.closest_hit(&Ray::new(position + 0.05 * Vec3::Y, -Vec3::Y, 1.0)).expect("the floor");
                let site =
                    GatherSite { position, geometric_normal: Vec3::Y, shading_normal: Vec3::Y, triangle: hit.triangle };
                let g = gather(&scene, &bvh, &site, &pattern, 0);
                assert_eq!(g.feature_length, scene.objects()[1].size());
                (clamp(&scene, true).radius_of(&g), clamp(&scene, false).radius_of(&g))
            })
            .collect();
        // Equal but for the rounding of the cube's corners at another place.
        assert!((radii[0].0 / radii[1].0 - 1.0).abs() < 1e-5, "local: {radii:?}");
        assert!(radii[1].1 > 3.0 * radii[0].1, "scene-wide: {radii:?}");
    }
}
