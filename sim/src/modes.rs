//! Flight modes as each autopilot puts them in HEARTBEAT and DO_SET_MODE.
//!
//! PX4: `custom_mode = main << 16 | sub << 24`, with main 4 = AUTO and sub
//! 2 TAKEOFF, 3 LOITER (hold), 4 MISSION, 5 RTL, 6 LAND; `base_mode` has
//! CUSTOM_MODE_ENABLED | STABILIZE | GUIDED | AUTO (29) and gains 128 when
//! armed, as the SITL recordings show. ArduCopter: `custom_mode` is the mode
//! number (3 AUTO, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND).

use crate::config::Flavour;

/// What the vehicle is doing, independent of the autopilot's numbering.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Climbing to the takeoff altitude.
    Takeoff,
    /// Holding position (PX4 AUTO.LOITER, ArduCopter LOITER/GUIDED).
    Hold,
    /// Flying the mission.
    Mission,
    /// Returning to launch.
    ReturnToLaunch,
    /// Landing where it is.
    Land,
}

/// PX4 main mode AUTO.
pub const PX4_MAIN_AUTO: u32 = 4;

/// The HEARTBEAT `custom_mode` of a mode.
pub fn custom_mode(flavour: Flavour, mode: Mode) -> u32 {
    match flavour {
        Flavour::Px4 => {
            let sub = match mode {
                Mode::Takeoff => 2,
                Mode::Hold => 3,
                Mode::Mission => 4,
                Mode::ReturnToLaunch => 5,
                Mode::Land => 6,
            };
            (PX4_MAIN_AUTO << 16) | (sub << 24)
        }
        Flavour::Ardupilot => match mode {
            Mode::Takeoff => 4,
            Mode::Hold => 5,
            Mode::Mission => 3,
            Mode::ReturnToLaunch => 6,
            Mode::Land => 9,
        },
    }
}

/// The mode asked for by DO_SET_MODE's param 2 and 3 (PX4 main/sub) or
/// param 2 (ArduCopter mode number); `None` for modes the simulator does not fly.
pub fn from_command(flavour: Flavour, param2: f32, param3: f32) -> Option<Mode> {
    match flavour {
        Flavour::Px4 => {
            if param2 as u32 != PX4_MAIN_AUTO {
                return None;
            }
            match param3 as u32 {
                2 => Some(Mode::Takeoff),
                3 => Some(Mode::Hold),
                4 => Some(Mode::Mission),
                5 => Some(Mode::ReturnToLaunch),
                6 => Some(Mode::Land),
                _ => None,
            }
        }
        Flavour::Ardupilot => match param2 as u32 {
            3 => Some(Mode::Mission),
            4 | 5 | 16 => Some(Mode::Hold),
            6 => Some(Mode::ReturnToLaunch),
            9 => Some(Mode::Land),
            _ => None,
        },
    }
}

/// HEARTBEAT base_mode flags.
pub fn base_mode(flavour: Flavour, armed: bool) -> u8 {
    let flags = match flavour {
        // CUSTOM_MODE_ENABLED | AUTO | GUIDED | STABILIZE
        Flavour::Px4 => 1 | 4 | 8 | 16,
        // CUSTOM_MODE_ENABLED | STABILIZE | GUIDED (ArduCopter reports these in every auto mode)
        Flavour::Ardupilot => 1 | 8 | 16,
    };
    if armed { flags | 128 } else { flags }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_idle_heartbeat_matches_the_sitl_recording() {
        // shared/data/px4-sitl/facts.json: base_mode 29, custom_mode 50593792 (AUTO.LOITER).
        assert_eq!(custom_mode(Flavour::Px4, Mode::Hold), 50_593_792);
        assert_eq!(base_mode(Flavour::Px4, false), 29);
        assert_eq!(base_mode(Flavour::Px4, true), 157);
    }

    #[test]
    fn set_mode_round_trips_for_both_autopilots() {
        for mode in [Mode::Hold, Mode::Mission, Mode::ReturnToLaunch, Mode::Land] {
            let px4 = custom_mode(Flavour::Px4, mode);
            assert_eq!(from_command(Flavour::Px4, ((px4 >> 16) & 0xff) as f32, (px4 >> 24) as f32), Some(mode));
            let ap = custom_mode(Flavour::Ardupilot, mode);
            assert_eq!(from_command(Flavour::Ardupilot, ap as f32, 0.0), Some(mode));
        }
    }
}
