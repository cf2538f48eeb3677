//! `twinspect params check FILE --connect ADDR` and `twinspect params apply
//! FILE --connect ADDR`: compare the vehicle's parameters with a baseline
//! from `firmware-config/` (QGroundControl `.params` for PX4, `.parm` for
//! ArduPilot) and, for `apply`, set every differing one, each verified by
//! the vehicle's echo, then check again.
//!
//! `check` exits with an error when anything differs, so a preflight script
//! can stop on it; safety-relevant differences (failsafe actions, battery
//! thresholds, geofence, link loss) are marked.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

use super::connect::{ConnectArgs, runtime};
use crate::link::modes::Firmware;
use crate::link::param::{ParamValue, is_integer};
use crate::link::param_file::{self, Flavour, ParamDiff, ParamFile};
use crate::vehicle::Vehicle;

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

fn check_flavour(baseline: &ParamFile, vehicle: &Vehicle, path: &std::path::Path) -> anyhow::Result<()> {
    let matches = matches!(
        (baseline.flavour, vehicle.firmware()),
        (Flavour::Px4, Firmware::Px4) | (Flavour::ArduPilot, Firmware::ArduPilot)
    );
    if !matches {
        anyhow::bail!(
            "{} is a {:?} baseline but the vehicle runs {:?}",
            path.display(),
            baseline.flavour,
            vehicle.firmware()
        );
    }
    Ok(())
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

async fn vehicle_values(vehicle: &Vehicle) -> anyhow::Result<(BTreeMap<String, f64>, crate::link::param::ParamTable)> {
    let table = vehicle.params().await.context("reading the vehicle's parameters")?;
    let values = table.params.iter().map(|(name, p)| (name.clone(), p.value.as_f64())).collect();
    Ok((values, table))
}

pub fn run(args: &ParamsArgs) -> anyhow::Result<()> {
    let (file_args, apply) = match &args.action {
        ParamsAction::Check(a) => (a, false),
        ParamsAction::Apply(a) => (a, true),
    };
    let baseline = read_baseline(&file_args.file)?;
    runtime()?.block_on(async {
        let vehicle = file_args.connect.vehicle().await?;
        check_flavour(&baseline, &vehicle, &file_args.file)?;
        let (values, table) = vehicle_values(&vehicle).await?;
        let diffs = param_file::diff(&baseline, &values);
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
        if let Some(missing) = diffs.iter().find(|d| d.is_missing()) {
            anyhow::bail!(
                "{}:{}: the vehicle has no parameter {}; nothing was changed",
                file_args.file.display(),
                missing.line,
                missing.name
            );
        }
        for d in &diffs {
            let Some(current) = table.params.get(&d.name) else { continue };
            let value = if is_integer(current.param_type) {
                ParamValue::Int(d.expected.round() as i64)
            } else {
                ParamValue::Real(d.expected as f32)
            };
            vehicle
                .set_param(&d.name, value, current.param_type)
                .await
                .with_context(|| format!("setting {} (line {} of {})", d.name, d.line, file_args.file.display()))?;
            println!("  set {} = {}", d.name, d.expected);
        }
        let (values, _) = vehicle_values(&vehicle).await?;
        let left = param_file::diff(&baseline, &values);
        if !left.is_empty() {
            print_diffs(&left);
            anyhow::bail!("{} parameter(s) still differ after applying {}", left.len(), file_args.file.display());
        }
        println!("applied {} parameter(s); the vehicle now matches {}", diffs.len(), file_args.file.display());
        Ok(())
    })
}
