//! Ground-station and report exports of a plan, rendered to bytes in memory
//! so the CLI can write them all or none.
//!
//! * [`qgc_plan`] — QGroundControl `.plan` (JSON; fileType "Plan", version 1,
//!   mission version 2, geoFence version 2, rallyPoints version 2).
//! * [`wpl`] — `QGC WPL 110` text, home at row 0.
//! * [`kml`] — KML preview for Google Earth and GIS tools.
//! * [`geojson`] — RFC 7946 GeoJSON preview.
//! * [`plan_json`] — our own full plan (`plan.json`).
//! * [`figure`] — `plan.svg`: top and side views with the coverage map.

pub mod figure;
pub mod geojson;
pub mod kml;
pub mod plan_json;
pub mod qgc_plan;
pub mod wpl;

/// Formats a number for text exports: at most `decimals` decimals, trailing
/// zeros removed, NaN as `NaN` (how QGroundControl and Mission Planner read
/// an unset parameter).
pub fn number(value: f64, decimals: usize) -> String {
    if value.is_nan() {
        return "NaN".to_string();
    }
    let text = format!("{value:.decimals$}");
    let text = if text.contains('.') { text.trim_end_matches('0').trim_end_matches('.').to_string() } else { text };
    if text == "-0" { "0".to_string() } else { text }
}

/// A JSON number, or `null` for NaN (as QGroundControl writes unset params).
pub fn json_number(value: f64) -> serde_json::Value {
    serde_json::Number::from_f64(value).map_or(serde_json::Value::Null, serde_json::Value::Number)
}

/// File name of sortie `index` (from 0) with `extension`: `mission.plan` for
/// the first, `mission-sortie-2.plan` for the second, and so on.
pub fn sortie_file_name(index: usize, extension: &str) -> String {
    if index == 0 { format!("mission.{extension}") } else { format!("mission-sortie-{}.{extension}", index + 1) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_lose_trailing_zeros_and_nan_reads_back_in_ground_stations() {
        assert_eq!(number(47.397742, 8), "47.397742");
        assert_eq!(number(2.0, 6), "2");
        assert_eq!(number(-0.0000001, 3), "0");
        assert_eq!(number(f64::NAN, 6), "NaN");
        assert_eq!(json_number(f64::NAN), serde_json::Value::Null);
    }
}
