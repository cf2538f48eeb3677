//! Flight modes in both autopilots' numbering, both directions: what a
//! HEARTBEAT's `custom_mode` says, and the MAV_CMD_DO_SET_MODE parameters
//! that ask for a mode.
//!
//! Pure tables, no state. PX4 packs its mode into the 32-bit `custom_mode`
//! as the union in PX4's `px4_custom_mode.h`: bytes 0–1 reserved, byte 2
//! the main mode, byte 3 the sub mode (`main << 16 | sub << 24`). Main
//! modes: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6,
//! STABILIZED 7; AUTO's sub modes: READY 1, TAKEOFF 2, LOITER 3, MISSION 4,
//! RTL 5, LAND 6, FOLLOW_TARGET 8, PRECLAND 9. DO_SET_MODE takes the main
//! mode in param 2 and the sub mode in param 3.
//!
//! ArduPilot puts a plain mode number in `custom_mode` and takes it in
//! DO_SET_MODE's param 2; the numbers depend on the vehicle. Only
//! ArduCopter's table (`Copter::Mode::Number`) is known here, used for the
//! multirotor and helicopter MAV_TYPEs; a plane or rover's mode decodes as
//! [`FlightMode::Unknown`] rather than a wrong name.
//!
//! Both directions use one table per autopilot, so a mode that decodes
//! always encodes back to the same number (the tests check every entry).

use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavType};

/// Which flight stack a component runs, as far as numbering goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Firmware {
    /// PX4 (`MAV_AUTOPILOT_PX4`).
    Px4,
    /// ArduPilot (`MAV_AUTOPILOT_ARDUPILOTMEGA`).
    ArduPilot,
    /// Any other autopilot: modes stay numbers.
    Other,
}

impl Firmware {
    /// The numbering a HEARTBEAT's `autopilot` field implies.
    pub fn from_autopilot(autopilot: MavAutopilot) -> Self {
        match autopilot {
            MavAutopilot::MAV_AUTOPILOT_PX4 => Firmware::Px4,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Firmware::ArduPilot,
            _ => Firmware::Other,
        }
    }
}

/// What the vehicle is doing, independent of the autopilot's numbering.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// Direct stick control, no stabilisation (PX4 MANUAL).
    Manual,
    /// Attitude stabilised, sticks command angles (PX4 STABILIZED, ArduCopter STABILIZE).
    Stabilized,
    /// Body rates from the sticks (PX4 ACRO, ArduCopter ACRO).
    Acro,
    /// Altitude held, horizontal from the sticks (PX4 ALTCTL, ArduCopter ALT_HOLD).
    Altitude,
    /// Position held when the sticks are centred (PX4 POSCTL, ArduCopter POSHOLD).
    Position,
    /// Hovering in place autonomously (PX4 AUTO.LOITER, ArduCopter LOITER).
    Hold,
    /// Flying the uploaded mission (PX4 AUTO.MISSION, ArduCopter AUTO).
    Mission,
    /// Returning to the launch point (PX4 AUTO.RTL, ArduCopter RTL).
    ReturnToLaunch,
    /// Returning along the flown path (ArduCopter SMART_RTL).
    SmartReturnToLaunch,
    /// Landing where it is (PX4 AUTO.LAND, ArduCopter LAND).
    Land,
    /// Landing on a beacon or marker (PX4 AUTO.PRECLAND).
    PrecisionLand,
    /// Climbing to the takeoff altitude (PX4 AUTO.TAKEOFF; ArduCopter takes off in GUIDED).
    Takeoff,
    /// Ready for a mission or takeoff (PX4 AUTO.READY).
    Ready,
    /// Setpoints from a companion or ground station (PX4 OFFBOARD, ArduCopter GUIDED).
    Offboard,
    /// Following a target (PX4 AUTO.FOLLOW_TARGET, ArduCopter FOLLOW).
    Follow,
    /// Circling a point (ArduCopter CIRCLE).
    Circle,
    /// Stopping as fast as possible and holding (ArduCopter BRAKE).
    Brake,
    /// A mode this table does not name, with the raw HEARTBEAT value.
    Unknown {
        /// The HEARTBEAT `custom_mode` as received.
        custom_mode: u32,
    },
}

/// Why a mode cannot be asked for.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModeError {
    /// The autopilot (or this vehicle type of it) has no such mode.
    #[error("flight mode {mode:?} does not exist on {firmware:?} ({vehicle_type:?}); DO_SET_MODE cannot ask for it")]
    NotAvailable {
        /// The mode asked for.
        mode: FlightMode,
        /// The autopilot's numbering.
        firmware: Firmware,
        /// The vehicle type (ArduPilot numbers modes per vehicle).
        vehicle_type: MavType,
    },
}

/// The parameters of a MAV_CMD_DO_SET_MODE (176) asking for one mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetModeParams {
    /// Param 1: `MAV_MODE_FLAG` bits; always `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`.
    pub base_mode: f32,
    /// Param 2: PX4 main mode or ArduPilot mode number.
    pub custom_mode: f32,
    /// Param 3: PX4 sub mode (0 otherwise).
    pub custom_sub_mode: f32,
}

impl SetModeParams {
    /// All seven COMMAND_LONG parameters (4–7 unused, 0).
    pub fn params(&self) -> [f32; 7] {
        [self.base_mode, self.custom_mode, self.custom_sub_mode, 0.0, 0.0, 0.0, 0.0]
    }
}

// PX4 main modes (px4_custom_mode.h).
const PX4_MAIN_MANUAL: u8 = 1;
const PX4_MAIN_ALTCTL: u8 = 2;
const PX4_MAIN_POSCTL: u8 = 3;
const PX4_MAIN_AUTO: u8 = 4;
const PX4_MAIN_ACRO: u8 = 5;
const PX4_MAIN_OFFBOARD: u8 = 6;
const PX4_MAIN_STABILIZED: u8 = 7;

/// PX4's (main, sub) per mode. Main modes without sub modes carry sub 0.
const PX4_TABLE: &[(FlightMode, u8, u8)] = &[
    (FlightMode::Manual, PX4_MAIN_MANUAL, 0),
    (FlightMode::Altitude, PX4_MAIN_ALTCTL, 0),
    (FlightMode::Position, PX4_MAIN_POSCTL, 0),
    (FlightMode::Ready, PX4_MAIN_AUTO, 1),
    (FlightMode::Takeoff, PX4_MAIN_AUTO, 2),
    (FlightMode::Hold, PX4_MAIN_AUTO, 3),
    (FlightMode::Mission, PX4_MAIN_AUTO, 4),
    (FlightMode::ReturnToLaunch, PX4_MAIN_AUTO, 5),
    (FlightMode::Land, PX4_MAIN_AUTO, 6),
    (FlightMode::Follow, PX4_MAIN_AUTO, 8),
    (FlightMode::PrecisionLand, PX4_MAIN_AUTO, 9),
    (FlightMode::Acro, PX4_MAIN_ACRO, 0),
    (FlightMode::Offboard, PX4_MAIN_OFFBOARD, 0),
    (FlightMode::Stabilized, PX4_MAIN_STABILIZED, 0),
];

/// ArduCopter's mode numbers (ArduCopter `mode.h`, `Mode::Number`).
const ARDUCOPTER_TABLE: &[(FlightMode, u32)] = &[
    (FlightMode::Stabilized, 0),
    (FlightMode::Acro, 1),
    (FlightMode::Altitude, 2),
    (FlightMode::Mission, 3),
    (FlightMode::Offboard, 4),
    (FlightMode::Hold, 5),
    (FlightMode::ReturnToLaunch, 6),
    (FlightMode::Circle, 7),
    (FlightMode::Land, 9),
    (FlightMode::Position, 16),
    (FlightMode::Brake, 17),
    (FlightMode::SmartReturnToLaunch, 21),
    (FlightMode::Follow, 23),
];

/// Whether ArduPilot numbers this vehicle's modes with ArduCopter's table.
pub fn is_copter(vehicle_type: MavType) -> bool {
    matches!(
        vehicle_type,
        MavType::MAV_TYPE_QUADROTOR
            | MavType::MAV_TYPE_HEXAROTOR
            | MavType::MAV_TYPE_OCTOROTOR
            | MavType::MAV_TYPE_TRICOPTER
            | MavType::MAV_TYPE_COAXIAL
            | MavType::MAV_TYPE_HELICOPTER
            | MavType::MAV_TYPE_DODECAROTOR
            | MavType::MAV_TYPE_DECAROTOR
            | MavType::MAV_TYPE_GENERIC_MULTIROTOR
    )
}

/// PX4's `custom_mode` of a main and sub mode.
pub const fn px4_custom_mode(main_mode: u8, sub_mode: u8) -> u32 {
    ((main_mode as u32) << 16) | ((sub_mode as u32) << 24)
}

impl FlightMode {
    /// The mode a HEARTBEAT reports. A heartbeat without
    /// `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED` carries no custom mode and decodes
    /// as `Unknown` with its raw value.
    pub fn from_heartbeat(heartbeat: &HEARTBEAT_DATA) -> Self {
        if !heartbeat.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) {
            return FlightMode::Unknown { custom_mode: heartbeat.custom_mode };
        }
        Self::from_custom_mode(Firmware::from_autopilot(heartbeat.autopilot), heartbeat.mavtype, heartbeat.custom_mode)
    }

    /// The mode a HEARTBEAT `custom_mode` names for this autopilot and
    /// vehicle type; `Unknown` for numbers outside the tables. PX4's
    /// reserved low 16 bits are ignored, and so is the sub mode of a main
    /// mode that has none (PX4 does the same).
    pub fn from_custom_mode(firmware: Firmware, vehicle_type: MavType, custom_mode: u32) -> Self {
        let unknown = FlightMode::Unknown { custom_mode };
        match firmware {
            Firmware::Px4 => {
                let [_, _, main, sub] = custom_mode.to_le_bytes();
                // Only AUTO has sub modes we name; POSCTL's (ORBIT, SLOW) stay unknown.
                let sub = match main {
                    PX4_MAIN_AUTO | PX4_MAIN_POSCTL => sub,
                    _ => 0,
                };
                PX4_TABLE.iter().find(|(_, m, s)| *m == main && *s == sub).map_or(unknown, |(mode, _, _)| *mode)
            }
            Firmware::ArduPilot if is_copter(vehicle_type) => {
                ARDUCOPTER_TABLE.iter().find(|(_, n)| *n == custom_mode).map_or(unknown, |(mode, _)| *mode)
            }
            Firmware::ArduPilot | Firmware::Other => unknown,
        }
    }

    /// The HEARTBEAT `custom_mode` this mode has on this autopilot and
    /// vehicle type (`Unknown` gives its raw value back).
    pub fn to_custom_mode(self, firmware: Firmware, vehicle_type: MavType) -> Result<u32, ModeError> {
        if let FlightMode::Unknown { custom_mode } = self {
            return Ok(custom_mode);
        }
        let not_available = ModeError::NotAvailable { mode: self, firmware, vehicle_type };
        match firmware {
            Firmware::Px4 => PX4_TABLE
                .iter()
                .find(|(mode, _, _)| *mode == self)
                .map(|(_, main, sub)| px4_custom_mode(*main, *sub))
                .ok_or(not_available),
            Firmware::ArduPilot if is_copter(vehicle_type) => {
                ARDUCOPTER_TABLE.iter().find(|(mode, _)| *mode == self).map(|(_, n)| *n).ok_or(not_available)
            }
            Firmware::ArduPilot | Firmware::Other => Err(not_available),
        }
    }

    /// The DO_SET_MODE parameters asking for this mode: param 1 =
    /// `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`, param 2 = PX4 main mode or
    /// ArduPilot mode number, param 3 = PX4 sub mode. `Unknown` asks for its
    /// raw `custom_mode` (split into main/sub for PX4).
    pub fn set_mode_params(self, firmware: Firmware, vehicle_type: MavType) -> Result<SetModeParams, ModeError> {
        let custom_mode = self.to_custom_mode(firmware, vehicle_type)?;
        let base_mode = f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits());
        Ok(match firmware {
            Firmware::Px4 => {
                let [_, _, main, sub] = custom_mode.to_le_bytes();
                SetModeParams { base_mode, custom_mode: f32::from(main), custom_sub_mode: f32::from(sub) }
            }
            // Mode numbers are small; f32 holds every integer below 2^24 exactly.
            Firmware::ArduPilot | Firmware::Other => {
                SetModeParams { base_mode, custom_mode: custom_mode as f32, custom_sub_mode: 0.0 }
            }
        })
    }

    /// A short name as ground stations show it (`"Hold"`, `"Return to launch"`).
    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Manual => "Manual",
            FlightMode::Stabilized => "Stabilized",
            FlightMode::Acro => "Acro",
            FlightMode::Altitude => "Altitude",
            FlightMode::Position => "Position",
            FlightMode::Hold => "Hold",
            FlightMode::Mission => "Mission",
            FlightMode::ReturnToLaunch => "Return to launch",
            FlightMode::SmartReturnToLaunch => "Smart return to launch",
            FlightMode::Land => "Land",
            FlightMode::PrecisionLand => "Precision land",
            FlightMode::Takeoff => "Takeoff",
            FlightMode::Ready => "Ready",
            FlightMode::Offboard => "Offboard",
            FlightMode::Follow => "Follow",
            FlightMode::Circle => "Circle",
            FlightMode::Brake => "Brake",
            FlightMode::Unknown { .. } => "Unknown",
        }
    }
}

impl std::fmt::Display for FlightMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FlightMode::Unknown { custom_mode } => write!(f, "Unknown (custom_mode {custom_mode})"),
            known => f.write_str(known.name()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const QUAD: MavType = MavType::MAV_TYPE_QUADROTOR;

    fn heartbeat(autopilot: MavAutopilot, custom_mode: u32) -> HEARTBEAT_DATA {
        HEARTBEAT_DATA {
            custom_mode,
            mavtype: QUAD,
            autopilot,
            base_mode: MavModeFlag::from_bits_truncate(29),
            ..HEARTBEAT_DATA::default()
        }
    }

    #[test]
    fn the_px4_sitl_idle_heartbeat_decodes_as_hold() {
        // shared/data/px4-sitl/facts.json: base_mode 29, custom_mode 50593792 (AUTO.LOITER).
        assert_eq!(
            FlightMode::from_heartbeat(&heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 50_593_792)),
            FlightMode::Hold
        );
        assert_eq!(FlightMode::Hold.to_custom_mode(Firmware::Px4, QUAD), Ok(50_593_792));
    }

    #[test]
    fn px4_modes_round_trip_through_heartbeat_and_set_mode() {
        for (mode, main, sub) in PX4_TABLE {
            let custom = mode.to_custom_mode(Firmware::Px4, QUAD).unwrap();
            assert_eq!(custom, px4_custom_mode(*main, *sub));
            assert_eq!(FlightMode::from_custom_mode(Firmware::Px4, QUAD, custom), *mode);
            let params = mode.set_mode_params(Firmware::Px4, QUAD).unwrap();
            assert_eq!(params.base_mode, 1.0);
            assert_eq!((params.custom_mode, params.custom_sub_mode), (f32::from(*main), f32::from(*sub)));
            // What the vehicle would report after accepting the command.
            let reported = px4_custom_mode(params.custom_mode as u8, params.custom_sub_mode as u8);
            assert_eq!(FlightMode::from_custom_mode(Firmware::Px4, QUAD, reported), *mode);
        }
    }

    #[test]
    fn arducopter_modes_round_trip_through_heartbeat_and_set_mode() {
        for (mode, number) in ARDUCOPTER_TABLE {
            assert_eq!(mode.to_custom_mode(Firmware::ArduPilot, QUAD), Ok(*number));
            assert_eq!(FlightMode::from_custom_mode(Firmware::ArduPilot, MavType::MAV_TYPE_HEXAROTOR, *number), *mode);
            let params = mode.set_mode_params(Firmware::ArduPilot, QUAD).unwrap();
            assert_eq!(params.params(), [1.0, *number as f32, 0.0, 0.0, 0.0, 0.0, 0.0]);
        }
        assert_eq!(FlightMode::from_custom_mode(Firmware::ArduPilot, QUAD, 4), FlightMode::Offboard);
        assert_eq!(FlightMode::from_custom_mode(Firmware::ArduPilot, QUAD, 17), FlightMode::Brake);
    }

    #[test]
    fn modes_an_autopilot_lacks_are_a_typed_error() {
        assert_eq!(
            FlightMode::Takeoff.set_mode_params(Firmware::ArduPilot, QUAD),
            Err(ModeError::NotAvailable {
                mode: FlightMode::Takeoff,
                firmware: Firmware::ArduPilot,
                vehicle_type: QUAD
            })
        );
        assert!(FlightMode::Brake.set_mode_params(Firmware::Px4, QUAD).is_err());
        assert!(FlightMode::Hold.set_mode_params(Firmware::ArduPilot, MavType::MAV_TYPE_FIXED_WING).is_err());
        assert!(FlightMode::Hold.set_mode_params(Firmware::Other, QUAD).is_err());
    }

    #[test]
    fn an_arduplane_mode_number_is_not_given_a_copter_name() {
        // Plane's 5 is FLY_BY_WIRE_A, not LOITER.
        assert_eq!(
            FlightMode::from_custom_mode(Firmware::ArduPilot, MavType::MAV_TYPE_FIXED_WING, 5),
            FlightMode::Unknown { custom_mode: 5 }
        );
    }

    #[test]
    fn px4_ignores_reserved_bits_and_sub_modes_of_main_modes_without_them() {
        let custom = px4_custom_mode(PX4_MAIN_STABILIZED, 9) | 0xbeef;
        assert_eq!(FlightMode::from_custom_mode(Firmware::Px4, QUAD, custom), FlightMode::Stabilized);
        // POSCTL.ORBIT is not a mode we name.
        let orbit = px4_custom_mode(PX4_MAIN_POSCTL, 1);
        assert_eq!(
            FlightMode::from_custom_mode(Firmware::Px4, QUAD, orbit),
            FlightMode::Unknown { custom_mode: orbit }
        );
    }

    #[test]
    fn a_heartbeat_without_the_custom_mode_flag_is_unknown() {
        let mut hb = heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 50_593_792);
        hb.base_mode = MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        assert_eq!(FlightMode::from_heartbeat(&hb), FlightMode::Unknown { custom_mode: 50_593_792 });
    }

    #[test]
    fn an_unknown_px4_mode_is_asked_for_by_its_raw_main_and_sub_mode() {
        let orbit = FlightMode::Unknown { custom_mode: px4_custom_mode(3, 1) };
        let params = orbit.set_mode_params(Firmware::Px4, QUAD).unwrap();
        assert_eq!((params.custom_mode, params.custom_sub_mode), (3.0, 1.0));
    }

    #[test]
    fn arbitrary_custom_modes_never_panic_and_known_ones_re_encode_to_the_same_mode() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        for _ in 0..20_000 {
            // splitmix64
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            let custom = (z ^ (z >> 31)) as u32;
            // Small numbers too, where the tables live.
            for custom in [custom, custom % 32, px4_custom_mode((custom % 10) as u8, (custom >> 8) as u8 % 12)] {
                for firmware in [Firmware::Px4, Firmware::ArduPilot, Firmware::Other] {
                    let mode = FlightMode::from_custom_mode(firmware, QUAD, custom);
                    let _ = mode.to_string();
                    if let Ok(again) = mode.to_custom_mode(firmware, QUAD) {
                        assert_eq!(FlightMode::from_custom_mode(firmware, QUAD, again), mode, "{custom:#x}");
                    }
                    let _ = mode.set_mode_params(firmware, QUAD);
                }
            }
        }
    }
}
