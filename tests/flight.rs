//! The onboard agent (`flight::supervisor`) against the simulated vehicle
//! over real MAVLink sockets: a mission from `missions/` flown end to end,
//! every planned capture stored and tagged, and the tags checked against
//! the simulator's `truth.json`; a low battery returns the vehicle and the
//! next sortie completes the coverage; an agent killed with SIGKILL and
//! restarted with `--resume` loses and repeats no frame; the same coverage
//! through 20 % packet loss each way; a recorded `.tlog` replays through the
//! state machine to the same end every time.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};
use serde_json::json;
use std::collections::BTreeSet;
use twinspect::capture::dataset::Dataset;
use twinspect::capture::pose_sync::Mount;

use twinspect::flight::sortie::next_sortie;
use twinspect::flight::state::{Action, Event, FlightState, Phase, ReturnReason};
use twinspect::flight::supervisor::{CameraFolder, FlightSummary, FlyConfig, fly};
use twinspect::flight::watch::Watcher;
use twinspect::link::heartbeat::Identity;
use twinspect::link::param_file::ParamFile;
use twinspect::link::transport::Address;
use twinspect::link::{Link, LinkConfig};
use twinspect::mission::path::SafetyEnvelope;
use twinspect::mission::planner::{self, MissionPlan};
use twinspect::mission::spec::MissionSpec;
use twinspect::vehicle::telemetry::TelemetryState;
use twinspect::vehicle::{Vehicle, VehicleConfig};
use twinspect_sim::config::{CameraConfig, SimConfig};
use twinspect_sim::runner::{SimHandle, SimVehicle};
use twinspect_sim::world::{Scene, Variant};

use crate::mqtt::{Broker, Ground, KEY, Received, assert_complete_and_ordered, free_port};
use crate::projection::project_truth_mesh;
use crate::relay::Relay;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The plan of `missions/{name}.toml`.
fn plan_of(name: &str) -> MissionPlan {
    let spec = MissionSpec::load(&repo().join(format!("missions/{name}.toml"))).unwrap();
    planner::plan(&spec).unwrap()
}

fn tower_plan() -> MissionPlan {
    plan_of("sim-tower")
}

async fn spawn_sim(plan: &MissionPlan, config: SimConfig) -> SimHandle {
    spawn_scene(plan, "tower", config).await
}

/// The simulator at the plan's launch point with the built-in scene `scene`.
async fn spawn_scene(plan: &MissionPlan, scene: &str, config: SimConfig) -> SimHandle {
    let launch = plan.frame().geodetic_from_enu(&Vector3::from(plan.home_enu_m));
    let home = twinspect_sim::geo::Geodetic {
        lat_deg: launch.lat_deg,
        lon_deg: launch.lon_deg,
        alt_amsl_m: launch.alt_amsl_m,
    };
    let scene = Scene::builtin(scene, Variant::Reference).unwrap();
    SimVehicle::spawn(SimConfig { home: Some(home), ..config }, Some(Arc::new(scene))).await.unwrap()
}

async fn connect(sim: &SimHandle) -> Arc<Vehicle> {
    connect_to(sim.local_addr).await
}

/// The agent's vehicle, through the link at `address` (the simulator or a relay to it).
async fn connect_to(address: std::net::SocketAddr) -> Arc<Vehicle> {
    // The agent's log shows with --nocapture.
    let _ = tracing_subscriber::fmt().with_test_writer().with_env_filter("twinspect=info").try_init();
    let link = Link::connect(LinkConfig::new(Address::UdpOut(address), Identity::companion(1))).await.unwrap();
    Arc::new(Vehicle::connect(Arc::new(link), Duration::from_secs(5), VehicleConfig::default()).await.unwrap())
}

fn fly_config(plan: MissionPlan, out: &Path) -> FlyConfig {
    let path = repo().join("firmware-config/px4/inspection-quad.params");
    let baseline = ParamFile::parse(&path, &std::fs::read_to_string(&path).unwrap()).unwrap();
    FlyConfig {
        plan,
        spec_sha256: "spec".into(),
        plan_sha256: "plan".into(),
        out_dir: out.to_path_buf(),
        resume: false,
        baseline: Some(baseline),
        apply_baseline: true,
        force: false,
        camera_component: 100,
        // The simulator's default mount (sim CameraConfig::default).
        mount: Mount { offset_frd_m: Vector3::new(0.1, 0.0, 0.05) },
        preflight_wait: Duration::from_secs(10),
        reshoot_timeout: Duration::from_secs(30),
        camera_folder: None,
    }
}

#[derive(serde::Deserialize)]
struct TruthFrame {
    image_index: i32,
    time_utc_us: u64,
    position_enu_m: [f64; 3],
    forward_enu: [f64; 3],
    gnss_bias_enu_m: [f64; 3],
}

#[derive(serde::Deserialize)]
struct TruthFile {
    frames: Vec<TruthFrame>,
}

fn percentile(values: &mut [f64], p: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * p).round() as usize]
}

/// Centre (m) and optical-axis (°) errors of every stored frame against
/// the simulator's truth, the centre errors less the navigation's GNSS
/// bias at exposure (the agent's own share), and that bias's size (m).
fn pose_errors(dataset_dir: &Path, image_dir: &Path) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let truth: TruthFile =
        serde_json::from_str(&std::fs::read_to_string(image_dir.join("truth.json")).unwrap()).unwrap();
    let dataset = Dataset::resume(dataset_dir, None).unwrap();
    let (mut centre_m, mut axis_deg, mut own_m, mut bias_m) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for frame in dataset.frames() {
        let t = truth.frames.iter().find(|t| t.image_index == frame.image_index).unwrap();
        let error = Vector3::from(frame.position_enu_m) - Vector3::from(t.position_enu_m);
        centre_m.push(error.norm());
        own_m.push((error - Vector3::from(t.gnss_bias_enu_m)).norm());
        bias_m.push(Vector3::from(t.gnss_bias_enu_m).norm());
        let [w, x, y, z] = frame.enu_from_camera_wxyz;
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let forward = q * Vector3::z();
        axis_deg.push(forward.dot(&Vector3::from(t.forward_enu)).clamp(-1.0, 1.0).acos().to_degrees());
    }
    (centre_m, axis_deg, own_m, bias_m)
}

fn assert_complete(summary: &FlightSummary, plan: &MissionPlan, out: &Path) {
    assert!(matches!(summary.phase, Phase::Finished { complete: true, early: None }), "{summary:?}");
    assert_eq!(summary.stored, summary.sortie_captures, "{summary:?}");
    let dataset = Dataset::resume(out, None).unwrap();
    let mut stored: Vec<usize> = dataset.frames().iter().map(|f| f.capture_index).collect();
    stored.sort();
    let sortie = &plan.sorties[0];
    let expected: Vec<usize> = (sortie.first_capture..sortie.first_capture + sortie.capture_count).collect();
    assert_eq!(stored, expected, "every planned capture of the sortie, once");
    let transforms: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("transforms.json")).unwrap()).unwrap();
    let frames = transforms["frames"].as_array().unwrap();
    assert_eq!(frames.len(), expected.len());
    // The structure's volume, for reconstruction.
    assert_eq!(transforms["scene_box_enu_m"].as_array().map(Vec::len), Some(2), "{}", transforms["scene_box_enu_m"]);
    for f in frames {
        assert!(out.join(f["file_path"].as_str().unwrap()).exists(), "{f}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sim_tower_mission_is_flown_end_to_end_with_every_capture_stored_and_tagged_within_the_gnss_error() {
    let plan = tower_plan();
    let sim = spawn_sim(&plan, SimConfig { time_scale: 5.0, ..SimConfig::default() }).await;
    let vehicle = connect(&sim).await;
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    let summary = fly(vehicle, fly_config(plan.clone(), &dataset_dir), None).await.unwrap();
    assert_complete(&summary, &plan, &dataset_dir);
    let (mut centre_m, mut axis_deg, mut own_m, mut bias_m) = pose_errors(&dataset_dir, &sim.image_dir);
    let (c95, a95, own95, bias95) = (
        percentile(&mut centre_m, 0.95),
        percentile(&mut axis_deg, 0.95),
        percentile(&mut own_m, 0.95),
        percentile(&mut bias_m, 0.95),
    );
    let (c50, a50) = (percentile(&mut centre_m, 0.5), percentile(&mut axis_deg, 0.5));
    println!(
        "pose tags vs truth over {} frames: centre median {:.4} m p95 {c95:.4} m max {:.4} m; axis median {a50:.3}° p95 {a95:.3}° max {:.3}°",
        centre_m.len(),
        c50,
        centre_m.last().unwrap(),
        axis_deg.last().unwrap()
    );
    println!(
        "less the navigation's GNSS bias: centre median {:.4} m p95 {own95:.4} m max {:.4} m",
        percentile(&mut own_m, 0.5),
        own_m.last().unwrap()
    );
    // The simulator's default GNSS: white noise of 1 cm per horizontal
    // axis and 1.5 cm vertical, which the pose fit over ±0.25 s of
    // telemetry averages to a third, and a bias wandering by 1 cm per axis
    // over a minute, which no fit can see (its 3-D size alone reaches
    // 2.8 cm at the 95th percentile of the walk, and one flight's frames
    // sample a few minutes of it: 4.2 cm in one run). So the agent's own share
    // (the tag against the truth plus that bias) is held tight, and the
    // whole error to what this run's bias allows beside it. The bias is
    // drawn with the wall clock's steps, so its size changes from run to
    // run with the machine's load: a fixed bound on the whole error (it was
    // 4.5 cm) failed in an unlucky draw (4.56 cm, with the agent's share
    // in bounds). Measured p95: 1.1 cm less the bias (as a third of the
    // noise predicts), 2.3–3.2 cm in all (3.7–4.0 cm when the two
    // neighbouring samples were interpolated).
    println!("GNSS bias p95 {bias95:.4} m");
    assert!(own95 <= 0.015, "centre error less the GNSS bias p95 {own95} m");
    assert!(c95 <= bias95 + 0.015, "centre error p95 {c95} m against a GNSS bias of p95 {bias95} m");
    assert!(a95 <= 0.3, "axis error p95 {a95}°");
    // No frame is grossly wrong (a stale gimbal angle would be tens of degrees).
    assert!(*axis_deg.last().unwrap() <= 1.0, "axis error max {}°", axis_deg.last().unwrap());

    // transforms.json read back as a NeRF tool would: the truth mesh lands
    // on the rendered object; turned by 2°, it visibly does not.
    let scene = Scene::builtin("tower", Variant::Reference).unwrap();
    let identity = UnitQuaternion::identity();
    let projected = project_truth_mesh(&dataset_dir, &sim.image_dir, &scene, 8, &identity);
    assert_eq!(projected.len(), 8);
    for p in &projected {
        println!("{}: {} mesh points in view, {:.1} % on the object", p.file_path, p.in_view, 100.0 * p.on_object);
        assert!(p.in_view >= 50 && p.on_object >= 0.97, "{p:?}");
    }
    let turned = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 2f64.to_radians());
    let off = project_truth_mesh(&dataset_dir, &sim.image_dir, &scene, 8, &turned);
    let mean_off = off.iter().map(|p| p.on_object).sum::<f64>() / off.len() as f64;
    println!("turned by 2°: {:.1} % on the object", 100.0 * mean_off);
    assert!(mean_off < 0.95, "a 2° error should move the mesh off the object: {off:?}");
    sim.shutdown().await;
}

/// Flies sorties until the coverage is complete (a fresh battery each
/// time, as a crew would), each on a new simulator made by `sim_config`;
/// returns the summaries.
async fn fly_until_complete(
    plan: &MissionPlan,
    out: &Path,
    sim_config: impl Fn(usize) -> SimConfig,
) -> Vec<FlightSummary> {
    let mut summaries = Vec::new();
    for sortie in 0..3 {
        let sim = spawn_sim(plan, sim_config(sortie)).await;
        let vehicle = connect(&sim).await;
        let config = FlyConfig { resume: sortie > 0, ..fly_config(plan.clone(), out) };
        // A sortie takes one to three minutes here; one that has not ended
        // in ten is a hung agent, and says so instead of hanging the suite.
        let summary = tokio::time::timeout(std::time::Duration::from_secs(600), fly(vehicle, config, None))
            .await
            .unwrap_or_else(|_| panic!("sortie {sortie} did not end within 600 s: the agent hung"))
            .unwrap();
        sim.shutdown().await;
        let complete = summary.stored == plan.captures.len();
        summaries.push(summary);
        if complete {
            return summaries;
        }
    }
    panic!("coverage still incomplete after three sorties: {summaries:?}");
}

fn assert_every_capture_once(plan: &MissionPlan, out: &Path) {
    let dataset = Dataset::resume(out, None).unwrap();
    let mut stored: Vec<usize> = dataset.frames().iter().map(|f| f.capture_index).collect();
    stored.sort();
    assert_eq!(stored, (0..plan.captures.len()).collect::<Vec<_>>(), "every planned capture, once");
    let transforms: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("transforms.json")).unwrap()).unwrap();
    assert_eq!(transforms["frames"].as_array().unwrap().len(), plan.captures.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn low_battery_returns_home_and_the_next_sortie_completes_the_coverage() {
    let plan = tower_plan();
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    // A heavy first flight (twice the planned power, a half-charged
    // battery that still passes preflight), then a normal one.
    let summaries = fly_until_complete(&plan, &dataset_dir, |sortie| {
        let mut config = SimConfig { time_scale: 5.0, ..SimConfig::default() };
        if sortie == 0 {
            config.battery.initial_fraction = 0.5;
            config.battery.flight_power_w = 500.0;
        }
        config
    })
    .await;
    let first = &summaries[0];
    assert_eq!(first.phase, Phase::Finished { complete: false, early: Some(ReturnReason::LowBattery) }, "{first:?}");
    let resume = first.resume_capture.unwrap();
    assert!(resume > 0 && resume < plan.captures.len(), "{first:?}");
    assert_eq!(summaries.len(), 2, "{summaries:?}");
    assert_every_capture_once(&plan, &dataset_dir);
}

/// Frames the journal holds so far (complete lines only).
fn journal_frames(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("journal.jsonl"))
        .map(|text| text.lines().filter(|l| l.starts_with(r#"{"type":"frame""#)).count())
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_killed_mid_flight_and_restarted_with_resume_loses_and_repeats_no_frame() {
    let plan = tower_plan();
    let sim = spawn_sim(&plan, SimConfig { time_scale: 3.0, ..SimConfig::default() }).await;
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    let spec = repo().join("missions/sim-tower.toml");
    let connect = format!("udpout:{}", sim.local_addr);
    let args = {
        let (spec, connect, dataset_dir) = (spec.clone(), connect.clone(), dataset_dir.clone());
        move |resume: bool| {
            let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"));
            command
                .arg("--quiet")
                .arg("fly")
                .arg(&spec)
                .args(["--connect", &connect, "--role", "companion", "--apply-params", "--out"])
                .arg(&dataset_dir)
                .stdout(std::process::Stdio::null());
            if resume {
                command.arg("--resume");
            }
            command
        }
    };
    let mut first = args(false).spawn().unwrap();
    let started = std::time::Instant::now();
    while journal_frames(&dataset_dir) < 40 {
        assert!(started.elapsed() < Duration::from_secs(300), "the first agent stored too few frames");
        assert!(first.try_wait().unwrap().is_none(), "the first agent ended by itself");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // SIGKILL: no chance to flush or close anything.
    first.kill().unwrap();
    first.wait().unwrap();
    let killed_at = journal_frames(&dataset_dir);
    // The vehicle flies on without its agent for a while.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let mut second = args(true);
    second.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let output = tokio::task::spawn_blocking(move || second.output().unwrap()).await.unwrap();
    // Its summary line (phase, captures stored, re-shot, given up) and
    // errors say why, should it fail.
    assert_eq!(
        output.status.code(),
        Some(0),
        "the resumed agent did not complete the coverage: {}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(killed_at >= 40 && killed_at < plan.captures.len(), "{killed_at}");
    assert_every_capture_once(&plan, &dataset_dir);
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fly_with_refine_refines_the_completed_capture_after_landing_and_keeps_the_telemetry_as_the_prior() {
    let plan = plan_of("sim-chair");
    let sim = spawn_scene(&plan, "chair", SimConfig { time_scale: 5.0, ..SimConfig::default() }).await;
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"));
    command
        .arg("--quiet")
        .arg("fly")
        .arg(repo().join("missions/sim-chair.toml"))
        .args(["--connect", &format!("udpout:{}", sim.local_addr), "--role", "companion", "--apply-params"])
        .arg("--out")
        .arg(&dataset_dir)
        // RTK-grade telemetry, as the simulator's default GNSS.
        .args([
            "--refine",
            "--prior-horizontal-m",
            "0.02",
            "--prior-vertical-m",
            "0.03",
            "--prior-attitude-deg",
            "0.2",
        ]);
    let output = tokio::task::spawn_blocking(move || command.output().unwrap()).await.unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert_eq!(output.status.code(), Some(0), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("refined"), "{stdout}");

    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dataset_dir.join(name)).unwrap()).unwrap()
    };
    let (prior, refined, report) = (read("transforms.prior.json"), read("transforms.json"), read("refine.json"));
    let prior_frames = prior["frames"].as_array().unwrap();
    assert_eq!(prior_frames.len(), plan.captures.len(), "the prior is the flight's transforms.json");
    assert_eq!(report["prior_sigma"], json!({"horizontal_m": 0.02, "vertical_m": 0.03, "attitude_deg": 0.2}));
    let median_px = |key: &str| report[key]["median_px"].as_f64().unwrap();
    // The flown frames are JPEGs, some taken on the move: about half a pixel.
    let (before_px, after_px) = (median_px("reprojection_before"), median_px("reprojection_after"));
    assert!(after_px <= 1.0 && after_px <= before_px, "median reprojection {before_px} → {after_px} px");
    // Good telemetry is moved by centimetres at most.
    let centre = |f: &serde_json::Value| {
        let m = &f["transform_matrix"];
        Vector3::new(m[0][3].as_f64().unwrap(), m[1][3].as_f64().unwrap(), m[2][3].as_f64().unwrap())
    };
    let refined_frames = refined["frames"].as_array().unwrap();
    assert!(
        refined_frames.len() * 10 >= prior_frames.len() * 9,
        "{} of {} frames kept",
        refined_frames.len(),
        prior_frames.len()
    );
    for f in refined_frames {
        let p = prior_frames.iter().find(|p| p["file_path"] == f["file_path"]).unwrap();
        let moved_m = (centre(f) - centre(p)).norm();
        assert!(moved_m < 0.1, "{} moved {moved_m} m", f["file_path"]);
    }
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_20_percent_packet_loss_each_way_every_capture_is_stored_once() {
    let plan = tower_plan();
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    let faults = twinspect_sim::faults::LinkFaults { loss: 0.2, ..Default::default() };
    // Lost reports are re-requested, lost commands retried; should the
    // re-shoots cost the battery, a second sortie finishes the coverage.
    let summaries = fly_until_complete(&plan, &dataset_dir, |sortie| SimConfig {
        time_scale: 5.0,
        seed: 7 + sortie as u64,
        faults_in: faults.clone(),
        faults_out: faults.clone(),
        ..SimConfig::default()
    })
    .await;
    assert_every_capture_once(&plan, &dataset_dir);
    // The summaries' re-shoots are exactly the frames the dataset flags.
    let dataset = Dataset::resume(&dataset_dir, None).unwrap();
    let flagged: BTreeSet<usize> = dataset.frames().iter().filter(|f| f.reshot).map(|f| f.capture_index).collect();
    let summarised: BTreeSet<usize> = summaries.iter().flat_map(|s| s.reshot.clone()).collect();
    assert_eq!(flagged, summarised);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mission_start_the_vehicle_keeps_denying_ends_the_sortie_on_the_ground_with_the_reason() {
    let plan = tower_plan();
    let out = tempfile::tempdir().unwrap();
    let mut config = SimConfig { time_scale: 5.0, ..SimConfig::default() };
    config.command_faults.denied = vec![mavlink::dialects::ardupilotmega::MavCmd::MAV_CMD_MISSION_START as u16];
    let sim = spawn_sim(&plan, config).await;
    let vehicle = connect(&sim).await;
    let summary =
        tokio::time::timeout(Duration::from_secs(120), fly(vehicle, fly_config(plan.clone(), out.path()), None))
            .await
            .expect("a denied start must end the sortie, not leave the agent waiting")
            .unwrap();
    let Phase::Failed { reason } = &summary.phase else { panic!("{:?}", summary.phase) };
    assert!(reason.contains("mission start") && reason.contains("3 attempts"), "{reason}");
    assert_eq!(summary.stored, 0);
    sim.shutdown().await;
}

/// Steps the machine; a re-shoot it asks for is answered as done at once (a
/// replay follows the recorded flight, whatever the machine decides).
fn step(state: &mut FlightState, event: Event, now_s: f64, log: &mut Vec<Action>) {
    let actions = state.step(event, now_s);
    for action in &actions {
        if let Action::Reshoot { capture_index } = action {
            log.push(action.clone());
            step(state, Event::ReshootDone { capture_index: *capture_index }, now_s, log);
        } else {
            log.push(action.clone());
        }
    }
}

/// Replays a recording through the agent's pure parts — telemetry,
/// heartbeat monitor, event watcher, state machine, frame matching on the
/// camera's own reports — at the recording's own times; returns the
/// actions in order and the final state.
fn replay(recording: &twinspect::link::tlog::Recording, plan: &MissionPlan) -> (Vec<Action>, FlightState) {
    use twinspect::capture::matching::{match_capture, tolerance_for};
    use twinspect::capture::pose_sync::enu_from_camera_of_message_q;
    use twinspect::link::Component;
    use twinspect::link::camera::CapturedImage;
    use twinspect::link::heartbeat::{HeartbeatConfig, HeartbeatMonitor};

    let frame = plan.frame();
    let home = frame.geodetic_from_enu(&Vector3::from(plan.home_enu_m));
    let mission = next_sortie(plan, &BTreeSet::new(), home).unwrap().unwrap();
    let envelope = SafetyEnvelope::new(&plan.spec, &plan.solid, &frame);
    let tolerance = tolerance_for(&plan.captures);
    let (mut state, mut actions) = FlightState::new(mission.plan.clone(), BTreeSet::new());
    // Preflight, upload and arming happened as the recording shows; the
    // start is when the vehicle first reports mission mode.
    for event in [Event::PreflightPassed, Event::Uploaded, Event::Armed] {
        step(&mut state, event, 0.0, &mut actions);
    }
    let mut started = false;
    let mut telemetry = TelemetryState::default();
    let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
    let mut watcher = Watcher::new(false);
    let epoch = std::time::Instant::now();
    let first_us = recording.records.first().unwrap().time_unix_us;
    let mut next_tick_s = 0.0;
    for record in &recording.records {
        // Only what the vehicle (1/1) and its camera (1/100) sent.
        let (Some(message), 1, 1 | 100) = (&record.message, record.system_id, record.component_id) else {
            continue;
        };
        let now_s = (record.time_unix_us - first_us) as f64 * 1e-6;
        let now = epoch + Duration::from_secs_f64(now_s);
        monitor.on_message(Component::new(record.system_id, record.component_id), message, now);
        telemetry.apply(message);
        if let mavlink::dialects::ardupilotmega::MavMessage::CAMERA_IMAGE_CAPTURED(m) = message {
            let image = CapturedImage::from_message(m);
            let centre = frame.enu_from_geodetic(&twinspect::geo::Geodetic {
                lat_deg: image.lat_deg,
                lon_deg: image.lon_deg,
                alt_amsl_m: image.alt_amsl_m,
            });
            let forward = enu_from_camera_of_message_q(image.attitude_q_wxyz) * Vector3::z();
            if image.captured
                && let Some(capture_index) = match_capture(&plan.captures, &centre, &forward, tolerance)
                && !state.stored.contains(&capture_index)
            {
                step(&mut state, Event::FrameStored { capture_index }, now_s, &mut actions);
            }
        }
        let Some(autopilot) = monitor.primary() else { continue };
        if !started {
            if autopilot.mode != twinspect::link::modes::FlightMode::Mission {
                continue;
            }
            started = true;
            next_tick_s = now_s;
            step(&mut state, Event::MissionStarted, now_s, &mut actions);
        }
        while now_s >= next_tick_s {
            monitor.on_tick(now);
            for event in watcher.events(&telemetry, monitor.primary(), &state, plan, &envelope, &frame) {
                step(&mut state, event, next_tick_s, &mut actions);
            }
            step(&mut state, Event::Tick, next_tick_s, &mut actions);
            next_tick_s += 0.1;
        }
    }
    (actions, state)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_flight_replays_through_the_state_machine_to_the_same_end_every_time() {
    let plan = tower_plan();
    let out = tempfile::tempdir().unwrap();
    let tlog = out.path().join("flight.tlog");
    let sim = spawn_sim(&plan, SimConfig { time_scale: 5.0, tlog: Some(tlog.clone()), ..SimConfig::default() }).await;
    let vehicle = connect(&sim).await;
    let summary = fly(vehicle, fly_config(plan.clone(), &out.path().join("capture")), None).await.unwrap();
    // Two more heartbeats into the recording: the disarmed one the agent
    // ended on may be the last record, still in the recorder's buffer.
    tokio::time::sleep(Duration::from_secs(2)).await;
    sim.shutdown().await;
    assert!(matches!(summary.phase, Phase::Finished { complete: true, .. }), "{summary:?}");
    let recording = twinspect::link::tlog::read(&tlog).unwrap();
    let (actions, state) = replay(&recording, &plan);
    // The replay ends, and the same recording gives the same decisions.
    assert!(state.phase.is_final(), "{:?}: {actions:?}", state.phase);
    let (again, _) = replay(&recording, &plan);
    assert_eq!(actions, again);
    // It tagged and judged what the recording holds. How far it gets
    // depends on the recording: the replay re-requests nothing, so where
    // the live agent had to re-request a late image report (a loaded
    // machine renders late), the replay sees a ring left incomplete,
    // re-shoots that nothing answers, and follows the autopilot's own
    // hold. Rings and frames up to there are judged and stored.
    let judged = actions
        .iter()
        .filter(|a| matches!(a, Action::Report { kind, .. } if kind == "ring_complete" || kind == "ring_incomplete"))
        .count();
    assert!(judged >= 1, "no ring judged: {actions:?}");
    assert!(!state.stored.is_empty(), "no frame stored: {actions:?}");
}

/// The captures of `plan` stored once each in `out` (a single-sortie flight).
fn assert_single_sortie_complete(summary: &FlightSummary, plan: &MissionPlan, out: &Path) {
    assert_eq!(plan.sorties.len(), 1, "the test expects one sortie");
    assert_complete(summary, plan, out);
}

/// Reads the ground's messages into `log` until `until` holds for one (or `timeout`).
async fn ground_until(
    ground: &mut Ground,
    log: &mut Vec<Received>,
    what: &str,
    timeout: Duration,
    until: impl Fn(&Received) -> bool,
) {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let message = tokio::time::timeout(left, ground.messages.recv())
            .await
            .unwrap_or_else(|_| panic!("no {what} within {timeout:?}; last: {:?}", log.last()))
            .expect("ground task ended");
        let done = until(&message);
        log.push(message);
        if done {
            return;
        }
    }
}

fn now_utc_us() -> u64 {
    u64::try_from(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_micros()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sim_dog_mission_reports_over_mqtt_through_a_broker_restart_and_obeys_a_signed_pause_and_resume() {
    let plan = plan_of("sim-dog");
    let sim = spawn_scene(&plan, "dog", SimConfig { time_scale: 4.0, ..SimConfig::default() }).await;
    let vehicle = connect(&sim).await;
    let mut broker = Broker::spawn(free_port());
    let id = crate::mqtt::vehicle();
    let mut ground = Ground::connect(broker.port, &id).await;
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    let mut mqtt_config = crate::mqtt::config(&broker.url(), &id, &out.path().join("outbox"));
    mqtt_config.command_key = Some(KEY.to_vec());
    let (mqtt, commands) = twinspect::mqtt::Mqtt::start(mqtt_config).await.unwrap();
    let handle = mqtt.clone();
    let flight = tokio::spawn(fly(vehicle.clone(), fly_config(plan.clone(), &dataset_dir), Some((mqtt, commands))));
    let topic = |leaf: &str| format!("twinspect/{id}/{leaf}");
    let is_event = |m: &Received, kind: &str| m.topic == topic("events") && m.payload["kind"] == kind;
    let mut log = Vec::new();

    // A few captures in, the broker goes away for 3 s and comes back.
    for _ in 0..5 {
        ground_until(&mut ground, &mut log, "a capture event", Duration::from_secs(120), |m| is_event(m, "capture"))
            .await;
    }
    broker.stop();
    tokio::time::sleep(Duration::from_secs(3)).await;
    broker.start();
    // The agent re-asserts its state once it is back (and subscribed: it
    // subscribes first): commands sent before then would find no one. (The
    // broker publishes the agent's last will, offline, for the cut connection.)
    ground_until(&mut ground, &mut log, "the agent's state after the restart", Duration::from_secs(30), |m| {
        m.topic == topic("state") && !m.retain && m.payload["phase"] != "offline"
    })
    .await;

    // A signed pause holds the vehicle; a signed resume continues the mission.
    let cmd = topic("cmd");
    ground
        .publish(cmd.clone(), twinspect::mqtt::sign_command(KEY, "pause", now_utc_us(), "pause-0001", json!({})))
        .await;
    ground_until(&mut ground, &mut log, "the pause's ack", Duration::from_secs(30), |m| {
        m.topic == topic("cmd/ack") && m.payload["nonce"] == "pause-0001" && m.payload["stage"] == "execution"
    })
    .await;
    assert_eq!(log.last().unwrap().payload["accepted"], true, "{:?}", log.last());
    // The state is the latest value, not queued behind the ack: it may have come first.
    let paused = |m: &Received| m.topic == topic("state") && m.payload["phase"] == "paused";
    if !log.iter().any(paused) {
        ground_until(&mut ground, &mut log, "the paused state", Duration::from_secs(10), paused).await;
    }
    // A command without the key is refused and changes nothing.
    let forged =
        twinspect::mqtt::sign_command(b"not the operator's key", "abort", now_utc_us(), "forged-0001", json!({}));
    ground.publish(cmd.clone(), forged).await;
    ground_until(&mut ground, &mut log, "the forged command's ack", Duration::from_secs(10), |m| {
        m.topic == topic("cmd/ack") && m.payload["nonce"] == "forged-0001"
    })
    .await;
    assert_eq!(log.last().unwrap().payload["accepted"], false, "{:?}", log.last());
    // An image exposed just before the hold may still be on its way
    // (report, file, tagging and a synced write, slower on a loaded
    // machine): let it land, then no frame may arrive while paused (the
    // mission, flying on, would shoot one every 1–2 s of sim time).
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let stored_while_paused = journal_frames(&dataset_dir);
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(journal_frames(&dataset_dir), stored_while_paused, "captures went on while paused");
    ground.publish(cmd, twinspect::mqtt::sign_command(KEY, "resume", now_utc_us(), "resume-0001", json!({}))).await;
    ground_until(&mut ground, &mut log, "the surveying state again", Duration::from_secs(30), |m| {
        m.topic == topic("state") && m.payload["phase"] == "surveying"
    })
    .await;

    let summary = flight.await.unwrap().unwrap();
    handle.shutdown(Duration::from_secs(10)).await;
    assert_single_sortie_complete(&summary, &plan, &dataset_dir);
    ground_until(&mut ground, &mut log, "the result", Duration::from_secs(30), |m| m.topic == topic("result")).await;
    let result = &log.last().unwrap().payload;
    assert_eq!(result["summary"]["stored"], plan.captures.len(), "{result}");

    // Every QoS 1 event, the outage's included, arrived once at least and in order.
    let seqs: Vec<u64> =
        log.iter().filter(|m| m.topic == topic("events")).map(|m| m.payload["seq"].as_u64().unwrap()).collect();
    let last = *seqs.iter().max().unwrap();
    assert_complete_and_ordered(&seqs, *seqs.iter().min().unwrap()..last + 1);
    let mut captures: Vec<String> = log
        .iter()
        .filter(|m| is_event(m, "capture"))
        .map(|m| m.payload["message"].as_str().unwrap().to_owned())
        .collect();
    captures.sort();
    captures.dedup();
    assert_eq!(captures.len(), plan.captures.len(), "one capture event per stored frame");
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_camera_reporting_after_each_rings_grace_loses_no_frame_and_no_late_report_counts_as_a_reshoot() {
    // Every image is reported 20 simulated seconds after its exposure (a
    // slow card), longer than a ring's grace (1.5 s of the agent's clock,
    // 12 s at time scale 8): each ring ends with its last shots missing, so
    // the agent holds and re-shoots them, the last ring's from the hold
    // before the landing; the originals report meanwhile and are stored
    // first (the re-shoots' own images come later and are duplicates).
    let plan = plan_of("sim-chair");
    let camera = CameraConfig { report_latency_ms: 20_000.0, ..CameraConfig::default() };
    let sim = spawn_scene(&plan, "chair", SimConfig { time_scale: 8.0, camera, ..SimConfig::default() }).await;
    let vehicle = connect(&sim).await;
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    let summary = fly(vehicle, fly_config(plan.clone(), &dataset_dir), None).await.unwrap();
    let truth: TruthFile =
        serde_json::from_str(&std::fs::read_to_string(sim.image_dir.join("truth.json")).unwrap()).unwrap();
    sim.shutdown().await;
    assert_single_sortie_complete(&summary, &plan, &dataset_dir);
    assert!(truth.frames.len() > plan.captures.len(), "no re-shoot was flown: {} images", truth.frames.len());
    // Every stored frame is an original exposure: none is a re-shoot.
    assert_eq!(summary.reshot, Vec::<usize>::new());
    let dataset = Dataset::resume(&dataset_dir, None).unwrap();
    assert!(dataset.frames().iter().all(|f| !f.reshot), "a late original flagged as re-shot");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sim_chair_mission_rides_out_a_10_s_autopilot_link_blackout_and_stores_every_capture_once() {
    let plan = plan_of("sim-chair");
    let sim = spawn_scene(&plan, "chair", SimConfig { time_scale: 3.0, ..SimConfig::default() }).await;
    let relay = Relay::start(sim.local_addr).await;
    let vehicle = connect_to(relay.local_addr).await;
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    let flight = tokio::spawn(fly(vehicle.clone(), fly_config(plan.clone(), &dataset_dir), None));
    let started = std::time::Instant::now();
    while journal_frames(&dataset_dir) < 10 {
        assert!(started.elapsed() < Duration::from_secs(120), "too few frames before the blackout");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    relay.set_cut(true);
    let cut_at = journal_frames(&dataset_dir);
    let mut noticed = false;
    for _ in 0..100 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        noticed |= vehicle.heartbeat().is_some_and(|h| !h.alive);
    }
    assert_eq!(journal_frames(&dataset_dir), cut_at, "frames stored with no link");
    relay.set_cut(false);
    assert!(noticed, "the agent did not notice the blackout");
    assert!(relay.dropped() > 100, "the relay dropped only {} datagrams", relay.dropped());
    let summary = flight.await.unwrap().unwrap();
    assert_single_sortie_complete(&summary, &plan, &dataset_dir);
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_from_a_companion_camera_folder_are_timed_by_their_exif_and_tagged_within_the_gnss_error() {
    let plan = tower_plan();
    let sim = spawn_sim(&plan, SimConfig { time_scale: 5.0, ..SimConfig::default() }).await;
    let vehicle = connect(&sim).await;
    let out = tempfile::tempdir().unwrap();
    let dataset_dir = out.path().join("capture");
    // The simulated camera's files stand for a driver's: written to a
    // temporary name and renamed, stamped with DateTimeOriginal.
    let folder = CameraFolder { dir: sim.image_dir.clone(), file_delay: Duration::ZERO };
    let config = FlyConfig { camera_folder: Some(folder), ..fly_config(plan.clone(), &dataset_dir) };
    let summary = fly(vehicle, config, None).await.unwrap();
    assert_complete(&summary, &plan, &dataset_dir);
    let dataset = Dataset::resume(&dataset_dir, None).unwrap();
    assert_eq!(dataset.header().camera.make, "companion camera");
    // No frame went through the MAVLink reports: none has a residual against one.
    assert!(dataset.frames().iter().all(|f| f.sync_residual_m.is_none()), "a frame was tagged from a report");
    // Against the truth, matched by exposure time (EXIF keeps milliseconds).
    let truth: TruthFile =
        serde_json::from_str(&std::fs::read_to_string(sim.image_dir.join("truth.json")).unwrap()).unwrap();
    let mut centre_m: Vec<f64> = dataset
        .frames()
        .iter()
        .map(|f| {
            let t = truth
                .frames
                .iter()
                .min_by_key(|t| t.time_utc_us.abs_diff(f.time_utc_us))
                .filter(|t| t.time_utc_us.abs_diff(f.time_utc_us) <= 1_000)
                .unwrap_or_else(|| panic!("no true exposure within 1 ms of frame {}", f.capture_index));
            (Vector3::from(f.position_enu_m) - Vector3::from(t.position_enu_m)).norm()
        })
        .collect();
    let c95 = percentile(&mut centre_m, 0.95);
    println!("folder camera: centre error p95 {c95:.4} m over {} frames", centre_m.len());
    assert!(c95 <= 0.05, "centre error p95 {c95} m");
    sim.shutdown().await;
}
