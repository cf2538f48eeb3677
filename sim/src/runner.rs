//! The simulator's event loop: owns the UDP socket, injects the configured
//! faults on whole datagrams, parses and encodes MAVLink frames with the
//! `mavlink` crate, steps the [`Vehicle`], runs the camera component, and
//! records everything to a `.tlog` when asked.
//!
//! One task ticks the vehicle every 2 ms of wall time (at any time scale)
//! and is the only owner of the vehicle state; the receive task and the
//! rendering threads talk to it through channels, so nothing is shared
//! under a lock.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, MavlinkVersion, MessageData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};

use crate::camera::{self, Intrinsics, SceneView, TruthFile, TruthFrame};
use crate::clock::SimClock;
use crate::config::SimConfig;
use crate::faults::FaultInjector;
use crate::geo::{Enu, Geodetic};
use crate::tlog::TlogWriter;
use crate::vehicle::{AUTOPILOT_COMPONENT, CAMERA_COMPONENT, Outgoing, Truth, Vehicle, default_home};

/// Why the simulator could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The link string is not `udpin:HOST:PORT` or `udpout:HOST:PORT`.
    #[error("link `{0}`: expected udpin:HOST:PORT or udpout:HOST:PORT")]
    BadLink(String),
    /// A socket or file operation failed.
    #[error("{what}")]
    Io {
        /// What was being done.
        what: String,
        /// Why it failed.
        #[source]
        source: std::io::Error,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> SimError {
    let what = what.into();
    move |source| SimError::Io { what, source }
}

/// A running simulator.
pub struct SimHandle {
    /// Where the vehicle's socket is bound.
    pub local_addr: SocketAddr,
    /// Where images and `truth.json` are written.
    pub image_dir: PathBuf,
    /// Home, geodetic.
    pub home: Geodetic,
    /// The true state, updated every tick.
    pub truth: watch::Receiver<Truth>,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
    _temporary: Option<tempfile_dir::TempDir>,
}

impl SimHandle {
    /// Stops the simulator and waits for it to flush its recording.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
    }
}

/// A minimal owned temporary directory (removed on drop), so the simulator
/// does not pull a crate in for one folder.
mod tempfile_dir {
    use std::path::{Path, PathBuf};

    #[derive(Debug)]
    pub struct TempDir(PathBuf);

    impl TempDir {
        pub fn new(prefix: &str) -> std::io::Result<Self> {
            let base = std::env::temp_dir();
            for attempt in 0..1000u32 {
                let path = base.join(format!("{prefix}-{}-{attempt}", std::process::id()));
                match std::fs::create_dir(&path) {
                    Ok(()) => return Ok(TempDir(path)),
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                    Err(e) => return Err(e),
                }
            }
            Err(std::io::Error::other("no free temporary directory name"))
        }

        pub fn path(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

enum Peer {
    /// udpin: answer whoever spoke last.
    Learned(Option<SocketAddr>),
    /// udpout: always this address.
    Fixed(SocketAddr),
}

/// The simulator.
pub struct SimVehicle;

impl SimVehicle {
    /// Starts a simulator; `scene` is what its camera sees.
    pub async fn spawn(config: SimConfig, scene: Option<Arc<dyn SceneView>>) -> Result<SimHandle, SimError> {
        let (kind, address) = config.link.split_once(':').ok_or_else(|| SimError::BadLink(config.link.clone()))?;
        let address: SocketAddr = address.parse().map_err(|_| SimError::BadLink(config.link.clone()))?;
        let (socket, peer) = match kind {
            "udpin" => (UdpSocket::bind(address).await.map_err(io(format!("binding {address}")))?, Peer::Learned(None)),
            "udpout" => {
                let local: SocketAddr = if address.ip().is_loopback() { "127.0.0.1:0" } else { "0.0.0.0:0" }
                    .parse()
                    .map_err(|_| SimError::BadLink(config.link.clone()))?;
                (UdpSocket::bind(local).await.map_err(io(format!("binding {local}")))?, Peer::Fixed(address))
            }
            _ => return Err(SimError::BadLink(config.link.clone())),
        };
        let local_addr = socket.local_addr().map_err(io("reading the bound address"))?;
        let socket = Arc::new(socket);

        let (temporary, image_dir) = match &config.camera.image_dir {
            Some(dir) => {
                std::fs::create_dir_all(dir).map_err(io(format!("creating {}", dir.display())))?;
                (None, dir.clone())
            }
            None => {
                let t = tempfile_dir::TempDir::new("twinspect-sim-images").map_err(io("creating an image folder"))?;
                let p = t.path().to_path_buf();
                (Some(t), p)
            }
        };
        let home = match (config.home, &scene) {
            (Some(h), _) => h,
            (None, Some(s)) => {
                // By default start 15 m south of the scene origin, clear of the structure.
                let origin = Enu::new(s.origin());
                origin.to_geodetic(&nalgebra::Vector3::new(0.0, -15.0, 0.0))
            }
            (None, None) => default_home(&config),
        };
        let clock = SimClock::start(config.time_scale);
        let mut vehicle = Vehicle::new(config.clone(), home);
        vehicle.set_utc_at_boot_us(clock.utc_us_at(0.0));
        let (truth_tx, truth_rx) = watch::channel(vehicle.truth());
        let (stop_tx, stop_rx) = watch::channel(false);
        let tlog = match &config.tlog {
            Some(path) => Some(TlogWriter::create(path).map_err(io(format!("creating {}", path.display())))?),
            None => None,
        };

        let (inbound_tx, inbound_rx) = mpsc::channel::<(SocketAddr, Vec<u8>)>(4096);
        let receiver = tokio::spawn(receive(socket.clone(), inbound_tx, config.clone(), clock));
        let looper = EventLoop {
            vehicle,
            socket,
            peer,
            clock,
            faults_out: FaultInjector::new(config.faults_out.clone(), config.seed.wrapping_mul(31).wrapping_add(7)),
            sequence: [0; 256],
            tlog,
            camera: CameraState::new(&config, scene, image_dir.clone(), home),
            truth_tx,
            system_id: config.system_id,
        };
        let task = tokio::spawn(async move {
            looper.run(inbound_rx, stop_rx).await;
            receiver.abort();
        });
        tracing::info!(%local_addr, "simulated vehicle up");
        Ok(SimHandle { local_addr, image_dir, home, truth: truth_rx, stop: stop_tx, task, _temporary: temporary })
    }
}

/// Receives datagrams, applies the inbound faults and hands them on.
async fn receive(socket: Arc<UdpSocket>, tx: mpsc::Sender<(SocketAddr, Vec<u8>)>, config: SimConfig, clock: SimClock) {
    let mut faults = FaultInjector::new(config.faults_in.clone(), config.seed.wrapping_mul(17).wrapping_add(3));
    let mut buffer = vec![0u8; 65_536];
    loop {
        let Ok((n, from)) = socket.recv_from(&mut buffer).await else {
            return;
        };
        for delivery in faults.apply(clock.now_s(), buffer[..n].to_vec()) {
            let tx = tx.clone();
            if delivery.delay_s <= 0.0 {
                if tx.try_send((from, delivery.bytes)).is_err() {
                    tracing::warn!("inbound queue full: datagram dropped");
                }
            } else {
                let wait = clock.real_duration(delivery.delay_s);
                tokio::spawn(async move {
                    tokio::time::sleep(wait).await;
                    let _ = tx.try_send((from, delivery.bytes));
                });
            }
        }
    }
}

/// Longest physics step, simulated seconds.
const SUB_STEP_S: f64 = 0.005;

/// The camera component's state.
struct CameraState {
    config: crate::config::CameraConfig,
    intrinsics: Intrinsics,
    scene: Option<Arc<dyn SceneView>>,
    scene_frame: Enu,
    vehicle_frame: Enu,
    image_dir: PathBuf,
    format: String,
    next_index: i32,
    pending: Vec<(f64, Option<u32>)>,
    captured: Vec<CAMERA_IMAGE_CAPTURED_DATA>,
    truth: TruthFile,
    rng: ChaCha8Rng,
    done_tx: mpsc::UnboundedSender<(CAMERA_IMAGE_CAPTURED_DATA, Option<TruthFrame>)>,
    done_rx: mpsc::UnboundedReceiver<(CAMERA_IMAGE_CAPTURED_DATA, Option<TruthFrame>)>,
    in_flight: usize,
}

impl CameraState {
    fn new(config: &SimConfig, scene: Option<Arc<dyn SceneView>>, image_dir: PathBuf, home: Geodetic) -> Self {
        let origin = scene.as_ref().map(|s| s.origin()).unwrap_or(home);
        let (done_tx, done_rx) = mpsc::unbounded_channel();
        CameraState {
            intrinsics: camera::intrinsics_of(&config.camera),
            config: config.camera.clone(),
            scene,
            scene_frame: Enu::new(origin),
            vehicle_frame: Enu::new(home),
            image_dir,
            format: if config.camera.format == "png" { "png".to_string() } else { "jpg".to_string() },
            next_index: 0,
            pending: Vec::new(),
            captured: Vec::new(),
            truth: TruthFile { origin, frames: Vec::new() },
            rng: ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(100)),
            done_tx,
            done_rx,
            in_flight: 0,
        }
    }

    fn information(&self, time_boot_ms: u32) -> CAMERA_INFORMATION_DATA {
        let sensor_w = self.config.sensor_width_mm;
        let sensor_h = sensor_w * f64::from(self.intrinsics.height_px) / f64::from(self.intrinsics.width_px);
        let mut vendor = [0u8; 32];
        vendor[..9].copy_from_slice(b"twinspect");
        let mut model = [0u8; 32];
        model[..9].copy_from_slice(b"sim-cam-1");
        CAMERA_INFORMATION_DATA {
            time_boot_ms,
            firmware_version: 1,
            focal_length: self.config.focal_length_mm as f32,
            sensor_size_h: sensor_w as f32,
            sensor_size_v: sensor_h as f32,
            flags: CameraCapFlags::CAMERA_CAP_FLAGS_CAPTURE_IMAGE,
            resolution_h: self.intrinsics.width_px as u16,
            resolution_v: self.intrinsics.height_px as u16,
            vendor_name: vendor,
            model_name: model,
            ..CAMERA_INFORMATION_DATA::default()
        }
    }
}

struct EventLoop {
    vehicle: Vehicle,
    socket: Arc<UdpSocket>,
    peer: Peer,
    clock: SimClock,
    faults_out: FaultInjector,
    sequence: [u8; 256],
    tlog: Option<TlogWriter>,
    camera: CameraState,
    truth_tx: watch::Sender<Truth>,
    system_id: u8,
}

impl EventLoop {
    async fn run(mut self, mut inbound: mpsc::Receiver<(SocketAddr, Vec<u8>)>, mut stop: watch::Receiver<bool>) {
        let mut tick = tokio::time::interval(Duration::from_millis(2));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut camera_heartbeat_due = 0.0;
        let mut simulated = 0.0;
        loop {
            tokio::select! {
                _ = stop.changed() => break,
                _ = tick.tick() => {}
            }
            let now = self.clock.now_s();
            while let Ok((from, datagram)) = inbound.try_recv() {
                if let Peer::Learned(peer) = &mut self.peer {
                    *peer = Some(from);
                }
                self.record(&datagram);
                let mut reader = mavlink::MavlinkReader::new(&datagram[..]);
                while let Ok((header, message)) = reader.read_any_message::<MavMessage>() {
                    let source = (header.system_id as u8, header.component_id);
                    self.vehicle.on_message(now, source, &message);
                    self.camera_message(now, source, &message).await;
                }
            }
            // Sub-steps of at most 5 ms of simulated time, so physics,
            // 100 Hz telemetry and exposure times stay exact at any time scale.
            while simulated < now {
                simulated = (simulated + SUB_STEP_S).min(now);
                self.vehicle.step(simulated);
                for trigger in self.vehicle.take_triggers() {
                    let latency_s = self.camera.config.trigger_latency_ms / 1e3;
                    self.camera.pending.push((trigger.at_s + latency_s, trigger.sequence));
                }
                for trigger in self.expose_due(simulated) {
                    self.send(CAMERA_COMPONENT, &trigger).await;
                }
            }
            while let Ok((captured, frame)) = self.camera.done_rx.try_recv() {
                self.camera.in_flight -= 1;
                if let Some(frame) = frame {
                    self.camera.truth.frames.push(frame);
                    if let Err(e) = self.camera.truth.write(&self.camera.image_dir) {
                        tracing::warn!("truth.json: {e}");
                    }
                }
                self.camera.captured.push(captured.clone());
                self.send(CAMERA_COMPONENT, &MavMessage::CAMERA_IMAGE_CAPTURED(captured)).await;
            }
            if now >= camera_heartbeat_due {
                camera_heartbeat_due = now + 1.0;
                let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_CAMERA,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                });
                self.send(CAMERA_COMPONENT, &heartbeat).await;
            }
            for Outgoing { component, message } in self.vehicle.take_outbox() {
                self.send(component, &message).await;
            }
            let _ = self.truth_tx.send(self.vehicle.truth());
        }
        // Let renders in flight finish so every trigger is accounted for.
        while self.camera.in_flight > 0 {
            match self.camera.done_rx.recv().await {
                Some((_, Some(frame))) => {
                    self.camera.in_flight -= 1;
                    self.camera.truth.frames.push(frame);
                }
                Some(_) => self.camera.in_flight -= 1,
                None => break,
            }
        }
        if !self.camera.truth.frames.is_empty() {
            let _ = self.camera.truth.write(&self.camera.image_dir);
        }
        if let Some(tlog) = &mut self.tlog {
            let _ = tlog.flush();
        }
    }

    /// Commands and requests addressed to the camera component.
    async fn camera_message(&mut self, now: f64, from: (u8, u8), message: &MavMessage) {
        let MavMessage::COMMAND_LONG(c) = message else {
            return;
        };
        if c.target_component != CAMERA_COMPONENT {
            return;
        }
        let result = match c.command {
            MavCmd::MAV_CMD_IMAGE_START_CAPTURE => {
                let latency = self.camera.config.trigger_latency_ms / 1e3;
                let count = c.param3.max(1.0) as u32;
                let interval = f64::from(c.param2).max(0.0);
                for k in 0..count.min(1000) {
                    let sequence = (count == 1 && c.param4 > 0.0).then_some(c.param4 as u32);
                    self.camera.pending.push((now + latency + interval * f64::from(k), sequence));
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = c.param1 as u32;
                let time_boot_ms = self.clock.time_boot_ms();
                let reply = match id {
                    CAMERA_INFORMATION_DATA::ID => {
                        Some(MavMessage::CAMERA_INFORMATION(self.camera.information(time_boot_ms)))
                    }
                    CAMERA_CAPTURE_STATUS_DATA::ID => {
                        Some(MavMessage::CAMERA_CAPTURE_STATUS(CAMERA_CAPTURE_STATUS_DATA {
                            time_boot_ms,
                            image_interval: 0.0,
                            recording_time_ms: 0,
                            available_capacity: 100_000.0,
                            image_status: u8::from(self.camera.in_flight > 0),
                            video_status: 0,
                            image_count: self.camera.captured.len() as i32,
                            camera_device_id: 0,
                        }))
                    }
                    CAMERA_IMAGE_CAPTURED_DATA::ID => {
                        let index = c.param2 as i32;
                        self.camera
                            .captured
                            .iter()
                            .find(|m| m.image_index == index)
                            .cloned()
                            .map(MavMessage::CAMERA_IMAGE_CAPTURED)
                    }
                    _ => None,
                };
                match reply {
                    Some(m) => {
                        self.send(CAMERA_COMPONENT, &m).await;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: from.0,
            target_component: from.1,
        });
        self.send(CAMERA_COMPONENT, &ack).await;
    }

    /// Takes every pending exposure whose time has come: pose now, render off-thread.
    fn expose_due(&mut self, now: f64) -> Vec<MavMessage> {
        let mut triggers = Vec::new();
        let (due, waiting): (Vec<_>, Vec<_>) = self.camera.pending.drain(..).partition(|(t, _)| *t <= now);
        self.camera.pending = waiting;
        for (_, _sequence) in due {
            let index = self.camera.next_index;
            self.camera.next_index += 1;
            let truth = self.vehicle.truth();
            let pose =
                camera::camera_pose(&truth, &self.camera.config, &self.camera.vehicle_frame, &self.camera.scene_frame);
            let time_utc_us = self.clock.utc_us_at(now);
            let time_boot_ms = (now * 1e3) as u32;
            let estimated = self.vehicle.message_by_id(now, GLOBAL_POSITION_INT_DATA::ID);
            let (lat, lon, alt, relative_alt) = match estimated {
                Some(MavMessage::GLOBAL_POSITION_INT(g)) => (g.lat, g.lon, g.alt, g.relative_alt),
                _ => (0, 0, 0, 0),
            };
            let q = camera::ned_from_camera_frd(&pose);
            let fails = self.camera.config.failure_probability > 0.0
                && self.camera.rng.random_bool(self.camera.config.failure_probability.min(1.0));
            let file = camera::image_file_name(index, &self.camera.format);
            let path = self.camera.image_dir.join(&file);
            let mut captured = CAMERA_IMAGE_CAPTURED_DATA {
                time_utc: time_utc_us,
                time_boot_ms,
                lat,
                lon,
                alt,
                relative_alt,
                q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                image_index: index,
                camera_id: 0,
                capture_result: MavBool::MAV_BOOL_FALSE,
                file_url: "".into(),
            };
            // CAMERA_TRIGGER goes out at exposure, the image report when the file exists.
            let trigger = MavMessage::CAMERA_TRIGGER(CAMERA_TRIGGER_DATA { time_usec: time_utc_us, seq: index as u32 });
            triggers.push(trigger);
            let done = self.camera.done_tx.clone();
            self.camera.in_flight += 1;
            match (&self.camera.scene, fails) {
                (Some(scene), false) => {
                    let scene = scene.clone();
                    let intrinsics = self.camera.intrinsics;
                    let supersampling = self.camera.config.supersampling.max(1);
                    let format = self.camera.format.clone();
                    let scene_frame = self.camera.scene_frame;
                    tokio::task::spawn_blocking(move || {
                        let image = scene.render(&intrinsics, &pose, supersampling);
                        let frame = match camera::save_image(&image, &path, &format) {
                            Ok(()) => {
                                captured.capture_result = MavBool::MAV_BOOL_TRUE;
                                captured.file_url = format!("file://{}", path.display()).as_str().into();
                                Some(TruthFrame::new(file, index, time_utc_us, &pose, &scene_frame, &intrinsics))
                            }
                            Err(e) => {
                                tracing::warn!("image {index}: {e}");
                                None
                            }
                        };
                        let _ = done.send((captured, frame));
                    });
                }
                _ => {
                    let _ = done.send((captured, None));
                }
            }
        }
        triggers
    }

    /// Encodes, records, mangles (if configured) and sends one message.
    async fn send(&mut self, component: u8, message: &MavMessage) {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: component,
            sequence: self.sequence[usize::from(component)],
        };
        self.sequence[usize::from(component)] = self.sequence[usize::from(component)].wrapping_add(1);
        let mut frame = Vec::with_capacity(280);
        if mavlink::write_versioned_msg(&mut frame, MavlinkVersion::V2, header, message).is_err() {
            return;
        }
        self.record(&frame);
        let destination = match self.peer {
            Peer::Learned(Some(a)) | Peer::Fixed(a) => a,
            Peer::Learned(None) => return,
        };
        for delivery in self.faults_out.apply(self.clock.now_s(), frame) {
            if delivery.delay_s <= 0.0 {
                let _ = self.socket.send_to(&delivery.bytes, destination).await;
            } else {
                let socket = self.socket.clone();
                let wait = self.clock.real_duration(delivery.delay_s);
                tokio::spawn(async move {
                    tokio::time::sleep(wait).await;
                    let _ = socket.send_to(&delivery.bytes, destination).await;
                });
            }
        }
    }

    fn record(&mut self, frame: &[u8]) {
        if let Some(tlog) = &mut self.tlog
            && tlog.record(self.clock.time_utc_us(), frame).is_err()
        {
            tracing::warn!("tlog write failed; recording stopped");
            self.tlog = None;
        }
    }
}

/// The autopilot's component id, for tests that address it.
pub const AUTOPILOT: u8 = AUTOPILOT_COMPONENT;
