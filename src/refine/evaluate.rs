//! Poses against a known truth (the simulator's): camera-centre and
//! attitude errors at the 95th percentile, as they are and after the
//! similarity that best maps the estimated centres onto the true ones.
//!
//! The second figure is what the images can determine: the priors alone
//! fix the frame, so a shared GNSS bias (or the average of the prior
//! noise) stays in every estimate and no image-based refinement can see
//! it.

use nalgebra::{Isometry3, Point3, Similarity3};

use crate::registration::umeyama::umeyama;

/// Errors at the 95th percentile.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PoseErrors {
    /// Camera centres, metres.
    pub centre_p95_m: f64,
    /// Attitude (angle of the rotation between estimate and truth), degrees.
    pub attitude_p95_deg: f64,
}

/// Both figures, and the similarity between them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseComparison {
    /// As estimated, in the georeferenced frame.
    pub absolute: PoseErrors,
    /// After `truth_from_estimate`.
    pub aligned: PoseErrors,
    /// The least-squares similarity from estimated to true centres.
    pub truth_from_estimate: Similarity3<f64>,
}

/// Compares camera-from-world poses with the truth (same order and
/// length); `None` for fewer than three.
pub fn compare_poses(estimated: &[Isometry3<f64>], truth: &[Isometry3<f64>]) -> Option<PoseComparison> {
    let centre = |p: &Isometry3<f64>| Point3::from(p.inverse().translation.vector);
    let (from, to): (Vec<Point3<f64>>, Vec<Point3<f64>>) =
        estimated.iter().zip(truth).map(|(e, t)| (centre(e), centre(t))).unzip();
    let truth_from_estimate = umeyama(&from, &to, &vec![1.0; from.len()], true)?;
    let errors = |transform: &Similarity3<f64>| {
        let mut centres = Vec::new();
        let mut attitudes = Vec::new();
        for (e, t) in estimated.iter().zip(truth) {
            let world_from_camera = e.inverse();
            let moved_centre = transform * Point3::from(world_from_camera.translation.vector);
            centres.push((moved_centre - centre(t)).norm());
            let moved_rotation = transform.isometry.rotation * world_from_camera.rotation;
            attitudes.push((moved_rotation * t.inverse().rotation.inverse()).angle().to_degrees());
        }
        PoseErrors { centre_p95_m: p95(centres), attitude_p95_deg: p95(attitudes) }
    };
    Some(PoseComparison {
        absolute: errors(&Similarity3::identity()),
        aligned: errors(&truth_from_estimate),
        truth_from_estimate,
    })
}

fn p95(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    super::percentile(&values, 0.95)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn a_rig_moved_as_a_whole_has_absolute_errors_and_none_once_aligned() {
        let truth: Vec<Isometry3<f64>> = (0..10)
            .map(|i| {
                let a = f64::from(i) * 0.6;
                Isometry3::from_parts(
                    Translation3::new(10.0 * a.cos(), 10.0 * a.sin(), f64::from(i % 3)),
                    UnitQuaternion::from_euler_angles(0.1 * a, 0.2, a),
                )
                .inverse()
            })
            .collect();
        let shift =
            Isometry3::from_parts(Translation3::new(0.3, -0.2, 0.1), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01));
        // Moving every world_from_camera by `shift`: camera_from_world · shift⁻¹.
        let moved: Vec<Isometry3<f64>> = truth.iter().map(|t| t * shift.inverse()).collect();
        let c = compare_poses(&moved, &truth).unwrap();
        assert!(c.absolute.centre_p95_m > 0.2 && c.absolute.attitude_p95_deg > 0.5, "{:?}", c.absolute);
        assert!(c.aligned.centre_p95_m < 1e-9 && c.aligned.attitude_p95_deg < 1e-6, "{:?}", c.aligned);
    }
}
