//! The MAVLink camera protocol, the parts the inspection flight needs:
//! finding out what the camera is (CAMERA_INFORMATION), asking it to shoot
//! (MAV_CMD_IMAGE_START_CAPTURE), and making sure every image it took is
//! accounted for (CAMERA_IMAGE_CAPTURED by `image_index`).
//!
//! * [`CaptureTracker`] (pure, not an [`Engine`]: it lives as long as the
//!   flight) records each CAMERA_IMAGE_CAPTURED by its zero-based
//!   `image_index`. An index below the highest seen, or below
//!   CAMERA_CAPTURE_STATUS's `image_count`, that has not arrived is missing;
//!   once it has been missing for `rerequest_interval` it is asked for again
//!   with MAV_CMD_REQUEST_MESSAGE (param 1 = 263, param 2 = the index), at
//!   most `max_requests_per_image` times, a burst of at most `burst` requests
//!   every `request_spacing`, so a camera that lost many reports is not
//!   flooded and a report merely reordered is not re-requested.
//! * [`CameraDiscovery`] ([`Engine`]): MAV_CMD_REQUEST_MESSAGE for
//!   CAMERA_INFORMATION (259) to a camera component (MAV_COMP_ID_CAMERA
//!   100..=105), retried on timeout; a refusing COMMAND_ACK ends it with the
//!   MAV_RESULT.
//! * [`ImageCapture`] builds MAV_CMD_IMAGE_START_CAPTURE's parameters.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::{
    CAMERA_IMAGE_CAPTURED_DATA, CAMERA_INFORMATION_DATA, COMMAND_LONG_DATA, CameraCapFlags, MavBool, MavCmd,
    MavMessage, MavResult,
};

use super::engine::{Component, Engine, Outbox, Poll};

/// First component id of a MAVLink camera (`MAV_COMP_ID_CAMERA`).
pub const FIRST_CAMERA_COMPONENT_ID: u8 = 100;
/// Last component id of a MAVLink camera (`MAV_COMP_ID_CAMERA6`).
pub const LAST_CAMERA_COMPONENT_ID: u8 = 105;

/// Whether a component id is one of the six camera ids.
pub fn is_camera_component(component_id: u8) -> bool {
    (FIRST_CAMERA_COMPONENT_ID..=LAST_CAMERA_COMPONENT_ID).contains(&component_id)
}

/// A COMMAND_LONG MAV_CMD_REQUEST_MESSAGE (512) asking `target` for one
/// message: param 1 = the message id, param 2 = its first parameter (for
/// CAMERA_IMAGE_CAPTURED the image index).
pub fn request_message(target: Component, message_id: u32, param2: f32, confirmation: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        // Message ids are below 2^24, so the float holds them exactly.
        param1: message_id as f32,
        param2,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
        target_system: target.system_id,
        target_component: target.component_id,
        confirmation,
    })
}

/// MAV_CMD_IMAGE_START_CAPTURE (2000): what to shoot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageCapture {
    /// Seconds between images (param 2); ignored for a single image.
    pub interval_s: f32,
    /// Images to take (param 3); 0 = until MAV_CMD_IMAGE_STOP_CAPTURE.
    pub total_images: u32,
    /// Capture sequence number from 1 (param 4), only for a single image:
    /// incremented per command so a retransmitted command does not shoot twice.
    pub sequence: u32,
}

impl ImageCapture {
    /// One image, with its sequence number (start at 1, increment per command).
    pub fn single(sequence: u32) -> Self {
        ImageCapture { interval_s: 0.0, total_images: 1, sequence }
    }

    /// `total_images` images (0 = until stopped), `interval_s` apart.
    pub fn series(interval_s: f32, total_images: u32) -> Self {
        ImageCapture { interval_s, total_images, sequence: 0 }
    }

    /// The seven COMMAND_LONG parameters: param 1 = 0 (all cameras of the
    /// target component), 2 = interval (negative or non-finite sent as 0),
    /// 3 = total, 4 = sequence when `total_images == 1`, else 0.
    pub fn params(&self) -> [f32; 7] {
        let interval_s = if self.interval_s.is_finite() { self.interval_s.max(0.0) } else { 0.0 };
        let sequence = if self.total_images == 1 { self.sequence as f32 } else { 0.0 };
        [0.0, interval_s, self.total_images as f32, sequence, 0.0, 0.0, 0.0]
    }

    /// The command as a COMMAND_LONG to `camera`.
    pub fn command_long(&self, camera: Component, confirmation: u8) -> MavMessage {
        let [param1, param2, param3, param4, param5, param6, param7] = self.params();
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            param2,
            param3,
            param4,
            param5,
            param6,
            param7,
            command: MavCmd::MAV_CMD_IMAGE_START_CAPTURE,
            target_system: camera.system_id,
            target_component: camera.component_id,
            confirmation,
        })
    }
}

/// MAV_CMD_IMAGE_STOP_CAPTURE (2001)'s parameters (param 1 = 0, all cameras).
pub fn image_stop_capture_params() -> [f32; 7] {
    [0.0; 7]
}

/// Text up to the first NUL (all of it without one), invalid UTF-8 replaced.
fn text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// One CAMERA_IMAGE_CAPTURED, in our units.
#[derive(Clone, Debug, PartialEq)]
pub struct CapturedImage {
    /// Zero-based index of the image since the camera's storage was reset.
    pub image_index: i32,
    /// `capture_result`: whether the camera took the image.
    pub captured: bool,
    /// Where the image is (`file://…`, `http://…`), NULs trimmed; may be empty.
    pub file_url: String,
    /// UTC of the capture, microseconds since 1970 (0 when unknown).
    pub time_utc_us: u64,
    /// Vehicle boot time of the capture.
    pub time_boot_ms: u32,
    /// Latitude where it was taken, degrees WGS84.
    pub lat_deg: f64,
    /// Longitude, degrees WGS84.
    pub lon_deg: f64,
    /// Altitude, metres above mean sea level.
    pub alt_amsl_m: f64,
    /// Altitude above home, metres.
    pub relative_alt_m: f64,
    /// Camera orientation in the local NED frame, as MAVLink gives it
    /// (w, x, y, z; identity = camera axes along NED).
    pub attitude_q_wxyz: [f32; 4],
    /// `camera_id` (deprecated by MAVLink, usually 0).
    pub camera_id: u8,
}

impl CapturedImage {
    /// The message's fields in our units.
    pub fn from_message(m: &CAMERA_IMAGE_CAPTURED_DATA) -> Self {
        CapturedImage {
            image_index: m.image_index,
            captured: m.capture_result == MavBool::MAV_BOOL_TRUE,
            file_url: text(&m.file_url[..]),
            time_utc_us: m.time_utc,
            time_boot_ms: m.time_boot_ms,
            lat_deg: f64::from(m.lat) * 1e-7,
            lon_deg: f64::from(m.lon) * 1e-7,
            alt_amsl_m: f64::from(m.alt) * 1e-3,
            relative_alt_m: f64::from(m.relative_alt) * 1e-3,
            attitude_q_wxyz: m.q,
            camera_id: m.camera_id,
        }
    }
}

/// Settings of [`CaptureTracker`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaptureTrackerConfig {
    /// The first index this flight expects (default 0; set it to the
    /// camera's `image_count` at takeoff to ignore earlier flights' images).
    pub first_index: i32,
    /// How long an index is missing before it is requested, and between
    /// requests of it (default 1 s).
    pub rerequest_interval: Duration,
    /// Requests of one index before giving up on it (default 5).
    pub max_requests_per_image: u32,
    /// Requests sent in one burst (default 5).
    pub burst: usize,
    /// Time between bursts (default 200 ms).
    pub request_spacing: Duration,
}

impl Default for CaptureTrackerConfig {
    fn default() -> Self {
        CaptureTrackerConfig {
            first_index: 0,
            rerequest_interval: Duration::from_secs(1),
            max_requests_per_image: 5,
            burst: 5,
            request_spacing: Duration::from_millis(200),
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Requests {
    noticed_at: Instant,
    sent: u32,
    last_at: Option<Instant>,
}

/// Keeps the flight's captured images and re-requests the missing ones.
#[derive(Clone, Debug)]
pub struct CaptureTracker {
    camera: Component,
    config: CaptureTrackerConfig,
    images: BTreeMap<i32, CapturedImage>,
    expected_count: Option<i32>,
    requests: BTreeMap<i32, Requests>,
    last_burst_at: Option<Instant>,
    duplicates: u64,
    rerequests: u64,
}

/// How far one poll looks for missing indices (bounds the work per poll
/// whatever index a faulty camera reports).
const SCAN_LIMIT: usize = 1000;

impl CaptureTracker {
    /// A tracker of `camera`'s images (requests go to it; reports are
    /// accepted from it, or from any component of its system if its
    /// component id is 0, e.g. an ArduPilot autopilot reporting for its camera).
    pub fn new(camera: Component, config: CaptureTrackerConfig) -> Self {
        CaptureTracker {
            camera,
            config,
            images: BTreeMap::new(),
            expected_count: None,
            requests: BTreeMap::new(),
            last_burst_at: None,
            duplicates: 0,
            rerequests: 0,
        }
    }

    /// Takes a received message. Returns the index of a newly recorded
    /// image; duplicates, earlier flights' indices and other messages give
    /// `None`. CAMERA_CAPTURE_STATUS raises the expected count.
    pub fn on_message(&mut self, from: Component, message: &MavMessage, _now: Instant) -> Option<i32> {
        let from_camera = from.system_id == self.camera.system_id
            && (self.camera.component_id == 0 || from.component_id == self.camera.component_id);
        if !from_camera {
            return None;
        }
        match message {
            MavMessage::CAMERA_IMAGE_CAPTURED(m) if m.image_index >= self.config.first_index => {
                if self.images.contains_key(&m.image_index) {
                    self.duplicates += 1;
                    return None;
                }
                self.images.insert(m.image_index, CapturedImage::from_message(m));
                self.requests.remove(&m.image_index);
                Some(m.image_index)
            }
            MavMessage::CAMERA_CAPTURE_STATUS(s) if s.image_count >= 0 => {
                self.expected_count = Some(self.expected_count.unwrap_or(0).max(s.image_count));
                None
            }
            _ => None,
        }
    }

    /// One past the highest index known to exist.
    fn upper(&self) -> i32 {
        let after_highest = self.images.keys().next_back().map_or(i32::MIN, |i| i.saturating_add(1));
        after_highest.max(self.expected_count.unwrap_or(i32::MIN)).max(self.config.first_index)
    }

    fn missing_iter(&self) -> impl Iterator<Item = i32> + '_ {
        (self.config.first_index..self.upper()).filter(|i| !self.images.contains_key(i))
    }

    /// How many indices are missing.
    pub fn missing_count(&self) -> u64 {
        let (first, upper) = (self.config.first_index, self.upper());
        let span = u64::try_from(i64::from(upper) - i64::from(first)).unwrap_or(0);
        span - self.images.range(first..upper).count() as u64
    }

    /// The lowest `limit` missing indices.
    pub fn missing(&self, limit: usize) -> Vec<i32> {
        self.missing_iter().take(limit).collect()
    }

    /// Missing indices already requested `max_requests_per_image` times.
    pub fn given_up(&self) -> Vec<i32> {
        self.requests.iter().filter(|(_, r)| r.sent >= self.config.max_requests_per_image).map(|(i, _)| *i).collect()
    }

    /// Sends the re-requests that are due; returns when the next one is
    /// (`None` when nothing is missing or everything missing was given up).
    pub fn poll(&mut self, now: Instant, out: &mut Outbox) -> Option<Instant> {
        let interval = self.config.rerequest_interval;
        let burst_allowed = self.last_burst_at.is_none_or(|t| now >= t + self.config.request_spacing);
        let candidates: Vec<i32> = self.missing_iter().take(SCAN_LIMIT).collect();
        let mut sent = 0;
        let mut next_due: Option<Instant> = None;
        for index in candidates {
            let entry = self.requests.entry(index).or_insert(Requests { noticed_at: now, sent: 0, last_at: None });
            if entry.sent >= self.config.max_requests_per_image {
                continue;
            }
            let due_at = entry.last_at.unwrap_or(entry.noticed_at) + interval;
            if now >= due_at && burst_allowed && sent < self.config.burst.max(1) {
                let confirmation = u8::try_from(entry.sent).unwrap_or(u8::MAX);
                out.push(request_message(self.camera, CAMERA_IMAGE_CAPTURED_DATA::ID, index as f32, confirmation));
                entry.sent += 1;
                entry.last_at = Some(now);
                sent += 1;
                self.rerequests += 1;
                if entry.sent < self.config.max_requests_per_image {
                    next_due = Some(next_due.map_or(now + interval, |t| t.min(now + interval)));
                }
            } else {
                // Due now but held back by the burst limit: at the next burst.
                let at = if now >= due_at {
                    self.last_burst_at.unwrap_or(now) + self.config.request_spacing
                } else {
                    due_at
                };
                let at = at.max(if sent > 0 { now + self.config.request_spacing } else { at });
                next_due = Some(next_due.map_or(at, |t| t.min(at)));
            }
        }
        if sent > 0 {
            self.last_burst_at = Some(now);
        }
        next_due
    }

    /// Every recorded image, by index.
    pub fn images(&self) -> impl Iterator<Item = &CapturedImage> {
        self.images.values()
    }

    /// One image.
    pub fn get(&self, image_index: i32) -> Option<&CapturedImage> {
        self.images.get(&image_index)
    }

    /// Images recorded.
    pub fn len(&self) -> usize {
        self.images.len()
    }

    /// Whether none is recorded.
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// The highest index recorded.
    pub fn highest_index(&self) -> Option<i32> {
        self.images.keys().next_back().copied()
    }

    /// The largest CAMERA_CAPTURE_STATUS `image_count` seen.
    pub fn expected_count(&self) -> Option<i32> {
        self.expected_count
    }

    /// Reports received again for an index already recorded.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }

    /// REQUEST_MESSAGE commands sent for missing images.
    pub fn rerequests(&self) -> u64 {
        self.rerequests
    }
}

/// What CAMERA_INFORMATION says about a camera, in our units.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    /// The camera's address.
    pub camera: Component,
    /// Vendor name, NULs trimmed.
    pub vendor: String,
    /// Model name, NULs trimmed.
    pub model: String,
    /// Firmware version (`(dev & 0xff) << 24 | (patch & 0xff) << 16 | (minor & 0xff) << 8 | (major & 0xff)`).
    pub firmware_version: u32,
    /// Focal length, millimetres (NaN when unknown).
    pub focal_length_mm: f32,
    /// Sensor width, millimetres (NaN when unknown).
    pub sensor_width_mm: f32,
    /// Sensor height, millimetres (NaN when unknown).
    pub sensor_height_mm: f32,
    /// Image width, pixels (0 when unknown).
    pub resolution_width_px: u16,
    /// Image height, pixels (0 when unknown).
    pub resolution_height_px: u16,
    /// Lens id.
    pub lens_id: u8,
    /// Capability flags.
    pub flags: CameraCapFlags,
    /// Camera definition file version.
    pub definition_version: u16,
    /// Camera definition file URI, NULs trimmed; may be empty.
    pub definition_uri: String,
}

impl CameraInfo {
    /// The message's fields in our units.
    pub fn from_message(camera: Component, m: &CAMERA_INFORMATION_DATA) -> Self {
        CameraInfo {
            camera,
            vendor: text(&m.vendor_name),
            model: text(&m.model_name),
            firmware_version: m.firmware_version,
            focal_length_mm: m.focal_length,
            sensor_width_mm: m.sensor_size_h,
            sensor_height_mm: m.sensor_size_v,
            resolution_width_px: m.resolution_h,
            resolution_height_px: m.resolution_v,
            lens_id: m.lens_id,
            flags: m.flags,
            definition_version: m.cam_definition_version,
            definition_uri: text(&m.cam_definition_uri[..]),
        }
    }

    /// Whether the camera says it can take still images.
    pub fn can_capture_images(&self) -> bool {
        self.flags.contains(CameraCapFlags::CAMERA_CAP_FLAGS_CAPTURE_IMAGE)
    }
}

/// Why camera discovery failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// The camera answered MAV_CMD_REQUEST_MESSAGE (CAMERA_INFORMATION) with a refusal.
    #[error("camera {camera} refused MAV_CMD_REQUEST_MESSAGE for CAMERA_INFORMATION: {result:?}")]
    Refused {
        /// The camera.
        camera: Component,
        /// Its COMMAND_ACK result.
        result: MavResult,
    },
    /// No CAMERA_INFORMATION came.
    #[error("no CAMERA_INFORMATION from camera {camera} after {attempts} requests")]
    NoAnswer {
        /// The camera.
        camera: Component,
        /// Requests sent.
        attempts: u32,
    },
}

/// Timeout and retries of [`CameraDiscovery`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraRetry {
    /// Wait for CAMERA_INFORMATION after a request (default 1 s).
    pub timeout: Duration,
    /// Resends after the first request (default 3).
    pub retries: u32,
}

impl Default for CameraRetry {
    fn default() -> Self {
        CameraRetry { timeout: Duration::from_secs(1), retries: 3 }
    }
}

/// Asks a camera for CAMERA_INFORMATION.
#[derive(Debug)]
pub struct CameraDiscovery {
    camera: Component,
    retry: CameraRetry,
    attempts: u32,
    deadline: Option<Instant>,
    outcome: Option<Result<CameraInfo, CameraError>>,
    finished: bool,
}

impl CameraDiscovery {
    /// Discovery of `camera` (usually component 100..=105 of the vehicle's system).
    pub fn new(camera: Component, retry: CameraRetry) -> Self {
        CameraDiscovery { camera, retry, attempts: 0, deadline: None, outcome: None, finished: false }
    }
}

impl Engine for CameraDiscovery {
    type Output = CameraInfo;
    type Error = CameraError;

    fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant, _out: &mut Outbox) {
        let from_camera = from.system_id == self.camera.system_id
            && (self.camera.component_id == 0 || from.component_id == self.camera.component_id);
        if self.finished || self.attempts == 0 || self.outcome.is_some() || !from_camera {
            return;
        }
        match message {
            MavMessage::CAMERA_INFORMATION(info) => self.outcome = Some(Ok(CameraInfo::from_message(from, info))),
            MavMessage::COMMAND_ACK(ack) if ack.command == MavCmd::MAV_CMD_REQUEST_MESSAGE => match ack.result {
                // The message follows (or already came); keep waiting for it.
                MavResult::MAV_RESULT_ACCEPTED => {}
                MavResult::MAV_RESULT_IN_PROGRESS => self.deadline = Some(now + self.retry.timeout),
                // Busy: the next timeout retries.
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED => {}
                result @ (MavResult::MAV_RESULT_DENIED
                | MavResult::MAV_RESULT_UNSUPPORTED
                | MavResult::MAV_RESULT_FAILED
                | MavResult::MAV_RESULT_CANCELLED
                | MavResult::MAV_RESULT_COMMAND_LONG_ONLY
                | MavResult::MAV_RESULT_COMMAND_INT_ONLY
                | MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME
                | MavResult::MAV_RESULT_NOT_IN_CONTROL) => {
                    self.outcome = Some(Err(CameraError::Refused { camera: self.camera, result }));
                }
            },
            _ => {}
        }
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<CameraInfo, CameraError> {
        if self.finished {
            return Poll::Pending { wake_at: None };
        }
        if let Some(outcome) = self.outcome.take() {
            self.finished = true;
            return Poll::Ready(outcome);
        }
        if self.deadline.is_some_and(|d| now < d) {
            return Poll::Pending { wake_at: self.deadline };
        }
        if self.attempts > self.retry.retries {
            self.finished = true;
            return Poll::Ready(Err(CameraError::NoAnswer { camera: self.camera, attempts: self.attempts }));
        }
        let confirmation = u8::try_from(self.attempts).unwrap_or(u8::MAX);
        out.push(request_message(self.camera, CAMERA_INFORMATION_DATA::ID, 0.0, confirmation));
        self.attempts += 1;
        self.deadline = Some(now + self.retry.timeout);
        Poll::Pending { wake_at: self.deadline }
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::{CAMERA_CAPTURE_STATUS_DATA, COMMAND_ACK_DATA};
    use mavlink::{MavlinkVersion, Message};

    use super::*;

    const CAMERA: Component = Component::new(1, 100);

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    fn captured(index: i32) -> MavMessage {
        MavMessage::CAMERA_IMAGE_CAPTURED(CAMERA_IMAGE_CAPTURED_DATA {
            time_utc: 1_780_000_000_000_000 + index as u64,
            time_boot_ms: 1000 + index as u32,
            lat: 473_977_420,
            lon: 85_455_940,
            alt: 488_000,
            relative_alt: 20_000,
            q: [1.0, 0.0, 0.0, 0.0],
            image_index: index,
            camera_id: 0,
            capture_result: MavBool::MAV_BOOL_TRUE,
            file_url: format!("file:///images/{index:05}.jpg").as_str().into(),
        })
    }

    fn requested_indices(out: &Outbox) -> Vec<i32> {
        out.iter()
            .map(|m| match m {
                MavMessage::COMMAND_LONG(c) => {
                    assert_eq!((c.command, c.param1), (MavCmd::MAV_CMD_REQUEST_MESSAGE, 263.0));
                    assert_eq!((c.target_system, c.target_component), (1, 100));
                    c.param2 as i32
                }
                other => panic!("unexpected {other:?}"),
            })
            .collect()
    }

    #[test]
    fn captured_images_are_recorded_in_our_units_and_duplicates_counted() {
        let t0 = Instant::now();
        let mut tracker = CaptureTracker::new(CAMERA, CaptureTrackerConfig::default());
        assert_eq!(tracker.on_message(CAMERA, &captured(0), t0), Some(0));
        assert_eq!(tracker.on_message(CAMERA, &captured(0), t0), None);
        assert_eq!(tracker.on_message(Component::new(2, 100), &captured(1), t0), None, "another vehicle's camera");
        let image = tracker.get(0).unwrap();
        assert_eq!(image.file_url, "file:///images/00000.jpg");
        assert!(image.captured);
        assert!((image.lat_deg - 47.397742).abs() < 1e-9 && (image.alt_amsl_m - 488.0).abs() < 1e-9);
        assert_eq!((image.relative_alt_m, image.time_utc_us), (20.0, 1_780_000_000_000_000));
        assert_eq!((tracker.len(), tracker.duplicates(), tracker.missing_count()), (1, 1, 0));
    }

    #[test]
    fn a_gap_below_the_highest_index_is_re_requested_after_the_interval_and_filled() {
        let t0 = Instant::now();
        let mut tracker = CaptureTracker::new(CAMERA, CaptureTrackerConfig::default());
        for index in [0, 1, 4, 5] {
            tracker.on_message(CAMERA, &captured(index), t0);
        }
        assert_eq!(tracker.missing(10), vec![2, 3]);
        let mut out = Vec::new();
        // Just noticed: a reordered report may still come, so nothing yet.
        assert_eq!(tracker.poll(t0, &mut out), Some(ms(t0, 1000)));
        assert!(out.is_empty());
        tracker.on_message(CAMERA, &captured(3), ms(t0, 300));
        assert_eq!(tracker.poll(ms(t0, 1000), &mut out), Some(ms(t0, 2000)));
        assert_eq!(requested_indices(&out), vec![2]);
        tracker.on_message(CAMERA, &captured(2), ms(t0, 1050));
        assert_eq!((tracker.missing_count(), tracker.rerequests()), (0, 1));
        out.clear();
        assert_eq!(tracker.poll(ms(t0, 5000), &mut out), None);
        assert!(out.is_empty());
    }

    #[test]
    fn the_capture_status_count_reveals_images_missing_at_the_end() {
        let t0 = Instant::now();
        let mut tracker = CaptureTracker::new(CAMERA, CaptureTrackerConfig::default());
        tracker.on_message(CAMERA, &captured(0), t0);
        let status = MavMessage::CAMERA_CAPTURE_STATUS(CAMERA_CAPTURE_STATUS_DATA {
            image_count: 3,
            ..CAMERA_CAPTURE_STATUS_DATA::default()
        });
        tracker.on_message(CAMERA, &status, t0);
        assert_eq!((tracker.expected_count(), tracker.missing(10)), (Some(3), vec![1, 2]));
        let mut out = Vec::new();
        tracker.poll(t0, &mut out);
        tracker.poll(ms(t0, 1000), &mut out);
        assert_eq!(requested_indices(&out), vec![1, 2]);
    }

    #[test]
    fn requests_are_limited_per_burst_and_per_image_then_given_up() {
        let t0 = Instant::now();
        let config = CaptureTrackerConfig { burst: 3, max_requests_per_image: 2, ..CaptureTrackerConfig::default() };
        let mut tracker = CaptureTracker::new(CAMERA, config);
        tracker.on_message(CAMERA, &captured(5), t0);
        let mut out = Vec::new();
        tracker.poll(t0, &mut out);
        assert_eq!(tracker.poll(ms(t0, 1000), &mut out), Some(ms(t0, 1200)));
        assert_eq!(requested_indices(&out), vec![0, 1, 2]);
        out.clear();
        tracker.poll(ms(t0, 1100), &mut out);
        assert!(out.is_empty(), "too soon after the last burst");
        tracker.poll(ms(t0, 1200), &mut out);
        assert_eq!(requested_indices(&out), vec![3, 4]);
        // Second round, then no more.
        let mut all = Vec::new();
        for t in (2000..6000).step_by(100) {
            let mut out = Vec::new();
            tracker.poll(ms(t0, t), &mut out);
            all.extend(requested_indices(&out));
        }
        all.sort();
        assert_eq!(all, vec![0, 1, 2, 3, 4]);
        assert_eq!(tracker.given_up(), vec![0, 1, 2, 3, 4]);
        assert_eq!(tracker.poll(ms(t0, 9000), &mut Vec::new()), None);
        // Confirmation counts the re-requests of one index.
        assert_eq!(tracker.rerequests(), 10);
    }

    #[test]
    fn images_of_earlier_flights_are_not_missing() {
        let t0 = Instant::now();
        let config = CaptureTrackerConfig { first_index: 100, ..CaptureTrackerConfig::default() };
        let mut tracker = CaptureTracker::new(CAMERA, config);
        assert_eq!(tracker.on_message(CAMERA, &captured(7), t0), None);
        tracker.on_message(CAMERA, &captured(102), t0);
        assert_eq!(tracker.missing(10), vec![100, 101]);
    }

    #[test]
    fn a_wild_image_index_costs_bounded_work() {
        let t0 = Instant::now();
        let mut tracker = CaptureTracker::new(CAMERA, CaptureTrackerConfig::default());
        tracker.on_message(CAMERA, &captured(i32::MAX), t0);
        assert_eq!(tracker.missing_count(), i32::MAX as u64);
        let mut out = Vec::new();
        tracker.poll(t0, &mut out);
        tracker.poll(ms(t0, 1000), &mut out);
        assert_eq!(out.len(), 5);
    }

    #[test]
    fn image_start_capture_params_follow_the_spec() {
        assert_eq!(ImageCapture::single(7).params(), [0.0, 0.0, 1.0, 7.0, 0.0, 0.0, 0.0]);
        assert_eq!(ImageCapture::series(2.5, 10).params(), [0.0, 2.5, 10.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(ImageCapture { interval_s: f32::NAN, total_images: 0, sequence: 3 }.params()[1..4], [0.0, 0.0, 0.0]);
        let MavMessage::COMMAND_LONG(c) = ImageCapture::single(1).command_long(CAMERA, 0) else {
            panic!("not a command")
        };
        assert_eq!((c.command, c.target_component, c.param3), (MavCmd::MAV_CMD_IMAGE_START_CAPTURE, 100, 1.0));
        assert_eq!(image_stop_capture_params(), [0.0; 7]);
        assert!(is_camera_component(100) && is_camera_component(105) && !is_camera_component(1));
    }

    fn sim_information() -> MavMessage {
        // What sim/src/camera_component.rs sends.
        let mut vendor = [0u8; 32];
        vendor[..9].copy_from_slice(b"twinspect");
        let mut model = [0u8; 32];
        model[..9].copy_from_slice(b"sim-cam-1");
        MavMessage::CAMERA_INFORMATION(CAMERA_INFORMATION_DATA {
            firmware_version: 1,
            focal_length: 8.8,
            sensor_size_h: 13.2,
            sensor_size_v: 8.8,
            flags: CameraCapFlags::CAMERA_CAP_FLAGS_CAPTURE_IMAGE,
            resolution_h: 1920,
            resolution_v: 1280,
            vendor_name: vendor,
            model_name: model,
            ..CAMERA_INFORMATION_DATA::default()
        })
    }

    #[test]
    fn discovery_asks_for_camera_information_and_decodes_it() {
        let t0 = Instant::now();
        let mut discovery = CameraDiscovery::new(CAMERA, CameraRetry::default());
        let mut out = Vec::new();
        assert_eq!(discovery.poll(t0, &mut out), Poll::Pending { wake_at: Some(ms(t0, 1000)) });
        let MavMessage::COMMAND_LONG(c) = &out[0] else { panic!("not a command") };
        assert_eq!((c.command, c.param1, c.target_component), (MavCmd::MAV_CMD_REQUEST_MESSAGE, 259.0, 100));
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            result: MavResult::MAV_RESULT_ACCEPTED,
            ..COMMAND_ACK_DATA::default()
        });
        discovery.on_message(CAMERA, &ack, ms(t0, 10), &mut out);
        assert!(matches!(discovery.poll(ms(t0, 10), &mut out), Poll::Pending { .. }));
        discovery.on_message(CAMERA, &sim_information(), ms(t0, 12), &mut out);
        let Poll::Ready(Ok(info)) = discovery.poll(ms(t0, 12), &mut out) else { panic!("not done") };
        assert_eq!((info.vendor.as_str(), info.model.as_str()), ("twinspect", "sim-cam-1"));
        assert_eq!((info.resolution_width_px, info.resolution_height_px, info.focal_length_mm), (1920, 1280, 8.8));
        assert_eq!((info.sensor_width_mm, info.sensor_height_mm), (13.2, 8.8));
        assert!(info.can_capture_images());
        assert_eq!(info.definition_uri, "");
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn discovery_retries_with_confirmation_then_gives_up() {
        let t0 = Instant::now();
        let mut discovery =
            CameraDiscovery::new(CAMERA, CameraRetry { timeout: Duration::from_millis(500), retries: 2 });
        let mut out = Vec::new();
        let mut t = t0;
        let result = loop {
            match discovery.poll(t, &mut out) {
                Poll::Ready(result) => break result,
                Poll::Pending { wake_at } => t = wake_at.unwrap(),
            }
        };
        assert_eq!(result, Err(CameraError::NoAnswer { camera: CAMERA, attempts: 3 }));
        assert_eq!(t, ms(t0, 1500));
        let confirmations: Vec<u8> = out
            .iter()
            .map(|m| match m {
                MavMessage::COMMAND_LONG(c) => c.confirmation,
                _ => 255,
            })
            .collect();
        assert_eq!(confirmations, vec![0, 1, 2]);
    }

    #[test]
    fn a_camera_refusing_the_request_ends_discovery_with_its_result() {
        let t0 = Instant::now();
        let mut discovery = CameraDiscovery::new(CAMERA, CameraRetry::default());
        let mut out = Vec::new();
        discovery.poll(t0, &mut out);
        let ack = |result| {
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                result,
                ..COMMAND_ACK_DATA::default()
            })
        };
        // An ACK for another command, or from another component, is not ours.
        let other = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_IMAGE_START_CAPTURE,
            result: MavResult::MAV_RESULT_DENIED,
            ..COMMAND_ACK_DATA::default()
        });
        discovery.on_message(CAMERA, &other, t0, &mut out);
        discovery.on_message(Component::new(1, 1), &ack(MavResult::MAV_RESULT_DENIED), t0, &mut out);
        discovery.on_message(CAMERA, &ack(MavResult::MAV_RESULT_TEMPORARILY_REJECTED), t0, &mut out);
        assert!(matches!(discovery.poll(t0, &mut out), Poll::Pending { .. }));
        discovery.on_message(CAMERA, &ack(MavResult::MAV_RESULT_UNSUPPORTED), t0, &mut out);
        let Poll::Ready(Err(error)) = discovery.poll(t0, &mut out) else { panic!("not refused") };
        assert_eq!(error, CameraError::Refused { camera: CAMERA, result: MavResult::MAV_RESULT_UNSUPPORTED });
        assert!(error.to_string().contains("1/100"));
    }

    #[test]
    fn random_camera_payloads_never_panic() {
        let t0 = Instant::now();
        let mut tracker = CaptureTracker::new(CAMERA, CaptureTrackerConfig::default());
        let mut discovery = CameraDiscovery::new(CAMERA, CameraRetry::default());
        let mut state = 5_u64;
        let mut parsed = 0;
        for k in 0..5_000_u64 {
            let now = ms(t0, k * 10);
            let mut payload = vec![0u8; 255];
            for byte in &mut payload {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *byte = state as u8;
            }
            let id = [CAMERA_IMAGE_CAPTURED_DATA::ID, CAMERA_INFORMATION_DATA::ID, 262][(k % 3) as usize];
            if id == CAMERA_IMAGE_CAPTURED_DATA::ID {
                // Keep most indices small so gaps are realistic; capture_result in range.
                payload[44..48].copy_from_slice(&((state % 200) as i32).to_le_bytes());
                payload[49] %= 2;
            }
            if id == CAMERA_INFORMATION_DATA::ID {
                payload[20..24].copy_from_slice(&(state as u32 & 0x3fff).to_le_bytes());
            }
            let Ok(message) = MavMessage::parse(MavlinkVersion::V2, id, &payload) else { continue };
            parsed += 1;
            let mut out = Vec::new();
            tracker.on_message(CAMERA, &message, now);
            tracker.poll(now, &mut out);
            discovery.on_message(CAMERA, &message, now, &mut out);
            let _ = discovery.poll(now, &mut out);
        }
        assert!(parsed > 2_000, "{parsed}");
        assert!(!tracker.is_empty());
    }
}
