//! The spatial index answering "which cache points may be usable at p": precomputed
//! candidate lists per surface voxel, which view independence makes possible.
//!
//! The scene's bounds are cut into cubic voxels; a voxel some triangle passes through is a
//! *surface voxel*. Each surface voxel lists every cache point whose sphere of influence
//! (radius a_render · R_k, beyond which Ward's weight is below 1/a_render) overlaps it. A
//! lookup is one array read for the voxel and a scan of its list; queries only ever happen
//! on surfaces, so empty space costs nothing.

use glam::{IVec3, UVec3, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The voxel grid's geometry.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VoxelGrid {
    pub origin: [f32; 3],
    /// m.
    pub voxel_size: f32,
    pub dims: [u32; 3],
}

/// Voxels per axis at most (along the longest axis): bounds the dense voxel→slot table.
const MAX_DIM: u32 = 160;

impl VoxelGrid {
    /// A grid over `bounds` (grown by one voxel each side) with voxels of about `desired`
    /// size, but no more than [`MAX_DIM`] along the longest axis.
    pub fn new(min: Vec3, max: Vec3, desired: f32) -> VoxelGrid {
        let extent = (max - min).max(Vec3::splat(f32::MIN_POSITIVE));
        let voxel_size = desired.max(extent.max_element() / (MAX_DIM - 2) as f32).max(f32::MIN_POSITIVE);
        let origin = min - Vec3::splat(voxel_size);
        let dims = ((extent / voxel_size).ceil().as_uvec3() + UVec3::splat(2)).min(UVec3::splat(MAX_DIM));
        VoxelGrid { origin: origin.to_array(), voxel_size, dims: dims.to_array() }
    }

    pub fn n_voxels(&self) -> usize {
        self.dims.iter().map(|&d| d as usize).product()
    }

    /// Voxel coordinates of `p`, clamped into the grid.
    pub fn coords(&self, p: Vec3) -> IVec3 {
        let c = ((p - Vec3::from(self.origin)) / self.voxel_size).floor();
        let c = if c.is_finite() { c.as_ivec3() } else { IVec3::ZERO };
        c.clamp(IVec3::ZERO, UVec3::from(self.dims).as_ivec3() - IVec3::ONE)
    }

    /// The voxel containing `p`, or `None` outside the grid.
    #[inline]
    pub fn voxel_of(&self, p: Vec3) -> Option<u32> {
        let c = (p - Vec3::from(self.origin)) / self.voxel_size;
        if !c.is_finite() || c.cmplt(Vec3::ZERO).any() || c.cmpge(UVec3::from(self.dims).as_vec3()).any() {
            return None;
        }
        Some(self.linear(c.as_ivec3()))
    }

    pub fn linear(&self, c: IVec3) -> u32 {
        let d = self.dims;
        (c.z as u32 * d[1] + c.y as u32) * d[0] + c.x as u32
    }

    pub fn voxel_min(&self, c: IVec3) -> Vec3 {
        Vec3::from(self.origin) + c.as_vec3() * self.voxel_size
    }
}

/// The surface voxels of a scene: those a triangle passes through (conservatively: the
/// triangle's plane crosses the voxel, grown by 1%, within the triangle's bounding box).
pub fn surface_voxels(scene: &geometry::Scene, grid: &VoxelGrid) -> Vec<u32> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let marked: Vec<AtomicBool> = (0..grid.n_voxels()).map(|_| AtomicBool::new(false)).collect();
    let half = 0.5 * grid.voxel_size * 1.01;
    (0..scene.n_triangles() as u32).into_par_iter().for_each(|t| {
        let [a, b, c] = scene.vertices(t);
        let n = (b - a).cross(c - a).normalize_or_zero();
        let lo = grid.coords(a.min(b).min(c) - Vec3::splat(half * 0.02));
        let hi = grid.coords(a.max(b).max(c) + Vec3::splat(half * 0.02));
        // Half the voxel's extent projected on the normal.
        let reach = half * n.abs().element_sum();
        for z in lo.z..=hi.z {
            for y in lo.y..=hi.y {
                for x in lo.x..=hi.x {
                    let v = IVec3::new(x, y, z);
                    let centre = grid.voxel_min(v) + Vec3::splat(0.5 * grid.voxel_size);
                    if n.dot(centre - a).abs() <= reach {
                        marked[grid.linear(v) as usize].store(true, Ordering::Relaxed);
                    }
                }
            }
        }
    });
    marked.iter().enumerate().filter(|(_, m)| m.load(Ordering::Relaxed)).map(|(i, _)| i as u32).collect()
}

/// Calls `visit(slot)` for every surface voxel within `radius` of `p`.
fn for_each_slot_within(grid: &VoxelGrid, slot_of: &[u32], p: Vec3, radius: f32, mut visit: impl FnMut(usize)) {
    let lo = grid.coords(p - Vec3::splat(radius));
    let hi = grid.coords(p + Vec3::splat(radius));
    let r2 = radius * radius;
    for z in lo.z..=hi.z {
        for y in lo.y..=hi.y {
            for x in lo.x..=hi.x {
                let v = IVec3::new(x, y, z);
                let slot = slot_of[grid.linear(v) as usize];
                if slot != u32::MAX && box_distance_squared(p, grid.voxel_min(v), grid.voxel_size) <= r2 {
                    visit(slot as usize);
                }
            }
        }
    }
}

/// Candidate lists being filled during placement.
pub struct GrowingIndex {
    pub grid: VoxelGrid,
    /// Sorted surface voxel ids; a voxel's slot is its position here.
    pub surface: Vec<u32>,
    /// voxel → slot, `u32::MAX` for voxels no surface passes through.
    slot_of: Vec<u32>,
    lists: Vec<Vec<u32>>,
}

/// Squared distance from `p` to the box [lo, lo + size].
fn box_distance_squared(p: Vec3, lo: Vec3, size: f32) -> f32 {
    let d = (lo - p).max(Vec3::ZERO).max(p - (lo + Vec3::splat(size)));
    d.length_squared()
}

impl GrowingIndex {
    pub fn new(grid: VoxelGrid, surface: Vec<u32>) -> GrowingIndex {
        let mut slot_of = vec![u32::MAX; grid.n_voxels()];
        for (slot, &v) in surface.iter().enumerate() {
            slot_of[v as usize] = slot as u32;
        }
        let lists = vec![Vec::new(); surface.len()];
        GrowingIndex { grid, surface, slot_of, lists }
    }

    /// Adds cache point `id` at `p` to every surface voxel within `radius`.
    pub fn insert(&mut self, id: u32, p: Vec3, radius: f32) {
        let lists = &mut self.lists;
        for_each_slot_within(&self.grid, &self.slot_of, p, radius, |slot| lists[slot].push(id));
    }

    /// This index, empty, with every `(id, p, radius)` [`GrowingIndex::insert`]ed in order,
    /// frozen: the same lists, the slots each sphere reaches found in parallel and the
    /// lists laid out at once (a move rebuilds the index of every point).
    pub fn freeze_with(self, spheres: &[(u32, Vec3, f32)]) -> CandidateIndex {
        assert!(self.lists.iter().all(Vec::is_empty), "freeze_with starts from an empty index");
        let (grid, slot_of) = (&self.grid, &self.slot_of);
        let reached: Vec<Vec<u32>> = spheres
            .par_iter()
            .map(|&(_, p, radius)| {
                let mut slots = Vec::new();
                for_each_slot_within(grid, slot_of, p, radius, |slot| slots.push(slot as u32));
                slots
            })
            .collect();
        let mut offsets = vec![0u32; self.lists.len() + 1];
        for &slot in reached.iter().flatten() {
            offsets[slot as usize + 1] += 1;
        }
        for s in 0..self.lists.len() {
            offsets[s + 1] += offsets[s];
        }
        let mut next = offsets[..self.lists.len()].to_vec();
        let mut entries = vec![0u32; *offsets.last().expect("one offset at least") as usize];
        for (&(id, ..), slots) in spheres.iter().zip(&reached) {
            for &slot in slots {
                entries[next[slot as usize] as usize] = id;
                next[slot as usize] += 1;
            }
        }
        CandidateIndex { grid: self.grid, surface: self.surface, slot_of: self.slot_of, offsets, entries }
    }

    /// The candidates for a point `p` (empty off the surface voxels).
    pub fn candidates(&self, p: Vec3) -> &[u32] {
        match self.grid.voxel_of(p).map(|v| self.slot_of[v as usize]) {
            Some(slot) if slot != u32::MAX => &self.lists[slot as usize],
            _ => &[],
        }
    }

    pub fn freeze(self) -> CandidateIndex {
        let mut offsets = Vec::with_capacity(self.lists.len() + 1);
        offsets.push(0u32);
        let mut entries = Vec::with_capacity(self.lists.iter().map(Vec::len).sum());
        for list in &self.lists {
            entries.extend_from_slice(list);
            offsets.push(entries.len() as u32);
        }
        CandidateIndex { grid: self.grid, surface: self.surface, slot_of: self.slot_of, offsets, entries }
    }
}

/// The frozen index: compressed candidate lists (CSR) per surface voxel.
#[derive(Clone, Debug, PartialEq)]
pub struct CandidateIndex {
    grid: VoxelGrid,
    /// Sorted surface voxel ids.
    surface: Vec<u32>,
    slot_of: Vec<u32>,
    /// `entries[offsets[s]..offsets[s + 1]]` are the candidates of slot s.
    offsets: Vec<u32>,
    entries: Vec<u32>,
}

/// Why stored index arrays are inconsistent.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct IndexError(pub String);

impl CandidateIndex {
    /// The voxel grid.
    pub fn grid(&self) -> &VoxelGrid {
        &self.grid
    }

    /// The surface voxels' ids, sorted; slot s is voxel `surface()[s]`.
    pub fn surface(&self) -> &[u32] {
        &self.surface
    }

    /// Per slot, where its candidates start in [`CandidateIndex::entries`] (one more than
    /// slots: slot s's are `entries()[offsets()[s]..offsets()[s + 1]]`).
    pub fn offsets(&self) -> &[u32] {
        &self.offsets
    }

    /// The candidate lists' cache point ids, slot after slot.
    pub fn entries(&self) -> &[u32] {
        &self.entries
    }

    /// Rebuilds an index from its stored arrays, checking every invariant a lookup relies on.
    pub fn from_parts(
        grid: VoxelGrid,
        surface: Vec<u32>,
        offsets: Vec<u32>,
        entries: Vec<u32>,
        n_points: usize,
    ) -> Result<CandidateIndex, IndexError> {
        let n_voxels = grid
            .dims
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d as usize).filter(|&n| n <= (1 << 26) && d > 0));
        let Some(n_voxels) = n_voxels else { return Err(IndexError(format!("voxel grid {:?} is invalid", grid.dims))) };
        if !(grid.voxel_size.is_finite() && grid.voxel_size > 0.0 && Vec3::from(grid.origin).is_finite()) {
            return Err(IndexError("voxel grid origin or size is not finite".into()));
        }
        if surface.windows(2).any(|w| w[0] >= w[1]) || surface.last().is_some_and(|&v| v as usize >= n_voxels) {
            return Err(IndexError("surface voxels are not sorted or out of range".into()));
        }
        if offsets.len() != surface.len() + 1
            || offsets[0] != 0
            || offsets.windows(2).any(|w| w[0] > w[1])
            || *offsets.last().unwrap() as usize != entries.len()
        {
            return Err(IndexError("candidate list offsets are inconsistent".into()));
        }
        if entries.iter().any(|&e| e as usize >= n_points) {
            return Err(IndexError("a candidate list names a cache point that does not exist".into()));
        }
        let mut slot_of = vec![u32::MAX; n_voxels];
        for (slot, &v) in surface.iter().enumerate() {
            slot_of[v as usize] = slot as u32;
        }
        Ok(CandidateIndex { grid, surface, slot_of, offsets, entries })
    }

    /// The cache points that may be usable at `p` (a superset; Ward's test decides).
    #[inline]
    pub fn candidates(&self, p: Vec3) -> &[u32] {
        self.slot(p).map_or(&[], |s| &self.entries[self.slot_range(s)])
    }

    /// The surface voxel slot of `p` (`None` off the surface voxels).
    #[inline]
    pub fn slot(&self, p: Vec3) -> Option<usize> {
        match self.grid.voxel_of(p).map(|v| self.slot_of[v as usize]) {
            Some(slot) if slot != u32::MAX => Some(slot as usize),
            _ => None,
        }
    }

    /// Where slot `s`'s candidates are in `entries`.
    #[inline]
    pub fn slot_range(&self, s: usize) -> std::ops::Range<usize> {
        self.offsets[s] as usize..self.offsets[s + 1] as usize
    }

    /// Calls `visit(slot)` for every surface voxel within `radius` of `p`.
    pub fn for_each_slot_within(&self, p: Vec3, radius: f32, visit: impl FnMut(usize)) {
        for_each_slot_within(&self.grid, &self.slot_of, p, radius, visit);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        /// Freezing with all spheres at once lays out the lists that inserting them one by
        /// one and freezing does.
        #[test]
        fn freezing_with_spheres_equals_inserting_them(
            spheres in prop::collection::vec((0.0f32..1.0, 0.0f32..1.0, 0.0f32..1.0, 0.001f32..0.3), 0..60),
        ) {
            let scene = geometry::builtin_scene("cornell-spheres").unwrap();
            let b = scene.bounds();
            let grid = VoxelGrid::new(b.min, b.max, 0.02 * b.extent());
            let surface = surface_voxels(&scene, &grid);
            let spheres: Vec<(u32, Vec3, f32)> = spheres
                .iter()
                .enumerate()
                .map(|(id, &(x, y, z, r))| (id as u32, b.min + (b.max - b.min) * Vec3::new(x, y, z), r * b.extent()))
                .collect();
            let mut one_by_one = GrowingIndex::new(grid, surface.clone());
            for &(id, p, r) in &spheres {
                one_by_one.insert(id, p, r);
            }
            let at_once = GrowingIndex::new(grid, surface).freeze_with(&spheres);
            prop_assert_eq!(one_by_one.freeze(), at_once);
        }
    }
}
