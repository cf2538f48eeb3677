//! The radiance field's explicit grid: raw density and colour at the
//! points of a lattice over a contracted volume, as DVGO and Plenoxels
//! store them, with trilinear interpolation.
//!
//! The structure's box (the inner volume) maps linearly onto the middle of
//! the lattice with cubic cells of `voxel_m`; everything outside it — the
//! ground to the horizon, trees, the sky's edge — is squeezed into a shell
//! around it by the L∞ contraction of mip-NeRF 360 (MERF's form):
//! with `u` the point in box-normalised coordinates and `r = |u|∞`,
//! `c = u` for `r ≤ 1` and `c = u / r · (1 + w − w / r)` beyond, so the
//! whole world fits in `|c|∞ < 1 + w`. The background is then a part of
//! the field, not a floater the inner grid has to invent.
//!
//! Values are interpolated raw and activated afterwards ("post-activation",
//! DVGO), so a surface can be sharper than a cell.

use nalgebra::{Point3, Vector3};

use crate::cloud::Aabb;

/// Width of the contracted shell, in units of the inner half-extent.
pub const OUTER_WIDTH: f64 = 0.5;

/// Channels per lattice point: raw density, raw red, green, blue.
pub const CHANNELS: usize = 4;

/// One lattice point's raw values.
pub type Cell = [f32; CHANNELS];

/// The lattice: its size and its mapping from the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lattice {
    /// Points per axis (x, y, z).
    pub dims: [usize; 3],
    /// Centre of the inner box, world metres.
    pub centre: Vector3<f64>,
    /// Half-extent of the inner box per axis, metres.
    pub half_m: Vector3<f64>,
}

/// Where a world point falls in the lattice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Location {
    /// Index of the cell's lowest corner.
    pub base: usize,
    /// Position inside the cell, 0–1 per axis.
    pub fraction: [f32; 3],
    /// `|u|∞`: ≤ 1 inside the inner box.
    pub radius: f64,
}

impl Lattice {
    /// A lattice over `inner` (plus its contracted shell) with cells of about `voxel_m`.
    pub fn over(inner: &Aabb, voxel_m: f64) -> Lattice {
        let half_m = (inner.max - inner.min) / 2.0;
        let extent = 1.0 + OUTER_WIDTH;
        let dims = [0, 1, 2].map(|i| ((extent * 2.0 * half_m[i] / voxel_m).ceil() as usize + 1).max(4));
        Lattice { dims, centre: inner.centre().coords, half_m }
    }

    /// The lattice over the same volume with cells of about `voxel_m`.
    pub fn resized(&self, voxel_m: f64) -> Lattice {
        let inner = Aabb { min: Point3::from(self.centre - self.half_m), max: Point3::from(self.centre + self.half_m) };
        Lattice::over(&inner, voxel_m)
    }

    /// Lattice points.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Whether the lattice has no points (never, once built by [`Lattice::over`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The inner box.
    pub fn inner(&self) -> Aabb {
        Aabb { min: Point3::from(self.centre - self.half_m), max: Point3::from(self.centre + self.half_m) }
    }

    /// Lattice points per metre along each axis inside the inner box.
    pub fn points_per_m(&self) -> Vector3<f64> {
        let extent = 1.0 + OUTER_WIDTH;
        Vector3::from_fn(|i, _| (self.dims[i] - 1) as f64 / (2.0 * extent * self.half_m[i]))
    }

    /// The smallest inner cell edge, metres (the marching step's unit).
    pub fn voxel_m(&self) -> f64 {
        let per_m = self.points_per_m();
        1.0 / per_m.max()
    }

    /// Index of lattice point (x, y, z).
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// The index offsets of a cell's eight corners, in the order of [`corner_weights`].
    pub fn corner_offsets(&self) -> [usize; 8] {
        let (sx, sy) = (1, self.dims[0]);
        let sz = self.dims[0] * self.dims[1];
        [0, sx, sy, sx + sy, sz, sz + sx, sz + sy, sz + sx + sy]
    }

    /// Box-normalised coordinates and their `|·|∞`.
    pub fn normalised(&self, p: &Vector3<f64>) -> (Vector3<f64>, f64) {
        let u = (p - self.centre).component_div(&self.half_m);
        let radius = u.abs().max();
        (u, radius)
    }

    /// Continuous lattice coordinates of a world point.
    pub fn coordinates(&self, p: &Vector3<f64>) -> ([f64; 3], f64) {
        let (u, radius) = self.normalised(p);
        let c = if radius <= 1.0 { u } else { u * ((1.0 + OUTER_WIDTH - OUTER_WIDTH / radius) / radius) };
        let extent = 1.0 + OUTER_WIDTH;
        ([0, 1, 2].map(|i| (c[i] + extent) / (2.0 * extent) * (self.dims[i] - 1) as f64), radius)
    }

    /// The cell a world point falls in, or `None` beyond the lattice.
    pub fn locate(&self, p: &Vector3<f64>) -> Option<Location> {
        let (g, radius) = self.coordinates(p);
        let mut corner = [0usize; 3];
        let mut fraction = [0f32; 3];
        for i in 0..3 {
            let floor = g[i].floor();
            if !(floor >= 0.0 && floor < (self.dims[i] - 1) as f64) {
                return None;
            }
            corner[i] = floor as usize;
            fraction[i] = (g[i] - floor) as f32;
        }
        Some(Location { base: self.index(corner[0], corner[1], corner[2]), fraction, radius })
    }

    /// The world point of lattice point (x, y, z) (inverse contraction).
    pub fn world(&self, x: usize, y: usize, z: usize) -> Vector3<f64> {
        let extent = 1.0 + OUTER_WIDTH;
        let c = Vector3::from_fn(|i, _| {
            let g = [x, y, z][i] as f64;
            g / (self.dims[i] - 1) as f64 * 2.0 * extent - extent
        });
        let r = c.abs().max();
        let u = if r <= 1.0 {
            c
        } else {
            // r = 1 + w − w/ρ  ⇒  ρ = w / (1 + w − r); the last lattice points map to infinity.
            let rho = OUTER_WIDTH / (1.0 + OUTER_WIDTH - r).max(1e-9);
            c * (rho / r)
        };
        self.centre + u.component_mul(&self.half_m)
    }
}

/// Trilinear weights of a cell's corners, in the order of [`Lattice::corner_offsets`].
pub fn corner_weights(f: [f32; 3]) -> [f32; 8] {
    let [x, y, z] = f;
    let (ix, iy, iz) = (1.0 - x, 1.0 - y, 1.0 - z);
    [ix * iy * iz, x * iy * iz, ix * y * iz, x * y * iz, ix * iy * z, x * iy * z, ix * y * z, x * y * z]
}

/// The field's values on a lattice.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// The lattice.
    pub lattice: Lattice,
    /// Raw values per lattice point.
    pub cells: Vec<Cell>,
}

impl Grid {
    /// A grid filled with `value`.
    pub fn filled(lattice: Lattice, value: Cell) -> Grid {
        Grid { lattice, cells: vec![value; lattice.len()] }
    }

    /// The interpolated raw values at a location.
    pub fn sample(&self, location: &Location, offsets: &[usize; 8]) -> Cell {
        let weights = corner_weights(location.fraction);
        let mut out = [0f32; CHANNELS];
        for (offset, w) in offsets.iter().zip(weights) {
            let cell = &self.cells[location.base + offset];
            for c in 0..CHANNELS {
                out[c] += w * cell[c];
            }
        }
        out
    }

    /// The raw density's gradient at a world point inside the inner box, per metre.
    pub fn density_gradient(&self, p: &Vector3<f64>) -> Option<Vector3<f64>> {
        let location = self.lattice.locate(p)?;
        let offsets = self.lattice.corner_offsets();
        let d: [f32; 8] = offsets.map(|o| self.cells[location.base + o][0]);
        let [x, y, z] = location.fraction;
        let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
        // Differences along each axis, interpolated over the other two.
        let gx = lerp(lerp(d[1] - d[0], d[3] - d[2], y), lerp(d[5] - d[4], d[7] - d[6], y), z);
        let gy = lerp(lerp(d[2] - d[0], d[3] - d[1], x), lerp(d[6] - d[4], d[7] - d[5], x), z);
        let gz = lerp(lerp(d[4] - d[0], d[5] - d[1], x), lerp(d[6] - d[2], d[7] - d[3], x), y);
        let per_m = self.lattice.points_per_m();
        Some(Vector3::new(f64::from(gx) * per_m.x, f64::from(gy) * per_m.y, f64::from(gz) * per_m.z))
    }

    /// This field resampled onto `lattice` (same volume, other resolution).
    pub fn resampled(&self, lattice: Lattice) -> Grid {
        let offsets = self.lattice.corner_offsets();
        let scale = [0, 1, 2].map(|i| (self.lattice.dims[i] - 1) as f64 / (lattice.dims[i] - 1) as f64);
        let mut cells = Vec::with_capacity(lattice.len());
        for z in 0..lattice.dims[2] {
            for y in 0..lattice.dims[1] {
                for x in 0..lattice.dims[0] {
                    let g = [x as f64 * scale[0], y as f64 * scale[1], z as f64 * scale[2]];
                    let mut corner = [0usize; 3];
                    let mut fraction = [0f32; 3];
                    for i in 0..3 {
                        let floor = g[i].floor().min((self.lattice.dims[i] - 2) as f64);
                        corner[i] = floor as usize;
                        fraction[i] = (g[i] - floor).clamp(0.0, 1.0) as f32;
                    }
                    let base = self.lattice.index(corner[0], corner[1], corner[2]);
                    cells.push(self.sample(&Location { base, fraction, radius: 0.0 }, &offsets));
                }
            }
        }
        Grid { lattice, cells }
    }
}

/// `ln(1 + eˣ)`, without overflow.
pub fn softplus(x: f32) -> f32 {
    if x > 15.0 { x } else { x.exp().ln_1p() }
}

/// The logistic function.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The raw value whose softplus is `y` (> 0).
pub fn softplus_inverse(y: f32) -> f32 {
    if y > 15.0 { y } else { y.exp_m1().ln() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_lattice() -> Lattice {
        Lattice::over(&Aabb { min: Point3::new(-1.0, -2.0, 0.0), max: Point3::new(1.0, 2.0, 4.0) }, 0.1)
    }

    #[test]
    fn the_inner_box_fills_the_middle_of_the_lattice_with_cubic_cells() {
        let lattice = unit_lattice();
        let per_m = lattice.points_per_m();
        assert!((per_m.x - per_m.y).abs() / per_m.x < 0.05 && (per_m.x - per_m.z).abs() / per_m.x < 0.05, "{per_m}");
        let (g, r) = lattice.coordinates(&Vector3::new(0.0, 0.0, 2.0));
        assert_eq!(r, 0.0);
        for i in 0..3 {
            assert!((g[i] - (lattice.dims[i] - 1) as f64 / 2.0).abs() < 1e-9);
        }
        // The box's corner lands at 1/(1+w) of the half-lattice from the middle.
        let (g, r) = lattice.coordinates(&Vector3::new(1.0, 2.0, 4.0));
        assert!((r - 1.0).abs() < 1e-12);
        let expected = (1.0 + 1.0 / (1.0 + OUTER_WIDTH)) / 2.0 * (lattice.dims[0] - 1) as f64;
        assert!((g[0] - expected).abs() < 1e-9);
    }

    #[test]
    fn far_points_stay_inside_the_lattice_and_the_inverse_contraction_finds_them_again() {
        let lattice = unit_lattice();
        let far = Vector3::new(300.0, -50.0, 2.0);
        assert!(lattice.locate(&far).is_some(), "the contracted shell holds distant points");
        for (x, y, z) in [(3, 4, 5), (0, 20, 30), (lattice.dims[0] / 2, 7, lattice.dims[2] - 3)] {
            let p = lattice.world(x, y, z);
            let (g, _) = lattice.coordinates(&p);
            assert!((g[0] - x as f64).abs() < 1e-6 && (g[1] - y as f64).abs() < 1e-6 && (g[2] - z as f64).abs() < 1e-6);
        }
    }

    #[test]
    fn trilinear_sampling_reproduces_a_linear_field_and_its_gradient() {
        let lattice = unit_lattice();
        let mut grid = Grid::filled(lattice, [0.0; 4]);
        // A density that grows 2 per metre along x inside the inner box.
        for z in 0..lattice.dims[2] {
            for y in 0..lattice.dims[1] {
                for x in 0..lattice.dims[0] {
                    let p = lattice.world(x, y, z);
                    let i = lattice.index(x, y, z);
                    grid.cells[i] = [2.0 * p.x as f32, 0.5, 0.0, 0.0];
                }
            }
        }
        let p = Vector3::new(0.237, -0.41, 1.73);
        let location = lattice.locate(&p).unwrap();
        let value = grid.sample(&location, &lattice.corner_offsets());
        assert!((value[0] - 2.0 * 0.237).abs() < 1e-4, "{}", value[0]);
        assert!((value[1] - 0.5).abs() < 1e-6);
        let gradient = grid.density_gradient(&p).unwrap();
        assert!((gradient - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-3, "{gradient}");
    }

    #[test]
    fn resampling_to_a_finer_lattice_keeps_a_field_linear_in_the_lattice() {
        let lattice = unit_lattice().resized(0.4);
        let mut grid = Grid::filled(lattice, [0.0; 4]);
        let linear = |g: [f64; 3], dims: [usize; 3]| {
            (0.5 * g[0] / (dims[0] - 1) as f64 + 2.0 * g[2] / (dims[2] - 1) as f64) as f32
        };
        for z in 0..lattice.dims[2] {
            for y in 0..lattice.dims[1] {
                for x in 0..lattice.dims[0] {
                    let i = lattice.index(x, y, z);
                    grid.cells[i][0] = linear([x as f64, y as f64, z as f64], lattice.dims);
                }
            }
        }
        let fine = grid.resampled(lattice.resized(0.2));
        assert!(fine.lattice.dims[0] > lattice.dims[0]);
        for (x, y, z) in [(0, 0, 0), (5, 3, 9), (fine.lattice.dims[0] - 1, 2, fine.lattice.dims[2] - 1)] {
            let expected = linear([x as f64, y as f64, z as f64], fine.lattice.dims);
            let got = fine.cells[fine.lattice.index(x, y, z)][0];
            assert!((got - expected).abs() < 1e-5, "({x},{y},{z}): {got} vs {expected}");
        }
    }

    #[test]
    fn the_activations_invert() {
        for y in [1e-4f32, 0.3, 2.0, 40.0] {
            assert!((softplus(softplus_inverse(y)) - y).abs() / y < 1e-3);
        }
        assert!((sigmoid(0.0) - 0.5).abs() < 1e-7);
    }
}
