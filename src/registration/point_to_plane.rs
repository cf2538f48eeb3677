//! One Gauss–Newton step of weighted point-to-plane ICP (Chen & Medioni,
//! "Object modelling by registration of multiple range images", 1992;
//! linearised as in Low, "Linear least-squares optimization for
//! point-to-plane ICP surface registration", TR04-004, UNC 2004), extended
//! with a scale increment.
//!
//! For a moved source point p (centred coordinates), its reference match q
//! and the reference normal n, the residual is r = (p − q)·n. A small
//! similarity (ω, δ, σ) moves p to (1 + σ) p + ω × p + δ, so r changes by
//! ω·(p × n) + δ·n + σ (p·n): with Jᵢ = [pᵢ × nᵢ; nᵢ; pᵢ·nᵢ] the step solves
//! (Σ wᵢ Jᵢ Jᵢᵀ) ξ = −Σ wᵢ Jᵢ rᵢ. Without scale, σ is pinned at zero.
//!
//! Plane distances ignore where along the surface two independent samplings
//! put their points, which is what biases point-to-point scale by a few
//! tenths of a percent; refining scale here removes that bias. A tiny
//! Levenberg damping keeps directions the data cannot see (sliding along a
//! plane, or scale against translation for a single plane) at zero instead
//! of failing.

use nalgebra::{Point3, SMatrix, SVector, Similarity3, Translation3, UnitQuaternion, Vector3};

/// The increment `moved_from_current_moved` minimising the linearised
/// weighted point-to-plane error, or `None` when there is no data.
pub fn step(
    moved: &[Point3<f64>],
    matches: &[Point3<f64>],
    normals: &[Vector3<f64>],
    weights: &[f64],
    with_scale: bool,
) -> Option<Similarity3<f64>> {
    let n = moved.len();
    if n < 7 || matches.len() != n || normals.len() != n || weights.len() != n {
        return None;
    }
    let mut h = SMatrix::<f64, 7, 7>::zeros();
    let mut g = SVector::<f64, 7>::zeros();
    for i in 0..n {
        let (p, q, normal, w) = (moved[i], matches[i], normals[i], weights[i]);
        let r = (p - q).dot(&normal);
        let c = p.coords.cross(&normal);
        let j = SVector::<f64, 7>::from([c.x, c.y, c.z, normal.x, normal.y, normal.z, p.coords.dot(&normal)]);
        h += (j * j.transpose()) * w;
        g += j * (w * r);
    }
    if !with_scale {
        for k in 0..7 {
            h[(6, k)] = 0.0;
            h[(k, 6)] = 0.0;
        }
        h[(6, 6)] = 1.0;
        g[6] = 0.0;
    }
    let damping = 1e-9 * h.trace().max(1e-300);
    for k in 0..7 {
        h[(k, k)] += damping;
    }
    let xi = h.cholesky()?.solve(&(-g));
    if !xi.iter().all(|v| v.is_finite()) || xi[6] <= -1.0 {
        return None;
    }
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(xi[0], xi[1], xi[2]));
    Some(Similarity3::from_parts(Translation3::new(xi[3], xi[4], xi[5]), rotation, 1.0 + xi[6]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::sphere;
    use nalgebra::Isometry3;

    #[test]
    fn a_few_steps_undo_a_small_motion_on_a_sphere() {
        let reference = sphere(2000, 1.0, Point3::origin());
        let normals: Vec<Vector3<f64>> = reference.iter().map(|p| p.coords.normalize()).collect();
        let truth = Isometry3::new(Vector3::new(0.02, -0.01, 0.03), Vector3::new(0.0, 0.0, 0.0));
        let mut moved: Vec<Point3<f64>> = reference.iter().map(|p| truth * p).collect();
        for _ in 0..5 {
            let delta = step(&moved, &reference, &normals, &vec![1.0; moved.len()], false).unwrap();
            assert_eq!(delta.scaling(), 1.0);
            moved = moved.iter().map(|p| delta * p).collect();
        }
        let error = moved.iter().zip(&reference).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        assert!(error < 1e-6, "{error}");
    }

    #[test]
    fn a_scaled_sphere_is_rescaled_against_its_own_normals() {
        let reference = sphere(2000, 1.0, Point3::origin());
        let normals: Vec<Vector3<f64>> = reference.iter().map(|p| p.coords.normalize()).collect();
        let moved: Vec<Point3<f64>> = reference.iter().map(|p| Point3::from(p.coords * 1.03)).collect();
        let delta = step(&moved, &reference, &normals, &vec![1.0; 2000], true).unwrap();
        assert!((delta.scaling() * 1.03 - 1.0).abs() < 1e-9, "{}", delta.scaling());
    }

    #[test]
    fn a_plane_leaves_sliding_directions_untouched() {
        let reference: Vec<Point3<f64>> =
            (0..100).map(|i| Point3::new((i % 10) as f64, (i / 10) as f64, 0.0)).collect();
        let moved: Vec<Point3<f64>> = reference.iter().map(|p| p + Vector3::new(0.0, 0.0, 0.1)).collect();
        let normals = vec![Vector3::z(); 100];
        let delta = step(&moved, &reference, &normals, &[1.0; 100], false).unwrap();
        assert!((delta.isometry.translation.vector - Vector3::new(0.0, 0.0, -0.1)).norm() < 1e-6);
    }
}
