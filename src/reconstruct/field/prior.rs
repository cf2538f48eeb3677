//! The `hybrid` backend's head start: what multi-view stereo already knows,
//! handed to the field before it sees a pixel (traditional and neural
//! reconstruction combined, the paper's own future work).
//!
//! Two things are known from the stereo depths that neighbour views agree
//! on. Space between a camera and the surface it saw is empty: a cell that
//! rays of at least [`MIN_FREE_VOTES`] views cross short of their surface is
//! carved, and never sampled — unless a stereo point lies within
//! [`SURFACE_GUARD_CELLS`] of it, since rays that graze a silhouette cross
//! cells the surface also passes through. And the surface is where the
//! fused points are: the lattice points around each get a density and the
//! point's colour, so training starts from the shape instead of from fog.

use rayon::prelude::*;

use super::grid::{Grid, Lattice, OUTER_WIDTH, softplus_inverse};
use super::occupancy::Occupancy;
use super::render::STEP_CELLS;
use super::train::pixel_direction;
use crate::cloud::PointCloud;
use crate::reconstruct::input::View;
use crate::reconstruct::mvs::DepthMap;

/// Views that must see through a cell (a ray crossing it short of its surface) for it to be carved.
pub const MIN_FREE_VOTES: u8 = 2;

/// Cells this close to a stereo point are never carved.
pub const SURFACE_GUARD_CELLS: usize = 2;

/// A ray's free stretch ends this many cells before the surface it hit.
pub const SURFACE_MARGIN_CELLS: f64 = 2.0;

/// Pixels between the rays that carve, per axis.
pub const CARVE_STRIDE_PX: usize = 2;

/// The stereo result the field starts from.
#[derive(Debug, Clone)]
pub struct Prior {
    /// Per training view (in training order): the depths its neighbours agree on.
    pub depths: Vec<DepthMap>,
    /// The fused, filtered stereo cloud (with colours).
    pub surface: PointCloud,
}

impl Prior {
    /// The cells of `lattice` that may hold matter: all but the carved ones.
    pub fn allowed(&self, lattice: &Lattice, views: &[&View]) -> Occupancy {
        let votes = self.free_votes(lattice, views);
        let guarded = self.near_surface(lattice);
        Occupancy::from_fn(lattice.len(), |i| votes[i] < MIN_FREE_VOTES || guarded.contains(i))
    }

    /// Per cell: views with a ray that crossed it short of its surface (saturating).
    fn free_votes(&self, lattice: &Lattice, views: &[&View]) -> Vec<u8> {
        let unit_m = f64::from(STEP_CELLS) * lattice.voxel_m();
        let margin_m = SURFACE_MARGIN_CELLS * lattice.voxel_m();
        let near_m = 2.0 * lattice.voxel_m();
        views
            .par_iter()
            .zip(&self.depths)
            .fold(
                || (vec![0u8; lattice.len()], Occupancy::from_fn(lattice.len(), |_| false), Vec::new()),
                |(mut votes, mut seen, mut crossed), (view, map)| {
                    let world_from_camera = view.world_from_camera_rotation();
                    let origin = view.centre();
                    for y in (0..map.height).step_by(CARVE_STRIDE_PX) {
                        for x in (0..map.width).step_by(CARVE_STRIDE_PX) {
                            let depth = f64::from(map.depth_m[y * map.width + x]);
                            if depth <= 0.0 {
                                continue;
                            }
                            let (u, v) = (x as f64 + 0.5, y as f64 + 0.5);
                            let end_m = depth * view.camera.ray(u, v).norm() - margin_m;
                            let direction = pixel_direction(view, &world_from_camera, u, v);
                            let mut t = near_m;
                            // The lattice reaches to infinity (the contraction): only its very edge is beyond it.
                            while t < end_m {
                                let Some(location) = lattice.locate(&(origin + direction * t)) else { break };
                                if !seen.contains(location.base) {
                                    seen.set(location.base, true);
                                    crossed.push(location.base);
                                }
                                // As the march steps: radially longer in the contracted shell.
                                let r = location.radius;
                                t += if r > 1.0 { unit_m * r * r / OUTER_WIDTH } else { unit_m };
                            }
                        }
                    }
                    // One vote per view, however many of its rays crossed the cell.
                    for &i in &crossed {
                        votes[i] = votes[i].saturating_add(1);
                        seen.set(i, false);
                    }
                    crossed.clear();
                    (votes, seen, crossed)
                },
            )
            .map(|(votes, _, _)| votes)
            .reduce(
                || vec![0u8; lattice.len()],
                |mut a, b| {
                    a.iter_mut().zip(b).for_each(|(a, b)| *a = a.saturating_add(b));
                    a
                },
            )
    }

    /// The cells within [`SURFACE_GUARD_CELLS`] of a stereo point.
    fn near_surface(&self, lattice: &Lattice) -> Occupancy {
        let mut near = Occupancy::from_fn(lattice.len(), |_| false);
        let [nx, ny, nz] = lattice.dims;
        let reach = SURFACE_GUARD_CELLS as isize;
        for p in &self.surface.positions {
            let Some(location) = lattice.locate(&p.coords) else { continue };
            let (x, y, z) = (location.base % nx, (location.base / nx) % ny, location.base / (nx * ny));
            for dz in -reach..=reach {
                for dy in -reach..=reach {
                    for dx in -reach..=reach {
                        let (cx, cy, cz) = (x as isize + dx, y as isize + dy, z as isize + dz);
                        if (0..nx as isize).contains(&cx)
                            && (0..ny as isize).contains(&cy)
                            && (0..nz as isize).contains(&cz)
                        {
                            near.set(lattice.index(cx as usize, cy as usize, cz as usize), true);
                        }
                    }
                }
            }
        }
        near
    }

    /// Gives the lattice points around each stereo point `alpha` absorption
    /// per marching step (where they had less) and the point's colour.
    pub fn seed(&self, grid: &mut Grid, alpha: f32) {
        let lattice = grid.lattice;
        let raw_density = softplus_inverse(-(1.0 - alpha).ln() / STEP_CELLS);
        let offsets = lattice.corner_offsets();
        let colors = self.surface.colors.as_deref();
        for (i, p) in self.surface.positions.iter().enumerate() {
            let Some(location) = lattice.locate(&p.coords) else { continue };
            let colour = colors.map(|c| c[i].map(|v| logit((f32::from(v) + 0.5) / 256.0)));
            for offset in offsets {
                let cell = &mut grid.cells[location.base + offset];
                if cell[0] < raw_density {
                    cell[0] = raw_density;
                    if let Some(colour) = colour {
                        cell[1..].copy_from_slice(&colour);
                    }
                }
            }
        }
    }
}

/// `allowed` (over `coarse`'s cells) on the cells of `fine`: a fine cell is
/// allowed when the coarse cell holding its centre is.
pub fn resampled(coarse: &Lattice, allowed: &Occupancy, fine: &Lattice) -> Occupancy {
    let [nx, ny, nz] = fine.dims;
    Occupancy::from_fn(fine.len(), |i| {
        let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
        let far = fine.world((x + 1).min(nx - 1), (y + 1).min(ny - 1), (z + 1).min(nz - 1));
        let centre = (fine.world(x, y, z) + far) / 2.0;
        coarse.locate(&centre).is_none_or(|location| allowed.contains(location.base))
    })
}

/// The raw colour whose logistic is `y` (0 < y < 1).
fn logit(y: f32) -> f32 {
    (y / (1.0 - y)).ln()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::Aabb;
    use crate::reconstruct::input::Pinhole;
    use nalgebra::Point3;
    use nalgebra::Vector3;

    /// The wall x = 0.5 m across the box [−1, 1]³, seen by `eyes` on the −x side.
    fn wall_prior(eyes: &[Vector3<f64>]) -> (Vec<View>, Prior) {
        // Fine enough that rays two pixels apart are closer than a cell all the way to the wall.
        const SIDE: usize = 160;
        let camera = Pinhole { width_px: 160, height_px: 160, fx_px: 160.0, fy_px: 160.0, cx_px: 80.0, cy_px: 80.0 };
        let views: Vec<View> =
            eyes.iter().map(|eye| View::looking_at(*eye, Vector3::new(0.5, eye.y, eye.z), camera)).collect();
        let depths = views
            .iter()
            .map(|view| {
                let world_from_camera = view.camera_from_world.inverse();
                let mut depth_m = vec![0f32; SIDE * SIDE];
                for (i, depth) in depth_m.iter_mut().enumerate() {
                    let ray = view.camera.ray((i % SIDE) as f64 + 0.5, (i / SIDE) as f64 + 0.5);
                    let direction = world_from_camera.rotation * ray;
                    // The camera's depth (ray z = 1) where the ray meets the wall.
                    let scale = (0.5 - view.centre().x) / direction.x;
                    let hit = view.centre() + direction * scale;
                    if hit.y.abs() <= 1.0 && hit.z.abs() <= 1.0 {
                        *depth = scale as f32;
                    }
                }
                DepthMap { width: SIDE, height: SIDE, score: vec![1.0; SIDE * SIDE], depth_m, neighbours: Vec::new() }
            })
            .collect();
        let positions: Vec<Point3<f64>> = (0..=40)
            .flat_map(|j| {
                (0..=40).map(move |k| Point3::new(0.5, -1.0 + 0.05 * f64::from(j), -1.0 + 0.05 * f64::from(k)))
            })
            .collect();
        let colours = vec![[200u8, 50, 50]; positions.len()];
        let surface = PointCloud::new(positions).with_colors(colours).unwrap();
        (views, Prior { depths, surface })
    }

    fn lattice() -> Lattice {
        Lattice::over(&Aabb { min: Point3::new(-1.0, -1.0, -1.0), max: Point3::new(1.0, 1.0, 1.0) }, 0.1)
    }

    fn cell_at(lattice: &Lattice, x: f64) -> usize {
        lattice.locate(&Vector3::new(x, 0.01, 0.01)).unwrap().base
    }

    #[test]
    fn space_in_front_of_a_wall_two_cameras_saw_is_carved_and_the_wall_and_behind_it_are_kept() {
        let eyes = [Vector3::new(-4.0, -0.3, 0.0), Vector3::new(-4.0, 0.3, 0.1)];
        let (views, prior) = wall_prior(&eyes);
        let refs: Vec<&View> = views.iter().collect();
        let lattice = lattice();
        let allowed = prior.allowed(&lattice, &refs);
        for x in [-0.8, -0.3, 0.0, 0.2] {
            assert!(!allowed.contains(cell_at(&lattice, x)), "x = {x} m is in front of the wall");
        }
        for x in [0.45, 0.5, 0.55, 0.8] {
            assert!(allowed.contains(cell_at(&lattice, x)), "x = {x} m is the wall or behind it");
        }
        // One camera alone is not enough evidence.
        let (views, prior) = wall_prior(&eyes[..1]);
        let refs: Vec<&View> = views.iter().collect();
        assert!(prior.allowed(&lattice, &refs).contains(cell_at(&lattice, 0.0)));
    }

    #[test]
    fn seeding_gives_the_lattice_points_around_each_stereo_point_its_absorption_and_colour() {
        let (_, prior) = wall_prior(&[Vector3::new(-4.0, 0.0, 0.0)]);
        let mut grid = Grid::filled(lattice(), [-10.0, 0.0, 0.0, 0.0]);
        prior.seed(&mut grid, 0.3);
        let location = grid.lattice.locate(&Vector3::new(0.5, 0.01, 0.01)).unwrap();
        let cell = grid.cells[location.base];
        let alpha = 1.0 - (-super::super::grid::softplus(cell[0]) * STEP_CELLS).exp();
        assert!((alpha - 0.3).abs() < 1e-4, "alpha {alpha}");
        let red = super::super::grid::sigmoid(cell[1]) * 255.0;
        assert!((red - 200.0).abs() < 1.0, "red {red}");
        let far = grid.lattice.locate(&Vector3::new(-0.5, 0.01, 0.01)).unwrap().base;
        assert_eq!(grid.cells[far], [-10.0, 0.0, 0.0, 0.0], "a point far from the wall is untouched");
    }

    #[test]
    fn a_finer_lattice_keeps_what_the_coarse_carving_kept() {
        let coarse = lattice();
        let fine = coarse.resized(0.05);
        let [nx, ny, _] = coarse.dims;
        let allowed = Occupancy::from_fn(coarse.len(), |i| {
            let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
            coarse.world(x, y, z).x < 0.0
        });
        let on_fine = resampled(&coarse, &allowed, &fine);
        for (x, expected) in [(-0.53, true), (-0.2, true), (0.23, false), (0.61, false)] {
            let base = fine.locate(&Vector3::new(x, 0.03, -0.02)).unwrap().base;
            assert_eq!(on_fine.contains(base), expected, "x = {x} m");
        }
    }
}
