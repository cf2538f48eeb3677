//! Indexed triangle meshes and the tessellation of every scene primitive
//! (box, cylinder, sphere, beam between two points, panel with an optional
//! smooth dent) into them.
//!
//! All primitives are built in their part frame, closed and wound
//! counter-clockwise seen from outside (outward normals), so the exported
//! ground-truth meshes are watertight shells. The renderer shades both sides
//! anyway, so a mesh file with mixed winding still renders.
//!
//! Files (OBJ, STL, PLY) are read and written by `mesh_io`; placing a mesh in
//! the world is `TriMesh::transformed`.

use nalgebra::{Isometry3, Point3, Vector3};

/// An indexed triangle mesh, metres, with optional per-vertex texture coordinates.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions.
    pub positions: Vec<Point3<f64>>,
    /// Triangles as indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex UVs (u right, v up), when the mesh came with them.
    pub uvs: Option<Vec<[f64; 2]>>,
}

impl TriMesh {
    /// The mesh with every vertex mapped by `world_from_part` after scaling by `scale`.
    pub fn transformed(&self, world_from_part: &Isometry3<f64>, scale: &Vector3<f64>) -> TriMesh {
        let positions =
            self.positions.iter().map(|p| world_from_part * Point3::from(p.coords.component_mul(scale))).collect();
        TriMesh { positions, triangles: self.triangles.clone(), uvs: self.uvs.clone() }
    }

    /// Append another mesh (UVs are dropped unless both have them).
    pub fn append(&mut self, other: &TriMesh) {
        let base = self.positions.len() as u32;
        let keep_uvs = other.uvs.is_some() && (self.uvs.is_some() || self.positions.is_empty());
        if keep_uvs {
            let mut uvs = self.uvs.take().unwrap_or_default();
            uvs.extend(other.uvs.iter().flatten());
            self.uvs = Some(uvs);
        } else {
            self.uvs = None;
        }
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    /// The three corners of triangle `i`.
    pub fn corners(&self, i: usize) -> [Point3<f64>; 3] {
        self.triangles[i].map(|k| self.positions[k as usize])
    }

    /// Total surface area, square metres.
    pub fn area_m2(&self) -> f64 {
        (0..self.triangles.len())
            .map(|i| {
                let [a, b, c] = self.corners(i);
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .sum()
    }

    fn push_quad(&mut self, corners: [Point3<f64>; 4]) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&corners);
        self.triangles.push([base, base + 1, base + 2]);
        self.triangles.push([base, base + 2, base + 3]);
    }
}

/// A box centred on the part origin with edge lengths `size_m` along x, y, z.
pub fn cuboid(size_m: &Vector3<f64>) -> TriMesh {
    let h = size_m / 2.0;
    let p = |sx: f64, sy: f64, sz: f64| Point3::new(sx * h.x, sy * h.y, sz * h.z);
    let mut mesh = TriMesh::default();
    // Each face counter-clockwise seen from outside.
    mesh.push_quad([p(1., -1., -1.), p(1., 1., -1.), p(1., 1., 1.), p(1., -1., 1.)]); // +x
    mesh.push_quad([p(-1., 1., -1.), p(-1., -1., -1.), p(-1., -1., 1.), p(-1., 1., 1.)]); // -x
    mesh.push_quad([p(1., 1., -1.), p(-1., 1., -1.), p(-1., 1., 1.), p(1., 1., 1.)]); // +y
    mesh.push_quad([p(-1., -1., -1.), p(1., -1., -1.), p(1., -1., 1.), p(-1., -1., 1.)]); // -y
    mesh.push_quad([p(-1., -1., 1.), p(1., -1., 1.), p(1., 1., 1.), p(-1., 1., 1.)]); // +z
    mesh.push_quad([p(-1., 1., -1.), p(1., 1., -1.), p(1., -1., -1.), p(-1., -1., -1.)]); // -z
    mesh
}

/// A cylinder about the part's z axis, centred on the origin, `segments` around.
pub fn cylinder(radius_m: f64, height_m: f64, segments: u32) -> TriMesh {
    let n = segments.max(3);
    let h = height_m / 2.0;
    let ring = |z: f64| -> Vec<Point3<f64>> {
        (0..n)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k) / f64::from(n);
                Point3::new(radius_m * a.cos(), radius_m * a.sin(), z)
            })
            .collect()
    };
    let mut mesh = TriMesh::default();
    let bottom = ring(-h);
    let top = ring(h);
    mesh.positions.extend_from_slice(&bottom);
    mesh.positions.extend_from_slice(&top);
    let bottom_centre = mesh.positions.len() as u32;
    mesh.positions.push(Point3::new(0.0, 0.0, -h));
    mesh.positions.push(Point3::new(0.0, 0.0, h));
    let top_centre = bottom_centre + 1;
    for k in 0..n {
        let k1 = (k + 1) % n;
        mesh.triangles.push([k, k1, n + k1]);
        mesh.triangles.push([k, n + k1, n + k]);
        mesh.triangles.push([bottom_centre, k1, k]);
        mesh.triangles.push([top_centre, n + k, n + k1]);
    }
    mesh
}

/// A UV sphere centred on the origin with `segments` around and `segments / 2` from pole to pole.
pub fn sphere(radius_m: f64, segments: u32) -> TriMesh {
    let around = segments.max(4);
    let rings = (around / 2).max(2);
    let mut mesh = TriMesh::default();
    for i in 0..=rings {
        let polar = std::f64::consts::PI * f64::from(i) / f64::from(rings);
        for k in 0..around {
            let a = std::f64::consts::TAU * f64::from(k) / f64::from(around);
            mesh.positions.push(Point3::new(
                radius_m * polar.sin() * a.cos(),
                radius_m * polar.sin() * a.sin(),
                radius_m * polar.cos(),
            ));
        }
    }
    for i in 0..rings {
        for k in 0..around {
            let k1 = (k + 1) % around;
            let (a, b) = (i * around + k, i * around + k1);
            let (c, d) = ((i + 1) * around + k, (i + 1) * around + k1);
            if i != 0 {
                mesh.triangles.push([a, c, b]);
            }
            if i + 1 != rings {
                mesh.triangles.push([b, c, d]);
            }
        }
    }
    mesh
}

/// A rectangular beam from `from` to `to` (part frame), `width_m` across and
/// `depth_m` in the plane containing the beam and the part's z axis (or y,
/// for a vertical beam), turned by `roll_deg` about its own axis.
pub fn beam(from: &Point3<f64>, to: &Point3<f64>, width_m: f64, depth_m: f64, roll_deg: f64) -> TriMesh {
    let axis = to - from;
    let length = axis.norm();
    let x = if length > 0.0 { axis / length } else { Vector3::x() };
    let reference = if x.z.abs() > 0.9 { Vector3::y() } else { Vector3::z() };
    let y = reference.cross(&x).normalize();
    let z = x.cross(&y);
    let rotation = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z])
        * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), roll_deg.to_radians());
    let pose = Isometry3::from_parts(nalgebra::Translation3::from(nalgebra::center(from, to).coords), rotation.into());
    cuboid(&Vector3::new(length, width_m, depth_m)).transformed(&pose, &Vector3::repeat(1.0))
}

/// A smooth dent in a panel's front face.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dent {
    /// Deepest push into the face, metres.
    pub depth_m: f64,
    /// Radius of the dented patch, metres.
    pub radius_m: f64,
    /// Centre of the dent on the face (x across, z up), metres from the panel centre.
    pub centre_m: [f64; 2],
}

impl Dent {
    /// Push at a face point: `depth · ½(1 + cos(π r / R))` inside the radius, zero outside
    /// (continuous slope at the rim, so the dent is smooth).
    pub fn push_m(&self, x: f64, z: f64) -> f64 {
        let r = ((x - self.centre_m[0]).powi(2) + (z - self.centre_m[1]).powi(2)).sqrt();
        if r >= self.radius_m {
            0.0
        } else {
            self.depth_m * 0.5 * (1.0 + (std::f64::consts::PI * r / self.radius_m).cos())
        }
    }
}

/// A panel in the part's x–z plane (`width_m` along x, `height_m` along z,
/// `thickness_m` along y, front face towards +y). With a dent, both faces
/// are pushed towards −y by the dent profile (a dented sheet keeps its
/// thickness) on a `cells × cells` grid.
pub fn panel(width_m: f64, height_m: f64, thickness_m: f64, dent: Option<&Dent>, cells: u32) -> TriMesh {
    let Some(dent) = dent else {
        return cuboid(&Vector3::new(width_m, thickness_m, height_m));
    };
    let n = cells.max(2);
    let t = thickness_m / 2.0;
    let at = |i: u32, j: u32| -> (f64, f64) {
        (width_m * (f64::from(i) / f64::from(n) - 0.5), height_m * (f64::from(j) / f64::from(n) - 0.5))
    };
    let mut mesh = TriMesh::default();
    let index = |face: u32, i: u32, j: u32| face * (n + 1) * (n + 1) + j * (n + 1) + i;
    for y0 in [t, -t] {
        for j in 0..=n {
            for i in 0..=n {
                let (x, z) = at(i, j);
                mesh.positions.push(Point3::new(x, y0 - dent.push_m(x, z), z));
            }
        }
    }
    for j in 0..n {
        for i in 0..n {
            let (a, b, c, d) = (index(0, i, j), index(0, i + 1, j), index(0, i + 1, j + 1), index(0, i, j + 1));
            // Front (+y): counter-clockwise seen from +y is a → d → c → b in x–z.
            mesh.triangles.push([a, d, c]);
            mesh.triangles.push([a, c, b]);
            let (a, b, c, d) = (index(1, i, j), index(1, i + 1, j), index(1, i + 1, j + 1), index(1, i, j + 1));
            mesh.triangles.push([a, b, c]);
            mesh.triangles.push([a, c, d]);
        }
    }
    // Rim: walk the boundary counter-clockwise in x–z and stitch front to back.
    let mut rim = Vec::new();
    rim.extend((0..n).map(|i| (i, 0)));
    rim.extend((0..n).map(|j| (n, j)));
    rim.extend((0..n).map(|i| (n - i, n)));
    rim.extend((0..n).map(|j| (0, n - j)));
    for k in 0..rim.len() {
        let (i0, j0) = rim[k];
        let (i1, j1) = rim[(k + 1) % rim.len()];
        let (f0, f1) = (index(0, i0, j0), index(0, i1, j1));
        let (b0, b1) = (index(1, i0, j0), index(1, i1, j1));
        mesh.triangles.push([f0, b1, b0]);
        mesh.triangles.push([f0, f1, b1]);
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Signed volume by the divergence theorem: positive for a closed, outward-wound mesh.
    fn volume_m3(mesh: &TriMesh) -> f64 {
        (0..mesh.triangles.len())
            .map(|i| {
                let [a, b, c] = mesh.corners(i);
                a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
            })
            .sum()
    }

    #[test]
    fn primitives_are_closed_outward_shells_with_the_right_volume() {
        let b = cuboid(&Vector3::new(1.0, 2.0, 3.0));
        assert!((volume_m3(&b) - 6.0).abs() < 1e-12);
        let c = cylinder(0.5, 2.0, 64);
        let exact = std::f64::consts::PI * 0.25 * 2.0;
        assert!((volume_m3(&c) - exact).abs() / exact < 0.01);
        let s = sphere(1.0, 64);
        let exact = 4.0 / 3.0 * std::f64::consts::PI;
        assert!((volume_m3(&s) - exact).abs() / exact < 0.01);
        let beam = beam(&Point3::new(0.0, 0.0, 0.0), &Point3::new(3.0, 4.0, 0.0), 0.1, 0.2, 30.0);
        assert!((volume_m3(&beam) - 5.0 * 0.1 * 0.2).abs() < 1e-9);
    }

    #[test]
    fn a_beam_runs_exactly_between_its_end_points() {
        let from = Point3::new(1.0, -1.0, 0.5);
        let to = Point3::new(0.6, -0.6, 10.0);
        let mesh = beam(&from, &to, 0.1, 0.1, 0.0);
        let axis = (to - from).normalize();
        let along: Vec<f64> = mesh.positions.iter().map(|p| (p - from).dot(&axis)).collect();
        let min = along.iter().copied().fold(f64::INFINITY, f64::min);
        let max = along.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(min.abs() < 1e-9 && (max - (to - from).norm()).abs() < 1e-9);
    }

    #[test]
    fn a_dented_panel_keeps_its_volume_and_is_pushed_in_by_the_dent_depth() {
        let dent = Dent { depth_m: 0.12, radius_m: 0.3, centre_m: [0.0, 0.1] };
        let mesh = panel(1.0, 1.2, 0.04, Some(&dent), 40);
        assert!((volume_m3(&mesh) - 1.0 * 1.2 * 0.04).abs() < 1e-6, "a dented sheet keeps its volume");
        let deepest = mesh.positions.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
        assert!((deepest - (-0.02 - 0.12)).abs() < 0.005, "deepest back point at {deepest} m");
        assert!((dent.push_m(0.3, 0.1)).abs() < 1e-12 && (dent.push_m(0.0, 0.1) - 0.12).abs() < 1e-12);
    }
}
