//! `cargo xtask stages [--size N]`: where the structured error of a rested frame comes from.
//!
//! The frame's indirect light passes three approximations on its way from the photon map:
//! the radiance at a gather ray's hit is read from the nearest irradiance *sample point*
//! (Christensen's precomputation), not estimated at the hit; the cache point's irradiance
//! is *interpolated* (Ward) at the pixel instead of gathered there; and the photon map's
//! *density estimate* stands for the true radiance. Each variant below replaces one more
//! stage by its exact version, everything else equal (the same bake, photon map and view).
//!
//! Only the indirect light is compared: every row's image is a direct-light reference
//! (path traced, two segments, [`DIRECT_SPP`] samples per pixel: its block noise is far
//! below the effects measured) plus the variant's indirect light, against the full
//! path-traced reference — so a block's bias is (indirect − the reference's indirect) / the
//! reference, in the frame's own units, and no row carries direct-light noise. The rows:
//!
//! 1. the frame's indirect light (16 jittered sub-frames at rest);
//! 2. the frame's cache and photon map interpolated at the pixel centres — the difference
//!    to 1 is the sub-frames' averaging;
//! 3. the same with each cache point's irradiance from density estimates at its hits
//!    themselves — the difference to 2 is the sample points';
//! 4. final gathering at every pixel (the cache's N rays, density estimates at the hits) —
//!    the difference to 3 is interpolation's; what is left against the reference is the
//!    photon map's (and the one-bounce gather's noise, which blocks average out);
//! 5. rows 2 and 4 again with 8× the photons of the frame's map (which is the rested
//!    frame's: `RenderSettings::rest_photon_factor` × the moving frames' photons): the
//!    photon map's share;
//! 6. the frame without neighbour clamping (`BakeParams::neighbour_clamping`), and from a
//!    denser cache (Ward's thresholds a_pre and a_render × 2/3): how much of
//!    interpolation's share the cache's density decides, and where;
//! 7. the frame without the irradiance gradients (Ward's weighted mean of the points'
//!    irradiance), and without gradients or neighbour clamping — the interpolation as it was
//!    before the indirect-accuracy work: the "before" of the maps.
//!
//! Direct light is what the frame calls direct: the lights' light at the first diffuse
//! surface the camera sees, through mirrors and glass (paths with one diffuse vertex,
//! [`PathSettings::max_diffuse_vertices`]); light reaching a diffuse surface through them
//! (caustics) is indirect, and the rows that read the photon map add its caustic map.
//!
//! Writes `docs/STAGES.md` and the false-colour block-bias maps `docs/report/stages-*.png`.

use crate::report::final_gather_image_with;
use anyhow::{Context, Result};
use cache::relight::HitLookup;
use cache::{BakeParams, Cache, Lighting};
use geometry::Bvh;
use glam::Vec3;
use render::pathtracer::{PathSettings, Progressive};
use render::{Image, Renderer};
use std::fmt::Write as _;
use std::time::Instant;
use tests::regress::{self, BIAS_BLOCK};

/// Full scale of the block-bias maps: ±10% is full red / full blue.
const MAP_SCALE: f64 = 0.10;

/// Samples per pixel of the direct-light reference.
const DIRECT_SPP: u32 = 256;

/// The image `direct + indirect`, pixel by pixel.
fn with_direct(direct: &Image, indirect: &[Vec3]) -> Image {
    Image { pixels: direct.pixels.iter().zip(indirect).map(|(d, i)| *d + *i).collect(), ..direct.clone() }
}

/// The frame of `scene` at `size`² (its first view, lights, bake `params`), refined to 16
/// sub-frames, and how long it took, s.
/// `gradients` off interpolates Ward's weighted mean of the points' irradiance.
fn rested_frame(scene: &geometry::Scene, params: &BakeParams, gradients: bool, size: u32) -> Result<(Renderer, f64)> {
    let bvh = Bvh::build(scene);
    let baked = Cache::bake(scene, &bvh, params, &|_, _, _| {})?;
    let settings = crate::report::settings_with_gradients(size, gradients);
    let mut renderer = Renderer::new(scene.clone(), bvh, baked, settings)?;
    let t = Instant::now();
    renderer.render(&scene.cameras[0], scene.lights())?;
    renderer.refine_to(16);
    Ok((renderer, t.elapsed().as_secs_f64()))
}

pub fn run(size: u32) -> Result<()> {
    let root = crate::workspace_root();
    let dir = root.join("docs/report");
    std::fs::create_dir_all(&dir)?;
    let mut md = format!(
        "# Where the structured error comes from\n\nMade by `cargo xtask stages --size {size}` (2 threads): scenes a and b at rest with the bulb, c with its area light alone, \
         against the 1024-spp path-traced references of `cargo xtask refs --full`. Only indirect light is compared: each \
         row is a path-traced direct-light image ({DIRECT_SPP} spp; the lights' light at the first diffuse surface \
         seen, through mirrors and glass) plus the row's indirect light (caustics included), so no row carries \
         direct-light noise. Each row replaces one more stage of the method by its exact version, all else equal (the \
         module doc of `xtask/src/stages.rs` says how). Block bias: the relative difference of 16×16-pixel mean luminance \
         (blocks touching an emitter left out); the maps show it per block, red too bright, blue too dark, full colour at \
         ±{:.0}%. Scene c has no bulb (see `tests::regress::RegressCase`); its glass sphere is left out of the \
         metrics with the emitters: there the frame lights each pixel's weaker Fresnel branch from the photon map, \
         direct light included, which the path-traced direct image holds too, and rows 2–5 light each pixel's own \
         surface only.\n",
        100.0 * MAP_SCALE
    );
    for name in ["a-rest", "b-rest", "c-rest"] {
        let case = regress::cases().into_iter().find(|c| c.name == name).context("regression case")?;
        let reference = regress::load_reference(&case, size).map_err(anyhow::Error::msg)?;
        let scene = regress::case_scene(&case, case.bulb);
        let bvh = Bvh::build(&scene);
        let direct = {
            let mut estimate = Progressive::new(size, size);
            let direct_only = PathSettings { max_diffuse_vertices: 1, ..Default::default() };
            estimate.refine(&scene, scene.lights(), &bvh, &scene.cameras[0], &direct_only, DIRECT_SPP);
            estimate.image()
        };
        let (renderer, frame_s) = rested_frame(&scene, &BakeParams::paper(), true, size)?;
        // Left out with the emitters: the pixels with glass branches, which the rows light
        // differently (see the header).
        let centre = renderer.gbuffer().context("rendered")?;
        let mut mask = regress::emitter_mask(centre);
        for b in &centre.branches {
            mask[b.pixel as usize] = true;
        }
        // The cache with the frame's holes filled, and the frame's photon map.
        let cache = renderer.cache().clone();
        let map = renderer.photon_map().context("rendered")?;
        let all: Vec<u32> = (0..cache.n_points() as u32).collect();
        let lit_by = |map: &photons::PhotonMap, lookup: HitLookup| {
            let mut lighting = Lighting::new(&cache);
            lighting.lookup = lookup;
            lighting.relight(&cache, &scene, map, &all);
            lighting
        };
        let g = render::GBuffer::build(&scene, &bvh, &scene.cameras[0], size, size, 8);
        let a = cache.params().a_render;
        let interpolated = |lighting: &Lighting, map: &photons::PhotonMap| {
            crate::report::shade_indirect(&g, |_, s| {
                cache.interpolate(lighting, s.position, s.shading_normal, a).map_or(Vec3::ZERO, |e| e.irradiance)
                    + map.caustic_irradiance(s.position, s.geometric_normal)
            })
        };
        let timed = |f: &dyn Fn() -> Vec<Vec3>| {
            let t = Instant::now();
            let indirect = f();
            (with_direct(&direct, &indirect), t.elapsed().as_secs_f64())
        };
        let mut rows: Vec<(String, Image, f64)> = vec![(
            "the frame (16 sub-frames at rest; its photon map lights rows 2–4)".into(),
            with_direct(&direct, &renderer.indirect_image()),
            frame_s,
        )];
        let (image, s) = timed(&|| interpolated(&lit_by(map, HitLookup::Samples), map));
        rows.push(("interpolated at pixel centres".into(), image, s));
        let (image, s) = timed(&|| interpolated(&lit_by(map, HitLookup::Direct), map));
        rows.push(("… and cache points lit by density estimates at their hits".into(), image, s));
        let n = cache.params().gather_rays;
        let (image, s) = timed(&|| final_gather_image_with(&g, &scene, &bvh, map, n));
        rows.push(("… and final gathering at every pixel (no interpolation)".into(), image, s));
        // The photon map's share: 8× the photons of the frame's map (itself the rested
        // frame's, `rest_photon_factor` × the moving frames'; the estimate's radius shrinks by
        // √8), estimated with the frame's map's kernel.
        let more = {
            let mut params = renderer.settings().photons.clone();
            params.emitted = renderer.photons_emitted() * 8;
            params.filter = map.estimate.filter;
            params.caustic_candidates *= 8 * renderer.settings().rest_photon_factor as usize;
            photons::PhotonMap::build(&scene, scene.lights(), &bvh, &params)?
        };
        let (image, s) = timed(&|| interpolated(&lit_by(&more, HitLookup::Samples), &more));
        rows.push(("row 2 with 8× the photons".into(), image, s));
        let (image, s) = timed(&|| final_gather_image_with(&g, &scene, &bvh, &more, n));
        rows.push(("row 4 with 8× the photons".into(), image, s));
        // What neighbour clamping does, and interpolation's share that the cache's density
        // decides.
        let paper = BakeParams::paper();
        let unclamped = BakeParams { neighbour_clamping: false, ..paper.clone() };
        let (plain, s) = rested_frame(&scene, &unclamped, true, size)?;
        rows.push((
            format!("the frame without neighbour clamping ({} cache points)", plain.cache().n_points()),
            with_direct(&direct, &plain.indirect_image()),
            s,
        ));
        let denser = BakeParams { a_pre: paper.a_pre * 2.0 / 3.0, a_render: paper.a_render * 2.0 / 3.0, ..paper };
        let (dense, s) = rested_frame(&scene, &denser, true, size)?;
        rows.push((
            format!(
                "the frame, a_pre {:.2} and a_render {:.2} ({} cache points, the frame's {})",
                denser.a_pre,
                denser.a_render,
                dense.cache().n_points(),
                cache.n_points()
            ),
            with_direct(&direct, &dense.indirect_image()),
            s,
        ));
        // Without the gradients; and without gradients or clamping: the interpolation before.
        let (flat, s) = rested_frame(&scene, &BakeParams::paper(), false, size)?;
        rows.push((
            "the frame without gradients (Ward's weighted mean)".into(),
            with_direct(&direct, &flat.indirect_image()),
            s,
        ));
        let (before, s) = rested_frame(&scene, &unclamped, false, size)?;
        rows.push((
            format!("before: without gradients or neighbour clamping ({} cache points)", before.cache().n_points()),
            with_direct(&direct, &before.indirect_image()),
            s,
        ));

        writeln!(
            md,
            "\n## Scene {}\n\nPhotons emitted: {}k for the frame's map (rows 1–4), {}k for the rows with 8× the photons.\n\n| variant | block bias rms | p99 | mean ratio | rRMSE masked | s |\n| --- | --- | --- | --- | --- | --- |",
            &name[..1],
            renderer.photons_emitted() / 1000,
            renderer.photons_emitted() * 8 / 1000
        )?;
        // The maps drawn, in this order: before, the frame, then the variants.
        const MAPS: [usize; 7] = [9, 0, 3, 5, 6, 7, 8];
        let mut maps = vec![String::new(); MAPS.len()];
        for (k, (label, image, seconds)) in rows.iter().enumerate() {
            let (m, _) = regress::compare(image, &reference, &mask);
            writeln!(
                md,
                "| {label} | {:.2}% | {:.2}% | {:.4} | {:.4} | {seconds:.1} |",
                100.0 * m.block_bias_rms,
                100.0 * m.block_bias_p99,
                m.mean_ratio,
                m.rrmse_masked
            )?;
            println!(
                "{name} {label}: block bias rms {:.2}% p99 {:.2}% mean {:.4} rRMSE {:.4} ({seconds:.1} s)",
                100.0 * m.block_bias_rms,
                100.0 * m.block_bias_p99,
                m.mean_ratio,
                m.rrmse_masked
            );
            if let Some(place) = MAPS.iter().position(|&m| m == k) {
                let file = format!("stages-{}-{k}.png", &name[..1]);
                let (w, h, rgb) = block_bias_map(image, &reference, &mask);
                crate::save_png(&dir.join(&file), w, h, &rgb)?;
                maps[place] = format!("![{label}](report/{file})");
            }
        }
        writeln!(
            md,
            "\nBlock bias per block, left to right: before (no gradients, no neighbour clamping), the frame, final gathering at every pixel, the same with 8× the photons, the frame without neighbour clamping, the denser cache's frame, the frame without gradients:\n\n{}",
            maps.join(" ")
        )?;
    }
    geometry::fs::write_atomic(&root.join("docs/STAGES.md"), md.as_bytes())?;
    println!("wrote docs/STAGES.md");
    Ok(())
}

/// Per [`BIAS_BLOCK`]² block, its relative difference of mean luminance as a diverging
/// colour (red too bright, blue too dark, white exact; grey where left out), 8 pixels a block.
fn block_bias_map(ours: &Image, reference: &Image, mask: &[bool]) -> (u32, u32, Vec<u8>) {
    const SCALE: usize = 8;
    let (bw, bh) = ((ours.width as usize).div_ceil(BIAS_BLOCK), (ours.height as usize).div_ceil(BIAS_BLOCK));
    let biases = regress::block_biases(ours, reference, mask);
    let mut rgb = vec![0u8; bw * SCALE * bh * SCALE * 3];
    for (b, bias) in biases.iter().enumerate() {
        let colour = match bias {
            None => [128, 128, 128],
            Some(bias) => {
                let t = (bias / MAP_SCALE).clamp(-1.0, 1.0);
                let fade = (255.0 * (1.0 - t.abs())) as u8;
                if t >= 0.0 { [255, fade, fade] } else { [fade, fade, 255] }
            }
        };
        let (bx, by) = (b % bw, b / bw);
        for y in by * SCALE..(by + 1) * SCALE {
            for x in bx * SCALE..(bx + 1) * SCALE {
                let i = (y * bw * SCALE + x) * 3;
                rgb[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
    ((bw * SCALE) as u32, (bh * SCALE) as u32, rgb)
}
