//! Umeyama's closed-form least-squares similarity between corresponding
//! point sets (S. Umeyama, "Least-squares estimation of transformation
//! parameters between two point patterns", IEEE TPAMI 13(4), 1991), with
//! per-pair weights so a robust kernel can be applied (IRLS).
//!
//! Minimises Σ wᵢ ‖yᵢ − (c R xᵢ + t)‖² over rotation R, translation t and
//! (optionally) scale c, x = source (current), y = target (reference).

use nalgebra::{Matrix3, Point3, Rotation3, Similarity3, Translation3, UnitQuaternion, Vector3};

/// The weighted similarity `target_from_source`, or `None` when the data
/// cannot determine it (fewer than three pairs, zero total weight, or all
/// source points coincident).
pub fn umeyama(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    weights: &[f64],
    with_scale: bool,
) -> Option<Similarity3<f64>> {
    if source.len() != target.len() || source.len() != weights.len() || source.len() < 3 {
        return None;
    }
    let total: f64 = weights.iter().sum();
    if !(total > 0.0 && total.is_finite()) {
        return None;
    }
    // Eq. (34), (35): the (weighted) means μx, μy.
    let mean = |points: &[Point3<f64>]| -> Vector3<f64> {
        points.iter().zip(weights).map(|(p, w)| p.coords * *w).sum::<Vector3<f64>>() / total
    };
    let (mu_x, mu_y) = (mean(source), mean(target));
    // Eq. (36): σx² = Σ w ‖xᵢ − μx‖² / Σ w;  eq. (38): Σxy = Σ w (yᵢ − μy)(xᵢ − μx)ᵀ / Σ w.
    let mut sigma_x2 = 0.0;
    let mut sigma_xy = Matrix3::zeros();
    for ((x, y), w) in source.iter().zip(target).zip(weights) {
        let (dx, dy) = (x.coords - mu_x, y.coords - mu_y);
        sigma_x2 += w * dx.norm_squared();
        sigma_xy += (dy * dx.transpose()) * *w;
    }
    sigma_x2 /= total;
    sigma_xy /= total;
    if sigma_x2.is_nan() || sigma_x2 <= 0.0 {
        return None;
    }
    // Eq. (39)–(40): Σxy = U D Vᵀ; S = diag(1, 1, −1) when det U det V < 0; R = U S Vᵀ.
    let svd = sigma_xy.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut s = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        // The smallest singular value is last in nalgebra's SVD only after
        // sorting; flip the sign on the smallest one explicitly.
        let smallest = svd.singular_values.imin();
        s[smallest] = -1.0;
    }
    let rotation = u * Matrix3::from_diagonal(&s) * v_t;
    // Eq. (42): c = tr(D S) / σx².
    let scale = if with_scale { svd.singular_values.dot(&s) / sigma_x2 } else { 1.0 };
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    // Eq. (41): t = μy − c R μx.
    let translation = mu_y - scale * rotation * mu_x;
    // U S Vᵀ is orthonormal already; the closed-form conversion is exact
    // (nalgebra's iterative `from_matrix` may not terminate on 180° turns).
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    Some(Similarity3::from_parts(Translation3::from(translation), rotation, scale))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::Rng;

    #[test]
    fn an_exact_similarity_is_recovered_to_machine_precision() {
        let mut rng = Rng(1);
        let source: Vec<Point3<f64>> = (0..50).map(|_| Point3::from(rng.gaussian_vector(3.0))).collect();
        let truth = Similarity3::from_parts(
            Translation3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_euler_angles(2.5, -0.4, 1.2),
            1.05,
        );
        let target: Vec<Point3<f64>> = source.iter().map(|p| truth * p).collect();
        let found = umeyama(&source, &target, &vec![1.0; 50], true).unwrap();
        assert!((found.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-10);
        let rigid = umeyama(&source, &target, &vec![1.0; 50], false).unwrap();
        assert_eq!(rigid.scaling(), 1.0);
        assert!(rigid.isometry.rotation.angle_to(&truth.isometry.rotation) < 1e-10);
    }

    #[test]
    fn zero_weights_exclude_pairs_and_a_reflection_is_never_returned() {
        let mut rng = Rng(2);
        let source: Vec<Point3<f64>> = (0..40).map(|_| Point3::from(rng.gaussian_vector(1.0))).collect();
        let mut target = source.clone();
        target[0] = Point3::new(100.0, 100.0, 100.0);
        let mut weights = vec![1.0; 40];
        weights[0] = 0.0;
        let found = umeyama(&source, &target, &weights, true).unwrap();
        assert!((found.to_homogeneous() - nalgebra::Matrix4::identity()).norm() < 1e-10);
        // A mirrored target: the best proper rotation, det = +1.
        let mirrored: Vec<Point3<f64>> = source.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
        let found = umeyama(&source, &mirrored, &vec![1.0; 40], true).unwrap();
        assert!((found.isometry.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_give_none() {
        let p = Point3::new(1.0, 2.0, 3.0);
        assert!(umeyama(&[p; 5], &[p; 5], &[1.0; 5], true).is_none());
        assert!(umeyama(&[p; 2], &[p; 2], &[1.0; 2], true).is_none());
        let source = [Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        assert!(umeyama(&source, &source, &[0.0; 3], true).is_none());
    }
}
