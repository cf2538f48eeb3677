//! GeoJSON preview (RFC 7946: `[lon, lat, alt]`, closed counter-clockwise
//! rings): the structure footprint, the geofence, each sortie's path and the
//! capture points with their heading and gimbal pitch.

use nalgebra::{Vector2, Vector3};
use serde_json::{Value, json};

use crate::geo::LocalFrame;
use crate::mission::planner::MissionPlan;
use crate::mission::spec::Geofence;

/// The GeoJSON FeatureCollection of a plan.
pub fn render(plan: &MissionPlan) -> Value {
    let frame = LocalFrame::new(plan.spec.origin);
    let position = |p: &Vector3<f64>| {
        let g = frame.geodetic_from_enu(p);
        json!([g.lon_deg, g.lat_deg, g.alt_amsl_m])
    };
    let ring = |points: &[Vector2<f64>], z: f64| {
        let mut coordinates: Vec<Value> = points.iter().map(|p| position(&Vector3::new(p.x, p.y, z))).collect();
        if let Some(first) = coordinates.first().cloned() {
            coordinates.push(first);
        }
        coordinates
    };
    let mut features = vec![json!({
        "type": "Feature",
        "properties": { "kind": "structure", "name": plan.spec.name, "height_m": plan.solid.height_m },
        "geometry": { "type": "Polygon", "coordinates": [ring(&plan.solid.footprint.outline_m(72), 0.0)] },
    })];
    let fence: Vec<Vector2<f64>> = match (&plan.spec.geofence, plan.spec.geofence.polygon_en_m(&frame)) {
        (_, Some(polygon)) => polygon,
        (Geofence::Circle { radius_m }, None) => (0..72)
            .map(|k| {
                let angle = std::f64::consts::TAU * f64::from(k) / 72.0;
                Vector2::new(angle.cos(), angle.sin()) * *radius_m
            })
            .collect(),
        (Geofence::Polygon { .. }, None) => Vec::new(),
    };
    features.push(json!({
        "type": "Feature",
        "properties": { "kind": "geofence", "max_altitude_agl_m": plan.spec.max_altitude_agl_m },
        "geometry": { "type": "Polygon", "coordinates": [ring(&fence, 0.0)] },
    }));
    for sortie in &plan.sorties {
        features.push(json!({
            "type": "Feature",
            "properties": {
                "kind": "path",
                "sortie": sortie.index + 1,
                "captures": sortie.capture_count,
                "path_length_m": sortie.path_length_m,
                "flight_time_s": sortie.flight_time_s,
                "energy_wh": sortie.energy_wh,
            },
            "geometry": { "type": "LineString", "coordinates": sortie.waypoints.iter().map(|w| position(&w.position())).collect::<Vec<_>>() },
        }));
    }
    for capture in &plan.captures {
        features.push(json!({
            "type": "Feature",
            "properties": {
                "kind": "capture",
                "index": capture.index,
                "ring": capture.ring_id,
                "yaw_deg": capture.yaw_deg,
                "gimbal_pitch_deg": capture.gimbal_pitch_deg,
                "altitude_agl_m": capture.position_enu_m[2],
            },
            "geometry": { "type": "Point", "coordinates": position(&Vector3::from(capture.position_enu_m)) },
        }));
    }
    json!({ "type": "FeatureCollection", "features": features })
}
