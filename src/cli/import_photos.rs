//! `twinspect import-photos PHOTOS_DIR --out CAPTURE_DIR [--focal-px F]`:
//! another drone's geotagged JPEGs (EXIF GPS, DJI XMP gimbal attitude) as a
//! capture dataset that `refine` and `reconstruct` read.

use std::path::PathBuf;

use crate::capture::photos;

/// Arguments of `twinspect import-photos`.
#[derive(Debug, clap::Args)]
pub struct ImportPhotosArgs {
    /// Folder of JPEGs.
    photos_dir: PathBuf,
    /// The dataset folder to write (new or empty).
    #[arg(long, value_name = "CAPTURE_DIR")]
    out: PathBuf,
    /// Focal length in pixels, instead of the one EXIF's 35 mm equivalent gives.
    #[arg(long, value_name = "PX", value_parser = positive)]
    focal_px: Option<f64>,
}

fn positive(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number of pixels, got {text:?}")),
    }
}

/// Runs `twinspect import-photos`.
pub fn run(args: &ImportPhotosArgs) -> anyhow::Result<()> {
    let imported = photos::import(&args.photos_dir, &args.out, args.focal_px)?;
    println!(
        "{}: {} photos imported ({} skipped), focal length {:.1} px, origin {:.7}°, {:.7}°, {:.2} m",
        args.out.display(),
        imported.frames,
        imported.skipped.len(),
        imported.focal_px,
        imported.origin.lat_deg,
        imported.origin.lon_deg,
        imported.origin.alt_amsl_m
    );
    Ok(())
}
