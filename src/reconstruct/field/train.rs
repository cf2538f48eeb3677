//! Training the field on the capture's pixels: batches of random rays
//! from the training views, the photometric loss with a learned exposure
//! per image, total variation on the density, sparse Adam with an
//! exponentially decaying learning rate, coarse-to-fine stages (the grid
//! resampled finer, its densities rescaled so the opacity per metre
//! stays), and the occupancy grid refreshed as free space is carved out.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::grid::{Lattice, softplus, softplus_inverse};
use super::occupancy::Occupancy;
use super::optimise::{self, Adam, Shard, merged_gradient};
use super::prior::{self, Prior};
use super::render::{Field, Ray};
use crate::reconstruct::Progress;
use crate::reconstruct::input::View;
use crate::rng::SplitMix64;

/// The training schedule and its weights.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainParams {
    /// Lattice points along the inner box's longest side at the last stage.
    pub final_points: usize,
    /// Stages: (resolution as a fraction of the last, iterations).
    pub stages: Vec<(f64, usize)>,
    /// Rays per step.
    pub batch_rays: usize,
    /// Adam's learning rates for raw density and raw colour.
    pub learning_rate_density: f32,
    /// …and colour.
    pub learning_rate_colour: f32,
    /// The learning rates fall exponentially to this fraction by the last step.
    pub final_learning_rate_fraction: f32,
    /// Weight of the density's total variation.
    pub tv_weight: f32,
    /// Absorption per step of the untrained field: nearly none, so surfaces
    /// grow where the images need them instead of fog being carved away (DVGO).
    pub initial_alpha: f32,
    /// Cells whose corners all absorb less than this per step are skipped.
    pub min_alpha: f32,
    /// Steps between occupancy refreshes.
    pub occupancy_every: usize,
    /// With a stereo prior: absorption per step given around its points at the start.
    pub prior_alpha: f32,
    /// Seed of the ray sampling.
    pub seed: u64,
}

impl Default for TrainParams {
    fn default() -> Self {
        TrainParams {
            final_points: 160,
            stages: vec![(0.25, 1000), (0.5, 1000), (1.0, 1000)],
            batch_rays: 4096,
            learning_rate_density: 0.1,
            learning_rate_colour: 0.1,
            final_learning_rate_fraction: 0.1,
            tv_weight: 1e-5,
            initial_alpha: 1e-6,
            min_alpha: 1e-3,
            occupancy_every: 100,
            prior_alpha: 0.3,
            seed: 1,
        }
    }
}

/// The first stage's fewest steps.
pub const MIN_FIRST_STAGE_STEPS: usize = 300;

impl TrainParams {
    /// Scales every stage's steps so they sum to about `total`; the first
    /// keeps at least [`MIN_FIRST_STAGE_STEPS`] (surfaces must have grown out
    /// of empty space before the occupancy grid skips anything), the others one.
    pub fn scale_steps_to(&mut self, total: usize) {
        let current: usize = self.stages.iter().map(|s| s.1).sum();
        for (i, stage) in self.stages.iter_mut().enumerate() {
            let least = if i == 0 { MIN_FIRST_STAGE_STEPS } else { 1 };
            stage.1 = (stage.1 * total).div_ceil(current.max(1)).max(least);
        }
    }
}

/// A training view's rays, precomputed.
struct TrainingView<'a> {
    view: &'a View,
    world_from_camera: Matrix3<f64>,
    centre: Vector3<f64>,
}

/// How training went.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// Steps taken.
    pub iterations: usize,
    /// Mean squared colour error per stage's last 50 steps.
    pub stage_mse: Vec<f64>,
    /// Samples evaluated per ray, per stage's last 50 steps.
    pub samples_per_ray: Vec<f64>,
    /// Occupied cells at the end, fraction.
    pub occupied_fraction: f64,
    /// Learned exposure per training view (gain RGB, offset RGB).
    pub exposure: Vec<[f32; 6]>,
}

impl TrainReport {
    /// The mean learned exposure: the one a view whose own is unknown (a
    /// held-out view) is rendered with, as nerfstudio's nerfacto renders
    /// evaluation views with the average appearance embedding. Identity
    /// when no view was trained.
    pub fn mean_exposure(&self) -> [f32; 6] {
        if self.exposure.is_empty() {
            return IDENTITY_EXPOSURE;
        }
        let mut mean = [0f32; 6];
        for e in &self.exposure {
            (0..6).for_each(|c| mean[c] += e[c]);
        }
        mean.map(|m| m / self.exposure.len() as f32)
    }
}

/// Gain 1 and offset 0 on every channel.
pub const IDENTITY_EXPOSURE: [f32; 6] = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0];

/// The unit world direction through pixel (u, v) of `view`.
pub fn pixel_direction(view: &View, world_from_camera: &Matrix3<f64>, u: f64, v: f64) -> Vector3<f64> {
    (world_from_camera * view.camera.ray(u, v)).normalize()
}

/// Trains a field on `views` over `inner`, from a stereo `prior` when given
/// (the hybrid backend: carved space is never sampled, the first stage starts
/// from the stereo surface). `None` when cancelled.
pub fn train(
    views: &[&View],
    inner: &crate::cloud::Aabb,
    params: &TrainParams,
    prior: Option<&Prior>,
    progress: &dyn Progress,
) -> Option<(Field, TrainReport)> {
    let training: Vec<TrainingView> = views
        .iter()
        .map(|v| TrainingView { view: v, world_from_camera: v.world_from_camera_rotation(), centre: v.centre() })
        .collect();
    let longest_m = (inner.max - inner.min).max();
    let final_voxel_m = longest_m / params.final_points as f64;
    let total: usize = params.stages.iter().map(|s| s.1).sum();
    progress.stage("training", total);
    let shards_count = rayon::current_num_threads().clamp(1, 8);
    let mut rng = SplitMix64::new(params.seed);
    let mut exposure = vec![IDENTITY_EXPOSURE; training.len()];
    let mut field: Option<Field> = None;
    let mut background_adam = None;
    let mut exposure_adam = Adam::<6>::new(training.len(), [1e-3; 6]);
    let mut step_global = 0usize;
    let mut carved: Option<(Lattice, Occupancy)> = None;
    let mut stage_mse = Vec::new();
    let mut samples_per_ray = Vec::new();
    for &(fraction, iterations) in &params.stages {
        let stage_started = std::time::Instant::now();
        let lattice = Lattice::over(inner, final_voxel_m / fraction);
        // Carved once, on the first (coarsest) lattice: finer ones look it up.
        let allowed = match (prior, &carved) {
            (Some(prior), None) => {
                let started = std::time::Instant::now();
                let allowed = prior.allowed(&lattice, views);
                tracing::debug!(
                    "carved {} of {} cells in {:.1} s",
                    allowed.len() - allowed.count(),
                    allowed.len(),
                    started.elapsed().as_secs_f64()
                );
                carved = Some((lattice, allowed.clone()));
                Some(allowed)
            }
            (Some(_), Some((coarse, allowed))) => Some(prior::resampled(coarse, allowed, &lattice)),
            (None, _) => None,
        };
        let mut current = match field.take() {
            None => {
                let mut field = Field::new(lattice, params.initial_alpha);
                if let (Some(prior), Some(allowed)) = (prior, &allowed) {
                    prior.seed(&mut field.grid, params.prior_alpha);
                    field.set_occupancy(allowed.clone());
                }
                field
            }
            Some(previous) => {
                let ratio = (previous.grid.lattice.voxel_m() / lattice.voxel_m()) as f32;
                let mut grid = previous.grid.resampled(lattice);
                // Same opacity per metre with more, smaller steps.
                for cell in &mut grid.cells {
                    cell[0] = softplus_inverse((softplus(cell[0]) * ratio).max(1e-12));
                }
                let mut next = Field::from_parts(grid, Occupancy::all(lattice.len()), previous.background);
                next.update_occupancy(params.min_alpha, allowed.as_ref());
                next
            }
        };
        let bins = current.background.bins.len();
        let background_adam = background_adam.get_or_insert_with(|| Adam::<3>::new(bins, [0.01; 3]));
        let mut adam = Adam::<4>::new(lattice.len(), [0.0; 4]);
        let mut shards: Vec<Shard> =
            (0..shards_count).map(|_| Shard::new(lattice.len(), bins, training.len())).collect();
        let near_m = 2.0 * lattice.voxel_m();
        let mut recent = Vec::new();
        let mut recent_samples = Vec::new();
        for iteration in 0..iterations {
            if progress.cancelled() {
                return None;
            }
            let decay = params.final_learning_rate_fraction.powf(step_global as f32 / total.max(1) as f32);
            adam.learning_rate = [
                params.learning_rate_density * decay,
                params.learning_rate_colour * decay,
                params.learning_rate_colour * decay,
                params.learning_rate_colour * decay,
            ];
            let rays: Vec<(Ray, f64)> = (0..params.batch_rays)
                .map(|_| {
                    let image = rng.below(training.len());
                    let t = &training[image];
                    let camera = &t.view.camera;
                    let (x, y) = (rng.below(camera.width_px as usize), rng.below(camera.height_px as usize));
                    let pixel = t.view.rgb[y * camera.width_px as usize + x];
                    let direction = pixel_direction(t.view, &t.world_from_camera, x as f64 + 0.5, y as f64 + 0.5);
                    let target = pixel.map(|c| f32::from(c) / 255.0);
                    (Ray { origin: t.centre, direction, target, image }, rng.uniform())
                })
                .collect();
            let step = (step_global + 1) as u32;
            let chunk = params.batch_rays.div_ceil(shards_count);
            // The loss summed over the batch (Adam does not mind the scale).
            let scale = 1.0;
            let model = &current;
            let exposures = &exposure;
            shards.par_iter_mut().zip(rays.par_chunks(chunk)).for_each(|(shard, batch)| {
                shard.begin(step);
                let mut samples = Vec::with_capacity(256);
                for (ray, jitter) in batch {
                    model.train_ray(ray, &exposures[ray.image], near_m, *jitter, scale, shard, &mut samples);
                }
            });
            // Every gradient first, from the field as it was (the smoothness term reads
            // neighbours), then the updates. Where the rays touched much of the lattice
            // (a foggy early field), scanning it beats sorting the shards' lists.
            let (tv_weight, shards_ref, cells) = (params.tv_weight, &shards, &current.grid.cells);
            let gradient_of =
                |i: u32| merged_gradient(shards_ref, i as usize, cells, &lattice, tv_weight).map(|g| (i, g));
            let listed: usize = shards.iter().map(|s| s.touched().len()).sum();
            let gradients: Vec<(u32, [f32; 4])> = if listed * 4 > lattice.len() {
                (0..lattice.len() as u32).into_par_iter().filter_map(gradient_of).collect()
            } else {
                optimise::touched(&shards).into_par_iter().filter_map(gradient_of).collect()
            };
            adam.step_sparse(&mut current.grid.cells, &gradients);
            let mut background = vec![[0f32; 3]; bins];
            let mut exposures = vec![[0f32; 6]; training.len()];
            let (mut loss, mut count, mut sampled) = (0.0, 0usize, 0usize);
            for shard in &shards {
                for (total, g) in background.iter_mut().zip(&shard.background) {
                    (0..3).for_each(|c| total[c] += g[c]);
                }
                for (total, g) in exposures.iter_mut().zip(&shard.exposure) {
                    (0..6).for_each(|c| total[c] += g[c]);
                }
                loss += shard.loss;
                count += shard.rays;
                sampled += shard.samples;
            }
            background_adam.step(&mut current.background.bins, |i| Some(background[i]));
            // The first image's exposure is the reference (colour and exposure trade off otherwise).
            exposure_adam.step(&mut exposure, |i| (i > 0).then(|| exposures[i]));
            recent.push(loss / (3 * count.max(1)) as f64);
            recent_samples.push(sampled as f64 / count.max(1) as f64);
            if recent.len() > 50 {
                recent.remove(0);
                recent_samples.remove(0);
            }
            // The first stage grows surfaces out of empty space: nothing is skipped until it ends.
            if field_is_refined(&params.stages, fraction) && (iteration + 1) % params.occupancy_every == 0 {
                current.update_occupancy(params.min_alpha, allowed.as_ref());
            }
            step_global += 1;
            progress.advance();
        }
        stage_mse.push(recent.iter().sum::<f64>() / recent.len().max(1) as f64);
        samples_per_ray.push(recent_samples.iter().sum::<f64>() / recent_samples.len().max(1) as f64);
        let inner_occupied = (0..lattice.len())
            .filter(|&i| current.occupancy().contains(i))
            .filter(|&i| {
                let [nx, ny, _] = lattice.dims;
                let p = lattice.world(i % nx, (i / nx) % ny, i / (nx * ny));
                lattice.normalised(&p).1 <= 1.0
            })
            .count();
        tracing::debug!(
            "field stage at {} points: {:.1} s, mse {:.5}, occupied {:.3} ({} inner cells), {:.0} samples per ray",
            lattice.len(),
            stage_started.elapsed().as_secs_f64(),
            stage_mse.last().copied().unwrap_or(f64::NAN),
            current.occupied_fraction(),
            inner_occupied,
            samples_per_ray.last().copied().unwrap_or(f64::NAN)
        );
        field = Some(current);
    }
    let field = field?;
    let occupied_fraction = field.occupied_fraction();
    Some((field, TrainReport { iterations: step_global, stage_mse, samples_per_ray, occupied_fraction, exposure }))
}

/// Whether a stage after the first is running (its occupancy starts from a trained field).
fn field_is_refined(stages: &[(f64, usize)], fraction: f64) -> bool {
    stages.first().is_some_and(|s| s.0 != fraction)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_the_steps_keeps_the_stages_proportions() {
        let mut params = TrainParams { stages: vec![(0.25, 100), (0.5, 300), (1.0, 600)], ..TrainParams::default() };
        params.scale_steps_to(10_000);
        assert_eq!(params.stages.iter().map(|s| s.1).collect::<Vec<_>>(), [1000, 3000, 6000]);
        params.scale_steps_to(10);
        assert_eq!(params.stages.iter().map(|s| s.1).collect::<Vec<_>>(), [MIN_FIRST_STAGE_STEPS, 3, 6]);
    }

    #[test]
    fn the_mean_exposure_averages_the_views_gains_and_offsets_and_is_the_identity_without_views() {
        let report = |exposure: Vec<[f32; 6]>| TrainReport {
            iterations: 0,
            stage_mse: Vec::new(),
            samples_per_ray: Vec::new(),
            occupied_fraction: 0.0,
            exposure,
        };
        assert_eq!(report(Vec::new()).mean_exposure(), IDENTITY_EXPOSURE);
        let mean = report(vec![IDENTITY_EXPOSURE, [1.2, 1.1, 0.9, 0.04, -0.02, 0.0]]).mean_exposure();
        let expected = [1.1, 1.05, 0.95, 0.02, -0.01, 0.0];
        assert!(mean.iter().zip(expected).all(|(m, e)| (m - e).abs() < 1e-6), "{mean:?}");
    }
}
