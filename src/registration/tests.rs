//! Registration tested like physics (after small_gicp's tests): a known
//! structure sampled twice independently with noise and outliers, a known
//! similarity between the two, known changes; errors asserted in degrees,
//! metres and parts per thousand, in both directions.

use super::*;
use crate::cloud::test_support::{Rng, sphere};
use nalgebra::{Rotation3, Unit};

/// An axis-aligned box, world metres.
#[derive(Clone, Copy)]
struct Part {
    min: [f64; 3],
    max: [f64; 3],
}

const fn part(min: [f64; 3], max: [f64; 3]) -> Part {
    Part { min, max }
}

/// L-shaped walls on a floor slab with a box frame (four columns, two
/// beams) and a hammer-like part: about 10 × 6 × 4.3 m, asymmetric.
fn structure() -> Vec<Part> {
    vec![
        part([0.0, 0.0, 0.0], [10.0, 6.0, 0.2]),
        part([0.0, 0.0, 0.2], [10.0, 0.2, 3.0]),
        part([0.0, 0.2, 0.2], [0.2, 6.0, 3.0]),
        part([5.0, 3.0, 0.2], [5.3, 3.3, 4.0]),
        part([8.0, 3.0, 0.2], [8.3, 3.3, 4.0]),
        part([5.0, 5.0, 0.2], [5.3, 5.3, 4.0]),
        part([8.0, 5.0, 0.2], [8.3, 5.3, 4.0]), // index 6: removed in the changed twin
        part([5.0, 3.0, 4.0], [8.3, 3.3, 4.3]),
        part([5.0, 5.0, 4.0], [8.3, 5.3, 4.3]),
        part([2.0, 3.0, 0.2], [2.2, 3.2, 1.5]), // 9, 10: the hammer, swung in the changed twin
        part([1.8, 2.9, 1.5], [2.6, 3.3, 1.8]),
    ]
}

/// The changed twin: a column removed, the hammer swung 40° about its
/// handle and raised 0.3 m, a box added.
fn changed_structure() -> Vec<(Part, Option<Similarity3<f64>>)> {
    let pivot = Vector3::new(2.1, 3.1, 0.2);
    let swing = Similarity3::from_parts(
        Translation3::from(pivot + Vector3::new(0.0, 0.0, 0.3)),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 40f64.to_radians()),
        1.0,
    ) * Similarity3::from_parts(Translation3::from(-pivot), UnitQuaternion::identity(), 1.0);
    let mut parts: Vec<(Part, Option<Similarity3<f64>>)> = structure()
        .into_iter()
        .enumerate()
        .filter(|(i, _)| *i != 6)
        .map(|(i, p)| (p, (i == 9 || i == 10).then_some(swing)))
        .collect();
    parts.push((part([7.0, 1.0, 0.2], [7.6, 1.6, 0.8]), None));
    parts
}

/// Samples `n` points on the surfaces of `parts` (area-weighted, each part
/// optionally moved), adds Gaussian noise `sigma_m` and a fraction of
/// uniform outliers, and returns them in world coordinates.
fn sample(
    parts: &[(Part, Option<Similarity3<f64>>)],
    n: usize,
    sigma_m: f64,
    outlier_fraction: f64,
    seed: u64,
) -> Vec<Point3<f64>> {
    let mut rng = Rng(seed);
    // Faces: (part, axis held fixed, which side), with their areas.
    let mut faces = Vec::new();
    for (k, (p, _)) in parts.iter().enumerate() {
        for axis in 0..3 {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            let area = (p.max[a] - p.min[a]) * (p.max[b] - p.min[b]);
            faces.push((k, axis, false, area));
            faces.push((k, axis, true, area));
        }
    }
    let total: f64 = faces.iter().map(|f| f.3).sum();
    let mut cumulative = Vec::with_capacity(faces.len());
    let mut running = 0.0;
    for f in &faces {
        running += f.3 / total;
        cumulative.push(running);
    }
    let outliers = (n as f64 * outlier_fraction) as usize;
    let mut points = Vec::with_capacity(n);
    for _ in 0..n - outliers {
        let u = rng.uniform();
        let f = cumulative.iter().position(|&c| u <= c).unwrap_or(faces.len() - 1);
        let (k, axis, high, _) = faces[f];
        let (p, moved) = parts[k];
        let mut c = [0.0; 3];
        for (i, c) in c.iter_mut().enumerate() {
            *c = p.min[i] + rng.uniform() * (p.max[i] - p.min[i]);
        }
        c[axis] = if high { p.max[axis] } else { p.min[axis] };
        let point = Point3::from(c);
        let point = moved.map_or(point, |m| m * point);
        points.push(point + rng.gaussian_vector(sigma_m));
    }
    for _ in 0..outliers {
        points.push(Point3::new(rng.uniform() * 12.0 - 1.0, rng.uniform() * 8.0 - 1.0, rng.uniform() * 5.0));
    }
    points
}

fn unchanged() -> Vec<(Part, Option<Similarity3<f64>>)> {
    structure().into_iter().map(|p| (p, None)).collect()
}

/// `world_from_current`: what registration must find.
fn truth(axis: Vector3<f64>, angle_deg: f64) -> Similarity3<f64> {
    Similarity3::from_parts(
        Translation3::new(1.5, -0.8, 0.6),
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), angle_deg.to_radians()),
        1.05,
    )
}

struct Errors {
    rotation_deg: f64,
    scale_ratio: f64,
    /// Largest displacement error over the structure's bounding box corners.
    displacement_m: f64,
}

/// Errors of `found` against `truth` (both `reference_from_current`); the
/// displacement is measured at the corners of the reference's bounds.
fn errors_within(found: &Similarity3<f64>, truth: &Similarity3<f64>, reference: &crate::cloud::Aabb) -> Errors {
    let (lo, hi) = (reference.min, reference.max);
    let corners: Vec<Point3<f64>> = (0..8)
        .map(|i| {
            Point3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            )
        })
        .collect();
    let truth_inverse = truth.inverse();
    let displacement_m = corners
        .iter()
        .map(|c| {
            let in_current = truth_inverse * c;
            (found * in_current - c).norm()
        })
        .fold(0.0, f64::max);
    Errors {
        rotation_deg: found.isometry.rotation.angle_to(&truth.isometry.rotation).to_degrees(),
        scale_ratio: (found.scaling() / truth.scaling() - 1.0).abs(),
        displacement_m,
    }
}

fn clouds(
    reference_parts: &[(Part, Option<Similarity3<f64>>)],
    current_parts: &[(Part, Option<Similarity3<f64>>)],
    world_from_current: &Similarity3<f64>,
    n: usize,
    sigma_m: f64,
) -> (PointCloud, PointCloud) {
    let reference = PointCloud::new(sample(reference_parts, n, sigma_m, 0.01, 1));
    let current_from_world = world_from_current.inverse();
    let current =
        PointCloud::new(sample(current_parts, n, sigma_m, 0.01, 2).iter().map(|p| current_from_world * p).collect());
    (reference, current)
}

/// [`errors_within`] over the structure's extent in world coordinates.
fn errors(found: &Similarity3<f64>, truth: &Similarity3<f64>) -> Errors {
    let world = crate::cloud::Aabb { min: Point3::new(0.0, 0.0, 0.0), max: Point3::new(10.0, 6.0, 4.3) };
    errors_within(found, truth, &world)
}

fn assert_accurate(found: &Registration, truth: &Similarity3<f64>, reference: &PointCloud, what: &str) {
    let e = errors_within(&found.reference_from_current, truth, &reference.bounds().unwrap());
    eprintln!(
        "{what}: rotation {:.4}°, scale {:.4} %, displacement {:.4} m, rmse {:.4} m, inliers {:.3}, iterations {}, converged {}",
        e.rotation_deg,
        e.scale_ratio * 100.0,
        e.displacement_m,
        found.rmse_m,
        found.inlier_fraction,
        found.iterations,
        found.converged
    );
    assert!(e.rotation_deg <= 0.05, "{what}: rotation error {}°", e.rotation_deg);
    assert!(e.scale_ratio <= 0.001, "{what}: scale error {} %", e.scale_ratio * 100.0);
    assert!(e.displacement_m <= 0.02, "{what}: displacement error {} m", e.displacement_m);
}

#[test]
fn icp_alone_recovers_a_25_degree_rotation_translation_and_5_percent_scale() {
    let world_from_current = truth(Vector3::new(0.3, -0.2, 1.0), 25.0);
    let (reference, current) = clouds(&unchanged(), &unchanged(), &world_from_current, 60_000, 0.01);
    let config = RegistrationConfig { initial: InitialGuess::Identity, ..RegistrationConfig::default() };
    let found = register(&reference, &current, &config).unwrap();
    assert_accurate(&found, &world_from_current, &reference, "icp A→B");
    assert!(found.converged);
    assert!((found.scale - 1.05).abs() < 0.00105);
    let back = register(&current, &reference, &config).unwrap();
    assert_accurate(&back, &world_from_current.inverse(), &current, "icp B→A");
}

#[test]
fn a_rigid_registration_with_a_changed_structure_is_as_accurate_with_few_finest_point_to_point_iterations() {
    // Rigid (the demo's georeferenced models): the finest point-to-point
    // level stops early and point-to-plane finishes the alignment.
    let world_from_current = Similarity3::from_parts(
        Translation3::new(0.12, -0.08, 0.05),
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(0.2, -0.3, 1.0)), 8f64.to_radians()),
        1.0,
    );
    let (reference, current) = clouds(&unchanged(), &changed_structure(), &world_from_current, 80_000, 0.01);
    let config =
        RegistrationConfig { estimate_scale: false, initial: InitialGuess::Identity, ..RegistrationConfig::default() };
    let found = register(&reference, &current, &config).unwrap();
    assert_accurate(&found, &world_from_current, &reference, "rigid changed A→B");
    assert!(found.converged);
    assert_eq!(found.scale, 1.0);
}

#[test]
fn coarse_alignment_and_icp_recover_large_rotations_in_both_directions() {
    for (axis, angle_deg) in
        [(Vector3::new(1.0, 1.0, 0.0), 90.0), (Vector3::z(), 180.0), (Vector3::new(0.3, -0.5, 0.8), 150.0)]
    {
        let world_from_current = truth(axis, angle_deg);
        let (reference, current) = clouds(&unchanged(), &unchanged(), &world_from_current, 40_000, 0.01);
        let found = register(&reference, &current, &RegistrationConfig::default()).unwrap();
        assert_accurate(&found, &world_from_current, &reference, &format!("{angle_deg}° A→B"));
        let back = register(&current, &reference, &RegistrationConfig::default()).unwrap();
        assert_accurate(&back, &world_from_current.inverse(), &current, &format!("{angle_deg}° B→A"));
    }
}

#[test]
fn a_removed_column_a_swung_hammer_and_an_added_box_do_not_pull_the_alignment() {
    let world_from_current = truth(Vector3::new(-0.2, 0.4, 1.0), 120.0);
    let (reference, current) = clouds(&unchanged(), &changed_structure(), &world_from_current, 80_000, 0.02);
    let found = register(&reference, &current, &RegistrationConfig::default()).unwrap();
    assert_accurate(&found, &world_from_current, &reference, "changed A→B");
    let back = register(&current, &reference, &RegistrationConfig::default()).unwrap();
    assert_accurate(&back, &world_from_current.inverse(), &current, "changed B→A");
}

#[test]
fn coarse_alignment_alone_lands_within_icp_reach() {
    let world_from_current = truth(Vector3::new(0.7, 0.1, -0.4), 160.0);
    let (reference, current) = clouds(&unchanged(), &unchanged(), &world_from_current, 20_000, 0.01);
    let coarse = coarse::coarse_alignment(&reference.positions, &current.positions).unwrap();
    let e = errors(&coarse, &world_from_current);
    assert!(
        e.rotation_deg < 5.0 && e.scale_ratio < 0.02 && e.displacement_m < 0.5,
        "{}° {} {} m",
        e.rotation_deg,
        e.scale_ratio,
        e.displacement_m
    );
}

#[test]
fn clouds_far_apart_without_coarse_alignment_are_an_error() {
    let far = Similarity3::from_parts(Translation3::new(1000.0, 0.0, 0.0), UnitQuaternion::identity(), 1.0);
    let (reference, current) = clouds(&unchanged(), &unchanged(), &far, 5_000, 0.01);
    let config = RegistrationConfig { initial: InitialGuess::Identity, ..RegistrationConfig::default() };
    let error = register(&reference, &current, &config).unwrap_err();
    assert!(matches!(error, RegistrationError::NoCorrespondences { .. }), "{error}");
}

#[test]
fn a_model_whose_points_are_mostly_far_off_the_surface_is_a_scale_error_not_a_collapsed_transform() {
    // A 60 m terrain patch, and a "model" of it whose heights are wrong by
    // metres (a sparse reconstruction gone astray): shrinking the model into
    // a blob on the terrain lowers every residual, so a free scale collapses.
    let mut rng = Rng(11);
    let terrain = |x: f64, y: f64| 0.5 * (x / 9.0).sin() + 0.3 * (y / 7.0).cos();
    let reference: Vec<Point3<f64>> = (0..3600)
        .map(|i| {
            let (x, y) = ((i % 60) as f64, (i / 60) as f64);
            Point3::new(x, y, terrain(x, y))
        })
        .collect();
    let current: Vec<Point3<f64>> = (0..1500)
        .map(|_| {
            let (x, y) = (60.0 * rng.uniform(), 60.0 * rng.uniform());
            Point3::new(x, y, terrain(x, y) + 8.0 * rng.gaussian())
        })
        .collect();
    let config = RegistrationConfig { initial: InitialGuess::Identity, ..RegistrationConfig::default() };
    let error = register(&PointCloud::new(reference), &PointCloud::new(current), &config).unwrap_err();
    match error {
        RegistrationError::ScaleDiverged { start_scale, final_scale, .. } => {
            assert_eq!(start_scale, 1.0);
            assert!(final_scale < 1.0 / MAX_SCALE_CHANGE, "{final_scale}");
        }
        other => panic!("expected a scale error, got: {other}"),
    }
}

#[test]
fn a_different_object_does_not_overlap_and_is_an_error_not_a_transform() {
    let reference = PointCloud::new(sample(&unchanged(), 20_000, 0.01, 0.0, 1));
    let mut rng = Rng(3);
    let blob: Vec<Point3<f64>> =
        sphere(20_000, 3.0, Point3::new(5.0, 3.0, 2.0)).iter().map(|p| p + rng.gaussian_vector(0.01)).collect();
    let error = register(&reference, &PointCloud::new(blob), &RegistrationConfig::default()).unwrap_err();
    assert!(matches!(error, RegistrationError::NoOverlap { .. }), "{error}");
    assert!(error.to_string().contains("do not overlap"));
}

#[test]
fn empty_single_point_nan_and_coincident_clouds_are_errors() {
    let good = PointCloud::new(sample(&unchanged(), 2_000, 0.01, 0.0, 1));
    let config = RegistrationConfig::default();
    let empty = PointCloud::default();
    assert!(matches!(register(&good, &empty, &config), Err(RegistrationError::TooFewPoints { which: "current", .. })));
    assert!(matches!(
        register(&empty, &good, &config),
        Err(RegistrationError::TooFewPoints { which: "reference", .. })
    ));
    let one = PointCloud::new(vec![Point3::new(1.0, 2.0, 3.0)]);
    assert!(matches!(register(&good, &one, &config), Err(RegistrationError::TooFewPoints { count: 1, .. })));
    let mut nan = good.clone();
    nan.positions[17].y = f64::NAN;
    let error = register(&good, &nan, &config).unwrap_err();
    assert!(error.to_string().contains("current"));
    assert!(matches!(error, RegistrationError::InvalidCloud { source: CloudError::NonFinite { index: 17, .. }, .. }));
    let same = PointCloud::new(vec![Point3::new(1.0, 1.0, 1.0); 50]);
    assert!(matches!(register(&good, &same, &config), Err(RegistrationError::Degenerate { .. })));
    let bad = RegistrationConfig { voxel_sizes_m: Some(vec![0.5, -1.0]), ..RegistrationConfig::default() };
    assert!(matches!(
        register(&good, &good, &bad),
        Err(RegistrationError::InvalidConfig { field: "voxel_sizes_m", .. })
    ));
}

#[test]
fn a_cloud_registered_to_itself_is_the_identity() {
    let cloud = PointCloud::new(sample(&unchanged(), 20_000, 0.01, 0.01, 4));
    let found = register(&cloud, &cloud, &RegistrationConfig::default()).unwrap();
    let e = errors(&found.reference_from_current, &Similarity3::identity());
    assert!(
        e.rotation_deg < 1e-3 && e.scale_ratio < 1e-5 && e.displacement_m < 1e-3,
        "{} {} {}",
        e.rotation_deg,
        e.scale_ratio,
        e.displacement_m
    );
    assert!(found.inlier_fraction > 0.95);
}

#[test]
fn the_real_partial_bunny_scans_register_with_a_millimetre_residual() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/pcl-bunny-scans");
    assert!(dir.exists(), "missing test data {} (the shared data folder beside the repository)", dir.display());
    let read = |name: &str| crate::cloud::read(&dir.join(name)).unwrap();
    let reference = read("bun0.pcd");
    let config = RegistrationConfig {
        estimate_scale: false,
        initial: InitialGuess::Identity,
        min_inlier_fraction: 0.2,
        ..RegistrationConfig::default()
    };
    for name in ["bun01.pcd", "bun02.pcd", "bun03.pcd", "bun4.pcd"] {
        let current = read(name);
        let found = register(&reference, &current, &config).unwrap();
        let angle = found.reference_from_current.isometry.rotation.angle().to_degrees();
        eprintln!(
            "bun0 ← {name}: rmse {:.5} m, inliers {:.3}, rotation {angle:.2}°, translation {:.4} m, iterations {}",
            found.rmse_m,
            found.inlier_fraction,
            found.reference_from_current.isometry.translation.vector.norm(),
            found.iterations
        );
        assert!(found.rmse_m < 0.002, "{name}: rmse {} m", found.rmse_m);
        assert!(found.inlier_fraction > 0.3, "{name}: inliers {}", found.inlier_fraction);
    }
}

#[test]
fn rotation_helper_sanity() {
    // The error metric itself: a 1° rotation reads as 1°.
    let a = Similarity3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_euler_angles(0.0, 0.0, 1f64.to_radians())),
        1.0,
    );
    assert!((errors(&a, &Similarity3::identity()).rotation_deg - 1.0).abs() < 1e-9);
}
