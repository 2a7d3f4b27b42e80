//! Primary visibility by rasterisation: for every pixel centre, the triangle the camera ray
//! through it is likely to hit first, found by projecting the triangles rather than tracing
//! the rays — several times cheaper than a BVH traversal per pixel.
//!
//! The result is a *candidate*: coverage is conservative (triangles are grown by
//! [`COVERAGE_MARGIN`] pixels, so a triangle that truly covers a pixel centre is never
//! missed) and the nearest candidate by depth wins. The caller verifies it with the exact,
//! watertight ray/triangle test ([`crate::bvh::intersect_triangle`]) and traces the ray
//! through the BVH where the test fails or no triangle covers the pixel, so the hits are the
//! ray tracer's own; rasterisation only decides how they are found. Two things keep f32
//! honest on large triangles seen from close by: triangles are clipped to the view's sides
//! (a guard band a few pixels wide) as well as to the near plane, so projected coordinates
//! stay near the screen and the edge functions exact to far below the margin; and depth is
//! each triangle's plane evaluated at the pixel, not interpolated from projected vertices
//! (whose 1/z is huge next to the near plane). (Two surfaces whose depths differ by less
//! than f32 rounding at a pixel may be resolved either way, as a ray tracer may.)

use crate::bvh::{Bvh, Hit, Ray};
use crate::scene::{Camera, Scene};
use glam::{Vec2, Vec3};
use rayon::prelude::*;

/// No triangle covers the pixel.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Rows per parallel band.
const BAND: usize = 16;

/// How far (pixels) coverage reaches beyond a triangle's edges: well above the rounding of
/// f32 edge functions at image coordinates (~10⁻⁴ px at 4096 px), small enough that few
/// pixels near shared edges pick the neighbour and need the BVH.
pub const COVERAGE_MARGIN: f32 = 1e-3;

/// A triangle projected to the screen: pixel coordinates, and its plane as 1/z (z = depth
/// along the camera's forward axis) = `inv_z` · (u, v, 1), where (u, v) = (x/z, y/z) is the
/// pixel's direction. The plane is the whole triangle's, in view space, not interpolated from
/// the projected vertices: a large triangle clipped at the near plane has vertices with huge
/// 1/z, whose interpolation in f32 loses the depth of far pixels — far enough for a ceiling
/// to win over a light panel 5 mm below it.
#[derive(Clone, Copy)]
struct ScreenTriangle {
    triangle: u32,
    p: [Vec2; 3],
    inv_z: Vec3,
}

/// A vertex of an object in view as the triangles' culling reads it: the planes of the
/// view volume it lies outside of (bit i: [`ViewVolume::inside`]'s distance i < 0), and,
/// where it is inside all of them, its pixel position.
#[derive(Clone, Copy)]
struct Projected {
    pixel: Vec2,
    outside: u32,
}

/// The triangles of a run of a mesh that may cover a pixel centre, in triangle order, and
/// per band of [`BAND`] rows the ones whose rows (grown by a pixel) meet it.
struct Run {
    triangles: Vec<ScreenTriangle>,
    bins: Vec<Vec<u32>>,
}

impl Run {
    /// Adds `tri` (whose box holds a pixel centre of an image `height` rows high).
    fn push(&mut self, tri: ScreenTriangle, height: usize) {
        let (y0, y1) = tri.p.iter().fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.y), b.max(p.y)));
        let last_band = self.bins.len() - 1;
        let first = ((y0 - 1.0).max(0.0) as usize / BAND).min(last_band);
        let last = ((y1 + 1.0).clamp(0.0, height as f32 - 1.0) as usize / BAND).min(last_band);
        let i = self.triangles.len() as u32;
        for bin in &mut self.bins[first..=last] {
            bin.push(i);
        }
        self.triangles.push(tri);
    }
}

/// The screen mapping: pixel (px, py) looks along (u, v) = ((px − cx)/sx, (cy − py)/sy).
#[derive(Clone, Copy)]
struct Screen {
    cx: f32,
    cy: f32,
    sx: f32,
    sy: f32,
}

/// For each pixel of a `width`×`height` image from `camera` (row-major, top row first), the
/// triangle nearest to the camera among those covering the pixel centre (conservatively), or
/// [`NO_TRIANGLE`]. Pixel (x, y)'s centre is at ndc ((x + ½)/width, (y + ½)/height), as in
/// [`Camera::direction`].
pub fn visible_triangles(scene: &Scene, camera: &Camera, width: u32, height: u32) -> Vec<u32> {
    visible_triangles_at(scene, camera, width, height, Vec2::splat(0.5))
}

/// [`visible_triangles`] for the point `offset` ∈ [0, 1)² of every pixel instead of its
/// centre: pixel (x, y)'s sample at ndc ((x + offset.x)/width, (y + offset.y)/height) (a
/// sub-frame of a box-filtered image).
pub fn visible_triangles_at(scene: &Scene, camera: &Camera, width: u32, height: u32, offset: Vec2) -> Vec<u32> {
    let (w, h) = (width as usize, height as usize);
    let space = ViewSpace::new(scene, camera, width, height);
    let (sx, sy, volume) = (space.sx, space.sy, space.volume);
    // The screen is shifted so that the sample point lands on the pixel centre the
    // rasteriser tests.
    let (cx, cy) = (0.5 * width as f32 + 0.5 - offset.x, 0.5 * height as f32 + 0.5 - offset.y);
    let project = |v: Vec3| Vec2::new(cx + sx * v.x / v.z, cy - sy * v.y / v.z);
    let objects = space.objects_in_view(scene);
    let mapping = Screen { cx, cy, sx, sy };
    // Whether a projected triangle's box holds a pixel centre of the image (with the
    // coverage margin): the many triangles of fine meshes smaller than a pixel mostly hold
    // none and are dropped before binning.
    let covers_a_centre = |p: &[Vec2; 3]| {
        let (min, max) = (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2]));
        let x0 = (min.x - 0.5 - COVERAGE_MARGIN).ceil().max(0.0);
        let x1 = (max.x - 0.5 + COVERAGE_MARGIN).floor().min(w as f32 - 1.0);
        let y0 = (min.y - 0.5 - COVERAGE_MARGIN).ceil().max(0.0);
        let y1 = (max.y - 0.5 + COVERAGE_MARGIN).floor().min(h as f32 - 1.0);
        x0 <= x1 && y0 <= y1
    };

    // The vertices of the objects in view, each object's run after the one before: in view
    // space, and projected once for all the triangles that share them (most triangles of a
    // fine mesh are dropped on their vertices' pixels alone, so those are kept apart).
    let mut first_vertex = Vec::with_capacity(objects.len());
    let mut n_vertices = 0;
    for o in &objects {
        first_vertex.push(n_vertices);
        n_vertices += o.vertices.len();
    }
    let positions = scene.positions();
    let mut view: Vec<Vec3> = Vec::with_capacity(n_vertices);
    for o in &objects {
        let run = &positions[o.vertices.start as usize..o.vertices.end as usize];
        view.par_extend(run.par_iter().map(|&p| space.to_view(p)));
    }
    let projected: Vec<Projected> = view
        .par_iter()
        .map(|&v| {
            let outside = volume.outcode(v);
            Projected { pixel: if outside == 0 { project(v) } else { Vec2::ZERO }, outside }
        })
        .collect();

    // The triangles that may cover a pixel centre, in object and triangle order (ties in
    // depth go to the first rasterised), set up in parallel runs.
    const RUN: u32 = 4096;
    let triangles = scene.triangles();
    let runs: Vec<(usize, std::ops::Range<u32>)> = objects
        .iter()
        .enumerate()
        .flat_map(|(k, o)| {
            (o.triangles.start..o.triangles.end)
                .step_by(RUN as usize)
                .map(move |t| (k, t..(t + RUN).min(o.triangles.end)))
        })
        .collect();
    let n_bands = h.div_ceil(BAND);
    let runs: Vec<Run> = runs
        .par_iter()
        .map(|(k, run)| {
            let (o, first) = (objects[*k], first_vertex[*k]);
            let local = |i: u32| (i - o.vertices.start) as usize + first;
            let mut out = Run { triangles: Vec::new(), bins: vec![Vec::new(); n_bands] };
            for t in run.clone() {
                let vertices = triangles[t as usize].map(local);
                let v = vertices.map(|i| projected[i]);
                if v[0].outside & v[1].outside & v[2].outside != 0 {
                    continue; // all three outside one plane
                }
                let corners = vertices.map(|i| view[i]);
                // The plane n · p = d: 1/z = n · (u, v, 1) / d.
                let plane = || {
                    let n = (corners[1] - corners[0]).cross(corners[2] - corners[0]);
                    n / n.dot(corners[0])
                };
                if v[0].outside | v[1].outside | v[2].outside == 0 {
                    // Wholly inside the volume: no clipping, the vertices' pixels as they are.
                    let p = v.map(|v| v.pixel);
                    if p.iter().all(|p| p.is_finite()) && covers_a_centre(&p) {
                        let inv_z = plane();
                        if inv_z.is_finite() {
                            out.push(ScreenTriangle { triangle: t, p, inv_z }, h);
                        }
                    }
                    continue;
                }
                let inv_z = plane();
                for poly in volume.clip(corners) {
                    let tri = ScreenTriangle { triangle: t, p: poly.map(project), inv_z };
                    if tri.p.iter().all(|p| p.is_finite()) && inv_z.is_finite() && covers_a_centre(&tri.p) {
                        out.push(tri, h);
                    }
                }
            }
            out
        })
        .collect();

    let mut ids = vec![NO_TRIANGLE; w * h];
    ids.par_chunks_mut(w * BAND).enumerate().for_each(|(band, rows)| {
        let row0 = band * BAND;
        let n_rows = rows.len() / w;
        let mut depth = vec![0.0f32; rows.len()]; // 1/z: larger is nearer; 0 = nothing yet
        for run in &runs {
            for &i in &run.bins[band] {
                rasterise(&run.triangles[i as usize], &mapping, rows, &mut depth, w, row0, n_rows);
            }
        }
    });
    ids
}

/// The closest hit of camera ray `ray` given the pixel's `candidate` from
/// [`visible_triangles`]: the candidate's exact hit when the ray hits it, else the BVH's.
/// Also says whether the BVH was needed.
#[inline]
pub fn primary_hit(scene: &Scene, bvh: &Bvh, ray: &Ray, candidate: u32) -> (Option<Hit>, bool) {
    let verified = if candidate == NO_TRIANGLE { None } else { crate::bvh::intersect_triangle(scene, ray, candidate) };
    match verified {
        Some(hit) => (Some(hit), false),
        None => (bvh.closest_hit(ray), true),
    }
}

/// Writes `tri` into the band of `n_rows` rows starting at image row `row0`.
fn rasterise(
    tri: &ScreenTriangle,
    screen: &Screen,
    ids: &mut [u32],
    depth: &mut [f32],
    w: usize,
    row0: usize,
    n_rows: usize,
) {
    let [a, b, c] = tri.p;
    let area = (b - a).perp_dot(c - a);
    if area.abs() < 1e-12 || !area.is_finite() {
        return; // edge-on: the rays pass it by (the caller traces what is behind)
    }
    // Orient counter-clockwise in screen space (y down), so "inside" is E ≥ −margin·|edge|.
    let (b, c) = if area > 0.0 { (b, c) } else { (c, b) };
    let edges = [(b, c), (c, a), (a, b)];
    let margins = edges.map(|(p, q)| COVERAGE_MARGIN * (q - p).length());
    let (min, max) = (a.min(b).min(c), a.max(b).max(c));
    let x0 = (min.x - 0.5 - COVERAGE_MARGIN).ceil().max(0.0) as usize;
    let x1 = ((max.x - 0.5 + COVERAGE_MARGIN).floor().min(w as f32 - 1.0)).max(-1.0);
    let y0 = ((min.y - 0.5 - COVERAGE_MARGIN).ceil().max(row0 as f32)) as usize;
    let y1 = (max.y - 0.5 + COVERAGE_MARGIN).floor().min((row0 + n_rows) as f32 - 1.0);
    if x1 < x0 as f32 || y1 < y0 as f32 {
        return;
    }
    let (x1, y1) = (x1 as usize, y1 as usize);
    for y in y0..=y1 {
        let py = y as f32 + 0.5;
        let row = (y - row0) * w;
        // 1/z along the row: inv_z · (u, v, 1), v fixed.
        let v_term = tri.inv_z.y * ((screen.cy - py) / screen.sy) + tri.inv_z.z;
        for x in x0..=x1 {
            let p = Vec2::new(x as f32 + 0.5, py);
            // Edge functions: twice the signed areas of the sub-triangles opposite a, b, c.
            let e = edges.map(|(s, t)| (t - s).perp_dot(p - s));
            if e[0] < -margins[0] || e[1] < -margins[1] || e[2] < -margins[2] {
                continue;
            }
            let inv_z = tri.inv_z.x * ((p.x - screen.cx) / screen.sx) + v_term;
            let k = row + x;
            if inv_z > depth[k] {
                depth[k] = inv_z;
                ids[k] = tri.triangle;
            }
        }
    }
}

/// The most triangles clipping one triangle by five planes leaves (a polygon of up to
/// 3 + 5 vertices, as a fan).
const MAX_CLIPPED: usize = 6;

/// The parts of a triangle inside the view volume, as a fan of triangles.
#[derive(Clone, Copy, Default)]
struct Clipped {
    triangles: [[Vec3; 3]; MAX_CLIPPED],
    len: usize,
}

impl IntoIterator for Clipped {
    type Item = [Vec3; 3];
    type IntoIter = std::iter::Take<std::array::IntoIter<[Vec3; 3], MAX_CLIPPED>>;
    fn into_iter(self) -> Self::IntoIter {
        self.triangles.into_iter().take(self.len)
    }
}

/// Rasterising pays while the objects in view hold at most this many triangles per pixel;
/// past it, tracing every camera ray through the BVH is faster (its cost grows with the
/// pixels and only logarithmically with the triangles). Measured on the halls of
/// `cargo xtask bench scale` (`cargo xtask scale-one NAME primary DIR [--size N]`: every
/// object rasterised and each candidate verified, against every camera ray traced), ms: 0.73
/// triangles per pixel (191k at 512²) 26–31 / 46; 2.9 (765k at 512²) 33–48 / 44–51, (3.06M
/// at 1024²) 185–213 / 246–266; 11.7 (3.06M at 512²) 66–95 / 53–69, (765k at 256²) 24–27 /
/// 19–20 — the two meet near 4 per pixel. (Deciding per object, by the triangles per pixel
/// of its box on the screen, was tried: at a limit of 4 it traced 18% of hall-16's pixels
/// for 38 ms against 33 rasterised, at 16 it rasterised hall-64's nearer dragons for 62 ms
/// against 56 traced — no better than this one choice for the view.)
pub const MAX_RASTER_TRIANGLES_PER_PIXEL: f64 = 4.0;

/// Whether [`visible_triangles`] is worth its cost for a `width`×`height` view from
/// `camera`: the objects whose boxes meet the view hold at most
/// [`MAX_RASTER_TRIANGLES_PER_PIXEL`] triangles per pixel. Either way the hits are the ray
/// tracer's; only the time to find them differs.
pub fn rasterising_pays(scene: &Scene, camera: &Camera, width: u32, height: u32) -> bool {
    let objects = ViewSpace::new(scene, camera, width, height).objects_in_view(scene);
    let triangles: usize = objects.iter().map(|o| o.triangles.len()).sum();
    triangles as f64 <= MAX_RASTER_TRIANGLES_PER_PIXEL * (width as f64 * height as f64)
}

/// A camera's view space (x right, y up, z forward, from the eye), its scale in pixels and
/// its view volume.
struct ViewSpace {
    eye: Vec3,
    right: Vec3,
    up: Vec3,
    forward: Vec3,
    /// Pixels per unit of x/z and y/z.
    sx: f32,
    sy: f32,
    volume: ViewVolume,
}

impl ViewSpace {
    fn new(scene: &Scene, camera: &Camera, width: u32, height: u32) -> ViewSpace {
        let aspect = width as f32 / height as f32;
        let tan_half = (0.5 * camera.yfov).tan();
        let (sx, sy) = (0.5 * width as f32 / (tan_half * aspect), 0.5 * height as f32 / tan_half);
        let near = (scene.bounds().extent() * 1e-6).max(f32::MIN_POSITIVE);
        // The view frustum in view space, its sides widened by four pixels (the sample
        // offset moves the screen by up to half of one) so that coverage stays conservative.
        let volume =
            ViewVolume { near, tan_x: (0.5 * width as f32 + 4.0) / sx, tan_y: (0.5 * height as f32 + 4.0) / sy };
        ViewSpace { eye: camera.eye, right: camera.right(), up: camera.up, forward: camera.forward, sx, sy, volume }
    }

    fn to_view(&self, v: Vec3) -> Vec3 {
        let d = v - self.eye;
        Vec3::new(d.dot(self.right), d.dot(self.up), d.dot(self.forward))
    }

    /// The objects whose boxes do not lie wholly outside the view volume.
    fn objects_in_view<'a>(&self, scene: &'a Scene) -> Vec<&'a crate::Object> {
        let in_view = |o: &&crate::Object| {
            let (lo, hi) = (o.bounds.min, o.bounds.max);
            let corners: [Vec3; 8] = std::array::from_fn(|i| {
                self.to_view(Vec3::new(
                    if i & 1 == 0 { lo.x } else { hi.x },
                    if i & 2 == 0 { lo.y } else { hi.y },
                    if i & 4 == 0 { lo.z } else { hi.z },
                ))
            });
            !self.volume.outside(&corners)
        };
        scene.objects().iter().filter(in_view).collect()
    }
}

/// The view volume triangles are clipped to, in view space: in front of z = `near`, and
/// within the side planes |x| ≤ z · `tan_x`, |y| ≤ z · `tan_y` (a guard band a few pixels
/// wider than the image). Clipping to the sides keeps projected vertices near the screen:
/// a large triangle clipped only at a tiny near plane projects to coordinates of 10⁷ pixels
/// and more, where f32 edge functions round by more than the coverage margin.
#[derive(Clone, Copy)]
struct ViewVolume {
    near: f32,
    tan_x: f32,
    tan_y: f32,
}

impl ViewVolume {
    /// Whether the points `v` all lie outside one of the five planes (so does their hull).
    fn outside(&self, v: &[Vec3]) -> bool {
        v.iter().fold(u32::MAX, |shared, &p| shared & self.outcode(p)) != 0
    }

    /// The planes `p` lies outside of, a bit each (bit i: [`ViewVolume::inside`]'s distance
    /// i < 0): a triangle whose vertices share a bit lies outside that plane, one whose
    /// vertices have none is wholly inside.
    fn outcode(&self, p: Vec3) -> u32 {
        self.inside(p).iter().enumerate().fold(0, |code, (i, &d)| code | (((d < 0.0) as u32) << i))
    }

    /// Signed distances (≥ 0 inside) of `p` to the five planes.
    fn inside(&self, p: Vec3) -> [f32; 5] {
        [
            p.z - self.near,
            p.z * self.tan_x - p.x,
            p.z * self.tan_x + p.x,
            p.z * self.tan_y - p.y,
            p.z * self.tan_y + p.y,
        ]
    }

    /// The parts of the view-space triangle `v` inside the volume.
    fn clip(&self, v: [Vec3; 3]) -> Clipped {
        let d = v.map(|p| self.inside(p));
        if d.iter().all(|d| d.iter().all(|&x| x >= 0.0)) {
            let mut out = Clipped { len: 1, ..Clipped::default() };
            out.triangles[0] = v;
            return out;
        }
        // Sutherland–Hodgman, plane by plane.
        let (mut poly, mut n) = ([Vec3::ZERO; 3 + 5], 3);
        poly[..3].copy_from_slice(&v);
        for plane in 0..5 {
            let (mut next, mut m) = ([Vec3::ZERO; 3 + 5], 0);
            for i in 0..n {
                let (p, q) = (poly[i], poly[(i + 1) % n]);
                let (dp, dq) = (self.inside(p)[plane], self.inside(q)[plane]);
                if dp >= 0.0 {
                    next[m] = p;
                    m += 1;
                }
                if (dp >= 0.0) != (dq >= 0.0) {
                    let mut r = p + (q - p) * (dp / (dp - dq));
                    if plane == 0 {
                        r.z = self.near;
                    }
                    next[m] = r;
                    m += 1;
                }
            }
            (poly, n) = (next, m);
            if n < 3 {
                return Clipped::default();
            }
        }
        let mut out = Clipped { len: n - 2, ..Clipped::default() };
        for i in 1..n - 1 {
            out.triangles[i - 1] = [poly[0], poly[i], poly[i + 1]];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rasterising pays for the dragon's 48k triangles at 512² (0.2 per pixel), not at 64²
    /// (12 per pixel), nor when the camera looks past the dragon at the walls only: the
    /// count is of the objects in view.
    #[test]
    fn rasterising_pays_while_triangles_per_pixel_are_few() {
        let scene = crate::builtin_scene("cornell-dragon").unwrap();
        let camera = scene.cameras[0].clone();
        assert!(rasterising_pays(&scene, &camera, 512, 512));
        assert!(!rasterising_pays(&scene, &camera, 64, 64));
        // Looking up from the floor's corner at the ceiling: the dragon is below the view.
        let up = Camera::look_at("up", Vec3::new(0.01, 0.01, 0.01), Vec3::new(0.02, 1.0, 0.02), Vec3::X, 0.3).unwrap();
        let in_view = ViewSpace::new(&scene, &up, 64, 64).objects_in_view(&scene);
        let dragon = scene.find_object("dragon").unwrap();
        assert!(in_view.iter().all(|o| !std::ptr::eq(*o, &scene.objects()[dragon])));
        assert!(rasterising_pays(&scene, &up, 64, 64));
    }

    /// The hits found through the rasteriser are the ray tracer's: same distance at every
    /// pixel (the triangle may differ only where the ray meets a shared edge or where two
    /// surfaces coincide), and the BVH is needed for few pixels.
    #[test]
    fn primary_hits_equal_the_ray_tracers() {
        for name in ["cornell-spheres", "cornell-dragon"] {
            primary_hits_equal_the_ray_tracers_in(name);
        }
    }

    /// A ceiling 10 m wide and light panels 5 mm under it, seen from across the room: the
    /// panels' pixels must show the panels (interpolated 1/z of the ceiling clipped at the
    /// near plane once lost them to the ceiling).
    #[test]
    fn a_panel_just_under_a_far_ceiling_is_in_front() {
        use crate::{Material, NonFinitePolicy, SceneParts};
        let mut parts = SceneParts { materials: vec![Material::diffuse("w", Vec3::splat(0.7))], ..Default::default() };
        let mut quad = |c: Vec3, half: f32| {
            let base = parts.positions.len() as u32;
            parts.positions.extend([
                c + Vec3::new(-half, 0.0, -half),
                c + Vec3::new(half, 0.0, -half),
                c + Vec3::new(half, 0.0, half),
                c + Vec3::new(-half, 0.0, half),
            ]);
            parts.triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
            parts.material_ids.extend([0, 0]);
        };
        quad(Vec3::new(5.0, 1.2, 5.0), 5.0);
        for i in 0..4 {
            for j in 0..4 {
                quad(Vec3::new(1.2 + 2.4 * i as f32, 1.195, 1.2 + 2.4 * j as f32), 0.1);
            }
        }
        let scene = Scene::from_parts(parts, NonFinitePolicy::Reject).unwrap().0;
        let camera =
            Camera::look_at("hall", Vec3::new(5.0, 0.66, 0.05), Vec3::new(5.0, 0.2, 5.0), Vec3::Y, 1.05).unwrap();
        primary_hits_equal_the_ray_tracers_for(&scene, "ceiling", &[camera]);
    }

    fn primary_hits_equal_the_ray_tracers_in(name: &str) {
        let scene = crate::builtin_scene(name).unwrap();
        let cameras = [
            scene.cameras[0].clone(),
            Camera::look_at("inside", Vec3::new(0.1, 0.1, 0.2), Vec3::new(0.4, 0.3, 0.5), Vec3::Y, 1.4).unwrap(),
            // Grazing the floor from just above it, the dragon in front.
            Camera::look_at("grazing", Vec3::new(0.05, 0.002, 0.5), Vec3::new(0.5, 0.01, 0.3), Vec3::Y, 1.2).unwrap(),
            // Narrow, into a corner: most objects lie outside the view, some behind it.
            Camera::look_at("corner", Vec3::new(0.3, 0.25, 0.3), Vec3::new(0.0, 0.0, 0.56), Vec3::Y, 0.4).unwrap(),
        ];
        primary_hits_equal_the_ray_tracers_for(&scene, name, &cameras);
    }

    fn primary_hits_equal_the_ray_tracers_for(scene: &Scene, name: &str, cameras: &[Camera]) {
        let bvh = Bvh::build(scene);
        // Pixel centres, and sub-pixel points of a jittered sub-frame.
        let offsets = [Vec2::splat(0.5), Vec2::new(0.0, 0.0), Vec2::new(0.9, 0.15)];
        for (k, (camera, offset)) in cameras.iter().flat_map(|c| offsets.iter().map(move |o| (c, *o))).enumerate() {
            let (w, h) = (160, 120);
            let ids = visible_triangles_at(scene, camera, w, h, offset);
            let plane = camera.image_plane(w as f32 / h as f32);
            let (mut rejected, mut cracks, mut other_triangle) = (0, 0, 0);
            for y in 0..h {
                for x in 0..w {
                    let ndc = Vec2::new((x as f32 + offset.x) / w as f32, (y as f32 + offset.y) / h as f32);
                    let ray = Ray::new(camera.eye, plane.direction(ndc), f32::INFINITY);
                    let candidate = ids[(y * w + x) as usize];
                    let (hit, traced) = primary_hit(scene, &bvh, &ray, candidate);
                    let reference = bvh.closest_hit(&ray);
                    rejected += (traced && candidate != NO_TRIANGLE) as usize;
                    cracks += (candidate == NO_TRIANGLE && reference.is_some()) as usize;
                    match (hit, reference) {
                        (None, None) => {}
                        (Some(a), Some(b)) => {
                            assert!(
                                (a.t - b.t).abs() <= 1e-5 * b.t,
                                "view {k}, pixel ({x}, {y}): t = {} through the rasteriser, {} traced",
                                a.t,
                                b.t
                            );
                            other_triangle += (a.triangle != b.triangle) as usize;
                        }
                        (a, b) => {
                            panic!("{name} view {k}, pixel ({x}, {y}): {a:?} through the rasteriser, {b:?} traced")
                        }
                    }
                }
            }
            // The BVH is needed where the candidate is not hit (near edges) and where no
            // triangle is a candidate, which is only where the ray meets nothing (before
            // triangles were clipped to the view's sides, 19 pixels of the grazing view and
            // 32 of the corner view lost their candidate).
            assert!(rejected * 500 < (w * h) as usize, "view {k}: {rejected} of {} candidates rejected", w * h);
            assert!(cracks == 0, "{name} view {k}: {cracks} pixels without a candidate see a surface");
            assert!(
                other_triangle * 100 < (w * h) as usize,
                "view {k}: {other_triangle} pixels hit another triangle at the same distance"
            );
        }
    }

    #[test]
    fn clipping_keeps_what_is_in_front() {
        let volume = ViewVolume { near: 0.5, tan_x: 10.0, tan_y: 10.0 };
        let v = [Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 0.0, -1.0), Vec3::new(0.0, 1.0, -1.0)];
        let parts: Vec<[Vec3; 3]> = volume.clip(v).into_iter().collect();
        assert_eq!(parts.len(), 1);
        assert!(parts[0].iter().all(|p| p.z >= 0.5 - 1e-6));
        let v = [Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 0.0, 1.0), Vec3::new(0.0, 1.0, -1.0)];
        let parts: Vec<[Vec3; 3]> = volume.clip(v).into_iter().collect();
        assert_eq!(parts.len(), 2);
        assert!(parts.iter().flatten().all(|p| p.z >= 0.5 - 1e-6));
        assert_eq!(volume.clip(v.map(|p| p - Vec3::Z * 3.0)).into_iter().count(), 0);
    }

    /// A triangle far larger than the view keeps only what the view sees: its parts'
    /// vertices lie on or inside the side planes, and their area is the view's cross-section.
    #[test]
    fn clipping_to_the_sides_bounds_the_projection() {
        let volume = ViewVolume { near: 1e-6, tan_x: 0.5, tan_y: 0.5 };
        let huge = [Vec3::new(-1e4, -1.0, 1e-3), Vec3::new(1e4, -1.0, 1e-3), Vec3::new(0.0, -1.0, 1e4)];
        let parts: Vec<[Vec3; 3]> = volume.clip(huge).into_iter().collect();
        assert!(!parts.is_empty());
        for p in parts.iter().flatten() {
            // Within rounding of inputs 10⁴ large.
            assert!(p.x.abs() <= p.z * 0.5 * 1.001 + 1e-3 && p.y.abs() <= p.z * 0.5 * 1.001 + 1e-3, "{p}");
        }
    }
}
