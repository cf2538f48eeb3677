//! Every file in `firmware-config/` is a test case: each baseline parses,
//! round-trips through its writer, names only parameters MAVLink can carry
//! with known types, keeps every value inside the range the README
//! documents, gives a reason for every value, and holds together (battery
//! thresholds ordered, the fence and return altitude fit every mission in
//! `missions/`). The README is read too: its range table is the one the
//! baselines are checked against. Bad baselines fail naming file and line.
//!
//! Whether the simulator knows every baseline parameter is checked on the
//! simulator's side (`sim/src/params.rs`), since this crate must not depend
//! on it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mavlink::dialects::ardupilotmega::MavParamType;
use twinspect::link::param_file::{self, Flavour, MAX_NAME_LEN, ParamFile, ParamFileError};

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-config")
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

/// Every file under `firmware-config/`, sorted.
fn all_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    files_under(&config_dir(), &mut files);
    files.sort();
    files
}

/// The baselines: every file that is not the README (the first test
/// refuses any other kind of file, so nothing is skipped unseen).
fn baselines() -> Vec<(PathBuf, String, ParamFile)> {
    let found: Vec<_> = all_files()
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e != "md"))
        .map(|path| {
            let text = std::fs::read_to_string(&path).unwrap();
            let file = ParamFile::parse(&path, &text).unwrap_or_else(|e| panic!("{e}"));
            (path, text, file)
        })
        .collect();
    assert!(found.len() >= 2, "expected the PX4 and ArduPilot baselines, found {}", found.len());
    found
}

fn value(file: &ParamFile, name: &str) -> f64 {
    file.get(name).unwrap_or_else(|| panic!("the {:?} baseline has no {name}", file.flavour)).value
}

fn stack_name(flavour: Flavour) -> &'static str {
    match flavour {
        Flavour::Px4 => "px4",
        Flavour::ArduPilot => "ardupilot",
    }
}

/// The README's range table: (stack, name) → (min, max).
fn documented_ranges() -> BTreeMap<(String, String), (f64, f64)> {
    let readme = std::fs::read_to_string(config_dir().join("README.md")).unwrap();
    let table = readme.split("\n## Ranges\n").nth(1).expect("README.md has a '## Ranges' section");
    let mut ranges = BTreeMap::new();
    for line in table.lines().filter(|l| l.starts_with("| ")) {
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        if cells[0] == "name" {
            continue;
        }
        let number =
            |i: usize| cells[i].parse::<f64>().unwrap_or_else(|_| panic!("README range row {line:?}: column {i}"));
        let previous = ranges.insert((cells[1].to_string(), cells[0].to_string()), (number(2), number(3)));
        assert!(previous.is_none(), "README lists {} twice", cells[0]);
    }
    assert!(!ranges.is_empty(), "README.md's range table is empty");
    ranges
}

/// The missions' structure heights, fence radii and altitude ceilings.
struct MissionLimits {
    name: String,
    structure_height_m: f64,
    geofence_radius_m: f64,
    max_altitude_agl_m: f64,
}

fn missions() -> Vec<MissionLimits> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions");
    let mut found = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let spec: toml::Table = std::fs::read_to_string(&path).unwrap().parse().unwrap();
        let number = |table: &str, key: &str| -> f64 {
            let mut value = spec.get(table).unwrap_or_else(|| panic!("{}: no [{table}]", path.display()));
            for part in key.split('.') {
                value = value.get(part).unwrap_or_else(|| panic!("{}: no {table}.{key}", path.display()));
            }
            value.as_float().or_else(|| value.as_integer().map(|i| i as f64)).unwrap()
        };
        found.push(MissionLimits {
            name: path.display().to_string(),
            structure_height_m: number("structure", "height_m"),
            geofence_radius_m: number("safety", "geofence.radius_m"),
            max_altitude_agl_m: number("safety", "max_altitude_agl_m"),
        });
    }
    assert!(found.len() >= 5, "expected the missions in {}", dir.display());
    found
}

#[test]
fn every_file_in_firmware_config_is_a_baseline_of_its_directorys_stack_or_the_readme() {
    let files = all_files();
    assert!(files.iter().any(|p| p.ends_with("README.md")), "firmware-config/README.md is missing");
    let readme = std::fs::read_to_string(config_dir().join("README.md")).unwrap();
    for path in &files {
        let relative = path.strip_prefix(config_dir()).unwrap();
        if relative == Path::new("README.md") {
            continue;
        }
        let flavour = Flavour::from_path(path).unwrap_or_else(|e| panic!("{e}"));
        let directory = relative.components().next().unwrap().as_os_str().to_str().unwrap();
        assert_eq!(
            directory,
            stack_name(flavour),
            "{}: a .{} file belongs in {}/",
            path.display(),
            flavour.extension(),
            stack_name(flavour)
        );
        let shown = relative.to_str().unwrap();
        assert!(readme.contains(&format!("`{shown}`")), "README.md does not describe {shown}");
    }
}

#[test]
fn every_baseline_round_trips_through_its_writer() {
    for (path, _, file) in baselines() {
        let written = file.to_text().unwrap();
        let again = ParamFile::parse(&path, &written)
            .unwrap_or_else(|e| panic!("{} rewritten: {e}\n{written}", path.display()));
        assert_eq!(again.flavour, file.flavour);
        assert_eq!(again.entries.len(), file.entries.len(), "{}", path.display());
        for (a, b) in file.entries.iter().zip(&again.entries) {
            assert_eq!(
                (&a.name, a.value, a.param_type, a.component_id),
                (&b.name, b.value, b.param_type, b.component_id),
                "{}",
                path.display()
            );
        }
    }
}

#[test]
fn every_baseline_names_carriable_parameters_of_known_types_with_values_in_their_documented_range() {
    let ranges = documented_ranges();
    for (path, _, file) in baselines() {
        for entry in &file.entries {
            let at = format!("{}:{} {}", path.display(), entry.line, entry.name);
            assert!(entry.name.len() <= MAX_NAME_LEN, "{at}: longer than 16 characters");
            assert_eq!(entry.component_id, 1, "{at}: a baseline sets the autopilot's parameters");
            match file.flavour {
                Flavour::Px4 => {
                    let t = entry.param_type.unwrap_or_else(|| panic!("{at}: no type"));
                    assert_eq!(param_file::param_type_from_code(param_file::param_type_code(t)), Some(t), "{at}");
                    assert!(
                        matches!(t, MavParamType::MAV_PARAM_TYPE_INT32 | MavParamType::MAV_PARAM_TYPE_REAL32),
                        "{at}: PX4 parameters are INT32 or REAL32, not {t:?}"
                    );
                }
                Flavour::ArduPilot => assert_eq!(entry.param_type, None, "{at}"),
            }
            let key = (stack_name(file.flavour).to_string(), entry.name.clone());
            let (min, max) = *ranges.get(&key).unwrap_or_else(|| panic!("{at}: no row in the README's range table"));
            assert!(
                (min..=max).contains(&entry.value),
                "{at} = {} is outside the documented {min}..={max}",
                entry.value
            );
        }
    }
}

#[test]
fn every_baseline_value_has_its_reason_in_a_comment_directly_above_it() {
    for (path, text, file) in baselines() {
        let lines: Vec<&str> = text.lines().collect();
        for entry in &file.entries {
            let above = if entry.line >= 2 { lines[entry.line - 2].trim() } else { "" };
            let reason = above.strip_prefix('#').map(str::trim).unwrap_or("");
            assert!(
                above.starts_with('#') && reason.len() >= 10 && !reason.starts_with("----"),
                "{}:{}: {} has no reason in the comment line above it (found {above:?})",
                path.display(),
                entry.line,
                entry.name
            );
        }
    }
}

#[test]
fn battery_thresholds_are_ordered_low_above_critical_above_emergency() {
    for (path, _, file) in baselines() {
        match file.flavour {
            Flavour::Px4 => {
                let (low, critical, emergency) =
                    (value(&file, "BAT_LOW_THR"), value(&file, "BAT_CRIT_THR"), value(&file, "BAT_EMERGEN_THR"));
                assert!(low > critical && critical > emergency, "{}: {low} > {critical} > {emergency}", path.display());
            }
            Flavour::ArduPilot => {
                let (low, critical) = (value(&file, "BATT_LOW_VOLT"), value(&file, "BATT_CRT_VOLT"));
                assert!(low > critical && critical > 0.0, "{}: {low} V > {critical} V > 0", path.display());
            }
        }
    }
}

/// Fence radius and ceiling (m), return altitude (m) of a baseline.
fn fence_and_return_m(file: &ParamFile) -> (f64, f64, f64) {
    match file.flavour {
        Flavour::Px4 => (value(file, "GF_MAX_HOR_DIST"), value(file, "GF_MAX_VER_DIST"), value(file, "RTL_RETURN_ALT")),
        Flavour::ArduPilot => {
            (value(file, "FENCE_RADIUS"), value(file, "FENCE_ALT_MAX"), value(file, "RTL_ALT") / 100.0)
        }
    }
}

#[test]
fn the_fence_and_return_altitude_fit_every_mission() {
    let missions = missions();
    for (path, _, file) in baselines() {
        let (radius_m, ceiling_m, return_m) = fence_and_return_m(&file);
        assert!(
            return_m < ceiling_m,
            "{}: return altitude {return_m} m is not below the fence ceiling {ceiling_m} m",
            path.display()
        );
        for mission in &missions {
            assert!(
                return_m >= mission.structure_height_m + 10.0,
                "{}: return altitude {return_m} m is not 10 m above the {} m structure of {}",
                path.display(),
                mission.structure_height_m,
                mission.name
            );
            assert!(
                radius_m >= mission.geofence_radius_m,
                "{}: fence {radius_m} m is inside {}'s own",
                path.display(),
                mission.name
            );
            assert!(
                ceiling_m >= mission.max_altitude_agl_m,
                "{}: ceiling {ceiling_m} m is below {}'s",
                path.display(),
                mission.name
            );
        }
    }
}

#[test]
fn the_companion_stream_budget_fits_the_serial_line() {
    for (path, _, file) in baselines().into_iter().filter(|(_, _, f)| f.flavour == Flavour::Px4) {
        // 8N1: ten bits on the line for every byte.
        let line_bytes_s = value(&file, "SER_TEL2_BAUD") / 10.0;
        let rate = value(&file, "MAV_1_RATE");
        assert!(
            rate > 0.0 && rate <= line_bytes_s,
            "{}: MAV_1_RATE {rate} B/s, line {line_bytes_s} B/s",
            path.display()
        );
    }
}

#[test]
fn the_px4_and_ardupilot_baselines_set_the_same_fence_and_return_altitude() {
    let all = baselines();
    let limits = |flavour: Flavour| {
        let (_, _, file) = all.iter().find(|(_, _, f)| f.flavour == flavour).unwrap();
        fence_and_return_m(file)
    };
    assert_eq!(limits(Flavour::Px4), limits(Flavour::ArduPilot));
}

#[test]
fn a_baseline_checked_against_itself_has_no_differences_and_against_an_empty_vehicle_reports_all_missing() {
    for (path, _, file) in baselines() {
        let same: BTreeMap<String, f64> =
            file.entries.iter().map(|e| (e.name.clone(), f64::from(e.value as f32))).collect();
        assert!(param_file::diff(&file, &same).is_empty(), "{}", path.display());
        let nothing = BTreeMap::new();
        let missing = param_file::diff(&file, &nothing);
        assert_eq!(missing.len(), file.entries.len());
        assert!(
            missing.iter().any(|d| d.safety_relevant) && missing.iter().all(|d| d.is_missing()),
            "{}",
            path.display()
        );
    }
}

fn parse_error(name: &str, text: &str) -> ParamFileError {
    ParamFile::parse(&config_dir().join(name), text).unwrap_err()
}

#[test]
fn a_bad_baseline_fails_naming_its_file_and_line() {
    let header = "# Onboard parameters for Vehicle 1\n#\n# Vehicle-Id Component-Id Name Value Type\n";
    let cases = [
        // Wrong column count: spaces where QGroundControl needs tabs.
        (
            "px4/bad.params",
            format!("{header}1\t1\tNAV_ACC_RAD\t1\t9\n1 1 NAV_DLL_ACT 2 6\n"),
            ":5: expected 5 tab-separated columns",
        ),
        ("ardupilot/bad.parm", "RTL_ALT,6000\nFENCE_RADIUS,300,1\n".to_string(), ":2: expected 2 columns"),
        // Bad numbers.
        (
            "px4/bad.params",
            format!("{header}1\t1\tNAV_DLL_ACT\treturn\t6\n"),
            ":4: value of NAV_DLL_ACT \"return\" is not an integer",
        ),
        ("ardupilot/bad.parm", "# x\nRTL_ALT,60m\n".to_string(), ":2: value of RTL_ALT \"60m\" is not a finite number"),
        // Duplicate names.
        (
            "ardupilot/bad.parm",
            "RTL_ALT,6000\nFENCE_ENABLE,1\nRTL_ALT,3000\n".to_string(),
            ":3: RTL_ALT was already set on line 1",
        ),
        (
            "px4/bad.params",
            format!("{header}1\t1\tGF_ACTION\t3\t6\n1\t1\tGF_ACTION\t1\t6\n"),
            ":5: GF_ACTION was already set on line 4",
        ),
        // Too long a name, an unknown type.
        (
            "ardupilot/bad.parm",
            "SERIAL2_PROTOCOL_X,2\n".to_string(),
            ":1: parameter name SERIAL2_PROTOCOL_X is 18 characters",
        ),
        ("px4/bad.params", format!("{header}1\t1\tGF_ACTION\t3\t12\n"), ":4: type \"12\" is not a MAV_PARAM_TYPE"),
    ];
    for (name, text, expected) in cases {
        let message = parse_error(name, &text).to_string();
        let file = config_dir().join(name).display().to_string();
        assert!(message.starts_with(&file), "{message:?} does not start with {file:?}");
        assert!(message[file.len()..].starts_with(expected), "{message:?} does not say {expected:?}");
    }
}
