//! Link figures for the issue notes: `cargo bench --bench link`.
//!
//! 1. Mission upload time of 100 and 500 items at 0 %, 10 % and 20 % loss
//!    each way, against the simulated PX4 in-process over UDP loopback at
//!    real time (time scale 1, so PX4's 250 ms re-request timeout is real),
//!    with the default transfer settings, next to the bound the link sets:
//!    every item costs one request/item round trip, and a round trip lost
//!    in either direction (probability 1 − (1 − p)²) costs the vehicle's
//!    250 ms re-request wait: n · (RTT + (1/(1 − p)² − 1) · 0.25 s).
//! 2. Throughput and CPU of the link at PX4's full telemetry rate: the
//!    release `twinspect-sim` of the same target directory runs as a separate
//!    process (build it first: `cargo build --release -p twinspect-sim`);
//!    this process runs only the link and reads its own CPU time from /proc.
//!
//! Plain `harness = false`: figures are printed, not asserted.

use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionType};
use twinspect::link::heartbeat::Identity;
use twinspect::link::mission_transfer::MissionUpload;
use twinspect::link::transport::Address;
use twinspect::link::{Link, LinkConfig};
use twinspect::vehicle::{Vehicle, VehicleConfig};
use twinspect_sim::config::SimConfig;
use twinspect_sim::faults::LinkFaults;
use twinspect_sim::runner::SimVehicle;

const RE_REQUEST_S: f64 = 0.25;

fn items(n: usize) -> Vec<MISSION_ITEM_INT_DATA> {
    (0..n)
        .map(|i| MISSION_ITEM_INT_DATA {
            param2: 1.0,
            x: 473_977_420 + i as i32 * 10,
            y: 85_455_940,
            z: 10.0,
            seq: i as u16,
            command: if i == 0 { MavCmd::MAV_CMD_NAV_TAKEOFF } else { MavCmd::MAV_CMD_NAV_WAYPOINT },
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..MISSION_ITEM_INT_DATA::default()
        })
        .collect()
}

async fn vehicle_with_loss(
    loss: f64,
) -> Result<(twinspect_sim::runner::SimHandle, Vehicle), Box<dyn std::error::Error>> {
    let faults = LinkFaults { loss, ..LinkFaults::default() };
    let sim =
        SimVehicle::spawn(SimConfig { faults_in: faults.clone(), faults_out: faults, ..SimConfig::default() }, None)
            .await?;
    let link = Link::connect(LinkConfig::new(Address::UdpOut(sim.local_addr), Identity::ground_station())).await?;
    let vehicle = Vehicle::connect(Arc::new(link), Duration::from_secs(5), VehicleConfig::default()).await?;
    Ok((sim, vehicle))
}

/// Median round trip of a parameter read on a clean link.
async fn round_trip_s(vehicle: &Vehicle) -> Result<f64, Box<dyn std::error::Error>> {
    let mut times = Vec::new();
    for _ in 0..21 {
        let started = Instant::now();
        vehicle.param("MIS_TAKEOFF_ALT").await?;
        times.push(started.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat.rsplit_once(')').map(|(_, r)| r.split_whitespace().collect()).unwrap_or_default();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(0.0);
    // utime and stime, in clock ticks of 100 Hz (Linux's USER_HZ).
    (ticks(11) + ticks(12)) / 100.0
}

async fn uploads() -> Result<(), Box<dyn std::error::Error>> {
    let (sim, clean) = vehicle_with_loss(0.0).await?;
    let rtt_s = round_trip_s(&clean).await?;
    drop(clean);
    sim.shutdown().await;
    println!("round trip (PARAM_REQUEST_READ → PARAM_VALUE, median of 21): {:.2} ms", rtt_s * 1e3);
    println!("{:>6} {:>6} {:>11} {:>11} {:>8}", "items", "loss", "upload (s)", "bound (s)", "ratio");
    for loss in [0.0, 0.1, 0.2] {
        for n in [100, 500] {
            let (sim, vehicle) = vehicle_with_loss(loss).await?;
            let started = Instant::now();
            let engine = MissionUpload::new(
                vehicle.target(),
                MavMissionType::MAV_MISSION_TYPE_MISSION,
                items(n),
                vehicle.config().transfer,
            );
            vehicle.link().run(engine).await?;
            let took_s = started.elapsed().as_secs_f64();
            let bound_s = n as f64 * (rtt_s + (1.0 / (1.0 - loss).powi(2) - 1.0) * RE_REQUEST_S);
            println!("{n:>6} {:>5.0}% {took_s:>11.2} {bound_s:>11.2} {:>8.2}", loss * 100.0, took_s / bound_s);
            drop(vehicle);
            sim.shutdown().await;
        }
    }
    Ok(())
}

async fn throughput() -> Result<(), Box<dyn std::error::Error>> {
    // The bench runs from <target>/release/deps; the simulator binary sits in <target>/release.
    let exe = std::env::current_exe()?;
    let binary = exe.parent().and_then(|deps| deps.parent()).ok_or("no target directory")?.join("twinspect-sim");
    if !binary.exists() {
        return Err(
            format!("{} not found: run `cargo build --release -p twinspect-sim` first", binary.display()).into()
        );
    }
    let mut child = std::process::Command::new(&binary)
        .args(["--link", "udpin:127.0.0.1:0"])
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    let stderr = child.stderr.take().ok_or("no stderr")?;
    let address = {
        use std::io::BufRead;
        let mut lines = std::io::BufReader::new(stderr).lines();
        let mut found = None;
        for line in lines.by_ref() {
            let line = line?;
            if let Some(at) = line.find("vehicle on ") {
                found = line[at + 11..].split_whitespace().next().map(str::to_string);
                break;
            }
        }
        std::thread::spawn(move || lines.for_each(drop));
        found.ok_or("the simulator did not say where it listens")?
    };
    let link = Link::connect(LinkConfig::new(format!("udpout:{address}").parse()?, Identity::ground_station())).await?;
    link.wait_for_autopilot(Duration::from_secs(5)).await?;
    tokio::time::sleep(Duration::from_secs(1)).await;
    let (stats0, cpu0, t0) = (link.stats(), cpu_seconds(), Instant::now());
    tokio::time::sleep(Duration::from_secs(10)).await;
    let (stats1, cpu1, elapsed_s) = (link.stats(), cpu_seconds(), t0.elapsed().as_secs_f64());
    let _ = child.kill();
    let messages = stats1.messages_in - stats0.messages_in;
    let bytes = stats1.bytes_in - stats0.bytes_in;
    println!(
        "link at PX4's telemetry rate: {:.0} msg/s, {:.1} kB/s in, link process CPU {:.2} % of one core",
        messages as f64 / elapsed_s,
        bytes as f64 / elapsed_s / 1e3,
        (cpu1 - cpu0) / elapsed_s * 100.0
    );
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        uploads().await?;
        throughput().await
    })
}
