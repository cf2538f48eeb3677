//! `twinspect baseline set ASSET MODEL` and `twinspect baseline list`: put a
//! point cloud into the reference store as an asset's reference model, and
//! show the current reference of every asset.
//!
//! `baseline set` refuses an asset the store does not know unless
//! `--create` is given: a typo must not silently start a second asset with
//! no history. With `--create` the asset is added without location or
//! spec (`twinspect store asset add` records those).

use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::store::{DbArg, short_sha};
use crate::store::{NewAsset, Store};

/// Arguments of `twinspect baseline`.
#[derive(Debug, Args)]
pub struct BaselineArgs {
    #[command(flatten)]
    db: DbArg,
    #[command(subcommand)]
    command: BaselineCommand,
}

#[derive(Debug, Subcommand)]
enum BaselineCommand {
    /// Copy a model into the store and make it the asset's reference.
    Set(SetArgs),
    /// The current reference of every asset.
    List,
}

#[derive(Debug, Args)]
struct SetArgs {
    /// The asset.
    asset: String,
    /// The reference model (PLY, PCD, LAS or LAZ), metres.
    model: PathBuf,
    /// Its coordinate frame [default: the asset's local ENU frame, `enu:<lat>,<lon>,<alt>`, else `local`].
    #[arg(long)]
    frame: Option<String>,
    /// The capture it was made from (dataset folder or free text) [default: none; the file's path is kept].
    #[arg(long)]
    source: Option<String>,
    /// Add the asset (without location or spec) if the store does not have it.
    #[arg(long)]
    create: bool,
}

pub fn run(args: &BaselineArgs) -> anyhow::Result<()> {
    let dir = args.db.dir();
    match &args.command {
        BaselineCommand::Set(set) => {
            let mut store = if set.create { Store::open(&dir)? } else { Store::open_existing(&dir)? };
            let mut tx = store.transaction()?;
            let asset = match tx.find_asset(&set.asset)? {
                Some(asset) => asset,
                None if set.create => {
                    tx.add_asset(&NewAsset { name: set.asset.clone(), location: None, spec: None })?;
                    tx.asset(&set.asset)?
                }
                None => anyhow::bail!(
                    "asset {:?} is not in the store {}; add it with `twinspect store --db {} asset add {}` \
                     or pass --create",
                    set.asset,
                    dir.display(),
                    dir.display(),
                    set.asset
                ),
            };
            let frame = set.frame.clone().or_else(|| asset.enu_frame()).unwrap_or_else(|| "local".into());
            let model = tx.add_model(&set.asset, &set.model, &frame, set.source.as_deref())?;
            let changed = tx.set_baseline(&set.asset, model)?;
            tx.commit()?;
            let baseline = store.baseline(&set.asset)?;
            let m = &baseline.model;
            println!(
                "{}: {} model {} (sha {}, {} points, frame {}) stored as {}",
                set.asset,
                if changed { "reference is now" } else { "reference already is" },
                m.id,
                short_sha(&m.sha256),
                m.point_count,
                m.frame,
                m.file.display()
            );
        }
        BaselineCommand::List => {
            let store = Store::open_existing(&dir)?;
            println!("{:<20} {:>6} {:<12} {:>10}  since", "asset", "model", "sha256", "points");
            for b in store.list_baselines()? {
                println!(
                    "{:<20} {:>6} {:<12} {:>10}  {}",
                    b.asset.name,
                    b.model.id.to_string(),
                    short_sha(&b.model.sha256),
                    b.model.point_count,
                    b.since_utc
                );
            }
        }
    }
    Ok(())
}
