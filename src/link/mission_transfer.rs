//! The MAVLink mission protocol (<https://mavlink.io/en/services/mission.html>),
//! ground side, as I/O-free [`Engine`]s: upload, download, clear and set
//! current for the mission, geofence and rally lists, and the readiness check
//! PX4 needs after an upload.
//!
//! ```text
//! MissionUpload                          MissionDownload
//!   us                 vehicle             us                      vehicle
//!   MISSION_COUNT n   ──▶                  MISSION_REQUEST_LIST   ──▶
//!                     ◀── REQUEST_INT 0                           ◀── MISSION_COUNT n
//!   MISSION_ITEM_INT 0 ──▶                 MISSION_REQUEST_INT 0  ──▶
//!        …                                                        ◀── MISSION_ITEM_INT 0
//!                     ◀── REQUEST_INT n-1       …
//!   MISSION_ITEM_INT n-1 ──▶               MISSION_ACK ACCEPTED   ──▶   (after item n-1)
//!                     ◀── MISSION_ACK ACCEPTED
//! ```
//!
//! Timeouts and retries ([`TransferConfig`], defaults from the protocol page):
//! every message that expects an answer is re-sent after `timeout` (1.5 s) up
//! to `retries` (5) times. The one exception is a pending item during a
//! download, where we are the receiver: it is re-requested after
//! `item_timeout` (250 ms) up to `item_retries` (20) times. The upload has no
//! 250 ms timer because there the vehicle is the receiver and re-requests on
//! its own schedule; we only step in when it has been silent for 1.5 s:
//! before the first request we re-send MISSION_COUNT (the count was lost),
//! later we re-send the last item we sent (our item or its next request was
//! lost, or — after the last item — its ACK was). Any answer resets the
//! retry count, so `retries` bounds silence, not the length of a transfer.
//! `item_retries` is 20 rather than 5 because a pending item needs a request
//! and an item to get through: at 20 % loss each way a try fails with
//! p = 0.36, five tries lose one item in about 450 and a 500-item mission
//! would usually fail, while 21 tries (about 5 s, the silence after which
//! PX4's own receiver gives up) lose one in 10⁹.
//!
//! Quirks handled:
//! * PX4 asks for item 0 of an upload with the deprecated MISSION_REQUEST;
//!   every request, legacy or not, is answered with MISSION_ITEM_INT (as the
//!   deprecation note of MISSION_REQUEST asks).
//! * Requests are answered by their `seq`, so duplicated, repeated and
//!   out-of-order requests are simply answered again; a request beyond the
//!   announced count is a protocol error.
//! * An ACCEPTED MISSION_ACK before every item has been sent at least once
//!   (a vehicle bug; our simulator can inject it) is an error: the vehicle
//!   cannot hold the whole list, whatever it says.
//! * PX4 answers a repeated last item, once its transfer has ended, by
//!   repeating its ACK ("the GCS did not receive the last ack"), which is
//!   what makes re-sending the last item recover a lost final ACK.
//! * PX4 answers every other stray item (a late duplicate from a finished
//!   upload) with MISSION_ACK MAV_MISSION_ERROR, and such an ACK can reach
//!   us during the next transfer, or before the ACCEPTED of the same one.
//!   So MAV_MISSION_ERROR, the generic result, does not end a transfer at
//!   once: it is held, dropped when the vehicle answers again, and reported
//!   as [`TransferError::Rejected`] only if the transfer then runs out of
//!   retries. Every specific result (UNSUPPORTED_FRAME, NO_SPACE,
//!   INVALID_SEQUENCE, OPERATION_CANCELLED, …) ends it at once.
//! * A download accepts the deprecated float MISSION_ITEM as well, converted
//!   to MISSION_ITEM_INT's encoding; duplicated and out-of-order items are
//!   ignored (the next request, or its repeat, asks for the right one).
//! * ArduPilot keeps home at seq 0 of the mission: an upload's item 0 is
//!   stored as a placeholder and a download returns home there. The engines
//!   move items as they are; interpreting seq 0 is the caller's business.
//! * The upload ACK does not make a PX4 mission flyable yet: its navigator
//!   takes it up a moment later and denies MISSION_START until then.
//!   [`MissionReady`] waits until MISSION_CURRENT reports the new total.
//!
//! Every engine reacts only to messages from its target and, where the
//! message carries one, of its `mission_type`, so fence, rally and mission
//! transfers never confuse each other. When an engine gives up on its own
//! (timeout, protocol error) it sends MISSION_ACK OPERATION_CANCELLED so the
//! vehicle stops waiting too.

// PX4 and ArduPilot still speak the deprecated MISSION_REQUEST, MISSION_ITEM
// and MISSION_SET_CURRENT, and the `*_INT` frame names are deprecated
// synonyms that vehicles still send; so must we.
#![allow(deprecated)]

use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    MISSION_ACK_DATA, MISSION_CLEAR_ALL_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA, MISSION_SET_CURRENT_DATA, MavFrame,
    MavMessage, MavMissionResult, MavMissionType,
};
use thiserror::Error;

use super::engine::{Component, Engine, Outbox, Poll};

/// Timeouts and retries of the mission protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TransferConfig {
    /// Wait for an answer to COUNT, REQUEST_LIST, CLEAR_ALL, SET_CURRENT, the
    /// next request of an upload or its final ACK (default 1.5 s).
    pub timeout: Duration,
    /// Re-sends after `timeout` before giving up (default 5; any answer resets the count).
    pub retries: u8,
    /// Wait for a requested item during a download (default 250 ms).
    pub item_timeout: Duration,
    /// Re-requests of one pending download item before giving up (default 20; see the module doc).
    pub item_retries: u8,
}

impl Default for TransferConfig {
    fn default() -> Self {
        Self {
            timeout: Duration::from_millis(1500),
            retries: 5,
            item_timeout: Duration::from_millis(250),
            item_retries: 20,
        }
    }
}

/// Which exchange failed, for error messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Operation {
    /// [`MissionUpload`].
    Upload,
    /// [`MissionDownload`].
    Download,
    /// [`MissionClear`].
    Clear,
    /// [`MissionSetCurrent`].
    SetCurrent,
}

impl std::fmt::Display for Operation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Operation::Upload => "upload",
            Operation::Download => "download",
            Operation::Clear => "clear",
            Operation::SetCurrent => "set-current",
        })
    }
}

/// What an engine was waiting for when it gave up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Awaited {
    /// The first MISSION_REQUEST(_INT) after MISSION_COUNT.
    FirstRequest,
    /// The request that follows item `after_seq`.
    NextRequest {
        /// The last item sent.
        after_seq: u16,
    },
    /// The MISSION_ACK after the last item.
    FinalAck,
    /// MISSION_COUNT after MISSION_REQUEST_LIST.
    Count,
    /// MISSION_ITEM_INT `seq` after MISSION_REQUEST_INT `seq`.
    Item {
        /// The item requested.
        seq: u16,
    },
    /// MISSION_ACK after MISSION_CLEAR_ALL.
    ClearAck,
    /// MISSION_CURRENT showing `seq` after MISSION_SET_CURRENT.
    Current {
        /// The item asked for.
        seq: u16,
    },
}

impl std::fmt::Display for Awaited {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Awaited::FirstRequest => write!(f, "MISSION_REQUEST_INT for item 0 after MISSION_COUNT"),
            Awaited::NextRequest { after_seq } => write!(f, "MISSION_REQUEST_INT after MISSION_ITEM_INT {after_seq}"),
            Awaited::FinalAck => write!(f, "MISSION_ACK after the last MISSION_ITEM_INT"),
            Awaited::Count => write!(f, "MISSION_COUNT after MISSION_REQUEST_LIST"),
            Awaited::Item { seq } => write!(f, "MISSION_ITEM_INT {seq} after MISSION_REQUEST_INT {seq}"),
            Awaited::ClearAck => write!(f, "MISSION_ACK after MISSION_CLEAR_ALL"),
            Awaited::Current { seq } => write!(f, "MISSION_CURRENT with seq {seq} after MISSION_SET_CURRENT"),
        }
    }
}

/// Why a mission transfer failed.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum TransferError {
    /// No answer after every try.
    #[error("mission {operation} ({mission_type:?}) with {target}: no {awaited} after {attempts} attempts")]
    Timeout {
        /// The exchange.
        operation: Operation,
        /// The list.
        mission_type: MavMissionType,
        /// The vehicle.
        target: Component,
        /// What never came.
        awaited: Awaited,
        /// Copies sent of the message that should have been answered.
        attempts: u8,
    },
    /// The vehicle ended the exchange with a MISSION_ACK other than ACCEPTED.
    #[error("mission {operation} ({mission_type:?}) rejected by {target} with MISSION_ACK {result:?}: {}", describe(*.result))]
    Rejected {
        /// The exchange.
        operation: Operation,
        /// The list.
        mission_type: MavMissionType,
        /// The vehicle.
        target: Component,
        /// MISSION_ACK.type.
        result: MavMissionResult,
    },
    /// ACCEPTED before every item had been sent.
    #[error(
        "mission upload ({mission_type:?}) to {target}: MISSION_ACK MAV_MISSION_ACCEPTED after only {sent} of {count} items were sent"
    )]
    EarlyAck {
        /// The list.
        mission_type: MavMissionType,
        /// The vehicle.
        target: Component,
        /// Distinct items sent at least once.
        sent: u16,
        /// Items announced in MISSION_COUNT.
        count: u16,
    },
    /// The vehicle asked for an item the upload does not have.
    #[error(
        "mission upload ({mission_type:?}) to {target}: MISSION_REQUEST for item {seq}, but MISSION_COUNT announced {count} items"
    )]
    RequestOutOfRange {
        /// The list.
        mission_type: MavMissionType,
        /// The vehicle.
        target: Component,
        /// The requested seq.
        seq: u16,
        /// Items announced.
        count: u16,
    },
    /// More items than MISSION_COUNT.count can announce.
    #[error("mission upload ({mission_type:?}): {count} items, but MISSION_COUNT.count holds at most 65535")]
    TooManyItems {
        /// The list.
        mission_type: MavMissionType,
        /// Items given.
        count: usize,
    },
    /// The vehicle's list changed length during a download.
    #[error(
        "mission download ({mission_type:?}) from {target}: MISSION_COUNT changed from {first} to {second} mid-transfer"
    )]
    CountChanged {
        /// The list.
        mission_type: MavMissionType,
        /// The vehicle.
        target: Component,
        /// The count first announced.
        first: u16,
        /// The count announced later.
        second: u16,
    },
    /// MAV_MISSION_TYPE_ALL names no single list.
    #[error(
        "mission {operation}: {mission_type:?} is not one list; upload and download take MISSION, FENCE or RALLY (ALL is only for MISSION_CLEAR_ALL)"
    )]
    NotOneList {
        /// The exchange.
        operation: Operation,
        /// The type given.
        mission_type: MavMissionType,
    },
    /// MISSION_CURRENT never reported the uploaded total.
    #[error(
        "mission on {target} not ready: MISSION_CURRENT.total was {} for {waited_ms} ms, expected {expected_total}",
        total_text(*.last_total)
    )]
    NotReady {
        /// The vehicle.
        target: Component,
        /// The total waited for.
        expected_total: u16,
        /// The last total seen, if any MISSION_CURRENT came.
        last_total: Option<u16>,
        /// How long we waited.
        waited_ms: u128,
    },
}

/// What each MAV_MISSION_RESULT means, for error messages.
pub fn describe(result: MavMissionResult) -> &'static str {
    match result {
        MavMissionResult::MAV_MISSION_ACCEPTED => "accepted",
        MavMissionResult::MAV_MISSION_ERROR => "generic error",
        MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME => "coordinate frame of an item not supported",
        MavMissionResult::MAV_MISSION_UNSUPPORTED => "command of an item not supported",
        MavMissionResult::MAV_MISSION_NO_SPACE => "the list does not fit in the vehicle's storage",
        MavMissionResult::MAV_MISSION_INVALID => "an item's parameter is invalid",
        MavMissionResult::MAV_MISSION_INVALID_PARAM1 => "param1 of an item is invalid",
        MavMissionResult::MAV_MISSION_INVALID_PARAM2 => "param2 of an item is invalid",
        MavMissionResult::MAV_MISSION_INVALID_PARAM3 => "param3 of an item is invalid",
        MavMissionResult::MAV_MISSION_INVALID_PARAM4 => "param4 of an item is invalid",
        MavMissionResult::MAV_MISSION_INVALID_PARAM5_X => "x (param5, latitude) of an item is invalid",
        MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y => "y (param6, longitude) of an item is invalid",
        MavMissionResult::MAV_MISSION_INVALID_PARAM7 => "z (param7, altitude) of an item is invalid",
        MavMissionResult::MAV_MISSION_INVALID_SEQUENCE => "item received out of sequence or not in the list",
        MavMissionResult::MAV_MISSION_DENIED => "not accepting mission commands now",
        MavMissionResult::MAV_MISSION_OPERATION_CANCELLED => "the vehicle cancelled the transfer",
    }
}

fn total_text(total: Option<u16>) -> String {
    match total {
        None => "never reported".to_owned(),
        Some(u16::MAX) => "65535 (no mission)".to_owned(),
        Some(t) => t.to_string(),
    }
}

/// A successful upload.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UploadAck {
    /// The vehicle's identifier of the stored list (MISSION_ACK.opaque_id;
    /// 0 when it does not report one). PX4 reports the same value later in
    /// MISSION_CURRENT.mission_id / fence_id / rally_points_id.
    pub opaque_id: u32,
}

/// The message an engine waits on an answer to: when this copy times out,
/// and how many copies went out.
#[derive(Clone, Copy, Debug)]
struct Wait {
    deadline: Instant,
    attempts: u8,
}

impl Wait {
    fn first(now: Instant, timeout: Duration) -> Self {
        Self { deadline: now + timeout, attempts: 1 }
    }

    fn again(self, now: Instant, timeout: Duration) -> Self {
        Self { deadline: now + timeout, attempts: self.attempts.saturating_add(1) }
    }
}

/// Where an engine stands: running, decided (not yet reported), or spent.
#[derive(Debug)]
enum Outcome<T> {
    Running,
    Decided(Result<T, TransferError>),
    Reported,
}

impl<T> Outcome<T> {
    fn running(&self) -> bool {
        matches!(self, Outcome::Running)
    }

    fn decide(&mut self, result: Result<T, TransferError>) {
        if self.running() {
            *self = Outcome::Decided(result);
        }
    }

    /// The poll answer once decided: `Ready` once, then `Pending` with no deadline.
    fn report(&mut self) -> Option<Poll<T, TransferError>> {
        match std::mem::replace(self, Outcome::Reported) {
            Outcome::Running => {
                *self = Outcome::Running;
                None
            }
            Outcome::Decided(result) => Some(Poll::Ready(result)),
            Outcome::Reported => Some(Poll::Pending { wake_at: None }),
        }
    }
}

/// `Pending` until the current wait's deadline.
fn pending<T>(wait: Option<Wait>) -> Poll<T, TransferError> {
    Poll::Pending { wake_at: wait.map(|w| w.deadline) }
}

/// What a send-and-wait-for-one-answer exchange does at `now`.
enum Resend {
    /// Send (the first time, or again after a timeout).
    Send,
    /// Every attempt timed out.
    GiveUp {
        /// Attempts made.
        attempts: u8,
    },
    /// Keep waiting.
    Wait,
}

/// The retry rule of [`MissionClear`] and [`MissionSetCurrent`]: send at the
/// first poll, re-send after each `timeout`, give up after `retries` re-sends.
fn resend_step(wait: &mut Option<Wait>, now: Instant, config: &TransferConfig) -> Resend {
    match *wait {
        None => {
            *wait = Some(Wait::first(now, config.timeout));
            Resend::Send
        }
        Some(w) if now >= w.deadline && w.attempts > config.retries => Resend::GiveUp { attempts: w.attempts },
        Some(w) if now >= w.deadline => {
            *wait = Some(w.again(now, config.timeout));
            Resend::Send
        }
        Some(_) => Resend::Wait,
    }
}

fn is_one_list(mission_type: MavMissionType) -> bool {
    mission_type != MavMissionType::MAV_MISSION_TYPE_ALL
}

fn ack(target: Component, mission_type: MavMissionType, result: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: target.system_id,
        target_component: target.component_id,
        mavtype: result,
        mission_type,
        opaque_id: 0,
    })
}

fn cancel(target: Component, mission_type: MavMissionType) -> MavMessage {
    ack(target, mission_type, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED)
}

/// How MISSION_ITEM_INT scales `x`/`y` in `frame`: degrees × 10⁷ in global
/// frames, metres × 10⁴ in local ones, unscaled parameters otherwise.
fn int_scale(frame: MavFrame) -> f64 {
    use MavFrame::*;
    match frame {
        MAV_FRAME_GLOBAL
        | MAV_FRAME_GLOBAL_RELATIVE_ALT
        | MAV_FRAME_GLOBAL_INT
        | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        | MAV_FRAME_GLOBAL_TERRAIN_ALT
        | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => 1e7,
        MAV_FRAME_LOCAL_NED
        | MAV_FRAME_LOCAL_ENU
        | MAV_FRAME_LOCAL_OFFSET_NED
        | MAV_FRAME_BODY_NED
        | MAV_FRAME_BODY_OFFSET_NED
        | MAV_FRAME_BODY_FRD
        | MAV_FRAME_LOCAL_FRD
        | MAV_FRAME_LOCAL_FLU => 1e4,
        MAV_FRAME_MISSION
        | MAV_FRAME_RESERVED_13
        | MAV_FRAME_RESERVED_14
        | MAV_FRAME_RESERVED_15
        | MAV_FRAME_RESERVED_16
        | MAV_FRAME_RESERVED_17
        | MAV_FRAME_RESERVED_18
        | MAV_FRAME_RESERVED_19 => 1.0,
    }
}

/// A deprecated float MISSION_ITEM in MISSION_ITEM_INT's encoding.
pub fn item_int_from_legacy(item: &MISSION_ITEM_DATA) -> MISSION_ITEM_INT_DATA {
    let scale = int_scale(item.frame);
    // `as` saturates out-of-range values and maps NaN to 0: a corrupt
    // coordinate stays visibly wrong instead of panicking.
    let scaled = |v: f32| (f64::from(v) * scale).round() as i32;
    MISSION_ITEM_INT_DATA {
        param1: item.param1,
        param2: item.param2,
        param3: item.param3,
        param4: item.param4,
        x: scaled(item.x),
        y: scaled(item.y),
        z: item.z,
        seq: item.seq,
        command: item.command,
        target_system: item.target_system,
        target_component: item.target_component,
        frame: item.frame,
        current: item.current,
        autocontinue: item.autocontinue,
        mission_type: item.mission_type,
    }
}

fn from_target(target: Component, from: Component) -> bool {
    from.is_addressed_by(target.system_id, target.component_id)
}

/// Uploads one list (see the module doc for the sequence and quirks).
#[derive(Debug)]
pub struct MissionUpload {
    target: Component,
    mission_type: MavMissionType,
    items: Vec<MISSION_ITEM_INT_DATA>,
    config: TransferConfig,
    /// Which items went out at least once, and how many distinct ones.
    sent: Vec<bool>,
    sent_distinct: u16,
    last_sent: Option<u16>,
    /// A MAV_MISSION_ERROR not yet explained away (see the module doc).
    held_error: Option<MavMissionResult>,
    wait: Option<Wait>,
    outcome: Outcome<UploadAck>,
}

impl MissionUpload {
    /// An upload of `items` (their `seq`, targets and `mission_type` are
    /// filled in when sent); an empty list replaces the vehicle's list with
    /// nothing. Nothing is sent before the first [`Engine::poll`].
    pub fn new(
        target: Component,
        mission_type: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
        config: TransferConfig,
    ) -> Self {
        let sent = vec![false; items.len()];
        Self {
            target,
            mission_type,
            items,
            config,
            sent,
            sent_distinct: 0,
            last_sent: None,
            held_error: None,
            wait: None,
            outcome: Outcome::Running,
        }
    }

    /// Distinct items sent at least once so far (progress for a driver).
    pub fn items_sent(&self) -> u16 {
        self.sent_distinct
    }

    /// Items in the upload, as announced (checked to fit a u16 at the first poll).
    fn count(&self) -> u16 {
        u16::try_from(self.items.len()).unwrap_or(u16::MAX)
    }

    fn send_count(&self, out: &mut Outbox) {
        out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.count(),
            target_system: self.target.system_id,
            target_component: self.target.component_id,
            mission_type: self.mission_type,
            opaque_id: 0,
        }));
    }

    fn send_item(&mut self, seq: u16, out: &mut Outbox) {
        let index = usize::from(seq);
        let Some(item) = self.items.get(index) else {
            return;
        };
        out.push(MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            seq,
            target_system: self.target.system_id,
            target_component: self.target.component_id,
            mission_type: self.mission_type,
            ..item.clone()
        }));
        if !self.sent[index] {
            self.sent[index] = true;
            self.sent_distinct += 1;
        }
        self.last_sent = Some(seq);
    }

    fn fail(&mut self, error: TransferError, out: &mut Outbox) {
        out.push(cancel(self.target, self.mission_type));
        self.outcome.decide(Err(error));
    }

    fn on_request(&mut self, seq: u16, now: Instant, out: &mut Outbox) {
        let count = self.count();
        if seq >= count {
            let (mission_type, target) = (self.mission_type, self.target);
            self.fail(TransferError::RequestOutOfRange { mission_type, target, seq, count }, out);
            return;
        }
        // Duplicates and repeats are answered too: the vehicle asks again
        // only when it did not get the item.
        self.send_item(seq, out);
        self.held_error = None;
        self.wait = Some(Wait::first(now, self.config.timeout));
    }

    fn on_ack(&mut self, ack: &MISSION_ACK_DATA, out: &mut Outbox) {
        let (mission_type, target) = (self.mission_type, self.target);
        match ack.mavtype {
            MavMissionResult::MAV_MISSION_ACCEPTED if self.sent_distinct == self.count() => {
                self.outcome.decide(Ok(UploadAck { opaque_id: ack.opaque_id }));
            }
            MavMissionResult::MAV_MISSION_ACCEPTED => {
                let (sent, count) = (self.sent_distinct, self.count());
                self.fail(TransferError::EarlyAck { mission_type, target, sent, count }, out);
            }
            MavMissionResult::MAV_MISSION_ERROR => self.held_error = Some(ack.mavtype),
            result => {
                let operation = Operation::Upload;
                self.outcome.decide(Err(TransferError::Rejected { operation, mission_type, target, result }));
            }
        }
    }

    fn awaited(&self) -> Awaited {
        match self.last_sent {
            None => Awaited::FirstRequest,
            Some(_) if self.sent_distinct == self.count() => Awaited::FinalAck,
            Some(after_seq) => Awaited::NextRequest { after_seq },
        }
    }
}

impl Engine for MissionUpload {
    type Output = UploadAck;
    type Error = TransferError;

    fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant, out: &mut Outbox) {
        if self.wait.is_none() || !self.outcome.running() || !from_target(self.target, from) {
            return;
        }
        match message {
            MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == self.mission_type => {
                self.on_request(r.seq, now, out)
            }
            MavMessage::MISSION_REQUEST(r) if r.mission_type == self.mission_type => self.on_request(r.seq, now, out),
            MavMessage::MISSION_ACK(a) if a.mission_type == self.mission_type => self.on_ack(a, out),
            _ => {}
        }
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<UploadAck, TransferError> {
        if let Some(poll) = self.outcome.report() {
            return poll;
        }
        let mission_type = self.mission_type;
        match self.wait {
            None if !is_one_list(mission_type) => {
                self.outcome.decide(Err(TransferError::NotOneList { operation: Operation::Upload, mission_type }));
            }
            None if self.items.len() > usize::from(u16::MAX) => {
                self.outcome.decide(Err(TransferError::TooManyItems { mission_type, count: self.items.len() }));
            }
            None => {
                self.send_count(out);
                self.wait = Some(Wait::first(now, self.config.timeout));
            }
            Some(wait) if now >= wait.deadline => {
                if wait.attempts > self.config.retries {
                    let (target, awaited, attempts) = (self.target, self.awaited(), wait.attempts);
                    let operation = Operation::Upload;
                    let error = match self.held_error {
                        Some(result) => TransferError::Rejected { operation, mission_type, target, result },
                        None => TransferError::Timeout { operation, mission_type, target, awaited, attempts },
                    };
                    self.fail(error, out);
                } else {
                    match self.last_sent {
                        None => self.send_count(out),
                        Some(seq) => self.send_item(seq, out),
                    }
                    self.wait = Some(wait.again(now, self.config.timeout));
                }
            }
            Some(_) => {}
        }
        self.outcome.report().unwrap_or_else(|| pending(self.wait))
    }
}

/// Downloads one list (see the module doc for the sequence and quirks).
#[derive(Debug)]
pub struct MissionDownload {
    target: Component,
    mission_type: MavMissionType,
    config: TransferConfig,
    count: Option<u16>,
    items: Vec<MISSION_ITEM_INT_DATA>,
    /// A MAV_MISSION_ERROR not yet explained away (see the module doc).
    held_error: Option<MavMissionResult>,
    wait: Option<Wait>,
    outcome: Outcome<Vec<MISSION_ITEM_INT_DATA>>,
}

impl MissionDownload {
    /// A download of the target's `mission_type` list; nothing is sent
    /// before the first [`Engine::poll`]. Items come back as the vehicle
    /// sent them (targets addressed to us).
    pub fn new(target: Component, mission_type: MavMissionType, config: TransferConfig) -> Self {
        Self {
            target,
            mission_type,
            config,
            count: None,
            items: Vec::new(),
            held_error: None,
            wait: None,
            outcome: Outcome::Running,
        }
    }

    /// Items received so far and the count the vehicle announced (progress for a driver).
    pub fn progress(&self) -> (usize, Option<u16>) {
        (self.items.len(), self.count)
    }

    fn send_request_list(&self, out: &mut Outbox) {
        out.push(MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.target.system_id,
            target_component: self.target.component_id,
            mission_type: self.mission_type,
        }));
    }

    fn next_seq(&self) -> u16 {
        u16::try_from(self.items.len()).unwrap_or(u16::MAX)
    }

    fn send_request(&self, out: &mut Outbox) {
        out.push(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: self.next_seq(),
            target_system: self.target.system_id,
            target_component: self.target.component_id,
            mission_type: self.mission_type,
        }));
    }

    /// Sends the final ACK or asks for the next item.
    fn advance(&mut self, count: u16, now: Instant, out: &mut Outbox) {
        self.held_error = None;
        if self.items.len() == usize::from(count) {
            out.push(ack(self.target, self.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED));
            self.outcome.decide(Ok(std::mem::take(&mut self.items)));
        } else {
            self.send_request(out);
            self.wait = Some(Wait::first(now, self.config.item_timeout));
        }
    }

    fn on_count(&mut self, count: u16, now: Instant, out: &mut Outbox) {
        match self.count {
            None => {
                self.count = Some(count);
                self.advance(count, now, out);
            }
            // A duplicate, or the answer to a REQUEST_LIST we re-sent.
            Some(first) if first == count => {}
            Some(first) => {
                out.push(cancel(self.target, self.mission_type));
                let (mission_type, target) = (self.mission_type, self.target);
                self.outcome.decide(Err(TransferError::CountChanged { mission_type, target, first, second: count }));
            }
        }
    }

    fn on_item(&mut self, item: MISSION_ITEM_INT_DATA, now: Instant, out: &mut Outbox) {
        let Some(count) = self.count else {
            return;
        };
        // Only the item we asked for counts: earlier ones are duplicates,
        // later ones cannot be stored before the gap is filled.
        if item.seq != self.next_seq() {
            return;
        }
        self.items.push(item);
        self.advance(count, now, out);
    }
}

impl Engine for MissionDownload {
    type Output = Vec<MISSION_ITEM_INT_DATA>;
    type Error = TransferError;

    fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant, out: &mut Outbox) {
        if self.wait.is_none() || !self.outcome.running() || !from_target(self.target, from) {
            return;
        }
        match message {
            MavMessage::MISSION_COUNT(c) if c.mission_type == self.mission_type => self.on_count(c.count, now, out),
            MavMessage::MISSION_ITEM_INT(i) if i.mission_type == self.mission_type => self.on_item(i.clone(), now, out),
            MavMessage::MISSION_ITEM(i) if i.mission_type == self.mission_type => {
                self.on_item(item_int_from_legacy(i), now, out);
            }
            MavMessage::MISSION_ACK(a) if a.mission_type == self.mission_type => match a.mavtype {
                // Means nothing to a download (a stale one from an earlier upload).
                MavMissionResult::MAV_MISSION_ACCEPTED => {}
                MavMissionResult::MAV_MISSION_ERROR => self.held_error = Some(a.mavtype),
                result => {
                    let (mission_type, target, operation) = (self.mission_type, self.target, Operation::Download);
                    self.outcome.decide(Err(TransferError::Rejected { operation, mission_type, target, result }));
                }
            },
            _ => {}
        }
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<Vec<MISSION_ITEM_INT_DATA>, TransferError> {
        if let Some(poll) = self.outcome.report() {
            return poll;
        }
        let mission_type = self.mission_type;
        match self.wait {
            None if !is_one_list(mission_type) => {
                self.outcome.decide(Err(TransferError::NotOneList { operation: Operation::Download, mission_type }));
            }
            None => {
                self.send_request_list(out);
                self.wait = Some(Wait::first(now, self.config.timeout));
            }
            Some(wait) if now >= wait.deadline => {
                let (limit, timeout, awaited) = match self.count {
                    None => (self.config.retries, self.config.timeout, Awaited::Count),
                    Some(_) => {
                        (self.config.item_retries, self.config.item_timeout, Awaited::Item { seq: self.next_seq() })
                    }
                };
                if wait.attempts > limit {
                    out.push(cancel(self.target, mission_type));
                    let (target, attempts, operation) = (self.target, wait.attempts, Operation::Download);
                    self.outcome.decide(Err(match self.held_error {
                        Some(result) => TransferError::Rejected { operation, mission_type, target, result },
                        None => TransferError::Timeout { operation, mission_type, target, awaited, attempts },
                    }));
                } else {
                    match self.count {
                        None => self.send_request_list(out),
                        Some(_) => self.send_request(out),
                    }
                    self.wait = Some(wait.again(now, timeout));
                }
            }
            Some(_) => {}
        }
        self.outcome.report().unwrap_or_else(|| pending(self.wait))
    }
}

/// Clears one list, or all three with MAV_MISSION_TYPE_ALL: MISSION_CLEAR_ALL,
/// answered by MISSION_ACK; re-sent on timeout (clearing twice is harmless).
#[derive(Debug)]
pub struct MissionClear {
    target: Component,
    mission_type: MavMissionType,
    config: TransferConfig,
    wait: Option<Wait>,
    outcome: Outcome<()>,
}

impl MissionClear {
    /// A clear of `mission_type` on `target`; nothing is sent before the first poll.
    pub fn new(target: Component, mission_type: MavMissionType, config: TransferConfig) -> Self {
        Self { target, mission_type, config, wait: None, outcome: Outcome::Running }
    }

    fn send(&self, out: &mut Outbox) {
        out.push(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: self.target.system_id,
            target_component: self.target.component_id,
            mission_type: self.mission_type,
        }));
    }
}

impl Engine for MissionClear {
    type Output = ();
    type Error = TransferError;

    fn on_message(&mut self, from: Component, message: &MavMessage, _now: Instant, _out: &mut Outbox) {
        if self.wait.is_none() || !self.outcome.running() || !from_target(self.target, from) {
            return;
        }
        let MavMessage::MISSION_ACK(a) = message else {
            return;
        };
        // A clear of all lists may be acknowledged per list or for ALL.
        if a.mission_type != self.mission_type && is_one_list(self.mission_type) {
            return;
        }
        let (mission_type, target) = (self.mission_type, self.target);
        self.outcome.decide(match a.mavtype {
            MavMissionResult::MAV_MISSION_ACCEPTED => Ok(()),
            result => Err(TransferError::Rejected { operation: Operation::Clear, mission_type, target, result }),
        });
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<(), TransferError> {
        if let Some(poll) = self.outcome.report() {
            return poll;
        }
        match resend_step(&mut self.wait, now, &self.config) {
            Resend::Send => self.send(out),
            Resend::GiveUp { attempts } => {
                let (mission_type, target) = (self.mission_type, self.target);
                let (operation, awaited) = (Operation::Clear, Awaited::ClearAck);
                self.outcome.decide(Err(TransferError::Timeout { operation, mission_type, target, awaited, attempts }));
            }
            Resend::Wait => {}
        }
        self.outcome.report().unwrap_or_else(|| pending(self.wait))
    }
}

/// Makes mission item `seq` the current one: MISSION_SET_CURRENT, confirmed
/// when MISSION_CURRENT shows `seq` (neither PX4 nor ArduPilot acknowledges
/// the message otherwise; PX4 answers a seq beyond the list only with a
/// STATUSTEXT, which ends here as a timeout). Re-sent on timeout.
#[derive(Debug)]
pub struct MissionSetCurrent {
    target: Component,
    seq: u16,
    config: TransferConfig,
    wait: Option<Wait>,
    outcome: Outcome<()>,
}

impl MissionSetCurrent {
    /// Set-current of item `seq` on `target`; nothing is sent before the first poll.
    pub fn new(target: Component, seq: u16, config: TransferConfig) -> Self {
        Self { target, seq, config, wait: None, outcome: Outcome::Running }
    }

    fn send(&self, out: &mut Outbox) {
        out.push(MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
            seq: self.seq,
            target_system: self.target.system_id,
            target_component: self.target.component_id,
        }));
    }
}

impl Engine for MissionSetCurrent {
    type Output = ();
    type Error = TransferError;

    fn on_message(&mut self, from: Component, message: &MavMessage, _now: Instant, _out: &mut Outbox) {
        if self.wait.is_none() || !self.outcome.running() || !from_target(self.target, from) {
            return;
        }
        if let MavMessage::MISSION_CURRENT(c) = message
            && c.seq == self.seq
        {
            self.outcome.decide(Ok(()));
        }
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<(), TransferError> {
        if let Some(poll) = self.outcome.report() {
            return poll;
        }
        match resend_step(&mut self.wait, now, &self.config) {
            Resend::Send => self.send(out),
            Resend::GiveUp { attempts } => {
                self.outcome.decide(Err(TransferError::Timeout {
                    operation: Operation::SetCurrent,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                    target: self.target,
                    awaited: Awaited::Current { seq: self.seq },
                    attempts,
                }));
            }
            Resend::Wait => {}
        }
        self.outcome.report().unwrap_or_else(|| pending(self.wait))
    }
}

/// Waits, without sending anything, until the target's MISSION_CURRENT
/// reports `total` = `expected_total`: the sign that a freshly uploaded
/// mission has been taken up and MISSION_START will be accepted (PX4 denies
/// it until then). Pass the uploaded item count; per the MISSION_CURRENT
/// definition an autopilot that keeps home in the list (ArduPilot) excludes
/// it from `total`. Fails with [`TransferError::NotReady`] after `timeout`
/// (default 3 s, [`MissionReady::DEFAULT_TIMEOUT`]); the driver should
/// make sure MISSION_CURRENT is streamed (PX4 and ArduPilot stream it by default).
#[derive(Debug)]
pub struct MissionReady {
    target: Component,
    expected_total: u16,
    timeout: Duration,
    started_at: Option<Instant>,
    last_total: Option<u16>,
    outcome: Option<Result<MISSION_CURRENT_DATA, TransferError>>,
    reported: bool,
}

impl MissionReady {
    /// The default wait for readiness.
    pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(3);

    /// A readiness wait for `expected_total` items on `target`, failing after `timeout`.
    pub fn new(target: Component, expected_total: u16, timeout: Duration) -> Self {
        Self { target, expected_total, timeout, started_at: None, last_total: None, outcome: None, reported: false }
    }
}

impl Engine for MissionReady {
    type Output = MISSION_CURRENT_DATA;
    type Error = TransferError;

    fn on_message(&mut self, from: Component, message: &MavMessage, _now: Instant, _out: &mut Outbox) {
        if self.started_at.is_none() || self.outcome.is_some() || !from_target(self.target, from) {
            return;
        }
        if let MavMessage::MISSION_CURRENT(c) = message {
            self.last_total = Some(c.total);
            if c.total == self.expected_total {
                self.outcome = Some(Ok(c.clone()));
            }
        }
    }

    fn poll(&mut self, now: Instant, _out: &mut Outbox) -> Poll<MISSION_CURRENT_DATA, TransferError> {
        if self.reported {
            return Poll::Pending { wake_at: None };
        }
        let started_at = *self.started_at.get_or_insert(now);
        let deadline = started_at + self.timeout;
        if self.outcome.is_none() && now >= deadline {
            self.outcome = Some(Err(TransferError::NotReady {
                target: self.target,
                expected_total: self.expected_total,
                last_total: self.last_total,
                waited_ms: now.duration_since(started_at).as_millis(),
            }));
        }
        match self.outcome.take() {
            Some(result) => {
                self.reported = true;
                Poll::Ready(result)
            }
            None => Poll::Pending { wake_at: Some(deadline) },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{MISSION_REQUEST_DATA, MavCmd, MissionState};

    const VEHICLE: Component = Component::new(1, 1);
    const GCS: Component = Component::new(255, 190);
    const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;
    const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
    const RALLY: MavMissionType = MavMissionType::MAV_MISSION_TYPE_RALLY;

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    /// Waypoints with distinct content, so a swapped or missing item shows.
    fn waypoints(n: u16, mission_type: MavMissionType) -> Vec<MISSION_ITEM_INT_DATA> {
        (0..n)
            .map(|i| MISSION_ITEM_INT_DATA {
                seq: i,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                x: 473_977_420 + i32::from(i) * 17,
                y: 85_455_940 - i32::from(i) * 13,
                z: 20.0 + f32::from(i) * 0.5,
                param1: f32::from(i % 7),
                autocontinue: 1,
                mission_type,
                ..MISSION_ITEM_INT_DATA::default()
            })
            .collect()
    }

    fn request_int(seq: u16, mission_type: MavMissionType) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: GCS.system_id,
            target_component: GCS.component_id,
            mission_type,
        })
    }

    fn request_legacy(seq: u16, mission_type: MavMissionType) -> MavMessage {
        MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq,
            target_system: GCS.system_id,
            target_component: GCS.component_id,
            mission_type,
        })
    }

    fn vehicle_ack(result: MavMissionResult, mission_type: MavMissionType) -> MavMessage {
        ack(GCS, mission_type, result)
    }

    fn count_msg(count: u16, mission_type: MavMissionType) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count,
            target_system: GCS.system_id,
            target_component: GCS.component_id,
            mission_type,
            opaque_id: 0,
        })
    }

    fn sent_item_seqs(out: &Outbox) -> Vec<u16> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_ITEM_INT(i) => Some(i.seq),
                _ => None,
            })
            .collect()
    }

    fn requested_seqs(out: &Outbox) -> Vec<u16> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
                _ => None,
            })
            .collect()
    }

    fn counts_sent(out: &Outbox) -> usize {
        out.iter().filter(|m| matches!(m, MavMessage::MISSION_COUNT(_))).count()
    }

    fn acks_sent(out: &Outbox) -> Vec<MavMissionResult> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_ACK(a) => Some(a.mavtype),
                _ => None,
            })
            .collect()
    }

    /// Polls until the engine finishes, jumping the clock to each deadline
    /// (nothing answers): the engine's retry schedule, laid bare.
    fn run_silent<E: Engine>(engine: &mut E, t0: Instant, out: &mut Outbox) -> (Result<E::Output, E::Error>, Instant) {
        let mut now = t0;
        for _ in 0..1000 {
            match engine.poll(now, out) {
                Poll::Pending { wake_at: Some(at) } => now = at,
                Poll::Pending { wake_at: None } => panic!("engine waits for nothing"),
                Poll::Ready(result) => return (result, now),
            }
        }
        panic!("engine never finished")
    }

    // ----- upload, scripted peer -------------------------------------------

    #[test]
    fn an_upload_of_three_items_answers_each_request_and_ends_with_the_ack() {
        let t0 = Instant::now();
        let items = waypoints(3, MISSION);
        let mut up = MissionUpload::new(VEHICLE, MISSION, items.clone(), TransferConfig::default());
        let mut out = Outbox::new();
        assert_eq!(up.poll(t0, &mut out), Poll::Pending { wake_at: Some(ms(t0, 1500)) });
        assert!(
            matches!(&out[0], MavMessage::MISSION_COUNT(c) if c.count == 3 && c.target_system == 1 && c.mission_type == MISSION)
        );
        for seq in 0..3 {
            up.on_message(VEHICLE, &request_int(seq, MISSION), ms(t0, 10 * u64::from(seq) + 10), &mut out);
            assert!(matches!(up.poll(ms(t0, 10 * u64::from(seq) + 10), &mut out), Poll::Pending { .. }));
        }
        assert_eq!(sent_item_seqs(&out), vec![0, 1, 2]);
        for (sent, original) in out
            .iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_ITEM_INT(i) => Some(i),
                _ => None,
            })
            .zip(&items)
        {
            assert_eq!((sent.x, sent.y, sent.z, sent.command), (original.x, original.y, original.z, original.command));
            assert_eq!((sent.target_system, sent.target_component, sent.mission_type), (1, 1, MISSION));
        }
        let mut accepted = vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION);
        if let MavMessage::MISSION_ACK(a) = &mut accepted {
            a.opaque_id = 42;
        }
        up.on_message(VEHICLE, &accepted, ms(t0, 50), &mut out);
        assert_eq!(up.poll(ms(t0, 50), &mut out), Poll::Ready(Ok(UploadAck { opaque_id: 42 })));
        assert_eq!(up.poll(ms(t0, 9000), &mut out), Poll::Pending { wake_at: None }, "spent after Ready");
    }

    #[test]
    fn a_legacy_mission_request_is_answered_with_mission_item_int() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(2, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_legacy(0, MISSION), ms(t0, 5), &mut out);
        assert!(matches!(out.last(), Some(MavMessage::MISSION_ITEM_INT(i)) if i.seq == 0));
        assert!(!out.iter().any(|m| matches!(m, MavMessage::MISSION_ITEM(_))));
    }

    #[test]
    fn a_duplicate_or_repeated_request_is_answered_again() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(3, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        for (seq, at) in [(0, 5), (1, 10), (1, 11), (0, 12), (2, 20)] {
            up.on_message(VEHICLE, &request_int(seq, MISSION), ms(t0, at), &mut out);
        }
        assert_eq!(sent_item_seqs(&out), vec![0, 1, 1, 0, 2]);
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION), ms(t0, 30), &mut out);
        assert!(matches!(up.poll(ms(t0, 30), &mut out), Poll::Ready(Ok(_))));
    }

    #[test]
    fn a_request_beyond_the_count_is_a_protocol_error_and_cancels() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(3, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_int(3, MISSION), ms(t0, 5), &mut out);
        let Poll::Ready(Err(error)) = up.poll(ms(t0, 5), &mut out) else { panic!("expected an error") };
        assert_eq!(
            error,
            TransferError::RequestOutOfRange { mission_type: MISSION, target: VEHICLE, seq: 3, count: 3 }
        );
        assert!(error.to_string().contains("item 3"), "{error}");
        assert_eq!(acks_sent(&out), vec![MavMissionResult::MAV_MISSION_OPERATION_CANCELLED]);
    }

    #[test]
    fn a_lost_count_is_re_sent_after_the_timeout_then_the_upload_succeeds() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(1, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        assert_eq!(up.poll(ms(t0, 1499), &mut out), Poll::Pending { wake_at: Some(ms(t0, 1500)) });
        assert_eq!(up.poll(ms(t0, 1500), &mut out), Poll::Pending { wake_at: Some(ms(t0, 3000)) });
        assert_eq!(counts_sent(&out), 2);
        up.on_message(VEHICLE, &request_int(0, MISSION), ms(t0, 1520), &mut out);
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION), ms(t0, 1540), &mut out);
        assert!(matches!(up.poll(ms(t0, 1540), &mut out), Poll::Ready(Ok(_))));
    }

    #[test]
    fn an_upload_nobody_answers_times_out_after_exactly_one_plus_retries_counts() {
        let t0 = Instant::now();
        let config = TransferConfig { retries: 4, ..TransferConfig::default() };
        let mut up = MissionUpload::new(VEHICLE, FENCE, waypoints(2, FENCE), config);
        let mut out = Outbox::new();
        let (result, at) = run_silent(&mut up, t0, &mut out);
        assert_eq!(counts_sent(&out), 5);
        assert_eq!(at, ms(t0, 7500));
        let error = result.expect_err("nobody answered");
        assert_eq!(
            error,
            TransferError::Timeout {
                operation: Operation::Upload,
                mission_type: FENCE,
                target: VEHICLE,
                awaited: Awaited::FirstRequest,
                attempts: 5
            }
        );
        assert!(error.to_string().contains("after 5 attempts"), "{error}");
        assert_eq!(acks_sent(&out), vec![MavMissionResult::MAV_MISSION_OPERATION_CANCELLED]);
    }

    #[test]
    fn a_lost_final_ack_is_recovered_by_re_sending_the_last_item() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(2, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_int(0, MISSION), ms(t0, 10), &mut out);
        up.on_message(VEHICLE, &request_int(1, MISSION), ms(t0, 20), &mut out);
        // The ACK is lost; 1.5 s after the last item it goes out again.
        assert_eq!(up.poll(ms(t0, 20), &mut out), Poll::Pending { wake_at: Some(ms(t0, 1520)) });
        up.poll(ms(t0, 1520), &mut out);
        assert_eq!(sent_item_seqs(&out), vec![0, 1, 1]);
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION), ms(t0, 1540), &mut out);
        assert!(matches!(up.poll(ms(t0, 1540), &mut out), Poll::Ready(Ok(_))));
    }

    #[test]
    fn a_vehicle_that_stops_after_the_last_item_times_out_waiting_for_the_final_ack() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(1, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_int(0, MISSION), t0, &mut out);
        let (result, _) = run_silent(&mut up, t0, &mut out);
        assert!(matches!(result, Err(TransferError::Timeout { awaited: Awaited::FinalAck, attempts: 6, .. })));
        assert_eq!(sent_item_seqs(&out), vec![0; 6]);
    }

    #[test]
    fn an_early_ack_is_accepted_only_when_every_item_was_sent() {
        let t0 = Instant::now();
        // Early: ACCEPTED after two of three items.
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(3, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_int(0, MISSION), ms(t0, 1), &mut out);
        up.on_message(VEHICLE, &request_int(1, MISSION), ms(t0, 2), &mut out);
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION), ms(t0, 3), &mut out);
        let Poll::Ready(Err(error)) = up.poll(ms(t0, 3), &mut out) else { panic!("an early ack must fail") };
        assert_eq!(error, TransferError::EarlyAck { mission_type: MISSION, target: VEHICLE, sent: 2, count: 3 });
        assert!(error.to_string().contains("only 2 of 3"), "{error}");

        // All sent, though the vehicle re-asked for an earlier one last: fine.
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(3, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        for seq in [0, 2, 1] {
            up.on_message(VEHICLE, &request_int(seq, MISSION), ms(t0, 1), &mut out);
        }
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION), ms(t0, 3), &mut out);
        assert!(matches!(up.poll(ms(t0, 3), &mut out), Poll::Ready(Ok(_))));
    }

    #[test]
    fn every_rejection_code_is_typed_and_named_in_the_message() {
        use MavMissionResult::*;
        let codes = [
            MAV_MISSION_UNSUPPORTED_FRAME,
            MAV_MISSION_UNSUPPORTED,
            MAV_MISSION_NO_SPACE,
            MAV_MISSION_INVALID,
            MAV_MISSION_INVALID_PARAM1,
            MAV_MISSION_INVALID_PARAM2,
            MAV_MISSION_INVALID_PARAM3,
            MAV_MISSION_INVALID_PARAM4,
            MAV_MISSION_INVALID_PARAM5_X,
            MAV_MISSION_INVALID_PARAM6_Y,
            MAV_MISSION_INVALID_PARAM7,
            MAV_MISSION_INVALID_SEQUENCE,
            MAV_MISSION_DENIED,
            MAV_MISSION_OPERATION_CANCELLED,
        ];
        for result in codes {
            let t0 = Instant::now();
            let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(2, MISSION), TransferConfig::default());
            let mut out = Outbox::new();
            up.poll(t0, &mut out);
            up.on_message(VEHICLE, &request_int(0, MISSION), ms(t0, 1), &mut out);
            up.on_message(VEHICLE, &vehicle_ack(result, MISSION), ms(t0, 2), &mut out);
            let Poll::Ready(Err(error)) = up.poll(ms(t0, 2), &mut out) else { panic!("{result:?} must fail") };
            assert_eq!(
                error,
                TransferError::Rejected {
                    operation: Operation::Upload,
                    mission_type: MISSION,
                    target: VEHICLE,
                    result
                }
            );
            let text = error.to_string();
            assert!(text.contains(&format!("{result:?}")) && text.contains(describe(result)), "{text}");
        }
    }

    #[test]
    fn a_generic_error_ack_is_held_and_reported_only_if_the_upload_then_stalls() {
        let t0 = Instant::now();
        let error_ack = vehicle_ack(MavMissionResult::MAV_MISSION_ERROR, MISSION);
        // A stray ERROR, then the vehicle goes on asking: the upload succeeds.
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(2, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_int(0, MISSION), ms(t0, 1), &mut out);
        up.on_message(VEHICLE, &error_ack, ms(t0, 2), &mut out);
        assert!(matches!(up.poll(ms(t0, 2), &mut out), Poll::Pending { .. }));
        up.on_message(VEHICLE, &request_int(1, MISSION), ms(t0, 3), &mut out);
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION), ms(t0, 4), &mut out);
        assert!(matches!(up.poll(ms(t0, 4), &mut out), Poll::Ready(Ok(_))));

        // An ERROR and then silence: the ERROR is the reason given.
        let mut up = MissionUpload::new(VEHICLE, MISSION, waypoints(2, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_int(0, MISSION), t0, &mut out);
        up.on_message(VEHICLE, &error_ack, t0, &mut out);
        let (result, _) = run_silent(&mut up, t0, &mut out);
        assert!(matches!(
            result,
            Err(TransferError::Rejected {
                operation: Operation::Upload,
                result: MavMissionResult::MAV_MISSION_ERROR,
                ..
            })
        ));
    }

    #[test]
    fn an_empty_upload_sends_count_zero_and_succeeds_on_the_ack() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, RALLY, Vec::new(), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        assert!(matches!(&out[0], MavMessage::MISSION_COUNT(c) if c.count == 0 && c.mission_type == RALLY));
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, RALLY), ms(t0, 5), &mut out);
        assert!(matches!(up.poll(ms(t0, 5), &mut out), Poll::Ready(Ok(_))));
    }

    #[test]
    fn upload_of_type_all_or_of_too_many_items_is_refused_before_sending() {
        let t0 = Instant::now();
        let all = MavMissionType::MAV_MISSION_TYPE_ALL;
        let mut up = MissionUpload::new(VEHICLE, all, waypoints(1, MISSION), TransferConfig::default());
        let mut out = Outbox::new();
        assert!(matches!(up.poll(t0, &mut out), Poll::Ready(Err(TransferError::NotOneList { .. }))));
        let many = vec![MISSION_ITEM_INT_DATA::default(); 65_536];
        let mut up = MissionUpload::new(VEHICLE, MISSION, many, TransferConfig::default());
        assert!(matches!(up.poll(t0, &mut out), Poll::Ready(Err(TransferError::TooManyItems { count: 65_536, .. }))));
        assert!(out.is_empty());
    }

    #[test]
    fn an_upload_ignores_other_lists_and_other_senders() {
        let t0 = Instant::now();
        let mut up = MissionUpload::new(VEHICLE, FENCE, waypoints(2, FENCE), TransferConfig::default());
        let mut out = Outbox::new();
        up.poll(t0, &mut out);
        up.on_message(VEHICLE, &request_int(0, RALLY), ms(t0, 1), &mut out);
        up.on_message(VEHICLE, &request_int(0, MISSION), ms(t0, 1), &mut out);
        up.on_message(Component::new(2, 1), &request_int(0, FENCE), ms(t0, 1), &mut out);
        up.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ERROR, RALLY), ms(t0, 2), &mut out);
        up.on_message(
            Component::new(1, 100),
            &vehicle_ack(MavMissionResult::MAV_MISSION_ERROR, FENCE),
            ms(t0, 2),
            &mut out,
        );
        assert!(sent_item_seqs(&out).is_empty());
        assert_eq!(up.poll(ms(t0, 3), &mut out), Poll::Pending { wake_at: Some(ms(t0, 1500)) });
        up.on_message(VEHICLE, &request_int(0, FENCE), ms(t0, 4), &mut out);
        assert!(matches!(out.last(), Some(MavMessage::MISSION_ITEM_INT(i)) if i.mission_type == FENCE));
    }

    // ----- download, scripted peer -----------------------------------------

    fn item_msg(item: &MISSION_ITEM_INT_DATA) -> MavMessage {
        MavMessage::MISSION_ITEM_INT(item.clone())
    }

    #[test]
    fn a_download_requests_items_one_at_a_time_and_acks_at_the_end() {
        let t0 = Instant::now();
        let items = waypoints(3, MISSION);
        let mut down = MissionDownload::new(VEHICLE, MISSION, TransferConfig::default());
        let mut out = Outbox::new();
        assert_eq!(down.poll(t0, &mut out), Poll::Pending { wake_at: Some(ms(t0, 1500)) });
        assert!(
            matches!(&out[0], MavMessage::MISSION_REQUEST_LIST(r) if r.mission_type == MISSION && r.target_system == 1)
        );
        down.on_message(VEHICLE, &count_msg(3, MISSION), ms(t0, 10), &mut out);
        assert_eq!(down.poll(ms(t0, 10), &mut out), Poll::Pending { wake_at: Some(ms(t0, 260)) });
        for (i, item) in items.iter().enumerate() {
            down.on_message(VEHICLE, &item_msg(item), ms(t0, 20 + i as u64), &mut out);
        }
        assert_eq!(requested_seqs(&out), vec![0, 1, 2]);
        assert_eq!(acks_sent(&out), vec![MavMissionResult::MAV_MISSION_ACCEPTED]);
        assert_eq!(down.poll(ms(t0, 30), &mut out), Poll::Ready(Ok(items)));
    }

    #[test]
    fn a_download_of_an_empty_list_acks_and_returns_nothing() {
        let t0 = Instant::now();
        let mut down = MissionDownload::new(VEHICLE, RALLY, TransferConfig::default());
        let mut out = Outbox::new();
        down.poll(t0, &mut out);
        down.on_message(VEHICLE, &count_msg(0, RALLY), ms(t0, 10), &mut out);
        assert_eq!(down.poll(ms(t0, 10), &mut out), Poll::Ready(Ok(Vec::new())));
        assert!(requested_seqs(&out).is_empty());
        assert_eq!(acks_sent(&out), vec![MavMissionResult::MAV_MISSION_ACCEPTED]);
    }

    #[test]
    fn a_lost_item_is_re_requested_after_250_ms() {
        let t0 = Instant::now();
        let items = waypoints(2, MISSION);
        let mut down = MissionDownload::new(VEHICLE, MISSION, TransferConfig::default());
        let mut out = Outbox::new();
        down.poll(t0, &mut out);
        down.on_message(VEHICLE, &count_msg(2, MISSION), t0, &mut out);
        down.on_message(VEHICLE, &item_msg(&items[0]), ms(t0, 10), &mut out);
        // Item 1 is lost.
        assert_eq!(down.poll(ms(t0, 259), &mut out), Poll::Pending { wake_at: Some(ms(t0, 260)) });
        assert_eq!(down.poll(ms(t0, 260), &mut out), Poll::Pending { wake_at: Some(ms(t0, 510)) });
        assert_eq!(requested_seqs(&out), vec![0, 1, 1]);
        down.on_message(VEHICLE, &item_msg(&items[1]), ms(t0, 270), &mut out);
        assert_eq!(down.poll(ms(t0, 270), &mut out), Poll::Ready(Ok(items)));
    }

    #[test]
    fn duplicated_and_out_of_order_items_are_ignored() {
        let t0 = Instant::now();
        let items = waypoints(3, MISSION);
        let mut down = MissionDownload::new(VEHICLE, MISSION, TransferConfig::default());
        let mut out = Outbox::new();
        down.poll(t0, &mut out);
        down.on_message(VEHICLE, &count_msg(3, MISSION), t0, &mut out);
        down.on_message(VEHICLE, &count_msg(3, MISSION), t0, &mut out); // duplicate COUNT
        down.on_message(VEHICLE, &item_msg(&items[2]), ms(t0, 1), &mut out); // from the future
        down.on_message(VEHICLE, &item_msg(&items[0]), ms(t0, 2), &mut out);
        down.on_message(VEHICLE, &item_msg(&items[0]), ms(t0, 3), &mut out); // duplicate
        down.on_message(VEHICLE, &item_msg(&items[1]), ms(t0, 4), &mut out);
        down.on_message(VEHICLE, &item_msg(&items[2]), ms(t0, 5), &mut out);
        assert_eq!(requested_seqs(&out), vec![0, 1, 2]);
        assert_eq!(down.poll(ms(t0, 5), &mut out), Poll::Ready(Ok(items)));
    }

    #[test]
    fn a_legacy_mission_item_is_converted_to_the_int_encoding() {
        let t0 = Instant::now();
        let mut down = MissionDownload::new(VEHICLE, MISSION, TransferConfig::default());
        let mut out = Outbox::new();
        down.poll(t0, &mut out);
        down.on_message(VEHICLE, &count_msg(2, MISSION), t0, &mut out);
        let legacy = |seq, frame, x, y| {
            MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
                seq,
                frame,
                x,
                y,
                z: 25.0,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                mission_type: MISSION,
                ..MISSION_ITEM_DATA::default()
            })
        };
        down.on_message(
            VEHICLE,
            &legacy(0, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT, 47.397_742, 8.545_594),
            t0,
            &mut out,
        );
        down.on_message(VEHICLE, &legacy(1, MavFrame::MAV_FRAME_LOCAL_NED, 12.5, -3.25), t0, &mut out);
        let Poll::Ready(Ok(items)) = down.poll(t0, &mut out) else { panic!("download should finish") };
        // f32 steps are 3.8e-6 degrees near 47° and 9.5e-7 near 8.5°: within half a step.
        assert!((items[0].x - 473_977_420).abs() <= 19 && (items[0].y - 85_455_940).abs() <= 5, "{:?}", items[0]);
        assert_eq!((items[1].x, items[1].y, items[1].z), (125_000, -32_500, 25.0));
    }

    #[test]
    fn a_download_nobody_answers_times_out_after_exactly_one_plus_retries_requests() {
        let t0 = Instant::now();
        let mut down = MissionDownload::new(VEHICLE, MISSION, TransferConfig::default());
        let mut out = Outbox::new();
        let (result, at) = run_silent(&mut down, t0, &mut out);
        let list_requests = out.iter().filter(|m| matches!(m, MavMessage::MISSION_REQUEST_LIST(_))).count();
        assert_eq!(list_requests, 6);
        assert_eq!(at, ms(t0, 9000));
        assert!(matches!(result, Err(TransferError::Timeout { awaited: Awaited::Count, attempts: 6, .. })));
    }

    #[test]
    fn a_pending_item_is_re_requested_item_retries_times_then_the_download_times_out() {
        let t0 = Instant::now();
        let config = TransferConfig { item_retries: 3, ..TransferConfig::default() };
        let mut down = MissionDownload::new(VEHICLE, MISSION, config);
        let mut out = Outbox::new();
        down.poll(t0, &mut out);
        down.on_message(VEHICLE, &count_msg(5, MISSION), t0, &mut out);
        let (result, at) = run_silent(&mut down, t0, &mut out);
        assert_eq!(requested_seqs(&out), vec![0; 4]);
        assert_eq!(at, ms(t0, 1000));
        let error = result.expect_err("the item never came");
        assert_eq!(
            error,
            TransferError::Timeout {
                operation: Operation::Download,
                mission_type: MISSION,
                target: VEHICLE,
                awaited: Awaited::Item { seq: 0 },
                attempts: 4
            }
        );
        assert_eq!(acks_sent(&out), vec![MavMissionResult::MAV_MISSION_OPERATION_CANCELLED]);
    }

    #[test]
    fn a_count_that_changes_mid_download_is_an_error() {
        let t0 = Instant::now();
        let mut down = MissionDownload::new(VEHICLE, MISSION, TransferConfig::default());
        let mut out = Outbox::new();
        down.poll(t0, &mut out);
        down.on_message(VEHICLE, &count_msg(3, MISSION), t0, &mut out);
        down.on_message(VEHICLE, &count_msg(4, MISSION), t0, &mut out);
        assert!(matches!(
            down.poll(t0, &mut out),
            Poll::Ready(Err(TransferError::CountChanged { first: 3, second: 4, .. }))
        ));
    }

    #[test]
    fn a_vehicle_error_ack_ends_the_download() {
        let t0 = Instant::now();
        let mut down = MissionDownload::new(VEHICLE, FENCE, TransferConfig::default());
        let mut out = Outbox::new();
        down.poll(t0, &mut out);
        down.on_message(VEHICLE, &count_msg(3, FENCE), t0, &mut out);
        // A stale ACCEPTED (say, from an earlier upload) means nothing.
        down.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, FENCE), t0, &mut out);
        // A generic ERROR (PX4's answer to a stray item of an earlier upload) is held.
        down.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ERROR, FENCE), t0, &mut out);
        assert!(matches!(down.poll(t0, &mut out), Poll::Pending { .. }));
        down.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE, FENCE), t0, &mut out);
        assert!(matches!(
            down.poll(t0, &mut out),
            Poll::Ready(Err(TransferError::Rejected {
                operation: Operation::Download,
                result: MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                ..
            }))
        ));
    }

    #[test]
    fn fence_and_rally_downloads_take_only_their_own_messages() {
        let t0 = Instant::now();
        let fence_items = waypoints(2, FENCE);
        let rally_items = waypoints(1, RALLY);
        let mut fence = MissionDownload::new(VEHICLE, FENCE, TransferConfig::default());
        let mut rally = MissionDownload::new(VEHICLE, RALLY, TransferConfig::default());
        let mut out = Outbox::new();
        fence.poll(t0, &mut out);
        rally.poll(t0, &mut out);
        // Every message goes to both engines, as the driver would deliver them.
        let script = [
            count_msg(2, FENCE),
            count_msg(1, RALLY),
            item_msg(&rally_items[0]),
            item_msg(&fence_items[0]),
            item_msg(&fence_items[1]),
        ];
        for message in &script {
            fence.on_message(VEHICLE, message, t0, &mut out);
            rally.on_message(VEHICLE, message, t0, &mut out);
        }
        assert_eq!(fence.poll(t0, &mut out), Poll::Ready(Ok(fence_items)));
        assert_eq!(rally.poll(t0, &mut out), Poll::Ready(Ok(rally_items)));
    }

    // ----- clear, set current, ready ---------------------------------------

    #[test]
    fn clear_all_is_retried_until_acknowledged() {
        let t0 = Instant::now();
        let mut clear = MissionClear::new(VEHICLE, FENCE, TransferConfig::default());
        let mut out = Outbox::new();
        clear.poll(t0, &mut out);
        clear.poll(ms(t0, 1500), &mut out);
        let clears: Vec<_> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_CLEAR_ALL(c) => Some(c.mission_type),
                _ => None,
            })
            .collect();
        assert_eq!(clears, vec![FENCE, FENCE]);
        clear.on_message(
            VEHICLE,
            &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, MISSION),
            ms(t0, 1510),
            &mut out,
        );
        assert!(matches!(clear.poll(ms(t0, 1510), &mut out), Poll::Pending { .. }), "another list's ack");
        clear.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, FENCE), ms(t0, 1520), &mut out);
        assert_eq!(clear.poll(ms(t0, 1520), &mut out), Poll::Ready(Ok(())));
    }

    #[test]
    fn clear_all_lists_accepts_any_lists_ack_and_a_refusal_is_typed() {
        let t0 = Instant::now();
        let all = MavMissionType::MAV_MISSION_TYPE_ALL;
        let mut clear = MissionClear::new(VEHICLE, all, TransferConfig::default());
        let mut out = Outbox::new();
        clear.poll(t0, &mut out);
        clear.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED, all), t0, &mut out);
        assert_eq!(clear.poll(t0, &mut out), Poll::Ready(Ok(())));

        let mut clear = MissionClear::new(VEHICLE, MISSION, TransferConfig::default());
        clear.poll(t0, &mut out);
        clear.on_message(VEHICLE, &vehicle_ack(MavMissionResult::MAV_MISSION_DENIED, MISSION), t0, &mut out);
        assert!(matches!(
            clear.poll(t0, &mut out),
            Poll::Ready(Err(TransferError::Rejected {
                operation: Operation::Clear,
                result: MavMissionResult::MAV_MISSION_DENIED,
                ..
            }))
        ));
    }

    fn mission_current(seq: u16, total: u16) -> MavMessage {
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq,
            total,
            mission_state: MissionState::MISSION_STATE_NOT_STARTED,
            mission_mode: 0,
            mission_id: 7,
            fence_id: 0,
            rally_points_id: 0,
        })
    }

    #[test]
    fn set_current_is_confirmed_by_mission_current_and_retried_until_then() {
        let t0 = Instant::now();
        let mut set = MissionSetCurrent::new(VEHICLE, 4, TransferConfig::default());
        let mut out = Outbox::new();
        set.poll(t0, &mut out);
        set.on_message(VEHICLE, &mission_current(0, 10), ms(t0, 500), &mut out); // the old current item
        set.poll(ms(t0, 1500), &mut out);
        let sets: Vec<_> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_SET_CURRENT(s) => Some((s.seq, s.target_system)),
                _ => None,
            })
            .collect();
        assert_eq!(sets, vec![(4, 1), (4, 1)]);
        set.on_message(VEHICLE, &mission_current(4, 10), ms(t0, 1600), &mut out);
        assert_eq!(set.poll(ms(t0, 1600), &mut out), Poll::Ready(Ok(())));
    }

    #[test]
    fn set_current_times_out_when_mission_current_never_shows_the_item() {
        let t0 = Instant::now();
        let mut set = MissionSetCurrent::new(VEHICLE, 40, TransferConfig::default());
        let mut out = Outbox::new();
        let (result, _) = run_silent(&mut set, t0, &mut out);
        let error = result.expect_err("never confirmed");
        assert!(matches!(error, TransferError::Timeout { awaited: Awaited::Current { seq: 40 }, attempts: 6, .. }));
        assert!(error.to_string().contains("MISSION_CURRENT with seq 40"), "{error}");
    }

    #[test]
    fn readiness_waits_for_mission_current_to_report_the_uploaded_total() {
        let t0 = Instant::now();
        let mut ready = MissionReady::new(VEHICLE, 12, MissionReady::DEFAULT_TIMEOUT);
        let mut out = Outbox::new();
        assert_eq!(ready.poll(t0, &mut out), Poll::Pending { wake_at: Some(ms(t0, 3000)) });
        ready.on_message(VEHICLE, &mission_current(0, u16::MAX), ms(t0, 200), &mut out); // not taken up yet
        ready.on_message(Component::new(2, 1), &mission_current(0, 12), ms(t0, 300), &mut out); // someone else
        assert!(matches!(ready.poll(ms(t0, 300), &mut out), Poll::Pending { .. }));
        ready.on_message(VEHICLE, &mission_current(0, 12), ms(t0, 600), &mut out);
        let Poll::Ready(Ok(current)) = ready.poll(ms(t0, 600), &mut out) else { panic!("should be ready") };
        assert_eq!((current.total, current.mission_id), (12, 7));
        assert!(out.is_empty(), "readiness only listens");
    }

    #[test]
    fn readiness_that_never_comes_is_a_typed_error_naming_the_last_total() {
        let t0 = Instant::now();
        let mut ready = MissionReady::new(VEHICLE, 12, MissionReady::DEFAULT_TIMEOUT);
        let mut out = Outbox::new();
        ready.poll(t0, &mut out);
        ready.on_message(VEHICLE, &mission_current(0, 3), ms(t0, 1000), &mut out);
        let Poll::Ready(Err(error)) = ready.poll(ms(t0, 3000), &mut out) else { panic!("should time out") };
        assert_eq!(
            error,
            TransferError::NotReady { target: VEHICLE, expected_total: 12, last_total: Some(3), waited_ms: 3000 }
        );
        assert!(error.to_string().contains("was 3 for 3000 ms, expected 12"), "{error}");
    }
}

/// The engines against a PX4-like vehicle over a seeded lossy link: loss,
/// duplication and reordering (random delays) in both directions.
#[cfg(test)]
mod lossy_link_tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{MISSION_REQUEST_DATA, MavCmd};

    const VEHICLE: Component = Component::new(1, 1);
    const GCS: Component = Component::new(255, 190);
    const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;
    const REQUEST_INTERVAL: Duration = Duration::from_millis(250);
    /// PX4 abandons a transfer after this long without progress.
    const GIVE_UP_AFTER: Duration = Duration::from_secs(5);

    /// splitmix64: a tiny, well-mixed deterministic generator.
    struct SplitMix64(u64);

    impl SplitMix64 {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }

        /// Uniform in [0, 1).
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[derive(Clone, Copy, Debug, PartialEq)]
    enum To {
        Vehicle,
        Gcs,
    }

    struct LossyLink {
        rng: SplitMix64,
        loss: f64,
        duplicate: f64,
        max_delay_ms: u64,
        /// (delivery time, send order, direction, message)
        queue: Vec<(Instant, u64, To, MavMessage)>,
        sent: u64,
    }

    impl LossyLink {
        fn new(seed: u64, loss: f64, duplicate: f64, max_delay_ms: u64) -> Self {
            Self { rng: SplitMix64(seed), loss, duplicate, max_delay_ms, queue: Vec::new(), sent: 0 }
        }

        fn send(&mut self, now: Instant, to: To, message: MavMessage) {
            let copies = if self.rng.unit() < self.duplicate { 2 } else { 1 };
            for _ in 0..copies {
                self.sent += 1;
                if self.rng.unit() < self.loss {
                    continue;
                }
                let delay = Duration::from_millis(self.rng.next() % (self.max_delay_ms + 1));
                self.queue.push((now + delay, self.sent, to, message.clone()));
            }
        }

        fn next_delivery(&self) -> Option<Instant> {
            self.queue.iter().map(|entry| entry.0).min()
        }

        fn pop_due(&mut self, now: Instant) -> Option<(To, MavMessage)> {
            let (index, _) =
                self.queue.iter().enumerate().filter(|(_, e)| e.0 <= now).min_by_key(|(_, e)| (e.0, e.1))?;
            let (_, _, to, message) = self.queue.swap_remove(index);
            Some((to, message))
        }
    }

    struct Receiving {
        mission_type: MavMissionType,
        count: u16,
        items: Vec<MISSION_ITEM_INT_DATA>,
        requested_at: Instant,
        progress_at: Instant,
    }

    /// The vehicle side as PX4's mission manager behaves: item 0 asked for
    /// with the legacy MISSION_REQUEST, re-requests every 250 ms, gives up
    /// after 5 s without progress, asks again for the expected item when a
    /// wrong one arrives, and re-acknowledges a repeated last item after the
    /// transfer (any other stray item then earns MAV_MISSION_ERROR).
    #[derive(Default)]
    struct Px4Like {
        lists: [Vec<MISSION_ITEM_INT_DATA>; 3],
        receiving: Option<Receiving>,
        completed: Option<(MavMissionType, u16)>,
    }

    impl Px4Like {
        fn list(&mut self, mission_type: MavMissionType) -> &mut Vec<MISSION_ITEM_INT_DATA> {
            &mut self.lists[(mission_type as usize).min(2)]
        }

        fn request(seq: u16, mission_type: MavMissionType) -> MavMessage {
            let (target_system, target_component) = (GCS.system_id, GCS.component_id);
            if seq == 0 && mission_type == MISSION {
                MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA { seq, target_system, target_component, mission_type })
            } else {
                MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system,
                    target_component,
                    mission_type,
                })
            }
        }

        fn on_message(&mut self, now: Instant, message: &MavMessage) -> Vec<MavMessage> {
            match message {
                MavMessage::MISSION_COUNT(c) => match &mut self.receiving {
                    // Our first request was lost and the GCS repeats COUNT.
                    Some(r) if r.mission_type == c.mission_type && r.items.is_empty() && r.count == c.count => {
                        r.requested_at = now;
                        vec![Self::request(0, c.mission_type)]
                    }
                    Some(_) => Vec::new(),
                    None if c.count == 0 => {
                        self.list(c.mission_type).clear();
                        vec![ack(GCS, c.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED)]
                    }
                    None => {
                        self.completed = None;
                        self.receiving = Some(Receiving {
                            mission_type: c.mission_type,
                            count: c.count,
                            items: Vec::new(),
                            requested_at: now,
                            progress_at: now,
                        });
                        vec![Self::request(0, c.mission_type)]
                    }
                },
                MavMessage::MISSION_ITEM_INT(item) => self.on_item(now, item),
                MavMessage::MISSION_REQUEST_LIST(r) => {
                    let count = self.list(r.mission_type).len() as u16;
                    vec![MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                        count,
                        target_system: GCS.system_id,
                        target_component: GCS.component_id,
                        mission_type: r.mission_type,
                        opaque_id: 0,
                    })]
                }
                MavMessage::MISSION_REQUEST_INT(r) => match self.list(r.mission_type).get(usize::from(r.seq)) {
                    Some(item) => vec![MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
                        target_system: GCS.system_id,
                        target_component: GCS.component_id,
                        ..item.clone()
                    })],
                    None => vec![ack(GCS, r.mission_type, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)],
                },
                MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_OPERATION_CANCELLED => {
                    self.receiving = None;
                    Vec::new()
                }
                _ => Vec::new(),
            }
        }

        fn on_item(&mut self, now: Instant, item: &MISSION_ITEM_INT_DATA) -> Vec<MavMessage> {
            let Some(r) = &mut self.receiving else {
                return match self.completed {
                    Some((t, count)) if t == item.mission_type && item.seq + 1 == count => {
                        vec![ack(GCS, t, MavMissionResult::MAV_MISSION_ACCEPTED)]
                    }
                    _ => vec![ack(GCS, item.mission_type, MavMissionResult::MAV_MISSION_ERROR)],
                };
            };
            if item.mission_type != r.mission_type {
                return Vec::new();
            }
            let expected = r.items.len() as u16;
            r.requested_at = now;
            if item.seq != expected {
                return vec![Self::request(expected, r.mission_type)];
            }
            r.items.push(item.clone());
            r.progress_at = now;
            if r.items.len() < usize::from(r.count) {
                return vec![Self::request(expected + 1, r.mission_type)];
            }
            let (mission_type, count) = (r.mission_type, r.count);
            let items = self.receiving.take().map(|r| r.items).unwrap_or_default();
            *self.list(mission_type) = items;
            self.completed = Some((mission_type, count));
            vec![ack(GCS, mission_type, MavMissionResult::MAV_MISSION_ACCEPTED)]
        }

        fn next_tick(&self) -> Option<Instant> {
            self.receiving.as_ref().map(|r| r.requested_at + REQUEST_INTERVAL)
        }

        fn on_tick(&mut self, now: Instant) -> Vec<MavMessage> {
            let Some(r) = &mut self.receiving else {
                return Vec::new();
            };
            if now < r.requested_at + REQUEST_INTERVAL {
                return Vec::new();
            }
            if now >= r.progress_at + GIVE_UP_AFTER {
                let mission_type = r.mission_type;
                self.receiving = None;
                return vec![ack(GCS, mission_type, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED)];
            }
            r.requested_at = now;
            vec![Self::request(r.items.len() as u16, r.mission_type)]
        }
    }

    /// Runs `engine` as the link driver would (poll after every message and
    /// at every deadline) against `vehicle` over `link`, in fake time.
    fn drive<E: Engine>(
        engine: &mut E,
        vehicle: &mut Px4Like,
        link: &mut LossyLink,
        t0: Instant,
    ) -> (Result<E::Output, E::Error>, Duration) {
        let mut now = t0;
        let mut out = Outbox::new();
        let mut wake_at = None;
        let mut poll_now = true;
        loop {
            if poll_now {
                let poll = engine.poll(now, &mut out);
                for message in out.drain(..) {
                    link.send(now, To::Vehicle, message);
                }
                match poll {
                    Poll::Ready(result) => return (result, now - t0),
                    Poll::Pending { wake_at: at } => wake_at = at,
                }
            }
            let next = [wake_at, link.next_delivery(), vehicle.next_tick()]
                .into_iter()
                .flatten()
                .min()
                .expect("the engine waits for nothing and nothing is in flight");
            assert!(next - t0 < Duration::from_secs(3600), "an hour of fake time without an outcome");
            now = now.max(next);
            poll_now = wake_at.is_some_and(|at| now >= at);
            while let Some((to, message)) = link.pop_due(now) {
                match to {
                    To::Vehicle => {
                        for reply in vehicle.on_message(now, &message) {
                            link.send(now, To::Gcs, reply);
                        }
                    }
                    To::Gcs => {
                        engine.on_message(VEHICLE, &message, now, &mut out);
                        poll_now = true;
                    }
                }
            }
            for reply in vehicle.on_tick(now) {
                link.send(now, To::Gcs, reply);
            }
        }
    }

    fn items(n: u16, rng: &mut SplitMix64) -> Vec<MISSION_ITEM_INT_DATA> {
        (0..n)
            .map(|seq| MISSION_ITEM_INT_DATA {
                seq,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                x: 473_977_420 + (rng.next() % 20_000) as i32,
                y: 85_455_940 + (rng.next() % 20_000) as i32,
                z: 10.0 + (rng.next() % 500) as f32 / 10.0,
                param1: (rng.next() % 5) as f32,
                autocontinue: 1,
                mission_type: MISSION,
                ..MISSION_ITEM_INT_DATA::default()
            })
            .collect()
    }

    /// An item as stored, without the addressing that differs per direction.
    fn content(item: &MISSION_ITEM_INT_DATA) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA { target_system: 0, target_component: 0, ..item.clone() }
    }

    /// Uploads `n` random items, checks what the vehicle stored, downloads
    /// them back and checks them item for item; returns the fake time each
    /// transfer took, or the first transfer's error.
    fn round_trip(seed: u64, n: u16, loss: f64, duplicate: f64) -> Result<(Duration, Duration), TransferError> {
        let t0 = Instant::now();
        let mut rng = SplitMix64(seed ^ 0xA5A5);
        let uploaded = items(n, &mut rng);
        let mut vehicle = Px4Like::default();
        let mut link = LossyLink::new(seed, loss, duplicate, 40);
        let config = TransferConfig::default();

        let mut upload = MissionUpload::new(VEHICLE, MISSION, uploaded.clone(), config);
        let (result, upload_time) = drive(&mut upload, &mut vehicle, &mut link, t0);
        result?;
        let stored: Vec<_> = vehicle.lists[0].iter().map(content).collect();
        assert!(stored == uploaded.iter().map(content).collect::<Vec<_>>(), "seed {seed}: vehicle stored other items");

        // Whatever is still in flight from the upload stays in flight.
        let mut download = MissionDownload::new(VEHICLE, MISSION, config);
        let (result, download_time) = drive(&mut download, &mut vehicle, &mut link, t0 + upload_time);
        let downloaded = result?;
        assert_eq!(downloaded.len(), uploaded.len(), "seed {seed}");
        for (got, sent) in downloaded.iter().zip(&uploaded) {
            assert_eq!(content(got), content(sent), "seed {seed}: item {} differs", sent.seq);
        }
        Ok((upload_time, download_time))
    }

    #[test]
    fn uploads_of_3_and_500_items_over_a_clean_link_arrive_item_for_item() {
        for n in [3, 500] {
            let (upload_time, download_time) = round_trip(1, n, 0.0, 0.0).expect("a clean link cannot fail");
            // One round trip per item, at most 2 × 40 ms; no timeout ever fires.
            let bound = Duration::from_millis(80) * (u32::from(n) + 1);
            assert!(upload_time <= bound && download_time <= bound, "{n} items: {upload_time:?}, {download_time:?}");
        }
    }

    #[test]
    fn five_hundred_items_survive_20_percent_loss_each_way_with_duplication_and_reordering() {
        for seed in 1..=20 {
            if let Err(error) = round_trip(seed, 500, 0.2, 0.05) {
                panic!("seed {seed}: {error}");
            }
        }
    }

    /// The retry budget is finite: an exchange of one message and its answer
    /// (COUNT, REQUEST_LIST, the final ACK) fails all 6 tries with p = 0.36⁶
    /// ≈ 0.2 % at 20 % loss each way. Over many seeds a few round trips may
    /// therefore fail, but only by running out of tries, never with a wrong
    /// or partial list (checked inside `round_trip`) or a panic.
    #[test]
    fn over_many_seeds_lossy_transfers_fail_only_by_exhausting_the_retry_budget() {
        let seeds = 300;
        let mut failures = 0;
        for seed in 1000..1000 + seeds {
            match round_trip(seed, 500, 0.2, 0.05) {
                Ok(_) => {}
                Err(TransferError::Timeout { attempts: 6, .. }) => failures += 1,
                // A held MAV_MISSION_ERROR given as the reason for the same exhaustion.
                Err(TransferError::Rejected { result: MavMissionResult::MAV_MISSION_ERROR, .. }) => failures += 1,
                Err(other) => panic!("seed {seed}: failed other than by exhausting retries: {other}"),
            }
        }
        // About 0.3 % expected (two such exchanges per round trip, plus item 0).
        assert!(failures <= 3, "{failures} of {seeds} round trips failed");
    }
}
