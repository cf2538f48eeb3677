//! The colours of a comparison, shared by `deviation.ply`, the PNG views and
//! the HTML viewer so all three show the same thing (the paper's scheme):
//! red = only in the current model, green = only in the reference,
//! grey → yellow = matched points by deviation relative to the threshold.

use crate::compare::{CloudComparison, DefectKind};

/// Changed points of the reference: material that is gone now.
pub const ONLY_IN_REFERENCE: [u8; 3] = [40, 180, 60];
/// Changed points of the current model: material that is new or moved.
pub const ONLY_IN_CURRENT: [u8; 3] = [220, 40, 40];
/// A matched point without deviation.
pub const MATCHED_NO_DEVIATION: [u8; 3] = [160, 160, 160];
/// A matched point whose deviation reaches the threshold.
pub const MATCHED_AT_THRESHOLD: [u8; 3] = [250, 210, 40];

/// The colour of a defect's box and label: darker than the points' colours
/// so it stands out over them.
pub fn defect_colour(kind: DefectKind) -> [u8; 3] {
    match kind {
        DefectKind::Missing => [0, 110, 40],
        DefectKind::Added => [150, 0, 30],
        DefectKind::Displaced => [120, 40, 180],
        DefectKind::Deformed => [20, 90, 200],
    }
}

/// Which cloud a point belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The stored reference.
    Reference,
    /// The current state.
    Current,
}

/// Grey (no deviation) to yellow (deviation at or beyond the threshold).
pub fn matched_colour(deviation_m: f64, threshold_m: f64) -> [u8; 3] {
    let t = if threshold_m > 0.0 { (deviation_m.abs() / threshold_m).clamp(0.0, 1.0) } else { 0.0 };
    let t = if t.is_nan() { 0.0 } else { t };
    let lerp = |k: usize| {
        let (a, b) = (f64::from(MATCHED_NO_DEVIATION[k]), f64::from(MATCHED_AT_THRESHOLD[k]));
        (a + (b - a) * t).round() as u8
    };
    [lerp(0), lerp(1), lerp(2)]
}

/// One colour per point of `result`, in input order.
pub fn point_colours(result: &CloudComparison, side: Side, threshold_m: f64) -> Vec<[u8; 3]> {
    let changed_colour = match side {
        Side::Reference => ONLY_IN_REFERENCE,
        Side::Current => ONLY_IN_CURRENT,
    };
    result
        .changed
        .iter()
        .zip(&result.deviation_m)
        .map(|(changed, deviation)| if *changed { changed_colour } else { matched_colour(*deviation, threshold_m) })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matched_points_fade_from_grey_to_yellow_at_the_threshold() {
        assert_eq!(matched_colour(0.0, 0.02), [160, 160, 160]);
        assert_eq!(matched_colour(0.01, 0.02), [205, 185, 100]);
        assert_eq!(matched_colour(0.02, 0.02), [250, 210, 40]);
        assert_eq!(matched_colour(-1.0, 0.02), [250, 210, 40]);
        assert_eq!(matched_colour(f64::NAN, 0.02), [160, 160, 160]);
    }
}
