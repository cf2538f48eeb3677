//! Speed and accuracy of `register` + `compare` on the benchmark anchors of
//! the comparison issue, and the data the side-by-side run with Open3D
//! (`benches/compare-vs-open3d.sh`) reads.
//!
//! `cargo bench --bench compare [-- --sizes 100000,1000000] [--generate-only] [--no-real] [--exact-planes] [--shared DIR]`
//!
//! `--exact-planes` adds a row per size compared with the centred plane
//! fitted for every point (`CompareParams::exact_planes`), beside the default.
//!
//! * **Synthetic anchor**: the 10 m lattice tower of `compare::synthetic`
//!   sampled twice (σ = 2 cm, 0.2 % outliers; a cut arm, a swung hammer, a
//!   12 cm dent, an added box), the current cloud moved by a similarity with
//!   scale 1.05. Written to `<data>/lattice-<N>/`: `reference.ply`,
//!   `current.ply`, `truth_reference.txt`, `truth_current.txt` (0/1 per
//!   point) and `truth.json` (`current_from_reference`, the noise). Timed
//!   in-process per stage; errors in degrees, metres and per cent;
//!   point-level precision and recall.
//! * **Real data** (from `../shared/data`, skipped when absent): two partial
//!   bunny scans registered rigidly (RMSE, inlier fraction), and the
//!   940k-point Brighton Beach survey compared with a copy of itself that has
//!   a 4 m ball removed and a small rigid motion applied (time, and whether
//!   the removed region comes out as the one defect). Written to
//!   `<data>/brighton/` in the same layout.
//!
//! `<data>` is `$CARGO_TARGET_DIR/bench-data` (or `target/bench-data`).
//! Figures are wall-clock on this machine, printed, not asserted.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Point3, Rotation3, Similarity3, Translation3, Unit, UnitQuaternion, Vector3};
use twinspect::cloud::{self, PointCloud};
use twinspect::compare::synthetic::{Structure, SyntheticParams, generate};
use twinspect::compare::{self, CompareParams};
use twinspect::registration::{self, InitialGuess, RegistrationConfig};

type Result<T> = std::result::Result<T, Box<dyn Error>>;

/// Noise of the anchor, metres.
const NOISE_SIGMA_M: f64 = 0.02;
/// Displacement below which a point of a changed part is not truly changed: 3σ.
const TRUTH_TOLERANCE_M: f64 = 0.06;

struct Options {
    sizes: Vec<usize>,
    data: PathBuf,
    generate_only: bool,
    real: bool,
    /// The project's shared data folder (default `../shared/data` beside the repository).
    shared: PathBuf,
    /// Also compare with the centred plane fitted for every point.
    exact_planes: bool,
}

fn options() -> Result<Options> {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target"));
    let mut options = Options {
        sizes: vec![100_000, 1_000_000],
        data: target.join("bench-data"),
        generate_only: false,
        real: true,
        shared: Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
        exact_planes: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--sizes" => {
                let list = args.next().ok_or("--sizes needs a list such as 100000,1000000")?;
                options.sizes = list.split(',').map(|s| s.trim().parse()).collect::<std::result::Result<_, _>>()?;
            }
            "--data" => options.data = PathBuf::from(args.next().ok_or("--data needs a folder")?),
            "--shared" => options.shared = PathBuf::from(args.next().ok_or("--shared needs a folder")?),
            "--generate-only" => options.generate_only = true,
            "--no-real" => options.real = false,
            "--exact-planes" => options.exact_planes = true,
            // cargo bench passes --bench to harness = false targets.
            "--bench" => {}
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    Ok(options)
}

/// The similarity the current cloud is moved by: 25° about a tilted axis,
/// a few metres of translation, 5 % larger.
fn current_from_reference() -> Similarity3<f64> {
    Similarity3::from_parts(
        Translation3::new(2.0, -1.0, 0.5),
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(0.1, 0.2, 1.0)), 25f64.to_radians()),
        1.05,
    )
}

fn write_labels(path: &Path, labels: &[bool]) -> Result<()> {
    let text: String = labels.iter().map(|&l| if l { "1\n" } else { "0\n" }).collect();
    std::fs::write(path, text)?;
    Ok(())
}

fn matrix_json(t: &Similarity3<f64>) -> String {
    let m = t.to_homogeneous();
    let rows: Vec<String> = (0..4)
        .map(|i| format!("[{}]", (0..4).map(|j| format!("{:.12}", m[(i, j)])).collect::<Vec<_>>().join(", ")))
        .collect();
    format!("[{}]", rows.join(", "))
}

/// A pair on disk with its truth, and the same in memory.
struct Case {
    name: String,
    dir: PathBuf,
    reference: PointCloud,
    current: PointCloud,
    truth_reference: Vec<bool>,
    truth_current: Vec<bool>,
    current_from_reference: Similarity3<f64>,
}

fn write_case(case: &Case, noise_sigma_m: Option<f64>, extra: &str) -> Result<()> {
    std::fs::create_dir_all(&case.dir)?;
    cloud::ply::write(&case.dir.join("reference.ply"), &case.reference)?;
    cloud::ply::write(&case.dir.join("current.ply"), &case.current)?;
    write_labels(&case.dir.join("truth_reference.txt"), &case.truth_reference)?;
    write_labels(&case.dir.join("truth_current.txt"), &case.truth_current)?;
    let noise = noise_sigma_m.map_or("null".to_string(), |s| s.to_string());
    let json = format!(
        "{{\n  \"name\": \"{}\",\n  \"current_from_reference\": {},\n  \"scale\": {},\n  \"noise_sigma_m\": {noise}{extra}\n}}\n",
        case.name,
        matrix_json(&case.current_from_reference),
        case.current_from_reference.scaling(),
    );
    std::fs::write(case.dir.join("truth.json"), json)?;
    Ok(())
}

fn lattice_case(points: usize, data: &Path) -> Case {
    let pair = generate(&SyntheticParams {
        points_per_cloud: points,
        noise_sigma_m: NOISE_SIGMA_M,
        outlier_fraction: 0.002,
        truth_tolerance_m: TRUTH_TOLERANCE_M,
        with_changes: true,
        seed: 7,
        structure: Structure::LatticeTower,
    });
    let transform = current_from_reference();
    Case {
        name: format!("lattice-{points}"),
        dir: data.join(format!("lattice-{points}")),
        current: pair.current.transformed(&transform),
        reference: pair.reference,
        truth_reference: pair.truth_reference,
        truth_current: pair.truth_current,
        current_from_reference: transform,
    }
}

/// CPU seconds this process has used (user + system, all threads), from
/// /proc/self/stat; 0 where that is not available. On a shared machine the
/// CPU time of a stage is steadier than its wall time.
fn cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the command name (which may hold spaces) in parentheses.
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks = |k: usize| fields.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // utime and stime are fields 14 and 15 of the line, 12 and 13 here; 100 ticks a second on Linux.
    (ticks(11) + ticks(12)) / 100.0
}

/// Angle between two rotations (degrees), translation error (metres) and
/// relative scale error of `found` against `truth`.
fn errors(found: &Similarity3<f64>, truth: &Similarity3<f64>) -> (f64, f64, f64) {
    let rotation_deg = found.isometry.rotation.angle_to(&truth.isometry.rotation).to_degrees();
    let translation_m = (found.isometry.translation.vector - truth.isometry.translation.vector).norm();
    let scale = (found.scaling() / truth.scaling() - 1.0).abs();
    (rotation_deg, translation_m, scale)
}

struct Row {
    name: String,
    points: usize,
    register_s: f64,
    compare_s: f64,
    register_cpu_s: f64,
    compare_cpu_s: f64,
    rotation_deg: f64,
    translation_m: f64,
    scale_error: f64,
    precision: f64,
    recall: f64,
    defects: String,
}

fn run_case(case: &Case, initial: InitialGuess, estimate_scale: bool, exact_planes: bool) -> Result<Row> {
    let config = RegistrationConfig { initial, estimate_scale, ..RegistrationConfig::default() };
    let (started, cpu) = (Instant::now(), cpu_s());
    let registration = registration::register(&case.reference, &case.current, &config)?;
    let (register_s, register_cpu_s) = (started.elapsed().as_secs_f64(), cpu_s() - cpu);
    let (started, cpu) = (Instant::now(), cpu_s());
    let aligned = case.current.transformed(&registration.reference_from_current);
    let params = CompareParams { exact_planes, ..CompareParams::default() };
    let comparison = compare::compare(&case.reference, &aligned, &params)?;
    let (compare_s, compare_cpu_s) = (started.elapsed().as_secs_f64(), cpu_s() - cpu);
    let metrics = compare::metrics::evaluate(
        &comparison,
        &case.reference,
        &aligned,
        &case.truth_reference,
        &case.truth_current,
        compare::metrics::DEFAULT_COVERAGE,
    )?;
    let (rotation_deg, translation_m, scale_error) =
        errors(&registration.reference_from_current, &case.current_from_reference.inverse());
    let mut kinds: Vec<&str> = comparison.defects.iter().map(|d| d.kind.name()).collect();
    kinds.sort_unstable();
    Ok(Row {
        name: if exact_planes { format!("{} exact", case.name) } else { case.name.clone() },
        points: case.reference.len() + case.current.len(),
        register_s,
        compare_s,
        register_cpu_s,
        compare_cpu_s,
        rotation_deg,
        translation_m,
        scale_error,
        precision: metrics.points.precision,
        recall: metrics.points.recall,
        defects: kinds.join(","),
    })
}

fn print_rows(rows: &[Row]) {
    println!("wall-clock seconds, and CPU seconds (all threads) in parentheses:");
    println!(
        "{:<16} {:>8} {:>13} {:>13} {:>13} {:>8} {:>9} {:>8} {:>6} {:>6}  defects",
        "case", "points", "register", "compare", "total", "rot (°)", "trans (m)", "scale %", "prec", "recall"
    );
    let both = |wall: f64, cpu: f64| format!("{wall:.2} ({cpu:.2})");
    for r in rows {
        println!(
            "{:<16} {:>8} {:>13} {:>13} {:>13} {:>8.4} {:>9.4} {:>8.4} {:>6.3} {:>6.3}  {}",
            r.name,
            r.points,
            both(r.register_s, r.register_cpu_s),
            both(r.compare_s, r.compare_cpu_s),
            both(r.register_s + r.compare_s, r.register_cpu_s + r.compare_cpu_s),
            r.rotation_deg,
            r.translation_m,
            r.scale_error * 100.0,
            r.precision,
            r.recall,
            r.defects
        );
    }
}

/// Two partial bunny scans: rigid registration quality.
fn bunny(shared: &Path) -> Result<()> {
    let dir = shared.join("pcl-bunny-scans");
    let (a, b) = (dir.join("bun0.pcd"), dir.join("bun4.pcd"));
    if !a.exists() || !b.exists() {
        println!("bunny: {} not found, skipped", dir.display());
        return Ok(());
    }
    let (reference, current) = (cloud::read(&a)?, cloud::read(&b)?);
    let config = RegistrationConfig { estimate_scale: false, ..RegistrationConfig::default() };
    let started = Instant::now();
    match registration::register(&reference, &current, &config) {
        Ok(r) => println!(
            "bunny bun4 → bun0 ({} / {} points): {:.3} s, RMSE {:.5} m, inliers {:.1} %, rotation {:.1}°, {} iterations{}",
            reference.len(),
            current.len(),
            started.elapsed().as_secs_f64(),
            r.rmse_m,
            r.inlier_fraction * 100.0,
            r.reference_from_current.isometry.rotation.angle().to_degrees(),
            r.iterations,
            if r.converged { "" } else { " (not converged)" }
        ),
        Err(e) => {
            println!("bunny bun4 → bun0: registration failed after {:.3} s: {e}", started.elapsed().as_secs_f64())
        }
    }
    Ok(())
}

/// Where the Brighton ball is cut out: a point of the survey a third of the
/// way along the bounding box, radius 4 m.
const BRIGHTON_RADIUS_M: f64 = 4.0;

fn brighton_case(shared: &Path, data: &Path) -> Result<Option<(Case, Point3<f64>)>> {
    let path = shared.join("drone-brighton-beach").join("model.laz");
    if !path.exists() {
        println!("brighton: {} not found, skipped", path.display());
        return Ok(None);
    }
    let mut reference = cloud::read(&path)?;
    reference.scalars.clear();
    let bounds = reference.bounds().ok_or("empty survey")?;
    let aim = bounds.min + (bounds.max - bounds.min).component_mul(&Vector3::new(0.35, 0.4, 0.5));
    // The survey point nearest the aim, so the ball is on the surface.
    let center = *reference
        .positions
        .iter()
        .min_by(|p, q| (*p - aim).xy().norm().total_cmp(&(*q - aim).xy().norm()))
        .ok_or("empty survey")?;
    let removed: Vec<bool> = reference.positions.iter().map(|p| (p - center).norm() <= BRIGHTON_RADIUS_M).collect();
    let kept: Vec<usize> = (0..reference.len()).filter(|&i| !removed[i]).collect();
    let centroid = reference.centroid().ok_or("empty survey")?;
    // A small rigid motion about the survey's centroid: 2° yaw, 1° roll, 0.5 m.
    let motion = Similarity3::from_parts(Translation3::from(centroid.coords), UnitQuaternion::identity(), 1.0)
        * Similarity3::from_parts(
            Translation3::new(0.5, -0.3, 0.2),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_euler_angles(
                1f64.to_radians(),
                0.0,
                2f64.to_radians(),
            )),
            1.0,
        )
        * Similarity3::from_parts(Translation3::from(-centroid.coords), UnitQuaternion::identity(), 1.0);
    let current = reference.select(&kept)?.transformed(&motion);
    let truth_current = vec![false; current.len()];
    let case = Case {
        name: "brighton".into(),
        dir: data.join("brighton"),
        reference,
        current,
        truth_reference: removed,
        truth_current,
        current_from_reference: motion,
    };
    let extra = format!(
        ",\n  \"removed_center\": [{}, {}, {}],\n  \"removed_radius_m\": {BRIGHTON_RADIUS_M}",
        center.x, center.y, center.z
    );
    write_case(&case, None, &extra)?;
    Ok(Some((case, center)))
}

fn brighton(case: &Case, center: &Point3<f64>) -> Result<()> {
    let config = RegistrationConfig { estimate_scale: false, ..RegistrationConfig::default() };
    let started = Instant::now();
    let registration = registration::register(&case.reference, &case.current, &config)?;
    let register_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let aligned = case.current.transformed(&registration.reference_from_current);
    let params = CompareParams::default();
    let comparison = compare::compare(&case.reference, &aligned, &params)?;
    let compare_s = started.elapsed().as_secs_f64();
    let (rotation_deg, translation_m, _) =
        errors(&registration.reference_from_current, &case.current_from_reference.inverse());
    println!(
        "brighton ({} / {} points): register {register_s:.2} s, compare {compare_s:.2} s; rotation error {rotation_deg:.4}°, translation error {translation_m:.4} m",
        case.reference.len(),
        case.current.len()
    );
    for d in &comparison.defects {
        println!(
            "  defect #{} {} with {} points, centroid {:.1} m from the removed ball's centre",
            d.id,
            d.kind.name(),
            d.point_count(),
            (d.centroid - center).norm()
        );
    }
    let one = comparison.defects.len() == 1
        && comparison.defects[0].kind == compare::DefectKind::Missing
        && (comparison.defects[0].centroid - center).norm() < BRIGHTON_RADIUS_M;
    println!("  the removed ball is the one defect: {}", if one { "yes" } else { "no" });
    Ok(())
}

fn main() -> Result<()> {
    let options = options()?;
    let threads = rayon::current_num_threads();
    println!("twinspect compare bench: {threads} threads, data in {}", options.data.display());
    let mut rows = Vec::new();
    for &points in &options.sizes {
        let started = Instant::now();
        let case = lattice_case(points, &options.data);
        let generate_s = started.elapsed().as_secs_f64();
        write_case(&case, Some(NOISE_SIGMA_M), &format!(",\n  \"truth_tolerance_m\": {TRUTH_TOLERANCE_M}"))?;
        println!("generated {} in {generate_s:.2} s → {}", case.name, case.dir.display());
        if !options.generate_only {
            rows.push(run_case(&case, InitialGuess::Auto, true, false)?);
            if options.exact_planes {
                rows.push(run_case(&case, InitialGuess::Auto, true, true)?);
            }
        }
    }
    if !rows.is_empty() {
        print_rows(&rows);
    }
    if options.real {
        let shared = &options.shared;
        if let Some((case, center)) = brighton_case(shared, &options.data)? {
            println!("wrote brighton → {}", case.dir.display());
            if !options.generate_only {
                brighton(&case, &center)?;
            }
        }
        if !options.generate_only {
            bunny(shared)?;
        }
    }
    Ok(())
}
