//! `twinspect status --connect ADDR [--json] [--count N]`: the live vehicle
//! state — mode, armed, position, battery, GNSS, link quality — once a
//! second until interrupted (or `--count` lines), as a table line or one
//! JSON object per line.

use std::time::Duration;

use clap::Args;
use serde_json::json;

use super::connect::{ConnectArgs, runtime};
use crate::vehicle::Vehicle;

/// Arguments of `twinspect status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    #[command(flatten)]
    connect: ConnectArgs,
    /// One JSON object per line instead of text.
    #[arg(long)]
    json: bool,
    /// Stop after this many lines (default: until Ctrl-C).
    #[arg(long)]
    count: Option<u64>,
    /// Seconds between lines.
    #[arg(long, default_value_t = 1.0)]
    interval_s: f64,
}

fn line(vehicle: &Vehicle, json: bool) -> String {
    let t = vehicle.telemetry().snapshot();
    let hb = vehicle.heartbeat();
    let stats = vehicle.link().stats();
    if json {
        return json!({
            "autopilot": format!("{:?}", vehicle.firmware()),
            "system_id": vehicle.target().system_id,
            "alive": hb.map(|h| h.alive),
            "armed": hb.map(|h| h.armed),
            "mode": hb.map(|h| h.mode.name()),
            "telemetry": t,
            "link": stats,
            "link_loss_fraction": stats.loss_fraction(),
        })
        .to_string();
    }
    let position = t
        .position
        .map(|p| {
            format!("{:.7} {:.7} {:.1} m AMSL ({:.1} m rel)", p.lat_deg, p.lon_deg, p.alt_amsl_m, p.relative_alt_m)
        })
        .unwrap_or_else(|| "no position".into());
    let battery = t
        .battery
        .map(|b| {
            format!(
                "{} {}",
                b.voltage_v.map(|v| format!("{v:.2} V")).unwrap_or_else(|| "? V".into()),
                b.remaining_pct.map(|r| format!("{r:.0} %")).unwrap_or_else(|| "? %".into())
            )
        })
        .unwrap_or_else(|| "no battery".into());
    let gnss = t
        .gnss
        .map(|g| format!("{:?} {} sats", g.fix_type, g.satellites.map(|s| s.to_string()).unwrap_or("?".into())))
        .unwrap_or_else(|| "no GNSS".into());
    format!(
        "{} {} | {} | battery {} | {} | link {} in, {:.1} % loss{}",
        hb.map(|h| h.mode.name()).unwrap_or("?"),
        if hb.is_some_and(|h| h.armed) { "ARMED" } else { "disarmed" },
        position,
        battery,
        gnss.replace("GPS_FIX_TYPE_", ""),
        stats.messages_in,
        stats.loss_fraction() * 100.0,
        if hb.is_some_and(|h| !h.alive) { " | HEARTBEAT LOST" } else { "" }
    )
}

pub fn run(args: &StatusArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let vehicle = args.connect.vehicle().await?;
        let mut tick = tokio::time::interval(Duration::from_secs_f64(args.interval_s.max(0.05)));
        let mut printed = 0u64;
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                _ = tokio::signal::ctrl_c() => return Ok(()),
            }
            // Let the first telemetry arrive before the first line.
            if printed == 0 {
                tokio::time::sleep(Duration::from_millis(300)).await;
            }
            println!("{}", line(&vehicle, args.json));
            printed += 1;
            if args.count.is_some_and(|n| printed >= n) {
                return Ok(());
            }
        }
    })
}
