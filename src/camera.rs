//! Camera optics: pinhole intrinsics from a sensor and lens, field of view,
//! ground sample distance (GSD) and footprints, and projection.
//!
//! Camera axes are OpenCV's (x right, y down, z forward); pixel (0, 0) is the
//! top-left corner of the top-left pixel, so the principal point of an ideal
//! sensor is (width/2, height/2). Lens distortion belongs to captured
//! datasets (nerfstudio's OPENCV model) and is not modelled for planning.
//!
//! GSD is the size on the object of one pixel at a given depth (distance
//! along the optical axis): `gsd = depth × pixel_pitch / focal_length`. This
//! is exact for surfaces facing the camera and is the figure ground-station
//! planners quote; obliquity is limited separately by the incidence angle.

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

/// A pinhole camera described by its sensor, lens and image size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Sensor width (the image's horizontal axis), millimetres.
    pub sensor_width_mm: f64,
    /// Sensor height, millimetres.
    pub sensor_height_mm: f64,
    /// Lens focal length, millimetres.
    pub focal_length_mm: f64,
    /// Image width, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
}

/// Where a world point lands in an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Column, pixels from the left edge.
    pub u_px: f64,
    /// Row, pixels from the top edge.
    pub v_px: f64,
    /// Distance along the optical axis, metres.
    pub depth_m: f64,
}

impl CameraModel {
    /// Focal length in pixels along x.
    pub fn fx_px(&self) -> f64 {
        self.focal_length_mm / self.sensor_width_mm * f64::from(self.image_width_px)
    }

    /// Focal length in pixels along y.
    pub fn fy_px(&self) -> f64 {
        self.focal_length_mm / self.sensor_height_mm * f64::from(self.image_height_px)
    }

    /// Principal point column, pixels.
    pub fn cx_px(&self) -> f64 {
        f64::from(self.image_width_px) / 2.0
    }

    /// Principal point row, pixels.
    pub fn cy_px(&self) -> f64 {
        f64::from(self.image_height_px) / 2.0
    }

    /// Horizontal pixel pitch on the sensor, millimetres.
    pub fn pixel_pitch_mm(&self) -> f64 {
        self.sensor_width_mm / f64::from(self.image_width_px)
    }

    /// Full horizontal field of view, degrees.
    pub fn horizontal_fov_deg(&self) -> f64 {
        2.0 * (self.sensor_width_mm / 2.0 / self.focal_length_mm).atan().to_degrees()
    }

    /// Full vertical field of view, degrees.
    pub fn vertical_fov_deg(&self) -> f64 {
        2.0 * (self.sensor_height_mm / 2.0 / self.focal_length_mm).atan().to_degrees()
    }

    /// Ground sample distance at `depth_m` along the optical axis, metres per pixel.
    pub fn gsd_m_per_px(&self, depth_m: f64) -> f64 {
        depth_m * self.pixel_pitch_mm() / self.focal_length_mm
    }

    /// Depth along the optical axis at which one pixel covers `gsd_m_per_px`.
    pub fn depth_for_gsd_m(&self, gsd_m_per_px: f64) -> f64 {
        gsd_m_per_px * self.focal_length_mm / self.pixel_pitch_mm()
    }

    /// Width and height (metres) of the image footprint on a plane facing
    /// the camera at `depth_m`.
    pub fn footprint_m(&self, depth_m: f64) -> (f64, f64) {
        (depth_m * self.sensor_width_mm / self.focal_length_mm, depth_m * self.sensor_height_mm / self.focal_length_mm)
    }

    /// Projects a world point into the image of a camera at `world_from_camera`.
    /// Returns `None` behind the camera or outside the image.
    pub fn project(&self, world_from_camera: &Isometry3<f64>, point_world: &Point3<f64>) -> Option<Projection> {
        let p = world_from_camera.inverse_transform_point(point_world);
        if p.z <= 1e-6 {
            return None;
        }
        let u_px = self.fx_px() * p.x / p.z + self.cx_px();
        let v_px = self.fy_px() * p.y / p.z + self.cy_px();
        let inside = (0.0..=f64::from(self.image_width_px)).contains(&u_px)
            && (0.0..=f64::from(self.image_height_px)).contains(&v_px);
        inside.then_some(Projection { u_px, v_px, depth_m: p.z })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::world_from_camera_rotation;
    use nalgebra::{Translation3, UnitQuaternion};

    /// The 1-inch survey camera of `missions/tower.toml`.
    fn survey_camera() -> CameraModel {
        CameraModel {
            sensor_width_mm: 13.2,
            sensor_height_mm: 8.8,
            focal_length_mm: 8.8,
            image_width_px: 5472,
            image_height_px: 3648,
        }
    }

    #[test]
    fn gsd_and_depth_are_inverse_and_match_the_datasheet_figure() {
        let camera = survey_camera();
        // 2.41 µm pixels behind an 8.8 mm lens: 0.5 cm/px at 18.24 m.
        let depth_m = camera.depth_for_gsd_m(0.005);
        assert!((depth_m - 18.24).abs() < 0.01, "{depth_m}");
        assert!((camera.gsd_m_per_px(depth_m) - 0.005).abs() < 1e-12);
    }

    #[test]
    fn field_of_view_and_footprint_agree() {
        let camera = survey_camera();
        assert!((camera.horizontal_fov_deg() - 73.74).abs() < 0.01);
        assert!((camera.vertical_fov_deg() - 53.13).abs() < 0.01);
        let (w, h) = camera.footprint_m(10.0);
        assert!((w - 15.0).abs() < 1e-9 && (h - 10.0).abs() < 1e-9);
    }

    #[test]
    fn a_point_on_the_optical_axis_projects_to_the_principal_point() {
        let camera = survey_camera();
        let rotation = UnitQuaternion::from_rotation_matrix(&world_from_camera_rotation(90.0, 0.0));
        let pose = Isometry3::from_parts(Translation3::new(1.0, 2.0, 3.0), rotation);
        let hit = camera.project(&pose, &Point3::new(11.0, 2.0, 3.0)).unwrap();
        assert!((hit.u_px - camera.cx_px()).abs() < 1e-9);
        assert!((hit.v_px - camera.cy_px()).abs() < 1e-9);
        assert!((hit.depth_m - 10.0).abs() < 1e-9);
        // A point above the axis lands in the upper half of the image.
        let above = camera.project(&pose, &Point3::new(11.0, 2.0, 5.0)).unwrap();
        assert!(above.v_px < camera.cy_px());
        // Behind the camera: nothing.
        assert!(camera.project(&pose, &Point3::new(-9.0, 2.0, 3.0)).is_none());
    }
}
