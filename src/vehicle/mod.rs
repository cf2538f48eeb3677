//! The vehicle (L2): one autopilot on a link, with capabilities in the shape
//! MAVSDK gives them — [`action`] (arm, take off, land, return, hold, modes,
//! reposition), [`mission`] (upload with verification, download, start,
//! pause, resume), [`telemetry`] (watch channels per field), [`param`]
//! (get, set, baselines), [`camera`] and [`gimbal`].
//!
//! Every capability is a thin async wrapper that runs the I/O-free protocol
//! engines of [`crate::link`] on the link, so the protocol logic is tested
//! with a fake clock and this layer only adds the autopilot's conventions
//! (which frame, which mode number, PX4 or ArduPilot quirks).

pub mod action;
pub mod camera;
pub mod clock;
pub mod gimbal;
pub mod mission;
pub mod param;
pub mod telemetry;

use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavCmd, MavFrame};

use crate::link::command::{CommandAck, CommandConfig, CommandEngine, CommandError, CommandKind};
use crate::link::heartbeat::{Autopilot, AutopilotState};
use crate::link::mission_transfer::{TransferConfig, TransferError};
use crate::link::modes::{Firmware, ModeError};
use crate::link::param::ParamError;
use crate::link::{Component, Link, LinkError};

pub use telemetry::Telemetry;

/// Errors of the vehicle's capabilities; each names what was asked.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    /// The link failed or no autopilot answered.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A command was refused or not answered.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// A mission, fence or rally transfer failed.
    #[error(transparent)]
    Transfer(#[from] TransferError),
    /// A parameter exchange failed.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// The autopilot has no such mode.
    #[error(transparent)]
    Mode(#[from] ModeError),
    /// What the vehicle reports back differs from what was sent.
    #[error("verification failed: {0}")]
    Verify(String),
    /// The vehicle did not reach a state in time.
    #[error("timed out after {waited_s:.1} s waiting for {what}")]
    Timeout {
        /// What was awaited.
        what: String,
        /// How long.
        waited_s: f64,
    },
    /// The request makes no sense for this vehicle or its state.
    #[error("{0}")]
    Unsupported(String),
}

/// Timings of the protocol exchanges.
#[derive(Debug, Clone, Copy, Default)]
pub struct VehicleConfig {
    /// Commands: ACK timeout and retries.
    pub command: CommandConfig,
    /// Mission, fence and rally transfers.
    pub transfer: TransferConfig,
}

/// One autopilot on a link.
pub struct Vehicle {
    link: Arc<Link>,
    autopilot: Autopilot,
    telemetry: Telemetry,
    config: VehicleConfig,
}

impl Vehicle {
    /// Waits for an autopilot's heartbeat on `link` and starts following
    /// its telemetry.
    pub async fn connect(link: Arc<Link>, timeout: Duration, config: VehicleConfig) -> Result<Self, VehicleError> {
        let state = link.wait_for_autopilot(timeout).await?;
        let autopilot = state.autopilot;
        let telemetry = Telemetry::start(&link, autopilot.component);
        Ok(Self { link, autopilot, telemetry, config })
    }

    /// The link.
    pub fn link(&self) -> &Arc<Link> {
        &self.link
    }

    /// Which autopilot this is.
    pub fn autopilot(&self) -> Autopilot {
        self.autopilot
    }

    /// Its address.
    pub fn target(&self) -> Component {
        self.autopilot.component
    }

    /// PX4, ArduPilot or other.
    pub fn firmware(&self) -> Firmware {
        self.autopilot.firmware
    }

    /// The latest heartbeat state (armed, mode, alive).
    pub fn heartbeat(&self) -> Option<AutopilotState> {
        self.link.state().borrow().autopilot
    }

    /// Telemetry watch channels.
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// Exchange timings.
    pub fn config(&self) -> VehicleConfig {
        self.config
    }

    /// Sends a COMMAND_LONG to the autopilot and waits for its ACK.
    pub async fn command_long(&self, command: MavCmd, params: [f32; 7]) -> Result<CommandAck, VehicleError> {
        self.command_to(self.target(), command, CommandKind::long(params)).await
    }

    /// Sends a COMMAND_INT (positions as integers, exact to 1 cm) and waits for its ACK.
    pub async fn command_int(
        &self,
        command: MavCmd,
        frame: MavFrame,
        params: [f32; 4],
        lat_deg_e7: i32,
        lon_deg_e7: i32,
        alt_m: f32,
    ) -> Result<CommandAck, VehicleError> {
        let kind = CommandKind::Int { frame, params, x: lat_deg_e7, y: lon_deg_e7, z: alt_m };
        self.command_to(self.target(), command, kind).await
    }

    /// Sends a command to any component (e.g. the camera) and waits for its ACK.
    pub async fn command_to(
        &self,
        target: Component,
        command: MavCmd,
        kind: CommandKind,
    ) -> Result<CommandAck, VehicleError> {
        let engine = CommandEngine::new(target, command, kind, self.config.command);
        Ok(self.link.run(engine).await?)
    }

    /// Waits until `done` holds for the latest telemetry or heartbeat state.
    pub async fn wait_until(
        &self,
        what: &str,
        timeout: Duration,
        mut done: impl FnMut(&telemetry::TelemetryState, Option<&AutopilotState>) -> bool,
    ) -> Result<(), VehicleError> {
        let mut telemetry = self.telemetry.state();
        let mut link = self.link.state();
        let wait = async {
            loop {
                if done(&telemetry.borrow_and_update(), link.borrow_and_update().autopilot.as_ref()) {
                    return Ok(());
                }
                tokio::select! {
                    changed = telemetry.changed() => if changed.is_err() { return Err(()) },
                    changed = link.changed() => if changed.is_err() { return Err(()) },
                }
            }
        };
        match tokio::time::timeout(timeout, wait).await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(())) => Err(LinkError::Closed(self.link.address().to_string()).into()),
            Err(_) => Err(VehicleError::Timeout { what: what.to_string(), waited_s: timeout.as_secs_f64() }),
        }
    }
}
