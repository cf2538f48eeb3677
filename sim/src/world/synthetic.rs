//! Exact-pose captures of a scene, as a NeRF dataset: views on rings
//! around the structure rendered by [`Scene::render`], written as PNGs with
//! a nerfstudio `transforms.json` (OpenGL camera-to-world, scene ENU
//! metres) — the input reconstruction is measured on — and the visible
//! part of the truth surface to measure it against.

use std::path::Path;

use nalgebra::{Isometry3, Matrix4, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use super::render::{RenderOptions, framing, world_from_camera_looking_at};
use super::{CameraIntrinsics, Scene};

/// Ring elevations above the structure's centre, degrees.
const ELEVATIONS_DEG: [f64; 3] = [12.0, 32.0, 55.0];

/// `count` camera poses (OpenCV axes) on three rings about the structure,
/// far enough that its bounding sphere fills most of the shorter image side.
pub fn orbit_poses(scene: &Scene, intrinsics: &CameraIntrinsics, count: usize) -> Vec<Isometry3<f64>> {
    let (centre, radius_m, half_fov) = framing(scene, intrinsics);
    let distance_m = radius_m / (0.9 * half_fov).sin();
    let per_ring = count.div_ceil(ELEVATIONS_DEG.len());
    let mut poses = Vec::with_capacity(count);
    for (ring, elevation_deg) in ELEVATIONS_DEG.iter().enumerate() {
        for i in 0..per_ring {
            if poses.len() == count {
                break;
            }
            // Rings offset by a third of a step so no two views share an azimuth.
            let azimuth = (i as f64 + ring as f64 / 3.0) / per_ring as f64 * std::f64::consts::TAU;
            let e = elevation_deg.to_radians();
            let eye = centre + distance_m * Vector3::new(e.cos() * azimuth.sin(), e.cos() * azimuth.cos(), e.sin());
            if let Some(pose) = world_from_camera_looking_at(&eye, &centre) {
                poses.push(pose);
            }
        }
    }
    poses
}

/// The structure's volume for reconstructing it: its bounding box grown
/// by `margin_fraction` of the diagonal, from `ground_clearance_m` above
/// the ground (which is not the structure).
pub fn structure_volume(scene: &Scene, margin_fraction: f64, ground_clearance_m: f64) -> (Point3<f64>, Point3<f64>) {
    let (min, max) = scene.bounds();
    let margin = margin_fraction * (max - min).norm();
    (Point3::new(min.x - margin, min.y - margin, min.z.max(0.0) + ground_clearance_m), max + Vector3::repeat(margin))
}

/// Renders `poses` and writes `images/NNNN.png` and `transforms.json` into `dir`.
pub fn write_capture(
    scene: &Scene,
    intrinsics: &CameraIntrinsics,
    poses: &[Isometry3<f64>],
    dir: &Path,
) -> Result<(), String> {
    write_capture_reported(scene, intrinsics, poses, poses, dir)
}

/// Navigation error of a degraded capture: a bias every frame shares and
/// independent Gaussian noise per frame, as GNSS without RTK and an
/// attitude estimate give.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavigationError {
    /// Shared position bias, metres (ENU).
    pub bias_m: Vector3<f64>,
    /// Position noise per axis, metres (one σ).
    pub noise_m: f64,
    /// Attitude noise about each camera axis, degrees (one σ).
    pub attitude_noise_deg: f64,
    /// Seed of the noise.
    pub seed: u64,
}

/// `world_from_camera` poses with `error` applied: what telemetry would
/// have reported for them.
pub fn degrade(world_from_camera: &[Isometry3<f64>], error: &NavigationError) -> Vec<Isometry3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(error.seed);
    let mut normal = || {
        // Box–Muller: rand_distr is not needed for three numbers a frame.
        let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    world_from_camera
        .iter()
        .map(|pose| {
            let noise = Vector3::new(normal(), normal(), normal()) * error.noise_m;
            let tilt = Vector3::new(normal(), normal(), normal()) * error.attitude_noise_deg.to_radians();
            Isometry3::from_parts(
                nalgebra::Translation3::from(pose.translation.vector + error.bias_m + noise),
                pose.rotation * nalgebra::UnitQuaternion::from_scaled_axis(tilt),
            )
        })
        .collect()
}

/// Renders at the `true_poses` but writes the `reported_poses` (same
/// length) into transforms.json: a capture with degraded navigation.
pub fn write_capture_reported(
    scene: &Scene,
    intrinsics: &CameraIntrinsics,
    true_poses: &[Isometry3<f64>],
    reported_poses: &[Isometry3<f64>],
    dir: &Path,
) -> Result<(), String> {
    if true_poses.len() != reported_poses.len() {
        return Err(format!("{} true poses but {} reported", true_poses.len(), reported_poses.len()));
    }
    let images = dir.join("images");
    std::fs::create_dir_all(&images).map_err(|e| format!("{}: {e}", images.display()))?;
    let options = RenderOptions::default();
    let mut frames = Vec::with_capacity(true_poses.len());
    for (i, (pose, reported)) in true_poses.iter().zip(reported_poses).enumerate() {
        let file = format!("images/{i:04}.png");
        let image = scene.render(intrinsics, pose, &options);
        image.save(dir.join(&file)).map_err(|e| format!("{file}: {e}"))?;
        let opengl_from_opencv = Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
        let matrix = reported.to_homogeneous() * opengl_from_opencv;
        let rows: Vec<Vec<f64>> = (0..4).map(|r| (0..4).map(|c| matrix[(r, c)]).collect()).collect();
        frames.push(json!({"file_path": file, "transform_matrix": rows}));
    }
    let transforms = json!({
        "camera_model": "OPENCV",
        "fl_x": intrinsics.fx_px, "fl_y": intrinsics.fy_px,
        "cx": intrinsics.cx_px, "cy": intrinsics.cy_px,
        "w": intrinsics.width_px, "h": intrinsics.height_px,
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "frames": frames,
    });
    let path = dir.join("transforms.json");
    std::fs::write(&path, transforms.to_string()).map_err(|e| format!("{}: {e}", path.display()))
}

/// About `count` points spread over the structure's surface (by area)
/// that at least `min_views` of the cameras see unoccluded: the part of
/// the truth a reconstruction from those views can be asked to recover.
pub fn visible_surface_samples(
    scene: &Scene,
    intrinsics: &CameraIntrinsics,
    poses: &[Isometry3<f64>],
    count: usize,
    min_views: usize,
    seed: u64,
) -> Vec<Point3<f64>> {
    let mesh = scene.mesh();
    let areas: Vec<f64> = (0..mesh.triangles.len())
        .map(|t| {
            let [a, b, c] = mesh.corners(t);
            (b - a).cross(&(c - a)).norm() / 2.0
        })
        .collect();
    let total: f64 = areas.iter().sum();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut samples = Vec::with_capacity(count);
    for (t, area) in areas.iter().enumerate() {
        // Expected count per triangle, the fraction drawn at random.
        let expected = area / total * count as f64;
        let n = expected.floor() as usize + usize::from(rng.random::<f64>() < expected.fract());
        let [a, b, c] = mesh.corners(t);
        for _ in 0..n {
            let (mut u, mut v) = (rng.random::<f64>(), rng.random::<f64>());
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            let p = a + (b - a) * u + (c - a) * v;
            let seen = poses.iter().filter(|pose| sees(scene, intrinsics, pose, &p)).take(min_views).count();
            if seen >= min_views {
                samples.push(p);
            }
        }
    }
    samples
}

fn sees(scene: &Scene, intrinsics: &CameraIntrinsics, world_from_camera: &Isometry3<f64>, p: &Point3<f64>) -> bool {
    let in_camera = world_from_camera.inverse() * p;
    if in_camera.z <= 0.0 {
        return false;
    }
    let u = intrinsics.cx_px + intrinsics.fx_px * in_camera.x / in_camera.z;
    let v = intrinsics.cy_px + intrinsics.fy_px * in_camera.y / in_camera.z;
    if u < 0.0 || v < 0.0 || u >= f64::from(intrinsics.width_px) || v >= f64::from(intrinsics.height_px) {
        return false;
    }
    let eye = Point3::from(world_from_camera.translation.vector);
    let distance = (p - eye).norm();
    match scene.raycast(&eye, &(p - eye)) {
        Some(hit) => hit.distance_m > distance - 1e-3 * distance.max(1.0),
        None => true,
    }
}
