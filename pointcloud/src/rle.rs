//! COCO run-length encoding of masks, as pycocotools' `maskApi.c` defines it.
//!
//! The mask is read in column-major (Fortran) order; `counts` alternates runs of 0s and 1s, starting with 0s
//! (a mask whose first pixel is set starts with a 0-length run). The compressed string form stores each count
//! (from the third on, as the difference to the count two before) in 5-bit groups, least significant first,
//! each group offset by 48 into printable ASCII, bit 0x20 meaning "more groups follow" and bit 0x10 of the
//! last group carrying the sign.

use crate::error::{Error, Result};
use crate::mask::Mask;

/// A run-length encoded mask: `size` is `[height, width]`, as COCO writes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rle {
    /// `[height, width]`.
    pub size: [u32; 2],
    /// Alternating run lengths, 0s first, column-major.
    pub counts: Vec<u32>,
}

impl Rle {
    /// Encodes a mask.
    pub fn encode(mask: &Mask) -> Self {
        let (w, h) = (mask.width(), mask.height());
        let mut counts = Vec::new();
        let mut current = false;
        let mut run = 0u32;
        for u in 0..w {
            for v in 0..h {
                let bit = mask.get(u, v);
                if bit != current {
                    counts.push(run);
                    run = 0;
                    current = bit;
                }
                run += 1;
            }
        }
        counts.push(run);
        Self { size: [h, w], counts }
    }

    /// Decodes to a mask.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when the runs do not add up to `height·width`.
    pub fn decode(&self) -> Result<Mask> {
        let [h, w] = self.size;
        let total: u64 = self.counts.iter().map(|&c| c as u64).sum();
        if total != h as u64 * w as u64 {
            return Err(Error::inconsistent(
                "RLE",
                format!("runs add up to {total}, the mask has {h}x{w} pixels"),
            ));
        }
        let mut mask = Mask::new(w, h);
        let mut i = 0u64;
        for (k, &c) in self.counts.iter().enumerate() {
            if k % 2 == 1 {
                for j in i..i + c as u64 {
                    mask.set((j / h as u64) as u32, (j % h as u64) as u32, true);
                }
            }
            i += c as u64;
        }
        Ok(mask)
    }

    /// Number of set pixels.
    pub fn area(&self) -> u64 {
        self.counts.iter().skip(1).step_by(2).map(|&c| c as u64).sum()
    }

    /// The compressed string form (pycocotools `rleToString`).
    pub fn to_compressed(&self) -> String {
        let mut s = String::new();
        for (i, &c) in self.counts.iter().enumerate() {
            let mut x = c as i64;
            if i > 2 {
                x -= self.counts[i - 2] as i64;
            }
            loop {
                let mut ch = (x & 0x1f) as u8;
                x >>= 5;
                let more = if ch & 0x10 != 0 { x != -1 } else { x != 0 };
                if more {
                    ch |= 0x20;
                }
                s.push((ch + 48) as char);
                if !more {
                    break;
                }
            }
        }
        s
    }

    /// Parses the compressed string form (pycocotools `rleFrString`).
    ///
    /// # Errors
    /// [`Error::Inconsistent`] on a character outside the alphabet, a truncated count or a negative run.
    pub fn from_compressed(size: [u32; 2], s: &str) -> Result<Self> {
        let bytes = s.as_bytes();
        let mut counts: Vec<u32> = Vec::new();
        let mut p = 0;
        while p < bytes.len() {
            let mut x: i64 = 0;
            let mut k = 0;
            loop {
                let Some(&b) = bytes.get(p) else {
                    return Err(Error::inconsistent("RLE", "string ends inside a count"));
                };
                if !(48..48 + 64).contains(&b) || k > 12 {
                    return Err(Error::inconsistent("RLE", format!("bad character {:?} at {p}", b as char)));
                }
                let c = (b - 48) as i64;
                x |= (c & 0x1f) << (5 * k);
                p += 1;
                k += 1;
                if c & 0x20 == 0 {
                    if c & 0x10 != 0 {
                        x |= -1i64 << (5 * k);
                    }
                    break;
                }
            }
            if counts.len() > 2 {
                x += counts[counts.len() - 2] as i64;
            }
            let c =
                u32::try_from(x).map_err(|_| Error::inconsistent("RLE", format!("run {x} out of range")))?;
            counts.push(c);
        }
        Ok(Self { size, counts })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_encoding() -> Result<()> {
        // 3 rows × 2 columns, column-major bits: col 0 = [0,1,1], col 1 = [1,0,0].
        let m = Mask::from_bools(2, 3, &[false, true, true, false, true, false])?;
        let rle = Rle::encode(&m);
        assert_eq!(rle.counts, vec![1, 3, 2]);
        assert_eq!(rle.size, [3, 2]);
        assert_eq!(rle.area(), 3);
        // pycocotools: counts [1,3,2] -> chars 48+1, 48+3, 48+2 ("132"), no deltas before the fourth count.
        assert_eq!(rle.to_compressed(), "132");
        assert_eq!(rle.decode()?, m);
        Ok(())
    }

    #[test]
    fn compressed_round_trip_with_large_and_falling_runs() -> Result<()> {
        let rle = Rle { size: [1000, 1000], counts: vec![0, 5, 100_000, 3, 400_000, 70, 499_922] };
        let s = rle.to_compressed();
        assert_eq!(Rle::from_compressed(rle.size, &s)?, rle);
        let m = rle.decode()?;
        assert_eq!(m.count() as u64, rle.area());
        assert_eq!(Rle::encode(&m), rle);
        Ok(())
    }

    #[test]
    fn rejects_bad_strings() {
        assert!(Rle::from_compressed([2, 2], "1 3").is_err());
        assert!(Rle::from_compressed([2, 2], "1o").is_err(), "ends inside a count");
        let bad = Rle { size: [2, 2], counts: vec![1, 1] };
        assert!(bad.decode().is_err());
    }
}
