//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>):
//! the secret key, signing our outgoing frames and checking incoming ones.
//!
//! The cryptography (SHA-256 over key, frame and 48-bit timestamp, replay
//! protection per link id, system and component) is the `mavlink` crate's
//! `SigningData`; this file loads the key and applies the policy.
//!
//! Key files: 32 raw bytes, or 64 hexadecimal digits on one line, or any
//! other one-line text, taken as a passphrase and hashed with SHA-256 —
//! what MAVProxy's `signing setup PASSPHRASE` and QGroundControl do, so the
//! same passphrase gives the same key on the ground and on the drone.

use std::path::{Path, PathBuf};

use mavlink::{MAVLinkV2MessageRaw, SigningConfig, SigningData};
use sha2::{Digest, Sha256};

use super::frame::{V2_INCOMPAT_SIGNED, V2_MAGIC};

/// Errors of loading a signing key.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    /// The key file could not be read.
    #[error("cannot read signing key {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The key file holds nothing usable.
    #[error("signing key {path}: expected 32 raw bytes, 64 hex digits or a one-line passphrase, found {found}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What was found.
        found: String,
    },
}

/// A 32-byte MAVLink signing secret.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the secret.
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// The key of a passphrase: SHA-256 of its UTF-8 bytes (MAVProxy's rule).
    pub fn from_passphrase(passphrase: &str) -> Self {
        Self(Sha256::digest(passphrase.as_bytes()).into())
    }

    /// Reads a key file (see the module doc for the accepted forms).
    pub fn read(path: &Path) -> Result<Self, SigningError> {
        let bytes = std::fs::read(path).map_err(|source| SigningError::Read { path: path.to_path_buf(), source })?;
        let malformed = |found: String| SigningError::Malformed { path: path.to_path_buf(), found };
        if let Ok(raw) = <[u8; 32]>::try_from(bytes.as_slice())
            && std::str::from_utf8(&raw).is_err()
        {
            return Ok(Self(raw));
        }
        let text = std::str::from_utf8(&bytes).map_err(|_| malformed(format!("{} bytes of binary", bytes.len())))?;
        let line = text.trim();
        if line.is_empty() || line.lines().count() > 1 {
            return Err(malformed(format!("{} line(s) of text", line.lines().count())));
        }
        if line.len() == 64
            && let Some(key) = parse_hex(line)
        {
            return Ok(Self(key));
        }
        Ok(Self::from_passphrase(line))
    }
}

fn parse_hex(text: &str) -> Option<[u8; 32]> {
    let mut key = [0u8; 32];
    for (i, byte) in key.iter_mut().enumerate() {
        *byte = u8::from_str_radix(text.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(key)
}

/// How the link signs and what it accepts.
#[derive(Debug, Clone)]
pub struct SigningPolicy {
    /// The shared secret.
    pub key: SigningKey,
    /// Our link id in the signature (one per physical link).
    pub link_id: u8,
    /// Reject unsigned (and MAVLink 1) frames. When false, unsigned frames
    /// are accepted and signed ones are still verified.
    pub require_signed: bool,
}

/// The per-connection signing state.
pub struct Signer {
    data: SigningData,
    require_signed: bool,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signer").field("require_signed", &self.require_signed).finish_non_exhaustive()
    }
}

impl Signer {
    /// Signing state for one connection.
    pub fn new(policy: &SigningPolicy) -> Self {
        let config = SigningConfig::new(policy.key.0, policy.link_id, true, !policy.require_signed);
        Self { data: SigningData::from_config(config), require_signed: policy.require_signed }
    }

    /// The crate's signing data, for `mavlink::write_v2_msg_signed`.
    pub fn data(&self) -> &SigningData {
        &self.data
    }

    /// Whether a received frame passes the policy: a signed frame must carry
    /// a valid, fresh signature; an unsigned one passes unless signing is
    /// required.
    pub fn accepts(&self, frame: &[u8]) -> bool {
        let signed = frame.first() == Some(&V2_MAGIC) && frame.get(2).is_some_and(|f| f & V2_INCOMPAT_SIGNED != 0);
        if !signed {
            return !self.require_signed;
        }
        let mut bytes = [0u8; mavlink::consts::MAX_FRAME_SIZE];
        let Some(slot) = bytes.get_mut(..frame.len()) else {
            return false;
        };
        slot.copy_from_slice(frame);
        self.data.verify_signature(&MAVLinkV2MessageRaw::from_bytes_unparsed(bytes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_passphrase_file_gives_the_sha256_of_the_passphrase() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("key");
        std::fs::write(&path, "inspection-crew-7\n").unwrap();
        let key = SigningKey::read(&path).unwrap();
        assert_eq!(key, SigningKey::from_passphrase("inspection-crew-7"));
        assert_eq!(key.0[..4], Sha256::digest(b"inspection-crew-7")[..4]);
    }

    #[test]
    fn hex_and_raw_key_files_give_the_same_key() {
        let dir = tempfile::tempdir().unwrap();
        let raw: [u8; 32] = std::array::from_fn(|i| 0x80 + i as u8);
        let hex: String = raw.iter().map(|b| format!("{b:02x}")).collect();
        std::fs::write(dir.path().join("raw"), raw).unwrap();
        std::fs::write(dir.path().join("hex"), &hex).unwrap();
        assert_eq!(SigningKey::read(&dir.path().join("raw")).unwrap().0, raw);
        assert_eq!(SigningKey::read(&dir.path().join("hex")).unwrap().0, raw);
    }

    #[test]
    fn an_empty_key_file_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.key");
        std::fs::write(&path, "").unwrap();
        let err = SigningKey::read(&path).unwrap_err().to_string();
        assert!(err.contains("empty.key"), "{err}");
    }

    #[test]
    fn the_key_is_never_printed() {
        assert_eq!(format!("{:?}", SigningKey([7; 32])), "SigningKey(..)");
    }
}
