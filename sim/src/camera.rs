//! The MAVLink camera component (component 100): answers IMAGE_START_CAPTURE
//! (from a ground station, or forwarded by the autopilot from a mission
//! item), renders the scene from the *true* camera pose at exposure time,
//! writes the image, and reports CAMERA_IMAGE_CAPTURED and CAMERA_TRIGGER.
//! Every image also gets an entry in `truth.json` beside it: the true camera
//! centre and axes in local ENU about the scene origin.
//!
//! Camera pose: the centre is the vehicle position plus the mount offset
//! (body FRD) rotated by the vehicle attitude; the gimbal stabilises roll and
//! pitch, so the optical axis points along heading `vehicle yaw + gimbal
//! yaw` at elevation `gimbal pitch`. The CAMERA_IMAGE_CAPTURED quaternion is
//! the camera's FRD frame (x along the optical axis) relative to NED, as the
//! gimbal protocol states orientations.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::config::CameraConfig;
use crate::geo::{Enu, Geodetic};
use crate::vehicle::Truth;

/// Pinhole intrinsics of a rendered image (the world's type: OpenCV axes,
/// pixel centres at +½).
pub type Intrinsics = crate::world::CameraIntrinsics;

/// The intrinsics of the configured camera: square pixels, centred principal point.
pub fn intrinsics_of(c: &CameraConfig) -> Intrinsics {
    let sensor_height_mm = c.sensor_width_mm * f64::from(c.height_px) / f64::from(c.width_px);
    Intrinsics::from_sensor(c.width_px, c.height_px, c.sensor_width_mm, sensor_height_mm, c.focal_length_mm)
}

/// What the camera looks at.
pub trait SceneView: Send + Sync {
    /// Renders the view of a camera at `world_from_camera` (OpenCV axes, scene ENU).
    fn render(
        &self,
        intrinsics: &Intrinsics,
        world_from_camera: &Isometry3<f64>,
        supersampling: u32,
    ) -> image::RgbImage;
    /// The scene's geodetic origin.
    fn origin(&self) -> Geodetic;
}

impl SceneView for crate::world::Scene {
    fn render(
        &self,
        intrinsics: &Intrinsics,
        world_from_camera: &Isometry3<f64>,
        supersampling: u32,
    ) -> image::RgbImage {
        let options = crate::world::RenderOptions { supersampling, ..crate::world::RenderOptions::default() };
        crate::world::Scene::render(self, intrinsics, world_from_camera, &options)
    }

    fn origin(&self) -> Geodetic {
        let o = crate::world::Scene::origin(self);
        Geodetic { lat_deg: o.lat_deg, lon_deg: o.lon_deg, alt_amsl_m: o.alt_amsl_m }
    }
}

/// The true camera pose, in the scene's ENU frame (OpenCV camera axes).
pub fn camera_pose(truth: &Truth, config: &CameraConfig, vehicle_frame: &Enu, scene_frame: &Enu) -> Isometry3<f64> {
    let offset = Vector3::from(config.mount_offset_frd_m);
    let centre_vehicle_enu = truth.position_enu_m + truth.enu_from_body * frd_to_body_vector(&offset);
    let centre = scene_frame.to_enu(&vehicle_frame.to_geodetic(&centre_vehicle_enu));
    let yaw = (truth.yaw_deg + truth.gimbal_yaw_deg).to_radians();
    let pitch = truth.gimbal_pitch_deg.to_radians();
    let forward = Vector3::new(yaw.sin() * pitch.cos(), yaw.cos() * pitch.cos(), pitch.sin());
    let right = Vector3::new(yaw.cos(), -yaw.sin(), 0.0);
    let down = forward.cross(&right);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]));
    Isometry3::from_parts(Translation3::from(centre), UnitQuaternion::from_rotation_matrix(&rotation))
}

/// The body frame is FRD already; the mount offset is a body vector.
fn frd_to_body_vector(v: &Vector3<f64>) -> Vector3<f64> {
    *v
}

/// CAMERA_IMAGE_CAPTURED `q`: camera FRD (x = optical axis, y = right, z = down) relative to NED.
pub fn ned_from_camera_frd(world_from_camera: &Isometry3<f64>) -> UnitQuaternion<f64> {
    let r = world_from_camera.rotation.to_rotation_matrix();
    let (right, down, forward) =
        (r.matrix().column(0).into_owned(), r.matrix().column(1).into_owned(), r.matrix().column(2).into_owned());
    // ENU → NED: (e, n, u) → (n, e, -u).
    let ned = |v: Vector3<f64>| Vector3::new(v.y, v.x, -v.z);
    let m = Matrix3::from_columns(&[ned(forward), ned(right), ned(down)]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// One entry of `truth.json`.
#[derive(Debug, Clone, Serialize)]
pub struct TruthFrame {
    /// Image file name.
    pub file: String,
    /// CAMERA_IMAGE_CAPTURED image_index.
    pub image_index: i32,
    /// Exposure time, UTC microseconds.
    pub time_utc_us: u64,
    /// True camera centre, geodetic.
    pub lat_deg: f64,
    /// True camera centre, geodetic.
    pub lon_deg: f64,
    /// True camera centre, geodetic.
    pub alt_amsl_m: f64,
    /// True camera centre, scene ENU metres.
    pub position_enu_m: [f64; 3],
    /// Optical axis, ENU unit vector.
    pub forward_enu: [f64; 3],
    /// Image right, ENU unit vector.
    pub right_enu: [f64; 3],
    /// Image down, ENU unit vector.
    pub down_enu: [f64; 3],
    /// Intrinsics.
    pub fx: f64,
    /// Intrinsics.
    pub fy: f64,
    /// Intrinsics.
    pub cx: f64,
    /// Intrinsics.
    pub cy: f64,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
    /// The navigation's GNSS bias at exposure, ENU metres: a tag from
    /// telemetry can be no closer to the truth than this.
    pub gnss_bias_enu_m: [f64; 3],
}

impl TruthFrame {
    /// The entry for an image taken at `world_from_camera`.
    pub fn new(
        file: String,
        image_index: i32,
        time_utc_us: u64,
        world_from_camera: &Isometry3<f64>,
        scene: &Enu,
        k: &Intrinsics,
        gnss_bias_enu_m: &Vector3<f64>,
    ) -> Self {
        let c = world_from_camera.translation.vector;
        let g = scene.to_geodetic(&c);
        let r = world_from_camera.rotation.to_rotation_matrix();
        let col = |i: usize| {
            let v = r.matrix().column(i);
            [v[0], v[1], v[2]]
        };
        TruthFrame {
            file,
            image_index,
            time_utc_us,
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            alt_amsl_m: g.alt_amsl_m,
            position_enu_m: [c.x, c.y, c.z],
            forward_enu: col(2),
            right_enu: col(0),
            down_enu: col(1),
            fx: k.fx_px,
            fy: k.fy_px,
            cx: k.cx_px,
            cy: k.cy_px,
            width: k.width_px,
            height: k.height_px,
            gnss_bias_enu_m: [gnss_bias_enu_m.x, gnss_bias_enu_m.y, gnss_bias_enu_m.z],
        }
    }
}

/// `truth.json`: the scene origin and every frame so far.
#[derive(Debug, Clone, Serialize)]
pub struct TruthFile {
    /// Scene origin.
    pub origin: Geodetic,
    /// Frames, in capture order.
    pub frames: Vec<TruthFrame>,
}

impl TruthFile {
    /// Writes the file crash-safely (temporary file + rename).
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let text = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
        let path = dir.join("truth.json");
        let temporary = dir.join(".truth.json.tmp");
        std::fs::write(&temporary, text)?;
        std::fs::rename(temporary, path)
    }
}

/// File name of image `index`.
pub fn image_file_name(index: i32, format: &str) -> String {
    format!("IMG_{index:05}.{format}")
}

/// Writes an image in `format` (`jpg` or `png`) atomically (a temporary
/// `….tmp` renamed into place, as camera drivers do). A JPEG carries its
/// exposure time in EXIF as a camera's does: `DateTimeOriginal`,
/// `SubSecTimeOriginal` (milliseconds) and `OffsetTimeOriginal` "+00:00"
/// (the simulated camera's clock is the simulator's UTC).
pub fn save_image(image: &image::RgbImage, path: &PathBuf, format: &str, exposure_utc_us: u64) -> Result<(), String> {
    let temporary = path.with_extension(format!("{format}.tmp"));
    let encoded = match format {
        "png" => image.save_with_format(&temporary, image::ImageFormat::Png).map_err(|e| e.to_string()),
        _ => jpeg_with_exposure_time(image, exposure_utc_us)
            .and_then(|bytes| std::fs::write(&temporary, bytes).map_err(|e| e.to_string())),
    };
    encoded.map_err(|e| format!("{}: {e}", temporary.display()))?;
    std::fs::rename(&temporary, path).map_err(|e| format!("{}: {e}", path.display()))
}

fn jpeg_with_exposure_time(image: &image::RgbImage, exposure_utc_us: u64) -> Result<Vec<u8>, String> {
    use little_exif::exif_tag::ExifTag;
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 92)
        .encode_image(image)
        .map_err(|e| e.to_string())?;
    let time = i64::try_from(exposure_utc_us)
        .ok()
        .and_then(chrono::DateTime::from_timestamp_micros)
        .ok_or_else(|| format!("exposure time {exposure_utc_us} µs is out of range"))?;
    let mut metadata = little_exif::metadata::Metadata::new();
    metadata.set_tag(ExifTag::Make("twinspect".to_string()));
    metadata.set_tag(ExifTag::Model("twinspect-sim camera".to_string()));
    metadata.set_tag(ExifTag::DateTimeOriginal(time.format("%Y:%m:%d %H:%M:%S").to_string()));
    metadata.set_tag(ExifTag::SubSecTimeOriginal(format!("{:03}", time.timestamp_subsec_millis())));
    metadata.set_tag(ExifTag::OffsetTimeOriginal("+00:00".to_string()));
    metadata.write_to_vec(&mut bytes, little_exif::filetype::FileExtension::JPEG).map_err(|e| e.to_string())?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modes::Mode;

    fn truth(yaw_deg: f64, pitch_deg: f64) -> Truth {
        Truth {
            position_enu_m: Vector3::new(1.0, 2.0, 10.0),
            velocity_enu_m_s: Vector3::zeros(),
            enu_from_body: crate::vehicle::enu_from_ned()
                * UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
            yaw_deg,
            gimbal_pitch_deg: pitch_deg,
            gimbal_yaw_deg: 0.0,
            armed: true,
            landed: false,
            mode: Mode::Hold,
            battery_fraction: 1.0,
            mission_seq: 0,
            gnss_bias_enu_m: Vector3::zeros(),
        }
    }

    #[test]
    fn a_saved_jpeg_carries_its_exposure_time_in_exif_to_the_millisecond() {
        use little_exif::exif_tag::ExifTag;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("IMG_00000.jpg");
        // 2026-12-16 10:20:30.123456 UTC.
        save_image(&image::RgbImage::new(8, 8), &path, "jpg", 1_797_416_430_123_456).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert!(image::load_from_memory(&bytes).is_ok(), "the JPEG still decodes");
        let metadata =
            little_exif::metadata::Metadata::new_from_vec(&bytes, little_exif::filetype::FileExtension::JPEG).unwrap();
        let text = |tag: ExifTag| match metadata.get_tag(&tag).next() {
            Some(ExifTag::DateTimeOriginal(s) | ExifTag::SubSecTimeOriginal(s) | ExifTag::OffsetTimeOriginal(s)) => {
                s.trim_end_matches('\0').to_string()
            }
            other => panic!("{other:?}"),
        };
        assert_eq!(text(ExifTag::DateTimeOriginal(String::new())), "2026:12:16 10:20:30");
        assert_eq!(text(ExifTag::SubSecTimeOriginal(String::new())), "123");
        assert_eq!(text(ExifTag::OffsetTimeOriginal(String::new())), "+00:00");
        assert!(!dir.path().join("IMG_00000.jpg.tmp").exists());
    }

    #[test]
    fn the_camera_sits_at_the_mount_offset_and_looks_along_heading_and_gimbal_pitch() {
        let home = Geodetic { lat_deg: 47.0, lon_deg: 8.0, alt_amsl_m: 400.0 };
        let frame = Enu::new(home);
        let config = CameraConfig { mount_offset_frd_m: [0.5, 0.0, 0.1], ..CameraConfig::default() };
        // Heading east, camera 30° down.
        let pose = camera_pose(&truth(90.0, -30.0), &config, &frame, &frame);
        let centre = pose.translation.vector;
        assert!((centre - Vector3::new(1.5, 2.0, 9.9)).norm() < 1e-6, "{centre:?}");
        let forward = pose.rotation * Vector3::z();
        assert!((forward - Vector3::new(30f64.to_radians().cos(), 0.0, -0.5)).norm() < 1e-9);
        // Image down has a negative up component: the camera is upright.
        assert!((pose.rotation * Vector3::y()).z < 0.0);
    }

    #[test]
    fn the_reported_quaternion_is_level_north_for_a_level_camera_facing_north() {
        let home = Geodetic { lat_deg: 47.0, lon_deg: 8.0, alt_amsl_m: 400.0 };
        let frame = Enu::new(home);
        let pose = camera_pose(&truth(0.0, 0.0), &CameraConfig::default(), &frame, &frame);
        let q = ned_from_camera_frd(&pose);
        assert!(q.angle() < 1e-9, "{q:?}");
        let pose = camera_pose(&truth(90.0, 0.0), &CameraConfig::default(), &frame, &frame);
        let (_, _, yaw) = ned_from_camera_frd(&pose).euler_angles();
        assert!((yaw.to_degrees() - 90.0).abs() < 1e-9);
    }
}
