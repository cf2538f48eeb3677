//! The camera intrinsics the bundle adjustment may refine (`--intrinsics`):
//! one correction shared by every frame, since one camera flew the capture,
//! on top of the prior's pinhole model of the undistorted frames.
//!
//! A point at normalised camera coordinates p = (x/z, y/z) is seen at
//! q = (1 + s)·p·(1 + k1·r² + k2·r⁴) + δc in the prior's normalised image
//! coordinates (r = |p|), i.e. at pixel f ⊙ q + c of the undistorted frame
//! the refinement works on: s scales the focal length, k1 and k2 are the
//! radial distortion the prior's undistortion left in, and δc shifts the
//! principal point in units of the focal length (so one correction serves
//! frames read at any scale). `focal` refines s; `full` all five.
//!
//! Written back (`corrected_opencv`), the correction becomes OPENCV
//! intrinsics of the original images: f' = f·(1 + s), c' = c + f ⊙ δc, and
//! the distortion of the composed model (the prior's distortion after the
//! correction) refitted to k1, k2, p1, p2 by linear least squares over the
//! image. That refit is exact when the prior had no distortion; otherwise
//! its largest error over the image is reported.

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use serde::Serialize;

use crate::reconstruct::input::{Distortion, Intrinsics, Pinhole};

/// Which intrinsics are refined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum IntrinsicsMode {
    /// Only poses and points: the intrinsics are taken as calibrated.
    #[default]
    Fixed,
    /// The focal length (fx and fy scaled together).
    Focal,
    /// Focal length, principal point and radial distortion (k1, k2).
    Full,
}

impl IntrinsicsMode {
    /// How many of [`Correction`]'s parameters are refined (the first ones,
    /// in the order of [`Correction::parameters`]).
    pub fn unknowns(self) -> usize {
        match self {
            IntrinsicsMode::Fixed => 0,
            IntrinsicsMode::Focal => 1,
            IntrinsicsMode::Full => PARAMETERS,
        }
    }
}

/// Parameters of a correction: s, k1, k2, δcx, δcy.
pub const PARAMETERS: usize = 5;

/// One standard deviation of the weak prior that keeps each parameter
/// near zero where the images say little about it (s, k1, k2, δcx, δcy):
/// wide enough not to pull on a correction the images do determine.
const PRIOR_SIGMA: [f64; PARAMETERS] = [0.2, 0.5, 0.5, 0.05, 0.05];

/// The correction to the prior's intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Correction {
    /// Focal length scale minus one (s).
    pub focal_scale: f64,
    /// Radial distortion, r² (k1).
    pub k1: f64,
    /// Radial distortion, r⁴ (k2).
    pub k2: f64,
    /// Principal point shift, in focal lengths (δcx, δcy).
    pub principal_shift: [f64; 2],
}

impl Correction {
    /// s, k1, k2, δcx, δcy.
    pub fn parameters(&self) -> [f64; PARAMETERS] {
        [self.focal_scale, self.k1, self.k2, self.principal_shift[0], self.principal_shift[1]]
    }

    /// This correction with `step` added to its first `step.len()` parameters.
    pub fn stepped(&self, step: &[f64]) -> Correction {
        let mut v = self.parameters();
        for (value, d) in v.iter_mut().zip(step) {
            *value += d;
        }
        Correction { focal_scale: v[0], k1: v[1], k2: v[2], principal_shift: [v[3], v[4]] }
    }

    /// Where a point at normalised camera coordinates `p` is seen, in the
    /// prior's normalised image coordinates.
    pub fn apply(&self, p: &Vector2<f64>) -> Vector2<f64> {
        let r2 = p.norm_squared();
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        p * ((1.0 + self.focal_scale) * radial) + Vector2::from(self.principal_shift)
    }

    /// ∂q/∂p of [`Correction::apply`].
    pub fn jacobian_point(&self, p: &Vector2<f64>) -> Matrix2<f64> {
        let r2 = p.norm_squared();
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        let d_radial = 2.0 * self.k1 + 4.0 * self.k2 * r2;
        (Matrix2::identity() * radial + p * p.transpose() * d_radial) * (1.0 + self.focal_scale)
    }

    /// ∂q/∂(s, k1, k2, δcx, δcy) of [`Correction::apply`].
    pub fn jacobian_parameters(&self, p: &Vector2<f64>) -> nalgebra::Matrix2x5<f64> {
        let r2 = p.norm_squared();
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        let scale = 1.0 + self.focal_scale;
        let mut j = nalgebra::Matrix2x5::zeros();
        j.set_column(0, &(p * radial));
        j.set_column(1, &(p * (scale * r2)));
        j.set_column(2, &(p * (scale * r2 * r2)));
        j[(0, 3)] = 1.0;
        j[(1, 4)] = 1.0;
        j
    }

    /// The normalised camera coordinates seen at `q` (the inverse of
    /// [`Correction::apply`], by Newton's method); `None` where it does not
    /// converge (far outside the field the correction was fitted on).
    pub fn invert(&self, q: &Vector2<f64>) -> Option<Vector2<f64>> {
        let mut p = (q - Vector2::from(self.principal_shift)) / (1.0 + self.focal_scale);
        for _ in 0..20 {
            let error = self.apply(&p) - q;
            if error.norm() < 1e-12 {
                return Some(p);
            }
            p -= self.jacobian_point(&p).try_inverse()? * error;
        }
        ((self.apply(&p) - q).norm() < 1e-9).then_some(p)
    }

    /// The weak prior's whitened residuals, the first `n` parameters.
    pub fn prior_residuals(&self, n: usize) -> impl Iterator<Item = f64> {
        self.parameters().into_iter().zip(PRIOR_SIGMA).take(n).map(|(v, s)| v / s)
    }

    /// The weak prior's information (1/σ) of parameter `k`.
    pub fn prior_information(k: usize) -> f64 {
        1.0 / PRIOR_SIGMA[k]
    }
}

/// `prior` (one image's or the file's OPENCV intrinsics, in its pixels)
/// with `correction` applied, and the largest error of the refitted
/// distortion over the image, pixels.
pub(crate) fn corrected_opencv(prior: &Intrinsics, correction: &Correction) -> (Intrinsics, f64) {
    let scale = 1.0 + correction.focal_scale;
    let [dx, dy] = correction.principal_shift;
    let p = &prior.camera;
    let camera = Pinhole {
        fx_px: p.fx_px * scale,
        fy_px: p.fy_px * scale,
        cx_px: p.cx_px + p.fx_px * dx,
        cy_px: p.cy_px + p.fy_px * dy,
        ..*p
    };
    // The composed distortion D'(p) = (D_prior(q(p)) − δc) / (1 + s), sampled
    // over the corrected camera's field; D'(p) − p is linear in (k1, k2, p1, p2).
    let composed = |p: &Vector2<f64>| {
        let q = correction.apply(p);
        let (x, y) = prior.distortion.apply(q.x, q.y);
        (Vector2::new(x, y) - Vector2::new(dx, dy)) / scale
    };
    let basis = |p: &Vector2<f64>| {
        let r2 = p.norm_squared();
        let (x, y) = (p.x, p.y);
        nalgebra::Matrix2x4::new(
            x * r2,
            x * r2 * r2,
            2.0 * x * y,
            r2 + 2.0 * x * x,
            y * r2,
            y * r2 * r2,
            r2 + 2.0 * y * y,
            2.0 * x * y,
        )
    };
    let (width_px, height_px) = (f64::from(camera.width_px), f64::from(camera.height_px));
    let samples: Vec<Vector2<f64>> = (0..=16)
        .flat_map(|i| (0..=12).map(move |j| (f64::from(i) / 16.0 * width_px, f64::from(j) / 12.0 * height_px)))
        .map(|(u, v)| camera.ray(u, v).xy())
        .collect();
    let mut normal = Matrix4::<f64>::zeros();
    let mut rhs = Vector4::<f64>::zeros();
    for p in &samples {
        let a = basis(p);
        normal += a.transpose() * a;
        rhs += a.transpose() * (composed(p) - p);
    }
    let Some(coefficients) = normal.cholesky().map(|c| c.solve(&rhs)) else {
        return (Intrinsics { camera, distortion: prior.distortion }, f64::INFINITY);
    };
    // A coefficient of 1e-12 moves no pixel: what the fit leaves of a map
    // with no distortion (a focal-only correction of an undistorted camera
    // composes to p·(1 + s)/(1 + s), exact but for rounding) is written as
    // none, not as 2e-16.
    let coefficients = coefficients.map(|c| if c.abs() < 1e-12 { 0.0 } else { c });
    let distortion = Distortion { k1: coefficients[0], k2: coefficients[1], p1: coefficients[2], p2: coefficients[3] };
    let fit_error_px = samples
        .iter()
        .map(|p| {
            let e = basis(p) * coefficients + p - composed(p);
            (e.x * camera.fx_px).hypot(e.y * camera.fy_px)
        })
        .fold(0.0, f64::max);
    (Intrinsics { camera, distortion }, fit_error_px)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FULL: Correction = Correction { focal_scale: 0.03, k1: -0.08, k2: 0.02, principal_shift: [0.004, -0.006] };

    #[test]
    fn the_jacobians_match_finite_differences() {
        let p = Vector2::new(0.31, -0.22);
        let h = 1e-7;
        let jp = FULL.jacobian_point(&p);
        for k in 0..2 {
            let mut d = Vector2::zeros();
            d[k] = h;
            let numeric = (FULL.apply(&(p + d)) - FULL.apply(&(p - d))) / (2.0 * h);
            assert!((numeric - jp.column(k)).norm() < 1e-6, "∂q/∂p column {k}");
        }
        let jk = FULL.jacobian_parameters(&p);
        for k in 0..PARAMETERS {
            let mut step = [0.0; PARAMETERS];
            step[k] = h;
            let plus = FULL.stepped(&step).apply(&p);
            step[k] = -h;
            let numeric = (plus - FULL.stepped(&step).apply(&p)) / (2.0 * h);
            assert!((numeric - jk.column(k)).norm() < 1e-6, "∂q/∂parameter {k}");
        }
    }

    #[test]
    fn invert_undoes_apply_across_the_field() {
        for (x, y) in [(0.0, 0.0), (0.4, 0.3), (-0.5, 0.35), (0.2, -0.45)] {
            let p = Vector2::new(x, y);
            let back = FULL.invert(&FULL.apply(&p)).unwrap();
            assert!((back - p).norm() < 1e-10, "{p} → {back}");
        }
    }

    #[test]
    fn without_prior_distortion_the_written_intrinsics_reproduce_the_correction_exactly() {
        let camera = Pinhole { width_px: 640, height_px: 480, fx_px: 500.0, fy_px: 502.0, cx_px: 320.0, cy_px: 240.0 };
        let prior = Intrinsics { camera, distortion: Distortion::default() };
        let (written, fit_error_px) = corrected_opencv(&prior, &FULL);
        assert!(fit_error_px < 1e-9, "{fit_error_px}");
        let w = written.camera;
        assert!((w.fx_px - 515.0).abs() < 1e-9 && (w.cx_px - 322.0).abs() < 1e-9, "{written:?}");
        assert!((written.distortion.k1 + 0.08).abs() < 1e-9 && (written.distortion.k2 - 0.02).abs() < 1e-9);
        assert!(written.distortion.p1.abs() < 1e-12 && written.distortion.p2.abs() < 1e-12);
        // A raw pixel through the written model equals the correction's.
        let p = Vector2::new(0.25, -0.2);
        let q = FULL.apply(&p);
        let ours = (camera.fx_px * q.x + camera.cx_px, camera.fy_px * q.y + camera.cy_px);
        let (x, y) = written.distortion.apply(p.x, p.y);
        let theirs = (w.fx_px * x + w.cx_px, w.fy_px * y + w.cy_px);
        assert!((ours.0 - theirs.0).abs() < 1e-9 && (ours.1 - theirs.1).abs() < 1e-9, "{ours:?} vs {theirs:?}");
    }

    #[test]
    fn a_focal_only_correction_of_an_undistorted_camera_writes_no_distortion_at_all() {
        let camera = Pinhole { width_px: 320, height_px: 240, fx_px: 249.6, fy_px: 249.6, cx_px: 160.0, cy_px: 120.0 };
        let prior = Intrinsics { camera, distortion: Distortion::default() };
        for focal_scale in [-0.0384, -0.0333, 0.017, 0.05] {
            let (written, _) = corrected_opencv(&prior, &Correction { focal_scale, ..Correction::default() });
            assert_eq!(written.distortion, Distortion::default(), "focal scale {focal_scale}");
        }
    }

    #[test]
    fn with_prior_distortion_the_refit_stays_within_a_tenth_of_a_pixel() {
        let distortion = Distortion { k1: -0.12, k2: 0.03, p1: 0.001, p2: -0.0005 };
        let camera =
            Pinhole { width_px: 1920, height_px: 1080, fx_px: 1000.0, fy_px: 1000.0, cx_px: 960.0, cy_px: 540.0 };
        let focal_only = Correction { focal_scale: 0.02, ..Correction::default() };
        let (written, fit_error_px) = corrected_opencv(&Intrinsics { camera, distortion }, &focal_only);
        assert!(fit_error_px < 0.1, "{fit_error_px} px");
        assert!((written.camera.fx_px - 1020.0).abs() < 1e-9);
        // A wider focal sees the same lens distortion over a smaller normalised field.
        assert!(written.distortion.k1 < 0.0 && (written.distortion.k1 - distortion.k1 * 1.02f64.powi(2)).abs() < 0.01);
    }
}
