//! Integration tests: one binary, this file is the table of contents.
//!
//! * [`mqtt`] — the agent's MQTT link against a real Mosquitto: the outbox
//!   across outages and restarts, command authentication, the last will.
//! * [`mqtt_tls`] — the same link over TLS with a password.
//! * [`plan`] — `twinspect plan` end to end: every spec in `missions/`
//!   plans and meets its coverage goal; outputs are complete and readable;
//!   bad specs fail with a one-line error and write nothing.
//! * [`cloud_data`] — reading the real clouds in `../shared/data/` whole.
//! * [`compare`] — `twinspect compare` end to end on a synthetic pair with
//!   known changes and transform; bad inputs fail naming the file.
//! * [`demo`] — `twinspect demo` reduced (the dog, half-size images):
//!   both flights, reconstruction, the store and the inspection; every
//!   expected defect found, at most one false one.
//! * [`firmware_config`] — every baseline in `firmware-config/` parses,
//!   round-trips, stays in its documented ranges and fits every mission.
//! * [`flight`] — the onboard agent against the simulator: a mission flown
//!   end to end, every capture stored and tagged, tags against the truth;
//!   low battery, return and the next sortie; SIGKILL and `--resume`; 20 %
//!   packet loss; MQTT through a broker restart with operator commands;
//!   a 10 s autopilot link blackout; `transforms.json` read back by
//!   projecting the truth mesh ([`projection`]); the link cut through a
//!   [`relay`].
//! * [`ground_station`] — `upload`, `download`, `params check|apply`,
//!   `status` and `record` through the binary against the simulator.
//! * [`link`] — the live MAVLink link against the simulated vehicle:
//!   discovery, statistics, blackout and recovery, corruption, signing.
//! * [`reconstruct`] — multi-view stereo and the radiance field on the
//!   simulator's exact-pose captures against the truth mesh (the field's
//!   held-out PSNR and checkpoint too); the command end to end.
//! * [`nerfstudio`] — the nerfstudio backend: a run's export mapped back
//!   into the capture's frame; a missing install explained.
//! * [`refine`] — bundle adjustment on the simulator's renders with GNSS
//!   noise and bias and attitude noise in transforms.json: reprojection,
//!   centres and attitude against the truth; the dataset written with its
//!   prior; a blank frame rejected; cameras with no baseline refused.
//! * [`replay`] — `.tlog` reading and the census on the real PX4 and
//!   ArduSub recordings in `../shared/data/`; `twinspect replay` end to end.
//! * [`report_html`] — `report.html` in headless Chromium: the WebGL
//!   viewer draws the clouds and the script fills the defect table.
//! * [`store`] — the reference store end to end: `baseline set`, `inspect`,
//!   `store history`; no baseline or a tampered reference writes nothing.
//! * [`vehicle`] — vehicle capabilities against the simulator: actions,
//!   telemetry, parameters, camera, mission transfer through a lossy link.

// A failed unwrap in a test is a failed assertion.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod cloud_data;
mod compare;
mod demo;
mod firmware_config;
mod flight;
mod ground_station;
mod link;
mod mqtt;
mod mqtt_tls;
mod nerfstudio;
mod plan;
mod projection;
mod reconstruct;
mod refine;
mod relay;
mod replay;
mod report_html;
mod store;
mod vehicle;
