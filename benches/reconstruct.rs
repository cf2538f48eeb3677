//! Quality and speed of `reconstruct` (the `mvs`, `field` and `hybrid` backends) on the issue's
//! benchmark: the simulator's three scenes (tower, dog, chair), 100
//! exact-pose frames at 320 × 240 each, scored against the visible part of
//! the truth mesh — mean distance as a percentage of the bounding-box
//! diagonal (accuracy and completeness) and the F-score at 1 % of it.
//!
//! `cargo bench --bench reconstruct [-- --backend mvs|field|hybrid|both|all --views N --width W --height H
//! --scenes tower,dog,chair] [--neighbours N --planes N --best-of N --ground-planes N --refine N
//! --min-texture T --min-score S --support-sigma S]` (these override the standard preset's plane sweep;
//! `--ground-planes 0` sweeps fronto-parallel planes only, `--refine 0` leaves the slanted-plane
//! refinement out, `--support-sigma inf` gives it a plain window)
//! [--points N --iterations A,B,C | --stages F:N,F:N,…]` (the
//! field's final lattice and its stages' steps, or the stages themselves) [--keep DIR] (per scene: the
//! cloud, `missed.ply` with the truth samples farther than 1 % from it, and the field's outputs
//! and held-out frames). The field's PSNR is on the held-out tenth of the views.
//!
//! Figures are wall-clock on this machine, printed, not asserted; peak
//! memory is the process's high-water mark after each scene.

use std::error::Error;

use twinspect::cloud::Aabb;
use twinspect::reconstruct::field::{FieldParams, reconstruct_field};
use twinspect::reconstruct::{self, BoundsSource, Preset, ReconstructOptions, Reconstruction, evaluate};
use twinspect_sim::world::{CameraIntrinsics, Scene, Variant, synthetic};

/// The flags this bench reads, each followed by its value.
const FLAGS: [&str; 20] = [
    "--backend",
    "--best-of",
    "--ground-planes",
    "--height",
    "--initial-alpha",
    "--iterations",
    "--keep",
    "--min-alpha",
    "--min-score",
    "--min-texture",
    "--neighbours",
    "--planes",
    "--points",
    "--refine",
    "--scenes",
    "--stages",
    "--support-sigma",
    "--tv",
    "--views",
    "--width",
];

/// An error for an argument that is not one of [`FLAGS`] with its value
/// (`--bench`, which cargo passes, aside): a mistyped flag would otherwise
/// run the whole bench with the preset's settings.
fn check_arguments() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--bench" => i += 1,
            flag if FLAGS.contains(&flag) && i + 1 < args.len() => i += 2,
            flag if FLAGS.contains(&flag) => return Err(format!("{flag}: expected a value after it")),
            other => {
                return Err(format!(
                    "{other}: not an argument of this bench (the doc at the top of benches/reconstruct.rs \
                     says what each does): {}",
                    FLAGS.join(" ")
                ));
            }
        }
    }
    Ok(())
}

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
    // RUST_LOG=twinspect=debug shows the field's stages.
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    check_arguments()?;
    let views: usize = argument("--views").map_or(Ok(100), |v| v.parse())?;
    let width: u32 = argument("--width").map_or(Ok(320), |v| v.parse())?;
    let height: u32 = argument("--height").map_or(Ok(240), |v| v.parse())?;
    let scenes = argument("--scenes").unwrap_or_else(|| "tower,dog,chair".into());
    let backend = argument("--backend").unwrap_or_else(|| "both".into());
    let backends: Vec<&str> = match backend.as_str() {
        "both" => vec!["mvs", "field"],
        "all" => vec!["mvs", "field", "hybrid"],
        "mvs" => vec!["mvs"],
        "field" => vec!["field"],
        "hybrid" => vec!["hybrid"],
        other => return Err(format!("--backend {other}: expected mvs, field, hybrid, both or all").into()),
    };
    println!("{views} exact-pose views at {width}×{height} px, {} threads", rayon::current_num_threads());
    println!(
        "| scene | backend | points | accuracy % diag | completeness % diag | precision | recall | F@1% | held-out PSNR dB | prior s | train s | depth s | total s | peak MiB |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, backend) in scenes.split(',').flat_map(|n| backends.iter().map(move |b| (n, *b))) {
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
        if let Some(n) = argument("--ground-planes") {
            options.mvs.ground_planes = n.parse()?;
        }
        if let Some(n) = argument("--refine") {
            options.mvs.refine_passes = n.parse()?;
        }
        if let Some(t) = argument("--min-texture") {
            options.mvs.min_texture = t.parse()?;
        }
        if let Some(s) = argument("--min-score") {
            options.mvs.min_score = s.parse()?;
        }
        if let Some(s) = argument("--support-sigma") {
            // "inf" for a plain window.
            options.mvs.support_sigma = s.parse()?;
        }
        let (result, psnr): (Reconstruction, Option<f64>) = if backend != "mvs" {
            let mut params = if backend == "hybrid" {
                FieldParams::hybrid_for_preset(Preset::Standard)
            } else {
                FieldParams::for_preset(Preset::Standard)
            };
            if let Some(n) = argument("--points") {
                params.train.final_points = n.parse()?;
            }
            if let Some(a) = argument("--initial-alpha") {
                params.train.initial_alpha = a.parse()?;
            }
            if let Some(a) = argument("--min-alpha") {
                params.train.min_alpha = a.parse()?;
            }
            if let Some(a) = argument("--tv") {
                params.train.tv_weight = a.parse()?;
            }
            if let Some(list) = argument("--stages") {
                // fraction:steps,fraction:steps,…
                params.train.stages = list
                    .split(',')
                    .map(|s| {
                        let (f, n) = s.split_once(':').ok_or("--stages: expected fraction:steps,…")?;
                        Ok::<_, Box<dyn Error>>((f.parse()?, n.parse()?))
                    })
                    .collect::<Result<_, _>>()?;
            }
            if let Some(list) = argument("--iterations") {
                let steps: Vec<usize> = list.split(',').map(str::parse).collect::<Result<_, _>>()?;
                for (stage, n) in params.train.stages.iter_mut().zip(steps) {
                    stage.1 = n;
                }
            }
            let field = reconstruct_field(dir.path(), &options, &params, &reconstruct::Silent)?;
            if let Some(keep) = argument("--keep") {
                let keep = std::path::Path::new(&keep).join(name);
                twinspect::reconstruct::field::output::write(&keep, &field)?;
                // The held-out frames themselves, beside their renders.
                std::fs::create_dir_all(keep.join("truth"))?;
                for heldout in &field.heldout {
                    let image = dir.path().join(&heldout.file_path);
                    std::fs::copy(&image, keep.join("truth").join(image.file_name().unwrap_or_default()))?;
                }
            }
            let psnr = field.mean_psnr_db();
            eprintln!(
                "{name}: {} steps, mse per stage {:?}, occupied {:.3}, held-out {:.1} s",
                field.train.iterations, field.train.stage_mse, field.train.occupied_fraction, field.heldout_s
            );
            (field.reconstruction, psnr)
        } else {
            (reconstruct::reconstruct_mvs(dir.path(), &options, &reconstruct::Silent)?, None)
        };
        let total_s = started.elapsed().as_secs_f64();
        // The truth's bounding box, as the issue measures against.
        let diagonal_m = (max - min).norm();
        let score = evaluate::score(&result.cloud.positions, &truth, 0.01 * diagonal_m)?;
        if let Some(keep) = argument("--keep") {
            // The cloud, and the truth samples it missed (recall's losses).
            let keep = std::path::Path::new(&keep).join(name);
            std::fs::create_dir_all(&keep)?;
            twinspect::cloud::ply::write(&keep.join("cloud.ply"), &result.cloud)?;
            let index = twinspect::cloud::SpatialIndex::new(&result.cloud.positions)?;
            let missed: Vec<_> =
                truth.iter().filter(|p| index.nearest_within(p, 0.01 * diagonal_m).is_none()).copied().collect();
            twinspect::cloud::ply::write(&keep.join("missed.ply"), &twinspect::cloud::PointCloud::new(missed))?;
        }
        println!(
            "| {name} | {backend} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} |",
            result.cloud.len(),
            100.0 * score.accuracy_mean_m / diagonal_m,
            100.0 * score.completeness_mean_m / diagonal_m,
            score.precision,
            score.recall,
            score.f_score,
            psnr.map_or_else(|| "–".to_string(), |p| format!("{p:.2}")),
            result.times.prior_s,
            result.times.train_s,
            result.times.depth_s,
            total_s,
            peak_rss_mib()
        );
    }
    Ok(())
}
