//! Time synchronisation with the vehicle: TIMESYNC round trips to map the
//! vehicle's boot clock (`time_boot_ms`, and TIMESYNC's nanoseconds) onto
//! our clock, and SYSTEM_TIME to map it onto UTC.
//!
//! Pure (time is a parameter): the driver polls [`TimeSync`] and feeds it
//! every received message; it asks for a round trip every
//! `request_interval` and answers the vehicle's own requests (PX4 sends
//! TIMESYNC with `tc1 = 0` at 10 Hz and expects an answer).
//!
//! One round trip (MAVLink TIMESYNC protocol): we send `tc1 = 0, ts1 = t0`
//! (our nanoseconds since `local_epoch`); the vehicle answers `tc1 =` its
//! boot nanoseconds when it handled the request, `ts1 = t0` echoed; the
//! answer arrives at our `t1`. The vehicle read its clock somewhere in
//! `[t0, t1]` of ours, so with `rtt = t1 - t0`
//!
//! ```text
//!   offset = vehicle - local ≈ (tc1 - ts1) - rtt / 2,   |error| ≤ rtt / 2
//! ```
//!
//! whatever the asymmetry of the two directions. The estimate is the
//! sample with the smallest RTT among the last `window` (a min-RTT filter:
//! queueing only ever adds delay, so the fastest round trip bounds the
//! offset tightest), and its `rtt / 2` is the reported uncertainty. Clock
//! drift within the window (tens of ppm over seconds, microseconds) is not
//! modelled. A vehicle reboot resets its clock: after
//! `jump_confirmations` consecutive samples that cannot agree with the
//! estimate, the window restarts from them.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{MavMessage, TIMESYNC_DATA};

use super::engine::{Component, Outbox};

/// Settings of the estimator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeSyncConfig {
    /// How often we start a round trip (default 1 s).
    pub request_interval: Duration,
    /// How many samples the min-RTT filter keeps (default 16).
    pub window: usize,
    /// Requests remembered while their answers are due (default 8; older ones are forgotten).
    pub max_outstanding: usize,
    /// Disagreement beyond both samples' bounds that counts as a clock jump (default 10 ms).
    pub jump_threshold: Duration,
    /// Consecutive jumping samples that restart the window (default 3).
    pub jump_confirmations: usize,
}

impl Default for TimeSyncConfig {
    fn default() -> Self {
        TimeSyncConfig {
            request_interval: Duration::from_secs(1),
            window: 16,
            max_outstanding: 8,
            jump_threshold: Duration::from_millis(10),
            jump_confirmations: 3,
        }
    }
}

/// The current estimate of the vehicle's clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TimeSyncEstimate {
    /// Vehicle boot nanoseconds minus our nanoseconds since `local_epoch`.
    pub offset_ns: i64,
    /// Bound on the offset's error: half the best sample's round trip.
    pub uncertainty_ns: i64,
    /// The best sample's round trip.
    pub rtt_ns: i64,
    /// Largest minus smallest offset in the window (how much the samples scatter).
    pub spread_ns: i64,
    /// Samples in the window.
    pub samples: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Sample {
    offset_ns: i128,
    rtt_ns: i128,
}

/// The TIMESYNC/SYSTEM_TIME estimator for one vehicle.
#[derive(Debug, Clone)]
pub struct TimeSync {
    config: TimeSyncConfig,
    local_epoch: Instant,
    peer: Component,
    next_request_at: Option<Instant>,
    outstanding: VecDeque<i64>,
    samples: VecDeque<Sample>,
    jumping: Vec<Sample>,
    utc_at_boot_ms: Option<(u64, u32)>,
    answered_requests: u64,
}

/// Clamps an `i128` into `i64` (the arithmetic runs wide so no input overflows).
fn clamp_i64(value: i128) -> i64 {
    value.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64
}

impl TimeSync {
    /// An estimator synchronising with `peer` (the autopilot); our
    /// nanoseconds count from `local_epoch`, which must not be later than
    /// any `now` passed in (earlier instants count as the epoch).
    pub fn new(peer: Component, local_epoch: Instant, config: TimeSyncConfig) -> Self {
        TimeSync {
            config,
            local_epoch,
            peer,
            next_request_at: None,
            outstanding: VecDeque::new(),
            samples: VecDeque::new(),
            jumping: Vec::new(),
            utc_at_boot_ms: None,
            answered_requests: 0,
        }
    }

    /// Our nanoseconds since `local_epoch` at `now`.
    pub fn local_ns(&self, now: Instant) -> i64 {
        i64::try_from(now.saturating_duration_since(self.local_epoch).as_nanos()).unwrap_or(i64::MAX)
    }

    /// Starts a round trip when one is due; returns when to poll next.
    pub fn poll(&mut self, now: Instant, out: &mut Outbox) -> Instant {
        if let Some(due) = self.next_request_at
            && now < due
        {
            return due;
        }
        let ts1 = self.local_ns(now);
        out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: self.peer.system_id,
            target_component: self.peer.component_id,
        }));
        self.outstanding.push_back(ts1);
        while self.outstanding.len() > self.config.max_outstanding.max(1) {
            self.outstanding.pop_front();
        }
        let next = now + self.config.request_interval;
        self.next_request_at = Some(next);
        next
    }

    /// Takes a received message: answers to our requests become samples,
    /// the vehicle's requests are answered in `out`, SYSTEM_TIME sets the
    /// UTC mapping. Messages from other systems are ignored.
    pub fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant, out: &mut Outbox) {
        let from_peer = from.system_id == self.peer.system_id
            && (self.peer.component_id == 0 || from.component_id == self.peer.component_id);
        if !from_peer {
            return;
        }
        match message {
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                // The vehicle asks; tc1 = 0 would read as another request, so never send 0.
                out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: self.local_ns(now).max(1),
                    ts1: t.ts1,
                    target_system: from.system_id,
                    target_component: from.component_id,
                }));
                self.answered_requests += 1;
            }
            MavMessage::TIMESYNC(t) => {
                let Some(position) = self.outstanding.iter().position(|ts1| *ts1 == t.ts1) else {
                    return; // someone else's answer, a duplicate, or one we forgot
                };
                self.outstanding.remove(position);
                let rtt_ns = i128::from(self.local_ns(now)) - i128::from(t.ts1);
                if rtt_ns < 0 {
                    return;
                }
                let offset_ns = i128::from(t.tc1) - i128::from(t.ts1) - rtt_ns / 2;
                self.add(Sample { offset_ns, rtt_ns });
            }
            MavMessage::SYSTEM_TIME(s) if s.time_unix_usec != 0 => {
                // time_unix_usec 0 means the vehicle has no UTC yet (no GNSS fix).
                self.utc_at_boot_ms = Some((s.time_unix_usec, s.time_boot_ms));
            }
            _ => {}
        }
    }

    fn add(&mut self, sample: Sample) {
        if let Some(best) = self.best() {
            let slack = i128::try_from(self.config.jump_threshold.as_nanos()).unwrap_or(i128::MAX);
            let agrees = (sample.offset_ns - best.offset_ns).abs() <= sample.rtt_ns / 2 + best.rtt_ns / 2 + slack;
            if !agrees {
                self.jumping.push(sample);
                if self.jumping.len() >= self.config.jump_confirmations.max(1) {
                    self.samples = self.jumping.drain(..).collect();
                }
                return;
            }
        }
        self.jumping.clear();
        self.samples.push_back(sample);
        while self.samples.len() > self.config.window.max(1) {
            self.samples.pop_front();
        }
    }

    fn best(&self) -> Option<Sample> {
        self.samples.iter().min_by_key(|s| s.rtt_ns).copied()
    }

    /// The current estimate; `None` before the first answered round trip.
    pub fn estimate(&self) -> Option<TimeSyncEstimate> {
        let best = self.best()?;
        let lowest = self.samples.iter().map(|s| s.offset_ns).min().unwrap_or(best.offset_ns);
        let highest = self.samples.iter().map(|s| s.offset_ns).max().unwrap_or(best.offset_ns);
        Some(TimeSyncEstimate {
            offset_ns: clamp_i64(best.offset_ns),
            uncertainty_ns: clamp_i64(best.rtt_ns / 2),
            rtt_ns: clamp_i64(best.rtt_ns),
            spread_ns: clamp_i64(highest - lowest),
            samples: self.samples.len(),
        })
    }

    /// Vehicle boot nanoseconds minus our nanoseconds since `local_epoch`.
    pub fn offset_ns(&self) -> Option<i64> {
        self.estimate().map(|e| e.offset_ns)
    }

    /// Bound on [`Self::offset_ns`]'s error (half the best round trip).
    pub fn uncertainty_ns(&self) -> Option<i64> {
        self.estimate().map(|e| e.uncertainty_ns)
    }

    /// Our instant at which the vehicle's clock read `time_boot_ms`
    /// (`None` before the first sample, or outside what `Instant` holds).
    pub fn vehicle_boot_ms_to_local(&self, time_boot_ms: u32) -> Option<Instant> {
        self.vehicle_ns_to_local(i128::from(time_boot_ms) * 1_000_000)
    }

    /// Our instant at which the vehicle's clock read `time_boot_us` (as in
    /// ATTITUDE_QUATERNION's and others' `time_usec` when it is boot time).
    pub fn vehicle_boot_us_to_local(&self, time_boot_us: u64) -> Option<Instant> {
        self.vehicle_ns_to_local(i128::from(time_boot_us) * 1_000)
    }

    fn vehicle_ns_to_local(&self, vehicle_ns: i128) -> Option<Instant> {
        let local_ns = vehicle_ns - i128::from(self.offset_ns()?);
        let magnitude = Duration::from_nanos(u64::try_from(local_ns.unsigned_abs()).ok()?);
        if local_ns >= 0 { self.local_epoch.checked_add(magnitude) } else { self.local_epoch.checked_sub(magnitude) }
    }

    /// The vehicle's boot clock, in milliseconds, at our instant `at`
    /// (`None` before the first sample; negative before the vehicle booted).
    pub fn local_to_vehicle_boot_ms(&self, at: Instant) -> Option<i64> {
        let vehicle_ns = i128::from(self.local_ns(at)) + i128::from(self.offset_ns()?);
        Some(clamp_i64(vehicle_ns.div_euclid(1_000_000)))
    }

    /// UTC (microseconds since 1970) at vehicle boot time `time_boot_ms`,
    /// from the latest SYSTEM_TIME with a UTC (millisecond resolution, as
    /// the message's `time_boot_ms`). `None` before one arrived.
    pub fn vehicle_boot_ms_to_utc_us(&self, time_boot_ms: u32) -> Option<u64> {
        let (utc_us, at_boot_ms) = self.utc_at_boot_ms?;
        let utc = i128::from(utc_us) + (i128::from(time_boot_ms) - i128::from(at_boot_ms)) * 1_000;
        u64::try_from(utc).ok()
    }

    /// The vehicle's boot time, milliseconds, when its UTC read `utc_us`:
    /// the inverse of [`Self::vehicle_boot_ms_to_utc_us`] (a camera that
    /// stamps its files in UTC is placed on the vehicle's clock with it).
    /// `None` before a SYSTEM_TIME, or outside the boot clock's range.
    pub fn utc_us_to_vehicle_boot_ms(&self, utc_us: u64) -> Option<u32> {
        let (at_utc_us, at_boot_ms) = self.utc_at_boot_ms?;
        let delta_us = i128::from(utc_us) - i128::from(at_utc_us);
        let boot_ms = i128::from(at_boot_ms) + delta_us.div_euclid(1_000);
        u32::try_from(boot_ms).ok()
    }

    /// UTC (microseconds since 1970) at our instant `at`, through both
    /// mappings; needs a TIMESYNC sample and a SYSTEM_TIME.
    pub fn local_to_utc_us(&self, at: Instant) -> Option<u64> {
        let boot_ms = self.local_to_vehicle_boot_ms(at)?;
        let (utc_us, at_boot_ms) = self.utc_at_boot_ms?;
        let utc = i128::from(utc_us) + (i128::from(boot_ms) - i128::from(at_boot_ms)) * 1_000;
        u64::try_from(utc).ok()
    }

    /// How many of the vehicle's own requests we answered.
    pub fn answered_requests(&self) -> u64 {
        self.answered_requests
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::SYSTEM_TIME_DATA;
    use mavlink::{MavlinkVersion, Message, MessageData};

    use super::*;

    const VEHICLE: Component = Component::new(1, 1);

    /// xorshift64, enough for jitter.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n.max(1)
        }
    }

    /// A peer whose boot clock reads `local_ns + offset_ns`, with uplink and
    /// downlink delays of `base + jitter` each; runs `seconds` of exchanges.
    fn run_against_peer(offset_ns: i64, up_ms: (u64, u64), down_ms: (u64, u64), seconds: u64, seed: u64) -> TimeSync {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let mut rng = Rng(seed);
        // (arrival, message) in flight towards us.
        let mut inbound: Vec<(Instant, MavMessage)> = Vec::new();
        let step = Duration::from_millis(1);
        let mut now = t0;
        while now < t0 + Duration::from_secs(seconds) {
            let mut out = Vec::new();
            sync.poll(now, &mut out);
            for message in out {
                if let MavMessage::TIMESYNC(t) = message {
                    let up = Duration::from_millis(up_ms.0 + rng.below(up_ms.1 + 1));
                    let down = Duration::from_millis(down_ms.0 + rng.below(down_ms.1 + 1));
                    let handled_at = now + up;
                    let tc1 = sync.local_ns(handled_at) + offset_ns;
                    inbound.push((handled_at + down, MavMessage::TIMESYNC(TIMESYNC_DATA { tc1, ts1: t.ts1, ..t })));
                }
            }
            let (due, later): (Vec<_>, Vec<_>) = inbound.into_iter().partition(|(at, _)| *at <= now);
            inbound = later;
            for (_, message) in due {
                sync.on_message(VEHICLE, &message, now, &mut Vec::new());
            }
            now += step;
        }
        sync
    }

    #[test]
    fn the_offset_of_a_symmetric_link_is_found_within_the_stated_uncertainty() {
        let offset_ns = 73_456_789_123;
        let sync = run_against_peer(offset_ns, (5, 0), (5, 0), 10, 1);
        let estimate = sync.estimate().unwrap();
        assert!((estimate.offset_ns - offset_ns).abs() <= 1_000_000, "{estimate:?}");
        assert!((estimate.uncertainty_ns - 5_000_000).abs() <= 1_000_000, "{estimate:?}");
    }

    #[test]
    fn an_asymmetric_jittery_link_stays_within_the_stated_uncertainty_and_picks_the_fastest_round_trip() {
        for seed in 1..20 {
            let offset_ns = -12_345_678_901 * seed as i64;
            let sync = run_against_peer(offset_ns, (2, 20), (30, 40), 20, seed);
            let estimate = sync.estimate().unwrap();
            let error = (estimate.offset_ns - offset_ns).abs();
            assert!(error <= estimate.uncertainty_ns + 1_000_000, "seed {seed}: error {error} ns, {estimate:?}");
            // 16 samples of up to 60 ms extra: the best one is close to the 32 ms floor.
            assert!(estimate.rtt_ns < 60_000_000, "seed {seed}: {estimate:?}");
            assert_eq!(estimate.samples, 16);
        }
    }

    #[test]
    fn vehicle_boot_times_map_onto_our_clock_and_back() {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let mut out = Vec::new();
        sync.poll(t0 + Duration::from_secs(2), &mut out);
        let MavMessage::TIMESYNC(request) = out[0].clone() else { panic!("no request") };
        assert_eq!((request.tc1, request.ts1), (0, 2_000_000_000));
        // The vehicle booted 10 s before our epoch and handled the request
        // 1 ms into a 2 ms round trip.
        let reply = TIMESYNC_DATA { tc1: 2_000_000_000 + 1_000_000 + 10_000_000_000, ..request };
        sync.on_message(VEHICLE, &MavMessage::TIMESYNC(reply), t0 + Duration::from_millis(2002), &mut out);
        assert_eq!(sync.offset_ns(), Some(10_000_000_000));
        assert_eq!(sync.uncertainty_ns(), Some(1_000_000));
        assert_eq!(sync.vehicle_boot_ms_to_local(15_000), Some(t0 + Duration::from_secs(5)));
        assert_eq!(sync.vehicle_boot_us_to_local(10_000_001), Some(t0 + Duration::from_micros(1)));
        assert_eq!(sync.local_to_vehicle_boot_ms(t0 + Duration::from_secs(5)), Some(15_000));
        assert_eq!(sync.local_to_vehicle_boot_ms(t0), Some(10_000));
        // Vehicle times before our epoch map to instants before it.
        if let Some(before) = t0.checked_sub(Duration::from_secs(5)) {
            assert_eq!(sync.vehicle_boot_ms_to_local(5_000), Some(before));
        }
    }

    #[test]
    fn system_time_maps_boot_time_onto_utc() {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let mut out = Vec::new();
        assert_eq!(sync.vehicle_boot_ms_to_utc_us(1), None);
        let no_fix = SYSTEM_TIME_DATA { time_unix_usec: 0, time_boot_ms: 500 };
        sync.on_message(VEHICLE, &MavMessage::SYSTEM_TIME(no_fix), t0, &mut out);
        assert_eq!(sync.vehicle_boot_ms_to_utc_us(1), None);
        let fix = SYSTEM_TIME_DATA { time_unix_usec: 1_780_000_000_000_000, time_boot_ms: 60_000 };
        sync.on_message(VEHICLE, &MavMessage::SYSTEM_TIME(fix), t0, &mut out);
        assert_eq!(sync.vehicle_boot_ms_to_utc_us(61_500), Some(1_780_000_001_500_000));
        assert_eq!(sync.vehicle_boot_ms_to_utc_us(0), Some(1_779_999_940_000_000));
        // And back: a UTC stamp onto the boot clock, before boot refused.
        assert_eq!(sync.utc_us_to_vehicle_boot_ms(1_780_000_001_500_999), Some(61_500));
        assert_eq!(sync.utc_us_to_vehicle_boot_ms(1_779_999_940_000_000), Some(0));
        assert_eq!(sync.utc_us_to_vehicle_boot_ms(1_779_999_939_999_000), None);
        // Through TIMESYNC too: vehicle clock = local + 50 s, exact.
        sync.poll(t0, &mut out);
        let reply = TIMESYNC_DATA { tc1: 50_000_000_000, ts1: 0, target_system: 1, target_component: 1 };
        sync.on_message(VEHICLE, &MavMessage::TIMESYNC(reply), t0, &mut out);
        assert_eq!(sync.local_to_utc_us(t0 + Duration::from_secs(10)), Some(1_780_000_000_000_000));
    }

    #[test]
    fn the_vehicles_own_requests_are_answered_with_our_clock() {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let mut out = Vec::new();
        let request = TIMESYNC_DATA { tc1: 0, ts1: 987_654_321, target_system: 0, target_component: 0 };
        sync.on_message(VEHICLE, &MavMessage::TIMESYNC(request.clone()), t0 + Duration::from_millis(3), &mut out);
        assert_eq!(
            out,
            vec![MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 3_000_000,
                ts1: 987_654_321,
                target_system: 1,
                target_component: 1
            })]
        );
        // Even at our epoch the answer is not mistaken for a request.
        out.clear();
        sync.on_message(VEHICLE, &MavMessage::TIMESYNC(request), t0, &mut out);
        assert!(matches!(out[0], MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 1, .. })));
        assert_eq!(sync.answered_requests(), 2);
        assert_eq!(sync.estimate(), None);
    }

    #[test]
    fn answers_that_are_not_to_our_requests_and_duplicates_are_ignored() {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let mut out = Vec::new();
        sync.poll(t0 + Duration::from_millis(10), &mut out);
        let foreign = TIMESYNC_DATA { tc1: 5, ts1: 11, target_system: 255, target_component: 190 };
        sync.on_message(VEHICLE, &MavMessage::TIMESYNC(foreign), t0 + Duration::from_millis(12), &mut out);
        assert_eq!(sync.estimate(), None);
        let answer = TIMESYNC_DATA { tc1: 1_000_000_000, ts1: 10_000_000, target_system: 1, target_component: 1 };
        // From another system: ignored.
        sync.on_message(
            Component::new(2, 1),
            &MavMessage::TIMESYNC(answer.clone()),
            t0 + Duration::from_millis(12),
            &mut out,
        );
        assert_eq!(sync.estimate(), None);
        sync.on_message(VEHICLE, &MavMessage::TIMESYNC(answer.clone()), t0 + Duration::from_millis(12), &mut out);
        sync.on_message(VEHICLE, &MavMessage::TIMESYNC(answer), t0 + Duration::from_millis(40), &mut out);
        let estimate = sync.estimate().unwrap();
        assert_eq!((estimate.samples, estimate.rtt_ns), (1, 2_000_000));
    }

    #[test]
    fn requests_go_out_every_interval_and_poll_says_when() {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let mut out = Vec::new();
        assert_eq!(sync.poll(t0, &mut out), t0 + Duration::from_secs(1));
        assert_eq!(sync.poll(t0 + Duration::from_millis(999), &mut out), t0 + Duration::from_secs(1));
        assert_eq!(out.len(), 1);
        sync.poll(t0 + Duration::from_secs(1), &mut out);
        assert_eq!(out.len(), 2);
    }

    #[test]
    fn a_vehicle_reboot_restarts_the_estimate_after_three_disagreeing_samples() {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let exchange = |sync: &mut TimeSync, at_ms: u64, offset_ns: i64| {
            let mut out = Vec::new();
            let sent = t0 + Duration::from_millis(at_ms);
            sync.poll(sent, &mut out);
            let MavMessage::TIMESYNC(request) = out[0].clone() else { panic!("no request") };
            let tc1 = request.ts1 + 1_000_000 + offset_ns;
            let reply = TIMESYNC_DATA { tc1, ..request };
            sync.on_message(VEHICLE, &MavMessage::TIMESYNC(reply), sent + Duration::from_millis(2), &mut out);
        };
        for k in 0..5 {
            exchange(&mut sync, k * 1000, 600_000_000_000);
        }
        assert_eq!(sync.offset_ns(), Some(600_000_000_000));
        for k in 5..7 {
            exchange(&mut sync, k * 1000, -7_000_000_000);
        }
        assert_eq!(sync.offset_ns(), Some(600_000_000_000), "two outliers do not move it");
        exchange(&mut sync, 7000, -7_000_000_000);
        assert_eq!(sync.offset_ns(), Some(-7_000_000_000));
        assert_eq!(sync.estimate().unwrap().samples, 3);
    }

    #[test]
    fn random_timesync_and_system_time_payloads_never_panic() {
        let t0 = Instant::now();
        let mut sync = TimeSync::new(VEHICLE, t0, TimeSyncConfig::default());
        let mut rng = Rng(7);
        for k in 0..20_000_u64 {
            let now = t0 + Duration::from_millis(k * 7);
            let mut out = Vec::new();
            sync.poll(now, &mut out);
            let mut payload = [0u8; 18];
            for byte in &mut payload {
                *byte = rng.next() as u8;
            }
            let (id, payload) = if k % 3 == 0 {
                (SYSTEM_TIME_DATA::ID, &payload[..12])
            } else {
                // Half of them answer our latest request with an arbitrary tc1.
                if k % 2 == 0
                    && let Some(MavMessage::TIMESYNC(request)) = out.first()
                {
                    payload[8..16].copy_from_slice(&request.ts1.to_le_bytes());
                }
                (TIMESYNC_DATA::ID, &payload[..])
            };
            let message = MavMessage::parse(MavlinkVersion::V2, id, payload).unwrap();
            sync.on_message(VEHICLE, &message, now, &mut out);
            if let Some(estimate) = sync.estimate() {
                assert!(estimate.uncertainty_ns >= 0);
            }
            let _ = sync.vehicle_boot_ms_to_local(rng.next() as u32);
            let _ = sync.vehicle_boot_us_to_local(rng.next());
            let _ = sync.local_to_vehicle_boot_ms(now);
            let _ = sync.vehicle_boot_ms_to_utc_us(rng.next() as u32);
            let _ = sync.local_to_utc_us(now);
        }
    }
}
