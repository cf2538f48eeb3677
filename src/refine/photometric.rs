//! Keypoints moved onto one physical point per track by aligning image
//! patches: each track's observations are aligned to the patch around its
//! reference observation (the view whose direction to the point is
//! nearest the track's mean, so the least change of viewpoint to every
//! other) by inverse compositional Lucas–Kanade over an affine warp
//! (Baker & Matthews, "Lucas-Kanade 20 Years On"), with both patches
//! normalised to zero mean and unit variance so exposure and gain
//! differences between frames do not bias it.
//!
//! Why: FAST corners are detected in each frame on its own, and on texture
//! that is not a true corner (noise, blobs) where the corner lands depends
//! on the view, so the observations of one track scatter by about half a
//! pixel around the point they share. The bundle adjustment can only
//! average that scatter; it cannot remove it. Aligned to one reference
//! patch, every observation refers to the same surface point, which is
//! what Pixel-Perfect SfM (Lindenberger et al. 2021) does with learned
//! features and what KLT trackers do frame to frame.
//!
//! The warp starts from the one a plane through the point, facing the
//! reference camera, would give (so scale and roll between the views are
//! already right); the alignment then refines its six parameters. An
//! observation whose alignment does not converge, moves farther than
//! [`AlignParams::max_shift_px`] or ends with a poor correlation keeps its
//! keypoint as detected.

use nalgebra::{Isometry3, Matrix2, Matrix6, Point2, Point3, Vector2, Vector3, Vector6};
use rayon::prelude::*;

use super::tracks::Observation;
use crate::reconstruct::input::View;
use crate::reconstruct::mvs::bilinear;

/// How patches are aligned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignParams {
    /// Half the side of the square patch, pixels (the patch is
    /// `2 r + 1` samples on a side).
    pub radius_px: i32,
    /// Gauss–Newton iterations at most.
    pub max_iterations: usize,
    /// An observation is moved at most this far from its keypoint.
    pub max_shift_px: f64,
    /// Least zero-mean normalised cross-correlation of the aligned patches.
    pub min_correlation: f64,
}

impl Default for AlignParams {
    fn default() -> Self {
        AlignParams { radius_px: 7, max_iterations: 20, max_shift_px: 2.0, min_correlation: 0.8 }
    }
}

/// How many observations were moved, and by how much.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct AlignSummary {
    /// Observations aligned to their track's reference.
    pub aligned: usize,
    /// Observations left as detected (the references among them).
    pub kept: usize,
    /// Median distance an aligned observation moved, pixels.
    pub median_shift_px: f64,
}

/// Aligns every track's observations to its reference patch, in place.
/// `camera_from_world` and each track's point choose the reference and
/// the starting warp, so they must be consistent (after a first
/// adjustment); the keypoints themselves are what is refined.
pub fn align_tracks(
    tracks: &mut [(Vec<Observation>, Point3<f64>)],
    views: &[View],
    camera_from_world: &[Isometry3<f64>],
    params: &AlignParams,
) -> AlignSummary {
    let shifts: Vec<Vec<Option<f64>>> = tracks
        .par_iter_mut()
        .map(|(observations, point)| align_track(observations, point, views, camera_from_world, params))
        .collect();
    let mut moved: Vec<f64> = shifts.iter().flatten().flatten().copied().collect();
    let kept = shifts.iter().flatten().filter(|s| s.is_none()).count();
    moved.sort_by(f64::total_cmp);
    AlignSummary {
        aligned: moved.len(),
        kept,
        median_shift_px: if moved.is_empty() { 0.0 } else { super::percentile(&moved, 0.5) },
    }
}

/// One track; per observation, how far it moved (`None`: left as it was).
fn align_track(
    observations: &mut [Observation],
    point: &Point3<f64>,
    views: &[View],
    camera_from_world: &[Isometry3<f64>],
    params: &AlignParams,
) -> Vec<Option<f64>> {
    let depth = |o: &Observation| (camera_from_world[o.frame] * point).z;
    let Some(reference) = reference_observation(observations, point, camera_from_world) else {
        return vec![None; observations.len()];
    };
    let r = observations[reference];
    let Some(template) = Template::new(&views[r.frame], r.pixel, params.radius_px) else {
        return vec![None; observations.len()];
    };
    let mut shifts = vec![None; observations.len()];
    for (k, o) in observations.iter_mut().enumerate() {
        if k == reference {
            continue;
        }
        let Some(warp) = plane_warp(
            &views[r.frame],
            &camera_from_world[r.frame],
            r.pixel,
            depth(&r),
            &views[o.frame],
            &camera_from_world[o.frame],
        ) else {
            continue;
        };
        let Some(aligned) = template.align(&views[o.frame], o.pixel, warp, params) else { continue };
        let shift = aligned - o.pixel;
        let camera = &views[o.frame].camera;
        o.ray += Vector2::new(shift.x / camera.fx_px, shift.y / camera.fy_px);
        o.pixel = aligned;
        shifts[k] = Some(shift.norm());
    }
    shifts
}

/// The observation a track's others are aligned to: the view whose
/// direction to the point is nearest the track's mean direction, among
/// those that see the point in front; `None` when none does.
pub(super) fn reference_observation(
    observations: &[Observation],
    point: &Point3<f64>,
    camera_from_world: &[Isometry3<f64>],
) -> Option<usize> {
    // Each view's direction to the point, once.
    let directions: Vec<Vector3<f64>> = observations
        .iter()
        .map(|o| (camera_from_world[o.frame].inverse().translation.vector - point.coords).normalize())
        .collect();
    let mean: Vector3<f64> = directions.iter().sum();
    (0..observations.len())
        .filter(|&k| (camera_from_world[observations[k].frame] * point).z > 0.0)
        .max_by(|&a, &b| directions[a].dot(&mean).total_cmp(&directions[b].dot(&mean)))
}

/// The linear part of the map from reference pixels to `other` pixels
/// near `pixel`, for the plane through its point (at `depth_m` along the
/// reference camera's axis) that faces the reference camera.
pub(super) fn plane_warp(
    reference: &View,
    reference_from_world: &Isometry3<f64>,
    pixel: Point2<f64>,
    depth_m: f64,
    other: &View,
    other_from_world: &Isometry3<f64>,
) -> Option<Matrix2<f64>> {
    let other_from_reference = other_from_world * reference_from_world.inverse();
    let project = |p: Point2<f64>| -> Option<Point2<f64>> {
        let in_other = other_from_reference * Point3::from(reference.camera.ray(p.x, p.y) * depth_m);
        (in_other.z > 0.0).then(|| other.camera.project(&in_other.coords))
    };
    let centre = project(pixel)?;
    let along_x = project(pixel + Vector2::x())? - centre;
    let along_y = project(pixel + Vector2::y())? - centre;
    Some(Matrix2::from_columns(&[along_x, along_y]))
}

/// The reference patch, normalised, with its steepest-descent images and
/// the inverse of its Gauss–Newton Hessian (inverse compositional: both
/// are computed once per track).
pub(super) struct Template {
    offsets: Vec<Vector2<f64>>,
    values: Vec<f64>,
    steepest: Vec<Vector6<f64>>,
    hessian_inverse: Matrix6<f64>,
}

impl Template {
    pub(super) fn new(view: &View, pixel: Point2<f64>, radius_px: i32) -> Option<Template> {
        let offsets: Vec<Vector2<f64>> = (-radius_px..=radius_px)
            .flat_map(|dy| (-radius_px..=radius_px).map(move |dx| Vector2::new(f64::from(dx), f64::from(dy))))
            .collect();
        let sample = |p: Point2<f64>| sample(view, p);
        let mut values = Vec::with_capacity(offsets.len());
        let mut gradients = Vec::with_capacity(offsets.len());
        for u in &offsets {
            let p = pixel + u;
            values.push(sample(p)?);
            let gx = 0.5 * (sample(p + Vector2::x())? - sample(p - Vector2::x())?);
            let gy = 0.5 * (sample(p + Vector2::y())? - sample(p - Vector2::y())?);
            gradients.push(Vector2::new(gx, gy));
        }
        let (mean, spread) = mean_and_spread(&values)?;
        values.iter_mut().for_each(|v| *v = (*v - mean) / spread);
        // Parameters: the affine part (a11, a12, a21, a22) then the shift.
        let steepest: Vec<Vector6<f64>> = offsets
            .iter()
            .zip(&gradients)
            .map(|(u, g)| {
                let g = g / spread;
                Vector6::new(g.x * u.x, g.x * u.y, g.y * u.x, g.y * u.y, g.x, g.y)
            })
            .collect();
        let hessian: Matrix6<f64> = steepest.iter().map(|s| s * s.transpose()).sum();
        let hessian_inverse = hessian.try_inverse()?;
        Some(Template { offsets, values, steepest, hessian_inverse })
    }

    /// Where the template's centre lies in `view`, from `start` and the
    /// warp's linear part `linear`; `None` when the alignment fails.
    pub(super) fn align(
        &self,
        view: &View,
        start: Point2<f64>,
        mut linear: Matrix2<f64>,
        params: &AlignParams,
    ) -> Option<Point2<f64>> {
        let mut centre = start;
        let mut warped = vec![0.0; self.offsets.len()];
        for _ in 0..params.max_iterations {
            for (w, u) in warped.iter_mut().zip(&self.offsets) {
                *w = sample(view, centre + linear * u)?;
            }
            let (mean, spread) = mean_and_spread(&warped)?;
            let gradient: Vector6<f64> = self
                .steepest
                .iter()
                .zip(warped.iter().zip(&self.values))
                .map(|(s, (w, t))| s * ((w - mean) / spread - t))
                .sum();
            let step = self.hessian_inverse * gradient;
            // W ← W ∘ W(step)⁻¹: A' = A (I + D)⁻¹, c' = c − A' t.
            let step_linear = Matrix2::new(1.0 + step[0], step[1], step[2], 1.0 + step[3]);
            let step_inverse = step_linear.try_inverse()?;
            linear *= step_inverse;
            let moved = linear * Vector2::new(step[4], step[5]);
            centre -= moved;
            if (centre - start).norm() > params.max_shift_px || linear.determinant() <= 0.0 {
                return None;
            }
            if moved.norm() < 1e-3 {
                return (self.correlation(view, centre, &linear)? >= params.min_correlation).then_some(centre);
            }
        }
        None
    }

    /// Zero-mean normalised cross-correlation of the template with `view`
    /// under the warp.
    fn correlation(&self, view: &View, centre: Point2<f64>, linear: &Matrix2<f64>) -> Option<f64> {
        let warped: Vec<f64> = self.offsets.iter().map(|u| sample(view, centre + linear * u)).collect::<Option<_>>()?;
        let (mean, spread) = mean_and_spread(&warped)?;
        let n = self.values.len() as f64;
        Some(warped.iter().zip(&self.values).map(|(w, t)| (w - mean) / spread * t).sum::<f64>() / n)
    }
}

/// Luminance at a continuous pixel position (pixel centres at +½).
fn sample(view: &View, p: Point2<f64>) -> Option<f64> {
    let (w, h) = (view.camera.width_px as usize, view.camera.height_px as usize);
    bilinear(&view.gray, w, h, (p.x - 0.5) as f32, (p.y - 0.5) as f32).map(f64::from)
}

/// Mean and standard deviation; `None` for a flat patch.
fn mean_and_spread(values: &[f64]) -> Option<(f64, f64)> {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (variance > 1e-8).then(|| (mean, variance.sqrt()))
}

/// Views of a textured plane, for the tests here and in the completion's.
#[cfg(test)]
pub(super) mod test_views {
    use nalgebra::{Isometry3, Translation3};

    use crate::reconstruct::input::{Pinhole, View};

    /// A smooth texture (a few sinusoids, in texture units).
    pub fn texture(x: f64, y: f64) -> f64 {
        0.5 + 0.2 * (0.45 * x + 0.15 * y).sin() + 0.15 * (0.2 * x - 0.55 * y).cos() + 0.1 * (0.85 * x + 0.4 * y).sin()
    }

    pub fn camera() -> Pinhole {
        Pinhole { width_px: 120, height_px: 90, fx_px: 100.0, fy_px: 100.0, cx_px: 60.0, cy_px: 45.0 }
    }

    /// A view whose pixel centre `(x, y)` shows `texture(image_to_texture(x, y))`.
    pub fn view(camera_from_world: Isometry3<f64>, image_to_texture: impl Fn(f64, f64) -> (f64, f64)) -> View {
        let camera = camera();
        let gray = (0..camera.height_px)
            .flat_map(|y| (0..camera.width_px).map(move |x| (f64::from(x) + 0.5, f64::from(y) + 0.5)))
            .map(|(x, y)| {
                let (tx, ty) = image_to_texture(x, y);
                texture(tx, ty) as f32
            })
            .collect();
        let pixels = (camera.width_px * camera.height_px) as usize;
        View { file_path: String::new(), frame_index: 0, camera, camera_from_world, gray, rgb: vec![[0; 3]; pixels] }
    }

    /// A camera at `world_from_camera` looking at the plane z = 2 m, which
    /// carries the texture at 40 texture units per metre.
    pub fn view_of_plane_from(world_from_camera: Isometry3<f64>) -> View {
        view(world_from_camera.inverse(), |u, v| {
            let direction = world_from_camera.rotation * camera().ray(u, v);
            let origin = world_from_camera.translation.vector;
            let on_plane = origin + direction * ((2.0 - origin.z) / direction.z);
            (40.0 * on_plane.x, 40.0 * on_plane.y)
        })
    }

    /// A camera at `x_m` along the world x axis, looking down +z at the plane.
    pub fn view_of_plane(x_m: f64) -> View {
        view_of_plane_from(Isometry3::from(Translation3::new(x_m, 0.0, 0.0)))
    }
}

#[cfg(test)]
mod tests {
    use super::test_views::{camera, view, view_of_plane};
    use super::*;

    fn observation(view: &View, frame: usize, pixel: Point2<f64>) -> Observation {
        Observation { frame, ray: Point2::from(view.camera.ray(pixel.x, pixel.y).xy()), pixel }
    }

    #[test]
    fn a_patch_is_found_to_a_hundredth_of_a_pixel_under_a_shift_a_scale_and_a_rotation() {
        let reference = view(Isometry3::identity(), |x, y| (x, y));
        // The other view sees the texture scaled by 1.15, turned by 10° and shifted.
        let (angle, scale, shift) = (10f64.to_radians(), 1.15, Vector2::new(3.3, -2.6));
        let other_from_reference = Matrix2::new(angle.cos(), -angle.sin(), angle.sin(), angle.cos()) * scale;
        let reference_from_other = other_from_reference.try_inverse().unwrap();
        let other = view(Isometry3::identity(), |x, y| {
            let t = reference_from_other * (Vector2::new(x, y) - shift);
            (t.x, t.y)
        });
        let pixel = Point2::new(50.2, 47.7);
        let truth = Point2::from(other_from_reference * pixel.coords + shift);
        let template = Template::new(&reference, pixel, 7).unwrap();
        // Started 0.8 px away, from a warp 5 % too large and 3° stretched.
        let start_warp = Matrix2::new(3f64.to_radians().cos(), 0.0, 0.0, 1.0) * other_from_reference * 1.05;
        let found =
            template.align(&other, truth + Vector2::new(0.6, -0.5), start_warp, &AlignParams::default()).unwrap();
        assert!((found - truth).norm() < 0.01, "found {found} against {truth}");
    }

    #[test]
    fn a_tracks_keypoints_detected_off_the_point_are_moved_onto_it_in_every_view() {
        let xs_m = [-0.3, 0.0, 0.3];
        let views: Vec<View> = xs_m.iter().map(|&x| view_of_plane(x)).collect();
        let poses: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_world).collect();
        let point = Point3::new(0.05, -0.02, 2.0);
        let truth: Vec<Point2<f64>> = poses.iter().map(|p| camera().project(&(p * point).coords)).collect();
        // The middle view is the reference: its keypoint defines the point.
        let errors = [Vector2::new(0.45, -0.3), Vector2::zeros(), Vector2::new(-0.35, 0.4)];
        let observations: Vec<Observation> = (0..3).map(|k| observation(&views[k], k, truth[k] + errors[k])).collect();
        let mut tracks = vec![(observations, point)];
        let summary = align_tracks(&mut tracks, &views, &poses, &AlignParams::default());
        assert_eq!((summary.aligned, summary.kept), (2, 1), "{summary:?}");
        for (o, t) in tracks[0].0.iter().zip(&truth) {
            assert!((o.pixel - t).norm() < 0.02, "frame {}: {} against {t}", o.frame, o.pixel);
            let ray = views[o.frame].camera.ray(o.pixel.x, o.pixel.y).xy();
            assert!((o.ray.coords - ray).norm() < 1e-12, "the ray follows the pixel");
        }
    }

    #[test]
    fn an_observation_whose_patch_shows_something_else_is_left_as_detected() {
        let mut views: Vec<View> = [-0.3, 0.0, 0.3].iter().map(|&x| view_of_plane(x)).collect();
        // The third view sees another texture (an occluder in front, a wrong match).
        views[2] = view(views[2].camera_from_world, |u, v| (0.7 * v + 13.0, -0.9 * u + 5.0));
        let poses: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_world).collect();
        let point = Point3::new(0.05, -0.02, 2.0);
        let detected: Vec<Point2<f64>> = poses.iter().map(|p| camera().project(&(p * point).coords)).collect();
        let observations: Vec<Observation> = (0..3).map(|k| observation(&views[k], k, detected[k])).collect();
        let mut tracks = vec![(observations, point)];
        let summary = align_tracks(&mut tracks, &views, &poses, &AlignParams::default());
        assert_eq!(summary.kept, 2, "the reference and the mismatch: {summary:?}");
        assert_eq!(tracks[0].0[2].pixel, detected[2]);
    }
}
