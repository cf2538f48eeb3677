//! From clusters of changed points to defects: kinds, pairing, geometry.
//!
//! The changed points of each cloud are clustered separately (reference:
//! material that is not in the current state; current: material that was
//! not in the reference). Each cluster is then named:
//!
//! * **deformed** when the surface moved rather than material came or went:
//!   a cluster in each cloud, both lying mostly over the other surface (the
//!   nearest point of the other cloud within the gap threshold sideways:
//!   lateral offset √(d_nn² − d_n²) ≤ T_nn), linked by nearest neighbours
//!   (at least a tenth of the smaller one's points have their nearest
//!   neighbour in the other). A dent shows so; a box set against a post
//!   lies over the post's surface too but changes the current cloud only.
//! * **displaced** when a remaining reference cluster (missing) and current
//!   cluster (added) are alike — areas within a factor 2.5, largest and
//!   middle box extents within a factor 2 — and close — centroids within
//!   twice the larger extent: a part that moved, reported once.
//! * otherwise **missing** (reference only) or **added** (current only).
//!
//! Geometry: centroid; an oriented bounding box on the principal axes of
//! the points (PCA); area = points × area per point of their cloud (the
//! median π r_k² / k of the other cloud's k-NN balls over unchanged points).

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use super::distance::PointDistance;

/// Share of a cluster's points that must lie over the other surface for it
/// to be a deformation.
const DEFORMED_SHARE: f64 = 0.5;
/// Share of the smaller cluster's points linked by nearest neighbours for a
/// reference and a current deformation cluster to be one defect.
const LINK_SHARE: f64 = 0.1;
/// Largest ratio of areas for a missing and an added cluster to be one part.
const DISPLACED_AREA_RATIO: f64 = 2.5;
/// Largest ratio of the largest (and of the middle) box extents.
const DISPLACED_EXTENT_RATIO: f64 = 2.0;
/// Centroids of a displaced part's two clusters are at most this many of
/// its larger extents apart.
const DISPLACED_REACH: f64 = 2.0;

/// What happened to the material of a defect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DefectKind {
    /// In the reference, gone now.
    Missing,
    /// New in the current state.
    Added,
    /// A part that moved: gone from one place (reference) and present at a
    /// nearby place (current), with the same shape.
    Displaced,
    /// Surface still there, offset along its normal (a dent or bulge).
    Deformed,
}

impl DefectKind {
    /// The lower-case name used in reports.
    pub fn name(self) -> &'static str {
        match self {
            DefectKind::Missing => "missing",
            DefectKind::Added => "added",
            DefectKind::Displaced => "displaced",
            DefectKind::Deformed => "deformed",
        }
    }
}

/// A box on the principal axes of a point set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedBox {
    /// Centre of the box, metres.
    pub center: Point3<f64>,
    /// Unit axes as columns, largest spread first, right-handed.
    pub axes: Matrix3<f64>,
    /// Half edge lengths along each axis, metres.
    pub half_extents_m: Vector3<f64>,
}

impl OrientedBox {
    /// The PCA box of `points` (at least one).
    pub fn fit(points: &[Point3<f64>]) -> Option<Self> {
        let origin = *points.first()?;
        let mean = points.iter().map(|p| p - origin).sum::<Vector3<f64>>() / points.len() as f64;
        let covariance: Matrix3<f64> = points
            .iter()
            .map(|p| {
                let d = (p - origin) - mean;
                d * d.transpose()
            })
            .sum();
        let eigen = SymmetricEigen::new(covariance);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
        let signed = |v: Vector3<f64>| if v[v.iamax()] < 0.0 { -v } else { v };
        let first = signed(eigen.eigenvectors.column(order[0]).into_owned());
        let second = signed(eigen.eigenvectors.column(order[1]).into_owned());
        let third = first.cross(&second);
        let axes = Matrix3::from_columns(&[first, second, third]);
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in points {
            let local = axes.transpose() * (p - origin);
            lo = lo.inf(&local);
            hi = hi.sup(&local);
        }
        Some(Self { center: origin + axes * ((lo + hi) / 2.0), axes, half_extents_m: (hi - lo) / 2.0 })
    }

    /// Full edge lengths, largest first.
    pub fn extents_m(&self) -> Vector3<f64> {
        self.half_extents_m * 2.0
    }

    /// The second longest edge: how wide a patch is across its length
    /// (the third is its thickness, along the surface normal).
    pub fn width_m(&self) -> f64 {
        sorted_desc(self.extents_m())[1]
    }
}

/// One defect.
#[derive(Debug, Clone, PartialEq)]
pub struct Defect {
    /// 0-based, in the order of [`Comparison::defects`](super::Comparison).
    pub id: usize,
    /// What happened.
    pub kind: DefectKind,
    /// Mean of all its points (both clouds), metres.
    pub centroid: Point3<f64>,
    /// PCA box of all its points.
    pub bounding_box: OrientedBox,
    /// Indices of its points in the reference cloud, ascending.
    pub reference_points: Vec<usize>,
    /// Indices of its points in the current cloud, ascending.
    pub current_points: Vec<usize>,
    /// Surface area of the changed material, m²: the reference side for
    /// missing, the current side for added, the larger for the others.
    pub area_m2: f64,
    /// Largest and mean deviation of its points, metres (distances saturate
    /// at the search cap, so a missing or added part far from any surface
    /// reports the cap as a lower bound).
    pub max_deviation_m: f64,
    /// Mean deviation of its points, metres.
    pub mean_deviation_m: f64,
    /// For a displaced part: centroid of its current points minus that of
    /// its reference points, metres.
    pub displacement_m: Option<Vector3<f64>>,
}

impl Defect {
    /// Points in both clouds.
    pub fn point_count(&self) -> usize {
        self.reference_points.len() + self.current_points.len()
    }
}

/// One side of the comparison as the defect stage needs it.
pub(crate) struct Side<'a> {
    pub positions: &'a [Point3<f64>],
    pub distances: &'a [PointDistance],
    pub deviation_m: &'a [f64],
    pub clusters: Vec<Vec<usize>>,
    pub area_per_point_m2: f64,
}

/// Names and pairs the clusters of both sides; defects ordered by point
/// count (largest first), then by their lowest reference index, then by
/// their lowest current index; ids follow that order.
pub(crate) fn assemble(reference: &Side, current: &Side, gap_m: f64) -> Vec<Defect> {
    let near_ref: Vec<bool> =
        reference.clusters.iter().map(|c| over_other_surface_share(c, reference, gap_m) >= DEFORMED_SHARE).collect();
    let near_cur: Vec<bool> =
        current.clusters.iter().map(|c| over_other_surface_share(c, current, gap_m) >= DEFORMED_SHARE).collect();

    // Deformation clusters linked across the clouds: union-find over
    // reference clusters 0..R and current clusters R..R+C.
    let r = reference.clusters.len();
    let mut parent: Vec<usize> = (0..r + current.clusters.len()).collect();
    fn find(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let ref_owner = owners(reference.positions.len(), &reference.clusters);
    let cur_owner = owners(current.positions.len(), &current.clusters);
    for (a, cluster_a) in reference.clusters.iter().enumerate().filter(|(a, _)| near_ref[*a]) {
        let mut counts = std::collections::BTreeMap::<usize, usize>::new();
        for &i in cluster_a {
            if let Some((_, j)) = reference.distances[i].nearest
                && let Some(b) = cur_owner[j as usize]
            {
                *counts.entry(b).or_default() += 1;
            }
        }
        for (b, cluster_b) in current.clusters.iter().enumerate().filter(|(b, _)| near_cur[*b]) {
            let back = cluster_b
                .iter()
                .filter(|&&i| current.distances[i].nearest.is_some_and(|(_, j)| ref_owner[j as usize] == Some(a)))
                .count();
            let links = counts.get(&b).copied().unwrap_or(0) + back;
            if links as f64 >= LINK_SHARE * cluster_a.len().min(cluster_b.len()) as f64 && links > 0 {
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, r + b));
                parent[ra.max(rb)] = ra.min(rb);
            }
        }
    }
    let mut groups = std::collections::BTreeMap::<usize, (Vec<usize>, Vec<usize>)>::new();
    for a in (0..r).filter(|&a| near_ref[a]) {
        groups.entry(find(&mut parent, a)).or_default().0.push(a);
    }
    for b in (0..current.clusters.len()).filter(|&b| near_cur[b]) {
        groups.entry(find(&mut parent, r + b)).or_default().1.push(b);
    }
    // A surface that moved shows in both clouds; material near a surface
    // that shows in one only (a box set against a post) was added or removed.
    groups.retain(|_, (refs, curs)| !refs.is_empty() && !curs.is_empty());
    let mut deformed_ref = vec![false; r];
    let mut deformed_cur = vec![false; current.clusters.len()];
    for (refs, curs) in groups.values() {
        refs.iter().for_each(|&a| deformed_ref[a] = true);
        curs.iter().for_each(|&b| deformed_cur[b] = true);
    }
    let mut defects = Vec::new();
    for (ref_ids, cur_ids) in groups.values() {
        let ref_points = merged(ref_ids.iter().map(|&a| &reference.clusters[a]));
        let cur_points = merged(cur_ids.iter().map(|&b| &current.clusters[b]));
        defects.extend(build(DefectKind::Deformed, ref_points, cur_points, reference, current));
    }

    // Missing and added clusters, then the displaced pairs among them.
    let missing: Vec<(usize, OrientedBox)> = (0..r)
        .filter(|&a| !deformed_ref[a])
        .filter_map(|a| OrientedBox::fit(&gather(reference.positions, &reference.clusters[a])).map(|b| (a, b)))
        .collect();
    let added: Vec<(usize, OrientedBox)> = (0..current.clusters.len())
        .filter(|&b| !deformed_cur[b])
        .filter_map(|b| OrientedBox::fit(&gather(current.positions, &current.clusters[b])).map(|x| (b, x)))
        .collect();
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (mi, (a, box_a)) in missing.iter().enumerate() {
        for (ai, (b, box_b)) in added.iter().enumerate() {
            let area_a = reference.clusters[*a].len() as f64 * reference.area_per_point_m2;
            let area_b = current.clusters[*b].len() as f64 * current.area_per_point_m2;
            let (ea, eb) = (sorted_desc(box_a.extents_m()), sorted_desc(box_b.extents_m()));
            let alike = ratio(area_a, area_b) <= DISPLACED_AREA_RATIO
                && ratio(ea[0], eb[0]) <= DISPLACED_EXTENT_RATIO
                && ratio(ea[1], eb[1]) <= DISPLACED_EXTENT_RATIO;
            let apart_m = (box_a.center - box_b.center).norm();
            if alike && apart_m <= DISPLACED_REACH * ea[0].max(eb[0]) {
                candidates.push((apart_m, mi, ai));
            }
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut used_missing = vec![false; missing.len()];
    let mut used_added = vec![false; added.len()];
    for (_, mi, ai) in candidates {
        if !used_missing[mi] && !used_added[ai] {
            used_missing[mi] = true;
            used_added[ai] = true;
            let ref_points = reference.clusters[missing[mi].0].clone();
            let cur_points = current.clusters[added[ai].0].clone();
            defects.extend(build(DefectKind::Displaced, ref_points, cur_points, reference, current));
        }
    }
    for ((a, _), _) in missing.iter().zip(&used_missing).filter(|(_, used)| !**used) {
        defects.extend(build(DefectKind::Missing, reference.clusters[*a].clone(), Vec::new(), reference, current));
    }
    for ((b, _), _) in added.iter().zip(&used_added).filter(|(_, used)| !**used) {
        defects.extend(build(DefectKind::Added, Vec::new(), current.clusters[*b].clone(), reference, current));
    }

    let first = |v: &[usize]| v.first().copied().unwrap_or(usize::MAX);
    defects.sort_by(|x, y| {
        y.point_count()
            .cmp(&x.point_count())
            .then(first(&x.reference_points).cmp(&first(&y.reference_points)))
            .then(first(&x.current_points).cmp(&first(&y.current_points)))
    });
    for (id, defect) in defects.iter_mut().enumerate() {
        defect.id = id;
    }
    defects
}

/// The share of `cluster`'s points (of `own`) that lie over the other
/// surface: its nearest point within the gap threshold sideways.
fn over_other_surface_share(cluster: &[usize], own: &Side, gap_m: f64) -> f64 {
    if cluster.is_empty() {
        return 0.0;
    }
    let over = cluster.iter().filter(|&&i| own.distances[i].lateral_m().is_some_and(|l| l <= gap_m)).count();
    over as f64 / cluster.len() as f64
}

/// For each point, the cluster it belongs to.
fn owners(len: usize, clusters: &[Vec<usize>]) -> Vec<Option<usize>> {
    let mut owner = vec![None; len];
    for (c, members) in clusters.iter().enumerate() {
        for &i in members {
            owner[i] = Some(c);
        }
    }
    owner
}

fn merged<'a>(clusters: impl Iterator<Item = &'a Vec<usize>>) -> Vec<usize> {
    let mut all: Vec<usize> = clusters.flatten().copied().collect();
    all.sort_unstable();
    all
}

fn gather(positions: &[Point3<f64>], indices: &[usize]) -> Vec<Point3<f64>> {
    indices.iter().map(|&i| positions[i]).collect()
}

fn sorted_desc(v: Vector3<f64>) -> [f64; 3] {
    let mut s = [v.x, v.y, v.z];
    s.sort_by(|a, b| b.total_cmp(a));
    s
}

/// max/min of two positive sizes (∞ when one vanishes).
fn ratio(a: f64, b: f64) -> f64 {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    if lo > 0.0 { hi / lo } else { f64::INFINITY }
}

fn build(
    kind: DefectKind,
    reference_points: Vec<usize>,
    current_points: Vec<usize>,
    reference: &Side,
    current: &Side,
) -> Option<Defect> {
    let mut all = gather(reference.positions, &reference_points);
    all.extend(gather(current.positions, &current_points));
    let bounding_box = OrientedBox::fit(&all)?;
    let origin = all[0];
    let centroid = origin + all.iter().map(|p| p - origin).sum::<Vector3<f64>>() / all.len() as f64;
    let deviations: Vec<f64> = reference_points
        .iter()
        .map(|&i| reference.deviation_m[i])
        .chain(current_points.iter().map(|&i| current.deviation_m[i]))
        .collect();
    let max_deviation_m = deviations.iter().copied().fold(0.0, f64::max);
    let mean_deviation_m = deviations.iter().sum::<f64>() / deviations.len() as f64;
    let ref_area = reference_points.len() as f64 * reference.area_per_point_m2;
    let cur_area = current_points.len() as f64 * current.area_per_point_m2;
    let area_m2 = match kind {
        DefectKind::Missing => ref_area,
        DefectKind::Added => cur_area,
        DefectKind::Displaced | DefectKind::Deformed => ref_area.max(cur_area),
    };
    let mean_of = |positions: &[Point3<f64>], idx: &[usize]| -> Option<Point3<f64>> {
        let pts = gather(positions, idx);
        let o = *pts.first()?;
        Some(o + pts.iter().map(|p| p - o).sum::<Vector3<f64>>() / pts.len() as f64)
    };
    let displacement_m = match kind {
        DefectKind::Displaced => mean_of(reference.positions, &reference_points)
            .zip(mean_of(current.positions, &current_points))
            .map(|(a, b)| b - a),
        _ => None,
    };
    Some(Defect {
        id: 0,
        kind,
        centroid,
        bounding_box,
        reference_points,
        current_points,
        area_m2,
        max_deviation_m,
        mean_deviation_m,
        displacement_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_of_a_tilted_slab_has_its_edge_lengths_and_right_handed_axes() {
        let rotation = nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 0.9);
        let center = Point3::new(5.0, -3.0, 2.0);
        let mut points = Vec::new();
        for i in 0..=40 {
            for j in 0..=10 {
                for l in 0..=2 {
                    let local = Vector3::new(i as f64 * 0.05 - 1.0, j as f64 * 0.05 - 0.25, l as f64 * 0.05 - 0.05);
                    points.push(center + rotation * local);
                }
            }
        }
        let b = OrientedBox::fit(&points).unwrap();
        assert!((b.extents_m() - Vector3::new(2.0, 0.5, 0.1)).norm() < 1e-9, "{:?}", b.extents_m());
        assert!((b.center - center).norm() < 1e-9);
        assert!((b.axes.determinant() - 1.0).abs() < 1e-9);
        assert!((b.axes.column(0).dot(&(rotation * Vector3::x())).abs() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn size_ratios_are_symmetric_and_infinite_for_nothing() {
        assert_eq!(ratio(2.0, 1.0), 2.0);
        assert_eq!(ratio(1.0, 2.0), 2.0);
        assert_eq!(ratio(0.0, 1.0), f64::INFINITY);
    }
}
