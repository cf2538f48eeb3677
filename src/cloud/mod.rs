//! Point clouds: the [`PointCloud`] type, the file formats other tools
//! exchange clouds in, and the processing every later stage builds on.
//!
//! Owns:
//! * [`PointCloud`] — positions (f64, metres in the cloud's own frame), with
//!   optional normals, 8-bit colours and named scalar fields, and validation
//!   that rejects non-finite coordinates, naming the file and point.
//! * Readers, one file per format: [`ply`] (ascii, binary little/big endian),
//!   [`pcd`] (ascii, binary, binary_compressed) and [`las`] (LAS and LAZ);
//!   [`read`] dispatches by extension. The writer is binary little-endian PLY
//!   ([`ply::write`]).
//! * Processing: [`voxel::downsample`], [`normals::estimate`],
//!   [`filter::remove_statistical_outliers`], [`filter::crop`], and the
//!   [`SpatialIndex`] (a static k-d tree with parallel batch queries) and
//!   the [`grid::NeighbourGrid`] in front of it for neighbourhood-sized
//!   k-nearest queries; [`normals::fit_plane`] over [`eigen3`] (the
//!   closed-form 3 × 3 eigen-decomposition every local plane uses);
//!   [`stats::median`] for robust typical values.
//!
//! Does not own: registration (`registration`), comparison (`compare`) or
//! colouring for reports (`report`).
//!
//! Readers never panic on corrupt input and never allocate more than the file
//! can hold, whatever its header claims: every count is checked against the
//! bytes that are actually there before anything is reserved.

pub mod eigen3;
pub mod filter;
pub mod grid;
pub mod index;
pub mod las;
mod lzf;
pub mod normals;
pub mod pcd;
pub mod ply;
pub mod stats;
pub mod voxel;

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Similarity3, Vector3};

pub use index::{Neighbour, SpatialIndex};

/// Everything that can go wrong reading, writing or processing a cloud.
/// Each variant names the file (or in-memory source) and the field at fault.
#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    /// The file could not be opened or read.
    #[error("cannot read {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The header is malformed or says something the reader cannot honour.
    #[error("{path}: header line {line}: {message}")]
    Header {
        /// The file.
        path: PathBuf,
        /// 1-based header line (0 when the header ends before a required line).
        line: usize,
        /// What was found and what was expected.
        message: String,
    },
    /// The data after the header is malformed or shorter than the header says.
    #[error("{path}: {message}")]
    Body {
        /// The file.
        path: PathBuf,
        /// What was found and what was expected, with the element index.
        message: String,
    },
    /// A coordinate or normal is NaN or infinite.
    #[error("{source_name}: point {index} has a non-finite {field} ({value})")]
    NonFinite {
        /// The file or in-memory source.
        source_name: String,
        /// 0-based point index.
        index: usize,
        /// `x`, `y`, `z`, `nx`, …
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// The recorded resolution is not a positive length.
    #[error("{source_name}: resolution_m {value} is not a positive length")]
    BadResolution {
        /// The file or in-memory source.
        source_name: String,
        /// The value found.
        value: f64,
    },
    /// A per-point attribute has a different length from the positions.
    #[error("{field} has {found} values for {expected} points")]
    LengthMismatch {
        /// `normals`, `colors` or the scalar field's name.
        field: String,
        /// The number of points.
        expected: usize,
        /// The attribute's length.
        found: usize,
    },
    /// The LAS/LAZ reader failed.
    #[error("{path}: LAS/LAZ: {source}")]
    Las {
        /// The file.
        path: PathBuf,
        /// The `las` crate's error.
        #[source]
        source: Box<::las::Error>,
    },
    /// [`read`] does not know the file's extension.
    #[error("{path}: unknown point-cloud extension (expected .ply, .pcd, .las or .laz)")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] crate::fs_atomic::WriteError),
    /// A processing parameter is out of range.
    #[error("{parameter}: {message}")]
    InvalidParameter {
        /// The parameter (`voxel_size_m`, `k`, …).
        parameter: &'static str,
        /// What was given and what is allowed.
        message: String,
    },
    /// [`PointCloud::select`] was given an index past the end.
    #[error("point index {index} is out of range for a cloud of {len} points")]
    IndexOutOfRange {
        /// The index.
        index: usize,
        /// The cloud's length.
        len: usize,
    },
}

/// How a scalar field is stored when written to PLY. Values are always held
/// as `f64` in memory; integer types are rounded and clamped on write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScalarType {
    /// `uchar` (0–255): flags such as `changed`.
    UChar,
    /// `int` (32-bit signed): ids such as `defect_id`.
    Int,
    /// `float` (32-bit): measurements such as `distance`.
    Float,
    /// `double`: values that need more than 7 significant digits.
    Double,
}

/// A named per-point value (`distance`, `intensity`, `curvature`, …).
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarField {
    /// The property name as written in the file.
    pub name: String,
    /// One value per point.
    pub values: Vec<f64>,
    /// How it is written to PLY.
    pub ty: ScalarType,
}

impl ScalarField {
    /// A field written as `float`.
    pub fn new(name: impl Into<String>, values: Vec<f64>) -> Self {
        Self { name: name.into(), values, ty: ScalarType::Float }
    }

    /// A field written as `ty`.
    pub fn with_type(name: impl Into<String>, values: Vec<f64>, ty: ScalarType) -> Self {
        Self { name: name.into(), values, ty }
    }
}

/// An axis-aligned box, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Point3<f64>,
    /// Largest corner.
    pub max: Point3<f64>,
}

impl Aabb {
    /// The smallest box holding `points`, or `None` when there are none.
    pub fn of_points(points: &[Point3<f64>]) -> Option<Aabb> {
        let first = *points.first()?;
        let (min, max) = points.iter().fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
        Some(Aabb { min, max })
    }

    /// Edge lengths.
    pub fn extent_m(&self) -> Vector3<f64> {
        self.max - self.min
    }

    /// Length of the diagonal.
    pub fn diagonal_m(&self) -> f64 {
        self.extent_m().norm()
    }

    /// True when `p` is inside or on the boundary.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// The eight corners.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let (a, b) = (self.min, self.max);
        [0, 1, 2, 3, 4, 5, 6, 7].map(|i| {
            Point3::new(
                if i & 1 == 0 { a.x } else { b.x },
                if i & 2 == 0 { a.y } else { b.y },
                if i & 4 == 0 { a.z } else { b.z },
            )
        })
    }

    /// The centre.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from((self.min.coords + self.max.coords) / 2.0)
    }
}

/// A point cloud. Every attribute that is present has one entry per point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Positions, metres, in the cloud's own frame.
    pub positions: Vec<Point3<f64>>,
    /// Unit surface normals.
    pub normals: Option<Vec<Vector3<f64>>>,
    /// 8-bit RGB colours.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Other per-point values.
    pub scalars: Vec<ScalarField>,
    /// The smallest feature the model resolves sideways, metres, when its
    /// maker knows it (a stereo reconstruction: one matching window at its
    /// pixel footprint); `None` for clouds of unknown origin. Kept in PLY
    /// files as the header line `comment twinspect resolution_m VALUE`.
    pub resolution_m: Option<f64>,
}

impl PointCloud {
    /// A cloud of bare positions.
    pub fn new(positions: Vec<Point3<f64>>) -> Self {
        Self { positions, ..Self::default() }
    }

    /// Adds normals (one per point).
    pub fn with_normals(mut self, normals: Vec<Vector3<f64>>) -> Result<Self, CloudError> {
        check_len("normals", self.len(), normals.len())?;
        self.normals = Some(normals);
        Ok(self)
    }

    /// Adds colours (one per point).
    pub fn with_colors(mut self, colors: Vec<[u8; 3]>) -> Result<Self, CloudError> {
        check_len("colors", self.len(), colors.len())?;
        self.colors = Some(colors);
        Ok(self)
    }

    /// Adds (or replaces, by name) a scalar field.
    pub fn with_scalar(mut self, field: ScalarField) -> Result<Self, CloudError> {
        check_len(&field.name, self.len(), field.values.len())?;
        self.scalars.retain(|s| s.name != field.name);
        self.scalars.push(field);
        Ok(self)
    }

    /// The scalar field called `name`.
    pub fn scalar(&self, name: &str) -> Option<&ScalarField> {
        self.scalars.iter().find(|s| s.name == name)
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The axis-aligned bounds, or `None` for an empty cloud.
    pub fn bounds(&self) -> Option<Aabb> {
        Aabb::of_points(&self.positions)
    }

    /// The mean position, or `None` for an empty cloud. Summed relative to
    /// the first point so UTM-sized coordinates keep their millimetres.
    pub fn centroid(&self) -> Option<Point3<f64>> {
        let first = *self.positions.first()?;
        let sum: Vector3<f64> = self.positions.iter().map(|p| p - first).sum();
        Some(first + sum / self.len() as f64)
    }

    /// The cloud with `target_from_self` applied to every position; normals
    /// are rotated (a similarity keeps them perpendicular to the surface).
    pub fn transformed(&self, target_from_self: &Similarity3<f64>) -> PointCloud {
        let rotation = target_from_self.isometry.rotation;
        PointCloud {
            positions: self.positions.iter().map(|p| target_from_self * p).collect(),
            normals: self.normals.as_ref().map(|ns| ns.iter().map(|n| rotation * n).collect()),
            colors: self.colors.clone(),
            scalars: self.scalars.clone(),
            // A similarity scales lengths on the surface too.
            resolution_m: self.resolution_m.map(|r| r * target_from_self.scaling()),
        }
    }

    /// The points at `indices` (in that order), with all their attributes.
    pub fn select(&self, indices: &[usize]) -> Result<PointCloud, CloudError> {
        if let Some(&index) = indices.iter().find(|&&i| i >= self.len()) {
            return Err(CloudError::IndexOutOfRange { index, len: self.len() });
        }
        Ok(PointCloud {
            positions: indices.iter().map(|&i| self.positions[i]).collect(),
            normals: self.normals.as_ref().map(|ns| indices.iter().map(|&i| ns[i]).collect()),
            colors: self.colors.as_ref().map(|cs| indices.iter().map(|&i| cs[i]).collect()),
            scalars: self
                .scalars
                .iter()
                .map(|s| ScalarField {
                    name: s.name.clone(),
                    values: indices.iter().map(|&i| s.values[i]).collect(),
                    ty: s.ty,
                })
                .collect(),
            resolution_m: self.resolution_m,
        })
    }

    /// Checks that attribute lengths match and that every coordinate and
    /// normal component is finite; `source_name` (a file name, or a label
    /// for in-memory clouds) goes into the error.
    pub fn validate(&self, source_name: &str) -> Result<(), CloudError> {
        if let Some(normals) = &self.normals {
            check_len("normals", self.len(), normals.len())?;
        }
        if let Some(colors) = &self.colors {
            check_len("colors", self.len(), colors.len())?;
        }
        for field in &self.scalars {
            check_len(&field.name, self.len(), field.values.len())?;
        }
        const AXES: [&str; 3] = ["x", "y", "z"];
        const NORMAL_AXES: [&str; 3] = ["nx", "ny", "nz"];
        let non_finite = |index: usize, field: &'static str, value: f64| CloudError::NonFinite {
            source_name: source_name.to_string(),
            index,
            field,
            value,
        };
        for (index, p) in self.positions.iter().enumerate() {
            if let Some(axis) = (0..3).find(|&a| !p[a].is_finite()) {
                return Err(non_finite(index, AXES[axis], p[axis]));
            }
        }
        for (index, n) in self.normals.iter().flatten().enumerate() {
            if let Some(axis) = (0..3).find(|&a| !n[a].is_finite()) {
                return Err(non_finite(index, NORMAL_AXES[axis], n[axis]));
            }
        }
        if let Some(r) = self.resolution_m
            && !(r.is_finite() && r > 0.0)
        {
            return Err(CloudError::BadResolution { source_name: source_name.to_string(), value: r });
        }
        Ok(())
    }
}

fn check_len(field: &str, expected: usize, found: usize) -> Result<(), CloudError> {
    if expected == found {
        Ok(())
    } else {
        Err(CloudError::LengthMismatch { field: field.to_string(), expected, found })
    }
}

/// Reads a cloud, choosing the format by extension (`.ply`, `.pcd`, `.las`,
/// `.laz`, any case), and validates it.
pub fn read(path: &Path) -> Result<PointCloud, CloudError> {
    let extension = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    match extension.as_str() {
        "ply" => ply::read(path),
        "pcd" => pcd::read(path),
        "las" | "laz" => las::read(path),
        _ => Err(CloudError::UnknownFormat { path: path.to_path_buf() }),
    }
}

/// Reads a whole file, mapping the error to [`CloudError::Io`].
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, CloudError> {
    std::fs::read(path).map_err(|source| CloudError::Io { path: path.to_path_buf(), source })
}

/// Longest header a reader accepts; a file without its end-of-header line
/// within this many bytes is rejected instead of being scanned to the end.
pub(crate) const MAX_HEADER_BYTES: usize = 1 << 20;

/// Splits the text header off `bytes`: the lines up to and including the
/// first for which `is_last` holds, and the offset where the body starts.
/// Header lines are ASCII; `\r\n` endings are accepted.
pub(crate) fn split_header<'a>(
    bytes: &'a [u8],
    path: &Path,
    format: &str,
    is_last: impl Fn(&str) -> bool,
) -> Result<(Vec<&'a str>, usize), CloudError> {
    let mut lines = Vec::new();
    let mut start = 0;
    while start < bytes.len() && start < MAX_HEADER_BYTES {
        let end = bytes[start..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |i| start + i);
        let line_number = lines.len() + 1;
        let line = std::str::from_utf8(&bytes[start..end]).map_err(|_| CloudError::Header {
            path: path.to_path_buf(),
            line: line_number,
            message: format!("{format} header line is not text"),
        })?;
        let line = line.strip_suffix('\r').unwrap_or(line);
        lines.push(line);
        start = end + 1;
        if is_last(line) {
            return Ok((lines, start.min(bytes.len())));
        }
    }
    Err(CloudError::Header {
        path: path.to_path_buf(),
        line: lines.len(),
        message: format!("the {format} header does not end (file truncated or not {format})"),
    })
}

#[cfg(test)]
pub(crate) mod test_support {
    //! Deterministic random numbers and sampled shapes for the tests of
    //! this module and of `registration`.

    use nalgebra::{Point3, Vector3};

    /// The crate's seeded generator, under the name these tests use.
    pub use crate::rng::SplitMix64 as Rng;

    /// `n` points on the unit-normal plane z = 0 within [-1, 1]², slightly jittered.
    pub fn plane(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = Rng(seed);
        (0..n).map(|_| Point3::new(rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0, 0.0)).collect()
    }

    /// `n` points evenly spread on a sphere of `radius_m` about `center`
    /// (a Fibonacci lattice).
    pub fn sphere(n: usize, radius_m: f64, center: Point3<f64>) -> Vec<Point3<f64>> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let phi = golden * i as f64;
                center + Vector3::new(r * phi.cos(), r * phi.sin(), z) * radius_m
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn validation_names_the_source_and_the_point_with_a_nan_coordinate() {
        let cloud = PointCloud::new(vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, f64::NAN, 0.0)]);
        let message = cloud.validate("scan.ply").unwrap_err().to_string();
        assert!(message.contains("scan.ply") && message.contains("point 1") && message.contains(" y "), "{message}");
        let infinite = PointCloud::new(vec![Point3::new(f64::INFINITY, 0.0, 0.0)]);
        assert!(matches!(infinite.validate("m"), Err(CloudError::NonFinite { index: 0, field: "x", .. })));
    }

    #[test]
    fn attributes_of_the_wrong_length_are_rejected() {
        let cloud = PointCloud::new(vec![Point3::origin(); 3]);
        assert!(matches!(cloud.clone().with_colors(vec![[0; 3]; 2]), Err(CloudError::LengthMismatch { .. })));
        assert!(cloud.with_scalar(ScalarField::new("distance", vec![0.0; 4])).is_err());
    }

    #[test]
    fn bounds_and_centroid_of_a_utm_sized_cloud_keep_millimetres() {
        let base = Point3::new(500_000.0, 4_000_000.0, 100.0);
        let cloud = PointCloud::new(vec![base, base + Vector3::new(0.001, 0.002, 0.003)]);
        let centroid = cloud.centroid().unwrap();
        assert!((centroid - (base + Vector3::new(0.0005, 0.001, 0.0015))).norm() < 1e-9);
        let bounds = cloud.bounds().unwrap();
        assert!((bounds.extent_m() - Vector3::new(0.001, 0.002, 0.003)).norm() < 1e-9);
        assert!(PointCloud::default().bounds().is_none() && PointCloud::default().centroid().is_none());
    }

    #[test]
    fn transforming_rotates_normals_and_scales_positions_and_the_resolution() {
        let cloud = PointCloud {
            resolution_m: Some(0.05),
            ..PointCloud::new(vec![Point3::new(1.0, 0.0, 0.0)]).with_normals(vec![Vector3::x()]).unwrap()
        };
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let t = Similarity3::from_parts(Translation3::new(0.0, 0.0, 1.0), rotation, 2.0);
        let moved = cloud.transformed(&t);
        assert!((moved.positions[0] - Point3::new(0.0, 2.0, 1.0)).norm() < 1e-12);
        assert!((moved.normals.unwrap()[0] - Vector3::y()).norm() < 1e-12);
        assert_eq!(moved.resolution_m, Some(0.1));
    }

    #[test]
    fn a_resolution_that_is_not_a_positive_length_fails_validation() {
        for bad in [0.0, -1.0, f64::NAN] {
            let cloud = PointCloud { resolution_m: Some(bad), ..PointCloud::new(vec![Point3::origin()]) };
            let error = cloud.validate("model.ply").unwrap_err().to_string();
            assert!(error.contains("model.ply") && error.contains("resolution_m"), "{error}");
        }
    }

    #[test]
    fn select_keeps_attributes_and_rejects_indices_past_the_end() {
        let cloud = PointCloud::new(vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)])
            .with_colors(vec![[1, 2, 3], [4, 5, 6]])
            .unwrap()
            .with_scalar(ScalarField::new("d", vec![0.5, 1.5]))
            .unwrap();
        let picked = cloud.select(&[1]).unwrap();
        assert_eq!(picked.colors.unwrap(), vec![[4, 5, 6]]);
        assert_eq!(picked.scalars[0].values, vec![1.5]);
        assert!(matches!(cloud.select(&[2]), Err(CloudError::IndexOutOfRange { index: 2, len: 2 })));
    }

    #[test]
    fn an_unknown_extension_is_an_error_naming_the_file() {
        let error = read(Path::new("model.xyz")).unwrap_err();
        assert!(error.to_string().contains("model.xyz"));
    }
}
