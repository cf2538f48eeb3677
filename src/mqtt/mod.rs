//! The agent's MQTT link to the ground: state, telemetry, events and
//! results out; authenticated operator commands in.
//!
//! Topics, under `twinspect/{vehicle_id}/`; every payload is a JSON object
//! with `"schema_version": 1`:
//!
//! | topic | direction | QoS | delivery |
//! |---|---|---|---|
//! | `state` | out | 1, retained | latest wins; last will `{"phase":"offline"}` |
//! | `telemetry` | out | 0 | rate-limited, latest wins, drops counted |
//! | `events`, `result` | out | 1 | on-disk outbox: at least once, in order, across outages and restarts; `seq` for de-duplication |
//! | `cmd` | in | 1 | HMAC-SHA256 envelope, staleness and replay checks |
//! | `cmd/ack` | out | 1 | one per command: accepted or why not |
//!
//! * [`auth`] — the command envelope: verification and signing (pure).
//! * [`outbox`] — the append-only outbox and its delivery cursor.
//! * [`broker_url`] — `mqtt://` / `mqtts://` addresses (pure).
//! * [`client`] — the [`Mqtt`] handle and its driver task.

pub mod auth;
pub mod broker_url;
pub mod client;
pub mod outbox;

pub use auth::{Command, OperatorCommand, load_command_key, sign_command};
pub use client::{Mqtt, MqttConfig, MqttError, MqttStatus};
