//! The store's schema and its migrations.
//!
//! `PRAGMA user_version` holds the number of migrations applied; opening a
//! store applies the missing ones in order, each in its own transaction
//! together with the version bump, so a store is always at some version,
//! never between two. A store at a version newer than this build knows is
//! refused rather than guessed at. Migrations are append-only: a released
//! one is never edited, a change is a new entry.
//!
//! Connection settings ([`configure`]): foreign keys on (SQLite's default is
//! off, per connection); WAL journal, so `baseline list` can read while an
//! `inspect` writes; `synchronous = NORMAL`, which in WAL mode is durable
//! across application crashes and consistent across power loss; a busy
//! timeout, so two commands on one store wait for each other instead of failing.

use std::path::Path;

use rusqlite::Connection;

use super::{StoreError, db_error};

/// The migrations, oldest first; version N = the first N applied.
///
/// Design notes for version 1:
/// * Timestamps are ISO 8601 UTC text written by SQLite itself
///   (`strftime('%Y-%m-%dT%H:%M:%fZ','now')`), so they sort as text.
/// * `models (id, asset_id)` is unique so baselines and inspections can
///   reference the pair: the database itself refuses a baseline or an
///   inspection that uses another asset's model.
/// * The current baseline of an asset is its newest `baselines` row; older
///   rows are the history.
pub const MIGRATIONS: &[&str] = &[r"
CREATE TABLE assets (
    id              INTEGER PRIMARY KEY,
    name            TEXT NOT NULL UNIQUE CHECK (length(name) > 0),
    latitude_deg    REAL CHECK (latitude_deg BETWEEN -90 AND 90),
    longitude_deg   REAL CHECK (longitude_deg BETWEEN -180 AND 180),
    altitude_amsl_m REAL,
    spec_path       TEXT,
    spec_toml       TEXT,
    created_utc     TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    CHECK ((latitude_deg IS NULL) = (longitude_deg IS NULL) AND (latitude_deg IS NULL) = (altitude_amsl_m IS NULL))
);

CREATE TABLE models (
    id            INTEGER PRIMARY KEY,
    asset_id      INTEGER NOT NULL REFERENCES assets (id),
    file          TEXT NOT NULL,
    sha256        TEXT NOT NULL CHECK (length(sha256) = 64),
    point_count   INTEGER NOT NULL CHECK (point_count >= 0),
    frame         TEXT NOT NULL,
    source        TEXT,
    original_path TEXT NOT NULL,
    created_utc   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    UNIQUE (id, asset_id)
);
CREATE INDEX models_by_asset ON models (asset_id);

CREATE TABLE baselines (
    id        INTEGER PRIMARY KEY,
    asset_id  INTEGER NOT NULL REFERENCES assets (id),
    model_id  INTEGER NOT NULL,
    since_utc TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    FOREIGN KEY (model_id, asset_id) REFERENCES models (id, asset_id)
);
CREATE INDEX baselines_by_asset ON baselines (asset_id, id);

CREATE TABLE inspections (
    id                     INTEGER PRIMARY KEY,
    asset_id               INTEGER NOT NULL REFERENCES assets (id),
    reference_model_id     INTEGER NOT NULL,
    current_model_id       INTEGER NOT NULL,
    reference_from_current TEXT NOT NULL,
    scale                  REAL NOT NULL,
    rmse_m                 REAL NOT NULL,
    inlier_fraction        REAL NOT NULL,
    converged              INTEGER NOT NULL CHECK (converged IN (0, 1)),
    threshold_m            REAL NOT NULL,
    thresholds             TEXT NOT NULL,
    report_path            TEXT NOT NULL,
    defects                TEXT NOT NULL,
    defect_count           INTEGER NOT NULL CHECK (defect_count >= 0),
    created_utc            TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    FOREIGN KEY (reference_model_id, asset_id) REFERENCES models (id, asset_id),
    FOREIGN KEY (current_model_id, asset_id) REFERENCES models (id, asset_id)
);
CREATE INDEX inspections_by_asset ON inspections (asset_id, id);
"];

/// The schema version this build creates and reads.
pub fn current_version() -> i64 {
    MIGRATIONS.len() as i64
}

/// Per-connection settings: foreign keys, WAL, synchronous, busy timeout.
pub fn configure(connection: &Connection) -> rusqlite::Result<()> {
    connection.busy_timeout(std::time::Duration::from_secs(10))?;
    connection.pragma_update(None, "foreign_keys", true)?;
    // journal_mode answers with the mode now in force; WAL persists in the file.
    let mode: String = connection.query_row("PRAGMA journal_mode = WAL", [], |row| row.get(0))?;
    if !mode.eq_ignore_ascii_case("wal") {
        tracing::warn!(mode, "SQLite kept its journal mode; the store works, but readers wait for writers");
    }
    connection.pragma_update(None, "synchronous", "NORMAL")
}

/// The version the database is at.
pub fn version(connection: &Connection) -> rusqlite::Result<i64> {
    connection.query_row("PRAGMA user_version", [], |row| row.get(0))
}

/// Applies the missing migrations, each with its version bump in one transaction.
pub fn migrate(connection: &mut Connection, database: &Path) -> Result<(), StoreError> {
    let found = version(connection).map_err(|source| db_error(database, "cannot read the schema version", source))?;
    let known = current_version();
    if found > known {
        return Err(StoreError::SchemaTooNew { path: database.to_path_buf(), found, known });
    }
    for (index, sql) in MIGRATIONS.iter().enumerate().skip(found.max(0) as usize) {
        let target = index as i64 + 1;
        let action = || format!("cannot migrate the schema to version {target}");
        let tx = connection
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(|source| db_error(database, action(), source))?;
        // Another process may have migrated while this one waited for the lock.
        let now = version(&tx).map_err(|source| db_error(database, action(), source))?;
        if now >= target {
            continue;
        }
        tx.execute_batch(sql).map_err(|source| db_error(database, action(), source))?;
        tx.pragma_update(None, "user_version", target).map_err(|source| db_error(database, action(), source))?;
        tx.commit().map_err(|source| db_error(database, action(), source))?;
        tracing::debug!(version = target, database = %database.display(), "migrated the store schema");
    }
    Ok(())
}
