//! The camera component's behaviour, shared by the full simulator and the
//! camera-only mode: scheduling exposures (trigger latency, intervals),
//! taking the pose at exposure time, rendering off the event loop, writing
//! the image and `truth.json`, and the CAMERA_* messages. It owns no socket:
//! callers send what it returns.

use std::path::PathBuf;
use std::sync::Arc;

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::sync::mpsc;

use crate::camera::{self, Intrinsics, SceneView, TruthFile, TruthFrame};
use crate::config::{CameraConfig, SimConfig};
use crate::geo::{Enu, Geodetic};
use crate::vehicle::Truth;

/// Where the vehicle says it is at exposure (what PX4 fills CAMERA_IMAGE_CAPTURED with).
#[derive(Debug, Clone, Copy, Default)]
pub struct ReportedPosition {
    /// Latitude, degrees × 1e7.
    pub lat: i32,
    /// Longitude, degrees × 1e7.
    pub lon: i32,
    /// Altitude AMSL, millimetres.
    pub alt: i32,
    /// Altitude above home, millimetres.
    pub relative_alt: i32,
}

type Done = (CAMERA_IMAGE_CAPTURED_DATA, Option<TruthFrame>);

/// The camera.
pub struct CameraComponent {
    config: CameraConfig,
    intrinsics: Intrinsics,
    scene: Option<Arc<dyn SceneView>>,
    scene_frame: Enu,
    vehicle_frame: Enu,
    image_dir: PathBuf,
    format: String,
    next_index: i32,
    pending: Vec<f64>,
    captured: Vec<CAMERA_IMAGE_CAPTURED_DATA>,
    /// Rendered images whose reports wait for `report_latency_ms`: (due
    /// simulated seconds, report).
    written: Vec<(f64, CAMERA_IMAGE_CAPTURED_DATA)>,
    truth: TruthFile,
    rng: ChaCha8Rng,
    done_tx: mpsc::UnboundedSender<Done>,
    done_rx: mpsc::UnboundedReceiver<Done>,
    in_flight: usize,
}

impl CameraComponent {
    /// A camera seeing `scene`, on a vehicle whose truth is kept in ENU about `vehicle_origin`.
    pub fn new(
        config: &SimConfig,
        scene: Option<Arc<dyn SceneView>>,
        image_dir: PathBuf,
        vehicle_origin: Geodetic,
    ) -> Self {
        let origin = scene.as_ref().map(|s| s.origin()).unwrap_or(vehicle_origin);
        let (done_tx, done_rx) = mpsc::unbounded_channel();
        CameraComponent {
            intrinsics: camera::intrinsics_of(&config.camera),
            config: config.camera.clone(),
            scene,
            scene_frame: Enu::new(origin),
            vehicle_frame: Enu::new(vehicle_origin),
            image_dir,
            format: if config.camera.format == "png" { "png".to_string() } else { "jpg".to_string() },
            next_index: 0,
            pending: Vec::new(),
            captured: Vec::new(),
            written: Vec::new(),
            truth: TruthFile { origin, frames: Vec::new() },
            rng: ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(100)),
            done_tx,
            done_rx,
            in_flight: 0,
        }
    }

    /// Schedules a shot triggered at `at_s` (simulated): it is exposed after the trigger latency.
    pub fn trigger(&mut self, at_s: f64) {
        self.pending.push(at_s + self.config.trigger_latency_ms / 1e3);
    }

    /// The camera's HEARTBEAT.
    pub fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_CAMERA,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    /// Handles a COMMAND_LONG addressed to the camera; returns the replies (ACK last).
    pub fn on_command(
        &mut self,
        now_s: f64,
        time_boot_ms: u32,
        from: (u8, u8),
        c: &COMMAND_LONG_DATA,
    ) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let result = match c.command {
            MavCmd::MAV_CMD_IMAGE_START_CAPTURE => {
                let count = c.param3.max(1.0) as u32;
                let interval = f64::from(c.param2).max(0.0);
                for k in 0..count.min(1000) {
                    self.trigger(now_s + interval * f64::from(k));
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            // PX4 forwards a mission's camera items to the camera as DO_DIGICAM_CONTROL (param 5 = shoot).
            MavCmd::MAV_CMD_DO_DIGICAM_CONTROL => {
                if c.param5 > 0.5 {
                    self.trigger(now_s);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let reply = match c.param1 as u32 {
                    CAMERA_INFORMATION_DATA::ID => Some(MavMessage::CAMERA_INFORMATION(self.information(time_boot_ms))),
                    CAMERA_CAPTURE_STATUS_DATA::ID => {
                        Some(MavMessage::CAMERA_CAPTURE_STATUS(CAMERA_CAPTURE_STATUS_DATA {
                            time_boot_ms,
                            image_interval: 0.0,
                            recording_time_ms: 0,
                            available_capacity: 100_000.0,
                            image_status: u8::from(self.in_flight > 0),
                            video_status: 0,
                            image_count: self.captured.len() as i32,
                            camera_device_id: 0,
                        }))
                    }
                    CAMERA_IMAGE_CAPTURED_DATA::ID => {
                        let index = c.param2 as i32;
                        self.captured
                            .iter()
                            .find(|m| m.image_index == index)
                            .cloned()
                            .map(MavMessage::CAMERA_IMAGE_CAPTURED)
                    }
                    _ => None,
                };
                match reply {
                    Some(m) => {
                        out.push(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: from.0,
            target_component: from.1,
        }));
        out
    }

    /// Whether an exposure is due at `now_s`.
    pub fn exposure_due(&self, now_s: f64) -> bool {
        self.pending.iter().any(|t| *t <= now_s)
    }

    /// Takes every exposure due at `now_s` from `truth`; starts the renders and
    /// returns the CAMERA_TRIGGER messages.
    pub fn expose_due(
        &mut self,
        now_s: f64,
        time_utc_us: u64,
        truth: &Truth,
        reported: ReportedPosition,
    ) -> Vec<MavMessage> {
        let due = self.pending.iter().filter(|t| **t <= now_s).count();
        self.pending.retain(|t| *t > now_s);
        let mut triggers = Vec::new();
        for _ in 0..due {
            let index = self.next_index;
            self.next_index += 1;
            let pose = camera::camera_pose(truth, &self.config, &self.vehicle_frame, &self.scene_frame);
            let q = camera::ned_from_camera_frd(&pose);
            let fails =
                self.config.failure_probability > 0.0 && self.rng.random_bool(self.config.failure_probability.min(1.0));
            let file = camera::image_file_name(index, &self.format);
            let path = self.image_dir.join(&file);
            let mut captured = CAMERA_IMAGE_CAPTURED_DATA {
                time_utc: time_utc_us,
                time_boot_ms: (now_s * 1e3) as u32,
                lat: reported.lat,
                lon: reported.lon,
                alt: reported.alt,
                relative_alt: reported.relative_alt,
                q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                image_index: index,
                camera_id: 0,
                capture_result: MavBool::MAV_BOOL_FALSE,
                file_url: "".into(),
            };
            // CAMERA_TRIGGER goes out at exposure, the image report when the file exists.
            triggers
                .push(MavMessage::CAMERA_TRIGGER(CAMERA_TRIGGER_DATA { time_usec: time_utc_us, seq: index as u32 }));
            let done = self.done_tx.clone();
            self.in_flight += 1;
            match (&self.scene, fails) {
                (Some(scene), false) => {
                    let scene = scene.clone();
                    let intrinsics = self.intrinsics;
                    let supersampling = self.config.supersampling.max(1);
                    let format = self.format.clone();
                    let scene_frame = self.scene_frame;
                    let gnss_bias_enu_m = truth.gnss_bias_enu_m;
                    tokio::task::spawn_blocking(move || {
                        let image = scene.render(&intrinsics, &pose, supersampling);
                        let frame = match camera::save_image(&image, &path, &format, time_utc_us) {
                            Ok(()) => {
                                captured.capture_result = MavBool::MAV_BOOL_TRUE;
                                captured.file_url = format!("file://{}", path.display()).as_str().into();
                                Some(TruthFrame::new(
                                    file,
                                    index,
                                    time_utc_us,
                                    &pose,
                                    &scene_frame,
                                    &intrinsics,
                                    &gnss_bias_enu_m,
                                ))
                            }
                            Err(e) => {
                                tracing::warn!("image {index}: {e}");
                                None
                            }
                        };
                        let _ = done.send((captured, frame));
                    });
                }
                _ => {
                    let _ = done.send((captured, None));
                }
            }
        }
        triggers
    }

    /// CAMERA_IMAGE_CAPTURED for every image rendered and due at `now_s`
    /// (simulated; see `report_latency_ms`), in the order they became due
    /// (`truth.json` is rewritten first, so the file a message names is described).
    pub fn finished(&mut self, now_s: f64) -> Vec<MavMessage> {
        let mut wrote = false;
        let latency_s = self.config.report_latency_ms.max(0.0) / 1e3;
        while let Ok((captured, frame)) = self.done_rx.try_recv() {
            self.in_flight -= 1;
            if let Some(frame) = frame {
                self.truth.frames.push(frame);
                wrote = true;
            }
            let due_s = f64::from(captured.time_boot_ms) / 1e3 + latency_s;
            self.written.push((due_s, captured));
        }
        if wrote && let Err(e) = self.truth.write(&self.image_dir) {
            tracing::warn!("truth.json: {e}");
        }
        // Stable: renders that finished together keep their order.
        self.written.sort_by(|a, b| a.0.total_cmp(&b.0));
        let due = self.written.partition_point(|(due_s, _)| *due_s <= now_s);
        let reports: Vec<CAMERA_IMAGE_CAPTURED_DATA> = self.written.drain(..due).map(|(_, c)| c).collect();
        self.captured.extend(reports.iter().cloned());
        reports.into_iter().map(MavMessage::CAMERA_IMAGE_CAPTURED).collect()
    }

    /// Waits for the renders in flight, so every trigger is accounted for.
    pub async fn drain(&mut self) {
        while self.in_flight > 0 {
            match self.done_rx.recv().await {
                Some((_, frame)) => {
                    self.in_flight -= 1;
                    if let Some(frame) = frame {
                        self.truth.frames.push(frame);
                    }
                }
                None => break,
            }
        }
        if !self.truth.frames.is_empty() {
            let _ = self.truth.write(&self.image_dir);
        }
    }

    fn information(&self, time_boot_ms: u32) -> CAMERA_INFORMATION_DATA {
        let sensor_w = self.config.sensor_width_mm;
        let sensor_h = sensor_w * f64::from(self.intrinsics.height_px) / f64::from(self.intrinsics.width_px);
        let mut vendor = [0u8; 32];
        vendor[..9].copy_from_slice(b"twinspect");
        let mut model = [0u8; 32];
        model[..9].copy_from_slice(b"sim-cam-1");
        CAMERA_INFORMATION_DATA {
            time_boot_ms,
            firmware_version: 1,
            focal_length: self.config.focal_length_mm as f32,
            sensor_size_h: sensor_w as f32,
            sensor_size_v: sensor_h as f32,
            flags: CameraCapFlags::CAMERA_CAP_FLAGS_CAPTURE_IMAGE,
            resolution_h: self.intrinsics.width_px as u16,
            resolution_v: self.intrinsics.height_px as u16,
            vendor_name: vendor,
            model_name: model,
            ..CAMERA_INFORMATION_DATA::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::Vehicle;

    /// A camera with no scene (its captures fail at once: no render to wait for) that
    /// reports `latency_ms` after each exposure.
    fn camera(latency_ms: f64) -> (CameraComponent, Truth) {
        let home = Geodetic { lat_deg: 47.0, lon_deg: 8.0, alt_amsl_m: 400.0 };
        let mut config = SimConfig::default();
        config.camera.report_latency_ms = latency_ms;
        let truth = Vehicle::new(config.clone(), home).truth();
        (CameraComponent::new(&config, None, std::env::temp_dir(), home), truth)
    }

    /// The reports of exposures at `times_s`, collected at `poll_s`.
    fn reported_at(latency_ms: f64, times_s: &[f64], poll_s: &[f64]) -> Vec<(f64, Vec<i32>)> {
        let (mut camera, truth) = camera(latency_ms);
        for &t in times_s {
            camera.trigger(t);
            let exposed_s = t + camera.config.trigger_latency_ms / 1e3;
            camera.expose_due(exposed_s, 0, &truth, ReportedPosition::default());
        }
        poll_s
            .iter()
            .map(|&now_s| {
                let indices = camera
                    .finished(now_s)
                    .into_iter()
                    .filter_map(|m| match m {
                        MavMessage::CAMERA_IMAGE_CAPTURED(c) => Some(c.image_index),
                        _ => None,
                    })
                    .collect();
                (now_s, indices)
            })
            .collect()
    }

    #[test]
    fn without_a_latency_every_finished_image_is_reported_at_the_next_poll() {
        assert_eq!(reported_at(0.0, &[1.0, 2.0], &[2.1]), vec![(2.1, vec![0, 1])]);
    }

    #[test]
    fn a_slow_camera_reports_each_image_its_latency_after_the_exposure_in_order() {
        let polls = reported_at(5_000.0, &[1.0, 2.0], &[2.1, 6.0, 6.5, 7.1]);
        assert_eq!(polls, vec![(2.1, vec![]), (6.0, vec![]), (6.5, vec![0]), (7.1, vec![1])]);
    }
}
