//! The flight supervisor: drives [`FlightState`] against a live vehicle.
//!
//! One loop owns the state machine, the dataset and the pose buffer. It
//! turns the world into events — telemetry at the autopilot's full rate
//! into the pose buffer, camera reports into stored frames, heartbeat and
//! telemetry into mode, progress, battery, safety, link and landing events,
//! operator commands from MQTT — and hands the machine's actions to a job
//! runner: one vehicle command sequence at a time (upload, arm, a re-shoot
//! flown back to its pose…), except that a return-to-launch cancels
//! whatever runs and goes first. Job results come back as events.
//!
//! Frames come from a MAVLink camera's CAMERA_IMAGE_CAPTURED reports, or
//! from a folder a companion-owned camera's driver writes into
//! ([`crate::capture::folder_camera`]), each file's exposure time put on the
//! vehicle's clock through its SYSTEM_TIME; either way the pose is the
//! telemetry's at exposure.
//!
//! MQTT never slows the loop: publishing is a channel send or a disk
//! append (see [`crate::mqtt`]).

use std::collections::{BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{MavMessage, MavMissionType};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;
use serde_json::json;
use tokio::sync::{broadcast, mpsc};

use super::preflight;
use super::reshots::ReshootLog;
use super::sortie::{SortieMission, follow, next_sortie};
use super::state::{Action, Event, FlightState, Operator, Phase};
use super::watch::Watcher;
use crate::capture::dataset::{
    AddOutcome, CameraInfo, Dataset, DatasetError, DatasetHeader, FrameRecord, Intrinsics, PoseSource, VehicleIdentity,
};
use crate::capture::folder_camera::FolderCamera;
use crate::capture::matching::{MatchTolerance, match_capture, nearest, tolerance_for};
use crate::capture::pose_sync::{self, GimbalAngles, Mount, PoseBuffer};
use crate::geo::{Geodetic, LocalFrame};
use crate::link::Received;
use crate::link::camera::{CaptureTrackerConfig, CapturedImage};
use crate::link::param_file::ParamFile;
use crate::link::timesync::TimeSyncConfig;
use crate::mission::energy;
use crate::mission::path::SafetyEnvelope;
use crate::mission::planner::MissionPlan;
use crate::mqtt::{Command, Mqtt, OperatorCommand};
use crate::vehicle::camera::Camera;
use crate::vehicle::clock::VehicleClock;
use crate::vehicle::{Vehicle, mission::list_to_wire};

/// How often derived events are checked and telemetry published.
const TICK: Duration = Duration::from_millis(100);
/// Disagreement between the gimbal telemetry and the camera's own attitude
/// report beyond which the camera's is taken, degrees.
const MAX_GIMBAL_DISAGREEMENT_DEG: f64 = 2.0;
/// Largest telemetry gap the pose is interpolated across, milliseconds.
const MAX_POSE_GAP_MS: f64 = 250.0;
/// File the supervisor keeps beside the dataset: which sortie is on the
/// vehicle, so a restarted agent can follow it in the air.
const FLIGHT_FILE: &str = "flight.json";

/// Everything a flight needs besides the vehicle.
#[derive(Debug, Clone)]
pub struct FlyConfig {
    /// The plan.
    pub plan: MissionPlan,
    /// SHA-256 of the spec file.
    pub spec_sha256: String,
    /// SHA-256 of the plan (its JSON).
    pub plan_sha256: String,
    /// The capture dataset folder.
    pub out_dir: PathBuf,
    /// Continue the dataset in `out_dir` (same flight, or the next sortie).
    pub resume: bool,
    /// Parameter baseline to check against.
    pub baseline: Option<ParamFile>,
    /// Apply the baseline before checking.
    pub apply_baseline: bool,
    /// Fly despite safety-relevant parameter differences or an unknown battery.
    pub force: bool,
    /// The camera's MAVLink component id.
    pub camera_component: u8,
    /// The camera's mounting.
    pub mount: Mount,
    /// How long to wait for GNSS and home.
    pub preflight_wait: Duration,
    /// How long a re-shoot may take to reach its pose.
    pub reshoot_timeout: Duration,
    /// Take frames from this folder (a companion-owned camera) instead of
    /// the MAVLink camera's reports; re-shoots still trigger through
    /// `camera_component`.
    pub camera_folder: Option<CameraFolder>,
}

/// A companion-owned camera: the folder its driver writes into.
#[derive(Debug, Clone)]
pub struct CameraFolder {
    /// The folder.
    pub dir: PathBuf,
    /// How long after exposure the driver finishes a file (for images
    /// without an EXIF time, which are timed by their file).
    pub file_delay: Duration,
}

/// What a flight did.
#[derive(Debug, Clone, Serialize)]
pub struct FlightSummary {
    /// The final phase.
    pub phase: Phase,
    /// The sortie flown (None when nothing was left to fly).
    pub sortie: Option<usize>,
    /// Captures the sortie planned.
    pub sortie_captures: usize,
    /// Captures stored in the dataset, over all sorties.
    pub stored: usize,
    /// Captures in the whole plan.
    pub planned: usize,
    /// Captures re-shot in this flight.
    pub reshot: Vec<usize>,
    /// Captures given up in this flight.
    pub given_up: Vec<usize>,
    /// The first capture the next sortie starts at, if coverage is incomplete.
    pub resume_capture: Option<usize>,
    /// Images reported that matched no planned capture.
    pub unmatched_images: usize,
    /// Frames tagged from the camera message because telemetry had no pose.
    pub fallback_poses: usize,
}

/// Why a flight could not run at all.
#[derive(Debug, thiserror::Error)]
pub enum FlyError {
    /// The dataset could not be created, resumed or written.
    #[error(transparent)]
    Dataset(#[from] crate::capture::dataset::DatasetError),
    /// Something else, with its reason.
    #[error("{0}")]
    Other(String),
}

#[derive(Debug, Clone, Serialize, serde::Deserialize)]
struct FlightFile {
    sortie: usize,
    first_capture: usize,
    capture_count: usize,
    items: usize,
}

fn now_utc_us() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0)
}

/// Flies one sortie of the plan with `vehicle`, writing the dataset; with
/// `mqtt`, reports to the ground and takes its commands.
pub async fn fly(
    vehicle: Arc<Vehicle>,
    config: FlyConfig,
    mqtt: Option<(Mqtt, mpsc::Receiver<Command>)>,
) -> Result<FlightSummary, FlyError> {
    let plan = &config.plan;
    let spec = &plan.spec;
    let frame = LocalFrame::new(spec.origin);
    let mut dataset = open_dataset(&vehicle, &config)?;
    let stored: BTreeSet<usize> = dataset.frames().iter().map(|f| f.capture_index).collect();
    let (mqtt, mut commands) = match mqtt {
        Some((m, c)) => (Some(m), Some(c)),
        None => (None, None),
    };
    let _ = vehicle.wait_until("home", config.preflight_wait, |t, _| t.home.is_some()).await;
    let home = vehicle
        .telemetry()
        .snapshot()
        .home
        .map(|h| Geodetic { lat_deg: h.lat_deg, lon_deg: h.lon_deg, alt_amsl_m: h.alt_amsl_m })
        .unwrap_or_else(|| frame.geodetic_from_enu(&Vector3::from(plan.home_enu_m)));

    // A restarted agent finds its vehicle flying the sortie it uploaded.
    let joined = if config.resume { join_in_flight(&vehicle, &config, home) } else { None };
    let mission = match joined.clone() {
        Some(m) => m,
        None => match next_sortie(plan, &stored, home).map_err(FlyError::Other)? {
            Some(m) => m,
            None => {
                let summary = FlightSummary {
                    phase: Phase::Finished { complete: true, early: None },
                    sortie: None,
                    sortie_captures: 0,
                    stored: stored.len(),
                    planned: plan.captures.len(),
                    reshot: Vec::new(),
                    given_up: Vec::new(),
                    resume_capture: None,
                    unmatched_images: 0,
                    fallback_poses: 0,
                };
                dataset.close(now_utc_us())?;
                publish_result(&mqtt, &summary, &dataset);
                return Ok(summary);
            }
        },
    };
    let mission = Arc::new(mission);
    let started = Instant::now();
    let (mut state, mut pending) = match joined {
        Some(_) => {
            let seq = vehicle.telemetry().snapshot().mission.map(|m| m.current_seq).unwrap_or(0);
            tracing::info!(seq, "joined sortie {} in flight", mission.sortie.index);
            (FlightState::joined_in_flight(mission.plan.clone(), stored, seq, 0.0), Vec::new())
        }
        None => FlightState::new(mission.plan.clone(), stored),
    };
    let camera = Arc::new(vehicle.camera(config.camera_component, CaptureTrackerConfig::default()));
    let mut frames = match &config.camera_folder {
        None => Frames::Mavlink,
        Some(folder) => {
            // Files from before this flight are an earlier flight's; after a
            // restart, those still inside the pose history are this one's.
            let since = if joined.is_some() {
                std::time::SystemTime::now() - Duration::from_secs_f64(pose_sync::HISTORY_MS / 1000.0)
            } else {
                std::time::SystemTime::now()
            };
            let folder_camera = FolderCamera::open(&folder.dir, since, folder.file_delay)
                .map_err(|e| FlyError::Other(e.to_string()))?;
            Frames::Folder { camera: folder_camera, clock: vehicle.start_clock(TimeSyncConfig::default()) }
        }
    };
    let tolerance = tolerance_for(&plan.captures);
    let envelope = SafetyEnvelope::new(spec, &plan.solid, &frame);
    let mut buffer = PoseBuffer::new(frame.clone(), config.mount, MAX_POSE_GAP_MS);
    let mut telemetry_rx = vehicle.link().subscribe();
    let (job_tx, mut job_rx) = mpsc::unbounded_channel::<Vec<Event>>();
    let mut jobs = Jobs { queue: VecDeque::new(), running: None };
    let context = JobContext {
        vehicle: vehicle.clone(),
        mission: mission.clone(),
        camera: camera.clone(),
        shots: frames.image_count(&camera),
        frame: frame.clone(),
        config: config.clone(),
    };
    let heartbeat = vehicle.heartbeat();
    let mut watcher = Watcher::new(heartbeat.as_ref().is_some_and(|h| h.armed));
    if matches!(state.phase, Phase::Surveying) {
        // Joined in the air: the mode now is where we start from, not news.
        let mode = heartbeat.as_ref().map(|h| h.mode);
        watcher.assume_mode(mode);
        if mode == Some(crate::link::modes::FlightMode::Hold) {
            // The previous agent paused it (a re-shoot or an operator pause).
            pending.push(Action::Report {
                kind: "mission_resumed".into(),
                message: "joined a mission left on hold: resuming it".into(),
            });
            pending.push(Action::ResumeMission { seq: state.current_seq });
        }
    }
    let mut images = ImageLog::default();
    let mut ticker = tokio::time::interval(TICK);
    let mut last_phase = String::new();
    // The operator command being answered (its ack carries the nonce).
    let mut last_nonce: Option<String> = None;

    loop {
        // Actions first: the machine's answer to the last event.
        for action in std::mem::take(&mut pending) {
            match action {
                Action::Report { kind, message } => {
                    tracing::info!(%kind, "{message}");
                    if let Some(m) = &mqtt {
                        let _ = m.publish_event(json!({"kind": kind, "message": message, "time_utc_us": now_utc_us()}));
                    }
                }
                Action::Acknowledge { accepted, reason } => {
                    if let Some((m, nonce)) = mqtt.as_ref().zip(last_nonce.take()) {
                        m.ack_command(&nonce, accepted, &reason);
                    }
                }
                Action::Finish => {}
                Action::Upload => {
                    dataset.start_sortie(mission.sortie.index, now_utc_us())?;
                    jobs.push(Action::Upload, &context, &job_tx);
                }
                other => {
                    if let Action::Reshoot { capture_index } = other {
                        images.reshoots.commanded(capture_index, buffer.latest_position_ms());
                    }
                    jobs.push(other, &context, &job_tx)
                }
            }
        }
        let phase_name = state.phase.name().to_string();
        if phase_name != last_phase {
            tracing::info!(phase = %phase_name, "phase");
            if let Some(m) = &mqtt {
                m.publish_state(json!({"phase": phase_name, "sortie": mission.sortie.index,
                    "stored": state.stored.len(), "planned": plan.captures.len()}));
            }
            last_phase = phase_name;
        }
        if state.phase.is_final() {
            break;
        }
        let now_s = started.elapsed().as_secs_f64();
        tokio::select! {
            Some(events) = job_rx.recv() => {
                jobs.finished(&context, &job_tx);
                // A re-shoot's image may be in the log already: store it first.
                drain_telemetry(&mut telemetry_rx, &mut buffer)?;
                images.store_new(&camera, &mut frames, &mut buffer, &mission, plan, tolerance, &mut dataset, &mut state, &mut pending, now_s).await?;
                for event in events {
                    pending.extend(state.step(event, now_s));
                }
            }
            received = telemetry_rx.recv() => match received {
                Ok(r) => buffer_sample(&mut buffer, &r.message),
                Err(broadcast::error::RecvError::Lagged(n)) => tracing::warn!("pose buffer lagged {n} messages"),
                Err(broadcast::error::RecvError::Closed) => return Err(FlyError::Other("the link closed".into())),
            },
            Some(command) = async { match commands.as_mut() { Some(c) => c.recv().await, None => std::future::pending().await } } => {
                last_nonce = Some(command.nonce.clone());
                let operator = match command.command {
                    OperatorCommand::Pause => Some(Operator::Pause),
                    OperatorCommand::Resume => Some(Operator::Resume),
                    OperatorCommand::Rtl => Some(Operator::ReturnToLaunch),
                    OperatorCommand::Abort => Some(Operator::Abort),
                    OperatorCommand::Status => None,
                };
                match operator {
                    Some(op) => pending.extend(state.step(Event::Operator(op), now_s)),
                    None => pending.push(Action::Acknowledge { accepted: true, reason: format!("phase {}, {} of {} captures stored", state.phase.name(), state.stored.len(), plan.captures.len()) }),
                }
            }
            _ = ticker.tick() => {
                drain_telemetry(&mut telemetry_rx, &mut buffer)?;
                images.store_new(&camera, &mut frames, &mut buffer, &mission, plan, tolerance, &mut dataset, &mut state, &mut pending, now_s).await?;
                let telemetry = vehicle.telemetry().snapshot();
                for event in watcher.events(&telemetry, vehicle.heartbeat().as_ref(), &state, plan, &envelope, &frame) {
                    pending.extend(state.step(event, now_s));
                }
                pending.extend(state.step(Event::Tick, now_s));
                if let Some(m) = &mqtt {
                    m.publish_telemetry(telemetry_json(&vehicle));
                }
            }
        }
    }
    jobs.cancel();
    dataset.close(now_utc_us())?;
    let summary = FlightSummary {
        phase: state.phase.clone(),
        sortie: Some(mission.sortie.index),
        sortie_captures: mission.plan.captures().count(),
        stored: dataset.frames().len(),
        planned: plan.captures.len(),
        reshot: images.reshoots.reshot().collect(),
        given_up: state.given_up.iter().copied().collect(),
        resume_capture: state.resume_capture,
        unmatched_images: images.unmatched,
        fallback_poses: images.fallback,
    };
    publish_result(&mqtt, &summary, &dataset);
    Ok(summary)
}

fn publish_result(mqtt: &Option<Mqtt>, summary: &FlightSummary, dataset: &Dataset) {
    if let Some(m) = mqtt {
        let manifest = serde_json::to_value(dataset.manifest()).unwrap_or_default();
        let _ = m.publish_result(json!({"summary": summary, "manifest": manifest}));
    }
}

fn open_dataset(vehicle: &Vehicle, config: &FlyConfig) -> Result<Dataset, FlyError> {
    if config.resume && has_dataset(&config.out_dir) {
        return Ok(Dataset::resume(&config.out_dir, Some(&config.plan_sha256))?);
    }
    let spec = &config.plan.spec;
    let camera = &spec.camera;
    let header = DatasetHeader {
        schema_version: 1,
        mission_name: spec.name.clone(),
        spec_sha256: config.spec_sha256.clone(),
        plan_sha256: config.plan_sha256.clone(),
        vehicle: VehicleIdentity {
            system_id: vehicle.target().system_id,
            autopilot: format!("{:?}", vehicle.firmware()),
        },
        camera: CameraInfo {
            make: match &config.camera_folder {
                None => "MAVLink camera".to_string(),
                Some(_) => "companion camera".to_string(),
            },
            model: match &config.camera_folder {
                None => format!("component {}", config.camera_component),
                Some(folder) => format!("folder {}", folder.dir.display()),
            },
            focal_length_mm: camera.focal_length_mm,
            intrinsics: Intrinsics {
                fl_x: camera.fx_px(),
                fl_y: camera.fy_px(),
                cx: camera.cx_px(),
                cy: camera.cy_px(),
                w: camera.image_width_px,
                h: camera.image_height_px,
                k1: 0.0,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
            },
        },
        world_origin: spec.origin,
        planned_captures: config.plan.captures.len(),
        started_utc_us: now_utc_us(),
        scene_box_enu_m: {
            let volume = crate::reconstruct::bounds::from_spec(spec);
            Some([volume.min.coords.into(), volume.max.coords.into()])
        },
    };
    Ok(Dataset::create(&config.out_dir, header)?)
}

/// The sortie on the vehicle, when the vehicle is flying the one this
/// dataset's last run uploaded (same item count).
fn join_in_flight(vehicle: &Vehicle, config: &FlyConfig, home: Geodetic) -> Option<SortieMission> {
    let heartbeat = vehicle.heartbeat()?;
    if !heartbeat.armed {
        return None;
    }
    let text = std::fs::read_to_string(config.out_dir.join(FLIGHT_FILE)).ok()?;
    let file: FlightFile = serde_json::from_str(&text).ok()?;
    let plan = &config.plan;
    let frame = LocalFrame::new(plan.spec.origin);
    let envelope = SafetyEnvelope::new(&plan.spec, &plan.solid, &frame);
    let planned = plan.sorties.get(file.sortie)?;
    let sortie = if file.first_capture == planned.first_capture {
        planned.clone()
    } else {
        energy::sortie(plan, &envelope, file.first_capture..file.first_capture + file.capture_count, file.sortie)
    };
    let mission = follow(plan, sortie, home);
    let total = vehicle.telemetry().snapshot().mission.map(|m| m.total).unwrap_or(0);
    (usize::from(total) == mission.items.len() && mission.items.len() == file.items).then_some(mission)
}

/// Feeds the pose buffer with every telemetry message already received.
/// Called before images are tagged: the loop may have been busy (storing a
/// burst of late image reports) while telemetry queued up, and an image
/// whose exposure lies past the newest buffered sample would otherwise be
/// tagged from the camera's own, coarser, message (the demo's dog: 8 frames
/// in one flight, 13 s of vehicle time behind).
fn drain_telemetry(rx: &mut broadcast::Receiver<Received>, buffer: &mut PoseBuffer) -> Result<(), FlyError> {
    loop {
        match rx.try_recv() {
            Ok(r) => buffer_sample(buffer, &r.message),
            Err(broadcast::error::TryRecvError::Lagged(n)) => tracing::warn!("pose buffer lagged {n} messages"),
            Err(broadcast::error::TryRecvError::Empty) => return Ok(()),
            Err(broadcast::error::TryRecvError::Closed) => return Err(FlyError::Other("the link closed".into())),
        }
    }
}

/// Feeds the pose buffer from the autopilot's full-rate messages.
fn buffer_sample(buffer: &mut PoseBuffer, message: &MavMessage) {
    match message {
        MavMessage::GLOBAL_POSITION_INT(m) => {
            let g = Geodetic {
                lat_deg: f64::from(m.lat) * 1e-7,
                lon_deg: f64::from(m.lon) * 1e-7,
                alt_amsl_m: f64::from(m.alt) * 1e-3,
            };
            buffer.push_position(m.time_boot_ms, &g);
        }
        MavMessage::ATTITUDE_QUATERNION(m) => {
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f64::from(m.q1),
                f64::from(m.q2),
                f64::from(m.q3),
                f64::from(m.q4),
            ));
            buffer.push_attitude(m.time_boot_ms, q);
        }
        MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(m) => {
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f64::from(m.q[0]),
                f64::from(m.q[1]),
                f64::from(m.q[2]),
                f64::from(m.q[3]),
            ));
            let (_, pitch, yaw) = q.euler_angles();
            // Yaw in the vehicle frame (flag YAW_IN_VEHICLE_FRAME) is what
            // the stabilised model adds to the heading.
            buffer
                .push_gimbal(m.time_boot_ms, GimbalAngles { pitch_deg: pitch.to_degrees(), yaw_deg: yaw.to_degrees() });
        }
        _ => {}
    }
}

/// Where the frames come from.
enum Frames {
    /// A MAVLink camera's CAMERA_IMAGE_CAPTURED reports.
    Mavlink,
    /// A folder the companion's camera driver writes into; the vehicle's
    /// clock places each file's exposure time on its boot clock.
    Folder { camera: FolderCamera, clock: VehicleClock },
}

impl Frames {
    /// Images taken so far, for a re-shoot to wait on.
    fn image_count(&self, mavlink: &Camera) -> tokio::sync::watch::Receiver<usize> {
        match self {
            Frames::Mavlink => mavlink.image_count(),
            Frames::Folder { camera, .. } => camera.image_count(),
        }
    }

    /// The exposures not yet handed out, and problems to report.
    async fn new_exposures(&mut self, mavlink: &Camera, handled: &BTreeSet<i32>) -> (Vec<Exposure>, Vec<String>) {
        match self {
            Frames::Mavlink => {
                let tracker = mavlink.tracker();
                let tracker = tracker.lock().await;
                let exposures =
                    tracker.images().filter(|i| !handled.contains(&i.image_index)).map(Exposure::from_report).collect();
                (exposures, Vec::new())
            }
            Frames::Folder { camera, clock } => {
                // Without the vehicle's UTC a file's time cannot be placed:
                // leave the files in the folder until SYSTEM_TIME arrives.
                if clock.vehicle_boot_ms_to_utc_us(0).is_none() {
                    return (Vec::new(), Vec::new());
                }
                let (images, mut problems) = camera.poll();
                let mut exposures = Vec::new();
                for image in images {
                    match clock.utc_us_to_vehicle_boot_ms(image.exposure_utc_us) {
                        Some(time_boot_ms) => exposures.push(Exposure {
                            image_index: image.image_index,
                            captured: true,
                            file: Ok(image.path),
                            time_utc_us: image.exposure_utc_us,
                            time_boot_ms,
                            reported: None,
                        }),
                        None => problems.push(format!(
                            "{}: exposure time {} µs UTC is before the vehicle booted",
                            image.path.display(),
                            image.exposure_utc_us
                        )),
                    }
                }
                (exposures, problems)
            }
        }
    }
}

/// One exposure, whichever camera took it.
struct Exposure {
    image_index: i32,
    captured: bool,
    /// The image file, or why it cannot be read.
    file: Result<PathBuf, String>,
    /// UTC of the exposure (0 when unknown).
    time_utc_us: u64,
    /// The vehicle's boot time at exposure.
    time_boot_ms: u32,
    /// The pose the camera itself reported (a MAVLink camera does).
    reported: Option<ReportedPose>,
}

struct ReportedPose {
    geodetic: Geodetic,
    attitude_q_wxyz: [f32; 4],
}

impl Exposure {
    fn from_report(image: &CapturedImage) -> Exposure {
        let file = match image.file_url.strip_prefix("file://") {
            Some(path) => Ok(PathBuf::from(path)),
            None => Err(format!(
                "{:?} is not a file:// URL (MAVLink FTP and HTTP download are not implemented)",
                image.file_url
            )),
        };
        Exposure {
            image_index: image.image_index,
            captured: image.captured,
            file,
            time_utc_us: image.time_utc_us,
            time_boot_ms: image.time_boot_ms,
            reported: Some(ReportedPose {
                geodetic: Geodetic { lat_deg: image.lat_deg, lon_deg: image.lon_deg, alt_amsl_m: image.alt_amsl_m },
                attitude_q_wxyz: image.attitude_q_wxyz,
            }),
        }
    }
}

/// The exposures already handled and what became of them.
#[derive(Default)]
struct ImageLog {
    handled: BTreeSet<i32>,
    unmatched: usize,
    fallback: usize,
    reshoots: ReshootLog,
}

impl ImageLog {
    /// Tags and stores every new exposure.
    #[allow(clippy::too_many_arguments)]
    async fn store_new(
        &mut self,
        camera: &Camera,
        frames: &mut Frames,
        buffer: &mut PoseBuffer,
        mission: &SortieMission,
        plan: &MissionPlan,
        tolerance: MatchTolerance,
        dataset: &mut Dataset,
        state: &mut FlightState,
        pending: &mut Vec<Action>,
        now_s: f64,
    ) -> Result<(), FlyError> {
        let (new, problems) = frames.new_exposures(camera, &self.handled).await;
        for message in problems {
            pending.push(Action::Report { kind: "capture_unreadable".into(), message });
        }
        for image in new {
            self.handled.insert(image.image_index);
            if !image.captured {
                pending.push(Action::Report {
                    kind: "capture_failed".into(),
                    message: format!("image {}: the camera reports a failed capture", image.image_index),
                });
                continue;
            }
            let commanded = GimbalAngles { pitch_deg: mission.pitch_at_seq_deg(state.current_seq), yaw_deg: 0.0 };
            let tagged = match tag(buffer, &image, commanded) {
                Ok(t) => t,
                Err(reason) => {
                    pending.push(Action::Report {
                        kind: "capture_untagged".into(),
                        message: format!("image {}: {reason}; not stored", image.image_index),
                    });
                    continue;
                }
            };
            if tagged.source == PoseSource::CameraMessage {
                self.fallback += 1;
            }
            let centre = tagged.enu_from_camera.translation.vector;
            let forward = tagged.enu_from_camera.rotation * Vector3::z();
            let Some(capture_index) = match_capture(&plan.captures, &centre, &forward, tolerance) else {
                self.unmatched += 1;
                let nearest = nearest(&plan.captures, &centre, &forward)
                    .map(|(i, d, a)| format!(" (nearest: capture {i}, {d:.2} m and {a:.1}° away)"))
                    .unwrap_or_default();
                pending.push(Action::Report {
                    kind: "unplanned_image".into(),
                    message: format!(
                        "image {} at ({:.2}, {:.2}, {:.2}) m matches no planned capture{nearest}",
                        image.image_index, centre.x, centre.y, centre.z
                    ),
                });
                continue;
            };
            let path = match &image.file {
                Ok(path) => path.clone(),
                Err(reason) => {
                    pending.push(Action::Report {
                        kind: "capture_unreadable".into(),
                        message: format!("image {}: {reason}", image.image_index),
                    });
                    continue;
                }
            };
            let q = tagged.enu_from_camera.rotation;
            let record = FrameRecord {
                capture_index,
                image_index: image.image_index,
                sortie: mission.sortie.index,
                time_utc_us: if image.time_utc_us > 0 { image.time_utc_us } else { now_utc_us() },
                lat_deg: tagged.geodetic.lat_deg,
                lon_deg: tagged.geodetic.lon_deg,
                alt_amsl_m: tagged.geodetic.alt_amsl_m,
                position_enu_m: [centre.x, centre.y, centre.z],
                enu_from_camera_wxyz: [q.w, q.i, q.j, q.k],
                gimbal_pitch_deg: tagged.gimbal.pitch_deg,
                gimbal_yaw_deg: tagged.gimbal.yaw_deg,
                pose_source: tagged.source,
                sync_residual_m: tagged.residual.map(|r| r.0),
                sync_residual_deg: tagged.residual.map(|r| r.1),
                reshot: self.reshoots.is_reshoot(capture_index, f64::from(image.time_boot_ms)),
            };
            if let Some((m, deg)) = tagged.residual
                && (m > 0.5 || deg > 2.0 * MAX_GIMBAL_DISAGREEMENT_DEG)
            {
                tracing::warn!(
                    capture_index,
                    image = image.image_index,
                    "pose sync residual {m:.2} m, {deg:.1}° against the camera's own report"
                );
            }
            let outcome = match tokio::task::block_in_place(|| dataset.add_frame(&path, record)) {
                Ok(outcome) => outcome,
                // A broken image file loses that frame, not the flight.
                Err(e) if is_source_error(&e, &path) => {
                    pending.push(Action::Report {
                        kind: "capture_unreadable".into(),
                        message: format!("image {}: {e}", image.image_index),
                    });
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            if outcome == AddOutcome::Duplicate {
                tracing::info!(
                    capture_index,
                    image = image.image_index,
                    "image at ({:.2}, {:.2}, {:.2}) m is capture {capture_index} again: kept the first",
                    centre.x,
                    centre.y,
                    centre.z
                );
            }
            if outcome == AddOutcome::Added {
                self.reshoots.stored(capture_index, f64::from(image.time_boot_ms));
                pending.extend(state.step(Event::FrameStored { capture_index }, now_s));
                pending.push(Action::Report {
                    kind: "capture".into(),
                    message: format!("capture {capture_index} stored (image {})", image.image_index),
                });
            }
        }
        Ok(())
    }
}

/// Whether `error` is about the camera's image at `source` (unreadable or
/// not a JPEG) rather than the dataset itself.
fn is_source_error(error: &DatasetError, source: &Path) -> bool {
    match error {
        DatasetError::Io { path, action, .. } => path == source && *action == "read",
        DatasetError::Exif { path, .. } => path == source,
        _ => false,
    }
}

struct Tagged {
    enu_from_camera: nalgebra::Isometry3<f64>,
    geodetic: Geodetic,
    gimbal: GimbalAngles,
    source: PoseSource,
    residual: Option<(f64, f64)>,
}

/// The camera pose of an exposure: from telemetry when the buffer covers
/// it, else from the camera's own report when it made one.
fn tag(buffer: &PoseBuffer, image: &Exposure, commanded: GimbalAngles) -> Result<Tagged, String> {
    let frame = buffer.frame();
    let time_ms = f64::from(image.time_boot_ms);
    match (buffer.camera_at(time_ms, commanded), buffer.vehicle_at(time_ms), &image.reported) {
        (Ok(pose), Ok(vehicle), reported) => {
            let Some(reported) = reported else {
                return Ok(Tagged {
                    enu_from_camera: pose.enu_from_camera,
                    geodetic: pose.geodetic,
                    gimbal: pose.gimbal,
                    source: PoseSource::Telemetry,
                    residual: None,
                });
            };
            // The message gives the vehicle's position and the camera's
            // attitude at exposure: compare like with like.
            let message_rotation = pose_sync::enu_from_camera_of_message_q(reported.attitude_q_wxyz);
            let reported_enu = frame.enu_from_geodetic(&reported.geodetic);
            let message = nalgebra::Isometry3::from_parts(nalgebra::Translation3::from(reported_enu), message_rotation);
            let ours = nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::from(vehicle.position_enu_m),
                pose.enu_from_camera.rotation,
            );
            let residual = pose_sync::residual(&ours, &message);
            // The gimbal reports at 10 Hz; a shot taken as it moves (a ring
            // change) would get the old angle. The camera stamps its own
            // attitude at exposure: past a few degrees, it is the better one.
            let enu_from_camera = if residual.1 > MAX_GIMBAL_DISAGREEMENT_DEG {
                tracing::info!(
                    image = image.image_index,
                    "gimbal telemetry {:.1}° off the camera's attitude at exposure: using the camera's",
                    residual.1
                );
                nalgebra::Isometry3::from_parts(pose.enu_from_camera.translation, message_rotation)
            } else {
                pose.enu_from_camera
            };
            Ok(Tagged {
                enu_from_camera,
                geodetic: pose.geodetic,
                gimbal: pose.gimbal,
                source: PoseSource::Telemetry,
                residual: Some(residual),
            })
        }
        (Err(e), _, Some(reported)) | (_, Err(e), Some(reported)) => {
            tracing::warn!(image = image.image_index, "{e}; tagging from the camera message");
            let centre = frame.enu_from_geodetic(&reported.geodetic);
            Ok(Tagged {
                enu_from_camera: nalgebra::Isometry3::from_parts(
                    nalgebra::Translation3::from(centre),
                    pose_sync::enu_from_camera_of_message_q(reported.attitude_q_wxyz),
                ),
                geodetic: reported.geodetic,
                gimbal: commanded,
                source: PoseSource::CameraMessage,
                residual: None,
            })
        }
        (Err(e), _, None) | (_, Err(e), None) => Err(format!("no telemetry pose at its exposure ({e})")),
    }
}

fn telemetry_json(vehicle: &Vehicle) -> serde_json::Value {
    let t = vehicle.telemetry().snapshot();
    let stats = vehicle.link().stats();
    json!({
        "time_utc_us": now_utc_us(),
        "position": t.position,
        "attitude": t.attitude,
        "battery": t.battery,
        "mission": t.mission,
        "link": {"alive": vehicle.heartbeat().is_some_and(|h| h.alive), "sequence_gaps": stats.sequence_gaps},
    })
}

/// What a job needs.
#[derive(Clone)]
struct JobContext {
    vehicle: Arc<Vehicle>,
    mission: Arc<SortieMission>,
    /// The camera re-shoots trigger.
    camera: Arc<Camera>,
    /// Images taken so far, from wherever frames come.
    shots: tokio::sync::watch::Receiver<usize>,
    frame: LocalFrame,
    config: FlyConfig,
}

/// One vehicle command sequence at a time; RTL cancels and goes first.
struct Jobs {
    queue: VecDeque<Action>,
    running: Option<tokio::task::JoinHandle<()>>,
}

impl Jobs {
    fn push(&mut self, action: Action, context: &JobContext, done: &mpsc::UnboundedSender<Vec<Event>>) {
        if action == Action::ReturnToLaunch {
            self.cancel();
            self.queue.push_front(action);
        } else {
            self.queue.push_back(action);
        }
        if self.running.is_none() {
            self.start_next(context, done);
        }
    }

    fn finished(&mut self, context: &JobContext, done: &mpsc::UnboundedSender<Vec<Event>>) {
        self.running = None;
        self.start_next(context, done);
    }

    fn start_next(&mut self, context: &JobContext, done: &mpsc::UnboundedSender<Vec<Event>>) {
        if let Some(action) = self.queue.pop_front() {
            let context = context.clone();
            let done = done.clone();
            self.running = Some(tokio::spawn(async move {
                let events = run_job(&context, action).await;
                let _ = done.send(events);
            }));
        }
    }

    fn cancel(&mut self) {
        self.queue.clear();
        if let Some(job) = self.running.take() {
            job.abort();
        }
    }
}

async fn run_job(context: &JobContext, action: Action) -> Vec<Event> {
    tracing::debug!(?action, "job");
    let vehicle = &context.vehicle;
    let mission = &context.mission;
    let config = &context.config;
    let refused = |what: &str, e: &dyn std::fmt::Display| vec![Event::Refused(format!("{what}: {e}"))];
    match action {
        Action::Preflight => {
            let facts =
                match preflight::facts(vehicle, config.baseline.as_ref(), config.apply_baseline, config.preflight_wait)
                    .await
                {
                    Ok(f) => f,
                    Err(e) => return vec![Event::Refused(e)],
                };
            let verdict = preflight::judge(&config.plan, mission, &facts, config.force);
            for note in &verdict.notes {
                tracing::info!("preflight: {note}");
            }
            if verdict.refusals.is_empty() {
                vec![Event::PreflightPassed]
            } else {
                vec![Event::Refused(format!("preflight: {}", verdict.refusals.join("; ")))]
            }
        }
        Action::Upload => {
            let wire = match list_to_wire(&mission.items, MavMissionType::MAV_MISSION_TYPE_MISSION) {
                Ok(w) => w,
                Err(e) => return refused("mission items", &e),
            };
            if let Err(e) = vehicle.upload_verified(wire, MavMissionType::MAV_MISSION_TYPE_MISSION).await {
                return refused("upload", &e);
            }
            let file = FlightFile {
                sortie: mission.sortie.index,
                first_capture: mission.sortie.first_capture,
                capture_count: mission.sortie.capture_count,
                items: mission.items.len(),
            };
            let bytes = serde_json::to_vec_pretty(&file).unwrap_or_default();
            if let Err(e) = crate::fs_atomic::write(&config.out_dir.join(FLIGHT_FILE), &bytes) {
                return refused("recording the sortie", &e);
            }
            vec![Event::Uploaded]
        }
        Action::Arm => {
            // An autopilot says why it refuses in a STATUSTEXT ("Preflight
            // Fail: ..."); the crew needs that, not only DENIED.
            let mut texts = vehicle.telemetry().status_texts();
            let outcome = match vehicle.arm(false).await {
                Ok(_) => vehicle.wait_armed(true, Duration::from_secs(5)).await.map_err(|e| e.to_string()),
                Err(e) => Err(e.to_string()),
            };
            match outcome {
                Ok(()) => vec![Event::Armed],
                Err(e) => {
                    let why = autopilot_complaints(&mut texts, Duration::from_millis(500)).await;
                    let e = if why.is_empty() { e } else { format!("{e}; the autopilot says: {}", why.join("; ")) };
                    refused("arm", &e)
                }
            }
        }
        Action::StartMission => match start_mission(vehicle, mission.items.len() as u16).await {
            Ok(()) => vec![Event::MissionStarted],
            Err(e) => refused("mission start", &e),
        },
        Action::Hold => match vehicle.pause_mission().await {
            Ok(()) => Vec::new(),
            Err(e) => refused("hold", &e),
        },
        Action::ResumeMission { seq } => {
            // The autopilot flies straight to its current item: from where a
            // pause or an interrupted re-shoot left the vehicle that line may
            // cross the structure, so go around first.
            if let Err(e) = approach_item(context, seq).await {
                return refused("approach to the mission", &e);
            }
            // A re-shoot moved the gimbal: set it back to what the mission
            // had commanded at this item before continuing.
            let pitch = mission.pitch_at_seq_deg(seq);
            if let Err(e) = vehicle.point_gimbal(pitch, 0.0, false).await {
                return refused("gimbal", &e);
            }
            match vehicle.resume_mission_from(seq).await {
                Ok(()) => Vec::new(),
                Err(e) => refused("mission resume", &e),
            }
        }
        Action::ReturnToLaunch => match vehicle.return_to_launch().await {
            Ok(_) => Vec::new(),
            Err(e) => refused("return to launch", &e),
        },
        Action::Reshoot { capture_index } => {
            match reshoot(context, capture_index).await {
                Ok(()) => tracing::info!(capture_index, "re-shot"),
                Err(e) => tracing::warn!(capture_index, "re-shoot failed: {e}"),
            }
            vec![Event::ReshootDone { capture_index }]
        }
        Action::Report { .. } | Action::Acknowledge { .. } | Action::Finish => Vec::new(),
    }
}

/// Attempts at a mission start before its refusal is final.
const START_ATTEMPTS: usize = 3;

/// Starts the uploaded mission of `total` items, from the ground.
///
/// An autopilot disarms a vehicle left armed on the ground (PX4's
/// COM_DISARM_PRFLT, 10 s by default): on a lossy link the readiness wait
/// and the retried commands can outlast it, and the start is then denied.
/// The vehicle is still on the ground, so it is armed again and the start
/// retried, up to [`START_ATTEMPTS`] times. A start whose acknowledgement
/// was lost but which the vehicle took (armed, in mission mode) counts as
/// started. Anything else is refused: the vehicle never left the ground.
async fn start_mission(vehicle: &Vehicle, total: u16) -> Result<(), String> {
    let started = |hb: Option<&crate::link::heartbeat::AutopilotState>| {
        hb.is_some_and(|h| h.armed && h.mode == crate::link::modes::FlightMode::Mission)
    };
    let mut attempt = 1;
    loop {
        let error = match vehicle.start_mission(total).await {
            Ok(()) => return Ok(()),
            Err(e) => e.to_string(),
        };
        // The heartbeat that shows the outcome may be a second away.
        if vehicle.wait_until("the mission to start", Duration::from_millis(1500), |_, hb| started(hb)).await.is_ok() {
            tracing::info!("mission start not acknowledged ({error}), but the vehicle is flying it");
            return Ok(());
        }
        if attempt == START_ATTEMPTS {
            return Err(format!("{error} ({attempt} attempts)"));
        }
        attempt += 1;
        if vehicle.heartbeat().is_some_and(|h| !h.armed) {
            tracing::warn!("mission start failed ({error}) and the vehicle disarmed on the ground; arming again");
            vehicle.arm(false).await.map_err(|e| format!("{error}; arming again: {e}"))?;
            vehicle
                .wait_armed(true, Duration::from_secs(5))
                .await
                .map_err(|e| format!("{error}; arming again: {e}"))?;
        } else {
            tracing::warn!("mission start failed ({error}); trying again");
        }
    }
}

/// The warnings and errors the autopilot sent (STATUSTEXT, severity
/// WARNING or worse), waiting up to `wait` for the first.
async fn autopilot_complaints(
    texts: &mut tokio::sync::broadcast::Receiver<crate::vehicle::telemetry::StatusText>,
    wait: Duration,
) -> Vec<String> {
    use mavlink::dialects::ardupilotmega::MavSeverity;
    let deadline = tokio::time::Instant::now() + wait;
    let mut complaints = Vec::new();
    while let Ok(Ok(text)) = tokio::time::timeout_at(deadline, texts.recv()).await {
        if (text.severity as u8) <= (MavSeverity::MAV_SEVERITY_WARNING as u8) {
            complaints.push(text.text);
            // The rest of a burst arrives with it.
            if let Ok(Ok(more)) = tokio::time::timeout(Duration::from_millis(50), texts.recv()).await
                && (more.severity as u8) <= (MavSeverity::MAV_SEVERITY_WARNING as u8)
            {
                complaints.push(more.text);
            }
            break;
        }
    }
    complaints
}

/// Flies back to a planned capture pose — around the structure when the
/// straight line would break the standoff — and shoots it.
async fn reshoot(context: &JobContext, capture_index: usize) -> Result<(), String> {
    let vehicle = &context.vehicle;
    let plan = &context.config.plan;
    let capture = plan.captures.get(capture_index).ok_or("no such capture")?;
    let target = Vector3::from(capture.position_enu_m);
    let frame = &context.frame;
    let here =
        vehicle.telemetry().snapshot().position.map(|p| frame.enu_from_geodetic(&p.geodetic())).ok_or("no position")?;
    let envelope = SafetyEnvelope::new(&plan.spec, &plan.solid, frame);
    for via in envelope.route(&here, &target) {
        fly_to(context, via, None, 0.5).await?;
    }
    vehicle.point_gimbal(capture.gimbal_pitch_deg, 0.0, false).await.map_err(|e| e.to_string())?;
    fly_to(context, target, Some(capture.yaw_deg), 0.3).await?;
    // Let the gimbal and the vehicle settle before the shot.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut count = context.shots.clone();
    let before = *count.borrow();
    vehicle.capture(&context.camera).await.map_err(|e| e.to_string())?;
    let shot = tokio::time::timeout(Duration::from_secs(10), count.wait_for(|n| *n > before))
        .await
        .map_err(|_| "no image within 10 s".to_string())
        .and_then(|r| r.map(|_| ()).map_err(|e| e.to_string()));
    // Back where the mission was left, around the structure again: the
    // autopilot resumes with a straight line to its current item, which
    // from here could cross the structure.
    for via in envelope.route(&target, &here) {
        fly_to(context, via, None, 0.5).await?;
    }
    fly_to(context, here, None, 0.5).await?;
    shot
}

/// Flies around the structure toward mission item `seq` (or the next item
/// with a position) when the straight line there would break the standoff.
async fn approach_item(context: &JobContext, seq: u16) -> Result<(), String> {
    let plan = &context.config.plan;
    let Some(item) = context.mission.items.iter().skip(usize::from(seq)).find(|i| i.has_position()) else {
        return Ok(());
    };
    let frame = &context.frame;
    let horizontal = frame.enu_from_geodetic(&Geodetic {
        lat_deg: item.params[4],
        lon_deg: item.params[5],
        alt_amsl_m: plan.spec.origin.alt_amsl_m,
    });
    // Item altitudes are relative to home (the plan's launch point).
    let target = Vector3::new(horizontal.x, horizontal.y, plan.home_enu_m[2] + item.params[6]);
    let Some(p) = context.vehicle.telemetry().snapshot().position else { return Ok(()) };
    let here = frame.enu_from_geodetic(&p.geodetic());
    let envelope = SafetyEnvelope::new(&plan.spec, &plan.solid, frame);
    for via in envelope.route(&here, &target) {
        fly_to(context, via, None, 0.5).await?;
    }
    Ok(())
}

/// Repositions to `target` (local ENU) and waits until within `radius_m`
/// (and 3° of `yaw_deg` when given).
async fn fly_to(context: &JobContext, target: Vector3<f64>, yaw_deg: Option<f64>, radius_m: f64) -> Result<(), String> {
    let frame = context.frame.clone();
    let g = frame.geodetic_from_enu(&target);
    context.vehicle.reposition(g.lat_deg, g.lon_deg, g.alt_amsl_m, yaw_deg).await.map_err(|e| e.to_string())?;
    context
        .vehicle
        .wait_until("the re-shoot pose", context.config.reshoot_timeout, move |t, _| {
            let (Some(p), Some(a)) = (t.position, t.attitude) else { return false };
            let here = frame.enu_from_geodetic(&p.geodetic());
            let yaw_ok = yaw_deg.is_none_or(|y| ((a.yaw_deg - y + 540.0).rem_euclid(360.0) - 180.0).abs() < 3.0);
            (here - target).norm() < radius_m && yaw_ok
        })
        .await
        .map_err(|e| e.to_string())
}

/// Whether `dir` holds a dataset a `--resume` can continue.
pub fn has_dataset(dir: &Path) -> bool {
    dir.join(crate::capture::dataset::JOURNAL_FILE).exists()
}
