//! `twinspect plan` through the real binary.

use std::path::{Path, PathBuf};
use std::process::Command;

fn twinspect() -> Command {
    Command::new(env!("CARGO_BIN_EXE_twinspect"))
}

fn missions() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions");
    let mut specs: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    specs.sort();
    specs
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_mission_in_the_repository_plans_and_meets_its_coverage_goal() {
    let specs = missions();
    assert!(specs.len() >= 4, "missions/ holds the tower, a chimney, a building and a lab article");
    for spec in specs {
        let out = tempfile::tempdir().unwrap();
        let status = twinspect().args(["-q", "plan"]).arg(&spec).arg("--out").arg(out.path()).status().unwrap();
        assert!(status.success(), "{} failed to plan", spec.display());
        let coverage = read_json(&out.path().join("coverage.json"));
        let covered = coverage["surface_fraction_covered"].as_f64().unwrap();
        assert!(covered >= 0.99, "{}: {covered}", spec.display());
        assert!(coverage["max_gsd_cm_px"].as_f64().unwrap() <= coverage["target_gsd_cm_px"].as_f64().unwrap());
    }
}

#[test]
fn the_tower_plan_covers_the_surface_with_three_views_and_writes_every_output() {
    let out = tempfile::tempdir().unwrap();
    let tower = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/tower.toml");
    let output = twinspect()
        .args(["-q", "plan"])
        .arg(&tower)
        .arg("--out")
        .arg(out.path())
        .args(["--baseline", "qgc-structure-scan"])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    for name in [
        "mission.plan",
        "mission.waypoints",
        "mission.kml",
        "mission.geojson",
        "plan.json",
        "coverage.json",
        "plan.svg",
        "baseline.json",
    ] {
        let path = out.path().join(name);
        assert!(path.metadata().map(|m| m.len() > 0).unwrap_or(false), "{name} missing or empty");
    }
    let coverage = read_json(&out.path().join("coverage.json"));
    assert!(coverage["surface_fraction_covered"].as_f64().unwrap() >= 0.99);
    assert_eq!(coverage["min_views_required"], 3);
    for key in
        ["views_per_point", "image_count", "path_length_m", "flight_time_s", "energy_wh", "sorties", "max_gsd_cm_px"]
    {
        assert!(coverage.get(key).is_some(), "coverage.json lacks {key}");
        assert!(coverage["baseline"].get(key).is_some(), "coverage.json baseline lacks {key}");
    }
    assert_eq!(coverage["baseline"]["planner"], "qgc-structure-scan");
    let plan = read_json(&out.path().join("mission.plan"));
    assert_eq!(plan["fileType"], "Plan");
    let summary = String::from_utf8_lossy(&output.stdout);
    assert!(summary.contains("qgc-structure-scan") && summary.contains("twinspect"), "{summary}");
}

#[test]
fn a_bad_spec_fails_with_a_one_line_error_naming_the_file_and_key_and_writes_nothing() {
    let tower = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/tower.toml")).unwrap();
    let cases = [
        (tower.replace("side_overlap = 0.7", "side_overlap = 1.0"), "capture.side_overlap"),
        (tower.replace("top_cap = true", "top_cap = true\ncolour = \"red\""), "colour"),
        (tower.replace("radius_m = 100.0", "radius_m = 12.0"), "safety.geofence"),
        (tower.replace("height_m = 30.0", "height_m = 90.0"), "structure.height_m"),
        (tower.replace("target_gsd_cm_px = 0.5", "target_gsd_cm_px = 0.05"), "capture.target_gsd_cm_px"),
        (tower.replace("exposure_s = 0.001", "exposure_s = -1"), "camera.exposure_s"),
        ("not toml at all [".to_string(), "line 1"),
    ];
    for (text, key) in cases {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().join("bad.toml");
        std::fs::write(&spec, text).unwrap();
        let out = dir.path().join("out");
        std::fs::create_dir(&out).unwrap();
        let output = twinspect().arg("plan").arg(&spec).arg("--out").arg(&out).output().unwrap();
        assert!(!output.status.success(), "accepted a spec with a bad {key}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        let error_lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
        assert_eq!(error_lines.len(), 1, "{stderr}");
        assert!(stderr.trim_end().lines().count() == 1, "one line: {stderr}");
        assert!(error_lines[0].contains("bad.toml") && error_lines[0].contains(key), "{stderr}");
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0, "wrote into the output folder");
    }
}

#[test]
fn a_missing_spec_file_is_reported_by_name() {
    let output = twinspect().args(["plan", "no/such/mission.toml", "--out", "/nonexistent/out"]).output().unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("no/such/mission.toml") && stderr.contains("No such file"), "{stderr}");
}

#[test]
fn help_explains_flags_with_units() {
    let output = twinspect().args(["plan", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&output.stdout);
    assert!(help.contains("--baseline") && help.contains("qgc-structure-scan") && help.contains("--out"), "{help}");
}
