//! A static spatial index over a cloud's positions: a balanced k-d tree
//! (`kiddo`'s `ImmutableKdTree`, leaves of 32 points) with single queries
//! and rayon-parallel batch queries.
//!
//! The *bounded* nearest queries are the ones ICP and the comparison use:
//! [`SpatialIndex::nearest_within`] (fastest when most queries have a
//! neighbour within the bound, as in ICP) and
//! [`SpatialIndex::nearest_within_pruned`], which prunes every branch
//! farther than `max_distance_m`, so a query with no neighbour that close (a
//! changed region, a non-overlapping part) ends after a few nodes instead of
//! searching the whole tree for a far-away best.
//!
//! Batch results are in query order, so they do not depend on the number of
//! threads.

use std::num::NonZero;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nalgebra::Point3;
use rayon::prelude::*;

use super::CloudError;

/// Queries per rayon task: enough to amortise scheduling, small enough to
/// balance two cores.
const BATCH_GRAIN: usize = 1024;

/// One neighbour found by a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    /// Index into the positions the index was built from.
    pub index: usize,
    /// Squared Euclidean distance from the query, m².
    pub distance_sq_m2: f64,
}

impl Neighbour {
    /// Distance from the query, metres.
    pub fn distance_m(&self) -> f64 {
        self.distance_sq_m2.sqrt()
    }
}

/// kiddo's static tree: f64 coordinates, u32 items, 3 dimensions, buckets of 32.
type Tree = ImmutableKdTree<f64, u32, 3, 32>;

/// A k-d tree over a fixed set of positions.
pub struct SpatialIndex {
    tree: Option<Tree>,
    len: usize,
}

impl std::fmt::Debug for SpatialIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SpatialIndex").field("len", &self.len).finish()
    }
}

impl SpatialIndex {
    /// Builds the index. Positions must be finite (a NaN would corrupt the
    /// tree's ordering); at most `u32::MAX` points.
    pub fn new(positions: &[Point3<f64>]) -> Result<Self, CloudError> {
        if u32::try_from(positions.len()).is_err() {
            return Err(CloudError::InvalidParameter {
                parameter: "positions",
                message: format!("{} points exceed the index's limit of {}", positions.len(), u32::MAX),
            });
        }
        if let Some(index) = positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            let axis = (0..3).find(|&a| !positions[index][a].is_finite()).unwrap_or(0);
            return Err(CloudError::NonFinite {
                source_name: "spatial index input".into(),
                index,
                field: ["x", "y", "z"][axis],
                value: positions[index][axis],
            });
        }
        let points: Vec<[f64; 3]> = positions.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = (!points.is_empty()).then(|| ImmutableKdTree::new_from_slice(&points));
        Ok(Self { tree, len: positions.len() })
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is indexed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn tree_for(&self, query: &Point3<f64>) -> Option<&Tree> {
        self.tree.as_ref().filter(|_| query.iter().all(|c| c.is_finite()))
    }

    /// The nearest indexed point (`None` when empty or the query is not finite).
    pub fn nearest(&self, query: &Point3<f64>) -> Option<Neighbour> {
        let found = self.tree_for(query)?.nearest_one::<SquaredEuclidean>(&[query.x, query.y, query.z]);
        Some(Neighbour { index: found.item as usize, distance_sq_m2: found.distance })
    }

    /// The nearest indexed point no farther than `max_distance_m`, or `None`.
    ///
    /// Measured on two cores (1M-point tree, ICP-like queries), kiddo 5's
    /// pruned `nearest_n_within` with one result is about twice as slow as
    /// its `nearest_one` (it keeps a sorted result vector per query), and in
    /// ICP almost every query has a neighbour within the bound, so the plain
    /// nearest query followed by the bound check is the faster choice.
    pub fn nearest_within(&self, query: &Point3<f64>, max_distance_m: f64) -> Option<Neighbour> {
        if max_distance_m.is_nan() || max_distance_m < 0.0 {
            return None;
        }
        self.nearest(query).filter(|n| n.distance_sq_m2 <= max_distance_m * max_distance_m)
    }

    /// Like [`SpatialIndex::nearest_within`], but prunes every branch beyond
    /// the bound: faster when most queries have no neighbour that close
    /// (comparing clouds that differ a lot).
    pub fn nearest_within_pruned(&self, query: &Point3<f64>, max_distance_m: f64) -> Option<Neighbour> {
        let tree = self.tree_for(query)?;
        if max_distance_m.is_nan() || max_distance_m < 0.0 {
            return None;
        }
        let found = tree.nearest_n_within::<SquaredEuclidean>(
            &[query.x, query.y, query.z],
            max_distance_m * max_distance_m,
            NonZero::<usize>::MIN,
            true,
        );
        found.first().map(|n| Neighbour { index: n.item as usize, distance_sq_m2: n.distance })
    }

    /// The `k` nearest indexed points, nearest first (fewer when the index is smaller).
    pub fn k_nearest(&self, query: &Point3<f64>, k: usize) -> Vec<Neighbour> {
        let (Some(tree), Some(k)) = (self.tree_for(query), NonZero::new(k)) else {
            return Vec::new();
        };
        // Unsorted (kiddo keeps a binary heap) and sorted here: measured on
        // 1M surface points, k = 12, 30 % faster than kiddo's sorted
        // collection, which inserts every candidate of a leaf in order.
        let mut found: Vec<Neighbour> = tree
            .nearest_n_within::<SquaredEuclidean>(&[query.x, query.y, query.z], f64::INFINITY, k, false)
            .into_iter()
            .map(|n| Neighbour { index: n.item as usize, distance_sq_m2: n.distance })
            .collect();
        found.sort_unstable_by(|a, b| a.distance_sq_m2.total_cmp(&b.distance_sq_m2).then(a.index.cmp(&b.index)));
        found
    }

    /// Every indexed point within `radius_m`, nearest first.
    pub fn within_radius(&self, query: &Point3<f64>, radius_m: f64) -> Vec<Neighbour> {
        self.within_by(query, radius_m, |tree, at, r2| tree.within::<SquaredEuclidean>(at, r2))
    }

    /// The points within `radius_m` of `query`, in no particular order
    /// (cheaper than [`SpatialIndex::within_radius`], which sorts).
    pub fn within_radius_unsorted(&self, query: &Point3<f64>, radius_m: f64) -> Vec<Neighbour> {
        self.within_by(query, radius_m, |tree, at, r2| tree.within_unsorted::<SquaredEuclidean>(at, r2))
    }

    /// A radius query by `search` (sorted or not); nothing for a non-finite
    /// query or a negative or NaN radius.
    fn within_by(
        &self,
        query: &Point3<f64>,
        radius_m: f64,
        search: impl Fn(&Tree, &[f64; 3], f64) -> Vec<kiddo::NearestNeighbour<f64, u32>>,
    ) -> Vec<Neighbour> {
        let Some(tree) = self.tree_for(query) else {
            return Vec::new();
        };
        if radius_m.is_nan() || radius_m < 0.0 {
            return Vec::new();
        }
        search(tree, &[query.x, query.y, query.z], radius_m * radius_m)
            .into_iter()
            .map(|n| Neighbour { index: n.item as usize, distance_sq_m2: n.distance })
            .collect()
    }

    /// [`SpatialIndex::nearest`] for every query, in parallel, in query order.
    pub fn nearest_batch(&self, queries: &[Point3<f64>]) -> Vec<Option<Neighbour>> {
        queries.par_iter().with_min_len(BATCH_GRAIN).map(|q| self.nearest(q)).collect()
    }

    /// [`SpatialIndex::nearest_within`] for every query, in parallel, in query order.
    pub fn nearest_within_batch(&self, queries: &[Point3<f64>], max_distance_m: f64) -> Vec<Option<Neighbour>> {
        queries.par_iter().with_min_len(BATCH_GRAIN).map(|q| self.nearest_within(q, max_distance_m)).collect()
    }

    /// [`SpatialIndex::k_nearest`] for every query, in parallel, in query order.
    pub fn k_nearest_batch(&self, queries: &[Point3<f64>], k: usize) -> Vec<Vec<Neighbour>> {
        queries.par_iter().with_min_len(BATCH_GRAIN / 8).map(|q| self.k_nearest(q, k)).collect()
    }

    /// [`SpatialIndex::within_radius`] for every query, in parallel, in query order.
    pub fn within_radius_batch(&self, queries: &[Point3<f64>], radius_m: f64) -> Vec<Vec<Neighbour>> {
        queries.par_iter().with_min_len(BATCH_GRAIN / 8).map(|q| self.within_radius(q, radius_m)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::Rng;

    fn brute_force(points: &[Point3<f64>], q: &Point3<f64>) -> (usize, f64) {
        points.iter().enumerate().map(|(i, p)| (i, (p - q).norm_squared())).min_by(|a, b| a.1.total_cmp(&b.1)).unwrap()
    }

    fn random_points(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = Rng(seed);
        (0..n).map(|_| Point3::new(rng.uniform() * 10.0, rng.uniform() * 10.0, rng.uniform() * 2.0)).collect()
    }

    #[test]
    fn nearest_and_bounded_nearest_agree_with_brute_force() {
        let points = random_points(5000, 1);
        let index = SpatialIndex::new(&points).unwrap();
        let queries = random_points(500, 2);
        let nearest = index.nearest_batch(&queries);
        let bounded = index.nearest_within_batch(&queries, 0.2);
        let pruned: Vec<Option<Neighbour>> = queries.iter().map(|q| index.nearest_within_pruned(q, 0.2)).collect();
        for (b, p) in bounded.iter().zip(&pruned) {
            assert_eq!(b.map(|n| n.distance_sq_m2), p.map(|n| n.distance_sq_m2));
        }
        for ((q, n), b) in queries.iter().zip(&nearest).zip(&bounded) {
            let (i, d2) = brute_force(&points, q);
            let n = n.unwrap();
            assert!((n.distance_sq_m2 - d2).abs() < 1e-12 && (n.index == i || n.distance_sq_m2 == d2));
            match b {
                Some(b) => assert!((b.distance_sq_m2 - d2).abs() < 1e-12 && d2 <= 0.04 + 1e-12),
                None => assert!(d2 > 0.04),
            }
        }
        assert!(bounded.iter().any(Option::is_none) && bounded.iter().any(Option::is_some));
    }

    #[test]
    fn k_nearest_and_radius_queries_are_sorted_and_complete() {
        let points = random_points(3000, 3);
        let index = SpatialIndex::new(&points).unwrap();
        let q = Point3::new(5.0, 5.0, 1.0);
        let knn = index.k_nearest(&q, 10);
        assert_eq!(knn.len(), 10);
        assert!(knn.windows(2).all(|w| w[0].distance_sq_m2 <= w[1].distance_sq_m2));
        let mut all: Vec<f64> = points.iter().map(|p| (p - q).norm_squared()).collect();
        all.sort_by(f64::total_cmp);
        assert!((knn[9].distance_sq_m2 - all[9]).abs() < 1e-12);
        let within = index.within_radius(&q, 0.5);
        assert_eq!(within.len(), all.iter().filter(|&&d| d <= 0.25).count());
        assert_eq!(index.k_nearest_batch(&[q], 10)[0], knn);
        assert_eq!(index.within_radius_batch(&[q], 0.5)[0], within);
    }

    #[test]
    fn a_lattice_with_many_equal_coordinates_indexes_correctly() {
        let points: Vec<Point3<f64>> =
            (0..20_000).map(|i| Point3::new((i % 7) as f64, 0.0, (i / 7) as f64 * 0.001)).collect();
        let index = SpatialIndex::new(&points).unwrap();
        let hit = index.nearest(&Point3::new(3.1, 0.0, 1.0)).unwrap();
        assert!((points[hit.index] - Point3::new(3.0, 0.0, 1.0)).norm() < 1e-3);
    }

    #[test]
    fn empty_index_nan_queries_and_nan_points_are_handled() {
        let empty = SpatialIndex::new(&[]).unwrap();
        assert!(empty.is_empty() && empty.nearest(&Point3::origin()).is_none());
        assert!(empty.k_nearest(&Point3::origin(), 3).is_empty());
        let index = SpatialIndex::new(&[Point3::origin()]).unwrap();
        assert!(index.nearest(&Point3::new(f64::NAN, 0.0, 0.0)).is_none());
        assert_eq!(index.nearest_within(&Point3::new(0.5, 0.0, 0.0), 1.0).unwrap().index, 0);
        assert!(index.nearest_within(&Point3::new(2.0, 0.0, 0.0), 1.0).is_none());
        assert!(SpatialIndex::new(&[Point3::new(0.0, f64::NAN, 0.0)]).is_err());
    }
}
