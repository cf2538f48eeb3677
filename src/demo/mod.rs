//! `twinspect demo`: a whole inspection of a simulated structure, end to
//! end, with no hardware and no external service. For one scene:
//!
//! 1. plan the orbit mission from the scene's spec (`missions/sim-<scene>.toml`);
//! 2. fly the **reference** capture: the simulated vehicle runs in-process
//!    and the onboard agent flies it over real MAVLink on UDP loopback,
//!    exactly as `twinspect fly` flies a drone;
//! 3. refine its poses from the images (bundle adjustment with the
//!    telemetry as priors), reconstruct it (multi-view stereo) and store the
//!    cloud as the asset's baseline in the embedded reference store;
//! 4. fly the **damaged** variant of the scene the same way, refine and
//!    reconstruct it;
//! 5. inspect it against the stored reference (`crate::inspect`: align,
//!    compare, report, record), with point labels from the simulator's
//!    ground truth so the report carries precision and recall;
//! 6. score the reported defects against the changes the simulator made
//!    ([`score`]).
//!
//! Layout of the scene's folder: `reference/` and `current/` (the two
//! capture datasets), `reference.ply` and `current.ply` (their clouds),
//! `truth_reference.txt` and `truth_current.txt` (one 0/1 label per point),
//! `report/` (the inspection report). The store is the caller's.
//!
//! The simulator is linked in for this command only (cargo feature `demo`):
//! it stands in for the aircraft and never reaches the flight code.

pub mod score;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::capture::pose_sync::Mount;
use crate::cloud::{Aabb, CloudError};
use crate::flight::state::Phase;
use crate::flight::supervisor::{FlightSummary, FlyConfig, FlyError, fly};
use crate::inspect::{InspectError, inspect};
use crate::inspection::{CompareOptions, TruthFiles};
use crate::link::param_file::ParamFile;
use crate::link::{Address, Identity, Link, LinkConfig, LinkError};
use crate::mission::MissionError;
use crate::mission::planner::{self, MissionPlan};
use crate::mission::spec::MissionSpec;
use crate::mqtt::{Mqtt, MqttConfig, MqttError};
use crate::reconstruct::{self, BoundsSource, Preset, Progress, ReconstructError, ReconstructOptions};
use crate::refine::{self, RefineError, RefineOptions, bundle::PriorSigma};
use crate::store::{NewAsset, Store, StoreError, StructureSpec};
use crate::vehicle::{Vehicle, VehicleConfig, VehicleError};
use score::{DefectScore, ExpectedChange};
use twinspect_sim::config::SimConfig;
use twinspect_sim::runner::SimVehicle;
use twinspect_sim::world::truth::ChangeTruth;
use twinspect_sim::world::{Scene, Variant};

/// A scene the demo knows.
#[derive(Debug, Clone, Copy)]
pub struct DemoScene {
    /// The simulator's name for it.
    pub name: &'static str,
    /// Its mission spec (embedded, so the demo runs from any directory).
    pub spec_toml: &'static str,
    /// The reconstruction preset the demo uses unless told one
    /// ([`DemoConfig::preset`]).
    pub preset: Preset,
}

/// The scenes the demo knows.
///
/// The chair is reconstructed at the standard preset: its posts are 5 and
/// 7 cm square, narrower than one and a half of the fast preset's 5 × 5 px
/// windows at its 13 mm pixel footprint, so both fast models blur around
/// them by 2–3 cm and the old armrest's ends, 2–3 cm from a post, are lost
/// in that blur (point recall 0.87–0.89 against the paper's 0.92). At the
/// standard preset's 6.5 mm it was 0.95–0.97 in five runs (README, `demo`);
/// two of them had a false strip on a post's face, a blurred edge in one
/// model, which the comparison's least side now drops (a defect narrower
/// than it must stand off by it). The tower and the dog have no such part
/// and stay fast (half the reconstruction time).
pub const SCENES: [DemoScene; 3] = [
    DemoScene { name: "tower", spec_toml: include_str!("../../missions/sim-tower.toml"), preset: Preset::Fast },
    DemoScene { name: "dog", spec_toml: include_str!("../../missions/sim-dog.toml"), preset: Preset::Fast },
    DemoScene { name: "chair", spec_toml: include_str!("../../missions/sim-chair.toml"), preset: Preset::Standard },
];

/// The PX4 parameter baseline the agent checks the simulated vehicle against.
const PX4_BASELINE: &str = include_str!("../../firmware-config/px4/inspection-quad.params");

/// A reconstructed point belongs to the surface of its variant nearest to
/// it within this fraction of the structure's bounding-box diagonal (twice
/// the reconstruction benchmark's 1 % accuracy bound).
pub const TRUTH_TOLERANCE_FRACTION: f64 = 0.02;

/// The truth labels a point changed when that surface is a changed part
/// and the other variant has no surface within this fraction of the
/// diagonal: the reconstruction benchmark's accuracy bound, below which
/// two models of the same surface are not told apart.
pub const TRUTH_MIN_CHANGE_FRACTION: f64 = 0.01;

/// The lower edges of the bands of true change size (fractions of the
/// diagonal, the first the truth's least change) over which the demo
/// reports point recall: a change of a few centimetres beside an
/// unchanged part is lost in the models' blur of a few pixel footprints,
/// one of ten centimetres is not, and the single recall figure mixes them.
pub const RECALL_BAND_FRACTIONS: [f64; 5] = [TRUTH_MIN_CHANGE_FRACTION, 0.015, 0.02, 0.03, 0.05];

/// The telemetry's uncertainty (one σ) the pose refinement is told: the
/// simulator's GNSS is RTK-grade (white noise 1 cm horizontal and 1.5 cm
/// vertical, a wandering 1 cm bias) and the pose at exposure time is
/// interpolated between telemetry samples (1–3 cm off in `poses.csv`'s
/// sync residuals): the RTK figures `twinspect refine --help` gives.
pub const TELEMETRY_PRIOR: PriorSigma = PriorSigma { horizontal_m: 0.02, vertical_m: 0.03, attitude_deg: 0.1 };

/// How to run a scene.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    /// The scene's output folder (created; must not hold a capture yet).
    pub out_dir: PathBuf,
    /// The simulator's speed-up over real time.
    pub time_scale: f64,
    /// Reconstruction quality; `None`: the scene's own ([`DemoScene::preset`]).
    pub preset: Option<Preset>,
    /// An MQTT broker the agent reports to, if any.
    pub mqtt_url: Option<String>,
    /// Image size against the scene's camera (1 = as specified; 0.5 = half
    /// the pixels each way, the GSD goal relaxed to match, so the same
    /// orbit is flown with smaller images: a quicker, coarser run).
    pub image_scale: f64,
}

/// What the demo tells its caller as it goes.
pub trait Narrator: Sync {
    /// A phase begins.
    fn begin(&self, scene: &str, phase: &str);
    /// A phase ended after `seconds`; `detail` says what it produced.
    fn end(&self, scene: &str, phase: &str, seconds: f64, detail: &str);
    /// The reconstruction's progress.
    fn progress(&self) -> &dyn Progress;
}

/// The time one phase took.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseTime {
    /// plan, fly reference, refine reference, reconstruct reference, store baseline, fly damaged,
    /// refine current, reconstruct current, inspect.
    pub phase: String,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// The figures of one scene (a row of `summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneSummary {
    /// The scene.
    pub name: String,
    /// The reconstruction preset both models were made with.
    pub preset: Preset,
    /// Changes the simulator made.
    pub expected_defects: usize,
    /// Of those, found by a defect.
    pub found_defects: usize,
    /// Defects that match no change.
    pub false_defects: usize,
    /// Point-level precision against the simulator's labels.
    pub point_precision: f64,
    /// Point-level recall.
    pub point_recall: f64,
    /// Defect-level precision (defects that found a change / defects).
    pub defect_precision: f64,
    /// Defect-level recall (changes found / changes).
    pub defect_recall: f64,
    /// Point-level recall by the size of the true change
    /// ([`RECALL_BAND_FRACTIONS`]): what the models resolve.
    pub point_recall_by_change: Vec<score::RecallBand>,
    /// Reading, aligning and comparing the two clouds, seconds.
    pub compare_s: f64,
    /// The whole scene, seconds.
    pub total_s: f64,
    /// Each phase.
    pub phases: Vec<PhaseTime>,
    /// Each defect and the change it found.
    pub defects: DefectScore,
    /// The report folder.
    pub report_dir: PathBuf,
}

/// Why a scene could not be inspected.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Not one of [`SCENES`].
    #[error("unknown scene {0:?}: expected tower, dog or chair")]
    UnknownScene(String),
    /// The scene's mission spec does not plan.
    #[error(transparent)]
    Mission(#[from] MissionError),
    /// The simulator did not start.
    #[error("the simulator for {scene} did not start: {message}")]
    Simulator {
        /// The scene.
        scene: String,
        /// Why.
        message: String,
    },
    /// The agent could not reach the simulated autopilot.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The autopilot was not found or not usable.
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
    /// The broker given with `--mqtt` refused.
    #[error(transparent)]
    Mqtt(#[from] MqttError),
    /// The flight failed.
    #[error(transparent)]
    Fly(#[from] FlyError),
    /// The flight ended without the full coverage.
    #[error("the {variant} flight of {scene} ended {phase} with {stored} of {planned} captures")]
    Incomplete {
        /// The scene.
        scene: String,
        /// reference or damaged.
        variant: &'static str,
        /// How it ended.
        phase: String,
        /// Captures stored.
        stored: usize,
        /// Captures planned.
        planned: usize,
    },
    /// A capture could not be reconstructed.
    #[error("reconstructing {path}: {source}")]
    Reconstruct {
        /// The capture folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: ReconstructError,
    },
    /// A capture's poses could not be refined.
    #[error("refining the poses of {path}: {source}")]
    Refine {
        /// The capture folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: RefineError,
    },
    /// A cloud could not be written.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// The reference store refused.
    #[error(transparent)]
    Store(Box<StoreError>),
    /// The inspection failed.
    #[error(transparent)]
    Inspect(Box<InspectError>),
    /// The simulator's ground truth could not be built.
    #[error("the ground truth of {scene}: {message}")]
    Truth {
        /// The scene.
        scene: String,
        /// Why.
        message: String,
    },
    /// A file could not be written.
    #[error(transparent)]
    Write(#[from] crate::fs_atomic::WriteError),
    /// The inspection carried no metrics although labels were given.
    #[error("the inspection of {0} has no ground-truth metrics")]
    NoMetrics(String),
}

// Boxed: store and inspection errors carry paths and hashes, and every
// Result of the demo would otherwise be as large as they are.
impl From<InspectError> for DemoError {
    fn from(error: InspectError) -> Self {
        DemoError::Inspect(Box::new(error))
    }
}

impl From<StoreError> for DemoError {
    fn from(error: StoreError) -> Self {
        DemoError::Store(Box::new(error))
    }
}

/// Runs the whole inspection of `scene`, recording the asset, its baseline
/// and the inspection in `store`.
pub async fn run_scene(
    scene: &str,
    config: &DemoConfig,
    store: &mut Store,
    narrator: &dyn Narrator,
) -> Result<SceneSummary, DemoError> {
    let started = Instant::now();
    let known =
        SCENES.iter().find(|known| known.name == scene).ok_or_else(|| DemoError::UnknownScene(scene.to_string()))?;
    let (spec_text, preset) = (known.spec_toml, config.preset.unwrap_or(known.preset));
    let mut phases = Phases { scene, narrator, list: Vec::new() };

    let t = phases.begin("plan");
    let spec_path = PathBuf::from(format!("missions/sim-{scene}.toml"));
    let mut spec = MissionSpec::parse(&spec_path, spec_text)?;
    scale_images(&mut spec, config.image_scale);
    let plan = planner::plan(&spec)?;
    let hashes = (format!("{:x}", Sha256::digest(spec_text)), plan_sha256(&plan));
    phases.end("plan", t, format!("{} captures in {} sortie(s)", plan.captures.len(), plan.sorties.len()));

    let flight = Flight { scene, plan: &plan, hashes: &hashes, config, preset };
    let reference = flight.capture_and_model(Variant::Reference, &mut phases).await?;
    let (reference_dir, reference_ply) = (&reference.dir, &reference.ply);

    let t = phases.begin("store baseline");
    let model = store_baseline(store, &spec, spec_text, &spec_path, reference_ply, reference_dir)?;
    phases.end("store baseline", t, format!("model {model} is the reference of {}", spec.name));

    let current = flight.capture_and_model(Variant::Damaged, &mut phases).await?;
    let (current_dir, current_ply) = (&current.dir, &current.ply);

    let t = phases.begin("inspect");
    let truth = ChangeTruth::builtin(scene)
        .map_err(|e| DemoError::Truth { scene: scene.to_string(), message: e.to_string() })?;
    let changes = expected_changes(&truth);
    let diagonal_m = structure_diagonal_m(&truth);
    let tolerance_m = TRUTH_TOLERANCE_FRACTION * diagonal_m;
    let min_change_m = TRUTH_MIN_CHANGE_FRACTION * diagonal_m;
    let truth_files = TruthFiles {
        reference: config.out_dir.join("truth_reference.txt"),
        current: config.out_dir.join("truth_current.txt"),
    };
    let band_edges_m: Vec<f64> = RECALL_BAND_FRACTIONS.iter().map(|f| f * diagonal_m).collect();
    let mut bands = Vec::with_capacity(2);
    for (variant, ply, labels) in [
        (Variant::Reference, reference_ply, &truth_files.reference),
        (Variant::Damaged, current_ply, &truth_files.current),
    ] {
        let cloud = crate::cloud::read(ply)?;
        let changed = truth.label_variant_points(variant, &cloud.positions, tolerance_m, min_change_m);
        let text: String = changed.iter().map(|&c| if c { "1\n" } else { "0\n" }).collect();
        crate::fs_atomic::write(labels, text.as_bytes())?;
        bands.push(change_size_bands(&truth, variant, &cloud.positions, tolerance_m, &band_edges_m, &changed));
    }
    // Both clouds are in the asset's georeferenced ENU frame at true scale
    // (the poses come from RTK GNSS): ICP starts where they are and stays
    // rigid (a scale fitted between two noisy models only adds error).
    // Neither model resolves a feature narrower than its stereo matching
    // window, which each PLY records: the least defect side follows from it
    // (`inspection::MIN_DEFECT_RESOLUTIONS`), as for any `twinspect inspect`.
    let options = CompareOptions {
        start_at_identity: true,
        estimate_scale: false,
        truth: Some(truth_files),
        ..CompareOptions::default()
    };
    let report_dir = config.out_dir.join("report");
    let source = current_dir.display().to_string();
    let inspected = tokio::task::block_in_place(|| {
        inspect(store, &spec.name, current_ply, "enu", Some(&source), &options, &report_dir)
    })?;
    let timings = inspected.outcome.timings;
    let compare_s = timings.read_s + timings.register_s + timings.compare_s;
    let metrics = inspected.outcome.metrics.ok_or_else(|| DemoError::NoMetrics(scene.to_string()))?;
    let scored = score::score(&inspected.outcome.comparison.defects, &changes, tolerance_m);
    let comparison = &inspected.outcome.comparison;
    let found: Vec<bool> = comparison.reference.changed.iter().chain(&comparison.current.changed).copied().collect();
    let band_of_point: Vec<Option<usize>> = bands.concat();
    let point_recall_by_change = score::recall_by_change_size(&band_edges_m, &band_of_point, &found);
    phases.end(
        "inspect",
        t,
        format!(
            "{} defect(s): {} of {} changes found, {} false; compare {compare_s:.2} s",
            inspected.defect_count, scored.found, scored.expected, scored.false_defects
        ),
    );

    Ok(SceneSummary {
        name: scene.to_string(),
        preset,
        expected_defects: scored.expected,
        found_defects: scored.found,
        false_defects: scored.false_defects,
        point_precision: metrics.points.precision,
        point_recall: metrics.points.recall,
        defect_precision: ratio(scored.defects.len() - scored.false_defects, scored.defects.len()),
        defect_recall: ratio(scored.found, scored.expected),
        point_recall_by_change,
        compare_s,
        total_s: started.elapsed().as_secs_f64(),
        phases: phases.list,
        defects: scored,
        report_dir,
    })
}

/// Scales the camera's pixel count by `scale` each way and the GSD goal
/// by its inverse: the same optics and flight path, smaller images.
fn scale_images(spec: &mut MissionSpec, scale: f64) {
    if (scale - 1.0).abs() < 1e-9 || !(scale.is_finite() && scale > 0.0) {
        return;
    }
    let camera = &mut spec.camera;
    camera.image_width_px = ((f64::from(camera.image_width_px) * scale).round() as u32).max(1);
    camera.image_height_px = ((f64::from(camera.image_height_px) * scale).round() as u32).max(1);
    spec.target_gsd_m_px /= scale;
}

/// The phases of one scene as they end, told to the narrator and timed.
struct Phases<'a> {
    scene: &'a str,
    narrator: &'a dyn Narrator,
    list: Vec<PhaseTime>,
}

impl Phases<'_> {
    fn begin(&self, phase: &str) -> Instant {
        self.narrator.begin(self.scene, phase);
        Instant::now()
    }

    fn end(&mut self, phase: &str, since: Instant, detail: String) {
        let seconds = since.elapsed().as_secs_f64();
        self.narrator.end(self.scene, phase, seconds, &detail);
        self.list.push(PhaseTime { phase: phase.to_string(), seconds });
    }
}

/// One flight's capture and model.
struct Modelled {
    /// The capture dataset.
    dir: PathBuf,
    /// Its cloud (recording its resolution).
    ply: PathBuf,
}

/// What both flights of a scene share.
struct Flight<'a> {
    scene: &'a str,
    plan: &'a MissionPlan,
    hashes: &'a (String, String),
    config: &'a DemoConfig,
    /// The reconstruction preset (the config's, else the scene's).
    preset: Preset,
}

impl Flight<'_> {
    /// Flies `variant`, refines its poses and reconstructs its capture:
    /// phases "fly reference", "refine reference" and "reconstruct
    /// reference" into `reference/` and `reference.ply`, or "fly damaged",
    /// "refine current" and "reconstruct current" into `current/` and
    /// `current.ply`.
    async fn capture_and_model(&self, variant: Variant, phases: &mut Phases<'_>) -> Result<Modelled, DemoError> {
        let (fly_phase, refine_phase, reconstruct_phase, name) = match variant {
            Variant::Reference => ("fly reference", "refine reference", "reconstruct reference", "reference"),
            Variant::Damaged => ("fly damaged", "refine current", "reconstruct current", "current"),
        };
        let dir = self.config.out_dir.join(name);
        let t = phases.begin(fly_phase);
        let flown = fly_scene(self.scene, variant, self.plan, self.hashes, &dir, self.config).await?;
        phases.end(fly_phase, t, flight_detail(&flown));

        let t = phases.begin(refine_phase);
        let refined = refine_poses(&dir, phases.narrator)?;
        phases.end(refine_phase, t, refined);

        let t = phases.begin(reconstruct_phase);
        let ply = self.config.out_dir.join(format!("{name}.ply"));
        let (points, pixel_footprint_m) = reconstruct_to(&dir, &ply, self.preset, phases.narrator)?;
        let detail =
            format!("{points} points, {:.1} mm per pixel ({} preset)", 1000.0 * pixel_footprint_m, self.preset.name());
        phases.end(reconstruct_phase, t, detail);
        Ok(Modelled { dir, ply })
    }
}

fn ratio(numerator: usize, denominator: usize) -> f64 {
    if denominator == 0 { 1.0 } else { numerator as f64 / denominator as f64 }
}

fn plan_sha256(plan: &MissionPlan) -> String {
    // A plan always serialises (plain numbers and strings); an empty hash
    // would only weaken the dataset's provenance, not the flight.
    let bytes = serde_json::to_vec(plan).unwrap_or_default();
    format!("{:x}", Sha256::digest(bytes))
}

fn flight_detail(summary: &FlightSummary) -> String {
    format!("{} of {} captures stored, {} re-shot", summary.stored, summary.planned, summary.reshot.len())
}

/// Flies `plan` over the simulated `variant` of `scene`, writing the capture into `out`.
async fn fly_scene(
    scene: &str,
    variant: Variant,
    plan: &MissionPlan,
    (spec_sha256, plan_sha256): &(String, String),
    out: &Path,
    config: &DemoConfig,
) -> Result<FlightSummary, DemoError> {
    let variant_name = match variant {
        Variant::Reference => "reference",
        Variant::Damaged => "damaged",
    };
    let world = Scene::builtin(scene, variant)
        .map_err(|e| DemoError::Simulator { scene: scene.into(), message: e.to_string() })?;
    let launch = plan.frame().geodetic_from_enu(&Vector3::from(plan.home_enu_m));
    let home = twinspect_sim::geo::Geodetic {
        lat_deg: launch.lat_deg,
        lon_deg: launch.lon_deg,
        alt_amsl_m: launch.alt_amsl_m,
    };
    let camera = twinspect_sim::config::CameraConfig {
        width_px: plan.spec.camera.image_width_px,
        height_px: plan.spec.camera.image_height_px,
        ..Default::default()
    };
    let sim_config = SimConfig {
        camera,
        home: Some(home),
        time_scale: config.time_scale,
        variant: variant_name.to_string(),
        scene: Some(scene.to_string()),
        ..SimConfig::default()
    };
    let sim = SimVehicle::spawn(sim_config, Some(Arc::new(world)))
        .await
        .map_err(|e| DemoError::Simulator { scene: scene.to_string(), message: e.to_string() })?;
    let baseline_path = Path::new("firmware-config/px4/inspection-quad.params");
    let baseline = ParamFile::parse(baseline_path, PX4_BASELINE).map_err(|e| DemoError::Simulator {
        scene: scene.to_string(),
        message: format!("the embedded parameter baseline: {e}"),
    })?;
    let fly_config = FlyConfig {
        plan: plan.clone(),
        spec_sha256: spec_sha256.clone(),
        plan_sha256: plan_sha256.clone(),
        out_dir: out.to_path_buf(),
        resume: false,
        baseline: Some(baseline),
        // A fresh simulated vehicle has the simulator's defaults: apply the
        // baseline, as a crew would on a new airframe.
        apply_baseline: true,
        force: false,
        camera_component: 100,
        // The simulator's camera mount.
        mount: Mount { offset_frd_m: Vector3::new(0.1, 0.0, 0.05) },
        preflight_wait: Duration::from_secs(30),
        reshoot_timeout: Duration::from_secs(60),
        camera_folder: None,
    };
    let flown = async {
        let link = Link::connect(LinkConfig::new(Address::UdpOut(sim.local_addr), Identity::companion(1))).await?;
        let vehicle =
            Arc::new(Vehicle::connect(Arc::new(link), Duration::from_secs(10), VehicleConfig::default()).await?);
        let mqtt = match &config.mqtt_url {
            Some(url) => {
                let id = format!("demo-{scene}-{variant_name}");
                Some(Mqtt::start(MqttConfig::new(url, &id, out.join("mqtt-outbox"))).await?)
            }
            None => None,
        };
        let handle = mqtt.as_ref().map(|(m, _)| m.clone());
        let summary = fly(vehicle, fly_config, mqtt).await?;
        if let Some(m) = handle {
            m.shutdown(Duration::from_secs(10)).await;
        }
        Ok::<_, DemoError>(summary)
    }
    .await;
    sim.shutdown().await;
    let summary = flown?;
    match summary.phase {
        Phase::Finished { complete: true, .. } => Ok(summary),
        _ => Err(DemoError::Incomplete {
            scene: scene.to_string(),
            variant: variant_name,
            phase: summary.phase.name().to_string(),
            stored: summary.stored,
            planned: summary.planned,
        }),
    }
}

/// Refines the poses of the capture in `capture` in place (bundle
/// adjustment with the telemetry as priors; the telemetry poses stay as
/// transforms.prior.json), as a photogrammetry pipeline does before dense
/// matching; returns what it did in a line.
///
/// Why: each frame's telemetry pose carries its own GNSS and exposure-time
/// error (a centimetre or two), so every view's depth map lands on the
/// surface shifted by its own error, and the fused cloud holds several
/// copies of a face centimetres apart. On the dog's flank that spread
/// the face over 4–9 cm (against a change threshold of 2 cm) and the two
/// flights' copies differed enough to make false defects; from refined
/// poses the face is one layer ±5 mm and fusion keeps twice the points.
fn refine_poses(capture: &Path, narrator: &dyn Narrator) -> Result<String, DemoError> {
    let options = RefineOptions { prior: TELEMETRY_PRIOR, ..RefineOptions::default() };
    let refine_error = |source| DemoError::Refine { path: capture.to_path_buf(), source };
    let (written, refinement) = tokio::task::block_in_place(|| {
        let refinement = refine::refine(capture, &options, narrator.progress())?;
        Ok((refine::output::write(&refinement, None)?, refinement))
    })
    .map_err(refine_error)?;
    Ok(format!(
        "{} frames refined, {} rejected; reprojection median {:.2} px → {:.2} px",
        written.frames_kept, written.frames_rejected, refinement.before.median_px, refinement.after.median_px
    ))
}

/// Reconstructs the capture in `capture` into `ply`; returns the point
/// count and the pixel footprint.
fn reconstruct_to(
    capture: &Path,
    ply: &Path,
    preset: Preset,
    narrator: &dyn Narrator,
) -> Result<(usize, f64), DemoError> {
    let options = ReconstructOptions::new(preset, BoundsSource::Auto);
    let result = tokio::task::block_in_place(|| reconstruct::reconstruct_mvs(capture, &options, narrator.progress()))
        .map_err(|source| DemoError::Reconstruct { path: capture.to_path_buf(), source })?;
    crate::cloud::ply::write(ply, &result.cloud)?;
    Ok((result.cloud.len(), result.pixel_footprint_m))
}

/// Adds the asset (first time) and makes `ply` its reference model.
fn store_baseline(
    store: &mut Store,
    spec: &MissionSpec,
    spec_text: &str,
    spec_path: &Path,
    ply: &Path,
    capture: &Path,
) -> Result<crate::store::ModelId, DemoError> {
    let mut tx = store.transaction()?;
    if tx.find_asset(&spec.name)?.is_none() {
        tx.add_asset(&NewAsset {
            name: spec.name.clone(),
            location: Some(spec.origin),
            spec: Some(StructureSpec { path: Some(spec_path.display().to_string()), toml: spec_text.to_string() }),
        })?;
    }
    let source = capture.display().to_string();
    let model = tx.add_model(&spec.name, ply, "enu", Some(&source))?;
    tx.set_baseline(&spec.name, model)?;
    tx.commit()?;
    Ok(model)
}

fn expected_changes(truth: &ChangeTruth) -> Vec<ExpectedChange> {
    truth
        .changes
        .iter()
        .map(|c| ExpectedChange {
            id: c.id.clone(),
            kind: serde_json::to_value(c.kind).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default(),
            bounds: Aabb { min: c.bbox_min_m.into(), max: c.bbox_max_m.into() },
        })
        .collect()
}

/// Each point's band of true change size (`edges_m` ascending, the first
/// the truth's least change, so a point is in a band exactly when
/// `changed` says so): the last edge at which it is still labelled changed.
fn change_size_bands(
    truth: &ChangeTruth,
    variant: Variant,
    positions: &[nalgebra::Point3<f64>],
    tolerance_m: f64,
    edges_m: &[f64],
    changed: &[bool],
) -> Vec<Option<usize>> {
    let mut bands: Vec<Option<usize>> = changed.iter().map(|&c| c.then_some(0)).collect();
    for (b, &edge_m) in edges_m.iter().enumerate().skip(1) {
        let still = truth.label_variant_points(variant, positions, tolerance_m, edge_m);
        for (band, still) in bands.iter_mut().zip(still) {
            if still && band.is_some() {
                *band = Some(b);
            }
        }
    }
    bands
}

/// The diagonal of the reference structure's bounding box, metres.
fn structure_diagonal_m(truth: &ChangeTruth) -> f64 {
    let (min, max) = truth.reference.bounds();
    (max - min).norm()
}
