//! Inspections: one comparison of a current model of an asset with its
//! reference — the alignment (`reference_from_current` 4×4, scale, RMSE),
//! the thresholds, the defects (the report's own JSON, so the store and
//! `report.json` cannot disagree) and where the report was written.

use std::path::{Path, PathBuf};

use rusqlite::{Connection, params};
use serde_json::Value;

use super::{AssetRecord, InspectionId, ModelId, StoreError, assets, db_error, models};
use crate::inspection::CompareOutcome;

/// An inspection to record.
#[derive(Debug, Clone, PartialEq)]
pub struct NewInspection {
    /// The asset inspected.
    pub asset: String,
    /// The reference model compared against.
    pub reference_model: ModelId,
    /// The current model.
    pub current_model: ModelId,
    /// Maps current coordinates into the reference frame, row-major 4×4.
    pub reference_from_current: [[f64; 4]; 4],
    /// Its scale factor.
    pub scale: f64,
    /// RMS residual of the alignment, metres.
    pub rmse_m: f64,
    /// Fraction of current points within the inlier distance.
    pub inlier_fraction: f64,
    /// ICP met its convergence criteria.
    pub converged: bool,
    /// The normal-distance threshold that decided changes, metres.
    pub threshold_m: f64,
    /// Every threshold and how it was chosen (the report's `threshold` object).
    pub thresholds: Value,
    /// The report folder.
    pub report_path: PathBuf,
    /// The defects (the report's `defects` array).
    pub defects: Vec<Value>,
}

impl NewInspection {
    /// The inspection of a comparison whose report went to `report_path`.
    /// The defects and thresholds are taken from the rendered `report.json`.
    pub fn from_outcome(
        asset: &str,
        reference_model: ModelId,
        current_model: ModelId,
        outcome: &CompareOutcome,
        report_path: &Path,
    ) -> Result<Self, StoreError> {
        let invalid = |message: String| StoreError::InvalidInspection { asset: asset.to_string(), message };
        let (_, bytes) = outcome
            .files
            .iter()
            .find(|(name, _)| name == "report.json")
            .ok_or_else(|| invalid("the rendered report has no report.json".into()))?;
        let report: Value =
            serde_json::from_slice(bytes).map_err(|e| invalid(format!("the rendered report.json is not JSON: {e}")))?;
        let defects = report
            .get("defects")
            .and_then(Value::as_array)
            .cloned()
            .ok_or_else(|| invalid("the rendered report.json has no defects array".into()))?;
        let thresholds = report.get("threshold").cloned().unwrap_or(Value::Null);
        let m = outcome.registration.matrix();
        let r = &outcome.registration;
        Ok(Self {
            asset: asset.to_string(),
            reference_model,
            current_model,
            reference_from_current: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
            scale: r.scale,
            rmse_m: r.rmse_m,
            inlier_fraction: r.inlier_fraction,
            converged: r.converged,
            threshold_m: outcome.comparison.threshold.normal_m,
            thresholds,
            report_path: std::path::absolute(report_path).unwrap_or_else(|_| report_path.to_path_buf()),
            defects,
        })
    }
}

/// A recorded inspection.
#[derive(Debug, Clone, PartialEq)]
pub struct InspectionRecord {
    /// Row id.
    pub id: InspectionId,
    /// The asset.
    pub asset: String,
    /// The reference model.
    pub reference_model: ModelId,
    /// The current model.
    pub current_model: ModelId,
    /// Maps current coordinates into the reference frame, row-major 4×4.
    pub reference_from_current: [[f64; 4]; 4],
    /// Scale factor.
    pub scale: f64,
    /// RMS residual, metres.
    pub rmse_m: f64,
    /// Inlier fraction.
    pub inlier_fraction: f64,
    /// ICP converged.
    pub converged: bool,
    /// The deciding threshold, metres.
    pub threshold_m: f64,
    /// All thresholds (JSON).
    pub thresholds: Value,
    /// The report folder.
    pub report_path: PathBuf,
    /// The defects (JSON objects as in `report.json`).
    pub defects: Vec<Value>,
    /// Number of defects.
    pub defect_count: usize,
    /// When it was recorded, ISO 8601 UTC.
    pub created_utc: String,
}

pub(super) fn insert(
    connection: &Connection,
    database: &Path,
    dir: &Path,
    inspection: &NewInspection,
) -> Result<InspectionId, StoreError> {
    let name = &inspection.asset;
    let asset = assets::find(connection, database, name)?
        .ok_or_else(|| StoreError::UnknownAsset { asset: name.clone(), dir: dir.to_path_buf() })?;
    for model in [inspection.reference_model, inspection.current_model] {
        let owner = models::owner(connection, database, model)?
            .ok_or_else(|| StoreError::UnknownModel { model, dir: dir.to_path_buf() })?;
        if owner != asset.id {
            let owner = assets::by_id(connection, database, owner)?;
            return Err(StoreError::ModelOfAnotherAsset { model, asset: name.clone(), owner: owner.name });
        }
    }
    let numbers = inspection.reference_from_current.iter().flatten().chain([
        &inspection.scale,
        &inspection.rmse_m,
        &inspection.inlier_fraction,
        &inspection.threshold_m,
    ]);
    if numbers.clone().any(|v| !v.is_finite()) {
        return Err(StoreError::InvalidInspection {
            asset: name.clone(),
            message: "the alignment or threshold has a non-finite number".into(),
        });
    }
    let encode = |column: &str, text: serde_json::Result<String>| {
        text.map_err(|e| StoreError::InvalidInspection {
            asset: name.clone(),
            message: format!("cannot encode {column} as JSON: {e}"),
        })
    };
    let matrix = encode("reference_from_current", serde_json::to_string(&inspection.reference_from_current))?;
    let thresholds = encode("thresholds", serde_json::to_string(&inspection.thresholds))?;
    let defects = encode("defects", serde_json::to_string(&inspection.defects))?;
    connection
        .execute(
            "INSERT INTO inspections (asset_id, reference_model_id, current_model_id, reference_from_current, scale,
                 rmse_m, inlier_fraction, converged, threshold_m, thresholds, report_path, defects, defect_count)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
            params![
                asset.id.0,
                inspection.reference_model.0,
                inspection.current_model.0,
                matrix,
                inspection.scale,
                inspection.rmse_m,
                inspection.inlier_fraction,
                inspection.converged,
                inspection.threshold_m,
                thresholds,
                inspection.report_path.display().to_string(),
                defects,
                inspection.defects.len() as i64,
            ],
        )
        .map_err(|source| db_error(database, format!("cannot record an inspection of asset {name:?}"), source))?;
    Ok(InspectionId(connection.last_insert_rowid()))
}

/// The inspections of `asset`, newest first.
pub(super) fn list(
    connection: &Connection,
    database: &Path,
    asset: &AssetRecord,
) -> Result<Vec<InspectionRecord>, StoreError> {
    let action = || format!("cannot read the inspections of asset {:?}", asset.name);
    let read = || -> rusqlite::Result<Vec<(InspectionRecord, String, String, String)>> {
        let mut statement = connection.prepare(
            "SELECT id, reference_model_id, current_model_id, reference_from_current, scale, rmse_m, inlier_fraction,
                    converged, threshold_m, thresholds, report_path, defects, defect_count, created_utc
             FROM inspections WHERE asset_id = ?1 ORDER BY id DESC",
        )?;
        statement
            .query_map([asset.id.0], |row| {
                let record = InspectionRecord {
                    id: InspectionId(row.get(0)?),
                    asset: asset.name.clone(),
                    reference_model: ModelId(row.get(1)?),
                    current_model: ModelId(row.get(2)?),
                    reference_from_current: [[0.0; 4]; 4],
                    scale: row.get(4)?,
                    rmse_m: row.get(5)?,
                    inlier_fraction: row.get(6)?,
                    converged: row.get(7)?,
                    threshold_m: row.get(8)?,
                    thresholds: Value::Null,
                    report_path: PathBuf::from(row.get::<_, String>(10)?),
                    defects: Vec::new(),
                    defect_count: row.get::<_, i64>(12)?.max(0) as usize,
                    created_utc: row.get(13)?,
                };
                Ok((record, row.get(3)?, row.get(9)?, row.get(11)?))
            })?
            .collect()
    };
    let rows = read().map_err(|source| db_error(database, action(), source))?;
    rows.into_iter()
        .map(|(mut record, matrix, thresholds, defects)| {
            let id = record.id;
            let decode_error = |column: &str, e: serde_json::Error| StoreError::InvalidInspection {
                asset: asset.name.clone(),
                message: format!("inspection {id}: column {column} is not the JSON the store writes: {e}"),
            };
            record.reference_from_current =
                serde_json::from_str(&matrix).map_err(|e| decode_error("reference_from_current", e))?;
            record.thresholds = serde_json::from_str(&thresholds).map_err(|e| decode_error("thresholds", e))?;
            record.defects = serde_json::from_str(&defects).map_err(|e| decode_error("defects", e))?;
            Ok(record)
        })
        .collect()
}
