//! The simulated world: scenes with a reference and a damaged variant, a
//! ray-casting camera renderer, and the ground truth of what changed.
//!
//! # Layout
//!
//! * [`spec`] — the scene file format (`sim/scenes/*.toml`, documented in
//!   `sim/scenes/README.md`) and its validation.
//! * [`mesh`] — indexed triangle meshes and the tessellation of every
//!   primitive; [`mesh_io`] reads OBJ/STL/PLY and writes binary PLY.
//! * [`bvh`] — the binned-SAH bounding-volume hierarchy the ray casts run on.
//! * [`texture`] — base colours, procedural noise and checker textures, image textures.
//! * [`scene`] — [`Scene`]: a variant's parts placed in the world, ray casts, bounds.
//! * [`render`] — the pinhole camera renderer: textured Lambertian shading
//!   with a sun and sky light, a textured ground plane, a sky gradient,
//!   supersampling, depth images.
//! * [`truth`] — export of both variants' meshes and the changed parts, the
//!   change list, and labelling of arbitrary points as changed or unchanged.
//!
//! # Frames and units
//!
//! The world frame is local East-North-Up in metres about the scene's
//! geodetic origin ([`GeoOrigin`]), with the ground plane at z = 0. Cameras
//! use OpenCV axes (x right, y down, z forward) and poses are given as
//! `world_from_camera`; pixel (i, j) covers [i, i + 1) × [j, j + 1), so its
//! centre is at (i + ½, j + ½) and a centred principal point is (W/2, H/2),
//! as in `twinspect`'s camera model and nerfstudio's `transforms.json`.
//!
//! This module does not know about the vehicle, MAVLink or image files on
//! disk beyond the ground-truth export: the camera component calls
//! [`Scene::render`] and writes the frame itself.

pub mod bvh;
pub mod mesh;
pub mod mesh_io;
pub mod render;
pub mod scene;
pub mod spec;
pub mod synthetic;
pub mod texture;
pub mod truth;

#[cfg(test)]
mod tests;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use render::{DepthImage, RenderOptions, orbit_pose, world_from_camera_looking_at};
pub use scene::{Hit, PartInfo, Scene};
pub use spec::{ChangeKind, Presence, SceneSpec};
pub use truth::{ChangeTruth, TruthChange, export_truth};

/// Everything that can go wrong in the world module; each message names the file and key or field at fault.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A file could not be read.
    #[error("{}: cannot read: {source}", file.display())]
    Read {
        /// The file.
        file: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error("{}: cannot write: {source}", file.display())]
    Write {
        /// The file.
        file: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The scene file is not valid TOML for the format (unknown key, wrong type, missing key).
    #[error("{}: {message}", file.display())]
    Parse {
        /// The scene file.
        file: PathBuf,
        /// The TOML parser's message, which names the key and line.
        message: String,
    },
    /// A value in the scene file is out of range or inconsistent.
    #[error("{}: {key}: {reason}", file.display())]
    Invalid {
        /// The scene file.
        file: PathBuf,
        /// The key at fault, with its part or change (`part "leg-ne".shape.width_m`).
        key: String,
        /// What was expected.
        reason: String,
    },
    /// A mesh file is malformed.
    #[error("{}: mesh: {reason}", file.display())]
    Mesh {
        /// The mesh file.
        file: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A texture image could not be decoded.
    #[error("{}: texture image: {source}", file.display())]
    Texture {
        /// The image file.
        file: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// `Scene::builtin` got a name it does not know.
    #[error("unknown built-in scene `{name}` (expected one of: {})", BUILTIN_SCENES.join(", "))]
    UnknownScene {
        /// The name asked for.
        name: String,
    },
    /// Impossible camera intrinsics (zero size, non-positive or non-finite focal length).
    #[error("camera: {field}: {reason}")]
    Camera {
        /// The field of `CameraIntrinsics` at fault.
        field: &'static str,
        /// What was expected.
        reason: &'static str,
    },
    /// The truth summary could not be encoded.
    #[error("{}: cannot encode JSON: {source}", file.display())]
    Json {
        /// The file being written.
        file: PathBuf,
        /// Why.
        source: serde_json::Error,
    },
}

/// The scenes shipped in `sim/scenes/`.
pub const BUILTIN_SCENES: [&str; 3] = ["tower", "dog", "chair"];

/// Which state of a scene to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// As designed: the digital twin's reference.
    Reference,
    /// After the damage.
    Damaged,
}

impl Variant {
    /// `"reference"` or `"damaged"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Reference => "reference",
            Variant::Damaged => "damaged",
        }
    }
}

impl std::str::FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Variant, String> {
        match s {
            "reference" => Ok(Variant::Reference),
            "damaged" => Ok(Variant::Damaged),
            other => Err(format!("unknown variant `{other}` (expected reference or damaged)")),
        }
    }
}

/// Geodetic origin of a scene's local ENU frame (WGS84; altitude above mean sea level).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoOrigin {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Altitude of the ground at the origin, metres above mean sea level.
    pub alt_amsl_m: f64,
}

/// A pinhole camera without distortion (OpenCV axes; pixel centres at +½).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Focal length along x, pixels.
    pub fx_px: f64,
    /// Focal length along y, pixels.
    pub fy_px: f64,
    /// Principal point column, pixels.
    pub cx_px: f64,
    /// Principal point row, pixels.
    pub cy_px: f64,
}

/// The default simulated camera's sensor width: 6.4 mm for 640 px (10 µm pixels).
pub const SIM_SENSOR_WIDTH_MM: f64 = 6.4;
/// The default simulated camera's sensor height: 4.8 mm for 480 px.
pub const SIM_SENSOR_HEIGHT_MM: f64 = 4.8;
/// The default simulated camera's focal length: 4.8 mm, so fx = fy = 480 px at 640 × 480
/// (67.4° × 53.1° field of view). `missions/sim-*.toml` use the same camera.
pub const SIM_FOCAL_LENGTH_MM: f64 = 4.8;

impl CameraIntrinsics {
    /// A centred pinhole from sensor size and focal length (fx = f / sensor width × width).
    pub fn from_sensor(
        width_px: u32,
        height_px: u32,
        sensor_width_mm: f64,
        sensor_height_mm: f64,
        focal_length_mm: f64,
    ) -> CameraIntrinsics {
        CameraIntrinsics {
            width_px,
            height_px,
            fx_px: focal_length_mm / sensor_width_mm * f64::from(width_px),
            fy_px: focal_length_mm / sensor_height_mm * f64::from(height_px),
            cx_px: f64::from(width_px) / 2.0,
            cy_px: f64::from(height_px) / 2.0,
        }
    }

    /// The default simulated camera at 640 × 480 px (fx = fy = 480 px).
    pub fn sim_default() -> CameraIntrinsics {
        CameraIntrinsics::sim_at(640, 480)
    }

    /// The default simulated camera's sensor and lens read out at another size
    /// (e.g. 320 × 240 px binned: fx = fy = 240 px, the same field of view).
    pub fn sim_at(width_px: u32, height_px: u32) -> CameraIntrinsics {
        CameraIntrinsics::from_sensor(
            width_px,
            height_px,
            SIM_SENSOR_WIDTH_MM,
            SIM_SENSOR_HEIGHT_MM,
            SIM_FOCAL_LENGTH_MM,
        )
    }

    /// Check that the camera can be rendered (the camera component calls this when it reads its
    /// configuration; [`Scene::render`] itself draws sky through any ray that is not finite).
    pub fn validate(&self) -> Result<(), WorldError> {
        if self.width_px == 0 || self.height_px == 0 {
            return Err(WorldError::Camera { field: "width_px/height_px", reason: "must be at least one pixel" });
        }
        if !(self.fx_px.is_finite() && self.fx_px > 0.0 && self.fy_px.is_finite() && self.fy_px > 0.0) {
            return Err(WorldError::Camera { field: "fx_px/fy_px", reason: "must be positive and finite" });
        }
        if !(self.cx_px.is_finite() && self.cy_px.is_finite()) {
            return Err(WorldError::Camera { field: "cx_px/cy_px", reason: "must be finite" });
        }
        Ok(())
    }
}
