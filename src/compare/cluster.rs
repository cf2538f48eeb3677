//! Grid-based DBSCAN with union-find (Ester et al. 1996; the grid variant
//! of Gunawan 2013 / Wang et al. 2020).
//!
//! Points are hashed into cubic cells of side ε, so every neighour within ε
//! of a point lies in its own or one of the 26 adjacent cells. A point with
//! at least `min_neighbours` points within ε (itself included) is a *core*
//! point; core points within ε of each other are joined by union-find; a
//! non-core point within ε of a core point is a *border* point and joins the
//! cluster of its lowest-index core neighbour (so it never bridges two
//! clusters); the rest is noise. Clusters smaller than `min_points` are
//! dropped.
//!
//! Deterministic for any thread count: cells are a sorted table, the
//! parallel passes only read, the unions run sequentially in index order
//! with the smaller root kept, and clusters come out ordered by their
//! smallest member, members ascending.
//!
//! Cost: one pass over the points and their 27 cells each; no O(n²).

use nalgebra::Point3;
use rayon::prelude::*;

/// Cell key: integer cell coordinates.
type Key = [i64; 3];

/// The DBSCAN parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DbscanParams {
    /// ε, metres.
    pub eps_m: f64,
    /// Points within ε (the point included) that make a core point.
    pub min_neighbours: usize,
    /// Smallest cluster kept.
    pub min_points: usize,
}

/// The clusters of `positions`: lists of indices into `positions`, ordered
/// by smallest member, members ascending. `eps_m` must be positive and
/// finite and the positions finite (the caller checks both).
pub fn dbscan(positions: &[Point3<f64>], params: &DbscanParams) -> Vec<Vec<usize>> {
    let n = positions.len();
    if n == 0 || !(params.eps_m > 0.0 && params.eps_m.is_finite()) {
        return Vec::new();
    }
    let eps = params.eps_m;
    let eps_sq = eps * eps;
    let key_of = |p: &Point3<f64>| -> Key {
        [(p.x / eps).floor() as i64, (p.y / eps).floor() as i64, (p.z / eps).floor() as i64]
    };
    let mut keyed: Vec<(Key, u32)> = positions.par_iter().enumerate().map(|(i, p)| (key_of(p), i as u32)).collect();
    keyed.par_sort_unstable();
    // Cell table: (key, start, end) into `keyed`, sorted by key.
    let mut cells: Vec<(Key, usize, usize)> = Vec::new();
    for (i, (key, _)) in keyed.iter().enumerate() {
        match cells.last_mut() {
            Some(last) if last.0 == *key => last.2 = i + 1,
            _ => cells.push((*key, i, i + 1)),
        }
    }
    let for_each_neighbour = |i: usize, f: &mut dyn FnMut(usize)| {
        let p = &positions[i];
        let [x, y, z] = key_of(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let key = [x + dx, y + dy, z + dz];
                    if let Ok(c) = cells.binary_search_by(|cell| cell.0.cmp(&key)) {
                        let (_, start, end) = cells[c];
                        for &(_, j) in &keyed[start..end] {
                            let j = j as usize;
                            if (positions[j] - p).norm_squared() <= eps_sq {
                                f(j);
                            }
                        }
                    }
                }
            }
        }
    };
    let core: Vec<bool> = (0..n)
        .into_par_iter()
        .with_min_len(256)
        .map(|i| {
            let mut count = 0usize;
            for_each_neighbour(i, &mut |_| count += 1);
            count >= params.min_neighbours
        })
        .collect();
    // For a core point: its core neighbours of higher index (each core pair
    // once). For a border point: its lowest-index core neighbour.
    let links: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .with_min_len(256)
        .map(|i| {
            let mut out = Vec::new();
            if core[i] {
                for_each_neighbour(i, &mut |j| {
                    if j > i && core[j] {
                        out.push(j as u32);
                    }
                });
            } else {
                let mut lowest: Option<usize> = None;
                for_each_neighbour(i, &mut |j| {
                    if core[j] && lowest.is_none_or(|l| j < l) {
                        lowest = Some(j);
                    }
                });
                out.extend(lowest.map(|j| j as u32));
            }
            out
        })
        .collect();
    let mut forest = UnionFind::new(n);
    for (i, linked) in links.iter().enumerate() {
        if core[i] {
            for &j in linked {
                forest.union(i, j as usize);
            }
        }
    }
    // Border points attach after every core union, so they cannot bridge.
    let mut root_of: Vec<Option<usize>> = (0..n).map(|i| core[i].then(|| forest.find(i))).collect();
    for i in 0..n {
        if !core[i] {
            root_of[i] = links[i].first().map(|&j| forest.find(j as usize));
        }
    }
    // Group by root; roots are visited in order of their smallest member.
    let mut slot_of_root = vec![usize::MAX; n];
    let mut clusters: Vec<Vec<usize>> = Vec::new();
    for (i, root) in root_of.iter().enumerate() {
        if let Some(r) = *root {
            if slot_of_root[r] == usize::MAX {
                slot_of_root[r] = clusters.len();
                clusters.push(Vec::new());
            }
            clusters[slot_of_root[r]].push(i);
        }
    }
    clusters.retain(|c| c.len() >= params.min_points.max(1));
    clusters
}

/// Disjoint sets with path halving; the smaller index becomes the root.
struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self { parent: (0..n).collect() }
    }

    fn find(&mut self, mut i: usize) -> usize {
        while self.parent[i] != i {
            self.parent[i] = self.parent[self.parent[i]];
            i = self.parent[i];
        }
        i
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (low, high) = if ra < rb { (ra, rb) } else { (rb, ra) };
            self.parent[high] = low;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(center: Point3<f64>, n: usize, pitch_m: f64) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| center + nalgebra::Vector3::new((i % 10) as f64, (i / 10 % 10) as f64, (i / 100) as f64) * pitch_m)
            .collect()
    }

    #[test]
    fn two_separated_blobs_are_two_clusters_and_a_stray_point_is_noise() {
        let mut points = blob(Point3::new(0.0, 0.0, 0.0), 200, 0.01);
        points.extend(blob(Point3::new(1.0, 0.0, 0.0), 150, 0.01));
        points.push(Point3::new(0.5, 0.5, 0.5));
        let clusters = dbscan(&points, &DbscanParams { eps_m: 0.025, min_neighbours: 4, min_points: 10 });
        assert_eq!(clusters.len(), 2);
        assert_eq!(clusters[0], (0..200).collect::<Vec<_>>());
        assert_eq!(clusters[1], (200..350).collect::<Vec<_>>());
    }

    #[test]
    fn a_chain_of_core_points_is_one_cluster_and_small_clusters_are_dropped() {
        let mut points: Vec<Point3<f64>> = (0..100).map(|i| Point3::new(i as f64 * 0.01, 0.0, 0.0)).collect();
        points.extend((0..5).map(|i| Point3::new(5.0 + i as f64 * 0.01, 0.0, 0.0)));
        let clusters = dbscan(&points, &DbscanParams { eps_m: 0.015, min_neighbours: 3, min_points: 6 });
        assert_eq!(clusters.len(), 1);
        assert_eq!(clusters[0].len(), 100);
    }

    #[test]
    fn negative_coordinates_hash_into_their_own_cells() {
        let points = vec![Point3::new(-0.001, 0.0, 0.0), Point3::new(0.001, 0.0, 0.0), Point3::new(-0.003, 0.0, 0.0)];
        let clusters = dbscan(&points, &DbscanParams { eps_m: 0.01, min_neighbours: 1, min_points: 1 });
        assert_eq!(clusters, vec![vec![0, 1, 2]]);
    }
}
