//! The orbit planner: rings of capture poses around the structure, a top cap,
//! and the flight path that links them.
//!
//! How the geometry is chosen (units: metres, degrees):
//! * **Distance.** Rings fly at `capture.standoff_m` from the surface (by
//!   default 90 % of the distance at which one pixel covers the GSD goal, so
//!   that more than the centre pixel meets it), pushed out where needed so
//!   that even the chords between neighbouring waypoints keep
//!   `safety.min_standoff_m` from the structure grown by its clearance.
//!   Around boxes the path is the rounded offset (constant distance at the
//!   corners), see [`crate::mission::structure`].
//! * **Ring spacing** follows the vertical footprint of the (possibly
//!   tilted) camera on the wall, limited to the rows that still meet the GSD
//!   and incidence goals, times `1 − side_overlap`.
//! * **Images per ring** follow the horizontal footprint times
//!   `1 − front_overlap` on flat walls; around curves the viewing direction
//!   also turns by at most `capture.max_view_step_deg` between images, so
//!   neighbouring views keep parallax for reconstruction.
//! * **Speed** per ring is the least of the cruise speed, the motion-blur
//!   limit `gsd × blur_px / exposure` at the nearest surface, and the spacing
//!   over the camera's minimum trigger interval.
//! * **Heading** at every capture is set explicitly toward the nearest
//!   surface: PX4 ignores a region-of-interest heading inside its acceptance
//!   radius, and triggers by distance only count horizontal travel, so each
//!   capture is a waypoint with its own yaw and a single-shot command.
//! * **Top cap** (`capture.top_cap`): a ring looking down at 45° onto the
//!   roof edge, and a nadir lawn-mower over the roof whose lines are long
//!   enough that every roof point gets `capture.min_views` images.
//! * Rings go bottom-up, alternating direction so each ring starts where the
//!   last one ended; the move between them is straight when it keeps the
//!   standoff and goes up and over the structure when it does not.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::Serialize;

use crate::camera::CameraModel;
use crate::geo::{LocalFrame, world_from_camera_rotation};
use crate::mission::MissionError;
use crate::mission::energy::{Sortie, split_into_sorties};
use crate::mission::path::{SafetyEnvelope, SafetyMargins, yaw_toward};
use crate::mission::spec::{Autopilot, MissionSpec};
use crate::mission::structure::{Footprint, LoopPosition, Piece, Solid};

/// Elevation of the top-cap ring above the roof edge, degrees.
const CAP_ELEVATION_DEG: f64 = 45.0;

/// More captures than any inspection flies: a spec that asks for more is a
/// mistake (an overlap of 0.9999, a view step of a thousandth of a degree),
/// refused before anything is allocated.
pub const MAX_CAPTURES: usize = 20_000;

/// What a ring is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RingKind {
    /// Around the walls.
    Side,
    /// Around the roof edge, looking down.
    Cap,
    /// Lines over the roof, looking straight down.
    Nadir,
}

/// A group of captures flown at one altitude and gimbal pitch.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Ring {
    /// Position in the plan, from 0.
    pub id: usize,
    /// Side, cap or nadir.
    pub kind: RingKind,
    /// Camera altitude above the structure's ground, metres.
    pub altitude_m: f64,
    /// Horizontal distance from the structure's surface (0 for nadir lines), metres.
    pub offset_m: f64,
    /// Gimbal pitch, degrees (negative down).
    pub gimbal_pitch_deg: f64,
    /// Horizontal speed between its captures, m/s.
    pub speed_m_s: f64,
    /// Mean distance between neighbouring captures, metres.
    pub spacing_m: f64,
    /// Index of its first capture.
    pub first_capture: usize,
    /// Number of captures.
    pub capture_count: usize,
}

/// One planned image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Capture {
    /// Index in the plan, from 0.
    pub index: usize,
    /// The ring it belongs to.
    pub ring_id: usize,
    /// Camera position, local ENU metres.
    pub position_enu_m: [f64; 3],
    /// Vehicle (and camera) heading, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Gimbal pitch, degrees (negative down).
    pub gimbal_pitch_deg: f64,
}

impl Capture {
    /// Camera pose: maps camera (OpenCV axes) coordinates to local ENU.
    pub fn world_from_camera(&self) -> Isometry3<f64> {
        let rotation =
            UnitQuaternion::from_rotation_matrix(&world_from_camera_rotation(self.yaw_deg, self.gimbal_pitch_deg));
        let [e, n, u] = self.position_enu_m;
        Isometry3::from_parts(Translation3::new(e, n, u), rotation)
    }
}

/// A complete plan.
#[derive(Debug, Clone, Serialize)]
pub struct MissionPlan {
    /// The spec it was planned from.
    #[serde(skip)]
    pub spec: MissionSpec,
    /// The nominal structure.
    #[serde(skip)]
    pub solid: Solid,
    /// What produced it: "twinspect" or "qgc-structure-scan".
    pub planner: String,
    /// Launch and landing point, local ENU metres (on the ground).
    pub home_enu_m: [f64; 3],
    /// Rings in flight order.
    pub rings: Vec<Ring>,
    /// Captures in flight order.
    pub captures: Vec<Capture>,
    /// Sorties (one per battery).
    pub sorties: Vec<Sortie>,
    /// Worst-case safety margins over all sorties.
    pub safety: SafetyMargins,
}

impl MissionPlan {
    /// Total path length of all sorties, metres.
    pub fn path_length_m(&self) -> f64 {
        self.sorties.iter().map(|s| s.path_length_m).sum()
    }

    /// Total flight time of all sorties, seconds.
    pub fn flight_time_s(&self) -> f64 {
        self.sorties.iter().map(|s| s.flight_time_s).sum()
    }

    /// Total energy of all sorties, watt-hours.
    pub fn energy_wh(&self) -> f64 {
        self.sorties.iter().map(|s| s.energy_wh).sum()
    }

    /// The local frame about the structure origin.
    pub fn frame(&self) -> LocalFrame {
        LocalFrame::new(self.spec.origin)
    }
}

/// Plans a mission from a checked spec.
pub fn plan(spec: &MissionSpec) -> Result<MissionPlan, MissionError> {
    let infeasible = |reason: String| MissionError::Infeasible { path: spec.source.clone(), reason };
    if spec.autopilot == Autopilot::Px4 && spec.max_altitude_agl_m < super::items::PX4_MIN_TAKEOFF_M {
        // The mission's takeoff climbs at least this high (PX4 refuses lower ones).
        return Err(infeasible(format!(
            "PX4 takes off to at least {} m above home, but safety.max_altitude_agl_m = {} m",
            super::items::PX4_MIN_TAKEOFF_M,
            spec.max_altitude_agl_m
        )));
    }
    let frame = LocalFrame::new(spec.origin);
    let solid = Solid::of(spec);
    let envelope = SafetyEnvelope::new(spec, &solid, &frame);
    let camera = spec.camera;
    let depth_max_m = camera.depth_for_gsd_m(spec.target_gsd_m_px);
    let step_rad = spec.max_view_step_deg.to_radians();
    let r0 = solid.footprint.radius_m;
    // Chords between waypoints on a curve cut inside it: fly far enough out
    // that the chord's closest point still keeps the standoff.
    let safe_offset_m = (spec.min_standoff_m + spec.clearance_m + r0) / (step_rad / 2.0).cos() - r0 + 0.01;
    let pieces = solid.footprint.pieces();

    let start_direction = match spec.launch_en_m {
        Some([e, n]) if e.hypot(n) > 1e-6 => Vector2::new(e, n).normalize(),
        _ => Vector2::new(0.0, -1.0),
    };
    let start_position = solid.footprint.position_facing(&pieces, &start_direction);

    let mut rings: Vec<Ring> = Vec::new();
    let mut captures: Vec<Capture> = Vec::new();
    let mut loop_position = start_position;
    let mut direction = 1.0;

    // Side rings, bottom-up, every pitch.
    let mut side = Vec::new();
    for &pitch_deg in &spec.gimbal_pitches_deg {
        let pitch = pitch_deg.to_radians();
        let offset_m = (spec.standoff_m * pitch.cos()).max(safe_offset_m);
        if offset_m / pitch.cos() > depth_max_m {
            return Err(infeasible(format!(
                "at gimbal pitch {pitch_deg}° the safe distance {offset_m:.2} m gives a GSD coarser than capture.target_gsd_cm_px = {} (raise the GSD goal, lower safety.min_standoff_m or structure.clearance_m)",
                spec.target_gsd_m_px * 100.0
            )));
        }
        let band = vertical_band(&camera, offset_m, pitch, depth_max_m, spec.max_incidence_deg.to_radians());
        let ring_step_m = band.height_m() * (1.0 - spec.side_overlap);
        let rings_needed = spec.height_m / ring_step_m;
        if !(rings_needed.is_finite() && rings_needed < MAX_CAPTURES as f64 / 3.0) {
            return Err(infeasible(format!(
                "at gimbal pitch {pitch_deg}° only {:.3} m of wall per image meets capture.target_gsd_cm_px and capture.max_incidence_deg; the walls would need {rings_needed:.0} rings",
                band.height_m()
            )));
        }
        let count = (rings_needed.ceil() as usize + 1).max(2);
        for k in 0..count {
            let aim_m = spec.height_m * k as f64 / (count - 1) as f64;
            let altitude_m = (aim_m - band.center_m()).clamp(spec.min_altitude_agl_m, spec.max_altitude_agl_m);
            side.push((altitude_m, pitch_deg, offset_m, band.min_depth_m, ring_step_m));
        }
    }
    side.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    side.dedup_by(|b, a| a.1 == b.1 && (b.0 - a.0).abs() < 0.25 * a.4);
    let flat_width_factor = 2.0 * (camera.horizontal_fov_deg() / 2.0).min(spec.max_incidence_deg).to_radians().tan();
    for (altitude_m, pitch_deg, offset_m, min_depth_m, _) in side {
        let slant_m = offset_m / pitch_deg.to_radians().cos();
        let along_step_m = slant_m * flat_width_factor * (1.0 - spec.front_overlap);
        let ring = loop_ring(
            &solid.footprint,
            &pieces,
            LoopRing { kind: RingKind::Side, altitude_m, offset_m, pitch_deg, along_step_m, step_rad, min_depth_m },
            (loop_position, direction),
            spec,
            rings.len(),
            &mut captures,
        )
        .map_err(infeasible)?;
        loop_position = ring.1;
        direction = -direction;
        rings.push(ring.0);
    }

    if spec.top_cap {
        let elevation = CAP_ELEVATION_DEG.to_radians();
        let mut slant_m = spec.standoff_m.max(safe_offset_m / elevation.cos());
        if spec.height_m + slant_m * elevation.sin() > spec.max_altitude_agl_m - 0.5 {
            slant_m = (spec.max_altitude_agl_m - 0.5 - spec.height_m) / elevation.sin();
        }
        let offset_m = slant_m * elevation.cos();
        if offset_m < safe_offset_m * 0.5 || slant_m < spec.min_standoff_m + spec.clearance_m {
            return Err(infeasible(format!(
                "the top cap needs altitude {:.1} m to look down at {CAP_ELEVATION_DEG}° from {:.1} m, but safety.max_altitude_agl_m = {} m",
                spec.height_m + spec.standoff_m * elevation.sin(),
                spec.standoff_m,
                spec.max_altitude_agl_m
            )));
        }
        let along_step_m = slant_m * flat_width_factor * (1.0 - spec.front_overlap);
        let ring = loop_ring(
            &solid.footprint,
            &pieces,
            LoopRing {
                kind: RingKind::Cap,
                altitude_m: spec.height_m + slant_m * elevation.sin(),
                offset_m,
                pitch_deg: -CAP_ELEVATION_DEG,
                along_step_m,
                step_rad,
                min_depth_m: slant_m * 0.8,
            },
            (loop_position, direction),
            spec,
            rings.len(),
            &mut captures,
        )
        .map_err(infeasible)?;
        rings.push(ring.0);

        let depth_m = spec.standoff_m.min(spec.max_altitude_agl_m - 0.5 - spec.height_m);
        if depth_m < spec.min_standoff_m + spec.clearance_m {
            return Err(infeasible(format!(
                "nadir views of the roof need {:.1} m above it but safety.max_altitude_agl_m = {} m leaves {:.1} m",
                spec.min_standoff_m + spec.clearance_m,
                spec.max_altitude_agl_m,
                depth_m
            )));
        }
        let last = captures.last().map(|c| Vector3::from(c.position_enu_m)).unwrap_or_else(Vector3::zeros);
        let nadir = nadir_grid(spec, &solid, depth_m, rings.len(), captures.len(), &last).map_err(infeasible)?;
        captures.extend(nadir.1);
        rings.push(nadir.0);
    }

    if captures.is_empty() {
        return Err(infeasible("the plan has no captures".to_string()));
    }
    // Say plainly when the fence cannot hold the orbit (the leg check below
    // would catch it too, but less directly).
    if let Some(outside) =
        captures.iter().find(|c| !envelope.inside_fence(&Vector2::new(c.position_enu_m[0], c.position_enu_m[1])))
    {
        let distance_m = Vector2::new(outside.position_enu_m[0], outside.position_enu_m[1]).norm();
        return Err(infeasible(format!(
            "safety.geofence is smaller than the orbit: capture {} of ring {} is {distance_m:.1} m from the structure origin, outside the fence",
            outside.index, outside.ring_id
        )));
    }

    let first_ring = &rings[0];
    let home_enu_m = match spec.launch_en_m {
        Some([e, n]) => [e, n, 0.0],
        None => {
            let (xy, _) = solid.footprint.grown(first_ring.offset_m).point_at(&pieces, start_position);
            [xy.x, xy.y, 0.0]
        }
    };
    let home_clearance_m = envelope.keepout().footprint.signed_distance_m(&Vector2::new(home_enu_m[0], home_enu_m[1]));
    if home_clearance_m < spec.min_standoff_m {
        return Err(infeasible(format!(
            "the launch point is {home_clearance_m:.1} m from the structure, closer than safety.min_standoff_m = {} m (move [launch])",
            spec.min_standoff_m
        )));
    }

    let mut plan = MissionPlan {
        spec: spec.clone(),
        solid,
        planner: "twinspect".to_string(),
        home_enu_m,
        rings,
        captures,
        sorties: Vec::new(),
        safety: SafetyMargins {
            min_clearance_m: f64::INFINITY,
            max_altitude_m: 0.0,
            min_airborne_altitude_m: f64::INFINITY,
            max_distance_from_origin_m: 0.0,
        },
    };
    plan.sorties = split_into_sorties(&plan, &envelope).map_err(infeasible)?;
    plan.safety = check_sorties(&plan, &envelope, &frame).map_err(infeasible)?;
    Ok(plan)
}

/// Runs the safety check on every sortie and folds the margins.
pub fn check_sorties(
    plan: &MissionPlan,
    envelope: &SafetyEnvelope,
    frame: &LocalFrame,
) -> Result<SafetyMargins, String> {
    let mut worst = SafetyMargins {
        min_clearance_m: f64::INFINITY,
        max_altitude_m: f64::NEG_INFINITY,
        min_airborne_altitude_m: f64::INFINITY,
        max_distance_from_origin_m: 0.0,
    };
    for sortie in &plan.sorties {
        let m = envelope
            .check(&sortie.waypoints, frame)
            .map_err(|reason| format!("sortie {}: {reason}", sortie.index + 1))?;
        worst.min_clearance_m = worst.min_clearance_m.min(m.min_clearance_m);
        worst.max_altitude_m = worst.max_altitude_m.max(m.max_altitude_m);
        worst.min_airborne_altitude_m = worst.min_airborne_altitude_m.min(m.min_airborne_altitude_m);
        worst.max_distance_from_origin_m = worst.max_distance_from_origin_m.max(m.max_distance_from_origin_m);
    }
    Ok(worst)
}

/// The rows of a tilted camera's image that land on a vertical wall at
/// `offset_m` and still meet the GSD and incidence goals.
struct VerticalBand {
    /// Lowest usable wall height relative to the camera, metres.
    low_m: f64,
    /// Highest usable wall height relative to the camera, metres.
    high_m: f64,
    /// Nearest depth among those rows, metres (sets the blur limit).
    min_depth_m: f64,
}

impl VerticalBand {
    fn height_m(&self) -> f64 {
        self.high_m - self.low_m
    }

    fn center_m(&self) -> f64 {
        (self.high_m + self.low_m) / 2.0
    }
}

/// A ray `alpha` below/above the optical axis (camera pitched `pitch`) hits
/// the wall at height `offset·tan(pitch + alpha)`, at depth (along the
/// axis) `offset·cos(alpha)/cos(pitch + alpha)`, with incidence
/// `|pitch + alpha|` on the vertical wall. The usable band is the widest run
/// of rows about the axis where depth ≤ `depth_max` and incidence ≤ the
/// limit.
fn vertical_band(
    camera: &CameraModel,
    offset_m: f64,
    pitch: f64,
    depth_max_m: f64,
    max_incidence: f64,
) -> VerticalBand {
    let half_fov = (camera.vertical_fov_deg() / 2.0).to_radians();
    let usable = |alpha: f64| {
        let elevation = pitch + alpha;
        let depth = offset_m * alpha.cos() / elevation.cos();
        elevation.abs() <= max_incidence && depth <= depth_max_m
    };
    let steps = 400;
    let mut high = 0.0;
    let mut low = 0.0;
    for k in 1..=steps {
        let alpha = half_fov * k as f64 / steps as f64;
        if !usable(alpha) {
            break;
        }
        high = alpha;
    }
    for k in 1..=steps {
        let alpha = -half_fov * k as f64 / steps as f64;
        if !usable(alpha) {
            break;
        }
        low = alpha;
    }
    let depth_at = |alpha: f64| offset_m * alpha.cos() / (pitch + alpha).cos();
    VerticalBand {
        low_m: offset_m * (pitch + low).tan(),
        high_m: offset_m * (pitch + high).tan(),
        min_depth_m: depth_at(low).min(depth_at(high)).min(depth_at(0.0)),
    }
}

/// The parameters of one ring around the footprint.
struct LoopRing {
    kind: RingKind,
    altitude_m: f64,
    offset_m: f64,
    pitch_deg: f64,
    /// Capture spacing on flat walls, metres.
    along_step_m: f64,
    /// Largest turn of the view between captures, radians.
    step_rad: f64,
    /// Nearest surface depth in the image, metres.
    min_depth_m: f64,
}

/// Places a ring's captures evenly in "cost" (the larger of footprint
/// advance and view turn) around the loop, starting at `start` and going in
/// `direction` (+1 counter-clockwise). Returns the ring and where it ended.
fn loop_ring(
    footprint: &Footprint,
    pieces: &[Piece],
    ring: LoopRing,
    (start, direction): (LoopPosition, f64),
    spec: &MissionSpec,
    ring_id: usize,
    captures: &mut Vec<Capture>,
) -> Result<(Ring, LoopPosition), String> {
    let r0 = footprint.radius_m;
    let costs: Vec<f64> = pieces
        .iter()
        .map(|piece| match *piece {
            Piece::Arc { sweep_rad, .. } => (sweep_rad / ring.step_rad).max(r0 * sweep_rad / ring.along_step_m),
            Piece::Edge { from, to, .. } => (to - from).norm() / ring.along_step_m,
        })
        .collect();
    let total: f64 = costs.iter().sum();
    if !(total.is_finite() && captures.len() as f64 + total <= MAX_CAPTURES as f64) {
        return Err(format!(
            "a ring at {:.1} m would need {total:.0} images (more than {MAX_CAPTURES} in all): check capture.front_overlap and capture.max_view_step_deg",
            ring.altitude_m
        ));
    }
    let count = (total - 1e-9).ceil().max(3.0) as usize;
    let grown = footprint.grown(ring.offset_m);
    let start_cost = position_to_cost(&costs, start);
    let first_capture = captures.len();
    let mut end = start;
    for k in 0..count {
        let cost = (start_cost + direction * total * k as f64 / count as f64).rem_euclid(total);
        let position = cost_to_position(&costs, cost);
        let (xy, normal) = grown.point_at(pieces, position);
        captures.push(Capture {
            index: captures.len(),
            ring_id,
            position_enu_m: [xy.x, xy.y, ring.altitude_m],
            yaw_deg: yaw_toward(&normal),
            gimbal_pitch_deg: ring.pitch_deg,
        });
        end = position;
    }
    let spacing_m = grown.perimeter_m() / count as f64;
    let min_spacing_m = captures[first_capture..]
        .windows(2)
        .map(|w| (Vector3::from(w[1].position_enu_m) - Vector3::from(w[0].position_enu_m)).norm())
        .fold(spacing_m, f64::min);
    let speed_m_s = capture_speed_m_s(spec, ring.min_depth_m, min_spacing_m);
    Ok((
        Ring {
            id: ring_id,
            kind: ring.kind,
            altitude_m: ring.altitude_m,
            offset_m: ring.offset_m,
            gimbal_pitch_deg: ring.pitch_deg,
            speed_m_s,
            spacing_m,
            first_capture,
            capture_count: count,
        },
        end,
    ))
}

/// Fastest horizontal speed between captures: cruise, the motion-blur limit
/// (`gsd × blur_px / exposure` at the nearest surface) and the spacing over
/// the camera's minimum trigger interval.
fn capture_speed_m_s(spec: &MissionSpec, min_depth_m: f64, min_spacing_m: f64) -> f64 {
    let blur_limit = spec.camera.gsd_m_per_px(min_depth_m) * spec.max_motion_blur_px / spec.exposure_s;
    let trigger_limit =
        if spec.min_trigger_interval_s > 0.0 { min_spacing_m / spec.min_trigger_interval_s } else { f64::INFINITY };
    spec.cruise_speed_m_s.min(blur_limit).min(trigger_limit)
}

fn position_to_cost(costs: &[f64], position: LoopPosition) -> f64 {
    let position = position.rem_euclid(costs.len() as f64);
    let index = (position.floor() as usize).min(costs.len() - 1);
    costs[..index].iter().sum::<f64>() + costs[index] * (position - index as f64)
}

fn cost_to_position(costs: &[f64], cost: f64) -> LoopPosition {
    let mut remaining = cost;
    for (index, &c) in costs.iter().enumerate() {
        if remaining < c || index == costs.len() - 1 {
            return index as f64 + if c > 0.0 { (remaining / c).clamp(0.0, 1.0) } else { 0.0 };
        }
        remaining -= c;
    }
    0.0
}

/// A nadir lawn-mower over the roof at `depth_m` above it. Lines run along
/// the roof's longer axis, spaced by the cross-track footprint times
/// `1 − side_overlap`; captures along a line are spaced by the along-track
/// footprint times `1 − front_overlap`, and each line runs far enough past
/// the roof edges that edge points get `min_views` images too.
fn nadir_grid(
    spec: &MissionSpec,
    solid: &Solid,
    depth_m: f64,
    ring_id: usize,
    first_capture: usize,
    from: &Vector3<f64>,
) -> Result<(Ring, Vec<Capture>), String> {
    let camera = spec.camera;
    let (width_m, height_m) = camera.footprint_m(depth_m);
    let incidence_limit_m = 2.0 * depth_m * spec.max_incidence_deg.to_radians().tan();
    let (cross_m, along_m) = (width_m.min(incidence_limit_m), height_m.min(incidence_limit_m));
    let along_step_m = along_m * (1.0 - spec.front_overlap);
    let cross_step_m = cross_m * (1.0 - spec.side_overlap);

    let outline = solid.footprint.outline_m(72);
    let [min_e, min_n, max_e, max_n] = solid.footprint.bounds_m();
    let line_yaw_deg = match spec.shape {
        crate::mission::spec::ShapeSpec::Box { length_m, width_m, yaw_deg } if width_m > length_m => yaw_deg + 90.0,
        crate::mission::spec::ShapeSpec::Box { yaw_deg, .. } => yaw_deg,
        _ if max_e - min_e > max_n - min_n => 90.0,
        _ => 0.0,
    };
    let along = crate::geo::horizontal_direction_enu(line_yaw_deg).xy();
    let across = Vector2::new(along.y, -along.x);
    let extent = |axis: &Vector2<f64>| {
        outline
            .iter()
            .map(|p| p.dot(axis))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)))
    };
    let (a_lo, a_hi) = extent(&along);
    let (c_lo, c_hi) = extent(&across);
    let lines_needed = if c_hi - c_lo <= cross_m { 0.0 } else { (c_hi - c_lo - cross_m) / cross_step_m };
    let margin_m = (spec.min_views as f64 * along_step_m - along_m / 2.0).max(0.0);
    let (a_start, a_end) = (a_lo - margin_m, a_hi + margin_m);
    let per_line_needed = (a_end - a_start) / along_step_m;
    let images = (lines_needed + 1.0) * (per_line_needed + 1.0);
    if !(images.is_finite() && first_capture as f64 + images <= MAX_CAPTURES as f64) {
        return Err(format!(
            "the nadir cap would need {images:.0} images (more than {MAX_CAPTURES} in all): check capture.front_overlap and capture.side_overlap"
        ));
    }
    let lines = lines_needed.ceil() as usize + 1;
    let per_line = per_line_needed.ceil() as usize + 1;
    let altitude_m = solid.height_m + depth_m;

    // Start with the line end nearest to where the previous ring finished.
    let c_mid = (c_lo + c_hi) / 2.0;
    let line_c = |l: usize| {
        if lines == 1 { c_mid } else { c_lo + cross_m / 2.0 + (c_hi - c_lo - cross_m) * l as f64 / (lines - 1) as f64 }
    };
    let point = |a: f64, c: f64| along * a + across * c;
    let corners = [(0usize, false), (0, true), (lines - 1, false), (lines - 1, true)];
    let (first_line, start_reversed) = corners
        .iter()
        .copied()
        .min_by(|x, y| {
            let px = point(if x.1 { a_end } else { a_start }, line_c(x.0));
            let py = point(if y.1 { a_end } else { a_start }, line_c(y.0));
            (px - from.xy()).norm().total_cmp(&(py - from.xy()).norm())
        })
        .unwrap_or((0, false));
    let mut captures = Vec::with_capacity(lines * per_line);
    for l in 0..lines {
        let line = if first_line == 0 { l } else { lines - 1 - l };
        let reversed = start_reversed ^ (l % 2 == 1);
        for k in 0..per_line {
            let fraction = k as f64 / (per_line - 1).max(1) as f64;
            let a =
                if reversed { a_end - (a_end - a_start) * fraction } else { a_start + (a_end - a_start) * fraction };
            let xy = point(a, line_c(line));
            captures.push(Capture {
                index: first_capture + captures.len(),
                ring_id,
                position_enu_m: [xy.x, xy.y, altitude_m],
                yaw_deg: crate::geo::normalize_yaw_deg(line_yaw_deg + if reversed { 180.0 } else { 0.0 }),
                gimbal_pitch_deg: -90.0,
            });
        }
    }
    let spacing_m = (a_end - a_start) / (per_line - 1).max(1) as f64;
    let ring = Ring {
        id: ring_id,
        kind: RingKind::Nadir,
        altitude_m,
        offset_m: 0.0,
        gimbal_pitch_deg: -90.0,
        speed_m_s: capture_speed_m_s(spec, depth_m, spacing_m),
        spacing_m,
        first_capture,
        capture_count: captures.len(),
    };
    Ok((ring, captures))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mission::path::WaypointKind;
    use crate::mission::spec::MissionSpec;

    pub(crate) fn mission(name: &str) -> MissionSpec {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("missions").join(format!("{name}.toml"));
        MissionSpec::load(&path).unwrap()
    }

    fn forward_xy(capture: &Capture) -> Vector2<f64> {
        let forward = capture.world_from_camera().rotation * Vector3::z();
        forward.xy().normalize()
    }

    #[test]
    fn a_px4_plan_under_a_ceiling_lower_than_its_takeoff_is_refused_saying_why() {
        let mut spec = mission("sim-chair");
        spec.max_altitude_agl_m = 2.0;
        let error = plan(&spec).unwrap_err().to_string();
        assert!(
            error.contains("PX4 takes off to at least 2.5 m") && error.contains("max_altitude_agl_m = 2 m"),
            "{error}"
        );
    }

    #[test]
    fn side_rings_fly_at_their_offset_from_the_surface_and_never_closer_than_the_minimum() {
        for name in ["tower", "building", "chimney"] {
            let spec = mission(name);
            let plan = plan(&spec).unwrap();
            for ring in plan.rings.iter().filter(|r| r.kind == RingKind::Side) {
                assert!(ring.offset_m >= spec.min_standoff_m + spec.clearance_m, "{name} ring {}", ring.id);
                for c in &plan.captures[ring.first_capture..ring.first_capture + ring.capture_count] {
                    let xy = Vector2::new(c.position_enu_m[0], c.position_enu_m[1]);
                    let distance = plan.solid.footprint.signed_distance_m(&xy);
                    assert!(
                        (distance - ring.offset_m).abs() < 1e-6,
                        "{name} capture {}: {distance} vs {}",
                        c.index,
                        ring.offset_m
                    );
                }
            }
            // Every leg of every sortie, not only the waypoints.
            assert!(plan.safety.min_clearance_m >= spec.min_standoff_m - 1e-6, "{name}: {:?}", plan.safety);
        }
    }

    #[test]
    fn every_wall_capture_points_at_the_nearest_surface_point() {
        for name in ["tower", "building"] {
            let plan = plan(&mission(name)).unwrap();
            let pieces = plan.solid.footprint.pieces();
            for c in plan.captures.iter().filter(|c| plan.rings[c.ring_id].kind != RingKind::Nadir) {
                let xy = Vector2::new(c.position_enu_m[0], c.position_enu_m[1]);
                // The nearest surface point: search the boundary densely.
                let nearest = (0..20_000)
                    .map(|k| plan.solid.footprint.point_at(&pieces, k as f64 / 20_000.0 * pieces.len() as f64).0)
                    .min_by(|a, b| (a - xy).norm().total_cmp(&(b - xy).norm()))
                    .unwrap();
                let toward = (nearest - xy).normalize();
                let angle_deg = forward_xy(c).dot(&toward).clamp(-1.0, 1.0).acos().to_degrees();
                assert!(angle_deg < 0.5, "{name} capture {} looks {angle_deg}° off the structure", c.index);
            }
        }
    }

    #[test]
    fn gimbal_is_level_on_walls_looks_down_at_the_roof_edge_from_the_cap_and_straight_down_over_the_roof() {
        let spec = mission("tower");
        let plan = plan(&spec).unwrap();
        for c in &plan.captures {
            let ring = &plan.rings[c.ring_id];
            assert_eq!(c.gimbal_pitch_deg, ring.gimbal_pitch_deg);
            match ring.kind {
                RingKind::Side => assert_eq!(c.gimbal_pitch_deg, 0.0),
                RingKind::Nadir => assert_eq!(c.gimbal_pitch_deg, -90.0),
                RingKind::Cap => {
                    assert_eq!(c.gimbal_pitch_deg, -CAP_ELEVATION_DEG);
                    // The optical axis passes through the roof edge (4 m radius, 30 m up).
                    let pose = c.world_from_camera();
                    let origin = pose.translation.vector;
                    let axis = pose.rotation * Vector3::z();
                    let t = (spec.height_m - origin.z) / axis.z;
                    let hit = origin + axis * t;
                    assert!((hit.xy().norm() - 4.0).abs() < 1e-6, "hits at radius {}", hit.xy().norm());
                }
            }
        }
        assert!(
            plan.rings.iter().any(|r| r.kind == RingKind::Cap) && plan.rings.iter().any(|r| r.kind == RingKind::Nadir)
        );
    }

    #[test]
    fn rings_are_spaced_by_the_vertical_footprint_times_one_minus_side_overlap() {
        let spec = mission("tower");
        let plan = plan(&spec).unwrap();
        let side: Vec<&Ring> = plan.rings.iter().filter(|r| r.kind == RingKind::Side).collect();
        let (_, footprint_height_m) = spec.camera.footprint_m(side[0].offset_m);
        let step_limit = footprint_height_m * (1.0 - spec.side_overlap);
        for pair in side.windows(2) {
            let step = pair[1].altitude_m - pair[0].altitude_m;
            assert!(step > 0.0 && step <= step_limit + 1e-9, "{step} > {step_limit}");
        }
        // Bottom ring at the altitude floor, top ring level with the top edge.
        assert_eq!(side[0].altitude_m, spec.min_altitude_agl_m);
        assert!((side[side.len() - 1].altitude_m - spec.height_m).abs() < 1e-9);
    }

    #[test]
    fn neighbouring_views_turn_by_at_most_the_view_step() {
        let spec = mission("tower");
        let plan = plan(&spec).unwrap();
        for ring in plan.rings.iter().filter(|r| r.kind != RingKind::Nadir) {
            let captures = &plan.captures[ring.first_capture..ring.first_capture + ring.capture_count];
            for pair in captures.windows(2) {
                let turn = forward_xy(&pair[0]).dot(&forward_xy(&pair[1])).clamp(-1.0, 1.0).acos().to_degrees();
                assert!(turn <= spec.max_view_step_deg + 1e-6, "ring {} turns {turn}°", ring.id);
            }
            assert!(ring.capture_count as f64 >= 360.0 / spec.max_view_step_deg - 1e-9);
        }
    }

    #[test]
    fn capture_speed_keeps_blur_under_a_pixel_and_shots_apart_by_the_trigger_interval() {
        for name in ["tower", "building", "lab-article"] {
            let spec = mission(name);
            let plan = plan(&spec).unwrap();
            for ring in &plan.rings {
                let captures = &plan.captures[ring.first_capture..ring.first_capture + ring.capture_count];
                for pair in captures.windows(2) {
                    let spacing =
                        (Vector3::from(pair[1].position_enu_m) - Vector3::from(pair[0].position_enu_m)).norm();
                    assert!(spacing / ring.speed_m_s >= spec.min_trigger_interval_s - 1e-9, "{name} ring {}", ring.id);
                }
                assert!(ring.speed_m_s <= spec.cruise_speed_m_s);
                // The nearest surface: straight ahead for level rings, straight down for nadir lines.
                let nearest_depth_m = match ring.kind {
                    RingKind::Side if ring.gimbal_pitch_deg == 0.0 => ring.offset_m,
                    RingKind::Nadir => ring.altitude_m - spec.height_m,
                    _ => continue,
                };
                let blur_px = ring.speed_m_s * spec.exposure_s / spec.camera.gsd_m_per_px(nearest_depth_m);
                assert!(blur_px <= spec.max_motion_blur_px + 1e-9, "{name} ring {}: {blur_px} px", ring.id);
            }
        }
    }

    #[test]
    fn a_mission_too_long_for_one_battery_becomes_overlapping_sorties_that_each_fit() {
        let spec = mission("chimney");
        let plan = plan(&spec).unwrap();
        assert!(plan.sorties.len() >= 2, "{} sorties", plan.sorties.len());
        let usable_wh = spec.battery_wh * (1.0 - spec.reserve_fraction);
        let mut covered = vec![false; plan.captures.len()];
        for pair in plan.sorties.windows(2) {
            let end = pair[0].first_capture + pair[0].capture_count;
            assert_eq!(pair[1].first_capture, end - spec.sortie_overlap_captures as usize);
        }
        for sortie in &plan.sorties {
            assert!(sortie.energy_wh <= usable_wh, "sortie {} needs {} Wh", sortie.index, sortie.energy_wh);
            let w = &sortie.waypoints;
            assert_eq!(w.first().unwrap().kind, WaypointKind::Takeoff);
            assert_eq!(w.last().unwrap().kind, WaypointKind::Land);
            assert_eq!(w.first().unwrap().position_enu_m, plan.home_enu_m);
            assert_eq!(w.last().unwrap().position_enu_m, plan.home_enu_m);
            // The first capture of every sortie restores the gimbal.
            let first_capture = w.iter().find(|p| matches!(p.kind, WaypointKind::Capture { .. })).unwrap();
            assert!(first_capture.gimbal_pitch_deg.is_some());
            for p in w {
                if let WaypointKind::Capture { capture_index } = p.kind {
                    covered[capture_index] = true;
                }
            }
        }
        assert!(covered.iter().all(|&c| c), "every capture is flown by some sortie");
    }

    #[test]
    fn a_geofence_smaller_than_the_orbit_is_refused_naming_the_geofence() {
        let mut spec = mission("tower");
        spec.geofence = crate::mission::spec::Geofence::Circle { radius_m: 15.0 };
        let error = plan(&spec).unwrap_err().to_string();
        assert!(error.contains("safety.geofence") && error.contains("tower.toml"), "{error}");
    }

    #[test]
    fn a_polygon_geofence_is_honoured_on_every_leg() {
        let mut spec = mission("tower");
        let frame = LocalFrame::new(spec.origin);
        let corner = |e: f64, n: f64| {
            let g = frame.geodetic_from_enu(&Vector3::new(e, n, 0.0));
            [g.lat_deg, g.lon_deg]
        };
        spec.geofence = crate::mission::spec::Geofence::Polygon {
            vertices_deg: vec![corner(-40.0, -40.0), corner(40.0, -40.0), corner(40.0, 40.0), corner(-40.0, 40.0)],
        };
        let wide = plan(&spec).unwrap();
        assert!(wide.safety.max_distance_from_origin_m < 40.0);
        spec.geofence = crate::mission::spec::Geofence::Polygon {
            vertices_deg: vec![corner(-40.0, -10.0), corner(40.0, -10.0), corner(40.0, 40.0), corner(-40.0, 40.0)],
        };
        let error = plan(&spec).unwrap_err().to_string();
        assert!(error.contains("safety.geofence"), "{error}");
    }

    #[test]
    fn a_launch_point_next_to_the_structure_is_refused() {
        let mut spec = mission("tower");
        spec.launch_en_m = Some([5.0, 0.0]);
        let error = plan(&spec).unwrap_err().to_string();
        assert!(error.contains("launch point"), "{error}");
    }

    #[test]
    fn a_launch_point_across_the_structure_is_reached_without_passing_through_it() {
        let mut spec = mission("building");
        spec.launch_en_m = Some([60.0, 60.0]);
        let plan = plan(&spec).unwrap();
        assert!(plan.safety.min_clearance_m >= spec.min_standoff_m - 1e-6, "{:?}", plan.safety);
    }
}
