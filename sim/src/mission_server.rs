//! The vehicle side of the MAVLink mission protocol, for the mission, fence
//! and rally lists: upload, download, clear and set-current, as an I/O-free
//! engine (`on_message` / `on_tick` with time as a parameter) that returns
//! the messages to send.
//!
//! PX4's behaviour, as its recordings in `shared/data/px4-sitl` show it:
//! * an upload asks for item 0 with the legacy MISSION_REQUEST and the rest
//!   with MISSION_REQUEST_INT, re-asking after a timeout, and gives up with
//!   MAV_MISSION_OPERATION_CANCELLED after 5 s (20 tries, as PX4);
//! * items in terrain or local frames are refused with
//!   MAV_MISSION_UNSUPPORTED_FRAME; NAV_LOITER_TURNS, CONDITION_YAW and
//!   DO_ORBIT with MAV_MISSION_UNSUPPORTED; positional commands in the
//!   mission frame, or do-commands in a global frame, likewise;
//! * the upload ACK does not make the mission flyable at once: the
//!   navigator takes it up a moment later, and only then does
//!   MISSION_CURRENT report the new total and MISSION_START succeed;
//! * feasibility (takeoff first, a fence that contains home) is judged
//!   after the ACK and reported as text; an infeasible mission stays stored
//!   but cannot start.
//!
//! ArduCopter: seq 0 is home (an uploaded item 0 is kept only as a
//! placeholder), every item is asked for with MISSION_REQUEST_INT, and
//! CONDITION_YAW and NAV_LOITER_TURNS are accepted.

// PX4 and ArduPilot still speak the deprecated MISSION_REQUEST, MISSION_ITEM
// and MISSION_SET_CURRENT, and accept DO_MOUNT_CONTROL; so must we.
#![allow(deprecated)]

use mavlink::dialects::ardupilotmega::{
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA,
    MavCmd, MavMessage, MavMissionResult, MavMissionType,
};

use crate::config::Flavour;

/// Simulated seconds before an unanswered request is repeated.
const REQUEST_TIMEOUT_S: f64 = 0.25;
/// Requests of one item before the upload is abandoned: PX4 re-requests
/// every 250 ms (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT) until its 5 s
/// protocol timeout (MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT), 20 tries.
const MAX_TRIES: u32 = 20;
/// Simulated seconds from the upload ACK until PX4's navigator takes up the mission.
const NAVIGATOR_DELAY_S: f64 = 0.4;

/// One of the three lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ListKind {
    /// The mission.
    Mission,
    /// The geofence.
    Fence,
    /// Rally points.
    Rally,
}

impl ListKind {
    fn of(t: MavMissionType) -> Option<Self> {
        match t {
            MavMissionType::MAV_MISSION_TYPE_MISSION => Some(ListKind::Mission),
            MavMissionType::MAV_MISSION_TYPE_FENCE => Some(ListKind::Fence),
            MavMissionType::MAV_MISSION_TYPE_RALLY => Some(ListKind::Rally),
            _ => None,
        }
    }

    fn wire(self) -> MavMissionType {
        match self {
            ListKind::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
            ListKind::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
            ListKind::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

#[derive(Debug, Clone)]
struct Upload {
    kind: ListKind,
    peer: (u8, u8),
    count: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    last_request_s: f64,
    tries: u32,
    early_acked: bool,
}

/// What changed for the vehicle after a message.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionEvent {
    /// A new mission was stored (not yet flyable: see [`MissionServer::mission_ready`]).
    MissionReplaced,
    /// The mission list was cleared.
    MissionCleared,
    /// The current item was set by the ground.
    CurrentSet(u16),
    /// The fence list changed.
    FenceChanged,
}

/// The engine.
#[derive(Debug, Clone)]
pub struct MissionServer {
    flavour: Flavour,
    own: (u8, u8),
    lists: [Vec<MISSION_ITEM_INT_DATA>; 3],
    upload: Option<Upload>,
    mission_id: u32,
    ready_at_s: Option<f64>,
    early_ack: bool,
    /// The list, peer and count of the last completed upload: a repeat of
    /// its last item means our ACK was lost, and is answered with the ACK
    /// again (PX4 since PR #9547).
    last_completed: Option<(ListKind, (u8, u8), u16)>,
}

/// Messages to send and what changed.
#[derive(Debug, Default)]
pub struct Reply {
    /// To send to the peer.
    pub messages: Vec<MavMessage>,
    /// For the vehicle.
    pub events: Vec<MissionEvent>,
}

impl MissionServer {
    /// An empty server for vehicle `(system, component)`.
    pub fn new(flavour: Flavour, own: (u8, u8), early_ack: bool) -> Self {
        MissionServer {
            flavour,
            own,
            lists: [Vec::new(), Vec::new(), Vec::new()],
            upload: None,
            mission_id: 0,
            ready_at_s: None,
            early_ack,
            last_completed: None,
        }
    }

    /// The stored mission.
    pub fn mission(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.lists[0]
    }

    /// The stored fence items.
    pub fn fence(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.lists[1]
    }

    /// Identifier of the stored mission (changes on every upload).
    pub fn mission_id(&self) -> u32 {
        self.mission_id
    }

    /// Whether the navigator has taken up the latest upload.
    pub fn mission_ready(&self, now_s: f64) -> bool {
        self.ready_at_s.is_some_and(|t| now_s >= t) && !self.lists[0].is_empty()
    }

    /// Whether an upload is in progress.
    pub fn uploading(&self) -> bool {
        self.upload.is_some()
    }

    /// Handles a mission-protocol message from `peer`; others are ignored.
    pub fn on_message(&mut self, now_s: f64, peer: (u8, u8), msg: &MavMessage) -> Reply {
        let mut reply = Reply::default();
        match msg {
            MavMessage::MISSION_COUNT(m) if m.target_system == self.own.0 => {
                let Some(kind) = ListKind::of(m.mission_type) else {
                    reply.messages.push(self.ack(peer, m.mission_type, MavMissionResult::MAV_MISSION_UNSUPPORTED));
                    return reply;
                };
                if m.count == 0 {
                    self.lists[kind.index()].clear();
                    self.after_store(now_s, kind, &mut reply);
                    reply.messages.push(self.ack(peer, kind.wire(), MavMissionResult::MAV_MISSION_ACCEPTED));
                    return reply;
                }
                self.upload = Some(Upload {
                    kind,
                    peer,
                    count: m.count,
                    items: Vec::with_capacity(usize::from(m.count)),
                    last_request_s: now_s,
                    tries: 1,
                    early_acked: false,
                });
                reply.messages.push(self.request(kind, peer, 0));
            }
            MavMessage::MISSION_ITEM_INT(item) if item.target_system == self.own.0 => {
                self.on_item(now_s, peer, item.clone(), &mut reply);
            }
            MavMessage::MISSION_ITEM(item) if item.target_system == self.own.0 => {
                // Legacy float item: same content, degrees as float.
                let converted = MISSION_ITEM_INT_DATA {
                    param1: item.param1,
                    param2: item.param2,
                    param3: item.param3,
                    param4: item.param4,
                    x: (f64::from(item.x) * 1e7).round() as i32,
                    y: (f64::from(item.y) * 1e7).round() as i32,
                    z: item.z,
                    seq: item.seq,
                    command: item.command,
                    target_system: item.target_system,
                    target_component: item.target_component,
                    frame: item.frame,
                    current: item.current,
                    autocontinue: item.autocontinue,
                    mission_type: item.mission_type,
                };
                self.on_item(now_s, peer, converted, &mut reply);
            }
            MavMessage::MISSION_REQUEST_LIST(m) if m.target_system == self.own.0 => {
                let Some(kind) = ListKind::of(m.mission_type) else {
                    reply.messages.push(self.ack(peer, m.mission_type, MavMissionResult::MAV_MISSION_UNSUPPORTED));
                    return reply;
                };
                reply.messages.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: self.lists[kind.index()].len() as u16,
                    target_system: peer.0,
                    target_component: peer.1,
                    mission_type: kind.wire(),
                    opaque_id: if kind == ListKind::Mission { self.mission_id } else { 0 },
                }));
            }
            MavMessage::MISSION_REQUEST_INT(m) if m.target_system == self.own.0 => {
                self.serve(peer, m.mission_type, m.seq, &mut reply);
            }
            MavMessage::MISSION_REQUEST(m) if m.target_system == self.own.0 => {
                self.serve(peer, m.mission_type, m.seq, &mut reply);
            }
            MavMessage::MISSION_CLEAR_ALL(m) if m.target_system == self.own.0 => {
                let kinds: Vec<ListKind> = match m.mission_type {
                    MavMissionType::MAV_MISSION_TYPE_ALL => vec![ListKind::Mission, ListKind::Fence, ListKind::Rally],
                    t => ListKind::of(t).into_iter().collect(),
                };
                for kind in kinds {
                    self.lists[kind.index()].clear();
                    self.after_store(now_s, kind, &mut reply);
                }
                reply.messages.push(self.ack(peer, m.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED));
            }
            MavMessage::MISSION_SET_CURRENT(m)
                if m.target_system == self.own.0 && usize::from(m.seq) < self.lists[0].len() =>
            {
                reply.events.push(MissionEvent::CurrentSet(m.seq));
            }
            _ => {}
        }
        reply
    }

    /// Repeats an unanswered request, or abandons the upload.
    pub fn on_tick(&mut self, now_s: f64) -> Reply {
        let mut reply = Reply::default();
        let Some(upload) = &mut self.upload else {
            return reply;
        };
        if now_s - upload.last_request_s < REQUEST_TIMEOUT_S {
            return reply;
        }
        if upload.tries >= MAX_TRIES {
            let (peer, kind) = (upload.peer, upload.kind);
            self.upload = None;
            reply.messages.push(self.ack(peer, kind.wire(), MavMissionResult::MAV_MISSION_OPERATION_CANCELLED));
            return reply;
        }
        upload.tries += 1;
        upload.last_request_s = now_s;
        let (kind, peer, seq) = (upload.kind, upload.peer, upload.items.len() as u16);
        reply.messages.push(self.request(kind, peer, seq));
        reply
    }

    fn on_item(&mut self, now_s: f64, peer: (u8, u8), item: MISSION_ITEM_INT_DATA, reply: &mut Reply) {
        let Some(upload) = &mut self.upload else {
            if let Some((kind, last_peer, count)) = self.last_completed
                && last_peer == peer
                && ListKind::of(item.mission_type) == Some(kind)
                && item.seq + 1 == count
            {
                reply.messages.push(self.ack(peer, kind.wire(), MavMissionResult::MAV_MISSION_ACCEPTED));
            }
            return;
        };
        if ListKind::of(item.mission_type) != Some(upload.kind) {
            return;
        }
        let expected = upload.items.len() as u16;
        if item.seq != expected {
            // A duplicate or an item from the future: ask again for the one we need.
            let (kind, peer) = (upload.kind, upload.peer);
            reply.messages.push(self.request(kind, peer, expected));
            return;
        }
        if let Err(result) = check_item(self.flavour, upload.kind, &item) {
            let kind = upload.kind;
            self.upload = None;
            reply.messages.push(self.ack(peer, kind.wire(), result));
            return;
        }
        upload.items.push(item);
        upload.tries = 1;
        upload.last_request_s = now_s;
        let done = upload.items.len() == usize::from(upload.count);
        let early = self.early_ack && !upload.early_acked && upload.items.len() + 1 == usize::from(upload.count);
        if early {
            upload.early_acked = true;
        }
        let (kind, next, count) = (upload.kind, upload.items.len() as u16, upload.count);
        if done {
            self.last_completed = Some((kind, peer, count));
            let items = self.upload.take().map(|u| u.items).unwrap_or_default();
            self.lists[kind.index()] = items;
            self.after_store(now_s, kind, reply);
            reply.messages.push(self.ack(peer, kind.wire(), MavMissionResult::MAV_MISSION_ACCEPTED));
        } else {
            if early {
                reply.messages.push(self.ack(peer, kind.wire(), MavMissionResult::MAV_MISSION_ACCEPTED));
            }
            reply.messages.push(self.request(kind, peer, next));
        }
    }

    fn after_store(&mut self, now_s: f64, kind: ListKind, reply: &mut Reply) {
        match kind {
            ListKind::Mission => {
                self.mission_id = self.mission_id.wrapping_add(1);
                if self.lists[0].is_empty() {
                    self.ready_at_s = None;
                    reply.events.push(MissionEvent::MissionCleared);
                } else {
                    self.ready_at_s = Some(now_s + NAVIGATOR_DELAY_S);
                    reply.events.push(MissionEvent::MissionReplaced);
                }
            }
            ListKind::Fence => reply.events.push(MissionEvent::FenceChanged),
            ListKind::Rally => {}
        }
    }

    fn serve(&self, peer: (u8, u8), mission_type: MavMissionType, seq: u16, reply: &mut Reply) {
        let Some(kind) = ListKind::of(mission_type) else {
            return;
        };
        match self.lists[kind.index()].get(usize::from(seq)) {
            Some(item) => {
                let mut item = item.clone();
                item.target_system = peer.0;
                item.target_component = peer.1;
                reply.messages.push(MavMessage::MISSION_ITEM_INT(item));
            }
            None => reply.messages.push(self.ack(peer, kind.wire(), MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)),
        }
    }

    fn request(&self, kind: ListKind, peer: (u8, u8), seq: u16) -> MavMessage {
        // PX4 asks for the first mission item with the legacy message.
        if self.flavour == Flavour::Px4 && kind == ListKind::Mission && seq == 0 {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: peer.0,
                target_component: peer.1,
                mission_type: kind.wire(),
            })
        } else {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: peer.0,
                target_component: peer.1,
                mission_type: kind.wire(),
            })
        }
    }

    fn ack(&self, peer: (u8, u8), mission_type: MavMissionType, result: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: peer.0,
            target_component: peer.1,
            mavtype: result,
            mission_type,
            opaque_id: if mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION { self.mission_id } else { 0 },
        })
    }
}

/// Frames by number (the `_INT` names are deprecated in the dialect).
mod frame {
    pub const GLOBAL: u8 = 0;
    pub const MISSION: u8 = 2;
    pub const GLOBAL_RELATIVE_ALT: u8 = 3;
    pub const GLOBAL_INT: u8 = 5;
    pub const GLOBAL_RELATIVE_ALT_INT: u8 = 6;
}

/// Whether a command carries a position.
pub fn is_positional(command: MavCmd) -> bool {
    use MavCmd::*;
    matches!(
        command,
        MAV_CMD_NAV_WAYPOINT
            | MAV_CMD_NAV_LOITER_UNLIM
            | MAV_CMD_NAV_LOITER_TIME
            | MAV_CMD_NAV_LOITER_TURNS
            | MAV_CMD_NAV_LAND
            | MAV_CMD_NAV_TAKEOFF
            | MAV_CMD_DO_SET_ROI_LOCATION
            | MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            | MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
            | MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
            | MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
            | MAV_CMD_NAV_RALLY_POINT
    )
}

fn check_item(flavour: Flavour, kind: ListKind, item: &MISSION_ITEM_INT_DATA) -> Result<(), MavMissionResult> {
    use MavCmd::*;
    let frame = item.frame as u8;
    let global = matches!(
        frame,
        frame::GLOBAL | frame::GLOBAL_RELATIVE_ALT | frame::GLOBAL_INT | frame::GLOBAL_RELATIVE_ALT_INT
    );
    if flavour == Flavour::Ardupilot {
        return if global || frame == frame::MISSION {
            Ok(())
        } else {
            Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME)
        };
    }
    if !global && frame != frame::MISSION {
        return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    }
    let allowed = match kind {
        ListKind::Mission => matches!(
            item.command,
            MAV_CMD_NAV_WAYPOINT
                | MAV_CMD_NAV_LOITER_UNLIM
                | MAV_CMD_NAV_LOITER_TIME
                | MAV_CMD_NAV_LAND
                | MAV_CMD_NAV_TAKEOFF
                | MAV_CMD_NAV_RETURN_TO_LAUNCH
                | MAV_CMD_NAV_DELAY
                | MAV_CMD_DO_JUMP
                | MAV_CMD_DO_CHANGE_SPEED
                | MAV_CMD_DO_SET_HOME
                | MAV_CMD_DO_SET_ROI_LOCATION
                | MAV_CMD_DO_SET_ROI_NONE
                | MAV_CMD_DO_DIGICAM_CONTROL
                | MAV_CMD_DO_SET_CAM_TRIGG_DIST
                | MAV_CMD_DO_MOUNT_CONTROL
                | MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
                | MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
                | MAV_CMD_IMAGE_START_CAPTURE
                | MAV_CMD_IMAGE_STOP_CAPTURE
                | MAV_CMD_VIDEO_START_CAPTURE
                | MAV_CMD_VIDEO_STOP_CAPTURE
                | MAV_CMD_CONDITION_DELAY
                | MAV_CMD_CONDITION_DISTANCE
                | MAV_CMD_SET_CAMERA_MODE
                | MAV_CMD_SET_CAMERA_ZOOM
                | MAV_CMD_SET_CAMERA_FOCUS
        ),
        ListKind::Fence => matches!(
            item.command,
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                | MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
                | MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                | MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
                | MAV_CMD_NAV_FENCE_RETURN_POINT
        ),
        ListKind::Rally => item.command == MAV_CMD_NAV_RALLY_POINT,
    };
    if !allowed {
        return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED);
    }
    let positional = is_positional(item.command) || item.command == MAV_CMD_NAV_RETURN_TO_LAUNCH && global;
    if positional != global && item.command != MAV_CMD_NAV_RETURN_TO_LAUNCH {
        // PX4 parses positional items only in global frames and the rest
        // only in the mission frame.
        return Err(if global {
            MavMissionResult::MAV_MISSION_UNSUPPORTED
        } else {
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{MISSION_REQUEST_LIST_DATA, MavFrame};

    const GCS: (u8, u8) = (255, 190);

    fn item(seq: u16, command: MavCmd, frame: MavFrame) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            seq,
            command,
            frame,
            target_system: 1,
            target_component: 1,
            x: 473_977_420,
            y: 85_455_940,
            z: 20.0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..MISSION_ITEM_INT_DATA::default()
        }
    }

    fn count(n: u16) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        })
    }

    fn requested_seq(msg: &MavMessage) -> Option<(u16, bool)> {
        match msg {
            MavMessage::MISSION_REQUEST(r) => Some((r.seq, true)),
            MavMessage::MISSION_REQUEST_INT(r) => Some((r.seq, false)),
            _ => None,
        }
    }

    fn ack_result(msg: &MavMessage) -> Option<MavMissionResult> {
        match msg {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        }
    }

    #[test]
    fn px4_asks_for_item_zero_with_the_legacy_request_and_the_rest_with_request_int() {
        let mut server = MissionServer::new(Flavour::Px4, (1, 1), false);
        let r = server.on_message(0.0, GCS, &count(3));
        assert_eq!(requested_seq(&r.messages[0]), Some((0, true)));
        let r = server.on_message(
            0.01,
            GCS,
            &MavMessage::MISSION_ITEM_INT(item(
                0,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            )),
        );
        assert_eq!(requested_seq(&r.messages[0]), Some((1, false)));
        server.on_message(
            0.02,
            GCS,
            &MavMessage::MISSION_ITEM_INT(item(
                1,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            )),
        );
        let r = server.on_message(
            0.03,
            GCS,
            &MavMessage::MISSION_ITEM_INT(item(2, MavCmd::MAV_CMD_NAV_LAND, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)),
        );
        assert_eq!(ack_result(&r.messages[0]), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert_eq!(r.events, vec![MissionEvent::MissionReplaced]);
        assert_eq!(server.mission().len(), 3);
        // Not flyable until the navigator has taken it up.
        assert!(!server.mission_ready(0.05));
        assert!(server.mission_ready(1.0));
    }

    #[test]
    fn unsupported_items_and_frames_are_refused_with_px4_result_codes() {
        let cases = [
            (
                MavCmd::MAV_CMD_NAV_LOITER_TURNS,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            ),
            (MavCmd::MAV_CMD_CONDITION_YAW, MavFrame::MAV_FRAME_MISSION, MavMissionResult::MAV_MISSION_UNSUPPORTED),
            (
                MavCmd::MAV_CMD_DO_ORBIT,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            ),
            (
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT,
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            ),
            (
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                MavFrame::MAV_FRAME_LOCAL_NED,
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            ),
        ];
        for (command, frame, expected) in cases {
            let mut server = MissionServer::new(Flavour::Px4, (1, 1), false);
            server.on_message(0.0, GCS, &count(1));
            let r = server.on_message(0.01, GCS, &MavMessage::MISSION_ITEM_INT(item(0, command, frame)));
            assert_eq!(ack_result(&r.messages[0]), Some(expected), "{command:?} in {frame:?}");
            assert!(server.mission().is_empty() && !server.uploading());
        }
    }

    #[test]
    fn ardupilot_accepts_condition_yaw() {
        let mut server = MissionServer::new(Flavour::Ardupilot, (1, 1), false);
        server.on_message(0.0, GCS, &count(1));
        let r = server.on_message(
            0.01,
            GCS,
            &MavMessage::MISSION_ITEM_INT(item(0, MavCmd::MAV_CMD_CONDITION_YAW, MavFrame::MAV_FRAME_MISSION)),
        );
        assert_eq!(ack_result(&r.messages[0]), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
    }

    #[test]
    fn a_duplicate_item_is_answered_by_asking_again_for_the_next_one() {
        let mut server = MissionServer::new(Flavour::Px4, (1, 1), false);
        server.on_message(0.0, GCS, &count(2));
        let first =
            MavMessage::MISSION_ITEM_INT(item(0, MavCmd::MAV_CMD_NAV_TAKEOFF, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT));
        server.on_message(0.01, GCS, &first);
        let r = server.on_message(0.02, GCS, &first);
        assert_eq!(requested_seq(&r.messages[0]), Some((1, false)));
    }

    #[test]
    fn a_repeated_last_item_after_completion_is_acked_again() {
        let mut server = MissionServer::new(Flavour::Px4, (1, 1), false);
        server.on_message(0.0, GCS, &count(1));
        let only =
            MavMessage::MISSION_ITEM_INT(item(0, MavCmd::MAV_CMD_NAV_TAKEOFF, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT));
        let done = server.on_message(0.01, GCS, &only);
        assert_eq!(ack_result(&done.messages[0]), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        // The ACK was lost; the ground station sends the last item again.
        let again = server.on_message(1.6, GCS, &only);
        assert_eq!(ack_result(&again.messages[0]), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert!(again.events.is_empty(), "the list is not stored twice");
    }

    #[test]
    fn an_unanswered_request_is_repeated_then_the_upload_is_cancelled() {
        let mut server = MissionServer::new(Flavour::Px4, (1, 1), false);
        server.on_message(0.0, GCS, &count(2));
        let mut repeats = 0;
        let mut cancelled = false;
        for step in 1..100 {
            let r = server.on_tick(f64::from(step) * 0.1);
            repeats += r.messages.iter().filter(|m| requested_seq(m).is_some()).count();
            cancelled |=
                r.messages.iter().any(|m| ack_result(m) == Some(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED));
        }
        assert_eq!(repeats, (MAX_TRIES - 1) as usize);
        assert!(cancelled && !server.uploading());
    }

    #[test]
    fn download_serves_every_item_and_a_bad_sequence_number_is_refused() {
        let mut server = MissionServer::new(Flavour::Px4, (1, 1), false);
        server.on_message(0.0, GCS, &count(1));
        server.on_message(
            0.0,
            GCS,
            &MavMessage::MISSION_ITEM_INT(item(
                0,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            )),
        );
        let r = server.on_message(
            1.0,
            GCS,
            &MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        );
        assert!(matches!(&r.messages[0], MavMessage::MISSION_COUNT(c) if c.count == 1));
        let ask = |seq| {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            })
        };
        let r = server.on_message(1.0, GCS, &ask(0));
        assert!(
            matches!(&r.messages[0], MavMessage::MISSION_ITEM_INT(i) if i.command == MavCmd::MAV_CMD_NAV_TAKEOFF && i.target_system == 255)
        );
        let r = server.on_message(1.0, GCS, &ask(5));
        assert_eq!(ack_result(&r.messages[0]), Some(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE));
    }

    #[test]
    fn the_early_ack_fault_acknowledges_one_item_before_the_end() {
        let mut server = MissionServer::new(Flavour::Px4, (1, 1), true);
        server.on_message(0.0, GCS, &count(3));
        server.on_message(
            0.0,
            GCS,
            &MavMessage::MISSION_ITEM_INT(item(
                0,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            )),
        );
        let r = server.on_message(
            0.0,
            GCS,
            &MavMessage::MISSION_ITEM_INT(item(
                1,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            )),
        );
        assert_eq!(ack_result(&r.messages[0]), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert_eq!(requested_seq(&r.messages[1]), Some((2, false)));
        assert!(server.uploading());
    }
}
