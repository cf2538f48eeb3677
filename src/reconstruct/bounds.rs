//! The volume to reconstruct: from the structure's spec when it is known
//! (its shape and height, grown by its clearance and a margin, from just
//! above the ground), else from the cameras themselves — the point their
//! optical axes pass closest to, and a box around it sized by how far the
//! cameras stand from it, as inward-facing captures (an orbit, a turntable,
//! a hand-held walk around an object) are taken.

use nalgebra::{Matrix3, Point3, Vector3};

use super::input::View;
use crate::mission::spec::{MissionSpec, ShapeSpec};

/// The volume, metres in the capture's world frame.
pub type Bounds = crate::cloud::Aabb;

/// Fraction of the structure's size added on every side, for parts the
/// nominal shape leaves out.
const SPEC_MARGIN: f64 = 0.1;
/// Height above the ground where the volume starts, metres: the ground
/// itself is not the structure.
pub const GROUND_CLEARANCE_M: f64 = 0.02;

/// The structure's volume in its local ENU frame (origin at its base).
pub fn from_spec(spec: &MissionSpec) -> Bounds {
    let (half_x, half_y) = match spec.shape {
        ShapeSpec::Cylinder { radius_m } => (radius_m, radius_m),
        ShapeSpec::Box { length_m, width_m, yaw_deg } => {
            // The length axis points yaw_deg clockwise from north.
            let (s, c) = yaw_deg.to_radians().sin_cos();
            let (l, w) = (length_m / 2.0, width_m / 2.0);
            ((l * s).abs() + (w * c).abs(), (l * c).abs() + (w * s).abs())
        }
    };
    let margin = SPEC_MARGIN * half_x.max(half_y).max(spec.height_m / 2.0) + spec.clearance_m;
    Bounds {
        min: Point3::new(-half_x - margin, -half_y - margin, GROUND_CLEARANCE_M),
        max: Point3::new(half_x + margin, half_y + margin, spec.height_m + margin),
    }
}

/// The volume the cameras look at: the least-squares point closest to
/// every optical axis, and a cube around it whose half-size is
/// `fraction` of the median camera distance to it. `None` when the axes
/// are (nearly) parallel, as in a nadir survey.
pub fn from_cameras(views: &[View], fraction: f64) -> Option<Bounds> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for v in views {
        let (c, d) = (v.centre(), v.forward());
        let projector = Matrix3::identity() - d * d.transpose();
        a += projector;
        b += projector * c;
    }
    let eigen = a.symmetric_eigen();
    if eigen.eigenvalues.min() < 1e-3 * views.len() as f64 {
        return None;
    }
    let centre = a.try_inverse()? * b;
    // Only cameras that look towards it count.
    let mut distances: Vec<f64> = views
        .iter()
        .filter(|v| v.forward().dot(&(centre - v.centre())) > 0.0)
        .map(|v| (centre - v.centre()).norm())
        .collect();
    if distances.is_empty() {
        return None;
    }
    distances.sort_by(f64::total_cmp);
    let half = fraction * distances[distances.len() / 2];
    let c = Point3::from(centre);
    Some(Bounds { min: c - Vector3::repeat(half), max: c + Vector3::repeat(half) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reconstruct::input::Pinhole;

    fn view_looking_at(eye: Vector3<f64>, target: Vector3<f64>) -> View {
        let camera = Pinhole { width_px: 4, height_px: 4, fx_px: 4.0, fy_px: 4.0, cx_px: 2.0, cy_px: 2.0 };
        View::looking_at(eye, target, camera)
    }

    #[test]
    fn cameras_on_an_orbit_bound_the_point_they_all_look_at() {
        let target = Vector3::new(1.0, 2.0, 3.0);
        let views: Vec<View> = (0..12)
            .map(|i| {
                let a = f64::from(i) * 30f64.to_radians();
                view_looking_at(target + Vector3::new(5.0 * a.cos(), 5.0 * a.sin(), 2.0), target)
            })
            .collect();
        let bounds = from_cameras(&views, 0.5).unwrap();
        assert!(bounds.contains(&Point3::from(target)));
        let centre = (bounds.min.coords + bounds.max.coords) / 2.0;
        assert!((centre - target).norm() < 1e-9, "{centre}");
        assert!((bounds.max.x - bounds.min.x - 29f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn parallel_cameras_have_no_common_view_point() {
        let views: Vec<View> = (0..5)
            .map(|i| view_looking_at(Vector3::new(f64::from(i), 0.0, 10.0), Vector3::new(f64::from(i), 0.0, 0.0)))
            .collect();
        assert!(from_cameras(&views, 0.5).is_none());
    }
}
