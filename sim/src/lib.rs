//! twinspect-sim: a simulated multicopter that behaves like PX4 (or
//! ArduCopter) on the wire, a MAVLink camera that renders what it sees, and
//! a world with ground truth that no real flight gives.

/// The simulated world: scenes with ground truth, the camera renderer and the change export.
pub mod world;
