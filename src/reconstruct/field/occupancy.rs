//! Which cells may hold matter, one bit per cell: small enough (a 2-million
//! cell lattice in 256 KiB) to stay in cache while every marching step
//! looks it up.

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
}
