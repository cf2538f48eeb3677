//! Plane-sweep multi-view stereo: a depth map per view from normalised
//! cross-correlation against a few neighbour views.
//!
//! For each reference view, fronto-parallel planes are swept through the
//! scene volume, evenly in inverse depth. At each plane every neighbour is
//! warped into the reference view by the plane's homography
//! (`x_n ~ K_n R K_r⁻¹ x + K_n t / z`), and its NCC with the reference over
//! a small window is taken from box sums (so the window size costs
//! nothing). A pixel's score at a plane is the mean of its best
//! `best_of` neighbours — a part hidden in one neighbour does not veto a
//! depth the others agree on. The best plane is refined to sub-plane depth
//! by a parabola through its score and its two neighbours' (in inverse
//! depth), and kept when the score and the reference's own texture are
//! high enough to mean anything.
//!
//! Views run in parallel (rayon), each one single-threaded: a capture has
//! many more views than the machine has cores.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use super::Progress;
use super::bounds::Bounds;
use super::input::View;

/// Plane-sweep settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MvsParams {
    /// Depth hypotheses per view.
    pub depth_planes: usize,
    /// Neighbour views matched against each reference view.
    pub neighbours: usize,
    /// Neighbours whose scores are averaged per pixel (the best ones).
    pub best_of: usize,
    /// Window radius, pixels (2 = 5 × 5).
    pub window_radius: usize,
    /// Least NCC for a depth to be kept.
    pub min_score: f32,
    /// Least standard deviation of the reference's luminance in the
    /// window (0–1): below it, the patch has no texture to match.
    pub min_texture: f32,
    /// Neighbours see the scene centre from at least this angle away, degrees.
    pub min_angle_deg: f64,
    /// …and at most this.
    pub max_angle_deg: f64,
}

impl MvsParams {
    /// The matching window's side, pixels.
    pub fn window_px(&self) -> usize {
        2 * self.window_radius + 1
    }
}

impl Default for MvsParams {
    fn default() -> Self {
        MvsParams {
            depth_planes: 96,
            neighbours: 4,
            best_of: 2,
            window_radius: 2,
            min_score: 0.4,
            min_texture: 0.01,
            // Not 4°: a depth's error per pixel of disparity is z²/(f·B), and
            // a pair 7–8° apart (the chair's four nadir cap views, 0.45 m
            // apart at 3.3 m) puts it at seven pixel footprints. Those views,
            // paired only among themselves, agreed on a second cushion 2–3 cm
            // above the first and the demo reported it as a false defect;
            // at 10° they are left out and the benchmark's accuracy is level
            // or better (0.538/0.304/0.326 % → 0.536/0.300/0.320 %).
            min_angle_deg: 10.0,
            max_angle_deg: 40.0,
        }
    }
}

/// One view's depth map (0 where there is none).
#[derive(Debug, Clone)]
pub struct DepthMap {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Depth along the optical axis, metres; 0 = none.
    pub depth_m: Vec<f32>,
    /// The NCC score of that depth.
    pub score: Vec<f32>,
    /// The neighbour views used.
    pub neighbours: Vec<usize>,
}

impl DepthMap {
    /// A map of `view`'s size with no depth anywhere.
    fn empty(view: &View, neighbours: Vec<usize>) -> DepthMap {
        let (width, height) = (view.camera.width_px as usize, view.camera.height_px as usize);
        DepthMap { width, height, depth_m: vec![0.0; width * height], score: vec![0.0; width * height], neighbours }
    }
}

/// The neighbours of view `r`: views that see the scene centre from an
/// angle between the limits, the ones nearest 15° first.
pub fn select_neighbours(views: &[View], r: usize, centre: &Point3<f64>, params: &MvsParams) -> Vec<usize> {
    let reference = &views[r];
    let to_centre = |v: &View| (centre.coords - v.centre()).normalize();
    let ray_r = to_centre(reference);
    let distance_r = (centre.coords - reference.centre()).norm();
    let mut candidates: Vec<(f64, usize)> = views
        .iter()
        .enumerate()
        .filter(|(n, v)| *n != r && v.forward().dot(&to_centre(v)) > 0.5)
        .filter_map(|(n, v)| {
            let angle_deg = ray_r.dot(&to_centre(v)).clamp(-1.0, 1.0).acos().to_degrees();
            if angle_deg < params.min_angle_deg || angle_deg > params.max_angle_deg {
                return None;
            }
            // Similar distance keeps the scale of the patches alike.
            let distance_ratio = (centre.coords - v.centre()).norm() / distance_r;
            let cost = ((angle_deg - 15.0) / 10.0).powi(2) + (distance_ratio.ln() / 0.3).powi(2);
            Some((cost, n))
        })
        .collect();
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    candidates.into_iter().take(params.neighbours).map(|(_, n)| n).collect()
}

/// The depth range of `view` over `bounds` (near > 0), or None when the
/// volume is behind it.
fn depth_range(view: &View, bounds: &Bounds) -> Option<(f64, f64)> {
    let depths: Vec<f64> = bounds.corners().iter().map(|c| (view.camera_from_world * c).z).collect();
    let far = depths.iter().copied().fold(f64::MIN, f64::max);
    if far <= 0.0 {
        return None;
    }
    let near = depths.iter().copied().fold(f64::MAX, f64::min).max(far * 0.02);
    Some((near, far))
}

/// Running box sums of a row-major image over a (2r+1)² window (edges
/// clamped), written into `out`.
fn box_filter(input: &[f32], width: usize, height: usize, radius: usize, scratch: &mut Vec<f32>, out: &mut Vec<f32>) {
    scratch.resize(input.len(), 0.0);
    out.resize(input.len(), 0.0);
    let r = radius as isize;
    for y in 0..height {
        let row = &input[y * width..(y + 1) * width];
        let mut sum = 0.0f32;
        for dx in -r..=r {
            sum += row[dx.clamp(0, width as isize - 1) as usize];
        }
        for x in 0..width {
            scratch[y * width + x] = sum;
            let leaving = (x as isize - r).clamp(0, width as isize - 1) as usize;
            let entering = (x as isize + r + 1).clamp(0, width as isize - 1) as usize;
            sum += row[entering] - row[leaving];
        }
    }
    for x in 0..width {
        let mut sum = 0.0f32;
        for dy in -r..=r {
            sum += scratch[dy.clamp(0, height as isize - 1) as usize * width + x];
        }
        for y in 0..height {
            out[y * width + x] = sum;
            let leaving = (y as isize - r).clamp(0, height as isize - 1) as usize;
            let entering = (y as isize + r + 1).clamp(0, height as isize - 1) as usize;
            sum += scratch[entering * width + x] - scratch[leaving * width + x];
        }
    }
}

fn bilinear(image: &[f32], width: usize, height: usize, x: f32, y: f32) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= (width - 1) as f32 && y <= (height - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let top = image[y0 * width + x0] * (1.0 - fx) + image[y0 * width + x1] * fx;
    let bottom = image[y1 * width + x0] * (1.0 - fx) + image[y1 * width + x1] * fx;
    Some(top * (1.0 - fy) + bottom * fy)
}

/// The depth map of view `r`.
pub fn depth_map(views: &[View], r: usize, bounds: &Bounds, params: &MvsParams) -> DepthMap {
    let reference = &views[r];
    let full_w = reference.camera.width_px as usize;
    let centre = bounds.centre();
    let neighbours = select_neighbours(views, r, &centre, params);
    let empty = DepthMap::empty(reference, neighbours.clone());
    let Some((near, far)) = depth_range(reference, bounds) else { return empty };
    let Some((x0, y0, w, h)) = crop(reference, bounds, params.window_radius + 1) else { return empty };
    if neighbours.is_empty() {
        return empty;
    }
    let mut depth_map = empty;
    let window = params.window_px().pow(2) as f32;
    let (mut scratch, mut sum_i, mut sum_ii) = (Vec::new(), Vec::new(), Vec::new());
    // Only the part of the image where the volume is: the sweep's cost
    // follows the structure's size in the image, not the image's.
    let i_image: Vec<f32> =
        (y0..y0 + h).flat_map(|y| reference.gray[y * full_w + x0..y * full_w + x0 + w].iter().copied()).collect();
    let i_image = &i_image;
    box_filter(i_image, w, h, params.window_radius, &mut scratch, &mut sum_i);
    let ii: Vec<f32> = i_image.iter().map(|v| v * v).collect();
    box_filter(&ii, w, h, params.window_radius, &mut scratch, &mut sum_ii);
    let mean_i: Vec<f32> = sum_i.iter().map(|s| s / window).collect();
    let std_i: Vec<f32> = sum_ii.iter().zip(&mean_i).map(|(s, m)| (s / window - m * m).max(0.0).sqrt()).collect();

    let planes = params.depth_planes.max(3);
    let inverse = |k: f64| 1.0 / near + (1.0 / far - 1.0 / near) * k / (planes - 1) as f64;
    let k_r_inv = reference.camera.matrix().try_inverse().unwrap_or_else(Matrix3::identity);
    // Per neighbour: A = K_n R K_r⁻¹ and b = K_n t of the plane homography.
    let warps: Vec<(Matrix3<f64>, Vector3<f64>)> = neighbours
        .iter()
        .map(|&n| {
            let neighbour = &views[n];
            let n_from_r = neighbour.camera_from_world * reference.camera_from_world.inverse();
            let k_n = neighbour.camera.matrix();
            (k_n * n_from_r.rotation.to_rotation_matrix().matrix() * k_r_inv, k_n * n_from_r.translation.vector)
        })
        .collect();

    let pixels = w * h;
    let mut volume = vec![f32::NEG_INFINITY; planes * pixels];
    let mut scores = vec![vec![f32::NEG_INFINITY; pixels]; neighbours.len()];
    let (mut j, mut jj, mut ij) = (vec![0.0f32; pixels], vec![0.0f32; pixels], vec![0.0f32; pixels]);
    let mut inside = vec![false; pixels];
    let (mut sum_j, mut sum_jj, mut sum_ij) = (Vec::new(), Vec::new(), Vec::new());
    // A window is whole in the neighbour when its warped centre is this far
    // inside (neighbours see the surface at a similar scale, at most ~2×).
    let margin = params.window_px() as f32;
    for k in 0..planes {
        let inverse_depth = inverse(k as f64);
        for (slot, (&n, (a, b))) in neighbours.iter().zip(&warps).enumerate() {
            let neighbour = &views[n];
            let (nw, nh) = (neighbour.camera.width_px as usize, neighbour.camera.height_px as usize);
            let offset = b * inverse_depth;
            for y in 0..h {
                let row_start = a * Vector3::new(x0 as f64 + 0.5, (y0 + y) as f64 + 0.5, 1.0) + offset;
                let step = a.column(0).into_owned();
                for x in 0..w {
                    let q = row_start + step * x as f64;
                    let index = y * w + x;
                    let (sx, sy) =
                        if q.z > 1e-9 { ((q.x / q.z - 0.5) as f32, (q.y / q.z - 0.5) as f32) } else { (-1e9, -1e9) };
                    inside[index] = sx >= margin
                        && sy >= margin
                        && sx <= nw as f32 - 1.0 - margin
                        && sy <= nh as f32 - 1.0 - margin;
                    let value = bilinear(&neighbour.gray, nw, nh, sx, sy).unwrap_or(0.0);
                    j[index] = value;
                    jj[index] = value * value;
                    ij[index] = value * i_image[index];
                }
            }
            box_filter(&j, w, h, params.window_radius, &mut scratch, &mut sum_j);
            box_filter(&jj, w, h, params.window_radius, &mut scratch, &mut sum_jj);
            box_filter(&ij, w, h, params.window_radius, &mut scratch, &mut sum_ij);
            let out = &mut scores[slot];
            for index in 0..pixels {
                out[index] = if !inside[index] || std_i[index] < params.min_texture {
                    f32::NEG_INFINITY
                } else {
                    let mean_j = sum_j[index] / window;
                    let var_j = (sum_jj[index] / window - mean_j * mean_j).max(0.0);
                    let covariance = sum_ij[index] / window - mean_i[index] * mean_j;
                    let denominator = std_i[index] * var_j.sqrt();
                    if denominator > 1e-6 { covariance / denominator } else { f32::NEG_INFINITY }
                };
            }
        }
        let plane = &mut volume[k * pixels..(k + 1) * pixels];
        let best_of = params.best_of.clamp(1, neighbours.len());
        let mut top = vec![f32::NEG_INFINITY; best_of];
        for (index, slot) in plane.iter_mut().enumerate() {
            top.iter_mut().for_each(|t| *t = f32::NEG_INFINITY);
            for s in &scores {
                // Insertion into the descending top list.
                let mut v = s[index];
                for t in top.iter_mut() {
                    if v > *t {
                        std::mem::swap(&mut v, t);
                    }
                }
            }
            *slot =
                if top[best_of - 1].is_finite() { top.iter().sum::<f32>() / best_of as f32 } else { f32::NEG_INFINITY };
        }
    }

    for index in 0..pixels {
        let (mut best_k, mut best) = (0, f32::NEG_INFINITY);
        for k in 0..planes {
            let v = volume[k * pixels + index];
            if v > best {
                best = v;
                best_k = k;
            }
        }
        if best < params.min_score || best_k == 0 || best_k == planes - 1 {
            continue;
        }
        let (before, after) = (volume[(best_k - 1) * pixels + index], volume[(best_k + 1) * pixels + index]);
        let shift = if before.is_finite() && after.is_finite() {
            let curvature = before - 2.0 * best + after;
            if curvature < 0.0 { (0.5 * (before - after) / curvature).clamp(-0.5, 0.5) } else { 0.0 }
        } else {
            0.0
        };
        let inverse_depth = inverse(best_k as f64 + f64::from(shift));
        let depth = 1.0 / inverse_depth;
        let (x, y) = (x0 + index % w, y0 + index / w);
        let world = reference.camera_from_world.inverse()
            * Point3::from(reference.camera.ray(x as f64 + 0.5, y as f64 + 0.5) * depth);
        if bounds.contains(&world) {
            depth_map.depth_m[y * full_w + x] = depth as f32;
            depth_map.score[y * full_w + x] = best;
        }
    }
    depth_map
}

/// The image rectangle `(x0, y0, width, height)` the volume projects
/// into, grown by `margin_px`; the whole image when the volume reaches
/// behind the camera, None when it is outside the image.
fn crop(view: &View, bounds: &Bounds, margin_px: usize) -> Option<(usize, usize, usize, usize)> {
    let (w, h) = (view.camera.width_px as f64, view.camera.height_px as f64);
    let corners: Vec<Vector3<f64>> = bounds.corners().iter().map(|c| (view.camera_from_world * c).coords).collect();
    if corners.iter().any(|c| c.z <= 1e-6) {
        return Some((0, 0, w as usize, h as usize));
    }
    let pixels: Vec<_> = corners.iter().map(|c| view.camera.project(c)).collect();
    let margin = margin_px as f64;
    let min_x = (pixels.iter().map(|p| p.x).fold(f64::MAX, f64::min) - margin).max(0.0);
    let max_x = (pixels.iter().map(|p| p.x).fold(f64::MIN, f64::max) + margin).min(w);
    let min_y = (pixels.iter().map(|p| p.y).fold(f64::MAX, f64::min) - margin).max(0.0);
    let max_y = (pixels.iter().map(|p| p.y).fold(f64::MIN, f64::max) + margin).min(h);
    if max_x - min_x < 2.0 || max_y - min_y < 2.0 {
        return None;
    }
    let (x0, y0) = (min_x.floor() as usize, min_y.floor() as usize);
    Some((x0, y0, (max_x.ceil() as usize).min(w as usize) - x0, (max_y.ceil() as usize).min(h as usize) - y0))
}

/// Every view's depth map, in parallel; once `progress` is cancelled the
/// views not yet started are left empty.
pub fn depth_maps(views: &[View], bounds: &Bounds, params: &MvsParams, progress: &dyn Progress) -> Vec<DepthMap> {
    (0..views.len())
        .into_par_iter()
        .map(|r| {
            let map = if progress.cancelled() {
                DepthMap::empty(&views[r], Vec::new())
            } else {
                depth_map(views, r, bounds, params)
            };
            progress.advance();
            map
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_filter_sums_each_window_with_clamped_edges() {
        let (w, h) = (5, 4);
        let input: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        let (mut scratch, mut out) = (Vec::new(), Vec::new());
        box_filter(&input, w, h, 1, &mut scratch, &mut out);
        let at =
            |x: isize, y: isize| input[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let expected: f32 =
                    (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dx, dy))).map(|(dx, dy)| at(x + dx, y + dy)).sum();
                assert!((out[y as usize * w + x as usize] - expected).abs() < 1e-4, "({x}, {y})");
            }
        }
    }
}
