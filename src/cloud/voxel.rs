//! Voxel-grid downsampling: one point per occupied voxel, at the centroid
//! of the points in it.
//!
//! Deterministic by construction: every point gets the integer key of its
//! voxel (relative to the cloud's minimum corner), the (key, index) pairs
//! are sorted — unique, so even an unstable parallel sort has one result —
//! and each voxel's points are summed in index order. The output is in voxel
//! key order (x-major), identical for any number of threads.
//!
//! Normals are averaged and renormalised, colours and scalar fields averaged.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::{Aabb, CloudError, PointCloud, ScalarField};

/// Points sharing a voxel: `order[starts[g]..starts[g + 1]]` are the indices
/// of group `g`, ascending.
pub struct VoxelGroups {
    /// Point indices sorted by voxel key, then index.
    pub order: Vec<u32>,
    /// Start of each group in `order`, plus a final `order.len()`.
    pub starts: Vec<usize>,
}

impl VoxelGroups {
    /// Number of occupied voxels.
    pub fn len(&self) -> usize {
        self.starts.len().saturating_sub(1)
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The indices of group `g`.
    pub fn group(&self, g: usize) -> &[u32] {
        &self.order[self.starts[g]..self.starts[g + 1]]
    }
}

/// Groups `positions` by voxels of `voxel_size_m`. Positions must be finite.
pub fn group(positions: &[Point3<f64>], voxel_size_m: f64) -> Result<VoxelGroups, CloudError> {
    if !(voxel_size_m > 0.0 && voxel_size_m.is_finite()) {
        return Err(CloudError::InvalidParameter {
            parameter: "voxel_size_m",
            message: format!("{voxel_size_m} is not a positive size"),
        });
    }
    if u32::try_from(positions.len()).is_err() {
        return Err(CloudError::InvalidParameter {
            parameter: "positions",
            message: format!("{} points exceed the downsampler's limit of {}", positions.len(), u32::MAX),
        });
    }
    let Some(Aabb { min, max }) = Aabb::of_points(positions) else {
        return Ok(VoxelGroups { order: Vec::new(), starts: vec![0] });
    };
    if !(min.iter().chain(max.iter()).all(|c| c.is_finite())) {
        return Err(CloudError::InvalidParameter { parameter: "positions", message: "non-finite coordinates".into() });
    }
    let cells = ((max - min) / voxel_size_m).map(|c| c.floor() + 1.0);
    let widest = cells.max();
    let cell = |p: &Point3<f64>, axis: usize| ((p[axis] - min[axis]) / voxel_size_m).floor().max(0.0) as u64;
    // Pack the three voxel indices into one integer: u64 when each fits in
    // 21 bits (two million voxels a side), u128 up to 42 bits.
    if widest < (1u64 << 21) as f64 {
        let keys: Vec<(u64, u32)> = positions
            .par_iter()
            .enumerate()
            .map(|(i, p)| ((cell(p, 0) << 42) | (cell(p, 1) << 21) | cell(p, 2), i as u32))
            .collect();
        Ok(groups_from_keys(keys))
    } else if widest < (1u64 << 42) as f64 {
        let keys: Vec<(u128, u32)> = positions
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let key = (u128::from(cell(p, 0)) << 84) | (u128::from(cell(p, 1)) << 42) | u128::from(cell(p, 2));
                (key, i as u32)
            })
            .collect();
        Ok(groups_from_keys(keys))
    } else {
        Err(CloudError::InvalidParameter {
            parameter: "voxel_size_m",
            message: format!("{voxel_size_m} m is too small for a cloud {:.1} m across", (max - min).max()),
        })
    }
}

/// Sorts (voxel key, index) pairs, given in index order, and cuts them
/// into runs of equal keys (a stable radix sort: within a voxel the
/// indices stay ascending).
fn groups_from_keys<K: radsort::Key + Eq>(mut keys: Vec<(K, u32)>) -> VoxelGroups {
    radsort::sort_by_key(&mut keys, |&(key, _)| key);
    let mut starts = Vec::with_capacity(keys.len() / 4 + 2);
    for (i, pair) in keys.iter().enumerate() {
        if i == 0 || keys[i - 1].0 != pair.0 {
            starts.push(i);
        }
    }
    starts.push(keys.len());
    VoxelGroups { order: keys.into_iter().map(|(_, i)| i).collect(), starts }
}

/// The centroid of each voxel of `voxel_size_m`, positions only (the fast
/// path registration uses).
pub fn downsample_positions(positions: &[Point3<f64>], voxel_size_m: f64) -> Result<Vec<Point3<f64>>, CloudError> {
    let groups = group(positions, voxel_size_m)?;
    Ok((0..groups.len()).into_par_iter().with_min_len(256).map(|g| centroid(positions, groups.group(g))).collect())
}

fn centroid(positions: &[Point3<f64>], members: &[u32]) -> Point3<f64> {
    // Relative to the first member, so UTM-sized coordinates keep precision.
    let first = positions[members[0] as usize];
    let sum: Vector3<f64> = members.iter().map(|&i| positions[i as usize] - first).sum();
    first + sum / members.len() as f64
}

/// Downsamples a whole cloud, averaging every attribute per voxel.
pub fn downsample(cloud: &PointCloud, voxel_size_m: f64) -> Result<PointCloud, CloudError> {
    let groups = group(&cloud.positions, voxel_size_m)?;
    let n = groups.len();
    let positions =
        (0..n).into_par_iter().with_min_len(256).map(|g| centroid(&cloud.positions, groups.group(g))).collect();
    let normals = cloud.normals.as_ref().map(|normals| {
        (0..n)
            .into_par_iter()
            .with_min_len(256)
            .map(|g| {
                let members = groups.group(g);
                let first = normals[members[0] as usize];
                // Align signs with the first so opposite normals do not cancel.
                let sum: Vector3<f64> = members
                    .iter()
                    .map(|&i| normals[i as usize])
                    .map(|m| if m.dot(&first) < 0.0 { -m } else { m })
                    .sum();
                sum.try_normalize(1e-12).unwrap_or(first)
            })
            .collect()
    });
    let colors = cloud.colors.as_ref().map(|colors| {
        (0..n)
            .map(|g| {
                let members = groups.group(g);
                let mut sum = [0u64; 3];
                for &i in members {
                    for (s, c) in sum.iter_mut().zip(colors[i as usize]) {
                        *s += u64::from(c);
                    }
                }
                let count = members.len() as u64;
                sum.map(|s| ((s + count / 2) / count) as u8)
            })
            .collect()
    });
    let scalars = cloud
        .scalars
        .iter()
        .map(|field| ScalarField {
            name: field.name.clone(),
            values: (0..n)
                .map(|g| {
                    let members = groups.group(g);
                    members.iter().map(|&i| field.values[i as usize]).sum::<f64>() / members.len() as f64
                })
                .collect(),
            ty: field.ty,
        })
        .collect();
    // One point per voxel resolves nothing finer than the voxel.
    let resolution_m = cloud.resolution_m.map(|r| r.max(voxel_size_m));
    Ok(PointCloud { positions, normals, colors, scalars, resolution_m })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::Rng;

    #[test]
    fn each_occupied_voxel_becomes_the_centroid_of_its_points() {
        let positions = vec![
            Point3::new(0.1, 0.1, 0.1),
            Point3::new(0.3, 0.1, 0.1),
            Point3::new(1.5, 0.2, 0.2),
            Point3::new(0.2, 0.4, 0.1),
        ];
        let cloud =
            PointCloud::new(positions).with_colors(vec![[0, 0, 0], [10, 10, 10], [100, 0, 0], [20, 20, 20]]).unwrap();
        let down = downsample(&cloud, 1.0).unwrap();
        assert_eq!(down.len(), 2);
        assert!((down.positions[0] - Point3::new(0.2, 0.2, 0.1)).norm() < 1e-12);
        assert!((down.positions[1] - Point3::new(1.5, 0.2, 0.2)).norm() < 1e-12);
        assert_eq!(down.colors.unwrap(), vec![[10, 10, 10], [100, 0, 0]]);
    }

    #[test]
    fn downsampling_is_deterministic_and_independent_of_thread_count() {
        let mut rng = Rng(17);
        let positions: Vec<Point3<f64>> = (0..200_000)
            .map(|_| Point3::new(rng.uniform() * 50.0, rng.uniform() * 50.0, rng.uniform() * 5.0))
            .collect();
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| downsample_positions(&positions, 0.5).unwrap())
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
        assert_eq!(one, downsample_positions(&positions, 0.5).unwrap());
        // 100 × 100 × 10 voxels, two points each on average: 1 − e⁻² of them occupied.
        let expected = 100_000.0 * (1.0 - (-2.0f64).exp());
        assert!((one.len() as f64 - expected).abs() < 1000.0, "{}", one.len());
    }

    #[test]
    fn bad_voxel_sizes_and_empty_clouds_are_handled() {
        assert!(downsample(&PointCloud::default(), 0.1).unwrap().is_empty());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(downsample_positions(&[Point3::origin()], bad).is_err());
        }
        let far = [Point3::origin(), Point3::new(1.0e7, 0.0, 0.0)];
        assert!(matches!(downsample_positions(&far, 1e-9), Err(CloudError::InvalidParameter { .. })));
        // Wide but not absurd: the u128 key path.
        assert_eq!(downsample_positions(&far, 1e-3).unwrap().len(), 2);
    }

    #[test]
    fn utm_sized_voxels_keep_millimetres() {
        let base = Point3::new(712_345.0, 4_123_456.0, 100.0);
        let positions = vec![base, base + Vector3::new(0.002, 0.0, 0.0)];
        let down = downsample_positions(&positions, 1.0).unwrap();
        assert!((down[0] - (base + Vector3::new(0.001, 0.0, 0.0))).norm() < 1e-9);
    }
}
