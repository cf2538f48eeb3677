//! Which frames to match, and the descriptor matches between two frames.
//!
//! Candidate pairs come from the prior poses, not from all pairs: each
//! frame is paired with its nearest frames by camera centre among those
//! looking the same way (optical axes within a cone), as OpenSfM's and
//! COLMAP's spatial matchers do with GNSS priors, and with the frames
//! captured just before and after it (OpenSfM's order neighbours): where
//! the GNSS noise is as large as the spacing of the frames (half a metre
//! against 0.3 m on the chair's top ring) the nearest by prior are nearly
//! any of the nearby frames, while consecutive exposures of a flight
//! always overlap. Matches are mutual
//! nearest neighbours by Hamming distance that pass Lowe's ratio test.
//! Once the poses are consistent, [`match_guided`] matches again with the
//! search limited to each keypoint's epipolar line (COLMAP's guided
//! matching): far fewer rivals, so many more matches pass the ratio test.

use nalgebra::{Isometry3, Matrix3, Vector2, Vector3};
use rayon::prelude::*;

use super::epipolar::sampson;
use super::features::{Descriptor, Features, hamming};

/// How frames are paired and descriptors matched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchParams {
    /// Each frame is paired with up to this many neighbours.
    pub neighbours: usize,
    /// And with this many frames before and after it in capture order.
    pub order_neighbours: usize,
    /// Optical axes of a pair at most this far apart, degrees.
    pub max_axis_angle_deg: f64,
    /// Lowe's ratio: best distance < ratio × second best.
    pub ratio: f64,
    /// Best Hamming distance at most this (of 256 bits).
    pub max_hamming: u32,
}

impl Default for MatchParams {
    fn default() -> Self {
        MatchParams { neighbours: 8, order_neighbours: 2, max_axis_angle_deg: 60.0, ratio: 0.8, max_hamming: 80 }
    }
}

/// Frame pairs `(i, j)` with `i < j`, each once, from the cameras' centres
/// and optical axes (unit vectors) in the world, in capture order.
pub fn candidate_pairs(centres: &[Vector3<f64>], axes: &[Vector3<f64>], params: &MatchParams) -> Vec<(usize, usize)> {
    let cos_max = params.max_axis_angle_deg.to_radians().cos();
    // Looking the same way, and not from the same place (two exposures
    // from one place see no parallax).
    let may_pair =
        |i: usize, j: usize| i != j && axes[i].dot(&axes[j]) >= cos_max && (centres[i] - centres[j]).norm() > 1e-3;
    let mut pairs = std::collections::BTreeSet::new();
    for i in 0..centres.len() {
        let mut others: Vec<(f64, usize)> =
            (0..centres.len()).filter(|&j| may_pair(i, j)).map(|j| ((centres[i] - centres[j]).norm(), j)).collect();
        others.sort_by(|a, b| a.0.total_cmp(&b.0));
        for &(_, j) in others.iter().take(params.neighbours) {
            pairs.insert((i.min(j), i.max(j)));
        }
        for j in (i + 1..centres.len()).take(params.order_neighbours).filter(|&j| may_pair(i, j)) {
            pairs.insert((i, j));
        }
    }
    pairs.into_iter().collect()
}

/// Mutual nearest-neighbour matches `(index in a, index in b)` passing the
/// ratio test and the distance limit.
pub fn match_descriptors(a: &Features, b: &Features, params: &MatchParams) -> Vec<(usize, usize)> {
    mutual(a, b, |_, _| true, params)
}

/// Pairs `(i, j)` where j is i's best match in `b` and i is j's best in
/// `a`, each searched among the keypoints `candidate(i, j)` allows.
fn mutual(
    a: &Features,
    b: &Features,
    candidate: impl Fn(usize, usize) -> bool + Sync,
    params: &MatchParams,
) -> Vec<(usize, usize)> {
    let forward: Vec<Option<usize>> = a
        .descriptors
        .par_iter()
        .enumerate()
        .map(|(i, d)| best_match(d, &b.descriptors, |j| candidate(i, j), params))
        .collect();
    let backward: Vec<Option<usize>> = b
        .descriptors
        .par_iter()
        .enumerate()
        .map(|(j, d)| best_match(d, &a.descriptors, |i| candidate(i, j), params))
        .collect();
    forward.iter().enumerate().filter_map(|(i, m)| m.filter(|&j| backward[j] == Some(i)).map(|j| (i, j))).collect()
}

/// The nearest of the `candidate` descriptors in `others`, when it is near
/// enough and clearly nearer than the second (a lone candidate passes the
/// ratio test: nothing rivals it).
fn best_match(
    d: &Descriptor,
    others: &[Descriptor],
    candidate: impl Fn(usize) -> bool,
    params: &MatchParams,
) -> Option<usize> {
    let (mut best, mut second, mut best_j) = (u32::MAX, u32::MAX, usize::MAX);
    for (j, other) in others.iter().enumerate() {
        if !candidate(j) {
            continue;
        }
        let h = hamming(d, other);
        if h < best {
            (second, best, best_j) = (best, h, j);
        } else if h < second {
            second = h;
        }
    }
    let distinct = second == u32::MAX || f64::from(best) < params.ratio * f64::from(second);
    (best <= params.max_hamming && distinct).then_some(best_j)
}

/// The essential matrix of frame `b` relative to frame `a` (x_bᵀ E x_a = 0
/// for normalised image points) from their camera-from-world poses.
pub fn essential(camera_a_from_world: &Isometry3<f64>, camera_b_from_world: &Isometry3<f64>) -> Matrix3<f64> {
    let b_from_a = camera_b_from_world * camera_a_from_world.inverse();
    super::motion::essential(&b_from_a.rotation, &b_from_a.translation.vector)
}

/// Mutual nearest neighbours among the keypoints within `max_px` (Sampson
/// distance under `e`, pixels at `focal_px`) of each other's epipolar
/// line, passing the ratio test among those candidates only.
#[allow(clippy::too_many_arguments)]
pub fn match_guided(
    a: &Features,
    b: &Features,
    rays_a: &[Vector2<f64>],
    rays_b: &[Vector2<f64>],
    e: &Matrix3<f64>,
    max_px: f64,
    focal_px: f64,
    params: &MatchParams,
) -> Vec<(usize, usize)> {
    let limit = max_px / focal_px;
    mutual(a, b, |i, j| sampson(e, &rays_a[i], &rays_b[j]) < limit, params)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;

    #[test]
    fn frames_pair_with_near_neighbours_that_look_the_same_way() {
        // Five cameras on a line looking +y, and one beside them looking -y.
        let mut centres: Vec<Vector3<f64>> = (0..5).map(|i| Vector3::new(f64::from(i), 0.0, 0.0)).collect();
        let mut axes = vec![Vector3::y(); 5];
        centres.push(Vector3::new(0.5, 0.0, 0.0));
        axes.push(-Vector3::y());
        let params = MatchParams { neighbours: 2, order_neighbours: 0, ..MatchParams::default() };
        let pairs = candidate_pairs(&centres, &axes, &params);
        assert!(pairs.iter().all(|&(i, j)| i != 5 && j != 5), "{pairs:?}");
        assert!(pairs.contains(&(0, 1)) && pairs.contains(&(0, 2)) && pairs.contains(&(3, 4)));
        assert!(!pairs.contains(&(0, 4)), "{pairs:?}");
    }

    #[test]
    fn frames_pair_with_the_next_ones_captured_however_far_their_priors_put_them() {
        // Six cameras on a line looking +y, but the priors of 2 and 3
        // thrown 10 m off to either side.
        let mut centres: Vec<Vector3<f64>> = (0..6).map(|i| Vector3::new(f64::from(i), 0.0, 0.0)).collect();
        centres[2].z += 10.0;
        centres[3].z -= 10.0;
        let axes = vec![Vector3::y(); 6];
        let params = MatchParams { neighbours: 1, order_neighbours: 2, ..MatchParams::default() };
        let pairs = candidate_pairs(&centres, &axes, &params);
        for pair in [(1, 2), (1, 3), (2, 3), (2, 4), (3, 4), (3, 5)] {
            assert!(pairs.contains(&pair), "{pair:?} missing from {pairs:?}");
        }
        assert!(!pairs.contains(&(0, 3)), "{pairs:?}");
    }

    #[test]
    fn only_mutual_distinct_nearest_descriptors_match() {
        let features =
            |ds: Vec<Descriptor>| Features { positions_px: vec![Point2::origin(); ds.len()], descriptors: ds };
        let a = features(vec![[0, 0, 0, 0], [u64::MAX, 0, 0, 0], [0, 0, u64::MAX, 0]]);
        // b0 is a0 with 3 bits flipped; b1 and b2 are equally near a1 (ambiguous).
        let b = features(vec![[0b111, 0, 0, 0], [u64::MAX, 1, 0, 0], [u64::MAX, 2, 0, 0]]);
        let matches = match_descriptors(&a, &b, &MatchParams::default());
        assert_eq!(matches, vec![(0, 0)]);
    }
}
