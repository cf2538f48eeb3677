//! Camera: discovery (CAMERA_INFORMATION), single shots with
//! IMAGE_START_CAPTURE (sequence-numbered, so a retransmitted command never
//! shoots twice), and the stream of CAMERA_IMAGE_CAPTURED reports with
//! missing images re-requested (the link's [`CaptureTracker`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};

use mavlink::dialects::ardupilotmega::MavCmd;
use tokio::sync::{Mutex, watch};

use super::{Vehicle, VehicleError};
use crate::link::Component;
use crate::link::camera::{
    CameraDiscovery, CameraInfo, CameraRetry, CaptureTracker, CaptureTrackerConfig, ImageCapture,
};
use crate::link::command::{CommandAck, CommandKind};

/// MAV_COMP_ID_CAMERA: the first camera's component id.
pub const CAMERA_COMPONENT_ID: u8 = 100;

/// One camera of the vehicle, with its image log.
pub struct Camera {
    component: Component,
    next_sequence: AtomicU32,
    tracker: Arc<Mutex<CaptureTracker>>,
    images: watch::Receiver<usize>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Camera {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl Vehicle {
    /// Asks the camera at `component_id` (100 for the first) for its
    /// CAMERA_INFORMATION.
    pub async fn camera_information(&self, component_id: u8) -> Result<CameraInfo, VehicleError> {
        let camera = Component::new(self.target().system_id, component_id);
        self.link()
            .run(CameraDiscovery::new(camera, CameraRetry::default()))
            .await
            .map_err(|e| VehicleError::Unsupported(e.to_string()))
    }

    /// Starts following the camera at `component_id`: every
    /// CAMERA_IMAGE_CAPTURED is logged and missing indices are re-requested.
    pub fn camera(&self, component_id: u8, config: CaptureTrackerConfig) -> Camera {
        let component = Component::new(self.target().system_id, component_id);
        let tracker = Arc::new(Mutex::new(CaptureTracker::new(component, config)));
        let (count_tx, images) = watch::channel(0usize);
        let link = self.link().clone();
        let task_tracker = tracker.clone();
        let task = tokio::spawn(async move {
            let mut rx = link.subscribe();
            let mut out = Vec::new();
            let mut wake_at: Option<std::time::Instant> = None;
            loop {
                let sleep = async {
                    match wake_at {
                        Some(at) => tokio::time::sleep_until(tokio::time::Instant::from_std(at)).await,
                        None => std::future::pending().await,
                    }
                };
                tokio::select! {
                    received = rx.recv() => match received {
                        Ok(r) => {
                            let mut t = task_tracker.lock().await;
                            if t.on_message(r.from, &r.message, r.at).is_some() {
                                count_tx.send_replace(t.len());
                            }
                        }
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                        Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
                    },
                    () = sleep => {}
                }
                let now = tokio::time::Instant::now().into_std();
                wake_at = task_tracker.lock().await.poll(now, &mut out);
                for message in out.drain(..) {
                    if link.send(message).await.is_err() {
                        return;
                    }
                }
            }
        });
        Camera { component, next_sequence: AtomicU32::new(1), tracker, images, task }
    }

    /// Takes one picture with `camera` and waits for the ACK (not for the image report).
    pub async fn capture(&self, camera: &Camera) -> Result<CommandAck, VehicleError> {
        let sequence = camera.next_sequence.fetch_add(1, Ordering::Relaxed);
        let params = ImageCapture::single(sequence).params();
        self.command_to(camera.component, MavCmd::MAV_CMD_IMAGE_START_CAPTURE, CommandKind::long(params)).await
    }
}

impl Camera {
    /// The camera's address.
    pub fn component(&self) -> Component {
        self.component
    }

    /// The number of distinct images reported so far (changes on each new one).
    pub fn image_count(&self) -> watch::Receiver<usize> {
        self.images.clone()
    }

    /// The image log (reports by index, missing indices, re-requests).
    pub fn tracker(&self) -> Arc<Mutex<CaptureTracker>> {
        self.tracker.clone()
    }
}
