//! Baselines: which model is an asset's reference. Setting one appends a
//! row, so the table is also the history; the current baseline is the
//! newest row (highest id — ids only grow, unlike wall-clock time).

use std::path::Path;

use rusqlite::{Connection, params};

use super::models::{self, ModelRecord};
use super::{AssetRecord, ModelId, StoreError, assets, db_error};

/// An asset's reference model from a point in time on.
#[derive(Debug, Clone, PartialEq)]
pub struct Baseline {
    /// The asset.
    pub asset: AssetRecord,
    /// The reference model (its file verified when this was read).
    pub model: ModelRecord,
    /// When it became the reference, ISO 8601 UTC.
    pub since_utc: String,
}

/// Makes `model` the reference of `asset`; `false` when it already is.
pub(super) fn set(
    connection: &Connection,
    database: &Path,
    dir: &Path,
    asset: &str,
    model: ModelId,
) -> Result<bool, StoreError> {
    let record = assets::find(connection, database, asset)?
        .ok_or_else(|| StoreError::UnknownAsset { asset: asset.to_string(), dir: dir.to_path_buf() })?;
    let owner = models::owner(connection, database, model)?
        .ok_or_else(|| StoreError::UnknownModel { model, dir: dir.to_path_buf() })?;
    if owner != record.id {
        let owner = assets::by_id(connection, database, owner)?;
        return Err(StoreError::ModelOfAnotherAsset { model, asset: asset.to_string(), owner: owner.name });
    }
    // A reference that no longer matches its hash must not become the baseline.
    models::get_verified(connection, database, dir, model)?;
    if current_row(connection, database, &record)?.map(|(m, _)| m) == Some(model) {
        return Ok(false);
    }
    connection
        .execute("INSERT INTO baselines (asset_id, model_id) VALUES (?1, ?2)", params![record.id.0, model.0])
        .map_err(|source| {
            db_error(database, format!("cannot set the baseline of asset {asset:?} to model {model}"), source)
        })?;
    Ok(true)
}

fn rows(
    connection: &Connection,
    database: &Path,
    asset: &AssetRecord,
    limit: Option<usize>,
) -> Result<Vec<(ModelId, String)>, StoreError> {
    let read = || -> rusqlite::Result<Vec<(ModelId, String)>> {
        let mut statement = connection
            .prepare("SELECT model_id, since_utc FROM baselines WHERE asset_id = ?1 ORDER BY id DESC LIMIT ?2")?;
        // LIMIT -1 is SQLite's "no limit".
        let limit = limit.map_or(-1, |l| l as i64);
        statement.query_map(params![asset.id.0, limit], |row| Ok((ModelId(row.get(0)?), row.get(1)?)))?.collect()
    };
    read().map_err(|source| db_error(database, format!("cannot read the baselines of asset {:?}", asset.name), source))
}

fn current_row(
    connection: &Connection,
    database: &Path,
    asset: &AssetRecord,
) -> Result<Option<(ModelId, String)>, StoreError> {
    Ok(rows(connection, database, asset, Some(1))?.into_iter().next())
}

/// The current baseline of `asset`, if it has one (file verified).
pub(super) fn current(
    connection: &Connection,
    database: &Path,
    dir: &Path,
    asset: &AssetRecord,
) -> Result<Option<Baseline>, StoreError> {
    current_row(connection, database, asset)?
        .map(|(model, since_utc)| {
            let model = models::get_verified(connection, database, dir, model)?;
            Ok(Baseline { asset: asset.clone(), model, since_utc })
        })
        .transpose()
}

/// Every baseline of `asset`, newest first (files verified).
pub(super) fn history(
    connection: &Connection,
    database: &Path,
    dir: &Path,
    asset: &AssetRecord,
) -> Result<Vec<Baseline>, StoreError> {
    rows(connection, database, asset, None)?
        .into_iter()
        .map(|(model, since_utc)| {
            let model = models::get_verified(connection, database, dir, model)?;
            Ok(Baseline { asset: asset.clone(), model, since_utc })
        })
        .collect()
}
