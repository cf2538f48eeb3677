//! Quality and speed of `reconstruct` (the `mvs` backend) on the issue's
//! benchmark: the simulator's three scenes (tower, dog, chair), 100
//! exact-pose frames at 320 × 240 each, scored against the visible part of
//! the truth mesh — mean distance as a percentage of the bounding-box
//! diagonal (accuracy and completeness) and the F-score at 1 % of it.
//!
//! `cargo bench --bench reconstruct [-- --views N --width W --height H --scenes tower,dog,chair]
//! [--neighbours N --planes N --best-of N]` (the last three override the standard preset)
//!
//! Figures are wall-clock on this machine, printed, not asserted; peak
//! memory is the process's high-water mark after each scene.

use std::error::Error;

use twinspect::cloud::Aabb;
use twinspect::reconstruct::{self, BoundsSource, Preset, ReconstructOptions, evaluate};
use twinspect_sim::world::{CameraIntrinsics, Scene, Variant, synthetic};

fn argument(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM:")).map(str::to_owned))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|kb| kb.parse::<f64>().ok()))
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Box<dyn Error>> {
    let views: usize = argument("--views").map_or(Ok(100), |v| v.parse())?;
    let width: u32 = argument("--width").map_or(Ok(320), |v| v.parse())?;
    let height: u32 = argument("--height").map_or(Ok(240), |v| v.parse())?;
    let scenes = argument("--scenes").unwrap_or_else(|| "tower,dog,chair".into());
    println!("mvs, {views} exact-pose views at {width}×{height} px, {} threads", rayon::current_num_threads());
    println!(
        "| scene | points | accuracy % diag | completeness % diag | precision | recall | F@1% | depth s | total s | peak MiB |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for name in scenes.split(',') {
        let scene = Scene::builtin(name, Variant::Reference)?;
        let intrinsics = CameraIntrinsics::sim_at(width, height);
        let poses = synthetic::orbit_poses(&scene, &intrinsics, views);
        let dir = tempfile::tempdir()?;
        synthetic::write_capture(&scene, &intrinsics, &poses, dir.path())?;
        let truth = synthetic::visible_surface_samples(&scene, &intrinsics, &poses, 400_000, 2, 7);
        let (min, max) = scene.bounds();
        let (volume_min, volume_max) =
            synthetic::structure_volume(&scene, 0.05, reconstruct::bounds::GROUND_CLEARANCE_M);
        let bounds = Aabb { min: volume_min, max: volume_max };
        let started = std::time::Instant::now();
        let mut options = ReconstructOptions::new(Preset::Standard, BoundsSource::Given(bounds));
        if let Some(n) = argument("--neighbours") {
            options.mvs.neighbours = n.parse()?;
        }
        if let Some(n) = argument("--planes") {
            options.mvs.depth_planes = n.parse()?;
        }
        if let Some(n) = argument("--best-of") {
            options.mvs.best_of = n.parse()?;
        }
        let result = reconstruct::reconstruct_mvs(dir.path(), &options, &reconstruct::Silent)?;
        let total_s = started.elapsed().as_secs_f64();
        // The truth's bounding box, as the issue measures against.
        let diagonal_m = (max - min).norm();
        let score = evaluate::score(&result.cloud.positions, &truth, 0.01 * diagonal_m)?;
        println!(
            "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1} | {:.1} | {:.0} |",
            result.cloud.len(),
            100.0 * score.accuracy_mean_m / diagonal_m,
            100.0 * score.completeness_mean_m / diagonal_m,
            score.precision,
            score.recall,
            score.f_score,
            result.times.depth_s,
            total_s,
            peak_rss_mib()
        );
    }
    Ok(())
}
