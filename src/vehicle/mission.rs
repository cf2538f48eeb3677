//! Missions: upload with verification, download, clear, start, pause,
//! resume from an item, and the progress stream.
//!
//! An upload is only trusted once read back: after the transfer the list is
//! downloaded and compared item by item in the units MAVLink carries
//! (integers for positions, float32 for the rest), so a corrupted, truncated
//! or silently altered mission is caught on the ground, not in the air.
//! ArduPilot rewrites item 0 (home) with its own home, so that item is not
//! compared there.
//!
//! Before MISSION_START the vehicle must have taken the new list up: PX4
//! denies a start until MISSION_CURRENT's `total` shows it, so the start
//! waits for that first.

use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionType};

use super::{Vehicle, VehicleError};
use crate::link::mission_transfer::{MissionClear, MissionDownload, MissionReady, MissionSetCurrent, MissionUpload};
use crate::link::modes::{Firmware, FlightMode};
use crate::mission::items::MissionItem;
use num_traits::FromPrimitive;

/// A mission item as MISSION_ITEM_INT carries it: latitude and longitude
/// in degrees × 10⁷ (rounded: 1.1 cm at the equator), everything else float32.
pub fn to_wire(
    item: &MissionItem,
    seq: u16,
    mission_type: MavMissionType,
) -> Result<MISSION_ITEM_INT_DATA, VehicleError> {
    let command = MavCmd::from_u16(item.command).ok_or_else(|| {
        VehicleError::Unsupported(format!("item {seq}: command {} is not in the MAVLink dialect", item.command))
    })?;
    let frame = MavFrame::from_u8(item.frame).ok_or_else(|| {
        VehicleError::Unsupported(format!("item {seq}: frame {} is not in the MAVLink dialect", item.frame))
    })?;
    let p = |i: usize| item.params[i] as f32;
    let (x, y) = if item.has_position() {
        ((item.params[4] * 1e7).round() as i32, (item.params[5] * 1e7).round() as i32)
    } else {
        // Non-positional items carry plain numbers in x and y (NaN → 0).
        (finite_or_zero(item.params[4]) as i32, finite_or_zero(item.params[5]) as i32)
    };
    Ok(MISSION_ITEM_INT_DATA {
        param1: p(0),
        param2: p(1),
        param3: p(2),
        param4: p(3),
        x,
        y,
        z: p(6),
        seq,
        command,
        target_system: 0,
        target_component: 0,
        frame,
        current: 0,
        autocontinue: u8::from(item.autocontinue),
        mission_type,
    })
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

/// Converts a whole list, numbering it from 0.
pub fn list_to_wire(
    items: &[MissionItem],
    mission_type: MavMissionType,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, VehicleError> {
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            let seq = u16::try_from(i).map_err(|_| {
                VehicleError::Unsupported(format!("{} items do not fit a MAVLink mission", items.len()))
            })?;
            to_wire(item, seq, mission_type)
        })
        .collect()
}

fn same_f32(a: f32, b: f32) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

/// Differences between what was sent and what the vehicle holds, one line
/// each (empty when equal). `skip_home` leaves item 0 out (ArduPilot
/// replaces it with its own home).
pub fn differences(
    sent: &[MISSION_ITEM_INT_DATA],
    read_back: &[MISSION_ITEM_INT_DATA],
    skip_home: bool,
) -> Vec<String> {
    let mut out = Vec::new();
    if sent.len() != read_back.len() {
        out.push(format!("{} items sent, {} read back", sent.len(), read_back.len()));
        return out;
    }
    for (i, (a, b)) in sent.iter().zip(read_back).enumerate() {
        if skip_home && i == 0 {
            continue;
        }
        let mut fields = Vec::new();
        if a.command != b.command {
            fields.push(format!("command {:?} ≠ {:?}", a.command, b.command));
        }
        if a.frame != b.frame {
            fields.push(format!("frame {:?} ≠ {:?}", a.frame, b.frame));
        }
        for (name, x, y) in [
            ("param1", a.param1, b.param1),
            ("param2", a.param2, b.param2),
            ("param3", a.param3, b.param3),
            ("param4", a.param4, b.param4),
            ("z", a.z, b.z),
        ] {
            if !same_f32(x, y) {
                fields.push(format!("{name} {x} ≠ {y}"));
            }
        }
        if (a.x, a.y) != (b.x, b.y) {
            fields.push(format!("x/y ({}, {}) ≠ ({}, {})", a.x, a.y, b.x, b.y));
        }
        if a.autocontinue != b.autocontinue {
            fields.push(format!("autocontinue {} ≠ {}", a.autocontinue, b.autocontinue));
        }
        if !fields.is_empty() {
            out.push(format!("item {i}: {}", fields.join(", ")));
        }
    }
    out
}

/// What an upload did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UploadReport {
    /// Items uploaded.
    pub items: usize,
    /// Seconds for the transfer itself.
    pub upload_s: f64,
    /// Seconds for the read-back and comparison.
    pub verify_s: f64,
}

impl Vehicle {
    /// Uploads a list of the given type, reads it back and compares every item.
    pub async fn upload_verified(
        &self,
        items: Vec<MISSION_ITEM_INT_DATA>,
        mission_type: MavMissionType,
    ) -> Result<UploadReport, VehicleError> {
        let started = std::time::Instant::now();
        let count = items.len();
        self.link().run(MissionUpload::new(self.target(), mission_type, items.clone(), self.config().transfer)).await?;
        let upload_s = started.elapsed().as_secs_f64();
        let started = std::time::Instant::now();
        let read_back = self.download(mission_type).await?;
        let skip_home =
            self.firmware() == Firmware::ArduPilot && mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION;
        let diffs = differences(&items, &read_back, skip_home);
        if !diffs.is_empty() {
            return Err(VehicleError::Verify(format!(
                "the {mission_type:?} list read back differs from the upload: {}",
                diffs.join("; ")
            )));
        }
        Ok(UploadReport { items: count, upload_s, verify_s: started.elapsed().as_secs_f64() })
    }

    /// Downloads a list of the given type.
    pub async fn download(&self, mission_type: MavMissionType) -> Result<Vec<MISSION_ITEM_INT_DATA>, VehicleError> {
        Ok(self.link().run(MissionDownload::new(self.target(), mission_type, self.config().transfer)).await?)
    }

    /// Clears a list of the given type.
    pub async fn clear(&self, mission_type: MavMissionType) -> Result<(), VehicleError> {
        self.link().run(MissionClear::new(self.target(), mission_type, self.config().transfer)).await?;
        Ok(())
    }

    /// Waits until the vehicle reports `expected_total` mission items
    /// (MISSION_CURRENT.total), i.e. it has taken the new mission up.
    pub async fn wait_mission_ready(&self, expected_total: u16) -> Result<(), VehicleError> {
        self.link().run(MissionReady::new(self.target(), expected_total, MissionReady::DEFAULT_TIMEOUT)).await?;
        Ok(())
    }

    /// Starts the uploaded mission of `total` items from its current item:
    /// waits for readiness, then MAV_CMD_MISSION_START (PX4) or AUTO mode
    /// (ArduPilot, which starts AUTO missions on the mode change once armed
    /// and airborne, or with MISSION_START on the ground).
    pub async fn start_mission(&self, total: u16) -> Result<(), VehicleError> {
        // ArduPilot keeps home as item 0 and leaves it out of `total`.
        let expected = match self.firmware() {
            Firmware::ArduPilot => total.saturating_sub(1),
            _ => total,
        };
        self.wait_mission_ready(expected).await?;
        self.command_long(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]).await?;
        Ok(())
    }

    /// Pauses the mission: holds position where it is.
    pub async fn pause_mission(&self) -> Result<(), VehicleError> {
        self.hold().await?;
        Ok(())
    }

    /// Resumes the mission from item `seq` (e.g. a capture to re-shoot, or
    /// the resume point after a battery swap).
    pub async fn resume_mission_from(&self, seq: u16) -> Result<(), VehicleError> {
        self.link().run(MissionSetCurrent::new(self.target(), seq, self.config().transfer)).await?;
        self.set_mode(FlightMode::Mission).await?;
        Ok(())
    }

    /// Waits until the mission reports item `seq` reached.
    pub async fn wait_item_reached(&self, seq: u16, timeout: Duration) -> Result<(), VehicleError> {
        self.wait_until(&format!("mission item {seq} reached"), timeout, |t, _| {
            t.mission.is_some_and(|m| m.last_reached_seq.is_some_and(|r| r >= seq))
        })
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::items::{cmd, frame};

    fn waypoint(lat: f64, lon: f64, alt: f64) -> MissionItem {
        MissionItem {
            command: cmd::NAV_WAYPOINT,
            frame: frame::GLOBAL_RELATIVE_ALT,
            params: [0.0, 1.0, 0.0, 90.0, lat, lon, alt],
            autocontinue: true,
        }
    }

    #[test]
    fn positions_go_on_the_wire_as_degrees_times_ten_million() {
        let wire =
            to_wire(&waypoint(47.397_742_1, 8.545_594_06, 30.0), 3, MavMissionType::MAV_MISSION_TYPE_MISSION).unwrap();
        assert_eq!((wire.x, wire.y, wire.seq), (473_977_421, 85_455_941, 3));
        assert_eq!(wire.command, MavCmd::MAV_CMD_NAV_WAYPOINT);
        assert_eq!(wire.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
        assert_eq!((wire.param4, wire.z), (90.0, 30.0));
    }

    #[test]
    fn a_command_outside_the_dialect_is_refused_naming_the_item() {
        let mut item = waypoint(0.0, 0.0, 10.0);
        item.command = 65_000;
        let err = to_wire(&item, 7, MavMissionType::MAV_MISSION_TYPE_MISSION).unwrap_err().to_string();
        assert!(err.contains("item 7") && err.contains("65000"), "{err}");
    }

    #[test]
    fn read_back_differences_name_the_item_and_field_and_nan_equals_nan() {
        let mut item = waypoint(1.0, 2.0, 3.0);
        item.params[0] = f64::NAN;
        let sent = list_to_wire(&[item, item], MavMissionType::MAV_MISSION_TYPE_MISSION).unwrap();
        assert!(differences(&sent, &sent, false).is_empty());
        let mut back = sent.clone();
        back[1].z = 4.0;
        assert_eq!(differences(&sent, &back, false), vec!["item 1: z 3 ≠ 4".to_string()]);
        back[0].x += 1;
        assert_eq!(differences(&sent, &back, true).len(), 1, "item 0 is skipped for ArduPilot");
        assert_eq!(differences(&sent, &back[..1], false), vec!["2 items sent, 1 read back".to_string()]);
    }
}
