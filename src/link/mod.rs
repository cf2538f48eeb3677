//! The link layer: how the agent talks MAVLink to the vehicle.
//!
//! * Recordings: [`tlog`] reads `.tlog` files (as written by MAVProxy and
//!   QGroundControl) record by record, tolerating corruption and ids outside
//!   our dialect, and [`census`] summarises a recording.
//! * Framing and signing, shared by recordings and the live link: [`frame`],
//!   [`signing`].
//! * Protocol engines (L1, I/O-free, time as a parameter): [`engine`] is the
//!   shape they share; [`command`], [`mission_transfer`], [`param`],
//!   [`camera`] and [`timesync`] are the microservices; [`heartbeat`] and
//!   [`modes`] read what a heartbeat says; [`param_file`] reads and diffs the
//!   parameter baselines in `firmware-config/`.
//! * The live link (L2): [`transport`] opens UDP, TCP and serial;
//!   [`driver`] runs it (heartbeat, liveness, reconnect, statistics in
//!   [`stats`]) and drives engines.

pub mod camera;
pub mod census;
pub mod command;
pub mod driver;
pub mod engine;
pub mod frame;
pub mod heartbeat;
pub mod mission_transfer;
pub mod modes;
pub mod param;
pub mod param_file;
pub mod signing;
pub mod stats;
pub mod timesync;
pub mod tlog;
pub mod transport;

pub use driver::{Link, LinkConfig, LinkError, LinkState, Received};
pub use engine::{Component, Engine, Outbox, Poll};
pub use heartbeat::Identity;
pub use transport::Address;
