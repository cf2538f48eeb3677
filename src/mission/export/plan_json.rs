//! `plan.json`: our own complete plan — spec hash, rings, every capture
//! with its camera pose, and every sortie with its path, figures and the
//! exact mission items — for the flight agent, the capture dataset and tests.

use nalgebra::Vector3;
use serde_json::{Value, json};

use crate::geo::LocalFrame;
use crate::mission::export::json_number;
use crate::mission::items::mission_items;
use crate::mission::planner::MissionPlan;

/// Version of the `plan.json` layout.
pub const SCHEMA_VERSION: u32 = 1;

/// The `plan.json` document; `spec_sha256` identifies the spec file.
pub fn render(plan: &MissionPlan, spec_sha256: &str) -> Value {
    let frame = LocalFrame::new(plan.spec.origin);
    let geodetic = |p: &[f64; 3]| {
        let g = frame.geodetic_from_enu(&Vector3::from(*p));
        json!({ "lat_deg": g.lat_deg, "lon_deg": g.lon_deg, "alt_amsl_m": g.alt_amsl_m })
    };
    let captures: Vec<Value> = plan
        .captures
        .iter()
        .map(|c| {
            let m = c.world_from_camera().to_homogeneous();
            json!({
                "index": c.index,
                "ring_id": c.ring_id,
                "position_enu_m": c.position_enu_m,
                "position": geodetic(&c.position_enu_m),
                "yaw_deg": c.yaw_deg,
                "gimbal_pitch_deg": c.gimbal_pitch_deg,
                // Rows of the 4×4 world_from_camera (OpenCV camera axes, local ENU).
                "world_from_camera": (0..4).map(|r| (0..4).map(|k| m[(r, k)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            })
        })
        .collect();
    let sorties: Vec<Value> = plan
        .sorties
        .iter()
        .map(|s| {
            json!({
                "index": s.index,
                "first_capture": s.first_capture,
                "capture_count": s.capture_count,
                "path_length_m": s.path_length_m,
                "flight_time_s": s.flight_time_s,
                "energy_wh": s.energy_wh,
                "waypoints": s.waypoints,
                "items": mission_items(plan, s).iter().map(|i| json!({
                    "command": i.command,
                    "frame": i.frame,
                    "params": i.params.iter().map(|&p| json_number(p)).collect::<Vec<_>>(),
                    "autocontinue": i.autocontinue,
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({
        "schema_version": SCHEMA_VERSION,
        "name": plan.spec.name,
        "planner": plan.planner,
        "autopilot": plan.spec.autopilot,
        "spec_sha256": spec_sha256,
        "world_origin": plan.spec.origin,
        "structure": { "shape": plan.spec.shape, "height_m": plan.spec.height_m, "clearance_m": plan.spec.clearance_m },
        "camera": plan.spec.camera,
        "target_gsd_cm_px": plan.spec.target_gsd_m_px * 100.0,
        "standoff_m": plan.spec.standoff_m,
        "home_enu_m": plan.home_enu_m,
        "home": geodetic(&plan.home_enu_m),
        "safety": plan.safety,
        "totals": {
            "captures": plan.captures.len(),
            "path_length_m": plan.path_length_m(),
            "flight_time_s": plan.flight_time_s(),
            "energy_wh": plan.energy_wh(),
            "sorties": plan.sorties.len(),
        },
        "rings": plan.rings,
        "captures": captures,
        "sorties": sorties,
    })
}
