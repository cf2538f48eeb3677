//! `refine` on the simulator's renders with degraded navigation: the
//! images are taken at the true poses, transforms.json carries the poses
//! with GNSS noise and bias and attitude noise, and the bundle adjustment
//! must bring the cameras back onto the images. Bad input (cameras with
//! no baseline, a frame that matches nothing) fails or is rejected with a
//! reason; the command writes the refined dataset and keeps the prior.

use std::path::Path;

use nalgebra::{Isometry3, Vector3};
use serde_json::Value;
use twinspect::reconstruct::input::opengl_camera_to_world;
use twinspect::reconstruct::input::read_capture;
use twinspect::refine::{self, RefineOptions, bundle::PriorSigma, evaluate::compare_poses};
use twinspect_sim::world::synthetic::{self, NavigationError};
use twinspect_sim::world::{CameraIntrinsics, Scene, Variant};

/// Runs the binary quietly with `args`.
fn twinspect(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_twinspect")).arg("--quiet").args(args).output().unwrap()
}

/// A temporary path as a command-line argument (tempfile's are UTF-8 here).
fn arg(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// Renders `views` true-pose frames of the tower into `dir` with degraded
/// poses in transforms.json (a shared GNSS bias of 0.4 m, `noise_m` per
/// axis, `noise_deg` of attitude); returns the true camera-from-world poses.
fn degraded_capture(
    views: usize,
    width: u32,
    height: u32,
    dir: &Path,
    noise_m: f64,
    noise_deg: f64,
) -> Vec<Isometry3<f64>> {
    let scene = Scene::builtin("tower", Variant::Reference).unwrap();
    let intrinsics = CameraIntrinsics::sim_at(width, height);
    let world_from_camera = synthetic::orbit_poses(&scene, &intrinsics, views);
    let error =
        NavigationError { bias_m: Vector3::new(0.3, -0.2, 0.15), noise_m, attitude_noise_deg: noise_deg, seed: 42 };
    let reported = synthetic::degrade(&world_from_camera, &error);
    synthetic::write_capture_reported(&scene, &intrinsics, &world_from_camera, &reported, dir).unwrap();
    world_from_camera.iter().map(Isometry3::inverse).collect()
}

fn rewrite_poses(dir: &Path, world_from_camera: &[Isometry3<f64>]) {
    let path = dir.join("transforms.json");
    let mut transforms: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for (frame, pose) in transforms["frames"].as_array_mut().unwrap().iter_mut().zip(world_from_camera) {
        frame["transform_matrix"] = serde_json::json!(opengl_camera_to_world(&pose.inverse()));
    }
    std::fs::write(&path, transforms.to_string()).unwrap();
}

#[test]
fn degraded_navigation_is_refined_onto_the_images_and_the_dataset_keeps_its_prior() {
    let dir = tempfile::tempdir().unwrap();
    let truth = degraded_capture(72, 480, 360, dir.path(), 0.5, 1.0);
    let original = std::fs::read_to_string(dir.path().join("transforms.json")).unwrap();
    let options = RefineOptions {
        prior: PriorSigma { horizontal_m: 0.5, vertical_m: 0.5, attitude_deg: 1.0 },
        ..RefineOptions::default()
    };
    let refinement = refine::refine(dir.path(), &options, &twinspect::reconstruct::Silent).unwrap();
    assert!(refinement.after.median_px < 0.5, "median reprojection {:.3} px", refinement.after.median_px);
    assert!(
        refinement.before.median_px > 3.0 * refinement.after.median_px,
        "{:?} → {:?}",
        refinement.before,
        refinement.after
    );
    let rejected: Vec<&str> = refinement.frames.iter().filter_map(|f| f.rejected.as_deref()).collect();
    assert!(rejected.is_empty(), "{rejected:?}");
    // An orbit fixes the frame: nothing is left to the priors alone.
    assert!(refinement.warnings.is_empty(), "{:?}", refinement.warnings);

    // The shared bias is not observable from images (the priors hold the
    // frame), so poses are judged after the similarity that best maps the
    // refined centres onto the true ones, and against the priors judged the same way.
    let refined: Vec<Isometry3<f64>> = refinement.frames.iter().map(|f| f.refined.unwrap()).collect();
    let priors: Vec<Isometry3<f64>> = refinement.frames.iter().map(|f| f.prior).collect();
    let after = compare_poses(&refined, &truth).unwrap();
    let before = compare_poses(&priors, &truth).unwrap();
    assert!(
        after.aligned.centre_p95_m < before.aligned.centre_p95_m / 10.0,
        "centres {:?} → {:?}",
        before.aligned,
        after.aligned
    );
    assert!(after.aligned.attitude_p95_deg < 0.2, "attitude {:?} → {:?}", before.aligned, after.aligned);

    // Written in place: the prior kept byte for byte, the refined poses
    // readable by reconstruction, the report and the sparse cloud beside.
    let written = refine::output::write(&refinement, None).unwrap();
    assert_eq!(written.frames_kept, truth.len());
    assert_eq!(std::fs::read_to_string(dir.path().join("transforms.prior.json")).unwrap(), original);
    let reread = read_capture(dir.path(), 480).unwrap();
    for (view, pose) in reread.views.iter().zip(&refined) {
        assert!((view.camera_from_world.translation.vector - pose.translation.vector).norm() < 1e-9);
    }
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("refine.json")).unwrap()).unwrap();
    assert_eq!(report["frames"].as_array().unwrap().len(), truth.len());
    assert!(report["reprojection_after"]["median_px"].as_f64().unwrap() < 0.5);
    // The keypoint alignment ran (on by default) and the report says how many it moved.
    let alignment = refinement.alignment.expect("the keypoints were aligned");
    assert!(alignment.aligned > 0 && alignment.kept > 0, "{alignment:?}");
    assert_eq!(report["keypoint_alignment"]["aligned"].as_u64(), Some(alignment.aligned as u64));
    assert_eq!(report["keypoint_alignment"]["kept"].as_u64(), Some(alignment.kept as u64));
    // So did the track completion (on by default): it added observations
    // where matching had found none, and the report says how many.
    let completion = refinement.completion.expect("the tracks were completed");
    assert!(completion.added > 0 && completion.tried >= completion.added, "{completion:?}");
    assert_eq!(report["track_completion"]["added"].as_u64(), Some(completion.added as u64));
    let sparse = twinspect::cloud::ply::read(&dir.path().join("sparse.ply")).unwrap();
    assert_eq!(sparse.len(), refinement.points.len());
    // Each point carries the frames that see it: two at least, and the
    // tracks of a 20-frame orbit run longer than that.
    let views = &sparse.scalars.iter().find(|s| s.name == "views").expect("a views field").values;
    assert!(views.iter().all(|&v| v >= 2.0), "a point seen once");
    assert!(views.iter().any(|&v| v >= 3.0), "no point seen thrice");
    let written: Vec<f64> = refinement.views_per_point.iter().map(|&v| v as f64).collect();
    assert_eq!(views, &written);

    // A second run starts from the prior again, not from its own output.
    let again = refine::refine(dir.path(), &options, &twinspect::reconstruct::Silent).unwrap();
    assert_eq!(again.prior_name, "transforms.prior.json");
    assert!((again.before.median_px - refinement.before.median_px).abs() < 1e-6);
}

#[test]
fn a_frame_that_matches_nothing_is_rejected_with_its_reason_and_left_out_of_the_refined_dataset() {
    let dir = tempfile::tempdir().unwrap();
    degraded_capture(48, 320, 240, dir.path(), 0.1, 0.3);
    // Frame 5 becomes a flat grey image: no keypoint, nothing to match.
    image::RgbImage::from_pixel(320, 240, image::Rgb([128, 128, 128]))
        .save(dir.path().join("images/0005.png"))
        .unwrap();
    let refinement = refine::refine(dir.path(), &RefineOptions::default(), &twinspect::reconstruct::Silent).unwrap();
    let blank = refinement.frames.iter().find(|f| f.frame_index == 5).unwrap();
    assert!(blank.refined.is_none());
    assert!(blank.rejected.as_deref().unwrap().contains("matched no other frame"), "{:?}", blank.rejected);
    let out = dir.path().join("refined");
    let written = refine::output::write(&refinement, Some(&out)).unwrap();
    // Frames beside the blank one may be too poorly seen to keep; the rest are refined.
    assert_eq!(written.frames_kept + written.frames_rejected, 48);
    assert!(
        written.frames_kept >= 44,
        "{:?}",
        refinement.frames.iter().filter_map(|f| f.rejected.as_deref()).collect::<Vec<_>>()
    );
    let transforms: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("transforms.json")).unwrap()).unwrap();
    let files: Vec<&str> =
        transforms["frames"].as_array().unwrap().iter().map(|f| f["file_path"].as_str().unwrap()).collect();
    assert!(!files.contains(&"images/0005.png") && files.len() == written.frames_kept);
    // The copy is a dataset of its own: its images were copied beside it.
    assert_eq!(read_capture(&out, 320).unwrap().views.len(), written.frames_kept);
    // A folder that is not empty is refused rather than mixed into.
    let refused = refine::output::write(&refinement, Some(&out)).unwrap_err().to_string();
    assert!(refused.contains("not empty"), "{refused}");
}

#[test]
fn cameras_on_one_line_are_refined_on_their_attitude_priors_and_the_report_says_so() {
    // A straight pass beside the tower: 24 frames along a line 8 m long,
    // each turned to the tower's centre, with 0.1 m and 0.3° of noise.
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::builtin("tower", Variant::Reference).unwrap();
    let intrinsics = CameraIntrinsics::sim_at(320, 240);
    let (centre, radius_m, half_fov) = twinspect_sim::world::render::framing(&scene, &intrinsics);
    let distance_m = radius_m / (0.9 * half_fov).sin();
    let world_from_camera: Vec<Isometry3<f64>> = (0..24)
        .map(|i| {
            let eye = centre + Vector3::new(-4.0 + 8.0 * f64::from(i) / 23.0, -distance_m, 0.3 * distance_m);
            twinspect_sim::world::world_from_camera_looking_at(&eye, &centre).unwrap()
        })
        .collect();
    let error = NavigationError { bias_m: Vector3::zeros(), noise_m: 0.1, attitude_noise_deg: 0.3, seed: 7 };
    // The reported centres on the line too (a straight pass's telemetry).
    let reported: Vec<Isometry3<f64>> = synthetic::degrade(&world_from_camera, &error)
        .into_iter()
        .zip(&world_from_camera)
        .map(|(r, t)| Isometry3::from_parts(t.translation, r.rotation))
        .collect();
    synthetic::write_capture_reported(&scene, &intrinsics, &world_from_camera, &reported, dir.path()).unwrap();
    let options = RefineOptions {
        prior: PriorSigma { horizontal_m: 0.1, vertical_m: 0.1, attitude_deg: 0.3 },
        ..RefineOptions::default()
    };
    let refinement = refine::refine(dir.path(), &options, &twinspect::reconstruct::Silent).unwrap();
    assert!(refinement.frames.iter().all(|f| f.refined.is_some()), "every frame refined");
    assert_eq!(refinement.warnings.len(), 1, "{:?}", refinement.warnings);
    assert!(
        refinement.warnings[0].contains("one line") && refinement.warnings[0].contains("8.00 m"),
        "{:?}",
        refinement.warnings
    );
    refine::output::write(&refinement, None).unwrap();
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("refine.json")).unwrap()).unwrap();
    assert_eq!(report["warnings"], serde_json::json!(refinement.warnings));
}

#[test]
fn cameras_with_no_baseline_fail_naming_the_capture_and_why() {
    let dir = tempfile::tempdir().unwrap();
    let truth = degraded_capture(12, 320, 240, dir.path(), 0.0, 0.0);
    // Every prior at the first camera's centre, looking where it looked.
    let world_from_camera: Vec<Isometry3<f64>> = truth.iter().map(|_| truth[0].inverse()).collect();
    rewrite_poses(dir.path(), &world_from_camera);
    let error =
        refine::refine(dir.path(), &RefineOptions::default(), &twinspect::reconstruct::Silent).unwrap_err().to_string();
    assert!(error.contains("transforms.json") && error.contains("too few matches"), "{error}");
    assert!(error.contains("no baseline"), "{error}");
    // Nothing was written.
    assert!(!dir.path().join("transforms.prior.json").exists() && !dir.path().join("refine.json").exists());
}

#[test]
fn the_refine_command_writes_a_refined_copy_and_leaves_the_capture_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("capture");
    degraded_capture(48, 320, 240, &capture, 0.2, 0.5);
    let original = std::fs::read_to_string(capture.join("transforms.json")).unwrap();
    let out = dir.path().join("refined");
    let priors = ["--prior-horizontal-m", "0.2", "--prior-vertical-m", "0.2", "--prior-attitude-deg", "0.5"];
    let output = twinspect(&[&["refine", arg(&capture), "--out", arg(&out)][..], &priors].concat());
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("frames refined") && stdout.contains("reprojection median"), "{stdout}");
    assert_eq!(std::fs::read_to_string(out.join("transforms.prior.json")).unwrap(), original);
    assert!(
        out.join("images/0000.png").is_file() && out.join("refine.json").is_file() && out.join("sparse.ply").is_file()
    );
    assert_eq!(std::fs::read_to_string(capture.join("transforms.json")).unwrap(), original);
    assert!(!capture.join("transforms.prior.json").exists());
    let aligned: Value = serde_json::from_str(&std::fs::read_to_string(out.join("refine.json")).unwrap()).unwrap();
    assert!(aligned["keypoint_alignment"]["aligned"].as_u64().unwrap() > 0, "{}", aligned["keypoint_alignment"]);

    // Refined into `name` with `flag`; its refine.json.
    let refined_with = |name: &str, flag: &str| -> Value {
        let out = dir.path().join(name);
        let output = twinspect(&[&["refine", arg(&capture), "--out", arg(&out), flag][..], &priors].concat());
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
        serde_json::from_str(&std::fs::read_to_string(out.join("refine.json")).unwrap()).unwrap()
    };
    // --no-keypoint-alignment leaves the keypoints as detected, and says so.
    let report = refined_with("as-detected", "--no-keypoint-alignment");
    assert!(report["keypoint_alignment"].is_null(), "{}", report["keypoint_alignment"]);
    // Without the alignment's patches there is no completion either.
    assert!(report["track_completion"].is_null(), "{}", report["track_completion"]);

    // --no-track-completion keeps the alignment and adds no observations.
    let report = refined_with("as-matched", "--no-track-completion");
    assert!(report["track_completion"].is_null() && report["keypoint_alignment"].is_object(), "{report}");
    assert!(aligned["track_completion"]["added"].as_u64().unwrap() > 0, "{}", aligned["track_completion"]);

    // A folder with no transforms.json: a clear error naming it, nothing written.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let output = twinspect(&["refine", arg(&empty)]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("transforms.json"), "{stderr}");
    assert_eq!(std::fs::read_dir(&empty).unwrap().count(), 0);
}

#[test]
fn reconstruct_with_refine_first_refines_the_capture_in_place_with_the_given_priors_then_writes_the_cloud() {
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("capture");
    degraded_capture(48, 320, 240, &capture, 0.2, 0.5);
    let original = std::fs::read_to_string(capture.join("transforms.json")).unwrap();
    let cloud = dir.path().join("cloud.ply");
    let priors = ["--prior-horizontal-m", "0.2", "--prior-vertical-m", "0.2", "--prior-attitude-deg", "0.5"];
    let output = twinspect(
        &[&["reconstruct", arg(&capture), "--out", arg(&cloud), "--preset", "fast", "--refine"][..], &priors].concat(),
    );
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    assert_eq!(std::fs::read_to_string(capture.join("transforms.prior.json")).unwrap(), original);
    let report: Value = serde_json::from_str(&std::fs::read_to_string(capture.join("refine.json")).unwrap()).unwrap();
    assert_eq!(report["prior_sigma"]["horizontal_m"], 0.2, "{report}");
    assert_ne!(std::fs::read_to_string(capture.join("transforms.json")).unwrap(), original);
    assert!(twinspect::cloud::read(&cloud).unwrap().len() > 1000);
}

#[test]
fn a_focal_length_written_four_percent_long_is_refined_back_with_the_poses_and_written_into_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("capture");
    degraded_capture(48, 320, 240, &capture, 0.02, 0.1);
    // The calibration in the file is 4 % off; the images were taken with the true one.
    let path = capture.join("transforms.json");
    let mut transforms: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let true_focal_px = transforms["fl_x"].as_f64().unwrap();
    transforms["fl_x"] = (true_focal_px * 1.04).into();
    transforms["fl_y"] = (transforms["fl_y"].as_f64().unwrap() * 1.04).into();
    std::fs::write(&path, transforms.to_string()).unwrap();
    let priors = ["--prior-horizontal-m", "0.02", "--prior-vertical-m", "0.02", "--prior-attitude-deg", "0.1"];
    let output = twinspect(&[&["refine", arg(&capture), "--intrinsics", "focal"][..], &priors].concat());
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let refined: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let written_px = refined["fl_x"].as_f64().unwrap();
    // From 4 % off to under 0.6 % (the small frames' pixel noise and the
    // 2 cm position priors limit how well scale and focal length separate:
    // it lands 0.49–0.53 % long as the set of matched pairs changes).
    assert!(
        (written_px / true_focal_px - 1.0).abs() < 0.006,
        "fl_x written {written_px} px, true {true_focal_px} px, file had {}",
        true_focal_px * 1.04
    );
    assert_eq!(refined["k1"], 0.0, "focal mode leaves the distortion alone");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(capture.join("refine.json")).unwrap()).unwrap();
    assert_eq!(report["intrinsics"]["mode"], "focal", "{}", report["intrinsics"]);
    assert_eq!(report["intrinsics"]["written"]["fl_x"], refined["fl_x"]);
    let median_px = report["reprojection_after"]["median_px"].as_f64().unwrap();
    assert!(median_px < 0.5, "median reprojection {median_px} px");
}

#[test]
fn the_brighton_beach_dji_photos_import_as_a_dataset_with_their_gps_and_gimbal_attitude_as_poses() {
    let photos = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/drone-brighton-beach/images");
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("capture");
    let output = twinspect(&["import-photos", arg(&photos), "--out", arg(&capture)]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("18 photos imported (0 skipped)"), "{stdout}");
    let transforms: Value =
        serde_json::from_str(&std::fs::read_to_string(capture.join("transforms.json")).unwrap()).unwrap();
    // FC300S, "20 mm" on 4000 px: 2222 px.
    assert!((transforms["fl_x"].as_f64().unwrap() - 2222.2).abs() < 0.1, "{}", transforms["fl_x"]);
    assert_eq!((transforms["w"].as_u64(), transforms["h"].as_u64()), (Some(4000), Some(2250)));
    // DJI_0018 is the origin; DJI_0023 is five shots up the first line, to the north-east.
    let capture_read = read_capture(&capture, 1000).unwrap();
    assert_eq!(capture_read.views.len(), 18);
    let first = &capture_read.views[0];
    assert!(first.centre().norm() < 1e-6, "{}", first.centre());
    assert!((first.forward() - -Vector3::z()).norm() < 0.01, "nadir: {}", first.forward());
    let line = capture_read.views[5].centre();
    let bearing_deg = line.x.atan2(line.y).to_degrees();
    assert!(line.xy().norm() > 50.0 && (bearing_deg - 45.0).abs() < 5.0, "{line}: bearing {bearing_deg}°");
    // The image's top points along the camera heading (45°, the flight line).
    let up = first.camera_from_world.inverse().rotation * -Vector3::y();
    assert!((up.x.atan2(up.y).to_degrees() - 45.0).abs() < 1.0, "image top {up}");
}
