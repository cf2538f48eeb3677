//! What QGroundControl's Structure Scan would plan for the same structure,
//! camera and overlaps, so both plans can be judged by the same coverage
//! analysis. This follows QGC's `StructureScanComplexItem` and `CameraCalc`:
//!
//! * distance to the structure from the GSD goal: `imageWidth × GSD × focal
//!   / sensorWidth` (QGC uses the sensor width whatever the orientation);
//! * landscape footprints: side = `imageWidth × GSD`, frontal =
//!   `imageHeight × GSD`; layer height = frontal × (1 − frontal overlap);
//!   trigger distance = side × (1 − side overlap);
//! * `layers = max(ceil(height / layer height), 1)`, layer `i` at
//!   `bottom + layer/2 + i × layer` (bottom-up);
//! * the flight polygon is the structure polygon offset by the distance with
//!   **mitered** corners (`QGCMapPolygon::offset` intersects the shifted
//!   edges); a cylinder is drawn as a 24-gon circumscribing it, as a user
//!   would trace it on the map;
//! * each layer flies the polygon from the entry vertex back to it, camera
//!   level, heading 90° off the direction of travel (ROI_WPNEXT_OFFSET),
//!   triggering every trigger distance from the entry vertex on
//!   (DO_SET_CAM_TRIGG_DIST with "trigger immediately").
//!
//! The one deviation: the scan bottom is raised so the lowest layer is at
//! `safety.min_altitude_agl_m`, as a pilot would set it. QGC neither splits
//! the scan into sorties nor caps the speed for motion blur, so neither does
//! the baseline: it is one sortie at cruise speed, and its energy is
//! reported as is.

use std::f64::consts::TAU;

use nalgebra::{Vector2, Vector3};

use crate::geo::{LocalFrame, normalize_yaw_deg, yaw_deg_of};
use crate::mission::energy::Sortie;
use crate::mission::path::{SafetyEnvelope, SafetyMargins, Waypoint, WaypointKind};
use crate::mission::planner::{Capture, MissionPlan, Ring, RingKind};
use crate::mission::spec::{MissionSpec, ShapeSpec};
use crate::mission::structure::Solid;

/// Sides of the polygon that stands for a cylinder.
const CYLINDER_POLYGON_SIDES: usize = 24;

/// Plans QGC's Structure Scan for `spec`.
pub fn qgc_structure_scan(spec: &MissionSpec) -> MissionPlan {
    let camera = spec.camera;
    let gsd_m = spec.target_gsd_m_px;
    let distance_m = camera.depth_for_gsd_m(gsd_m);
    let side_m = f64::from(camera.image_width_px) * gsd_m;
    let frontal_m = f64::from(camera.image_height_px) * gsd_m;
    let layer_m = frontal_m * (1.0 - spec.front_overlap);
    let trigger_m = side_m * (1.0 - spec.side_overlap);
    let layers = ((spec.height_m / layer_m).ceil() as usize).max(1);
    let bottom_m = (spec.min_altitude_agl_m - layer_m / 2.0).max(0.0);

    let structure = structure_polygon(&spec.shape);
    let flight = mitered_offset(&structure, distance_m);
    let start_direction = match spec.launch_en_m {
        Some([e, n]) if e.hypot(n) > 1e-6 => Vector2::new(e, n).normalize(),
        _ => Vector2::new(0.0, -1.0),
    };
    let entry = (0..flight.len())
        .max_by(|&a, &b| flight[a].dot(&start_direction).total_cmp(&flight[b].dot(&start_direction)))
        .unwrap_or(0);
    // QGC flies the polygon clockwise; heading = travel direction + 90°
    // then points at the structure.
    let loop_points: Vec<Vector2<f64>> =
        (0..=flight.len()).map(|k| flight[(entry + flight.len() - k % (flight.len() + 1)) % flight.len()]).collect();

    let home = match spec.launch_en_m {
        Some([e, n]) => Vector3::new(e, n, 0.0),
        None => Vector3::new(flight[entry].x, flight[entry].y, 0.0),
    };
    let mut rings = Vec::new();
    let mut captures = Vec::new();
    let mut waypoints = vec![Waypoint::plain(WaypointKind::Takeoff, home, spec.cruise_speed_m_s)];
    let transit = |p: Vector3<f64>| Waypoint::plain(WaypointKind::Transit, p, spec.cruise_speed_m_s);
    let first_altitude = (bottom_m + layer_m / 2.0).min(spec.max_altitude_agl_m);
    waypoints.push(transit(Vector3::new(home.x, home.y, first_altitude)));
    for layer in 0..layers {
        let altitude_m = (bottom_m + layer_m / 2.0 + layer as f64 * layer_m).min(spec.max_altitude_agl_m);
        let first_capture = captures.len();
        let mut travelled_m = 0.0;
        let mut next_trigger_m = 0.0;
        for (k, pair) in loop_points.windows(2).enumerate() {
            let (a, b) = (pair[0], pair[1]);
            let edge = b - a;
            let length = edge.norm();
            let yaw_deg = normalize_yaw_deg(yaw_deg_of(&Vector3::new(edge.x, edge.y, 0.0)) + 90.0);
            if k > 0 {
                waypoints.push(Waypoint {
                    kind: WaypointKind::Corner,
                    position_enu_m: [a.x, a.y, altitude_m],
                    yaw_deg: Some(yaw_deg),
                    gimbal_pitch_deg: None,
                    speed_m_s: spec.cruise_speed_m_s,
                });
            }
            while next_trigger_m < travelled_m + length - 1e-9 {
                let at = a + edge * ((next_trigger_m - travelled_m) / length);
                let capture = Capture {
                    index: captures.len(),
                    ring_id: layer,
                    position_enu_m: [at.x, at.y, altitude_m],
                    yaw_deg,
                    gimbal_pitch_deg: 0.0,
                };
                waypoints.push(Waypoint {
                    kind: WaypointKind::Capture { capture_index: capture.index },
                    position_enu_m: capture.position_enu_m,
                    yaw_deg: Some(yaw_deg),
                    gimbal_pitch_deg: (captures.len() == first_capture).then_some(0.0),
                    speed_m_s: spec.cruise_speed_m_s,
                });
                captures.push(capture);
                next_trigger_m += trigger_m;
            }
            travelled_m += length;
        }
        let closing = loop_points[loop_points.len() - 1];
        waypoints.push(Waypoint {
            kind: WaypointKind::Corner,
            position_enu_m: [closing.x, closing.y, altitude_m],
            yaw_deg: None,
            gimbal_pitch_deg: None,
            speed_m_s: spec.cruise_speed_m_s,
        });
        rings.push(Ring {
            id: layer,
            kind: RingKind::Side,
            altitude_m,
            offset_m: distance_m,
            gimbal_pitch_deg: 0.0,
            speed_m_s: spec.cruise_speed_m_s,
            spacing_m: trigger_m,
            first_capture,
            capture_count: captures.len() - first_capture,
        });
    }
    let last = waypoints.last().map(Waypoint::position).unwrap_or(home);
    waypoints.push(transit(Vector3::new(home.x, home.y, last.z)));
    waypoints.push(Waypoint::plain(WaypointKind::Land, home, spec.cruise_speed_m_s));
    let capture_count = captures.len();
    let sortie = Sortie::from_waypoints(spec, 0, 0..capture_count, waypoints);
    let solid = Solid::of(spec);
    let frame = LocalFrame::new(spec.origin);
    let envelope = SafetyEnvelope::new(spec, &solid, &frame);
    // The baseline is QGC's plan, not ours: report its margins, whatever they are.
    let keepout = envelope.keepout();
    let safety = sortie.waypoints.windows(2).fold(
        SafetyMargins {
            min_clearance_m: f64::INFINITY,
            max_altitude_m: 0.0,
            min_airborne_altitude_m: f64::INFINITY,
            max_distance_from_origin_m: 0.0,
        },
        |mut m, pair| {
            let (clearance, _) = keepout.segment_clearance_m(&pair[0].position(), &pair[1].position());
            m.min_clearance_m = m.min_clearance_m.min(clearance);
            m.max_altitude_m = m.max_altitude_m.max(pair[1].position_enu_m[2]);
            if pair[1].kind != WaypointKind::Land {
                m.min_airborne_altitude_m = m.min_airborne_altitude_m.min(pair[1].position_enu_m[2]);
            }
            m.max_distance_from_origin_m = m.max_distance_from_origin_m.max(pair[1].position().xy().norm());
            m
        },
    );
    MissionPlan {
        spec: spec.clone(),
        solid,
        planner: "qgc-structure-scan".to_string(),
        home_enu_m: home.into(),
        rings,
        captures,
        sorties: vec![sortie],
        safety,
    }
}

/// The structure outline a QGC user would draw: the box, or a polygon
/// circumscribing the cylinder. Counter-clockwise.
fn structure_polygon(shape: &ShapeSpec) -> Vec<Vector2<f64>> {
    match *shape {
        ShapeSpec::Cylinder { radius_m } => {
            let circumradius = radius_m / (TAU / (2.0 * CYLINDER_POLYGON_SIDES as f64)).cos();
            (0..CYLINDER_POLYGON_SIDES)
                .map(|k| {
                    let angle = TAU * k as f64 / CYLINDER_POLYGON_SIDES as f64;
                    Vector2::new(angle.cos(), angle.sin()) * circumradius
                })
                .collect()
        }
        ShapeSpec::Box { .. } => {
            crate::mission::structure::Footprint::of(shape).core_en_m.iter().map(|p| Vector2::new(p[0], p[1])).collect()
        }
    }
}

/// Offsets a counter-clockwise convex polygon outward by `distance_m` with
/// mitered corners: each vertex moves to the intersection of its two
/// shifted edges, `v + d (n₁ + n₂) / (1 + n₁·n₂)`.
fn mitered_offset(polygon: &[Vector2<f64>], distance_m: f64) -> Vec<Vector2<f64>> {
    let n = polygon.len();
    let normal = |i: usize| {
        let edge = (polygon[(i + 1) % n] - polygon[i]).normalize();
        Vector2::new(edge.y, -edge.x)
    };
    (0..n)
        .map(|i| {
            let (n1, n2) = (normal((i + n - 1) % n), normal(i));
            polygon[i] + (n1 + n2) * (distance_m / (1.0 + n1.dot(&n2)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mitered_offset_of_a_square_moves_corners_diagonally() {
        let square: Vec<Vector2<f64>> =
            [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)].iter().map(|&(x, y)| Vector2::new(x, y)).collect();
        let grown = mitered_offset(&square, 1.0);
        assert!((grown[0] - Vector2::new(-1.0, -1.0)).norm() < 1e-12);
        assert!((grown[2] - Vector2::new(3.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn cylinder_polygon_circumscribes_the_circle() {
        let polygon = structure_polygon(&ShapeSpec::Cylinder { radius_m: 4.0 });
        for pair in polygon.windows(2) {
            let mid = (pair[0] + pair[1]) / 2.0;
            assert!((mid.norm() - 4.0).abs() < 1e-9);
        }
    }
}

#[cfg(test)]
mod plan_tests {
    use super::*;
    use crate::mission::planner::tests::mission;

    #[test]
    fn qgc_layers_and_triggers_follow_its_footprint_formulas() {
        let spec = mission("tower");
        let plan = qgc_structure_scan(&spec);
        let gsd_m = spec.target_gsd_m_px;
        let layer_m = 3648.0 * gsd_m * (1.0 - spec.front_overlap);
        let trigger_m = 5472.0 * gsd_m * (1.0 - spec.side_overlap);
        assert_eq!(plan.rings.len(), (spec.height_m / layer_m).ceil() as usize);
        for pair in plan.rings.windows(2) {
            assert!((pair[1].altitude_m - pair[0].altitude_m - layer_m).abs() < 1e-9);
        }
        let ring = &plan.rings[0];
        let captures = &plan.captures[ring.first_capture..ring.first_capture + ring.capture_count];
        let along: f64 = captures
            .windows(2)
            .map(|w| (Vector3::from(w[1].position_enu_m) - Vector3::from(w[0].position_enu_m)).norm())
            .fold(0.0, f64::max);
        assert!(along <= trigger_m + 1e-9, "{along}");
        // The camera stays level and the heading faces the structure.
        for c in captures {
            assert_eq!(c.gimbal_pitch_deg, 0.0);
            let forward = crate::geo::horizontal_direction_enu(c.yaw_deg).xy();
            let inward = -Vector2::new(c.position_enu_m[0], c.position_enu_m[1]).normalize();
            assert!(forward.dot(&inward) > (TAU / 48.0).cos() - 1e-9);
        }
        assert!(plan.rings.iter().all(|r| r.kind == RingKind::Side), "no top cap in QGC's Structure Scan");
    }
}
