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

#[cfg(test)]
mod export_tests {
    use crate::mission::items::mission_items;
    use crate::mission::planner::{plan, tests::mission};

    #[test]
    fn qgc_plan_has_the_fields_qgroundcontrol_requires() {
        let plan = plan(&mission("tower")).unwrap();
        let json = super::qgc_plan::render(&plan, 0);
        assert_eq!(json["fileType"], "Plan");
        assert_eq!(json["version"], 1);
        let m = &json["mission"];
        assert_eq!(m["version"], 2);
        assert_eq!(m["firmwareType"], 12);
        assert_eq!(m["vehicleType"], 2);
        let home = m["plannedHomePosition"].as_array().unwrap();
        assert_eq!(home.len(), 3);
        assert!((home[2].as_f64().unwrap() - 488.0).abs() < 1e-3, "home on the ground at the origin altitude");
        let items = m["items"].as_array().unwrap();
        assert_eq!(items.len(), mission_items(&plan, &plan.sorties[0]).len());
        for (seq, item) in items.iter().enumerate() {
            assert_eq!(item["type"], "SimpleItem");
            assert_eq!(item["doJumpId"], seq + 1);
            assert_eq!(item["params"].as_array().unwrap().len(), 7);
            assert_eq!(item.get("Altitude").is_some(), item["frame"] == 3);
        }
        assert_eq!(json["geoFence"]["version"], 2);
        assert_eq!(json["geoFence"]["circles"][0]["circle"]["radius"], 100.0);
        assert_eq!(json["geoFence"]["circles"][0]["inclusion"], true);
        assert_eq!(json["rallyPoints"]["version"], 2);
    }

    #[test]
    fn waypoints_file_has_home_at_row_zero_and_one_row_per_item() {
        let plan = plan(&mission("building")).unwrap();
        let text = super::wpl::render(&plan, 0);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "QGC WPL 110");
        let items = mission_items(&plan, &plan.sorties[0]);
        assert_eq!(lines.len(), items.len() + 2);
        let home: Vec<&str> = lines[1].split('\t').collect();
        assert_eq!(&home[..4], &["0", "1", "0", "16"]);
        assert!((home[10].parse::<f64>().unwrap() - 584.0).abs() < 1e-3);
        for (seq, line) in lines[1..].iter().enumerate() {
            let fields: Vec<&str> = line.split('\t').collect();
            assert_eq!(fields.len(), 12, "{line}");
            assert_eq!(fields[0], seq.to_string());
            assert!(fields[4..11].iter().all(|f| f.parse::<f64>().is_ok()), "{line}");
        }
    }

    #[test]
    fn geojson_uses_longitude_latitude_order_and_closed_rings() {
        let plan = plan(&mission("tower")).unwrap();
        let json = super::geojson::render(&plan);
        assert_eq!(json["type"], "FeatureCollection");
        let features = json["features"].as_array().unwrap();
        assert_eq!(features.iter().filter(|f| f["properties"]["kind"] == "capture").count(), plan.captures.len());
        let structure = &features[0]["geometry"]["coordinates"][0];
        let ring = structure.as_array().unwrap();
        assert_eq!(ring.first(), ring.last());
        let lon = ring[0][0].as_f64().unwrap();
        let lat = ring[0][1].as_f64().unwrap();
        assert!((lon - 8.545594).abs() < 1e-3 && (lat - 47.397742).abs() < 1e-3);
    }

    #[test]
    fn kml_has_a_placemark_per_capture_sortie_and_the_structure() {
        let plan = plan(&mission("chimney")).unwrap();
        let kml = super::kml::render(&plan);
        assert!(kml.starts_with("<?xml") && kml.trim_end().ends_with("</kml>"));
        assert_eq!(kml.matches("<Placemark>").count(), plan.captures.len() + plan.sorties.len() + 1);
        assert_eq!(kml.matches("<Placemark>").count(), kml.matches("</Placemark>").count());
    }

    #[test]
    fn plan_json_records_every_capture_pose_and_sortie() {
        let plan = plan(&mission("chimney")).unwrap();
        let json = super::plan_json::render(&plan, "abc");
        assert_eq!(json["schema_version"], 1);
        assert_eq!(json["captures"].as_array().unwrap().len(), plan.captures.len());
        assert_eq!(json["sorties"].as_array().unwrap().len(), plan.sorties.len());
        let m = &json["captures"][0]["world_from_camera"];
        assert_eq!(m[3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    }

    #[test]
    fn the_figure_is_an_svg_with_three_panels() {
        let plan = plan(&mission("lab-article")).unwrap();
        let (_, points) = crate::mission::coverage::analyse(&plan, 2_000);
        let svg = super::figure::render(&plan, &points).unwrap();
        assert!(
            svg.starts_with("<svg")
                && svg.contains("top view")
                && svg.contains("side view")
                && svg.contains("wall coverage")
        );
    }
}
