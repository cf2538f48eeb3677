//! The change threshold, chosen from the noise of the aligned clouds or
//! given explicitly, and the record of how it was chosen.
//!
//! Most of a structure is unchanged between two inspections, so the bulk of
//! the normal-projected residuals d_n is noise. Its robust scale
//!
//!   σ̂ = 1.4826 · median |d_n|
//!
//! is taken over the smoother half of the points (local roughness at or
//! below its median: away from edges, where d_n measures the misfit of a
//! plane to two faces rather than the noise) and
//! (the median absolute deviation about zero, scaled to a Gaussian's σ; the
//! residuals are centred on zero by construction of an aligned pair and
//! their sign is a convention) ignores the changed minority. Then
//!
//!   T_n   = max(m · σ̂, f · s)                 (normal threshold)
//!   T_nn  = √(T_n² + (g · s)²)                 (gap threshold)
//!   cap   = c · T_nn                           (search cap)
//!
//! with s the point spacing (median nearest-neighbour distance within a
//! cloud, the larger of the two), m the multiplier (default 4: a Gaussian
//! exceeds 4σ once in 16 000 points, and clustering removes such strays),
//! f the spacing floor (default 0.5: noise-free clouds still differ by
//! their sampling), g the lateral gap allowance (default 4: two independent
//! samplings leave a point more than 4 median spacings from the other cloud
//! about once in 65 000 — P = 2^−16 for Poisson sampling) and c the cap
//! multiplier (default 6: a deformation deeper than the cap has no
//! neighbour to be measured against and would read as material missing
//! and added, so the cap must exceed the deepest dent worth naming; at
//! 1M points and σ = 5 mm on the synthetic tower, c = 3 gave a 9 cm cap
//! and a 12 cm dent read as displaced).

use nalgebra::Point3;
use rayon::prelude::*;

use crate::cloud::SpatialIndex;
use crate::cloud::stats::median;

/// Points sampled for the spacing and for the noise estimate (of each cloud).
pub const SAMPLE_POINTS: usize = 8192;

/// How the threshold was chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ThresholdMethod {
    /// T_n = max(multiplier · σ̂, floor): σ̂ is the MAD-based noise estimate.
    Automatic {
        /// m in T_n = m · σ̂.
        multiplier: f64,
        /// True when the spacing floor, not the noise, set T_n.
        floored: bool,
    },
    /// T_n given by the caller.
    Explicit,
}

/// The thresholds a comparison used and where they came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Threshold {
    /// How T_n was chosen.
    pub method: ThresholdMethod,
    /// σ̂ = 1.4826 · median |d_n| over the smoother half of both clouds,
    /// metres (reported even when the threshold is explicit).
    pub noise_sigma_m: f64,
    /// Median nearest-neighbour spacing, the larger of the two clouds, metres.
    pub spacing_m: f64,
    /// T_n: a point farther than this from the other cloud's local plane is
    /// changed (unless that plane is rough, see the module root), metres.
    pub normal_m: f64,
    /// T_nn: a point farther than this from every point of the other cloud
    /// is changed, metres.
    pub gap_m: f64,
    /// The nearest-neighbour search stops here; reported distances saturate
    /// at this value, metres.
    pub search_cap_m: f64,
}

/// Tunables of the threshold (see the module doc for the equations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdParams {
    /// `None`: automatic. `Some(t)`: T_n = t metres.
    pub explicit_m: Option<f64>,
    /// m (default 4).
    pub multiplier: f64,
    /// f (default 0.5).
    pub spacing_floor: f64,
    /// g (default 4).
    pub gap_spacings: f64,
    /// c (default 6).
    pub cap_multiplier: f64,
}

impl Default for ThresholdParams {
    fn default() -> Self {
        Self { explicit_m: None, multiplier: 4.0, spacing_floor: 0.5, gap_spacings: 4.0, cap_multiplier: 6.0 }
    }
}

impl ThresholdParams {
    /// The thresholds for noise σ̂ and spacing s.
    pub fn resolve(&self, noise_sigma_m: f64, spacing_m: f64) -> Threshold {
        let floor_m = self.spacing_floor * spacing_m;
        let (method, normal_m) = match self.explicit_m {
            Some(t) => (ThresholdMethod::Explicit, t),
            None => {
                let from_noise = self.multiplier * noise_sigma_m;
                let floored = from_noise < floor_m;
                (ThresholdMethod::Automatic { multiplier: self.multiplier, floored }, from_noise.max(floor_m))
            }
        };
        let gap_m = normal_m.hypot(self.gap_spacings * spacing_m);
        Threshold { method, noise_sigma_m, spacing_m, normal_m, gap_m, search_cap_m: self.cap_multiplier * gap_m }
    }
}

/// Every `stride`-th index so that at most `max` are taken, starting at 0.
pub fn sample_indices(len: usize, max: usize) -> impl Iterator<Item = usize> + Clone {
    let stride = len.div_ceil(max.max(1)).max(1);
    (0..len).step_by(stride)
}

/// The median nearest-neighbour distance within one cloud (each point's
/// nearest *other* point), from a strided sample. 0 for fewer than 2 points.
pub fn point_spacing_m(positions: &[Point3<f64>], index: &SpatialIndex) -> f64 {
    let sample: Vec<usize> = sample_indices(positions.len(), SAMPLE_POINTS).collect();
    let mut distances: Vec<f64> =
        sample.par_iter().filter_map(|&i| index.k_nearest(&positions[i], 2).get(1).map(|n| n.distance_m())).collect();
    median(&mut distances).unwrap_or(0.0)
}

/// σ̂ = 1.4826 · median |x| (an absent residual — no neighbour within the
/// cap — counts as infinitely large). 0 when there are none.
pub fn robust_sigma_m(residuals: impl Iterator<Item = Option<f64>>) -> f64 {
    let mut magnitudes: Vec<f64> = residuals.map(|r| r.map_or(f64::INFINITY, f64::abs)).collect();
    match median(&mut magnitudes) {
        Some(m) if m.is_finite() => 1.4826 * m,
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mad_of_gaussian_residuals_is_their_sigma_and_ignores_a_changed_minority() {
        // Box–Muller on a deterministic lattice of (u, v) stands in for noise.
        let n = 20_000;
        let sigma = 0.01;
        let mut residuals: Vec<Option<f64>> = (1..n)
            .map(|i| {
                let u = i as f64 / n as f64;
                let v = ((i * 7919) % n) as f64 / n as f64 + 0.5 / n as f64;
                Some(sigma * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos())
            })
            .collect();
        let clean = robust_sigma_m(residuals.iter().copied());
        residuals.extend((0..n / 10).map(|_| Some(0.5)));
        residuals.extend((0..n / 10).map(|_| None));
        let dirty = robust_sigma_m(residuals.iter().copied());
        assert!((clean - sigma).abs() < 0.05 * sigma, "clean σ̂ {clean}");
        assert!((dirty - sigma).abs() < 0.3 * sigma, "σ̂ with 20 % changed {dirty}");
    }

    #[test]
    fn the_spacing_floor_sets_the_threshold_of_noise_free_clouds() {
        let t = ThresholdParams::default().resolve(0.0, 0.02);
        assert_eq!(t.method, ThresholdMethod::Automatic { multiplier: 4.0, floored: true });
        assert!((t.normal_m - 0.01).abs() < 1e-12);
        assert!((t.gap_m - (0.01f64.powi(2) + 0.08f64.powi(2)).sqrt()).abs() < 1e-12);
        assert!((t.search_cap_m - 6.0 * t.gap_m).abs() < 1e-12);
        let explicit = ThresholdParams { explicit_m: Some(0.05), ..Default::default() }.resolve(0.01, 0.02);
        assert_eq!(explicit.method, ThresholdMethod::Explicit);
        assert_eq!(explicit.normal_m, 0.05);
    }

    #[test]
    fn the_spacing_of_a_grid_is_its_pitch() {
        let points: Vec<Point3<f64>> =
            (0..10_000).map(|i| Point3::new((i % 100) as f64 * 0.01, (i / 100) as f64 * 0.01, 0.0)).collect();
        let index = SpatialIndex::new(&points).unwrap();
        assert!((point_spacing_m(&points, &index) - 0.01).abs() < 1e-9);
    }

    #[test]
    fn sampling_takes_at_most_the_maximum_and_starts_at_zero() {
        assert_eq!(sample_indices(10, 4).collect::<Vec<_>>(), vec![0, 3, 6, 9]);
        assert_eq!(sample_indices(3, 8192).count(), 3);
        assert_eq!(sample_indices(0, 8).count(), 0);
    }
}
