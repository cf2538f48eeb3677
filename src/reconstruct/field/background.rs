//! What a ray sees when it leaves the field: a colour per direction on a
//! small azimuth × elevation map (bilinear), learned with the field. In
//! the simulator that is its sky gradient; outdoors, the sky and whatever
//! lies beyond the contracted shell's last cells.

use nalgebra::Vector3;

use super::grid::sigmoid;

/// Azimuth bins (all the way round).
const AZIMUTH_BINS: usize = 32;
/// Elevation bins (nadir to zenith).
const ELEVATION_BINS: usize = 16;

/// The background map (raw colours, activated by the logistic function).
#[derive(Debug, Clone, PartialEq)]
pub struct Background {
    /// Raw RGB per bin, azimuth fastest.
    pub bins: Vec<[f32; 3]>,
}

impl Default for Background {
    fn default() -> Self {
        Background { bins: vec![[0.0; 3]; AZIMUTH_BINS * ELEVATION_BINS] }
    }
}

/// The four bins a direction blends, with their weights.
pub type Blend = ([usize; 4], [f32; 4]);

impl Background {
    /// The bins and weights of a unit direction.
    pub fn blend(direction: &Vector3<f64>) -> Blend {
        let azimuth = direction.y.atan2(direction.x) / std::f64::consts::TAU + 0.5; // 0–1
        let elevation = direction.z.clamp(-1.0, 1.0).asin() / std::f64::consts::PI + 0.5; // 0–1
        let a = azimuth * AZIMUTH_BINS as f64 - 0.5;
        let e = (elevation * ELEVATION_BINS as f64 - 0.5).clamp(0.0, (ELEVATION_BINS - 1) as f64);
        let (a0, e0) = (a.floor(), e.floor());
        let (fa, fe) = ((a - a0) as f32, (e - e0) as f32);
        let a0 = a0.rem_euclid(AZIMUTH_BINS as f64) as usize;
        let a1 = (a0 + 1) % AZIMUTH_BINS;
        let e0 = e0 as usize;
        let e1 = (e0 + 1).min(ELEVATION_BINS - 1);
        let index = |a: usize, e: usize| e * AZIMUTH_BINS + a;
        (
            [index(a0, e0), index(a1, e0), index(a0, e1), index(a1, e1)],
            [(1.0 - fa) * (1.0 - fe), fa * (1.0 - fe), (1.0 - fa) * fe, fa * fe],
        )
    }

    /// The colour (0–1) of a blend.
    pub fn colour(&self, blend: &Blend) -> [f32; 3] {
        let mut raw = [0f32; 3];
        for (&bin, &w) in blend.0.iter().zip(&blend.1) {
            for c in 0..3 {
                raw[c] += w * self.bins[bin][c];
            }
        }
        raw.map(sigmoid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blend_weights_sum_to_one_and_wrap_round_the_azimuth() {
        for d in [Vector3::new(1.0, 0.0, 0.0), Vector3::new(-1.0, -1e-9, 0.2).normalize(), Vector3::z()] {
            let (bins, weights) = Background::blend(&d);
            assert!((weights.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            assert!(bins.iter().all(|&b| b < AZIMUTH_BINS * ELEVATION_BINS));
        }
    }

    #[test]
    fn a_bin_colours_the_directions_next_to_it() {
        let mut background = Background::default();
        let up = Vector3::new(0.0, 0.0, 1.0);
        let (bins, _) = Background::blend(&up);
        for b in bins {
            background.bins[b] = [3.0, -3.0, 0.0];
        }
        let colour = background.colour(&Background::blend(&up));
        assert!(colour[0] > 0.9 && colour[1] < 0.1 && (colour[2] - 0.5).abs() < 1e-6);
        let side = background.colour(&Background::blend(&Vector3::x()));
        assert!((side[0] - 0.5).abs() < 1e-6);
    }
}
