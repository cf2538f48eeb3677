//! Surface appearance: base colours, procedural solid textures (fractal value
//! noise and a 3-D checker, evaluated at the hit point in the part's own
//! frame so a texture moves with its part) and image textures looked up by
//! mesh UVs.
//!
//! Photometric reconstruction needs texture everywhere, so every built-in
//! scene gives every surface one; a plain colour is allowed but documented
//! as a poor target. Colours are sRGB in [0, 1] as written in the scene file;
//! the renderer converts them to linear light before shading.
//!
//! Value noise: pseudo-random values on the integer lattice (a 64-bit integer
//! hash, so the same seed gives the same texture on every machine), blended
//! trilinearly with a smoothstep, summed over octaves with lacunarity 2 and
//! gain ½ (fractal Brownian motion, Musgrave in *Texturing and Modeling*,
//! ch. 16).

use std::sync::Arc;

use nalgebra::Point3;

/// A pattern that modulates a base colour.
#[derive(Clone, Debug)]
pub enum Pattern {
    /// No modulation: a flat colour.
    Plain,
    /// Fractal value noise with features of `scale_m`; the colour is scaled by
    /// `1 + amplitude · (n − ½)` with `n` in [0, 1].
    Noise {
        /// Size of the coarsest noise cell, metres.
        scale_m: f64,
        /// Peak-to-peak brightness modulation, in [0, 2).
        amplitude: f64,
        /// Octaves (each half the size of the previous).
        octaves: u32,
        /// Seed of the lattice hash.
        seed: u64,
    },
    /// A 3-D checkerboard of cubes `scale_m` wide, alternating brightness
    /// `1 ± contrast / 2`, with fine noise on top so flat squares still carry texture.
    Checker {
        /// Edge of a checker cube, metres.
        scale_m: f64,
        /// Brightness contrast between the two cube colours, in [0, 2).
        contrast: f64,
        /// Seed of the fine noise.
        seed: u64,
    },
    /// An image looked up by the mesh's UVs (multiplied by the base colour).
    Image(Arc<ImageTexture>),
}

/// An sRGB image texture, stored as linear floats for bilinear filtering.
#[derive(Debug)]
pub struct ImageTexture {
    width: u32,
    height: u32,
    linear_rgb: Vec<[f32; 3]>,
}

impl ImageTexture {
    /// Wrap a decoded image.
    pub fn new(image: &image::RgbImage) -> ImageTexture {
        let linear_rgb = image.pixels().map(|p| p.0.map(|c| srgb_to_linear(f64::from(c) / 255.0) as f32)).collect();
        ImageTexture { width: image.width(), height: image.height(), linear_rgb }
    }

    /// Bilinear lookup at texture coordinates (u right, v up, wrapping), linear RGB.
    pub fn sample_linear(&self, u: f64, v: f64) -> [f64; 3] {
        if self.width == 0 || self.height == 0 {
            return [1.0; 3];
        }
        let x = u.rem_euclid(1.0) * f64::from(self.width) - 0.5;
        let y = (1.0 - v.rem_euclid(1.0)) * f64::from(self.height) - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let w = i64::from(self.width);
        let h = i64::from(self.height);
        let at = |xi: i64, yi: i64| {
            let xi = xi.rem_euclid(w) as usize;
            let yi = yi.rem_euclid(h) as usize;
            self.linear_rgb[yi * self.width as usize + xi]
        };
        let (x0, y0) = (x0 as i64, y0 as i64);
        let (a, b, c, d) = (at(x0, y0), at(x0 + 1, y0), at(x0, y0 + 1), at(x0 + 1, y0 + 1));
        let mut out = [0.0; 3];
        for k in 0..3 {
            let top = f64::from(a[k]) * (1.0 - fx) + f64::from(b[k]) * fx;
            let bottom = f64::from(c[k]) * (1.0 - fx) + f64::from(d[k]) * fx;
            out[k] = top * (1.0 - fy) + bottom * fy;
        }
        out
    }
}

/// A base colour and the pattern that modulates it.
#[derive(Clone, Debug)]
pub struct Material {
    /// Base colour, linear RGB in [0, 1].
    pub base_linear: [f64; 3],
    /// Modulation.
    pub pattern: Pattern,
}

impl Material {
    /// Albedo (linear RGB) at a point in the part's frame, with mesh UVs when
    /// the part has them, for a sample covering `footprint_m` of surface
    /// (noise octaves finer than the footprint are left out; 0 keeps them all).
    pub fn albedo(&self, p_part: &Point3<f64>, uv: Option<[f64; 2]>, footprint_m: f64) -> [f64; 3] {
        let base = self.base_linear;
        match &self.pattern {
            Pattern::Plain => base,
            Pattern::Noise { scale_m, amplitude, octaves, seed } => {
                let n = fbm_band_limited(p_part, *scale_m, *octaves, *seed, footprint_m);
                scale(base, 1.0 + amplitude * (n - 0.5))
            }
            Pattern::Checker { scale_m, contrast, seed } => {
                let cell = (p_part.coords / *scale_m).map(f64::floor);
                let odd = ((cell.x + cell.y + cell.z) as i64).rem_euclid(2) == 1;
                let level = if odd { 1.0 + contrast / 2.0 } else { 1.0 - contrast / 2.0 };
                let fine = fbm_band_limited(p_part, scale_m / 4.0, 2, *seed, footprint_m);
                scale(base, level * (0.85 + 0.3 * fine))
            }
            Pattern::Image(texture) => match uv {
                Some([u, v]) => {
                    let t = texture.sample_linear(u, v);
                    [base[0] * t[0], base[1] * t[1], base[2] * t[2]]
                }
                None => base,
            },
        }
    }
}

fn scale(c: [f64; 3], k: f64) -> [f64; 3] {
    c.map(|x| (x * k).clamp(0.0, 1.0))
}

/// sRGB transfer function, decoding (IEC 61966-2-1).
pub fn srgb_to_linear(c: f64) -> f64 {
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// sRGB transfer function, encoding.
pub fn linear_to_srgb(c: f64) -> f64 {
    if c <= 0.003_130_8 { c * 12.92 } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 }
}

/// Fractal value noise in [0, 1] at `p` with coarsest cells of `scale_m`.
pub fn fbm(p: &Point3<f64>, scale_m: f64, octaves: u32, seed: u64) -> f64 {
    fbm_band_limited(p, scale_m, octaves, seed, 0.0)
}

/// [`fbm`] without the octaves whose cells are smaller than `footprint_m`
/// (one pixel's footprint): they would only alias, and skipping them is
/// what keeps far ground cheap. A skipped octave contributes its mean (½),
/// so brightness and contrast of the coarse octaves do not jump where the
/// octave count changes with distance.
pub fn fbm_band_limited(p: &Point3<f64>, scale_m: f64, octaves: u32, seed: u64, footprint_m: f64) -> f64 {
    let mut sum = 0.0;
    let mut weight = 0.5;
    let mut total = 0.0;
    let mut cell_m = scale_m.max(1e-6);
    for octave in 0..octaves.max(1) {
        let value = if octave == 0 || cell_m >= footprint_m {
            let q = p.coords / cell_m;
            value_noise(q.x, q.y, q.z, seed.wrapping_add(u64::from(octave).wrapping_mul(0x9E37)))
        } else {
            0.5
        };
        sum += weight * value;
        total += weight;
        weight *= 0.5;
        cell_m /= 2.0;
    }
    sum / total
}

fn value_noise(x: f64, y: f64, z: f64, seed: u64) -> f64 {
    let (x0, y0, z0) = (x.floor(), y.floor(), z.floor());
    let (fx, fy, fz) = (smooth(x - x0), smooth(y - y0), smooth(z - z0));
    let (ix, iy, iz) = (x0 as i64, y0 as i64, z0 as i64);
    let v = |dx: i64, dy: i64, dz: i64| lattice(ix + dx, iy + dy, iz + dz, seed);
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let x00 = lerp(v(0, 0, 0), v(1, 0, 0), fx);
    let x10 = lerp(v(0, 1, 0), v(1, 1, 0), fx);
    let x01 = lerp(v(0, 0, 1), v(1, 0, 1), fx);
    let x11 = lerp(v(0, 1, 1), v(1, 1, 1), fx);
    lerp(lerp(x00, x10, fy), lerp(x01, x11, fy), fz)
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// A value in [0, 1) for a lattice point (SplitMix64 finaliser over the packed coordinates).
fn lattice(x: i64, y: i64, z: i64, seed: u64) -> f64 {
    let mut h = seed ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h ^= (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 31;
    (h >> 11) as f64 / (1_u64 << 53) as f64
}

/// A stable 64-bit hash of a name (FNV-1a), for per-part default seeds.
pub fn name_seed(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_stays_in_the_unit_interval_and_varies_across_a_cell() {
        let mut min: f64 = 1.0;
        let mut max: f64 = 0.0;
        for i in 0..2000 {
            let p = Point3::new(i as f64 * 0.013, (i % 37) as f64 * 0.021, (i % 11) as f64 * 0.07);
            let n = fbm(&p, 0.1, 4, 5);
            assert!((0.0..=1.0).contains(&n));
            min = min.min(n);
            max = max.max(n);
        }
        assert!(max - min > 0.4, "noise range {min}..{max} is too flat to texture a surface");
    }

    #[test]
    fn noise_is_the_same_for_the_same_seed_and_differs_for_another() {
        let p = Point3::new(1.234, -5.6, 0.7);
        assert_eq!(fbm(&p, 0.05, 4, 9), fbm(&p, 0.05, 4, 9));
        assert_ne!(fbm(&p, 0.05, 4, 9), fbm(&p, 0.05, 4, 10));
    }

    #[test]
    fn band_limited_noise_drops_fine_octaves_but_keeps_its_mean() {
        let points: Vec<Point3<f64>> =
            (0..4000).map(|i| Point3::new(i as f64 * 0.0137, (i % 53) as f64 * 0.031, (i % 7) as f64 * 0.11)).collect();
        let stats = |footprint_m: f64| {
            let v: Vec<f64> = points.iter().map(|p| fbm_band_limited(p, 1.0, 6, 4, footprint_m)).collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
            (mean, var.sqrt())
        };
        assert_eq!(fbm_band_limited(&points[5], 1.0, 6, 4, 0.0), fbm(&points[5], 1.0, 6, 4));
        let (fine_mean, fine_std) = stats(0.0);
        let (coarse_mean, coarse_std) = stats(0.4);
        assert!((fine_mean - coarse_mean).abs() < 0.02, "means {fine_mean} and {coarse_mean}");
        assert!(coarse_std < fine_std && coarse_std > 0.5 * fine_std);
    }

    #[test]
    fn srgb_round_trips_within_a_millionth() {
        for i in 0..=100 {
            let c = i as f64 / 100.0;
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-6);
        }
    }
}
