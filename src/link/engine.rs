//! The shape every MAVLink microservice engine has (L1: no I/O, no tokio).
//!
//! An engine is one protocol exchange — a command and its ACK, a mission
//! upload, a parameter list — written as a state machine that is fed the
//! messages the link receives and the current time, and answers with the
//! messages to send and, eventually, its result. The link driver runs any
//! engine the same way (see `Link::run`): it polls once to start, then feeds
//! every received message to `on_message` and polls again after each
//! message and whenever the deadline the engine asked for passes.
//!
//! Because time is a parameter, tests drive engines with a fake clock
//! (`Instant` plus offsets) and a scripted peer, without sockets or sleeps:
//! timeouts, retries and reordering are tested exactly and instantly.

use std::time::Instant;

use mavlink::dialects::ardupilotmega::MavMessage;

/// A MAVLink component address: who sent a message, or whom it is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Component {
    /// MAVLink system id (1..=255; 0 = broadcast in targets).
    pub system_id: u8,
    /// MAVLink component id (`MAV_COMPONENT`; 0 = all components in targets).
    pub component_id: u8,
}

impl Component {
    /// A component address.
    pub const fn new(system_id: u8, component_id: u8) -> Self {
        Self { system_id, component_id }
    }

    /// Whether a message addressed to `target_system`/`target_component`
    /// reaches this component (0 is the broadcast address in both fields).
    pub fn is_addressed_by(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.system_id)
            && (target_component == 0 || target_component == self.component_id)
    }
}

impl std::fmt::Display for Component {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.system_id, self.component_id)
    }
}

/// Messages an engine wants sent, in order. The driver signs, frames and
/// sends them from our own identity.
pub type Outbox = Vec<MavMessage>;

/// What an engine says after a poll.
#[derive(Debug, PartialEq)]
pub enum Poll<T, E> {
    /// Still working: poll again when a message arrives, or at `wake_at`
    /// (the next timeout or retry) if nothing arrives before it.
    Pending {
        /// The next deadline; `None` waits for messages only.
        wake_at: Option<Instant>,
    },
    /// Finished; the engine is spent and further calls do nothing.
    Ready(Result<T, E>),
}

/// One protocol exchange as an I/O-free state machine.
pub trait Engine {
    /// What a successful exchange yields.
    type Output;
    /// The typed failure (timeouts, denials, protocol violations).
    type Error;

    /// A message from `from` arrived at `now`. Engines ignore messages that
    /// are not theirs (other senders, other mission types, stale sequence
    /// numbers) and may answer at once by pushing to `out`.
    fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant, out: &mut Outbox);

    /// Advances timers. The first poll starts the exchange (sends its first
    /// message); later polls retry or time out and report the result.
    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<Self::Output, Self::Error>;
}
