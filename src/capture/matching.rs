//! Which planned capture a frame is: the planned camera pose nearest the
//! tagged one, within a distance and heading tolerance.
//!
//! Matching by pose rather than by counting images or mission items keeps
//! the bookkeeping right whatever happened on the way: lost or re-requested
//! reports, a re-shoot flown out of order, a resumed flight, or an image
//! the operator took in between (it matches nothing and is reported).

use nalgebra::Vector3;

use crate::mission::planner::Capture;

/// How close a frame must be to its planned pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchTolerance {
    /// Camera centre distance, metres.
    pub distance_m: f64,
    /// Optical-axis angle, degrees.
    pub angle_deg: f64,
}

/// The tolerance for a plan: three quarters of the closest spacing between
/// two planned captures that look the same way, within 0.5–1.5 m, and 20° of
/// view direction. The nearest candidate wins, so neighbours never share a
/// frame; the tolerance only turns away frames far from every plan pose.
/// (A multicopter shoots once inside its acceptance radius, up to a quarter
/// of the spacing, plus the mount offset: tighter would refuse good frames.)
pub fn tolerance_for(captures: &[Capture]) -> MatchTolerance {
    let mut closest_m = f64::INFINITY;
    for (i, a) in captures.iter().enumerate() {
        let pa = Vector3::from(a.position_enu_m);
        for b in &captures[i + 1..] {
            let d = (pa - Vector3::from(b.position_enu_m)).norm();
            // Captures at one spot with another direction are told apart by angle.
            if d > 1e-6 && view_angle_deg(a, b) < 20.0 {
                closest_m = closest_m.min(d);
            }
        }
    }
    MatchTolerance { distance_m: (closest_m * 0.75).clamp(0.5, 1.5), angle_deg: 20.0 }
}

fn view_angle_deg(a: &Capture, b: &Capture) -> f64 {
    let fa = a.world_from_camera().rotation * Vector3::z();
    let fb = b.world_from_camera().rotation * Vector3::z();
    fa.dot(&fb).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The planned capture (by plan index) whose pose is nearest the frame's,
/// among `candidates`, or `None` when none is within `tolerance`.
pub fn match_capture<'a>(
    candidates: impl IntoIterator<Item = &'a Capture>,
    centre_enu_m: &Vector3<f64>,
    forward_enu: &Vector3<f64>,
    tolerance: MatchTolerance,
) -> Option<usize> {
    let cos_limit = tolerance.angle_deg.to_radians().cos();
    candidates
        .into_iter()
        .filter(|c| (c.world_from_camera().rotation * Vector3::z()).dot(forward_enu) >= cos_limit)
        .map(|c| (c.index, (Vector3::from(c.position_enu_m) - centre_enu_m).norm()))
        .filter(|(_, d)| *d <= tolerance.distance_m)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// The planned capture nearest the frame whatever the tolerance: its
/// index, distance (m) and view angle (°) — what an unmatched frame is
/// reported with.
pub fn nearest<'a>(
    candidates: impl IntoIterator<Item = &'a Capture>,
    centre_enu_m: &Vector3<f64>,
    forward_enu: &Vector3<f64>,
) -> Option<(usize, f64, f64)> {
    candidates
        .into_iter()
        .map(|c| {
            let forward = c.world_from_camera().rotation * Vector3::z();
            let angle_deg = forward.dot(forward_enu).clamp(-1.0, 1.0).acos().to_degrees();
            (c.index, (Vector3::from(c.position_enu_m) - centre_enu_m).norm(), angle_deg)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn capture(index: usize, east_m: f64, yaw_deg: f64) -> Capture {
        Capture { index, ring_id: 0, position_enu_m: [east_m, 0.0, 5.0], yaw_deg, gimbal_pitch_deg: 0.0 }
    }

    #[test]
    fn a_frame_matches_the_nearest_planned_capture_within_tolerance() {
        let plan = [capture(0, 0.0, 0.0), capture(1, 1.8, 0.0), capture(2, 3.6, 0.0)];
        let tolerance = tolerance_for(&plan);
        assert!((tolerance.distance_m - 1.35).abs() < 1e-9);
        let north = Vector3::y();
        assert_eq!(match_capture(&plan, &Vector3::new(1.9, 0.1, 5.0), &north, tolerance), Some(1));
        assert_eq!(match_capture(&plan, &Vector3::new(0.8, 0.0, 5.0), &north, tolerance), Some(0));
        assert_eq!(match_capture(&plan, &Vector3::new(1.9, 1.5, 5.0), &north, tolerance), None);
    }

    #[test]
    fn a_frame_looking_the_wrong_way_matches_nothing() {
        let plan = [capture(0, 0.0, 0.0), capture(1, 1.8, 0.0)];
        let east = Vector3::x();
        assert_eq!(match_capture(&plan, &Vector3::new(0.0, 0.0, 5.0), &east, tolerance_for(&plan)), None);
    }
}
