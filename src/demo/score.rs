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
    fn two_defects_on_one_change_count_it_once_and_no_defects_miss_everything() {
        let changes = [change("tail", [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])];
        let twice = score(&[defect(1, [0.2, 0.5, 0.5]), defect(2, [0.8, 0.5, 0.5])], &changes, 0.0);
        assert_eq!((twice.found, twice.false_defects), (1, 0));
        let none = score(&[], &changes, 0.0);
        assert_eq!((none.found, none.false_defects, none.missed.len()), (0, 0, 1));
    }
}
