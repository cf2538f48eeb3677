//! Geometric verification of a frame pair: the essential relation between
//! matched rays, fitted by RANSAC over the normalised eight-point
//! algorithm (Hartley) and judged by the Sampson distance in pixels.
//!
//! Rays are in each camera's normalised coordinates (K⁻¹ applied), so the
//! fitted matrix is the essential matrix up to its singular values: good
//! enough to tell inliers, not to read the motion from (its singular
//! values are unequal, and forcing them equal moves the fit by pixels);
//! [`super::motion`] fits the motion on the inliers on its own.

use nalgebra::{DMatrix, Matrix3, SMatrix, Vector2, Vector3};

use crate::rng::SplitMix64;

/// RANSAC's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacParams {
    /// Inlier when the Sampson distance is below this, pixels.
    pub threshold_px: f64,
    /// Most minimal samples drawn.
    pub max_iterations: usize,
    /// Stop once this confident that an all-inlier sample was drawn.
    pub confidence: f64,
}

impl Default for RansacParams {
    fn default() -> Self {
        RansacParams { threshold_px: 2.0, max_iterations: 1000, confidence: 0.999 }
    }
}

/// Indices of the matches consistent with one epipolar geometry. `a` and
/// `b` are matched normalised image points (x/z, y/z); `focal_px` turns
/// the Sampson distance into pixels. Empty when there are fewer than 8.
pub fn verify(a: &[Vector2<f64>], b: &[Vector2<f64>], focal_px: f64, params: &RansacParams, seed: u64) -> Vec<usize> {
    let n = a.len().min(b.len());
    if n < 8 {
        return Vec::new();
    }
    let threshold = params.threshold_px / focal_px;
    let mut rng = SplitMix64::new(seed);
    let mut best: Vec<usize> = Vec::new();
    let mut needed = params.max_iterations;
    let mut iteration = 0;
    while iteration < needed.min(params.max_iterations) {
        iteration += 1;
        let mut sample = [0usize; 8];
        let mut k = 0;
        while k < 8 {
            let candidate = rng.below(n);
            if !sample[..k].contains(&candidate) {
                sample[k] = candidate;
                k += 1;
            }
        }
        let Some(e) = eight_point(sample.iter().map(|&i| (a[i], b[i]))) else { continue };
        let inliers = inliers_of(&e, a, b, threshold);
        if inliers.len() > best.len() {
            best = inliers;
            let w = best.len() as f64 / n as f64;
            let all_inlier = w.powi(8).clamp(1e-12, 1.0 - 1e-12);
            needed = ((1.0 - params.confidence).ln() / (1.0 - all_inlier).ln()).ceil() as usize;
        }
    }
    // One refit on every inlier tightens the set found from eight.
    if best.len() >= 8
        && let Some(e) = eight_point(best.iter().map(|&i| (a[i], b[i])))
    {
        let refit = inliers_of(&e, a, b, threshold);
        if refit.len() >= best.len() {
            best = refit;
        }
    }
    best
}

fn inliers_of(e: &Matrix3<f64>, a: &[Vector2<f64>], b: &[Vector2<f64>], threshold: f64) -> Vec<usize> {
    (0..a.len().min(b.len())).filter(|&i| sampson(e, &a[i], &b[i]) < threshold).collect()
}

/// The Sampson distance of a match under `e` (x_bᵀ E x_a = 0), in the
/// points' units.
pub fn sampson(e: &Matrix3<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    sampson_signed(e, a, b).abs()
}

/// The Sampson distance with the sign of `x_bᵀ E x_a` (a residual that
/// changes smoothly with E); infinite where E maps the match to nothing.
pub fn sampson_signed(e: &Matrix3<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    let (xa, xb) = (Vector3::new(a.x, a.y, 1.0), Vector3::new(b.x, b.y, 1.0));
    let ea = e * xa;
    let etb = e.transpose() * xb;
    let residual = xb.dot(&ea);
    let denominator = ea.x * ea.x + ea.y * ea.y + etb.x * etb.x + etb.y * etb.y;
    if denominator <= 0.0 { f64::INFINITY } else { residual / denominator.sqrt() }
}

/// The rank-2 matrix E with x_bᵀ E x_a = 0 for the given matches (least
/// squares over all of them, after Hartley's normalisation).
pub(super) fn eight_point(matches: impl Iterator<Item = (Vector2<f64>, Vector2<f64>)>) -> Option<Matrix3<f64>> {
    let matches: Vec<(Vector2<f64>, Vector2<f64>)> = matches.collect();
    let (ta, tb) = (normaliser(matches.iter().map(|m| m.0)), normaliser(matches.iter().map(|m| m.1)));
    let mut normal = SMatrix::<f64, 9, 9>::zeros();
    for (pa, pb) in &matches {
        let xa = ta * Vector3::new(pa.x, pa.y, 1.0);
        let xb = tb * Vector3::new(pb.x, pb.y, 1.0);
        let row = SMatrix::<f64, 9, 1>::from_column_slice(&[
            xb.x * xa.x,
            xb.x * xa.y,
            xb.x,
            xb.y * xa.x,
            xb.y * xa.y,
            xb.y,
            xa.x,
            xa.y,
            1.0,
        ]);
        normal += row * row.transpose();
    }
    let eigen = normal.symmetric_eigen();
    let smallest = eigen.eigenvalues.imin();
    let f = eigen.eigenvectors.column(smallest);
    let e = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    // Rank 2: zero the smallest singular value.
    let svd = DMatrix::from_column_slice(3, 3, e.as_slice()).svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    s[2] = 0.0;
    let e = u * DMatrix::from_diagonal(&s) * v_t;
    let e = Matrix3::from_column_slice(e.as_slice());
    let e = tb.transpose() * e * ta;
    (e.iter().all(|v| v.is_finite()) && e.norm() > 0.0).then(|| e / e.norm())
}

/// Hartley's similarity: centroid to the origin, mean distance √2.
fn normaliser(points: impl Iterator<Item = Vector2<f64>>) -> Matrix3<f64> {
    let points: Vec<Vector2<f64>> = points.collect();
    let n = points.len().max(1) as f64;
    let centroid = points.iter().sum::<Vector2<f64>>() / n;
    let mean_distance = points.iter().map(|p| (p - centroid).norm()).sum::<f64>() / n;
    let s = if mean_distance > 1e-12 { std::f64::consts::SQRT_2 / mean_distance } else { 1.0 };
    Matrix3::new(s, 0.0, -s * centroid.x, 0.0, s, -s * centroid.y, 0.0, 0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn ransac_keeps_the_matches_of_one_rigid_motion_and_rejects_random_ones() {
        let mut rng = SplitMix64::new(3);
        let b_from_a = Rotation3::from_euler_angles(0.02, -0.15, 0.01);
        let t = Vector3::new(1.0, 0.1, 0.05);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for i in 0..200 {
            if i % 4 == 3 {
                // An outlier: two unrelated points.
                a.push(Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5));
                b.push(Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5));
                continue;
            }
            let p = Vector3::new(rng.uniform() * 4.0 - 2.0, rng.uniform() * 3.0 - 1.5, 6.0 + rng.uniform() * 4.0);
            let q = b_from_a * p + t;
            a.push(Vector2::new(p.x / p.z, p.y / p.z));
            b.push(Vector2::new(q.x / q.z, q.y / q.z));
        }
        let inliers = verify(&a, &b, 500.0, &RansacParams::default(), 11);
        let outliers_kept = inliers.iter().filter(|&&i| i % 4 == 3).count();
        assert!(inliers.len() >= 148, "{} inliers", inliers.len());
        assert!(outliers_kept <= 2, "{outliers_kept} random matches kept");
    }

    #[test]
    fn fewer_than_eight_matches_verify_nothing() {
        let points = vec![Vector2::new(0.1, 0.2); 7];
        assert!(verify(&points, &points, 500.0, &RansacParams::default(), 1).is_empty());
    }
}
