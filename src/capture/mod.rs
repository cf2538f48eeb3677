//! The capture dataset of one inspection flight: the camera pose at each
//! exposure (pose synchronisation) and the dataset on disk (geotagged
//! images, nerfstudio `transforms.json`, `poses.csv`, `manifest.json` and
//! the append-only journal that makes it crash-safe and resumable).

pub mod dataset;
pub mod exif;
pub mod matching;
pub mod pose_sync;
