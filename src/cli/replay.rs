//! `twinspect replay FILE.tlog [--json] [--states]`: read a MAVLink recording
//! and print its census — a table for people, or one JSON object with
//! `--json` — and with `--states` the vehicle's decoded state once a second
//! (mode, armed, position, battery, GNSS, mission item), decoded by the same
//! telemetry code the live link uses.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::link::Component;
use crate::link::census::{self, Census};
use crate::link::heartbeat::{HeartbeatConfig, HeartbeatMonitor};
use crate::link::tlog;
use crate::vehicle::telemetry::TelemetryState;

/// Arguments of `twinspect replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (`.tlog`: 8-byte big-endian Unix µs + one MAVLink frame per record).
    file: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Also print the decoded vehicle state once a second of the recording.
    #[arg(long)]
    states: bool,
}

/// The autopilot's state once a second of recording time.
#[derive(Debug, serde::Serialize)]
struct StateAt {
    time_s: f64,
    mode: Option<&'static str>,
    armed: Option<bool>,
    #[serde(flatten)]
    telemetry: TelemetryState,
}

fn states(records: &[tlog::Record]) -> Vec<StateAt> {
    let Some(first) = records.first() else { return Vec::new() };
    let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
    let mut telemetry = TelemetryState::default();
    let mut out = Vec::new();
    let epoch = std::time::Instant::now();
    let mut next_s = 0.0;
    for record in records {
        let Some(message) = &record.message else { continue };
        let time_s = record.time_unix_us.saturating_sub(first.time_unix_us) as f64 * 1e-6;
        let at = epoch + std::time::Duration::from_secs_f64(time_s);
        monitor.on_message(Component::new(record.system_id, record.component_id), message, at);
        let primary = monitor.primary().map(|a| a.autopilot.component);
        if primary == Some(Component::new(record.system_id, record.component_id)) {
            telemetry.apply(message);
        }
        if time_s >= next_s {
            let hb = monitor.primary();
            out.push(StateAt {
                time_s,
                mode: hb.map(|h| h.mode.name()),
                armed: hb.map(|h| h.armed),
                telemetry: telemetry.clone(),
            });
            next_s = time_s.floor() + 1.0;
        }
    }
    out
}

fn state_line(s: &StateAt) -> String {
    let position = s
        .telemetry
        .position
        .map(|p| format!("{:.7} {:.7} {:7.2} m", p.lat_deg, p.lon_deg, p.alt_amsl_m))
        .unwrap_or_else(|| "-".into());
    format!(
        "{:8.1} s  {:<14} {:<8} {}  battery {}  mission item {}",
        s.time_s,
        s.mode.unwrap_or("-"),
        match s.armed {
            Some(true) => "armed",
            Some(false) => "disarmed",
            None => "-",
        },
        position,
        s.telemetry.battery.and_then(|b| b.remaining_pct).map(|r| format!("{r:.0} %")).unwrap_or_else(|| "-".into()),
        s.telemetry.mission.map(|m| m.current_seq.to_string()).unwrap_or_else(|| "-".into())
    )
}

fn table(census: &Census) -> String {
    let mut out = String::new();
    let s = &census.stats;
    // Writing to a String cannot fail; the results are ignored for that reason.
    let _ = writeln!(
        out,
        "{} records over {:.1} s: {} decoded, {} unknown ids, {} CRC failures, {} undecodable, {} bytes skipped in {} stretches{}",
        s.records,
        census.duration_s,
        s.decoded,
        s.unknown_ids,
        s.crc_failures,
        s.parse_failures,
        s.skipped_bytes,
        s.corrupt_stretches,
        if s.truncated_tail { ", last record truncated" } else { "" }
    );
    if let Some(hb) = &census.heartbeat {
        let _ = writeln!(
            out,
            "vehicle {}/{}: {} {} base_mode {} custom_mode {} ({}) {}",
            hb.system_id,
            hb.component_id,
            hb.autopilot,
            hb.vehicle_type,
            hb.base_mode,
            hb.custom_mode,
            hb.mode.as_deref().unwrap_or("-"),
            hb.system_status
        );
    }
    if let Some(home) = &census.home {
        let _ = writeln!(out, "home {:.7} {:.7} {:.2} m AMSL", home.lat_deg, home.lon_deg, home.alt_amsl_m);
    }
    if !census.mission_items.is_empty() {
        let _ = writeln!(out, "mission items:");
        for item in &census.mission_items {
            let _ = writeln!(out, "  {:>4} {}", item.seq, item.command);
        }
    }
    let seqs = |list: &[census::SeqAt]| {
        list.iter().map(|s| format!("{}@{:.1}s", s.seq, s.time_s)).collect::<Vec<_>>().join(" ")
    };
    let _ = writeln!(out, "mission current: {}", seqs(&census.mission_current));
    let _ = writeln!(out, "items reached:   {}", seqs(&census.items_reached));
    let _ = writeln!(
        out,
        "camera: {} CAMERA_IMAGE_CAPTURED, {} CAMERA_TRIGGER",
        census.camera_image_captured, census.camera_trigger
    );
    let _ = writeln!(out, "{:>6} {:>6}  {:<32} {:>8} {:>9}", "sys", "comp", "message", "count", "rate Hz");
    for m in &census.messages {
        let _ = writeln!(
            out,
            "{:>6} {:>6}  {:<32} {:>8} {:>9.2}",
            m.system_id, m.component_id, m.message, m.count, m.rate_hz
        );
    }
    out
}

pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let recording = tlog::read(&args.file)?;
    let census = census::census(&recording.records, recording.stats);
    let states = if args.states { Some(states(&recording.records)) } else { None };
    if args.json {
        let mut value = serde_json::to_value(&census)
            .with_context(|| format!("cannot serialise the census of {}", args.file.display()))?;
        if let (Some(states), Some(object)) = (&states, value.as_object_mut()) {
            object.insert("states".into(), serde_json::to_value(states)?);
        }
        println!("{value}");
    } else {
        print!("{}", table(&census));
        for s in states.iter().flatten() {
            println!("{}", state_line(s));
        }
    }
    Ok(())
}
