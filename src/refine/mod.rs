//! Pose refinement from the images: keypoints in every frame, matches
//! between frames the prior poses say overlap, geometric verification,
//! tracks, and a bundle adjustment that keeps the telemetry poses as
//! priors (COLMAP's pose-prior mapper and OpenSfM's GPS-constrained
//! adjustment do the same). Between its two rounds each track's keypoints
//! are aligned by their image patches onto one point ([`photometric`]) and
//! looked for in the frames where matching missed them ([`completion`]).
//! The refined poses stay in the capture's georeferenced frame at true
//! scale; a camera layout that leaves part of that frame to the priors
//! alone is reported ([`geometry`]).
//!
//! [`refine`] computes; [`output::write`] writes the refined dataset
//! (`transforms.json`, the original kept as `transforms.prior.json`,
//! `refine.json` and `sparse.ply`).

pub mod bundle;
pub mod completion;
pub mod epipolar;
pub mod evaluate;
pub mod features;
pub mod geometry;
pub mod intrinsics;
pub mod matching;
pub mod motion;
pub mod output;
pub mod photometric;
pub mod start;
pub mod tracks;

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Isometry3, Point3, Vector2};
use rayon::prelude::*;

use crate::reconstruct::Progress;
use crate::reconstruct::input::{self, InputError, View};
use bundle::{BundleParams, Pose, PriorSigma};
use completion::{CompletionParams, CompletionSummary};
use epipolar::RansacParams;
use features::{FeatureParams, Features};
use intrinsics::{Correction, IntrinsicsMode};
use matching::MatchParams;
use photometric::{AlignParams, AlignSummary};
use tracks::PairMatches;

/// The prior dataset's name once a refinement has replaced transforms.json
/// (the capture dataset writes its telemetry poses there from then on).
pub const PRIOR_NAME: &str = crate::capture::dataset::TRANSFORMS_PRIOR_FILE;

/// Everything the refinement can be told.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// Keypoints per frame.
    pub features: FeatureParams,
    /// Pairing and descriptor matching.
    pub matching: MatchParams,
    /// Geometric verification.
    pub ransac: RansacParams,
    /// A pair is kept with at least this many verified matches.
    pub min_pair_inliers: usize,
    /// The guided pass searches this far from each epipolar line, pixels.
    pub guided_max_px: f64,
    /// A frame is kept with at least this many observations after the adjustment.
    pub min_frame_observations: usize,
    /// Telemetry uncertainty (one σ).
    pub prior: PriorSigma,
    /// Frames are read scaled so their longer side is at most this.
    pub max_side_px: u32,
    /// Which intrinsics are refined with the poses (one camera for every frame).
    pub intrinsics: IntrinsicsMode,
    /// Where the adjustment starts from.
    pub start: StartFrom,
    /// Patch alignment of each track's keypoints before the second
    /// adjustment (`None`: the keypoints as detected).
    pub align: Option<AlignParams>,
    /// Before the second adjustment, a track is split where its
    /// observations do not meet within this many pixels of one point
    /// (`None`: the tracks as the matches chain them).
    pub split_tracks_px: Option<f64>,
    /// After the alignment, each track's point is looked for in the frames
    /// that should see it and have no observation of it (`None`: the
    /// tracks as matched). Needs `align`'s patches; off without it.
    pub complete: Option<CompletionParams>,
}

/// Where the bundle adjustment starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StartFrom {
    /// Whichever knows the attitude better: the images when the attitude
    /// prior's σ is wider than a pair's relative rotation
    /// ([`start::PAIR_ROTATION_SIGMA_DEG`]: consumer GNSS and IMU), the
    /// priors when it is not (RTK and a survey-grade IMU, where starting
    /// from the pairs would only add their error).
    Auto,
    /// The poses the verified pairs' motions imply, tied to the telemetry
    /// ([`start`]): robust when the telemetry is far off, and it leaves
    /// out attitude priors the images contradict.
    Images,
    /// The telemetry poses themselves.
    Priors,
}

impl StartFrom {
    /// `Images` or `Priors`: what `Auto` means for priors of `sigma`.
    pub fn resolved(self, sigma: &PriorSigma) -> StartFrom {
        match self {
            StartFrom::Auto if sigma.attitude_deg > start::PAIR_ROTATION_SIGMA_DEG => StartFrom::Images,
            StartFrom::Auto => StartFrom::Priors,
            other => other,
        }
    }
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            features: FeatureParams::default(),
            matching: MatchParams::default(),
            ransac: RansacParams::default(),
            min_pair_inliers: 20,
            guided_max_px: 3.0,
            min_frame_observations: 30,
            prior: PriorSigma { horizontal_m: 1.0, vertical_m: 1.5, attitude_deg: 2.0 },
            max_side_px: 2000,
            intrinsics: IntrinsicsMode::Fixed,
            start: StartFrom::Auto,
            align: Some(AlignParams::default()),
            split_tracks_px: Some(3.0),
            complete: Some(CompletionParams::default()),
        }
    }
}

/// Statistics of reprojection errors, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct ErrorStats {
    /// Median.
    pub median_px: f64,
    /// Mean.
    pub mean_px: f64,
    /// 95th percentile.
    pub p95_px: f64,
    /// How many observations.
    pub count: usize,
}

impl ErrorStats {
    /// The statistics of `errors` (any order).
    pub fn of(errors: &[f64]) -> ErrorStats {
        if errors.is_empty() {
            return ErrorStats::default();
        }
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        ErrorStats {
            median_px: percentile(&sorted, 0.5),
            mean_px: sorted.iter().sum::<f64>() / sorted.len() as f64,
            p95_px: percentile(&sorted, 0.95),
            count: sorted.len(),
        }
    }
}

/// The `q` quantile (nearest rank) of sorted values; NaN when there are none.
pub(crate) fn percentile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n => sorted[((n - 1) as f64 * q).round() as usize],
    }
}

/// One frame's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// Index in the prior's `frames` list.
    pub frame_index: usize,
    /// `file_path` as written there.
    pub file_path: String,
    /// The telemetry pose (camera from world, OpenCV axes).
    pub prior: Isometry3<f64>,
    /// The refined pose; `None` when the frame was rejected.
    pub refined: Option<Isometry3<f64>>,
    /// Why it was rejected.
    pub rejected: Option<String>,
    /// Keypoints found.
    pub keypoints: usize,
    /// Observations in the final adjustment.
    pub observations: usize,
    /// How far its attitude prior was from the rotation the images give
    /// it, degrees, when that was too far for the prior's σ and the
    /// adjustment left the prior out (its position prior stays).
    pub attitude_prior_rejected_deg: Option<f64>,
    /// This frame's reprojection error before and after (the before is the
    /// priors with the points triangulated from them).
    pub before: ErrorStats,
    /// After the adjustment.
    pub after: ErrorStats,
}

/// A verified pair.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PairResult {
    /// Frame indices (in the prior's list).
    pub frames: (usize, usize),
    /// Descriptor matches.
    pub matches: usize,
    /// Of which geometrically consistent.
    pub inliers: usize,
    /// Matches of the guided pass (along the epipolar lines of the poses
    /// after the first adjustment).
    pub guided_matches: usize,
}

/// Seconds per stage.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct RefineTimes {
    /// Reading the frames.
    pub read_s: f64,
    /// Keypoints and descriptors.
    pub features_s: f64,
    /// Matching and verification.
    pub matching_s: f64,
    /// Tracks, triangulation, keypoint alignment and the bundle adjustment.
    pub adjustment_s: f64,
}

/// The refinement's result.
#[derive(Debug, Clone)]
pub struct Refinement {
    /// The capture refined.
    pub capture_dir: PathBuf,
    /// The transforms file the priors came from.
    pub prior_name: String,
    /// Every frame of the prior, read or not.
    pub frames: Vec<FrameResult>,
    /// Verified pairs (only those kept).
    pub pairs: Vec<PairResult>,
    /// Candidate pairs considered.
    pub candidate_pairs: usize,
    /// The sparse points and their colours.
    pub points: Vec<Point3<f64>>,
    /// Colour of each point (from its first observation).
    pub colors: Vec<[u8; 3]>,
    /// Frames that observe each point once the adjustment is done (2 or
    /// more): a two-view point has no third view to check its match, so a
    /// wrong match along the epipolar line lands at any depth.
    pub views_per_point: Vec<usize>,
    /// All observations, before and after.
    pub before: ErrorStats,
    /// After the adjustment.
    pub after: ErrorStats,
    /// LM iterations over all rounds.
    pub iterations: usize,
    /// The priors' σ used.
    pub prior: PriorSigma,
    /// Which intrinsics were refined.
    pub intrinsics_mode: IntrinsicsMode,
    /// The correction found to the prior's intrinsics (zero when fixed).
    pub intrinsics: Correction,
    /// Time per stage.
    pub times: RefineTimes,
    /// Where the adjustment started (`Images` or `Priors`, never `Auto`).
    pub start_from: StartFrom,
    /// How the start from the images went (`None` when started from the priors).
    pub start: Option<StartSummary>,
    /// How the keypoints were aligned (`None` when they were not).
    pub alignment: Option<AlignSummary>,
    /// How many observations the track completion added (`None` when off).
    pub completion: Option<CompletionSummary>,
    /// What the cameras' layout leaves to the priors ([`geometry`]); empty
    /// when the images and positions fix the frame.
    pub warnings: Vec<String>,
}

/// What the start from the pairs' motions used.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StartSummary {
    /// Verified pairs whose relative motion could be decomposed.
    pub pairs_with_motion: usize,
    /// Of which averaged.
    pub rotation_pairs: usize,
    /// Left out for contradicting the other pairs' rotations.
    pub rotation_pairs_dropped: usize,
    /// Pairs whose direction of travel the averaged centres agree with.
    pub direction_pairs_agreeing: usize,
    /// Frames whose attitude prior the images contradict (left out of the
    /// adjustment; each frame says by how much).
    pub attitude_priors_rejected: usize,
}

/// Why a capture cannot be refined.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    /// The capture could not be read.
    #[error(transparent)]
    Input(#[from] InputError),
    /// Too little in common between the frames.
    #[error(
        "{path}: too few matches to refine: {verified} of {candidates} candidate frame pairs verified with at least {min_inliers} \
         consistent matches, {tracks} points triangulated (at least {min_points} needed){hint}"
    )]
    TooFewMatches {
        /// The capture.
        path: PathBuf,
        /// Pairs considered.
        candidates: usize,
        /// Pairs verified.
        verified: usize,
        /// The per-pair minimum.
        min_inliers: usize,
        /// Points triangulated.
        tracks: usize,
        /// The minimum.
        min_points: usize,
        /// What the geometry suggests.
        hint: String,
    },
    /// Stopped on request.
    #[error("refinement cancelled")]
    Cancelled,
    /// Writing the result failed.
    #[error(transparent)]
    Write(#[from] crate::fs_atomic::WriteError),
    /// Another file problem.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Fewer triangulated points than this and the adjustment is not trusted.
const MIN_POINTS: usize = 100;

/// Refines the poses of the capture in `dir`. The priors are
/// `transforms.prior.json` when an earlier refinement left one (so a
/// re-run starts from the telemetry again), else `transforms.json`.
pub fn refine(dir: &Path, options: &RefineOptions, progress: &dyn Progress) -> Result<Refinement, RefineError> {
    let prior_name = if dir.join(PRIOR_NAME).is_file() { PRIOR_NAME } else { "transforms.json" };
    let started = Instant::now();
    progress.stage("reading frames", 1);
    let capture = input::read_capture_from(dir, prior_name, options.max_side_px)?;
    progress.advance();
    let frame_count = capture.views.len() + capture.skipped.len();
    let mut times = RefineTimes { read_s: started.elapsed().as_secs_f64(), ..RefineTimes::default() };
    let views = &capture.views;
    let start_from = options.start.resolved(&options.prior);

    let started = Instant::now();
    progress.stage("keypoints", views.len());
    let features: Vec<Features> = views
        .par_iter()
        .map(|v| {
            let f = features::detect(&v.gray, v.camera.width_px, v.camera.height_px, &options.features);
            progress.advance();
            f
        })
        .collect();
    times.features_s = started.elapsed().as_secs_f64();
    if progress.cancelled() {
        return Err(RefineError::Cancelled);
    }

    let started = Instant::now();
    let centres: Vec<_> = views.iter().map(View::centre).collect();
    let axes: Vec<_> = views.iter().map(View::forward).collect();
    let candidates = matching::candidate_pairs(&centres, &axes, &options.matching);
    let warnings: Vec<String> = geometry::collinear(&centres)
        .map(|line| geometry::collinear_warning(&line, options.prior.attitude_deg))
        .into_iter()
        .collect();
    progress.stage("matching", candidates.len());
    let rays: Vec<Vec<Vector2<f64>>> = views
        .iter()
        .zip(&features)
        .map(|(v, f)| f.positions_px.iter().map(|p| v.camera.ray(p.x, p.y).xy()).collect())
        .collect();
    // Each verified pair with its inliers, how many descriptor matches it
    // had, and its relative motion when the matches tell it.
    let verified_pairs: Vec<(PairMatches, usize, Option<motion::Motion>)> = candidates
        .par_iter()
        .filter_map(|&(i, j)| {
            let matches = matching::match_descriptors(&features[i], &features[j], &options.matching);
            let a: Vec<Vector2<f64>> = matches.iter().map(|m| rays[i][m.0]).collect();
            let b: Vec<Vector2<f64>> = matches.iter().map(|m| rays[j][m.1]).collect();
            let focal = 0.5 * (views[i].camera.fx_px + views[j].camera.fx_px);
            let seed = (i as u64) << 32 | j as u64;
            let inliers = epipolar::verify(&a, &b, focal, &options.ransac, seed);
            progress.advance();
            (inliers.len() >= options.min_pair_inliers).then(|| {
                let motion = (start_from == StartFrom::Images)
                    .then(|| {
                        let prior_b_from_a =
                            views[j].camera_from_world.rotation * views[i].camera_from_world.rotation.inverse();
                        motion::relative_motion(&a, &b, &inliers, &prior_b_from_a, focal)
                    })
                    .flatten();
                (((i, j), inliers.iter().map(|&k| matches[k]).collect()), matches.len(), motion)
            })
        })
        .collect();
    let motions: Vec<start::PairMotion> =
        verified_pairs.iter().filter_map(|(((i, j), _), _, m)| m.map(|m| ((*i, *j), m))).collect();
    let (verified, descriptor_matches): (Vec<PairMatches>, Vec<usize>) =
        verified_pairs.into_iter().map(|(pair, matches, _)| (pair, matches)).unzip();
    times.matching_s = started.elapsed().as_secs_f64();
    if progress.cancelled() {
        return Err(RefineError::Cancelled);
    }

    let started = Instant::now();
    progress.stage("bundle adjustment", 1);
    let priors: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_world).collect();
    let observed = observed_tracks(&verified, &rays, &features);
    let from_priors = triangulate_all(&observed, &priors);
    let mut attitude_rejected_deg: Vec<Option<f64>> = vec![None; views.len()];
    let (initial, start_summary) = match start_from {
        StartFrom::Auto | StartFrom::Priors => (priors.clone(), None),
        StartFrom::Images => {
            let s = start::from_motions(&priors, &motions, &options.prior, &start::StartParams::default());
            attitude_rejected_deg = s.attitude_prior_rejected_deg;
            let summary = StartSummary {
                pairs_with_motion: motions.len(),
                rotation_pairs: s.rotation_pairs,
                rotation_pairs_dropped: s.rotation_pairs_dropped,
                direction_pairs_agreeing: s.direction_pairs_agreeing,
                attitude_priors_rejected: attitude_rejected_deg.iter().flatten().count(),
            };
            (s.camera_from_world, Some(summary))
        }
    };
    // A rejected attitude prior is left out (infinite σ); its position stays.
    let sigma: Vec<PriorSigma> = attitude_rejected_deg
        .iter()
        .map(|r| match r {
            Some(_) => PriorSigma { attitude_deg: f64::INFINITY, ..options.prior },
            None => options.prior,
        })
        .collect();
    // "Before" is the telemetry's error whatever the start: the points
    // triangulated from the priors, seen from the priors.
    let before_per_frame = reprojection_per_frame(views, &priors, &from_priors);
    let triangulated = if start_from == StartFrom::Images { triangulate_all(&observed, &initial) } else { from_priors };
    if triangulated.len() < MIN_POINTS {
        return Err(RefineError::TooFewMatches {
            path: capture.transforms_path.clone(),
            candidates: candidates.len(),
            verified: verified.len(),
            min_inliers: options.min_pair_inliers,
            tracks: triangulated.len(),
            min_points: MIN_POINTS,
            hint: geometry_hint(&centres),
        });
    }
    let mut first = adjust_rounds(views, &priors, &sigma, &initial, Correction::default(), triangulated, options);
    first.before_per_frame = before_per_frame;

    // Guided matching with the poses now consistent, then the adjustment
    // again on the denser tracks (still against the telemetry priors). The
    // rays are those the corrected intrinsics give: matching and
    // triangulation need the true directions.
    let consistent: Vec<Isometry3<f64>> = first.poses.iter().map(Pose::camera_from_world).collect();
    let rays =
        if options.intrinsics == IntrinsicsMode::Fixed { rays } else { corrected_rays(&rays, &first.intrinsics) };
    let guided: Vec<PairMatches> = candidates
        .par_iter()
        .filter_map(|&(i, j)| {
            let e = matching::essential(&consistent[i], &consistent[j]);
            let focal = 0.5 * (views[i].camera.fx_px + views[j].camera.fx_px);
            let m = matching::match_guided(
                &features[i],
                &features[j],
                &rays[i],
                &rays[j],
                &e,
                options.guided_max_px,
                focal,
                &options.matching,
            );
            (m.len() >= options.min_pair_inliers).then_some(((i, j), m))
        })
        .collect();
    let guided_tracks = observed_tracks(&guided, &rays, &features);
    // A wrong match that joined two points' chains is cut here, where the
    // poses can tell the points apart, rather than left to the adjustment,
    // which would keep the larger part and drop the other point.
    let mut triangulated = match options.split_tracks_px {
        Some(max_error_px) => {
            // Pixels at the focal lengths the first adjustment found.
            let scale = 1.0 + first.intrinsics.focal_scale;
            let focal_px: Vec<f64> = views.iter().map(|v| 0.5 * scale * (v.camera.fx_px + v.camera.fy_px)).collect();
            guided_tracks
                .par_iter()
                .flat_map_iter(|obs| tracks::triangulate_split(obs, &consistent, &focal_px, max_error_px, 1.0))
                .collect()
        }
        None => triangulate_all(&guided_tracks, &consistent),
    };
    let alignment =
        options.align.map(|params| photometric::align_tracks(&mut triangulated, views, &consistent, &params));
    let completion = options.align.zip(options.complete).map(|(align, complete)| {
        completion::complete_tracks(&mut triangulated, views, &consistent, &first.intrinsics, &align, &complete)
    });
    let mut adjusted = adjust_rounds(views, &priors, &sigma, &consistent, first.intrinsics, triangulated, options);
    adjusted.before_per_frame = first.before_per_frame;
    adjusted.iterations += first.iterations;
    let guided_count: std::collections::HashMap<(usize, usize), usize> =
        guided.iter().map(|(pair, m)| (*pair, m.len())).collect();
    times.adjustment_s = started.elapsed().as_secs_f64();
    progress.advance();

    let mut frames: Vec<FrameResult> = Vec::with_capacity(frame_count);
    for (k, v) in views.iter().enumerate() {
        let observations = adjusted.after_per_frame[k].len();
        let rejected = if observations < options.min_frame_observations {
            Some(if adjusted.before_per_frame[k].is_empty() {
                format!("matched no other frame ({} keypoints)", features[k].len())
            } else {
                format!(
                    "only {observations} observations survived the adjustment (at least {} needed)",
                    options.min_frame_observations
                )
            })
        } else {
            None
        };
        frames.push(FrameResult {
            frame_index: v.frame_index,
            file_path: v.file_path.clone(),
            prior: v.camera_from_world,
            refined: rejected.is_none().then(|| adjusted.poses[k].camera_from_world()),
            rejected,
            keypoints: features[k].len(),
            observations,
            attitude_prior_rejected_deg: attitude_rejected_deg[k],
            before: ErrorStats::of(&adjusted.before_per_frame[k]),
            after: ErrorStats::of(&adjusted.after_per_frame[k]),
        });
    }
    // Frames the reader skipped are rejected too, with its reason (it keeps
    // the frames' order, so the k-th skipped is the k-th index not read).
    let read: std::collections::HashSet<usize> = views.iter().map(|v| v.frame_index).collect();
    let unread = (0..frame_count).filter(|i| !read.contains(i));
    for ((name, reason), frame_index) in capture.skipped.iter().zip(unread) {
        frames.push(FrameResult {
            frame_index,
            file_path: name.clone(),
            prior: Isometry3::identity(),
            refined: None,
            rejected: Some(reason.clone()),
            keypoints: 0,
            observations: 0,
            attitude_prior_rejected_deg: None,
            before: ErrorStats::default(),
            after: ErrorStats::default(),
        });
    }
    frames.sort_by_key(|f| f.frame_index);
    let pairs = verified
        .iter()
        .zip(&descriptor_matches)
        .map(|(((i, j), m), matches)| PairResult {
            frames: (views[*i].frame_index, views[*j].frame_index),
            matches: *matches,
            inliers: m.len(),
            guided_matches: guided_count.get(&(*i, *j)).copied().unwrap_or(0),
        })
        .collect();
    Ok(Refinement {
        capture_dir: dir.to_path_buf(),
        prior_name: prior_name.to_owned(),
        frames,
        pairs,
        candidate_pairs: candidates.len(),
        points: adjusted.points,
        colors: adjusted.colors,
        views_per_point: adjusted.views_per_point,
        before: ErrorStats::of(&adjusted.before_per_frame.concat()),
        after: ErrorStats::of(&adjusted.after_per_frame.concat()),
        iterations: adjusted.iterations,
        prior: options.prior,
        intrinsics_mode: options.intrinsics,
        intrinsics: adjusted.intrinsics,
        times,
        start_from,
        start: start_summary,
        alignment,
        completion,
        warnings,
    })
}

/// The tracks of `pairs`.
fn observed_tracks(
    pairs: &[PairMatches],
    rays: &[Vec<Vector2<f64>>],
    features: &[Features],
) -> Vec<Vec<tracks::Observation>> {
    tracks::build(pairs, |frame, k| {
        let r = rays[frame][k];
        (nalgebra::Point2::new(r.x, r.y), features[frame].positions_px[k])
    })
}

/// The tracks each triangulated from `camera_from_world` (those that
/// cannot be are left out).
fn triangulate_all(
    observed: &[Vec<tracks::Observation>],
    camera_from_world: &[Isometry3<f64>],
) -> Vec<(Vec<tracks::Observation>, Point3<f64>)> {
    observed
        .par_iter()
        .filter_map(|obs| tracks::triangulate(obs, camera_from_world, 1.0).map(|p| (obs.clone(), p)))
        .collect()
}

/// Each frame's reprojection errors (pixels) of the `triangulated` points
/// seen from `camera_from_world`, under the prior's intrinsics.
fn reprojection_per_frame(
    views: &[View],
    camera_from_world: &[Isometry3<f64>],
    triangulated: &[(Vec<tracks::Observation>, Point3<f64>)],
) -> Vec<Vec<f64>> {
    let poses: Vec<Pose> = camera_from_world.iter().map(Pose::from_camera_from_world).collect();
    let mut per_frame = vec![Vec::new(); views.len()];
    for (obs, point) in triangulated {
        for o in obs {
            let camera = &views[o.frame].camera;
            let ray = camera.ray(o.pixel.x, o.pixel.y).xy();
            let error =
                bundle::residual_px(&poses[o.frame], (camera.fx_px, camera.fy_px), &Correction::default(), point, &ray)
                    .map_or(f64::INFINITY, |r| r.norm());
            per_frame[o.frame].push(error);
        }
    }
    per_frame
}

/// Why triangulation failed, when the camera layout says so.
fn geometry_hint(centres: &[nalgebra::Vector3<f64>]) -> String {
    let spread = centres.iter().map(|c| (c - centres[0]).norm()).fold(0.0, f64::max);
    if centres.len() < 2 {
        "; only one usable frame".into()
    } else if spread < 0.05 {
        format!("; the cameras are all within {spread:.3} m of each other, so there is no baseline to triangulate from")
    } else {
        String::new()
    }
}

/// `rays` (the prior's normalised image coordinates) as the directions
/// `correction` says they are; one it cannot invert is left as it was
/// (it lies far outside the field the correction was fitted on).
fn corrected_rays(rays: &[Vec<Vector2<f64>>], correction: &Correction) -> Vec<Vec<Vector2<f64>>> {
    rays.par_iter().map(|frame| frame.iter().map(|r| correction.invert(r).unwrap_or(*r)).collect()).collect()
}

struct Adjusted {
    poses: Vec<Pose>,
    intrinsics: Correction,
    points: Vec<Point3<f64>>,
    colors: Vec<[u8; 3]>,
    views_per_point: Vec<usize>,
    before_per_frame: Vec<Vec<f64>>,
    after_per_frame: Vec<Vec<f64>>,
    iterations: usize,
}

/// The adjustment from `initial` poses, in rounds of falling Huber thresholds; after each round
/// the observations beyond a multiple of it are dropped (wrong matches
/// that survived verification), and points left with fewer than two.
fn adjust_rounds(
    views: &[View],
    priors: &[Isometry3<f64>],
    sigma: &[PriorSigma],
    initial: &[Isometry3<f64>],
    mut intrinsics: Correction,
    triangulated: Vec<(Vec<tracks::Observation>, Point3<f64>)>,
    options: &RefineOptions,
) -> Adjusted {
    let prior_poses: Vec<Pose> = priors.iter().map(Pose::from_camera_from_world).collect();
    let focal: Vec<(f64, f64)> = views.iter().map(|v| (v.camera.fx_px, v.camera.fy_px)).collect();
    let mut poses: Vec<Pose> = initial.iter().map(Pose::from_camera_from_world).collect();
    let mut points: Vec<Point3<f64>> = triangulated.iter().map(|t| t.1).collect();
    let mut colors: Vec<[u8; 3]> = triangulated
        .iter()
        .map(|(obs, _)| {
            let o = obs[0];
            let v = &views[o.frame];
            let (x, y) = (o.pixel.x.floor().max(0.0) as u32, o.pixel.y.floor().max(0.0) as u32);
            let (x, y) = (x.min(v.camera.width_px - 1), y.min(v.camera.height_px - 1));
            v.rgb[(y * v.camera.width_px + x) as usize]
        })
        .collect();
    let mut observations: Vec<bundle::Observation> = triangulated
        .iter()
        .enumerate()
        .flat_map(|(j, (obs, _))| {
            // The keypoint's ray under the prior's intrinsics: the
            // adjustment applies the correction itself.
            obs.iter().map(move |o| bundle::Observation {
                point: j,
                camera: o.frame,
                ray: views[o.frame].camera.ray(o.pixel.x, o.pixel.y).xy(),
            })
        })
        .collect();
    let errors_per_frame =
        |poses: &[Pose], points: &[Point3<f64>], intrinsics: &Correction, observations: &[bundle::Observation]| {
            let mut per_frame = vec![Vec::new(); views.len()];
            for o in observations {
                let e = bundle::residual_px(&poses[o.camera], focal[o.camera], intrinsics, &points[o.point], &o.ray)
                    .map_or(f64::INFINITY, |r| r.norm());
                per_frame[o.camera].push(e);
            }
            per_frame
        };
    let before_per_frame = errors_per_frame(&poses, &points, &intrinsics, &observations);
    let mut iterations = 0;
    // (Huber threshold, drop beyond) per round, pixels.
    for (huber_px, drop_beyond_px) in [(8.0, 24.0), (2.0, 6.0), (1.0, 3.0), (1.0, f64::INFINITY)] {
        let mut problem = bundle::Problem {
            poses: &mut poses,
            priors: &prior_poses,
            sigma,
            focal_px: &focal,
            points: &mut points,
            observations: &observations,
            intrinsics: &mut intrinsics,
            mode: options.intrinsics,
        };
        let summary = bundle::adjust(&mut problem, &BundleParams { max_iterations: 30, huber_px });
        iterations += summary.iterations;
        if drop_beyond_px.is_finite() {
            observations.retain(|o| {
                bundle::residual_px(&poses[o.camera], focal[o.camera], &intrinsics, &points[o.point], &o.ray)
                    .is_some_and(|r| r.norm() <= drop_beyond_px)
            });
            (points, colors, observations) = keep_seen_twice(points, colors, observations);
        }
    }
    let after_per_frame = errors_per_frame(&poses, &points, &intrinsics, &observations);
    let mut views_per_point = vec![0; points.len()];
    for o in &observations {
        views_per_point[o.point] += 1;
    }
    Adjusted { poses, intrinsics, points, colors, views_per_point, before_per_frame, after_per_frame, iterations }
}

/// Points observed at least twice, renumbered, with their observations.
fn keep_seen_twice(
    points: Vec<Point3<f64>>,
    colors: Vec<[u8; 3]>,
    observations: Vec<bundle::Observation>,
) -> (Vec<Point3<f64>>, Vec<[u8; 3]>, Vec<bundle::Observation>) {
    let mut seen = vec![0usize; points.len()];
    for o in &observations {
        seen[o.point] += 1;
    }
    let mut new_index = vec![usize::MAX; points.len()];
    let (mut kept_points, mut kept_colors) = (Vec::new(), Vec::new());
    for (j, (p, c)) in points.into_iter().zip(colors).enumerate() {
        if seen[j] >= 2 {
            new_index[j] = kept_points.len();
            kept_points.push(p);
            kept_colors.push(c);
        }
    }
    let observations = observations
        .into_iter()
        .filter(|o| new_index[o.point] != usize::MAX)
        .map(|o| bundle::Observation { point: new_index[o.point], ..o })
        .collect();
    (kept_points, kept_colors, observations)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_starts_from_the_images_only_when_the_attitude_prior_is_looser_than_a_pair() {
        let sigma = |attitude_deg| PriorSigma { horizontal_m: 0.5, vertical_m: 0.5, attitude_deg };
        assert_eq!(StartFrom::Auto.resolved(&sigma(1.0)), StartFrom::Images);
        assert_eq!(StartFrom::Auto.resolved(&sigma(0.1)), StartFrom::Priors);
        assert_eq!(StartFrom::Images.resolved(&sigma(0.1)), StartFrom::Images);
        assert_eq!(StartFrom::Priors.resolved(&sigma(3.0)), StartFrom::Priors);
    }
}
