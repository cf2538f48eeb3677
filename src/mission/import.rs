//! Reading a mission back from a ground-station file: the planner's own
//! exports (`.plan`, `.waypoints`, `plan.json`) or a plan written by
//! QGroundControl or Mission Planner, turned into the [`MissionItem`]s the
//! uploader sends — the mission, the geofence and the rally points.
//!
//! Formats (chosen by content, the extension only breaks ties):
//! * QGroundControl `.plan`: JSON with `fileType` "Plan" (version 1);
//!   `mission` version 2 with `firmwareType`, `vehicleType`,
//!   `plannedHomePosition` `[lat, lon, alt AMSL]` and `items` of type
//!   SimpleItem (`command`, `frame`, `params[7]` with `null` = NaN,
//!   `autoContinue`; the older form with 4 params plus `coordinate` is read
//!   too). ComplexItems (survey, corridor scan, structure scan, landing
//!   patterns) are rejected: QGroundControl expands them into simple items
//!   only when it uploads, and re-implementing that expansion here would
//!   fly something nobody reviewed. `geoFence` version 2 (polygons and
//!   circles, inclusion or exclusion, optional `breachReturn`) and
//!   `rallyPoints` version 2 become fence and rally items exactly as
//!   QGroundControl's GeoFenceManager and RallyPointManager upload them:
//!   polygon vertices MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION/EXCLUSION
//!   (param 1 = vertex count), circles MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION/
//!   EXCLUSION (param 1 = radius), both in MAV_FRAME_GLOBAL; the breach
//!   return point MAV_CMD_NAV_FENCE_RETURN_POINT and rally points
//!   MAV_CMD_NAV_RALLY_POINT in MAV_FRAME_GLOBAL_RELATIVE_ALT; all with
//!   autocontinue off, in file order (polygons, circles, return point).
//! * `QGC WPL 110` `.waypoints`: a header line, then rows `seq current frame
//!   command p1 p2 p3 p4 lat lon alt autocontinue` (tabs, or any blanks).
//!   Row 0 is home (NAV_WAYPOINT in MAV_FRAME_GLOBAL, altitude AMSL); a home
//!   at 0°, 0° is how Mission Planner writes "unknown" and reads as no home.
//!   The file says nothing about the autopilot.
//! * twinspect `plan.json`: `schema_version` 1, `autopilot`, `home`
//!   `{lat_deg, lon_deg, alt_amsl_m}` and every sortie's exact `items`. It
//!   holds every sortie of a plan, so [`ImportOptions::sortie`] picks one
//!   (0-based, as its `index`); without a choice a one-sortie plan gives
//!   its sortie and a several-sortie plan is an error rather than a guess.
//!   It carries no geofence or rally points (they are in the `.plan`).
//!   A `.plan` or `.waypoints` file is one sortie (index 0).
//!
//! [`ImportedMission::mission`] never holds home, whatever the file did:
//! item k is mission sequence k as PX4 numbers it. The DO_JUMP target in
//! param 1 is renumbered the same way — QGroundControl and `.waypoints`
//! count home as sequence 0, and QGroundControl subtracts one when it
//! uploads to PX4 — and [`ImportedMission::for_upload`] puts home back for
//! ArduPilot (see items.rs: "Sequence 0 of an ArduPilot mission is home").
//!
//! Numbers are kept as the file has them, in f64: NaN stays NaN, nothing is
//! rounded. MISSION_ITEM_INT carries latitude and longitude as integer
//! degrees × 1e7 and params 1–4 and altitude as f32; that conversion (and
//! its rounding, about 1 cm in latitude) is the uploader's, so one rule
//! applies to every source of items. Frames are limited to the ones the
//! uploader maps — 0 (GLOBAL), 2 (MISSION) and 3 (GLOBAL_RELATIVE_ALT);
//! terrain, local and the deprecated `_INT` frames are rejected by name.
//!
//! Pure (layer L0) apart from [`read`], which only reads the file's text
//! and hands it to [`parse`].

use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

use crate::geo::Geodetic;
use crate::mission::items::{MissionItem, cmd as mission_cmd, frame};
use crate::mission::spec::Autopilot;

/// MAV_CMD values found only in imported files, the fence and the rally
/// point plans (common.xml).
pub mod cmd {
    /// MAV_CMD_DO_JUMP: param 1 = target sequence, param 2 = repeat count.
    pub const DO_JUMP: u16 = 177;
    /// MAV_CMD_NAV_FENCE_RETURN_POINT.
    pub const NAV_FENCE_RETURN_POINT: u16 = 5000;
    /// MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: param 1 = vertex count.
    pub const NAV_FENCE_POLYGON_VERTEX_INCLUSION: u16 = 5001;
    /// MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: param 1 = vertex count.
    pub const NAV_FENCE_POLYGON_VERTEX_EXCLUSION: u16 = 5002;
    /// MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: param 1 = radius in metres.
    pub const NAV_FENCE_CIRCLE_INCLUSION: u16 = 5003;
    /// MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: param 1 = radius in metres.
    pub const NAV_FENCE_CIRCLE_EXCLUSION: u16 = 5004;
    /// MAV_CMD_NAV_RALLY_POINT.
    pub const NAV_RALLY_POINT: u16 = 5100;
}

/// MAV_AUTOPILOT_PX4, as `.plan` writes it in `firmwareType`.
const MAV_AUTOPILOT_PX4: u64 = 12;
/// MAV_AUTOPILOT_ARDUPILOTMEGA.
const MAV_AUTOPILOT_ARDUPILOTMEGA: u64 = 3;
/// The only `QGC WPL` version there is.
const WPL_HEADER: &str = "QGC WPL 110";
/// The `plan.json` layout this reader knows.
const PLAN_JSON_SCHEMA_VERSION: u64 = 1;
/// Names of the `.waypoints` columns, for messages.
const WPL_COLUMNS: [&str; 12] = [
    "seq",
    "current",
    "frame",
    "command",
    "param1",
    "param2",
    "param3",
    "param4",
    "param5 (latitude)",
    "param6 (longitude)",
    "param7 (altitude)",
    "autocontinue",
];
/// The frames the uploader knows how to send, for messages.
const FRAMES_EXPECTED: &str = "frame 0 (GLOBAL), 2 (MISSION) or 3 (GLOBAL_RELATIVE_ALT)";

/// Which kind of file a mission came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceFormat {
    /// QGroundControl `.plan` JSON.
    QgcPlan,
    /// `QGC WPL 110` text.
    Waypoints,
    /// twinspect's `plan.json`.
    PlanJson,
}

/// Choices a caller makes when reading.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ImportOptions {
    /// Which sortie of a `plan.json` to take, from 0 (its `index`; the
    /// exports name sortie k `mission-sortie-{k+1}.plan`). `None` takes the
    /// only sortie and is an error when there are several. A `.plan` or
    /// `.waypoints` holds one sortie, index 0.
    pub sortie: Option<usize>,
}

/// A mission read from a file, ready to upload.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedMission {
    /// The file it came from (for messages).
    pub path: PathBuf,
    /// Its format.
    pub format: SourceFormat,
    /// Mission items without home: item k is PX4's sequence k (see the
    /// module doc for DO_JUMP). Never empty.
    pub mission: Vec<MissionItem>,
    /// Fence items (MAV_CMD_NAV_FENCE_*), for mission_type FENCE.
    pub fence: Vec<MissionItem>,
    /// Rally items (MAV_CMD_NAV_RALLY_POINT), for mission_type RALLY.
    pub rally: Vec<MissionItem>,
    /// Home (planned home position), altitude above mean sea level.
    pub home: Option<Geodetic>,
    /// The autopilot the file was written for, when it says (`.plan`
    /// firmwareType 12 or 3, `plan.json` autopilot); `None` for `.waypoints`
    /// and for a generic or other firmware.
    pub autopilot: Option<Autopilot>,
    /// MAV_TYPE from a `.plan`'s `vehicleType` (2 = quadrotor).
    pub vehicle_type: Option<u8>,
    /// Index of the sortie taken (0 for `.plan` and `.waypoints`).
    pub sortie: usize,
    /// Sorties the file holds (1 for `.plan` and `.waypoints`).
    pub sortie_count: usize,
}

impl ImportedMission {
    /// The mission items exactly as they go to `autopilot`, sequence 0
    /// first. PX4 takes [`Self::mission`] as it is. ArduPilot's sequence 0
    /// is home, so home is prepended (NAV_WAYPOINT, MAV_FRAME_GLOBAL,
    /// params 5–7 = latitude, longitude, altitude AMSL, as the `.waypoints`
    /// export and QGroundControl write it; ArduPilot replaces it with its
    /// own home) and every DO_JUMP target moves up by one. Fence and rally
    /// items never carry home: send [`Self::fence`] and [`Self::rally`] as
    /// they are.
    ///
    /// Errors when the file was written for the other autopilot (the items
    /// differ: ArduPilot ignores NAV_WAYPOINT yaw and rejects NaN, PX4
    /// rejects CONDITION_YAW), or when ArduPilot needs a home the file does
    /// not give.
    pub fn for_upload(&self, autopilot: Autopilot) -> Result<Vec<MissionItem>, ImportError> {
        if let Some(file) = self.autopilot
            && file != autopilot
        {
            return Err(ImportError::AutopilotMismatch { path: self.path.clone(), file, vehicle: autopilot });
        }
        match autopilot {
            Autopilot::Px4 => Ok(self.mission.clone()),
            Autopilot::Ardupilot => {
                let home = self.home.ok_or_else(|| ImportError::NoHome { path: self.path.clone() })?;
                let mut items = Vec::with_capacity(self.mission.len() + 1);
                items.push(MissionItem {
                    command: mission_cmd::NAV_WAYPOINT,
                    frame: frame::GLOBAL,
                    params: [0.0, 0.0, 0.0, 0.0, home.lat_deg, home.lon_deg, home.alt_amsl_m],
                    autocontinue: true,
                });
                items.extend(self.mission.iter().map(|item| {
                    let mut item = *item;
                    if item.command == cmd::DO_JUMP {
                        item.params[0] += 1.0;
                    }
                    item
                }));
                Ok(items)
            }
        }
    }
}

/// Everything that can be wrong with a mission file.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// The file could not be read (or is not UTF-8 text).
    #[error("cannot read mission file {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Neither a `.plan`, a `.waypoints` nor a `plan.json`.
    #[error(
        "{path}: not a mission file: expected a QGroundControl .plan (JSON with fileType \"Plan\"), a `{WPL_HEADER}` .waypoints file or a twinspect plan.json"
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The text is not valid JSON.
    #[error("{path}: not valid JSON: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// Line of the fault, from 1.
        line: usize,
        /// Column of the fault, from 1.
        column: usize,
        /// The JSON parser's message, with line and column.
        message: String,
    },
    /// A value is missing, of the wrong type or out of range.
    #[error("{path}: {at}: expected {expected}, found {found}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Where: a JSON path (`mission.items[3].params[2]`) or a line and
        /// column (`line 5, param2`).
        at: String,
        /// What was expected.
        expected: String,
        /// What was there.
        found: String,
    },
    /// A QGroundControl ComplexItem (survey, structure scan, …).
    #[error("{path}: {at}: complex item {kind} is not supported, export as simple items")]
    ComplexItem {
        /// The file.
        path: PathBuf,
        /// The item's JSON path.
        at: String,
        /// Its `complexItemType`.
        kind: String,
    },
    /// The first line of a `.waypoints` file is not the header.
    #[error("{path}: line 1: expected the header `{WPL_HEADER}`, found `{found}`")]
    WplHeader {
        /// The file.
        path: PathBuf,
        /// The first line.
        found: String,
    },
    /// A `.waypoints` row without its 12 columns.
    #[error(
        "{path}: line {line}: expected 12 columns (seq current frame command p1 p2 p3 p4 lat lon alt autocontinue), found {found}"
    )]
    ColumnCount {
        /// The file.
        path: PathBuf,
        /// Line, from 1.
        line: usize,
        /// Columns found.
        found: usize,
    },
    /// A `.waypoints` row whose sequence number is not the next one.
    #[error("{path}: line {line}: expected seq {expected}, found {found}")]
    SeqOutOfOrder {
        /// The file.
        path: PathBuf,
        /// Line, from 1.
        line: usize,
        /// The next sequence number.
        expected: usize,
        /// The one written.
        found: String,
    },
    /// No mission items (besides home).
    #[error("{path}: the mission has no items{detail}")]
    EmptyMission {
        /// The file.
        path: PathBuf,
        /// Which part was empty, e.g. ` (mission.items is empty)`.
        detail: String,
    },
    /// A `plan.json` of several sorties read without choosing one.
    #[error("{path}: the plan has {count} sorties: choose one (index 0 to {})", .count.saturating_sub(1))]
    SortieRequired {
        /// The file.
        path: PathBuf,
        /// Sorties in the file.
        count: usize,
    },
    /// The chosen sortie is not in the file.
    #[error("{path}: sortie index {sortie} requested, but the file holds {count} (index 0 to {})", .count.saturating_sub(1))]
    SortieOutOfRange {
        /// The file.
        path: PathBuf,
        /// The index asked for.
        sortie: usize,
        /// Sorties in the file.
        count: usize,
    },
    /// An ArduPilot upload needs home at sequence 0 and the file has none.
    #[error(
        "{path}: no home position (plannedHomePosition, row 0 of a .waypoints file or plan.json home): ArduPilot's mission starts with home at sequence 0"
    )]
    NoHome {
        /// The file.
        path: PathBuf,
    },
    /// The file's items were written for the other autopilot.
    #[error(
        "{path}: the mission was planned for {} but the vehicle runs {}; plan it again for the vehicle's autopilot",
        autopilot_name(.file),
        autopilot_name(.vehicle)
    )]
    AutopilotMismatch {
        /// The file.
        path: PathBuf,
        /// The autopilot the file names.
        file: Autopilot,
        /// The autopilot of the vehicle.
        vehicle: Autopilot,
    },
}

/// Reads a mission file with default options (see [`read_with`]).
pub fn read(path: &Path) -> Result<ImportedMission, ImportError> {
    read_with(path, &ImportOptions::default())
}

/// Reads a mission file: `.plan`, `.waypoints` or `plan.json`.
pub fn read_with(path: &Path, options: &ImportOptions) -> Result<ImportedMission, ImportError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| ImportError::Read { path: path.to_path_buf(), source })?;
    parse(path, &text, options)
}

/// Parses a mission file's text; `path` names it in messages and, when the
/// content does not say, its extension picks the format.
pub fn parse(path: &Path, text: &str, options: &ImportOptions) -> Result<ImportedMission, ImportError> {
    let reader = Reader { path };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let start = text.trim_start();
    let extension = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    let looks_json = start.starts_with('{');
    if start.starts_with("QGC WPL") || (!looks_json && matches!(extension.as_str(), "waypoints" | "wpl" | "txt")) {
        let mission = reader.waypoints(text)?;
        return reader.single_sortie(mission, SourceFormat::Waypoints, options);
    }
    if !looks_json && !matches!(extension.as_str(), "plan" | "json") {
        return Err(ImportError::UnknownFormat { path: path.to_path_buf() });
    }
    let root: Value = serde_json::from_str(text).map_err(|err| ImportError::Json {
        path: path.to_path_buf(),
        line: err.line(),
        column: err.column(),
        message: err.to_string(),
    })?;
    let has = |key: &str| root.get(key).is_some();
    if has("fileType") || (!has("schema_version") && extension != "json") {
        let mission = reader.qgc_plan(&root)?;
        reader.single_sortie(mission, SourceFormat::QgcPlan, options)
    } else {
        reader.plan_json(&root, options)
    }
}

/// What one file gives before the sortie bookkeeping.
struct Parsed {
    mission: Vec<MissionItem>,
    fence: Vec<MissionItem>,
    rally: Vec<MissionItem>,
    home: Option<Geodetic>,
    autopilot: Option<Autopilot>,
    vehicle_type: Option<u8>,
}

/// The file being read, for messages.
struct Reader<'a> {
    path: &'a Path,
}

impl Reader<'_> {
    fn invalid(&self, at: &str, expected: &str, found: impl Into<String>) -> ImportError {
        ImportError::Invalid {
            path: self.path.to_path_buf(),
            at: at.to_string(),
            expected: expected.to_string(),
            found: found.into(),
        }
    }

    fn empty(&self, detail: &str) -> ImportError {
        ImportError::EmptyMission { path: self.path.to_path_buf(), detail: format!(" ({detail})") }
    }

    fn single_sortie(
        &self,
        parsed: Parsed,
        format: SourceFormat,
        options: &ImportOptions,
    ) -> Result<ImportedMission, ImportError> {
        if let Some(sortie) = options.sortie
            && sortie != 0
        {
            return Err(ImportError::SortieOutOfRange { path: self.path.to_path_buf(), sortie, count: 1 });
        }
        Ok(self.finish(parsed, format, 0, 1))
    }

    fn finish(&self, parsed: Parsed, format: SourceFormat, sortie: usize, sortie_count: usize) -> ImportedMission {
        ImportedMission {
            path: self.path.to_path_buf(),
            format,
            mission: parsed.mission,
            fence: parsed.fence,
            rally: parsed.rally,
            home: parsed.home,
            autopilot: parsed.autopilot,
            vehicle_type: parsed.vehicle_type,
            sortie,
            sortie_count,
        }
    }

    // ---- checks shared by every format ----

    /// Checks an item's frame and, for positional frames, its coordinates.
    fn check_item(&self, item: MissionItem, place: &Place) -> Result<MissionItem, ImportError> {
        if !matches!(item.frame, frame::GLOBAL | frame::MISSION | frame::GLOBAL_RELATIVE_ALT) {
            return Err(self.invalid(&place.field("frame", 2), FRAMES_EXPECTED, frame_name(item.frame)));
        }
        if item.has_position() {
            self.latitude(item.params[4], &place.field("params[4]", 8))?;
            self.longitude(item.params[5], &place.field("params[5]", 9))?;
        }
        Ok(item)
    }

    fn latitude(&self, lat_deg: f64, at: &str) -> Result<f64, ImportError> {
        if (-90.0..=90.0).contains(&lat_deg) {
            Ok(lat_deg)
        } else {
            Err(self.invalid(at, "a latitude in degrees, -90 to 90", lat_deg.to_string()))
        }
    }

    fn longitude(&self, lon_deg: f64, at: &str) -> Result<f64, ImportError> {
        if (-180.0..=180.0).contains(&lon_deg) {
            Ok(lon_deg)
        } else {
            Err(self.invalid(at, "a longitude in degrees, -180 to 180", lon_deg.to_string()))
        }
    }

    /// Turns DO_JUMP targets counted with home at 0 (`.plan`, `.waypoints`)
    /// into indices of the home-less list; `first` is the number the first
    /// item has in the file, `places[k]` where item k is.
    fn renumber_jumps(&self, items: &mut [MissionItem], first: usize, places: &[Place]) -> Result<(), ImportError> {
        let last = first + items.len().saturating_sub(1);
        for (item, place) in items.iter_mut().zip(places) {
            if item.command != cmd::DO_JUMP {
                continue;
            }
            let target = item.params[0];
            if target.fract() != 0.0 || target < first as f64 || target > last as f64 {
                return Err(self.invalid(
                    &place.field("params[0]", 4),
                    &format!("a DO_JUMP target: the sequence number of a mission item, {first} to {last}"),
                    target.to_string(),
                ));
            }
            item.params[0] = target - first as f64;
        }
        Ok(())
    }

    // ---- JSON helpers ----

    fn object<'v>(&self, value: &'v Value, at: &str) -> Result<&'v Map<String, Value>, ImportError> {
        value.as_object().ok_or_else(|| self.invalid(at, "an object", describe(value)))
    }

    fn array<'v>(&self, value: &'v Value, at: &str) -> Result<&'v Vec<Value>, ImportError> {
        value.as_array().ok_or_else(|| self.invalid(at, "an array", describe(value)))
    }

    fn get<'v>(&self, object: &'v Map<String, Value>, key: &str, at: &str) -> Result<&'v Value, ImportError> {
        object.get(key).ok_or_else(|| self.invalid(&join(at, key), "a value", "nothing (the key is missing)"))
    }

    fn number(&self, value: &Value, at: &str) -> Result<f64, ImportError> {
        value.as_f64().ok_or_else(|| self.invalid(at, "a number", describe(value)))
    }

    /// A param: a number, or `null` for NaN as QGroundControl writes it.
    fn param(&self, value: &Value, at: &str) -> Result<f64, ImportError> {
        if value.is_null() {
            return Ok(f64::NAN);
        }
        value.as_f64().ok_or_else(|| self.invalid(at, "a number or null", describe(value)))
    }

    fn integer<T: TryFrom<u64>>(&self, value: &Value, at: &str, expected: &str) -> Result<T, ImportError> {
        let whole = match value {
            Value::Number(n) => n.as_u64().or_else(|| {
                // Qt writes every number as a double; 16.0 is still 16.
                n.as_f64().filter(|f| f.fract() == 0.0 && *f >= 0.0 && *f <= u64::MAX as f64).map(|f| f as u64)
            }),
            _ => None,
        };
        whole.and_then(|w| T::try_from(w).ok()).ok_or_else(|| self.invalid(at, expected, describe(value)))
    }

    fn boolean(&self, value: &Value, at: &str) -> Result<bool, ImportError> {
        value.as_bool().ok_or_else(|| self.invalid(at, "true or false", describe(value)))
    }

    fn version(&self, object: &Map<String, Value>, at: &str, expected: u64) -> Result<(), ImportError> {
        let at = join(at, "version");
        let value = object.get("version").unwrap_or(&Value::Null);
        match value.as_u64() {
            Some(v) if v == expected => Ok(()),
            _ => Err(self.invalid(&at, &expected.to_string(), describe(value))),
        }
    }

    /// `[lat, lon]` or, with `altitude`, `[lat, lon, alt]`.
    fn coordinate(&self, value: &Value, at: &str, altitude: bool) -> Result<[f64; 3], ImportError> {
        let expected = if altitude { "[latitude, longitude, altitude]" } else { "[latitude, longitude]" };
        let values = value.as_array().filter(|a| a.len() == 2 + usize::from(altitude));
        let values = values.ok_or_else(|| self.invalid(at, expected, describe(value)))?;
        let lat_deg = self.latitude(self.number(&values[0], &format!("{at}[0]"))?, &format!("{at}[0]"))?;
        let lon_deg = self.longitude(self.number(&values[1], &format!("{at}[1]"))?, &format!("{at}[1]"))?;
        let alt_m = if altitude { self.number(&values[2], &format!("{at}[2]"))? } else { 0.0 };
        Ok([lat_deg, lon_deg, alt_m])
    }

    /// `command`, `frame`, `params` (7, or 4 plus `coordinate`) and
    /// `autoContinue` (`autocontinue` in plan.json).
    fn json_item(
        &self,
        item: &Map<String, Value>,
        at: &str,
        autocontinue_key: &str,
    ) -> Result<MissionItem, ImportError> {
        let command = self.integer(self.get(item, "command", at)?, &join(at, "command"), "a MAV_CMD (0 to 65535)")?;
        let frame = self.integer(self.get(item, "frame", at)?, &join(at, "frame"), FRAMES_EXPECTED)?;
        let autocontinue = self.boolean(self.get(item, autocontinue_key, at)?, &join(at, autocontinue_key))?;
        let params_at = join(at, "params");
        let values = self.array(self.get(item, "params", at)?, &params_at)?;
        let mut params = [f64::NAN; 7];
        match (values.len(), item.get("coordinate")) {
            (7, _) => {}
            // QGroundControl's older item form: params 1–4, then coordinate.
            (4, Some(coordinate)) => {
                let [lat, lon, alt] = self.coordinate(coordinate, &join(at, "coordinate"), true)?;
                params[4..].copy_from_slice(&[lat, lon, alt]);
            }
            (n, _) => return Err(self.invalid(&params_at, "7 numbers or nulls", format!("{n} values"))),
        }
        for (k, value) in values.iter().enumerate() {
            params[k] = self.param(value, &format!("{params_at}[{k}]"))?;
        }
        self.check_item(MissionItem { command, frame, params, autocontinue }, &Place::Json(at.to_string()))
    }

    // ---- QGroundControl .plan ----

    fn qgc_plan(&self, root: &Value) -> Result<Parsed, ImportError> {
        let root = self.object(root, "the document")?;
        let file_type = self.get(root, "fileType", "")?;
        if file_type.as_str() != Some("Plan") {
            return Err(self.invalid("fileType", "\"Plan\" (a QGroundControl plan)", describe(file_type)));
        }
        self.version(root, "", 1)?;
        let mission = self.object(self.get(root, "mission", "")?, "mission")?;
        self.version(mission, "mission", 2)?;
        let firmware: u64 =
            self.integer(self.get(mission, "firmwareType", "mission")?, "mission.firmwareType", "a MAV_AUTOPILOT")?;
        let autopilot = match firmware {
            MAV_AUTOPILOT_PX4 => Some(Autopilot::Px4),
            MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Autopilot::Ardupilot),
            _ => None,
        };
        let vehicle_type = match mission.get("vehicleType") {
            Some(v) => Some(self.integer(v, "mission.vehicleType", "a MAV_TYPE (0 to 255)")?),
            None => None,
        };
        let home = match mission.get("plannedHomePosition") {
            Some(v) => {
                let [lat_deg, lon_deg, alt_amsl_m] = self.coordinate(v, "mission.plannedHomePosition", true)?;
                Some(Geodetic { lat_deg, lon_deg, alt_amsl_m })
            }
            None => None,
        };
        let items = self.array(self.get(mission, "items", "mission")?, "mission.items")?;
        let mut out = Vec::with_capacity(items.len());
        for (i, item) in items.iter().enumerate() {
            let at = format!("mission.items[{i}]");
            let item = self.object(item, &at)?;
            let kind = self.get(item, "type", &at)?;
            match kind.as_str() {
                Some("SimpleItem") => out.push(self.json_item(item, &at, "autoContinue")?),
                Some("ComplexItem") => {
                    let kind = item.get("complexItemType").and_then(Value::as_str).unwrap_or("(no complexItemType)");
                    return Err(ImportError::ComplexItem {
                        path: self.path.to_path_buf(),
                        at,
                        kind: format!("\"{kind}\""),
                    });
                }
                _ => return Err(self.invalid(&join(&at, "type"), "\"SimpleItem\"", describe(kind))),
            }
        }
        if out.is_empty() {
            return Err(self.empty("mission.items is empty"));
        }
        // QGroundControl numbers items from 1 (home is 0).
        let places: Vec<Place> = (0..out.len()).map(|k| Place::Json(format!("mission.items[{k}]"))).collect();
        self.renumber_jumps(&mut out, 1, &places)?;
        let fence = match root.get("geoFence") {
            Some(v) => self.geofence(v)?,
            None => Vec::new(),
        };
        let rally = match root.get("rallyPoints") {
            Some(v) => self.rally_points(v)?,
            None => Vec::new(),
        };
        Ok(Parsed { mission: out, fence, rally, home, autopilot, vehicle_type })
    }

    fn geofence(&self, value: &Value) -> Result<Vec<MissionItem>, ImportError> {
        let fence = self.object(value, "geoFence")?;
        self.version(fence, "geoFence", 2)?;
        let mut items = Vec::new();
        let no_list = Value::Array(Vec::new());
        let polygons = self.array(fence.get("polygons").unwrap_or(&no_list), "geoFence.polygons")?;
        for (i, polygon) in polygons.iter().enumerate() {
            let at = format!("geoFence.polygons[{i}]");
            let polygon = self.object(polygon, &at)?;
            let inclusion = self.boolean(self.get(polygon, "inclusion", &at)?, &join(&at, "inclusion"))?;
            let vertices_at = join(&at, "polygon");
            let vertices = self.array(self.get(polygon, "polygon", &at)?, &vertices_at)?;
            if vertices.len() < 3 {
                return Err(self.invalid(&vertices_at, "at least 3 vertices", format!("{}", vertices.len())));
            }
            let command = if inclusion {
                cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION
            } else {
                cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION
            };
            for (k, vertex) in vertices.iter().enumerate() {
                let [lat, lon, _] = self.coordinate(vertex, &format!("{vertices_at}[{k}]"), false)?;
                items.push(fence_item(command, frame::GLOBAL, vertices.len() as f64, [lat, lon, 0.0]));
            }
        }
        let circles = self.array(fence.get("circles").unwrap_or(&no_list), "geoFence.circles")?;
        for (i, circle) in circles.iter().enumerate() {
            let at = format!("geoFence.circles[{i}]");
            let circle = self.object(circle, &at)?;
            let inclusion = self.boolean(self.get(circle, "inclusion", &at)?, &join(&at, "inclusion"))?;
            let shape_at = join(&at, "circle");
            let shape = self.object(self.get(circle, "circle", &at)?, &shape_at)?;
            let [lat, lon, _] =
                self.coordinate(self.get(shape, "center", &shape_at)?, &join(&shape_at, "center"), false)?;
            let radius_at = join(&shape_at, "radius");
            let radius_m = self.number(self.get(shape, "radius", &shape_at)?, &radius_at)?;
            if !(radius_m > 0.0 && radius_m.is_finite()) {
                return Err(self.invalid(&radius_at, "a radius in metres above 0", radius_m.to_string()));
            }
            let command = if inclusion { cmd::NAV_FENCE_CIRCLE_INCLUSION } else { cmd::NAV_FENCE_CIRCLE_EXCLUSION };
            items.push(fence_item(command, frame::GLOBAL, radius_m, [lat, lon, 0.0]));
        }
        if let Some(point) = fence.get("breachReturn") {
            let position = self.coordinate(point, "geoFence.breachReturn", true)?;
            items.push(fence_item(cmd::NAV_FENCE_RETURN_POINT, frame::GLOBAL_RELATIVE_ALT, 0.0, position));
        }
        Ok(items)
    }

    fn rally_points(&self, value: &Value) -> Result<Vec<MissionItem>, ImportError> {
        let rally = self.object(value, "rallyPoints")?;
        self.version(rally, "rallyPoints", 2)?;
        let points = self.array(self.get(rally, "points", "rallyPoints")?, "rallyPoints.points")?;
        points
            .iter()
            .enumerate()
            .map(|(i, point)| {
                let position = self.coordinate(point, &format!("rallyPoints.points[{i}]"), true)?;
                Ok(fence_item(cmd::NAV_RALLY_POINT, frame::GLOBAL_RELATIVE_ALT, 0.0, position))
            })
            .collect()
    }

    // ---- QGC WPL 110 ----

    fn waypoints(&self, text: &str) -> Result<Parsed, ImportError> {
        let mut lines = text.lines().enumerate().map(|(i, line)| (i + 1, line.trim_end()));
        let header = lines.next().map(|(_, line)| line.trim_start()).unwrap_or("");
        if header != WPL_HEADER {
            let found: String = header.chars().take(40).collect();
            return Err(ImportError::WplHeader { path: self.path.to_path_buf(), found });
        }
        let mut home = None;
        let mut items = Vec::new();
        let mut seq = 0;
        for (line, row) in lines {
            let fields: Vec<&str> = row.split_ascii_whitespace().collect();
            if fields.is_empty() {
                continue;
            }
            if fields.len() != WPL_COLUMNS.len() {
                return Err(ImportError::ColumnCount { path: self.path.to_path_buf(), line, found: fields.len() });
            }
            if fields[0].parse::<usize>().ok() != Some(seq) {
                return Err(ImportError::SeqOutOfOrder {
                    path: self.path.to_path_buf(),
                    line,
                    expected: seq,
                    found: fields[0].to_string(),
                });
            }
            let at = |column: usize| format!("line {line}, {}", WPL_COLUMNS[column]);
            let flag = |column: usize| match fields[column] {
                "0" => Ok(false),
                "1" => Ok(true),
                other => Err(self.invalid(&at(column), "0 or 1", format!("`{other}`"))),
            };
            flag(1)?;
            let frame: u8 =
                fields[2].parse().map_err(|_| self.invalid(&at(2), FRAMES_EXPECTED, format!("`{}`", fields[2])))?;
            let command: u16 = fields[3]
                .parse()
                .map_err(|_| self.invalid(&at(3), "a MAV_CMD (0 to 65535)", format!("`{}`", fields[3])))?;
            let mut params = [0.0; 7];
            for (k, param) in params.iter_mut().enumerate() {
                let field = fields[4 + k];
                *param = field.parse().map_err(|_| self.invalid(&at(4 + k), "a number", format!("`{field}`")))?;
            }
            let autocontinue = flag(11)?;
            let item = MissionItem { command, frame, params, autocontinue };
            if seq == 0 {
                if command != mission_cmd::NAV_WAYPOINT || frame != frame::GLOBAL {
                    return Err(self.invalid(
                        &format!("line {line}"),
                        "home at seq 0: command 16 (NAV_WAYPOINT) in frame 0 (GLOBAL, altitude AMSL)",
                        format!("command {command} in {}", frame_name(frame)),
                    ));
                }
                let item = self.check_item(item, &Place::Line(line))?;
                let [lat_deg, lon_deg, alt_amsl_m] = [item.params[4], item.params[5], item.params[6]];
                // Mission Planner writes an unknown home as 0, 0.
                if lat_deg != 0.0 || lon_deg != 0.0 {
                    home = Some(Geodetic { lat_deg, lon_deg, alt_amsl_m });
                }
            } else {
                items.push((Place::Line(line), self.check_item(item, &Place::Line(line))?));
            }
            seq += 1;
        }
        if seq == 0 {
            return Err(self.empty("no rows after the header, not even home"));
        }
        if items.is_empty() {
            return Err(self.empty("only home at seq 0"));
        }
        let (places, mut mission): (Vec<Place>, Vec<MissionItem>) = items.into_iter().unzip();
        self.renumber_jumps(&mut mission, 1, &places)?;
        Ok(Parsed { mission, fence: Vec::new(), rally: Vec::new(), home, autopilot: None, vehicle_type: None })
    }

    // ---- twinspect plan.json ----

    fn plan_json(&self, root: &Value, options: &ImportOptions) -> Result<ImportedMission, ImportError> {
        let root = self.object(root, "the document")?;
        let version = self.get(root, "schema_version", "")?;
        if version.as_u64() != Some(PLAN_JSON_SCHEMA_VERSION) {
            return Err(self.invalid("schema_version", &PLAN_JSON_SCHEMA_VERSION.to_string(), describe(version)));
        }
        let autopilot = self.get(root, "autopilot", "")?;
        let autopilot = match autopilot.as_str() {
            Some("px4") => Autopilot::Px4,
            Some("ardupilot") => Autopilot::Ardupilot,
            _ => return Err(self.invalid("autopilot", "\"px4\" or \"ardupilot\"", describe(autopilot))),
        };
        let home = self.object(self.get(root, "home", "")?, "home")?;
        let home = Geodetic {
            lat_deg: self.latitude(self.number(self.get(home, "lat_deg", "home")?, "home.lat_deg")?, "home.lat_deg")?,
            lon_deg: self
                .longitude(self.number(self.get(home, "lon_deg", "home")?, "home.lon_deg")?, "home.lon_deg")?,
            alt_amsl_m: self.number(self.get(home, "alt_amsl_m", "home")?, "home.alt_amsl_m")?,
        };
        let sorties = self.array(self.get(root, "sorties", "")?, "sorties")?;
        let count = sorties.len();
        if count == 0 {
            return Err(self.empty("sorties is empty"));
        }
        let sortie = match options.sortie {
            Some(sortie) if sortie >= count => {
                return Err(ImportError::SortieOutOfRange { path: self.path.to_path_buf(), sortie, count });
            }
            Some(sortie) => sortie,
            None if count == 1 => 0,
            None => return Err(ImportError::SortieRequired { path: self.path.to_path_buf(), count }),
        };
        let at = format!("sorties[{sortie}]");
        let chosen = self.object(&sorties[sortie], &at)?;
        let items_at = join(&at, "items");
        let items = self.array(self.get(chosen, "items", &at)?, &items_at)?;
        let mut mission = Vec::with_capacity(items.len());
        for (i, item) in items.iter().enumerate() {
            let item_at = format!("{items_at}[{i}]");
            mission.push(self.json_item(self.object(item, &item_at)?, &item_at, "autocontinue")?);
        }
        if mission.is_empty() {
            return Err(self.empty(&format!("{items_at} is empty")));
        }
        // The planner's items are already numbered without home.
        let places: Vec<Place> = (0..mission.len()).map(|k| Place::Json(format!("{items_at}[{k}]"))).collect();
        self.renumber_jumps(&mut mission, 0, &places)?;
        let parsed = Parsed {
            mission,
            fence: Vec::new(),
            rally: Vec::new(),
            home: Some(home),
            autopilot: Some(autopilot),
            vehicle_type: None,
        };
        Ok(self.finish(parsed, SourceFormat::PlanJson, sortie, count))
    }
}

/// Where an item is in its file, for messages.
enum Place {
    /// A JSON path such as `mission.items[3]`.
    Json(String),
    /// A `.waypoints` line, from 1.
    Line(usize),
}

impl Place {
    /// The place of one field: `key` below a JSON item, `column` of a line.
    fn field(&self, key: &str, column: usize) -> String {
        match self {
            Place::Json(at) => format!("{at}.{key}"),
            Place::Line(line) => format!("line {line}, {}", WPL_COLUMNS[column]),
        }
    }
}

/// A fence or rally item as QGroundControl uploads it: param 1, then
/// latitude, longitude, altitude; autocontinue off.
fn fence_item(command: u16, frame: u8, param1: f64, position: [f64; 3]) -> MissionItem {
    MissionItem {
        command,
        frame,
        params: [param1, 0.0, 0.0, 0.0, position[0], position[1], position[2]],
        autocontinue: false,
    }
}

/// `parent.key`, or `key` at the top.
fn join(parent: &str, key: &str) -> String {
    if parent.is_empty() { key.to_string() } else { format!("{parent}.{key}") }
}

/// A JSON value for a message, cut short.
fn describe(value: &Value) -> String {
    let text = value.to_string();
    if text.chars().count() > 60 { format!("{}…", text.chars().take(60).collect::<String>()) } else { text }
}

/// A MAV_FRAME with its name where it is a common one.
fn frame_name(frame: u8) -> String {
    let name = match frame {
        0 => "GLOBAL",
        1 => "LOCAL_NED",
        2 => "MISSION",
        3 => "GLOBAL_RELATIVE_ALT",
        4 => "LOCAL_ENU",
        5 => "GLOBAL_INT, deprecated",
        6 => "GLOBAL_RELATIVE_ALT_INT, deprecated",
        7 => "LOCAL_OFFSET_NED",
        8 => "BODY_NED",
        9 => "BODY_OFFSET_NED",
        10 => "GLOBAL_TERRAIN_ALT",
        11 => "GLOBAL_TERRAIN_ALT_INT, deprecated",
        _ => return format!("frame {frame}"),
    };
    format!("frame {frame} ({name})")
}

/// An autopilot's name for messages.
fn autopilot_name(autopilot: &Autopilot) -> &'static str {
    match autopilot {
        Autopilot::Px4 => "PX4",
        Autopilot::Ardupilot => "ArduPilot",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::export::{plan_json, qgc_plan, sortie_file_name, wpl};
    use crate::mission::items::mission_items;
    use crate::mission::planner::{MissionPlan, plan, tests::mission};

    /// Tolerances of a comparison: latitude and longitude in degrees,
    /// altitude (param 7) in metres, the other params.
    struct Tolerance {
        lat_lon_deg: f64,
        alt_m: f64,
        param: f64,
    }

    /// The text exports keep 8 decimals of a degree, 3 of a metre and 6 of
    /// every other param.
    const TEXT: Tolerance = Tolerance { lat_lon_deg: 1e-7, alt_m: 1e-3, param: 1e-6 };
    /// Bit for bit (NaN matching NaN).
    const EXACT: Tolerance = Tolerance { lat_lon_deg: 0.0, alt_m: 0.0, param: 0.0 };
    /// JSON keeps the shortest round-tripping decimal of each f64, but
    /// serde_json's default float parser may land one unit in the last
    /// place off (seen: yaw 120.00000000000001 read as 120).
    const JSON: Tolerance = Tolerance { lat_lon_deg: 1e-12, alt_m: 1e-9, param: 1e-9 };

    fn assert_same_items(expected: &[MissionItem], actual: &[MissionItem], tolerance: &Tolerance, what: &str) {
        assert_eq!(expected.len(), actual.len(), "{what}: item count");
        for (seq, (e, a)) in expected.iter().zip(actual).enumerate() {
            assert_eq!((e.command, e.frame, e.autocontinue), (a.command, a.frame, a.autocontinue), "{what} item {seq}");
            for k in 0..7 {
                let limit = match k {
                    4 | 5 if e.has_position() => tolerance.lat_lon_deg,
                    6 => tolerance.alt_m,
                    _ => tolerance.param,
                };
                let (x, y) = (e.params[k], a.params[k]);
                assert!(
                    (x.is_nan() && y.is_nan()) || (x - y).abs() <= limit,
                    "{what} item {seq} param {}: planned {x}, read {y}",
                    k + 1
                );
            }
        }
    }

    fn assert_same_home(plan: &MissionPlan, home: Option<Geodetic>, what: &str) {
        let expected =
            crate::geo::LocalFrame::new(plan.spec.origin).geodetic_from_enu(&nalgebra::Vector3::from(plan.home_enu_m));
        let home = home.unwrap_or_else(|| panic!("{what}: no home"));
        assert!((home.lat_deg - expected.lat_deg).abs() < 1e-7, "{what}: {home:?}");
        assert!((home.lon_deg - expected.lon_deg).abs() < 1e-7, "{what}: {home:?}");
        assert!((home.alt_amsl_m - expected.alt_amsl_m).abs() < 1e-3, "{what}: {home:?}");
    }

    fn parse_text(name: &str, text: &str) -> Result<ImportedMission, ImportError> {
        parse(Path::new(name), text, &ImportOptions::default())
    }

    fn pretty(value: &Value) -> String {
        serde_json::to_string_pretty(value).unwrap()
    }

    #[test]
    fn every_export_of_a_px4_and_an_ardupilot_plan_reads_back_item_for_item() {
        for (name, autopilot) in [("tower", Autopilot::Px4), ("building", Autopilot::Ardupilot)] {
            let plan = plan(&mission(name)).unwrap();
            assert_eq!(plan.spec.autopilot, autopilot);
            let planned = mission_items(&plan, &plan.sorties[0]);

            let from_plan = parse_text("mission.plan", &pretty(&qgc_plan::render(&plan, 0))).unwrap();
            assert_eq!(from_plan.format, SourceFormat::QgcPlan);
            assert_eq!(from_plan.autopilot, Some(autopilot));
            assert_eq!(from_plan.vehicle_type, Some(2));
            assert_same_items(&planned, &from_plan.mission, &JSON, &format!("{name}.plan"));
            assert_same_home(&plan, from_plan.home, &format!("{name}.plan"));

            let from_wpl = parse_text("mission.waypoints", &wpl::render(&plan, 0)).unwrap();
            assert_eq!(from_wpl.format, SourceFormat::Waypoints);
            assert_eq!(from_wpl.autopilot, None);
            assert_same_items(&planned, &from_wpl.mission, &TEXT, &format!("{name}.waypoints"));
            assert_same_home(&plan, from_wpl.home, &format!("{name}.waypoints"));

            let from_json = parse_text("plan.json", &pretty(&plan_json::render(&plan, "sha"))).unwrap();
            assert_eq!(from_json.format, SourceFormat::PlanJson);
            assert_eq!(from_json.autopilot, Some(autopilot));
            assert_same_items(&planned, &from_json.mission, &JSON, &format!("{name} plan.json"));
            assert_same_home(&plan, from_json.home, &format!("{name} plan.json"));
        }
    }

    #[test]
    fn px4_uploads_the_items_as_planned_and_ardupilot_gets_home_at_sequence_zero() {
        let tower = plan(&mission("tower")).unwrap();
        let imported = parse_text("mission.plan", &pretty(&qgc_plan::render(&tower, 0))).unwrap();
        // NaN never equals itself, so compare with a zero tolerance instead of ==.
        assert_same_items(&imported.mission, &imported.for_upload(Autopilot::Px4).unwrap(), &EXACT, "PX4 upload");

        let building = plan(&mission("building")).unwrap();
        let planned = mission_items(&building, &building.sorties[0]);
        let from_plan = parse_text("mission.plan", &pretty(&qgc_plan::render(&building, 0))).unwrap();
        let upload = from_plan.for_upload(Autopilot::Ardupilot).unwrap();
        assert_eq!(upload.len(), planned.len() + 1);
        let home = from_plan.home.unwrap();
        assert_eq!(
            upload[0],
            MissionItem {
                command: mission_cmd::NAV_WAYPOINT,
                frame: frame::GLOBAL,
                params: [0.0, 0.0, 0.0, 0.0, home.lat_deg, home.lon_deg, home.alt_amsl_m],
                autocontinue: true,
            }
        );
        assert_eq!(&upload[1..], &from_plan.mission[..]);

        // The .waypoints file is that same upload, row for row, home included.
        let text = wpl::render(&building, 0);
        let rows: Vec<Vec<f64>> =
            text.lines().skip(1).map(|row| row.split('\t').map(|f| f.parse::<f64>().unwrap()).collect()).collect();
        assert_eq!(rows.len(), upload.len());
        for (seq, (row, item)) in rows.iter().zip(&upload).enumerate() {
            assert_eq!(row[0], seq as f64);
            assert_eq!((row[2], row[3]), (f64::from(item.frame), f64::from(item.command)), "seq {seq}");
            let limits = [1e-6, 1e-6, 1e-6, 1e-6, 1e-7, 1e-7, 1e-3];
            for k in 0..7 {
                assert!((row[4 + k] - item.params[k]).abs() <= limits[k], "seq {seq} param {}", k + 1);
            }
        }
    }

    #[test]
    fn the_fence_and_rally_points_of_a_plan_come_back_as_the_items_qgroundcontrol_uploads() {
        let tower = plan(&mission("tower")).unwrap();
        let imported = parse_text("mission.plan", &pretty(&qgc_plan::render(&tower, 0))).unwrap();
        // tower.toml: geofence = { radius_m = 100.0 } about the origin.
        let origin = tower.spec.origin;
        assert_eq!(
            imported.fence,
            vec![MissionItem {
                command: cmd::NAV_FENCE_CIRCLE_INCLUSION,
                frame: frame::GLOBAL,
                params: [100.0, 0.0, 0.0, 0.0, origin.lat_deg, origin.lon_deg, 0.0],
                autocontinue: false,
            }]
        );
        assert!(imported.rally.is_empty());
    }

    #[test]
    fn several_sorties_of_a_plan_json_are_chosen_by_index_and_never_guessed() {
        let chimney = plan(&mission("chimney")).unwrap();
        assert!(chimney.sorties.len() > 1, "chimney.toml is meant to need several sorties");
        let text = pretty(&plan_json::render(&chimney, "sha"));
        let path = Path::new("plan.json");
        let err = parse(path, &text, &ImportOptions::default()).unwrap_err();
        assert!(matches!(err, ImportError::SortieRequired { count, .. } if count == chimney.sorties.len()), "{err}");
        assert!(err.to_string().starts_with("plan.json: "), "{err}");
        for sortie in &chimney.sorties {
            let imported = parse(path, &text, &ImportOptions { sortie: Some(sortie.index) }).unwrap();
            assert_eq!((imported.sortie, imported.sortie_count), (sortie.index, chimney.sorties.len()));
            assert_same_items(&mission_items(&chimney, sortie), &imported.mission, &JSON, "chimney plan.json");
            // The .plan of that sortie holds the same items.
            let file_name = sortie_file_name(sortie.index, "plan");
            let from_plan = parse_text(&file_name, &pretty(&qgc_plan::render(&chimney, sortie.index))).unwrap();
            assert_same_items(&imported.mission, &from_plan.mission, &JSON, &file_name);
        }
        let beyond = chimney.sorties.len();
        let err = parse(path, &text, &ImportOptions { sortie: Some(beyond) }).unwrap_err();
        assert!(matches!(err, ImportError::SortieOutOfRange { sortie, .. } if sortie == beyond), "{err}");
        // A .plan is one sortie.
        let one = pretty(&qgc_plan::render(&chimney, 1));
        let err = parse(Path::new("mission-sortie-2.plan"), &one, &ImportOptions { sortie: Some(1) }).unwrap_err();
        assert!(matches!(err, ImportError::SortieOutOfRange { count: 1, .. }), "{err}");
    }

    /// A plan as QGroundControl 4.x saves it (keys in its alphabetical
    /// order, numbers as Qt writes doubles): PX4, takeoff, a waypoint, a
    /// speed change, a camera shot, a jump back to the waypoint, RTL; an
    /// inclusion polygon, an exclusion circle, a breach return point and
    /// two rally points.
    const QGC_PLAN: &str = r#"{
    "fileType": "Plan",
    "geoFence": {
        "breachReturn": [47.3979, 8.5451, 30],
        "circles": [
            {
                "circle": { "center": [47.39755, 8.54560], "radius": 12.5 },
                "inclusion": false,
                "version": 1
            }
        ],
        "polygons": [
            {
                "inclusion": true,
                "polygon": [[47.3990, 8.5440], [47.3990, 8.5475], [47.3962, 8.5475], [47.3962, 8.5440]],
                "version": 1
            }
        ],
        "version": 2
    },
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 12,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 20,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 22,
                "doJumpId": 1,
                "frame": 3,
                "params": [0, 0, 0, null, 47.3977419, 8.5455938, 20],
                "type": "SimpleItem"
            },
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 25.5,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 16,
                "doJumpId": 2,
                "frame": 3,
                "params": [0, 0, 0, null, 47.3981234, 8.5462345, 25.5],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 178,
                "doJumpId": 3,
                "frame": 2,
                "params": [1, 4.5, -1, 0, 0, 0, 0],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 2000,
                "doJumpId": 4,
                "frame": 2,
                "params": [0, 0, 1, 0, null, null, null],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 177,
                "doJumpId": 5,
                "frame": 2,
                "params": [2, 1, 0, 0, 0, 0, 0],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 20,
                "doJumpId": 6,
                "frame": 2,
                "params": [0, 0, 0, 0, 0, 0, 0],
                "type": "SimpleItem"
            }
        ],
        "plannedHomePosition": [47.3977419, 8.5455938, 488.05],
        "vehicleType": 2,
        "version": 2
    },
    "rallyPoints": {
        "points": [[47.3985, 8.5470, 30], [47.3970, 8.5445, 25]],
        "version": 2
    },
    "version": 1
}"#;

    /// A survey item as QGroundControl saves it (trimmed to its top keys).
    const SURVEY_ITEM: &str = r#"{
                "TransectStyleComplexItem": { "CameraCalc": {}, "Items": [], "version": 2 },
                "angle": 0,
                "complexItemType": "survey",
                "entryLocation": 0,
                "flyAlternateTransects": false,
                "polygon": [[47.398, 8.545], [47.398, 8.547], [47.397, 8.547]],
                "type": "ComplexItem",
                "version": 5
            },"#;

    #[test]
    fn a_plan_saved_by_qgroundcontrol_reads_with_its_fence_rally_points_and_jump() {
        let imported = parse_text("survey-site.plan", QGC_PLAN).unwrap();
        assert_eq!(imported.autopilot, Some(Autopilot::Px4));
        assert_eq!(imported.vehicle_type, Some(2));
        assert_eq!(imported.home, Some(Geodetic { lat_deg: 47.3977419, lon_deg: 8.5455938, alt_amsl_m: 488.05 }));
        let commands: Vec<u16> = imported.mission.iter().map(|i| i.command).collect();
        assert_eq!(commands, vec![22, 16, 178, 2000, 177, 20]);
        let waypoint = imported.mission[1];
        assert_eq!(waypoint.frame, frame::GLOBAL_RELATIVE_ALT);
        assert_eq!(&waypoint.params[4..], &[47.3981234, 8.5462345, 25.5]);
        assert!(waypoint.params[3].is_nan(), "null is NaN");
        assert!(imported.mission[3].params[4..].iter().all(|p| p.is_nan()));
        // DO_JUMP to QGroundControl's item 2 (home is 0) = the waypoint, index 1.
        assert_eq!(imported.mission[4].params[..2], [1.0, 1.0]);
        assert_eq!(imported.for_upload(Autopilot::Px4).unwrap()[4].params[0], 1.0);

        let polygon: Vec<&MissionItem> =
            imported.fence.iter().filter(|i| i.command == cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION).collect();
        assert_eq!(polygon.len(), 4);
        assert!(polygon.iter().all(|i| i.params[0] == 4.0 && i.frame == frame::GLOBAL && !i.autocontinue));
        assert_eq!(&polygon[2].params[4..6], &[47.3962, 8.5475]);
        assert_eq!(
            imported.fence[4],
            MissionItem {
                command: cmd::NAV_FENCE_CIRCLE_EXCLUSION,
                frame: frame::GLOBAL,
                params: [12.5, 0.0, 0.0, 0.0, 47.39755, 8.54560, 0.0],
                autocontinue: false,
            }
        );
        assert_eq!(
            imported.fence[5],
            MissionItem {
                command: cmd::NAV_FENCE_RETURN_POINT,
                frame: frame::GLOBAL_RELATIVE_ALT,
                params: [0.0, 0.0, 0.0, 0.0, 47.3979, 8.5451, 30.0],
                autocontinue: false,
            }
        );
        assert_eq!(imported.fence.len(), 6);
        assert_eq!(imported.rally.len(), 2);
        assert!(
            imported.rally.iter().all(|i| i.command == cmd::NAV_RALLY_POINT && i.frame == frame::GLOBAL_RELATIVE_ALT)
        );
        assert_eq!(&imported.rally[1].params[4..], &[47.3970, 8.5445, 25.0]);

        // Planned for PX4: an ArduPilot vehicle gets an error, not PX4 items.
        let err = imported.for_upload(Autopilot::Ardupilot).unwrap_err();
        assert!(matches!(err, ImportError::AutopilotMismatch { .. }), "{err}");
        assert!(err.to_string().contains("planned for PX4 but the vehicle runs ArduPilot"), "{err}");
    }

    #[test]
    fn a_plan_with_a_complex_item_is_rejected_with_its_index_and_kind() {
        let text = QGC_PLAN.replacen(r#""items": ["#, &format!(r#""items": [{SURVEY_ITEM}"#), 1);
        let err = parse_text("survey-site.plan", &text).unwrap_err();
        assert!(matches!(err, ImportError::ComplexItem { .. }), "{err}");
        assert_eq!(
            err.to_string(),
            "survey-site.plan: mission.items[0]: complex item \"survey\" is not supported, export as simple items"
        );
    }

    #[test]
    fn an_ardupilot_waypoints_file_keeps_home_and_shifts_jumps_back_for_upload() {
        let text = "QGC WPL 110\r\n\
            0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.165230\t584.090000\t1\r\n\
            1\t0\t3\t22\t0.000000\t0.000000\t0.000000\t0.000000\t-35.363261\t149.165230\t20.000000\t1\r\n\
            2\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t-35.364114\t149.166022\t20.000000\t1\r\n\
            3\t0\t2\t177\t2.000000\t3.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1\r\n\
            4\t0\t2\t20\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1\r\n\
            \r\n";
        let imported = parse_text("CMAC.waypoints", text).unwrap();
        assert_eq!(imported.home, Some(Geodetic { lat_deg: -35.363261, lon_deg: 149.16523, alt_amsl_m: 584.09 }));
        assert_eq!(imported.mission.len(), 4);
        assert_eq!(imported.mission[2].params[..2], [1.0, 3.0], "jump to row 2 = mission index 1");
        let upload = imported.for_upload(Autopilot::Ardupilot).unwrap();
        assert_eq!(upload.len(), 5);
        assert_eq!(upload[0].params[4..], [-35.363261, 149.16523, 584.09]);
        assert_eq!(upload[3].params[0], 2.0, "the jump targets row 2 again");
        assert_eq!(imported.for_upload(Autopilot::Px4).unwrap()[2].params[0], 1.0);
    }

    #[test]
    fn an_ardupilot_upload_without_home_is_refused() {
        let text = "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n1\t0\t3\t22\t0\t0\t0\t0\t-35.36\t149.16\t20\t1\n";
        let imported = parse_text("nohome.waypoints", text).unwrap();
        assert_eq!(imported.home, None, "Mission Planner's 0, 0 means no home");
        let err = imported.for_upload(Autopilot::Ardupilot).unwrap_err();
        assert!(matches!(err, ImportError::NoHome { .. }), "{err}");
        assert!(err.to_string().starts_with("nohome.waypoints: no home position"), "{err}");
        assert_eq!(imported.for_upload(Autopilot::Px4).unwrap().len(), 1);
    }

    /// Parses and returns the message, which must start with the file name.
    fn error_of(name: &str, text: &str) -> String {
        let message = parse_text(name, text).unwrap_err().to_string();
        assert!(message.starts_with(&format!("{name}: ")), "{message}");
        message
    }

    #[test]
    fn broken_plans_are_rejected_naming_the_file_item_and_field() {
        let truncated = &QGC_PLAN[..400];
        assert!(error_of("a.plan", truncated).contains("not valid JSON"));
        assert!(matches!(parse_text("a.plan", truncated).unwrap_err(), ImportError::Json { line, .. } if line > 1));

        let geofence_file = QGC_PLAN.replacen(r#""fileType": "Plan""#, r#""fileType": "GeoFence""#, 1);
        assert_eq!(
            error_of("a.plan", &geofence_file),
            "a.plan: fileType: expected \"Plan\" (a QGroundControl plan), found \"GeoFence\""
        );

        let local_frame =
            QGC_PLAN.replacen(r#""frame": 3"#, r#""frame": 1"#, 2).replacen(r#""frame": 1"#, r#""frame": 3"#, 1);
        assert_eq!(
            error_of("a.plan", &local_frame),
            format!("a.plan: mission.items[1].frame: expected {FRAMES_EXPECTED}, found frame 1 (LOCAL_NED)")
        );

        let six_params = QGC_PLAN.replacen("[1, 4.5, -1, 0, 0, 0, 0]", "[1, 4.5, -1, 0, 0, 0]", 1);
        assert_eq!(
            error_of("a.plan", &six_params),
            "a.plan: mission.items[2].params: expected 7 numbers or nulls, found 6 values"
        );

        let text_param = QGC_PLAN.replacen("[1, 4.5, -1, 0, 0, 0, 0]", r#"[1, "fast", -1, 0, 0, 0, 0]"#, 1);
        assert_eq!(
            error_of("a.plan", &text_param),
            "a.plan: mission.items[2].params[1]: expected a number or null, found \"fast\""
        );

        let no_command = QGC_PLAN.replacen(r#""command": 178,"#, "", 1);
        assert_eq!(
            error_of("a.plan", &no_command),
            "a.plan: mission.items[2].command: expected a value, found nothing (the key is missing)"
        );

        let bad_latitude = QGC_PLAN.replacen("47.3981234", "147.3981234", 1);
        assert!(error_of("a.plan", &bad_latitude).contains("mission.items[1].params[4]: expected a latitude"));

        let bad_jump = QGC_PLAN.replacen("[2, 1, 0, 0, 0, 0, 0]", "[9, 1, 0, 0, 0, 0, 0]", 1);
        assert!(error_of("a.plan", &bad_jump).contains("mission.items[4].params[0]: expected a DO_JUMP target"));

        let old_fence = QGC_PLAN.replacen(
            "\"version\": 2\n    },\n    \"groundStation\"",
            "\"version\": 1\n    },\n    \"groundStation\"",
            1,
        );
        assert_eq!(error_of("a.plan", &old_fence), "a.plan: geoFence.version: expected 2, found 1");

        let start = QGC_PLAN.find(r#""items": ["#).unwrap();
        let end = QGC_PLAN.find(r#""plannedHomePosition""#).unwrap();
        let no_items = format!("{}\"items\": [],\n        {}", &QGC_PLAN[..start], &QGC_PLAN[end..]);
        assert_eq!(error_of("a.plan", &no_items), "a.plan: the mission has no items (mission.items is empty)");
        assert!(matches!(parse_text("a.plan", &no_items).unwrap_err(), ImportError::EmptyMission { .. }));
    }

    #[test]
    fn broken_waypoints_files_are_rejected_naming_the_file_line_and_column() {
        let home = "0\t1\t0\t16\t0\t0\t0\t0\t47.39\t8.54\t488\t1";
        let takeoff = "1\t0\t3\t22\t0\t0\t0\t0\t47.39\t8.54\t20\t1";
        assert_eq!(
            error_of("m.waypoints", &format!("QGC WPL 100\n{home}\n")),
            "m.waypoints: line 1: expected the header `QGC WPL 110`, found `QGC WPL 100`"
        );
        assert!(matches!(parse_text("m.waypoints", "").unwrap_err(), ImportError::WplHeader { .. }));
        assert_eq!(
            error_of("m.waypoints", &format!("QGC WPL 110\n{home}\n1\t0\t3\t22\t0\t0\t0\t47.39\t8.54\t20\t1\n")),
            "m.waypoints: line 3: expected 12 columns (seq current frame command p1 p2 p3 p4 lat lon alt autocontinue), found 11"
        );
        assert_eq!(
            error_of("m.waypoints", &format!("QGC WPL 110\n{home}\n1\t0\t3\t22\t0\tabc\t0\t0\t47.39\t8.54\t20\t1\n")),
            "m.waypoints: line 3, param2: expected a number, found `abc`"
        );
        assert_eq!(
            error_of("m.waypoints", &format!("QGC WPL 110\n{home}\n1\t0\t10\t22\t0\t0\t0\t0\t47.39\t8.54\t20\t1\n")),
            format!("m.waypoints: line 3, frame: expected {FRAMES_EXPECTED}, found frame 10 (GLOBAL_TERRAIN_ALT)")
        );
        assert_eq!(
            error_of(
                "m.waypoints",
                &format!("QGC WPL 110\n{home}\n{takeoff}\n3\t0\t3\t16\t0\t0\t0\t0\t47.39\t8.54\t20\t1\n")
            ),
            "m.waypoints: line 4: expected seq 2, found 3"
        );
        assert_eq!(
            error_of("m.waypoints", &format!("QGC WPL 110\n{home}\n1\t0\t3\t22\t0\t0\t0\t0\t47.39\t8.54\t20\t2\n")),
            "m.waypoints: line 3, autocontinue: expected 0 or 1, found `2`"
        );
        assert_eq!(
            error_of("m.waypoints", &format!("QGC WPL 110\n{takeoff}\n")),
            "m.waypoints: line 2: expected seq 0, found 1"
        );
        assert!(
            error_of("m.waypoints", &format!("QGC WPL 110\n{}\n", takeoff.replacen('1', "0", 1)))
                .contains("line 2: expected home at seq 0")
        );
        assert_eq!(
            error_of("m.waypoints", &format!("QGC WPL 110\n{home}\n\n")),
            "m.waypoints: the mission has no items (only home at seq 0)"
        );
    }

    #[test]
    fn broken_plan_json_and_unknown_files_are_rejected_naming_the_file() {
        let tower = plan(&mission("tower")).unwrap();
        let mut json = plan_json::render(&tower, "sha");
        json["sorties"][0]["items"][1]["params"][0] = Value::String("x".into());
        assert_eq!(
            error_of("plan.json", &pretty(&json)),
            "plan.json: sorties[0].items[1].params[0]: expected a number or null, found \"x\""
        );
        json["schema_version"] = Value::from(7);
        assert_eq!(error_of("plan.json", &pretty(&json)), "plan.json: schema_version: expected 1, found 7");
        assert!(error_of("notes.txt", "hello").contains("line 1: expected the header"));
        assert!(matches!(parse_text("notes.md", "hello").unwrap_err(), ImportError::UnknownFormat { .. }));
        assert!(error_of("x.json", "{\"name\": 1}").contains("schema_version: expected a value"));
    }

    #[test]
    fn read_names_a_missing_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("absent.plan");
        let err = read(&path).unwrap_err();
        assert!(matches!(err, ImportError::Read { .. }), "{err}");
        assert!(err.to_string().contains("absent.plan"));
        let written = dir.path().join("mission.plan");
        std::fs::write(&written, QGC_PLAN).unwrap();
        assert_eq!(read(&written).unwrap().mission.len(), 6);
    }
}
