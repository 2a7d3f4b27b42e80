//! relume's extended irradiance cache (Yue, Onoue, Nishita, sec. 3): cache points placed over
//! the whole scene in a preprocess, each keeping its gather rays' hit records, so that a
//! light move re-looks-up radiance at the stored hits without tracing a single gather ray;
//! Ward interpolation; the baked cache file.
//!
//! Depends on `geometry` and `photons`; knows nothing of frames, cameras' images or the CLI.
