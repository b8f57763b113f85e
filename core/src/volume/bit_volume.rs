//! A binary volume packed 64 voxels to a word along x, each row starting on a word: the 3 × 3 × 3
//! neighbourhood of a voxel is nine 3-bit reads, and an airway's box fits in cache where a byte per voxel
//! would not.

use super::MaskRuns;

#[derive(Debug, Clone)]
pub struct BitVolume {
    pub dims: [usize; 3],
    words_per_row: usize,
    words: Vec<u64>,
}

impl BitVolume {
    pub fn new(dims: [usize; 3]) -> Self {
        let words_per_row = dims[0].div_ceil(64);
        Self {
            dims,
            words_per_row,
            words: vec![0; words_per_row * dims[1] * dims[2]],
        }
    }

    /// The inside voxels of `runs` within the box of `dims` voxels at grid voxel `offset`, with one layer of
    /// outside around the box: grid voxel `offset + (i, j, k)` is (row `(j + 1) + (dims[1] + 2)(k + 1)`,
    /// x `i + 1`). Every run must lie in the box.
    pub fn of_box(runs: &MaskRuns, offset: [usize; 3], dims: [usize; 3]) -> Self {
        let mut bits = Self::new([dims[0] + 2, dims[1] + 2, dims[2] + 2]);
        for r in &runs.runs {
            let (j, k) = runs.row_coords(r.row);
            bits.set_run(
                (j - offset[1] + 1) + (dims[1] + 2) * (k - offset[2] + 1),
                r.start - offset[0] + 1,
                r.end - offset[0] + 1,
            );
        }
        bits
    }

    /// Row `row` = j + ny·k.
    #[inline]
    pub fn get(&self, row: usize, i: usize) -> bool {
        self.words[row * self.words_per_row + i / 64] >> (i % 64) & 1 == 1
    }

    #[inline]
    pub fn set(&mut self, row: usize, i: usize, value: bool) {
        let w = &mut self.words[row * self.words_per_row + i / 64];
        let bit = 1u64 << (i % 64);
        if value {
            *w |= bit;
        } else {
            *w &= !bit;
        }
    }

    /// Sets voxels `start..end` of `row`.
    pub fn set_run(&mut self, row: usize, start: usize, end: usize) {
        let base = row * self.words_per_row;
        let mut i = start;
        while i < end {
            let o = i % 64;
            let n = (64 - o).min(end - i);
            let bits = if n == 64 {
                u64::MAX
            } else {
                ((1u64 << n) - 1) << o
            };
            self.words[base + i / 64] |= bits;
            i += n;
        }
    }

    /// The words of one row.
    pub fn row_words(&self, row: usize) -> &[u64] {
        &self.words[row * self.words_per_row..(row + 1) * self.words_per_row]
    }

    /// Voxels i − 1, i, i + 1 of `row` as bits 0, 1, 2; needs 1 ≤ i and i + 1 < nx.
    #[inline]
    pub fn triple(&self, row: usize, i: usize) -> u32 {
        let x = i - 1;
        let w = row * self.words_per_row + x / 64;
        let o = x % 64;
        let mut v = self.words[w] >> o;
        if o > 61 {
            v |= self.words[w + 1] << (64 - o);
        }
        (v & 7) as u32
    }

    /// The 26-neighbourhood of (row, i) as 27 bits, bit `(dx + 1) + 3 (dy + 1) + 9 (dz + 1)` for the neighbour
    /// at that offset, the centre (bit 13) left out; needs the voxel off the volume's outer layer.
    #[inline]
    pub fn neighbourhood(&self, row: usize, i: usize) -> u32 {
        let ny = self.dims[1];
        let mut bits = 0u32;
        for dz in 0..3 {
            for dy in 0..3 {
                let r = row + dy + ny * dz - 1 - ny;
                bits |= self.triple(r, i) << (3 * (dy + 3 * dz));
            }
        }
        bits & !(1 << 13)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbourhoods_read_across_word_boundaries() {
        let dims = [130, 4, 4];
        let mut v = BitVolume::new(dims);
        let ny = dims[1];
        // Voxels around (i = 64, j = 1, k = 1) and (i = 127, j = 2, k = 2), where reads straddle two words.
        for &(i, j, k) in &[(63, 1, 1), (65, 2, 2), (64, 0, 0), (126, 1, 1), (128, 3, 3)] {
            v.set(j + ny * k, i, true);
        }
        let nb = v.neighbourhood(1 + ny, 64);
        let pos = |dx: i32, dy: i32, dz: i32| 1u32 << ((dx + 1) + 3 * (dy + 1) + 9 * (dz + 1));
        assert_eq!(nb, pos(-1, 0, 0) | pos(1, 1, 1) | pos(0, -1, -1));
        let nb = v.neighbourhood(2 + 2 * ny, 127);
        assert_eq!(nb, pos(-1, -1, -1) | pos(1, 1, 1));
        v.set_run(1 + ny, 60, 129);
        assert!((60..129).all(|i| v.get(1 + ny, i)) && !v.get(1 + ny, 59) && !v.get(1 + ny, 129));
        v.set(1 + ny, 100, false);
        assert!(!v.get(1 + ny, 100));
    }
}
