//! Coverage analysis: for points sampled evenly over the structure's walls
//! and roof, how many planned images see each one well enough to use.
//!
//! A view of a surface point counts when all of these hold:
//! * the point projects inside the image (the frustum test);
//! * it faces the camera and the angle between the view ray and the surface
//!   normal is at most `capture.max_incidence_deg`;
//! * its GSD (depth along the optical axis × pixel pitch / focal length) is
//!   at most the goal;
//! * nothing of the structure lies between it and the camera. The solid is
//!   convex, so a point that faces the camera is never hidden by the
//!   structure itself; the facing test is therefore the exact occlusion test.
//!
//! `max_gsd_cm_px` reports, over all points seen by any image, the finest
//! GSD the best image achieves — the resolution of the worst-resolved point —
//! so a plan that sees everything but too coarsely shows it.

use rayon::prelude::*;
use serde::Serialize;

use crate::mission::planner::{Capture, MissionPlan};
use crate::mission::structure::{Solid, SurfaceSample};

/// Surface samples per analysis: dense enough that one sample stands for
/// about a hundredth of a square metre on a 30 m tower.
pub const DEFAULT_SAMPLE_COUNT: usize = 20_000;

/// Views per point, summarised.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ViewStats {
    /// Fewest views of any point.
    pub min: u32,
    /// Median views.
    pub median: u32,
    /// Mean views.
    pub mean: f64,
}

/// The figures of `coverage.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CoverageReport {
    /// Which planner made the plan.
    pub planner: String,
    /// Fraction of the surface whose points have at least `min_views_required` usable views.
    pub surface_fraction_covered: f64,
    /// `capture.min_views`.
    pub min_views_required: u32,
    /// Usable views per point.
    pub views_per_point: ViewStats,
    /// The same fraction when views are judged by frame and incidence only,
    /// at any resolution: what the plan would cover with a coarser GSD goal.
    pub surface_fraction_covered_ignoring_gsd: f64,
    /// Fraction of the surface no image sees at all, at any resolution.
    pub unseen_fraction: f64,
    /// Shortest time between two shots along a ring at the planned speed,
    /// seconds; below `camera.min_trigger_interval_s` the camera misses shots.
    pub shortest_shot_interval_s: f64,
    /// Images in the plan.
    pub image_count: usize,
    /// Path length over all sorties, metres.
    pub path_length_m: f64,
    /// Flight time over all sorties, seconds.
    pub flight_time_s: f64,
    /// Energy over all sorties, watt-hours.
    pub energy_wh: f64,
    /// Sorties (batteries).
    pub sorties: usize,
    /// GSD goal, cm/px.
    pub target_gsd_cm_px: f64,
    /// Worst-resolved point's best GSD, cm/px.
    pub max_gsd_cm_px: f64,
    /// Surface samples analysed.
    pub sample_count: usize,
}

/// Per-point result, for the coverage map in the figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointCoverage {
    /// The sample.
    pub sample: SurfaceSample,
    /// Usable views.
    pub views: u32,
    /// Views in frame and within the incidence limit, at any GSD.
    pub views_any_gsd: u32,
    /// Finest GSD of any image that sees it (ignoring the GSD goal), m/px.
    pub best_gsd_m_px: f64,
}

/// Analyses a plan's captures against its structure.
pub fn analyse(plan: &MissionPlan, sample_count: usize) -> (CoverageReport, Vec<PointCoverage>) {
    let spec = &plan.spec;
    let points = analyse_captures(
        &plan.solid,
        &plan.captures,
        &spec.camera,
        spec.target_gsd_m_px,
        spec.max_incidence_deg,
        sample_count,
    );
    let n = points.len().max(1) as f64;
    let covered = points.iter().filter(|p| p.views >= spec.min_views).count() as f64;
    let covered_any_gsd = points.iter().filter(|p| p.views_any_gsd >= spec.min_views).count() as f64;
    let shortest_shot_interval_s = plan
        .rings
        .iter()
        .flat_map(|ring| {
            plan.captures[ring.first_capture..ring.first_capture + ring.capture_count].windows(2).map(move |w| {
                let spacing = (nalgebra::Vector3::from(w[1].position_enu_m)
                    - nalgebra::Vector3::from(w[0].position_enu_m))
                .norm();
                spacing / ring.speed_m_s
            })
        })
        .fold(f64::INFINITY, f64::min);
    let unseen = points.iter().filter(|p| !p.best_gsd_m_px.is_finite()).count() as f64;
    let mut views: Vec<u32> = points.iter().map(|p| p.views).collect();
    views.sort_unstable();
    let max_gsd = points.iter().map(|p| p.best_gsd_m_px).filter(|g| g.is_finite()).fold(0.0, f64::max);
    let report = CoverageReport {
        planner: plan.planner.clone(),
        surface_fraction_covered: covered / n,
        min_views_required: spec.min_views,
        views_per_point: ViewStats {
            min: views.first().copied().unwrap_or(0),
            median: views.get(views.len() / 2).copied().unwrap_or(0),
            mean: views.iter().map(|&v| f64::from(v)).sum::<f64>() / n,
        },
        surface_fraction_covered_ignoring_gsd: covered_any_gsd / n,
        unseen_fraction: unseen / n,
        shortest_shot_interval_s,
        image_count: plan.captures.len(),
        path_length_m: plan.path_length_m(),
        flight_time_s: plan.flight_time_s(),
        energy_wh: plan.energy_wh(),
        sorties: plan.sorties.len(),
        target_gsd_cm_px: spec.target_gsd_m_px * 100.0,
        max_gsd_cm_px: max_gsd * 100.0,
        sample_count: points.len(),
    };
    (report, points)
}

/// Counts usable views of every surface sample (in parallel over samples).
pub fn analyse_captures(
    solid: &Solid,
    captures: &[Capture],
    camera: &crate::camera::CameraModel,
    target_gsd_m_px: f64,
    max_incidence_deg: f64,
    sample_count: usize,
) -> Vec<PointCoverage> {
    let poses: Vec<_> = captures.iter().map(Capture::world_from_camera).collect();
    let cos_limit = max_incidence_deg.to_radians().cos();
    // A sliver of tolerance so a point planned exactly at the goal counts.
    let gsd_limit = target_gsd_m_px * (1.0 + 1e-9);
    solid
        .surface_samples(sample_count)
        .into_par_iter()
        .map(|sample| {
            let mut views = 0;
            let mut views_any_gsd = 0;
            let mut best_gsd_m_px = f64::INFINITY;
            for pose in &poses {
                let to_camera = pose.translation.vector - sample.position_m;
                let facing = sample.normal.dot(&to_camera);
                if facing <= 0.0 {
                    continue;
                }
                let Some(hit) = camera.project(pose, &sample.position_m.into()) else {
                    continue;
                };
                let gsd = camera.gsd_m_per_px(hit.depth_m);
                best_gsd_m_px = best_gsd_m_px.min(gsd);
                if facing / to_camera.norm() >= cos_limit {
                    views_any_gsd += 1;
                    if gsd <= gsd_limit {
                        views += 1;
                    }
                }
            }
            PointCoverage { sample, views, views_any_gsd, best_gsd_m_px }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraModel;
    use crate::mission::spec::ShapeSpec;
    use crate::mission::structure::{Face, Footprint};

    fn camera() -> CameraModel {
        CameraModel {
            sensor_width_mm: 13.2,
            sensor_height_mm: 8.8,
            focal_length_mm: 8.8,
            image_width_px: 5472,
            image_height_px: 3648,
        }
    }

    /// A 10 m cube and one camera 10 m south of its south wall, level, looking north.
    fn one_view(distance_m: f64) -> (Solid, Vec<Capture>) {
        let solid = Solid {
            footprint: Footprint::of(&ShapeSpec::Box { length_m: 10.0, width_m: 10.0, yaw_deg: 0.0 }),
            height_m: 10.0,
        };
        let capture = Capture {
            index: 0,
            ring_id: 0,
            position_enu_m: [0.0, -5.0 - distance_m, 5.0],
            yaw_deg: 0.0,
            gimbal_pitch_deg: 0.0,
        };
        (solid, vec![capture])
    }

    #[test]
    fn a_view_counts_only_on_the_facing_wall_inside_the_frame_and_the_incidence_limit() {
        let (solid, captures) = one_view(10.0);
        let points = analyse_captures(&solid, &captures, &camera(), 0.01, 30.0, 4_000);
        for p in &points {
            let on_south_wall = p.sample.face == Face::Side && p.sample.normal.y < -0.99;
            if p.views > 0 {
                assert!(on_south_wall, "{:?}", p.sample);
                let to_camera = Vector3::from(captures[0].position_enu_m) - p.sample.position_m;
                let incidence = p.sample.normal.dot(&to_camera.normalize()).acos().to_degrees();
                assert!(incidence <= 30.0 + 1e-9);
            }
        }
        // The middle of the south wall is seen; the wall's corners are beyond 30°.
        let seen = points.iter().filter(|p| p.views == 1).count();
        let south = points.iter().filter(|p| p.sample.face == Face::Side && p.sample.normal.y < -0.99).count();
        assert!(seen > south / 4 && seen < south, "{seen} of {south}");
    }

    #[test]
    fn a_view_too_far_for_the_gsd_goal_does_not_count_but_is_reported_as_seen() {
        // 10 m away this camera resolves 0.27 cm/px; ask for 0.2.
        let (solid, captures) = one_view(10.0);
        let points = analyse_captures(&solid, &captures, &camera(), 0.002, 60.0, 4_000);
        assert!(points.iter().all(|p| p.views == 0));
        assert!(points.iter().any(|p| (p.best_gsd_m_px - camera().gsd_m_per_px(10.0)).abs() < 1e-9));
    }

    use nalgebra::Vector3;
}
