//! PLY (Stanford polygon file format, Greg Turk 1994) reading and writing.
//!
//! Reads `ascii`, `binary_little_endian` and `binary_big_endian` files. From
//! the `vertex` element it takes `x y z` (any scalar type), `nx ny nz`
//! (`normal_x …` also accepted), `red green blue` (`diffuse_*` also
//! accepted; `uchar` as is, other integers clamped to 0–255, floats taken as
//! 0–1) and keeps every other scalar vertex property as a [`ScalarField`].
//! Elements before the vertices (faces, edges, anything) are skipped,
//! list properties included; elements after them are not read at all.
//!
//! Writes binary little-endian PLY. Positions are `float` when every
//! coordinate is below 2048 m in magnitude (float32 then rounds by at most
//! 0.06 mm, so local ENU clouds stay compact and match the architecture's
//! format) and `double` otherwise, so a cloud in UTM or ECEF coordinates
//! keeps its millimetres ([`PositionPrecision::Auto`]; both are standard PLY
//! that CloudCompare, Open3D, PCL and MeshLab read). Normals are `float`
//! `nx ny nz`, colours `uchar red green blue`, scalar fields as their
//! [`ScalarType`] says.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::{CloudError, PointCloud, ScalarField, ScalarType, read_bytes, split_header};

/// How positions are stored by the writer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PositionPrecision {
    /// `float` when every |coordinate| < [`FLOAT_POSITION_LIMIT_M`], else `double`.
    #[default]
    Auto,
    /// Always `float` (loses millimetres beyond ~16 km from the origin).
    Float,
    /// Always `double`.
    Double,
}

/// Below this magnitude a float32 coordinate rounds by ≤ 2⁻¹⁴ m ≈ 0.06 mm.
pub const FLOAT_POSITION_LIMIT_M: f64 = 2048.0;

/// The body encodings of PLY.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// Whitespace-separated text.
    Ascii,
    /// Little-endian binary.
    BinaryLittleEndian,
    /// Big-endian binary.
    BinaryBigEndian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Decodes one value; `b` holds exactly `self.size()` bytes.
    fn decode(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:literal) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(b);
                (if big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
            }};
        }
        match self {
            Self::I8 => num!(i8, 1),
            Self::U8 => num!(u8, 1),
            Self::I16 => num!(i16, 2),
            Self::U16 => num!(u16, 2),
            Self::I32 => num!(i32, 4),
            Self::U32 => num!(u32, 4),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }

    fn scalar_type(self) -> ScalarType {
        match self {
            Self::U8 => ScalarType::UChar,
            Self::I8 | Self::I16 | Self::U16 | Self::I32 => ScalarType::Int,
            Self::F32 => ScalarType::Float,
            Self::U32 | Self::F64 => ScalarType::Double,
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Scalar(PlyType),
    List { count: PlyType, item: PlyType },
}

#[derive(Debug)]
struct Property<'a> {
    name: &'a str,
    kind: Kind,
}

#[derive(Debug)]
struct Element<'a> {
    name: &'a str,
    count: usize,
    properties: Vec<Property<'a>>,
}

struct Header<'a> {
    encoding: Encoding,
    elements: Vec<Element<'a>>,
    body_offset: usize,
    /// From `comment twinspect resolution_m VALUE`.
    resolution_m: Option<f64>,
}

/// The header comment that records [`PointCloud::resolution_m`] (a
/// comment, so other tools read the file as before).
const RESOLUTION_COMMENT: &str = "twinspect resolution_m";

fn parse_header<'a>(bytes: &'a [u8], path: &Path) -> Result<Header<'a>, CloudError> {
    let (lines, body_offset) = split_header(bytes, path, "PLY", |line| line.trim() == "end_header")?;
    let error = |line: usize, message: String| CloudError::Header { path: path.to_path_buf(), line, message };
    if lines.first().map(|l| l.trim()) != Some("ply") {
        return Err(error(1, "expected the magic line `ply`".into()));
    }
    let mut encoding = None;
    let mut resolution_m = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(1) {
        let number = i + 1;
        let words: Vec<&str> = line.split_ascii_whitespace().collect();
        match words.as_slice() {
            ["format", name, version] => {
                encoding = Some(match *name {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittleEndian,
                    "binary_big_endian" => Encoding::BinaryBigEndian,
                    other => return Err(error(number, format!("unknown format `{other}`"))),
                });
                if !version.starts_with('1') {
                    return Err(error(number, format!("unsupported PLY version `{version}` (expected 1.0)")));
                }
            }
            ["element", name, count] => {
                let count = count
                    .parse()
                    .map_err(|_| error(number, format!("element `{name}`: count `{count}` is not a number")))?;
                elements.push(Element { name, count, properties: Vec::new() });
            }
            ["property", "list", count, item, name] => {
                let count_ty = PlyType::parse(count)
                    .filter(|t| !matches!(t, PlyType::F32 | PlyType::F64))
                    .ok_or_else(|| error(number, format!("property `{name}`: bad list count type `{count}`")))?;
                let item = PlyType::parse(item)
                    .ok_or_else(|| error(number, format!("property `{name}`: unknown type `{item}`")))?;
                let element = elements
                    .last_mut()
                    .ok_or_else(|| error(number, format!("property `{name}` before any element")))?;
                element.properties.push(Property { name, kind: Kind::List { count: count_ty, item } });
            }
            ["property", ty, name] => {
                let ty = PlyType::parse(ty)
                    .ok_or_else(|| error(number, format!("property `{name}`: unknown type `{ty}`")))?;
                let element = elements
                    .last_mut()
                    .ok_or_else(|| error(number, format!("property `{name}` before any element")))?;
                element.properties.push(Property { name, kind: Kind::Scalar(ty) });
            }
            ["comment", "twinspect", "resolution_m", rest @ ..] => {
                // A unit or a second number after the value would otherwise
                // make the line an ordinary comment and drop the resolution.
                let [value] = rest else {
                    return Err(error(
                        number,
                        format!(
                            "`comment {RESOLUTION_COMMENT}`: expected one value in metres, found `{}`",
                            rest.join(" ")
                        ),
                    ));
                };
                let r: f64 = value
                    .parse()
                    .map_err(|_| error(number, format!("`comment {RESOLUTION_COMMENT}`: `{value}` is not a number")))?;
                if !(r.is_finite() && r > 0.0) {
                    return Err(error(number, format!("`comment {RESOLUTION_COMMENT}`: {r} is not a positive length")));
                }
                resolution_m = Some(r);
            }
            ["comment", ..] | ["obj_info", ..] | ["end_header"] | [] => {}
            _ => return Err(error(number, format!("unexpected header line `{line}`"))),
        }
    }
    let encoding = encoding.ok_or_else(|| error(2, "missing `format` line".into()))?;
    Ok(Header { encoding, elements, body_offset, resolution_m })
}

/// Where a vertex property's value goes.
#[derive(Debug, Clone, Copy)]
enum Sink {
    Position(usize),
    Normal(usize),
    Color(usize, bool),
    Scalar(usize),
    Skip,
}

/// Reads and validates a PLY file.
pub fn read(path: &Path) -> Result<PointCloud, CloudError> {
    let bytes = read_bytes(path)?;
    let cloud = from_bytes(&bytes, path)?;
    cloud.validate(&path.display().to_string())?;
    Ok(cloud)
}

/// Parses PLY `bytes`; `path` is only used in errors. Does not validate
/// coordinates (see [`PointCloud::validate`]).
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<PointCloud, CloudError> {
    let header = parse_header(bytes, path)?;
    let header_error = |message: String| CloudError::Header { path: path.to_path_buf(), line: 0, message };
    let vertex_at = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| header_error("no `element vertex`".into()))?;
    let vertex = &header.elements[vertex_at];

    let find = |names: &[&str]| -> Option<usize> {
        vertex.properties.iter().position(|p| names.contains(&p.name) && matches!(p.kind, Kind::Scalar(_)))
    };
    let mut sinks = vec![Sink::Skip; vertex.properties.len()];
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        let at =
            find(&[name]).ok_or_else(|| header_error(format!("element vertex has no scalar property `{name}`")))?;
        sinks[at] = Sink::Position(axis);
    }
    let normal_names = [["nx", "normal_x"], ["ny", "normal_y"], ["nz", "normal_z"]];
    let normal_at: Vec<Option<usize>> = normal_names.iter().map(|names| find(names)).collect();
    let has_normals = normal_at.iter().all(Option::is_some);
    if has_normals {
        for (axis, at) in normal_at.iter().flatten().enumerate() {
            sinks[*at] = Sink::Normal(axis);
        }
    }
    let color_names = [["red", "diffuse_red"], ["green", "diffuse_green"], ["blue", "diffuse_blue"]];
    let color_at: Vec<Option<usize>> = color_names.iter().map(|names| find(names)).collect();
    let has_colors = color_at.iter().all(Option::is_some);
    if has_colors {
        for (channel, at) in color_at.iter().flatten().enumerate() {
            let is_float = matches!(vertex.properties[*at].kind, Kind::Scalar(PlyType::F32 | PlyType::F64));
            sinks[*at] = Sink::Color(channel, is_float);
        }
    }
    let mut scalars = Vec::new();
    for (at, property) in vertex.properties.iter().enumerate() {
        if let (Sink::Skip, Kind::Scalar(ty)) = (sinks[at], property.kind) {
            sinks[at] = Sink::Scalar(scalars.len());
            scalars.push(ScalarField::with_type(property.name, Vec::new(), ty.scalar_type()));
        }
    }

    let body = &bytes[header.body_offset..];
    let mut decoder = match header.encoding {
        Encoding::Ascii => Decoder::Ascii { body, at: 0 },
        Encoding::BinaryLittleEndian => Decoder::Binary { body, at: 0, big_endian: false },
        Encoding::BinaryBigEndian => Decoder::Binary { body, at: 0, big_endian: true },
    };
    let body_error = |element: &str, index: usize, property: &str, what: String| CloudError::Body {
        path: path.to_path_buf(),
        message: format!("element {element} {index}, property `{property}`: {what}"),
    };

    // An element without properties occupies no bytes, whatever its count.
    for element in header.elements[..vertex_at].iter().filter(|e| !e.properties.is_empty()) {
        for index in 0..element.count {
            for property in &element.properties {
                decoder.skip(property.kind).map_err(|what| body_error(element.name, index, property.name, what))?;
            }
        }
    }

    // Never trust the count: each vertex needs at least this many bytes.
    let min_vertex_bytes = match header.encoding {
        Encoding::Ascii => 2 * vertex.properties.len(),
        _ => vertex
            .properties
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(t) => t.size(),
                Kind::List { count, .. } => count.size(),
            })
            .sum(),
    };
    let remaining = decoder.remaining_bytes();
    if vertex.count.saturating_mul(min_vertex_bytes) > remaining + 1 {
        return Err(CloudError::Body {
            path: path.to_path_buf(),
            message: format!(
                "the header promises {} vertices (at least {} bytes) but only {remaining} bytes follow",
                vertex.count,
                vertex.count.saturating_mul(min_vertex_bytes)
            ),
        });
    }

    let n = vertex.count;
    let mut positions = Vec::with_capacity(n);
    let mut normals = if has_normals { Vec::with_capacity(n) } else { Vec::new() };
    let mut colors = if has_colors { Vec::with_capacity(n) } else { Vec::new() };
    for field in &mut scalars {
        field.values.reserve_exact(n);
    }
    for index in 0..n {
        let mut p = [0.0; 3];
        let mut normal = [0.0; 3];
        let mut color = [0u8; 3];
        for (property, sink) in vertex.properties.iter().zip(&sinks) {
            let on_error = |what| body_error("vertex", index, property.name, what);
            let ty = match (property.kind, sink) {
                (Kind::Scalar(ty), _) => ty,
                (kind, _) => {
                    decoder.skip(kind).map_err(on_error)?;
                    continue;
                }
            };
            let value = decoder.value(ty).map_err(on_error)?;
            match *sink {
                Sink::Position(axis) => p[axis] = value,
                Sink::Normal(axis) => normal[axis] = value,
                Sink::Color(channel, is_float) => {
                    let value = if is_float { value * 255.0 } else { value };
                    color[channel] = value.round().clamp(0.0, 255.0) as u8;
                }
                Sink::Scalar(i) => scalars[i].values.push(value),
                Sink::Skip => {}
            }
        }
        positions.push(Point3::from(p));
        if has_normals {
            normals.push(Vector3::from(normal));
        }
        if has_colors {
            colors.push(color);
        }
    }
    Ok(PointCloud {
        positions,
        normals: has_normals.then_some(normals),
        colors: has_colors.then_some(colors),
        scalars,
        resolution_m: header.resolution_m,
    })
}

enum Decoder<'a> {
    Ascii { body: &'a [u8], at: usize },
    Binary { body: &'a [u8], at: usize, big_endian: bool },
}

impl<'a> Decoder<'a> {
    fn remaining_bytes(&self) -> usize {
        match self {
            Decoder::Ascii { body, at } | Decoder::Binary { body, at, .. } => body.len().saturating_sub(*at),
        }
    }

    fn token(&mut self) -> Result<&'a [u8], String> {
        let Decoder::Ascii { body, at } = self else {
            return Err("internal: not ascii".into());
        };
        let body: &'a [u8] = body;
        let start = body[*at..].iter().position(|b| !b.is_ascii_whitespace()).map(|i| *at + i);
        let Some(start) = start else {
            *at = body.len();
            return Err("file ends early (truncated?)".into());
        };
        let end = body[start..].iter().position(|b| b.is_ascii_whitespace()).map_or(body.len(), |i| start + i);
        *at = end;
        Ok(&body[start..end])
    }

    fn value(&mut self, ty: PlyType) -> Result<f64, String> {
        match self {
            Decoder::Ascii { .. } => {
                let token = self.token()?;
                std::str::from_utf8(token)
                    .ok()
                    .and_then(|t| t.parse::<f64>().ok())
                    .ok_or_else(|| format!("expected a number, found `{}`", String::from_utf8_lossy(token)))
            }
            Decoder::Binary { body, at, big_endian } => {
                let size = ty.size();
                let bytes = body
                    .get(*at..*at + size)
                    .ok_or_else(|| format!("file ends early at body byte {at} (truncated?)"))?;
                *at += size;
                Ok(ty.decode(bytes, *big_endian))
            }
        }
    }

    fn skip(&mut self, kind: Kind) -> Result<(), String> {
        match kind {
            Kind::Scalar(ty) => self.value(ty).map(|_| ()),
            Kind::List { count, item } => {
                let n = self.value(count)?;
                if !(n >= 0.0 && n.fract() == 0.0) {
                    return Err(format!("list length {n} is not a count"));
                }
                match self {
                    Decoder::Binary { body, at, .. } => {
                        let bytes = (n as usize).saturating_mul(item.size());
                        if body.len().saturating_sub(*at) < bytes {
                            return Err(format!("list of {n} items runs past the end of the file"));
                        }
                        *at += bytes;
                    }
                    Decoder::Ascii { .. } => {
                        for _ in 0..n as usize {
                            self.token()?;
                        }
                    }
                }
                Ok(())
            }
        }
    }
}

/// Writes `cloud` as binary little-endian PLY, crash-safely, positions as
/// [`PositionPrecision::Auto`] chooses.
pub fn write(path: &Path, cloud: &PointCloud) -> Result<(), CloudError> {
    write_with(path, cloud, PositionPrecision::Auto)
}

/// Writes `cloud` as binary little-endian PLY with the given position precision.
pub fn write_with(path: &Path, cloud: &PointCloud, precision: PositionPrecision) -> Result<(), CloudError> {
    crate::fs_atomic::write(path, &to_bytes(cloud, precision, Encoding::BinaryLittleEndian))?;
    Ok(())
}

/// Encodes `cloud` as PLY. Attributes whose length differs from the
/// positions are left out (a validated cloud has none).
pub fn to_bytes(cloud: &PointCloud, precision: PositionPrecision, encoding: Encoding) -> Vec<u8> {
    let n = cloud.len();
    let double = match precision {
        PositionPrecision::Float => false,
        PositionPrecision::Double => true,
        PositionPrecision::Auto => cloud.positions.iter().any(|p| p.iter().any(|c| c.abs() >= FLOAT_POSITION_LIMIT_M)),
    };
    let normals = cloud.normals.as_ref().filter(|v| v.len() == n);
    let colors = cloud.colors.as_ref().filter(|v| v.len() == n);
    let scalars: Vec<&ScalarField> = cloud.scalars.iter().filter(|s| s.values.len() == n).collect();

    let format = match encoding {
        Encoding::Ascii => "ascii",
        Encoding::BinaryLittleEndian => "binary_little_endian",
        Encoding::BinaryBigEndian => "binary_big_endian",
    };
    let position_type = if double { "double" } else { "float" };
    let mut header = format!("ply\nformat {format} 1.0\ncomment written by twinspect\n");
    if let Some(r) = cloud.resolution_m {
        // Shortest round-trip text of the f64: the file gives back the value.
        header += &format!("comment {RESOLUTION_COMMENT} {r}\n");
    }
    header += &format!("element vertex {n}\n");
    for axis in ["x", "y", "z"] {
        header += &format!("property {position_type} {axis}\n");
    }
    if normals.is_some() {
        header += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    if colors.is_some() {
        header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    }
    for field in &scalars {
        let ty = match field.ty {
            ScalarType::UChar => "uchar",
            ScalarType::Int => "int",
            ScalarType::Float => "float",
            ScalarType::Double => "double",
        };
        header += &format!("property {ty} {}\n", field.name);
    }
    header += "end_header\n";

    let mut out = header.into_bytes();
    let big = encoding == Encoding::BinaryBigEndian;
    let record =
        3 * if double { 8 } else { 4 } + normals.map_or(0, |_| 12) + colors.map_or(0, |_| 3) + 8 * scalars.len();
    out.reserve(n * record);
    let put = |out: &mut Vec<u8>, value: f64, ty: ScalarType| match encoding {
        Encoding::Ascii => {
            let text = match ty {
                ScalarType::UChar => format!("{}", value.round().clamp(0.0, 255.0) as u8),
                ScalarType::Int => format!("{}", value.round().clamp(i32::MIN as f64, i32::MAX as f64) as i32),
                ScalarType::Float => format!("{}", value as f32),
                ScalarType::Double => format!("{value}"),
            };
            out.extend_from_slice(text.as_bytes());
            out.push(b' ');
        }
        _ => match ty {
            ScalarType::UChar => out.push(value.round().clamp(0.0, 255.0) as u8),
            ScalarType::Int => {
                let v = value.round().clamp(i32::MIN as f64, i32::MAX as f64) as i32;
                out.extend_from_slice(&if big { v.to_be_bytes() } else { v.to_le_bytes() });
            }
            ScalarType::Float => {
                let v = value as f32;
                out.extend_from_slice(&if big { v.to_be_bytes() } else { v.to_le_bytes() });
            }
            ScalarType::Double => out.extend_from_slice(&if big { value.to_be_bytes() } else { value.to_le_bytes() }),
        },
    };
    let position_ty = if double { ScalarType::Double } else { ScalarType::Float };
    for i in 0..n {
        for c in cloud.positions[i].iter() {
            put(&mut out, *c, position_ty);
        }
        if let Some(normals) = normals {
            for c in normals[i].iter() {
                put(&mut out, *c, ScalarType::Float);
            }
        }
        if let Some(colors) = colors {
            for c in colors[i] {
                put(&mut out, f64::from(c), ScalarType::UChar);
            }
        }
        for field in &scalars {
            put(&mut out, field.values[i], field.ty);
        }
        if encoding == Encoding::Ascii {
            out.pop();
            out.push(b'\n');
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::Rng;

    fn sample_cloud() -> PointCloud {
        let mut rng = Rng(7);
        let n = 50;
        let positions = (0..n).map(|_| Point3::from(rng.gaussian_vector(10.0))).collect();
        let normals = (0..n).map(|_| rng.gaussian_vector(1.0).normalize()).collect();
        let colors = (0..n).map(|i| [i as u8, 255 - i as u8, 7]).collect();
        PointCloud::new(positions)
            .with_normals(normals)
            .unwrap()
            .with_colors(colors)
            .unwrap()
            .with_scalar(ScalarField::new("distance", (0..n).map(|i| i as f64 * 0.25).collect()))
            .unwrap()
            .with_scalar(ScalarField::with_type("changed", (0..n).map(|i| (i % 2) as f64).collect(), ScalarType::UChar))
            .unwrap()
            .with_scalar(ScalarField::with_type("defect_id", (0..n).map(|i| i as f64 - 3.0).collect(), ScalarType::Int))
            .unwrap()
    }

    fn assert_close(a: &PointCloud, b: &PointCloud, tolerance_m: f64) {
        assert_eq!(a.len(), b.len());
        for (p, q) in a.positions.iter().zip(&b.positions) {
            assert!((p - q).norm() <= tolerance_m, "{p} vs {q}");
        }
        for (m, n) in a.normals.as_ref().unwrap().iter().zip(b.normals.as_ref().unwrap()) {
            assert!((m - n).norm() < 1e-6);
        }
        assert_eq!(a.colors, b.colors);
        assert_eq!(a.scalars.len(), b.scalars.len());
        for (s, t) in a.scalars.iter().zip(&b.scalars) {
            assert_eq!((&s.name, s.ty), (&t.name, t.ty));
            assert_eq!(s.values, t.values);
        }
    }

    #[test]
    fn binary_and_ascii_round_trips_keep_every_attribute() {
        let cloud = sample_cloud();
        for encoding in [Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian, Encoding::Ascii] {
            let bytes = to_bytes(&cloud, PositionPrecision::Auto, encoding);
            let back = from_bytes(&bytes, Path::new("t.ply")).unwrap();
            assert_close(&cloud, &back, 1e-5);
        }
    }

    #[test]
    fn the_models_resolution_round_trips_as_a_header_comment() {
        let cloud = PointCloud { resolution_m: Some(0.0645), ..sample_cloud() };
        for encoding in [Encoding::BinaryLittleEndian, Encoding::Ascii] {
            let bytes = to_bytes(&cloud, PositionPrecision::Auto, encoding);
            assert!(String::from_utf8_lossy(&bytes).contains("\ncomment twinspect resolution_m 0.0645\n"));
            assert_eq!(from_bytes(&bytes, Path::new("r.ply")).unwrap().resolution_m, Some(0.0645));
        }
        let unknown = to_bytes(&sample_cloud(), PositionPrecision::Auto, Encoding::Ascii);
        assert_eq!(from_bytes(&unknown, Path::new("u.ply")).unwrap().resolution_m, None);
    }

    #[test]
    fn a_resolution_comment_that_is_not_a_positive_length_is_an_error_naming_the_line() {
        for value in ["wide", "-0.01", "0", "inf"] {
            let text = format!(
                "ply\nformat ascii 1.0\ncomment twinspect resolution_m {value}\nelement vertex 1\n\
                 property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n"
            );
            let error = from_bytes(text.as_bytes(), Path::new("bad.ply")).unwrap_err().to_string();
            assert!(error.contains("bad.ply") && error.contains("line 3") && error.contains(value), "{error}");
        }
    }

    #[test]
    fn a_resolution_comment_without_exactly_one_value_is_an_error_not_a_comment() {
        for (value, shown) in [(" 0.01 m", "`0.01 m`"), ("", "``"), (" 0.01 0.02", "`0.01 0.02`")] {
            let text = format!(
                "ply\nformat ascii 1.0\ncomment twinspect resolution_m{value}\nelement vertex 1\n\
                 property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n"
            );
            let error = from_bytes(text.as_bytes(), Path::new("bad.ply")).unwrap_err().to_string();
            assert!(error.contains("line 3") && error.contains("one value") && error.contains(shown), "{error}");
        }
    }

    #[test]
    fn utm_sized_coordinates_are_written_as_double_and_keep_millimetres() {
        let base = Point3::new(712_345.678_9, 4_123_456.789_1, 201.234_5);
        let cloud = PointCloud::new(vec![base, base + Vector3::new(0.001, 0.002, 0.003)]);
        let bytes = to_bytes(&cloud, PositionPrecision::Auto, Encoding::BinaryLittleEndian);
        assert!(String::from_utf8_lossy(&bytes).contains("property double x"));
        let back = from_bytes(&bytes, Path::new("utm.ply")).unwrap();
        assert_eq!(back.positions, cloud.positions);
        // Forced float32 would lose them: that is why Auto exists.
        let lossy =
            from_bytes(&to_bytes(&cloud, PositionPrecision::Float, Encoding::BinaryLittleEndian), Path::new("f"))
                .unwrap();
        assert!((lossy.positions[0] - base).norm() > 0.01);
    }

    #[test]
    fn write_goes_through_a_file_and_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.ply");
        let cloud = sample_cloud();
        write(&path, &cloud).unwrap();
        assert_close(&cloud, &read(&path).unwrap(), 1e-5);
        assert_close(&cloud, &crate::cloud::read(&path).unwrap(), 1e-5);
    }

    #[test]
    fn faces_before_and_after_the_vertices_and_list_properties_are_skipped() {
        let text = "ply\nformat ascii 1.0\ncomment faces first\nelement face 2\nproperty list uchar int vertex_indices\n\
                    element vertex 3\nproperty int x\nproperty short y\nproperty double z\nproperty list uchar float junk\n\
                    property uchar alpha\nelement edge 1\nproperty int a\nend_header\n\
                    3 0 1 2\n4 0 1 2 0\n1 2 3 2 0.5 0.5 9\n4 5 6 0 10\n7 8 9 1 0.1 11\n0\n";
        let cloud = from_bytes(text.as_bytes(), Path::new("mesh.ply")).unwrap();
        assert_eq!(
            cloud.positions,
            vec![Point3::new(1.0, 2.0, 3.0), Point3::new(4.0, 5.0, 6.0), Point3::new(7.0, 8.0, 9.0)]
        );
        assert_eq!(cloud.scalars.len(), 1);
        assert_eq!((cloud.scalars[0].name.as_str(), cloud.scalars[0].ty), ("alpha", ScalarType::UChar));
        assert_eq!(cloud.scalars[0].values, vec![9.0, 10.0, 11.0]);

        // The same in binary, faces with int lists before the vertices.
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty list uchar int v\n\
                          element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
            .to_vec();
        bytes.push(3);
        for v in [0i32, 1, 2] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        for c in [1.5f32, 2.5, 3.5] {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
        let cloud = from_bytes(&bytes, Path::new("mesh.ply")).unwrap();
        assert_eq!(cloud.positions, vec![Point3::new(1.5, 2.5, 3.5)]);
    }

    #[test]
    fn corrupt_headers_are_errors_naming_the_file_and_line() {
        let cases: [(&str, &str); 7] = [
            ("plx\nformat ascii 1.0\nend_header\n", "magic"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "does not end"),
            ("ply\nformat zip 1.0\nend_header\n", "unknown format"),
            ("ply\nformat ascii 1.0\nelement vertex many\nend_header\n", "not a number"),
            ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n", "`z`"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n", "unknown type"),
        ];
        for (text, expected) in cases {
            let message = from_bytes(text.as_bytes(), Path::new("bad.ply")).unwrap_err().to_string();
            assert!(message.contains("bad.ply") && message.contains(expected), "{message}");
        }
    }

    #[test]
    fn truncated_bodies_and_lying_counts_are_errors_without_huge_allocations() {
        let cloud = sample_cloud();
        let bytes = to_bytes(&cloud, PositionPrecision::Auto, Encoding::BinaryLittleEndian);
        for cut in [bytes.len() - 1, bytes.len() - 40, bytes.len() / 2] {
            assert!(from_bytes(&bytes[..cut], Path::new("cut.ply")).is_err());
        }
        let ascii = to_bytes(&cloud, PositionPrecision::Auto, Encoding::Ascii);
        let message = from_bytes(&ascii[..ascii.len() - 30], Path::new("cut.ply")).unwrap_err().to_string();
        assert!(message.contains("vertex 49") && message.contains("ends early"), "{message}");
        let liar = b"ply\nformat binary_little_endian 1.0\nelement vertex 999999999999999\nproperty float x\n\
                     property float y\nproperty float z\nend_header\n\0\0\0\0";
        let message = from_bytes(liar, Path::new("liar.ply")).unwrap_err().to_string();
        assert!(message.contains("promises"), "{message}");
        let garbage = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                        property float z\nend_header\n1 2 banana\n";
        let message = from_bytes(garbage, Path::new("g.ply")).unwrap_err().to_string();
        assert!(message.contains("banana") && message.contains("`z`"), "{message}");
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = Rng(42);
        let valid = to_bytes(&sample_cloud(), PositionPrecision::Auto, Encoding::BinaryLittleEndian);
        for round in 0..2000 {
            let mut bytes = if round % 2 == 0 {
                valid.clone()
            } else {
                (0..rng.next_u64() % 400).map(|_| rng.next_u64() as u8).collect()
            };
            for _ in 0..1 + rng.next_u64() % 8 {
                if !bytes.is_empty() {
                    let at = (rng.next_u64() as usize) % bytes.len();
                    bytes[at] = rng.next_u64() as u8;
                }
            }
            let cut = (rng.next_u64() as usize) % (bytes.len() + 1);
            let _ = from_bytes(&bytes[..cut], Path::new("fuzz.ply"));
        }
    }

    #[test]
    fn reading_a_file_with_nan_coordinates_names_the_point() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nan.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n\
             0 0 0\n1 nan 2\n",
        )
        .unwrap();
        let message = read(&path).unwrap_err().to_string();
        assert!(message.contains("nan.ply") && message.contains("point 1"), "{message}");
    }
}
