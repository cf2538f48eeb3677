//! Slanted-plane refinement of a swept depth map: PatchMatch stereo's
//! propagation and refinement (Bleyer et al., BMVC 2011; as COLMAP and
//! ACMM run it), seeded by the plane sweep instead of at random.
//!
//! The sweep tries only planes facing the camera (and, looking down,
//! planes parallel to the ground), so on a face seen obliquely its window
//! matches a sheared patch and the depth it settles on is off by a plane
//! or two: on the simulator's dog at 320 × 240, about half of the pixels
//! on faces slanted 45–70° from the ray were more than 0.5 % off, against
//! a third of those facing the camera. Here every pixel carries a plane of
//! its own (depth and normal, as `m` with inverse depth `m · x` at pixel
//! `x`) and, in raster passes that alternate direction, tries two kinds of
//! others: the plane fitted to its neighbourhood's depths (which carries
//! the face's slant) and its already-visited neighbours' planes (which
//! spread a good plane along a face). The cost is the sweep's, the mean
//! NCC of the best neighbours over the window, but edge-aware: each window
//! pixel weighs by how like the centre's its luminance is ([`Support`]), so
//! at a depth edge the window matches the side its centre is on instead of
//! fattening the nearer surface across the edge. A plane is only replaced
//! by one the images agree with better. Pixels the sweep left without a
//! plane stay so.
//!
//! Shifting a pixel's own plane by ±0.2 % in depth as well (a fifth of a
//! sweep step) moved the benchmark's accuracy by 0.005 % (dog 0.247 →
//! 0.242 % at a texture floor of 0.003) for 40 % more of the refinement's
//! time, so it is not tried.

use nalgebra::{Matrix3, Vector3};

use super::input::View;
use super::mvs::{MvsParams, bilinear, mean_of_best, ncc_from_sums, window_inside};

/// One neighbour's plane-homography terms: `H(m) = a + b mᵀ` maps a
/// reference pixel onto the neighbour for the plane `m`.
pub(crate) struct Warp<'a> {
    /// The neighbour.
    pub view: &'a View,
    /// `K_n R K_r⁻¹`.
    pub a: Matrix3<f64>,
    /// `K_n t`.
    pub b: Vector3<f64>,
}

/// The reference view's part that is matched: a crop of its image with
/// the window statistics the sweep computed.
pub(crate) struct Reference<'a> {
    /// The reference view.
    pub view: &'a View,
    /// The crop's corner and size in the full image, pixels.
    pub x0: usize,
    /// See `x0`.
    pub y0: usize,
    /// See `x0`.
    pub width: usize,
    /// See `x0`.
    pub height: usize,
    /// The plain window's standard deviation of the reference's luminance,
    /// per crop pixel (the texture the sweep saw).
    pub std: &'a [f32],
}

/// The neighbourhood radius of the plane fit, pixels.
const FIT_RADIUS_PX: isize = 3;

/// Refines `planes` (per crop pixel: `Some(m)` with its `scores`, or `None`)
/// in place.
pub(crate) fn refine(
    reference: &Reference,
    warps: &[Warp],
    params: &MvsParams,
    planes: &mut [Option<Vector3<f64>>],
    scores: &mut [f32],
) {
    let (w, h) = (reference.width, reference.height);
    let matcher = Matcher { reference, support: Support::new(reference, params), warps, params };
    let mut scratch = Scratch::new(warps.len(), params.best_of);
    // The sweep scored with a plain window (and before the parabola's
    // sub-plane shift): candidates compete against each pixel's own plane
    // scored as they are.
    for index in 0..w * h {
        if let Some(own) = planes[index] {
            scores[index] = plane_score(&matcher, index % w, index / w, &own, &mut scratch);
        }
    }
    let mut candidates: Vec<Vector3<f64>> = Vec::with_capacity(3);
    for pass in 0..params.refine_passes {
        let forward = pass % 2 == 0;
        for step_y in 0..h {
            let y = if forward { step_y } else { h - 1 - step_y };
            for step_x in 0..w {
                let x = if forward { step_x } else { w - 1 - step_x };
                let index = y * w + x;
                // Only pixels the sweep gave a plane: filling the others by
                // propagation fattened the tower's thin members (the
                // benchmark's accuracy 0.365 % without filling, 0.415 %
                // with; the dog 0.242 / 0.248 %; both at a texture floor of
                // 0.003) and cost half as much again.
                let Some(own) = planes[index] else { continue };
                if reference.std[index] < params.min_texture {
                    continue;
                }
                candidates.clear();
                // The already-visited neighbours in this pass's direction.
                let (back_x, back_y) = if forward {
                    (x.checked_sub(1), y.checked_sub(1))
                } else {
                    ((x + 1 < w).then_some(x + 1), (y + 1 < h).then_some(y + 1))
                };
                if let Some(bx) = back_x {
                    candidates.extend(planes[y * w + bx]);
                }
                if let Some(by) = back_y {
                    candidates.extend(planes[by * w + x]);
                }
                candidates.extend(fitted_plane(reference, planes, x, y, &own));
                for (i, &m) in candidates.iter().enumerate() {
                    // Propagation copies planes: a neighbour's is often the
                    // pixel's own, or the other neighbour's, already scored.
                    if planes[index] == Some(m) || candidates[..i].contains(&m) {
                        continue;
                    }
                    let score = plane_score(&matcher, x, y, &m, &mut scratch);
                    if score > scores[index] {
                        scores[index] = score;
                        planes[index] = Some(m);
                    }
                }
            }
        }
    }
}

/// The plane through the pixel's own depth whose inverse depth best fits
/// its neighbourhood's (least squares in `m · x = 1/z`, over pixels whose
/// depth is within 5 % of its own: the same face, not the one behind).
fn fitted_plane(
    reference: &Reference,
    planes: &[Option<Vector3<f64>>],
    x: usize,
    y: usize,
    own: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let (w, h) = (reference.width, reference.height);
    let pixel =
        |x: usize, y: usize| Vector3::new((reference.x0 + x) as f64 + 0.5, (reference.y0 + y) as f64 + 0.5, 1.0);
    let own_inverse = own.dot(&pixel(x, y));
    let (mut normal, mut rhs, mut count) = (Matrix3::zeros(), Vector3::zeros(), 0usize);
    for dy in -FIT_RADIUS_PX..=FIT_RADIUS_PX {
        for dx in -FIT_RADIUS_PX..=FIT_RADIUS_PX {
            let (nx, ny) = (x as isize + dx, y as isize + dy);
            if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                continue;
            }
            let (nx, ny) = (nx as usize, ny as usize);
            let Some(m) = planes[ny * w + nx] else { continue };
            let p = pixel(nx, ny);
            let inverse = m.dot(&p);
            if (inverse - own_inverse).abs() > 0.05 * own_inverse {
                continue;
            }
            normal += p * p.transpose();
            rhs += p * inverse;
            count += 1;
        }
    }
    if count < 8 {
        return None;
    }
    let fitted = normal.try_inverse()? * rhs;
    // Through the pixel's own depth: only the slant is taken from the fit.
    let at_pixel = fitted.dot(&pixel(x, y));
    (at_pixel > 0.0).then(|| fitted * (own_inverse / at_pixel))
}

/// The support weights of every crop pixel's window and the reference's
/// weighted statistics over it: a window pixel counts by how like the
/// centre it is in luminance and how near (a bilateral weight, as COLMAP's
/// and ACMM's PatchMatch use), so a window straddling a depth edge is
/// matched mostly by the side its centre is on.
struct Support {
    /// Per crop pixel, its window's weights (row-major, `window_px²`),
    /// normalised to sum to 1.
    weights: Vec<f32>,
    /// The weighted mean of the reference's luminance, per crop pixel.
    mean: Vec<f32>,
    /// The weighted standard deviation, per crop pixel.
    std: Vec<f32>,
}

/// The fewest pixels' worth of weight a window keeps: where the centre's
/// side of an edge is narrower (a lattice member 1–3 px wide), the
/// luminance σ is doubled until it has this many, so the window still
/// holds enough to correlate. Kish's effective count `(Σw)² / Σw²`; a plain
/// 5 × 5 window with the spatial weights counts 23. On the tower at
/// 240 × 180 (36 views) σ 0.05 alone kept recall 0.741 against the plain
/// window's 0.899; with 12 at least, 0.838 (accuracy 0.268 against
/// 0.382 %), and at 320 × 240 F 0.991 against 0.988 without it.
const MIN_SUPPORT_PX: f32 = 12.0;

impl Support {
    /// The weights and weighted statistics of every crop pixel's window.
    fn new(reference: &Reference, params: &MvsParams) -> Support {
        let (w, h) = (reference.width, reference.height);
        let r = params.window_radius as isize;
        let window = params.window_px().pow(2);
        let full_w = reference.view.camera.width_px as usize;
        let gray = |x: usize, y: usize| reference.view.gray[(reference.y0 + y) * full_w + reference.x0 + x];
        let spatial = 0.5 / (r.max(1) as f32).powi(2);
        let mut support = Support { weights: vec![0.0; w * h * window], mean: vec![0.0; w * h], std: vec![0.0; w * h] };
        for y in 0..h {
            for x in 0..w {
                let index = y * w + x;
                let centre = gray(x, y);
                let weights = &mut support.weights[index * window..(index + 1) * window];
                let mut sigma = params.support_sigma;
                let (sum_w, sum_i, sum_ii) = loop {
                    let luminance = 0.5 / (sigma * sigma);
                    let (mut sum_w, mut sum_i, mut sum_ii, mut sum_ww) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
                    let mut k = 0;
                    for dy in -r..=r {
                        let wy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                        for dx in -r..=r {
                            let wx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                            let i = gray(wx, wy);
                            let difference = i - centre;
                            let weight = if sigma.is_finite() {
                                (-(((dx * dx + dy * dy) as f32) * spatial) - difference * difference * luminance).exp()
                            } else {
                                1.0
                            };
                            weights[k] = weight;
                            sum_w += weight;
                            sum_ww += weight * weight;
                            sum_i += weight * i;
                            sum_ii += weight * i * i;
                            k += 1;
                        }
                    }
                    // Kish's effective count of the weighted pixels.
                    if !sigma.is_finite() || sum_w * sum_w >= MIN_SUPPORT_PX * sum_ww {
                        break (sum_w, sum_i, sum_ii);
                    }
                    sigma = if sigma > 1.0 { f32::INFINITY } else { 2.0 * sigma };
                };
                weights.iter_mut().for_each(|v| *v /= sum_w);
                let mean = sum_i / sum_w;
                support.mean[index] = mean;
                support.std[index] = (sum_ii / sum_w - mean * mean).max(0.0).sqrt();
            }
        }
        support
    }
}

/// What [`plane_score`] matches with.
struct Matcher<'a> {
    reference: &'a Reference<'a>,
    support: Support,
    warps: &'a [Warp<'a>],
    params: &'a MvsParams,
}

/// Per-call buffers of [`plane_score`], kept across calls.
struct Scratch {
    /// The neighbours' NCC.
    ncc: Vec<f32>,
    /// The best `best_of` of them.
    top: Vec<f32>,
}

impl Scratch {
    fn new(neighbours: usize, best_of: usize) -> Scratch {
        Scratch {
            ncc: Vec::with_capacity(neighbours),
            top: vec![f32::NEG_INFINITY; best_of.clamp(1, neighbours.max(1))],
        }
    }
}

/// The cost of plane `m` at crop pixel `(x, y)`: the mean of the best
/// `best_of` neighbours' support-weighted NCC over the window, `-∞` where
/// fewer than that see the whole window.
fn plane_score(matcher: &Matcher, x: usize, y: usize, m: &Vector3<f64>, scratch: &mut Scratch) -> f32 {
    let Matcher { reference, support, warps, params } = matcher;
    let r = params.window_radius as isize;
    let (w, h) = (reference.width as isize, reference.height as isize);
    let index = y * reference.width + x;
    let (fx, fy) = (reference.x0 + x, reference.y0 + y);
    let centre = Vector3::new(fx as f64 + 0.5, fy as f64 + 0.5, 1.0);
    if m.dot(&centre) <= 0.0 {
        return f32::NEG_INFINITY;
    }
    let full_w = reference.view.camera.width_px as usize;
    let window = params.window_px().pow(2);
    let weights = &support.weights[index * window..(index + 1) * window];
    let margin = params.window_px() as f32;
    let (mean_i, std_i) = (support.mean[index], support.std[index]);
    scratch.ncc.clear();
    for warp in warps.iter() {
        let neighbour = warp.view;
        let (nw, nh) = (neighbour.camera.width_px as usize, neighbour.camera.height_px as usize);
        let homography = warp.a + warp.b * m.transpose();
        let q = homography * centre;
        if q.z <= 1e-9 {
            continue;
        }
        let (cx, cy) = ((q.x / q.z - 0.5) as f32, (q.y / q.z - 0.5) as f32);
        if !window_inside(cx, cy, nw, nh, margin) {
            continue;
        }
        let (mut sum_j, mut sum_jj, mut sum_ij) = (0.0f32, 0.0f32, 0.0f32);
        // Along a row in single precision, as the sweep warps.
        let step: Vector3<f32> = homography.column(0).into_owned().cast();
        let mut k = 0;
        for dy in -r..=r {
            // Edges clamped, as the sweep's box sums are.
            let wy = (y as isize + dy).clamp(0, h - 1) as usize;
            let row: Vector3<f32> =
                (homography * Vector3::new(reference.x0 as f64 + 0.5, (reference.y0 + wy) as f64 + 0.5, 1.0)).cast();
            let reference_row = &reference.view.gray[(reference.y0 + wy) * full_w + reference.x0..];
            for dx in -r..=r {
                let wx = (x as isize + dx).clamp(0, w - 1) as usize;
                let q = row + step * wx as f32;
                let value = if q.z > 1e-9 {
                    let inverse_z = 1.0 / q.z;
                    bilinear(&neighbour.gray, nw, nh, q.x * inverse_z - 0.5, q.y * inverse_z - 0.5).unwrap_or(0.0)
                } else {
                    0.0
                };
                let weighted = weights[k] * value;
                sum_j += weighted;
                sum_jj += weighted * value;
                sum_ij += weighted * reference_row[wx];
                k += 1;
            }
        }
        // The sums are weighted means already (the weights sum to 1).
        scratch.ncc.extend(ncc_from_sums(sum_j, sum_jj, sum_ij, mean_i, std_i, 1.0));
    }
    mean_of_best(scratch.ncc.iter().copied(), &mut scratch.top)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};

    use super::super::bounds::Bounds;
    use super::super::input::{Pinhole, View};
    use super::super::mvs::{MvsParams, depth_map};
    use super::{Reference, Support};

    /// The textured plane the views see: through `POINT` with normal
    /// `normal()`, slanted 55° from the reference view's axis.
    const POINT: Vector3<f64> = Vector3::new(0.0, 0.0, 0.5);

    fn normal() -> Vector3<f64> {
        let slant = 55f64.to_radians();
        Vector3::new(slant.cos(), slant.sin(), 0.0)
    }

    /// Smooth, aperiodic-enough luminance on the plane: a few sines of
    /// incommensurate wavelengths (8–19 cm) in different directions.
    fn texture(p: &Vector3<f64>) -> f32 {
        let waves = [
            (Vector3::new(0.3, -0.2, 1.0), 0.08),
            (Vector3::new(-0.6, 0.5, 0.4), 0.13),
            (Vector3::new(0.7, 0.1, -0.5), 0.19),
        ];
        let sum: f64 = waves
            .iter()
            .map(|(d, wavelength_m)| (d.normalize().dot(p) * std::f64::consts::TAU / wavelength_m).sin())
            .sum();
        (0.5 + 0.12 * sum) as f32
    }

    /// The distance along `direction` from `eye` to the plane, if ahead.
    fn hit(eye: &Vector3<f64>, direction: &Vector3<f64>) -> Option<f64> {
        let t = normal().dot(&(POINT - eye)) / normal().dot(direction);
        (t > 0.0).then_some(t)
    }

    /// A view from azimuth `azimuth_deg` at 3 m from the plane's point,
    /// its image rendered by ray casting (point-sampled at pixel centres).
    fn view(azimuth_deg: f64) -> View {
        let camera = Pinhole { width_px: 320, height_px: 240, fx_px: 240.0, fy_px: 240.0, cx_px: 160.0, cy_px: 120.0 };
        let azimuth = azimuth_deg.to_radians();
        let eye = POINT + 3.0 * Vector3::new(azimuth.cos(), azimuth.sin(), 0.1);
        let mut view = View::looking_at(eye, POINT, camera);
        let world_from_camera = view.world_from_camera_rotation();
        view.gray = (0..240)
            .flat_map(|y| (0..320).map(move |x| (x, y)))
            .map(|(x, y)| {
                let direction = world_from_camera * camera.ray(x as f64 + 0.5, y as f64 + 0.5);
                hit(&eye, &direction).map_or(0.0, |t| texture(&(eye + t * direction)))
            })
            .collect();
        view
    }

    /// Per pixel of view 0 with a depth in both maps and the plane inside
    /// the volume there: the relative depth errors of `map`.
    fn relative_errors(views: &[View], depth_m: &[f32], bounds: &Bounds) -> Vec<f64> {
        let reference = &views[0];
        let (eye, world_from_camera) = (reference.centre(), reference.world_from_camera_rotation());
        let mut errors = Vec::new();
        for y in 0..240 {
            for x in 0..320 {
                let direction = world_from_camera * reference.camera.ray(x as f64 + 0.5, y as f64 + 0.5);
                let (Some(truth_m), depth) = (hit(&eye, &direction), f64::from(depth_m[y * 320 + x])) else { continue };
                if depth > 0.0 && bounds.contains(&Point3::from(eye + truth_m * direction)) {
                    errors.push((depth - truth_m).abs() / truth_m);
                }
            }
        }
        errors
    }

    #[test]
    fn on_a_slanted_face_refinement_brings_the_swept_depths_closer_to_the_face_and_keeps_them() {
        let views: Vec<View> = [0.0, -25.0, -15.0, 15.0, 25.0].into_iter().map(view).collect();
        let bounds = Bounds { min: Point3::new(-0.4, -0.4, 0.1), max: Point3::new(0.4, 0.4, 0.9) };
        let swept_params = MvsParams { ground_planes: 0, refine_passes: 0, ..MvsParams::default() };
        let refined_params = MvsParams { refine_passes: 2, ..swept_params };
        let swept = relative_errors(&views, &depth_map(&views, 0, &bounds, &swept_params).depth_m, &bounds);
        let refined = relative_errors(&views, &depth_map(&views, 0, &bounds, &refined_params).depth_m, &bounds);
        let mean = |e: &[f64]| e.iter().sum::<f64>() / e.len() as f64;
        let within = |e: &[f64], limit: f64| e.iter().filter(|&&v| v < limit).count() as f64 / e.len() as f64;
        println!(
            "swept: {} px, mean error {:.4} %, {:.3} within 0.1 %; refined: {} px, {:.4} %, {:.3}",
            swept.len(),
            100.0 * mean(&swept),
            within(&swept, 0.001),
            refined.len(),
            100.0 * mean(&refined),
            within(&refined, 0.001)
        );
        assert!(swept.len() > 2000, "the sweep found the face: {} px", swept.len());
        assert!(refined.len() >= swept.len(), "{} px refined against {} swept", refined.len(), swept.len());
        // Measured: 0.205 % → 0.024 % mean, 30 % → 99.6 % of the pixels within 0.1 %.
        assert!(mean(&refined) < 0.25 * mean(&swept), "{} against {}", mean(&refined), mean(&swept));
        assert!(within(&refined, 0.001) > 0.9, "{} within 0.1 %", within(&refined, 0.001));
    }

    /// The support of the 40 × 20 crop at image (140, 100), straddling column
    /// 160, of a 320 × 240 reference whose luminance depends on the column only.
    fn support_by_column(luminance: impl Fn(usize) -> f32, params: &MvsParams) -> Support {
        let mut reference = view(0.0);
        reference.gray = (0..240).flat_map(|_| 0..320).map(luminance).collect();
        let std = vec![0.1f32; 40 * 20];
        Support::new(&Reference { view: &reference, x0: 140, y0: 100, width: 40, height: 20, std: &std }, params)
    }

    /// Crop pixel `index`'s window weights.
    fn weights_at<'a>(support: &'a Support, index: usize, params: &MvsParams) -> &'a [f32] {
        let window = params.window_px().pow(2);
        &support.weights[index * window..(index + 1) * window]
    }

    #[test]
    fn a_window_across_a_luminance_step_weighs_the_centres_side_and_a_plain_window_weighs_all_alike() {
        // Left of column 160 dark, right of it bright, each with a faint ramp.
        let luminance = |x: usize| if x < 160 { 0.2 } else { 0.8 } + 1e-4 * x as f32;
        let edge_aware = MvsParams::default();
        let support = support_by_column(luminance, &edge_aware);
        // Crop pixel (19, 10) is image column 159, just left of the step: of
        // its 5 × 5 window, columns 160 and 161 are across it.
        let index = 10 * 40 + 19;
        let weights = weights_at(&support, index, &edge_aware);
        let across: f32 = (0..weights.len()).filter(|k| k % 5 >= 3).map(|k| weights[k]).sum();
        assert!((weights.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(across < 1e-6, "{across} of the weight across the step");
        assert!((support.mean[index] - (0.2 + 1e-4 * 158.5)).abs() < 1e-3, "mean {}", support.mean[index]);

        let plain_params = MvsParams { support_sigma: f32::INFINITY, ..edge_aware };
        let plain = support_by_column(luminance, &plain_params);
        let weights = weights_at(&plain, index, &plain_params);
        assert!(weights.iter().all(|w| (w - 1.0 / 25.0).abs() < 1e-6));
        // Two of the five columns are bright: the plain window's deviation spans the step.
        assert!((plain.std[index] - 0.3 * (0.4f32 * 0.6).sqrt() * 2.0).abs() < 1e-3, "std {}", plain.std[index]);
    }

    #[test]
    fn a_window_on_a_line_one_pixel_wide_widens_its_support_to_the_least_count_and_still_weighs_the_line_most() {
        // Image column 160 bright, the rest dark: a member one pixel wide.
        let params = MvsParams::default();
        let support = support_by_column(|x| if x == 160 { 0.8 } else { 0.2 }, &params);
        let weights = weights_at(&support, 10 * 40 + 20, &params);
        let effective = 1.0 / weights.iter().map(|w| w * w).sum::<f32>();
        assert!(effective >= super::MIN_SUPPORT_PX - 1e-3, "{effective} effective pixels");
        // Row by row, the line's pixel outweighs its dark neighbours.
        for row in 0..5 {
            let line = weights[row * 5 + 2];
            assert!((0..5).filter(|&c| c != 2).all(|c| weights[row * 5 + c] < line), "row {row}: {weights:?}");
        }
    }
}
