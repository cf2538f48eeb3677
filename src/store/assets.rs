//! Assets: the structures the store keeps references for — a unique name,
//! the location of the structure's origin (the local ENU origin of its
//! models) and the mission spec it is flown with.

use std::path::Path;

use rusqlite::{Connection, OptionalExtension, Row, params};

use super::{AssetId, StoreError, db_error};
use crate::geo::Geodetic;

/// The mission spec of an asset, as text (so the store keeps what was flown
/// even when the file changes later) with the path it was read from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StructureSpec {
    /// Where it was read from, as given.
    pub path: Option<String>,
    /// The TOML text.
    pub toml: String,
}

/// An asset to add.
#[derive(Debug, Clone, PartialEq)]
pub struct NewAsset {
    /// Unique name.
    pub name: String,
    /// The structure's origin (base centre, AMSL altitude), if known.
    pub location: Option<Geodetic>,
    /// Its mission spec, if any.
    pub spec: Option<StructureSpec>,
}

/// A stored asset.
#[derive(Debug, Clone, PartialEq)]
pub struct AssetRecord {
    /// Row id.
    pub id: AssetId,
    /// Unique name.
    pub name: String,
    /// The structure's origin, if known.
    pub location: Option<Geodetic>,
    /// Its mission spec, if any.
    pub spec: Option<StructureSpec>,
    /// When it was added, ISO 8601 UTC.
    pub created_utc: String,
}

impl AssetRecord {
    /// The local ENU frame of the asset's models, as recorded with them:
    /// `enu:<lat_deg>,<lon_deg>,<alt_amsl_m>`; `None` without a location.
    pub fn enu_frame(&self) -> Option<String> {
        self.location.map(|g| format!("enu:{:.8},{:.8},{:.3}", g.lat_deg, g.lon_deg, g.alt_amsl_m))
    }
}

/// Checks a name: non-empty, no surrounding blanks, no control characters.
pub(super) fn check_name(name: &str) -> Result<(), StoreError> {
    let invalid = |message| Err(StoreError::InvalidAssetName { name: name.to_string(), message });
    if name.is_empty() {
        invalid("an asset needs a non-empty name")
    } else if name.trim() != name {
        invalid("leading or trailing blanks")
    } else if name.chars().any(char::is_control) {
        invalid("control characters")
    } else {
        Ok(())
    }
}

pub(super) fn insert(connection: &Connection, database: &Path, asset: &NewAsset) -> Result<AssetId, StoreError> {
    check_name(&asset.name)?;
    if let Some(g) = &asset.location
        && !g.is_valid()
    {
        return Err(StoreError::InvalidLocation {
            asset: asset.name.clone(),
            message: format!(
                "({}, {}, {} m): expected latitude in [-90, 90], longitude in [-180, 180], finite altitude",
                g.lat_deg, g.lon_deg, g.alt_amsl_m
            ),
        });
    }
    if find(connection, database, &asset.name)?.is_some() {
        return Err(StoreError::AssetExists { asset: asset.name.clone() });
    }
    connection
        .execute(
            "INSERT INTO assets (name, latitude_deg, longitude_deg, altitude_amsl_m, spec_path, spec_toml)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![
                asset.name,
                asset.location.map(|g| g.lat_deg),
                asset.location.map(|g| g.lon_deg),
                asset.location.map(|g| g.alt_amsl_m),
                asset.spec.as_ref().and_then(|s| s.path.clone()),
                asset.spec.as_ref().map(|s| s.toml.clone()),
            ],
        )
        .map_err(|source| db_error(database, format!("cannot add asset {:?}", asset.name), source))?;
    Ok(AssetId(connection.last_insert_rowid()))
}

const COLUMNS: &str = "id, name, latitude_deg, longitude_deg, altitude_amsl_m, spec_path, spec_toml, created_utc";

fn from_row(row: &Row<'_>) -> rusqlite::Result<AssetRecord> {
    let (lat, lon, alt): (Option<f64>, Option<f64>, Option<f64>) = (row.get(2)?, row.get(3)?, row.get(4)?);
    let location = match (lat, lon, alt) {
        (Some(lat_deg), Some(lon_deg), Some(alt_amsl_m)) => Some(Geodetic { lat_deg, lon_deg, alt_amsl_m }),
        _ => None,
    };
    let (path, toml): (Option<String>, Option<String>) = (row.get(5)?, row.get(6)?);
    Ok(AssetRecord {
        id: AssetId(row.get(0)?),
        name: row.get(1)?,
        location,
        spec: toml.map(|toml| StructureSpec { path, toml }),
        created_utc: row.get(7)?,
    })
}

pub(super) fn find(connection: &Connection, database: &Path, name: &str) -> Result<Option<AssetRecord>, StoreError> {
    connection
        .query_row(&format!("SELECT {COLUMNS} FROM assets WHERE name = ?1"), [name], from_row)
        .optional()
        .map_err(|source| db_error(database, format!("cannot read asset {name:?}"), source))
}

pub(super) fn by_id(connection: &Connection, database: &Path, id: AssetId) -> Result<AssetRecord, StoreError> {
    connection
        .query_row(&format!("SELECT {COLUMNS} FROM assets WHERE id = ?1"), [id.0], from_row)
        .map_err(|source| db_error(database, format!("cannot read asset #{}", id.0), source))
}

pub(super) fn list(connection: &Connection, database: &Path) -> Result<Vec<AssetRecord>, StoreError> {
    let read = || -> rusqlite::Result<Vec<AssetRecord>> {
        let mut statement = connection.prepare(&format!("SELECT {COLUMNS} FROM assets ORDER BY name"))?;
        statement.query_map([], from_row)?.collect()
    };
    read().map_err(|source| db_error(database, "cannot list assets", source))
}
