//! A uniform hash grid over a cloud for exact k-nearest queries on the
//! scale of a point's neighbourhood: the fast path in front of the k-d tree
//! ([`SpatialIndex`]) where a comparison fits thousands of local planes.
//!
//! Points are stored cell by cell (cubic cells of side `cell_m`, hashed by
//! their integer coordinates), positions copied into cell order so that one
//! query reads a few short contiguous runs. A query scans the 3 × 3 × 3
//! block of cells around it and keeps the k nearest. Every point outside
//! the block is at least the query's distance to the block's faces away —
//! at least one cell, since the query lies in the middle cell — so the
//! result is exact whenever the k-th neighbour found is no farther than
//! that; otherwise the grid answers `None` and the caller asks the tree.
//! With the cell as large as the k-neighbourhoods of most points, most
//! queries end in the grid: on the compare benchmark's 1M-point lattice
//! (k = 12, cell 3.2 cm at 1 cm spacing) 96 % of the queries did. Whether
//! the grid pays depends on how even the density is (a query scans its
//! whole block): `compare::distance::neighbour_grid` decides per cloud.

use nalgebra::Point3;
use rayon::prelude::*;
use rustc_hash::FxHashMap;

use super::{Aabb, CloudError, Neighbour};

/// Integer cell coordinates.
type Key = [i32; 3];

/// The grid; borrows nothing (positions are copied in cell order).
#[derive(Debug, Clone)]
pub struct NeighbourGrid {
    cell_m: f64,
    origin: Point3<f64>,
    /// Cell → range into `points` / `indices`.
    cells: FxHashMap<Key, (u32, u32)>,
    /// Positions in cell order.
    points: Vec<Point3<f64>>,
    /// Each stored point's index in the input.
    indices: Vec<u32>,
}

impl NeighbourGrid {
    /// Builds the grid over `positions` (finite, at most `u32::MAX`) with
    /// cells of side `cell_m` (positive; at most 2³⁰ cells across the cloud).
    pub fn new(positions: &[Point3<f64>], cell_m: f64) -> Result<Self, CloudError> {
        let invalid = |message: String| CloudError::InvalidParameter { parameter: "neighbour grid", message };
        if !(cell_m > 0.0 && cell_m.is_finite()) {
            return Err(invalid(format!("cell size {cell_m} m is not a positive number")));
        }
        if u32::try_from(positions.len()).is_err() {
            return Err(invalid(format!("{} points exceed the grid's limit of {}", positions.len(), u32::MAX)));
        }
        let Some(Aabb { min: lo, max: hi }) = Aabb::of_points(positions) else {
            return Ok(Self {
                cell_m,
                origin: Point3::origin(),
                cells: FxHashMap::default(),
                points: Vec::new(),
                indices: Vec::new(),
            });
        };
        if !(lo.iter().chain(hi.iter()).all(|c| c.is_finite())) {
            return Err(invalid("a position is not finite".into()));
        }
        let cells_across = ((hi - lo).max() / cell_m).ceil();
        if cells_across > f64::from(1u32 << 30) {
            return Err(invalid(format!(
                "cells of {cell_m} m are too small for a cloud {:.1} m across",
                (hi - lo).max()
            )));
        }
        let grid = Self { cell_m, origin: lo, cells: FxHashMap::default(), points: Vec::new(), indices: Vec::new() };
        let mut keyed: Vec<(Key, u32)> =
            positions.par_iter().enumerate().map(|(i, p)| (grid.key_of(p), i as u32)).collect();
        keyed.par_sort_unstable();
        let mut cells = FxHashMap::default();
        let mut start = 0usize;
        for i in 1..=keyed.len() {
            if i == keyed.len() || keyed[i].0 != keyed[start].0 {
                cells.insert(keyed[start].0, (start as u32, i as u32));
                start = i;
            }
        }
        let points = keyed.par_iter().map(|&(_, i)| positions[i as usize]).collect();
        let indices = keyed.into_iter().map(|(_, i)| i).collect();
        Ok(Self { cells, points, indices, ..grid })
    }

    /// Points stored in the 3 × 3 × 3 block of cells around `query`: what
    /// a [`NeighbourGrid::k_nearest`] query there scans.
    pub fn block_len(&self, query: &Point3<f64>) -> usize {
        let key = self.key_of(query);
        let mut total = 0;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let cell = [key[0].saturating_add(dx), key[1].saturating_add(dy), key[2].saturating_add(dz)];
                    if let Some(&(start, end)) = self.cells.get(&cell) {
                        total += (end - start) as usize;
                    }
                }
            }
        }
        total
    }

    /// The cell side, metres.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    fn key_of(&self, p: &Point3<f64>) -> Key {
        let c = (p - self.origin) / self.cell_m;
        // Saturating casts: a query far outside the cloud gets a key no
        // cell has (and a negative margin below, answered `None`).
        [c.x.floor() as i32, c.y.floor() as i32, c.z.floor() as i32]
    }

    /// The `k` nearest stored points to `query`, nearest first (ties by
    /// index), when the 3 × 3 × 3 block around the query proves them the
    /// nearest of the whole cloud; `None` otherwise (the caller asks the
    /// k-d tree) and for a non-finite query or `k` = 0.
    pub fn k_nearest(&self, query: &Point3<f64>, k: usize) -> Option<Vec<Neighbour>> {
        if k == 0 || !query.iter().all(|c| c.is_finite()) {
            return None;
        }
        let key = self.key_of(query);
        // Distance from the query to the nearest face of its block: points
        // farther than this are never needed (the answer is `None` when the
        // k-th nearest is farther), so they are not kept.
        let margin_m = (0..3)
            .map(|a| {
                let low = self.origin[a] + f64::from(key[a].saturating_sub(1)) * self.cell_m;
                let high = self.origin[a] + f64::from(key[a].saturating_add(2)) * self.cell_m;
                (query[a] - low).min(high - query[a])
            })
            .fold(f64::INFINITY, f64::min);
        // A query whose key saturated lies outside its own block.
        if margin_m < 0.0 {
            return None;
        }
        let margin_sq = margin_m * margin_m;
        let mut found: Vec<Neighbour> = Vec::with_capacity(4 * k);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let cell = [key[0].saturating_add(dx), key[1].saturating_add(dy), key[2].saturating_add(dz)];
                    let Some(&(start, end)) = self.cells.get(&cell) else { continue };
                    let (start, end) = (start as usize, end as usize);
                    for (p, &i) in self.points[start..end].iter().zip(&self.indices[start..end]) {
                        let distance_sq_m2 = (p - query).norm_squared();
                        if distance_sq_m2 <= margin_sq {
                            found.push(Neighbour { index: i as usize, distance_sq_m2 });
                        }
                    }
                }
            }
        }
        if found.len() < k {
            return None;
        }
        let by_distance =
            |a: &Neighbour, b: &Neighbour| a.distance_sq_m2.total_cmp(&b.distance_sq_m2).then(a.index.cmp(&b.index));
        if found.len() > k {
            found.select_nth_unstable_by(k - 1, by_distance);
            found.truncate(k);
        }
        found.sort_unstable_by(by_distance);
        Some(found)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::SpatialIndex;

    fn scattered(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = crate::rng::SplitMix64::new(seed);
        (0..n).map(|_| Point3::new(rng.uniform() * 2.0, rng.uniform() * 2.0, rng.uniform() * 0.1)).collect()
    }

    #[test]
    fn every_answer_the_grid_gives_is_the_trees_answer() {
        let points = scattered(20_000, 3);
        let tree = SpatialIndex::new(&points).unwrap();
        let grid = NeighbourGrid::new(&points, 0.05).unwrap();
        let queries = scattered(2_000, 4);
        let mut answered = 0;
        for q in queries.iter().chain(points.iter().step_by(10)) {
            if let Some(found) = grid.k_nearest(q, 12) {
                answered += 1;
                let expected = tree.k_nearest(q, 12);
                let distances = |v: &[Neighbour]| v.iter().map(|n| n.distance_sq_m2).collect::<Vec<_>>();
                assert_eq!(distances(&found), distances(&expected), "at {q:?}");
            }
        }
        // Cells about as wide as the neighbourhoods: most queries end in the grid.
        assert!(answered > 3_000, "{answered} of 4000 answered");
    }

    #[test]
    fn a_query_whose_neighbours_reach_past_its_block_is_left_to_the_tree() {
        // Two points a cell apart and one far away: the third nearest of a
        // query at the first is outside the block.
        let points = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.1, 0.0, 0.0), Point3::new(5.0, 0.0, 0.0)];
        let grid = NeighbourGrid::new(&points, 0.1).unwrap();
        assert!(grid.k_nearest(&points[0], 3).is_none());
        let two = grid.k_nearest(&Point3::new(0.04, 0.0, 0.0), 1).unwrap();
        assert_eq!(two[0].index, 0);
        assert!(grid.k_nearest(&Point3::new(f64::NAN, 0.0, 0.0), 1).is_none());
        assert!(grid.k_nearest(&Point3::new(1e300, 0.0, 0.0), 1).is_none());
    }

    #[test]
    fn a_cell_size_that_is_not_a_positive_number_or_too_fine_is_refused() {
        let points = scattered(10, 1);
        for cell in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-12] {
            let err = NeighbourGrid::new(&points, cell).unwrap_err().to_string();
            assert!(err.contains("neighbour grid"), "{err}");
        }
        assert!(NeighbourGrid::new(&[], 0.1).unwrap().k_nearest(&Point3::origin(), 1).is_none());
    }
}
