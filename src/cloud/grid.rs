//! A uniform hash grid over a cloud for exact k-nearest queries on the
//! scale of a point's neighbourhood: the fast path in front of the k-d tree
//! ([`SpatialIndex`](super::SpatialIndex)) where a comparison fits thousands of local planes.
//!
//! Points are stored cell by cell (cubic cells of side `cell_m`), sorted by
//! their integer coordinates (x, then y, then z) and copied into that
//! order, so that the three cells z − 1, z, z + 1 of one (x, y) column are
//! one contiguous run. Columns are hashed by (x, y); a query looks up the
//! nine columns around it, finds its z-run in each by binary search, and
//! scans the 3 × 3 × 3 block of cells that the nine runs make, keeping the
//! k nearest. (One hash lookup per cell, 27 a query, was a third of the
//! query's time, mostly cache misses.) Every point outside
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
    /// (x, y) column → its range of cells in `cell_z` / `cell_start`.
    columns: FxHashMap<[i32; 2], (u32, u32)>,
    /// Each stored cell's z, column by column, ascending within a column.
    cell_z: Vec<i32>,
    /// Where each cell's points start in `points`, and one past the last.
    cell_start: Vec<u32>,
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
                columns: FxHashMap::default(),
                cell_z: Vec::new(),
                cell_start: vec![0],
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
        let mut grid = Self {
            cell_m,
            origin: lo,
            columns: FxHashMap::default(),
            cell_z: Vec::new(),
            cell_start: Vec::new(),
            points: Vec::new(),
            indices: Vec::new(),
        };
        let mut keyed: Vec<(Key, u32)> =
            positions.par_iter().enumerate().map(|(i, p)| (grid.key_of(p), i as u32)).collect();
        // By (x, y, z), then index: a stable radix sort of the keys packed
        // into 63 bits where they fit (every cloud here), else a sort of
        // the pairs. The stored points' keys are ≥ 0 (the origin is the
        // cloud's lower corner).
        if cells_across < f64::from(1u32 << 21) {
            radsort::sort_by_key(&mut keyed, |&(k, _)| ((k[0] as u64) << 42) | ((k[1] as u64) << 21) | k[2] as u64);
        } else {
            keyed.par_sort_unstable();
        }
        for (i, (key, _)) in keyed.iter().enumerate() {
            if i == 0 || keyed[i - 1].0 != *key {
                let cell = grid.cell_z.len() as u32;
                grid.columns.entry([key[0], key[1]]).and_modify(|range| range.1 = cell + 1).or_insert((cell, cell + 1));
                grid.cell_z.push(key[2]);
                grid.cell_start.push(i as u32);
            }
        }
        grid.cell_start.push(keyed.len() as u32);
        grid.points = keyed.par_iter().map(|&(_, i)| positions[i as usize]).collect();
        grid.indices = keyed.into_iter().map(|(_, i)| i).collect();
        Ok(grid)
    }

    /// The range in `points` of the cells z − 1 ..= z + 1 of column (x, y)
    /// of `key` offset by (dx, dy): contiguous, as cells are sorted by z
    /// within a column. Empty when the column has none of them.
    fn run(&self, key: &Key, dx: i32, dy: i32) -> std::ops::Range<usize> {
        let column = [key[0].saturating_add(dx), key[1].saturating_add(dy)];
        let Some(&(first, end)) = self.columns.get(&column) else { return 0..0 };
        let zs = &self.cell_z[first as usize..end as usize];
        let (lowest, highest) = (key[2].saturating_sub(1), key[2].saturating_add(1));
        // The z are distinct and ascending, so z sits at index z − zs[0] or
        // before: exactly there in a column without gaps below it (the
        // common case, a surface crossing a column once), and the search
        // for the first cell at or above `lowest` needs no farther.
        let guess = (i64::from(lowest) - i64::from(zs[0])).clamp(0, zs.len() as i64 - 1) as usize;
        let low = if zs[guess] == lowest { guess } else { zs[..=guess].partition_point(|&z| z < lowest) };
        let high = low + zs[low..].iter().take(3).take_while(|&&z| z <= highest).count();
        self.cell_start[first as usize + low] as usize..self.cell_start[first as usize + high] as usize
    }

    /// Points stored in the 3 × 3 × 3 block of cells around `query`: what
    /// a [`NeighbourGrid::k_nearest`] query there scans.
    pub fn block_len(&self, query: &Point3<f64>) -> usize {
        let key = self.key_of(query);
        let mut total = 0;
        for dx in -1..=1 {
            for dy in -1..=1 {
                total += self.run(&key, dx, dy).len();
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

    /// The block around `query`: the squared distance from the query to the
    /// nearest face of its 3 × 3 × 3 block of cells (every stored point
    /// outside the block is at least that far) and the block's nine runs;
    /// `None` for a non-finite query or one outside its own block (its key
    /// saturated, far outside the cloud).
    fn block(&self, query: &Point3<f64>) -> Option<(f64, [std::ops::Range<usize>; 9])> {
        if !query.iter().all(|c| c.is_finite()) {
            return None;
        }
        let key = self.key_of(query);
        let margin_m = (0..3)
            .map(|a| {
                let low = self.origin[a] + f64::from(key[a].saturating_sub(1)) * self.cell_m;
                let high = self.origin[a] + f64::from(key[a].saturating_add(2)) * self.cell_m;
                (query[a] - low).min(high - query[a])
            })
            .fold(f64::INFINITY, f64::min);
        if margin_m < 0.0 {
            return None;
        }
        Some((margin_m * margin_m, std::array::from_fn(|c| self.run(&key, c as i32 / 3 - 1, c as i32 % 3 - 1))))
    }

    /// The `k` nearest stored points to `query`, nearest first (ties by
    /// index), when the 3 × 3 × 3 block around the query proves them the
    /// nearest of the whole cloud; `None` otherwise (the caller asks the
    /// k-d tree) and for a non-finite query or `k` = 0.
    pub fn k_nearest(&self, query: &Point3<f64>, k: usize) -> Option<Vec<Neighbour>> {
        if k == 0 {
            return None;
        }
        // Points farther than the margin are never needed (the answer is
        // `None` when the k-th nearest is farther), so they are not kept.
        let (margin_sq, runs) = self.block(query)?;
        // Every point of the block is written and only those within the
        // margin are kept (the count advances by the comparison): about
        // half the block is within it, so a branch here was mispredicted
        // every other point.
        let mut found = vec![Neighbour { index: 0, distance_sq_m2: 0.0 }; runs.iter().map(|r| r.len()).sum()];
        let mut kept = 0;
        for run in runs {
            for (p, &i) in self.points[run.clone()].iter().zip(&self.indices[run]) {
                let distance_sq_m2 = (p - query).norm_squared();
                found[kept] = Neighbour { index: i as usize, distance_sq_m2 };
                kept += usize::from(distance_sq_m2 <= margin_sq);
            }
        }
        found.truncate(kept);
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
    fn columns_crossed_by_several_surfaces_answer_like_the_tree() {
        // Horizontal sheets at heights that leave gaps of one and of many
        // cells in every column, and one column-filling vertical wall: a
        // query's z-run must start and end at the right cells wherever the
        // column's cells are sparse below it.
        let mut rng = crate::rng::SplitMix64::new(8);
        let mut points: Vec<Point3<f64>> = [0.0, 0.12, 0.18, 0.7, 1.5]
            .iter()
            .flat_map(|&z| (0..3_000).map(move |_| z).collect::<Vec<_>>())
            .map(|z| Point3::new(rng.uniform(), rng.uniform(), z + 0.005 * rng.gaussian()))
            .collect();
        points
            .extend((0..3_000).map(|_| Point3::new(0.5 + 0.002 * rng.gaussian(), rng.uniform(), 1.6 * rng.uniform())));
        let tree = SpatialIndex::new(&points).unwrap();
        let grid = NeighbourGrid::new(&points, 0.06).unwrap();
        let mut answered = 0;
        for q in points.iter().step_by(7) {
            if let Some(found) = grid.k_nearest(q, 8) {
                answered += 1;
                let expected = tree.k_nearest(q, 8);
                let distances = |v: &[Neighbour]| v.iter().map(|n| n.distance_sq_m2).collect::<Vec<_>>();
                assert_eq!(distances(&found), distances(&expected), "at {q:?}");
            }
        }
        assert!(answered > points.len() / 7 / 2, "{answered} answered");
        // Every block holds exactly the points of its 27 cells.
        for q in points.iter().step_by(97).chain(&[Point3::new(0.3, 0.3, 0.15), Point3::new(0.3, 0.3, 1.0)]) {
            let key = grid.key_of(q);
            let inside = points
                .iter()
                .filter(|p| grid.key_of(p).iter().zip(&key).all(|(a, b)| (i64::from(*a) - i64::from(*b)).abs() <= 1))
                .count();
            assert_eq!(grid.block_len(q), inside, "at {q:?}");
        }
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
