//! The `nerfstudio` backend through the binary: a run's export (the fixture
//! in `tests/fixtures/nerfstudio/`, written as nerfstudio writes it) mapped
//! back into the capture's world frame and cropped to its volume; without
//! nerfstudio installed, the backend says how to install it.

use std::path::Path;

use twinspect_sim::world::{CameraIntrinsics, Scene, Variant, synthetic};

/// The fixture's world box (make_fixture.py): centre and half sizes, metres.
const CENTRE: [f64; 3] = [5.0, -3.0, 1.5];
const HALF: [f64; 3] = [1.0, 0.5, 1.5];

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/nerfstudio").join(name)
}

/// A small capture for the command to read (its frames and poses; the volume is given).
fn small_capture(dir: &Path) {
    let scene = Scene::builtin("dog", Variant::Reference).unwrap();
    let intrinsics = CameraIntrinsics::sim_at(64, 48);
    let poses = synthetic::orbit_poses(&scene, &intrinsics, 6);
    synthetic::write_capture(&scene, &intrinsics, &poses, dir).unwrap();
}

#[test]
fn a_nerfstudio_export_is_mapped_back_into_the_captures_frame_and_cropped_to_its_volume() {
    let dir = tempfile::tempdir().unwrap();
    small_capture(dir.path());
    let out = dir.path().join("ns.ply");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["--quiet", "reconstruct"])
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .args(["--backend", "nerfstudio", "--bounds", "3.5,-4,-0.5,6.5,-2,3.5", "--ns-transforms"])
        .arg(fixture("dataparser_transforms.json"))
        .arg("--ns-export")
        .arg(fixture("point_cloud.ply"))
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let cloud = twinspect::cloud::ply::read(&out).unwrap();
    // 6 faces × 96 points; the four floaters cropped away.
    assert_eq!(cloud.len(), 576);
    let normals = cloud.normals.as_ref().expect("the export's normals are kept");
    let colors = cloud.colors.as_ref().expect("the export's colours are kept");
    for ((p, n), c) in cloud.positions.iter().zip(normals).zip(colors) {
        let offset: Vec<f64> = (0..3).map(|i| (p[i] - CENTRE[i]) / HALF[i]).collect();
        // On the box: one coordinate at a face (±1), the others inside it.
        let face = (0..3).max_by(|&a, &b| offset[a].abs().total_cmp(&offset[b].abs())).unwrap();
        assert!((offset[face].abs() - 1.0).abs() < 1e-6, "{p} is not on the box");
        assert!((0..3).all(|i| offset[i].abs() <= 1.0 + 1e-6), "{p} is outside the box");
        let mut outward = nalgebra::Vector3::zeros();
        outward[face] = offset[face].signum();
        assert!((n - outward).norm() < 1e-6, "normal {n} at {p}: expected {outward}");
        assert_eq!(c[0], 40 + 60 * face as u8, "the colour of face {face} at {p}");
    }
}

#[test]
fn without_nerfstudio_installed_the_backend_says_how_to_install_it_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    small_capture(dir.path());
    let out = dir.path().join("ns.ply");
    let empty_path = tempfile::tempdir().unwrap();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .env("PATH", empty_path.path())
        .args(["--quiet", "reconstruct"])
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .args(["--backend", "nerfstudio"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("ns-train was not found on PATH") && stderr.contains("pip install nerfstudio"), "{stderr}");
    assert!(!out.exists());
    assert!(!dir.path().join("ns.nerfstudio").exists(), "no run folder for a run that never started");
}
