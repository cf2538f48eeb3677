//! Track completion: each track's point is looked for, by patch
//! alignment, in the frames that should see it but where matching gave
//! the track no keypoint.
//!
//! Why: a frame's pose is held by its observations, and matching finds a
//! track in a frame only where the detector fired on the point there and
//! the descriptors agreed. Frames that see the scene obliquely or from
//! above (an orbit's top ring) keep a third to a half of the observations
//! of the others, and their attitude is the least certain (about the
//! rotation–translation ambiguity of a narrow view). With the poses
//! consistent after a first adjustment, every track's point projects into
//! those frames to within a pixel; the track's reference patch (the one
//! [`photometric`](super::photometric) aligns its observations to) is
//! then aligned there, from the projection and the warp of a plane facing
//! the reference camera, and an alignment that converges close to the
//! projection with a high correlation adds an observation. This is the
//! track extension of KLT trackers and of direct methods (DSO), applied
//! to the SfM tracks after the matching, as Pixel-Perfect SfM refines its
//! tracks with features rather than keypoints.
//!
//! Only views within [`CompletionParams::max_angle_deg`] of the reference
//! view's direction to the point are tried, so the patch still looks as
//! the reference saw it; an occluded point shows something else there and
//! fails the correlation, and what gets past it the adjustment's robust
//! rounds drop.

use nalgebra::{Isometry3, Point2, Point3};
use rayon::prelude::*;

use super::intrinsics::Correction;
use super::photometric::{AlignParams, Template, plane_warp, reference_observation};
use super::tracks::Observation;
use crate::reconstruct::input::View;

/// Which frames are tried, and what an added observation must meet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompletionParams {
    /// Least angle between a frame's and the reference view's direction
    /// to the point for the frame to be tried, degrees.
    pub max_angle_deg: f64,
    /// An added observation lies at most this far from the point's
    /// projection, pixels.
    pub max_shift_px: f64,
    /// Least zero-mean normalised cross-correlation with the reference
    /// patch (stricter than the alignment's own: no keypoint vouches for
    /// the spot).
    pub min_correlation: f64,
}

impl Default for CompletionParams {
    fn default() -> Self {
        CompletionParams { max_angle_deg: 30.0, max_shift_px: 1.5, min_correlation: 0.9 }
    }
}

/// How many frames were tried and how many observations were added.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct CompletionSummary {
    /// Track–frame pairs where the point projects into the frame within
    /// the angle and an alignment was tried.
    pub tried: usize,
    /// Observations added.
    pub added: usize,
    /// Tracks that gained at least one.
    pub tracks_extended: usize,
}

/// Adds to every track the frames where its reference patch is found at
/// its point's projection. `camera_from_world` and `intrinsics` (the
/// correction to the views' cameras) must be consistent with the tracks'
/// points (after a first adjustment); patches are sampled as
/// [`photometric::align_tracks`](super::photometric::align_tracks) does,
/// with its patch radius and iteration limit.
pub fn complete_tracks(
    tracks: &mut [(Vec<Observation>, Point3<f64>)],
    views: &[View],
    camera_from_world: &[Isometry3<f64>],
    intrinsics: &Correction,
    align: &AlignParams,
    params: &CompletionParams,
) -> CompletionSummary {
    let counts: Vec<(usize, usize)> = tracks
        .par_iter_mut()
        .map(|(observations, point)| {
            complete_track(observations, point, views, camera_from_world, intrinsics, align, params)
        })
        .collect();
    CompletionSummary {
        tried: counts.iter().map(|c| c.0).sum(),
        added: counts.iter().map(|c| c.1).sum(),
        tracks_extended: counts.iter().filter(|c| c.1 > 0).count(),
    }
}

/// One track; (tried, added).
fn complete_track(
    observations: &mut Vec<Observation>,
    point: &Point3<f64>,
    views: &[View],
    camera_from_world: &[Isometry3<f64>],
    intrinsics: &Correction,
    align: &AlignParams,
    params: &CompletionParams,
) -> (usize, usize) {
    let Some(reference) = reference_observation(observations, point, camera_from_world) else { return (0, 0) };
    let r = observations[reference];
    let Some(template) = Template::new(&views[r.frame], r.pixel, align.radius_px) else { return (0, 0) };
    let direction_to =
        |frame: usize| (camera_from_world[frame].inverse().translation.vector - point.coords).normalize();
    let reference_direction = direction_to(r.frame);
    let reference_depth_m = (camera_from_world[r.frame] * point).z;
    let min_cos = params.max_angle_deg.to_radians().cos();
    let accept = AlignParams { max_shift_px: params.max_shift_px, min_correlation: params.min_correlation, ..*align };
    // Samples reach the patch's radius, one more for the gradient, and the
    // shift; a projection nearer the edge than that cannot be aligned.
    let margin_px = f64::from(align.radius_px) + 2.0 + params.max_shift_px;
    let mut present = vec![false; views.len()];
    observations.iter().for_each(|o| present[o.frame] = true);
    let (mut tried, mut added) = (0, 0);
    for (frame, view) in views.iter().enumerate() {
        if present[frame] || direction_to(frame).dot(&reference_direction) < min_cos {
            continue;
        }
        let in_camera = camera_from_world[frame] * point;
        if in_camera.z <= 0.0 {
            continue;
        }
        // The views' cameras are the prior's; the correction maps their
        // normalised coordinates to where the first adjustment found them.
        let corrected = intrinsics.apply(&(in_camera.coords.xy() / in_camera.z));
        let projected = view.camera.project(&corrected.push(1.0));
        let (w, h) = (f64::from(view.camera.width_px), f64::from(view.camera.height_px));
        if projected.x < margin_px
            || projected.y < margin_px
            || projected.x > w - margin_px
            || projected.y > h - margin_px
        {
            continue;
        }
        let Some(warp) = plane_warp(
            &views[r.frame],
            &camera_from_world[r.frame],
            r.pixel,
            reference_depth_m,
            view,
            &camera_from_world[frame],
        ) else {
            continue;
        };
        tried += 1;
        let Some(found) = template.align(view, projected, warp, &accept) else { continue };
        // The ray as the other observations hold it: under the corrected intrinsics.
        let prior_ray = view.camera.ray(found.x, found.y).xy();
        let ray = intrinsics.invert(&prior_ray).unwrap_or(prior_ray);
        observations.push(Observation { frame, ray: Point2::from(ray), pixel: found });
        added += 1;
    }
    (tried, added)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::photometric::test_views::{camera, view, view_of_plane, view_of_plane_from};

    fn observation(view: &View, frame: usize, pixel: Point2<f64>) -> Observation {
        Observation { frame, ray: Point2::from(view.camera.ray(pixel.x, pixel.y).xy()), pixel }
    }

    /// The first three views' observations of `point`, at its true projections.
    fn seen_by_the_first_three(views: &[View], poses: &[Isometry3<f64>], point: &Point3<f64>) -> Vec<Observation> {
        (0..3).map(|k| observation(&views[k], k, camera().project(&(poses[k] * point).coords))).collect()
    }

    /// Completes `tracks` with the default parameters and no intrinsics correction.
    fn complete(
        tracks: &mut [(Vec<Observation>, Point3<f64>)],
        views: &[View],
        poses: &[Isometry3<f64>],
    ) -> CompletionSummary {
        complete_tracks(
            tracks,
            views,
            poses,
            &Correction::default(),
            &AlignParams::default(),
            &CompletionParams::default(),
        )
    }

    #[test]
    fn a_frame_that_sees_the_point_but_has_no_observation_of_it_gains_one_at_the_true_pixel() {
        let xs_m = [-0.3, 0.0, 0.3, 0.15];
        let views: Vec<View> = xs_m.iter().map(|&x| view_of_plane(x)).collect();
        let poses: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_world).collect();
        let point = Point3::new(0.05, -0.02, 2.0);
        let truth: Vec<Point2<f64>> = poses.iter().map(|p| camera().project(&(p * point).coords)).collect();
        let observations: Vec<Observation> = (0..3).map(|k| observation(&views[k], k, truth[k])).collect();
        // The point as the first adjustment left it: 1 cm off, half a pixel here.
        let mut tracks = vec![(observations, point + nalgebra::Vector3::new(0.01, 0.0, 0.0))];
        let summary = complete(&mut tracks, &views, &poses);
        assert_eq!((summary.tried, summary.added, summary.tracks_extended), (1, 1, 1), "{summary:?}");
        let added = tracks[0].0[3];
        assert_eq!(added.frame, 3);
        assert!((added.pixel - truth[3]).norm() < 0.02, "{} against {}", added.pixel, truth[3]);
        let ray = views[3].camera.ray(added.pixel.x, added.pixel.y).xy();
        assert!((added.ray.coords - ray).norm() < 1e-12, "the ray follows the pixel");
    }

    #[test]
    fn the_point_is_looked_for_where_the_corrected_focal_length_projects_it() {
        // The frames were taken at a focal length of 100 px; the prior
        // says 100 / 1.1 px and the first adjustment found the 10 %.
        let mut views: Vec<View> = [-0.3, 0.0, 0.3, 0.15].iter().map(|&x| view_of_plane(x)).collect();
        views.iter_mut().for_each(|v| (v.camera.fx_px, v.camera.fy_px) = (100.0 / 1.1, 100.0 / 1.1));
        let correction = Correction { focal_scale: 0.1, ..Correction::default() };
        let poses: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_world).collect();
        // Off the axis, where the prior's focal length projects it 2 px short.
        let point = Point3::new(0.6, 0.3, 2.0);
        let truth: Vec<Point2<f64>> = poses.iter().map(|p| camera().project(&(p * point).coords)).collect();
        assert!((views[3].camera.project(&(poses[3] * point).coords) - truth[3]).norm() > 2.0);
        let observations: Vec<Observation> = (0..3).map(|k| observation(&views[k], k, truth[k])).collect();
        let mut tracks = vec![(observations, point)];
        let summary = complete_tracks(
            &mut tracks,
            &views,
            &poses,
            &correction,
            &AlignParams::default(),
            &CompletionParams::default(),
        );
        assert_eq!(summary.added, 1, "{summary:?}");
        let added = tracks[0].0[3];
        assert!((added.pixel - truth[3]).norm() < 0.02, "{} against {}", added.pixel, truth[3]);
        let true_ray = camera().ray(truth[3].x, truth[3].y).xy();
        assert!(
            (added.ray.coords - true_ray).norm() < 1e-3,
            "the ray under the corrected intrinsics: {} against {true_ray}",
            added.ray
        );
    }

    #[test]
    fn a_frame_that_shows_something_else_where_the_point_projects_gains_nothing() {
        let mut views: Vec<View> = [-0.3, 0.0, 0.3, 0.15].iter().map(|&x| view_of_plane(x)).collect();
        // The fourth view sees another texture there (an occluder in front).
        views[3] = view(views[3].camera_from_world, |u, v| (0.7 * v + 13.0, -0.9 * u + 5.0));
        let poses: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_world).collect();
        let point = Point3::new(0.05, -0.02, 2.0);
        let observations = seen_by_the_first_three(&views, &poses, &point);
        let mut tracks = vec![(observations.clone(), point)];
        let summary = complete(&mut tracks, &views, &poses);
        assert_eq!((summary.tried, summary.added), (1, 0), "{summary:?}");
        assert_eq!(tracks[0].0, observations);
    }

    #[test]
    fn frames_that_see_the_point_from_too_far_round_or_off_the_image_are_not_tried() {
        let point = Point3::new(0.05, -0.02, 2.0);
        // A camera 1.5 m to the side turned to face the point sees it from
        // 37° away from the reference; one 1 m the other way, facing the
        // plane, has it 7.5 px from its edge, closer than a patch reaches.
        let (away_m, turned_rad) = (1.5, (point.x - 1.5f64).atan2(point.z));
        let turned = Isometry3::new(nalgebra::Vector3::new(away_m, 0.0, 0.0), nalgebra::Vector3::y() * turned_rad);
        let mut views: Vec<View> = [-0.3, 0.0, 0.3, -1.0].iter().map(|&x| view_of_plane(x)).collect();
        views.push(view_of_plane_from(turned));
        let poses: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_world).collect();
        let centre_px = camera().project(&(poses[4] * point).coords);
        assert!((centre_px.x - 60.0).abs() < 1e-9, "the turned camera faces the point: {centre_px}");
        let observations = seen_by_the_first_three(&views, &poses, &point);
        let mut tracks = vec![(observations, point)];
        let summary = complete(&mut tracks, &views, &poses);
        assert_eq!((summary.tried, summary.added), (0, 0), "{summary:?}");
        assert_eq!(tracks[0].0.len(), 3);
    }
}
