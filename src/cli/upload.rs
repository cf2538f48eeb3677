//! `twinspect upload PLAN --connect ADDR [--sortie K]`: upload a mission
//! (`mission.plan`, `plan.json` or `.waypoints` from the planner or a ground
//! station), its geofence and rally points, reading every list back and
//! comparing item by item; and `twinspect download --connect ADDR --out
//! FILE`: the vehicle's mission as `QGC WPL 110` text.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavMissionType};

use super::connect::{ConnectArgs, runtime};
use crate::link::modes::Firmware;
use crate::mission::import::{self, ImportOptions};
use crate::mission::spec::Autopilot;
use crate::vehicle::mission::list_to_wire;

/// Arguments of `twinspect upload`.
#[derive(Debug, Args)]
pub struct UploadArgs {
    /// The plan: QGroundControl `.plan`, twinspect `plan.json` or `QGC WPL 110` `.waypoints`.
    plan: PathBuf,
    #[command(flatten)]
    connect: ConnectArgs,
    /// Which sortie of a several-sortie `plan.json` (from 0).
    #[arg(long)]
    sortie: Option<usize>,
}

/// Arguments of `twinspect download`.
#[derive(Debug, Args)]
pub struct DownloadArgs {
    #[command(flatten)]
    connect: ConnectArgs,
    /// Where to write the mission (`QGC WPL 110`).
    #[arg(long, short)]
    out: PathBuf,
}

pub fn run_upload(args: &UploadArgs) -> anyhow::Result<()> {
    let imported = import::read_with(&args.plan, &ImportOptions { sortie: args.sortie })?;
    runtime()?.block_on(async {
        let vehicle = args.connect.vehicle().await?;
        let autopilot = match vehicle.firmware() {
            Firmware::ArduPilot => Autopilot::Ardupilot,
            Firmware::Px4 | Firmware::Other => Autopilot::Px4,
        };
        let lists = [
            (MavMissionType::MAV_MISSION_TYPE_FENCE, imported.fence.clone()),
            (MavMissionType::MAV_MISSION_TYPE_RALLY, imported.rally.clone()),
            (MavMissionType::MAV_MISSION_TYPE_MISSION, imported.for_upload(autopilot)?),
        ];
        for (mission_type, items) in lists {
            // Empty fence or rally lists in the file leave the vehicle's alone.
            if items.is_empty() && mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION {
                continue;
            }
            let wire = list_to_wire(&items, mission_type)?;
            let report = vehicle
                .upload_verified(wire, mission_type)
                .await
                .with_context(|| format!("uploading {} to {}", args.plan.display(), args.connect.connect))?;
            println!(
                "{:?}: {} items uploaded in {:.2} s and verified in {:.2} s",
                mission_type, report.items, report.upload_s, report.verify_s
            );
        }
        Ok(())
    })
}

/// The mission as `QGC WPL 110` text. Row 0 of that format is home:
/// ArduPilot's item 0 is its home already; for PX4 the vehicle's
/// HOME_POSITION is put there and the items follow from row 1.
fn waypoints_text(items: &[MISSION_ITEM_INT_DATA], home: Option<MISSION_ITEM_INT_DATA>) -> String {
    let mut out = String::from("QGC WPL 110\n");
    let rows: Vec<MISSION_ITEM_INT_DATA> = home
        .into_iter()
        .chain(items.iter().cloned())
        .enumerate()
        .map(|(seq, item)| MISSION_ITEM_INT_DATA { seq: seq as u16, ..item })
        .collect();
    for item in &rows {
        let global = matches!(item.frame as u8, 0 | 3 | 5 | 6 | 10 | 11);
        let (x, y) = if global {
            (f64::from(item.x) * 1e-7, f64::from(item.y) * 1e-7)
        } else {
            (f64::from(item.x), f64::from(item.y))
        };
        // Writing to a String cannot fail.
        let _ = writeln!(
            out,
            "{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{:.7}\t{:.7}\t{}\t{}",
            item.seq,
            item.current,
            item.frame as u8,
            item.command as u16,
            item.param1,
            item.param2,
            item.param3,
            item.param4,
            x,
            y,
            item.z,
            item.autocontinue
        );
    }
    out
}

pub fn run_download(args: &DownloadArgs) -> anyhow::Result<()> {
    let (items, home) = runtime()?.block_on(async {
        let vehicle = args.connect.vehicle().await?;
        let items = vehicle.download(MavMissionType::MAV_MISSION_TYPE_MISSION).await?;
        let home = match vehicle.firmware() {
            Firmware::ArduPilot => None,
            Firmware::Px4 | Firmware::Other => {
                vehicle
                    .wait_until("HOME_POSITION", std::time::Duration::from_secs(5), |t, _| t.home.is_some())
                    .await
                    .context("the .waypoints format needs home in row 0")?;
                vehicle.telemetry().snapshot().home.map(|h| MISSION_ITEM_INT_DATA {
                    x: (h.lat_deg * 1e7).round() as i32,
                    y: (h.lon_deg * 1e7).round() as i32,
                    z: h.alt_amsl_m as f32,
                    command: mavlink::dialects::ardupilotmega::MavCmd::MAV_CMD_NAV_WAYPOINT,
                    frame: mavlink::dialects::ardupilotmega::MavFrame::MAV_FRAME_GLOBAL,
                    autocontinue: 1,
                    ..MISSION_ITEM_INT_DATA::default()
                })
            }
        };
        anyhow::Ok((items, home))
    })?;
    crate::fs_atomic::write(&args.out, waypoints_text(&items, home).as_bytes())?;
    println!("{} mission items written to {}", items.len(), args.out.display());
    Ok(())
}
