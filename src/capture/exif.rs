//! Geotagging of the capture dataset's JPEGs: the camera pose's position,
//! the exposure time (UTC) and the camera's identity written as EXIF, so
//! photogrammetry tools that read EXIF GPS (and people browsing the folder)
//! see where and when each frame was taken.
//!
//! Bytes in, bytes out: the dataset writer decides where the result goes
//! (it writes it atomically). The image data is never re-encoded; the JPEG's
//! APP1 EXIF segment is replaced by ours. The camera's own EXIF block, if it
//! had one, is dropped rather than decoded and merged: the dataset's pose is
//! the truth for position and time, and decoding arbitrary camera EXIF is
//! where an EXIF library is most fragile.
//!
//! Follows EXIF 2.32 / the GPS IFD 2.3: latitude and longitude as degrees,
//! minutes and seconds (seconds to 10⁻⁶″, about 0.03 mm on the ground),
//! altitude to the millimetre with its above/below sea-level reference, and
//! `DateTimeOriginal` in UTC (with `OffsetTimeOriginal` "+00:00" saying so).

use little_exif::exif_tag::ExifTag;
use little_exif::filetype::FileExtension;
use little_exif::metadata::Metadata;
use little_exif::rational::uR64;

/// What is written into one frame's EXIF.
#[derive(Debug, Clone, PartialEq)]
pub struct GeoTags {
    /// Latitude, degrees north (WGS84).
    pub lat_deg: f64,
    /// Longitude, degrees east (WGS84).
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_amsl_m: f64,
    /// Exposure time, microseconds since the Unix epoch (UTC).
    pub time_utc_us: u64,
    /// Camera maker (EXIF `Make`).
    pub make: String,
    /// Camera model (EXIF `Model`).
    pub model: String,
    /// Lens focal length, millimetres.
    pub focal_length_mm: f64,
    /// Image width, pixels (EXIF `PixelXDimension`).
    pub image_width: u32,
    /// Image height, pixels (EXIF `PixelYDimension`).
    pub image_height: u32,
}

/// Why a JPEG could not be geotagged.
#[derive(Debug, thiserror::Error)]
pub enum ExifError {
    /// The input does not start with the JPEG start-of-image marker.
    #[error("not a JPEG: expected the start-of-image marker FF D8, found {found}")]
    NotJpeg {
        /// The first bytes, in hex.
        found: String,
    },
    /// The JPEG's segment structure is broken (checked before the EXIF
    /// library walks it).
    #[error("malformed JPEG at byte {offset}: {reason}")]
    Malformed {
        /// Byte offset of the problem.
        offset: usize,
        /// What was expected there.
        reason: String,
    },
    /// A tag value cannot be represented.
    #[error("EXIF field {field} = {value} is out of range: expected {expected}")]
    OutOfRange {
        /// The `GeoTags` field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The accepted range.
        expected: &'static str,
    },
    /// The EXIF library failed to encode or insert the tags.
    #[error("cannot write the EXIF segment into the JPEG")]
    Write(#[source] std::io::Error),
}

/// Returns `jpeg` with its EXIF replaced by `tags` (GPS position and time,
/// `DateTimeOriginal` in UTC, make, model, focal length, image size).
pub fn geotag_jpeg(jpeg: &[u8], tags: &GeoTags) -> Result<Vec<u8>, ExifError> {
    check_jpeg_structure(jpeg)?;
    let metadata = metadata_for(tags)?;
    let mut out = jpeg.to_vec();
    metadata.write_to_vec(&mut out, FileExtension::JPEG).map_err(ExifError::Write)?;
    Ok(out)
}

/// The EXIF metadata for `tags`, after range checks.
fn metadata_for(tags: &GeoTags) -> Result<Metadata, ExifError> {
    let lat_deg = in_range("lat_deg", tags.lat_deg, -90.0, 90.0, "a finite latitude in [-90, 90] degrees")?;
    let lon_deg = in_range("lon_deg", tags.lon_deg, -180.0, 180.0, "a finite longitude in [-180, 180] degrees")?;
    // 4.29e6 m is the largest millimetre count a u32 rational holds.
    let alt_m = in_range("alt_amsl_m", tags.alt_amsl_m, -4.0e6, 4.0e6, "a finite altitude within ±4000 km")?;
    let focal_mm = in_range("focal_length_mm", tags.focal_length_mm, 0.0, 4.0e6, "a finite focal length ≥ 0 mm")?;

    let time = UtcTime::from_unix_us(tags.time_utc_us);
    let mut metadata = Metadata::new();
    metadata.set_tag(ExifTag::GPSVersionID(vec![2, 3, 0, 0]));
    metadata.set_tag(ExifTag::GPSLatitudeRef(if lat_deg < 0.0 { "S" } else { "N" }.to_string()));
    metadata.set_tag(ExifTag::GPSLatitude(degrees_minutes_seconds(lat_deg.abs())));
    metadata.set_tag(ExifTag::GPSLongitudeRef(if lon_deg < 0.0 { "W" } else { "E" }.to_string()));
    metadata.set_tag(ExifTag::GPSLongitude(degrees_minutes_seconds(lon_deg.abs())));
    metadata.set_tag(ExifTag::GPSAltitudeRef(vec![u8::from(alt_m < 0.0)]));
    metadata.set_tag(ExifTag::GPSAltitude(vec![thousandths(alt_m.abs())]));
    metadata.set_tag(ExifTag::GPSTimeStamp(vec![
        whole(time.hour),
        whole(time.minute),
        uR64 { nominator: time.second * 1000 + time.microsecond / 1000, denominator: 1000 },
    ]));
    metadata.set_tag(ExifTag::GPSDateStamp(format!("{:04}:{:02}:{:02}", time.year, time.month, time.day)));
    metadata.set_tag(ExifTag::GPSMapDatum("WGS-84".to_string()));
    metadata.set_tag(ExifTag::Make(tags.make.clone()));
    metadata.set_tag(ExifTag::Model(tags.model.clone()));
    metadata.set_tag(ExifTag::DateTimeOriginal(time.exif_date_time()));
    metadata.set_tag(ExifTag::SubSecTimeOriginal(format!("{:06}", time.microsecond)));
    metadata.set_tag(ExifTag::OffsetTimeOriginal("+00:00".to_string()));
    metadata.set_tag(ExifTag::FocalLength(vec![thousandths(focal_mm)]));
    metadata.set_tag(ExifTag::ExifImageWidth(vec![tags.image_width]));
    metadata.set_tag(ExifTag::ExifImageHeight(vec![tags.image_height]));
    Ok(metadata)
}

fn in_range(field: &'static str, value: f64, min: f64, max: f64, expected: &'static str) -> Result<f64, ExifError> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(value)
    } else {
        Err(ExifError::OutOfRange { field, value, expected })
    }
}

fn whole(value: u32) -> uR64 {
    uR64 { nominator: value, denominator: 1 }
}

/// A non-negative value below 4.29e6 as a rational in thousandths.
fn thousandths(value: f64) -> uR64 {
    // In range by the caller's check, so the cast neither saturates nor wraps.
    uR64 { nominator: (value * 1000.0).round() as u32, denominator: 1000 }
}

/// Micro-arcseconds per degree.
const MICRO_ARCSEC_PER_DEG: u64 = 3_600_000_000;

/// Degrees (0..=180) as EXIF degrees, minutes and seconds rationals, the
/// seconds in millionths. Rounding is done once on the total, so 59.9999996″
/// carries into the minutes instead of being written as 60″.
fn degrees_minutes_seconds(deg: f64) -> Vec<uR64> {
    let total = (deg * MICRO_ARCSEC_PER_DEG as f64).round() as u64;
    let degrees = total / MICRO_ARCSEC_PER_DEG;
    let minutes = (total % MICRO_ARCSEC_PER_DEG) / 60_000_000;
    let micro_seconds = total % 60_000_000;
    // All three fit in u32: degrees ≤ 180, minutes < 60, micro_seconds < 6e7.
    vec![whole(degrees as u32), whole(minutes as u32), uR64 { nominator: micro_seconds as u32, denominator: 1_000_000 }]
}

/// A UTC civil time, from Unix microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct UtcTime {
    year: i64,
    month: u32,
    day: u32,
    hour: u32,
    minute: u32,
    second: u32,
    microsecond: u32,
}

impl UtcTime {
    fn from_unix_us(time_utc_us: u64) -> Self {
        let seconds = time_utc_us / 1_000_000;
        let days = (seconds / 86_400) as i64;
        let of_day = (seconds % 86_400) as u32;
        let (year, month, day) = civil_from_days(days);
        UtcTime {
            year,
            month,
            day,
            hour: of_day / 3600,
            minute: of_day % 3600 / 60,
            second: of_day % 60,
            microsecond: (time_utc_us % 1_000_000) as u32,
        }
    }

    /// "YYYY:MM:DD HH:MM:SS", EXIF's DateTime format.
    fn exif_date_time(&self) -> String {
        format!(
            "{:04}:{:02}:{:02} {:02}:{:02}:{:02}",
            self.year, self.month, self.day, self.hour, self.minute, self.second
        )
    }
}

/// Proleptic Gregorian (year, month, day) of a day count since 1970-01-01
/// (Howard Hinnant's `civil_from_days`: eras of 400 years starting in March,
/// so the leap day is the last day of the shifted year).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let day_of_era = z.rem_euclid(146_097);
    let year_of_era = (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let shifted_month = (5 * day_of_year + 2) / 153;
    let day = (day_of_year - (153 * shifted_month + 2) / 5 + 1) as u32;
    let month = if shifted_month < 10 { shifted_month + 3 } else { shifted_month - 9 } as u32;
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// Walks the JPEG's marker segments (as the EXIF library will) and rejects
/// structures it would trip over: a missing SOI, a segment length below 2 or
/// past the end of the data. Data that ends without EOI is accepted, as
/// cameras that stop mid-file are common and the library accepts them too.
fn check_jpeg_structure(jpeg: &[u8]) -> Result<(), ExifError> {
    if !jpeg.starts_with(&[0xFF, 0xD8]) {
        let found = jpeg.iter().take(4).map(|b| format!("{b:02X}")).collect::<Vec<_>>().join(" ");
        return Err(ExifError::NotJpeg { found: if found.is_empty() { "no bytes".to_string() } else { found } });
    }
    let malformed = |offset: usize, reason: &str| ExifError::Malformed { offset, reason: reason.to_string() };
    let mut at = 2;
    while at < jpeg.len() {
        if jpeg[at] != 0xFF {
            return Err(malformed(at, "expected a marker (FF xx)"));
        }
        // Fill bytes: any number of FF before the marker code.
        while at + 1 < jpeg.len() && jpeg[at + 1] == 0xFF {
            at += 1;
        }
        let Some(&marker) = jpeg.get(at + 1) else { return Ok(()) };
        at += 2;
        match marker {
            0xD9 => return Ok(()),
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        let Some(length_bytes) = jpeg.get(at..at + 2) else {
            return Err(malformed(at, "expected a two-byte segment length"));
        };
        let length = usize::from(u16::from_be_bytes([length_bytes[0], length_bytes[1]]));
        if length < 2 || at + length > jpeg.len() {
            return Err(malformed(at, &format!("segment length {length} (expected 2 up to the end of the data)")));
        }
        at += length;
        if marker == 0xDA {
            // Entropy-coded data: up to the next FF that is not a stuffed
            // zero or a restart marker.
            loop {
                match (jpeg.get(at).copied(), jpeg.get(at + 1).copied()) {
                    (None, _) | (Some(0xFF), None) => return Ok(()),
                    (Some(0xFF), Some(0x00 | 0xD0..=0xD7)) => at += 2,
                    (Some(0xFF), Some(_)) => break,
                    (Some(_), _) => at += 1,
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A complete 8×8 grey baseline JPEG (JFIF, one component, one block
    /// whose DC difference and AC coefficients are all zero), built by hand so
    /// the tests never depend on an image file being present.
    pub(crate) fn tiny_jpeg() -> Vec<u8> {
        let mut jpeg = vec![0xFF, 0xD8];
        // APP0 JFIF 1.01, no thumbnail.
        jpeg.extend([0xFF, 0xE0, 0x00, 0x10, b'J', b'F', b'I', b'F', 0, 1, 1, 0, 0, 1, 0, 1, 0, 0]);
        // One quantisation table of ones.
        jpeg.extend([0xFF, 0xDB, 0x00, 0x43, 0x00]);
        jpeg.extend([1u8; 64]);
        // Baseline frame: 8 bits, 8×8, one component, table 0.
        jpeg.extend([0xFF, 0xC0, 0x00, 0x0B, 8, 0, 8, 0, 8, 1, 1, 0x11, 0]);
        // DC and AC Huffman tables with one 1-bit code each: DC category 0
        // and AC end-of-block.
        for class in [0x00, 0x10] {
            jpeg.extend([0xFF, 0xC4, 0x00, 0x14, class, 1]);
            jpeg.extend([0u8; 15]);
            jpeg.push(0);
        }
        // Scan header, then the block "0" (DC 0) "0" (EOB), padded with ones.
        jpeg.extend([0xFF, 0xDA, 0x00, 0x08, 1, 1, 0x00, 0, 63, 0, 0x3F]);
        jpeg.extend([0xFF, 0xD9]);
        jpeg
    }

    fn tags() -> GeoTags {
        GeoTags {
            lat_deg: -50.8123456789,
            lon_deg: -0.1234567891,
            alt_amsl_m: 123.4567,
            // 2024-02-29 23:59:58.123456 UTC.
            time_utc_us: 1_709_251_198_123_456,
            make: "Twinspect".to_string(),
            model: "SimCam 1".to_string(),
            focal_length_mm: 8.8,
            image_width: 8,
            image_height: 8,
        }
    }

    fn rationals(tag: Option<&ExifTag>) -> Vec<f64> {
        match tag {
            Some(
                ExifTag::GPSLatitude(values)
                | ExifTag::GPSLongitude(values)
                | ExifTag::GPSAltitude(values)
                | ExifTag::GPSTimeStamp(values)
                | ExifTag::FocalLength(values),
            ) => values.iter().map(|r| f64::from(r.nominator) / f64::from(r.denominator)).collect(),
            other => panic!("expected a rational tag, got {other:?}"),
        }
    }

    fn string(tag: Option<&ExifTag>) -> String {
        match tag {
            Some(
                ExifTag::GPSLatitudeRef(s)
                | ExifTag::GPSLongitudeRef(s)
                | ExifTag::GPSDateStamp(s)
                | ExifTag::DateTimeOriginal(s)
                | ExifTag::SubSecTimeOriginal(s)
                | ExifTag::Make(s)
                | ExifTag::Model(s),
            ) => s.trim_end_matches('\0').to_string(),
            other => panic!("expected a string tag, got {other:?}"),
        }
    }

    fn dms_deg(values: &[f64]) -> f64 {
        values[0] + values[1] / 60.0 + values[2] / 3600.0
    }

    #[test]
    fn geotags_survive_a_round_trip_through_the_exif_reader() {
        let input = tags();
        let jpeg = geotag_jpeg(&tiny_jpeg(), &input).unwrap();
        let metadata = Metadata::new_from_vec(&jpeg, FileExtension::JPEG).unwrap();
        let get = |tag: ExifTag| metadata.get_tag(&tag).next();

        let lat = dms_deg(&rationals(get(ExifTag::GPSLatitude(vec![]))));
        let lon = dms_deg(&rationals(get(ExifTag::GPSLongitude(vec![]))));
        assert_eq!(string(get(ExifTag::GPSLatitudeRef(String::new()))), "S");
        assert_eq!(string(get(ExifTag::GPSLongitudeRef(String::new()))), "W");
        assert!((-lat - input.lat_deg).abs() < 1e-7, "{lat}");
        assert!((-lon - input.lon_deg).abs() < 1e-7, "{lon}");
        let alt = rationals(get(ExifTag::GPSAltitude(vec![])))[0];
        assert!((alt - input.alt_amsl_m).abs() < 1e-3, "{alt}");
        assert!(matches!(get(ExifTag::GPSAltitudeRef(vec![])), Some(ExifTag::GPSAltitudeRef(r)) if r == &vec![0]));
        assert!(matches!(get(ExifTag::GPSVersionID(vec![])), Some(ExifTag::GPSVersionID(v)) if v == &vec![2, 3, 0, 0]));

        assert_eq!(string(get(ExifTag::DateTimeOriginal(String::new()))), "2024:02:29 23:59:58");
        assert_eq!(string(get(ExifTag::SubSecTimeOriginal(String::new()))), "123456");
        assert_eq!(string(get(ExifTag::GPSDateStamp(String::new()))), "2024:02:29");
        assert_eq!(rationals(get(ExifTag::GPSTimeStamp(vec![]))), vec![23.0, 59.0, 58.123]);
        assert_eq!(string(get(ExifTag::Make(String::new()))), "Twinspect");
        assert_eq!(string(get(ExifTag::Model(String::new()))), "SimCam 1");
        assert_eq!(rationals(get(ExifTag::FocalLength(vec![]))), vec![8.8]);
    }

    #[test]
    fn the_image_data_is_kept_byte_for_byte() {
        let source = tiny_jpeg();
        let jpeg = geotag_jpeg(&source, &tags()).unwrap();
        // Everything after SOI in the source follows our APP1 segment.
        assert!(jpeg.ends_with(&source[2..]));
        assert!(jpeg.starts_with(&[0xFF, 0xD8, 0xFF, 0xE1]));
        // Tagging again replaces our EXIF instead of stacking a second one.
        let again = geotag_jpeg(&jpeg, &tags()).unwrap();
        assert_eq!(again, jpeg);
    }

    #[test]
    fn northern_eastern_and_below_sea_level_positions_use_their_references() {
        let input = GeoTags { lat_deg: 52.0, lon_deg: 13.999_999_99, alt_amsl_m: -12.5, ..tags() };
        let jpeg = geotag_jpeg(&tiny_jpeg(), &input).unwrap();
        let metadata = Metadata::new_from_vec(&jpeg, FileExtension::JPEG).unwrap();
        let get = |tag: ExifTag| metadata.get_tag(&tag).next();
        assert_eq!(string(get(ExifTag::GPSLatitudeRef(String::new()))), "N");
        assert_eq!(string(get(ExifTag::GPSLongitudeRef(String::new()))), "E");
        assert!(matches!(get(ExifTag::GPSAltitudeRef(vec![])), Some(ExifTag::GPSAltitudeRef(r)) if r == &vec![1]));
        let lon = rationals(get(ExifTag::GPSLongitude(vec![])));
        // 13.99999999° rounds to 14° 0' 0.000000": carried, never 60".
        assert!(lon[2] < 60.0 && (dms_deg(&lon) - input.lon_deg).abs() < 1e-7, "{lon:?}");
        assert!((rationals(get(ExifTag::GPSAltitude(vec![])))[0] - 12.5).abs() < 1e-9);
    }

    #[test]
    fn a_non_jpeg_is_refused_naming_the_expected_marker() {
        let error = geotag_jpeg(b"\x89PNG\r\n\x1a\n", &tags()).unwrap_err();
        assert!(matches!(error, ExifError::NotJpeg { .. }));
        assert!(error.to_string().contains("FF D8") && error.to_string().contains("89 50 4E 47"), "{error}");
        assert!(matches!(geotag_jpeg(&[], &tags()), Err(ExifError::NotJpeg { .. })));
    }

    #[test]
    fn a_jpeg_with_a_broken_segment_length_is_refused_without_a_panic() {
        let mut jpeg = tiny_jpeg();
        jpeg[4..6].copy_from_slice(&[0x00, 0x01]);
        assert!(matches!(geotag_jpeg(&jpeg, &tags()), Err(ExifError::Malformed { offset: 4, .. })));
        let mut truncated = tiny_jpeg();
        truncated.truncate(30);
        assert!(matches!(geotag_jpeg(&truncated, &tags()), Err(ExifError::Malformed { .. })));
    }

    #[test]
    fn an_impossible_latitude_is_refused_naming_the_field() {
        let error = geotag_jpeg(&tiny_jpeg(), &GeoTags { lat_deg: f64::NAN, ..tags() }).unwrap_err();
        assert!(error.to_string().contains("lat_deg"), "{error}");
        assert!(geotag_jpeg(&tiny_jpeg(), &GeoTags { lon_deg: 181.0, ..tags() }).is_err());
    }

    #[test]
    fn civil_dates_match_known_days() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(19_782), (2024, 2, 29));
        assert_eq!(civil_from_days(19_783), (2024, 3, 1));
        assert_eq!(UtcTime::from_unix_us(951_868_800_000_000).exif_date_time(), "2000:03:01 00:00:00");
        assert_eq!(UtcTime::from_unix_us(4_102_444_799_999_999).exif_date_time(), "2099:12:31 23:59:59");
    }
}
