//! relume's renderer: frames planned from what changed (camera, lights), direct light,
//! indirect light interpolated from the cache, the reference path tracer, image output.
//!
//! Depends on `geometry`, `photons` and `cache`; the CLI and the harness sit on top of it.
