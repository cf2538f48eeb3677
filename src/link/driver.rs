//! The link driver (L2): one tokio task that owns the transport, frames and
//! signs what goes out, frames and checks what comes in, sends our
//! heartbeat at 1 Hz, watches the autopilot's, reopens dropped TCP and
//! serial transports with backoff, and keeps the statistics.
//!
//! Everything above talks to it through channels: [`Link::send`] queues a
//! message, [`Link::subscribe`] gives every received message, [`Link::state`]
//! is a watch of the connection and autopilot liveness, and [`Link::run`]
//! drives any I/O-free protocol [`Engine`] to its result.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};
use tokio::sync::{broadcast, mpsc, watch};
use tokio::task::JoinHandle;

use super::engine::{Component, Engine, Poll};
use super::frame::{Decoded, FrameDecoder};
use super::heartbeat::{self, AutopilotState, HeartbeatConfig, HeartbeatMonitor, Identity, LinkEvent};
use super::signing::{Signer, SigningPolicy};
use super::stats::{LinkStats, SequenceStep, SequenceTracker};
use super::transport::{self, Address, Chunk, TransportError};

/// How to open and run a link.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// Where to connect.
    pub address: Address,
    /// Our identity.
    pub identity: Identity,
    /// Our heartbeat period (MAVLink asks for 1 Hz).
    pub heartbeat_interval: Duration,
    /// The autopilot is lost after this long without its heartbeat.
    pub liveness_timeout: Duration,
    /// MAVLink 2 signing, when the vehicle uses it.
    pub signing: Option<SigningPolicy>,
    /// First wait before reopening a dropped stream; doubles up to `reconnect_max`.
    pub reconnect_min: Duration,
    /// Longest wait between reopening attempts.
    pub reconnect_max: Duration,
}

impl LinkConfig {
    /// Defaults for an address and identity: 1 Hz heartbeat, 3 s liveness,
    /// no signing, reconnect backoff 0.25 s to 5 s.
    pub fn new(address: Address, identity: Identity) -> Self {
        Self {
            address,
            identity,
            heartbeat_interval: Duration::from_secs(1),
            liveness_timeout: Duration::from_secs(3),
            signing: None,
            reconnect_min: Duration::from_millis(250),
            reconnect_max: Duration::from_secs(5),
        }
    }
}

/// Errors of the link itself (engines have their own).
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The transport could not be opened at all.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The link task has ended (the link was closed).
    #[error("the MAVLink link to {0} is closed")]
    Closed(String),
    /// No autopilot heartbeat arrived in time.
    #[error("no autopilot heartbeat on {address} within {waited_s:.1} s")]
    NoAutopilot {
        /// The link's address.
        address: String,
        /// How long we waited.
        waited_s: f64,
    },
}

/// One received message.
#[derive(Debug, Clone)]
pub struct Received {
    /// Its sender.
    pub from: Component,
    /// The message.
    pub message: MavMessage,
    /// When it arrived (the link's clock).
    pub at: Instant,
}

/// A frame as it crossed the link, for recording.
#[derive(Debug, Clone)]
pub struct TappedFrame {
    /// Unix time, microseconds.
    pub time_unix_us: u64,
    /// Whether we sent it.
    pub outgoing: bool,
    /// The frame's bytes.
    pub bytes: Arc<Vec<u8>>,
}

/// Connection and autopilot state.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkState {
    /// The transport is open (always true for UDP once bound).
    pub connected: bool,
    /// The autopilot found on the link (the first one heard) and what its
    /// latest heartbeat said, including whether it is alive.
    pub autopilot: Option<AutopilotState>,
    /// Times the autopilot was lost and came back.
    pub recoveries: u32,
}

/// An open MAVLink link. Dropping it stops its task.
pub struct Link {
    address: String,
    identity: Identity,
    outgoing: mpsc::Sender<MavMessage>,
    incoming: broadcast::Sender<Received>,
    tap: broadcast::Sender<TappedFrame>,
    state: watch::Receiver<LinkState>,
    stats: Arc<Mutex<LinkStats>>,
    local_addr: Option<std::net::SocketAddr>,
    task: JoinHandle<()>,
}

impl Drop for Link {
    fn drop(&mut self) {
        self.task.abort();
    }
}

fn unix_time_us() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0)
}

impl Link {
    /// Opens the link and starts its task. UDP binds at once; `tcpout`
    /// connects at once (its failure is an error here, later drops are
    /// reconnected); `tcpin` and serial open in the background.
    pub async fn connect(config: LinkConfig) -> Result<Self, LinkError> {
        let first = match &config.address {
            Address::UdpIn(_) | Address::UdpOut(_) | Address::TcpOut(_) => {
                Some(transport::open(&config.address).await?)
            }
            Address::TcpIn(_) | Address::Serial { .. } => None,
        };
        let local_addr = first.as_ref().and_then(|(_, _, local)| *local);
        let (outgoing, outgoing_rx) = mpsc::channel(1024);
        let (incoming, _) = broadcast::channel(4096);
        let (tap, _) = broadcast::channel(4096);
        let (state_tx, state) = watch::channel(LinkState::default());
        let stats = Arc::new(Mutex::new(LinkStats::default()));
        let task = tokio::spawn(
            Task {
                config: config.clone(),
                outgoing: outgoing_rx,
                incoming: incoming.clone(),
                tap: tap.clone(),
                state: state_tx,
                stats: stats.clone(),
                monitor: HeartbeatMonitor::new(HeartbeatConfig { lost_after: config.liveness_timeout }),
                sequences: SequenceTracker::default(),
                signer: config.signing.as_ref().map(Signer::new),
                sequence_out: 0,
            }
            .run(first),
        );
        Ok(Self {
            address: config.address.to_string(),
            identity: config.identity,
            outgoing,
            incoming,
            tap,
            state,
            stats,
            local_addr,
            task,
        })
    }

    /// The address this link was opened with.
    pub fn address(&self) -> &str {
        &self.address
    }

    /// Our identity.
    pub fn identity(&self) -> Identity {
        self.identity
    }

    /// The local socket address (UDP and TCP client), e.g. to learn an ephemeral port.
    pub fn local_addr(&self) -> Option<std::net::SocketAddr> {
        self.local_addr
    }

    /// Queues a message to send from our identity.
    pub async fn send(&self, message: MavMessage) -> Result<(), LinkError> {
        self.outgoing.send(message).await.map_err(|_| LinkError::Closed(self.address.clone()))
    }

    /// Every message received from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Received> {
        self.incoming.subscribe()
    }

    /// Every frame crossing the link from now on, both ways (for `.tlog` recording).
    pub fn tap(&self) -> broadcast::Receiver<TappedFrame> {
        self.tap.subscribe()
    }

    /// The connection and autopilot state.
    pub fn state(&self) -> watch::Receiver<LinkState> {
        self.state.clone()
    }

    /// The counters so far.
    pub fn stats(&self) -> LinkStats {
        self.stats.lock().map(|s| *s).unwrap_or_else(|e| *e.into_inner())
    }

    /// Waits until an autopilot's heartbeat has been seen.
    pub async fn wait_for_autopilot(&self, timeout: Duration) -> Result<AutopilotState, LinkError> {
        let mut state = self.state();
        let found = tokio::time::timeout(timeout, state.wait_for(|s| s.autopilot.is_some_and(|a| a.alive))).await;
        match found {
            Ok(Ok(s)) => s.autopilot.ok_or_else(|| LinkError::Closed(self.address.clone())),
            Ok(Err(_)) => Err(LinkError::Closed(self.address.clone())),
            Err(_) => Err(LinkError::NoAutopilot { address: self.address.clone(), waited_s: timeout.as_secs_f64() }),
        }
    }

    /// Drives a protocol engine to its result: polls it once to start,
    /// then feeds it every received message and polls again after each and
    /// at the deadlines it asks for. Engines always set a deadline while
    /// they wait, so a closed link ends in the engine's own timeout.
    pub async fn run<E: Engine>(&self, mut engine: E) -> Result<E::Output, E::Error> {
        let mut rx = self.subscribe();
        let mut out = Vec::new();
        let mut open = true;
        loop {
            let poll = engine.poll(tokio::time::Instant::now().into_std(), &mut out);
            for message in out.drain(..) {
                if self.send(message).await.is_err() {
                    open = false;
                }
            }
            let wake_at = match poll {
                Poll::Ready(result) => return result,
                Poll::Pending { wake_at } => wake_at,
            };
            let sleep = async {
                match wake_at {
                    Some(at) => tokio::time::sleep_until(tokio::time::Instant::from_std(at)).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                received = rx.recv(), if open => match received {
                    Ok(r) => engine.on_message(r.from, &r.message, r.at, &mut out),
                    // Missed messages are loss, which engines handle.
                    Err(broadcast::error::RecvError::Lagged(_)) => {}
                    Err(broadcast::error::RecvError::Closed) => open = false,
                },
                () = sleep => {}
            }
            for message in out.drain(..) {
                if self.send(message).await.is_err() {
                    open = false;
                }
            }
        }
    }
}

/// The link's task state.
struct Task {
    config: LinkConfig,
    outgoing: mpsc::Receiver<MavMessage>,
    incoming: broadcast::Sender<Received>,
    tap: broadcast::Sender<TappedFrame>,
    state: watch::Sender<LinkState>,
    stats: Arc<Mutex<LinkStats>>,
    monitor: HeartbeatMonitor,
    sequences: SequenceTracker,
    signer: Option<Signer>,
    sequence_out: u8,
}

/// Why a connection ended.
enum Ended {
    /// The transport dropped; reopen it.
    Dropped,
    /// The `Link` was dropped; stop.
    Closed,
}

impl Task {
    async fn run(mut self, first: Option<(transport::Reader, transport::Writer, Option<std::net::SocketAddr>)>) {
        let mut next = first;
        let mut backoff = self.config.reconnect_min;
        let mut opened_before = false;
        loop {
            let (reader, writer) = match next.take() {
                Some((r, w, _)) => (r, w),
                None => match transport::open(&self.config.address).await {
                    Ok((r, w, _)) => (r, w),
                    Err(e) => {
                        tracing::debug!("{e}; retrying in {:.2} s", backoff.as_secs_f64());
                        self.idle(backoff).await;
                        backoff = (backoff * 2).min(self.config.reconnect_max);
                        if self.outgoing.is_closed() {
                            return;
                        }
                        continue;
                    }
                },
            };
            if opened_before {
                self.with_stats(|s| s.reconnects += 1);
                tracing::info!("link {} reopened", self.config.address);
            }
            opened_before = true;
            backoff = self.config.reconnect_min;
            self.state.send_modify(|s| s.connected = true);
            match self.serve(reader, writer).await {
                Ended::Closed => return,
                Ended::Dropped => {
                    self.state.send_modify(|s| s.connected = false);
                    tracing::warn!("link {} dropped; reconnecting", self.config.address);
                }
            }
        }
    }

    /// Waits while disconnected, still ticking liveness (so the autopilot is
    /// reported lost) and discarding what would be sent.
    async fn idle(&mut self, wait: Duration) {
        let deadline = tokio::time::Instant::now() + wait;
        let mut tick = tokio::time::interval(Duration::from_millis(250));
        loop {
            tokio::select! {
                () = tokio::time::sleep_until(deadline) => return,
                _ = tick.tick() => self.tick_liveness(),
                message = self.outgoing.recv() => if message.is_none() { return },
            }
        }
    }

    async fn serve(&mut self, mut reader: transport::Reader, mut writer: transport::Writer) -> Ended {
        let mut decoder = FrameDecoder::new();
        let mut heartbeat = tokio::time::interval(self.config.heartbeat_interval);
        heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut liveness = tokio::time::interval(Duration::from_millis(250));
        loop {
            tokio::select! {
                chunk = reader.read() => match chunk {
                    Ok(chunk) => self.on_chunk(&mut decoder, chunk),
                    Err(e) if self.config.address.is_stream() => {
                        tracing::debug!("read error on {}: {e}", self.config.address);
                        return Ended::Dropped;
                    }
                    // A UDP error (e.g. ICMP port unreachable from a peer
                    // that went away) does not close the socket.
                    Err(e) => tracing::debug!("read error on {}: {e}", self.config.address),
                },
                message = self.outgoing.recv() => match message {
                    Some(message) => if !self.write(&mut writer, &message).await { return Ended::Dropped },
                    None => return Ended::Closed,
                },
                _ = heartbeat.tick() => {
                    let message = heartbeat::heartbeat_message(&self.config.identity);
                    if !self.write(&mut writer, &message).await { return Ended::Dropped }
                }
                _ = liveness.tick() => self.tick_liveness(),
            }
        }
    }

    fn with_stats(&self, f: impl FnOnce(&mut LinkStats)) {
        match self.stats.lock() {
            Ok(mut s) => f(&mut s),
            Err(e) => f(&mut e.into_inner()),
        }
    }

    fn tick_liveness(&mut self) {
        let now = tokio::time::Instant::now().into_std();
        let events = self.monitor.on_tick(now);
        self.apply(&events);
    }

    /// Logs liveness events and publishes the primary autopilot's state
    /// when it changed.
    fn apply(&mut self, events: &[LinkEvent]) {
        let primary = self.monitor.primary().map(|a| a.autopilot.component);
        let mut recovered = 0;
        for event in events {
            match event {
                LinkEvent::Discovered(a) => tracing::info!(
                    "autopilot {} found: {:?} {:?} ({:?})",
                    a.component,
                    a.autopilot,
                    a.vehicle_type,
                    a.firmware
                ),
                LinkEvent::Lost { component, .. } => {
                    tracing::warn!("autopilot {component} heartbeat lost on {}", self.config.address)
                }
                LinkEvent::Recovered { component, silent_for } => {
                    tracing::info!("autopilot {component} back after {:.1} s", silent_for.as_secs_f64());
                    if Some(*component) == primary {
                        recovered += 1;
                    }
                }
            }
        }
        let autopilot = self.monitor.primary().copied();
        self.state.send_if_modified(|s| {
            // Heartbeat times change every second; publish state changes only.
            let changed = s.autopilot.map(|a| (a.autopilot, a.armed, a.mode, a.system_status, a.alive))
                != autopilot.map(|a| (a.autopilot, a.armed, a.mode, a.system_status, a.alive))
                || recovered > 0;
            s.autopilot = autopilot;
            s.recoveries += recovered;
            changed
        });
    }

    fn on_chunk(&mut self, decoder: &mut FrameDecoder, chunk: Chunk) {
        let before = decoder.errors();
        let (len, frames) = match chunk {
            Chunk::Datagram(bytes) => (bytes.len(), decoder.push_datagram(&bytes)),
            Chunk::Stream(bytes) => (bytes.len(), decoder.push_stream(&bytes)),
        };
        let after = decoder.errors();
        self.with_stats(|s| {
            s.bytes_in += len as u64;
            s.add_decode_errors(after, before);
        });
        let now = tokio::time::Instant::now().into_std();
        for frame in frames {
            self.on_frame(frame, now);
        }
    }

    fn on_frame(&mut self, frame: Decoded, now: Instant) {
        let (system_id, component_id, sequence, raw) = match &frame {
            Decoded::Message { system_id, component_id, sequence, raw, .. }
            | Decoded::Unknown { system_id, component_id, sequence, raw, .. } => {
                (*system_id, *component_id, *sequence, raw)
            }
        };
        if let Some(signer) = &self.signer
            && !signer.accepts(raw)
        {
            self.with_stats(|s| s.signature_rejections += 1);
            return;
        }
        let from = Component::new(system_id, component_id);
        let step = self.sequences.observe(from, sequence);
        let _ =
            self.tap.send(TappedFrame { time_unix_us: unix_time_us(), outgoing: false, bytes: Arc::new(raw.clone()) });
        self.with_stats(|s| {
            match step {
                SequenceStep::InOrder => {}
                SequenceStep::Gap(n) => s.sequence_gaps += u64::from(n),
                SequenceStep::Reordered => s.sequence_reorders += 1,
            }
            match &frame {
                Decoded::Message { .. } => s.messages_in += 1,
                Decoded::Unknown { .. } => s.unknown_ids += 1,
            }
        });
        if let Decoded::Message { message, .. } = frame {
            let events = self.monitor.on_message(from, &message, now);
            if !events.is_empty() || matches!(*message, MavMessage::HEARTBEAT(_)) {
                self.apply(&events);
            }
            // No subscribers is fine: nobody is listening yet.
            let _ = self.incoming.send(Received { from, message: *message, at: now });
        }
    }

    /// Frames, signs and sends one message. False when the transport failed.
    async fn write(&mut self, writer: &mut transport::Writer, message: &MavMessage) -> bool {
        let header = MavHeader {
            system_id: self.config.identity.component.system_id.into(),
            component_id: self.config.identity.component.component_id,
            sequence: self.sequence_out,
        };
        self.sequence_out = self.sequence_out.wrapping_add(1);
        let mut bytes = Vec::with_capacity(64);
        let written = match &self.signer {
            Some(signer) => mavlink::write_v2_msg_signed(&mut bytes, header, message, Some(signer.data())),
            None => mavlink::write_versioned_msg(&mut bytes, MavlinkVersion::V2, header, message),
        };
        if let Err(e) = written {
            tracing::error!("cannot encode {}: {e}", mavlink::Message::message_name(message));
            return true;
        }
        match writer.write(&bytes).await {
            Ok(sent) => {
                if sent {
                    self.with_stats(|s| {
                        s.messages_out += 1;
                        s.bytes_out += bytes.len() as u64;
                    });
                    let _ = self.tap.send(TappedFrame {
                        time_unix_us: unix_time_us(),
                        outgoing: true,
                        bytes: Arc::new(bytes),
                    });
                }
                true
            }
            Err(e) => {
                tracing::debug!("write error on {}: {e}", self.config.address);
                !self.config.address.is_stream()
            }
        }
    }
}
