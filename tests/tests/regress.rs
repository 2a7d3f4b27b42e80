//! The fast subset of the regression suite (`cargo xtask regress` runs all of it): scene a,
//! at rest and after a light move, at the CI size, against the committed references.

use tests::regress::{self, CI_SIZE};

#[test]
fn scene_a_matches_its_references() {
    for case in regress::cases().into_iter().filter(|c| c.name.starts_with("a-")) {
        let ours = regress::render_ours(&case, CI_SIZE);
        match regress::check(&case, CI_SIZE, &ours) {
            Ok((m, _)) => eprintln!("{}: relMSE {:.5}, FLIP {:.4}", case.name, m.rel_mse, m.flip),
            Err(reason) => panic!("{}: {reason}", case.name),
        }
    }
}
