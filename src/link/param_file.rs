//! Parameter baseline files and their comparison with a vehicle: the
//! QGroundControl `.params` format (PX4) and the Mission Planner / MAVProxy
//! `.parm` format (ArduPilot) — parsing, writing, and the diff of a
//! baseline against the values a vehicle reports.
//!
//! Pure: text in, values out. The caller reads the file and fetches the
//! vehicle's parameters (the parameter engine does that); nothing here
//! touches a file or a socket, so every rule is tested on strings.
//!
//! # Formats
//!
//! * **`.params`** (QGroundControl, `ParameterManager`): `#` comment lines,
//!   then one line per parameter with five **tab**-separated columns:
//!   vehicle id, component id, name, value, type. The type is the
//!   `MAV_PARAM_TYPE` number (6 = INT32, 9 = REAL32, …). Values of the
//!   integer types are written and parsed as integers. QGroundControl skips
//!   lines that do not split into five columns, so this parser rejects them
//!   instead of letting a baseline lose a line unnoticed.
//! * **`.parm`** (Mission Planner writes `NAME,VALUE`, MAVProxy `NAME VALUE`):
//!   `#` comment lines, then one `NAME,VALUE` or whitespace-separated
//!   `NAME VALUE` per line. There is no type column; the vehicle's
//!   `PARAM_VALUE` says the type.
//!
//! Both: names are 1–16 characters (MAVLink's `param_id` is 16 bytes) of
//! letters, digits and `_`; a name appears once per component; blank lines
//! are skipped; a line may end in `\r\n`. Errors name `file:line` and what
//! was expected there.
//!
//! # Comparison
//!
//! MAVLink carries every value in a float32 (`PARAM_VALUE.param_value`), so
//! [`values_match`] compares at that precision: integer types as integers
//! (exactly, up to the float32 rounding ArduPilot's cast encoding imposes
//! above 2^24), real and untyped values as the float32 the baseline's value
//! rounds to. A parameter the vehicle does not have is reported with
//! `actual: None`.
//!
//! # Safety-relevant parameters
//!
//! [`safety_relevant`] classifies by name, for both flavours: failsafe
//! triggers and actions (link loss, RC loss, offboard loss, battery),
//! battery thresholds, geofence, the return altitude and path, and the
//! waypoint acceptance radius (it decides how close to the structure an
//! orbit cuts). The classification lives in code rather than in marks in
//! the files so that a baseline exported from a ground station, which
//! carries no marks, is classified the same way, and a new baseline cannot
//! forget one. `firmware-config/README.md` lists the rule.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;

use mavlink::dialects::ardupilotmega::MavParamType;

/// Longest parameter name MAVLink carries (`param_id` is `char[16]`).
pub const MAX_NAME_LEN: usize = 16;

/// Which flight stack a baseline is for; fixed by the file's extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Flavour {
    /// PX4, in QGroundControl's `.params` format.
    Px4,
    /// ArduPilot, in Mission Planner / MAVProxy's `.parm` format.
    ArduPilot,
}

impl Flavour {
    /// The flavour a file's extension names: `.params` → PX4, `.parm` → ArduPilot.
    pub fn from_path(path: &Path) -> Result<Self, ParamFileError> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("params") => Ok(Flavour::Px4),
            Some("parm") => Ok(Flavour::ArduPilot),
            _ => Err(ParamFileError::UnknownExtension { file: path.display().to_string() }),
        }
    }

    /// The file extension of this flavour's format, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            Flavour::Px4 => "params",
            Flavour::ArduPilot => "parm",
        }
    }
}

/// One parameter line of a baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamEntry {
    /// Parameter name, 1–16 characters.
    pub name: String,
    /// The value (an integer for the integer types).
    pub value: f64,
    /// The MAVLink type; `None` in `.parm` files, which carry none.
    pub param_type: Option<MavParamType>,
    /// The component the parameter belongs to (1, the autopilot, in `.parm` files).
    pub component_id: u8,
    /// 1-based line number in the file it was parsed from.
    pub line: usize,
    /// Whether [`safety_relevant`] classifies the name as safety-relevant.
    pub safety: bool,
}

/// A parsed baseline file.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamFile {
    /// PX4 or ArduPilot.
    pub flavour: Flavour,
    /// The vehicle (system) id of the lines (1 in `.parm` files).
    pub system_id: u8,
    /// The parameter lines, in file order.
    pub entries: Vec<ParamEntry>,
}

/// One baseline parameter the vehicle does not hold as the baseline says.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamDiff {
    /// Parameter name.
    pub name: String,
    /// Line of the baseline that names it.
    pub line: usize,
    /// The baseline's value.
    pub expected: f64,
    /// The vehicle's value; `None` when the vehicle has no such parameter.
    pub actual: Option<f64>,
    /// Whether [`safety_relevant`] classifies the name as safety-relevant.
    pub safety_relevant: bool,
}

impl ParamDiff {
    /// True when the vehicle has no parameter of this name.
    pub fn is_missing(&self) -> bool {
        self.actual.is_none()
    }
}

/// Why a baseline file could not be read or written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamFileError {
    /// The extension does not say the format.
    #[error("{file}: expected a .params (PX4, QGroundControl) or .parm (ArduPilot) file")]
    UnknownExtension {
        /// The file.
        file: String,
    },
    /// A parameter line split into the wrong number of columns.
    #[error("{file}:{line}: expected {expected}, found {found} column(s)")]
    Columns {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What the line should have held.
        expected: &'static str,
        /// How many columns it had.
        found: usize,
    },
    /// A column that should hold a number does not.
    #[error("{file}:{line}: {field} {text:?} is not {expected}")]
    BadNumber {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Which column (`value of NAME`, `vehicle id`, …).
        field: String,
        /// The text found.
        text: String,
        /// What was expected there.
        expected: &'static str,
    },
    /// A name longer than MAVLink's 16 characters.
    #[error("{file}:{line}: parameter name {name} is {length} characters; MAVLink carries at most 16")]
    NameTooLong {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The name.
        name: String,
        /// Its length in characters.
        length: usize,
    },
    /// A name that is empty or holds characters other than letters, digits and `_`.
    #[error("{file}:{line}: parameter name {name:?} is not 1-16 letters, digits and '_'")]
    BadName {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The name.
        name: String,
    },
    /// A name given twice for the same component.
    #[error("{file}:{line}: {name} was already set on line {first_line}")]
    Duplicate {
        /// The file.
        file: String,
        /// 1-based line number of the repeat.
        line: usize,
        /// The name.
        name: String,
        /// Where it was first set.
        first_line: usize,
    },
    /// A type column that is no MAV_PARAM_TYPE.
    #[error(
        "{file}:{line}: type {code:?} is not a MAV_PARAM_TYPE (1 UINT8, 2 INT8, 3 UINT16, 4 INT16, \
         5 UINT32, 6 INT32, 7 UINT64, 8 INT64, 9 REAL32, 10 REAL64)"
    )]
    UnknownType {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The text of the type column.
        code: String,
    },
    /// A value outside what its type holds.
    #[error("{file}:{line}: {name} = {value} does not fit its type {param_type:?}")]
    OutOfRange {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The name.
        name: String,
        /// The value.
        value: f64,
        /// The type it must fit.
        param_type: MavParamType,
    },
    /// A `.params` line for another vehicle than the first line's.
    #[error("{file}:{line}: vehicle id {found} differs from {first}, the first parameter line's")]
    MixedVehicles {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// This line's vehicle id.
        found: u8,
        /// The first parameter line's.
        first: u8,
    },
    /// A file without a single parameter line.
    #[error("{file}: no parameter lines (only comments or blank lines)")]
    Empty {
        /// The file.
        file: String,
    },
    /// Writing a `.params` file needs every entry's type.
    #[error("{name} (line {line}) has no MAVLink type; a QGroundControl .params file needs one")]
    MissingType {
        /// The name.
        name: String,
        /// Its line in the file it came from.
        line: usize,
    },
}

impl ParamFile {
    /// Parses `text`, the contents of the file at `path`; the extension
    /// says the format (`.params` PX4, `.parm` ArduPilot) and errors name
    /// the path. Nothing is read from disk.
    pub fn parse(path: &Path, text: &str) -> Result<Self, ParamFileError> {
        Self::parse_as(Flavour::from_path(path)?, &path.display().to_string(), text)
    }

    /// Parses `text` in `flavour`'s format; `source` names it in errors.
    pub fn parse_as(flavour: Flavour, source: &str, text: &str) -> Result<Self, ParamFileError> {
        let mut file = ParamFile { flavour, system_id: 1, entries: Vec::new() };
        let mut first_line_of: HashMap<(u8, String), usize> = HashMap::new();
        let mut first_system: Option<u8> = None;
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let content = raw.trim_end_matches('\r');
            if content.trim().is_empty() || content.trim_start().starts_with('#') {
                continue;
            }
            let at = At { file: source, line };
            let (system_id, entry) = match flavour {
                Flavour::Px4 => at.qgc_line(content)?,
                Flavour::ArduPilot => (1, at.parm_line(content)?),
            };
            match first_system {
                None => {
                    first_system = Some(system_id);
                    file.system_id = system_id;
                }
                Some(first) if first != system_id => {
                    return Err(ParamFileError::MixedVehicles {
                        file: source.to_string(),
                        line,
                        found: system_id,
                        first,
                    });
                }
                Some(_) => {}
            }
            if let Some(&first_line) = first_line_of.get(&(entry.component_id, entry.name.clone())) {
                return Err(ParamFileError::Duplicate { file: source.to_string(), line, name: entry.name, first_line });
            }
            first_line_of.insert((entry.component_id, entry.name.clone()), line);
            file.entries.push(entry);
        }
        if file.entries.is_empty() {
            return Err(ParamFileError::Empty { file: source.to_string() });
        }
        Ok(file)
    }

    /// The entry named `name` (the first component's, if several have one).
    pub fn get(&self, name: &str) -> Option<&ParamEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The file in its flavour's format ([`write_qgc_params`] or [`write_parm`]).
    pub fn to_text(&self) -> Result<String, ParamFileError> {
        match self.flavour {
            Flavour::Px4 => write_qgc_params(self),
            Flavour::ArduPilot => Ok(write_parm(self)),
        }
    }
}

/// Where a line is, for error messages, and the per-line parsers.
struct At<'a> {
    file: &'a str,
    line: usize,
}

impl At<'_> {
    /// `VEHICLE\tCOMPONENT\tNAME\tVALUE\tTYPE` → (vehicle id, entry).
    fn qgc_line(&self, content: &str) -> Result<(u8, ParamEntry), ParamFileError> {
        let columns: Vec<&str> = content.split('\t').map(str::trim).collect();
        let [system, component, name, value, code] = columns[..] else {
            return Err(ParamFileError::Columns {
                file: self.file.to_string(),
                line: self.line,
                expected: "5 tab-separated columns: vehicle id, component id, name, value, type",
                found: columns.len(),
            });
        };
        let system_id = self.id(system, "vehicle id")?;
        let component_id = self.id(component, "component id")?;
        let name = self.name(name)?;
        let param_type = code.parse::<u8>().ok().and_then(param_type_from_code).ok_or_else(|| {
            ParamFileError::UnknownType { file: self.file.to_string(), line: self.line, code: code.to_string() }
        })?;
        let value = self.typed_value(&name, value, param_type)?;
        let safety = safety_relevant(&name);
        Ok((system_id, ParamEntry { name, value, param_type: Some(param_type), component_id, line: self.line, safety }))
    }

    /// `NAME,VALUE` or `NAME VALUE` → entry.
    fn parm_line(&self, content: &str) -> Result<ParamEntry, ParamFileError> {
        let columns: Vec<&str> = if content.contains(',') {
            content.split(',').map(str::trim).collect()
        } else {
            content.split_whitespace().collect()
        };
        let [name, value] = columns[..] else {
            return Err(ParamFileError::Columns {
                file: self.file.to_string(),
                line: self.line,
                expected: "2 columns: NAME,VALUE or NAME VALUE",
                found: columns.len(),
            });
        };
        let name = self.name(name)?;
        let value = self.real(&name, value)?;
        let safety = safety_relevant(&name);
        Ok(ParamEntry { name, value, param_type: None, component_id: 1, line: self.line, safety })
    }

    fn id(&self, text: &str, field: &str) -> Result<u8, ParamFileError> {
        text.parse::<u8>().map_err(|_| self.bad_number(field.to_string(), text, "a MAVLink id (0-255)"))
    }

    fn name(&self, text: &str) -> Result<String, ParamFileError> {
        let length = text.chars().count();
        if length > MAX_NAME_LEN {
            return Err(ParamFileError::NameTooLong {
                file: self.file.to_string(),
                line: self.line,
                name: text.to_string(),
                length,
            });
        }
        if length == 0 || !text.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(ParamFileError::BadName {
                file: self.file.to_string(),
                line: self.line,
                name: text.to_string(),
            });
        }
        Ok(text.to_string())
    }

    /// A value of a known type: integers for the integer types, in range.
    fn typed_value(&self, name: &str, text: &str, param_type: MavParamType) -> Result<f64, ParamFileError> {
        let value = match integer_range(param_type) {
            Some((min, max)) => {
                let integer = text.parse::<i128>().map_err(|_| {
                    self.bad_number(format!("value of {name}"), text, "an integer (its type is an integer)")
                })?;
                if integer < min || integer > max {
                    return Err(self.out_of_range(name, integer as f64, param_type));
                }
                integer as f64
            }
            None => {
                let value = self.real(name, text)?;
                if param_type == MavParamType::MAV_PARAM_TYPE_REAL32 && value.abs() > f64::from(f32::MAX) {
                    return Err(self.out_of_range(name, value, param_type));
                }
                value
            }
        };
        Ok(value)
    }

    fn real(&self, name: &str, text: &str) -> Result<f64, ParamFileError> {
        match text.parse::<f64>() {
            Ok(value) if value.is_finite() => Ok(value),
            _ => Err(self.bad_number(format!("value of {name}"), text, "a finite number")),
        }
    }

    fn bad_number(&self, field: String, text: &str, expected: &'static str) -> ParamFileError {
        ParamFileError::BadNumber {
            file: self.file.to_string(),
            line: self.line,
            field,
            text: text.to_string(),
            expected,
        }
    }

    fn out_of_range(&self, name: &str, value: f64, param_type: MavParamType) -> ParamFileError {
        ParamFileError::OutOfRange {
            file: self.file.to_string(),
            line: self.line,
            name: name.to_string(),
            value,
            param_type,
        }
    }
}

/// The MAV_PARAM_TYPE with number `code` (1–10).
pub fn param_type_from_code(code: u8) -> Option<MavParamType> {
    use MavParamType::*;
    Some(match code {
        1 => MAV_PARAM_TYPE_UINT8,
        2 => MAV_PARAM_TYPE_INT8,
        3 => MAV_PARAM_TYPE_UINT16,
        4 => MAV_PARAM_TYPE_INT16,
        5 => MAV_PARAM_TYPE_UINT32,
        6 => MAV_PARAM_TYPE_INT32,
        7 => MAV_PARAM_TYPE_UINT64,
        8 => MAV_PARAM_TYPE_INT64,
        9 => MAV_PARAM_TYPE_REAL32,
        10 => MAV_PARAM_TYPE_REAL64,
        _ => return None,
    })
}

/// The MAV_PARAM_TYPE number of `param_type`, as the `.params` type column writes it.
pub fn param_type_code(param_type: MavParamType) -> u8 {
    use MavParamType::*;
    match param_type {
        MAV_PARAM_TYPE_UINT8 => 1,
        MAV_PARAM_TYPE_INT8 => 2,
        MAV_PARAM_TYPE_UINT16 => 3,
        MAV_PARAM_TYPE_INT16 => 4,
        MAV_PARAM_TYPE_UINT32 => 5,
        MAV_PARAM_TYPE_INT32 => 6,
        MAV_PARAM_TYPE_UINT64 => 7,
        MAV_PARAM_TYPE_INT64 => 8,
        MAV_PARAM_TYPE_REAL32 => 9,
        MAV_PARAM_TYPE_REAL64 => 10,
    }
}

/// The values an integer type holds; `None` for the real types.
fn integer_range(param_type: MavParamType) -> Option<(i128, i128)> {
    use MavParamType::*;
    Some(match param_type {
        MAV_PARAM_TYPE_UINT8 => (0, i128::from(u8::MAX)),
        MAV_PARAM_TYPE_INT8 => (i128::from(i8::MIN), i128::from(i8::MAX)),
        MAV_PARAM_TYPE_UINT16 => (0, i128::from(u16::MAX)),
        MAV_PARAM_TYPE_INT16 => (i128::from(i16::MIN), i128::from(i16::MAX)),
        MAV_PARAM_TYPE_UINT32 => (0, i128::from(u32::MAX)),
        MAV_PARAM_TYPE_INT32 => (i128::from(i32::MIN), i128::from(i32::MAX)),
        MAV_PARAM_TYPE_UINT64 => (0, i128::from(u64::MAX)),
        MAV_PARAM_TYPE_INT64 => (i128::from(i64::MIN), i128::from(i64::MAX)),
        MAV_PARAM_TYPE_REAL32 | MAV_PARAM_TYPE_REAL64 => return None,
    })
}

/// A value as its type writes it: integers without a fraction, reals in
/// the shortest form that parses back to the same `f64`.
fn format_value(value: f64, param_type: Option<MavParamType>) -> String {
    match param_type.and_then(integer_range) {
        Some(_) => format!("{}", value as i128),
        None => format!("{value}"),
    }
}

/// The file in QGroundControl's `.params` format (the header QGroundControl
/// writes, then one tab-separated line per entry). Comments are not kept.
/// Fails if an entry has no type, as entries parsed from `.parm` files do.
pub fn write_qgc_params(file: &ParamFile) -> Result<String, ParamFileError> {
    let mut text =
        format!("# Onboard parameters for Vehicle {}\n#\n# Vehicle-Id Component-Id Name Value Type\n", file.system_id);
    for entry in &file.entries {
        let param_type = entry
            .param_type
            .ok_or_else(|| ParamFileError::MissingType { name: entry.name.clone(), line: entry.line })?;
        let _ = writeln!(
            text,
            "{}\t{}\t{}\t{}\t{}",
            file.system_id,
            entry.component_id,
            entry.name,
            format_value(entry.value, Some(param_type)),
            param_type_code(param_type)
        );
    }
    Ok(text)
}

/// The file in Mission Planner's `.parm` format (`NAME,VALUE` lines, which
/// MAVProxy also loads). Types and component ids are not kept; comments
/// neither.
pub fn write_parm(file: &ParamFile) -> String {
    let mut text = String::from("# ArduPilot parameters (NAME,VALUE)\n");
    for entry in &file.entries {
        let _ = writeln!(text, "{},{}", entry.name, format_value(entry.value, entry.param_type));
    }
    text
}

/// Whether a vehicle's `actual` value is the baseline's `expected` one, as
/// MAVLink can carry it: integer types exactly (or, above 2^24, as the same
/// float32, the precision ArduPilot's cast encoding leaves), real and
/// untyped values as the same float32. NaN and infinities never match.
pub fn values_match(expected: f64, actual: f64, param_type: Option<MavParamType>) -> bool {
    if !actual.is_finite() || !expected.is_finite() {
        return false;
    }
    // `as f32` rounds to nearest: the value a PARAM_SET of `expected` stores.
    let same_float32 = expected as f32 == actual as f32;
    match param_type.and_then(integer_range) {
        Some(_) => expected == actual || (expected.abs() > f64::from(1u32 << 24) && same_float32),
        None => same_float32,
    }
}

/// The baseline entries the vehicle does not hold as the baseline says, in
/// file order: a different value (see [`values_match`]) or no such
/// parameter (`actual: None`). `vehicle` maps names to decoded values (the
/// parameter engine decodes PX4's bytewise and ArduPilot's cast integers).
/// Entries of every component are compared with the one map; a file that
/// mixes components should be split by the caller (filter `entries` on
/// `component_id`).
pub fn diff(baseline: &ParamFile, vehicle: &BTreeMap<String, f64>) -> Vec<ParamDiff> {
    baseline
        .entries
        .iter()
        .filter_map(|entry| {
            let actual = vehicle.get(&entry.name).copied();
            let matches = actual.is_some_and(|a| values_match(entry.value, a, entry.param_type));
            (!matches).then(|| ParamDiff {
                name: entry.name.clone(),
                line: entry.line,
                expected: entry.value,
                actual,
                safety_relevant: entry.safety,
            })
        })
        .collect()
}

/// Parameters whose value decides what the vehicle does when something
/// goes wrong, or how close it flies to the structure. Exact names first,
/// then name families.
const SAFETY_NAMES: &[&str] = &[
    // PX4 link loss (ground station, RC, offboard control).
    "COM_DL_LOSS_T",
    "NAV_DLL_ACT",
    "COM_RC_LOSS_T",
    "NAV_RCL_ACT",
    "COM_RCL_EXCEPT",
    "COM_OF_LOSS_T",
    "COM_OBL_ACT",
    "COM_OBL_RC_ACT",
    // PX4 battery failsafe.
    "COM_LOW_BAT_ACT",
    "COM_BAT_ACT_T",
    "BAT_LOW_THR",
    "BAT_CRIT_THR",
    "BAT_EMERGEN_THR",
    // Acceptance radius: how far from a waypoint an orbit may cut, toward the structure.
    "NAV_ACC_RAD",
    "NAV_MC_ALT_RAD",
    "WPNAV_RADIUS",
];

/// Name prefixes of safety-relevant families: PX4 geofence (`GF_`),
/// ArduPilot fence (`FENCE_`), return mode in both (`RTL_`), ArduPilot
/// failsafes (`FS_`: GCS, throttle, EKF, options).
const SAFETY_PREFIXES: &[&str] = &["GF_", "FENCE_", "RTL_", "FS_"];

/// Whether `name` is safety-relevant (see the module documentation): a
/// failsafe trigger or action, a battery threshold, a geofence limit, a
/// return-mode setting, or a waypoint acceptance radius. Covers PX4 and
/// ArduPilot names, including ArduPilot's numbered battery monitors
/// (`BATT2_FS_LOW_ACT`).
pub fn safety_relevant(name: &str) -> bool {
    SAFETY_NAMES.contains(&name)
        || SAFETY_PREFIXES.iter().any(|p| name.starts_with(p))
        || is_ardupilot_battery_failsafe(name)
}

/// `BATT_` or `BATTn_` followed by `FS_` (actions, voltage source), `LOW_`
/// or `CRT_` (thresholds and timers).
fn is_ardupilot_battery_failsafe(name: &str) -> bool {
    let Some(rest) = name.strip_prefix("BATT") else {
        return false;
    };
    let rest = rest.trim_start_matches(|c: char| c.is_ascii_digit());
    ["_FS_", "_LOW_", "_CRT_"].iter().any(|p| rest.starts_with(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    const PX4_SAMPLE: &str = "# Onboard parameters for Vehicle 1\n\
        #\n\
        # Vehicle-Id Component-Id Name Value Type\n\
        1\t1\tNAV_ACC_RAD\t1\t9\n\
        # a reason\n\
        1\t1\tNAV_DLL_ACT\t2\t6\n\
        \n\
        1\t1\tMPC_XY_CRUISE\t4.5\t9\n";

    fn px4(text: &str) -> Result<ParamFile, ParamFileError> {
        ParamFile::parse(Path::new("base.params"), text)
    }

    fn parm(text: &str) -> Result<ParamFile, ParamFileError> {
        ParamFile::parse(Path::new("base.parm"), text)
    }

    #[test]
    fn a_qgc_params_file_parses_with_types_lines_and_safety() {
        let file = px4(PX4_SAMPLE).unwrap();
        assert_eq!(file.flavour, Flavour::Px4);
        assert_eq!(file.system_id, 1);
        let names: Vec<&str> = file.entries.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["NAV_ACC_RAD", "NAV_DLL_ACT", "MPC_XY_CRUISE"]);
        let dll = file.get("NAV_DLL_ACT").unwrap();
        assert_eq!(
            (dll.value, dll.param_type, dll.line, dll.safety),
            (2.0, Some(MavParamType::MAV_PARAM_TYPE_INT32), 6, true)
        );
        let cruise = file.get("MPC_XY_CRUISE").unwrap();
        assert_eq!((cruise.value, cruise.line, cruise.safety), (4.5, 8, false));
    }

    #[test]
    fn parm_files_take_commas_or_whitespace_and_windows_line_ends() {
        let file =
            parm("# comment\r\nFENCE_ENABLE,1\r\nWPNAV_SPEED   400.5\r\nRTL_ALT\t6000\r\nSR2_EXTRA1, 10\r\n").unwrap();
        assert_eq!(file.flavour, Flavour::ArduPilot);
        let values: Vec<(&str, f64, usize)> = file.entries.iter().map(|e| (e.name.as_str(), e.value, e.line)).collect();
        assert_eq!(
            values,
            [("FENCE_ENABLE", 1.0, 2), ("WPNAV_SPEED", 400.5, 3), ("RTL_ALT", 6000.0, 4), ("SR2_EXTRA1", 10.0, 5)]
        );
        assert!(file.entries.iter().all(|e| e.param_type.is_none() && e.component_id == 1));
    }

    #[test]
    fn the_extension_picks_the_format_and_others_are_refused() {
        assert_eq!(Flavour::from_path(Path::new("a/b.params")), Ok(Flavour::Px4));
        assert_eq!(Flavour::from_path(Path::new("b.parm")), Ok(Flavour::ArduPilot));
        let err = ParamFile::parse(Path::new("x/base.txt"), "A,1").unwrap_err();
        assert_eq!(err, ParamFileError::UnknownExtension { file: "x/base.txt".into() });
        assert!(err.to_string().contains(".params (PX4"), "{err}");
    }

    #[test]
    fn a_qgc_line_with_the_wrong_column_count_names_file_line_and_the_columns_expected() {
        let err = px4("# header\n1\t1\tNAV_ACC_RAD\t1\n").unwrap_err();
        assert!(matches!(err, ParamFileError::Columns { line: 2, found: 4, .. }), "{err:?}");
        let message = err.to_string();
        assert!(message.starts_with("base.params:2: expected 5 tab-separated columns"), "{message}");
        // Spaces instead of tabs are what QGroundControl would silently skip.
        assert!(matches!(px4("1 1 NAV_ACC_RAD 1 9\n"), Err(ParamFileError::Columns { line: 1, found: 1, .. })));
    }

    #[test]
    fn a_parm_line_with_the_wrong_column_count_is_refused() {
        let err = parm("FENCE_ENABLE,1\nFENCE_RADIUS,300,2\n").unwrap_err();
        assert!(matches!(err, ParamFileError::Columns { line: 2, found: 3, .. }), "{err:?}");
        assert!(err.to_string().starts_with("base.parm:2: expected 2 columns"), "{err}");
        assert!(matches!(parm("FENCE_ENABLE\n"), Err(ParamFileError::Columns { line: 1, found: 1, .. })));
    }

    #[test]
    fn a_bad_number_names_the_parameter_and_what_was_expected() {
        let err = parm("RTL_ALT,sixty\n").unwrap_err();
        assert_eq!(err.to_string(), "base.parm:1: value of RTL_ALT \"sixty\" is not a finite number");
        assert!(matches!(parm("RTL_ALT,nan\n"), Err(ParamFileError::BadNumber { .. })));
        assert!(matches!(parm("RTL_ALT,inf\n"), Err(ParamFileError::BadNumber { .. })));
        let err = px4("1\t1\tNAV_DLL_ACT\t2.5\t6\n").unwrap_err();
        assert!(err.to_string().contains("is not an integer (its type is an integer)"), "{err}");
        let err = px4("one\t1\tNAV_DLL_ACT\t2\t6\n").unwrap_err();
        assert!(err.to_string().contains("vehicle id \"one\" is not a MAVLink id"), "{err}");
    }

    #[test]
    fn integer_values_must_fit_their_type() {
        let err = px4("1\t1\tSOME_INT8\t128\t2\n").unwrap_err();
        assert!(matches!(err, ParamFileError::OutOfRange { line: 1, .. }), "{err:?}");
        assert!(matches!(px4("1\t1\tSOME_U8\t-1\t1\n"), Err(ParamFileError::OutOfRange { .. })));
        assert!(matches!(px4("1\t1\tSOME_F\t1e39\t9\n"), Err(ParamFileError::OutOfRange { .. })));
        let ok = px4("1\t1\tSOME_I32\t-2147483648\t6\n1\t1\tSOME_U32\t4294967295\t5\n").unwrap();
        assert_eq!(ok.entries[0].value, -2_147_483_648.0);
        assert_eq!(ok.entries[1].value, 4_294_967_295.0);
    }

    #[test]
    fn names_longer_than_sixteen_characters_or_with_odd_characters_are_refused() {
        let err = parm("ABCDEFGHIJKLMNOPQ,1\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "base.parm:1: parameter name ABCDEFGHIJKLMNOPQ is 17 characters; MAVLink carries at most 16"
        );
        assert!(parm("ABCDEFGHIJKLMNOP,1\n").is_ok(), "16 characters fit");
        assert!(matches!(parm("RTL-ALT,1\n"), Err(ParamFileError::BadName { .. })));
        assert!(matches!(parm(",1\n"), Err(ParamFileError::BadName { .. })));
    }

    #[test]
    fn a_duplicate_name_names_both_lines() {
        let err = parm("FENCE_ENABLE,1\n# again\nFENCE_ENABLE,0\n").unwrap_err();
        assert_eq!(err.to_string(), "base.parm:3: FENCE_ENABLE was already set on line 1");
        // The same name in another component is another parameter.
        assert!(px4("1\t1\tCAM_MODE\t1\t6\n1\t100\tCAM_MODE\t2\t6\n").is_ok());
    }

    #[test]
    fn an_unknown_type_code_is_refused() {
        let err = px4("1\t1\tNAV_ACC_RAD\t1\t11\n").unwrap_err();
        assert!(matches!(err, ParamFileError::UnknownType { line: 1, .. }), "{err:?}");
        assert!(err.to_string().contains("9 REAL32"), "{err}");
        assert!(matches!(px4("1\t1\tNAV_ACC_RAD\t1\tfloat\n"), Err(ParamFileError::UnknownType { .. })));
    }

    #[test]
    fn lines_for_two_vehicles_and_files_without_parameters_are_refused() {
        let err = px4("1\t1\tA\t1\t6\n2\t1\tB\t1\t6\n").unwrap_err();
        assert_eq!(err.to_string(), "base.params:2: vehicle id 2 differs from 1, the first parameter line's");
        assert_eq!(parm("# only\n\n").unwrap_err(), ParamFileError::Empty { file: "base.parm".into() });
    }

    #[test]
    fn both_writers_round_trip_what_the_parsers_read() {
        let original = px4("1\t1\tA_I32\t-7\t6\n1\t1\tA_F\t0.15000000596046448\t9\n1\t100\tA_U8\t255\t1\n").unwrap();
        let again = px4(&write_qgc_params(&original).unwrap()).unwrap();
        let key = |f: &ParamFile| -> Vec<(String, f64, Option<MavParamType>, u8)> {
            f.entries.iter().map(|e| (e.name.clone(), e.value, e.param_type, e.component_id)).collect()
        };
        assert_eq!(key(&again), key(&original));
        assert!(write_qgc_params(&original).unwrap().contains("1\t1\tA_I32\t-7\t6\n"));

        let original = parm("WPNAV_SPEED,400.5\nRTL_ALT 6000\nBATT_LOW_VOLT,14.4\n").unwrap();
        let text = write_parm(&original);
        assert!(text.contains("RTL_ALT,6000\n") && text.contains("BATT_LOW_VOLT,14.4\n"), "{text}");
        assert_eq!(key(&parm(&text).unwrap()), key(&original));
        assert_eq!(original.to_text().unwrap(), text);
    }

    #[test]
    fn a_parm_file_cannot_be_written_as_qgc_params_without_types() {
        let file = parm("RTL_ALT,6000\n").unwrap();
        assert_eq!(
            write_qgc_params(&file).unwrap_err(),
            ParamFileError::MissingType { name: "RTL_ALT".into(), line: 1 }
        );
    }

    #[test]
    fn values_match_at_float32_precision_and_integers_exactly() {
        use MavParamType::{MAV_PARAM_TYPE_INT32 as I32, MAV_PARAM_TYPE_REAL32 as F32};
        // 0.15 as the vehicle stores it (float32) is 0.15000000596...
        assert!(values_match(0.15, f64::from(0.15f32), Some(F32)));
        assert!(values_match(0.15, f64::from(0.15f32), None));
        assert!(!values_match(0.15, 0.1501, Some(F32)));
        assert!(
            !values_match(0.15, f64::from(f32::from_bits(0.15f32.to_bits() + 1)), Some(F32)),
            "one ulp off is another value"
        );
        assert!(values_match(10.0, 10.0, Some(I32)));
        assert!(!values_match(10.0, 11.0, Some(I32)));
        // Above 2^24 ArduPilot's float cast cannot carry every integer.
        let big = 16_777_217.0;
        assert!(values_match(big, f64::from(big as f32), Some(I32)));
        assert!(!values_match(1.0, f64::NAN, None));
    }

    #[test]
    fn the_diff_reports_different_and_missing_parameters_in_file_order() {
        let baseline = px4(PX4_SAMPLE).unwrap();
        let vehicle: BTreeMap<String, f64> =
            [("NAV_ACC_RAD".to_string(), 10.0), ("MPC_XY_CRUISE".to_string(), f64::from(4.5f32))].into();
        let found = diff(&baseline, &vehicle);
        assert_eq!(
            found,
            [
                ParamDiff {
                    name: "NAV_ACC_RAD".into(),
                    line: 4,
                    expected: 1.0,
                    actual: Some(10.0),
                    safety_relevant: true
                },
                ParamDiff { name: "NAV_DLL_ACT".into(), line: 6, expected: 2.0, actual: None, safety_relevant: true },
            ]
        );
        assert!(!found[0].is_missing() && found[1].is_missing());
        let all: BTreeMap<String, f64> = baseline.entries.iter().map(|e| (e.name.clone(), e.value)).collect();
        assert!(diff(&baseline, &all).is_empty());
    }

    #[test]
    fn safety_relevance_covers_failsafes_batteries_fences_returns_and_acceptance_radii() {
        for name in [
            "NAV_DLL_ACT",
            "COM_DL_LOSS_T",
            "COM_OBL_RC_ACT",
            "COM_LOW_BAT_ACT",
            "BAT_CRIT_THR",
            "GF_ACTION",
            "GF_MAX_HOR_DIST",
            "RTL_RETURN_ALT",
            "RTL_ALT",
            "RTL_CONE_SLOPE",
            "NAV_ACC_RAD",
            "WPNAV_RADIUS",
            "FS_GCS_ENABLE",
            "FS_OPTIONS",
            "FENCE_ACTION",
            "BATT_FS_LOW_ACT",
            "BATT2_FS_CRT_ACT",
            "BATT_LOW_VOLT",
            "BATT_CRT_MAH",
        ] {
            assert!(safety_relevant(name), "{name} should be safety-relevant");
        }
        for name in [
            "MAV_1_CONFIG",
            "SER_TEL2_BAUD",
            "MPC_XY_CRUISE",
            "TRIG_MODE",
            "SERIAL2_BAUD",
            "SR2_EXTRA1",
            "CAM1_TYPE",
            "BATT_CAPACITY",
            "BATT_MONITOR",
            "WPNAV_SPEED",
        ] {
            assert!(!safety_relevant(name), "{name} should not be safety-relevant");
        }
    }
}
