//! Volume rendering of the field: march a ray through the lattice in
//! steps of half a cell (longer in the contracted shell, so each step
//! crosses about half a cell there too), skip cells the occupancy grid
//! marks empty, stop once the transmittance is spent, and alpha-composite
//! `C = Σ Tᵢ αᵢ cᵢ + T_N · background`, with `αᵢ = 1 − exp(−σᵢ · ½)`,
//! `σ = softplus(raw density)` and `c = sigmoid(raw colour)`.
//!
//! Training runs the same march and then the analytic backward pass,
//! written without the `1/(1 − α)` that makes the usual form unstable:
//! `∂C/∂σᵢ = ½ (Tᵢ₊₁ cᵢ − Sᵢ)` with `Sᵢ` the colour composited behind
//! sample i (background included).

use nalgebra::Vector3;

use super::background::Background;
use super::grid::{CHANNELS, Cell, Grid, Lattice, Location, OUTER_WIDTH, corner_weights, sigmoid, softplus};
use super::occupancy::{BLOCK_CELLS, Blocks, Occupancy};
use super::optimise::Shard;

/// Marching step, in lattice cells.
pub const STEP_CELLS: f32 = 0.5;

/// A ray stops once less than this much light is left.
const STOP_TRANSMITTANCE: f32 = 1e-3;

/// The radiance field: its grid, which cells may hold matter, and the background.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// Raw density and colour.
    pub grid: Grid,
    /// Per cell (indexed by its lowest corner): whether a sample there can be non-empty.
    occupied: Occupancy,
    /// The same per block of cells, for skipping empty space.
    blocks: Blocks,
    /// What rays see beyond the lattice.
    pub background: Background,
}

/// A rendered ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rendered {
    /// Colour, 0–1.
    pub rgb: [f32; 3],
    /// Opacity accumulated inside the lattice, 0–1.
    pub opacity: f32,
    /// Distance along the ray where the opacity passes ½ (nerfstudio's median depth), metres.
    pub median_m: Option<f64>,
}

/// One sample kept for the backward pass.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    location: Location,
    /// softplus′ of the raw density.
    density_slope: f32,
    rgb: [f32; 3],
    alpha: f32,
    transmittance: f32,
}

/// A training ray with its pixel's colour.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    /// Camera centre, world metres.
    pub origin: Vector3<f64>,
    /// Unit direction, world.
    pub direction: Vector3<f64>,
    /// The pixel's colour, 0–1.
    pub target: [f32; 3],
    /// The image's index (its exposure).
    pub image: usize,
}

impl Field {
    /// A field of uniform, nearly transparent grey: each step absorbs `initial_alpha`.
    pub fn new(lattice: Lattice, initial_alpha: f32) -> Field {
        let sigma = -(1.0 - initial_alpha).ln() / STEP_CELLS;
        let grid = Grid::filled(lattice, [super::grid::softplus_inverse(sigma), 0.0, 0.0, 0.0]);
        Field::from_parts(grid, Occupancy::all(lattice.len()), Background::default())
    }

    /// A field of these parts (`occupied` over the grid's cells).
    pub fn from_parts(grid: Grid, occupied: Occupancy, background: Background) -> Field {
        let blocks = Blocks::of(&occupied, grid.lattice.dims);
        Field { grid, occupied, blocks, background }
    }

    /// Which cells may hold matter.
    pub fn occupancy(&self) -> &Occupancy {
        &self.occupied
    }

    /// Replaces which cells may hold matter.
    pub fn set_occupancy(&mut self, occupied: Occupancy) {
        self.blocks = Blocks::of(&occupied, self.grid.lattice.dims);
        self.occupied = occupied;
    }

    /// Marks as empty the cells with no lattice point within one point of
    /// their corners that absorbs `min_alpha` per step or more (the margin
    /// lets a surface still move or grow by a cell), and those outside
    /// `allowed` when given.
    pub fn update_occupancy(&mut self, min_alpha: f32, allowed: Option<&Occupancy>) {
        let min_raw = super::grid::softplus_inverse(-(1.0 - min_alpha).ln() / STEP_CELLS);
        let lattice = self.grid.lattice;
        let [nx, ny, nz] = lattice.dims;
        let mut mask: Vec<bool> = self.grid.cells.iter().map(|c| c[0] >= min_raw).collect();
        // Dilate by one point along each axis in turn (a 3 × 3 × 3 max filter).
        for (stride, n) in [(1, nx), (nx, ny), (nx * ny, nz)] {
            let source = mask.clone();
            for (i, m) in mask.iter_mut().enumerate() {
                let at = (i / stride) % n;
                *m = source[i] || (at > 0 && source[i - stride]) || (at + 1 < n && source[i + stride]);
            }
        }
        let offsets = lattice.corner_offsets();
        let occupied = Occupancy::from_fn(lattice.len(), |i| {
            let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
            x + 1 < nx
                && y + 1 < ny
                && z + 1 < nz
                && allowed.is_none_or(|a| a.contains(i))
                && offsets.iter().any(|o| mask[i + o])
        });
        self.set_occupancy(occupied);
    }

    /// Fraction of cells marked occupied.
    pub fn occupied_fraction(&self) -> f64 {
        self.occupied.count() as f64 / self.occupied.len().max(1) as f64
    }

    /// Walks the ray from `near_m` to `far_m`, calling `visit(location, raw, t_m, step_m)` at each
    /// occupied sample until it returns false or the ray leaves the lattice. In the
    /// inner box an empty block is crossed in one stride of whole steps, so the
    /// samples are the ones the half-cell walk would have taken.
    fn march(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        near_m: f64,
        far_m: f64,
        jitter: f64,
        mut visit: impl FnMut(&Location, Cell, f64, f64) -> bool,
    ) {
        let lattice = &self.grid.lattice;
        let offsets = lattice.corner_offsets();
        let [nx, ny, _] = lattice.dims;
        let unit_m = f64::from(STEP_CELLS) * lattice.voxel_m();
        let mut t = near_m + jitter * unit_m;
        while t <= far_m {
            let Some(location) = lattice.locate(&(origin + direction * t)) else { return };
            let base = location.base;
            // Radially the contraction shrinks distances by w / r²: step as far as half a cell there.
            let step_m =
                if location.radius > 1.0 { unit_m * location.radius * location.radius / OUTER_WIDTH } else { unit_m };
            if self.occupied.contains(base) {
                let raw = self.grid.sample(&location, &offsets);
                if !visit(&location, raw, t, step_m) {
                    return;
                }
            } else if location.radius <= 1.0 {
                // An empty cell: if its whole block is empty, cross the block (only
                // then are the cell's coordinates worth their divisions).
                let cell = [base % nx, (base / nx) % ny, base / (nx * ny)];
                if !self.blocks.contains_cell(cell) {
                    let exit_m = self.block_exit_m(origin, direction, cell);
                    t += ((exit_m - t) / unit_m).ceil().max(1.0) * unit_m;
                    continue;
                }
            }
            t += step_m;
        }
    }

    /// Where the ray leaves the block of `cell`, clipped to the inner box (beyond it
    /// the lattice is contracted and blocks are no boxes in the world), metres.
    fn block_exit_m(&self, origin: &Vector3<f64>, direction: &Vector3<f64>, cell: [usize; 3]) -> f64 {
        let lattice = &self.grid.lattice;
        let extent = 1.0 + OUTER_WIDTH;
        let mut exit_m = f64::INFINITY;
        for i in 0..3 {
            if direction[i] == 0.0 {
                continue;
            }
            let first = (cell[i] / BLOCK_CELLS * BLOCK_CELLS) as f64;
            let g =
                if direction[i] > 0.0 { (first + BLOCK_CELLS as f64).min((lattice.dims[i] - 1) as f64) } else { first };
            let u = (g / (lattice.dims[i] - 1) as f64 * 2.0 * extent - extent).clamp(-1.0, 1.0);
            let world = lattice.centre[i] + u * lattice.half_m[i];
            exit_m = exit_m.min((world - origin[i]) / direction[i]);
        }
        exit_m
    }

    /// Renders one ray (no jitter) starting `near_m` from its origin.
    pub fn render(&self, origin: &Vector3<f64>, direction: &Vector3<f64>, near_m: f64) -> Rendered {
        let mut transmittance = 1f32;
        let mut rgb = [0f32; 3];
        let mut median_m = None;
        self.march(origin, direction, near_m, f64::INFINITY, 0.5, |_, raw, t, step_m| {
            let alpha = 1.0 - (-softplus(raw[0]) * STEP_CELLS).exp();
            let weight = transmittance * alpha;
            if median_m.is_none() && 1.0 - transmittance + weight >= 0.5 && weight > 0.0 {
                let fraction = f64::from((0.5 - (1.0 - transmittance)) / weight);
                median_m = Some(t - step_m / 2.0 + fraction * step_m);
            }
            for c in 0..3 {
                rgb[c] += weight * sigmoid(raw[c + 1]);
            }
            transmittance *= 1.0 - alpha;
            transmittance > STOP_TRANSMITTANCE
        });
        let background = self.background.colour(&Background::blend(direction));
        for c in 0..3 {
            rgb[c] += transmittance * background[c];
        }
        Rendered { rgb, opacity: 1.0 - transmittance, median_m }
    }

    /// The median depth alone (metres along the ray, where the opacity passes ½),
    /// if it is nearer than `far_m`: the march stops there, which is what makes
    /// extracting points cheap.
    pub fn median_depth(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        near_m: f64,
        far_m: f64,
    ) -> Option<f64> {
        let mut transmittance = 1f32;
        let mut median_m = None;
        self.march(origin, direction, near_m, far_m, 0.5, |_, raw, t, step_m| {
            let alpha = 1.0 - (-softplus(raw[0]) * STEP_CELLS).exp();
            let weight = transmittance * alpha;
            if 1.0 - transmittance + weight >= 0.5 && weight > 0.0 {
                let fraction = f64::from((0.5 - (1.0 - transmittance)) / weight);
                median_m = Some(t - step_m / 2.0 + fraction * step_m);
                return false;
            }
            transmittance *= 1.0 - alpha;
            true
        });
        median_m
    }

    /// Renders `ray` with the image's exposure (`gain`, `offset` per channel), adds the
    /// gradients of `scale · |colour − target|²` to `shard`, and returns the squared error.
    #[allow(clippy::too_many_arguments)]
    pub fn train_ray(
        &self,
        ray: &Ray,
        exposure: &[f32; 6],
        near_m: f64,
        jitter: f64,
        scale: f32,
        shard: &mut Shard,
        samples: &mut Vec<Sample>,
    ) -> f32 {
        samples.clear();
        let mut transmittance = 1f32;
        self.march(&ray.origin, &ray.direction, near_m, f64::INFINITY, jitter, |location, raw, _, _| {
            let alpha = 1.0 - (-softplus(raw[0]) * STEP_CELLS).exp();
            let rgb = [sigmoid(raw[1]), sigmoid(raw[2]), sigmoid(raw[3])];
            samples.push(Sample { location: *location, density_slope: sigmoid(raw[0]), rgb, alpha, transmittance });
            transmittance *= 1.0 - alpha;
            transmittance > STOP_TRANSMITTANCE
        });
        let blend = Background::blend(&ray.direction);
        let background = self.background.colour(&blend);
        let mut colour = [0f32; 3];
        for s in samples.iter() {
            let weight = s.transmittance * s.alpha;
            for c in 0..3 {
                colour[c] += weight * s.rgb[c];
            }
        }
        for c in 0..3 {
            colour[c] += transmittance * background[c];
        }
        // Exposure: observed = colour · gain + offset.
        let mut loss = 0f32;
        let mut d_colour = [0f32; 3];
        let gradient_exposure = &mut shard.exposure[ray.image];
        for c in 0..3 {
            let error = colour[c] * exposure[c] + exposure[c + 3] - ray.target[c];
            loss += error * error;
            let d_observed = 2.0 * error * scale;
            gradient_exposure[c] += d_observed * colour[c];
            gradient_exposure[c + 3] += d_observed;
            d_colour[c] = d_observed * exposure[c];
        }
        for (&bin, &w) in blend.0.iter().zip(&blend.1) {
            for c in 0..3 {
                shard.background[bin][c] += transmittance * d_colour[c] * background[c] * (1.0 - background[c]) * w;
            }
        }
        let offsets = self.grid.lattice.corner_offsets();
        let mut in_front = [0f32; 3];
        for s in samples.iter() {
            let weight = s.transmittance * s.alpha;
            let rgb = s.rgb;
            let mut behind_dot = 0f32;
            let mut own_dot = 0f32;
            for c in 0..3 {
                in_front[c] += weight * rgb[c];
                behind_dot += (colour[c] - in_front[c]) * d_colour[c];
                own_dot += rgb[c] * d_colour[c];
            }
            let after = s.transmittance * (1.0 - s.alpha);
            let d_sigma = STEP_CELLS * (after * own_dot - behind_dot);
            let mut d_raw: Cell = [d_sigma * s.density_slope, 0.0, 0.0, 0.0];
            for c in 0..3 {
                d_raw[c + 1] = weight * d_colour[c] * rgb[c] * (1.0 - rgb[c]);
            }
            for (offset, w) in offsets.iter().zip(corner_weights(s.location.fraction)) {
                let mut g = [0f32; CHANNELS];
                for c in 0..CHANNELS {
                    g[c] = d_raw[c] * w;
                }
                shard.add(s.location.base + offset, g);
            }
        }
        shard.loss += f64::from(loss);
        shard.rays += 1;
        shard.samples += samples.len();
        loss
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::Aabb;
    use nalgebra::Point3;

    fn small_field() -> Field {
        let lattice =
            Lattice::over(&Aabb { min: Point3::new(-1.0, -1.0, -1.0), max: Point3::new(1.0, 1.0, 1.0) }, 0.25);
        let mut field = Field::new(lattice, 0.01);
        let mut rng = crate::rng::SplitMix64::new(3);
        for cell in field.grid.cells.iter_mut() {
            *cell = [(4.0 * rng.uniform() - 3.0) as f32, (4.0 * rng.uniform() - 2.0) as f32, 0.3, -0.4];
        }
        for bin in field.background.bins.iter_mut() {
            *bin = [0.2, -0.1, 0.4];
        }
        field
    }

    fn ray() -> Ray {
        Ray {
            origin: Vector3::new(-3.0, 0.1, 0.05),
            direction: Vector3::new(1.0, 0.02, -0.01).normalize(),
            target: [0.2, 0.7, 0.4],
            image: 0,
        }
    }

    const EXPOSURE: [f32; 6] = [1.1, 0.9, 1.0, 0.02, -0.01, 0.0];

    fn loss(field: &Field) -> f32 {
        let mut shard = Shard::new(field.grid.cells.len(), field.background.bins.len(), 1);
        shard.begin(1);
        field.train_ray(&ray(), &EXPOSURE, 0.1, 0.5, 1.0, &mut shard, &mut Vec::new())
    }

    #[test]
    fn the_backward_pass_matches_finite_differences() {
        let field = small_field();
        let mut shard = Shard::new(field.grid.cells.len(), field.background.bins.len(), 1);
        shard.begin(1);
        field.train_ray(&ray(), &EXPOSURE, 0.1, 0.5, 1.0, &mut shard, &mut Vec::new());
        // The cells with the largest density gradients, and a colour channel.
        let mut touched: Vec<usize> = (0..field.grid.cells.len()).filter(|&i| shard.gradient(i).is_some()).collect();
        let density_gradient = |i: usize| shard.gradient(i).map_or(0.0, |g| g[0].abs());
        touched.sort_by(|&a, &b| density_gradient(b).total_cmp(&density_gradient(a)));
        assert!(touched.len() > 20, "the ray crosses the box");
        for &i in touched.iter().take(6) {
            for channel in [0, 1] {
                let h = 1e-2f32;
                let mut plus = field.clone();
                plus.grid.cells[i][channel] += h;
                let mut minus = field.clone();
                minus.grid.cells[i][channel] -= h;
                let numeric = (loss(&plus) - loss(&minus)) / (2.0 * h);
                let analytic = shard.gradient(i).unwrap()[channel];
                assert!(
                    (numeric - analytic).abs() < 2e-2 * analytic.abs().max(1e-2),
                    "cell {i} channel {channel}: analytic {analytic}, numeric {numeric}"
                );
            }
        }
    }

    #[test]
    fn an_opaque_wall_stops_the_ray_at_its_median_depth() {
        let lattice =
            Lattice::over(&Aabb { min: Point3::new(-1.0, -1.0, -1.0), max: Point3::new(1.0, 1.0, 1.0) }, 0.05);
        let mut field = Field::new(lattice, 1e-4);
        for cell in field.grid.cells.iter_mut() {
            *cell = [cell[0], 8.0, -8.0, -8.0];
        }
        for z in 0..lattice.dims[2] {
            for y in 0..lattice.dims[1] {
                for x in 0..lattice.dims[0] {
                    let p = lattice.world(x, y, z);
                    if p.x > 0.3 && p.x < 0.6 {
                        field.grid.cells[lattice.index(x, y, z)][0] = 30.0;
                    }
                }
            }
        }
        let rendered = field.render(&Vector3::new(-3.0, 0.0, 0.0), &Vector3::x(), 0.1);
        assert!(rendered.opacity > 0.999);
        assert!(rendered.rgb[0] > 0.95 && rendered.rgb[1] < 0.05, "{:?}", rendered.rgb);
        let median = rendered.median_m.unwrap();
        assert!((median - 3.3).abs() < 0.05, "the wall's face is 3.3 m away, got {median}");
        assert_eq!(field.median_depth(&Vector3::new(-3.0, 0.0, 0.0), &Vector3::x(), 0.1, f64::INFINITY), Some(median));
        assert_eq!(
            field.median_depth(&Vector3::new(-3.0, 0.0, 0.0), &Vector3::x(), 0.1, 3.2),
            None,
            "the wall is beyond 3.2 m"
        );
        let missed = field.render(&Vector3::new(-3.0, 0.0, 0.0), &-Vector3::x(), 0.1);
        assert!(missed.opacity < 0.2 && missed.median_m.is_none());
        assert_eq!(field.median_depth(&Vector3::new(-3.0, 0.0, 0.0), &-Vector3::x(), 0.1, f64::INFINITY), None);
    }

    #[test]
    fn empty_cells_are_skipped_once_the_occupancy_grid_knows_them() {
        let mut field = small_field();
        for cell in field.grid.cells.iter_mut() {
            cell[0] = -20.0;
        }
        field.update_occupancy(1e-4, None);
        assert_eq!(field.occupied_fraction(), 0.0);
        let rendered = field.render(&ray().origin, &ray().direction, 0.1);
        let background = field.background.colour(&Background::blend(&ray().direction));
        assert_eq!(rendered.rgb, background);
    }

    #[test]
    fn skipping_empty_blocks_renders_exactly_what_the_half_cell_walk_renders() {
        // A thin, lumpy shell of matter in a fine lattice: most blocks empty, a few full.
        let lattice =
            Lattice::over(&Aabb { min: Point3::new(-1.0, -1.0, -1.0), max: Point3::new(1.0, 1.0, 1.0) }, 0.04);
        let mut field = Field::new(lattice, 1e-4);
        let mut rng = crate::rng::SplitMix64::new(11);
        for z in 0..lattice.dims[2] {
            for y in 0..lattice.dims[1] {
                for x in 0..lattice.dims[0] {
                    let p = lattice.world(x, y, z);
                    let i = lattice.index(x, y, z);
                    let shell = (p.norm() - 0.6).abs() < 0.08 || (p - Vector3::new(0.7, 0.7, -0.7)).norm() < 0.1;
                    field.grid.cells[i] =
                        [if shell { 2.0 * rng.uniform() as f32 } else { -30.0 }, rng.uniform() as f32, 0.5, -0.5];
                }
            }
        }
        field.update_occupancy(1e-3, None);
        let mut walking = field.clone();
        walking.blocks = Blocks::of(&Occupancy::all(lattice.len()), lattice.dims);
        assert!(field.blocks != walking.blocks, "some blocks must be empty for the test to mean anything");
        for k in 0..200 {
            let origin = Vector3::new(-3.0 + 0.01 * f64::from(k), 2.5 - 0.02 * f64::from(k), 0.3 + 0.01 * f64::from(k));
            let target = Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, rng.uniform() - 0.5);
            let direction = (target - origin).normalize();
            let (fast, slow) = (field.render(&origin, &direction, 0.1), walking.render(&origin, &direction, 0.1));
            for c in 0..3 {
                assert!((fast.rgb[c] - slow.rgb[c]).abs() < 1e-5, "ray {k}: {:?} against {:?}", fast.rgb, slow.rgb);
            }
            assert!((fast.opacity - slow.opacity).abs() < 1e-5, "ray {k}");
            match (fast.median_m, slow.median_m) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-6, "ray {k}: median {a} against {b}"),
                (a, b) => assert_eq!(a, b, "ray {k}"),
            }
        }
    }
}
