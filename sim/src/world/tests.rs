//! Tests of the world as a whole: the shipped scenes, the renderer's
//! pictures, the change ground truth and scene-file errors. Unit tests of
//! the BVH, meshes, mesh files and textures sit beside their code.

use std::path::Path;

use nalgebra::{Isometry3, Point3, Vector3};

use super::*;

const BOX_SCENE: &str = r#"
name = "one-box"
origin = { lat_deg = 47.0, lon_deg = 8.0, alt_amsl_m = 400.0 }
[materials.red]
base_colour = [0.9, 0.1, 0.1]
texture = { kind = "noise", scale_m = 0.05 }
[[part]]
name = "box"
shape = { kind = "box", size_m = [1.0, 1.0, 1.0] }
material = "red"
position_m = [0.0, 0.0, 2.0]
"#;

fn box_scene() -> Scene {
    let dir = std::env::temp_dir();
    SceneSpec::parse(BOX_SCENE, Path::new("one-box.toml"), &dir).unwrap().build(Variant::Reference).unwrap()
}

/// A camera 5 m south of the box centre, looking north.
fn camera_facing_box() -> (CameraIntrinsics, Isometry3<f64>) {
    let eye = Point3::new(0.0, -5.0, 2.0);
    (CameraIntrinsics::sim_at(160, 120), world_from_camera_looking_at(&eye, &Point3::new(0.0, 0.0, 2.0)).unwrap())
}

fn luminance(p: &image::Rgb<u8>) -> f64 {
    0.2126 * f64::from(p[0]) + 0.7152 * f64::from(p[1]) + 0.0722 * f64::from(p[2])
}

#[test]
fn every_builtin_scene_builds_both_variants_at_its_documented_size() {
    // (name, extent east/north/up in metres, ± tolerance)
    let expected = [("tower", [2.9, 2.9, 10.1], 0.5), ("dog", [2.4, 0.7, 1.8], 0.15), ("chair", [0.9, 0.8, 1.7], 0.15)];
    for (name, extent, tolerance_m) in expected {
        let reference = Scene::builtin(name, Variant::Reference).unwrap();
        let damaged = Scene::builtin(name, Variant::Damaged).unwrap();
        for (scene, variant) in [(&reference, Variant::Reference), (&damaged, Variant::Damaged)] {
            assert_eq!(scene.name(), name);
            assert_eq!(scene.variant(), variant);
            assert!(scene.triangle_count() > 100, "{name}: only {} triangles", scene.triangle_count());
            let (min, _) = scene.bounds();
            assert!(min.z >= -1e-9, "{name} {variant:?}: structure below the ground ({} m)", min.z);
            let o = scene.origin();
            assert!((o.lat_deg - 47.3977).abs() < 0.01 && (o.lon_deg - 8.5456).abs() < 0.01);
        }
        let (min, max) = reference.bounds();
        let size = max - min;
        for k in 0..3 {
            assert!(
                (size[k] - extent[k]).abs() <= tolerance_m,
                "{name}: extent {size:?} m, expected about {extent:?} m"
            );
        }
    }
}

#[test]
fn scene_files_on_disk_load_the_same_as_the_builtin_copies() {
    for name in BUILTIN_SCENES {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes").join(format!("{name}.toml"));
        let from_disk = Scene::load(&path, Variant::Damaged).unwrap();
        let builtin = Scene::builtin(name, Variant::Damaged).unwrap();
        assert_eq!(from_disk.triangle_count(), builtin.triangle_count());
        assert_eq!(from_disk.bounds(), builtin.bounds());
    }
    let err = Scene::builtin("bridge", Variant::Reference).unwrap_err().to_string();
    assert!(err.contains("bridge") && err.contains("tower"), "{err}");
}

#[test]
fn the_pixel_at_the_projected_centre_of_a_box_shows_the_box_and_the_top_corner_shows_sky() {
    let scene = box_scene();
    let (camera, pose) = camera_facing_box();
    let image = scene.render(&camera, &pose, &RenderOptions::default());
    let centre = image.get_pixel(80, 60);
    assert!(centre[0] > 2 * centre[1].max(centre[2]), "centre pixel {centre:?} is not the red box");
    let sky = image.get_pixel(0, 0);
    assert!(sky[2] > sky[0] && sky[2] > 150, "top-left pixel {sky:?} is not sky");
    let ground = image.get_pixel(80, 119);
    assert!(ground[1] >= ground[2], "bottom pixel {ground:?} is not the ground");
    let depth = scene.render_depth(&camera, &pose);
    let d = depth.at(80, 60).unwrap();
    assert!((f64::from(d) - 4.5).abs() < 0.01, "depth at the box face {d} m, expected 4.5 m");
    assert_eq!(depth.part_index[60 * 160 + 80], Some(0));
    assert!(depth.at(0, 0).unwrap().is_infinite());
}

#[test]
fn raycasts_report_distance_normal_and_part_and_miss_into_the_sky() {
    let scene = box_scene();
    let hit = scene.raycast(&Point3::new(0.0, -5.0, 2.1), &Vector3::new(0.0, 2.0, 0.0)).unwrap();
    assert!((hit.distance_m - 4.5).abs() < 1e-9);
    assert!((hit.point - Point3::new(0.0, -0.5, 2.1)).norm() < 1e-9);
    assert!((hit.normal - -Vector3::y()).norm() < 1e-9);
    assert_eq!(hit.part_index, Some(0));
    assert_eq!(scene.raycast(&Point3::new(0.0, -5.0, 2.0), &Vector3::z()), None);
    let ground = scene.raycast(&Point3::new(3.0, 0.0, 2.0), &Vector3::new(0.0, 1.0, -1.0)).unwrap();
    assert_eq!(ground.part_index, None);
    assert!(
        (ground.point - Point3::new(3.0, 2.0, 0.0)).norm() < 1e-9 && (ground.distance_m - 8f64.sqrt()).abs() < 1e-9
    );
    assert_eq!(scene.raycast(&Point3::origin(), &Vector3::zeros()), None);
    let (min, max) = scene.bounds();
    assert!((min - Point3::new(-0.5, -0.5, 1.5)).norm() < 1e-12 && (max - Point3::new(0.5, 0.5, 2.5)).norm() < 1e-12);
}

#[test]
fn the_damaged_render_differs_from_the_reference_only_where_changed_parts_project() {
    let options = RenderOptions { shadows: false, ..RenderOptions::default() };
    for name in BUILTIN_SCENES {
        let truth = ChangeTruth::builtin(name).unwrap();
        let camera = CameraIntrinsics::sim_at(320, 240);
        for azimuth_deg in [30.0, 200.0] {
            let pose = orbit_pose(&truth.reference, &camera, azimuth_deg).unwrap();
            let (a, b) =
                (truth.reference.render(&camera, &pose, &options), truth.damaged.render(&camera, &pose, &options));
            let changed_at = |scene: &Scene| -> Vec<bool> {
                let depth = scene.render_depth(&camera, &pose);
                depth.part_index.iter().map(|p| p.is_some_and(|i| scene.parts()[i as usize].is_changed())).collect()
            };
            let (ma, mb) = (changed_at(&truth.reference), changed_at(&truth.damaged));
            let (w, h) = (320_i64, 240_i64);
            let near_change = |x: i64, y: i64| {
                (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| {
                        let (u, v) = (x + dx, y + dy);
                        (0..w).contains(&u)
                            && (0..h).contains(&v)
                            && (ma[(v * w + u) as usize] || mb[(v * w + u) as usize])
                    })
                })
            };
            let (mut inside, mut outside) = (0, 0);
            for y in 0..h {
                for x in 0..w {
                    if a.get_pixel(x as u32, y as u32) != b.get_pixel(x as u32, y as u32) {
                        if near_change(x, y) { inside += 1 } else { outside += 1 }
                    }
                }
            }
            assert_eq!(outside, 0, "{name} at {azimuth_deg}°: {outside} pixels changed away from the changed parts");
            assert!(inside > 20, "{name} at {azimuth_deg}°: the change shows in only {inside} pixels");
        }
    }
}

#[test]
fn renders_are_textured_on_the_structure_and_never_black() {
    for name in BUILTIN_SCENES {
        let scene = Scene::builtin(name, Variant::Reference).unwrap();
        let camera = CameraIntrinsics::sim_at(320, 240);
        // From the south-east at a typical standoff (the tower: its panels and upper members).
        let (target, distance_m) = match name {
            "tower" => (Point3::new(0.0, 0.0, 7.8), 5.0),
            _ => (nalgebra::center(&scene.bounds().0, &scene.bounds().1), 3.5),
        };
        let eye = target + Vector3::new(0.7, -0.7, 0.2).normalize() * distance_m;
        let pose = world_from_camera_looking_at(&eye, &target).unwrap();
        let image = scene.render(&camera, &pose, &RenderOptions::default());
        let depth = scene.render_depth(&camera, &pose);
        let (w, h) = (320_i64, 240_i64);
        let on_structure = |x: i64, y: i64| depth.part_index[(y * w + x) as usize];
        let (mut interior, mut textured) = (0, 0);
        for y in 2..h - 2 {
            for x in 2..w - 2 {
                // Only 5 × 5 windows inside one part, so edges do not count as texture.
                let part = on_structure(x, y);
                if part.is_none() || (-2..=2).any(|dy| (-2..=2).any(|dx| on_structure(x + dx, y + dy) != part)) {
                    continue;
                }
                let values: Vec<f64> = (-2..=2)
                    .flat_map(|dy| (-2..=2).map(move |dx| (dx, dy)))
                    .map(|(dx, dy)| luminance(image.get_pixel((x + dx) as u32, (y + dy) as u32)))
                    .collect();
                let mean = values.iter().sum::<f64>() / 25.0;
                let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 25.0).sqrt();
                interior += 1;
                if std > 1.5 {
                    textured += 1;
                }
            }
        }
        assert!(interior > 500, "{name}: only {interior} interior structure pixels in view");
        let fraction = f64::from(textured) / f64::from(interior);
        assert!(fraction > 0.8, "{name}: only {:.0} % of structure windows are textured", fraction * 100.0);
        let darkest = image.pixels().map(|p| p.0.into_iter().max().unwrap_or(0)).min().unwrap();
        assert!(darkest >= 12, "{name}: a pixel is nearly black (brightest channel {darkest})");
    }
}

#[test]
fn rendering_is_deterministic_across_runs_and_thread_counts() {
    let scene = Scene::builtin("dog", Variant::Reference).unwrap();
    let camera = CameraIntrinsics::sim_at(160, 120);
    let pose = orbit_pose(&scene, &camera, 75.0).unwrap();
    let options = RenderOptions { supersampling: 2, ..RenderOptions::default() };
    let first = scene.render(&camera, &pose, &options);
    let second = scene.render(&camera, &pose, &options);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let single = pool.install(|| scene.render(&camera, &pose, &options));
    assert_eq!(first.as_raw(), second.as_raw());
    assert_eq!(first.as_raw(), single.as_raw());
    let plain = scene.render(&camera, &pose, &RenderOptions::default());
    assert_ne!(first.as_raw(), plain.as_raw(), "supersampling should change edge pixels");
}

#[test]
fn the_default_camera_has_the_documented_focal_length_and_validates() {
    let c = CameraIntrinsics::sim_default();
    assert_eq!((c.width_px, c.height_px), (640, 480));
    assert!((c.fx_px - 480.0).abs() < 1e-9 && (c.fy_px - 480.0).abs() < 1e-9);
    assert!((c.cx_px - 320.0).abs() < 1e-9 && (c.cy_px - 240.0).abs() < 1e-9);
    assert!((CameraIntrinsics::sim_at(320, 240).fx_px - 240.0).abs() < 1e-9);
    assert!(c.validate().is_ok());
    let bad = CameraIntrinsics { fx_px: 0.0, ..c };
    assert!(bad.validate().unwrap_err().to_string().contains("fx_px"));
    // Rendering with it does not panic and keeps the requested size.
    let image = box_scene().render(
        &CameraIntrinsics { width_px: 8, height_px: 6, ..bad },
        &Isometry3::identity(),
        &RenderOptions::default(),
    );
    assert_eq!((image.width(), image.height()), (8, 6));
}

#[test]
fn the_truth_export_writes_binary_plys_with_the_scene_counts_and_lists_the_three_tower_changes() {
    let dir = tempfile::tempdir().unwrap();
    let truth = export_truth("tower", dir.path()).unwrap();
    let expected = [
        ("reference.ply", truth.reference.mesh()),
        ("damaged.ply", truth.damaged.mesh()),
        ("changed_reference.ply", truth.changed_reference_mesh()),
        ("changed_damaged.ply", truth.changed_damaged_mesh()),
    ];
    for (file, mesh) in &expected {
        let bytes = std::fs::read(dir.path().join(file)).unwrap();
        let end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let header = std::str::from_utf8(&bytes[..end]).unwrap();
        let lines: Vec<&str> = header.lines().filter(|l| !l.starts_with("comment")).collect();
        let (v, f) = (mesh.positions.len(), mesh.triangles.len());
        assert_eq!(
            lines,
            [
                "ply",
                "format binary_little_endian 1.0",
                &format!("element vertex {v}"),
                "property float x",
                "property float y",
                "property float z",
                &format!("element face {f}"),
                "property list uchar int vertex_indices",
                "end_header"
            ],
            "{file}"
        );
        assert_eq!(bytes.len(), end + 12 * v + 13 * f, "{file}: body size");
        assert!(f > 0, "{file} is empty");
    }
    assert_eq!(expected[0].1.triangles.len(), truth.reference.triangle_count());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("truth.json")).unwrap()).unwrap();
    let kinds: Vec<(&str, &str)> = json["changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["id"].as_str().unwrap(), c["kind"].as_str().unwrap()))
        .collect();
    assert_eq!(kinds, [("missing-diagonal", "missing"), ("arm-swung", "displaced"), ("panel-dented", "deformed")]);
    assert_eq!(json["scene"], "tower");
    assert_eq!(json["changes"][1]["reference_parts"], serde_json::json!(["arm", "lamp"]));
    assert_eq!(json["changes"][1]["damaged_parts"], serde_json::json!(["arm-swung", "lamp-swung"]));
    // The swung arm hangs below its pivot at 9.4 m: the change box reaches well below it.
    assert!(json["changes"][1]["bbox_min_m"][2].as_f64().unwrap() < 8.8);
    // The dent: the damaged panel reaches 12 cm (± 1 cm) further in than the flat one.
    let flat = truth.reference.parts().iter().find(|p| p.name == "panel-s").unwrap();
    let dented = truth.damaged.parts().iter().find(|p| p.name == "panel-s-dented").unwrap();
    let max_y = |m: &mesh::TriMesh| m.positions.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max);
    let push_m = max_y(&dented.mesh) - max_y(&flat.mesh);
    assert!((push_m - 0.12).abs() < 0.01, "dent pushes the panel {push_m} m towards the tower");
}

#[test]
fn label_points_marks_points_on_changed_parts_and_not_those_far_from_them() {
    let truth = ChangeTruth::builtin("dog").unwrap();
    let tail = truth.changed_reference_mesh();
    let on_tail: Vec<Point3<f64>> = (0..tail.triangles.len())
        .map(|k| {
            let [a, b, c] = tail.corners(k);
            Point3::from((a.coords + b.coords + c.coords) / 3.0)
        })
        .collect();
    assert!(truth.label_points(&on_tail, 0.02).iter().all(|&changed| changed));
    // The body's far end, the head and a paw are unchanged.
    let elsewhere = [Point3::new(0.38, 0.0, 1.1), Point3::new(0.6, 0.0, 1.705), Point3::new(0.23, 0.19, 0.0)];
    assert!(truth.label_points(&elsewhere, 0.05).iter().all(|&changed| !changed));
    // 3 cm off the tail's end face: changed at 5 cm tolerance, not at 1 cm.
    let beside = [Point3::new(-1.17, 0.0, 1.32) + Vector3::new(-0.8, 0.0, 0.64).normalize() * 0.03];
    assert_eq!(truth.label_points(&beside, 0.05), [true]);
    assert_eq!(truth.label_points(&beside, 0.01), [false]);
    let d = truth.distance_to_change_m(&beside[0], 1.0).unwrap();
    assert!((d - 0.03).abs() < 0.002, "distance {d} m, expected 3 cm");
    let changes: Vec<&str> = truth.changes.iter().map(|c| c.id.as_str()).collect();
    assert_eq!(changes, ["tail-removed"]);
}

#[test]
fn labelling_by_nearest_part_keeps_the_body_beside_a_removed_tail_unchanged() {
    let truth = ChangeTruth::builtin("dog").unwrap();
    let centroids = |mesh: &mesh::TriMesh| -> Vec<Point3<f64>> {
        (0..mesh.triangles.len())
            .map(|k| {
                let [a, b, c] = mesh.corners(k);
                Point3::from((a.coords + b.coords + c.coords) / 3.0)
            })
            .collect()
    };
    let on_tail = centroids(&truth.changed_reference_mesh());
    // A noisy reconstruction of the tail (2 cm off) is still the tail.
    let off_tail: Vec<Point3<f64>> = on_tail.iter().map(|p| p + Vector3::new(0.0, 0.0, 0.02)).collect();
    let tail_labels = truth.label_variant_points(Variant::Reference, &off_tail, 0.05, 0.0);
    let share = tail_labels.iter().filter(|&&c| c).count() as f64 / off_tail.len() as f64;
    assert!(share > 0.9, "only {share} of the lifted tail points are changed");
    // In the damaged dog there is no tail: whatever is there is the body.
    assert!(truth.label_variant_points(Variant::Damaged, &on_tail, 0.05, 0.0).iter().all(|&c| !c));
    // The body surface nearest the tail: within the 5 cm tolerance of the
    // tail (so `label_points` calls it changed), yet on an unchanged part.
    let body: Vec<Point3<f64>> =
        truth.reference.parts().iter().filter(|p| !p.is_changed()).flat_map(|p| centroids(&p.mesh)).collect();
    let nearest = body
        .iter()
        .min_by(|a, b| {
            let d = |p: &Point3<f64>| truth.distance_to_change_m(p, 1.0).unwrap_or(1.0);
            d(a).total_cmp(&d(b))
        })
        .copied()
        .unwrap();
    assert_eq!(truth.label_points(&[nearest], 0.05), [true]);
    assert_eq!(truth.label_variant_points(Variant::Reference, &[nearest], 0.05, 0.0), [false]);
    // Where the dented panel still lies on the flat one (its rim), nothing
    // changed; at the dent's centre, 12 cm in, it did.
    let tower = ChangeTruth::builtin("tower").unwrap();
    let dented = tower.damaged.parts().iter().find(|p| p.name == "panel-s-dented").unwrap();
    let panel = centroids(&dented.mesh);
    let labels = tower.label_variant_points(Variant::Damaged, &panel, 0.05, 0.03);
    let mean_y = |pick_changed: bool| {
        let ys: Vec<f64> = panel.iter().zip(&labels).filter(|&(_, &c)| c == pick_changed).map(|(p, _)| p.y).collect();
        ys.iter().sum::<f64>() / ys.len().max(1) as f64
    };
    assert!(labels.iter().any(|&c| c) && labels.iter().any(|&c| !c), "the dent is partly changed");
    // The dent pushes the panel towards the tower (+y): the changed points are the pushed-in ones.
    assert!(mean_y(true) > mean_y(false) + 0.03, "changed at y {}, unchanged at y {}", mean_y(true), mean_y(false));
    // A floater far from every surface is no change.
    assert_eq!(truth.label_variant_points(Variant::Reference, &[Point3::new(0.0, 0.0, 5.0)], 0.05, 0.0), [false]);
}

#[test]
fn a_noisy_point_off_a_changed_face_that_the_other_variant_shares_is_unchanged_and_one_off_a_moved_face_is_changed() {
    // The chair's right front arm post is lengthened upwards (0.78–0.975 m
    // to 0.78–1.225 m, same footprint): its lower front face is in both
    // variants. A reconstruction 2.5 cm in front of that face, past the
    // 1.6 cm least change, is still that face's noise.
    let chair = ChangeTruth::builtin("chair").unwrap();
    let front_of_post = Point3::new(0.4, -0.345 - 0.025, 0.85);
    assert_eq!(chair.label_variant_points(Variant::Reference, &[front_of_post], 0.04, 0.016), [false]);
    assert_eq!(chair.label_variant_points(Variant::Damaged, &[front_of_post], 0.04, 0.016), [false]);
    // The old armrest's top (z 1.025) away from the posts moved 25 cm: a
    // point 2.5 cm above it is changed, on the surface or off it.
    for lift_m in [0.0, 0.025] {
        let above_armrest = Point3::new(0.4, 0.0, 1.025 + lift_m);
        assert_eq!(chair.label_variant_points(Variant::Reference, &[above_armrest], 0.04, 0.016), [true], "{lift_m}");
    }
}

#[test]
fn every_scene_has_a_change_the_truth_places_where_its_parts_are() {
    for name in BUILTIN_SCENES {
        let truth = ChangeTruth::builtin(name).unwrap();
        assert!(!truth.changes.is_empty(), "{name} has no change");
        for change in &truth.changes {
            let c = Point3::from(change.centroid_m);
            let (lo, hi) = (Point3::from(change.bbox_min_m), Point3::from(change.bbox_max_m));
            assert!((0..3).all(|k| lo[k] <= c[k] && c[k] <= hi[k]), "{name}/{}: centroid outside its box", change.id);
            assert!(!change.reference_parts.is_empty() || !change.damaged_parts.is_empty());
        }
        let changed_parts =
            truth.reference.parts().iter().chain(truth.damaged.parts()).filter(|p| p.is_changed()).count();
        let listed: usize = truth.changes.iter().map(|c| c.reference_parts.len() + c.damaged_parts.len()).sum();
        assert_eq!(changed_parts, listed, "{name}: every changed part belongs to exactly one change");
    }
}

fn parse_error(text: &str) -> String {
    SceneSpec::parse(text, Path::new("bad-scene.toml"), Path::new(".")).unwrap_err().to_string()
}

#[test]
fn bad_scene_files_give_errors_naming_the_file_and_the_key() {
    let cases: [(&str, &str, &str); 9] = [
        ("name = \"one-box\"", "name = \"one-box\"\ncolour = 3", "colour"),
        ("material = \"red\"\n", "material = \"red\"\nscale_m = 2\n", "scale_m"),
        ("kind = \"box\"", "kind = \"pyramid\"", "pyramid"),
        ("size_m = [1.0, 1.0, 1.0]", "size_m = [1.0, -1.0, 1.0]", "part \"box\".shape.size_m"),
        ("size_m = [1.0, 1.0, 1.0]", "size_m = [1.0, 1.0, 1.0], radius_m = 2.0", "radius_m"),
        ("material = \"red\"\n", "material = \"blue\"\n", "part \"box\".material"),
        ("material = \"red\"\n", "material = \"red\"\nchange = \"dent\"\n", "part \"box\".change"),
        ("base_colour = [0.9, 0.1, 0.1]", "base_colour = [0.9, 0.1, 1.5]", "materials.red.base_colour"),
        ("lat_deg = 47.0", "lat_deg = 147.0", "origin.lat_deg"),
    ];
    for (from, to, key) in cases {
        assert!(BOX_SCENE.contains(from), "test case does not apply: {from}");
        let message = parse_error(&BOX_SCENE.replacen(from, to, 1));
        assert!(message.contains("bad-scene.toml"), "no file name in: {message}");
        assert!(message.contains(key), "`{key}` not named in: {message}");
    }
    let missing = Scene::load("/no/such/scene.toml", Variant::Reference).unwrap_err().to_string();
    assert!(missing.contains("/no/such/scene.toml"), "{missing}");
    let kind_mismatch = BOX_SCENE.to_string()
        + "[[change]]\nid = \"gone\"\nkind = \"added\"\n[[part]]\nname = \"b2\"\nshape = { kind = \"sphere\", radius_m = 0.2 }\n\
           material = \"red\"\nvariant = \"reference\"\nchange = \"gone\"\n";
    assert!(parse_error(&kind_mismatch).contains("change \"gone\".kind"));
}

#[test]
fn a_mesh_part_with_an_image_texture_renders_the_image_through_its_uvs() {
    let dir = tempfile::tempdir().unwrap();
    // A 2 × 2 m quad facing south (−y) at y = 0, z 1..3, UVs over the whole image.
    std::fs::write(
        dir.path().join("quad.obj"),
        "v -1 0 1\nv 1 0 1\nv 1 0 3\nv -1 0 3\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n",
    )
    .unwrap();
    // Left half green, right half blue (two texels each, so bilinear filtering stays inside a half).
    let mut texture = image::RgbImage::new(4, 1);
    for x in 0..4 {
        texture.put_pixel(x, 0, if x < 2 { image::Rgb([20, 230, 20]) } else { image::Rgb([20, 20, 230]) });
    }
    texture.save(dir.path().join("tex.png")).unwrap();
    let text = "name = \"quad\"\norigin = { lat_deg = 47.0, lon_deg = 8.0, alt_amsl_m = 400.0 }\n\
                [materials.img]\nbase_colour = [1.0, 1.0, 1.0]\ntexture = { kind = \"image\", file = \"tex.png\" }\n\
                [[part]]\nname = \"quad\"\nshape = { kind = \"mesh\", file = \"quad.obj\" }\nmaterial = \"img\"\n";
    std::fs::write(dir.path().join("quad.toml"), text).unwrap();
    let scene = Scene::load(dir.path().join("quad.toml"), Variant::Reference).unwrap();
    let camera = CameraIntrinsics::sim_at(160, 120);
    let pose = world_from_camera_looking_at(&Point3::new(0.0, -4.0, 2.0), &Point3::new(0.0, 0.0, 2.0)).unwrap();
    let image = scene.render(&camera, &pose, &RenderOptions::default());
    let (left, right) = (image.get_pixel(70, 60), image.get_pixel(90, 60));
    assert!(left[1] > 2 * left[2], "left of centre {left:?} should be green");
    assert!(right[2] > 2 * right[1], "right of centre {right:?} should be blue");
    // Without UVs an image texture is refused, naming the material.
    std::fs::write(dir.path().join("quad.obj"), "v -1 0 1\nv 1 0 1\nv 1 0 3\nf 1 2 3\n").unwrap();
    let err = Scene::load(dir.path().join("quad.toml"), Variant::Reference).unwrap_err().to_string();
    assert!(err.contains("materials.img.texture") && err.contains("UVs"), "{err}");
}

#[test]
fn the_spot_mesh_from_shared_data_loads_with_its_texture_when_present() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/meshes/spot");
    if !root.join("spot_triangulated.obj").exists() {
        eprintln!("skipped: {} not found", root.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let text = format!(
        "name = \"spot\"\norigin = {{ lat_deg = 47.0, lon_deg = 8.0, alt_amsl_m = 400.0 }}\n\
         [materials.spot]\nbase_colour = [1.0, 1.0, 1.0]\ntexture = {{ kind = \"image\", file = \"{tex}\" }}\n\
         [[part]]\nname = \"spot\"\nshape = {{ kind = \"mesh\", file = \"{obj}\", scale = 1.5 }}\nmaterial = \"spot\"\n\
         rotation_deg = [90.0, 0.0, 0.0]\nposition_m = [0.0, 0.0, 1.2]\n",
        tex = root.join("spot_texture.png").display(),
        obj = root.join("spot_triangulated.obj").display()
    );
    std::fs::write(dir.path().join("spot.toml"), text).unwrap();
    let scene = Scene::load(dir.path().join("spot.toml"), Variant::Reference).unwrap();
    assert_eq!(scene.triangle_count(), 5856);
    let camera = CameraIntrinsics::sim_at(160, 120);
    let pose = orbit_pose(&scene, &camera, 90.0).unwrap();
    let depth = scene.render_depth(&camera, &pose);
    assert!(depth.part_index.iter().filter(|p| p.is_some()).count() > 1000, "spot should fill the view");
}

#[test]
fn each_sim_mission_spec_has_its_scene_origin_and_camera_and_bounds_its_structure() {
    let missions = Path::new(env!("CARGO_MANIFEST_DIR")).join("../missions");
    for name in BUILTIN_SCENES {
        let path = missions.join(format!("sim-{name}.toml"));
        let spec: toml::Table = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let num = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)).unwrap();
        let structure = spec["structure"].as_table().unwrap();
        let origin = structure["origin"].as_table().unwrap();
        let truth = ChangeTruth::builtin(name).unwrap();
        let o = truth.reference.origin();
        assert_eq!(
            [num(&origin["lat_deg"]), num(&origin["lon_deg"]), num(&origin["alt_amsl_m"])],
            [o.lat_deg, o.lon_deg, o.alt_amsl_m],
            "{name}: mission origin differs from the scene's"
        );
        let camera = spec["camera"].as_table().unwrap();
        let from_spec = CameraIntrinsics::from_sensor(
            camera["image_width_px"].as_integer().unwrap() as u32,
            camera["image_height_px"].as_integer().unwrap() as u32,
            num(&camera["sensor_width_mm"]),
            num(&camera["sensor_height_mm"]),
            num(&camera["focal_length_mm"]),
        );
        assert_eq!(from_spec, CameraIntrinsics::sim_default(), "{name}: mission camera is not the render camera");
        let clearance_m = structure.get("clearance_m").map_or(0.0, num);
        let height_m = num(&structure["height_m"]) + clearance_m;
        let inside = |p: &Point3<f64>| -> bool {
            if p.z > height_m + 1e-9 {
                return false;
            }
            match structure["shape"].as_str().unwrap() {
                "cylinder" => p.x.hypot(p.y) <= num(&structure["radius_m"]) + clearance_m + 1e-9,
                "box" => {
                    // Length along the heading (clockwise from north), width across it.
                    let yaw = structure.get("yaw_deg").map_or(0.0, num).to_radians();
                    let along = p.x * yaw.sin() + p.y * yaw.cos();
                    let across = p.x * yaw.cos() - p.y * yaw.sin();
                    along.abs() <= num(&structure["length_m"]) / 2.0 + clearance_m + 1e-9
                        && across.abs() <= num(&structure["width_m"]) / 2.0 + clearance_m + 1e-9
                }
                other => panic!("{name}: unexpected shape {other}"),
            }
        };
        for scene in [&truth.reference, &truth.damaged] {
            let outside = scene.mesh().positions.iter().filter(|p| !inside(p)).count();
            assert_eq!(outside, 0, "{name} {:?}: {outside} vertices outside the mission's shape", scene.variant());
        }
    }
}
