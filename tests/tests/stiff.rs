//! The stiff and extreme cases (`tests/stiff.rs`), each of which must pass.

#[test]
fn every_stiff_case_holds() {
    let mut failed = Vec::new();
    for case in tests::stiff::cases() {
        let start = std::time::Instant::now();
        let outcome = (case.run)();
        eprintln!(
            "{:<30} {} {:>6.1} s  {}",
            case.name,
            if outcome.pass { "pass" } else { "FAIL" },
            start.elapsed().as_secs_f64(),
            outcome.measured
        );
        if !outcome.pass {
            failed.push(format!("{}: {} — measured {}", case.name, case.requirement, outcome.measured));
        }
    }
    assert!(failed.is_empty(), "failed:\n{}", failed.join("\n"));
}
