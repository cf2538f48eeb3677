//! `twinspect refine CAPTURE_DIR [--out DIR] [--prior-horizontal-m M
//! --prior-vertical-m M --prior-attitude-deg D] [--intrinsics
//! fixed|focal|full] [--start auto|images|priors] [--no-keypoint-alignment] [--no-track-completion] [--max-keypoints N]
//! [--neighbours N]`: bundle
//! adjustment of the capture's poses with the telemetry as priors.

use std::path::{Path, PathBuf};

use super::reconstruct::Bar;
use crate::refine::{
    self, RefineOptions, StartFrom, bundle::PriorSigma, completion::CompletionParams, intrinsics::IntrinsicsMode,
    output, photometric::AlignParams,
};

/// The adjustment's settings as `refine`, `reconstruct --refine` and `fly
/// --refine` take them: the telemetry's uncertainty (one σ) and which
/// intrinsics are refined.
#[derive(Debug, Clone, clap::Args)]
pub struct AdjustmentArgs {
    /// Horizontal position uncertainty of the telemetry, metres (one σ: RTK ≈ 0.02, plain GNSS ≈ 1–2).
    #[arg(long, default_value_t = 1.0, value_parser = positive)]
    prior_horizontal_m: f64,
    /// Vertical position uncertainty, metres (one σ).
    #[arg(long, default_value_t = 1.5, value_parser = positive)]
    prior_vertical_m: f64,
    /// Camera attitude uncertainty (vehicle attitude and gimbal), degrees (one σ).
    #[arg(long, default_value_t = 2.0, value_parser = positive)]
    prior_attitude_deg: f64,
    /// Refine the camera's intrinsics too (one camera for every frame): `focal` the focal
    /// length, `full` also the principal point and radial distortion (k1, k2); written
    /// into transforms.json.
    #[arg(long, value_enum, default_value_t = IntrinsicsMode::Fixed)]
    intrinsics: IntrinsicsMode,
    /// Where the adjustment starts: `images` from the poses the matched pairs' own motions imply,
    /// tied to the telemetry (attitude priors the images contradict are left out, and
    /// refine.json says which), `priors` from the telemetry as it is, `auto` from the images
    /// when --prior-attitude-deg is wider than 0.5° (a pair's relative rotation), else the priors.
    #[arg(long, value_enum, default_value_t = StartFrom::Auto)]
    start: StartFrom,
    /// Keep the keypoints where the detector put them instead of aligning each track's image
    /// patches onto one point before the final adjustment.
    #[arg(long)]
    no_keypoint_alignment: bool,
    /// Add no observations where matching found none, instead of looking for each track's patch
    /// in the frames that should see its point (off, too, without the keypoint alignment).
    #[arg(long)]
    no_track_completion: bool,
}

impl AdjustmentArgs {
    /// The refinement's options: these settings, the defaults otherwise.
    pub fn options(&self) -> RefineOptions {
        RefineOptions {
            prior: PriorSigma {
                horizontal_m: self.prior_horizontal_m,
                vertical_m: self.prior_vertical_m,
                attitude_deg: self.prior_attitude_deg,
            },
            intrinsics: self.intrinsics,
            start: self.start,
            align: (!self.no_keypoint_alignment).then(AlignParams::default),
            complete: (!self.no_track_completion).then(CompletionParams::default),
            ..RefineOptions::default()
        }
    }
}

/// `twinspect refine`.
#[derive(Debug, clap::Args)]
pub struct RefineArgs {
    /// Folder with transforms.json and its images (ours or any nerfstudio-style capture).
    capture_dir: PathBuf,
    /// Write the refined dataset here (a new or empty folder; the images are copied) instead of in place.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    adjustment: AdjustmentArgs,
    /// Keypoints per frame.
    #[arg(long, default_value_t = 2000)]
    max_keypoints: usize,
    /// Each frame is matched with up to this many neighbours (by prior position and viewing direction).
    #[arg(long, default_value_t = 8)]
    neighbours: usize,
}

fn positive(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number, got {text:?}")),
    }
}

/// Runs `twinspect refine`.
pub fn run(args: &RefineArgs) -> anyhow::Result<()> {
    let mut options = args.adjustment.options();
    options.features.max_keypoints = args.max_keypoints;
    options.matching.neighbours = args.neighbours;
    let progress = Bar::with_ctrl_c();
    let result = refine::refine(&args.capture_dir, &options, &progress);
    progress.bar.finish_and_clear();
    let refinement = result?;
    for warning in &refinement.warnings {
        tracing::warn!("{warning}");
    }
    for frame in &refinement.frames {
        if let Some(reason) = &frame.rejected {
            tracing::warn!("rejected {}: {reason}", frame.file_path);
        }
    }
    let written = output::write(&refinement, args.out.as_deref())?;
    println!(
        "{}: {} frames refined, {} rejected; {} points from {} of {} frame pairs; reprojection median {:.2} px → {:.2} px \
         (95th percentile {:.2} → {:.2})",
        written.dir.display(),
        written.frames_kept,
        written.frames_rejected,
        refinement.points.len(),
        refinement.pairs.len(),
        refinement.candidate_pairs,
        refinement.before.median_px,
        refinement.after.median_px,
        refinement.before.p95_px,
        refinement.after.p95_px,
    );
    Ok(())
}

/// Refines the capture in `dir` in place (its telemetry poses kept as
/// transforms.prior.json) with the default matching and `adjustment`; returns
/// a one-line summary. On an error the progress bar is finished; on
/// success it is left to the caller's next stage.
pub(super) fn refine_in_place(dir: &Path, adjustment: &AdjustmentArgs, progress: &Bar) -> anyhow::Result<String> {
    let options = adjustment.options();
    let outcome = refine::refine(dir, &options, progress)
        .map_err(anyhow::Error::from)
        .and_then(|r| Ok((output::write(&r, None)?, r)));
    let (written, refinement) = outcome.inspect_err(|_| progress.bar.finish_and_clear())?;
    for warning in &refinement.warnings {
        tracing::warn!("{warning}");
    }
    Ok(format!(
        "refined {}: {} frames kept, {} rejected; reprojection median {:.2} px → {:.2} px",
        written.dir.display(),
        written.frames_kept,
        written.frames_rejected,
        refinement.before.median_px,
        refinement.after.median_px,
    ))
}
