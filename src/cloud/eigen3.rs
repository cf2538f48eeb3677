//! The eigenvalues of a symmetric 3 × 3 matrix and the eigenvector of its
//! smallest one, in closed form: what every local plane fit needs (the
//! normal and the residual of a neighbourhood's covariance).
//!
//! A comparison fits millions of such planes, and a general iterative
//! solver (nalgebra's `SymmetricEigen`: tridiagonalisation, then implicit
//! QR sweeps, all three eigenvectors) was a fifth of the plane fit's time.
//! Here, as in PCL's `eigen33` and Open3D's `FastEigen3x3` for normal
//! estimation: the matrix is scaled to unit largest entry, its eigenvalues
//! come from the trigonometric solution of the characteristic cubic
//! (Smith 1961), and the eigenvector of the smallest is the largest cross
//! product of two rows of A − λ₀ I (those rows span the plane orthogonal to
//! it). That vector is accurate to about ε / (λ₁ − λ₀) relative to the
//! largest eigenvalue, so where λ₀ and λ₁ nearly coincide (the points lie
//! on a line, or A is almost a multiple of the identity) and the normal is
//! ill-conditioned anyway, the iterative solver answers instead. λ₀ is
//! then taken as the Rayleigh quotient of that vector, which is accurate to
//! ε of the largest eigenvalue even when λ₀ is tiny (a flat patch).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// The eigen-decomposition a plane fit uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallestEigen {
    /// The eigenvalues, ascending.
    pub eigenvalues: [f64; 3],
    /// A unit eigenvector of the smallest eigenvalue (its sign is arbitrary).
    pub vector: Vector3<f64>,
}

/// Below this squared norm of the best row cross product (of the scaled
/// matrix, whose entries are at most 1) the smallest eigenvalue is taken
/// as nearly repeated and the iterative solver answers: the cross product's
/// norm is about (λ₁ − λ₀)(λ₂ − λ₀), so this is λ₁ − λ₀ below ~10⁻⁴ of λ₂.
const NEARLY_REPEATED: f64 = 1e-8;

/// The eigenvalues of the symmetric `a` (only its lower triangle is read)
/// and a unit eigenvector of the smallest; `None` when `a` has a
/// non-finite entry.
pub fn smallest_eigen(a: &Matrix3<f64>) -> Option<SmallestEigen> {
    let a = symmetric_from_lower(a);
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if scale == 0.0 {
        return Some(SmallestEigen { eigenvalues: [0.0; 3], vector: Vector3::x() });
    }
    let m = a / scale;
    closed_form(&m)
        .or_else(|| iterative(&m))
        .map(|found| SmallestEigen { eigenvalues: found.eigenvalues.map(|v| v * scale), vector: found.vector })
}

fn symmetric_from_lower(a: &Matrix3<f64>) -> Matrix3<f64> {
    Matrix3::new(a.m11, a.m21, a.m31, a.m21, a.m22, a.m32, a.m31, a.m32, a.m33)
}

/// The closed form on a matrix scaled to unit largest entry; `None` where
/// the smallest eigenvalue is nearly repeated.
fn closed_form(m: &Matrix3<f64>) -> Option<SmallestEigen> {
    let q = m.trace() / 3.0;
    let b = m - Matrix3::identity() * q;
    let off = b.m12 * b.m12 + b.m13 * b.m13 + b.m23 * b.m23;
    let p = ((b.m11 * b.m11 + b.m22 * b.m22 + b.m33 * b.m33 + 2.0 * off) / 6.0).sqrt();
    if p.is_nan() || p <= 0.0 {
        return None;
    }
    // The eigenvalues are q + 2p cos(φ + 2πj/3) with cos 3φ = det(B/p)/2.
    let half_det = ((b / p).determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = half_det.acos() / 3.0;
    let largest = q + 2.0 * p * phi.cos();
    let smallest = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let middle = 3.0 * q - largest - smallest;

    let shifted = m - Matrix3::identity() * smallest;
    let rows = [shifted.row(0).transpose(), shifted.row(1).transpose(), shifted.row(2).transpose()];
    let crosses = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])];
    let best = crosses.iter().max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    if best.norm_squared() < NEARLY_REPEATED {
        return None;
    }
    let vector = best.normalize();
    let rayleigh = vector.dot(&(m * vector));
    let mut eigenvalues = [rayleigh.min(middle), middle, largest];
    eigenvalues.sort_by(f64::total_cmp);
    Some(SmallestEigen { eigenvalues, vector })
}

fn iterative(m: &Matrix3<f64>) -> Option<SmallestEigen> {
    let eigen = SymmetricEigen::new(*m);
    let (smallest, _) = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .fold((0, f64::INFINITY), |best, (i, &v)| if v < best.1 { (i, v) } else { best });
    let vector = eigen.eigenvectors.column(smallest).try_normalize(1e-300)?;
    let mut eigenvalues = [eigen.eigenvalues[0], eigen.eigenvalues[1], eigen.eigenvalues[2]];
    eigenvalues.sort_by(f64::total_cmp);
    Some(SmallestEigen { eigenvalues, vector })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    /// R diag(λ) Rᵀ for a rotation about `axis` by `angle`.
    fn with_eigenvalues(lambda: [f64; 3], axis: Vector3<f64>, angle: f64) -> (Matrix3<f64>, Rotation3<f64>) {
        let r = Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle);
        (r.matrix() * Matrix3::from_diagonal(&Vector3::from(lambda)) * r.matrix().transpose(), r)
    }

    /// The sine of the angle between two unit vectors' lines (acos of the
    /// dot product cannot resolve angles below ~1e-8).
    fn angle_between_lines_rad(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.cross(b).norm()
    }

    #[test]
    fn a_plane_like_covariance_gives_its_normal_and_eigenvalues_to_near_machine_precision() {
        let mut rng = crate::rng::SplitMix64::new(11);
        for _ in 0..2_000 {
            let flat = 0.1 * 10f64.powf(-12.0 * rng.uniform());
            let lambda = [flat, 0.2 + rng.uniform(), 1.5 + rng.uniform()];
            let axis = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian());
            let (a, r) = with_eigenvalues(lambda, axis, 6.0 * rng.uniform());
            let a = a * 1e-4;
            let found = smallest_eigen(&a).unwrap();
            let normal = r * Vector3::x();
            assert!(angle_between_lines_rad(&found.vector, &normal) < 1e-12, "{found:?} {normal}");
            assert!((found.vector.norm() - 1.0).abs() < 1e-14);
            for (got, want) in found.eigenvalues.iter().zip(lambda) {
                assert!((got - want * 1e-4).abs() < 1e-4 * 1e-14, "{:?} vs {lambda:?}", found.eigenvalues);
            }
        }
    }

    #[test]
    fn it_agrees_with_the_iterative_solver_on_random_covariances() {
        let mut rng = crate::rng::SplitMix64::new(5);
        for _ in 0..2_000 {
            let points: Vec<Vector3<f64>> = (0..12)
                .map(|_| Vector3::new(rng.gaussian(), rng.gaussian() * 0.5, rng.gaussian() * 0.01 * rng.uniform()))
                .collect();
            let a = points.iter().map(|p| p * p.transpose()).sum::<Matrix3<f64>>();
            let found = smallest_eigen(&a).unwrap();
            let reference = iterative(&a).unwrap();
            for (x, y) in found.eigenvalues.iter().zip(&reference.eigenvalues) {
                assert!((x - y).abs() <= 1e-12 * reference.eigenvalues[2], "{found:?} {reference:?}");
            }
            assert!(angle_between_lines_rad(&found.vector, &reference.vector) < 1e-9, "{found:?} {reference:?}");
        }
    }

    #[test]
    fn repeated_smallest_eigenvalues_still_give_an_eigenvector() {
        // Points on a line (two zero eigenvalues), an isotropic blob (all
        // three equal) and the zero matrix: any unit vector of the smallest
        // eigenspace is right, and one must come back.
        let line = with_eigenvalues([0.0, 0.0, 2.0], Vector3::new(1.0, 2.0, 3.0), 0.7).0;
        let blob = Matrix3::identity() * 3.0;
        for a in [line, blob, Matrix3::zeros()] {
            let found = smallest_eigen(&a).unwrap();
            let residual = a * found.vector - found.vector * found.eigenvalues[0];
            assert!(residual.norm() < 1e-12 && (found.vector.norm() - 1.0).abs() < 1e-12, "{a} {found:?}");
        }
    }

    #[test]
    fn a_non_finite_entry_gives_none() {
        let mut a = Matrix3::identity();
        a.m23 = f64::NAN;
        a.m32 = f64::NAN;
        assert!(smallest_eigen(&a).is_none());
        assert!(smallest_eigen(&(Matrix3::identity() * f64::INFINITY)).is_none());
    }

    #[test]
    fn only_the_lower_triangle_is_read() {
        let (a, _) = with_eigenvalues([0.1, 0.5, 2.0], Vector3::new(0.3, -1.0, 0.2), 1.1);
        let mut lower = a;
        lower.m12 = 99.0;
        lower.m13 = -7.0;
        lower.m23 = 1e6;
        assert_eq!(smallest_eigen(&lower), smallest_eigen(&a));
    }
}
