//! Flight time and energy of a path, and the split of a plan into sorties
//! that each fit one battery less its reserve.
//!
//! The vehicle model is deliberately simple and stated here so it can be
//! checked against a flight log:
//! * each leg is a straight line flown at its horizontal speed and at most
//!   `vehicle.max_climb_m_s` up or `vehicle.max_descent_m_s` down, whichever
//!   takes longer;
//! * legs that start or end at a stop pay `v / a` extra for accelerating to
//!   and braking from `v` at `vehicle.max_accel_m_s2`. Transit points, the
//!   first capture of a ring and any turn sharper than 45° are stops;
//!   captures and corners along a ring are flown through;
//! * heading changes run at 45°/s (PX4's MPC_YAWRAUTO_MAX default) and a leg
//!   takes at least as long as its turn;
//! * the last 3 m of a landing are flown at 0.7 m/s (PX4's MPC_LAND_SPEED);
//! * electrical power is `vehicle.hover_power_w` throughout: at inspection
//!   speeds (≤ 5 m/s) a multicopter draws within a few percent of hover
//!   power, and the extra power of climbing is repaid on the way down.
//!
//! A follow-on sortie starts `capture.sortie_overlap_captures` captures
//! before the previous one ended and restores gimbal pitch and speed, so
//! the dataset overlaps across battery changes.

use std::ops::Range;

use nalgebra::Vector3;
use serde::Serialize;

use crate::mission::path::{SafetyEnvelope, Waypoint, WaypointKind};
use crate::mission::planner::MissionPlan;
use crate::mission::spec::MissionSpec;

/// Heading rate assumed at waypoints, degrees per second.
const YAW_RATE_DEG_S: f64 = 45.0;
/// Final landing speed and the height it applies below, as PX4 flies it.
const LAND_SPEED_M_S: f64 = 0.7;
const LAND_SLOW_HEIGHT_M: f64 = 3.0;

/// One battery's worth of the plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sortie {
    /// Position in the plan, from 0.
    pub index: usize,
    /// Index of its first capture.
    pub first_capture: usize,
    /// Number of captures.
    pub capture_count: usize,
    /// The path, from takeoff to landing.
    pub waypoints: Vec<Waypoint>,
    /// Length of the path, metres.
    pub path_length_m: f64,
    /// Flight time, seconds.
    pub flight_time_s: f64,
    /// Energy used, watt-hours.
    pub energy_wh: f64,
}

/// Splits the plan's captures into sorties that fit the usable battery.
pub fn split_into_sorties(plan: &MissionPlan, envelope: &SafetyEnvelope) -> Result<Vec<Sortie>, String> {
    let spec = &plan.spec;
    let usable_wh = spec.battery_wh * (1.0 - spec.reserve_fraction);
    let total = plan.captures.len();
    let build = |range: Range<usize>, index: usize| sortie(plan, envelope, range, index);
    let mut sorties = Vec::new();
    let mut start = 0;
    loop {
        let whole = build(start..total, sorties.len());
        let next = if whole.energy_wh <= usable_wh {
            whole
        } else {
            // Energy grows with the number of captures; find the most that fit.
            let (mut fits, mut fails) = (start, total);
            while fails - fits > 1 {
                let mid = (fits + fails) / 2;
                if build(start..mid, sorties.len()).energy_wh <= usable_wh {
                    fits = mid;
                } else {
                    fails = mid;
                }
            }
            if fits <= start + spec.sortie_overlap_captures as usize {
                let one = build(start..(start + 1 + spec.sortie_overlap_captures as usize).min(total), sorties.len());
                return Err(format!(
                    "a sortie to capture {} needs {:.1} Wh but vehicle.battery_wh = {} less vehicle.reserve_fraction = {} leaves {:.1} Wh",
                    start, one.energy_wh, spec.battery_wh, spec.reserve_fraction, usable_wh
                ));
            }
            build(start..fits, sorties.len())
        };
        let end = next.first_capture + next.capture_count;
        sorties.push(next);
        if end >= total {
            return Ok(sorties);
        }
        start = end - spec.sortie_overlap_captures as usize;
    }
}

/// The path and figures of one sortie over `range` of the plan's captures.
pub fn sortie(plan: &MissionPlan, envelope: &SafetyEnvelope, range: Range<usize>, index: usize) -> Sortie {
    let spec = &plan.spec;
    let home = Vector3::from(plan.home_enu_m);
    let captures = &plan.captures[range.clone()];
    let transit = |p: Vector3<f64>| Waypoint::plain(WaypointKind::Transit, p, spec.cruise_speed_m_s);
    let mut waypoints = vec![Waypoint::plain(WaypointKind::Takeoff, home, spec.cruise_speed_m_s)];
    let mut previous_ring = None;
    for capture in captures {
        let target = Vector3::from(capture.position_enu_m);
        let here = waypoints.last().map(Waypoint::position).unwrap_or(home);
        let same_ring = previous_ring == Some(capture.ring_id);
        if previous_ring.is_none() {
            waypoints.push(transit(Vector3::new(home.x, home.y, target.z)));
        }
        if !same_ring {
            let from = waypoints.last().map(Waypoint::position).unwrap_or(here);
            waypoints.extend(envelope.route(&from, &target).into_iter().map(transit));
        }
        let ring = &plan.rings[capture.ring_id];
        waypoints.push(Waypoint {
            kind: WaypointKind::Capture { capture_index: capture.index },
            position_enu_m: capture.position_enu_m,
            yaw_deg: Some(capture.yaw_deg),
            gimbal_pitch_deg: (!same_ring).then_some(capture.gimbal_pitch_deg),
            speed_m_s: if same_ring { ring.speed_m_s } else { spec.cruise_speed_m_s },
        });
        previous_ring = Some(capture.ring_id);
    }
    let last = waypoints.last().map(Waypoint::position).unwrap_or(home);
    let above_home = Vector3::new(home.x, home.y, last.z.max(spec.min_altitude_agl_m));
    waypoints.extend(envelope.route(&last, &above_home).into_iter().map(transit));
    waypoints.push(transit(above_home));
    waypoints.push(Waypoint::plain(WaypointKind::Land, home, spec.cruise_speed_m_s));
    Sortie::from_waypoints(spec, index, range, waypoints)
}

impl Sortie {
    /// A sortie flying `waypoints`, with its length, time and energy.
    pub fn from_waypoints(spec: &MissionSpec, index: usize, captures: Range<usize>, waypoints: Vec<Waypoint>) -> Self {
        let (path_length_m, flight_time_s) = path_figures(spec, &waypoints);
        Sortie {
            index,
            first_capture: captures.start,
            capture_count: captures.len(),
            waypoints,
            path_length_m,
            flight_time_s,
            energy_wh: spec.hover_power_w * flight_time_s / 3600.0,
        }
    }
}

/// Whether the vehicle stops at waypoint `i` of a path.
fn stops_at(waypoints: &[Waypoint], i: usize) -> bool {
    let w = &waypoints[i];
    let on_ring = match w.kind {
        WaypointKind::Capture { .. } => w.gimbal_pitch_deg.is_none(),
        WaypointKind::Corner => true,
        _ => false,
    };
    if !on_ring || i == 0 || i + 1 >= waypoints.len() {
        return true;
    }
    let before = w.position() - waypoints[i - 1].position();
    let after = waypoints[i + 1].position() - w.position();
    if before.norm() < 1e-9 || after.norm() < 1e-9 {
        return false;
    }
    before.normalize().dot(&after.normalize()) < std::f64::consts::FRAC_1_SQRT_2
}

/// Length (metres) and flight time (seconds) of a path under the model above.
pub fn path_figures(spec: &MissionSpec, waypoints: &[Waypoint]) -> (f64, f64) {
    let mut length_m = 0.0;
    let mut time_s = 0.0;
    for (i, pair) in waypoints.windows(2).enumerate() {
        let (a, b) = (&pair[0], &pair[1]);
        let delta = b.position() - a.position();
        length_m += delta.norm();
        let horizontal_m = delta.xy().norm();
        let speed = b.speed_m_s.max(1e-3);
        let mut horizontal_s = horizontal_m / speed;
        if horizontal_m > 0.0 {
            // Half of v/a for each end that is a stop.
            let stops = u8::from(stops_at(waypoints, i)) + u8::from(stops_at(waypoints, i + 1));
            horizontal_s += f64::from(stops) * speed / spec.max_accel_m_s2 / 2.0;
        }
        let vertical_s = if delta.z >= 0.0 {
            delta.z / spec.max_climb_m_s
        } else if b.kind == WaypointKind::Land {
            let slow = LAND_SLOW_HEIGHT_M.min(-delta.z);
            (-delta.z - slow) / spec.max_descent_m_s + slow / LAND_SPEED_M_S
        } else {
            -delta.z / spec.max_descent_m_s
        };
        let turn_s = match (a.yaw_deg, b.yaw_deg) {
            (Some(from), Some(to)) => {
                let turn = (to - from).rem_euclid(360.0);
                turn.min(360.0 - turn) / YAW_RATE_DEG_S
            }
            _ => 0.0,
        };
        time_s += horizontal_s.max(vertical_s).max(turn_s);
    }
    (length_m, time_s)
}
