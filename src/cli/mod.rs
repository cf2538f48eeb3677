//! Command-line interface: argument parsing, logging set-up and dispatch.
//! Each subcommand lives in its own file and only glues library calls
//! together; anything reusable belongs in a library module.

mod baseline;
mod compare;
mod connect;
#[cfg(feature = "demo")]
mod demo;
mod fly;
mod import_photos;
mod inspect;
mod params;
mod plan;
mod reconstruct;
mod record;
mod refine;
mod render;
mod replay;
mod status;
mod store;
mod upload;

use clap::{ArgAction, Parser, Subcommand};
use tracing_subscriber::EnvFilter;

/// twinspect: drone-based structural inspection with digital twins.
#[derive(Debug, Parser)]
#[command(name = "twinspect", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    /// More log output (-v debug, -vv trace). RUST_LOG overrides.
    #[arg(short, long, action = ArgAction::Count, global = true)]
    verbose: u8,
    /// Only errors in the log.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Plan an orbit inspection from a mission spec and write ground-station exports, coverage and a figure.
    Plan(plan::PlanArgs),
    /// The onboard agent: check the vehicle, fly the next sortie of a spec, tag and store every frame, report over MQTT.
    Fly(fly::FlyArgs),
    /// Align a current point cloud to the reference (ICP with scale), compare them and report the defects.
    Compare(compare::CompareArgs),
    /// Reconstruct a dense point cloud from a capture's images and poses (multi-view stereo).
    Reconstruct(reconstruct::ReconstructArgs),
    /// Refine a capture's poses from its images (bundle adjustment with the telemetry as priors).
    Refine(refine::RefineArgs),
    /// Turn another drone's geotagged photos (EXIF GPS, DJI XMP attitude) into a capture dataset.
    ImportPhotos(import_photos::ImportPhotosArgs),
    /// Draw a point cloud from four sides (front, side, top, oblique) as PNG pictures.
    Render(render::RenderArgs),
    /// Read a MAVLink recording (.tlog) and print its census: messages, rates, vehicle, mission as flown.
    Replay(replay::ReplayArgs),
    /// Upload a mission (.plan, plan.json or .waypoints) with its fence and rally points, and verify it by reading it back.
    Upload(upload::UploadArgs),
    /// Download the vehicle's mission as QGC WPL 110 text.
    Download(upload::DownloadArgs),
    /// Check the vehicle's parameters against a baseline, or apply it.
    Params(params::ParamsArgs),
    /// Print the live vehicle state (mode, armed, position, battery, GNSS, link) until interrupted.
    Status(status::StatusArgs),
    /// Record the MAVLink traffic to a .tlog until interrupted.
    Record(record::RecordArgs),
    /// The reference store: add and list assets, show an asset's history.
    Store(store::StoreArgs),
    /// Set or list the reference model (baseline) of the store's assets.
    Baseline(baseline::BaselineArgs),
    /// Compare a current model with the asset's stored reference, write the report and record the inspection.
    Inspect(inspect::InspectArgs),
    /// The whole inspection in the simulator: fly the reference and the damaged scene, reconstruct, store, compare, report.
    #[cfg(feature = "demo")]
    Demo(demo::DemoArgs),
}

impl Cli {
    /// Sets up logging and runs the chosen subcommand.
    pub fn run(self) -> anyhow::Result<()> {
        // The demo prints its own progress; the agent's flight log would bury it.
        #[cfg(feature = "demo")]
        let quiet_default = matches!(self.command, Command::Demo(_));
        #[cfg(not(feature = "demo"))]
        let quiet_default = false;
        let level = match (self.quiet, self.verbose) {
            (true, _) => "error",
            (false, 0) if quiet_default => "warn",
            (false, 0) => "info",
            (false, 1) => "debug",
            (false, _) => "trace",
        };
        let filter =
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(format!("twinspect={level},warn")));
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).init();
        match self.command {
            Command::Plan(args) => plan::run(&args),
            Command::Compare(args) => compare::run(&args),
            Command::Fly(args) => match fly::run(&args)? {
                0 => Ok(()),
                // Coverage incomplete: a distinct status for scripts.
                code => std::process::exit(code),
            },
            Command::Reconstruct(args) => reconstruct::run(&args),
            Command::Refine(args) => refine::run(&args),
            Command::ImportPhotos(args) => import_photos::run(&args),
            Command::Render(args) => render::run(&args),
            Command::Replay(args) => replay::run(&args),
            Command::Upload(args) => upload::run_upload(&args),
            Command::Download(args) => upload::run_download(&args),
            Command::Params(args) => params::run(&args),
            Command::Status(args) => status::run(&args),
            Command::Record(args) => record::run(&args),
            Command::Store(args) => store::run(&args),
            Command::Baseline(args) => baseline::run(&args),
            Command::Inspect(args) => inspect::run(&args),
            #[cfg(feature = "demo")]
            Command::Demo(args) => demo::run(&args),
        }
    }
}
