//! What the benches share: their command-line options and the statistics of repeated runs.

use anyhow::{Result, bail};
use std::time::Instant;

/// The scenes the benches run on: the paper's two and scene c (mirror and glass: the caustic
/// map and specular chains).
pub const BENCH_SCENES: &[(&str, &str)] = &[crate::PAPER_SCENES[0], crate::PAPER_SCENES[1], ("c", "cornell-specular")];

/// The options every `cargo xtask bench …` takes.
pub struct Options {
    pub json: bool,
    pub threads: usize,
    /// `--scene a|b|c`: only this one of [`BENCH_SCENES`] (all when `None`).
    pub scene: Option<String>,
}

impl Options {
    pub fn parse(args: &[&str]) -> Result<Options> {
        let mut options = Options { json: false, threads: 2, scene: None };
        let mut rest = args.iter();
        while let Some(&arg) = rest.next() {
            match arg {
                "--json" => options.json = true,
                "--threads" => {
                    options.threads = rest
                        .next()
                        .and_then(|t| t.parse().ok())
                        .ok_or_else(|| anyhow::anyhow!("--threads needs a number"))?
                }
                "--scene" => {
                    let label = rest.next().ok_or_else(|| anyhow::anyhow!("--scene needs a, b or c"))?;
                    if !BENCH_SCENES.iter().any(|(l, _)| l == label) {
                        bail!("--scene {label}: the benches run on scenes a, b and c");
                    }
                    options.scene = Some(label.to_string());
                }
                other => bail!("unknown option {other}"),
            }
        }
        Ok(options)
    }

    /// The paper's scenes this run covers, as (label, built-in name).
    pub fn scenes(&self) -> impl Iterator<Item = (&'static str, &'static str)> + '_ {
        BENCH_SCENES.iter().copied().filter(|(label, _)| self.scene.as_deref().is_none_or(|s| s == *label))
    }
}

pub fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 { values[n / 2] } else { 0.5 * (values[n / 2 - 1] + values[n / 2]) }
}

/// Runs `f` `runs` times and returns the median wall time in seconds.
pub fn median_seconds(runs: usize, mut f: impl FnMut()) -> f64 {
    median(
        (0..runs)
            .map(|_| {
                let start = Instant::now();
                f();
                start.elapsed().as_secs_f64()
            })
            .collect(),
    )
}
