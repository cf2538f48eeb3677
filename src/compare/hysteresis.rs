//! Hysteresis growth of the over-threshold points: Canny's two thresholds
//! (1986), applied to a point cloud. A point that passes only a lower,
//! *weak* threshold counts as over threshold when a chain of weak points,
//! each within the growth radius of the next, links it to a point over the
//! strong threshold.
//!
//! Why: the strong threshold is set so that noise alone almost never passes
//! it (T_n = 4σ̂ by default), but a change fades out at its rim — a dent's
//! taper, the stub of a cut arm, a swung part near its pivot, a box where it
//! meets its post — and there the displacement falls through the strong
//! threshold while it is still several σ. Such points are not noise when
//! they adjoin a change: on the synthetic lattice anchor at 100k points,
//! nearly all of the missed changed points were rim points of this kind.
//!
//! Growth stays local. Gaussian noise passes a weak threshold of 3σ
//! (three quarters of the default strong one) at 0.27 % of the points, and
//! a point of a surface sampled with median spacing s has about
//! 16 ln 2 ≈ 11 points of its cloud within 4 s (the default radius, the
//! clustering's ε), so a chain of noise leaving a change dies out at once:
//! 0.03 new points per point grown. A stray point over the strong threshold
//! grows by as little and stays too small to be a defect.
//!
//! Deterministic: the grown set is the closure of the strong points under
//! the rule, whatever the order of the search; it comes out ascending.

use nalgebra::Point3;
use rayon::prelude::*;

use crate::cloud::SpatialIndex;

/// Frontier points per rayon task.
const GRAIN: usize = 256;

/// The points that the weak test adds to `strong` by growth within
/// `radius_m` (searched in `index`, the tree of `positions`), ascending,
/// each with what `weak` returned for it. `weak(i)` is asked at most once
/// per point, and only of points within the radius of a point already over
/// threshold; `Some` means point `i` passes the weak threshold.
pub fn grow<T: Send>(
    positions: &[Point3<f64>],
    index: &SpatialIndex,
    strong: &[bool],
    radius_m: f64,
    weak: impl Fn(usize) -> Option<T> + Sync,
) -> Vec<(usize, T)> {
    // Asked of the weak test (or strong): never asked again.
    let mut seen: Vec<bool> = strong.to_vec();
    let mut frontier: Vec<usize> = (0..strong.len()).filter(|&i| strong[i]).collect();
    let mut grown = Vec::new();
    while !frontier.is_empty() {
        let mut candidates: Vec<usize> = frontier
            .par_iter()
            .with_min_len(GRAIN)
            .flat_map_iter(|&i| {
                index.within_radius_unsorted(&positions[i], radius_m).into_iter().map(|n| n.index).filter(|&j| !seen[j])
            })
            .collect();
        candidates.par_sort_unstable();
        candidates.dedup();
        candidates.iter().for_each(|&j| seen[j] = true);
        let passed: Vec<(usize, T)> =
            candidates.into_par_iter().with_min_len(GRAIN).filter_map(|j| weak(j).map(|t| (j, t))).collect();
        frontier = passed.iter().map(|(j, _)| *j).collect();
        grown.extend(passed);
    }
    grown.sort_unstable_by_key(|(j, _)| *j);
    grown
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, pitch_m: f64) -> Vec<Point3<f64>> {
        (0..n).map(|i| Point3::new(i as f64 * pitch_m, 0.0, 0.0)).collect()
    }

    #[test]
    fn growth_follows_a_chain_of_weak_points_from_a_strong_one_and_stops_at_a_gap() {
        // Points 0..20 on a line, 1 cm apart. Strong: 5. Weak: 3..=12 and
        // 15..=18 (not linked: 13 and 14 are neither).
        let positions = line(20, 0.01);
        let index = SpatialIndex::new(&positions).unwrap();
        let strong: Vec<bool> = (0..20).map(|i| i == 5).collect();
        let grown = grow(&positions, &index, &strong, 0.015, |i| {
            ((3..=12).contains(&i) || (15..=18).contains(&i)).then_some(i * 10)
        });
        let expected: Vec<(usize, usize)> = [3, 4, 6, 7, 8, 9, 10, 11, 12].iter().map(|&i| (i, i * 10)).collect();
        assert_eq!(grown, expected);
    }

    #[test]
    fn a_radius_that_bridges_the_gap_reaches_the_far_weak_points() {
        let positions = line(20, 0.01);
        let index = SpatialIndex::new(&positions).unwrap();
        let strong: Vec<bool> = (0..20).map(|i| i == 5).collect();
        let weak = |i: usize| ((3..=12).contains(&i) || (15..=18).contains(&i)).then_some(());
        let grown: Vec<usize> = grow(&positions, &index, &strong, 0.035, weak).into_iter().map(|(i, _)| i).collect();
        assert_eq!(grown, [3, 4, 6, 7, 8, 9, 10, 11, 12, 15, 16, 17, 18]);
    }

    #[test]
    fn the_weak_test_is_asked_once_per_point_and_never_of_strong_ones() {
        let positions = line(50, 0.01);
        let index = SpatialIndex::new(&positions).unwrap();
        let strong: Vec<bool> = (0..50).map(|i| i % 10 == 0).collect();
        let asked: Vec<std::sync::atomic::AtomicUsize> = (0..50).map(|_| Default::default()).collect();
        let grown = grow(&positions, &index, &strong, 0.025, |i| {
            asked[i].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            (i % 10 < 4).then_some(())
        });
        assert!(asked.iter().all(|a| a.load(std::sync::atomic::Ordering::Relaxed) <= 1));
        assert!((0..50).filter(|i| i % 10 == 0).all(|i| asked[i].load(std::sync::atomic::Ordering::Relaxed) == 0));
        let grown: Vec<usize> = grown.into_iter().map(|(i, _)| i).collect();
        let expected: Vec<usize> = (0..50).filter(|i| i % 10 != 0 && i % 10 < 4).collect();
        assert_eq!(grown, expected);
    }

    #[test]
    fn nothing_strong_grows_nothing() {
        let positions = line(10, 0.01);
        let index = SpatialIndex::new(&positions).unwrap();
        let grown = grow(&positions, &index, &[false; 10], 1.0, |_| Some(()));
        assert!(grown.is_empty());
    }
}
