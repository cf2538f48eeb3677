//! `.tlog` recording, as MAVProxy and QGroundControl write it: for every
//! packet, an 8-byte big-endian Unix time in microseconds, then the raw
//! MAVLink frame. Both directions go into one file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::MavMessage;

/// An open recording.
#[derive(Debug)]
pub struct TlogWriter {
    out: BufWriter<File>,
}

impl TlogWriter {
    /// Creates (or truncates) a recording.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        Ok(TlogWriter { out: BufWriter::new(File::create(path)?) })
    }

    /// Appends one packet stamped `time_utc_us`.
    pub fn record(&mut self, time_utc_us: u64, frame: &[u8]) -> std::io::Result<()> {
        self.out.write_all(&time_utc_us.to_be_bytes())?;
        self.out.write_all(frame)
    }

    /// Flushes buffered packets to disk.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// One record of a recording.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    /// Unix time, microseconds.
    pub time_utc_us: u64,
    /// Message id from the frame header (also for ids the dialect lacks).
    pub message_id: u32,
    /// Sender system.
    pub system_id: u8,
    /// Sender component.
    pub component_id: u8,
    /// The decoded message, when the dialect knows it and the CRC is good.
    pub message: Option<(MavHeader, MavMessage)>,
}

/// Reads a whole `.tlog`: every record whose frame is complete, decoded
/// where possible. Bytes that do not start a frame are skipped one at a
/// time until the next plausible record, so a corrupt stretch loses only
/// itself.
pub fn read_tlog(bytes: &[u8]) -> Vec<TlogRecord> {
    let mut records = Vec::new();
    let mut at = 0;
    while at + 8 + 8 <= bytes.len() {
        let time_utc_us = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap_or([0; 8]));
        let frame = &bytes[at + 8..];
        let length = match frame[0] {
            0xFD if frame.len() >= 10 => {
                let signed = frame[2] & 0x01 != 0;
                12 + usize::from(frame[1]) + if signed { 13 } else { 0 }
            }
            0xFE if frame.len() >= 6 => 8 + usize::from(frame[1]),
            _ => {
                at += 1;
                continue;
            }
        };
        if frame.len() < length {
            break;
        }
        let (system_id, component_id, message_id) = if frame[0] == 0xFD {
            (frame[5], frame[6], u32::from(frame[7]) | u32::from(frame[8]) << 8 | u32::from(frame[9]) << 16)
        } else {
            (frame[3], frame[4], u32::from(frame[5]))
        };
        let mut reader = mavlink::MavlinkReader::new(&frame[..length]);
        let message = reader.read_any_message::<MavMessage>().ok();
        records.push(TlogRecord { time_utc_us, message_id, system_id, component_id, message });
        at += 8 + length;
    }
    records
}
