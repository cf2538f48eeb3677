//! The trained field on disk, so a reconstruction can be rendered again or
//! its points re-extracted without training: a small little-endian binary
//! file (`TWFIELD1`, the lattice, raw values, occupancy, background),
//! written atomically.

use std::path::Path;

use nalgebra::Vector3;

use super::background::Background;
use super::grid::{Grid, Lattice};
use super::occupancy::Occupancy;
use super::render::Field;
use crate::fs_atomic;

const MAGIC: &[u8; 8] = b"TWFIELD1";

/// Why a checkpoint cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading failed.
    #[error("cannot read {path}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] fs_atomic::WriteError),
    /// The bytes are not a checkpoint of ours.
    #[error("{path}: not a twinspect field checkpoint: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What was wrong.
        reason: String,
    },
}

/// The checkpoint's bytes.
pub fn encode(field: &Field) -> Vec<u8> {
    let lattice = &field.grid.lattice;
    let mut out = Vec::with_capacity(64 + lattice.len() * 17 + field.background.bins.len() * 12);
    out.extend_from_slice(MAGIC);
    for d in lattice.dims {
        out.extend_from_slice(&(d as u32).to_le_bytes());
    }
    for v in lattice.centre.iter().chain(lattice.half_m.iter()) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for cell in &field.grid.cells {
        for v in cell {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out.extend((0..lattice.len()).map(|i| u8::from(field.occupancy().contains(i))));
    out.extend_from_slice(&(field.background.bins.len() as u32).to_le_bytes());
    for bin in &field.background.bins {
        for v in bin {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes the checkpoint to `path` atomically.
pub fn write(path: &Path, field: &Field) -> Result<(), CheckpointError> {
    Ok(fs_atomic::write(path, &encode(field))?)
}

/// Reads a checkpoint written by [`write`].
pub fn read(path: &Path) -> Result<Field, CheckpointError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Read { path: name.clone(), source })?;
    decode(&bytes).map_err(|reason| CheckpointError::Invalid { path: name, reason })
}

/// Parses checkpoint bytes.
pub fn decode(bytes: &[u8]) -> Result<Field, String> {
    let mut at = 0usize;
    let mut take = |n: usize, what: &str| -> Result<&[u8], String> {
        let slice = bytes.get(at..at + n).ok_or_else(|| format!("truncated in the {what} at byte {at}"))?;
        at += n;
        Ok(slice)
    };
    if take(8, "header")? != MAGIC {
        return Err("the first 8 bytes are not TWFIELD1".into());
    }
    let mut dims = [0usize; 3];
    for d in &mut dims {
        *d = u32::from_le_bytes(take(4, "lattice size")?.try_into().map_err(|_| "lattice size")?) as usize;
    }
    if dims.iter().any(|&d| !(2..=4096).contains(&d)) {
        return Err(format!("lattice size {dims:?} is out of range (2–4096 per axis)"));
    }
    let mut f64s = [0f64; 6];
    for v in &mut f64s {
        *v = f64::from_le_bytes(take(8, "volume")?.try_into().map_err(|_| "volume")?);
    }
    let lattice = Lattice {
        dims,
        centre: Vector3::new(f64s[0], f64s[1], f64s[2]),
        half_m: Vector3::new(f64s[3], f64s[4], f64s[5]),
    };
    if !lattice.half_m.iter().all(|h| h.is_finite() && *h > 0.0) || !lattice.centre.iter().all(|c| c.is_finite()) {
        return Err("the volume's centre or half-extent is not finite and positive".into());
    }
    let values = take(lattice.len() * 16, "grid values")?;
    let cells = values
        .chunks_exact(16)
        .map(|c| [0, 1, 2, 3].map(|k| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]])))
        .collect();
    let occupancy = take(lattice.len(), "occupancy")?;
    let occupied = Occupancy::from_fn(lattice.len(), |i| occupancy[i] != 0);
    let bins = u32::from_le_bytes(take(4, "background size")?.try_into().map_err(|_| "background size")?) as usize;
    if bins != Background::default().bins.len() {
        return Err(format!("{bins} background bins, expected {}", Background::default().bins.len()));
    }
    let background = take(bins * 12, "background")?
        .chunks_exact(12)
        .map(|c| [0, 1, 2].map(|k| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]])))
        .collect();
    if at != bytes.len() {
        return Err(format!("{} bytes after the end", bytes.len() - at));
    }
    Ok(Field::from_parts(Grid { lattice, cells }, occupied, Background { bins: background }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::Aabb;
    use nalgebra::Point3;

    #[test]
    fn a_checkpoint_reads_back_as_the_same_field_and_a_cut_one_is_refused() {
        let lattice = Lattice::over(&Aabb { min: Point3::new(0.0, 0.0, 0.0), max: Point3::new(1.0, 2.0, 1.0) }, 0.2);
        let mut field = Field::new(lattice, 0.01);
        field.grid.cells[5] = [1.5, -2.0, 0.25, 3.0];
        let mut occupied = field.occupancy().clone();
        occupied.set(7, false);
        field.set_occupancy(occupied);
        field.background.bins[3] = [0.1, 0.2, 0.3];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("field.bin");
        write(&path, &field).unwrap();
        assert_eq!(read(&path).unwrap(), field);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        let error = read(&path).unwrap_err().to_string();
        assert!(error.contains("field.bin") && error.contains("truncated in the background"), "{error}");
        std::fs::write(&path, b"PLY nonsense").unwrap();
        assert!(read(&path).unwrap_err().to_string().contains("TWFIELD1"));
    }
}
