//! Which stored frames are re-shoots: the exposure, not the order of the
//! reports, decides.
//!
//! A capture is queued for a re-shoot when its report has not arrived by
//! the end of its ring's grace period. The original report can still come
//! late (a camera that finishes its writes out of order, a re-requested
//! CAMERA_IMAGE_CAPTURED) — after the re-shoot was commanded, and even
//! while it is flown. Counting "stored after a re-shoot was commanded" as
//! re-shot would then call the original exposure a re-shoot. Instead the
//! vehicle time at which the re-shoot was commanded is kept, and a frame is
//! a re-shoot when its exposure (on the same clock, `time_boot_ms`) is not
//! earlier: the original was exposed before its ring ended, and the ring
//! ended before the re-shoot could be commanded.

use std::collections::{BTreeMap, BTreeSet};

/// The re-shoots commanded in a flight and the frames stored from them.
#[derive(Debug, Default, Clone)]
pub struct ReshootLog {
    /// Per capture, the vehicle time of its first re-shoot command, ms.
    commanded_at_ms: BTreeMap<usize, f64>,
    /// Captures stored from a re-shoot's exposure.
    reshot: BTreeSet<usize>,
}

impl ReshootLog {
    /// Notes that `capture_index` is to be re-shot, at vehicle time `now_ms`
    /// (the newest telemetry's); `None` when no telemetry has arrived, in
    /// which case no exposure can be told apart and none counts as re-shot.
    /// A second command for the same capture keeps the first time: any
    /// exposure after it is a re-shoot's.
    pub fn commanded(&mut self, capture_index: usize, now_ms: Option<f64>) {
        if let Some(now_ms) = now_ms {
            self.commanded_at_ms.entry(capture_index).or_insert(now_ms);
        }
    }

    /// Whether an exposure of `capture_index` at vehicle time
    /// `exposure_ms` came from a re-shoot.
    pub fn is_reshoot(&self, capture_index: usize, exposure_ms: f64) -> bool {
        self.commanded_at_ms.get(&capture_index).is_some_and(|&at_ms| exposure_ms >= at_ms)
    }

    /// Records that `capture_index` was stored from the exposure at
    /// `exposure_ms`; returns whether it counts as re-shot.
    pub fn stored(&mut self, capture_index: usize, exposure_ms: f64) -> bool {
        let reshoot = self.is_reshoot(capture_index, exposure_ms);
        if reshoot {
            self.reshot.insert(capture_index);
        }
        reshoot
    }

    /// The captures stored from re-shoots, ascending.
    pub fn reshot(&self) -> impl Iterator<Item = usize> + '_ {
        self.reshot.iter().copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exposure_after_the_reshoot_command_is_a_reshoot() {
        let mut log = ReshootLog::default();
        log.commanded(4, Some(60_000.0));
        assert!(log.stored(4, 71_500.0));
        assert_eq!(log.reshot().collect::<Vec<_>>(), [4]);
    }

    #[test]
    fn the_original_exposure_reported_after_the_reshoot_command_is_not_a_reshoot() {
        let mut log = ReshootLog::default();
        log.commanded(4, Some(60_000.0));
        // Exposed in the ring at 48 s, reported once the re-shoot was under way.
        assert!(!log.stored(4, 48_000.0));
        assert_eq!(log.reshot().count(), 0);
    }

    #[test]
    fn a_capture_never_commanded_is_not_a_reshoot() {
        let mut log = ReshootLog::default();
        log.commanded(4, Some(60_000.0));
        assert!(!log.stored(5, 90_000.0));
    }

    #[test]
    fn a_second_command_keeps_the_first_commands_time() {
        let mut log = ReshootLog::default();
        log.commanded(4, Some(60_000.0));
        log.commanded(4, Some(80_000.0));
        // The first attempt's shot, reported after the second attempt began.
        assert!(log.is_reshoot(4, 65_000.0));
    }

    #[test]
    fn without_telemetry_no_exposure_counts_as_a_reshoot() {
        let mut log = ReshootLog::default();
        log.commanded(4, None);
        assert!(!log.stored(4, 90_000.0));
    }
}
