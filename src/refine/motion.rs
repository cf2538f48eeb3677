//! The relative motion of a verified pair: its rotation and direction of
//! travel, fitted on the pair's inliers on the essential manifold (five
//! degrees of freedom) by Levenberg–Marquardt on the robust Sampson
//! distance.
//!
//! The linear eight-point matrix that verified the pair is a poor start
//! on its own: it has three free singular values, and forcing them to an
//! essential matrix's (1, 1, 0) moves the fit by several pixels, which at
//! a 5° baseline is degrees of rotation and tens of degrees of direction.
//! Scenes dominated by one plane (a toy on a textured floor) make it
//! worse, as the linear system is then nearly degenerate. So two starts
//! are refined and the better fit kept: the eight-point decomposition
//! (Hartley and Zisserman, result 9.19, the one that puts the matches in
//! front of both cameras) and the telemetry's relative rotation with the
//! direction that best fits it (linear, given the rotation).

use nalgebra::{DMatrix, Matrix3, Matrix3x2, Rotation3, SMatrix, SVector, Unit, UnitQuaternion, Vector2, Vector3};

use super::epipolar::{eight_point, sampson_signed};

/// The motion between the two cameras of a verified pair: `x_b = R·x_a + t`
/// for a point's coordinates in camera a and camera b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// Camera b from camera a.
    pub b_from_a: UnitQuaternion<f64>,
    /// The direction of `t`: camera a's centre seen from camera b (its
    /// length is not observable from images).
    pub a_centre_in_b: Unit<Vector3<f64>>,
    /// Inliers in front of both cameras under this motion.
    pub in_front: usize,
    /// The median angle between an inlier's two rays once the rotation is
    /// undone, radians: how well the pair's baseline is seen.
    pub parallax_rad: f64,
    /// The root mean square Sampson distance of the inliers under this
    /// motion, pixels.
    pub rms_px: f64,
}

/// A pair whose rays meet at a median angle under this tells too little
/// of its direction of travel (a rotation about the camera, or a
/// baseline short against the depth), degrees.
pub const MIN_PARALLAX_DEG: f64 = 0.5;

/// A motion that fits its own inliers worse than this (root mean square
/// Sampson distance, pixels) is a wrong minimum or a wrong pair.
pub const MAX_RMS_PX: f64 = 1.5;

/// The Cauchy scale of the fit's robust loss, pixels: the inliers were
/// kept at 2 px, most are within half a pixel.
const ROBUST_PX: f64 = 1.0;

/// The motion of `a` to `b` (normalised image points, matched index by
/// index) that best explains the matches `inliers`, starting from the
/// eight-point fit and from `prior_b_from_a` (the telemetry's relative
/// rotation); `focal_px` turns distances into pixels. `None` when fewer
/// than eight inliers, when under 90 % of them lie in front of both
/// cameras under the best fit, when it fits them worse than
/// [`MAX_RMS_PX`], or when the median parallax is under
/// [`MIN_PARALLAX_DEG`] (a baseline too short to tell).
pub fn relative_motion(
    a: &[Vector2<f64>],
    b: &[Vector2<f64>],
    inliers: &[usize],
    prior_b_from_a: &UnitQuaternion<f64>,
    focal_px: f64,
) -> Option<Motion> {
    if inliers.len() < 8 {
        return None;
    }
    let matches: Vec<(Vector2<f64>, Vector2<f64>)> = inliers.iter().map(|&i| (a[i], b[i])).collect();
    let mut starts = Vec::with_capacity(2);
    if let Some(start) = decomposed(&matches) {
        starts.push(start);
    }
    if let Some(t) = direction_given(prior_b_from_a, &matches) {
        starts.push((*prior_b_from_a, t));
    }
    let scale = ROBUST_PX / focal_px;
    let (b_from_a, t, _) =
        starts.into_iter().map(|(r, t)| fitted(&matches, r, t, scale)).min_by(|x, y| x.2.total_cmp(&y.2))?;
    let in_front = matches.iter().filter(|(pa, pb)| in_front_of_both(&b_from_a, &t, pa, pb)).count();
    if in_front * 10 < matches.len() * 9 {
        return None;
    }
    let e = essential(&b_from_a, &t);
    let rms_px =
        (matches.iter().map(|(pa, pb)| sampson_signed(&e, pa, pb).powi(2)).sum::<f64>() / matches.len() as f64).sqrt()
            * focal_px;
    if rms_px > MAX_RMS_PX {
        return None;
    }
    let mut angles: Vec<f64> = matches
        .iter()
        .map(|(pa, pb)| (b_from_a * Vector3::new(pa.x, pa.y, 1.0)).angle(&Vector3::new(pb.x, pb.y, 1.0)))
        .collect();
    angles.sort_by(f64::total_cmp);
    let parallax_rad = angles[angles.len() / 2];
    (parallax_rad >= MIN_PARALLAX_DEG.to_radians()).then_some(Motion {
        b_from_a,
        a_centre_in_b: t,
        in_front,
        parallax_rad,
        rms_px,
    })
}

/// `[t]×·R`: `x_bᵀ E x_a = 0` for every match of the motion `x_b = R·x_a + t`.
pub(super) fn essential(b_from_a: &UnitQuaternion<f64>, t: &Vector3<f64>) -> Matrix3<f64> {
    t.cross_matrix() * b_from_a.to_rotation_matrix().into_inner()
}

/// The decomposition of the eight-point matrix that puts the most
/// matches in front of both cameras.
fn decomposed(matches: &[(Vector2<f64>, Vector2<f64>)]) -> Option<(UnitQuaternion<f64>, Unit<Vector3<f64>>)> {
    let e = eight_point(matches.iter().copied())?;
    let svd = DMatrix::from_column_slice(3, 3, e.as_slice()).svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut u = Matrix3::from_column_slice(u.as_slice());
    let mut v_t = Matrix3::from_column_slice(v_t.as_slice());
    // Proper rotations: E is defined up to sign, so the factors may be flipped.
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v_t.determinant() < 0.0 {
        v_t = -v_t;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let translation = Unit::new_normalize(u.column(2).into_owned());
    [u * w * v_t, u * w.transpose() * v_t]
        .into_iter()
        .map(|r| UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)))
        .flat_map(|r| [(r, translation), (r, -translation)])
        .max_by_key(|(r, t)| matches.iter().filter(|(pa, pb)| in_front_of_both(r, t, pa, pb)).count())
}

/// The direction of travel that best fits the matches under the rotation
/// `b_from_a`: `x_b · (t × R·x_a) = 0`, so `t` is orthogonal to every
/// `R·x_a × x_b` (least squares: the smallest eigenvector), signed to put
/// the matches in front.
fn direction_given(
    b_from_a: &UnitQuaternion<f64>,
    matches: &[(Vector2<f64>, Vector2<f64>)],
) -> Option<Unit<Vector3<f64>>> {
    let mut scatter = Matrix3::zeros();
    for (pa, pb) in matches {
        let m = (b_from_a * Vector3::new(pa.x, pa.y, 1.0)).cross(&Vector3::new(pb.x, pb.y, 1.0));
        scatter += m * m.transpose();
    }
    let eigen = scatter.symmetric_eigen();
    let t = Unit::try_new(eigen.eigenvectors.column(eigen.eigenvalues.imin()).into_owned(), 1e-12)?;
    let in_front =
        |t: &Unit<Vector3<f64>>| matches.iter().filter(|(pa, pb)| in_front_of_both(b_from_a, t, pa, pb)).count();
    Some(if in_front(&t) >= in_front(&-t) { t } else { -t })
}

/// Levenberg–Marquardt from `(r, t)` on `Σ ρ(sampson)`, ρ Cauchy at
/// `scale`: a left rotation step `exp(δ)·R` and a step of `t` in its
/// tangent plane. Returns the fit and its robust cost.
fn fitted(
    matches: &[(Vector2<f64>, Vector2<f64>)],
    mut r: UnitQuaternion<f64>,
    mut t: Unit<Vector3<f64>>,
    scale: f64,
) -> (UnitQuaternion<f64>, Unit<Vector3<f64>>, f64) {
    let cost_of = |r: &UnitQuaternion<f64>, t: &Unit<Vector3<f64>>| {
        let e = essential(r, t);
        matches.iter().map(|(pa, pb)| (1.0 + (sampson_signed(&e, pa, pb) / scale).powi(2)).ln()).sum::<f64>()
    };
    let step =
        |r: &UnitQuaternion<f64>, t: &Unit<Vector3<f64>>, basis: &(Vector3<f64>, Vector3<f64>), d: &SVector<f64, 5>| {
            (
                UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])) * r,
                Unit::new_normalize(t.into_inner() + basis.0 * d[3] + basis.1 * d[4]),
            )
        };
    let mut cost = cost_of(&r, &t);
    let mut lambda = 1e-3;
    for _ in 0..50 {
        let basis = tangent_basis(&t);
        let e = essential(&r, &t);
        // Forward differences: the matrix one small step along each of the
        // five parameters (the same for every match).
        let nudged: [Matrix3<f64>; 5] = std::array::from_fn(|k| {
            let (rk, tk) = step(&r, &t, &basis, &SVector::<f64, 5>::from_fn(|i, _| if i == k { 1e-7 } else { 0.0 }));
            essential(&rk, &tk)
        });
        let mut h = SMatrix::<f64, 5, 5>::zeros();
        let mut g = SVector::<f64, 5>::zeros();
        for (pa, pb) in matches {
            let residual = sampson_signed(&e, pa, pb);
            let jacobian = SVector::<f64, 5>::from_fn(|k, _| (sampson_signed(&nudged[k], pa, pb) - residual) / 1e-7);
            let weight = 1.0 / (1.0 + (residual / scale).powi(2));
            h += jacobian * jacobian.transpose() * weight;
            g += jacobian * (residual * weight);
        }
        let mut improved = false;
        while lambda < 1e8 {
            let damped = h + SMatrix::<f64, 5, 5>::from_diagonal(&h.diagonal()) * lambda;
            let Some(d) = damped.cholesky().map(|c| -c.solve(&g)) else {
                lambda *= 10.0;
                continue;
            };
            let (next_r, next_t) = step(&r, &t, &basis, &d);
            let next_cost = cost_of(&next_r, &next_t);
            if next_cost < cost {
                let converged = d.norm() < 1e-10 || cost - next_cost < 1e-12 * cost.max(1.0);
                (r, t, cost) = (next_r, next_t, next_cost);
                lambda = (lambda / 10.0).max(1e-9);
                improved = !converged;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (r, t, cost)
}

/// Two unit vectors orthogonal to `t` and to each other.
fn tangent_basis(t: &Unit<Vector3<f64>>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let first = t.cross(&helper).normalize();
    (first, t.cross(&first))
}

/// Whether the depths that best explain `λ_b·b = λ_a·R·a + t` are both positive.
fn in_front_of_both(rotation: &UnitQuaternion<f64>, t: &Vector3<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> bool {
    let ra = rotation * Vector3::new(a.x, a.y, 1.0);
    let rb = Vector3::new(b.x, b.y, 1.0);
    // Columns [R·a, −b]: [λ_a, λ_b] solves the 3 × 2 system in least squares.
    let m = Matrix3x2::from_columns(&[ra, -rb]);
    let normal = m.transpose() * m;
    match normal.try_inverse() {
        Some(inverse) => {
            let depths = inverse * (m.transpose() * -t);
            depths.x > 0.0 && depths.y > 0.0
        }
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// Matches of random points ahead of camera a seen by camera b, with
    /// `noise` (normalised units) on every coordinate; `depth_m` spans the
    /// points' depths (a narrow span is nearly a plane).
    fn matches_under(
        b_from_a: &UnitQuaternion<f64>,
        t: &Vector3<f64>,
        depth_m: (f64, f64),
        noise: f64,
        seed: u64,
    ) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let mut rng = SplitMix64::new(seed);
        let mut jitter = || (rng.uniform() * 2.0 - 1.0) * noise;
        let mut rng = SplitMix64::new(seed + 1000);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for _ in 0..150 {
            let p = Vector3::new(
                rng.uniform() * 4.0 - 2.0,
                rng.uniform() * 3.0 - 1.5,
                depth_m.0 + rng.uniform() * (depth_m.1 - depth_m.0),
            );
            let q = b_from_a * p + t;
            a.push(Vector2::new(p.x / p.z + jitter(), p.y / p.z + jitter()));
            b.push(Vector2::new(q.x / q.z + jitter(), q.y / q.z + jitter()));
        }
        (a, b)
    }

    #[test]
    fn the_relative_motion_of_a_verified_pair_is_its_rotation_and_direction_of_travel() {
        for (k, (euler, t)) in [
            ((0.02, -0.15, 0.01), Vector3::new(1.0, 0.1, 0.05)),
            ((-0.3, 0.05, 0.2), Vector3::new(-0.2, 0.8, -0.4)),
            ((0.0, 0.4, 0.0), Vector3::new(0.3, 0.0, 1.0)),
        ]
        .into_iter()
        .enumerate()
        {
            let b_from_a = UnitQuaternion::from_euler_angles(euler.0, euler.1, euler.2);
            let (a, b) = matches_under(&b_from_a, &t, (6.0, 10.0), 0.0, k as u64);
            let all: Vec<usize> = (0..a.len()).collect();
            // A prior 2° off: the images decide.
            let prior = UnitQuaternion::from_euler_angles(0.02, -0.02, 0.02) * b_from_a;
            let motion = relative_motion(&a, &b, &all, &prior, 500.0).expect("a motion");
            assert!(
                motion.b_from_a.angle_to(&b_from_a) < 1e-6,
                "rotation off by {} rad",
                motion.b_from_a.angle_to(&b_from_a)
            );
            let direction_error = motion.a_centre_in_b.angle(&t);
            assert!(direction_error < 1e-6, "direction off by {direction_error} rad");
            assert_eq!(motion.in_front, a.len());
            assert!(motion.rms_px < 1e-6);
        }
    }

    #[test]
    fn a_short_baseline_over_a_nearly_flat_scene_still_gives_its_motion_to_a_tenth_of_a_degree() {
        // 5° of orbit at 3 m over points within 20 cm of one depth, half a
        // pixel of noise at 500 px: the case the eight-point matrix alone
        // gets degrees wrong.
        let b_from_a = UnitQuaternion::from_euler_angles(0.0, 0.087, 0.0);
        let t = Vector3::new(-0.26, 0.0, 0.01);
        let (a, b) = matches_under(&b_from_a, &t, (2.9, 3.1), 0.5 / 500.0, 7);
        let all: Vec<usize> = (0..a.len()).collect();
        let prior = UnitQuaternion::from_euler_angles(-0.015, 0.02, 0.01) * b_from_a;
        let motion = relative_motion(&a, &b, &all, &prior, 500.0).expect("a motion");
        let rotation_deg = motion.b_from_a.angle_to(&b_from_a).to_degrees();
        let direction_deg = motion.a_centre_in_b.angle(&t).to_degrees();
        assert!(rotation_deg < 0.1, "rotation off by {rotation_deg}°");
        assert!(direction_deg < 3.0, "direction off by {direction_deg}°");
        assert!(motion.rms_px < 0.6, "{} px", motion.rms_px);
    }

    #[test]
    fn a_pair_with_no_baseline_yields_no_motion() {
        // A rotation about the camera and a step of 2 mm at 6–10 m: the
        // direction of travel cannot be told.
        let b_from_a = UnitQuaternion::from_euler_angles(0.01, 0.05, 0.0);
        for (seed, t) in [(4, Vector3::zeros()), (5, Vector3::new(0.002, 0.0, 0.0))] {
            let (a, b) = matches_under(&b_from_a, &t, (6.0, 10.0), 0.0, seed);
            let all: Vec<usize> = (0..a.len()).collect();
            assert_eq!(relative_motion(&a, &b, &all, &b_from_a, 500.0), None);
        }
    }
}
