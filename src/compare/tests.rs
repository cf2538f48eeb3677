//! End-to-end tests of the comparison on generated pairs with known changes.

use nalgebra::Point3;

use super::synthetic::{SyntheticPair, SyntheticParams, generate};
use super::*;

fn run(pair: &SyntheticPair) -> (Comparison, Metrics) {
    run_with(pair, &CompareParams::default())
}

fn run_with(pair: &SyntheticPair, params: &CompareParams) -> (Comparison, Metrics) {
    let comparison = compare(&pair.reference, &pair.current, params).unwrap();
    let metrics = metrics::evaluate(
        &comparison,
        &pair.reference,
        &pair.current,
        &pair.truth_reference,
        &pair.truth_current,
        metrics::DEFAULT_COVERAGE,
    )
    .unwrap();
    (comparison, metrics)
}

fn describe(comparison: &Comparison) -> String {
    comparison
        .defects
        .iter()
        .map(|d| {
            format!(
                "#{} {} at ({:.2}, {:.2}, {:.2}) {}+{} pts, {:.3} m², max {:.3} m",
                d.id,
                d.kind.name(),
                d.centroid.x,
                d.centroid.y,
                d.centroid.z,
                d.reference_points.len(),
                d.current_points.len(),
                d.area_m2,
                d.max_deviation_m
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every expected change is one defect of its kind within 0.6 m, and there
/// is no other defect.
fn assert_changes_found(pair: &SyntheticPair, comparison: &Comparison) {
    let report = describe(comparison);
    for change in &pair.changes {
        let hits = comparison
            .defects
            .iter()
            .filter(|d| d.kind == change.kind && (d.centroid - change.location).norm() < 0.6)
            .count();
        assert_eq!(hits, 1, "{} ({:?}) not found once:\n{report}", change.name, change.kind);
    }
    assert_eq!(comparison.defects.len(), pair.changes.len(), "false defects:\n{report}");
}

#[test]
fn every_change_of_a_lightly_noisy_pair_is_found_as_its_kind_with_high_point_precision_and_recall() {
    let pair = generate(&SyntheticParams { noise_sigma_m: 0.005, ..Default::default() });
    let (comparison, metrics) = run(&pair);
    assert_changes_found(&pair, &comparison);
    let p = metrics.points;
    assert!(p.precision >= 0.98 && p.recall >= 0.95, "{p:?}\n{:?}\n{}", comparison.threshold, describe(&comparison));
    assert_eq!((metrics.defects.precision, metrics.defects.recall), (1.0, 1.0), "{:?}", metrics.defects);
}

#[test]
fn every_change_of_a_two_centimetre_noise_pair_is_found_with_high_point_precision_and_recall() {
    let pair = generate(&SyntheticParams {
        noise_sigma_m: 0.02,
        points_per_cloud: 60_000,
        truth_tolerance_m: 0.06,
        ..Default::default()
    });
    let (comparison, metrics) = run(&pair);
    assert_changes_found(&pair, &comparison);
    // The strong threshold at σ = 2 cm (4σ̂ ≈ 8.6 cm) leaves a 12 cm dent's
    // taper and the changes' rims under it; the hysteresis growth brings
    // recall here from 0.86 to 0.94 (next test).
    let p = metrics.points;
    assert!(p.precision >= 0.98 && p.recall >= 0.92, "{p:?}\n{:?}\n{}", comparison.threshold, describe(&comparison));
}

#[test]
fn the_rims_of_the_changes_join_them_by_hysteresis_and_the_noise_around_them_does_not() {
    let pair = generate(&SyntheticParams {
        noise_sigma_m: 0.02,
        points_per_cloud: 60_000,
        truth_tolerance_m: 0.06,
        ..Default::default()
    });
    let (grown, with) = run(&pair);
    let (strong, without) =
        run_with(&pair, &CompareParams { weak_threshold_fraction: 1.0, ..CompareParams::default() });
    assert_eq!((strong.reference.grown_points, strong.current.grown_points), (0, 0));
    assert!(grown.reference.grown_points > 0 && grown.current.grown_points > 0);
    // Growth joins each change's rim to it and makes no defect of its own.
    assert_eq!(grown.defects.len(), strong.defects.len(), "{}", describe(&grown));
    let (w, s) = (with.points, without.points);
    eprintln!("with growth {w:?}\nwithout {s:?}");
    assert!(w.recall >= s.recall + 0.03, "recall {} with growth, {} without", w.recall, s.recall);
    assert!(w.precision >= 0.98, "{w:?}");
}

#[test]
fn the_automatic_threshold_follows_the_noise_and_is_reported() {
    let pair = generate(&SyntheticParams { noise_sigma_m: 0.01, ..Default::default() });
    let (comparison, _) = run(&pair);
    let t = comparison.threshold;
    assert!(matches!(t.method, ThresholdMethod::Automatic { floored: false, .. }), "{t:?}");
    // Two independent samplings: d_n has σ ≈ σ_noise · √(1 + 1/k) plus sampling effects.
    assert!(t.noise_sigma_m > 0.008 && t.noise_sigma_m < 0.016, "{t:?}");
    assert!((t.normal_m - 4.0 * t.noise_sigma_m).abs() < 1e-12);
    assert!(t.gap_m > t.normal_m && t.search_cap_m >= t.gap_m);
}

#[test]
fn an_explicit_threshold_is_used_and_reported_as_explicit() {
    let pair = generate(&SyntheticParams { points_per_cloud: 20_000, ..Default::default() });
    let params = CompareParams {
        threshold: ThresholdParams { explicit_m: Some(0.05), ..Default::default() },
        ..Default::default()
    };
    let comparison = compare(&pair.reference, &pair.current, &params).unwrap();
    assert_eq!(comparison.threshold.method, ThresholdMethod::Explicit);
    assert_eq!(comparison.threshold.normal_m, 0.05);
}

#[test]
fn identical_clouds_give_no_defects_and_zero_distances() {
    let pair = generate(&SyntheticParams { points_per_cloud: 20_000, ..Default::default() });
    let comparison = compare(&pair.reference, &pair.reference, &CompareParams::default()).unwrap();
    assert!(comparison.defects.is_empty(), "{}", describe(&comparison));
    assert!(comparison.reference.changed.iter().all(|c| !c));
    assert!(comparison.reference.distances.iter().all(|d| d.nearest.is_some_and(|(nn, _)| nn == 0.0)));
}

#[test]
fn an_unchanged_structure_sampled_twice_gives_no_defects() {
    for sigma in [0.002, 0.02] {
        let pair = generate(&SyntheticParams { noise_sigma_m: sigma, with_changes: false, ..Default::default() });
        let (comparison, metrics) = run(&pair);
        assert!(comparison.defects.is_empty(), "σ {sigma}: {}", describe(&comparison));
        assert_eq!(metrics.points.false_positives, 0);
    }
}

#[test]
fn per_point_columns_are_in_input_order_and_agree_with_the_defects() {
    let pair = generate(&SyntheticParams { points_per_cloud: 20_000, ..Default::default() });
    let (comparison, _) = run(&pair);
    let columns = comparison.current.columns();
    assert_eq!(columns.distance_m.len(), pair.current.len());
    assert_eq!(columns.changed.len(), pair.current.len());
    for d in &comparison.defects {
        for &i in &d.current_points {
            assert_eq!(columns.defect_id[i], d.id as i32);
            assert_eq!(columns.changed[i], 1);
        }
    }
    let changed: usize = columns.changed.iter().map(|&c| c as usize).sum();
    assert_eq!(changed, comparison.defects.iter().map(|d| d.current_points.len()).sum::<usize>());
}

#[test]
fn the_result_is_the_same_on_one_thread_and_on_two() {
    let pair = generate(&SyntheticParams { points_per_cloud: 20_000, ..Default::default() });
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| compare(&pair.reference, &pair.current, &CompareParams::default()).unwrap())
    };
    assert_eq!(on(1), on(2));
}

#[test]
fn empty_tiny_and_non_finite_clouds_are_errors_naming_the_cloud() {
    let good = generate(&SyntheticParams { points_per_cloud: 2000, ..Default::default() }).reference;
    let empty = PointCloud::default();
    let error = compare(&good, &empty, &CompareParams::default()).unwrap_err();
    assert!(matches!(error, CompareError::TooFewPoints { cloud: CloudRole::Current, found: 0, .. }), "{error}");
    let two = PointCloud::new(vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)]);
    let error = compare(&two, &good, &CompareParams::default()).unwrap_err();
    assert!(error.to_string().contains("reference"), "{error}");
    let mut nan = good.clone();
    nan.positions[7].y = f64::NAN;
    let error = compare(&good, &nan, &CompareParams::default()).unwrap_err();
    let message = error.to_string();
    assert!(matches!(error, CompareError::InvalidCloud { cloud: CloudRole::Current, .. }), "{message}");
    assert!(message.contains("point 7"), "{message}");
    let bad = CompareParams { neighbours: 2, ..Default::default() };
    assert!(matches!(compare(&good, &good, &bad), Err(CompareError::InvalidParameter { parameter: "neighbours", .. })));
}

#[test]
fn truth_labels_of_the_wrong_length_are_refused_naming_the_cloud() {
    let pair = generate(&SyntheticParams { points_per_cloud: 5000, ..Default::default() });
    let comparison = compare(&pair.reference, &pair.current, &CompareParams::default()).unwrap();
    let short = &pair.truth_current[1..];
    let error =
        metrics::evaluate(&comparison, &pair.reference, &pair.current, &pair.truth_reference, short, 0.5).unwrap_err();
    assert!(matches!(error, CompareError::TruthLength { cloud: CloudRole::Current, .. }), "{error}");
    assert!(error.to_string().contains("current"));
    let error =
        metrics::evaluate(&comparison, &pair.reference, &pair.current, &[], &pair.truth_current, 0.5).unwrap_err();
    assert!(matches!(error, CompareError::TruthLength { cloud: CloudRole::Reference, found: 0, .. }));
}

#[test]
fn perfect_predictions_score_one_and_missed_regions_lower_recall() {
    let pair = generate(&SyntheticParams { points_per_cloud: 20_000, ..Default::default() });
    let (comparison, metrics) = run(&pair);
    assert!(metrics.defects.regions >= 4, "{:?}", metrics.defects);
    let mut blind = comparison.clone();
    blind.defects.clear();
    for side in [&mut blind.reference, &mut blind.current] {
        side.changed.iter_mut().for_each(|c| *c = false);
        side.defect_id.iter_mut().for_each(|d| *d = -1);
    }
    let m = metrics::evaluate(&blind, &pair.reference, &pair.current, &pair.truth_reference, &pair.truth_current, 0.5)
        .unwrap();
    assert_eq!((m.points.recall, m.points.precision, m.defects.recall), (0.0, 1.0, 0.0));
}

#[test]
fn fitting_planes_only_where_they_can_change_a_label_keeps_the_labels_and_the_defects() {
    let pair = generate(&SyntheticParams {
        noise_sigma_m: 0.02,
        points_per_cloud: 60_000,
        truth_tolerance_m: 0.06,
        ..Default::default()
    });
    let fast = compare(&pair.reference, &pair.current, &CompareParams::default()).unwrap();
    let exact =
        compare(&pair.reference, &pair.current, &CompareParams { exact_planes: true, ..Default::default() }).unwrap();
    assert_eq!(fast.threshold, exact.threshold);
    let differ = |a: &[bool], b: &[bool]| a.iter().zip(b).filter(|(x, y)| x != y).count();
    for (side, a, b) in [("reference", &fast.reference, &exact.reference), ("current", &fast.current, &exact.current)] {
        // The margin is 2σ against a bias of ~1σ: only points near edges,
        // where the two planes differ most, may flip, a few in 10 000.
        let flipped = differ(&a.over_threshold, &b.over_threshold);
        assert!(flipped * 2_000 <= a.over_threshold.len(), "{side}: {flipped} labels differ");
        let changed = b.changed.iter().filter(|&&c| c).count();
        let moved = differ(&a.changed, &b.changed);
        assert!(moved * 100 <= changed, "{side}: {moved} of {changed} changed points differ");
        // The cascade cut in: most points kept the nearest point's or the
        // first plane's distance, and many got no plane at all.
        let cut = a.deviation_m.iter().zip(&b.deviation_m).filter(|(x, y)| x != y).count();
        assert!(cut * 2 > a.deviation_m.len(), "{side}: only {cut} points skipped the centred plane");
        let planeless = a.distances.iter().filter(|d| d.nearest.is_some() && d.plane.is_none()).count();
        assert!(planeless * 4 > a.distances.len(), "{side}: only {planeless} points were matched by the nearest alone");
    }
    let kinds = |c: &Comparison| c.defects.iter().map(|d| d.kind).collect::<Vec<_>>();
    assert_eq!(kinds(&fast), kinds(&exact), "fast:\n{}\nexact:\n{}", describe(&fast), describe(&exact));
    assert_changes_found(&pair, &fast);
}

#[test]
fn a_least_defect_side_drops_the_defects_smaller_than_its_square_and_keeps_the_rest() {
    let pair = generate(&SyntheticParams { noise_sigma_m: 0.005, points_per_cloud: 60_000, ..Default::default() });
    let default = compare(&pair.reference, &pair.current, &CompareParams::default()).unwrap();
    let mut areas: Vec<f64> = default.defects.iter().map(|d| d.area_m2).collect();
    areas.sort_by(f64::total_cmp);
    assert!(areas.len() >= 2, "{}", describe(&default));
    // A side between the smallest defect's and the next one's.
    let side_m = (areas[0] * areas[1]).sqrt().sqrt();
    assert!(side_m > default.min_defect_area_m2.sqrt(), "the floor must bind: {side_m} m");
    let params = CompareParams { min_defect_side_m: side_m, ..CompareParams::default() };
    let floored = compare(&pair.reference, &pair.current, &params).unwrap();
    assert_eq!(floored.min_defect_area_m2, side_m * side_m);
    assert_eq!(floored.threshold, default.threshold);
    assert!(floored.defects.iter().all(|d| d.area_m2 >= side_m * side_m), "{}", describe(&floored));
    // The smallest (the dent) is gone; the swung hammer (wider than the
    // side) and the removed arm (narrower, but nothing is left near it)
    // stay. The added box, 0.53 m wide and 0.42 m proud against a side of
    // about 0.65 m, goes too: narrower and shallower than the side (the
    // next test).
    let kinds: Vec<DefectKind> = floored.defects.iter().map(|d| d.kind).collect();
    assert_eq!(kinds, [DefectKind::Displaced, DefectKind::Missing], "{}", describe(&floored));

    let given = CompareParams { min_defect_side_m: side_m, min_defect_area_m2: Some(0.0), ..CompareParams::default() };
    let explicit = compare(&pair.reference, &pair.current, &given).unwrap();
    assert!(explicit.defects.len() >= areas.len(), "an explicit area overrides the side: {}", describe(&explicit));

    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        let params = CompareParams { min_defect_side_m: bad, ..CompareParams::default() };
        let error = compare(&pair.reference, &pair.current, &params).unwrap_err();
        assert!(error.to_string().contains("min_defect_side_m"), "{error}");
    }
}

/// A 1 × 1 m wall in the plane x = 0 sampled every 5 mm with 2 mm of
/// noise, and when `strip` is given (width, height, stand-off, metres) a
/// second layer that far in front of it, centred on the wall: the blurred
/// edge of a post in one model, or a bar in front of a wall.
fn wall_with_strip(strip: Option<(f64, f64, f64)>, seed: u64) -> PointCloud {
    let mut rng = crate::rng::SplitMix64::new(seed);
    let mut points = Vec::new();
    let mut sample = |x: f64, y: f64, z: f64| points.push(Point3::new(x, y, z) + rng.gaussian_vector(0.002));
    let spacing_m = 0.005;
    let steps = (1.0 / spacing_m) as usize;
    for i in 0..steps {
        for j in 0..steps {
            sample(0.0, i as f64 * spacing_m - 0.5, j as f64 * spacing_m);
        }
    }
    if let Some((width_m, height_m, off_m)) = strip {
        for i in 0..(width_m / spacing_m) as usize {
            for j in 0..(height_m / spacing_m) as usize {
                sample(off_m, i as f64 * spacing_m - width_m / 2.0, 0.5 - height_m / 2.0 + j as f64 * spacing_m);
            }
        }
    }
    PointCloud::new(points)
}

#[test]
fn a_strip_narrower_and_shallower_than_the_least_side_is_no_defect_but_a_wide_one_or_a_thin_part_gone_is() {
    // The least side of a stereo model's blur (1.5 matching windows).
    let params = CompareParams { min_defect_side_m: 0.05, ..CompareParams::default() };
    let current = wall_with_strip(None, 1);
    let defects_with = |strip: (f64, f64, f64)| {
        let reference = wall_with_strip(Some(strip), 2);
        let comparison = compare(&reference, &current, &params).unwrap();
        assert_eq!(comparison.min_defect_area_m2, 0.05 * 0.05);
        comparison
    };

    // A layer 2 cm proud over a strip 3.5 cm wide and 40 cm tall: more
    // than the least area, but a blurred edge's shape.
    let blur = defects_with((0.035, 0.4, 0.02));
    assert!(blur.defects.is_empty(), "{}", describe(&blur));
    let over = blur.reference.over_threshold.iter().filter(|&&o| o).count();
    assert!(over > 300, "the strip's points stand over the threshold: {over}");

    // The same depth 8 cm wide: a patch wider than the blur.
    let wide = defects_with((0.08, 0.4, 0.02));
    assert_eq!(wide.defects.len(), 1, "{}", describe(&wide));
    assert_eq!(wide.defects[0].kind, DefectKind::Missing);

    // The narrow strip 10 cm off the wall: a bar that is gone.
    let bar = defects_with((0.035, 0.4, 0.1));
    assert_eq!(bar.defects.len(), 1, "{}", describe(&bar));
    assert_eq!(bar.defects[0].kind, DefectKind::Missing);
    assert!(bar.defects[0].bounding_box.width_m() < 0.05, "{}", describe(&bar));
}
