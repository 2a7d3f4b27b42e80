//! The cache end to end within the crate: the relight identity, interpolation at a cache
//! point, determinism across thread counts, the baked file and its error paths.

use cache::{BakeParams, Cache, HitLookup, Lighting, file};
use geometry::{Bvh, Light, LightKind, Scene};
use glam::Vec3;
use photons::{PhotonMap, PhotonParams};
use proptest::prelude::{ProptestConfig, prop_assert, proptest};
use std::sync::OnceLock;

fn scene_with_point_light(position: Vec3) -> Scene {
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    scene
        .add_light(Light { name: "key".into(), intensity: Vec3::splat(0.3), kind: LightKind::Point { position } })
        .expect("a valid light");
    scene
}

struct Fixture {
    scene: Scene,
    bvh: Bvh,
    cache: Cache,
}

/// One preview bake of scene a shared by the tests (the bake is deterministic).
fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let scene = scene_with_point_light(Vec3::new(0.4, 0.45, 0.2));
        let bvh = Bvh::build(&scene);
        let cache = Cache::bake(&scene, &bvh, &BakeParams::preview(), &|_, _, _| {}).unwrap();
        Fixture { scene, bvh, cache }
    })
}

/// A site in a corner of scene a's floor, which a sparse cache typically leaves uncovered.
fn corner_site() -> cache::GatherSite {
    cache::GatherSite {
        position: Vec3::new(0.001, 0.001, 0.3),
        geometric_normal: Vec3::Y,
        shading_normal: Vec3::Y,
        triangle: 0,
    }
}

fn photon_map(scene: &Scene, bvh: &Bvh) -> PhotonMap {
    PhotonMap::build(scene, scene.lights(), bvh, &PhotonParams { emitted: 20_000, ..Default::default() }).unwrap()
}

#[test]
fn bake_is_sane() {
    let f = fixture();
    let c = &f.cache;
    assert!(c.n_points() > 200, "{} points", c.n_points());
    assert_eq!(c.hits().len(), c.n_points() * 64);
    assert!(c.report.holes_fraction < 0.01, "holes {}", c.report.holes_fraction);
    assert!(c.report.holes_fraction <= c.report.holes_before_fill);
    let r_min = c.params().r_min_fraction * c.extent;
    let lowest = if c.params().local_clamps { r_min / cache::placement::FEATURE_RANGE } else { r_min };
    for p in c.points() {
        assert!(p.r0 >= lowest * 0.999 && p.r0 <= c.params().r_max_fraction * c.extent * 1.001);
        assert!(p.normal().is_normalized());
    }
    // Inside a closed-but-for-the-front box most gather rays hit something.
    let misses = c.hits().iter().filter(|h| h.is_miss()).count();
    assert!(misses < c.hits().len() / 4, "{misses} misses");
}

/// Neighbour clamping: every baked R_k is exactly the smallest of the points' gathered radii
/// plus their distance (brute force over all pairs), no radius grows, and the points are
/// denser than the same bake without it — most of all where R_k is small (contacts,
/// corners). Points added at render time keep their gathered radius and their neighbours
/// theirs.
#[test]
fn baked_radii_are_clamped_to_the_neighbours() {
    let f = fixture();
    let c = &f.cache;
    assert!(c.params().neighbour_clamping);
    assert_eq!(c.clamped_points(), c.n_points());
    let points = c.points();
    let mut lowered = 0;
    for p in points {
        let expected =
            points.iter().map(|q| q.r_gathered + (p.position() - q.position()).length()).fold(p.r_gathered, f32::min);
        assert_eq!(p.r0, expected);
        lowered += (p.r0 < p.r_gathered) as usize;
    }
    assert!(lowered * 5 > points.len(), "{lowered} of {} radii lowered", points.len());
    let plain = Cache::bake(
        &f.scene,
        &f.bvh,
        &BakeParams { neighbour_clamping: false, ..BakeParams::preview() },
        &|_, _, _| {},
    )
    .unwrap();
    assert!(plain.points().iter().all(|p| p.r0 == p.r_gathered));
    assert!(c.n_points() as f64 > 1.2 * plain.n_points() as f64, "{} against {}", c.n_points(), plain.n_points());

    let mut grown = c.clone();
    let site = corner_site();
    grown.add_points(&f.scene, &f.bvh, &[site], usize::MAX);
    assert!(grown.n_points() > c.n_points());
    assert_eq!(&grown.points()[..c.n_points()], points, "no radius changes at render time");
    assert!(grown.points()[c.n_points()..].iter().all(|p| p.r0 == p.r_gathered));
    assert_eq!(grown.clamped_points(), c.n_points());
}

/// The relight identity: the cache relit from its hit records under moved lights equals a
/// cache whose gather rays were traced again, lit by the same photon map — bit for bit.
#[test]
fn relit_cache_equals_freshly_gathered_cache() {
    let f = fixture();
    let map_before = photon_map(&f.scene, &f.bvh);
    let mut lighting = Lighting::new(&f.cache);
    lighting.relight_all(&f.cache, &f.scene, &map_before);
    let before = lighting.clone();

    // Move the light, rebuild the photon map, relight lazily.
    let moved = f.scene.clone().with_lights(
        f.scene
            .lights()
            .with_changed(0, |l| l.kind = LightKind::Point { position: Vec3::new(0.15, 0.3, 0.4) })
            .unwrap(),
    );
    let map_after = photon_map(&moved, &f.bvh);
    lighting.invalidate();
    assert_eq!(lighting.n_fresh(), 0);
    lighting.relight_all(&f.cache, &moved, &map_after);

    let fresh = f.cache.regather(&moved, &f.bvh);
    assert_eq!(fresh.hits(), f.cache.hits(), "re-traced gather rays hit the same points");
    assert_eq!(fresh.samples(), f.cache.samples());
    let mut fresh_lighting = Lighting::new(&fresh);
    fresh_lighting.relight_all(&fresh, &moved, &map_after);
    let mut changed = 0;
    for k in 0..f.cache.n_points() as u32 {
        assert_eq!(lighting.irradiance(k), fresh_lighting.irradiance(k), "point {k}");
        assert_eq!(lighting.rotation(k), fresh_lighting.rotation(k), "point {k}'s rotational gradient");
        assert_eq!(lighting.translation(k), fresh_lighting.translation(k), "point {k}'s translational gradient");
        changed += (lighting.irradiance(k) != before.irradiance(k)) as usize;
    }
    // The light did move: most points changed.
    assert!(changed > f.cache.n_points() / 2, "{changed} of {} changed", f.cache.n_points());
}

/// Relighting a subset leaves the others stale, and equals relighting everything.
#[test]
fn lazy_relight_touches_only_what_is_asked() {
    let f = fixture();
    let map = photon_map(&f.scene, &f.bvh);
    let mut all = Lighting::new(&f.cache);
    all.relight_all(&f.cache, &f.scene, &map);
    let mut some = Lighting::new(&f.cache);
    let subset: Vec<u32> = (0..f.cache.n_points() as u32).step_by(7).collect();
    let stats = some.relight(&f.cache, &f.scene, &map, &[subset.clone(), subset.clone()].concat());
    assert_eq!(stats.points_relit, subset.len());
    assert!(stats.samples_estimated < f.cache.samples().len());
    for k in 0..f.cache.n_points() as u32 {
        assert_eq!(some.is_fresh(k), k % 7 == 0);
        if k % 7 == 0 {
            assert_eq!(some.irradiance(k), all.irradiance(k));
        }
    }
    // Asking again relights nothing.
    assert_eq!(some.relight(&f.cache, &f.scene, &map, &subset).points_relit, 0);
    // A stale usable point makes interpolation refuse (the renderer relights first).
    let p = f.cache.points()[1];
    assert!(
        some.is_fresh(1) || f.cache.interpolate(&some, p.position(), p.normal(), f.cache.params().a_render).is_none()
    );
}

#[test]
fn interpolation_at_a_cache_point_returns_its_irradiance() {
    let f = fixture();
    let map = photon_map(&f.scene, &f.bvh);
    let mut lighting = Lighting::new(&f.cache);
    lighting.relight_all(&f.cache, &f.scene, &map);
    for k in (0..f.cache.n_points() as u32).step_by(13) {
        let p = f.cache.points()[k as usize];
        let e = f
            .cache
            .interpolate(&lighting, p.position(), p.normal(), f.cache.params().a_render)
            .expect("a cache point is usable at itself");
        let own = lighting.irradiance(k);
        assert!(
            (e.irradiance - own).abs().max_element() <= 1e-4 * own.max_element().max(1e-6),
            "point {k}: {} vs {own}",
            e.irradiance
        );
    }
}

/// Samples (the default) against the direct density estimate at every hit: close.
#[test]
fn sample_lookup_is_close_to_direct_lookup() {
    let f = fixture();
    let map = photon_map(&f.scene, &f.bvh);
    let mut samples = Lighting::new(&f.cache);
    samples.relight_all(&f.cache, &f.scene, &map);
    let mut direct = Lighting::new(&f.cache);
    direct.lookup = HitLookup::Direct;
    direct.relight_all(&f.cache, &f.scene, &map);
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for k in 0..f.cache.n_points() as u32 {
        num += (samples.irradiance(k) - direct.irradiance(k)).abs().element_sum() as f64;
        den += direct.irradiance(k).element_sum() as f64;
    }
    let relative = num / den;
    assert!(relative < 0.05, "mean relative difference {relative}");
}

#[test]
fn bake_is_identical_for_one_and_two_threads() {
    let scene = scene_with_point_light(Vec3::splat(0.3));
    let bvh = Bvh::build(&scene);
    let params = BakeParams { seed_rays: 256, coverage_samples: 1000, ..BakeParams::preview() };
    let bake = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| Cache::bake(&scene, &bvh, &params, &|_, _, _| {}).unwrap())
    };
    let (one, two) = (bake(1), bake(2));
    assert_eq!(one.points(), two.points());
    assert_eq!(one.hits(), two.hits());
    assert_eq!(one.samples(), two.samples());
    assert_eq!(one.index(), two.index());
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("relume-cache-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn file_round_trip() {
    let f = fixture();
    let dir = temp_dir("round-trip");
    let path = dir.join("a.relume");
    let bytes = file::save(&f.cache, &f.scene, &path).unwrap();
    assert_eq!(std::fs::metadata(&path).unwrap().len(), bytes);
    let loaded = file::load(&path, &f.scene).unwrap();
    assert_eq!(loaded.points(), f.cache.points());
    assert_eq!(loaded.hits(), f.cache.hits());
    assert_eq!(loaded.samples(), f.cache.samples());
    assert_eq!(loaded.index(), f.cache.index());
    assert_eq!(loaded.params(), f.cache.params());
    assert_eq!(loaded.report, f.cache.report);
    let info = file::info(&path).unwrap();
    assert_eq!(info.n_points, f.cache.n_points() as u64);
    assert_eq!(info.fingerprint, f.scene.fingerprint());
    // Lights are not part of the bake: the same file loads for moved lights.
    let moved = f.scene.clone().with_lights(geometry::Lights::none());
    assert!(file::load(&path, &moved).is_ok());
    // A cache grown at render time keeps how many of its points are clamped.
    let mut grown = f.cache.clone();
    let site = corner_site();
    grown.add_points(&f.scene, &f.bvh, &[site], usize::MAX);
    file::save(&grown, &f.scene, &path).unwrap();
    let loaded = file::load(&path, &f.scene).unwrap();
    assert_eq!((loaded.points(), loaded.clamped_points()), (grown.points(), f.cache.n_points()));
    // Samples at finer levels (cubes of 8% of the extent, coarse against the spheres) keep
    // their levels, and a cache point added after loading reads them as before saving.
    let params = BakeParams { sample_spacing_fraction: 0.08, ..BakeParams::preview() };
    let mut levelled = Cache::bake(&f.scene, &f.bvh, &params, &|_, _, _| {}).unwrap();
    assert!(levelled.samples().iter().any(|s| s.level > 0));
    file::save(&levelled, &f.scene, &path).unwrap();
    let mut loaded = file::load(&path, &f.scene).unwrap();
    assert_eq!(loaded.samples(), levelled.samples());
    levelled.add_points(&f.scene, &f.bvh, &[site], usize::MAX);
    loaded.add_points(&f.scene, &f.bvh, &[site], usize::MAX);
    assert!(loaded.hits() == levelled.hits() && loaded.samples() == levelled.samples());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn file_errors_are_clear() {
    let f = fixture();
    let bytes = file::to_bytes(&f.cache, f.scene.n_triangles());
    let message =
        |b: &[u8], scene: &Scene| file::load_bytes(b, "x.relume", scene).expect_err("must not load").to_string();
    assert!(message(b"hello, world, not a cache at all", &f.scene).contains("not a relume cache"));
    let mut v = bytes.clone();
    v[8] = 9;
    assert!(message(&v, &f.scene).contains("version 9"));
    assert!(message(&bytes[..bytes.len() / 2], &f.scene).contains("checksum"));
    assert!(message(&bytes[..10], &f.scene).contains("truncated"));
    let other = geometry::builtin_scene("cornell-dragon").unwrap();
    let m = message(&bytes, &other);
    assert!(m.contains("baked for another scene") && m.contains("x.relume"), "{m}");
    // A missing file names its path.
    let m = file::load(std::path::Path::new("/nonexistent/x.relume"), &f.scene).err().unwrap().to_string();
    assert!(m.contains("/nonexistent/x.relume"), "{m}");
    // An unwritable path: an error, and nothing left behind.
    assert!(file::save(&f.cache, &f.scene, std::path::Path::new("/nonexistent/dir/x.relume")).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Random truncations and bit flips of a valid file never panic and never load.
    #[test]
    fn damaged_files_never_load(cut in 0.0f64..1.0, flip in 0.0f64..1.0, bit in 0u8..8, truncate in proptest::bool::ANY) {
        let f = fixture();
        static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
        let bytes = BYTES.get_or_init(|| file::to_bytes(&f.cache, f.scene.n_triangles()));
        let damaged: Vec<u8> = if truncate {
            bytes[..(cut * bytes.len() as f64) as usize].to_vec()
        } else {
            let mut v = bytes.clone();
            let i = ((flip * v.len() as f64) as usize).min(v.len() - 1);
            v[i] ^= 1 << bit;
            v
        };
        prop_assert!(file::load_bytes(&damaged, "damaged.relume", &f.scene).is_err());
    }
}

#[test]
fn ward_baseline_covers_its_view() {
    let f = fixture();
    let camera = &f.scene.cameras[0];
    let size = 48u32;
    let sites: Vec<cache::GatherSite> = (0..size * size)
        .filter_map(|i| {
            let ndc = glam::Vec2::new(((i % size) as f32 + 0.5) / size as f32, ((i / size) as f32 + 0.5) / size as f32);
            let ray = geometry::Ray::new(camera.eye, camera.direction(ndc, 1.0), f32::INFINITY);
            let hit = f.bvh.closest_hit(&ray)?;
            cache::placement::candidate_site(&f.scene, hit.triangle, hit.b1, hit.b2, ray.direction)
        })
        .collect();
    let ward = Cache::ward_screen_space(&f.scene, &f.bvh, &BakeParams::preview(), &sites);
    assert!(ward.n_points() > 10);
    let uncovered = sites.iter().filter(|s| {
        let mut found = false;
        ward.for_each_usable(s.position, s.shading_normal, ward.params().a_render, |_, _| found = true);
        !found
    });
    assert_eq!(uncovered.count(), 0, "every visible point of the view is covered");
}

#[test]
fn render_time_hole_filling_adds_usable_points() {
    let f = fixture();
    let mut cache = f.cache.clone();
    // After adding points at the corner site, it is usable.
    let site = corner_site();
    let before = cache.n_points();
    let added = cache.add_points(&f.scene, &f.bvh, &[site], usize::MAX).added;
    let mut found = false;
    cache.for_each_usable(site.position, site.shading_normal, cache.params().a_render, |_, _| found = true);
    assert!(found);
    assert_eq!(cache.n_points(), before + added);
    assert_eq!(cache.hits().len(), cache.n_points() * 64);
    // Lighting grows to the new points and relights them.
    let map = photon_map(&f.scene, &f.bvh);
    let mut lighting = Lighting::new(&f.cache);
    lighting.grow(&cache);
    lighting.relight_all(&cache, &f.scene, &map);
    assert!(cache.interpolate(&lighting, site.position, site.shading_normal, cache.params().a_render).is_some());
}

/// Many hole sites at once (a view of surfaces a sparse cache hardly covers): every site
/// ends covered, the gathers stay close to the points they add (not one per site), the
/// result does not depend on the thread count, and a budget stops the filling there.
#[test]
fn hole_filling_covers_every_site_with_few_gathers() {
    let f = fixture();
    let sites = cache::placement::area_samples(&f.scene, 4000, 5);
    let sparse = Cache::ward_screen_space(&f.scene, &f.bvh, &BakeParams::preview(), &sites[..3]);
    let fill_with = |threads: usize, budget: usize| {
        let mut cache = sparse.clone();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let fill = pool.install(|| cache.add_points(&f.scene, &f.bvh, &sites, budget));
        (cache, fill)
    };
    let (cache, fill) = fill_with(2, usize::MAX);
    assert_eq!(cache.n_points(), sparse.n_points() + fill.added);
    let uncovered = sites.iter().filter(|s| {
        let mut found = false;
        cache.for_each_usable(s.position, s.shading_normal, cache.params().a_render, |_, _| found = true);
        !found
    });
    assert_eq!(uncovered.count(), 0);
    assert!(fill.added > 50 && fill.added < sites.len() / 2, "{fill:?}");
    assert!(fill.gathered < 2 * fill.added, "{fill:?}: gathers wasted on sites covered by then");
    let (one_thread, fill_1) = fill_with(1, usize::MAX);
    assert_eq!(fill_1, fill);
    assert_eq!(one_thread.points(), cache.points());
    assert_eq!(one_thread.hits(), cache.hits());
    let (_, budgeted) = fill_with(2, 40);
    assert_eq!(budgeted.added, 40);
}

/// The candidate index and the four-wide Ward test find exactly the points a brute-force
/// scan of every cache point with `usable_weight` finds, with the same weights.
#[test]
fn index_lookup_equals_brute_force() {
    let f = fixture();
    let c = &f.cache;
    let sites = cache::placement::area_samples(&f.scene, 3000, 77);
    for a in [c.params().a_pre, c.params().a_render] {
        for site in &sites {
            let mut found: Vec<(u32, f32)> = Vec::new();
            c.for_each_usable(site.position, site.shading_normal, a, |k, w| found.push((k, w)));
            found.sort_by_key(|x| x.0);
            let expected: Vec<(u32, f32)> = c
                .points()
                .iter()
                .enumerate()
                .filter_map(|(k, p)| {
                    cache::usable_weight(site.position, site.shading_normal, p.position(), p.normal(), p.r0, a)
                        .map(|w| (k as u32, w))
                })
                .collect();
            assert_eq!(found.len(), expected.len(), "at {}", site.position);
            for ((k1, w1), (k2, w2)) in found.iter().zip(&expected) {
                assert_eq!(k1, k2);
                assert!((w1 - w2).abs() <= 1e-4 * w2.abs().max(1.0), "weights {w1} vs {w2}");
            }
        }
    }
}

/// The branch-free gather of the renderer's first pass sums exactly what a scan of every
/// cache point sums (each point's irradiance carried to the query by its gradients), reports staleness of the usable points only, and marks exactly the
/// usable points.
#[test]
fn gather_usable_equals_brute_force() {
    let f = fixture();
    let c = &f.cache;
    let map = photon_map(&f.scene, &f.bvh);
    let mut lighting = Lighting::new(c);
    lighting.relight_all(c, &f.scene, &map);
    // Leave every third point stale.
    lighting.invalidate();
    let ids: Vec<u32> = (0..c.n_points() as u32).filter(|k| k % 3 != 0).collect();
    lighting.relight(c, &f.scene, &map, &ids);
    let a = c.params().a_render;
    for site in cache::placement::area_samples(&f.scene, 2000, 78) {
        let mut marks = vec![0u64; c.n_points().div_ceil(64)];
        let g = c.gather_usable(&lighting, site.position, site.shading_normal, a, marks.as_mut_slice());
        let usable: Vec<(u32, f32)> = c
            .points()
            .iter()
            .enumerate()
            .filter_map(|(k, p)| {
                cache::usable_weight(site.position, site.shading_normal, p.position(), p.normal(), p.r0, a)
                    .map(|w| (k as u32, w.min(1e30)))
            })
            .collect();
        assert_eq!(g.n_used as usize, usable.len());
        let marked: Vec<u32> =
            (0..c.n_points() as u32).filter(|&k| marks[(k >> 6) as usize] >> (k & 63) & 1 == 1).collect();
        assert_eq!(marked, usable.iter().map(|u| u.0).collect::<Vec<_>>());
        assert_eq!(g.stale, usable.iter().any(|(k, _)| !lighting.is_fresh(*k)));
        let weight: f32 = usable.iter().map(|u| u.1).sum();
        // Each point's irradiance carried to the site by its gradients.
        let turned = |k: u32| {
            let point = &c.points()[k as usize];
            let (delta, offset) = (point.normal().cross(site.shading_normal), site.position - point.position());
            let ([r, g, b], [tr, tg, tb]) = (lighting.rotation(k), lighting.translation(k));
            let change = Vec3::new(
                delta.dot(*r) + offset.dot(*tr),
                delta.dot(*g) + offset.dot(*tg),
                delta.dot(*b) + offset.dot(*tb),
            );
            (lighting.irradiance(k) + change).max(Vec3::ZERO)
        };
        let sum: Vec3 = usable.iter().map(|&(k, w)| turned(k) * w).sum();
        assert!((g.weight_sum - weight).abs() <= 1e-4 * weight.max(1.0), "{} vs {weight}", g.weight_sum);
        assert!(
            (g.weighted_irradiance - sum).length() <= 1e-4 * sum.length().max(1e-6),
            "{} vs {sum}",
            g.weighted_irradiance
        );
    }
}

/// Gathers at `site` (seed `seed`) with `pattern` and lights the hits from `map` at the hit
/// points: the irradiance and its gradients.
fn lit_site(
    f: &Fixture,
    map: &PhotonMap,
    site: &cache::GatherSite,
    pattern: &cache::GatherPattern,
    seed: u32,
) -> cache::relight::PointLighting {
    use cache::relight::{
        chained_mean, chained_mean_and_gradients, first_surface_inv_distances, hit_albedo_irradiance,
    };
    let g = cache::gather::gather(&f.scene, &f.bvh, site, pattern, seed);
    let value = |h: &cache::HitRecord, c: Option<&cache::ChainRecord>| {
        hit_albedo_irradiance(&f.scene, map, site.position, h, c)
    };
    let table = pattern.local_directions();
    let rays = cache::gather::GatherRays::leaving(&f.scene, site, pattern, seed, table.as_deref());
    let inv_distances = first_surface_inv_distances(&f.scene, &g.hits, &g.chains, 0, site.position);
    let gradients = pattern.gradient_table();
    let lit = chained_mean_and_gradients(&g.hits, &g.chains, 0, &rays, &gradients, &inv_distances, value);
    assert_eq!(lit.irradiance, chained_mean(&g.hits, &g.chains, 0, value));
    lit
}

/// Open-air sites of scene a (away from its walls and spheres) with random normals.
fn open_air_sites(f: &Fixture, n: u64) -> impl Iterator<Item = (u64, Vec3, Vec3)> + '_ {
    let b = f.scene.bounds();
    (0..n).map(move |i| {
        let mut rng = geometry::sampling::Rng::for_index(0x7e57, i);
        let position = b.min
            + (b.max - b.min) * Vec3::new(0.2, 0.25, 0.2)
            + (b.max - b.min) * 0.6 * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
        let normal = geometry::sampling::uniform_sphere(glam::Vec2::new(rng.next_f32(), rng.next_f32()));
        (i, position, normal)
    })
}

fn open_site(position: Vec3, n: Vec3) -> cache::GatherSite {
    cache::GatherSite { position, geometric_normal: n, shading_normal: n, triangle: 0 }
}

/// The rotational gradient (from the hit records, Ward & Heckbert's estimate for any cosine
/// pattern) predicts the irradiance at a turned normal: at sites in the open air of scene a,
/// gathering again with the normal turned by 10° gives an irradiance the first-order
/// prediction E + δ·∇_r E is much nearer to than E is.
#[test]
fn rotational_gradient_predicts_a_turned_normal() {
    let f = fixture();
    let map = photon_map(&f.scene, &f.bvh);
    let pattern = cache::GatherPattern { n: 1024, ..f.cache.pattern() };
    let (mut constant, mut predicted) = (0.0f64, 0.0f64);
    for (i, position, normal) in open_air_sites(f, 60) {
        let turned = glam::Quat::from_axis_angle(normal.any_orthonormal_vector(), 10f32.to_radians()) * normal;
        let here = lit_site(f, &map, &open_site(position, normal), &pattern, i as u32);
        let there = lit_site(f, &map, &open_site(position, turned), &pattern, i as u32);
        let delta = normal.cross(turned);
        let [r, g, b] = here.rotation;
        let guess = here.irradiance + Vec3::new(delta.dot(r), delta.dot(g), delta.dot(b));
        constant += (here.irradiance - there.irradiance).abs().element_sum() as f64;
        predicted += (guess - there.irradiance).abs().element_sum() as f64;
    }
    assert!(predicted < 0.3 * constant, "error with the gradient {predicted}, without {constant}");
}

/// The translational gradient (Ward & Heckbert's, on the strata the paper's pattern forms)
/// predicts the irradiance a short step away: at open-air sites of scene a, moved by 2 cm in
/// their tangent plane, E + d·∇_t E is much nearer to the irradiance gathered there than E is.
#[test]
fn translational_gradient_predicts_a_step() {
    let f = fixture();
    let map = photon_map(&f.scene, &f.bvh);
    let pattern = cache::GatherPattern { n: 1024, ..f.cache.pattern() };
    let step = 0.02 * f.scene.bounds().extent();
    let (mut constant, mut predicted) = (0.0f64, 0.0f64);
    for (i, position, normal) in open_air_sites(f, 60) {
        let offset = normal.any_orthonormal_vector() * step;
        let here = lit_site(f, &map, &open_site(position, normal), &pattern, i as u32);
        let there = lit_site(f, &map, &open_site(position + offset, normal), &pattern, i as u32);
        let [r, g, b] = here.translation;
        let guess = here.irradiance + Vec3::new(offset.dot(r), offset.dot(g), offset.dot(b));
        constant += (here.irradiance - there.irradiance).abs().element_sum() as f64;
        predicted += (guess - there.irradiance).abs().element_sum() as f64;
    }
    assert!(predicted < 0.6 * constant, "error with the gradient {predicted}, without {constant}");
}

/// Limited gradients predict no more change than E over the point's radius (translation) or
/// over a radian (rotation), per channel; smaller ones are kept as they are.
#[test]
fn gradients_are_limited_per_channel() {
    let lit = cache::relight::PointLighting {
        irradiance: Vec3::new(1.0, 0.0, 2.0),
        rotation: [Vec3::new(3.0, 4.0, 0.0), Vec3::X, Vec3::new(0.0, 1.0, 0.0)],
        translation: [Vec3::new(0.0, 0.0, 40.0), Vec3::Y, Vec3::new(3.0, 0.0, 0.0)],
    };
    let limited = lit.limited(0.1);
    assert_eq!(limited.irradiance, lit.irradiance);
    assert!((limited.rotation[0] - Vec3::new(0.6, 0.8, 0.0)).length() < 1e-6);
    assert_eq!(limited.rotation[1], Vec3::ZERO, "a channel without light has no gradient");
    assert_eq!(limited.rotation[2], lit.rotation[2]);
    assert!((limited.translation[0] - Vec3::new(0.0, 0.0, 10.0)).length() < 1e-5);
    assert_eq!(limited.translation[1], Vec3::ZERO);
    assert_eq!(limited.translation[2], lit.translation[2]);
}
