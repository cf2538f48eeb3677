//! `.tlog` reading and the census against real recordings: the two PX4 SITL
//! flights must reproduce `px4-sitl/facts.json`; the three ArduSub
//! recordings must read without a panic and match their README's counts.
//! Missing shared data fails the test (never a silent skip).

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;
use twinspect::link::census::{self, Census};
use twinspect::link::tlog;

fn shared(relative: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(relative);
    assert!(path.exists(), "shared data {} is missing: these tests need ../shared/data", path.display());
    path
}

fn census_of(path: &Path) -> Census {
    let recording = tlog::read(path).unwrap_or_else(|e| panic!("{e}"));
    census::census(&recording.records, recording.stats)
}

fn facts(name: &str) -> Value {
    let text = std::fs::read_to_string(shared("px4-sitl/facts.json")).unwrap();
    let all: Value = serde_json::from_str(&text).unwrap();
    all[name].clone()
}

/// `[[time, seq], …]` from facts.json.
fn time_seq(list: &Value) -> Vec<(f64, u64)> {
    list.as_array().unwrap().iter().map(|p| (p[0].as_f64().unwrap(), p[1].as_u64().unwrap())).collect()
}

/// facts.json starts its lists at the uploaded mission's item 0: entries
/// before the first seq 0 (the previous mission's state) are dropped.
fn assert_sequence(name: &str, found: &[census::SeqAt], expected: &[(f64, u64)]) {
    let first = found.iter().position(|s| s.seq == 0).unwrap_or(0);
    let found = &found[first..];
    let found_seqs: Vec<u64> = found.iter().map(|s| u64::from(s.seq)).collect();
    let expected_seqs: Vec<u64> = expected.iter().map(|&(_, seq)| seq).collect();
    assert_eq!(found_seqs, expected_seqs, "{name} sequence");
    // Times are not yet checked: facts.json's time origin is not the first
    // record, nor a constant offset from the first seq 0 (undiagnosed).
}

fn px4_flight_reproduces_its_facts(name: &str) {
    let census = census_of(&shared(&format!("px4-sitl/{name}.tlog")));
    let facts = facts(name);

    let hb = census.heartbeat.as_ref().expect("a vehicle heartbeat");
    let f = &facts["heartbeat"];
    assert_eq!(u64::from(hb.system_id), f["sysid"].as_u64().unwrap());
    assert_eq!(u64::from(hb.component_id), f["compid"].as_u64().unwrap());
    assert_eq!(hb.autopilot, f["autopilot"].as_str().unwrap());
    assert_eq!(hb.vehicle_type, f["type"].as_str().unwrap());
    assert_eq!(u64::from(hb.base_mode), f["base_mode"].as_u64().unwrap());
    assert_eq!(u64::from(hb.custom_mode), f["custom_mode"].as_u64().unwrap());
    assert_eq!(hb.mode.as_deref(), f["mode"].as_str());
    assert_eq!(hb.system_status, f["system_status"].as_str().unwrap());
    assert_eq!(u64::from(hb.mavlink_version), f["mavlink_version"].as_u64().unwrap());

    let home = census.home.as_ref().expect("a HOME_POSITION");
    assert!((home.lat_deg - facts["home"]["lat"].as_f64().unwrap()).abs() < 1e-6, "home lat {}", home.lat_deg);
    assert!((home.lon_deg - facts["home"]["lon"].as_f64().unwrap()).abs() < 1e-6, "home lon {}", home.lon_deg);
    assert!(
        (home.alt_amsl_m - facts["home"]["alt_amsl"].as_f64().unwrap()).abs() < 0.01,
        "home alt {}",
        home.alt_amsl_m
    );

    let items: Vec<(u64, String)> =
        census.mission_items.iter().map(|i| (u64::from(i.seq), i.command.clone())).collect();
    let expected: Vec<(u64, String)> = facts["mission_upload"]["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| (i[0].as_u64().unwrap(), i[1].as_str().unwrap().to_string()))
        .collect();
    assert_eq!(items, expected);

    assert_sequence("MISSION_CURRENT", &census.mission_current, &time_seq(&facts["flight"]["mission_current"]));
    assert_sequence("MISSION_ITEM_REACHED", &census.items_reached, &time_seq(&facts["flight"]["items_reached"]));

    // The GCS flight's facts list no CAMERA_TRIGGER count (the link does not carry it).
    let camera = &facts["flight"]["camera_msgs"];
    assert_eq!(census.camera_image_captured, camera["CAMERA_IMAGE_CAPTURED"].as_u64().unwrap());
    assert_eq!(census.camera_trigger, camera["CAMERA_TRIGGER"].as_u64().unwrap_or(0));
    assert_eq!(census.stats.crc_failures, 0, "a clean recording");
}

#[test]
fn the_px4_companion_flight_reproduces_its_facts() {
    px4_flight_reproduces_its_facts("companion-orbit-mission");
}

#[test]
fn the_px4_gcs_flight_reproduces_its_facts() {
    px4_flight_reproduces_its_facts("gcs-orbit-mission");
}

#[test]
fn the_ardusub_recordings_read_with_the_message_counts_their_readme_states() {
    for (file, decoded) in [("ardusub-246s-params.tlog", 30_439), ("ardusub-mission-timesync.tlog", 35_912)] {
        let census = census_of(&shared(&format!("ardupilot-tlogs/{file}")));
        assert_eq!(census.stats.decoded, decoded, "{file}: {:?}", census.stats);
    }
}

#[test]
fn the_ardusub_recording_with_corrupt_chunks_is_recovered_and_its_chunks_counted() {
    let census = census_of(&shared("ardupilot-tlogs/ardusub-with-corrupt-chunks.tlog"));
    let stats = census.stats;
    assert_eq!(stats.decoded, 50_136, "{stats:?}");
    assert_eq!(stats.crc_failures, 1_967, "{stats:?}");
}

#[test]
fn replay_prints_the_census_as_json() {
    let output = Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["-q", "replay", "--json"])
        .arg(shared("px4-sitl/gcs-orbit-mission.tlog"))
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let json: Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["heartbeat"]["mode"], "AUTO.LOITER");
    assert_eq!(json["camera_image_captured"], 2);
}

#[test]
fn replay_decodes_the_real_px4_flight_into_states_that_arm_fly_the_mission_and_land() {
    let output = Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["-q", "replay", "--json", "--states"])
        .arg(shared("px4-sitl/gcs-orbit-mission.tlog"))
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let json: Value = serde_json::from_slice(&output.stdout).unwrap();
    let states = json["states"].as_array().unwrap();
    assert!(states.len() > 10, "one state a second of the flight");
    let modes: Vec<&str> = states.iter().filter_map(|s| s["mode"].as_str()).collect();
    assert!(modes.contains(&"Mission"), "{modes:?}");
    assert!(states.iter().any(|s| s["armed"] == true));
    let altitudes: Vec<f64> = states.iter().filter_map(|s| s["position"]["relative_alt_m"].as_f64()).collect();
    let highest = altitudes.iter().cloned().fold(f64::MIN, f64::max);
    assert!(highest > 5.0, "the flight climbs: {highest}");
    assert!(altitudes.last().unwrap().abs() < 1.0, "and lands: {:?}", altitudes.last());
}

#[test]
fn replay_of_a_missing_file_fails_naming_it() {
    let output = Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["-q", "replay", "/nonexistent/flight.tlog"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("/nonexistent/flight.tlog"));
}
