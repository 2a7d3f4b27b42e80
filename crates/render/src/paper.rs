//! The paper's own figures for its two scenes (Yue, Onoue, Nishita, table 1: 512×512 on a
//! 2007 PC), which the demo and the benches print beside ours.

/// One of the paper's scenes as its table 1 reports it.
#[derive(Clone, Copy, Debug)]
pub struct PaperScene {
    /// "a" or "b".
    pub label: &'static str,
    /// The built-in scene relume uses for it (`geometry::builtin_scene`).
    pub builtin: &'static str,
    /// Cache points the paper's preprocess placed.
    pub cache_points: usize,
    /// Global-illumination time per frame while the camera moves, s.
    pub camera_gi_s: f64,
    /// Global-illumination time per frame while a light moves, s.
    pub light_gi_s: f64,
}

/// Table 1 of the paper.
pub const TABLE_1: [PaperScene; 2] = [
    PaperScene { label: "a", builtin: "cornell-spheres", cache_points: 7_382, camera_gi_s: 1.3, light_gi_s: 2.7 },
    PaperScene { label: "b", builtin: "cornell-dragon", cache_points: 13_092, camera_gi_s: 1.7, light_gi_s: 7.4 },
];

/// The paper's figures for `label` ("a" or "b"), if it is one of its scenes.
pub fn scene(label: &str) -> Option<&'static PaperScene> {
    TABLE_1.iter().find(|s| s.label == label)
}
