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
//! spread a good plane along a face). The cost is the sweep's own, the
//! mean NCC of the best neighbours over the window, so a plane is only
//! replaced by one the images agree with better. Pixels the sweep left
//! without a plane stay so.
//!
//! Shifting a pixel's own plane by ±0.2 % in depth as well (a fifth of a
//! sweep step) moved the benchmark's accuracy by 0.005 % (dog 0.247 →
//! 0.242 % at a texture floor of 0.003) for 40 % more of the refinement's
//! time, so it is not tried.

use nalgebra::{Matrix3, Vector3};

use super::input::View;
use super::mvs::{MvsParams, bilinear, mean_of_best, ncc_from_sums};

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
    /// The window mean of the reference's luminance, per crop pixel.
    pub mean: &'a [f32],
    /// The window standard deviation, per crop pixel.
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
                for &m in &candidates {
                    // Propagation copies planes: a neighbour's is often the
                    // pixel's own, already scored.
                    if planes[index] == Some(m) {
                        continue;
                    }
                    let score = plane_score(reference, warps, params, x, y, &m);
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

/// The sweep's cost for plane `m` at crop pixel `(x, y)`: the mean NCC of
/// the best `best_of` neighbours over the window, `-∞` where fewer than
/// that see the whole window.
fn plane_score(reference: &Reference, warps: &[Warp], params: &MvsParams, x: usize, y: usize, m: &Vector3<f64>) -> f32 {
    let r = params.window_radius as isize;
    let (w, h) = (reference.width as isize, reference.height as isize);
    let index = y * reference.width + x;
    let (fx, fy) = (reference.x0 + x, reference.y0 + y);
    let centre = Vector3::new(fx as f64 + 0.5, fy as f64 + 0.5, 1.0);
    if m.dot(&centre) <= 0.0 {
        return f32::NEG_INFINITY;
    }
    let full_w = reference.view.camera.width_px as usize;
    let window = params.window_px().pow(2) as f32;
    let margin = params.window_px() as f32;
    let (mean_i, std_i) = (reference.mean[index], reference.std[index]);
    let mut ncc = Vec::with_capacity(warps.len());
    for warp in warps {
        let neighbour = warp.view;
        let (nw, nh) = (neighbour.camera.width_px as usize, neighbour.camera.height_px as usize);
        let homography = warp.a + warp.b * m.transpose();
        let q = homography * centre;
        if q.z <= 1e-9 {
            continue;
        }
        let (cx, cy) = ((q.x / q.z - 0.5) as f32, (q.y / q.z - 0.5) as f32);
        if !(cx >= margin && cy >= margin && cx <= nw as f32 - 1.0 - margin && cy <= nh as f32 - 1.0 - margin) {
            continue;
        }
        let (mut sum_j, mut sum_jj, mut sum_ij) = (0.0f32, 0.0f32, 0.0f32);
        let step = homography.column(0).into_owned();
        for dy in -r..=r {
            // Edges clamped, as the sweep's box sums are.
            let wy = (y as isize + dy).clamp(0, h - 1) as usize;
            let row = homography * Vector3::new(reference.x0 as f64 + 0.5, (reference.y0 + wy) as f64 + 0.5, 1.0);
            let reference_row = &reference.view.gray[(reference.y0 + wy) * full_w + reference.x0..];
            for dx in -r..=r {
                let wx = (x as isize + dx).clamp(0, w - 1) as usize;
                let q = row + step * wx as f64;
                let value = if q.z > 1e-9 {
                    bilinear(&neighbour.gray, nw, nh, (q.x / q.z - 0.5) as f32, (q.y / q.z - 0.5) as f32).unwrap_or(0.0)
                } else {
                    0.0
                };
                let i = reference_row[wx];
                sum_j += value;
                sum_jj += value * value;
                sum_ij += value * i;
            }
        }
        ncc.extend(ncc_from_sums(sum_j, sum_jj, sum_ij, mean_i, std_i, window));
    }
    let mut top = vec![f32::NEG_INFINITY; params.best_of.clamp(1, warps.len().max(1))];
    mean_of_best(ncc.into_iter(), &mut top)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};

    use super::super::bounds::Bounds;
    use super::super::input::{Pinhole, View};
    use super::super::mvs::{MvsParams, depth_map};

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
}
