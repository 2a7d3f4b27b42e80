//! The cache under moving objects: after any sequence of moves the updated cache equals the
//! same points gathered again in the moved scene, bit for bit; a move no gather ray can see
//! re-traces nothing.

use cache::{BakeParams, Cache, ObjectMove};
use geometry::{Bvh, ObjectPart, Pose, Scene};
use glam::{Quat, Vec3};
use proptest::prelude::{ProptestConfig, prop_assert, prop_assert_eq, proptest};

fn params() -> BakeParams {
    BakeParams { gather_rays: 32, seed_rays: 512, coverage_samples: 2000, ..BakeParams::preview() }
}

/// Moves `object` of `scene` to `pose` in the scene, the BVH and the cache.
fn move_object(scene: &mut Scene, bvh: &mut Bvh, cache: &mut Cache, object: usize, pose: Pose) -> cache::MoveStats {
    let (from, old_bounds) = (scene.objects()[object].pose, scene.objects()[object].bounds);
    scene.set_pose(object, pose).unwrap();
    bvh.set_pose(scene, object);
    let m = ObjectMove { object, from, to: pose, old_bounds, new_bounds: scene.objects()[object].bounds };
    cache.follow_move(scene, bvh, &[m])
}

fn assert_same(a: &Cache, b: &Cache, what: &str) {
    assert_eq!(a.points(), b.points(), "{what}: points");
    assert!(a.hits() == b.hits(), "{what}: hit records differ");
    assert!(a.chains() == b.chains(), "{what}: chains differ");
    assert!(a.samples() == b.samples(), "{what}: samples differ");
    assert!(a.index() == b.index(), "{what}: candidate index differs");
}

fn translated(scene: &Scene, object: usize, by: Vec3) -> Pose {
    let p = scene.objects()[object].pose;
    Pose { translation: p.translation + by, ..p }
}

/// Scene a: the front sphere moved 10 cm, the back one turned, the front one back to rest.
#[test]
fn moves_equal_a_fresh_gather_bit_for_bit() {
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    let mut bvh = Bvh::build(&scene);
    let mut cache = Cache::bake(&scene, &bvh, &params(), &|_, _, _| {}).unwrap();
    let original = cache.clone();
    let front = scene.find_object("front sphere").unwrap();
    let back = scene.find_object("back sphere").unwrap();
    let rest = scene.objects()[front].pose;
    let total = cache.hits().len();

    let pose = translated(&scene, front, Vec3::new(0.1, 0.0, 0.0));
    let stats = move_object(&mut scene, &mut bvh, &mut cache, front, pose);
    assert_same(&cache, &cache.regathered(&scene, &bvh), "front sphere moved");
    // Points are placed only where the move took the bake's density away.
    assert_eq!(cache.n_points(), original.n_points() + stats.points_added);
    assert!(stats.points_added < original.n_points() / 10, "{stats:?}");
    assert!(stats.points_moved > 0 && stats.points_touched > 0, "{stats:?}");
    assert!(stats.rays_retraced > 0 && stats.rays_retraced < total / 2, "{stats:?} of {total}");

    let turned = Pose { rotation: Quat::from_rotation_y(0.5), ..scene.objects()[back].pose };
    move_object(&mut scene, &mut bvh, &mut cache, back, turned);
    assert_same(&cache, &cache.regathered(&scene, &bvh), "back sphere turned");

    let stats = move_object(&mut scene, &mut bvh, &mut cache, front, rest);
    assert_same(&cache, &cache.regathered(&scene, &bvh), "front sphere back");
    // The second move of the sphere knows every ray's hit on the sphere itself (none: it is
    // convex) from the first: only the rest of the scene is traced for its points.
    assert_eq!(stats.rays_own_known, stats.points_moved * params().gather_rays as usize, "{stats:?}");
    assert!(cache.n_points() >= original.n_points());
}

/// An object behind the back wall, out of every other point's gather rays' reach: moving it
/// re-traces only the rays of the points on it (placement puts some there: its rays pass
/// through every surface), and the other points keep their records.
#[test]
fn a_move_no_ray_can_see_retraces_nothing() {
    let room = geometry::builtin_scene("cornell-spheres").unwrap();
    let mut parts = room.to_parts();
    // A 10 cm square behind the back wall (z = 0.5592), facing it.
    let base = parts.positions.len() as u32;
    let first = parts.triangles.len() as u32;
    parts.positions.extend([
        Vec3::new(-0.05, -0.05, 0.0),
        Vec3::new(0.05, -0.05, 0.0),
        Vec3::new(0.05, 0.05, 0.0),
        Vec3::new(-0.05, 0.05, 0.0),
    ]);
    parts.normals.extend([Vec3::NEG_Z; 4]);
    parts.uvs.extend([glam::Vec2::ZERO; 4]);
    parts.triangles.extend([[base, base + 2, base + 1], [base, base + 3, base + 2]]);
    parts.material_ids.extend([0, 0]);
    let pose = Pose::from_translation(Vec3::new(0.3, 0.3, 0.7));
    parts.objects.push(ObjectPart { name: "hidden".into(), triangles: first..first + 2, pose });
    let (mut scene, _) = Scene::from_parts(parts, geometry::NonFinitePolicy::Reject).unwrap();
    let mut bvh = Bvh::build(&scene);
    let mut cache = Cache::bake(&scene, &bvh, &params(), &|_, _, _| {}).unwrap();
    let before = cache.clone();
    let hidden = scene.find_object("hidden").unwrap();
    let pose = translated(&scene, hidden, Vec3::new(0.05, 0.0, 0.1));
    let stats = move_object(&mut scene, &mut bvh, &mut cache, hidden, pose);
    assert_eq!(stats.points_touched, 0, "{stats:?}");
    assert_eq!(stats.rays_retraced, stats.points_moved * params().gather_rays as usize, "{stats:?}");
    let n = params().gather_rays as usize;
    // (Sample ids may be numbered anew: the points on the square come first in places.)
    let records = |c: &Cache, k: usize| -> Vec<(u32, u16, u16)> {
        c.hits()[k * n..(k + 1) * n].iter().map(|h| (h.triangle, h.b1, h.b2)).collect()
    };
    for (k, (a, b)) in cache.points().iter().zip(before.points()).enumerate() {
        if scene.object_of(a.triangle) != hidden {
            assert!(a == b && records(&cache, k) == records(&before, k), "point {k} changed");
        }
    }
    assert_same(&cache, &cache.regathered(&scene, &bvh), "after a hidden move");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    /// Random moves of random objects (the panel light too): the candidate search misses no
    /// ray that changed — the update equals re-tracing every ray. Once with sample cubes of
    /// 1% of the extent, once of 8%, where hits near the spheres are keyed at finer levels
    /// ([`cache::samples::SampleGrid`]).
    #[test]
    fn random_moves_equal_a_fresh_gather(seed in 0u64..1_000_000) {
        for (spacing, finer) in [(0.01, false), (0.08, true)] {
            let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
            let mut bvh = Bvh::build(&scene);
            let params = BakeParams { gather_rays: 16, sample_spacing_fraction: spacing, ..params() };
            let mut cache = Cache::bake(&scene, &bvh, &params, &|_, _, _| {}).unwrap();
            prop_assert_eq!(cache.samples().iter().any(|s| s.level > 0), finer);
            let mut rng = geometry::sampling::Rng::for_index(seed, 0);
            for _ in 0..2 {
                let object = 1 + (rng.next_f32() * 3.0) as usize % 3;
                let by = (Vec3::new(rng.next_f32(), rng.next_f32() * 0.3, rng.next_f32()) - 0.5) * 0.2;
                let pose = Pose { rotation: Quat::from_rotation_y(rng.next_f32()), ..translated(&scene, object, by) };
                move_object(&mut scene, &mut bvh, &mut cache, object, pose);
                let fresh = cache.regathered(&scene, &bvh);
                prop_assert!(cache.points() == fresh.points() && cache.hits() == fresh.hits());
                prop_assert!(cache.samples() == fresh.samples() && cache.index() == fresh.index());
            }
        }
    }
}

/// A cache file is for the scene at rest: a moved scene's cache is neither saved nor loaded
/// (the fingerprint does not hold poses, so it could not tell).
#[test]
fn a_moved_scene_cache_is_not_saved_or_loaded() {
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    let mut bvh = Bvh::build(&scene);
    let mut cache = Cache::bake(&scene, &bvh, &params(), &|_, _, _| {}).unwrap();
    let dir = std::env::temp_dir().join(format!("relume-moved-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("a.relume");
    cache::file::save(&cache, &scene, &path).unwrap();
    let front = scene.find_object("front sphere").unwrap();
    let pose = translated(&scene, front, Vec3::new(0.05, 0.0, 0.0));
    move_object(&mut scene, &mut bvh, &mut cache, front, pose);
    let err = cache::file::save(&cache, &scene, &dir.join("b.relume")).unwrap_err().to_string();
    assert!(err.contains("front sphere") && err.contains("at rest"), "{err}");
    let err = cache::file::load(&path, &scene).unwrap_err().to_string();
    assert!(err.contains("front sphere"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Points are placed where a move took away the cover the cache had when the first move
/// began, tested at the same spots every time: a pose the object comes back to adds none.
#[test]
fn a_pose_visited_before_adds_no_points() {
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    let mut bvh = Bvh::build(&scene);
    let mut cache = Cache::bake(&scene, &bvh, &params(), &|_, _, _| {}).unwrap();
    let front = scene.find_object("front sphere").unwrap();
    let rest = scene.objects()[front].pose;
    let poses = [0.05f32, 0.1, 0.05, 0.0, 0.05, 0.1].map(|x| translated(&scene, front, Vec3::new(x, 0.0, 0.0)));
    let added: Vec<usize> =
        poses.iter().map(|&pose| move_object(&mut scene, &mut bvh, &mut cache, front, pose).points_added).collect();
    assert!(added[0] + added[1] > 0, "the sphere's moves take some cover away: {added:?}");
    assert_eq!(&added[2..], &[0, 0, 0, 0], "poses visited before: {added:?}");
    assert_eq!(poses[3], rest);
    assert_same(&cache, &cache.regathered(&scene, &bvh), "after the to-and-fro");
}

/// A drag (moves with the cover filled only at its end, as the renderer does once the object
/// is at rest): the cache equals a fresh gather after every move, before the fill and after
/// it, and the fill places no more points than filling after every move did — only where
/// the last pose needs them.
#[test]
fn cover_filled_after_a_drag_equals_a_fresh_gather() {
    let mut scene = geometry::builtin_scene("cornell-spheres").unwrap();
    let mut bvh = Bvh::build(&scene);
    let baked = Cache::bake(&scene, &bvh, &params(), &|_, _, _| {}).unwrap();
    let front = scene.find_object("front sphere").unwrap();
    let poses = [0.03f32, 0.06, 0.09, 0.12].map(|x| translated(&scene, front, Vec3::new(x, 0.0, 0.0)));

    let (mut each, mut each_scene, mut each_bvh) = (baked.clone(), scene.clone(), Bvh::build(&scene));
    let added_each: usize = poses
        .iter()
        .map(|&pose| move_object(&mut each_scene, &mut each_bvh, &mut each, front, pose).points_added)
        .sum();

    let mut cache = baked.clone();
    for &pose in &poses {
        let (from, old_bounds) = (scene.objects()[front].pose, scene.objects()[front].bounds);
        scene.set_pose(front, pose).unwrap();
        bvh.set_pose(&scene, front);
        let m = ObjectMove { object: front, from, to: pose, old_bounds, new_bounds: scene.objects()[front].bounds };
        let stats = cache.follow_move_only(&scene, &bvh, &[m]);
        assert_eq!(stats.points_added, 0);
        assert!(cache.has_lost_cover());
        assert_same(&cache, &cache.regathered(&scene, &bvh), "during the drag");
    }
    assert_eq!(cache.n_points(), baked.n_points());
    let fill = cache.fill_lost_cover(&scene, &bvh);
    assert!(!cache.has_lost_cover());
    assert!(fill.points_added > 0, "the sphere moved 12 cm takes some cover away: {fill:?}");
    assert!(fill.points_added <= added_each, "{} placed at the end, {added_each} move by move", fill.points_added);
    assert_eq!(cache.n_points(), baked.n_points() + fill.points_added);
    assert_same(&cache, &cache.regathered(&scene, &bvh), "after the fill");
    // Nothing is left to fill at the same pose.
    assert_eq!(cache.fill_lost_cover(&scene, &bvh).points_added, 0);
}
