//! Telemetry: the vehicle's state as its messages report it, in our units.
//!
//! [`TelemetryState::apply`] is pure (one message in, the fields it updates
//! out) so decoding is tested without a link; [`Telemetry`] runs it on the
//! link's message stream and publishes each field on its own watch channel
//! (as MAVSDK's telemetry plugin does), so a consumer wakes only for what it
//! watches. Status texts are a broadcast: every one matters, not the latest.
//!
//! MAVLink units are converted here and nowhere else: degE7 → degrees, mm →
//! metres, cm/s → m/s, cdeg → degrees, mV → V, cA → A.

use mavlink::dialects::ardupilotmega::{GpsFixType, MavLandedState, MavMessage, MavSeverity};
use serde::Serialize;
use tokio::sync::{broadcast, watch};

use crate::link::{Component, Link};

/// Global position (GLOBAL_POSITION_INT).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Position {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_amsl_m: f64,
    /// Altitude above home, metres.
    pub relative_alt_m: f64,
    /// Vehicle time of the sample, ms since boot.
    pub time_boot_ms: u32,
}

impl Position {
    /// The position as a geodetic point (AMSL altitude).
    pub fn geodetic(&self) -> crate::geo::Geodetic {
        crate::geo::Geodetic { lat_deg: self.lat_deg, lon_deg: self.lon_deg, alt_amsl_m: self.alt_amsl_m }
    }
}

/// Velocity in NED (GLOBAL_POSITION_INT).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VelocityNed {
    /// North, m/s.
    pub north_m_s: f64,
    /// East, m/s.
    pub east_m_s: f64,
    /// Down, m/s.
    pub down_m_s: f64,
}

/// Attitude (ATTITUDE_QUATERNION, else ATTITUDE): body FRD relative to NED.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Attitude {
    /// Roll, degrees.
    pub roll_deg: f64,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Yaw (heading), degrees in [0, 360).
    pub yaw_deg: f64,
    /// `ned_from_body` as (w, x, y, z).
    pub quaternion_wxyz: [f64; 4],
    /// Vehicle time of the sample, ms since boot.
    pub time_boot_ms: u32,
}

impl Attitude {
    /// The attitude of `ned_from_body` with its Euler angles (ZYX: yaw, pitch, roll).
    pub fn from_quaternion(q: nalgebra::UnitQuaternion<f64>, time_boot_ms: u32) -> Self {
        let (roll, pitch, yaw) = q.euler_angles();
        Attitude {
            roll_deg: roll.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            yaw_deg: yaw_0_360(yaw.to_degrees()),
            quaternion_wxyz: [q.w, q.i, q.j, q.k],
            time_boot_ms,
        }
    }
}

/// Battery (SYS_STATUS and BATTERY_STATUS).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Battery {
    /// Voltage, volts (None when not measured).
    pub voltage_v: Option<f64>,
    /// Current, amperes (None when not measured).
    pub current_a: Option<f64>,
    /// Remaining charge, percent (None when unknown).
    pub remaining_pct: Option<f64>,
}

/// GNSS receiver state (GPS_RAW_INT).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gnss {
    /// Fix type, e.g. `GPS_FIX_TYPE_3D_FIX`, `GPS_FIX_TYPE_RTK_FIXED`.
    #[serde(serialize_with = "debug_name")]
    pub fix_type: GpsFixType,
    /// Satellites used (None when unknown).
    pub satellites: Option<u8>,
    /// Horizontal dilution of precision (None when unknown).
    pub hdop: Option<f64>,
    /// Horizontal accuracy, metres (1σ as the receiver reports; None when unknown).
    pub horizontal_accuracy_m: Option<f64>,
    /// Vertical accuracy, metres (None when unknown).
    pub vertical_accuracy_m: Option<f64>,
}

/// Home position (HOME_POSITION).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Home {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_amsl_m: f64,
}

/// Mission progress (MISSION_CURRENT, MISSION_ITEM_REACHED).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct MissionProgress {
    /// The item being flown.
    pub current_seq: u16,
    /// Items in the vehicle's mission (MISSION_CURRENT's `total`; 0 when the
    /// autopilot does not send it).
    pub total: u16,
    /// The last item reported reached.
    pub last_reached_seq: Option<u16>,
}

/// One STATUSTEXT.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatusText {
    /// Severity, e.g. `MAV_SEVERITY_WARNING`.
    #[serde(serialize_with = "debug_name")]
    pub severity: MavSeverity,
    /// The text.
    pub text: String,
}

fn debug_name<T: std::fmt::Debug, S: serde::Serializer>(value: &T, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&format!("{value:?}"))
}

/// Everything the telemetry knows, latest value per field.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TelemetryState {
    /// Position.
    pub position: Option<Position>,
    /// Velocity.
    pub velocity: Option<VelocityNed>,
    /// Attitude.
    pub attitude: Option<Attitude>,
    /// Battery.
    pub battery: Option<Battery>,
    /// GNSS.
    pub gnss: Option<Gnss>,
    /// Home.
    pub home: Option<Home>,
    /// Landed state (EXTENDED_SYS_STATE).
    #[serde(serialize_with = "debug_name")]
    pub landed: Option<MavLandedState>,
    /// Mission progress.
    pub mission: Option<MissionProgress>,
}

/// Which field a message updated.
#[derive(Debug, Clone, PartialEq)]
pub enum Update {
    /// Position and velocity.
    Position,
    /// Attitude.
    Attitude,
    /// Battery.
    Battery,
    /// GNSS.
    Gnss,
    /// Home.
    Home,
    /// Landed state.
    Landed,
    /// Mission progress.
    Mission,
    /// A status text.
    Text(StatusText),
}

fn known<T: PartialEq>(value: T, unknown: T) -> Option<T> {
    (value != unknown).then_some(value)
}

fn yaw_0_360(yaw_deg: f64) -> f64 {
    yaw_deg.rem_euclid(360.0)
}

impl TelemetryState {
    /// Applies one message from the autopilot; returns what it updated.
    pub fn apply(&mut self, message: &MavMessage) -> Option<Update> {
        match message {
            MavMessage::GLOBAL_POSITION_INT(m) => {
                self.position = Some(Position {
                    lat_deg: f64::from(m.lat) * 1e-7,
                    lon_deg: f64::from(m.lon) * 1e-7,
                    alt_amsl_m: f64::from(m.alt) * 1e-3,
                    relative_alt_m: f64::from(m.relative_alt) * 1e-3,
                    time_boot_ms: m.time_boot_ms,
                });
                self.velocity = Some(VelocityNed {
                    north_m_s: f64::from(m.vx) * 0.01,
                    east_m_s: f64::from(m.vy) * 0.01,
                    down_m_s: f64::from(m.vz) * 0.01,
                });
                Some(Update::Position)
            }
            MavMessage::ATTITUDE_QUATERNION(m) => {
                let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    f64::from(m.q1),
                    f64::from(m.q2),
                    f64::from(m.q3),
                    f64::from(m.q4),
                ));
                self.attitude = Some(Attitude::from_quaternion(q, m.time_boot_ms));
                Some(Update::Attitude)
            }
            MavMessage::ATTITUDE(m) => {
                let (roll, pitch, yaw) = (f64::from(m.roll), f64::from(m.pitch), f64::from(m.yaw));
                let q = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, yaw);
                self.attitude = Some(Attitude::from_quaternion(q, m.time_boot_ms));
                Some(Update::Attitude)
            }
            MavMessage::SYS_STATUS(m) => {
                let previous = self.battery;
                self.battery = Some(Battery {
                    voltage_v: known(m.voltage_battery, u16::MAX).map(|mv| f64::from(mv) * 1e-3),
                    current_a: known(m.current_battery, -1).map(|ca| f64::from(ca) * 0.01),
                    remaining_pct: known(m.battery_remaining, -1)
                        .map(f64::from)
                        .or(previous.and_then(|b| b.remaining_pct)),
                });
                Some(Update::Battery)
            }
            MavMessage::BATTERY_STATUS(m) if m.id == 0 => {
                let previous = self.battery;
                let voltage_v = known(m.voltages[0], u16::MAX).map(|mv| f64::from(mv) * 1e-3);
                self.battery = Some(Battery {
                    voltage_v: voltage_v.or(previous.and_then(|b| b.voltage_v)),
                    current_a: known(m.current_battery, -1)
                        .map(|ca| f64::from(ca) * 0.01)
                        .or(previous.and_then(|b| b.current_a)),
                    remaining_pct: known(m.battery_remaining, -1).map(f64::from),
                });
                Some(Update::Battery)
            }
            MavMessage::GPS_RAW_INT(m) => {
                self.gnss = Some(Gnss {
                    fix_type: m.fix_type,
                    satellites: known(m.satellites_visible, u8::MAX),
                    hdop: known(m.eph, u16::MAX).map(|e| f64::from(e) * 0.01),
                    horizontal_accuracy_m: known(m.h_acc, 0).map(|mm| f64::from(mm) * 1e-3),
                    vertical_accuracy_m: known(m.v_acc, 0).map(|mm| f64::from(mm) * 1e-3),
                });
                Some(Update::Gnss)
            }
            MavMessage::HOME_POSITION(m) => {
                self.home = Some(Home {
                    lat_deg: f64::from(m.latitude) * 1e-7,
                    lon_deg: f64::from(m.longitude) * 1e-7,
                    alt_amsl_m: f64::from(m.altitude) * 1e-3,
                });
                Some(Update::Home)
            }
            MavMessage::EXTENDED_SYS_STATE(m) => {
                self.landed = Some(m.landed_state);
                Some(Update::Landed)
            }
            MavMessage::MISSION_CURRENT(m) => {
                let previous = self.mission.unwrap_or_default();
                self.mission = Some(MissionProgress { current_seq: m.seq, total: m.total, ..previous });
                Some(Update::Mission)
            }
            MavMessage::MISSION_ITEM_REACHED(m) => {
                let previous = self.mission.unwrap_or_default();
                self.mission = Some(MissionProgress { last_reached_seq: Some(m.seq), ..previous });
                Some(Update::Mission)
            }
            MavMessage::STATUSTEXT(m) => {
                let text = String::from_utf8_lossy(m.text.as_slice()).trim_end_matches('\0').to_string();
                Some(Update::Text(StatusText { severity: m.severity, text }))
            }
            _ => None,
        }
    }
}

/// Live telemetry of one autopilot: a watch per field, a broadcast of texts.
#[derive(Debug, Clone)]
pub struct Telemetry {
    state: watch::Receiver<TelemetryState>,
    texts: broadcast::Sender<StatusText>,
}

impl Telemetry {
    /// Starts following `autopilot`'s messages on `link`. The task ends
    /// when the link does.
    pub fn start(link: &Link, autopilot: Component) -> Self {
        let (state_tx, state) = watch::channel(TelemetryState::default());
        let (texts, _) = broadcast::channel(256);
        let texts_tx = texts.clone();
        let mut rx = link.subscribe();
        tokio::spawn(async move {
            loop {
                let received = match rx.recv().await {
                    Ok(r) => r,
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return,
                };
                if received.from.system_id != autopilot.system_id {
                    continue;
                }
                // Texts come from any component of the vehicle (camera, gimbal too).
                if let MavMessage::STATUSTEXT(_) = received.message {
                    let mut scratch = TelemetryState::default();
                    if let Some(Update::Text(t)) = scratch.apply(&received.message) {
                        let _ = texts_tx.send(t);
                    }
                    continue;
                }
                if received.from != autopilot {
                    continue;
                }
                state_tx.send_if_modified(|s| s.apply(&received.message).is_some());
            }
        });
        Self { state, texts }
    }

    /// The whole state, updated on every telemetry message.
    pub fn state(&self) -> watch::Receiver<TelemetryState> {
        self.state.clone()
    }

    /// A snapshot of the latest values.
    pub fn snapshot(&self) -> TelemetryState {
        self.state.borrow().clone()
    }

    /// Every status text from now on.
    pub fn status_texts(&self) -> broadcast::Receiver<StatusText> {
        self.texts.subscribe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, SYS_STATUS_DATA};

    #[test]
    fn global_position_is_converted_to_degrees_metres_and_metres_per_second() {
        let mut t = TelemetryState::default();
        let update = t.apply(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1234,
            lat: 473_977_420,
            lon: 85_455_940,
            alt: 488_123,
            relative_alt: 12_345,
            vx: 150,
            vy: -20,
            vz: 5,
            hdg: 9000,
        }));
        assert_eq!(update, Some(Update::Position));
        let p = t.position.unwrap();
        assert!((p.lat_deg - 47.397742).abs() < 1e-9 && (p.lon_deg - 8.545594).abs() < 1e-9);
        assert!((p.alt_amsl_m - 488.123).abs() < 1e-9 && (p.relative_alt_m - 12.345).abs() < 1e-9);
        let v = t.velocity.unwrap();
        assert!((v.north_m_s - 1.5).abs() < 1e-12 && (v.east_m_s + 0.2).abs() < 1e-12);
    }

    #[test]
    fn unknown_battery_and_gnss_fields_stay_unknown() {
        let mut t = TelemetryState::default();
        t.apply(&MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: u16::MAX,
            current_battery: -1,
            battery_remaining: 57,
            ..SYS_STATUS_DATA::default()
        }));
        let b = t.battery.unwrap();
        assert_eq!((b.voltage_v, b.current_a, b.remaining_pct), (None, None, Some(57.0)));
        t.apply(&MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
            eph: u16::MAX,
            satellites_visible: 12,
            h_acc: 0,
            ..GPS_RAW_INT_DATA::default()
        }));
        let g = t.gnss.unwrap();
        assert_eq!((g.satellites, g.hdop, g.horizontal_accuracy_m), (Some(12), None, None));
    }

    #[test]
    fn attitude_from_euler_and_quaternion_agree() {
        use mavlink::dialects::ardupilotmega::{ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA};
        let (roll, pitch, yaw) = (0.1_f32, -0.2_f32, 2.5_f32);
        let mut a = TelemetryState::default();
        a.apply(&MavMessage::ATTITUDE(ATTITUDE_DATA { roll, pitch, yaw, ..ATTITUDE_DATA::default() }));
        let q = nalgebra::UnitQuaternion::from_euler_angles(f64::from(roll), f64::from(pitch), f64::from(yaw));
        let mut b = TelemetryState::default();
        b.apply(&MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            q1: q.w as f32,
            q2: q.i as f32,
            q3: q.j as f32,
            q4: q.k as f32,
            ..ATTITUDE_QUATERNION_DATA::default()
        }));
        let (a, b) = (a.attitude.unwrap(), b.attitude.unwrap());
        assert!((a.yaw_deg - b.yaw_deg).abs() < 1e-4 && (a.roll_deg - b.roll_deg).abs() < 1e-4);
        assert!((a.yaw_deg - 2.5_f64.to_degrees()).abs() < 1e-4);
    }
}
