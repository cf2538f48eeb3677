//! `twinspect plan`: read a mission spec, plan it, analyse coverage (and the
//! QGroundControl baseline when asked), and write every output into the
//! output folder — all of them or, on any error, none.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use sha2::{Digest, Sha256};

use crate::mission::coverage::{self, CoverageReport};
use crate::mission::export::{self, sortie_file_name};
use crate::mission::{MissionSpec, baseline, plan as plan_mission};

/// Arguments of `twinspect plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Mission spec (TOML; schema in missions/README.md).
    spec: PathBuf,
    /// Output folder for mission.plan, mission.waypoints, mission.kml, mission.geojson, plan.json, coverage.json and plan.svg (created if missing; existing files of the same names are replaced).
    #[arg(long, short)]
    out: PathBuf,
    /// Also plan what another tool would for the same structure and camera, and report its coverage side by side.
    #[arg(long, value_enum)]
    baseline: Option<Baseline>,
    /// Surface points sampled by the coverage analysis (more is finer and slower).
    #[arg(long, default_value_t = coverage::DEFAULT_SAMPLE_COUNT)]
    samples: usize,
}

/// Planners to compare against.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum Baseline {
    /// QGroundControl's Structure Scan: layers of a mitered offset polygon, camera level, distance trigger.
    QgcStructureScan,
}

pub fn run(args: &PlanArgs) -> anyhow::Result<()> {
    let text =
        std::fs::read(&args.spec).with_context(|| format!("cannot read mission spec {}", args.spec.display()))?;
    let spec_sha256 = format!("{:x}", Sha256::digest(&text));
    let text = String::from_utf8(text).with_context(|| format!("{} is not UTF-8 text", args.spec.display()))?;
    let spec = MissionSpec::parse(&args.spec, &text)?;
    let plan = plan_mission(&spec)?;
    let (report, points) = coverage::analyse(&plan, args.samples);
    tracing::info!(
        captures = plan.captures.len(),
        rings = plan.rings.len(),
        sorties = plan.sorties.len(),
        covered = report.surface_fraction_covered,
        "planned {}",
        spec.name
    );

    let baseline_report = args.baseline.map(|Baseline::QgcStructureScan| {
        let baseline_plan = baseline::qgc_structure_scan(&spec);
        let (report, _) = coverage::analyse(&baseline_plan, args.samples);
        (baseline_plan, report)
    });

    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    for sortie in &plan.sorties {
        files.push((sortie_file_name(sortie.index, "plan"), pretty(&export::qgc_plan::render(&plan, sortie.index))?));
        files
            .push((sortie_file_name(sortie.index, "waypoints"), export::wpl::render(&plan, sortie.index).into_bytes()));
    }
    files.push(("mission.kml".to_string(), export::kml::render(&plan).into_bytes()));
    files.push(("mission.geojson".to_string(), pretty(&export::geojson::render(&plan))?));
    files.push(("plan.json".to_string(), pretty(&export::plan_json::render(&plan, &spec_sha256))?));
    let mut coverage_json = serde_json::to_value(&report)?;
    if let (Some((baseline_plan, baseline_report)), Some(object)) = (&baseline_report, coverage_json.as_object_mut()) {
        object.insert("baseline".to_string(), serde_json::to_value(baseline_report)?);
        files.push(("baseline.json".to_string(), pretty(&export::plan_json::render(baseline_plan, &spec_sha256))?));
    }
    files.push(("coverage.json".to_string(), pretty(&coverage_json)?));
    files.push((
        "plan.svg".to_string(),
        export::figure::render(&plan, &points).map_err(anyhow::Error::msg)?.into_bytes(),
    ));
    crate::fs_atomic::write_all(&args.out, &files)?;

    print_summary(&spec.name, &report, baseline_report.as_ref().map(|(_, r)| r));
    println!("wrote {} files to {}", files.len(), args.out.display());
    Ok(())
}

fn pretty(value: &serde_json::Value) -> anyhow::Result<Vec<u8>> {
    let mut bytes = serde_json::to_vec_pretty(value)?;
    bytes.push(b'\n');
    Ok(bytes)
}

fn print_summary(name: &str, ours: &CoverageReport, baseline: Option<&CoverageReport>) {
    let row = |label: &str, f: &dyn Fn(&CoverageReport) -> String| {
        let theirs = baseline.map(f).unwrap_or_default();
        println!("  {label:<28} {:>14} {:>20}", f(ours), theirs);
    };
    println!("{name}");
    println!("  {:<28} {:>14} {:>20}", "", "twinspect", if baseline.is_some() { "qgc-structure-scan" } else { "" });
    row("images", &|r| r.image_count.to_string());
    row("path length (m)", &|r| format!("{:.0}", r.path_length_m));
    row("flight time (min)", &|r| format!("{:.1}", r.flight_time_s / 60.0));
    row("energy (Wh)", &|r| format!("{:.1}", r.energy_wh));
    row("sorties", &|r| r.sorties.to_string());
    row(&format!("surface with ≥ {} views", ours.min_views_required), &|r| {
        format!("{:.2} %", r.surface_fraction_covered * 100.0)
    });
    row("  … judged without the GSD goal", &|r| format!("{:.2} %", r.surface_fraction_covered_ignoring_gsd * 100.0));
    row("views per point (min/median)", &|r| format!("{}/{}", r.views_per_point.min, r.views_per_point.median));
    row("shortest shot interval (s)", &|r| format!("{:.2}", r.shortest_shot_interval_s));
    row("worst point's best GSD (cm/px)", &|r| format!("{:.3}", r.max_gsd_cm_px));
}
