//! Integration tests, one binary; each module below is one area.
//!
//! * `cloud_data` — reading the real clouds in `../shared/data/` whole.

mod cloud_data;
