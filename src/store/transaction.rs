//! A write transaction on the store: SQLite rows and model files together.
//!
//! SQLite rolls its rows back by itself; the model files written into
//! `models/` are this type's job. It remembers every file it created and
//! removes them when it is dropped without a successful commit (an error,
//! an early return, a panic unwinding), so a failure leaves neither a row
//! nor a file. Files that existed before (identical content shared with
//! another model) are never removed.

use std::path::{Path, PathBuf};

use super::{
    AssetId, AssetRecord, InspectionId, ModelId, NewAsset, NewInspection, StoreError, assets, baselines, db_error,
    inspections, models,
};

/// An open write transaction; see the module doc.
pub struct StoreTransaction<'s> {
    /// `None` once committed.
    tx: Option<rusqlite::Transaction<'s>>,
    dir: &'s Path,
    database: &'s Path,
    /// Model files created in this transaction, removed unless it commits.
    created_files: Vec<PathBuf>,
}

impl std::fmt::Debug for StoreTransaction<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StoreTransaction")
            .field("dir", &self.dir)
            .field("open", &self.tx.is_some())
            .field("created_files", &self.created_files)
            .finish()
    }
}

impl<'s> StoreTransaction<'s> {
    pub(super) fn new(tx: rusqlite::Transaction<'s>, dir: &'s Path, database: &'s Path) -> Self {
        Self { tx: Some(tx), dir, database, created_files: Vec::new() }
    }

    fn connection(&self) -> Result<&rusqlite::Connection, StoreError> {
        // Only `commit` takes the transaction, and it consumes `self`.
        self.tx.as_deref().ok_or_else(|| {
            let misuse = rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_MISUSE);
            db_error(self.database, "transaction used after commit", rusqlite::Error::SqliteFailure(misuse, None))
        })
    }

    /// The asset called `name`, if any (as this transaction sees it).
    pub fn find_asset(&self, name: &str) -> Result<Option<AssetRecord>, StoreError> {
        assets::find(self.connection()?, self.database, name)
    }

    /// The asset called `name`; [`StoreError::UnknownAsset`] when there is none.
    pub fn asset(&self, name: &str) -> Result<AssetRecord, StoreError> {
        self.find_asset(name)?
            .ok_or_else(|| StoreError::UnknownAsset { asset: name.to_string(), dir: self.dir.to_path_buf() })
    }

    /// Adds an asset; [`StoreError::AssetExists`] when the name is taken.
    pub fn add_asset(&mut self, asset: &NewAsset) -> Result<AssetId, StoreError> {
        assets::insert(self.connection()?, self.database, asset)
    }

    /// Copies `file` (PLY, PCD, LAS or LAZ) into the store as a model of
    /// `asset`, with its SHA-256 and point count; `frame` names its
    /// coordinate frame, `source` the capture it was made from.
    pub fn add_model(
        &mut self,
        asset: &str,
        file: &Path,
        frame: &str,
        source: Option<&str>,
    ) -> Result<ModelId, StoreError> {
        let inserted = models::insert(self.connection()?, self.database, self.dir, asset, file, frame, source)?;
        self.created_files.extend(inserted.created_file);
        Ok(inserted.id)
    }

    /// Makes `model` (a model of `asset` whose file checks out) the
    /// reference of `asset`; `false` when it already is (nothing recorded).
    pub fn set_baseline(&mut self, asset: &str, model: ModelId) -> Result<bool, StoreError> {
        baselines::set(self.connection()?, self.database, self.dir, asset, model)
    }

    /// Records an inspection; both models must belong to its asset.
    pub fn record_inspection(&mut self, inspection: &NewInspection) -> Result<InspectionId, StoreError> {
        inspections::insert(self.connection()?, self.database, self.dir, inspection)
    }

    /// Commits rows and files together.
    pub fn commit(mut self) -> Result<(), StoreError> {
        if let Some(tx) = self.tx.take() {
            tx.commit().map_err(|source| db_error(self.database, "cannot commit", source))?;
        }
        self.created_files.clear();
        Ok(())
    }
}

impl Drop for StoreTransaction<'_> {
    fn drop(&mut self) {
        // Not committed (or the commit failed): the rows roll back when `tx`
        // drops; the files go now.
        for path in self.created_files.drain(..) {
            if let Err(error) = std::fs::remove_file(&path) {
                tracing::warn!(file = %path.display(), %error, "cannot remove a model file of a rolled-back transaction");
            }
        }
    }
}
