//! `twinspect compare REFERENCE CURRENT --out DIR`: read two point clouds of
//! the same structure, align the current one to the reference (ICP with
//! scale), compare them point by point, and write the report — all files or,
//! on any error, none.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use sha2::{Digest, Sha256};

use crate::cloud::{self, PointCloud};
use crate::compare::{self, CompareParams};
use crate::registration::{self, InitialGuess, RegistrationConfig};
use crate::report::{self, InputFile, ReportInputs, Timings};

/// Arguments of `twinspect compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Reference model (PLY, PCD, LAS or LAZ), metres.
    reference: PathBuf,
    /// Current model (PLY, PCD, LAS or LAZ), in any frame and scale.
    current: PathBuf,
    /// Output folder for report.json and the deviation PLYs (created if missing).
    #[arg(long, short)]
    out: PathBuf,
    /// Normal-distance threshold, metres (default: chosen from the aligned clouds' noise).
    #[arg(long)]
    threshold_m: Option<f64>,
    /// Rigid alignment only (the clouds share a scale).
    #[arg(long)]
    no_scale: bool,
    /// Start ICP at the identity instead of the coarse alignment (clouds already roughly aligned).
    #[arg(long)]
    aligned: bool,
    /// Ground truth of the reference: one 0/1 label per point, one per line, in input order.
    #[arg(long, requires = "truth_current")]
    truth_reference: Option<PathBuf>,
    /// Ground truth of the current cloud: one 0/1 label per point, one per line, in input order.
    #[arg(long, requires = "truth_reference")]
    truth_current: Option<PathBuf>,
}

fn read_cloud(path: &Path) -> anyhow::Result<(PointCloud, InputFile)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read point cloud {}", path.display()))?;
    let sha256 = format!("{:x}", Sha256::digest(&bytes));
    let cloud = cloud::read(path)?;
    if cloud.len() < 10 {
        anyhow::bail!("{}: {} points; a comparison needs at least 10", path.display(), cloud.len());
    }
    let file = InputFile { path: path.display().to_string(), sha256, points: cloud.len() };
    Ok((cloud, file))
}

/// Reads one 0/1 label per line.
fn read_labels(path: &Path) -> anyhow::Result<Vec<bool>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read labels {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| match l.trim() {
            "0" => Ok(false),
            "1" => Ok(true),
            other => anyhow::bail!("{}:{}: expected 0 or 1, found {other:?}", path.display(), i + 1),
        })
        .collect()
}

pub fn run(args: &CompareArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let ((reference, reference_file), (current, current_file)) =
        (read_cloud(&args.reference)?, read_cloud(&args.current)?);
    let truth = match (&args.truth_reference, &args.truth_current) {
        (Some(r), Some(c)) => Some((read_labels(r)?, read_labels(c)?)),
        _ => None,
    };
    let read_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let config = RegistrationConfig {
        estimate_scale: !args.no_scale,
        initial: if args.aligned { InitialGuess::Identity } else { InitialGuess::Auto },
        ..RegistrationConfig::default()
    };
    let registration = registration::register(&reference, &current, &config)
        .with_context(|| format!("aligning {} to {}", args.current.display(), args.reference.display()))?;
    let current_aligned = current.transformed(&registration.reference_from_current);
    let register_s = started.elapsed().as_secs_f64();
    tracing::info!(
        scale = registration.scale,
        rmse_m = registration.rmse_m,
        converged = registration.converged,
        "aligned"
    );

    let started = Instant::now();
    let mut params = CompareParams::default();
    params.threshold.explicit_m = args.threshold_m;
    let comparison = compare::compare(&reference, &current_aligned, &params)?;
    let compare_s = started.elapsed().as_secs_f64();

    let metrics = match &truth {
        Some((truth_reference, truth_current)) => Some(compare::metrics::evaluate(
            &comparison,
            &reference,
            &current_aligned,
            truth_reference,
            truth_current,
            compare::metrics::DEFAULT_COVERAGE,
        )?),
        None => None,
    };
    let summary = metrics;
    let files = report::render(&ReportInputs {
        reference_file,
        current_file,
        reference: &reference,
        current_aligned: &current_aligned,
        registration: &registration,
        comparison: &comparison,
        metrics: summary,
        timings: Timings { read_s, register_s, compare_s },
    })?;
    crate::fs_atomic::write_all(&args.out, &files)?;

    println!(
        "aligned: scale {:.5}, RMSE {:.4} m, {:.1} % inliers{}",
        registration.scale,
        registration.rmse_m,
        registration.inlier_fraction * 100.0,
        if registration.converged { "" } else { " (ICP stopped at its iteration limit)" }
    );
    println!("threshold: {:.4} m (noise σ {:.4} m)", comparison.threshold.normal_m, comparison.threshold.noise_sigma_m);
    println!("{} defect(s):", comparison.defects.len());
    for d in &comparison.defects {
        println!(
            "  #{:<3} {:<9} at ({:.2}, {:.2}, {:.2}) m, {} points, {:.3} m², max deviation {:.3} m",
            d.id,
            d.kind.name(),
            d.centroid.x,
            d.centroid.y,
            d.centroid.z,
            d.point_count(),
            d.area_m2,
            d.max_deviation_m
        );
    }
    if let Some(m) = &summary {
        println!(
            "vs ground truth: point precision {:.3}, recall {:.3}; defect precision {:.2}, recall {:.2}",
            m.points.precision, m.points.recall, m.defects.precision, m.defects.recall
        );
    }
    println!(
        "times: read {read_s:.2} s, register {register_s:.2} s, compare {compare_s:.2} s; wrote {} files to {}",
        files.len(),
        args.out.display()
    );
    Ok(())
}
