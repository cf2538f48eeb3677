//! The agent's MQTT link over TLS with a user name and password, against a
//! Mosquitto of the test's own: a TLS listener that requires a password
//! (certificates made here with rcgen, the password file with
//! `mosquitto_passwd`) beside a plain one for the ground station. The
//! agent delivers through the TLS listener; a wrong password, or a broker
//! certificate from a CA the agent was not given, never connects.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair, SanType};
use serde_json::json;
use twinspect::mqtt::Mqtt;

use crate::mqtt::{Broker, Ground, config, free_port, mosquitto_binary, vehicle, wait_status};

const USER: &str = "inspector";
const PASSWORD: &str = "rotor-blade-7";

/// A CA, and a server certificate it signed for localhost and 127.0.0.1;
/// files `{name}-ca.pem`, `{name}-server.pem`, `{name}-server.key` in `dir`.
fn make_certificates(dir: &Path, name: &str) {
    let ca_key = KeyPair::generate().unwrap();
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.distinguished_name.push(DnType::CommonName, format!("twinspect test CA {name}"));
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let server_key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(vec!["localhost".to_string()]).unwrap();
    params.subject_alt_names.push(SanType::IpAddress("127.0.0.1".parse().unwrap()));
    let server = params.signed_by(&server_key, &ca, &ca_key).unwrap();
    std::fs::write(dir.join(format!("{name}-ca.pem")), ca.pem()).unwrap();
    std::fs::write(dir.join(format!("{name}-server.pem")), server.pem()).unwrap();
    std::fs::write(dir.join(format!("{name}-server.key")), server_key.serialize_pem()).unwrap();
}

fn write_password_file(path: &Path) {
    let binary = mosquitto_binary()
        .and_then(|m| m.parent().map(|dir| dir.join("mosquitto_passwd")))
        .filter(|p| p.exists())
        .or_else(|| {
            ["/usr/bin/mosquitto_passwd", "/usr/sbin/mosquitto_passwd"]
                .into_iter()
                .map(PathBuf::from)
                .find(|p| p.exists())
        })
        .expect("this test needs mosquitto_passwd (Debian's mosquitto package installs it)");
    let status = Command::new(binary).args(["-b", "-c"]).arg(path).args([USER, PASSWORD]).status().unwrap();
    assert!(status.success(), "mosquitto_passwd failed: {status}");
}

/// The broker: plain anonymous listener on `plain`, TLS with password on `tls`.
fn tls_broker(plain: u16, tls: u16) -> (Broker, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    make_certificates(dir.path(), "good");
    make_certificates(dir.path(), "other");
    write_password_file(&dir.path().join("passwd"));
    let d = dir.path().display().to_string();
    let tail = format!(
        "listener {tls} 127.0.0.1\nallow_anonymous false\npassword_file {d}/passwd\n\
         cafile {d}/good-ca.pem\ncertfile {d}/good-server.pem\nkeyfile {d}/good-server.key\n"
    );
    let path = dir.path().to_path_buf();
    (Broker::spawn_with(plain, dir, ("per_listener_settings true\n".to_string(), tail)), path)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_mqtts_with_a_password_the_agent_delivers_and_a_wrong_password_or_an_unknown_ca_never_connects() {
    let (plain, tls) = (free_port(), free_port());
    let (broker, dir) = tls_broker(plain, tls);
    let id = vehicle();
    let mut ground = Ground::connect(broker.port, &id).await;

    // Right password, the broker's CA: connects and delivers.
    let queue = tempfile::tempdir().unwrap();
    let mut good = config(&format!("mqtts://{USER}:{PASSWORD}@127.0.0.1:{tls}"), &id, queue.path());
    good.ca_file = Some(dir.join("good-ca.pem"));
    let (mqtt, _commands) = Mqtt::start(good).await.unwrap();
    wait_status(&mqtt, "the agent to connect over TLS", |s| s.connected).await;
    let seq = mqtt.publish_event(json!({"kind": "sample", "note": "over tls"})).unwrap();
    let event = ground.next_on(&id, "events", Duration::from_secs(10)).await;
    assert_eq!((event.payload["seq"].as_u64(), event.payload["note"].as_str()), (Some(seq), Some("over tls")));
    mqtt.shutdown(Duration::from_secs(2)).await;

    // A wrong password, and a CA that did not sign the broker's certificate.
    let cases = [
        ("a wrong password", format!("mqtts://{USER}:not-it@127.0.0.1:{tls}"), "good-ca.pem"),
        ("an unknown CA", format!("mqtts://{USER}:{PASSWORD}@127.0.0.1:{tls}"), "other-ca.pem"),
    ];
    for (what, url, ca) in cases {
        let queue = tempfile::tempdir().unwrap();
        let mut agent_config = config(&url, &vehicle(), queue.path());
        agent_config.ca_file = Some(dir.join(ca));
        let (mqtt, _commands) = Mqtt::start(agent_config).await.unwrap();
        tokio::time::sleep(Duration::from_secs(3)).await;
        assert!(!mqtt.status().connected, "connected with {what}");
        mqtt.shutdown(Duration::from_millis(200)).await;
    }
}
