//! Pictures of one point cloud from the standard views: a quick look at a
//! reconstruction (or any cloud) without another tool, for `twinspect
//! render`. The same rasterizer as the inspection report's views.

use nalgebra::{Point3, Rotation3, Vector3};
use rayon::prelude::*;

use super::ReportError;
use super::raster::{self, Layer, STANDARD_VIEWS, Scene};
use crate::cloud::{PointCloud, SpatialIndex};

/// Colours for a cloud without its own: a ramp over height, dark blue at
/// the lowest point to yellow at the highest, so shape reads in every view.
pub fn height_colours(positions: &[Point3<f64>]) -> Vec<[u8; 3]> {
    let (low, high) =
        positions.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.z), hi.max(p.z)));
    let span = (high - low).max(f64::MIN_POSITIVE);
    const LOW: [f64; 3] = [30.0, 60.0, 160.0];
    const HIGH: [f64; 3] = [250.0, 220.0, 60.0];
    positions
        .iter()
        .map(|p| {
            let t = ((p.z - low) / span).clamp(0.0, 1.0);
            std::array::from_fn(|c| (LOW[c] + t * (HIGH[c] - LOW[c])).round() as u8)
        })
        .collect()
}

/// The rotation that takes `up` (a non-zero direction of the cloud's frame)
/// onto +z, the views' up: clouds from tools with another convention
/// (y up, as in OpenGL and many NeRF captures) are shown standing.
pub fn z_up_from(up: &Vector3<f64>) -> Rotation3<f64> {
    Rotation3::rotation_between(up, &Vector3::z()).unwrap_or_else(|| {
        // `up` is −z: half a turn about x.
        Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    })
}

/// `view_{name}.png` of `cloud` from each standard view, `width` × `height`
/// pixels, turned by `z_up_from_cloud` first, in the cloud's colours (by
/// height when it has none).
pub fn cloud_views(
    cloud: &PointCloud,
    z_up_from_cloud: &Rotation3<f64>,
    width: u32,
    height: u32,
) -> Result<Vec<(String, Vec<u8>)>, ReportError> {
    let positions: Vec<Point3<f64>> = cloud.positions.par_iter().map(|p| z_up_from_cloud * p).collect();
    let colours = match &cloud.colors {
        Some(colours) => colours.clone(),
        None => height_colours(&positions),
    };
    // The splat size follows the sampling, so a surface reads closed.
    let spacing_m = SpatialIndex::new(&positions)
        .map(|index| crate::compare::threshold::point_spacing_m(&positions, &index))
        .unwrap_or(0.0);
    let layers = [Layer { positions: &positions, colours: &colours }];
    let scene = Scene { layers: &layers, spacing_m, boxes: &[] };
    STANDARD_VIEWS
        .par_iter()
        .map(|view| {
            raster::render(&scene, view, width, height)
                .and_then(|image| raster::encode_png(&image))
                .map(|png| (format!("view_{}.png", view.name), png))
                .map_err(|source| ReportError::View { view: view.name, source })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn height_colours_run_from_blue_at_the_bottom_to_yellow_at_the_top() {
        let points = [Point3::new(0.0, 0.0, 2.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 1.0)];
        let colours = height_colours(&points);
        assert_eq!(colours[1], [30, 60, 160]);
        assert_eq!(colours[0], [250, 220, 60]);
        assert_eq!(colours[2], [140, 140, 110]);
    }

    #[test]
    fn a_y_up_cloud_is_turned_to_stand_along_z() {
        let turn = z_up_from(&Vector3::y());
        assert!((turn * Vector3::y() - Vector3::z()).norm() < 1e-12);
        assert!((z_up_from(&-Vector3::z()) * -Vector3::z() - Vector3::z()).norm() < 1e-12);
        assert!((z_up_from(&Vector3::z()) * Vector3::x() - Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn a_column_seen_from_the_front_is_tall_and_narrow_and_from_the_top_small() {
        // A 0.2 m × 0.2 m × 2 m column of points, coloured by height.
        let positions: Vec<Point3<f64>> = (0..20_000)
            .map(|i| Point3::new((i % 10) as f64 * 0.02, (i / 10 % 10) as f64 * 0.02, (i / 100) as f64 * 0.01))
            .collect();
        let cloud = PointCloud::new(positions);
        let views = cloud_views(&cloud, &Rotation3::identity(), 200, 200).unwrap();
        let names: Vec<&str> = views.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["view_front.png", "view_side.png", "view_top.png", "view_iso.png"]);
        let coloured = |png: &[u8]| -> (u32, u32) {
            let image = image::load_from_memory(png).unwrap().to_rgb8();
            let background = *image.get_pixel(0, 0);
            let lit: Vec<(u32, u32)> =
                image.enumerate_pixels().filter(|(_, _, p)| **p != background).map(|(x, y, _)| (x, y)).collect();
            let span = |f: fn(&(u32, u32)) -> u32| lit.iter().map(f).max().unwrap() - lit.iter().map(f).min().unwrap();
            (span(|p| p.0), span(|p| p.1))
        };
        let (front_w, front_h) = coloured(&views[0].1);
        assert!(front_h > 4 * front_w, "front {front_w} × {front_h}");
        let (top_w, top_h) = coloured(&views[2].1);
        assert!(top_w.abs_diff(top_h) <= 2, "top {top_w} × {top_h}");
    }
}
