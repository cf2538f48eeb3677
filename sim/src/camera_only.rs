//! Camera-only mode: attach the simulated camera to another autopilot's
//! MAVLink stream (real PX4 SITL, or the full simulator with its own camera
//! off), follow the pose that autopilot reports, and render on its capture
//! commands — so real firmware can fly while the simulator shows what the
//! camera sees.
//!
//! Followed: GLOBAL_POSITION_INT (position), ATTITUDE_QUATERNION (heading and
//! tilt, NED), GIMBAL_DEVICE_ATTITUDE_STATUS / MOUNT_ORIENTATION (gimbal
//! pitch and yaw when present), HOME_POSITION (home). Triggers:
//! IMAGE_START_CAPTURE and DO_DIGICAM_CONTROL commands addressed to
//! component 100 (PX4 forwards mission camera items this way), and
//! CAMERA_TRIGGER from the autopilot (its own trigger module). The pose is
//! the latest report, extrapolated to the exposure with the reported
//! velocity.

// Older gimbals still report MOUNT_ORIENTATION; follow it too.
#![allow(deprecated)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, MavlinkVersion};
use nalgebra::{UnitQuaternion, Vector3};
use tokio::net::UdpSocket;
use tokio::sync::watch;

use crate::camera::SceneView;
use crate::camera_component::{CameraComponent, ReportedPosition};
use crate::clock::SimClock;
use crate::config::SimConfig;
use crate::geo::{Enu, Geodetic};
use crate::modes::Mode;
use crate::runner::SimError;
use crate::vehicle::{CAMERA_COMPONENT, Truth, enu_from_ned};

/// What the autopilot last said about itself.
#[derive(Debug, Clone, Default)]
struct Followed {
    system_id: Option<u8>,
    position: Option<(GLOBAL_POSITION_INT_DATA, f64)>,
    attitude: Option<UnitQuaternion<f64>>,
    gimbal_pitch_deg: f64,
    gimbal_yaw_deg: f64,
}

/// A running camera-only node.
pub struct CameraOnlyHandle {
    /// The local socket address.
    pub local_addr: SocketAddr,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

impl CameraOnlyHandle {
    /// Stops, after the renders in flight are written.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
    }
}

/// Starts the camera on `config.link` (udpout to the autopilot, or udpin to wait for it).
pub async fn spawn(config: SimConfig, scene: Arc<dyn SceneView>) -> Result<CameraOnlyHandle, SimError> {
    let (kind, address) = config.link.split_once(':').ok_or_else(|| SimError::BadLink(config.link.clone()))?;
    let address: SocketAddr = address.parse().map_err(|_| SimError::BadLink(config.link.clone()))?;
    let (socket, mut peer) = match kind {
        "udpin" => (UdpSocket::bind(address).await, None),
        "udpout" => {
            (UdpSocket::bind(if address.ip().is_loopback() { "127.0.0.1:0" } else { "0.0.0.0:0" }).await, Some(address))
        }
        _ => return Err(SimError::BadLink(config.link.clone())),
    };
    let socket = socket.map_err(|source| SimError::Io { what: format!("binding for {}", config.link), source })?;
    let local_addr =
        socket.local_addr().map_err(|source| SimError::Io { what: "reading the bound address".into(), source })?;
    let image_dir =
        config.camera.image_dir.clone().unwrap_or_else(|| std::env::temp_dir().join("twinspect-sim-camera"));
    std::fs::create_dir_all(&image_dir)
        .map_err(|source| SimError::Io { what: format!("creating {}", image_dir.display()), source })?;
    let scene_origin = scene.origin();
    let mut camera = CameraComponent::new(&config, Some(scene), image_dir, scene_origin);
    let clock = SimClock::start(1.0);
    let (stop_tx, mut stop_rx) = watch::channel(false);
    let task = tokio::spawn(async move {
        let frame = Enu::new(scene_origin);
        let mut followed = Followed::default();
        let mut buffer = vec![0u8; 65_536];
        let mut sequence = 0u8;
        let mut heartbeat_due = 0.0;
        loop {
            tokio::select! {
                _ = stop_rx.changed() => break,
                received = tokio::time::timeout(Duration::from_millis(5), socket.recv_from(&mut buffer)) => {
                    if let Ok(Ok((n, from))) = received {
                        if peer.is_none() {
                            peer = Some(from);
                        }
                        let now = clock.now_s();
                        let mut reader = mavlink::MavlinkReader::new(&buffer[..n]);
                        while let Ok((header, message)) = reader.read_any_message::<MavMessage>() {
                            let replies = follow(&mut followed, &mut camera, now, clock.time_boot_ms(), &header, &message);
                            for reply in replies {
                                send(&socket, peer, followed.system_id, &mut sequence, &reply).await;
                            }
                        }
                    }
                }
            }
            let now = clock.now_s();
            if camera.exposure_due(now)
                && let Some(truth) = truth_of(&followed, &frame, now)
            {
                let reported = followed
                    .position
                    .as_ref()
                    .map(|(g, _)| ReportedPosition { lat: g.lat, lon: g.lon, alt: g.alt, relative_alt: g.relative_alt })
                    .unwrap_or_default();
                for m in camera.expose_due(now, clock.time_utc_us(), &truth, reported) {
                    send(&socket, peer, followed.system_id, &mut sequence, &m).await;
                }
            }
            for m in camera.finished(now) {
                send(&socket, peer, followed.system_id, &mut sequence, &m).await;
            }
            if now >= heartbeat_due {
                heartbeat_due = now + 1.0;
                send(&socket, peer, followed.system_id, &mut sequence, &CameraComponent::heartbeat()).await;
            }
        }
        camera.drain().await;
    });
    Ok(CameraOnlyHandle { local_addr, stop: stop_tx, task })
}

/// Updates the followed state from one message; returns the camera's replies to commands.
fn follow(
    followed: &mut Followed,
    camera: &mut CameraComponent,
    now: f64,
    time_boot_ms: u32,
    header: &MavHeader,
    message: &MavMessage,
) -> Vec<MavMessage> {
    let from = (header.system_id as u8, header.component_id);
    let from_autopilot = header.component_id == 1 && followed.system_id.is_none_or(|s| s == from.0);
    match message {
        MavMessage::HEARTBEAT(h) if from_autopilot && h.mavtype != MavType::MAV_TYPE_GCS => {
            followed.system_id = Some(from.0)
        }
        MavMessage::GLOBAL_POSITION_INT(g) if from_autopilot => followed.position = Some((g.clone(), now)),
        MavMessage::ATTITUDE_QUATERNION(q) if from_autopilot => {
            let q = nalgebra::Quaternion::new(f64::from(q.q1), f64::from(q.q2), f64::from(q.q3), f64::from(q.q4));
            followed.attitude = Some(UnitQuaternion::from_quaternion(q));
        }
        MavMessage::MOUNT_ORIENTATION(m) if from_autopilot => {
            followed.gimbal_pitch_deg = f64::from(m.pitch);
            followed.gimbal_yaw_deg = f64::from(m.yaw);
        }
        MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(g) => {
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f64::from(g.q[0]),
                f64::from(g.q[1]),
                f64::from(g.q[2]),
                f64::from(g.q[3]),
            ));
            let (_, pitch, yaw) = q.euler_angles();
            followed.gimbal_pitch_deg = pitch.to_degrees();
            followed.gimbal_yaw_deg = yaw.to_degrees();
        }
        MavMessage::CAMERA_TRIGGER(_) if from_autopilot => camera.trigger(now),
        MavMessage::COMMAND_LONG(c) if c.target_component == CAMERA_COMPONENT => {
            return camera.on_command(now, time_boot_ms, from, c);
        }
        _ => {}
    }
    Vec::new()
}

/// The camera's carrier as the autopilot reports it, extrapolated to `now`.
fn truth_of(followed: &Followed, frame: &Enu, now: f64) -> Option<Truth> {
    let (g, at) = followed.position.as_ref()?;
    let ned_from_body = followed.attitude.unwrap_or_else(UnitQuaternion::identity);
    let geodetic = Geodetic {
        lat_deg: f64::from(g.lat) * 1e-7,
        lon_deg: f64::from(g.lon) * 1e-7,
        alt_amsl_m: f64::from(g.alt) * 1e-3,
    };
    let velocity_enu = Vector3::new(f64::from(g.vy), f64::from(g.vx), -f64::from(g.vz)) / 100.0;
    let position = frame.to_enu(&geodetic) + velocity_enu * (now - at).clamp(0.0, 0.2);
    let (_, _, yaw) = ned_from_body.euler_angles();
    Some(Truth {
        position_enu_m: position,
        velocity_enu_m_s: velocity_enu,
        enu_from_body: enu_from_ned() * ned_from_body,
        yaw_deg: yaw.to_degrees().rem_euclid(360.0),
        gimbal_pitch_deg: followed.gimbal_pitch_deg,
        gimbal_yaw_deg: followed.gimbal_yaw_deg,
        armed: true,
        landed: false,
        mode: Mode::Mission,
        battery_fraction: 1.0,
        mission_seq: 0,
        // The camera follows the autopilot's estimate: its truth is that estimate.
        gnss_bias_enu_m: Vector3::zeros(),
    })
}

async fn send(
    socket: &UdpSocket,
    peer: Option<SocketAddr>,
    system_id: Option<u8>,
    sequence: &mut u8,
    message: &MavMessage,
) {
    let Some(peer) = peer else {
        return;
    };
    let header =
        MavHeader { system_id: u32::from(system_id.unwrap_or(1)), component_id: CAMERA_COMPONENT, sequence: *sequence };
    *sequence = sequence.wrapping_add(1);
    let mut frame = Vec::with_capacity(280);
    if mavlink::write_versioned_msg(&mut frame, MavlinkVersion::V2, header, message).is_ok() {
        let _ = socket.send_to(&frame, peer).await;
    }
}
