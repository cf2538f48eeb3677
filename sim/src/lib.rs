//! twinspect-sim: a simulated multicopter that behaves like PX4 (or
//! ArduCopter) on the wire, a MAVLink camera that renders what it sees, and
//! a world with ground truth that no real flight gives.

pub mod camera;
pub mod clock;
pub mod config;
pub mod faults;
pub mod geo;
pub mod mission_server;
pub mod modes;
pub mod params;
pub mod runner;
pub mod tlog;
pub mod vehicle;
