//! `twinspect compare` through the real binary, on a synthetic pair with
//! known changes and a known similarity transform between the clouds.

use std::path::Path;
use std::process::Command;

use nalgebra::{Rotation3, Similarity3, Translation3, UnitQuaternion, Vector3};
use twinspect::cloud;
use twinspect::compare::synthetic::{SyntheticParams, generate};

fn write_labels(path: &Path, labels: &[bool]) {
    let text: String = labels.iter().map(|&l| if l { "1\n" } else { "0\n" }).collect();
    std::fs::write(path, text).unwrap();
}

#[test]
fn a_moved_and_rescaled_current_model_is_aligned_and_its_changes_reported_with_their_kinds() {
    let dir = tempfile::tempdir().unwrap();
    let pair = generate(&SyntheticParams { points_per_cloud: 30_000, ..SyntheticParams::default() });
    // The current model comes from another reconstruction: turned, moved and 5 % larger.
    let current_from_reference = Similarity3::from_parts(
        Translation3::new(3.0, -2.0, 0.5),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vector3::z_axis(), 20f64.to_radians())),
        1.05,
    );
    let current = pair.current.transformed(&current_from_reference);
    let (reference_path, current_path) = (dir.path().join("reference.ply"), dir.path().join("current.ply"));
    cloud::ply::write(&reference_path, &pair.reference).unwrap();
    cloud::ply::write(&current_path, &current).unwrap();
    write_labels(&dir.path().join("truth_reference.txt"), &pair.truth_reference);
    write_labels(&dir.path().join("truth_current.txt"), &pair.truth_current);
    let out = dir.path().join("report");
    let output = Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["-q", "compare"])
        .arg(&reference_path)
        .arg(&current_path)
        .arg("--out")
        .arg(&out)
        .arg("--truth-reference")
        .arg(dir.path().join("truth_reference.txt"))
        .arg("--truth-current")
        .arg(dir.path().join("truth_current.txt"))
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));

    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let scale = report["alignment"]["scale"].as_f64().unwrap();
    assert!((scale * 1.05 - 1.0).abs() < 1e-3, "scale {scale}");
    let mut kinds: Vec<&str> =
        report["defects"].as_array().unwrap().iter().map(|d| d["kind"].as_str().unwrap()).collect();
    kinds.sort_unstable();
    assert_eq!(kinds, vec!["added", "deformed", "displaced", "missing"], "{}", String::from_utf8_lossy(&output.stdout));
    let metrics = &report["metrics"];
    assert!(metrics["points"]["precision"].as_f64().unwrap() >= 0.95, "{metrics}");
    assert!(metrics["points"]["recall"].as_f64().unwrap() >= 0.90, "{metrics}");
    assert_eq!(metrics["defects"]["recall"].as_f64().unwrap(), 1.0);
    assert_eq!(report["inputs"]["reference"]["points"].as_u64().unwrap() as usize, pair.reference.len());

    // Every input point, in input order, with the three fields other tools read.
    for (name, count) in [("deviation_reference.ply", pair.reference.len()), ("deviation_current.ply", current.len())] {
        let cloud = cloud::read(&out.join(name)).unwrap();
        assert_eq!(cloud.len(), count, "{name}");
        for field in ["distance", "changed", "defect_id"] {
            assert!(cloud.scalar(field).is_some(), "{name} lacks {field}");
        }
    }
    let coloured = cloud::read(&out.join("deviation.ply")).unwrap();
    assert_eq!(coloured.len(), pair.reference.len() + current.len());
    assert!(coloured.colors.is_some());
}

#[test]
fn clouds_that_cannot_be_compared_fail_naming_the_file_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.ply");
    let pair = generate(&SyntheticParams { points_per_cloud: 2_000, ..SyntheticParams::default() });
    cloud::ply::write(&good, &pair.reference).unwrap();
    let tiny = dir.path().join("tiny.ply");
    cloud::ply::write(&tiny, &cloud::PointCloud::new(pair.reference.positions[..3].to_vec())).unwrap();
    let truncated = dir.path().join("truncated.ply");
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let labels = dir.path().join("labels.txt");
    write_labels(&labels, &[true, false]);
    let cases: Vec<(Vec<&Path>, &str)> = vec![
        (vec![good.as_path(), tiny.as_path()], "tiny.ply"),
        (vec![good.as_path(), truncated.as_path()], "truncated.ply"),
        (vec![good.as_path(), Path::new("missing.ply")], "missing.ply"),
    ];
    for (files, needle) in cases {
        let out = dir.path().join(format!("out-{needle}"));
        let output = Command::new(env!("CARGO_BIN_EXE_twinspect"))
            .arg("compare")
            .args(&files)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(!output.status.success());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(needle), "{stderr}");
        assert!(!out.exists(), "wrote a partial report");
    }
    // Labels whose count differs from the cloud.
    let out = dir.path().join("out-labels");
    let output = Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .arg("compare")
        .arg(&good)
        .arg(&good)
        .arg("--out")
        .arg(&out)
        .arg("--truth-reference")
        .arg(&labels)
        .arg("--truth-current")
        .arg(&labels)
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(
        String::from_utf8_lossy(&output.stderr).contains("reference"),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(!out.exists());
}
