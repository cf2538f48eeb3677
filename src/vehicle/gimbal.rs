//! Gimbal: point the camera by pitch and yaw through the gimbal manager
//! (MAVLink gimbal protocol v2, MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW) on PX4,
//! or MAV_CMD_DO_MOUNT_CONTROL on ArduPilot, whose mount library takes it in
//! MAVLink-targeting mode.

use mavlink::dialects::ardupilotmega::MavCmd;

use super::{Vehicle, VehicleError};
use crate::link::command::CommandAck;
use crate::link::modes::Firmware;

/// GIMBAL_MANAGER_FLAGS_YAW_LOCK: yaw is earth-fixed, not relative to the vehicle.
const YAW_LOCK: f32 = 16.0;
/// MAV_MOUNT_MODE_MAVLINK_TARGETING.
const MOUNT_MODE_MAVLINK_TARGETING: f32 = 2.0;

impl Vehicle {
    /// Points the gimbal: pitch in degrees (negative down), yaw in degrees
    /// relative to the vehicle's heading (`earth_fixed_yaw` false) or to north.
    pub async fn point_gimbal(
        &self,
        pitch_deg: f64,
        yaw_deg: f64,
        earth_fixed_yaw: bool,
    ) -> Result<CommandAck, VehicleError> {
        let (pitch, yaw) = (pitch_deg as f32, yaw_deg as f32);
        match self.firmware() {
            Firmware::ArduPilot => {
                // Superseded in MAVLink by the gimbal manager, but the
                // command ArduPilot's mount library takes.
                #[allow(deprecated)]
                let command = MavCmd::MAV_CMD_DO_MOUNT_CONTROL;
                self.command_long(command, [pitch, 0.0, yaw, 0.0, 0.0, 0.0, MOUNT_MODE_MAVLINK_TARGETING]).await
            }
            Firmware::Px4 | Firmware::Other => {
                let flags = if earth_fixed_yaw { YAW_LOCK } else { 0.0 };
                let nan = f32::NAN;
                // Params 3–4 (rates) NaN: no rate limit; param 7: gimbal device id 0 = all.
                self.command_long(MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, [pitch, yaw, nan, nan, flags, 0.0, 0.0])
                    .await
            }
        }
    }
}
