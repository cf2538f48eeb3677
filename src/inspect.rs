//! An inspection of a stored asset: compare a new model with the asset's
//! reference exactly as `twinspect compare` would, write the report, and
//! record the inspection in the store. `twinspect inspect` and
//! `twinspect demo` both run it.
//!
//! Order, so a failure leaves nothing behind: the reference is read and
//! verified first (no baseline or a tampered file stops here, before
//! anything is written); then the comparison runs in memory; then one store
//! transaction adds the current model, records the inspection and — still
//! inside it — writes the report; only then does it commit. An error at any
//! step rolls the rows back and removes the copied model file.

use std::path::Path;

use crate::fs_atomic::WriteError;
use crate::inspection::{self, CompareOptions, CompareOutcome, InspectionError};
use crate::store::{Baseline, InspectionId, ModelId, NewInspection, Store, StoreError};

/// What an inspection recorded.
#[derive(Debug)]
pub struct Inspected {
    /// The reference it was compared with (as verified before the comparison).
    pub baseline: Baseline,
    /// The comparison and its rendered report.
    pub outcome: CompareOutcome,
    /// The current model's row.
    pub current_model: ModelId,
    /// The inspection's row.
    pub inspection: InspectionId,
    /// Defects recorded.
    pub defect_count: usize,
}

/// Why an inspection failed; nothing was recorded.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    /// The store refused (no baseline, a tampered reference, a database error).
    #[error(transparent)]
    Store(Box<StoreError>),
    /// The comparison failed.
    #[error(transparent)]
    Compare(#[from] InspectionError),
    /// The report could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// The report was written but the transaction recording it failed.
    #[error("the report in {report} was written but not recorded")]
    NotRecorded {
        /// The report folder.
        report: String,
        /// Why.
        #[source]
        source: Box<StoreError>,
    },
}

// Boxed: a store error carries paths and hashes, and every Result of this
// module would otherwise be as large as it.
impl From<StoreError> for InspectError {
    fn from(error: StoreError) -> Self {
        InspectError::Store(Box::new(error))
    }
}

/// Compares `current` (any frame and scale; recorded with `frame` and
/// `source`) with `asset`'s reference, writes the report into `out` and
/// records the inspection.
pub fn inspect(
    store: &mut Store,
    asset: &str,
    current: &Path,
    frame: &str,
    source: Option<&str>,
    options: &CompareOptions,
    out: &Path,
) -> Result<Inspected, InspectError> {
    let baseline = store.baseline(asset)?;
    let reference = &baseline.model;
    let outcome = inspection::compare_files(&reference.file, current, options)?;
    // The bytes compared must be the bytes verified (nothing swapped the file in between).
    if outcome.reference_file.sha256 != reference.sha256 {
        return Err(StoreError::Tampered {
            model: reference.id,
            asset: asset.to_string(),
            file: reference.file.clone(),
            expected_sha256: reference.sha256.clone(),
            found_sha256: outcome.reference_file.sha256.clone(),
        }
        .into());
    }

    let mut tx = store.transaction()?;
    let current_model = tx.add_model(asset, current, frame, source)?;
    let new = NewInspection::from_outcome(asset, reference.id, current_model, &outcome, out)?;
    let inspection = tx.record_inspection(&new)?;
    crate::fs_atomic::write_all(out, &outcome.files)?;
    tx.commit()
        .map_err(|source| InspectError::NotRecorded { report: out.display().to_string(), source: Box::new(source) })?;
    Ok(Inspected { defect_count: new.defects.len(), baseline, outcome, current_model, inspection })
}
