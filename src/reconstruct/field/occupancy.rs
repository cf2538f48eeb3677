//! Which cells may hold matter, one bit per cell: small enough (a 2-million
//! cell lattice in 256 KiB) to stay in cache while every marching step
//! looks it up; and the same per block of [`BLOCK_CELLS`]³ cells, so a ray
//! crosses empty space a block at a time instead of a half-cell at a time.

/// A set of cells, as bits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Occupancy {
    bits: Vec<u64>,
    len: usize,
}

impl Occupancy {
    /// Every one of `len` cells occupied.
    pub fn all(len: usize) -> Occupancy {
        Occupancy::from_fn(len, |_| true)
    }

    /// The cells for which `occupied` is true.
    pub fn from_fn(len: usize, occupied: impl Fn(usize) -> bool) -> Occupancy {
        let mut bits = vec![0u64; len.div_ceil(64)];
        for i in 0..len {
            if occupied(i) {
                bits[i / 64] |= 1 << (i % 64);
            }
        }
        Occupancy { bits, len }
    }

    /// Whether cell `i` is occupied.
    #[inline]
    pub fn contains(&self, i: usize) -> bool {
        self.bits.get(i / 64).is_some_and(|word| word & (1 << (i % 64)) != 0)
    }

    /// Marks cell `i`.
    pub fn set(&mut self, i: usize, occupied: bool) {
        if i < self.len {
            if occupied {
                self.bits[i / 64] |= 1 << (i % 64);
            } else {
                self.bits[i / 64] &= !(1 << (i % 64));
            }
        }
    }

    /// Cells in the set.
    pub fn count(&self) -> usize {
        self.bits.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// Cells it covers, occupied or not.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it covers no cell.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Cells per block edge.
pub const BLOCK_CELLS: usize = 8;

/// Blocks of [`BLOCK_CELLS`]³ cells with any occupied cell.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Blocks {
    /// Blocks per axis.
    dims: [usize; 3],
    occupied: Occupancy,
}

impl Blocks {
    /// The blocks of `cells`, a lattice of `lattice_dims` points (cells indexed by their lowest corner).
    pub fn of(cells: &Occupancy, lattice_dims: [usize; 3]) -> Blocks {
        let dims = lattice_dims.map(|n| n.div_ceil(BLOCK_CELLS));
        let [nx, ny, _] = lattice_dims;
        let mut occupied = Occupancy::from_fn(dims[0] * dims[1] * dims[2], |_| false);
        for i in (0..cells.len()).filter(|&i| cells.contains(i)) {
            let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
            occupied.set(Self::index_in(dims, [x, y, z].map(|c| c / BLOCK_CELLS)), true);
        }
        Blocks { dims, occupied }
    }

    fn index_in(dims: [usize; 3], block: [usize; 3]) -> usize {
        (block[2] * dims[1] + block[1]) * dims[0] + block[0]
    }

    /// Whether the block holding cell (x, y, z) has an occupied cell.
    #[inline]
    pub fn contains_cell(&self, cell: [usize; 3]) -> bool {
        self.occupied.contains(Self::index_in(self.dims, cell.map(|c| c / BLOCK_CELLS)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_round_trip_across_word_boundaries() {
        let mut set = Occupancy::from_fn(130, |i| i % 3 == 0);
        assert_eq!(set.count(), 44);
        assert!(set.contains(63) && !set.contains(64) && set.contains(129));
        set.set(64, true);
        set.set(63, false);
        assert!(!set.contains(63) && set.contains(64));
        assert!(!set.contains(500), "beyond the end is empty");
        assert_eq!(Occupancy::all(70).count(), 70);
    }

    #[test]
    fn a_block_is_occupied_when_any_of_its_cells_is() {
        let dims = [20, 10, 9];
        let cells = Occupancy::from_fn(20 * 10 * 9, |i| i == (8 * 10 + 9) * 20 + 17);
        let blocks = Blocks::of(&cells, dims);
        assert!(blocks.contains_cell([17, 9, 8]) && blocks.contains_cell([16, 8, 8]));
        assert!(
            !blocks.contains_cell([15, 9, 8]) && !blocks.contains_cell([17, 7, 8]) && !blocks.contains_cell([17, 9, 7])
        );
    }
}
