//! Shadows of area lights as a ratio (Heitz, Hill, McGuire 2018, *Combining analytic direct
//! illumination and stochastic shadows*): the exact unshadowed irradiance
//! ([`crate::area`]) times the visibility ratio ⟨S⟩/⟨U⟩, where S and U are the shadowed
//! and unshadowed one-sample estimates from the same light samples, both summed over the
//! pixel's samples and filtered with the same edge-aware weights (guided by the G-buffer:
//! plane distance, normal, material). Noise in the estimates cancels in the ratio where
//! nothing is shadowed, so lit regions are exact; in penumbrae the filter averages
//! neighbours on the same surface. As samples accumulate the filter narrows
//! ([`filter_radius`]) down to the pixel itself, so the frame converges to the per-pixel
//! ratio estimate, which is consistent: ΣS/ΣU → E_shadowed / E_unshadowed.
//!
//! Samples are low-discrepancy across passes: sample j of pixel i is the Halton point j in
//! bases 2, 3, 5, rotated by a per-pixel offset (Cranley–Patterson), so a pixel's samples
//! stratify the light over the frames of a rest.

use crate::area::AreaLights;
use crate::gbuffer::{GBuffer, Surface};
use geometry::sampling::{Rng, radical_inverse};
use geometry::{Bvh, Scene};
use glam::Vec3;
use rayon::prelude::*;
use std::sync::atomic::AtomicBool;

/// Per pixel, the sums of the shadowed and unshadowed one-sample estimates, W/m², and how
/// many samples they hold.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ShadowSums {
    pub shadowed: Vec3,
    pub unshadowed: Vec3,
    pub count: u32,
}

impl std::ops::AddAssign for ShadowSums {
    fn add_assign(&mut self, other: ShadowSums) {
        self.shadowed += other.shadowed;
        self.unshadowed += other.unshadowed;
        self.count += other.count;
    }
}

/// Whether `pixel` of a `width`-wide image takes a sample in a pass that samples one pixel
/// of each `block`×`block` block (which one is hashed from the block, so the pattern has no
/// grid structure).
pub fn samples_in_block_pass(pixel: usize, width: usize, block: usize) -> bool {
    if block <= 1 {
        return true;
    }
    let (x, y) = (pixel % width, pixel / width);
    let chosen = Rng::for_index(ROTATION_STREAM ^ 0xb10c, block_index(pixel, width, block)).next_u32() as usize
        % (block * block);
    (y % block) * block + x % block == chosen
}

/// The row-major index of the `block`×`block` block holding `pixel`.
fn block_index(pixel: usize, width: usize, block: usize) -> u64 {
    let (x, y, block) = (pixel % width, pixel / width, block.max(1));
    (y / block) as u64 * width.div_ceil(block) as u64 + (x / block) as u64
}

/// Whether `pixel` takes a sample in a camera move's pass: the pixel [`samples_in_block_pass`]
/// chooses in its block, if its carried history holds fewer than half of `history` samples
/// (always without history), and otherwise only every [`REFRESH_FRAMES`]-th frame (staggered
/// by block), so the samples carried frame after frame are replaced as the cap ages them out
/// while most of a moving camera's shadow rays go where the history is thin (disocclusions,
/// the image's edges). `frame`: the frame's number.
pub fn samples_in_moving_pass(
    pixel: usize,
    width: usize,
    block: usize,
    carried: u32,
    history: u32,
    frame: u64,
) -> bool {
    samples_in_block_pass(pixel, width, block)
        && (2 * carried < history.max(1) || (block_index(pixel, width, block) + frame).is_multiple_of(REFRESH_FRAMES))
}

/// See [`samples_in_moving_pass`].
pub const REFRESH_FRAMES: u64 = 4;

/// [`samples_in_moving_pass`] for every pixel of an image, with the block pattern worked out
/// once: a camera move asks it of every pixel, and the pattern's hash and divisions would
/// cost it several milliseconds a frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MovingPattern {
    /// Per pixel, its block's index if it is its block's chosen pixel, else `u32::MAX`.
    chosen: Vec<u32>,
    width: usize,
    block: usize,
}

impl MovingPattern {
    pub fn new(width: usize, height: usize, block: usize) -> MovingPattern {
        let chosen = (0..width * height)
            .into_par_iter()
            .map(
                |p| if samples_in_block_pass(p, width, block) { block_index(p, width, block) as u32 } else { u32::MAX },
            )
            .collect();
        MovingPattern { chosen, width, block }
    }

    /// Whether it was made for this image and block.
    pub fn fits(&self, width: usize, height: usize, block: usize) -> bool {
        self.chosen.len() == width * height && self.width == width && self.block == block
    }

    /// [`samples_in_moving_pass`]`(pixel, width, block, carried, history, frame)`.
    #[inline]
    pub fn sampled(&self, pixel: usize, carried: u32, history: u32, frame: u64) -> bool {
        let block = self.chosen[pixel];
        block != u32::MAX && (2 * carried < history.max(1) || (block as u64 + frame).is_multiple_of(REFRESH_FRAMES))
    }
}

/// Stream of the per-pixel sample rotations.
const ROTATION_STREAM: u64 = 0x5ad0_7e57;

/// The per-pixel rotation of `pixel`'s light samples (Cranley–Patterson).
fn sample_rotation(pixel: u64) -> [f32; 3] {
    let mut rng = Rng::for_index(ROTATION_STREAM, pixel);
    [rng.next_f32(), rng.next_f32(), rng.next_f32()]
}

/// The light-sample coordinates of sample `j` of the pixel with `rotation`: Halton (2, 3, 5)
/// point j rotated.
fn sample_point(rotation: [f32; 3], j: u64) -> [f32; 3] {
    let halton = [radical_inverse(2, j), radical_inverse(3, j), radical_inverse(5, j)];
    std::array::from_fn(|d| {
        let u = halton[d] as f32 + rotation[d];
        let u = if u >= 1.0 { u - 1.0 } else { u };
        u.min(1.0 - f32::EPSILON)
    })
}

/// Shadow samples `first .. first + count` of pixel `pixel` whose surface is `s`, with the
/// per-group unshadowed irradiance `by_group` (W/m², the sampling weights): the sums of the
/// unshadowed estimates and of those whose shadow ray reaches the light.
#[allow(clippy::too_many_arguments)]
pub fn shadow_samples(
    lights: &AreaLights,
    bvh: &Bvh,
    s: &Surface,
    by_group: &[Vec3],
    weights: &mut Vec<f32>,
    pixel: u64,
    first: u64,
    count: u32,
) -> ShadowSums {
    weights.clear();
    weights.extend(by_group.iter().map(|e| e.element_sum()));
    let (p, ng, ns) = (s.position, s.geometric_normal, s.shading_normal);
    let mut sums = ShadowSums { count, ..Default::default() };
    let rotation = if count > 0 { sample_rotation(pixel) } else { [0.0; 3] };
    for j in first..first + count as u64 {
        let Some(sample) = lights.sample(p, ns, weights, sample_point(rotation, j)) else { break };
        sums.unshadowed += sample.irradiance;
        if sample.irradiance == Vec3::ZERO || ng.dot(sample.position - p) <= 0.0 {
            continue;
        }
        if bvh.spawn_ray_to(p, ng, sample.position).is_some_and(|ray| !bvh.occluded(&ray)) {
            sums.shadowed += sample.irradiance;
        }
    }
    sums
}

/// What the filter compares: per pixel, the surface's plane, normal, material and the size
/// of a pixel there.
#[derive(Clone, Copy, Debug)]
pub struct Guide {
    pub(crate) position: Vec3,
    pub(crate) normal: Vec3,
    pub(crate) material: u32,
    /// 1 / the width of a pixel at the surface, 1/m (the plane-distance tolerance scales with
    /// the width); negative for pixels without a surface.
    pub(crate) inv_footprint: f32,
}

impl Guide {
    const NONE: Guide = Guide { position: Vec3::ZERO, normal: Vec3::ZERO, material: u32::MAX, inv_footprint: -1.0 };

    /// Whether the pixel sees a surface (its `position` and `normal` are the surface's
    /// point and shading normal, as the G-buffer holds them).
    #[inline]
    pub(crate) fn has_surface(&self) -> bool {
        self.inv_footprint >= 0.0
    }
}

/// The filter guide of a G-buffer.
pub fn guides(scene: &Scene, gbuffer: &GBuffer) -> Vec<Guide> {
    let camera = &gbuffer.camera;
    let pixel_angle = 2.0 * (camera.yfov * 0.5).tan() / gbuffer.height as f32;
    gbuffer
        .pixels
        .par_iter()
        .map(|px| match px.surface {
            Some(s) => Guide {
                position: s.position,
                normal: s.shading_normal,
                material: scene.material_ids()[s.triangle as usize],
                inv_footprint: 1.0 / ((s.position - camera.eye).length() * pixel_angle).max(f32::MIN_POSITIVE),
            },
            None => Guide::NONE,
        })
        .collect()
}

/// The widest filter radius, pixels: a pixel with one sample or none.
pub const MAX_RADIUS: usize = 8;

/// The filter's radius in pixels for a pixel with `samples` samples: [`MAX_RADIUS`] from one
/// sample down (a pixel without a sample of its own takes its neighbours'), shrinking as
/// 1/√n above (the noise of the per-pixel ratio falls as 1/√n too), 0 above 256.
pub fn filter_radius(samples: f32) -> usize {
    let r = MAX_RADIUS as f32 / samples.max(1.0).sqrt();
    if r < 0.5 { 0 } else { r.round() as usize }
}

/// The edge-stopping weight of tap `j` for pixel `i`, `offset` pixels apart (`inv_tolerance`
/// = 1 / (½ + offset)): same material, normals within ~37° (loose enough that curved
/// surfaces such as the dragon keep taps), and `j` on `i`'s tangent plane to within a pixel
/// footprint per pixel of distance.
#[inline(always)]
fn edge_weight(i: &Guide, j: &Guide, inv_tolerance: f32) -> f32 {
    let cos = i.normal.dot(j.normal);
    let plane = i.normal.dot(j.position - i.position) * (i.inv_footprint * inv_tolerance);
    let normal_weight = ((cos - 0.8) * 5.0).max(0.0);
    let plane_weight = (1.0 - plane * plane).max(0.0);
    // A pixel without a surface has material u32::MAX, which no surface's equals.
    let same = (i.material == j.material) as u32 as f32;
    same * normal_weight * plane_weight
}

/// Taps on each side of a pixel in the column pass: radii above it space the taps
/// `radius / COLUMN_TAPS` pixels apart. After the row pass every pixel holds an average of
/// independent samples, so a sparser kernel of the same reach averages as many of them at
/// half the cost. (The row pass keeps every tap: a first pass after a move samples only one
/// pixel per block, and sparse taps could miss all of them.)
const COLUMN_TAPS: usize = 4;

/// The visibility ratio per pixel, ⟨S⟩/⟨U⟩ per colour channel, from the pixels' sums
/// filtered separably (rows, then columns) with Gaussian spatial weights and the
/// edge-stopping weights of the guide; each pixel's radius is [`filter_radius`] of its own
/// sample count, so pixels with many samples (refined, or carried over from the previous
/// view) keep their detail and pixels with few borrow from their neighbours. 1 where nothing
/// was sampled (no light reaches the pixel's hemisphere, so the ratio multiplies zero).
/// `false` when `cancel` was raised.
pub fn visibility_ratio(
    sums: &[ShadowSums],
    guides: &[Guide],
    width: usize,
    out: &mut [Vec3],
    cancel: Option<&AtomicBool>,
) -> bool {
    filter_ratio(sums, guides, width, out, cancel, true)
}

/// [`visibility_ratio`], filtering only where a shadow is within reach (`skip_lit`) or
/// everywhere.
fn filter_ratio(
    sums: &[ShadowSums],
    guides: &[Guide],
    width: usize,
    out: &mut [Vec3],
    cancel: Option<&AtomicBool>,
    skip_lit: bool,
) -> bool {
    // Per radius, (offset in pixels, Gaussian weight with σ = radius / 2, the plane test's
    // 1 / (½ + offset)) for each pass.
    let kernel = |radius: usize, step: usize| -> Vec<(usize, f32, f32)> {
        (1..=radius / step)
            .map(|d| {
                let offset = (d * step) as f32;
                (d * step, (-2.0 * (offset / radius as f32).powi(2)).exp(), 1.0 / (0.5 + offset))
            })
            .collect()
    };
    let row_kernels: Vec<Vec<(usize, f32, f32)>> = (0..=MAX_RADIUS).map(|r| kernel(r, 1)).collect();
    let column_kernels: Vec<Vec<(usize, f32, f32)>> =
        (0..=MAX_RADIUS).map(|r| kernel(r, r.div_ceil(COLUMN_TAPS).max(1))).collect();
    let radius: Vec<u8> = sums.par_iter().map(|s| filter_radius(s.count as f32) as u8).collect();
    if radius.iter().all(|&r| r == 0) {
        out.par_iter_mut().zip(sums).for_each(|(r, s)| *r = ratio(s));
        return true;
    }
    let height = sums.len() / width.max(1);
    // Where no sample within reach saw a shadow the ratio is exactly 1: the filter adds
    // every S and U with the same weights in the same order, so S = U holds bit for bit in
    // the sums (and all-zero sums give 1 as well). The column pass runs only where a shadowed
    // sample lies within the radius in both directions, the row pass where such a pixel can
    // read it; whole tiles with no shadowed sample within reach are not visited at all (most
    // of an image: the passes would only copy its sums).
    let shadowed = SummedArea::new(width, height, |i| !skip_lit || sums[i].shadowed != sums[i].unshadowed);
    let reach = MAX_RADIUS;
    let needed = |i: usize, rows: usize| shadowed.any_within(i % width, i / width, reach, rows);
    let tiles_x = width.div_ceil(crate::TILE);
    let tile_flags = |rows: usize| -> Vec<bool> {
        let tiles_y = height.div_ceil(crate::TILE);
        (0..tiles_x * tiles_y)
            .into_par_iter()
            .map(|t| {
                let (x0, y0) = ((t % tiles_x) * crate::TILE, (t / tiles_x) * crate::TILE);
                let (x1, y1) = ((x0 + crate::TILE).min(width) - 1, (y0 + crate::TILE).min(height) - 1);
                shadowed.any_in(x0.saturating_sub(reach), x1 + reach, y0.saturating_sub(rows), y1 + rows)
            })
            .collect()
    };
    let tile_of = |i: usize| (i / width / crate::TILE) * tiles_x + (i % width) / crate::TILE;
    let (row_tiles, column_tiles) = (tile_flags(2 * reach), tile_flags(reach));
    // The sums after the row pass: `rows` where the pass ran, else the pass's input.
    let mut rows = crate::par_vec(sums.len(), ShadowSums::default());
    let row_pass = crate::fill_tiles_where(
        &mut rows,
        width,
        cancel,
        |t| row_tiles[t],
        |i| {
            let g = &guides[i];
            if !g.has_surface() {
                return ShadowSums::default();
            }
            if !needed(i, 2 * reach) {
                return sums[i];
            }
            let (x, mut sum) = (i % width, sums[i]);
            for &(d, k, inv_tolerance) in &row_kernels[radius[i] as usize] {
                if x >= d {
                    let j = i - d;
                    let w = k * edge_weight(g, &guides[j], inv_tolerance);
                    sum.shadowed += sums[j].shadowed * w;
                    sum.unshadowed += sums[j].unshadowed * w;
                }
                if x + d < width {
                    let j = i + d;
                    let w = k * edge_weight(g, &guides[j], inv_tolerance);
                    sum.shadowed += sums[j].shadowed * w;
                    sum.unshadowed += sums[j].unshadowed * w;
                }
            }
            sum
        },
    );
    if !row_pass {
        return false;
    }
    let rows = &rows;
    let after_rows = |j: usize| {
        if row_tiles[tile_of(j)] {
            rows[j]
        } else if !guides[j].has_surface() {
            ShadowSums::default()
        } else {
            sums[j]
        }
    };
    out.par_iter_mut().for_each(|r| *r = Vec3::ONE);
    crate::fill_tiles_where(
        out,
        width,
        cancel,
        |t| column_tiles[t],
        |i| {
            let g = &guides[i];
            if !g.has_surface() || !needed(i, reach) {
                return Vec3::ONE;
            }
            let (y, mut sum) = (i / width, after_rows(i));
            for &(d, k, inv_tolerance) in &column_kernels[radius[i] as usize] {
                if y >= d {
                    let j = i - d * width;
                    let w = k * edge_weight(g, &guides[j], inv_tolerance);
                    let s = after_rows(j);
                    sum.shadowed += s.shadowed * w;
                    sum.unshadowed += s.unshadowed * w;
                }
                if y + d < height {
                    let j = i + d * width;
                    let w = k * edge_weight(g, &guides[j], inv_tolerance);
                    let s = after_rows(j);
                    sum.shadowed += s.shadowed * w;
                    sum.unshadowed += s.unshadowed * w;
                }
            }
            ratio(&sum)
        },
    )
}

/// A summed-area table of a per-pixel flag: whether any pixel of a rectangle is flagged,
/// in four lookups.
struct SummedArea {
    width: usize,
    height: usize,
    /// (width + 1) × (height + 1) prefix counts, row-major.
    counts: Vec<u32>,
}

impl SummedArea {
    fn new(width: usize, height: usize, flag: impl Fn(usize) -> bool + Sync) -> SummedArea {
        let stride = width + 1;
        // Prefix sums along each row in parallel, then down the columns.
        let mut counts = vec![0u32; stride * (height + 1)];
        counts[stride..].par_chunks_mut(stride).enumerate().for_each(|(y, row)| {
            for x in 0..width {
                row[x + 1] = row[x] + flag(y * width + x) as u32;
            }
        });
        for y in 1..=height {
            let (above, row) = counts.split_at_mut(y * stride);
            let above = &above[(y - 1) * stride..];
            row[..stride].iter_mut().zip(above).for_each(|(c, a)| *c += a);
        }
        SummedArea { width, height, counts }
    }

    /// Whether a flagged pixel lies within `dx` columns and `dy` rows of (x, y).
    fn any_within(&self, x: usize, y: usize, dx: usize, dy: usize) -> bool {
        self.any_in(x.saturating_sub(dx), x + dx, y.saturating_sub(dy), y + dy)
    }

    /// Whether any pixel of columns `x0..=x1`, rows `y0..=y1` (clipped to the image) is
    /// flagged.
    fn any_in(&self, x0: usize, x1: usize, y0: usize, y1: usize) -> bool {
        let (x1, y1) = ((x1 + 1).min(self.width), (y1 + 1).min(self.height));
        let stride = self.width + 1;
        let at = |x: usize, y: usize| self.counts[y * stride + x];
        at(x1, y1) + at(x0, y0) > at(x0, y1) + at(x1, y0)
    }
}

/// ⟨S⟩/⟨U⟩ per colour channel, 1 where nothing was sampled.
fn ratio(s: &ShadowSums) -> Vec3 {
    let ratio = |sh: f32, un: f32| if un > 0.0 { (sh / un).clamp(0.0, 1.0) } else { 1.0 };
    Vec3::new(
        ratio(s.shadowed.x, s.unshadowed.x),
        ratio(s.shadowed.y, s.unshadowed.y),
        ratio(s.shadowed.z, s.unshadowed.z),
    )
}

/// The shadow sums of the previous view carried to the current one: a pixel whose surface
/// point the previous view saw (`matches`, [`crate::carry::matches`]) takes that pixel's
/// sums, scaled down to at most `cap` samples. Visibility of a static area light is a
/// property of the surface point, not of the view, so the carried samples stay valid; the
/// cap bounds how long a sample borrowed from a neighbouring point stays in the estimate.
/// Returns the sums and the mean carried sample count over the pixels of the new view that
/// see a surface (`current_guides`, its [`guides`]).
pub fn reproject(
    previous_sums: &[ShadowSums],
    matches: &[u32],
    current_guides: &[Guide],
    cap: u32,
) -> (Vec<ShadowSums>, f32) {
    let carried: Vec<ShadowSums> = matches
        .par_iter()
        .map(|&j| {
            let Some(&sums) = previous_sums.get(j as usize) else { return ShadowSums::default() };
            let scale = if sums.count > cap { cap as f32 / sums.count as f32 } else { 1.0 };
            ShadowSums {
                shadowed: sums.shadowed * scale,
                unshadowed: sums.unshadowed * scale,
                count: sums.count.min(cap),
            }
        })
        .collect();
    let n = current_guides.par_iter().filter(|g| g.has_surface()).count().max(1);
    let mean = carried.par_iter().map(|s| s.count as u64).sum::<u64>() as f64 / n as f64;
    (carried, mean as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A block pass samples one pixel of every block; a camera move's pass samples those of
    /// them with a thin history, and the rest in turn.
    #[test]
    fn block_passes_sample_one_pixel_of_every_block() {
        let (width, height, block) = (37, 23, 2);
        let mut per_block = std::collections::HashMap::new();
        for pixel in 0..width * height {
            if samples_in_block_pass(pixel, width, block) {
                *per_block.entry(((pixel % width) / block, (pixel / width) / block)).or_insert(0) += 1;
            }
        }
        // Every block, edge blocks included where the chosen pixel lies inside the image.
        assert!(per_block.values().all(|&n| n == 1));
        let full_blocks = (width / block) * (height / block);
        assert!(per_block.len() >= full_blocks);
        assert!((0..width * height).all(|p| samples_in_block_pass(p, width, 1)));

        // A camera move samples thin histories every frame, full ones one frame in
        // REFRESH_FRAMES, and everything without history.
        let chosen: Vec<usize> = (0..width * height).filter(|&p| samples_in_block_pass(p, width, block)).collect();
        for frame in 0..8 {
            assert!(chosen.iter().all(|&p| samples_in_moving_pass(p, width, block, 7, 16, frame)));
            assert!(chosen.iter().all(|&p| samples_in_moving_pass(p, width, block, 0, 0, frame)));
        }
        let full = |frame| chosen.iter().filter(|&&p| samples_in_moving_pass(p, width, block, 16, 16, frame)).count();
        assert!((0..8).all(|f| full(f) * 3 < chosen.len() && full(f) * 5 > chosen.len()), "{}", full(0));
        let mut refreshed = vec![0; width * height];
        for frame in 0..REFRESH_FRAMES {
            for &p in &chosen {
                refreshed[p] += samples_in_moving_pass(p, width, block, 16, 16, frame) as u32;
            }
        }
        assert!(chosen.iter().all(|&p| refreshed[p] == 1), "every block once in REFRESH_FRAMES frames");
        assert!((0..width * height).all(|p| chosen.contains(&p) || !samples_in_moving_pass(p, width, block, 0, 16, 0)));

        // The precomputed pattern answers the same.
        let pattern = MovingPattern::new(width, height, block);
        for (carried, history, frame) in [(7, 16, 0), (16, 16, 1), (16, 16, 2), (0, 0, 3), (3, 4, 5)] {
            assert!((0..width * height).all(|p| pattern.sampled(p, carried, history, frame)
                == samples_in_moving_pass(p, width, block, carried, history, frame)));
        }
    }

    /// Filtering only near shadowed samples gives the ratio of filtering everywhere, bit for
    /// bit: far from every shadow it is exactly 1.
    #[test]
    fn skipping_lit_regions_changes_no_ratio() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let bvh = geometry::Bvh::build(&scene);
        let (w, h) = (96, 80);
        let gbuffer = GBuffer::build(&scene, &bvh, &scene.cameras[0], w, h, 8);
        let guides = guides(&scene, &gbuffer);
        for (counts, shadow_every) in [(1u32, 97usize), (3, 13), (40, 7), (1, 1)] {
            let sums: Vec<ShadowSums> = gbuffer
                .pixels
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let mut rng = Rng::for_index(7, i as u64);
                    let u = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 3.0;
                    let s = if i % shadow_every == 0 { u * rng.next_f32() } else { u };
                    match p.surface {
                        Some(_) if i % 4 != 1 => ShadowSums { shadowed: s, unshadowed: u, count: counts },
                        _ => ShadowSums::default(),
                    }
                })
                .collect();
            let mut skipped = vec![Vec3::ZERO; sums.len()];
            let mut everywhere = vec![Vec3::ZERO; sums.len()];
            assert!(filter_ratio(&sums, &guides, w as usize, &mut skipped, None, true));
            assert!(filter_ratio(&sums, &guides, w as usize, &mut everywhere, None, false));
            assert_eq!(skipped, everywhere, "{counts} samples, every {shadow_every}th shadowed");
        }
    }

    #[test]
    fn the_filter_radius_shrinks_with_samples() {
        assert_eq!(filter_radius(0.0), MAX_RADIUS);
        assert_eq!(filter_radius(1.0), MAX_RADIUS);
        assert_eq!(filter_radius(4.0), MAX_RADIUS / 2);
        assert_eq!(filter_radius(255.0), 1);
        assert_eq!(filter_radius(257.0), 0);
        assert!((1..400).all(|n| filter_radius(n as f32 + 1.0) <= filter_radius(n as f32)));
    }

    /// The same view carries every sample, scaled to the cap with the ratio unchanged (which
    /// pixels match is `carry::matches`', tested there).
    #[test]
    fn reprojection_carries_samples_up_to_the_cap() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let bvh = geometry::Bvh::build(&scene);
        let camera = scene.cameras[0].clone();
        let gbuffer = GBuffer::build(&scene, &bvh, &camera, 64, 64, 8);
        let guides = guides(&scene, &gbuffer);
        let sums: Vec<ShadowSums> = gbuffer
            .pixels
            .iter()
            .map(|p| {
                if p.surface.is_some() {
                    ShadowSums { shadowed: Vec3::splat(1.0), unshadowed: Vec3::splat(2.0), count: 20 }
                } else {
                    ShadowSums::default()
                }
            })
            .collect();
        let same = crate::carry::matches(&gbuffer, &guides, &guides);
        let (carried, mean) = reproject(&sums, &same, &guides, 16);
        let seen = gbuffer.pixels.iter().filter(|p| p.surface.is_some()).count();
        let kept = carried.iter().filter(|s| s.count == 16).count();
        assert!(kept as f64 > 0.99 * seen as f64, "{kept} of {seen} carried");
        assert!((mean - 16.0).abs() < 0.2, "{mean}");
        // Scaled to the cap, the ratio is unchanged.
        assert!(
            carried
                .iter()
                .filter(|s| s.count > 0)
                .all(|s| (s.shadowed / s.unshadowed - Vec3::splat(0.5)).abs().max_element() < 1e-6)
        );
    }
}
