//! The reference store: the database the paper keeps its reference models
//! in. One folder holds an embedded SQLite database (`store.sqlite`) and the
//! model files it vouches for (`models/<sha256>.<ext>`):
//!
//! * **assets** — the structures inspected: a unique name, the location of
//!   the structure's origin (the local ENU origin), the mission spec text;
//! * **models** — point clouds of an asset, copied into `models/` under
//!   their SHA-256 so a reference cannot change under us, with point count,
//!   frame and the capture they came from;
//! * **baselines** — which model is an asset's reference, with history
//!   (the current baseline is the newest row);
//! * **inspections** — a comparison of a current model with the reference:
//!   alignment, thresholds, defects, report folder.
//!
//! Rules the module keeps:
//! * **Integrity on every read.** Whenever a model is handed out
//!   ([`Store::model`], [`Store::baseline`], [`Store::list_baselines`],
//!   [`Store::baseline_history`]) its file is hashed again; a mismatch is
//!   [`StoreError::Tampered`], naming the file and both hashes.
//! * **Transactional writes.** Every write runs in one immediate SQLite
//!   transaction ([`StoreTransaction`]); model files are written to a
//!   temporary file, renamed into place inside the transaction and removed
//!   again if it rolls back, so a failure leaves neither a row nor a file.
//! * **Versioned schema** ([`schema`]): migrations keyed by `PRAGMA
//!   user_version`; foreign keys on; WAL journal.
//!
//! Not here: comparing clouds ([`crate::inspection`]) and the command line
//! (`cli::store`, `cli::inspect`).

mod assets;
mod baselines;
mod inspections;
mod models;
pub mod schema;
mod transaction;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use rusqlite::Connection;

pub use assets::{AssetRecord, NewAsset, StructureSpec};
pub use baselines::Baseline;
pub use inspections::{InspectionRecord, NewInspection};
pub use models::ModelRecord;
pub use transaction::StoreTransaction;

/// The database file inside a store folder.
pub const DATABASE_FILE: &str = "store.sqlite";
/// The folder of model files inside a store folder.
pub const MODELS_DIR: &str = "models";

/// Row id of an asset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct AssetId(pub i64);

/// Row id of a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ModelId(pub i64);

/// Row id of an inspection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct InspectionId(pub i64);

impl std::fmt::Display for ModelId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "#{}", self.0)
    }
}

impl std::fmt::Display for InspectionId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// Everything that can go wrong with the store, naming the asset, model or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A file or folder of the store (or a file being added) could not be read or written.
    #[error("{path}: {action}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done (`cannot create the store folder`, …).
        action: &'static str,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// SQLite failed.
    #[error("store database {path}: {action}")]
    Database {
        /// The database file.
        path: PathBuf,
        /// What was being done.
        action: String,
        /// SQLite's error.
        #[source]
        source: rusqlite::Error,
    },
    /// [`Store::open_existing`] found no database.
    #[error("no store at {dir} (no {DATABASE_FILE}); create one with `twinspect store --db {dir} asset add NAME`")]
    NotAStore {
        /// The folder.
        dir: PathBuf,
    },
    /// The database was written by a newer twinspect.
    #[error("store database {path} has schema version {found}; this twinspect knows versions up to {known}")]
    SchemaTooNew {
        /// The database file.
        path: PathBuf,
        /// Its `user_version`.
        found: i64,
        /// The newest version this build migrates to.
        known: i64,
    },
    /// An asset name is empty or unusable.
    #[error("asset name {name:?}: {message}")]
    InvalidAssetName {
        /// The name given.
        name: String,
        /// What is wrong.
        message: &'static str,
    },
    /// A location is out of range.
    #[error("asset {asset:?}: location {message}")]
    InvalidLocation {
        /// The asset.
        asset: String,
        /// What is wrong.
        message: String,
    },
    /// An asset of that name exists already.
    #[error("asset {asset:?} is already in the store")]
    AssetExists {
        /// The asset.
        asset: String,
    },
    /// No asset of that name.
    #[error("asset {asset:?} is not in the store {dir}")]
    UnknownAsset {
        /// The asset.
        asset: String,
        /// The store folder.
        dir: PathBuf,
    },
    /// No model with that id.
    #[error("model {model} is not in the store {dir}")]
    UnknownModel {
        /// The model.
        model: ModelId,
        /// The store folder.
        dir: PathBuf,
    },
    /// The model belongs to another asset.
    #[error("model {model} belongs to asset {owner:?}, not {asset:?}")]
    ModelOfAnotherAsset {
        /// The model.
        model: ModelId,
        /// The asset it was used for.
        asset: String,
        /// The asset it belongs to.
        owner: String,
    },
    /// The asset has no reference model yet.
    #[error("asset {asset:?} has no baseline (reference model); set one with `twinspect baseline set {asset} MODEL`")]
    NoBaseline {
        /// The asset.
        asset: String,
    },
    /// A file being added is not a point cloud the store can read.
    #[error("cannot add {path} as a model of {asset:?}")]
    Cloud {
        /// The file.
        path: PathBuf,
        /// The asset.
        asset: String,
        /// The reader's error.
        #[source]
        source: crate::cloud::CloudError,
    },
    /// A file being added changed while it was read.
    #[error("{path} changed while it was being added to the store; add it again once it is complete")]
    ChangedWhileAdding {
        /// The file.
        path: PathBuf,
    },
    /// A stored model file is missing.
    #[error("model {model} of asset {asset:?}: its file {file} is missing from the store")]
    ModelFileMissing {
        /// The model.
        model: ModelId,
        /// Its asset.
        asset: String,
        /// The file.
        file: PathBuf,
    },
    /// A stored model file no longer has the content the store recorded.
    #[error(
        "model {model} of asset {asset:?}: {file} has SHA-256 {found_sha256}, the store recorded {expected_sha256}; \
         the file was changed or damaged"
    )]
    Tampered {
        /// The model.
        model: ModelId,
        /// Its asset.
        asset: String,
        /// The file.
        file: PathBuf,
        /// The hash recorded when the model was added.
        expected_sha256: String,
        /// The hash of the file now.
        found_sha256: String,
    },
    /// An inspection to record is inconsistent.
    #[error("inspection of asset {asset:?}: {message}")]
    InvalidInspection {
        /// The asset.
        asset: String,
        /// What is wrong.
        message: String,
    },
}

/// An open store: a folder with the database and the model files.
#[derive(Debug)]
pub struct Store {
    dir: PathBuf,
    database: PathBuf,
    connection: Connection,
}

impl Store {
    /// Opens the store in `dir`, creating the folder, `store.sqlite` and
    /// `models/` if missing and migrating the schema to the current version.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir.join(MODELS_DIR)).map_err(|source| StoreError::Io {
            path: dir.join(MODELS_DIR),
            action: "cannot create the store's model folder",
            source,
        })?;
        Self::connect(dir)
    }

    /// Opens an existing store; [`StoreError::NotAStore`] when `dir` holds
    /// no database (nothing is created then).
    pub fn open_existing(dir: &Path) -> Result<Self, StoreError> {
        if !dir.join(DATABASE_FILE).is_file() {
            return Err(StoreError::NotAStore { dir: dir.to_path_buf() });
        }
        Self::open(dir)
    }

    fn connect(dir: &Path) -> Result<Self, StoreError> {
        let database = dir.join(DATABASE_FILE);
        let mut connection = Connection::open(&database).map_err(|source| StoreError::Database {
            path: database.clone(),
            action: "cannot open".into(),
            source,
        })?;
        schema::configure(&connection).map_err(|source| StoreError::Database {
            path: database.clone(),
            action: "cannot configure (foreign keys, WAL, busy timeout)".into(),
            source,
        })?;
        schema::migrate(&mut connection, &database)?;
        Ok(Self { dir: dir.to_path_buf(), database, connection })
    }

    /// The store folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Begins a write transaction (immediate: the write lock is taken now, so
    /// two processes adding the same model file cannot interleave). Dropping
    /// it without [`StoreTransaction::commit`] rolls back and removes the
    /// model files it added.
    pub fn transaction(&mut self) -> Result<StoreTransaction<'_>, StoreError> {
        let tx = self
            .connection
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(|source| db_error(&self.database, "cannot begin a transaction", source))?;
        Ok(StoreTransaction::new(tx, &self.dir, &self.database))
    }

    /// Adds an asset (one transaction).
    pub fn add_asset(&mut self, asset: &NewAsset) -> Result<AssetId, StoreError> {
        let mut tx = self.transaction()?;
        let id = tx.add_asset(asset)?;
        tx.commit()?;
        Ok(id)
    }

    /// Copies `file` into the store as a model of `asset` (one transaction);
    /// see [`StoreTransaction::add_model`].
    pub fn add_model(
        &mut self,
        asset: &str,
        file: &Path,
        frame: &str,
        source: Option<&str>,
    ) -> Result<ModelId, StoreError> {
        let mut tx = self.transaction()?;
        let id = tx.add_model(asset, file, frame, source)?;
        tx.commit()?;
        Ok(id)
    }

    /// Makes `model` the reference of `asset` (one transaction); see
    /// [`StoreTransaction::set_baseline`].
    pub fn set_baseline(&mut self, asset: &str, model: ModelId) -> Result<bool, StoreError> {
        let mut tx = self.transaction()?;
        let changed = tx.set_baseline(asset, model)?;
        tx.commit()?;
        Ok(changed)
    }

    /// Records an inspection (one transaction); see [`StoreTransaction::record_inspection`].
    pub fn record_inspection(&mut self, inspection: &NewInspection) -> Result<InspectionId, StoreError> {
        let mut tx = self.transaction()?;
        let id = tx.record_inspection(inspection)?;
        tx.commit()?;
        Ok(id)
    }

    /// The asset called `name`.
    pub fn asset(&self, name: &str) -> Result<AssetRecord, StoreError> {
        self.find_asset(name)?
            .ok_or_else(|| StoreError::UnknownAsset { asset: name.to_string(), dir: self.dir.clone() })
    }

    /// The asset called `name`, if any.
    pub fn find_asset(&self, name: &str) -> Result<Option<AssetRecord>, StoreError> {
        assets::find(&self.connection, &self.database, name)
    }

    /// Every asset, by name.
    pub fn list_assets(&self) -> Result<Vec<AssetRecord>, StoreError> {
        assets::list(&self.connection, &self.database)
    }

    /// A model, its file verified against the recorded SHA-256.
    pub fn model(&self, model: ModelId) -> Result<ModelRecord, StoreError> {
        models::get_verified(&self.connection, &self.database, &self.dir, model)
    }

    /// The current reference model of `asset` (file verified);
    /// [`StoreError::NoBaseline`] when it has none.
    pub fn baseline(&self, asset: &str) -> Result<Baseline, StoreError> {
        let record = self.asset(asset)?;
        baselines::current(&self.connection, &self.database, &self.dir, &record)?
            .ok_or_else(|| StoreError::NoBaseline { asset: asset.to_string() })
    }

    /// The current baseline of every asset that has one, by asset name (files verified).
    pub fn list_baselines(&self) -> Result<Vec<Baseline>, StoreError> {
        let mut out = Vec::new();
        for asset in self.list_assets()? {
            if let Some(b) = baselines::current(&self.connection, &self.database, &self.dir, &asset)? {
                out.push(b);
            }
        }
        Ok(out)
    }

    /// Every baseline `asset` has had, newest (the current one) first (files verified).
    pub fn baseline_history(&self, asset: &str) -> Result<Vec<Baseline>, StoreError> {
        let record = self.asset(asset)?;
        baselines::history(&self.connection, &self.database, &self.dir, &record)
    }

    /// The inspections of `asset`, newest first.
    pub fn inspections(&self, asset: &str) -> Result<Vec<InspectionRecord>, StoreError> {
        let record = self.asset(asset)?;
        inspections::list(&self.connection, &self.database, &record)
    }
}

/// Wraps a SQLite error with the database and the action.
fn db_error(database: &Path, action: impl Into<String>, source: rusqlite::Error) -> StoreError {
    StoreError::Database { path: database.to_path_buf(), action: action.into(), source }
}
