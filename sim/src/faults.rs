//! Seeded, deterministic link faults, configured per direction: loss,
//! duplication, reordering, delay with jitter, corrupted bytes and
//! blackouts. Applied to whole UDP datagrams, as a radio link would mangle
//! them; the same seed gives the same faults on every run.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Faults of one direction of the link.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkFaults {
    /// Probability that a datagram is dropped.
    pub loss: f64,
    /// Probability that a datagram is sent twice.
    pub duplicate: f64,
    /// Probability that a datagram is held back behind the next one.
    pub reorder: f64,
    /// Fixed delay, milliseconds of simulated time.
    pub delay_ms: f64,
    /// Uniform extra delay up to this, milliseconds.
    pub jitter_ms: f64,
    /// Probability that one byte of a datagram is flipped.
    pub corrupt: f64,
    /// Periods with no traffic at all: `[start_s, end_s]` in simulated seconds since boot.
    pub blackouts_s: Vec<[f64; 2]>,
}

impl LinkFaults {
    /// True when the link is perfect.
    pub fn is_clean(&self) -> bool {
        *self == LinkFaults::default()
    }
}

/// The fault injector of one direction.
#[derive(Debug)]
pub struct FaultInjector {
    faults: LinkFaults,
    rng: ChaCha8Rng,
    held: Option<Vec<u8>>,
}

/// A datagram to deliver after `delay_s` of simulated time.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    /// Simulated seconds to wait.
    pub delay_s: f64,
    /// The bytes.
    pub bytes: Vec<u8>,
}

impl FaultInjector {
    /// An injector with its own seed.
    pub fn new(faults: LinkFaults, seed: u64) -> Self {
        FaultInjector { faults, rng: ChaCha8Rng::seed_from_u64(seed), held: None }
    }

    /// What becomes of `datagram` sent at simulated time `now_s`.
    pub fn apply(&mut self, now_s: f64, datagram: Vec<u8>) -> Vec<Delivery> {
        let f = &self.faults;
        if f.blackouts_s.iter().any(|[start, end]| (*start..*end).contains(&now_s)) {
            return Vec::new();
        }
        if f.loss > 0.0 && self.rng.random_bool(f.loss.min(1.0)) {
            return Vec::new();
        }
        let mut bytes = datagram;
        if f.corrupt > 0.0 && !bytes.is_empty() && self.rng.random_bool(f.corrupt.min(1.0)) {
            let at = self.rng.random_range(0..bytes.len());
            bytes[at] ^= 1 << self.rng.random_range(0..8);
        }
        let mut out = Vec::new();
        if f.reorder > 0.0 && self.held.is_none() && self.rng.random_bool(f.reorder.min(1.0)) {
            self.held = Some(bytes);
            return out;
        }
        let delay_s =
            (f.delay_ms + if f.jitter_ms > 0.0 { self.rng.random_range(0.0..f.jitter_ms) } else { 0.0 }) / 1e3;
        let copies = if f.duplicate > 0.0 && self.rng.random_bool(f.duplicate.min(1.0)) { 2 } else { 1 };
        for _ in 0..copies {
            out.push(Delivery { delay_s, bytes: bytes.clone() });
        }
        if let Some(held) = self.held.take() {
            out.push(Delivery { delay_s, bytes: held });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clean_link_delivers_everything_once_in_order() {
        let mut injector = FaultInjector::new(LinkFaults::default(), 1);
        for i in 0..100u8 {
            assert_eq!(injector.apply(0.0, vec![i]), vec![Delivery { delay_s: 0.0, bytes: vec![i] }]);
        }
    }

    #[test]
    fn loss_is_seeded_and_close_to_its_probability() {
        let faults = LinkFaults { loss: 0.2, ..LinkFaults::default() };
        let count = |seed| {
            let mut injector = FaultInjector::new(faults.clone(), seed);
            (0..10_000).filter(|_| !injector.apply(0.0, vec![0]).is_empty()).count()
        };
        assert_eq!(count(7), count(7));
        assert!((count(7) as f64 / 10_000.0 - 0.8).abs() < 0.02);
    }

    #[test]
    fn blackouts_drop_everything_inside_the_window_only() {
        let faults = LinkFaults { blackouts_s: vec![[10.0, 20.0]], ..LinkFaults::default() };
        let mut injector = FaultInjector::new(faults, 1);
        assert!(injector.apply(15.0, vec![1]).is_empty());
        assert_eq!(injector.apply(20.0, vec![1]).len(), 1);
    }

    #[test]
    fn reordering_swaps_a_datagram_with_its_successor() {
        let faults = LinkFaults { reorder: 1.0, ..LinkFaults::default() };
        let mut injector = FaultInjector::new(faults, 1);
        assert!(injector.apply(0.0, vec![1]).is_empty());
        let out = injector.apply(0.0, vec![2]);
        assert_eq!(out.iter().map(|d| d.bytes[0]).collect::<Vec<_>>(), vec![2, 1]);
    }
}
