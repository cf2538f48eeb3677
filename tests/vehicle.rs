//! Vehicle capabilities against the simulated vehicle over real MAVLink
//! sockets: actions, telemetry, parameters, camera, and mission transfer
//! through a lossy, duplicating, reordering link.

use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionType, MavParamType};
use twinspect::link::camera::CaptureTrackerConfig;
use twinspect::link::command::CommandConfig;
use twinspect::link::heartbeat::Identity;
use twinspect::link::mission_transfer::TransferConfig;
use twinspect::link::modes::FlightMode;
use twinspect::link::param::ParamValue;
use twinspect::link::transport::Address;
use twinspect::link::{Link, LinkConfig};
use twinspect::vehicle::{Vehicle, VehicleConfig};
use twinspect_sim::config::{Flavour, SimConfig};
use twinspect_sim::faults::LinkFaults;
use twinspect_sim::runner::{SimHandle, SimVehicle};

async fn connect(sim: &SimHandle, config: VehicleConfig) -> Vehicle {
    let link =
        Link::connect(LinkConfig::new(Address::UdpOut(sim.local_addr), Identity::ground_station())).await.unwrap();
    Vehicle::connect(Arc::new(link), Duration::from_secs(5), config).await.unwrap()
}

/// A mission of `n` items around the simulator's home: takeoff, then waypoints.
fn mission(sim: &SimHandle, n: usize) -> Vec<MISSION_ITEM_INT_DATA> {
    let (lat, lon) = (sim.home.lat_deg, sim.home.lon_deg);
    (0..n)
        .map(|i| {
            let (command, frame) = if i == 0 {
                (MavCmd::MAV_CMD_NAV_TAKEOFF, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
            } else {
                (MavCmd::MAV_CMD_NAV_WAYPOINT, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
            };
            let angle = i as f64 * 0.1;
            MISSION_ITEM_INT_DATA {
                param1: 0.0,
                param2: 1.0,
                param3: 0.0,
                param4: (i % 360) as f32,
                x: ((lat + 2e-4 * angle.cos()) * 1e7).round() as i32,
                y: ((lon + 3e-4 * angle.sin()) * 1e7).round() as i32,
                z: 10.0 + (i % 7) as f32,
                seq: i as u16,
                command,
                target_system: 0,
                target_component: 0,
                frame,
                current: 0,
                autocontinue: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_500_item_mission_uploads_and_verifies_through_20_percent_loss_duplication_and_reordering() {
    let faults = LinkFaults { loss: 0.2, duplicate: 0.05, reorder: 0.05, ..LinkFaults::default() };
    // Simulated time 5× faster: the vehicle re-asks for a lost item after
    // 50 ms instead of 250 ms. Our item timeout is shortened to match, as
    // loopback round trips take well under a millisecond.
    let sim = SimVehicle::spawn(
        SimConfig { time_scale: 5.0, faults_in: faults.clone(), faults_out: faults, ..SimConfig::default() },
        None,
    )
    .await
    .unwrap();
    let transfer = TransferConfig { item_timeout: Duration::from_millis(50), ..TransferConfig::default() };
    let command = CommandConfig { retries: 10, ..CommandConfig::default() };
    let vehicle = connect(&sim, VehicleConfig { command, transfer }).await;
    let items = mission(&sim, 500);
    let report = vehicle.upload_verified(items.clone(), MavMissionType::MAV_MISSION_TYPE_MISSION).await.unwrap();
    assert_eq!(report.items, 500);
    let stats = vehicle.link().stats();
    assert!(stats.sequence_gaps > 50, "the link was not lossy: {stats:?}");
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_survive_30_percent_loss_each_way() {
    let faults = LinkFaults { loss: 0.3, ..LinkFaults::default() };
    let sim =
        SimVehicle::spawn(SimConfig { faults_in: faults.clone(), faults_out: faults, ..SimConfig::default() }, None)
            .await
            .unwrap();
    // At 30 % loss each way a round trip fails 51 % of the time; ten
    // retries leave a 0.06 % chance per command.
    let command = CommandConfig { retries: 10, timeout: Duration::from_millis(300), ..CommandConfig::default() };
    let vehicle = connect(&sim, VehicleConfig { command, ..VehicleConfig::default() }).await;
    for _ in 0..5 {
        vehicle.arm(false).await.unwrap();
        vehicle.disarm(false).await.unwrap();
    }
    vehicle.set_mode(FlightMode::Hold).await.unwrap();
    vehicle.wait_mode(FlightMode::Hold, Duration::from_secs(5)).await.unwrap();
    vehicle.wait_armed(false, Duration::from_secs(5)).await.unwrap();
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_vehicle_arms_takes_off_points_its_gimbal_shoots_and_lands() {
    let sim = SimVehicle::spawn(SimConfig { time_scale: 5.0, ..SimConfig::default() }, None).await.unwrap();
    let vehicle = connect(&sim, VehicleConfig::default()).await;
    vehicle
        .wait_until("home and GNSS", Duration::from_secs(5), |t, _| t.home.is_some() && t.gnss.is_some())
        .await
        .unwrap();
    let camera = vehicle.camera(100, CaptureTrackerConfig::default());
    vehicle.arm(false).await.unwrap();
    vehicle.wait_armed(true, Duration::from_secs(3)).await.unwrap();
    vehicle.takeoff(Some(8.0)).await.unwrap();
    vehicle
        .wait_until("8 m above home", Duration::from_secs(20), |t, _| {
            t.position.is_some_and(|p| p.relative_alt_m > 7.5)
        })
        .await
        .unwrap();
    vehicle.point_gimbal(-30.0, 0.0, false).await.unwrap();
    vehicle.capture(&camera).await.unwrap();
    let mut images = camera.image_count();
    tokio::time::timeout(Duration::from_secs(5), images.wait_for(|n| *n >= 1)).await.unwrap().unwrap();
    vehicle.land().await.unwrap();
    vehicle.wait_armed(false, Duration::from_secs(40)).await.unwrap();
    let t = vehicle.telemetry().snapshot();
    assert!(t.position.unwrap().relative_alt_m < 0.5, "{t:?}");
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_denied_arm_is_a_typed_error_naming_the_command() {
    let sim = SimVehicle::spawn(
        SimConfig {
            command_faults: twinspect_sim::config::CommandFaults {
                denied: vec![MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16],
                ..Default::default()
            },
            ..SimConfig::default()
        },
        None,
    )
    .await
    .unwrap();
    let vehicle = connect(&sim, VehicleConfig::default()).await;
    let err = vehicle.arm(false).await.unwrap_err().to_string();
    assert!(err.contains("DENIED") && err.contains("ARM_DISARM"), "{err}");
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn parameters_are_listed_and_set_with_each_firmwares_encoding() {
    for (flavour, name, value) in [(Flavour::Px4, "COM_DL_LOSS_T", 7), (Flavour::Ardupilot, "FENCE_ACTION", 2)] {
        let sim = SimVehicle::spawn(SimConfig { flavour, ..SimConfig::default() }, None).await.unwrap();
        let vehicle = connect(&sim, VehicleConfig::default()).await;
        let table = vehicle.params().await.unwrap();
        assert_eq!(table.params.len(), usize::from(table.count), "{flavour:?}");
        let before = vehicle.param(name).await.unwrap();
        assert!(matches!(before.value, ParamValue::Int(_)), "{flavour:?} {before:?}");
        let echo = vehicle.set_param(name, ParamValue::Int(value), before.param_type).await.unwrap();
        assert_eq!(echo.value, ParamValue::Int(value), "{flavour:?}");
        assert_eq!(vehicle.param(name).await.unwrap().value, ParamValue::Int(value));
        assert_ne!(before.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
        sim.shutdown().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_vehicle_clock_maps_boot_time_onto_ours_within_its_stated_uncertainty() {
    use twinspect::link::timesync::TimeSyncConfig;
    let sim = SimVehicle::spawn(SimConfig::default(), None).await.unwrap();
    let vehicle = connect(&sim, VehicleConfig::default()).await;
    let config = TimeSyncConfig { request_interval: Duration::from_millis(100), ..TimeSyncConfig::default() };
    let clock = vehicle.start_clock(config);
    let mut estimate = clock.estimate();
    tokio::time::timeout(Duration::from_secs(5), estimate.wait_for(|e| e.is_some_and(|e| e.samples >= 5)))
        .await
        .unwrap()
        .unwrap();
    let e = estimate.borrow().unwrap();
    assert!(e.uncertainty_ns < 5_000_000, "loopback round trips are well under 10 ms: {e:?}");
    // A fresh GLOBAL_POSITION_INT's boot time maps to about when it arrived.
    let mut rx = vehicle.link().subscribe();
    let (boot_ms, arrived) = loop {
        let r = rx.recv().await.unwrap();
        if let mavlink::dialects::ardupilotmega::MavMessage::GLOBAL_POSITION_INT(p) = r.message {
            break (p.time_boot_ms, r.at);
        }
    };
    let mapped = clock.vehicle_boot_ms_to_local(boot_ms).unwrap();
    let error_ms =
        if mapped > arrived { (mapped - arrived).as_secs_f64() } else { (arrived - mapped).as_secs_f64() } * 1e3;
    // Boot time has 1 ms resolution and the sample is stamped before it is sent.
    assert!(error_ms < 15.0, "mapped {error_ms:.2} ms from its arrival");
    // SYSTEM_TIME comes at 1 Hz and gives the vehicle's UTC.
    let mut utc_us = None;
    for _ in 0..30 {
        utc_us = clock.vehicle_boot_ms_to_utc_us(boot_ms);
        if utc_us.is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let now_us = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_micros() as u64;
    let utc_us = utc_us.expect("no SYSTEM_TIME within 3 s");
    assert!(now_us.abs_diff(utc_us) < 5_000_000, "the vehicle's UTC is the simulator's wall clock");
    sim.shutdown().await;
}
