//! Scoring an inspection's defects against the changes a simulator made:
//! which expected change each reported defect found, which defects found
//! none (false defects), and which changes no defect found.
//!
//! A defect finds a change when its centroid lies inside the change's
//! bounding box grown by a margin (the point-label tolerance: a
//! reconstruction puts surfaces that far off). The box of a change covers
//! both variants' changed parts, so a displaced part's defect, whose
//! centroid sits between where the part was and where it is, is inside it.
//! Where boxes overlap, the change whose box centre is nearest wins.

use nalgebra::Point3;
use serde::Serialize;

use crate::cloud::Aabb;
use crate::compare::defect::Defect;

/// A change the simulator made, as the scorer needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpectedChange {
    /// Its id (from the scene file).
    pub id: String,
    /// missing | added | displaced | deformed.
    pub kind: String,
    /// Bounds of the changed parts of both variants, world metres.
    pub bounds: Aabb,
}

/// One defect as scored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScoredDefect {
    /// The defect's id in the report.
    pub defect_id: usize,
    /// Its kind, as reported.
    pub kind: String,
    /// Its centroid, world metres.
    pub centroid_m: [f64; 3],
    /// Its largest extent (oriented box), metres.
    pub size_m: f64,
    /// Points in it (both clouds).
    pub points: usize,
    /// The change it found, if any.
    pub change_id: Option<String>,
}

/// The defects of one inspection against the expected changes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DefectScore {
    /// Changes the simulator made.
    pub expected: usize,
    /// Changes at least one defect found.
    pub found: usize,
    /// Defects that found no change.
    pub false_defects: usize,
    /// Ids of the changes no defect found.
    pub missed: Vec<String>,
    /// Every defect with what it found.
    pub defects: Vec<ScoredDefect>,
}

/// The point-level recall over the truth's changed points whose change is
/// of one size: how far the other variant's surface lies from the point's
/// foot on its changed part, between `from_m` and `to_m`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecallBand {
    /// The band's least change, metres.
    pub from_m: f64,
    /// Its greatest (infinite for the last band: the other variant has
    /// no surface near at all).
    #[serde(serialize_with = "finite_or_null")]
    pub to_m: f64,
    /// Changed points (both clouds) in it.
    pub points: usize,
    /// Of those, in a defect.
    pub found: usize,
    /// found / points (1 for an empty band, as [`crate::compare::metrics`] does).
    pub recall: f64,
}

fn finite_or_null<S: serde::Serializer>(value: &f64, serializer: S) -> Result<S::Ok, S::Error> {
    if value.is_finite() { serializer.serialize_f64(*value) } else { serializer.serialize_none() }
}

/// Point-level recall per band of true change size. `edges_m` are the
/// bands' lower edges, ascending (the last band is open above);
/// `band_of_point` holds each changed point's band (None for unchanged
/// points) and `found` whether the comparison put it in a defect.
pub fn recall_by_change_size(edges_m: &[f64], band_of_point: &[Option<usize>], found: &[bool]) -> Vec<RecallBand> {
    let mut counts = vec![(0usize, 0usize); edges_m.len()];
    for (band, &found) in band_of_point.iter().zip(found) {
        if let Some(b) = band.filter(|&b| b < counts.len()) {
            counts[b].0 += 1;
            counts[b].1 += usize::from(found);
        }
    }
    counts
        .iter()
        .enumerate()
        .map(|(b, &(points, found))| RecallBand {
            from_m: edges_m[b],
            to_m: edges_m.get(b + 1).copied().unwrap_or(f64::INFINITY),
            points,
            found,
            recall: if points == 0 { 1.0 } else { found as f64 / points as f64 },
        })
        .collect()
}

/// Scores `defects` against `changes` with a box margin of `margin_m`.
pub fn score(defects: &[Defect], changes: &[ExpectedChange], margin_m: f64) -> DefectScore {
    let scored: Vec<ScoredDefect> = defects
        .iter()
        .map(|d| ScoredDefect {
            defect_id: d.id,
            kind: d.kind.name().to_string(),
            centroid_m: d.centroid.coords.into(),
            size_m: 2.0 * d.bounding_box.half_extents_m.max(),
            points: d.point_count(),
            change_id: found_change(&d.centroid, changes, margin_m).map(|c| c.id.clone()),
        })
        .collect();
    let missed: Vec<String> = changes
        .iter()
        .filter(|c| !scored.iter().any(|d| d.change_id.as_deref() == Some(c.id.as_str())))
        .map(|c| c.id.clone())
        .collect();
    DefectScore {
        expected: changes.len(),
        found: changes.len() - missed.len(),
        false_defects: scored.iter().filter(|d| d.change_id.is_none()).count(),
        missed,
        defects: scored,
    }
}

fn found_change<'a>(
    centroid: &Point3<f64>,
    changes: &'a [ExpectedChange],
    margin_m: f64,
) -> Option<&'a ExpectedChange> {
    changes.iter().filter(|c| grown(&c.bounds, margin_m).contains(centroid)).min_by(|a, b| {
        let da = (a.bounds.centre() - centroid).norm();
        let db = (b.bounds.centre() - centroid).norm();
        da.total_cmp(&db)
    })
}

fn grown(bounds: &Aabb, margin_m: f64) -> Aabb {
    let margin = nalgebra::Vector3::repeat(margin_m.max(0.0));
    Aabb { min: bounds.min - margin, max: bounds.max + margin }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Vector3};

    use super::*;
    use crate::compare::defect::{DefectKind, OrientedBox};

    fn change(id: &str, min: [f64; 3], max: [f64; 3]) -> ExpectedChange {
        ExpectedChange { id: id.into(), kind: "missing".into(), bounds: Aabb { min: min.into(), max: max.into() } }
    }

    fn defect(id: usize, at: [f64; 3]) -> Defect {
        Defect {
            id,
            kind: DefectKind::Missing,
            centroid: at.into(),
            bounding_box: OrientedBox {
                center: at.into(),
                axes: Matrix3::identity(),
                half_extents_m: Vector3::new(0.2, 0.1, 0.05),
            },
            reference_points: vec![0, 1, 2],
            current_points: vec![],
            area_m2: 0.1,
            max_deviation_m: 0.3,
            mean_deviation_m: 0.2,
            displacement_m: None,
        }
    }

    #[test]
    fn a_defect_inside_a_change_box_finds_it_and_one_elsewhere_is_false() {
        let changes =
            [change("tail", [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]), change("ear", [5.0, 0.0, 0.0], [6.0, 1.0, 1.0])];
        let score = score(&[defect(1, [0.5, 0.5, 0.5]), defect(2, [3.0, 0.5, 0.5])], &changes, 0.05);
        assert_eq!((score.expected, score.found, score.false_defects), (2, 1, 1));
        assert_eq!(score.missed, vec!["ear".to_string()]);
        assert_eq!(score.defects[0].change_id.as_deref(), Some("tail"));
        assert_eq!(score.defects[1].change_id, None);
        assert!((score.defects[0].size_m - 0.4).abs() < 1e-12);
    }

    #[test]
    fn the_margin_lets_a_defect_just_outside_the_box_count_and_overlaps_go_to_the_nearest_centre() {
        let changes = [change("a", [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]), change("b", [0.8, 0.0, 0.0], [3.0, 1.0, 1.0])];
        let just_outside = score(&[defect(1, [-0.04, 0.5, 0.5])], &changes, 0.05);
        assert_eq!(just_outside.defects[0].change_id.as_deref(), Some("a"));
        let beyond = score(&[defect(1, [-0.06, 0.5, 0.5])], &changes, 0.05);
        assert_eq!(beyond.defects[0].change_id, None);
        let overlap = score(&[defect(1, [0.9, 0.5, 0.5])], &changes, 0.0);
        assert_eq!(overlap.defects[0].change_id.as_deref(), Some("a"));
    }

    #[test]
    fn recall_by_change_size_counts_each_changed_point_in_its_band_and_an_empty_band_scores_one() {
        let edges = [0.02, 0.04, 0.08];
        let bands = [Some(0), Some(0), Some(0), Some(0), Some(2), None, Some(2)];
        let found = [true, false, false, false, true, true, true];
        let by_size = recall_by_change_size(&edges, &bands, &found);
        let rows: Vec<(f64, usize, usize, f64)> =
            by_size.iter().map(|b| (b.from_m, b.points, b.found, b.recall)).collect();
        assert_eq!(rows, vec![(0.02, 4, 1, 0.25), (0.04, 0, 0, 1.0), (0.08, 2, 2, 1.0)]);
        assert_eq!((by_size[0].to_m, by_size[1].to_m), (0.04, 0.08));
        assert!(by_size[2].to_m.is_infinite());
        let json = serde_json::to_value(&by_size[2]).unwrap();
        assert!(json["to_m"].is_null(), "{json}");
    }

    #[test]
    fn two_defects_on_one_change_count_it_once_and_no_defects_miss_everything() {
        let changes = [change("tail", [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])];
        let twice = score(&[defect(1, [0.2, 0.5, 0.5]), defect(2, [0.8, 0.5, 0.5])], &changes, 0.0);
        assert_eq!((twice.found, twice.false_defects), (1, 0));
        let none = score(&[], &changes, 0.0);
        assert_eq!((none.found, none.false_defects, none.missed.len()), (0, 0, 1));
    }
}
