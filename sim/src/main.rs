//! `twinspect-sim`: run the simulated vehicle from the command line, e.g.
//! `twinspect-sim --link udpin:127.0.0.1:14540 --scene tower --time-scale 5`,
//! or export a scene's change ground truth with
//! `twinspect-sim truth --scene tower --out DIR`.
//! Every configuration field is a flag; `--config FILE` reads them all from
//! TOML (the `SimConfig` fields) and flags given as well override it.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use twinspect_sim::config::{Flavour, SimConfig};
use twinspect_sim::geo::Geodetic;
use twinspect_sim::runner::SimVehicle;
use twinspect_sim::world::{Scene, Variant};

/// A simulated PX4 (or ArduCopter) quadrotor with a MAVLink camera, speaking real MAVLink over UDP.
#[derive(Debug, Parser)]
#[command(name = "twinspect-sim", version, about, args_conflicts_with_subcommands = true)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    /// Scene the camera sees: tower, dog, chair, or a scene file (sim/scenes/README.md).
    #[arg(long)]
    scene: Option<String>,
    /// Which variant of the scene: reference or damaged.
    #[arg(long, value_parser = ["reference", "damaged"])]
    variant: Option<String>,
    /// Configuration file (TOML with the SimConfig fields); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Link: udpin:HOST:PORT waits for a peer (PX4 SITL style), udpout:HOST:PORT sends to one.
    #[arg(long)]
    link: Option<String>,
    /// Autopilot to imitate.
    #[arg(long, value_parser = ["px4", "ardupilot"])]
    flavour: Option<String>,
    /// Home as LAT_DEG,LON_DEG,ALT_AMSL_M (default: 15 m south of the scene origin, or PX4 SITL's home).
    #[arg(long)]
    home: Option<String>,
    /// Simulated seconds per real second.
    #[arg(long)]
    time_scale: Option<f64>,
    /// Seed of every random process (faults, GNSS noise, capture failures).
    #[arg(long)]
    seed: Option<u64>,
    /// Record every packet sent and received to this .tlog file.
    #[arg(long)]
    tlog: Option<PathBuf>,
    /// Folder for captured images and truth.json (default: a temporary folder).
    #[arg(long)]
    image_dir: Option<PathBuf>,
    /// Probability (0..1) that a datagram to the vehicle is lost.
    #[arg(long)]
    loss_in: Option<f64>,
    /// Probability (0..1) that a datagram from the vehicle is lost.
    #[arg(long)]
    loss_out: Option<f64>,
    /// Probability (0..1) of duplicating a datagram, both directions.
    #[arg(long)]
    duplicate: Option<f64>,
    /// Probability (0..1) of reordering a datagram, both directions.
    #[arg(long)]
    reorder: Option<f64>,
    /// Extra delay, milliseconds, both directions.
    #[arg(long)]
    delay_ms: Option<f64>,
    /// Uniform jitter up to this, milliseconds, both directions.
    #[arg(long)]
    jitter_ms: Option<f64>,
    /// Probability (0..1) of flipping a bit in a datagram, both directions.
    #[arg(long)]
    corrupt: Option<f64>,
    /// Link blackout START_S:END_S (simulated seconds since boot), both directions; repeatable.
    #[arg(long)]
    blackout: Vec<String>,
    /// MAV_CMD id always answered DENIED; repeatable.
    #[arg(long)]
    deny: Vec<u16>,
    /// Acknowledge mission uploads one item early.
    #[arg(long)]
    early_mission_ack: bool,
    /// Probability (0..1) that a camera capture fails.
    #[arg(long)]
    camera_failure: Option<f64>,
    /// GNSS white noise, horizontal standard deviation, metres.
    #[arg(long)]
    gnss_noise_m: Option<f64>,
    /// GNSS wandering bias standard deviation, metres.
    #[arg(long)]
    gnss_bias_m: Option<f64>,
    /// Battery at start, fraction of capacity.
    #[arg(long)]
    battery: Option<f64>,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Camera only: attach the simulated camera to another autopilot's MAVLink stream (e.g. PX4 SITL), follow its pose and render on its capture commands.
    Camera {
        /// udpout:HOST:PORT to the autopilot's MAVLink port, or udpin:HOST:PORT to wait for it.
        #[arg(long)]
        link: String,
        /// tower, dog, chair, or a scene file.
        #[arg(long)]
        scene: String,
        /// reference or damaged.
        #[arg(long, default_value = "reference", value_parser = ["reference", "damaged"])]
        variant: String,
        /// Folder for images and truth.json.
        #[arg(long)]
        image_dir: Option<PathBuf>,
    },
    /// Write a scene's ground truth: reference.ply, damaged.ply, the changed parts and truth.json (local ENU metres).
    Truth {
        /// tower, dog, chair, or a scene file.
        #[arg(long)]
        scene: String,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "twinspect_sim=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn config_from(args: &Args) -> anyhow::Result<SimConfig> {
    let mut c = match &args.config {
        Some(path) => {
            toml::from_str(&std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?)
                .with_context(|| format!("{}", path.display()))?
        }
        None => SimConfig::default(),
    };
    if let Some(v) = &args.link {
        c.link = v.clone();
    }
    c.scene = args.scene.clone().or(c.scene);
    if let Some(v) = &args.variant {
        c.variant = v.clone();
    }
    if let Some(v) = &args.flavour {
        c.flavour = if v == "ardupilot" { Flavour::Ardupilot } else { Flavour::Px4 };
    }
    if let Some(v) = &args.home {
        let parts: Vec<f64> = v
            .split(',')
            .map(|p| p.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("--home {v}: expected LAT,LON,ALT"))?;
        let [lat_deg, lon_deg, alt_amsl_m] = parts[..] else {
            anyhow::bail!("--home {v}: expected three numbers LAT,LON,ALT");
        };
        c.home = Some(Geodetic { lat_deg, lon_deg, alt_amsl_m });
    }
    macro_rules! set {
        ($field:expr, $value:expr) => {
            if let Some(v) = $value {
                $field = v;
            }
        };
    }
    set!(c.time_scale, args.time_scale);
    set!(c.seed, args.seed);
    c.tlog = args.tlog.clone().or(c.tlog);
    c.camera.image_dir = args.image_dir.clone().or(c.camera.image_dir);
    set!(c.faults_in.loss, args.loss_in);
    set!(c.faults_out.loss, args.loss_out);
    for faults in [&mut c.faults_in, &mut c.faults_out] {
        set!(faults.duplicate, args.duplicate);
        set!(faults.reorder, args.reorder);
        set!(faults.delay_ms, args.delay_ms);
        set!(faults.jitter_ms, args.jitter_ms);
        set!(faults.corrupt, args.corrupt);
    }
    for window in &args.blackout {
        let (a, b) = window.split_once(':').with_context(|| format!("--blackout {window}: expected START_S:END_S"))?;
        let span = [a.parse::<f64>()?, b.parse::<f64>()?];
        c.faults_in.blackouts_s.push(span);
        c.faults_out.blackouts_s.push(span);
    }
    c.command_faults.denied.extend(&args.deny);
    c.command_faults.early_mission_ack |= args.early_mission_ack;
    set!(c.camera.failure_probability, args.camera_failure);
    set!(c.gnss.noise_horizontal_m, args.gnss_noise_m);
    set!(c.gnss.bias_m, args.gnss_bias_m);
    set!(c.battery.initial_fraction, args.battery);
    Ok(c)
}

/// A built-in scene by name, or a scene file.
fn load_scene(name_or_path: &str, variant: &str) -> anyhow::Result<Scene> {
    let variant: Variant = variant.parse().map_err(|e| anyhow::anyhow!("--variant {variant}: {e}"))?;
    let scene = if twinspect_sim::world::BUILTIN_SCENES.contains(&name_or_path) {
        Scene::builtin(name_or_path, variant)
    } else {
        Scene::load(name_or_path, variant)
    };
    scene.with_context(|| format!("loading scene {name_or_path}"))
}

fn run(args: Args) -> anyhow::Result<()> {
    if let Some(Command::Truth { scene, out }) = &args.command {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        let truth = twinspect_sim::world::export_truth(scene, out)?;
        eprintln!(
            "twinspect-sim: ground truth of {} written to {} ({} changes)",
            scene,
            out.display(),
            truth.changes.len()
        );
        return Ok(());
    }
    if let Some(Command::Camera { link, scene, variant, image_dir }) = &args.command {
        let mut config = SimConfig { link: link.clone(), ..SimConfig::default() };
        config.camera.image_dir = image_dir.clone();
        let scene = Arc::new(load_scene(scene, variant)?);
        let runtime = tokio::runtime::Runtime::new().context("starting the runtime")?;
        return runtime.block_on(async move {
            let camera = twinspect_sim::camera_only::spawn(config, scene).await?;
            eprintln!("twinspect-sim camera: following the autopilot from {}", camera.local_addr);
            tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
            camera.shutdown().await;
            Ok(())
        });
    }
    let config = config_from(&args)?;
    let runtime = tokio::runtime::Runtime::new().context("starting the runtime")?;
    runtime.block_on(async move {
        let scene: Option<Arc<dyn twinspect_sim::camera::SceneView>> = match &config.scene {
            Some(name) => Some(Arc::new(load_scene(name, &config.variant)?)),
            None => None,
        };
        let sim = SimVehicle::spawn(config, scene).await?;
        eprintln!("twinspect-sim: vehicle on {} (images in {})", sim.local_addr, sim.image_dir.display());
        tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
        sim.shutdown().await;
        Ok(())
    })
}
