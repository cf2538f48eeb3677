//! The on-disk outbox behind `events` and `result`: at-least-once, in order,
//! across broker outages and agent restarts.
//!
//! Two files in the queue folder:
//! * `outbox.jsonl` — append-only, one JSON line per message,
//!   `{"seq":N,"kind":"event"|"result","message":{...}}`, each line fsync'd
//!   before [`Outbox::append`] returns;
//! * `cursor.json` — `{"schema_version":1,"next_unacked_seq":N}`, rewritten
//!   atomically ([`crate::fs_atomic::write`]) only after the broker's PUBACK.
//!
//! On open, lines with `seq < next_unacked_seq` are delivered; the rest are
//! queued again. A crash between PUBACK and the cursor write re-sends a
//! message (a duplicate the ground removes by `seq`), never loses one. A
//! crash in the middle of an append leaves a torn last line without its
//! newline; it was never acknowledged to the caller, so it is cut off.
//!
//! Compaction: once the delivered prefix of the file reaches
//! `compact_at_bytes` (and on open, when everything is delivered), the file
//! is rewritten atomically with only the undelivered lines, so it does not
//! grow forever. The cursor is written before the rewrite, so a crash
//! between the two leaves only delivered lines behind.
//!
//! Synchronous file I/O: callers hold it briefly behind a `std` mutex (no
//! await happens while it is held).

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde_json::{Map, Value, json};

use crate::fs_atomic;

/// The outbox file's name inside the queue folder.
pub const OUTBOX_FILE: &str = "outbox.jsonl";
/// The delivery cursor's name inside the queue folder.
pub const CURSOR_FILE: &str = "cursor.json";
/// Default size of the delivered prefix that triggers compaction.
pub const DEFAULT_COMPACT_AT_BYTES: u64 = 64 * 1024;

/// Which topic a queued message goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutboxKind {
    /// `twinspect/{vehicle_id}/events`.
    Event,
    /// `twinspect/{vehicle_id}/result`.
    Result,
}

impl OutboxKind {
    fn as_str(self) -> &'static str {
        match self {
            OutboxKind::Event => "event",
            OutboxKind::Result => "result",
        }
    }
}

/// One undelivered message.
#[derive(Debug, Clone, PartialEq)]
pub struct OutboxEntry {
    /// Its sequence number (also inside `payload` as `"seq"`).
    pub seq: u64,
    /// Its topic.
    pub kind: OutboxKind,
    /// The JSON text to publish.
    pub payload: String,
    /// Bytes its line takes in the file, newline included.
    line_bytes: u64,
}

/// What went wrong with the outbox, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum OutboxError {
    /// Reading, appending or syncing a file failed.
    #[error("outbox {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A file does not hold what this module writes.
    #[error("outbox {path} line {line}: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// 1-based line (1 for the cursor file).
        line: usize,
        /// What was expected.
        reason: String,
    },
    /// An atomic rewrite (cursor or compaction) failed.
    #[error(transparent)]
    Write(#[from] fs_atomic::WriteError),
    /// The message is not a JSON object.
    #[error("an outbox message must be a JSON object")]
    NotAnObject,
}

/// The outbox: undelivered messages in memory, mirrored by the file.
#[derive(Debug)]
pub struct Outbox {
    dir: PathBuf,
    file: File,
    pending: VecDeque<OutboxEntry>,
    next_seq: u64,
    next_unacked_seq: u64,
    file_bytes: u64,
    /// Bytes of `pending`'s lines in the file.
    pending_bytes: u64,
    compact_at_bytes: u64,
}

impl Outbox {
    /// Opens (or creates) the outbox in `dir`; undelivered messages from a
    /// previous run are queued again, in order.
    pub fn open(dir: &Path, compact_at_bytes: u64) -> Result<Self, OutboxError> {
        std::fs::create_dir_all(dir).map_err(|source| OutboxError::Io { path: dir.to_path_buf(), source })?;
        let cursor_path = dir.join(CURSOR_FILE);
        let next_unacked_seq = read_cursor(&cursor_path)?;
        let path = dir.join(OUTBOX_FILE);
        let io = |source| OutboxError::Io { path: path.clone(), source };
        let mut text = String::new();
        match File::open(&path) {
            Ok(mut file) => {
                file.read_to_string(&mut text).map_err(io)?;
            }
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => {}
            Err(error) => return Err(io(error)),
        }
        // A torn last line (crash mid-append) was never reported as queued.
        let complete_len = text.rfind('\n').map_or(0, |i| i + 1);
        let torn = complete_len < text.len();
        text.truncate(complete_len);

        let mut pending = VecDeque::new();
        let mut next_seq = next_unacked_seq;
        for (index, line) in text.lines().enumerate() {
            let corrupt =
                |reason: &str| OutboxError::Corrupt { path: path.clone(), line: index + 1, reason: reason.to_owned() };
            let record: Value = serde_json::from_str(line).map_err(|_| corrupt("expected a JSON object"))?;
            let seq = record
                .get("seq")
                .and_then(Value::as_u64)
                .ok_or_else(|| corrupt("expected an unsigned integer \"seq\""))?;
            let kind = match record.get("kind").and_then(Value::as_str) {
                Some("event") => OutboxKind::Event,
                Some("result") => OutboxKind::Result,
                _ => return Err(corrupt("expected \"kind\" \"event\" or \"result\"")),
            };
            let message = record
                .get("message")
                .filter(|m| m.is_object())
                .ok_or_else(|| corrupt("expected an object \"message\""))?;
            if seq < next_seq && seq >= next_unacked_seq {
                return Err(corrupt("sequence numbers must increase"));
            }
            next_seq = next_seq.max(seq + 1);
            if seq >= next_unacked_seq {
                pending.push_back(OutboxEntry {
                    seq,
                    kind,
                    payload: message.to_string(),
                    line_bytes: line.len() as u64 + 1,
                });
            }
        }
        if torn {
            // Cut the torn line off so the next append starts a fresh line.
            crate::fs_atomic::write(&path, text.as_bytes())?;
        }
        let file = open_append(&path)?;
        let pending_bytes = pending.iter().map(|e| e.line_bytes).sum();
        let mut outbox = Outbox {
            dir: dir.to_path_buf(),
            file,
            pending,
            next_seq,
            next_unacked_seq,
            file_bytes: text.len() as u64,
            pending_bytes,
            compact_at_bytes,
        };
        if outbox.pending.is_empty() && outbox.file_bytes > 0 {
            outbox.compact()?;
        }
        Ok(outbox)
    }

    /// Appends `message` (a JSON object) and syncs it to disk; returns its
    /// `seq`, which is also written into the message (replacing any `seq`
    /// the caller put there: the ground de-duplicates by it). Inserts
    /// `"schema_version": 1` when absent.
    pub fn append(&mut self, kind: OutboxKind, message: Value) -> Result<u64, OutboxError> {
        let Value::Object(mut message) = message else {
            return Err(OutboxError::NotAnObject);
        };
        let seq = self.next_seq;
        message.entry("schema_version").or_insert(json!(1));
        message.insert("seq".into(), json!(seq));
        let mut record = Map::new();
        record.insert("seq".into(), json!(seq));
        record.insert("kind".into(), json!(kind.as_str()));
        record.insert("message".into(), Value::Object(message.clone()));
        let mut line = Value::Object(record).to_string();
        line.push('\n');
        let path = self.dir.join(OUTBOX_FILE);
        let io = |source| OutboxError::Io { path: path.clone(), source };
        self.file.write_all(line.as_bytes()).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        self.next_seq += 1;
        self.file_bytes += line.len() as u64;
        self.pending_bytes += line.len() as u64;
        self.pending.push_back(OutboxEntry {
            seq,
            kind,
            payload: Value::Object(message).to_string(),
            line_bytes: line.len() as u64,
        });
        Ok(seq)
    }

    /// The first undelivered message.
    pub fn head(&self) -> Option<&OutboxEntry> {
        self.pending.front()
    }

    /// How many messages await the broker's PUBACK.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Whether everything is delivered.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The `seq` the next append gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Size of the outbox file in bytes.
    pub fn file_bytes(&self) -> u64 {
        self.file_bytes
    }

    /// Records the broker's PUBACK for the head message `seq`: persists the
    /// cursor, and compacts when the delivered prefix is large. Returns
    /// `false` (and changes nothing) if `seq` is not the head.
    pub fn ack_head(&mut self, seq: u64) -> Result<bool, OutboxError> {
        if self.pending.front().map(|e| e.seq) != Some(seq) {
            return Ok(false);
        }
        let cursor = json!({"schema_version": 1, "next_unacked_seq": seq + 1}).to_string();
        fs_atomic::write(&self.dir.join(CURSOR_FILE), cursor.as_bytes())?;
        if let Some(entry) = self.pending.pop_front() {
            self.pending_bytes = self.pending_bytes.saturating_sub(entry.line_bytes);
        }
        self.next_unacked_seq = seq + 1;
        if self.file_bytes.saturating_sub(self.pending_bytes) >= self.compact_at_bytes {
            self.compact()?;
        }
        Ok(true)
    }

    /// Rewrites the file atomically with only the undelivered lines.
    pub fn compact(&mut self) -> Result<(), OutboxError> {
        let mut text = String::new();
        for entry in &mut self.pending {
            let message: Value = serde_json::from_str(&entry.payload).unwrap_or(Value::Null);
            let record = json!({"seq": entry.seq, "kind": entry.kind.as_str(), "message": message});
            let line = record.to_string();
            entry.line_bytes = line.len() as u64 + 1;
            text.push_str(&line);
            text.push('\n');
        }
        let path = self.dir.join(OUTBOX_FILE);
        fs_atomic::write(&path, text.as_bytes())?;
        // The old handle points at the replaced file: reopen.
        self.file = open_append(&path)?;
        self.file_bytes = text.len() as u64;
        self.pending_bytes = self.file_bytes;
        Ok(())
    }
}

fn open_append(path: &Path) -> Result<File, OutboxError> {
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|source| OutboxError::Io { path: path.to_path_buf(), source })
}

fn read_cursor(path: &Path) -> Result<u64, OutboxError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(source) => return Err(OutboxError::Io { path: path.to_path_buf(), source }),
    };
    serde_json::from_str::<Value>(&text)
        .ok()
        .and_then(|v| v.get("next_unacked_seq").and_then(Value::as_u64))
        .ok_or_else(|| OutboxError::Corrupt {
            path: path.to_path_buf(),
            line: 1,
            reason: "expected {\"next_unacked_seq\": unsigned integer}".into(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seqs(outbox: &Outbox) -> Vec<u64> {
        outbox.pending.iter().map(|e| e.seq).collect()
    }

    #[test]
    fn appended_messages_carry_increasing_seq_and_schema_version() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), DEFAULT_COMPACT_AT_BYTES).unwrap();
        assert_eq!(outbox.append(OutboxKind::Event, json!({"what": "a", "seq": 99})).unwrap(), 0);
        assert_eq!(outbox.append(OutboxKind::Result, json!({"what": "b"})).unwrap(), 1);
        let head: Value = serde_json::from_str(&outbox.head().unwrap().payload).unwrap();
        assert_eq!(head, json!({"what": "a", "seq": 0, "schema_version": 1}));
        assert!(matches!(outbox.append(OutboxKind::Event, json!(3)), Err(OutboxError::NotAnObject)));
    }

    #[test]
    fn undelivered_messages_survive_a_restart_in_order() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut outbox = Outbox::open(dir.path(), DEFAULT_COMPACT_AT_BYTES).unwrap();
            for i in 0..5 {
                outbox.append(OutboxKind::Event, json!({"i": i})).unwrap();
            }
            assert!(outbox.ack_head(0).unwrap());
            assert!(outbox.ack_head(1).unwrap());
            assert!(!outbox.ack_head(3).unwrap(), "only the head can be acked");
        }
        let mut outbox = Outbox::open(dir.path(), DEFAULT_COMPACT_AT_BYTES).unwrap();
        assert_eq!(seqs(&outbox), vec![2, 3, 4]);
        assert_eq!(outbox.head().unwrap().kind, OutboxKind::Event);
        assert_eq!(outbox.append(OutboxKind::Event, json!({})).unwrap(), 5);
    }

    #[test]
    fn a_torn_last_line_is_cut_off_and_appends_continue_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut outbox = Outbox::open(dir.path(), DEFAULT_COMPACT_AT_BYTES).unwrap();
            outbox.append(OutboxKind::Event, json!({"i": 0})).unwrap();
        }
        let path = dir.path().join(OUTBOX_FILE);
        let mut file = OpenOptions::new().append(true).open(&path).unwrap();
        file.write_all(br#"{"seq":1,"kind":"ev"#).unwrap();
        drop(file);
        let mut outbox = Outbox::open(dir.path(), DEFAULT_COMPACT_AT_BYTES).unwrap();
        assert_eq!(seqs(&outbox), vec![0]);
        assert_eq!(outbox.append(OutboxKind::Event, json!({"i": 1})).unwrap(), 1);
        drop(outbox);
        let outbox = Outbox::open(dir.path(), DEFAULT_COMPACT_AT_BYTES).unwrap();
        assert_eq!(seqs(&outbox), vec![0, 1]);
    }

    #[test]
    fn a_corrupt_line_is_an_error_naming_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(OUTBOX_FILE), "{\"seq\":0,\"kind\":\"event\",\"message\":{}}\nnonsense\n")
            .unwrap();
        let error = Outbox::open(dir.path(), DEFAULT_COMPACT_AT_BYTES).unwrap_err().to_string();
        assert!(error.contains(OUTBOX_FILE) && error.contains("line 2"), "{error}");
    }

    #[test]
    fn the_file_is_compacted_once_its_delivered_prefix_is_large() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 200).unwrap();
        for i in 0..20 {
            outbox.append(OutboxKind::Event, json!({"i": i})).unwrap();
        }
        let full = outbox.file_bytes();
        for seq in 0..19 {
            outbox.ack_head(seq).unwrap();
        }
        assert!(outbox.file_bytes() < 200 + 100, "{} of {full}", outbox.file_bytes());
        outbox.ack_head(19).unwrap();
        drop(outbox);
        let mut outbox = Outbox::open(dir.path(), 200).unwrap();
        assert!(outbox.is_empty());
        assert_eq!(outbox.file_bytes(), 0, "everything delivered: compacted on open");
        assert_eq!(outbox.append(OutboxKind::Event, json!({})).unwrap(), 20, "seq continues");
    }
}
