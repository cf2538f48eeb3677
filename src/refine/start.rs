//! Where the bundle adjustment starts: the camera poses the verified
//! pairs' own motions imply, tied to the telemetry (the global start of
//! Theia, OpenMVG and GLOMAP: rotation averaging, then translation
//! averaging), and which attitude priors the images contradict.
//!
//! Triangulating the tracks from the telemetry poses and adjusting from
//! there fails when the telemetry is far off: a degree of attitude is
//! 10 px at 640 px wide, and a frame or a group of frames settles in a
//! wrong minimum. Worse, telemetry can be wrong outright: the DJI set in
//! `shared/data/drone-brighton-beach/` records a gimbal yaw 180° off on
//! one flight leg whose photos face the same way as the others'. The
//! pairs' relative rotations are good to a fraction of a degree whatever
//! the telemetry says, so:
//!
//! 1. **Chain**: a spanning forest of the pairs, strongest first (most
//!    inliers in front), gives every connected frame a rotation up to
//!    one unknown rotation per connected group.
//! 2. **Tie to the telemetry**: per group, that unknown rotation is the
//!    one most frames' attitude priors agree on (a consensus, then their
//!    mean); a prior farther from it than it can be wrong is rejected,
//!    and the adjustment then leaves it out.
//! 3. **Rotations**: every camera's rotation `R_i` (camera from world)
//!    minimises `Σ ρ(|log(R_ji·R_i·R_jᵀ)|²)` over the pairs (robust
//!    Cauchy weights) plus the kept attitude priors `|log(R_i·R̄_iᵀ)|²/σ²`,
//!    by Gauss–Newton on rotation vectors from the chained start.
//! 4. **Centres**: with the rotations fixed, each pair's direction of
//!    travel `d_ij` (in the world) says `c_i − c_j ∥ d_ij`; the centres
//!    minimise `Σ w·|(I − d dᵀ)(c_i − c_j)|² / (|c_i − c_j|·σ_d)²` (the
//!    angle, robustly weighted, the baseline from the last iterate) plus
//!    the GNSS priors per axis. The images fix the shape of the flight up
//!    to a similarity; the priors fix that similarity (their shared bias
//!    stays, as it must).

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion, Vector3};

use super::bundle::PriorSigma;
use super::motion::Motion;

/// A verified pair `(a, b)` and the motion from camera a to camera b.
pub type PairMotion = ((usize, usize), Motion);

/// One σ of a verified pair's relative rotation, degrees: what the
/// simulator's pairs reach (median error 0.2–0.3°, tenth worst 0.75–1.35°
/// on the dog and the chair at 640 × 480).
pub const PAIR_ROTATION_SIGMA_DEG: f64 = 0.5;

/// How much a pair's measurement is trusted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartParams {
    /// One σ of a pair's relative rotation, degrees.
    pub rotation_sigma_deg: f64,
    /// One σ of a pair's direction of travel, degrees.
    pub direction_sigma_deg: f64,
    /// The scale of the robust (Cauchy) weight on a pair's rotation
    /// residual, degrees.
    pub rotation_robust_deg: f64,
    /// The same on a direction's angle, degrees.
    pub direction_robust_deg: f64,
    /// Gauss–Newton or reweighting iterations per stage.
    pub iterations: usize,
}

impl Default for StartParams {
    fn default() -> Self {
        StartParams {
            rotation_sigma_deg: PAIR_ROTATION_SIGMA_DEG,
            direction_sigma_deg: 1.0,
            rotation_robust_deg: 2.0,
            direction_robust_deg: 3.0,
            iterations: 10,
        }
    }
}

/// The start and what went into it.
#[derive(Debug, Clone, PartialEq)]
pub struct Start {
    /// Camera from world per frame (OpenCV axes), in the priors' order.
    pub camera_from_world: Vec<Isometry3<f64>>,
    /// Per frame, how far its attitude prior is from the rotation the
    /// images and the other priors give it, degrees, when that is beyond
    /// what the prior's σ allows (`None`: the prior is kept).
    pub attitude_prior_rejected_deg: Vec<Option<f64>>,
    /// Pairs averaged.
    pub rotation_pairs: usize,
    /// Pairs left out because every loop of three they close contradicts
    /// them (by three robust scales).
    pub rotation_pairs_dropped: usize,
    /// Pairs whose direction still weighs more than half at the end.
    pub direction_pairs_agreeing: usize,
}

/// The poses the `motions` of the verified pairs imply, tied to `priors`
/// (camera from world) by `sigma`. Frames no pair reaches keep their prior.
pub fn from_motions(
    priors: &[Isometry3<f64>],
    motions: &[PairMotion],
    sigma: &PriorSigma,
    params: &StartParams,
) -> Start {
    let prior_rotations: Vec<UnitQuaternion<f64>> = priors.iter().map(|p| p.rotation).collect();
    let prior_centres: Vec<Vector3<f64>> = priors.iter().map(|p| p.inverse().translation.vector).collect();
    // An attitude prior each σ off per axis is off by up to about 3·√3·σ
    // in angle; the chain adds its own error (2°).
    let gate_rad = (3.0 * 3f64.sqrt() * sigma.attitude_deg + 2.0).to_radians();
    let used = loop_consistent(motions, 3.0 * params.rotation_robust_deg.to_radians());
    let (chained, group) = chained_rotations(priors.len(), &used);
    let (tied, rejected) = tied_to_priors(&prior_rotations, &chained, &group, gate_rad);
    let kept: Vec<bool> = rejected.iter().map(Option::is_none).collect();
    let rotations = average_rotations(&tied, &prior_rotations, &kept, &used, sigma, params);
    let (centres, direction_pairs_agreeing) = average_centres(&prior_centres, &rotations, &used, sigma, params);
    let camera_from_world = rotations
        .iter()
        .zip(&centres)
        .map(|(r, c)| Isometry3::from_parts(Translation3::from(*c), r.inverse()).inverse())
        .collect();
    Start {
        camera_from_world,
        attitude_prior_rejected_deg: rejected.iter().map(|r| r.map(f64::to_degrees)).collect(),
        rotation_pairs: used.len(),
        rotation_pairs_dropped: motions.len() - used.len(),
        direction_pairs_agreeing,
    }
}

/// The pairs not contradicted by every triplet they are in: a pair
/// `(a, b)` with a third frame `c` paired with both closes a loop whose
/// rotations should compose to nothing, `R_ca ≈ R_cb·R_ba`; a loop off by
/// more than `tolerance_rad` holds a wrong pair. A pair in at least one
/// consistent loop stays, and so does one in no loop (nothing can tell).
/// A wrong pair in the spanning forest would bend every rotation chained
/// through it, so this filter comes first (as in OpenMVG's global
/// pipeline).
fn loop_consistent(motions: &[PairMotion], tolerance_rad: f64) -> Vec<PairMotion> {
    let relative: std::collections::HashMap<(usize, usize), UnitQuaternion<f64>> =
        motions.iter().flat_map(|((a, b), m)| [((*a, *b), m.b_from_a), ((*b, *a), m.b_from_a.inverse())]).collect();
    let mut partners: std::collections::HashMap<usize, Vec<usize>> = std::collections::HashMap::new();
    for ((a, b), _) in motions {
        partners.entry(*a).or_default().push(*b);
        partners.entry(*b).or_default().push(*a);
    }
    motions
        .iter()
        .filter(|((a, b), m)| {
            let thirds: Vec<usize> =
                partners[a].iter().copied().filter(|c| c != b && relative.contains_key(&(*b, *c))).collect();
            thirds.is_empty()
                || thirds.iter().any(|c| {
                    let (c_from_a, c_from_b) = (relative[&(*a, *c)], relative[&(*b, *c)]);
                    c_from_a.angle_to(&(c_from_b * m.b_from_a)) <= tolerance_rad
                })
        })
        .copied()
        .collect()
}

/// Each frame's rotation chained from its group's first frame along a
/// maximum spanning forest of the pairs (weighted by inliers in front),
/// and the group it belongs to (`None` for frames in no pair).
fn chained_rotations(n: usize, motions: &[PairMotion]) -> (Vec<UnitQuaternion<f64>>, Vec<Option<usize>>) {
    let mut neighbours: Vec<Vec<(usize, UnitQuaternion<f64>, usize)>> = vec![Vec::new(); n];
    for ((a, b), m) in motions {
        // b_from_a takes a's rotation to b's; the inverse the other way.
        neighbours[*a].push((*b, m.b_from_a, m.in_front));
        neighbours[*b].push((*a, m.b_from_a.inverse(), m.in_front));
    }
    let mut chained = vec![UnitQuaternion::identity(); n];
    let mut group: Vec<Option<usize>> = vec![None; n];
    for seed in 0..n {
        if group[seed].is_some() || neighbours[seed].is_empty() {
            continue;
        }
        // Prim's algorithm: the strongest edge out of the tree next.
        group[seed] = Some(seed);
        let mut frontier: std::collections::BinaryHeap<(usize, usize, usize)> =
            neighbours[seed].iter().map(|&(to, _, w)| (w, seed, to)).collect();
        while let Some((_, from, to)) = frontier.pop() {
            if group[to].is_some() {
                continue;
            }
            let Some(&(_, to_from_from, _)) = neighbours[from].iter().find(|e| e.0 == to) else { continue };
            chained[to] = to_from_from * chained[from];
            group[to] = Some(seed);
            frontier.extend(neighbours[to].iter().filter(|e| group[e.0].is_none()).map(|&(next, _, w)| (w, to, next)));
        }
    }
    (chained, group)
}

/// The chained rotations of each group turned into the world by the
/// rotation most of the group's attitude priors agree on (within
/// `gate_rad`); frames in no group keep their prior. Returns the
/// rotations and, per frame, how far a rejected prior is from them.
fn tied_to_priors(
    priors: &[UnitQuaternion<f64>],
    chained: &[UnitQuaternion<f64>],
    group: &[Option<usize>],
    gate_rad: f64,
) -> (Vec<UnitQuaternion<f64>>, Vec<Option<f64>>) {
    let mut rotations = priors.to_vec();
    let mut rejected = vec![None; priors.len()];
    let mut seeds: Vec<usize> = group.iter().flatten().copied().collect();
    seeds.sort_unstable();
    seeds.dedup();
    for seed in seeds {
        let members: Vec<usize> = (0..priors.len()).filter(|&i| group[i] == Some(seed)).collect();
        // R̄_i ≈ C_i·W for the group's world rotation W: each frame votes W = C_i⁻¹·R̄_i.
        let votes: Vec<UnitQuaternion<f64>> = members.iter().map(|&i| chained[i].inverse() * priors[i]).collect();
        let agreeing_with = |w: &UnitQuaternion<f64>| votes.iter().filter(|v| v.angle_to(w) <= gate_rad).count();
        let Some(best) = votes.iter().max_by_key(|v| agreeing_with(v)) else { continue };
        let world = mean_of(votes.iter().filter(|v| v.angle_to(best) <= gate_rad)).unwrap_or(*best);
        for (&i, vote) in members.iter().zip(&votes) {
            rotations[i] = chained[i] * world;
            let off_rad = vote.angle_to(&world);
            if off_rad > gate_rad {
                rejected[i] = Some(off_rad);
            }
        }
    }
    (rotations, rejected)
}

/// The normalised sum of quaternions brought to one hemisphere: the
/// chordal mean of rotations a few degrees apart.
fn mean_of<'a>(rotations: impl Iterator<Item = &'a UnitQuaternion<f64>>) -> Option<UnitQuaternion<f64>> {
    let mut sum = Quaternion::new(0.0, 0.0, 0.0, 0.0);
    let mut first: Option<Quaternion<f64>> = None;
    for r in rotations {
        let q = *r.quaternion();
        let reference = *first.get_or_insert(q);
        sum += if q.dot(&reference) < 0.0 { -q } else { q };
    }
    UnitQuaternion::try_new(sum, 1e-12)
}

/// Camera-from-world rotations minimising the pairs' and the kept
/// priors' rotation errors, from `start`. A step perturbs `R_i` on the
/// left, `exp(δ_i)·R_i`, so a pair's residual `log(R_ji·R_i·R_jᵀ)` moves
/// by `R_ji·δ_i − δ_j` and a prior's `log(R_i·R̄_iᵀ)` by `δ_i` (to first
/// order).
fn average_rotations(
    start: &[UnitQuaternion<f64>],
    priors: &[UnitQuaternion<f64>],
    kept: &[bool],
    pairs: &[PairMotion],
    sigma: &PriorSigma,
    params: &StartParams,
) -> Vec<UnitQuaternion<f64>> {
    let n = priors.len();
    let mut rotations = start.to_vec();
    let prior_weight = sigma.attitude_deg.to_radians().powi(-2);
    let pair_weight = params.rotation_sigma_deg.to_radians().powi(-2);
    let robust_rad = params.rotation_robust_deg.to_radians();
    for _ in 0..params.iterations {
        let mut h = DMatrix::<f64>::zeros(3 * n, 3 * n);
        let mut g = DVector::<f64>::zeros(3 * n);
        for i in (0..n).filter(|&i| kept[i]) {
            let r = (rotations[i] * priors[i].inverse()).scaled_axis();
            add_block(&mut h, i, i, &(Matrix3::identity() * prior_weight));
            add_vector(&mut g, i, &(r * prior_weight));
        }
        for pair in pairs {
            let ((a, b), motion) = *pair;
            let r = rotation_residual(&rotations, pair);
            let w = pair_weight / (1.0 + (r.norm() / robust_rad).powi(2));
            let ja = motion.b_from_a.to_rotation_matrix().into_inner();
            let jb = -Matrix3::identity();
            add_pair(&mut h, (a, b), (&ja, &jb), &(Matrix3::identity() * w));
            add_vector(&mut g, a, &(ja.transpose() * r * w));
            add_vector(&mut g, b, &(jb.transpose() * r * w));
        }
        // Every group keeps at least one prior (the consensus agrees with
        // itself) and frames in no pair keep theirs: positive definite.
        let Some(cholesky) = h.cholesky() else { break };
        let step = -cholesky.solve(&g);
        let mut largest = 0.0f64;
        for (i, rotation) in rotations.iter_mut().enumerate() {
            let delta = Vector3::new(step[3 * i], step[3 * i + 1], step[3 * i + 2]);
            largest = largest.max(delta.norm());
            *rotation = UnitQuaternion::from_scaled_axis(delta) * *rotation;
        }
        if largest < 1e-9 {
            break;
        }
    }
    rotations
}

/// `log(R_ji·R_i·R_jᵀ)`: how far a pair's relative rotation is from the
/// cameras' rotations.
fn rotation_residual(rotations: &[UnitQuaternion<f64>], ((a, b), m): &PairMotion) -> Vector3<f64> {
    (m.b_from_a * rotations[*a] * rotations[*b].inverse()).scaled_axis()
}

/// Camera centres minimising the angles between the pairs' chords and
/// their directions of travel, and the GNSS errors; iteratively reweighted
/// (each solve is linear). Returns the centres and how many pairs weigh
/// more than half at the end.
fn average_centres(
    priors: &[Vector3<f64>],
    rotations: &[UnitQuaternion<f64>],
    pairs: &[PairMotion],
    sigma: &PriorSigma,
    params: &StartParams,
) -> (Vec<Vector3<f64>>, usize) {
    let n = priors.len();
    let prior_weight = Matrix3::from_diagonal(&Vector3::new(
        sigma.horizontal_m.powi(-2),
        sigma.horizontal_m.powi(-2),
        sigma.vertical_m.powi(-2),
    ));
    let direction_sigma_rad = params.direction_sigma_deg.to_radians();
    let robust_rad = params.direction_robust_deg.to_radians();
    // Each pair's direction in the world: camera a's centre seen from b.
    let directions: Vec<Vector3<f64>> =
        pairs.iter().map(|((_, b), m)| rotations[*b].inverse() * m.a_centre_in_b.into_inner()).collect();
    // One length for every pair's angle-to-distance weight: the median
    // chord of the priors. A pair's own chord is no use: where the GNSS
    // noise is as large as the spacing of the frames it is anything, and
    // taken from the last iterate it rewards pulling two centres together
    // (a zero chord satisfies any direction).
    let mut chords: Vec<f64> = pairs.iter().map(|((a, b), _)| (priors[*a] - priors[*b]).norm()).collect();
    chords.sort_by(f64::total_cmp);
    let baseline_m = chords.get(chords.len() / 2).copied().unwrap_or(1.0).max(1e-3);
    let mut centres = priors.to_vec();
    let mut agreeing = 0;
    for iteration in 0..params.iterations {
        let mut h = DMatrix::<f64>::zeros(3 * n, 3 * n);
        let mut g = DVector::<f64>::zeros(3 * n);
        for (i, prior) in priors.iter().enumerate() {
            add_block(&mut h, i, i, &prior_weight);
            add_vector(&mut g, i, &(prior_weight * prior));
        }
        agreeing = 0;
        for (((a, b), _), d) in pairs.iter().zip(&directions) {
            let (a, b) = (*a, *b);
            let chord = centres[a] - centres[b];
            // A chord pointing against the direction disagrees as much as
            // it can. The first solve weighs every pair alike: the priors'
            // chords say nothing yet.
            let angle = if chord.dot(d) > 0.0 { chord.angle(d) } else { std::f64::consts::PI };
            let robust = if iteration == 0 { 1.0 } else { 1.0 / (1.0 + (angle / robust_rad).powi(2)) };
            if robust > 0.5 {
                agreeing += 1;
            }
            let w = robust / (baseline_m * direction_sigma_rad).powi(2);
            let projector = (Matrix3::identity() - d * d.transpose()) * w;
            // The residual P·(c_a − c_b): Jacobians I and −I.
            add_pair(&mut h, (a, b), (&Matrix3::identity(), &-Matrix3::identity()), &projector);
        }
        let Some(cholesky) = h.cholesky() else { break };
        let solution = cholesky.solve(&g);
        let mut largest = 0.0f64;
        for (i, centre) in centres.iter_mut().enumerate() {
            let next = Vector3::new(solution[3 * i], solution[3 * i + 1], solution[3 * i + 2]);
            largest = largest.max((next - *centre).norm());
            *centre = next;
        }
        if largest < 1e-6 {
            break;
        }
    }
    (centres, agreeing)
}

/// A pair term's share `Jᵀ·W·J` of the normal matrix, for a residual of
/// frames `a` and `b` with Jacobian blocks `(J_a, J_b)` and weight `W`.
fn add_pair(
    h: &mut DMatrix<f64>,
    (a, b): (usize, usize),
    (ja, jb): (&Matrix3<f64>, &Matrix3<f64>),
    weight: &Matrix3<f64>,
) {
    add_block(h, a, a, &(ja.transpose() * weight * ja));
    add_block(h, a, b, &(ja.transpose() * weight * jb));
    add_block(h, b, a, &(jb.transpose() * weight * ja));
    add_block(h, b, b, &(jb.transpose() * weight * jb));
}

fn add_block(h: &mut DMatrix<f64>, row: usize, column: usize, block: &Matrix3<f64>) {
    let mut view = h.fixed_view_mut::<3, 3>(3 * row, 3 * column);
    view += block;
}

fn add_vector(g: &mut DVector<f64>, row: usize, v: &Vector3<f64>) {
    let mut view = g.fixed_rows_mut::<3>(3 * row);
    view += v;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use nalgebra::{Point3, Rotation3, Unit};

    /// Cameras on a ring of radius 4 m at 2 m height looking at the origin
    /// (camera from world, OpenCV axes: z forward, y down).
    fn ring(n: usize) -> Vec<Isometry3<f64>> {
        (0..n)
            .map(|i| {
                let angle = i as f64 / n as f64 * std::f64::consts::TAU;
                let eye = Point3::new(4.0 * angle.cos(), 4.0 * angle.sin(), 2.0);
                // look_at_rh looks down −z with y up; flip y and z for OpenCV.
                let gl = Isometry3::look_at_rh(&eye, &Point3::origin(), &Vector3::z());
                let flip = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
                Isometry3::from_parts(
                    Translation3::from(flip * gl.translation.vector),
                    UnitQuaternion::from_rotation_matrix(&flip) * gl.rotation,
                )
            })
            .collect()
    }

    fn motion(truth: &[Isometry3<f64>], a: usize, b: usize) -> PairMotion {
        let b_from_a = truth[b] * truth[a].inverse();
        let a_centre_in_b = truth[b] * Point3::from(truth[a].inverse().translation.vector);
        (
            (a, b),
            Motion {
                b_from_a: b_from_a.rotation,
                a_centre_in_b: Unit::new_normalize(a_centre_in_b.coords),
                in_front: 100,
                parallax_rad: 0.1,
                rms_px: 0.0,
            },
        )
    }

    fn noisy(truth: &[Isometry3<f64>], noise_m: f64, noise_deg: f64, seed: u64) -> Vec<Isometry3<f64>> {
        let mut rng = SplitMix64::new(seed);
        truth
            .iter()
            .map(|t| {
                let mut world_from_camera = t.inverse();
                let dc = Vector3::from_fn(|_, _| (rng.uniform() * 2.0 - 1.0) * noise_m);
                let dr = Vector3::from_fn(|_, _| (rng.uniform() * 2.0 - 1.0) * noise_deg.to_radians());
                world_from_camera.translation.vector += dc;
                world_from_camera.rotation = UnitQuaternion::from_scaled_axis(dr) * world_from_camera.rotation;
                world_from_camera.inverse()
            })
            .collect()
    }

    fn errors(a: &[Isometry3<f64>], b: &[Isometry3<f64>]) -> (f64, f64) {
        let centre = a
            .iter()
            .zip(b)
            .map(|(a, b)| (a.inverse().translation.vector - b.inverse().translation.vector).norm())
            .fold(0.0, f64::max);
        let angle = a.iter().zip(b).map(|(a, b)| a.rotation.angle_to(&b.rotation).to_degrees()).fold(0.0, f64::max);
        (centre, angle)
    }

    #[test]
    fn the_ring_helper_puts_the_origin_in_front_of_every_camera() {
        for pose in ring(12) {
            assert!((pose * Point3::origin()).z > 3.0);
        }
    }

    #[test]
    fn exact_pair_motions_bring_noisy_priors_to_the_shape_of_the_flight() {
        let truth = ring(24);
        let priors = noisy(&truth, 0.5, 2.0, 7);
        let motions: Vec<PairMotion> =
            (0..24).flat_map(|i| [motion(&truth, i, (i + 1) % 24), motion(&truth, i, (i + 2) % 24)]).collect();
        let sigma = PriorSigma { horizontal_m: 0.5, vertical_m: 0.5, attitude_deg: 2.0 };
        let start = from_motions(&priors, &motions, &sigma, &StartParams::default());
        let (prior_centre_m, prior_deg) = errors(&priors, &truth);
        let (centre_m, deg) = errors(&start.camera_from_world, &truth);
        assert!(prior_deg > 1.5 && prior_centre_m > 0.4, "the priors are noisy: {prior_deg}°, {prior_centre_m} m");
        // What is left is the one rotation and offset of the whole flight
        // the priors' noise averages to (an image never sees it).
        assert!(deg < 0.6, "rotations {deg}° off");
        assert!(centre_m < 0.3, "centres {centre_m} m off");
        assert_eq!(start.rotation_pairs, 48);
        assert_eq!(start.direction_pairs_agreeing, 48);
        // Relative to each other the cameras are all but exact: every
        // pair's relative rotation matches the truth's to what the priors'
        // pull leaves, about (σ_pair / σ_prior)² = 1/16 of their 2°.
        for ((a, b), _) in &motions {
            let got = start.camera_from_world[*b].rotation * start.camera_from_world[*a].rotation.inverse();
            let want = truth[*b].rotation * truth[*a].rotation.inverse();
            assert!(got.angle_to(&want).to_degrees() < 0.15, "pair {a}–{b}: {}°", got.angle_to(&want).to_degrees());
        }
    }

    #[test]
    fn a_pair_whose_rotation_contradicts_the_others_is_left_out() {
        let truth = ring(12);
        let mut motions: Vec<PairMotion> =
            (0..12).flat_map(|i| [motion(&truth, i, (i + 1) % 12), motion(&truth, i, (i + 2) % 12)]).collect();
        // A wrong decomposition, and the strongest pair: off by 30° about
        // the optical axis.
        motions[6].1.b_from_a = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5) * motions[6].1.b_from_a;
        motions[6].1.in_front = 500;
        let sigma = PriorSigma { horizontal_m: 0.5, vertical_m: 0.5, attitude_deg: 1.0 };
        let start = from_motions(&truth, &motions, &sigma, &StartParams::default());
        assert!(start.rotation_pairs_dropped >= 1);
        assert!(
            start.attitude_prior_rejected_deg.iter().all(Option::is_none),
            "{:?}",
            start.attitude_prior_rejected_deg
        );
        let (centre_m, deg) = errors(&start.camera_from_world, &truth);
        assert!(deg < 0.01 && centre_m < 0.01, "{deg}°, {centre_m} m");
    }

    #[test]
    fn attitude_priors_half_a_turn_off_are_rejected_and_the_images_decide_those_frames() {
        // A flight leg whose recorded yaw is 180° off (the DJI set's): the
        // photos say the camera never turned.
        let truth = ring(16);
        let mut priors = noisy(&truth, 0.2, 1.0, 5);
        for prior in &mut priors[4..8] {
            let world_from_camera = prior.inverse();
            let turned = Isometry3::from_parts(
                world_from_camera.translation,
                world_from_camera.rotation * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
            );
            *prior = turned.inverse();
        }
        let motions: Vec<PairMotion> =
            (0..16).flat_map(|i| [motion(&truth, i, (i + 1) % 16), motion(&truth, i, (i + 2) % 16)]).collect();
        let sigma = PriorSigma { horizontal_m: 0.2, vertical_m: 0.2, attitude_deg: 1.0 };
        let start = from_motions(&priors, &motions, &sigma, &StartParams::default());
        for (k, rejected) in start.attitude_prior_rejected_deg.iter().enumerate() {
            match rejected {
                Some(deg) => assert!((4..8).contains(&k) && *deg > 170.0, "frame {k}: {deg}°"),
                None => assert!(!(4..8).contains(&k), "frame {k}'s prior kept"),
            }
        }
        // Up to the rotation of the whole flight the priors' noise leaves.
        let (_, deg) = errors(&start.camera_from_world, &truth);
        assert!(deg < 1.0, "rotations {deg}° off");
    }

    #[test]
    fn frames_no_pair_reaches_keep_their_priors() {
        let truth = ring(8);
        let priors = noisy(&truth, 0.3, 1.0, 3);
        let motions = vec![motion(&truth, 0, 1)];
        let sigma = PriorSigma { horizontal_m: 0.3, vertical_m: 0.3, attitude_deg: 1.0 };
        let start = from_motions(&priors, &motions, &sigma, &StartParams::default());
        for (pose, prior) in start.camera_from_world.iter().zip(&priors).skip(2) {
            assert!(pose.rotation.angle_to(&prior.rotation) < 1e-9);
            let moved = pose.inverse().translation.vector - prior.inverse().translation.vector;
            assert!(moved.norm() < 1e-9);
        }
    }
}
