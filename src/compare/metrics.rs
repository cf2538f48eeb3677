//! Precision and recall of a comparison against per-point ground truth.
//!
//! * **Point level**, pooled over both clouds: a point is a true positive
//!   when it is changed and truly changed; precision = TP / (TP + FP),
//!   recall = TP / (TP + FN), F1 = 2PR / (P + R). An empty denominator
//!   gives 1 (nothing claimed, nothing wrong; nothing to find, nothing
//!   missed).
//! * **Defect level**: a predicted defect is true when more than half of its
//!   points (both clouds) are truly changed. A true change *region* is a
//!   cluster of one cloud's truly changed points under the comparison's own
//!   DBSCAN parameters; it is found when one predicted defect holds at
//!   least `coverage` (default ½) of its points.

use super::cluster::{DbscanParams, dbscan};
use super::{CloudRole, CompareError, Comparison};
use crate::cloud::PointCloud;

/// Share of a true region one defect must cover for the region to be found.
pub const DEFAULT_COVERAGE: f64 = 0.5;

/// Point-level counts and rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMetrics {
    /// Changed and truly changed.
    pub true_positives: usize,
    /// Changed but truly unchanged.
    pub false_positives: usize,
    /// Unchanged but truly changed.
    pub false_negatives: usize,
    /// Unchanged and truly unchanged.
    pub true_negatives: usize,
    /// TP / (TP + FP).
    pub precision: f64,
    /// TP / (TP + FN).
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f1: f64,
}

/// Defect-level counts and rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DefectMetrics {
    /// Predicted defects.
    pub predicted: usize,
    /// Predicted defects that are mostly truly changed.
    pub predicted_true: usize,
    /// True change regions (both clouds).
    pub regions: usize,
    /// Regions covered by some defect.
    pub regions_found: usize,
    /// predicted_true / predicted.
    pub precision: f64,
    /// regions_found / regions.
    pub recall: f64,
}

/// Both levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    /// Point level, pooled over both clouds.
    pub points: PointMetrics,
    /// Defect level.
    pub defects: DefectMetrics,
}

/// Scores `comparison` (of `reference` and `current`) against truth labels,
/// one per point of each cloud (true = changed).
pub fn evaluate(
    comparison: &Comparison,
    reference: &PointCloud,
    current: &PointCloud,
    truth_reference: &[bool],
    truth_current: &[bool],
    coverage: f64,
) -> Result<Metrics, CompareError> {
    for (cloud, cloud_len, result_len, truth_len) in [
        (CloudRole::Reference, reference.len(), comparison.reference.changed.len(), truth_reference.len()),
        (CloudRole::Current, current.len(), comparison.current.changed.len(), truth_current.len()),
    ] {
        if truth_len != cloud_len {
            return Err(CompareError::TruthLength { cloud, expected: cloud_len, found: truth_len });
        }
        if result_len != cloud_len {
            return Err(CompareError::InvalidParameter {
                parameter: "comparison",
                message: format!("the comparison has {result_len} {cloud} points, the cloud {cloud_len}"),
            });
        }
    }
    if !(coverage > 0.0 && coverage <= 1.0) {
        return Err(CompareError::InvalidParameter {
            parameter: "coverage",
            message: format!("{coverage} is not in (0, 1]"),
        });
    }
    let (mut tp, mut fp, mut fn_, mut tn) = (0, 0, 0, 0);
    for (predicted, truth) in
        [(&comparison.reference.changed, truth_reference), (&comparison.current.changed, truth_current)]
    {
        for (&p, &t) in predicted.iter().zip(truth) {
            match (p, t) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fn_ += 1,
                (false, false) => tn += 1,
            }
        }
    }
    let rate = |num: usize, den: usize| if den == 0 { 1.0 } else { num as f64 / den as f64 };
    let precision = rate(tp, tp + fp);
    let recall = rate(tp, tp + fn_);
    let f1 = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    let points = PointMetrics {
        true_positives: tp,
        false_positives: fp,
        false_negatives: fn_,
        true_negatives: tn,
        precision,
        recall,
        f1,
    };

    let predicted_true = comparison
        .defects
        .iter()
        .filter(|d| {
            let truly = d.reference_points.iter().filter(|&&i| truth_reference[i]).count()
                + d.current_points.iter().filter(|&&i| truth_current[i]).count();
            2 * truly > d.point_count()
        })
        .count();
    let mut regions = 0;
    let mut regions_found = 0;
    for (cloud, truth, ids) in [
        (reference, truth_reference, &comparison.reference.defect_id),
        (current, truth_current, &comparison.current.defect_id),
    ] {
        for region in true_regions(cloud, truth, &comparison.clustering) {
            regions += 1;
            let mut per_defect = std::collections::BTreeMap::<i32, usize>::new();
            for &i in &region {
                if ids[i] >= 0 {
                    *per_defect.entry(ids[i]).or_default() += 1;
                }
            }
            let best = per_defect.values().copied().max().unwrap_or(0);
            if best as f64 >= coverage * region.len() as f64 {
                regions_found += 1;
            }
        }
    }
    let defects = DefectMetrics {
        predicted: comparison.defects.len(),
        predicted_true,
        regions,
        regions_found,
        precision: rate(predicted_true, comparison.defects.len()),
        recall: rate(regions_found, regions),
    };
    Ok(Metrics { points, defects })
}

/// The clusters of truly changed points of one cloud, as cloud indices.
pub fn true_regions(cloud: &PointCloud, truth: &[bool], params: &DbscanParams) -> Vec<Vec<usize>> {
    let picked: Vec<usize> = (0..cloud.len().min(truth.len())).filter(|&i| truth[i]).collect();
    let subset: Vec<_> = picked.iter().map(|&i| cloud.positions[i]).collect();
    dbscan(&subset, params).into_iter().map(|c| c.into_iter().map(|j| picked[j]).collect()).collect()
}
