//! The camera renderer: one ray per (sub)pixel through a pinhole, the
//! nearest hit on the structure or the ground, textured Lambertian shading.
//!
//! Shading, in linear light, for albedo ρ, unit normal n, unit sun direction s:
//!
//! ```text
//! L = ρ · ( E_sun · max(0, n·s) · V  +  E_sky · (0.75 + 0.25 n_z)  +  E_bounce · (1 − n_z) / 2 )
//! ```
//!
//! with V = 0 where a shadow ray towards the sun hits the structure. The sky
//! and bounce terms keep shadowed and downward faces lit (never black, still
//! textured), as the sky does outdoors. Radiance is averaged over n × n
//! stratified subpixel samples, clamped to [0, 1] and sRGB-encoded. Rays
//! that miss are the sky: a gradient from a pale horizon to a blue zenith.
//!
//! Deterministic by construction: each pixel depends only on its own rays,
//! rows are split among rayon's threads but every value is computed the same
//! way, so the same inputs give the same bytes on any thread count.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use super::CameraIntrinsics;
use super::scene::Scene;
use super::texture::linear_to_srgb;

/// Light and sampling settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Samples per pixel along each axis (n × n per pixel); 1 samples the pixel centre.
    pub supersampling: u32,
    /// Cast shadow rays towards the sun.
    pub shadows: bool,
    /// Sun azimuth, degrees clockwise from north.
    pub sun_azimuth_deg: f64,
    /// Sun elevation above the horizon, degrees.
    pub sun_elevation_deg: f64,
    /// Irradiance of the sun on a surface facing it (linear units; 1 maps albedo 1 to white).
    pub sun_irradiance: f64,
    /// Irradiance of the sky dome on an upward surface.
    pub sky_irradiance: f64,
    /// Light bounced off the ground onto downward faces.
    pub bounce_irradiance: f64,
    /// Ground farther than this is drawn as the hazy horizon, metres.
    pub max_distance_m: f64,
}

impl Default for RenderOptions {
    /// A high sun in the south-east over a bright sky: no face of the built-in scenes is darker than ~15 %.
    fn default() -> RenderOptions {
        RenderOptions {
            supersampling: 1,
            shadows: true,
            sun_azimuth_deg: 135.0,
            sun_elevation_deg: 50.0,
            sun_irradiance: 1.1,
            sky_irradiance: 0.45,
            bounce_irradiance: 0.15,
            max_distance_m: 2000.0,
        }
    }
}

impl RenderOptions {
    /// Unit vector towards the sun, ENU.
    pub fn sun_direction_enu(&self) -> Vector3<f64> {
        let (az, el) = (self.sun_azimuth_deg.to_radians(), self.sun_elevation_deg.to_radians());
        Vector3::new(az.sin() * el.cos(), az.cos() * el.cos(), el.sin())
    }
}

/// A depth image: distance along the optical axis (camera z), metres, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
    /// Depth along the optical axis per pixel centre, metres; `f32::INFINITY` for sky.
    pub depth_m: Vec<f32>,
    /// What each pixel centre sees: a part index, or `None` for ground and sky.
    pub part_index: Vec<Option<u32>>,
}

impl DepthImage {
    /// Depth at a pixel, metres (`None` outside the image).
    pub fn at(&self, column: u32, row: u32) -> Option<f32> {
        (column < self.width_px && row < self.height_px).then(|| self.depth_m[(row * self.width_px + column) as usize])
    }
}

/// The sky's linear radiance along a unit direction.
fn sky_linear(direction: &Vector3<f64>) -> [f64; 3] {
    // sRGB (0.80, 0.86, 0.93) at the horizon to (0.36, 0.56, 0.86) at the zenith.
    const HORIZON: [f64; 3] = [0.604, 0.708, 0.851];
    const ZENITH: [f64; 3] = [0.107, 0.274, 0.708];
    let t = direction.z.max(0.0).sqrt();
    [0, 1, 2].map(|k| HORIZON[k] + (ZENITH[k] - HORIZON[k]) * t)
}

impl Scene {
    /// Render an sRGB image seen by a camera at `world_from_camera` (OpenCV axes).
    ///
    /// Invalid intrinsics (see [`CameraIntrinsics::validate`]) give an image of
    /// the requested size (possibly empty) without panicking.
    pub fn render(
        &self,
        intrinsics: &CameraIntrinsics,
        world_from_camera: &Isometry3<f64>,
        options: &RenderOptions,
    ) -> image::RgbImage {
        let (w, h) = (intrinsics.width_px as usize, intrinsics.height_px as usize);
        let mut bytes = vec![0_u8; 3 * w * h];
        let n = options.supersampling.clamp(1, 16);
        let sun = options.sun_direction_enu();
        let samples = f64::from(n * n);
        let footprint_per_m = 1.0 / (intrinsics.fx_px.max(intrinsics.fy_px) * f64::from(n));
        bytes.par_chunks_mut((3 * w).max(1)).enumerate().for_each(|(row, line)| {
            for column in 0..w {
                let mut sum = [0.0; 3];
                for sy in 0..n {
                    for sx in 0..n {
                        let u = column as f64 + (f64::from(sx) + 0.5) / f64::from(n);
                        let v = row as f64 + (f64::from(sy) + 0.5) / f64::from(n);
                        let (origin, dir) = camera_ray(intrinsics, world_from_camera, u, v);
                        let c = self.shade(&origin, &dir, &sun, options, footprint_per_m);
                        for k in 0..3 {
                            sum[k] += c[k];
                        }
                    }
                }
                for k in 0..3 {
                    let srgb = linear_to_srgb((sum[k] / samples).clamp(0.0, 1.0));
                    line[3 * column + k] = (srgb * 255.0).round().clamp(0.0, 255.0) as u8;
                }
            }
        });
        image::RgbImage::from_raw(intrinsics.width_px, intrinsics.height_px, bytes)
            .unwrap_or_else(|| image::RgbImage::new(0, 0))
    }

    /// Depth along the optical axis and the part seen, at every pixel centre.
    pub fn render_depth(&self, intrinsics: &CameraIntrinsics, world_from_camera: &Isometry3<f64>) -> DepthImage {
        let (w, h) = (intrinsics.width_px as usize, intrinsics.height_px as usize);
        let forward = world_from_camera.rotation * Vector3::z();
        let pixels: Vec<(f32, Option<u32>)> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let (u, v) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                let (origin, dir) = camera_ray(intrinsics, world_from_camera, u, v);
                match self.raycast(&origin, &dir) {
                    Some(hit) => ((hit.distance_m * dir.dot(&forward)) as f32, hit.part_index.map(|p| p as u32)),
                    None => (f32::INFINITY, None),
                }
            })
            .collect();
        DepthImage {
            width_px: intrinsics.width_px,
            height_px: intrinsics.height_px,
            depth_m: pixels.iter().map(|p| p.0).collect(),
            part_index: pixels.iter().map(|p| p.1).collect(),
        }
    }

    /// Linear radiance along one ray.
    /// `footprint_per_m`: width of the sample's footprint per metre of distance (1 / (fx · n)).
    fn shade(
        &self,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        sun: &Vector3<f64>,
        o: &RenderOptions,
        footprint_per_m: f64,
    ) -> [f64; 3] {
        let Some((hit, triangle)) = self.trace(origin, dir, o.max_distance_m) else {
            return sky_linear(dir);
        };
        let albedo = match (hit.part_index, triangle) {
            (Some(index), Some(tri)) => {
                let part = &self.parts()[index];
                let uv = self.triangles[tri.triangle].uv.map(|uv| {
                    let w0 = 1.0 - tri.u - tri.v;
                    [0, 1].map(|k| w0 * uv[0][k] + tri.u * uv[1][k] + tri.v * uv[2][k])
                });
                part.material.albedo(&(part.part_from_world * hit.point), uv, hit.distance_m * footprint_per_m)
            }
            _ => self.ground.albedo(&hit.point, None, hit.distance_m * footprint_per_m),
        };
        let n = hit.normal;
        let cos_sun = n.dot(sun).max(0.0);
        let lit = cos_sun > 0.0 && !(o.shadows && self.occluded(&(hit.point + n * 1e-6), sun, f64::INFINITY));
        let direct = if lit { o.sun_irradiance * cos_sun } else { 0.0 };
        let irradiance = direct + o.sky_irradiance * (0.75 + 0.25 * n.z) + o.bounce_irradiance * (1.0 - n.z) / 2.0;
        albedo.map(|a| a * irradiance)
    }
}

/// World-frame ray through image point (u, v) in pixels (pixel centres at +½).
pub fn camera_ray(
    intrinsics: &CameraIntrinsics,
    world_from_camera: &Isometry3<f64>,
    u_px: f64,
    v_px: f64,
) -> (Point3<f64>, Vector3<f64>) {
    let d_camera =
        Vector3::new((u_px - intrinsics.cx_px) / intrinsics.fx_px, (v_px - intrinsics.cy_px) / intrinsics.fy_px, 1.0);
    let d = world_from_camera.rotation * d_camera.normalize();
    (Point3::from(world_from_camera.translation.vector), d)
}

/// A camera pose (OpenCV axes) at `eye` looking at `target` with the image's
/// up towards world +z; `None` when the two coincide or the view is vertical.
pub fn world_from_camera_looking_at(eye: &Point3<f64>, target: &Point3<f64>) -> Option<Isometry3<f64>> {
    let forward = (target - eye).try_normalize(1e-12)?;
    let right = forward.cross(&Vector3::z()).try_normalize(1e-9)?;
    let down = forward.cross(&right);
    let rotation = nalgebra::Rotation3::from_basis_unchecked(&[right, down, forward]);
    Some(Isometry3::from_parts(nalgebra::Translation3::from(eye.coords), rotation.into()))
}

/// The structure's bounding-sphere centre and radius, metres, and the
/// camera's half field of view across the shorter image side, radians.
pub fn framing(scene: &Scene, intrinsics: &CameraIntrinsics) -> (Point3<f64>, f64, f64) {
    let (min, max) = scene.bounds();
    let half_fov =
        (f64::from(intrinsics.height_px.min(intrinsics.width_px)) / 2.0 / intrinsics.fy_px.max(intrinsics.fx_px))
            .atan();
    (nalgebra::center(&min, &max), (max - min).norm() / 2.0, half_fov)
}

/// A pose on an orbit about the structure that frames it: at the height of
/// its centre, `azimuth_deg` clockwise from north as seen from the centre,
/// far enough that its bounding sphere fills ~80 % of the shorter image side.
pub fn orbit_pose(scene: &Scene, intrinsics: &CameraIntrinsics, azimuth_deg: f64) -> Option<Isometry3<f64>> {
    let (centre, radius_m, half_fov) = framing(scene, intrinsics);
    let distance_m = radius_m / (0.8 * half_fov).tan().max(1e-6);
    let az = azimuth_deg.to_radians();
    let eye = centre + Vector3::new(az.sin(), az.cos(), 0.25) * distance_m;
    world_from_camera_looking_at(&eye, &centre)
}
