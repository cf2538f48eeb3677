//! The ground-station commands through the real binary against the
//! simulated vehicle: `upload` (verified) and `download`, `params check`
//! and `params apply` with the baselines in `firmware-config/`, `status
//! --json`, and `record` followed by `replay`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use twinspect_sim::config::{Flavour, SimConfig};
use twinspect_sim::runner::{SimHandle, SimVehicle};

/// Runs the binary off the async runtime (the simulator lives on it).
async fn twinspect(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || Command::new(env!("CARGO_BIN_EXE_twinspect")).args(args).output().unwrap())
        .await
        .unwrap()
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

fn text(output: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr))
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn address(sim: &SimHandle) -> String {
    format!("udpout:{}", sim.local_addr)
}

async fn plan(spec: &str, out: &Path) {
    let output = twinspect(vec![
        "-q".into(),
        "plan".into(),
        repo(spec).display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ])
    .await;
    assert!(output.status.success(), "{}", text(&output));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_planned_px4_mission_is_uploaded_verified_and_downloaded_back() {
    let dir = tempfile::tempdir().unwrap();
    plan("missions/sim-tower.toml", dir.path()).await;
    let sim = SimVehicle::spawn(SimConfig::default(), None).await.unwrap();
    let plan_path = dir.path().join("mission.plan").display().to_string();
    let output = twinspect(args(&["upload", &plan_path, "--connect", &address(&sim)])).await;
    assert!(output.status.success(), "{}", text(&output));
    assert!(text(&output).contains("verified"), "{}", text(&output));

    let back = dir.path().join("back.waypoints");
    let output =
        twinspect(args(&["download", "--connect", &address(&sim), "--out", &back.display().to_string()])).await;
    assert!(output.status.success(), "{}", text(&output));
    let downloaded = std::fs::read_to_string(&back).unwrap();
    let planned = std::fs::read_to_string(dir.path().join("mission.waypoints")).unwrap();
    assert!(downloaded.starts_with("QGC WPL 110\n"));
    assert_eq!(downloaded.lines().count(), planned.lines().count(), "home row plus every item");
    // Same commands in the same order as the planner's own .waypoints.
    let commands = |t: &str| t.lines().skip(2).map(|l| l.split('\t').nth(3).unwrap().to_string()).collect::<Vec<_>>();
    assert_eq!(commands(&downloaded), commands(&planned));
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_ardupilot_mission_from_waypoints_is_uploaded_with_home_as_item_zero() {
    let dir = tempfile::tempdir().unwrap();
    plan("missions/building.toml", dir.path()).await;
    let sim = SimVehicle::spawn(SimConfig { flavour: Flavour::Ardupilot, ..SimConfig::default() }, None).await.unwrap();
    let waypoints = dir.path().join("mission.waypoints").display().to_string();
    let output = twinspect(args(&["upload", &waypoints, "--connect", &address(&sim)])).await;
    assert!(output.status.success(), "{}", text(&output));
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_px4_mission_is_refused_by_an_ardupilot_vehicle_before_anything_is_sent() {
    let dir = tempfile::tempdir().unwrap();
    plan("missions/sim-tower.toml", dir.path()).await;
    let sim = SimVehicle::spawn(SimConfig { flavour: Flavour::Ardupilot, ..SimConfig::default() }, None).await.unwrap();
    let plan_path = dir.path().join("mission.plan").display().to_string();
    let output = twinspect(args(&["upload", &plan_path, "--connect", &address(&sim)])).await;
    assert!(!output.status.success());
    assert!(text(&output).contains("mission.plan"), "{}", text(&output));
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_baseline_in_firmware_config_is_checked_applied_and_then_matches() {
    for (flavour, file) in [
        (Flavour::Px4, "firmware-config/px4/inspection-quad.params"),
        (Flavour::Ardupilot, "firmware-config/ardupilot/inspection-quad.parm"),
    ] {
        let sim = SimVehicle::spawn(SimConfig { flavour, ..SimConfig::default() }, None).await.unwrap();
        let baseline = repo(file).display().to_string();
        let check = twinspect(args(&["params", "check", &baseline, "--connect", &address(&sim)])).await;
        assert!(!check.status.success(), "a fresh vehicle differs from the baseline: {}", text(&check));
        assert!(text(&check).contains("differ"), "{}", text(&check));
        let apply = twinspect(args(&["params", "apply", &baseline, "--connect", &address(&sim)])).await;
        assert!(apply.status.success(), "{file}: {}", text(&apply));
        let again = twinspect(args(&["params", "check", &baseline, "--connect", &address(&sim)])).await;
        assert!(again.status.success(), "{file}: {}", text(&again));
        sim.shutdown().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_baseline_for_the_other_firmware_is_refused() {
    let sim = SimVehicle::spawn(SimConfig::default(), None).await.unwrap();
    let baseline = repo("firmware-config/ardupilot/inspection-quad.parm").display().to_string();
    let output = twinspect(args(&["params", "apply", &baseline, "--connect", &address(&sim)])).await;
    assert!(!output.status.success());
    assert!(text(&output).contains("is for ArduPilot"), "{}", text(&output));
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn status_prints_one_json_object_per_line() {
    let sim = SimVehicle::spawn(SimConfig::default(), None).await.unwrap();
    let output =
        twinspect(args(&["status", "--connect", &address(&sim), "--json", "--count", "2", "--interval-s", "0.5"]))
            .await;
    assert!(output.status.success(), "{}", text(&output));
    let lines: Vec<serde_json::Value> =
        String::from_utf8_lossy(&output.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[1]["autopilot"], "Px4");
    assert_eq!(lines[1]["armed"], false);
    assert!(lines[1]["telemetry"]["position"]["lat_deg"].as_f64().is_some(), "{}", lines[1]);
    assert!(lines[1]["link"]["messages_in"].as_u64().unwrap() > 10);
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_made_by_record_is_read_back_by_replay() {
    let dir = tempfile::tempdir().unwrap();
    let tlog = dir.path().join("flight.tlog").display().to_string();
    let sim = SimVehicle::spawn(SimConfig::default(), None).await.unwrap();
    let output = twinspect(args(&["record", "--connect", &address(&sim), "--out", &tlog, "--duration-s", "2"])).await;
    assert!(output.status.success(), "{}", text(&output));
    assert!(!Path::new(&format!("{tlog}.part")).exists());
    let replay = twinspect(args(&["replay", &tlog, "--json"])).await;
    assert!(replay.status.success(), "{}", text(&replay));
    let census: serde_json::Value = serde_json::from_slice(&replay.stdout).unwrap();
    assert_eq!(census["stats"]["crc_failures"], 0);
    assert!(census["stats"]["decoded"].as_u64().unwrap() > 50, "{census}");
    assert_eq!(census["heartbeat"]["autopilot"], "MAV_AUTOPILOT_PX4", "{}", census["heartbeat"]);
    sim.shutdown().await;
}
