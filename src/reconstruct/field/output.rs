//! What the `field` backend leaves beside the cloud, in a folder of its
//! own: `checkpoint.bin` (the trained field), `heldout/*.png` (the held-out
//! views as the field renders them) and `field.json` (the lattice, the
//! training's losses, each held-out view's PSNR and the exposure it was
//! rendered with, the stage times). Every
//! file is written atomically.

use std::path::Path;

use image::ImageEncoder;
use serde::Serialize;

use super::FieldReconstruction;
use crate::fs_atomic;

/// `field.json`.
#[derive(Debug, Serialize)]
struct Summary<'a> {
    lattice_points: [usize; 3],
    voxel_m: f64,
    iterations: usize,
    stage_mse: &'a [f64],
    samples_per_ray: &'a [f64],
    occupied_fraction: f64,
    views: usize,
    heldout_psnr_mean_db: Option<f64>,
    /// The exposure (gain RGB, offset RGB) the held-out views were rendered with.
    heldout_exposure: [f32; 6],
    heldout: Vec<HeldOutEntry>,
    times: super::StageTimes,
    heldout_s: f64,
}

#[derive(Debug, Serialize)]
struct HeldOutEntry {
    file_path: String,
    psnr_db: f64,
    png: String,
}

/// Why the artefacts could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// A file could not be written.
    #[error(transparent)]
    Write(#[from] fs_atomic::WriteError),
    /// A render could not be encoded.
    #[error("encoding the held-out render of {frame}: {source}")]
    Png {
        /// The frame.
        frame: String,
        /// Why.
        source: image::ImageError,
    },
    /// The summary could not be serialised.
    #[error("field.json: {0}")]
    Json(#[from] serde_json::Error),
}

/// The PNG file name of a held-out frame: its image name with the extension changed.
fn png_name(file_path: &str, index: usize) -> String {
    let stem = Path::new(file_path).file_stem().map(|s| s.to_string_lossy().into_owned());
    format!("{}.png", stem.filter(|s| !s.is_empty()).unwrap_or_else(|| format!("view_{index:04}")))
}

/// Writes the checkpoint, the held-out renders and `field.json` into `dir`.
pub fn write(dir: &Path, result: &FieldReconstruction) -> Result<(), OutputError> {
    let mut heldout_files = Vec::new();
    let mut entries = Vec::new();
    for (i, view) in result.heldout.iter().enumerate() {
        let name = png_name(&view.file_path, i);
        let mut bytes = Vec::new();
        image::codecs::png::PngEncoder::new(&mut bytes)
            .write_image(&view.rgb8, view.width as u32, view.height as u32, image::ExtendedColorType::Rgb8)
            .map_err(|source| OutputError::Png { frame: view.file_path.clone(), source })?;
        heldout_files.push((name.clone(), bytes));
        entries.push(HeldOutEntry {
            file_path: view.file_path.clone(),
            psnr_db: view.psnr_db,
            png: format!("heldout/{name}"),
        });
    }
    fs_atomic::write_all(&dir.join("heldout"), &heldout_files)?;
    fs_atomic::write(&dir.join("checkpoint.bin"), &super::checkpoint::encode(&result.field))?;
    let lattice = &result.field.grid.lattice;
    let summary = Summary {
        lattice_points: lattice.dims,
        voxel_m: lattice.voxel_m(),
        iterations: result.train.iterations,
        stage_mse: &result.train.stage_mse,
        samples_per_ray: &result.train.samples_per_ray,
        occupied_fraction: result.train.occupied_fraction,
        views: result.reconstruction.views,
        heldout_psnr_mean_db: result.mean_psnr_db(),
        heldout_exposure: result.train.mean_exposure(),
        heldout: entries,
        times: result.reconstruction.times,
        heldout_s: result.heldout_s,
    };
    fs_atomic::write(&dir.join("field.json"), &serde_json::to_vec_pretty(&summary)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_out_renders_are_named_after_their_frames() {
        assert_eq!(png_name("images/frame_0005.jpg", 0), "frame_0005.png");
        assert_eq!(png_name("", 3), "view_0003.png");
    }
}
