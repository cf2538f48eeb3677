//! From the trained field to images and points. Points are exported as
//! nerfstudio's `ns-export pointcloud` does: every training pixel's ray,
//! the median depth where the accumulated opacity passes ½, kept where
//! the ray's opacity exceeds ½ and the point lies in the structure's
//! volume; then the multi-view consistency check of depth-map fusion (a
//! point survives only where neighbour views rendered the same surface),
//! the statistical outlier filter, and normals from the density gradient.

use rayon::prelude::*;

use super::render::Field;
use super::train::pixel_direction;
use crate::cloud::{Aabb, CloudError, PointCloud, filter};
use crate::reconstruct::Progress;
use crate::reconstruct::fusion::{self, FusionParams};
use crate::reconstruct::input::View;
use crate::reconstruct::mvs::{self, DepthMap, MvsParams};

/// One view rendered from the field.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewRender {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Colour per pixel, 0–1.
    pub rgb: Vec<[f32; 3]>,
    /// Median depth along the optical axis, metres (0 where the opacity stays under ½).
    pub depth_m: Vec<f32>,
    /// Opacity per pixel.
    pub opacity: Vec<f32>,
}

/// Renders every pixel of `view` with the exposure `exposure` (gain RGB, offset RGB).
pub fn render_view(field: &Field, view: &View, near_m: f64, exposure: &[f32; 6]) -> ViewRender {
    let (width, height) = (view.camera.width_px as usize, view.camera.height_px as usize);
    let world_from_camera = view.world_from_camera_rotation();
    let centre = view.centre();
    let rows: Vec<Vec<([f32; 3], f32, f32)>> = (0..height)
        .into_par_iter()
        .map(|y| {
            (0..width)
                .map(|x| {
                    let (u, v) = (x as f64 + 0.5, y as f64 + 0.5);
                    let direction = pixel_direction(view, &world_from_camera, u, v);
                    let r = field.render(&centre, &direction, near_m);
                    let rgb = [0, 1, 2].map(|c| (r.rgb[c] * exposure[c] + exposure[c + 3]).clamp(0.0, 1.0));
                    // Ray distance to depth along the optical axis: the ray (u, v, 1) has z = 1.
                    let depth = match r.median_m {
                        Some(t) if r.opacity > 0.5 => (t / view.camera.ray(u, v).norm()) as f32,
                        _ => 0.0,
                    };
                    (rgb, depth, r.opacity)
                })
                .collect()
        })
        .collect();
    let mut render = ViewRender {
        width,
        height,
        rgb: Vec::with_capacity(width * height),
        depth_m: Vec::with_capacity(width * height),
        opacity: Vec::with_capacity(width * height),
    };
    for (rgb, depth, opacity) in rows.into_iter().flatten() {
        render.rgb.push(rgb);
        render.depth_m.push(depth);
        render.opacity.push(opacity);
    }
    render
}

/// Peak signal-to-noise ratio of a render against the captured image (8-bit), dB.
pub fn psnr_db(rendered: &[[f32; 3]], truth: &[[u8; 3]]) -> f64 {
    let mut sum = 0.0;
    for (r, t) in rendered.iter().zip(truth) {
        for c in 0..3 {
            let e = f64::from(r[c]) - f64::from(t[c]) / 255.0;
            sum += e * e;
        }
    }
    let mse = sum / (3 * rendered.len().max(1)) as f64;
    -10.0 * mse.max(1e-12).log10()
}

/// The render as 8-bit RGB.
pub fn to_rgb8(render: &ViewRender) -> Vec<u8> {
    render.rgb.iter().flat_map(|p| p.map(|c| (c * 255.0).round() as u8)).collect()
}

/// Median-depth maps of `views` (the training views), kept inside `volume` where the
/// opacity passes ½, each with the neighbours its points are checked against.
pub fn depth_maps(field: &Field, views: &[View], volume: &Aabb, progress: &dyn Progress) -> Vec<DepthMap> {
    progress.stage("depth", views.len());
    let near_m = 2.0 * field.grid.lattice.voxel_m();
    let centre = volume.centre();
    // The field's depths do not come from the pairs, so the sweep's least
    // pair angle (against short-baseline stereo) does not apply; 4° is what
    // the field's figures were measured with.
    let neighbour_params = MvsParams { neighbours: 4, min_angle_deg: 4.0, ..MvsParams::default() };
    let mut maps = Vec::with_capacity(views.len());
    for (r, view) in views.iter().enumerate() {
        if progress.cancelled() {
            break;
        }
        let (width, height) = (view.camera.width_px as usize, view.camera.height_px as usize);
        let world_from_camera = view.camera_from_world.inverse();
        let rotation = view.world_from_camera_rotation();
        let centre_m = view.centre();
        let depth_m: Vec<f32> = (0..width * height)
            .into_par_iter()
            .with_min_len(256)
            .map(|i| {
                let (x, y) = ((i % width) as f64 + 0.5, (i / width) as f64 + 0.5);
                let ray = view.camera.ray(x, y);
                let direction = pixel_direction(view, &rotation, x, y);
                // Only points in the volume are kept: a ray is marched only as far as it.
                let Some(far_m) = exit_m(&centre_m, &direction, volume) else { return 0.0 };
                let Some(t) = field.median_depth(&centre_m, &direction, near_m, far_m) else {
                    return 0.0;
                };
                // Ray distance to depth along the optical axis: the ray (u, v, 1) has z = 1.
                let depth = t / ray.norm();
                let point = world_from_camera * nalgebra::Point3::from(ray * depth);
                if volume.contains(&point) { depth as f32 } else { 0.0 }
            })
            .collect();
        let score = depth_m.iter().map(|&d| if d > 0.0 { 1.0 } else { 0.0 }).collect();
        maps.push(DepthMap {
            width,
            height,
            depth_m,
            score,
            neighbours: mvs::select_neighbours(views, r, &centre, &neighbour_params),
        });
        progress.advance();
    }
    maps
}

/// Where a ray from `origin` leaves `volume`, metres; `None` when it misses it
/// (or has it behind).
fn exit_m(origin: &nalgebra::Vector3<f64>, direction: &nalgebra::Vector3<f64>, volume: &Aabb) -> Option<f64> {
    let (mut enter_m, mut exit_m) = (f64::NEG_INFINITY, f64::INFINITY);
    for i in 0..3 {
        let (a, b) = ((volume.min[i] - origin[i]) / direction[i], (volume.max[i] - origin[i]) / direction[i]);
        // A zero component gives ±∞ (or NaN on the slab's face, which min/max drop).
        enter_m = enter_m.max(a.min(b));
        exit_m = exit_m.min(a.max(b));
    }
    (exit_m >= enter_m.max(0.0)).then_some(exit_m)
}

/// The points of `maps` that neighbour views agree on, outliers removed, with normals
/// from the density gradient.
pub fn points(field: &Field, views: &[View], maps: &[DepthMap], volume: &Aabb) -> Result<PointCloud, CloudError> {
    let fusion_params =
        FusionParams { relative_tolerance: 0.01, min_consistent: 2, voxel_m: volume.diagonal_m() / 1500.0 };
    let fused = fusion::fuse(views, maps, &fusion_params)?;
    if fused.len() < 17 {
        return Ok(fused);
    }
    let mut cloud = filter::remove_statistical_outliers(&fused, 16, 2.5)?;
    if let Some(normals) = cloud.normals.as_mut() {
        for (normal, p) in normals.iter_mut().zip(&cloud.positions) {
            // Density grows into the surface: its gradient points inwards. Where it
            // disagrees with the depth map's camera-facing normal, the camera wins.
            let Some(gradient) = field.grid.density_gradient(&p.coords) else { continue };
            let Some(outward) = (-gradient).try_normalize(1e-9) else { continue };
            *normal = if outward.dot(normal) < 0.0 { -outward } else { outward };
        }
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    #[test]
    fn a_ray_leaves_the_volume_where_its_far_face_is_and_a_miss_has_no_exit() {
        let volume = Aabb { min: Point3::new(-1.0, -1.0, -1.0), max: Point3::new(1.0, 1.0, 1.0) };
        let origin = Vector3::new(-5.0, 0.0, 0.0);
        assert_eq!(exit_m(&origin, &Vector3::x(), &volume), Some(6.0));
        assert_eq!(exit_m(&origin, &-Vector3::x(), &volume), None, "the volume is behind");
        assert_eq!(exit_m(&origin, &Vector3::y(), &volume), None, "parallel to it, outside");
        let inside = exit_m(&Vector3::zeros(), &Vector3::new(1.0, 1.0, 0.0).normalize(), &volume).unwrap();
        assert!((inside - 2f64.sqrt()).abs() < 1e-12, "{inside}");
    }

    #[test]
    fn psnr_of_a_perfect_render_is_high_and_falls_with_the_error() {
        let truth = vec![[128u8, 64, 255]; 100];
        let perfect: Vec<[f32; 3]> = truth.iter().map(|p| p.map(|c| f32::from(c) / 255.0)).collect();
        assert!(psnr_db(&perfect, &truth) > 100.0);
        let off: Vec<[f32; 3]> = perfect.iter().map(|p| p.map(|c| c + 0.1)).collect();
        assert!((psnr_db(&off, &truth) - 20.0).abs() < 1e-3, "an error of 0.1 everywhere is 20 dB");
    }
}
