//! Link statistics: what came in and went out, what did not decode, and
//! the loss estimated from each sender's sequence numbers.
//!
//! Every MAVLink sender numbers its frames 0..=255 in one sequence per
//! system/component. A jump forward by k + 1 means k frames were lost on the
//! way (or dropped by a full buffer); a step back or a repeat is reordering
//! or duplication and is not counted as loss.

use std::collections::HashMap;

use serde::Serialize;

use super::engine::Component;
use super::frame::DecodeErrors;

/// A snapshot of the link's counters since it was opened.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    /// Frames decoded and accepted (our dialect, CRC good, signature policy met).
    pub messages_in: u64,
    /// Frames sent.
    pub messages_out: u64,
    /// Bytes received, frames or not.
    pub bytes_in: u64,
    /// Bytes sent.
    pub bytes_out: u64,
    /// Frames whose CRC failed.
    pub crc_failures: u64,
    /// Frames with a good CRC whose payload did not decode.
    pub parse_failures: u64,
    /// Bytes that belonged to no frame.
    pub skipped_bytes: u64,
    /// Frames with ids outside our dialect (tolerated, not decoded).
    pub unknown_ids: u64,
    /// Frames refused by the signing policy (unsigned when signing is
    /// required, bad or replayed signatures).
    pub signature_rejections: u64,
    /// Frames estimated lost from sequence gaps.
    pub sequence_gaps: u64,
    /// Frames received out of order or twice.
    pub sequence_reorders: u64,
    /// Times the transport was reopened after it dropped.
    pub reconnects: u64,
}

impl LinkStats {
    /// Estimated fraction of the peers' frames lost on the way in.
    pub fn loss_fraction(&self) -> f64 {
        let expected = self.messages_in + self.unknown_ids + self.sequence_gaps;
        if expected == 0 { 0.0 } else { self.sequence_gaps as f64 / expected as f64 }
    }

    /// Adds a decoder's error counts since the last time they were taken.
    pub fn add_decode_errors(&mut self, now: DecodeErrors, before: DecodeErrors) {
        self.crc_failures += now.crc_failures - before.crc_failures;
        self.parse_failures += now.parse_failures - before.parse_failures;
        self.skipped_bytes += now.skipped_bytes - before.skipped_bytes;
    }
}

/// Tracks the last sequence number of every sender.
#[derive(Debug, Default)]
pub struct SequenceTracker {
    last: HashMap<Component, u8>,
}

/// What one frame's sequence number says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceStep {
    /// The first frame of this sender, or the next one.
    InOrder,
    /// `n` frames are missing before this one.
    Gap(u8),
    /// A step back or a repeat.
    Reordered,
}

impl SequenceTracker {
    /// Notes a frame from `from` numbered `sequence`.
    pub fn observe(&mut self, from: Component, sequence: u8) -> SequenceStep {
        let step = match self.last.get(&from) {
            None => SequenceStep::InOrder,
            Some(&last) => match sequence.wrapping_sub(last) {
                1 => SequenceStep::InOrder,
                // More than half the ring ahead is read as behind.
                d @ 2..=128 => SequenceStep::Gap(d - 1),
                _ => SequenceStep::Reordered,
            },
        };
        if step != SequenceStep::Reordered {
            self.last.insert(from, sequence);
        }
        step
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: Component = Component::new(1, 1);
    const B: Component = Component::new(1, 100);

    #[test]
    fn gaps_are_counted_per_sender_across_the_wrap() {
        let mut t = SequenceTracker::default();
        assert_eq!(t.observe(A, 254), SequenceStep::InOrder);
        assert_eq!(t.observe(B, 7), SequenceStep::InOrder);
        assert_eq!(t.observe(A, 255), SequenceStep::InOrder);
        assert_eq!(t.observe(A, 2), SequenceStep::Gap(2));
        assert_eq!(t.observe(B, 8), SequenceStep::InOrder);
    }

    #[test]
    fn a_repeat_or_a_late_frame_is_a_reorder_not_a_loss() {
        let mut t = SequenceTracker::default();
        t.observe(A, 10);
        t.observe(A, 12);
        assert_eq!(t.observe(A, 11), SequenceStep::Reordered);
        assert_eq!(t.observe(A, 12), SequenceStep::Reordered);
        assert_eq!(t.observe(A, 13), SequenceStep::InOrder);
    }

    #[test]
    fn loss_fraction_is_gaps_over_frames_sent() {
        let stats = LinkStats { messages_in: 80, sequence_gaps: 20, ..LinkStats::default() };
        assert!((stats.loss_fraction() - 0.2).abs() < 1e-12);
        assert_eq!(LinkStats::default().loss_fraction(), 0.0);
    }
}
