//! A generator of reference/current pairs with known changes and per-point
//! truth, for the tests and the benchmarks.
//!
//! Two structures ([`Structure`]); both carry the same four kinds of change.
//!
//! **Box frame** (the default, small and quick for tests): a tower 4 × 3 m,
//! 6 m tall, of four posts of
//! 0.2 m section, beams of 0.16 m section at four levels and a 0.3 m wall
//! panel between two posts. Its surface is sampled twice, independently
//! (uniform over the area), with Gaussian noise of σ per axis and a
//! fraction of uniform outliers, in shuffled order. The current state
//! differs by four changes:
//!
//! * a **removed** cantilever arm (1.2 m) on a post, near the top;
//! * a **swung hammer** (handle and head, 1.08 m) turned 45° about its pivot;
//! * a **dent** 12 cm deep and 0.8 m across in the wall (flat bottom over
//!   75 % of the radius, then a linear taper over 10 cm);
//! * an **added** 0.4 m box on a post.
//!
//! **Lattice tower** (the benchmark anchor of the comparison issue): a 10 m
//! tower of struts on a 3 × 3 m base — four legs of 0.2 m section, 0.1 m
//! horizontal struts every 2 m on all four faces, one 0.08 m diagonal brace
//! per face and storey (alternating), and an equipment cabinet
//! (1.4 × 0.4 × 1.2 m) at the foot of the front face. Its changes: a
//! **cut** cantilever arm (1.5 m, 0.12 m section) at 9 m; a **swung
//! hammer** (1.1 m handle of 0.1 m section and a 0.2 × 0.36 × 0.2 m head)
//! turned 45° about its pivot on a leg at 5 m; a **dent** 12 cm deep and
//! 0.7 m across in the cabinet's front; an **added** 0.4 m box on a leg at
//! 3 m. The thin members are what makes it hard: at σ = 2 cm noise a strut
//! is a fuzzy tube a few σ across.
//!
//! Truth: a point of a changed part is truly changed when its noise-free
//! position is more than `truth_tolerance_m` from the other state's surface
//! (so the overlap of the hammer about its pivot is not a change); a dent
//! point when the dent is deeper there than the tolerance; outliers and all
//! other points are unchanged.

use nalgebra::{Point3, Rotation3, Vector3};

use super::DefectKind;
use crate::cloud::PointCloud;
use crate::rng::SplitMix64 as Rng;

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyntheticParams {
    /// Surface points per cloud (outliers come on top).
    pub points_per_cloud: usize,
    /// σ of the Gaussian noise per axis, metres.
    pub noise_sigma_m: f64,
    /// Outliers as a fraction of `points_per_cloud`.
    pub outlier_fraction: f64,
    /// Displacement below which a point of a changed part counts as unchanged, metres.
    pub truth_tolerance_m: f64,
    /// False: both clouds sample the same, unchanged structure.
    pub with_changes: bool,
    /// Seed; the two clouds use `seed` and `seed + 1`.
    pub seed: u64,
    /// Which structure is sampled.
    pub structure: Structure,
}

/// The structure a pair samples (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Structure {
    /// The 6 m box-frame tower with a wall panel.
    #[default]
    BoxFrame,
    /// The 10 m lattice tower of struts with an equipment cabinet.
    LatticeTower,
}

impl Default for SyntheticParams {
    fn default() -> Self {
        Self {
            points_per_cloud: 40_000,
            noise_sigma_m: 0.005,
            outlier_fraction: 0.001,
            truth_tolerance_m: 0.03,
            with_changes: true,
            seed: 1,
            structure: Structure::BoxFrame,
        }
    }
}

/// A change the generator made, for tests to look for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpectedChange {
    /// Short name (`removed arm`, …).
    pub name: &'static str,
    /// The kind a comparison should report.
    pub kind: DefectKind,
    /// Where it is (centre of the changed material), metres.
    pub location: Point3<f64>,
}

/// A generated pair with truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticPair {
    /// The reference state.
    pub reference: PointCloud,
    /// The current state (same frame).
    pub current: PointCloud,
    /// Per reference point: truly changed.
    pub truth_reference: Vec<bool>,
    /// Per current point: truly changed.
    pub truth_current: Vec<bool>,
    /// The changes made (empty without changes).
    pub changes: Vec<ExpectedChange>,
}

/// An oriented box.
#[derive(Debug, Clone, Copy)]
struct Cuboid {
    center: Point3<f64>,
    rotation: Rotation3<f64>,
    half: Vector3<f64>,
}

impl Cuboid {
    fn aligned(center: [f64; 3], half: [f64; 3]) -> Self {
        Self { center: Point3::from(center), rotation: Rotation3::identity(), half: Vector3::from(half) }
    }

    fn area_m2(&self) -> f64 {
        let h = self.half;
        8.0 * (h.x * h.y + h.y * h.z + h.z * h.x)
    }

    /// Rotated by `angle_rad` about the vertical through `pivot`.
    fn swung(&self, pivot: Point3<f64>, angle_rad: f64) -> Self {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), angle_rad);
        Self { center: pivot + r * (self.center - pivot), rotation: r * self.rotation, half: self.half }
    }

    /// A uniform point on the surface, and its local coordinates.
    fn sample(&self, rng: &mut Rng) -> (Point3<f64>, Vector3<f64>) {
        let h = self.half;
        let faces = [h.y * h.z, h.x * h.z, h.x * h.y];
        let total: f64 = faces.iter().sum();
        let mut pick = rng.uniform() * total;
        let mut axis = 2;
        for (a, area) in faces.iter().enumerate() {
            if pick < *area {
                axis = a;
                break;
            }
            pick -= area;
        }
        let mut local = Vector3::new(
            (rng.uniform() * 2.0 - 1.0) * h.x,
            (rng.uniform() * 2.0 - 1.0) * h.y,
            (rng.uniform() * 2.0 - 1.0) * h.z,
        );
        local[axis] = if rng.uniform() < 0.5 { -h[axis] } else { h[axis] };
        (self.center + self.rotation * local, local)
    }

    /// Unsigned distance from `p` to the box's surface.
    fn surface_distance_m(&self, p: &Point3<f64>) -> f64 {
        let local = self.rotation.inverse() * (p - self.center);
        let q = local.abs() - self.half;
        if q.max() > 0.0 { q.sup(&Vector3::zeros()).norm() } else { -q.max() }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    Unchanged,
    Changed,
    Wall,
}

/// A dent pressed into the −y face of the wall part, inward (+y).
#[derive(Debug, Clone, Copy)]
struct Dent {
    center: Point3<f64>,
    radius_m: f64,
    depth_m: f64,
}

impl Dent {
    /// Depth at distance `r_m` from the centre: flat bottom over 75 % of
    /// the radius, then a linear taper to zero at the rim.
    fn depth_m(&self, r_m: f64) -> f64 {
        let flat = 0.75 * self.radius_m;
        if r_m <= flat {
            self.depth_m
        } else if r_m < self.radius_m {
            self.depth_m * (self.radius_m - r_m) / (self.radius_m - flat)
        } else {
            0.0
        }
    }
}

/// One structure and its changes.
struct Layout {
    /// Parts in both states.
    common: Vec<Cuboid>,
    /// The part that carries the dent (in both states).
    wall: Cuboid,
    dent: Dent,
    /// Parts only in the reference (cut off).
    removed: Vec<Cuboid>,
    /// Parts that swing about `pivot` by `swing_rad` (about the vertical).
    swung: Vec<Cuboid>,
    pivot: Point3<f64>,
    swing_rad: f64,
    /// Parts only in the current state.
    added: Vec<Cuboid>,
    /// Where outliers are scattered: (min corner, size), metres.
    outlier_box: ([f64; 3], [f64; 3]),
}

fn box_frame() -> Layout {
    let mut common = Vec::new();
    for x in [-2.0, 2.0] {
        for y in [-1.5, 1.5] {
            common.push(Cuboid::aligned([x, y, 3.0], [0.1, 0.1, 3.0]));
        }
    }
    for z in [1.5, 3.0, 4.5, 6.0] {
        for y in [-1.5, 1.5] {
            common.push(Cuboid::aligned([0.0, y, z], [2.1, 0.08, 0.08]));
        }
        for x in [-2.0, 2.0] {
            common.push(Cuboid::aligned([x, 0.0, z], [0.08, 1.6, 0.08]));
        }
    }
    let pivot = Point3::new(-2.1, 1.5, 2.2);
    Layout {
        common,
        wall: Cuboid::aligned([0.0, -1.5, 0.7], [1.9, 0.15, 0.7]),
        dent: Dent { center: Point3::new(0.5, -1.65, 0.7), radius_m: 0.4, depth_m: 0.12 },
        removed: vec![Cuboid::aligned([2.7, 1.5, 5.2], [0.6, 0.06, 0.06])],
        swung: vec![
            Cuboid::aligned([pivot.x - 0.5, pivot.y, pivot.z], [0.5, 0.04, 0.04]),
            Cuboid::aligned([pivot.x - 1.0, pivot.y, pivot.z], [0.08, 0.15, 0.08]),
        ],
        pivot,
        swing_rad: -std::f64::consts::FRAC_PI_4,
        added: vec![Cuboid::aligned([2.3, -1.5, 3.6], [0.2, 0.2, 0.2])],
        outlier_box: ([-2.5, -2.0, -0.3], [5.0, 4.0, 6.6]),
    }
}

/// A square strut of half section `half_m` from `a` to `b`.
fn strut(a: [f64; 3], b: [f64; 3], half_m: f64) -> Cuboid {
    let (a, b) = (Point3::from(a), Point3::from(b));
    let along = b - a;
    let rotation = Rotation3::rotation_between(&Vector3::x(), &along).unwrap_or_else(Rotation3::identity);
    Cuboid { center: nalgebra::center(&a, &b), rotation, half: Vector3::new(along.norm() / 2.0, half_m, half_m) }
}

fn lattice_tower() -> Layout {
    const HALF_BASE_M: f64 = 1.5;
    const HEIGHT_M: f64 = 10.0;
    let legs = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(x, y)| [x * HALF_BASE_M, y * HALF_BASE_M]);
    let mut common: Vec<Cuboid> =
        legs.iter().map(|[x, y]| Cuboid::aligned([*x, *y, HEIGHT_M / 2.0], [0.1, 0.1, HEIGHT_M / 2.0])).collect();
    let levels = [0.0, 2.0, 4.0, 6.0, 8.0, 10.0];
    for (face, (a, b)) in legs.iter().zip(legs.iter().cycle().skip(1)).enumerate() {
        // Horizontal struts between the faces of the legs, one per level above the ground.
        for &z in &levels[1..] {
            common.push(strut([a[0], a[1], z], [b[0], b[1], z], 0.05));
        }
        // One diagonal per storey, alternating, in the plane of the face.
        for (storey, pair) in levels.windows(2).enumerate() {
            let (low, high) = if (storey + face) % 2 == 0 { (a, b) } else { (b, a) };
            common.push(strut([low[0], low[1], pair[0] + 0.1], [high[0], high[1], pair[1] - 0.1], 0.04));
        }
    }
    let pivot = Point3::new(-1.6, 1.5, 5.0);
    Layout {
        common,
        wall: Cuboid::aligned([0.0, -1.9, 0.8], [0.7, 0.2, 0.6]),
        dent: Dent { center: Point3::new(0.0, -2.1, 0.8), radius_m: 0.35, depth_m: 0.12 },
        removed: vec![Cuboid::aligned([2.35, 1.5, 9.0], [0.75, 0.06, 0.06])],
        swung: vec![
            Cuboid::aligned([pivot.x - 0.55, pivot.y, pivot.z], [0.55, 0.05, 0.05]),
            Cuboid::aligned([pivot.x - 1.2, pivot.y, pivot.z], [0.1, 0.18, 0.1]),
        ],
        pivot,
        swing_rad: -std::f64::consts::FRAC_PI_4,
        added: vec![Cuboid::aligned([1.8, -1.5, 3.0], [0.2, 0.2, 0.2])],
        outlier_box: ([-3.2, -2.6, -0.3], [6.4, 5.6, 10.6]),
    }
}

/// Generates a pair.
pub fn generate(params: &SyntheticParams) -> SyntheticPair {
    let layout = match params.structure {
        Structure::BoxFrame => box_frame(),
        Structure::LatticeTower => lattice_tower(),
    };
    let mut common: Vec<(Cuboid, Role)> = layout.common.iter().map(|c| (*c, Role::Unchanged)).collect();
    common.push((layout.wall, if params.with_changes { Role::Wall } else { Role::Unchanged }));
    let mut reference_parts = common.clone();
    let mut current_parts = common;
    let mut changes = Vec::new();
    if params.with_changes {
        let (pivot, swing) = (layout.pivot, layout.swing_rad);
        reference_parts.extend(layout.removed.iter().map(|c| (*c, Role::Changed)));
        reference_parts.extend(layout.swung.iter().map(|c| (*c, Role::Changed)));
        current_parts.extend(layout.swung.iter().map(|c| (c.swung(pivot, swing), Role::Changed)));
        current_parts.extend(layout.added.iter().map(|c| (*c, Role::Changed)));
        let centre = |parts: &[Cuboid]| {
            Point3::from(parts.iter().map(|c| c.center.coords).sum::<Vector3<f64>>() / parts.len().max(1) as f64)
        };
        let head = layout.swung[layout.swung.len() - 1];
        let midpoint = nalgebra::center(&head.center, &head.swung(pivot, swing).center);
        changes = vec![
            ExpectedChange { name: "removed arm", kind: DefectKind::Missing, location: centre(&layout.removed) },
            ExpectedChange { name: "swung hammer", kind: DefectKind::Displaced, location: midpoint },
            ExpectedChange {
                name: "dent",
                kind: DefectKind::Deformed,
                location: layout.dent.center + Vector3::new(0.0, layout.dent.depth_m / 2.0, 0.0),
            },
            ExpectedChange { name: "added box", kind: DefectKind::Added, location: centre(&layout.added) },
        ];
    }
    let (reference, truth_reference) =
        sample_state(&reference_parts, &current_parts, None, &layout, params, params.seed);
    let dent = params.with_changes.then_some(layout.dent);
    let (current, truth_current) =
        sample_state(&current_parts, &reference_parts, dent, &layout, params, params.seed.wrapping_add(1));
    SyntheticPair { reference, current, truth_reference, truth_current, changes }
}

/// Samples one state; `dent` (the current state) is pressed into the
/// wall's front face.
fn sample_state(
    parts: &[(Cuboid, Role)],
    other: &[(Cuboid, Role)],
    dent: Option<Dent>,
    layout: &Layout,
    params: &SyntheticParams,
    seed: u64,
) -> (PointCloud, Vec<bool>) {
    let mut rng = Rng(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0x5DEE_CE66);
    let total_area: f64 = parts.iter().map(|(c, _)| c.area_m2()).sum();
    let mut points: Vec<(Point3<f64>, bool)> = Vec::with_capacity(params.points_per_cloud * 11 / 10);
    for (cuboid, role) in parts {
        let n = (params.points_per_cloud as f64 * cuboid.area_m2() / total_area).round() as usize;
        for _ in 0..n {
            let (mut p, local) = cuboid.sample(&mut rng);
            let truth = match role {
                Role::Unchanged => false,
                Role::Changed => {
                    let d = other.iter().map(|(c, _)| c.surface_distance_m(&p)).fold(f64::INFINITY, f64::min);
                    d > params.truth_tolerance_m
                }
                Role::Wall => {
                    let on_front = (local.y + cuboid.half.y).abs() < 1e-12;
                    let center = layout.dent.center;
                    let r = ((p.x - center.x).powi(2) + (p.z - center.z).powi(2)).sqrt();
                    let depth = if on_front { layout.dent.depth_m(r) } else { 0.0 };
                    if dent.is_some() {
                        p.y += depth;
                    }
                    depth > params.truth_tolerance_m
                }
            };
            points.push((p + rng.gaussian_vector(params.noise_sigma_m), truth));
        }
    }
    let outliers = (params.points_per_cloud as f64 * params.outlier_fraction).round() as usize;
    let (low, size) = layout.outlier_box;
    for _ in 0..outliers {
        let p = Point3::new(
            low[0] + rng.uniform() * size[0],
            low[1] + rng.uniform() * size[1],
            low[2] + rng.uniform() * size[2],
        );
        points.push((p, false));
    }
    // Fisher–Yates, so input order says nothing about parts.
    for i in (1..points.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        points.swap(i, j);
    }
    let (positions, truth) = points.into_iter().unzip();
    (PointCloud::new(positions), truth)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generator_is_reproducible_and_marks_truth_on_every_change() {
        for structure in [Structure::BoxFrame, Structure::LatticeTower] {
            check_structure(SyntheticParams { points_per_cloud: 20_000, structure, ..Default::default() });
        }
    }

    fn check_structure(params: SyntheticParams) {
        let a = generate(&params);
        assert_eq!(a, generate(&params));
        assert_eq!(a.reference.len(), a.truth_reference.len());
        assert_eq!(a.current.len(), a.truth_current.len());
        assert_eq!(a.changes.len(), 4);
        for change in &a.changes {
            let near = |cloud: &PointCloud, truth: &[bool]| {
                cloud.positions.iter().zip(truth).filter(|(p, t)| **t && (*p - change.location).norm() < 0.7).count()
            };
            let found = near(&a.reference, &a.truth_reference) + near(&a.current, &a.truth_current);
            assert!(found > 20, "{:?} {}: {found} truly changed points", params.structure, change.name);
        }
        let unchanged = generate(&SyntheticParams { with_changes: false, ..params });
        assert!(unchanged.truth_reference.iter().chain(&unchanged.truth_current).all(|t| !t));
    }

    #[test]
    fn the_distance_to_a_box_surface_is_zero_on_it_and_positive_inside_and_out() {
        let c = Cuboid::aligned([0.0, 0.0, 0.0], [1.0, 0.5, 0.25]);
        assert!(c.surface_distance_m(&Point3::new(1.0, 0.0, 0.0)) < 1e-12);
        assert!((c.surface_distance_m(&Point3::new(0.0, 0.0, 0.0)) - 0.25).abs() < 1e-12);
        assert!((c.surface_distance_m(&Point3::new(2.0, 0.0, 0.0)) - 1.0).abs() < 1e-12);
    }
}
