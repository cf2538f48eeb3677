//! Pose refinement on real photos (issue 8): the 18 nadir DJI Phantom 3
//! photos of Brighton Beach in ../shared/data/drone-brighton-beach/, their
//! EXIF GPS and DJI XMP gimbal attitude as the priors, refined with and
//! without the focal length, and the sparse cloud compared with the
//! OpenDroneMap model of the same photos (model.laz, UTM zone 15N): as
//! georeferenced (both take their frame from the same consumer GNSS), and
//! after a rigid ICP (both are at true scale), whose transform says how far
//! the two georeferences differ. Besides median and 90th percentile, the
//! share of sparse points within 0.5 m of the model, because a wrong
//! triangulation lands anywhere; and the same over the points above the
//! model's footprint, since ODM reconstructed no sea.
//!
//! `cargo bench --bench refine_brighton [-- --max-side PX --prior-horizontal-m M
//! --prior-vertical-m M --prior-attitude-deg D --start auto|images|priors --no-align --split-px PX --no-split --no-complete]`
//!
//! `--no-align` keeps the keypoints as detected (no patch alignment of the tracks);
//! `--split-px` sets how far (pixels) a track's observations may miss one point
//! before it is split, `--no-split` keeps the tracks as the matches chain them;
//! `--no-complete` adds no observations where matching found none (no track completion).

use std::error::Error;
use std::path::PathBuf;
use std::time::Instant;

use clap::ValueEnum;
use nalgebra::Point3;
use twinspect::capture::photos;
use twinspect::cloud::{PointCloud, SpatialIndex};
use twinspect::geo::{LocalFrame, utm_from_geodetic};
use twinspect::refine::{self, RefineOptions, StartFrom, bundle::PriorSigma, intrinsics::IntrinsicsMode, output};
use twinspect::registration::{InitialGuess, RegistrationConfig, register};

/// UTM zone of the OpenDroneMap model (its GeoTIFF keys: EPSG 32615).
const ZONE: u8 = 15;

/// A sparse point is over the model when a model point lies within this
/// distance of it horizontally.
const FOOTPRINT_M: f64 = 1.0;

fn argument(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

/// Median, 90th percentile and the share within 0.5 m.
fn summary(mut values: Vec<f64>) -> (f64, f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
    let near = values.iter().filter(|d| **d <= 0.5).count() as f64 / values.len() as f64;
    (at(0.5), at(0.9), near)
}

fn main() -> Result<(), Box<dyn Error>> {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/drone-brighton-beach");
    let max_side_px: u32 = argument("--max-side").map_or(Ok(2000), |v| v.parse())?;
    let prior = PriorSigma {
        horizontal_m: argument("--prior-horizontal-m").map_or(Ok(3.0), |v| v.parse())?,
        vertical_m: argument("--prior-vertical-m").map_or(Ok(5.0), |v| v.parse())?,
        attitude_deg: argument("--prior-attitude-deg").map_or(Ok(3.0), |v| v.parse())?,
    };
    let start = match argument("--start") {
        Some(s) => StartFrom::from_str(&s, true)?,
        None => RefineOptions::default().start,
    };
    let (prior_sigma_m, prior_sigma_deg) = (prior.horizontal_m.max(prior.vertical_m), prior.attitude_deg);
    let model = twinspect::cloud::read(&data.join("model.laz"))?;
    let model_index = SpatialIndex::new(&model.positions)?;
    // The model seen from above: where ODM reconstructed nothing (the sea,
    // the frames' edges) a sparse point's distance to it says nothing of
    // our error.
    let flat = |p: &Point3<f64>| Point3::new(p.x, p.y, 0.0);
    let footprint = SpatialIndex::new(&model.positions.iter().map(flat).collect::<Vec<_>>())?;
    let over_model = |p: &Point3<f64>| footprint.nearest_within(&flat(p), FOOTPRINT_M).is_some();
    println!(
        "OpenDroneMap model: {} points; priors {} m horizontal, {} m vertical, {}°; frames at most {max_side_px} px; start from {:?}",
        model.positions.len(),
        prior.horizontal_m,
        prior.vertical_m,
        prior.attitude_deg,
        start.resolved(&prior)
    );
    println!(
        "| intrinsics | frames kept | points | reprojection median px (before → after) | focal px | refine s | \
         distance to ODM median / p90 m, ≤ 0.5 m | rigid ICP: offset m, rotation ° | after ICP median / p90 m, ≤ 0.5 m |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for mode in [IntrinsicsMode::Fixed, IntrinsicsMode::Focal] {
        let dir = tempfile::tempdir()?;
        let capture = dir.path().join("capture");
        let imported = photos::import(&data.join("images"), &capture, None)?;
        let mut options = RefineOptions { prior, intrinsics: mode, max_side_px, start, ..RefineOptions::default() };
        if std::env::args().any(|a| a == "--no-align") {
            options.align = None;
        }
        if let Some(px) = argument("--split-px") {
            options.split_tracks_px = Some(px.parse()?);
        }
        if std::env::args().any(|a| a == "--no-split") {
            options.split_tracks_px = None;
        }
        if std::env::args().any(|a| a == "--no-complete") {
            options.complete = None;
        }
        let started = Instant::now();
        let refinement = refine::refine(&capture, &options, &twinspect::reconstruct::Silent)?;
        let refine_s = started.elapsed().as_secs_f64();
        let written = output::write(&refinement, None)?;
        let transforms: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(capture.join("transforms.json"))?)?;
        let frame = LocalFrame::new(imported.origin);
        let utm: Vec<Point3<f64>> = refinement
            .points
            .iter()
            .map(|p| Point3::from(utm_from_geodetic(&frame.geodetic_from_enu(&p.coords), ZONE)))
            .collect();
        let distances = |points: &[Point3<f64>]| -> Vec<f64> {
            points.iter().filter_map(|p| model_index.nearest(p).map(|n| n.distance_m())).collect()
        };
        let (raw_median, raw_p90, raw_near) = summary(distances(&utm));
        let sparse = PointCloud::new(utm.clone());
        let config = RegistrationConfig {
            initial: InitialGuess::Identity,
            estimate_scale: false,
            ..RegistrationConfig::default()
        };
        // A refusal is a result here: it says the two clouds do not overlap.
        let mut footprint_line = String::new();
        let icp_column = match register(&model, &sparse, &config) {
            Ok(icp) => {
                let moved: Vec<Point3<f64>> = utm.iter().map(|p| icp.reference_from_current * p).collect();
                let (median, p90, near) = summary(distances(&moved));
                let (over, beside): (Vec<Point3<f64>>, Vec<Point3<f64>>) = moved.iter().partition(|p| over_model(p));
                let (over_median, over_p90, over_near) = summary(distances(&over));
                footprint_line = format!(
                    "  after ICP, the {} points over the model (one within {FOOTPRINT_M} m horizontally): median {over_median:.2} m, \
                     p90 {over_p90:.2} m, {:.0} % within 0.5 m; {} points beside it",
                    over.len(),
                    100.0 * over_near,
                    beside.len()
                );
                // The same by track length: a two-view point has no third view to check its match.
                for (label, keep) in [("seen twice", 2..3), ("seen 3+ times", 3..usize::MAX)] {
                    let picked: Vec<Point3<f64>> = moved
                        .iter()
                        .zip(&refinement.views_per_point)
                        .filter(|(p, v)| keep.contains(*v) && over_model(p))
                        .map(|(p, _)| *p)
                        .collect();
                    let (median, p90, near) = summary(distances(&picked));
                    footprint_line += &format!(
                        "\n    {label}: {} points, median {median:.2} m, p90 {p90:.2} m, {:.0} % within 0.5 m",
                        picked.len(),
                        100.0 * near
                    );
                }
                let centroid = utm.iter().map(|p| p.coords).sum::<nalgebra::Vector3<f64>>() / utm.len() as f64;
                let offset_m = (icp.reference_from_current * Point3::from(centroid) - Point3::from(centroid)).norm();
                let degrees = icp.reference_from_current.isometry.rotation.angle().to_degrees();
                format!("{offset_m:.2}, {degrees:.2} | {median:.2} / {p90:.2}, {:.0} %", 100.0 * near)
            }
            Err(e) => format!("refused: {e} | –"),
        };
        println!(
            "| {mode:?} | {}/{} | {} | {:.2} → {:.2} | {:.1} → {:.1} | {refine_s:.1} | {raw_median:.2} / {raw_p90:.2}, \
             {:.0} % | {icp_column} |",
            written.frames_kept,
            imported.frames,
            refinement.points.len(),
            refinement.before.median_px,
            refinement.after.median_px,
            imported.focal_px,
            transforms["fl_x"].as_f64().unwrap_or(f64::NAN),
            100.0 * raw_near,
        );
        if !footprint_line.is_empty() {
            println!("{footprint_line}");
        }
        if let Some(a) = refinement.alignment {
            println!(
                "  keypoints aligned: {} (median shift {:.2} px), left as detected: {}",
                a.aligned, a.median_shift_px, a.kept
            );
        }
        if let Some(c) = refinement.completion {
            println!(
                "  tracks completed: {} observations added to {} tracks ({} tried)",
                c.added, c.tracks_extended, c.tried
            );
        }
        let moved: Vec<String> = refinement
            .frames
            .iter()
            .filter_map(|f| {
                let (prior, refined) = (f.prior.inverse(), f.refined?.inverse());
                let metres = (refined.translation.vector - prior.translation.vector).norm();
                let degrees = refined.rotation.angle_to(&prior.rotation).to_degrees();
                (metres > 3.0 * prior_sigma_m || degrees > 3.0 * prior_sigma_deg)
                    .then(|| format!("{} {metres:.1} m {degrees:.1}°", f.file_path))
            })
            .collect();
        println!(
            "  moved beyond 3 σ of their priors: {}",
            if moved.is_empty() { "none".into() } else { moved.join(", ") }
        );
        for f in refinement.frames.iter().filter(|f| f.rejected.is_some()) {
            println!("  rejected {}: {}", f.file_path, f.rejected.as_deref().unwrap_or_default());
        }
    }
    Ok(())
}
