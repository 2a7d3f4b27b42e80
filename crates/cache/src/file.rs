//! The baked cache file (`docs/FORMAT.md` documents the bytes).
//!
//! ```text
//! offset  size  content
//! 0       8     magic "RELUMEC\0"
//! 8       4     format version, u32 little-endian
//! 12      8     xxh3-64 of everything after this field, u64 little-endian
//! 20      …     MessagePack (rmp-serde) of `Body`: header fields, then the bulk arrays as
//!               byte blobs of little-endian `#[repr(C)]` records
//! ```
//!
//! This module is the serialization boundary: the in-memory types are not `Serialize`;
//! they are converted by hand to and from the records below. Lights are not in the file.

use crate::index::{CandidateIndex, VoxelGrid};
use crate::placement::PlacementCounts;
use crate::point::{CachePoint, ChainRecord, HitRecord, SamplePoint};
use crate::{BakeParams, BakeReport, Cache};
use geometry::Scene;
use geometry::sampling::GatherOffset;
use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const MAGIC: [u8; 8] = *b"RELUMEC\0";
/// The format this build writes and reads. 5: hit records near their cache point read
/// samples in finer cubes (`sample_levels`; each sample keeps its `level`); 4: cache points
/// keep R_k before neighbour clamping (`r_gathered`) and the bake parameters say whether it
/// was on (`neighbour_clamping`); 3: the bake parameters say whether R_k's lower clamp was
/// local (`local_clamps`) and whether coverage had a site on every triangle
/// (`coverage_per_triangle`); 2: hit records keep their specular chains (`ChainRecord`s);
/// version 1 files stopped gather rays at mirrors and glass.
pub const FORMAT_VERSION: u32 = 5;
const PREFIX: usize = 20;

#[derive(Serialize, Deserialize)]
struct ParamsRecord {
    gather_rays: u32,
    /// 0 = e0 = i/N (paper), 1 = (i + ½)/N.
    gather_offset: u8,
    rotate_pattern: bool,
    a_pre: f32,
    a_render: f32,
    seed_points: u32,
    seeds: Vec<[f32; 3]>,
    seed_rays: u32,
    r_min_fraction: f32,
    r_max_fraction: f32,
    local_clamps: bool,
    sample_spacing_fraction: f32,
    sample_levels: u8,
    coverage_samples: u32,
    coverage_per_triangle: bool,
    fill_holes: bool,
    neighbour_clamping: bool,
}

#[derive(Serialize, Deserialize)]
struct ReportRecord {
    candidates: u64,
    gathers: u64,
    discarded_gathers: u64,
    clamped_min: u64,
    clamped_max: u64,
    seed_points: u64,
    holes_before_fill: f32,
    holes_fraction: f32,
    bake_seconds: f64,
}

#[derive(Serialize, Deserialize)]
struct Body<'a> {
    fingerprint: u64,
    n_triangles: u64,
    extent: f32,
    params: ParamsRecord,
    report: ReportRecord,
    grid: VoxelGrid,
    n_points: u64,
    n_hits: u64,
    n_samples: u64,
    n_surface_voxels: u64,
    n_index_entries: u64,
    n_chains: u64,
    /// Points `0..n_clamped_points` have R_k clamped to one another's.
    n_clamped_points: u64,
    #[serde(with = "serde_bytes", borrow)]
    points: std::borrow::Cow<'a, [u8]>,
    #[serde(with = "serde_bytes", borrow)]
    hits: std::borrow::Cow<'a, [u8]>,
    #[serde(with = "serde_bytes", borrow)]
    samples: std::borrow::Cow<'a, [u8]>,
    #[serde(with = "serde_bytes", borrow)]
    surface_voxels: std::borrow::Cow<'a, [u8]>,
    #[serde(with = "serde_bytes", borrow)]
    index_offsets: std::borrow::Cow<'a, [u8]>,
    #[serde(with = "serde_bytes", borrow)]
    index_entries: std::borrow::Cow<'a, [u8]>,
    #[serde(with = "serde_bytes", borrow)]
    chains: std::borrow::Cow<'a, [u8]>,
}

/// A cache file that cannot be used, with its path.
#[derive(Debug, thiserror::Error)]
#[error("{}: {kind}", path.display())]
pub struct FileError {
    pub path: PathBuf,
    pub kind: FileErrorKind,
}

#[derive(Debug, thiserror::Error)]
pub enum FileErrorKind {
    #[error("cannot read or write the file: {0}")]
    Io(#[from] std::io::Error),
    #[error("not a relume cache file (wrong magic bytes)")]
    NotACache,
    #[error("cache format version {found}, but this relume reads version {FORMAT_VERSION}; bake the cache again")]
    Version { found: u32 },
    #[error("the file is truncated ({len} bytes)")]
    Truncated { len: usize },
    #[error("the file is corrupt: its checksum does not match its contents")]
    Checksum,
    #[error("the file is corrupt: {0}")]
    Corrupt(String),
    #[error(
        "this cache was baked for another scene (cache fingerprint {cache:016x}, scene fingerprint {scene:016x}); bake it again for this scene"
    )]
    SceneMismatch { cache: u64, scene: u64 },
    #[error(
        "object \"{object}\" is not at the pose the scene's file gives it: a cache file is for the scene at rest (its fingerprint does not hold poses), so a moved scene's cache is neither saved nor loaded"
    )]
    MovedScene { object: String },
}

/// A cache file is for the scene at its file's poses: the first object moved away from them.
fn moved_object(scene: &Scene) -> Option<String> {
    scene.objects().iter().find(|o| o.pose != o.rest).map(|o| o.name.clone())
}

/// What `relume info` shows: the header of a cache file, read without a scene.
#[derive(Clone, Debug)]
pub struct CacheInfo {
    pub version: u32,
    pub fingerprint: u64,
    pub n_triangles: u64,
    pub params: BakeParams,
    pub report: BakeReport,
    pub n_points: u64,
    pub n_hits: u64,
    pub n_samples: u64,
    pub n_index_entries: u64,
    pub file_bytes: u64,
    /// Bytes of each blob: points, hits, samples, index.
    pub blob_bytes: [u64; 4],
}

fn params_record(p: &BakeParams) -> ParamsRecord {
    ParamsRecord {
        gather_rays: p.gather_rays,
        gather_offset: match p.gather_offset {
            GatherOffset::Paper => 0,
            GatherOffset::Midpoint => 1,
        },
        rotate_pattern: p.rotate_pattern,
        a_pre: p.a_pre,
        a_render: p.a_render,
        seed_points: p.seed_points,
        seeds: p.seeds.iter().map(|s| s.to_array()).collect(),
        seed_rays: p.seed_rays,
        r_min_fraction: p.r_min_fraction,
        r_max_fraction: p.r_max_fraction,
        local_clamps: p.local_clamps,
        sample_spacing_fraction: p.sample_spacing_fraction,
        sample_levels: p.sample_levels,
        coverage_samples: p.coverage_samples,
        coverage_per_triangle: p.coverage_per_triangle,
        fill_holes: p.fill_holes,
        neighbour_clamping: p.neighbour_clamping,
    }
}

fn params_from(r: &ParamsRecord) -> Result<BakeParams, FileErrorKind> {
    let gather_offset = match r.gather_offset {
        0 => GatherOffset::Paper,
        1 => GatherOffset::Midpoint,
        other => return Err(FileErrorKind::Corrupt(format!("unknown gather offset {other}"))),
    };
    let p = BakeParams {
        gather_rays: r.gather_rays,
        gather_offset,
        rotate_pattern: r.rotate_pattern,
        a_pre: r.a_pre,
        a_render: r.a_render,
        seed_points: r.seed_points,
        seeds: r.seeds.iter().map(|&s| Vec3::from(s)).collect(),
        seed_rays: r.seed_rays,
        r_min_fraction: r.r_min_fraction,
        r_max_fraction: r.r_max_fraction,
        local_clamps: r.local_clamps,
        sample_spacing_fraction: r.sample_spacing_fraction,
        sample_levels: r.sample_levels,
        coverage_samples: r.coverage_samples,
        coverage_per_triangle: r.coverage_per_triangle,
        fill_holes: r.fill_holes,
        neighbour_clamping: r.neighbour_clamping,
    };
    if !p.in_range() {
        return Err(FileErrorKind::Corrupt("bake parameters are out of range".into()));
    }
    Ok(p)
}

fn report_record(r: &BakeReport) -> ReportRecord {
    ReportRecord {
        candidates: r.placement.candidates,
        gathers: r.placement.gathers,
        discarded_gathers: r.placement.discarded_gathers,
        clamped_min: r.placement.clamped_min,
        clamped_max: r.placement.clamped_max,
        seed_points: r.seed_points as u64,
        holes_before_fill: r.holes_before_fill,
        holes_fraction: r.holes_fraction,
        bake_seconds: r.bake_seconds,
    }
}

fn report_from(r: &ReportRecord) -> BakeReport {
    BakeReport {
        placement: PlacementCounts {
            candidates: r.candidates,
            gathers: r.gathers,
            discarded_gathers: r.discarded_gathers,
            clamped_min: r.clamped_min,
            clamped_max: r.clamped_max,
        },
        seed_points: r.seed_points as usize,
        holes_before_fill: r.holes_before_fill,
        holes_fraction: r.holes_fraction,
        bake_seconds: r.bake_seconds,
    }
}

/// The cache as file bytes.
pub fn to_bytes(cache: &Cache, n_triangles: usize) -> Vec<u8> {
    let index = cache.index();
    let body = Body {
        fingerprint: cache.fingerprint,
        n_triangles: n_triangles as u64,
        extent: cache.extent,
        params: params_record(&cache.params),
        report: report_record(&cache.report),
        grid: *index.grid(),
        n_points: cache.n_points() as u64,
        n_hits: cache.hits().len() as u64,
        n_samples: cache.samples().len() as u64,
        n_surface_voxels: index.surface().len() as u64,
        n_index_entries: index.entries().len() as u64,
        n_chains: cache.chains().len() as u64,
        n_clamped_points: cache.clamped_points() as u64,
        points: bytemuck::cast_slice(cache.points()).into(),
        hits: bytemuck::cast_slice(cache.hits()).into(),
        samples: bytemuck::cast_slice(cache.samples()).into(),
        surface_voxels: bytemuck::cast_slice(index.surface()).into(),
        index_offsets: bytemuck::cast_slice(index.offsets()).into(),
        index_entries: bytemuck::cast_slice(index.entries()).into(),
        chains: bytemuck::cast_slice(cache.chains()).into(),
    };
    let encoded = rmp_serde::to_vec_named(&body).expect("serialising to memory cannot fail");
    let mut bytes = Vec::with_capacity(PREFIX + encoded.len());
    bytes.extend_from_slice(&MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&xxhash_rust::xxh3::xxh3_64(&encoded).to_le_bytes());
    bytes.extend_from_slice(&encoded);
    bytes
}

/// Writes the cache atomically (temp file + rename): an interrupted write never leaves a
/// file that loads.
pub fn save(cache: &Cache, scene: &Scene, path: &Path) -> Result<u64, FileError> {
    if cfg!(target_endian = "big") {
        // The blobs are the in-memory records; the format is little-endian.
        return Err(FileError {
            path: path.to_owned(),
            kind: FileErrorKind::Corrupt("big-endian machines cannot write this format".into()),
        });
    }
    if let Some(object) = moved_object(scene) {
        return Err(FileError { path: path.to_owned(), kind: FileErrorKind::MovedScene { object } });
    }
    let bytes = to_bytes(cache, scene.n_triangles());
    geometry::fs::write_atomic(path, &bytes).map_err(|e| FileError { path: path.to_owned(), kind: e.into() })?;
    Ok(bytes.len() as u64)
}

fn decode_body(bytes: &[u8]) -> Result<Body<'_>, FileErrorKind> {
    if bytes.len() < 8 || bytes[..8] != MAGIC {
        return Err(if MAGIC.starts_with(bytes) && !bytes.is_empty() {
            FileErrorKind::Truncated { len: bytes.len() }
        } else {
            FileErrorKind::NotACache
        });
    }
    if bytes.len() < PREFIX {
        return Err(FileErrorKind::Truncated { len: bytes.len() });
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != FORMAT_VERSION {
        return Err(FileErrorKind::Version { found: version });
    }
    let checksum = u64::from_le_bytes(bytes[12..20].try_into().unwrap());
    let encoded = &bytes[PREFIX..];
    if xxhash_rust::xxh3::xxh3_64(encoded) != checksum {
        return Err(FileErrorKind::Checksum);
    }
    rmp_serde::from_slice(encoded).map_err(|e| FileErrorKind::Corrupt(format!("cannot decode: {e}")))
}

/// Casts a blob to records after checking its length against the stated count.
fn records<T: bytemuck::Pod>(blob: &[u8], count: u64, what: &str) -> Result<Vec<T>, FileErrorKind> {
    let size = std::mem::size_of::<T>() as u64;
    if count.checked_mul(size) != Some(blob.len() as u64) {
        return Err(FileErrorKind::Corrupt(format!(
            "{what}: {} bytes for {count} records of {size} bytes",
            blob.len()
        )));
    }
    Ok(bytemuck::pod_collect_to_vec(blob))
}

fn cache_from_bytes(bytes: &[u8], scene: &Scene) -> Result<Cache, FileErrorKind> {
    if let Some(object) = moved_object(scene) {
        return Err(FileErrorKind::MovedScene { object });
    }
    let body = decode_body(bytes)?;
    let fingerprint = scene.fingerprint();
    if body.fingerprint != fingerprint || body.n_triangles != scene.n_triangles() as u64 {
        return Err(FileErrorKind::SceneMismatch { cache: body.fingerprint, scene: fingerprint });
    }
    let params = params_from(&body.params)?;
    let n = params.gather_rays as u64;
    let points: Vec<CachePoint> = records(&body.points, body.n_points, "cache points")?;
    let hits: Vec<HitRecord> = records(&body.hits, body.n_hits, "hit records")?;
    let samples: Vec<SamplePoint> = records(&body.samples, body.n_samples, "sample points")?;
    let surface: Vec<u32> = records(&body.surface_voxels, body.n_surface_voxels, "surface voxels")?;
    let offsets: Vec<u32> = records(&body.index_offsets, body.n_surface_voxels + 1, "index offsets")?;
    let entries: Vec<u32> = records(&body.index_entries, body.n_index_entries, "index entries")?;
    let chains: Vec<ChainRecord> = records(&body.chains, body.n_chains, "specular chains")?;
    if body.n_hits != body.n_points * n {
        return Err(FileErrorKind::Corrupt(format!(
            "{} hit records for {} points of {n} rays",
            body.n_hits, body.n_points
        )));
    }
    let n_triangles = scene.n_triangles() as u32;
    let finite = |v: [f32; 3]| v.iter().all(|x| x.is_finite());
    if let Some(k) = points.iter().position(|p| {
        !(finite(p.position)
            && finite(p.normal)
            && p.r0.is_finite()
            && p.r0 > 0.0
            && p.r_gathered.is_finite()
            && p.r_gathered >= p.r0
            && p.triangle < n_triangles)
    }) {
        return Err(FileErrorKind::Corrupt(format!("cache point {k} is invalid")));
    }
    if let Some(s) = samples.iter().position(|s| !(finite(s.position) && finite(s.normal))) {
        return Err(FileErrorKind::Corrupt(format!("sample point {s} is not finite")));
    }
    if let Some(s) = samples.iter().position(|s| s.level > params.sample_levels as u32) {
        return Err(FileErrorKind::Corrupt(format!(
            "sample point {s} is at level {}, but the bake had {} finer levels",
            samples[s].level, params.sample_levels
        )));
    }
    let n_samples = samples.len() as u32;
    let bad_hit = |h: &HitRecord| {
        if h.is_miss() { h.sample != HitRecord::MISS } else { h.triangle >= n_triangles || h.sample >= n_samples }
    };
    if let Some(i) = hits.par_iter().position_first(bad_hit) {
        return Err(FileErrorKind::Corrupt(format!(
            "hit record {i} refers to a triangle or sample that does not exist"
        )));
    }
    // Chains: strictly ascending hit indices of hits that are not misses, finite
    // non-negative throughputs, a side flag.
    let bad_chain = |(i, c): (usize, &ChainRecord)| {
        !((c.hit as usize) < hits.len()
            && !hits[c.hit as usize].is_miss()
            && (i == 0 || chains[i - 1].hit < c.hit)
            && c.throughput.iter().all(|t| t.is_finite() && *t >= 0.0)
            && c.front <= 1)
    };
    if let Some(i) = chains.iter().enumerate().position(bad_chain) {
        return Err(FileErrorKind::Corrupt(format!("specular chain record {i} is invalid")));
    }
    if !(body.extent.is_finite() && body.extent > 0.0) {
        return Err(FileErrorKind::Corrupt("scene extent is not finite".into()));
    }
    if body.n_clamped_points > body.n_points {
        return Err(FileErrorKind::Corrupt(format!(
            "{} clamped cache points of {}",
            body.n_clamped_points, body.n_points
        )));
    }
    let index = CandidateIndex::from_parts(body.grid, surface, offsets, entries, points.len())
        .map_err(|e| FileErrorKind::Corrupt(e.0))?;
    let mut cache = Cache::from_parts(
        params,
        body.fingerprint,
        body.extent,
        points,
        hits,
        chains,
        samples,
        index,
        report_from(&body.report),
    );
    cache.set_clamped_points(body.n_clamped_points as usize);
    Ok(cache)
}

/// Loads a cache for `scene`, checking everything: magic, version, checksum, that it was
/// baked for this scene, and every record's ranges. Never panics on bad input.
pub fn load(path: &Path, scene: &Scene) -> Result<Cache, FileError> {
    let error = |kind| FileError { path: path.to_owned(), kind };
    let file = std::fs::File::open(path).map_err(|e| error(e.into()))?;
    let len = file.metadata().map_err(|e| error(e.into()))?.len();
    if len == 0 {
        return Err(error(FileErrorKind::Truncated { len: 0 }));
    }
    // Mapped rather than read: the records are copied out of the mapping once, saving a
    // copy of the whole file, the largest part of the load time (docs/CHOICES.md).
    // SAFETY: the mapping is read-only, lives only during this call, and its bytes are read
    // only through checked, copying decoders; records are validated after the copy. A file
    // *truncated* by another process while mapped would fault (SIGBUS); relume itself never
    // rewrites a cache in place (it writes a temporary file and renames it).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| error(e.into()))?;
    cache_from_bytes(&map, scene).map_err(error)
}

/// [`load`] from memory; `name` is used in errors.
pub fn load_bytes(bytes: &[u8], name: &str, scene: &Scene) -> Result<Cache, FileError> {
    cache_from_bytes(bytes, scene).map_err(|kind| FileError { path: PathBuf::from(name), kind })
}

/// The header of a cache file, checked (magic, version, checksum) but without a scene.
pub fn info(path: &Path) -> Result<CacheInfo, FileError> {
    let error = |kind| FileError { path: path.to_owned(), kind };
    let bytes = std::fs::read(path).map_err(|e| error(e.into()))?;
    let body = decode_body(&bytes).map_err(error)?;
    let params = params_from(&body.params).map_err(error)?;
    Ok(CacheInfo {
        version: FORMAT_VERSION,
        fingerprint: body.fingerprint,
        n_triangles: body.n_triangles,
        params,
        report: report_from(&body.report),
        n_points: body.n_points,
        n_hits: body.n_hits,
        n_samples: body.n_samples,
        n_index_entries: body.n_index_entries,
        file_bytes: bytes.len() as u64,
        blob_bytes: [
            body.points.len() as u64,
            body.hits.len() as u64,
            body.samples.len() as u64,
            (body.surface_voxels.len() + body.index_offsets.len() + body.index_entries.len()) as u64,
        ],
    })
}
