//! The vehicle's parameters: a PX4-like (or ArduCopter-like) table with
//! types, the two wire encodings, and persistence between runs.
//!
//! MAVLink carries every parameter in a `float` field. PX4 sends integer
//! parameters *bytewise* (the int32's four bytes reinterpreted as the
//! float), ArduPilot *casts* (the integer's value converted to float); a
//! ground station must decode each flavour the way it was encoded.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mavlink::dialects::ardupilotmega::{MavParamType, PARAM_VALUE_DATA};

use crate::config::Flavour;

/// One parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Name, at most 16 characters.
    pub name: String,
    /// MAVLink type.
    pub kind: MavParamType,
    /// Current value.
    pub value: f64,
}

/// The whole table, in a fixed order (the index is the position).
#[derive(Debug, Clone)]
pub struct ParamTable {
    params: Vec<Param>,
    flavour: Flavour,
    persist_to: Option<PathBuf>,
}

/// Why a PARAM_SET was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ParamError {
    /// No such name.
    #[error("no parameter named {0}")]
    Unknown(String),
    /// The value does not fit the type.
    #[error("value {value} does not fit {name} ({kind:?})")]
    OutOfRange {
        /// Name.
        name: String,
        /// Decoded value.
        value: f64,
        /// Type.
        kind: MavParamType,
    },
}

fn px4_defaults() -> Vec<(&'static str, MavParamType, f64)> {
    use MavParamType::{MAV_PARAM_TYPE_INT32 as I, MAV_PARAM_TYPE_REAL32 as F};
    vec![
        ("BAT_CRIT_THR", F, 0.07),
        ("BAT_EMERGEN_THR", F, 0.05),
        ("BAT_LOW_THR", F, 0.15),
        ("CAM_CAP_FBACK", I, 0.0),
        ("COM_DISARM_LAND", F, 2.0),
        ("COM_DISARM_PRFLT", F, 10.0),
        ("COM_DL_LOSS_T", I, 10.0),
        ("COM_LOW_BAT_ACT", I, 0.0),
        ("COM_OBL_RC_ACT", I, 0.0),
        ("COM_OF_LOSS_T", F, 1.0),
        ("GF_ACTION", I, 2.0),
        ("GF_MAX_HOR_DIST", F, 0.0),
        ("GF_MAX_VER_DIST", F, 0.0),
        ("MAV_1_CONFIG", I, 0.0),
        ("MAV_1_FORWARD", I, 0.0),
        ("MAV_1_MODE", I, 2.0),
        ("MAV_1_RATE", I, 0.0),
        ("MAV_SYS_ID", I, 1.0),
        ("MIS_DIST_1WP", F, 10000.0),
        ("MIS_TAKEOFF_ALT", F, 2.5),
        ("MIS_YAW_ERR", F, 12.0),
        ("MIS_YAW_TMT", F, -1.0),
        ("MPC_ACC_HOR", F, 3.0),
        ("MPC_LAND_SPEED", F, 0.7),
        ("MPC_XY_CRUISE", F, 5.0),
        ("MPC_YAWRAUTO_MAX", F, 45.0),
        ("MPC_Z_VEL_MAX_DN", F, 1.5),
        ("MPC_Z_VEL_MAX_UP", F, 3.0),
        ("NAV_ACC_RAD", F, 10.0),
        ("NAV_DLL_ACT", I, 0.0),
        ("NAV_MC_ALT_RAD", F, 0.8),
        ("RTL_CONE_ANG", I, 45.0),
        ("RTL_DESCEND_ALT", F, 30.0),
        ("RTL_RETURN_ALT", F, 60.0),
        ("SER_TEL2_BAUD", I, 921600.0),
        ("TRIG_INTERFACE", I, 3.0),
        ("TRIG_MODE", I, 0.0),
    ]
}

fn ardupilot_defaults() -> Vec<(&'static str, MavParamType, f64)> {
    use MavParamType::{MAV_PARAM_TYPE_INT8 as I8, MAV_PARAM_TYPE_INT16 as I16, MAV_PARAM_TYPE_REAL32 as F};
    vec![
        ("BATT_CAPACITY", MavParamType::MAV_PARAM_TYPE_INT32, 22000.0),
        ("BATT_CRT_VOLT", F, 0.0),
        ("BATT_FS_CRT_ACT", I8, 1.0),
        ("BATT_FS_LOW_ACT", I8, 2.0),
        ("BATT_FS_VOLTSRC", I8, 0.0),
        ("BATT_LOW_MAH", MavParamType::MAV_PARAM_TYPE_INT32, 0.0),
        ("BATT_LOW_VOLT", F, 10.5),
        ("CAM1_TYPE", I8, 0.0),
        ("FENCE_ACTION", I8, 1.0),
        ("FENCE_ALT_MAX", F, 100.0),
        ("FENCE_ENABLE", I8, 0.0),
        ("FENCE_RADIUS", F, 300.0),
        ("FENCE_TYPE", I8, 7.0),
        ("FS_GCS_ENABLE", I8, 0.0),
        ("FS_GCS_TIMEOUT", F, 5.0),
        ("FS_OPTIONS", MavParamType::MAV_PARAM_TYPE_INT32, 16.0),
        ("RTL_ALT", I16, 1500.0),
        ("RTL_CONE_SLOPE", F, 3.0),
        ("SERIAL2_BAUD", MavParamType::MAV_PARAM_TYPE_INT32, 57.0),
        ("SERIAL2_PROTOCOL", I8, 2.0),
        ("SR2_EXT_STAT", I16, 0.0),
        ("SR2_EXTRA1", I16, 0.0),
        ("SR2_EXTRA2", I16, 0.0),
        ("SR2_EXTRA3", I16, 0.0),
        ("SR2_POSITION", I16, 0.0),
        ("SR2_RAW_SENS", I16, 0.0),
        ("SR2_RC_CHAN", I16, 0.0),
        ("SYSID_THISMAV", I16, 1.0),
        ("WPNAV_ACCEL", F, 250.0),
        ("WPNAV_RADIUS", F, 200.0),
        ("WPNAV_SPEED", F, 1000.0),
        ("WPNAV_SPEED_DN", F, 150.0),
        ("WPNAV_SPEED_UP", F, 250.0),
        ("WP_YAW_BEHAVIOR", I8, 2.0),
    ]
}

impl ParamTable {
    /// The flavour's default table, overlaid with values persisted at `persist_to`.
    pub fn new(flavour: Flavour, persist_to: Option<PathBuf>) -> Self {
        let defaults = match flavour {
            Flavour::Px4 => px4_defaults(),
            Flavour::Ardupilot => ardupilot_defaults(),
        };
        let mut params: Vec<Param> =
            defaults.into_iter().map(|(name, kind, value)| Param { name: name.to_string(), kind, value }).collect();
        if let Some(saved) = persist_to.as_deref().and_then(load_saved) {
            for p in &mut params {
                if let Some(v) = saved.get(&p.name) {
                    p.value = *v;
                }
            }
        }
        ParamTable { params, flavour, persist_to }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// True if there are none.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Value by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.params.iter().find(|p| p.name == name).map(|p| p.value)
    }

    /// Index by name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }

    /// The PARAM_VALUE for parameter `index`.
    pub fn value_message(&self, index: usize) -> Option<PARAM_VALUE_DATA> {
        let p = self.params.get(index)?;
        Some(PARAM_VALUE_DATA {
            param_value: encode(self.flavour, p.kind, p.value),
            param_count: self.params.len() as u16,
            param_index: index as u16,
            param_id: p.name.as_str().into(),
            param_type: p.kind,
        })
    }

    /// Applies a PARAM_SET (wire value as sent) and returns the index. The
    /// wire type is ignored for decoding, as PX4 does: the stored type wins.
    pub fn set(&mut self, name: &str, wire_value: f32) -> Result<usize, ParamError> {
        let index = self.index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let kind = self.params[index].kind;
        let value = decode(self.flavour, kind, wire_value);
        if !value.is_finite() || !fits(kind, value) {
            return Err(ParamError::OutOfRange { name: name.to_string(), value, kind });
        }
        self.params[index].value = value;
        self.persist();
        Ok(index)
    }

    fn persist(&self) {
        if let Some(path) = &self.persist_to {
            let map: BTreeMap<&str, f64> = self.params.iter().map(|p| (p.name.as_str(), p.value)).collect();
            if let Ok(text) = serde_json::to_string_pretty(&map) {
                let temporary = path.with_extension("tmp");
                if std::fs::write(&temporary, text).is_ok() {
                    let _ = std::fs::rename(&temporary, path);
                }
            }
        }
    }
}

fn load_saved(path: &Path) -> Option<BTreeMap<String, f64>> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

fn is_integer(kind: MavParamType) -> bool {
    !matches!(kind, MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64)
}

fn fits(kind: MavParamType, value: f64) -> bool {
    use MavParamType::*;
    let range = match kind {
        MAV_PARAM_TYPE_UINT8 => 0.0..=255.0,
        MAV_PARAM_TYPE_INT8 => -128.0..=127.0,
        MAV_PARAM_TYPE_UINT16 => 0.0..=65535.0,
        MAV_PARAM_TYPE_INT16 => -32768.0..=32767.0,
        MAV_PARAM_TYPE_UINT32 => 0.0..=4_294_967_295.0,
        MAV_PARAM_TYPE_INT32 => -2_147_483_648.0..=2_147_483_647.0,
        _ => f64::MIN..=f64::MAX,
    };
    range.contains(&value) && (!is_integer(kind) || value.fract() == 0.0)
}

/// Wire value of a parameter.
pub fn encode(flavour: Flavour, kind: MavParamType, value: f64) -> f32 {
    match (flavour, is_integer(kind)) {
        (Flavour::Px4, true) => f32::from_bits(value as i32 as u32),
        _ => value as f32,
    }
}

/// Parameter value of a wire value.
pub fn decode(flavour: Flavour, kind: MavParamType, wire: f32) -> f64 {
    match (flavour, is_integer(kind)) {
        (Flavour::Px4, true) => f64::from(wire.to_bits() as i32),
        _ => f64::from(wire),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_sends_integers_bytewise_and_ardupilot_casts_them() {
        let wire = encode(Flavour::Px4, MavParamType::MAV_PARAM_TYPE_INT32, 10.0);
        assert_eq!(wire.to_bits(), 10);
        assert_eq!(decode(Flavour::Px4, MavParamType::MAV_PARAM_TYPE_INT32, wire), 10.0);
        assert_eq!(encode(Flavour::Ardupilot, MavParamType::MAV_PARAM_TYPE_INT8, 2.0), 2.0);
        assert_eq!(encode(Flavour::Px4, MavParamType::MAV_PARAM_TYPE_REAL32, 2.5), 2.5);
    }

    #[test]
    fn set_values_persist_across_runs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("params.json");
        let mut table = ParamTable::new(Flavour::Px4, Some(path.clone()));
        table.set("NAV_ACC_RAD", 2.0).unwrap();
        table.set("COM_DL_LOSS_T", f32::from_bits(5)).unwrap();
        let again = ParamTable::new(Flavour::Px4, Some(path));
        assert_eq!(again.get("NAV_ACC_RAD"), Some(2.0));
        assert_eq!(again.get("COM_DL_LOSS_T"), Some(5.0));
    }

    #[test]
    fn unknown_names_and_values_that_do_not_fit_are_refused() {
        let mut table = ParamTable::new(Flavour::Ardupilot, None);
        assert_eq!(table.set("NOPE", 1.0), Err(ParamError::Unknown("NOPE".to_string())));
        assert!(matches!(table.set("FENCE_ACTION", 300.0), Err(ParamError::OutOfRange { .. })));
        assert!(matches!(table.set("FENCE_ACTION", 1.5), Err(ParamError::OutOfRange { .. })));
    }

    fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                files_under(&path, out);
            } else {
                out.push(path);
            }
        }
    }

    /// The baselines in `firmware-config/` are read with a parser of its
    /// own (this crate does not depend on `twinspect`): comment and blank
    /// lines skipped, PX4 `.params` lines tab-separated with the name in
    /// column 3 and the MAV_PARAM_TYPE in column 5, ArduPilot `.parm` lines
    /// `NAME,VALUE` or `NAME VALUE`.
    #[test]
    fn every_parameter_a_firmware_config_baseline_names_is_in_the_matching_table() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware-config");
        let mut files = Vec::new();
        files_under(&root, &mut files);
        files.sort();
        let mut checked = 0;
        for path in &files {
            let flavour = match path.extension().and_then(|e| e.to_str()) {
                Some("params") => Flavour::Px4,
                Some("parm") => Flavour::Ardupilot,
                Some("md") => continue,
                _ => panic!("{}: neither a baseline (.params, .parm) nor documentation (.md)", path.display()),
            };
            let table = ParamTable::new(flavour, None);
            let text = std::fs::read_to_string(path).unwrap();
            for (index, line) in text.lines().enumerate() {
                let at = format!("{}:{}", path.display(), index + 1);
                let line = line.trim();
                if line.is_empty() || line.starts_with('#') {
                    continue;
                }
                let (name, type_code) = match flavour {
                    Flavour::Px4 => {
                        let columns: Vec<&str> = line.split('\t').collect();
                        assert_eq!(columns.len(), 5, "{at}: expected 5 tab-separated columns");
                        (columns[2], Some(columns[4].parse::<u32>().unwrap()))
                    }
                    Flavour::Ardupilot => (line.split([',', ' ', '\t']).next().unwrap(), None),
                };
                let position = table
                    .index_of(name)
                    .unwrap_or_else(|| panic!("{at}: {name} is not in the simulator's {flavour:?} table"));
                if let Some(code) = type_code {
                    let kind = table.params[position].kind;
                    assert_eq!(kind as u32, code, "{at}: {name} is {kind:?} in the simulator");
                }
                checked += 1;
            }
        }
        assert!(checked >= 40, "only {checked} baseline parameters found under {}", root.display());
    }
}
