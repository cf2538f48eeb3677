//! `twinspect demo [--scene tower|dog|chair|all] [--out DIR]`: the whole
//! inspection of the simulator's scenes (the paper's three experiments),
//! with no hardware and no external service. Prints each phase as it goes
//! and a table at the end; `DIR/summary.json` holds the same figures.
//!
//! DIR is the demo's own: a folder it made before (it leaves a marker
//! file) is replaced; any other non-empty folder is refused, so a typo
//! never deletes someone's data.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use serde_json::json;

use super::connect::runtime;
use super::reconstruct::Bar;
use crate::demo::{self, DemoConfig, Narrator, SceneSummary};
use crate::reconstruct::{Preset, Progress};
use crate::store::Store;

/// The file that marks a folder as the demo's.
const MARKER: &str = ".twinspect-demo";

/// Arguments of `twinspect demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// The scene to inspect.
    #[arg(long, default_value = "all", value_parser = ["tower", "dog", "chair", "all"])]
    scene: String,
    /// Output folder: per scene the two captures, their clouds and the report; the store; summary.json.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Reconstruction quality [default: each scene's own: fast for the tower and the dog, standard for the chair].
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// The simulator's speed-up over real time (the flights are minutes long at 1).
    #[arg(long, default_value_t = 8.0)]
    time_scale: f64,
    /// Image size against the scenes' cameras (0.5: half the pixels each way, a quicker and coarser run).
    #[arg(long, default_value_t = 1.0)]
    image_scale: f64,
    /// Also report to this MQTT broker (mqtt://HOST:PORT), as `twinspect fly --mqtt` does.
    #[arg(long, value_name = "URL")]
    mqtt: Option<String>,
}

/// Prints phases to stdout and the reconstruction's progress bar to stderr.
struct Console {
    bar: Bar,
}

impl Narrator for Console {
    fn begin(&self, scene: &str, phase: &str) {
        self.bar.bar.set_message(format!("{scene}: {phase}"));
    }

    fn end(&self, scene: &str, phase: &str, seconds: f64, detail: &str) {
        self.bar.bar.suspend(|| println!("{scene:>6}  {phase:<22} {seconds:>7.1} s  {detail}"));
        self.bar.bar.set_length(0);
    }

    fn progress(&self) -> &dyn Progress {
        &self.bar
    }
}

/// Runs `twinspect demo`.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    if !(args.time_scale.is_finite() && (0.5..=20.0).contains(&args.time_scale)) {
        anyhow::bail!("--time-scale {}: expected a speed-up between 0.5 and 20", args.time_scale);
    }
    if !(args.image_scale.is_finite() && (0.25..=1.0).contains(&args.image_scale)) {
        anyhow::bail!("--image-scale {}: expected a factor between 0.25 and 1", args.image_scale);
    }
    let scenes: Vec<&str> = match args.scene.as_str() {
        "all" => demo::SCENES.iter().map(|scene| scene.name).collect(),
        one => vec![one],
    };
    prepare_out(&args.out)?;
    let mut store = Store::open(&args.out.join("store"))?;
    let console = Console { bar: Bar::new() };
    let runtime = runtime()?;
    let mut summaries: Vec<SceneSummary> = Vec::new();
    for scene in &scenes {
        let config = DemoConfig {
            out_dir: args.out.join(scene),
            time_scale: args.time_scale,
            preset: args.preset,
            mqtt_url: args.mqtt.clone(),
            image_scale: args.image_scale,
        };
        let summary = runtime
            .block_on(demo::run_scene(scene, &config, &mut store, &console))
            .with_context(|| format!("the {scene} inspection"))?;
        summaries.push(summary);
    }
    console.bar.bar.finish_and_clear();
    let summary_path = args.out.join("summary.json");
    let body = serde_json::to_vec_pretty(&json!({ "scenes": summaries }))?;
    crate::fs_atomic::write(&summary_path, &body)?;
    print_table(&summaries);
    println!("reports: {}; figures: {}", reports(&summaries), summary_path.display());
    Ok(())
}

/// Makes `out` the demo's folder: created when missing, replaced when an
/// earlier demo made it, refused when it holds anything else.
fn prepare_out(out: &Path) -> anyhow::Result<()> {
    if out.exists() {
        let marked = out.join(MARKER).is_file();
        let empty = std::fs::read_dir(out).with_context(|| format!("cannot read {}", out.display()))?.next().is_none();
        if !marked && !empty {
            anyhow::bail!(
                "{} holds files the demo did not write: choose another --out (the demo replaces its own folder)",
                out.display()
            );
        }
        if marked {
            std::fs::remove_dir_all(out)
                .with_context(|| format!("cannot remove the earlier demo in {}", out.display()))?;
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    crate::fs_atomic::write(&out.join(MARKER), b"made by twinspect demo; the next demo run replaces this folder\n")?;
    Ok(())
}

fn print_table(summaries: &[SceneSummary]) {
    println!();
    println!(
        "{:<7} {:<9} {:>9} {:>6} {:>6} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9}",
        "scene",
        "preset",
        "expected",
        "found",
        "false",
        "point P",
        "point R",
        "defect P",
        "defect R",
        "compare s",
        "total s"
    );
    for s in summaries {
        println!(
            "{:<7} {:<9} {:>9} {:>6} {:>6} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>10.2} {:>9.0}",
            s.name,
            s.preset.name(),
            s.expected_defects,
            s.found_defects,
            s.false_defects,
            s.point_precision,
            s.point_recall,
            s.defect_precision,
            s.defect_recall,
            s.compare_s,
            s.total_s
        );
    }
    for s in summaries {
        let bands: Vec<String> = s
            .point_recall_by_change
            .iter()
            .map(|b| {
                let to = if b.to_m.is_finite() { format!("{:.1}", 100.0 * b.to_m) } else { "∞".into() };
                format!("{:.1}–{to} cm {:.2} ({})", 100.0 * b.from_m, b.recall, b.points)
            })
            .collect();
        println!("{:<7} point recall by true change (points): {}", s.name, bands.join(", "));
    }
    for s in summaries {
        for d in &s.defects.defects {
            let [x, y, z] = d.centroid_m;
            println!(
                "{:<7} defect {:>2} {:<10} at ({x:6.2}, {y:6.2}, {z:5.2}) m, {:.2} m across, {:>6} points: {}",
                s.name,
                d.defect_id,
                d.kind,
                d.size_m,
                d.points,
                d.change_id.as_deref().map(|c| format!("change {c}")).unwrap_or_else(|| "no change (false)".into())
            );
        }
        for missed in &s.defects.missed {
            println!("{:<7} change {missed}: not found", s.name);
        }
    }
}

fn reports(summaries: &[SceneSummary]) -> String {
    summaries.iter().map(|s| s.report_dir.join("report.html").display().to_string()).collect::<Vec<_>>().join(", ")
}
