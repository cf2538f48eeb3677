//! Bundle adjustment: Levenberg–Marquardt over camera poses and 3D points,
//! minimising reprojection error under a Huber loss, with every camera's
//! telemetry pose as a prior weighted by its uncertainty. The priors hold
//! the solution in the georeferenced frame at true scale (no gauge
//! freedom is left for the comparison to undo).
//!
//! The normal equations are solved by the Schur complement on the points
//! (Triggs et al., "Bundle Adjustment — A Modern Synthesis"): each point's
//! 3 × 3 block is eliminated and the reduced camera system (6 unknowns per
//! camera, dense) is solved by Cholesky. A pose is its world-from-camera
//! rotation R and centre c; a step perturbs R on the right (R·exp(θ)) and
//! c additively. Residuals are in pixels. With `--intrinsics focal|full`,
//! the shared intrinsics correction ([`super::intrinsics`]) adds one or five
//! unknowns at the end of the reduced system, coupled to every camera.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix2x3, Matrix3, Matrix5, Matrix5x3, Matrix6, Matrix6x5, Point3, Translation3,
    UnitQuaternion, Vector2, Vector3, Vector5, Vector6,
};
use rayon::prelude::*;

use super::intrinsics::{Correction, IntrinsicsMode};

/// A camera's pose as the adjustment holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// World-from-camera rotation (OpenCV camera axes).
    pub world_from_camera: UnitQuaternion<f64>,
    /// The camera centre in the world, metres.
    pub centre_m: Vector3<f64>,
}

impl Pose {
    /// From a camera-from-world isometry.
    pub fn from_camera_from_world(camera_from_world: &Isometry3<f64>) -> Pose {
        let world_from_camera = camera_from_world.inverse();
        Pose { world_from_camera: world_from_camera.rotation, centre_m: world_from_camera.translation.vector }
    }

    /// As a camera-from-world isometry.
    pub fn camera_from_world(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.centre_m), self.world_from_camera).inverse()
    }

    /// A world point in this camera's frame.
    pub fn to_camera(&self, point: &Point3<f64>) -> Vector3<f64> {
        self.world_from_camera.inverse() * (point.coords - self.centre_m)
    }
}

/// How much the telemetry is trusted (one standard deviation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorSigma {
    /// Horizontal position, metres.
    pub horizontal_m: f64,
    /// Vertical position, metres.
    pub vertical_m: f64,
    /// Attitude about every axis, degrees.
    pub attitude_deg: f64,
}

/// One observation of a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The point's index.
    pub point: usize,
    /// The camera's index.
    pub camera: usize,
    /// Where it was seen: normalised image coordinates (x/z, y/z).
    pub ray: Vector2<f64>,
}

/// The adjustment's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleParams {
    /// Most LM iterations.
    pub max_iterations: usize,
    /// Huber's threshold, pixels: residuals beyond it count linearly.
    pub huber_px: f64,
}

/// What the adjustment did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleSummary {
    /// Iterations run.
    pub iterations: usize,
    /// Robust cost before and after.
    pub initial_cost: f64,
    /// Robust cost at the end.
    pub final_cost: f64,
    /// Whether it stopped because the cost stopped falling (not at the limit).
    pub converged: bool,
}

/// The problem: poses and points are adjusted in place.
pub struct Problem<'a> {
    /// Camera poses (adjusted).
    pub poses: &'a mut [Pose],
    /// Telemetry priors, one per pose.
    pub priors: &'a [Pose],
    /// Prior uncertainty, one per pose (an infinite σ leaves that part of
    /// the pose's prior out).
    pub sigma: &'a [PriorSigma],
    /// Focal lengths (fx, fy) per camera, pixels: residuals are in pixels.
    pub focal_px: &'a [(f64, f64)],
    /// Points (adjusted).
    pub points: &'a mut [Point3<f64>],
    /// Observations, grouped by nothing in particular.
    pub observations: &'a [Observation],
    /// The intrinsics correction shared by every camera (adjusted when `mode` says so).
    pub intrinsics: &'a mut Correction,
    /// Which of its parameters are adjusted.
    pub mode: IntrinsicsMode,
}

/// The pixel residual of one observation under the current state.
pub fn residual_px(
    pose: &Pose,
    focal_px: (f64, f64),
    intrinsics: &Correction,
    point: &Point3<f64>,
    ray: &Vector2<f64>,
) -> Option<Vector2<f64>> {
    let p = pose.to_camera(point);
    (p.z > 1e-6).then(|| {
        let q = intrinsics.apply(&Vector2::new(p.x / p.z, p.y / p.z));
        Vector2::new(focal_px.0 * (q.x - ray.x), focal_px.1 * (q.y - ray.y))
    })
}

fn huber_cost(norm: f64, delta: f64) -> f64 {
    if norm <= delta { 0.5 * norm * norm } else { delta * (norm - 0.5 * delta) }
}

/// Behind-camera observations cost as much as a far outlier, so a step
/// that pushes a point behind a camera is never taken.
const BEHIND_CAMERA_PX: f64 = 1e3;

fn prior_residual(pose: &Pose, prior: &Pose, sigma: &PriorSigma) -> Vector6<f64> {
    let rotation = (prior.world_from_camera.inverse() * pose.world_from_camera).scaled_axis();
    let d = pose.centre_m - prior.centre_m;
    let s = sigma.attitude_deg.to_radians();
    Vector6::new(
        rotation.x / s,
        rotation.y / s,
        rotation.z / s,
        d.x / sigma.horizontal_m,
        d.y / sigma.horizontal_m,
        d.z / sigma.vertical_m,
    )
}

fn cost(problem: &Problem, poses: &[Pose], points: &[Point3<f64>], intrinsics: &Correction, huber_px: f64) -> f64 {
    let reprojection: f64 = problem
        .observations
        .par_iter()
        .map(|o| {
            match residual_px(&poses[o.camera], problem.focal_px[o.camera], intrinsics, &points[o.point], &o.ray) {
                Some(r) => huber_cost(r.norm(), huber_px),
                None => huber_cost(BEHIND_CAMERA_PX, huber_px),
            }
        })
        .sum();
    let prior: f64 = poses
        .iter()
        .zip(problem.priors)
        .zip(problem.sigma)
        .map(|((p, q), s)| 0.5 * prior_residual(p, q, s).norm_squared())
        .sum();
    let intrinsics_prior: f64 = intrinsics.prior_residuals(problem.mode.unknowns()).map(|r| 0.5 * r * r).sum();
    reprojection + prior + intrinsics_prior
}

/// Per-observation Jacobian blocks and weighted residual.
struct Linearised {
    camera: usize,
    /// ∂r/∂(θ, c), 2 × 6.
    j_camera: nalgebra::Matrix2x6<f64>,
    /// ∂r/∂X, 2 × 3.
    j_point: Matrix2x3<f64>,
    /// ∂r/∂(s, k1, k2, δcx, δcy), 2 × 5 (the columns past the mode's unknowns unused).
    j_intrinsics: nalgebra::Matrix2x5<f64>,
    residual: Vector2<f64>,
    weight: f64,
}

fn linearise(problem: &Problem, o: &Observation, huber_px: f64) -> Option<Linearised> {
    let pose = &problem.poses[o.camera];
    let point = &problem.points[o.point];
    let xc = pose.to_camera(point);
    if xc.z <= 1e-6 {
        return None;
    }
    let (fx, fy) = problem.focal_px[o.camera];
    let (x, y, z) = (xc.x, xc.y, xc.z);
    let p = Vector2::new(x / z, y / z);
    let q = problem.intrinsics.apply(&p);
    let residual = Vector2::new(fx * (q.x - o.ray.x), fy * (q.y - o.ray.y));
    let focal = nalgebra::Matrix2::new(fx, 0.0, 0.0, fy);
    let d_p_d_xc = Matrix2x3::new(1.0 / z, 0.0, -x / (z * z), 0.0, 1.0 / z, -y / (z * z));
    let d_r_d_xc = focal * problem.intrinsics.jacobian_point(&p) * d_p_d_xc;
    let j_intrinsics = focal * problem.intrinsics.jacobian_parameters(&p);
    let r_t = pose.world_from_camera.inverse().to_rotation_matrix().into_inner();
    let skew = xc.cross_matrix();
    let mut j_camera = nalgebra::Matrix2x6::zeros();
    j_camera.fixed_view_mut::<2, 3>(0, 0).copy_from(&(d_r_d_xc * skew));
    j_camera.fixed_view_mut::<2, 3>(0, 3).copy_from(&(-d_r_d_xc * r_t));
    let j_point = d_r_d_xc * r_t;
    let norm = residual.norm();
    let weight = if norm <= huber_px { 1.0 } else { huber_px / norm };
    Some(Linearised { camera: o.camera, j_camera, j_point, j_intrinsics, residual, weight })
}

/// Runs Levenberg–Marquardt to convergence or the iteration limit.
pub fn adjust(problem: &mut Problem, params: &BundleParams) -> BundleSummary {
    let n_cameras = problem.poses.len();
    let n_points = problem.points.len();
    // The intrinsics unknowns sit after the cameras' in the reduced system.
    let m = problem.mode.unknowns();
    let at_k = 6 * n_cameras;
    let mut observations_of: Vec<Vec<usize>> = vec![Vec::new(); n_points];
    for (k, o) in problem.observations.iter().enumerate() {
        observations_of[o.point].push(k);
    }
    let mut lambda = 1e-3;
    let initial_cost = cost(problem, problem.poses, problem.points, problem.intrinsics, params.huber_px);
    let mut current = initial_cost;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < params.max_iterations {
        iterations += 1;
        let lin: Vec<Option<Linearised>> =
            problem.observations.par_iter().map(|o| linearise(problem, o, params.huber_px)).collect();
        // Camera blocks and gradients, and the intrinsics' (with their coupling to each camera).
        let mut u = vec![Matrix6::<f64>::zeros(); n_cameras];
        let mut g_camera = vec![Vector6::<f64>::zeros(); n_cameras];
        let mut u_k = Matrix5::<f64>::zeros();
        let mut u_camera_k = vec![Matrix6x5::<f64>::zeros(); n_cameras];
        let mut g_k = Vector5::<f64>::zeros();
        for l in lin.iter().flatten() {
            u[l.camera] += l.j_camera.transpose() * l.j_camera * l.weight;
            g_camera[l.camera] += l.j_camera.transpose() * l.residual * l.weight;
            if m > 0 {
                u_k += l.j_intrinsics.transpose() * l.j_intrinsics * l.weight;
                u_camera_k[l.camera] += l.j_camera.transpose() * l.j_intrinsics * l.weight;
                g_k += l.j_intrinsics.transpose() * l.residual * l.weight;
            }
        }
        for (k, r) in problem.intrinsics.prior_residuals(m).enumerate() {
            let information = Correction::prior_information(k);
            u_k[(k, k)] += information * information;
            g_k[k] += information * r;
        }
        for i in 0..n_cameras {
            let sigma = &problem.sigma[i];
            let s_rot = sigma.attitude_deg.to_radians();
            let prior_information = Vector6::new(
                1.0 / s_rot,
                1.0 / s_rot,
                1.0 / s_rot,
                1.0 / sigma.horizontal_m,
                1.0 / sigma.horizontal_m,
                1.0 / sigma.vertical_m,
            );
            let r = prior_residual(&problem.poses[i], &problem.priors[i], sigma);
            for k in 0..6 {
                u[i][(k, k)] += prior_information[k] * prior_information[k];
                g_camera[i][k] += prior_information[k] * r[k];
            }
        }
        // Point blocks, damped, and their share of the reduced system.
        let dim = at_k + m;
        let damp6 = |m: &Matrix6<f64>| {
            let mut d = *m;
            for k in 0..6 {
                d[(k, k)] += lambda * m[(k, k)].max(1e-9);
            }
            d
        };
        let point_terms: Vec<Option<PointTerm>> = observations_of
            .par_iter()
            .map(|ks| {
                let mut v = Matrix3::zeros();
                let mut g = Vector3::zeros();
                let mut w_k = Matrix5x3::zeros();
                for &k in ks {
                    if let Some(l) = &lin[k] {
                        v += l.j_point.transpose() * l.j_point * l.weight;
                        g += l.j_point.transpose() * l.residual * l.weight;
                        if m > 0 {
                            w_k += l.j_intrinsics.transpose() * l.j_point * l.weight;
                        }
                    }
                }
                for k in 0..3 {
                    v[(k, k)] += lambda * v[(k, k)].max(1e-9);
                }
                v.try_inverse().map(|v_inv| PointTerm { v_inv, g, w_k })
            })
            .collect();
        let mut s = DMatrix::<f64>::zeros(dim, dim);
        let mut rhs = DVector::<f64>::zeros(dim);
        for i in 0..n_cameras {
            s.fixed_view_mut::<6, 6>(6 * i, 6 * i).copy_from(&damp6(&u[i]));
            rhs.fixed_rows_mut::<6>(6 * i).copy_from(&(-g_camera[i]));
        }
        if m > 0 {
            for k in 0..m {
                rhs[at_k + k] = -g_k[k];
                for l in 0..m {
                    s[(at_k + k, at_k + l)] = u_k[(k, l)];
                }
                s[(at_k + k, at_k + k)] += lambda * u_k[(k, k)].max(1e-9);
            }
            for (i, coupling) in u_camera_k.iter().enumerate() {
                let coupling = coupling.columns(0, m);
                s.view_mut((6 * i, at_k), (6, m)).copy_from(&coupling);
                s.view_mut((at_k, 6 * i), (m, 6)).copy_from(&coupling.transpose());
            }
        }
        for (ks, term) in observations_of.iter().zip(&point_terms) {
            let Some(PointTerm { v_inv, g: g_point, w_k }) = term else { continue };
            let blocks: Vec<(usize, nalgebra::Matrix6x3<f64>)> = ks
                .iter()
                .filter_map(|&k| lin[k].as_ref())
                .map(|l| (l.camera, l.j_camera.transpose() * l.j_point * l.weight))
                .collect();
            let w_k_v = w_k * v_inv;
            for (a, w_a) in &blocks {
                let w_v = w_a * v_inv;
                let mut target_rhs = rhs.fixed_rows_mut::<6>(6 * a);
                target_rhs += w_v * g_point;
                for (b, w_b) in &blocks {
                    let block = w_v * w_b.transpose();
                    let mut target = s.fixed_view_mut::<6, 6>(6 * a, 6 * b);
                    target -= block;
                }
                if m > 0 {
                    let cross = w_v * w_k.transpose();
                    let cross = cross.columns(0, m);
                    let mut target = s.view_mut((6 * a, at_k), (6, m));
                    target -= cross;
                    let mut target = s.view_mut((at_k, 6 * a), (m, 6));
                    target -= cross.transpose();
                }
            }
            if m > 0 {
                let own = w_k_v * w_k.transpose();
                let mut target = s.view_mut((at_k, at_k), (m, m));
                target -= own.view((0, 0), (m, m));
                let share = w_k_v * g_point;
                let mut target_rhs = rhs.rows_mut(at_k, m);
                target_rhs += share.rows(0, m);
            }
        }
        let Some(cholesky) = s.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
            continue;
        };
        let d_camera = cholesky.solve(&rhs);
        // Back-substitute each point's step and try the update.
        let mut poses: Vec<Pose> = problem.poses.to_vec();
        for (i, pose) in poses.iter_mut().enumerate() {
            let step = d_camera.fixed_rows::<6>(6 * i);
            let theta = Vector3::new(step[0], step[1], step[2]);
            pose.world_from_camera *= UnitQuaternion::from_scaled_axis(theta);
            pose.centre_m += Vector3::new(step[3], step[4], step[5]);
        }
        let mut d_k = Vector5::<f64>::zeros();
        d_k.rows_mut(0, m).copy_from(&d_camera.rows(at_k, m));
        let intrinsics = problem.intrinsics.stepped(d_k.as_slice());
        let points: Vec<Point3<f64>> = observations_of
            .par_iter()
            .zip(&point_terms)
            .enumerate()
            .map(|(j, (ks, term))| {
                let Some(PointTerm { v_inv, g: g_point, .. }) = term else { return problem.points[j] };
                let mut rhs_point = -g_point;
                for &k in ks {
                    if let Some(l) = &lin[k] {
                        let step = d_camera.fixed_rows::<6>(6 * l.camera);
                        rhs_point -= l.j_point.transpose() * (l.j_camera * step + l.j_intrinsics * d_k) * l.weight;
                    }
                }
                problem.points[j] + v_inv * rhs_point
            })
            .collect();
        let candidate = cost(problem, &poses, &points, &intrinsics, params.huber_px);
        if candidate.is_finite() && candidate < current {
            let relative = (current - candidate) / current.max(1e-300);
            problem.poses.copy_from_slice(&poses);
            problem.points.copy_from_slice(&points);
            *problem.intrinsics = intrinsics;
            current = candidate;
            lambda = (lambda / 3.0).max(1e-9);
            if relative < 1e-7 {
                converged = true;
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e10 {
                converged = true;
                break;
            }
        }
    }
    BundleSummary { iterations, initial_cost, final_cost: current, converged }
}

/// A point's eliminated block: its inverse (damped) information, gradient,
/// and coupling to the intrinsics (∑ J_kᵀ J_X, zero when they are fixed).
struct PointTerm {
    v_inv: Matrix3<f64>,
    g: Vector3<f64>,
    w_k: Matrix5x3<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reconstruct::input::nearest_rotation;
    use crate::rng::SplitMix64;

    /// Cameras on a circle of radius 10 m looking at the origin, points in
    /// a 4 m cube about it.
    fn scene(n_cameras: usize, n_points: usize, rng: &mut SplitMix64) -> (Vec<Pose>, Vec<Point3<f64>>) {
        let poses = (0..n_cameras)
            .map(|i| {
                let a = 2.0 * std::f64::consts::PI * i as f64 / n_cameras as f64;
                let centre = Vector3::new(10.0 * a.cos(), 10.0 * a.sin(), 2.0);
                let forward = (-centre).normalize();
                let right = forward.cross(&Vector3::z()).normalize();
                let down = forward.cross(&right);
                let m = Matrix3::from_columns(&[right, down, forward]);
                Pose { world_from_camera: nearest_rotation(&m), centre_m: centre }
            })
            .collect();
        let points = (0..n_points)
            .map(|_| Point3::new(rng.uniform() * 4.0 - 2.0, rng.uniform() * 4.0 - 2.0, rng.uniform() * 4.0))
            .collect();
        (poses, points)
    }

    /// Every point seen by the cameras whose view it is in (about ±25° off
    /// axis) through the intrinsics `actual`, with 0.3 px of noise at 500 px.
    fn observe(truth: &[Pose], points: &[Point3<f64>], actual: &Correction, rng: &mut SplitMix64) -> Vec<Observation> {
        let mut observations = Vec::new();
        for (j, p) in points.iter().enumerate() {
            for (i, pose) in truth.iter().enumerate() {
                let c = pose.to_camera(p);
                let seen = actual.apply(&Vector2::new(c.x / c.z, c.y / c.z));
                if c.z > 0.0 && seen.x.abs() < 0.45 && seen.y.abs() < 0.35 {
                    let noise = Vector2::new(rng.gaussian(), rng.gaussian()) * (0.3 / 500.0);
                    observations.push(Observation { point: j, camera: i, ray: seen + noise });
                }
            }
        }
        observations
    }

    /// The true poses with Gaussian noise: `centre_m` per axis, `attitude_deg` about each axis.
    fn noisy(truth: &[Pose], centre_m: f64, attitude_deg: f64, rng: &mut SplitMix64) -> Vec<Pose> {
        truth
            .iter()
            .map(|t| Pose {
                world_from_camera: t.world_from_camera
                    * UnitQuaternion::from_scaled_axis(
                        Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * attitude_deg.to_radians(),
                    ),
                centre_m: t.centre_m + Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * centre_m,
            })
            .collect()
    }

    #[test]
    fn the_analytic_jacobians_match_finite_differences_of_the_update_rule() {
        let pose = Pose {
            world_from_camera: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
            centre_m: Vector3::new(1.0, -2.0, 0.5),
        };
        let point = pose.world_from_camera * Vector3::new(0.4, -0.3, 6.0) + pose.centre_m;
        let mut poses = [pose];
        let mut points = [Point3::from(point)];
        let observations = [Observation { point: 0, camera: 0, ray: Vector2::new(0.01, 0.02) }];
        let focal = [(500.0, 480.0)];
        let mut intrinsics = Correction { focal_scale: 0.02, k1: -0.1, k2: 0.03, principal_shift: [0.01, -0.005] };
        let problem = Problem {
            poses: &mut poses,
            priors: &[pose],
            sigma: &[PriorSigma { horizontal_m: 1.0, vertical_m: 1.0, attitude_deg: 1.0 }],
            focal_px: &focal,
            points: &mut points,
            observations: &observations,
            intrinsics: &mut intrinsics,
            mode: IntrinsicsMode::Full,
        };
        let l = linearise(&problem, &observations[0], 10.0).unwrap();
        let h = 1e-6;
        let c = *problem.intrinsics;
        let r0 = residual_px(&pose, focal[0], &c, &points[0], &observations[0].ray).unwrap();
        for k in 0..6 {
            let mut step = Vector6::zeros();
            step[k] = h;
            let moved = Pose {
                world_from_camera: pose.world_from_camera
                    * UnitQuaternion::from_scaled_axis(Vector3::new(step[0], step[1], step[2])),
                centre_m: pose.centre_m + Vector3::new(step[3], step[4], step[5]),
            };
            let numeric = (residual_px(&moved, focal[0], &c, &points[0], &observations[0].ray).unwrap() - r0) / h;
            assert!(
                (numeric - l.j_camera.column(k)).norm() < 1e-3,
                "camera column {k}: {numeric} vs {}",
                l.j_camera.column(k)
            );
        }
        for k in 0..3 {
            let mut moved = points[0];
            moved[k] += h;
            let numeric = (residual_px(&pose, focal[0], &c, &moved, &observations[0].ray).unwrap() - r0) / h;
            assert!((numeric - l.j_point.column(k)).norm() < 1e-3, "point column {k}");
        }
        for k in 0..crate::refine::intrinsics::PARAMETERS {
            let mut step = [0.0; crate::refine::intrinsics::PARAMETERS];
            step[k] = h;
            let moved = c.stepped(&step);
            let numeric = (residual_px(&pose, focal[0], &moved, &points[0], &observations[0].ray).unwrap() - r0) / h;
            assert!((numeric - l.j_intrinsics.column(k)).norm() < 1e-3, "intrinsics column {k}");
        }
    }

    #[test]
    fn noisy_poses_and_points_are_pulled_back_onto_the_images_and_the_priors_hold_the_frame() {
        let mut rng = SplitMix64::new(5);
        let (truth, points_truth) = scene(24, 300, &mut rng);
        let focal = vec![(500.0, 500.0); truth.len()];
        let observations = observe(&truth, &points_truth, &Correction::default(), &mut rng);
        // Priors: 0.3 m and 1° of noise about the truth.
        let priors = noisy(&truth, 0.3, 1.0, &mut rng);
        let mut poses = priors.clone();
        let mut points: Vec<Point3<f64>> = points_truth
            .iter()
            .map(|p| p + Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.1)
            .collect();
        let sigma = PriorSigma { horizontal_m: 0.3, vertical_m: 0.3, attitude_deg: 1.0 };
        let mut intrinsics = Correction::default();
        let mut problem = Problem {
            poses: &mut poses,
            priors: &priors,
            sigma: &vec![sigma; priors.len()],
            focal_px: &focal,
            points: &mut points,
            observations: &observations,
            intrinsics: &mut intrinsics,
            mode: IntrinsicsMode::Fixed,
        };
        let summary = adjust(&mut problem, &BundleParams { max_iterations: 60, huber_px: 2.0 });
        assert!(summary.final_cost < summary.initial_cost * 0.01, "{summary:?}");
        assert_eq!(intrinsics, Correction::default(), "fixed intrinsics stay as they are");
        let errors: Vec<f64> = observations
            .iter()
            .map(|o| {
                residual_px(&poses[o.camera], focal[o.camera], &intrinsics, &points[o.point], &o.ray).unwrap().norm()
            })
            .collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        assert!(mean < 0.5, "mean reprojection {mean} px");
        // The rig is recovered up to the priors' average error (≈ 0.3 m / √24).
        // The rig is recovered up to the gauge the priors leave (their
        // average error, ≈ 0.3 m / √24 in each of translation and rotation
        // about the centre): what remains after the common offset is small.
        let offsets: Vec<Vector3<f64>> = poses.iter().zip(&truth).map(|(p, t)| p.centre_m - t.centre_m).collect();
        let mean_offset = offsets.iter().sum::<Vector3<f64>>() / offsets.len() as f64;
        let worst_centre = offsets.iter().map(|o| (o - mean_offset).norm()).fold(0.0, f64::max);
        let prior_worst = priors.iter().zip(&truth).map(|(p, t)| (p.centre_m - t.centre_m).norm()).fold(0.0, f64::max);
        assert!(mean_offset.norm() < 0.2, "common offset {mean_offset}");
        assert!(worst_centre < prior_worst / 10.0, "worst centre error {worst_centre} m, prior {prior_worst} m");
    }

    #[test]
    fn a_wrong_focal_length_principal_point_and_distortion_are_recovered_with_the_poses() {
        let mut rng = SplitMix64::new(11);
        let (ring, points_truth) = scene(24, 400, &mut rng);
        // Two rings, 6 m and 12 m out, and the points spread in depth: at
        // one distance a focal length error looks like a scaled scene.
        let truth: Vec<Pose> = ring
            .iter()
            .chain(&ring)
            .enumerate()
            .map(|(i, p)| Pose { centre_m: p.centre_m * if i < ring.len() { 0.6 } else { 1.2 }, ..*p })
            .collect();
        let focal = vec![(500.0, 500.0); truth.len()];
        // The camera as it really is, against the prior's calibration.
        let actual = Correction { focal_scale: 0.03, k1: -0.15, k2: 0.04, principal_shift: [0.006, -0.004] };
        let observations = observe(&truth, &points_truth, &actual, &mut rng);
        let priors = noisy(&truth, 0.02, 0.2, &mut rng);
        let sigma = PriorSigma { horizontal_m: 0.02, vertical_m: 0.02, attitude_deg: 0.2 };
        let adjusted = |mode: IntrinsicsMode| {
            let mut poses = priors.clone();
            let mut points = points_truth.clone();
            let mut intrinsics = Correction::default();
            let mut problem = Problem {
                poses: &mut poses,
                priors: &priors,
                sigma: &vec![sigma; priors.len()],
                focal_px: &focal,
                points: &mut points,
                observations: &observations,
                intrinsics: &mut intrinsics,
                mode,
            };
            adjust(&mut problem, &BundleParams { max_iterations: 100, huber_px: 2.0 });
            let errors: Vec<f64> = observations
                .iter()
                .map(|o| {
                    residual_px(&poses[o.camera], focal[o.camera], &intrinsics, &points[o.point], &o.ray)
                        .map_or(f64::INFINITY, |r| r.norm())
                })
                .collect();
            let attitude_deg = poses
                .iter()
                .zip(&truth)
                .map(|(p, t)| p.world_from_camera.angle_to(&t.world_from_camera).to_degrees())
                .fold(0.0, f64::max);
            (intrinsics, errors.iter().sum::<f64>() / errors.len() as f64, attitude_deg)
        };
        let (fixed, fixed_px, fixed_deg) = adjusted(IntrinsicsMode::Fixed);
        let (full, full_px, full_deg) = adjusted(IntrinsicsMode::Full);
        assert_eq!(fixed, Correction::default());
        // Poses and points soak up much of a wrong calibration (the fixed
        // fit is not far off in pixels), but only by bending the cameras.
        assert!(full_px < 0.42 && full_px < fixed_px, "mean reprojection: fixed {fixed_px} px, full {full_px} px");
        assert!(full_deg < 0.5 * fixed_deg, "worst attitude error: fixed {fixed_deg}°, full {full_deg}°");
        assert!((full.focal_scale - actual.focal_scale).abs() < 0.002, "{full:?}");
        assert!((full.k1 - actual.k1).abs() < 0.01 && (full.k2 - actual.k2).abs() < 0.02, "{full:?}");
        for a in 0..2 {
            assert!((full.principal_shift[a] - actual.principal_shift[a]).abs() < 0.002, "{full:?}");
        }
    }
}
