//! Events from telemetry: the heartbeat's liveness, mode and arming, the
//! mission's progress, the battery against the energy needed to come home,
//! and the position against the geofence, the structure's standoff and the
//! altitude ceiling — each reported once per change.
//!
//! Pure (telemetry in, events out), so a recorded `.tlog` drives it exactly
//! as the live link does.

use nalgebra::{Vector2, Vector3};

use super::state::{Event, FlightState};
use crate::geo::LocalFrame;
use crate::link::heartbeat::AutopilotState;
use crate::link::modes::FlightMode;
use crate::mission::path::SafetyEnvelope;
use crate::mission::planner::MissionPlan;
use crate::vehicle::telemetry::TelemetryState;

/// Safety margins before telemetry counts as a violation (GNSS noise and
/// tracking error must not trip them).
const FENCE_MARGIN_M: f64 = 1.0;
// The planner keeps every leg at the standoff; the vehicle's tracking
// (jerk-limited turns into a ring) was seen to cut 0.7 m inside it.
const STANDOFF_MARGIN_M: f64 = 1.0;
const ALTITUDE_MARGIN_M: f64 = 2.0;
/// Battery above the computed return level that triggers the return, percent.
const BATTERY_MARGIN_PCT: f64 = 3.0;

/// Derives events from the heartbeat and telemetry, each once per change.
pub struct Watcher {
    mode: Option<FlightMode>,
    alive: bool,
    airborne_seen: bool,
    battery_warned: bool,
    violation: bool,
}

impl Watcher {
    /// A watcher; `armed` says whether the vehicle is armed already (a
    /// flight joined in the air).
    pub fn new(armed: bool) -> Self {
        Watcher { mode: None, alive: true, airborne_seen: armed, battery_warned: false, violation: false }
    }

    /// Takes `mode` as already known (a flight joined in the air), so only
    /// a change from it is reported.
    pub fn assume_mode(&mut self, mode: Option<FlightMode>) {
        self.mode = mode;
    }

    /// The events since the last call.
    pub fn events(
        &mut self,
        t: &TelemetryState,
        heartbeat: Option<&AutopilotState>,
        state: &FlightState,
        plan: &MissionPlan,
        envelope: &SafetyEnvelope,
        frame: &LocalFrame,
    ) -> Vec<Event> {
        let mut events = Vec::new();
        let alive = heartbeat.is_some_and(|h| h.alive);
        if alive != self.alive {
            self.alive = alive;
            events.push(if alive { Event::LinkRecovered } else { Event::LinkLost });
        }
        if !alive {
            return events;
        }
        if let Some(m) = t.mission {
            events.push(Event::MissionProgress { current_seq: m.current_seq });
        }
        if let Some(h) = heartbeat {
            if self.mode != Some(h.mode) {
                self.mode = Some(h.mode);
                events.push(Event::Mode(h.mode));
            }
            let above_ground = t.position.is_some_and(|p| p.relative_alt_m > 1.0);
            if h.armed && above_ground {
                self.airborne_seen = true;
            }
            if self.airborne_seen && !h.armed {
                events.push(Event::Landed);
            }
        }
        if !state.phase.airborne() {
            return events;
        }
        let spec = &plan.spec;
        if let Some(p) = t.position {
            let enu = frame.enu_from_geodetic(&p.geodetic());
            let home = Vector3::from(plan.home_enu_m);
            if let Some(b) = t.battery.and_then(|b| b.remaining_pct)
                && !self.battery_warned
            {
                // Energy to fly home and descend, plus the reserve.
                let distance_m = (enu.xy() - home.xy()).norm();
                let time_s = distance_m / spec.cruise_speed_m_s + p.relative_alt_m.max(0.0) / spec.max_descent_m_s;
                let return_pct =
                    (time_s * spec.hover_power_w / 3600.0 / spec.battery_wh + spec.reserve_fraction) * 100.0;
                if b < return_pct + BATTERY_MARGIN_PCT {
                    self.battery_warned = true;
                    events.push(Event::BatteryLow { remaining_pct: b });
                }
            }
            if p.relative_alt_m > 1.0 && !self.violation {
                let standoff_m = envelope.keepout().distance_m(&enu);
                // Outside only when the point a margin closer to the origin is outside too.
                let here = Vector2::new(enu.x, enu.y);
                let inward = here * (1.0 - FENCE_MARGIN_M / here.norm().max(FENCE_MARGIN_M));
                let fence_ok = envelope.inside_fence(&here) || envelope.inside_fence(&inward);
                let what = if !fence_ok {
                    Some(format!("outside the geofence at ({:.1}, {:.1}) m", enu.x, enu.y))
                } else if standoff_m < spec.min_standoff_m - STANDOFF_MARGIN_M {
                    Some(format!(
                        "{standoff_m:.2} m from the structure at ({:.1}, {:.1}, {:.1}) m (minimum {:.1} m)",
                        enu.x, enu.y, enu.z, spec.min_standoff_m
                    ))
                } else if p.relative_alt_m > spec.max_altitude_agl_m + ALTITUDE_MARGIN_M {
                    Some(format!("{:.1} m above home (ceiling {:.1} m)", p.relative_alt_m, spec.max_altitude_agl_m))
                } else {
                    None
                };
                if let Some(what) = what {
                    self.violation = true;
                    events.push(Event::SafetyViolation(what));
                }
            }
        }
        events
    }
}
