//! Registration: the similarity `reference_from_current` that lays the
//! current cloud onto the reference.
//!
//! Small and pure, after KISS-ICP: no files, no formats, only positions.
//!
//! 1. **Coarse alignment** ([`coarse::coarse_alignment`]) when the clouds may
//!    be far apart: centroids, principal axes, RMS radii for scale, and a
//!    search over the 24 proper signed axis permutations (plus extra turns
//!    about the distinct axis when two principal extents are nearly equal),
//!    each scored after a short ICP. The initial guess competes as well.
//! 2. **Point-to-point ICP, coarse to fine** over voxel-downsampled clouds
//!    (default voxel sizes: the reference's diagonal / 30, / 80, / 200),
//!    each iteration solving Umeyama's closed form for rotation, translation
//!    and scale ([`umeyama::umeyama`]) with Geman–McClure weights whose scale
//!    is set from the residuals' median ([`kernel`]).
//! 3. **Point-to-plane refinement** ([`point_to_plane::step`]) at the finest
//!    level with the same kernel on the signed plane distances. When scale
//!    is estimated it is refined here too (a 7th parameter): point-to-point
//!    scale between two independent samplings is biased by a few tenths of
//!    a percent, plane distances are not.
//!
//! Correspondences come from bounded nearest-neighbour queries (the bound
//! follows the kernel scale), in parallel, reference indexed once per level.
//! Both clouds are shifted to their centroids before any arithmetic, so UTM
//! coordinates keep their precision and the point-to-plane system stays well
//! conditioned; the result is shifted back.
//!
//! When too few current points end up on the reference surface, or the
//! plane residuals of the matched points spread wider than the finest voxel
//! (the clouds do not overlap, or are different objects laid over each
//! other), [`register`] returns [`RegistrationError::NoOverlap`] rather than
//! a transform.

pub mod coarse;
pub mod kernel;
pub mod point_to_plane;
pub mod umeyama;

use nalgebra::{Matrix4, Point3, Similarity3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use crate::cloud::stats::median;
use crate::cloud::{Aabb, CloudError, PointCloud, SpatialIndex, normals, voxel};

/// Fewest points a cloud may have (after downsampling, a similarity needs
/// at least three pairs; fewer than this cannot be trusted).
pub const MIN_POINTS: usize = 10;

/// Everything that can make registration fail.
#[derive(Debug, thiserror::Error)]
pub enum RegistrationError {
    /// A cloud has too few points.
    #[error("the {which} cloud has {count} points; registration needs at least {min}")]
    TooFewPoints {
        /// `reference` or `current`.
        which: &'static str,
        /// Its size.
        count: usize,
        /// [`MIN_POINTS`].
        min: usize,
    },
    /// A cloud is invalid (non-finite coordinates, …).
    #[error("the {which} cloud is invalid")]
    InvalidCloud {
        /// `reference` or `current`.
        which: &'static str,
        /// The cloud module's error.
        #[source]
        source: CloudError,
    },
    /// A configuration value is out of range.
    #[error("registration config: {field}: {message}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// All points of a cloud coincide (or lie on a line): nothing to align.
    #[error("the {which} cloud is degenerate: {message}")]
    Degenerate {
        /// `reference` or `current`.
        which: &'static str,
        /// What is wrong.
        message: String,
    },
    /// No current point has a reference neighbour within the search bound.
    #[error(
        "no correspondences within {max_distance_m:.3} m at voxel size {voxel_size_m:.3} m: the clouds do not overlap from this initial guess"
    )]
    NoCorrespondences {
        /// The level's voxel size.
        voxel_size_m: f64,
        /// The search bound.
        max_distance_m: f64,
    },
    /// ICP changed the scale by more than [`MAX_SCALE_CHANGE`]: it
    /// collapsed (or blew up) instead of converging.
    #[error(
        "the scale did not converge: ICP took it from {start_scale:.4} to {final_scale:.4}, more than a factor {max_change} (the current cloud shrinks onto the reference when most of its points are far from the reference surface); align rigidly (--no-scale) or start from a better guess"
    )]
    ScaleDiverged {
        /// The scale ICP started from.
        start_scale: f64,
        /// Where it ended.
        final_scale: f64,
        /// [`MAX_SCALE_CHANGE`].
        max_change: f64,
    },
    /// After alignment too few current points lie on the reference surface,
    /// or the plane residuals are spread wider than the finest voxel (two
    /// different shapes laid over each other).
    #[error(
        "the clouds do not overlap: {:.1} % of current points lie within {inlier_distance_m:.3} m of the reference after alignment (at least {:.0} % required), plane residuals spread σ̂ = {residual_sigma_m:.3} m (at most {allowed_sigma_m:.3} m); rmse {rmse_m:.3} m",
        inlier_fraction * 100.0,
        min_inlier_fraction * 100.0
    )]
    NoOverlap {
        /// Robust spread of the plane residuals, metres.
        residual_sigma_m: f64,
        /// The largest spread accepted: the finest voxel size or the
        /// reference's sample spacing, whichever is larger, metres.
        allowed_sigma_m: f64,
        /// The fraction achieved.
        inlier_fraction: f64,
        /// [`RegistrationConfig::min_inlier_fraction`].
        min_inlier_fraction: f64,
        /// The inlier distance used.
        inlier_distance_m: f64,
        /// The residual of the best alignment found.
        rmse_m: f64,
    },
}

/// ICP refines a scale; it cannot find one from scratch. A final scale
/// more than this factor away from where ICP started (the coarse
/// alignment's estimate, the given guess, or 1) is a collapse: when most
/// current points are far from the reference surface (a sparse model with
/// gross errors, clouds that barely overlap), shrinking the current cloud
/// into a blob on the reference reduces every residual, and each iteration
/// shrinks it further. Legitimate corrections of a coarse estimate stay
/// well inside the factor (the 5 % of the benchmark pairs; tens of percent
/// where a partial scan skews the coarse estimate's RMS radii).
pub const MAX_SCALE_CHANGE: f64 = 4.0;

/// Where ICP starts.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum InitialGuess {
    /// Coarse alignment; the identity competes among its candidates.
    #[default]
    Auto,
    /// Start at the identity (clouds already roughly aligned).
    Identity,
    /// Start at this `reference_from_current`.
    Given(Similarity3<f64>),
}

/// Registration settings. Every field has a default that needs no tuning;
/// lengths are in the reference's units (metres).
#[derive(Debug, Clone, PartialEq)]
pub struct RegistrationConfig {
    /// Voxel sizes, coarse to fine. `None`: the reference's bounding-box
    /// diagonal divided by 30, 80 and 200.
    pub voxel_sizes_m: Option<Vec<f64>>,
    /// Estimate scale (Umeyama's c); `false` for a rigid alignment.
    pub estimate_scale: bool,
    /// Where to start.
    pub initial: InitialGuess,
    /// Point-to-point iterations per level, at most.
    pub max_iterations_per_level: usize,
    /// Point-to-plane iterations at the finest level, at most (0 disables).
    pub point_to_plane_iterations: usize,
    /// Neighbours for the reference normals of the point-to-plane stage.
    pub normal_neighbours: usize,
    /// Below this fraction of inliers the clouds are declared not to overlap.
    pub min_inlier_fraction: f64,
    /// Converged when an iteration rotates by less than this (radians) …
    pub convergence_rotation_rad: f64,
    /// … and moves by less than this fraction of the level's voxel size …
    pub convergence_translation_voxels: f64,
    /// … and changes the scale by less than this ratio.
    pub convergence_scale: f64,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            voxel_sizes_m: None,
            estimate_scale: true,
            initial: InitialGuess::Auto,
            max_iterations_per_level: 20,
            point_to_plane_iterations: 30,
            normal_neighbours: 10,
            min_inlier_fraction: 0.3,
            // 1e-5 rad is 0.0006°, a hundredth of the accuracy asked for;
            // tighter only buys iterations.
            convergence_rotation_rad: 1e-5,
            convergence_translation_voxels: 1e-4,
            convergence_scale: 1e-6,
        }
    }
}

/// The result of [`register`].
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// Maps current coordinates into the reference frame:
    /// `p_reference = reference_from_current * p_current`.
    pub reference_from_current: Similarity3<f64>,
    /// Its scale factor (1 when `estimate_scale` is off).
    pub scale: f64,
    /// RMS point-to-plane distance of the inlier correspondences at the
    /// finest level, metres.
    pub rmse_m: f64,
    /// Fraction of the finest-level current points within the inlier
    /// distance of the reference.
    pub inlier_fraction: f64,
    /// The inlier distance: 3 σ̂ of the plane residuals (σ̂ at most one
    /// finest voxel) plus the reference's sample spacing, metres.
    pub inlier_distance_m: f64,
    /// ICP iterations, all levels and stages together.
    pub iterations: usize,
    /// True when the final stage met the convergence criteria before its
    /// iteration limit.
    pub converged: bool,
}

impl Registration {
    /// `reference_from_current` as a 4×4 homogeneous matrix.
    pub fn matrix(&self) -> Matrix4<f64> {
        self.reference_from_current.to_homogeneous()
    }
}

/// Aligns `current` to `reference`.
pub fn register(
    reference: &PointCloud,
    current: &PointCloud,
    config: &RegistrationConfig,
) -> Result<Registration, RegistrationError> {
    check_config(config)?;
    let reference_centroid = check_cloud(reference, "reference")?;
    let current_centroid = check_cloud(current, "current")?;
    let diagonal_m = reference.bounds().map_or(0.0, |b| b.diagonal_m());
    let current_diagonal = current.bounds().map_or(0.0, |b| b.diagonal_m());
    if diagonal_m <= 0.0 || current_diagonal <= 0.0 {
        let which = if diagonal_m > 0.0 { "current" } else { "reference" };
        return Err(RegistrationError::Degenerate { which, message: "all points coincide".into() });
    }
    let voxel_sizes_m = match &config.voxel_sizes_m {
        Some(sizes) => sizes.clone(),
        None => vec![diagonal_m / 30.0, diagonal_m / 80.0, diagonal_m / 200.0],
    };

    // Work in centroid-centred frames: ref_c = ref − c_ref, cur_c = cur − c_cur.
    let reference_c: Vec<Point3<f64>> =
        reference.positions.iter().map(|p| Point3::from(p - reference_centroid)).collect();
    let current_c: Vec<Point3<f64>> = current.positions.iter().map(|p| Point3::from(p - current_centroid)).collect();
    let to_centred = |reference_from_current: &Similarity3<f64>| {
        Similarity3::from_parts(Translation3::from(-reference_centroid.coords), UnitQuaternion::identity(), 1.0)
            * reference_from_current
            * Similarity3::from_parts(Translation3::from(current_centroid.coords), UnitQuaternion::identity(), 1.0)
    };
    let from_centred = |centred: &Similarity3<f64>| {
        Similarity3::from_parts(Translation3::from(reference_centroid.coords), UnitQuaternion::identity(), 1.0)
            * centred
            * Similarity3::from_parts(Translation3::from(-current_centroid.coords), UnitQuaternion::identity(), 1.0)
    };

    let mut iterations = 0;
    let mut transform = match config.initial {
        InitialGuess::Identity => to_centred(&Similarity3::identity()),
        InitialGuess::Given(guess) => to_centred(&guess),
        InitialGuess::Auto => {
            let found = coarse::align_centred(&reference_c, &current_c, to_centred(&Similarity3::identity()), config)?;
            iterations += found.iterations;
            found.transform
        }
    };

    let start_scale = transform.scaling();
    let levels = voxel_sizes_m.len();
    let stage_started = std::time::Instant::now();
    let mut max_distance_m = diagonal_m;
    let mut finest = None;
    let mut converged = false;
    for (level, &voxel_size_m) in voxel_sizes_m.iter().enumerate() {
        // Side by side: each grouping's radix sort runs on one core.
        let (reference_down, current_down) = rayon::join(
            || downsample(&reference_c, voxel_size_m, "reference"),
            || downsample(&current_c, voxel_size_m / transform.scaling(), "current"),
        );
        let (reference_down, current_down) = (reference_down?, current_down?);
        let index = SpatialIndex::new(&reference_down)
            .map_err(|source| RegistrationError::InvalidCloud { which: "reference", source })?;
        if level == 0 && config.estimate_scale {
            // Rigid first: far from the solution, nearest neighbours pull
            // towards the centre and a free scale shrinks to fit them, then
            // locks in. Rotation and translation first, scale once they hold.
            let rigid = point_to_point(
                &index,
                &reference_down,
                &current_down,
                transform,
                PointToPointSettings {
                    voxel_size_m,
                    max_distance_m,
                    iterations: config.max_iterations_per_level,
                    estimate_scale: false,
                    config,
                },
            )?;
            iterations += rigid.iterations;
            transform = rigid.transform;
            max_distance_m = (SEARCH_IN_SCALES * rigid.kernel_scale_m).max(voxel_size_m);
        }
        let finest_before_planes =
            level + 1 == levels && config.point_to_plane_iterations > 0 && !config.estimate_scale;
        let level_iterations = if finest_before_planes {
            config.max_iterations_per_level.min(FINEST_RIGID_POINT_TO_POINT_ITERATIONS)
        } else {
            config.max_iterations_per_level
        };
        let outcome = point_to_point(
            &index,
            &reference_down,
            &current_down,
            transform,
            PointToPointSettings {
                voxel_size_m,
                max_distance_m,
                iterations: level_iterations,
                estimate_scale: config.estimate_scale,
                config,
            },
        )?;
        iterations += outcome.iterations;
        transform = outcome.transform;
        converged = outcome.converged;
        tracing::debug!(
            voxel_size_m,
            points = current_down.len(),
            iterations = outcome.iterations,
            converged,
            elapsed_s = stage_started.elapsed().as_secs_f64(),
            "point-to-point level"
        );
        // The next level starts from a bound that holds this level's inliers.
        max_distance_m = (SEARCH_IN_SCALES * outcome.kernel_scale_m).max(voxel_size_m);
        if level + 1 == levels {
            finest = Some((reference_down, current_down, index, voxel_size_m));
        }
    }
    let Some((reference_down, current_down, index, voxel_size_m)) = finest else {
        return Err(RegistrationError::InvalidConfig { field: "voxel_sizes_m", message: "no levels".into() });
    };

    let reference_normals = normals::estimate_with_index(
        &reference_down,
        &index,
        config.normal_neighbours,
        normals::Orientation::AwayFromCentroid,
    )
    .map_err(|source| RegistrationError::InvalidCloud { which: "reference", source })?;
    if config.point_to_plane_iterations > 0 {
        let outcome = refine_point_to_plane(
            &index,
            &reference_down,
            &reference_normals,
            &current_down,
            transform,
            voxel_size_m,
            max_distance_m,
            config,
        );
        iterations += outcome.iterations;
        transform = outcome.transform;
        converged = outcome.converged;
        tracing::debug!(
            iterations = outcome.iterations,
            converged,
            elapsed_s = stage_started.elapsed().as_secs_f64(),
            "point-to-plane refinement"
        );
    }

    let scale_change = transform.scaling() / start_scale;
    if !(scale_change.is_finite() && (1.0 / MAX_SCALE_CHANGE..=MAX_SCALE_CHANGE).contains(&scale_change)) {
        return Err(RegistrationError::ScaleDiverged {
            start_scale,
            final_scale: transform.scaling(),
            max_change: MAX_SCALE_CHANGE,
        });
    }

    let quality =
        quality(&index, &reference_down, &reference_normals, &current_down, &transform, max_distance_m, voxel_size_m);
    // The spread allowed: one finest voxel, or the reference's sample
    // spacing where that is coarser (sparse scans).
    let allowed_sigma_m = voxel_size_m.max(quality.spacing_m);
    if quality.inlier_fraction < config.min_inlier_fraction || quality.residual_sigma_m > allowed_sigma_m {
        return Err(RegistrationError::NoOverlap {
            residual_sigma_m: quality.residual_sigma_m,
            allowed_sigma_m,
            inlier_fraction: quality.inlier_fraction,
            min_inlier_fraction: config.min_inlier_fraction,
            inlier_distance_m: quality.inlier_distance_m,
            rmse_m: quality.rmse_m,
        });
    }
    let reference_from_current = from_centred(&transform);
    Ok(Registration {
        reference_from_current,
        scale: reference_from_current.scaling(),
        rmse_m: quality.rmse_m,
        inlier_fraction: quality.inlier_fraction,
        inlier_distance_m: quality.inlier_distance_m,
        iterations,
        converged,
    })
}

/// The correspondence search bound, in kernel scales: beyond 3 c the
/// Geman–McClure weight is below 1 %, so pairs farther away only cost time.
const SEARCH_IN_SCALES: f64 = 3.0;

fn check_config(config: &RegistrationConfig) -> Result<(), RegistrationError> {
    let invalid = |field, message: String| Err(RegistrationError::InvalidConfig { field, message });
    if let Some(sizes) = &config.voxel_sizes_m {
        if sizes.is_empty() {
            return invalid("voxel_sizes_m", "needs at least one level".into());
        }
        if let Some(bad) = sizes.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return invalid("voxel_sizes_m", format!("{bad} is not a positive size"));
        }
    }
    if !(0.0..=1.0).contains(&config.min_inlier_fraction) {
        return invalid("min_inlier_fraction", format!("{} is not in [0, 1]", config.min_inlier_fraction));
    }
    if config.normal_neighbours < 3 {
        return invalid("normal_neighbours", format!("{} < 3", config.normal_neighbours));
    }
    if config.max_iterations_per_level == 0 {
        return invalid("max_iterations_per_level", "must be at least 1".into());
    }
    if let InitialGuess::Given(guess) = config.initial
        && !(guess.scaling() > 0.0 && guess.to_homogeneous().iter().all(|v| v.is_finite()))
    {
        return invalid("initial", "the given transform is not a finite similarity with positive scale".into());
    }
    Ok(())
}

fn check_cloud(cloud: &PointCloud, which: &'static str) -> Result<Point3<f64>, RegistrationError> {
    cloud.validate(which).map_err(|source| RegistrationError::InvalidCloud { which, source })?;
    if cloud.len() < MIN_POINTS {
        return Err(RegistrationError::TooFewPoints { which, count: cloud.len(), min: MIN_POINTS });
    }
    cloud.centroid().ok_or(RegistrationError::TooFewPoints { which, count: 0, min: MIN_POINTS })
}

fn downsample(
    positions: &[Point3<f64>],
    voxel_size_m: f64,
    which: &'static str,
) -> Result<Vec<Point3<f64>>, RegistrationError> {
    let down = voxel::downsample_positions(positions, voxel_size_m)
        .map_err(|source| RegistrationError::InvalidCloud { which, source })?;
    if down.len() < MIN_POINTS {
        // Too coarse for this cloud: use it as it is.
        return Ok(positions.to_vec());
    }
    Ok(down)
}

/// What one ICP stage ended with.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Outcome {
    pub transform: Similarity3<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// The last kernel scale c, metres.
    pub kernel_scale_m: f64,
}

pub(crate) struct PointToPointSettings<'a> {
    pub voxel_size_m: f64,
    pub max_distance_m: f64,
    pub iterations: usize,
    pub estimate_scale: bool,
    pub config: &'a RegistrationConfig,
}

/// The floor of the kernel scale: far below any sensor noise, far above
/// rounding.
fn scale_floor(voxel_size_m: f64) -> f64 {
    1e-6 * voxel_size_m
}

/// Point-to-point ICP with Umeyama's similarity and Geman–McClure weights.
///
/// Each iteration k: moved pᵢ = T_k xᵢ; matches yᵢ = NN(pᵢ) within the bound
/// d_k; residuals rᵢ = ‖pᵢ − yᵢ‖; scale c_k = 3 · 1.4826 · median rᵢ;
/// weights wᵢ = (1 + rᵢ²/c_k²)⁻²; T_{k+1} = argmin Σ wᵢ ‖yᵢ − T xᵢ‖²
/// (Umeyama, closed form); d_{k+1} = max(3 c_k, voxel size).
pub(crate) fn point_to_point(
    index: &SpatialIndex,
    reference: &[Point3<f64>],
    current: &[Point3<f64>],
    start: Similarity3<f64>,
    settings: PointToPointSettings,
) -> Result<Outcome, RegistrationError> {
    let PointToPointSettings { voxel_size_m, mut max_distance_m, iterations, estimate_scale, config } = settings;
    // Point-to-point converges slowly (linearly, sliding along surfaces);
    // when point-to-plane follows, stop it at a looser tolerance and let the
    // faster-converging stage finish.
    let tolerance = if config.point_to_plane_iterations > 0 { POINT_TO_POINT_TOLERANCE } else { 1.0 };
    let mut transform = start;
    let mut kernel_scale_m = max_distance_m;
    for iteration in 0..iterations {
        let moved: Vec<Point3<f64>> = current.par_iter().with_min_len(1024).map(|p| transform * p).collect();
        let found = index.nearest_within_batch(&moved, max_distance_m);
        let mut sources = Vec::with_capacity(found.len());
        let mut targets = Vec::with_capacity(found.len());
        let mut residuals = Vec::with_capacity(found.len());
        for (x, neighbour) in current.iter().zip(&found) {
            if let Some(n) = neighbour {
                sources.push(*x);
                targets.push(reference[n.index]);
                residuals.push(n.distance_m());
            }
        }
        if sources.len() < 3 {
            return Err(RegistrationError::NoCorrespondences { voxel_size_m, max_distance_m });
        }
        // Floored at the voxel size: below it residuals are sampling, not
        // change, and a dominant plane (a floor) must not turn every other
        // surface into an outlier while the alignment is still coarse.
        kernel_scale_m = kernel::adaptive_scale(&residuals, voxel_size_m).unwrap_or(max_distance_m);
        let weights: Vec<f64> = residuals.iter().map(|&r| kernel::geman_mcclure_weight(r, kernel_scale_m)).collect();
        // Without scale estimation the scale stays at the start's (a
        // candidate's PCA scale, or 1): solve the rigid part on scaled sources.
        let fixed_scale = start.scaling();
        if !estimate_scale {
            for x in &mut sources {
                *x = Point3::from(x.coords * fixed_scale);
            }
        }
        let solved = umeyama::umeyama(&sources, &targets, &weights, estimate_scale)
            .map(|t| if estimate_scale { t } else { t * Similarity3::from_scaling(fixed_scale) });
        let Some(next) = solved else {
            return Err(RegistrationError::Degenerate {
                which: "current",
                message: format!("the correspondences at voxel size {voxel_size_m:.3} m do not determine a transform"),
            });
        };
        let done = small_change(&transform, &next, voxel_size_m, config, tolerance);
        transform = next;
        max_distance_m = (SEARCH_IN_SCALES * kernel_scale_m).max(voxel_size_m);
        if done {
            return Ok(Outcome { transform, iterations: iteration + 1, converged: true, kernel_scale_m });
        }
    }
    Ok(Outcome { transform, iterations, converged: false, kernel_scale_m })
}

/// Point-to-point stages stop at this multiple of the convergence
/// thresholds when point-to-plane refinement follows.
const POINT_TO_POINT_TOLERANCE: f64 = 10.0;

/// Point-to-point iterations at the finest level, at most, in a rigid
/// registration that point-to-plane refinement follows: there
/// point-to-point only has to set the kernel scale and the search bound;
/// left to converge it creeps along the surfaces (the demo's chair: 20
/// iterations, 1.2 s, not converged), which the plane distances settle in a
/// few. With scale the full count stays: the plane stage's scale starts
/// from point-to-point's, and from five iterations missed 0.1 % on a 180°
/// turn.
const FINEST_RIGID_POINT_TO_POINT_ITERATIONS: usize = 5;

fn small_change(
    a: &Similarity3<f64>,
    b: &Similarity3<f64>,
    voxel_size_m: f64,
    config: &RegistrationConfig,
    tolerance: f64,
) -> bool {
    let rotation = a.isometry.rotation.angle_to(&b.isometry.rotation);
    let translation = (a.isometry.translation.vector - b.isometry.translation.vector).norm();
    let scale = (a.scaling() / b.scaling() - 1.0).abs();
    rotation < tolerance * config.convergence_rotation_rad
        && translation < tolerance * config.convergence_translation_voxels * voxel_size_m
        && scale < tolerance * config.convergence_scale
}

/// Point-to-plane refinement has settled when an iteration moves no point
/// of the current cloud by more than this fraction of the kernel scale c
/// (c = 3σ̂, so 3 % of the residuals' noise). On the demo's stereo models
/// (σ̂ ≈ 5 mm, ~100k points) the refinement otherwise crept on by about
/// 10⁻⁴ rad an iteration, a tenth of a millimetre at the model's ends,
/// for all of its 30 iterations: statistically a real slide along a weakly
/// constrained direction, but one that changes no distance the comparison
/// measures. Measured: chair registration 62 → 41 iterations (2.5 → 1.7 s);
/// on the 1M lattice anchor rotation error 0.035° → 0.037° and scale
/// error 0.006 % → 0.019 % (a millimetre at 5 m), within the targets of
/// 0.05° and 0.1 %; 0.003 kept more of that accuracy (0.036°, 0.009 %)
/// but saved only 13 iterations on the chair.
const SETTLED_MOTION_IN_SCALES: f64 = 0.01;

/// The eight corners of the points' axis-aligned bounding box (all at the
/// origin for no points).
fn box_corners(points: &[Point3<f64>]) -> [Point3<f64>; 8] {
    Aabb::of_points(points).map_or([Point3::origin(); 8], |b| b.corners())
}

/// The farthest that any point of the box with these corners moves from
/// `a` to `b`: p ↦ b p − a p is affine, so its length is convex and peaks
/// at a corner.
fn largest_motion_m(a: &Similarity3<f64>, b: &Similarity3<f64>, corners: &[Point3<f64>; 8]) -> f64 {
    corners.iter().map(|c| (b * c - a * c).norm()).fold(0.0, f64::max)
}

/// Point-to-plane refinement (scale refined too when it is estimated).
#[allow(clippy::too_many_arguments)]
fn refine_point_to_plane(
    index: &SpatialIndex,
    reference: &[Point3<f64>],
    reference_normals: &[Vector3<f64>],
    current: &[Point3<f64>],
    start: Similarity3<f64>,
    voxel_size_m: f64,
    max_distance_m: f64,
    config: &RegistrationConfig,
) -> Outcome {
    let mut transform = start;
    let mut max_distance_m = max_distance_m;
    let mut kernel_scale_m = max_distance_m;
    let corners = box_corners(current);
    for iteration in 0..config.point_to_plane_iterations {
        let moved: Vec<Point3<f64>> = current.par_iter().with_min_len(1024).map(|p| transform * p).collect();
        let found = index.nearest_within_batch(&moved, max_distance_m);
        let mut points = Vec::with_capacity(found.len());
        let mut matches = Vec::with_capacity(found.len());
        let mut normals = Vec::with_capacity(found.len());
        let mut residuals = Vec::with_capacity(found.len());
        for (p, neighbour) in moved.iter().zip(&found) {
            if let Some(n) = neighbour {
                let (q, normal) = (reference[n.index], reference_normals[n.index]);
                points.push(*p);
                matches.push(q);
                normals.push(normal);
                residuals.push((p - q).dot(&normal));
            }
        }
        let Some(scale) = kernel::adaptive_scale(&residuals, scale_floor(voxel_size_m)) else {
            break;
        };
        kernel_scale_m = scale;
        let weights: Vec<f64> = residuals.iter().map(|&r| kernel::geman_mcclure_weight(r, scale)).collect();
        let Some(delta) = point_to_plane::step(&points, &matches, &normals, &weights, config.estimate_scale) else {
            break;
        };
        let next = delta * transform;
        let done = small_change(&transform, &next, voxel_size_m, config, 1.0)
            || largest_motion_m(&transform, &next, &corners) < SETTLED_MOTION_IN_SCALES * scale;
        transform = next;
        // Keep the point-to-point bound: plane residuals ignore the
        // tangential offset between two independent samplings.
        max_distance_m = max_distance_m.max(voxel_size_m);
        if done {
            return Outcome { transform, iterations: iteration + 1, converged: true, kernel_scale_m };
        }
    }
    Outcome { transform, iterations: config.point_to_plane_iterations, converged: false, kernel_scale_m }
}

struct Quality {
    rmse_m: f64,
    /// σ̂ of the plane residuals (uncapped).
    residual_sigma_m: f64,
    /// The reference's median nearest-neighbour spacing.
    spacing_m: f64,
    inlier_fraction: f64,
    inlier_distance_m: f64,
}

/// Inliers: current points whose nearest reference point is within the
/// reference's median sample spacing + 3 σ̂ (plane residuals), the latter
/// capped at three finest voxels — otherwise two different shapes, whose
/// residuals are all large, would count everything as an inlier.
fn quality(
    index: &SpatialIndex,
    reference: &[Point3<f64>],
    reference_normals: &[Vector3<f64>],
    current: &[Point3<f64>],
    transform: &Similarity3<f64>,
    max_distance_m: f64,
    voxel_size_m: f64,
) -> Quality {
    let mut spacing: Vec<f64> = reference
        .par_iter()
        .with_min_len(1024)
        .map(|p| index.k_nearest(p, 2).get(1).map_or(0.0, |n| n.distance_m()))
        .collect();
    let spacing_m = median(&mut spacing).unwrap_or(0.0);
    let moved: Vec<Point3<f64>> = current.par_iter().with_min_len(1024).map(|p| transform * p).collect();
    let bound = max_distance_m.max(2.0 * spacing_m);
    let found = index.nearest_within_batch(&moved, bound);
    let plane: Vec<(f64, f64)> = moved
        .iter()
        .zip(&found)
        .filter_map(|(p, n)| n.map(|n| ((p - reference[n.index]).dot(&reference_normals[n.index]), n.distance_m())))
        .collect();
    let plane_residuals: Vec<f64> = plane.iter().map(|(r, _)| *r).collect();
    let residual_sigma_m = kernel::robust_sigma(&plane_residuals).unwrap_or(f64::INFINITY);
    let sigma = residual_sigma_m.min(voxel_size_m);
    let inlier_distance_m = 3.0 * sigma + spacing_m;
    let inliers: Vec<f64> = plane
        .iter()
        .filter(|(r, d)| *d <= inlier_distance_m && r.abs() <= 3.0 * sigma.max(1e-12))
        .map(|(r, _)| *r)
        .collect();
    let rmse_m = if inliers.is_empty() {
        f64::INFINITY
    } else {
        (inliers.iter().map(|r| r * r).sum::<f64>() / inliers.len() as f64).sqrt()
    };
    Quality {
        rmse_m,
        residual_sigma_m,
        spacing_m,
        inlier_fraction: inliers.len() as f64 / current.len().max(1) as f64,
        inlier_distance_m,
    }
}

#[cfg(test)]
mod tests;
