//! `reconstruct` (the `mvs` and `field` backends) on exact-pose captures
//! the simulator renders: the cloud lies on the truth mesh and covers what
//! the cameras saw; the radiance field renders held-out views and saves a
//! checkpoint that reads back; the `twinspect reconstruct` binary writes a
//! PLY other tools read; a capture with nothing usable fails naming the file.

use std::path::Path;

use nalgebra::Point3;
use twinspect::cloud::Aabb;
use twinspect::reconstruct::field::{self, FieldParams, reconstruct_field};
use twinspect::reconstruct::{self, BoundsSource, Preset, ReconstructOptions, evaluate};
use twinspect_sim::world::{CameraIntrinsics, Scene, Variant, synthetic};

/// Renders `views` exact-pose frames of `scene` at `width` × `height` into `dir`;
/// returns the visible truth samples.
fn capture(scene: &Scene, views: usize, width: u32, height: u32, dir: &Path) -> Vec<Point3<f64>> {
    let intrinsics = CameraIntrinsics::sim_at(width, height);
    let poses = synthetic::orbit_poses(scene, &intrinsics, views);
    synthetic::write_capture(scene, &intrinsics, &poses, dir).unwrap();
    synthetic::visible_surface_samples(scene, &intrinsics, &poses, 200_000, 2, 7)
}

fn structure_bounds(scene: &Scene) -> Aabb {
    let (min, max) = synthetic::structure_volume(scene, 0.05, reconstruct::bounds::GROUND_CLEARANCE_M);
    Aabb { min, max }
}

/// The tower rendered from 36 exact poses at 240 × 180 into `dir`: the
/// scene, its visible truth samples and its volume.
fn small_tower_capture(dir: &Path) -> (Scene, Vec<Point3<f64>>, Aabb) {
    let scene = Scene::builtin("tower", Variant::Reference).unwrap();
    let truth = capture(&scene, 36, 240, 180, dir);
    let bounds = structure_bounds(&scene);
    (scene, truth, bounds)
}

#[test]
fn multi_view_stereo_of_the_tower_lies_on_the_truth_mesh_and_covers_what_the_cameras_saw() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, truth, bounds) = small_tower_capture(dir.path());
    let options = ReconstructOptions::new(Preset::Standard, BoundsSource::Given(bounds));
    let result = reconstruct::reconstruct_mvs(dir.path(), &options, &reconstruct::Silent).unwrap();
    let diagonal_m = bounds.diagonal_m();
    let score = evaluate::score(&result.cloud.positions, &truth, 0.01 * diagonal_m).unwrap();
    println!(
        "tower, 36 views 240×180: {} points; accuracy {:.3} % of the diagonal, completeness {:.3} %, \
         precision {:.3}, recall {:.3}, F {:.3}; read {:.1} s, depth {:.1} s, fusion {:.1} s",
        result.cloud.len(),
        100.0 * score.accuracy_mean_m / diagonal_m,
        100.0 * score.completeness_mean_m / diagonal_m,
        score.precision,
        score.recall,
        score.f_score,
        result.times.read_s,
        result.times.depth_s,
        result.times.fuse_s
    );
    assert!(result.cloud.normals.is_some() && result.cloud.colors.is_some());
    // At 240 × 180 px the lattice's members are 1–3 px wide; these bounds
    // sit under what this capture gives (accuracy 0.27 %, F 0.90; with a
    // plain matching window 0.38 %, F 0.91), and the targets are
    // measured by benches/reconstruct.rs at 320 × 240.
    assert!(score.accuracy_mean_m <= 0.007 * diagonal_m, "{score:?}");
    assert!(score.f_score >= 0.88, "{score:?}");

    // The pixel footprint: the surface lies between the cameras and the
    // structure's centre (fx = 180 px at 240 × 180).
    let intrinsics = CameraIntrinsics::sim_at(240, 180);
    let centre = bounds.min + 0.5 * (bounds.max - bounds.min);
    let mut distances_m: Vec<f64> = synthetic::orbit_poses(&scene, &intrinsics, 36)
        .iter()
        .map(|pose| (Point3::from(pose.translation.vector) - centre).norm())
        .collect();
    distances_m.sort_by(f64::total_cmp);
    let to_centre_m_px = distances_m[distances_m.len() / 2] / intrinsics.fx_px;
    let footprint = result.pixel_footprint_m;
    assert!(footprint < to_centre_m_px && footprint > 0.5 * to_centre_m_px, "{footprint} against {to_centre_m_px}");
    // The cloud records what it resolves: one matching window at that footprint.
    assert_eq!(result.cloud.resolution_m, Some(options.mvs.window_px() as f64 * footprint));
}

#[test]
fn planes_parallel_to_the_ground_bring_the_towers_cloud_closer_to_the_truth_than_fronto_parallel_planes_alone() {
    let dir = tempfile::tempdir().unwrap();
    let (_, truth, bounds) = small_tower_capture(dir.path());
    let diagonal_m = bounds.diagonal_m();
    let accuracy_percent = |ground_planes: usize| {
        let mut options = ReconstructOptions::new(Preset::Standard, BoundsSource::Given(bounds));
        options.mvs.ground_planes = ground_planes;
        // The sweep alone: the slanted-plane refinement after it finds much
        // of what the ground planes do (0.257 % against 0.283 % with it).
        options.mvs.refine_passes = 0;
        let result = reconstruct::reconstruct_mvs(dir.path(), &options, &reconstruct::Silent).unwrap();
        let score = evaluate::score(&result.cloud.positions, &truth, 0.01 * diagonal_m).unwrap();
        (100.0 * score.accuracy_mean_m / diagonal_m, score.f_score)
    };
    let (with_ground, f_with) = accuracy_percent(48);
    let (fronto_only, f_without) = accuracy_percent(0);
    println!(
        "tower accuracy {with_ground:.3} % (F {f_with:.3}) with ground planes, {fronto_only:.3} % (F {f_without:.3}) without"
    );
    assert!(with_ground < 0.9 * fronto_only, "{with_ground:.3} % against {fronto_only:.3} %");
    assert!(f_with >= f_without - 0.01, "F {f_with:.3} against {f_without:.3}");
}

#[test]
fn the_reconstruct_command_writes_a_ply_and_refuses_a_capture_with_no_usable_frame() {
    let scene = Scene::builtin("dog", Variant::Reference).unwrap();
    let dir = tempfile::tempdir().unwrap();
    capture(&scene, 18, 160, 120, dir.path());
    // Into a folder that does not exist yet: the command makes it.
    let out = dir.path().join("models").join("dog.ply");
    let b = structure_bounds(&scene);
    let bounds = format!("{},{},{},{},{},{}", b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z);
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["--quiet", "reconstruct"])
        .arg(dir.path())
        .args(["--out"])
        .arg(&out)
        .args(["--preset", "fast", "--bounds", &bounds])
        .status()
        .unwrap();
    assert!(status.success());
    let cloud = twinspect::cloud::ply::read(&out).unwrap();
    assert!(cloud.len() > 1000, "{} points", cloud.len());
    assert!(cloud.resolution_m.is_some_and(|r| r > 0.0), "the PLY records the model's resolution");
    assert!(cloud.positions.iter().all(|p| b.contains(p)), "points outside the volume");

    // Every image gone: the command fails naming transforms.json, writes nothing.
    std::fs::remove_dir_all(dir.path().join("images")).unwrap();
    let empty_out = dir.path().join("none.ply");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["--quiet", "reconstruct"])
        .arg(dir.path())
        .arg("--out")
        .arg(&empty_out)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("transforms.json") && stderr.contains("no usable frame"), "{stderr}");
    assert!(!empty_out.exists());
}

#[test]
fn the_real_fox_capture_is_read_undistorted_and_reconstructed_inside_its_cameras_common_view() {
    // instant-ngp's fox: 67 phone photos, intrinsics at the top level,
    // OPENCV distortion, no camera_model key, OpenGL camera-to-world.
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/nerf-fox");
    let capture = reconstruct::input::read_capture(&dir, 320).unwrap();
    assert_eq!((capture.views.len(), capture.skipped.len()), (67, 0), "{:?}", capture.skipped);
    let camera = capture.views[0].camera;
    assert_eq!((camera.width_px, camera.height_px), (180, 320));
    assert!((camera.fx_px - 1375.52 / 6.0).abs() < 1e-6, "{camera:?}");
    let options = ReconstructOptions::new(Preset::Fast, BoundsSource::Auto);
    let result = reconstruct::reconstruct_mvs(&dir, &options, &reconstruct::Silent).unwrap();
    println!(
        "fox: {} points from {} views in a {:.2}-unit volume (depth {:.1} s)",
        result.cloud.len(),
        result.views,
        result.bounds.diagonal_m(),
        result.times.depth_s
    );
    assert!(result.cloud.len() > 5_000, "{} points", result.cloud.len());
    assert!(result.cloud.positions.iter().all(|p| result.bounds.contains(p)));
}

#[test]
fn ctrl_c_stops_the_reconstruction_between_views_and_writes_nothing() {
    let scene = Scene::builtin("tower", Variant::Reference).unwrap();
    let dir = tempfile::tempdir().unwrap();
    capture(&scene, 36, 240, 180, dir.path());
    let out = dir.path().join("tower.ply");
    let b = structure_bounds(&scene);
    let bounds = format!("{},{},{},{},{},{}", b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z);
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .arg("reconstruct")
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .args(["--preset", "high", "--bounds", &bounds])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Well inside the depth maps (the high preset takes tens of seconds here).
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let status = std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let started = std::time::Instant::now();
    let output = child.wait_with_output().unwrap();
    assert!(started.elapsed() < std::time::Duration::from_secs(20), "it did not stop promptly");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("stopped before the end"), "{stderr}");
    assert!(!out.exists(), "a cloud was written after Ctrl-C");
}

/// A field schedule small enough for the test profile: a 64-point lattice, two stages.
fn small_field_params() -> FieldParams {
    let mut params = FieldParams::for_preset(Preset::Fast);
    params.train.final_points = 64;
    params.train.stages = vec![(0.5, 500), (1.0, 300)];
    params.train.batch_rays = 2048;
    params
}

#[test]
fn the_radiance_field_renders_held_out_views_and_its_points_lie_on_the_truth() {
    let scene = Scene::builtin("dog", Variant::Reference).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let truth = capture(&scene, 40, 160, 120, dir.path());
    let bounds = structure_bounds(&scene);
    let options = ReconstructOptions::new(Preset::Fast, BoundsSource::Given(bounds));
    let result = reconstruct_field(dir.path(), &options, &small_field_params(), &reconstruct::Silent).unwrap();
    let cloud = &result.reconstruction.cloud;
    let diagonal_m = bounds.diagonal_m();
    let score = evaluate::score(&cloud.positions, &truth, 0.01 * diagonal_m).unwrap();
    let psnr = result.mean_psnr_db().unwrap();
    println!(
        "dog field, 36 + 4 views 160×120, 64-point lattice: {} points, accuracy {:.3} % of the diagonal, \
         completeness {:.3} %, F {:.3}, held-out PSNR {psnr:.2} dB, train {:.1} s, mse per stage {:?}",
        cloud.len(),
        100.0 * score.accuracy_mean_m / diagonal_m,
        100.0 * score.completeness_mean_m / diagonal_m,
        score.f_score,
        result.reconstruction.times.train_s,
        result.train.stage_mse
    );
    // One view in ten held out (4 of 40), the other 36 trained on.
    assert_eq!((result.heldout.len(), result.reconstruction.views), (4, 36));
    assert!(result.heldout.iter().all(|h| h.rgb8.len() == 160 * 120 * 3));
    assert!(cloud.positions.iter().all(|p| bounds.contains(p)), "points outside the volume");
    assert!(cloud.normals.is_some() && cloud.colors.is_some());
    // Bounds under what this small schedule gives; the targets are
    // measured at 320 × 240 with the standard preset by benches/reconstruct.rs.
    // (This capture gives 25.9 dB, accuracy 0.41 %, F 0.91.)
    assert!(psnr >= 23.0, "held-out PSNR {psnr:.2} dB");
    assert!(score.accuracy_mean_m <= 0.01 * diagonal_m && score.f_score >= 0.8, "{score:?}");
    let later_stage_is_better = result.train.stage_mse[1] < result.train.stage_mse[0];
    assert!(later_stage_is_better, "the finer stage fits better: {:?}", result.train.stage_mse);

    // The artefacts: a checkpoint that reads back as the trained field, the renders, the summary.
    let out = dir.path().join("field");
    field::output::write(&out, &result).unwrap();
    assert_eq!(field::checkpoint::read(&out.join("checkpoint.bin")).unwrap(), result.field);
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("field.json")).unwrap()).unwrap();
    assert!((summary["heldout_psnr_mean_db"].as_f64().unwrap() - psnr).abs() < 1e-9);
    // The held-out views' exposure is the training views' mean, and is written down.
    let written: Vec<f64> =
        summary["heldout_exposure"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let mean = result.train.mean_exposure();
    assert!(written.len() == 6 && written.iter().zip(mean).all(|(w, m)| (w - f64::from(m)).abs() < 1e-6));
    for entry in summary["heldout"].as_array().unwrap() {
        let png = image::open(out.join(entry["png"].as_str().unwrap())).unwrap();
        assert_eq!((png.width(), png.height()), (160, 120));
    }
}

#[test]
fn the_hybrid_field_starts_from_stereo_and_its_cloud_meets_the_field_tests_bounds_in_half_the_steps() {
    let scene = Scene::builtin("dog", Variant::Reference).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let truth = capture(&scene, 40, 160, 120, dir.path());
    let bounds = structure_bounds(&scene);
    let options = ReconstructOptions::new(Preset::Fast, BoundsSource::Given(bounds));
    let mut params = FieldParams::hybrid_for_preset(Preset::Fast);
    params.train.final_points = 64;
    params.train.stages = vec![(0.5, 200), (1.0, 200)];
    params.train.batch_rays = 2048;
    let result = reconstruct_field(dir.path(), &options, &params, &reconstruct::Silent).unwrap();
    let cloud = &result.reconstruction.cloud;
    let diagonal_m = bounds.diagonal_m();
    let score = evaluate::score(&cloud.positions, &truth, 0.01 * diagonal_m).unwrap();
    let psnr = result.mean_psnr_db().unwrap();
    println!(
        "dog hybrid, 36 + 4 views 160×120, 64-point lattice, 400 steps: {} points, accuracy {:.3} % of the \
         diagonal, completeness {:.3} %, F {:.3}, held-out PSNR {psnr:.2} dB, prior {:.1} s, train {:.1} s, \
         samples per ray {:?}, occupied {:.3}",
        cloud.len(),
        100.0 * score.accuracy_mean_m / diagonal_m,
        100.0 * score.completeness_mean_m / diagonal_m,
        score.f_score,
        result.reconstruction.times.prior_s,
        result.reconstruction.times.train_s,
        result.train.samples_per_ray,
        result.train.occupied_fraction
    );
    assert!(result.reconstruction.times.prior_s > 0.0, "the stereo prior ran");
    assert_eq!(result.train.iterations, 400);
    // Half the plain field test's 800 steps, its cloud within that test's bounds. At this
    // size the hybrid's cloud is the weaker of the two (this capture gives 26.4 dB, accuracy
    // 0.61 %, F 0.83, against the field's 25.9 dB, 0.41 %, 0.91); at the benchmark's
    // 320 × 240 it is the more accurate one (benches/reconstruct.rs, the README's table).
    // Rendered with the identity exposure instead of the training views' mean, its
    // held-out views gave 22.6 dB.
    assert!(psnr >= 25.0, "held-out PSNR {psnr:.2} dB");
    assert!(score.accuracy_mean_m <= 0.01 * diagonal_m && score.f_score >= 0.8, "{score:?}");
    assert!(cloud.positions.iter().all(|p| bounds.contains(p)), "points outside the volume");
}

#[test]
fn the_reconstruct_command_trains_a_field_and_writes_its_cloud_checkpoint_and_renders() {
    let scene = Scene::builtin("dog", Variant::Reference).unwrap();
    let dir = tempfile::tempdir().unwrap();
    capture(&scene, 20, 120, 90, dir.path());
    let out = dir.path().join("dog.ply");
    let b = structure_bounds(&scene);
    let bounds = format!("{},{},{},{},{},{}", b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z);
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["--quiet", "reconstruct"])
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .args(["--backend", "field", "--preset", "fast", "--field-iterations", "400", "--bounds", &bounds])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("held-out PSNR"), "{stdout}");
    let cloud = twinspect::cloud::ply::read(&out).unwrap();
    assert!(!cloud.is_empty() && cloud.positions.iter().all(|p| b.contains(p)));
    let field_dir = dir.path().join("dog.field");
    assert!(field::checkpoint::read(&field_dir.join("checkpoint.bin")).is_ok());
    assert!(field_dir.join("field.json").is_file() && field_dir.join("heldout/0005.png").is_file());
}
