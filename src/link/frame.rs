//! MAVLink framing on raw bytes (<https://mavlink.io/en/guide/serialization.html>):
//! locating v1 (0xFE) and v2 (0xFD) frames, checking their CRC, and
//! decoding payloads with the `mavlink` crate's ardupilotmega dialect.
//!
//! The live link and the `.tlog` reader both frame bytes themselves instead
//! of leaving it to the crate's transports, because they must see what the
//! transports hide: bytes that are not frames, CRC failures, ids outside our
//! dialect (PX4's development messages), sequence numbers and signatures.
//!
//! [`FrameDecoder`] turns a byte stream (TCP, serial) or a run of datagrams
//! (UDP) into frames, never panicking and losing only corrupt stretches.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavlinkVersion, Message};

/// Start byte of a MAVLink 1 frame.
pub const V1_MAGIC: u8 = 0xFE;
/// Start byte of a MAVLink 2 frame.
pub const V2_MAGIC: u8 = 0xFD;
/// Signature appended to a v2 frame whose incompat flag 0x01 is set.
pub const V2_SIGNATURE_LEN: usize = 13;
/// The v2 incompat flag of a signed frame.
pub const V2_INCOMPAT_SIGNED: u8 = 0x01;
/// Longest possible frame: v2 header 10 + payload 255 + CRC 2 + signature 13.
pub const MAX_FRAME_LEN: usize = 10 + 255 + 2 + V2_SIGNATURE_LEN;

/// A frame located at the start of some bytes, before its CRC is checked.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    /// v1 or v2 framing.
    pub version: MavlinkVersion,
    /// Sender's sequence number.
    pub sequence: u8,
    /// Sender's system id.
    pub system_id: u8,
    /// Sender's component id.
    pub component_id: u8,
    /// Message id.
    pub msg_id: u32,
    /// Whether a v2 signature follows the CRC.
    pub signed: bool,
    /// The whole frame, signature included.
    pub bytes: &'a [u8],
    /// From the length byte to the end of the payload: what the CRC covers.
    crc_span: &'a [u8],
    /// The payload (v2 payloads may be truncated of trailing zeros).
    pub payload: &'a [u8],
    crc: u16,
}

/// Why no frame starts at some offset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoFrame {
    /// The bytes there do not start a frame.
    NotAFrame,
    /// A frame start whose frame runs past the end of the bytes.
    Truncated,
}

/// Locates the frame starting at `bytes[0]`, checking its shape only.
pub fn locate(bytes: &[u8]) -> Result<FrameView<'_>, NoFrame> {
    let magic = *bytes.first().ok_or(NoFrame::Truncated)?;
    let (version, header_len) = match magic {
        V1_MAGIC => (MavlinkVersion::V1, 6),
        V2_MAGIC => (MavlinkVersion::V2, 10),
        _ => return Err(NoFrame::NotAFrame),
    };
    let header = bytes.get(..header_len).ok_or(NoFrame::Truncated)?;
    let payload_len = usize::from(header[1]);
    let (sequence, system_id, component_id, msg_id, signed) = match version {
        MavlinkVersion::V1 => (header[2], header[3], header[4], u32::from(header[5]), false),
        MavlinkVersion::V2 => {
            // Unknown incompat flags mean a frame we cannot interpret.
            if header[2] & !V2_INCOMPAT_SIGNED != 0 {
                return Err(NoFrame::NotAFrame);
            }
            (
                header[4],
                header[5],
                header[6],
                u32::from_le_bytes([header[7], header[8], header[9], 0]),
                header[2] & V2_INCOMPAT_SIGNED != 0,
            )
        }
    };
    let payload_end = header_len + payload_len;
    let frame_len = payload_end + 2 + if signed { V2_SIGNATURE_LEN } else { 0 };
    let frame = bytes.get(..frame_len).ok_or(NoFrame::Truncated)?;
    Ok(FrameView {
        version,
        sequence,
        system_id,
        component_id,
        msg_id,
        signed,
        bytes: frame,
        crc_span: &frame[1..payload_end],
        payload: &frame[header_len..payload_end],
        crc: u16::from_le_bytes([frame[payload_end], frame[payload_end + 1]]),
    })
}

/// Whether `msg_id` is a message of our dialect.
pub fn known_id(msg_id: u32) -> bool {
    MavMessage::default_message_from_id(msg_id).is_some()
}

impl FrameView<'_> {
    /// Whether the CRC holds; `None` for an id outside our dialect, whose
    /// CRC_EXTRA (and so CRC) is unknown.
    pub fn crc_ok(&self) -> Option<bool> {
        known_id(self.msg_id)
            .then(|| mavlink::calculate_crc(self.crc_span, MavMessage::extra_crc(self.msg_id)) == self.crc)
    }

    /// Decodes the payload (the CRC must have been checked).
    pub fn decode(&self) -> Option<MavMessage> {
        MavMessage::parse(self.version, self.msg_id, self.payload).ok()
    }
}

/// What the decoder makes of the bytes it is given.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// A frame of our dialect with a valid CRC.
    Message {
        /// Framing version.
        version: MavlinkVersion,
        /// Sender's sequence number.
        sequence: u8,
        /// Sender's system id.
        system_id: u8,
        /// Sender's component id.
        component_id: u8,
        /// The decoded message (boxed: messages are up to 300 bytes, and
        /// frames move through queues by value).
        message: Box<MavMessage>,
        /// The frame as received (for signature checks and recording).
        raw: Vec<u8>,
    },
    /// A frame whose id is outside our dialect, accepted because the next
    /// frame (or the end of the datagram) follows right after it.
    Unknown {
        /// Sender's system id.
        system_id: u8,
        /// Sender's component id.
        component_id: u8,
        /// Sender's sequence number.
        sequence: u8,
        /// The message id.
        msg_id: u32,
        /// The frame as received.
        raw: Vec<u8>,
    },
}

/// Counts of what did not decode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeErrors {
    /// Frames that failed their CRC.
    pub crc_failures: u64,
    /// Frames with a valid CRC whose payload the dialect rejected.
    pub parse_failures: u64,
    /// Bytes skipped because they belong to no frame.
    pub skipped_bytes: u64,
}

/// Incremental decoder for a byte stream or a run of datagrams.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buffer: Vec<u8>,
    errors: DecodeErrors,
}

impl FrameDecoder {
    /// A decoder with an empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// What did not decode so far.
    pub fn errors(&self) -> DecodeErrors {
        self.errors
    }

    /// Appends stream bytes and returns the complete frames they finish.
    /// A frame cut by the end of `bytes` waits for the next call.
    pub fn push_stream(&mut self, bytes: &[u8]) -> Vec<Decoded> {
        self.buffer.extend_from_slice(bytes);
        self.drain(false)
    }

    /// Decodes one datagram: frames never span datagrams, so whatever is
    /// left at its end is dropped (and counted).
    pub fn push_datagram(&mut self, datagram: &[u8]) -> Vec<Decoded> {
        self.buffer.clear();
        self.buffer.extend_from_slice(datagram);
        let out = self.drain(true);
        self.errors.skipped_bytes += self.buffer.len() as u64;
        self.buffer.clear();
        out
    }

    fn drain(&mut self, end_is_boundary: bool) -> Vec<Decoded> {
        let mut out = Vec::new();
        let mut at = 0;
        while at < self.buffer.len() {
            let rest = &self.buffer[at..];
            let frame = match locate(rest) {
                Ok(frame) => frame,
                Err(NoFrame::NotAFrame) => {
                    self.errors.skipped_bytes += 1;
                    at += 1;
                    continue;
                }
                Err(NoFrame::Truncated) => {
                    if end_is_boundary || rest.len() >= MAX_FRAME_LEN {
                        self.errors.skipped_bytes += 1;
                        at += 1;
                        continue;
                    }
                    break;
                }
            };
            let len = frame.bytes.len();
            match frame.crc_ok() {
                Some(true) => {
                    match frame.decode() {
                        Some(message) => out.push(Decoded::Message {
                            version: frame.version,
                            sequence: frame.sequence,
                            system_id: frame.system_id,
                            component_id: frame.component_id,
                            message: Box::new(message),
                            raw: frame.bytes.to_vec(),
                        }),
                        None => self.errors.parse_failures += 1,
                    }
                    at += len;
                }
                Some(false) => {
                    self.errors.crc_failures += 1;
                    self.errors.skipped_bytes += 1;
                    at += 1;
                }
                None => {
                    // Unknown id: trust it only if it chains to a frame start
                    // or ends exactly at a datagram boundary.
                    let next = rest.get(len).copied();
                    let chains = match next {
                        Some(b) => b == V1_MAGIC || b == V2_MAGIC,
                        None => end_is_boundary,
                    };
                    if next.is_none() && !end_is_boundary {
                        // Wait for the byte after it before judging.
                        break;
                    }
                    if chains {
                        out.push(Decoded::Unknown {
                            system_id: frame.system_id,
                            component_id: frame.component_id,
                            sequence: frame.sequence,
                            msg_id: frame.msg_id,
                            raw: frame.bytes.to_vec(),
                        });
                        at += len;
                    } else {
                        self.errors.skipped_bytes += 1;
                        at += 1;
                    }
                }
            }
        }
        self.buffer.drain(..at);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavHeader;
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType};

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn frame(version: MavlinkVersion, sequence: u8) -> Vec<u8> {
        let mut bytes = Vec::new();
        let header = MavHeader { system_id: 1, component_id: 1, sequence };
        mavlink::write_versioned_msg(&mut bytes, version, header, &heartbeat()).unwrap();
        bytes
    }

    /// A frame of id 60000, outside our dialect (as PX4's development
    /// messages are outside it).
    fn unknown_frame() -> Vec<u8> {
        assert!(!known_id(60_000));
        let mut bytes = vec![V2_MAGIC, 4, 0, 0, 7, 1, 1, 0x60, 0xEA, 0x00, 1, 2, 3, 4];
        bytes.extend_from_slice(&[0xAA, 0xBB]);
        bytes
    }

    #[test]
    fn a_stream_split_at_every_byte_yields_every_frame_once() {
        let mut bytes = frame(MavlinkVersion::V2, 0);
        bytes.extend(frame(MavlinkVersion::V1, 1));
        bytes.extend(frame(MavlinkVersion::V2, 2));
        let mut decoder = FrameDecoder::new();
        let mut frames = Vec::new();
        for b in &bytes {
            frames.extend(decoder.push_stream(std::slice::from_ref(b)));
        }
        let sequences: Vec<u8> = frames
            .iter()
            .map(|f| match f {
                Decoded::Message { sequence, .. } => *sequence,
                Decoded::Unknown { .. } => 255,
            })
            .collect();
        assert_eq!(sequences, vec![0, 1, 2]);
        assert_eq!(decoder.errors(), DecodeErrors::default());
    }

    #[test]
    fn garbage_between_frames_is_skipped_and_counted() {
        let mut bytes = frame(MavlinkVersion::V2, 0);
        bytes.extend([0x00, 0x13, 0x37]);
        bytes.extend(frame(MavlinkVersion::V2, 1));
        let mut decoder = FrameDecoder::new();
        assert_eq!(decoder.push_stream(&bytes).len(), 2);
        assert_eq!(decoder.errors().skipped_bytes, 3);
    }

    #[test]
    fn a_flipped_byte_fails_the_crc_and_the_next_frame_survives() {
        let mut first = frame(MavlinkVersion::V2, 0);
        first[12] ^= 0xFF;
        first.extend(frame(MavlinkVersion::V2, 1));
        let mut decoder = FrameDecoder::new();
        let frames = decoder.push_stream(&first);
        assert_eq!(frames.len(), 1);
        assert_eq!(decoder.errors().crc_failures, 1);
    }

    #[test]
    fn an_unknown_id_followed_by_a_frame_is_accepted_as_unknown() {
        let mut bytes = unknown_frame();
        bytes.extend(frame(MavlinkVersion::V2, 1));
        let mut decoder = FrameDecoder::new();
        let frames = decoder.push_stream(&bytes);
        assert!(matches!(frames[0], Decoded::Unknown { msg_id: 60_000, .. }));
        assert!(matches!(frames[1], Decoded::Message { sequence: 1, .. }));
    }

    #[test]
    fn an_unknown_id_filling_a_datagram_is_accepted() {
        let mut decoder = FrameDecoder::new();
        let frames = decoder.push_datagram(&unknown_frame());
        assert!(matches!(frames[..], [Decoded::Unknown { msg_id: 60_000, .. }]));
    }

    #[test]
    fn a_truncated_datagram_is_dropped_and_counted() {
        let bytes = frame(MavlinkVersion::V2, 0);
        let mut decoder = FrameDecoder::new();
        assert!(decoder.push_datagram(&bytes[..bytes.len() - 3]).is_empty());
        assert_eq!(decoder.errors().skipped_bytes as usize, bytes.len() - 3);
        assert_eq!(decoder.push_datagram(&bytes).len(), 1);
    }

    #[test]
    fn seeded_random_bytes_never_panic() {
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let mut decoder = FrameDecoder::new();
        for round in 0..2000 {
            let mut bytes: Vec<u8> = (0..(round % 300))
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    // Bias towards start bytes so frame paths are exercised.
                    match state % 16 {
                        0 => V2_MAGIC,
                        1 => V1_MAGIC,
                        _ => (state >> 8) as u8,
                    }
                })
                .collect();
            if round % 7 == 0 {
                bytes.extend(frame(MavlinkVersion::V2, 9));
            }
            let _ = decoder.push_stream(&bytes);
            let _ = decoder.push_datagram(&bytes);
        }
        assert!(decoder.errors().skipped_bytes > 0);
    }
}
