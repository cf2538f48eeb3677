//! The `nerfstudio` backend, for crews with a GPU server: nerfstudio's own
//! `ns-train nerfacto` on the capture (its `transforms.json` is already
//! nerfstudio's format) and `ns-export pointcloud`, then the export mapped
//! back into the capture's world frame and imported.
//!
//! nerfstudio trains in a normalised frame: its dataparser re-orients and
//! centres the poses and scales them into the unit cube,
//! `p_ns = s · (R · p_world + t)`, and saves `R | t` and `s` beside the run's
//! `config.yml` as `dataparser_transforms.json`. The export is in that
//! frame, so the import applies the inverse similarity (the same as
//! `ns-export --save-world-frame`, which older nerfstudio releases lack)
//! and crops to the scene volume.

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Similarity3, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;

use super::{Preset, Progress, ReconstructError, ReconstructOptions, Reconstruction, StageTimes};
use crate::cloud::{Aabb, CloudError, PointCloud, filter};

/// How to install nerfstudio, for the error that says it is missing.
pub const INSTALL_HINT: &str = "install nerfstudio on a machine with a CUDA GPU \
(`pip install nerfstudio`, see https://docs.nerf.studio/quickstart/installation.html) so that ns-train and \
ns-export are on PATH, or use --backend field or --backend mvs, which run here";

/// What nerfstudio is asked to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NerfstudioParams {
    /// The nerfstudio method (`ns-train METHOD`).
    pub method: String,
    /// Training iterations (`--max-num-iterations`).
    pub max_iterations: u32,
    /// Points the export draws (`--num-points`).
    pub num_points: u32,
}

impl NerfstudioParams {
    /// The settings of a preset: nerfacto's own 30 000 steps for `high`.
    pub fn for_preset(preset: Preset) -> NerfstudioParams {
        let (max_iterations, num_points) = match preset {
            Preset::Fast => (5_000, 300_000),
            Preset::Standard => (15_000, 1_000_000),
            Preset::High => (30_000, 3_000_000),
        };
        NerfstudioParams { method: "nerfacto".into(), max_iterations, num_points }
    }
}

/// Why the nerfstudio backend failed.
#[derive(Debug, thiserror::Error)]
pub enum NerfstudioError {
    /// `ns-train` or `ns-export` is not on PATH.
    #[error("{program} was not found on PATH: {INSTALL_HINT}")]
    NotInstalled {
        /// The missing program.
        program: String,
    },
    /// A nerfstudio program could not be started or its log not written.
    #[error("{program}: {source}")]
    Spawn {
        /// The program.
        program: String,
        /// Why.
        source: std::io::Error,
    },
    /// A nerfstudio program ended with an error.
    #[error("{program} failed ({status}); its output is in {log}, ending:\n{tail}")]
    Failed {
        /// The program.
        program: String,
        /// How it ended.
        status: ExitStatus,
        /// Its full output.
        log: PathBuf,
        /// The last lines of it.
        tail: String,
    },
    /// nerfstudio ran but did not leave the file it should have.
    #[error("{path}: nerfstudio did not write this file (has its output layout changed?)")]
    Missing {
        /// The file.
        path: PathBuf,
    },
    /// `dataparser_transforms.json` cannot be used.
    #[error("{path}: {message}")]
    Transform {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The export cannot be read or used.
    #[error(transparent)]
    Cloud(#[from] CloudError),
}

/// nerfstudio's normalisation of a dataset: `nerfstudio_from_world`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DataparserTransform {
    /// `p_ns = s · (R · p_world + t)` as a similarity.
    pub nerfstudio_from_world: Similarity3<f64>,
}

impl DataparserTransform {
    /// Reads `dataparser_transforms.json` (`{"transform": 3 × 4 rows, "scale": s}`).
    pub fn read(path: &Path) -> Result<DataparserTransform, NerfstudioError> {
        let fail = |message: String| NerfstudioError::Transform { path: path.to_owned(), message };
        let text = std::fs::read_to_string(path).map_err(|e| fail(format!("cannot be read: {e}")))?;
        let top: Value = serde_json::from_str(&text).map_err(|e| fail(format!("not JSON: {e}")))?;
        let scale = top.get("scale").and_then(Value::as_f64).ok_or_else(|| fail("no numeric \"scale\"".into()))?;
        if !(scale.is_finite() && scale > 0.0) {
            return Err(fail(format!("\"scale\" is {scale}: expected a positive number")));
        }
        let rows =
            top.get("transform").and_then(Value::as_array).ok_or_else(|| fail("no \"transform\" rows".into()))?;
        if rows.len() != 3 && rows.len() != 4 {
            return Err(fail(format!("\"transform\" has {} rows: expected 3 (or 4)", rows.len())));
        }
        let mut rotation = Matrix3::zeros();
        let mut translation = Vector3::zeros();
        for (r, row) in rows.iter().take(3).enumerate() {
            let row = row.as_array().filter(|c| c.len() == 4).ok_or_else(|| fail("rows must hold 4 numbers".into()))?;
            for (c, v) in row.iter().enumerate() {
                let v =
                    v.as_f64().filter(|v| v.is_finite()).ok_or_else(|| fail("a non-number in \"transform\"".into()))?;
                if c < 3 { rotation[(r, c)] = v } else { translation[r] = v }
            }
        }
        // nerfstudio's orientation methods (up, pca, vertical, none) all give rotations.
        if (rotation.transpose() * rotation - Matrix3::identity()).norm() > 1e-4 || rotation.determinant() < 0.0 {
            return Err(fail("the 3 × 3 part of \"transform\" is not a rotation".into()));
        }
        let rotation = super::input::nearest_rotation(&rotation);
        Ok(DataparserTransform { nerfstudio_from_world: from_parts(rotation, translation, scale) })
    }

    /// The capture's world frame from nerfstudio's.
    pub fn world_from_nerfstudio(&self) -> Similarity3<f64> {
        self.nerfstudio_from_world.inverse()
    }
}

/// `s · (R · p + t)` as a similarity (its translation is `s · t`).
fn from_parts(rotation: UnitQuaternion<f64>, translation: Vector3<f64>, scale: f64) -> Similarity3<f64> {
    Similarity3::from_parts(Translation3::from(translation * scale), rotation, scale)
}

/// The export `point_cloud.ply` of a run whose `dataparser_transforms.json` is
/// `transforms`, in the capture's world frame, cropped to `volume`.
pub fn import(export: &Path, transforms: &Path, volume: &Aabb) -> Result<PointCloud, NerfstudioError> {
    let transform = DataparserTransform::read(transforms)?;
    let cloud = crate::cloud::ply::read(export)?;
    let world = cloud.transformed(&transform.world_from_nerfstudio());
    Ok(filter::crop(&world, volume)?)
}

/// Where a nerfstudio program lives on PATH.
pub fn find_program(name: &str) -> Option<PathBuf> {
    use std::os::unix::fs::PermissionsExt as _;
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|dir| dir.join(name)).find(|candidate| {
        std::fs::metadata(candidate).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    })
}

/// Runs `program` with `args`, its output into `log`, until it ends or the caller
/// cancels (then it is killed).
fn run_logged(program: &Path, args: &[String], log: &Path, progress: &dyn Progress) -> Result<(), ReconstructError> {
    let name = program.file_name().map_or_else(|| program.display().to_string(), |n| n.to_string_lossy().into());
    let spawn = |source| NerfstudioError::Spawn { program: name.clone(), source };
    let out = std::fs::File::create(log).map_err(spawn)?;
    let err = out.try_clone().map_err(spawn)?;
    tracing::info!("running {} {}", program.display(), args.join(" "));
    let mut child =
        Command::new(program).args(args).stdin(Stdio::null()).stdout(out).stderr(err).spawn().map_err(spawn)?;
    let status = loop {
        if progress.cancelled() {
            // Already ended or killed: either way it is gone once waited for.
            let _ = child.kill();
            let _ = child.wait();
            return Err(ReconstructError::Cancelled);
        }
        match child.try_wait().map_err(spawn)? {
            Some(status) => break status,
            None => std::thread::sleep(Duration::from_millis(200)),
        }
    };
    if status.success() {
        return Ok(());
    }
    Err(NerfstudioError::Failed { program: name, status, log: log.to_owned(), tail: tail_of(log, 20) }.into())
}

/// The last `lines` lines of a log (empty when it cannot be read).
fn tail_of(log: &Path, lines: usize) -> String {
    let mut text = String::new();
    if let Ok(mut file) = std::fs::File::open(log) {
        let _ = file.read_to_string(&mut text);
    }
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// The run's folder under the training output: `EXPERIMENT/METHOD/TIMESTAMP`.
const EXPERIMENT: &str = "twinspect";
const TIMESTAMP: &str = "run";

/// The `ns-train` arguments for the capture in `dir`, written under `output`.
pub fn train_arguments(dir: &Path, output: &Path, params: &NerfstudioParams) -> Vec<String> {
    [
        params.method.as_str(),
        "--data",
        &dir.display().to_string(),
        "--output-dir",
        &output.display().to_string(),
        "--experiment-name",
        EXPERIMENT,
        "--timestamp",
        TIMESTAMP,
        "--max-num-iterations",
        &params.max_iterations.to_string(),
        // No web viewer on a headless server; the run ends when training does.
        "--vis",
        "tensorboard",
        "--viewer.quit-on-train-completion",
        "True",
        // The images are used as captured: nerfstudio would otherwise look
        // for pre-scaled copies (images_2, …) that a capture does not have.
        "nerfstudio-data",
        "--downscale-factor",
        "1",
    ]
    .map(str::to_owned)
    .to_vec()
}

/// The `ns-export pointcloud` arguments for the run whose config is `config`.
pub fn export_arguments(config: &Path, output: &Path, params: &NerfstudioParams) -> Vec<String> {
    [
        "pointcloud",
        "--load-config",
        &config.display().to_string(),
        "--output-dir",
        &output.display().to_string(),
        "--num-points",
        &params.num_points.to_string(),
        // nerfacto predicts no normals by default; the exporter then estimates them.
        "--normal-method",
        "open3d",
    ]
    .map(str::to_owned)
    .to_vec()
}

/// Where the nerfstudio cloud comes from.
#[derive(Debug, Clone, Copy)]
pub enum Source<'a> {
    /// Train and export here, runs and logs in `work`.
    Train {
        /// What to run.
        params: &'a NerfstudioParams,
        /// The folder for nerfstudio's runs and logs.
        work: &'a Path,
    },
    /// A run finished elsewhere (a GPU server): its `dataparser_transforms.json`
    /// and `ns-export pointcloud`'s `point_cloud.ply`.
    Finished {
        /// The run's `dataparser_transforms.json`.
        transforms: &'a Path,
        /// Its export.
        export: &'a Path,
    },
}

/// nerfstudio's two programs, found on PATH.
struct Programs {
    ns_train: PathBuf,
    ns_export: PathBuf,
}

impl Programs {
    fn find() -> Result<Programs, NerfstudioError> {
        let find = |name: &str| find_program(name).ok_or(NerfstudioError::NotInstalled { program: name.into() });
        Ok(Programs { ns_train: find("ns-train")?, ns_export: find("ns-export")? })
    }
}

/// A [`Source`] with its programs found.
enum Plan<'a> {
    Run { programs: Programs, params: &'a NerfstudioParams, work: &'a Path },
    Import { transforms: &'a Path, export: &'a Path },
}

/// The export and its transform, with the seconds of training and export.
struct Exported {
    transforms: PathBuf,
    export: PathBuf,
    train_s: f64,
    export_s: f64,
}

/// Runs `ns-train` and `ns-export` on the capture in `dir`, under `work`.
fn train_and_export(
    programs: &Programs,
    dir: &Path,
    params: &NerfstudioParams,
    work: &Path,
    progress: &dyn Progress,
) -> Result<Exported, ReconstructError> {
    let io = |source| NerfstudioError::Spawn { program: "ns-train".into(), source };
    let dir = std::fs::canonicalize(dir).map_err(io)?;
    let output = work.join("train");
    // A fixed run name so the config is found; a previous run's is replaced.
    let run = output.join(EXPERIMENT).join(&params.method).join(TIMESTAMP);
    if run.exists() {
        std::fs::remove_dir_all(&run).map_err(io)?;
    }
    std::fs::create_dir_all(&output).map_err(io)?;
    let started = Instant::now();
    progress.stage("ns-train", 1);
    run_logged(&programs.ns_train, &train_arguments(&dir, &output, params), &work.join("ns-train.log"), progress)?;
    progress.advance();
    let train_s = started.elapsed().as_secs_f64();
    let config = run.join("config.yml");
    if !config.is_file() {
        return Err(NerfstudioError::Missing { path: config }.into());
    }
    let started = Instant::now();
    progress.stage("ns-export", 1);
    let export_dir = work.join("export");
    let arguments = export_arguments(&config, &export_dir, params);
    run_logged(&programs.ns_export, &arguments, &work.join("ns-export.log"), progress)?;
    progress.advance();
    Ok(Exported {
        transforms: run.join("dataparser_transforms.json"),
        export: export_dir.join("point_cloud.ply"),
        train_s,
        export_s: started.elapsed().as_secs_f64(),
    })
}

/// Reconstructs the capture in `dir` with nerfstudio, or imports a run of it
/// trained elsewhere.
pub fn reconstruct_nerfstudio(
    dir: &Path,
    options: &ReconstructOptions,
    source: Source,
    progress: &dyn Progress,
) -> Result<Reconstruction, ReconstructError> {
    // Before reading anything: a missing install is the likeliest failure.
    let plan = match source {
        Source::Train { params, work } => Plan::Run { programs: Programs::find()?, params, work },
        Source::Finished { transforms, export } => Plan::Import { transforms, export },
    };
    let (capture, read_s) = super::read_stage(dir, options, progress)?;
    let path = capture.transforms_path.display().to_string();
    if capture.views.len() < 3 {
        return Err(ReconstructError::TooFewViews { path, views: capture.views.len() });
    }
    let bounds = super::resolve_bounds(options.bounds, &capture)?;
    let exported = match plan {
        Plan::Run { programs, params, work } => train_and_export(&programs, dir, params, work, progress)?,
        Plan::Import { transforms, export } => {
            Exported { transforms: transforms.to_owned(), export: export.to_owned(), train_s: 0.0, export_s: 0.0 }
        }
    };
    for file in [&exported.transforms, &exported.export] {
        if !file.is_file() {
            return Err(NerfstudioError::Missing { path: file.clone() }.into());
        }
    }
    let started = Instant::now();
    let cloud = import(&exported.export, &exported.transforms, &bounds)?;
    if cloud.len() < 10 {
        return Err(ReconstructError::Empty(path));
    }
    Ok(Reconstruction {
        pixel_footprint_m: super::footprint::pixel_footprint_m(&capture.views, &cloud.positions).unwrap_or(0.0),
        cloud,
        bounds,
        views: capture.views.len(),
        skipped: capture.skipped,
        times: StageTimes {
            read_s,
            prior_s: 0.0,
            train_s: exported.train_s,
            depth_s: exported.export_s,
            fuse_s: started.elapsed().as_secs_f64(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn the_world_frame_is_the_inverse_of_nerfstudios_normalisation() {
        let rotation = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let (translation, scale) = (Vector3::new(-4.0, 2.5, -1.0), 0.125);
        let transform = DataparserTransform { nerfstudio_from_world: from_parts(rotation, translation, scale) };
        let world = Point3::new(12.0, -3.0, 7.5);
        // nerfstudio's own formula, written out.
        let ns = Point3::from((rotation * world.coords + translation) * scale);
        assert!((transform.nerfstudio_from_world * world - ns).norm() < 1e-12);
        assert!((transform.world_from_nerfstudio() * ns - world).norm() < 1e-12);
    }

    #[test]
    fn a_transform_that_is_not_a_rotation_is_refused_with_the_file_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dataparser_transforms.json");
        std::fs::write(&path, r#"{"transform": [[2,0,0,0],[0,1,0,0],[0,0,1,0]], "scale": 0.5}"#).unwrap();
        let message = DataparserTransform::read(&path).unwrap_err().to_string();
        assert!(message.contains("dataparser_transforms.json") && message.contains("not a rotation"), "{message}");
        std::fs::write(&path, r#"{"transform": [[1,0,0,0],[0,1,0,0],[0,0,1,0]], "scale": -1}"#).unwrap();
        let message = DataparserTransform::read(&path).unwrap_err().to_string();
        assert!(message.contains("\"scale\" is -1"), "{message}");
        std::fs::write(&path, r#"{"scale": 1}"#).unwrap();
        assert!(DataparserTransform::read(&path).unwrap_err().to_string().contains("no \"transform\""));
    }

    #[test]
    fn the_training_command_names_the_data_the_run_and_no_viewer() {
        let params = NerfstudioParams::for_preset(Preset::Fast);
        let args = train_arguments(Path::new("/data/cap"), Path::new("/work/train"), &params);
        let joined = args.join(" ");
        assert!(joined.starts_with("nerfacto --data /data/cap --output-dir /work/train"), "{joined}");
        assert!(joined.contains("--max-num-iterations 5000"), "{joined}");
        assert!(joined.contains("--vis tensorboard") && joined.ends_with("nerfstudio-data --downscale-factor 1"));
        let export = export_arguments(Path::new("/run/config.yml"), Path::new("/out"), &params).join(" ");
        assert_eq!(
            export,
            "pointcloud --load-config /run/config.yml --output-dir /out --num-points 300000 --normal-method open3d"
        );
    }
}
