//! The refined dataset on disk: `transforms.json` with the refined poses
//! (rejected frames left out, everything else as the prior had it),
//! `transforms.prior.json` (the telemetry, kept unchanged), `refine.json`
//! (per-frame corrections, reprojection errors, pairs, rejections) and
//! `sparse.ply` (the adjusted points, coloured, with the frames that see
//! each, `views`).
//!
//! Every file is written atomically, the prior first, so an interrupted
//! write leaves either the old dataset or a readable prior beside it; a
//! re-run starts from the prior again.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::Value;

use super::intrinsics::{Correction, IntrinsicsMode, corrected_opencv};
use super::{
    AlignSummary, CompletionSummary, ErrorStats, PRIOR_NAME, PairResult, RefineError, RefineTimes, Refinement,
    StartFrom, StartSummary, bundle::PriorSigma,
};
use crate::cloud::{PointCloud, ScalarField, ScalarType, ply};
use crate::reconstruct::input::{intrinsics_of, opengl_camera_to_world};

/// Files the refinement writes; never copied from the source dataset.
const WRITTEN: [&str; 4] = ["transforms.json", PRIOR_NAME, "refine.json", "sparse.ply"];

/// What `write` produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The dataset folder written.
    pub dir: PathBuf,
    /// Frames in the refined transforms.json.
    pub frames_kept: usize,
    /// Frames left out.
    pub frames_rejected: usize,
}

/// Writes the refined dataset: in place in the capture folder when `out`
/// is `None`, else into `out` (new or empty), with the capture's other
/// files (images, manifest, poses) copied beside it.
pub fn write(refinement: &Refinement, out: Option<&Path>) -> Result<Written, RefineError> {
    let source = &refinement.capture_dir;
    let prior_path = source.join(&refinement.prior_name);
    let prior_text = std::fs::read_to_string(&prior_path)
        .map_err(|e| RefineError::File { path: prior_path.clone(), message: format!("cannot read the prior: {e}") })?;
    let mut transforms: Value = serde_json::from_str(&prior_text)
        .map_err(|e| RefineError::File { path: prior_path.clone(), message: format!("not JSON: {e}") })?;
    let refined_frames = refined_frames(&transforms, refinement)
        .map_err(|message| RefineError::File { path: prior_path.clone(), message })?;
    let kept = refined_frames.len();
    if let Some(frames) = transforms.get_mut("frames") {
        *frames = Value::Array(refined_frames);
    }
    let intrinsics_fit_px = if refinement.intrinsics_mode == IntrinsicsMode::Fixed {
        None
    } else {
        Some(
            write_intrinsics(&mut transforms, &refinement.intrinsics)
                .map_err(|message| RefineError::File { path: prior_path.clone(), message })?,
        )
    };

    let dir = match out {
        None => source.clone(),
        Some(out) => {
            prepare_out(source, out)?;
            out.to_path_buf()
        }
    };
    let json = |value: &Value| {
        let mut text = serde_json::to_vec_pretty(value).unwrap_or_default();
        text.push(b'\n');
        text
    };
    let mut report = serde_json::to_value(Report::of(refinement)).unwrap_or(Value::Null);
    if let (Some(fit_error_px), Some(object)) = (intrinsics_fit_px, report.get_mut("intrinsics")) {
        object["written"] = intrinsics_written(&transforms);
        object["distortion_refit_max_px"] = serde_json::json!(fit_error_px);
    }
    let mut cloud = PointCloud::new(refinement.points.clone())
        .with_colors(refinement.colors.clone())
        .map_err(|e| RefineError::File { path: dir.join("sparse.ply"), message: e.to_string() })?;
    let views: Vec<f64> = refinement.views_per_point.iter().map(|&v| v as f64).collect();
    cloud.scalars = vec![ScalarField::with_type("views", views, ScalarType::Int)];
    let ply_bytes = ply::to_bytes(&cloud, ply::PositionPrecision::Auto, ply::Encoding::BinaryLittleEndian);
    // The prior first: once transforms.json changes, the telemetry is safe beside it.
    crate::fs_atomic::write(&dir.join(PRIOR_NAME), prior_text.as_bytes())?;
    crate::fs_atomic::write_all(
        &dir,
        &[
            ("refine.json".to_owned(), json(&report)),
            ("sparse.ply".to_owned(), ply_bytes),
            ("transforms.json".to_owned(), json(&transforms)),
        ],
    )?;
    Ok(Written { dir, frames_kept: kept, frames_rejected: refinement.frames.len() - kept })
}

/// The prior's frames with refined transform matrices, rejected ones left out.
fn refined_frames(transforms: &Value, refinement: &Refinement) -> Result<Vec<Value>, String> {
    let frames = transforms.get("frames").and_then(Value::as_array).ok_or("no \"frames\" list")?;
    let mut out = Vec::new();
    for result in &refinement.frames {
        let Some(refined) = result.refined else { continue };
        let mut frame = frames
            .get(result.frame_index)
            .cloned()
            .ok_or_else(|| format!("frame {} is no longer in the file", result.frame_index))?;
        if let Some(object) = frame.as_object_mut() {
            object.insert(
                "transform_matrix".into(),
                serde_json::to_value(opengl_camera_to_world(&refined)).unwrap_or(Value::Null),
            );
        }
        out.push(frame);
    }
    Ok(out)
}

/// Keys that make a frame's intrinsics its own (nerfstudio reads per-frame
/// values before the file's).
const INTRINSICS_KEYS: [&str; 10] = ["fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2", "w", "h"];

/// Writes the corrected intrinsics into the file's top level (when it has
/// intrinsics) and into every frame with intrinsics of its own, each from
/// its own prior values; returns the largest distortion refit error, pixels.
fn write_intrinsics(transforms: &mut Value, correction: &Correction) -> Result<f64, String> {
    let top = transforms.clone();
    let mut worst_px: f64 = 0.0;
    let mut rewrite = |object: &mut Value, frame: &Value, what: &str| -> Result<(), String> {
        let prior = intrinsics_of(frame, &top).map_err(|e| format!("{what}: {e}"))?;
        let (written, fit_px) = corrected_opencv(&prior, correction);
        worst_px = worst_px.max(fit_px);
        if let Some(map) = object.as_object_mut() {
            let (c, d) = (written.camera, written.distortion);
            for (key, value) in [
                ("fl_x", c.fx_px),
                ("fl_y", c.fy_px),
                ("cx", c.cx_px),
                ("cy", c.cy_px),
                ("k1", d.k1),
                ("k2", d.k2),
                ("p1", d.p1),
                ("p2", d.p2),
            ] {
                map.insert(key.into(), serde_json::json!(value));
            }
            if map.contains_key("camera_model") || !d.is_none() {
                map.insert("camera_model".into(), Value::from("OPENCV"));
            }
        }
        Ok(())
    };
    if top.get("fl_x").is_some() {
        rewrite(transforms, &top, "the top level")?;
    }
    if let Some(frames) = transforms.get_mut("frames").and_then(Value::as_array_mut) {
        for (i, frame) in frames.iter_mut().enumerate() {
            if INTRINSICS_KEYS.iter().any(|k| frame.get(k).is_some()) {
                let own = frame.clone();
                rewrite(frame, &own, &format!("frame {i}"))?;
            }
        }
    }
    Ok(worst_px)
}

/// The top-level intrinsics as written, for refine.json.
fn intrinsics_written(transforms: &Value) -> Value {
    let mut out = serde_json::Map::new();
    for key in INTRINSICS_KEYS.iter().take(8) {
        if let Some(v) = transforms.get(*key) {
            out.insert((*key).into(), v.clone());
        }
    }
    Value::Object(out)
}

/// A new or empty `out`, holding copies of the capture's files (not those
/// the refinement writes).
fn prepare_out(source: &Path, out: &Path) -> Result<(), RefineError> {
    let file_error = |path: &Path, message: String| RefineError::File { path: path.to_path_buf(), message };
    if let (Ok(a), Ok(b)) = (source.canonicalize(), out.canonicalize())
        && a == b
    {
        return Err(file_error(out, "is the capture itself: leave out --out to refine in place".into()));
    }
    if out.exists() {
        let mut entries = std::fs::read_dir(out).map_err(|e| file_error(out, e.to_string()))?;
        if entries.next().is_some() {
            return Err(file_error(out, "exists and is not empty: choose a new folder".into()));
        }
    }
    std::fs::create_dir_all(out).map_err(|e| file_error(out, e.to_string()))?;
    // `out` may lie inside the capture: it is not part of what is copied.
    let out_canonical = out.canonicalize().map_err(|e| file_error(out, e.to_string()))?;
    copy_tree(source, out, &out_canonical, true).map_err(|(path, e)| file_error(&path, format!("cannot copy: {e}")))
}

fn copy_tree(from: &Path, to: &Path, skip: &Path, top: bool) -> Result<(), (PathBuf, std::io::Error)> {
    std::fs::create_dir_all(to).map_err(|e| (to.to_path_buf(), e))?;
    for entry in std::fs::read_dir(from).map_err(|e| (from.to_path_buf(), e))? {
        let entry = entry.map_err(|e| (from.to_path_buf(), e))?;
        let name = entry.file_name();
        if top && WRITTEN.iter().any(|w| name == *w) || entry.path().canonicalize().is_ok_and(|p| p == skip) {
            continue;
        }
        let (source, target) = (entry.path(), to.join(&name));
        let kind = entry.file_type().map_err(|e| (source.clone(), e))?;
        if kind.is_dir() {
            copy_tree(&source, &target, skip, false)?;
        } else {
            std::fs::copy(&source, &target).map_err(|e| (source.clone(), e))?;
        }
    }
    Ok(())
}

#[derive(Serialize)]
struct Report<'a> {
    capture: String,
    prior: &'a str,
    prior_sigma: SigmaJson,
    frames_total: usize,
    frames_refined: usize,
    candidate_pairs: usize,
    verified_pairs: usize,
    points: usize,
    iterations: usize,
    reprojection_before: ErrorStats,
    reprojection_after: ErrorStats,
    intrinsics: IntrinsicsJson,
    /// `images` or `priors`, and what the start from the images used.
    start_from: StartFrom,
    start: Option<StartSummary>,
    /// How many keypoints the patch alignment moved (absent when off).
    keypoint_alignment: Option<AlignSummary>,
    /// How many observations the track completion added (absent when off).
    track_completion: Option<CompletionSummary>,
    /// What the cameras' layout leaves to the priors (a line of centres).
    warnings: &'a [String],
    times: RefineTimes,
    frames: Vec<FrameJson<'a>>,
    rejected: Vec<RejectedJson<'a>>,
    pairs: &'a [PairResult],
}

/// What was refined of the intrinsics; `written` and the refit error are
/// added once the file is written.
#[derive(Serialize)]
struct IntrinsicsJson {
    mode: IntrinsicsMode,
    correction: Correction,
}

#[derive(Serialize)]
struct SigmaJson {
    horizontal_m: f64,
    vertical_m: f64,
    attitude_deg: f64,
}

#[derive(Serialize)]
struct FrameJson<'a> {
    index: usize,
    file_path: &'a str,
    keypoints: usize,
    observations: usize,
    /// Refined minus prior camera centre, world metres.
    position_correction_m: [f64; 3],
    /// Angle of the rotation from the prior to the refined attitude.
    rotation_correction_deg: f64,
    /// Present when the attitude prior contradicted the images and was
    /// left out: by how much, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    attitude_prior_rejected_deg: Option<f64>,
    reprojection_before: ErrorStats,
    reprojection_after: ErrorStats,
}

#[derive(Serialize)]
struct RejectedJson<'a> {
    index: usize,
    file_path: &'a str,
    reason: &'a str,
}

impl<'a> Report<'a> {
    fn of(r: &'a Refinement) -> Report<'a> {
        let frames: Vec<FrameJson> = r
            .frames
            .iter()
            .filter_map(|f| {
                let refined = f.refined?;
                let d = refined.inverse().translation.vector - f.prior.inverse().translation.vector;
                let rotation = (refined.rotation * f.prior.rotation.inverse()).angle().to_degrees();
                Some(FrameJson {
                    index: f.frame_index,
                    file_path: &f.file_path,
                    keypoints: f.keypoints,
                    observations: f.observations,
                    position_correction_m: [d.x, d.y, d.z],
                    rotation_correction_deg: rotation,
                    attitude_prior_rejected_deg: f.attitude_prior_rejected_deg,
                    reprojection_before: f.before,
                    reprojection_after: f.after,
                })
            })
            .collect();
        let rejected = r
            .frames
            .iter()
            .filter_map(|f| {
                f.rejected.as_deref().map(|reason| RejectedJson {
                    index: f.frame_index,
                    file_path: &f.file_path,
                    reason,
                })
            })
            .collect();
        let PriorSigma { horizontal_m, vertical_m, attitude_deg } = r.prior;
        Report {
            capture: r.capture_dir.display().to_string(),
            prior: &r.prior_name,
            prior_sigma: SigmaJson { horizontal_m, vertical_m, attitude_deg },
            frames_total: r.frames.len(),
            frames_refined: frames.len(),
            candidate_pairs: r.candidate_pairs,
            verified_pairs: r.pairs.len(),
            points: r.points.len(),
            iterations: r.iterations,
            reprojection_before: r.before,
            reprojection_after: r.after,
            intrinsics: IntrinsicsJson { mode: r.intrinsics_mode, correction: r.intrinsics },
            start_from: r.start_from,
            start: r.start,
            keypoint_alignment: r.alignment,
            track_completion: r.completion,
            warnings: &r.warnings,
            times: r.times,
            frames,
            rejected,
            pairs: &r.pairs,
        }
    }
}
