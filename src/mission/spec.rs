//! The mission spec: the TOML file in `missions/` that describes a structure,
//! the camera, what the capture must achieve, the vehicle and the safety
//! limits. Parsing is two steps (ripgrep's habit): [`SpecFile`] is the raw
//! serde shape, which rejects unknown keys and wrong types with the line and
//! column; [`MissionSpec::from_file`] then checks every value and resolves the
//! shape-specific keys into typed data, naming the key and what was expected.
//!
//! The schema with every key, unit and default is documented in
//! `missions/README.md`; keep the two in step.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::camera::CameraModel;
use crate::geo::Geodetic;
use crate::mission::MissionError;

/// Which flight stack flies the mission: it decides which items are emitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Autopilot {
    /// PX4 Autopilot (heading from NAV_WAYPOINT param 4, IMAGE_START_CAPTURE).
    Px4,
    /// ArduPilot ArduCopter (CONDITION_YAW for heading, DO_DIGICAM_CONTROL).
    Ardupilot,
}

/// What the vehicle does after the last capture of a sortie.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum EndAction {
    /// Fly back above the launch point on the planned (checked) path and land there.
    #[default]
    Land,
    /// Fly back above the launch point on the planned path, then NAV_RETURN_TO_LAUNCH.
    Rtl,
}

/// Raw file shape. Every table rejects unknown keys.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpecFile {
    /// Mission name (used in file names and reports).
    pub name: String,
    /// Flight stack.
    pub autopilot: Autopilot,
    /// The structure to inspect.
    pub structure: StructureTable,
    /// The camera.
    pub camera: CameraTable,
    /// Capture goals.
    pub capture: CaptureTable,
    /// Vehicle limits and energy model.
    pub vehicle: VehicleTable,
    /// Safety limits.
    pub safety: SafetyTable,
    /// Launch point; by default under the start of the first ring.
    #[serde(default)]
    pub launch: Option<LaunchTable>,
}

/// `[structure]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StructureTable {
    /// Base centre of the structure at ground level; the origin of the local ENU frame.
    pub origin: Geodetic,
    /// `cylinder`, `box` or `mesh`.
    pub shape: String,
    /// Cylinder radius, metres.
    pub radius_m: Option<f64>,
    /// Box extent along its heading, metres.
    pub length_m: Option<f64>,
    /// Box extent across its heading, metres.
    pub width_m: Option<f64>,
    /// Heading of the box's length axis, degrees clockwise from north.
    pub yaw_deg: Option<f64>,
    /// Height above ground, metres.
    pub height_m: f64,
    /// Margin for parts that stick out of the nominal shape (antennas,
    /// ladders, guy-wire anchors), metres; standoff is measured from the
    /// shape grown by this margin.
    #[serde(default)]
    pub clearance_m: f64,
    /// Mesh file (OBJ), relative to the spec file.
    pub mesh_file: Option<String>,
}

/// `[camera]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTable {
    /// Sensor width, millimetres.
    pub sensor_width_mm: f64,
    /// Sensor height, millimetres.
    pub sensor_height_mm: f64,
    /// Focal length, millimetres.
    pub focal_length_mm: f64,
    /// Image width, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
    /// Shortest time between two shots, seconds.
    pub min_trigger_interval_s: f64,
    /// Exposure time, seconds.
    pub exposure_s: f64,
}

/// `[capture]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureTable {
    /// Coarsest acceptable ground sample distance on the structure, cm/px.
    pub target_gsd_cm_px: Option<f64>,
    /// Distance from the structure's surface to fly at, metres (instead of, or
    /// as well as, a GSD goal).
    pub standoff_m: Option<f64>,
    /// Overlap of neighbouring images along a ring (fraction, 0..1).
    pub front_overlap: f64,
    /// Overlap of neighbouring rings (fraction, 0..1).
    pub side_overlap: f64,
    /// Views that every surface point must have.
    pub min_views: u32,
    /// Largest angle between a view ray and the surface normal that counts, degrees.
    pub max_incidence_deg: f64,
    /// Add downward-looking rings and a nadir cap so the top is covered.
    #[serde(default)]
    pub top_cap: bool,
    /// Gimbal pitches of the side rings, degrees (0 = level, negative = down).
    #[serde(default)]
    pub gimbal_pitches_deg: Option<Vec<f64>>,
    /// Largest change of viewing direction between neighbouring images, degrees.
    #[serde(default)]
    pub max_view_step_deg: Option<f64>,
    /// Largest motion blur during an exposure, pixels.
    #[serde(default)]
    pub max_motion_blur_px: Option<f64>,
    /// Captures a new sortie repeats from the end of the previous one.
    #[serde(default)]
    pub sortie_overlap_captures: Option<u32>,
}

/// `[vehicle]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleTable {
    /// Horizontal speed for transits, m/s.
    pub cruise_speed_m_s: f64,
    /// Climb rate, m/s.
    pub max_climb_m_s: f64,
    /// Descent rate, m/s (default: the climb rate).
    pub max_descent_m_s: Option<f64>,
    /// Horizontal acceleration, m/s² (default 3, PX4's MPC_ACC_HOR).
    pub max_accel_m_s2: Option<f64>,
    /// Battery energy, watt-hours.
    pub battery_wh: f64,
    /// Electrical power in hover, watts.
    pub hover_power_w: f64,
    /// Fraction of the battery kept in reserve at landing.
    pub reserve_fraction: f64,
}

/// `[safety]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyTable {
    /// Closest any part of the path may come to the structure, metres.
    pub min_standoff_m: f64,
    /// Highest altitude above the launch ground, metres.
    pub max_altitude_agl_m: f64,
    /// Lowest altitude for anything but takeoff and landing, metres (default 2).
    pub min_altitude_agl_m: Option<f64>,
    /// Horizontal geofence about the structure origin.
    pub geofence: GeofenceTable,
    /// `land` (default) or `rtl`.
    #[serde(default)]
    pub end_action: EndAction,
}

/// `safety.geofence`: a circle about the origin, or a polygon.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeofenceTable {
    /// Radius of an inclusion circle about the structure origin, metres.
    pub radius_m: Option<f64>,
    /// Inclusion polygon vertices, `[lat_deg, lon_deg]` pairs.
    pub polygon: Option<Vec<[f64; 2]>>,
}

/// `[launch]`: where the vehicle takes off and lands, relative to the origin.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchTable {
    /// Metres east of the structure origin.
    pub east_m: f64,
    /// Metres north of the structure origin.
    pub north_m: f64,
}

/// The horizontal shape of a structure.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "shape", rename_all = "lowercase")]
pub enum ShapeSpec {
    /// Vertical cylinder about the origin.
    Cylinder {
        /// Radius, metres.
        radius_m: f64,
    },
    /// Rectangular box centred on the origin.
    Box {
        /// Extent along the heading, metres.
        length_m: f64,
        /// Extent across the heading, metres.
        width_m: f64,
        /// Heading of the length axis, degrees clockwise from north.
        yaw_deg: f64,
    },
}

/// Geofence, validated.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Geofence {
    /// Inclusion circle about the structure origin.
    Circle {
        /// Radius, metres.
        radius_m: f64,
    },
    /// Inclusion polygon.
    Polygon {
        /// Vertices as `[lat_deg, lon_deg]`.
        vertices_deg: Vec<[f64; 2]>,
    },
}

impl Geofence {
    /// Polygon vertices in the local frame (east, north metres); `None` for a circle.
    pub fn polygon_en_m(&self, frame: &crate::geo::LocalFrame) -> Option<Vec<nalgebra::Vector2<f64>>> {
        let Geofence::Polygon { vertices_deg } = self else {
            return None;
        };
        let ground = frame.origin().alt_amsl_m;
        Some(
            vertices_deg
                .iter()
                .map(|&[lat_deg, lon_deg]| {
                    frame.enu_from_geodetic(&Geodetic { lat_deg, lon_deg, alt_amsl_m: ground }).xy()
                })
                .collect(),
        )
    }
}

/// A checked mission spec with every default filled in.
#[derive(Debug, Clone, Serialize)]
pub struct MissionSpec {
    /// The file it came from, for messages.
    #[serde(skip)]
    pub source: std::path::PathBuf,
    /// Mission name.
    pub name: String,
    /// Flight stack.
    pub autopilot: Autopilot,
    /// Structure base centre (ENU origin).
    pub origin: Geodetic,
    /// Horizontal shape.
    pub shape: ShapeSpec,
    /// Height, metres.
    pub height_m: f64,
    /// Margin around the nominal shape, metres.
    pub clearance_m: f64,
    /// Camera optics.
    pub camera: CameraModel,
    /// Shortest time between shots, seconds.
    pub min_trigger_interval_s: f64,
    /// Exposure, seconds.
    pub exposure_s: f64,
    /// GSD goal, metres per pixel.
    pub target_gsd_m_px: f64,
    /// Distance from the surface that the rings are planned at, metres.
    pub standoff_m: f64,
    /// Along-ring overlap.
    pub front_overlap: f64,
    /// Ring-to-ring overlap.
    pub side_overlap: f64,
    /// Views required per surface point.
    pub min_views: u32,
    /// Incidence limit, degrees.
    pub max_incidence_deg: f64,
    /// Top cap wanted.
    pub top_cap: bool,
    /// Side ring gimbal pitches, degrees.
    pub gimbal_pitches_deg: Vec<f64>,
    /// Largest view direction change between neighbouring images, degrees.
    pub max_view_step_deg: f64,
    /// Motion blur limit, pixels.
    pub max_motion_blur_px: f64,
    /// Captures repeated at the start of a follow-on sortie.
    pub sortie_overlap_captures: u32,
    /// Transit speed, m/s.
    pub cruise_speed_m_s: f64,
    /// Climb rate, m/s.
    pub max_climb_m_s: f64,
    /// Descent rate, m/s.
    pub max_descent_m_s: f64,
    /// Horizontal acceleration, m/s².
    pub max_accel_m_s2: f64,
    /// Battery energy, Wh.
    pub battery_wh: f64,
    /// Hover power, W.
    pub hover_power_w: f64,
    /// Reserve fraction at landing.
    pub reserve_fraction: f64,
    /// Closest approach to the structure, metres.
    pub min_standoff_m: f64,
    /// Altitude ceiling above the launch ground, metres.
    pub max_altitude_agl_m: f64,
    /// Altitude floor away from takeoff and landing, metres.
    pub min_altitude_agl_m: f64,
    /// Geofence.
    pub geofence: Geofence,
    /// End of each sortie.
    pub end_action: EndAction,
    /// Launch point (east, north) metres from the origin, if given.
    pub launch_en_m: Option<[f64; 2]>,
}

/// Fraction of the GSD-limited distance at which rings are planned, so that
/// the central part of every frame — not only its centre pixel — meets the
/// GSD goal on curved and tilted surfaces.
pub const GSD_DEPTH_MARGIN: f64 = 0.9;

impl MissionSpec {
    /// Reads and checks a spec file.
    pub fn load(path: &Path) -> Result<Self, MissionError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| MissionError::Read { path: path.to_path_buf(), source })?;
        Self::parse(path, &text)
    }

    /// Parses and checks spec text; `path` is only used in messages.
    pub fn parse(path: &Path, text: &str) -> Result<Self, MissionError> {
        let file: SpecFile = toml::from_str(text).map_err(|err| MissionError::Parse {
            path: path.to_path_buf(),
            message: describe_toml_error(text, &err),
        })?;
        Self::from_file(path, file)
    }

    /// Checks every value of a parsed file.
    pub fn from_file(path: &Path, file: SpecFile) -> Result<Self, MissionError> {
        let check = Checker { path };
        let s = &file.structure;
        check.that(!file.name.trim().is_empty(), "name", "a non-empty name", &file.name)?;
        check.that(
            s.origin.is_valid(),
            "structure.origin",
            "latitude in [-90, 90], longitude in [-180, 180], finite altitude",
            &format!("{:?}", s.origin),
        )?;
        check.positive("structure.height_m", s.height_m)?;
        check.non_negative("structure.clearance_m", s.clearance_m)?;
        let shape = match s.shape.as_str() {
            "cylinder" => {
                check.unused("structure.length_m", s.length_m.is_some(), "cylinder")?;
                check.unused("structure.width_m", s.width_m.is_some(), "cylinder")?;
                check.unused("structure.yaw_deg", s.yaw_deg.is_some(), "cylinder")?;
                check.unused("structure.mesh_file", s.mesh_file.is_some(), "cylinder")?;
                ShapeSpec::Cylinder { radius_m: check.required_positive("structure.radius_m", s.radius_m, "cylinder")? }
            }
            "box" => {
                check.unused("structure.radius_m", s.radius_m.is_some(), "box")?;
                check.unused("structure.mesh_file", s.mesh_file.is_some(), "box")?;
                let yaw_deg = s.yaw_deg.unwrap_or(0.0);
                check.finite("structure.yaw_deg", yaw_deg)?;
                ShapeSpec::Box {
                    length_m: check.required_positive("structure.length_m", s.length_m, "box")?,
                    width_m: check.required_positive("structure.width_m", s.width_m, "box")?,
                    yaw_deg,
                }
            }
            "mesh" => {
                return Err(check.error(
                    "structure.shape",
                    "\"cylinder\" or \"box\" (mesh structures are not supported by the planner yet; describe the mesh by its bounding cylinder or box)",
                    "\"mesh\"",
                ));
            }
            other => return Err(check.error("structure.shape", "one of \"cylinder\", \"box\"", &format!("{other:?}"))),
        };

        let c = &file.camera;
        check.positive("camera.sensor_width_mm", c.sensor_width_mm)?;
        check.positive("camera.sensor_height_mm", c.sensor_height_mm)?;
        check.positive("camera.focal_length_mm", c.focal_length_mm)?;
        check.that(
            c.image_width_px > 0,
            "camera.image_width_px",
            "a positive pixel count",
            &c.image_width_px.to_string(),
        )?;
        check.that(
            c.image_height_px > 0,
            "camera.image_height_px",
            "a positive pixel count",
            &c.image_height_px.to_string(),
        )?;
        check.non_negative("camera.min_trigger_interval_s", c.min_trigger_interval_s)?;
        check.positive("camera.exposure_s", c.exposure_s)?;
        let camera = CameraModel {
            sensor_width_mm: c.sensor_width_mm,
            sensor_height_mm: c.sensor_height_mm,
            focal_length_mm: c.focal_length_mm,
            image_width_px: c.image_width_px,
            image_height_px: c.image_height_px,
        };

        let q = &file.capture;
        let safety = &file.safety;
        check.positive("safety.min_standoff_m", safety.min_standoff_m)?;
        check.fraction("capture.front_overlap", q.front_overlap)?;
        check.fraction("capture.side_overlap", q.side_overlap)?;
        check.that(q.min_views >= 1, "capture.min_views", "at least 1", &q.min_views.to_string())?;
        check.that(
            q.max_incidence_deg.is_finite() && q.max_incidence_deg > 0.0 && q.max_incidence_deg < 90.0,
            "capture.max_incidence_deg",
            "an angle in (0, 90) degrees",
            &q.max_incidence_deg.to_string(),
        )?;
        let (target_gsd_m_px, standoff_m) = match (q.target_gsd_cm_px, q.standoff_m) {
            (None, None) => {
                return Err(check.error(
                    "capture.target_gsd_cm_px",
                    "a GSD goal (or capture.standoff_m)",
                    "neither key",
                ));
            }
            (Some(gsd_cm), standoff) => {
                check.positive("capture.target_gsd_cm_px", gsd_cm)?;
                let gsd_m = gsd_cm / 100.0;
                let max_standoff_m = camera.depth_for_gsd_m(gsd_m);
                if max_standoff_m < safety.min_standoff_m {
                    return Err(check.error(
                        "capture.target_gsd_cm_px",
                        &format!(
                            "a GSD reachable outside safety.min_standoff_m = {} m (this camera needs {:.2} m for {} cm/px; the finest GSD at the minimum standoff is {:.3} cm/px)",
                            safety.min_standoff_m,
                            max_standoff_m,
                            gsd_cm,
                            camera.gsd_m_per_px(safety.min_standoff_m / GSD_DEPTH_MARGIN) * 100.0
                        ),
                        &gsd_cm.to_string(),
                    ));
                }
                let standoff_m = match standoff {
                    Some(d) => {
                        check.positive("capture.standoff_m", d)?;
                        if d > max_standoff_m {
                            return Err(check.error(
                                "capture.standoff_m",
                                &format!("at most {max_standoff_m:.2} m, the distance that gives capture.target_gsd_cm_px = {gsd_cm}"),
                                &d.to_string(),
                            ));
                        }
                        d
                    }
                    None => (max_standoff_m * GSD_DEPTH_MARGIN).max(safety.min_standoff_m),
                };
                (gsd_m, standoff_m)
            }
            (None, Some(d)) => {
                check.positive("capture.standoff_m", d)?;
                // The GSD goal follows from the standoff, with the same margin.
                (camera.gsd_m_per_px(d / GSD_DEPTH_MARGIN), d)
            }
        };
        if standoff_m < safety.min_standoff_m {
            return Err(check.error(
                "capture.standoff_m",
                &format!("at least safety.min_standoff_m = {} m", safety.min_standoff_m),
                &standoff_m.to_string(),
            ));
        }
        let gimbal_pitches_deg = q.gimbal_pitches_deg.clone().unwrap_or_else(|| vec![0.0]);
        check.that(!gimbal_pitches_deg.is_empty(), "capture.gimbal_pitches_deg", "at least one pitch", "[]")?;
        for pitch in &gimbal_pitches_deg {
            check.that(
                pitch.is_finite() && (-60.0..=30.0).contains(pitch),
                "capture.gimbal_pitches_deg",
                "side-ring pitches in [-60, 30] degrees (steeper views are planned by top_cap)",
                &pitch.to_string(),
            )?;
        }
        let max_view_step_deg = q.max_view_step_deg.unwrap_or(10.0);
        check.that(
            max_view_step_deg.is_finite() && max_view_step_deg > 0.0 && max_view_step_deg <= 45.0,
            "capture.max_view_step_deg",
            "an angle in (0, 45] degrees",
            &max_view_step_deg.to_string(),
        )?;
        let max_motion_blur_px = q.max_motion_blur_px.unwrap_or(1.0);
        check.positive("capture.max_motion_blur_px", max_motion_blur_px)?;

        let v = &file.vehicle;
        check.positive("vehicle.cruise_speed_m_s", v.cruise_speed_m_s)?;
        check.positive("vehicle.max_climb_m_s", v.max_climb_m_s)?;
        let max_descent_m_s = v.max_descent_m_s.unwrap_or(v.max_climb_m_s);
        check.positive("vehicle.max_descent_m_s", max_descent_m_s)?;
        let max_accel_m_s2 = v.max_accel_m_s2.unwrap_or(3.0);
        check.positive("vehicle.max_accel_m_s2", max_accel_m_s2)?;
        check.positive("vehicle.battery_wh", v.battery_wh)?;
        check.positive("vehicle.hover_power_w", v.hover_power_w)?;
        check.fraction("vehicle.reserve_fraction", v.reserve_fraction)?;

        check.positive("safety.max_altitude_agl_m", safety.max_altitude_agl_m)?;
        let min_altitude_agl_m = safety.min_altitude_agl_m.unwrap_or(2.0);
        check.non_negative("safety.min_altitude_agl_m", min_altitude_agl_m)?;
        check.that(
            min_altitude_agl_m < safety.max_altitude_agl_m,
            "safety.min_altitude_agl_m",
            &format!("below safety.max_altitude_agl_m = {}", safety.max_altitude_agl_m),
            &min_altitude_agl_m.to_string(),
        )?;
        if s.height_m > safety.max_altitude_agl_m {
            return Err(check.error(
                "structure.height_m",
                &format!(
                    "a structure no taller than safety.max_altitude_agl_m = {} m, or the top cannot be reached",
                    safety.max_altitude_agl_m
                ),
                &s.height_m.to_string(),
            ));
        }
        let geofence = match (safety.geofence.radius_m, &safety.geofence.polygon) {
            (Some(radius_m), None) => {
                check.positive("safety.geofence.radius_m", radius_m)?;
                Geofence::Circle { radius_m }
            }
            (None, Some(vertices)) => {
                check.that(
                    vertices.len() >= 3,
                    "safety.geofence.polygon",
                    "at least 3 [lat_deg, lon_deg] vertices",
                    &vertices.len().to_string(),
                )?;
                for [lat, lon] in vertices {
                    check.that(
                        lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0,
                        "safety.geofence.polygon",
                        "[lat_deg, lon_deg] pairs in range",
                        &format!("[{lat}, {lon}]"),
                    )?;
                }
                Geofence::Polygon { vertices_deg: vertices.clone() }
            }
            _ => return Err(check.error("safety.geofence", "exactly one of radius_m or polygon", "both or neither")),
        };
        let launch_en_m = match file.launch {
            Some(l) => {
                check.finite("launch.east_m", l.east_m)?;
                check.finite("launch.north_m", l.north_m)?;
                Some([l.east_m, l.north_m])
            }
            None => None,
        };

        Ok(MissionSpec {
            source: path.to_path_buf(),
            name: file.name,
            autopilot: file.autopilot,
            origin: s.origin,
            shape,
            height_m: s.height_m,
            clearance_m: s.clearance_m,
            camera,
            min_trigger_interval_s: c.min_trigger_interval_s,
            exposure_s: c.exposure_s,
            target_gsd_m_px,
            standoff_m,
            front_overlap: q.front_overlap,
            side_overlap: q.side_overlap,
            min_views: q.min_views,
            max_incidence_deg: q.max_incidence_deg,
            top_cap: q.top_cap,
            gimbal_pitches_deg,
            max_view_step_deg,
            max_motion_blur_px,
            sortie_overlap_captures: q.sortie_overlap_captures.unwrap_or(2),
            cruise_speed_m_s: v.cruise_speed_m_s,
            max_climb_m_s: v.max_climb_m_s,
            max_descent_m_s,
            max_accel_m_s2,
            battery_wh: v.battery_wh,
            hover_power_w: v.hover_power_w,
            reserve_fraction: v.reserve_fraction,
            min_standoff_m: safety.min_standoff_m,
            max_altitude_agl_m: safety.max_altitude_agl_m,
            min_altitude_agl_m,
            geofence,
            end_action: safety.end_action,
            launch_en_m,
        })
    }
}

/// One line for a TOML error: `line L, column C: key `table.key`: message`.
/// The TOML parser's own text spans several lines and names the key only in
/// its source excerpt, so the key is recovered from the error's span: the
/// nearest `key =` on that line and the `[table]` header above it.
fn describe_toml_error(text: &str, err: &toml::de::Error) -> String {
    let message = err.message().trim().replace('\n', " ");
    let Some(span) = err.span() else {
        return message;
    };
    let start = span.start.min(text.len());
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_number = text[..start].matches('\n').count() + 1;
    let column = text[line_start..start].chars().count() + 1;
    let line = &text[line_start..text[line_start..].find('\n').map_or(text.len(), |i| line_start + i)];
    let header = |l: &str| {
        let l = l.trim();
        (l.starts_with('[') && !l.starts_with("[[")).then(|| {
            let inside = l.trim_start_matches('[');
            inside[..inside.find(']').unwrap_or(inside.len())].trim().to_string()
        })
    };
    let on_header = header(line).is_some();
    let table = header(line).or_else(|| text[..line_start].lines().rev().find_map(header));
    if on_header {
        // A missing key is reported at its table's header.
        if let Some(field) = message.strip_prefix("missing field `").and_then(|m| m.split('`').next()) {
            let table = table.unwrap_or_default();
            return format!("line {line_number}, column {column}: key `{table}.{field}`: {message}");
        }
    }
    // The key whose value the span points into: text before the last `=`
    // that precedes the span on this line, after any `{` or `,`.
    let before = &text[line_start..start];
    let key = before.rfind('=').map(|eq| {
        let head = &before[..eq];
        let from = head.rfind(['{', ',']).map_or(0, |i| i + 1);
        head[from..].trim().to_string()
    });
    let outer_key = key.as_ref().and_then(|_| {
        // An inline table: `origin = { lat_deg = … }` names `origin.lat_deg`.
        let head = before.find('{').map(|brace| before[..brace].trim_end().trim_end_matches('=').trim().to_string());
        head.filter(|h| !h.is_empty())
    });
    let dotted: Vec<String> = [table, outer_key, key].into_iter().flatten().filter(|k| !k.is_empty()).collect();
    if dotted.is_empty() {
        format!("line {line_number}, column {column}: {message}")
    } else {
        format!("line {line_number}, column {column}: key `{}`: {message}", dotted.join("."))
    }
}

/// Value checks that name the file and key at fault.
struct Checker<'a> {
    path: &'a Path,
}

impl Checker<'_> {
    fn error(&self, key: &str, expected: &str, found: &str) -> MissionError {
        MissionError::Invalid {
            path: self.path.to_path_buf(),
            key: key.to_string(),
            expected: expected.to_string(),
            found: found.to_string(),
        }
    }

    fn that(&self, ok: bool, key: &str, expected: &str, found: &str) -> Result<(), MissionError> {
        if ok { Ok(()) } else { Err(self.error(key, expected, found)) }
    }

    fn finite(&self, key: &str, value: f64) -> Result<(), MissionError> {
        self.that(value.is_finite(), key, "a finite number", &value.to_string())
    }

    fn positive(&self, key: &str, value: f64) -> Result<(), MissionError> {
        self.that(value.is_finite() && value > 0.0, key, "a positive number", &value.to_string())
    }

    fn non_negative(&self, key: &str, value: f64) -> Result<(), MissionError> {
        self.that(value.is_finite() && value >= 0.0, key, "zero or a positive number", &value.to_string())
    }

    fn fraction(&self, key: &str, value: f64) -> Result<(), MissionError> {
        self.that(value.is_finite() && (0.0..1.0).contains(&value), key, "a fraction in [0, 1)", &value.to_string())
    }

    fn required_positive(&self, key: &str, value: Option<f64>, shape: &str) -> Result<f64, MissionError> {
        let value = value.ok_or_else(|| {
            self.error(key, &format!("a positive number (required for shape = \"{shape}\")"), "nothing")
        })?;
        self.positive(key, value)?;
        Ok(value)
    }

    fn unused(&self, key: &str, present: bool, shape: &str) -> Result<(), MissionError> {
        self.that(!present, key, &format!("no such key for shape = \"{shape}\""), "a value")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOWER: &str = include_str!("../../missions/tower.toml");

    fn parse(text: &str) -> Result<MissionSpec, MissionError> {
        MissionSpec::parse(Path::new("missions/test.toml"), text)
    }

    /// The error message for `text`, which must fail.
    fn error(text: &str) -> String {
        match parse(text) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => e.to_string(),
        }
    }

    fn assert_names(message: &str, needles: &[&str]) {
        assert!(message.contains("missions/test.toml"), "no file in: {message}");
        for needle in needles {
            assert!(message.contains(needle), "`{needle}` not in: {message}");
        }
    }

    #[test]
    fn the_issue_example_is_accepted_as_written() {
        let spec = parse(TOWER).unwrap();
        assert_eq!(spec.name, "lattice-tower-north");
        assert_eq!(spec.autopilot, Autopilot::Px4);
        assert_eq!(spec.shape, ShapeSpec::Cylinder { radius_m: 4.0 });
        assert!((spec.target_gsd_m_px - 0.005).abs() < 1e-12);
        // 90 % of the 18.24 m at which the camera resolves 0.5 cm/px.
        assert!((spec.standoff_m - 16.42).abs() < 0.01, "{}", spec.standoff_m);
        assert_eq!(spec.gimbal_pitches_deg, vec![0.0]);
        assert_eq!(spec.geofence, Geofence::Circle { radius_m: 100.0 });
    }

    #[test]
    fn a_missing_key_is_named() {
        let message = error(&TOWER.replace("focal_length_mm = 8.8\n", ""));
        assert_names(&message, &["key `camera.focal_length_mm`", "missing"]);
        assert!(!message.contains('\n'), "one line: {message}");
        let message = error(&TOWER.replace("radius_m = 4.0\n", ""));
        assert_names(&message, &["structure.radius_m", "cylinder"]);
    }

    #[test]
    fn an_unknown_key_is_named() {
        let message = error(&TOWER.replace("top_cap = true", "top_cap = true\ntop_capp = true"));
        assert_names(&message, &["top_capp", "unknown field"]);
    }

    #[test]
    fn a_wrong_type_is_named_with_its_line() {
        let message = error(&TOWER.replace("height_m = 30.0", "height_m = \"tall\""));
        assert_names(&message, &["key `structure.height_m`", "line 10", "invalid type"]);
        assert!(!message.contains('\n'), "one line: {message}");
        let message = error(&TOWER.replace("lat_deg = 47.397742", "lat_deg = \"north\""));
        assert_names(&message, &["key `structure.origin.lat_deg`", "line 7"]);
    }

    #[test]
    fn negative_and_impossible_values_are_refused_with_what_was_expected() {
        let cases = [
            ("focal_length_mm = 8.8", "focal_length_mm = -8.8", "camera.focal_length_mm", "positive"),
            ("front_overlap = 0.8", "front_overlap = 1.0", "capture.front_overlap", "[0, 1)"),
            ("side_overlap = 0.7", "side_overlap = -0.1", "capture.side_overlap", "[0, 1)"),
            ("min_views = 3", "min_views = 0", "capture.min_views", "at least 1"),
            ("max_incidence_deg = 60", "max_incidence_deg = 95", "capture.max_incidence_deg", "(0, 90)"),
            ("reserve_fraction = 0.25", "reserve_fraction = 1.5", "vehicle.reserve_fraction", "fraction"),
            ("height_m = 30.0", "height_m = 75.0", "structure.height_m", "max_altitude_agl_m"),
            ("lat_deg = 47.397742", "lat_deg = 147.397742", "structure.origin", "latitude"),
            ("shape = \"cylinder\"", "shape = \"sphere\"", "structure.shape", "cylinder"),
            (
                "geofence = { radius_m = 100.0 }",
                "geofence = { radius_m = 0.0 }",
                "safety.geofence.radius_m",
                "positive",
            ),
        ];
        for (from, to, key, expected) in cases {
            assert!(TOWER.contains(from), "{from}");
            let message = error(&TOWER.replace(from, to));
            assert_names(&message, &[key, expected]);
        }
    }

    #[test]
    fn a_gsd_finer_than_the_minimum_standoff_allows_is_refused() {
        let message = error(&TOWER.replace("target_gsd_cm_px = 0.5", "target_gsd_cm_px = 0.1"));
        assert_names(&message, &["capture.target_gsd_cm_px", "safety.min_standoff_m"]);
    }

    #[test]
    fn a_standoff_beyond_the_gsd_distance_is_refused() {
        let message = error(&TOWER.replace("top_cap = true", "top_cap = true\nstandoff_m = 25.0"));
        assert_names(&message, &["capture.standoff_m", "at most"]);
    }

    #[test]
    fn box_keys_on_a_cylinder_are_refused() {
        let message = error(&TOWER.replace("radius_m = 4.0", "radius_m = 4.0\nlength_m = 3.0"));
        assert_names(&message, &["structure.length_m", "cylinder"]);
    }

    #[test]
    fn mesh_structures_are_refused_with_a_plain_reason() {
        let message = error(&TOWER.replace("shape = \"cylinder\"", "shape = \"mesh\""));
        assert_names(&message, &["structure.shape", "not supported"]);
    }

    /// A tiny deterministic generator (xorshift64*), so the fuzz cases are
    /// the same on every run.
    struct Xorshift(u64);

    impl Xorshift {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
    }

    #[test]
    fn mutated_specs_never_panic_the_parser_or_the_planner() {
        let replacements = ["0", "-1", "1e308", "nan", "inf", "-inf", "0.0000001", "\"x\"", "true", "[]", "1000000"];
        let mut rng = Xorshift(0x5eed_1234_abcd_ef01);
        let numbers: Vec<(usize, usize)> = {
            let bytes = TOWER.as_bytes();
            let mut spans = Vec::new();
            let mut i = 0;
            while i < bytes.len() {
                if bytes[i] == b'#' {
                    while i < bytes.len() && bytes[i] != b'\n' {
                        i += 1;
                    }
                } else if bytes[i] == b'=' {
                    let start = i + 1;
                    while i < bytes.len()
                        && bytes[i] != b'\n'
                        && bytes[i] != b'#'
                        && bytes[i] != b','
                        && bytes[i] != b'}'
                    {
                        i += 1;
                    }
                    spans.push((start, i));
                    continue;
                }
                i += 1;
            }
            spans
        };
        for _ in 0..300 {
            let mut text = TOWER.to_string();
            let (start, end) = numbers[(rng.next() % numbers.len() as u64) as usize];
            let value = replacements[(rng.next() % replacements.len() as u64) as usize];
            text.replace_range(start..end, &format!(" {value} "));
            if let Ok(spec) = parse(&text) {
                // Plans may be infeasible; they must not panic.
                let _ = crate::mission::plan(&spec);
            }
        }
    }
}
