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
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};

use crate::camera::SceneView;
use crate::camera_component::{CameraComponent, ReportedPosition};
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

/// Who the vehicle talks to.
enum Peer {
    /// udpin: everyone heard from in the last [`PEER_TIMEOUT_S`] (at most
    /// [`MAX_PEERS`]), with when they were last heard.
    Learned(Vec<(SocketAddr, f64)>),
    /// udpout: always this address.
    Fixed(SocketAddr),
}

/// Simulated seconds after which a silent udpin peer is forgotten.
const PEER_TIMEOUT_S: f64 = 30.0;
/// Most peers served at once.
const MAX_PEERS: usize = 8;

/// The simulator.
pub struct SimVehicle;

impl SimVehicle {
    /// Starts a simulator; `scene` is what its camera sees.
    pub async fn spawn(config: SimConfig, scene: Option<Arc<dyn SceneView>>) -> Result<SimHandle, SimError> {
        let (kind, address) = config.link.split_once(':').ok_or_else(|| SimError::BadLink(config.link.clone()))?;
        let address: SocketAddr = address.parse().map_err(|_| SimError::BadLink(config.link.clone()))?;
        let (socket, peer) = match kind {
            "udpin" => {
                (UdpSocket::bind(address).await.map_err(io(format!("binding {address}")))?, Peer::Learned(Vec::new()))
            }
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
            camera: config.camera_enabled.then(|| CameraComponent::new(&config, scene, image_dir.clone(), home)),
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

struct EventLoop {
    vehicle: Vehicle,
    socket: Arc<UdpSocket>,
    peer: Peer,
    clock: SimClock,
    faults_out: FaultInjector,
    sequence: [u8; 256],
    tlog: Option<TlogWriter>,
    camera: Option<CameraComponent>,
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
                self.learn_peer(now, from);
                self.record(&datagram);
                // Like PX4 with forwarding on, pass every datagram on to the
                // other peers (a camera node, a second ground station).
                self.forward(from, &datagram).await;
                let mut reader = mavlink::MavlinkReader::new(&datagram[..]);
                while let Ok((header, message)) = reader.read_any_message::<MavMessage>() {
                    let source = (header.system_id as u8, header.component_id);
                    self.vehicle.on_message(now, source, &message);
                    if let (Some(camera), MavMessage::COMMAND_LONG(c)) = (&mut self.camera, &message)
                        && c.target_component == CAMERA_COMPONENT
                        && c.target_system == self.system_id
                    {
                        let replies = camera.on_command(now, self.clock.time_boot_ms(), source, c);
                        for reply in replies {
                            self.send(CAMERA_COMPONENT, &reply).await;
                        }
                    }
                }
            }
            // Sub-steps of at most 5 ms of simulated time, so physics,
            // 100 Hz telemetry and exposure times stay exact at any time scale.
            while simulated < now {
                simulated = (simulated + SUB_STEP_S).min(now);
                self.vehicle.step(simulated);
                for trigger in self.vehicle.take_triggers() {
                    match &mut self.camera {
                        Some(camera) => camera.trigger(trigger.at_s),
                        None => {
                            // No camera of our own: tell the external one, as PX4 does.
                            let shoot = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                                param5: 1.0,
                                command: MavCmd::MAV_CMD_DO_DIGICAM_CONTROL,
                                target_system: self.system_id,
                                target_component: CAMERA_COMPONENT,
                                ..COMMAND_LONG_DATA::default()
                            });
                            self.send(AUTOPILOT_COMPONENT, &shoot).await;
                        }
                    }
                }
                let due = self.camera.as_ref().is_some_and(|c| c.exposure_due(simulated));
                if due {
                    let truth = self.vehicle.truth();
                    let reported = match self.vehicle.message_by_id(simulated, GLOBAL_POSITION_INT_DATA::ID) {
                        Some(MavMessage::GLOBAL_POSITION_INT(g)) => {
                            ReportedPosition { lat: g.lat, lon: g.lon, alt: g.alt, relative_alt: g.relative_alt }
                        }
                        _ => ReportedPosition::default(),
                    };
                    let time_utc_us = self.clock.utc_us_at(simulated);
                    let triggers = self
                        .camera
                        .as_mut()
                        .map(|c| c.expose_due(simulated, time_utc_us, &truth, reported))
                        .unwrap_or_default();
                    for trigger in triggers {
                        self.send(CAMERA_COMPONENT, &trigger).await;
                    }
                }
            }
            let finished = self.camera.as_mut().map(|c| c.finished(simulated)).unwrap_or_default();
            for message in finished {
                self.send(CAMERA_COMPONENT, &message).await;
            }
            if self.camera.is_some() && now >= camera_heartbeat_due {
                camera_heartbeat_due = now + 1.0;
                self.send(CAMERA_COMPONENT, &CameraComponent::heartbeat()).await;
            }
            for Outgoing { component, message } in self.vehicle.take_outbox() {
                self.send(component, &message).await;
            }
            let _ = self.truth_tx.send(self.vehicle.truth());
        }
        if let Some(camera) = &mut self.camera {
            camera.drain().await;
        }
        if let Some(tlog) = &mut self.tlog {
            let _ = tlog.flush();
        }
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
        let destinations: Vec<SocketAddr> = match &self.peer {
            Peer::Learned(peers) => peers.iter().map(|(a, _)| *a).collect(),
            Peer::Fixed(a) => vec![*a],
        };
        for destination in destinations {
            for delivery in self.faults_out.apply(self.clock.now_s(), frame.clone()) {
                self.deliver(destination, delivery);
            }
        }
    }

    fn deliver(&self, destination: SocketAddr, delivery: crate::faults::Delivery) {
        let socket = self.socket.clone();
        if delivery.delay_s <= 0.0 {
            // A full socket buffer drops the datagram, as a radio would.
            let _ = socket.try_send_to(&delivery.bytes, destination);
        } else {
            let wait = self.clock.real_duration(delivery.delay_s);
            tokio::spawn(async move {
                tokio::time::sleep(wait).await;
                let _ = socket.send_to(&delivery.bytes, destination).await;
            });
        }
    }

    fn learn_peer(&mut self, now: f64, from: SocketAddr) {
        if let Peer::Learned(peers) = &mut self.peer {
            peers.retain(|(_, seen)| now - *seen < PEER_TIMEOUT_S);
            if let Some(entry) = peers.iter_mut().find(|(a, _)| *a == from) {
                entry.1 = now;
            } else if peers.len() < MAX_PEERS {
                peers.push((from, now));
            }
        }
    }

    /// Passes a datagram from one peer on to the others.
    async fn forward(&mut self, from: SocketAddr, datagram: &[u8]) {
        if let Peer::Learned(peers) = &self.peer {
            for (peer, _) in peers.iter().filter(|(a, _)| *a != from) {
                let _ = self.socket.try_send_to(datagram, *peer);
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
