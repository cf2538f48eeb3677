//! Our own point-cloud rasterizer for the report's PNG views: orthographic
//! projection of coloured points with a z-buffer, round splats sized from
//! the point spacing, depth shading and an eye-dome-style outline
//! so the shape reads without normals, and defect boxes drawn as lines with
//! their id in a built-in 5×7 pixel font (no font files, no system fonts).
//!
//! Why not a plotting library: a million points a cloud need a z-buffer and
//! a tight loop without per-point allocation; plotters draws element by
//! element and has no depth test.
//!
//! Output is deterministic: every view is drawn by one thread in point order
//! (a nearer point wins, the first of equal depth wins), camera fitting uses
//! a fixed subsample, and several views run in parallel with rayon.
//!
//! Frames: the scene is in the reference's frame, local ENU metres (z up).
//! A [`View`] names the direction the camera looks along and the world
//! direction that is up on screen. Image rows go downwards.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

/// Largest number of points the camera fit looks at (a fixed stride).
const FIT_SAMPLE: usize = 65_536;
/// Share of points at each end of every axis left out of the core extent,
/// so a few far outliers do not shrink the structure to a dot.
const FIT_TAIL: f64 = 0.001;
/// The fitted extent grows from the core extent to take in every point
/// within this share of the core's size beyond it (a thin part sticking
/// out is kept; far outliers are not).
const FIT_REACH: f64 = 0.25;
/// Free border around the fitted extent, pixels.
const BORDER_PX: f64 = 24.0;
/// Background colour.
const BACKGROUND: [u8; 3] = [248, 248, 250];
/// Largest splat radius, pixels.
const MAX_SPLAT_RADIUS_PX: i32 = 4;
/// Glyph scale of the box labels (5×7 font → 10×14 pixels).
const LABEL_SCALE: i32 = 2;

/// What can go wrong when drawing or encoding a view.
#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    /// Width or height zero or too large.
    #[error("image size {width}×{height} pixels: expected 1 to 8192 on each side")]
    Size {
        /// Asked width.
        width: u32,
        /// Asked height.
        height: u32,
    },
    /// A layer's colours do not match its points.
    #[error("layer {layer}: {positions} points but {colours} colours")]
    LayerLength {
        /// Index of the layer.
        layer: usize,
        /// Points.
        positions: usize,
        /// Colours.
        colours: usize,
    },
    /// No finite point at all.
    #[error("nothing to draw: the scene has no finite point")]
    Empty,
    /// The PNG encoder failed.
    #[error("encoding a {width}×{height} PNG")]
    Png {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Why.
        #[source]
        source: png::EncodingError,
    },
}

/// A set of points with one colour each.
#[derive(Debug, Clone, Copy)]
pub struct Layer<'a> {
    /// Positions, metres.
    pub positions: &'a [Point3<f64>],
    /// One colour per position.
    pub colours: &'a [[u8; 3]],
}

/// An oriented box drawn as twelve lines with `#id` beside it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxOverlay {
    /// Centre, metres.
    pub center: Point3<f64>,
    /// Unit axes as columns.
    pub axes: Matrix3<f64>,
    /// Half edge lengths along the axes, metres.
    pub half_extents_m: Vector3<f64>,
    /// The number written beside the box.
    pub id: usize,
    /// Line and label colour.
    pub colour: [u8; 3],
}

impl BoxOverlay {
    /// The eight corners; corner `k` takes the + side of axis `i` where bit `i` of `k` is set.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        std::array::from_fn(|k| {
            let sign = |bit: usize| if k & (1 << bit) != 0 { 1.0 } else { -1.0 };
            let local = Vector3::new(
                sign(0) * self.half_extents_m.x,
                sign(1) * self.half_extents_m.y,
                sign(2) * self.half_extents_m.z,
            );
            self.center + self.axes * local
        })
    }
}

/// Everything one picture shows.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    /// Point sets, drawn in order.
    pub layers: &'a [Layer<'a>],
    /// Typical distance between neighbouring points, metres: sets the
    /// splat size so a sampled surface reads closed (non-positive or
    /// non-finite: single-pixel splats).
    pub spacing_m: f64,
    /// Boxes drawn over the points.
    pub boxes: &'a [BoxOverlay],
}

/// A viewing direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Short name, used in file names (`view_{name}.png`).
    pub name: &'static str,
    /// The direction the camera looks along (need not be unit length).
    pub direction: [f64; 3],
    /// The world direction shown upwards (not parallel to `direction`).
    pub up: [f64; 3],
}

/// Front (looking north), side (looking west), top (looking down, north up)
/// and an oblique view from south-east above.
pub const STANDARD_VIEWS: [View; 4] = [
    View { name: "front", direction: [0.0, 1.0, 0.0], up: [0.0, 0.0, 1.0] },
    View { name: "side", direction: [-1.0, 0.0, 0.0], up: [0.0, 0.0, 1.0] },
    View { name: "top", direction: [0.0, 0.0, -1.0], up: [0.0, 1.0, 0.0] },
    View { name: "iso", direction: [-1.0, 1.0, -0.8], up: [0.0, 0.0, 1.0] },
];

/// An 8-bit RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width × height × 3` bytes.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    /// The colour at column `x`, row `y` (None outside).
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]])
    }
}

/// The orthographic camera of one view, fitted to a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    right: Vector3<f64>,
    up: Vector3<f64>,
    forward: Vector3<f64>,
    /// Screen coordinates (metres along `right`, `up`) of the image centre.
    center_uv_m: (f64, f64),
    /// Depth (metres along `forward`) of the nearest fitted point.
    near_m: f64,
    /// Depth range of the fitted points, metres.
    depth_range_m: f64,
    /// Pixels per metre.
    scale_px_per_m: f64,
    width: u32,
    height: u32,
}

impl Camera {
    /// Fits `view` to the scene's points: equal scale on both screen axes,
    /// the extent without its outer 0.1 % on each side, a border around it.
    pub fn fit(scene: &Scene<'_>, view: &View, width: u32, height: u32) -> Result<Self, RasterError> {
        check_size(width, height)?;
        let forward = Vector3::from(view.direction).normalize();
        let up_hint = Vector3::from(view.up);
        // right = forward × up: looking north with z up gives east.
        let right = forward.cross(&up_hint);
        let (right, forward) = if right.norm() > 1e-9 && forward.iter().all(|v| v.is_finite()) {
            (right.normalize(), forward)
        } else {
            (Vector3::x(), Vector3::y())
        };
        let up = right.cross(&forward);
        let total: usize = scene.layers.iter().map(|l| l.positions.len()).sum();
        let stride = total.div_ceil(FIT_SAMPLE).max(1);
        let capacity = total / stride + scene.layers.len();
        let (mut us, mut vs, mut ds) =
            (Vec::with_capacity(capacity), Vec::with_capacity(capacity), Vec::with_capacity(capacity));
        let mut k = 0usize;
        for layer in scene.layers {
            for p in layer.positions {
                if k.is_multiple_of(stride) && p.coords.iter().all(|v| v.is_finite()) {
                    us.push(p.coords.dot(&right));
                    vs.push(p.coords.dot(&up));
                    ds.push(p.coords.dot(&forward));
                }
                k += 1;
            }
        }
        if us.is_empty() {
            return Err(RasterError::Empty);
        }
        let (u_lo, u_hi) = robust_span(&mut us);
        let (v_lo, v_hi) = robust_span(&mut vs);
        let (d_lo, d_hi) = robust_span(&mut ds);
        let usable = |pixels: u32| (f64::from(pixels) - 2.0 * BORDER_PX).max(f64::from(pixels) * 0.5);
        let extent = |lo: f64, hi: f64| (hi - lo).max(1e-9);
        let scale_px_per_m = (usable(width) / extent(u_lo, u_hi)).min(usable(height) / extent(v_lo, v_hi));
        Ok(Self {
            right,
            up,
            forward,
            center_uv_m: ((u_lo + u_hi) / 2.0, (v_lo + v_hi) / 2.0),
            near_m: d_lo,
            depth_range_m: extent(d_lo, d_hi),
            scale_px_per_m,
            width,
            height,
        })
    }

    /// Pixel coordinates (x right, y down; pixel centres at integers) and
    /// depth in metres in front of the nearest fitted point.
    pub fn project(&self, p: &Point3<f64>) -> (f64, f64, f64) {
        let (u, v) = (p.coords.dot(&self.right), p.coords.dot(&self.up));
        let x = f64::from(self.width - 1) / 2.0 + (u - self.center_uv_m.0) * self.scale_px_per_m;
        let y = f64::from(self.height - 1) / 2.0 - (v - self.center_uv_m.1) * self.scale_px_per_m;
        (x, y, p.coords.dot(&self.forward) - self.near_m)
    }

    /// Pixels per metre.
    pub fn scale_px_per_m(&self) -> f64 {
        self.scale_px_per_m
    }
}

fn check_size(width: u32, height: u32) -> Result<(), RasterError> {
    if (1..=8192).contains(&width) && (1..=8192).contains(&height) {
        Ok(())
    } else {
        Err(RasterError::Size { width, height })
    }
}

/// The core extent (`FIT_TAIL` and `1 − FIT_TAIL` quantiles), grown to the
/// farthest values within `FIT_REACH` of its size beyond either end.
fn robust_span(values: &mut [f64]) -> (f64, f64) {
    let last = values.len() - 1;
    let lo_index = ((last as f64) * FIT_TAIL).floor() as usize;
    let hi_index = ((last as f64) * (1.0 - FIT_TAIL)).ceil() as usize;
    let lo = *values.select_nth_unstable_by(lo_index, f64::total_cmp).1;
    let hi = *values.select_nth_unstable_by(hi_index.min(last), f64::total_cmp).1;
    let reach = (hi - lo) * FIT_REACH;
    values.iter().fold(
        (lo, hi),
        |(a, b), &v| {
            if v >= lo - reach && v <= hi + reach { (a.min(v), b.max(v)) } else { (a, b) }
        },
    )
}

/// Offsets of a round splat of radius `r` pixels.
fn splat_offsets(r: i32) -> Vec<(i32, i32)> {
    let mut offsets = Vec::new();
    for dy in -r..=r {
        for dx in -r..=r {
            if dx * dx + dy * dy <= r * r + r {
                offsets.push((dx, dy));
            }
        }
    }
    offsets
}

/// Draws one view.
pub fn render(scene: &Scene<'_>, view: &View, width: u32, height: u32) -> Result<RgbImage, RasterError> {
    for (layer, l) in scene.layers.iter().enumerate() {
        if l.positions.len() != l.colours.len() {
            return Err(RasterError::LayerLength { layer, positions: l.positions.len(), colours: l.colours.len() });
        }
    }
    let camera = Camera::fit(scene, view, width, height)?;
    let (w, h) = (width as usize, height as usize);
    let spacing_px = scene.spacing_m * camera.scale_px_per_m;
    let radius = if spacing_px.is_finite() && spacing_px > 0.0 {
        (spacing_px.round() as i32).min(MAX_SPLAT_RADIUS_PX)
    } else {
        0
    };
    let offsets = splat_offsets(radius);

    // Pass 1: z-buffer. Depth as f32 relative to the nearest fitted point,
    // stored beside the colour so a splat touches one cache line, not two.
    let mut buffer = vec![(f32::INFINITY, BACKGROUND); w * h];
    let (wi, hi) = (width as i32, height as i32);
    for layer in scene.layers {
        for (p, c) in layer.positions.iter().zip(layer.colours) {
            let (x, y, d) = camera.project(p);
            if !(x.is_finite() && y.is_finite() && d.is_finite()) {
                continue;
            }
            let (xi, yi) = (x.round(), y.round());
            if xi < f64::from(-radius)
                || yi < f64::from(-radius)
                || xi > f64::from(wi + radius)
                || yi > f64::from(hi + radius)
            {
                continue;
            }
            let (xi, yi, d) = (xi as i32, yi as i32, d as f32);
            for &(dx, dy) in &offsets {
                let (px, py) = (xi + dx, yi + dy);
                if px < 0 || py < 0 || px >= wi || py >= hi {
                    continue;
                }
                let cell = &mut buffer[py as usize * w + px as usize];
                if d < cell.0 {
                    *cell = (d, *c);
                }
            }
        }
    }

    // Pass 2: shading. Farther is darker (up to 35 %); a pixel whose
    // neighbours at `step` pixels are nearer than it is darkened by how much
    // (eye-dome lighting: edges behind edges and steep slopes show); a pixel
    // with three or more background neighbours lies on the silhouette and
    // gets a dark rim (fewer: a small gap between splats, left alone).
    let step = radius.max(1);
    let px_m = 1.0 / camera.scale_px_per_m;
    let obscurance_scale_m = (24.0 * f64::from(step) * px_m) as f32;
    let depth_range = camera.depth_range_m as f32;
    let neighbours: [(i32, i32); 8] =
        [(-step, 0), (step, 0), (0, -step), (0, step), (-step, -step), (step, -step), (-step, step), (step, step)];
    let mut pixels = vec![0u8; w * h * 3];
    for y in 0..hi {
        for x in 0..wi {
            let i = y as usize * w + x as usize;
            let (z, colour) = buffer[i];
            let rgb = if z.is_finite() {
                let mut obscurance = 0.0f32;
                let mut background = 0;
                for &(dx, dy) in &neighbours {
                    let (nx, ny) = (x + dx, y + dy);
                    let n = if nx < 0 || ny < 0 || nx >= wi || ny >= hi {
                        f32::INFINITY
                    } else {
                        buffer[ny as usize * w + nx as usize].0
                    };
                    if n.is_finite() {
                        obscurance += (z - n).max(0.0);
                    } else {
                        background += 1;
                    }
                }
                let fade = 1.0 - 0.35 * (z / depth_range).clamp(0.0, 1.0);
                let mut light = fade * (-obscurance / obscurance_scale_m).exp();
                if background >= 3 {
                    light *= 0.55;
                }
                let light = light.max(0.15);
                colour.map(|c| (f32::from(c) * light).round() as u8)
            } else {
                BACKGROUND
            };
            pixels[i * 3..i * 3 + 3].copy_from_slice(&rgb);
        }
    }
    let mut image = RgbImage { width, height, pixels };
    for b in scene.boxes {
        draw_box(&mut image, &camera, b);
    }
    Ok(image)
}

/// Draws several views of one scene, in parallel (one thread per view).
pub fn render_views(scene: &Scene<'_>, views: &[View], width: u32, height: u32) -> Result<Vec<RgbImage>, RasterError> {
    views.par_iter().map(|view| render(scene, view, width, height)).collect()
}

/// PNG bytes of an image.
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, RasterError> {
    let error = |source| RasterError::Png { width: image.width, height: image.height, source };
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, image.width, image.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(error)?;
    writer.write_image_data(&image.pixels).map_err(error)?;
    writer.finish().map_err(error)?;
    Ok(bytes)
}

fn put(image: &mut RgbImage, x: i32, y: i32, rgb: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < image.width && (y as u32) < image.height {
        let i = (y as usize * image.width as usize + x as usize) * 3;
        image.pixels[i..i + 3].copy_from_slice(&rgb);
    }
}

/// A two-pixel-wide line (DDA), clipped to the image.
fn draw_line(image: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), rgb: [u8; 3]) {
    // Clip far-off ends coarsely so a corner behind a huge zoom cannot loop for long.
    let limit = f64::from(image.width.max(image.height)) * 4.0;
    if [x0, y0, x1, y1].iter().any(|v| !v.is_finite() || v.abs() > limit) {
        return;
    }
    let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as i32;
    for s in 0..=steps {
        let t = f64::from(s) / f64::from(steps);
        let (x, y) = ((x0 + (x1 - x0) * t).round() as i32, (y0 + (y1 - y0) * t).round() as i32);
        put(image, x, y, rgb);
        put(image, x + 1, y, rgb);
        put(image, x, y + 1, rgb);
    }
}

fn draw_box(image: &mut RgbImage, camera: &Camera, b: &BoxOverlay) {
    let corners = b.corners().map(|c| {
        let (x, y, _) = camera.project(&c);
        (x, y)
    });
    for a in 0..8usize {
        for bit in 0..3 {
            let other = a | (1 << bit);
            if other != a {
                draw_line(image, corners[a], corners[other], b.colour);
            }
        }
    }
    // The label above the box's top-left corner on screen, kept inside the image.
    let x_min = corners.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
    let y_min = corners.iter().map(|c| c.1).fold(f64::INFINITY, f64::min);
    if !(x_min.is_finite() && y_min.is_finite()) {
        return;
    }
    let text = format!("#{}", b.id);
    let text_w = (text.len() as i32) * 6 * LABEL_SCALE - LABEL_SCALE;
    let text_h = 7 * LABEL_SCALE;
    let pad = 3;
    let max_x = image.width as i32 - text_w - 2 * pad;
    let max_y = image.height as i32 - text_h - 2 * pad;
    let x = (x_min.round() as i32).clamp(0, max_x.max(0));
    let y = ((y_min.round() as i32) - text_h - 2 * pad - 2).clamp(0, max_y.max(0));
    for yy in y..y + text_h + 2 * pad {
        for xx in x..x + text_w + 2 * pad {
            let border = yy == y || xx == x || yy == y + text_h + 2 * pad - 1 || xx == x + text_w + 2 * pad - 1;
            put(image, xx, yy, if border { b.colour } else { [255, 255, 255] });
        }
    }
    draw_text(image, x + pad, y + pad, &text, b.colour);
}

/// 5×7 glyphs, one byte per row, bit 4 = leftmost column.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '#' => [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A],
        _ => [0; 7],
    }
}

fn draw_text(image: &mut RgbImage, x: i32, y: i32, text: &str, rgb: [u8; 3]) {
    for (k, c) in text.chars().enumerate() {
        let rows = glyph(c);
        let x0 = x + k as i32 * 6 * LABEL_SCALE;
        for (row, bits) in rows.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) != 0 {
                    for sy in 0..LABEL_SCALE {
                        for sx in 0..LABEL_SCALE {
                            put(image, x0 + col * LABEL_SCALE + sx, y + row as i32 * LABEL_SCALE + sy, rgb);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RED: [u8; 3] = [220, 40, 40];
    const BLUE: [u8; 3] = [40, 40, 220];

    /// A 2 m × 2 m grid in the x–z plane (y = 0) at 5 cm spacing, red.
    fn wall() -> (Vec<Point3<f64>>, Vec<[u8; 3]>) {
        let positions: Vec<Point3<f64>> = (0..=40)
            .flat_map(|i| {
                (0..=40).map(move |j| Point3::new(-1.0 + 0.05 * f64::from(i), 0.0, -1.0 + 0.05 * f64::from(j)))
            })
            .collect();
        let colours = vec![RED; positions.len()];
        (positions, colours)
    }

    #[test]
    fn the_same_scene_renders_to_the_same_bytes_every_time_and_in_parallel() {
        let (positions, colours) = wall();
        let layers = [Layer { positions: &positions, colours: &colours }];
        let boxes = [BoxOverlay {
            center: Point3::origin(),
            axes: Matrix3::identity(),
            half_extents_m: Vector3::new(0.3, 0.3, 0.3),
            id: 7,
            colour: [20, 90, 200],
        }];
        let scene = Scene { layers: &layers, spacing_m: 0.05, boxes: &boxes };
        let one = render(&scene, &STANDARD_VIEWS[3], 200, 150).unwrap();
        let all = render_views(&scene, &STANDARD_VIEWS, 200, 150).unwrap();
        assert_eq!(one, all[3]);
        assert_eq!(encode_png(&one).unwrap(), encode_png(&all[3]).unwrap());
        assert_eq!(render_views(&scene, &STANDARD_VIEWS, 200, 150).unwrap(), all);
    }

    #[test]
    fn a_point_at_the_centre_of_the_extent_lands_on_the_centre_pixel_and_up_is_up() {
        // Corners fix the extent; the centre point is blue, one above it green.
        let positions = vec![
            Point3::new(-1.0, 0.0, -1.0),
            Point3::new(1.0, 0.0, 1.0),
            Point3::origin(),
            Point3::new(0.0, 0.0, 0.5),
        ];
        let colours = vec![RED, RED, BLUE, [40, 220, 40]];
        let layers = [Layer { positions: &positions, colours: &colours }];
        let scene = Scene { layers: &layers, spacing_m: 0.0, boxes: &[] };
        let image = render(&scene, &STANDARD_VIEWS[0], 101, 101).unwrap();
        let camera = Camera::fit(&scene, &STANDARD_VIEWS[0], 101, 101).unwrap();
        assert_eq!(camera.project(&Point3::origin()), (50.0, 50.0, 0.0));
        // (101 − 2 · 24) pixels span the 2 m extent.
        assert!((camera.scale_px_per_m() - 26.5).abs() < 1e-9);
        // Lone points get the silhouette rim (× 0.55) but keep their hue.
        let centre = image.pixel(50, 50).unwrap();
        assert!(centre[2] > 100 && centre[0] < 40, "{centre:?}");
        // 0.5 m up is 13.25 px up (row 50 − 13.25 → 37).
        let above = image.pixel(50, 37).unwrap();
        assert!(above[1] > 100 && above[0] < 40, "{above:?}");
        // Lower left corner (−1, −1) → column 50 − 26.5 = 23.5 → 24 (rounded), row 76.5 → 77.
        let corner = image.pixel(24, 77).unwrap();
        assert!(corner[0] > 100 && corner[2] < 40, "{corner:?}");
        assert_eq!(image.pixel(0, 0).unwrap(), BACKGROUND);
    }

    #[test]
    fn a_nearer_point_hides_a_farther_one_on_the_same_pixel() {
        // Front view looks north (+y): y = −1 is nearer than y = +1.
        for (near, far) in [(RED, BLUE), (BLUE, RED)] {
            let positions = vec![
                Point3::new(-1.0, 0.0, -1.0),
                Point3::new(1.0, 0.0, 1.0),
                Point3::new(0.0, 1.0, 0.0),
                Point3::new(0.0, -1.0, 0.0),
            ];
            let colours = vec![[0, 0, 0], [0, 0, 0], far, near];
            let layers = [Layer { positions: &positions, colours: &colours }];
            let image =
                render(&Scene { layers: &layers, spacing_m: 0.0, boxes: &[] }, &STANDARD_VIEWS[0], 101, 101).unwrap();
            let centre = image.pixel(50, 50).unwrap();
            assert_eq!(centre[0] > centre[2], near == RED, "{centre:?}");
        }
    }

    #[test]
    fn a_defect_box_is_outlined_and_labelled_in_its_colour() {
        let (positions, colours) = wall();
        let layers = [Layer { positions: &positions, colours: &colours }];
        let colour = [20, 90, 200];
        let boxes = [BoxOverlay {
            center: Point3::origin(),
            axes: Matrix3::identity(),
            half_extents_m: Vector3::new(0.5, 0.5, 0.5),
            id: 3,
            colour,
        }];
        let scene = Scene { layers: &layers, spacing_m: 0.05, boxes: &boxes };
        let image = render(&scene, &STANDARD_VIEWS[0], 200, 200).unwrap();
        let camera = Camera::fit(&scene, &STANDARD_VIEWS[0], 200, 200).unwrap();
        // The box's left edge, half-way up.
        let (x, y, _) = camera.project(&Point3::new(-0.5, 0.0, 0.0));
        assert_eq!(image.pixel(x.round() as u32, y.round() as u32), Some(colour));
        let count = image.pixels.chunks(3).filter(|p| *p == colour).count();
        assert!(count > 400, "{count} box pixels");
    }

    #[test]
    fn bad_sizes_and_mismatched_layers_are_errors_not_panics() {
        let positions = vec![Point3::origin()];
        let layers = [Layer { positions: &positions, colours: &[] }];
        let scene = Scene { layers: &layers, spacing_m: 0.0, boxes: &[] };
        assert!(matches!(render(&scene, &STANDARD_VIEWS[0], 10, 10), Err(RasterError::LayerLength { .. })));
        let nan = vec![Point3::new(f64::NAN, 0.0, 0.0)];
        let colours = vec![RED];
        let layers = [Layer { positions: &nan, colours: &colours }];
        let scene = Scene { layers: &layers, spacing_m: 0.0, boxes: &[] };
        assert!(matches!(render(&scene, &STANDARD_VIEWS[0], 10, 10), Err(RasterError::Empty)));
        assert!(matches!(render(&scene, &STANDARD_VIEWS[0], 0, 10), Err(RasterError::Size { .. })));
    }

    #[test]
    fn a_png_decodes_back_to_the_image() {
        let (positions, colours) = wall();
        let layers = [Layer { positions: &positions, colours: &colours }];
        let image =
            render(&Scene { layers: &layers, spacing_m: 0.05, boxes: &[] }, &STANDARD_VIEWS[1], 64, 48).unwrap();
        let bytes = encode_png(&image).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().unwrap();
        let mut buffer = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buffer).unwrap();
        assert_eq!((info.width, info.height, info.color_type), (64, 48, png::ColorType::Rgb));
        assert_eq!(&buffer[..info.buffer_size()], &image.pixels[..]);
    }
}
