//! Heartbeats: finding the autopilot, watching that it stays alive, and
//! the HEARTBEAT we send ourselves.
//!
//! [`HeartbeatMonitor`] is pure (time is a parameter). It is fed every
//! received message and ticked by the driver; it returns
//! [`LinkEvent`]s:
//!
//! ```text
//!   (first HEARTBEAT) ──▶ Discovered ──▶ alive ──(no HEARTBEAT for lost_after)──▶ Lost
//!                                          ▲                                        │
//!                                          └────────────(next HEARTBEAT)── Recovered┘
//! ```
//!
//! An autopilot is a component whose HEARTBEAT names an autopilot other
//! than `MAV_AUTOPILOT_INVALID` (the MAVLink rule for "not a flight
//! controller") and whose MAV_TYPE is a vehicle, not a ground station,
//! companion computer, camera, gimbal or other peripheral. Cameras are
//! remembered separately ([`HeartbeatMonitor::cameras`]) because camera
//! discovery needs their addresses. Liveness follows the issue: lost after
//! 3 s without a heartbeat (PX4 and ArduPilot send 1 Hz), configurable.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType};

use super::engine::Component;
use super::modes::{Firmware, FlightMode};

/// Component id of a companion computer (`MAV_COMP_ID_ONBOARD_COMPUTER`).
pub const COMPANION_COMPONENT_ID: u8 = 191;
/// Component id of a ground station (`MAV_COMP_ID_MISSIONPLANNER`, what QGroundControl uses).
pub const GROUND_STATION_COMPONENT_ID: u8 = 190;
/// The system id ground stations use by convention.
pub const GROUND_STATION_SYSTEM_ID: u8 = 255;

/// Who we are on the link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Identity {
    /// Our address (the driver sends from it).
    pub component: Component,
    /// What we say we are: `MAV_TYPE_ONBOARD_CONTROLLER` or `MAV_TYPE_GCS`.
    pub mav_type: MavType,
}

impl Identity {
    /// A companion computer on vehicle `system_id` (component 191, onboard controller).
    pub const fn companion(system_id: u8) -> Self {
        Identity {
            component: Component::new(system_id, COMPANION_COMPONENT_ID),
            mav_type: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        }
    }

    /// A ground station (system 255, component 190, GCS).
    pub const fn ground_station() -> Self {
        Identity {
            component: Component::new(GROUND_STATION_SYSTEM_ID, GROUND_STATION_COMPONENT_ID),
            mav_type: MavType::MAV_TYPE_GCS,
        }
    }
}

/// Our own HEARTBEAT (send at 1 Hz): the identity's type,
/// `MAV_AUTOPILOT_INVALID` (we are not a flight controller), no mode flags,
/// `MAV_STATE_ACTIVE`, MAVLink version 3.
pub fn heartbeat_message(identity: &Identity) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: identity.mav_type,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Whether a MAV_TYPE is something other than a vehicle: a ground station,
/// a companion, or a peripheral that may sit on the vehicle's system id.
pub fn is_peripheral(mav_type: MavType) -> bool {
    matches!(
        mav_type,
        MavType::MAV_TYPE_GCS
            | MavType::MAV_TYPE_ONBOARD_CONTROLLER
            | MavType::MAV_TYPE_CAMERA
            | MavType::MAV_TYPE_GIMBAL
            | MavType::MAV_TYPE_ADSB
            | MavType::MAV_TYPE_ANTENNA_TRACKER
            | MavType::MAV_TYPE_CHARGING_STATION
            | MavType::MAV_TYPE_FLARM
            | MavType::MAV_TYPE_SERVO
            | MavType::MAV_TYPE_ODID
            | MavType::MAV_TYPE_BATTERY
            | MavType::MAV_TYPE_PARACHUTE
            | MavType::MAV_TYPE_LOG
            | MavType::MAV_TYPE_OSD
            | MavType::MAV_TYPE_IMU
            | MavType::MAV_TYPE_GPS
            | MavType::MAV_TYPE_WINCH
            | MavType::MAV_TYPE_ILLUMINATOR
            | MavType::MAV_TYPE_GRIPPER
            | MavType::MAV_TYPE_RADIO
    )
}

/// Whether a HEARTBEAT comes from a flight controller.
pub fn is_autopilot(heartbeat: &HEARTBEAT_DATA) -> bool {
    heartbeat.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID && !is_peripheral(heartbeat.mavtype)
}

/// A discovered flight controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Autopilot {
    /// Its address.
    pub component: Component,
    /// `MAV_AUTOPILOT` from its first heartbeat.
    pub autopilot: MavAutopilot,
    /// `MAV_TYPE` from its first heartbeat.
    pub vehicle_type: MavType,
    /// The numbering its modes (and parameters) use.
    pub firmware: Firmware,
}

/// What the latest heartbeat of an autopilot said, and whether it is alive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotState {
    /// Which autopilot.
    pub autopilot: Autopilot,
    /// `MAV_MODE_FLAG_SAFETY_ARMED` of the latest heartbeat.
    pub armed: bool,
    /// The flight mode of the latest heartbeat.
    pub mode: FlightMode,
    /// `system_status` of the latest heartbeat.
    pub system_status: MavState,
    /// `base_mode` of the latest heartbeat.
    pub base_mode: MavModeFlag,
    /// `custom_mode` of the latest heartbeat.
    pub custom_mode: u32,
    /// When its latest heartbeat arrived.
    pub last_heartbeat_at: Instant,
    /// False between `Lost` and `Recovered`.
    pub alive: bool,
    /// Heartbeats received from it.
    pub heartbeats: u64,
}

/// A change in what the link sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LinkEvent {
    /// The first heartbeat of an autopilot.
    Discovered(Autopilot),
    /// No heartbeat from it for `lost_after`.
    Lost {
        /// Which autopilot.
        component: Component,
        /// Its last heartbeat.
        last_heartbeat_at: Instant,
    },
    /// A heartbeat after `Lost`.
    Recovered {
        /// Which autopilot.
        component: Component,
        /// How long it was silent.
        silent_for: Duration,
    },
}

/// Settings of the monitor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeartbeatConfig {
    /// Silence after which an autopilot is `Lost` (default 3 s).
    pub lost_after: Duration,
}

impl Default for HeartbeatConfig {
    fn default() -> Self {
        HeartbeatConfig { lost_after: Duration::from_secs(3) }
    }
}

/// Autopilot discovery and liveness from HEARTBEATs.
#[derive(Debug, Clone, Default)]
pub struct HeartbeatMonitor {
    config: HeartbeatConfig,
    autopilots: BTreeMap<Component, AutopilotState>,
    first: Option<Component>,
    cameras: BTreeMap<Component, Instant>,
}

impl HeartbeatMonitor {
    /// A monitor that has seen nothing yet.
    pub fn new(config: HeartbeatConfig) -> Self {
        HeartbeatMonitor { config, ..HeartbeatMonitor::default() }
    }

    /// Feeds one received message (anything; only HEARTBEATs matter) and
    /// returns what changed, including losses noticed at `now`.
    pub fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant) -> Vec<LinkEvent> {
        let mut events = self.on_tick(now);
        let MavMessage::HEARTBEAT(heartbeat) = message else {
            return events;
        };
        if heartbeat.mavtype == MavType::MAV_TYPE_CAMERA {
            self.cameras.insert(from, now);
        }
        if !is_autopilot(heartbeat) {
            return events;
        }
        let mode = FlightMode::from_heartbeat(heartbeat);
        let armed = heartbeat.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        match self.autopilots.get_mut(&from) {
            Some(state) => {
                if !state.alive {
                    events.push(LinkEvent::Recovered {
                        component: from,
                        silent_for: now.saturating_duration_since(state.last_heartbeat_at),
                    });
                }
                state.alive = true;
                state.armed = armed;
                state.mode = mode;
                state.system_status = heartbeat.system_status;
                state.base_mode = heartbeat.base_mode;
                state.custom_mode = heartbeat.custom_mode;
                state.last_heartbeat_at = now;
                state.heartbeats += 1;
            }
            None => {
                let autopilot = Autopilot {
                    component: from,
                    autopilot: heartbeat.autopilot,
                    vehicle_type: heartbeat.mavtype,
                    firmware: Firmware::from_autopilot(heartbeat.autopilot),
                };
                self.autopilots.insert(
                    from,
                    AutopilotState {
                        autopilot,
                        armed,
                        mode,
                        system_status: heartbeat.system_status,
                        base_mode: heartbeat.base_mode,
                        custom_mode: heartbeat.custom_mode,
                        last_heartbeat_at: now,
                        alive: true,
                        heartbeats: 1,
                    },
                );
                self.first.get_or_insert(from);
                events.push(LinkEvent::Discovered(autopilot));
            }
        }
        events
    }

    /// Advances time: every autopilot silent for `lost_after` becomes `Lost`
    /// (once). Call at [`Self::next_deadline`] or more often.
    pub fn on_tick(&mut self, now: Instant) -> Vec<LinkEvent> {
        let lost_after = self.config.lost_after;
        let mut events = Vec::new();
        for (component, state) in &mut self.autopilots {
            if state.alive && now.saturating_duration_since(state.last_heartbeat_at) >= lost_after {
                state.alive = false;
                events.push(LinkEvent::Lost { component: *component, last_heartbeat_at: state.last_heartbeat_at });
            }
        }
        events
    }

    /// When the next autopilot would be lost if no heartbeat comes; `None`
    /// when none is alive.
    pub fn next_deadline(&self) -> Option<Instant> {
        self.autopilots.values().filter(|s| s.alive).map(|s| s.last_heartbeat_at + self.config.lost_after).min()
    }

    /// The first autopilot discovered (the vehicle, on a link with one).
    pub fn primary(&self) -> Option<&AutopilotState> {
        self.first.and_then(|c| self.autopilots.get(&c))
    }

    /// One autopilot's state.
    pub fn autopilot(&self, component: Component) -> Option<&AutopilotState> {
        self.autopilots.get(&component)
    }

    /// Every autopilot seen, alive or not, ordered by address.
    pub fn autopilots(&self) -> impl Iterator<Item = &AutopilotState> {
        self.autopilots.values()
    }

    /// Every component that sent a `MAV_TYPE_CAMERA` heartbeat, with when it last did.
    pub fn cameras(&self) -> impl Iterator<Item = (Component, Instant)> + '_ {
        self.cameras.iter().map(|(c, t)| (*c, *t))
    }
}

#[cfg(test)]
mod tests {
    use mavlink::{MavlinkVersion, Message, MessageData};

    use super::*;

    const PX4: Component = Component::new(1, 1);

    fn px4_heartbeat(armed: bool) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 50_593_792,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::from_bits_truncate(if armed { 157 } else { 29 }),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn at(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    #[test]
    fn the_first_autopilot_heartbeat_discovers_it_with_mode_and_armed_state() {
        let t0 = Instant::now();
        let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
        let events = monitor.on_message(PX4, &px4_heartbeat(false), t0);
        let autopilot = Autopilot {
            component: PX4,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            vehicle_type: MavType::MAV_TYPE_QUADROTOR,
            firmware: Firmware::Px4,
        };
        assert_eq!(events, vec![LinkEvent::Discovered(autopilot)]);
        let state = monitor.primary().unwrap();
        assert_eq!(
            (state.mode, state.armed, state.system_status),
            (FlightMode::Hold, false, MavState::MAV_STATE_STANDBY)
        );
        assert!(monitor.on_message(PX4, &px4_heartbeat(true), at(t0, 1000)).is_empty());
        assert!(monitor.primary().unwrap().armed);
        assert_eq!(monitor.primary().unwrap().heartbeats, 2);
    }

    #[test]
    fn ground_stations_companions_and_cameras_are_not_autopilots() {
        let t0 = Instant::now();
        let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
        let gcs = heartbeat_message(&Identity::ground_station());
        let companion = heartbeat_message(&Identity::companion(1));
        let camera = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_CAMERA,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..HEARTBEAT_DATA::default()
        });
        // A peripheral that wrongly names an autopilot is still not one.
        let gimbal = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GIMBAL,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..HEARTBEAT_DATA::default()
        });
        assert!(monitor.on_message(Component::new(255, 190), &gcs, t0).is_empty());
        assert!(monitor.on_message(Component::new(1, 191), &companion, t0).is_empty());
        assert!(monitor.on_message(Component::new(1, 100), &camera, t0).is_empty());
        assert!(monitor.on_message(Component::new(1, 154), &gimbal, t0).is_empty());
        assert!(monitor.primary().is_none());
        assert_eq!(monitor.cameras().map(|(c, _)| c).collect::<Vec<_>>(), vec![Component::new(1, 100)]);
    }

    #[test]
    fn an_autopilot_silent_for_three_seconds_is_lost_once_and_recovers_on_its_next_heartbeat() {
        let t0 = Instant::now();
        let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
        monitor.on_message(PX4, &px4_heartbeat(false), t0);
        assert_eq!(monitor.next_deadline(), Some(at(t0, 3000)));
        assert!(monitor.on_tick(at(t0, 2999)).is_empty());
        assert_eq!(monitor.on_tick(at(t0, 3000)), vec![LinkEvent::Lost { component: PX4, last_heartbeat_at: t0 }]);
        assert!(monitor.on_tick(at(t0, 5000)).is_empty());
        assert!(!monitor.primary().unwrap().alive);
        assert_eq!(monitor.next_deadline(), None);
        assert_eq!(
            monitor.on_message(PX4, &px4_heartbeat(false), at(t0, 13_000)),
            vec![LinkEvent::Recovered { component: PX4, silent_for: Duration::from_secs(13) }]
        );
        assert!(monitor.primary().unwrap().alive);
    }

    #[test]
    fn a_loss_is_noticed_by_any_message_not_only_ticks() {
        let t0 = Instant::now();
        let mut monitor = HeartbeatMonitor::new(HeartbeatConfig { lost_after: Duration::from_millis(1500) });
        monitor.on_message(PX4, &px4_heartbeat(false), t0);
        let other = Component::new(1, 100);
        let camera =
            MavMessage::HEARTBEAT(HEARTBEAT_DATA { mavtype: MavType::MAV_TYPE_CAMERA, ..HEARTBEAT_DATA::default() });
        let events = monitor.on_message(other, &camera, at(t0, 1600));
        assert_eq!(events, vec![LinkEvent::Lost { component: PX4, last_heartbeat_at: t0 }]);
    }

    #[test]
    fn two_vehicles_are_tracked_apart_and_the_first_stays_primary() {
        let t0 = Instant::now();
        let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
        monitor.on_message(Component::new(2, 1), &px4_heartbeat(false), t0);
        monitor.on_message(PX4, &px4_heartbeat(true), at(t0, 500));
        assert_eq!(monitor.primary().unwrap().autopilot.component, Component::new(2, 1));
        assert_eq!(monitor.autopilots().count(), 2);
        let events = monitor.on_tick(at(t0, 3000));
        assert_eq!(events, vec![LinkEvent::Lost { component: Component::new(2, 1), last_heartbeat_at: t0 }]);
        assert!(monitor.autopilot(PX4).unwrap().alive);
    }

    #[test]
    fn our_heartbeat_says_what_we_are_and_that_we_are_no_autopilot() {
        let MavMessage::HEARTBEAT(hb) = heartbeat_message(&Identity::companion(1)) else { panic!("not a heartbeat") };
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
        assert_eq!(Identity::companion(7).component, Component::new(7, 191));
        assert_eq!(Identity::ground_station().component, Component::new(255, 190));
        assert_eq!(Identity::ground_station().mav_type, MavType::MAV_TYPE_GCS);
    }

    #[test]
    fn random_heartbeat_payloads_never_panic() {
        let t0 = Instant::now();
        let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
        let mut state = 42_u64;
        let mut parsed = 0;
        for k in 0..20_000_u64 {
            let mut payload = [0u8; 9];
            for byte in &mut payload {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *byte = state as u8;
            }
            // Bias the enum bytes into range so most payloads parse.
            payload[4] %= 50;
            payload[5] %= 21;
            payload[7] %= 9;
            let Ok(message) = MavMessage::parse(MavlinkVersion::V2, HEARTBEAT_DATA::ID, &payload) else { continue };
            parsed += 1;
            let from = Component::new(payload[0] % 4 + 1, payload[1] % 4);
            monitor.on_message(from, &message, at(t0, k * 100));
            monitor.on_tick(at(t0, k * 100 + 50));
        }
        assert!(parsed > 10_000, "only {parsed} payloads parsed");
        for state in monitor.autopilots() {
            assert!(is_autopilot(&HEARTBEAT_DATA {
                autopilot: state.autopilot.autopilot,
                mavtype: state.autopilot.vehicle_type,
                ..HEARTBEAT_DATA::default()
            }));
        }
    }
}
