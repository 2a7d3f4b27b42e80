//! Fuzzing the two readers of outside data — the baked cache file and `.glb` — with random
//! mutations of valid files: bit flips, truncation, splices, inserted and deleted runs, and
//! "huge counts" (a length or count field set to an extreme value). Every mutated input must
//! give `Ok` or `Err`, never a panic, and the memory live at any moment of the read must stay
//! under [`allocation_bound`] of the input's size.
//!
//! The cache file carries a checksum, so most raw mutations stop there; half the cases
//! therefore recompute it, and the mutation reaches the MessagePack decoder and the record
//! checks behind it. The `.glb` cases mutate the binary container, the JSON chunk (as bytes,
//! and by setting one of its numbers to an extreme value, the container re-packed so the
//! mutation reaches the glTF reader) and the binary chunk.
//!
//! Case `i` of a run with seed `s` is reproducible on its own: its mutation comes from
//! `Rng::for_index(s, i)`. `cargo test` runs [`DEFAULT_CASES`] per reader; `cargo xtask fuzz
//! --cases N` more.

use cache::{BakeParams, Cache};
use geometry::sampling::Rng;
use geometry::{Bvh, Camera, ImportOptions, Material, NonFinitePolicy, Scene, SceneParts};
use glam::{Vec2, Vec3};
use std::panic::{AssertUnwindSafe, catch_unwind};

/// Cases per reader in the test suite.
pub const DEFAULT_CASES: u32 = 1500;

/// The most memory a read of `input_len` bytes may hold at once: a small multiple of the
/// input (the decoded records, the index built from them) plus a constant.
pub fn allocation_bound(input_len: usize) -> usize {
    8 * input_len + (64 << 20)
}

/// How a run went.
#[derive(Debug, Default)]
pub struct FuzzReport {
    pub cases: u32,
    pub accepted: u32,
    pub rejected: u32,
    /// The largest peak of live memory over the cases, bytes, and its case's input size.
    pub peak_bytes: usize,
    pub peak_input_len: usize,
    /// Cases that panicked or broke the allocation bound, described.
    pub failures: Vec<String>,
}

/// Measures the memory live during a call: `reset` starts a measurement, `peak` reads the
/// highest live total since (the fuzz test binary's global allocator provides both).
pub struct Memory {
    pub reset: fn(),
    pub peak: fn() -> usize,
}

/// One mutation, described for the failure message.
fn mutate(bytes: &[u8], rng: &mut Rng) -> (Vec<u8>, String) {
    let mut out = bytes.to_vec();
    let len = out.len().max(1);
    let at = |rng: &mut Rng| (rng.next_u32() as usize) % len;
    let description = match rng.next_u32() % 6 {
        0 => {
            let flips = 1 + rng.next_u32() % 8;
            for _ in 0..flips {
                let i = at(rng);
                if let Some(b) = out.get_mut(i) {
                    *b ^= 1 << (rng.next_u32() % 8);
                }
            }
            format!("{flips} bit flips")
        }
        1 => {
            let keep = at(rng);
            out.truncate(keep);
            format!("truncated to {keep} bytes")
        }
        2 => {
            // A run copied over another place (a splice of the file with itself).
            let (from, to) = (at(rng), at(rng));
            let n = (1 + rng.next_u32() as usize % 64).min(len - from.max(to));
            let run = bytes[from..from + n].to_vec();
            out[to..to + n].copy_from_slice(&run);
            format!("{n} bytes from {from} copied to {to}")
        }
        3 => {
            let i = at(rng);
            let n = 1 + rng.next_u32() as usize % 16;
            let junk: Vec<u8> = (0..n).map(|_| rng.next_u32() as u8).collect();
            out.splice(i..i, junk);
            format!("{n} bytes inserted at {i}")
        }
        4 => {
            let i = at(rng);
            let n = (1 + rng.next_u32() as usize % 64).min(out.len() - i);
            out.drain(i..i + n);
            format!("{n} bytes deleted at {i}")
        }
        _ => {
            // Four bytes set to an extreme little- or big-endian count.
            let i = at(rng).min(out.len().saturating_sub(4));
            let value: u32 = [u32::MAX, u32::MAX / 2, 0x7fff_ffff, 1 << 30, 0][rng.next_u32() as usize % 5];
            let encoded = if rng.next_u32() & 1 == 0 { value.to_le_bytes() } else { value.to_be_bytes() };
            let n = out.len().min(i + 4) - i;
            out[i..i + n].copy_from_slice(&encoded[..n]);
            format!("{value:#x} written at {i}")
        }
    };
    (out, description)
}

/// Runs `read` on `input` catching panics and measuring memory; records the outcome.
fn run_case(
    report: &mut FuzzReport,
    memory: &Memory,
    case: u32,
    what: &str,
    input: &[u8],
    read: impl FnOnce(&[u8]) -> bool,
) {
    (memory.reset)();
    let outcome = catch_unwind(AssertUnwindSafe(|| read(input)));
    let peak = (memory.peak)();
    report.cases += 1;
    if peak > report.peak_bytes {
        (report.peak_bytes, report.peak_input_len) = (peak, input.len());
    }
    match outcome {
        Ok(true) => report.accepted += 1,
        Ok(false) => report.rejected += 1,
        Err(_) => report.failures.push(format!("case {case} ({what}): panicked")),
    }
    if peak > allocation_bound(input.len()) {
        report.failures.push(format!(
            "case {case} ({what}): {peak} bytes live for a {}-byte input (bound {})",
            input.len(),
            allocation_bound(input.len())
        ));
    }
}

/// Scene a and a preview bake of it, as the file the cache cases mutate.
fn cache_fixture() -> (Scene, Vec<u8>) {
    let scene = geometry::builtin_scene("cornell-spheres").expect("built in");
    let bvh = Bvh::build(&scene);
    let cache = Cache::bake(&scene, &bvh, &BakeParams::preview(), &|_, _, _| {}).expect("bakes");
    let bytes = cache::file::to_bytes(&cache, scene.n_triangles());
    (scene, bytes)
}

/// Mutated cache files: `cases` of them from `seed`.
pub fn fuzz_cache_file(cases: u32, seed: u64, memory: &Memory) -> FuzzReport {
    let (scene, valid) = cache_fixture();
    assert!(cache::file::load_bytes(&valid, "valid.relume", &scene).is_ok(), "the unmutated file loads");
    let mut report = FuzzReport::default();
    for case in 0..cases {
        let mut rng = Rng::for_index(seed, case as u64);
        let (mut bytes, mut what) = mutate(&valid, &mut rng);
        // Half the cases get a checksum that matches the mutated body.
        if rng.next_u32() & 1 == 0 && bytes.len() >= 20 {
            let checksum = xxhash_rust::xxh3::xxh3_64(&bytes[20..]);
            bytes[12..20].copy_from_slice(&checksum.to_le_bytes());
            what.push_str(", checksum recomputed");
        }
        run_case(&mut report, memory, case, &what, &bytes, |b| {
            cache::file::load_bytes(b, "fuzz.relume", &scene).is_ok()
        });
    }
    report
}

/// A small scene with what the importer reads: positions, normals, texture coordinates,
/// several materials (one emissive, one mirror), a light and a camera.
fn small_scene() -> Scene {
    let corners: Vec<Vec3> =
        (0..8).map(|i| Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32)).collect();
    let faces: [[u32; 4]; 6] = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let mut parts = SceneParts { name: "fuzz-box".into(), ..Default::default() };
    for (f, quad) in faces.iter().enumerate() {
        let base = parts.positions.len() as u32;
        let p = quad.map(|i| corners[i as usize]);
        let normal = (p[1] - p[0]).cross(p[2] - p[0]).normalize();
        for (k, v) in p.iter().enumerate() {
            parts.positions.push(*v);
            parts.normals.push(normal);
            parts.uvs.push(Vec2::new((k & 1) as f32, (k >> 1) as f32));
        }
        parts.triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
        parts.material_ids.extend([f as u32 % 3; 2]);
    }
    let mut emitter = Material::diffuse("panel", Vec3::splat(0.5));
    emitter.emission = Vec3::splat(4.0);
    let mut mirror = Material::diffuse("mirror", Vec3::splat(0.9));
    mirror.specular = geometry::Specular::Mirror;
    parts.materials = vec![Material::diffuse("white", Vec3::splat(0.7)), emitter, mirror];
    parts.lights.push(render::shots::bulb(Vec3::splat(0.5)));
    parts.cameras.push(
        Camera::look_at("camera", Vec3::new(0.5, 0.5, 3.0), Vec3::splat(0.5), Vec3::Y, 0.7).expect("valid camera"),
    );
    Scene::from_parts(parts, NonFinitePolicy::Reject).expect("valid scene").0
}

/// The chunks of a `.glb`: (JSON, BIN) — `None` if the container is not one.
fn glb_chunks(glb: &[u8]) -> Option<(Vec<u8>, Vec<u8>)> {
    let u32_at = |i: usize| glb.get(i..i + 4).map(|b| u32::from_le_bytes(b.try_into().unwrap()) as usize);
    let json_len = u32_at(12)?;
    let json = glb.get(20..20 + json_len)?.to_vec();
    let bin_start = 20 + json_len;
    let bin_len = u32_at(bin_start)?;
    let bin = glb.get(bin_start + 8..bin_start + 8 + bin_len)?.to_vec();
    Some((json, bin))
}

/// A `.glb` container around `json` and `bin`, each padded to four bytes as the format wants.
pub fn glb_pack(mut json: Vec<u8>, mut bin: Vec<u8>) -> Vec<u8> {
    json.resize(json.len().next_multiple_of(4), b' ');
    bin.resize(bin.len().next_multiple_of(4), 0);
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(json);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(bin);
    out
}

/// One number of the JSON text (a run of digits) replaced by an extreme value.
fn extreme_number(json: &[u8], rng: &mut Rng) -> (Vec<u8>, String) {
    let runs: Vec<(usize, usize)> = {
        let mut runs = Vec::new();
        let mut i = 0;
        while i < json.len() {
            if json[i].is_ascii_digit() {
                let start = i;
                while i < json.len() && json[i].is_ascii_digit() {
                    i += 1;
                }
                runs.push((start, i));
            } else {
                i += 1;
            }
        }
        runs
    };
    if runs.is_empty() {
        return (json.to_vec(), "no number to change".into());
    }
    let (start, end) = runs[rng.next_u32() as usize % runs.len()];
    let value = ["4294967295", "2147483647", "1073741824", "18446744073709551615", "0", "1e38", "-1"]
        [rng.next_u32() as usize % 7];
    let mut out = json[..start].to_vec();
    out.extend(value.as_bytes());
    out.extend(&json[end..]);
    (out, format!("JSON number at {start} set to {value}"))
}

/// Mutated `.glb` files: `cases` of them from `seed`, of the small scene and of scene a's.
pub fn fuzz_glb(cases: u32, seed: u64, memory: &Memory, scene_a_glb: &[u8]) -> FuzzReport {
    let small = geometry::gltf_export::export_glb(&small_scene());
    let options = ImportOptions::default();
    for valid in [&small[..], scene_a_glb] {
        assert!(geometry::import_gltf_slice(valid, "valid.glb", options).is_ok(), "the unmutated file imports");
    }
    let (json, bin) = glb_chunks(&small).expect("a glb");
    let mut report = FuzzReport::default();
    for case in 0..cases {
        let mut rng = Rng::for_index(seed, case as u64);
        // One case in 16 mutates scene a's file (larger: its readers' loops run longer).
        let base = if rng.next_u32() & 15 == 0 { scene_a_glb } else { &small[..] };
        let (bytes, what) = match rng.next_u32() % 4 {
            0 | 1 => mutate(base, &mut rng),
            2 => {
                let (json, what) =
                    if rng.next_u32() & 1 == 0 { extreme_number(&json, &mut rng) } else { mutate(&json, &mut rng) };
                (glb_pack(json, bin.clone()), format!("JSON chunk: {what}"))
            }
            _ => {
                let (bin, what) = mutate(&bin, &mut rng);
                (glb_pack(json.clone(), bin), format!("BIN chunk: {what}"))
            }
        };
        run_case(&mut report, memory, case, &what, &bytes, |b| {
            geometry::import_gltf_slice(b, "fuzz.glb", options).is_ok()
        });
    }
    report
}
