//! Point filters: statistical outlier removal and axis-aligned cropping.
//! Each has an index form (which points survive, ascending) and a cloud form.

use rayon::prelude::*;

use super::{Aabb, CloudError, PointCloud, SpatialIndex};
use nalgebra::Point3;

/// Indices of the points kept by statistical outlier removal (PCL's
/// `StatisticalOutlierRemoval`): for each point the mean distance d̄ᵢ to its
/// `k` nearest neighbours (itself excluded); with μ and σ the mean and
/// standard deviation of all d̄ᵢ, points with d̄ᵢ > μ + `std_ratio`·σ are
/// removed.
pub fn statistical_inliers(positions: &[Point3<f64>], k: usize, std_ratio: f64) -> Result<Vec<usize>, CloudError> {
    if k == 0 {
        return Err(CloudError::InvalidParameter { parameter: "k", message: "need at least one neighbour".into() });
    }
    if !std_ratio.is_finite() {
        return Err(CloudError::InvalidParameter {
            parameter: "std_ratio",
            message: format!("{std_ratio} is not finite"),
        });
    }
    if positions.len() <= k {
        return Ok((0..positions.len()).collect());
    }
    let index = SpatialIndex::new(positions)?;
    let mean_distances: Vec<f64> = positions
        .par_iter()
        .with_min_len(256)
        .map(|p| {
            let neighbours = index.k_nearest(p, k + 1);
            // The first is the point itself (distance 0) unless duplicates tie.
            neighbours.iter().skip(1).map(|n| n.distance_m()).sum::<f64>() / k as f64
        })
        .collect();
    let n = mean_distances.len() as f64;
    let mean = mean_distances.iter().sum::<f64>() / n;
    let variance = mean_distances.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let limit = mean + std_ratio * variance.sqrt();
    Ok(mean_distances.iter().enumerate().filter(|(_, d)| **d <= limit).map(|(i, _)| i).collect())
}

/// The cloud without its statistical outliers (see [`statistical_inliers`]).
pub fn remove_statistical_outliers(cloud: &PointCloud, k: usize, std_ratio: f64) -> Result<PointCloud, CloudError> {
    cloud.select(&statistical_inliers(&cloud.positions, k, std_ratio)?)
}

/// Indices of the points inside `bounds` (boundary included).
pub fn crop_indices(positions: &[Point3<f64>], bounds: &Aabb) -> Vec<usize> {
    positions.iter().enumerate().filter(|(_, p)| bounds.contains(p)).map(|(i, _)| i).collect()
}

/// The part of the cloud inside `bounds`.
pub fn crop(cloud: &PointCloud, bounds: &Aabb) -> Result<PointCloud, CloudError> {
    cloud.select(&crop_indices(&cloud.positions, bounds))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::{Rng, plane};

    #[test]
    fn isolated_points_far_from_a_plane_are_removed_and_the_plane_kept() {
        let mut positions = plane(3000, 4);
        let mut rng = Rng(6);
        let outliers: Vec<Point3<f64>> =
            (0..30).map(|_| Point3::from(rng.gaussian_vector(1.0)) + nalgebra::Vector3::new(0.0, 0.0, 3.0)).collect();
        positions.extend(&outliers);
        let kept = statistical_inliers(&positions, 8, 2.0).unwrap();
        let kept_outliers = kept.iter().filter(|&&i| i >= 3000).count();
        let kept_plane = kept.iter().filter(|&&i| i < 3000).count();
        assert_eq!(kept_outliers, 0);
        assert!(kept_plane > 2900, "{kept_plane}");
    }

    #[test]
    fn cropping_keeps_exactly_the_points_inside_the_box() {
        let cloud = PointCloud::new(plane(1000, 9));
        let bounds = Aabb { min: Point3::new(-0.5, -0.5, -1.0), max: Point3::new(0.5, 0.0, 1.0) };
        let inside = crop(&cloud, &bounds).unwrap();
        assert!(inside.positions.iter().all(|p| bounds.contains(p)));
        assert_eq!(
            inside.len(),
            cloud.positions.iter().filter(|p| p.x.abs() <= 0.5 && p.y >= -0.5 && p.y <= 0.0).count()
        );
    }

    #[test]
    fn degenerate_parameters_are_errors_and_tiny_clouds_pass_through() {
        assert!(statistical_inliers(&plane(10, 1), 0, 1.0).is_err());
        assert!(statistical_inliers(&plane(10, 1), 3, f64::NAN).is_err());
        assert_eq!(statistical_inliers(&plane(3, 1), 5, 1.0).unwrap(), vec![0, 1, 2]);
    }
}
