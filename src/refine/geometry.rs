//! What the cameras' layout lets the images determine, said before the
//! adjustment so that a weak result is not taken for a good one.
//!
//! Camera centres on one line (a single straight pass, a mast) still
//! triangulate the points: the baseline runs along the line. But the
//! telemetry's positions then say nothing about a turn of the whole block
//! about that line, and the images never do (a rigid turn changes no
//! reprojection), so that roll rests on the attitude priors alone, to
//! about their σ over the square root of the frame count. The refinement
//! goes on (the priors hold it) and says so, as COLMAP's and OpenSfM's
//! GPS-constrained adjustments are known to need non-collinear positions
//! to fix the frame.

use nalgebra::{Matrix3, Vector3};

/// Centres within this fraction of their extent along the line of it
/// count as collinear.
pub const COLLINEAR_FRACTION: f64 = 0.01;

/// How the centres lie, when they lie on a line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Collinear {
    /// Extent along the line, metres.
    pub length_m: f64,
    /// The farthest any centre lies off the line, metres.
    pub off_line_m: f64,
}

/// `Some` when the centres lie on one line to within
/// [`COLLINEAR_FRACTION`] of their extent; `None` for fewer than three, or
/// for centres with no extent at all (no baseline, a different fault).
pub fn collinear(centres: &[Vector3<f64>]) -> Option<Collinear> {
    if centres.len() < 3 {
        return None;
    }
    let mean: Vector3<f64> = centres.iter().sum::<Vector3<f64>>() / centres.len() as f64;
    let scatter: Matrix3<f64> = centres.iter().map(|c| (c - mean) * (c - mean).transpose()).sum();
    let eigen = scatter.symmetric_eigen();
    let largest = (0..3).max_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]))?;
    let direction: Vector3<f64> = eigen.eigenvectors.column(largest).into();
    let along: Vec<f64> = centres.iter().map(|c| (c - mean).dot(&direction)).collect();
    let length_m =
        along.iter().copied().fold(f64::NEG_INFINITY, f64::max) - along.iter().copied().fold(f64::INFINITY, f64::min);
    let off_line_m = centres.iter().zip(&along).map(|(c, a)| (c - mean - direction * *a).norm()).fold(0.0, f64::max);
    (length_m > 0.0 && off_line_m <= COLLINEAR_FRACTION * length_m).then_some(Collinear { length_m, off_line_m })
}

/// The warning for collinear centres, with the attitude prior's σ.
pub fn collinear_warning(line: &Collinear, attitude_sigma_deg: f64) -> String {
    format!(
        "the camera centres lie on one line ({:.2} m long, all within {:.3} m of it): the turn of the whole \
         capture about that line is fixed by the attitude priors alone (σ {attitude_sigma_deg}°), not by the \
         positions or the images",
        line.length_m, line.off_line_m
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centres_along_a_straight_pass_are_collinear_with_their_length_and_scatter() {
        // 5 mm up and down about the line, in a pattern that does not tilt it.
        let wobble_m = [0.005, -0.005, -0.005, 0.005];
        let centres: Vec<Vector3<f64>> =
            (0..8).map(|i| Vector3::new(2.0 * f64::from(i), f64::from(i), 30.0 + wobble_m[i as usize % 4])).collect();
        let line = collinear(&centres).expect("a straight pass");
        assert!((line.length_m - 7.0 * 5f64.sqrt()).abs() < 1e-9, "{line:?}");
        assert!((line.off_line_m - 0.005).abs() < 1e-9, "{line:?}");
        let warning = collinear_warning(&line, 1.0);
        assert!(warning.contains("one line") && warning.contains("attitude priors"), "{warning}");
    }

    #[test]
    fn an_orbit_and_a_single_spot_are_not_collinear() {
        let orbit: Vec<Vector3<f64>> = (0..12)
            .map(|i| {
                let a = f64::from(i) / 12.0 * std::f64::consts::TAU;
                Vector3::new(10.0 * a.cos(), 10.0 * a.sin(), 5.0)
            })
            .collect();
        assert_eq!(collinear(&orbit), None);
        assert_eq!(collinear(&[Vector3::new(1.0, 2.0, 3.0); 5]), None);
        // Two frames make a line of anything: not reported.
        assert_eq!(collinear(&orbit[..2]), None);
    }
}
