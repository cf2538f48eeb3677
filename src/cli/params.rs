//! `twinspect params check FILE --connect ADDR` and `twinspect params apply
//! FILE --connect ADDR`: compare the vehicle's parameters with a baseline
//! from `firmware-config/` (QGroundControl `.params` for PX4, `.parm` for
//! ArduPilot) and, for `apply`, set every differing one, each verified by
//! the vehicle's echo, then check again.
//!
//! `check` exits with an error when anything differs, so a preflight script
//! can stop on it; safety-relevant differences (failsafe actions, battery
//! thresholds, geofence, link loss) are marked.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

use super::connect::{ConnectArgs, runtime};
use crate::link::param_file::{ParamDiff, ParamFile};

/// Arguments of `twinspect params`.
#[derive(Debug, Args)]
pub struct ParamsArgs {
    #[command(subcommand)]
    action: ParamsAction,
}

#[derive(Debug, Subcommand)]
enum ParamsAction {
    /// Compare the vehicle's parameters with a baseline; fails when any differs.
    Check(ParamsFileArgs),
    /// Set every parameter that differs from the baseline, verify each, and check again.
    Apply(ParamsFileArgs),
}

#[derive(Debug, Args)]
struct ParamsFileArgs {
    /// The baseline (`.params` for PX4, `.parm` for ArduPilot).
    file: PathBuf,
    #[command(flatten)]
    connect: ConnectArgs,
}

fn read_baseline(path: &std::path::Path) -> anyhow::Result<ParamFile> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read baseline {}", path.display()))?;
    Ok(ParamFile::parse(path, &text)?)
}

fn print_diffs(diffs: &[ParamDiff]) {
    for d in diffs {
        println!(
            "  {:<16} line {:>3}: expected {:<10} vehicle {:<10}{}",
            d.name,
            d.line,
            d.expected,
            d.actual.map(|a| a.to_string()).unwrap_or_else(|| "(missing)".into()),
            if d.safety_relevant { "  [safety]" } else { "" }
        );
    }
}

pub fn run(args: &ParamsArgs) -> anyhow::Result<()> {
    let (file_args, apply) = match &args.action {
        ParamsAction::Check(a) => (a, false),
        ParamsAction::Apply(a) => (a, true),
    };
    let baseline = read_baseline(&file_args.file)?;
    runtime()?.block_on(async {
        let vehicle = file_args.connect.vehicle().await?;
        let (diffs, table) = vehicle
            .diff_baseline(&baseline)
            .await
            .with_context(|| format!("checking {} against the vehicle", file_args.file.display()))?;
        println!(
            "{}: {} parameters, {} differ ({} safety-relevant) on vehicle {} ({} parameters)",
            file_args.file.display(),
            baseline.entries.len(),
            diffs.len(),
            diffs.iter().filter(|d| d.safety_relevant).count(),
            vehicle.target(),
            table.params.len()
        );
        print_diffs(&diffs);
        if !apply {
            if diffs.is_empty() {
                return Ok(());
            }
            anyhow::bail!("{} parameter(s) differ from {}", diffs.len(), file_args.file.display());
        }
        let set = vehicle
            .apply_baseline(&baseline)
            .await
            .with_context(|| format!("applying {}", file_args.file.display()))?;
        for d in &set {
            println!("  set {} = {}", d.name, d.expected);
        }
        println!("applied {} parameter(s); the vehicle now matches {}", set.len(), file_args.file.display());
        Ok(())
    })
}
