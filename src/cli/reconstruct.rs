//! `twinspect reconstruct CAPTURE_DIR --out CLOUD.ply [--backend mvs|field|hybrid|nerfstudio]
//! [--preset fast|standard|high] [--spec SPEC.toml | --bounds …] [--refine [--prior-horizontal-m M …]]
//! [--field-dir DIR] [--nerfstudio-dir DIR | --ns-transforms FILE --ns-export FILE]`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Point3;

use crate::mission::spec::MissionSpec;
use crate::reconstruct::field::{self, FieldParams, reconstruct_field};
use crate::reconstruct::nerfstudio::{self, NerfstudioParams};
use crate::reconstruct::{self, BoundsSource, Preset, Progress, ReconstructOptions, bounds};

/// The reconstruction method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// Plane-sweep multi-view stereo with depth-map fusion.
    Mvs,
    /// A radiance field on a voxel grid (the NeRF approach), trained on the images.
    Field,
    /// The radiance field started from multi-view stereo: carved free space and a seeded surface.
    Hybrid,
    /// nerfstudio's nerfacto (needs nerfstudio and a GPU), its export mapped back to the capture's frame.
    Nerfstudio,
}

/// `twinspect reconstruct`.
#[derive(Debug, clap::Args)]
pub struct ReconstructArgs {
    /// Folder with transforms.json and the images it names (ours, or any nerfstudio-style capture).
    capture_dir: PathBuf,
    /// The cloud to write (binary PLY with colours and normals).
    #[arg(long)]
    out: PathBuf,
    /// Reconstruction method.
    #[arg(long, value_enum, default_value_t = Backend::Mvs)]
    backend: Backend,
    /// Speed against detail.
    #[arg(long, value_enum, default_value_t = Preset::Standard)]
    preset: Preset,
    /// The structure's mission spec: its shape bounds the volume (the capture's frame is its local ENU).
    /// Without it or --bounds: the capture's own scene box (a `twinspect fly` dataset has one), else the
    /// cameras' common view.
    #[arg(long, conflicts_with = "bounds")]
    spec: Option<PathBuf>,
    /// The volume's corners: min_x,min_y,min_z,max_x,max_y,max_z metres in the capture's frame.
    #[arg(long, value_parser = parse_bounds, allow_hyphen_values = true)]
    bounds: Option<bounds::Bounds>,
    /// First refine the poses from the images (`twinspect refine` in place, with the --prior-* uncertainties and --intrinsics).
    #[arg(long)]
    refine: bool,
    #[command(flatten)]
    adjustment: super::refine::AdjustmentArgs,
    /// The field and hybrid backends' training steps in all (the preset's stages scaled to sum to it):
    /// fewer for a quick preview, more for detail.
    #[arg(long, value_parser = clap::value_parser!(u32).range(10..))]
    field_iterations: Option<u32>,
    /// Where the field backend writes its checkpoint, held-out renders and field.json
    /// (default: beside the cloud, CLOUD.field/).
    #[arg(long)]
    field_dir: Option<PathBuf>,
    /// Where the nerfstudio backend keeps nerfstudio's run, export and logs
    /// (default: beside the cloud, CLOUD.nerfstudio/).
    #[arg(long)]
    nerfstudio_dir: Option<PathBuf>,
    /// With --backend nerfstudio: import a run trained elsewhere (a GPU server) instead of
    /// running ns-train here: the run's dataparser_transforms.json…
    #[arg(long, requires = "ns_export", conflicts_with = "nerfstudio_dir")]
    ns_transforms: Option<PathBuf>,
    /// …and the point_cloud.ply that `ns-export pointcloud` wrote for it.
    #[arg(long, requires = "ns_transforms")]
    ns_export: Option<PathBuf>,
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

/// A progress bar per stage with its ETA (on stderr, hidden when it is
/// not a terminal), optionally with Ctrl-C turned into a clean stop
/// between views.
pub(super) struct Bar {
    pub(super) bar: ProgressBar,
    cancelled: Arc<AtomicBool>,
}

impl Bar {
    /// A bar that Ctrl-C stops cleanly.
    pub(super) fn with_ctrl_c() -> Bar {
        let bar = Bar::new();
        let flag = bar.cancelled.clone();
        // A thread of its own waits for Ctrl-C, so the work never polls for it.
        std::thread::spawn(move || {
            let Ok(runtime) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
            if runtime.block_on(tokio::signal::ctrl_c()).is_ok() {
                tracing::warn!("Ctrl-C: stopping after the views in progress; nothing will be written");
                flag.store(true, Ordering::Relaxed);
            }
        });
        bar
    }

    /// A bar that is never cancelled (Ctrl-C keeps its default: the process ends).
    pub(super) fn new() -> Bar {
        let cancelled = Arc::new(AtomicBool::new(false));
        let bar = ProgressBar::new(0);
        let style = ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
        bar.set_style(style);
        Bar { bar, cancelled }
    }
}

impl Progress for Bar {
    fn stage(&self, name: &str, total: usize) {
        self.bar.set_message(name.to_string());
        self.bar.set_length(total as u64);
        self.bar.set_position(0);
        self.bar.reset_eta();
    }

    fn advance(&self) {
        self.bar.inc(1);
    }

    fn cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }
}

/// Runs `twinspect reconstruct`.
pub fn run(args: &ReconstructArgs) -> anyhow::Result<()> {
    if args.ns_transforms.is_some() && args.backend != Backend::Nerfstudio {
        anyhow::bail!("--ns-transforms and --ns-export import a nerfstudio run: use them with --backend nerfstudio");
    }
    let bounds = match (&args.spec, args.bounds) {
        (Some(path), _) => BoundsSource::Given(bounds::from_spec(&MissionSpec::load(path)?)),
        (None, Some(b)) => BoundsSource::Given(b),
        (None, None) => BoundsSource::Auto,
    };
    let options = ReconstructOptions::new(args.preset, bounds);
    // The cloud's folder before minutes of work, not after: a missing one
    // is made, one that cannot be is an error now.
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {} for --out", parent.display()))?;
    }
    let progress = Bar::with_ctrl_c();
    if args.refine {
        let summary = super::refine::refine_in_place(&args.capture_dir, &args.adjustment, &progress)?;
        tracing::info!("{summary}");
    }
    let (result, field_summary) = match args.backend {
        Backend::Mvs => {
            let result = reconstruct::reconstruct_mvs(&args.capture_dir, &options, &progress);
            progress.bar.finish_and_clear();
            (result?, None)
        }
        Backend::Field | Backend::Hybrid => {
            let mut params = if args.backend == Backend::Hybrid {
                FieldParams::hybrid_for_preset(args.preset)
            } else {
                FieldParams::for_preset(args.preset)
            };
            if let Some(total) = args.field_iterations {
                params.train.scale_steps_to(total as usize);
            }
            let result = reconstruct_field(&args.capture_dir, &options, &params, &progress);
            progress.bar.finish_and_clear();
            let result = result?;
            let dir = args.field_dir.clone().unwrap_or_else(|| args.out.with_extension("field"));
            field::output::write(&dir, &result).with_context(|| format!("writing {}", dir.display()))?;
            let psnr = result.mean_psnr_db().map_or_else(|| "no held-out view".to_string(), |p| format!("{p:.2} dB"));
            let summary = format!(
                "field: {} steps in {:.1} s, held-out PSNR {psnr}; checkpoint, renders and field.json in {}",
                result.train.iterations,
                result.reconstruction.times.train_s,
                dir.display()
            );
            (result.reconstruction, Some(summary))
        }
        Backend::Nerfstudio => {
            let params = NerfstudioParams::for_preset(args.preset);
            let work = args.nerfstudio_dir.clone().unwrap_or_else(|| args.out.with_extension("nerfstudio"));
            let source = match (&args.ns_transforms, &args.ns_export) {
                (Some(transforms), Some(export)) => nerfstudio::Source::Finished { transforms, export },
                _ => nerfstudio::Source::Train { params: &params, work: &work },
            };
            let imported = matches!(source, nerfstudio::Source::Finished { .. });
            let result = nerfstudio::reconstruct_nerfstudio(&args.capture_dir, &options, source, &progress);
            progress.bar.finish_and_clear();
            let result = result?;
            let summary = if imported {
                "nerfstudio: the export imported into the capture's frame".to_string()
            } else {
                format!(
                    "nerfstudio: ns-train {:.1} s, ns-export {:.1} s; runs and logs in {}",
                    result.times.train_s,
                    result.times.depth_s,
                    work.display()
                )
            };
            (result, Some(summary))
        }
    };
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
    if let Some(summary) = field_summary {
        println!("{summary}");
    }
    Ok(())
}
