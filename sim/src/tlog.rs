//! `.tlog` recording, as MAVProxy and QGroundControl write it: for every
//! packet, an 8-byte big-endian Unix time in microseconds, then the raw
//! MAVLink frame. Both directions go into one file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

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
