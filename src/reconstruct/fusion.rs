//! Depth-map fusion by geometric consistency: a pixel's 3-D point is kept
//! when enough of its neighbour views saw a surface at the same depth
//! there (within a relative tolerance), as COLMAP's and OpenMVS's fusion
//! do. Kept points carry the reference pixel's colour and a normal from
//! the depth map's local gradient (turned towards the camera); the union
//! over all views is then thinned on a voxel grid.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::input::View;
use super::mvs::DepthMap;
use crate::cloud::{CloudError, PointCloud, voxel};

/// Fusion settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionParams {
    /// Two depths agree when they differ by less than this fraction.
    pub relative_tolerance: f64,
    /// Neighbour views that must agree for a point to be kept.
    pub min_consistent: usize,
    /// Voxel size of the final thinning, metres (0 = none).
    pub voxel_m: f64,
}

impl Default for FusionParams {
    fn default() -> Self {
        FusionParams { relative_tolerance: 0.005, min_consistent: 2, voxel_m: 0.0 }
    }
}

fn back_project(view: &View, map: &DepthMap, x: usize, y: usize) -> Option<Point3<f64>> {
    let depth = f64::from(*map.depth_m.get(y * map.width + x)?);
    (depth > 0.0).then(|| {
        let camera = view.camera.ray(x as f64 + 0.5, y as f64 + 0.5) * depth;
        view.camera_from_world.inverse() * Point3::from(camera)
    })
}

/// The neighbour's own point when its depth map saw a surface where
/// `world` is: its
/// depth there agrees within the tolerance, and its own point there
/// projects back within a pixel of `pixel` in the reference view (the
/// forward-backward check of COLMAP's fusion, which depth alone misses at
/// silhouettes, where a ray grazes the surface).
fn agrees(
    reference: &View,
    pixel: (f64, f64),
    neighbour: &View,
    map: &DepthMap,
    world: &Point3<f64>,
    tolerance: f64,
) -> Option<Point3<f64>> {
    let p = neighbour.camera_from_world * world;
    if p.z <= 0.0 {
        return None;
    }
    let projected = neighbour.camera.project(&p.coords);
    let (x, y) = (projected.x.floor(), projected.y.floor());
    if x < 0.0 || y < 0.0 || x >= map.width as f64 || y >= map.height as f64 {
        return None;
    }
    let depth = f64::from(map.depth_m[y as usize * map.width + x as usize]);
    if !(depth > 0.0 && (depth - p.z).abs() < tolerance * p.z) {
        return None;
    }
    let theirs = back_project(neighbour, map, x as usize, y as usize)?;
    let back = reference.camera.project(&(reference.camera_from_world * theirs).coords);
    ((back.x - pixel.0).hypot(back.y - pixel.1) < 1.0).then_some(theirs)
}

/// One view's kept points: positions, normals, colours.
type FusedPoints = (Vec<Point3<f64>>, Vec<Vector3<f64>>, Vec<[u8; 3]>);

/// Pixel (x, y) of view `r` as a fused point with its camera-facing normal,
/// when enough neighbour views agree on its depth (and it has the right and
/// lower neighbours its normal needs).
fn fused_point(
    views: &[View],
    maps: &[DepthMap],
    r: usize,
    x: usize,
    y: usize,
    params: &FusionParams,
) -> Option<(Point3<f64>, Vector3<f64>)> {
    let (view, map) = (&views[r], &maps[r]);
    let point = back_project(view, map, x, y)?;
    let pixel = (x as f64 + 0.5, y as f64 + 0.5);
    let (mut agreeing, mut sum) = (0usize, Vector3::zeros());
    for &n in &map.neighbours {
        if let Some(theirs) = agrees(view, pixel, &views[n], &maps[n], &point, params.relative_tolerance) {
            agreeing += 1;
            sum += theirs - point;
        }
    }
    if agreeing < params.min_consistent.min(map.neighbours.len()).max(1) {
        return None;
    }
    // The mean of the agreeing estimates: their errors are
    // independent, so the average is the better surface point.
    let fused = point + sum / (agreeing + 1) as f64;
    let right = back_project(view, map, x + 1, y)?;
    let down = back_project(view, map, x, y + 1)?;
    let mut normal = (right - point).cross(&(down - point)).try_normalize(1e-12)?;
    if normal.dot(&(view.centre() - point.coords)) < 0.0 {
        normal = -normal;
    }
    Some((fused, normal))
}

/// The fused cloud of `maps` (one per view, in view order).
pub fn fuse(views: &[View], maps: &[DepthMap], params: &FusionParams) -> Result<PointCloud, CloudError> {
    fuse_views(views, maps, params, false).map(|(cloud, _)| cloud)
}

/// The fused cloud of `maps`, and when `confirm` is set the maps with only
/// the depths that made it: per view, the depths that neighbours agreed on
/// (0 elsewhere); none otherwise, as they are as large as the depth maps.
pub fn fuse_views(
    views: &[View],
    maps: &[DepthMap],
    params: &FusionParams,
    confirm: bool,
) -> Result<(PointCloud, Vec<DepthMap>), CloudError> {
    let per_view: Vec<(FusedPoints, Option<DepthMap>)> = (0..views.len())
        .into_par_iter()
        .map(|r| {
            let (view, map) = (&views[r], &maps[r]);
            let mut kept = confirm.then(|| DepthMap { depth_m: vec![0.0; map.depth_m.len()], ..map.clone() });
            let (mut positions, mut normals, mut colors) = (Vec::new(), Vec::new(), Vec::new());
            for y in 1..map.height.saturating_sub(1) {
                for x in 1..map.width.saturating_sub(1) {
                    let Some((point, normal)) = fused_point(views, maps, r, x, y, params) else { continue };
                    if let Some(kept) = kept.as_mut() {
                        kept.depth_m[y * map.width + x] = map.depth_m[y * map.width + x];
                    }
                    positions.push(point);
                    normals.push(normal);
                    colors.push(view.rgb[y * map.width + x]);
                }
            }
            ((positions, normals, colors), kept)
        })
        .collect();
    let (mut positions, mut normals, mut colors) = (Vec::new(), Vec::new(), Vec::new());
    let mut confirmed = Vec::with_capacity(per_view.len());
    for ((p, n, c), kept) in per_view {
        positions.extend(p);
        normals.extend(n);
        colors.extend(c);
        confirmed.extend(kept);
    }
    let cloud = PointCloud::new(positions).with_normals(normals)?.with_colors(colors)?;
    let cloud = if params.voxel_m > 0.0 && !cloud.positions.is_empty() {
        voxel::downsample(&cloud, params.voxel_m)?
    } else {
        cloud
    };
    Ok((cloud, confirmed))
}
