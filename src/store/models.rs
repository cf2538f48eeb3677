//! Models: point-cloud files of an asset, copied into the store under their
//! content hash (`models/<sha256>.<ext>`) so a reference cannot change
//! under us, and verified against that hash every time they are read.
//!
//! Adding a model reads the file once into memory, hashes those bytes,
//! parses the file for its point count (with the reader's own checks, so a
//! corrupt file is refused before it is stored), reads it again to make sure
//! it did not change in between, and writes exactly the hashed bytes into
//! the store: temporary file, fsync, rename. The caller's transaction
//! ([`super::StoreTransaction`]) removes the file again if it rolls back.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use rusqlite::{Connection, OptionalExtension, params};
use sha2::{Digest, Sha256};

use super::{AssetId, MODELS_DIR, ModelId, StoreError, assets, db_error};

/// A stored model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelRecord {
    /// Row id.
    pub id: ModelId,
    /// The asset it belongs to.
    pub asset: String,
    /// The stored file (inside the store folder).
    pub file: PathBuf,
    /// SHA-256 of the file, hex.
    pub sha256: String,
    /// Points in the file.
    pub point_count: u64,
    /// Its coordinate frame: `enu:<lat>,<lon>,<alt>` or free text.
    pub frame: String,
    /// The capture it was made from (dataset folder or free text), if given.
    pub source: Option<String>,
    /// Where the file was copied from.
    pub original_path: String,
    /// When it was added, ISO 8601 UTC.
    pub created_utc: String,
}

/// Hex SHA-256 of a file, streamed.
pub(super) fn sha256_file(path: &Path) -> std::io::Result<String> {
    let mut hasher = Sha256::new();
    std::io::copy(&mut File::open(path)?, &mut hasher)?;
    Ok(format!("{:x}", hasher.finalize()))
}

/// What [`insert`] did on disk, for the transaction to undo.
pub(super) struct Inserted {
    /// The new row.
    pub id: ModelId,
    /// The file it created (`None` when identical content was stored already).
    pub created_file: Option<PathBuf>,
}

/// Copies `file` into the store and inserts its row.
pub(super) fn insert(
    connection: &Connection,
    database: &Path,
    dir: &Path,
    asset: &str,
    file: &Path,
    frame: &str,
    source: Option<&str>,
) -> Result<Inserted, StoreError> {
    let asset_record = assets::find(connection, database, asset)?
        .ok_or_else(|| StoreError::UnknownAsset { asset: asset.to_string(), dir: dir.to_path_buf() })?;
    let read = |path: &Path| {
        std::fs::read(path).map_err(|source| StoreError::Io {
            path: path.to_path_buf(),
            action: "cannot read the model file",
            source,
        })
    };
    let bytes = read(file)?;
    let sha256 = format!("{:x}", Sha256::digest(&bytes));
    let cloud = crate::cloud::read(file).map_err(|source| StoreError::Cloud {
        path: file.to_path_buf(),
        asset: asset.to_string(),
        source,
    })?;
    if format!("{:x}", Sha256::digest(read(file)?)) != sha256 {
        return Err(StoreError::ChangedWhileAdding { path: file.to_path_buf() });
    }
    // cloud::read accepted the extension, so it is one of ply/pcd/las/laz.
    let extension = file.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    let relative = format!("{MODELS_DIR}/{sha256}.{extension}");
    let stored = dir.join(&relative);
    let created_file = if stored.exists() {
        // Identical content is stored already (another model row, perhaps of
        // another asset, shares it): check it rather than overwrite it, so a
        // damaged file is reported instead of silently repaired.
        let found = sha256_file(&stored).map_err(|source| StoreError::Io {
            path: stored.clone(),
            action: "cannot read the stored model file",
            source,
        })?;
        match shared_model(connection, database, &relative)? {
            _ if found == sha256 => None,
            Some((model, owner)) => {
                return Err(StoreError::Tampered {
                    model,
                    asset: owner,
                    file: stored,
                    expected_sha256: sha256,
                    found_sha256: found,
                });
            }
            // No row vouches for it (left by a crash before a commit): replace it.
            None => {
                write_new(&stored, &bytes)?;
                Some(stored)
            }
        }
    } else {
        write_new(&stored, &bytes)?;
        Some(stored)
    };
    // The same content with the same frame and source is the same model.
    let existing = connection
        .query_row(
            "SELECT id FROM models WHERE asset_id = ?1 AND sha256 = ?2 AND frame = ?3 AND source IS ?4
                 AND file = ?5 ORDER BY id LIMIT 1",
            params![asset_record.id.0, sha256, frame, source, relative],
            |row| row.get(0),
        )
        .optional()
        .map_err(|source| db_error(database, format!("cannot look up the models of asset {asset:?}"), source))?;
    if let Some(id) = existing {
        return Ok(Inserted { id: ModelId(id), created_file });
    }
    let original = std::path::absolute(file).unwrap_or_else(|_| file.to_path_buf());
    let inserted = connection.execute(
        "INSERT INTO models (asset_id, file, sha256, point_count, frame, source, original_path)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
        params![asset_record.id.0, relative, sha256, cloud.len() as i64, frame, source, original.display().to_string()],
    );
    let id = match inserted {
        Ok(_) => ModelId(connection.last_insert_rowid()),
        Err(source) => {
            // The transaction is rolled back by the caller, which only knows
            // about the file once this returns Ok: remove it here.
            if let Some(path) = &created_file {
                let _ = std::fs::remove_file(path);
            }
            return Err(db_error(database, format!("cannot add model {} of asset {asset:?}", file.display()), source));
        }
    };
    Ok(Inserted { id, created_file })
}

/// The first model row (and its asset) that uses the stored file `relative`.
fn shared_model(
    connection: &Connection,
    database: &Path,
    relative: &str,
) -> Result<Option<(ModelId, String)>, StoreError> {
    connection
        .query_row(
            "SELECT m.id, a.name FROM models m JOIN assets a ON a.id = m.asset_id WHERE m.file = ?1 ORDER BY m.id LIMIT 1",
            [relative],
            |row| Ok((ModelId(row.get(0)?), row.get(1)?)),
        )
        .optional()
        .map_err(|source| db_error(database, format!("cannot look up the model stored as {relative}"), source))
}

/// Writes `bytes` to the new file `path`: temporary file in the same folder, fsync, rename.
fn write_new(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let temporary = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut out = File::create(&temporary)?;
        out.write_all(bytes)?;
        out.sync_all()?;
        std::fs::rename(&temporary, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    result.map_err(|source| StoreError::Io {
        path: path.to_path_buf(),
        action: "cannot write the model into the store",
        source,
    })
}

/// The row of `model`, without reading its file.
pub(super) fn get_unverified(
    connection: &Connection,
    database: &Path,
    dir: &Path,
    model: ModelId,
) -> Result<ModelRecord, StoreError> {
    connection
        .query_row(
            "SELECT m.id, a.name, m.file, m.sha256, m.point_count, m.frame, m.source, m.original_path, m.created_utc
             FROM models m JOIN assets a ON a.id = m.asset_id WHERE m.id = ?1",
            [model.0],
            |row| {
                Ok(ModelRecord {
                    id: ModelId(row.get(0)?),
                    asset: row.get(1)?,
                    file: dir.join(row.get::<_, String>(2)?),
                    sha256: row.get(3)?,
                    point_count: row.get::<_, i64>(4)?.max(0) as u64,
                    frame: row.get(5)?,
                    source: row.get(6)?,
                    original_path: row.get(7)?,
                    created_utc: row.get(8)?,
                })
            },
        )
        .optional()
        .map_err(|source| db_error(database, format!("cannot read model {model}"), source))?
        .ok_or_else(|| StoreError::UnknownModel { model, dir: dir.to_path_buf() })
}

/// The row of `model`, its file hashed and checked against the row.
pub(super) fn get_verified(
    connection: &Connection,
    database: &Path,
    dir: &Path,
    model: ModelId,
) -> Result<ModelRecord, StoreError> {
    let record = get_unverified(connection, database, dir, model)?;
    verify(&record)?;
    Ok(record)
}

/// Checks that the model's file still has the recorded SHA-256.
pub(super) fn verify(record: &ModelRecord) -> Result<(), StoreError> {
    let found = sha256_file(&record.file).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            StoreError::ModelFileMissing { model: record.id, asset: record.asset.clone(), file: record.file.clone() }
        } else {
            StoreError::Io { path: record.file.clone(), action: "cannot read the stored model file", source }
        }
    })?;
    if found != record.sha256 {
        return Err(StoreError::Tampered {
            model: record.id,
            asset: record.asset.clone(),
            file: record.file.clone(),
            expected_sha256: record.sha256.clone(),
            found_sha256: found,
        });
    }
    Ok(())
}

/// The asset a model belongs to.
pub(super) fn owner(connection: &Connection, database: &Path, model: ModelId) -> Result<Option<AssetId>, StoreError> {
    connection
        .query_row("SELECT asset_id FROM models WHERE id = ?1", [model.0], |row| row.get(0))
        .optional()
        .map(|id| id.map(AssetId))
        .map_err(|source| db_error(database, format!("cannot read model {model}"), source))
}
