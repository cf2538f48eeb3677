//! Unit tests of the store: schema and migrations, integrity on read,
//! transactional writes, baseline history, inspections.

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use serde_json::json;

use super::*;
use crate::cloud::{self, PointCloud};
use crate::geo::Geodetic;

fn write_cloud(dir: &Path, name: &str, points: usize, offset_m: f64) -> PathBuf {
    let path = dir.join(name);
    let positions = (0..points).map(|i| Point3::new(i as f64 * 0.01 + offset_m, (i % 7) as f64, 1.0)).collect();
    cloud::ply::write(&path, &PointCloud::new(positions)).unwrap();
    path
}

fn tower() -> NewAsset {
    NewAsset {
        name: "tower".into(),
        location: Some(Geodetic { lat_deg: 47.3977, lon_deg: 8.5456, alt_amsl_m: 488.0 }),
        spec: Some(StructureSpec { path: Some("missions/tower.toml".into()), toml: "name = \"tower\"\n".into() }),
    }
}

fn model_files(store_dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> =
        std::fs::read_dir(store_dir.join(MODELS_DIR)).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    files
}

fn model_rows(store: &Store) -> i64 {
    store.connection.query_row("SELECT count(*) FROM models", [], |row| row.get(0)).unwrap()
}

fn new_inspection(reference: ModelId, current: ModelId) -> NewInspection {
    let mut matrix = [[0.0; 4]; 4];
    for (i, row) in matrix.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    matrix[0][3] = 2.5;
    NewInspection {
        asset: "tower".into(),
        reference_model: reference,
        current_model: current,
        reference_from_current: matrix,
        scale: 0.952,
        rmse_m: 0.004,
        inlier_fraction: 0.97,
        converged: true,
        threshold_m: 0.015,
        thresholds: json!({ "method": "automatic", "normal_m": 0.015 }),
        report_path: PathBuf::from("/tmp/report"),
        defects: vec![json!({ "id": 1, "kind": "missing" }), json!({ "id": 2, "kind": "added" })],
    }
}

#[test]
fn a_fresh_folder_is_migrated_to_the_current_schema_with_foreign_keys_and_wal() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("nested/store");
    let store = Store::open(&store_dir).unwrap();
    assert!(store_dir.join(DATABASE_FILE).is_file());
    assert!(store_dir.join(MODELS_DIR).is_dir());
    assert_eq!(schema::version(&store.connection).unwrap(), schema::current_version());
    let tables: Vec<String> = store
        .connection
        .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
        .unwrap()
        .query_map([], |row| row.get(0))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(tables, ["assets", "baselines", "inspections", "models"]);
    let foreign_keys: bool = store.connection.query_row("PRAGMA foreign_keys", [], |row| row.get(0)).unwrap();
    assert!(foreign_keys);
    let mode: String = store.connection.query_row("PRAGMA journal_mode", [], |row| row.get(0)).unwrap();
    assert_eq!(mode, "wal");
}

#[test]
fn opening_a_store_twice_shows_the_same_data() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("store");
    let reference = write_cloud(dir.path(), "reference.ply", 500, 0.0);
    let model = {
        let mut store = Store::open(&store_dir).unwrap();
        store.add_asset(&tower()).unwrap();
        let model = store.add_model("tower", &reference, "enu:47.3977,8.5456,488", Some("flight-1")).unwrap();
        store.set_baseline("tower", model).unwrap();
        model
    };
    let again = Store::open(&store_dir).unwrap();
    let existing = Store::open_existing(&store_dir).unwrap();
    for store in [&again, &existing] {
        let assets = store.list_assets().unwrap();
        assert_eq!(assets.len(), 1);
        assert_eq!(assets[0].name, "tower");
        assert_eq!(assets[0].location, tower().location);
        assert_eq!(assets[0].spec, tower().spec);
        let baseline = store.baseline("tower").unwrap();
        assert_eq!(baseline.model.id, model);
        assert_eq!(baseline.model.point_count, 500);
        assert_eq!(baseline.model.source.as_deref(), Some("flight-1"));
        assert_eq!(baseline.model.frame, "enu:47.3977,8.5456,488");
    }
    // The stored file is a byte-for-byte copy named by its hash.
    let baseline = again.baseline("tower").unwrap();
    assert_eq!(std::fs::read(&baseline.model.file).unwrap(), std::fs::read(&reference).unwrap());
    assert_eq!(baseline.model.file, store_dir.join(format!("models/{}.ply", baseline.model.sha256)));
}

#[test]
fn opening_a_missing_store_as_existing_creates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let error = Store::open_existing(&dir.path().join("absent")).unwrap_err();
    assert!(matches!(error, StoreError::NotAStore { .. }), "{error}");
    assert!(!dir.path().join("absent").exists());
}

#[test]
fn a_store_written_by_a_newer_twinspect_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    drop(Store::open(dir.path()).unwrap());
    let connection = rusqlite::Connection::open(dir.path().join(DATABASE_FILE)).unwrap();
    connection.pragma_update(None, "user_version", schema::current_version() + 1).unwrap();
    drop(connection);
    let error = Store::open(dir.path()).unwrap_err();
    assert!(matches!(error, StoreError::SchemaTooNew { .. }), "{error}");
    assert!(error.to_string().contains(&format!("schema version {}", schema::current_version() + 1)), "{error}");
}

#[test]
fn a_tampered_model_file_is_an_error_naming_the_file_and_both_hashes() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&dir.path().join("store")).unwrap();
    store.add_asset(&tower()).unwrap();
    let model = store.add_model("tower", &write_cloud(dir.path(), "r.ply", 200, 0.0), "local", None).unwrap();
    store.set_baseline("tower", model).unwrap();
    let record = store.model(model).unwrap();
    let mut bytes = std::fs::read(&record.file).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&record.file, &bytes).unwrap();
    let tampered_sha = format!("{:x}", <sha2::Sha256 as sha2::Digest>::digest(&bytes));

    for error in [
        store.model(model).unwrap_err(),
        store.baseline("tower").unwrap_err(),
        store.list_baselines().unwrap_err(),
        store.baseline_history("tower").unwrap_err(),
    ] {
        assert!(matches!(error, StoreError::Tampered { .. }), "{error}");
        let message = error.to_string();
        assert!(message.contains(&record.file.display().to_string()), "{message}");
        assert!(message.contains(&record.sha256), "{message}");
        assert!(message.contains(&tampered_sha), "{message}");
    }
    // A missing file is named too.
    std::fs::remove_file(&record.file).unwrap();
    let error = store.baseline("tower").unwrap_err();
    assert!(matches!(error, StoreError::ModelFileMissing { .. }), "{error}");
    assert!(error.to_string().contains(&record.file.display().to_string()), "{error}");
}

#[test]
fn a_failing_insert_leaves_no_model_file_or_row() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("store");
    let mut store = Store::open(&store_dir).unwrap();
    store.add_asset(&tower()).unwrap();
    let file = write_cloud(dir.path(), "m.ply", 300, 0.0);

    // The row insert itself fails, after the file was copied.
    store
        .connection
        .execute_batch("CREATE TEMP TRIGGER refuse BEFORE INSERT ON models BEGIN SELECT RAISE(ABORT, 'refused'); END;")
        .unwrap();
    let error = store.add_model("tower", &file, "local", None).unwrap_err();
    assert!(matches!(error, StoreError::Database { .. }), "{error}");
    assert!(model_files(&store_dir).is_empty(), "{:?}", model_files(&store_dir));
    store.connection.execute_batch("DROP TRIGGER refuse").unwrap();
    assert_eq!(model_rows(&store), 0);

    // A later step of the same transaction fails: the copied model goes too.
    let mut tx = store.transaction().unwrap();
    let model = tx.add_model("tower", &file, "local", None).unwrap();
    assert_eq!(model_files(&store_dir).len(), 1);
    let error = tx.record_inspection(&new_inspection(model, ModelId(999))).unwrap_err();
    assert!(matches!(error, StoreError::UnknownModel { .. }), "{error}");
    drop(tx);
    assert!(model_files(&store_dir).is_empty(), "{:?}", model_files(&store_dir));
    assert_eq!(model_rows(&store), 0);

    // A file that is not a cloud is refused before anything is written, naming it.
    let corrupt = dir.path().join("corrupt.ply");
    std::fs::write(&corrupt, b"ply\nformat nonsense\n").unwrap();
    let error = store.add_model("tower", &corrupt, "local", None).unwrap_err();
    assert!(error.to_string().contains("corrupt.ply"), "{error}");
    assert!(model_files(&store_dir).is_empty());
    assert_eq!(model_rows(&store), 0);
}

#[test]
fn baseline_history_lists_every_reference_newest_first() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&dir.path().join("store")).unwrap();
    store.add_asset(&tower()).unwrap();
    let models: Vec<ModelId> = (0..3)
        .map(|i| {
            let file = write_cloud(dir.path(), &format!("m{i}.ply"), 100 + i, f64::from(i as u32));
            store.add_model("tower", &file, "local", None).unwrap()
        })
        .collect();
    for &m in &models {
        assert!(store.set_baseline("tower", m).unwrap());
    }
    // Setting the current reference again records nothing.
    assert!(!store.set_baseline("tower", models[2]).unwrap());
    // Going back to an older model is a new entry.
    assert!(store.set_baseline("tower", models[0]).unwrap());
    let history: Vec<ModelId> = store.baseline_history("tower").unwrap().iter().map(|b| b.model.id).collect();
    assert_eq!(history, [models[0], models[2], models[1], models[0]]);
    assert_eq!(store.baseline("tower").unwrap().model.id, models[0]);
    let since: Vec<String> = store.baseline_history("tower").unwrap().into_iter().map(|b| b.since_utc).collect();
    assert!(since.windows(2).all(|w| w[0] >= w[1]), "{since:?}");
}

#[test]
fn the_same_file_added_twice_is_one_model_and_one_stored_file() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("store");
    let mut store = Store::open(&store_dir).unwrap();
    store.add_asset(&tower()).unwrap();
    let file = write_cloud(dir.path(), "m.ply", 100, 0.0);
    let first = store.add_model("tower", &file, "local", None).unwrap();
    assert_eq!(store.add_model("tower", &file, "local", None).unwrap(), first);
    // Another frame is another model, sharing the stored file.
    let other = store.add_model("tower", &file, "enu:1,2,3", None).unwrap();
    assert_ne!(other, first);
    assert_eq!(model_files(&store_dir).len(), 1);
    assert_eq!(model_rows(&store), 2);
}

#[test]
fn a_model_of_another_asset_cannot_become_the_baseline_or_be_inspected() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&dir.path().join("store")).unwrap();
    store.add_asset(&tower()).unwrap();
    store.add_asset(&NewAsset { name: "bridge".into(), location: None, spec: None }).unwrap();
    let bridge_model = store.add_model("bridge", &write_cloud(dir.path(), "b.ply", 100, 0.0), "local", None).unwrap();
    let tower_model = store.add_model("tower", &write_cloud(dir.path(), "t.ply", 100, 5.0), "local", None).unwrap();
    let error = store.set_baseline("tower", bridge_model).unwrap_err();
    assert!(matches!(error, StoreError::ModelOfAnotherAsset { .. }), "{error}");
    assert!(error.to_string().contains("bridge"), "{error}");
    let error = store.record_inspection(&new_inspection(tower_model, bridge_model)).unwrap_err();
    assert!(matches!(error, StoreError::ModelOfAnotherAsset { .. }), "{error}");
    // The database refuses it too, whatever the code above checks.
    let refused = store.connection.execute(
        "INSERT INTO baselines (asset_id, model_id) VALUES ((SELECT id FROM assets WHERE name = 'tower'), ?1)",
        [bridge_model.0],
    );
    assert!(refused.is_err());
}

#[test]
fn unknown_assets_duplicate_names_and_missing_baselines_are_errors_naming_the_asset() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&dir.path().join("store")).unwrap();
    store.add_asset(&tower()).unwrap();
    let error = store.add_asset(&tower()).unwrap_err();
    assert!(matches!(error, StoreError::AssetExists { .. }), "{error}");
    let error = store.baseline("tower").unwrap_err();
    assert!(matches!(error, StoreError::NoBaseline { .. }), "{error}");
    assert!(error.to_string().contains("\"tower\""), "{error}");
    let file = write_cloud(dir.path(), "m.ply", 100, 0.0);
    let error = store.add_model("chimney", &file, "local", None).unwrap_err();
    assert!(matches!(error, StoreError::UnknownAsset { .. }), "{error}");
    assert!(error.to_string().contains("chimney"), "{error}");
    for name in ["", " tower", "a\nb"] {
        let error = store.add_asset(&NewAsset { name: name.into(), location: None, spec: None }).unwrap_err();
        assert!(matches!(error, StoreError::InvalidAssetName { .. }), "{error}");
    }
    let bad = NewAsset {
        name: "far".into(),
        location: Some(Geodetic { lat_deg: 95.0, lon_deg: 0.0, alt_amsl_m: 0.0 }),
        spec: None,
    };
    assert!(matches!(store.add_asset(&bad).unwrap_err(), StoreError::InvalidLocation { .. }));
}

#[test]
fn a_recorded_inspection_reads_back_newest_first_with_its_defects() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&dir.path().join("store")).unwrap();
    store.add_asset(&tower()).unwrap();
    let reference = store.add_model("tower", &write_cloud(dir.path(), "r.ply", 100, 0.0), "local", None).unwrap();
    let current = store.add_model("tower", &write_cloud(dir.path(), "c.ply", 120, 1.0), "unknown", None).unwrap();
    store.set_baseline("tower", reference).unwrap();
    let first = store.record_inspection(&new_inspection(reference, current)).unwrap();
    let mut second_inspection = new_inspection(reference, current);
    second_inspection.defects.clear();
    let second = store.record_inspection(&second_inspection).unwrap();
    let inspections = store.inspections("tower").unwrap();
    assert_eq!(inspections.iter().map(|i| i.id).collect::<Vec<_>>(), [second, first]);
    let old = &inspections[1];
    let expected = new_inspection(reference, current);
    assert_eq!(old.defect_count, 2);
    assert_eq!(old.defects, expected.defects);
    assert_eq!(old.reference_from_current, expected.reference_from_current);
    assert_eq!(old.thresholds, expected.thresholds);
    assert_eq!((old.reference_model, old.current_model), (reference, current));
    assert!(old.converged);
    assert_eq!(inspections[0].defect_count, 0);

    let mut bad = new_inspection(reference, current);
    bad.scale = f64::NAN;
    assert!(matches!(store.record_inspection(&bad).unwrap_err(), StoreError::InvalidInspection { .. }));
    assert_eq!(store.inspections("tower").unwrap().len(), 2);
}
