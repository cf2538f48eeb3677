//! The capture dataset on disk: one folder per inspection, readable by other
//! tools at every instant (even after a SIGKILL) and resumable by a
//! restarted agent without losing or duplicating a frame.
//!
//! Layout of the folder:
//! * `journal.jsonl` — append-only, the source of truth: a header line, then
//!   `frame`, `sortie` and `closed` lines. Each line goes out in one write
//!   followed by `sync_data`, so a crash leaves at most a torn last line,
//!   which reopening drops.
//! * `images/frame_NNNNN.jpg` — the camera's JPEG with our EXIF geotag,
//!   written atomically and synced *before* its journal line, so every
//!   journalled frame has its image; a crash in between leaves an orphan
//!   image that the retried add overwrites.
//! * `transforms.json` (nerfstudio), `poses.csv` and `manifest.json` — derived
//!   from the journal and rewritten atomically after every change, and again
//!   on resume (which repairs a crash between the journal and them).
//!
//! Frames: nerfstudio's `transform_matrix` is camera-to-world in the OpenGL
//! camera convention (x right, y up, z back); our records keep the rotation
//! in OpenCV camera axes (x right, y down, z forward, as [`crate::geo`]), so
//! the matrix is `[enu_from_camera · diag(1, −1, −1) | centre]` in local ENU
//! metres about the header's `world_origin`. No further transform is applied
//! (nerfstudio's `applied_transform` is omitted).
//!
//! One writer per folder: two agents appending to the same journal are not
//! detected.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::exif::{ExifError, GeoTags, geotag_jpeg};
use crate::fs_atomic;
use crate::geo::Geodetic;

/// The journal's and manifest's schema version.
pub const SCHEMA_VERSION: u32 = 1;
/// The journal's file name.
pub const JOURNAL_FILE: &str = "journal.jsonl";
/// The images' folder name.
pub const IMAGES_DIR: &str = "images";
/// nerfstudio's camera and frames file.
pub const TRANSFORMS_FILE: &str = "transforms.json";
/// Where the dataset's own (telemetry) poses go once `twinspect refine` has
/// replaced transforms.json with refined ones: a dataset reopened to fly
/// on keeps the refinement and updates the prior it was made from.
pub const TRANSFORMS_PRIOR_FILE: &str = "transforms.prior.json";
/// One row per frame, for spreadsheets and scripts.
pub const POSES_FILE: &str = "poses.csv";
/// The dataset's summary.
pub const MANIFEST_FILE: &str = "manifest.json";

/// Pinhole intrinsics with OpenCV's radial/tangential distortion, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fl_x: f64,
    /// Focal length along y, pixels.
    pub fl_y: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub w: u32,
    /// Image height, pixels.
    pub h: u32,
    /// Radial distortion k1.
    pub k1: f64,
    /// Radial distortion k2.
    pub k2: f64,
    /// Tangential distortion p1.
    pub p1: f64,
    /// Tangential distortion p2.
    pub p2: f64,
}

/// The camera that took the frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Maker, as written to EXIF `Make`.
    pub make: String,
    /// Model, as written to EXIF `Model`.
    pub model: String,
    /// Lens focal length, millimetres.
    pub focal_length_mm: f64,
    /// Intrinsics of the images as stored.
    pub intrinsics: Intrinsics,
}

/// The vehicle that flew the inspection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleIdentity {
    /// MAVLink system id.
    pub system_id: u8,
    /// Autopilot family ("px4", "ardupilot").
    pub autopilot: String,
}

/// The journal's first line: what the dataset is of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetHeader {
    /// Must be [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// The mission's name.
    pub mission_name: String,
    /// SHA-256 (hex) of the mission spec.
    pub spec_sha256: String,
    /// SHA-256 (hex) of the flight plan the captures come from.
    pub plan_sha256: String,
    /// The vehicle.
    pub vehicle: VehicleIdentity,
    /// The camera.
    pub camera: CameraInfo,
    /// Origin of the local ENU frame of every pose.
    pub world_origin: Geodetic,
    /// Number of captures in the plan (capture indices are `0..planned_captures`).
    pub planned_captures: usize,
    /// When the dataset was created, Unix microseconds UTC.
    pub started_utc_us: u64,
    /// The structure's volume in the local ENU frame, metres (`[min, max]`),
    /// so reconstruction knows what to reconstruct; absent in datasets of
    /// agents before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_box_enu_m: Option<[[f64; 3]; 2]>,
}

/// Where a frame's pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// Interpolated from vehicle and gimbal telemetry at the exposure time.
    Telemetry,
    /// The camera's own CAMERA_IMAGE_CAPTURED position and attitude.
    CameraMessage,
}

/// One captured frame and its camera pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// Index of the capture in the plan (`0..planned_captures`).
    pub capture_index: usize,
    /// The camera's image index (CAMERA_IMAGE_CAPTURED.image_index).
    pub image_index: i32,
    /// The sortie (battery) this frame was taken on.
    pub sortie: usize,
    /// Exposure time, Unix microseconds UTC.
    pub time_utc_us: u64,
    /// Camera latitude, degrees north.
    pub lat_deg: f64,
    /// Camera longitude, degrees east.
    pub lon_deg: f64,
    /// Camera altitude above mean sea level, metres.
    pub alt_amsl_m: f64,
    /// Camera centre in local ENU metres about the header's world origin.
    pub position_enu_m: [f64; 3],
    /// Unit quaternion (w, x, y, z) of enu_from_camera, OpenCV camera axes.
    pub enu_from_camera_wxyz: [f64; 4],
    /// Gimbal pitch, degrees above the horizon.
    pub gimbal_pitch_deg: f64,
    /// Gimbal yaw, degrees clockwise from north.
    pub gimbal_yaw_deg: f64,
    /// Where the pose came from.
    pub pose_source: PoseSource,
    /// Distance between the pose sources at exposure, metres, if both existed.
    pub sync_residual_m: Option<f64>,
    /// Angle between the pose sources at exposure, degrees, if both existed.
    pub sync_residual_deg: Option<f64>,
    /// Whether this frame comes from a re-shoot (exposed after the re-shoot
    /// was commanded; a late report of the original exposure is not one).
    pub reshot: bool,
}

/// What [`Dataset::add_frame`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AddOutcome {
    /// The frame is new and now recorded.
    Added,
    /// The capture index was already recorded; nothing changed.
    Duplicate,
}

/// Whether more frames are expected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetState {
    /// Being captured (or interrupted).
    Open,
    /// Closed after landing; a resume may reopen it for a later sortie.
    Closed,
}

/// One sortie of the inspection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SortieSummary {
    /// Sortie number.
    pub sortie: usize,
    /// When it started, Unix microseconds UTC (None: frames name it but it
    /// was never started explicitly).
    pub started_utc_us: Option<u64>,
    /// Frames captured on it.
    pub frames: usize,
}

/// Frame counts against the plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameCounts {
    /// Captures in the plan.
    pub planned: usize,
    /// Frames recorded.
    pub captured: usize,
    /// Frames recorded as reshots.
    pub reshot: usize,
    /// Planned capture indices with no frame, ascending.
    pub missing: Vec<usize>,
}

/// Statistics of one residual over the frames that have it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResidualStats {
    /// Frames with a value.
    pub count: usize,
    /// Median (None without values).
    pub median: Option<f64>,
    /// 95th percentile, nearest rank (None without values).
    pub p95: Option<f64>,
    /// Largest value (None without values).
    pub max: Option<f64>,
}

/// How well the pose sources agreed at the exposures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseSyncStats {
    /// Frames whose pose came from telemetry.
    pub from_telemetry: usize,
    /// Frames whose pose came from the camera's message.
    pub from_camera_message: usize,
    /// Position residual, metres.
    pub sync_residual_m: ResidualStats,
    /// Orientation residual, degrees.
    pub sync_residual_deg: ResidualStats,
}

/// `manifest.json`: what the dataset is, how complete, how good.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// SHA-256 of the mission spec.
    pub spec_sha256: String,
    /// SHA-256 of the flight plan.
    pub plan_sha256: String,
    /// The mission's name.
    pub mission_name: String,
    /// The vehicle.
    pub vehicle: VehicleIdentity,
    /// Creation time, Unix microseconds UTC.
    pub started_utc_us: u64,
    /// Close time, Unix microseconds UTC; None while open.
    pub ended_utc_us: Option<u64>,
    /// Open or closed.
    pub state: DatasetState,
    /// The sorties, by number.
    pub sorties: Vec<SortieSummary>,
    /// Frame counts.
    pub frames: FrameCounts,
    /// Pose synchronisation quality.
    pub pose_sync: PoseSyncStats,
    /// The camera.
    pub camera: CameraInfo,
}

/// Why the dataset could not be created, reopened or extended.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file operation failed.
    #[error("cannot {action} {path}")]
    Io {
        /// What was being done ("read", "append to", ...).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// An atomic whole-file write failed.
    #[error(transparent)]
    Write(#[from] fs_atomic::WriteError),
    /// `create` on a folder that already holds a dataset.
    #[error("{path} already holds a capture journal: use resume to continue that dataset (or choose another folder)")]
    AlreadyExists {
        /// The journal.
        path: PathBuf,
    },
    /// `resume` on a folder without a journal.
    #[error("{path} does not exist: expected the journal of a capture dataset made by create")]
    NoJournal {
        /// The journal looked for.
        path: PathBuf,
    },
    /// The journal holds no complete header line.
    #[error(
        "{path} has no complete header line: expected line 1 to be {{\"type\":\"header\",...}} \
         (creating the dataset was interrupted; create it again)"
    )]
    NoHeader {
        /// The journal.
        path: PathBuf,
    },
    /// A journal line that is not the torn last line does not parse, or is
    /// out of place.
    #[error("{path} line {line}: expected {expected}: {reason}")]
    CorruptLine {
        /// The journal.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What the line should have been.
        expected: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The journal is of another schema version.
    #[error("{path}: schema_version {found} is not supported: expected {expected}")]
    UnsupportedSchema {
        /// The journal.
        path: PathBuf,
        /// Its version.
        found: u32,
        /// Ours.
        expected: u32,
    },
    /// Resuming a dataset captured for another plan.
    #[error(
        "{path}: dataset was captured for plan_sha256 {found}, but the plan being flown has plan_sha256 {expected}: \
         refusing to mix plans in one dataset (use a new folder)"
    )]
    PlanMismatch {
        /// The journal.
        path: PathBuf,
        /// The plan being flown.
        expected: String,
        /// The dataset's plan.
        found: String,
    },
    /// A header field is unusable.
    #[error("dataset header field {field}: expected {expected}, found {found}")]
    InvalidHeader {
        /// The field.
        field: &'static str,
        /// What is accepted.
        expected: &'static str,
        /// What was given.
        found: String,
    },
    /// A frame record field is unusable.
    #[error("frame record for capture {capture_index}, field {field}: expected {expected}, found {found}")]
    InvalidFrame {
        /// The frame's capture index.
        capture_index: usize,
        /// The field.
        field: &'static str,
        /// What is accepted.
        expected: String,
        /// What was given.
        found: String,
    },
    /// The source image could not be geotagged.
    #[error("cannot geotag {path}")]
    Exif {
        /// The source image.
        path: PathBuf,
        /// Why.
        #[source]
        source: ExifError,
    },
    /// A record could not be encoded as JSON.
    #[error("cannot encode {path} as JSON")]
    Json {
        /// The file being written.
        path: PathBuf,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
}

/// One journal line.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
enum JournalEntry {
    Header(DatasetHeader),
    Frame(FrameRecord),
    Sortie { sortie: usize, started_utc_us: u64 },
    Closed { ended_utc_us: u64 },
}

/// What the journal says, replayed.
#[derive(Debug)]
struct Replayed {
    header: DatasetHeader,
    /// Sorted by capture index.
    frames: Vec<FrameRecord>,
    /// Sorted by sortie number: (sortie, started_utc_us).
    sorties: Vec<(usize, u64)>,
    ended_utc_us: Option<u64>,
    /// Bytes of the journal that hold complete entries.
    valid_len: u64,
}

/// An open capture dataset (see the module doc for the folder layout).
#[derive(Debug)]
pub struct Dataset {
    dir: PathBuf,
    header: DatasetHeader,
    frames: Vec<FrameRecord>,
    sorties: Vec<(usize, u64)>,
    ended_utc_us: Option<u64>,
    journal: File,
    /// Length of the journal's complete entries; an append that fails part
    /// way is cut back to it so no torn line ever ends up mid-journal.
    journal_len: u64,
    journal_needs_repair: bool,
}

impl Dataset {
    /// New dataset in `dir` (created if needed); error if the folder already
    /// holds a journal (continue that one with [`Dataset::resume`]).
    pub fn create(dir: &Path, header: DatasetHeader) -> Result<Dataset, DatasetError> {
        validate_header(&header)?;
        let journal_path = dir.join(JOURNAL_FILE);
        if journal_path.exists() {
            // A journal without one complete line is a create that was cut
            // short before its header was on disk; it is taken over.
            let bytes = read(&journal_path)?;
            if bytes.contains(&b'\n') {
                return Err(DatasetError::AlreadyExists { path: journal_path });
            }
        }
        let images = dir.join(IMAGES_DIR);
        fs::create_dir_all(&images).map_err(|source| io_error("create", &images, source))?;
        let line = journal_line(&JournalEntry::Header(header.clone()), &journal_path)?;
        // Atomic, so the journal either does not exist or holds the header.
        fs_atomic::write(&journal_path, &line)?;
        sync_dir(dir)?;
        let journal = open_for_append(&journal_path)?;
        let dataset = Dataset {
            dir: dir.to_path_buf(),
            header,
            frames: Vec::new(),
            sorties: Vec::new(),
            ended_utc_us: None,
            journal,
            journal_len: line.len() as u64,
            journal_needs_repair: false,
        };
        if dir.join(TRANSFORMS_PRIOR_FILE).is_file() {
            tracing::warn!(
                "{} holds refined poses: the telemetry poses of the frames flown now go to {TRANSFORMS_PRIOR_FILE}; \
                 run `twinspect refine` again to refine them all",
                dir.join(TRANSFORMS_FILE).display()
            );
        }
        dataset.write_derived_files()?;
        Ok(dataset)
    }

    /// Reopens the dataset in `dir` (for `--resume`, or a later sortie of a
    /// closed one): drops a torn last journal line, rewrites the derived
    /// files from the journal, and, when `expected_plan_sha256` is given,
    /// refuses a dataset captured for another plan.
    pub fn resume(dir: &Path, expected_plan_sha256: Option<&str>) -> Result<Dataset, DatasetError> {
        let journal_path = dir.join(JOURNAL_FILE);
        if !journal_path.exists() {
            return Err(DatasetError::NoJournal { path: journal_path });
        }
        let bytes = read(&journal_path)?;
        let replayed = replay(&journal_path, &bytes)?;
        if let Some(expected) = expected_plan_sha256
            && expected != replayed.header.plan_sha256
        {
            return Err(DatasetError::PlanMismatch {
                path: journal_path,
                expected: expected.to_string(),
                found: replayed.header.plan_sha256,
            });
        }
        let journal = open_for_append(&journal_path)?;
        if replayed.valid_len < bytes.len() as u64 {
            tracing::warn!(
                path = %journal_path.display(),
                dropped_bytes = bytes.len() as u64 - replayed.valid_len,
                "dropping the torn last line of the capture journal (interrupted append)"
            );
            truncate(&journal, &journal_path, replayed.valid_len)?;
        }
        let images = dir.join(IMAGES_DIR);
        fs::create_dir_all(&images).map_err(|source| io_error("create", &images, source))?;
        remove_stale_temporaries(dir);
        remove_stale_temporaries(&images);
        let dataset = Dataset {
            dir: dir.to_path_buf(),
            header: replayed.header,
            frames: replayed.frames,
            sorties: replayed.sorties,
            ended_utc_us: replayed.ended_utc_us,
            journal,
            journal_len: replayed.valid_len,
            journal_needs_repair: false,
        };
        dataset.write_derived_files()?;
        Ok(dataset)
    }

    /// Adds a frame: writes `source_image` (a JPEG) geotagged into `images/`,
    /// appends the journal, rewrites the derived files. A capture index
    /// already recorded is not added again ([`AddOutcome::Duplicate`]).
    ///
    /// An error from rewriting the derived files comes after the journal
    /// append: the frame is then recorded ([`Dataset::has_capture`]) and the
    /// files catch up on the next change or resume.
    pub fn add_frame(&mut self, source_image: &Path, record: FrameRecord) -> Result<AddOutcome, DatasetError> {
        let position = match self.frames.binary_search_by_key(&record.capture_index, |f| f.capture_index) {
            Ok(_) => return Ok(AddOutcome::Duplicate),
            Err(position) => position,
        };
        validate_frame(&record, self.header.planned_captures)?;
        let source = read(source_image)?;
        let camera = &self.header.camera;
        let tags = GeoTags {
            lat_deg: record.lat_deg,
            lon_deg: record.lon_deg,
            alt_amsl_m: record.alt_amsl_m,
            time_utc_us: record.time_utc_us,
            make: camera.make.clone(),
            model: camera.model.clone(),
            focal_length_mm: camera.focal_length_mm,
            image_width: camera.intrinsics.w,
            image_height: camera.intrinsics.h,
        };
        let tagged = geotag_jpeg(&source, &tags)
            .map_err(|source| DatasetError::Exif { path: source_image.to_path_buf(), source })?;
        // The image is durable (file and its name) before the journal names it.
        fs_atomic::write(&self.dir.join(image_relative_path(record.capture_index)), &tagged)?;
        sync_dir(&self.dir.join(IMAGES_DIR))?;
        self.append(&JournalEntry::Frame(record.clone()))?;
        self.frames.insert(position, record);
        self.ended_utc_us = None;
        self.write_derived_files()?;
        Ok(AddOutcome::Added)
    }

    /// Records the start of sortie `sortie` (a no-op if it is already
    /// recorded, so a restarted agent may repeat it).
    pub fn start_sortie(&mut self, sortie: usize, time_utc_us: u64) -> Result<(), DatasetError> {
        let position = match self.sorties.binary_search_by_key(&sortie, |s| s.0) {
            Ok(_) => return Ok(()),
            Err(position) => position,
        };
        self.append(&JournalEntry::Sortie { sortie, started_utc_us: time_utc_us })?;
        self.sorties.insert(position, (sortie, time_utc_us));
        self.ended_utc_us = None;
        self.write_derived_files()
    }

    /// Closes the dataset (journal `closed`, manifest state closed) and
    /// returns the final manifest. Closing a closed dataset changes nothing.
    pub fn close(&mut self, ended_utc_us: u64) -> Result<Manifest, DatasetError> {
        if self.ended_utc_us.is_none() {
            self.append(&JournalEntry::Closed { ended_utc_us })?;
            self.ended_utc_us = Some(ended_utc_us);
            self.write_derived_files()?;
        }
        Ok(self.manifest())
    }

    /// The header.
    pub fn header(&self) -> &DatasetHeader {
        &self.header
    }

    /// The frames, by capture index.
    pub fn frames(&self) -> &[FrameRecord] {
        &self.frames
    }

    /// Whether capture `capture_index` has a frame.
    pub fn has_capture(&self, capture_index: usize) -> bool {
        self.frames.binary_search_by_key(&capture_index, |f| f.capture_index).is_ok()
    }

    /// Planned capture indices without a frame, ascending.
    pub fn missing_captures(&self) -> Vec<usize> {
        (0..self.header.planned_captures).filter(|&i| !self.has_capture(i)).collect()
    }

    /// The dataset's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest as it stands.
    pub fn manifest(&self) -> Manifest {
        let header = &self.header;
        let mut sorties: Vec<SortieSummary> = self
            .sorties
            .iter()
            .map(|&(sortie, started)| SortieSummary { sortie, started_utc_us: Some(started), frames: 0 })
            .collect();
        for frame in &self.frames {
            match sorties.iter_mut().find(|s| s.sortie == frame.sortie) {
                Some(summary) => summary.frames += 1,
                None => sorties.push(SortieSummary { sortie: frame.sortie, started_utc_us: None, frames: 1 }),
            }
        }
        sorties.sort_by_key(|s| s.sortie);
        let count_source = |source| self.frames.iter().filter(|f| f.pose_source == source).count();
        Manifest {
            schema_version: SCHEMA_VERSION,
            spec_sha256: header.spec_sha256.clone(),
            plan_sha256: header.plan_sha256.clone(),
            mission_name: header.mission_name.clone(),
            vehicle: header.vehicle.clone(),
            started_utc_us: header.started_utc_us,
            ended_utc_us: self.ended_utc_us,
            state: if self.ended_utc_us.is_some() { DatasetState::Closed } else { DatasetState::Open },
            sorties,
            frames: FrameCounts {
                planned: header.planned_captures,
                captured: self.frames.len(),
                reshot: self.frames.iter().filter(|f| f.reshot).count(),
                missing: self.missing_captures(),
            },
            pose_sync: PoseSyncStats {
                from_telemetry: count_source(PoseSource::Telemetry),
                from_camera_message: count_source(PoseSource::CameraMessage),
                sync_residual_m: residual_stats(self.frames.iter().filter_map(|f| f.sync_residual_m)),
                sync_residual_deg: residual_stats(self.frames.iter().filter_map(|f| f.sync_residual_deg)),
            },
            camera: header.camera.clone(),
        }
    }

    /// Appends one entry as one write of a whole line, then syncs it.
    fn append(&mut self, entry: &JournalEntry) -> Result<(), DatasetError> {
        let path = self.dir.join(JOURNAL_FILE);
        let line = journal_line(entry, &path)?;
        if self.journal_needs_repair {
            truncate(&self.journal, &path, self.journal_len)?;
            self.journal_needs_repair = false;
        }
        let result = self.journal.write_all(&line).and_then(|()| self.journal.sync_data());
        if let Err(source) = result {
            // Part of the line may be in the file: cut it off now, or before
            // the next append if that fails too, so it never sits mid-journal.
            self.journal_needs_repair = truncate(&self.journal, &path, self.journal_len).is_err();
            return Err(io_error("append to", &path, source));
        }
        self.journal_len += line.len() as u64;
        Ok(())
    }

    /// Rewrites transforms.json, poses.csv and manifest.json (the manifest
    /// last, so a reader that sees its counts finds the frames listed).
    fn write_derived_files(&self) -> Result<(), DatasetError> {
        let refined = self.dir.join(TRANSFORMS_PRIOR_FILE).is_file();
        let transforms_path = self.dir.join(if refined { TRANSFORMS_PRIOR_FILE } else { TRANSFORMS_FILE });
        let transforms = transforms_json(&self.header, &self.frames);
        fs_atomic::write(&transforms_path, &to_json(&transforms, &transforms_path)?)?;
        fs_atomic::write(&self.dir.join(POSES_FILE), poses_csv(&self.frames).as_bytes())?;
        let manifest_path = self.dir.join(MANIFEST_FILE);
        fs_atomic::write(&manifest_path, &to_json(&self.manifest(), &manifest_path)?)?;
        Ok(())
    }
}

/// `images/frame_NNNNN.jpg`, relative to the dataset folder.
pub fn image_relative_path(capture_index: usize) -> String {
    format!("{IMAGES_DIR}/frame_{capture_index:05}.jpg")
}

/// nerfstudio's camera-to-world matrix (OpenGL camera axes, local ENU
/// metres, row-major) of a frame.
pub fn nerfstudio_transform_matrix(frame: &FrameRecord) -> [[f64; 4]; 4] {
    let [w, x, y, z] = frame.enu_from_camera_wxyz;
    let enu_from_opencv = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    let enu_from_camera =
        Isometry3::from_parts(Translation3::from(Vector3::from(frame.position_enu_m)), enu_from_opencv);
    crate::reconstruct::input::opengl_camera_to_world(&enu_from_camera.inverse())
}

#[derive(Serialize)]
struct Transforms {
    camera_model: &'static str,
    fl_x: f64,
    fl_y: f64,
    cx: f64,
    cy: f64,
    w: u32,
    h: u32,
    k1: f64,
    k2: f64,
    p1: f64,
    p2: f64,
    frames: Vec<TransformsFrame>,
    world_origin: Geodetic,
    /// Ours, beside nerfstudio's keys: the structure's volume (`[min, max]`, ENU metres).
    #[serde(skip_serializing_if = "Option::is_none")]
    scene_box_enu_m: Option<[[f64; 3]; 2]>,
}

#[derive(Serialize)]
struct TransformsFrame {
    file_path: String,
    transform_matrix: [[f64; 4]; 4],
    capture_index: usize,
    time_utc_us: u64,
}

fn transforms_json(header: &DatasetHeader, frames: &[FrameRecord]) -> Transforms {
    let k = &header.camera.intrinsics;
    Transforms {
        camera_model: "OPENCV",
        fl_x: k.fl_x,
        fl_y: k.fl_y,
        cx: k.cx,
        cy: k.cy,
        w: k.w,
        h: k.h,
        k1: k.k1,
        k2: k.k2,
        p1: k.p1,
        p2: k.p2,
        frames: frames
            .iter()
            .map(|f| TransformsFrame {
                file_path: image_relative_path(f.capture_index),
                transform_matrix: nerfstudio_transform_matrix(f),
                capture_index: f.capture_index,
                time_utc_us: f.time_utc_us,
            })
            .collect(),
        world_origin: header.world_origin,
        scene_box_enu_m: header.scene_box_enu_m,
    }
}

/// poses.csv's header line.
pub const POSES_CSV_HEADER: &str = "index,capture_index,image_index,sortie,time_utc_us,lat_deg,lon_deg,alt_amsl_m,\
east_m,north_m,up_m,qw,qx,qy,qz,gimbal_pitch_deg,gimbal_yaw_deg,pose_source,sync_residual_m,sync_residual_deg,reshot";

fn poses_csv(frames: &[FrameRecord]) -> String {
    let optional = |value: Option<f64>| value.map(|v| format!("{v:.4}")).unwrap_or_default();
    let mut csv = String::with_capacity(64 + frames.len() * 200);
    csv.push_str(POSES_CSV_HEADER);
    csv.push('\n');
    for (index, f) in frames.iter().enumerate() {
        let [east, north, up] = f.position_enu_m;
        let [qw, qx, qy, qz] = f.enu_from_camera_wxyz;
        let source = match f.pose_source {
            PoseSource::Telemetry => "telemetry",
            PoseSource::CameraMessage => "camera_message",
        };
        csv.push_str(&format!(
            "{index},{},{},{},{},{:.9},{:.9},{:.4},{east:.4},{north:.4},{up:.4},{qw:.9},{qx:.9},{qy:.9},{qz:.9},\
             {:.4},{:.4},{source},{},{},{}\n",
            f.capture_index,
            f.image_index,
            f.sortie,
            f.time_utc_us,
            f.lat_deg,
            f.lon_deg,
            f.alt_amsl_m,
            f.gimbal_pitch_deg,
            f.gimbal_yaw_deg,
            optional(f.sync_residual_m),
            optional(f.sync_residual_deg),
            f.reshot,
        ));
    }
    csv
}

fn residual_stats(values: impl Iterator<Item = f64>) -> ResidualStats {
    let mut sorted: Vec<f64> = values.collect();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    if n == 0 {
        return ResidualStats { count: 0, median: None, p95: None, max: None };
    }
    let median = if n % 2 == 1 { sorted[n / 2] } else { (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0 };
    // Nearest rank: the smallest value with at least 95 % at or below it.
    let p95_rank = (n * 95).div_ceil(100).max(1);
    ResidualStats { count: n, median: Some(median), p95: Some(sorted[p95_rank - 1]), max: sorted.last().copied() }
}

/// Parses the journal; a torn last line (no newline, or a newline-ended
/// line that is not complete JSON) is left out of `valid_len`.
fn replay(path: &Path, bytes: &[u8]) -> Result<Replayed, DatasetError> {
    let complete_len = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let lines: Vec<&[u8]> = bytes[..complete_len].split_inclusive(|&b| b == b'\n').collect();
    let mut entries = Vec::with_capacity(lines.len());
    let mut valid_len = 0u64;
    for (number, line) in lines.iter().enumerate() {
        match serde_json::from_slice::<JournalEntry>(line) {
            Ok(entry) => {
                entries.push((number + 1, entry));
                valid_len += line.len() as u64;
            }
            // Torn: the data of an interrupted append (a prefix, or zeros
            // where the file grew before its data reached the disk).
            Err(error)
                if number + 1 == lines.len()
                    && complete_len == bytes.len()
                    && matches!(
                        error.classify(),
                        serde_json::error::Category::Syntax | serde_json::error::Category::Eof
                    ) => {}
            Err(error) => {
                return Err(DatasetError::CorruptLine {
                    path: path.to_path_buf(),
                    line: number + 1,
                    expected: "a JSON journal entry (type header, frame, sortie or closed)",
                    reason: error.to_string(),
                });
            }
        }
    }
    let mut entries = entries.into_iter();
    let header = match entries.next() {
        Some((_, JournalEntry::Header(header))) => header,
        Some((line, _)) => {
            return Err(DatasetError::CorruptLine {
                path: path.to_path_buf(),
                line,
                expected: "the header (type header) as the first line",
                reason: "found another entry type".to_string(),
            });
        }
        None => return Err(DatasetError::NoHeader { path: path.to_path_buf() }),
    };
    if header.schema_version != SCHEMA_VERSION {
        return Err(DatasetError::UnsupportedSchema {
            path: path.to_path_buf(),
            found: header.schema_version,
            expected: SCHEMA_VERSION,
        });
    }
    let mut replayed = Replayed { header, frames: Vec::new(), sorties: Vec::new(), ended_utc_us: None, valid_len };
    for (line, entry) in entries {
        match entry {
            JournalEntry::Header(_) => {
                return Err(DatasetError::CorruptLine {
                    path: path.to_path_buf(),
                    line,
                    expected: "a frame, sortie or closed entry",
                    reason: "a second header".to_string(),
                });
            }
            JournalEntry::Frame(frame) => {
                match replayed.frames.binary_search_by_key(&frame.capture_index, |f| f.capture_index) {
                    // add_frame never journals a capture twice; should a
                    // journal hold one anyway, the first frame stands, as
                    // it did for the agent that wrote it.
                    Ok(_) => tracing::warn!(
                        path = %path.display(),
                        line,
                        capture_index = frame.capture_index,
                        "capture journalled twice; keeping the first"
                    ),
                    Err(position) => replayed.frames.insert(position, frame),
                }
                replayed.ended_utc_us = None;
            }
            JournalEntry::Sortie { sortie, started_utc_us } => {
                if let Err(position) = replayed.sorties.binary_search_by_key(&sortie, |s| s.0) {
                    replayed.sorties.insert(position, (sortie, started_utc_us));
                }
                replayed.ended_utc_us = None;
            }
            JournalEntry::Closed { ended_utc_us } => replayed.ended_utc_us = Some(ended_utc_us),
        }
    }
    Ok(replayed)
}

fn validate_header(header: &DatasetHeader) -> Result<(), DatasetError> {
    let invalid = |field, expected, found: String| Err(DatasetError::InvalidHeader { field, expected, found });
    if header.schema_version != SCHEMA_VERSION {
        return invalid("schema_version", "1", header.schema_version.to_string());
    }
    let k = &header.camera.intrinsics;
    for (field, value) in [("camera.intrinsics.fl_x", k.fl_x), ("camera.intrinsics.fl_y", k.fl_y)] {
        if !(value.is_finite() && value > 0.0) {
            return invalid(field, "a finite focal length > 0 px", value.to_string());
        }
    }
    for (field, value) in [
        ("camera.intrinsics.cx", k.cx),
        ("camera.intrinsics.cy", k.cy),
        ("camera.intrinsics.k1", k.k1),
        ("camera.intrinsics.k2", k.k2),
        ("camera.intrinsics.p1", k.p1),
        ("camera.intrinsics.p2", k.p2),
    ] {
        if !value.is_finite() {
            return invalid(field, "a finite number", value.to_string());
        }
    }
    if k.w == 0 || k.h == 0 {
        return invalid("camera.intrinsics.w/h", "an image size of at least 1×1 px", format!("{}×{}", k.w, k.h));
    }
    if !(header.camera.focal_length_mm.is_finite() && header.camera.focal_length_mm >= 0.0) {
        return invalid("camera.focal_length_mm", "a finite length ≥ 0 mm", header.camera.focal_length_mm.to_string());
    }
    let origin = &header.world_origin;
    if !(origin.lat_deg.is_finite() && origin.lon_deg.is_finite() && origin.alt_amsl_m.is_finite())
        || origin.lat_deg.abs() > 90.0
        || origin.lon_deg.abs() > 180.0
    {
        return invalid(
            "world_origin",
            "a WGS84 position (|lat| ≤ 90°, |lon| ≤ 180°, finite altitude)",
            format!("{origin:?}"),
        );
    }
    Ok(())
}

fn validate_frame(record: &FrameRecord, planned_captures: usize) -> Result<(), DatasetError> {
    let invalid = |field, expected: &str, found: String| {
        Err(DatasetError::InvalidFrame {
            capture_index: record.capture_index,
            field,
            expected: expected.to_string(),
            found,
        })
    };
    if record.capture_index >= planned_captures {
        return invalid(
            "capture_index",
            &format!("a planned capture index (0..{planned_captures})"),
            record.capture_index.to_string(),
        );
    }
    let [east, north, up] = record.position_enu_m;
    let [qw, qx, qy, qz] = record.enu_from_camera_wxyz;
    for (field, value) in [
        ("alt_amsl_m", record.alt_amsl_m),
        ("position_enu_m", east),
        ("position_enu_m", north),
        ("position_enu_m", up),
        ("enu_from_camera_wxyz", qw),
        ("enu_from_camera_wxyz", qx),
        ("enu_from_camera_wxyz", qy),
        ("enu_from_camera_wxyz", qz),
        ("gimbal_pitch_deg", record.gimbal_pitch_deg),
        ("gimbal_yaw_deg", record.gimbal_yaw_deg),
    ] {
        if !value.is_finite() {
            return invalid(field, "a finite number", value.to_string());
        }
    }
    if !(record.lat_deg.is_finite() && record.lat_deg.abs() <= 90.0) {
        return invalid("lat_deg", "a latitude in [-90, 90] degrees", record.lat_deg.to_string());
    }
    if !(record.lon_deg.is_finite() && record.lon_deg.abs() <= 180.0) {
        return invalid("lon_deg", "a longitude in [-180, 180] degrees", record.lon_deg.to_string());
    }
    let norm = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
    if (norm - 1.0).abs() > 1e-6 {
        return invalid("enu_from_camera_wxyz", "a unit quaternion (norm 1 ± 1e-6)", format!("norm {norm}"));
    }
    for (field, value) in [("sync_residual_m", record.sync_residual_m), ("sync_residual_deg", record.sync_residual_deg)]
    {
        if let Some(value) = value
            && !(value.is_finite() && value >= 0.0)
        {
            return invalid(field, "a finite residual ≥ 0 or none", value.to_string());
        }
    }
    Ok(())
}

fn journal_line(entry: &JournalEntry, path: &Path) -> Result<Vec<u8>, DatasetError> {
    let mut line = to_json_compact(entry, path)?;
    line.push(b'\n');
    Ok(line)
}

fn to_json_compact<T: Serialize>(value: &T, path: &Path) -> Result<Vec<u8>, DatasetError> {
    serde_json::to_vec(value).map_err(|source| DatasetError::Json { path: path.to_path_buf(), source })
}

fn to_json<T: Serialize>(value: &T, path: &Path) -> Result<Vec<u8>, DatasetError> {
    let mut bytes =
        serde_json::to_vec_pretty(value).map_err(|source| DatasetError::Json { path: path.to_path_buf(), source })?;
    bytes.push(b'\n');
    Ok(bytes)
}

fn io_error(action: &'static str, path: &Path, source: std::io::Error) -> DatasetError {
    DatasetError::Io { action, path: path.to_path_buf(), source }
}

fn read(path: &Path) -> Result<Vec<u8>, DatasetError> {
    fs::read(path).map_err(|source| io_error("read", path, source))
}

fn open_for_append(path: &Path) -> Result<File, DatasetError> {
    OpenOptions::new().append(true).open(path).map_err(|source| io_error("open for appending", path, source))
}

fn truncate(file: &File, path: &Path, len: u64) -> Result<(), DatasetError> {
    file.set_len(len).and_then(|()| file.sync_all()).map_err(|source| io_error("truncate", path, source))
}

/// Makes renames into `dir` durable (on Unix a directory's entries are
/// synced through the directory itself).
fn sync_dir(dir: &Path) -> Result<(), DatasetError> {
    #[cfg(unix)]
    File::open(dir).and_then(|d| d.sync_all()).map_err(|source| io_error("sync", dir, source))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Removes temporaries a killed atomic write left in `dir` (fs_atomic's
/// `.name.tmp-PID`), so the folder holds only finished files. Best effort:
/// a leftover temporary is harmless to readers.
fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') && name.contains(".tmp-") {
            let _ = fs::remove_file(entry.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::exif::tests::tiny_jpeg;
    use crate::geo::world_from_camera_rotation;

    fn header(planned_captures: usize) -> DatasetHeader {
        DatasetHeader {
            schema_version: SCHEMA_VERSION,
            mission_name: "tower".to_string(),
            spec_sha256: "5pec".to_string(),
            plan_sha256: "p1an".to_string(),
            vehicle: VehicleIdentity { system_id: 1, autopilot: "px4".to_string() },
            camera: CameraInfo {
                make: "Twinspect".to_string(),
                model: "SimCam".to_string(),
                focal_length_mm: 8.8,
                intrinsics: Intrinsics {
                    fl_x: 1000.0,
                    fl_y: 1000.0,
                    cx: 4.0,
                    cy: 4.0,
                    w: 8,
                    h: 8,
                    k1: 0.0,
                    k2: 0.0,
                    p1: 0.0,
                    p2: 0.0,
                },
            },
            world_origin: Geodetic { lat_deg: 47.397742, lon_deg: 8.545594, alt_amsl_m: 488.0 },
            planned_captures,
            started_utc_us: 1_700_000_000_000_000,
            scene_box_enu_m: Some([[-1.0, -1.0, 0.02], [1.0, 1.0, 3.0]]),
        }
    }

    /// A frame whose camera looks along `yaw_deg`, horizontal.
    fn frame(capture_index: usize, yaw_deg: f64) -> FrameRecord {
        let q = UnitQuaternion::from_rotation_matrix(&world_from_camera_rotation(yaw_deg, 0.0));
        FrameRecord {
            capture_index,
            image_index: capture_index as i32 + 100,
            sortie: 1,
            time_utc_us: 1_700_000_000_000_000 + capture_index as u64 * 1_000_000,
            lat_deg: 47.3978,
            lon_deg: 8.5456,
            alt_amsl_m: 508.0,
            position_enu_m: [capture_index as f64, -2.0, 20.0],
            enu_from_camera_wxyz: [q.w, q.i, q.j, q.k],
            gimbal_pitch_deg: 0.0,
            gimbal_yaw_deg: yaw_deg,
            pose_source: PoseSource::CameraMessage,
            sync_residual_m: Some(0.01 * (capture_index + 1) as f64),
            sync_residual_deg: None,
            reshot: false,
        }
    }

    struct Fixture {
        root: tempfile::TempDir,
        source: PathBuf,
    }

    impl Fixture {
        fn new() -> Self {
            let root = tempfile::tempdir().unwrap();
            let source = root.path().join("camera.jpg");
            fs::write(&source, tiny_jpeg()).unwrap();
            Fixture { root, source }
        }

        fn dir(&self, name: &str) -> PathBuf {
            self.root.path().join(name)
        }
    }

    fn json(path: &Path) -> serde_json::Value {
        serde_json::from_slice(&fs::read(path).unwrap()).unwrap()
    }

    /// Everything another tool would check: every derived file parses and
    /// lists exactly the journal's frames, and every listed image exists.
    fn assert_consistent(dataset: &Dataset) {
        let dir = dataset.dir();
        let indices: Vec<usize> = dataset.frames().iter().map(|f| f.capture_index).collect();
        let transforms = json(&dir.join(TRANSFORMS_FILE));
        let listed: Vec<usize> = transforms["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| {
                assert!(dir.join(f["file_path"].as_str().unwrap()).is_file(), "{f}");
                f["capture_index"].as_u64().unwrap() as usize
            })
            .collect();
        assert_eq!(listed, indices);
        let csv = fs::read_to_string(dir.join(POSES_FILE)).unwrap();
        let rows: Vec<usize> = csv.lines().skip(1).map(|row| row.split(',').nth(1).unwrap().parse().unwrap()).collect();
        assert_eq!(rows, indices);
        let manifest: Manifest = serde_json::from_slice(&fs::read(dir.join(MANIFEST_FILE)).unwrap()).unwrap();
        assert_eq!(manifest, dataset.manifest());
        assert_eq!(manifest.frames.captured, indices.len());
    }

    #[test]
    fn frames_appear_in_every_derived_file_sorted_by_capture_index() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(5)).unwrap();
        for index in [3, 0, 1] {
            assert_eq!(dataset.add_frame(&fixture.source, frame(index, 0.0)).unwrap(), AddOutcome::Added);
        }
        assert_consistent(&dataset);

        let transforms = json(&dir.join(TRANSFORMS_FILE));
        assert_eq!(transforms["camera_model"], "OPENCV");
        assert_eq!(transforms["fl_x"], 1000.0);
        assert_eq!(transforms["w"], 8);
        assert_eq!(transforms["k1"], 0.0);
        assert_eq!(transforms["world_origin"]["lat_deg"], 47.397742);
        assert_eq!(transforms["scene_box_enu_m"], serde_json::json!([[-1.0, -1.0, 0.02], [1.0, 1.0, 3.0]]));
        assert!(transforms.get("applied_transform").is_none());
        assert_eq!(transforms["frames"][2]["file_path"], "images/frame_00003.jpg");
        assert_eq!(transforms["frames"][2]["time_utc_us"], 1_700_000_003_000_000u64);

        let csv = fs::read_to_string(dir.join(POSES_FILE)).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], POSES_CSV_HEADER);
        assert!(
            lines[3]
                .starts_with("2,3,103,1,1700000003000000,47.397800000,8.545600000,508.0000,3.0000,-2.0000,20.0000,")
        );
        assert!(lines[3].ends_with(",0.0000,0.0000,camera_message,0.0400,,false"), "{}", lines[3]);

        let manifest = json(&dir.join(MANIFEST_FILE));
        assert_eq!(manifest["state"], "open");
        assert_eq!(manifest["ended_utc_us"], serde_json::Value::Null);
        assert_eq!(manifest["frames"]["missing"], serde_json::json!([2, 4]));
        assert_eq!(manifest["plan_sha256"], "p1an");
    }

    #[test]
    fn a_camera_looking_north_has_the_opengl_matrix_nerfstudio_expects() {
        let matrix = nerfstudio_transform_matrix(&frame(7, 0.0));
        // OpenGL camera: x right = east, y up = up, z back = south.
        let expected = [[1.0, 0.0, 0.0, 7.0], [0.0, 0.0, -1.0, -2.0], [0.0, 1.0, 0.0, 20.0], [0.0, 0.0, 0.0, 1.0]];
        for (row, expected_row) in matrix.iter().zip(expected) {
            for (value, expected_value) in row.iter().zip(expected_row) {
                assert!((value - expected_value).abs() < 1e-12, "{matrix:?}");
            }
        }
        // Looking east: back (z) points west, right (x) points south.
        let east = nerfstudio_transform_matrix(&frame(0, 90.0));
        assert!((east[0][2] + 1.0).abs() < 1e-12 && (east[1][0] + 1.0).abs() < 1e-12, "{east:?}");
    }

    #[test]
    fn the_stored_image_is_the_source_geotagged() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(2)).unwrap();
        dataset.add_frame(&fixture.source, frame(1, 0.0)).unwrap();
        let stored = fs::read(dir.join("images/frame_00001.jpg")).unwrap();
        let metadata =
            little_exif::metadata::Metadata::new_from_vec(&stored, little_exif::filetype::FileExtension::JPEG).unwrap();
        let make = metadata.get_tag(&little_exif::exif_tag::ExifTag::Make(String::new())).next().cloned();
        assert_eq!(make, Some(little_exif::exif_tag::ExifTag::Make("Twinspect".to_string())));
        assert!(stored.ends_with(&tiny_jpeg()[2..]));
    }

    #[test]
    fn a_duplicate_capture_index_is_not_added_twice() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(3)).unwrap();
        assert_eq!(dataset.add_frame(&fixture.source, frame(1, 0.0)).unwrap(), AddOutcome::Added);
        let journal = fs::read(dir.join(JOURNAL_FILE)).unwrap();
        assert_eq!(dataset.add_frame(&fixture.source, frame(1, 45.0)).unwrap(), AddOutcome::Duplicate);
        assert_eq!(fs::read(dir.join(JOURNAL_FILE)).unwrap(), journal);
        assert_eq!(dataset.frames().len(), 1);
        assert_eq!(dataset.frames()[0].gimbal_yaw_deg, 0.0);
        let resumed = Dataset::resume(&dir, None).unwrap();
        assert_eq!(resumed.frames().len(), 1);
    }

    #[test]
    fn a_torn_last_line_is_dropped_and_every_complete_frame_kept() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(4)).unwrap();
        dataset.add_frame(&fixture.source, frame(0, 0.0)).unwrap();
        dataset.add_frame(&fixture.source, frame(1, 0.0)).unwrap();
        drop(dataset);
        let journal_path = dir.join(JOURNAL_FILE);
        let complete = fs::read(&journal_path).unwrap();
        let mut torn = complete.clone();
        torn.extend_from_slice(br#"{"type":"frame","capture_index":2,"image_in"#);
        fs::write(&journal_path, &torn).unwrap();

        let mut resumed = Dataset::resume(&dir, Some("p1an")).unwrap();
        assert_eq!(resumed.frames().iter().map(|f| f.capture_index).collect::<Vec<_>>(), vec![0, 1]);
        assert_eq!(fs::read(&journal_path).unwrap(), complete, "the torn line is truncated away");
        assert_consistent(&resumed);
        resumed.add_frame(&fixture.source, frame(2, 0.0)).unwrap();
        drop(resumed);
        assert_eq!(Dataset::resume(&dir, None).unwrap().frames().len(), 3);
    }

    #[test]
    fn a_newline_ended_last_line_of_zeros_counts_as_torn() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(2)).unwrap();
        dataset.add_frame(&fixture.source, frame(0, 0.0)).unwrap();
        drop(dataset);
        let journal_path = dir.join(JOURNAL_FILE);
        let complete = fs::read(&journal_path).unwrap();
        let mut torn = complete.clone();
        torn.extend_from_slice(&[0, 0, 0, b'\n']);
        fs::write(&journal_path, &torn).unwrap();
        assert_eq!(Dataset::resume(&dir, None).unwrap().frames().len(), 1);
        assert_eq!(fs::read(&journal_path).unwrap(), complete);
    }

    #[test]
    fn a_corrupt_middle_line_is_an_error_naming_the_journal_and_line() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(4)).unwrap();
        for index in 0..3 {
            dataset.add_frame(&fixture.source, frame(index, 0.0)).unwrap();
        }
        drop(dataset);
        let journal_path = dir.join(JOURNAL_FILE);
        let text = fs::read_to_string(&journal_path).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        lines[2].truncate(20);
        fs::write(&journal_path, lines.join("\n") + "\n").unwrap();

        let error = Dataset::resume(&dir, None).unwrap_err();
        assert!(matches!(error, DatasetError::CorruptLine { line: 3, .. }), "{error:?}");
        let message = error.to_string();
        assert!(message.contains("journal.jsonl") && message.contains("line 3"), "{message}");
        // Nothing was truncated on the way to the error.
        assert_eq!(fs::read_to_string(&journal_path).unwrap(), lines.join("\n") + "\n");
    }

    #[test]
    fn a_complete_last_line_of_the_wrong_shape_is_an_error_not_a_torn_line() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        drop(Dataset::create(&dir, header(1)).unwrap());
        let journal_path = dir.join(JOURNAL_FILE);
        let mut bytes = fs::read(&journal_path).unwrap();
        bytes.extend_from_slice(b"{\"type\":\"frame\",\"capture_index\":0}\n");
        fs::write(&journal_path, bytes).unwrap();
        assert!(matches!(Dataset::resume(&dir, None), Err(DatasetError::CorruptLine { line: 2, .. })));
    }

    #[test]
    fn resuming_for_another_plan_is_refused_naming_both_hashes() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        drop(Dataset::create(&dir, header(1)).unwrap());
        let error = Dataset::resume(&dir, Some("0the4")).unwrap_err();
        let message = error.to_string();
        assert!(message.contains("p1an") && message.contains("0the4"), "{message}");
        assert!(Dataset::resume(&dir, Some("p1an")).is_ok());
    }

    #[test]
    fn create_on_a_folder_with_a_journal_is_refused_and_says_resume() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        drop(Dataset::create(&dir, header(1)).unwrap());
        let error = Dataset::create(&dir, header(1)).unwrap_err();
        assert!(matches!(error, DatasetError::AlreadyExists { .. }));
        assert!(error.to_string().contains("resume"), "{error}");
    }

    #[test]
    fn a_create_cut_short_before_its_header_was_complete_can_be_created_again() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join(JOURNAL_FILE), br#"{"type":"header","schema_ver"#).unwrap();
        assert!(matches!(Dataset::resume(&dir, None), Err(DatasetError::NoHeader { .. })));
        let dataset = Dataset::create(&dir, header(1)).unwrap();
        assert_consistent(&dataset);
        assert!(Dataset::resume(&dir, None).is_ok());
    }

    #[test]
    fn resume_without_a_journal_says_what_it_looked_for() {
        let fixture = Fixture::new();
        let error = Dataset::resume(&fixture.dir("nothing"), None).unwrap_err();
        assert!(matches!(error, DatasetError::NoJournal { .. }));
        assert!(error.to_string().contains("journal.jsonl"), "{error}");
    }

    #[test]
    fn missing_captures_and_manifest_counts_follow_the_frames() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(5)).unwrap();
        dataset.start_sortie(1, 10).unwrap();
        dataset.add_frame(&fixture.source, frame(0, 0.0)).unwrap();
        dataset.add_frame(&fixture.source, FrameRecord { reshot: true, ..frame(2, 0.0) }).unwrap();
        dataset.start_sortie(2, 20).unwrap();
        let mut telemetry = FrameRecord { sortie: 2, pose_source: PoseSource::Telemetry, ..frame(4, 0.0) };
        telemetry.sync_residual_deg = Some(0.5);
        dataset.add_frame(&fixture.source, telemetry).unwrap();
        assert_eq!(dataset.missing_captures(), vec![1, 3]);
        assert!(dataset.has_capture(2) && !dataset.has_capture(3));

        let manifest = dataset.manifest();
        assert_eq!(manifest.frames, FrameCounts { planned: 5, captured: 3, reshot: 1, missing: vec![1, 3] });
        assert_eq!(
            manifest.sorties,
            vec![
                SortieSummary { sortie: 1, started_utc_us: Some(10), frames: 2 },
                SortieSummary { sortie: 2, started_utc_us: Some(20), frames: 1 },
            ]
        );
        assert_eq!((manifest.pose_sync.from_telemetry, manifest.pose_sync.from_camera_message), (1, 2));
        // Residuals 0.01, 0.03, 0.05 m; one frame has an angle.
        let m = &manifest.pose_sync.sync_residual_m;
        assert_eq!(m.count, 3);
        assert!((m.median.unwrap() - 0.03).abs() < 1e-12 && (m.max.unwrap() - 0.05).abs() < 1e-12);
        assert!((m.p95.unwrap() - 0.05).abs() < 1e-12);
        assert_eq!(manifest.pose_sync.sync_residual_deg.count, 1);
        assert_consistent(&dataset);
        // Repeating a sortie start (a restarted agent) records nothing new.
        dataset.start_sortie(2, 99).unwrap();
        assert_eq!(dataset.manifest().sorties[1].started_utc_us, Some(20));
    }

    #[test]
    fn residual_percentiles_use_the_nearest_rank() {
        let stats = residual_stats((1..=100).map(f64::from));
        assert_eq!((stats.median, stats.p95, stats.max), (Some(50.5), Some(95.0), Some(100.0)));
        assert_eq!(residual_stats(std::iter::empty()).median, None);
    }

    #[test]
    fn a_closed_dataset_resumes_and_reopens_when_a_frame_is_added() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(3)).unwrap();
        dataset.add_frame(&fixture.source, frame(0, 0.0)).unwrap();
        let closed = dataset.close(1_700_000_100_000_000).unwrap();
        assert_eq!((closed.state, closed.ended_utc_us), (DatasetState::Closed, Some(1_700_000_100_000_000)));
        assert_eq!(json(&dir.join(MANIFEST_FILE))["state"], "closed");
        drop(dataset);

        let mut resumed = Dataset::resume(&dir, Some("p1an")).unwrap();
        assert_eq!(resumed.manifest().state, DatasetState::Closed);
        resumed.start_sortie(2, 1_700_000_200_000_000).unwrap();
        resumed.add_frame(&fixture.source, FrameRecord { sortie: 2, ..frame(1, 0.0) }).unwrap();
        assert_eq!(resumed.manifest().state, DatasetState::Open);
        assert_eq!(json(&dir.join(MANIFEST_FILE))["ended_utc_us"], serde_json::Value::Null);
        assert_consistent(&resumed);
        drop(resumed);
        let again = Dataset::resume(&dir, None).unwrap();
        assert_eq!((again.frames().len(), again.manifest().state), (2, DatasetState::Open));
    }

    #[test]
    fn a_refined_dataset_reopened_keeps_its_refined_transforms_and_writes_the_telemetry_to_the_prior() {
        let fixture = Fixture::new();
        let dir = fixture.dir("ds");
        let mut dataset = Dataset::create(&dir, header(3)).unwrap();
        dataset.add_frame(&fixture.source, frame(0, 0.0)).unwrap();
        drop(dataset);
        // What `twinspect refine` leaves: the telemetry as the prior, refined poses in transforms.json.
        fs::copy(dir.join(TRANSFORMS_FILE), dir.join(TRANSFORMS_PRIOR_FILE)).unwrap();
        let refined = br#"{"refined": true}"#;
        fs::write(dir.join(TRANSFORMS_FILE), refined).unwrap();

        let mut resumed = Dataset::resume(&dir, None).unwrap();
        resumed.add_frame(&fixture.source, frame(1, 0.0)).unwrap();
        assert_eq!(fs::read(dir.join(TRANSFORMS_FILE)).unwrap(), refined);
        let prior = json(&dir.join(TRANSFORMS_PRIOR_FILE));
        let listed: Vec<u64> =
            prior["frames"].as_array().unwrap().iter().map(|f| f["capture_index"].as_u64().unwrap()).collect();
        assert_eq!(listed, [0, 1]);
    }

    #[test]
    fn a_frame_outside_the_plan_or_with_a_bad_quaternion_is_refused_naming_the_field() {
        let fixture = Fixture::new();
        let mut dataset = Dataset::create(&fixture.dir("ds"), header(2)).unwrap();
        let error = dataset.add_frame(&fixture.source, frame(2, 0.0)).unwrap_err();
        assert!(error.to_string().contains("capture_index"), "{error}");
        let bad = FrameRecord { enu_from_camera_wxyz: [1.0, 1.0, 0.0, 0.0], ..frame(1, 0.0) };
        let error = dataset.add_frame(&fixture.source, bad).unwrap_err();
        assert!(error.to_string().contains("enu_from_camera_wxyz"), "{error}");
        assert!(dataset.frames().is_empty());
        assert!(!fixture.dir("ds").join("images/frame_00001.jpg").exists());
    }

    #[test]
    fn a_source_that_is_not_a_jpeg_is_refused_naming_the_file() {
        let fixture = Fixture::new();
        let png = fixture.dir("camera.png");
        fs::write(&png, b"\x89PNG\r\n\x1a\n").unwrap();
        let mut dataset = Dataset::create(&fixture.dir("ds"), header(1)).unwrap();
        let error = dataset.add_frame(&png, frame(0, 0.0)).unwrap_err();
        assert!(error.to_string().contains("camera.png"), "{error}");
        assert!(dataset.frames().is_empty());
    }

    fn copy_dir(from: &Path, to: &Path) {
        fs::create_dir_all(to).unwrap();
        for entry in fs::read_dir(from).unwrap() {
            let entry = entry.unwrap();
            let target = to.join(entry.file_name());
            if entry.file_type().unwrap().is_dir() {
                copy_dir(&entry.path(), &target);
            } else {
                fs::copy(entry.path(), &target).unwrap();
            }
        }
    }

    /// Simulates a SIGKILL at every point of `add_frame`: before the image
    /// (only a temporary in images/), after the image but with the journal
    /// line cut at every byte, and after the journal but before the derived
    /// files. Every state must resume to a consistent dataset with the frame
    /// either fully there or absent, and the retried add must complete it.
    #[test]
    fn a_crash_at_any_step_of_an_add_resumes_with_the_frame_or_without_it() {
        let fixture = Fixture::new();
        let before = fixture.dir("before");
        let mut dataset = Dataset::create(&before, header(3)).unwrap();
        dataset.add_frame(&fixture.source, frame(0, 0.0)).unwrap();
        drop(dataset);
        let after = fixture.dir("after");
        copy_dir(&before, &after);
        let mut dataset = Dataset::resume(&after, None).unwrap();
        dataset.add_frame(&fixture.source, frame(1, 30.0)).unwrap();
        drop(dataset);
        let journal_before = fs::read(before.join(JOURNAL_FILE)).unwrap();
        let journal_after = fs::read(after.join(JOURNAL_FILE)).unwrap();
        let line = &journal_after[journal_before.len()..];
        let frames_after = Dataset::resume(&after, None).unwrap().frames().to_vec();

        // (what, whether the frame's journal line is complete, the crash).
        type Crash = Box<dyn Fn(&Path)>;
        let mut states: Vec<(String, bool, Crash)> = Vec::new();
        states.push((
            "temporary image only".to_string(),
            false,
            Box::new(|dir: &Path| {
                fs::write(dir.join("images/.frame_00001.jpg.tmp-4242"), &tiny_jpeg()[..40]).unwrap();
                fs::write(dir.join(".poses.csv.tmp-4242"), b"index,cap").unwrap();
            }),
        ));
        for cut in 0..=line.len() {
            let image = fs::read(after.join("images/frame_00001.jpg")).unwrap();
            let mut journal = journal_before.clone();
            journal.extend_from_slice(&line[..cut]);
            states.push((
                format!("journal line cut at byte {cut} of {}", line.len()),
                cut == line.len(),
                Box::new(move |dir: &Path| {
                    fs::write(dir.join("images/frame_00001.jpg"), &image).unwrap();
                    fs::write(dir.join(JOURNAL_FILE), &journal).unwrap();
                }),
            ));
        }

        for (number, (what, complete, crash)) in states.iter().enumerate() {
            // Derived files stay as they were before the add.
            let dir = fixture.dir(&format!("crash{number}"));
            copy_dir(&before, &dir);
            crash(&dir);
            let mut resumed = Dataset::resume(&dir, Some("p1an")).unwrap_or_else(|e| panic!("{what}: {e}"));
            let indices: Vec<usize> = resumed.frames().iter().map(|f| f.capture_index).collect();
            assert_eq!(indices, if *complete { vec![0, 1] } else { vec![0] }, "{what}");
            assert_consistent(&resumed);
            assert!(
                fs::read_dir(dir.join(IMAGES_DIR)).unwrap().all(|e| !e
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with('.')),
                "{what}: temporaries are cleaned up"
            );
            assert!(!dir.join(".poses.csv.tmp-4242").exists(), "{what}");
            let outcome = resumed.add_frame(&fixture.source, frame(1, 30.0)).unwrap();
            assert_eq!(outcome, if *complete { AddOutcome::Duplicate } else { AddOutcome::Added }, "{what}");
            drop(resumed);
            let again = Dataset::resume(&dir, None).unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(again.frames(), frames_after, "{what}");
            assert_eq!(fs::read(dir.join(JOURNAL_FILE)).unwrap(), journal_after, "{what}");
            assert_consistent(&again);
        }
    }
}
