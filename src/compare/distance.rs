//! Point-to-cloud distances, one query point at a time, in parallel.
//!
//! For a query point q and the *other* cloud B:
//!
//! * **Nearest-neighbour distance** d_nn = min_j ‖q − b_j‖, searched only
//!   within a cap (a few thresholds): a point with no neighbour that close is
//!   changed whatever the exact value, and the bounded search prunes every
//!   branch beyond the cap, so far-away points cost a few tree nodes.
//! * **Normal-projected signed distance** (M3C2-style, Lague et al. 2013,
//!   reduced to one side): the k nearest points b₁…b_k of B give their
//!   (around q's projection onto a first plane through the neighbours of
//!   the nearest point, so the neighbourhood is centred on the surface, see
//!   [`measure`]) give their centroid b̄ and covariance C = Σ (b_i − b̄)(b_i − b̄)ᵀ; the eigenvector n of
//!   C's smallest eigenvalue λ₀ is the local surface normal and
//!
//!   d_n = n · (q − b̄),   roughness r = √(λ₀ / k)
//!
//!   (r is the RMS distance of the neighbours to their own plane). d_n sees a
//!   dent as a displacement along the normal even where the nearest point is
//!   only a spacing away sideways, and r tells noise from change.
//!
//! Owns the measurement only; thresholds and labels are in `threshold` and
//! the module root.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::cloud::grid::NeighbourGrid;
use crate::cloud::{Aabb, Neighbour, SpatialIndex};

/// Queries per rayon task.
const GRAIN: usize = 512;

/// The local plane of the other cloud around a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalPlane {
    /// d_n = n · (q − b̄), metres. The sign follows the other cloud's normals
    /// when it has them; otherwise n is oriented by a fixed convention (its
    /// largest component positive), so only |d_n| is meaningful.
    pub signed_distance_m: f64,
    /// RMS distance of the k neighbours to their plane, metres.
    pub roughness_m: f64,
    /// Distance from the projected query to its k-th neighbour, metres (the
    /// local sampling density of the other cloud: about k points per π r² of
    /// surface).
    pub radius_m: f64,
}

/// What one query point sees of the other cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointDistance {
    /// Distance to the nearest point of the other cloud and that point's
    /// index; `None` when none is within the search cap.
    pub nearest: Option<(f64, u32)>,
    /// The other cloud's local plane; `None` when no neighbour is within
    /// the cap (then the plane is not worth fitting), when the nearest
    /// point alone calls the query matched ([`SecondFit::matched_by_nearest`])
    /// or when the neighbours are degenerate.
    pub plane: Option<LocalPlane>,
}

impl PointDistance {
    /// The nearest-neighbour distance, metres, saturated at `cap_m` when
    /// nothing is within the cap.
    pub fn nearest_m(&self, cap_m: f64) -> f64 {
        self.nearest.map_or(cap_m, |(d, _)| d)
    }

    /// The lateral offset √(d_nn² − d_n²): how far the nearest point lies
    /// beside the query along the other surface rather than under it.
    pub fn lateral_m(&self) -> Option<f64> {
        let (d, _) = self.nearest?;
        let plane = self.plane?;
        Some((d * d - plane.signed_distance_m * plane.signed_distance_m).max(0.0).sqrt())
    }
}

/// The other cloud as the measurements search it.
#[derive(Debug, Clone, Copy)]
pub struct Other<'a> {
    /// Its positions.
    pub positions: &'a [Point3<f64>],
    /// Its normals, when it has them (they orient the local planes).
    pub normals: Option<&'a [Vector3<f64>]>,
    /// Its k-d tree.
    pub index: &'a SpatialIndex,
    /// Its neighbour grid, which answers most k-nearest queries faster than
    /// the tree (and exactly the same); `None`: the tree answers all.
    pub grid: Option<&'a NeighbourGrid>,
}

impl Other<'_> {
    fn k_nearest(&self, query: &Point3<f64>, k: usize) -> Vec<Neighbour> {
        self.grid.and_then(|g| g.k_nearest(query, k)).unwrap_or_else(|| self.index.k_nearest(query, k))
    }
}

/// A grid pays while its blocks hold at most this many points per
/// neighbour asked for, on average.
const GRID_MAX_BLOCK_PER_K: f64 = 12.0;

/// A [`NeighbourGrid`] for the k-nearest queries of the plane fits on a
/// cloud, or `None` where the tree alone is faster (and for a cloud of k
/// points or fewer).
///
/// The cell is the 90th percentile of the distance to the k-th neighbour
/// over a sample of the points, so that about nine queries in ten end in
/// the grid. A grid query scans every point of its 3 × 3 × 3 block, so the
/// grid pays only where the density is even enough that the blocks stay
/// small: measured (k = 12, two cores), a mean block of 50 points (the
/// Brighton survey cloud) made the comparison 1.8× faster than with the
/// tree alone, 128 (the synthetic 1M lattice) 12 % faster, and 180–240
/// (the demo's multi-view-stereo clouds, dense where surfaces are seen
/// often) 10–15 % slower; hence the limit of [`GRID_MAX_BLOCK_PER_K`] · k.
pub fn neighbour_grid(positions: &[Point3<f64>], index: &SpatialIndex, k: usize) -> Option<NeighbourGrid> {
    if positions.len() <= k {
        return None;
    }
    let sample: Vec<usize> = crate::compare::threshold::sample_indices(positions.len(), 2048).collect();
    let mut radii: Vec<f64> =
        sample.iter().filter_map(|&i| index.k_nearest(&positions[i], k).last().map(|n| n.distance_m())).collect();
    let at = (radii.len() * 9 / 10).min(radii.len().checked_sub(1)?);
    let (_, cell, _) = radii.select_nth_unstable_by(at, f64::total_cmp);
    let grid = NeighbourGrid::new(positions, (*cell > 0.0).then_some(*cell)?).ok()?;
    let mean_block = sample.iter().map(|&i| grid.block_len(&positions[i])).sum::<usize>() as f64 / sample.len() as f64;
    (mean_block <= GRID_MAX_BLOCK_PER_K * k as f64).then_some(grid)
}

/// Which queries get the plane fits of [`measure`]: both, one, or none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SecondFit {
    /// Every query gets both fits: the measurement of the module doc.
    Always,
    /// A cascade that fits planes only where they can change a label:
    ///
    /// 1. A query whose nearest point is within [`CLEARLY_MATCHED`] of T_n
    ///    is matched on that distance alone and gets no plane
    ///    ([`SecondFit::matched_by_nearest`]). The other surface passes
    ///    through a point of it that close, so |d_n| could reach T_n only
    ///    where that point is itself displaced by T_n / 2 toward the query
    ///    and the query sits a full T_n off the surface beside it: noise
    ///    that the clustering drops. Measured against the cascade without
    ///    this step, on the 100k and 1M lattice anchors, the Brighton
    ///    survey and the demo's three stereo pairs: every point's label and
    ///    defect came out the same, and at 1M the first plane was fitted
    ///    around 46k distinct nearest points instead of 585k (the
    ///    comparison stage went from 2.4 to 1.7 s).
    /// 2. Otherwise the first plane (the k neighbours of the nearest point)
    ///    is fitted; a query whose nearest point is within T_n and whose
    ///    first-plane distance is at most [`CLEARLY_MATCHED`] of its
    ///    threshold max(T_n, m · r₀) keeps it ([`SecondFit::skips`]). The
    ///    first plane sits up to ~1σ toward the query (see [`measure`]), so
    ///    it reads |d_n| low by up to ~1σ; at the default T_n = 4σ the
    ///    margin of 2σ keeps such queries under the threshold that the
    ///    centred plane would give. The nearest-point condition catches the
    ///    other failure: beside a dent's rim the first plane can tilt
    ///    through the query while the nearest point lies well off to the
    ///    side (without it, recall on the 1M lattice anchor fell from 0.950
    ///    to 0.945).
    /// 3. The rest get the centred plane.
    UnlessClearlyMatched {
        /// T_n, metres.
        normal_m: f64,
        /// m of the roughness bar m · r.
        roughness_multiplier: f64,
    },
}

/// The fraction of its threshold below which a nearest-point or a
/// first-plane distance is clearly matched (see
/// [`SecondFit::UnlessClearlyMatched`]).
pub const CLEARLY_MATCHED: f64 = 0.5;

impl SecondFit {
    /// True when a query whose nearest point is `nearest_m` away is matched
    /// on that distance alone and gets no plane (step 1 of
    /// [`SecondFit::UnlessClearlyMatched`]).
    pub fn matched_by_nearest(&self, nearest_m: f64) -> bool {
        match *self {
            SecondFit::Always => false,
            SecondFit::UnlessClearlyMatched { normal_m, .. } => nearest_m <= CLEARLY_MATCHED * normal_m,
        }
    }

    /// The nearest point whose first plane a query needs: `nearest`, unless
    /// the query is matched by it alone.
    fn foot(&self, nearest: Option<Neighbour>) -> Option<Neighbour> {
        nearest.filter(|n| !self.matched_by_nearest(n.distance_m()))
    }

    /// True when `measured` (a measurement under this cascade) stopped
    /// before the centred plane that [`SecondFit::Always`] would fit: no
    /// plane because the nearest point matched it, or the first plane kept.
    pub fn cut_short(&self, measured: &PointDistance) -> bool {
        match (measured.nearest, measured.plane) {
            (Some((nn, _)), None) => self.matched_by_nearest(nn),
            (Some((nn, _)), Some(first)) => self.skips(nn, &first),
            (None, _) => false,
        }
    }

    /// True when a query at `nearest_m` from its nearest point keeps its
    /// first plane `first` (and so was measured without the centred plane).
    pub fn skips(&self, nearest_m: f64, first: &LocalPlane) -> bool {
        match *self {
            SecondFit::Always => false,
            SecondFit::UnlessClearlyMatched { normal_m, roughness_multiplier } => {
                nearest_m <= normal_m
                    && first.signed_distance_m.abs()
                        <= CLEARLY_MATCHED * normal_m.max(roughness_multiplier * first.roughness_m)
            }
        }
    }
}

/// Measures every query against the other cloud, in parallel, in query
/// order. `k` ≥ 3 neighbours fit each plane; nothing farther than `cap_m`
/// is searched for the nearest. The same as [`measure`] query by query,
/// but each point of the other cloud that is some query's nearest has its
/// first plane fitted once: two independent samplings of a surface make
/// about 60 % of the points someone's nearest, so this fits 40 % fewer
/// first planes than one fit per query.
pub fn measure_all(
    queries: &[Point3<f64>],
    other: &Other,
    k: usize,
    cap_m: f64,
    second_fit: SecondFit,
) -> Vec<PointDistance> {
    // Queries run in Morton (Z-curve) order so that consecutive queries
    // walk the same branches of the tree and stay in cache: on shuffled
    // input this is several times faster at 1M points. Results go back to
    // query order.
    let order = morton_order(queries);
    let nearest: Vec<Option<Neighbour>> = order
        .par_iter()
        .with_min_len(GRAIN)
        .map(|&i| other.index.nearest_within(&queries[i as usize], cap_m))
        .collect();

    // The distinct nearest points, fitted in Morton order of their own.
    let mut feet: Vec<u32> = nearest.iter().filter_map(|n| second_fit.foot(*n)).map(|n| n.index as u32).collect();
    feet.par_sort_unstable();
    feet.dedup();
    let foot_positions: Vec<Point3<f64>> = feet.iter().map(|&j| other.positions[j as usize]).collect();
    let feet: Vec<u32> = morton_order(&foot_positions).into_iter().map(|s| feet[s as usize]).collect();
    let mut slot = vec![u32::MAX; other.positions.len()];
    for (s, &j) in feet.iter().enumerate() {
        slot[j as usize] = s as u32;
    }
    let firsts: Vec<Option<NeighbourPlane>> =
        feet.par_iter().with_min_len(GRAIN).map(|&j| NeighbourPlane::around(other, j as usize, k)).collect();

    let measured: Vec<PointDistance> = order
        .par_iter()
        .zip(nearest.par_iter())
        .with_min_len(GRAIN)
        .map(|(&i, nearest)| {
            let first = second_fit.foot(*nearest).and_then(|n| firsts[slot[n.index] as usize]);
            finish(&queries[i as usize], other, k, *nearest, first, second_fit)
        })
        .collect();
    let mut out = vec![PointDistance { nearest: None, plane: None }; queries.len()];
    for (&i, d) in order.iter().zip(measured) {
        out[i as usize] = d;
    }
    out
}

/// Indices of `points` sorted along a Z-order curve over their bounding box
/// (21 bits an axis), ties by index: a deterministic, cache-friendly order.
pub fn morton_order(points: &[Point3<f64>]) -> Vec<u32> {
    let Some(Aabb { min: lo, max: hi }) = Aabb::of_points(points) else {
        return Vec::new();
    };
    let extent = (hi - lo).max().max(f64::MIN_POSITIVE);
    let scale = ((1u64 << 21) - 1) as f64 / extent;
    let spread = |v: f64| -> u64 {
        // Interleave 21 bits with two zero bits between each.
        let mut x = (v.clamp(0.0, ((1u64 << 21) - 1) as f64)) as u64;
        x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
        x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
        x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
        x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
        (x | (x << 2)) & 0x1249_2492_4924_9249
    };
    let mut keyed: Vec<(u64, u32)> = points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let c = (p - lo) * scale;
            (spread(c.x) | (spread(c.y) << 1) | (spread(c.z) << 2), i as u32)
        })
        .collect();
    // Stable, so equal keys stay in index order.
    radsort::sort_by_key(&mut keyed, |&(key, _)| key);
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Measures one query (see [`measure_all`]).
pub fn measure(q: &Point3<f64>, other: &Other, k: usize, cap_m: f64, second_fit: SecondFit) -> PointDistance {
    let nearest = other.index.nearest_within(q, cap_m);
    let first = second_fit.foot(nearest).and_then(|n| NeighbourPlane::around(other, n.index, k));
    finish(q, other, k, nearest, first, second_fit)
}

/// A plane fitted to k neighbours of the other cloud. A query's first plane
/// is the one through the neighbours of its nearest point, and so depends on
/// that point only.
#[derive(Debug, Clone, Copy)]
struct NeighbourPlane {
    centroid: Point3<f64>,
    /// The raw normal (what the projection uses).
    normal: Vector3<f64>,
    /// The normal oriented by the other cloud's normals or the convention.
    oriented: Vector3<f64>,
    roughness_m: f64,
    radius_m: f64,
}

impl NeighbourPlane {
    /// The plane through the k nearest neighbours of the other cloud's point `foot`.
    fn around(other: &Other, foot: usize, k: usize) -> Option<Self> {
        Self::through(other, &other.k_nearest(&other.positions[foot], k))
    }

    /// The plane through `neighbours` (of the other cloud), `None` for a
    /// degenerate set; `radius_m` is the distance to the last of them.
    fn through(other: &Other, neighbours: &[Neighbour]) -> Option<Self> {
        let radius_m = neighbours.last().map_or(0.0, |n| n.distance_m());
        let (centroid, normal, roughness_m) = fit_plane(neighbours.iter().map(|n| &other.positions[n.index]))?;
        let oriented = orient(normal, other.normals.map(|ns| neighbours.iter().map(|n| &ns[n.index])));
        Some(Self { centroid, normal, oriented, roughness_m, radius_m })
    }

    fn seen_from(&self, q: &Point3<f64>) -> LocalPlane {
        LocalPlane {
            signed_distance_m: self.oriented.dot(&(q - self.centroid)),
            roughness_m: self.roughness_m,
            radius_m: self.radius_m,
        }
    }
}

/// The measurement of `q` from its nearest point and that point's first plane.
fn finish(
    q: &Point3<f64>,
    other: &Other,
    k: usize,
    nearest: Option<Neighbour>,
    first: Option<NeighbourPlane>,
    second_fit: SecondFit,
) -> PointDistance {
    let Some(nearest) = nearest else {
        return PointDistance { nearest: None, plane: None };
    };
    // Two fits. From a query offset by h the k nearest points of a surface
    // form a disc of radius √(r_k² − h²) only, too small to carry a normal
    // through the noise once h ≈ r_k; and around the nearest point b* (the
    // one most displaced toward q by its noise) the neighbours share that
    // displacement, pulling the plane ~1σ toward q. So: fit a first plane to
    // the k neighbours of b*, project q onto it (p₀ = q − n₀ n₀·(q − b̄₀), a
    // point on the mean surface, whose neighbour ball is symmetric about
    // it), and fit the plane that is used to the k neighbours of p₀. Both
    // centres are on the surface, so both queries stay cheap.
    let plane = first.and_then(|first| {
        let seen = first.seen_from(q);
        if second_fit.skips(nearest.distance_m(), &seen) {
            return Some(seen);
        }
        let projected = q - first.normal * first.normal.dot(&(q - first.centroid));
        NeighbourPlane::through(other, &other.k_nearest(&projected, k)).map(|centred| centred.seen_from(q))
    });
    PointDistance { nearest: Some((nearest.distance_m(), nearest.index as u32)), plane }
}

/// The least-squares plane through `points`: (centroid, unit normal, RMS
/// distance of the points to the plane), or `None` for fewer than three
/// points or a degenerate (collinear) set.
pub fn fit_plane<'a>(
    points: impl Iterator<Item = &'a Point3<f64>> + Clone,
) -> Option<(Point3<f64>, Vector3<f64>, f64)> {
    let fit = crate::cloud::normals::fit_plane(points)?;
    let [lambda, middle, largest] = fit.eigenvalues;
    // Two vanishing eigenvalues: the points are on a line, no plane.
    if middle <= f64::EPSILON * largest.max(f64::MIN_POSITIVE) {
        return None;
    }
    Some((fit.centroid, fit.normal, (lambda.max(0.0) / fit.count as f64).sqrt()))
}

/// Orients `normal` along the mean of the given normals when there are any,
/// otherwise so that its largest-magnitude component is positive.
fn orient<'a>(normal: Vector3<f64>, hint: Option<impl Iterator<Item = &'a Vector3<f64>>>) -> Vector3<f64> {
    let reference = match hint {
        Some(normals) => normals.sum::<Vector3<f64>>(),
        None => Vector3::zeros(),
    };
    let along = if reference.norm_squared() > 0.0 { normal.dot(&reference) } else { normal[normal.iamax()] };
    if along < 0.0 { -normal } else { normal }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree_only<'a>(
        positions: &'a [Point3<f64>],
        normals: Option<&'a [Vector3<f64>]>,
        index: &'a SpatialIndex,
    ) -> Other<'a> {
        Other { positions, normals, index, grid: None }
    }

    #[test]
    fn the_grid_changes_no_measurement() {
        let mut rng = crate::rng::SplitMix64::new(9);
        let surface: Vec<Point3<f64>> = (0..20_000)
            .map(|_| {
                let (x, y) = (rng.uniform(), rng.uniform());
                Point3::new(x, y, 0.05 * (6.0 * x).sin() + 0.002 * rng.gaussian())
            })
            .collect();
        let index = SpatialIndex::new(&surface).unwrap();
        let grid = neighbour_grid(&surface, &index, 12).expect("an even surface gets a grid");
        let queries: Vec<Point3<f64>> =
            (0..3_000).map(|_| Point3::new(rng.uniform(), rng.uniform(), 0.05 * rng.gaussian())).collect();
        let tree = measure_all(&queries, &tree_only(&surface, None, &index), 12, 0.2, SecondFit::Always);
        let fast = measure_all(
            &queries,
            &Other { grid: Some(&grid), ..tree_only(&surface, None, &index) },
            12,
            0.2,
            SecondFit::Always,
        );
        for (a, b) in tree.iter().zip(&fast) {
            let (pa, pb) = (a.plane.unwrap(), b.plane.unwrap());
            assert_eq!(a.nearest, b.nearest);
            assert!((pa.signed_distance_m - pb.signed_distance_m).abs() < 1e-12, "{pa:?} {pb:?}");
            assert!((pa.roughness_m - pb.roughness_m).abs() < 1e-12 && pa.radius_m == pb.radius_m);
        }
    }

    #[test]
    fn measuring_all_at_once_gives_each_querys_own_measurement() {
        // Shared first planes must not change a single value: noisy surface,
        // normals to orient by, queries on and off it and beyond the cap.
        let mut rng = crate::rng::SplitMix64::new(4);
        let surface: Vec<Point3<f64>> = (0..5_000)
            .map(|_| {
                let (x, y) = (rng.uniform(), rng.uniform());
                Point3::new(x, y, 0.1 * (4.0 * y).cos() + 0.003 * rng.gaussian())
            })
            .collect();
        let normals = vec![Vector3::z(); surface.len()];
        let index = SpatialIndex::new(&surface).unwrap();
        let other = tree_only(&surface, Some(&normals), &index);
        let queries: Vec<Point3<f64>> = (0..2_000)
            .map(|i| {
                Point3::new(rng.uniform(), rng.uniform(), 0.1 + if i % 7 == 0 { 0.5 } else { 0.02 * rng.gaussian() })
            })
            .collect();
        let second_fit = SecondFit::UnlessClearlyMatched { normal_m: 0.012, roughness_multiplier: 4.0 };
        let all = measure_all(&queries, &other, 12, 0.3, second_fit);
        assert!(all.iter().any(|d| d.nearest.is_none()) && all.iter().any(|d| d.plane.is_some()));
        for (q, d) in queries.iter().zip(&all) {
            assert_eq!(*d, measure(q, &other, 12, 0.3, second_fit), "{q:?}");
        }
    }

    fn grid(n: usize, pitch_m: f64, z: f64) -> Vec<Point3<f64>> {
        (0..n * n).map(|i| Point3::new((i % n) as f64 * pitch_m, (i / n) as f64 * pitch_m, z)).collect()
    }

    #[test]
    fn a_point_above_a_plane_is_at_its_height_along_the_normal_with_zero_roughness() {
        let plane = grid(50, 0.01, 0.0);
        let index = SpatialIndex::new(&plane).unwrap();
        let q = Point3::new(0.253, 0.247, 0.03);
        let d = measure(&q, &tree_only(&plane, None, &index), 12, 0.5, SecondFit::Always);
        let p = d.plane.unwrap();
        assert!((p.signed_distance_m - 0.03).abs() < 1e-9, "{p:?}");
        assert!(p.roughness_m < 1e-9);
        assert!(d.lateral_m().unwrap() < 0.01);
        let (nearest_m, _) = d.nearest.unwrap();
        assert!((nearest_m - (0.03f64.powi(2) + 0.003f64.powi(2) * 2.0).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn a_query_whose_nearest_point_is_within_half_the_normal_threshold_gets_no_plane() {
        let plane = grid(50, 0.01, 0.0);
        let index = SpatialIndex::new(&plane).unwrap();
        let other = tree_only(&plane, None, &index);
        let cascade = SecondFit::UnlessClearlyMatched { normal_m: 0.04, roughness_multiplier: 4.0 };
        let close = measure(&Point3::new(0.25, 0.25, 0.019), &other, 12, 0.5, cascade);
        assert!(close.nearest.is_some() && close.plane.is_none(), "{close:?}");
        // Just past half the threshold, the plane is fitted (and, this
        // close to the surface, the first one is kept); with every fit
        // asked for, the close query gets its plane too.
        let farther = measure(&Point3::new(0.25, 0.25, 0.021), &other, 12, 0.5, cascade);
        assert!((farther.plane.unwrap().signed_distance_m.abs() - 0.021).abs() < 1e-9, "{farther:?}");
        let exact = measure(&Point3::new(0.25, 0.25, 0.019), &other, 12, 0.5, SecondFit::Always);
        assert!((exact.plane.unwrap().signed_distance_m.abs() - 0.019).abs() < 1e-9, "{exact:?}");
    }

    #[test]
    fn nothing_within_the_cap_gives_no_neighbour_and_no_plane() {
        let plane = grid(20, 0.01, 0.0);
        let index = SpatialIndex::new(&plane).unwrap();
        let d = measure(&Point3::new(0.1, 0.1, 1.0), &tree_only(&plane, None, &index), 12, 0.2, SecondFit::Always);
        assert_eq!(d, PointDistance { nearest: None, plane: None });
        assert_eq!(d.nearest_m(0.2), 0.2);
    }

    #[test]
    fn the_sign_follows_the_other_clouds_normals() {
        let plane = grid(20, 0.01, 0.0);
        let index = SpatialIndex::new(&plane).unwrap();
        let down = vec![-Vector3::z(); plane.len()];
        let q = Point3::new(0.1, 0.1, 0.02);
        let d = measure(&q, &tree_only(&plane, Some(&down), &index), 8, 0.5, SecondFit::Always);
        assert!((d.plane.unwrap().signed_distance_m + 0.02).abs() < 1e-9);
    }

    #[test]
    fn collinear_neighbours_fit_no_plane() {
        let line: Vec<Point3<f64>> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(fit_plane(line.iter()).is_none());
    }
}
