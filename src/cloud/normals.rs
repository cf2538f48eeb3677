//! Surface normals by local principal component analysis.
//!
//! For each point p with k nearest neighbours q₁…q_k (p included), the
//! covariance C = 1/k Σ (q_i − q̄)(q_i − q̄)ᵀ is eigen-decomposed; the
//! eigenvector of the smallest eigenvalue is the normal of the best-fitting
//! plane (Hoppe et al., "Surface reconstruction from unorganized points",
//! SIGGRAPH 1992). PCA fixes the normal only up to sign, so each one is then
//! oriented by an explicit [`Orientation`] rule.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use super::{CloudError, SpatialIndex};

/// How the sign of each normal is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Orientation {
    /// Point toward this position (the sensor or camera): n · (v − p) ≥ 0.
    /// The right choice for a single scan or a nadir survey.
    TowardViewpoint(Point3<f64>),
    /// Point away from the cloud's centroid: n · (p − c) ≥ 0. Right for
    /// closed, roughly convex objects; ambiguous where the surface passes
    /// through the centroid.
    AwayFromCentroid,
}

/// Unit normals for every position, from its `k` nearest neighbours found
/// in `index` (which must index exactly `positions`).
pub fn estimate_with_index(
    positions: &[Point3<f64>],
    index: &SpatialIndex,
    k: usize,
    orientation: Orientation,
) -> Result<Vec<Vector3<f64>>, CloudError> {
    if k < 3 {
        return Err(CloudError::InvalidParameter {
            parameter: "k",
            message: format!("{k} neighbours cannot fit a plane (need 3 or more)"),
        });
    }
    if index.len() != positions.len() {
        return Err(CloudError::LengthMismatch {
            field: "spatial index".into(),
            expected: positions.len(),
            found: index.len(),
        });
    }
    let centroid = super::PointCloud::new(positions.to_vec()).centroid().unwrap_or_else(Point3::origin);
    Ok(positions
        .par_iter()
        .with_min_len(256)
        .map(|p| {
            let neighbours = index.k_nearest(p, k);
            let normal = plane_normal(neighbours.iter().map(|n| &positions[n.index])).unwrap_or_else(Vector3::z);
            let outward = match orientation {
                Orientation::TowardViewpoint(v) => v - p,
                Orientation::AwayFromCentroid => p - centroid,
            };
            if normal.dot(&outward) < 0.0 { -normal } else { normal }
        })
        .collect())
}

/// Unit normals for every position (builds its own index).
pub fn estimate(
    positions: &[Point3<f64>],
    k: usize,
    orientation: Orientation,
) -> Result<Vec<Vector3<f64>>, CloudError> {
    let index = SpatialIndex::new(positions)?;
    estimate_with_index(positions, &index, k, orientation)
}

/// The least-squares plane through a point set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    /// Mean of the points.
    pub centroid: Point3<f64>,
    /// Unit normal: the eigenvector of the smallest covariance eigenvalue.
    pub normal: Vector3<f64>,
    /// Covariance eigenvalues (sums of squares, not divided by the count), ascending.
    pub eigenvalues: [f64; 3],
    /// Points fitted.
    pub count: usize,
}

/// Fits the least-squares plane through `points`, or `None` for fewer than
/// three points. Sums are taken relative to the first point so UTM-sized
/// coordinates keep their precision.
pub fn fit_plane<'a>(points: impl Iterator<Item = &'a Point3<f64>> + Clone) -> Option<PlaneFit> {
    let mut count = 0usize;
    let mut first = None;
    let mut sum = Vector3::zeros();
    for p in points.clone() {
        let origin = *first.get_or_insert(*p);
        sum += p - origin;
        count += 1;
    }
    let origin = first?;
    if count < 3 {
        return None;
    }
    let mean = sum / count as f64;
    let mut covariance = Matrix3::zeros();
    for p in points {
        let d = (p - origin) - mean;
        covariance += d * d.transpose();
    }
    let eigen = super::eigen3::smallest_eigen(&covariance)?;
    let (normal, eigenvalues) = (eigen.vector, eigen.eigenvalues);
    Some(PlaneFit { centroid: origin + mean, normal, eigenvalues, count })
}

/// The normal of the least-squares plane through `points` (the eigenvector
/// of the smallest eigenvalue of their covariance), or `None` for fewer than
/// three points.
pub fn plane_normal<'a>(points: impl Iterator<Item = &'a Point3<f64>> + Clone) -> Option<Vector3<f64>> {
    fit_plane(points).map(|fit| fit.normal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::{Rng, plane, sphere};
    use nalgebra::{Rotation3, Vector3};

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn normals_of_a_tilted_plane_are_within_a_degree_and_face_the_viewpoint() {
        let tilt = Rotation3::from_euler_angles(0.4, -0.3, 1.0);
        let positions: Vec<Point3<f64>> = plane(4000, 1).iter().map(|p| tilt * p).collect();
        let true_normal = tilt * Vector3::z();
        let viewpoint = Point3::from(true_normal * 5.0);
        let normals = estimate(&positions, 12, Orientation::TowardViewpoint(viewpoint)).unwrap();
        let worst = normals.iter().map(|n| angle_deg(n, &true_normal)).fold(0.0, f64::max);
        assert!(worst < 1.0, "worst normal error {worst}°");
    }

    #[test]
    fn normals_of_a_sphere_point_outward_within_a_degree() {
        let center = Point3::new(3.0, -2.0, 1.0);
        let positions = sphere(20_000, 2.0, center);
        let normals = estimate(&positions, 10, Orientation::AwayFromCentroid).unwrap();
        let errors: Vec<f64> = positions.iter().zip(&normals).map(|(p, n)| angle_deg(n, &(p - center))).collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let worst = errors.iter().copied().fold(0.0, f64::max);
        assert!(mean < 0.5 && worst < 1.0, "mean {mean}°, worst {worst}°");
    }

    #[test]
    fn noisy_plane_normals_stay_close_with_more_neighbours() {
        let mut rng = Rng(8);
        let positions: Vec<Point3<f64>> =
            plane(5000, 2).iter().map(|p| p + Vector3::new(0.0, 0.0, rng.gaussian() * 0.002)).collect();
        let normals = estimate(&positions, 30, Orientation::TowardViewpoint(Point3::new(0.0, 0.0, 10.0))).unwrap();
        let mean = normals.iter().map(|n| angle_deg(n, &Vector3::z())).sum::<f64>() / normals.len() as f64;
        assert!(mean < 1.0, "mean error {mean}°");
    }

    #[test]
    fn too_few_neighbours_is_an_error() {
        assert!(estimate(&plane(10, 3), 2, Orientation::AwayFromCentroid).is_err());
        assert!(plane_normal([Point3::origin(), Point3::new(1.0, 0.0, 0.0)].iter()).is_none());
    }
}
