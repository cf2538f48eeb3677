//! The robust kernel and its self-tuning scale.
//!
//! Geman–McClure: ρ(r) = (r²/2) / (1 + r²/c²), whose IRLS weight is
//! w(r) = ρ'(r)/r = 1 / (1 + r²/c²)². It never reaches zero, so a point just
//! outside the scale still contributes, but a defect metres away weighs
//! (c/r)⁴ ≈ nothing — changed regions are exactly these outliers.
//!
//! The scale is not a parameter: c = 3 σ̂ with σ̂ = 1.4826 · median |r|, the
//! median-absolute-deviation estimate of the residuals' spread (for Gaussian
//! residuals σ̂ = σ). The median ignores up to half the correspondences being
//! changed regions, so the scale follows the noise of the unchanged
//! surface, iteration by iteration, as the alignment tightens (the same idea
//! as KISS-ICP's adaptive threshold, estimated from the residuals instead of
//! the motion).

use crate::cloud::stats::median;

/// Geman–McClure IRLS weight of residual `r` (any sign) at scale `c`.
pub fn geman_mcclure_weight(residual_m: f64, scale_m: f64) -> f64 {
    let x = residual_m / scale_m;
    1.0 / (1.0 + x * x).powi(2)
}

/// Residuals farther than this many σ̂ are 1/(1 + 3²)² ≈ 1 % weight at c = 3σ̂.
pub const SCALE_IN_SIGMAS: f64 = 3.0;

/// σ̂ = 1.4826 · median |r| (`None` when there are no residuals).
pub fn robust_sigma(residuals_m: &[f64]) -> Option<f64> {
    let mut magnitudes: Vec<f64> = residuals_m.iter().map(|r| r.abs()).collect();
    median(&mut magnitudes).map(|m| 1.4826 * m)
}

/// The kernel scale c = 3 σ̂, floored at `floor_m` so a perfect fit (σ̂ → 0)
/// cannot divide by zero.
pub fn adaptive_scale(residuals_m: &[f64], floor_m: f64) -> Option<f64> {
    robust_sigma(residuals_m).map(|sigma| (SCALE_IN_SIGMAS * sigma).max(floor_m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::Rng;

    #[test]
    fn the_scale_follows_the_noise_and_ignores_a_third_of_outliers() {
        let mut rng = Rng(4);
        let mut residuals: Vec<f64> = (0..6000).map(|_| rng.gaussian() * 0.02).collect();
        residuals.extend((0..3000).map(|_| 1.0 + rng.uniform() * 5.0));
        let sigma = robust_sigma(&residuals).unwrap();
        // A third of outliers shifts the median: σ̂ stays within a factor 2 of σ.
        assert!(sigma > 0.02 && sigma < 0.04, "{sigma}");
        let clean: Vec<f64> = residuals[..6000].to_vec();
        assert!((robust_sigma(&clean).unwrap() - 0.02).abs() < 0.001);
    }

    #[test]
    fn weights_are_one_at_zero_and_vanish_far_away() {
        assert_eq!(geman_mcclure_weight(0.0, 0.1), 1.0);
        assert!((geman_mcclure_weight(0.1, 0.1) - 0.25).abs() < 1e-12);
        assert!(geman_mcclure_weight(-2.0, 0.1) < 1e-5);
        assert_eq!(adaptive_scale(&[0.0, 0.0, 0.0], 1e-6), Some(1e-6));
        assert_eq!(adaptive_scale(&[], 1e-6), None);
    }
}
