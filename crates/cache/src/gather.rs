//! Final gathering at a cache point: N gather rays in the paper's quasi-Monte Carlo
//! directions (docs/METHOD.md eqs. 1–6), recorded as hit records.

use crate::point::{ChainRecord, HitRecord};
use crate::ward::harmonic_mean_distance;
use geometry::sampling::{Frame, GatherOffset, Rng, gather_direction_local};
use geometry::{Bvh, Hit, Ray, Scene, Specular};
use glam::Vec3;
use photons::trace::{fresnel_dielectric, reflect, refract};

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

/// Stream for the glass choices of specular chains (per point and ray).
const CHAIN_STREAM: u64 = 0x6368_6169_6e73; // "chains"

/// Mirror and glass bounces a gather ray follows to a diffuse surface; a longer chain is
/// recorded as a miss (it carries at most the product of that many reflectances).
pub const MAX_CHAIN: u32 = 8;

/// A point where gathering happens: position and normals turned to the gathered side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GatherSite {
    pub position: Vec3,
    /// Unit geometric normal on the gathered side.
    pub geometric_normal: Vec3,
    /// Unit shading normal on the gathered side (the hemisphere's axis).
    pub shading_normal: Vec3,
    /// The scene triangle under the point.
    pub triangle: u32,
}

impl GatherSite {
    /// The site in its object's rest space ([`geometry::Object::to_rest`]; itself, bit for
    /// bit, while the object is at rest), with its triangle's rest-space geometric normal
    /// turned to its side ([`GatherSite::at_rest`]).
    pub fn to_rest(&self, scene: &Scene) -> GatherSite {
        match scene.objects()[scene.object_of(self.triangle)].to_rest() {
            None => *self,
            Some(p) => GatherSite::at_rest(
                scene,
                p.transform_point(self.position),
                p.transform_normal(self.shading_normal),
                self.triangle,
            ),
        }
    }

    /// The site of a cache point kept in its object's rest space (position, shading normal),
    /// with its triangle's rest-space geometric normal turned to the point's side.
    pub fn at_rest(scene: &Scene, position: Vec3, shading_normal: Vec3, triangle: u32) -> GatherSite {
        let g = scene.rest_geometric_normal(triangle);
        let geometric_normal = if g.dot(shading_normal) >= 0.0 { g } else { -g };
        GatherSite { position, geometric_normal, shading_normal, triangle }
    }

    /// A site given in its object's rest space, in the world.
    pub fn from_rest(&self, scene: &Scene) -> GatherSite {
        match scene.objects()[scene.object_of(self.triangle)].from_rest() {
            None => *self,
            Some(p) => {
                let shading_normal = p.transform_normal(self.shading_normal);
                let g = scene.geometric_normal(self.triangle);
                let geometric_normal = if g.dot(shading_normal) >= 0.0 { g } else { -g };
                GatherSite {
                    position: p.transform_point(self.position),
                    geometric_normal,
                    shading_normal,
                    triangle: self.triangle,
                }
            }
        }
    }
}

/// The result of gathering: the hit records (sample fields still unset), the specular chains
/// of the rays that had one (`hit` = the ray's index here), the raw harmonic mean
/// distance, m, and the [`feature_length`], m.
pub struct Gathered {
    pub hits: Vec<HitRecord>,
    pub chains: Vec<ChainRecord>,
    pub harmonic_mean_distance: f32,
    pub feature_length: f32,
    /// Where the rays left from, in the object's rest space (what a cache keeps, so that a
    /// later gather of the point traces the same rays) and in the world (where the point is).
    pub rest_site: GatherSite,
    pub site: GatherSite,
    /// Per ray, the closest hit on the point's own object ([`OWN_UNKNOWN`] while the object
    /// is not separated in the BVH, [`HitRecord::MISS`] for none).
    pub own: Vec<u32>,
}

/// An own-object hit not known ([`Gathered::own`]).
pub const OWN_UNKNOWN: u32 = u32::MAX - 1;

/// An own-object hit as [`Bvh::closest_hit_leaving`] takes and gives it, from its
/// [`Gathered::own`] code.
pub fn own_hint(code: u32) -> Option<Option<u32>> {
    match code {
        OWN_UNKNOWN => None,
        HitRecord::MISS => Some(None),
        t => Some(Some(t)),
    }
}

/// The [`Gathered::own`] code of what [`Bvh::closest_hit_leaving`] said.
pub fn own_code(own: Option<Option<u32>>) -> u32 {
    match own {
        None => OWN_UNKNOWN,
        Some(None) => HitRecord::MISS,
        Some(Some(t)) => t,
    }
}

/// The size of the features that make a point's R_k small: the smallest
/// [`geometry::Object::size`] among the object the point lies on (`triangle`) and the
/// objects of the hit records whose ray's first surface lies nearer than the harmonic mean
/// distance, m. R_k's lower clamp is a fraction of it
/// ([`crate::placement::RadiusClamp`]), so a contact or a crevice is resolved at the scale
/// of the objects that make it, however large the room around them.
pub fn feature_length(scene: &Scene, triangle: u32, hits: &[HitRecord], distances: &[f32], harmonic_mean: f32) -> f32 {
    let objects = scene.objects();
    let size = |t: u32| objects[scene.object_of(t)].size();
    hits.iter()
        .zip(distances)
        .filter(|(hit, d)| !hit.is_miss() && **d <= harmonic_mean)
        .map(|(hit, _)| size(hit.triangle))
        .fold(size(triangle), f32::min)
}

/// Traces the N gather rays at world site `site`, each through mirrors and glass to its first
/// diffuse surface ([`follow_chain`]). `seed` (the placement candidate's index) picks the
/// pattern rotation and the glass choices, so the same seed always traces the same rays. The
/// rays leave from the site carried into its object's rest space ([`gather_at_rest`]).
pub fn gather(scene: &Scene, bvh: &Bvh, site: &GatherSite, pattern: &GatherPattern, seed: u32) -> Gathered {
    gather_at_rest(scene, bvh, &site.to_rest(scene), pattern, seed)
}

/// [`gather`] from a site given in its object's rest space: the gather of an existing point,
/// whose rays are the same rays in its object's space wherever the object is.
pub fn gather_at_rest(
    scene: &Scene,
    bvh: &Bvh,
    rest_site: &GatherSite,
    pattern: &GatherPattern,
    seed: u32,
) -> Gathered {
    let rays = GatherRays::leaving(scene, rest_site, pattern, seed, None);
    let mut hits = Vec::with_capacity(pattern.n as usize);
    let mut own = Vec::with_capacity(pattern.n as usize);
    let mut chains = Vec::new();
    let mut distances = Vec::with_capacity(pattern.n as usize);
    for i in 0..pattern.n {
        let traced = rays.trace(scene, bvh, i, None);
        distances.push(traced.first_distance);
        hits.push(traced.hit);
        own.push(own_code(traced.own));
        chains.extend(traced.chain);
    }
    let harmonic_mean = harmonic_mean_distance(distances.iter().copied());
    let feature_length = feature_length(scene, rest_site.triangle, &hits, &distances, harmonic_mean);
    Gathered {
        hits,
        chains,
        harmonic_mean_distance: harmonic_mean,
        feature_length,
        rest_site: *rest_site,
        site: rest_site.from_rest(scene),
        own,
    }
}

/// The gather rays of one site: ray `i` is the same ray whenever it is asked for, so a move
/// can re-trace some of a point's rays and keep the others. Made by [`GatherRays::leaving`],
/// the site is in its object's rest space and the rays are too ([`GatherRays::ray`]); the
/// gradients are given in the world.
pub struct GatherRays<'a> {
    frame: Frame,
    site: GatherSite,
    /// The site's object, and its rest space → world (`None`: the same).
    object: usize,
    from_rest: Option<geometry::Pose>,
    pattern: GatherPattern,
    rotation: f32,
    seed: u32,
    /// The pattern's local directions, when it is not rotated per point
    /// ([`GatherPattern::local_directions`]): the same numbers, computed once.
    local: Option<&'a [Vec3]>,
}

/// [`GatherRays::strata`] of a pattern of `n` rays.
fn grid_of(n: u32) -> Option<(u32, u32)> {
    let ideal = (std::f32::consts::PI * n as f32).sqrt();
    let most = 1u32 << n.trailing_zeros().min(16);
    let sectors = (0..=most.trailing_zeros())
        .map(|b| 1u32 << b)
        .min_by(|a, b| (*a as f32 / ideal).ln().abs().total_cmp(&(*b as f32 / ideal).ln().abs()))?;
    (sectors >= 4).then_some((n / sectors, sectors))
}

/// What the gradients of one pattern need, the same for every point (computed once per
/// pattern, [`GatherPattern::gradient_table`]), in the unrotated pattern's frame: the
/// points' frames and rotations turn the sums, not each term.
#[derive(Clone, Debug, Default)]
pub struct GradientTable {
    /// Per ray, what it adds to the rotational gradient per unit of its value (Ward &
    /// Heckbert 1992, for any cosine-distributed pattern): turning the normal by a small
    /// rotation vector δ changes cos θ_i by δ · (n × ω_i), so the estimate (1/N) Σ v_i of
    /// E = ∫ L cos θ dω with pdf cos θ / π changes by δ · (1/N) Σ v_i (n × ω_i) / cos θ_i.
    /// cos θ_i is taken no smaller than the first stratum's midpoint, √(½/N) (the paper's
    /// ray 0 lies in the tangent plane). 1/rad.
    rotational: Vec<glam::Vec2>,
    /// The boundaries between neighbouring cells of the pattern's grid
    /// ([`GatherRays::strata`]), for the translational gradient; empty when the pattern is
    /// not a grid.
    boundaries: Vec<Boundary>,
}

/// A boundary between the cells of rays `here` and `other`: moving the point trades
/// projected solid angle between them at `weight` (direction × extent) over the nearer
/// surface's distance.
#[derive(Clone, Copy, Debug)]
struct Boundary {
    here: u32,
    other: u32,
    weight: glam::Vec2,
}

impl GatherPattern {
    /// The table [`GatherRays::rotational_gradient`] and
    /// [`GatherRays::translational_gradient`] read.
    pub fn gradient_table(&self) -> GradientTable {
        let min_cos = (0.5 / self.n.max(1) as f32).sqrt();
        let rotational =
            self.unrotated_directions().iter().map(|l| glam::Vec2::new(-l.y, l.x) / l.z.max(min_cos)).collect();
        let mut boundaries = Vec::new();
        if let Some((strata, sectors)) = grid_of(self.n) {
            let ray = |j: u32, k: u32| ray_of_cell(j, k, sectors);
            let d_phi = std::f32::consts::TAU / sectors as f32;
            let turn = |t: f32| {
                let (sin, cos) = (std::f32::consts::TAU * (t / sectors as f32)).sin_cos();
                glam::Vec2::new(cos, sin)
            };
            for k in 0..sectors {
                let (u, boundary) = (turn(k as f32 + 0.5), turn(k as f32));
                let v = glam::Vec2::new(-boundary.y, boundary.x);
                for j in 0..strata {
                    // Stratum j spans cos²θ ∈ [j, j + 1] / strata: larger j lies nearer the normal.
                    let (e_low, e_high) = (j as f32 / strata as f32, (j + 1) as f32 / strata as f32);
                    // The boundary of constant φ between sector k and the one before it.
                    let sin_span = (1.0 - e_low).sqrt() - (1.0 - e_high).max(0.0).sqrt();
                    boundaries.push(Boundary { here: ray(j, k), other: ray(j, k + sectors - 1), weight: v * sin_span });
                    if j + 1 < strata {
                        // The circle cos²θ = e_high between stratum j (outer) and j + 1 (inner).
                        let sin_b = (1.0 - e_high).max(0.0).sqrt();
                        boundaries.push(Boundary {
                            here: ray(j, k),
                            other: ray(j + 1, k),
                            weight: u * (d_phi * sin_b * e_high),
                        });
                    }
                }
            }
        }
        GradientTable { rotational, boundaries }
    }

    /// The local (z = normal) directions of an unrotated pattern, for [`GatherRays::leaving`]:
    /// `None` for a rotated one (each point's differ).
    pub fn local_directions(&self) -> Option<Vec<Vec3>> {
        (!self.rotate).then(|| self.unrotated_directions())
    }

    /// The pattern's local directions before any per-point rotation (for
    /// [`GatherRays::may_enter`]).
    pub fn unrotated_directions(&self) -> Vec<Vec3> {
        (0..self.n).map(|i| gather_direction_local(i, self.n, self.offset, 0.0)).collect()
    }
}

/// See [`GatherRays::ball_filter`]: the direction to a ball's centre and the geometric
/// normal in a site's local frame, and the cosine below which a ray misses the ball
/// (−∞: every ray may enter).
#[derive(Clone, Copy, Debug)]
pub struct BallFilter {
    towards: Vec3,
    cos_limit: f32,
    geometric: Vec3,
}

/// What one gather ray found.
pub struct TracedRay {
    /// Distance to the first surface met (specular or not), m; infinite for a miss.
    pub first_distance: f32,
    pub hit: HitRecord,
    /// Its chain through mirrors and glass, if it had one (`hit` = the ray's index).
    pub chain: Option<ChainRecord>,
    /// Its closest hit on the site's own object, when the BVH tells it apart
    /// ([`Bvh::closest_hit_leaving`]).
    pub own: Option<Option<u32>>,
}

impl<'a> GatherRays<'a> {
    /// The rays of a site at rest, or of one whose object is not to be told apart (tests of
    /// the pattern alone).
    pub fn new(site: &GatherSite, pattern: &GatherPattern, seed: u32) -> GatherRays<'a> {
        let rotation = if pattern.rotate { Rng::for_index(ROTATION_STREAM, seed as u64).next_f32() } else { 0.0 };
        GatherRays {
            frame: Frame::from_normal(site.shading_normal),
            site: *site,
            object: usize::MAX,
            from_rest: None,
            pattern: *pattern,
            rotation,
            seed,
            local: None,
        }
    }

    /// The rays leaving `rest_site` (in its object's rest space) of `scene`, reading the
    /// pattern's directions from `table` ([`GatherPattern::local_directions`] of the same
    /// pattern) if there is one.
    pub fn leaving(
        scene: &Scene,
        rest_site: &GatherSite,
        pattern: &GatherPattern,
        seed: u32,
        table: Option<&'a [Vec3]>,
    ) -> GatherRays<'a> {
        let object = scene.object_of(rest_site.triangle);
        GatherRays {
            local: table.filter(|t| t.len() == pattern.n as usize && !pattern.rotate),
            object,
            from_rest: scene.objects()[object].from_rest(),
            ..GatherRays::new(rest_site, pattern, seed)
        }
    }

    /// A conservative test for the rays that may enter the ball (`center`, `radius`, in the
    /// world): a cone around the direction to its centre, read off the pattern's local
    /// directions — a few multiply-adds a ray instead of making the ray. Rays whose
    /// direction [`GatherRays::ray`] mirrors above the geometric tangent plane always pass.
    pub fn ball_filter(&self, center: Vec3, radius: f32) -> BallFilter {
        let (center, radius) = match &self.from_rest {
            None => (center, radius),
            Some(p) => (p.inverse_transform_point(center), radius / p.scale),
        };
        let v = center - self.site.position;
        let distance = v.length();
        // Within (or nearly within) the ball, or a degenerate one: every ray may enter.
        let outside = distance > 1.01 * radius + 1e-6;
        if !outside || !v.is_finite() {
            return BallFilter { towards: Vec3::ZERO, cos_limit: f32::NEG_INFINITY, geometric: Vec3::ZERO };
        }
        let sin = radius / distance;
        // In the unrotated pattern's frame: a point's pattern is the unrotated one turned by
        // its rotation about the normal.
        let (sin_r, cos_r) = (std::f32::consts::TAU * self.rotation).sin_cos();
        let unturn = |w: Vec3| Vec3::new(w.x * cos_r + w.y * sin_r, w.y * cos_r - w.x * sin_r, w.z);
        BallFilter {
            towards: unturn(self.frame.to_local(v / distance)),
            // A margin of 1e-4 in the cosine for the rounding of directions and frames.
            cos_limit: (1.0 - sin * sin).max(0.0).sqrt() - 1e-4,
            geometric: unturn(self.frame.to_local(self.site.geometric_normal)),
        }
    }

    /// Whether ray `i` may enter `filter`'s ball ([`GatherRays::ball_filter`]); `unrotated`
    /// is the pattern's [`GatherPattern::unrotated_directions`].
    #[inline]
    pub fn may_enter(&self, filter: &BallFilter, i: u32, unrotated: &[Vec3]) -> bool {
        if filter.cos_limit == f32::NEG_INFINITY {
            return true;
        }
        let l = unrotated[i as usize];
        l.dot(filter.geometric) < 0.0 || l.dot(filter.towards) >= filter.cos_limit
    }

    /// The object the rays leave.
    pub fn object(&self) -> usize {
        self.object
    }

    /// The triangle under the site.
    pub fn site_triangle(&self) -> u32 {
        self.site.triangle
    }

    /// Gather ray `i` in the world (the ray [`Bvh::closest_hit_leaving`] traces beyond the
    /// site's own object).
    #[inline]
    pub fn world_ray(&self, bvh: &Bvh, i: u32) -> Ray {
        let ray = self.ray(bvh, i);
        self.from_rest.map_or(ray, |p| ray.transformed(&p))
    }

    /// A vector of the rays' (rest) space in the world.
    #[inline]
    fn in_world(&self, v: Vec3) -> Vec3 {
        match &self.from_rest {
            None => v,
            Some(p) => p.rotation * v,
        }
    }

    /// World distance of a `t` along a ray ([`GatherRays::ray`]), m.
    #[inline]
    pub fn world_distance(&self, t: f32) -> f32 {
        match &self.from_rest {
            None => t,
            Some(p) => t * p.scale,
        }
    }

    /// The pattern's direction `i` in the point's frame (z = the shading normal).
    #[inline]
    fn local_direction(&self, i: u32) -> Vec3 {
        match self.local {
            Some(table) => table[i as usize],
            None => gather_direction_local(i, self.pattern.n, self.pattern.offset, self.rotation),
        }
    }

    /// Tangent vectors of the unrotated pattern's frame (z = the shading normal, before the
    /// point's rotation about it) in world space: how [`GradientTable`]'s sums become
    /// gradients. Linear, so a sum of weights turns as one.
    #[inline]
    fn tangents_in_world(&self, v: [glam::Vec2; 3]) -> [Vec3; 3] {
        let (sin_r, cos_r) = (std::f32::consts::TAU * self.rotation).sin_cos();
        v.map(|v| {
            let turned = Vec3::new(v.x * cos_r - v.y * sin_r, v.x * sin_r + v.y * cos_r, 0.0);
            self.in_world(self.frame.to_world(turned))
        })
    }

    /// The rotational gradient per colour channel, W/m² per radian (world space), from each
    /// ray's value `values[i]` (ρ·E of its hit, W/m²; zero for a miss): (1/N) Σ_i v_i w_i
    /// with w_i = `table`'s rotational weight of ray i, turned into the world.
    pub fn rotational_gradient(&self, table: &GradientTable, values: &[Vec3]) -> [Vec3; 3] {
        let mut sum = [glam::Vec2::ZERO; 3];
        for (w, v) in table.rotational.iter().zip(values) {
            for (s, c) in sum.iter_mut().zip(v.to_array()) {
                *s += *w * c;
            }
        }
        let inv_n = 1.0 / values.len().max(1) as f32;
        self.tangents_in_world(sum.map(|s| s * inv_n))
    }

    /// The pattern as Ward & Heckbert's stratified grid: the paper's directions (e0 = cos²θ
    /// in N equal steps, e1 = the radical inverse of i in base 2) hold exactly one ray in each
    /// cell of N/S strata of cos²θ by S sectors of φ, for S any power of two dividing N — a
    /// run of S consecutive indices is one stratum, and their last log₂S bits, reversed, are
    /// the leading bits of e1, so they visit every sector once. S is chosen nearest Ward's
    /// proportion, S ≈ √(πN) (N = 200: 25 × 8; N = 256: 8 × 32). `None` when fewer than 4
    /// sectors are possible. (strata, sectors).
    pub fn strata(&self) -> Option<(u32, u32)> {
        grid_of(self.pattern.n)
    }

    /// The translational gradient of the irradiance per colour channel, W/m³ (world space,
    /// in the tangent plane), from each ray's value `values[i]` (ρ·E of its hit, W/m²: π ×
    /// the radiance it brings back; zero for a miss) and `inv_distances[i]` (1 / the distance
    /// to its first surface, 1/m; 0 for a miss or unknown). Ward & Heckbert 1992: moving the
    /// point shifts every boundary between two neighbouring cells as the nearer of their two
    /// surfaces dictates, trading projected solid angle between them:
    ///
    /// ```text
    /// ∇E = Σ_k u_k Δφ Σ_j sin θ_j cos² θ_j (L_outer − L_inner) / min(r)
    ///    + Σ_k v_k Σ_j (sin θ_j⁺ − sin θ_j⁻) (L_k − L_(k−1)) / min(r)
    /// ```
    ///
    /// over the boundaries of constant θ (u_k: the sector's mid azimuth) and of constant φ
    /// (v_k: perpendicular to it), listed in `table` (this point's pattern's). Zero for a
    /// pattern that is not a grid ([`Self::strata`]).
    pub fn translational_gradient(&self, table: &GradientTable, values: &[Vec3], inv_distances: &[f32]) -> [Vec3; 3] {
        if table.boundaries.is_empty() || values.len() != table.rotational.len() {
            return [Vec3::ZERO; 3];
        }
        let mut gradient = [glam::Vec2::ZERO; 3];
        for b in &table.boundaries {
            let (here, other) = (b.here as usize, b.other as usize);
            let dl = (values[here] - values[other]) * (inv_distances[here].max(inv_distances[other]));
            for (g, d) in gradient.iter_mut().zip(dl.to_array()) {
                *g += b.weight * d;
            }
        }
        self.tangents_in_world(gradient.map(|g| g * std::f32::consts::FRAC_1_PI))
    }

    /// Gather ray `i`, leaving the surface (in the site's space: its object's rest space).
    #[inline]
    pub fn ray(&self, bvh: &Bvh, i: u32) -> Ray {
        let ng = self.site.geometric_normal;
        let mut direction = self.frame.to_world(self.local_direction(i));
        // A direction above the shading hemisphere but below the geometric tangent plane
        // (possible where shading and geometric normals differ) is mirrored back above it.
        let below = direction.dot(ng);
        if below < 0.0 {
            direction -= 2.0 * below * ng;
        }
        let direction = direction.try_normalize().unwrap_or(self.site.shading_normal);
        // The paper's ray i = 0 lies in the tangent plane: spawn_ray offsets it to the
        // gathered side, so it neither hits its own surface nor produces a NaN.
        bvh.spawn_ray(self.site.position, ng, direction)
    }

    /// Traces ray `i` through mirrors and glass to its first diffuse surface;
    /// `own` is its closest hit on the site's own object if known
    /// ([`Bvh::closest_hit_leaving`]).
    pub fn trace(&self, scene: &Scene, bvh: &Bvh, i: u32, own: Option<Option<u32>>) -> TracedRay {
        let ray = self.ray(bvh, i);
        // R_k is the distance to the geometry around the point: the first surface met,
        // specular or not.
        let (first, world, own) = if self.object == usize::MAX {
            (bvh.closest_hit(&ray), ray, None)
        } else {
            let leaving = bvh.closest_hit_leaving(scene, self.object, self.from_rest.as_ref(), &ray, own);
            (leaving.hit, leaving.ray, leaving.own)
        };
        self.traced_from(scene, bvh, i, first, world, own)
    }

    /// What [`GatherRays::trace`] makes of ray `i` given what its traversal found: its first
    /// surface `first` (specular or not), the ray in the world `world`
    /// ([`GatherRays::world_ray`]) and its own-object hit `own` as
    /// [`Bvh::closest_hit_leaving`] reports it.
    pub fn traced_from(
        &self,
        scene: &Scene,
        bvh: &Bvh,
        i: u32,
        first: Option<Hit>,
        world: Ray,
        own: Option<Option<u32>>,
    ) -> TracedRay {
        let first_distance = first.map_or(f32::INFINITY, |h| self.world_distance(h.t));
        // A chain goes on in the world, along a unit direction.
        let world = if self.from_rest.is_some_and(|p| p.scale != 1.0) {
            Ray { direction: world.direction.normalize(), ..world }
        } else {
            world
        };
        match first.map(|hit| follow_chain(scene, bvh, world, hit, self.seed, i)) {
            Some(Chain::Diffuse { hit, via }) => TracedRay {
                first_distance,
                hit: HitRecord::new(hit.triangle, hit.b1, hit.b2),
                chain: via.map(|(throughput, front)| ChainRecord {
                    hit: i,
                    throughput: throughput.to_array(),
                    front: front as u32,
                }),
                own,
            },
            Some(Chain::Lost) | None => TracedRay { first_distance, hit: HitRecord::miss(), chain: None, own },
        }
    }
}

/// The ray in cell (stratum `j` of cos²θ, sector `k` of φ, taken modulo `sectors`) of a
/// pattern with `sectors` sectors ([`GatherRays::strata`]): j·sectors, plus k's
/// log₂(sectors) bits reversed.
fn ray_of_cell(j: u32, k: u32, sectors: u32) -> u32 {
    let bits = sectors.trailing_zeros();
    j * sectors + if bits == 0 { 0 } else { (k % sectors).reverse_bits() >> (32 - bits) }
}

/// Where a gather ray ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Chain {
    /// At a diffuse surface; `via` is `None` when the ray hit it directly, else the product
    /// of the specular reflectances on the way and whether the last segment arrived on the
    /// side of the triangle's geometric normal.
    Diffuse { hit: Hit, via: Option<(Vec3, bool)> },
    /// Left the scene after a specular bounce, or exceeded [`MAX_CHAIN`] bounces.
    Lost,
}

/// Follows gather ray `i` of the point with `seed`, whose first hit is `first`, through
/// mirrors (reflect, weight = albedo) and glass (reflect with the Fresnel probability, else
/// refract, weight = albedo: the choice's probability cancels its Fresnel factor; total
/// internal reflection reflects) to its first diffuse surface. The choices draw from
/// `Rng::for_index(CHAIN_STREAM ^ seed, i)`, so the chain depends only on the scene and the
/// ray's index.
pub fn follow_chain(scene: &Scene, bvh: &Bvh, mut ray: Ray, first: Hit, seed: u32, i: u32) -> Chain {
    let mut hit = first;
    let mut throughput = Vec3::ONE;
    let mut rng = None;
    for bounce in 0..=MAX_CHAIN {
        let material = scene.material(hit.triangle);
        if material.specular == Specular::None {
            let via = (bounce > 0).then(|| (throughput, scene.geometric_normal(hit.triangle).dot(ray.direction) < 0.0));
            return Chain::Diffuse { hit, via };
        }
        if bounce == MAX_CHAIN {
            break;
        }
        let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
        let wo = -ray.direction;
        let front = point.geometric_normal.dot(wo) >= 0.0;
        let ns = if front { point.shading_normal } else { -point.shading_normal };
        throughput *= scene.albedo(&point);
        let direction = match material.specular {
            Specular::Dielectric { ior } => {
                let eta = if front { 1.0 / ior } else { ior };
                let u = rng.get_or_insert_with(|| Rng::for_index(CHAIN_STREAM ^ seed as u64, i as u64)).next_f32();
                match refract(ray.direction, ns, eta) {
                    Some(t) if u >= fresnel_dielectric(wo.dot(ns).clamp(0.0, 1.0), eta) => t,
                    _ => reflect(ray.direction, ns),
                }
            }
            _ => reflect(ray.direction, ns),
        };
        let Some(direction) = direction.try_normalize() else { break };
        ray = bvh.spawn_ray(point.position, point.geometric_normal, direction);
        match bvh.closest_hit(&ray) {
            Some(next) => hit = next,
            None => break,
        }
    }
    Chain::Lost
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The strata the translational gradient reads: every cell of the grid holds exactly one
    /// ray, for the paper's N = 200, powers of two, rotated patterns and both offsets; no grid
    /// with fewer than 4 sectors.
    #[test]
    fn the_pattern_is_a_stratified_grid() {
        let site = GatherSite { position: Vec3::ZERO, geometric_normal: Vec3::Z, shading_normal: Vec3::Z, triangle: 0 };
        for (n, want) in [(200, (25, 8)), (256, (8, 32)), (64, (4, 16)), (128, (8, 16)), (4, (1, 4))] {
            for (offset, rotate) in [(GatherOffset::Midpoint, false), (GatherOffset::Paper, true)] {
                let pattern = GatherPattern { n, offset, rotate };
                let rays = GatherRays::new(&site, &pattern, 7);
                let (strata, sectors) = rays.strata().expect("a grid");
                assert_eq!((strata, sectors), want, "N = {n}");
                let mut seen = vec![0; n as usize];
                for i in 0..n {
                    let d = rays.local_direction(i);
                    // cos²θ picks the stratum, φ − the pattern's rotation the sector.
                    let j = ((d.z * d.z * strata as f32 + 1e-4) as u32).min(strata - 1);
                    let turns = (d.y.atan2(d.x) / std::f32::consts::TAU - rays.rotation).rem_euclid(1.0);
                    let k = ((turns * sectors as f32 + 1e-4) as u32) % sectors;
                    assert_eq!(ray_of_cell(j, k, sectors), i, "N = {n}, ray {i}");
                    seen[(j * sectors + k) as usize] += 1;
                }
                assert!(seen.iter().all(|&c| c == 1), "N = {n}: cells {seen:?}");
            }
        }
        for n in [3, 6, 50] {
            let rays = GatherRays::new(&site, &GatherPattern { n, offset: GatherOffset::Midpoint, rotate: false }, 0);
            assert_eq!(rays.strata(), None, "N = {n}");
        }
    }

    /// The ball filter lets through every ray that enters the ball (many balls, near and
    /// far, tilted shading normals so that some rays are mirrored, patterns rotated or not),
    /// and keeps out most of those that pass a small far ball by.
    #[test]
    fn ball_filter_keeps_every_ray_that_enters() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let bvh = Bvh::build(&scene);
        let (mut entering, mut kept_out, mut missing) = (0, 0, 0);
        for rotate in [false, true] {
            let pattern = GatherPattern { n: 200, offset: GatherOffset::Paper, rotate };
            let table = pattern.local_directions();
            let unrotated = pattern.unrotated_directions();
            for case in 0..200u64 {
                let mut rng = Rng::for_index(0xba11, case);
                let mut unit = || geometry::sampling::uniform_sphere(glam::Vec2::new(rng.next_f32(), rng.next_f32()));
                let ng = unit();
                let tilt = unit();
                let ns = (ng + 0.4 * tilt).normalize();
                let ns = if ns.dot(ng) > 0.1 { ns } else { ng };
                let site = GatherSite {
                    position: Vec3::new(0.3, 0.2, 0.3),
                    geometric_normal: ng,
                    shading_normal: ns,
                    triangle: 0,
                };
                let rays = GatherRays::new(&site, &pattern, case as u32);
                let rays = GatherRays { local: table.as_deref(), ..rays };
                let center = site.position + unit() * (0.05 + 2.0 * rng.next_f32());
                let radius = 0.01 + 0.3 * rng.next_f32();
                let ball = rays.ball_filter(center, radius + 2.0 * bvh.offset_distance(site.position));
                for i in 0..pattern.n {
                    let ray = rays.ray(&bvh, i);
                    let to = center - ray.origin;
                    let along = to.dot(ray.direction).max(0.0);
                    let enters = (to - along * ray.direction).length() <= radius;
                    let passes = rays.may_enter(&ball, i, &unrotated);
                    entering += enters as u32;
                    missing += (enters && !passes) as u32;
                    kept_out += (!enters && !passes) as u32;
                }
            }
        }
        assert_eq!(missing, 0, "rays entering a ball kept out");
        assert!(entering > 2000 && kept_out > 20_000, "{entering} entering, {kept_out} kept out");
    }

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
        let g = gather(&scene, &bvh, &site, &pattern, 0);
        assert_eq!(g.hits.len(), 64);
        // Floor triangles are 0 and 1: no gather ray hits the floor it leaves.
        assert!(g.hits.iter().all(|h| h.triangle > 1));
        assert!(g.harmonic_mean_distance.is_finite() && g.harmonic_mean_distance > 0.0);
    }
}
