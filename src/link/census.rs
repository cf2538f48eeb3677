//! A census of a recording: who sent which messages how often, the
//! vehicle's identity and mode, and the mission as uploaded and flown.
//!
//! Pure: it takes the records [`super::tlog`] read and never touches a file.
//! PX4's custom mode is decoded as main << 16 | sub << 24 (PX4
//! `px4_custom_mode.h`); other autopilots' modes are left as numbers.

use std::collections::BTreeMap;

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage};
use serde::Serialize;

use super::tlog::{Record, TlogStats};

/// How many of one message one sender sent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MessageCount {
    /// Sender's system id.
    pub system_id: u8,
    /// Sender's component id.
    pub component_id: u8,
    /// Message name (`UNKNOWN_<id>` outside our dialect).
    pub message: String,
    /// Number of records.
    pub count: u64,
    /// Count over the recording's duration, Hz (0 for a recording of one instant).
    pub rate_hz: f64,
}

/// The vehicle's first heartbeat (the first from an autopilot, i.e. not
/// `MAV_AUTOPILOT_INVALID` as ground stations and companions send).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VehicleHeartbeat {
    /// Sender's system id.
    pub system_id: u8,
    /// Sender's component id.
    pub component_id: u8,
    /// `MAV_AUTOPILOT_*` name.
    pub autopilot: String,
    /// `MAV_TYPE_*` name.
    pub vehicle_type: String,
    /// `MAV_MODE_FLAG` bits (128 = armed).
    pub base_mode: u8,
    /// Autopilot-specific mode.
    pub custom_mode: u32,
    /// PX4 mode name such as `AUTO.LOITER`; `None` for other autopilots or unknown modes.
    pub mode: Option<String>,
    /// `MAV_STATE_*` name.
    pub system_status: String,
    /// MAVLink version field of the heartbeat.
    pub mavlink_version: u8,
}

/// The first HOME_POSITION.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Home {
    /// Latitude, degrees WGS84.
    pub lat_deg: f64,
    /// Longitude, degrees WGS84.
    pub lon_deg: f64,
    /// Altitude, metres above mean sea level.
    pub alt_amsl_m: f64,
}

/// One uploaded mission item (MISSION_ITEM_INT), the first seen per sequence number.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct MissionItem {
    /// Sequence number.
    pub seq: u16,
    /// `MAV_CMD_*` name.
    pub command: String,
}

/// A mission sequence number and when it was reported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeqAt {
    /// Seconds since the first record.
    pub time_s: f64,
    /// Mission sequence number.
    pub seq: u16,
}

/// The census of one recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Census {
    /// What the reader found.
    pub stats: TlogStats,
    /// Seconds from the first to the last record.
    pub duration_s: f64,
    /// Per sender and message, ordered by system, component, name.
    pub messages: Vec<MessageCount>,
    /// The vehicle's first heartbeat.
    pub heartbeat: Option<VehicleHeartbeat>,
    /// The first HOME_POSITION.
    pub home: Option<Home>,
    /// Uploaded items, by sequence number.
    pub mission_items: Vec<MissionItem>,
    /// MISSION_CURRENT, each change of sequence number.
    pub mission_current: Vec<SeqAt>,
    /// MISSION_ITEM_REACHED, each change of sequence number (PX4 repeats them).
    pub items_reached: Vec<SeqAt>,
    /// Number of CAMERA_IMAGE_CAPTURED messages.
    pub camera_image_captured: u64,
    /// Number of CAMERA_TRIGGER messages.
    pub camera_trigger: u64,
}

/// PX4's mode name from its custom mode (main << 16 | sub << 24).
pub fn px4_mode_name(custom_mode: u32) -> Option<String> {
    let main = (custom_mode >> 16) & 0xFF;
    let sub = (custom_mode >> 24) & 0xFF;
    let main_name = match main {
        1 => "MANUAL",
        2 => "ALTCTL",
        3 => "POSCTL",
        4 => "AUTO",
        5 => "ACRO",
        6 => "OFFBOARD",
        7 => "STABILIZED",
        8 => "RATTITUDE",
        _ => return None,
    };
    if main != 4 {
        return Some(main_name.to_string());
    }
    let sub_name = match sub {
        1 => "READY",
        2 => "TAKEOFF",
        3 => "LOITER",
        4 => "MISSION",
        5 => "RTL",
        6 => "LAND",
        8 => "FOLLOW_TARGET",
        9 => "PRECLAND",
        _ => return None,
    };
    Some(format!("{main_name}.{sub_name}"))
}

/// Appends `seq` unless it repeats the last entry.
fn push_change(list: &mut Vec<SeqAt>, time_s: f64, seq: u16) {
    if list.last().is_none_or(|last| last.seq != seq) {
        list.push(SeqAt { time_s, seq });
    }
}

/// Takes the census of `records`.
pub fn census(records: &[Record], stats: TlogStats) -> Census {
    let start_us = records.first().map_or(0, |r| r.time_unix_us);
    let end_us = records.last().map_or(0, |r| r.time_unix_us);
    let duration_s = end_us.saturating_sub(start_us) as f64 * 1e-6;
    let since_start_s = |record: &Record| record.time_unix_us.saturating_sub(start_us) as f64 * 1e-6;

    let mut counts: BTreeMap<(u8, u8, String), u64> = BTreeMap::new();
    let mut heartbeat = None;
    let mut home = None;
    let mut items: BTreeMap<u16, String> = BTreeMap::new();
    let (mut mission_current, mut items_reached) = (Vec::new(), Vec::new());
    let (mut camera_image_captured, mut camera_trigger) = (0, 0);
    for record in records {
        *counts.entry((record.system_id, record.component_id, record.message_name())).or_default() += 1;
        let Some(message) = &record.message else { continue };
        match message {
            MavMessage::HEARTBEAT(hb) if heartbeat.is_none() && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID => {
                heartbeat = Some(VehicleHeartbeat {
                    system_id: record.system_id,
                    component_id: record.component_id,
                    autopilot: format!("{:?}", hb.autopilot),
                    vehicle_type: format!("{:?}", hb.mavtype),
                    base_mode: hb.base_mode.bits(),
                    custom_mode: hb.custom_mode,
                    mode: if hb.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4 {
                        px4_mode_name(hb.custom_mode)
                    } else {
                        None
                    },
                    system_status: format!("{:?}", hb.system_status),
                    mavlink_version: hb.mavlink_version,
                });
            }
            MavMessage::HOME_POSITION(h) if home.is_none() => {
                home = Some(Home {
                    lat_deg: f64::from(h.latitude) * 1e-7,
                    lon_deg: f64::from(h.longitude) * 1e-7,
                    alt_amsl_m: f64::from(h.altitude) * 1e-3,
                });
            }
            MavMessage::MISSION_ITEM_INT(item) => {
                items.entry(item.seq).or_insert_with(|| format!("{:?}", item.command));
            }
            MavMessage::MISSION_CURRENT(current) => {
                push_change(&mut mission_current, since_start_s(record), current.seq)
            }
            MavMessage::MISSION_ITEM_REACHED(reached) => {
                push_change(&mut items_reached, since_start_s(record), reached.seq);
            }
            MavMessage::CAMERA_IMAGE_CAPTURED(_) => camera_image_captured += 1,
            MavMessage::CAMERA_TRIGGER(_) => camera_trigger += 1,
            _ => {}
        }
    }
    let messages = counts
        .into_iter()
        .map(|((system_id, component_id, message), count)| MessageCount {
            system_id,
            component_id,
            message,
            count,
            rate_hz: if duration_s > 0.0 { count as f64 / duration_s } else { 0.0 },
        })
        .collect();
    Census {
        stats,
        duration_s,
        messages,
        heartbeat,
        home,
        mission_items: items.into_iter().map(|(seq, command)| MissionItem { seq, command }).collect(),
        mission_current,
        items_reached,
        camera_image_captured,
        camera_trigger,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_custom_modes_decode_to_their_names() {
        assert_eq!(px4_mode_name(50_593_792).as_deref(), Some("AUTO.LOITER"));
        assert_eq!(px4_mode_name(4 << 16 | 4 << 24).as_deref(), Some("AUTO.MISSION"));
        assert_eq!(px4_mode_name(4 << 16 | 5 << 24).as_deref(), Some("AUTO.RTL"));
        assert_eq!(px4_mode_name(4 << 16 | 6 << 24).as_deref(), Some("AUTO.LAND"));
        assert_eq!(px4_mode_name(0), None);
    }

    #[test]
    fn an_empty_recording_has_an_empty_census() {
        let census = census(&[], TlogStats::default());
        assert!(census.messages.is_empty() && census.heartbeat.is_none() && census.home.is_none());
        assert_eq!(census.duration_s, 0.0);
    }
}
