//! `twinspect inspect ASSET CURRENT --out DIR`: compare a new capture of an
//! asset with its stored reference exactly as `twinspect compare` would,
//! write the report, and record the inspection in the store.
//!
//! Order, so a failure leaves nothing behind: the reference is read and
//! verified first (no baseline or a tampered file stops here, before
//! anything is written); then the comparison runs in memory; then one store
//! transaction adds the current model, records the inspection and — still
//! inside it — writes the report; only then does it commit. An error at any
//! step rolls the rows back and removes the copied model file.

use std::path::PathBuf;

use clap::Args;

use super::compare::{CompareFlags, print_outcome};
use super::store::{DbArg, short_sha};
use crate::inspection;
use crate::store::{NewInspection, Store, StoreError};

/// Arguments of `twinspect inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The asset inspected (its baseline is the reference).
    asset: String,
    /// The current model (PLY, PCD, LAS or LAZ), in any frame and scale.
    current: PathBuf,
    /// Output folder for the report (created if missing).
    #[arg(long, short)]
    out: PathBuf,
    #[command(flatten)]
    db: DbArg,
    /// Coordinate frame of the current model, as recorded with it (the inspection's alignment maps it into the
    /// reference frame).
    #[arg(long, default_value = "unknown")]
    frame: String,
    /// The capture the current model was made from (dataset folder or free text).
    #[arg(long)]
    source: Option<String>,
    #[command(flatten)]
    flags: CompareFlags,
}

pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let dir = args.db.dir();
    let mut store = Store::open_existing(&dir)?;
    let baseline = store.baseline(&args.asset)?;
    let reference = &baseline.model;
    let outcome = inspection::compare_files(&reference.file, &args.current, &args.flags.options())?;
    // The bytes compared must be the bytes verified (nothing swapped the file in between).
    if outcome.reference_file.sha256 != reference.sha256 {
        return Err(StoreError::Tampered {
            model: reference.id,
            asset: args.asset.clone(),
            file: reference.file.clone(),
            expected_sha256: reference.sha256.clone(),
            found_sha256: outcome.reference_file.sha256.clone(),
        }
        .into());
    }

    let mut tx = store.transaction()?;
    let current = tx.add_model(&args.asset, &args.current, &args.frame, args.source.as_deref())?;
    let new = NewInspection::from_outcome(&args.asset, reference.id, current, &outcome, &args.out)?;
    let id = tx.record_inspection(&new)?;
    crate::fs_atomic::write_all(&args.out, &outcome.files)?;
    tx.commit().map_err(|e| {
        anyhow::Error::new(e).context(format!("the report in {} was written but not recorded", args.out.display()))
    })?;

    print_outcome(&outcome, &args.out);
    println!(
        "recorded inspection {id} of {}: reference model {} (sha {}) → current model {current} (sha {}), {} defect(s)",
        args.asset,
        reference.id,
        short_sha(&reference.sha256),
        short_sha(&outcome.current_file.sha256),
        new.defects.len()
    );
    Ok(())
}
