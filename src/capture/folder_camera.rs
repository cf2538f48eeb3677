//! A camera the companion computer owns: its driver (gphoto2, a vendor SDK,
//! a USB camera's capture loop) drops image files into a folder, and the
//! agent takes each new one and places it in time.
//!
//! A file's exposure time is what its EXIF says (`DateTimeOriginal` with
//! `SubSecTimeOriginal`, in the zone of `OffsetTimeOriginal`; UTC when no
//! offset is written, which is how inspection cameras synced to GNSS time
//! are set), or else the file's modification time on the companion's clock
//! minus the driver's known delay from exposure to file. The supervisor then
//! puts that UTC on the vehicle's clock and tags the frame from telemetry,
//! as it does for a MAVLink camera's report.
//!
//! A file is taken once its size held still over two polls, so a driver
//! that writes in place is not read half-written; names starting with `.`
//! or ending in `.tmp`/`.part` are in progress and never taken. Files older
//! than the flight (`since`) belong to earlier flights and are left alone.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use chrono::{DateTime, FixedOffset, NaiveDateTime, TimeZone, Utc};
use little_exif::exif_tag::ExifTag;
use little_exif::filetype::FileExtension;
use little_exif::metadata::Metadata;
use tokio::sync::watch;

/// Where an image's exposure time came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExposureTimeSource {
    /// The image's EXIF `DateTimeOriginal` (with sub-seconds and offset when written).
    Exif,
    /// The file's modification time minus the driver's delay.
    FileTime,
}

/// A new image in the folder.
#[derive(Debug, Clone, PartialEq)]
pub struct FolderImage {
    /// Sequence number of the image since the folder was opened.
    pub image_index: i32,
    /// The file.
    pub path: PathBuf,
    /// Exposure time, microseconds since the Unix epoch (UTC).
    pub exposure_utc_us: u64,
    /// Where that time came from.
    pub time_source: ExposureTimeSource,
}

/// Why the folder cannot be watched.
#[derive(Debug, thiserror::Error)]
pub enum FolderCameraError {
    /// The folder is missing or unreadable.
    #[error("camera folder {path}: {source} (expected the folder the camera driver writes its images into)")]
    Folder {
        /// The folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The path is not a folder.
    #[error("camera folder {0} is not a folder (expected the folder the camera driver writes its images into)")]
    NotAFolder(PathBuf),
}

/// Watches one folder for new images.
#[derive(Debug)]
pub struct FolderCamera {
    dir: PathBuf,
    since: SystemTime,
    file_delay: Duration,
    /// Files taken or left alone for good.
    done: BTreeSet<OsString>,
    /// Files seen once, with their size then (taken when it holds).
    growing: BTreeMap<OsString, u64>,
    next_index: i32,
    count: watch::Sender<usize>,
}

fn is_in_progress(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    name.starts_with('.') || lower.ends_with(".tmp") || lower.ends_with(".part")
}

fn is_jpeg_name(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    lower.ends_with(".jpg") || lower.ends_with(".jpeg")
}

impl FolderCamera {
    /// Watches `dir` for images written after `since`; `file_delay` is
    /// how long after exposure the driver finishes a file (used only for
    /// images without an EXIF time).
    pub fn open(dir: &Path, since: SystemTime, file_delay: Duration) -> Result<FolderCamera, FolderCameraError> {
        let metadata =
            std::fs::metadata(dir).map_err(|source| FolderCameraError::Folder { path: dir.to_path_buf(), source })?;
        if !metadata.is_dir() {
            return Err(FolderCameraError::NotAFolder(dir.to_path_buf()));
        }
        let (count, _) = watch::channel(0);
        Ok(FolderCamera {
            dir: dir.to_path_buf(),
            since,
            file_delay,
            done: BTreeSet::new(),
            growing: BTreeMap::new(),
            next_index: 0,
            count,
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Images taken so far (a re-shoot waits for it to grow).
    pub fn image_count(&self) -> watch::Receiver<usize> {
        self.count.subscribe()
    }

    /// The images completed since the last poll, in exposure order, and a
    /// line for each file that is not a usable image (reported once).
    pub fn poll(&mut self) -> (Vec<FolderImage>, Vec<String>) {
        let (mut images, mut problems) = (Vec::new(), Vec::new());
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries,
            Err(e) => {
                problems.push(format!("cannot list camera folder {}: {e}", self.dir.display()));
                return (images, problems);
            }
        };
        let mut ready = Vec::new();
        for entry in entries.flatten() {
            let name = entry.file_name();
            if self.done.contains(&name) {
                continue;
            }
            let Some(text) = name.to_str() else { continue };
            if is_in_progress(text) {
                continue;
            }
            let Ok(metadata) = entry.metadata() else { continue };
            if !metadata.is_file() {
                continue;
            }
            let modified = metadata.modified().unwrap_or(SystemTime::UNIX_EPOCH);
            if modified < self.since {
                self.done.insert(name);
                continue;
            }
            if !is_jpeg_name(text) {
                problems.push(format!("{}: not a JPEG (.jpg/.jpeg): left alone", entry.path().display()));
                self.done.insert(name);
                continue;
            }
            // Taken when the size held still since the last poll.
            let size = metadata.len();
            if size == 0 || self.growing.get(&name) != Some(&size) {
                self.growing.insert(name, size);
                continue;
            }
            self.growing.remove(&name);
            self.done.insert(name);
            ready.push((entry.path(), modified));
        }
        for (path, modified) in ready {
            match exposure_of(&path, modified, self.file_delay) {
                Ok((exposure_utc_us, time_source)) => {
                    images.push(FolderImage { image_index: 0, path, exposure_utc_us, time_source })
                }
                Err(e) => problems.push(format!("{}: {e}", path.display())),
            }
        }
        images.sort_by_key(|i| i.exposure_utc_us);
        for image in &mut images {
            image.image_index = self.next_index;
            self.next_index += 1;
        }
        if !images.is_empty() {
            self.count.send_modify(|n| *n += images.len());
        }
        (images, problems)
    }
}

fn exposure_of(path: &Path, modified: SystemTime, file_delay: Duration) -> Result<(u64, ExposureTimeSource), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Err("not a JPEG (no start-of-image marker FF D8)".into());
    }
    if let Some(time) = exif_exposure_utc_us(&bytes)? {
        return Ok((time, ExposureTimeSource::Exif));
    }
    let at = modified.checked_sub(file_delay).unwrap_or(modified);
    let since_epoch = at.duration_since(SystemTime::UNIX_EPOCH).map_err(|_| "file time before 1970".to_string())?;
    Ok((since_epoch.as_micros() as u64, ExposureTimeSource::FileTime))
}

fn exif_string(metadata: &Metadata, tag: &ExifTag) -> Option<String> {
    metadata.get_tag(tag).next().and_then(|t| match t {
        ExifTag::DateTimeOriginal(s) | ExifTag::SubSecTimeOriginal(s) | ExifTag::OffsetTimeOriginal(s) => {
            Some(s.trim_end_matches('\0').trim().to_string())
        }
        _ => None,
    })
}

/// The exposure time in a JPEG's EXIF, UTC microseconds: `Ok(None)` when
/// it has no EXIF or no `DateTimeOriginal`, an error when one is there but
/// does not parse (a wrong time must not pass for a right one).
pub fn exif_exposure_utc_us(jpeg: &[u8]) -> Result<Option<u64>, String> {
    // EXIF from a camera is the least trusted input the agent reads, and a
    // flight must not end on a panic inside the decoder: one is caught and
    // the file reported.
    let decoded = std::panic::catch_unwind(|| Metadata::new_from_vec(&jpeg.to_vec(), FileExtension::JPEG));
    let metadata = match decoded {
        Ok(Ok(metadata)) => metadata,
        Ok(Err(_)) => return Ok(None),
        Err(_) => return Err("the EXIF block cannot be decoded".into()),
    };
    let Some(date_time) = exif_string(&metadata, &ExifTag::DateTimeOriginal(String::new())) else {
        return Ok(None);
    };
    let naive = NaiveDateTime::parse_from_str(&date_time, "%Y:%m:%d %H:%M:%S")
        .map_err(|e| format!("EXIF DateTimeOriginal {date_time:?}: {e} (expected \"YYYY:MM:DD HH:MM:SS\")"))?;
    let fraction_us = match exif_string(&metadata, &ExifTag::SubSecTimeOriginal(String::new())) {
        Some(digits) if !digits.is_empty() => {
            if !digits.bytes().all(|b| b.is_ascii_digit()) {
                return Err(format!("EXIF SubSecTimeOriginal {digits:?}: expected decimal digits"));
            }
            // "123" is .123 s: digits are a decimal fraction, so pad or cut to six.
            let six: String = digits.chars().chain(std::iter::repeat('0')).take(6).collect();
            six.parse::<i64>().unwrap_or(0)
        }
        _ => 0,
    };
    let utc: DateTime<Utc> = match exif_string(&metadata, &ExifTag::OffsetTimeOriginal(String::new())) {
        Some(offset) if !offset.is_empty() => {
            let zone = parse_offset(&offset)
                .ok_or_else(|| format!("EXIF OffsetTimeOriginal {offset:?}: expected \"+HH:MM\" or \"-HH:MM\""))?;
            zone.from_local_datetime(&naive)
                .single()
                .ok_or_else(|| format!("EXIF time {date_time} {offset} does not exist"))?
                .with_timezone(&Utc)
        }
        _ => Utc.from_utc_datetime(&naive),
    };
    let us = utc.timestamp_micros() + fraction_us;
    u64::try_from(us).map(Some).map_err(|_| format!("EXIF DateTimeOriginal {date_time:?} is before 1970"))
}

fn parse_offset(text: &str) -> Option<FixedOffset> {
    let (sign, rest) = match text.as_bytes().first()? {
        b'+' => (1, &text[1..]),
        b'-' => (-1, &text[1..]),
        _ => return None,
    };
    let (hours, minutes) = rest.split_once(':')?;
    let seconds = hours.parse::<i32>().ok()? * 3600 + minutes.parse::<i32>().ok()? * 60;
    FixedOffset::east_opt(sign * seconds)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg() -> Vec<u8> {
        crate::capture::exif::tests::tiny_jpeg()
    }

    fn with_time(date_time: &str, sub_sec: Option<&str>, offset: Option<&str>) -> Vec<u8> {
        let mut bytes = jpeg();
        let mut metadata = Metadata::new();
        metadata.set_tag(ExifTag::DateTimeOriginal(date_time.to_string()));
        if let Some(s) = sub_sec {
            metadata.set_tag(ExifTag::SubSecTimeOriginal(s.to_string()));
        }
        if let Some(o) = offset {
            metadata.set_tag(ExifTag::OffsetTimeOriginal(o.to_string()));
        }
        metadata.write_to_vec(&mut bytes, FileExtension::JPEG).unwrap();
        bytes
    }

    // 2026-12-16 10:20:30 UTC.
    const T0_US: u64 = 1_797_416_430_000_000;

    #[test]
    fn the_exif_time_is_read_with_its_fraction_and_offset() {
        assert_eq!(exif_exposure_utc_us(&with_time("2026:12:16 10:20:30", None, None)).unwrap(), Some(T0_US));
        let fraction = with_time("2026:12:16 10:20:30", Some("25"), Some("+00:00"));
        assert_eq!(exif_exposure_utc_us(&fraction).unwrap(), Some(T0_US + 250_000));
        let zoned = with_time("2026:12:16 11:20:30", Some("123456"), Some("+01:00"));
        assert_eq!(exif_exposure_utc_us(&zoned).unwrap(), Some(T0_US + 123_456));
    }

    #[test]
    fn a_jpeg_without_exif_has_no_exif_time_and_a_garbled_one_is_an_error() {
        assert_eq!(exif_exposure_utc_us(&jpeg()).unwrap(), None);
        let error = exif_exposure_utc_us(&with_time("16/12/2026 10:20", None, None)).unwrap_err();
        assert!(error.contains("DateTimeOriginal") && error.contains("YYYY:MM:DD"), "{error}");
        let error = exif_exposure_utc_us(&with_time("2026:12:16 10:20:30", Some("1x"), None)).unwrap_err();
        assert!(error.contains("SubSecTimeOriginal"), "{error}");
        let error = exif_exposure_utc_us(&with_time("2026:12:16 10:20:30", None, Some("CET"))).unwrap_err();
        assert!(error.contains("OffsetTimeOriginal"), "{error}");
    }

    #[test]
    fn new_files_are_taken_once_when_complete_in_exposure_order_and_old_or_partial_ones_never() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("old.jpg"), with_time("2026:12:16 10:20:30", None, None)).unwrap();
        let since = SystemTime::now() + Duration::from_millis(20);
        std::thread::sleep(Duration::from_millis(40));
        let mut camera = FolderCamera::open(dir.path(), since, Duration::from_millis(300)).unwrap();
        let count = camera.image_count();
        std::fs::write(dir.path().join("b.jpg"), with_time("2026:12:16 10:20:31", None, None)).unwrap();
        std::fs::write(dir.path().join("a.jpg"), with_time("2026:12:16 10:20:30", Some("5"), None)).unwrap();
        std::fs::write(dir.path().join("c.jpg.tmp"), jpeg()).unwrap();
        std::fs::write(dir.path().join(".d.jpg"), jpeg()).unwrap();
        std::fs::write(dir.path().join("notes.txt"), "hello").unwrap();
        // First sight: sizes noted, nothing taken yet; the text file is reported.
        let (images, problems) = camera.poll();
        assert!(images.is_empty(), "{images:?}");
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].contains("notes.txt") && problems[0].contains("not a JPEG"), "{problems:?}");
        let (images, problems) = camera.poll();
        assert!(problems.is_empty(), "{problems:?}");
        let names: Vec<_> = images.iter().map(|i| i.path.file_name().unwrap().to_str().unwrap()).collect();
        assert_eq!(names, ["a.jpg", "b.jpg"]);
        assert_eq!(images.iter().map(|i| i.image_index).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(images[0].exposure_utc_us, T0_US + 500_000);
        assert_eq!(images[0].time_source, ExposureTimeSource::Exif);
        assert_eq!(*count.borrow(), 2);
        assert!(camera.poll().0.is_empty(), "taken twice");
    }

    #[test]
    fn a_file_still_growing_waits_and_one_without_exif_is_timed_by_its_file_time() {
        let dir = tempfile::tempdir().unwrap();
        let mut camera = FolderCamera::open(dir.path(), SystemTime::UNIX_EPOCH, Duration::from_millis(300)).unwrap();
        let bytes = jpeg();
        let path = dir.path().join("IMG_0001.JPG");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        assert!(camera.poll().0.is_empty());
        std::fs::write(&path, &bytes).unwrap();
        assert!(camera.poll().0.is_empty(), "taken while its size still changed");
        let (images, _) = camera.poll();
        assert_eq!(images.len(), 1);
        let modified = std::fs::metadata(&path).unwrap().modified().unwrap();
        let expected = (modified - Duration::from_millis(300)).duration_since(SystemTime::UNIX_EPOCH).unwrap();
        assert_eq!(images[0].exposure_utc_us, expected.as_micros() as u64);
        assert_eq!(images[0].time_source, ExposureTimeSource::FileTime);
    }

    #[test]
    fn a_missing_folder_or_a_file_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope");
        let error = FolderCamera::open(&missing, SystemTime::now(), Duration::ZERO).unwrap_err().to_string();
        assert!(error.contains("nope") && error.contains("camera driver"), "{error}");
        let file = dir.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let error = FolderCamera::open(&file, SystemTime::now(), Duration::ZERO).unwrap_err().to_string();
        assert!(error.contains("not a folder"), "{error}");
    }

    #[test]
    fn a_file_that_is_not_a_jpeg_inside_is_reported_not_taken() {
        let dir = tempfile::tempdir().unwrap();
        let mut camera = FolderCamera::open(dir.path(), SystemTime::UNIX_EPOCH, Duration::ZERO).unwrap();
        std::fs::write(dir.path().join("broken.jpg"), b"PNG not really").unwrap();
        camera.poll();
        let (images, problems) = camera.poll();
        assert!(images.is_empty());
        assert!(
            problems.len() == 1 && problems[0].contains("broken.jpg") && problems[0].contains("FF D8"),
            "{problems:?}"
        );
    }
}
