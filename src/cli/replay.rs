//! `twinspect replay FILE.tlog [--json]`: read a MAVLink recording and print
//! its census — a table for people, or one JSON object with `--json`.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::link::census::{self, Census};
use crate::link::tlog;

/// Arguments of `twinspect replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (`.tlog`: 8-byte big-endian Unix µs + one MAVLink frame per record).
    file: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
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
    if args.json {
        let json = serde_json::to_string(&census)
            .with_context(|| format!("cannot serialise the census of {}", args.file.display()))?;
        println!("{json}");
    } else {
        print!("{}", table(&census));
    }
    Ok(())
}
