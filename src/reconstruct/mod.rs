//! Embedded reconstruction: a dense, coloured point cloud with normals from
//! a capture's images and poses (any nerfstudio-style `transforms.json`).
//!
//! The `mvs` backend is the geometric path: plane-sweep multi-view stereo
//! per view ([`mvs`]), fused by geometric consistency ([`fusion`]), cropped
//! to the scene volume ([`bounds`]), outliers removed. The `field` backend
//! is the radiance field, NeRF's approach on an explicit grid ([`field`]).
//! The `nerfstudio` backend hands the capture to nerfstudio on a GPU
//! machine and maps its export back ([`nerfstudio`]).

pub mod bounds;
pub mod evaluate;
pub mod field;
pub mod footprint;
pub mod fusion;
pub mod input;
pub mod mvs;
pub mod nerfstudio;
pub mod slant;

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::cloud::{CloudError, PointCloud, filter};
use bounds::Bounds;
use fusion::FusionParams;
use input::InputError;
use mvs::MvsParams;

/// Speed against detail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Images at most 320 px, 96 fronto-parallel depth planes.
    Fast,
    /// Images at most 640 px, 96 fronto-parallel and 48 ground-parallel planes.
    Standard,
    /// Images at most 1024 px, 160 fronto-parallel and 48 ground-parallel
    /// planes, more neighbours.
    High,
}

impl Preset {
    /// The name `--preset` takes.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Fast => "fast",
            Preset::Standard => "standard",
            Preset::High => "high",
        }
    }

    /// Longest image side, pixels.
    pub fn max_side_px(self) -> u32 {
        match self {
            Preset::Fast => 320,
            Preset::Standard => 640,
            Preset::High => 1024,
        }
    }

    /// The plane-sweep settings.
    pub fn mvs(self) -> MvsParams {
        let base = MvsParams::default();
        match self {
            // 96 planes, not 48: with 48 the simulator tower's 12 cm dent came
            // out 5.4 cm deep at its centre (8.5 cm with 96) and σ̂ 12.8 mm
            // (9.4 mm), so the dent was lost in the noise. The depth maps cost
            // 1.6× as much (tower: 38 → 61 s a flight on 2 cores).
            // No ground-parallel planes: at 13 mm pixel footprints the
            // fronto-parallel window's shear on a seat seen from 45° stays
            // under the comparison's threshold, and in the demo (2026-12-24)
            // they cost a quarter more reconstruction time, left the chair's
            // recall where it was (0.888 against 0.886) and found more of the
            // tower's dented panel: 1 090 of its points lie where the dent is
            // shallower than the truth's least change (1 % of the diagonal,
            // 10.9 cm; their deviations' median 5–7 cm), so the point
            // precision fell to 0.940 (0.967 without).
            // No slanted-plane refinement: the demo's tower and dog figures
            // (README) were measured without it, and the tower's point
            // precision sits on its target.
            // Nor the lower texture floor: without the refinement's
            // edge-aware windows it added a false patch to the chair's demo
            // (README).
            Preset::Fast => MvsParams {
                depth_planes: 96,
                window_radius: 2,
                ground_planes: 0,
                refine_passes: 0,
                min_texture: 0.01,
                ..base
            },
            Preset::Standard => base,
            // The 48 ground planes it had before the standard went to 32.
            Preset::High => MvsParams { depth_planes: 160, ground_planes: 48, neighbours: 6, best_of: 3, ..base },
        }
    }
}

/// Where the scene volume comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoundsSource {
    /// Given (a structure spec or explicit corners).
    Given(Bounds),
    /// The capture's own scene box when it has one (a `twinspect fly`
    /// dataset does), else the cameras' common view point.
    Auto,
}

/// What a reconstruction needs besides the capture.
#[derive(Debug, Clone, Copy)]
pub struct ReconstructOptions {
    /// Longest image side, pixels (larger images are scaled down).
    pub max_side_px: u32,
    /// The plane sweep.
    pub mvs: MvsParams,
    /// The scene volume.
    pub bounds: BoundsSource,
}

impl ReconstructOptions {
    /// The settings of `preset` over `bounds`.
    pub fn new(preset: Preset, bounds: BoundsSource) -> Self {
        ReconstructOptions { max_side_px: preset.max_side_px(), mvs: preset.mvs(), bounds }
    }
}

/// Seconds per stage.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StageTimes {
    /// Reading and undistorting the images.
    pub read_s: f64,
    /// Multi-view stereo run as the hybrid field's prior (0 otherwise).
    pub prior_s: f64,
    /// Training the radiance field (0 for multi-view stereo).
    pub train_s: f64,
    /// Depth maps.
    pub depth_s: f64,
    /// Fusion, thinning and outlier removal.
    pub fuse_s: f64,
}

/// The result.
#[derive(Debug)]
pub struct Reconstruction {
    /// The cloud, in the capture's world frame.
    pub cloud: PointCloud,
    /// The volume used.
    pub bounds: Bounds,
    /// Views used.
    pub views: usize,
    /// Frames skipped, with reasons.
    pub skipped: Vec<(String, String)>,
    /// Metres one pixel of the images (at the size reconstructed) covers on
    /// the surface found, typically ([`footprint::pixel_footprint_m`]); 0
    /// when no view sees the cloud.
    pub pixel_footprint_m: f64,
    /// Seconds per stage.
    pub times: StageTimes,
}

/// Why a reconstruction failed.
#[derive(Debug, thiserror::Error)]
pub enum ReconstructError {
    /// The capture cannot be read.
    #[error(transparent)]
    Input(#[from] InputError),
    /// The cameras give no volume (e.g. all looking the same way) and none was given.
    #[error("{0}: the cameras share no view point (a nadir survey?): give the volume with --spec or --bounds")]
    NoBounds(String),
    /// Too few views to match.
    #[error("{path}: {views} usable (training) view(s); reconstruction needs at least 3")]
    TooFewViews {
        /// transforms.json.
        path: String,
        /// How many.
        views: usize,
    },
    /// The reconstruction found nothing.
    #[error("{0}: no surface was found inside the volume (is it where the cameras look? see --bounds or --spec)")]
    Empty(String),
    /// A cloud operation failed.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// nerfstudio is missing or failed.
    #[error(transparent)]
    Nerfstudio(#[from] nerfstudio::NerfstudioError),
    /// Stopped by the caller (Ctrl-C); nothing was written.
    #[error("stopped before the end: nothing written")]
    Cancelled,
}

/// What a long reconstruction tells its caller, and asks it.
pub trait Progress: Sync {
    /// A stage of `total` steps begins.
    fn stage(&self, name: &str, total: usize);
    /// One step of the stage is done.
    fn advance(&self);
    /// Whether the caller wants it to stop (checked between steps).
    fn cancelled(&self) -> bool;
}

/// No progress shown, never cancelled.
pub struct Silent;

impl Progress for Silent {
    fn stage(&self, _name: &str, _total: usize) {}
    fn advance(&self) {}
    fn cancelled(&self) -> bool {
        false
    }
}

/// The volume to reconstruct: the one given, else the capture's own scene
/// box, else the cameras' common view.
fn resolve_bounds(source: BoundsSource, capture: &input::Capture) -> Result<Bounds, ReconstructError> {
    match (source, capture.scene_box) {
        (BoundsSource::Given(b), _) | (BoundsSource::Auto, Some(b)) => Ok(b),
        (BoundsSource::Auto, None) => bounds::from_cameras(&capture.views, 0.5)
            .ok_or_else(|| ReconstructError::NoBounds(capture.transforms_path.display().to_string())),
    }
}

/// The reading stage: the capture at the options' image size, and its seconds.
fn read_stage(
    dir: &Path,
    options: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<(input::Capture, f64), ReconstructError> {
    let started = Instant::now();
    progress.stage("reading", 1);
    let capture = input::read_capture(dir, options.max_side_px)?;
    progress.advance();
    Ok((capture, started.elapsed().as_secs_f64()))
}

/// What [`stereo_cloud`] makes of the depth maps.
pub(crate) struct StereoCloud {
    /// The cloud: fused, thinned to 1/1500 of the volume's diagonal,
    /// outliers removed; `None` when fewer than ten points agree.
    pub cloud: Option<PointCloud>,
    /// Per view, the depths that neighbours agreed on (0 elsewhere); empty
    /// unless asked for.
    pub confirmed: Vec<mvs::DepthMap>,
}

/// The `mvs` backend's cloud of the depth maps of `views`, with the
/// confirmed depth maps when `confirm` is set (the hybrid's prior carves
/// with them).
pub(crate) fn stereo_cloud(
    views: &[input::View],
    maps: &[mvs::DepthMap],
    bounds: &Bounds,
    confirm: bool,
) -> Result<StereoCloud, CloudError> {
    let fusion = FusionParams { voxel_m: bounds.diagonal_m() / 1500.0, ..FusionParams::default() };
    let (fused, confirmed) = fusion::fuse_views(views, maps, &fusion, confirm)?;
    let cloud = if fused.len() < 10 { None } else { Some(filter::remove_statistical_outliers(&fused, 16, 2.5)?) };
    Ok(StereoCloud { cloud, confirmed })
}

/// Pixel footprints per voxel edge of the final thinning: two points per
/// footprint each way, the sampling that still resolves what the images do.
pub const POINTS_PER_FOOTPRINT: f64 = 2.0;

/// `cloud` thinned on a voxel grid of half its pixel footprint, with that
/// footprint (0 when no view sees the cloud): every view adds its points
/// where the views overlap, so from well-refined poses a surface seen by a
/// dozen views holds several points per pixel footprint, and the extra ones
/// add comparison time and no detail (the dog from refined poses: 2.8 mm
/// spacing at a 14.6 mm footprint, 770k points).
fn thinned_to_footprint(views: &[input::View], cloud: PointCloud) -> Result<(PointCloud, f64), CloudError> {
    match footprint::pixel_footprint_m(views, &cloud.positions) {
        Some(f) if f > 0.0 => Ok((crate::cloud::voxel::downsample(&cloud, f / POINTS_PER_FOOTPRINT)?, f)),
        _ => Ok((cloud, 0.0)),
    }
}

/// Reconstructs the capture in `dir` with the `mvs` backend.
pub fn reconstruct_mvs(
    dir: &Path,
    options: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<Reconstruction, ReconstructError> {
    let (capture, read_s) = read_stage(dir, options, progress)?;
    let path = capture.transforms_path.display().to_string();
    if capture.views.len() < 3 {
        return Err(ReconstructError::TooFewViews { path, views: capture.views.len() });
    }
    let bounds = resolve_bounds(options.bounds, &capture)?;
    let started = Instant::now();
    progress.stage("depth maps", capture.views.len());
    let maps = mvs::depth_maps(&capture.views, &bounds, &options.mvs, progress);
    if progress.cancelled() {
        return Err(ReconstructError::Cancelled);
    }
    let depth_s = started.elapsed().as_secs_f64();
    progress.stage("fusion", 1);
    let started = Instant::now();
    let fused = stereo_cloud(&capture.views, &maps, &bounds, false)?.cloud.ok_or(ReconstructError::Empty(path))?;
    let (mut cloud, pixel_footprint_m) = thinned_to_footprint(&capture.views, fused)?;
    // A depth comes from a whole matching window: nothing narrower than one
    // window on the surface is resolved sideways (the comparison's least
    // defect side follows from this, see `inspection`).
    cloud.resolution_m = (pixel_footprint_m > 0.0).then_some(options.mvs.window_px() as f64 * pixel_footprint_m);
    let fuse_s = started.elapsed().as_secs_f64();
    progress.advance();
    Ok(Reconstruction {
        pixel_footprint_m,
        cloud,
        bounds,
        views: capture.views.len(),
        skipped: capture.skipped,
        times: StageTimes { read_s, prior_s: 0.0, train_s: 0.0, depth_s, fuse_s },
    })
}
