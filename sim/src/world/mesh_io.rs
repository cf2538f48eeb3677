//! Mesh files: reading OBJ (through `tobj`), STL (binary and ASCII) and PLY
//! (ASCII, binary little- and big-endian) into a [`TriMesh`], and writing the
//! ground-truth meshes as binary little-endian PLY.
//!
//! PLY follows Greg Turk's format description (the `ply` header, `element` /
//! `property` lines, `end_header`); the reader takes `x y z` and optional
//! texture coordinates (`u v`, `s t` or `texture_u texture_v`) of `vertex`
//! and the `vertex_indices` (or `vertex_index`) list of `face`, triangulating
//! polygons as fans, and skips every other element. The writer emits exactly
//! `vertex` (float x, y, z) and `face` (uchar count, int indices), the form
//! the point-cloud side reads back.

use std::path::Path;

use nalgebra::Point3;

use super::WorldError;
use super::mesh::TriMesh;

/// Read a mesh file, by extension (`.obj`, `.stl`, `.ply`, any case).
pub fn read_mesh(path: &Path) -> Result<TriMesh, WorldError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    let mesh = match ext.as_str() {
        "obj" => read_obj(path)?,
        "stl" => read_stl(path, &read_bytes(path)?)?,
        "ply" => read_ply(path, &read_bytes(path)?)?,
        _ => return Err(mesh_error(path, "unsupported mesh file type (expected .obj, .stl or .ply)")),
    };
    if mesh.triangles.is_empty() {
        return Err(mesh_error(path, "the mesh has no triangles"));
    }
    let count = mesh.positions.len();
    if let Some(bad) = mesh.triangles.iter().flatten().find(|&&i| i as usize >= count) {
        return Err(mesh_error(path, &format!("face refers to vertex {bad} but there are {count} vertices")));
    }
    if mesh.positions.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(mesh_error(path, "a vertex coordinate is not finite"));
    }
    Ok(mesh)
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, WorldError> {
    std::fs::read(path).map_err(|source| WorldError::Read { file: path.to_path_buf(), source })
}

fn mesh_error(path: &Path, reason: &str) -> WorldError {
    WorldError::Mesh { file: path.to_path_buf(), reason: reason.to_string() }
}

fn read_obj(path: &Path) -> Result<TriMesh, WorldError> {
    let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
    let (models, _materials) = tobj::load_obj(path, &options).map_err(|e| mesh_error(path, &e.to_string()))?;
    let mut mesh = TriMesh::default();
    for model in &models {
        let m = &model.mesh;
        let positions: Vec<Point3<f64>> = m
            .positions
            .chunks_exact(3)
            .map(|c| Point3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])))
            .collect();
        let uvs = (m.texcoords.len() / 2 == positions.len() && !positions.is_empty())
            .then(|| m.texcoords.chunks_exact(2).map(|c| [f64::from(c[0]), f64::from(c[1])]).collect());
        let part =
            TriMesh { triangles: m.indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(), positions, uvs };
        mesh.append(&part);
    }
    Ok(mesh)
}

fn read_stl(path: &Path, bytes: &[u8]) -> Result<TriMesh, WorldError> {
    let binary_count = bytes.get(80..84).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
    let mut mesh = TriMesh::default();
    if let Some(n) = binary_count.filter(|n| bytes.len() == 84 + 50 * n) {
        for k in 0..n {
            let facet = &bytes[84 + 50 * k..84 + 50 * (k + 1)];
            let f = |i: usize| {
                let o = 12 + 4 * i;
                f64::from(f32::from_le_bytes([facet[o], facet[o + 1], facet[o + 2], facet[o + 3]]))
            };
            let base = mesh.positions.len() as u32;
            for v in 0..3 {
                mesh.positions.push(Point3::new(f(3 * v), f(3 * v + 1), f(3 * v + 2)));
            }
            mesh.triangles.push([base, base + 1, base + 2]);
        }
        return Ok(mesh);
    }
    let text = std::str::from_utf8(bytes).map_err(|_| mesh_error(path, "neither binary STL nor ASCII text"))?;
    for (line_no, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        if words.next() != Some("vertex") {
            continue;
        }
        let coords: Result<Vec<f64>, _> = words.map(str::parse::<f64>).collect();
        match coords.as_deref() {
            Ok([x, y, z]) => mesh.positions.push(Point3::new(*x, *y, *z)),
            _ => return Err(mesh_error(path, &format!("line {}: a vertex needs three numbers", line_no + 1))),
        }
    }
    if mesh.positions.len() % 3 != 0 {
        return Err(mesh_error(path, "the vertex count is not a multiple of three"));
    }
    mesh.triangles = (0..mesh.positions.len() as u32 / 3).map(|k| [3 * k, 3 * k + 1, 3 * k + 2]).collect();
    Ok(mesh)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    BinaryLittle,
    BinaryBig,
}

#[derive(Clone, Copy, Debug)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar(Scalar, String),
    List(Scalar, Scalar, String),
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

/// A cursor over the PLY body that yields numbers in either encoding.
struct Body<'a> {
    format: Format,
    bytes: &'a [u8],
    pos: usize,
    tokens: std::str::SplitAsciiWhitespace<'a>,
}

impl Body<'_> {
    fn next(&mut self, ty: Scalar) -> Option<f64> {
        if self.format == Format::Ascii {
            return self.tokens.next()?.parse().ok();
        }
        let raw = self.bytes.get(self.pos..self.pos + ty.size())?;
        self.pos += ty.size();
        let mut b = [0_u8; 8];
        b[..raw.len()].copy_from_slice(raw);
        if self.format == Format::BinaryBig {
            b[..raw.len()].reverse();
        }
        Some(match ty {
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F64 => f64::from_le_bytes(b),
        })
    }
}

fn read_ply(path: &Path, bytes: &[u8]) -> Result<TriMesh, WorldError> {
    let marker = b"end_header";
    let header_end = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or_else(|| mesh_error(path, "PLY header has no end_header"))?;
    let mut body_start = header_end + marker.len();
    while body_start < bytes.len() && bytes[body_start] != b'\n' {
        body_start += 1;
    }
    body_start += 1;
    let header = std::str::from_utf8(&bytes[..header_end]).map_err(|_| mesh_error(path, "PLY header is not text"))?;
    let mut lines = header.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(mesh_error(path, "not a PLY file (first line is not `ply`)"));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "ascii", _] => format = Some(Format::Ascii),
            ["format", "binary_little_endian", _] => format = Some(Format::BinaryLittle),
            ["format", "binary_big_endian", _] => format = Some(Format::BinaryBig),
            ["element", name, count] => elements.push(Element {
                name: (*name).to_string(),
                count: count.parse().map_err(|_| mesh_error(path, &format!("bad element count in `{line}`")))?,
                properties: Vec::new(),
            }),
            ["property", "list", count_ty, item_ty, name] => {
                let (Some(c), Some(i)) = (Scalar::parse(count_ty), Scalar::parse(item_ty)) else {
                    return Err(mesh_error(path, &format!("unknown type in `{line}`")));
                };
                let element = elements.last_mut().ok_or_else(|| mesh_error(path, "property before any element"))?;
                element.properties.push(Property::List(c, i, (*name).to_string()));
            }
            ["property", ty, name] => {
                let ty = Scalar::parse(ty).ok_or_else(|| mesh_error(path, &format!("unknown type in `{line}`")))?;
                let element = elements.last_mut().ok_or_else(|| mesh_error(path, "property before any element"))?;
                element.properties.push(Property::Scalar(ty, (*name).to_string()));
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            _ => return Err(mesh_error(path, &format!("unexpected PLY header line `{line}`"))),
        }
    }
    let format = format.ok_or_else(|| mesh_error(path, "PLY header has no format line"))?;
    let body = bytes.get(body_start..).unwrap_or_default();
    let text = if format == Format::Ascii {
        std::str::from_utf8(body).map_err(|_| mesh_error(path, "ASCII PLY body is not text"))?
    } else {
        ""
    };
    let mut cursor = Body { format, bytes: body, pos: 0, tokens: text.split_ascii_whitespace() };
    let truncated = || mesh_error(path, "PLY body ends early");
    let mut mesh = TriMesh::default();
    let mut uvs: Vec<[f64; 2]> = Vec::new();
    for element in &elements {
        for _ in 0..element.count {
            let (mut xyz, mut uv) = ([f64::NAN; 3], [f64::NAN; 2]);
            for property in &element.properties {
                match property {
                    Property::Scalar(ty, name) => {
                        let value = cursor.next(*ty).ok_or_else(truncated)?;
                        match name.as_str() {
                            "x" => xyz[0] = value,
                            "y" => xyz[1] = value,
                            "z" => xyz[2] = value,
                            "u" | "s" | "texture_u" => uv[0] = value,
                            "v" | "t" | "texture_v" => uv[1] = value,
                            _ => {}
                        }
                    }
                    Property::List(count_ty, item_ty, name) => {
                        let n = cursor.next(*count_ty).ok_or_else(truncated)? as usize;
                        let mut items = Vec::with_capacity(n);
                        for _ in 0..n {
                            items.push(cursor.next(*item_ty).ok_or_else(truncated)? as u32);
                        }
                        let is_face_list =
                            element.name == "face" && (name == "vertex_indices" || name == "vertex_index");
                        if is_face_list {
                            for k in 1..items.len().saturating_sub(1) {
                                mesh.triangles.push([items[0], items[k], items[k + 1]]);
                            }
                        }
                    }
                }
            }
            if element.name == "vertex" {
                mesh.positions.push(Point3::new(xyz[0], xyz[1], xyz[2]));
                uvs.push(uv);
            }
        }
    }
    if !uvs.is_empty() && uvs.iter().all(|uv| uv.iter().all(|c| c.is_finite())) {
        mesh.uvs = Some(uvs);
    }
    Ok(mesh)
}

/// The mesh as a binary little-endian PLY (float x y z; uchar/int face lists).
pub fn ply_bytes(mesh: &TriMesh, comment: &str) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment {}\nelement vertex {}\nproperty float x\nproperty float y\n\
         property float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        comment.replace('\n', " "),
        mesh.positions.len(),
        mesh.triangles.len()
    );
    let mut out = Vec::with_capacity(header.len() + 12 * mesh.positions.len() + 13 * mesh.triangles.len());
    out.extend_from_slice(header.as_bytes());
    for p in &mesh.positions {
        for c in p.coords.iter() {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        out.push(3);
        for i in t {
            out.extend_from_slice(&(*i as i32).to_le_bytes());
        }
    }
    out
}

/// Write [`ply_bytes`] to a file.
pub fn write_ply(path: &Path, mesh: &TriMesh, comment: &str) -> Result<(), WorldError> {
    std::fs::write(path, ply_bytes(mesh, comment))
        .map_err(|source| WorldError::Write { file: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::mesh::cuboid;
    use nalgebra::Vector3;

    #[test]
    fn a_written_ply_reads_back_with_the_same_vertices_and_faces() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("box.ply");
        let mesh = cuboid(&Vector3::new(1.0, 2.0, 0.5));
        write_ply(&path, &mesh, "a test box").unwrap();
        let back = read_mesh(&path).unwrap();
        assert_eq!(back.triangles, mesh.triangles);
        for (a, b) in back.positions.iter().zip(&mesh.positions) {
            assert!((a - b).norm() < 1e-6);
        }
    }

    #[test]
    fn ascii_ply_with_quads_and_extra_elements_is_triangulated() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("quad.ply");
        let text = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
                    property uchar red\nelement face 1\nproperty list uchar int vertex_indices\nelement edge 1\n\
                    property int vertex1\nproperty int vertex2\nend_header\n0 0 0 9\n1 0 0 9\n1 1 0 9\n0 1 0 9\n\
                    4 0 1 2 3\n0 1\n";
        std::fs::write(&path, text).unwrap();
        let mesh = read_mesh(&path).unwrap();
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn ascii_and_binary_stl_read_the_same_triangle() {
        let dir = tempfile::tempdir().unwrap();
        let ascii = dir.path().join("a.stl");
        std::fs::write(
            &ascii,
            "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n",
        )
        .unwrap();
        let mut bin = vec![0_u8; 80];
        bin.extend_from_slice(&1_u32.to_le_bytes());
        for v in [0.0_f32, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        bin.extend_from_slice(&[0, 0]);
        let binary = dir.path().join("b.stl");
        std::fs::write(&binary, bin).unwrap();
        assert_eq!(read_mesh(&ascii).unwrap(), read_mesh(&binary).unwrap());
    }

    #[test]
    fn a_face_pointing_past_the_vertices_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.obj");
        std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        assert_eq!(read_mesh(&path).unwrap().triangles.len(), 1);
        let path = dir.path().join("bad.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 2\n",
        )
        .unwrap();
        let message = read_mesh(&path).unwrap_err().to_string();
        assert!(message.contains("bad.ply") && message.contains("vertex 1"), "{message}");
    }
}
