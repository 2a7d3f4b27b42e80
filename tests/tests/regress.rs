//! The fast subset of the regression suite (`cargo xtask regress` runs all of it): scene a,
//! at rest and after a light move, at the CI size, against the committed references — the
//! frame right after the move and the frame refined to 16 samples per pixel (sub-frames).

use tests::regress::{self, CI_SIZE, Rest};

#[test]
fn scene_a_matches_its_references() {
    let mut failures = Vec::new();
    for case in regress::cases().into_iter().filter(|c| c.name.starts_with("a-")) {
        for rest in [Rest::Moving, Rest::Samples(16)] {
            let ours = regress::render_ours(&case, CI_SIZE, rest);
            let checked = regress::measure(&case, CI_SIZE, &ours).and_then(|(m, _)| {
                eprintln!("{} {}: {m:?}", case.name, rest.label());
                regress::within_thresholds(&case, CI_SIZE, rest, &m)
            });
            if let Err(reason) = checked {
                failures.push(format!("{} {}: {reason}", case.name, rest.label()));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
