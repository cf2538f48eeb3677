//! Render-time benchmark: the median time per frame at 640 × 480 and
//! 320 × 240 px for every built-in scene (reference variant) from a typical
//! orbit pose, with the default options (shadows on, one sample per pixel).
//!
//! `cargo bench -p twinspect-sim --bench render` (release build). Set
//! `TWINSPECT_RENDER_OUT=DIR` to also write the frames as PNG for a look.

use std::time::{Duration, Instant};

use twinspect_sim::world::{BUILTIN_SCENES, CameraIntrinsics, RenderOptions, Scene, Variant, orbit_pose};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::var_os("TWINSPECT_RENDER_OUT").map(std::path::PathBuf::from);
    let frames: usize = std::env::var("TWINSPECT_RENDER_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(9).max(1);
    println!("render time per frame, median of {frames} (rayon threads: {})", rayon::current_num_threads());
    println!("{:<8} {:>10} {:>10} {:>12}", "scene", "triangles", "size", "median_ms");
    for name in BUILTIN_SCENES {
        let scene = Scene::builtin(name, Variant::Reference)?;
        for (w, h) in [(640, 480), (320, 240)] {
            let camera = CameraIntrinsics::sim_at(w, h);
            let pose = orbit_pose(&scene, &camera, 200.0).ok_or("no orbit pose")?;
            let options = RenderOptions::default();
            let mut times: Vec<Duration> = Vec::with_capacity(frames);
            let mut image = None;
            for _ in 0..frames {
                let start = Instant::now();
                image = Some(std::hint::black_box(scene.render(&camera, &pose, &options)));
                times.push(start.elapsed());
            }
            times.sort();
            let median = times[times.len() / 2];
            println!(
                "{:<8} {:>10} {:>10} {:>12.1}",
                name,
                scene.triangle_count(),
                format!("{w}x{h}"),
                median.as_secs_f64() * 1e3
            );
            if let (Some(dir), Some(image)) = (&out, image) {
                std::fs::create_dir_all(dir)?;
                image.save(dir.join(format!("{name}-{w}x{h}.png")))?;
            }
        }
    }
    Ok(())
}
