//! `twinspect store [--db DIR] asset add|list` and `twinspect store [--db DIR]
//! history ASSET`: manage the assets of the reference store and show what
//! happened to one (its baselines and inspections). Also the `--db` option
//! every store command shares ([`DbArg`]).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

use crate::geo::Geodetic;
use crate::mission::spec::MissionSpec;
use crate::store::{NewAsset, Store, StructureSpec};

/// Environment variable naming the default store folder.
pub const DB_ENV: &str = "TWINSPECT_DB";
/// The store folder when neither `--db` nor `$TWINSPECT_DB` is given.
pub const DEFAULT_DB: &str = "twinspect-store";

/// `--db DIR`, shared by the store commands.
#[derive(Debug, Args)]
pub struct DbArg {
    /// Store folder (holds store.sqlite and models/) [default: $TWINSPECT_DB, else ./twinspect-store].
    #[arg(long, value_name = "DIR", global = true)]
    db: Option<PathBuf>,
}

impl DbArg {
    /// The store folder: `--db`, else `$TWINSPECT_DB`, else `./twinspect-store`.
    pub fn dir(&self) -> PathBuf {
        self.db
            .clone()
            .or_else(|| std::env::var_os(DB_ENV).filter(|v| !v.is_empty()).map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from(DEFAULT_DB))
    }
}

/// Arguments of `twinspect store`.
#[derive(Debug, Args)]
pub struct StoreArgs {
    #[command(flatten)]
    db: DbArg,
    #[command(subcommand)]
    command: StoreCommand,
}

#[derive(Debug, Subcommand)]
enum StoreCommand {
    /// Assets: the structures the store keeps references for.
    #[command(subcommand)]
    Asset(AssetCommand),
    /// An asset's baselines and inspections, newest first.
    History {
        /// The asset.
        asset: String,
    },
}

#[derive(Debug, Subcommand)]
enum AssetCommand {
    /// Add an asset (creates the store if missing).
    Add(AssetAddArgs),
    /// List the assets.
    List,
}

/// Arguments of `twinspect store asset add`.
#[derive(Debug, Args)]
struct AssetAddArgs {
    /// Unique name.
    name: String,
    /// Mission spec of the structure (its text is kept; its structure origin is the default location).
    #[arg(long, value_name = "TOML")]
    spec: Option<PathBuf>,
    /// Latitude of the structure's origin, degrees north.
    #[arg(long, requires_all = ["lon", "alt"], allow_negative_numbers = true)]
    lat: Option<f64>,
    /// Longitude of the structure's origin, degrees east.
    #[arg(long, requires_all = ["lat", "alt"], allow_negative_numbers = true)]
    lon: Option<f64>,
    /// Altitude of the structure's origin, metres above mean sea level.
    #[arg(long, requires_all = ["lat", "lon"], allow_negative_numbers = true)]
    alt: Option<f64>,
}

pub fn run(args: &StoreArgs) -> anyhow::Result<()> {
    let dir = args.db.dir();
    match &args.command {
        StoreCommand::Asset(AssetCommand::Add(add)) => {
            let mut spec = None;
            let mut location = None;
            if let Some(path) = &add.spec {
                let mission = MissionSpec::load(path)?;
                let toml = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read mission spec {}", path.display()))?;
                location = Some(mission.origin);
                spec = Some(StructureSpec { path: Some(path.display().to_string()), toml });
            }
            if let (Some(lat_deg), Some(lon_deg), Some(alt_amsl_m)) = (add.lat, add.lon, add.alt) {
                location = Some(Geodetic { lat_deg, lon_deg, alt_amsl_m });
            }
            let mut store = Store::open(&dir)?;
            store.add_asset(&NewAsset { name: add.name.clone(), location, spec })?;
            let asset = store.asset(&add.name)?;
            println!(
                "added asset {} ({}) to {}",
                asset.name,
                asset.enu_frame().unwrap_or_else(|| "no location".into()),
                dir.display()
            );
        }
        StoreCommand::Asset(AssetCommand::List) => {
            let store = Store::open_existing(&dir)?;
            println!("{:<20} {:<42} {:<28} created", "asset", "origin (lat, lon, alt AMSL)", "spec");
            for asset in store.list_assets()? {
                let origin = asset.location.map_or_else(
                    || "-".to_string(),
                    |g| format!("{:.6}, {:.6}, {:.1} m", g.lat_deg, g.lon_deg, g.alt_amsl_m),
                );
                let spec = asset.spec.as_ref().and_then(|s| s.path.clone()).unwrap_or_else(|| "-".into());
                println!("{:<20} {origin:<42} {spec:<28} {}", asset.name, asset.created_utc);
            }
        }
        StoreCommand::History { asset } => history(&Store::open_existing(&dir)?, asset)?,
    }
    Ok(())
}

/// Prints the baselines and inspections of `asset`.
fn history(store: &Store, asset: &str) -> anyhow::Result<()> {
    let record = store.asset(asset)?;
    println!(
        "asset {} ({}){}",
        record.name,
        record.enu_frame().unwrap_or_else(|| "no location".into()),
        record.spec.as_ref().and_then(|s| s.path.as_deref()).map(|p| format!(", spec {p}")).unwrap_or_default()
    );
    let baselines = store.baseline_history(asset)?;
    println!("baselines ({}), newest first:", baselines.len());
    for b in &baselines {
        let m = &b.model;
        println!(
            "  since {}  model {} sha {}  {} points  frame {}  from {}",
            b.since_utc,
            m.id,
            short_sha(&m.sha256),
            m.point_count,
            m.frame,
            m.source.as_deref().unwrap_or(&m.original_path)
        );
    }
    let inspections = store.inspections(asset)?;
    println!("inspections ({}), newest first:", inspections.len());
    for i in &inspections {
        println!(
            "  {} {}  reference model {} → current model {}  scale {:.5}  RMSE {:.4} m  threshold {:.4} m  \
             {} defect(s)  report {}",
            i.id,
            i.created_utc,
            i.reference_model,
            i.current_model,
            i.scale,
            i.rmse_m,
            i.threshold_m,
            i.defect_count,
            i.report_path.display()
        );
        for d in &i.defects {
            let number = |key: &str| d.get(key).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN);
            let centroid: Vec<String> = d
                .get("centroid_m")
                .and_then(serde_json::Value::as_array)
                .map(|c| c.iter().filter_map(serde_json::Value::as_f64).map(|v| format!("{v:.2}")).collect())
                .unwrap_or_default();
            println!(
                "      #{:<3} {:<9} at ({}) m, {} points, max deviation {:.3} m",
                d.get("id").and_then(serde_json::Value::as_u64).unwrap_or_default(),
                d.get("kind").and_then(serde_json::Value::as_str).unwrap_or("?"),
                centroid.join(", "),
                d.get("point_count").and_then(serde_json::Value::as_u64).unwrap_or_default(),
                number("max_deviation_m")
            );
        }
    }
    Ok(())
}

/// The first 12 hex digits of a SHA-256, as tables show it.
pub fn short_sha(sha256: &str) -> &str {
    sha256.get(..12).unwrap_or(sha256)
}
