//! Operator-command authentication: the signed envelope on `cmd`, its
//! verification (HMAC-SHA256, staleness, replay) and the signing half for
//! ground tools and tests.
//!
//! Pure: no clock (time is a parameter of [`CommandVerifier::verify`]), no
//! sockets; only [`load_command_key`] reads a file.
//!
//! Envelope: `{"payload": "<JSON text>", "hmac_sha256": "<64 hex digits>"}`,
//! the MAC taken over the payload's bytes exactly as sent (so no JSON
//! canonicalisation is needed). Payload:
//! `{"schema_version":1, "command":"pause"|"resume"|"rtl"|"abort"|"status",
//! "timestamp_utc_us":u64, "nonce":"<8..64 chars>", "args":{...}}`.
//!
//! Order of checks: the envelope, then the MAC, and only then the payload's
//! fields, so nothing an unauthenticated sender wrote is trusted (its nonce
//! is only echoed in the rejection's ack).

use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::time::Duration;

use hmac::{Hmac, Mac};
use serde_json::Value;
use sha2::Sha256;

type HmacSha256 = Hmac<Sha256>;

/// The payload schema this module reads and writes.
pub const SCHEMA_VERSION: u64 = 1;
/// Shortest accepted nonce, in characters.
pub const NONCE_MIN_CHARS: usize = 8;
/// Longest accepted nonce, in characters.
pub const NONCE_MAX_CHARS: usize = 64;
/// At most this many nonces are remembered; an authenticated sender that
/// outruns it within one staleness window is refused rather than letting
/// memory grow (see [`RejectReason::ReplayCacheFull`]).
pub const NONCE_CACHE_CAPACITY: usize = 4096;

/// What an operator may ask of the agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OperatorCommand {
    /// Hold position and suspend the mission.
    Pause,
    /// Continue a paused mission.
    Resume,
    /// Return to launch.
    Rtl,
    /// Abort the mission (the supervisor decides how: land or RTL).
    Abort,
    /// Report state now.
    Status,
}

impl OperatorCommand {
    /// The wire name (`"pause"`, `"resume"`, `"rtl"`, `"abort"`, `"status"`).
    pub fn as_str(self) -> &'static str {
        match self {
            OperatorCommand::Pause => "pause",
            OperatorCommand::Resume => "resume",
            OperatorCommand::Rtl => "rtl",
            OperatorCommand::Abort => "abort",
            OperatorCommand::Status => "status",
        }
    }

    /// Parses a wire name; `None` for anything else.
    pub fn from_wire(name: &str) -> Option<Self> {
        match name {
            "pause" => Some(OperatorCommand::Pause),
            "resume" => Some(OperatorCommand::Resume),
            "rtl" => Some(OperatorCommand::Rtl),
            "abort" => Some(OperatorCommand::Abort),
            "status" => Some(OperatorCommand::Status),
            _ => None,
        }
    }
}

/// An authenticated operator command.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// What to do.
    pub command: OperatorCommand,
    /// The sender's nonce; echo it in the `cmd/ack`.
    pub nonce: String,
    /// Command arguments (`null` when absent).
    pub args: Value,
}

/// Why a command was refused; `Display` is the ack's `reason`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RejectReason {
    /// Commands cannot be authenticated, so none is accepted.
    #[error("no command key configured")]
    NoKey,
    /// The envelope or payload is not what the schema says.
    #[error("malformed command: {field}: {expected}")]
    Malformed {
        /// The field at fault (`envelope`, `payload`, `hmac_sha256`, `nonce`, ...).
        field: &'static str,
        /// What was expected there.
        expected: &'static str,
    },
    /// The MAC does not match the payload under our key.
    #[error("bad hmac_sha256")]
    BadMac,
    /// The payload's `schema_version` is not ours.
    #[error("unsupported schema_version {0} (expected 1)")]
    SchemaVersion(u64),
    /// The `command` is not one we know.
    #[error("unknown command {0:?}")]
    UnknownCommand(String),
    /// `timestamp_utc_us` is too far from our clock.
    #[error("stale command: timestamp is {age_ms} ms from now (limit {max_age_ms} ms)")]
    Stale {
        /// |now − timestamp| in milliseconds.
        age_ms: u64,
        /// The configured limit in milliseconds.
        max_age_ms: u64,
    },
    /// The nonce was seen within the staleness window.
    #[error("replayed nonce")]
    Replayed,
    /// Too many live nonces to remember another.
    #[error("too many commands within the staleness window")]
    ReplayCacheFull,
}

/// A refused command: the reason, and the nonce to echo if one could be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejection {
    /// The payload's nonce, if readable (untrusted when the MAC failed).
    pub nonce: Option<String>,
    /// Why.
    pub reason: RejectReason,
}

/// Checks envelopes: MAC, schema, staleness and replay. Remembers the nonces
/// of accepted commands until they could no longer pass the staleness check.
#[derive(Debug)]
pub struct CommandVerifier {
    key: Option<Vec<u8>>,
    max_age_us: u64,
    /// Nonce → the time after which it is stale and may be forgotten.
    seen: HashMap<String, u64>,
    /// The same, in insertion order, for eviction.
    order: VecDeque<(u64, String)>,
}

impl CommandVerifier {
    /// A verifier with `key` (`None`: every command is refused) accepting
    /// timestamps within `max_age` of the caller's clock, either side.
    pub fn new(key: Option<Vec<u8>>, max_age: Duration) -> Self {
        CommandVerifier {
            key,
            max_age_us: u64::try_from(max_age.as_micros()).unwrap_or(u64::MAX),
            seen: HashMap::new(),
            order: VecDeque::new(),
        }
    }

    /// How many nonces are remembered now.
    pub fn remembered_nonces(&self) -> usize {
        self.seen.len()
    }

    /// Verifies one `cmd` message received at `now_utc_us`.
    pub fn verify(&mut self, envelope: &[u8], now_utc_us: u64) -> Result<Command, Rejection> {
        let envelope: Value = serde_json::from_slice(envelope)
            .map_err(|_| Rejection { nonce: None, reason: malformed("envelope", "a JSON object") })?;
        let payload_text = envelope.get("payload").and_then(Value::as_str).ok_or(Rejection {
            nonce: None,
            reason: malformed("payload", "a string holding the payload's JSON text"),
        })?;
        // Only for the ack: nothing in it is trusted before the MAC passes.
        let payload: Option<Value> = serde_json::from_str(payload_text).ok();
        let nonce = payload
            .as_ref()
            .and_then(|p| p.get("nonce"))
            .and_then(Value::as_str)
            .filter(|n| n.chars().count() <= NONCE_MAX_CHARS)
            .map(str::to_owned);
        let reject = |reason| Rejection { nonce: nonce.clone(), reason };

        let Some(key) = &self.key else {
            return Err(reject(RejectReason::NoKey));
        };
        let mac_hex = envelope
            .get("hmac_sha256")
            .and_then(Value::as_str)
            .ok_or_else(|| reject(malformed("hmac_sha256", "a string of 64 hex digits")))?;
        let mac = decode_hex(mac_hex)
            .filter(|m| m.len() == 32)
            .ok_or_else(|| reject(malformed("hmac_sha256", "a string of 64 hex digits")))?;
        let mut verifier = HmacSha256::new_from_slice(key).map_err(|_| reject(RejectReason::NoKey))?;
        verifier.update(payload_text.as_bytes());
        // Constant time: a timing side channel must not reveal the MAC.
        verifier.verify_slice(&mac).map_err(|_| reject(RejectReason::BadMac))?;

        let payload =
            payload.filter(Value::is_object).ok_or_else(|| reject(malformed("payload", "JSON text of an object")))?;
        let schema_version = payload
            .get("schema_version")
            .and_then(Value::as_u64)
            .ok_or_else(|| reject(malformed("schema_version", "an unsigned integer")))?;
        if schema_version != SCHEMA_VERSION {
            return Err(reject(RejectReason::SchemaVersion(schema_version)));
        }
        let command_name =
            payload.get("command").and_then(Value::as_str).ok_or_else(|| reject(malformed("command", "a string")))?;
        let command = OperatorCommand::from_wire(command_name)
            .ok_or_else(|| reject(RejectReason::UnknownCommand(command_name.to_owned())))?;
        let timestamp_utc_us = payload
            .get("timestamp_utc_us")
            .and_then(Value::as_u64)
            .ok_or_else(|| reject(malformed("timestamp_utc_us", "an unsigned integer (µs since 1970)")))?;
        let nonce = payload
            .get("nonce")
            .and_then(Value::as_str)
            .filter(|n| (NONCE_MIN_CHARS..=NONCE_MAX_CHARS).contains(&n.chars().count()))
            .ok_or_else(|| reject(malformed("nonce", "a string of 8 to 64 characters")))?
            .to_owned();
        let args = payload.get("args").cloned().unwrap_or(Value::Null);

        let age_us = now_utc_us.abs_diff(timestamp_utc_us);
        if age_us > self.max_age_us {
            return Err(reject(RejectReason::Stale { age_ms: age_us / 1000, max_age_ms: self.max_age_us / 1000 }));
        }

        self.forget_stale(now_utc_us);
        if self.seen.contains_key(&nonce) {
            return Err(reject(RejectReason::Replayed));
        }
        if self.seen.len() >= NONCE_CACHE_CAPACITY {
            return Err(reject(RejectReason::ReplayCacheFull));
        }
        // The nonce could pass the staleness check until timestamp + max age.
        let forget_after_us = timestamp_utc_us.saturating_add(self.max_age_us);
        self.seen.insert(nonce.clone(), forget_after_us);
        self.order.push_back((forget_after_us, nonce.clone()));
        Ok(Command { command, nonce, args })
    }

    fn forget_stale(&mut self, now_utc_us: u64) {
        // Entries are not strictly ordered by expiry (timestamps may be in the
        // future by up to max age), so scan rather than pop only the front;
        // the set is small and bounded.
        if self.order.iter().any(|(expiry, _)| *expiry < now_utc_us) {
            let seen = &mut self.seen;
            self.order.retain(|(expiry, nonce)| {
                let keep = *expiry >= now_utc_us;
                if !keep {
                    seen.remove(nonce);
                }
                keep
            });
        }
    }
}

fn malformed(field: &'static str, expected: &'static str) -> RejectReason {
    RejectReason::Malformed { field, expected }
}

/// The signed envelope (JSON text) for `command`; what a ground tool sends
/// on `twinspect/{vehicle_id}/cmd`.
pub fn sign_command(key: &[u8], command: &str, timestamp_utc_us: u64, nonce: &str, args: Value) -> String {
    let payload = serde_json::json!({
        "schema_version": SCHEMA_VERSION,
        "command": command,
        "timestamp_utc_us": timestamp_utc_us,
        "nonce": nonce,
        "args": args,
    })
    .to_string();
    let mac_hex = hmac_sha256_hex(key, payload.as_bytes());
    serde_json::json!({ "payload": payload, "hmac_sha256": mac_hex }).to_string()
}

fn hmac_sha256_hex(key: &[u8], bytes: &[u8]) -> String {
    // HMAC accepts keys of any length, so this cannot fail; an empty MAC
    // (never verifying) is the harmless fallback.
    match HmacSha256::new_from_slice(key) {
        Ok(mut mac) => {
            mac.update(bytes);
            encode_hex(&mac.finalize().into_bytes())
        }
        Err(_) => String::new(),
    }
}

/// Why a command key file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be read.
    #[error("cannot read command key {path}")]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is neither 64 hex digits nor 32 raw bytes.
    #[error("command key {path}: expected 64 hex digits or 32 raw bytes, found {len} bytes")]
    Format {
        /// The file.
        path: std::path::PathBuf,
        /// Its length in bytes.
        len: usize,
    },
}

/// Reads a command key: a file of 64 hex digits (surrounding whitespace
/// allowed) or of exactly 32 raw bytes, like MAVLink signing keys.
pub fn load_command_key(path: &Path) -> Result<Vec<u8>, KeyError> {
    let bytes = std::fs::read(path).map_err(|source| KeyError::Read { path: path.to_path_buf(), source })?;
    if let Some(key) =
        std::str::from_utf8(&bytes).ok().map(str::trim).filter(|text| text.len() == 64).and_then(decode_hex)
    {
        return Ok(key);
    }
    if bytes.len() == 32 {
        return Ok(bytes);
    }
    Err(KeyError::Format { path: path.to_path_buf(), len: bytes.len() })
}

/// Lower-case hex of `bytes`.
pub fn encode_hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut text = String::with_capacity(bytes.len() * 2);
    for byte in bytes {
        text.push(char::from(DIGITS[usize::from(byte >> 4)]));
        text.push(char::from(DIGITS[usize::from(byte & 0x0f)]));
    }
    text
}

/// Bytes of a hex string (either case); `None` if it is not hex.
pub fn decode_hex(text: &str) -> Option<Vec<u8>> {
    let digits = text.as_bytes();
    if !digits.len().is_multiple_of(2) {
        return None;
    }
    let value = |digit: u8| char::from(digit).to_digit(16).and_then(|d| u8::try_from(d).ok());
    digits.chunks_exact(2).map(|pair| Some(value(pair[0])? << 4 | value(pair[1])?)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    const KEY: &[u8] = b"0123456789abcdef0123456789abcdef";
    const NOW_US: u64 = 1_700_000_000_000_000;
    const MAX_AGE: Duration = Duration::from_secs(30);

    fn verifier() -> CommandVerifier {
        CommandVerifier::new(Some(KEY.to_vec()), MAX_AGE)
    }

    #[test]
    fn a_correctly_signed_command_is_accepted() {
        let envelope = sign_command(KEY, "rtl", NOW_US, "nonce-0001", json!({"why": "wind"}));
        let command = verifier().verify(envelope.as_bytes(), NOW_US + 1_000_000).unwrap();
        assert_eq!(command.command, OperatorCommand::Rtl);
        assert_eq!(command.nonce, "nonce-0001");
        assert_eq!(command.args, json!({"why": "wind"}));
    }

    #[test]
    fn every_command_name_round_trips() {
        for command in [
            OperatorCommand::Pause,
            OperatorCommand::Resume,
            OperatorCommand::Rtl,
            OperatorCommand::Abort,
            OperatorCommand::Status,
        ] {
            assert_eq!(OperatorCommand::from_wire(command.as_str()), Some(command));
        }
    }

    #[test]
    fn without_a_key_every_command_is_rejected() {
        let envelope = sign_command(KEY, "pause", NOW_US, "nonce-0001", Value::Null);
        let mut verifier = CommandVerifier::new(None, MAX_AGE);
        let rejection = verifier.verify(envelope.as_bytes(), NOW_US).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::NoKey);
        assert_eq!(rejection.reason.to_string(), "no command key configured");
        assert_eq!(rejection.nonce.as_deref(), Some("nonce-0001"));
    }

    #[test]
    fn a_command_signed_with_another_key_is_rejected() {
        let envelope = sign_command(b"another key", "pause", NOW_US, "nonce-0001", Value::Null);
        let rejection = verifier().verify(envelope.as_bytes(), NOW_US).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::BadMac);
    }

    #[test]
    fn a_tampered_payload_is_rejected() {
        let envelope = sign_command(KEY, "pause", NOW_US, "nonce-0001", Value::Null);
        let tampered = envelope.replace("pause", "abort");
        let rejection = verifier().verify(tampered.as_bytes(), NOW_US).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::BadMac);
    }

    #[test]
    fn an_unsigned_command_is_rejected_naming_the_missing_field() {
        let payload = json!({"schema_version":1,"command":"abort","timestamp_utc_us":NOW_US,"nonce":"nonce-0001"});
        let envelope = json!({"payload": payload.to_string()}).to_string();
        let rejection = verifier().verify(envelope.as_bytes(), NOW_US).unwrap_err();
        assert!(rejection.reason.to_string().contains("hmac_sha256"), "{}", rejection.reason);
        assert_eq!(rejection.nonce.as_deref(), Some("nonce-0001"));
    }

    #[test]
    fn bad_json_is_rejected_saying_which_field() {
        let rejection = verifier().verify(b"not json", NOW_US).unwrap_err();
        assert!(rejection.reason.to_string().contains("envelope"));
        let rejection = verifier().verify(br#"{"payload": 3}"#, NOW_US).unwrap_err();
        assert!(rejection.reason.to_string().contains("payload"));
        let signed = |payload: Value| {
            let text = payload.to_string();
            json!({"payload": text, "hmac_sha256": hmac_sha256_hex(KEY, text.as_bytes())}).to_string()
        };
        let missing_time = signed(json!({"schema_version":1,"command":"rtl","nonce":"nonce-0001"}));
        let rejection = verifier().verify(missing_time.as_bytes(), NOW_US).unwrap_err();
        assert!(rejection.reason.to_string().contains("timestamp_utc_us"));
        let short_nonce = signed(json!({"schema_version":1,"command":"rtl","timestamp_utc_us":NOW_US,"nonce":"short"}));
        let rejection = verifier().verify(short_nonce.as_bytes(), NOW_US).unwrap_err();
        assert!(rejection.reason.to_string().contains("nonce"));
        let version =
            signed(json!({"schema_version":2,"command":"rtl","timestamp_utc_us":NOW_US,"nonce":"nonce-0001"}));
        let rejection = verifier().verify(version.as_bytes(), NOW_US).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::SchemaVersion(2));
    }

    #[test]
    fn an_unknown_command_is_rejected() {
        let envelope = sign_command(KEY, "self_destruct", NOW_US, "nonce-0001", Value::Null);
        let rejection = verifier().verify(envelope.as_bytes(), NOW_US).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::UnknownCommand("self_destruct".into()));
    }

    #[test]
    fn a_stale_command_is_rejected_either_side_of_now() {
        let old = sign_command(KEY, "pause", NOW_US - 31_000_000, "nonce-0001", Value::Null);
        let rejection = verifier().verify(old.as_bytes(), NOW_US).unwrap_err();
        assert!(matches!(rejection.reason, RejectReason::Stale { .. }));
        let future = sign_command(KEY, "pause", NOW_US + 31_000_000, "nonce-0002", Value::Null);
        let rejection = verifier().verify(future.as_bytes(), NOW_US).unwrap_err();
        assert!(matches!(rejection.reason, RejectReason::Stale { .. }));
        let edge = sign_command(KEY, "pause", NOW_US - 30_000_000, "nonce-0003", Value::Null);
        assert!(verifier().verify(edge.as_bytes(), NOW_US).is_ok());
    }

    #[test]
    fn a_replayed_command_is_rejected() {
        let mut verifier = verifier();
        let envelope = sign_command(KEY, "pause", NOW_US, "nonce-0001", Value::Null);
        verifier.verify(envelope.as_bytes(), NOW_US).unwrap();
        let rejection = verifier.verify(envelope.as_bytes(), NOW_US + 10_000_000).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::Replayed);
        // The same nonce in a fresh, differently timed command is still a replay.
        let again = sign_command(KEY, "resume", NOW_US + 1, "nonce-0001", Value::Null);
        let rejection = verifier.verify(again.as_bytes(), NOW_US + 1).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::Replayed);
    }

    #[test]
    fn nonces_are_forgotten_once_they_would_be_stale() {
        let mut verifier = verifier();
        for i in 0..100u64 {
            let nonce = format!("nonce-{i:04}");
            let envelope = sign_command(KEY, "status", NOW_US + i, &nonce, Value::Null);
            verifier.verify(envelope.as_bytes(), NOW_US + i).unwrap();
        }
        assert_eq!(verifier.remembered_nonces(), 100);
        let later = NOW_US + 200_000_000;
        let envelope = sign_command(KEY, "status", later, "nonce-late", Value::Null);
        verifier.verify(envelope.as_bytes(), later).unwrap();
        assert_eq!(verifier.remembered_nonces(), 1);
    }

    #[test]
    fn the_nonce_cache_is_bounded() {
        let mut verifier = verifier();
        for i in 0..NONCE_CACHE_CAPACITY {
            let envelope = sign_command(KEY, "status", NOW_US, &format!("nonce-{i:06}"), Value::Null);
            verifier.verify(envelope.as_bytes(), NOW_US).unwrap();
        }
        let envelope = sign_command(KEY, "status", NOW_US, "nonce-overflow", Value::Null);
        let rejection = verifier.verify(envelope.as_bytes(), NOW_US).unwrap_err();
        assert_eq!(rejection.reason, RejectReason::ReplayCacheFull);
        assert_eq!(verifier.remembered_nonces(), NONCE_CACHE_CAPACITY);
    }

    #[test]
    fn a_key_file_may_be_hex_or_raw() {
        let dir = tempfile::tempdir().unwrap();
        let hex_path = dir.path().join("key.hex");
        std::fs::write(&hex_path, format!("{}\n", encode_hex(KEY))).unwrap();
        assert_eq!(load_command_key(&hex_path).unwrap(), KEY);
        let raw_path = dir.path().join("key.bin");
        std::fs::write(&raw_path, [0xffu8; 32]).unwrap();
        assert_eq!(load_command_key(&raw_path).unwrap(), vec![0xff; 32]);
        let bad_path = dir.path().join("key.bad");
        std::fs::write(&bad_path, "too short").unwrap();
        let error = load_command_key(&bad_path).unwrap_err();
        assert!(error.to_string().contains("key.bad"), "{error}");
        assert!(load_command_key(&dir.path().join("absent")).is_err());
    }

    #[test]
    fn hex_round_trips_and_rejects_non_hex() {
        assert_eq!(decode_hex(&encode_hex(&[0, 1, 0xab, 0xff])).unwrap(), vec![0, 1, 0xab, 0xff]);
        assert_eq!(decode_hex("ABcd").unwrap(), vec![0xab, 0xcd]);
        assert!(decode_hex("abc").is_none());
        assert!(decode_hex("zz").is_none());
    }
}
