//! Neighbour clamping of the cache points' radii (Křivánek, Bouatouch, Pattanaik, Žára,
//! *Making radiance and irradiance caching practical: adaptive caching and neighbor
//! clamping*, EGSR 2006): no point's R_k exceeds another's plus their distance,
//!
//! R_k = min_j (R_j^gathered + ‖p_k − p_j‖),   j over all points, k included,
//!
//! the largest radius field with slope at most 1 that lies under the gathered radii. Near a
//! contact or a concave corner the harmonic mean distance is small only at the points right
//! there; their neighbours a little further out keep large radii and interpolate across the
//! steep change (scene a: the floor in front of a sphere 11% too bright). Clamped, the
//! radii fall towards the contact smoothly, the placement's coverage test puts points there
//! more densely, and no point reaches across it.
//!
//! The clamp is a function of the points' positions and gathered radii alone — not of their
//! order, the lighting or the thread count — so a cache clamped once after all its points are
//! known equals one clamped after each point (the minimum over the same terms), and a moved
//! cache equals the same points gathered afresh (`Cache::regathered`).

use crate::point::CachePoint;
use glam::{IVec3, Vec3};
use rayon::prelude::*;

/// The most cells the lookup grid may have.
const MAX_CELLS: usize = 1 << 21;

/// Of a cell's or a point's distance, the part the pruning trusts: a little under 1, so that
/// rounding never prunes a term that would have been the minimum.
const PRUNE_SLACK: f32 = 1.0 - 1e-4;

/// R_k for every point: `min_j (gathered[j] + ‖positions[k] − positions[j]‖)`, m. Points
/// with a non-finite position or radius keep their radius and clamp no one.
pub fn clamped_radii(positions: &[Vec3], gathered: &[f32]) -> Vec<f32> {
    assert_eq!(positions.len(), gathered.len());
    let valid = |i: usize| positions[i].is_finite() && gathered[i].is_finite() && gathered[i] > 0.0;
    let ids: Vec<u32> = (0..positions.len() as u32).filter(|&i| valid(i as usize)).collect();
    if ids.len() < 2 {
        return gathered.to_vec();
    }
    let grid = Grid::new(positions, gathered, &ids);
    (0..positions.len())
        .into_par_iter()
        .map(|k| if valid(k) { grid.clamped(positions, gathered, k) } else { gathered[k] })
        .collect()
}

/// Sets every point's R_k from the gathered radii: clamped to the neighbours' ([`clamped_radii`])
/// if `on`, else the gathered radius itself.
pub fn clamp_points(points: &mut [CachePoint], on: bool) {
    if !on {
        for p in points.iter_mut() {
            p.r0 = p.r_gathered;
        }
        return;
    }
    let positions: Vec<Vec3> = points.iter().map(CachePoint::position).collect();
    let gathered: Vec<f32> = points.iter().map(|p| p.r_gathered).collect();
    for (p, r) in points.iter_mut().zip(clamped_radii(&positions, &gathered)) {
        p.r0 = r;
    }
}

/// [`clamp_points`] (on) of `points` whose first `clamped` are clamped among themselves
/// already (their R_k a clamp over just them) and the rest not: the same radii, bit for bit,
/// as the minimum over the same terms — the old points take the terms the others add, the
/// others every term. O(points × added), for a few points added to many.
pub fn clamp_added(points: &mut [CachePoint], clamped: usize) {
    let valid = |p: &CachePoint| p.position().is_finite() && p.r_gathered.is_finite() && p.r_gathered > 0.0;
    let term = |p: &CachePoint| valid(p).then(|| (p.position(), p.r_gathered));
    let (old, added) = points.split_at_mut(clamped.min(points.len()));
    let new_terms: Vec<(Vec3, f32)> = added.iter().filter_map(term).collect();
    let all_terms: Vec<(Vec3, f32)> = old.iter().chain(added.iter()).filter_map(term).collect();
    // min(best, g + ‖p − q‖) over `terms`, skipping (by the squared distance) the terms that
    // cannot lower it, with the slack the grid's pruning has.
    let lowest = |p: Vec3, mut best: f32, terms: &[(Vec3, f32)]| {
        for &(q, g) in terms {
            let room = best - g;
            if room <= 0.0 {
                continue;
            }
            let d2 = (p - q).length_squared();
            if d2 * (PRUNE_SLACK * PRUNE_SLACK) >= room * room {
                continue;
            }
            best = best.min(g + (p - q).length());
        }
        best
    };
    if !new_terms.is_empty() {
        old.par_iter_mut().filter(|p| valid(p)).for_each(|p| p.r0 = lowest(p.position(), p.r0, &new_terms));
    }
    added.par_iter_mut().for_each(|p| {
        p.r0 =
            if valid(p) && all_terms.len() >= 2 { lowest(p.position(), p.r_gathered, &all_terms) } else { p.r_gathered }
    });
}

/// The points in a uniform grid, each cell's points in order of their gathered radius.
struct Grid {
    origin: Vec3,
    cell: f32,
    dims: IVec3,
    /// `start[c]..start[c + 1]` index `order`.
    start: Vec<u32>,
    order: Vec<u32>,
    smallest: f32,
}

impl Grid {
    fn new(positions: &[Vec3], gathered: &[f32], ids: &[u32]) -> Grid {
        let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        for &i in ids {
            lo = lo.min(positions[i as usize]);
            hi = hi.max(positions[i as usize]);
        }
        let mut radii: Vec<f32> = ids.iter().map(|&i| gathered[i as usize]).collect();
        radii.sort_by(f32::total_cmp);
        let smallest = radii[0];
        // Cells of the median radius: a query's ball spans a few cells, most of them pruned.
        let extent = (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
        let mut cell = radii[radii.len() / 2].max(extent.max_element() * 1e-4);
        let dims_for = |c: f32| ((extent / c).floor().as_ivec3() + IVec3::ONE).min(IVec3::splat(1 << 10));
        while dims_for(cell).as_dvec3().element_product() as usize > MAX_CELLS {
            cell *= 2.0;
        }
        let dims = dims_for(cell);
        let mut grid = Grid { origin: lo, cell, dims, start: Vec::new(), order: Vec::new(), smallest };
        let cells: Vec<usize> = ids.iter().map(|&i| grid.cell_index(grid.cell_of(positions[i as usize]))).collect();
        let n_cells = (dims.x * dims.y * dims.z) as usize;
        let mut start = vec![0u32; n_cells + 1];
        for &c in &cells {
            start[c + 1] += 1;
        }
        for c in 0..n_cells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut order = vec![0u32; ids.len()];
        for (&i, &c) in ids.iter().zip(&cells) {
            order[fill[c] as usize] = i;
            fill[c] += 1;
        }
        for c in 0..n_cells {
            order[start[c] as usize..start[c + 1] as usize]
                .sort_by(|&a, &b| gathered[a as usize].total_cmp(&gathered[b as usize]).then(a.cmp(&b)));
        }
        (grid.start, grid.order) = (start, order);
        grid
    }

    fn cell_of(&self, p: Vec3) -> IVec3 {
        ((p - self.origin) / self.cell).floor().as_ivec3().clamp(IVec3::ZERO, self.dims - IVec3::ONE)
    }

    fn cell_index(&self, c: IVec3) -> usize {
        ((c.z * self.dims.y + c.y) * self.dims.x + c.x) as usize
    }

    /// Point k's clamped radius.
    fn clamped(&self, positions: &[Vec3], gathered: &[f32], k: usize) -> f32 {
        let p = positions[k];
        let mut best = gathered[k];
        // Only points nearer than best − the smallest radius can lower it.
        let reach = best - self.smallest;
        if reach <= 0.0 {
            return best;
        }
        let (lo, hi) = (self.cell_of(p - Vec3::splat(reach)), self.cell_of(p + Vec3::splat(reach)));
        for z in lo.z..=hi.z {
            for y in lo.y..=hi.y {
                for x in lo.x..=hi.x {
                    let c = IVec3::new(x, y, z);
                    let cell = self.cell_index(c);
                    let members = &self.order[self.start[cell] as usize..self.start[cell + 1] as usize];
                    let Some(&first) = members.first() else { continue };
                    // The distance from p to the cell's box: no member is nearer.
                    let box_lo = self.origin + c.as_vec3() * self.cell;
                    let outside = (box_lo - p).max(p - (box_lo + Vec3::splat(self.cell))).max(Vec3::ZERO);
                    let near = outside.length() * PRUNE_SLACK;
                    if gathered[first as usize] + near >= best {
                        continue;
                    }
                    for &j in members {
                        let g = gathered[j as usize];
                        if g + near >= best {
                            break;
                        }
                        best = best.min(g + (p - positions[j as usize]).length());
                    }
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Up to `most` points scattered over a thin slab, each with a gathered radius.
    fn scattered(most: usize) -> impl Strategy<Value = Vec<((f32, f32, f32), f32)>> {
        prop::collection::vec(((-1.0f32..1.0, -1.0f32..1.0, -0.05f32..0.05), 0.001f32..0.5), 1..most)
    }

    fn brute_force(positions: &[Vec3], gathered: &[f32]) -> Vec<f32> {
        (0..positions.len())
            .map(|k| {
                (0..positions.len())
                    .map(|j| gathered[j] + (positions[k] - positions[j]).length())
                    .fold(gathered[k], f32::min)
            })
            .collect()
    }

    #[test]
    fn a_small_radius_bounds_its_neighbours_by_their_distance() {
        // A point at a contact (R = 1 cm) among open-floor points (R = 20 cm) 5 and 30 cm away.
        let positions = [Vec3::ZERO, Vec3::new(0.05, 0.0, 0.0), Vec3::new(0.30, 0.0, 0.0)];
        let r = clamped_radii(&positions, &[0.01, 0.2, 0.2]);
        assert_eq!(r[0], 0.01);
        assert!((r[1] - 0.06).abs() < 1e-6, "{}", r[1]);
        assert_eq!(r[2], 0.2, "31 cm away: 0.01 + 0.30 is more than its own");
        assert_eq!(clamped_radii(&positions, &r), r, "clamping twice changes nothing");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn clamped_radii_equal_brute_force(
            points in scattered(300),
            squash in 0.01f32..1.0,
        ) {
            let positions: Vec<Vec3> =
                points.iter().map(|&((x, y, z), _)| Vec3::new(x, y * squash, z)).collect();
            let gathered: Vec<f32> = points.iter().map(|&(_, r)| r).collect();
            let fast = clamped_radii(&positions, &gathered);
            prop_assert_eq!(fast, brute_force(&positions, &gathered));
        }

        /// Points added to points clamped among themselves, then clamped by the terms they
        /// add: the radii of clamping all of them, bit for bit (a point with a non-finite
        /// position among them, which clamps no one and keeps its radius).
        #[test]
        fn clamping_the_added_points_equals_clamping_all(
            points in scattered(200),
            split in 0.0f64..1.0,
            broken in prop::option::of(0usize..200),
        ) {
            let mut all: Vec<CachePoint> = points
                .iter()
                .enumerate()
                .map(|(i, &((x, y, z), r))| CachePoint {
                    position: [x, y, z],
                    normal: [0.0, 1.0, 0.0],
                    r0: r,
                    r_gathered: r,
                    gather_seed: i as u32,
                    triangle: 0,
                })
                .collect();
            if let Some(b) = broken.filter(|&b| b < all.len()) {
                all[b].position[0] = f32::NAN;
            }
            let clamped = (split * all.len() as f64) as usize;
            let mut expected = all.clone();
            clamp_points(&mut expected, true);
            let mut incremental = all.clone();
            clamp_points(&mut incremental[..clamped], true);
            clamp_added(&mut incremental, clamped);
            let radii = |p: &[CachePoint]| p.iter().map(|p| p.r0.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(radii(&incremental), radii(&expected));
        }
    }
}
