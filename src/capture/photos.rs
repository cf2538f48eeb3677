//! Geotagged photos from another drone's flight (a DJI survey, say) as a
//! capture dataset: each JPEG's EXIF GPS position and its camera attitude
//! from DJI's XMP (`drone-dji:GimbalYawDegree`, `GimbalPitchDegree`,
//! `GimbalRollDegree`, the gimbal's absolute angles) become a pose prior in
//! a nerfstudio `transforms.json` about the first photo's position, so
//! `twinspect refine` and `reconstruct` take them like our own captures.
//!
//! The focal length comes from EXIF `FocalLengthIn35mmFilm` unless given,
//! read as OpenSfM reads it: the equivalent on a 36 mm wide frame, scaled
//! to the image's longer side. (On the diagonal instead, a 16:9 photo's
//! focal length comes out 9 % short of the 4:3 sensor's, and DJI writes
//! the same equivalent in both modes.) It is a nominal value. Photos
//! without a GPS position or attitude are skipped with their reason; when
//! none is usable the import fails naming the folder. Images are copied
//! into `images/` so the dataset stands on its own.

use std::path::{Path, PathBuf};

use little_exif::exif_tag::ExifTag;
use little_exif::filetype::FileExtension;
use little_exif::metadata::Metadata;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::json;

use crate::geo::{Geodetic, LocalFrame, world_from_camera_rotation};
use crate::reconstruct::input::opengl_camera_to_world;

/// What one photo says about where it was taken.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotoPose {
    /// The file's name.
    pub file_name: String,
    /// EXIF GPS position (altitude above mean sea level).
    pub geodetic: Geodetic,
    /// Camera heading, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Camera elevation, degrees (−90 looks straight down).
    pub pitch_deg: f64,
    /// Camera roll about its optical axis, degrees.
    pub roll_deg: f64,
    /// Image size, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// EXIF `FocalLengthIn35mmFilm`, millimetres, when present.
    pub focal_35mm: Option<f64>,
    /// EXIF `Make` and `Model`.
    pub camera: String,
}

/// Why photos could not be imported.
#[derive(Debug, thiserror::Error)]
pub enum PhotoError {
    /// The folder could not be listed or a file read or written.
    #[error("{path}: {message}")]
    File {
        /// The path.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// No photo had what a pose needs.
    #[error("{dir}: no usable photo among {count} JPEG(s): {reasons}")]
    NoUsablePhoto {
        /// The folder.
        dir: PathBuf,
        /// JPEGs found.
        count: usize,
        /// The first reasons, one per photo.
        reasons: String,
    },
    /// The focal length cannot be known.
    #[error("{path}: no EXIF FocalLengthIn35mmFilm to derive the focal length from: give it with --focal-px (pixels)")]
    NoFocalLength {
        /// The first usable photo.
        path: PathBuf,
    },
    /// The output folder is not new or empty.
    #[error("{path} exists and is not empty: choose a new folder")]
    OutNotEmpty {
        /// The folder.
        path: PathBuf,
    },
}

/// The pose a photo's metadata gives, or why it gives none.
pub fn read_photo(path: &Path) -> Result<PhotoPose, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    let (width_px, height_px) = jpeg_size(&bytes)?;
    // Third-party EXIF is untrusted input: a decoder panic is a bad file, not a crash.
    let metadata = match std::panic::catch_unwind(|| Metadata::new_from_vec(&bytes, FileExtension::JPEG)) {
        Ok(Ok(m)) => m,
        Ok(Err(e)) => return Err(format!("no readable EXIF ({e})")),
        Err(_) => return Err("the EXIF block cannot be decoded".into()),
    };
    let rationals = |tag: ExifTag| -> Option<Vec<f64>> {
        match metadata.get_tag(&tag).next()? {
            ExifTag::GPSLatitude(v) | ExifTag::GPSLongitude(v) | ExifTag::GPSAltitude(v) => Some(
                v.iter()
                    .filter(|r| r.denominator != 0)
                    .map(|r| f64::from(r.nominator) / f64::from(r.denominator))
                    .collect(),
            ),
            _ => None,
        }
    };
    let text = |tag: ExifTag| -> Option<String> {
        match metadata.get_tag(&tag).next()? {
            ExifTag::GPSLatitudeRef(s) | ExifTag::GPSLongitudeRef(s) | ExifTag::Make(s) | ExifTag::Model(s) => {
                Some(s.trim_end_matches('\0').trim().to_string())
            }
            _ => None,
        }
    };
    let dms = |values: Option<Vec<f64>>, name: &str| -> Result<f64, String> {
        match values.as_deref() {
            Some([d, m, s]) => Ok(d + m / 60.0 + s / 3600.0),
            _ => Err(format!("no EXIF {name} (degrees, minutes, seconds)")),
        }
    };
    let mut lat_deg = dms(rationals(ExifTag::GPSLatitude(Vec::new())), "GPSLatitude")?;
    let mut lon_deg = dms(rationals(ExifTag::GPSLongitude(Vec::new())), "GPSLongitude")?;
    if text(ExifTag::GPSLatitudeRef(String::new())).as_deref() == Some("S") {
        lat_deg = -lat_deg;
    }
    if text(ExifTag::GPSLongitudeRef(String::new())).as_deref() == Some("W") {
        lon_deg = -lon_deg;
    }
    let below_sea_level = matches!(
        metadata.get_tag(&ExifTag::GPSAltitudeRef(Vec::new())).next(),
        Some(ExifTag::GPSAltitudeRef(v)) if v.first() == Some(&1)
    );
    let alt_m = match rationals(ExifTag::GPSAltitude(Vec::new())).as_deref() {
        Some([a]) => {
            if below_sea_level {
                -a
            } else {
                *a
            }
        }
        _ => return Err("no EXIF GPSAltitude".into()),
    };
    if !(lat_deg.abs() <= 90.0 && lon_deg.abs() <= 180.0 && alt_m.is_finite()) {
        return Err(format!("EXIF GPS position {lat_deg}, {lon_deg}, {alt_m} m is out of range"));
    }
    let focal_35mm = match metadata.get_tag(&ExifTag::FocalLengthIn35mmFormat(Vec::new())).next() {
        Some(ExifTag::FocalLengthIn35mmFormat(v)) => v.first().map(|&f| f64::from(f)).filter(|f| *f > 0.0),
        _ => None,
    };
    let xmp = xmp_packet(&bytes);
    let angle = |name: &str| -> Result<f64, String> {
        xmp.as_deref()
            .and_then(|x| xmp_number(x, name))
            .ok_or_else(|| format!("no camera attitude: XMP drone-dji:{name} missing"))
    };
    let (yaw_deg, pitch_deg) = (angle("GimbalYawDegree")?, angle("GimbalPitchDegree")?);
    let roll_deg = angle("GimbalRollDegree").unwrap_or(0.0);
    let camera = [text(ExifTag::Make(String::new())), text(ExifTag::Model(String::new()))]
        .into_iter()
        .flatten()
        .collect::<Vec<_>>()
        .join(" ");
    Ok(PhotoPose {
        file_name: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        geodetic: Geodetic { lat_deg, lon_deg, alt_amsl_m: alt_m },
        yaw_deg,
        pitch_deg,
        roll_deg,
        width_px,
        height_px,
        focal_35mm,
        camera,
    })
}

/// The pixel size from the JPEG's frame header (the `image` crate reads the
/// markers, fill bytes and standalone markers included, without decoding
/// the image).
fn jpeg_size(bytes: &[u8]) -> Result<(u32, u32), String> {
    let reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), image::ImageFormat::Jpeg);
    match reader.into_dimensions() {
        Ok((width, height)) if width > 0 && height > 0 => Ok((width, height)),
        Ok(_) => Err("JPEG of size 0".into()),
        Err(e) => Err(format!("not a readable JPEG ({e})")),
    }
}

/// The XMP packet's text, if the file has one.
fn xmp_packet(bytes: &[u8]) -> Option<String> {
    let start = find(bytes, b"<x:xmpmeta")?;
    let end = find(&bytes[start..], b"</x:xmpmeta>")? + start;
    String::from_utf8(bytes[start..end].to_vec()).ok()
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

/// The number in `drone-dji:NAME="…"` (attribute form, as DJI writes it)
/// or `<drone-dji:NAME>…</…>` (element form).
fn xmp_number(xmp: &str, name: &str) -> Option<f64> {
    let attribute = format!("drone-dji:{name}=\"");
    if let Some(at) = xmp.find(&attribute) {
        let rest = &xmp[at + attribute.len()..];
        return rest[..rest.find('"')?].trim().parse().ok().filter(|v: &f64| v.is_finite());
    }
    let element = format!("<drone-dji:{name}>");
    let at = xmp.find(&element)?;
    let rest = &xmp[at + element.len()..];
    rest[..rest.find('<')?].trim().parse().ok().filter(|v: &f64| v.is_finite())
}

/// The camera-from-world pose (OpenCV axes, local ENU) of a photo.
pub fn camera_from_world(photo: &PhotoPose, frame: &LocalFrame) -> Isometry3<f64> {
    let centre = frame.enu_from_geodetic(&photo.geodetic);
    let no_roll = world_from_camera_rotation(photo.yaw_deg, photo.pitch_deg);
    // Roll turns the image about the optical axis (clockwise seen from behind).
    let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), photo.roll_deg.to_radians());
    let world_from_camera = UnitQuaternion::from_rotation_matrix(&(no_roll * roll));
    Isometry3::from_parts(Translation3::from(centre), world_from_camera).inverse()
}

/// The focal length in pixels of a 35 mm equivalent on a `width` × `height`
/// image: the equivalent frame's 36 mm onto the longer side.
pub fn focal_px_of_35mm(focal_35mm: f64, width_px: u32, height_px: u32) -> f64 {
    focal_35mm / 36.0 * f64::from(width_px.max(height_px))
}

/// What [`import`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    /// Photos in the dataset.
    pub frames: usize,
    /// Photos left out, with their reasons.
    pub skipped: Vec<(String, String)>,
    /// The focal length written, pixels.
    pub focal_px: f64,
    /// The local frame's origin (the first photo's position).
    pub origin: Geodetic,
}

/// Imports the JPEGs in `photos_dir` into a new dataset folder `out`
/// (`images/` and `transforms.json`); `focal_px` overrides the EXIF-derived
/// focal length. Photos of another size than the first are skipped. All or
/// nothing: the dataset is built in a hidden folder beside `out` and renamed
/// into place once complete, so a failure part-way (a photo that cannot be
/// copied, a full disk) leaves no half dataset behind.
pub fn import(photos_dir: &Path, out: &Path, focal_px: Option<f64>) -> Result<Imported, PhotoError> {
    import_with(photos_dir, out, focal_px, |from, to| std::fs::copy(from, to).map(|_| ()))
}

/// [`import`] with the file copy given (the tests make it fail part-way).
fn import_with(
    photos_dir: &Path,
    out: &Path,
    focal_px: Option<f64>,
    copy: impl Fn(&Path, &Path) -> std::io::Result<()>,
) -> Result<Imported, PhotoError> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(photos_dir)
        .map_err(|e| file_error(photos_dir, e))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg")))
        .collect();
    paths.sort();
    let mut photos = Vec::new();
    let mut skipped = Vec::new();
    for path in &paths {
        match read_photo(path) {
            Ok(photo) => photos.push((path.clone(), photo)),
            Err(reason) => {
                tracing::warn!("skipping {}: {reason}", path.display());
                skipped.push((path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), reason));
            }
        }
    }
    if let Some((_, first)) = photos.first().cloned() {
        photos.retain(|(path, p)| {
            let same = (p.width_px, p.height_px) == (first.width_px, first.height_px);
            if !same {
                skipped.push((
                    p.file_name.clone(),
                    format!(
                        "{} × {} px, not the {} × {} of the first photo",
                        p.width_px, p.height_px, first.width_px, first.height_px
                    ),
                ));
                tracing::warn!("skipping {}: another image size", path.display());
            }
            same
        });
    }
    let Some((first_path, first)) = photos.first().cloned() else {
        let reasons: Vec<String> = skipped.iter().take(3).map(|(name, reason)| format!("{name}: {reason}")).collect();
        return Err(PhotoError::NoUsablePhoto {
            dir: photos_dir.to_path_buf(),
            count: paths.len(),
            reasons: reasons.join("; "),
        });
    };
    let focal_px = match (focal_px, first.focal_35mm) {
        (Some(f), _) => f,
        (None, Some(f35)) => focal_px_of_35mm(f35, first.width_px, first.height_px),
        (None, None) => return Err(PhotoError::NoFocalLength { path: first_path }),
    };
    if out.exists() && std::fs::read_dir(out).map_err(|e| file_error(out, e))?.next().is_some() {
        return Err(PhotoError::OutNotEmpty { path: out.to_path_buf() });
    }
    let staging = staging_dir(out).map_err(|e| file_error(out, e))?;
    let written = write_dataset(&staging, &photos, &first, focal_px, &copy)
        .and_then(|()| std::fs::rename(&staging, out).map_err(|e| file_error(out, e)));
    if let Err(e) = written {
        // Best effort: the error that matters is the one returned.
        let _ = std::fs::remove_dir_all(&staging);
        return Err(e);
    }
    Ok(Imported { frames: photos.len(), skipped, focal_px, origin: first.geodetic })
}

fn file_error(path: &Path, e: std::io::Error) -> PhotoError {
    PhotoError::File { path: path.to_path_buf(), message: e.to_string() }
}

/// A new, empty hidden folder beside `out` (its parent created if missing).
fn staging_dir(out: &Path) -> std::io::Result<PathBuf> {
    let name = out.file_name().ok_or_else(|| std::io::Error::other("the output folder has no name"))?;
    let staging = out.with_file_name(format!(".{}.importing-{}", name.to_string_lossy(), std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging)?;
    }
    std::fs::create_dir_all(&staging)?;
    Ok(staging)
}

/// Writes `images/` and `transforms.json` into `dir`.
fn write_dataset(
    dir: &Path,
    photos: &[(PathBuf, PhotoPose)],
    first: &PhotoPose,
    focal_px: f64,
    copy: &impl Fn(&Path, &Path) -> std::io::Result<()>,
) -> Result<(), PhotoError> {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).map_err(|e| file_error(&images, e))?;
    let frame = LocalFrame::new(first.geodetic);
    let mut frames = Vec::new();
    for (path, photo) in photos {
        let target = images.join(&photo.file_name);
        copy(path, &target).map_err(|e| file_error(path, e))?;
        let geodetic = photo.geodetic;
        frames.push(json!({
            "file_path": format!("images/{}", photo.file_name),
            "transform_matrix": opengl_camera_to_world(&camera_from_world(photo, &frame)),
            "geodetic": {"lat_deg": geodetic.lat_deg, "lon_deg": geodetic.lon_deg, "alt_amsl_m": geodetic.alt_amsl_m},
            "camera_attitude_deg": {"yaw": photo.yaw_deg, "pitch": photo.pitch_deg, "roll": photo.roll_deg},
        }));
    }
    let transforms = json!({
        "camera_model": "OPENCV",
        "fl_x": focal_px,
        "fl_y": focal_px,
        "cx": f64::from(first.width_px) / 2.0,
        "cy": f64::from(first.height_px) / 2.0,
        "w": first.width_px,
        "h": first.height_px,
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "camera": first.camera,
        "world_origin": {"lat_deg": first.geodetic.lat_deg, "lon_deg": first.geodetic.lon_deg, "alt_amsl_m": first.geodetic.alt_amsl_m},
        "frames": frames,
    });
    let mut text = serde_json::to_vec_pretty(&transforms).unwrap_or_default();
    text.push(b'\n');
    let transforms_path = dir.join("transforms.json");
    crate::fs_atomic::write(&transforms_path, &text)
        .map_err(|e| PhotoError::File { path: transforms_path.clone(), message: e.to_string() })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dji_xmp_angles_are_read_in_attribute_and_element_form() {
        let xmp = r#"<x:xmpmeta><rdf:Description drone-dji:GimbalYawDegree="+45.00" drone-dji:GimbalPitchDegree="-89.90">
            <drone-dji:GimbalRollDegree>-1.5</drone-dji:GimbalRollDegree></rdf:Description></x:xmpmeta>"#;
        assert_eq!(xmp_number(xmp, "GimbalYawDegree"), Some(45.0));
        assert_eq!(xmp_number(xmp, "GimbalPitchDegree"), Some(-89.9));
        assert_eq!(xmp_number(xmp, "GimbalRollDegree"), Some(-1.5));
        assert_eq!(xmp_number(xmp, "FlightYawDegree"), None);
    }

    #[test]
    fn a_nadir_photo_looks_down_with_the_top_of_the_image_along_its_heading() {
        let origin = Geodetic { lat_deg: 10.0, lon_deg: 20.0, alt_amsl_m: 100.0 };
        let photo = PhotoPose {
            file_name: "a.jpg".into(),
            geodetic: Geodetic { alt_amsl_m: 140.0, ..origin },
            yaw_deg: 90.0,
            pitch_deg: -90.0,
            roll_deg: 0.0,
            width_px: 40,
            height_px: 30,
            focal_35mm: None,
            camera: String::new(),
        };
        let world_from_camera = camera_from_world(&photo, &LocalFrame::new(origin)).inverse();
        assert!((world_from_camera.translation.vector - Vector3::new(0.0, 0.0, 40.0)).norm() < 1e-6);
        let forward = world_from_camera.rotation * Vector3::z();
        let up_in_image = world_from_camera.rotation * -Vector3::y();
        assert!((forward - -Vector3::z()).norm() < 1e-9, "{forward}");
        assert!((up_in_image - Vector3::x()).norm() < 1e-9, "heading east: {up_in_image}");
    }

    #[test]
    fn a_35mm_equivalent_is_scaled_onto_the_longer_side() {
        // A DJI Phantom 3's camera (3.61 mm on a 6.5 mm wide sensor, "20 mm"),
        // 4:3 or 16:9 alike; portrait the same.
        assert!((focal_px_of_35mm(20.0, 4000, 3000) - 2222.2).abs() < 0.1);
        assert_eq!(focal_px_of_35mm(20.0, 4000, 2250), focal_px_of_35mm(20.0, 4000, 3000));
        assert_eq!(focal_px_of_35mm(20.0, 3000, 4000), focal_px_of_35mm(20.0, 4000, 3000));
    }

    #[test]
    fn a_copy_failing_part_way_leaves_no_dataset_and_no_staging_folder_behind() {
        let photos = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/drone-brighton-beach/images");
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("capture");
        let copied = std::cell::Cell::new(0);
        let error = import_with(&photos, &out, None, |from, to| {
            copied.set(copied.get() + 1);
            if copied.get() == 3 {
                Err(std::io::Error::other("disk full"))
            } else {
                std::fs::copy(from, to).map(|_| ())
            }
        })
        .unwrap_err();
        let message = error.to_string();
        assert!(message.contains("DJI_0020.JPG") && message.contains("disk full"), "{message}");
        assert!(!out.exists(), "no half dataset");
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "left behind: {left:?}");
        // Into an existing empty folder, the same import completes.
        std::fs::create_dir(&out).unwrap();
        let imported = import_with(&photos, &out, None, |_, to| std::fs::write(to, b"jpeg")).unwrap();
        assert_eq!(imported.frames, 18);
        assert!(out.join("transforms.json").is_file() && out.join("images/DJI_0035.JPG").is_file());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "only the dataset");
    }

    #[test]
    fn the_pixel_size_is_read_past_fill_bytes_before_a_marker() {
        let mut encoded = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut encoded)
            .encode(&[90u8; 24 * 16 * 3], 24, 16, image::ExtendedColorType::Rgb8)
            .unwrap();
        // ITU-T T.81 B.1.1.2: any number of 0xFF fill bytes may precede a marker.
        let mut filled = encoded[..2].to_vec();
        filled.extend_from_slice(&[0xFF; 5]);
        filled.extend_from_slice(&encoded[2..]);
        assert_eq!(jpeg_size(&encoded), Ok((24, 16)));
        assert_eq!(jpeg_size(&filled), Ok((24, 16)));
        assert!(jpeg_size(&encoded[..20]).unwrap_err().contains("not a readable JPEG"));
    }

    #[test]
    fn a_file_that_is_not_a_jpeg_or_has_no_gps_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let text = dir.path().join("notes.jpg");
        std::fs::write(&text, b"not an image").unwrap();
        assert!(read_photo(&text).unwrap_err().contains("not a readable JPEG"));
        // A valid JPEG without EXIF.
        let plain = dir.path().join("plain.jpg");
        let mut bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut bytes)
            .encode(&[128u8; 8 * 8 * 3], 8, 8, image::ExtendedColorType::Rgb8)
            .unwrap();
        std::fs::write(&plain, &bytes).unwrap();
        let reason = read_photo(&plain).unwrap_err();
        assert!(reason.contains("EXIF"), "{reason}");
        let error = import(dir.path(), &dir.path().join("out"), None).unwrap_err();
        let message = error.to_string();
        assert!(message.contains("no usable photo among 2") && message.contains("plain.jpg"), "{message}");
        assert!(!dir.path().join("out").exists(), "nothing written");
    }
}
