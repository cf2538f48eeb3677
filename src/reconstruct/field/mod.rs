//! The `field` backend, the paper's method run natively on the CPU: a
//! radiance field on an explicit voxel grid (density and colour, as in
//! DVGO and Plenoxels) over the structure's volume and a contracted shell
//! for the rest of the world ([`grid`]), volume-rendered ([`render`]) and
//! trained on the capture's pixels with sparse Adam, coarse to fine
//! ([`train`], [`optimise`]), with a learned background ([`background`]) and
//! exposure per image; then rendered back into depth maps whose consistent
//! points are the cloud ([`extract`]). One view in ten is held out: its
//! render's PSNR measures the field. The trained field, the held-out
//! renders and a summary are written beside the cloud ([`checkpoint`],
//! [`output`]). The `hybrid` backend is the same field started from
//! multi-view stereo ([`prior`]): carved free space and a seeded surface,
//! so it needs a fraction of the steps.

// The colour channels of parallel arrays (raw, activated, gradient) are
// indexed together; iterator chains over three arrays read worse.
#![allow(clippy::needless_range_loop)]

pub mod background;
pub mod checkpoint;
pub mod extract;
pub mod grid;
pub mod occupancy;
pub mod optimise;
pub mod output;
pub mod prior;
pub mod render;
pub mod train;

use std::path::Path;
use std::time::Instant;

use super::input::View;
use super::{Preset, Progress, ReconstructError, ReconstructOptions, Reconstruction, StageTimes};
use render::Field;
use train::{TrainParams, TrainReport};

/// The field backend's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldParams {
    /// The training schedule.
    pub train: TrainParams,
    /// Every n-th view is held out for the PSNR (0 = none).
    pub holdout_every: usize,
    /// The field's inner box is the structure's volume grown by this fraction per side.
    pub volume_margin: f64,
    /// Start from multi-view stereo (the `hybrid` backend).
    pub stereo_prior: bool,
}

impl FieldParams {
    /// The settings of a preset.
    pub fn for_preset(preset: Preset) -> FieldParams {
        let base = TrainParams::default();
        let train = match preset {
            Preset::Fast => {
                TrainParams { final_points: 128, stages: vec![(0.25, 400), (0.5, 600), (1.0, 800)], ..base }
            }
            Preset::Standard => base,
            Preset::High => {
                TrainParams { final_points: 256, stages: vec![(0.25, 800), (0.5, 1200), (1.0, 3000)], ..base }
            }
        };
        FieldParams { train, holdout_every: 10, volume_margin: 0.1, stereo_prior: false }
    }

    /// The `hybrid` backend's settings of a preset: the field's resolution,
    /// no coarsest stage (the stereo prior gives the shape), a third of the steps.
    pub fn hybrid_for_preset(preset: Preset) -> FieldParams {
        let field = FieldParams::for_preset(preset);
        let stages = match preset {
            Preset::Fast => vec![(0.5, 200), (1.0, 400)],
            Preset::Standard => vec![(0.5, 300), (1.0, 700)],
            Preset::High => vec![(0.5, 500), (1.0, 1500)],
        };
        FieldParams { train: TrainParams { stages, ..field.train }, stereo_prior: true, ..field }
    }
}

/// A held-out view rendered from the field.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldOutView {
    /// The frame's `file_path`.
    pub file_path: String,
    /// Its render against the capture, dB.
    pub psnr_db: f64,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// The render, 8-bit RGB rows.
    pub rgb8: Vec<u8>,
}

/// The field backend's result.
#[derive(Debug)]
pub struct FieldReconstruction {
    /// The cloud and its bookkeeping.
    pub reconstruction: Reconstruction,
    /// The trained field.
    pub field: Field,
    /// Held-out views with their PSNR.
    pub heldout: Vec<HeldOutView>,
    /// How training went.
    pub train: TrainReport,
    /// Seconds spent rendering the held-out views.
    pub heldout_s: f64,
}

impl FieldReconstruction {
    /// Mean held-out PSNR, dB (`None` without held-out views).
    pub fn mean_psnr_db(&self) -> Option<f64> {
        (!self.heldout.is_empty())
            .then(|| self.heldout.iter().map(|h| h.psnr_db).sum::<f64>() / self.heldout.len() as f64)
    }
}

/// Multi-view stereo on the training views, as the hybrid field's prior.
fn stereo_prior(
    views: &[View],
    bounds: &super::bounds::Bounds,
    options: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<prior::Prior, ReconstructError> {
    progress.stage("stereo prior", views.len());
    let maps = super::mvs::depth_maps(views, bounds, &options.mvs, progress);
    if progress.cancelled() {
        return Err(ReconstructError::Cancelled);
    }
    let stereo = super::stereo_cloud(views, &maps, bounds, true)?;
    // Fewer than ten stereo points: nothing to seed, only what the depths carve.
    Ok(prior::Prior { depths: stereo.confirmed, surface: stereo.cloud.unwrap_or_default() })
}

/// Reconstructs the capture in `dir` with the `field` backend (or `hybrid`,
/// with [`FieldParams::stereo_prior`]).
pub fn reconstruct_field(
    dir: &Path,
    options: &ReconstructOptions,
    params: &FieldParams,
    progress: &dyn Progress,
) -> Result<FieldReconstruction, ReconstructError> {
    let (capture, read_s) = super::read_stage(dir, options, progress)?;
    let path = capture.transforms_path.display().to_string();
    let bounds = super::resolve_bounds(options.bounds, &capture)?;
    let is_heldout = |i: usize| params.holdout_every > 0 && i % params.holdout_every == params.holdout_every / 2;
    type Numbered = Vec<(usize, View)>;
    let (heldout_views, views): (Numbered, Numbered) =
        capture.views.into_iter().enumerate().partition(|(i, _)| is_heldout(*i));
    let views: Vec<View> = views.into_iter().map(|(_, v)| v).collect();
    if views.len() < 3 {
        return Err(ReconstructError::TooFewViews { path, views: views.len() });
    }
    let margin = (bounds.max - bounds.min) * params.volume_margin;
    let inner = crate::cloud::Aabb { min: bounds.min - margin, max: bounds.max + margin };
    let started = Instant::now();
    let prior = if params.stereo_prior { Some(stereo_prior(&views, &bounds, options, progress)?) } else { None };
    let prior_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let refs: Vec<&View> = views.iter().collect();
    let (field, report) =
        train::train(&refs, &inner, &params.train, prior.as_ref(), progress).ok_or(ReconstructError::Cancelled)?;
    let train_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let near_m = 2.0 * field.grid.lattice.voxel_m();
    progress.stage("held-out", heldout_views.len());
    // Their own exposure is unknown: the training views' mean stands for it.
    let exposure = report.mean_exposure();
    let heldout: Vec<HeldOutView> = heldout_views
        .iter()
        .map(|(_, view)| {
            let render = extract::render_view(&field, view, near_m, &exposure);
            progress.advance();
            HeldOutView {
                file_path: view.file_path.clone(),
                psnr_db: extract::psnr_db(&render.rgb, &view.rgb),
                width: render.width,
                height: render.height,
                rgb8: extract::to_rgb8(&render),
            }
        })
        .collect();
    let heldout_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let maps = extract::depth_maps(&field, &views, &bounds, progress);
    if progress.cancelled() {
        return Err(ReconstructError::Cancelled);
    }
    let depth_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    progress.stage("fusion", 1);
    let cloud = extract::points(&field, &views, &maps, &bounds)?;
    if cloud.len() < 10 {
        return Err(ReconstructError::Empty(path));
    }
    progress.advance();
    let fuse_s = started.elapsed().as_secs_f64();
    Ok(FieldReconstruction {
        reconstruction: Reconstruction {
            pixel_footprint_m: super::footprint::pixel_footprint_m(&views, &cloud.positions).unwrap_or(0.0),
            cloud,
            bounds,
            views: views.len(),
            skipped: capture.skipped,
            times: StageTimes { read_s, prior_s, train_s, depth_s, fuse_s },
        },
        field,
        heldout,
        train: report,
        heldout_s,
    })
}
