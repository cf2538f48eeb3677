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
//! * `view_front.png`, `view_side.png`, `view_top.png`, `view_iso.png` —
//!   800×600 views of the same colouring with defect boxes and ids, drawn by
//!   our rasterizer ([`raster`]);
//! * `deviation_histogram.svg` — per-point deviations of both clouds, log
//!   counts, thresholds marked ([`histogram`]);
//! * `report.html` — one self-contained offline page: an interactive WebGL
//!   view of the coloured clouds, the defect table, alignment, threshold,
//!   metrics, the views and the histogram ([`html`]).
//!
//! Layout: [`colour`] (the colouring all outputs share), [`raster`],
//! [`histogram`], [`html`]; this file assembles the files and writes
//! `report.json` and the PLYs.

pub mod colour;
pub mod histogram;
pub mod html;
pub mod preview;
pub mod raster;

use serde_json::{Value, json};

use self::colour::Side;
use self::raster::{BoxOverlay, Layer, RasterError, STANDARD_VIEWS, Scene, View};
use crate::cloud::{self, PointCloud, ScalarField, ScalarType};
use crate::compare::metrics::Metrics;
use crate::compare::{CloudComparison, Comparison};
use crate::registration::Registration;

/// Version of the `report.json` layout.
pub const SCHEMA_VERSION: u32 = 1;

/// Size of the PNG views, pixels.
pub const VIEW_SIZE_PX: (u32, u32) = (800, 600);

/// What can fail while rendering the report (nothing is written then).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// `report.json` could not be encoded.
    #[error("encoding report.json")]
    Json(#[from] serde_json::Error),
    /// A PNG view could not be drawn or encoded.
    #[error("drawing view_{view}.png")]
    View {
        /// The view's name.
        view: &'static str,
        /// Why.
        #[source]
        source: RasterError,
    },
    /// The histogram could not be drawn.
    #[error(transparent)]
    Histogram(#[from] histogram::HistogramError),
}

/// One input file.
#[derive(Debug, Clone)]
pub struct InputFile {
    /// Path as given.
    pub path: String,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
    /// Points read.
    pub points: usize,
    /// The model's resolution as recorded in the file, metres
    /// ([`PointCloud::resolution_m`]).
    pub resolution_m: Option<f64>,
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

/// Renders every report file: `(file name, bytes)`. The PLYs, the
/// histogram and the views are built in parallel (one task per view).
pub fn render(inputs: &ReportInputs<'_>) -> Result<Vec<(String, Vec<u8>)>, ReportError> {
    let report = report_json(inputs);
    let mut json = serde_json::to_vec_pretty(&report)?;
    json.push(b'\n');
    let comparison = inputs.comparison;
    let threshold_m = comparison.threshold.normal_m;
    let reference_colours = colour::point_colours(&comparison.reference, Side::Reference, threshold_m);
    let current_colours = colour::point_colours(&comparison.current, Side::Current, threshold_m);

    let (views, (plys, histogram_svg)) = rayon::join(
        || render_views(inputs, &reference_colours, &current_colours),
        || {
            let plys = vec![
                ("deviation_reference.ply".to_string(), deviation_ply(inputs.reference, &comparison.reference)),
                ("deviation_current.ply".to_string(), deviation_ply(inputs.current_aligned, &comparison.current)),
                ("deviation.ply".to_string(), coloured_ply(inputs, &reference_colours, &current_colours)),
            ];
            let histogram = histogram::render_svg(&histogram::HistogramInput {
                reference_deviation_m: &comparison.reference.deviation_m,
                current_deviation_m: &comparison.current.deviation_m,
                normal_threshold_m: comparison.threshold.normal_m,
                gap_threshold_m: comparison.threshold.gap_m,
            });
            (plys, histogram)
        },
    );
    let views = views?;
    let histogram_svg = histogram_svg?;
    let page = html::render(&html::Page {
        inputs,
        reference_colours: &reference_colours,
        current_colours: &current_colours,
        views: &views,
        histogram_svg: &histogram_svg,
    });

    let mut files = vec![("report.json".to_string(), json)];
    files.extend(plys);
    files.extend(views.into_iter().map(|(view, png)| (format!("view_{}.png", view.name), png)));
    files.push(("deviation_histogram.svg".to_string(), histogram_svg.into_bytes()));
    files.push(("report.html".to_string(), page.into_bytes()));
    Ok(files)
}

/// The standard views as PNG, in parallel.
fn render_views(
    inputs: &ReportInputs<'_>,
    reference_colours: &[[u8; 3]],
    current_colours: &[[u8; 3]],
) -> Result<Vec<(View, Vec<u8>)>, ReportError> {
    use rayon::prelude::*;
    let layers = [
        Layer { positions: &inputs.reference.positions, colours: reference_colours },
        Layer { positions: &inputs.current_aligned.positions, colours: current_colours },
    ];
    let boxes: Vec<BoxOverlay> = inputs
        .comparison
        .defects
        .iter()
        .map(|d| BoxOverlay {
            center: d.bounding_box.center,
            axes: d.bounding_box.axes,
            half_extents_m: d.bounding_box.half_extents_m,
            id: d.id,
            colour: colour::defect_colour(d.kind),
        })
        .collect();
    let scene = Scene { layers: &layers, spacing_m: inputs.comparison.threshold.spacing_m, boxes: &boxes };
    let (width, height) = VIEW_SIZE_PX;
    STANDARD_VIEWS
        .par_iter()
        .map(|view| {
            raster::render(&scene, view, width, height)
                .and_then(|image| raster::encode_png(&image))
                .map(|png| (*view, png))
                .map_err(|source| ReportError::View { view: view.name, source })
        })
        .collect()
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
    let file = |f: &InputFile| json!({ "path": f.path, "sha256": f.sha256, "points": f.points, "resolution_m": f.resolution_m });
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
            "min_defect_area_m2": inputs.comparison.min_defect_area_m2,
            "min_defect_side_m": inputs.comparison.min_defect_side_m,
            "weak_fraction": inputs.comparison.weak_threshold_fraction,
            "grown_points": {
                "reference": inputs.comparison.reference.grown_points,
                "current": inputs.comparison.current.grown_points,
            },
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

fn coloured_ply(inputs: &ReportInputs<'_>, reference_colours: &[[u8; 3]], current_colours: &[[u8; 3]]) -> Vec<u8> {
    let mut positions = inputs.reference.positions.clone();
    positions.extend_from_slice(&inputs.current_aligned.positions);
    let mut colors = reference_colours.to_vec();
    colors.extend_from_slice(current_colours);
    let source: Vec<f64> = std::iter::repeat_n(0.0, reference_colours.len())
        .chain(std::iter::repeat_n(1.0, current_colours.len()))
        .collect();
    let mut out = PointCloud::new(positions);
    out.colors = Some(colors);
    out.scalars = vec![ScalarField::with_type("source", source, ScalarType::UChar)];
    cloud::ply::to_bytes(&out, cloud::ply::PositionPrecision::Auto, cloud::ply::Encoding::BinaryLittleEndian)
}

#[cfg(test)]
mod tests {
    use nalgebra::Similarity3;

    use super::*;
    use crate::compare::synthetic::{SyntheticParams, generate};

    #[test]
    fn a_report_holds_the_json_the_plys_four_views_the_histogram_and_the_page() {
        let pair = generate(&SyntheticParams { points_per_cloud: 6000, ..SyntheticParams::default() });
        let comparison = crate::compare::compare(&pair.reference, &pair.current, &Default::default()).unwrap();
        let registration = Registration {
            reference_from_current: Similarity3::identity(),
            scale: 1.0,
            rmse_m: 0.005,
            inlier_fraction: 0.99,
            inlier_distance_m: 0.02,
            iterations: 1,
            converged: true,
        };
        let file = |path: &str, points| InputFile {
            path: path.to_string(),
            sha256: "00".repeat(32),
            points,
            resolution_m: None,
        };
        let files = render(&ReportInputs {
            reference_file: file("in/<ref>&.ply", pair.reference.len()),
            current_file: file("in/cur.ply", pair.current.len()),
            reference: &pair.reference,
            current_aligned: &pair.current,
            registration: &registration,
            comparison: &comparison,
            metrics: None,
            timings: Timings::default(),
        })
        .unwrap();
        let names: Vec<&str> = files.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "report.json",
                "deviation_reference.ply",
                "deviation_current.ply",
                "deviation.ply",
                "view_front.png",
                "view_side.png",
                "view_top.png",
                "view_iso.png",
                "deviation_histogram.svg",
                "report.html"
            ]
        );
        for (name, bytes) in &files {
            if name.ends_with(".png") {
                assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{name}");
            }
        }
        let page = String::from_utf8(files[9].1.clone()).unwrap();
        assert!(page.contains("in/&lt;ref&gt;&amp;.ply") && !page.contains("<ref>"));
        assert_eq!(page.matches("data:image/png;base64,").count(), 4);
        assert!(page.contains("<svg") && !page.contains("<?xml"));
        // Offline: nothing is fetched (the SVG's xmlns is a name, not a fetch).
        for fetch in ["src=\"http", "href=\"http", "<link", "<script src", "@import", "url(http"] {
            assert!(!page.contains(fetch), "{fetch}");
        }
    }
}
