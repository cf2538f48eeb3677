//! Simulated time. The simulator runs `time_scale` times faster than the
//! wall clock; every timestamp it sends (time_boot_ms, time_usec, time_utc,
//! TIMESYNC) comes from this one clock, so they stay consistent with each
//! other at any scale.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The simulation clock: boot time, scale, and the UTC time at boot.
#[derive(Debug, Clone, Copy)]
pub struct SimClock {
    boot: Instant,
    time_scale: f64,
    utc_at_boot_us: u64,
}

impl SimClock {
    /// A clock that starts now and runs `time_scale` times faster than real time.
    pub fn start(time_scale: f64) -> Self {
        let utc_at_boot_us = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0);
        SimClock { boot: Instant::now(), time_scale: time_scale.max(1e-3), utc_at_boot_us }
    }

    /// Seconds of simulated time since boot.
    pub fn now_s(&self) -> f64 {
        self.boot.elapsed().as_secs_f64() * self.time_scale
    }

    /// Simulated milliseconds since boot (MAVLink `time_boot_ms`).
    pub fn time_boot_ms(&self) -> u32 {
        (self.now_s() * 1e3) as u32
    }

    /// Simulated microseconds since boot.
    pub fn time_boot_us(&self) -> u64 {
        (self.now_s() * 1e6) as u64
    }

    /// Simulated UTC, microseconds since the Unix epoch.
    pub fn time_utc_us(&self) -> u64 {
        self.utc_at_boot_us + self.time_boot_us()
    }

    /// Simulated UTC at a simulated time since boot.
    pub fn utc_us_at(&self, sim_s: f64) -> u64 {
        self.utc_at_boot_us + (sim_s * 1e6) as u64
    }

    /// The wall-clock duration of `sim_s` simulated seconds.
    pub fn real_duration(&self, sim_s: f64) -> Duration {
        Duration::from_secs_f64((sim_s / self.time_scale).max(0.0))
    }

    /// The speed-up over real time.
    pub fn time_scale(&self) -> f64 {
        self.time_scale
    }
}
