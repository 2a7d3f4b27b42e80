//! relume's photon layer: emission from every light kind, photon tracing, and the grid
//! photon map whose density estimates give the radiance a gather ray finds where it lands.
//!
//! Rebuilt whenever a light changes, so its rebuild time is the floor of a light-move frame.
//! Depends on `geometry` only; knows nothing of caches or images.
