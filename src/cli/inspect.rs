//! `twinspect inspect ASSET CURRENT --out DIR`: compare a new capture of an
//! asset with its stored reference exactly as `twinspect compare` would,
//! write the report, and record the inspection in the store
//! ([`crate::inspect`] does the work and says in what order).

use std::path::PathBuf;

use clap::Args;

use super::compare::{CompareFlags, print_outcome};
use super::store::{DbArg, short_sha};
use crate::inspect;
use crate::store::Store;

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
    let inspected = inspect::inspect(
        &mut store,
        &args.asset,
        &args.current,
        &args.frame,
        args.source.as_deref(),
        &args.flags.options(),
        &args.out,
    )?;
    let (outcome, reference) = (&inspected.outcome, &inspected.baseline.model);
    print_outcome(outcome, &args.out);
    println!(
        "recorded inspection {} of {}: reference model {} (sha {}) → current model {} (sha {}), {} defect(s)",
        inspected.inspection,
        args.asset,
        reference.id,
        short_sha(&reference.sha256),
        inspected.current_model,
        short_sha(&outcome.current_file.sha256),
        inspected.defect_count
    );
    Ok(())
}
