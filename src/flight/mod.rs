//! The onboard agent's flight logic: the mission state machine (pure) and
//! the supervisor that drives it against a vehicle.

pub mod preflight;
pub mod sortie;
pub mod state;
pub mod supervisor;
pub mod watch;
