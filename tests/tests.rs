//! Integration tests: one binary, this file is the table of contents.
//!
//! * [`plan`] — `twinspect plan` end to end: every spec in `missions/`
//!   plans and meets its coverage goal; outputs are complete and readable;
//!   bad specs fail with a one-line error and write nothing.
//! * [`cloud_data`] — reading the real clouds in `../shared/data/` whole.
//! * [`compare`] — `twinspect compare` end to end on a synthetic pair with
//!   known changes and transform; bad inputs fail naming the file.
//! * [`report_html`] — `report.html` in headless Chromium: the WebGL
//!   viewer draws the clouds and the script fills the defect table.
//! * [`replay`] — `.tlog` reading and the census on the real PX4 and
//!   ArduSub recordings in `../shared/data/`; `twinspect replay` end to end.

// A failed unwrap in a test is a failed assertion.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod cloud_data;
mod compare;
mod plan;
mod replay;
mod report_html;
