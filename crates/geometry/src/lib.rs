//! relume's geometry layer: the scene model, glTF 2.0 import, the BVH and ray queries, and
//! the sampling utilities every later stage shares.
//!
//! The principal types are [`Scene`] (validated triangles flattened to world space, with
//! materials, lights and cameras) and [`Bvh`] (closest-hit and occlusion queries returning
//! the triangle, `t` and barycentrics). A scene comes from [`import_gltf`] or, with no files,
//! from [`builtin_scene`].
//!
//! This crate knows nothing of photons, caches or images; it is the bottom of the stack
//! (geometry ← photons ← cache ← render ← cli). Only [`import_gltf`], [`export_glb`] and
//! [`fs::write_atomic`] touch the file system.
//!
//! ```
//! use geometry::{builtin_scene, Bvh, Ray};
//! use glam::Vec3;
//!
//! let scene = builtin_scene("cornell-spheres").unwrap();
//! let bvh = Bvh::build(&scene);
//! let camera = &scene.cameras[0];
//! let hit = bvh.closest_hit(&Ray::new(camera.eye, camera.forward, f32::INFINITY)).unwrap();
//! // Straight ahead of the Cornell camera is the back wall, 0.8 + 0.5592 m away.
//! assert!((hit.t - 1.3592).abs() < 1e-4);
//! ```

pub mod builtin;
pub mod bvh;
pub mod fs;
pub mod gltf_export;
pub mod gltf_import;
pub mod object;
pub mod process;
pub mod raster;
pub mod sampling;
pub mod scene;

pub use builtin::{BUILTIN_SCENES, builtin_scene};
pub use bvh::{Bvh, Hit, Ray};
pub use gltf_export::export_glb;
pub use gltf_import::{ImportError, ImportErrorKind, ImportOptions, import_gltf, import_gltf_slice};
pub use object::{BadPose, Object, ObjectPart, Pose};
pub use scene::{
    Bounds, Camera, Emitter, ImagePlane, ImportReport, Light, LightKind, Lights, Material, NonFinitePolicy, Scene,
    SceneError, SceneParts, Specular, SpotCone, SurfacePoint, Texture, TriangleId,
};

/// Loads a scene named as the CLI accepts it: `builtin:NAME` or a `.gltf`/`.glb` path.
pub fn load_scene(spec: &str) -> Result<(Scene, ImportReport), ImportError> {
    if let Some(name) = spec.strip_prefix("builtin:") {
        return builtin_scene(name).map(|s| (s, ImportReport::default())).ok_or_else(|| ImportError {
            path: spec.into(),
            kind: ImportErrorKind::UnknownBuiltin { name: name.to_owned() },
        });
    }
    import_gltf(std::path::Path::new(spec), ImportOptions::default())
}
