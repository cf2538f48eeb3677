//! The live link against the simulated vehicle over UDP loopback: autopilot
//! discovery, statistics, liveness through a blackout, corrupted bytes,
//! and MAVLink 2 signing between two of our own links.

use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage};
use twinspect::link::heartbeat::Identity;
use twinspect::link::modes::Firmware;
use twinspect::link::signing::{SigningKey, SigningPolicy};
use twinspect::link::transport::Address;
use twinspect::link::{Link, LinkConfig};
use twinspect_sim::config::{Flavour, SimConfig};
use twinspect_sim::faults::LinkFaults;
use twinspect_sim::runner::{SimHandle, SimVehicle};

async fn sim(config: SimConfig) -> SimHandle {
    SimVehicle::spawn(config, None).await.unwrap()
}

fn to_sim(sim: &SimHandle) -> Address {
    Address::UdpOut(sim.local_addr)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_link_finds_the_simulated_px4_and_counts_what_crosses_it() {
    let sim = sim(SimConfig::default()).await;
    let link = Link::connect(LinkConfig::new(to_sim(&sim), Identity::ground_station())).await.unwrap();
    let autopilot = link.wait_for_autopilot(Duration::from_secs(5)).await.unwrap();
    assert_eq!(autopilot.autopilot.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(autopilot.autopilot.firmware, Firmware::Px4);
    assert_eq!(autopilot.autopilot.component.system_id, 1);
    assert!(autopilot.alive);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let stats = link.stats();
    assert!(stats.messages_in > 20, "{stats:?}");
    assert!(stats.bytes_in > stats.messages_in * 10, "{stats:?}");
    // At least our first heartbeats went out.
    assert!(stats.messages_out >= 1, "{stats:?}");
    assert_eq!(stats.crc_failures, 0);
    assert_eq!(stats.sequence_gaps, 0, "a clean loopback loses nothing: {stats:?}");
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_link_identifies_an_ardupilot_copter() {
    let sim = sim(SimConfig { flavour: Flavour::Ardupilot, ..SimConfig::default() }).await;
    let link = Link::connect(LinkConfig::new(to_sim(&sim), Identity::companion(1))).await.unwrap();
    let autopilot = link.wait_for_autopilot(Duration::from_secs(5)).await.unwrap();
    assert_eq!(autopilot.autopilot.firmware, Firmware::ArduPilot);
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ten_second_blackout_is_detected_and_recovered() {
    // Simulated time runs 4× faster, so the 10 s blackout takes 2.5 s and
    // the 3 s liveness timeout is scaled the same way.
    let time_scale = 4.0;
    let blackout = LinkFaults { blackouts_s: vec![[3.0, 13.0]], ..LinkFaults::default() };
    let sim =
        sim(SimConfig { time_scale, faults_out: blackout.clone(), faults_in: blackout, ..SimConfig::default() }).await;
    let mut config = LinkConfig::new(to_sim(&sim), Identity::ground_station());
    config.liveness_timeout = Duration::from_secs_f64(3.0 / time_scale);
    let link = Link::connect(config).await.unwrap();
    link.wait_for_autopilot(Duration::from_secs(5)).await.unwrap();
    let mut state = link.state();
    let lost = tokio::time::timeout(Duration::from_secs(5), state.wait_for(|s| s.autopilot.is_some_and(|a| !a.alive)))
        .await
        .is_ok_and(|r| r.is_ok());
    assert!(lost, "the blackout was not noticed");
    let back = tokio::time::timeout(Duration::from_secs(6), state.wait_for(|s| s.recoveries >= 1))
        .await
        .is_ok_and(|r| r.is_ok());
    assert!(back, "the link did not recover after the blackout");
    assert!(link.state().borrow().autopilot.is_some_and(|a| a.alive));
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupted_and_lost_datagrams_are_counted_and_never_crash_the_reader() {
    let faults = LinkFaults { corrupt: 0.3, loss: 0.1, duplicate: 0.05, ..LinkFaults::default() };
    let sim = sim(SimConfig { faults_out: faults, ..SimConfig::default() }).await;
    let link = Link::connect(LinkConfig::new(to_sim(&sim), Identity::ground_station())).await.unwrap();
    link.wait_for_autopilot(Duration::from_secs(5)).await.unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let stats = link.stats();
    assert!(stats.messages_in > 50, "{stats:?}");
    assert!(stats.crc_failures + stats.skipped_bytes > 0, "corruption went unnoticed: {stats:?}");
    assert!(stats.sequence_gaps > 0, "loss went unnoticed: {stats:?}");
    let loss = stats.loss_fraction();
    assert!((0.03..0.5).contains(&loss), "estimated loss {loss} for 10 % loss and 30 % corruption");
    sim.shutdown().await;
}

fn signing(passphrase: &str, require_signed: bool) -> Option<SigningPolicy> {
    Some(SigningPolicy { key: SigningKey::from_passphrase(passphrase), link_id: 1, require_signed })
}

/// A vehicle-side link on udpin and a ground link on udpout to it.
async fn pair(vehicle_signing: Option<SigningPolicy>, ground_signing: Option<SigningPolicy>) -> (Link, Link) {
    let mut vehicle_config = LinkConfig::new("udpin:127.0.0.1:0".parse().unwrap(), Identity::companion(1));
    vehicle_config.signing = vehicle_signing;
    let vehicle = Link::connect(vehicle_config).await.unwrap();
    let mut ground_config = LinkConfig::new(Address::UdpOut(vehicle.local_addr().unwrap()), Identity::ground_station());
    ground_config.signing = ground_signing;
    let ground = Link::connect(ground_config).await.unwrap();
    (vehicle, ground)
}

async fn heartbeats_heard(link: &Link, within: Duration) -> usize {
    let mut rx = link.subscribe();
    let mut n = 0;
    let _ = tokio::time::timeout(within, async {
        while let Ok(r) = rx.recv().await {
            if matches!(r.message, MavMessage::HEARTBEAT(_)) {
                n += 1;
            }
        }
    })
    .await;
    n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signed_frames_with_the_shared_key_are_accepted() {
    let (vehicle, _ground) = pair(signing("crew", true), signing("crew", true)).await;
    assert!(heartbeats_heard(&vehicle, Duration::from_millis(2500)).await >= 2);
    assert_eq!(vehicle.stats().signature_rejections, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unsigned_frames_are_rejected_when_signing_is_required() {
    let (vehicle, _ground) = pair(signing("crew", true), None).await;
    assert_eq!(heartbeats_heard(&vehicle, Duration::from_millis(2500)).await, 0);
    assert!(vehicle.stats().signature_rejections >= 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_signed_with_another_key_are_rejected() {
    let (vehicle, _ground) = pair(signing("crew", false), signing("intruder", false)).await;
    assert_eq!(heartbeats_heard(&vehicle, Duration::from_millis(2500)).await, 0);
    assert!(vehicle.stats().signature_rejections >= 2);
}

/// Frames of the messages the agent turns into state, each mutated at one
/// random byte, then random bytes: nothing on the way from bytes to
/// telemetry and liveness may panic.
#[test]
fn seeded_corrupt_frames_never_panic_the_path_from_bytes_to_vehicle_state() {
    use mavlink::dialects::ardupilotmega::{
        ATTITUDE_QUATERNION_DATA, GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, HEARTBEAT_DATA, MISSION_CURRENT_DATA,
        STATUSTEXT_DATA, SYS_STATUS_DATA,
    };
    use twinspect::link::frame::{Decoded, FrameDecoder};
    use twinspect::link::heartbeat::{HeartbeatConfig, HeartbeatMonitor};
    use twinspect::vehicle::telemetry::TelemetryState;

    let messages = [
        MavMessage::HEARTBEAT(HEARTBEAT_DATA { autopilot: MavAutopilot::MAV_AUTOPILOT_PX4, ..Default::default() }),
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA::default()),
        MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA { q1: 1.0, ..Default::default() }),
        MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA::default()),
        MavMessage::SYS_STATUS(SYS_STATUS_DATA::default()),
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA::default()),
        MavMessage::STATUSTEXT(STATUSTEXT_DATA::default()),
    ];
    let mut state = 0x2545_F491_4F6C_DD1D_u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut decoder = FrameDecoder::new();
    let mut telemetry = TelemetryState::default();
    let mut monitor = HeartbeatMonitor::new(HeartbeatConfig::default());
    let start = std::time::Instant::now();
    let mut decoded = 0;
    for round in 0..20_000u64 {
        let message = &messages[(next() % messages.len() as u64) as usize];
        let mut bytes = Vec::new();
        let header = mavlink::MavHeader { system_id: 1, component_id: 1, sequence: round as u8 };
        mavlink::write_versioned_msg(&mut bytes, mavlink::MavlinkVersion::V2, header, message).unwrap();
        let at = (next() % bytes.len() as u64) as usize;
        bytes[at] = next() as u8;
        if round % 5 == 0 {
            bytes.extend((0..next() % 64).map(|_| next() as u8));
        }
        let now = start + Duration::from_millis(round);
        for frame in decoder.push_stream(&bytes) {
            if let Decoded::Message { message, system_id, component_id, .. } = frame {
                decoded += 1;
                telemetry.apply(&message);
                monitor.on_message(twinspect::link::Component::new(system_id, component_id), &message, now);
            }
        }
        monitor.on_tick(now);
    }
    // Mutations that hit a byte outside the CRC span (or rewrite it to
    // itself) leave frames valid, so some decode.
    assert!(decoded > 0);
    assert!(decoder.errors().crc_failures > 1000, "{:?}", decoder.errors());
}

/// A PX4-like heartbeat frame from system 1, component 1.
fn autopilot_heartbeat(sequence: u8) -> Vec<u8> {
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavModeFlag, MavState, MavType};
    let message = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    let mut bytes = Vec::new();
    let header = mavlink::MavHeader { system_id: 1, component_id: 1, sequence };
    mavlink::write_versioned_msg(&mut bytes, mavlink::MavlinkVersion::V2, header, &message).unwrap();
    bytes
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_tcp_connection_is_reopened_and_the_autopilot_found_again() {
    use tokio::io::AsyncWriteExt;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    // The "autopilot": serves one connection for a while, drops it, then serves the next.
    let server = tokio::spawn(async move {
        for round in 0..2u8 {
            let (mut stream, _) = listener.accept().await.unwrap();
            for i in 0..15u8 {
                if stream.write_all(&autopilot_heartbeat(round * 100 + i)).await.is_err() {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            drop(stream);
        }
    });
    let mut config = LinkConfig::new(format!("tcpout:127.0.0.1:{port}").parse().unwrap(), Identity::ground_station());
    config.reconnect_min = Duration::from_millis(50);
    let link = Link::connect(config).await.unwrap();
    link.wait_for_autopilot(Duration::from_secs(3)).await.unwrap();
    // The drop and the reconnection can both happen between two looks at
    // the state, so watch the counter instead.
    let mut waited_ms = 0;
    while link.stats().reconnects == 0 && waited_ms < 5000 {
        tokio::time::sleep(Duration::from_millis(20)).await;
        waited_ms += 20;
    }
    assert!(link.stats().reconnects >= 1, "the connection was not reopened: {:?}", link.stats());
    let before = link.stats().messages_in;
    tokio::time::sleep(Duration::from_millis(600)).await;
    let stats = link.stats();
    assert!(stats.messages_in > before, "no traffic after reconnecting: {stats:?}");
    assert!(link.state().borrow().connected);
    server.await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connecting_to_a_tcp_server_that_is_not_listening_fails_naming_the_address() {
    // Reserve a port and free it: nothing listens there.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let address: twinspect::link::Address = format!("tcpout:127.0.0.1:{port}").parse().unwrap();
    let err = Link::connect(LinkConfig::new(address, Identity::ground_station())).await.err().unwrap().to_string();
    assert!(err.contains(&port.to_string()), "the first connect fails naming the address: {err}");
}
