//! The reference store through the real binary: `twinspect store`,
//! `twinspect baseline` and `twinspect inspect` end to end on a synthetic
//! pair, and the failures that must write nothing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::{Rotation3, Similarity3, Translation3, UnitQuaternion, Vector3};
use twinspect::cloud;
use twinspect::compare::synthetic::{SyntheticParams, generate};

fn twinspect(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_twinspect")).arg("-q").args(args).env_remove("TWINSPECT_DB").output().unwrap()
}

macro_rules! run {
    ($($arg:expr),+ $(,)?) => { twinspect(&[$(std::ffi::OsStr::new(&$arg)),+]) };
}

fn ok(output: Output) -> String {
    assert!(
        output.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout).unwrap()
}

fn failed(output: Output) -> String {
    assert!(!output.status.success(), "succeeded:\n{}", String::from_utf8_lossy(&output.stdout));
    String::from_utf8(output.stderr).unwrap()
}

/// Writes a reference and a current model (changed, turned, moved and 5 % larger).
fn write_pair(dir: &Path, points: usize) -> (PathBuf, PathBuf) {
    let pair = generate(&SyntheticParams { points_per_cloud: points, ..SyntheticParams::default() });
    let current_from_reference = Similarity3::from_parts(
        Translation3::new(1.0, -2.0, 0.5),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vector3::z_axis(), 15f64.to_radians())),
        1.05,
    );
    let (reference, current) = (dir.join("reference.ply"), dir.join("current.ply"));
    cloud::ply::write(&reference, &pair.reference).unwrap();
    cloud::ply::write(&current, &pair.current.transformed(&current_from_reference)).unwrap();
    (reference, current)
}

fn sha256(path: &Path) -> String {
    use sha2::Digest;
    format!("{:x}", sha2::Sha256::digest(std::fs::read(path).unwrap()))
}

fn stored_models(db: &Path) -> Vec<PathBuf> {
    match std::fs::read_dir(db.join("models")) {
        Ok(entries) => entries.map(|e| e.unwrap().path()).collect(),
        Err(_) => Vec::new(),
    }
}

#[test]
fn a_baseline_then_an_inspection_is_recorded_and_its_defects_shown_in_the_history() {
    let dir = tempfile::tempdir().unwrap();
    let (reference, current) = write_pair(dir.path(), 20_000);
    let db = dir.path().join("db");
    let spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/tower.toml");

    let added = ok(run!("store", "--db", db, "asset", "add", "tower", "--spec", spec));
    assert!(added.contains("added asset tower (enu:"), "{added}");
    let set = ok(run!("baseline", "set", "tower", reference, "--db", db, "--source", "flight-2026-01"));
    assert!(set.contains("reference is now model #1"), "{set}");
    let list = ok(run!("baseline", "list", "--db", db));
    let row = list.lines().find(|l| l.starts_with("tower")).unwrap_or_else(|| panic!("{list}"));
    assert!(row.contains(&sha256(&reference)[..12]), "{list}");
    assert!(row.contains(&cloud::read(&reference).unwrap().len().to_string()), "{list}");

    let out = dir.path().join("inspection-1");
    let inspected = ok(run!("inspect", "tower", current, "--out", out, "--db", db));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let defects = report["defects"].as_array().unwrap().len();
    assert!(defects >= 3, "the pair has four changes; found {defects}\n{inspected}");
    assert!(inspected.contains(&format!("{defects} defect(s):")), "{inspected}");
    assert!(inspected.contains("recorded inspection #1 of tower"), "{inspected}");
    // The report compared the stored copy of the reference.
    assert_eq!(report["inputs"]["reference"]["sha256"].as_str().unwrap(), sha256(&reference));
    assert_eq!(report["inputs"]["current"]["sha256"].as_str().unwrap(), sha256(&current));
    assert_eq!(stored_models(&db).len(), 2, "reference and current are both in the store");

    // The store folder from the environment, as a user would set it.
    let history = ok(Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["-q", "store", "history", "tower"])
        .env("TWINSPECT_DB", &db)
        .output()
        .unwrap());
    assert!(history.contains("baselines (1)"), "{history}");
    assert!(history.contains("flight-2026-01"), "{history}");
    assert!(history.contains("inspections (1)"), "{history}");
    assert!(history.contains(&format!("{defects} defect(s)")), "{history}");
    assert!(history.contains("reference model #1 → current model #2"), "{history}");
    assert!(history.contains("inspection-1"), "{history}");
    let kinds: Vec<&str> = report["defects"].as_array().unwrap().iter().map(|d| d["kind"].as_str().unwrap()).collect();
    for kind in kinds {
        assert!(history.contains(kind), "{kind} missing from\n{history}");
    }
}

#[test]
fn inspecting_an_asset_without_a_baseline_fails_clearly_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (reference, current) = write_pair(dir.path(), 2_000);
    let db = dir.path().join("db");
    let out = dir.path().join("report");

    // No store at all: nothing is created.
    let error = failed(run!("inspect", "tower", current, "--out", out, "--db", db));
    assert!(error.contains("no store at"), "{error}");
    assert!(!db.exists() && !out.exists());

    ok(run!("store", "--db", db, "asset", "add", "tower", "--lat", "47.3977", "--lon", "8.5456", "--alt", "488"));
    let error = failed(run!("inspect", "tower", current, "--out", out, "--db", db));
    assert!(error.contains("asset \"tower\" has no baseline"), "{error}");
    assert!(error.contains("twinspect baseline set tower"), "{error}");
    assert!(!out.exists(), "wrote a report");
    assert!(stored_models(&db).is_empty(), "stored a model: {:?}", stored_models(&db));

    // An unknown asset is refused unless --create is given.
    let error = failed(run!("baseline", "set", "bridge", reference, "--db", db));
    assert!(error.contains("\"bridge\" is not in the store") && error.contains("--create"), "{error}");
    assert!(stored_models(&db).is_empty());
    let set = ok(run!("baseline", "set", "bridge", reference, "--db", db, "--create"));
    assert!(set.contains("frame local"), "{set}");
    let error = failed(run!("inspect", "chimney", current, "--out", out, "--db", db));
    assert!(error.contains("asset \"chimney\" is not in the store"), "{error}");
    assert!(!out.exists());
}

#[test]
fn a_tampered_reference_is_a_clear_error_and_nothing_is_inspected() {
    let dir = tempfile::tempdir().unwrap();
    let (reference, current) = write_pair(dir.path(), 2_000);
    let db = dir.path().join("db");
    ok(run!("baseline", "set", "tower", reference, "--db", db, "--create"));
    let stored = db.join("models").join(format!("{}.ply", sha256(&reference)));
    let mut bytes = std::fs::read(&stored).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&stored, &bytes).unwrap();

    let out = dir.path().join("report");
    let error = failed(run!("inspect", "tower", current, "--out", out, "--db", db));
    assert!(error.contains(&stored.display().to_string()), "{error}");
    assert!(error.contains(&sha256(&reference)) && error.contains(&sha256(&stored)), "{error}");
    assert!(error.contains("changed or damaged"), "{error}");
    assert!(!out.exists());
    assert_eq!(stored_models(&db).len(), 1, "the current model was stored");
    let error = failed(run!("baseline", "list", "--db", db));
    assert!(error.contains("changed or damaged"), "{error}");
}
