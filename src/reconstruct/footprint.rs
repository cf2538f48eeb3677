//! The pixel footprint of a reconstruction: how wide one pixel of the
//! images it was made from is on the surface it found (the ground sample
//! distance at the reconstruction's own image size, not the camera's).
//!
//! It bounds what the model can resolve sideways: multi-view stereo
//! matches windows of pixels, so a feature a few pixels across is blurred
//! into its surroundings whatever the depth noise is. A comparison uses it
//! to keep defects smaller than that out of its report
//! (`compare::CompareParams::min_defect_side_m`).

use nalgebra::Point3;

use super::input::View;
use crate::cloud::stats::median;

/// Points of the cloud each view is measured at.
const SAMPLE_POINTS: usize = 4096;

/// The median over `views` of each view's median depth ÷ focal length at
/// the cloud's points it sees (in front of it and inside its image):
/// metres per pixel on the surface. `None` when no view sees a point.
pub fn pixel_footprint_m(views: &[View], positions: &[Point3<f64>]) -> Option<f64> {
    let stride = positions.len().div_ceil(SAMPLE_POINTS).max(1);
    let sample: Vec<Point3<f64>> = positions.iter().step_by(stride).copied().collect();
    let mut per_view: Vec<f64> = views
        .iter()
        .filter_map(|view| {
            let camera = &view.camera;
            let (width, height) = (f64::from(camera.width_px), f64::from(camera.height_px));
            let mut depths: Vec<f64> = sample
                .iter()
                .map(|p| view.camera_from_world * p)
                .filter(|p| p.z > 0.0)
                .filter(|p| {
                    let pixel = camera.project(&p.coords);
                    (0.0..width).contains(&pixel.x) && (0.0..height).contains(&pixel.y)
                })
                .map(|p| p.z)
                .collect();
            let focal_px = 0.5 * (camera.fx_px + camera.fy_px);
            median(&mut depths).map(|depth_m| depth_m / focal_px)
        })
        .collect();
    median(&mut per_view)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    use super::*;
    use crate::reconstruct::input::Pinhole;

    fn view_at(height_m: f64, fx_px: f64) -> View {
        // Looking straight down (camera z = world −z) from `height_m`.
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let world_from_camera = Isometry3::from_parts(Translation3::new(0.0, 0.0, height_m), rotation);
        View {
            file_path: String::new(),
            frame_index: 0,
            camera: Pinhole { width_px: 100, height_px: 80, fx_px, fy_px: fx_px, cx_px: 50.0, cy_px: 40.0 },
            camera_from_world: world_from_camera.inverse(),
            gray: Vec::new(),
            rgb: Vec::new(),
        }
    }

    #[test]
    fn the_footprint_is_the_depth_over_the_focal_length_of_the_typical_view() {
        let ground: Vec<Point3<f64>> = (0..400)
            .map(|i| Point3::new(f64::from(i % 20) * 0.05 - 0.5, f64::from(i / 20) * 0.05 - 0.5, 0.0))
            .collect();
        let views = [view_at(2.0, 200.0), view_at(3.0, 200.0), view_at(4.0, 200.0)];
        let footprint = pixel_footprint_m(&views, &ground).unwrap();
        assert!((footprint - 3.0 / 200.0).abs() < 1e-9, "{footprint}");
    }

    #[test]
    fn points_outside_every_image_give_no_footprint() {
        let behind = [Point3::new(0.0, 0.0, 10.0)];
        assert_eq!(pixel_footprint_m(&[view_at(2.0, 200.0)], &behind), None);
    }
}
