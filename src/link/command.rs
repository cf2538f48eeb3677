//! The MAVLink command protocol (<https://mavlink.io/en/services/command.html>)
//! as an I/O-free [`Engine`]: one COMMAND_LONG or COMMAND_INT, retried until
//! the target's COMMAND_ACK for that command arrives, and every MAV_RESULT
//! mapped to a typed outcome.
//!
//! ```text
//!   us                                         target
//!   COMMAND_LONG confirmation 0  ───────────▶  (lost)
//!       … `timeout` passes without an ACK …
//!   COMMAND_LONG confirmation 1  ───────────▶
//!                                ◀───────────  COMMAND_ACK IN_PROGRESS, progress 40
//!       … no more re-sends; wait up to `in_progress_timeout` for the next ACK …
//!                                ◀───────────  COMMAND_ACK ACCEPTED        → Ready(Ok)
//! ```
//!
//! * Re-sends of COMMAND_LONG count `confirmation` up (0, 1, 2, …), so a
//!   vehicle that did act on an earlier copy whose ACK was lost can tell a
//!   re-send from a new command. COMMAND_INT has no such field and is re-sent
//!   unchanged.
//! * MAV_RESULT_IN_PROGRESS means the vehicle has taken the command up and
//!   will report again; re-sending then could restart a long action, so the
//!   engine stops re-sending and only moves its deadline on with every
//!   progress report. Silence after that is [`CommandError::StalledInProgress`].
//! * ACKs for other commands, and ACKs from components other than the
//!   target, are ignored (an autopilot streams ACKs for everyone's commands;
//!   a camera on the same system answers its own). A target component of 0
//!   (broadcast) accepts the ACK from any component of the target system.
//!   The driver drops messages addressed to other ground stations before
//!   they reach the engine.
//! * MAV_RESULT_COMMAND_INT_ONLY and MAV_RESULT_COMMAND_LONG_ONLY are typed
//!   errors, not silent conversions: the caller re-issues the other form,
//!   because only it knows how to express the position (float degrees in
//!   `param5/6` versus degrees × 10⁷ in `x/y`).

use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{COMMAND_INT_DATA, COMMAND_LONG_DATA, MavCmd, MavFrame, MavMessage, MavResult};
use thiserror::Error;

use super::engine::{Component, Engine, Outbox, Poll};

/// Timing of one command exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CommandConfig {
    /// How long to wait for a COMMAND_ACK before re-sending (default 1.5 s,
    /// the command protocol's suggested timeout).
    pub timeout: Duration,
    /// Re-sends after the first send before giving up (default 5), so at most
    /// `1 + retries` copies go out.
    pub retries: u8,
    /// How long to wait for the next ACK after a MAV_RESULT_IN_PROGRESS
    /// report (default 3 s); every progress report restarts this wait.
    pub in_progress_timeout: Duration,
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self { timeout: Duration::from_millis(1500), retries: 5, in_progress_timeout: Duration::from_secs(3) }
    }
}

/// Which message carries the command, with its parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CommandKind {
    /// COMMAND_LONG: seven float parameters (`param1..param7`).
    Long {
        /// `param1..param7`; positions go in 5..7 as float degrees and metres.
        params: [f32; 7],
    },
    /// COMMAND_INT: four float parameters and a position in `frame`.
    Int {
        /// The frame of `x`, `y`, `z`.
        frame: MavFrame,
        /// `param1..param4`.
        params: [f32; 4],
        /// Latitude in degrees × 10⁷ (global frames) or local x in metres × 10⁴.
        x: i32,
        /// Longitude in degrees × 10⁷ (global frames) or local y in metres × 10⁴.
        y: i32,
        /// Altitude in metres (meaning set by `frame`).
        z: f32,
    },
}

impl CommandKind {
    /// A COMMAND_LONG with these seven parameters.
    pub const fn long(params: [f32; 7]) -> Self {
        Self::Long { params }
    }
}

/// A command the target accepted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CommandAck {
    /// The ACK's `result_param2` (command-specific; 0 when unused).
    pub result_param2: i32,
    /// The last progress an IN_PROGRESS ACK reported, in percent (`None`
    /// when there was none, or the vehicle said the progress is unknown).
    pub progress_percent: Option<u8>,
    /// How many copies of the command were sent.
    pub attempts: u8,
}

/// Why a command did not succeed; every MAV_RESULT other than ACCEPTED and
/// IN_PROGRESS has its own variant.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum CommandError {
    /// MAV_RESULT_TEMPORARILY_REJECTED: valid, but not now (e.g. still initialising).
    #[error("{command:?} temporarily rejected by {target} (COMMAND_ACK MAV_RESULT_TEMPORARILY_REJECTED); retry later")]
    TemporarilyRejected {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_DENIED: invalid parameters or not allowed in this state.
    #[error("{command:?} denied by {target} (COMMAND_ACK MAV_RESULT_DENIED)")]
    Denied {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_UNSUPPORTED: the target does not know this command.
    #[error("{command:?} unsupported by {target} (COMMAND_ACK MAV_RESULT_UNSUPPORTED)")]
    Unsupported {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_FAILED: executing the command failed.
    #[error("{command:?} failed on {target} (COMMAND_ACK MAV_RESULT_FAILED)")]
    Failed {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_CANCELLED: a long-running command was cancelled.
    #[error("{command:?} cancelled on {target} (COMMAND_ACK MAV_RESULT_CANCELLED)")]
    Cancelled {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_COMMAND_LONG_ONLY: send it as COMMAND_LONG instead.
    #[error("{command:?} must be sent as COMMAND_LONG to {target} (COMMAND_ACK MAV_RESULT_COMMAND_LONG_ONLY)")]
    CommandLongOnly {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_COMMAND_INT_ONLY: send it as COMMAND_INT instead.
    #[error("{command:?} must be sent as COMMAND_INT to {target} (COMMAND_ACK MAV_RESULT_COMMAND_INT_ONLY)")]
    CommandIntOnly {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME: the COMMAND_INT frame is not supported.
    #[error(
        "{command:?} refused by {target}: frame not supported (COMMAND_ACK MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME)"
    )]
    UnsupportedFrame {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// MAV_RESULT_NOT_IN_CONTROL: another system holds control of the target.
    #[error("{command:?} refused by {target}: we are not in control (COMMAND_ACK MAV_RESULT_NOT_IN_CONTROL)")]
    NotInControl {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
    },
    /// No COMMAND_ACK for the command after every copy was sent.
    #[error("{command:?} got no COMMAND_ACK from {target} after {attempts} attempts")]
    Timeout {
        /// The command.
        command: MavCmd,
        /// Whom it was sent to.
        target: Component,
        /// Copies sent.
        attempts: u8,
    },
    /// The target reported MAV_RESULT_IN_PROGRESS, then fell silent.
    #[error(
        "{command:?} reported MAV_RESULT_IN_PROGRESS by {target} (last progress {}), then no COMMAND_ACK within the in-progress timeout",
        progress_text(*.progress_percent)
    )]
    StalledInProgress {
        /// The command.
        command: MavCmd,
        /// Who answered.
        target: Component,
        /// The last progress reported, in percent.
        progress_percent: Option<u8>,
    },
}

fn progress_text(progress_percent: Option<u8>) -> String {
    match progress_percent {
        Some(p) => format!("{p} %"),
        None => "unknown".to_owned(),
    }
}

/// One command sent to `target` until acknowledged (see the module doc).
#[derive(Debug)]
pub struct CommandEngine {
    target: Component,
    command: MavCmd,
    kind: CommandKind,
    config: CommandConfig,
    /// Copies sent so far (0 before the first poll).
    attempts: u8,
    deadline: Option<Instant>,
    in_progress: bool,
    progress_percent: Option<u8>,
    outcome: Option<Result<CommandAck, CommandError>>,
    finished: bool,
}

impl CommandEngine {
    /// A command for `target`; nothing is sent before the first [`Engine::poll`].
    pub fn new(target: Component, command: MavCmd, kind: CommandKind, config: CommandConfig) -> Self {
        Self {
            target,
            command,
            kind,
            config,
            attempts: 0,
            deadline: None,
            in_progress: false,
            progress_percent: None,
            outcome: None,
            finished: false,
        }
    }

    /// The command this engine sends.
    pub fn command(&self) -> MavCmd {
        self.command
    }

    /// The latest progress an IN_PROGRESS ACK reported, in percent, for a
    /// driver that shows progress while the command runs.
    pub fn progress_percent(&self) -> Option<u8> {
        self.progress_percent
    }

    fn send(&mut self, out: &mut Outbox) {
        let Component { system_id: target_system, component_id: target_component } = self.target;
        let message = match self.kind {
            CommandKind::Long { params: p } => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command: self.command,
                target_system,
                target_component,
                // The first copy carries 0, each re-send one more.
                confirmation: self.attempts,
            }),
            CommandKind::Int { frame, params: p, x, y, z } => MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                x,
                y,
                z,
                command: self.command,
                target_system,
                target_component,
                frame,
                current: 0,
                autocontinue: 0,
            }),
        };
        out.push(message);
        self.attempts = self.attempts.saturating_add(1);
    }

    fn refusal(&self, result: MavResult) -> Result<(), CommandError> {
        let (command, target) = (self.command, self.target);
        Err(match result {
            MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS => return Ok(()),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED => CommandError::TemporarilyRejected { command, target },
            MavResult::MAV_RESULT_DENIED => CommandError::Denied { command, target },
            MavResult::MAV_RESULT_UNSUPPORTED => CommandError::Unsupported { command, target },
            MavResult::MAV_RESULT_FAILED => CommandError::Failed { command, target },
            MavResult::MAV_RESULT_CANCELLED => CommandError::Cancelled { command, target },
            MavResult::MAV_RESULT_COMMAND_LONG_ONLY => CommandError::CommandLongOnly { command, target },
            MavResult::MAV_RESULT_COMMAND_INT_ONLY => CommandError::CommandIntOnly { command, target },
            MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME => CommandError::UnsupportedFrame { command, target },
            MavResult::MAV_RESULT_NOT_IN_CONTROL => CommandError::NotInControl { command, target },
        })
    }
}

impl Engine for CommandEngine {
    type Output = CommandAck;
    type Error = CommandError;

    fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant, _out: &mut Outbox) {
        let MavMessage::COMMAND_ACK(ack) = message else {
            return;
        };
        // Before the first send any ACK is stale; after the outcome nothing matters.
        if self.attempts == 0 || self.outcome.is_some() || self.finished {
            return;
        }
        if ack.command != self.command || !from.is_addressed_by(self.target.system_id, self.target.component_id) {
            return;
        }
        if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
            self.in_progress = true;
            // 255 is the protocol's "progress unknown".
            self.progress_percent = (ack.progress != u8::MAX).then_some(ack.progress);
            self.deadline = Some(now + self.config.in_progress_timeout);
            return;
        }
        self.outcome = Some(self.refusal(ack.result).map(|()| CommandAck {
            result_param2: ack.result_param2,
            progress_percent: self.progress_percent,
            attempts: self.attempts,
        }));
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<CommandAck, CommandError> {
        if self.finished {
            return Poll::Pending { wake_at: None };
        }
        if let Some(outcome) = self.outcome.take() {
            self.finished = true;
            return Poll::Ready(outcome);
        }
        match self.deadline {
            None => {
                self.send(out);
                self.deadline = Some(now + self.config.timeout);
            }
            Some(deadline) if now >= deadline => {
                let (command, target) = (self.command, self.target);
                let failure = if self.in_progress {
                    Some(CommandError::StalledInProgress { command, target, progress_percent: self.progress_percent })
                } else if self.attempts > self.config.retries {
                    Some(CommandError::Timeout { command, target, attempts: self.attempts })
                } else {
                    None
                };
                if let Some(error) = failure {
                    self.finished = true;
                    return Poll::Ready(Err(error));
                }
                self.send(out);
                self.deadline = Some(now + self.config.timeout);
            }
            Some(_) => {}
        }
        Poll::Pending { wake_at: self.deadline }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::COMMAND_ACK_DATA;

    const VEHICLE: Component = Component::new(1, 1);
    const ARM: MavCmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;

    fn arm() -> CommandEngine {
        CommandEngine::new(
            VEHICLE,
            ARM,
            CommandKind::long([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            CommandConfig::default(),
        )
    }

    fn ack(command: MavCmd, result: MavResult) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: 255,
            target_component: 190,
        })
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    fn confirmations(out: &Outbox) -> Vec<u8> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_LONG(c) => Some(c.confirmation),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn an_accepted_command_is_sent_once_and_reports_result_param2() {
        let t0 = Instant::now();
        let mut engine = arm();
        let mut out = Outbox::new();
        assert_eq!(engine.poll(t0, &mut out), Poll::Pending { wake_at: Some(ms(t0, 1500)) });
        let MavMessage::COMMAND_LONG(sent) = &out[0] else { panic!("expected COMMAND_LONG, got {:?}", out[0]) };
        assert_eq!((sent.command, sent.param1, sent.target_system, sent.target_component), (ARM, 1.0, 1, 1));
        let mut reply = ack(ARM, MavResult::MAV_RESULT_ACCEPTED);
        if let MavMessage::COMMAND_ACK(a) = &mut reply {
            a.result_param2 = 7;
        }
        engine.on_message(VEHICLE, &reply, ms(t0, 20), &mut out);
        assert_eq!(
            engine.poll(ms(t0, 20), &mut out),
            Poll::Ready(Ok(CommandAck { result_param2: 7, progress_percent: None, attempts: 1 }))
        );
        assert_eq!(out.len(), 1);
        // Spent: further polls do nothing.
        assert_eq!(engine.poll(ms(t0, 5000), &mut out), Poll::Pending { wake_at: None });
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn a_lost_ack_is_retried_with_confirmation_incremented() {
        let t0 = Instant::now();
        let mut engine = arm();
        let mut out = Outbox::new();
        engine.poll(t0, &mut out);
        engine.poll(ms(t0, 1499), &mut out);
        assert_eq!(confirmations(&out), vec![0], "no re-send before the timeout");
        engine.poll(ms(t0, 1500), &mut out);
        engine.poll(ms(t0, 3000), &mut out);
        assert_eq!(confirmations(&out), vec![0, 1, 2]);
        engine.on_message(VEHICLE, &ack(ARM, MavResult::MAV_RESULT_ACCEPTED), ms(t0, 3100), &mut out);
        assert!(matches!(engine.poll(ms(t0, 3100), &mut out), Poll::Ready(Ok(CommandAck { attempts: 3, .. }))));
    }

    #[test]
    fn all_acks_lost_times_out_after_exactly_one_plus_retries_attempts() {
        let t0 = Instant::now();
        let config = CommandConfig { retries: 3, ..CommandConfig::default() };
        let mut engine = CommandEngine::new(VEHICLE, ARM, CommandKind::long([0.0; 7]), config);
        let mut out = Outbox::new();
        let mut now = t0;
        let result = loop {
            match engine.poll(now, &mut out) {
                Poll::Pending { wake_at: Some(at) } => now = at,
                Poll::Pending { wake_at: None } => panic!("a command always has a deadline"),
                Poll::Ready(result) => break result,
            }
        };
        assert_eq!(confirmations(&out), vec![0, 1, 2, 3]);
        assert_eq!(result, Err(CommandError::Timeout { command: ARM, target: VEHICLE, attempts: 4 }));
        assert_eq!(now, ms(t0, 6000));
    }

    #[test]
    fn command_int_is_re_sent_unchanged() {
        let t0 = Instant::now();
        let kind = CommandKind::Int {
            frame: MavFrame::MAV_FRAME_GLOBAL,
            params: [-1.0, 0.0, 0.0, f32::NAN],
            x: 473_977_420,
            y: 85_455_940,
            z: 30.0,
        };
        let mut engine = CommandEngine::new(VEHICLE, MavCmd::MAV_CMD_DO_REPOSITION, kind, CommandConfig::default());
        let mut out = Outbox::new();
        engine.poll(t0, &mut out);
        engine.poll(ms(t0, 1500), &mut out);
        assert_eq!(out.len(), 2);
        let (MavMessage::COMMAND_INT(a), MavMessage::COMMAND_INT(b)) = (&out[0], &out[1]) else {
            panic!("expected two COMMAND_INT, got {out:?}")
        };
        assert_eq!((a.x, a.y, a.z, a.frame), (473_977_420, 85_455_940, 30.0, MavFrame::MAV_FRAME_GLOBAL));
        assert_eq!((a.x, a.y, a.z, a.frame, a.command), (b.x, b.y, b.z, b.frame, b.command));
    }

    #[test]
    fn in_progress_extends_the_wait_stops_re_sending_and_reports_progress() {
        let t0 = Instant::now();
        let mut engine = arm();
        let mut out = Outbox::new();
        engine.poll(t0, &mut out);
        let mut progress = ack(ARM, MavResult::MAV_RESULT_IN_PROGRESS);
        if let MavMessage::COMMAND_ACK(a) = &mut progress {
            a.progress = 40;
        }
        engine.on_message(VEHICLE, &progress, ms(t0, 1000), &mut out);
        assert_eq!(engine.progress_percent(), Some(40));
        // The 1.5 s ack timeout no longer applies: the wait runs to 1.0 + 3.0 s.
        assert_eq!(engine.poll(ms(t0, 1000), &mut out), Poll::Pending { wake_at: Some(ms(t0, 4000)) });
        assert_eq!(engine.poll(ms(t0, 1500), &mut out), Poll::Pending { wake_at: Some(ms(t0, 4000)) });
        engine.on_message(VEHICLE, &progress, ms(t0, 3500), &mut out);
        assert_eq!(engine.poll(ms(t0, 3500), &mut out), Poll::Pending { wake_at: Some(ms(t0, 6500)) });
        assert_eq!(out.len(), 1, "no re-send while in progress");
        engine.on_message(VEHICLE, &ack(ARM, MavResult::MAV_RESULT_ACCEPTED), ms(t0, 6000), &mut out);
        assert_eq!(
            engine.poll(ms(t0, 6000), &mut out),
            Poll::Ready(Ok(CommandAck { result_param2: 0, progress_percent: Some(40), attempts: 1 }))
        );
    }

    #[test]
    fn silence_after_in_progress_is_a_stalled_command() {
        let t0 = Instant::now();
        let mut engine = arm();
        let mut out = Outbox::new();
        engine.poll(t0, &mut out);
        let mut progress = ack(ARM, MavResult::MAV_RESULT_IN_PROGRESS);
        if let MavMessage::COMMAND_ACK(a) = &mut progress {
            a.progress = u8::MAX;
        }
        engine.on_message(VEHICLE, &progress, ms(t0, 100), &mut out);
        let Poll::Ready(Err(error)) = engine.poll(ms(t0, 3100), &mut out) else { panic!("expected a stalled command") };
        assert_eq!(error, CommandError::StalledInProgress { command: ARM, target: VEHICLE, progress_percent: None });
        assert!(error.to_string().contains("MAV_CMD_COMPONENT_ARM_DISARM"), "{error}");
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn every_mav_result_is_mapped_and_names_the_command() {
        let target = VEHICLE;
        let command = ARM;
        let cases = [
            (MavResult::MAV_RESULT_TEMPORARILY_REJECTED, CommandError::TemporarilyRejected { command, target }),
            (MavResult::MAV_RESULT_DENIED, CommandError::Denied { command, target }),
            (MavResult::MAV_RESULT_UNSUPPORTED, CommandError::Unsupported { command, target }),
            (MavResult::MAV_RESULT_FAILED, CommandError::Failed { command, target }),
            (MavResult::MAV_RESULT_CANCELLED, CommandError::Cancelled { command, target }),
            (MavResult::MAV_RESULT_COMMAND_LONG_ONLY, CommandError::CommandLongOnly { command, target }),
            (MavResult::MAV_RESULT_COMMAND_INT_ONLY, CommandError::CommandIntOnly { command, target }),
            (MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME, CommandError::UnsupportedFrame { command, target }),
            (MavResult::MAV_RESULT_NOT_IN_CONTROL, CommandError::NotInControl { command, target }),
        ];
        for (result, expected) in cases {
            let t0 = Instant::now();
            let mut engine = arm();
            let mut out = Outbox::new();
            engine.poll(t0, &mut out);
            engine.on_message(VEHICLE, &ack(ARM, result), ms(t0, 10), &mut out);
            let Poll::Ready(Err(error)) = engine.poll(ms(t0, 10), &mut out) else { panic!("{result:?} not an error") };
            assert_eq!(error, expected);
            let text = error.to_string();
            assert!(text.contains("MAV_CMD_COMPONENT_ARM_DISARM") && text.contains(&format!("{result:?}")), "{text}");
        }
    }

    #[test]
    fn acks_for_another_command_or_from_another_component_are_ignored() {
        let t0 = Instant::now();
        let mut engine = arm();
        let mut out = Outbox::new();
        engine.poll(t0, &mut out);
        let denied = ack(ARM, MavResult::MAV_RESULT_DENIED);
        engine.on_message(
            VEHICLE,
            &ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_DENIED),
            ms(t0, 1),
            &mut out,
        );
        engine.on_message(Component::new(2, 1), &denied, ms(t0, 2), &mut out);
        engine.on_message(Component::new(1, 100), &denied, ms(t0, 3), &mut out);
        assert_eq!(engine.poll(ms(t0, 4), &mut out), Poll::Pending { wake_at: Some(ms(t0, 1500)) });
        engine.on_message(VEHICLE, &ack(ARM, MavResult::MAV_RESULT_ACCEPTED), ms(t0, 5), &mut out);
        assert!(matches!(engine.poll(ms(t0, 5), &mut out), Poll::Ready(Ok(_))));
    }

    #[test]
    fn a_broadcast_target_component_accepts_the_ack_from_any_component_of_the_system() {
        let t0 = Instant::now();
        let camera = MavCmd::MAV_CMD_IMAGE_START_CAPTURE;
        let mut engine =
            CommandEngine::new(Component::new(1, 0), camera, CommandKind::long([0.0; 7]), CommandConfig::default());
        let mut out = Outbox::new();
        engine.poll(t0, &mut out);
        engine.on_message(Component::new(1, 100), &ack(camera, MavResult::MAV_RESULT_ACCEPTED), ms(t0, 5), &mut out);
        assert!(matches!(engine.poll(ms(t0, 5), &mut out), Poll::Ready(Ok(_))));
    }

    #[test]
    fn an_ack_before_the_first_send_is_stale_and_ignored() {
        let t0 = Instant::now();
        let mut engine = arm();
        let mut out = Outbox::new();
        engine.on_message(VEHICLE, &ack(ARM, MavResult::MAV_RESULT_DENIED), t0, &mut out);
        assert!(matches!(engine.poll(t0, &mut out), Poll::Pending { .. }));
        assert_eq!(confirmations(&out), vec![0]);
    }
}
