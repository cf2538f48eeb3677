//! Keypoints and descriptors of one frame: FAST-9 corners (imageproc) with
//! non-maximum suppression, spread over the image by a grid so the bundle
//! adjustment sees every part of the frame, located to a fraction of a
//! pixel by the gradient method of OpenCV's `cornerSubPix`, and described
//! by 256-bit BRIEF (imageproc) with one fixed, seeded set of test pairs so
//! descriptors from different frames and runs compare.
//!
//! Orbit frames keep the horizon level (the gimbal holds roll), so BRIEF's
//! lack of rotation invariance costs nothing here and buys discrimination.

use image::GrayImage;
use imageproc::binary_descriptors::brief::{TestPair, brief};
use imageproc::corners::{Corner, corners_fast9};
use imageproc::point::Point;
use nalgebra::{Matrix2, Point2, Vector2};

use crate::rng::SplitMix64;

/// BRIEF's patch is 31 × 31 px and its tests sample 5 × 5 means around
/// each test point: keypoints need this margin from every edge.
const EDGE_MARGIN_PX: u32 = 18;
/// FAST's lowest threshold (of 255): low-contrast texture (grass, concrete)
/// still gives corners, and in the simulator's renders the pose accuracy
/// doubled from 5 to 2 (benches/refine.rs).
const MIN_FAST_THRESHOLD: u8 = 2;
/// Descriptor length, bits (a multiple of 128, as imageproc requires).
const DESCRIPTOR_BITS: usize = 256;

/// How many keypoints to look for, and where.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureParams {
    /// At most this many keypoints per frame.
    pub max_keypoints: usize,
    /// The grid (columns, rows) over which keypoints are spread evenly.
    pub grid: (u32, u32),
    /// FAST's first intensity threshold (0–255); lowered when a frame has
    /// too few corners.
    pub fast_threshold: u8,
}

impl Default for FeatureParams {
    fn default() -> Self {
        FeatureParams { max_keypoints: 2000, grid: (8, 6), fast_threshold: 20 }
    }
}

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// The keypoints of one frame and their descriptors (same order).
#[derive(Debug, Clone, Default)]
pub struct Features {
    /// Sub-pixel positions, pixel centres at +½ (the `Pinhole` convention).
    pub positions_px: Vec<Point2<f64>>,
    /// One descriptor per keypoint.
    pub descriptors: Vec<Descriptor>,
}

impl Features {
    /// How many keypoints.
    pub fn len(&self) -> usize {
        self.positions_px.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.positions_px.is_empty()
    }
}

/// Hamming distance between two descriptors.
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum()
}

/// Detects and describes the keypoints of a luminance image (values in
/// [0, 1], row-major, `width_px` × `height_px`).
pub fn detect(gray: &[f32], width_px: u32, height_px: u32, params: &FeatureParams) -> Features {
    if width_px <= 2 * EDGE_MARGIN_PX || height_px <= 2 * EDGE_MARGIN_PX {
        return Features::default();
    }
    let image = GrayImage::from_fn(width_px, height_px, |x, y| {
        let v = gray[(y * width_px + x) as usize];
        image::Luma([(v * 255.0).round().clamp(0.0, 255.0) as u8])
    });
    let corners = spread(strongest_corners(&image, params), width_px, height_px, params);
    let keypoints: Vec<Point<u32>> = corners.iter().map(|c| Point::new(c.x, c.y)).collect();
    let pairs = test_pairs();
    // brief only fails on an edge keypoint or a bad length; both are
    // excluded above, so an error here means no features for the frame.
    let Ok((described, _)) = brief(&image, &keypoints, DESCRIPTOR_BITS, Some(&pairs)) else {
        return Features::default();
    };
    let mut features = Features::default();
    for (corner, descriptor) in corners.iter().zip(&described) {
        let start = Vector2::new(f64::from(corner.x), f64::from(corner.y));
        let refined = refine_subpixel(gray, width_px, height_px, start).unwrap_or(start);
        features.positions_px.push(Point2::new(refined.x + 0.5, refined.y + 0.5));
        let mut words = [0u64; 4];
        for (k, chunk) in descriptor.bits.iter().enumerate().take(2) {
            words[2 * k] = *chunk as u64;
            words[2 * k + 1] = (*chunk >> 64) as u64;
        }
        features.descriptors.push(words);
    }
    features
}

/// FAST-9 corners away from the edges, locally maximal within 3 px; the
/// threshold is halved (down to 5) while there are fewer than twice the
/// keypoints wanted, so a low-contrast frame still gets features.
fn strongest_corners(image: &GrayImage, params: &FeatureParams) -> Vec<Corner> {
    let (w, h) = image.dimensions();
    let mut threshold = params.fast_threshold.max(MIN_FAST_THRESHOLD);
    loop {
        let corners: Vec<Corner> = corners_fast9(image, threshold)
            .into_iter()
            .filter(|c| {
                c.x >= EDGE_MARGIN_PX && c.y >= EDGE_MARGIN_PX && c.x < w - EDGE_MARGIN_PX && c.y < h - EDGE_MARGIN_PX
            })
            .collect();
        let corners = imageproc::suppress::local_maxima(&corners, 3);
        if corners.len() >= 2 * params.max_keypoints || threshold <= MIN_FAST_THRESHOLD {
            return corners;
        }
        threshold = (threshold / 2).max(MIN_FAST_THRESHOLD);
    }
}

/// The strongest corners of each grid cell, an equal share per cell; the
/// share a sparse cell leaves is filled by the strongest remaining corners.
fn spread(corners: Vec<Corner>, width_px: u32, height_px: u32, params: &FeatureParams) -> Vec<Corner> {
    let (columns, rows) = (params.grid.0.max(1), params.grid.1.max(1));
    let cells = (columns * rows) as usize;
    let share = params.max_keypoints.div_ceil(cells);
    let mut by_cell: Vec<Vec<Corner>> = vec![Vec::new(); cells];
    for c in corners {
        let cell = (c.y * rows / height_px) * columns + c.x * columns / width_px;
        by_cell[cell as usize].push(c);
    }
    let mut chosen = Vec::new();
    let mut rest = Vec::new();
    for mut cell in by_cell {
        cell.sort_by(|a, b| b.score.total_cmp(&a.score));
        let keep = cell.len().min(share);
        rest.extend(cell.drain(keep..));
        chosen.extend(cell);
    }
    rest.sort_by(|a, b| b.score.total_cmp(&a.score));
    let missing = params.max_keypoints.saturating_sub(chosen.len());
    chosen.extend(rest.into_iter().take(missing));
    chosen.truncate(params.max_keypoints);
    chosen
}

/// BRIEF's test pairs: an isotropic Gaussian (σ = 6.6 px, Calonder et
/// al.'s choice) about the 31 × 31 patch centre, from a fixed seed.
fn test_pairs() -> Vec<TestPair> {
    let mut rng = SplitMix64::new(0x7769_6e73_7065_6374); // "winspect"
    let mut pairs = Vec::with_capacity(DESCRIPTOR_BITS);
    while pairs.len() < DESCRIPTOR_BITS {
        let c: [f64; 4] = std::array::from_fn(|_| 16.0 + 6.6 * rng.gaussian());
        if c.iter().all(|v| (0.0..31.0).contains(v)) {
            pairs.push(TestPair { p0: Point::new(c[0] as u32, c[1] as u32), p1: Point::new(c[2] as u32, c[3] as u32) });
        }
    }
    pairs
}

/// Moves a corner to the point its neighbourhood's gradients all point
/// away from (OpenCV's `cornerSubPix`: minimise Σ (∇I·(p − q))² over a
/// Gaussian-weighted 9 × 9 window). `None` when the window has no corner
/// structure or the estimate wanders more than 1.5 px.
fn refine_subpixel(gray: &[f32], width_px: u32, height_px: u32, start: Vector2<f64>) -> Option<Vector2<f64>> {
    const RADIUS: i32 = 4;
    let (w, h) = (width_px as i32, height_px as i32);
    let at = |x: i32, y: i32| f64::from(gray[(y.clamp(0, h - 1) * w + x.clamp(0, w - 1)) as usize]);
    let mut q = start;
    for _ in 0..10 {
        let (qx, qy) = (q.x.round() as i32, q.y.round() as i32);
        let mut a = Matrix2::zeros();
        let mut b = Vector2::zeros();
        for dy in -RADIUS..=RADIUS {
            for dx in -RADIUS..=RADIUS {
                let (x, y) = (qx + dx, qy + dy);
                let g = Vector2::new(at(x + 1, y) - at(x - 1, y), at(x, y + 1) - at(x, y - 1)) * 0.5;
                let weight = (-f64::from(dx * dx + dy * dy) / (2.0 * 2.0 * 2.0)).exp();
                let ggt = g * g.transpose() * weight;
                a += ggt;
                b += ggt * Vector2::new(f64::from(x), f64::from(y));
            }
        }
        // A corner has strong gradients in two directions: both eigenvalues large.
        let (trace, det) = (a.trace(), a.determinant());
        if trace <= 0.0 || det <= 1e-3 * trace * trace {
            return None;
        }
        let next = a.try_inverse()? * b;
        let step = (next - q).norm();
        q = next;
        if (q - start).norm() > 1.5 {
            return None;
        }
        if step < 0.01 {
            break;
        }
    }
    Some(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A white square on black with its top-left corner at (x0, y0), drawn
    /// with sub-pixel coverage.
    fn square(width: u32, height: u32, x0: f64, y0: f64) -> Vec<f32> {
        let coverage = |a: f64, p: u32| (f64::from(p) + 1.0 - a).clamp(0.0, 1.0);
        (0..height).flat_map(|y| (0..width).map(move |x| (coverage(x0, x) * coverage(y0, y)) as f32)).collect()
    }

    #[test]
    fn a_square_corner_is_located_to_a_fifth_of_a_pixel_from_the_nearest_pixel() {
        let gray = square(80, 80, 40.3, 37.6);
        let start = Vector2::new(40.0, 38.0);
        let refined = refine_subpixel(&gray, 80, 80, start).unwrap();
        // Pixel indices are centres at −½ from the continuous corner.
        let truth = Vector2::new(40.3 - 0.5, 37.6 - 0.5);
        assert!((refined - truth).norm() < 0.2, "{refined}");
        assert!((refined - truth).norm() < 0.25 * (start - truth).norm(), "{refined}");
    }

    #[test]
    fn a_flat_patch_has_no_corner_to_refine() {
        let gray = vec![0.5f32; 60 * 60];
        assert!(refine_subpixel(&gray, 60, 60, Vector2::new(30.0, 30.0)).is_none());
    }

    #[test]
    fn the_same_texture_shifted_gives_matching_descriptors_at_shifted_keypoints() {
        let texture = |x: f64, y: f64| {
            let v = ((x * 0.31).sin() * (y * 0.23).cos() + ((x + 2.0 * y) * 0.11).sin()).signum();
            (0.5 + 0.4 * v) as f32
        };
        let (w, h) = (160u32, 120u32);
        let a: Vec<f32> = (0..h).flat_map(|y| (0..w).map(move |x| texture(f64::from(x), f64::from(y)))).collect();
        let b: Vec<f32> =
            (0..h).flat_map(|y| (0..w).map(move |x| texture(f64::from(x) + 5.0, f64::from(y) + 3.0))).collect();
        let params = FeatureParams { max_keypoints: 200, ..FeatureParams::default() };
        let (fa, fb) = (detect(&a, w, h, &params), detect(&b, w, h, &params));
        assert!(fa.len() > 20, "{} keypoints", fa.len());
        let mut agreeing = 0;
        for (pa, da) in fa.positions_px.iter().zip(&fa.descriptors) {
            let best = fb.descriptors.iter().enumerate().min_by_key(|(_, db)| hamming(da, db)).map(|(j, _)| j);
            if let Some(j) = best {
                let shift = fb.positions_px[j] - pa;
                if (shift - Vector2::new(-5.0, -3.0)).norm() < 0.5 {
                    agreeing += 1;
                }
            }
        }
        assert!(agreeing * 2 > fa.len(), "{agreeing} of {} nearest descriptors at the shifted keypoint", fa.len());
    }
}
