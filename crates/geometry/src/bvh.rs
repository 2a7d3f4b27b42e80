//! The BVH over a scene's triangles (obvhs' compressed wide BVH8) and the ray queries on it.
//!
//! Two levels once objects move: a BVH per moved object (built once) and one over those and
//! the rest (rebuilt at every move); see [`Bvh`].
//!
//! Three obvhs pitfalls are handled here, each guarded by a test:
//! 1. The stock build presets degenerate on finely tessellated axis-aligned walls (node
//!    visits per ray grow with the tessellation) unless `search_depth_threshold = 0`:
//!    [`build_params`] sets it.
//! 2. CwBvh traversal picks the child order from the sign of each direction component but
//!    the slab test from its inverse, so a `-0.0` component makes them disagree and hits are
//!    missed. [`Ray::new`] adds `+0.0`, which turns `-0.0` into `+0.0`.
//! 3. obvhs' Möller–Trumbore triangle test is not watertight (rays through a shared edge can
//!    slip between two triangles). We intersect with the watertight test of Woop, Benthin and
//!    Wald (JCGT 2013) instead, on our own copy of the triangles in BVH order.
//!
//! Three more, found here while testing the above:
//! 4. The node slab test is not robust for flat boxes (every axis-aligned wall has them): a
//!    ray through the corner where two flat leaf boxes meet can miss both. The BVH is built
//!    over triangle boxes padded by a few ulps ([`padded_aabb`]), so no box is flat and
//!    neighbouring boxes overlap.
//! 5. The node test culls boxes whose exit is closer than t = 1e-4 (an absolute constant),
//!    which would blind every query in a scene 1e-4 m in size. The ray handed to obvhs
//!    starts [`TRAVERSAL_BACKOFF`] behind the real origin, so nothing in front of the real
//!    origin is culled; triangles are still tested against the real ray.
//! 6. A `break` in the primitive block of obvhs' `traverse!` macro leaves only its loop over
//!    the leaf's primitives, not the traversal: an occlusion query that breaks on its first
//!    hit goes on visiting every node the segment crosses. [`Bvh::occluded`] empties the
//!    traversal stack before breaking; `occlusion_stops_at_the_first_hit` counts the visits.

use crate::object::Pose;
use crate::scene::{Bounds, Scene, TriangleId};
use glam::{UVec2, Vec3, Vec3A, Vec3Swizzles};
use obvhs::{Boundable, BvhBuildParams, aabb::Aabb, cwbvh::CwBvh, ploc::PlocSearchDistance};
use std::time::Duration;
use wide::f32x8;

/// A ray `origin + t·direction`, `0 < t < t_max`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    /// Unit direction, with no `-0.0` component (see the module doc).
    pub direction: Vec3,
    pub t_max: f32,
}

impl Ray {
    /// `direction` must be unit length (not checked beyond a debug assertion).
    #[inline]
    pub fn new(origin: Vec3, direction: Vec3, t_max: f32) -> Ray {
        debug_assert!(direction.is_normalized(), "ray direction {direction} is not unit");
        // -0.0 + 0.0 = +0.0: keeps CwBvh's octant and slab tests consistent.
        Ray { origin, direction: direction + Vec3::ZERO, t_max }
    }

    #[inline]
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.direction * t
    }

    /// The same ray in the space `pose` maps to, with the same `t` along it (the direction is
    /// scaled with the pose, so it is unit only for a pose of scale 1).
    #[inline]
    pub fn transformed(&self, pose: &Pose) -> Ray {
        // `+ 0.0` turns a −0 component into +0 (pitfall 2 in the module doc).
        let direction = pose.rotation * self.direction * pose.scale + Vec3::ZERO;
        Ray { origin: pose.transform_point(self.origin), direction, t_max: self.t_max }
    }
}

/// The closest intersection of a ray with the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// The scene triangle hit.
    pub triangle: TriangleId,
    /// Ray parameter: distance along the unit direction, m.
    pub t: f32,
    /// Barycentric weight of vertex 1.
    pub b1: f32,
    /// Barycentric weight of vertex 2.
    pub b2: f32,
}

/// What [`Bvh::closest_hit_leaving`] found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Leaving {
    /// The closest hit (`t` along `ray`).
    pub hit: Option<Hit>,
    /// The ray in the world.
    pub ray: Ray,
    /// The leaving object's own closest hit, when the object has a BVH group of its own:
    /// `Some(None)` if the ray never meets it.
    pub own: Option<Option<TriangleId>>,
}

/// The build parameters relume uses: obvhs' `fast_build` with `search_depth_threshold = 0`
/// (pitfall 1 in the module doc) and a bit more reinsertion, which measured better per ray
/// on scene b at almost the same build time.
pub const fn build_params() -> BvhBuildParams {
    let mut p = BvhBuildParams::fast_build();
    p.ploc_search_distance = PlocSearchDistance::Low;
    p.search_depth_threshold = 0;
    p.reinsertion_batch_ratio = 0.05;
    p.max_prims_per_leaf = 3;
    p
}

/// The three vertices of a triangle: all the watertight test needs.
type TriangleVertices = [Vec3A; 3];

/// A triangle's bounding box as the BVH builder sees it (pitfall 4 in the module doc).
struct PaddedBox(Aabb);

impl Boundable for PaddedBox {
    fn aabb(&self) -> Aabb {
        self.0
    }
}

/// The triangle's box grown by 2^-20 of its largest coordinate plus `floor` on every side:
/// a few ulps, enough that no box is flat and the slab test at a box edge has margin.
pub fn padded_aabb(vertices: &TriangleVertices, floor: f32) -> Aabb {
    let min = vertices[0].min(vertices[1]).min(vertices[2]);
    let max = vertices[0].max(vertices[1]).max(vertices[2]);
    let pad = min.abs().max(max.abs()).max_element() * (1.0 / 1_048_576.0) + floor;
    Aabb::new(min - pad, max + pad)
}

/// The scene's BVH, in groups: at first one BVH over every triangle of the objects at rest
/// (a scene at rest pays nothing for being made of objects); an object that is not at rest
/// has a BVH of its own, built once over its triangles in its **rest space**
/// ([`crate::Object::to_rest`]), and has left the first group (its triangles there are
/// skipped, not rebuilt, in a large scene; in a small one the first group is built again
/// without it). With more than one group, a top-level BVH over the groups' world boxes is
/// rebuilt at every move ([`Bvh::set_pose`]): a move costs the top level only, plus one build
/// of the object's BVH the first time it moves.
///
/// **Which test decides a hit** (the same in [`intersect_triangle`] and brute force): the
/// watertight test of the ray on a triangle's world vertices while its object is at rest,
/// else of the ray carried into the object's rest space on its rest-space vertices. So the
/// hits of a ray on a moved object's own surface, asked in its rest space, do not change when
/// it moves again, bit for bit ([`Bvh::closest_hit_leaving`]: what lets a cache keep the
/// gather rays a moved object's points cast at itself). Ties (two triangles at the same `t`)
/// go to the lower triangle id, so a hit does not depend on the grouping or the order groups
/// or triangles are visited in (a triangle is tested up to [`tie_limit`] of the best `t`, as
/// the test's division-free distance check can drop one of the same `t` just past it). A
/// group of at most [`SMALL_GROUP`] triangles is not traversed: its triangles are tested
/// eight at a time ([`SmallGroup`]), with the same bits as the scalar test.
pub struct Bvh {
    groups: Vec<Group>,
    /// Each object's group (0: the first).
    group_of: Vec<u32>,
    /// Per primitive of group 0: whether its object has left the group (empty while none has).
    left_first_group: Vec<bool>,
    /// Over the groups' current world boxes; empty with at most [`FEW_GROUPS`] groups, whose
    /// `group_boxes` are tested in turn instead.
    top: CwBvh,
    /// Each group's world box, padded as a triangle's is ([`padded_aabb`]).
    group_boxes: Vec<Aabb>,
    /// Vertices of each BVH primitive in its group's space (world for the first group, the
    /// object's rest space for the others), group by group, each in BVH leaf order (so a
    /// leaf's triangles are adjacent in memory).
    triangles: Vec<TriangleVertices>,
    /// BVH primitive → scene triangle id.
    ids: Vec<TriangleId>,
    /// Absolute part of the ray-origin offset, m: 2^-18 × the scene extent.
    offset_floor: f32,
    /// [`REBUILD_FIRST_GROUP_UP_TO`] (tests lower it to exercise the flags).
    rebuild_up_to: usize,
    build_time: Duration,
}

/// One group's BVH.
struct Group {
    cwbvh: CwBvh,
    /// Its primitives' first index in [`Bvh::triangles`].
    first: u32,
    /// World → the group's space (its object's rest space), `None` while they are the same.
    to_built: Option<Pose>,
    /// World box of its triangles (those still in it).
    bounds: Bounds,
    /// Its triangles component by component, when there are at most [`SMALL_GROUP`]: such a
    /// group is tested whole instead of traversed.
    small: Option<Box<SmallGroup>>,
}

/// The first group is built again without an object that leaves it when at most this many
/// triangles stay (a build of ~0.6 µs per triangle here); above, the object's triangles are
/// skipped in it instead.
pub const REBUILD_FIRST_GROUP_UP_TO: usize = 250_000;

/// Up to this many groups the top level is a list of their boxes, not a tree: testing two to
/// four boxes is cheaper than a traversal (a moved object's rays past itself into a small
/// room: 176 → 140 ns a ray, measured on scene b's dragon).
const FEW_GROUPS: usize = 4;

/// A group of at most this many triangles is tested whole, eight triangles at a time
/// ([`SmallGroup`]), instead of traversed: a room of a dozen triangles around a moved
/// object (scene b's box and light panel), which every ray leaving the object crosses, costs
/// a node traversal several times the tests themselves.
pub const SMALL_GROUP: usize = 16;

/// How far behind its origin a ray's BVH traversal starts, m: twice obvhs' node-test cut-off
/// of t = 1e-4 (pitfall 5 in the module doc).
pub const TRAVERSAL_BACKOFF: f32 = 2e-4;

/// Relative ray-origin offset: 2^-18, i.e. 32 ulps of the coordinate it is applied to.
const OFFSET_RELATIVE: f32 = 1.0 / 262_144.0;

/// The closest hit so far: (t, scene triangle, b1, b2); ties go to the lower triangle.
type Best = Option<(f32, TriangleId, f32, f32)>;

impl Bvh {
    pub fn build(scene: &Scene) -> Bvh {
        Bvh::build_with(scene, build_params())
    }

    pub fn build_with(scene: &Scene, params: BvhBuildParams) -> Bvh {
        Bvh::build_inner(scene, params, true)
    }

    /// `pad = false` builds over the exact triangle boxes: only for the tests that show
    /// pitfalls 1 and 4 exist.
    fn build_inner(scene: &Scene, params: BvhBuildParams, pad: bool) -> Bvh {
        let start = std::time::Instant::now();
        let bounds = scene.bounds();
        let extent = if bounds.is_empty() { 1.0 } else { bounds.extent().max(f32::MIN_POSITIVE) };
        let mut bvh = Bvh {
            groups: Vec::new(),
            group_of: vec![0; scene.objects().len()],
            left_first_group: Vec::new(),
            top: CwBvh::default(),
            group_boxes: Vec::new(),
            triangles: Vec::new(),
            ids: Vec::new(),
            offset_floor: extent * OFFSET_RELATIVE,
            rebuild_up_to: REBUILD_FIRST_GROUP_UP_TO,
            build_time: Duration::default(),
        };
        let objects = scene.objects();
        let resting: Vec<TriangleId> =
            objects.iter().filter(|o| o.at_rest()).flat_map(|o| o.triangles.clone()).collect();
        bvh.add_group(scene, &resting, None, objects.iter().filter(|o| o.at_rest()).map(|o| o.bounds), params, pad);
        // Objects away from their rest pose get a group of their own at once.
        for (i, o) in objects.iter().enumerate().filter(|(_, o)| !o.at_rest()) {
            bvh.group_of[i] = bvh.groups.len() as u32;
            let triangles: Vec<TriangleId> = o.triangles.clone().collect();
            bvh.add_group(scene, &triangles, o.to_rest(), [o.bounds], params, pad);
        }
        bvh.build_top();
        bvh.build_time = start.elapsed();
        bvh
    }

    /// A group over `triangles` in their objects' rest space (the world while they are at
    /// rest), `to_built` carrying the world there, `bounds` the world boxes of its objects.
    fn add_group(
        &mut self,
        scene: &Scene,
        triangles: &[TriangleId],
        to_built: Option<Pose>,
        bounds: impl IntoIterator<Item = Bounds>,
        params: BvhBuildParams,
        pad: bool,
    ) {
        let (cwbvh, ids, vertices) = self.group_bvh(scene, triangles, params, pad);
        let first = self.triangles.len() as u32;
        let bounds = bounds.into_iter().fold(Bounds::EMPTY, |b, o| b.union(&o));
        let small = SmallGroup::new(&vertices);
        self.ids.extend(ids);
        self.triangles.extend(vertices);
        self.groups.push(Group { cwbvh, first, to_built, bounds, small });
    }

    /// A BVH over scene triangles `triangles` in their rest space, with their ids and
    /// vertices in its leaf order.
    fn group_bvh(
        &self,
        scene: &Scene,
        triangles: &[TriangleId],
        params: BvhBuildParams,
        pad: bool,
    ) -> (CwBvh, Vec<TriangleId>, Vec<TriangleVertices>) {
        let vertices: Vec<TriangleVertices> =
            triangles.iter().map(|&t| scene.rest_vertices(t).map(Vec3A::from)).collect();
        let boxes: Vec<PaddedBox> = vertices
            .iter()
            .map(|v| PaddedBox(if pad { padded_aabb(v, self.offset_floor * 0.25) } else { Aabb::from_points(v) }))
            .collect();
        let cwbvh = if boxes.is_empty() {
            CwBvh::default()
        } else {
            obvhs::cwbvh::builder::build_cwbvh(&boxes, params, &mut Duration::default())
        };
        let ids = cwbvh.primitive_indices.iter().map(|&p| triangles[p as usize]).collect();
        let ordered = cwbvh.primitive_indices.iter().map(|&p| vertices[p as usize]).collect();
        (cwbvh, ids, ordered)
    }

    fn build_top(&mut self) {
        let boxes: Vec<PaddedBox> = self
            .groups
            .iter()
            .map(|g| {
                let b = if g.bounds.is_empty() { Bounds { min: Vec3::ZERO, max: Vec3::ZERO } } else { g.bounds };
                let vertices = [Vec3A::from(b.min), Vec3A::from(b.max), Vec3A::from(b.max)];
                PaddedBox(padded_aabb(&vertices, self.offset_floor))
            })
            .collect();
        self.top = if self.groups.len() > FEW_GROUPS {
            obvhs::cwbvh::builder::build_cwbvh(&boxes, build_params(), &mut Duration::default())
        } else {
            CwBvh::default()
        };
        self.group_boxes = boxes.into_iter().map(|b| b.0).collect();
    }

    /// With at most [`FEW_GROUPS`] groups (and more than one): the groups but `skip` whose
    /// padded box `ray` (as obvhs traverses it) enters before its `tmax`, with the entry
    /// distances (in `ray`'s t), in group order; how many.
    fn few_groups_entered(&self, ray: &obvhs::ray::Ray, skip: usize) -> ([(f32, usize); FEW_GROUPS], usize) {
        let mut entered = [(0.0, 0); FEW_GROUPS];
        let mut n = 0;
        for (g, b) in self.group_boxes.iter().enumerate() {
            let entry = b.intersect_ray(ray);
            if g != skip && entry <= ray.tmax {
                entered[n] = (entry, g);
                n += 1;
            }
        }
        (entered, n)
    }

    /// Follows a pose change of `object` in `scene` (already made there). The first time an
    /// object moves it gets a group of its own (built in its rest space) and leaves the first
    /// group; later only the transform into its rest space changes. The top level is rebuilt
    /// either way.
    pub fn set_pose(&mut self, scene: &Scene, object: usize) {
        let start = std::time::Instant::now();
        let o = &scene.objects()[object];
        if self.group_of[object] == 0 {
            self.group_of[object] = self.groups.len() as u32;
            let triangles: Vec<TriangleId> = o.triangles.clone().collect();
            self.add_group(scene, &triangles, o.to_rest(), [o.bounds], build_params(), true);
            self.leave_first_group(scene, object);
        } else {
            let group = &mut self.groups[self.group_of[object] as usize];
            group.to_built = o.to_rest();
            group.bounds = o.bounds;
        }
        self.build_top();
        self.build_time = start.elapsed();
    }

    /// Takes `object` (just given a group of its own) out of the first group: the first
    /// group is built again without it when that is cheap (at most
    /// [`REBUILD_FIRST_GROUP_UP_TO`] triangles stay in it), else its triangles there are
    /// flagged and skipped (rays crossing where it was then visit its old nodes for
    /// nothing).
    fn leave_first_group(&mut self, scene: &Scene, object: usize) {
        let first = &self.groups[0];
        let range = first.first as usize..first.first as usize + first.cwbvh.primitive_indices.len();
        let staying: Vec<u32> = self.ids[range.clone()]
            .iter()
            .enumerate()
            .filter(|&(p, &id)| {
                !scene.objects()[object].triangles.contains(&id) && self.left_first_group.get(p).is_none_or(|l| !l)
            })
            .map(|(_, &id)| id)
            .collect();
        if staying.len() <= self.rebuild_up_to {
            // Rebuilt over the triangles that stay, at the current world positions.
            let (cwbvh, ids, triangles) = self.group_bvh(scene, &staying, build_params(), true);
            self.groups[0].small = SmallGroup::new(&triangles);
            let n_old = range.len();
            // The first group's primitives are at the front: replace them, shift the others.
            let shift = n_old as i64 - ids.len() as i64;
            self.ids.splice(range.clone(), ids);
            self.triangles.splice(range, triangles);
            for g in &mut self.groups[1..] {
                g.first = (g.first as i64 - shift) as u32;
            }
            self.groups[0].cwbvh = cwbvh;
            self.left_first_group = Vec::new();
        } else {
            if self.left_first_group.is_empty() {
                self.left_first_group = vec![false; range.len()];
            }
            for (left, id) in self.left_first_group.iter_mut().zip(&self.ids[range]) {
                *left |= scene.objects()[object].triangles.contains(id);
            }
        }
        let stayed = scene.objects().iter().enumerate().filter(|&(i, _)| self.group_of[i] == 0);
        self.groups[0].bounds = stayed.fold(Bounds::EMPTY, |b, (_, o)| b.union(&o.bounds));
    }

    /// The ray as obvhs traverses it: started [`TRAVERSAL_BACKOFF`] behind the real origin
    /// (pitfall 5 in the module doc).
    #[inline]
    fn obvhs_ray(ray: &Ray, t_max: f32) -> obvhs::ray::Ray {
        let origin = ray.origin - ray.direction * TRAVERSAL_BACKOFF;
        obvhs::ray::Ray::new(origin.into(), ray.direction.into(), 0.0, t_max + TRAVERSAL_BACKOFF)
    }

    /// The world ray `ray` in group `g`'s space, with its triangle test (`test`, the world
    /// ray's, is reused when the spaces are the same).
    #[inline]
    fn in_group(&self, g: usize, ray: &Ray, test: &WatertightRay) -> (Ray, WatertightRay) {
        match &self.groups[g].to_built {
            None => (*ray, *test),
            Some(p) => {
                let local = ray.transformed(p);
                (local, WatertightRay::new(&local))
            }
        }
    }

    /// Wall-clock time the last build or [`Bvh::set_pose`] took.
    pub fn build_time(&self) -> Duration {
        self.build_time
    }

    pub fn n_nodes(&self) -> usize {
        self.top.nodes.len() + self.groups.iter().map(|g| g.cwbvh.nodes.len()).sum::<usize>()
    }

    /// The closest hit with `0 < t < ray.t_max`.
    #[inline]
    pub fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        self.traverse_closest::<false>(ray).0
    }

    /// The closest hit and the number of BVH nodes visited (for benchmarks).
    pub fn closest_hit_counting(&self, ray: &Ray) -> (Option<Hit>, u32) {
        self.traverse_closest::<true>(ray)
    }

    /// Whether anything lies on the ray with `0 < t < ray.t_max`.
    #[inline]
    pub fn occluded(&self, ray: &Ray) -> bool {
        self.traverse_occluded::<false>(ray).0
    }

    /// Whether the ray is occluded, and the number of BVH nodes visited (for benchmarks).
    pub fn occluded_counting(&self, ray: &Ray) -> (bool, u32) {
        self.traverse_occluded::<true>(ray)
    }

    fn traverse_occluded<const COUNT: bool>(&self, ray: &Ray) -> (bool, u32) {
        let test = WatertightRay::new(ray);
        let mut visits = 0u32;
        if self.groups.len() == 1 {
            return (self.group_occluded::<COUNT>(0, ray, &test, &mut visits), visits);
        }
        let mut occluded = false;
        let mut inner = 0u32;
        if self.top.nodes.is_empty() {
            let (entered, n) = self.few_groups_entered(&Bvh::obvhs_ray(ray, ray.t_max), usize::MAX);
            let occluded = entered[..n].iter().any(|&(_, group)| {
                if COUNT {
                    visits += 1;
                }
                self.group_occluded::<COUNT>(group, ray, &test, &mut inner)
            });
            return (occluded, visits + inner);
        }
        visits += traverse::<COUNT>(&self.top, Bvh::obvhs_ray(ray, ray.t_max), |group, _| {
            occluded = self.group_occluded::<COUNT>(self.top.primitive_indices[group] as usize, ray, &test, &mut inner);
            if occluded { Visit::Stop } else { Visit::Continue }
        });
        (occluded, visits + inner)
    }

    /// Whether object `object` has a BVH of its own (it has moved since the build).
    pub fn has_group_of_its_own(&self, object: usize) -> bool {
        self.group_of.get(object).is_some_and(|&g| g != 0)
    }

    /// The closest hit of world ray `ray` on object `object`'s triangles alone, with
    /// `0 < t < ray.t_max` (ties to the lower triangle id) — what its group contributes to
    /// [`Bvh::closest_hit`], bit for bit. `None` while the object has no BVH of its own.
    pub fn closest_hit_on_object(&self, object: usize, ray: &Ray) -> Option<Option<Hit>> {
        let g = *self.group_of.get(object)? as usize;
        (g != 0).then(|| {
            let mut best = None;
            self.group_closest::<false>(g, ray, &WatertightRay::new(ray), &mut best, &mut 0);
            best.map(|(t, triangle, b1, b2)| Hit { triangle, t, b1, b2 })
        })
    }

    /// The primitives of group `g` that have left it (empty: none).
    fn left(&self, g: usize) -> &[bool] {
        if g == 0 { &self.left_first_group } else { &[] }
    }

    /// Whether world ray `ray` (with its test `test`) meets a triangle of group `g`.
    fn group_occluded<const COUNT: bool>(&self, g: usize, ray: &Ray, test: &WatertightRay, visits: &mut u32) -> bool {
        let group = &self.groups[g];
        let (ray, test) = self.in_group(g, ray, test);
        let triangles = &self.triangles[group.first as usize..];
        let left = self.left(g);
        if let Some(small) = &group.small
            && left.is_empty()
        {
            *visits += COUNT as u32;
            let hits = small.intersect(&test, ray.t_max);
            return hits.hit != 0
                || hits.candidates().any(|i| hits.get(i, || test.intersect(&triangles[i], ray.t_max)).is_some());
        }
        let mut occluded = false;
        *visits += traverse::<COUNT>(&group.cwbvh, Bvh::obvhs_ray(&ray, ray.t_max), |primitive, _| {
            if !left.is_empty() && left[primitive] {
                return Visit::Continue;
            }
            occluded = test.intersect(&triangles[primitive], ray.t_max).is_some();
            if occluded { Visit::Stop } else { Visit::Continue }
        });
        occluded
    }

    fn traverse_closest<const COUNT: bool>(&self, ray: &Ray) -> (Option<Hit>, u32) {
        let mut best: Best = None;
        let visits = self.closest_over_groups::<COUNT>(ray, &mut best, usize::MAX);
        (best.map(|(t, triangle, b1, b2)| Hit { triangle, t, b1, b2 }), visits)
    }

    /// Lowers `best` to the closest hit of world ray `ray` in every group but `skip`; the
    /// nodes visited.
    fn closest_over_groups<const COUNT: bool>(&self, ray: &Ray, best: &mut Best, skip: usize) -> u32 {
        let test = WatertightRay::new(ray);
        let mut visits = 0u32;
        if self.groups.len() == 1 {
            if skip != 0 {
                self.group_closest::<COUNT>(0, ray, &test, best, &mut visits);
            }
            return visits;
        }
        let mut inner = 0u32;
        let t_top = best.map_or(ray.t_max, |b| b.0);
        if self.top.nodes.is_empty() {
            // A few groups: nearest box first, the farther ones skipped once a hit lies
            // before them (a hit at t is inside its group's padded box, which the backed-off
            // ray enters before t + TRAVERSAL_BACKOFF).
            let (mut entered, n) = self.few_groups_entered(&Bvh::obvhs_ray(ray, t_top), skip);
            entered[..n].sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            for &(entry, group) in &entered[..n] {
                if COUNT {
                    visits += 1;
                }
                if best.is_some_and(|b| entry > b.0 + 2.0 * TRAVERSAL_BACKOFF) {
                    break;
                }
                self.group_closest::<COUNT>(group, ray, &test, best, &mut inner);
            }
            return visits + inner;
        }
        visits += traverse::<COUNT>(&self.top, Bvh::obvhs_ray(ray, t_top), |group, t_max| {
            let group = self.top.primitive_indices[group] as usize;
            if group != skip
                && self.group_closest::<COUNT>(group, ray, &test, best, &mut inner)
                && let Some((t, ..)) = *best
            {
                *t_max = t + TRAVERSAL_BACKOFF;
            }
            Visit::Continue
        });
        visits + inner
    }

    /// Updates `best` with the hits of world ray `ray` (its test `test`) in group `g`;
    /// whether it found a closer one.
    fn group_closest<const COUNT: bool>(
        &self,
        g: usize,
        ray: &Ray,
        test: &WatertightRay,
        best: &mut Best,
        visits: &mut u32,
    ) -> bool {
        let (ray, test) = self.in_group(g, ray, test);
        self.group_closest_in::<COUNT>(g, &ray, &test, best, visits)
    }

    /// [`Bvh::group_closest`] for a ray already in the group's space.
    fn group_closest_in<const COUNT: bool>(
        &self,
        g: usize,
        ray: &Ray,
        test: &WatertightRay,
        best: &mut Best,
        visits: &mut u32,
    ) -> bool {
        let group = &self.groups[g];
        let t_best = best.map_or(ray.t_max, |b| b.0);
        let triangles = &self.triangles[group.first as usize..];
        let ids = &self.ids[group.first as usize..];
        let left = self.left(g);
        let mut found = false;
        // Reach past the best so far, for the tie-break by triangle id ([`tie_limit`]).
        let limit = |best: &Best| match *best {
            Some((t, ..)) => tie_limit(t).min(ray.t_max),
            None => ray.t_max,
        };
        let mut consider = |best: &mut Best, primitive: usize, hit: Option<(f32, f32, f32)>| -> Option<f32> {
            let (t, b1, b2) = hit?;
            let id = ids[primitive];
            if best.is_none_or(|(t_best, id_best, ..)| t < t_best || (t == t_best && id < id_best)) {
                *best = Some((t, id, b1, b2));
                found = true;
                return Some(t);
            }
            None
        };
        if let Some(small) = &group.small
            && left.is_empty()
        {
            // The closest of all its hits, ties to the lower id: what the traversal finds.
            *visits += COUNT as u32;
            let hits = small.intersect(test, limit(best));
            for i in hits.candidates() {
                let hit = hits.get(i, || test.intersect(&triangles[i], limit(best)));
                consider(best, i, hit);
            }
            return found;
        }
        *visits += traverse::<COUNT>(&group.cwbvh, Bvh::obvhs_ray(ray, t_best), |primitive, t_max| {
            if !left.is_empty() && left[primitive] {
                return Visit::Continue;
            }
            let hit = test.intersect(&triangles[primitive], limit(best));
            if let Some(t) = consider(best, primitive, hit) {
                // Nodes beyond the hit are culled (in the backed-off ray's t).
                *t_max = t + TRAVERSAL_BACKOFF;
            }
            Visit::Continue
        });
        found
    }

    /// The closest hit of a ray leaving a surface of `object`, given in the object's rest
    /// space (`ray`; a cache's gather sites are kept there): the object's own triangles are
    /// tested with `ray` itself, everything else with `ray` carried into the world. The
    /// result is the object's own closest hit and the rest of the scene's, the nearer (ties
    /// to the lower triangle id) — the same as [`Bvh::closest_hit`] of the world ray for an
    /// object in the first group, and independent of where the object is for its own part.
    ///
    /// `own` is that own part when the caller knows it (`Some(None)`: the ray never meets
    /// the object; `Some(Some(t))`: its closest own hit is on triangle `t`), so that only
    /// the rest of the scene is traversed. The result says what the own part was, when the
    /// object has a group of its own (`None` in the first group, where it is not separated).
    /// `from_rest` is the object's [`crate::Object::from_rest`], which a caller tracing many
    /// rays leaving the object computes once.
    pub fn closest_hit_leaving(
        &self,
        scene: &Scene,
        object: usize,
        from_rest: Option<&Pose>,
        ray: &Ray,
        own: Option<Option<TriangleId>>,
    ) -> Leaving {
        let world = from_rest.map_or(*ray, |p| ray.transformed(p));
        let g = self.group_of[object] as usize;
        if g == 0 {
            return Leaving { hit: self.closest_hit(&world), ray: world, own: None };
        }
        let own_hit: Best = match own {
            Some(None) => None,
            own => {
                let test = WatertightRay::new(ray);
                let known = own.flatten().and_then(|t| {
                    let vertices = scene.rest_vertices(t).map(Vec3A::from);
                    test.intersect(&vertices, ray.t_max).map(|(d, b1, b2)| (d, t, b1, b2))
                });
                known.or_else(|| {
                    let mut best = None;
                    self.group_closest_in::<false>(g, ray, &test, &mut best, &mut 0);
                    best
                })
            }
        };
        let mut best = own_hit;
        self.closest_over_groups::<false>(&world, &mut best, g);
        let hit = |b: Best| b.map(|(t, triangle, b1, b2)| Hit { triangle, t, b1, b2 });
        Leaving { hit: hit(best), ray: world, own: Some(hit(own_hit).map(|h| h.triangle)) }
    }

    /// The distance a ray origin is pushed off a surface at `position`: 32 ulps of the
    /// position's largest coordinate plus 32 ulps of the scene extent, so it is correct at any
    /// scene scale (the error of a hit point is a few ulps of the coordinates involved).
    #[inline]
    pub fn offset_distance(&self, position: Vec3) -> f32 {
        position.abs().max_element() * OFFSET_RELATIVE + self.offset_floor
    }

    /// The origin for a ray leaving a surface at `position` with unit geometric normal
    /// `geometric_normal` towards `direction`: pushed off the surface to the side the ray
    /// goes (also for a ray exactly in the tangent plane, which goes to the front side).
    #[inline]
    pub fn offset_origin(&self, position: Vec3, geometric_normal: Vec3, direction: Vec3) -> Vec3 {
        let side = if geometric_normal.dot(direction) < 0.0 { -1.0 } else { 1.0 };
        position + geometric_normal * (side * self.offset_distance(position))
    }

    /// A ray leaving a surface point without hitting the surface it leaves.
    #[inline]
    pub fn spawn_ray(&self, position: Vec3, geometric_normal: Vec3, direction: Vec3) -> Ray {
        Ray::new(self.offset_origin(position, geometric_normal, direction), direction, f32::INFINITY)
    }

    /// A shadow ray from a surface point towards `target`, stopping short of it by the
    /// offset at the target (so a target on a surface does not occlude itself). `None` if the
    /// target is (numerically) at the origin.
    #[inline]
    pub fn spawn_ray_to(&self, position: Vec3, geometric_normal: Vec3, target: Vec3) -> Option<Ray> {
        let towards = target - position;
        let direction = towards.try_normalize()?;
        let origin = self.offset_origin(position, geometric_normal, direction);
        let distance = (target - origin).length() - self.offset_distance(target);
        (distance > 0.0).then(|| Ray::new(origin, direction, distance))
    }
}

/// The `t_max` under which [`WatertightRay::intersect`] reports every triangle whose `t`
/// comes out as `t`: its distance test compares without dividing (t·det against
/// t_max·det, each rounded once), which a triangle of the same rounded `t` can fail at
/// `t.next_up()` — so a tie between two triangles (a ray through their shared edge) would
/// go to whichever was tested first. Four ulps on is past that rounding; a caller keeps
/// the hits beyond `t` out itself.
#[inline]
pub fn tie_limit(t: f32) -> f32 {
    t.next_up().next_up().next_up().next_up()
}

/// What [`traverse`] does after a primitive.
enum Visit {
    Continue,
    Stop,
}

/// Traverses `cwbvh` with `bvh_ray` (obvhs' `traverse!`), calling `primitive(index, t_max)`
/// for every primitive of every leaf the ray reaches; it may lower `t_max` to cull the nodes
/// beyond a hit, or stop the traversal. Returns the nodes visited (counted with `COUNT`).
#[inline(always)]
fn traverse<const COUNT: bool>(
    cwbvh: &CwBvh,
    mut bvh_ray: obvhs::ray::Ray,
    mut primitive: impl FnMut(usize, &mut f32) -> Visit,
) -> u32 {
    if cwbvh.nodes.is_empty() {
        return 0;
    }
    let mut visits = 0u32;
    let mut state = cwbvh.new_traversal(bvh_ray.direction);
    let mut node;
    obvhs::traverse!(
        cwbvh,
        node,
        state,
        {
            if COUNT {
                visits += 1;
            }
            node.intersect_ray(&bvh_ray, state.oct_inv4)
        },
        {
            if let Visit::Stop = primitive(state.primitive_id as usize, &mut bvh_ray.tmax) {
                // `break` here leaves only the macro's loop over the leaf's primitives; with
                // the stack and the current node group emptied, the traversal ends too
                // (pitfall 6 in the module doc).
                state.stack.clear();
                state.current_group = UVec2::ZERO;
                break;
            }
        }
    );
    visits
}

/// Lanes of [`SmallGroup::intersect`].
const LANES: usize = 8;

/// The triangles of a group of at most [`SMALL_GROUP`], component by component
/// (`vertices[vertex][axis][chunk]`, eight triangles a chunk, padded with zeros), for
/// [`SmallGroup::intersect`].
struct SmallGroup {
    n: usize,
    vertices: [[[f32x8; SMALL_GROUP / LANES]; 3]; 3],
}

impl SmallGroup {
    /// `None` for an empty group or one of more than [`SMALL_GROUP`] triangles.
    fn new(triangles: &[TriangleVertices]) -> Option<Box<SmallGroup>> {
        if triangles.is_empty() || triangles.len() > SMALL_GROUP {
            return None;
        }
        let mut lanes = [[[0.0f32; SMALL_GROUP]; 3]; 3];
        for (i, triangle) in triangles.iter().enumerate() {
            for (vertex, v) in triangle.iter().enumerate() {
                for axis in 0..3 {
                    lanes[vertex][axis][i] = v[axis];
                }
            }
        }
        let vertices =
            lanes.map(|axes| axes.map(|row| std::array::from_fn(|c| f32x8::from(&row[c * LANES..(c + 1) * LANES]))));
        Some(Box::new(SmallGroup { n: triangles.len(), vertices }))
    }

    /// [`WatertightRay::intersect`]`(triangle, t_max)` for every triangle, eight at a time:
    /// its arithmetic repeated operation for operation (IEEE operations give the same bits
    /// in a lane as in a scalar), except where an edge function is exactly zero, which the
    /// scalar test decides again in double precision — those triangles are left
    /// `undecided`, for the caller to test itself.
    #[inline]
    fn intersect(&self, test: &WatertightRay, t_max: f32) -> SmallHits {
        let [kx, ky, kz] = test.permutation.axes();
        let o = [kx, ky, kz].map(|k| f32x8::splat(test.origin[k]));
        let [sx, sy, sz] = [test.shear.x, test.shear.y, test.shear.z].map(f32x8::splat);
        let (zero, t_max) = (f32x8::ZERO, f32x8::splat(t_max));
        let mut hits =
            SmallHits { hit: 0, undecided: 0, t: [0.0; SMALL_GROUP], b1: [0.0; SMALL_GROUP], b2: [0.0; SMALL_GROUP] };
        for chunk in 0..self.n.div_ceil(LANES) {
            // Vertex j relative to the origin, permuted: (v[kx], v[ky], v[kz]) − o.
            let rel = |j: usize| {
                let v = &self.vertices[j];
                [v[kx][chunk] - o[0], v[ky][chunk] - o[1], v[kz][chunk] - o[2]]
            };
            let (a, b, c) = (rel(0), rel(1), rel(2));
            let (ax, ay) = (a[0] - sx * a[2], a[1] - sy * a[2]);
            let (bx, by) = (b[0] - sx * b[2], b[1] - sy * b[2]);
            let (cx, cy) = (c[0] - sx * c[2], c[1] - sy * c[2]);
            let u = cx * by - cy * bx;
            let v = ax * cy - ay * cx;
            let w = bx * ay - by * ax;
            let on_edge = u.simd_eq(zero) | v.simd_eq(zero) | w.simd_eq(zero);
            let mixed = (u.simd_lt(zero) | v.simd_lt(zero) | w.simd_lt(zero))
                & (u.simd_gt(zero) | v.simd_gt(zero) | w.simd_gt(zero));
            let det = u + v + w;
            let t_scaled = u * (sz * a[2]) + v * (sz * b[2]) + w * (sz * c[2]);
            let t_signed = t_scaled * det.signum();
            let outside = t_signed.simd_le(zero) | t_signed.simd_ge(t_max * det.abs());
            let inv_det = f32x8::ONE / det;
            let t = t_scaled * inv_det;
            let behind = t.simd_le(zero) | t.simd_ge(t_max);
            let missed = (mixed | det.simd_eq(zero) | outside | behind).to_bitmask();
            let on_edge = on_edge.to_bitmask();
            hits.undecided |= on_edge << (chunk * LANES);
            hits.hit |= (!missed & !on_edge & 0xff) << (chunk * LANES);
            let lanes = chunk * LANES..(chunk + 1) * LANES;
            hits.t[lanes.clone()].copy_from_slice(t.as_array());
            hits.b1[lanes.clone()].copy_from_slice((v * inv_det).as_array());
            hits.b2[lanes].copy_from_slice((w * inv_det).as_array());
        }
        let all = (1u32 << self.n) - 1;
        hits.hit &= all;
        hits.undecided &= all;
        hits
    }
}

/// What [`SmallGroup::intersect`] found: bit i of `hit` set where triangle i is hit at
/// `t[i]` with barycentrics `b1[i]`, `b2[i]`; of `undecided`, where the scalar test is to
/// decide.
struct SmallHits {
    hit: u32,
    undecided: u32,
    t: [f32; SMALL_GROUP],
    b1: [f32; SMALL_GROUP],
    b2: [f32; SMALL_GROUP],
}

impl SmallHits {
    /// The triangles hit or undecided, lowest first.
    fn candidates(&self) -> impl Iterator<Item = usize> {
        let mut bits = self.hit | self.undecided;
        std::iter::from_fn(move || {
            (bits != 0).then(|| {
                let i = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                i
            })
        })
    }

    /// Triangle i's hit: decided here, or by `scalar` where undecided.
    fn get(&self, i: usize, scalar: impl FnOnce() -> Option<(f32, f32, f32)>) -> Option<(f32, f32, f32)> {
        if self.undecided & (1 << i) != 0 { scalar() } else { Some((self.t[i], self.b1[i], self.b2[i])) }
    }
}

/// The per-ray part of the watertight ray/triangle test (Woop, Benthin, Wald 2013): a shear
/// that maps the ray to the +z axis, so edge tests are exact 2D sign tests that two triangles
/// sharing an edge evaluate identically.
#[derive(Clone, Copy)]
pub struct WatertightRay {
    origin: Vec3A,
    /// Which of the six axis permutations (kx, ky, kz) the ray uses: kz is the dominant axis.
    permutation: Permutation,
    shear: Vec3A,
}

/// An axis permutation (kx, ky, kz) as a swizzle, so the test reads vertex components by
/// field instead of by a run-time index.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Permutation {
    Yzx,
    Zyx,
    Zxy,
    Xzy,
    Xyz,
    Yxz,
}

impl Permutation {
    fn new(kx: usize, ky: usize, kz: usize) -> Permutation {
        match (kx, ky, kz) {
            (1, 2, 0) => Permutation::Yzx,
            (2, 1, 0) => Permutation::Zyx,
            (2, 0, 1) => Permutation::Zxy,
            (0, 2, 1) => Permutation::Xzy,
            (0, 1, 2) => Permutation::Xyz,
            (1, 0, 2) => Permutation::Yxz,
            other => unreachable!("not a permutation of the axes: {other:?}"),
        }
    }

    /// [kx, ky, kz].
    #[inline(always)]
    fn axes(self) -> [usize; 3] {
        match self {
            Permutation::Yzx => [1, 2, 0],
            Permutation::Zyx => [2, 1, 0],
            Permutation::Zxy => [2, 0, 1],
            Permutation::Xzy => [0, 2, 1],
            Permutation::Xyz => [0, 1, 2],
            Permutation::Yxz => [1, 0, 2],
        }
    }

    /// (v[kx], v[ky], v[kz]).
    #[inline(always)]
    fn apply(self, v: Vec3A) -> Vec3A {
        match self {
            Permutation::Yzx => v.yzx(),
            Permutation::Zyx => v.zyx(),
            Permutation::Zxy => v.zxy(),
            Permutation::Xzy => v.xzy(),
            Permutation::Xyz => v,
            Permutation::Yxz => v.yxz(),
        }
    }
}

impl WatertightRay {
    #[inline]
    pub fn new(ray: &Ray) -> WatertightRay {
        let d = Vec3A::from(ray.direction);
        let kz = d.abs().max_position();
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        // Keep the winding (and so the sign of the determinant) consistent.
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let shear = Vec3A::new(d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]);
        WatertightRay { origin: Vec3A::from(ray.origin), permutation: Permutation::new(kx, ky, kz), shear }
    }

    /// Returns (t, b1, b2) for a hit with `0 < t < t_max`.
    #[inline]
    pub fn intersect(&self, triangle: &TriangleVertices, t_max: f32) -> Option<(f32, f32, f32)> {
        let a = self.permutation.apply(triangle[0] - self.origin);
        let b = self.permutation.apply(triangle[1] - self.origin);
        let c = self.permutation.apply(triangle[2] - self.origin);
        let (sx, sy, sz) = (self.shear.x, self.shear.y, self.shear.z);
        let ax = a.x - sx * a.z;
        let ay = a.y - sy * a.z;
        let bx = b.x - sx * b.z;
        let by = b.y - sy * b.z;
        let cx = c.x - sx * c.z;
        let cy = c.y - sy * c.z;
        let mut u = cx * by - cy * bx;
        let mut v = ax * cy - ay * cx;
        let mut w = bx * ay - by * ax;
        // An edge function of exactly zero is decided in double precision, so that the
        // ray through a shared edge or vertex is claimed consistently.
        if u == 0.0 || v == 0.0 || w == 0.0 {
            let (ax, ay, bx, by, cx, cy) = (ax as f64, ay as f64, bx as f64, by as f64, cx as f64, cy as f64);
            u = (cx * by - cy * bx) as f32;
            v = (ax * cy - ay * cx) as f32;
            w = (bx * ay - by * ax) as f32;
        }
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 {
            return None;
        }
        let az = sz * a.z;
        let bz = sz * b.z;
        let cz = sz * c.z;
        let t_scaled = u * az + v * bz + w * cz;
        // t = t_scaled / det must lie in (0, t_max); compare without dividing.
        let sign = det.signum();
        let t_signed = t_scaled * sign;
        if t_signed <= 0.0 || t_signed >= t_max * det.abs() {
            return None;
        }
        let inv_det = 1.0 / det;
        let t = t_scaled * inv_det;
        if t <= 0.0 || t >= t_max {
            return None;
        }
        Some((t, v * inv_det, w * inv_det))
    }
}

/// The hit of `ray` on scene triangle `triangle` alone (the watertight test the BVH uses,
/// in the triangle's object's rest space when it is not at rest), with `0 < t < ray.t_max`.
#[inline]
pub fn intersect_triangle(scene: &Scene, ray: &Ray, triangle: TriangleId) -> Option<Hit> {
    let (ray, vertices) = match scene.objects()[scene.object_of(triangle)].to_rest() {
        None => (*ray, scene.vertices(triangle)),
        Some(p) => (ray.transformed(&p), scene.rest_vertices(triangle)),
    };
    WatertightRay::new(&ray).intersect(&vertices.map(Vec3A::from), ray.t_max).map(|(t, b1, b2)| Hit {
        triangle,
        t,
        b1,
        b2,
    })
}

/// Brute force over all triangles: the reference the BVH is tested against.
pub fn brute_force_closest_hit(scene: &Scene, ray: &Ray) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    for t in 0..scene.n_triangles() as u32 {
        if let Some(hit) = intersect_triangle(scene, ray, t)
            && best.is_none_or(|b| hit.t < b.t)
        {
            best = Some(hit);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{Rng, uniform_sphere};
    use crate::scene::{Material, NonFinitePolicy, SceneParts};
    use proptest::prelude::{ProptestConfig, any, prop_assert, prop_assert_eq, proptest};

    /// A random triangle soup plus a tessellated floor (to exercise shared edges).
    fn soup(seed: u64, n: usize, scale: f32) -> Scene {
        let mut rng = Rng::for_index(seed, 0);
        let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::splat(0.5))], ..Default::default() };
        for _ in 0..n {
            let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
            for _ in 0..3 {
                let v = c + (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 0.4;
                parts.positions.push(v * scale);
            }
            let i = parts.positions.len() as u32;
            parts.triangles.push([i - 3, i - 2, i - 1]);
            parts.material_ids.push(0);
        }
        add_grid(&mut parts, 8, -scale, 2.0 * scale);
        Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0
    }

    /// A k×k grid of quads in the plane y = `y`, spanning [-size/2, size/2]² in x and z.
    fn add_grid(parts: &mut SceneParts, k: u32, y: f32, size: f32) {
        add_quad_grid(parts, k, |u, v| Vec3::new((u - 0.5) * size, y, (v - 0.5) * size));
    }

    /// A k×k grid of quads whose vertex (u, v) ∈ [0, 1]² is at `at(u, v)`.
    fn add_quad_grid(parts: &mut SceneParts, k: u32, at: impl Fn(f32, f32) -> Vec3) {
        let base = parts.positions.len() as u32;
        for j in 0..=k {
            for i in 0..=k {
                parts.positions.push(at(i as f32 / k as f32, j as f32 / k as f32));
            }
        }
        for j in 0..k {
            for i in 0..k {
                let v = base + j * (k + 1) + i;
                parts.triangles.push([v, v + k + 1, v + 1]);
                parts.triangles.push([v + 1, v + k + 1, v + k + 2]);
                parts.material_ids.extend([0, 0]);
            }
        }
    }

    /// [`soup`] cut into `k` objects (each its own run of triangles and vertices), every
    /// object but the first at a random pose.
    fn posed_soup(seed: u64, n: usize, k: usize) -> Scene {
        let flat = soup(seed, n, 1.0);
        let mut parts = SceneParts {
            materials: flat.materials().to_vec(),
            positions: flat.positions().to_vec(),
            triangles: flat.triangles().to_vec(),
            material_ids: flat.material_ids().to_vec(),
            ..Default::default()
        };
        // Soup triangles own three vertices each; the floor grid comes last, one object.
        let per = n.div_ceil(k).max(1) as u32;
        let mut start = 0u32;
        while (start as usize) < n {
            let end = (start + per).min(n as u32);
            parts.objects.push(crate::ObjectPart {
                name: format!("o{start}"),
                triangles: start..end,
                pose: Pose::IDENTITY,
            });
            start = end;
        }
        let n_all = parts.triangles.len() as u32;
        parts.objects.push(crate::ObjectPart {
            name: "floor".into(),
            triangles: n as u32..n_all,
            pose: Pose::IDENTITY,
        });
        let mut scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let mut rng = Rng::for_index(seed, 7);
        for o in 1..scene.objects().len() {
            let t = (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 0.6;
            let axis = uniform_sphere(rng.next_vec2());
            let pose =
                Pose::new(t, glam::Quat::from_axis_angle(axis, rng.next_f32() * 6.0), 0.7 + 0.6 * rng.next_f32());
            scene.set_pose(o, pose.unwrap()).unwrap();
        }
        scene
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        /// Two levels, objects moved after the build (their BVHs at the rest pose): the hits
        /// are brute force's bit for bit, occlusion too.
        #[test]
        fn moved_objects_hit_as_brute_force(seed in any::<u64>(), n in 1usize..200, k in 1usize..6, rebuild in any::<bool>()) {
            let rest = posed_soup(seed, n, k);
            let mut scene = rest.clone();
            let mut bvh = Bvh::build(&scene);
            // Both ways of leaving the first group: rebuilt, or flagged.
            bvh.rebuild_up_to = if rebuild { usize::MAX } else { 0 };
            let mut rng = Rng::for_index(seed, 9);
            for round in 0..3 {
                if round > 0 {
                    let o = (rng.next_f32() * scene.objects().len() as f32) as usize % scene.objects().len();
                    let pose = Pose::new(
                        (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 0.8,
                        glam::Quat::from_rotation_y(rng.next_f32() * 3.0),
                        0.5 + rng.next_f32(),
                    ).unwrap();
                    scene.set_pose(o, pose).unwrap();
                    bvh.set_pose(&scene, o);
                }
                for _ in 0..200 {
                    let origin = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 3.0 - 1.5;
                    let ray = Ray::new(origin, uniform_sphere(rng.next_vec2()), f32::INFINITY);
                    let a = bvh.closest_hit(&ray);
                    let b = brute_force_closest_hit(&scene, &ray);
                    prop_assert_eq!(a, b);
                    let short = Ray::new(origin, ray.direction, rng.next_f32() * 2.0);
                    prop_assert_eq!(bvh.occluded(&short), brute_force_closest_hit(&scene, &short).is_some());
                }
            }
        }

        /// A ray leaving a moved object, given in its rest space: its own triangles tested
        /// with that ray, the others with it carried into the world, as brute force does;
        /// the same whether the own part is found, or given as known.
        #[test]
        fn leaving_rays_hit_as_brute_force(seed in any::<u64>(), n in 1usize..120, k in 1usize..5) {
            let mut scene = posed_soup(seed, n, k);
            let mut bvh = Bvh::build(&scene);
            let mut rng = Rng::for_index(seed, 11);
            let objects = scene.objects().len();
            for _ in 0..2 {
                let o = (rng.next_f32() * objects as f32) as usize % objects;
                let pose = Pose::new(
                    (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 0.8,
                    glam::Quat::from_rotation_x(rng.next_f32() * 3.0),
                    if rng.next_f32() < 0.5 { 1.0 } else { 0.5 + rng.next_f32() },
                ).unwrap();
                scene.set_pose(o, pose).unwrap();
                bvh.set_pose(&scene, o);
                for _ in 0..100 {
                    let object = (rng.next_f32() * objects as f32) as usize % objects;
                    let origin = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 3.0 - 1.5;
                    let ray = Ray::new(origin, uniform_sphere(rng.next_vec2()), f32::INFINITY);
                    let o = &scene.objects()[object];
                    let world = o.from_rest().map_or(ray, |p| ray.transformed(&p));
                    let test = WatertightRay::new(&ray);
                    let mut own: Option<Hit> = None;
                    let mut best: Option<Hit> = None;
                    for t in 0..scene.n_triangles() as u32 {
                        let hit = if o.triangles.contains(&t) && !o.at_rest() {
                            let v = scene.rest_vertices(t).map(Vec3A::from);
                            test.intersect(&v, ray.t_max).map(|(d, b1, b2)| Hit { triangle: t, t: d, b1, b2 })
                        } else {
                            intersect_triangle(&scene, &world, t)
                        };
                        if let Some(h) = hit {
                            if o.triangles.contains(&t) && own.is_none_or(|b| h.t < b.t) {
                                own = Some(h);
                            }
                            if best.is_none_or(|b| h.t < b.t) {
                                best = Some(h);
                            }
                        }
                    }
                    let found = bvh.closest_hit_leaving(&scene, object, o.from_rest().as_ref(), &ray, None);
                    prop_assert_eq!(found.hit, best);
                    prop_assert_eq!(found.ray, world);
                    if let Some(reported) = found.own {
                        prop_assert_eq!(reported, own.map(|h| h.triangle));
                        let hinted = bvh.closest_hit_leaving(&scene, object, o.from_rest().as_ref(), &ray, Some(reported));
                        prop_assert_eq!(hinted.hit, best);
                    } else {
                        prop_assert!(o.at_rest());
                    }
                }
            }
        }

        #[test]
        fn closest_hit_equals_brute_force(seed in any::<u64>(), n in 1usize..300) {
            let scene = soup(seed, n, 1.0);
            let bvh = Bvh::build(&scene);
            let mut rng = Rng::for_index(seed, 1);
            for _ in 0..200 {
                let origin = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 3.0 - 1.5;
                let ray = Ray::new(origin, uniform_sphere(rng.next_vec2()), f32::INFINITY);
                let a = bvh.closest_hit(&ray);
                let b = brute_force_closest_hit(&scene, &ray);
                prop_assert_eq!(a.map(|h| h.t), b.map(|h| h.t));
                if let (Some(a), Some(b)) = (a, b) {
                    // Equal t with different triangles is a tie between coplanar overlaps.
                    if a.triangle != b.triangle {
                        prop_assert_eq!(a.t, b.t);
                    }
                }
            }
        }

        #[test]
        fn occlusion_equals_brute_force(seed in any::<u64>(), n in 1usize..300, t_max in 0.01f32..4.0) {
            let scene = soup(seed, n, 1.0);
            let bvh = Bvh::build(&scene);
            let mut rng = Rng::for_index(seed, 2);
            for _ in 0..200 {
                let origin = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 3.0 - 1.5;
                let ray = Ray::new(origin, uniform_sphere(rng.next_vec2()), t_max);
                prop_assert_eq!(bvh.occluded(&ray), brute_force_closest_hit(&scene, &ray).is_some());
            }
        }

        /// Rays aimed exactly at shared edges and vertices of a tessellated plane never slip
        /// through it.
        #[test]
        fn shared_edges_are_watertight(seed in any::<u64>(), k in 2u32..40) {
            let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::ONE)], ..Default::default() };
            add_grid(&mut parts, k, 0.0, 2.0);
            let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
            let bvh = Bvh::build(&scene);
            let mut rng = Rng::for_index(seed, 3);
            for _ in 0..300 {
                // A point on a grid line (an edge shared by two triangles) or a diagonal.
                let i = (rng.next_u32() % (k - 1) + 1) as f32 / k as f32 - 0.5;
                let s = rng.next_f32() - 0.5;
                let target = match rng.next_u32() % 3 {
                    0 => Vec3::new(i * 2.0, 0.0, s * 1.8),
                    1 => Vec3::new(s * 1.8, 0.0, i * 2.0),
                    _ => Vec3::new(i * 2.0, 0.0, i * 2.0),
                };
                let mut d = uniform_sphere(rng.next_vec2());
                if d.y.abs() < 0.05 { d = Vec3::new(d.x, 0.5, d.z).normalize(); }
                let origin = target + d * (0.1 + rng.next_f32());
                let ray = Ray::new(origin, -d, f32::INFINITY);
                prop_assert!(bvh.closest_hit(&ray).is_some(), "ray {:?} slipped through at {}", ray, target);
                prop_assert!(bvh.occluded(&ray));
            }
        }

        /// Rays aimed exactly at the shared edges and vertices of a k×k grid (where two or
        /// more triangles give the same t, and edge functions are exactly zero), and at random,
        /// through a few loose triangles besides: the BVH's hits are brute force's, ties to
        /// the lower triangle id, whether the group is traversed or (at most [`SMALL_GROUP`]
        /// triangles) tested whole; a small group's lanes give the watertight test's hits bit
        /// for bit, or leave the triangle to it.
        #[test]
        fn ties_go_to_the_lower_id_in_any_group(seed in any::<u64>(), k in 1u32..5, extra in 0usize..8) {
            let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::ONE)], ..Default::default() };
            add_grid(&mut parts, k, 0.0, 2.0);
            let mut rng = Rng::for_index(seed, 12);
            for _ in 0..extra {
                let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
                let base = parts.positions.len() as u32;
                for _ in 0..3 {
                    parts.positions.push(c + (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 0.8);
                }
                parts.triangles.push([base, base + 1, base + 2]);
                parts.material_ids.push(0);
            }
            let Ok((scene, _)) = Scene::from_parts(parts, NonFinitePolicy::Reject) else { return Ok(()) };
            let bvh = Bvh::build(&scene);
            let small = bvh.groups[0].small.as_ref();
            prop_assert_eq!(small.is_some(), scene.n_triangles() <= SMALL_GROUP);
            let (mut hits, mut undecided) = (0, 0);
            for j in 0..300 {
                let ray = if j % 2 == 0 {
                    let origin = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 3.0 - 1.5;
                    Ray::new(origin, uniform_sphere(rng.next_vec2()), 0.5 + 3.0 * rng.next_f32())
                } else {
                    // A vertex or an edge midpoint of the grid (half its spacing apart), from
                    // above or below.
                    let pick = |r: u32| (r % (2 * k + 1)) as f32 / k as f32 - 1.0;
                    let target = Vec3::new(pick(rng.next_u32()), 0.0, pick(rng.next_u32()));
                    let mut d = uniform_sphere(rng.next_vec2());
                    if d.y.abs() < 0.05 { d = Vec3::new(d.x, 0.5, d.z).normalize(); }
                    Ray::new(target + d * (0.1 + rng.next_f32()), -d, f32::INFINITY)
                };
                prop_assert_eq!(bvh.closest_hit(&ray), brute_force_closest_hit(&scene, &ray), "ray {:?}", ray);
                prop_assert_eq!(bvh.occluded(&ray), brute_force_closest_hit(&scene, &ray).is_some());
                let Some(small) = small else { continue };
                let test = WatertightRay::new(&ray);
                let lanes = small.intersect(&test, ray.t_max);
                for (i, triangle) in bvh.triangles[..small.n].iter().enumerate() {
                    let scalar = test.intersect(triangle, ray.t_max);
                    let lane = if lanes.undecided & (1 << i) != 0 {
                        scalar
                    } else {
                        (lanes.hit & (1 << i) != 0).then(|| (lanes.t[i], lanes.b1[i], lanes.b2[i]))
                    };
                    // Bit for bit, -0.0 against 0.0 included.
                    prop_assert_eq!(lane.map(|h| [h.0, h.1, h.2].map(f32::to_bits)), scalar.map(|h| [h.0, h.1, h.2].map(f32::to_bits)), "triangle {} of ray {:?}", i, ray);
                    hits += scalar.is_some() as u32;
                    undecided += (lanes.undecided & (1 << i) != 0) as u32;
                }
            }
            // Rays at the grid's edges and vertices leave some lanes to the scalar test.
            prop_assert!(small.is_none() || (hits > 0 && undecided > 0), "{} hits, {} undecided", hits, undecided);
        }

        /// Rays spawned from a hit point never hit the surface they leave, at any scene scale
        /// from 1e-4 to 1e5, including rays in the tangent plane.
        #[test]
        fn spawned_rays_do_not_self_intersect(seed in any::<u64>(), exponent in -4i32..=5) {
            let scale = 10f32.powi(exponent) * 1.37;
            let scene = soup(seed, 60, scale);
            let bvh = Bvh::build(&scene);
            let mut rng = Rng::for_index(seed, 4);
            for _ in 0..300 {
                let t = rng.next_u32() % scene.n_triangles() as u32;
                let b = crate::sampling::uniform_triangle(rng.next_vec2());
                let p = scene.surface_point(t, b.x, b.y);
                let n = p.geometric_normal;
                let frame = crate::sampling::Frame::from_normal(n);
                let mut local = uniform_sphere(rng.next_vec2());
                if rng.next_u32().is_multiple_of(4) { local.z = 0.0; local = local.normalize(); }
                let d = frame.to_world(local).normalize();
                let ray = bvh.spawn_ray(p.position, n, d);
                if let Some(hit) = bvh.closest_hit(&ray) {
                    prop_assert!(hit.triangle != t, "self-hit at scale {} t = {}", scale, hit.t);
                }
            }
        }
    }

    /// Pitfall 2: a `-0.0` direction component must not lose hits.
    #[test]
    fn negative_zero_direction_hits() {
        let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::ONE)], ..Default::default() };
        add_grid(&mut parts, 16, 0.0, 2.0);
        // A second grid so the BVH has structure in every axis.
        add_grid(&mut parts, 16, 1.0, 2.0);
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let bvh = Bvh::build(&scene);
        let mut missed = 0;
        for i in 0..100 {
            let x = -0.95 + 1.9 * i as f32 / 99.0;
            for z in [-0.7f32, -0.2, 0.3, 0.8] {
                let dir = Vec3::new(-0.0, -1.0, -0.0);
                let ray = Ray::new(Vec3::new(x, 0.5, z), dir, f32::INFINITY);
                if bvh.closest_hit(&ray).is_none_or(|h| (h.t - 0.5).abs() > 1e-5) {
                    missed += 1;
                }
            }
        }
        assert_eq!(missed, 0);
    }

    /// Mean node visits per closest-hit ray from inside a unit box whose six walls are each
    /// tessellated into k×k quads.
    fn visits_in_tessellated_box(k: u32, params: BvhBuildParams, pad: bool) -> f64 {
        let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::ONE)], ..Default::default() };
        for axis in 0..3 {
            for side in [0.0f32, 1.0] {
                add_quad_grid(&mut parts, k, |u, v| match axis {
                    0 => Vec3::new(side, u, v),
                    1 => Vec3::new(u, side, v),
                    _ => Vec3::new(u, v, side),
                });
            }
        }
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let bvh = Bvh::build_inner(&scene, params, pad);
        let mut rng = Rng::for_index(9, 9);
        let n = 4000;
        let total: u64 = (0..n)
            .map(|_| {
                let origin = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 0.9 + 0.05;
                let ray = Ray::new(origin, uniform_sphere(rng.next_vec2()), f32::INFINITY);
                bvh.closest_hit_counting(&ray).1 as u64
            })
            .sum();
        total as f64 / n as f64
    }

    /// Pitfall 1: on finely tessellated axis-aligned walls (flat triangle boxes) obvhs' stock
    /// presets degenerate — node visits per ray grow with the tessellation — and
    /// `search_depth_threshold = 0` alone prevents it; padded boxes (pitfall 4) prevent it
    /// too. Measured with obvhs 0.4 (visits/ray at k = 8 → 32 → 128): stock fast_build
    /// 11 → 35 → 118, ours 3.2 → 4.6 → 6.0 unpadded, 3.1 → 5.0 → 6.4 padded.
    #[test]
    fn node_visits_do_not_grow_with_wall_tessellation() {
        let (coarse, fine) = (8, 96);
        // Our parameters without padding: healthy on their own (log growth).
        let ours = (
            visits_in_tessellated_box(coarse, build_params(), false),
            visits_in_tessellated_box(fine, build_params(), false),
        );
        assert!(ours.1 < 2.0 * ours.0 + 2.0, "ours, unpadded: {ours:?}");
        // What we build: parameters and padding.
        let built = (
            visits_in_tessellated_box(coarse, build_params(), true),
            visits_in_tessellated_box(fine, build_params(), true),
        );
        assert!(built.1 < 2.0 * built.0 + 2.0, "ours, padded: {built:?}");
        // The pitfall is real: the stock preset on flat boxes degenerates (this is what the
        // assertions above would see if `search_depth_threshold = 0` were dropped).
        let stock = (
            visits_in_tessellated_box(coarse, BvhBuildParams::fast_build(), false),
            visits_in_tessellated_box(fine, BvhBuildParams::fast_build(), false),
        );
        assert!(
            stock.1 > 4.0 * stock.0,
            "stock fast_build no longer degenerates: {stock:?}; the workaround may be obsolete"
        );
    }

    /// Pitfall 4: without padding, a ray through the corner where flat leaf boxes meet can
    /// miss; this is the ray (found by `shared_edges_are_watertight`) that did.
    #[test]
    fn padded_boxes_keep_the_corner_hit() {
        let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::ONE)], ..Default::default() };
        add_grid(&mut parts, 12, 0.0, 2.0);
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let ray = Ray::new(
            Vec3::new(0.22055171, 0.29727578, 0.8724968),
            Vec3::new(-0.23270611, -0.3136584, -0.9205793).normalize(),
            f32::INFINITY,
        );
        assert!(brute_force_closest_hit(&scene, &ray).is_some());
        assert!(Bvh::build(&scene).closest_hit(&ray).is_some());
        // Unpadded boxes lose it (documenting that the padding is what keeps it).
        assert!(Bvh::build_inner(&scene, build_params(), false).closest_hit(&ray).is_none());
    }

    /// Pitfall 6: an occlusion query ends at its first hit. A segment through 64 stacked
    /// floors is occluded by the first; without the workaround it visits every floor's nodes
    /// (measured: 4 visits with it, 18 without, and 10 for the closest hit).
    #[test]
    fn occlusion_stops_at_the_first_hit() {
        let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::ONE)], ..Default::default() };
        for layer in 0..64 {
            add_grid(&mut parts, 4, layer as f32 * 0.1, 2.0);
        }
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let bvh = Bvh::build(&scene);
        let through_all = Ray::new(Vec3::new(0.13, -0.05, 0.21), Vec3::Y, 7.0);
        let (occluded, visits) = bvh.occluded_counting(&through_all);
        let (_, closest_visits) = bvh.closest_hit_counting(&through_all);
        assert!(occluded);
        assert!(
            visits <= closest_visits && visits < 16,
            "{visits} visits for an occlusion query ended by its first triangle (closest hit: {closest_visits})"
        );
    }

    #[test]
    fn spawn_ray_to_stops_short_of_its_target_surface() {
        let mut parts = SceneParts { materials: vec![Material::diffuse("m", Vec3::ONE)], ..Default::default() };
        add_grid(&mut parts, 4, 0.0, 2.0);
        add_grid(&mut parts, 4, 1.0, 2.0);
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let bvh = Bvh::build(&scene);
        let ray = bvh.spawn_ray_to(Vec3::new(0.1, 0.0, 0.1), Vec3::Y, Vec3::new(-0.3, 1.0, 0.2)).unwrap();
        assert!(!bvh.occluded(&ray));
        let ray = Ray::new(Vec3::new(0.1, 0.5, 0.1), Vec3::Y, 0.6);
        assert!(bvh.occluded(&ray));
    }
}
