//! `QGC WPL 110` waypoint text: a header line, then one tab-separated row
//! per item — `seq current frame command p1 p2 p3 p4 lat lon alt
//! autocontinue`. Row 0 is home (frame 0, altitude above mean sea level,
//! current = 1), as QGroundControl, Mission Planner and MAVProxy expect.

use crate::geo::LocalFrame;
use crate::mission::export::number;
use crate::mission::items::{cmd, frame, mission_items};
use crate::mission::planner::MissionPlan;

/// The `.waypoints` text of sortie `index`.
pub fn render(plan: &MissionPlan, index: usize) -> String {
    let local = LocalFrame::new(plan.spec.origin);
    let home = local.geodetic_from_enu(&nalgebra::Vector3::from(plan.home_enu_m));
    let mut text = String::from("QGC WPL 110\n");
    text.push_str(&format!(
        "0\t1\t{}\t{}\t0\t0\t0\t0\t{}\t{}\t{}\t1\n",
        frame::GLOBAL,
        cmd::NAV_WAYPOINT,
        number(home.lat_deg, 8),
        number(home.lon_deg, 8),
        number(home.alt_amsl_m, 3)
    ));
    for (i, item) in mission_items(plan, &plan.sorties[index]).iter().enumerate() {
        let p = item.params;
        let (lat, lon) =
            if item.has_position() { (number(p[4], 8), number(p[5], 8)) } else { (number(p[4], 6), number(p[5], 6)) };
        text.push_str(&format!(
            "{}\t0\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\n",
            i + 1,
            item.frame,
            item.command,
            number(p[0], 6),
            number(p[1], 6),
            number(p[2], 6),
            number(p[3], 6),
            lat,
            lon,
            number(p[6], 3),
            u8::from(item.autocontinue)
        ));
    }
    text
}
