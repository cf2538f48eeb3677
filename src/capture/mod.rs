//! The capture dataset of one inspection flight: the camera pose at each
//! exposure (pose synchronisation) and the dataset on disk (geotagged
//! images, nerfstudio `transforms.json`, `poses.csv`, `manifest.json` and
//! the append-only journal that makes it crash-safe and resumable), the
//! folder a companion-owned camera's driver writes into, and another
//! drone's geotagged photos imported as a dataset.

pub mod dataset;
pub mod exif;
pub mod folder_camera;
pub mod matching;
pub mod photos;
pub mod pose_sync;
