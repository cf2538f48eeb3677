//! PCD (the Point Cloud Library's format, v0.5–0.7) reading.
//!
//! Follows PCL's `pcd_io.cpp`: header lines `VERSION FIELDS SIZE TYPE COUNT
//! WIDTH HEIGHT VIEWPOINT POINTS DATA` (`COUNT` optional, default 1);
//! `DATA ascii`, `binary` (row-major records, little-endian as PCL writes on
//! every platform it ships for) and `binary_compressed` (a `u32` compressed
//! size, a `u32` uncompressed size, then LZF data whose decompressed bytes
//! are column-major: all values of the first field, then the second, …).
//!
//! Fields: `x y z` are required; `normal_x normal_y normal_z` become normals;
//! `rgb`/`rgba` (a packed float or `U 4`, `0x00RRGGBB` in its bits) become
//! colours; every other field becomes a [`ScalarField`] (`name` or, for
//! `COUNT n > 1`, `name_0 … name_{n-1}`); `_` padding fields are skipped.
//!
//! A point whose `x y z` are all NaN is PCL's marker for "no measurement"
//! in organized (`HEIGHT > 1`) or non-dense clouds: such points are dropped.
//! Any other non-finite coordinate is an error naming the point.
//!
//! The VIEWPOINT pose is not applied (PCL does not apply it either).

use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::{CloudError, PointCloud, ScalarField, ScalarType, read_bytes, split_header};

/// The PCD body encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataKind {
    /// One point per line, whitespace-separated.
    Ascii,
    /// Packed records.
    Binary,
    /// LZF-compressed, column-major.
    BinaryCompressed,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

impl Field {
    fn bytes(&self) -> usize {
        self.size * self.count
    }

    /// Decodes element `element` of this field from a record slice.
    fn decode(&self, b: &[u8]) -> f64 {
        let mut a = [0u8; 8];
        a[..self.size].copy_from_slice(&b[..self.size]);
        match (self.kind, self.size) {
            (b'F', 4) => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            (b'F', _) => f64::from_le_bytes(a),
            (b'U', 1) => f64::from(a[0]),
            (b'U', 2) => f64::from(u16::from_le_bytes([a[0], a[1]])),
            (b'U', 4) => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            (b'U', _) => u64::from_le_bytes(a) as f64,
            (_, 1) => f64::from(a[0] as i8),
            (_, 2) => f64::from(i16::from_le_bytes([a[0], a[1]])),
            (_, 4) => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            (_, _) => i64::from_le_bytes(a) as f64,
        }
    }

    fn scalar_type(&self) -> ScalarType {
        match (self.kind, self.size) {
            (b'F', 4) => ScalarType::Float,
            (b'U', 1) => ScalarType::UChar,
            (b'I', 1 | 2 | 4) | (b'U', 2) => ScalarType::Int,
            _ => ScalarType::Double,
        }
    }
}

/// What a field's values become.
#[derive(Debug, Clone, Copy)]
enum Sink {
    Position(usize),
    Normal(usize),
    Rgb,
    /// The first of `count` consecutive scalar fields.
    Scalar(usize),
    Skip,
}

struct Header {
    fields: Vec<Field>,
    points: usize,
    data: DataKind,
    body_offset: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header, CloudError> {
    let (lines, body_offset) =
        split_header(bytes, path, "PCD", |line| line.split_ascii_whitespace().next() == Some("DATA"))?;
    let error = |line: usize, message: String| CloudError::Header { path: path.to_path_buf(), line, message };
    let mut names: Option<(usize, Vec<String>)> = None;
    let mut sizes: Option<(usize, Vec<usize>)> = None;
    let mut kinds: Option<(usize, Vec<u8>)> = None;
    let mut counts: Option<(usize, Vec<usize>)> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let mut data = None;
    let number = |line: usize, key: &str, word: &str| -> Result<usize, CloudError> {
        word.parse().map_err(|_| error(line, format!("{key}: `{word}` is not a count")))
    };
    for (i, line) in lines.iter().enumerate() {
        let n = i + 1;
        let mut words = line.split_ascii_whitespace();
        let Some(key) = words.next() else { continue };
        let rest: Vec<&str> = words.collect();
        match key {
            k if k.starts_with('#') => {}
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => names = Some((n, rest.iter().map(|s| s.to_string()).collect())),
            "SIZE" => {
                let v = rest.iter().map(|w| number(n, key, w)).collect::<Result<Vec<_>, _>>()?;
                if let Some(bad) = v.iter().find(|s| ![1, 2, 4, 8].contains(*s)) {
                    return Err(error(n, format!("SIZE {bad}: expected 1, 2, 4 or 8")));
                }
                sizes = Some((n, v));
            }
            "TYPE" => {
                let mut v = Vec::new();
                for w in &rest {
                    match w.as_bytes() {
                        [k @ (b'F' | b'I' | b'U')] => v.push(*k),
                        _ => return Err(error(n, format!("TYPE `{w}`: expected F, I or U"))),
                    }
                }
                kinds = Some((n, v));
            }
            "COUNT" => counts = Some((n, rest.iter().map(|w| number(n, key, w)).collect::<Result<Vec<_>, _>>()?)),
            "WIDTH" | "HEIGHT" | "POINTS" => {
                let [word] = rest.as_slice() else {
                    return Err(error(n, format!("{key}: expected one count")));
                };
                let value = number(n, key, word)?;
                match key {
                    "WIDTH" => width = Some(value),
                    "HEIGHT" => height = Some(value),
                    _ => points = Some(value),
                }
            }
            "DATA" => {
                data = Some(match rest.first().copied() {
                    Some("ascii") => DataKind::Ascii,
                    Some("binary") => DataKind::Binary,
                    Some("binary_compressed") => DataKind::BinaryCompressed,
                    other => {
                        return Err(error(
                            n,
                            format!("DATA `{}`: expected ascii, binary or binary_compressed", other.unwrap_or("")),
                        ));
                    }
                });
            }
            other => return Err(error(n, format!("unknown header key `{other}`"))),
        }
    }
    let last = lines.len();
    let data = data.ok_or_else(|| error(last, "missing DATA line".into()))?;
    let (names_line, names) = names.ok_or_else(|| error(last, "missing FIELDS line".into()))?;
    let (sizes_line, sizes) = sizes.ok_or_else(|| error(last, "missing SIZE line".into()))?;
    let (kinds_line, kinds) = kinds.ok_or_else(|| error(last, "missing TYPE line".into()))?;
    let (counts_line, counts) = counts.unwrap_or((names_line, vec![1; names.len()]));
    for (line, what, len) in
        [(sizes_line, "SIZE", sizes.len()), (kinds_line, "TYPE", kinds.len()), (counts_line, "COUNT", counts.len())]
    {
        if len != names.len() {
            return Err(error(line, format!("{what} has {len} entries for {} FIELDS", names.len())));
        }
    }
    let fields: Vec<Field> = (0..names.len())
        .map(|i| Field { name: names[i].clone(), size: sizes[i], kind: kinds[i], count: counts[i] })
        .collect();
    if let Some(bad) = fields.iter().find(|f| f.kind == b'F' && f.size != 4 && f.size != 8) {
        return Err(error(kinds_line, format!("field `{}`: a float of {} bytes", bad.name, bad.size)));
    }
    let organized = match (width, height) {
        (Some(w), Some(h)) => Some(w.checked_mul(h).ok_or_else(|| error(last, "WIDTH × HEIGHT overflows".into()))?),
        (Some(w), None) => Some(w),
        _ => None,
    };
    let points = match (points, organized) {
        (Some(p), Some(o)) if p != o => {
            return Err(error(last, format!("POINTS {p} differs from WIDTH × HEIGHT = {o}")));
        }
        (Some(p), _) => p,
        (None, Some(o)) => o,
        (None, None) => return Err(error(last, "missing POINTS and WIDTH".into())),
    };
    Ok(Header { fields, points, data, body_offset })
}

/// Reads and validates a PCD file.
pub fn read(path: &Path) -> Result<PointCloud, CloudError> {
    let bytes = read_bytes(path)?;
    let cloud = from_bytes(&bytes, path)?;
    cloud.validate(&path.display().to_string())?;
    Ok(cloud)
}

/// Parses PCD `bytes`; `path` is only used in errors. Points whose `x y z`
/// are all NaN are dropped (see the module doc); other non-finite values are
/// left for [`PointCloud::validate`].
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<PointCloud, CloudError> {
    let header = parse_header(bytes, path)?;
    let header_error = |message: String| CloudError::Header { path: path.to_path_buf(), line: 0, message };
    let body_error = |message: String| CloudError::Body { path: path.to_path_buf(), message };
    let fields = &header.fields;

    let mut sinks = vec![Sink::Skip; fields.len()];
    let mut scalars = Vec::new();
    let position = |name: &str| fields.iter().position(|f| f.name == name && f.count == 1);
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        let at = position(name).ok_or_else(|| header_error(format!("FIELDS has no single-valued `{name}`")))?;
        sinks[at] = Sink::Position(axis);
    }
    let normal_at: Vec<Option<usize>> = ["normal_x", "normal_y", "normal_z"].iter().map(|n| position(n)).collect();
    let has_normals = normal_at.iter().all(Option::is_some);
    if has_normals {
        for (axis, at) in normal_at.iter().flatten().enumerate() {
            sinks[*at] = Sink::Normal(axis);
        }
    }
    let rgb_at = fields.iter().position(|f| (f.name == "rgb" || f.name == "rgba") && f.count == 1 && f.size == 4);
    if let Some(at) = rgb_at {
        sinks[at] = Sink::Rgb;
    }
    for (at, field) in fields.iter().enumerate() {
        if matches!(sinks[at], Sink::Skip) && field.name != "_" {
            sinks[at] = Sink::Scalar(scalars.len());
            for c in 0..field.count {
                let name = if field.count == 1 { field.name.clone() } else { format!("{}_{c}", field.name) };
                scalars.push(ScalarField::with_type(name, Vec::new(), field.scalar_type()));
            }
        }
    }

    let n = header.points;
    let body = &bytes[header.body_offset..];
    let record: usize = fields.iter().map(Field::bytes).sum();
    let values_per_point: usize = fields.iter().map(|f| f.count).sum();
    // Guard every allocation against what the file can actually hold.
    let min_bytes = match header.data {
        DataKind::Ascii => n.saturating_mul(2 * values_per_point),
        DataKind::Binary => n.saturating_mul(record),
        // LZF expands at most 264 bytes per 3-byte back-reference (88×).
        DataKind::BinaryCompressed => n.saturating_mul(record) / 88,
    };
    if min_bytes > body.len() + 1 {
        return Err(body_error(format!(
            "the header promises {n} points (at least {min_bytes} bytes) but only {} bytes follow",
            body.len()
        )));
    }

    let mut out = Columns::new(n, has_normals, rgb_at.is_some(), scalars);
    match header.data {
        DataKind::Ascii => {
            let text = std::str::from_utf8(body).map_err(|e| body_error(format!("ascii data is not text: {e}")))?;
            let mut lines = text.lines().filter(|l| !l.trim().is_empty());
            let mut values = vec![0.0; values_per_point];
            let mut rgb_bits = 0u32;
            for index in 0..n {
                let line = lines
                    .next()
                    .ok_or_else(|| body_error(format!("point {index}: file ends early ({n} points declared)")))?;
                let mut words = line.split_ascii_whitespace();
                let mut v = 0;
                for (at, field) in fields.iter().enumerate() {
                    for c in 0..field.count {
                        let word = words.next().ok_or_else(|| {
                            body_error(format!("point {index}, field `{}`: line has too few values", field.name))
                        })?;
                        let bad =
                            || body_error(format!("point {index}, field `{}`: `{word}` is not a number", field.name));
                        if matches!(sinks[at], Sink::Rgb) && c == 0 {
                            rgb_bits = if field.kind == b'F' {
                                word.parse::<f32>().map_err(|_| bad())?.to_bits()
                            } else {
                                word.parse::<u32>().map_err(|_| bad())?
                            };
                        }
                        values[v] = word.parse::<f64>().map_err(|_| bad())?;
                        v += 1;
                    }
                }
                out.push(fields, &sinks, &values, rgb_bits);
            }
        }
        DataKind::Binary => {
            let mut values = vec![0.0; values_per_point];
            for index in 0..n {
                let start = index * record;
                let bytes = body
                    .get(start..start + record)
                    .ok_or_else(|| body_error(format!("point {index}: file ends early ({n} points declared)")))?;
                let rgb_bits = decode_record(fields, &sinks, bytes, &mut values);
                out.push(fields, &sinks, &values, rgb_bits);
            }
        }
        DataKind::BinaryCompressed => {
            let word = |at: usize| -> Result<usize, CloudError> {
                body.get(at..at + 4)
                    .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
                    .ok_or_else(|| body_error("binary_compressed: missing size words".into()))
            };
            let (compressed_len, raw_len) = (word(0)?, word(4)?);
            let expected = n.saturating_mul(record);
            if raw_len != expected {
                return Err(body_error(format!(
                    "binary_compressed: uncompressed size {raw_len} differs from {n} points × {record} bytes"
                )));
            }
            let compressed = body.get(8..8 + compressed_len).ok_or_else(|| {
                body_error(format!(
                    "binary_compressed: {compressed_len} compressed bytes declared, {} present",
                    body.len() - 8
                ))
            })?;
            let raw = super::lzf::decompress(compressed, raw_len)
                .map_err(|e| body_error(format!("binary_compressed: {e}")))?;
            // Column-major to row-major: field f of point i starts at
            // offset_f · n + i · bytes_f.
            let mut offsets = Vec::with_capacity(fields.len());
            let mut offset = 0;
            for field in fields {
                offsets.push(offset);
                offset += field.bytes() * n;
            }
            let mut row = vec![0u8; record];
            let mut values = vec![0.0; values_per_point];
            for index in 0..n {
                let mut at = 0;
                for (field, &column) in fields.iter().zip(&offsets) {
                    let b = field.bytes();
                    row[at..at + b].copy_from_slice(&raw[column + index * b..column + (index + 1) * b]);
                    at += b;
                }
                let rgb_bits = decode_record(fields, &sinks, &row, &mut values);
                out.push(fields, &sinks, &values, rgb_bits);
            }
        }
    }
    Ok(out.finish())
}

/// Decodes one row-major record into `values`; returns the raw rgb bits.
fn decode_record(fields: &[Field], sinks: &[Sink], bytes: &[u8], values: &mut [f64]) -> u32 {
    let (mut at, mut v, mut rgb_bits) = (0, 0, 0);
    for (field, sink) in fields.iter().zip(sinks) {
        if matches!(sink, Sink::Rgb) {
            rgb_bits = u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
        }
        for _ in 0..field.count {
            values[v] = field.decode(&bytes[at..at + field.size]);
            at += field.size;
            v += 1;
        }
    }
    rgb_bits
}

/// The output under construction.
struct Columns {
    positions: Vec<Point3<f64>>,
    normals: Option<Vec<Vector3<f64>>>,
    colors: Option<Vec<[u8; 3]>>,
    scalars: Vec<ScalarField>,
}

impl Columns {
    fn new(n: usize, normals: bool, colors: bool, mut scalars: Vec<ScalarField>) -> Self {
        for s in &mut scalars {
            s.values.reserve_exact(n);
        }
        Self {
            positions: Vec::with_capacity(n),
            normals: normals.then(|| Vec::with_capacity(n)),
            colors: colors.then(|| Vec::with_capacity(n)),
            scalars,
        }
    }

    fn push(&mut self, fields: &[Field], sinks: &[Sink], values: &[f64], rgb_bits: u32) {
        let (mut p, mut normal) = ([0.0; 3], [0.0; 3]);
        let mut v = 0;
        for (field, sink) in fields.iter().zip(sinks) {
            match *sink {
                Sink::Position(axis) => p[axis] = values[v],
                Sink::Normal(axis) => normal[axis] = values[v],
                Sink::Scalar(_) | Sink::Rgb | Sink::Skip => {}
            }
            v += field.count;
        }
        if p.iter().all(|c| c.is_nan()) {
            return; // PCL's "no measurement" point.
        }
        self.positions.push(Point3::from(p));
        if let Some(normals) = &mut self.normals {
            normals.push(Vector3::from(normal));
        }
        if let Some(colors) = &mut self.colors {
            colors.push([(rgb_bits >> 16) as u8, (rgb_bits >> 8) as u8, rgb_bits as u8]);
        }
        let mut v = 0;
        for (field, sink) in fields.iter().zip(sinks) {
            if let Sink::Scalar(first) = *sink {
                for c in 0..field.count {
                    self.scalars[first + c].values.push(values[v + c]);
                }
            }
            v += field.count;
        }
    }

    fn finish(self) -> PointCloud {
        PointCloud {
            positions: self.positions,
            normals: self.normals,
            colors: self.colors,
            scalars: self.scalars,
            resolution_m: None,
        }
    }
}

/// Encodes `cloud` as PCD with `x y z`, normals, packed `rgb` and float
/// scalar fields — used by the tests to make fixtures in every encoding.
#[cfg(test)]
pub(crate) fn to_bytes(cloud: &PointCloud, data: DataKind) -> Vec<u8> {
    let n = cloud.len();
    let mut names = vec!["x".to_string(), "y".into(), "z".into()];
    if cloud.normals.is_some() {
        names.extend(["normal_x".to_string(), "normal_y".into(), "normal_z".into()]);
    }
    if cloud.colors.is_some() {
        names.push("rgb".into());
    }
    names.extend(cloud.scalars.iter().map(|s| s.name.clone()));
    let columns: Vec<Vec<[u8; 4]>> = (0..names.len())
        .map(|c| {
            (0..n)
                .map(|i| {
                    let p = cloud.positions[i];
                    let value = match c {
                        0..3 => p[c] as f32,
                        _ => {
                            let mut k = c - 3;
                            if let Some(normals) = &cloud.normals {
                                if k < 3 {
                                    return (normals[i][k] as f32).to_le_bytes();
                                }
                                k -= 3;
                            }
                            if let Some(colors) = &cloud.colors {
                                if k == 0 {
                                    let [r, g, b] = colors[i];
                                    let bits = (u32::from(r) << 16) | (u32::from(g) << 8) | u32::from(b);
                                    return bits.to_le_bytes();
                                }
                                k -= 1;
                            }
                            cloud.scalars[k].values[i] as f32
                        }
                    };
                    value.to_le_bytes()
                })
                .collect()
        })
        .collect();
    let kind = match data {
        DataKind::Ascii => "ascii",
        DataKind::Binary => "binary",
        DataKind::BinaryCompressed => "binary_compressed",
    };
    let f = names.len();
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {n}\n\
         HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {kind}\n",
        names.join(" "),
        vec!["4"; f].join(" "),
        vec!["F"; f].join(" "),
        vec!["1"; f].join(" "),
    )
    .into_bytes();
    match data {
        DataKind::Ascii => {
            for i in 0..n {
                let line: Vec<String> = columns.iter().map(|c| format!("{}", f32::from_le_bytes(c[i]))).collect();
                out.extend_from_slice(line.join(" ").as_bytes());
                out.push(b'\n');
            }
        }
        DataKind::Binary => {
            for i in 0..n {
                for c in &columns {
                    out.extend_from_slice(&c[i]);
                }
            }
        }
        DataKind::BinaryCompressed => {
            let raw: Vec<u8> = columns.iter().flatten().flatten().copied().collect();
            let packed = super::lzf::compress(&raw);
            out.extend_from_slice(&(packed.len() as u32).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            out.extend_from_slice(&packed);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::Rng;

    fn sample_cloud(n: usize) -> PointCloud {
        let mut rng = Rng(5);
        let positions = (0..n).map(|_| Point3::from(rng.gaussian_vector(2.0))).collect();
        let normals = (0..n).map(|_| rng.gaussian_vector(1.0).normalize()).collect();
        let colors = (0..n).map(|i| [(i * 7) as u8, (i * 13) as u8, (i * 29) as u8]).collect();
        PointCloud::new(positions)
            .with_normals(normals)
            .unwrap()
            .with_colors(colors)
            .unwrap()
            .with_scalar(ScalarField::new("curvature", (0..n).map(|i| i as f64 / 8.0).collect()))
            .unwrap()
    }

    #[test]
    fn ascii_binary_and_compressed_round_trips_agree_to_float_precision() {
        let cloud = sample_cloud(300);
        for data in [DataKind::Ascii, DataKind::Binary, DataKind::BinaryCompressed] {
            let back = from_bytes(&to_bytes(&cloud, data), Path::new("t.pcd")).unwrap();
            assert_eq!(back.len(), cloud.len(), "{data:?}");
            for (p, q) in cloud.positions.iter().zip(&back.positions) {
                assert!((p - q).norm() < 1e-5, "{data:?}");
            }
            for (m, n) in cloud.normals.as_ref().unwrap().iter().zip(back.normals.as_ref().unwrap()) {
                assert!((m - n).norm() < 1e-6);
            }
            assert_eq!(back.colors, cloud.colors, "{data:?}");
            assert_eq!(back.scalars[0].name, "curvature");
            assert_eq!(back.scalars[0].values, cloud.scalars[0].values);
        }
    }

    #[test]
    fn the_real_pcl_bunny_scan_reads_with_its_normals() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/pcl-bunny-scans/bun0.pcd");
        assert!(path.exists(), "missing test data {} (the shared data folder beside the repository)", path.display());
        let cloud = read(&path).unwrap();
        assert_eq!(cloud.len(), 397);
        let normals = cloud.normals.as_ref().expect("bun0.pcd has normals");
        assert!(normals.iter().all(|n| (n.norm() - 1.0).abs() < 1e-3));
        assert_eq!(cloud.scalars.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), vec!["curvature"]);
        assert!((cloud.positions[0] - Point3::new(0.0054215998, 0.11349, 0.040748999)).norm() < 1e-7);
        let bounds = cloud.bounds().unwrap();
        assert!(bounds.diagonal_m() > 0.1 && bounds.diagonal_m() < 0.3, "a bunny is about 15 cm");
    }

    #[test]
    fn organized_clouds_drop_nan_points_but_partial_nans_are_errors() {
        let text = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 2\nPOINTS 4\nDATA ascii\n\
                    1 2 3\nnan nan nan\n4 5 6\nnan nan nan\n";
        let cloud = from_bytes(text.as_bytes(), Path::new("org.pcd")).unwrap();
        assert_eq!(cloud.positions, vec![Point3::new(1.0, 2.0, 3.0), Point3::new(4.0, 5.0, 6.0)]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("partial.pcd");
        std::fs::write(&path, text.replace("4 5 6", "4 nan 6")).unwrap();
        let message = read(&path).unwrap_err().to_string();
        assert!(message.contains("partial.pcd") && message.contains("point 1") && message.contains(" y "), "{message}");
    }

    #[test]
    fn integer_fields_counts_and_padding_are_decoded() {
        let mut bytes =
            b"VERSION 0.7\nFIELDS x y z label _ hist\nSIZE 8 8 8 2 1 1\nTYPE F F F U I U\nCOUNT 1 1 1 1 3 2\n\
                          WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary\n"
                .to_vec();
        for c in [1.0f64, -2.0, 3.5] {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
        bytes.extend_from_slice(&40000u16.to_le_bytes());
        bytes.extend_from_slice(&[0, 0, 0, 7, 9]);
        let cloud = from_bytes(&bytes, Path::new("i.pcd")).unwrap();
        assert_eq!(cloud.positions, vec![Point3::new(1.0, -2.0, 3.5)]);
        let names: Vec<_> = cloud.scalars.iter().map(|s| (s.name.as_str(), s.values[0])).collect();
        assert_eq!(names, vec![("label", 40000.0), ("hist_0", 7.0), ("hist_1", 9.0)]);
    }

    #[test]
    fn corrupt_headers_and_bodies_are_errors_naming_the_file() {
        let good = to_bytes(&sample_cloud(20), DataKind::Binary);
        let text = String::from_utf8_lossy(&good[..good.iter().position(|&b| b == b'\n').unwrap()]).to_string();
        assert!(text.starts_with('#'));
        let cases: [(&[u8], &str); 6] = [
            (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n0 0 0\n", "SIZE has 2"),
            (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nPOINTS 1\nDATA ascii\n0 0 0\n", "TYPE `Q`"),
            (b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n0 0\n", "`z`"),
            (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA lz4\n", "DATA `lz4`"),
            (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nPOINTS 2\nDATA ascii\n", "differs"),
            (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1000000000000\nDATA binary\n\0\0", "promises"),
        ];
        for (bytes, expected) in cases {
            let message = from_bytes(bytes, Path::new("bad.pcd")).unwrap_err().to_string();
            assert!(message.contains("bad.pcd") && message.contains(expected), "{message}");
        }
        for data in [DataKind::Ascii, DataKind::Binary, DataKind::BinaryCompressed] {
            let bytes = to_bytes(&sample_cloud(20), data);
            // Cut into the last record (a whole line for ascii, where a cut
            // inside a number still leaves a number).
            let cut = if data == DataKind::Ascii { 40 } else { 5 };
            let message = from_bytes(&bytes[..bytes.len() - cut], Path::new("cut.pcd")).unwrap_err().to_string();
            assert!(message.contains("cut.pcd"), "{message}");
        }
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = Rng(99);
        let valid: Vec<Vec<u8>> = [DataKind::Ascii, DataKind::Binary, DataKind::BinaryCompressed]
            .iter()
            .map(|&d| to_bytes(&sample_cloud(30), d))
            .collect();
        for round in 0..3000 {
            let mut bytes = if round % 4 < 3 {
                valid[round % 4].clone()
            } else {
                (0..rng.next_u64() % 300).map(|_| rng.next_u64() as u8).collect()
            };
            for _ in 0..1 + rng.next_u64() % 6 {
                if !bytes.is_empty() {
                    let at = (rng.next_u64() as usize) % bytes.len();
                    bytes[at] = rng.next_u64() as u8;
                }
            }
            let cut = (rng.next_u64() as usize) % (bytes.len() + 1);
            let _ = from_bytes(&bytes[..cut], Path::new("fuzz.pcd"));
        }
    }
}
