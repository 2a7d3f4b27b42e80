//! Irradiance sample points: where a relight evaluates the photon map on behalf of the hit
//! records near it.
//!
//! Hit records are visited in (cache point, ray) order; each lands in a key (the cube of a
//! [`SampleGrid`] level containing it, and which of the six axis directions its normal —
//! turned towards the cache point — is closest to). The first hit in a key becomes that key's
//! sample point, and every hit in the key reads that sample. A hit is at most its cube's
//! diagonal from its sample. The coarsest cube is `spacing` on a side, a fraction of the
//! scene's extent; a hit near its cache point on a ray between two objects, one of them small
//! against that cube — in the contact shadow of a chair in a hall — is keyed in cubes halved
//! until they are no larger than [`NEAR_SIDE`] × its distance or [`FEATURE_SIDE`] × the
//! object's size (at most `levels` times), so it does not read an estimate taken on the lit
//! floor beside it however large the room around it (docs/CHOICES.md). A hit's key depends
//! only on its own record and its cache point.

use crate::point::{CachePoint, ChainRecord, HitRecord, SamplePoint};
use geometry::Scene;
use glam::{I64Vec3, IVec3, Vec3};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

/// Which of the six axis directions `n` is nearest (0 +x, 1 −x, 2 +y, 3 −y, 4 +z, 5 −z).
pub fn normal_bucket(n: Vec3) -> u8 {
    let a = n.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    axis * 2 + (n[axis as usize] < 0.0) as u8
}

/// A sample's key: the cube a hit lies in, at its level, and its normal's direction
/// (`level · 6 +` [`normal_bucket`]).
pub type SampleKey = (IVec3, u8);

/// A hit's cube is halved while its side is more than this × the hit's distance from its
/// cache point …
pub const NEAR_SIDE: f32 = 1.0;
/// … and more than this × the size of the smaller of the two objects the hit's ray joins
/// (the cache point's and the hit's, when they differ; [`geometry::Object::size`]), and the
/// grid has a finer level.
pub const FEATURE_SIDE: f32 = 0.125;

/// The cubes that group hit records into samples: `spacing` (m) on a side at level 0, and
/// halved at each of up to `levels` finer levels for hits near their cache point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleGrid {
    /// Side of a level-0 cube, m.
    pub spacing: f32,
    /// Finer levels, each half the side of the one before.
    pub levels: u8,
}

impl SampleGrid {
    /// The level of a hit `distance` m from its cache point, on a ray between two objects the
    /// smaller of which is `feature` m in size: the coarsest whose cube's side is at most
    /// [`NEAR_SIDE`] × `distance` or at most [`FEATURE_SIDE`] × `feature`, or the finest there
    /// is. A room's cubes stay coarse; where a small object meets the room — its contact
    /// shadow — hits are keyed in cubes at that object's scale.
    pub fn level(&self, distance: f32, feature: f32) -> u8 {
        let (mut level, mut side) = (0, self.spacing);
        while level < self.levels && side > NEAR_SIDE * distance && side > FEATURE_SIDE * feature {
            side *= 0.5;
            level += 1;
        }
        level
    }

    /// Whether any hit in `scene` can be keyed finer than level 0: only beside an object
    /// smaller than `spacing` / [`FEATURE_SIDE`].
    pub fn refines_in(&self, scene: &Scene) -> bool {
        self.levels > 0 && scene.objects().iter().any(|o| self.spacing > FEATURE_SIDE * o.size())
    }

    /// Side of a cube at `level`, m.
    pub fn side(&self, level: u8) -> f32 {
        self.spacing * 0.5f32.powi(level as i32)
    }

    fn key(&self, position: Vec3, normal: Vec3, level: u8) -> SampleKey {
        ((position / self.side(level)).floor().as_ivec3(), level * 6 + normal_bucket(normal))
    }
}

/// A chunk's first hit of each key (key, position, normal, level) in order, and for each of its
/// hits the index of its key's first among them ([`HitRecord::MISS`] for a miss).
type ChunkKeys = (Vec<HitKeyed>, Vec<u32>);

/// Which sample serves each key.
pub type SampleKeys = ahash::AHashMap<SampleKey, u32>;

/// The keys of existing samples (each sample is the first hit of its key, so its own
/// position, normal and level give the key back).
pub fn sample_keys(samples: &[SamplePoint], grid: SampleGrid) -> SampleKeys {
    samples.iter().enumerate().map(|(i, s)| (grid.key(s.position(), s.normal(), s.level as u8), i as u32)).collect()
}

/// A hit's surface as a sample keys it: position (m), normal, level.
type HitKeyed = (SampleKey, Vec3, Vec3, u8);

/// The key, position, normal and level a hit record reads its sample by (`None` for a
/// miss): the cube holding the hit at the level its distance from its cache point and the
/// objects its ray joins give ([`SampleGrid::level`]), and the side of its triangle facing its
/// cache point — or the side its chain arrived on.
/// `index` is the hit's flat index, `point` its cache point.
fn hit_key(
    scene: &Scene,
    point: &CachePoint,
    hit: &HitRecord,
    index: u32,
    chains: &[ChainRecord],
    grid: SampleGrid,
) -> Option<HitKeyed> {
    hit_surface(scene, point, hit, index, chains).map(|(position, normal)| {
        let distance = position.distance(point.position());
        // A hit whose coarsest cube is already no larger than its distance stays at level 0
        // whatever the objects (`SampleGrid::level`): their sizes, two searches over the
        // objects, are looked up only for the hits near their point.
        let near = grid.levels > 0 && grid.spacing > NEAR_SIDE * distance;
        let level = grid.level(distance, if near { feature(scene, point, hit) } else { f32::INFINITY });
        (grid.key(position, normal, level), position, normal, level)
    })
}

/// The size of the smaller of the two objects a hit record's ray joins — its cache point's
/// and its hit's — m; infinite for a ray from an object to itself, whose hits keep the
/// coarsest cube (an object's own folds are finer than any cube its size allows; keying
/// them finer gave hall-64 2.6× the samples for 0.0008 of its mean, docs/CHOICES.md).
fn feature(scene: &Scene, point: &CachePoint, hit: &HitRecord) -> f32 {
    let (own, hit) = (scene.object_of(point.triangle), scene.object_of(hit.triangle));
    match own == hit {
        true => f32::INFINITY,
        false => scene.objects()[own].size().min(scene.objects()[hit].size()),
    }
}

fn sample_at(position: Vec3, normal: Vec3, level: u8) -> SamplePoint {
    SamplePoint { position: position.to_array(), normal: normal.to_array(), level: level as u32 }
}

/// The position and normal [`hit_key`] keys a hit record by (`None` for a miss).
#[inline]
fn hit_surface(
    scene: &Scene,
    point: &CachePoint,
    hit: &HitRecord,
    index: u32,
    chains: &[ChainRecord],
) -> Option<(Vec3, Vec3)> {
    if hit.is_miss() {
        return None;
    }
    let (b1, b2) = hit.barycentrics();
    // The point and the face: `Scene::surface_point`'s, without the normals it interpolates.
    let (position, geometric_normal) = (scene.position_at(hit.triangle, b1, b2), scene.geometric_normal(hit.triangle));
    let front = match chains.binary_search_by_key(&index, |c| c.hit) {
        Ok(c) => chains[c].front != 0,
        Err(_) => geometric_normal.dot(point.position() - position) >= 0.0,
    };
    Some((position, if front { geometric_normal } else { -geometric_normal }))
}

/// [`assign_samples`]' result, found from the samples as they are when only the hit records
/// `changed` (flat indices, ascending) are new — their sample fields [`HitRecord::MISS`] — and
/// every other record still reads its sample: what a move that re-traced a few rays
/// needs, instead of keying every record again. A key's sample is its first record in
/// (point, ray) order among the records kept and the new ones; samples are numbered in that
/// order; a sample no record reads any more goes. `keys` (the samples' keys, or empty to be
/// made) follows. Equal to [`assign_samples`] bit for bit (tested, and by the move identity).
#[allow(clippy::too_many_arguments)]
pub fn reassign_samples(
    scene: &Scene,
    points: &[CachePoint],
    hits: &mut [HitRecord],
    chains: &[ChainRecord],
    gather_rays: usize,
    grid: SampleGrid,
    samples: &mut Vec<SamplePoint>,
    keys: &mut SampleKeys,
    changed: &[u32],
) {
    if keys.is_empty() {
        *keys = sample_keys(samples, grid);
    }
    // Each sample's first record among those that kept theirs.
    let mut first = vec![u32::MAX; samples.len()];
    for (j, hit) in hits.iter().enumerate() {
        if hit.sample != HitRecord::MISS && first[hit.sample as usize] == u32::MAX {
            first[hit.sample as usize] = j as u32;
        }
    }
    // The new records' keys (in parallel), then in order: an earlier first for an existing
    // key, or a new sample for a new one.
    let n = gather_rays;
    let keyed: Vec<Option<SampleKey>> = changed
        .par_iter()
        .map(|&j| {
            let hit = &hits[j as usize];
            hit_key(scene, &points[j as usize / n], hit, j, chains, grid).map(|(key, ..)| key)
        })
        .collect();
    for (&j, key) in changed.iter().zip(&keyed) {
        let Some(key) = key else { continue };
        let s = *keys.entry(*key).or_insert_with(|| {
            first.push(u32::MAX);
            first.len() as u32 - 1
        });
        let f = &mut first[s as usize];
        *f = (*f).min(j);
        hits[j as usize].sample = s;
    }
    // Numbered by first record; each at its first record's surface.
    let mut order: Vec<u32> = (0..first.len() as u32).filter(|&s| first[s as usize] != u32::MAX).collect();
    order.sort_unstable_by_key(|&s| first[s as usize]);
    let mut renumbered = vec![HitRecord::MISS; first.len()];
    for (new, &s) in order.iter().enumerate() {
        renumbered[s as usize] = new as u32;
    }
    *samples = order
        .par_iter()
        .map(|&s| {
            let j = first[s as usize];
            let (_, position, normal, level) =
                hit_key(scene, &points[j as usize / n], &hits[j as usize], j, chains, grid)
                    .expect("a sample's first record is a hit");
            sample_at(position, normal, level)
        })
        .collect();
    hits.par_iter_mut().filter(|h| h.sample != HitRecord::MISS).for_each(|h| h.sample = renumbered[h.sample as usize]);
    keys.retain(|_, s| renumbered[*s as usize] != HitRecord::MISS);
    keys.values_mut().for_each(|s| *s = renumbered[*s as usize]);
}

/// Assigns each hit record its sample (`hit.sample`), creating samples for new keys.
pub fn assign_samples(
    scene: &Scene,
    points: &[CachePoint],
    hits: &mut [HitRecord],
    chains: &[ChainRecord],
    gather_rays: usize,
    grid: SampleGrid,
) -> Vec<SamplePoint> {
    if !grid.refines_in(scene)
        && let Some(samples) = assign_samples_dense(scene, points, hits, chains, gather_rays, grid.spacing)
    {
        return samples;
    }
    let mut samples = Vec::new();
    assign_samples_to(scene, points, hits, (0, chains), gather_rays, grid, &mut SampleKeys::new(), &mut samples);
    samples
}

/// At most this many slots (cubes × six normal directions) make a dense table of keys for
/// [`assign_samples_dense`]: 64 MB of record indices.
const DENSE_SLOTS: i64 = 1 << 24;

/// [`assign_samples`] of a grid that keys every hit at level 0, through a dense table of
/// every key the scene's surfaces can have (the cubes of side `spacing` over its box, one of
/// margin around it, by the six normal directions): in parallel, each record lowers its
/// key's slot to its own index (an atomic minimum); the records that are their slot's
/// minimum are the keys' first hits, in record order the samples; then each record reads its
/// slot's sample. The hashed chunks' result bit for bit (tested), in 0.7–0.8× their time on
/// scene b's 3.4M records (most of what is left is finding each hit's point and face).
/// `None`, with nothing changed, when the table would be larger than [`DENSE_SLOTS`] or a
/// hit lies outside it.
fn assign_samples_dense(
    scene: &Scene,
    points: &[CachePoint],
    hits: &mut [HitRecord],
    chains: &[ChainRecord],
    gather_rays: usize,
    spacing: f32,
) -> Option<Vec<SamplePoint>> {
    let bounds = scene.bounds();
    if bounds.is_empty() || u32::try_from(hits.len()).is_err() {
        return None;
    }
    let cube = |p: Vec3| (p / spacing).floor().as_i64vec3();
    let lo = cube(bounds.min) - 1;
    let dims = cube(bounds.max) + 2 - lo;
    if dims.min_element() <= 0 || dims.x.checked_mul(dims.y)?.checked_mul(dims.z)?.checked_mul(6)? > DENSE_SLOTS {
        return None;
    }
    const NONE: u32 = u32::MAX;
    let slots: Vec<AtomicU32> = (0..dims.x * dims.y * dims.z * 6).map(|_| AtomicU32::new(NONE)).collect();
    let outside = AtomicBool::new(false);
    let slot_of: Vec<u32> = hits
        .par_iter()
        .enumerate()
        .with_min_len(4096)
        .map(|(j, hit)| {
            let Some((position, normal)) = hit_surface(scene, &points[j / gather_rays], hit, j as u32, chains) else {
                return NONE;
            };
            // The key's cube (as `key` finds it), in the table.
            let c = (position / spacing).floor().as_ivec3().as_i64vec3() - lo;
            if c.cmplt(I64Vec3::ZERO).any() || c.cmpge(dims).any() {
                outside.store(true, Ordering::Relaxed);
                return NONE;
            }
            let slot = (((c.z * dims.y + c.y) * dims.x + c.x) * 6 + normal_bucket(normal) as i64) as usize;
            // Most records find their key's slot already lower (a thread's records come in
            // order): a plain load spares them the locked read-modify-write.
            if slots[slot].load(Ordering::Relaxed) > j as u32 {
                slots[slot].fetch_min(j as u32, Ordering::Relaxed);
            }
            slot as u32
        })
        .collect();
    if outside.load(Ordering::Relaxed) {
        return None;
    }
    // The keys' first records, in order: the samples.
    let firsts: Vec<u32> = (0..hits.len() as u32)
        .into_par_iter()
        .with_min_len(4096)
        .filter(|&j| {
            let slot = slot_of[j as usize];
            slot != NONE && slots[slot as usize].load(Ordering::Relaxed) == j
        })
        .collect();
    let samples = firsts
        .par_iter()
        .map(|&j| {
            let (position, normal) =
                hit_surface(scene, &points[j as usize / gather_rays], &hits[j as usize], j, chains)
                    .expect("a first record is a hit");
            sample_at(position, normal, 0)
        })
        .collect();
    for (s, &j) in firsts.iter().enumerate() {
        slots[slot_of[j as usize] as usize].store(s as u32, Ordering::Relaxed);
    }
    hits.par_iter_mut().zip(&slot_of).with_min_len(4096).for_each(|(hit, &slot)| {
        hit.sample = if slot == NONE { HitRecord::MISS } else { slots[slot as usize].load(Ordering::Relaxed) };
    });
    Some(samples)
}

/// [`assign_samples`] continuing existing `samples` with their `keys`: new hits read
/// existing samples where their key has one. `chains` = (flat index of `hits[0]`, the chains
/// of these hits, sorted): a hit reached through mirrors or glass reads the side its chain
/// arrived on, any other the side facing its cache point.
#[allow(clippy::too_many_arguments)]
pub fn assign_samples_to(
    scene: &Scene,
    points: &[CachePoint],
    hits: &mut [HitRecord],
    chains: (u32, &[ChainRecord]),
    gather_rays: usize,
    grid: SampleGrid,
    keys: &mut SampleKeys,
    samples: &mut Vec<SamplePoint>,
) {
    let (first_hit, chains) = chains;
    // The sample of a key is its first hit in (point, ray) order. In waves of chunks: each
    // chunk, in parallel, finds its hits' keys and surfaces (the bulk of the work) and its own
    // first hit of each key, each hit noting which of those is its key's; the chunks' firsts
    // are merged in chunk order (the only sequential part: one entry per key and chunk, not
    // per hit), which is the global first occurrence order, giving each chunk's firsts their
    // samples; then each hit takes its first's sample, in parallel.
    const CHUNK: usize = 1 << 15;
    const WAVE: usize = 16;
    let key_of =
        |j: usize, hit: &HitRecord| hit_key(scene, &points[j / gather_rays], hit, first_hit + j as u32, chains, grid);
    for (w, wave) in hits.chunks_mut(CHUNK * WAVE).enumerate() {
        let chunks: Vec<ChunkKeys> = wave
            .par_chunks(CHUNK)
            .enumerate()
            .map(|(c, chunk)| {
                let base = (w * WAVE + c) * CHUNK;
                let mut firsts = Vec::new();
                let mut seen = SampleKeys::new();
                let of_hit: Vec<u32> = chunk
                    .iter()
                    .enumerate()
                    .map(|(j, hit)| match key_of(base + j, hit) {
                        None => HitRecord::MISS,
                        Some(keyed) => *seen.entry(keyed.0).or_insert_with(|| {
                            firsts.push(keyed);
                            firsts.len() as u32 - 1
                        }),
                    })
                    .collect();
                (firsts, of_hit)
            })
            .collect();
        let first_samples: Vec<Vec<u32>> = chunks
            .iter()
            .map(|(firsts, _)| {
                let sample_of = |&(k, position, normal, level): &HitKeyed| {
                    *keys.entry(k).or_insert_with(|| {
                        samples.push(sample_at(position, normal, level));
                        samples.len() as u32 - 1
                    })
                };
                firsts.iter().map(sample_of).collect()
            })
            .collect();
        wave.par_chunks_mut(CHUNK).zip(chunks.par_iter().zip(&first_samples)).for_each(
            |(chunk, ((_, of_hit), first_samples))| {
                for (hit, &first) in chunk.iter_mut().zip(of_hit) {
                    hit.sample = if first == HitRecord::MISS { HitRecord::MISS } else { first_samples[first as usize] };
                }
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Built-in scene `name` baked with the preview parameters, `gather_rays` rays a point,
    /// `levels` finer sample levels and level-0 cubes of `spacing` × its extent; the rays a
    /// point and the sample grid.
    fn preview_bake(
        name: &str,
        gather_rays: u32,
        levels: u8,
        spacing: f32,
    ) -> (Scene, crate::Cache, usize, SampleGrid) {
        let scene = geometry::builtin_scene(name).unwrap();
        let bvh = geometry::Bvh::build(&scene);
        let params = crate::BakeParams {
            gather_rays,
            sample_levels: levels,
            sample_spacing_fraction: spacing,
            ..crate::BakeParams::preview()
        };
        let cache = crate::Cache::bake(&scene, &bvh, &params, &|_, _, _| {}).unwrap();
        let grid = params.sample_grid(cache.extent);
        (scene, cache, gather_rays as usize, grid)
    }

    /// A hit's level: the coarsest cube no larger than its distance or than the feature's
    /// fraction, the finest there is for a hit at its point beside a small object.
    #[test]
    fn near_hits_beside_small_objects_are_keyed_in_finer_cubes() {
        let grid = SampleGrid { spacing: 0.08, levels: 2 };
        let small = 0.0;
        assert_eq!(grid.level(1.0, small), 0);
        assert_eq!(grid.level(0.08, small), 0);
        assert_eq!(grid.level(0.079, small), 1);
        assert_eq!(grid.level(0.04, small), 1);
        assert_eq!(grid.level(0.03, small), 2);
        assert_eq!(grid.level(0.0, small), 2);
        // The room's own scale: no finer cube than the feature's fraction.
        assert_eq!(grid.level(0.0, 0.08 / FEATURE_SIDE), 0);
        assert_eq!(grid.level(0.0, 0.05 / FEATURE_SIDE), 1);
        assert_eq!(grid.level(0.0, 0.03 / FEATURE_SIDE), 2);
        assert_eq!(SampleGrid { levels: 0, ..grid }.level(0.0, small), 0);
        assert_eq!(grid.side(2), 0.02);
    }

    /// With finer levels, every hit is within its cube's diagonal of its sample, at the level
    /// its distance and objects give; and the samples' own levels give their keys back.
    /// Scene a's spheres are small against cubes of 8% of its extent.
    #[test]
    fn a_hit_reads_a_sample_near_it_for_its_distance() {
        let (scene, cache, n, grid) = preview_bake("cornell-spheres", 32, 2, 0.08);
        let (_, coarse, _, coarse_grid) = preview_bake("cornell-spheres", 32, 0, 0.08);
        let (points, samples) = (cache.points(), cache.samples());
        let mut finer = 0;
        for (j, hit) in cache.hits().iter().enumerate().filter(|(_, h)| !h.is_miss()) {
            let (b1, b2) = hit.barycentrics();
            let at = scene.position_at(hit.triangle, b1, b2);
            let sample = &samples[hit.sample as usize];
            let distance = at.distance(points[j / n].position());
            let side = grid.side(sample.level as u8);
            assert_eq!(sample.level as u8, grid.level(distance, feature(&scene, &points[j / n], hit)), "record {j}");
            assert!(at.distance(sample.position()) <= side * 3f32.sqrt() * 1.0001, "record {j}");
            finer += (sample.level > 0) as usize;
        }
        assert!(finer > 100, "{finer} records read finer samples");
        assert!(grid.refines_in(&scene) && !coarse_grid.refines_in(&scene));
        assert!(samples.len() > coarse.samples().len());
        assert!(coarse.samples().iter().all(|s| s.level == 0) && coarse_grid.spacing == grid.spacing);
        let keys = sample_keys(samples, grid);
        assert_eq!(keys.len(), samples.len(), "every sample its own key");
    }

    /// Re-keying only the records that changed gives what keying every record
    /// gives: the same samples, numbered the same, read by the same records — whether a
    /// changed record takes a key's first place, leaves it, or opens a new key, at any level.
    #[test]
    fn reassigning_changed_points_equals_assigning_all() {
        let (scene, cache, n, grid) = preview_bake("cornell-spheres", 16, crate::SAMPLE_LEVELS, 0.08);
        assert!(cache.samples().iter().any(|s| s.level > 0) && cache.samples().iter().any(|s| s.level == 0));
        let points = cache.points();
        let mut rng = geometry::sampling::Rng::for_index(0x5a3, 0);
        for round in 0..4 {
            // Some points' records replaced by other points' (new surfaces for them), a few
            // by misses; the first point always, to move first places.
            let mut hits = cache.hits().to_vec();
            let mut samples = cache.samples().to_vec();
            let mut changed: Vec<u32> = (0..hits.len() as u32).filter(|_| rng.next_f32() < 0.05).collect();
            if round % 2 == 0 && changed.first() != Some(&0) {
                changed.insert(0, 0);
            }
            for &j in &changed {
                let from = (rng.next_f32() * hits.len() as f32) as usize % hits.len();
                let replaced = if rng.next_f32() < 0.1 { HitRecord::miss() } else { hits[from] };
                hits[j as usize] = HitRecord { sample: HitRecord::MISS, ..replaced };
            }
            let mut expected_hits = hits.clone();
            let expected = assign_samples(&scene, points, &mut expected_hits, &[], n, grid);
            let mut keys = SampleKeys::new();
            reassign_samples(&scene, points, &mut hits, &[], n, grid, &mut samples, &mut keys, &changed);
            assert!(samples == expected, "round {round}: samples differ");
            assert!(hits == expected_hits, "round {round}: sample ids differ");
            assert_eq!(keys, sample_keys(&expected, grid), "round {round}: keys");
        }
    }

    /// The dense table of keys assigns what the hashed chunks assign, chains (mirrors and
    /// glass) among the records; a table that would be too large is declined. The built-in
    /// scenes' objects are large against their cubes, so their bakes key every hit at level 0
    /// and take the table.
    #[test]
    fn the_dense_table_assigns_as_the_hashed_chunks() {
        for name in ["cornell-spheres", "cornell-dragon", "cornell-specular"] {
            let scene = geometry::builtin_scene(name).unwrap();
            let extent = scene.bounds().extent();
            assert!(!crate::BakeParams::paper().sample_grid(extent).refines_in(&scene), "{name}");
        }
        let (scene, cache, n, grid) = preview_bake("cornell-specular", 32, 0, 0.01);
        let spacing = grid.spacing;
        let (points, chains) = (cache.points(), cache.chains());
        assert!(!chains.is_empty());
        let mut dense_hits = cache.hits().to_vec();
        let dense = assign_samples_dense(&scene, points, &mut dense_hits, chains, n, spacing).expect("a small table");
        let (mut hashed_hits, mut hashed) = (cache.hits().to_vec(), Vec::new());
        assign_samples_to(&scene, points, &mut hashed_hits, (0, chains), n, grid, &mut SampleKeys::new(), &mut hashed);
        assert!(!dense.is_empty() && dense == hashed);
        assert!(dense_hits == hashed_hits);
        let mut unchanged = cache.hits().to_vec();
        assert!(assign_samples_dense(&scene, points, &mut unchanged, chains, n, spacing * 1e-3).is_none());
        assert!(unchanged == cache.hits());
    }

    /// The waves of parallel chunks give what one pass in (point, ray) order gives: each
    /// key's sample is its first hit, samples numbered in that order.
    #[test]
    fn samples_are_each_keys_first_hit_in_order() {
        let scene = geometry::builtin_scene("cornell-specular").unwrap();
        let bvh = geometry::Bvh::build(&scene);
        let params = crate::BakeParams::paper();
        let cache = crate::Cache::bake(&scene, &bvh, &params, &|_, _, _| {}).unwrap();
        let grid = params.sample_grid(cache.extent);
        let (n, chains) = (params.gather_rays as usize, cache.chains());
        assert!(cache.hits().len() > (1 << 15) * 16, "more than one wave: {}", cache.hits().len());
        let mut keys = SampleKeys::new();
        let mut samples = Vec::new();
        let mut expected = Vec::new();
        for (j, hit) in cache.hits().iter().enumerate() {
            if hit.is_miss() {
                expected.push(HitRecord::MISS);
                continue;
            }
            let point = &cache.points()[j / n];
            let (b1, b2) = hit.barycentrics();
            let at = scene.surface_point(hit.triangle, b1, b2);
            let front = match chains.binary_search_by_key(&(j as u32), |c| c.hit) {
                Ok(c) => chains[c].front != 0,
                Err(_) => at.geometric_normal.dot(point.position() - at.position) >= 0.0,
            };
            let normal = if front { at.geometric_normal } else { -at.geometric_normal };
            let level = grid.level(at.position.distance(point.position()), feature(&scene, point, hit));
            expected.push(*keys.entry(grid.key(at.position, normal, level)).or_insert_with(|| {
                samples.push(sample_at(at.position, normal, level));
                samples.len() as u32 - 1
            }));
        }
        assert!(cache.samples() == samples.as_slice());
        assert!(cache.hits().iter().map(|h| h.sample).eq(expected));
    }
}
