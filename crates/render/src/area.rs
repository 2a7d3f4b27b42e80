//! Area lights in closed form: the unshadowed irradiance of the emissive triangles at a
//! Lambertian receiver, exact (Lambert's polygon formula, the emitter clipped to the
//! receiver's horizon), and samples on the emitters for the shadow rays that
//! [`crate::shadow`] turns into a visibility ratio.
//!
//! Emissive triangles are merged into [`EmitterGroup`]s: the coplanar triangles of one
//! material. A group is evaluated through its boundary only — edges two of its triangles
//! share in opposite directions cancel in Lambert's sum, and runs of collinear boundary
//! edges merge into one — so a panel tessellated into thousands of triangles costs what its
//! four corners cost. Curved emissive meshes do not merge (each triangle is a group); their
//! cost per receiver grows with their triangle count (`cargo xtask bench area` measures it).
//!
//! Units: radiance W/(m²·sr), irradiance W/m².

use geometry::sampling::uniform_triangle;
use geometry::{Scene, TriangleId};
use glam::{DVec3, Vec2, Vec3};
use std::collections::HashMap;

/// The coplanar emissive triangles of one material: one planar emitter of constant
/// radiance, possibly with holes or in several pieces.
#[derive(Clone, Debug)]
pub struct EmitterGroup {
    /// Emitted radiance L_e, W/(m²·sr).
    pub radiance: Vec3,
    pub double_sided: bool,
    /// Unit normal of the emitting (front) side.
    pub normal: DVec3,
    /// A point of the plane.
    pub origin: DVec3,
    /// Total area, m².
    pub area: f32,
    /// The boundary as chains of vertices into [`AreaLights::vertices`]: `(first, len,
    /// closed)`; the region lies to the left of each chain seen from the front.
    chains: Vec<(u32, u32, bool)>,
    /// The group's triangles in [`AreaLights::triangles`].
    triangles: std::ops::Range<u32>,
}

/// Every area light of a scene, grouped, with what sampling them needs.
#[derive(Clone, Debug, Default)]
pub struct AreaLights {
    groups: Vec<EmitterGroup>,
    /// Boundary vertices of all groups, m.
    vertices: Vec<DVec3>,
    /// Emissive triangles in group order: vertices, scene triangle.
    triangles: Vec<([Vec3; 3], TriangleId)>,
    /// Per triangle, the group's cumulative area fraction up to and including it.
    triangle_cdf: Vec<f32>,
}

/// A point on an area light for one shadow ray, with its one-sample estimate of the
/// unshadowed irradiance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightSample {
    /// The point on the emitter, m.
    pub position: Vec3,
    /// L_e cos θ cos θ_e / (d² pdf), W/m²: an unbiased one-sample estimate of the unshadowed
    /// irradiance (zero when the point is below the horizon or seen from behind).
    pub irradiance: Vec3,
}

/// Two unit normals count as one plane's when their cosine exceeds this.
const COPLANAR_COS: f64 = 1.0 - 1e-6;

impl AreaLights {
    /// Groups the scene's emissive triangles.
    pub fn new(scene: &Scene) -> AreaLights {
        let extent = scene.bounds().extent().max(f32::MIN_POSITIVE) as f64;
        // Candidate groups: same material, same plane (normal and offset within tolerance).
        struct Pending {
            material: u32,
            normal: DVec3,
            origin: DVec3,
            members: Vec<usize>,
        }
        let mut pending: Vec<Pending> = Vec::new();
        let emitters = scene.emitters();
        for (index, emitter) in emitters.iter().enumerate() {
            let material = scene.material_ids()[emitter.triangle as usize];
            let normal = scene.geometric_normal(emitter.triangle).as_dvec3();
            let v0 = scene.vertices(emitter.triangle)[0].as_dvec3();
            let found = pending.iter_mut().find(|g| {
                g.material == material
                    && g.normal.dot(normal) > COPLANAR_COS
                    && (v0 - g.origin).dot(g.normal).abs() <= 1e-6 * extent
            });
            match found {
                Some(g) => g.members.push(index),
                None => pending.push(Pending { material, normal, origin: v0, members: vec![index] }),
            }
        }
        let mut lights = AreaLights::default();
        for g in pending {
            let first = emitters[g.members[0]];
            let begin = lights.triangles.len() as u32;
            let mut area = 0.0f64;
            for &m in &g.members {
                let e = emitters[m];
                lights.triangles.push((scene.vertices(e.triangle), e.triangle));
                area += e.area as f64;
                lights.triangle_cdf.push(area as f32);
            }
            for c in &mut lights.triangle_cdf[begin as usize..] {
                *c /= area as f32;
            }
            if let Some(last) = lights.triangle_cdf.last_mut() {
                *last = 1.0;
            }
            let chains = boundary_chains(
                &g.members
                    .iter()
                    .map(|&m| scene.vertices(emitters[m].triangle).map(|v| v.as_dvec3()))
                    .collect::<Vec<_>>(),
                g.normal,
                &mut lights.vertices,
            );
            lights.groups.push(EmitterGroup {
                radiance: first.radiance,
                double_sided: first.double_sided,
                normal: g.normal,
                origin: g.origin,
                area: area as f32,
                chains,
                triangles: begin..lights.triangles.len() as u32,
            });
        }
        lights
    }

    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    pub fn groups(&self) -> &[EmitterGroup] {
        &self.groups
    }

    /// Boundary edges evaluated per receiver, over all groups (the cost of
    /// [`AreaLights::irradiance`]).
    pub fn n_boundary_edges(&self) -> usize {
        self.groups
            .iter()
            .flat_map(|g| &g.chains)
            .map(|&(_, len, closed)| if closed { len } else { len - 1 } as usize)
            .sum()
    }

    /// The unshadowed irradiance at a receiver at `p` with unit normal `n`, W/m², exact:
    /// E = Σ_groups L_e · |Σ_edges Θ_i (n · Γ_i)| / 2 over the group clipped to the
    /// hemisphere of `n` (Lambert), zero for a one-sided group seen from behind.
    pub fn irradiance(&self, p: Vec3, n: Vec3) -> Vec3 {
        self.groups.iter().map(|g| g.radiance * self.group_form_factor(g, p.as_dvec3(), n.as_dvec3()) as f32).sum()
    }

    /// Per group, its unshadowed irradiance at (`p`, `n`), W/m², into `out` (cleared first).
    pub fn irradiance_by_group(&self, p: Vec3, n: Vec3, out: &mut Vec<Vec3>) {
        out.clear();
        out.extend(
            self.groups.iter().map(|g| g.radiance * self.group_form_factor(g, p.as_dvec3(), n.as_dvec3()) as f32),
        );
    }

    /// π × the point-to-group form factor: E / L_e.
    fn group_form_factor(&self, g: &EmitterGroup, p: DVec3, n: DVec3) -> f64 {
        let height = (p - g.origin).dot(g.normal);
        if height == 0.0 || (!g.double_sided && height < 0.0) {
            return 0.0;
        }
        let mut sum = 0.0;
        // Where the boundary leaves (true) and re-enters (false) the upper hemisphere.
        let mut crossings: Vec<(DVec3, bool)> = Vec::new();
        for &(first, len, closed) in &g.chains {
            let chain = &self.vertices[first as usize..(first + len) as usize];
            if closed && chain.iter().all(|v| (*v - p).dot(n) > 0.0) {
                // All of it above the horizon (the common case): its edges four at a time.
                sum += closed_chain_sum(chain, p, n);
                continue;
            }
            // The previous vertex relative to the receiver and its height over the tangent
            // plane. Edge terms are invariant to the lengths of the two vectors, so no
            // vertex is normalised.
            let start = chain[0] - p;
            let mut a = (start, start.dot(n));
            let edges = if closed { len } else { len - 1 } as usize;
            for i in 1..=edges {
                let v = if i == chain.len() { start } else { chain[i] - p };
                let b = (v, v.dot(n));
                match (a.1 > 0.0, b.1 > 0.0) {
                    (true, true) => sum += edge_term(a.0, b.0, n),
                    (false, false) => {}
                    (inside_a, _) => {
                        let x = a.0 + (b.0 - a.0) * (a.1 / (a.1 - b.1));
                        let x = (x - n * x.dot(n)).normalize_or_zero();
                        if inside_a {
                            sum += edge_term(a.0, x, n);
                        } else {
                            sum += edge_term(x, b.0, n);
                        }
                        crossings.push((x, inside_a));
                    }
                }
                a = b;
            }
        }
        if !crossings.is_empty() {
            // The clipped region's edges along the horizon: the intervals of the line where
            // the group's plane meets the tangent plane that lie inside the group, each from
            // where the boundary left the hemisphere to where it comes back.
            let along = g.normal.cross(n);
            crossings.sort_by(|x, y| x.0.dot(along).total_cmp(&y.0.dot(along)));
            for pair in crossings.chunks_exact(2) {
                match (pair[0].1, pair[1].1) {
                    (true, false) => sum += edge_term(pair[0].0, pair[1].0, n),
                    (false, true) => sum += edge_term(pair[1].0, pair[0].0, n),
                    _ => {} // degenerate (a vertex on the horizon): contributes nothing
                }
            }
        }
        0.5 * sum.abs()
    }

    /// A point on the area lights for a shadow ray from (`p`, `n`): the group drawn with
    /// probability proportional to `weights` (a group's unshadowed irradiance at the
    /// receiver, as luminance or any non-negative measure; all zero → `None`), a triangle of
    /// it by area and a uniform point on that, from `u` ∈ [0, 1)³.
    pub fn sample(&self, p: Vec3, n: Vec3, weights: &[f32], u: [f32; 3]) -> Option<LightSample> {
        let total: f32 = weights.iter().sum();
        if total.is_nan() || total <= 0.0 {
            return None;
        }
        let mut pick = u[0] * total;
        let mut group = weights.len() - 1;
        for (k, &w) in weights.iter().enumerate() {
            if pick < w {
                group = k;
                break;
            }
            pick -= w;
        }
        if weights[group] <= 0.0 {
            group = weights.iter().rposition(|&w| w > 0.0)?;
        }
        let g = &self.groups[group];
        let p_group = weights[group] / total;
        let cdf = &self.triangle_cdf[g.triangles.start as usize..g.triangles.end as usize];
        let t = cdf.partition_point(|&c| c <= u[1]).min(cdf.len() - 1);
        let (vertices, _) = self.triangles[g.triangles.start as usize + t];
        // u[1] rescaled within the chosen triangle's stretch of the CDF: still uniform.
        let below = if t == 0 { 0.0 } else { cdf[t - 1] };
        let v = ((u[1] - below) / (cdf[t] - below).max(f32::MIN_POSITIVE)).clamp(0.0, 1.0 - f32::EPSILON);
        let b = uniform_triangle(Vec2::new(u[2], v));
        let q = vertices[0] * (1.0 - b.x - b.y) + vertices[1] * b.x + vertices[2] * b.y;
        let d = q - p;
        let distance2 = d.length_squared();
        let wi = d / distance2.sqrt();
        let cos = n.dot(wi);
        let cos_light = -(g.normal.as_vec3().dot(wi));
        let cos_light = if g.double_sided { cos_light.abs() } else { cos_light };
        let irradiance = if cos > 0.0 && cos_light > 0.0 && distance2 > 0.0 {
            g.radiance * (cos * cos_light * g.area / (distance2 * p_group))
        } else {
            Vec3::ZERO
        };
        Some(LightSample { position: q, irradiance: if irradiance.is_finite() { irradiance } else { Vec3::ZERO } })
    }
}

/// One edge of Lambert's sum, between the directions `a` and `b` from the receiver to its
/// ends (any lengths): the angle the edge subtends times the cosine between `n` and the
/// normal of the plane through the receiver and the edge, Θ · (n · c)/|c| with c = a × b and
/// Θ = atan2(|c|, a · b). Both factors are invariant to the lengths of `a` and `b`, so the
/// vertices are not normalised. An edge seen under less than 45° (the common case: small or
/// distant emitters) needs no square root either: there Θ/|c| = atan(q)/q / (a · b) with
/// q² = |c|²/(a · b)², one division in all.
#[inline]
fn edge_term(a: DVec3, b: DVec3, n: DVec3) -> f64 {
    let c = a.cross(b);
    let s2 = c.length_squared();
    if s2.is_nan() || s2 <= 0.0 {
        return 0.0;
    }
    let d = a.dot(b);
    if d > 0.0 && s2 <= d * d {
        let inv_d = 1.0 / d;
        return atan_over_q(s2 * inv_d * inv_d) * inv_d * n.dot(c);
    }
    let s = s2.sqrt();
    atan2_nonnegative(s, d) / s * n.dot(c)
}

/// [`edge_term`] summed over the edges of the closed chain `chain` (receiver at `p`), four
/// edges at a time in straight-line code the compiler turns into vector instructions: the
/// same terms, each as Θ/|c| · (n · c) with Θ = atan2(|c|, a · b) from [`atan_over_q`] and
/// the octant reductions (one square root per edge instead of the scalar path's shortcut
/// for small angles; the two agree to rounding). A chain's last lanes are padded with empty
/// edges (a = b: c = 0 adds nothing).
fn closed_chain_sum(chain: &[DVec3], p: DVec3, n: DVec3) -> f64 {
    const LANES: usize = 4;
    let mut sum = [0.0f64; LANES];
    for start in (0..chain.len()).step_by(LANES) {
        let edge = |l: usize| {
            let i = start + l;
            if i < chain.len() { (chain[i] - p, chain[(i + 1) % chain.len()] - p) } else { (DVec3::X, DVec3::X) }
        };
        let edges: [(DVec3, DVec3); LANES] = std::array::from_fn(edge);
        let (ax, ay, az): ([f64; LANES], [f64; LANES], [f64; LANES]) = (
            std::array::from_fn(|l| edges[l].0.x),
            std::array::from_fn(|l| edges[l].0.y),
            std::array::from_fn(|l| edges[l].0.z),
        );
        let (bx, by, bz): ([f64; LANES], [f64; LANES], [f64; LANES]) = (
            std::array::from_fn(|l| edges[l].1.x),
            std::array::from_fn(|l| edges[l].1.y),
            std::array::from_fn(|l| edges[l].1.z),
        );
        for l in 0..LANES {
            let (cx, cy, cz) =
                (ay[l] * bz[l] - az[l] * by[l], az[l] * bx[l] - ax[l] * bz[l], ax[l] * by[l] - ay[l] * bx[l]);
            let s2 = cx * cx + cy * cy + cz * cz;
            let d = ax[l] * bx[l] + ay[l] * by[l] + az[l] * bz[l];
            let s = s2.sqrt();
            let (num, den) = (s.min(d.abs()), s.max(d.abs()));
            let q = if den > 0.0 { num / den } else { 0.0 };
            let base = q * atan_over_q(q * q);
            let theta = if s > d.abs() { std::f64::consts::FRAC_PI_2 - base } else { base };
            let theta = if d < 0.0 { std::f64::consts::PI - theta } else { theta };
            let term = theta / s * (n.x * cx + n.y * cy + n.z * cz);
            sum[l] += if s2 > 0.0 { term } else { 0.0 };
        }
    }
    sum.iter().sum()
}

/// atan(q)/q for q = √t ∈ [0, 1], to ~1e-11 relative: a least-squares fit in t of degree
/// 12, evaluated by Estrin's scheme — the same polynomial as Horner's rule in a dependency
/// chain of depth 4 instead of 12, so the processor overlaps the multiply-adds (the edges
/// of a boundary are independent, and so are these).
#[inline]
fn atan_over_q(t: f64) -> f64 {
    const P: [f64; 13] = [
        0.9999999999903201,
        -0.33333332995337994,
        0.19999980361972128,
        -0.14285262602935855,
        0.11105657009864457,
        -0.09051140993543975,
        0.07502242440185987,
        -0.06038570284199733,
        0.04390315725849159,
        -0.02627182614985557,
        0.0116024614196153,
        -0.003261528966235153,
        0.000430170492074924,
    ];
    let t2 = t * t;
    let t4 = t2 * t2;
    let pair = |i: usize| P[i] + P[i + 1] * t;
    let (q0, q1, q2) = (pair(0) + pair(2) * t2, pair(4) + pair(6) * t2, pair(8) + pair(10) * t2);
    (q0 + q1 * t4) + (q2 + P[12] * t4) * (t4 * t4)
}

/// atan2(y, x) for y ≥ 0, to ~1e-11 relative: [`atan_over_q`] on [0, 1] with the octant
/// reductions. Lambert's sum spends most of its time here; this is several times cheaper
/// than the library's.
#[inline]
fn atan2_nonnegative(y: f64, x: f64) -> f64 {
    let (a, b) = (y, x.abs());
    let (num, den) = if a <= b { (a, b) } else { (b, a) };
    if den == 0.0 {
        return 0.0;
    }
    let q = num / den;
    let mut r = q * atan_over_q(q * q);
    if a > b {
        r = std::f64::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 { std::f64::consts::PI - r } else { r }
}

/// The boundary of a set of coplanar triangles as vertex chains appended to `vertices`:
/// edges used by two triangles in opposite directions cancel, the rest are chained end to
/// start (closed loops where they close), and interior vertices of collinear runs dropped.
/// Triangles are oriented counter-clockwise about `normal` first. Edges meet by exact
/// position; anything that does not chain stays an open chain of its own, which Lambert's sum
/// takes as exactly (it is additive over edges), only less cheaply.
fn boundary_chains(triangles: &[[DVec3; 3]], normal: DVec3, vertices: &mut Vec<DVec3>) -> Vec<(u32, u32, bool)> {
    type Key = [u64; 3];
    let key = |v: DVec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
    let mut edges: HashMap<(Key, Key), (DVec3, DVec3, i32)> = HashMap::new();
    for t in triangles {
        let ccw = (t[1] - t[0]).cross(t[2] - t[0]).dot(normal) >= 0.0;
        let t = if ccw { *t } else { [t[0], t[2], t[1]] };
        for i in 0..3 {
            let (a, b) = (t[i], t[(i + 1) % 3]);
            if let Some(reverse) = edges.get_mut(&(key(b), key(a))) {
                reverse.2 -= 1;
            } else {
                edges.entry((key(a), key(b))).or_insert((a, b, 0)).2 += 1;
            }
        }
    }
    // Remaining directed edges, with multiplicity (a net count below zero is the reverse edge).
    let mut remaining: Vec<(DVec3, DVec3)> = Vec::new();
    let mut sorted: Vec<_> = edges.into_iter().collect();
    sorted.sort_by_key(|x| x.0); // deterministic order
    for (_, (a, b, count)) in sorted {
        let (a, b) = if count < 0 { (b, a) } else { (a, b) };
        for _ in 0..count.unsigned_abs() {
            remaining.push((a, b));
        }
    }
    let mut starts: HashMap<Key, Vec<usize>> = HashMap::new();
    let mut ends: HashMap<Key, Vec<usize>> = HashMap::new();
    for (i, (a, b)) in remaining.iter().enumerate() {
        starts.entry(key(*a)).or_default().push(i);
        ends.entry(key(*b)).or_default().push(i);
    }
    // A vertex where exactly one edge ends and one starts: chains pass through it.
    let simple = |v: DVec3| starts.get(&key(v)).map_or(0, Vec::len) == 1 && ends.get(&key(v)).map_or(0, Vec::len) == 1;
    let mut used = vec![false; remaining.len()];
    let mut chains = Vec::new();
    for start in 0..remaining.len() {
        if used[start] {
            continue;
        }
        // Walk back to the chain's beginning (a vertex where chaining is ambiguous), so an
        // open chain is collected whole.
        let mut first = start;
        loop {
            let a = remaining[first].0;
            if !simple(a) {
                break;
            }
            let prev = ends[&key(a)][0];
            if prev == start || used[prev] {
                break;
            }
            first = prev;
        }
        let mut chain = vec![remaining[first].0];
        let mut current = first;
        let closed = loop {
            used[current] = true;
            let b = remaining[current].1;
            if key(b) == key(chain[0]) {
                break true;
            }
            chain.push(b);
            if !simple(b) {
                break false;
            }
            match starts[&key(b)].iter().find(|&&i| !used[i]) {
                Some(&next) => current = next,
                None => break false,
            }
        };
        let chain = merge_collinear(chain, closed);
        chains.push((vertices.len() as u32, chain.len() as u32, closed));
        vertices.extend(chain);
    }
    chains
}

/// A vertex this close to the line through its neighbours, relative to the coordinates'
/// magnitude, counts as on it: vertices of a tessellated straight edge, stored in f32, lie a
/// few f32 ulps off the line, and merging them moves the boundary by no more than that.
const COLLINEAR_TOLERANCE: f64 = 8.0 * f32::EPSILON as f64;

/// Drops the interior vertices of collinear runs (same direction) of a vertex chain: the
/// edge terms of a run add up to the term of the merged edge exactly (they share the plane
/// through the receiver, and their angles add).
fn merge_collinear(chain: Vec<DVec3>, closed: bool) -> Vec<DVec3> {
    let collinear = |a: DVec3, b: DVec3, c: DVec3| {
        let (u, v) = (b - a, c - b);
        // Distance of b from the line a–c: |u × v| / |u + v|.
        let scale = a.abs().max(b.abs()).max(c.abs()).max_element();
        u.dot(v) > 0.0 && u.cross(v).length() <= COLLINEAR_TOLERANCE * scale * (u + v).length()
    };
    let mut out: Vec<DVec3> = Vec::with_capacity(chain.len());
    for &v in &chain {
        while out.len() >= 2 && collinear(out[out.len() - 2], out[out.len() - 1], v) {
            out.pop();
        }
        out.push(v);
    }
    if closed {
        // The wrap-around: the first and last vertices may be interior to a run too.
        loop {
            let n = out.len();
            if n >= 4 && collinear(out[n - 2], out[n - 1], out[0]) {
                out.pop();
            } else if n >= 4 && collinear(out[n - 1], out[0], out[1]) {
                out.remove(0);
            } else {
                break;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::sampling::Rng;
    use geometry::scene::{Material, NonFinitePolicy, SceneParts};

    const RADIANCE: Vec3 = Vec3::new(3.0, 2.0, 1.0);

    /// A scene of emissive triangles (one material, one-sided unless `double_sided`).
    fn emitters(triangles: &[[Vec3; 3]], double_sided: bool) -> Scene {
        let mut light = Material::diffuse("light", Vec3::splat(0.5));
        light.emission = RADIANCE;
        light.double_sided = double_sided;
        let mut parts = SceneParts { materials: vec![light], ..Default::default() };
        for t in triangles {
            let base = parts.positions.len() as u32;
            parts.positions.extend(t);
            parts.triangles.push([base, base + 1, base + 2]);
            parts.material_ids.push(0);
        }
        Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0
    }

    /// Monte Carlo integral of L cos⁺θ cos θ_e / d² over the emitters, by stratified area
    /// sampling in double precision: the reference for the closed form.
    fn monte_carlo(scene: &Scene, p: Vec3, n: Vec3, per_side: u32) -> Vec3 {
        let (p, n) = (p.as_dvec3(), n.as_dvec3());
        let mut rng = Rng::for_index(5, 5);
        let mut sum = 0.0f64;
        for e in scene.emitters() {
            let [a, b, c] = scene.vertices(e.triangle).map(|v| v.as_dvec3());
            let normal = (b - a).cross(c - a).normalize();
            let mut part = 0.0;
            for i in 0..per_side {
                for j in 0..per_side {
                    let u = (
                        (i as f64 + rng.next_f32() as f64) / per_side as f64,
                        (j as f64 + rng.next_f32() as f64) / per_side as f64,
                    );
                    let su = u.0.sqrt();
                    let q = a * (1.0 - su) + b * (su * (1.0 - u.1)) + c * (su * u.1);
                    let d = q - p;
                    let d2 = d.length_squared();
                    let wi = d / d2.sqrt();
                    let cos = n.dot(wi).max(0.0);
                    let cos_e = -normal.dot(wi);
                    let cos_e = if e.double_sided { cos_e.abs() } else { cos_e.max(0.0) };
                    part += cos * cos_e / d2;
                }
            }
            sum += part / (per_side * per_side) as f64 * e.area as f64;
        }
        RADIANCE * sum as f32
    }

    fn assert_close(got: Vec3, want: Vec3, tolerance: f32, what: &str) {
        let scale = want.max_element().max(1e-30);
        assert!((got - want).abs().max_element() <= tolerance * scale, "{what}: closed form {got}, reference {want}");
    }

    /// A triangle above the receiver facing down.
    const ABOVE: [Vec3; 3] = [Vec3::new(-0.4, 1.0, -0.3), Vec3::new(0.2, 1.0, 0.5), Vec3::new(0.5, 1.0, -0.2)];

    #[test]
    fn closed_form_equals_monte_carlo_in_several_orientations() {
        let scene = emitters(&[ABOVE], false);
        let lights = AreaLights::new(&scene);
        // Receivers facing up, tilted, and tilted so far the triangle is partly (or wholly)
        // below the horizon.
        for (k, n) in [
            Vec3::Y,
            Vec3::new(0.3, 1.0, 0.1),
            Vec3::new(1.0, 0.4, 0.0),
            Vec3::new(1.0, 0.05, 0.3),
            Vec3::new(-1.0, 0.1, 0.0),
            Vec3::new(0.0, -1.0, 0.2),
        ]
        .into_iter()
        .enumerate()
        {
            let (p, n) = (Vec3::new(0.1, 0.0, 0.05), n.normalize());
            let got = lights.irradiance(p, n);
            let want = monte_carlo(&scene, p, n, 700);
            assert_close(got, want, 2e-3, &format!("orientation {k} ({n})"));
        }
    }

    #[test]
    fn behind_a_one_sided_emitter_is_dark_and_double_sided_is_symmetric() {
        let below = Vec3::new(0.1, 0.0, 0.05);
        let above = Vec3::new(0.1, 2.0, 0.05);
        let one = AreaLights::new(&emitters(&[ABOVE], false));
        // Exactly one side of the one-sided triangle is lit.
        let (e_below, e_above) = (one.irradiance(below, Vec3::Y), one.irradiance(above, -Vec3::Y));
        assert!((e_below == Vec3::ZERO) != (e_above == Vec3::ZERO), "{e_below} {e_above}");
        let two = AreaLights::new(&emitters(&[ABOVE], true));
        assert_close(two.irradiance(below, Vec3::Y), two.irradiance(above, -Vec3::Y), 1e-5, "double-sided mirror pair");
    }

    #[test]
    fn a_receiver_in_the_emitters_plane_gets_nothing() {
        let scene = emitters(&[ABOVE], true);
        let lights = AreaLights::new(&scene);
        for n in [Vec3::Y, Vec3::X, Vec3::new(0.3, 0.7, -0.2).normalize()] {
            assert_eq!(lights.irradiance(Vec3::new(2.0, 1.0, 0.0), n), Vec3::ZERO);
        }
    }

    #[test]
    fn tiny_and_huge_triangles() {
        // Tiny: 1e-4 m across, 1 m away: the point-source limit L·A·cos θ cos θ_e / d².
        let tiny = [Vec3::new(0.0, 1.0, 0.0), Vec3::new(1e-4, 1.0, 1e-4), Vec3::new(1e-4, 1.0, 0.0)];
        let scene = emitters(&[tiny], true);
        let lights = AreaLights::new(&scene);
        let (p, n) = (Vec3::new(0.5, 0.0, 0.0), Vec3::Y);
        let centroid = (tiny[0] + tiny[1] + tiny[2]) / 3.0;
        let d = centroid - p;
        let point = RADIANCE * (0.5e-8 * (n.dot(d) / d.length()) * (d.y / d.length()) / d.length_squared());
        assert_close(lights.irradiance(p, n), point, 1e-3, "tiny triangle");
        assert_close(lights.irradiance(p, n), monte_carlo(&scene, p, n, 20), 1e-4, "tiny triangle, Monte Carlo");
        // Huge: 1e4 m across, 1 m above the receiver, far from its edges: an infinite plane's
        // πL, less the sliver of sky beyond the edges (< 1e-7 here).
        let huge = [Vec3::new(-1e4, 1.0, -1e4), Vec3::new(1e4, 1.0, -1e4), Vec3::new(0.0, 1.0, 2e4)];
        let lights = AreaLights::new(&emitters(&[huge], true));
        assert_close(
            lights.irradiance(Vec3::new(0.0, 0.0, 1.0), Vec3::Y),
            RADIANCE * std::f32::consts::PI,
            1e-4,
            "huge triangle",
        );
        // A vertical receiver under it, the horizon cutting it in two: an infinite ceiling
        // gives L·π/2; the part beyond the edges ~1e4 m away is missing from the sky near
        // the horizon, O(height / distance) = 1e-4 of it.
        assert_close(
            lights.irradiance(Vec3::new(0.0, 0.0, 1.0), Vec3::X),
            RADIANCE * (std::f32::consts::PI / 2.0),
            5e-4,
            "huge, vertical receiver",
        );
    }

    /// A k×k tessellated square panel at height 1, facing down, [-0.5, 0.5]² in x and z.
    fn panel(k: u32) -> Vec<[Vec3; 3]> {
        let at = |i: u32, j: u32| Vec3::new(i as f32 / k as f32 - 0.5, 1.0, j as f32 / k as f32 - 0.5);
        let mut triangles = Vec::new();
        for i in 0..k {
            for j in 0..k {
                // Winding so the normal points down (-y).
                triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        triangles
    }

    #[test]
    fn a_tessellated_panel_is_one_group_of_four_edges() {
        // Also where f32 rounding puts the vertices of a straight edge off its line (k = 40,
        // moved off the origin).
        let shifted: Vec<[Vec3; 3]> = panel(40).iter().map(|t| t.map(|v| v + Vec3::new(0.3137, 0.71, -1.9))).collect();
        let lights = AreaLights::new(&emitters(&shifted, false));
        assert_eq!((lights.groups().len(), lights.n_boundary_edges()), (1, 4));
        let scene = emitters(&panel(16), false);
        let lights = AreaLights::new(&scene);
        assert_eq!(lights.groups().len(), 1);
        assert_eq!(lights.n_boundary_edges(), 4);
        assert!((lights.groups()[0].area - 1.0).abs() < 1e-5);
        // The same light as its 512 triangles evaluated one by one.
        for (p, n) in [
            (Vec3::new(0.1, 0.0, 0.2), Vec3::Y),
            (Vec3::new(0.7, 0.5, 0.0), Vec3::new(-1.0, 0.2, 0.1).normalize()),
            (Vec3::new(0.0, 0.9, 0.0), Vec3::new(0.0, 0.3, 1.0).normalize()),
        ] {
            let one_by_one: Vec3 =
                panel(16).iter().map(|t| AreaLights::new(&emitters(&[*t], false)).irradiance(p, n)).sum();
            assert_close(lights.irradiance(p, n), one_by_one, 1e-4, &format!("panel at {p}"));
        }
    }

    #[test]
    fn a_concave_group_cut_by_the_horizon() {
        // An L-shaped panel (three quads) seen from a receiver whose horizon cuts it twice.
        let quad = |x0: f32, z0: f32| {
            let (a, b, c, d) = (
                Vec3::new(x0, 1.0, z0),
                Vec3::new(x0 + 0.5, 1.0, z0),
                Vec3::new(x0 + 0.5, 1.0, z0 + 0.5),
                Vec3::new(x0, 1.0, z0 + 0.5),
            );
            [[a, b, c], [a, c, d]]
        };
        let triangles: Vec<[Vec3; 3]> = [quad(0.0, 0.0), quad(0.5, 0.0), quad(0.0, 0.5)].concat();
        let scene = emitters(&triangles, true);
        let lights = AreaLights::new(&scene);
        assert_eq!(lights.groups().len(), 1);
        assert_eq!(lights.n_boundary_edges(), 6);
        for n in
            [Vec3::new(1.0, 0.3, 1.0), Vec3::new(-1.0, 0.5, 0.4), Vec3::new(1.0, 1.0, -1.0), Vec3::new(0.2, -0.1, 1.0)]
        {
            let (p, n) = (Vec3::new(0.5, 0.2, 0.5), n.normalize());
            assert_close(lights.irradiance(p, n), monte_carlo(&scene, p, n, 600), 3e-3, &format!("L-shape, n = {n}"));
        }
    }

    #[test]
    fn fast_atan2_agrees_with_the_library() {
        let mut worst = 0.0f64;
        for i in 0..=20_000 {
            let angle = std::f64::consts::PI * i as f64 / 20_000.0;
            for scale in [1e-12, 1e-3, 1.0, 7.0] {
                let (y, x) = (angle.sin().abs() * scale, angle.cos() * scale);
                let (got, want) = (atan2_nonnegative(y, x), y.atan2(x));
                worst = worst.max((got - want).abs() / want.max(1e-300));
            }
        }
        assert!(worst < 1e-10, "relative error {worst}");
        assert_eq!(atan2_nonnegative(0.0, 0.0), 0.0);
        assert_eq!(atan2_nonnegative(0.0, -1.0), std::f64::consts::PI);
    }

    #[test]
    fn edge_term_agrees_with_the_library_at_any_lengths() {
        // Both branches (edges under less and more than 45°, and past 90°) against the
        // definition on normalised vectors, with the ends at lengths from 1e-4 to 1e5.
        let mut worst = 0.0f64;
        let n = DVec3::new(0.3, 0.9, -0.2).normalize();
        for i in 0..2_000 {
            let mut rng = geometry::sampling::Rng::for_index(0xed9e, i);
            let mut dir = || {
                DVec3::new(rng.next_f32() as f64 - 0.5, rng.next_f32() as f64 - 0.5, rng.next_f32() as f64 - 0.5)
                    .normalize()
            };
            let (ua, ub) = (dir(), dir());
            let c = ua.cross(ub);
            let want = c.length().atan2(ua.dot(ub)) * n.dot(c.normalize());
            for (la, lb) in [(1.0, 1.0), (1e-4, 3e-4), (1e5, 2.0), (7.0, 1e-3)] {
                let got = edge_term(ua * la, ub * lb, n);
                worst = worst.max((got - want).abs() / want.abs().max(1e-3));
            }
        }
        assert!(worst < 1e-9, "relative error {worst}");
    }

    /// The vectorised sum over a closed chain equals the scalar edge terms' sum: chains of 3
    /// to 9 vertices (padded lanes), edges under small and large angles, at any lengths.
    #[test]
    fn closed_chains_sum_as_their_edge_terms() {
        let mut worst = 0.0f64;
        for i in 0..500 {
            let mut rng = geometry::sampling::Rng::for_index(0xc4a1, i);
            let mut unit = || rng.next_f32() as f64 - 0.5;
            let (p, n) = (DVec3::new(unit(), unit(), unit()), DVec3::new(unit(), 1.0, unit()).normalize());
            let len = 3 + i as usize % 7;
            let scale = [1e-3, 1.0, 1e4][i as usize % 3];
            let chain: Vec<DVec3> = (0..len).map(|_| p + DVec3::new(unit(), unit(), unit()) * scale).collect();
            let want: f64 = (0..len).map(|k| edge_term(chain[k] - p, chain[(k + 1) % len] - p, n)).sum();
            let got = closed_chain_sum(&chain, p, n);
            let magnitude: f64 = (0..len).map(|k| edge_term(chain[k] - p, chain[(k + 1) % len] - p, n).abs()).sum();
            worst = worst.max((got - want).abs() / magnitude.max(1e-300));
        }
        assert!(worst < 1e-12, "relative error {worst}");
    }

    #[test]
    fn samples_estimate_the_closed_form() {
        let scene = emitters(&[panel(2), vec![ABOVE.map(|v| v + Vec3::new(0.0, 0.5, 0.0))]].concat(), false);
        let lights = AreaLights::new(&scene);
        assert_eq!(lights.groups().len(), 2);
        let (p, n) = (Vec3::new(0.2, 0.0, -0.1), Vec3::new(0.2, 1.0, 0.0).normalize());
        let mut by_group = Vec::new();
        lights.irradiance_by_group(p, n, &mut by_group);
        let weights: Vec<f32> = by_group.iter().map(|e| e.element_sum()).collect();
        let mut rng = Rng::for_index(1, 2);
        let n_samples = 200_000;
        let mean = (0..n_samples)
            .map(|_| {
                lights.sample(p, n, &weights, [rng.next_f32(), rng.next_f32(), rng.next_f32()]).unwrap().irradiance
            })
            .sum::<Vec3>()
            / n_samples as f32;
        assert_close(mean, lights.irradiance(p, n), 5e-3, "mean of samples");
    }
}
