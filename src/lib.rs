//! twinspect: drone-based structural inspection with digital twins.
//!
//! # Layout
//!
//! The crate is layered; a lower layer never imports a higher one, and the
//! bottom layer is pure (no files, sockets or clocks) so the logic that
//! matters most is tested without I/O.
//!
//! * **L0 pure**
//!   * [`geo`] — WGS84 ⇄ ECEF ⇄ local ENU, headings and camera axes:
//!     the frame conventions, defined once.
//!   * [`camera`] — pinhole intrinsics, field of view, GSD, footprints,
//!     projection.
//!   * [`mission`] — the mission spec, the orbit planner, safety checks,
//!     energy and sorties, coverage analysis, the QGroundControl baseline
//!     and the ground-station exports (rendered to bytes).
//!   * [`cloud`] — point clouds: PLY/PCD/LAS readers, the PLY writer, voxel
//!     downsampling, normals, outlier removal, cropping, the k-d tree index.
//!     (Its readers and writer touch files; the processing is pure.)
//!   * [`registration`] — aligning two clouds: coarse alignment, then
//!     multi-resolution ICP with scale and a self-tuning robust kernel.
//!   * [`compare`] — change detection between aligned clouds: distances both
//!     ways (nearest and normal-projected), the noise-derived threshold,
//!     grid-DBSCAN defects (missing, added, displaced, deformed) and metrics
//!     against ground truth.
//!   * [`reconstruct`] — a dense cloud from a capture's images and poses:
//!     the nerfstudio `transforms.json` reader (with undistortion), the
//!     scene volume, plane-sweep multi-view stereo, depth-map fusion, the
//!     radiance field on a voxel grid (`field`, and its stereo head start
//!     `field::prior` for the hybrid backend) and DTU-style scoring; the
//!     nerfstudio hand-off (`nerfstudio`: child processes and the import
//!     back into the capture's frame). (Its reader, the field's checkpoint
//!     and outputs, and the nerfstudio runs touch files; the rest is pure.)
//! * **L1 protocol engines and L2 drivers**
//!   * [`link`] — the MAVLink link layer: framing and signing, the I/O-free
//!     microservice engines (heartbeat, command, mission transfer,
//!     parameters, camera, modes, time sync), the live link driver (UDP,
//!     TCP, serial; heartbeat, liveness, reconnect, statistics), `.tlog`
//!     recordings and their census.
//!   * [`vehicle`] — one autopilot's capabilities in MAVSDK's shape:
//!     action, mission, telemetry, parameters, camera, gimbal.
//!   * [`capture`] — the camera pose at exposure (pose synchronisation)
//!     and the capture dataset (images with EXIF, `transforms.json`,
//!     `poses.csv`, manifest, journal).
//!   * [`flight`] — the onboard agent: the mission state machine (pure) and
//!     its supervisor.
//!   * [`mqtt`] — state, telemetry, events and results to the ground;
//!     authenticated commands from it.
//!   * [`fs_atomic`] — crash-safe file writes (temporary file + rename).
//!   * [`report`] — the inspection report of a comparison (JSON and PLYs).
//!   * [`inspection`] — the comparison pipeline of two files (read, align,
//!     compare, render), shared by `compare` and `inspect`.
//!   * [`inspect`] — an inspection of a stored asset: compare with its
//!     reference, write the report, record it (`inspect` and `demo`).
//!   * [`store`] — the reference store: assets, models (hashed copies),
//!     baselines and inspections in an embedded SQLite database.
//!   * `demo` — the whole inspection of a simulated scene: fly the
//!     reference and the damaged variant, reconstruct, store, inspect,
//!     score against the simulator's truth (feature `demo`).
//! * **L3 wiring**
//!   * [`cli`] — argument parsing and start-up only.

pub mod camera;
pub mod capture;
pub mod cli;
pub mod cloud;
pub mod compare;
#[cfg(feature = "demo")]
pub mod demo;
pub mod flight;
pub mod fs_atomic;
pub mod geo;
pub mod inspect;
pub mod inspection;
pub mod link;
pub mod mission;
pub mod mqtt;
pub mod reconstruct;
pub mod refine;
pub mod registration;
pub mod report;
pub mod rng;
pub mod store;
pub mod vehicle;
