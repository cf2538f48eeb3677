//! `twinspect render CLOUD --out DIR [--up AXIS] [--size WxH]`: pictures of
//! a point cloud (PLY, PCD, LAS/LAZ) from the front, the side, the top and
//! obliquely, as PNG, in its own colours (by height when it has none).

use std::path::PathBuf;

use anyhow::Context;
use nalgebra::Vector3;

use crate::report::preview;

/// Arguments of `twinspect render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The cloud to draw.
    cloud: PathBuf,
    /// Folder for view_front.png, view_side.png, view_top.png and view_iso.png (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The cloud's up direction: x, y, z, -x, -y or -z (y for OpenGL-style and many NeRF captures).
    #[arg(long, default_value = "z", allow_hyphen_values = true, value_parser = axis)]
    up: Vector3<f64>,
    /// Image size, pixels, as WIDTHxHEIGHT.
    #[arg(long, default_value = "960x720", value_parser = size)]
    size: (u32, u32),
}

fn axis(text: &str) -> Result<Vector3<f64>, String> {
    let (sign, name) = match text.strip_prefix('-') {
        Some(rest) => (-1.0, rest),
        None => (1.0, text.strip_prefix('+').unwrap_or(text)),
    };
    let unit = match name {
        "x" => Vector3::x(),
        "y" => Vector3::y(),
        "z" => Vector3::z(),
        _ => return Err(format!("expected x, y, z, -x, -y or -z, got {text:?}")),
    };
    Ok(unit * sign)
}

fn size(text: &str) -> Result<(u32, u32), String> {
    let parsed = text.split_once(['x', 'X']).and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
    match parsed {
        Some((w, h)) if (16..=8192).contains(&w) && (16..=8192).contains(&h) => Ok((w, h)),
        _ => Err(format!("expected WIDTHxHEIGHT, each 16 to 8192 pixels, got {text:?}")),
    }
}

/// Runs `twinspect render`.
pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let cloud = crate::cloud::read(&args.cloud).with_context(|| format!("reading {}", args.cloud.display()))?;
    let (width, height) = args.size;
    let views = preview::cloud_views(&cloud, &preview::z_up_from(&args.up), width, height)
        .with_context(|| format!("drawing {}", args.cloud.display()))?;
    crate::fs_atomic::write_all(&args.out, &views)?;
    let names: Vec<&str> = views.iter().map(|(name, _)| name.as_str()).collect();
    println!(
        "{}: {} points drawn into {}: {}",
        args.cloud.display(),
        cloud.len(),
        args.out.display(),
        names.join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_and_sizes_parse_and_bad_ones_say_what_is_expected() {
        assert_eq!(axis("-y").unwrap(), -Vector3::y());
        assert_eq!(axis("z").unwrap(), Vector3::z());
        assert!(axis("up").unwrap_err().contains("expected x, y, z"));
        assert_eq!(size("640x480").unwrap(), (640, 480));
        assert!(size("640").unwrap_err().contains("WIDTHxHEIGHT"));
        assert!(size("0x480").is_err());
    }
}
