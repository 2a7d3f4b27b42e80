//! The grid photon map: photons sorted into a uniform grid by a counting sort (O(n) build),
//! stored as flat arrays in cell order so that a query reads contiguous memory.
//!
//! The cell size is half the estimate's maximum radius, so a query sphere overlaps at most
//! 5×5×5 cells, and the cells of one grid row are adjacent in memory: a query scans at most
//! 25 contiguous runs of photons.

use glam::{UVec3, Vec3};
use rayon::prelude::*;

/// One stored photon, as the tracer produces it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Photon {
    /// Where it landed, m.
    pub position: Vec3,
    /// Unit geometric normal of the surface, turned towards the side the photon came from.
    pub normal: Vec3,
    /// Flux Φ it carries, W (RGB).
    pub flux: Vec3,
}

/// The most cells a grid may have; past it the cells are made larger (queries stay correct,
/// they just scan more photons).
const MAX_CELLS: usize = 1 << 24;

/// Photons in a uniform grid. Built once per light change; queried many times.
#[derive(Clone, Debug, Default)]
pub struct PhotonGrid {
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    flux: Vec<Vec3>,
    /// `cell_start[c]..cell_start[c + 1]` are the photons of cell c.
    cell_start: Vec<u32>,
    origin: Vec3,
    cell_size: f32,
    dims: UVec3,
}

/// The photons a k-nearest query found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Neighbours {
    /// (squared distance, photon index) of the photons found, unordered.
    pub photons: Vec<(f32, u32)>,
    /// Squared radius of the estimate's disk: the k-th distance when k were found, else the
    /// maximum radius squared.
    pub radius_squared: f32,
}

impl PhotonGrid {
    /// Sorts `photons` into a grid with cells of `cell_size` (the estimate's maximum radius).
    /// Photons with a non-finite field are not stored.
    pub fn build(photons: &[Photon], cell_size: f32) -> PhotonGrid {
        let is_finite = |p: &Photon| p.position.is_finite() && p.normal.is_finite() && p.flux.is_finite();
        let all_finite = photons.par_iter().all(is_finite);
        let kept: Vec<Photon>;
        let finite: &[Photon] = if all_finite {
            photons
        } else {
            kept = photons.iter().filter(|p| is_finite(p)).copied().collect();
            &kept
        };
        if finite.is_empty() {
            return PhotonGrid { cell_start: vec![0, 0], cell_size: 1.0, dims: UVec3::ONE, ..Default::default() };
        }
        let (lo, hi) = finite
            .par_iter()
            .fold(|| (Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| (lo.min(p.position), hi.max(p.position)))
            .reduce(|| (Vec3::INFINITY, Vec3::NEG_INFINITY), |a, b| (a.0.min(b.0), a.1.max(b.1)));
        let extent = (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
        let mut cell_size = if cell_size.is_finite() && cell_size > 0.0 { cell_size } else { extent.max_element() };
        let dims_for = |c: f32| ((extent / c).floor().as_uvec3() + UVec3::ONE).min(UVec3::splat(1 << 20));
        while (dims_for(cell_size).as_dvec3().element_product() as usize) > MAX_CELLS {
            cell_size *= 2.0;
        }
        let dims = dims_for(cell_size);
        let mut grid = PhotonGrid { origin: lo, cell_size, dims, ..Default::default() };
        let n_cells = (dims.x * dims.y * dims.z) as usize;

        // Counting sort by cell (stable: a cell's photons in input order). The scatter runs
        // backwards from each cell's end, so the counts become the cells' starts in place.
        let cells: Vec<u32> = finite.par_iter().map(|p| grid.cell_of(p.position)).collect();
        let mut start = vec![0u32; n_cells + 1];
        for &c in &cells {
            start[c as usize + 1] += 1;
        }
        for c in 0..n_cells {
            start[c + 1] += start[c];
        }
        let mut order = vec![0u32; finite.len()];
        for (i, &c) in cells.iter().enumerate().rev() {
            let end = &mut start[c as usize + 1];
            *end -= 1;
            order[*end as usize] = i as u32;
        }
        // start[c + 1] is now cell c's first photon; shifted, start[c] is.
        start.copy_within(1.., 0);
        start[n_cells] = finite.len() as u32;
        grid.positions = order.par_iter().map(|&i| finite[i as usize].position).collect();
        grid.normals = order.par_iter().map(|&i| finite[i as usize].normal).collect();
        grid.flux = order.par_iter().map(|&i| finite[i as usize].flux).collect();
        grid.cell_start = start;
        grid
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn cell_size(&self) -> f32 {
        self.cell_size
    }

    /// Photon `i` (in the grid's order).
    pub fn photon(&self, i: u32) -> Photon {
        let i = i as usize;
        Photon { position: self.positions[i], normal: self.normals[i], flux: self.flux[i] }
    }

    /// Position of photon `i`, m.
    #[inline]
    pub fn position(&self, i: u32) -> Vec3 {
        self.positions[i as usize]
    }

    /// Unit normal of the surface photon `i` landed on.
    #[inline]
    pub fn normal(&self, i: u32) -> Vec3 {
        self.normals[i as usize]
    }

    /// Flux of photon `i`, W (RGB).
    #[inline]
    pub fn flux(&self, i: u32) -> Vec3 {
        self.flux[i as usize]
    }

    /// Sum of the flux of all stored photons, W (RGB).
    pub fn total_flux(&self) -> Vec3 {
        self.flux.iter().map(|f| f.as_dvec3()).sum::<glam::DVec3>().as_vec3()
    }

    fn cell_coords(&self, p: Vec3) -> UVec3 {
        let c = ((p - self.origin) / self.cell_size).floor().max(Vec3::ZERO).as_uvec3();
        c.min(self.dims - UVec3::ONE)
    }

    fn cell_of(&self, p: Vec3) -> u32 {
        let c = self.cell_coords(p);
        (c.z * self.dims.y + c.y) * self.dims.x + c.x
    }

    /// The lowest and highest cells of the box of the ball of `radius` about `p`, clamped
    /// into the grid; `None` when the box lies outside it (or the grid is empty).
    #[inline]
    fn cells_within(&self, p: Vec3, radius: f32) -> Option<(UVec3, UVec3)> {
        if self.positions.is_empty() || !p.is_finite() {
            return None;
        }
        let lo_f = (p - radius - self.origin) / self.cell_size;
        let hi_f = (p + radius - self.origin) / self.cell_size;
        // Entirely outside the grid.
        if hi_f.cmplt(Vec3::ZERO).any() || lo_f.cmpge(self.dims.as_vec3()).any() {
            return None;
        }
        Some((self.cell_coords(p - radius), self.cell_coords(p + radius)))
    }

    /// Calls `visit(i, d²)` for every photon within `radius` of `p` whose normal has
    /// `normal · n ≥ min_cos`.
    #[inline]
    fn for_each_within(&self, p: Vec3, n: Vec3, radius: f32, min_cos: f32, mut visit: impl FnMut(u32, f32)) {
        let Some((lo, hi)) = self.cells_within(p, radius) else { return };
        let r2 = radius * radius;
        for z in lo.z..=hi.z {
            for y in lo.y..=hi.y {
                let row = (z * self.dims.y + y) * self.dims.x;
                let begin = self.cell_start[(row + lo.x) as usize] as usize;
                let end = self.cell_start[(row + hi.x + 1) as usize] as usize;
                for i in begin..end {
                    let d2 = (self.positions[i] - p).length_squared();
                    if d2 <= r2 && self.normals[i].dot(n) >= min_cos {
                        visit(i as u32, d2);
                    }
                }
            }
        }
    }

    /// How many photons the cells [`PhotonGrid::for_each_within`] visits for (`p`, `radius`)
    /// hold: at least as many as it can find.
    #[inline]
    fn photons_in_cells_within(&self, p: Vec3, radius: f32) -> usize {
        let Some((lo, hi)) = self.cells_within(p, radius) else { return 0 };
        let mut count = 0;
        for z in lo.z..=hi.z {
            for y in lo.y..=hi.y {
                let row = (z * self.dims.y + y) * self.dims.x;
                count += (self.cell_start[(row + hi.x + 1) as usize] - self.cell_start[(row + lo.x) as usize]) as usize;
            }
        }
        count
    }

    /// All photons within `radius` of `p` facing like `n` (normal · n ≥ `min_cos`).
    pub fn within_radius(&self, p: Vec3, n: Vec3, radius: f32, min_cos: f32) -> Vec<(f32, u32)> {
        let mut found = Vec::new();
        self.for_each_within(p, n, radius, min_cos, |i, d2| found.push((d2, i)));
        found
    }

    /// The `k` photons nearest to `p` within `max_radius` facing like `n`.
    pub fn k_nearest(&self, p: Vec3, n: Vec3, k: usize, max_radius: f32, min_cos: f32) -> Neighbours {
        let mut photons = Vec::new();
        let radius_squared = self.k_nearest_into(p, n, k, max_radius, min_cos, &mut photons);
        Neighbours { photons, radius_squared }
    }

    /// [`PhotonGrid::k_nearest`] into a caller's buffer (reused across queries, so the hot
    /// loop allocates nothing); returns the squared radius of the estimate's disk. Candidates
    /// within `max_radius` are collected and the k nearest selected in O(n)
    /// (`select_nth_unstable`), which measured faster than a heap at k = 50–100.
    pub fn k_nearest_into(
        &self,
        p: Vec3,
        n: Vec3,
        k: usize,
        max_radius: f32,
        min_cos: f32,
        found: &mut Vec<(f32, u32)>,
    ) -> f32 {
        found.clear();
        // First within 0.7 × max_radius (a smaller region of cells); when that already holds
        // k photons, the k nearest are among them. Otherwise search the whole radius. Where
        // the smaller region's cells hold fewer than k photons in all (a sparse map, such as
        // a caustic map away from its caustics), the first search cannot succeed and is
        // skipped: counting them costs a subtraction per row of cells.
        let first_radius = 0.7 * max_radius;
        if first_radius > self.cell_size && self.photons_in_cells_within(p, first_radius) >= k {
            self.for_each_within(p, n, first_radius, min_cos, |i, d2| found.push((d2, i)));
        }
        if found.len() < k {
            found.clear();
            self.for_each_within(p, n, max_radius, min_cos, |i, d2| found.push((d2, i)));
        }
        if k == 0 {
            found.clear();
            return max_radius * max_radius;
        }
        if found.len() < k {
            return max_radius * max_radius;
        }
        let by_distance = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if found.len() > k {
            found.select_nth_unstable_by(k - 1, by_distance);
            found.truncate(k);
        }
        found.iter().map(|x| x.0).fold(0.0, f32::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::sampling::Rng;
    use proptest::prelude::{ProptestConfig, any, prop_assert, prop_assert_eq, proptest};

    fn random_photons(seed: u64, n: usize) -> Vec<Photon> {
        let mut rng = Rng::for_index(seed, 0);
        (0..n)
            .map(|_| {
                let position = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32() * 0.3);
                let normal = if rng.next_f32() < 0.8 { Vec3::Z } else { Vec3::X };
                Photon { position, normal, flux: Vec3::splat(rng.next_f32()) }
            })
            .collect()
    }

    fn brute_within(photons: &[Photon], p: Vec3, n: Vec3, r: f32, min_cos: f32) -> Vec<Photon> {
        photons
            .iter()
            .filter(|q| (q.position - p).length_squared() <= r * r && q.normal.dot(n) >= min_cos)
            .copied()
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn radius_query_equals_brute_force(seed in any::<u64>(), n in 0usize..3000, cell in 0.01f32..0.5, r in 0.0f32..0.5,
                                           x in -0.2f32..1.2, y in -0.2f32..1.2, z in -0.2f32..0.5) {
            let photons = random_photons(seed, n);
            let grid = PhotonGrid::build(&photons, cell);
            let p = Vec3::new(x, y, z);
            // The query radius may exceed the cell size: still exact.
            let mut found: Vec<Photon> = grid.within_radius(p, Vec3::Z, r, 0.5).iter().map(|&(_, i)| grid.photon(i)).collect();
            let mut expected = brute_within(&photons, p, Vec3::Z, r, 0.5);
            let key = |a: &Photon| (a.position.x.to_bits(), a.position.y.to_bits(), a.position.z.to_bits());
            found.sort_by_key(key);
            expected.sort_by_key(key);
            prop_assert_eq!(found, expected);
        }

        #[test]
        fn knn_query_equals_brute_force(seed in any::<u64>(), n in 0usize..3000, k in 1usize..120, r in 0.01f32..0.6,
                                        cells_per_radius in 0.6f32..5.0,
                                        x in -0.2f32..1.2, y in -0.2f32..1.2, z in -0.2f32..0.5) {
            let photons = random_photons(seed, n);
            // Cells of a fraction of the radius too (the maps' are half of it), so that the
            // first, smaller search runs — or is skipped where its cells hold fewer than k.
            let grid = PhotonGrid::build(&photons, r / cells_per_radius);
            let p = Vec3::new(x, y, z);
            let result = grid.k_nearest(p, Vec3::Z, k, r, 0.5);
            let mut expected: Vec<f32> = brute_within(&photons, p, Vec3::Z, r, 0.5).iter().map(|q| (q.position - p).length_squared()).collect();
            expected.sort_by(f32::total_cmp);
            expected.truncate(k);
            let mut found: Vec<f32> = result.photons.iter().map(|x| x.0).collect();
            found.sort_by(f32::total_cmp);
            prop_assert_eq!(&found, &expected);
            if expected.len() == k {
                prop_assert_eq!(result.radius_squared, *expected.last().unwrap());
            } else {
                prop_assert_eq!(result.radius_squared, r * r);
            }
            prop_assert!(result.photons.iter().all(|&(_, i)| grid.photon(i).normal == Vec3::Z));
        }
    }

    #[test]
    fn non_finite_photons_are_not_stored() {
        let mut photons = random_photons(1, 100);
        photons[3].flux.x = f32::NAN;
        photons[7].position.y = f32::INFINITY;
        let grid = PhotonGrid::build(&photons, 0.1);
        assert_eq!(grid.len(), 98);
        assert!(grid.total_flux().is_finite());
    }

    #[test]
    fn tiny_cells_are_capped() {
        let photons = random_photons(2, 1000);
        let grid = PhotonGrid::build(&photons, 1e-7);
        assert!(grid.cell_start.len() <= MAX_CELLS + 1);
        assert_eq!(grid.within_radius(photons[5].position, Vec3::Z, 0.0, -1.0).len(), 1);
    }
}
