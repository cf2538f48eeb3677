//! `twinspect reconstruct CAPTURE_DIR --out CLOUD.ply [--backend mvs]
//! [--preset fast|standard|high] [--spec SPEC.toml | --bounds …]`.

use std::path::PathBuf;

use anyhow::Context;
use nalgebra::Point3;

use crate::mission::spec::MissionSpec;
use crate::reconstruct::{self, BoundsSource, Preset, ReconstructOptions, bounds};

/// The reconstruction method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// Plane-sweep multi-view stereo with depth-map fusion.
    Mvs,
}

/// `twinspect reconstruct`.
#[derive(Debug, clap::Args)]
pub struct ReconstructArgs {
    /// Folder with transforms.json and the images it names (ours, or any nerfstudio-style capture).
    capture_dir: PathBuf,
    /// The cloud to write (binary PLY with colours and normals).
    #[arg(long)]
    out: PathBuf,
    /// Reconstruction method (the radiance-field backends are not built yet).
    #[arg(long, value_enum, default_value_t = Backend::Mvs)]
    backend: Backend,
    /// Speed against detail.
    #[arg(long, value_enum, default_value_t = Preset::Standard)]
    preset: Preset,
    /// The structure's mission spec: its shape bounds the volume (the capture's frame is its local ENU).
    #[arg(long, conflicts_with = "bounds")]
    spec: Option<PathBuf>,
    /// The volume's corners: min_x,min_y,min_z,max_x,max_y,max_z metres in the capture's frame.
    #[arg(long, value_parser = parse_bounds, allow_hyphen_values = true)]
    bounds: Option<bounds::Bounds>,
}

fn parse_bounds(text: &str) -> Result<bounds::Bounds, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x0, y0, z0, x1, y1, z1] if x0 < x1 && y0 < y1 && z0 < z1 && v.iter().all(|c| c.is_finite()) => {
            Ok(bounds::Bounds { min: Point3::new(x0, y0, z0), max: Point3::new(x1, y1, z1) })
        }
        _ => {
            Err(format!("expected six finite numbers min_x,min_y,min_z,max_x,max_y,max_z with min < max, got {text:?}"))
        }
    }
}

/// Runs `twinspect reconstruct`.
pub fn run(args: &ReconstructArgs) -> anyhow::Result<()> {
    let bounds = match (&args.spec, args.bounds) {
        (Some(path), _) => BoundsSource::Given(bounds::from_spec(&MissionSpec::load(path)?)),
        (None, Some(b)) => BoundsSource::Given(b),
        (None, None) => BoundsSource::Cameras,
    };
    let options = ReconstructOptions::new(args.preset, bounds);
    let Backend::Mvs = args.backend;
    let result = reconstruct::reconstruct_mvs(&args.capture_dir, &options)?;
    for (frame, reason) in &result.skipped {
        tracing::warn!("skipped {frame}: {reason}");
    }
    crate::cloud::ply::write(&args.out, &result.cloud).with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{}: {} points from {} views (read {:.1} s, depth maps {:.1} s, fusion {:.1} s)",
        args.out.display(),
        result.cloud.len(),
        result.views,
        result.times.read_s,
        result.times.depth_s,
        result.times.fuse_s
    );
    Ok(())
}
