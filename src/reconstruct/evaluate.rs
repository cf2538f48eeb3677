//! How good a reconstruction is against the truth, as the DTU and
//! Tanks-and-Temples benchmarks measure it: accuracy (each reconstructed
//! point's distance to the truth surface), completeness (each truth
//! sample's distance to the reconstruction), and precision, recall and
//! F-score at a distance threshold. The truth is a dense sample of the
//! surface the cameras could see; its spacing must be well under the
//! threshold, since distances to it stand for distances to the surface.

use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use crate::cloud::CloudError;
use crate::cloud::index::SpatialIndex;

/// The scores, distances in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Score {
    /// Mean distance of reconstructed points to the truth.
    pub accuracy_mean_m: f64,
    /// Mean distance of truth samples to the reconstruction.
    pub completeness_mean_m: f64,
    /// Fraction of reconstructed points within the threshold of the truth.
    pub precision: f64,
    /// Fraction of truth samples within the threshold of the reconstruction.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f_score: f64,
    /// The threshold, metres.
    pub threshold_m: f64,
}

/// Scores `reconstruction` against `truth` samples at `threshold_m`.
pub fn score(reconstruction: &[Point3<f64>], truth: &[Point3<f64>], threshold_m: f64) -> Result<Score, CloudError> {
    let truth_index = SpatialIndex::new(truth)?;
    let reconstruction_index = SpatialIndex::new(reconstruction)?;
    let distances = |queries: &[Point3<f64>], index: &SpatialIndex| -> Vec<f64> {
        queries.par_iter().map(|q| index.nearest(q).map_or(f64::INFINITY, |n| n.distance_m())).collect()
    };
    let accuracy = distances(reconstruction, &truth_index);
    let completeness = distances(truth, &reconstruction_index);
    let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len().max(1) as f64;
    let within = |d: &[f64]| d.iter().filter(|&&v| v <= threshold_m).count() as f64 / d.len().max(1) as f64;
    let (precision, recall) = (within(&accuracy), within(&completeness));
    let f_score = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    Ok(Score {
        accuracy_mean_m: mean(&accuracy),
        completeness_mean_m: mean(&completeness),
        precision,
        recall,
        f_score,
        threshold_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reconstruction_missing_half_the_truth_has_full_precision_and_half_recall() {
        let truth: Vec<Point3<f64>> = (0..100).map(|i| Point3::new(f64::from(i) * 0.01, 0.0, 0.0)).collect();
        let half: Vec<Point3<f64>> = truth[..50].iter().map(|p| p + nalgebra::Vector3::new(0.0, 0.001, 0.0)).collect();
        let s = score(&half, &truth, 0.005).unwrap();
        assert_eq!(s.precision, 1.0);
        assert!((s.recall - 0.5).abs() < 0.011, "{s:?}");
        assert!((s.accuracy_mean_m - 0.001).abs() < 1e-9);
        assert!((s.f_score - 2.0 * 0.5 / 1.5).abs() < 0.01);
    }
}
