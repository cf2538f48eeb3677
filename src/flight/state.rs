//! The inspection flight as a pure state machine:
//! `step(state, event, now) -> actions`, with time a parameter.
//!
//! The supervisor (`flight::supervisor`) turns the world into [`Event`]s
//! (preflight results, telemetry, camera reports, operator commands, the
//! link's liveness) and performs the [`Action`]s; everything that decides —
//! which phase comes next, when a ring is finished and which of its shots
//! must be taken again, when to return, whether a mode change was the
//! autopilot's own failsafe — is here, stepped by tests with a fake clock.
//!
//! Rules that come from how autopilots behave:
//! * A mode we did not ask for while flying (RTL, Land, Hold from the
//!   autopilot's battery, data-link or geofence failsafe, or a pilot taking
//!   over) is reported and followed, never fought: the agent stops
//!   commanding and waits for the landing.
//! * A lost link holds the bookkeeping: nothing is re-shot and no ring is
//!   closed while the autopilot cannot be heard; the autopilot's own
//!   data-link-loss action decides what the vehicle does.
//! * A missing shot is first re-requested (the camera tracker asks for
//!   CAMERA_IMAGE_CAPTURED again by index), and only after a grace period
//!   flown back to, before the next ring starts.
//! * The landing waits for the last rings: when the mission reaches its
//!   landing while a ring's grace period still runs with shots missing, the
//!   vehicle holds in the air until the grace is over, so a re-shoot is never
//!   sent to a vehicle already on the ground (where it cannot fly).

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

use crate::link::modes::FlightMode;

/// Seconds after a ring ends that re-requested image reports may still arrive.
pub const RESHOOT_GRACE_S: f64 = 1.5;
/// Attempts to re-shoot one capture before it is given up.
pub const RESHOOT_ATTEMPTS: u32 = 2;

/// One ring of the sortie being flown.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RingPlan {
    /// The plan's ring id.
    pub ring_id: usize,
    /// Plan capture indices in this sortie's upload, in flight order.
    pub captures: Vec<usize>,
    /// The mission sequence number of the ring's last capture item: the ring
    /// is over once MISSION_CURRENT passes it.
    pub last_seq: u16,
}

/// What the state machine knows of the sortie.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SortiePlan {
    /// Sortie index in the plan.
    pub sortie: usize,
    /// Rings in flight order.
    pub rings: Vec<RingPlan>,
    /// Items in the upload.
    pub total_items: u16,
}

impl SortiePlan {
    /// Every capture index of the sortie.
    pub fn captures(&self) -> impl Iterator<Item = usize> + '_ {
        self.rings.iter().flat_map(|r| r.captures.iter().copied())
    }
}

/// Why the vehicle is coming home early.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "reason", content = "detail", rename_all = "snake_case")]
pub enum ReturnReason {
    /// The battery reached the level that just gets it home with its reserve.
    LowBattery,
    /// The operator asked for RTL (resumable).
    Operator,
    /// The operator aborted the inspection.
    Abort,
    /// Telemetry showed a geofence, standoff or altitude violation.
    Safety(String),
    /// The autopilot changed mode on its own (a failsafe or a pilot).
    Autopilot(String),
}

/// Where the flight is.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "phase", rename_all = "snake_case")]
pub enum Phase {
    /// Checking the vehicle, its parameters and the plan.
    Preflight,
    /// Uploading and verifying the mission.
    Uploading,
    /// Arming.
    Arming,
    /// Starting the mission (takeoff is its first item).
    Starting,
    /// Flying the mission, shooting.
    Surveying,
    /// Mission paused; flying back to shots that are missing.
    Reshooting {
        /// Where the mission continues afterwards.
        resume_seq: u16,
    },
    /// Paused by the operator.
    Paused {
        /// Where the mission continues on resume.
        resume_seq: u16,
    },
    /// The autopilot cannot be heard.
    LinkLost {
        /// The phase to return to when it can.
        previous: Box<Phase>,
    },
    /// Holding where the mission's landing begins until the last rings'
    /// grace periods are over (their shots missing so far may still report).
    Settling {
        /// The landing item, where the mission continues afterwards.
        resume_seq: u16,
    },
    /// Flying the mission's own landing (its last items).
    Landing,
    /// Coming home before the mission's end.
    Returning {
        /// Why.
        #[serde(flatten)]
        reason: ReturnReason,
    },
    /// On the ground, dataset closed.
    Finished {
        /// Every planned capture of the sortie was taken.
        complete: bool,
        /// Why the flight ended early, if it did.
        early: Option<ReturnReason>,
    },
    /// Stopped before takeoff.
    Failed {
        /// Why.
        reason: String,
    },
}

impl Phase {
    /// The phase's name, as published on MQTT.
    pub fn name(&self) -> &'static str {
        match self {
            Phase::Preflight => "preflight",
            Phase::Uploading => "uploading",
            Phase::Arming => "arming",
            Phase::Starting => "starting",
            Phase::Surveying => "surveying",
            Phase::Reshooting { .. } => "reshooting",
            Phase::Paused { .. } => "paused",
            Phase::LinkLost { .. } => "link_lost",
            Phase::Settling { .. } => "settling",
            Phase::Landing => "landing",
            Phase::Returning { .. } => "returning",
            Phase::Finished { .. } => "finished",
            Phase::Failed { .. } => "failed",
        }
    }

    /// Whether the vehicle may be in the air.
    pub fn airborne(&self) -> bool {
        matches!(
            self,
            Phase::Starting
                | Phase::Surveying
                | Phase::Reshooting { .. }
                | Phase::Paused { .. }
                | Phase::LinkLost { .. }
                | Phase::Settling { .. }
                | Phase::Landing
                | Phase::Returning { .. }
        )
    }

    /// Whether the flight is over.
    pub fn is_final(&self) -> bool {
        matches!(self, Phase::Finished { .. } | Phase::Failed { .. })
    }
}

/// An operator command (from MQTT, already authenticated).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Operator {
    /// Hold position; bookkeeping continues.
    Pause,
    /// Continue the mission from where it was paused.
    Resume,
    /// Come home; the dataset stays open for the next sortie.
    ReturnToLaunch,
    /// Come home and end the inspection.
    Abort,
}

/// Something that happened.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Preflight checks passed.
    PreflightPassed,
    /// An action before takeoff failed (preflight, upload, arm, start).
    Refused(String),
    /// The mission is on the vehicle and verified.
    Uploaded,
    /// The vehicle is armed.
    Armed,
    /// The vehicle accepted MISSION_START.
    MissionStarted,
    /// MISSION_CURRENT moved.
    MissionProgress {
        /// The item being flown.
        current_seq: u16,
    },
    /// The autopilot's flight mode, as its heartbeat reports it.
    Mode(FlightMode),
    /// A frame was tagged and stored for this capture.
    FrameStored {
        /// Plan capture index.
        capture_index: usize,
    },
    /// A re-shoot attempt finished (stored or not: the store comes as
    /// [`Event::FrameStored`] before this).
    ReshootDone {
        /// Plan capture index.
        capture_index: usize,
    },
    /// The battery reached the return threshold.
    BatteryLow {
        /// Remaining charge, percent.
        remaining_pct: f64,
    },
    /// The autopilot's heartbeat stopped.
    LinkLost,
    /// The autopilot's heartbeat is back.
    LinkRecovered,
    /// Telemetry shows the vehicle outside its envelope.
    SafetyViolation(String),
    /// The vehicle is on the ground and disarmed after flying.
    Landed,
    /// An operator command.
    Operator(Operator),
    /// Time passed.
    Tick,
}

/// Something the supervisor must do.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "action", rename_all = "snake_case")]
pub enum Action {
    /// Run the preflight checks.
    Preflight,
    /// Upload and verify the mission.
    Upload,
    /// Arm.
    Arm,
    /// Start the mission.
    StartMission,
    /// Hold position (pause the mission).
    Hold,
    /// Continue the mission from `seq`.
    ResumeMission {
        /// Item to continue from.
        seq: u16,
    },
    /// Fly back to a planned capture pose and shoot it again.
    Reshoot {
        /// Plan capture index.
        capture_index: usize,
    },
    /// Command RTL.
    ReturnToLaunch,
    /// Tell the ground (MQTT event, log).
    Report {
        /// Event kind (`ring_complete`, `failsafe`, …).
        kind: String,
        /// Human-readable detail.
        message: String,
    },
    /// Answer an operator command.
    Acknowledge {
        /// Whether it was carried out.
        accepted: bool,
        /// Why not, or what was done.
        reason: String,
    },
    /// Close the dataset and publish the result.
    Finish,
}

fn report(kind: &str, message: impl Into<String>) -> Action {
    Action::Report { kind: kind.to_string(), message: message.into() }
}

/// The machine's state.
#[derive(Debug, Clone, Serialize)]
pub struct FlightState {
    /// The phase.
    pub phase: Phase,
    /// The sortie.
    pub plan: SortiePlan,
    /// Captures stored (this sortie's and earlier ones').
    pub stored: BTreeSet<usize>,
    /// The mission item being flown.
    pub current_seq: u16,
    /// Rings whose end has been seen (index into `plan.rings`) and when.
    closed_rings: BTreeMap<usize, f64>,
    /// Rings whose missing shots have been handled.
    settled_rings: BTreeSet<usize>,
    /// Captures queued for re-shooting.
    reshoot_queue: Vec<usize>,
    /// Re-shoot attempts per capture.
    reshoot_attempts: BTreeMap<usize, u32>,
    /// Captures given up on.
    pub given_up: BTreeSet<usize>,
    /// The first capture not stored when the flight ended early: where the
    /// next sortie starts.
    pub resume_capture: Option<usize>,
}

impl FlightState {
    /// A flight about to start preflight; `stored` are captures an earlier
    /// run already has (resume).
    pub fn new(plan: SortiePlan, stored: BTreeSet<usize>) -> (Self, Vec<Action>) {
        let state = FlightState {
            phase: Phase::Preflight,
            plan,
            stored,
            current_seq: 0,
            closed_rings: BTreeMap::new(),
            settled_rings: BTreeSet::new(),
            reshoot_queue: Vec::new(),
            reshoot_attempts: BTreeMap::new(),
            given_up: BTreeSet::new(),
            resume_capture: None,
        };
        (state, vec![Action::Preflight])
    }

    /// A flight joined in the air (the agent restarted mid-mission).
    /// Rings already behind the vehicle get the usual grace period from
    /// `now_s` for the camera's re-requested reports to arrive.
    pub fn joined_in_flight(plan: SortiePlan, stored: BTreeSet<usize>, current_seq: u16, now_s: f64) -> Self {
        let (mut state, _) = FlightState::new(plan, stored);
        state.phase = Phase::Surveying;
        state.current_seq = current_seq;
        state.close_passed_rings(now_s);
        state
    }

    /// Captures of the sortie not stored.
    pub fn missing(&self) -> Vec<usize> {
        self.plan.captures().filter(|c| !self.stored.contains(c)).collect()
    }

    /// Applies one event at `now_s`; returns what to do.
    pub fn step(&mut self, event: Event, now_s: f64) -> Vec<Action> {
        let mut actions = Vec::new();
        match event {
            Event::PreflightPassed if self.phase == Phase::Preflight => {
                self.phase = Phase::Uploading;
                actions.push(Action::Upload);
            }
            Event::Uploaded if self.phase == Phase::Uploading => {
                self.phase = Phase::Arming;
                actions.push(Action::Arm);
            }
            Event::Armed if self.phase == Phase::Arming => {
                self.phase = Phase::Starting;
                actions.push(Action::StartMission);
            }
            Event::MissionStarted if self.phase == Phase::Starting => {
                self.phase = Phase::Surveying;
                actions.push(report("mission_started", format!("sortie {} started", self.plan.sortie)));
            }
            // A refused start leaves the vehicle on the ground (the
            // supervisor counts a start the vehicle took as started).
            Event::Refused(reason)
                if (!self.phase.airborne() || self.phase == Phase::Starting) && !self.phase.is_final() =>
            {
                actions.push(report("refused", format!("{}: {reason}", self.phase.name())));
                self.phase = Phase::Failed { reason };
                actions.push(Action::Finish);
            }
            Event::Refused(reason) if self.phase.airborne() => {
                // A command in the air failed (hold, resume, reshoot); say so
                // and leave the vehicle to its autopilot.
                actions.push(report("command_failed", reason));
            }
            Event::MissionProgress { current_seq } => self.on_progress(current_seq, now_s, &mut actions),
            Event::FrameStored { capture_index } => {
                self.stored.insert(capture_index);
            }
            Event::ReshootDone { capture_index } => self.on_reshoot_done(capture_index, &mut actions),
            Event::Mode(mode) => self.on_mode(mode, &mut actions),
            Event::BatteryLow { remaining_pct }
                if self.phase.airborne() && !matches!(self.phase, Phase::Returning { .. } | Phase::Landing) =>
            {
                self.go_home(ReturnReason::LowBattery, &mut actions);
                actions.push(report(
                    "failsafe",
                    format!("battery at {remaining_pct:.0} %: returning; the next sortie resumes the coverage"),
                ));
            }
            Event::LinkLost if self.phase.airborne() && !matches!(self.phase, Phase::LinkLost { .. }) => {
                let previous = Box::new(self.phase.clone());
                self.phase = Phase::LinkLost { previous };
                actions.push(report("link_lost", "autopilot heartbeat lost: capture bookkeeping on hold"));
            }
            Event::LinkRecovered => {
                if let Phase::LinkLost { previous } = &self.phase {
                    self.phase = (**previous).clone();
                    actions.push(report("link_recovered", "autopilot heartbeat back"));
                }
            }
            Event::SafetyViolation(what)
                if self.phase.airborne() && !matches!(self.phase, Phase::Returning { .. } | Phase::Landing) =>
            {
                actions.push(Action::Hold);
                actions.push(report("failsafe", format!("{what}: holding, then returning")));
                self.go_home(ReturnReason::Safety(what), &mut actions);
            }
            Event::Landed if self.phase.airborne() => {
                let early = match &self.phase {
                    Phase::Returning { reason } => Some(reason.clone()),
                    // Down during the hold before the landing: the mission's
                    // own landing came early (the autopilot's choice).
                    Phase::Landing | Phase::Settling { .. } => None,
                    // On the ground without a return: the autopilot landed it.
                    _ => Some(ReturnReason::Autopilot("landed".to_string())),
                };
                if early.is_some() && early != Some(ReturnReason::Abort) {
                    self.resume_capture = self.missing().first().copied();
                }
                let complete = self.missing().is_empty();
                self.phase = Phase::Finished { complete, early };
                actions.push(Action::Finish);
            }
            Event::Operator(command) => self.on_operator(command, &mut actions),
            Event::Tick => self.on_tick(now_s, &mut actions),
            _ => {}
        }
        actions
    }

    fn on_progress(&mut self, current_seq: u16, now_s: f64, actions: &mut Vec<Action>) {
        if current_seq == self.current_seq {
            return;
        }
        self.current_seq = current_seq;
        if matches!(self.phase, Phase::Surveying) && current_seq + 1 >= self.plan.total_items {
            // The last item is the landing (or RTL) of the mission itself.
            self.phase = Phase::Landing;
        }
        if matches!(self.phase, Phase::Surveying | Phase::Landing) {
            self.close_passed_rings(now_s);
            self.on_tick(now_s, actions);
        }
    }

    /// Whether a ring is closed, not yet settled, and has shots missing.
    fn unsettled_with_missing(&self) -> bool {
        self.closed_rings.keys().any(|i| {
            !self.settled_rings.contains(i) && self.plan.rings[*i].captures.iter().any(|c| !self.stored.contains(c))
        })
    }

    fn close_passed_rings(&mut self, now_s: f64) {
        for (i, ring) in self.plan.rings.iter().enumerate() {
            if self.current_seq > ring.last_seq && !self.closed_rings.contains_key(&i) {
                self.closed_rings.insert(i, now_s);
            }
        }
    }

    fn on_tick(&mut self, now_s: f64, actions: &mut Vec<Action>) {
        if !matches!(self.phase, Phase::Surveying | Phase::Landing | Phase::Settling { .. }) {
            return;
        }
        let due: Vec<usize> = self
            .closed_rings
            .iter()
            .filter(|(i, closed_s)| !self.settled_rings.contains(i) && now_s - **closed_s >= RESHOOT_GRACE_S)
            .map(|(i, _)| *i)
            .collect();
        for i in due {
            self.settled_rings.insert(i);
            let ring = &self.plan.rings[i];
            let missing: Vec<usize> = ring.captures.iter().copied().filter(|c| !self.stored.contains(c)).collect();
            if missing.is_empty() {
                actions.push(report(
                    "ring_complete",
                    format!("ring {}: all {} captures stored", ring.ring_id, ring.captures.len()),
                ));
            } else {
                actions.push(report(
                    "ring_incomplete",
                    format!(
                        "ring {}: {} of {} captures missing: {missing:?}",
                        ring.ring_id,
                        missing.len(),
                        ring.captures.len()
                    ),
                ));
                self.reshoot_queue.extend(missing);
            }
        }
        match self.phase {
            // The last ring ends as the mission heads home: it is re-shot too.
            Phase::Surveying | Phase::Landing if !self.reshoot_queue.is_empty() => {
                let resume_seq = self.current_seq;
                self.phase = Phase::Reshooting { resume_seq };
                actions.push(Action::Hold);
                self.next_reshoot(actions);
            }
            // Landing now would leave no way back to shots that may still
            // turn out missing: hold until their grace is over.
            Phase::Landing if self.unsettled_with_missing() => {
                self.phase = Phase::Settling { resume_seq: self.current_seq };
                actions.push(Action::Hold);
                actions.push(report(
                    "landing_held",
                    format!(
                        "holding before the landing: waiting {RESHOOT_GRACE_S} s for the last rings' image reports"
                    ),
                ));
            }
            Phase::Settling { resume_seq } if !self.reshoot_queue.is_empty() => {
                // Already holding: fly the re-shoots from here.
                self.phase = Phase::Reshooting { resume_seq };
                self.next_reshoot(actions);
            }
            Phase::Settling { resume_seq } if !self.unsettled_with_missing() => {
                self.phase = Phase::Landing;
                actions.push(Action::ResumeMission { seq: resume_seq });
            }
            _ => {}
        }
    }

    fn next_reshoot(&mut self, actions: &mut Vec<Action>) {
        while let Some(&capture_index) = self.reshoot_queue.first() {
            if self.stored.contains(&capture_index) {
                self.reshoot_queue.remove(0);
                continue;
            }
            let attempts = self.reshoot_attempts.entry(capture_index).or_insert(0);
            if *attempts >= RESHOOT_ATTEMPTS {
                self.reshoot_queue.remove(0);
                self.given_up.insert(capture_index);
                actions.push(report(
                    "capture_given_up",
                    format!("capture {capture_index}: no image after {RESHOOT_ATTEMPTS} re-shoots"),
                ));
                continue;
            }
            *attempts += 1;
            actions.push(Action::Reshoot { capture_index });
            return;
        }
        if let Phase::Reshooting { resume_seq } = self.phase {
            self.phase = if resume_seq + 1 >= self.plan.total_items { Phase::Landing } else { Phase::Surveying };
            actions.push(Action::ResumeMission { seq: resume_seq });
        }
    }

    fn on_reshoot_done(&mut self, _capture_index: usize, actions: &mut Vec<Action>) {
        if matches!(self.phase, Phase::Reshooting { .. }) {
            self.next_reshoot(actions);
        }
    }

    fn on_mode(&mut self, mode: FlightMode, actions: &mut Vec<Action>) {
        let ours = match &self.phase {
            Phase::Surveying => mode == FlightMode::Mission,
            // The mission's own end: PX4 switches to AUTO.LAND or AUTO.RTL
            // for the last item and to AUTO.LOITER once down and disarmed;
            // ArduPilot stays in AUTO.
            Phase::Landing | Phase::Settling { .. } => {
                matches!(mode, FlightMode::Mission | FlightMode::Land | FlightMode::ReturnToLaunch | FlightMode::Hold)
            }
            // Hold while a command is in flight, Mission just after resuming.
            Phase::Reshooting { .. } | Phase::Paused { .. } => {
                matches!(mode, FlightMode::Hold | FlightMode::Mission | FlightMode::Offboard)
            }
            Phase::Returning { .. } => {
                matches!(mode, FlightMode::ReturnToLaunch | FlightMode::Land | FlightMode::Hold | FlightMode::Mission)
            }
            // Before takeoff and while unheard, modes say nothing about us.
            _ => true,
        };
        if !ours {
            let what = format!("autopilot switched to {mode:?} on its own");
            actions.push(report("autopilot_failsafe", format!("{what}: following it, not fighting it")));
            self.reshoot_queue.clear();
            self.phase = Phase::Returning { reason: ReturnReason::Autopilot(format!("{mode:?}")) };
        }
    }

    fn on_operator(&mut self, command: Operator, actions: &mut Vec<Action>) {
        let refuse = |actions: &mut Vec<Action>, phase: &Phase| {
            actions.push(Action::Acknowledge {
                accepted: false,
                reason: format!("{command:?} is not possible while {}", phase.name()),
            });
        };
        match command {
            Operator::Pause => match self.phase {
                Phase::Surveying => {
                    self.phase = Phase::Paused { resume_seq: self.current_seq };
                    actions.push(Action::Hold);
                    actions.push(Action::Acknowledge { accepted: true, reason: "holding".to_string() });
                }
                _ => refuse(actions, &self.phase),
            },
            Operator::Resume => match self.phase {
                Phase::Paused { resume_seq } => {
                    self.phase = Phase::Surveying;
                    actions.push(Action::ResumeMission { seq: resume_seq });
                    actions.push(Action::Acknowledge {
                        accepted: true,
                        reason: format!("mission resumed at item {resume_seq}"),
                    });
                }
                _ => refuse(actions, &self.phase),
            },
            Operator::ReturnToLaunch | Operator::Abort => {
                if self.phase.airborne() && !matches!(self.phase, Phase::LinkLost { .. }) {
                    let reason = if command == Operator::Abort { ReturnReason::Abort } else { ReturnReason::Operator };
                    self.go_home(reason, actions);
                    actions.push(Action::Acknowledge { accepted: true, reason: "returning to launch".to_string() });
                } else if !self.phase.airborne() && !self.phase.is_final() && command == Operator::Abort {
                    self.phase = Phase::Failed { reason: "aborted by the operator before takeoff".to_string() };
                    actions.push(Action::Acknowledge { accepted: true, reason: "aborted".to_string() });
                    actions.push(Action::Finish);
                } else {
                    refuse(actions, &self.phase);
                }
            }
        }
    }

    fn go_home(&mut self, reason: ReturnReason, actions: &mut Vec<Action>) {
        self.reshoot_queue.clear();
        self.phase = Phase::Returning { reason };
        actions.push(Action::ReturnToLaunch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two rings of three captures; items: takeoff 0, ring A capture items
    /// at 2, 4, 6, ring B at 8, 10, 12, land 13.
    fn plan() -> SortiePlan {
        SortiePlan {
            sortie: 0,
            rings: vec![
                RingPlan { ring_id: 0, captures: vec![0, 1, 2], last_seq: 6 },
                RingPlan { ring_id: 1, captures: vec![3, 4, 5], last_seq: 12 },
            ],
            total_items: 14,
        }
    }

    fn flying() -> FlightState {
        let (mut s, actions) = FlightState::new(plan(), BTreeSet::new());
        assert_eq!(actions, vec![Action::Preflight]);
        assert_eq!(s.step(Event::PreflightPassed, 0.0), vec![Action::Upload]);
        assert_eq!(s.step(Event::Uploaded, 0.0), vec![Action::Arm]);
        assert_eq!(s.step(Event::Armed, 0.0), vec![Action::StartMission]);
        s.step(Event::MissionStarted, 0.0);
        assert_eq!(s.phase, Phase::Surveying);
        s
    }

    /// In flight with ring A flown and reported long ago, and of ring B only
    /// capture 3 stored so far.
    fn ring_a_reported_and_capture_3_stored() -> FlightState {
        let mut s = flying();
        for c in [0, 1, 2, 3] {
            s.step(Event::FrameStored { capture_index: c }, 1.0);
        }
        s.step(Event::MissionProgress { current_seq: 7 }, 10.0);
        assert_eq!(kinds(&s.step(Event::Tick, 20.0)), vec!["ring_complete"]);
        s
    }

    fn has(actions: &[Action], wanted: &Action) -> bool {
        actions.contains(wanted)
    }

    fn kinds(actions: &[Action]) -> Vec<String> {
        actions
            .iter()
            .filter_map(|a| match a {
                Action::Report { kind, .. } => Some(kind.clone()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_refused_preflight_ends_the_flight_before_takeoff() {
        let (mut s, _) = FlightState::new(plan(), BTreeSet::new());
        let actions = s.step(Event::Refused("battery 40 %, plan needs 60 %".into()), 0.0);
        assert!(matches!(s.phase, Phase::Failed { .. }));
        assert!(has(&actions, &Action::Finish));
    }

    #[test]
    fn a_refused_mission_start_ends_the_flight_on_the_ground() {
        let (mut s, _) = FlightState::new(plan(), BTreeSet::new());
        for event in [Event::PreflightPassed, Event::Uploaded, Event::Armed] {
            s.step(event, 0.0);
        }
        assert_eq!(s.phase, Phase::Starting);
        let actions = s.step(Event::Refused("mission start: DENIED".into()), 1.0);
        assert!(matches!(&s.phase, Phase::Failed { reason } if reason.contains("DENIED")), "{:?}", s.phase);
        assert!(has(&actions, &Action::Finish));
    }

    #[test]
    fn a_complete_ring_is_reported_after_the_grace_period_and_nothing_is_reshot() {
        let mut s = flying();
        for c in 0..3 {
            s.step(Event::FrameStored { capture_index: c }, 1.0);
        }
        assert!(s.step(Event::MissionProgress { current_seq: 7 }, 10.0).is_empty());
        let actions = s.step(Event::Tick, 10.0 + RESHOOT_GRACE_S);
        assert_eq!(kinds(&actions), vec!["ring_complete"]);
        assert_eq!(s.phase, Phase::Surveying);
    }

    #[test]
    fn a_report_arriving_within_the_grace_period_avoids_the_reshoot() {
        let mut s = flying();
        s.step(Event::FrameStored { capture_index: 0 }, 1.0);
        s.step(Event::FrameStored { capture_index: 2 }, 1.0);
        s.step(Event::MissionProgress { current_seq: 7 }, 10.0);
        // The re-requested report for capture 1 lands a second later.
        s.step(Event::FrameStored { capture_index: 1 }, 11.0);
        let actions = s.step(Event::Tick, 10.0 + RESHOOT_GRACE_S);
        assert_eq!(kinds(&actions), vec!["ring_complete"]);
    }

    #[test]
    fn a_missing_capture_is_reshot_before_the_next_ring_then_the_mission_resumes_there() {
        let mut s = flying();
        s.step(Event::FrameStored { capture_index: 0 }, 1.0);
        s.step(Event::FrameStored { capture_index: 2 }, 1.0);
        s.step(Event::MissionProgress { current_seq: 7 }, 10.0);
        let actions = s.step(Event::Tick, 10.0 + RESHOOT_GRACE_S);
        assert!(has(&actions, &Action::Hold));
        assert!(has(&actions, &Action::Reshoot { capture_index: 1 }));
        assert_eq!(s.phase, Phase::Reshooting { resume_seq: 7 });
        // The vehicle holds for the re-shoot: not a failsafe.
        assert!(s.step(Event::Mode(FlightMode::Hold), 14.0).is_empty());
        s.step(Event::FrameStored { capture_index: 1 }, 20.0);
        let actions = s.step(Event::ReshootDone { capture_index: 1 }, 20.0);
        assert_eq!(actions, vec![Action::ResumeMission { seq: 7 }]);
        assert_eq!(s.phase, Phase::Surveying);
    }

    #[test]
    fn a_capture_that_fails_every_reshoot_is_given_up_and_the_mission_goes_on() {
        let mut s = flying();
        s.step(Event::FrameStored { capture_index: 0 }, 1.0);
        s.step(Event::FrameStored { capture_index: 1 }, 1.0);
        s.step(Event::MissionProgress { current_seq: 7 }, 10.0);
        let actions = s.step(Event::Tick, 14.0);
        assert!(has(&actions, &Action::Reshoot { capture_index: 2 }));
        let actions = s.step(Event::ReshootDone { capture_index: 2 }, 20.0);
        assert_eq!(actions, vec![Action::Reshoot { capture_index: 2 }]);
        let actions = s.step(Event::ReshootDone { capture_index: 2 }, 30.0);
        assert_eq!(kinds(&actions), vec!["capture_given_up"]);
        assert!(has(&actions, &Action::ResumeMission { seq: 7 }));
        assert!(s.given_up.contains(&2));
    }

    #[test]
    fn low_battery_returns_home_and_marks_the_first_missing_capture_for_the_next_sortie() {
        let mut s = flying();
        for c in 0..4 {
            s.step(Event::FrameStored { capture_index: c }, 1.0);
        }
        let actions = s.step(Event::BatteryLow { remaining_pct: 28.0 }, 50.0);
        assert!(has(&actions, &Action::ReturnToLaunch));
        assert_eq!(s.phase, Phase::Returning { reason: ReturnReason::LowBattery });
        // A second warning does not command RTL again.
        assert!(s.step(Event::BatteryLow { remaining_pct: 27.0 }, 51.0).is_empty());
        assert!(s.step(Event::Mode(FlightMode::ReturnToLaunch), 52.0).is_empty());
        let actions = s.step(Event::Landed, 90.0);
        assert!(has(&actions, &Action::Finish));
        assert_eq!(s.resume_capture, Some(4));
        assert_eq!(s.phase, Phase::Finished { complete: false, early: Some(ReturnReason::LowBattery) });
    }

    #[test]
    fn an_autopilot_rtl_is_reported_and_followed_not_fought() {
        let mut s = flying();
        s.step(Event::MissionProgress { current_seq: 3 }, 5.0);
        let actions = s.step(Event::Mode(FlightMode::ReturnToLaunch), 6.0);
        assert_eq!(kinds(&actions), vec!["autopilot_failsafe"]);
        assert!(!actions.iter().any(|a| matches!(a, Action::ResumeMission { .. } | Action::Hold)));
        assert!(matches!(s.phase, Phase::Returning { reason: ReturnReason::Autopilot(_) }));
    }

    #[test]
    fn the_missions_own_landing_is_not_a_failsafe() {
        let mut s = flying();
        for c in 0..6 {
            s.step(Event::FrameStored { capture_index: c }, 1.0);
        }
        s.step(Event::MissionProgress { current_seq: 13 }, 60.0);
        assert_eq!(s.phase, Phase::Landing);
        assert!(s.step(Event::Mode(FlightMode::Land), 61.0).is_empty());
        let actions = s.step(Event::Tick, 60.0 + RESHOOT_GRACE_S);
        assert_eq!(kinds(&actions), vec!["ring_complete", "ring_complete"]);
        s.step(Event::Landed, 80.0);
        assert_eq!(s.phase, Phase::Finished { complete: true, early: None });
    }

    #[test]
    fn the_last_ring_is_reshot_on_the_way_home_and_the_landing_resumes() {
        let mut s = flying();
        for c in [0, 1, 2, 3, 4] {
            s.step(Event::FrameStored { capture_index: c }, 1.0);
        }
        let actions = s.step(Event::MissionProgress { current_seq: 13 }, 60.0);
        // The landing waits in the air for the last ring's grace period.
        assert!(has(&actions, &Action::Hold), "{actions:?}");
        assert_eq!(kinds(&actions), vec!["landing_held"]);
        assert_eq!(s.phase, Phase::Settling { resume_seq: 13 });
        assert!(s.step(Event::Mode(FlightMode::Hold), 60.5).is_empty());
        let actions = s.step(Event::Tick, 60.0 + RESHOOT_GRACE_S);
        assert!(has(&actions, &Action::Reshoot { capture_index: 5 }));
        assert_eq!(s.phase, Phase::Reshooting { resume_seq: 13 });
        s.step(Event::FrameStored { capture_index: 5 }, 70.0);
        let actions = s.step(Event::ReshootDone { capture_index: 5 }, 70.0);
        assert_eq!(actions, vec![Action::ResumeMission { seq: 13 }]);
        assert_eq!(s.phase, Phase::Landing);
        s.step(Event::Landed, 90.0);
        assert_eq!(s.phase, Phase::Finished { complete: true, early: None });
    }

    #[test]
    fn shots_reported_during_the_hold_before_the_landing_resume_it_without_a_reshoot() {
        let mut s = ring_a_reported_and_capture_3_stored();
        s.step(Event::MissionProgress { current_seq: 13 }, 60.0);
        assert_eq!(s.phase, Phase::Settling { resume_seq: 13 });
        // The camera's late reports come in while the vehicle holds.
        s.step(Event::FrameStored { capture_index: 4 }, 60.4);
        assert!(s.step(Event::Tick, 60.5).is_empty(), "one shot is still missing: keep holding");
        s.step(Event::FrameStored { capture_index: 5 }, 60.8);
        let actions = s.step(Event::Tick, 60.9);
        assert_eq!(actions, vec![Action::ResumeMission { seq: 13 }]);
        assert_eq!(s.phase, Phase::Landing);
        // The ring is still reported once its grace is over, and nothing is re-shot.
        let actions = s.step(Event::Tick, 60.0 + RESHOOT_GRACE_S);
        assert_eq!(kinds(&actions), vec!["ring_complete"]);
        assert!(!actions.iter().any(|a| matches!(a, Action::Reshoot { .. })), "{actions:?}");
    }

    #[test]
    fn a_ring_in_its_grace_when_the_landing_starts_is_reshot_before_the_vehicle_descends() {
        // Ring B's last shot is flown at item 12 and the landing starts at 13
        // before its grace is over (an accelerated clock, a slow camera): the
        // re-shoot must be flown from the air, not sent to a landed vehicle.
        let mut s = ring_a_reported_and_capture_3_stored();
        s.step(Event::MissionProgress { current_seq: 13 }, 60.2);
        assert_eq!(s.phase, Phase::Settling { resume_seq: 13 });
        // Without a hold the vehicle would be down by now; it is still up.
        assert!(s.step(Event::Tick, 61.0).is_empty());
        let actions = s.step(Event::Tick, 60.2 + RESHOOT_GRACE_S);
        assert_eq!(kinds(&actions), vec!["ring_incomplete"]);
        assert!(has(&actions, &Action::Reshoot { capture_index: 4 }));
        assert!(!has(&actions, &Action::Hold), "already holding: {actions:?}");
        s.step(Event::FrameStored { capture_index: 4 }, 70.0);
        let actions = s.step(Event::ReshootDone { capture_index: 4 }, 70.0);
        assert_eq!(actions, vec![Action::Reshoot { capture_index: 5 }]);
        s.step(Event::FrameStored { capture_index: 5 }, 80.0);
        let actions = s.step(Event::ReshootDone { capture_index: 5 }, 80.0);
        assert_eq!(actions, vec![Action::ResumeMission { seq: 13 }]);
        assert_eq!(s.phase, Phase::Landing);
    }

    #[test]
    fn touching_down_during_the_hold_before_the_landing_ends_the_flight_as_the_missions_own_landing() {
        let mut s = flying();
        for c in [0, 1, 2, 3, 4] {
            s.step(Event::FrameStored { capture_index: c }, 1.0);
        }
        s.step(Event::MissionProgress { current_seq: 13 }, 60.0);
        assert!(matches!(s.phase, Phase::Settling { .. }));
        s.step(Event::Landed, 61.0);
        assert_eq!(s.phase, Phase::Finished { complete: false, early: None });
    }

    #[test]
    fn a_lost_link_holds_ring_bookkeeping_until_it_recovers() {
        let mut s = flying();
        s.step(Event::MissionProgress { current_seq: 7 }, 10.0);
        s.step(Event::LinkLost, 11.0);
        assert!(matches!(s.phase, Phase::LinkLost { .. }));
        // No re-shoot while unheard, however long.
        let actions = s.step(Event::Tick, 30.0);
        assert!(actions.is_empty());
        s.step(Event::LinkRecovered, 31.0);
        assert_eq!(s.phase, Phase::Surveying);
        let actions = s.step(Event::Tick, 31.0);
        assert!(has(&actions, &Action::Reshoot { capture_index: 0 }));
    }

    #[test]
    fn a_safety_violation_holds_then_returns() {
        let mut s = flying();
        let actions = s.step(Event::SafetyViolation("2.1 m from the structure (minimum 2.5 m)".into()), 5.0);
        let hold = actions.iter().position(|a| *a == Action::Hold);
        let rtl = actions.iter().position(|a| *a == Action::ReturnToLaunch);
        assert!(hold.is_some() && rtl.is_some() && hold < rtl, "{actions:?}");
    }

    #[test]
    fn operator_pause_and_resume_continue_from_the_paused_item() {
        let mut s = flying();
        s.step(Event::MissionProgress { current_seq: 4 }, 5.0);
        let actions = s.step(Event::Operator(Operator::Pause), 6.0);
        assert!(has(&actions, &Action::Hold));
        assert_eq!(s.phase, Phase::Paused { resume_seq: 4 });
        let actions = s.step(Event::Operator(Operator::Resume), 9.0);
        assert!(has(&actions, &Action::ResumeMission { seq: 4 }));
    }

    #[test]
    fn an_operator_command_that_does_not_fit_the_phase_is_refused_with_a_reason() {
        let mut s = flying();
        let actions = s.step(Event::Operator(Operator::Resume), 1.0);
        assert!(
            matches!(&actions[..], [Action::Acknowledge { accepted: false, reason }] if reason.contains("surveying"))
        );
    }

    #[test]
    fn abort_returns_and_leaves_no_resume_point() {
        let mut s = flying();
        s.step(Event::Operator(Operator::Abort), 1.0);
        s.step(Event::Landed, 30.0);
        assert_eq!(s.resume_capture, None);
        assert!(matches!(s.phase, Phase::Finished { early: Some(ReturnReason::Abort), .. }));
    }

    #[test]
    fn joining_a_flight_in_the_air_checks_the_rings_already_flown() {
        let stored: BTreeSet<usize> = [0, 2].into_iter().collect();
        let mut s = FlightState::joined_in_flight(plan(), stored, 9, 100.0);
        assert!(s.step(Event::Tick, 101.0).is_empty());
        let actions = s.step(Event::Tick, 100.0 + RESHOOT_GRACE_S);
        assert!(has(&actions, &Action::Reshoot { capture_index: 1 }));
    }
}
