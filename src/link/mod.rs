//! The link layer: how the agent talks MAVLink to the vehicle.
//!
//! For now it holds only recordings: [`tlog`] reads `.tlog` files (as
//! written by MAVProxy and QGroundControl) record by record, tolerating
//! corruption and ids outside our dialect, and [`census`] summarises a
//! recording (who sent what, how often, and the mission as flown). The
//! live link (sockets, heartbeats, microservice engines) will join here.

pub mod census;
pub mod engine;
pub mod param_file;
pub mod tlog;
