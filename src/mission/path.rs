//! The flown path as waypoints in local ENU, the router for transits between
//! rings, and the safety checks every path must pass before it is exported.
//!
//! Safety is checked on segments, not only on waypoints: the closest
//! approach of every straight leg to the structure (grown by its clearance)
//! must be at least `safety.min_standoff_m`; every point must be inside the
//! geofence and below the altitude ceiling; everything but the takeoff and
//! landing points must be above the altitude floor.

use nalgebra::{Vector2, Vector3};
use serde::Serialize;

use crate::geo::{LocalFrame, yaw_deg_of};
use crate::mission::spec::{Geofence, MissionSpec};
use crate::mission::structure::Solid;

/// What a waypoint is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum WaypointKind {
    /// On the ground at the launch point, where the sortie starts.
    Takeoff,
    /// A move between rings or to and from the launch point.
    Transit,
    /// A capture: the vehicle points here and takes one image.
    Capture {
        /// Index into the plan's captures.
        capture_index: usize,
    },
    /// A corner of a ring's path that is flown through without a capture.
    Corner,
    /// On the ground at the launch point, where the sortie ends.
    Land,
}

/// One point of the path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Waypoint {
    /// What it is for.
    #[serde(flatten)]
    pub kind: WaypointKind,
    /// Position, local ENU metres (z above the structure's ground).
    pub position_enu_m: [f64; 3],
    /// Heading to hold here, degrees clockwise from north; `None` leaves it to the autopilot.
    pub yaw_deg: Option<f64>,
    /// Gimbal pitch to set from here on, degrees (negative down); `None` keeps it.
    pub gimbal_pitch_deg: Option<f64>,
    /// Horizontal speed of the leg that arrives here, m/s.
    pub speed_m_s: f64,
}

impl Waypoint {
    /// A waypoint with no heading or gimbal change: takeoff, transit, corner or landing.
    pub fn plain(kind: WaypointKind, position_enu_m: Vector3<f64>, speed_m_s: f64) -> Self {
        Waypoint { kind, position_enu_m: position_enu_m.into(), yaw_deg: None, gimbal_pitch_deg: None, speed_m_s }
    }

    /// Position as a vector.
    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.position_enu_m)
    }
}

/// Result of checking a path against the safety limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SafetyMargins {
    /// Closest approach of any leg to the structure (grown by its clearance), metres.
    pub min_clearance_m: f64,
    /// Highest point, metres above ground.
    pub max_altitude_m: f64,
    /// Lowest point other than takeoff and landing, metres above ground.
    pub min_airborne_altitude_m: f64,
    /// Farthest point from the structure origin, horizontally, metres.
    pub max_distance_from_origin_m: f64,
}

/// The checks, set up once per plan.
#[derive(Debug, Clone)]
pub struct SafetyEnvelope {
    keepout: Solid,
    min_standoff_m: f64,
    min_altitude_m: f64,
    max_altitude_m: f64,
    fence: FenceShape,
}

#[derive(Debug, Clone)]
enum FenceShape {
    Circle { radius_m: f64 },
    Polygon { vertices_en_m: Vec<Vector2<f64>> },
}

impl SafetyEnvelope {
    /// The envelope of a spec: `solid` is the nominal structure.
    pub fn new(spec: &MissionSpec, solid: &Solid, frame: &LocalFrame) -> Self {
        let fence = match (&spec.geofence, spec.geofence.polygon_en_m(frame)) {
            (_, Some(vertices_en_m)) => FenceShape::Polygon { vertices_en_m },
            (Geofence::Circle { radius_m }, None) => FenceShape::Circle { radius_m: *radius_m },
            (Geofence::Polygon { .. }, None) => FenceShape::Polygon { vertices_en_m: Vec::new() },
        };
        SafetyEnvelope {
            keepout: solid.grown(spec.clearance_m),
            min_standoff_m: spec.min_standoff_m,
            min_altitude_m: spec.min_altitude_agl_m,
            max_altitude_m: spec.max_altitude_agl_m,
            fence,
        }
    }

    /// The structure grown by its clearance: what the standoff is measured from.
    pub fn keepout(&self) -> &Solid {
        &self.keepout
    }

    /// Whether a horizontal position is inside the geofence.
    pub fn inside_fence(&self, point: &Vector2<f64>) -> bool {
        match &self.fence {
            FenceShape::Circle { radius_m } => point.norm() <= *radius_m,
            FenceShape::Polygon { vertices_en_m } => point_in_polygon(point, vertices_en_m),
        }
    }

    /// Whether the straight leg `a`–`b` keeps the standoff.
    pub fn leg_is_clear(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        self.keepout.segment_clearance_m(a, b).0 >= self.min_standoff_m - 1e-6
    }

    /// A collision-free way from `a` to `b`: straight if the leg keeps the
    /// standoff, else up to a safe height above the structure, across, and
    /// down. Returns the intermediate points (not `a` or `b`).
    pub fn route(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Vec<Vector3<f64>> {
        if self.leg_is_clear(a, b) {
            return Vec::new();
        }
        let safe_z = (self.keepout.height_m + self.min_standoff_m + 1.0).max(a.z).max(b.z);
        vec![Vector3::new(a.x, a.y, safe_z), Vector3::new(b.x, b.y, safe_z)]
    }

    /// Checks a whole path; the error names the first leg or point at fault.
    pub fn check(&self, waypoints: &[Waypoint], frame: &LocalFrame) -> Result<SafetyMargins, String> {
        let mut margins = SafetyMargins {
            min_clearance_m: f64::INFINITY,
            max_altitude_m: f64::NEG_INFINITY,
            min_airborne_altitude_m: f64::INFINITY,
            max_distance_from_origin_m: 0.0,
        };
        let describe = |w: &Waypoint| {
            let g = frame.geodetic_from_enu(&w.position());
            format!(
                "{:?} at ENU ({:.1}, {:.1}, {:.1}) m = {:.7}°, {:.7}°",
                w.kind, w.position_enu_m[0], w.position_enu_m[1], w.position_enu_m[2], g.lat_deg, g.lon_deg
            )
        };
        for (i, w) in waypoints.iter().enumerate() {
            let p = w.position();
            margins.max_altitude_m = margins.max_altitude_m.max(p.z);
            margins.max_distance_from_origin_m = margins.max_distance_from_origin_m.max(p.xy().norm());
            if p.z > self.max_altitude_m + 1e-6 {
                return Err(format!(
                    "{} is {:.1} m above ground, over safety.max_altitude_agl_m = {} m",
                    describe(w),
                    p.z,
                    self.max_altitude_m
                ));
            }
            let on_ground = matches!(w.kind, WaypointKind::Takeoff | WaypointKind::Land);
            if !on_ground {
                margins.min_airborne_altitude_m = margins.min_airborne_altitude_m.min(p.z);
                if p.z < self.min_altitude_m - 1e-6 {
                    return Err(format!(
                        "{} is {:.1} m above ground, under safety.min_altitude_agl_m = {} m",
                        describe(w),
                        p.z,
                        self.min_altitude_m
                    ));
                }
            }
            if let Some(next) = waypoints.get(i + 1) {
                let (clearance, at) = self.keepout.segment_clearance_m(&p, &next.position());
                margins.min_clearance_m = margins.min_clearance_m.min(clearance);
                if clearance < self.min_standoff_m - 1e-6 {
                    return Err(format!(
                        "the leg from {} to {} passes {:.2} m from the structure at ENU ({:.1}, {:.1}, {:.1}), closer than safety.min_standoff_m = {} m",
                        describe(w),
                        describe(next),
                        clearance,
                        at.x,
                        at.y,
                        at.z,
                        self.min_standoff_m
                    ));
                }
                // A circular fence is convex, so end points inside suffice; a
                // polygon may not be, so sample the leg.
                let steps = ((next.position() - p).norm() / 0.5).ceil().max(1.0) as usize;
                for s in 0..=steps {
                    let q = p + (next.position() - p) * (s as f64 / steps as f64);
                    if !self.inside_fence(&q.xy()) {
                        return Err(format!(
                            "the leg from {} to {} leaves the geofence (safety.geofence) at ENU ({:.1}, {:.1})",
                            describe(w),
                            describe(next),
                            q.x,
                            q.y
                        ));
                    }
                }
            } else if !self.inside_fence(&p.xy()) {
                return Err(format!("{} is outside the geofence (safety.geofence)", describe(w)));
            }
        }
        Ok(margins)
    }
}

/// Heading from `from` toward the nearest point of the structure's axis
/// region: along the inward footprint normal given.
pub fn yaw_toward(normal_outward: &Vector2<f64>) -> f64 {
    yaw_deg_of(&Vector3::new(-normal_outward.x, -normal_outward.y, 0.0))
}

fn point_in_polygon(point: &Vector2<f64>, polygon: &[Vector2<f64>]) -> bool {
    let mut inside = false;
    let n = polygon.len();
    for i in 0..n {
        let (a, b) = (polygon[i], polygon[(i + n - 1) % n]);
        if (a.y > point.y) != (b.y > point.y) && point.x < (b.x - a.x) * (point.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_in_polygon_handles_concave_outlines() {
        let l_shape: Vec<Vector2<f64>> = [(0.0, 0.0), (10.0, 0.0), (10.0, 2.0), (2.0, 2.0), (2.0, 10.0), (0.0, 10.0)]
            .iter()
            .map(|&(x, y)| Vector2::new(x, y))
            .collect();
        assert!(point_in_polygon(&Vector2::new(1.0, 8.0), &l_shape));
        assert!(point_in_polygon(&Vector2::new(8.0, 1.0), &l_shape));
        assert!(!point_in_polygon(&Vector2::new(8.0, 8.0), &l_shape));
    }

    #[test]
    fn yaw_toward_faces_against_the_outward_normal() {
        assert!((yaw_toward(&Vector2::new(0.0, -1.0)) - 0.0).abs() < 1e-9); // south side looks north
        assert!((yaw_toward(&Vector2::new(1.0, 0.0)) - 270.0).abs() < 1e-9); // east side looks west
    }
}
