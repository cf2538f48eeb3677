//! The agent's MQTT link against a real Mosquitto broker: the outbox across
//! broker outages and agent restarts, command authentication, the last
//! will, telemetry that never blocks, and the retained state.
//!
//! Each test spawns its own `mosquitto` on a free loopback port (and kills
//! it on drop). Without the binary, tests that need not restart the broker
//! fall back to one already listening on 127.0.0.1:1883; otherwise they fail
//! saying so (never skip silently). Every test uses its own vehicle id, so
//! tests sharing a broker do not see each other.
//!
//! The broker keeps persistent sessions across its restarts (persistence in
//! its temporary folder, stopped with SIGTERM so it saves), and the "ground
//! station" subscribes with a persistent session: messages the agent
//! delivers while the ground is still reconnecting are queued for it, so
//! these tests measure the agent, not a race between two reconnects.

use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};
use serde_json::{Value, json};
use tokio::sync::{mpsc, watch};
use twinspect::mqtt::{Mqtt, MqttConfig, MqttStatus, OperatorCommand, sign_command};

pub(crate) const KEY: &[u8] = b"an operator key of 32 bytes ...!";

// ---------------------------------------------------------------- broker

pub(crate) fn mosquitto_binary() -> Option<PathBuf> {
    let mut candidates: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|path| std::env::split_paths(&path).map(|dir| dir.join("mosquitto")).collect())
        .unwrap_or_default();
    candidates.push("/usr/sbin/mosquitto".into());
    candidates.push("/usr/local/sbin/mosquitto".into());
    candidates.into_iter().find(|path| path.is_file())
}

pub(crate) fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn accepts(port: u16) -> bool {
    TcpStream::connect_timeout(&([127, 0, 0, 1], port).into(), Duration::from_millis(200)).is_ok()
}

/// A Mosquitto broker for one test: spawned (restartable) or the shared one.
pub(crate) struct Broker {
    pub(crate) port: u16,
    spawned: Option<Spawned>,
}

struct Spawned {
    binary: PathBuf,
    dir: tempfile::TempDir,
    /// Configuration lines before the plain listener (global settings such
    /// as `per_listener_settings`) and after it (other listeners, TLS).
    extra_config: (String, String),
    child: Option<Child>,
}

impl Broker {
    /// A broker for tests that do not restart it.
    pub(crate) fn any() -> Broker {
        if mosquitto_binary().is_some() {
            return Broker::spawn(free_port());
        }
        assert!(
            accepts(1883),
            "no mosquitto binary (PATH, /usr/sbin) and nothing listening on 127.0.0.1:1883: \
             install mosquitto to run the MQTT tests"
        );
        Broker { port: 1883, spawned: None }
    }

    /// A broker of our own on `port` (the tests that stop and restart it).
    pub(crate) fn spawn(port: u16) -> Broker {
        Broker::spawn_with(port, tempfile::tempdir().unwrap(), (String::new(), String::new()))
    }

    /// A broker of our own on `port` with its files in `dir` and
    /// `extra_config` lines before and after the plain listener's.
    pub(crate) fn spawn_with(port: u16, dir: tempfile::TempDir, extra_config: (String, String)) -> Broker {
        let binary = mosquitto_binary().unwrap_or_else(|| {
            panic!("this test runs a broker of its own: it needs the mosquitto binary (PATH or /usr/sbin)")
        });
        let mut broker = Broker { port, spawned: Some(Spawned { binary, dir, extra_config, child: None }) };
        broker.start();
        broker
    }

    pub(crate) fn start(&mut self) {
        let port = self.port;
        let spawned = self.spawned.as_mut().expect("only a spawned broker can be started");
        let dir = spawned.dir.path();
        // As root, mosquitto would drop to the `mosquitto` user and could not
        // write its persistence file in our temporary folder.
        let user = Command::new("id").arg("-un").output().ok().and_then(|o| String::from_utf8(o.stdout).ok());
        let user = user.map(|u| u.trim().to_owned()).filter(|u| !u.is_empty()).unwrap_or_else(|| "root".into());
        let config = format!(
            "{}listener {port} 127.0.0.1\nallow_anonymous true\npersistence true\npersistence_location {}/\n\
             user {user}\nlog_dest stderr\n{}",
            spawned.extra_config.0,
            dir.display(),
            spawned.extra_config.1
        );
        let config_path = dir.join("mosquitto.conf");
        std::fs::write(&config_path, config).unwrap();
        let log = std::fs::OpenOptions::new().create(true).append(true).open(dir.join("mosquitto.log")).unwrap();
        let child = Command::new(&spawned.binary)
            .arg("-c")
            .arg(&config_path)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot spawn {}: {e}", spawned.binary.display()));
        spawned.child = Some(child);
        let started = Instant::now();
        while !accepts(port) {
            if let Some(status) = spawned.child.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
                panic!("mosquitto exited ({status}) on port {port}: {}", log_tail(dir));
            }
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "mosquitto did not listen on {port}: {}",
                log_tail(dir)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops the broker gracefully (SIGTERM: it saves its sessions) and
    /// waits until it has exited.
    pub(crate) fn stop(&mut self) {
        let spawned = self.spawned.as_mut().expect("only a spawned broker can be stopped");
        if let Some(mut child) = spawned.child.take() {
            let _ = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
            let deadline = Instant::now() + Duration::from_secs(5);
            while child.try_wait().unwrap().is_none() {
                if Instant::now() > deadline {
                    let _ = child.kill();
                    let _ = child.wait();
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }

    pub(crate) fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        if let Some(child) = self.spawned.as_mut().and_then(|s| s.child.as_mut()) {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn log_tail(dir: &Path) -> String {
    let log = std::fs::read_to_string(dir.join("mosquitto.log")).unwrap_or_default();
    log.lines().rev().take(10).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("\n")
}

// ---------------------------------------------------------------- ground

/// One message the ground station received.
#[derive(Debug, Clone)]
pub(crate) struct Received {
    pub(crate) topic: String,
    pub(crate) payload: Value,
    pub(crate) retain: bool,
}

/// A ground-station client subscribed to `twinspect/{vehicle}/#`.
pub(crate) struct Ground {
    client: AsyncClient,
    pub(crate) messages: mpsc::UnboundedReceiver<Received>,
    task: tokio::task::JoinHandle<()>,
}

impl Ground {
    /// Connects (persistent session) and returns once subscribed.
    pub(crate) async fn connect(port: u16, vehicle: &str) -> Ground {
        let mut options = MqttOptions::new(format!("ground-{vehicle}-{}", unique()), "127.0.0.1", port);
        options.set_clean_session(false);
        options.set_keep_alive(Duration::from_secs(5));
        options.set_max_packet_size(1 << 20, 1 << 20);
        let (client, mut eventloop) = AsyncClient::new(options, 100);
        let (tx, messages) = mpsc::unbounded_channel();
        let (subscribed_tx, mut subscribed) = watch::channel(false);
        let filter = format!("twinspect/{vehicle}/#");
        let resubscribe = client.clone();
        let task = tokio::spawn(async move {
            loop {
                match eventloop.poll().await {
                    Ok(Event::Incoming(Packet::ConnAck(_))) => {
                        let _ = resubscribe.try_subscribe(filter.clone(), QoS::AtLeastOnce);
                    }
                    Ok(Event::Incoming(Packet::SubAck(_))) => {
                        let _ = subscribed_tx.send(true);
                    }
                    Ok(Event::Incoming(Packet::Publish(publish))) => {
                        let payload = serde_json::from_slice(&publish.payload).unwrap_or(Value::Null);
                        let _ = tx.send(Received { topic: publish.topic, payload, retain: publish.retain });
                    }
                    Ok(_) => {}
                    Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
                }
            }
        });
        tokio::time::timeout(Duration::from_secs(10), subscribed.wait_for(|s| *s))
            .await
            .expect("the ground station did not subscribe within 10 s")
            .unwrap();
        Ground { client, messages, task }
    }

    /// The next message on `twinspect/{vehicle}/{leaf}` within `timeout`.
    pub(crate) async fn next_on(&mut self, vehicle: &str, leaf: &str, timeout: Duration) -> Received {
        let topic = format!("twinspect/{vehicle}/{leaf}");
        tokio::time::timeout(timeout, async {
            loop {
                let message = self.messages.recv().await.expect("ground task ended");
                if message.topic == topic {
                    return message;
                }
            }
        })
        .await
        .unwrap_or_else(|_| panic!("nothing on {topic} within {timeout:?}"))
    }

    /// Collects `seq`s on `events` until every one in `range` was seen.
    async fn event_seqs(&mut self, vehicle: &str, range: std::ops::Range<u64>, timeout: Duration) -> Vec<u64> {
        let mut seqs = Vec::new();
        let deadline = tokio::time::Instant::now() + timeout;
        while range.clone().any(|seq| !seqs.contains(&seq)) {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            let message = tokio::time::timeout(left, self.next_on(vehicle, "events", left * 2))
                .await
                .unwrap_or_else(|_| panic!("not every event of {range:?} within {timeout:?}: {seqs:?}"));
            assert_eq!(message.payload["schema_version"], 1);
            seqs.push(message.payload["seq"].as_u64().expect("every event carries seq"));
        }
        seqs
    }

    pub(crate) async fn publish(&self, topic: String, payload: String) {
        self.client.publish(topic, QoS::AtLeastOnce, false, payload).await.unwrap();
    }
}

impl Drop for Ground {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Every seq in `range` arrived, and de-duplicated (first arrivals) they
/// are in order. Repeats are allowed (at-least-once; the ground drops them
/// by `seq`), including of messages before `range`.
pub(crate) fn assert_complete_and_ordered(seqs: &[u64], range: std::ops::Range<u64>) {
    let mut first_seen = Vec::new();
    for seq in seqs.iter().filter(|seq| range.contains(seq)) {
        if !first_seen.contains(seq) {
            first_seen.push(*seq);
        }
    }
    assert_eq!(first_seen, range.collect::<Vec<_>>(), "first arrivals out of order: {seqs:?}");
}

// ---------------------------------------------------------------- agent

fn unique() -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    format!("{}-{}-{nanos}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed))
}

pub(crate) fn vehicle() -> String {
    format!("uav-{}", unique())
}

pub(crate) fn config(url: &str, vehicle: &str, queue_dir: &Path) -> MqttConfig {
    let mut config = MqttConfig::new(url, vehicle, queue_dir);
    config.keep_alive = Duration::from_secs(1);
    config.telemetry_min_interval = Duration::from_millis(200);
    config
}

async fn wait_for(what: &str, timeout: Duration, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !condition() {
        assert!(Instant::now() < deadline, "timed out after {timeout:?} waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

pub(crate) async fn wait_status(mqtt: &Mqtt, what: &str, condition: impl Fn(&MqttStatus) -> bool) {
    wait_for(what, Duration::from_secs(15), || condition(&mqtt.status())).await;
}

/// An agent on a runtime of its own, so a test can kill it abruptly
/// (`shutdown_background` drops its tasks mid-flight, as a crash would).
fn agent_on_own_runtime(
    config: MqttConfig,
) -> (tokio::runtime::Runtime, Mqtt, mpsc::Receiver<twinspect::mqtt::Command>) {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let (mqtt, commands) = runtime.block_on(Mqtt::start(config)).unwrap();
    (runtime, mqtt, commands)
}

// ---------------------------------------------------------------- tests

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_published_while_the_broker_is_down_are_delivered_in_order_after_it_starts() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let mut broker = Broker::spawn(free_port());
    let mut ground = Ground::connect(broker.port, &vehicle).await;
    broker.stop();

    let (mqtt, _commands) = Mqtt::start(config(&broker.url(), &vehicle, queue.path())).await.unwrap();
    for i in 0..20u64 {
        assert_eq!(mqtt.publish_event(json!({"kind": "waypoint_reached", "index": i})).unwrap(), i);
    }
    assert_eq!(mqtt.publish_result(json!({"kind": "mission_complete"})).unwrap(), 20);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let status = mqtt.status();
    assert!(!status.connected);
    assert_eq!(status.queued, 21);

    broker.start();
    let seqs = ground.event_seqs(&vehicle, 0..20, Duration::from_secs(10)).await;
    assert_complete_and_ordered(&seqs, 0..20);
    let result = ground.next_on(&vehicle, "result", Duration::from_secs(5)).await;
    assert_eq!(result.payload["seq"], 20);
    assert_eq!(result.payload["kind"], "mission_complete");
    wait_status(&mqtt, "the outbox to drain", |s| s.queued == 0 && s.delivered == 21).await;
    let status = mqtt.shutdown(Duration::from_secs(2)).await;
    assert_eq!(status.queued, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_event_arrives_in_order_across_a_broker_restart_mid_stream() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let mut broker = Broker::spawn(free_port());
    let mut ground = Ground::connect(broker.port, &vehicle).await;
    let (mqtt, _commands) = Mqtt::start(config(&broker.url(), &vehicle, queue.path())).await.unwrap();
    wait_status(&mqtt, "the agent to connect", |s| s.connected).await;

    let publisher = {
        let mqtt = mqtt.clone();
        tokio::spawn(async move {
            for i in 0..200u64 {
                assert_eq!(mqtt.publish_event(json!({"kind": "sample", "i": i})).unwrap(), i);
                tokio::time::sleep(Duration::from_millis(8)).await;
            }
        })
    };
    wait_status(&mqtt, "some events delivered", |s| s.delivered >= 50).await;
    broker.stop();
    wait_status(&mqtt, "the agent to notice the outage", |s| !s.connected).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let queued_during_outage = mqtt.status().queued;
    broker.start();
    publisher.await.unwrap();

    let seqs = ground.event_seqs(&vehicle, 0..200, Duration::from_secs(20)).await;
    assert_complete_and_ordered(&seqs, 0..200);
    assert!(queued_during_outage > 0, "the outage queued nothing; the test did not test it");
    wait_status(&mqtt, "the outbox to drain", |s| s.queued == 0).await;
    mqtt.shutdown(Duration::from_secs(2)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_broker_restart_the_agent_announces_itself_and_takes_commands_again() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let mut broker = Broker::spawn(free_port());
    let mut ground = Ground::connect(broker.port, &vehicle).await;
    let mut agent_config = config(&broker.url(), &vehicle, queue.path());
    agent_config.command_key = Some(KEY.to_vec());
    let (mqtt, mut commands) = Mqtt::start(agent_config).await.unwrap();
    ground.next_on(&vehicle, "state", Duration::from_secs(10)).await;
    broker.stop();
    wait_status(&mqtt, "the agent to notice the outage", |s| !s.connected).await;
    broker.start();
    // The broker publishes the agent's last will (offline) for the
    // connection its restart cut; then the agent, back, re-asserts its state
    // (live, not the retained copy a resubscription replays).
    let mut saw_will = false;
    loop {
        let state = ground.next_on(&vehicle, "state", Duration::from_secs(20)).await;
        saw_will |= state.payload["phase"] == "offline";
        if !state.retain && state.payload["phase"] != "offline" {
            break;
        }
    }
    assert!(saw_will, "the restart cut the agent's connection: its last will should have said offline");
    let now_us =
        u64::try_from(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_micros()).unwrap();
    ground
        .publish(format!("twinspect/{vehicle}/cmd"), sign_command(KEY, "pause", now_us, "after-restart", Value::Null))
        .await;
    let command = tokio::time::timeout(Duration::from_secs(10), commands.recv())
        .await
        .expect("the command sent after the restart never reached the agent")
        .unwrap();
    assert_eq!((command.command, command.nonce.as_str()), (OperatorCommand::Pause, "after-restart"));
    mqtt.shutdown(Duration::from_secs(2)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_agent_delivers_the_unacknowledged_rest_and_loses_none() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let mut broker = Broker::spawn(free_port());
    let mut ground = Ground::connect(broker.port, &vehicle).await;

    // The first agent delivers 0..10, then queues 10..30 while the broker
    // is down, and dies without a shutdown.
    let first_config = config(&broker.url(), &vehicle, queue.path());
    let (runtime, first, _commands) =
        tokio::task::spawn_blocking(move || agent_on_own_runtime(first_config)).await.unwrap();
    for i in 0..10 {
        first.publish_event(json!({"i": i})).unwrap();
    }
    assert_complete_and_ordered(&ground.event_seqs(&vehicle, 0..10, Duration::from_secs(10)).await, 0..10);
    broker.stop();
    for i in 10..30 {
        first.publish_event(json!({"i": i})).unwrap();
    }
    runtime.shutdown_background();
    drop(first);

    broker.start();
    let (second, _commands) = Mqtt::start(config(&broker.url(), &vehicle, queue.path())).await.unwrap();
    assert!(second.status().queued >= 20, "{:?}", second.status());
    assert_eq!(second.publish_event(json!({"i": 30})).unwrap(), 30, "seq continues across the restart");
    let seqs = ground.event_seqs(&vehicle, 10..31, Duration::from_secs(10)).await;
    assert_complete_and_ordered(&seqs, 10..31);
    wait_status(&second, "the outbox to drain", |s| s.queued == 0).await;
    second.shutdown(Duration::from_secs(2)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_signed_command_is_accepted_and_forged_stale_or_replayed_ones_are_rejected_with_reasons() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let broker = Broker::any();
    let mut ground = Ground::connect(broker.port, &vehicle).await;
    let mut agent_config = config(&broker.url(), &vehicle, queue.path());
    agent_config.command_key = Some(KEY.to_vec());
    let (mqtt, mut commands) = Mqtt::start(agent_config).await.unwrap();
    // The agent subscribes before it publishes its state, so once the state
    // is seen its subscription is in place.
    ground.next_on(&vehicle, "state", Duration::from_secs(10)).await;

    let now_us =
        u64::try_from(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_micros()).unwrap();
    let cmd = format!("twinspect/{vehicle}/cmd");
    let valid = sign_command(KEY, "rtl", now_us, "nonce-valid-1", json!({"reason": "test"}));
    let payload =
        json!({"schema_version":1,"command":"abort","timestamp_utc_us":now_us,"nonce":"nonce-unsigned"}).to_string();
    let unsigned = json!({ "payload": payload }).to_string();
    let forged = sign_command(b"not the operator's key", "abort", now_us, "nonce-forged-1", Value::Null);
    let stale = sign_command(KEY, "pause", now_us - 120_000_000, "nonce-stale-1", Value::Null);
    for envelope in [&valid, &unsigned, &forged, &stale, &valid] {
        ground.publish(cmd.clone(), envelope.clone()).await;
    }

    let mut acks = Vec::new();
    for _ in 0..5 {
        let ack = ground.next_on(&vehicle, "cmd/ack", Duration::from_secs(5)).await.payload;
        assert_eq!(ack["schema_version"], 1);
        acks.push((
            ack["nonce"].as_str().unwrap_or("").to_owned(),
            ack["accepted"].as_bool().unwrap(),
            ack["reason"].as_str().unwrap().to_owned(),
        ));
    }
    assert_eq!((acks[0].0.as_str(), acks[0].1), ("nonce-valid-1", true));
    assert_eq!((acks[1].0.as_str(), acks[1].1), ("nonce-unsigned", false));
    assert!(acks[1].2.contains("hmac_sha256"), "{acks:?}");
    assert_eq!((acks[2].0.as_str(), acks[2].1, acks[2].2.as_str()), ("nonce-forged-1", false, "bad hmac_sha256"));
    assert_eq!((acks[3].0.as_str(), acks[3].1), ("nonce-stale-1", false));
    assert!(acks[3].2.starts_with("stale"), "{acks:?}");
    assert_eq!((acks[4].0.as_str(), acks[4].1, acks[4].2.as_str()), ("nonce-valid-1", false, "replayed nonce"));

    let command = commands.recv().await.unwrap();
    assert_eq!(command.command, OperatorCommand::Rtl);
    assert_eq!(command.nonce, "nonce-valid-1");
    assert_eq!(command.args, json!({"reason": "test"}));
    assert!(commands.try_recv().is_err(), "rejected commands must never reach the receiver");
    let status = mqtt.status();
    assert_eq!((status.commands_accepted, status.commands_rejected), (1, 4));

    // The caller reports what it did with the command.
    mqtt.ack_command("nonce-valid-1", true, "returning to launch");
    let ack = ground.next_on(&vehicle, "cmd/ack", Duration::from_secs(5)).await.payload;
    assert_eq!((ack["nonce"].as_str(), ack["stage"].as_str()), (Some("nonce-valid-1"), Some("execution")));
    mqtt.shutdown(Duration::from_secs(1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_command_key_every_command_is_rejected() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let broker = Broker::any();
    let mut ground = Ground::connect(broker.port, &vehicle).await;
    let (mqtt, mut commands) = Mqtt::start(config(&broker.url(), &vehicle, queue.path())).await.unwrap();
    ground.next_on(&vehicle, "state", Duration::from_secs(10)).await;
    let now_us =
        u64::try_from(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_micros()).unwrap();
    ground
        .publish(format!("twinspect/{vehicle}/cmd"), sign_command(KEY, "abort", now_us, "nonce-nokey-1", Value::Null))
        .await;
    let ack = ground.next_on(&vehicle, "cmd/ack", Duration::from_secs(5)).await.payload;
    assert_eq!(ack["accepted"], false);
    assert_eq!(ack["reason"], "no command key configured");
    assert!(commands.try_recv().is_err());
    mqtt.shutdown(Duration::from_secs(1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_last_will_marks_the_agent_offline_when_it_dies() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let broker = Broker::any();
    let mut ground = Ground::connect(broker.port, &vehicle).await;
    let agent_config = config(&broker.url(), &vehicle, queue.path());
    let (runtime, mqtt, _commands) =
        tokio::task::spawn_blocking(move || agent_on_own_runtime(agent_config)).await.unwrap();
    mqtt.publish_state(json!({"phase": "mission"}));
    loop {
        let state = ground.next_on(&vehicle, "state", Duration::from_secs(10)).await.payload;
        if state["phase"] == "mission" {
            assert_eq!(state["schema_version"], 1);
            break;
        }
    }
    // A crash: the agent's tasks vanish with its socket, no DISCONNECT.
    runtime.shutdown_background();
    let will = ground.next_on(&vehicle, "state", Duration::from_secs(5)).await;
    assert_eq!(will.payload["phase"], "offline");
    assert_eq!(will.payload["schema_version"], 1);
    assert_eq!(will.payload["vehicle_id"], vehicle.as_str());
    drop(mqtt);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telemetry_never_blocks_and_the_ground_gets_the_rate_limited_latest_value() {
    // No broker at all: 100 000 samples, all but the waiting one dropped.
    let queue = tempfile::tempdir().unwrap();
    let nowhere = format!("mqtt://127.0.0.1:{}", free_port());
    let (mqtt, _commands) = Mqtt::start(config(&nowhere, &vehicle(), queue.path())).await.unwrap();
    for i in 0..100_000u64 {
        mqtt.publish_telemetry(json!({"i": i}));
    }
    assert_eq!(mqtt.status().telemetry_dropped, 99_999);
    mqtt.shutdown(Duration::from_millis(100)).await;

    // With a broker: samples at ~500 Hz for a second, sent at most every 200 ms.
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let broker = Broker::any();
    let mut ground = Ground::connect(broker.port, &vehicle).await;
    let (mqtt, _commands) = Mqtt::start(config(&broker.url(), &vehicle, queue.path())).await.unwrap();
    wait_status(&mqtt, "the agent to connect", |s| s.connected).await;
    let started = Instant::now();
    let mut last = 0u64;
    while started.elapsed() < Duration::from_secs(1) {
        mqtt.publish_telemetry(json!({"i": last}));
        last += 1;
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let elapsed = started.elapsed();
    let final_i = last - 1;
    let mut received = Vec::new();
    loop {
        let sample = ground.next_on(&vehicle, "telemetry", Duration::from_secs(3)).await.payload;
        assert_eq!(sample["schema_version"], 1);
        received.push(sample["i"].as_u64().unwrap());
        if received.last() == Some(&final_i) {
            break;
        }
    }
    let limit = elapsed.as_millis() as usize / 200 + 3;
    assert!(received.len() <= limit, "{} samples in {elapsed:?}: {received:?}", received.len());
    assert!(received.windows(2).all(|w| w[1] > w[0]), "{received:?}");
    assert!(mqtt.status().telemetry_dropped >= final_i + 1 - received.len() as u64);
    mqtt.shutdown(Duration::from_secs(1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_state_is_retained_for_a_subscriber_that_connects_later() {
    let vehicle = vehicle();
    let queue = tempfile::tempdir().unwrap();
    let broker = Broker::any();
    let mut first = Ground::connect(broker.port, &vehicle).await;
    let (mqtt, _commands) = Mqtt::start(config(&broker.url(), &vehicle, queue.path())).await.unwrap();
    mqtt.publish_state(json!({"phase": "survey", "battery_pct": 71}));
    loop {
        if first.next_on(&vehicle, "state", Duration::from_secs(10)).await.payload["phase"] == "survey" {
            break;
        }
    }
    let mut later = Ground::connect(broker.port, &vehicle).await;
    let state = later.next_on(&vehicle, "state", Duration::from_secs(5)).await;
    assert!(state.retain, "a late subscriber gets the retained state");
    assert_eq!(state.payload["phase"], "survey");
    assert_eq!(state.payload["battery_pct"], 71);

    // A graceful shutdown leaves a retained final state saying so.
    mqtt.shutdown(Duration::from_secs(2)).await;
    let mut after = Ground::connect(broker.port, &vehicle).await;
    let state = after.next_on(&vehicle, "state", Duration::from_secs(5)).await;
    assert_eq!(
        (state.payload["phase"].as_str(), state.payload["reason"].as_str()),
        (Some("offline"), Some("shutdown"))
    );
}
