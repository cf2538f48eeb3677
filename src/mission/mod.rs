//! Mission planning: the spec, the orbit planner, safety validation, energy
//! and sorties, coverage analysis, the QGroundControl baseline and the
//! ground-station exports.
//!
//! Everything here is pure (layer L0): values in, values out. Files are read
//! and written by the CLI, which hands the text in and takes the rendered
//! outputs back, so a bad spec can never leave a half-written output folder.
//!
//! Layout:
//! * [`spec`] — the TOML mission spec, checked key by key.
//! * [`structure`] — the structure's solid (an extruded rounded convex
//!   polygon), distances to it, offset paths around it, surface samples.
//! * [`planner`] — rings, capture poses and the flight path.
//! * [`path`] — the flown path as waypoints, with the safety checks every
//!   segment must pass.
//! * [`energy`] — flight time, energy, and the split into sorties.
//! * [`items`] — MAVLink mission items for PX4 or ArduPilot.
//! * [`coverage`] — how many usable views each surface point gets.
//! * [`baseline`] — what QGroundControl's Structure Scan would plan.
//! * [`export`] — `.plan`, `.waypoints`, KML, GeoJSON, `plan.json`, the figure.

pub mod baseline;
pub mod coverage;
pub mod energy;
pub mod export;
pub mod import;
pub mod items;
pub mod path;
pub mod planner;
pub mod spec;
pub mod structure;

use std::path::PathBuf;

pub use planner::{MissionPlan, plan};
pub use spec::MissionSpec;

/// Everything that can go wrong between a spec file and a plan.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// The spec file could not be read.
    #[error("cannot read mission spec {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The spec is not valid TOML, has an unknown or missing key, or a wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML parser's message, with line, column and key.
        message: String,
    },
    /// A key has a value outside what the planner can use.
    #[error("{path}: `{key}` must be {expected}, found {found}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// What was expected.
        expected: String,
        /// What was there.
        found: String,
    },
    /// The spec is valid but no safe plan meets it.
    #[error("{path}: no safe plan: {reason}")]
    Infeasible {
        /// The file.
        path: PathBuf,
        /// What cannot be met, with the keys involved.
        reason: String,
    },
}
