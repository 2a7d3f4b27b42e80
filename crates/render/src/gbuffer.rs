//! Primary visibility: per pixel, the first diffuse surface seen (through up to
//! `max_specular_depth` mirror/glass bounces), with what shading needs.

use geometry::bvh::WatertightRay;
use geometry::sampling::radical_inverse;
use geometry::{Bvh, Camera, Hit, Ray, Scene, Specular};
use glam::{Vec2, Vec3, Vec3A};
use photons::trace::{fresnel_dielectric, reflect, refract};
use rayon::prelude::*;
use std::sync::atomic::AtomicBool;

/// The diffuse surface a pixel sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    pub position: Vec3,
    /// Unit geometric normal, turned towards the viewer.
    pub geometric_normal: Vec3,
    /// Unit shading normal, turned towards the viewer.
    pub shading_normal: Vec3,
    pub triangle: u32,
    /// Diffuse albedo ρ.
    pub albedo: Vec3,
}

/// What one pixel sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GPixel {
    pub surface: Option<Surface>,
    /// Emitted radiance seen along the path and its glass branches (area lights seen
    /// directly, in a mirror or in glass), W/(m²·sr), each weighted by the throughput it was
    /// met with.
    pub emitted: Vec3,
    /// Product of the specular reflectances and glass Fresnel weights on the way to `surface`.
    pub throughput: Vec3,
}

/// The other branch of a glass split on a pixel's path, followed to its first diffuse
/// surface: the pixel's own path takes the likelier branch (its surface is shaded in full),
/// this one is lit from the photon map ([`photons::PhotonMap::irradiance`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Branch {
    pub pixel: u32,
    pub surface: Surface,
    /// Product of the Fresnel weights and specular reflectances from the camera to
    /// `surface`: what its reflected radiance is seen with.
    pub throughput: Vec3,
}

/// The most branches a pixel's path splits off ([`Branch`]): a glass sphere seen straight
/// on makes two (its front's reflection, its back's internal reflection), near its outline
/// the light bouncing inside makes more. A split past them, or one whose branch would be
/// weighted less than [`MIN_BRANCH_WEIGHT`], keeps only the likelier branch, and of the other
/// only the emission it meets first.
pub const MAX_BRANCHES: usize = 8;

/// The least weight (of any channel) a [`Branch`] is followed with.
pub const MIN_BRANCH_WEIGHT: f32 = 1e-2;

/// The G-buffer of one camera at one size.
#[derive(Clone, Debug)]
pub struct GBuffer {
    pub camera: Camera,
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<GPixel>,
    /// The glass splits' other branches, by increasing pixel (empty without glass).
    pub branches: Vec<Branch>,
}

/// Where in its pixel each camera ray of a G-buffer goes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Jitter {
    /// Through the pixel centre: the frame right after a move.
    Centre,
    /// Sub-frame `j` ≥ 1 of a box-filtered pixel: point j of the Halton (2, 3) sequence, the
    /// same in every pixel (so primary visibility is still rasterised), stratifying each
    /// pixel's area over the sub-frames.
    Subframe(u32),
}

impl Jitter {
    /// The ray's position in its pixel, in [0, 1)².
    pub fn offset(self) -> Vec2 {
        match self {
            Jitter::Centre => Vec2::splat(0.5),
            Jitter::Subframe(j) => Vec2::new(radical_inverse(2, j as u64) as f32, radical_inverse(3, j as u64) as f32)
                .min(Vec2::splat(1.0 - f32::EPSILON)),
        }
    }
}

impl GBuffer {
    /// The G-buffer through pixel centres.
    pub fn build(
        scene: &Scene,
        bvh: &Bvh,
        camera: &Camera,
        width: u32,
        height: u32,
        max_specular_depth: u32,
    ) -> GBuffer {
        GBuffer::build_jittered(scene, bvh, camera, width, height, max_specular_depth, Jitter::Centre, None)
            .expect("not cancellable")
    }

    /// The G-buffer with rays placed in their pixels by `jitter`; `None` when `cancel` was
    /// raised.
    #[allow(clippy::too_many_arguments)]
    pub fn build_jittered(
        scene: &Scene,
        bvh: &Bvh,
        camera: &Camera,
        width: u32,
        height: u32,
        max_specular_depth: u32,
        jitter: Jitter,
        cancel: Option<&AtomicBool>,
    ) -> Option<GBuffer> {
        let plane = camera.image_plane(width as f32 / height as f32);
        // The first hit of each camera ray: the rasteriser's candidate triangle (the nearest
        // covering the ray's point of the pixel), verified with the exact ray/triangle test,
        // or the BVH where it has none or the test fails — or the BVH's for every ray, where
        // the view holds too many triangles for rasterising to pay.
        let offset = jitter.offset();
        let candidates = geometry::raster::rasterising_pays(scene, camera, width, height)
            .then(|| geometry::raster::visible_triangles_at(scene, camera, width, height, offset));
        let mut pixels = crate::par_vec(
            (width * height) as usize,
            GPixel { surface: None, emitted: Vec3::ZERO, throughput: Vec3::ONE },
        );
        // In stages over a tile's row of pixels: the chains of divisions and memory loads of
        // one pixel's ray, hit and surface are long, and independent of its neighbours'.
        let bands = crate::fill_tiled_runs(&mut pixels, width as usize, cancel, Vec::new, |branches, first, run| {
            let n = run.len();
            let mut rays = [Ray::new(Vec3::ZERO, Vec3::Z, 0.0); crate::TILE];
            for (k, ray) in rays[..n].iter_mut().enumerate() {
                *ray = camera_ray(camera, &plane, width, height, offset, first + k);
            }
            let mut hits = [None; crate::TILE];
            for (k, hit) in hits[..n].iter_mut().enumerate() {
                *hit = match &candidates {
                    Some(candidates) => geometry::raster::primary_hit(scene, bvh, &rays[k], candidates[first + k]).0,
                    None => bvh.closest_hit(&rays[k]),
                };
            }
            for (k, px) in run.iter_mut().enumerate() {
                *px = trace_primary(scene, bvh, rays[k], hits[k], max_specular_depth, (first + k) as u32, branches);
            }
        })?;
        // A band's pixels go tile by tile; the bands are in pixel order.
        let branches = bands
            .into_iter()
            .flat_map(|mut band: Vec<Branch>| {
                band.sort_by_key(|b| b.pixel);
                band
            })
            .collect();
        Some(GBuffer { camera: camera.clone(), width, height, pixels, branches })
    }

    /// Adds to `seen` (per pixel, W/(m²·sr) as the camera sees it) the light of the glass
    /// branches: each one's throughput × (ρ/π)·`irradiance(its surface)`, E in W/m².
    pub fn add_branch_light(&self, seen: &mut [Vec3], irradiance: impl Fn(&Surface) -> Vec3 + Sync) {
        let light: Vec<Vec3> = self
            .branches
            .par_iter()
            .map(|b| b.throughput * b.surface.albedo / std::f32::consts::PI * irradiance(&b.surface))
            .collect();
        for (b, l) in self.branches.iter().zip(light) {
            seen[b.pixel as usize] += l;
        }
    }

    /// This G-buffer (through pixel centres, [`GBuffer::build`]'s) made to follow the moves
    /// of the objects flagged in `moved` within `boxes` (their world boxes before and after,
    /// grown by a margin), in the moved `scene`: a pixel whose camera ray went straight to a
    /// surface of an object that did not move, its path there meeting no moved box — or,
    /// having seen nothing, meeting none anywhere — sees what it saw; the others are traced
    /// again. Only pixels within the boxes' outlines on the screen are looked at. Then equal
    /// to [`GBuffer::build`] in the moved scene, bit for bit (its hits are the ray tracer's,
    /// and nothing on a kept path changed). Returns which pixels were traced again, and which
    /// were looked at (every ray through any point of the others' pixels misses the boxes);
    /// `None`, and nothing changed, in a scene with mirrors or glass, whose paths are not
    /// straight.
    pub fn follow_moves(
        &mut self,
        scene: &Scene,
        bvh: &Bvh,
        moved: &[bool],
        boxes: &[geometry::Bounds],
        max_specular_depth: u32,
    ) -> Option<(Vec<bool>, Vec<bool>)> {
        if scene.has_specular() {
            return None;
        }
        let (width, height) = (self.width, self.height);
        let aspect = width as f32 / height as f32;
        let camera = &self.camera;
        let plane = camera.image_plane(aspect);
        // Each box's outline on the screen, in pixels (two of margin), or the whole screen
        // when a corner is not in front of the camera.
        let outlines: Vec<[f32; 4]> = boxes
            .iter()
            .filter(|b| !b.is_empty())
            .map(|b| {
                let corners = (0..8).map(|k| {
                    let pick = |bit: u32, lo: f32, hi: f32| if k & bit == 0 { lo } else { hi };
                    Vec3::new(pick(1, b.min.x, b.max.x), pick(2, b.min.y, b.max.y), pick(4, b.min.z, b.max.z))
                });
                let projected: Option<Vec<Vec2>> = corners.map(|c| camera.project(c, aspect)).collect();
                match projected {
                    Some(points) => {
                        let (lo, hi) = points
                            .iter()
                            .fold((Vec2::INFINITY, Vec2::NEG_INFINITY), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
                        let scale = Vec2::new(width as f32, height as f32);
                        let (lo, hi) = (lo * scale - 2.0, hi * scale + 2.0);
                        [lo.x, hi.x, lo.y, hi.y]
                    }
                    None => [f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY],
                }
            })
            .collect();
        let offset = Jitter::Centre.offset();
        let mut retraced = crate::par_vec(self.pixels.len(), false);
        let mut looked_at = crate::par_vec(self.pixels.len(), false);
        let flags = retraced.par_iter_mut().zip(&mut looked_at);
        self.pixels.par_iter_mut().zip(flags).enumerate().for_each(|(i, (px, (retraced, looked_at)))| {
            let centre = Vec2::new((i as u32 % width) as f32 + offset.x, (i as u32 / width) as f32 + offset.y);
            let inside = |o: &[f32; 4]| (o[0]..=o[1]).contains(&centre.x) && (o[2]..=o[3]).contains(&centre.y);
            if !outlines.iter().any(inside) {
                return;
            }
            *looked_at = true;
            let ray = camera_ray(camera, &plane, width, height, offset, i);
            let reach = match px.surface.as_ref() {
                Some(s) if !moved[scene.object_of(s.triangle)] => (s.position - ray.origin).length() * (1.0 + 1e-5),
                Some(_) => -1.0,
                None => f32::INFINITY,
            };
            if reach >= 0.0 && !boxes.iter().any(|b| b.ray_entry(&ray).is_some_and(|t| t <= reach)) {
                return;
            }
            *retraced = true;
            let first = bvh.closest_hit(&ray);
            // No glass here (returned above): no branches.
            *px = trace_primary(scene, bvh, ray, first, max_specular_depth, i as u32, &mut Vec::new());
        });
        Some((retraced, looked_at))
    }
}

/// Sub-pixel samples per pixel at a geometric edge ([`EdgeCoverage`]).
pub const EDGE_SAMPLES: usize = 4;

/// Where in its pixel each sub-pixel sample of [`EdgeCoverage`] goes: the rotated grid (every
/// row and column of the pixel's quarters holds one), so an edge near either axis — most
/// edges of a room — is resolved to a quarter of the pixel.
const EDGE_OFFSETS: [Vec2; EDGE_SAMPLES] =
    [Vec2::new(0.375, 0.125), Vec2::new(0.875, 0.375), Vec2::new(0.125, 0.625), Vec2::new(0.625, 0.875)];

/// Least cosine between the shading normals of two samples of one smooth piece of surface.
const SAME_SURFACE_COS: f32 = 0.9;

/// Sub-pixel coverage at the geometric edges of a pixel-centre G-buffer, for a frame after a
/// change that keeps the view (`RenderSettings::resolve_edges`) — one sample per pixel, at
/// its centre, where the reference (and the refinement passes' mean) box-filters: a pixel on
/// a room's edge is all floor or all wall, and a row of them puts a 16-pixel block of the
/// floor's front edge 6% off.
///
/// Subpixel reconstruction (after Chajed et al., "Subpixel reconstruction antialiasing",
/// 2011): at an edge pixel — one whose centre does not see the same smooth piece of surface
/// as all eight neighbours' ([`same_surface`]) — [`EDGE_SAMPLES`] camera rays are cast, and
/// each is lit with the shaded colour of the nearest of the pixel and its neighbours whose
/// centre sees the same surface as the sample (the pixel's own where none does: a feature
/// thinner than a pixel). Shading itself stays at one sample per pixel; only visibility is
/// sampled finer. Most samples cost a few ray/triangle tests: they are tested against the
/// triangles the 3×3 centres see, and go through the BVH only where an object nearer than
/// the one they meet could cover them, or where the view opens onto nothing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EdgeCoverage {
    /// The edge pixels, ascending.
    pub pixels: Vec<u32>,
    /// For each edge pixel, the pixels whose colours stand for its samples.
    pub sources: Vec<[u32; EDGE_SAMPLES]>,
}

impl EdgeCoverage {
    /// The edge pixels of `gbuffer` (traced through pixel centres, [`GBuffer::build`]) and
    /// their samples' sources, in `scene` as it was traced.
    pub fn find(scene: &Scene, bvh: &Bvh, gbuffer: &GBuffer, max_specular_depth: u32) -> EdgeCoverage {
        EdgeCoverage::find_reusing(scene, bvh, gbuffer, max_specular_depth, None)
    }

    /// [`EdgeCoverage::find`] for `gbuffer` as [`GBuffer::follow_moves`] made it of the
    /// G-buffer these were found for, `looked_at` the pixels it looked at: the samples of an
    /// edge pixel whose 3×3 neighbourhood it did not look at are taken from these (nothing
    /// they or their centres saw can have moved), the rest found again. Equal to `find`.
    pub fn followed(
        &self,
        scene: &Scene,
        bvh: &Bvh,
        gbuffer: &GBuffer,
        max_specular_depth: u32,
        looked_at: &[bool],
    ) -> EdgeCoverage {
        EdgeCoverage::find_reusing(scene, bvh, gbuffer, max_specular_depth, Some((self, looked_at)))
    }

    fn find_reusing(
        scene: &Scene,
        bvh: &Bvh,
        gbuffer: &GBuffer,
        max_specular_depth: u32,
        before: Option<(&EdgeCoverage, &[bool])>,
    ) -> EdgeCoverage {
        let (width, height) = (gbuffer.width as i32, gbuffer.height as i32);
        let camera = &gbuffer.camera;
        let plane = camera.image_plane(width as f32 / height as f32);
        // One pixel's extent at unit distance from the eye.
        let pixel_angle = 2.0 * plane.up.length() / height as f32;
        let same = |sample: &GPixel, centre: &GPixel| same_surface(scene, sample, centre, camera.eye, pixel_angle);
        let centres = &gbuffer.pixels;
        // The triangle a pixel's camera ray meets first, if it is diffuse (else u32::MAX):
        // neighbours that share one see one plane the same way.
        let direct: Vec<u32> = centres
            .par_iter()
            .map(|px| px.surface.filter(|_| px.throughput == Vec3::ONE).map_or(u32::MAX, |s| s.triangle))
            .collect();
        let neighbours = |i: usize| {
            let (x, y) = (i as i32 % width, i as i32 / width);
            (-1..=1).flat_map(move |dy| (-1..=1).map(move |dx| (x + dx, y + dy))).filter_map(move |(nx, ny)| {
                ((0..width).contains(&nx) && (0..height).contains(&ny)).then_some((ny * width + nx) as usize)
            })
        };
        // Per pixel, which of its neighbours right, lower left, below and lower right see
        // another surface (bits 0–3); a pixel is an edge pixel if it or one of its eight
        // neighbours says so of the other.
        const FORWARD: [(i32, i32); 4] = [(1, 0), (-1, 1), (0, 1), (1, 1)];
        let differs: Vec<u8> = (0..centres.len())
            .into_par_iter()
            .map(|i| {
                let (x, y) = (i as i32 % width, i as i32 / width);
                let mut bits = 0;
                for (bit, (dx, dy)) in FORWARD.into_iter().enumerate() {
                    let (nx, ny) = (x + dx, y + dy);
                    let n = (ny * width + nx) as usize;
                    if (0..width).contains(&nx)
                        && ny < height
                        && (direct[n] != direct[i] || direct[i] == u32::MAX)
                        && !same(&centres[n], &centres[i])
                    {
                        bits |= 1 << bit;
                    }
                }
                bits
            })
            .collect();
        let pixels: Vec<u32> = (0..centres.len())
            .into_par_iter()
            .filter(|&i| {
                let (x, y) = (i as i32 % width, i as i32 / width);
                differs[i] != 0
                    || FORWARD.into_iter().enumerate().any(|(bit, (dx, dy))| {
                        let (nx, ny) = (x - dx, y - dy);
                        (0..width).contains(&nx) && ny >= 0 && differs[(ny * width + nx) as usize] & (1 << bit) != 0
                    })
            })
            .map(|i| i as u32)
            .collect();
        // Per sample, the pixel and its neighbours (dx, dy) nearest its point first.
        let order: [[(i32, i32); 9]; EDGE_SAMPLES] = EDGE_OFFSETS.map(|o| {
            let mut d: [(i32, i32); 9] = std::array::from_fn(|k| (k as i32 % 3 - 1, k as i32 / 3 - 1));
            d.sort_by(|a, b| {
                let distance =
                    |&(dx, dy): &(i32, i32)| (Vec2::new(dx as f32 + 0.5, dy as f32 + 0.5) - o).length_squared();
                distance(a).total_cmp(&distance(b))
            });
            d
        });
        let sources = pixels
            .par_iter()
            .map(|&i| {
                if let Some((before, looked_at)) = before
                    && !neighbours(i as usize).any(|n| looked_at[n])
                    && let Ok(k) = before.pixels.binary_search(&i)
                {
                    return before.sources[k];
                }
                let (x, y) = (i as i32 % width, i as i32 / width);
                // The distinct triangles the 3×3 pixels' centres see straight on (those of
                // objects at rest with their vertices, the others' tested as the BVH tests
                // them), the object of the nearest, and whether a centre sees nothing.
                let mut triangles = [(u32::MAX, None); 9];
                let mut n_triangles = 0;
                let (mut nearest, mut open) = ((f32::INFINITY, u32::MAX), false);
                for n in neighbours(i as usize) {
                    let px = &gbuffer.pixels[n];
                    open |= px.surface.is_none();
                    let Some(s) = px.surface.filter(|_| px.throughput == Vec3::ONE) else { continue };
                    let d = (s.position - camera.eye).length_squared();
                    if d < nearest.0 {
                        nearest = (d, s.triangle);
                    }
                    if !triangles[..n_triangles].iter().any(|&(t, _)| t == s.triangle) {
                        let at_rest = scene.objects()[scene.object_of(s.triangle)].at_rest();
                        let vertices = at_rest.then(|| scene.vertices(s.triangle).map(Vec3A::from));
                        triangles[n_triangles] = (s.triangle, vertices);
                        n_triangles += 1;
                    }
                }
                let foreground = (nearest.1 != u32::MAX).then(|| scene.object_of(nearest.1));
                std::array::from_fn(|k| {
                    let ray = camera_ray(camera, &plane, gbuffer.width, gbuffer.height, EDGE_OFFSETS[k], i as usize);
                    // The sample lies between those centres: it most likely meets one of
                    // those triangles. The nearest it meets is its first hit if it lies on
                    // the nearest object around (what could lie before it, no centre sees);
                    // else anything nearer is looked for. Meeting none, it is traced where a
                    // centre around sees nothing (it may too), else left to the pixel.
                    let test = WatertightRay::new(&ray);
                    let candidate = triangles[..n_triangles]
                        .iter()
                        .filter_map(|&(t, vertices)| match vertices {
                            Some(v) => test.intersect(&v, ray.t_max).map(|(t_hit, b1, b2)| Hit {
                                triangle: t,
                                t: t_hit,
                                b1,
                                b2,
                            }),
                            None => geometry::bvh::intersect_triangle(scene, &ray, t),
                        })
                        .min_by(|a, b| a.t.total_cmp(&b.t));
                    let first = match candidate {
                        Some(c) if Some(scene.object_of(c.triangle)) == foreground => Some(c),
                        Some(c) => bvh.closest_hit(&Ray { t_max: c.t, ..ray }).or(Some(c)),
                        None if open => bvh.closest_hit(&ray),
                        None => return i,
                    };
                    // The path's own chain (its branches only light it).
                    let sample =
                        follow_specular(scene, bvh, ray, first, max_specular_depth, Vec3::ONE, &mut Vec::new());
                    order[k]
                        .iter()
                        .map(|&(dx, dy)| (x + dx, y + dy))
                        .filter(|&(nx, ny)| (0..width).contains(&nx) && (0..height).contains(&ny))
                        .map(|(nx, ny)| (ny * width + nx) as u32)
                        .find(|&n| same(&sample, &centres[n as usize]))
                        .unwrap_or(i)
                })
            })
            .collect();
        EdgeCoverage { pixels, sources }
    }

    /// `image` (the shaded pixel centres of the G-buffer this was found for) with each edge
    /// pixel the mean of its samples' colours.
    pub fn resolve(&self, image: &mut [Vec3]) {
        let resolved: Vec<Vec3> = self
            .sources
            .par_iter()
            .map(|s| s.iter().map(|&n| image[n as usize]).sum::<Vec3>() / EDGE_SAMPLES as f32)
            .collect();
        for (&i, value) in self.pixels.iter().zip(resolved) {
            image[i as usize] = value;
        }
    }
}

/// Whether `sample` sees the same smooth piece of surface as `centre` (a pixel centre), the
/// same way: both nothing, or the same object with shading normals within 25° and `sample`'s
/// point within a pixel's extent (`pixel_angle` × the distance from `eye`) of `centre`'s
/// tangent plane — through the same specular throughput, with the same emission (within 5%).
fn same_surface(scene: &Scene, sample: &GPixel, centre: &GPixel, eye: Vec3, pixel_angle: f32) -> bool {
    // Within 5%: what glass passes on turns with the angle.
    let close = |x: Vec3, y: Vec3| x == y || (x - y).abs().max_element() <= 0.05 * x.abs().max(y.abs()).max_element();
    let surfaces = match (&sample.surface, &centre.surface) {
        (None, None) => true,
        // One triangle is one plane.
        (Some(s), Some(c)) if s.triangle == c.triangle => true,
        (Some(s), Some(c)) => {
            s.shading_normal.dot(c.shading_normal) >= SAME_SURFACE_COS
                && (s.position - c.position).dot(c.shading_normal).abs() <= (c.position - eye).length() * pixel_angle
                && scene.object_of(s.triangle) == scene.object_of(c.triangle)
        }
        _ => false,
    };
    surfaces && close(sample.throughput, centre.throughput) && close(sample.emitted, centre.emitted)
}

/// The camera ray of pixel `i` of a `width`×`height` image through the point `offset` of
/// its pixel.
#[inline]
fn camera_ray(camera: &Camera, plane: &geometry::ImagePlane, width: u32, height: u32, offset: Vec2, i: usize) -> Ray {
    let (x, y) = (i as u32 % width, i as u32 / width);
    let ndc = Vec2::new((x as f32 + offset.x) / width as f32, (y as f32 + offset.y) / height as f32);
    Ray::new(camera.eye, plane.direction(ndc), f32::INFINITY)
}

/// Follows a camera ray to its first diffuse surface (`first`: its closest hit, already
/// found), appending the branches its glass splits leave to `branches` as pixel `pixel`'s.
///
/// At glass the path takes the likelier branch — refraction, but reflection where the
/// Fresnel factor F passes ½ — weighted by its F or 1 − F, and the other branch goes on
/// to its first diffuse surface (splitting in turn, [`MAX_BRANCHES`]): a
/// [`Branch`], weighted by the other factor, lit from the photon map. So every pixel, in every
/// sub-frame, sees both sides of a glass surface in proportion (no sub-frame draws a random
/// branch, whose noise took 16 sub-frames to average), the pixel's own surface gets the
/// frame's full shading, and the weaker branch — 4% of a clear sphere's light seen straight
/// on — the photon map's smoother estimate. The emission both branches meet on the way is
/// added to the pixel's, so an area light reflected in glass shows in every frame.
fn trace_primary(
    scene: &Scene,
    bvh: &Bvh,
    ray: Ray,
    first: Option<Hit>,
    max_specular_depth: u32,
    pixel: u32,
    branches: &mut Vec<Branch>,
) -> GPixel {
    let mut splits = Vec::new();
    let px = follow_specular(scene, bvh, ray, first, max_specular_depth, Vec3::ONE, &mut splits);
    let mut emitted = px.emitted;
    // Branches split too, while the pixel has fewer than MAX_BRANCHES.
    let mut next = 0;
    while let Some(&(ray, throughput, depth)) = splits.get(next) {
        next += 1;
        let branch = follow_specular(scene, bvh, ray, bvh.closest_hit(&ray), depth, throughput, &mut splits);
        emitted += branch.emitted;
        if let Some(surface) = branch.surface {
            branches.push(Branch { pixel, surface, throughput: branch.throughput });
        }
    }
    GPixel { emitted, ..px }
}

/// The specular chain from `ray` (its closest hit `first`) to its first diffuse surface,
/// over at most `depth` mirror and glass bounces, starting with `throughput`. At glass it
/// takes the likelier branch with its Fresnel weight and appends the other branch's ray,
/// weight and remaining depth to `splits` while they are fewer than [`MAX_BRANCHES`] (and
/// weigh at least [`MIN_BRANCH_WEIGHT`]); past that, only the emission the other branch
/// meets first is added.
fn follow_specular(
    scene: &Scene,
    bvh: &Bvh,
    mut ray: Ray,
    first: Option<Hit>,
    depth: u32,
    mut throughput: Vec3,
    splits: &mut Vec<(Ray, Vec3, u32)>,
) -> GPixel {
    let mut emitted = Vec3::ZERO;
    let mut next = first;
    for bounce in 0..=depth {
        if bounce > 0 {
            next = bvh.closest_hit(&ray);
        }
        let Some(hit) = next else { break };
        let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
        let wo = -ray.direction;
        emitted += throughput * scene.emitted_radiance(hit.triangle, wo);
        let front = point.geometric_normal.dot(wo) >= 0.0;
        let (ng, ns) = if front {
            (point.geometric_normal, point.shading_normal)
        } else {
            (-point.geometric_normal, -point.shading_normal)
        };
        let material = scene.material(hit.triangle);
        let albedo = scene.albedo(&point);
        let direction = match material.specular {
            Specular::None => {
                let surface = Surface {
                    position: point.position,
                    geometric_normal: ng,
                    shading_normal: ns,
                    triangle: hit.triangle,
                    albedo,
                };
                return GPixel { surface: Some(surface), emitted, throughput };
            }
            Specular::Mirror => {
                throughput *= albedo;
                reflect(ray.direction, ns)
            }
            Specular::Dielectric { ior } => {
                let eta = if front { 1.0 / ior } else { ior };
                let reflected = reflect(ray.direction, ns);
                throughput *= albedo;
                match refract(ray.direction, ns, eta) {
                    // Total internal reflection.
                    None => reflected,
                    Some(refracted) => {
                        let fresnel = fresnel_dielectric(wo.dot(ns).clamp(0.0, 1.0), eta);
                        // (direction taken, its Fresnel weight, the other direction, its weight)
                        let (taken, taken_weight, other, other_weight) = if fresnel > 0.5 {
                            (reflected, fresnel, refracted, 1.0 - fresnel)
                        } else {
                            (refracted, 1.0 - fresnel, reflected, fresnel)
                        };
                        if other_weight > 0.0
                            && let Some(other) = other.try_normalize()
                        {
                            let other_ray = bvh.spawn_ray(point.position, point.geometric_normal, other);
                            let weight = throughput * other_weight;
                            if bounce < depth
                                && splits.len() < MAX_BRANCHES
                                && weight.max_element() >= MIN_BRANCH_WEIGHT
                            {
                                splits.push((other_ray, weight, depth - bounce - 1));
                            } else if !scene.emitters().is_empty()
                                && let Some(h) = bvh.closest_hit(&other_ray)
                            {
                                // Past the branches, the emission it meets first still counts.
                                emitted += weight * scene.emitted_radiance(h.triangle, -other);
                            }
                        }
                        throughput *= taken_weight;
                        taken
                    }
                }
            }
        };
        if bounce == depth {
            break;
        }
        let Some(direction) = direction.try_normalize() else { break };
        ray = bvh.spawn_ray(point.position, point.geometric_normal, direction);
    }
    GPixel { surface: None, emitted, throughput }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every glass split on a camera ray's path followed both ways with its Fresnel weight, to
    /// `depth` specular bounces: the emission met on the way, and the weight with which the
    /// diffuse surfaces reached are seen (what a pixel's own throughput and its branches'
    /// share).
    fn expected(scene: &Scene, bvh: &Bvh, ray: Ray, depth: u32) -> (Vec3, Vec3) {
        let Some(hit) = bvh.closest_hit(&ray) else { return (Vec3::ZERO, Vec3::ZERO) };
        let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
        let wo = -ray.direction;
        let emitted = scene.emitted_radiance(hit.triangle, wo);
        let front = point.geometric_normal.dot(wo) >= 0.0;
        let ns = if front { point.shading_normal } else { -point.shading_normal };
        let albedo = scene.albedo(&point);
        let follow = |d: Vec3| match d.try_normalize() {
            Some(d) if depth > 0 => {
                expected(scene, bvh, bvh.spawn_ray(point.position, point.geometric_normal, d), depth - 1)
            }
            _ => (Vec3::ZERO, Vec3::ZERO),
        };
        let scaled = |(e, w): (Vec3, Vec3), k: Vec3| (e * k, w * k);
        let (e, w) = match scene.material(hit.triangle).specular {
            Specular::None => return (emitted, Vec3::ONE),
            Specular::Mirror => scaled(follow(reflect(ray.direction, ns)), albedo),
            Specular::Dielectric { ior } => {
                let eta = if front { 1.0 / ior } else { ior };
                let f = fresnel_dielectric(wo.dot(ns).clamp(0.0, 1.0), eta);
                let r = follow(reflect(ray.direction, ns));
                match refract(ray.direction, ns, eta) {
                    Some(t) => {
                        let t = follow(t);
                        scaled((r.0 * f + t.0 * (1.0 - f), r.1 * f + t.1 * (1.0 - f)), albedo)
                    }
                    None => scaled(r, albedo),
                }
            }
        };
        (emitted + e, w)
    }

    /// Camera rays of scene c (64², pixel centres) whose first hit is glass and whose
    /// reflection there goes straight to the emitter: the panel's highlight on the sphere.
    fn highlight_rays(scene: &Scene, bvh: &Bvh) -> Vec<Ray> {
        let camera = &scene.cameras[0];
        let plane = camera.image_plane(1.0);
        (0..64 * 64)
            .map(|i| camera_ray(camera, &plane, 64, 64, Vec2::splat(0.5), i))
            .filter(|ray| {
                let Some(hit) = bvh.closest_hit(ray) else { return false };
                if !matches!(scene.material(hit.triangle).specular, Specular::Dielectric { .. }) {
                    return false;
                }
                let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
                let r = reflect(ray.direction, point.shading_normal).normalize();
                let out = bvh.spawn_ray(point.position, point.geometric_normal, r);
                bvh.closest_hit(&out).is_some_and(|h| scene.emitted_radiance(h.triangle, -r) != Vec3::ZERO)
            })
            .collect()
    }

    /// Camera rays of scene c (`n`², pixel centres) whose first hit is glass.
    fn glass_rays(scene: &Scene, bvh: &Bvh, n: u32) -> Vec<Ray> {
        let camera = &scene.cameras[0];
        let plane = camera.image_plane(1.0);
        (0..(n * n) as usize)
            .map(|i| camera_ray(camera, &plane, n, n, Vec2::splat(0.5), i))
            .filter(|ray| {
                bvh.closest_hit(ray)
                    .is_some_and(|h| matches!(scene.material(h.triangle).specular, Specular::Dielectric { .. }))
            })
            .collect()
    }

    #[test]
    fn an_emitter_reflected_in_glass_is_in_its_pixel() {
        let scene = geometry::builtin_scene("cornell-specular").unwrap();
        let bvh = Bvh::build(&scene);
        let rays = highlight_rays(&scene, &bvh);
        assert!(!rays.is_empty(), "scene c shows the panel's highlight on the glass sphere");
        for ray in rays {
            let hit = bvh.closest_hit(&ray).unwrap();
            let point = scene.surface_point(hit.triangle, hit.b1, hit.b2);
            let Specular::Dielectric { ior } = scene.material(hit.triangle).specular else { unreachable!() };
            let f = fresnel_dielectric((-ray.direction).dot(point.shading_normal).clamp(0.0, 1.0), 1.0 / ior);
            let r = reflect(ray.direction, point.shading_normal).normalize();
            let out = bvh.closest_hit(&bvh.spawn_ray(point.position, point.geometric_normal, r)).unwrap();
            let highlight = scene.albedo(&point) * f * scene.emitted_radiance(out.triangle, -r);
            let px = trace_primary(&scene, &bvh, ray, Some(hit), 8, 0, &mut Vec::new());
            assert!(px.emitted.cmpge(highlight * 0.999).all(), "{} < {highlight}", px.emitted);
        }
    }

    #[test]
    fn branches_carry_both_sides_of_glass() {
        let scene = geometry::builtin_scene("cornell-specular").unwrap();
        let bvh = Bvh::build(&scene);
        let glass = glass_rays(&scene, &bvh, 48);
        assert!(glass.len() > 20);
        // The brightest emission a dropped branch could have reached.
        let brightest = scene.emitters().iter().map(|e| e.radiance.max_element()).fold(0.0, f32::max);
        let (mut weight, mut expected_w, mut some_emission) = (Vec3::ZERO, Vec3::ZERO, false);
        let mut branched = 0;
        for (k, ray) in glass.iter().enumerate() {
            let mut branches = Vec::new();
            let px = trace_primary(&scene, &bvh, *ray, bvh.closest_hit(ray), 8, k as u32, &mut branches);
            assert!(branches.len() <= MAX_BRANCHES && branches.iter().all(|b| b.pixel == k as u32));
            branched += !branches.is_empty() as usize;
            let own = if px.surface.is_some() { px.throughput } else { Vec3::ZERO };
            let w = own + branches.iter().map(|b| b.throughput).sum::<Vec3>();
            let (expected_e, e) = expected(&scene, &bvh, *ray, 8);
            // Only what the dropped branches weighed is lost.
            assert!(w.cmple(e * 1.0001 + 1e-6).all(), "pixel {k}: weights {w} > {e}");
            (weight, expected_w) = (weight + w, expected_w + e);
            // And of the emission, at most that weight times the brightest emitter.
            some_emission |= expected_e.x > 0.0;
            let lost = expected_e - px.emitted;
            assert!(lost.cmpge(-1e-4 * expected_e - 1e-6).all(), "pixel {k}: emission {} > {expected_e}", px.emitted);
            let bound = (e - w).max_element() * brightest * 1.001 + 1e-5;
            assert!(
                lost.max_element() <= bound,
                "pixel {k}: emission {} of {expected_e}, lost more than {bound}",
                px.emitted
            );
        }
        // (The box is open towards the camera: what glass reflects that way sees nothing.)
        assert!(branched * 2 > glass.len(), "{branched} of {} glass pixels see a reflection", glass.len());
        assert!(some_emission, "some glass pixel sees the emitter");
        let lost = 1.0 - (weight / expected_w).min_element();
        assert!(lost < 0.01, "{:.2}% of the weight lost", lost * 100.0);
    }

    /// Scene a at 48², an image that is 1 where a pixel's centre sees the front sphere: the
    /// edge pixels resolved, each pixel's value is nearer the share of its area the sphere
    /// covers (16×16 rays per pixel) than the centre's 0 or 1 — the summed error at most
    /// half the centre-sampled image's — and a view of one wall has no edge pixel.
    #[test]
    fn edge_pixels_take_the_share_of_each_surface() {
        let scene = geometry::builtin_scene("cornell-spheres").unwrap();
        let bvh = Bvh::build(&scene);
        let sphere = scene.find_object("front sphere").unwrap();
        let n = 48;
        let gbuffer = GBuffer::build(&scene, &bvh, &scene.cameras[0], n, n, 8);
        let on_sphere = |px: &GPixel| px.surface.is_some_and(|s| scene.object_of(s.triangle) == sphere);
        let mut image: Vec<Vec3> = gbuffer.pixels.iter().map(|px| Vec3::splat(on_sphere(px) as u8 as f32)).collect();
        let centre = image.clone();
        let edges = EdgeCoverage::find(&scene, &bvh, &gbuffer, 8);
        assert!(edges.pixels.windows(2).all(|w| w[0] < w[1]) && edges.sources.len() == edges.pixels.len());
        edges.resolve(&mut image);
        let camera = &scene.cameras[0];
        let plane = camera.image_plane(1.0);
        let (mut centre_error, mut resolved_error) = (0.0, 0.0);
        for i in 0..(n * n) as usize {
            let k = 16;
            let covered = (0..k * k)
                .filter(|j| {
                    let offset = Vec2::new((j % k) as f32 + 0.5, (j / k) as f32 + 0.5) / k as f32;
                    let ray = camera_ray(camera, &plane, n, n, offset, i);
                    bvh.closest_hit(&ray).is_some_and(|h| scene.object_of(h.triangle) == sphere)
                })
                .count() as f32
                / (k * k) as f32;
            centre_error += (centre[i].x - covered).abs();
            resolved_error += (image[i].x - covered).abs();
            if covered > 0.0 && covered < 1.0 {
                assert!(
                    edges.pixels.binary_search(&(i as u32)).is_ok(),
                    "pixel {i}, {covered} on the sphere, is an edge"
                );
            }
        }
        assert!(centre_error > 5.0, "the sphere has an outline: {centre_error}");
        assert!(resolved_error < 0.5 * centre_error, "{resolved_error} against {centre_error} at the centres");

        let wall =
            Camera::look_at("wall", Vec3::new(0.278, 0.3, 0.3), Vec3::new(0.278, 0.3, 0.56), Vec3::Y, 0.2).unwrap();
        let gbuffer = GBuffer::build(&scene, &bvh, &wall, n, n, 8);
        assert!(gbuffer.pixels.iter().all(|px| px.surface.is_some()));
        assert_eq!(EdgeCoverage::find(&scene, &bvh, &gbuffer, 8).pixels, Vec::<u32>::new());
    }
}
