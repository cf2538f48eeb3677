//! Planning and coverage-analysis speed for every spec in `missions/`:
//! `cargo bench --bench plan` prints the median of several runs per stage.
//! (A plain `harness = false` bench: the figures are wall-clock medians on
//! this machine, printed for the issue notes, not asserted.)

use std::path::Path;
use std::time::{Duration, Instant};

use twinspect::mission::{MissionSpec, baseline, coverage, plan};

fn median_time(runs: usize, mut f: impl FnMut()) -> Duration {
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed()
        })
        .collect();
    times.sort();
    times[runs / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions");
    let mut specs: Vec<_> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    specs.sort();
    println!("{:<24} {:>9} {:>10} {:>12} {:>14}", "mission", "captures", "plan (ms)", "coverage (ms)", "baseline (ms)");
    for path in specs {
        let spec = MissionSpec::load(&path)?;
        let planned = plan(&spec)?;
        let plan_time = median_time(5, || {
            let _ = std::hint::black_box(plan(&spec));
        });
        let coverage_time = median_time(5, || {
            let _ = std::hint::black_box(coverage::analyse(&planned, coverage::DEFAULT_SAMPLE_COUNT));
        });
        let baseline_time = median_time(5, || {
            let _ = std::hint::black_box(baseline::qgc_structure_scan(&spec));
        });
        println!(
            "{:<24} {:>9} {:>10.1} {:>12.1} {:>14.1}",
            spec.name,
            planned.captures.len(),
            plan_time.as_secs_f64() * 1e3,
            coverage_time.as_secs_f64() * 1e3,
            baseline_time.as_secs_f64() * 1e3
        );
    }
    Ok(())
}
