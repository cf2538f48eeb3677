//! Coarse alignment for clouds that may be arbitrarily rotated, shifted and
//! scaled relative to each other.
//!
//! With centroids c, covariances C and their eigenvectors A (columns, by
//! decreasing eigenvalue), a candidate is
//!
//! R = A_ref M A_curᵀ, s = √(tr C_ref / tr C_cur), t = c_ref − s R c_cur,
//!
//! for every signed permutation matrix M with det R = +1 (24 of them: PCA
//! fixes each axis only up to sign, and near-equal eigenvalues may swap).
//! When two principal extents are within 15 % of each other, their axes are
//! arbitrary within a plane, so turns of 30° about the remaining axis are
//! added. The caller's initial guess competes too. Every candidate is scored
//! by a truncated nearest-neighbour residual on clouds downsampled to about
//! the diagonal / 40; the best few get a short ICP and are scored again.

use nalgebra::{Matrix3, Point3, Rotation3, Similarity3, SymmetricEigen, Translation3, Unit, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::{
    MIN_POINTS, Outcome, PointToPointSettings, RegistrationConfig, RegistrationError, downsample, point_to_point,
};
use crate::cloud::SpatialIndex;

/// Candidates that get a short ICP after the first scoring.
const REFINED_CANDIDATES: usize = 6;
/// Candidates that the screening on a sample keeps for the full scoring.
const SCREENED_CANDIDATES: usize = 24;
/// Points of each cloud (voxel centroids) the screening scores on, at most.
const SCREENING_POINTS: usize = 200;
/// Iterations of that short ICP.
const REFINE_ITERATIONS: usize = 15;
/// Points used for the principal axes, at most.
const PCA_POINTS: usize = 200_000;
/// Two eigenvalues closer than this ratio count as equal.
const NEAR_EQUAL_RATIO: f64 = 0.85;

/// `reference_from_current` from shape alone (see the module doc). Both
/// clouds need at least [`MIN_POINTS`] finite points.
pub fn coarse_alignment(
    reference: &[Point3<f64>],
    current: &[Point3<f64>],
) -> Result<Similarity3<f64>, RegistrationError> {
    let config = RegistrationConfig::default();
    let reference_centroid = super::check_cloud(&crate::cloud::PointCloud::new(reference.to_vec()), "reference")?;
    let current_centroid = super::check_cloud(&crate::cloud::PointCloud::new(current.to_vec()), "current")?;
    let reference_c: Vec<Point3<f64>> = reference.iter().map(|p| Point3::from(p - reference_centroid)).collect();
    let current_c: Vec<Point3<f64>> = current.iter().map(|p| Point3::from(p - current_centroid)).collect();
    let identity = Similarity3::from_parts(
        Translation3::from(current_centroid - reference_centroid),
        UnitQuaternion::identity(),
        1.0,
    );
    let found = align_centred(&reference_c, &current_c, identity, &config)?;
    Ok(Similarity3::from_parts(Translation3::from(reference_centroid.coords), UnitQuaternion::identity(), 1.0)
        * found.transform
        * Similarity3::from_parts(Translation3::from(-current_centroid.coords), UnitQuaternion::identity(), 1.0))
}

/// Principal axes (columns, by decreasing eigenvalue, right-handed) and eigenvalues.
fn principal_axes(points: &[Point3<f64>]) -> (Matrix3<f64>, Vector3<f64>) {
    let n = points.len().max(1) as f64;
    let mean: Vector3<f64> = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let covariance = points.iter().fold(Matrix3::zeros(), |c, p| {
        let d = p.coords - mean;
        c + d * d.transpose()
    }) / n;
    let eigen = SymmetricEigen::new(covariance);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let mut axes = Matrix3::from_columns(&order.map(|i| eigen.eigenvectors.column(i).into_owned()));
    // A right-handed frame, so every proper M gives a proper R.
    if axes.determinant() < 0.0 {
        axes.set_column(2, &(-axes.column(2)));
    }
    (axes, Vector3::from(order.map(|i| eigen.eigenvalues[i].max(0.0))))
}

/// Every k-th point, k chosen so at most `max` remain.
fn strided(points: &[Point3<f64>], max: usize) -> Vec<Point3<f64>> {
    let step = points.len().div_ceil(max.max(1)).max(1);
    points.iter().step_by(step).copied().collect()
}

/// The 24 proper signed permutation matrices.
fn signed_permutations() -> Vec<Matrix3<f64>> {
    const PERMUTATIONS: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let mut out = Vec::with_capacity(24);
    for permutation in PERMUTATIONS {
        for signs in 0..8u8 {
            let mut m = Matrix3::zeros();
            for (row, &column) in permutation.iter().enumerate() {
                m[(row, column)] = if signs & (1 << row) == 0 { 1.0 } else { -1.0 };
            }
            if m.determinant() > 0.0 {
                out.push(m);
            }
        }
    }
    out
}

/// The distinct axis (index) when two of the three eigenvalues are nearly
/// equal and the third is not.
fn symmetric_axis(eigenvalues: &Vector3<f64>) -> Option<usize> {
    let close = |a: f64, b: f64| a.min(b) >= NEAR_EQUAL_RATIO * a.max(b);
    let (l0, l1, l2) = (eigenvalues[0], eigenvalues[1], eigenvalues[2]);
    match (close(l0, l1), close(l1, l2)) {
        (true, false) => Some(2),
        (false, true) => Some(0),
        _ => None,
    }
}

/// Mean of min(r², cap²) over the points of `from` moved by `transform` to
/// their neighbours in `to` (a missing neighbour costs cap²), in the units
/// of `to` times `unit` (to compare both directions in reference units).
fn truncated_residual(
    to: &SpatialIndex,
    from: &[Point3<f64>],
    transform: &Similarity3<f64>,
    cap_m: f64,
    unit: f64,
) -> f64 {
    let cap2 = cap_m * cap_m;
    let total: f64 = from
        .par_iter()
        .with_min_len(256)
        .map(|p| to.nearest_within(&(transform * p), cap_m).map_or(cap2, |n| n.distance_sq_m2.min(cap2)))
        .sum();
    total * unit * unit / from.len().max(1) as f64
}

/// The candidate's score, both ways: current → reference measures fit, and
/// reference → current measures coverage, so a candidate that shrinks the
/// current cloud onto one patch of the reference (which fits well one way)
/// scores badly.
struct Scorer<'a> {
    reference_index: &'a SpatialIndex,
    reference: &'a [Point3<f64>],
    current_index: &'a SpatialIndex,
    current: &'a [Point3<f64>],
    cap_m: f64,
}

impl Scorer<'_> {
    fn score(&self, reference_from_current: &Similarity3<f64>) -> f64 {
        let s = reference_from_current.scaling();
        let fit = truncated_residual(self.reference_index, self.current, reference_from_current, self.cap_m, 1.0);
        let coverage = truncated_residual(
            self.current_index,
            self.reference,
            &reference_from_current.inverse(),
            self.cap_m / s,
            s,
        );
        fit + coverage
    }
}

/// Coarse alignment between centroid-centred clouds; `initial` (also in
/// centred frames) competes with the shape-based candidates.
pub(crate) fn align_centred(
    reference: &[Point3<f64>],
    current: &[Point3<f64>],
    initial: Similarity3<f64>,
    config: &RegistrationConfig,
) -> Result<Outcome, RegistrationError> {
    // Principal axes and scale from the points themselves (a strided
    // subsample): voxel centroids would not do, because how many voxels a
    // surface occupies depends on how it is turned against the grid.
    let (reference_axes, reference_eigenvalues) = principal_axes(&strided(reference, PCA_POINTS));
    let (current_axes, current_eigenvalues) = principal_axes(&strided(current, PCA_POINTS));
    if reference_eigenvalues[1] <= 0.0 || current_eigenvalues[1] <= 0.0 {
        let which = if reference_eigenvalues[1] <= 0.0 { "reference" } else { "current" };
        return Err(RegistrationError::Degenerate { which, message: "the points lie on a line".into() });
    }
    let scale =
        if config.estimate_scale { (reference_eigenvalues.sum() / current_eigenvalues.sum()).sqrt() } else { 1.0 };
    let reference_diagonal = crate::cloud::PointCloud::new(reference.to_vec()).bounds().map_or(0.0, |b| b.diagonal_m());
    let voxel_size_m = reference_diagonal / 40.0;
    let (reference_down, current_down) = rayon::join(
        || downsample(reference, voxel_size_m, "reference"),
        || downsample(current, voxel_size_m / scale, "current"),
    );
    let (reference_down, current_down) = (reference_down?, current_down?);
    if reference_down.len() < MIN_POINTS || current_down.len() < MIN_POINTS {
        return Err(RegistrationError::Degenerate { which: "current", message: "too few distinct points".into() });
    }
    let index = SpatialIndex::new(&reference_down)
        .map_err(|source| RegistrationError::InvalidCloud { which: "reference", source })?;
    let current_index = SpatialIndex::new(&current_down)
        .map_err(|source| RegistrationError::InvalidCloud { which: "current", source })?;

    let mut rotations: Vec<Matrix3<f64>> =
        signed_permutations().iter().map(|m| reference_axes * m * current_axes.transpose()).collect();
    if let Some(axis) = symmetric_axis(&reference_eigenvalues).or(symmetric_axis(&current_eigenvalues)) {
        let about = Unit::new_normalize(reference_axes.column(axis).into_owned());
        let base = rotations.clone();
        for step in 1..12 {
            let turn = Rotation3::from_axis_angle(&about, f64::from(step) * 30f64.to_radians());
            rotations.extend(base.iter().map(|r| turn.matrix() * r));
        }
    }
    let mut candidates: Vec<Similarity3<f64>> = rotations
        .iter()
        .map(|r| {
            // Orthonormal by construction; nalgebra's iterative `from_matrix`
            // can fail to terminate on exact 180° turns.
            let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
            Similarity3::from_parts(Translation3::identity(), rotation, scale)
        })
        .collect();
    candidates.push(initial);

    let scorer = Scorer {
        reference_index: &index,
        reference: &reference_down,
        current_index: &current_index,
        current: &current_down,
        cap_m: 2.0 * voxel_size_m,
    };
    // Screening first: a tower symmetric about its axis has 289
    // candidates, and scoring each on every voxel was two thirds of the
    // coarse alignment (0.27 s of 0.40 on the 1M-point benchmark lattice).
    // A strided sample of the voxels ranks them well enough to keep the
    // best few, which are then scored in full.
    let by_score = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let mut shortlist: Vec<usize> = (0..candidates.len()).collect();
    if candidates.len() > SCREENED_CANDIDATES {
        let (reference_sample, current_sample) =
            (strided(&reference_down, SCREENING_POINTS), strided(&current_down, SCREENING_POINTS));
        let screen = Scorer { reference: &reference_sample, current: &current_sample, ..scorer };
        let mut screened: Vec<(f64, usize)> =
            candidates.iter().enumerate().map(|(i, t)| (screen.score(t), i)).collect();
        screened.sort_by(by_score);
        shortlist = screened.iter().take(SCREENED_CANDIDATES).map(|&(_, i)| i).collect();
    }
    let mut scored: Vec<(f64, usize)> = shortlist.iter().map(|&i| (scorer.score(&candidates[i]), i)).collect();
    scored.sort_by(by_score);

    let mut best: Option<(f64, Outcome)> = None;
    let mut iterations = 0;
    for &(_, i) in scored.iter().take(REFINED_CANDIDATES) {
        let refined = point_to_point(
            &index,
            &reference_down,
            &current_down,
            candidates[i],
            PointToPointSettings {
                voxel_size_m,
                max_distance_m: reference_diagonal / 4.0,
                iterations: REFINE_ITERATIONS,
                // Rigid: the PCA scale is close, and a free scale lets a
                // wrong candidate shrink onto a patch of the reference.
                estimate_scale: false,
                config,
            },
        );
        let Ok(outcome) = refined else { continue };
        iterations += outcome.iterations;
        let score = scorer.score(&outcome.transform);
        if best.as_ref().is_none_or(|(s, _)| score < *s) {
            best = Some((score, outcome));
        }
    }
    let Some((_, mut outcome)) = best else {
        return Err(RegistrationError::NoCorrespondences { voxel_size_m, max_distance_m: reference_diagonal / 4.0 });
    };
    outcome.iterations = iterations;
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn there_are_24_proper_signed_permutations() {
        let all = signed_permutations();
        assert_eq!(all.len(), 24);
        assert!(
            all.iter()
                .all(|m| (m.determinant() - 1.0).abs() < 1e-12
                    && (m * m.transpose() - Matrix3::identity()).norm() < 1e-12)
        );
    }

    #[test]
    fn near_equal_eigenvalues_name_the_distinct_axis() {
        assert_eq!(symmetric_axis(&Vector3::new(10.0, 9.5, 1.0)), Some(2));
        assert_eq!(symmetric_axis(&Vector3::new(10.0, 2.0, 1.9)), Some(0));
        assert_eq!(symmetric_axis(&Vector3::new(10.0, 5.0, 1.0)), None);
        assert_eq!(symmetric_axis(&Vector3::new(1.0, 1.0, 1.0)), None);
    }
}
