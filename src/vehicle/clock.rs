//! The vehicle's clock on ours: TIMESYNC round trips (and SYSTEM_TIME for
//! UTC) run continuously by [`crate::link::timesync::TimeSync`], so a
//! telemetry sample stamped with the vehicle's `time_boot_ms` can be placed
//! on the companion's clock — what tagging a frame with the pose at its
//! exposure needs.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::watch;

use super::Vehicle;
use crate::link::timesync::{TimeSync, TimeSyncConfig, TimeSyncEstimate};

/// A running time synchronisation with the autopilot.
pub struct VehicleClock {
    sync: Arc<Mutex<TimeSync>>,
    estimate: watch::Receiver<Option<TimeSyncEstimate>>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for VehicleClock {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl Vehicle {
    /// Starts synchronising clocks with the autopilot (1 Hz round trips).
    pub fn start_clock(&self, config: TimeSyncConfig) -> VehicleClock {
        let epoch = tokio::time::Instant::now().into_std();
        let sync = Arc::new(Mutex::new(TimeSync::new(self.target(), epoch, config)));
        let (estimate_tx, estimate) = watch::channel(None);
        let link = self.link().clone();
        let task_sync = sync.clone();
        let task = tokio::spawn(async move {
            let mut rx = link.subscribe();
            let mut out = Vec::new();
            let mut wake_at = epoch;
            loop {
                tokio::select! {
                    received = rx.recv() => match received {
                        Ok(r) => {
                            if let Ok(mut s) = task_sync.lock() {
                                s.on_message(r.from, &r.message, r.at, &mut out);
                                estimate_tx.send_if_modified(|e| {
                                    let new = s.estimate();
                                    let changed = *e != new;
                                    *e = new;
                                    changed
                                });
                            }
                        }
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                        Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
                    },
                    () = tokio::time::sleep_until(tokio::time::Instant::from_std(wake_at)) => {
                        let now = tokio::time::Instant::now().into_std();
                        if let Ok(mut s) = task_sync.lock() {
                            wake_at = s.poll(now, &mut out);
                        }
                    }
                }
                for message in out.drain(..) {
                    if link.send(message).await.is_err() {
                        return;
                    }
                }
            }
        });
        VehicleClock { sync, estimate, task }
    }
}

impl VehicleClock {
    /// The latest estimate (offset, uncertainty, round trip), `None` before
    /// the first answered round trip.
    pub fn estimate(&self) -> watch::Receiver<Option<TimeSyncEstimate>> {
        self.estimate.clone()
    }

    /// Where on our clock the vehicle's `time_boot_ms` falls.
    pub fn vehicle_boot_ms_to_local(&self, time_boot_ms: u32) -> Option<Instant> {
        self.sync.lock().ok()?.vehicle_boot_ms_to_local(time_boot_ms)
    }

    /// The vehicle's `time_boot_ms` as UTC microseconds (needs SYSTEM_TIME).
    pub fn vehicle_boot_ms_to_utc_us(&self, time_boot_ms: u32) -> Option<u64> {
        self.sync.lock().ok()?.vehicle_boot_ms_to_utc_us(time_boot_ms)
    }

    /// The vehicle's `time_boot_ms` when its UTC read `utc_us` (needs SYSTEM_TIME).
    pub fn utc_us_to_vehicle_boot_ms(&self, utc_us: u64) -> Option<u32> {
        self.sync.lock().ok()?.utc_us_to_vehicle_boot_ms(utc_us)
    }
}
