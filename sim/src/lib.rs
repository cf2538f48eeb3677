//! twinspect-sim: a simulated multicopter that behaves like PX4 (or
//! ArduCopter) on the wire, a MAVLink camera that renders what it sees, and
//! a world with ground truth that no real flight gives.

//!
//! # Layout
//!
//! * [`world`] — scenes (tower, dog, chair; reference and damaged), the
//!   BVH ray-casting renderer and the ground truth of each change.
//! * [`vehicle`] — the autopilot: kinematics, navigator, commands,
//!   failsafes, battery and GNSS models, telemetry; pure, time as a parameter.
//! * [`mission_server`] — the mission protocol (mission, fence, rally).
//! * [`params`] — the parameter table and its wire encodings.
//! * [`modes`] — PX4 and ArduCopter mode numbers.
//! * [`camera`] — the camera component's pose model, images and `truth.json`.
//! * [`runner`] — the UDP event loop: faults, framing, recording, rendering threads.
//! * [`faults`], [`tlog`], [`clock`], [`geo`], [`config`] — the supporting pieces.

pub mod camera;
pub mod camera_component;
pub mod camera_only;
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
/// The simulated world: scenes with ground truth, the camera renderer and the change export.
pub mod world;
