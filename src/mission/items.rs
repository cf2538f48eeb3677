//! MAVLink mission items for one sortie, in the dialect each autopilot
//! accepts. Items are plain data (command id, frame, seven parameters) so
//! this layer needs no MAVLink library; the link layer turns them into
//! MISSION_ITEM_INT messages and the exporters into `.plan` and `.waypoints`.
//!
//! PX4 (checked against `mavlink_mission.cpp` and the navigator):
//! * NAV_WAYPOINT param 4 is the heading; PX4 waits at the waypoint until the
//!   heading is within MIS_YAW_ERR, so every capture waypoint carries yaw.
//!   Param 2 (acceptance radius) is honoured for multicopters.
//! * Captures are IMAGE_START_CAPTURE (single shot, sequence number = capture
//!   index + 1); gimbal pitch is DO_GIMBAL_MANAGER_PITCHYAW; speed is
//!   DO_CHANGE_SPEED. Non-position items use MAV_FRAME_MISSION.
//! * Never emitted for PX4: CONDITION_YAW, NAV_LOITER_TURNS, DO_ORBIT and
//!   terrain frames, which PX4 rejects with MAV_MISSION_UNSUPPORTED(_FRAME).
//!
//! ArduPilot (ArduCopter, AP_Mission):
//! * NAV_WAYPOINT yaw is ignored, so heading is CONDITION_YAW. Do and
//!   condition commands run when the *preceding* navigation command
//!   completes, so the yaw for waypoint k is placed before it (it turns on
//!   the leg toward k) and the shot for k is placed after it.
//! * Shots are DO_DIGICAM_CONTROL (param 5 = 1), gimbal is DO_MOUNT_CONTROL
//!   in MAVLink-targeting mode; ArduPilot rejects NaN outside param 4, so
//!   unused parameters are 0.
//! * Sequence 0 of an ArduPilot mission is home; it is not in this list (the
//!   `.plan` keeps it as plannedHomePosition, the `.waypoints` export and the
//!   uploader add it).

use serde::Serialize;

use crate::geo::LocalFrame;
use crate::mission::energy::Sortie;
use crate::mission::path::WaypointKind;
use crate::mission::planner::MissionPlan;
use crate::mission::spec::{Autopilot, EndAction};

/// MAV_CMD values used by the planner (common.xml).
pub mod cmd {
    /// MAV_CMD_NAV_WAYPOINT.
    pub const NAV_WAYPOINT: u16 = 16;
    /// MAV_CMD_NAV_LOITER_TURNS (never emitted; PX4 rejects it).
    pub const NAV_LOITER_TURNS: u16 = 18;
    /// MAV_CMD_NAV_RETURN_TO_LAUNCH.
    pub const NAV_RETURN_TO_LAUNCH: u16 = 20;
    /// MAV_CMD_NAV_LAND.
    pub const NAV_LAND: u16 = 21;
    /// MAV_CMD_NAV_TAKEOFF.
    pub const NAV_TAKEOFF: u16 = 22;
    /// MAV_CMD_DO_ORBIT (never emitted; PX4 rejects it in missions).
    pub const DO_ORBIT: u16 = 34;
    /// MAV_CMD_CONDITION_YAW.
    pub const CONDITION_YAW: u16 = 115;
    /// MAV_CMD_DO_CHANGE_SPEED.
    pub const DO_CHANGE_SPEED: u16 = 178;
    /// MAV_CMD_DO_DIGICAM_CONTROL.
    pub const DO_DIGICAM_CONTROL: u16 = 203;
    /// MAV_CMD_DO_MOUNT_CONTROL.
    pub const DO_MOUNT_CONTROL: u16 = 205;
    /// MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW.
    pub const DO_GIMBAL_MANAGER_PITCHYAW: u16 = 1000;
    /// MAV_CMD_IMAGE_START_CAPTURE.
    pub const IMAGE_START_CAPTURE: u16 = 2000;
}

/// MAV_FRAME values used by the planner.
pub mod frame {
    /// MAV_FRAME_GLOBAL: altitude above mean sea level.
    pub const GLOBAL: u8 = 0;
    /// MAV_FRAME_MISSION: the item has no position.
    pub const MISSION: u8 = 2;
    /// MAV_FRAME_GLOBAL_RELATIVE_ALT: altitude above home.
    pub const GLOBAL_RELATIVE_ALT: u8 = 3;
}

/// MAV_MOUNT_MODE_MAVLINK_TARGETING.
const MOUNT_MODE_MAVLINK_TARGETING: f64 = 2.0;

/// One mission item as MAVLink carries it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MissionItem {
    /// MAV_CMD.
    pub command: u16,
    /// MAV_FRAME.
    pub frame: u8,
    /// Params 1–7; for positional items 5–7 are latitude (deg), longitude
    /// (deg) and altitude (m, relative to home). NaN means "unset".
    pub params: [f64; 7],
    /// Continue to the next item when done.
    pub autocontinue: bool,
}

impl MissionItem {
    fn mission(command: u16, params: [f64; 7]) -> Self {
        MissionItem { command, frame: frame::MISSION, params, autocontinue: true }
    }

    fn positional(command: u16, p: [f64; 4], lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        MissionItem {
            command,
            frame: frame::GLOBAL_RELATIVE_ALT,
            params: [p[0], p[1], p[2], p[3], lat_deg, lon_deg, alt_m],
            autocontinue: true,
        }
    }

    /// Whether params 5 and 6 hold a latitude and longitude.
    pub fn has_position(&self) -> bool {
        matches!(self.frame, frame::GLOBAL | frame::GLOBAL_RELATIVE_ALT)
    }
}

/// Seconds to wait after a ring's last shot before the gimbal moves.
pub const SETTLE_AFTER_SHOT_S: f64 = 1.0;

/// An autopilot runs the items after a shot at once, and a camera exposes
/// some tens of milliseconds after its trigger: a gimbal change straight
/// after the last shot of a ring would move the camera during that shot.
/// When the last item is a shot, this is the waypoint it was taken at again,
/// with a hold time (param 1), so the next items wait.
fn settle_after_shot(items: &[MissionItem]) -> Option<MissionItem> {
    let last = items.last()?;
    if !matches!(last.command, cmd::IMAGE_START_CAPTURE | cmd::DO_DIGICAM_CONTROL) {
        return None;
    }
    let at = items.iter().rev().find(|i| i.command == cmd::NAV_WAYPOINT)?;
    let mut settle = *at;
    settle.params[0] = SETTLE_AFTER_SHOT_S;
    Some(settle)
}

/// The lowest takeoff PX4 accepts with the baseline's NAV_ACC_RAD (1 m),
/// metres above home. Its mission feasibility check refuses a takeoff whose
/// altitude minus 1 m is below the acceptance radius ("Takeoff altitude too
/// low"), which would leave a small structure's plan unflyable; half a
/// metre more keeps a slightly larger radius flyable too.
pub const PX4_MIN_TAKEOFF_M: f64 = 2.5;

/// The mission items of one sortie for the plan's autopilot.
pub fn mission_items(plan: &MissionPlan, sortie: &Sortie) -> Vec<MissionItem> {
    let frame = LocalFrame::new(plan.spec.origin);
    let autopilot = plan.spec.autopilot;
    let unset = match autopilot {
        Autopilot::Px4 => f64::NAN,
        Autopilot::Ardupilot => 0.0,
    };
    let home_z = plan.home_enu_m[2];
    let mut items = Vec::new();
    let mut speed_m_s = plan.spec.cruise_speed_m_s;
    let mut pitch_deg: Option<f64> = None;
    let waypoints = &sortie.waypoints;
    // The takeoff item flies the vertical climb at the launch point, so it
    // stands for the first two waypoints; on PX4, a climb lower than it
    // accepts goes to its minimum and the top of the planned climb follows
    // as a waypoint (down again, still over the launch point).
    let climb = waypoints.get(1).map(|w| w.position_enu_m[2] - home_z).unwrap_or(0.0);
    let home = frame.geodetic_from_enu(&waypoints[0].position());
    let (takeoff_m, skipped) = match autopilot {
        Autopilot::Px4 if climb < PX4_MIN_TAKEOFF_M => (PX4_MIN_TAKEOFF_M, 1),
        _ => (climb, 2),
    };
    items.push(MissionItem::positional(
        cmd::NAV_TAKEOFF,
        [0.0, 0.0, 0.0, unset],
        home.lat_deg,
        home.lon_deg,
        takeoff_m,
    ));
    for waypoint in waypoints.iter().skip(skipped) {
        let g = frame.geodetic_from_enu(&waypoint.position());
        let relative_alt_m = waypoint.position_enu_m[2] - home_z;
        if waypoint.kind == WaypointKind::Land {
            items.push(match plan.spec.end_action {
                EndAction::Land => {
                    MissionItem::positional(cmd::NAV_LAND, [0.0, 0.0, 0.0, unset], g.lat_deg, g.lon_deg, 0.0)
                }
                EndAction::Rtl => MissionItem::mission(cmd::NAV_RETURN_TO_LAUNCH, [0.0; 7]),
            });
            continue;
        }
        let gimbal_changes = waypoint.gimbal_pitch_deg.is_some_and(|p| pitch_deg != Some(p));
        if gimbal_changes && let Some(settle) = settle_after_shot(&items) {
            items.push(settle);
        }
        if (waypoint.speed_m_s - speed_m_s).abs() > 1e-3 {
            speed_m_s = waypoint.speed_m_s;
            // Speed type 1 = ground speed; throttle -1 = no change.
            items.push(MissionItem::mission(cmd::DO_CHANGE_SPEED, [1.0, speed_m_s, -1.0, 0.0, 0.0, 0.0, 0.0]));
        }
        if let Some(pitch) = waypoint.gimbal_pitch_deg
            && pitch_deg != Some(pitch)
        {
            pitch_deg = Some(pitch);
            items.push(match autopilot {
                // Pitch, yaw 0 relative to the vehicle (follow mode, flags 0), rates unset, all gimbals.
                Autopilot::Px4 => MissionItem::mission(
                    cmd::DO_GIMBAL_MANAGER_PITCHYAW,
                    [pitch, 0.0, f64::NAN, f64::NAN, 0.0, 0.0, 0.0],
                ),
                Autopilot::Ardupilot => MissionItem::mission(
                    cmd::DO_MOUNT_CONTROL,
                    [pitch, 0.0, 0.0, 0.0, 0.0, 0.0, MOUNT_MODE_MAVLINK_TARGETING],
                ),
            });
        }
        let capture = match waypoint.kind {
            WaypointKind::Capture { capture_index } => Some(capture_index),
            _ => None,
        };
        // PX4 counts a waypoint reached on entering its acceptance radius
        // and shoots then, so a shot lands up to that far before its pose: a
        // quarter of the spacing keeps it nearer its own capture than a
        // neighbour's (a small structure's 0.35 m spacing needs ~9 cm; 5 cm
        // is PX4's smallest NAV_ACC_RAD).
        let acceptance_m = match capture {
            Some(i) => (plan.rings[plan.captures[i].ring_id].spacing_m / 4.0).clamp(0.05, 1.0),
            None => 1.0,
        };
        match autopilot {
            Autopilot::Px4 => {
                let yaw = waypoint.yaw_deg.unwrap_or(f64::NAN);
                items.push(MissionItem::positional(
                    cmd::NAV_WAYPOINT,
                    [0.0, acceptance_m, 0.0, yaw],
                    g.lat_deg,
                    g.lon_deg,
                    relative_alt_m,
                ));
                if let Some(i) = capture {
                    // Camera 0 = all, interval 0, one image, sequence number.
                    items.push(MissionItem::mission(
                        cmd::IMAGE_START_CAPTURE,
                        [0.0, 0.0, 1.0, (i + 1) as f64, f64::NAN, f64::NAN, f64::NAN],
                    ));
                }
            }
            Autopilot::Ardupilot => {
                if let Some(yaw) = waypoint.yaw_deg {
                    // Angle, default rate, shortest way, absolute heading.
                    items.push(MissionItem::mission(cmd::CONDITION_YAW, [yaw, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
                }
                items.push(MissionItem::positional(
                    cmd::NAV_WAYPOINT,
                    [0.0, 0.0, 0.0, 0.0],
                    g.lat_deg,
                    g.lon_deg,
                    relative_alt_m,
                ));
                if capture.is_some() {
                    // Param 5 = 1: shoot.
                    items.push(MissionItem::mission(cmd::DO_DIGICAM_CONTROL, [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]));
                }
            }
        }
    }
    items
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::planner::{plan, tests::mission};

    #[test]
    fn a_capture_waypoint_accepts_within_a_quarter_of_its_spacing_so_an_early_shot_stays_nearest_its_own_capture() {
        let plan = plan(&mission("sim-chair")).unwrap();
        let items = mission_items(&plan, &plan.sorties[0]);
        let smallest_spacing_m = plan.rings.iter().map(|r| r.spacing_m).fold(f64::INFINITY, f64::min);
        assert!(smallest_spacing_m < 1.2, "the chair's rings are tight: {smallest_spacing_m} m");
        let mut shots = 0;
        for pair in items.windows(2) {
            if pair[1].command == cmd::IMAGE_START_CAPTURE {
                let capture = pair[1].params[3] as usize - 1;
                let spacing_m = plan.rings[plan.captures[capture].ring_id].spacing_m;
                assert_eq!(pair[0].command, cmd::NAV_WAYPOINT);
                assert!(pair[0].params[1] <= spacing_m / 4.0 + 1e-9, "{:?} for spacing {spacing_m} m", pair[0]);
                shots += 1;
            }
        }
        assert_eq!(shots, plan.sorties[0].capture_count);
    }

    #[test]
    fn a_px4_takeoff_lower_than_px4_accepts_climbs_to_its_minimum_then_descends_over_the_launch_point() {
        let plan = plan(&mission("sim-chair")).unwrap();
        let sortie = &plan.sorties[0];
        let climb = sortie.waypoints[1].position_enu_m[2] - plan.home_enu_m[2];
        assert!(climb < PX4_MIN_TAKEOFF_M, "the chair's first ring is low: {climb} m");
        let items = mission_items(&plan, sortie);
        assert_eq!(items[0].command, cmd::NAV_TAKEOFF);
        assert_eq!(items[0].params[6], PX4_MIN_TAKEOFF_M);
        assert_eq!(items[1].command, cmd::NAV_WAYPOINT);
        assert!((items[1].params[6] - climb).abs() < 1e-9, "{:?}", items[1]);
        assert!((items[1].params[4] - items[0].params[4]).abs() < 1e-9, "still over the launch point (0.1 mm)");
        assert!((items[1].params[5] - items[0].params[5]).abs() < 1e-9, "still over the launch point (0.1 mm)");
    }

    fn items_of(name: &str) -> (MissionPlan, Vec<MissionItem>) {
        let plan = plan(&mission(name)).unwrap();
        let items = mission_items(&plan, &plan.sorties[0]);
        (plan, items)
    }

    #[test]
    fn px4_missions_take_off_first_and_give_every_capture_waypoint_its_heading() {
        let (plan, items) = items_of("tower");
        assert_eq!(items[0].command, cmd::NAV_TAKEOFF);
        assert_eq!(items.last().unwrap().command, cmd::NAV_LAND);
        let shots: Vec<usize> = (0..items.len()).filter(|&i| items[i].command == cmd::IMAGE_START_CAPTURE).collect();
        assert_eq!(shots.len(), plan.sorties[0].capture_count);
        for (n, &i) in shots.iter().enumerate() {
            let waypoint = &items[i - 1];
            assert_eq!(waypoint.command, cmd::NAV_WAYPOINT);
            assert!(waypoint.params[3].is_finite(), "capture waypoint without yaw");
            let capture = &plan.captures[n];
            assert!((waypoint.params[3] - capture.yaw_deg).abs() < 1e-9);
            // Single shot, sequence number = capture index + 1.
            assert_eq!(items[i].params[2], 1.0);
            assert_eq!(items[i].params[3], (capture.index + 1) as f64);
        }
    }

    #[test]
    fn px4_missions_contain_only_items_and_frames_px4_accepts() {
        for name in ["tower", "chimney", "lab-article"] {
            let (_, items) = items_of(name);
            for item in &items {
                assert!(
                    ![cmd::CONDITION_YAW, cmd::NAV_LOITER_TURNS, cmd::DO_ORBIT].contains(&item.command),
                    "{name}: {item:?}"
                );
                let positional = [cmd::NAV_WAYPOINT, cmd::NAV_TAKEOFF, cmd::NAV_LAND].contains(&item.command);
                let expected_frame = if positional { frame::GLOBAL_RELATIVE_ALT } else { frame::MISSION };
                assert_eq!(item.frame, expected_frame, "{name}: {item:?}");
            }
        }
    }

    #[test]
    fn ardupilot_missions_turn_with_condition_yaw_before_each_capture_and_shoot_after_it() {
        let (plan, items) = items_of("building");
        assert_eq!(plan.spec.autopilot, Autopilot::Ardupilot);
        let shots: Vec<usize> = (0..items.len()).filter(|&i| items[i].command == cmd::DO_DIGICAM_CONTROL).collect();
        assert_eq!(shots.len(), plan.sorties[0].capture_count);
        for &i in &shots {
            assert_eq!(items[i - 1].command, cmd::NAV_WAYPOINT);
            assert_eq!(items[i].params[4], 1.0, "param 5 = shoot");
            // The heading for this waypoint was set since the previous navigation item.
            let previous_nav = (0..i - 1).rev().find(|&k| items[k].has_position()).unwrap();
            assert!(
                items[previous_nav + 1..i - 1].iter().any(|it| it.command == cmd::CONDITION_YAW),
                "no CONDITION_YAW before capture waypoint {}",
                i - 1
            );
        }
        assert!(items.iter().all(|it| it.params.iter().all(|p| p.is_finite())), "ArduPilot rejects NaN");
        assert!(
            !items
                .iter()
                .any(|it| it.command == cmd::IMAGE_START_CAPTURE || it.command == cmd::DO_GIMBAL_MANAGER_PITCHYAW)
        );
        // end_action = "rtl" in building.toml.
        assert_eq!(items.last().unwrap().command, cmd::NAV_RETURN_TO_LAUNCH);
    }

    #[test]
    fn a_gimbal_change_after_a_shot_waits_at_the_shot_waypoint_first() {
        let shot = |c: u16| c == cmd::IMAGE_START_CAPTURE || c == cmd::DO_DIGICAM_CONTROL;
        let gimbal = |c: u16| c == cmd::DO_GIMBAL_MANAGER_PITCHYAW || c == cmd::DO_MOUNT_CONTROL;
        let mut settles = 0;
        for name in ["tower", "building"] {
            let (_, items) = items_of(name);
            for i in (0..items.len()).filter(|&i| gimbal(items[i].command)) {
                // Before the gimbal item, past other do-items: a navigation item, never a shot.
                let before = (0..i).rev().find(|&k| items[k].has_position() || shot(items[k].command)).unwrap();
                assert!(items[before].has_position(), "{name}: gimbal item {i} straight after shot {before}");
                if items[before].params[0] == SETTLE_AFTER_SHOT_S {
                    settles += 1;
                    // It repeats the waypoint of the shot just before it.
                    assert!(shot(items[before - 1].command), "{name}: item {before}");
                    let at = (0..before).rev().find(|&k| items[k].command == cmd::NAV_WAYPOINT).unwrap();
                    assert_eq!(items[before].params[4..7], items[at].params[4..7], "{name}: item {before}");
                }
            }
        }
        assert!(settles > 0, "no ring change in the samples follows a shot");
    }

    #[test]
    fn speed_and_gimbal_are_set_before_the_waypoints_that_need_them() {
        let (plan, items) = items_of("tower");
        let first_speed = items.iter().position(|i| i.command == cmd::DO_CHANGE_SPEED).unwrap();
        assert!((items[first_speed].params[1] - plan.rings[0].speed_m_s).abs() < 1e-9);
        let first_gimbal = items.iter().position(|i| i.command == cmd::DO_GIMBAL_MANAGER_PITCHYAW).unwrap();
        let first_shot = items.iter().position(|i| i.command == cmd::IMAGE_START_CAPTURE).unwrap();
        assert!(first_gimbal < first_shot);
        let pitches: Vec<f64> =
            items.iter().filter(|i| i.command == cmd::DO_GIMBAL_MANAGER_PITCHYAW).map(|i| i.params[0]).collect();
        assert_eq!(pitches, vec![0.0, -45.0, -90.0]);
    }
}
