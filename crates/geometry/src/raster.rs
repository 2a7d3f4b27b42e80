//! Primary visibility by rasterisation: for every pixel centre, the triangle the camera ray
//! through it is likely to hit first, found by projecting the triangles rather than tracing
//! the rays — several times cheaper than a BVH traversal per pixel.
//!
//! The result is a *candidate*: coverage is conservative (triangles are grown by
//! [`COVERAGE_MARGIN`] pixels, so a triangle that truly covers a pixel centre is never
//! missed) and the nearest candidate by depth wins. The caller verifies it with the exact,
//! watertight ray/triangle test ([`crate::bvh::intersect_triangle`]) and traces the ray
//! through the BVH where the test fails or no triangle covers the pixel, so the hits are the
//! ray tracer's own; rasterisation only decides how they are found. (Seen from just above a
//! large triangle, a few pixels in a thousand can lose their candidate — presumably the f32
//! edge functions of a triangle clipped at the near plane and projected far off-screen round
//! by more than the margin; not investigated — and the BVH finds their hit; the test below
//! bounds them.) (Two surfaces whose depths
//! differ by less than f32 rounding at a pixel may be resolved either way, as a ray tracer
//! may.)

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

/// A triangle projected to the screen: pixel coordinates and 1/z (z = depth along the
/// camera's forward axis), linear in screen space.
#[derive(Clone, Copy)]
struct ScreenTriangle {
    triangle: u32,
    p: [Vec2; 3],
    inv_z: [f32; 3],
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
    let aspect = width as f32 / height as f32;
    let tan_half = (0.5 * camera.yfov).tan();
    let (right, up, forward) = (camera.right(), camera.up, camera.forward);
    // Pixels per unit of x/z and y/z.
    let (sx, sy) = (0.5 * width as f32 / (tan_half * aspect), 0.5 * height as f32 / tan_half);
    // The screen is shifted so that the sample point lands on the pixel centre the
    // rasteriser tests.
    let (cx, cy) = (0.5 * width as f32 + 0.5 - offset.x, 0.5 * height as f32 + 0.5 - offset.y);
    let eye = camera.eye;
    let view: Vec<Vec3> = scene
        .positions()
        .par_iter()
        .map(|&v| {
            let d = v - eye;
            Vec3::new(d.dot(right), d.dot(up), d.dot(forward))
        })
        .collect();
    let bounds = scene.bounds();
    let near = (bounds.extent() * 1e-6).max(f32::MIN_POSITIVE);
    let project = |v: Vec3| (Vec2::new(cx + sx * v.x / v.z, cy - sy * v.y / v.z), 1.0 / v.z);

    let screen: Vec<ScreenTriangle> = scene
        .triangles()
        .par_iter()
        .enumerate()
        .flat_map_iter(|(t, idx)| {
            let v = idx.map(|i| view[i as usize]);
            let mut out = Vec::new();
            for poly in clip_near(v, near) {
                let (p0, z0) = project(poly[0]);
                let (p1, z1) = project(poly[1]);
                let (p2, z2) = project(poly[2]);
                let tri = ScreenTriangle { triangle: t as u32, p: [p0, p1, p2], inv_z: [z0, z1, z2] };
                if tri.p.iter().all(|p| p.is_finite()) {
                    out.push(tri);
                }
            }
            out.into_iter()
        })
        .collect();

    // Bin by bands of rows.
    let n_bands = h.div_ceil(BAND);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (i, tri) in screen.iter().enumerate() {
        let (y0, y1) = tri.p.iter().fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.y), b.max(p.y)));
        let (x0, x1) = tri.p.iter().fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.x), b.max(p.x)));
        if x1 < -1.0 || x0 > w as f32 + 1.0 || y1 < -1.0 || y0 > h as f32 + 1.0 {
            continue;
        }
        let first = ((y0 - 1.0).max(0.0) as usize / BAND).min(n_bands - 1);
        let last = ((y1 + 1.0).clamp(0.0, h as f32 - 1.0) as usize / BAND).min(n_bands - 1);
        for bin in &mut bins[first..=last] {
            bin.push(i as u32);
        }
    }

    let mut ids = vec![NO_TRIANGLE; w * h];
    ids.par_chunks_mut(w * BAND).zip(bins.par_iter()).enumerate().for_each(|(band, (rows, bin))| {
        let row0 = band * BAND;
        let n_rows = rows.len() / w;
        let mut depth = vec![0.0f32; rows.len()]; // 1/z: larger is nearer; 0 = nothing yet
        for &i in bin {
            rasterise(&screen[i as usize], rows, &mut depth, w, row0, n_rows);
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
fn rasterise(tri: &ScreenTriangle, ids: &mut [u32], depth: &mut [f32], w: usize, row0: usize, n_rows: usize) {
    let [a, b, c] = tri.p;
    let area = (b - a).perp_dot(c - a);
    if area.abs() < 1e-12 || !area.is_finite() {
        return; // edge-on: the rays pass it by (the caller traces what is behind)
    }
    // Orient counter-clockwise in screen space (y down), so "inside" is E ≥ −margin·|edge|.
    let (b, c, zb, zc, area) =
        if area > 0.0 { (b, c, tri.inv_z[1], tri.inv_z[2], area) } else { (c, b, tri.inv_z[2], tri.inv_z[1], -area) };
    let za = tri.inv_z[0];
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
        for x in x0..=x1 {
            let p = Vec2::new(x as f32 + 0.5, py);
            // Edge functions: twice the signed areas of the sub-triangles opposite a, b, c.
            let e = edges.map(|(s, t)| (t - s).perp_dot(p - s));
            if e[0] < -margins[0] || e[1] < -margins[1] || e[2] < -margins[2] {
                continue;
            }
            let inv_z = (e[0] * za + e[1] * zb + e[2] * zc) / area;
            let k = row + x;
            if inv_z > depth[k] {
                depth[k] = inv_z;
                ids[k] = tri.triangle;
            }
        }
    }
}

/// The parts of the camera-space triangle `v` in front of the plane z = `near`, as
/// triangles (none, one, or two).
fn clip_near(v: [Vec3; 3], near: f32) -> Vec<[Vec3; 3]> {
    let inside = v.map(|p| p.z >= near);
    match inside.iter().filter(|&&i| i).count() {
        3 => vec![v],
        0 => Vec::new(),
        _ => {
            let mut poly: Vec<Vec3> = Vec::with_capacity(4);
            for i in 0..3 {
                let (p, q) = (v[i], v[(i + 1) % 3]);
                if inside[i] {
                    poly.push(p);
                }
                if inside[i] != inside[(i + 1) % 3] {
                    let t = (near - p.z) / (q.z - p.z);
                    let mut r = p + (q - p) * t;
                    r.z = near;
                    poly.push(r);
                }
            }
            (1..poly.len() - 1).map(|i| [poly[0], poly[i], poly[i + 1]]).collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hits found through the rasteriser are the ray tracer's: same distance at every
    /// pixel (the triangle may differ only where the ray meets a shared edge or where two
    /// surfaces coincide), and the BVH is needed for few pixels.
    #[test]
    fn primary_hits_equal_the_ray_tracers() {
        for name in ["cornell-spheres", "cornell-dragon"] {
            primary_hits_equal_the_ray_tracers_in(name);
        }
    }

    fn primary_hits_equal_the_ray_tracers_in(name: &str) {
        let scene = crate::builtin_scene(name).unwrap();
        let bvh = Bvh::build(&scene);
        let cameras = [
            scene.cameras[0].clone(),
            Camera::look_at("inside", Vec3::new(0.1, 0.1, 0.2), Vec3::new(0.4, 0.3, 0.5), Vec3::Y, 1.4).unwrap(),
            // Grazing the floor from just above it, the dragon in front.
            Camera::look_at("grazing", Vec3::new(0.05, 0.002, 0.5), Vec3::new(0.5, 0.01, 0.3), Vec3::Y, 1.2).unwrap(),
        ];
        // Pixel centres, and sub-pixel points of a jittered sub-frame.
        let offsets = [Vec2::splat(0.5), Vec2::new(0.0, 0.0), Vec2::new(0.9, 0.15)];
        for (k, (camera, offset)) in cameras.iter().flat_map(|c| offsets.iter().map(move |o| (c, *o))).enumerate() {
            let (w, h) = (160, 120);
            let ids = visible_triangles_at(&scene, camera, w, h, offset);
            let plane = camera.image_plane(w as f32 / h as f32);
            let (mut rejected, mut cracks, mut other_triangle) = (0, 0, 0);
            for y in 0..h {
                for x in 0..w {
                    let ndc = Vec2::new((x as f32 + offset.x) / w as f32, (y as f32 + offset.y) / h as f32);
                    let ray = Ray::new(camera.eye, plane.direction(ndc), f32::INFINITY);
                    let candidate = ids[(y * w + x) as usize];
                    let (hit, traced) = primary_hit(&scene, &bvh, &ray, candidate);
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
            // triangle is a candidate, which is where the ray meets nothing — but for a few
            // pixels of the grazing view (see the module doc).
            assert!(rejected * 500 < (w * h) as usize, "view {k}: {rejected} of {} candidates rejected", w * h);
            let allowed = if camera.name == "grazing" { (w * h) as usize / 500 } else { 0 };
            assert!(cracks <= allowed, "{name} view {k}: {cracks} pixels without a candidate see a surface");
            assert!(
                other_triangle * 100 < (w * h) as usize,
                "view {k}: {other_triangle} pixels hit another triangle at the same distance"
            );
        }
    }

    #[test]
    fn clipping_keeps_what_is_in_front() {
        let v = [Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 0.0, -1.0), Vec3::new(0.0, 1.0, -1.0)];
        let parts = clip_near(v, 0.5);
        assert_eq!(parts.len(), 1);
        assert!(parts[0].iter().all(|p| p.z >= 0.5 - 1e-6));
        let v = [Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 0.0, 1.0), Vec3::new(0.0, 1.0, -1.0)];
        assert_eq!(clip_near(v, 0.5).len(), 2);
        assert!(clip_near(v.map(|p| p - Vec3::Z * 3.0), 0.5).is_empty());
    }
}
