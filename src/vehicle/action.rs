//! Actions: arm, disarm, take off, land, return to launch, hold, set a
//! flight mode, reposition — each one command with the autopilot's
//! conventions, acknowledged or a typed error.
//!
//! PX4 and ArduPilot differ in what a takeoff needs: PX4 takes
//! MAV_CMD_NAV_TAKEOFF while armed, with an altitude above mean sea level
//! (param 7; NaN for MIS_TAKEOFF_ALT), and flies it in AUTO.TAKEOFF;
//! ArduCopter takes it only in GUIDED, with an altitude above home. Hold is
//! PX4's AUTO.LOITER and ArduCopter's BRAKE-then-LOITER (LOITER here, which
//! needs a position estimate, as an inspection flight always has).

use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavCmd, MavFrame};

use super::{Vehicle, VehicleError};
use crate::link::command::CommandAck;
use crate::link::modes::{Firmware, FlightMode};

/// MAV_CMD_COMPONENT_ARM_DISARM param 2 that overrides preflight checks
/// (PX4 and ArduPilot both use this magic number).
const FORCE_MAGIC: f32 = 21196.0;

impl Vehicle {
    /// Arms the motors. `force` skips the autopilot's preflight checks —
    /// for tests on a bench only.
    pub async fn arm(&self, force: bool) -> Result<CommandAck, VehicleError> {
        let p2 = if force { FORCE_MAGIC } else { 0.0 };
        self.command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0]).await
    }

    /// Disarms the motors (autopilots refuse in flight unless `force`).
    pub async fn disarm(&self, force: bool) -> Result<CommandAck, VehicleError> {
        let p2 = if force { FORCE_MAGIC } else { 0.0 };
        self.command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0]).await
    }

    /// Takes off to `relative_alt_m` above home (None: the autopilot's default).
    pub async fn takeoff(&self, relative_alt_m: Option<f64>) -> Result<CommandAck, VehicleError> {
        match self.firmware() {
            Firmware::ArduPilot => {
                self.set_mode(FlightMode::Offboard).await?;
                let alt = relative_alt_m.ok_or_else(|| {
                    VehicleError::Unsupported("ArduCopter needs an explicit takeoff altitude".to_string())
                })?;
                self.command_long(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt as f32]).await
            }
            Firmware::Px4 | Firmware::Other => {
                let alt_amsl = match relative_alt_m {
                    Some(rel) => {
                        let home = self.telemetry().snapshot().home.ok_or_else(|| {
                            VehicleError::Unsupported("no HOME_POSITION yet: cannot place the takeoff altitude".into())
                        })?;
                        (home.alt_amsl_m + rel) as f32
                    }
                    None => f32::NAN,
                };
                let nan = f32::NAN;
                self.command_long(MavCmd::MAV_CMD_NAV_TAKEOFF, [nan, 0.0, 0.0, nan, nan, nan, alt_amsl]).await
            }
        }
    }

    /// Lands where it is.
    pub async fn land(&self) -> Result<CommandAck, VehicleError> {
        let nan = f32::NAN;
        let params = match self.firmware() {
            // ArduPilot rejects NaN outside param 4.
            Firmware::ArduPilot => [0.0; 7],
            Firmware::Px4 | Firmware::Other => [0.0, 0.0, 0.0, nan, nan, nan, nan],
        };
        self.command_long(MavCmd::MAV_CMD_NAV_LAND, params).await
    }

    /// Returns to launch (the autopilot's RTL behaviour and altitude).
    pub async fn return_to_launch(&self) -> Result<CommandAck, VehicleError> {
        self.command_long(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]).await
    }

    /// Holds position (PX4 AUTO.LOITER, ArduCopter LOITER).
    pub async fn hold(&self) -> Result<CommandAck, VehicleError> {
        self.set_mode(FlightMode::Hold).await
    }

    /// Asks for a flight mode with MAV_CMD_DO_SET_MODE.
    pub async fn set_mode(&self, mode: FlightMode) -> Result<CommandAck, VehicleError> {
        let params = mode.set_mode_params(self.firmware(), self.autopilot().vehicle_type)?;
        self.command_long(MavCmd::MAV_CMD_DO_SET_MODE, params.params()).await
    }

    /// Flies to a position and holds there (MAV_CMD_DO_REPOSITION as
    /// COMMAND_INT, so the position keeps its 1 cm resolution). Altitude
    /// above mean sea level; `yaw_deg` None keeps the current heading.
    pub async fn reposition(
        &self,
        lat_deg: f64,
        lon_deg: f64,
        alt_amsl_m: f64,
        yaw_deg: Option<f64>,
    ) -> Result<CommandAck, VehicleError> {
        if self.firmware() == Firmware::ArduPilot {
            // ArduCopter accepts DO_REPOSITION in GUIDED only.
            self.set_mode(FlightMode::Offboard).await?;
        }
        // Param 2 bit 0 (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE): switch to hold mode and go.
        let yaw = yaw_deg.map(|y| y as f32).unwrap_or(f32::NAN);
        self.command_int(
            MavCmd::MAV_CMD_DO_REPOSITION,
            MavFrame::MAV_FRAME_GLOBAL,
            [-1.0, 1.0, 0.0, yaw],
            (lat_deg * 1e7).round() as i32,
            (lon_deg * 1e7).round() as i32,
            alt_amsl_m as f32,
        )
        .await
    }

    /// Waits until the heartbeat says armed (`true`) or disarmed.
    pub async fn wait_armed(&self, armed: bool, timeout: Duration) -> Result<(), VehicleError> {
        let what = if armed { "the vehicle to arm" } else { "the vehicle to disarm" };
        self.wait_until(what, timeout, |_, hb| hb.is_some_and(|h| h.armed == armed)).await
    }

    /// Waits until the heartbeat reports `mode`.
    pub async fn wait_mode(&self, mode: FlightMode, timeout: Duration) -> Result<(), VehicleError> {
        self.wait_until(&format!("flight mode {}", mode.name()), timeout, |_, hb| hb.is_some_and(|h| h.mode == mode))
            .await
    }
}
