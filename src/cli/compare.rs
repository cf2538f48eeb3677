//! `twinspect compare REFERENCE CURRENT --out DIR`: read two point clouds of
//! the same structure, align the current one to the reference (ICP with
//! scale), compare them point by point, and write the report — all files or,
//! on any error, none. The pipeline is [`crate::inspection::compare_files`];
//! `twinspect inspect` shares it, its options ([`CompareFlags`]) and the
//! summary printed here ([`print_outcome`]).

use std::path::{Path, PathBuf};

use clap::Args;

use crate::inspection::{self, CompareOptions, CompareOutcome, TruthFiles};

/// Arguments of `twinspect compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Reference model (PLY, PCD, LAS or LAZ), metres.
    reference: PathBuf,
    /// Current model (PLY, PCD, LAS or LAZ), in any frame and scale.
    current: PathBuf,
    /// Output folder for the report: report.json, the deviation PLYs, PNG views, histogram and report.html (created if missing).
    #[arg(long, short)]
    out: PathBuf,
    #[command(flatten)]
    flags: CompareFlags,
}

/// The comparison options `compare` and `inspect` share.
#[derive(Debug, Args)]
pub struct CompareFlags {
    /// Normal-distance threshold, metres (default: chosen from the aligned clouds' noise).
    #[arg(long)]
    threshold_m: Option<f64>,
    /// Smallest defect reported, m² (default: a square of four normal thresholds on a side).
    /// A defect narrower than that square's side must also stand off the other model by the side.
    #[arg(long)]
    min_defect_area_m2: Option<f64>,
    /// Smallest side of the default smallest defect, metres: what the models resolve sideways.
    /// Default: 1.5 × the coarser resolution that the files record (`twinspect reconstruct`
    /// writes it into its PLY), or 0 (the threshold alone) for clouds that record none.
    #[arg(long, conflicts_with = "min_defect_area_m2")]
    min_defect_side_m: Option<f64>,
    /// Weak threshold of the hysteresis growth, as a fraction of the strong one, in (0, 1]:
    /// points next to a change that pass it join the change; 1 turns the growth off.
    /// Default: 0.75, or 1 when either model records its resolution (a reconstruction,
    /// whose blurred rims growth would add).
    #[arg(long)]
    weak_threshold: Option<f64>,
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

impl CompareFlags {
    /// The library's options.
    pub fn options(&self) -> CompareOptions {
        let truth = match (&self.truth_reference, &self.truth_current) {
            (Some(reference), Some(current)) => {
                Some(TruthFiles { reference: reference.clone(), current: current.clone() })
            }
            _ => None,
        };
        CompareOptions {
            threshold_m: self.threshold_m,
            min_defect_area_m2: self.min_defect_area_m2,
            min_defect_side_m: self.min_defect_side_m,
            weak_threshold_fraction: self.weak_threshold,
            estimate_scale: !self.no_scale,
            start_at_identity: self.aligned,
            truth,
        }
    }
}

pub fn run(args: &CompareArgs) -> anyhow::Result<()> {
    let outcome = inspection::compare_files(&args.reference, &args.current, &args.flags.options())?;
    crate::fs_atomic::write_all(&args.out, &outcome.files)?;
    print_outcome(&outcome, &args.out);
    Ok(())
}

/// Prints the alignment, threshold, defects, metrics and timings of a comparison whose report went to `out`.
pub fn print_outcome(outcome: &CompareOutcome, out: &Path) {
    let (registration, comparison) = (&outcome.registration, &outcome.comparison);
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
    if let Some(m) = &outcome.metrics {
        println!(
            "vs ground truth: point precision {:.3}, recall {:.3}; defect precision {:.2}, recall {:.2}",
            m.points.precision, m.points.recall, m.defects.precision, m.defects.recall
        );
    }
    let t = &outcome.timings;
    println!(
        "times: read {:.2} s, register {:.2} s, compare {:.2} s; wrote {} files to {}",
        t.read_s,
        t.register_s,
        t.compare_s,
        outcome.files.len(),
        out.display()
    );
}
