//! The MAVLink parameter protocol: typed values, the two wire encodings,
//! and engines that list, read and set parameters.
//!
//! Every parameter travels in PARAM_VALUE's single `float`. How an integer
//! gets into it depends on the autopilot ([`ParamEncoding`]):
//!
//! * **Bytewise** (PX4, and the MAVLink spec's `mavlink_param_union_t`): the
//!   integer's bytes are stored little-endian in the float's four bytes, the
//!   rest zero, and the float is never used as a number. Exact for every
//!   type up to 32 bits; an `INT32` of 10 travels as the float with bits
//!   `0x0000000a` (a denormal).
//! * **C cast** (ArduPilot): the integer is converted to the float's value.
//!   Exact only up to 2^24; an integer that would be rounded is refused
//!   before it is sent rather than set to a neighbour.
//!
//! Reals are the float itself in both. 64-bit types do not fit PARAM_VALUE
//! (PARAM_EXT_* carries those); bytewise keeps their low 32 bits and
//! refuses values outside them.
//!
//! The engines follow the MAVLink parameter protocol and implement
//! [`Engine`]:
//!
//! * [`ParamList`]: PARAM_REQUEST_LIST, then PARAM_VALUEs collected by
//!   `param_index` up to `param_count`. When the stream goes quiet (no value
//!   for `quiet`, 1 s) with indices missing, they are re-read by index with
//!   PARAM_REQUEST_READ, a batch at a time, each at most `read_retries`
//!   times. PX4's trailing `_HASH_CHECK` (index 65535) is not a parameter and
//!   is skipped.
//! * [`ParamRead`]: PARAM_REQUEST_READ by name or index, retried on timeout.
//! * [`ParamSet`]: PARAM_SET, verified by the PARAM_VALUE echo with the same
//!   name: the echoed value decodes equal (reals within 1 ppm) or the set is
//!   [`ParamError::Rejected`] with both values (PX4 and ArduPilot answer a
//!   refused set with the unchanged value). Retried on timeout.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavParamType, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA,
};
use mavlink::types::CharArray;

use super::engine::{Component, Engine, Outbox, Poll};
use super::modes::Firmware;

/// Longest parameter name PARAM_* messages carry.
pub const MAX_NAME_LEN: usize = 16;

/// A parameter's value, typed by what it holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ParamValue {
    /// Any integer type (`UINT8` … `INT64`).
    Int(i64),
    /// `REAL32` (and `REAL64`, which PARAM_VALUE carries as a float).
    Real(f32),
}

impl ParamValue {
    /// The value as a number.
    pub fn as_f64(self) -> f64 {
        match self {
            ParamValue::Int(n) => n as f64,
            ParamValue::Real(x) => f64::from(x),
        }
    }

    /// Whether two values are the same parameter value: integers exactly,
    /// reals within 1 ppm (what survives a float round trip; NaN equals
    /// nothing).
    pub fn matches(self, other: ParamValue) -> bool {
        match (self, other) {
            (ParamValue::Int(a), ParamValue::Int(b)) => a == b,
            (a, b) => {
                let (a, b) = (a.as_f64(), b.as_f64());
                a == b || (a - b).abs() <= 1e-6 * a.abs().max(b.abs())
            }
        }
    }
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamValue::Int(n) => write!(f, "{n}"),
            ParamValue::Real(x) => write!(f, "{x}"),
        }
    }
}

/// Whether a parameter type is an integer type.
pub fn is_integer(param_type: MavParamType) -> bool {
    !matches!(param_type, MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64)
}

/// The values an integer type holds (`None` for reals).
pub fn int_range(param_type: MavParamType) -> Option<(i64, i64)> {
    use MavParamType::*;
    match param_type {
        MAV_PARAM_TYPE_UINT8 => Some((0, i64::from(u8::MAX))),
        MAV_PARAM_TYPE_INT8 => Some((i64::from(i8::MIN), i64::from(i8::MAX))),
        MAV_PARAM_TYPE_UINT16 => Some((0, i64::from(u16::MAX))),
        MAV_PARAM_TYPE_INT16 => Some((i64::from(i16::MIN), i64::from(i16::MAX))),
        MAV_PARAM_TYPE_UINT32 => Some((0, i64::from(u32::MAX))),
        MAV_PARAM_TYPE_INT32 => Some((i64::from(i32::MIN), i64::from(i32::MAX))),
        MAV_PARAM_TYPE_UINT64 => Some((0, i64::MAX)),
        MAV_PARAM_TYPE_INT64 => Some((i64::MIN, i64::MAX)),
        MAV_PARAM_TYPE_REAL32 | MAV_PARAM_TYPE_REAL64 => None,
    }
}

/// Largest integer magnitude below which every integer is an exact `f32`.
const F32_EXACT_INT: u64 = 1 << 24;

/// How integers are put into PARAM_VALUE's float.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamEncoding {
    /// The integer's bytes in the float's bytes (PX4, the MAVLink union).
    Bytewise,
    /// The integer converted to a float value (ArduPilot).
    CCast,
}

impl ParamEncoding {
    /// The encoding an autopilot uses: ArduPilot casts; PX4 and others
    /// follow the MAVLink spec's bytewise union.
    pub fn for_firmware(firmware: Firmware) -> Self {
        match firmware {
            Firmware::ArduPilot => ParamEncoding::CCast,
            Firmware::Px4 | Firmware::Other => ParamEncoding::Bytewise,
        }
    }

    /// The wire float of `value` as a parameter of `param_type`; `None`
    /// when the value does not fit the type (out of range, a fraction for an
    /// integer type, not finite) or this encoding cannot carry it exactly.
    pub fn encode(self, value: ParamValue, param_type: MavParamType) -> Option<f32> {
        let Some((low, high)) = int_range(param_type) else {
            return match value {
                ParamValue::Real(x) if x.is_finite() => Some(x),
                ParamValue::Int(n) if n.unsigned_abs() <= F32_EXACT_INT => Some(n as f32),
                ParamValue::Real(_) | ParamValue::Int(_) => None,
            };
        };
        let n = match value {
            ParamValue::Int(n) => n,
            ParamValue::Real(x) if x.is_finite() && x.fract() == 0.0 && x.abs() <= 9.0e18 => x as i64,
            ParamValue::Real(_) => return None,
        };
        if n < low || n > high {
            return None;
        }
        match self {
            ParamEncoding::Bytewise => {
                use MavParamType::*;
                let bits = match param_type {
                    MAV_PARAM_TYPE_UINT8 | MAV_PARAM_TYPE_INT8 => u32::from(n as u8),
                    MAV_PARAM_TYPE_UINT16 | MAV_PARAM_TYPE_INT16 => u32::from(n as u16),
                    MAV_PARAM_TYPE_UINT32 | MAV_PARAM_TYPE_INT32 => n as u32,
                    // Only the low 32 bits travel; refuse what they cannot hold.
                    MAV_PARAM_TYPE_INT64 => u32::from_le_bytes(i32::try_from(n).ok()?.to_le_bytes()),
                    MAV_PARAM_TYPE_UINT64 => u32::try_from(n).ok()?,
                    MAV_PARAM_TYPE_REAL32 | MAV_PARAM_TYPE_REAL64 => return None,
                };
                Some(f32::from_bits(bits))
            }
            ParamEncoding::CCast => (n.unsigned_abs() <= F32_EXACT_INT).then_some(n as f32),
        }
    }

    /// The value a wire float holds as a parameter of `param_type`. Never
    /// fails: bytewise reads the type's bytes (ignoring the rest, so a
    /// sign-extended `INT8` decodes too); C cast rounds and saturates to the
    /// type's range (NaN reads as 0).
    pub fn decode(self, wire: f32, param_type: MavParamType) -> ParamValue {
        let Some((low, high)) = int_range(param_type) else {
            return ParamValue::Real(wire);
        };
        match self {
            ParamEncoding::Bytewise => {
                use MavParamType::*;
                let bits = wire.to_bits();
                let [b0, b1, _, _] = bits.to_le_bytes();
                ParamValue::Int(match param_type {
                    MAV_PARAM_TYPE_UINT8 => i64::from(b0),
                    MAV_PARAM_TYPE_INT8 => i64::from(b0 as i8),
                    MAV_PARAM_TYPE_UINT16 => i64::from(u16::from_le_bytes([b0, b1])),
                    MAV_PARAM_TYPE_INT16 => i64::from(i16::from_le_bytes([b0, b1])),
                    MAV_PARAM_TYPE_UINT32 | MAV_PARAM_TYPE_UINT64 => i64::from(bits),
                    MAV_PARAM_TYPE_INT32 | MAV_PARAM_TYPE_INT64 => i64::from(bits as i32),
                    MAV_PARAM_TYPE_REAL32 | MAV_PARAM_TYPE_REAL64 => return ParamValue::Real(wire),
                })
            }
            // `as` saturates and maps NaN to 0; the clamp keeps the type's range.
            ParamEncoding::CCast => ParamValue::Int((wire.round() as i64).clamp(low, high)),
        }
    }
}

/// A parameter as the vehicle reported it.
#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    /// Name (at most 16 characters).
    pub name: String,
    /// Position in the vehicle's list (65535 for one outside the list).
    pub index: u16,
    /// MAVLink type.
    pub param_type: MavParamType,
    /// Decoded value.
    pub value: ParamValue,
}

/// Every parameter of a vehicle, as [`ParamList`] collected it.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamTable {
    /// Parameters by name.
    pub params: BTreeMap<String, Param>,
    /// `param_count` the vehicle announced.
    pub count: u16,
    /// PARAM_REQUEST_LIST messages sent.
    pub list_requests: u32,
    /// PARAM_REQUEST_READ messages sent to fill gaps.
    pub reread_requests: u32,
}

/// A parameter addressed by name or by index.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ParamId {
    /// By name.
    Name(String),
    /// By position in the list.
    Index(u16),
}

impl std::fmt::Display for ParamId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamId::Name(name) => f.write_str(name),
            ParamId::Index(index) => write!(f, "#{index}"),
        }
    }
}

/// Why a parameter exchange failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// The name cannot be sent.
    #[error("parameter name {name:?} must be 1 to 16 ASCII characters")]
    BadName {
        /// The name given.
        name: String,
    },
    /// PARAM_REQUEST_READ's index is an int16.
    #[error("parameter index {index} cannot be requested (PARAM_REQUEST_READ takes 0..=32767)")]
    BadIndex {
        /// The index given.
        index: u16,
    },
    /// The value cannot be sent as this type in this encoding.
    #[error("value {value} does not fit parameter {name} of type {param_type:?} in the {encoding:?} encoding")]
    DoesNotFit {
        /// Parameter name.
        name: String,
        /// The value asked for.
        value: ParamValue,
        /// Its type.
        param_type: MavParamType,
        /// The encoding in use.
        encoding: ParamEncoding,
    },
    /// No matching PARAM_VALUE came.
    #[error("no PARAM_VALUE for parameter {param} after {attempts} requests")]
    Timeout {
        /// The parameter.
        param: ParamId,
        /// Requests sent.
        attempts: u32,
    },
    /// The vehicle echoed a different value: it refused or changed the set.
    #[error("parameter {name}: set to {wanted} but the vehicle reports {got}")]
    Rejected {
        /// Parameter name.
        name: String,
        /// The value sent.
        wanted: ParamValue,
        /// The value echoed.
        got: ParamValue,
    },
    /// PARAM_REQUEST_LIST was never answered.
    #[error("no PARAM_VALUE after {attempts} PARAM_REQUEST_LIST requests")]
    NoList {
        /// Requests sent.
        attempts: u32,
    },
    /// Indices stayed missing after every re-read.
    #[error("parameter list incomplete: {} of {count} indices missing after re-reads (first {:?})", missing.len(), missing.first())]
    Incomplete {
        /// `param_count` announced.
        count: u16,
        /// Indices never received.
        missing: Vec<u16>,
    },
}

/// The name a PARAM_* `param_id` holds: bytes up to the first NUL (all 16
/// when none), invalid UTF-8 replaced.
pub fn param_name(param_id: &CharArray<MAX_NAME_LEN>) -> String {
    let bytes: &[u8; MAX_NAME_LEN] = param_id;
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(MAX_NAME_LEN);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

fn checked_name(name: &str) -> Result<CharArray<MAX_NAME_LEN>, ParamError> {
    if name.is_empty() || name.len() > MAX_NAME_LEN || !name.is_ascii() || name.contains('\0') {
        return Err(ParamError::BadName { name: name.to_string() });
    }
    Ok(name.into())
}

fn from_target(target: Component, from: Component) -> bool {
    from.system_id == target.system_id && (target.component_id == 0 || from.component_id == target.component_id)
}

fn decoded(encoding: ParamEncoding, value: &PARAM_VALUE_DATA) -> Param {
    Param {
        name: param_name(&value.param_id),
        index: value.param_index,
        param_type: value.param_type,
        value: encoding.decode(value.param_value, value.param_type),
    }
}

fn read_request(target: Component, id: &ParamId) -> Option<MavMessage> {
    let (param_index, param_id) = match id {
        ParamId::Name(name) => (-1, checked_name(name).ok()?),
        ParamId::Index(index) => (i16::try_from(*index).ok()?, CharArray::from("")),
    };
    Some(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index,
        target_system: target.system_id,
        target_component: target.component_id,
        param_id,
    }))
}

/// Timeout and retries of a single request.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamRetry {
    /// Wait for the answer (default 1 s).
    pub timeout: Duration,
    /// Resends after the first request (default 6).
    pub retries: u32,
}

impl Default for ParamRetry {
    /// Six resends: a round trip through 20 % loss each way fails 36 % of
    /// the time, so three resends lost one request in 60 (0.36⁴ ≈ 1.7 %,
    /// about one failed preflight in three when a baseline sets twenty
    /// parameters); six lose one in 1 300 (0.36⁷ ≈ 0.08 %). A lossless link
    /// never waits longer.
    fn default() -> Self {
        ParamRetry { timeout: Duration::from_secs(1), retries: 6 }
    }
}

/// Settings of [`ParamList`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamListConfig {
    /// Wait for the first PARAM_VALUE after PARAM_REQUEST_LIST (default 2 s).
    pub first_value_timeout: Duration,
    /// PARAM_REQUEST_LIST resends when nothing arrives (default 2).
    pub list_retries: u32,
    /// Silence after the last value that ends the stream (default 1 s).
    pub quiet: Duration,
    /// Re-reads of one missing index (default 6, as [`ParamRetry`]).
    pub read_retries: u32,
    /// Re-read requests sent at once (default 10).
    pub reads_per_batch: usize,
}

impl Default for ParamListConfig {
    fn default() -> Self {
        ParamListConfig {
            first_value_timeout: Duration::from_secs(2),
            list_retries: 2,
            quiet: Duration::from_secs(1),
            read_retries: 6,
            reads_per_batch: 10,
        }
    }
}

/// Downloads the whole parameter list, filling gaps by index.
#[derive(Debug)]
pub struct ParamList {
    target: Component,
    encoding: ParamEncoding,
    config: ParamListConfig,
    started: bool,
    finished: bool,
    list_requests: u32,
    count: Option<u16>,
    values: BTreeMap<u16, Param>,
    read_attempts: BTreeMap<u16, u32>,
    in_flight: BTreeSet<u16>,
    rereading: bool,
    reread_requests: u32,
    deadline: Option<Instant>,
}

impl ParamList {
    /// A list download from `target` (the autopilot), decoding with `encoding`.
    pub fn new(target: Component, encoding: ParamEncoding, config: ParamListConfig) -> Self {
        ParamList {
            target,
            encoding,
            config,
            started: false,
            finished: false,
            list_requests: 0,
            count: None,
            values: BTreeMap::new(),
            read_attempts: BTreeMap::new(),
            in_flight: BTreeSet::new(),
            rereading: false,
            reread_requests: 0,
            deadline: None,
        }
    }

    /// Values received so far and the announced count (for progress).
    pub fn progress(&self) -> (usize, Option<u16>) {
        (self.values.len(), self.count)
    }

    /// Cheap when incomplete (the common case while the stream runs).
    fn is_complete(&self, count: u16) -> bool {
        self.values.len() >= usize::from(count) && self.values.range(..count).count() == usize::from(count)
    }

    fn missing(&self) -> Vec<u16> {
        (0..self.count.unwrap_or(0)).filter(|i| !self.values.contains_key(i)).collect()
    }

    fn request_list(&mut self, now: Instant, out: &mut Outbox) {
        out.push(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: self.target.system_id,
            target_component: self.target.component_id,
        }));
        self.list_requests += 1;
        self.deadline = Some(now + self.config.first_value_timeout);
    }

    fn finish(&mut self, result: Result<ParamTable, ParamError>) -> Poll<ParamTable, ParamError> {
        self.finished = true;
        self.deadline = None;
        Poll::Ready(result)
    }
}

impl Engine for ParamList {
    type Output = ParamTable;
    type Error = ParamError;

    fn on_message(&mut self, from: Component, message: &MavMessage, now: Instant, _out: &mut Outbox) {
        let MavMessage::PARAM_VALUE(value) = message else { return };
        if self.finished || !self.started || !from_target(self.target, from) {
            return;
        }
        self.count = Some(value.param_count);
        if value.param_index >= value.param_count {
            return; // PX4's _HASH_CHECK (index 65535), or an answer to a read by name of an unlisted one
        }
        self.values.insert(value.param_index, decoded(self.encoding, value));
        let asked = self.in_flight.remove(&value.param_index);
        // Once re-reading, a batch fully answered starts the next one at once.
        self.deadline =
            Some(if self.rereading && asked && self.in_flight.is_empty() { now } else { now + self.config.quiet });
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<ParamTable, ParamError> {
        if self.finished {
            return Poll::Pending { wake_at: None };
        }
        if !self.started {
            self.started = true;
            self.request_list(now, out);
            return Poll::Pending { wake_at: self.deadline };
        }
        if let Some(count) = self.count
            && self.is_complete(count)
        {
            let params = std::mem::take(&mut self.values).into_values().map(|p| (p.name.clone(), p)).collect();
            let table =
                ParamTable { params, count, list_requests: self.list_requests, reread_requests: self.reread_requests };
            return self.finish(Ok(table));
        }
        if self.deadline.is_some_and(|d| now < d) {
            return Poll::Pending { wake_at: self.deadline };
        }
        let Some(count) = self.count else {
            if self.list_requests > self.config.list_retries {
                return self.finish(Err(ParamError::NoList { attempts: self.list_requests }));
            }
            self.request_list(now, out);
            return Poll::Pending { wake_at: self.deadline };
        };
        let missing = self.missing();
        let retryable: Vec<u16> = missing
            .iter()
            .copied()
            .filter(|i| i16::try_from(*i).is_ok())
            .filter(|i| self.read_attempts.get(i).copied().unwrap_or(0) < self.config.read_retries)
            .take(self.config.reads_per_batch.max(1))
            .collect();
        if retryable.is_empty() {
            return self.finish(Err(ParamError::Incomplete { count, missing }));
        }
        self.rereading = true;
        self.in_flight.clear();
        for index in retryable {
            if let Some(request) = read_request(self.target, &ParamId::Index(index)) {
                out.push(request);
                self.reread_requests += 1;
                *self.read_attempts.entry(index).or_insert(0) += 1;
                self.in_flight.insert(index);
            }
        }
        self.deadline = Some(now + self.config.quiet);
        Poll::Pending { wake_at: self.deadline }
    }
}

/// Reads one parameter by name or index.
#[derive(Debug)]
pub struct ParamRead {
    target: Component,
    id: ParamId,
    encoding: ParamEncoding,
    retry: ParamRetry,
    attempts: u32,
    deadline: Option<Instant>,
    answer: Option<Param>,
    finished: bool,
}

impl ParamRead {
    /// A read of `id` from `target`; fails at once for a name or index
    /// PARAM_REQUEST_READ cannot carry.
    pub fn new(target: Component, id: ParamId, encoding: ParamEncoding, retry: ParamRetry) -> Result<Self, ParamError> {
        match &id {
            ParamId::Name(name) => {
                checked_name(name)?;
            }
            ParamId::Index(index) => {
                i16::try_from(*index).map_err(|_| ParamError::BadIndex { index: *index })?;
            }
        }
        Ok(ParamRead { target, id, encoding, retry, attempts: 0, deadline: None, answer: None, finished: false })
    }
}

impl Engine for ParamRead {
    type Output = Param;
    type Error = ParamError;

    fn on_message(&mut self, from: Component, message: &MavMessage, _now: Instant, _out: &mut Outbox) {
        let MavMessage::PARAM_VALUE(value) = message else { return };
        if self.finished || self.attempts == 0 || self.answer.is_some() || !from_target(self.target, from) {
            return;
        }
        let param = decoded(self.encoding, value);
        let ours = match &self.id {
            ParamId::Name(name) => param.name == *name,
            ParamId::Index(index) => value.param_index == *index && value.param_index < value.param_count,
        };
        if ours {
            self.answer = Some(param);
        }
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<Param, ParamError> {
        if self.finished {
            return Poll::Pending { wake_at: None };
        }
        if let Some(param) = self.answer.take() {
            self.finished = true;
            return Poll::Ready(Ok(param));
        }
        if self.deadline.is_some_and(|d| now < d) {
            return Poll::Pending { wake_at: self.deadline };
        }
        if self.attempts > self.retry.retries {
            self.finished = true;
            return Poll::Ready(Err(ParamError::Timeout { param: self.id.clone(), attempts: self.attempts }));
        }
        if let Some(request) = read_request(self.target, &self.id) {
            out.push(request);
        }
        self.attempts += 1;
        self.deadline = Some(now + self.retry.timeout);
        Poll::Pending { wake_at: self.deadline }
    }
}

/// Sets one parameter and verifies the vehicle's echo.
#[derive(Debug)]
pub struct ParamSet {
    target: Component,
    name: String,
    param_id: CharArray<MAX_NAME_LEN>,
    wire_value: f32,
    wanted: ParamValue,
    param_type: MavParamType,
    encoding: ParamEncoding,
    retry: ParamRetry,
    attempts: u32,
    deadline: Option<Instant>,
    echo: Option<Param>,
    finished: bool,
}

impl ParamSet {
    /// A set of `name` on `target` to `value` as `param_type` (take the type
    /// from a read or the list: PX4 decodes by its own type). Fails at once
    /// for a bad name or a value the type or encoding cannot carry.
    pub fn new(
        target: Component,
        name: &str,
        value: ParamValue,
        param_type: MavParamType,
        encoding: ParamEncoding,
        retry: ParamRetry,
    ) -> Result<Self, ParamError> {
        let param_id = checked_name(name)?;
        let wire_value = encoding.encode(value, param_type).ok_or_else(|| ParamError::DoesNotFit {
            name: name.to_string(),
            value,
            param_type,
            encoding,
        })?;
        Ok(ParamSet {
            target,
            name: name.to_string(),
            param_id,
            wire_value,
            // What the vehicle will decode: the value as the wire carries it.
            wanted: encoding.decode(wire_value, param_type),
            param_type,
            encoding,
            retry,
            attempts: 0,
            deadline: None,
            echo: None,
            finished: false,
        })
    }

    /// The float that goes on the wire.
    pub fn wire_value(&self) -> f32 {
        self.wire_value
    }
}

impl Engine for ParamSet {
    type Output = Param;
    type Error = ParamError;

    fn on_message(&mut self, from: Component, message: &MavMessage, _now: Instant, _out: &mut Outbox) {
        let MavMessage::PARAM_VALUE(value) = message else { return };
        if self.finished || self.attempts == 0 || self.echo.is_some() || !from_target(self.target, from) {
            return;
        }
        let param = decoded(self.encoding, value);
        if param.name == self.name {
            self.echo = Some(param);
        }
    }

    fn poll(&mut self, now: Instant, out: &mut Outbox) -> Poll<Param, ParamError> {
        if self.finished {
            return Poll::Pending { wake_at: None };
        }
        if let Some(echo) = self.echo.take() {
            self.finished = true;
            return Poll::Ready(if echo.value.matches(self.wanted) {
                Ok(echo)
            } else {
                Err(ParamError::Rejected { name: self.name.clone(), wanted: self.wanted, got: echo.value })
            });
        }
        if self.deadline.is_some_and(|d| now < d) {
            return Poll::Pending { wake_at: self.deadline };
        }
        if self.attempts > self.retry.retries {
            self.finished = true;
            return Poll::Ready(Err(ParamError::Timeout {
                param: ParamId::Name(self.name.clone()),
                attempts: self.attempts,
            }));
        }
        out.push(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: self.wire_value,
            target_system: self.target.system_id,
            target_component: self.target.component_id,
            param_id: self.param_id,
            param_type: self.param_type,
        }));
        self.attempts += 1;
        self.deadline = Some(now + self.retry.timeout);
        Poll::Pending { wake_at: self.deadline }
    }
}

#[cfg(test)]
mod tests {
    use mavlink::{MavlinkVersion, Message, MessageData};

    use super::*;

    use MavParamType::*;

    const VEHICLE: Component = Component::new(1, 1);
    const ALL_TYPES: [MavParamType; 10] = [
        MAV_PARAM_TYPE_UINT8,
        MAV_PARAM_TYPE_INT8,
        MAV_PARAM_TYPE_UINT16,
        MAV_PARAM_TYPE_INT16,
        MAV_PARAM_TYPE_UINT32,
        MAV_PARAM_TYPE_INT32,
        MAV_PARAM_TYPE_UINT64,
        MAV_PARAM_TYPE_INT64,
        MAV_PARAM_TYPE_REAL32,
        MAV_PARAM_TYPE_REAL64,
    ];

    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }

    /// A scripted vehicle: a parameter table answering LIST, READ and SET,
    /// encoding with `encoding`.
    struct Vehicle {
        encoding: ParamEncoding,
        params: Vec<(String, MavParamType, ParamValue)>,
    }

    impl Vehicle {
        fn px4(n: usize) -> Self {
            let params = (0..n)
                .map(|i| {
                    if i % 2 == 0 {
                        (format!("INT_{i}"), MAV_PARAM_TYPE_INT32, ParamValue::Int(i as i64 * 1000 - 7))
                    } else {
                        (format!("REAL_{i}"), MAV_PARAM_TYPE_REAL32, ParamValue::Real(i as f32 * 0.25))
                    }
                })
                .collect();
            Vehicle { encoding: ParamEncoding::Bytewise, params }
        }

        fn value(&self, index: usize) -> MavMessage {
            let (name, param_type, value) = &self.params[index];
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: self.encoding.encode(*value, *param_type).unwrap(),
                param_count: self.params.len() as u16,
                param_index: index as u16,
                param_id: name.as_str().into(),
                param_type: *param_type,
            })
        }

        fn answer(&mut self, message: &MavMessage) -> Vec<MavMessage> {
            match message {
                MavMessage::PARAM_REQUEST_LIST(_) => (0..self.params.len()).map(|i| self.value(i)).collect(),
                MavMessage::PARAM_REQUEST_READ(r) if r.param_index >= 0 => vec![self.value(r.param_index as usize)],
                MavMessage::PARAM_REQUEST_READ(r) => {
                    let name = param_name(&r.param_id);
                    self.params.iter().position(|p| p.0 == name).map(|i| self.value(i)).into_iter().collect()
                }
                MavMessage::PARAM_SET(s) => {
                    let name = param_name(&s.param_id);
                    let Some(i) = self.params.iter().position(|p| p.0 == name) else { return vec![] };
                    let param_type = self.params[i].1;
                    let value = self.encoding.decode(s.param_value, param_type);
                    // Refuses negative values, answering with the unchanged one, as PX4 does.
                    if value.as_f64() >= 0.0 {
                        self.params[i].2 = value;
                    }
                    vec![self.value(i)]
                }
                _ => vec![],
            }
        }
    }

    /// Runs `engine` against `vehicle` with a 10 ms one-way delay, dropping
    /// vehicle messages for which `lose(k)` is true (k counts them).
    fn run<E: Engine>(
        engine: &mut E,
        vehicle: &mut Vehicle,
        mut lose: impl FnMut(u64, &MavMessage) -> bool,
    ) -> (Result<E::Output, E::Error>, Duration, usize) {
        let t0 = Instant::now();
        let mut now = t0;
        let mut inbound: Vec<(Instant, MavMessage)> = Vec::new();
        let mut sent = 0;
        let mut k = 0;
        loop {
            let mut out = Vec::new();
            let poll = engine.poll(now, &mut out);
            sent += out.len();
            for message in &out {
                for (j, reply) in vehicle.answer(message).into_iter().enumerate() {
                    k += 1;
                    if !lose(k, &reply) {
                        inbound.push((now + Duration::from_millis(20 + j as u64), reply));
                    }
                }
            }
            let wake_at = match poll {
                Poll::Ready(result) => return (result, now - t0, sent),
                Poll::Pending { wake_at } => wake_at,
            };
            inbound.sort_by_key(|(at, _)| *at);
            let next_message = inbound.first().map(|(at, _)| *at);
            now = match (next_message, wake_at) {
                (Some(m), Some(w)) => m.min(w),
                (Some(m), None) => m,
                (None, Some(w)) => w,
                (None, None) => panic!("engine waits for nothing"),
            };
            while inbound.first().is_some_and(|(at, _)| *at <= now) {
                let (_, message) = inbound.remove(0);
                let mut out = Vec::new();
                engine.on_message(VEHICLE, &message, now, &mut out);
                assert!(out.is_empty());
                // The driver polls after every message.
                let mut out = Vec::new();
                let poll = engine.poll(now, &mut out);
                sent += out.len();
                for message in &out {
                    for reply in vehicle.answer(message) {
                        k += 1;
                        if !lose(k, &reply) {
                            inbound.push((now + Duration::from_millis(20), reply));
                        }
                    }
                }
                if let Poll::Ready(result) = poll {
                    return (result, now - t0, sent);
                }
            }
        }
    }

    #[test]
    fn bytewise_encoding_is_exact_for_every_integer_type_at_its_limits() {
        for param_type in ALL_TYPES.into_iter().filter(|t| is_integer(*t)) {
            let (low, high) = int_range(param_type).unwrap();
            for n in [low, low + 1, -1, 0, 1, 10, high - 1, high].into_iter().filter(|n| (low..=high).contains(n)) {
                let value = ParamValue::Int(n);
                let Some(wire) = ParamEncoding::Bytewise.encode(value, param_type) else {
                    // 64-bit types beyond 32 bits cannot travel bytewise.
                    let fits_32_bits = match param_type {
                        MAV_PARAM_TYPE_INT64 => i32::try_from(n).is_ok(),
                        MAV_PARAM_TYPE_UINT64 => u32::try_from(n).is_ok(),
                        _ => true,
                    };
                    assert!(!fits_32_bits, "{param_type:?} {n} should travel bytewise");
                    continue;
                };
                assert_eq!(ParamEncoding::Bytewise.decode(wire, param_type), value, "{param_type:?} {n}");
            }
        }
        // PX4's INT32 10 is the float with bits 10; -1 is all ones (a NaN, still exact).
        assert_eq!(ParamEncoding::Bytewise.encode(ParamValue::Int(10), MAV_PARAM_TYPE_INT32).unwrap().to_bits(), 10);
        let minus_one = ParamEncoding::Bytewise.encode(ParamValue::Int(-1), MAV_PARAM_TYPE_INT32).unwrap();
        assert_eq!(minus_one.to_bits(), u32::MAX);
        // INT8 -1 uses one byte; a sender that sign-extends decodes the same.
        assert_eq!(ParamEncoding::Bytewise.encode(ParamValue::Int(-1), MAV_PARAM_TYPE_INT8).unwrap().to_bits(), 0xff);
        assert_eq!(ParamEncoding::Bytewise.decode(f32::from_bits(u32::MAX), MAV_PARAM_TYPE_INT8), ParamValue::Int(-1));
        assert_eq!(
            ParamEncoding::Bytewise.decode(f32::from_bits(2_147_483_647), MAV_PARAM_TYPE_INT32),
            ParamValue::Int(2_147_483_647)
        );
    }

    #[test]
    fn c_cast_encoding_is_the_integers_value_and_refuses_what_a_float_would_round() {
        let wire = ParamEncoding::CCast.encode(ParamValue::Int(1500), MAV_PARAM_TYPE_INT16).unwrap();
        assert_eq!(wire, 1500.0);
        assert_eq!(ParamEncoding::CCast.decode(wire, MAV_PARAM_TYPE_INT16), ParamValue::Int(1500));
        assert_eq!(ParamEncoding::CCast.decode(-128.0, MAV_PARAM_TYPE_INT8), ParamValue::Int(-128));
        let exact = ParamEncoding::CCast.encode(ParamValue::Int(16_777_216), MAV_PARAM_TYPE_INT32).unwrap();
        assert_eq!(ParamEncoding::CCast.decode(exact, MAV_PARAM_TYPE_INT32), ParamValue::Int(16_777_216));
        assert_eq!(ParamEncoding::CCast.encode(ParamValue::Int(16_777_217), MAV_PARAM_TYPE_INT32), None);
        // Out of the type's range, fractions and non-finite values do not fit.
        assert_eq!(ParamEncoding::CCast.encode(ParamValue::Int(300), MAV_PARAM_TYPE_INT8), None);
        assert_eq!(ParamEncoding::Bytewise.encode(ParamValue::Int(-1), MAV_PARAM_TYPE_UINT16), None);
        assert_eq!(ParamEncoding::CCast.encode(ParamValue::Real(1.5), MAV_PARAM_TYPE_INT8), None);
        assert_eq!(ParamEncoding::CCast.encode(ParamValue::Real(2.0), MAV_PARAM_TYPE_INT8), Some(2.0));
        assert_eq!(ParamEncoding::Bytewise.encode(ParamValue::Real(f32::NAN), MAV_PARAM_TYPE_REAL32), None);
        // Reals are the float in both.
        for encoding in [ParamEncoding::Bytewise, ParamEncoding::CCast] {
            assert_eq!(encoding.encode(ParamValue::Real(0.07), MAV_PARAM_TYPE_REAL32), Some(0.07));
            assert_eq!(encoding.decode(0.07, MAV_PARAM_TYPE_REAL32), ParamValue::Real(0.07));
        }
    }

    #[test]
    fn the_encodings_agree_with_the_simulators_own() {
        // sim/src/params.rs: PX4 `f32::from_bits(value as i32 as u32)`, ArduPilot `value as f32`.
        for n in [0_i64, 3, 921_600, -45] {
            let px4 = ParamEncoding::Bytewise.encode(ParamValue::Int(n), MAV_PARAM_TYPE_INT32).unwrap();
            assert_eq!(px4.to_bits(), n as i32 as u32);
            let ardupilot = ParamEncoding::CCast.encode(ParamValue::Int(n), MAV_PARAM_TYPE_INT32).unwrap();
            assert_eq!(ardupilot, n as f32);
        }
        assert_eq!(ParamEncoding::for_firmware(Firmware::Px4), ParamEncoding::Bytewise);
        assert_eq!(ParamEncoding::for_firmware(Firmware::ArduPilot), ParamEncoding::CCast);
    }

    #[test]
    fn decoding_arbitrary_floats_never_panics_and_stays_in_the_types_range() {
        let mut rng = Rng(0x1234_5678);
        for _ in 0..50_000 {
            let bits = rng.next() as u32;
            for wire in [f32::from_bits(bits), bits as f32, f32::NAN, f32::INFINITY, -f32::INFINITY] {
                for param_type in ALL_TYPES {
                    for encoding in [ParamEncoding::Bytewise, ParamEncoding::CCast] {
                        let value = encoding.decode(wire, param_type);
                        if let (ParamValue::Int(n), Some((low, high))) = (value, int_range(param_type)) {
                            assert!(low <= n && n <= high, "{encoding:?} {param_type:?} {wire} -> {n}");
                            // What decodes re-encodes to the same value (bytewise up to 32 bits).
                            if let Some(again) = encoding.encode(value, param_type) {
                                assert_eq!(encoding.decode(again, param_type), value);
                            }
                        }
                        let _ = value.to_string();
                    }
                }
            }
        }
    }

    #[test]
    fn a_complete_stream_lists_every_parameter_in_name_order() {
        let mut vehicle = Vehicle::px4(40);
        let mut list = ParamList::new(VEHICLE, ParamEncoding::Bytewise, ParamListConfig::default());
        let (result, _, sent) = run(&mut list, &mut vehicle, |_, _| false);
        let table = result.unwrap();
        assert_eq!((table.count, table.params.len(), table.reread_requests, sent), (40, 40, 0, 1));
        assert_eq!(table.params["INT_10"].value, ParamValue::Int(9993));
        assert_eq!(table.params["REAL_3"].value, ParamValue::Real(0.75));
        assert_eq!(table.params["REAL_3"].index, 3);
        assert_eq!(table.params.keys().next().map(String::as_str), Some("INT_0"));
    }

    #[test]
    fn gaps_in_the_stream_are_re_read_by_index_once_it_goes_quiet() {
        let mut vehicle = Vehicle::px4(100);
        let mut list = ParamList::new(VEHICLE, ParamEncoding::Bytewise, ParamListConfig::default());
        // Every 4th value of the stream lost: 25 gaps, re-read in batches of 10.
        let (result, elapsed, sent) = run(&mut list, &mut vehicle, |k, _| k <= 100 && k % 4 == 0);
        let table = result.unwrap();
        assert_eq!((table.params.len(), table.reread_requests, sent), (100, 25, 26));
        assert_eq!(table.params["INT_98"].value, ParamValue::Int(97_993));
        // One quiet second, then each answered batch starts the next at once.
        assert!(elapsed < Duration::from_millis(1300), "{elapsed:?}");
        // Every 7th message lost, re-reads included: still complete.
        let mut list = ParamList::new(VEHICLE, ParamEncoding::Bytewise, ParamListConfig::default());
        let (result, _, _) = run(&mut list, &mut vehicle, |k, _| k % 7 == 0);
        let table = result.unwrap();
        assert_eq!(table.params.len(), 100);
        assert!(table.reread_requests >= 14, "{}", table.reread_requests);
    }

    #[test]
    fn an_index_that_never_arrives_fails_with_the_missing_indices_after_its_retries() {
        let mut vehicle = Vehicle::px4(20);
        let mut list = ParamList::new(VEHICLE, ParamEncoding::Bytewise, ParamListConfig::default());
        let never = |_: u64, m: &MavMessage| matches!(m, MavMessage::PARAM_VALUE(v) if v.param_index == 13);
        let (result, _, sent) = run(&mut list, &mut vehicle, never);
        assert_eq!(result, Err(ParamError::Incomplete { count: 20, missing: vec![13] }));
        // The list request, then each re-read of the missing index.
        assert_eq!(sent, 1 + ParamListConfig::default().read_retries as usize);
    }

    #[test]
    fn an_unanswered_list_request_is_resent_then_fails() {
        let mut vehicle = Vehicle::px4(5);
        let mut list = ParamList::new(VEHICLE, ParamEncoding::Bytewise, ParamListConfig::default());
        let (result, elapsed, sent) = run(&mut list, &mut vehicle, |_, _| true);
        assert_eq!(result, Err(ParamError::NoList { attempts: 3 }));
        assert_eq!((sent, elapsed), (3, Duration::from_secs(6)));
    }

    #[test]
    fn the_px4_hash_check_and_other_senders_are_not_listed() {
        let t0 = Instant::now();
        let mut list = ParamList::new(VEHICLE, ParamEncoding::Bytewise, ParamListConfig::default());
        let mut out = Vec::new();
        list.poll(t0, &mut out);
        let value = |index: u16, name: &str| {
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: 1.0,
                param_count: 1,
                param_index: index,
                param_id: name.into(),
                param_type: MAV_PARAM_TYPE_REAL32,
            })
        };
        list.on_message(VEHICLE, &value(65535, "_HASH_CHECK"), t0, &mut out);
        list.on_message(Component::new(1, 100), &value(0, "CAM_PARAM"), t0, &mut out);
        assert_eq!(list.progress(), (0, Some(1)));
        list.on_message(VEHICLE, &value(0, "ONLY"), t0, &mut out);
        let Poll::Ready(Ok(table)) = list.poll(t0, &mut out) else { panic!("not done") };
        assert_eq!(table.params.keys().collect::<Vec<_>>(), vec!["ONLY"]);
        assert_eq!(list.poll(t0, &mut out), Poll::Pending { wake_at: None }, "a spent engine does nothing");
    }

    #[test]
    fn a_read_by_name_retries_on_timeout_and_returns_the_typed_value() {
        let mut vehicle = Vehicle::px4(10);
        let id = ParamId::Name("INT_4".to_string());
        let mut read = ParamRead::new(VEHICLE, id, ParamEncoding::Bytewise, ParamRetry::default()).unwrap();
        let (result, elapsed, sent) = run(&mut read, &mut vehicle, |k, _| k == 1);
        let param = result.unwrap();
        assert_eq!((param.name.as_str(), param.index, param.value), ("INT_4", 4, ParamValue::Int(3993)));
        assert_eq!((sent, elapsed), (2, Duration::from_millis(1020)));
    }

    #[test]
    fn a_read_by_index_matches_the_index_and_a_silent_vehicle_times_out_with_the_name() {
        let mut vehicle = Vehicle::px4(10);
        let mut read =
            ParamRead::new(VEHICLE, ParamId::Index(7), ParamEncoding::Bytewise, ParamRetry::default()).unwrap();
        let (result, _, _) = run(&mut read, &mut vehicle, |_, _| false);
        assert_eq!(result.unwrap().name, "REAL_7");
        let id = ParamId::Name("INT_2".to_string());
        let mut read = ParamRead::new(VEHICLE, id.clone(), ParamEncoding::Bytewise, ParamRetry::default()).unwrap();
        let (result, _, sent) = run(&mut read, &mut vehicle, |_, _| true);
        let error = result.unwrap_err();
        let attempts = 1 + ParamRetry::default().retries;
        assert_eq!(error, ParamError::Timeout { param: id, attempts });
        assert!(error.to_string().contains("INT_2"));
        assert_eq!(sent, attempts as usize);
        assert!(matches!(
            ParamRead::new(VEHICLE, ParamId::Index(40_000), ParamEncoding::Bytewise, ParamRetry::default()),
            Err(ParamError::BadIndex { index: 40_000 })
        ));
    }

    #[test]
    fn a_set_is_verified_by_its_echo_and_retried_when_the_echo_is_lost() {
        let mut vehicle = Vehicle::px4(10);
        let mut set = ParamSet::new(
            VEHICLE,
            "INT_2",
            ParamValue::Int(42),
            MAV_PARAM_TYPE_INT32,
            ParamEncoding::Bytewise,
            ParamRetry::default(),
        )
        .unwrap();
        assert_eq!(set.wire_value().to_bits(), 42);
        let (result, _, sent) = run(&mut set, &mut vehicle, |k, _| k <= 2);
        assert_eq!(result.unwrap().value, ParamValue::Int(42));
        assert_eq!(sent, 3);
        assert_eq!(vehicle.params[2].2, ParamValue::Int(42));
    }

    #[test]
    fn an_echo_with_another_value_is_a_rejection_naming_the_parameter_and_both_values() {
        let mut vehicle = Vehicle::px4(10);
        let mut set = ParamSet::new(
            VEHICLE,
            "REAL_1",
            ParamValue::Real(-2.5),
            MAV_PARAM_TYPE_REAL32,
            ParamEncoding::Bytewise,
            ParamRetry::default(),
        )
        .unwrap();
        let (result, _, _) = run(&mut set, &mut vehicle, |_, _| false);
        let error = result.unwrap_err();
        assert_eq!(
            error,
            ParamError::Rejected {
                name: "REAL_1".to_string(),
                wanted: ParamValue::Real(-2.5),
                got: ParamValue::Real(0.25)
            }
        );
        assert_eq!(error.to_string(), "parameter REAL_1: set to -2.5 but the vehicle reports 0.25");
    }

    #[test]
    fn an_ardupilot_set_casts_and_tolerates_float_rounding_of_reals() {
        let mut vehicle = Vehicle {
            encoding: ParamEncoding::CCast,
            params: vec![
                ("RTL_ALT".to_string(), MAV_PARAM_TYPE_INT16, ParamValue::Int(1500)),
                ("WPNAV_SPEED".to_string(), MAV_PARAM_TYPE_REAL32, ParamValue::Real(1000.0)),
            ],
        };
        let mut set = ParamSet::new(
            VEHICLE,
            "RTL_ALT",
            ParamValue::Int(3000),
            MAV_PARAM_TYPE_INT16,
            ParamEncoding::CCast,
            ParamRetry::default(),
        )
        .unwrap();
        assert_eq!(set.wire_value(), 3000.0);
        let (result, _, _) = run(&mut set, &mut vehicle, |_, _| false);
        assert_eq!(result.unwrap().value, ParamValue::Int(3000));
        assert!(ParamValue::Real(0.1).matches(ParamValue::Real(0.1 + 1e-8)));
        assert!(!ParamValue::Real(0.1).matches(ParamValue::Real(0.1001)));
        assert!(!ParamValue::Real(f32::NAN).matches(ParamValue::Real(f32::NAN)));
    }

    #[test]
    fn values_and_names_that_cannot_be_sent_are_refused_before_sending() {
        let set = |name: &str, value, param_type| {
            ParamSet::new(VEHICLE, name, value, param_type, ParamEncoding::CCast, ParamRetry::default()).map(|_| ())
        };
        assert_eq!(
            set("FENCE_ACTION", ParamValue::Int(300), MAV_PARAM_TYPE_INT8),
            Err(ParamError::DoesNotFit {
                name: "FENCE_ACTION".to_string(),
                value: ParamValue::Int(300),
                param_type: MAV_PARAM_TYPE_INT8,
                encoding: ParamEncoding::CCast
            })
        );
        assert!(matches!(
            set("A_NAME_LONGER_THAN_16", ParamValue::Int(1), MAV_PARAM_TYPE_INT8),
            Err(ParamError::BadName { .. })
        ));
        assert!(matches!(set("", ParamValue::Int(1), MAV_PARAM_TYPE_INT8), Err(ParamError::BadName { .. })));
        // Exactly 16 characters is allowed and travels without a NUL.
        assert_eq!(set("SIXTEEN_CHARS_OK", ParamValue::Int(1), MAV_PARAM_TYPE_INT8), Ok(()));
        assert_eq!(param_name(&"SIXTEEN_CHARS_OK".into()), "SIXTEEN_CHARS_OK");
    }

    #[test]
    fn random_param_values_never_panic_any_engine() {
        let t0 = Instant::now();
        let mut rng = Rng(99);
        let mut list = ParamList::new(VEHICLE, ParamEncoding::Bytewise, ParamListConfig::default());
        let mut read = ParamRead::new(VEHICLE, ParamId::Index(3), ParamEncoding::CCast, ParamRetry::default()).unwrap();
        let mut set = ParamSet::new(
            VEHICLE,
            "X",
            ParamValue::Real(1.0),
            MAV_PARAM_TYPE_REAL32,
            ParamEncoding::Bytewise,
            ParamRetry::default(),
        )
        .unwrap();
        let mut parsed = 0;
        for k in 0..20_000_u64 {
            let now = t0 + Duration::from_millis(k);
            let mut payload = [0u8; 25];
            for byte in &mut payload {
                *byte = rng.next() as u8;
            }
            payload[24] = payload[24] % 10 + 1; // param_type in range
            if k % 5 == 0 {
                payload[8..10].copy_from_slice(b"X\0");
            }
            let Ok(message) = MavMessage::parse(MavlinkVersion::V2, PARAM_VALUE_DATA::ID, &payload) else { continue };
            parsed += 1;
            let mut out = Vec::new();
            list.on_message(VEHICLE, &message, now, &mut out);
            read.on_message(VEHICLE, &message, now, &mut out);
            set.on_message(VEHICLE, &message, now, &mut out);
            let _ = list.poll(now, &mut out);
            let _ = read.poll(now, &mut out);
            let _ = set.poll(now, &mut out);
        }
        assert!(parsed > 10_000);
    }
}
