//! The simulator's configuration: every behaviour and fault is a field here
//! (and a flag of the `twinspect-sim` binary). Defaults give a clean PX4
//! quadrotor at the PX4 SITL home with RTK-grade GNSS.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::faults::LinkFaults;
use crate::geo::Geodetic;

/// Which flight stack to imitate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Flavour {
    /// PX4: custom mode main/sub, MISSION_REQUEST for item 0, PX4's rejections.
    #[default]
    Px4,
    /// ArduCopter: mode numbers, home at mission seq 0, CONDITION_YAW.
    Ardupilot,
}

/// GNSS error model: white noise plus a slowly wandering bias (first-order
/// Gauss–Markov), per axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssModel {
    /// Standard deviation of the white noise, horizontal, metres.
    pub noise_horizontal_m: f64,
    /// Standard deviation of the white noise, vertical, metres.
    pub noise_vertical_m: f64,
    /// Standard deviation of the wandering bias, metres.
    pub bias_m: f64,
    /// Correlation time of the bias, seconds.
    pub bias_time_s: f64,
    /// Attitude noise (each axis), degrees.
    pub attitude_noise_deg: f64,
}

impl Default for GnssModel {
    /// RTK-grade: about 2 cm.
    fn default() -> Self {
        GnssModel {
            noise_horizontal_m: 0.01,
            noise_vertical_m: 0.015,
            bias_m: 0.01,
            bias_time_s: 60.0,
            attitude_noise_deg: 0.05,
        }
    }
}

/// The camera component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Sensor width, millimetres (square pixels: the height follows).
    pub sensor_width_mm: f64,
    /// Lens focal length, millimetres.
    pub focal_length_mm: f64,
    /// Camera position in the body frame (forward, right, down), metres.
    pub mount_offset_frd_m: [f64; 3],
    /// Delay from the trigger to the middle of the exposure, milliseconds.
    pub trigger_latency_ms: f64,
    /// Probability that a capture fails (capture_result 0, no file).
    pub failure_probability: f64,
    /// Time from the exposure until the camera reports the image
    /// (CAMERA_IMAGE_CAPTURED), simulated milliseconds, when longer than the
    /// render: a camera whose storage writes are slow. 0: the report goes
    /// out as soon as the image is rendered and written.
    pub report_latency_ms: f64,
    /// Where images are written; a temporary folder when unset.
    pub image_dir: Option<PathBuf>,
    /// `jpg` or `png`.
    pub format: String,
    /// Supersampling per axis.
    pub supersampling: u32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width_px: 640,
            height_px: 480,
            // The world's default camera, which missions/sim-*.toml describe:
            // 10 µm pixels behind a 4.8 mm lens, fx = 480 px.
            sensor_width_mm: crate::world::SIM_SENSOR_WIDTH_MM,
            focal_length_mm: crate::world::SIM_FOCAL_LENGTH_MM,
            mount_offset_frd_m: [0.1, 0.0, 0.05],
            trigger_latency_ms: 30.0,
            failure_probability: 0.0,
            report_latency_ms: 0.0,
            image_dir: None,
            format: "jpg".to_string(),
            supersampling: 1,
        }
    }
}

/// Battery model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryConfig {
    /// Energy when full, watt-hours.
    pub capacity_wh: f64,
    /// Charge at start, fraction.
    pub initial_fraction: f64,
    /// Power while flying, watts.
    pub flight_power_w: f64,
    /// Power on the ground while armed, watts.
    pub idle_power_w: f64,
    /// Extra drop of the reported voltage under load, volts ("battery sag").
    pub sag_v: f64,
}

impl Default for BatteryConfig {
    fn default() -> Self {
        BatteryConfig {
            capacity_wh: 80.0,
            initial_fraction: 1.0,
            flight_power_w: 250.0,
            idle_power_w: 20.0,
            sag_v: 0.0,
        }
    }
}

/// Command faults.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandFaults {
    /// MAV_CMD ids that are always DENIED.
    pub denied: Vec<u16>,
    /// MAV_CMD ids answered TEMPORARILY_REJECTED the first `temporarily_rejected_times` times.
    pub temporarily_rejected: Vec<u16>,
    /// How often a temporarily rejected command is refused before it is accepted.
    pub temporarily_rejected_times: u32,
    /// Send MISSION_ACK(ACCEPTED) one item before the upload is complete (a real firmware bug pattern).
    pub early_mission_ack: bool,
    /// Stop sending heartbeats during these `[start_s, end_s]` windows (simulated seconds).
    pub heartbeat_gaps_s: Vec<[f64; 2]>,
}

/// Everything the simulator needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// `udpin:HOST:PORT` (wait for the peer; port 0 picks a free one) or `udpout:HOST:PORT` (send to the peer).
    pub link: String,
    /// Which autopilot to imitate.
    pub flavour: Flavour,
    /// MAVLink system id of the vehicle.
    pub system_id: u8,
    /// Home (and start) position; by default the scene origin, else PX4 SITL's.
    pub home: Option<Geodetic>,
    /// Heading at start, degrees.
    pub initial_yaw_deg: f64,
    /// Simulated seconds per real second.
    pub time_scale: f64,
    /// Seed of every random process.
    pub seed: u64,
    /// Scene name (`tower`, `dog`, `chair`) or scene file.
    pub scene: Option<String>,
    /// `reference` or `damaged`.
    pub variant: String,
    /// GNSS error model.
    pub gnss: GnssModel,
    /// Camera.
    pub camera: CameraConfig,
    /// Run the camera component (compid 100); off when an external camera
    /// (e.g. `twinspect-sim camera`) is attached, and mission shots are then
    /// forwarded to it as DO_DIGICAM_CONTROL, as PX4 does.
    pub camera_enabled: bool,
    /// Battery.
    pub battery: BatteryConfig,
    /// Faults on datagrams from the vehicle.
    pub faults_out: LinkFaults,
    /// Faults on datagrams to the vehicle.
    pub faults_in: LinkFaults,
    /// Command and protocol faults.
    pub command_faults: CommandFaults,
    /// Record everything sent and received here.
    pub tlog: Option<PathBuf>,
    /// Parameters persist here between runs (PX4 keeps them in flash).
    pub params_file: Option<PathBuf>,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            link: "udpin:127.0.0.1:0".to_string(),
            flavour: Flavour::Px4,
            system_id: 1,
            home: None,
            initial_yaw_deg: 0.0,
            time_scale: 1.0,
            seed: 1,
            scene: None,
            variant: "reference".to_string(),
            gnss: GnssModel::default(),
            camera: CameraConfig::default(),
            camera_enabled: true,
            battery: BatteryConfig::default(),
            faults_out: LinkFaults::default(),
            faults_in: LinkFaults::default(),
            command_faults: CommandFaults::default(),
            tlog: None,
            params_file: None,
        }
    }
}

/// PX4 SITL's default home (the recordings in `shared/data/px4-sitl`).
pub const PX4_SITL_HOME: Geodetic = Geodetic { lat_deg: 47.397742, lon_deg: 8.545594, alt_amsl_m: 488.0 };
