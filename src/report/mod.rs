//! The inspection report of a comparison, rendered to bytes in memory so the
//! CLI writes all files or none:
//!
//! * `report.json` — inputs (paths, SHA-256, point counts), the alignment
//!   (`reference_from_current` 4×4, scale, RMSE, inlier fraction,
//!   iterations, converged), the threshold and how it was chosen, every
//!   defect, metrics against ground truth when given, and timings per stage;
//! * `deviation_reference.ply`, `deviation_current.ply` — every input point,
//!   in input order, with `distance` (float, m), `changed` (uchar 0/1) and
//!   `defect_id` (int, −1 for none); the current cloud is written aligned
//!   into the reference frame so both overlay;
//! * `deviation.ply` — both clouds coloured as in the paper: red = only in
//!   the current model, green = only in the reference, grey → yellow =
//!   matched points by deviation relative to the threshold.
//!
//! Figures (PNG views, histogram) and the HTML page are not written yet.

use serde_json::{Value, json};

use crate::cloud::{self, PointCloud, ScalarField, ScalarType};
use crate::compare::metrics::Metrics;
use crate::compare::{CloudComparison, Comparison};
use crate::registration::Registration;

/// Version of the `report.json` layout.
pub const SCHEMA_VERSION: u32 = 1;

/// One input file.
#[derive(Debug, Clone)]
pub struct InputFile {
    /// Path as given.
    pub path: String,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
    /// Points read.
    pub points: usize,
}

/// Seconds spent per stage.
#[derive(Debug, Clone, Copy, Default)]
pub struct Timings {
    /// Reading both clouds.
    pub read_s: f64,
    /// Registration.
    pub register_s: f64,
    /// Comparison (distances, labels, clustering, defects).
    pub compare_s: f64,
}

/// Everything a report is made of.
pub struct ReportInputs<'a> {
    /// The reference file.
    pub reference_file: InputFile,
    /// The current file.
    pub current_file: InputFile,
    /// The reference cloud.
    pub reference: &'a PointCloud,
    /// The current cloud, aligned into the reference frame.
    pub current_aligned: &'a PointCloud,
    /// The alignment.
    pub registration: &'a Registration,
    /// The comparison.
    pub comparison: &'a Comparison,
    /// Metrics against ground truth, when labels were given.
    pub metrics: Option<Metrics>,
    /// Stage timings.
    pub timings: Timings,
}

/// Renders every report file: `(file name, bytes)`.
pub fn render(inputs: &ReportInputs<'_>) -> Result<Vec<(String, Vec<u8>)>, serde_json::Error> {
    let report = report_json(inputs);
    let mut json = serde_json::to_vec_pretty(&report)?;
    json.push(b'\n');
    let threshold_m = inputs.comparison.threshold.normal_m;
    Ok(vec![
        ("report.json".to_string(), json),
        ("deviation_reference.ply".to_string(), deviation_ply(inputs.reference, &inputs.comparison.reference)),
        ("deviation_current.ply".to_string(), deviation_ply(inputs.current_aligned, &inputs.comparison.current)),
        ("deviation.ply".to_string(), coloured_ply(inputs, threshold_m)),
    ])
}

fn report_json(inputs: &ReportInputs<'_>) -> Value {
    let r = inputs.registration;
    let m = r.reference_from_current.to_homogeneous();
    let t = &inputs.comparison.threshold;
    let (method, multiplier, floored) = match t.method {
        crate::compare::threshold::ThresholdMethod::Automatic { multiplier, floored } => {
            ("automatic", Some(multiplier), floored)
        }
        crate::compare::threshold::ThresholdMethod::Explicit => ("explicit", None, false),
    };
    let file = |f: &InputFile| json!({ "path": f.path, "sha256": f.sha256, "points": f.points });
    let point = |p: &nalgebra::Point3<f64>| json!([p.x, p.y, p.z]);
    let defects: Vec<Value> = inputs
        .comparison
        .defects
        .iter()
        .map(|d| {
            let b = &d.bounding_box;
            json!({
                "id": d.id,
                "kind": d.kind.name(),
                "centroid_m": point(&d.centroid),
                "bounding_box": {
                    "center_m": point(&b.center),
                    "axes": (0..3).map(|k| [b.axes[(0, k)], b.axes[(1, k)], b.axes[(2, k)]]).collect::<Vec<_>>(),
                    "half_extents_m": [b.half_extents_m.x, b.half_extents_m.y, b.half_extents_m.z],
                },
                "reference_points": d.reference_points.len(),
                "current_points": d.current_points.len(),
                "point_count": d.point_count(),
                "area_m2": d.area_m2,
                "max_deviation_m": d.max_deviation_m,
                "mean_deviation_m": d.mean_deviation_m,
                "displacement_m": d.displacement_m.map(|v| [v.x, v.y, v.z]),
            })
        })
        .collect();
    let metrics = inputs.metrics.as_ref().map(|mt| {
        json!({
            "points": {
                "precision": mt.points.precision,
                "recall": mt.points.recall,
                "true_positives": mt.points.true_positives,
                "false_positives": mt.points.false_positives,
                "false_negatives": mt.points.false_negatives,
                "true_negatives": mt.points.true_negatives,
            },
            "defects": {
                "precision": mt.defects.precision,
                "recall": mt.defects.recall,
                "predicted": mt.defects.predicted,
                "predicted_true": mt.defects.predicted_true,
                "regions": mt.defects.regions,
                "regions_found": mt.defects.regions_found,
            },
        })
    });
    json!({
        "schema_version": SCHEMA_VERSION,
        "inputs": { "reference": file(&inputs.reference_file), "current": file(&inputs.current_file) },
        "alignment": {
            "reference_from_current": (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "scale": r.scale,
            "rmse_m": r.rmse_m,
            "inlier_fraction": r.inlier_fraction,
            "inlier_distance_m": r.inlier_distance_m,
            "iterations": r.iterations,
            "converged": r.converged,
        },
        "threshold": {
            "method": method,
            "multiplier": multiplier,
            "floored_by_spacing": floored,
            "noise_sigma_m": t.noise_sigma_m,
            "spacing_m": t.spacing_m,
            "normal_m": t.normal_m,
            "gap_m": t.gap_m,
            "search_cap_m": t.search_cap_m,
        },
        "changed_points": {
            "reference": inputs.comparison.reference.changed.iter().filter(|c| **c).count(),
            "current": inputs.comparison.current.changed.iter().filter(|c| **c).count(),
        },
        "defects": defects,
        "metrics": metrics,
        "timings_s": {
            "read": inputs.timings.read_s,
            "register": inputs.timings.register_s,
            "compare": inputs.timings.compare_s,
        },
    })
}

fn deviation_ply(cloud: &PointCloud, result: &CloudComparison) -> Vec<u8> {
    let columns = result.columns();
    let mut out = PointCloud::new(cloud.positions.clone());
    out.colors.clone_from(&cloud.colors);
    out.scalars = vec![
        ScalarField::with_type("distance", columns.distance_m.to_vec(), ScalarType::Float),
        ScalarField::with_type("changed", columns.changed.iter().map(|&c| f64::from(c)).collect(), ScalarType::UChar),
        ScalarField::with_type("defect_id", columns.defect_id.iter().map(|&d| f64::from(d)).collect(), ScalarType::Int),
    ];
    cloud::ply::to_bytes(&out, cloud::ply::PositionPrecision::Auto, cloud::ply::Encoding::BinaryLittleEndian)
}

/// Grey (no deviation) to yellow (deviation at the threshold).
fn matched_colour(deviation_m: f64, threshold_m: f64) -> [u8; 3] {
    let t = if threshold_m > 0.0 { (deviation_m.abs() / threshold_m).clamp(0.0, 1.0) } else { 0.0 };
    let lerp = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    [lerp(160.0, 250.0), lerp(160.0, 210.0), lerp(160.0, 40.0)]
}

fn coloured_ply(inputs: &ReportInputs<'_>, threshold_m: f64) -> Vec<u8> {
    let mut positions = inputs.reference.positions.clone();
    positions.extend_from_slice(&inputs.current_aligned.positions);
    let mut colors = Vec::with_capacity(positions.len());
    let mut source = Vec::with_capacity(positions.len());
    for (result, changed_colour, which) in
        [(&inputs.comparison.reference, [40, 180, 60], 0.0), (&inputs.comparison.current, [220, 40, 40], 1.0)]
    {
        for (changed, deviation) in result.changed.iter().zip(&result.deviation_m) {
            colors.push(if *changed { changed_colour } else { matched_colour(*deviation, threshold_m) });
            source.push(which);
        }
    }
    let mut out = PointCloud::new(positions);
    out.colors = Some(colors);
    out.scalars = vec![ScalarField::with_type("source", source, ScalarType::UChar)];
    cloud::ply::to_bytes(&out, cloud::ply::PositionPrecision::Auto, cloud::ply::Encoding::BinaryLittleEndian)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matched_points_fade_from_grey_to_yellow_at_the_threshold() {
        assert_eq!(matched_colour(0.0, 0.02), [160, 160, 160]);
        assert_eq!(matched_colour(0.02, 0.02), [250, 210, 40]);
        assert_eq!(matched_colour(-1.0, 0.02), [250, 210, 40]);
    }
}
