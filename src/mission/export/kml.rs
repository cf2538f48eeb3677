//! KML preview (OGC KML 2.2) for Google Earth and GIS tools: the structure
//! as an extruded polygon, each sortie's path, and the capture points, all
//! with absolute (mean sea level) altitudes.

use nalgebra::Vector3;

use crate::geo::LocalFrame;
use crate::mission::export::number;
use crate::mission::planner::MissionPlan;

/// The `.kml` document of a plan.
pub fn render(plan: &MissionPlan) -> String {
    let frame = LocalFrame::new(plan.spec.origin);
    let coordinate = |p: &Vector3<f64>| {
        let g = frame.geodetic_from_enu(p);
        format!("{},{},{}", number(g.lon_deg, 8), number(g.lat_deg, 8), number(g.alt_amsl_m, 2))
    };
    let mut out = String::new();
    out.push_str(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<Document>\n",
    );
    out.push_str(&format!("<name>{}</name>\n", escape(&plan.spec.name)));
    out.push_str("<Style id=\"structure\"><LineStyle><color>ff404040</color><width>2</width></LineStyle><PolyStyle><color>80808080</color></PolyStyle></Style>\n");
    out.push_str("<Style id=\"path\"><LineStyle><color>ffd07a1f</color><width>2</width></LineStyle></Style>\n");
    out.push_str("<Style id=\"capture\"><IconStyle><scale>0.4</scale><Icon><href>http://maps.google.com/mapfiles/kml/shapes/camera.png</href></Icon></IconStyle></Style>\n");

    let outline = plan.solid.footprint.outline_m(72);
    let mut ring: Vec<String> =
        outline.iter().map(|p| coordinate(&Vector3::new(p.x, p.y, plan.solid.height_m))).collect();
    if let Some(first) = ring.first().cloned() {
        ring.push(first);
    }
    out.push_str(&format!(
        "<Placemark><name>structure</name><styleUrl>#structure</styleUrl><Polygon><extrude>1</extrude><altitudeMode>absolute</altitudeMode><outerBoundaryIs><LinearRing><coordinates>{}</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>\n",
        ring.join(" ")
    ));
    for sortie in &plan.sorties {
        let coordinates: Vec<String> = sortie.waypoints.iter().map(|w| coordinate(&w.position())).collect();
        out.push_str(&format!(
            "<Placemark><name>sortie {}</name><description>{} captures, {:.0} m, {:.0} s, {:.1} Wh</description><styleUrl>#path</styleUrl><LineString><altitudeMode>absolute</altitudeMode><coordinates>{}</coordinates></LineString></Placemark>\n",
            sortie.index + 1,
            sortie.capture_count,
            sortie.path_length_m,
            sortie.flight_time_s,
            sortie.energy_wh,
            coordinates.join(" ")
        ));
    }
    out.push_str("<Folder><name>captures</name>\n");
    for capture in &plan.captures {
        out.push_str(&format!(
            "<Placemark><name>{}</name><description>ring {}, yaw {:.1}°, gimbal {:.1}°</description><styleUrl>#capture</styleUrl><Point><altitudeMode>absolute</altitudeMode><coordinates>{}</coordinates></Point></Placemark>\n",
            capture.index,
            capture.ring_id,
            capture.yaw_deg,
            capture.gimbal_pitch_deg,
            coordinate(&Vector3::from(capture.position_enu_m))
        ));
    }
    out.push_str("</Folder>\n</Document>\n</kml>\n");
    out
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
