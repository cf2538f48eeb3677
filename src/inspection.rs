//! The comparison pipeline of two point-cloud files, shared by
//! `twinspect compare` (two files named on the command line) and
//! `twinspect inspect` (the stored reference against a new capture): read
//! both files (hashing their bytes), optionally their ground-truth labels,
//! align the current cloud to the reference (ICP with scale), compare them
//! and render the report in memory.
//!
//! Nothing is written here: the caller decides where the rendered files go
//! (all or none, through [`crate::fs_atomic`]) and what else to record.
//! The algorithms live in [`crate::registration`], [`crate::compare`] and
//! [`crate::report`]; this module only strings them together and times them.

use std::path::{Path, PathBuf};
use std::time::Instant;

use sha2::{Digest, Sha256};

use crate::cloud::{self, CloudError, PointCloud};
use crate::compare::metrics::Metrics;
use crate::compare::{self, CompareError, CompareParams, Comparison};
use crate::registration::{self, InitialGuess, Registration, RegistrationConfig, RegistrationError};
use crate::report::{self, InputFile, ReportInputs, Timings};

/// Fewest points a cloud must have to be compared at all.
pub const MIN_POINTS: usize = 10;

/// The automatic least defect side, in the coarser model's resolutions.
/// Two reconstructions of one surface differ by a centimetre here and there
/// over patches about one stereo window wide (a stud's edge, the gap
/// between legs) — above the noise, but not a defect; a real change of
/// interest spans more. At 2 windows the simulator tower's 12 cm dent
/// (1.6 windows above the threshold) was missed; at 1.5 it is found, and
/// three dog pairs compared with no least side at all showed no false
/// defect (the demo's evidence, README).
pub const MIN_DEFECT_RESOLUTIONS: f64 = 1.5;

/// [`MIN_DEFECT_RESOLUTIONS`] × the coarser recorded resolution of the two
/// clouds (in one frame), or 0 when neither records one.
fn least_side_from_resolution_m(reference: &PointCloud, current_aligned: &PointCloud) -> f64 {
    let coarser = [reference.resolution_m, current_aligned.resolution_m].into_iter().flatten().reduce(f64::max);
    coarser.map_or(0.0, |r| MIN_DEFECT_RESOLUTIONS * r)
}

/// The automatic weak threshold of the hysteresis growth: growth
/// ([`compare::WEAK_THRESHOLD_FRACTION`]) for clouds that record no
/// resolution (scans, surveys, synthetic pairs), none (1) when either model
/// records one. A reconstruction's rims are blurred across its matching
/// window, so the points there deviate without the structure having moved,
/// and growing into them adds false changes. Measured with growth at 0.75
/// on one run of the demo's three model pairs, point precision fell from
/// 0.972 / 0.979 / 0.981 to 0.941 / 0.964 / 0.955 (tower, dog, chair) for at
/// most 0.036 of recall; on the synthetic lattice anchor growth raised
/// recall from 0.888 to 0.950 (100k points) and from 0.949 to 0.972 (1M),
/// precision staying at 0.995 and 0.982 (README).
pub fn weak_fraction_for(reference: &PointCloud, current_aligned: &PointCloud) -> f64 {
    if reference.resolution_m.is_some() || current_aligned.resolution_m.is_some() {
        1.0
    } else {
        compare::WEAK_THRESHOLD_FRACTION
    }
}

/// Everything that can go wrong comparing two files, naming the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum InspectionError {
    /// A point-cloud file could not be read.
    #[error("cannot read point cloud {path}")]
    ReadCloud {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A point-cloud file could not be parsed.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// A cloud has too few points to be compared.
    #[error("{path}: {points} points; a comparison needs at least {MIN_POINTS}")]
    TooFewPoints {
        /// The file.
        path: PathBuf,
        /// Points it holds.
        points: usize,
    },
    /// A label file could not be read.
    #[error("cannot read labels {path}")]
    ReadLabels {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A label file holds something other than 0 or 1.
    #[error("{path}:{line}: expected 0 or 1, found {found:?}")]
    Label {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What the line holds.
        found: String,
    },
    /// The clouds could not be aligned.
    #[error("aligning {current} to {reference}")]
    Registration {
        /// The reference file.
        reference: PathBuf,
        /// The current file.
        current: PathBuf,
        /// Why (boxed: it is large and rare).
        #[source]
        source: Box<RegistrationError>,
    },
    /// The comparison (or the metrics against ground truth) failed.
    #[error(transparent)]
    Compare(#[from] CompareError),
    /// The report could not be encoded.
    #[error(transparent)]
    Report(#[from] report::ReportError),
}

/// Ground-truth label files: one 0/1 label per point, one per line, in input order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TruthFiles {
    /// Labels of the reference cloud.
    pub reference: PathBuf,
    /// Labels of the current cloud.
    pub current: PathBuf,
}

/// How to compare: the options `twinspect compare` and `twinspect inspect` share.
#[derive(Debug, Clone, PartialEq)]
pub struct CompareOptions {
    /// Normal-distance threshold, metres; `None` chooses it from the aligned clouds' noise.
    pub threshold_m: Option<f64>,
    /// Smallest defect area, m²; `None` derives it from the threshold.
    pub min_defect_area_m2: Option<f64>,
    /// Least side of the derived smallest defect, metres: the smallest
    /// feature the models resolve sideways. `None` takes
    /// [`MIN_DEFECT_RESOLUTIONS`] of the coarser model's recorded resolution
    /// (both clouds in the reference's frame), or 0 (the threshold alone)
    /// when neither file records one.
    pub min_defect_side_m: Option<f64>,
    /// The hysteresis's weak threshold as a fraction of the strong one, in
    /// (0, 1]; `None` chooses it from the models ([`weak_fraction_for`]).
    pub weak_threshold_fraction: Option<f64>,
    /// Estimate a scale factor (false: rigid alignment, the clouds share a scale).
    pub estimate_scale: bool,
    /// Start ICP at the identity instead of the coarse alignment (clouds already roughly aligned).
    pub start_at_identity: bool,
    /// Ground truth, for precision and recall in the report.
    pub truth: Option<TruthFiles>,
}

impl Default for CompareOptions {
    fn default() -> Self {
        Self {
            threshold_m: None,
            min_defect_area_m2: None,
            min_defect_side_m: None,
            weak_threshold_fraction: None,
            estimate_scale: true,
            start_at_identity: false,
            truth: None,
        }
    }
}

/// What a comparison of two files produced.
#[derive(Debug, Clone)]
pub struct CompareOutcome {
    /// The reference file as read (path, SHA-256 of the bytes read, points).
    pub reference_file: InputFile,
    /// The current file as read.
    pub current_file: InputFile,
    /// The alignment of the current cloud to the reference.
    pub registration: Registration,
    /// The comparison of the aligned clouds.
    pub comparison: Comparison,
    /// Metrics against ground truth, when label files were given.
    pub metrics: Option<Metrics>,
    /// Seconds per stage.
    pub timings: Timings,
    /// The rendered report: `(file name, bytes)`, not yet written.
    pub files: Vec<(String, Vec<u8>)>,
}

/// Reads, aligns and compares `current` against `reference` and renders the report.
pub fn compare_files(
    reference: &Path,
    current: &Path,
    options: &CompareOptions,
) -> Result<CompareOutcome, InspectionError> {
    let started = Instant::now();
    let ((reference_cloud, reference_file), (current_cloud, current_file)) =
        (read_cloud(reference)?, read_cloud(current)?);
    let truth = match &options.truth {
        Some(files) => Some((read_labels(&files.reference)?, read_labels(&files.current)?)),
        None => None,
    };
    let read_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let config = RegistrationConfig {
        estimate_scale: options.estimate_scale,
        initial: if options.start_at_identity { InitialGuess::Identity } else { InitialGuess::Auto },
        ..RegistrationConfig::default()
    };
    let registration = registration::register(&reference_cloud, &current_cloud, &config).map_err(|source| {
        InspectionError::Registration {
            reference: reference.to_path_buf(),
            current: current.to_path_buf(),
            source: Box::new(source),
        }
    })?;
    let current_aligned = current_cloud.transformed(&registration.reference_from_current);
    let register_s = started.elapsed().as_secs_f64();
    tracing::info!(
        scale = registration.scale,
        rmse_m = registration.rmse_m,
        converged = registration.converged,
        "aligned"
    );

    let started = Instant::now();
    let mut params = CompareParams::default();
    params.threshold.explicit_m = options.threshold_m;
    params.min_defect_area_m2 = options.min_defect_area_m2;
    params.min_defect_side_m =
        options.min_defect_side_m.unwrap_or_else(|| least_side_from_resolution_m(&reference_cloud, &current_aligned));
    params.weak_threshold_fraction =
        options.weak_threshold_fraction.unwrap_or_else(|| weak_fraction_for(&reference_cloud, &current_aligned));
    let comparison = compare::compare(&reference_cloud, &current_aligned, &params)?;
    let compare_s = started.elapsed().as_secs_f64();

    let metrics = match &truth {
        Some((truth_reference, truth_current)) => Some(compare::metrics::evaluate(
            &comparison,
            &reference_cloud,
            &current_aligned,
            truth_reference,
            truth_current,
            compare::metrics::DEFAULT_COVERAGE,
        )?),
        None => None,
    };
    let timings = Timings { read_s, register_s, compare_s };
    let files = report::render(&ReportInputs {
        reference_file: reference_file.clone(),
        current_file: current_file.clone(),
        reference: &reference_cloud,
        current_aligned: &current_aligned,
        registration: &registration,
        comparison: &comparison,
        metrics,
        timings,
    })?;
    Ok(CompareOutcome { reference_file, current_file, registration, comparison, metrics, timings, files })
}

/// Reads a cloud and describes the file (the hash is of the bytes parsed).
fn read_cloud(path: &Path) -> Result<(PointCloud, InputFile), InspectionError> {
    let bytes =
        std::fs::read(path).map_err(|source| InspectionError::ReadCloud { path: path.to_path_buf(), source })?;
    let sha256 = format!("{:x}", Sha256::digest(&bytes));
    let cloud = cloud::read(path)?;
    if cloud.len() < MIN_POINTS {
        return Err(InspectionError::TooFewPoints { path: path.to_path_buf(), points: cloud.len() });
    }
    let file =
        InputFile { path: path.display().to_string(), sha256, points: cloud.len(), resolution_m: cloud.resolution_m };
    Ok((cloud, file))
}

/// Reads one 0/1 label per line (blank lines are skipped).
fn read_labels(path: &Path) -> Result<Vec<bool>, InspectionError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| InspectionError::ReadLabels { path: path.to_path_buf(), source })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| match l.trim() {
            "0" => Ok(false),
            "1" => Ok(true),
            other => Err(InspectionError::Label { path: path.to_path_buf(), line: i + 1, found: other.to_string() }),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_label_that_is_neither_0_nor_1_is_reported_with_its_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("labels.txt");
        std::fs::write(&path, "0\n\n1\nyes\n").unwrap();
        let error = read_labels(&path).unwrap_err().to_string();
        assert!(error.contains("labels.txt:4"), "{error}");
        assert!(error.contains("\"yes\""), "{error}");
    }

    /// Writes `cloud` as a PLY named `name` in `dir`, recording `resolution_m`.
    fn write_with_resolution(dir: &Path, name: &str, cloud: &PointCloud, resolution_m: Option<f64>) -> PathBuf {
        let path = dir.join(name);
        cloud::ply::write(&path, &PointCloud { resolution_m, ..cloud.clone() }).unwrap();
        path
    }

    fn report_json(outcome: &CompareOutcome) -> serde_json::Value {
        let (_, json) = outcome.files.iter().find(|(name, _)| name == "report.json").unwrap();
        serde_json::from_slice(json).unwrap()
    }

    #[test]
    fn the_least_defect_side_follows_the_coarser_recorded_resolution_unless_given() {
        use crate::compare::synthetic::{SyntheticParams, generate};
        let dir = tempfile::tempdir().unwrap();
        let pair = generate(&SyntheticParams { points_per_cloud: 6_000, ..SyntheticParams::default() });
        let write = |name: &str, cloud: &PointCloud, resolution_m: Option<f64>| {
            write_with_resolution(dir.path(), name, cloud, resolution_m)
        };
        let options = CompareOptions { estimate_scale: false, start_at_identity: true, ..CompareOptions::default() };
        let side_m = |reference: &Path, current: &Path, options: &CompareOptions| {
            let outcome = compare_files(reference, current, options).unwrap();
            let report = report_json(&outcome);
            assert_eq!(report["threshold"]["min_defect_side_m"].as_f64(), Some(outcome.comparison.min_defect_side_m));
            (outcome.comparison.min_defect_side_m, report["inputs"]["current"]["resolution_m"].as_f64())
        };

        let reference = write("reference.ply", &pair.reference, Some(0.04));
        let current = write("current.ply", &pair.current, Some(0.06));
        let (side, recorded) = side_m(&reference, &current, &options);
        assert!((side - MIN_DEFECT_RESOLUTIONS * 0.06).abs() < 1e-9, "{side}");
        assert_eq!(recorded, Some(0.06));

        let given = CompareOptions { min_defect_side_m: Some(0.02), ..options.clone() };
        assert_eq!(side_m(&reference, &current, &given).0, 0.02);

        let scan = write("scan.ply", &pair.current, None);
        let (side, recorded) = side_m(&reference, &scan, &options);
        assert!((side - MIN_DEFECT_RESOLUTIONS * 0.04).abs() < 1e-9, "one known resolution still bounds: {side}");
        assert_eq!(recorded, None);
        let bare = write("bare.ply", &pair.reference, None);
        assert_eq!(side_m(&bare, &scan, &options).0, 0.0);
    }

    #[test]
    fn hysteresis_grows_changes_in_clouds_without_a_recorded_resolution_only_unless_told() {
        use crate::compare::synthetic::{SyntheticParams, generate};
        let dir = tempfile::tempdir().unwrap();
        let pair = generate(&SyntheticParams { points_per_cloud: 6_000, ..SyntheticParams::default() });
        let write = |name: &str, cloud: &PointCloud, resolution_m: Option<f64>| {
            write_with_resolution(dir.path(), name, cloud, resolution_m)
        };
        let options = CompareOptions { estimate_scale: false, start_at_identity: true, ..CompareOptions::default() };
        let fraction = |reference: &Path, current: &Path, options: &CompareOptions| {
            let outcome = compare_files(reference, current, options).unwrap();
            let report = report_json(&outcome);
            let fraction = outcome.comparison.weak_threshold_fraction;
            assert_eq!(report["threshold"]["weak_fraction"].as_f64(), Some(fraction));
            let grown = &report["threshold"]["grown_points"];
            let reported = grown["reference"].as_u64().unwrap() + grown["current"].as_u64().unwrap();
            let counted = outcome.comparison.reference.grown_points + outcome.comparison.current.grown_points;
            assert_eq!(reported, counted as u64);
            (fraction, counted)
        };
        let (scan_reference, scan_current) =
            (write("a.ply", &pair.reference, None), write("b.ply", &pair.current, None));
        let (scans, grown) = fraction(&scan_reference, &scan_current, &options);
        assert_eq!(scans, compare::WEAK_THRESHOLD_FRACTION);
        assert!(grown > 0, "the pair's changes have rims to grow into");
        let model = write("model.ply", &pair.current, Some(0.01));
        assert_eq!(fraction(&scan_reference, &model, &options), (1.0, 0));
        let told = CompareOptions { weak_threshold_fraction: Some(0.6), ..options.clone() };
        assert_eq!(fraction(&scan_reference, &model, &told).0, 0.6);
    }

    #[test]
    fn a_cloud_of_fewer_than_ten_points_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tiny.ply");
        let points = (0..3).map(|i| nalgebra::Point3::new(f64::from(i), 0.0, 0.0)).collect();
        cloud::ply::write(&path, &PointCloud::new(points)).unwrap();
        let error = compare_files(&path, &path, &CompareOptions::default()).unwrap_err().to_string();
        assert!(error.contains("tiny.ply: 3 points"), "{error}");
    }
}
