//! Reading `.tlog` recordings: for each packet, an 8-byte big-endian Unix
//! time in microseconds, then one raw MAVLink v1 (0xFE) or v2 (0xFD) frame
//! (<https://mavlink.io/en/guide/serialization.html>).
//!
//! The reader owns framing, CRC checking and resynchronisation; decoding of
//! payloads is the `mavlink` crate's (ardupilotmega dialect, which includes
//! common). It never panics: whatever the bytes, it yields the records it
//! can trust and counts the rest.
//!
//! * A record is accepted when its frame start byte sits after 8 timestamp
//!   bytes, the timestamp is plausible (within a day of the previous
//!   accepted record, or within years 2000–2100 for the first one), the
//!   whole frame fits in the file, and the CRC holds.
//! * A frame whose id is not in our dialect (PX4's development messages
//!   such as EVENT 410 or CURRENT_EVENT_SEQUENCE 411) cannot have its CRC
//!   checked, because its CRC_EXTRA is unknown; it is accepted, and counted
//!   as unknown, only if the next record starts right after it (or the file
//!   ends there), so that garbage is not mistaken for an unknown message.
//! * Anything else is skipped one byte at a time until the next plausible
//!   record: a corrupt stretch loses only itself.

use std::path::{Path, PathBuf};

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavlinkVersion, Message};

/// Errors of reading a recording file. Malformed content is not an error:
/// it is counted in [`TlogStats`].
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// The file could not be read.
    #[error("cannot read recording {path}: {source}")]
    Read {
        /// The file at fault.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
}

/// One accepted record of a recording.
#[derive(Debug, Clone)]
pub struct Record {
    /// Byte offset of the record (its timestamp) in the file.
    pub offset: usize,
    /// Recorder's Unix time, microseconds.
    pub time_unix_us: u64,
    /// MAVLink v1 or v2 framing.
    pub version: MavlinkVersion,
    /// Sender's system id.
    pub system_id: u8,
    /// Sender's component id.
    pub component_id: u8,
    /// Message id as on the wire.
    pub msg_id: u32,
    /// The decoded message; `None` for an id outside our dialect or a payload
    /// the dialect could not decode.
    pub message: Option<MavMessage>,
}

impl Record {
    /// The message's name, or `UNKNOWN_<id>` when it is not decoded.
    pub fn message_name(&self) -> String {
        match &self.message {
            Some(message) => message.message_name().to_string(),
            None => format!("UNKNOWN_{}", self.msg_id),
        }
    }
}

/// What the reader found in a recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TlogStats {
    /// Records accepted (decoded, unknown or undecodable).
    pub records: u64,
    /// Records whose message was decoded.
    pub decoded: u64,
    /// Records whose id is not in our dialect (accepted, not decoded).
    pub unknown_ids: u64,
    /// Plausible frames that failed their CRC (skipped).
    pub crc_failures: u64,
    /// Frames with a valid CRC whose payload the dialect rejected (accepted).
    pub parse_failures: u64,
    /// Stretches of bytes skipped between accepted records.
    pub corrupt_stretches: u64,
    /// Bytes not belonging to any accepted record.
    pub skipped_bytes: u64,
    /// Whether the file ends in a record cut short.
    pub truncated_tail: bool,
}

const TIMESTAMP_LEN: usize = 8;
const V1_MAGIC: u8 = 0xFE;
const V2_MAGIC: u8 = 0xFD;
/// Signature appended to a v2 frame when incompat flag 0x01 is set.
const V2_SIGNATURE_LEN: usize = 13;
const V2_INCOMPAT_SIGNED: u8 = 0x01;
/// Neighbouring records further apart than this are not one recording.
const MAX_GAP_US: u64 = 24 * 3600 * 1_000_000;
/// 2000-01-01 and 2100-01-01 in Unix µs: bounds for a first timestamp.
const EARLIEST_US: u64 = 946_684_800_000_000;
const LATEST_US: u64 = 4_102_444_800_000_000;

/// A frame located at some offset, before its CRC is checked.
struct Frame<'a> {
    time_unix_us: u64,
    version: MavlinkVersion,
    /// From the length byte up to the end of the payload: what the CRC covers.
    crc_span: &'a [u8],
    payload: &'a [u8],
    crc: u16,
    system_id: u8,
    component_id: u8,
    msg_id: u32,
    /// Timestamp + frame (+ signature).
    record_len: usize,
}

/// Why no record can start at some offset.
enum NoFrame {
    /// The bytes there do not look like a record start.
    Implausible,
    /// A plausible start whose frame runs past the end of the file.
    Truncated,
}

/// Reads records from the bytes of a `.tlog`, in file order.
///
/// ```
/// use twinspect::link::tlog::TlogReader;
/// let mut reader = TlogReader::new(&[]);
/// assert!(reader.next().is_none());
/// assert_eq!(reader.stats().records, 0);
/// ```
pub struct TlogReader<'a> {
    bytes: &'a [u8],
    pos: usize,
    last_time_us: Option<u64>,
    stats: TlogStats,
    /// Whether the bytes just before `pos` were skipped (for counting stretches).
    in_stretch: bool,
}

impl<'a> TlogReader<'a> {
    /// A reader over the whole recording in `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0, last_time_us: None, stats: TlogStats::default(), in_stretch: false }
    }

    /// What has been found so far (complete once the iterator is exhausted).
    pub fn stats(&self) -> TlogStats {
        self.stats
    }

    fn plausible_time(&self, time_unix_us: u64) -> bool {
        match self.last_time_us {
            Some(last) => time_unix_us.abs_diff(last) <= MAX_GAP_US,
            None => (EARLIEST_US..LATEST_US).contains(&time_unix_us),
        }
    }

    /// Locates a frame at `at`, checking only its shape and timestamp.
    fn frame_at(&self, at: usize) -> Result<Frame<'a>, NoFrame> {
        let bytes = self.bytes;
        let header = bytes.get(at..at + TIMESTAMP_LEN + 1).ok_or(NoFrame::Implausible)?;
        let magic = header[TIMESTAMP_LEN];
        if magic != V1_MAGIC && magic != V2_MAGIC {
            return Err(NoFrame::Implausible);
        }
        let mut stamp = [0u8; TIMESTAMP_LEN];
        stamp.copy_from_slice(&header[..TIMESTAMP_LEN]);
        let time_unix_us = u64::from_be_bytes(stamp);
        if !self.plausible_time(time_unix_us) {
            return Err(NoFrame::Implausible);
        }
        let frame_start = at + TIMESTAMP_LEN;
        let payload_len = usize::from(*bytes.get(frame_start + 1).ok_or(NoFrame::Truncated)?);
        // Header lengths include the magic byte; the CRC follows the payload.
        let (version, header_len) = if magic == V1_MAGIC { (MavlinkVersion::V1, 6) } else { (MavlinkVersion::V2, 10) };
        let header_bytes = bytes.get(frame_start..frame_start + header_len).ok_or(NoFrame::Truncated)?;
        let (system_id, component_id, msg_id, signed) = match version {
            MavlinkVersion::V1 => (header_bytes[3], header_bytes[4], u32::from(header_bytes[5]), false),
            MavlinkVersion::V2 => (
                header_bytes[5],
                header_bytes[6],
                u32::from_le_bytes([header_bytes[7], header_bytes[8], header_bytes[9], 0]),
                header_bytes[2] & V2_INCOMPAT_SIGNED != 0,
            ),
        };
        let payload_end = frame_start + header_len + payload_len;
        let frame_end = payload_end + 2 + if signed { V2_SIGNATURE_LEN } else { 0 };
        if frame_end > bytes.len() {
            return Err(NoFrame::Truncated);
        }
        let crc = u16::from_le_bytes([bytes[payload_end], bytes[payload_end + 1]]);
        Ok(Frame {
            time_unix_us,
            version,
            crc_span: &bytes[frame_start + 1..payload_end],
            payload: &bytes[frame_start + header_len..payload_end],
            crc,
            system_id,
            component_id,
            msg_id,
            record_len: frame_end - at,
        })
    }

    /// Whether a record can start at `at` (or the file ends exactly there).
    fn chains_at(&self, at: usize) -> bool {
        at == self.bytes.len() || self.frame_at(at).is_ok()
    }

    fn skip_byte(&mut self) {
        if !self.in_stretch {
            self.stats.corrupt_stretches += 1;
            self.in_stretch = true;
        }
        self.stats.skipped_bytes += 1;
        self.pos += 1;
    }

    fn accept(&mut self, frame: &Frame<'a>, message: Option<MavMessage>) -> Record {
        let record = Record {
            offset: self.pos,
            time_unix_us: frame.time_unix_us,
            version: frame.version,
            system_id: frame.system_id,
            component_id: frame.component_id,
            msg_id: frame.msg_id,
            message,
        };
        self.stats.records += 1;
        self.last_time_us = Some(frame.time_unix_us);
        self.pos += frame.record_len;
        self.in_stretch = false;
        record
    }
}

/// Whether `msg_id` is a message of our dialect.
fn known_id(msg_id: u32) -> bool {
    MavMessage::default_message_from_id(msg_id).is_some()
}

impl Iterator for TlogReader<'_> {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        while self.pos < self.bytes.len() {
            let frame = match self.frame_at(self.pos) {
                Ok(frame) => frame,
                Err(NoFrame::Implausible) => {
                    self.skip_byte();
                    continue;
                }
                Err(NoFrame::Truncated) => {
                    // A plausible start running past the end: either the last
                    // record was cut short, or this is garbage and a real
                    // record follows. Keep scanning; note it if nothing does.
                    self.stats.truncated_tail = true;
                    self.skip_byte();
                    continue;
                }
            };
            if !known_id(frame.msg_id) {
                if self.chains_at(self.pos + frame.record_len) {
                    self.stats.unknown_ids += 1;
                    self.stats.truncated_tail = false;
                    return Some(self.accept(&frame, None));
                }
                self.skip_byte();
                continue;
            }
            if mavlink::calculate_crc(frame.crc_span, MavMessage::extra_crc(frame.msg_id)) != frame.crc {
                self.stats.crc_failures += 1;
                self.skip_byte();
                continue;
            }
            self.stats.truncated_tail = false;
            let message = match MavMessage::parse(frame.version, frame.msg_id, frame.payload) {
                Ok(message) => {
                    self.stats.decoded += 1;
                    Some(message)
                }
                Err(_) => {
                    self.stats.parse_failures += 1;
                    None
                }
            };
            return Some(self.accept(&frame, message));
        }
        None
    }
}

/// A whole recording read into memory.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The accepted records, in file order.
    pub records: Vec<Record>,
    /// What the reader found.
    pub stats: TlogStats,
}

/// Reads every record of `bytes`.
pub fn parse(bytes: &[u8]) -> Recording {
    let mut reader = TlogReader::new(bytes);
    let records: Vec<Record> = reader.by_ref().collect();
    Recording { records, stats: reader.stats() }
}

/// Reads the `.tlog` at `path`.
pub fn read(path: &Path) -> Result<Recording, TlogError> {
    let bytes = std::fs::read(path).map_err(|source| TlogError::Read { path: path.to_path_buf(), source })?;
    Ok(parse(&bytes))
}

#[cfg(test)]
mod tests {
    use mavlink::MavHeader;
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MISSION_CURRENT_DATA};

    use super::*;

    const T0_US: u64 = 1_753_000_000_000_000;

    fn record(time_unix_us: u64, version: MavlinkVersion, message: &MavMessage) -> Vec<u8> {
        let mut bytes = time_unix_us.to_be_bytes().to_vec();
        let header = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        mavlink::write_versioned_msg(&mut bytes, version, header, message).unwrap();
        bytes
    }

    fn recording(n: usize) -> (Vec<u8>, Vec<usize>) {
        let (mut bytes, mut starts) = (Vec::new(), Vec::new());
        for i in 0..n {
            starts.push(bytes.len());
            let message = if i % 2 == 0 {
                MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
            } else {
                MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq: i as u16, ..Default::default() })
            };
            let version = if i % 3 == 0 { MavlinkVersion::V1 } else { MavlinkVersion::V2 };
            bytes.extend(record(T0_US + i as u64 * 10_000, version, &message));
        }
        (bytes, starts)
    }

    #[test]
    fn clean_records_of_both_versions_are_all_decoded() {
        let (bytes, _) = recording(20);
        let recording = parse(&bytes);
        assert_eq!(recording.records.len(), 20);
        assert_eq!(recording.stats.decoded, 20);
        assert_eq!(recording.stats.skipped_bytes, 0);
        assert_eq!(recording.records[1].message_name(), "MISSION_CURRENT");
        assert_eq!(recording.records[3].time_unix_us, T0_US + 30_000);
    }

    #[test]
    fn a_corrupt_stretch_in_the_middle_loses_only_itself() {
        let (mut bytes, starts) = recording(20);
        // Overwrite records 8 and 9 with junk that includes frame start bytes.
        for (k, byte) in bytes[starts[8]..starts[10]].iter_mut().enumerate() {
            *byte = [0xFD, 0x00, 0x17, 0xFE, 0x42][k % 5];
        }
        let recording = parse(&bytes);
        assert_eq!(recording.records.len(), 18);
        assert_eq!(recording.stats.corrupt_stretches, 1);
        assert_eq!(recording.stats.skipped_bytes, (starts[10] - starts[8]) as u64);
        assert_eq!(recording.records[8].offset, starts[10]);
    }

    #[test]
    fn a_flipped_payload_byte_fails_the_crc_and_only_that_record_is_lost() {
        let (mut bytes, starts) = recording(5);
        // The last byte of record 2 is its CRC.
        bytes[starts[3] - 1] ^= 0x55;
        let recording = parse(&bytes);
        assert_eq!(recording.records.len(), 4);
        assert!(recording.stats.crc_failures >= 1);
    }

    #[test]
    fn a_truncated_final_record_is_counted_and_the_rest_kept() {
        let (bytes, starts) = recording(6);
        let cut = &bytes[..bytes.len() - 3];
        let recording = parse(cut);
        assert_eq!(recording.records.len(), 5);
        assert!(recording.stats.truncated_tail);
        assert_eq!(recording.stats.skipped_bytes, (cut.len() - starts[5]) as u64);
    }

    #[test]
    fn an_empty_file_has_no_records() {
        let recording = parse(&[]);
        assert!(recording.records.is_empty());
        assert_eq!(recording.stats, TlogStats::default());
    }

    #[test]
    fn an_id_outside_the_dialect_is_counted_as_unknown_and_tolerated() {
        let (mut bytes, _) = recording(2);
        // A v2 frame with an id no dialect we know has (43981): its CRC cannot be checked.
        let mut frame = (T0_US + 30_000).to_be_bytes().to_vec();
        frame.extend([0xFD, 3, 0, 0, 7, 1, 1, 0xCD, 0xAB, 0x00, 1, 2, 3, 0xAA, 0xBB]);
        bytes.extend(&frame);
        bytes.extend(record(T0_US + 40_000, MavlinkVersion::V2, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())));
        let recording = parse(&bytes);
        assert_eq!(recording.records.len(), 4);
        assert_eq!(recording.stats.unknown_ids, 1);
        assert_eq!(recording.records[2].msg_id, 43_981);
        assert_eq!(recording.records[2].message_name(), "UNKNOWN_43981");
    }

    #[test]
    fn a_timestamp_more_than_a_day_from_its_neighbour_is_not_a_record_start() {
        let (mut bytes, _) = recording(2);
        bytes.extend(record(
            T0_US + 3 * MAX_GAP_US,
            MavlinkVersion::V2,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        ));
        let recording = parse(&bytes);
        assert_eq!(recording.records.len(), 2);
        assert!(recording.stats.skipped_bytes > 0);
    }

    #[test]
    fn seeded_random_bytes_never_panic() {
        // xorshift64*: deterministic, no dependency.
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            state.wrapping_mul(0x2545_F491_4F6C_DD1D)
        };
        let (clean, _) = recording(10);
        for case in 0..1000 {
            let len = (next() % 600) as usize;
            let mut bytes: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            if case % 2 == 0 {
                // Half the cases: a real recording with random bytes spliced in,
                // so the parser reaches deep states, not just the magic check.
                let mut spliced = clean.clone();
                let at = (next() as usize) % spliced.len();
                spliced.splice(at..at, bytes.iter().copied());
                bytes = spliced;
            }
            let recording = parse(&bytes);
            let stats = recording.stats;
            assert_eq!(stats.records as usize, recording.records.len());
            assert!(stats.skipped_bytes as usize <= bytes.len());
        }
    }
}
