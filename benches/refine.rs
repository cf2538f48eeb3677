//! Pose refinement on the simulator's captures with degraded navigation
//! (issue 8's figures): frames rendered at the true poses, transforms.json
//! carrying them with a shared GNSS bias, per-frame GNSS noise and attitude
//! noise. Prints, per scene, the reprojection error before and after,
//! camera-centre and attitude errors at the 95th percentile (as they are,
//! and after the similarity that best maps them onto the truth: the part
//! images can determine), and with `--fscore` the `mvs` reconstruction's
//! F-score at 1 % of the diagonal with exact, telemetry and refined poses
//! (the latter two after that same similarity, so the shared bias, which
//! no image shows, does not decide the score). Each scene is refined once
//! per `--start` (default both: from the images and from the priors), on
//! the same capture, side by side.
//!
//! `cargo bench --bench refine [-- --views N --width W --height H --scenes tower,dog,chair
//! --noise-m M --bias-m M --noise-deg D --keypoints N --neighbours N --start images,priors --no-align --split-px PX --no-split --no-complete --fscore --worst N]`
//!
//! `--no-align` keeps the keypoints as detected (no patch alignment of the tracks);
//! `--split-px` sets how far (pixels) a track's observations may miss one point
//! before it is split, `--no-split` keeps the tracks as the matches chain them;
//! `--no-complete` adds no observations where matching found none (no track completion).

use std::error::Error;
use std::path::Path;

use clap::ValueEnum;
use nalgebra::{Isometry3, Similarity3, Vector3};
use twinspect::cloud::Aabb;
use twinspect::reconstruct::{self, BoundsSource, Preset, ReconstructOptions, evaluate};
use twinspect::refine::{self, RefineOptions, StartFrom, bundle::PriorSigma, evaluate::compare_poses};
use twinspect_sim::world::synthetic::{self, NavigationError};
use twinspect_sim::world::{CameraIntrinsics, Scene, Variant};

fn argument(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn flag(name: &str) -> bool {
    std::env::args().any(|a| a == name)
}

/// F-score of the `mvs` cloud of `dir` after `truth_from_cloud` (the
/// gauge the images cannot see: a shared GNSS bias moves the whole model).
/// The reconstruction's volume is the structure's, carried into the
/// cloud's frame: given in the truth's, a half-metre bias would cut a
/// small scene in half.
fn f_score(
    dir: &Path,
    scene: &Scene,
    truth: &[nalgebra::Point3<f64>],
    truth_from_cloud: &Similarity3<f64>,
) -> Result<f64, Box<dyn Error>> {
    let (volume_min, volume_max) = synthetic::structure_volume(scene, 0.05, reconstruct::bounds::GROUND_CLEARANCE_M);
    let cloud_from_truth = truth_from_cloud.inverse();
    let corners: Vec<nalgebra::Point3<f64>> = (0..8)
        .map(|k| {
            let pick = |bit: usize, axis: usize| if k >> bit & 1 == 1 { volume_max[axis] } else { volume_min[axis] };
            cloud_from_truth * nalgebra::Point3::new(pick(0, 0), pick(1, 1), pick(2, 2))
        })
        .collect();
    let min = corners.iter().fold(corners[0], |m, c| m.inf(c));
    let max = corners.iter().fold(corners[0], |m, c| m.sup(c));
    let options = ReconstructOptions::new(Preset::Standard, BoundsSource::Given(Aabb { min, max }));
    let result = reconstruct::reconstruct_mvs(dir, &options, &reconstruct::Silent)?;
    let (min, max) = scene.bounds();
    let moved: Vec<_> = result.cloud.positions.iter().map(|p| truth_from_cloud * p).collect();
    Ok(evaluate::score(&moved, truth, 0.01 * (max - min).norm())?.f_score)
}

/// The `n` frames farthest from the truth after `truth_from_estimate`
/// (attitude first), with what the adjustment had of them.
fn print_worst(
    refinement: &refine::Refinement,
    truth: &[Isometry3<f64>],
    truth_from_estimate: &Similarity3<f64>,
    n: usize,
) {
    let mut rows: Vec<(f64, f64, &refine::FrameResult)> = refinement
        .frames
        .iter()
        .filter_map(|f| {
            let world_from_camera = f.refined?.inverse();
            let t = truth[f.frame_index].inverse();
            let centre_m = (truth_from_estimate * nalgebra::Point3::from(world_from_camera.translation.vector)
                - nalgebra::Point3::from(t.translation.vector))
            .norm();
            let attitude_deg =
                (truth_from_estimate.isometry.rotation * world_from_camera.rotation).angle_to(&t.rotation).to_degrees();
            Some((attitude_deg, centre_m, f))
        })
        .collect();
    rows.sort_by(|a, b| b.0.total_cmp(&a.0));
    for f in refinement.frames.iter().filter(|f| f.refined.is_none()) {
        println!("    frame {:3} rejected: {}", f.frame_index, f.rejected.as_deref().unwrap_or_default());
    }
    for (attitude_deg, centre_m, f) in rows.iter().take(n) {
        println!(
            "    frame {:3}: {attitude_deg:.3}° {centre_m:.3} m; {} observations, reprojection median {:.2} px; prior {:.3} m off",
            f.frame_index,
            f.observations,
            f.after.median_px,
            (f.prior.inverse().translation.vector - truth[f.frame_index].inverse().translation.vector).norm()
        );
    }
}

fn main() -> Result<(), Box<dyn Error>> {
    let views: usize = argument("--views").map_or(Ok(100), |v| v.parse())?;
    let width: u32 = argument("--width").map_or(Ok(640), |v| v.parse())?;
    let height: u32 = argument("--height").map_or(Ok(480), |v| v.parse())?;
    let noise_m: f64 = argument("--noise-m").map_or(Ok(0.5), |v| v.parse())?;
    let bias_m: f64 = argument("--bias-m").map_or(Ok(0.5), |v| v.parse())?;
    let noise_deg: f64 = argument("--noise-deg").map_or(Ok(1.0), |v| v.parse())?;
    let scenes = argument("--scenes").unwrap_or_else(|| "tower,dog,chair".into());
    let mut options = RefineOptions {
        prior: PriorSigma {
            horizontal_m: noise_m.max(0.01),
            vertical_m: noise_m.max(0.01),
            attitude_deg: noise_deg.max(0.01),
        },
        ..RefineOptions::default()
    };
    let starts = argument("--start")
        .unwrap_or_else(|| "images,priors".into())
        .split(',')
        .map(|s| StartFrom::from_str(s, true))
        .collect::<Result<Vec<_>, _>>()?;
    if let Some(n) = argument("--keypoints") {
        options.features.max_keypoints = n.parse()?;
    }
    if flag("--no-align") {
        options.align = None;
    }
    if let Some(px) = argument("--split-px") {
        options.split_tracks_px = Some(px.parse()?);
    }
    if flag("--no-split") {
        options.split_tracks_px = None;
    }
    if flag("--no-complete") {
        options.complete = None;
    }
    if let Some(n) = argument("--neighbours") {
        options.matching.neighbours = n.parse()?;
    }
    println!(
        "{views} views at {width}×{height} px; GNSS bias {bias_m} m, noise {noise_m} m/axis, attitude noise {noise_deg}°/axis; {} threads",
        rayon::current_num_threads()
    );
    println!(
        "| scene | start | frames kept | keypoints/frame | pairs | points | observations/frame | reproj. median px before → after | centre p95 m (abs / aligned) before → after | attitude p95 ° (abs / aligned) before → after | refine s |{}",
        if flag("--fscore") { " F@1% exact / telemetry / refined (aligned) |" } else { "" }
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|{}", if flag("--fscore") { "---|" } else { "" });
    for name in scenes.split(',') {
        let scene = Scene::builtin(name, Variant::Reference)?;
        let intrinsics = CameraIntrinsics::sim_at(width, height);
        let world_from_camera = synthetic::orbit_poses(&scene, &intrinsics, views);
        let error = NavigationError {
            bias_m: Vector3::new(0.8, -0.6, 0.0).normalize() * bias_m,
            noise_m,
            attitude_noise_deg: noise_deg,
            seed: 8,
        };
        let reported = synthetic::degrade(&world_from_camera, &error);
        let dir = tempfile::tempdir()?;
        synthetic::write_capture_reported(&scene, &intrinsics, &world_from_camera, &reported, dir.path())?;
        let truth_poses: Vec<Isometry3<f64>> = world_from_camera.iter().map(Isometry3::inverse).collect();
        for &start in &starts {
            let options = RefineOptions { start, ..options };
            let started = std::time::Instant::now();
            let refinement = refine::refine(dir.path(), &options, &reconstruct::Silent)?;
            let refine_s = started.elapsed().as_secs_f64();
            let kept: Vec<(Isometry3<f64>, Isometry3<f64>, Isometry3<f64>)> = refinement
                .frames
                .iter()
                .filter_map(|f| f.refined.map(|r| (f.prior, r, truth_poses[f.frame_index])))
                .collect();
            let priors: Vec<_> = kept.iter().map(|k| k.0).collect();
            let refined: Vec<_> = kept.iter().map(|k| k.1).collect();
            let truth: Vec<_> = kept.iter().map(|k| k.2).collect();
            let (before, after) = (
                compare_poses(&priors, &truth).ok_or("too few frames")?,
                compare_poses(&refined, &truth).ok_or("too few frames")?,
            );
            let mut row = format!(
                "| {name} | {} | {}/{} | {:.0} | {} | {} | {:.0} | {:.2} → {:.2} | {:.3} / {:.3} → {:.3} / {:.3} | {:.2} / {:.2} → {:.3} / {:.3} | {refine_s:.1} |",
                start.to_possible_value().map_or_else(String::new, |v| v.get_name().to_owned()),
                kept.len(),
                refinement.frames.len(),
                refinement.frames.iter().map(|f| f.keypoints as f64).sum::<f64>() / refinement.frames.len() as f64,
                refinement.pairs.len(),
                refinement.points.len(),
                refinement.after.count as f64 / kept.len() as f64,
                refinement.before.median_px,
                refinement.after.median_px,
                before.absolute.centre_p95_m,
                before.aligned.centre_p95_m,
                after.absolute.centre_p95_m,
                after.aligned.centre_p95_m,
                before.absolute.attitude_p95_deg,
                before.aligned.attitude_p95_deg,
                after.absolute.attitude_p95_deg,
                after.aligned.attitude_p95_deg,
            );
            if flag("--fscore") {
                let samples =
                    synthetic::visible_surface_samples(&scene, &intrinsics, &world_from_camera, 400_000, 2, 7);
                let telemetry = f_score(dir.path(), &scene, &samples, &before.truth_from_estimate)?;
                refine::output::write(&refinement, None)?;
                let refined_f = f_score(dir.path(), &scene, &samples, &after.truth_from_estimate)?;
                let exact = tempfile::tempdir()?;
                synthetic::write_capture(&scene, &intrinsics, &world_from_camera, exact.path())?;
                let exact_f = f_score(exact.path(), &scene, &samples, &Similarity3::identity())?;
                row.push_str(&format!(" {exact_f:.3} / {telemetry:.3} / {refined_f:.3} |"));
            }
            println!("{row}");
            if let Some(a) = refinement.alignment {
                println!(
                    "    keypoints aligned: {} (median shift {:.2} px), left as detected: {}",
                    a.aligned, a.median_shift_px, a.kept
                );
            }
            if let Some(c) = refinement.completion {
                println!(
                    "    tracks completed: {} observations added to {} tracks ({} tried)",
                    c.added, c.tracks_extended, c.tried
                );
            }
            if let Some(n) = argument("--worst") {
                print_worst(&refinement, &truth_poses, &after.truth_from_estimate, n.parse()?);
            }
        }
    }
    Ok(())
}
