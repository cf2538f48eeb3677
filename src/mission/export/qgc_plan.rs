//! QGroundControl `.plan` export (the JSON that QGC's PlanMasterController
//! reads): fileType "Plan", version 1; mission version 2 with
//! plannedHomePosition and SimpleItems; geoFence version 2 (circle or
//! polygon inclusion fence, each version 1); rallyPoints version 2.
//! Unset parameters are `null`, as QGC writes NaN.

use serde_json::{Value, json};

use crate::geo::LocalFrame;
use crate::mission::export::json_number;
use crate::mission::items::{MissionItem, mission_items};
use crate::mission::planner::MissionPlan;
use crate::mission::spec::{Autopilot, Geofence};

/// MAV_AUTOPILOT_PX4.
const MAV_AUTOPILOT_PX4: u8 = 12;
/// MAV_AUTOPILOT_ARDUPILOTMEGA.
const MAV_AUTOPILOT_ARDUPILOTMEGA: u8 = 3;
/// MAV_TYPE_QUADROTOR.
const MAV_TYPE_QUADROTOR: u8 = 2;
/// QGC's AltitudeMode "Relative" (to home).
const ALTITUDE_MODE_RELATIVE: u8 = 1;

/// The `.plan` JSON of sortie `index`.
pub fn render(plan: &MissionPlan, index: usize) -> Value {
    let frame = LocalFrame::new(plan.spec.origin);
    let home = frame.geodetic_from_enu(&nalgebra::Vector3::from(plan.home_enu_m));
    let items: Vec<Value> = mission_items(plan, &plan.sorties[index])
        .iter()
        .enumerate()
        .map(|(seq, item)| simple_item(seq, item))
        .collect();
    json!({
        "fileType": "Plan",
        "groundStation": "twinspect",
        "version": 1,
        "mission": {
            "version": 2,
            "firmwareType": match plan.spec.autopilot {
                Autopilot::Px4 => MAV_AUTOPILOT_PX4,
                Autopilot::Ardupilot => MAV_AUTOPILOT_ARDUPILOTMEGA,
            },
            "vehicleType": MAV_TYPE_QUADROTOR,
            "cruiseSpeed": plan.spec.cruise_speed_m_s,
            "hoverSpeed": plan.spec.cruise_speed_m_s,
            "globalPlanAltitudeMode": ALTITUDE_MODE_RELATIVE,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, home.alt_amsl_m],
            "items": items,
        },
        "geoFence": geofence(plan),
        "rallyPoints": { "version": 2, "points": [] },
    })
}

fn simple_item(seq: usize, item: &MissionItem) -> Value {
    let mut value = json!({
        "type": "SimpleItem",
        "autoContinue": item.autocontinue,
        "command": item.command,
        "doJumpId": seq + 1,
        "frame": item.frame,
        "params": item.params.iter().map(|&p| json_number(p)).collect::<Vec<_>>(),
    });
    if item.has_position()
        && let Some(object) = value.as_object_mut()
    {
        object.insert("AltitudeMode".to_string(), json!(ALTITUDE_MODE_RELATIVE));
        object.insert("Altitude".to_string(), json_number(item.params[6]));
        object.insert("AMSLAltAboveTerrain".to_string(), Value::Null);
    }
    value
}

fn geofence(plan: &MissionPlan) -> Value {
    let origin = plan.spec.origin;
    match &plan.spec.geofence {
        Geofence::Circle { radius_m } => json!({
            "version": 2,
            "circles": [{
                "version": 1,
                "inclusion": true,
                "circle": { "center": [origin.lat_deg, origin.lon_deg], "radius": radius_m },
            }],
            "polygons": [],
        }),
        Geofence::Polygon { vertices_deg } => json!({
            "version": 2,
            "circles": [],
            "polygons": [{ "version": 1, "inclusion": true, "polygon": vertices_deg }],
        }),
    }
}
