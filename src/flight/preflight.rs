//! Preflight: the checks a crew would make before handing the vehicle to
//! the agent, made against the vehicle itself — the right autopilot, a GNSS
//! fix and home, battery for the sortie plus its reserve, parameters as the
//! `firmware-config/` baseline has them, and the plan still valid from the
//! real home (launch point, home altitude, geofence).
//!
//! Each check's verdict is pure ([`judge`]) and tested without a vehicle;
//! [`run`] gathers the facts.

use std::time::Duration;

use nalgebra::{Vector2, Vector3};

use crate::geo::{Geodetic, LocalFrame};
use crate::link::modes::Firmware;
use crate::link::param_file::{ParamDiff, ParamFile};
use crate::mission::path::SafetyEnvelope;
use crate::mission::planner::MissionPlan;
use crate::mission::spec::Autopilot;
use crate::vehicle::Vehicle;

use super::sortie::SortieMission;

/// Farthest the vehicle's home may be from the plan's launch point, metres.
pub const MAX_LAUNCH_OFFSET_M: f64 = 5.0;
/// Largest difference of home altitude from the plan's: mission altitudes
/// are relative to home, so this error moves every ring.
pub const MAX_HOME_ALTITUDE_ERROR_M: f64 = 2.0;

/// What preflight decides on.
#[derive(Debug, Clone)]
pub struct PreflightFacts {
    /// The autopilot's firmware.
    pub firmware: Firmware,
    /// GNSS fix type (MAVLink GPS_FIX_TYPE number).
    pub gnss_fix_type: u8,
    /// Home.
    pub home: Option<Geodetic>,
    /// Battery remaining, percent.
    pub battery_pct: Option<f64>,
    /// Parameters that differ from the baseline (after applying it, if asked).
    pub param_diffs: Vec<ParamDiff>,
}

/// The verdict: notes to report, or the reasons to refuse.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Findings that do not stop the flight.
    pub notes: Vec<String>,
    /// Findings that do (empty: go).
    pub refusals: Vec<String>,
}

/// Judges the facts for flying `mission` of `plan`; `force` flies despite
/// safety-relevant parameter differences and an unknown battery level.
pub fn judge(plan: &MissionPlan, mission: &SortieMission, facts: &PreflightFacts, force: bool) -> Verdict {
    let spec = &plan.spec;
    let mut notes = Vec::new();
    let mut refusals = Vec::new();
    let wanted = match spec.autopilot {
        Autopilot::Px4 => Firmware::Px4,
        Autopilot::Ardupilot => Firmware::ArduPilot,
    };
    if facts.firmware != wanted {
        refusals.push(format!("the plan is for {:?} but the autopilot is {:?}", spec.autopilot, facts.firmware));
    }
    // GPS_FIX_TYPE_3D_FIX = 3; DGPS and RTK are higher.
    if facts.gnss_fix_type < 3 {
        refusals.push(format!("GNSS fix type {} (a 3D fix or better is needed)", facts.gnss_fix_type));
    }
    let needed_pct = (mission.sortie.energy_wh / spec.battery_wh + spec.reserve_fraction) * 100.0;
    match facts.battery_pct {
        Some(pct) if pct + 1e-9 < needed_pct => refusals.push(format!(
            "battery {pct:.0} %: sortie {} needs {:.1} Wh = {needed_pct:.0} % with its {:.0} % reserve",
            mission.sortie.index,
            mission.sortie.energy_wh,
            spec.reserve_fraction * 100.0
        )),
        Some(pct) => notes.push(format!("battery {pct:.0} % (sortie needs {needed_pct:.0} % with reserve)")),
        None if force => notes.push("battery level unknown; flying because of --force".to_string()),
        None => refusals.push("the autopilot reports no battery level".to_string()),
    }
    for d in &facts.param_diffs {
        let actual = d.actual.map(|a| a.to_string()).unwrap_or_else(|| "missing".to_string());
        let text = format!("parameter {} is {actual}, baseline {} (line {})", d.name, d.expected, d.line);
        if d.safety_relevant && !force {
            refusals.push(format!("{text}: safety-relevant (apply the baseline or fly with --force)"));
        } else {
            notes.push(text);
        }
    }
    match facts.home {
        None => refusals.push("the autopilot has no home position".to_string()),
        Some(home) => {
            let frame = LocalFrame::new(spec.origin);
            let home_enu = frame.enu_from_geodetic(&home);
            let planned = Vector3::from(plan.home_enu_m);
            let offset_m = (home_enu.xy() - planned.xy()).norm();
            if offset_m > MAX_LAUNCH_OFFSET_M {
                refusals.push(format!(
                    "home is {offset_m:.1} m from the plan's launch point (at most {MAX_LAUNCH_OFFSET_M} m): move the \
                     vehicle or set [launch] in the spec"
                ));
            }
            let altitude_error_m = home_enu.z - planned.z;
            if altitude_error_m.abs() > MAX_HOME_ALTITUDE_ERROR_M {
                refusals.push(format!(
                    "home altitude is {altitude_error_m:+.1} m from the plan's (at most ±{MAX_HOME_ALTITUDE_ERROR_M} \
                     m): every ring would fly at the wrong height"
                ));
            }
            let envelope = SafetyEnvelope::new(spec, &plan.solid, &frame);
            if !envelope.inside_fence(&Vector2::new(home_enu.x, home_enu.y)) {
                refusals.push("home is outside the geofence".to_string());
            }
        }
    }
    Verdict { notes, refusals }
}

/// Gathers the facts from the vehicle (waiting up to `wait` for GNSS and
/// home), applying the baseline first when `apply_baseline`.
pub async fn facts(
    vehicle: &Vehicle,
    baseline: Option<&ParamFile>,
    apply_baseline: bool,
    wait: Duration,
) -> Result<PreflightFacts, String> {
    // Missing GNSS or home is judged, not an error: wait, then take what is there.
    let _ = vehicle.wait_until("GNSS and home", wait, |t, _| t.home.is_some() && t.gnss.is_some()).await;
    let mut param_diffs = Vec::new();
    if let Some(baseline) = baseline {
        if apply_baseline {
            vehicle.apply_baseline(baseline).await.map_err(|e| format!("applying the parameter baseline: {e}"))?;
        }
        param_diffs = vehicle.diff_baseline(baseline).await.map_err(|e| format!("reading the parameters: {e}"))?.0;
    }
    let t = vehicle.telemetry().snapshot();
    Ok(PreflightFacts {
        firmware: vehicle.firmware(),
        gnss_fix_type: t.gnss.map(|g| g.fix_type as u8).unwrap_or(0),
        home: t.home.map(|h| Geodetic { lat_deg: h.lat_deg, lon_deg: h.lon_deg, alt_amsl_m: h.alt_amsl_m }),
        battery_pct: t.battery.and_then(|b| b.remaining_pct),
        param_diffs,
    })
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use super::*;
    use crate::flight::sortie::next_sortie;
    use crate::mission::planner::{plan, tests::mission};

    fn setup() -> (MissionPlan, SortieMission, PreflightFacts) {
        let plan = plan(&mission("tower")).unwrap();
        let home = plan.frame().geodetic_from_enu(&Vector3::from(plan.home_enu_m));
        let m = next_sortie(&plan, &BTreeSet::new(), home).unwrap().unwrap();
        let facts = PreflightFacts {
            firmware: Firmware::Px4,
            gnss_fix_type: 3,
            home: Some(home),
            battery_pct: Some(100.0),
            param_diffs: Vec::new(),
        };
        (plan, m, facts)
    }

    #[test]
    fn a_ready_vehicle_passes() {
        let (plan, m, facts) = setup();
        let v = judge(&plan, &m, &facts, false);
        assert!(v.refusals.is_empty(), "{v:?}");
    }

    #[test]
    fn too_little_battery_for_the_sortie_and_its_reserve_is_refused_with_the_figures() {
        let (plan, m, mut facts) = setup();
        facts.battery_pct = Some(20.0);
        let v = judge(&plan, &m, &facts, true);
        assert!(v.refusals.iter().any(|r| r.contains("battery 20 %") && r.contains("reserve")), "{v:?}");
    }

    #[test]
    fn a_home_far_from_the_launch_point_or_at_another_altitude_is_refused() {
        let (plan, m, mut facts) = setup();
        let frame = plan.frame();
        let launch = Vector3::from(plan.home_enu_m);
        facts.home = Some(frame.geodetic_from_enu(&(launch + Vector3::new(8.0, 0.0, 3.0))));
        let v = judge(&plan, &m, &facts, false);
        assert!(v.refusals.iter().any(|r| r.contains("launch point")), "{v:?}");
        assert!(v.refusals.iter().any(|r| r.contains("home altitude")), "{v:?}");
    }

    #[test]
    fn a_safety_relevant_parameter_difference_refuses_unless_forced() {
        let (plan, m, mut facts) = setup();
        facts.param_diffs = vec![ParamDiff {
            name: "COM_LOW_BAT_ACT".into(),
            line: 12,
            expected: 3.0,
            actual: Some(0.0),
            safety_relevant: true,
        }];
        assert!(judge(&plan, &m, &facts, false).refusals.iter().any(|r| r.contains("COM_LOW_BAT_ACT")));
        let forced = judge(&plan, &m, &facts, true);
        assert!(forced.refusals.is_empty() && forced.notes.iter().any(|n| n.contains("COM_LOW_BAT_ACT")));
    }

    #[test]
    fn the_wrong_autopilot_and_no_fix_are_refused() {
        let (plan, m, mut facts) = setup();
        facts.firmware = Firmware::ArduPilot;
        facts.gnss_fix_type = 1;
        let v = judge(&plan, &m, &facts, false);
        assert_eq!(v.refusals.len(), 2, "{v:?}");
    }
}
