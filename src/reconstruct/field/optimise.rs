//! Gradients and their optimiser. Each worker thread accumulates the
//! gradients of its rays into a shard of its own (no atomics, no locks),
//! stamping and listing the lattice points it touched; one parallel pass
//! over the listed points (a step touches a tenth of a large lattice or
//! less) then sums the shards, adds the total-variation term, and Adam
//! steps there, leaving untouched points and their moments alone (lazy
//! Adam, as DVGO's and Plenoxels' optimisers do).

use rayon::prelude::*;

use super::grid::{CHANNELS, Cell, Lattice};

/// One worker's gradients for one step.
pub struct Shard {
    /// Gradient per lattice point with the step that last touched it (valid
    /// where that is the current step; side by side, one cache line per access).
    grad: Vec<(Cell, u32)>,
    /// The points stamped this step, each once.
    touched: Vec<u32>,
    /// The step being accumulated.
    step: u32,
    /// Background gradients (raw RGB per bin).
    pub background: Vec<[f32; 3]>,
    /// Exposure gradients per image (gain RGB, offset RGB).
    pub exposure: Vec<[f32; 6]>,
    /// Sum of squared colour errors.
    pub loss: f64,
    /// Rays accumulated.
    pub rays: usize,
    /// Samples those rays evaluated.
    pub samples: usize,
}

impl Shard {
    /// An empty shard for a lattice of `points`, `bins` background bins and `images` images.
    pub fn new(points: usize, bins: usize, images: usize) -> Shard {
        Shard {
            grad: vec![([0.0; CHANNELS], 0); points],
            touched: Vec::new(),
            step: 1,
            background: vec![[0.0; 3]; bins],
            exposure: vec![[0.0; 6]; images],
            loss: 0.0,
            rays: 0,
            samples: 0,
        }
    }

    /// Forgets the last step's gradients (O(1) for the grid: the stamps move on).
    pub fn begin(&mut self, step: u32) {
        self.step = step;
        self.touched.clear();
        self.background.iter_mut().for_each(|g| *g = [0.0; 3]);
        self.exposure.iter_mut().for_each(|g| *g = [0.0; 6]);
        self.loss = 0.0;
        self.rays = 0;
        self.samples = 0;
    }

    /// Adds `gradient` to lattice point `index`.
    #[inline]
    pub fn add(&mut self, index: usize, gradient: Cell) {
        let (g, stamp) = &mut self.grad[index];
        if *stamp == self.step {
            for c in 0..CHANNELS {
                g[c] += gradient[c];
            }
        } else {
            *stamp = self.step;
            *g = gradient;
            self.touched.push(index as u32);
        }
    }

    /// The points touched this step.
    pub fn touched(&self) -> &[u32] {
        &self.touched
    }

    /// The gradient of a touched point.
    pub fn gradient(&self, index: usize) -> Option<Cell> {
        let (g, stamp) = self.grad[index];
        (stamp == self.step).then_some(g)
    }
}

/// The points any of `shards` touched this step, ascending, each once.
pub fn touched(shards: &[Shard]) -> Vec<u32> {
    let mut all: Vec<u32> = shards.iter().flat_map(|s| s.touched.iter().copied()).collect();
    all.par_sort_unstable();
    all.dedup();
    all
}

/// The summed gradient of lattice point `i` over `shards` plus the
/// gradient of `weight · Σ (σᵢ − σⱼ)²` over its lattice neighbours on the
/// raw density (channel 0 of `cells`: smoothing the free space the rays
/// saw, against floaters); `None` when no ray touched it.
pub fn merged_gradient(shards: &[Shard], i: usize, cells: &[Cell], lattice: &Lattice, weight: f32) -> Option<Cell> {
    let mut total: Option<Cell> = None;
    for shard in shards {
        if let Some(g) = shard.gradient(i) {
            let t = total.get_or_insert([0.0; CHANNELS]);
            for c in 0..CHANNELS {
                t[c] += g[c];
            }
        }
    }
    let mut total = total?;
    let [nx, ny, nz] = lattice.dims;
    let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
    let here = cells[i][0];
    let mut tv = 0.0;
    for (at, n, stride) in [(x, nx, 1), (y, ny, nx), (z, nz, nx * ny)] {
        if at > 0 {
            tv += here - cells[i - stride][0];
        }
        if at + 1 < n {
            tv += here - cells[i + stride][0];
        }
    }
    total[0] += 2.0 * weight * tv;
    Some(total)
}

/// Adam's state for a set of `N`-channel parameters.
pub struct Adam<const N: usize> {
    /// First moments.
    m: Vec<[f32; N]>,
    /// Second moments.
    v: Vec<[f32; N]>,
    /// Learning rate per channel.
    pub learning_rate: [f32; N],
    /// Steps taken (for the bias correction).
    t: i32,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.99;
// Small: the density of empty space starts near zero, where softplus passes on
// gradients of 1e-10 and less; a larger epsilon would freeze it there.
const EPSILON: f32 = 1e-15;

impl<const N: usize> Adam<N> {
    /// State for `len` parameters.
    pub fn new(len: usize, learning_rate: [f32; N]) -> Self {
        Adam { m: vec![[0.0; N]; len], v: vec![[0.0; N]; len], learning_rate, t: 0 }
    }

    /// One step over the parameters whose `gradient` is `Some`; the others
    /// keep their values and moments.
    pub fn step(&mut self, params: &mut [[f32; N]], gradient: impl Fn(usize) -> Option<[f32; N]> + Sync) {
        let gradients: Vec<(u32, [f32; N])> =
            (0..params.len()).filter_map(|i| gradient(i).map(|g| (i as u32, g))).collect();
        self.step_sparse(params, &gradients);
    }

    /// One step over the parameters listed with their gradients (each once,
    /// ascending), in parallel over slices of the parameters.
    pub fn step_sparse(&mut self, params: &mut [[f32; N]], gradients: &[(u32, [f32; N])]) {
        const SLICE: usize = 1 << 15;
        self.t += 1;
        let correction1 = 1.0 - BETA1.powi(self.t);
        let correction2 = 1.0 - BETA2.powi(self.t);
        let learning_rate = self.learning_rate;
        params
            .par_chunks_mut(SLICE)
            .zip(self.m.par_chunks_mut(SLICE))
            .zip(self.v.par_chunks_mut(SLICE))
            .enumerate()
            .for_each(|(k, ((p, m), v))| {
                let start = k * SLICE;
                let first = gradients.partition_point(|g| (g.0 as usize) < start);
                let end = gradients.partition_point(|g| (g.0 as usize) < start + SLICE);
                for &(i, g) in &gradients[first..end] {
                    let j = i as usize - start;
                    for c in 0..N {
                        m[j][c] = BETA1 * m[j][c] + (1.0 - BETA1) * g[c];
                        v[j][c] = BETA2 * v[j][c] + (1.0 - BETA2) * g[c] * g[c];
                        let m_hat = m[j][c] / correction1;
                        let v_hat = v[j][c] / correction2;
                        p[j][c] -= learning_rate[c] * m_hat / (v_hat.sqrt() + EPSILON);
                    }
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice_3() -> Lattice {
        Lattice { dims: [3, 3, 3], centre: nalgebra::Vector3::zeros(), half_m: nalgebra::Vector3::repeat(1.0) }
    }

    #[test]
    fn shards_sum_where_touched_and_forget_the_last_step() {
        let mut a = Shard::new(27, 1, 1);
        let mut b = Shard::new(27, 1, 1);
        a.begin(1);
        b.begin(1);
        a.add(3, [1.0, 0.0, 0.0, 0.0]);
        a.add(3, [1.0, 1.0, 0.0, 0.0]);
        b.add(3, [0.5, 0.0, 0.0, 0.0]);
        b.add(7, [0.0, 0.0, 2.0, 0.0]);
        let shards = [a, b];
        assert_eq!(touched(&shards), [3, 7]);
        let flat = vec![[0.0; 4]; 27];
        assert_eq!(merged_gradient(&shards, 3, &flat, &lattice_3(), 1.0), Some([2.5, 1.0, 0.0, 0.0]));
        assert_eq!(merged_gradient(&shards, 7, &flat, &lattice_3(), 1.0), Some([0.0, 0.0, 2.0, 0.0]));
        assert_eq!(merged_gradient(&shards, 5, &flat, &lattice_3(), 1.0), None);
        let [mut a, _] = shards;
        a.begin(2);
        assert_eq!(a.gradient(3), None);
    }

    #[test]
    fn adam_minimises_a_quadratic_and_leaves_untouched_parameters_alone() {
        let mut params = vec![[5.0f32, -3.0], [1.0, 1.0]];
        let mut adam = Adam::new(2, [0.1, 0.1]);
        for _ in 0..500 {
            let snapshot = params.clone();
            adam.step(&mut params, |i| (i == 0).then(|| snapshot[i].map(|p| 2.0 * (p - 1.0))));
        }
        assert!((params[0][0] - 1.0).abs() < 0.05 && (params[0][1] - 1.0).abs() < 0.05, "{:?}", params[0]);
        assert_eq!(params[1], [1.0, 1.0]);
    }

    #[test]
    fn total_variation_pulls_a_spike_towards_its_neighbours() {
        let lattice = lattice_3();
        let mut density = vec![[0.0f32; 4]; 27];
        let centre = lattice.index(1, 1, 1);
        density[centre][0] = 1.0;
        let mut shard = Shard::new(27, 1, 1);
        shard.begin(1);
        shard.add(centre, [0.0; 4]);
        shard.add(0, [0.0; 4]);
        let shards = [shard];
        let g = merged_gradient(&shards, centre, &density, &lattice, 0.5).unwrap();
        assert!((g[0] - 6.0).abs() < 1e-6, "six neighbours below it");
        assert_eq!(merged_gradient(&shards, 0, &[[0.0; 4]; 27], &lattice, 0.5).unwrap()[0], 0.0);
    }
}
