//! The onboard agent's flight logic: the mission state machine (pure) and
//! the supervisor that drives it against a vehicle, and the record of which
//! frames are re-shoots.

pub mod preflight;
pub mod reshots;
pub mod sortie;
pub mod state;
pub mod supervisor;
pub mod watch;
