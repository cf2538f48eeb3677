//! `twinspect fly SPEC.toml --connect ADDR --out CAPTURE_DIR [--mqtt URL]
//! [--resume] [--refine]`: the onboard agent. Plans the spec, checks the
//! vehicle, flies one sortie (the next one the dataset still needs), tags and
//! stores every frame, and reports to the ground over MQTT when a broker is
//! given. With `--refine`, a flight that completes the coverage is followed,
//! after landing, by `twinspect refine` on the dataset in place.
//!
//! Exit status: 0 when the inspection's coverage is complete, 3 when the
//! flight ended with captures still missing (fly again with `--resume`),
//! 1 on any error (nothing flown, or the flight could not go on).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use nalgebra::Vector3;
use sha2::{Digest, Sha256};

use super::connect::{ConnectArgs, runtime};
use crate::capture::pose_sync::Mount;
use crate::flight::supervisor::{CameraFolder, FlyConfig, fly};
use crate::link::param_file::ParamFile;
use crate::mission::planner;
use crate::mission::spec::{Autopilot, MissionSpec};
use crate::mqtt::{Mqtt, MqttConfig, load_command_key};

/// Arguments of `twinspect fly`.
#[derive(Debug, Args)]
pub struct FlyArgs {
    /// The mission spec (TOML).
    spec: PathBuf,
    #[command(flatten)]
    connect: ConnectArgs,
    /// The capture dataset folder.
    #[arg(long, value_name = "CAPTURE_DIR")]
    out: PathBuf,
    /// Continue the dataset in CAPTURE_DIR: follow the vehicle if it is still
    /// flying the last sortie, else fly the next one.
    #[arg(long)]
    resume: bool,
    /// MQTT broker: mqtt://[user:pass@]host:port or mqtts://host:port.
    #[arg(long, value_name = "URL")]
    mqtt: Option<String>,
    /// Vehicle id in the MQTT topics (twinspect/{id}/…); default `sys{system id}`.
    #[arg(long)]
    vehicle_id: Option<String>,
    /// Shared key authenticating operator commands (64 hex digits or 32 bytes).
    #[arg(long, value_name = "FILE")]
    command_key: Option<PathBuf>,
    /// CA certificate (PEM) for an mqtts:// broker.
    #[arg(long, value_name = "FILE")]
    mqtt_ca: Option<PathBuf>,
    /// Parameter baseline; default firmware-config/{px4,ardupilot}/inspection-quad.* for the spec's autopilot.
    #[arg(long, value_name = "FILE")]
    params: Option<PathBuf>,
    /// Skip the parameter check.
    #[arg(long, conflicts_with = "params")]
    no_params_check: bool,
    /// Set every parameter that differs from the baseline before checking.
    #[arg(long)]
    apply_params: bool,
    /// Fly despite safety-relevant parameter differences or an unknown battery level.
    #[arg(long)]
    force: bool,
    /// The camera's MAVLink component id.
    #[arg(long, default_value_t = 100)]
    camera_component: u8,
    /// Camera centre in the body frame: forward,right,down metres.
    #[arg(long, value_name = "F,R,D", default_value = "0.1,0,0.05", value_parser = parse_offset)]
    mount_offset_frd_m: Vector3<f64>,
    /// Take frames from this folder, where a companion-owned camera's driver
    /// writes its JPEGs, instead of the MAVLink camera's reports (each file
    /// timed by its EXIF DateTimeOriginal, else its file time).
    #[arg(long, value_name = "DIR")]
    camera_dir: Option<PathBuf>,
    /// For images without an EXIF time: how long after exposure the driver
    /// finishes the file, milliseconds.
    #[arg(long, value_name = "MS", default_value_t = 0.0, requires = "camera_dir")]
    camera_file_delay_ms: f64,
    /// Print the flight summary as JSON.
    #[arg(long)]
    json: bool,
    /// Once the coverage is complete, after landing: refine the poses from the
    /// images in place (as `twinspect refine`, with the --prior-*
    /// uncertainties and --intrinsics; the telemetry poses kept as transforms.prior.json).
    /// Not run after a sortie that leaves captures for the next one: the
    /// refinement waits for the whole coverage.
    #[arg(long)]
    refine: bool,
    #[command(flatten)]
    adjustment: super::refine::AdjustmentArgs,
}

fn parse_offset(text: &str) -> Result<Vector3<f64>, String> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match parts[..] {
        [f, r, d] => Ok(Vector3::new(f, r, d)),
        _ => Err(format!("expected three numbers forward,right,down, got {text:?}")),
    }
}

fn default_baseline(autopilot: Autopilot) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("firmware-config");
    match autopilot {
        Autopilot::Px4 => dir.join("px4/inspection-quad.params"),
        Autopilot::Ardupilot => dir.join("ardupilot/inspection-quad.parm"),
    }
}

/// Runs `twinspect fly`; returns the process exit code.
pub fn run(args: &FlyArgs) -> anyhow::Result<i32> {
    let bytes =
        std::fs::read(&args.spec).with_context(|| format!("cannot read mission spec {}", args.spec.display()))?;
    let spec_sha256 = format!("{:x}", Sha256::digest(&bytes));
    let text = String::from_utf8(bytes).with_context(|| format!("{} is not UTF-8 text", args.spec.display()))?;
    let spec = MissionSpec::parse(&args.spec, &text)?;
    let plan = planner::plan(&spec)?;
    let plan_sha256 = format!("{:x}", Sha256::digest(serde_json::to_vec(&plan)?));
    if !args.resume && crate::flight::supervisor::has_dataset(&args.out) {
        anyhow::bail!("{} already holds a capture dataset: pass --resume to continue it", args.out.display());
    }
    let baseline = if args.no_params_check {
        None
    } else {
        let path = args.params.clone().unwrap_or_else(|| default_baseline(spec.autopilot));
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("cannot read baseline {}", path.display()))?;
        Some(ParamFile::parse(&path, &text)?)
    };
    let config = FlyConfig {
        plan,
        spec_sha256,
        plan_sha256,
        out_dir: args.out.clone(),
        resume: args.resume,
        baseline,
        apply_baseline: args.apply_params,
        force: args.force,
        camera_component: args.camera_component,
        mount: Mount { offset_frd_m: args.mount_offset_frd_m },
        preflight_wait: Duration::from_secs(30),
        reshoot_timeout: Duration::from_secs(60),
        camera_folder: match &args.camera_dir {
            None => None,
            Some(dir) => {
                if !(args.camera_file_delay_ms.is_finite() && (0.0..=60_000.0).contains(&args.camera_file_delay_ms)) {
                    anyhow::bail!(
                        "--camera-file-delay-ms {}: expected milliseconds between 0 and 60000",
                        args.camera_file_delay_ms
                    );
                }
                Some(CameraFolder {
                    dir: dir.clone(),
                    file_delay: Duration::from_secs_f64(args.camera_file_delay_ms / 1000.0),
                })
            }
        },
    };
    let runtime = runtime()?;
    let code = runtime.block_on(async {
        let vehicle = Arc::new(args.connect.vehicle().await?);
        let mqtt = match &args.mqtt {
            Some(url) => {
                let command_key = args.command_key.as_deref().map(load_command_key).transpose()?;
                let vehicle_id =
                    args.vehicle_id.clone().unwrap_or_else(|| format!("sys{}", vehicle.target().system_id));
                let mut mqtt_config = MqttConfig::new(url, &vehicle_id, args.out.join("mqtt-outbox"));
                mqtt_config.command_key = command_key;
                mqtt_config.ca_file = args.mqtt_ca.clone();
                Some(Mqtt::start(mqtt_config).await?)
            }
            None => None,
        };
        let handle = mqtt.as_ref().map(|(m, _)| m.clone());
        let summary = fly(vehicle, config, mqtt).await?;
        if let Some(m) = handle {
            m.shutdown(Duration::from_secs(10)).await;
        }
        if args.json {
            println!("{}", serde_json::to_string_pretty(&summary)?);
        } else {
            println!(
                "{}: {} of {} captures stored (re-shot {}, given up {}){}",
                summary.phase.name(),
                summary.stored,
                summary.planned,
                summary.reshot.len(),
                summary.given_up.len(),
                summary
                    .resume_capture
                    .map(|c| format!("; fly again with --resume to continue from capture {c}"))
                    .unwrap_or_default()
            );
        }
        anyhow::Ok(if summary.stored >= summary.planned { 0 } else { 3 })
    })?;
    if args.refine {
        if code == 0 {
            let progress = super::reconstruct::Bar::with_ctrl_c();
            let summary =
                super::refine::refine_in_place(&args.out, &args.adjustment, &progress).with_context(|| {
                    format!(
                        "the flight completed the coverage, but refining {} failed (its poses are as flown)",
                        args.out.display()
                    )
                })?;
            progress.bar.finish_and_clear();
            println!("{summary}");
        } else {
            tracing::warn!("not refining: the coverage is not complete (fly again with --resume, then refine)");
        }
    }
    Ok(code)
}
