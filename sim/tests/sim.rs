//! The simulator on the wire: a minimal ground station written in this
//! test with the `mavlink` crate talks to it over UDP loopback.

// A failed unwrap in a test is a failed assertion.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, deprecated)]

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, MavlinkVersion};
use tokio::net::UdpSocket;
use twinspect_sim::config::{Flavour, SimConfig};
use twinspect_sim::runner::SimVehicle;

const GCS: (u8, u8) = (255, 190);

struct Gcs {
    socket: UdpSocket,
    vehicle: SocketAddr,
    sequence: u8,
    buffer: Vec<u8>,
}

impl Gcs {
    async fn connect(vehicle: SocketAddr) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let mut gcs = Gcs { socket, vehicle, sequence: 0, buffer: vec![0; 65_536] };
        gcs.heartbeat().await;
        gcs
    }

    async fn send(&mut self, message: MavMessage) {
        let header = MavHeader { system_id: u32::from(GCS.0), component_id: GCS.1, sequence: self.sequence };
        self.sequence = self.sequence.wrapping_add(1);
        let mut frame = Vec::new();
        mavlink::write_versioned_msg(&mut frame, MavlinkVersion::V2, header, &message).unwrap();
        self.socket.send_to(&frame, self.vehicle).await.unwrap();
    }

    async fn heartbeat(&mut self) {
        self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
        .await;
    }

    /// The next message (any), or None after `timeout`.
    async fn recv(&mut self, timeout: Duration) -> Option<(MavHeader, MavMessage)> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            let n = tokio::time::timeout(left, self.socket.recv(&mut self.buffer)).await.ok()?.ok()?;
            let mut reader = mavlink::MavlinkReader::new(&self.buffer[..n]);
            if let Ok(m) = reader.read_any_message::<MavMessage>() {
                return Some(m);
            }
        }
    }

    /// Waits for a message matching `pick`, sending a heartbeat each second.
    async fn wait_for<T>(
        &mut self,
        timeout: Duration,
        mut pick: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> Option<T> {
        let deadline = Instant::now() + timeout;
        let mut next_heartbeat = Instant::now();
        while Instant::now() < deadline {
            if Instant::now() >= next_heartbeat {
                self.heartbeat().await;
                next_heartbeat = Instant::now() + Duration::from_millis(100);
            }
            if let Some((h, m)) = self.recv(Duration::from_millis(50)).await
                && let Some(t) = pick(&h, &m)
            {
                return Some(t);
            }
        }
        None
    }

    async fn command(&mut self, command: MavCmd, params: [f32; 7]) -> MavResult {
        self.command_to(1, command, params).await
    }

    async fn command_to(&mut self, component: u8, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: component,
            confirmation: 0,
        }))
        .await;
        self.wait_for(Duration::from_secs(3), |_, m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command && a.result != MavResult::MAV_RESULT_IN_PROGRESS => {
                Some(a.result)
            }
            _ => None,
        })
        .await
        .expect("no COMMAND_ACK")
    }

    /// Uploads `items`, answering each request; returns the ACK result and the request kinds seen.
    async fn upload(&mut self, items: &[MISSION_ITEM_INT_DATA]) -> (MavMissionResult, Vec<&'static str>) {
        self.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        }))
        .await;
        let mut kinds = Vec::new();
        loop {
            let next = self
                .wait_for(Duration::from_secs(3), |_, m| match m {
                    MavMessage::MISSION_REQUEST(r) => Some(Ok((r.seq, "MISSION_REQUEST"))),
                    MavMessage::MISSION_REQUEST_INT(r) => Some(Ok((r.seq, "MISSION_REQUEST_INT"))),
                    MavMessage::MISSION_ACK(a) => Some(Err(a.mavtype)),
                    _ => None,
                })
                .await
                .expect("upload stalled");
            match next {
                Ok((seq, kind)) => {
                    kinds.push(kind);
                    let mut item = items[usize::from(seq)].clone();
                    item.seq = seq;
                    self.send(MavMessage::MISSION_ITEM_INT(item)).await;
                }
                Err(result) => return (result, kinds),
            }
        }
    }
}

fn item(
    command: MavCmd,
    frame: MavFrame,
    params: [f32; 4],
    lat_e7: i32,
    lon_e7: i32,
    alt_m: f32,
) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        x: lat_e7,
        y: lon_e7,
        z: alt_m,
        seq: 0,
        command,
        target_system: 1,
        target_component: 1,
        frame,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}

/// Uploads `items`, arms, waits until MISSION_CURRENT reports the new total
/// (PX4 denies an earlier start) and starts the mission.
async fn upload_arm_and_start(gcs: &mut Gcs, items: &[MISSION_ITEM_INT_DATA]) {
    assert_eq!(gcs.upload(items).await.0, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let total = items.len() as u16;
    gcs.wait_for(Duration::from_secs(5), |_, m| {
        matches!(m, MavMessage::MISSION_CURRENT(c) if c.total == total).then_some(())
    })
    .await
    .expect("MISSION_CURRENT never reported the new total");
    assert_eq!(gcs.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]).await, MavResult::MAV_RESULT_ACCEPTED);
}

/// Takeoff to 10 m, a 20 m square with a shot at each corner, land at home.
fn square_mission(home: twinspect_sim::geo::Geodetic) -> Vec<MISSION_ITEM_INT_DATA> {
    let frame = twinspect_sim::geo::Enu::new(home);
    let at = |e: f64, n: f64| {
        let g = frame.to_geodetic(&nalgebra::Vector3::new(e, n, 0.0));
        ((g.lat_deg * 1e7).round() as i32, (g.lon_deg * 1e7).round() as i32)
    };
    let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let mis = MavFrame::MAV_FRAME_MISSION;
    let (hlat, hlon) = at(0.0, 0.0);
    let mut items = vec![item(MavCmd::MAV_CMD_NAV_TAKEOFF, rel, [0.0, 0.0, 0.0, f32::NAN], hlat, hlon, 10.0)];
    for (k, (e, n)) in [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)].iter().enumerate() {
        let (lat, lon) = at(*e, *n);
        items.push(item(MavCmd::MAV_CMD_NAV_WAYPOINT, rel, [0.0, 1.0, 0.0, (90.0 * k as f32) % 360.0], lat, lon, 10.0));
        items.push(item(MavCmd::MAV_CMD_IMAGE_START_CAPTURE, mis, [0.0, 0.0, 1.0, (k + 1) as f32], 0, 0, 0.0));
    }
    items.push(item(MavCmd::MAV_CMD_NAV_LAND, rel, [0.0, 0.0, 0.0, f32::NAN], hlat, hlon, 0.0));
    items
}

async fn start(config: SimConfig) -> (twinspect_sim::runner::SimHandle, Gcs) {
    let sim = SimVehicle::spawn(config, None).await.unwrap();
    let gcs = Gcs::connect(sim.local_addr).await;
    (sim, gcs)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_identifies_a_px4_quadrotor_idle_in_auto_loiter() {
    let (sim, mut gcs) = start(SimConfig::default()).await;
    let heartbeat = gcs
        .wait_for(Duration::from_secs(3), |h, m| match m {
            MavMessage::HEARTBEAT(hb) if h.component_id == 1 => Some(hb.clone()),
            _ => None,
        })
        .await
        .unwrap();
    assert_eq!(heartbeat.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(heartbeat.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(heartbeat.base_mode.bits(), 29);
    assert_eq!(heartbeat.custom_mode, 50_593_792);
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mission_is_uploaded_like_px4_flown_through_every_waypoint_and_landed() {
    let config = SimConfig { time_scale: 10.0, ..SimConfig::default() };
    let (sim, mut gcs) = start(config).await;
    let items = square_mission(sim.home);
    let (result, kinds) = gcs.upload(&items).await;
    assert_eq!(result, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(kinds[0], "MISSION_REQUEST", "PX4 asks for item 0 with the legacy request");
    assert!(kinds[1..].iter().all(|k| *k == "MISSION_REQUEST_INT"));

    // Right after the ACK PX4 has not taken the mission up yet.
    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let immediate = gcs.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]).await;
    assert_eq!(immediate, MavResult::MAV_RESULT_DENIED);
    let total = items.len() as u16;
    gcs.wait_for(Duration::from_secs(5), |_, m| {
        matches!(m, MavMessage::MISSION_CURRENT(c) if c.total == total).then_some(())
    })
    .await
    .expect("MISSION_CURRENT never reported the new total");
    assert_eq!(gcs.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]).await, MavResult::MAV_RESULT_ACCEPTED);

    let mut current = Vec::new();
    let mut reached = Vec::new();
    let mut captured = 0;
    let landed = gcs
        .wait_for(Duration::from_secs(60), |_, m| {
            match m {
                MavMessage::MISSION_CURRENT(c) if current.last() != Some(&c.seq) => current.push(c.seq),
                MavMessage::MISSION_ITEM_REACHED(r) => reached.push(r.seq),
                MavMessage::CAMERA_IMAGE_CAPTURED(_) => captured += 1,
                MavMessage::HEARTBEAT(h)
                    if h.mavtype == MavType::MAV_TYPE_QUADROTOR
                        && !h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
                        && reached.len() >= 6 =>
                {
                    return Some(());
                }
                _ => {}
            }
            None
        })
        .await;
    assert!(landed.is_some(), "did not land and disarm; current {current:?} reached {reached:?}");
    // Takeoff, four waypoints (reported as their camera items, as PX4 does), land.
    assert_eq!(reached, vec![0, 2, 4, 6, 8, 9]);
    assert!(current.windows(2).all(|w| w[0] < w[1]), "{current:?}");
    assert_eq!(captured, 4, "one CAMERA_IMAGE_CAPTURED per IMAGE_START_CAPTURE");
    let truth = *sim.truth.borrow();
    assert!(truth.landed && !truth.armed);
    assert!(truth.position_enu_m.xy().norm() < 1.5, "landed {:?} from home", truth.position_enu_m);
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn items_px4_rejects_are_refused_with_its_result_codes() {
    let (sim, mut gcs) = start(SimConfig::default()).await;
    let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let cases = [
        (
            item(MavCmd::MAV_CMD_NAV_LOITER_TURNS, rel, [1.0, 0.0, 5.0, 0.0], 473_977_420, 85_455_940, 10.0),
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
        ),
        (
            item(MavCmd::MAV_CMD_CONDITION_YAW, MavFrame::MAV_FRAME_MISSION, [90.0, 0.0, 0.0, 0.0], 0, 0, 0.0),
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
        ),
        (
            item(
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT,
                [0.0; 4],
                473_977_420,
                85_455_940,
                10.0,
            ),
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
        ),
    ];
    for (bad, expected) in cases {
        let (result, _) = gcs.upload(&[bad]).await;
        assert_eq!(result, expected);
    }
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn parameters_are_listed_set_and_echoed_with_px4_bytewise_integers() {
    let (sim, mut gcs) = start(SimConfig::default()).await;
    gcs.send(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 1 })).await;
    let mut seen = std::collections::BTreeMap::new();
    let mut count = 0;
    gcs.wait_for(Duration::from_secs(3), |_, m| {
        if let MavMessage::PARAM_VALUE(p) = m {
            count = p.param_count;
            seen.insert(p.param_index, p.clone());
        }
        (count > 0 && seen.len() == usize::from(count)).then_some(())
    })
    .await
    .expect("incomplete parameter list");
    let dll = seen.values().find(|p| p.param_id.to_str().unwrap().trim_end_matches('\0') == "COM_DL_LOSS_T").unwrap();
    assert_eq!(dll.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(dll.param_value.to_bits(), 10, "PX4 sends int32 bytewise");

    gcs.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 2.5,
        target_system: 1,
        target_component: 1,
        param_id: "NAV_ACC_RAD".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }))
    .await;
    let echoed = gcs
        .wait_for(Duration::from_secs(2), |_, m| match m {
            MavMessage::PARAM_VALUE(p) if p.param_id.to_str().unwrap().starts_with("NAV_ACC_RAD") => {
                Some(p.param_value)
            }
            _ => None,
        })
        .await;
    assert_eq!(echoed, Some(2.5));
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_flavour_reports_arducopter_and_accepts_condition_yaw() {
    let config = SimConfig { flavour: Flavour::Ardupilot, ..SimConfig::default() };
    let (sim, mut gcs) = start(config).await;
    let heartbeat = gcs
        .wait_for(Duration::from_secs(3), |h, m| match m {
            MavMessage::HEARTBEAT(hb) if h.component_id == 1 => Some(hb.clone()),
            _ => None,
        })
        .await
        .unwrap();
    assert_eq!(heartbeat.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    let home = item(MavCmd::MAV_CMD_NAV_WAYPOINT, MavFrame::MAV_FRAME_GLOBAL, [0.0; 4], 0, 0, 0.0);
    let yaw = item(MavCmd::MAV_CMD_CONDITION_YAW, MavFrame::MAV_FRAME_MISSION, [90.0, 0.0, 0.0, 0.0], 0, 0, 0.0);
    let (result, kinds) = gcs.upload(&[home, yaw]).await;
    assert_eq!(result, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert!(kinds.iter().all(|k| *k == "MISSION_REQUEST_INT"));
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arming_without_taking_off_disarms_after_ten_seconds() {
    let config = SimConfig { time_scale: 20.0, ..SimConfig::default() };
    let (sim, mut gcs) = start(config).await;
    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let auto = gcs
        .wait_for(Duration::from_secs(3), |_, m| match m {
            MavMessage::STATUSTEXT(t) if t.text.to_str().unwrap_or("").contains("auto disarm") => Some(()),
            _ => None,
        })
        .await;
    assert!(auto.is_some());
    assert!(!sim.truth.borrow().armed);
    sim.shutdown().await;
}

/// The real PX4 SITL recordings, beside the repository.
fn px4_recording(name: &str) -> (Vec<twinspect_sim::tlog::TlogRecord>, serde_json::Value) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/px4-sitl");
    let tlog = dir.join(format!("{name}.tlog"));
    let bytes = std::fs::read(&tlog).unwrap_or_else(|e| panic!("{} is needed for this test: {e}", tlog.display()));
    let facts: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("facts.json")).unwrap()).unwrap();
    (twinspect_sim::tlog::read_tlog(&bytes), facts[name].clone())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_recorded_px4_mission_flies_in_the_simulator_with_the_same_handshake_progress_and_rates() {
    let (records, facts) = px4_recording("companion-orbit-mission");
    // The items the companion uploaded, in order.
    let mut items: Vec<MISSION_ITEM_INT_DATA> = Vec::new();
    for r in &records {
        if let Some((h, MavMessage::MISSION_ITEM_INT(i))) = &r.message
            && h.component_id == 191
            && usize::from(i.seq) == items.len()
        {
            items.push(i.clone());
        }
    }
    assert_eq!(items.len(), facts["mission_upload"]["n_items"].as_u64().unwrap() as usize);
    // Telemetry rates of the real vehicle over the recording.
    let vehicle: Vec<_> = records.iter().filter(|r| r.system_id == 1 && r.component_id == 1).collect();
    let span_s = (vehicle.last().unwrap().time_utc_us - vehicle[0].time_utc_us) as f64 / 1e6;
    let core = [
        ("ATTITUDE", ATTITUDE_DATA_ID),
        ("ATTITUDE_QUATERNION", 31),
        ("GLOBAL_POSITION_INT", 33),
        ("LOCAL_POSITION_NED", 32),
        ("GPS_RAW_INT", 24),
        ("SYS_STATUS", 1),
        ("EXTENDED_SYS_STATE", 245),
        ("HEARTBEAT", 0),
        ("SYSTEM_TIME", 2),
    ];
    let recorded_hz = |id: u32| vehicle.iter().filter(|r| r.message_id == id).count() as f64 / span_s;

    let home = &facts["home"];
    let config = SimConfig {
        time_scale: 8.0,
        home: Some(twinspect_sim::geo::Geodetic {
            lat_deg: home["lat"].as_f64().unwrap(),
            lon_deg: home["lon"].as_f64().unwrap(),
            alt_amsl_m: home["alt_amsl"].as_f64().unwrap(),
        }),
        ..SimConfig::default()
    };
    let scale = config.time_scale;
    let (sim, mut gcs) = start(config).await;
    let (result, kinds) = gcs.upload(&items).await;
    assert_eq!(result, MavMissionResult::MAV_MISSION_ACCEPTED);
    let count = |k: &str| kinds.iter().filter(|x| **x == k).count() as u64;
    assert_eq!(count("MISSION_REQUEST"), facts["mission_upload"]["request_types"]["MISSION_REQUEST"].as_u64().unwrap());
    assert_eq!(
        count("MISSION_REQUEST_INT"),
        facts["mission_upload"]["request_types"]["MISSION_REQUEST_INT"].as_u64().unwrap()
    );

    // Rates on the ground, before arming, as the recording's README measured them.
    let mut counts = std::collections::HashMap::new();
    let window = Duration::from_secs(2);
    let started = Instant::now();
    while started.elapsed() < window {
        if let Some((h, m)) = gcs.recv(Duration::from_millis(20)).await
            && h.component_id == 1
        {
            *counts.entry(mavlink::Message::message_id(&m)).or_insert(0usize) += 1;
        }
    }
    let sim_s = started.elapsed().as_secs_f64() * scale;
    for (name, id) in core {
        let ours = *counts.get(&id).unwrap_or(&0) as f64 / sim_s;
        let theirs = recorded_hz(id);
        eprintln!("{name:<22} simulator {ours:6.1} Hz   PX4 {theirs:6.1} Hz");
        assert!(ours > 0.6 * theirs && ours < 1.6 * theirs, "{name}: simulator {ours:.1} Hz, PX4 {theirs:.1} Hz");
    }

    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(gcs.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]).await, MavResult::MAV_RESULT_ACCEPTED);
    let mut reached: Vec<(f64, u16)> = Vec::new();
    let mut current: Vec<u16> = Vec::new();
    let mut captured = 0;
    let begin = Instant::now();
    let done = gcs
        .wait_for(Duration::from_secs(60), |h, m| {
            match m {
                MavMessage::MISSION_ITEM_REACHED(r) if reached.last().map(|x| x.1) != Some(r.seq) => {
                    reached.push((begin.elapsed().as_secs_f64() * scale, r.seq))
                }
                MavMessage::MISSION_CURRENT(c) if current.last() != Some(&c.seq) => current.push(c.seq),
                MavMessage::CAMERA_IMAGE_CAPTURED(_) => captured += 1,
                MavMessage::HEARTBEAT(hb)
                    if h.component_id == 1
                        && !hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
                        && !reached.is_empty() =>
                {
                    return Some(());
                }
                _ => {}
            }
            None
        })
        .await;
    assert!(done.is_some(), "never landed: reached {reached:?}");
    let recorded_reached: Vec<u16> =
        facts["flight"]["items_reached"].as_array().unwrap().iter().map(|p| p[1].as_u64().unwrap() as u16).collect();
    let recorded_current: Vec<u16> =
        facts["flight"]["mission_current"].as_array().unwrap().iter().map(|p| p[1].as_u64().unwrap() as u16).collect();
    assert_eq!(reached.iter().map(|r| r.1).collect::<Vec<_>>(), recorded_reached);
    assert_eq!(current, recorded_current);
    assert_eq!(captured, facts["flight"]["camera_msgs"]["CAMERA_IMAGE_CAPTURED"].as_u64().unwrap());
    // Mission timing within 40 % of the real flight, first to last item.
    let real = facts["flight"]["items_reached"].as_array().unwrap();
    let real_span = real.last().unwrap()[0].as_f64().unwrap() - real[0][0].as_f64().unwrap();
    let ours = reached.last().unwrap().0 - reached[0].0;
    eprintln!("first to last item reached: simulator {ours:.1} s, PX4 {real_span:.1} s");
    assert!((ours / real_span - 1.0).abs() < 0.4, "simulator {ours:.1} s, PX4 {real_span:.1} s");
    sim.shutdown().await;
}

const ATTITUDE_DATA_ID: u32 = 30;

async fn set_param(gcs: &mut Gcs, name: &str, wire: f32, kind: MavParamType) {
    gcs.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: wire,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: kind,
    }))
    .await;
    gcs.wait_for(Duration::from_secs(2), |_, m| {
        matches!(m, MavMessage::PARAM_VALUE(p) if p.param_id.to_str().unwrap().starts_with(name)).then_some(())
    })
    .await
    .expect("no PARAM_VALUE echo");
}

async fn take_off(gcs: &mut Gcs, home_alt_amsl_m: f64, climb_m: f32) {
    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let alt = home_alt_amsl_m as f32 + climb_m;
    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, alt]).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
}

fn px4_sub_mode(h: &HEARTBEAT_DATA) -> u32 {
    h.custom_mode >> 24
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_critical_battery_sends_the_vehicle_home_when_px4_is_told_to() {
    let mut config = SimConfig { time_scale: 10.0, ..SimConfig::default() };
    config.battery.initial_fraction = 0.075;
    let (sim, mut gcs) = start(config).await;
    set_param(&mut gcs, "COM_LOW_BAT_ACT", f32::from_bits(3), MavParamType::MAV_PARAM_TYPE_INT32).await;
    take_off(&mut gcs, sim.home.alt_amsl_m, 5.0).await;
    let rtl = gcs
        .wait_for(Duration::from_secs(10), |h, m| match m {
            MavMessage::HEARTBEAT(hb) if h.component_id == 1 && px4_sub_mode(hb) == 5 => Some(()),
            _ => None,
        })
        .await;
    assert!(rtl.is_some(), "no AUTO.RTL after the battery went critical");
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn losing_the_ground_heartbeat_triggers_the_data_link_loss_action() {
    let config = SimConfig { time_scale: 10.0, ..SimConfig::default() };
    let (sim, mut gcs) = start(config).await;
    set_param(&mut gcs, "NAV_DLL_ACT", f32::from_bits(2), MavParamType::MAV_PARAM_TYPE_INT32).await;
    take_off(&mut gcs, sim.home.alt_amsl_m, 5.0).await;
    // Stop heartbeating: listen only, for longer than COM_DL_LOSS_T (10 s simulated).
    let deadline = Instant::now() + Duration::from_secs(4);
    let mut rtl = false;
    while Instant::now() < deadline && !rtl {
        if let Some((h, MavMessage::HEARTBEAT(hb))) = gcs.recv(Duration::from_millis(100)).await {
            rtl = h.component_id == 1 && px4_sub_mode(&hb) == 5;
        }
    }
    assert!(rtl, "no AUTO.RTL after the data link was lost");
    sim.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn captures_render_the_scene_from_the_true_pose_and_record_it_in_truth_json() {
    let scene = twinspect_sim::world::Scene::builtin("tower", twinspect_sim::world::Variant::Reference).unwrap();
    let scene = std::sync::Arc::new(scene);
    let images = tempfile::tempdir().unwrap();
    let mut config = SimConfig { time_scale: 8.0, ..SimConfig::default() };
    config.camera.image_dir = Some(images.path().to_path_buf());
    let sim = SimVehicle::spawn(config, Some(scene.clone())).await.unwrap();
    let mut gcs = Gcs::connect(sim.local_addr).await;
    // Home is 15 m south of the tower; shoot it from the south, east and north.
    let frame = twinspect_sim::geo::Enu::new(sim.home);
    let at = |e: f64, n: f64| {
        let g = frame.to_geodetic(&nalgebra::Vector3::new(e, n, 0.0));
        ((g.lat_deg * 1e7).round() as i32, (g.lon_deg * 1e7).round() as i32)
    };
    let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let mis = MavFrame::MAV_FRAME_MISSION;
    let (hlat, hlon) = at(0.0, 0.0);
    let mut items = vec![item(MavCmd::MAV_CMD_NAV_TAKEOFF, rel, [0.0, 0.0, 0.0, f32::NAN], hlat, hlon, 5.0)];
    for (e, n, yaw) in [(0.0, 7.0, 0.0), (8.0, 15.0, 270.0), (0.0, 23.0, 180.0)] {
        let (lat, lon) = at(e, n);
        items.push(item(MavCmd::MAV_CMD_NAV_WAYPOINT, rel, [0.0, 0.5, 0.0, yaw], lat, lon, 5.0));
        items.push(item(MavCmd::MAV_CMD_IMAGE_START_CAPTURE, mis, [0.0, 0.0, 1.0, 0.0], 0, 0, 0.0));
    }
    items.push(item(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, mis, [0.0; 4], 0, 0, 0.0));
    upload_arm_and_start(&mut gcs, &items).await;
    let mut captured = Vec::new();
    gcs.wait_for(Duration::from_secs(40), |_, m| {
        if let MavMessage::CAMERA_IMAGE_CAPTURED(c) = m {
            captured.push(c.clone());
        }
        (captured.len() == 3).then_some(())
    })
    .await
    .expect("three captures");
    sim.shutdown().await;

    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(images.path().join("truth.json")).unwrap()).unwrap();
    let frames = truth["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    let origin = scene.origin();
    assert!((truth["origin"]["lat_deg"].as_f64().unwrap() - origin.lat_deg).abs() < 1e-12);
    for (c, f) in captured.iter().zip(frames) {
        assert_eq!(c.capture_result, MavBool::MAV_BOOL_TRUE);
        let path = c.file_url.to_str().unwrap().trim_end_matches('\0').trim_start_matches("file://").to_string();
        let image = image::open(&path).unwrap().to_rgb8();
        assert_eq!(image.dimensions(), (640, 480));
        assert_eq!(f["image_index"].as_i64().unwrap(), i64::from(c.image_index));
        // The optical axis passes through the tower's vertical axis (the
        // lattice is open, so a ray may slip between members).
        let v = |k: &str| {
            nalgebra::Vector3::new(f[k][0].as_f64().unwrap(), f[k][1].as_f64().unwrap(), f[k][2].as_f64().unwrap())
        };
        let centre = v("position_enu_m");
        let forward = v("forward_enu");
        let along = -centre.xy().dot(&forward.xy()) / forward.xy().norm_squared();
        let miss_m = (centre.xy() + forward.xy() * along).norm();
        assert!(miss_m < 0.5, "frame {} axis passes {miss_m:.2} m from the tower axis", c.image_index);
        // And the scene's own ray cast along a ray aimed at a leg hits a part.
        let leg = scene
            .raycast(&nalgebra::Point3::from(centre), &(nalgebra::Vector3::new(0.0, 0.0, 1.0) - centre).normalize());
        assert!(leg.is_some());
        // Right, down, forward are orthonormal and right-handed.
        assert!((v("right_enu").cross(&v("down_enu")) - v("forward_enu")).norm() < 1e-9);
        // The camera is about 5 m up, near the planned waypoint.
        assert!((centre.z - 5.0).abs() < 0.6, "{centre:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_camera_only_node_follows_another_autopilot_and_renders_on_its_mission_shots() {
    let scene = std::sync::Arc::new(
        twinspect_sim::world::Scene::builtin("tower", twinspect_sim::world::Variant::Reference).unwrap(),
    );
    // The "other autopilot": the simulator with its own camera off.
    let config = SimConfig { time_scale: 1.0, camera_enabled: false, home: None, ..SimConfig::default() };
    let sim = SimVehicle::spawn(config, Some(scene.clone())).await.unwrap();
    let images = tempfile::tempdir().unwrap();
    let mut camera_config = SimConfig { link: format!("udpout:{}", sim.local_addr), ..SimConfig::default() };
    camera_config.camera.image_dir = Some(images.path().to_path_buf());
    let camera = twinspect_sim::camera_only::spawn(camera_config, scene.clone()).await.unwrap();
    let mut gcs = Gcs::connect(sim.local_addr).await;
    let frame = twinspect_sim::geo::Enu::new(sim.home);
    let at = |e: f64, n: f64| {
        let g = frame.to_geodetic(&nalgebra::Vector3::new(e, n, 0.0));
        ((g.lat_deg * 1e7).round() as i32, (g.lon_deg * 1e7).round() as i32)
    };
    let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let (hlat, hlon) = at(0.0, 0.0);
    let (wlat, wlon) = at(0.0, 6.0);
    let items = vec![
        item(MavCmd::MAV_CMD_NAV_TAKEOFF, rel, [0.0, 0.0, 0.0, f32::NAN], hlat, hlon, 4.0),
        item(MavCmd::MAV_CMD_NAV_WAYPOINT, rel, [0.0, 0.5, 0.0, 0.0], wlat, wlon, 4.0),
        item(MavCmd::MAV_CMD_IMAGE_START_CAPTURE, MavFrame::MAV_FRAME_MISSION, [0.0, 0.0, 1.0, 1.0], 0, 0, 0.0),
        item(MavCmd::MAV_CMD_NAV_LAND, rel, [0.0, 0.0, 0.0, f32::NAN], wlat, wlon, 0.0),
    ];
    upload_arm_and_start(&mut gcs, &items).await;
    let captured = gcs
        .wait_for(Duration::from_secs(30), |h, m| match m {
            MavMessage::CAMERA_IMAGE_CAPTURED(c) if h.component_id == 100 => Some(c.clone()),
            _ => None,
        })
        .await
        .expect("the external camera's capture was not forwarded to the ground");
    assert_eq!(captured.capture_result, MavBool::MAV_BOOL_TRUE);
    camera.shutdown().await;
    let truth = *sim.truth.borrow();
    sim.shutdown().await;
    let frames: serde_json::Value =
        serde_json::from_slice(&std::fs::read(images.path().join("truth.json")).unwrap()).unwrap();
    let f = &frames["frames"][0];
    let centre = nalgebra::Vector3::new(
        f["position_enu_m"][0].as_f64().unwrap(),
        f["position_enu_m"][1].as_f64().unwrap(),
        f["position_enu_m"][2].as_f64().unwrap(),
    );
    // The waypoint is 9 m south of the tower (home is 15 m south), 4 m up.
    assert!((centre - nalgebra::Vector3::new(0.0, -9.0, 4.0)).norm() < 0.7, "camera at {centre:?}");
    let forward = &f["forward_enu"];
    assert!(forward[1].as_f64().unwrap() > 0.99, "looking north at the tower: {forward}");
    let _ = truth;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_first_waypoint_beyond_mis_dist_1wp_is_warned_about_as_px4_does() {
    let (sim, mut gcs) = start(SimConfig::default()).await;
    set_param(&mut gcs, "MIS_DIST_1WP", 50.0, MavParamType::MAV_PARAM_TYPE_REAL32).await;
    let frame = twinspect_sim::geo::Enu::new(sim.home);
    let far = frame.to_geodetic(&nalgebra::Vector3::new(0.0, 120.0, 0.0));
    let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let home_e7 = ((sim.home.lat_deg * 1e7).round() as i32, (sim.home.lon_deg * 1e7).round() as i32);
    let items = [
        item(MavCmd::MAV_CMD_NAV_TAKEOFF, rel, [0.0, 0.0, 0.0, f32::NAN], home_e7.0, home_e7.1, 10.0),
        item(
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            rel,
            [0.0; 4],
            (far.lat_deg * 1e7).round() as i32,
            (far.lon_deg * 1e7).round() as i32,
            10.0,
        ),
    ];
    assert_eq!(gcs.upload(&items).await.0, MavMissionResult::MAV_MISSION_ACCEPTED);
    let warned = gcs
        .wait_for(Duration::from_secs(2), |_, m| match m {
            MavMessage::STATUSTEXT(t) if t.text.to_str().unwrap_or("").contains("First waypoint too far") => Some(()),
            _ => None,
        })
        .await;
    assert!(warned.is_some());
    sim.shutdown().await;
}
