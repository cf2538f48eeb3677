//! Change detection between two aligned clouds of one structure: the stored
//! reference and the current state (already registered into the
//! reference's frame).
//!
//! Owns, in pipeline order:
//! 1. [`distance`] — per point, both ways, in parallel: the bounded
//!    nearest-neighbour distance to the other cloud and the signed distance
//!    to the other cloud's local plane with its roughness (M3C2-style).
//!    The noise is first estimated on an evenly spread sample of each cloud
//!    (8192 points) measured in full; with the thresholds it gives, the full
//!    pass fits planes only where they can change a label
//!    ([`distance::SecondFit`]): none where the nearest point alone is
//!    within half the normal threshold, the first plane only where it
//!    clearly calls a point matched, both elsewhere. That keeps the labels
//!    and defects (tested) and takes most plane fits out of the
//!    comparison's time.
//! 2. [`threshold`] — the change threshold from the noise of the bulk
//!    (median/MAD of the plane residuals on that sample, a multiplier and a
//!    spacing floor) or given explicitly, reported as a [`Threshold`].
//! 3. Labelling (here): a point is *over threshold* when
//!
//!    d_nn > T_nn   (nothing of the other cloud nearby: missing or added)
//!    or |d_n| > max(T_n, m · r)   (off the other surface along its normal)
//!
//!    where r is the roughness of the other cloud's neighbours and m the
//!    threshold multiplier: the plane test finds a dent of a few σ over an
//!    area that the nearest-neighbour distance alone loses in the sampling
//!    gaps, and a rough neighbourhood (an edge, a corner) raises its own bar.
//! 4. [`hysteresis`] — growth of the over-threshold points into their
//!    neighbours that pass a weak threshold (a fraction of both bars,
//!    default 3/4): a change's rim, where its displacement falls through
//!    the strong threshold, joins the change; noise does not.
//! 5. [`cluster`] — grid DBSCAN of each cloud's over-threshold points.
//! 6. [`defect`] — clusters named missing / added / displaced / deformed,
//!    with centroid, oriented box, area and deviations. A defect must cover
//!    at least the *significant area* — a square of a few normal thresholds
//!    on a side (and at least of the smallest side the models resolve,
//!    when the caller knows it), or an area given explicitly: smaller patches of a noisy
//!    model (an MVS floater, a sliver that one capture saw and the other
//!    did not) are indistinguishable from its noise. A point is *changed*
//!    when it belongs to a defect; over-threshold strays that form no
//!    significant cluster are noise and stay unchanged.
//! 7. [`metrics`] — precision and recall against per-point ground truth.
//!
//! Also [`synthetic`]: the generator of test pairs with known changes.
//!
//! Does not own: registration (`registration`), file formats (`cloud`),
//! report files or colours (`report`). Pure: no files, no clocks.

pub mod cluster;
pub mod defect;
pub mod distance;
pub mod hysteresis;
pub mod metrics;
pub mod synthetic;
pub mod threshold;

use std::fmt;

use nalgebra::Point3;
use rayon::prelude::*;

pub use cluster::DbscanParams;
pub use defect::{Defect, DefectKind, OrientedBox};
pub use distance::{LocalPlane, PointDistance};
pub use metrics::{DefectMetrics, Metrics, PointMetrics};
pub use threshold::{Threshold, ThresholdMethod, ThresholdParams};

use crate::cloud::stats::median;
use crate::cloud::{CloudError, PointCloud, SpatialIndex};

/// Which of the two clouds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudRole {
    /// The stored reference model.
    Reference,
    /// The current state, aligned to the reference.
    Current,
}

impl fmt::Display for CloudRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            CloudRole::Reference => "reference",
            CloudRole::Current => "current",
        })
    }
}

/// Everything that can go wrong comparing two clouds.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A cloud has too few points to fit a local surface.
    #[error("the {cloud} cloud has {found} points; comparing needs at least {needed}")]
    TooFewPoints {
        /// Which cloud.
        cloud: CloudRole,
        /// Its point count.
        found: usize,
        /// The minimum.
        needed: usize,
    },
    /// A cloud is malformed (a non-finite coordinate, mismatched attributes)
    /// or cannot be indexed.
    #[error("the {cloud} cloud: {source}")]
    InvalidCloud {
        /// Which cloud.
        cloud: CloudRole,
        /// What is wrong, naming the point.
        #[source]
        source: CloudError,
    },
    /// A parameter is out of range.
    #[error("{parameter}: {message}")]
    InvalidParameter {
        /// The parameter.
        parameter: &'static str,
        /// What was given and what is allowed.
        message: String,
    },
    /// Ground-truth labels of the wrong length.
    #[error("the {cloud} truth has {found} labels for {expected} points")]
    TruthLength {
        /// Which cloud the labels are for.
        cloud: CloudRole,
        /// The cloud's point count.
        expected: usize,
        /// The number of labels.
        found: usize,
    },
}

/// Tunables of a comparison. The defaults need no tuning for clouds whose
/// noise and spacing are unknown: every scale derives from the data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompareParams {
    /// The change threshold (automatic by default).
    pub threshold: ThresholdParams,
    /// k: neighbours of the other cloud that fit each local plane (default 12).
    pub neighbours: usize,
    /// DBSCAN ε in point spacings when `cluster_eps_m` is `None` (default 4).
    pub cluster_eps_spacings: f64,
    /// DBSCAN ε in metres, overriding `cluster_eps_spacings`.
    pub cluster_eps_m: Option<f64>,
    /// Points within ε (itself included) that make a DBSCAN core point (default 4).
    pub min_core_neighbours: usize,
    /// Smallest cluster reported as a defect, points (default 20).
    pub min_defect_points: usize,
    /// Smallest defect area, m²; `None` takes a square of
    /// [`CompareParams::min_defect_side_thresholds`] normal thresholds on a side.
    /// A defect narrower than the square's side must also stand off the
    /// other cloud by that side (see `significant`).
    pub min_defect_area_m2: Option<f64>,
    /// Side of the automatic smallest defect, in normal thresholds (default
    /// 4: a defect must be several times larger across than it is deep at
    /// the detection limit).
    pub min_defect_side_thresholds: f64,
    /// Least side of the automatic smallest defect, metres (default 0): the
    /// smallest feature the models resolve sideways, which their depth
    /// noise does not tell (a reconstruction's is a few pixel footprints,
    /// `reconstruct::footprint`). Ignored when `min_defect_area_m2` is given.
    pub min_defect_side_m: f64,
    /// Fit both planes of [`distance::measure`] for every point, not only
    /// where they can change a label (default `false`, see
    /// [`distance::SecondFit`]). Labels and defects agree either way
    /// (tested); every matched point's reported deviation then comes from
    /// the centred plane (not from the nearest point's distance or the
    /// first plane), at several times the time.
    pub exact_planes: bool,
    /// The weak threshold of the hysteresis growth, as a fraction of both
    /// bars (T_nn and max(T_n, m · r)), in (0, 1] (default 0.75: 3σ̂ at the
    /// default multiplier of 4). 1 grows nothing. Growth reaches as far as
    /// the clustering's ε from a point already over threshold.
    pub weak_threshold_fraction: f64,
}

impl Default for CompareParams {
    fn default() -> Self {
        Self {
            threshold: ThresholdParams::default(),
            neighbours: 12,
            cluster_eps_spacings: 4.0,
            cluster_eps_m: None,
            min_core_neighbours: 4,
            min_defect_points: 20,
            min_defect_area_m2: None,
            min_defect_side_thresholds: 4.0,
            min_defect_side_m: 0.0,
            exact_planes: false,
            weak_threshold_fraction: WEAK_THRESHOLD_FRACTION,
        }
    }
}

impl CompareParams {
    fn validate(&self) -> Result<(), CompareError> {
        let positive = |parameter: &'static str, value: f64| {
            if value > 0.0 && value.is_finite() {
                Ok(())
            } else {
                Err(CompareError::InvalidParameter { parameter, message: format!("{value} is not a positive number") })
            }
        };
        if let Some(t) = self.threshold.explicit_m {
            positive("threshold_m", t)?;
        }
        positive("threshold multiplier", self.threshold.multiplier)?;
        if let Some(a) = self.min_defect_area_m2
            && !(a.is_finite() && a >= 0.0)
        {
            return Err(CompareError::InvalidParameter {
                parameter: "min_defect_area_m2",
                message: format!("{a} is not an area ≥ 0"),
            });
        }
        if !(self.min_defect_side_thresholds.is_finite() && self.min_defect_side_thresholds >= 0.0) {
            return Err(CompareError::InvalidParameter {
                parameter: "min_defect_side_thresholds",
                message: format!("{} is not a number ≥ 0", self.min_defect_side_thresholds),
            });
        }
        if !(self.min_defect_side_m.is_finite() && self.min_defect_side_m >= 0.0) {
            return Err(CompareError::InvalidParameter {
                parameter: "min_defect_side_m",
                message: format!("{} is not a length ≥ 0", self.min_defect_side_m),
            });
        }
        if !(self.weak_threshold_fraction > 0.0 && self.weak_threshold_fraction <= 1.0) {
            return Err(CompareError::InvalidParameter {
                parameter: "weak_threshold_fraction",
                message: format!("{} is not in (0, 1]", self.weak_threshold_fraction),
            });
        }
        positive("cap multiplier", self.threshold.cap_multiplier)?;
        positive("cluster_eps_spacings", self.cluster_eps_spacings)?;
        if let Some(eps) = self.cluster_eps_m {
            positive("cluster_eps_m", eps)?;
        }
        for (parameter, value) in
            [("spacing floor", self.threshold.spacing_floor), ("gap spacings", self.threshold.gap_spacings)]
        {
            if !(value >= 0.0 && value.is_finite()) {
                return Err(CompareError::InvalidParameter { parameter, message: format!("{value} is not ≥ 0") });
            }
        }
        if self.neighbours < 3 {
            return Err(CompareError::InvalidParameter {
                parameter: "neighbours",
                message: format!("{} cannot fit a plane (need 3 or more)", self.neighbours),
            });
        }
        Ok(())
    }
}

/// What the comparison found for one cloud, per point in input order.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudComparison {
    /// The raw measurements against the other cloud.
    pub distances: Vec<PointDistance>,
    /// The distance that decided the label, metres: d_nn where it exceeds
    /// T_nn (saturated at the search cap), otherwise |d_n| (or d_nn where no
    /// plane was fitted: none could be, or the nearest point alone called
    /// the point matched).
    pub deviation_m: Vec<f64>,
    /// Over threshold (before clustering): over the strong threshold, or
    /// grown into by hysteresis.
    pub over_threshold: Vec<bool>,
    /// How many of the over-threshold points only the hysteresis growth made so.
    pub grown_points: usize,
    /// Part of a defect.
    pub changed: Vec<bool>,
    /// The defect's id, or −1.
    pub defect_id: Vec<i32>,
    /// Surface area per point, m² (from the other cloud's k-NN balls).
    pub area_per_point_m2: f64,
}

/// The per-point columns a report writes: `distance`, `changed`, `defect_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct PerPointColumns<'a> {
    /// Deviation, metres.
    pub distance_m: &'a [f64],
    /// 1 for changed, 0 for matched.
    pub changed: Vec<u8>,
    /// Defect id or −1.
    pub defect_id: &'a [i32],
}

impl CloudComparison {
    /// The columns for the report writer, in input order.
    pub fn columns(&self) -> PerPointColumns<'_> {
        PerPointColumns {
            distance_m: &self.deviation_m,
            changed: self.changed.iter().map(|&c| u8::from(c)).collect(),
            defect_id: &self.defect_id,
        }
    }
}

/// The result of [`compare`].
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The thresholds used and how they were chosen.
    pub threshold: Threshold,
    /// The clustering used (ε resolved to metres).
    pub clustering: DbscanParams,
    /// The smallest defect area kept, m² (given or from the threshold).
    pub min_defect_area_m2: f64,
    /// The least side of the automatic smallest defect, metres (0: none).
    pub min_defect_side_m: f64,
    /// k of the plane fits.
    pub neighbours: usize,
    /// The weak threshold of the hysteresis growth, as a fraction of the strong.
    pub weak_threshold_fraction: f64,
    /// Reference → current.
    pub reference: CloudComparison,
    /// Current → reference.
    pub current: CloudComparison,
    /// The defects, largest first.
    pub defects: Vec<Defect>,
}

/// Compares two aligned clouds (`current` already in `reference`'s frame).
pub fn compare(
    reference: &PointCloud,
    current: &PointCloud,
    params: &CompareParams,
) -> Result<Comparison, CompareError> {
    params.validate()?;
    check_cloud(reference, CloudRole::Reference)?;
    check_cloud(current, CloudRole::Current)?;
    let (ref_index, cur_index) =
        rayon::join(|| SpatialIndex::new(&reference.positions), || SpatialIndex::new(&current.positions));
    let ref_index = ref_index.map_err(|source| CompareError::InvalidCloud { cloud: CloudRole::Reference, source })?;
    let cur_index = cur_index.map_err(|source| CompareError::InvalidCloud { cloud: CloudRole::Current, source })?;
    let k = params.neighbours;
    let (ref_pos, cur_pos) = (&reference.positions[..], &current.positions[..]);
    let (ref_normals, cur_normals) = (reference.normals.as_deref(), current.normals.as_deref());

    let (ref_spacing, cur_spacing) = rayon::join(
        || threshold::point_spacing_m(ref_pos, &ref_index),
        || threshold::point_spacing_m(cur_pos, &cur_index),
    );
    let spacing_m = ref_spacing.max(cur_spacing);

    // Neighbour grids in front of the trees for the plane fits' k-nearest
    // queries where they pay (a fast path only: the results are the tree's).
    let (ref_grid, cur_grid) = rayon::join(
        || distance::neighbour_grid(ref_pos, &ref_index, k),
        || distance::neighbour_grid(cur_pos, &cur_index, k),
    );
    let reference_side =
        distance::Other { positions: ref_pos, normals: ref_normals, index: &ref_index, grid: ref_grid.as_ref() };
    let current_side =
        distance::Other { positions: cur_pos, normals: cur_normals, index: &cur_index, grid: cur_grid.as_ref() };

    // The noise, and with it the thresholds and the search cap, from an
    // evenly spread sample of both clouds measured in full (both plane
    // fits) and without a useful cap (the union's diagonal): the full pass
    // needs the thresholds to know which points are clearly matched.
    let diagonal_m = union_diagonal_m(reference, current).max(f64::MIN_POSITIVE);
    let sample = |positions: &[Point3<f64>]| -> Vec<Point3<f64>> {
        threshold::sample_indices(positions.len(), NOISE_SAMPLE_POINTS).map(|i| positions[i]).collect()
    };
    let (sample_ref, sample_cur) = (sample(ref_pos), sample(cur_pos));
    let always = distance::SecondFit::Always;
    let (pre_ref, pre_cur) = rayon::join(
        || distance::measure_all(&sample_ref, &current_side, k, diagonal_m, always),
        || distance::measure_all(&sample_cur, &reference_side, k, diagonal_m, always),
    );
    let threshold = sampled_threshold(&params.threshold, &pre_ref, &pre_cur, spacing_m);

    let m = params.threshold.multiplier;
    let second_fit = if params.exact_planes {
        always
    } else {
        distance::SecondFit::UnlessClearlyMatched { normal_m: threshold.normal_m, roughness_multiplier: m }
    };
    let cap_m = threshold.search_cap_m;
    let (mut ref_d, mut cur_d) = rayon::join(
        || distance::measure_all(ref_pos, &current_side, k, cap_m, second_fit),
        || distance::measure_all(cur_pos, &reference_side, k, cap_m, second_fit),
    );

    let label = |d: &[PointDistance]| -> (Vec<bool>, Vec<f64>) {
        d.par_iter().map(|d| (over_threshold(d, &threshold, m, 1.0), deviation_m(d, &threshold))).unzip()
    };
    let ((mut ref_over, mut ref_dev), (mut cur_over, mut cur_dev)) = rayon::join(|| label(&ref_d), || label(&cur_d));
    // The density of each cloud, seen from the other cloud's k-NN balls
    // around points on its surface: the sample's centred planes (a first
    // plane's ball is centred on a point of the cloud, and its k-th
    // neighbour is farther, by 6 % on the demo's dog).
    let sample_over =
        |d: &[PointDistance]| -> Vec<bool> { d.iter().map(|d| over_threshold(d, &threshold, m, 1.0)).collect() };
    let ref_area = area_per_point_m2(&pre_cur, &sample_over(&pre_cur), k);
    let cur_area = area_per_point_m2(&pre_ref, &sample_over(&pre_ref), k);

    let eps_m = params.cluster_eps_m.unwrap_or(params.cluster_eps_spacings * spacing_m);
    let eps_m = if eps_m > 0.0 { eps_m } else { threshold.gap_m };

    // Hysteresis: a candidate whose measurement stopped short of the
    // centred plane (matched by its nearest point, or keeping a first plane
    // that reads low by up to ~1σ) is measured again in full, and joins
    // when it passes the weak bars.
    let weak = params.weak_threshold_fraction;
    let (ref_grown, cur_grown) = if weak < 1.0 {
        let grow = |positions: &[Point3<f64>],
                    index: &SpatialIndex,
                    over: &[bool],
                    measured: &[PointDistance],
                    other: &distance::Other| {
            hysteresis::grow(positions, index, over, eps_m, |i| {
                let d = if second_fit.cut_short(&measured[i]) {
                    distance::measure(&positions[i], other, k, cap_m, always)
                } else {
                    measured[i]
                };
                over_threshold(&d, &threshold, m, weak).then_some(d)
            })
        };
        rayon::join(
            || grow(ref_pos, &ref_index, &ref_over, &ref_d, &current_side),
            || grow(cur_pos, &cur_index, &cur_over, &cur_d, &reference_side),
        )
    } else {
        (Vec::new(), Vec::new())
    };
    for (grown, d, over, dev) in
        [(&ref_grown, &mut ref_d, &mut ref_over, &mut ref_dev), (&cur_grown, &mut cur_d, &mut cur_over, &mut cur_dev)]
    {
        for &(i, measured) in grown {
            d[i] = measured;
            over[i] = true;
            dev[i] = deviation_m(&measured, &threshold);
        }
    }
    let clustering =
        DbscanParams { eps_m, min_neighbours: params.min_core_neighbours, min_points: params.min_defect_points };
    let (ref_clusters, cur_clusters) =
        rayon::join(|| clusters_of(ref_pos, &ref_over, &clustering), || clusters_of(cur_pos, &cur_over, &clustering));

    let ref_side = defect::Side {
        positions: ref_pos,
        distances: &ref_d,
        deviation_m: &ref_dev,
        clusters: ref_clusters,
        area_per_point_m2: ref_area,
    };
    let cur_side = defect::Side {
        positions: cur_pos,
        distances: &cur_d,
        deviation_m: &cur_dev,
        clusters: cur_clusters,
        area_per_point_m2: cur_area,
    };
    let min_defect_area_m2 = params.min_defect_area_m2.unwrap_or_else(|| {
        (params.min_defect_side_thresholds * threshold.normal_m).max(params.min_defect_side_m).powi(2)
    });
    let defects = significant(
        defect::assemble(&ref_side, &cur_side, threshold.gap_m),
        min_defect_area_m2,
        threshold.search_cap_m,
    );

    let mut ref_id = vec![-1i32; ref_pos.len()];
    let mut cur_id = vec![-1i32; cur_pos.len()];
    for d in &defects {
        let id = i32::try_from(d.id).unwrap_or(i32::MAX);
        d.reference_points.iter().for_each(|&i| ref_id[i] = id);
        d.current_points.iter().for_each(|&i| cur_id[i] = id);
    }
    let finish = |distances, deviation_m, over_threshold, grown_points, defect_id: Vec<i32>, area_per_point_m2| {
        CloudComparison {
            distances,
            deviation_m,
            over_threshold,
            grown_points,
            changed: defect_id.iter().map(|&d| d >= 0).collect(),
            defect_id,
            area_per_point_m2,
        }
    };
    Ok(Comparison {
        threshold,
        clustering,
        min_defect_area_m2,
        min_defect_side_m: params.min_defect_side_m,
        neighbours: k,
        weak_threshold_fraction: weak,
        reference: finish(ref_d, ref_dev, ref_over, ref_grown.len(), ref_id, ref_area),
        current: finish(cur_d, cur_dev, cur_over, cur_grown.len(), cur_id, cur_area),
        defects,
    })
}

/// The thresholds from the sample's measurements, as the full pass would
/// see them: a point with no neighbour within the search cap counts as a
/// large residual (it is changed), and the cap itself follows from the
/// noise, so the cap is set from the uncapped noise, the noise estimated
/// again with that cap, and the cap widened once if the noise grew past it.
fn sampled_threshold(
    params: &ThresholdParams,
    sample_ref: &[PointDistance],
    sample_cur: &[PointDistance],
    spacing_m: f64,
) -> Threshold {
    let mut threshold = params.resolve(noise_sigma_m(sample_ref, sample_cur), spacing_m);
    for _ in 0..2 {
        let cap_m = threshold.search_cap_m;
        let capped = |d: &[PointDistance]| -> Vec<PointDistance> {
            d.iter()
                .map(|d| match d.nearest {
                    Some((nn, _)) if nn <= cap_m => *d,
                    _ => PointDistance { nearest: None, plane: None },
                })
                .collect()
        };
        threshold = params.resolve(noise_sigma_m(&capped(sample_ref), &capped(sample_cur)), spacing_m);
        if threshold.gap_m <= cap_m {
            threshold.search_cap_m = cap_m;
            break;
        }
    }
    threshold
}

/// The defects at least as large as a square of `min_area_m2`, numbered
/// again from 0 in their order (largest first).
///
/// A defect must cover the least area and be at least the square's side
/// across (its box's second extent), unless it stands off the other
/// model by the least side or more (or by the search cap `cap_m`, where
/// deviations saturate: nothing there). Why: a stereo model blurs an edge
/// sideways by up to half its matching window, more in one flight than in
/// the other, so a thin post's face seen edge-on by some views can carry
/// a layer one or two centimetres proud over its whole height in one
/// model only: a long strip narrower than the least side and shallower
/// than it (the chair demo at the standard preset, 2026-12-25: two false
/// *missing* strips, 0.46 × 0.039 m and 0.18 × 0.046 m at 1.8 and 1.5 cm,
/// against a least side of 4.9 cm). A thin part that is gone or moved
/// stands off by more than its width and is kept.
fn significant(defects: Vec<Defect>, min_area_m2: f64, cap_m: f64) -> Vec<Defect> {
    let side_m = min_area_m2.sqrt();
    let stands_off_m = side_m.min(cap_m);
    defects
        .into_iter()
        .filter(|d| d.area_m2 >= min_area_m2)
        .filter(|d| d.bounding_box.width_m() >= side_m || d.max_deviation_m >= stands_off_m)
        .enumerate()
        .map(|(id, d)| Defect { id, ..d })
        .collect()
}

/// The default weak threshold of the hysteresis growth (see
/// [`CompareParams::weak_threshold_fraction`]).
pub const WEAK_THRESHOLD_FRACTION: f64 = 0.75;

/// Points of each cloud measured to estimate the noise.
const NOISE_SAMPLE_POINTS: usize = threshold::SAMPLE_POINTS;

/// Points a cloud needs: three fit a plane.
const MIN_POINTS: usize = 3;

fn check_cloud(cloud: &PointCloud, role: CloudRole) -> Result<(), CompareError> {
    if cloud.len() < MIN_POINTS {
        return Err(CompareError::TooFewPoints { cloud: role, found: cloud.len(), needed: MIN_POINTS });
    }
    cloud.validate(&role.to_string()).map_err(|source| CompareError::InvalidCloud { cloud: role, source })
}

fn union_diagonal_m(a: &PointCloud, b: &PointCloud) -> f64 {
    match (a.bounds(), b.bounds()) {
        (Some(x), Some(y)) => (x.max.sup(&y.max) - x.min.inf(&y.min)).norm(),
        _ => 0.0,
    }
}

/// σ̂ of the plane residuals d_n over the smoother half of both surfaces
/// (roughness at or below its median). Near edges and corners the local
/// plane straddles two faces and d_n measures that misfit, not the noise;
/// on a lattice of thin members such points can be half the cloud, so they
/// are left out. Points without a neighbour within the cap count as large
/// residuals (they are changed, and the median is robust to them).
fn noise_sigma_m(a: &[PointDistance], b: &[PointDistance]) -> f64 {
    let mut roughness: Vec<f64> = a.iter().chain(b).filter_map(|d| d.plane.map(|p| p.roughness_m)).collect();
    let Some(smooth_m) = median(&mut roughness) else {
        return 0.0;
    };
    threshold::robust_sigma_m(a.iter().chain(b).filter_map(|d| match (d.nearest, d.plane) {
        (Some(_), Some(p)) => (p.roughness_m <= smooth_m).then_some(Some(p.signed_distance_m)),
        (Some(_), None) => None,
        (None, _) => Some(None),
    }))
}

/// The labelling rule of the module doc, step 3, with both bars scaled by
/// `fraction` (1: the strong threshold; less: the hysteresis's weak one).
fn over_threshold(d: &PointDistance, t: &Threshold, roughness_multiplier: f64, fraction: f64) -> bool {
    match (d.nearest, d.plane) {
        (None, _) => true,
        (Some((nn, _)), _) if nn > fraction * t.gap_m => true,
        (Some(_), Some(p)) => {
            p.signed_distance_m.abs() > fraction * t.normal_m.max(roughness_multiplier * p.roughness_m)
        }
        (Some(_), None) => false,
    }
}

/// The distance that decided the label (see [`CloudComparison::deviation_m`]).
fn deviation_m(d: &PointDistance, t: &Threshold) -> f64 {
    match (d.nearest, d.plane) {
        (None, _) => t.search_cap_m,
        (Some((nn, _)), _) if nn > t.gap_m => nn,
        (Some(_), Some(p)) => p.signed_distance_m.abs(),
        (Some((nn, _)), None) => nn,
    }
}

/// Median π r_k² / k over the unchanged queries (the noise sample's): the
/// area one point of the *queried* cloud covers (k points per disc of
/// radius r_k).
fn area_per_point_m2(distances: &[PointDistance], over: &[bool], k: usize) -> f64 {
    let mut areas: Vec<f64> = distances
        .iter()
        .zip(over)
        .filter(|(_, over)| !**over)
        .filter_map(|(d, _)| d.plane.map(|p| std::f64::consts::PI * p.radius_m * p.radius_m / k as f64))
        .collect();
    median(&mut areas).unwrap_or(0.0)
}

/// DBSCAN of the over-threshold points; clusters as indices of the cloud.
fn clusters_of(positions: &[Point3<f64>], over: &[bool], params: &DbscanParams) -> Vec<Vec<usize>> {
    let picked: Vec<usize> = (0..positions.len()).filter(|&i| over[i]).collect();
    let subset: Vec<Point3<f64>> = picked.iter().map(|&i| positions[i]).collect();
    cluster::dbscan(&subset, params).into_iter().map(|c| c.into_iter().map(|j| picked[j]).collect()).collect()
}

#[cfg(test)]
mod tests;
