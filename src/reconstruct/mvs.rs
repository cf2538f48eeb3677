//! Plane-sweep multi-view stereo: a depth map per view from normalised
//! cross-correlation against a few neighbour views.
//!
//! For each reference view, fronto-parallel planes are swept through the
//! scene volume, evenly in inverse depth, and in views that look down also
//! planes parallel to the ground through the volume's height (a seat, a
//! platform or a roof seen at 45° is a sheared patch to a fronto-parallel
//! window, and one of these planes lies on it). At each plane every
//! neighbour is warped into the reference view by the plane's homography
//! (`x_n ~ (K_n R K_r⁻¹ + K_n t mᵀ) x`, where `m · x` is the plane's inverse
//! depth at pixel `x`: `m = (0, 0, 1/z)` for a fronto-parallel plane at
//! depth z), and its NCC with the reference over
//! a small window is taken from box sums (so the window size costs
//! nothing). A pixel's score at a plane is the mean of its best
//! `best_of` neighbours — a part hidden in one neighbour does not veto a
//! depth the others agree on. The best plane is refined to sub-plane depth
//! by a parabola through its score and its two neighbours' (in inverse
//! depth, or in height), then, unless `refine_passes` is 0, given a slant
//! of its own by PatchMatch-style propagation and refinement
//! ([`super::slant`]), and kept when the score and the reference's own
//! texture are high enough to mean anything.
//!
//! Views run in parallel (rayon), each one single-threaded: a capture has
//! many more views than the machine has cores.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use super::Progress;
use super::bounds::Bounds;
use super::input::View;
use super::slant;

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
    /// Planes parallel to the ground (world z up) also swept through the
    /// volume's height in views that look down by at least
    /// [`GROUND_SWEEP_MIN_PITCH_DEG`]; 0 = none.
    pub ground_planes: usize,
    /// Passes of slanted-plane refinement after the sweep ([`super::slant`]); 0 = none.
    pub refine_passes: usize,
    /// The refinement's window weighs a pixel by how like the centre's its
    /// luminance (0–1) is: by e^-½ at this difference (bilateral support
    /// weights); infinite = every pixel alike.
    pub support_sigma: f32,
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
            // 64 and 32, not 96 and 48: with the refinement after it the
            // sweep only has to land near a face, and the benchmark's
            // accuracy and F-score stayed within 0.004 % and 0.001
            // (dog 0.202 / 0.206 %, tower 0.275 / 0.276 %) for a third less
            // time (2026-12-25).
            depth_planes: 64,
            neighbours: 4,
            best_of: 2,
            window_radius: 2,
            min_score: 0.4,
            // 0.003, under one grey level: on smooth textures (the dog's
            // body) a 5 × 5 window rarely varies more, and at 0.01 14 % of
            // the dog's pixels on faces its windows see whole had no depth
            // (the benchmark's recall 0.898 against 0.950 at 0.003). Without
            // edge-aware windows the demo's chair at 0.003 (2026-12-25) grew
            // from 0.79 to 1.15 M points and had a false *added* patch
            // under the seat; the chair demo with them is in README.
            min_texture: 0.003,
            // Not 4°: a depth's error per pixel of disparity is z²/(f·B), and
            // a pair 7–8° apart (the chair's four nadir cap views, 0.45 m
            // apart at 3.3 m) puts it at seven pixel footprints. Those views,
            // paired only among themselves, agreed on a second cushion 2–3 cm
            // above the first and the demo reported it as a false defect;
            // at 10° they are left out and the benchmark's accuracy is level
            // or better (0.538/0.304/0.326 % → 0.536/0.300/0.320 %).
            min_angle_deg: 10.0,
            max_angle_deg: 40.0,
            ground_planes: 32,
            refine_passes: 2,
            // The benchmark (2026-12-25, texture floor 0.003, 64 + 32 planes)
            // at 0.05 against a plain window: tower accuracy 0.275 % against
            // 0.366 %, F 0.989 against 0.979; dog 0.202 % against 0.254 %.
            // 0.1 and 0.2 fell between. Smaller keeps the window on the
            // centre's side of a depth edge, and of a texture edge too.
            support_sigma: 0.05,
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
    if width == 0 || height == 0 {
        return;
    }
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
    // Vertically a row at a time, every column's running sum at once, in
    // the same order of additions as one column at a time (so the sums are
    // the same): the strided walk down each column made the filter twice
    // as slow (17 % of the tower benchmark's profile, 9 % row by row).
    let row = |y: isize| y.clamp(0, height as isize - 1) as usize * width;
    let first = &mut out[..width];
    first.iter_mut().for_each(|v| *v = 0.0);
    for dy in -r..=r {
        let from = &scratch[row(dy)..row(dy) + width];
        first.iter_mut().zip(from).for_each(|(v, s)| *v += s);
    }
    for y in 1..height {
        let (done, rest) = out.split_at_mut(y * width);
        let previous = &done[(y - 1) * width..];
        let (leaving, entering) = (row(y as isize - 1 - r), row(y as isize + r));
        let (leaving, entering) = (&scratch[leaving..leaving + width], &scratch[entering..entering + width]);
        for x in 0..width {
            rest[x] = previous[x] + (entering[x] - leaving[x]);
        }
    }
}

/// True when a matching window warped to centre `(x, y)` (index
/// coordinates) of a `width` × `height` neighbour lies whole in it: the
/// centre is at least a window's side `window_px` inside every edge
/// (neighbours see the surface at a similar scale, at most ~2×).
pub(crate) fn window_inside(x: f32, y: f32, width: usize, height: usize, window_px: f32) -> bool {
    x >= window_px && y >= window_px && x <= width as f32 - 1.0 - window_px && y <= height as f32 - 1.0 - window_px
}

/// Bilinear sample at `(x, y)` in index coordinates (pixel centres at
/// integers); `None` outside the image.
pub(crate) fn bilinear(image: &[f32], width: usize, height: usize, x: f32, y: f32) -> Option<f32> {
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

/// The NCC of a window with the reference from the neighbour's sums over
/// it (`Σj`, `Σj²`, `Σij`) and the reference's mean and deviation there;
/// `None` where either side is flat.
pub(crate) fn ncc_from_sums(sum_j: f32, sum_jj: f32, sum_ij: f32, mean_i: f32, std_i: f32, window: f32) -> Option<f32> {
    let mean_j = sum_j / window;
    let var_j = (sum_jj / window - mean_j * mean_j).max(0.0);
    let covariance = sum_ij / window - mean_i * mean_j;
    let denominator = std_i * var_j.sqrt();
    (denominator > 1e-6).then(|| covariance / denominator)
}

/// The mean of the best `top.len()` of `scores` (`top` is scratch), `-∞`
/// where fewer of them are finite.
pub(crate) fn mean_of_best(scores: impl Iterator<Item = f32>, top: &mut [f32]) -> f32 {
    top.iter_mut().for_each(|t| *t = f32::NEG_INFINITY);
    for mut v in scores {
        // Insertion into the descending top list as a max and a min rather
        // than a compare and swap: no branch on the scores in the sweep's
        // per-pixel loop (the same result, as scores are never NaN:
        // `ncc_from_sums` gives `None` instead).
        for t in top.iter_mut() {
            (*t, v) = (t.max(v), t.min(v));
        }
    }
    match top.last() {
        Some(last) if last.is_finite() => top.iter().sum::<f32>() / top.len() as f32,
        _ => f32::NEG_INFINITY,
    }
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
    let k_r_inv = reference.camera.matrix().try_inverse().unwrap_or_else(Matrix3::identity);
    let families = sweep_families(reference, bounds, (near, far), planes, params.ground_planes, &k_r_inv);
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
    // Every plane of every family, as (family, step in it).
    let sweep: Vec<(usize, usize)> =
        families.iter().enumerate().flat_map(|(f, family)| (0..family.planes()).map(move |k| (f, k))).collect();
    let total_planes = sweep.len();

    let pixels = w * h;
    // Per pixel, the best plane so far and the scores of the planes either
    // side of it (for the parabola), kept as the sweep goes: a cost volume
    // of every plane, searched pixel by pixel afterwards, walked memory a
    // plane apart.
    let mut best = vec![f32::NEG_INFINITY; pixels];
    let mut best_k = vec![0usize; pixels];
    let (mut before, mut after) = (vec![f32::NEG_INFINITY; pixels], vec![f32::NEG_INFINITY; pixels]);
    let (mut previous, mut current) = (vec![f32::NEG_INFINITY; pixels], vec![f32::NEG_INFINITY; pixels]);
    let mut scores = vec![vec![f32::NEG_INFINITY; pixels]; neighbours.len()];
    let (mut j, mut jj, mut ij) = (vec![0.0f32; pixels], vec![0.0f32; pixels], vec![0.0f32; pixels]);
    let mut inside = vec![false; pixels];
    let (mut sum_j, mut sum_jj, mut sum_ij) = (Vec::new(), Vec::new(), Vec::new());
    let margin = params.window_px() as f32;
    let mut top = vec![f32::NEG_INFINITY; params.best_of.clamp(1, neighbours.len())];
    for k in 0..total_planes {
        let (family, step_k) = (&families[sweep[k].0], sweep[k].1);
        // The plane's inverse depth at pixel x is m · x: the homography is
        // H = A + b mᵀ (for a fronto-parallel plane, m = (0, 0, 1/z)).
        let m = family.plane(step_k as f64);
        for (slot, (&n, (a, b))) in neighbours.iter().zip(&warps).enumerate() {
            let neighbour = &views[n];
            let (nw, nh) = (neighbour.camera.width_px as usize, neighbour.camera.height_px as usize);
            let homography = a + b * m.transpose();
            // Along a row in single precision (a row's start in double): the
            // warp's cost is per pixel, and f32 keeps the sample position
            // within 10⁻⁴ px on images of a few thousand pixels.
            let step: Vector3<f32> = homography.column(0).into_owned().cast();
            let m_x = m.x as f32;
            for y in 0..h {
                let pixel = Vector3::new(x0 as f64 + 0.5, (y0 + y) as f64 + 0.5, 1.0);
                let row_start: Vector3<f32> = (homography * pixel).cast();
                let row_inverse_depth = m.dot(&pixel) as f32;
                for x in 0..w {
                    let q = row_start + step * x as f32;
                    let index = y * w + x;
                    // In front of the reference (m · x > 0) and of the neighbour.
                    let (sx, sy) = if q.z > 1e-9 && row_inverse_depth + m_x * x as f32 > 0.0 {
                        let inverse_z = 1.0 / q.z;
                        (q.x * inverse_z - 0.5, q.y * inverse_z - 0.5)
                    } else {
                        (-1e9, -1e9)
                    };
                    inside[index] = window_inside(sx, sy, nw, nh, margin);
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
                    ncc_from_sums(sum_j[index], sum_jj[index], sum_ij[index], mean_i[index], std_i[index], window)
                        .unwrap_or(f32::NEG_INFINITY)
                };
            }
        }
        for (index, slot) in current.iter_mut().enumerate() {
            *slot = mean_of_best(scores.iter().map(|s| s[index]), &mut top);
        }
        for index in 0..pixels {
            let v = current[index];
            if v > best[index] {
                (best[index], best_k[index], before[index]) = (v, k, previous[index]);
            } else if best_k[index] + 1 == k {
                after[index] = v;
            }
        }
        std::mem::swap(&mut previous, &mut current);
    }

    // Per pixel, the best plane (`m`, inverse depth m · x) and its score.
    let mut planes: Vec<Option<Vector3<f64>>> = vec![None; pixels];
    let mut best_scores = vec![f32::NEG_INFINITY; pixels];
    for index in 0..pixels {
        let (best_k, best, before, after) = (best_k[index], best[index], before[index], after[index]);
        // A best plane at the end of its family's range is where the
        // surface left the range, not where it is.
        let (family, step_k) = (&families[sweep[best_k].0], sweep[best_k].1);
        if !best.is_finite() || step_k == 0 || step_k + 1 == family.planes() {
            continue;
        }
        let shift = if before.is_finite() && after.is_finite() {
            let curvature = before - 2.0 * best + after;
            if curvature < 0.0 { (0.5 * (before - after) / curvature).clamp(-0.5, 0.5) } else { 0.0 }
        } else {
            0.0
        };
        planes[index] = Some(family.plane(step_k as f64 + f64::from(shift)));
        best_scores[index] = best;
    }
    if params.refine_passes > 0 {
        let reference = slant::Reference { view: reference, x0, y0, width: w, height: h, std: &std_i };
        let warps: Vec<slant::Warp> =
            neighbours.iter().zip(&warps).map(|(&n, (a, b))| slant::Warp { view: &views[n], a: *a, b: *b }).collect();
        slant::refine(&reference, &warps, params, &mut planes, &mut best_scores);
    }
    for index in 0..pixels {
        let (Some(m), best) = (planes[index], best_scores[index]) else { continue };
        if best < params.min_score {
            continue;
        }
        let (x, y) = (x0 + index % w, y0 + index / w);
        let pixel = Vector3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
        let inverse_depth = m.dot(&pixel);
        if inverse_depth <= 0.0 {
            continue;
        }
        let depth = 1.0 / inverse_depth;
        let world = reference.camera_from_world.inverse()
            * Point3::from(reference.camera.ray(x as f64 + 0.5, y as f64 + 0.5) * depth);
        if bounds.contains(&world) {
            depth_map.depth_m[y * full_w + x] = depth as f32;
            depth_map.score[y * full_w + x] = best;
        }
    }
    depth_map
}

/// Views that look down by less than this (the horizontal rings) sweep no
/// ground-parallel planes: they see a horizontal surface at a grazing
/// angle, if at all, where those planes add little and cost as much as
/// anywhere.
pub const GROUND_SWEEP_MIN_PITCH_DEG: f64 = 20.0;

/// One family of sweep planes in a reference view: plane `t` (0 to
/// `planes − 1`, fractional between planes) has inverse depth `m(t) · x`
/// at pixel `x = (u, v, 1)`.
enum SweepFamily {
    /// Planes facing the camera, evenly in inverse depth from `near` to `far`.
    FrontoParallel { inverse_near: f64, inverse_far: f64, planes: usize },
    /// Planes parallel to the ground (world z = const), evenly in height:
    /// `normal` is the world's up in the camera frame, premultiplied by K⁻ᵀ.
    Ground { normal: Vector3<f64>, camera_z_m: f64, bottom_m: f64, top_m: f64, planes: usize },
}

impl SweepFamily {
    /// How many planes.
    fn planes(&self) -> usize {
        match *self {
            SweepFamily::FrontoParallel { planes, .. } | SweepFamily::Ground { planes, .. } => planes,
        }
    }

    /// The plane's `m(t)`.
    fn plane(&self, t: f64) -> Vector3<f64> {
        match *self {
            SweepFamily::FrontoParallel { inverse_near, inverse_far, planes } => {
                Vector3::new(0.0, 0.0, inverse_near + (inverse_far - inverse_near) * t / (planes - 1) as f64)
            }
            SweepFamily::Ground { normal, camera_z_m, bottom_m, top_m, planes } => {
                // World height h: the camera-frame plane is upᵀ X = h − C_z.
                let height_m = bottom_m + (top_m - bottom_m) * t / (planes - 1) as f64;
                normal / (height_m - camera_z_m)
            }
        }
    }
}

/// The sweep families of `reference` over `bounds`: fronto-parallel planes
/// always (`near` to `far`), and ground-parallel planes through the
/// volume's height (`ground_planes` of them, at least 3) when the view
/// looks down enough.
/// Man-made structures are mostly horizontal and vertical faces; a
/// fronto-parallel window on a seat or a roof seen at 45° matches a
/// sheared patch, and the sweep along the surface itself does not (the
/// multiple sweeping directions of Gallup et al., CVPR 2007).
fn sweep_families(
    reference: &View,
    bounds: &Bounds,
    (near, far): (f64, f64),
    planes: usize,
    ground_planes: usize,
    k_r_inv: &Matrix3<f64>,
) -> Vec<SweepFamily> {
    let mut families = vec![SweepFamily::FrontoParallel { inverse_near: 1.0 / near, inverse_far: 1.0 / far, planes }];
    let pitch_down_deg = (-reference.forward().z).clamp(-1.0, 1.0).asin().to_degrees();
    let camera_z_m = reference.centre().z;
    // Only planes below the camera (a tall structure's upper part, level
    // with or above it, is seen from the side); the plane through the
    // camera itself is degenerate.
    let top_m = bounds.max.z.min(camera_z_m - 0.05 * (camera_z_m - bounds.min.z));
    if ground_planes >= 3 && pitch_down_deg >= GROUND_SWEEP_MIN_PITCH_DEG && top_m > bounds.min.z {
        let up_in_camera = reference.camera_from_world.rotation * Vector3::z();
        families.push(SweepFamily::Ground {
            normal: k_r_inv.transpose() * up_in_camera,
            camera_z_m,
            bottom_m: bounds.min.z,
            top_m,
            planes: ground_planes,
        });
    }
    families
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

    fn camera() -> crate::reconstruct::input::Pinhole {
        crate::reconstruct::input::Pinhole {
            width_px: 320,
            height_px: 240,
            fx_px: 240.0,
            fy_px: 240.0,
            cx_px: 160.0,
            cy_px: 120.0,
        }
    }

    fn volume() -> Bounds {
        Bounds { min: Point3::new(-0.5, -0.5, 0.0), max: Point3::new(0.5, 0.5, 1.0) }
    }

    #[test]
    fn a_view_looking_down_sweeps_ground_planes_whose_depths_lie_on_their_heights() {
        let view = View::looking_at(Vector3::new(3.0, 0.0, 3.5), Vector3::new(0.0, 0.0, 0.5), camera());
        let k_inv = view.camera.matrix().try_inverse().unwrap();
        let families = sweep_families(&view, &volume(), (2.0, 6.0), 11, 11, &k_inv);
        assert_eq!(families.len(), 2);
        let world_from_camera = view.camera_from_world.inverse();
        for (t, height_m) in [(0.0, 0.0), (5.0, 0.5), (10.0, 1.0)] {
            let m = families[1].plane(t);
            for (u, v) in [(10.5, 200.5), (160.5, 120.5), (300.5, 30.5)] {
                let inverse_depth = m.dot(&Vector3::new(u, v, 1.0));
                assert!(inverse_depth > 0.0, "pixel ({u}, {v}) looks down at the plane");
                let world = world_from_camera * Point3::from(view.camera.ray(u, v) / inverse_depth);
                assert!((world.z - height_m).abs() < 1e-9, "plane {t} at pixel ({u}, {v}): z {}", world.z);
            }
        }
        // The fronto-parallel family runs from near to far in inverse depth.
        let m_near = families[0].plane(0.0);
        let m_far = families[0].plane(10.0);
        assert!((m_near.dot(&Vector3::new(7.0, 9.0, 1.0)) - 0.5).abs() < 1e-12);
        assert!((m_far.dot(&Vector3::new(7.0, 9.0, 1.0)) - 1.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn a_view_from_the_side_or_with_the_ground_sweep_off_sweeps_only_fronto_parallel_planes() {
        let k_inv = camera().matrix().try_inverse().unwrap();
        let side = View::looking_at(Vector3::new(3.0, 0.0, 0.9), Vector3::new(0.0, 0.0, 0.5), camera());
        assert_eq!(sweep_families(&side, &volume(), (2.0, 4.0), 11, 11, &k_inv).len(), 1);
        let above = View::looking_at(Vector3::new(3.0, 0.0, 3.5), Vector3::new(0.0, 0.0, 0.5), camera());
        assert_eq!(sweep_families(&above, &volume(), (2.0, 6.0), 11, 0, &k_inv).len(), 1);
    }

    #[test]
    fn a_view_looking_down_from_below_the_top_of_a_tall_volume_sweeps_ground_planes_only_below_itself() {
        let tall = Bounds { min: Point3::new(-0.5, -0.5, 0.0), max: Point3::new(0.5, 0.5, 10.0) };
        let view = View::looking_at(Vector3::new(3.0, 0.0, 4.0), Vector3::new(0.0, 0.0, 0.0), camera());
        let k_inv = view.camera.matrix().try_inverse().unwrap();
        let families = sweep_families(&view, &tall, (1.0, 8.0), 11, 11, &k_inv);
        let SweepFamily::Ground { top_m, .. } = families[1] else { panic!("no ground planes") };
        assert!((top_m - 3.8).abs() < 1e-9, "top {top_m}");
    }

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
