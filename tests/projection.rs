//! An independent read-back of a capture's `transforms.json`: the
//! simulator's ground-truth mesh, projected into an image with the pose and
//! intrinsics written there (nerfstudio's OpenGL camera-to-world, as a
//! NeRF tool would read it), must land on the object the camera rendered.
//!
//! "The object the camera rendered" is the simulator's part mask for the
//! image, drawn from the true camera pose in its `truth.json`. Every point
//! of the surface projects inside the silhouette (the object hides its own
//! back, it does not leave it), so a right pose puts nearly every vertex on
//! the mask and a pose off by a degree or two does not.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, UnitQuaternion, Vector3};
use twinspect::capture::dataset::{Dataset, image_relative_path};
use twinspect_sim::world::render::DepthImage;
use twinspect_sim::world::{CameraIntrinsics, Scene};

/// Pixels around a projected vertex searched for the mask: the mesh's
/// silhouette vertices sit on the mask's edge, where pixel centres decide,
/// and a tag is only as good as the navigation (a 4 cm GNSS error moves a
/// point ~4 px at the tower's 5 m standoff with fx = 480 px). A 2° error
/// moves it ~17 px.
const SEARCH_RADIUS_PX: i64 = 4;

#[derive(serde::Deserialize)]
struct TruthFrame {
    image_index: i32,
    position_enu_m: [f64; 3],
    right_enu: [f64; 3],
    down_enu: [f64; 3],
    forward_enu: [f64; 3],
}

#[derive(serde::Deserialize)]
struct TruthFile {
    frames: Vec<TruthFrame>,
}

/// One image of the check.
#[derive(Debug)]
pub struct Projected {
    /// `file_path` in transforms.json.
    pub file_path: String,
    /// Mesh vertices in front of the camera and inside the image.
    pub in_view: usize,
    /// Of those, the fraction on (or within a pixel of) the rendered object.
    pub on_object: f64,
}

/// The camera-from-world transform (OpenCV axes) of a nerfstudio
/// `transform_matrix` (camera-to-world, OpenGL axes: x right, y up, z back).
fn opencv_camera_from_world(transform_matrix: &Matrix4<f64>) -> Isometry3<f64> {
    let rotation = transform_matrix.fixed_view::<3, 3>(0, 0).into_owned();
    let opengl_from_opencv = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let world_from_camera = Isometry3::from_parts(
        Vector3::new(transform_matrix[(0, 3)], transform_matrix[(1, 3)], transform_matrix[(2, 3)]).into(),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&(rotation * opengl_from_opencv))),
    );
    world_from_camera.inverse()
}

/// The object's mask as the simulator rendered it for `truth`.
fn rendered_mask(scene: &Scene, intrinsics: &CameraIntrinsics, truth: &TruthFrame) -> DepthImage {
    let columns = Matrix3::from_columns(&[
        Vector3::from(truth.right_enu),
        Vector3::from(truth.down_enu),
        Vector3::from(truth.forward_enu),
    ]);
    let world_from_camera = Isometry3::from_parts(
        Vector3::from(truth.position_enu_m).into(),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&columns)),
    );
    scene.render_depth(intrinsics, &world_from_camera)
}

fn on_mask(mask: &DepthImage, u: f64, v: f64) -> bool {
    let (column, row) = (u.floor() as i64, v.floor() as i64);
    (-SEARCH_RADIUS_PX..=SEARCH_RADIUS_PX).any(|dv| {
        (-SEARCH_RADIUS_PX..=SEARCH_RADIUS_PX).any(|du| {
            let (c, r) = (column + du, row + dv);
            c >= 0
                && r >= 0
                && c < i64::from(mask.width_px)
                && r < i64::from(mask.height_px)
                && mask.part_index[(r * i64::from(mask.width_px) + c) as usize].is_some()
        })
    })
}

/// Projects `scene`'s vertices into `count` frames of the dataset in
/// `dataset_dir` (spread over the flight), with `transforms.json`'s poses
/// and intrinsics turned by `perturb` (the identity for the real check).
pub fn project_truth_mesh(
    dataset_dir: &Path,
    image_dir: &Path,
    scene: &Scene,
    count: usize,
    perturb: &UnitQuaternion<f64>,
) -> Vec<Projected> {
    let transforms: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dataset_dir.join("transforms.json")).unwrap()).unwrap();
    let truth: TruthFile =
        serde_json::from_str(&std::fs::read_to_string(image_dir.join("truth.json")).unwrap()).unwrap();
    let dataset = Dataset::resume(dataset_dir, None).unwrap();
    let number = |key: &str| transforms[key].as_f64().unwrap_or_else(|| panic!("transforms.json: no {key}"));
    let intrinsics = CameraIntrinsics {
        width_px: number("w") as u32,
        height_px: number("h") as u32,
        fx_px: number("fl_x"),
        fy_px: number("fl_y"),
        cx_px: number("cx"),
        cy_px: number("cy"),
    };
    // The vertices and every triangle's centroid (faces, not only corners).
    let mesh = scene.mesh();
    let centroids = mesh.triangles.iter().map(|t| {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize].coords);
        Point3::from((a + b + c) / 3.0)
    });
    let vertices: Vec<Point3<f64>> = mesh.positions.iter().copied().chain(centroids).collect();
    let frames = transforms["frames"].as_array().unwrap();
    let step = (frames.len() / count.max(1)).max(1);
    frames
        .iter()
        .step_by(step)
        .take(count)
        .map(|f| {
            let file_path = f["file_path"].as_str().unwrap().to_owned();
            let rows: Vec<Vec<f64>> = serde_json::from_value(f["transform_matrix"].clone()).unwrap();
            let matrix = Matrix4::from_fn(|r, c| rows[r][c]);
            let camera_from_world = perturb * opencv_camera_from_world(&matrix);
            let record = dataset
                .frames()
                .iter()
                .find(|r| image_relative_path(r.capture_index) == file_path)
                .unwrap_or_else(|| panic!("{file_path} is in no journal frame"));
            let truth_frame = truth.frames.iter().find(|t| t.image_index == record.image_index).unwrap();
            let mask = rendered_mask(scene, &intrinsics, truth_frame);
            let (mut in_view, mut on) = (0, 0);
            for vertex in &vertices {
                let p = camera_from_world * vertex;
                if p.z <= 0.05 {
                    continue;
                }
                let u = intrinsics.cx_px + intrinsics.fx_px * p.x / p.z;
                let v = intrinsics.cy_px + intrinsics.fy_px * p.y / p.z;
                if u < 0.0 || v < 0.0 || u >= f64::from(intrinsics.width_px) || v >= f64::from(intrinsics.height_px) {
                    continue;
                }
                in_view += 1;
                on += usize::from(on_mask(&mask, u, v));
            }
            Projected { file_path, in_view, on_object: on as f64 / in_view.max(1) as f64 }
        })
        .collect()
}
