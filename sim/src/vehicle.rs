//! The simulated autopilot: kinematics good enough for mission timing, the
//! navigator that flies missions the way PX4 (or ArduCopter) does, command
//! handling, failsafes, the battery and GNSS models, and the telemetry it
//! streams. No sockets and no clock here: the runner calls
//! [`Vehicle::on_message`] and [`Vehicle::step`] with the simulated time and
//! sends what comes back, so the whole behaviour is testable in-process.
//!
//! Frames: the truth is kept in local ENU metres about home (z up); MAVLink
//! fields are converted where messages are built (NED velocities, PX4's
//! yaw in radians from north, altitudes in millimetres AMSL and relative).

// PX4 still accepts DO_MOUNT_CONTROL and answers the deprecated messages the
// ground sends; the simulator must too.
#![allow(deprecated)]

use std::collections::HashMap;

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::*;
use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::{CommandFaults, Flavour, PX4_SITL_HOME, SimConfig};
use crate::geo::{Enu, Geodetic};
use crate::mission_server::{MissionEvent, MissionServer, is_positional};
use crate::modes::{self, Mode};
use crate::params::ParamTable;

/// MAVLink component id of the autopilot.
pub const AUTOPILOT_COMPONENT: u8 = 1;
/// MAVLink component id of the camera.
pub const CAMERA_COMPONENT: u8 = 100;
/// Gravity, m/s².
const G: f64 = 9.80665;

/// A message to send, from one of the vehicle's components.
#[derive(Debug, Clone)]
pub struct Outgoing {
    /// Sending component.
    pub component: u8,
    /// The message.
    pub message: MavMessage,
}

/// A camera trigger for the camera component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerRequest {
    /// Simulated time of the trigger.
    pub at_s: f64,
    /// IMAGE_START_CAPTURE sequence number, if one was given.
    pub sequence: Option<u32>,
}

/// The true state, for the camera, the ground truth and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Position, local ENU metres about home.
    pub position_enu_m: Vector3<f64>,
    /// Velocity, ENU m/s.
    pub velocity_enu_m_s: Vector3<f64>,
    /// Body attitude: maps body FRD to ENU.
    pub enu_from_body: UnitQuaternion<f64>,
    /// Heading, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Gimbal pitch, degrees (negative down).
    pub gimbal_pitch_deg: f64,
    /// Gimbal yaw relative to the vehicle, degrees.
    pub gimbal_yaw_deg: f64,
    /// Armed.
    pub armed: bool,
    /// On the ground.
    pub landed: bool,
    /// Mode.
    pub mode: Mode,
    /// Battery remaining, fraction.
    pub battery_fraction: f64,
    /// Current mission item.
    pub mission_seq: u16,
    /// The GNSS bias now, ENU metres: the reported position minus the
    /// truth, less its white noise (no image-free method can see it).
    pub gnss_bias_enu_m: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Flying to the item's position.
    Travel,
    /// At the position, turning to the item's heading.
    Yaw,
    /// Holding for the item's hold time, until this time.
    Hold(f64),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum RtlStage {
    Climb,
    Return,
    Descend,
}

/// The autopilot.
pub struct Vehicle {
    flavour: Flavour,
    system_id: u8,
    frame: Enu,
    home_geo: Geodetic,
    position: Vector3<f64>,
    velocity: Vector3<f64>,
    yaw_deg: f64,
    tilt: (f64, f64),
    armed: bool,
    armed_at_s: f64,
    airborne: bool,
    landed_at_s: Option<f64>,
    mode: Mode,
    target: Option<Vector3<f64>>,
    target_yaw_deg: Option<f64>,
    roi: Option<Vector3<f64>>,
    speed_m_s: f64,
    /// Speed the trajectory slows to at the current target, from the turn to the next one.
    corner_speed_m_s: f64,
    gimbal_pitch_deg: f64,
    gimbal_yaw_deg: f64,
    missions: MissionServer,
    mission_seq: u16,
    mission_state: MissionState,
    phase: Phase,
    rtl_stage: RtlStage,
    battery_wh: f64,
    battery_warned: u8,
    last_peer_heartbeat_s: Option<f64>,
    link_lost: bool,
    fence_breached: bool,
    params: ParamTable,
    config: SimConfig,
    capacity_wh: f64,
    intervals_s: HashMap<u32, f64>,
    next_due_s: HashMap<u32, f64>,
    rng: ChaCha8Rng,
    gnss_bias: Vector3<f64>,
    triggers: Vec<TriggerRequest>,
    rejections: HashMap<u16, u32>,
    takeoff_ack_to: Option<(u8, u8, MavCmd)>,
    outbox: Vec<Outgoing>,
    last_step_s: f64,
    /// Full-precision latitude/longitude of the COMMAND_INT being handled.
    exact_position: Option<(f64, f64)>,
    /// Simulated UTC at boot, microseconds since the Unix epoch.
    utc_at_boot_us: u64,
}

/// Default stream rates (Hz) on PX4's companion link (see shared/data/px4-sitl/README.md).
fn default_rates(flavour: Flavour) -> Vec<(u32, f64)> {
    let mut rates = vec![
        (HEARTBEAT_DATA::ID, 1.0),
        (ATTITUDE_DATA::ID, 100.0),
        (ATTITUDE_QUATERNION_DATA::ID, 50.0),
        (GLOBAL_POSITION_INT_DATA::ID, 50.0),
        (LOCAL_POSITION_NED_DATA::ID, 30.0),
        (GPS_RAW_INT_DATA::ID, 8.0),
        (SYS_STATUS_DATA::ID, 5.0),
        (BATTERY_STATUS_DATA::ID, 1.0),
        (EXTENDED_SYS_STATE_DATA::ID, 5.0),
        (HOME_POSITION_DATA::ID, 0.4),
        (SYSTEM_TIME_DATA::ID, 1.0),
        (MISSION_CURRENT_DATA::ID, 1.0),
        (VFR_HUD_DATA::ID, 10.0),
        (GIMBAL_DEVICE_ATTITUDE_STATUS_DATA::ID, 10.0),
    ];
    if flavour == Flavour::Px4 {
        rates.push((TIMESYNC_DATA::ID, 10.0));
    }
    rates
}

impl Vehicle {
    /// A disarmed vehicle on the ground at home.
    pub fn new(config: SimConfig, home: Geodetic) -> Self {
        let flavour = config.flavour;
        let params = ParamTable::new(flavour, config.params_file.clone());
        let intervals_s = default_rates(flavour).into_iter().map(|(id, hz)| (id, 1.0 / hz)).collect();
        let speed_m_s = match flavour {
            Flavour::Px4 => params.get("MPC_XY_CRUISE").unwrap_or(5.0),
            Flavour::Ardupilot => params.get("WPNAV_SPEED").unwrap_or(1000.0) / 100.0,
        };
        Vehicle {
            flavour,
            system_id: config.system_id,
            frame: Enu::new(home),
            home_geo: home,
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            yaw_deg: config.initial_yaw_deg,
            tilt: (0.0, 0.0),
            armed: false,
            armed_at_s: 0.0,
            airborne: false,
            landed_at_s: None,
            mode: Mode::Hold,
            target: None,
            target_yaw_deg: None,
            roi: None,
            speed_m_s,
            corner_speed_m_s: 0.0,
            gimbal_pitch_deg: 0.0,
            gimbal_yaw_deg: 0.0,
            missions: MissionServer::new(
                flavour,
                (config.system_id, AUTOPILOT_COMPONENT),
                config.command_faults.early_mission_ack,
            ),
            mission_seq: 0,
            mission_state: MissionState::MISSION_STATE_NO_MISSION,
            phase: Phase::Travel,
            rtl_stage: RtlStage::Climb,
            capacity_wh: config.battery.capacity_wh,
            battery_wh: config.battery.capacity_wh * config.battery.initial_fraction.clamp(0.0, 1.0),
            battery_warned: 0,
            last_peer_heartbeat_s: None,
            link_lost: false,
            fence_breached: false,
            params,
            rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0x6e55),
            gnss_bias: Vector3::zeros(),
            config,
            intervals_s,
            next_due_s: HashMap::new(),
            triggers: Vec::new(),
            rejections: HashMap::new(),
            takeoff_ack_to: None,
            outbox: Vec::new(),
            last_step_s: 0.0,
            exact_position: None,
            utc_at_boot_us: 0,
        }
    }

    /// Sets the UTC time of boot (from the simulation clock).
    pub fn set_utc_at_boot_us(&mut self, utc_us: u64) {
        self.utc_at_boot_us = utc_us;
    }

    /// Home, geodetic.
    pub fn home(&self) -> Geodetic {
        self.home_geo
    }

    /// The local frame about home.
    pub fn frame(&self) -> &Enu {
        &self.frame
    }

    /// The true state.
    pub fn truth(&self) -> Truth {
        Truth {
            position_enu_m: self.position,
            velocity_enu_m_s: self.velocity,
            enu_from_body: self.enu_from_body(),
            yaw_deg: self.yaw_deg,
            gimbal_pitch_deg: self.gimbal_pitch_deg,
            gimbal_yaw_deg: self.gimbal_yaw_deg,
            armed: self.armed,
            landed: !self.airborne,
            mode: self.mode,
            battery_fraction: self.battery_wh / self.capacity_wh,
            mission_seq: self.mission_seq,
            gnss_bias_enu_m: self.gnss_bias,
        }
    }

    /// Parameters (read-only).
    pub fn params(&self) -> &ParamTable {
        &self.params
    }

    /// Camera triggers raised since the last call.
    pub fn take_triggers(&mut self) -> Vec<TriggerRequest> {
        std::mem::take(&mut self.triggers)
    }

    /// Messages produced since the last call.
    pub fn take_outbox(&mut self) -> Vec<Outgoing> {
        std::mem::take(&mut self.outbox)
    }

    fn send(&mut self, message: MavMessage) {
        self.outbox.push(Outgoing { component: AUTOPILOT_COMPONENT, message });
    }

    fn status_text(&mut self, severity: MavSeverity, text: &str) {
        self.send(MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: text.into(), id: 0, chunk_seq: 0 }));
    }

    /// Body FRD → ENU: yaw about up, then pitch and roll from the tilt.
    fn enu_from_body(&self) -> UnitQuaternion<f64> {
        // NED body rotation (yaw-pitch-roll), then NED → ENU.
        let (roll, pitch) = self.tilt;
        let ned_from_body = UnitQuaternion::from_euler_angles(roll, pitch, self.yaw_deg.to_radians());
        enu_from_ned() * ned_from_body
    }

    fn param(&self, name: &str, default: f64) -> f64 {
        self.params.get(name).unwrap_or(default)
    }

    fn acceptance_radius_m(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.param("NAV_ACC_RAD", 10.0),
            Flavour::Ardupilot => self.param("WPNAV_RADIUS", 200.0) / 100.0,
        }
    }

    /// Vertical acceptance of waypoints: PX4's NAV_MC_ALT_RAD (0.8 m by
    /// default); ArduCopter's waypoint radius is a distance in 3-D, so its
    /// vertical part is the same radius.
    fn vertical_acceptance_m(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.param("NAV_MC_ALT_RAD", 0.8),
            Flavour::Ardupilot => self.acceptance_radius_m(),
        }
    }

    fn climb_rate_m_s(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.param("MPC_Z_VEL_MAX_UP", 3.0),
            Flavour::Ardupilot => self.param("WPNAV_SPEED_UP", 250.0) / 100.0,
        }
    }

    fn descent_rate_m_s(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.param("MPC_Z_VEL_MAX_DN", 1.5),
            Flavour::Ardupilot => self.param("WPNAV_SPEED_DN", 150.0) / 100.0,
        }
    }

    fn accel_m_s2(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.param("MPC_ACC_HOR", 3.0),
            Flavour::Ardupilot => self.param("WPNAV_ACCEL", 250.0) / 100.0,
        }
    }

    // ---------------------------------------------------------------- input

    /// Handles one message from `(system, component)`.
    pub fn on_message(&mut self, now_s: f64, from: (u8, u8), message: &MavMessage) {
        let reply = self.missions.on_message(now_s, from, message);
        for m in reply.messages {
            self.send(m);
        }
        for event in reply.events {
            self.on_mission_event(now_s, event);
        }
        match message {
            MavMessage::HEARTBEAT(h) if from.0 != self.system_id => {
                if matches!(h.mavtype, MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER) {
                    self.last_peer_heartbeat_s = Some(now_s);
                    if self.link_lost {
                        self.link_lost = false;
                        self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Data link regained");
                    }
                }
            }
            MavMessage::COMMAND_LONG(c)
                if c.target_system == self.system_id && matches!(c.target_component, AUTOPILOT_COMPONENT | 0) =>
            {
                let params = [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7];
                self.on_command(now_s, from, c.command, params, false);
            }
            MavMessage::COMMAND_INT(c)
                if c.target_system == self.system_id && matches!(c.target_component, AUTOPILOT_COMPONENT | 0) =>
            {
                // Positions arrive as degrees × 1e7.
                let params = [c.param1, c.param2, c.param3, c.param4, c.x as f32 * 1e-7, c.y as f32 * 1e-7, c.z];
                let exact = Some((f64::from(c.x) * 1e-7, f64::from(c.y) * 1e-7));
                self.on_command_int(now_s, from, c.command, params, exact);
            }
            MavMessage::PARAM_REQUEST_LIST(p) if p.target_system == self.system_id => {
                for index in 0..self.params.len() {
                    if let Some(v) = self.params.value_message(index) {
                        self.send(MavMessage::PARAM_VALUE(v));
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(p) if p.target_system == self.system_id => {
                let index = if p.param_index >= 0 {
                    Some(p.param_index as usize)
                } else {
                    p.param_id.to_str().ok().and_then(|name| self.params.index_of(name.trim_end_matches('\0')))
                };
                if let Some(v) = index.and_then(|i| self.params.value_message(i)) {
                    self.send(MavMessage::PARAM_VALUE(v));
                }
            }
            MavMessage::PARAM_SET(p) if p.target_system == self.system_id => {
                let name = p.param_id.to_str().unwrap_or("").trim_end_matches('\0').to_string();
                match self.params.set(&name, p.param_value) {
                    Ok(index) => {
                        if let Some(v) = self.params.value_message(index) {
                            self.send(MavMessage::PARAM_VALUE(v));
                        }
                    }
                    Err(e) => {
                        // PX4 answers a refused set with the unchanged value.
                        if let Some(v) = self.params.index_of(&name).and_then(|i| self.params.value_message(i)) {
                            self.send(MavMessage::PARAM_VALUE(v));
                        }
                        self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &format!("param set refused: {e}"));
                    }
                }
            }
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                self.send(MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: (now_s * 1e9) as i64,
                    ts1: t.ts1,
                    target_system: from.0,
                    target_component: from.1,
                }));
            }
            _ => {}
        }
    }

    fn on_mission_event(&mut self, now_s: f64, event: MissionEvent) {
        match event {
            MissionEvent::MissionReplaced => {
                self.mission_seq = if self.flavour == Flavour::Ardupilot { 1 } else { 0 };
                self.mission_state = MissionState::MISSION_STATE_NOT_STARTED;
                self.phase = Phase::Travel;
                if let Some(reason) = self.infeasible() {
                    self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, &format!("Mission rejected: {reason}"));
                }
                if let Some(distance_m) = self.first_waypoint_too_far() {
                    // Current PX4 only warns about MIS_DIST_1WP (older releases refused).
                    self.status_text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("First waypoint too far away: {distance_m:.0} m"),
                    );
                }
                let _ = now_s;
            }
            MissionEvent::MissionCleared => {
                self.mission_seq = 0;
                self.mission_state = MissionState::MISSION_STATE_NO_MISSION;
                if self.mode == Mode::Mission {
                    self.enter(now_s, Mode::Hold);
                }
            }
            MissionEvent::CurrentSet(seq) => {
                self.mission_seq = seq;
                self.phase = Phase::Travel;
                self.send_mission_current();
            }
            MissionEvent::FenceChanged => {}
        }
    }

    /// PX4's feasibility checks: why the stored mission cannot be flown, if it cannot.
    fn infeasible(&self) -> Option<String> {
        let mission = self.missions.mission();
        let first_nav = mission
            .iter()
            .skip(if self.flavour == Flavour::Ardupilot { 1 } else { 0 })
            .find(|i| is_positional(i.command));
        if self.flavour == Flavour::Px4 && !self.airborne {
            match first_nav {
                Some(i) if i.command == MavCmd::MAV_CMD_NAV_TAKEOFF => {
                    if f64::from(i.z) < self.acceptance_radius_m().min(2.0) + 1.0 && i.frame as u8 == 3 {
                        return Some("takeoff altitude too low".to_string());
                    }
                }
                Some(_) => return Some("takeoff must be the first item".to_string()),
                None => return Some("no position items".to_string()),
            }
        }
        let home = Vector3::zeros();
        if !self.inside_fence(&home) {
            return Some("geofence does not contain home".to_string());
        }
        None
    }

    /// Horizontal distance from home to the first positional item, when it
    /// exceeds MIS_DIST_1WP (PX4 only; 0 disables the check).
    fn first_waypoint_too_far(&self) -> Option<f64> {
        if self.flavour != Flavour::Px4 {
            return None;
        }
        let limit = self.param("MIS_DIST_1WP", 0.0);
        let first = self
            .missions
            .mission()
            .iter()
            .find(|i| is_positional(i.command) && i.command != MavCmd::MAV_CMD_NAV_TAKEOFF)?;
        let distance_m = self.item_position(first).xy().norm();
        (limit > 0.0 && distance_m > limit).then_some(distance_m)
    }

    fn inside_fence(&self, p: &Vector3<f64>) -> bool {
        let fence = self.missions.fence();
        let mut polygon: Vec<Vector3<f64>> = Vec::new();
        for item in fence {
            let point = self.frame.to_enu(&Geodetic {
                lat_deg: f64::from(item.x) * 1e-7,
                lon_deg: f64::from(item.y) * 1e-7,
                alt_amsl_m: self.home_geo.alt_amsl_m,
            });
            match item.command {
                MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if (p - point).xy().norm() > f64::from(item.param1) => {
                    return false;
                }
                MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION => polygon.push(point),
                _ => {}
            }
        }
        if polygon.len() >= 3 && !point_in_polygon(p, &polygon) {
            return false;
        }
        if self.flavour == Flavour::Px4 {
            let max_h = self.param("GF_MAX_HOR_DIST", 0.0);
            let max_v = self.param("GF_MAX_VER_DIST", 0.0);
            if (max_h > 0.0 && p.xy().norm() > max_h) || (max_v > 0.0 && p.z > max_v) {
                return false;
            }
        }
        true
    }

    fn ack(&mut self, to: (u8, u8), command: MavCmd, result: MavResult, progress: u8) {
        self.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress,
            result_param2: 0,
            target_system: to.0,
            target_component: to.1,
        }));
    }

    fn on_command_int(
        &mut self,
        now_s: f64,
        from: (u8, u8),
        command: MavCmd,
        params: [f32; 7],
        exact: Option<(f64, f64)>,
    ) {
        // Same handling as COMMAND_LONG, but positions keep their full precision.
        self.exact_position = exact;
        self.on_command(now_s, from, command, params, true);
        self.exact_position = None;
    }

    fn on_command(&mut self, now_s: f64, from: (u8, u8), command: MavCmd, p: [f32; 7], _int: bool) {
        let id = command as u16;
        let faults: &CommandFaults = &self.config.command_faults;
        if faults.denied.contains(&id) {
            self.ack(from, command, MavResult::MAV_RESULT_DENIED, 0);
            return;
        }
        if faults.temporarily_rejected.contains(&id) {
            let limit = faults.temporarily_rejected_times;
            let count = self.rejections.entry(id).or_insert(0);
            if *count < limit {
                *count += 1;
                self.ack(from, command, MavResult::MAV_RESULT_TEMPORARILY_REJECTED, 0);
                return;
            }
        }
        use MavCmd::*;
        let result = match command {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (p[1] - 21196.0).abs() < 0.5;
                if p[0] > 0.5 { self.arm(now_s, force) } else { self.disarm(force) }
            }
            MAV_CMD_NAV_TAKEOFF => {
                if !self.armed {
                    MavResult::MAV_RESULT_DENIED
                } else {
                    // PX4 takes an AMSL altitude; NaN means MIS_TAKEOFF_ALT.
                    let alt = if p[6].is_finite() {
                        f64::from(p[6]) - self.home_geo.alt_amsl_m
                    } else {
                        self.param("MIS_TAKEOFF_ALT", 2.5)
                    };
                    self.target = Some(Vector3::new(self.position.x, self.position.y, alt.max(1.0)));
                    self.enter(now_s, Mode::Takeoff);
                    self.takeoff_ack_to = Some((from.0, from.1, command));
                    MavResult::MAV_RESULT_IN_PROGRESS
                }
            }
            MAV_CMD_MISSION_START => {
                if !self.missions.mission_ready(now_s) || self.infeasible().is_some() {
                    self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, "Mission start denied: no valid mission");
                    MavResult::MAV_RESULT_DENIED
                } else if !self.armed {
                    MavResult::MAV_RESULT_DENIED
                } else {
                    let first = p[0] as i64;
                    if first > 0 && (first as usize) < self.missions.mission().len() {
                        self.mission_seq = first as u16;
                    }
                    self.enter(now_s, Mode::Mission);
                    MavResult::MAV_RESULT_ACCEPTED
                }
            }
            MAV_CMD_DO_SET_MODE => match modes::from_command(self.flavour, p[1], p[2]) {
                Some(Mode::Mission) if !self.missions.mission_ready(now_s) => MavResult::MAV_RESULT_DENIED,
                Some(mode) => {
                    self.enter(now_s, mode);
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_UNSUPPORTED,
            },
            MAV_CMD_NAV_RETURN_TO_LAUNCH => self.if_flying(now_s, Mode::ReturnToLaunch),
            MAV_CMD_NAV_LAND => self.if_flying(now_s, Mode::Land),
            MAV_CMD_DO_REPOSITION => {
                if !self.airborne {
                    MavResult::MAV_RESULT_DENIED
                } else {
                    let (lat, lon) = self.exact_position.unwrap_or((f64::from(p[4]), f64::from(p[5])));
                    let target =
                        self.frame.to_enu(&Geodetic { lat_deg: lat, lon_deg: lon, alt_amsl_m: f64::from(p[6]) });
                    if p[0] > 0.0 {
                        self.speed_m_s = f64::from(p[0]);
                    }
                    self.enter(now_s, Mode::Hold);
                    self.target = Some(target);
                    self.target_yaw_deg = p[3].is_finite().then(|| f64::from(p[3]));
                    MavResult::MAV_RESULT_ACCEPTED
                }
            }
            MAV_CMD_DO_SET_ROI_LOCATION => {
                let (lat, lon) = self.exact_position.unwrap_or((f64::from(p[4]), f64::from(p[5])));
                self.roi =
                    Some(self.frame.to_enu(&Geodetic { lat_deg: lat, lon_deg: lon, alt_amsl_m: f64::from(p[6]) }));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_DO_SET_ROI_NONE => {
                self.roi = None;
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW => {
                self.set_gimbal(p[0], p[1]);
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_DO_MOUNT_CONTROL => {
                self.set_gimbal(p[0], p[2]);
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_DO_CHANGE_SPEED => {
                if p[1] > 0.0 {
                    self.speed_m_s = f64::from(p[1]);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_DO_SET_MISSION_CURRENT => {
                let seq = p[0] as i64;
                if seq >= 0 && (seq as usize) < self.missions.mission().len() {
                    self.mission_seq = seq as u16;
                    self.phase = Phase::Travel;
                    self.send_mission_current();
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                let interval_us = p[1];
                if interval_us < -0.5 {
                    self.intervals_s.insert(id, f64::INFINITY);
                } else if interval_us.abs() < 0.5 {
                    let default =
                        default_rates(self.flavour).into_iter().find(|(m, _)| *m == id).map(|(_, hz)| 1.0 / hz);
                    self.intervals_s.insert(id, default.unwrap_or(f64::INFINITY));
                } else {
                    self.intervals_s.insert(id, f64::from(interval_us) / 1e6);
                }
                self.next_due_s.remove(&id);
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0] as u32;
                match self.message_by_id(now_s, id) {
                    Some(m) => {
                        self.send(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MAV_CMD_IMAGE_START_CAPTURE | MAV_CMD_DO_DIGICAM_CONTROL => {
                // Addressed to the autopilot: forward to the camera, as PX4 does.
                self.triggers.push(TriggerRequest { at_s: now_s, sequence: (p[3] > 0.0).then_some(p[3] as u32) });
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.ack(from, command, result, 0);
    }

    fn if_flying(&mut self, now_s: f64, mode: Mode) -> MavResult {
        if self.airborne {
            self.enter(now_s, mode);
            MavResult::MAV_RESULT_ACCEPTED
        } else {
            MavResult::MAV_RESULT_DENIED
        }
    }

    fn set_gimbal(&mut self, pitch_deg: f32, yaw_deg: f32) {
        if pitch_deg.is_finite() {
            self.gimbal_pitch_deg = f64::from(pitch_deg).clamp(-90.0, 30.0);
        }
        if yaw_deg.is_finite() {
            self.gimbal_yaw_deg = f64::from(yaw_deg).clamp(-180.0, 180.0);
        }
    }

    fn arm(&mut self, now_s: f64, force: bool) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force {
            if self.battery_wh / self.capacity_wh < self.param("BAT_CRIT_THR", 0.07) {
                self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, "Preflight Fail: battery critically low");
                return MavResult::MAV_RESULT_DENIED;
            }
            if !self.missions.mission().is_empty()
                && let Some(reason) = self.infeasible()
            {
                self.status_text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("Preflight Fail: mission invalid: {reason}"),
                );
                return MavResult::MAV_RESULT_DENIED;
            }
        }
        self.armed = true;
        self.armed_at_s = now_s;
        self.landed_at_s = None;
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self, force: bool) -> MavResult {
        if self.airborne && !force {
            return MavResult::MAV_RESULT_DENIED;
        }
        self.armed = false;
        self.airborne = false;
        self.velocity = Vector3::zeros();
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn enter(&mut self, now_s: f64, mode: Mode) {
        if mode == Mode::Mission {
            self.mission_state = MissionState::MISSION_STATE_ACTIVE;
            self.phase = Phase::Travel;
            if self.flavour == Flavour::Ardupilot && self.mission_seq == 0 {
                self.mission_seq = 1;
            }
        } else if self.mode == Mode::Mission && self.mission_state == MissionState::MISSION_STATE_ACTIVE {
            self.mission_state = MissionState::MISSION_STATE_PAUSED;
        }
        if mode == Mode::Hold {
            self.target = Some(self.position);
            self.target_yaw_deg = None;
        }
        if mode == Mode::ReturnToLaunch {
            self.rtl_stage = RtlStage::Climb;
        }
        if mode == Mode::Land {
            self.target = Some(Vector3::new(self.position.x, self.position.y, 0.0));
        }
        self.mode = mode;
        let _ = now_s;
    }

    // ---------------------------------------------------------------- time

    /// Advances the simulation to `now_s` and produces due telemetry.
    pub fn step(&mut self, now_s: f64) {
        let dt = (now_s - self.last_step_s).clamp(0.0, 0.1);
        self.last_step_s = now_s;
        let reply = self.missions.on_tick(now_s);
        for m in reply.messages {
            self.send(m);
        }
        if self.armed && self.mode == Mode::Mission {
            self.navigate_mission(now_s);
        }
        self.guide(now_s, dt);
        self.integrate(now_s, dt);
        self.drain_battery(now_s, dt);
        self.failsafes(now_s);
        self.update_gnss_bias(dt);
        self.telemetry(now_s);
    }

    /// Executes mission items: positional ones set the target, the rest run at once.
    fn navigate_mission(&mut self, now_s: f64) {
        let mission = self.missions.mission().to_vec();
        loop {
            let Some(item) = mission.get(usize::from(self.mission_seq)).cloned() else {
                self.mission_state = MissionState::MISSION_STATE_COMPLETE;
                self.enter(now_s, Mode::Hold);
                self.send_mission_current();
                return;
            };
            if !is_positional(item.command) && item.command != MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH {
                self.run_do_item(now_s, &item);
                self.mission_seq += 1;
                self.send_mission_current();
                continue;
            }
            match item.command {
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                    self.enter(now_s, Mode::ReturnToLaunch);
                    return;
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    let mut target = self.item_position(&item);
                    target.z = self.position.z;
                    if (target - self.position).xy().norm() < 0.5 {
                        self.enter(now_s, Mode::Land);
                        self.send(MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA {
                            seq: self.mission_seq,
                        }));
                        return;
                    }
                    self.target = Some(target);
                    return;
                }
                _ => {}
            }
            let mut target = self.item_position(&item);
            if item.command == MavCmd::MAV_CMD_NAV_TAKEOFF {
                target.x = self.position.x;
                target.y = self.position.y;
                if !self.airborne {
                    self.airborne = true;
                }
            }
            self.target = Some(target);
            self.corner_speed_m_s = self.corner_speed(&mission, target);
            let item_yaw = item.param4;
            if item.command == MavCmd::MAV_CMD_NAV_WAYPOINT && self.flavour == Flavour::Px4 && item_yaw.is_finite() {
                self.target_yaw_deg = Some(f64::from(item_yaw));
            } else if self.flavour == Flavour::Px4 || item.command == MavCmd::MAV_CMD_NAV_TAKEOFF {
                self.target_yaw_deg = None;
            }
            let horizontal = (target - self.position).xy().norm();
            let vertical = (target.z - self.position.z).abs();
            let acceptance =
                if item.command == MavCmd::MAV_CMD_NAV_WAYPOINT && item.param2 > 0.0 && self.flavour == Flavour::Px4 {
                    f64::from(item.param2)
                } else if item.command == MavCmd::MAV_CMD_NAV_TAKEOFF {
                    f64::INFINITY
                } else {
                    self.acceptance_radius_m()
                };
            match self.phase {
                Phase::Travel => {
                    if horizontal <= acceptance
                        && vertical
                            <= self.vertical_acceptance_m().min(if item.command == MavCmd::MAV_CMD_NAV_TAKEOFF {
                                0.5
                            } else {
                                1.0
                            })
                    {
                        self.phase = Phase::Yaw;
                    } else {
                        return;
                    }
                }
                Phase::Yaw => {}
                Phase::Hold(until) => {
                    if now_s < until {
                        return;
                    }
                    self.complete_nav_item(now_s, &mission);
                    continue;
                }
            }
            if self.phase == Phase::Yaw {
                let yaw_ok = match self.target_yaw_deg {
                    Some(yaw) if self.flavour == Flavour::Px4 => {
                        angle_error_deg(yaw, self.yaw_deg).abs() < self.param("MIS_YAW_ERR", 12.0)
                    }
                    _ => true,
                };
                if !yaw_ok {
                    return;
                }
                let hold_s = f64::from(item.param1).max(0.0);
                if hold_s > 0.0 && item.command == MavCmd::MAV_CMD_NAV_WAYPOINT {
                    self.phase = Phase::Hold(now_s + hold_s);
                    return;
                }
                self.complete_nav_item(now_s, &mission);
            }
        }
    }

    /// PX4's trajectory generator slows for the turn at a waypoint: little
    /// for a gentle turn, to a stop for a right angle or more. Modelled as
    /// `cruise × cos(turn)⁴` (zero beyond 90°), which matches the SITL
    /// recording's 45° turns at about 1.3 m/s.
    fn corner_speed(&self, mission: &[MISSION_ITEM_INT_DATA], target: Vector3<f64>) -> f64 {
        let next = mission
            .iter()
            .skip(usize::from(self.mission_seq) + 1)
            .find(|i| is_positional(i.command) && i.command == MavCmd::MAV_CMD_NAV_WAYPOINT);
        let Some(next) = next else {
            return 0.0;
        };
        let incoming = (target - self.position).xy();
        let outgoing = (self.item_position(next) - target).xy();
        if incoming.norm() < 1e-3 || outgoing.norm() < 1e-3 {
            return 0.0;
        }
        let cos_turn = incoming.normalize().dot(&outgoing.normalize());
        self.speed_m_s * cos_turn.max(0.0).powi(4)
    }

    /// After a navigation item: run the do-items that follow it, report,
    /// and move on (PX4 reports the last of those do-items as reached).
    fn complete_nav_item(&mut self, now_s: f64, mission: &[MISSION_ITEM_INT_DATA]) {
        let mut reached = self.mission_seq;
        let mut next = usize::from(self.mission_seq) + 1;
        while let Some(item) = mission.get(next) {
            if is_positional(item.command) {
                break;
            }
            if self.flavour == Flavour::Px4 {
                reached = next as u16;
            }
            if item.command == MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH {
                // PX4 counts a following RTL as reached with the waypoint and makes it current.
                break;
            }
            self.run_do_item(now_s, item);
            next += 1;
        }
        self.send(MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq: reached }));
        self.mission_seq = next as u16;
        self.phase = Phase::Travel;
        self.send_mission_current();
    }

    fn run_do_item(&mut self, now_s: f64, item: &MISSION_ITEM_INT_DATA) {
        use MavCmd::*;
        match item.command {
            MAV_CMD_DO_CHANGE_SPEED if item.param2 > 0.0 => self.speed_m_s = f64::from(item.param2),
            MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW => self.set_gimbal(item.param1, item.param2),
            MAV_CMD_DO_MOUNT_CONTROL => self.set_gimbal(item.param1, item.param3),
            MAV_CMD_IMAGE_START_CAPTURE => self
                .triggers
                .push(TriggerRequest { at_s: now_s, sequence: (item.param4 > 0.0).then_some(item.param4 as u32) }),
            MAV_CMD_DO_DIGICAM_CONTROL if item.x == 1 => {
                // param 5 (x in a mission-frame item) = 1: shoot.
                self.triggers.push(TriggerRequest { at_s: now_s, sequence: None })
            }
            MAV_CMD_CONDITION_YAW => self.target_yaw_deg = Some(f64::from(item.param1)),
            MAV_CMD_DO_SET_ROI_LOCATION => self.roi = Some(self.item_position(item)),
            MAV_CMD_DO_SET_ROI_NONE => self.roi = None,
            _ => {}
        }
    }

    fn item_position(&self, item: &MISSION_ITEM_INT_DATA) -> Vector3<f64> {
        let relative = matches!(item.frame as u8, 3 | 6);
        let alt_amsl = if relative { self.home_geo.alt_amsl_m + f64::from(item.z) } else { f64::from(item.z) };
        self.frame.to_enu(&Geodetic {
            lat_deg: f64::from(item.x) * 1e-7,
            lon_deg: f64::from(item.y) * 1e-7,
            alt_amsl_m: alt_amsl,
        })
    }

    /// Sets the target for the current mode (other than the mission).
    fn guide(&mut self, now_s: f64, _dt: f64) {
        if !self.armed {
            return;
        }
        match self.mode {
            Mode::Takeoff => {
                self.airborne = true;
                if let Some(t) = self.target
                    && (t.z - self.position.z).abs() < 0.3
                {
                    if let Some((s, c, command)) = self.takeoff_ack_to.take() {
                        self.ack((s, c), command, MavResult::MAV_RESULT_ACCEPTED, 100);
                    }
                    self.enter(now_s, Mode::Hold);
                }
            }
            Mode::ReturnToLaunch => {
                let distance = self.position.xy().norm();
                let return_alt = match self.flavour {
                    // PX4's return cone: close to home the return altitude
                    // shrinks to distance / tan(RTL_CONE_ANG), but never below
                    // RTL_DESCEND_ALT.
                    Flavour::Px4 => {
                        let ceiling = self.param("RTL_RETURN_ALT", 60.0);
                        let cone_deg = self.param("RTL_CONE_ANG", 45.0);
                        let cone = if cone_deg > 0.0 { distance / cone_deg.to_radians().tan() } else { ceiling };
                        cone.max(self.param("RTL_DESCEND_ALT", 30.0)).min(ceiling)
                    }
                    Flavour::Ardupilot => self.param("RTL_ALT", 1500.0) / 100.0,
                };
                match self.rtl_stage {
                    RtlStage::Climb => {
                        let alt = if distance < 5.0 { self.position.z } else { self.position.z.max(return_alt) };
                        self.target = Some(Vector3::new(self.position.x, self.position.y, alt));
                        if (alt - self.position.z).abs() < 0.3 {
                            self.rtl_stage = RtlStage::Return;
                        }
                    }
                    RtlStage::Return => {
                        self.target = Some(Vector3::new(0.0, 0.0, self.position.z));
                        self.target_yaw_deg = None;
                        if distance < 0.5 {
                            self.rtl_stage = RtlStage::Descend;
                        }
                    }
                    RtlStage::Descend => {
                        // PX4 lands inside RTL: the mode stays AUTO.RTL until touchdown.
                        self.target = Some(Vector3::new(0.0, 0.0, 0.0));
                    }
                }
            }
            Mode::Land | Mode::Hold | Mode::Mission => {}
        }
    }

    /// Kinematics: accelerate toward the target up to the speed limits,
    /// braking to arrive; turn toward the heading at the yaw-rate limit.
    fn integrate(&mut self, now_s: f64, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        if !self.armed || !self.airborne {
            self.velocity = Vector3::zeros();
            self.tilt = (0.0, 0.0);
            return;
        }
        let target = self.target.unwrap_or(self.position);
        let to_target = target - self.position;
        // Jerk-limited trajectories (PX4's MPC_JERK_AUTO) average about half
        // the peak acceleration.
        let accel = self.accel_m_s2() / 2.0;
        let horizontal = to_target.xy();
        let distance = horizontal.norm();
        let speed = self.speed_m_s.min(if self.flavour == Flavour::Px4 { 12.0 } else { 20.0 });
        let corner = if self.mode == Mode::Mission { self.corner_speed_m_s.min(speed) } else { 0.0 };
        let approach = (corner * corner + 2.0 * accel * distance).sqrt();
        let desired_h = if distance > 1e-3 { horizontal / distance * speed.min(approach) } else { horizontal * 0.0 };
        let landing =
            self.mode == Mode::Land || (self.mode == Mode::ReturnToLaunch && self.rtl_stage == RtlStage::Descend);
        let desired_v = if landing {
            let slow = if self.position.z < 3.0 { self.param("MPC_LAND_SPEED", 0.7) } else { self.descent_rate_m_s() };
            -slow
        } else if to_target.z >= 0.0 {
            self.climb_rate_m_s().min((2.0 * 2.0 * to_target.z).sqrt())
        } else {
            -self.descent_rate_m_s().min((2.0 * 2.0 * -to_target.z).sqrt())
        };
        let desired = Vector3::new(desired_h.x, desired_h.y, desired_v);
        let change = desired - self.velocity;
        let max_change = accel * dt;
        let applied = if change.xy().norm() > max_change { change.xy().normalize() * max_change } else { change.xy() };
        let vertical_change = change.z.clamp(-4.0 * dt, 4.0 * dt);
        let acceleration = Vector3::new(applied.x, applied.y, vertical_change) / dt;
        self.velocity += Vector3::new(applied.x, applied.y, vertical_change);
        self.position += self.velocity * dt;

        // Heading: the item's or ROI's, else toward the target while moving.
        let wanted_yaw = if let Some(roi) = self.roi {
            let d = roi - self.position;
            (d.xy().norm() > 0.5).then(|| d.x.atan2(d.y).to_degrees())
        } else if let Some(yaw) = self.target_yaw_deg {
            Some(yaw)
        } else if distance > 2.0 && self.mode != Mode::Land {
            Some(horizontal.x.atan2(horizontal.y).to_degrees())
        } else {
            None
        };
        if let Some(wanted) = wanted_yaw {
            let rate = match self.flavour {
                Flavour::Px4 => self.param("MPC_YAWRAUTO_MAX", 45.0),
                Flavour::Ardupilot => 60.0,
            };
            let error = angle_error_deg(wanted, self.yaw_deg);
            let turn = error.clamp(-rate * dt, rate * dt);
            self.yaw_deg = (self.yaw_deg + turn).rem_euclid(360.0);
        }
        // Tilt from horizontal acceleration, in the body frame (forward, right).
        let yaw = self.yaw_deg.to_radians();
        let forward = Vector3::new(yaw.sin(), yaw.cos(), 0.0);
        let right = Vector3::new(yaw.cos(), -yaw.sin(), 0.0);
        let a_forward = acceleration.dot(&forward);
        let a_right = acceleration.dot(&right);
        self.tilt = ((a_right / G).atan(), -(a_forward / G).atan());

        if self.position.z <= 0.0 && (landing || self.velocity.z < 0.0) {
            self.position.z = 0.0;
            self.velocity = Vector3::zeros();
            self.tilt = (0.0, 0.0);
            if self.airborne && landing {
                self.airborne = false;
                self.landed_at_s = Some(now_s);
                if self.mission_state == MissionState::MISSION_STATE_ACTIVE {
                    self.mission_state = MissionState::MISSION_STATE_COMPLETE;
                }
                self.mode = Mode::Hold;
                self.target = None;
            }
        }
    }

    fn drain_battery(&mut self, now_s: f64, dt: f64) {
        let b = self.config.battery;
        let power_w = if self.airborne {
            b.flight_power_w
        } else if self.armed {
            b.idle_power_w
        } else {
            1.0
        };
        self.battery_wh = (self.battery_wh - power_w * dt / 3600.0).max(0.0);
        // Auto-disarm: after landing, and after arming without taking off.
        if self.armed && !self.airborne {
            let since_land = self.landed_at_s.map(|t| now_s - t);
            let land_limit = self.param(if self.flavour == Flavour::Px4 { "COM_DISARM_LAND" } else { "__" }, 2.0);
            let preflight_limit = self.param("COM_DISARM_PRFLT", 10.0);
            let landed_expired = since_land.is_some_and(|s| s >= land_limit);
            let preflight_expired =
                since_land.is_none() && now_s - self.armed_at_s >= preflight_limit && self.mode != Mode::Takeoff;
            if landed_expired || preflight_expired {
                self.armed = false;
                self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Disarmed by auto disarm");
            }
        }
    }

    fn failsafes(&mut self, now_s: f64) {
        let fraction = self.battery_wh / self.capacity_wh;
        let low = self.param("BAT_LOW_THR", 0.15);
        let critical = self.param("BAT_CRIT_THR", 0.07);
        let emergency = self.param("BAT_EMERGEN_THR", 0.05);
        let action = self.param("COM_LOW_BAT_ACT", 0.0) as i32;
        if fraction < low && self.battery_warned < 1 {
            self.battery_warned = 1;
            self.status_text(MavSeverity::MAV_SEVERITY_WARNING, "Low battery level");
        }
        if fraction < critical && self.battery_warned < 2 {
            self.battery_warned = 2;
            self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, "Critical battery level");
            if self.airborne && matches!(action, 2 | 3) {
                self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, "Failsafe activated: return to launch");
                self.enter(now_s, Mode::ReturnToLaunch);
            }
        }
        if fraction < emergency && self.battery_warned < 3 {
            self.battery_warned = 3;
            self.status_text(MavSeverity::MAV_SEVERITY_EMERGENCY, "Emergency battery level: landing");
            if self.airborne && action != 0 {
                self.enter(now_s, Mode::Land);
            }
        }
        // Data link loss.
        let dll_action = self.param("NAV_DLL_ACT", 0.0) as i32;
        let timeout = self.param("COM_DL_LOSS_T", 10.0);
        if let Some(last) = self.last_peer_heartbeat_s
            && !self.link_lost
            && now_s - last > timeout
        {
            self.link_lost = true;
            self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, "Connection to ground station lost");
            if self.airborne {
                match dll_action {
                    1 => self.enter(now_s, Mode::Hold),
                    2 => self.enter(now_s, Mode::ReturnToLaunch),
                    3 => self.enter(now_s, Mode::Land),
                    _ => {}
                }
            }
        }
        // Geofence.
        let inside = self.inside_fence(&self.position);
        if !inside && !self.fence_breached && self.airborne {
            self.fence_breached = true;
            self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, "Geofence breached");
            let gf_action = match self.flavour {
                Flavour::Px4 => self.param("GF_ACTION", 2.0) as i32,
                Flavour::Ardupilot => {
                    if self.param("FENCE_ENABLE", 0.0) > 0.0 {
                        3
                    } else {
                        0
                    }
                }
            };
            match gf_action {
                2 => self.enter(now_s, Mode::Hold),
                3 => self.enter(now_s, Mode::ReturnToLaunch),
                5 => self.enter(now_s, Mode::Land),
                _ => {}
            }
        } else if inside {
            self.fence_breached = false;
        }
    }

    fn update_gnss_bias(&mut self, dt: f64) {
        let model = self.config.gnss;
        if model.bias_m <= 0.0 || model.bias_time_s <= 0.0 || dt <= 0.0 {
            return;
        }
        let decay = dt / model.bias_time_s;
        let drive = model.bias_m * (2.0 * decay).sqrt();
        for i in 0..3 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            self.gnss_bias[i] += -self.gnss_bias[i] * decay + drive * n;
        }
    }

    /// The position as the estimator reports it: truth + bias + white noise.
    fn estimated_position(&mut self) -> Vector3<f64> {
        let model = self.config.gnss;
        let mut noise = Vector3::zeros();
        for i in 0..3 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            noise[i] = n * if i < 2 { model.noise_horizontal_m } else { model.noise_vertical_m };
        }
        self.position + self.gnss_bias + noise
    }

    fn estimated_attitude(&mut self) -> UnitQuaternion<f64> {
        let sigma = self.config.gnss.attitude_noise_deg.to_radians();
        let mut e = [0.0; 3];
        for v in &mut e {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            *v = n * sigma;
        }
        let (roll, pitch) = self.tilt;
        UnitQuaternion::from_euler_angles(roll + e[0], pitch + e[1], self.yaw_deg.to_radians() + e[2])
    }

    // ---------------------------------------------------------------- output

    fn telemetry(&mut self, now_s: f64) {
        let heartbeat_gap = self.config.command_faults.heartbeat_gaps_s.iter().any(|[a, b]| (*a..*b).contains(&now_s));
        let ids: Vec<(u32, f64)> = self.intervals_s.iter().map(|(k, v)| (*k, *v)).collect();
        for (id, interval) in ids {
            if !interval.is_finite() {
                continue;
            }
            let due = self.next_due_s.get(&id).copied().unwrap_or(0.0);
            if now_s < due {
                continue;
            }
            self.next_due_s.insert(id, if now_s - due > interval { now_s + interval } else { due + interval });
            if id == HEARTBEAT_DATA::ID && heartbeat_gap {
                continue;
            }
            if id == TIMESYNC_DATA::ID {
                // PX4 asks its peer for time sync; answers are not needed by the simulator.
                self.send(MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: 0,
                    ts1: (now_s * 1e9) as i64,
                    target_system: 0,
                    target_component: 0,
                }));
                continue;
            }
            if let Some(m) = self.message_by_id(now_s, id) {
                self.send(m);
            }
        }
    }

    fn send_mission_current(&mut self) {
        if let Some(m) = self.message_by_id(self.last_step_s, MISSION_CURRENT_DATA::ID) {
            self.send(m);
        }
    }

    /// The current value of a telemetry message, for streams and REQUEST_MESSAGE.
    pub fn message_by_id(&mut self, now_s: f64, id: u32) -> Option<MavMessage> {
        let time_boot_ms = (now_s * 1e3) as u32;
        let message = match id {
            HEARTBEAT_DATA::ID => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: modes::custom_mode(self.flavour, self.mode),
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: match self.flavour {
                    Flavour::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                    Flavour::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                },
                base_mode: MavModeFlag::from_bits_truncate(modes::base_mode(self.flavour, self.armed)),
                system_status: if self.armed { MavState::MAV_STATE_ACTIVE } else { MavState::MAV_STATE_STANDBY },
                mavlink_version: 3,
            }),
            ATTITUDE_DATA::ID => {
                let q = self.estimated_attitude();
                let (roll, pitch, yaw) = q.euler_angles();
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms,
                    roll: roll as f32,
                    pitch: pitch as f32,
                    yaw: wrap_pi(yaw) as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: 0.0,
                })
            }
            ATTITUDE_QUATERNION_DATA::ID => {
                let q = self.estimated_attitude();
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: 0.0,
                    repr_offset_q: [0.0; 4],
                })
            }
            GLOBAL_POSITION_INT_DATA::ID => {
                let p = self.estimated_position();
                let g = self.frame.to_geodetic(&p);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: (g.lat_deg * 1e7).round() as i32,
                    lon: (g.lon_deg * 1e7).round() as i32,
                    alt: (g.alt_amsl_m * 1e3).round() as i32,
                    relative_alt: (p.z * 1e3).round() as i32,
                    vx: (self.velocity.y * 100.0).round() as i16,
                    vy: (self.velocity.x * 100.0).round() as i16,
                    vz: (-self.velocity.z * 100.0).round() as i16,
                    hdg: ((self.yaw_deg.rem_euclid(360.0)) * 100.0).round() as u16,
                })
            }
            LOCAL_POSITION_NED_DATA::ID => {
                let p = self.estimated_position();
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms,
                    x: p.y as f32,
                    y: p.x as f32,
                    z: -p.z as f32,
                    vx: self.velocity.y as f32,
                    vy: self.velocity.x as f32,
                    vz: -self.velocity.z as f32,
                })
            }
            GPS_RAW_INT_DATA::ID => {
                let p = self.estimated_position();
                let g = self.frame.to_geodetic(&p);
                let model = self.config.gnss;
                let h_acc_m = (model.noise_horizontal_m.powi(2) + model.bias_m.powi(2)).sqrt();
                let v_acc_m = (model.noise_vertical_m.powi(2) + model.bias_m.powi(2)).sqrt();
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: (now_s * 1e6) as u64,
                    lat: (g.lat_deg * 1e7).round() as i32,
                    lon: (g.lon_deg * 1e7).round() as i32,
                    alt: (g.alt_amsl_m * 1e3).round() as i32,
                    eph: (h_acc_m * 100.0).max(1.0) as u16,
                    epv: (v_acc_m * 100.0).max(1.0) as u16,
                    vel: (self.velocity.xy().norm() * 100.0) as u16,
                    cog: (self.velocity.x.atan2(self.velocity.y).to_degrees().rem_euclid(360.0) * 100.0) as u16,
                    fix_type: if h_acc_m < 0.05 {
                        GpsFixType::GPS_FIX_TYPE_RTK_FIXED
                    } else {
                        GpsFixType::GPS_FIX_TYPE_3D_FIX
                    },
                    satellites_visible: 16,
                    alt_ellipsoid: (g.alt_amsl_m * 1e3).round() as i32,
                    h_acc: (h_acc_m * 1e3) as u32,
                    v_acc: (v_acc_m * 1e3) as u32,
                    vel_acc: 50,
                    hdg_acc: 0,
                    yaw: 0,
                })
            }
            SYS_STATUS_DATA::ID => MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                voltage_battery: (self.battery_voltage_v() * 1e3) as u16,
                current_battery: (self.current_a() * 100.0) as i16,
                battery_remaining: (self.battery_wh / self.capacity_wh * 100.0).round() as i8,
                load: 300,
                ..SYS_STATUS_DATA::default()
            }),
            BATTERY_STATUS_DATA::ID => {
                let mut voltages = [u16::MAX; 10];
                voltages[0] = (self.battery_voltage_v() * 1e3) as u16;
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: ((self.capacity_wh - self.battery_wh) / 14.8 * 1000.0) as i32,
                    energy_consumed: ((self.capacity_wh - self.battery_wh) * 3600.0 / 100.0) as i32,
                    temperature: 2500,
                    voltages,
                    current_battery: (self.current_a() * 100.0) as i16,
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: (self.battery_wh / self.capacity_wh * 100.0).round() as i8,
                    time_remaining: (self.battery_wh / self.config.battery.flight_power_w * 3600.0) as i32,
                    ..BATTERY_STATUS_DATA::default()
                })
            }
            EXTENDED_SYS_STATE_DATA::ID => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: if !self.airborne {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                } else if self.mode == Mode::Takeoff {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                } else if self.mode == Mode::Land {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                } else {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                },
            }),
            HOME_POSITION_DATA::ID => MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: (self.home_geo.lat_deg * 1e7).round() as i32,
                longitude: (self.home_geo.lon_deg * 1e7).round() as i32,
                altitude: (self.home_geo.alt_amsl_m * 1e3).round() as i32,
                q: [1.0, 0.0, 0.0, 0.0],
                time_usec: (now_s * 1e6) as u64,
                ..HOME_POSITION_DATA::default()
            }),
            SYSTEM_TIME_DATA::ID => {
                MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA { time_unix_usec: self.utc_us(now_s), time_boot_ms })
            }
            MISSION_CURRENT_DATA::ID => MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                seq: self.mission_seq,
                total: if self.missions.mission_ready(now_s) { self.missions.mission().len() as u16 } else { u16::MAX },
                mission_state: self.mission_state,
                mission_mode: u8::from(self.mode == Mode::Mission),
                mission_id: self.missions.mission_id(),
                fence_id: 0,
                rally_points_id: 0,
            }),
            VFR_HUD_DATA::ID => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: self.velocity.xy().norm() as f32,
                groundspeed: self.velocity.xy().norm() as f32,
                alt: (self.home_geo.alt_amsl_m + self.position.z) as f32,
                climb: self.velocity.z as f32,
                heading: self.yaw_deg.round() as i16,
                throttle: if self.airborne { 50 } else { 0 },
            }),
            GIMBAL_DEVICE_ATTITUDE_STATUS_DATA::ID => {
                let q = UnitQuaternion::from_euler_angles(
                    0.0,
                    self.gimbal_pitch_deg.to_radians(),
                    self.gimbal_yaw_deg.to_radians(),
                );
                MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
                    time_boot_ms,
                    q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                    flags: GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
                    delta_yaw: self.gimbal_yaw_deg.to_radians() as f32,
                    ..GIMBAL_DEVICE_ATTITUDE_STATUS_DATA::default()
                })
            }
            AUTOPILOT_VERSION_DATA::ID => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                    | if self.flavour == Flavour::Px4 {
                        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                    } else {
                        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                    },
                uid: 0x7715_0000 + u64::from(self.system_id),
                ..AUTOPILOT_VERSION_DATA::default()
            }),
            _ => return None,
        };
        Some(message)
    }

    fn utc_us(&self, now_s: f64) -> u64 {
        self.utc_at_boot_us + (now_s * 1e6) as u64
    }

    fn battery_voltage_v(&self) -> f64 {
        // A 4S LiPo, linear between 14.0 V (empty) and 16.8 V (full), sagging under load.
        let sag = if self.airborne { self.config.battery.sag_v } else { 0.0 };
        14.0 + 2.8 * (self.battery_wh / self.capacity_wh) - sag
    }

    fn current_a(&self) -> f64 {
        let b = self.config.battery;
        let power = if self.airborne {
            b.flight_power_w
        } else if self.armed {
            b.idle_power_w
        } else {
            1.0
        };
        power / self.battery_voltage_v()
    }
}

/// ENU ← NED: swap x and y, negate z.
pub fn enu_from_ned() -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0,
    )))
}

/// Signed smallest difference `wanted − current`, degrees in (-180, 180].
pub fn angle_error_deg(wanted: f64, current: f64) -> f64 {
    let d = (wanted - current).rem_euclid(360.0);
    if d > 180.0 { d - 360.0 } else { d }
}

fn wrap_pi(angle: f64) -> f64 {
    let a = (angle + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
    a - std::f64::consts::PI
}

fn point_in_polygon(p: &Vector3<f64>, polygon: &[Vector3<f64>]) -> bool {
    let mut inside = false;
    let n = polygon.len();
    for i in 0..n {
        let (a, b) = (polygon[i], polygon[(i + n - 1) % n]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
    }
    inside
}

/// The default home: the configured one, else PX4 SITL's.
pub fn default_home(config: &SimConfig) -> Geodetic {
    config.home.unwrap_or(PX4_SITL_HOME)
}
