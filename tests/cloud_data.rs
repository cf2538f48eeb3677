//! The real survey cloud read whole: `../shared/data/drone-brighton-beach/model.laz`
//! (OpenDroneMap output, 940,393 points, LAS 1.2 point format 3, UTM 15N).
//! Too large for a unit test beside the reader; here it runs with every
//! `cargo test`. Missing data is a failure, never a skip.

use std::path::Path;

use twinspect::cloud;

#[test]
fn the_whole_drone_survey_reads_with_every_point_coloured_and_in_utm() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/drone-brighton-beach/model.laz");
    assert!(path.exists(), "missing test data {} (the shared data folder beside the repository)", path.display());
    let cloud = cloud::read(&path).unwrap();
    assert_eq!(cloud.len(), 940_393);
    assert_eq!(cloud.colors.as_ref().map(Vec::len), Some(940_393));
    let bounds = cloud.bounds().unwrap();
    // A beach survey from ~40 m: a few hundred metres across, tens of metres of relief.
    let extent = bounds.extent_m();
    assert!(extent.x > 50.0 && extent.x < 2000.0 && extent.y > 50.0 && extent.y < 2000.0, "{extent}");
    assert!(extent.z < 200.0, "{extent}");
    assert!(bounds.min.x > 166_000.0 && bounds.max.x < 834_000.0, "UTM eastings: {bounds:?}");

    // Downsampling the real cloud is deterministic and keeps its extent.
    let down = cloud::voxel::downsample(&cloud, 0.5).unwrap();
    assert!(down.len() < cloud.len() && down.len() > 10_000, "{}", down.len());
    assert_eq!(down, cloud::voxel::downsample(&cloud, 0.5).unwrap());
    let down_bounds = down.bounds().unwrap();
    assert!((down_bounds.extent_m() - extent).norm() < 1.5);
}

#[test]
fn render_draws_a_real_scan_from_four_sides_and_names_a_missing_file() {
    // The Stanford bunny as PCL ships it: y up, no colours (drawn by height).
    let scan = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/pcl-bunny-scans/bun0.pcd");
    assert!(scan.exists(), "missing test data {}", scan.display());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("views");
    let run = |cloud: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_twinspect"))
            .args(["--quiet", "render"])
            .arg(cloud)
            .arg("--out")
            .arg(&out)
            .args(["--up", "y", "--size", "320x240"])
            .output()
            .unwrap()
    };
    let drawn = run(&scan);
    assert!(drawn.status.success(), "{}", String::from_utf8_lossy(&drawn.stderr));
    for name in ["front", "side", "top", "iso"] {
        let image = image::open(out.join(format!("view_{name}.png"))).unwrap().to_rgb8();
        assert_eq!(image.dimensions(), (320, 240));
        let background = *image.get_pixel(0, 0);
        let drawn_px = image.pixels().filter(|p| **p != background).count();
        // The bunny fills a good part of each picture.
        assert!(drawn_px > 320 * 240 / 10, "view_{name}: {drawn_px} pixels drawn");
    }
    let missing = dir.path().join("nowhere.ply");
    let failed = run(&missing);
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert!(!failed.status.success() && stderr.contains("nowhere.ply"), "{stderr}");
}
