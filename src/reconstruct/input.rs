//! A capture as reconstruction reads it: any nerfstudio-style
//! `transforms.json` — ours, or a third party's such as instant-ngp's —
//! with intrinsics shared at the top level or per frame, OPENCV radial and
//! tangential distortion (`k1 k2 p1 p2`, undone here so the rest of the
//! pipeline sees pinhole images), no `camera_model` key needed, and
//! OpenGL camera-to-world matrices (x right, y up, z backwards).
//!
//! Frames whose image is missing or unreadable are skipped with a reason;
//! a dataset with no usable frame is an error naming the file.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Point2, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde_json::Value;

/// A pinhole camera (OpenCV axes: x right, y down, z forward; pixel
/// centres at +½).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Focal length along x, pixels.
    pub fx_px: f64,
    /// Focal length along y, pixels.
    pub fy_px: f64,
    /// Principal point column, pixels.
    pub cx_px: f64,
    /// Principal point row, pixels.
    pub cy_px: f64,
}

impl Pinhole {
    /// Pixel of a point in camera coordinates (z > 0).
    pub fn project(&self, p: &Vector3<f64>) -> Point2<f64> {
        Point2::new(self.cx_px + self.fx_px * p.x / p.z, self.cy_px + self.fy_px * p.y / p.z)
    }

    /// The camera-frame direction through pixel `(u, v)` with z = 1.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx_px) / self.fx_px, (v - self.cy_px) / self.fy_px, 1.0)
    }

    /// The intrinsic matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0)
    }

    /// The same camera with the image scaled by `factor`.
    pub fn scaled(&self, factor: f64, width_px: u32, height_px: u32) -> Pinhole {
        Pinhole {
            width_px,
            height_px,
            fx_px: self.fx_px * factor,
            fy_px: self.fy_px * factor,
            cx_px: self.cx_px * factor,
            cy_px: self.cy_px * factor,
        }
    }
}

/// OpenCV's radial-tangential distortion (k1, k2, p1, p2).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Radial, r².
    pub k1: f64,
    /// Radial, r⁴.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
}

impl Distortion {
    /// Whether every coefficient is zero.
    pub fn is_none(&self) -> bool {
        *self == Distortion::default()
    }

    /// The distorted normalised coordinates of undistorted `(x, y)`.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }
}

/// One usable frame.
#[derive(Debug, Clone)]
pub struct View {
    /// `file_path` as written in transforms.json.
    pub file_path: String,
    /// The frame's index in transforms.json's `frames` list.
    pub frame_index: usize,
    /// The pinhole camera of `gray` and `rgb` (after undistortion and scaling).
    pub camera: Pinhole,
    /// World (the dataset's frame) to camera, OpenCV axes.
    pub camera_from_world: Isometry3<f64>,
    /// Luminance in [0, 1], row-major.
    pub gray: Vec<f32>,
    /// Colour, row-major.
    pub rgb: Vec<[u8; 3]>,
}

impl View {
    /// The camera centre in the world.
    pub fn centre(&self) -> Vector3<f64> {
        self.camera_from_world.inverse().translation.vector
    }

    /// The optical axis in the world.
    pub fn forward(&self) -> Vector3<f64> {
        self.camera_from_world.rotation.inverse() * Vector3::z()
    }

    /// The camera's axes in the world, as the columns of a matrix (what
    /// turns a ray in camera coordinates into a world direction).
    pub fn world_from_camera_rotation(&self) -> Matrix3<f64> {
        self.camera_from_world.rotation.inverse().to_rotation_matrix().into_inner()
    }

    /// An imageless view of `camera` at `eye` looking at `target` (image rows
    /// downwards, world z up), for tests of the geometry.
    #[cfg(test)]
    pub(crate) fn looking_at(eye: Vector3<f64>, target: Vector3<f64>, camera: Pinhole) -> View {
        let forward = (target - eye).normalize();
        let up = if forward.z.abs() > 0.99 { Vector3::y() } else { Vector3::z() };
        let right = forward.cross(&up).normalize();
        let down = forward.cross(&right);
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]));
        let world_from_camera =
            Isometry3::from_parts(Translation3::from(eye), UnitQuaternion::from_rotation_matrix(&rotation));
        View {
            file_path: String::new(),
            frame_index: 0,
            camera,
            camera_from_world: world_from_camera.inverse(),
            gray: Vec::new(),
            rgb: Vec::new(),
        }
    }
}

/// The frames read, and those skipped.
#[derive(Debug)]
pub struct Capture {
    /// The transforms file.
    pub transforms_path: PathBuf,
    /// Usable frames.
    pub views: Vec<View>,
    /// `(file_path, reason)` of each frame left out.
    pub skipped: Vec<(String, String)>,
    /// The structure's volume when the capture names it (our
    /// `scene_box_enu_m`: `[min, max]` in the world frame).
    pub scene_box: Option<crate::cloud::Aabb>,
}

/// Why a capture cannot be read at all.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// transforms.json is missing or unreadable.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// transforms.json is not what nerfstudio writes.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field.
        message: String,
    },
    /// Every frame was skipped.
    #[error("{path}: no usable frame ({} skipped; first: {})", skipped.len(), skipped.first().map(|(f, r)| format!("{f}: {r}")).unwrap_or_else(|| "the frames list is empty".into()))]
    NoFrames {
        /// The file.
        path: PathBuf,
        /// Each skipped frame with its reason.
        skipped: Vec<(String, String)>,
    },
}

/// The intrinsics keys of one frame, falling back to the file's top level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Intrinsics {
    /// The pinhole part, in the file's pixels.
    pub camera: Pinhole,
    /// The distortion.
    pub distortion: Distortion,
}

fn number(frame: &Value, top: &Value, key: &str) -> Option<f64> {
    frame.get(key).and_then(Value::as_f64).or_else(|| top.get(key).and_then(Value::as_f64))
}

/// The intrinsics of `frame` (its own keys, else `top`'s), or what is wrong with them.
pub(crate) fn intrinsics_of(frame: &Value, top: &Value) -> Result<Intrinsics, String> {
    let need = |key: &str| number(frame, top, key).ok_or_else(|| format!("no {key:?} (per frame or at the top level)"));
    let (w, h) = (need("w")?, need("h")?);
    if !(w >= 1.0 && h >= 1.0 && w <= 65536.0 && h <= 65536.0) {
        return Err(format!("image size {w} × {h}: expected 1 to 65536 pixels each way"));
    }
    let fl_x = need("fl_x")?;
    let fl_y = number(frame, top, "fl_y").unwrap_or(fl_x);
    let cx = number(frame, top, "cx").unwrap_or(w / 2.0);
    let cy = number(frame, top, "cy").unwrap_or(h / 2.0);
    if ![fl_x, fl_y, cx, cy].iter().all(|v| v.is_finite()) || fl_x <= 0.0 || fl_y <= 0.0 {
        return Err(format!(
            "intrinsics fl_x {fl_x}, fl_y {fl_y}, cx {cx}, cy {cy}: expected finite, focal lengths > 0"
        ));
    }
    let model = frame.get("camera_model").or_else(|| top.get("camera_model")).and_then(Value::as_str);
    if let Some(model) = model
        && model != "OPENCV"
        && model != "PINHOLE"
    {
        return Err(format!("camera_model {model:?}: only OPENCV and PINHOLE are read"));
    }
    let coefficient = |key: &str| number(frame, top, key).unwrap_or(0.0);
    let distortion =
        Distortion { k1: coefficient("k1"), k2: coefficient("k2"), p1: coefficient("p1"), p2: coefficient("p2") };
    Ok(Intrinsics {
        camera: Pinhole { width_px: w as u32, height_px: h as u32, fx_px: fl_x, fy_px: fl_y, cx_px: cx, cy_px: cy },
        distortion,
    })
}

/// World-from-camera (OpenCV axes) of a nerfstudio OpenGL camera-to-world matrix.
pub fn world_from_opencv_camera(matrix: &Matrix4<f64>) -> Result<Isometry3<f64>, String> {
    if matrix.iter().any(|v| !v.is_finite()) {
        return Err("transform_matrix has a non-finite entry".into());
    }
    let rotation = matrix.fixed_view::<3, 3>(0, 0).into_owned();
    // Rotation with a uniform scale (nerfstudio-normalised poses may carry one).
    let scale = rotation.determinant().cbrt();
    if scale.abs() < 1e-9 {
        return Err("transform_matrix's rotation is singular".into());
    }
    let rotation = rotation / scale;
    if (rotation.transpose() * rotation - Matrix3::identity()).norm() > 1e-3 {
        return Err("transform_matrix's upper 3 × 3 is not a rotation".into());
    }
    let opengl_from_opencv = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    Ok(Isometry3::from_parts(
        Translation3::new(matrix[(0, 3)], matrix[(1, 3)], matrix[(2, 3)]),
        nearest_rotation(&(rotation * opengl_from_opencv)),
    ))
}

/// nerfstudio's 4 × 4 camera-to-world (OpenGL axes) of an OpenCV
/// camera-from-world pose: the inverse of [`world_from_opencv_camera`].
pub fn opengl_camera_to_world(camera_from_world: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let world_from_camera = camera_from_world.inverse();
    let opencv_from_opengl = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let r = world_from_camera.rotation.to_rotation_matrix().into_inner() * opencv_from_opengl;
    let t = world_from_camera.translation.vector;
    [
        [r[(0, 0)], r[(0, 1)], r[(0, 2)], t.x],
        [r[(1, 0)], r[(1, 1)], r[(1, 2)], t.y],
        [r[(2, 0)], r[(2, 1)], r[(2, 2)], t.z],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// The rotation nearest a near-orthonormal matrix. nalgebra's
/// `Rotation3::from_matrix` iterates from the identity and stays there for
/// a rotation of exactly 180° (a camera facing the other way), so the
/// iteration starts from the matrix's own quaternion (Shepperd's method).
pub fn nearest_rotation(matrix: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let guess = Rotation3::from_matrix_unchecked(*matrix);
    let guess = UnitQuaternion::from_rotation_matrix(&guess).to_rotation_matrix();
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_eps(matrix, 1e-12, 100, guess))
}

fn matrix_of(frame: &Value) -> Result<Matrix4<f64>, String> {
    let rows = frame.get("transform_matrix").and_then(Value::as_array).ok_or("no transform_matrix")?;
    let mut m = Matrix4::zeros();
    if rows.len() != 4 && rows.len() != 3 {
        return Err(format!("transform_matrix has {} rows: expected 4 (or 3)", rows.len()));
    }
    m[(3, 3)] = 1.0;
    for (r, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|c| c.len() == 4).ok_or("transform_matrix rows must have 4 numbers")?;
        for (c, v) in row.iter().enumerate() {
            m[(r, c)] = v.as_f64().ok_or("transform_matrix holds a non-number")?;
        }
    }
    Ok(m)
}

/// Reads `transforms.json` in `dir` and every frame's image, scaled so its
/// longer side is at most `max_side_px` (and undistorted).
pub fn read_capture(dir: &Path, max_side_px: u32) -> Result<Capture, InputError> {
    read_capture_from(dir, "transforms.json", max_side_px)
}

/// As [`read_capture`], from a transforms file of another name in `dir`
/// (image paths stay relative to `dir`).
pub fn read_capture_from(dir: &Path, transforms_name: &str, max_side_px: u32) -> Result<Capture, InputError> {
    let transforms_path = dir.join(transforms_name);
    let text = std::fs::read_to_string(&transforms_path)
        .map_err(|source| InputError::Read { path: transforms_path.clone(), source })?;
    let format = |message: String| InputError::Format { path: transforms_path.clone(), message };
    let top: Value = serde_json::from_str(&text).map_err(|e| format(format!("not JSON: {e}")))?;
    let frames = top.get("frames").and_then(Value::as_array).ok_or_else(|| format("no \"frames\" list".into()))?;
    let results: Vec<Result<View, (String, String)>> = frames
        .par_iter()
        .enumerate()
        .map(|(i, frame)| {
            let file_path = frame.get("file_path").and_then(Value::as_str).map(str::to_owned);
            let name = file_path.clone().unwrap_or_else(|| format!("frame {i}"));
            let fail = |reason: String| (name.clone(), reason);
            let file_path = file_path.ok_or_else(|| fail("no file_path".into()))?;
            let intrinsics = intrinsics_of(frame, &top).map_err(fail)?;
            let world_from_camera = matrix_of(frame).and_then(|m| world_from_opencv_camera(&m)).map_err(fail)?;
            let image = read_image(&dir.join(&file_path)).map_err(fail)?;
            if image.width() != intrinsics.camera.width_px || image.height() != intrinsics.camera.height_px {
                return Err(fail(format!(
                    "the image is {} × {} px, transforms.json says {} × {}",
                    image.width(),
                    image.height(),
                    intrinsics.camera.width_px,
                    intrinsics.camera.height_px
                )));
            }
            let (camera, rgb) = prepare(&image, &intrinsics, max_side_px);
            let gray = rgb
                .iter()
                .map(|p| (0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0)
                .collect();
            Ok(View { file_path, frame_index: i, camera, camera_from_world: world_from_camera.inverse(), gray, rgb })
        })
        .collect();
    let mut views = Vec::new();
    let mut skipped = Vec::new();
    for result in results {
        match result {
            Ok(v) => views.push(v),
            Err(s) => skipped.push(s),
        }
    }
    if views.is_empty() {
        return Err(InputError::NoFrames { path: transforms_path, skipped });
    }
    let scene_box = match top.get("scene_box_enu_m") {
        None => None,
        Some(value) => Some(scene_box_of(value).map_err(|m| format(format!("scene_box_enu_m: {m}")))?),
    };
    Ok(Capture { transforms_path, views, skipped, scene_box })
}

fn scene_box_of(value: &Value) -> Result<crate::cloud::Aabb, String> {
    let corners: [[f64; 3]; 2] =
        serde_json::from_value(value.clone()).map_err(|_| "expected [[min_x, min_y, min_z], [max_x, max_y, max_z]]")?;
    let [min, max] = corners.map(nalgebra::Point3::from);
    if (0..3).all(|k| min[k].is_finite() && max[k].is_finite() && min[k] < max[k]) {
        Ok(crate::cloud::Aabb { min, max })
    } else {
        Err(format!("{corners:?}: expected finite corners with min < max"))
    }
}

fn read_image(path: &Path) -> Result<image::RgbImage, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    // A decoder panic on a hostile file must not end the reconstruction.
    let decoded = std::panic::catch_unwind(|| image::load_from_memory(&bytes));
    match decoded {
        Ok(Ok(image)) => Ok(image.to_rgb8()),
        Ok(Err(e)) => Err(format!("{}: {e}", path.display())),
        Err(_) => Err(format!("{}: the image decoder failed", path.display())),
    }
}

/// Undistorts (when needed) and scales an image onto a pinhole camera with
/// the same focal lengths and principal point, bilinearly.
fn prepare(image: &image::RgbImage, intrinsics: &Intrinsics, max_side_px: u32) -> (Pinhole, Vec<[u8; 3]>) {
    let source = intrinsics.camera;
    let longest = source.width_px.max(source.height_px);
    let factor = if longest > max_side_px { f64::from(max_side_px) / f64::from(longest) } else { 1.0 };
    let (w, h) = (
        ((f64::from(source.width_px) * factor).round() as u32).max(1),
        ((f64::from(source.height_px) * factor).round() as u32).max(1),
    );
    let target = source.scaled(factor, w, h);
    if factor == 1.0 && intrinsics.distortion.is_none() {
        return (target, image.pixels().map(|p| p.0).collect());
    }
    // Supersample when shrinking, so the result is not aliased.
    let taps = (1.0 / factor).ceil().clamp(1.0, 4.0) as u32;
    let mut out = Vec::with_capacity((w * h) as usize);
    for row in 0..h {
        for column in 0..w {
            let mut sum = [0.0f64; 3];
            for sy in 0..taps {
                for sx in 0..taps {
                    let u = f64::from(column) + (f64::from(sx) + 0.5) / f64::from(taps);
                    let v = f64::from(row) + (f64::from(sy) + 0.5) / f64::from(taps);
                    let ray = target.ray(u, v);
                    let (xd, yd) = intrinsics.distortion.apply(ray.x, ray.y);
                    let (us, vs) = (source.cx_px + source.fx_px * xd, source.cy_px + source.fy_px * yd);
                    let c = bilinear_rgb(image, us - 0.5, vs - 0.5);
                    for k in 0..3 {
                        sum[k] += c[k];
                    }
                }
            }
            let n = f64::from(taps * taps);
            out.push([0, 1, 2].map(|k| (sum[k] / n).round().clamp(0.0, 255.0) as u8));
        }
    }
    (target, out)
}

fn bilinear_rgb(image: &image::RgbImage, x: f64, y: f64) -> [f64; 3] {
    let (w, h) = (image.width() as i64, image.height() as i64);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let at = |xi: i64, yi: i64| {
        let p = image.get_pixel(xi.clamp(0, w - 1) as u32, yi.clamp(0, h - 1) as u32).0;
        [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]
    };
    let (x0, y0) = (x0 as i64, y0 as i64);
    let (a, b, c, d) = (at(x0, y0), at(x0 + 1, y0), at(x0, y0 + 1), at(x0 + 1, y0 + 1));
    [0, 1, 2].map(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_png(path: &Path, w: u32, h: u32) {
        let image = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7 % 256) as u8, (y * 5 % 256) as u8, 90]));
        image.save(path).unwrap();
    }

    #[test]
    fn an_opengl_camera_looking_along_minus_z_is_an_opencv_camera_looking_along_its_forward() {
        // Identity camera-to-world: OpenGL camera looks down -Z, y up.
        let world_from_camera = world_from_opencv_camera(&Matrix4::identity()).unwrap();
        let forward = world_from_camera.rotation * Vector3::z();
        let down = world_from_camera.rotation * Vector3::y();
        assert!((forward - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!((down - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn a_camera_turned_half_way_round_keeps_its_rotation() {
        let half_turn = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, -1.0));
        let q = nearest_rotation(&half_turn);
        assert!((q.to_rotation_matrix().into_inner() - half_turn).norm() < 1e-12);
    }

    #[test]
    fn shared_and_per_frame_intrinsics_are_read_and_bad_frames_are_skipped_with_reasons() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("images")).unwrap();
        write_png(&dir.path().join("images/a.png"), 40, 30);
        write_png(&dir.path().join("images/b.png"), 20, 10);
        let identity = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 2.0], [0.0, 0.0, 0.0, 1.0]];
        let transforms = serde_json::json!({
            "fl_x": 50.0, "w": 40, "h": 30, "scene_box_enu_m": [[-1, -2, 0], [1, 2, 3]],
            "frames": [
                {"file_path": "images/a.png", "transform_matrix": identity},
                {"file_path": "images/b.png", "transform_matrix": identity, "w": 20, "h": 10, "fl_x": 25.0, "fl_y": 26.0},
                {"file_path": "images/missing.png", "transform_matrix": identity},
                {"file_path": "images/a.png"},
            ]
        });
        std::fs::write(dir.path().join("transforms.json"), transforms.to_string()).unwrap();
        let capture = read_capture(dir.path(), 1000).unwrap();
        assert_eq!(capture.views.len(), 2);
        assert_eq!(capture.scene_box.map(|b| (b.min.y, b.max.z)), Some((-2.0, 3.0)));
        assert_eq!(capture.views[0].camera.cx_px, 20.0);
        assert_eq!((capture.views[1].camera.fx_px, capture.views[1].camera.fy_px), (25.0, 26.0));
        assert!((capture.views[0].centre() - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-12);
        let reasons: Vec<&str> = capture.skipped.iter().map(|(_, r)| r.as_str()).collect();
        assert!(reasons[0].contains("missing.png"), "{reasons:?}");
        assert!(reasons[1].contains("transform_matrix"), "{reasons:?}");
    }

    #[test]
    fn a_capture_with_no_usable_frame_is_an_error_naming_the_file_and_the_first_reason() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("transforms.json"), r#"{"fl_x": 10, "w": 4, "h": 4, "frames": []}"#).unwrap();
        let error = read_capture(dir.path(), 100).unwrap_err().to_string();
        assert!(error.contains("transforms.json") && error.contains("no usable frame"), "{error}");
        std::fs::write(dir.path().join("transforms.json"), r#"{"frames": [{"file_path": "x.png"}]}"#).unwrap();
        let error = read_capture(dir.path(), 100).unwrap_err().to_string();
        assert!(error.contains("x.png") && error.contains("\"w\""), "{error}");
    }

    #[test]
    fn undistortion_maps_each_pinhole_pixel_to_where_the_lens_put_it() {
        let d = Distortion { k1: 0.1, k2: -0.05, p1: 0.001, p2: -0.002 };
        // At the centre nothing moves; off-centre the radial term grows.
        assert_eq!(d.apply(0.0, 0.0), (0.0, 0.0));
        let (x, _) = d.apply(0.5, 0.0);
        assert!(x > 0.5 && x < 0.52, "{x}");
        assert!(Distortion::default().is_none() && !d.is_none());
    }
}
