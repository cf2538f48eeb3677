//! LAS and LAZ reading through the `las` crate (ASPRS LAS 1.0–1.4; LAZ via
//! its `laz` feature).
//!
//! Positions are the file's coordinates (scale and offset applied) as f64,
//! in whatever projected frame the file uses (the drone survey in
//! `shared/data` is UTM 15N); no reprojection happens here.
//!
//! Colours: LAS stores 16-bit RGB, but many writers put 8-bit values in
//! those fields. When every channel of every point is ≤ 255 the values are
//! taken as they are, otherwise they are scaled down (`v >> 8`), the
//! heuristic PDAL and CloudCompare use as well.
//!
//! `intensity` (int) and `classification` (uchar) are kept as scalar fields.
//!
//! Points are decoded in batches so a header that lies about the point count
//! cannot make us reserve more than one batch beyond what the file holds.

use std::path::Path;

use nalgebra::Point3;

use super::{CloudError, PointCloud, ScalarField, ScalarType};

/// Points decoded per batch.
const BATCH_POINTS: u64 = 1 << 18;

/// Reads and validates a LAS or LAZ file.
pub fn read(path: &Path) -> Result<PointCloud, CloudError> {
    read_limited(path, u64::MAX)
}

/// Reads at most `max_points` points of a LAS or LAZ file (the first ones,
/// in file order) and validates them.
pub fn read_limited(path: &Path, max_points: u64) -> Result<PointCloud, CloudError> {
    let las_error = |source: ::las::Error| CloudError::Las { path: path.to_path_buf(), source: Box::new(source) };
    let mut reader = ::las::Reader::from_path(path).map_err(las_error)?;
    let declared = reader.header().number_of_points().min(max_points);
    let has_color = reader.header().point_format().has_color;

    let mut positions = Vec::new();
    let mut rgb16: Vec<[u16; 3]> = Vec::new();
    let mut intensity = Vec::new();
    let mut classification = Vec::new();
    let mut batch = ::las::PointDataBuilder::new().for_header(reader.header()).build();
    let mut read_so_far = 0u64;
    while read_so_far < declared {
        let want = BATCH_POINTS.min(declared - read_so_far);
        let got = reader.fill_points(want, &mut batch).map_err(las_error)?;
        if got == 0 {
            return Err(CloudError::Body {
                path: path.to_path_buf(),
                message: format!("the header declares {declared} points but the data ends after {read_so_far}"),
            });
        }
        read_so_far += got;
        positions.extend(batch.x().zip(batch.y()).zip(batch.z()).map(|((x, y), z)| Point3::new(x, y, z)));
        intensity.extend(batch.intensity().map(f64::from));
        classification.extend(batch.classification().map(f64::from));
        if has_color && let Some(colors) = batch.rgb() {
            rgb16.extend(colors.map(|(r, g, b)| [r, g, b]));
        }
    }

    let eight_bit = rgb16.iter().all(|c| c.iter().all(|&v| v <= 255));
    let colors = (has_color && rgb16.len() == positions.len()).then(|| {
        rgb16
            .iter()
            .map(|c| if eight_bit { c.map(|v| v as u8) } else { c.map(|v| (v >> 8) as u8) })
            .collect::<Vec<[u8; 3]>>()
    });
    let cloud = PointCloud {
        positions,
        normals: None,
        colors,
        scalars: vec![
            ScalarField::with_type("intensity", intensity, ScalarType::Int),
            ScalarField::with_type("classification", classification, ScalarType::UChar),
        ],
        resolution_m: None,
    };
    cloud.validate(&path.display().to_string())?;
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_an_error_naming_it() {
        let message = read(Path::new("/nonexistent/survey.laz")).unwrap_err().to_string();
        assert!(message.contains("survey.laz"), "{message}");
    }

    #[test]
    fn a_truncated_or_corrupt_las_file_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.las");
        std::fs::write(&path, b"LASF\x01\x02garbage").unwrap();
        assert!(read(&path).unwrap_err().to_string().contains("bad.las"));
        std::fs::write(&path, b"not a las file at all").unwrap();
        assert!(read(&path).is_err());
    }

    #[test]
    fn the_first_points_of_the_real_drone_survey_read_in_utm_with_colours() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/drone-brighton-beach/model.laz");
        assert!(path.exists(), "missing test data {} (the shared data folder beside the repository)", path.display());
        let header_points = ::las::Reader::from_path(&path).unwrap().header().number_of_points();
        assert_eq!(header_points, 940_393);
        let cloud = read_limited(&path, 20_000).unwrap();
        assert_eq!(cloud.len(), 20_000);
        let colors = cloud.colors.as_ref().expect("point format 3 has RGB");
        assert!(colors.iter().any(|c| c != &[0, 0, 0]));
        let c = cloud.centroid().unwrap();
        // UTM zone 15N eastings are 166 km–834 km; northings in the northern hemisphere.
        assert!(c.x > 166_000.0 && c.x < 834_000.0 && c.y > 1_000_000.0, "{c}");
    }
}
