//! The MQTT link: a cheap [`Mqtt`] handle and one driver task that owns
//! rumqttc's `EventLoop`.
//!
//! ```text
//!  callers (supervisor, capture)           driver task                 broker
//!  publish_event ──► outbox file (fsync) ─┐
//!  publish_state ──► latest-state slot ───┤ wake ─► pump() ─► AsyncClient ─► EventLoop ─► TCP/TLS
//!  publish_telemetry ► 1-slot, overwrite ─┤                   ▲ Outgoing::Publish(pkid)
//!  ack_command ────► bounded ack queue ───┘                   │ Incoming::PubAck(pkid) ─► cursor
//!                                   commands ◄─ verify ◄─ Incoming::Publish(cmd)
//! ```
//!
//! Callers never wait on the network: events are a disk append, state and
//! telemetry overwrite a slot (a `std` mutex held for a pointer swap; no
//! await happens while it is held), acks go to a bounded queue.
//!
//! Delivery of the outbox: exactly one outbox message is in flight at a
//! time. Its packet id is learnt from the `Outgoing::Publish(pkid)` event
//! that matches it in submission order (every publish we submit yields one
//! such event, in order: rumqttc handles requests one by one), and only its
//! `PubAck(pkid)` advances the persisted cursor. The session is clean, so on
//! a reconnect rumqttc drops what it had in flight (its `pending` is cleared
//! when the broker reports no session); the driver forgets its in-flight
//! message and publishes the un-acked head again after the `ConnAck`. So
//! correctness never depends on rumqttc's retransmission, and the price of a
//! broken connection is at most one duplicate per outage.
//!
//! The `EventLoop::poll` future is kept alive across wake-ups rather than
//! cancelled by `select!`: cancelling it mid-connect would restart the
//! connection attempt, and telemetry at a high rate would starve it.
//!
//! Dropping every handle without [`Mqtt::shutdown`] ends the driver and drops
//! the socket without an MQTT DISCONNECT, so the broker publishes the last
//! will (`phase: offline`), as it does when the agent dies.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use rumqttc::{
    AsyncClient, ConnectionError, Event, EventLoop, LastWill, MqttOptions, Outgoing, Packet, QoS, Transport,
};
use serde_json::{Value, json};
use tokio::sync::{Notify, mpsc, oneshot};
use tokio::time::Instant;
use tracing::Instrument;

use super::auth::{Command, CommandVerifier, KeyError};
use super::broker_url::{BrokerUrl, UrlError};
use super::outbox::{DEFAULT_COMPACT_AT_BYTES, Outbox, OutboxError, OutboxKind};

/// Default least time between two telemetry messages.
pub const DEFAULT_TELEMETRY_MIN_INTERVAL: Duration = Duration::from_millis(200);
/// Default MQTT keep-alive.
pub const DEFAULT_KEEP_ALIVE: Duration = Duration::from_secs(5);
/// Default limit on |now − command timestamp|.
pub const DEFAULT_MAX_COMMAND_AGE: Duration = Duration::from_secs(30);
/// First wait after a failed connection; doubles up to [`RECONNECT_BACKOFF_MAX`].
pub const RECONNECT_BACKOFF_MIN: Duration = Duration::from_millis(200);
/// Longest wait between connection attempts.
pub const RECONNECT_BACKOFF_MAX: Duration = Duration::from_secs(2);
/// Largest event or result accepted, in bytes of JSON. Bigger ones are
/// refused at `publish_event` rather than poisoning the queue (the broker
/// link would fail on them forever).
pub const MAX_MESSAGE_BYTES: usize = 128 * 1024;
/// Authenticated commands waiting for the caller; more are refused with an
/// ack rather than queued (commands are never dropped silently).
const COMMAND_QUEUE: usize = 16;
/// Acks waiting for a connection; the oldest is dropped beyond this (an ack
/// minutes late is of no use to an operator).
const ACK_QUEUE: usize = 32;
/// rumqttc's request channel; the driver submits a handful per wake-up.
const REQUEST_CHANNEL: usize = 128;
/// Packet size limit both ways (events plus MQTT overhead).
const MAX_PACKET_BYTES: usize = MAX_MESSAGE_BYTES + 1024;
/// How long a graceful disconnect may take after the final state.
const DISCONNECT_GRACE: Duration = Duration::from_secs(1);

/// How the agent reaches the ground. Plain data; see the `DEFAULT_*`
/// constants for the defaults [`MqttConfig::new`] fills in.
#[derive(Debug, Clone)]
pub struct MqttConfig {
    /// `mqtt://[user:pass@]host[:port]` or `mqtts://...` (ports 1883 / 8883).
    pub url: String,
    /// The vehicle's id: topics live under `twinspect/{vehicle_id}/`.
    pub vehicle_id: String,
    /// MQTT client id; `twinspect-{vehicle_id}` when `None`.
    pub client_id: Option<String>,
    /// For `mqtts://`: the CA certificate(s) (PEM) the broker's chain must
    /// end in. Required with `mqtts://`.
    pub ca_file: Option<PathBuf>,
    /// HMAC-SHA256 key for operator commands; `None` refuses every command.
    pub command_key: Option<Vec<u8>>,
    /// Folder of the on-disk outbox (created if needed).
    pub queue_dir: PathBuf,
    /// Least time between two telemetry messages (latest value wins).
    pub telemetry_min_interval: Duration,
    /// MQTT keep-alive: the broker declares the agent dead (last will) after
    /// 1.5 × this without traffic. Rounded up to whole seconds (MQTT's unit).
    pub keep_alive: Duration,
    /// Largest accepted |now − command timestamp|.
    pub max_command_age: Duration,
}

impl MqttConfig {
    /// A configuration with the documented defaults.
    pub fn new(url: impl Into<String>, vehicle_id: impl Into<String>, queue_dir: impl Into<PathBuf>) -> Self {
        MqttConfig {
            url: url.into(),
            vehicle_id: vehicle_id.into(),
            client_id: None,
            ca_file: None,
            command_key: None,
            queue_dir: queue_dir.into(),
            telemetry_min_interval: DEFAULT_TELEMETRY_MIN_INTERVAL,
            keep_alive: DEFAULT_KEEP_ALIVE,
            max_command_age: DEFAULT_MAX_COMMAND_AGE,
        }
    }
}

/// A snapshot of the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MqttStatus {
    /// Connected to the broker now.
    pub connected: bool,
    /// Events and results on disk not yet acknowledged by the broker.
    pub queued: u64,
    /// Events and results acknowledged by the broker since start.
    pub delivered: u64,
    /// Telemetry samples overwritten before they could be sent.
    pub telemetry_dropped: u64,
    /// Commands authenticated and handed to the receiver.
    pub commands_accepted: u64,
    /// Commands refused (authentication, staleness, replay, full queue).
    pub commands_rejected: u64,
}

/// What went wrong starting or using the link.
#[derive(Debug, thiserror::Error)]
pub enum MqttError {
    /// The broker URL is malformed.
    #[error(transparent)]
    Url(#[from] UrlError),
    /// The vehicle id cannot be a topic level.
    #[error("vehicle_id {vehicle_id:?}: expected a non-empty topic level without '/', '+', '#'")]
    VehicleId {
        /// The id as given.
        vehicle_id: String,
    },
    /// `mqtts://` without a CA file.
    #[error("broker url {url:?}: mqtts:// needs ca_file (the broker's CA certificate, PEM)")]
    MissingCaFile {
        /// The URL.
        url: String,
    },
    /// The CA file could not be read.
    #[error("cannot read CA file {path}")]
    CaFile {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The command key could not be loaded.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// The outbox could not be opened or appended to.
    #[error(transparent)]
    Outbox(#[from] OutboxError),
    /// The event or result is too large to publish.
    #[error("message of {bytes} bytes exceeds the {limit} byte limit")]
    TooLarge {
        /// Its size as JSON.
        bytes: usize,
        /// [`MAX_MESSAGE_BYTES`].
        limit: usize,
    },
}

/// The topics of one vehicle.
#[derive(Debug, Clone)]
struct Topics {
    state: String,
    telemetry: String,
    events: String,
    result: String,
    cmd: String,
    cmd_ack: String,
}

impl Topics {
    fn new(vehicle_id: &str) -> Self {
        let topic = |leaf: &str| format!("twinspect/{vehicle_id}/{leaf}");
        Topics {
            state: topic("state"),
            telemetry: topic("telemetry"),
            events: topic("events"),
            result: topic("result"),
            cmd: topic("cmd"),
            cmd_ack: topic("cmd/ack"),
        }
    }
}

/// What the handles and the driver share.
struct Shared {
    vehicle_id: String,
    outbox: Mutex<Outbox>,
    state: Mutex<Option<Value>>,
    telemetry: Mutex<Option<Value>>,
    acks: Mutex<VecDeque<Value>>,
    /// One wake-up for every kind of new work (a stored permit covers
    /// wake-ups while the driver is busy).
    wake: Notify,
    connected: AtomicBool,
    delivered: AtomicU64,
    telemetry_dropped: AtomicU64,
    commands_accepted: AtomicU64,
    commands_rejected: AtomicU64,
}

/// Locks `mutex`, recovering the data if a holder panicked (the data are
/// slots and queues that stay consistent between statements).
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

enum Control {
    Shutdown { deadline: Instant, done: oneshot::Sender<()> },
}

/// The agent's MQTT link. Cheap to clone; the driver task ends when
/// [`Mqtt::shutdown`] is called or every clone is dropped (the latter
/// without a DISCONNECT, so the broker publishes the last will).
#[derive(Clone)]
pub struct Mqtt {
    shared: Arc<Shared>,
    control: mpsc::UnboundedSender<Control>,
}

impl std::fmt::Debug for Mqtt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mqtt").field("vehicle_id", &self.shared.vehicle_id).field("status", &self.status()).finish()
    }
}

impl Mqtt {
    /// Starts the client task; returns the handle and a receiver of
    /// authenticated commands. Does not wait for the broker (the agent must
    /// fly without one): it connects, and reconnects with a backoff of
    /// 0.2 s doubling to 2 s, in the background.
    pub async fn start(config: MqttConfig) -> Result<(Mqtt, mpsc::Receiver<Command>), MqttError> {
        let url = BrokerUrl::parse(&config.url)?;
        let vehicle_id = config.vehicle_id.clone();
        if vehicle_id.is_empty() || vehicle_id.contains(['/', '+', '#']) {
            return Err(MqttError::VehicleId { vehicle_id });
        }
        let topics = Topics::new(&vehicle_id);
        let client_id = config.client_id.clone().unwrap_or_else(|| format!("twinspect-{vehicle_id}"));
        let mut options = MqttOptions::new(client_id, url.host.clone(), url.port);
        options.set_keep_alive(keep_alive_whole_seconds(config.keep_alive));
        options.set_clean_session(true);
        options.set_max_packet_size(MAX_PACKET_BYTES, MAX_PACKET_BYTES);
        options.set_request_channel_capacity(REQUEST_CHANNEL);
        options.set_last_will(LastWill::new(
            topics.state.clone(),
            offline_state(&vehicle_id, "connection lost").to_string(),
            QoS::AtLeastOnce,
            true,
        ));
        if let Some((user, password)) = &url.credentials {
            options.set_credentials(user.clone(), password.clone());
        }
        if url.tls {
            let path = config.ca_file.clone().ok_or_else(|| MqttError::MissingCaFile { url: config.url.clone() })?;
            let ca = std::fs::read(&path).map_err(|source| MqttError::CaFile { path, source })?;
            options.set_transport(Transport::tls(ca, None, None));
        }

        let outbox = Outbox::open(&config.queue_dir, DEFAULT_COMPACT_AT_BYTES)?;
        let shared = Arc::new(Shared {
            vehicle_id: vehicle_id.clone(),
            outbox: Mutex::new(outbox),
            state: Mutex::new(None),
            telemetry: Mutex::new(None),
            acks: Mutex::new(VecDeque::new()),
            wake: Notify::new(),
            connected: AtomicBool::new(false),
            delivered: AtomicU64::new(0),
            telemetry_dropped: AtomicU64::new(0),
            commands_accepted: AtomicU64::new(0),
            commands_rejected: AtomicU64::new(0),
        });
        let (client, eventloop) = AsyncClient::new(options, REQUEST_CHANNEL);
        let (commands_tx, commands_rx) = mpsc::channel(COMMAND_QUEUE);
        let (control_tx, control_rx) = mpsc::unbounded_channel();
        let driver = Driver {
            shared: shared.clone(),
            topics,
            client,
            verifier: CommandVerifier::new(config.command_key.clone(), config.max_command_age),
            commands: commands_tx,
            telemetry_min_interval: config.telemetry_min_interval,
            connected: false,
            submitted: VecDeque::new(),
            outbox_in_flight: None,
            outbox_pkid: None,
            last_state: None,
            state_dirty: false,
            telemetry_last_sent: None,
            started_at: Instant::now(),
            backoff: RECONNECT_BACKOFF_MIN,
            failures_logged: 0,
        };
        let span = tracing::info_span!("mqtt", vehicle_id = %vehicle_id, broker = %config.url);
        tokio::spawn(driver.run(eventloop, control_rx).instrument(span));
        Ok((Mqtt { shared, control: control_tx }, commands_rx))
    }

    /// Publishes the vehicle's state on `state` (retained, QoS 1); the
    /// latest wins, and it is re-published after every reconnect (which
    /// also replaces a last will the broker may have published).
    /// `"schema_version": 1` is inserted when absent; non-objects are
    /// ignored with a warning.
    pub fn publish_state(&self, state: Value) {
        let Some(state) = with_schema_version(state, "state") else { return };
        *lock(&self.shared.state) = Some(state);
        self.shared.wake.notify_one();
    }

    /// Offers a telemetry sample (QoS 0). Never blocks: it overwrites the
    /// one waiting sample, if any (counted in `telemetry_dropped`); the
    /// driver sends the latest at most once per `telemetry_min_interval`.
    pub fn publish_telemetry(&self, telemetry: Value) {
        let Some(telemetry) = with_schema_version(telemetry, "telemetry") else { return };
        if lock(&self.shared.telemetry).replace(telemetry).is_some() {
            self.shared.telemetry_dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.shared.wake.notify_one();
    }

    /// Queues an event (a JSON object) on disk for `events`; returns its
    /// `seq`. Only a disk append and fsync: never waits on the network.
    pub fn publish_event(&self, event: Value) -> Result<u64, MqttError> {
        self.enqueue(OutboxKind::Event, event)
    }

    /// Queues a result (a JSON object) on disk for `result`; as
    /// [`Mqtt::publish_event`].
    pub fn publish_result(&self, result: Value) -> Result<u64, MqttError> {
        self.enqueue(OutboxKind::Result, result)
    }

    fn enqueue(&self, kind: OutboxKind, message: Value) -> Result<u64, MqttError> {
        let bytes = message.to_string().len();
        if bytes > MAX_MESSAGE_BYTES {
            return Err(MqttError::TooLarge { bytes, limit: MAX_MESSAGE_BYTES });
        }
        let seq = lock(&self.shared.outbox).append(kind, message)?;
        self.shared.wake.notify_one();
        Ok(seq)
    }

    /// Reports on `cmd/ack` what became of an authenticated command
    /// (`"stage": "execution"`). The driver itself acks every command it
    /// refuses or hands over (`"stage": "authentication"`).
    pub fn ack_command(&self, nonce: &str, accepted: bool, reason: &str) {
        push_ack(&self.shared, ack_payload(Some(nonce), accepted, reason, "execution"));
    }

    /// A snapshot of the link.
    pub fn status(&self) -> MqttStatus {
        let shared = &self.shared;
        MqttStatus {
            connected: shared.connected.load(Ordering::Relaxed),
            queued: lock(&shared.outbox).len() as u64,
            delivered: shared.delivered.load(Ordering::Relaxed),
            telemetry_dropped: shared.telemetry_dropped.load(Ordering::Relaxed),
            commands_accepted: shared.commands_accepted.load(Ordering::Relaxed),
            commands_rejected: shared.commands_rejected.load(Ordering::Relaxed),
        }
    }

    /// Waits up to `timeout` for the outbox to drain, publishes a final
    /// state (`phase: offline`, retained), disconnects. What is not
    /// delivered stays on disk for the next start.
    pub async fn shutdown(self, timeout: Duration) -> MqttStatus {
        let (done_tx, done_rx) = oneshot::channel();
        let deadline = Instant::now() + timeout;
        if self.control.send(Control::Shutdown { deadline, done: done_tx }).is_ok() {
            // The driver answers by the deadline plus the disconnect grace;
            // the margin only guards against a driver that died.
            let _ = tokio::time::timeout(timeout + DISCONNECT_GRACE * 2, done_rx).await;
        }
        let mut status = self.status();
        status.connected = false;
        self.shared.connected.store(false, Ordering::Relaxed);
        status
    }
}

fn keep_alive_whole_seconds(keep_alive: Duration) -> Duration {
    // rumqttc refuses (panics on) keep-alives under a second other than zero.
    if keep_alive.is_zero() {
        Duration::ZERO
    } else {
        Duration::from_secs(keep_alive.as_secs_f64().ceil().max(1.0) as u64)
    }
}

fn offline_state(vehicle_id: &str, reason: &str) -> Value {
    json!({"schema_version": 1, "phase": "offline", "vehicle_id": vehicle_id, "reason": reason})
}

fn with_schema_version(value: Value, what: &str) -> Option<Value> {
    match value {
        Value::Object(mut map) => {
            map.entry("schema_version").or_insert(json!(1));
            Some(Value::Object(map))
        }
        _ => {
            tracing::warn!("{what} must be a JSON object; not published");
            None
        }
    }
}

fn ack_payload(nonce: Option<&str>, accepted: bool, reason: &str, stage: &str) -> Value {
    json!({"schema_version": 1, "nonce": nonce, "accepted": accepted, "reason": reason, "stage": stage})
}

fn push_ack(shared: &Shared, ack: Value) {
    let mut acks = lock(&shared.acks);
    if acks.len() >= ACK_QUEUE {
        acks.pop_front();
    }
    acks.push_back(ack);
    drop(acks);
    shared.wake.notify_one();
}

fn now_utc_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}

/// What a publish we submitted was, to match its `Outgoing::Publish(pkid)`.
enum Tag {
    Outbox(u64),
    Other,
}

/// How one turn of the inner loop ended.
enum Turn {
    Polled(Result<Event, ConnectionError>),
    HandlesDropped,
    FinishShutdown,
}

struct Driver {
    shared: Arc<Shared>,
    topics: Topics,
    client: AsyncClient,
    verifier: CommandVerifier,
    commands: mpsc::Sender<Command>,
    telemetry_min_interval: Duration,
    connected: bool,
    /// Publishes submitted to rumqttc whose `Outgoing::Publish` is not seen yet.
    submitted: VecDeque<Tag>,
    /// The outbox `seq` submitted and not yet acked.
    outbox_in_flight: Option<u64>,
    /// Its packet id, once rumqttc has sent it.
    outbox_pkid: Option<(u16, u64)>,
    last_state: Option<Value>,
    state_dirty: bool,
    telemetry_last_sent: Option<Instant>,
    started_at: Instant,
    backoff: Duration,
    failures_logged: u32,
}

impl Driver {
    async fn run(mut self, mut eventloop: EventLoop, mut control: mpsc::UnboundedReceiver<Control>) {
        let mut shutdown: Option<(Instant, oneshot::Sender<()>)> = None;
        let mut retry_at: Option<Instant> = None;
        loop {
            if let Some(at) = retry_at.take() {
                // Backing off after a failure; still answer shutdown and drop.
                let finish = loop {
                    let deadline = shutdown.as_ref().map(|(d, _)| *d);
                    tokio::select! {
                        _ = tokio::time::sleep_until(at) => break false,
                        message = control.recv(), if shutdown.is_none() => match message {
                            None => return,
                            Some(Control::Shutdown { deadline, done }) => shutdown = Some((deadline, done)),
                        },
                        _ = tokio::time::sleep_until(deadline.unwrap_or(at)), if deadline.is_some() => break true,
                    }
                };
                if finish {
                    self.finish(&mut eventloop, shutdown.take()).await;
                    return;
                }
            }
            let turn = {
                let poll = eventloop.poll();
                tokio::pin!(poll);
                loop {
                    self.pump();
                    if let Some((deadline, _)) = &shutdown
                        && ((self.connected && lock(&self.shared.outbox).is_empty()) || Instant::now() >= *deadline)
                    {
                        break Turn::FinishShutdown;
                    }
                    let telemetry_due = self.telemetry_due();
                    let deadline = shutdown.as_ref().map(|(d, _)| *d);
                    let far = Instant::now() + Duration::from_secs(3600);
                    tokio::select! {
                        result = &mut poll => break Turn::Polled(result),
                        message = control.recv(), if shutdown.is_none() => match message {
                            None => break Turn::HandlesDropped,
                            Some(Control::Shutdown { deadline, done }) => shutdown = Some((deadline, done)),
                        },
                        _ = self.shared.wake.notified() => {}
                        _ = tokio::time::sleep_until(telemetry_due.unwrap_or(far)), if telemetry_due.is_some() => {}
                        _ = tokio::time::sleep_until(deadline.unwrap_or(far)), if deadline.is_some() => {}
                    }
                }
            };
            match turn {
                Turn::Polled(Ok(event)) => self.on_event(event),
                Turn::Polled(Err(error)) => {
                    self.on_connection_lost(&error);
                    retry_at = Some(Instant::now() + self.backoff);
                    self.backoff = (self.backoff * 2).min(RECONNECT_BACKOFF_MAX);
                }
                // Dropped without shutdown: return without DISCONNECT so the
                // broker publishes the last will.
                Turn::HandlesDropped => return,
                Turn::FinishShutdown => {
                    self.finish(&mut eventloop, shutdown.take()).await;
                    return;
                }
            }
        }
    }

    /// Graceful end: final state, DISCONNECT, compaction, answer.
    async fn finish(&mut self, eventloop: &mut EventLoop, shutdown: Option<(Instant, oneshot::Sender<()>)>) {
        if self.connected {
            let final_state = offline_state(&self.shared.vehicle_id, "shutdown").to_string();
            let _ = self.client.try_publish(self.topics.state.clone(), QoS::AtLeastOnce, true, final_state);
            let _ = self.client.try_disconnect();
            let _ = tokio::time::timeout(DISCONNECT_GRACE, async {
                loop {
                    match eventloop.poll().await {
                        Ok(Event::Outgoing(Outgoing::Disconnect)) | Err(_) => break,
                        Ok(event) => self.on_event(event),
                    }
                }
            })
            .await;
        }
        self.connected = false;
        self.shared.connected.store(false, Ordering::Relaxed);
        let mut outbox = lock(&self.shared.outbox);
        if outbox.is_empty()
            && outbox.file_bytes() > 0
            && let Err(error) = outbox.compact()
        {
            tracing::warn!(%error, "outbox compaction at shutdown failed");
        }
        drop(outbox);
        if let Some((_, done)) = shutdown {
            let _ = done.send(());
        }
    }

    fn on_connection_lost(&mut self, error: &ConnectionError) {
        if self.connected || self.failures_logged == 0 {
            tracing::warn!(%error, "broker connection lost; reconnecting");
        } else {
            tracing::debug!(%error, "broker still unreachable");
        }
        self.failures_logged = self.failures_logged.saturating_add(1);
        self.connected = false;
        self.shared.connected.store(false, Ordering::Relaxed);
        // rumqttc moved what it had in flight to its pending list and drops
        // it on the clean-session ConnAck; so do we. The outbox head is sent
        // again after the reconnect.
        self.submitted.clear();
        self.outbox_in_flight = None;
        self.outbox_pkid = None;
    }

    fn on_event(&mut self, event: Event) {
        match event {
            Event::Incoming(Packet::ConnAck(_)) => {
                tracing::info!("connected to broker");
                self.connected = true;
                self.shared.connected.store(true, Ordering::Relaxed);
                self.backoff = RECONNECT_BACKOFF_MIN;
                self.failures_logged = 0;
                self.submitted.clear();
                self.outbox_in_flight = None;
                self.outbox_pkid = None;
                // Re-assert the state: the broker may hold our last will.
                self.state_dirty = true;
                if let Err(error) = self.client.try_subscribe(self.topics.cmd.clone(), QoS::AtLeastOnce) {
                    tracing::warn!(%error, "cannot subscribe to commands");
                }
            }
            Event::Outgoing(Outgoing::Publish(pkid)) => {
                if let Some(Tag::Outbox(seq)) = self.submitted.pop_front() {
                    self.outbox_pkid = Some((pkid, seq));
                }
            }
            Event::Incoming(Packet::PubAck(puback)) => {
                if let Some((pkid, seq)) = self.outbox_pkid
                    && pkid == puback.pkid
                {
                    self.outbox_pkid = None;
                    self.outbox_in_flight = None;
                    match lock(&self.shared.outbox).ack_head(seq) {
                        Ok(true) => {
                            self.shared.delivered.fetch_add(1, Ordering::Relaxed);
                        }
                        Ok(false) => {}
                        // The head is sent again: a duplicate, never a loss.
                        Err(error) => tracing::error!(%error, seq, "cannot record delivery"),
                    }
                }
            }
            Event::Incoming(Packet::Publish(publish)) if publish.topic == self.topics.cmd => {
                self.on_command(&publish.payload);
            }
            _ => {}
        }
    }

    fn on_command(&mut self, envelope: &[u8]) {
        let shared = self.shared.clone();
        let ack = match self.verifier.verify(envelope, now_utc_us()) {
            Ok(command) => {
                let nonce = command.nonce.clone();
                match self.commands.try_send(command) {
                    Ok(()) => {
                        shared.commands_accepted.fetch_add(1, Ordering::Relaxed);
                        tracing::info!(nonce, "operator command accepted");
                        ack_payload(Some(&nonce), true, "accepted", "authentication")
                    }
                    Err(mpsc::error::TrySendError::Full(_)) => {
                        shared.commands_rejected.fetch_add(1, Ordering::Relaxed);
                        ack_payload(Some(&nonce), false, "command queue full", "authentication")
                    }
                    Err(mpsc::error::TrySendError::Closed(_)) => {
                        shared.commands_rejected.fetch_add(1, Ordering::Relaxed);
                        ack_payload(Some(&nonce), false, "no command consumer", "authentication")
                    }
                }
            }
            Err(rejection) => {
                shared.commands_rejected.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(reason = %rejection.reason, "operator command rejected");
                ack_payload(rejection.nonce.as_deref(), false, &rejection.reason.to_string(), "authentication")
            }
        };
        push_ack(&shared, ack);
    }

    /// When the waiting telemetry sample may go, if one waits.
    fn telemetry_due(&self) -> Option<Instant> {
        if !self.connected || lock(&self.shared.telemetry).is_none() {
            return None;
        }
        // Never sent: due since the driver started (a fixed instant, so
        // `due <= now` holds in `pump`).
        Some(self.telemetry_last_sent.map_or(self.started_at, |last| last + self.telemetry_min_interval))
    }

    fn submit(&mut self, topic: &str, qos: QoS, retain: bool, payload: String, tag: Tag) -> bool {
        match self.client.try_publish(topic, qos, retain, payload) {
            Ok(()) => {
                self.submitted.push_back(tag);
                true
            }
            Err(error) => {
                tracing::debug!(%error, topic, "request channel full; retrying later");
                false
            }
        }
    }

    /// Hands whatever is due to rumqttc. Only while connected: what is
    /// submitted before a ConnAck would be dropped with the old session.
    fn pump(&mut self) {
        if !self.connected {
            return;
        }
        if let Some(state) = lock(&self.shared.state).take() {
            self.last_state = Some(state);
            self.state_dirty = true;
        }
        if self.state_dirty {
            let state = self.last_state.clone().unwrap_or_else(
                || json!({"schema_version": 1, "phase": "online", "vehicle_id": self.shared.vehicle_id}),
            );
            let topic = self.topics.state.clone();
            if self.submit(&topic, QoS::AtLeastOnce, true, state.to_string(), Tag::Other) {
                self.state_dirty = false;
            }
        }
        loop {
            let Some(ack) = lock(&self.shared.acks).pop_front() else { break };
            let topic = self.topics.cmd_ack.clone();
            if !self.submit(&topic, QoS::AtLeastOnce, false, ack.to_string(), Tag::Other) {
                lock(&self.shared.acks).push_front(ack);
                break;
            }
        }
        if self.outbox_in_flight.is_none() {
            let head = lock(&self.shared.outbox).head().cloned();
            if let Some(head) = head {
                let topic = match head.kind {
                    OutboxKind::Event => self.topics.events.clone(),
                    OutboxKind::Result => self.topics.result.clone(),
                };
                if self.submit(&topic, QoS::AtLeastOnce, false, head.payload, Tag::Outbox(head.seq)) {
                    self.outbox_in_flight = Some(head.seq);
                }
            }
        }
        let now = Instant::now();
        if self.telemetry_due().is_some_and(|due| due <= now) {
            let sample = lock(&self.shared.telemetry).take();
            if let Some(sample) = sample {
                let topic = self.topics.telemetry.clone();
                if self.submit(&topic, QoS::AtMostOnce, false, sample.to_string(), Tag::Other) {
                    self.telemetry_last_sent = Some(now);
                } else {
                    self.shared.telemetry_dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keep_alive_is_rounded_up_to_whole_seconds() {
        assert_eq!(keep_alive_whole_seconds(Duration::ZERO), Duration::ZERO);
        assert_eq!(keep_alive_whole_seconds(Duration::from_millis(300)), Duration::from_secs(1));
        assert_eq!(keep_alive_whole_seconds(Duration::from_millis(1500)), Duration::from_secs(2));
    }

    #[test]
    fn topics_live_under_the_vehicle() {
        let topics = Topics::new("uav-7");
        assert_eq!(topics.state, "twinspect/uav-7/state");
        assert_eq!(topics.cmd_ack, "twinspect/uav-7/cmd/ack");
    }

    #[tokio::test]
    async fn bad_configurations_are_refused_at_start() {
        let dir = tempfile::tempdir().unwrap();
        let error = Mqtt::start(MqttConfig::new("mqtt://127.0.0.1:1", "a/b", dir.path())).await.unwrap_err();
        assert!(matches!(error, MqttError::VehicleId { .. }));
        let error = Mqtt::start(MqttConfig::new("mqtts://127.0.0.1:1", "uav", dir.path())).await.unwrap_err();
        assert!(matches!(error, MqttError::MissingCaFile { .. }));
        let error = Mqtt::start(MqttConfig::new("http://x", "uav", dir.path())).await.unwrap_err();
        assert!(matches!(error, MqttError::Url(_)));
    }

    #[tokio::test]
    async fn without_a_broker_the_link_queues_and_never_blocks() {
        let dir = tempfile::tempdir().unwrap();
        // Port 1 on loopback: nothing listens, connections are refused.
        let (mqtt, _commands) = Mqtt::start(MqttConfig::new("mqtt://127.0.0.1:1", "uav", dir.path())).await.unwrap();
        assert_eq!(mqtt.publish_event(json!({"what": "takeoff"})).unwrap(), 0);
        assert_eq!(mqtt.publish_result(json!({"what": "done"})).unwrap(), 1);
        let big = json!({"blob": "x".repeat(MAX_MESSAGE_BYTES)});
        assert!(matches!(mqtt.publish_event(big), Err(MqttError::TooLarge { .. })));
        let status = mqtt.clone().shutdown(Duration::from_millis(300)).await;
        assert_eq!(status.queued, 2);
        assert!(!status.connected);
    }
}
