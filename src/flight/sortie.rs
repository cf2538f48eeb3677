//! The sortie to fly next and what the supervisor needs to follow it: the
//! mission items as uploaded (ArduPilot's home item included), which
//! mission sequence number shoots which planned capture, the rings' last
//! items, and the gimbal pitch the mission has commanded at each item.
//!
//! On a resumed inspection the sortie is the one holding the first capture
//! not yet stored, re-planned to start there (takeoff, transit, the rest of
//! the sortie, landing); captures stored by an earlier run that it passes
//! again are recognised by the dataset and not stored twice.

use std::collections::{BTreeMap, BTreeSet};

use crate::geo::{Geodetic, LocalFrame};
use crate::mission::energy::{self, Sortie};
use crate::mission::items::{MissionItem, cmd, frame, mission_items};
use crate::mission::path::{SafetyEnvelope, WaypointKind};
use crate::mission::planner::MissionPlan;
use crate::mission::spec::Autopilot;

use super::state::{RingPlan, SortiePlan};

/// One sortie ready to upload and follow.
#[derive(Debug, Clone)]
pub struct SortieMission {
    /// The sortie (its waypoints, length, time and energy).
    pub sortie: Sortie,
    /// The items, exactly as uploaded (sequence number = position).
    pub items: Vec<MissionItem>,
    /// What the state machine follows.
    pub plan: SortiePlan,
    /// Mission sequence number of each capture's camera item.
    pub capture_seq: BTreeMap<usize, u16>,
    /// Gimbal pitch commanded by the items before each sequence number
    /// (index = seq), degrees; 0 before the first gimbal item.
    pub pitch_before_seq_deg: Vec<f64>,
}

impl SortieMission {
    /// The pitch the mission has set when item `seq` is current.
    pub fn pitch_at_seq_deg(&self, seq: u16) -> f64 {
        self.pitch_before_seq_deg.get(usize::from(seq)).copied().unwrap_or(0.0)
    }
}

/// The next sortie for an inspection that has `stored` captures, or `None`
/// when every capture is stored. `home` is the vehicle's home (ArduPilot's
/// item 0).
pub fn next_sortie(
    plan: &MissionPlan,
    stored: &BTreeSet<usize>,
    home: Geodetic,
) -> Result<Option<SortieMission>, String> {
    let Some(first_missing) = plan.captures.iter().map(|c| c.index).find(|i| !stored.contains(i)) else {
        return Ok(None);
    };
    let Some(planned) =
        plan.sorties.iter().find(|s| (s.first_capture..s.first_capture + s.capture_count).contains(&first_missing))
    else {
        return Err(format!("capture {first_missing} belongs to no sortie of the plan"));
    };
    let sortie = if first_missing == planned.first_capture {
        planned.clone()
    } else {
        let frame = LocalFrame::new(plan.spec.origin);
        let envelope = SafetyEnvelope::new(&plan.spec, &plan.solid, &frame);
        let end = planned.first_capture + planned.capture_count;
        energy::sortie(plan, &envelope, first_missing..end, planned.index)
    };
    Ok(Some(follow(plan, sortie, home)))
}

/// The items of `sortie` and the bookkeeping to follow them.
pub fn follow(plan: &MissionPlan, sortie: Sortie, home: Geodetic) -> SortieMission {
    let mut items = Vec::new();
    if plan.spec.autopilot == Autopilot::Ardupilot {
        // ArduPilot's mission item 0 is home (AP_Mission overwrites it).
        items.push(MissionItem {
            command: cmd::NAV_WAYPOINT,
            frame: frame::GLOBAL,
            params: [0.0, 0.0, 0.0, 0.0, home.lat_deg, home.lon_deg, home.alt_amsl_m],
            autocontinue: true,
        });
    }
    items.extend(mission_items(plan, &sortie));
    // The sortie's capture waypoints in flight order: the k-th camera item
    // shoots the k-th of them.
    let shots: Vec<usize> = sortie
        .waypoints
        .iter()
        .filter_map(|w| match w.kind {
            WaypointKind::Capture { capture_index } => Some(capture_index),
            _ => None,
        })
        .collect();
    let mut capture_seq = BTreeMap::new();
    let mut pitch_before_seq_deg = Vec::with_capacity(items.len() + 1);
    let mut pitch_deg = 0.0;
    let mut next_shot = 0;
    for (seq, item) in items.iter().enumerate() {
        pitch_before_seq_deg.push(pitch_deg);
        match item.command {
            cmd::IMAGE_START_CAPTURE | cmd::DO_DIGICAM_CONTROL => {
                if let Some(&capture) = shots.get(next_shot) {
                    capture_seq.insert(capture, seq as u16);
                }
                next_shot += 1;
            }
            cmd::DO_GIMBAL_MANAGER_PITCHYAW | cmd::DO_MOUNT_CONTROL => pitch_deg = item.params[0],
            _ => {}
        }
    }
    pitch_before_seq_deg.push(pitch_deg);
    let mut rings: Vec<RingPlan> = Vec::new();
    for &capture in &shots {
        let ring_id = plan.captures[capture].ring_id;
        let seq = capture_seq.get(&capture).copied().unwrap_or(0);
        match rings.last_mut() {
            Some(ring) if ring.ring_id == ring_id => {
                ring.captures.push(capture);
                ring.last_seq = ring.last_seq.max(seq);
            }
            _ => rings.push(RingPlan { ring_id, captures: vec![capture], last_seq: seq }),
        }
    }
    let state_plan = SortiePlan { sortie: sortie.index, rings, total_items: items.len() as u16 };
    SortieMission { sortie, items, plan: state_plan, capture_seq, pitch_before_seq_deg }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::planner::{plan, tests::mission};

    #[test]
    fn every_capture_of_the_sortie_has_its_camera_item_and_rings_end_at_their_last_shot() {
        let plan = plan(&mission("tower")).unwrap();
        let home = plan.frame().geodetic_from_enu(&nalgebra::Vector3::from(plan.home_enu_m));
        let m = next_sortie(&plan, &BTreeSet::new(), home).unwrap().unwrap();
        let first = &plan.sorties[0];
        assert_eq!(m.capture_seq.len(), first.capture_count);
        for (capture, seq) in &m.capture_seq {
            let item = m.items[usize::from(*seq)];
            assert_eq!(item.command, cmd::IMAGE_START_CAPTURE);
            assert_eq!(item.params[3], (*capture + 1) as f64, "the item's sequence number names the capture");
            // The gimbal is at the capture's ring pitch when it shoots.
            assert_eq!(m.pitch_at_seq_deg(*seq), plan.captures[*capture].gimbal_pitch_deg);
        }
        for ring in &m.plan.rings {
            let last = *ring.captures.last().unwrap();
            assert_eq!(ring.last_seq, m.capture_seq[&last]);
        }
    }

    #[test]
    fn a_resumed_inspection_starts_at_the_first_capture_not_stored() {
        let plan = plan(&mission("tower")).unwrap();
        let home = plan.frame().geodetic_from_enu(&nalgebra::Vector3::from(plan.home_enu_m));
        let stored: BTreeSet<usize> = (0..10).collect();
        let m = next_sortie(&plan, &stored, home).unwrap().unwrap();
        assert_eq!(m.sortie.first_capture, 10);
        assert_eq!(m.items[0].command, cmd::NAV_TAKEOFF);
        assert_eq!(m.plan.captures().next(), Some(10));
        let all: BTreeSet<usize> = plan.captures.iter().map(|c| c.index).collect();
        assert!(next_sortie(&plan, &all, home).unwrap().is_none());
    }
}
