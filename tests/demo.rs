//! `twinspect demo` reduced for CI: the dog scene with half-size images,
//! flown twice (reference and damaged) by the agent against the simulator,
//! refined, reconstructed, stored, inspected and scored against the simulator's
//! truth. The full-size figures of all three scenes come from the README's
//! main-job command.

use std::sync::Mutex;

use twinspect::demo::{self, DemoConfig, Narrator};
use twinspect::reconstruct::{Preset, Progress, Silent};
use twinspect::store::Store;

/// Records the phases in the order they ended.
struct Phases(Mutex<Vec<String>>);

impl Narrator for Phases {
    fn begin(&self, _scene: &str, _phase: &str) {}

    fn end(&self, scene: &str, phase: &str, seconds: f64, detail: &str) {
        println!("{scene} {phase}: {seconds:.1} s, {detail}");
        self.0.lock().unwrap().push(phase.to_string());
    }

    fn progress(&self) -> &dyn Progress {
        &Silent
    }
}

#[test]
fn the_dog_demo_finds_its_missing_tail_and_records_the_inspection() {
    // The demo's refinement, stereo and comparison run on a pool of one
    // thread (the inspection is driven from it, so its parallel loops stay
    // there): the flight tests beside this one keep the other core, and
    // their timing (a ring's 1.5 s grace for its images) with it.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    pool.install(|| {
        let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
        runtime.block_on(dog_demo());
    });
}

async fn dog_demo() {
    let out = tempfile::tempdir().unwrap();
    let mut store = Store::open(&out.path().join("store")).unwrap();
    let config = DemoConfig {
        out_dir: out.path().join("dog"),
        time_scale: 5.0,
        // No preset: the dog's own (fast), as `twinspect demo` runs it.
        preset: None,
        mqtt_url: None,
        image_scale: 0.5,
    };
    let phases = Phases(Mutex::new(Vec::new()));
    let summary = demo::run_scene("dog", &config, &mut store, &phases).await.unwrap();
    println!("{}", serde_json::to_string_pretty(&summary).unwrap());

    assert_eq!(
        *phases.0.lock().unwrap(),
        [
            "plan",
            "fly reference",
            "refine reference",
            "reconstruct reference",
            "store baseline",
            "fly damaged",
            "refine current",
            "reconstruct current",
            "inspect"
        ]
    );
    assert_eq!(summary.preset, Preset::Fast, "the dog is reconstructed at its own preset");
    assert!(summary.expected_defects >= 1, "{summary:?}");
    assert_eq!(summary.found_defects, summary.expected_defects, "missed: {:?}", summary.defects.missed);
    // The two flights' reconstructions differ with the GNSS noise that
    // the pose refinement leaves: runs since the refinement and the least
    // defect side report none; one small patch (ground noise at the feet,
    // a sliver one model lacks) is within what a flight can give. More
    // than one is a regression.
    assert!(summary.false_defects <= 1, "{:?}", summary.defects.defects);
    assert!(summary.point_precision > 0.8 && summary.point_recall > 0.8, "{summary:?}");
    // The recall by size of the true change pools to the recall, and the
    // tail's bulk (the last, open band: nothing of the damaged dog near)
    // is found almost whole.
    let bands = &summary.point_recall_by_change;
    let (points, found) = bands.iter().fold((0, 0), |(p, f), b| (p + b.points, f + b.found));
    assert!((found as f64 / points as f64 - summary.point_recall).abs() < 1e-9, "{bands:?}");
    let bulk = bands.last().unwrap();
    assert!(bulk.to_m.is_infinite() && bulk.points > 0 && bulk.recall > 0.9, "{bands:?}");

    // The store holds the asset, its baseline (the reference flight's
    // cloud) and the inspection with its defects.
    let baseline = store.baseline("sim-dog").unwrap();
    assert_eq!(baseline.model.source.as_deref(), Some(config.out_dir.join("reference").display().to_string().as_str()));
    let inspections = store.inspections("sim-dog").unwrap();
    assert_eq!(inspections.len(), 1);
    assert_eq!(inspections[0].defects.len(), summary.defects.defects.len());
    for file in ["report.json", "report.html", "deviation.ply"] {
        assert!(summary.report_dir.join(file).is_file(), "{file} missing");
    }
}
