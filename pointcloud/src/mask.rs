//! Instance masks (one bit per pixel) and label images (16-bit instance ids, 0 = background).

use std::path::Path;

use crate::error::{Error, Result};
use crate::io::png::{read_grey8, read_grey16, write_grey8, write_grey16};

/// One instance's pixels: a bit per pixel, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    width: u32,
    height: u32,
    words: Vec<u64>,
}

/// An axis-aligned pixel box: columns `x0..x1`, rows `y0..y1` (end exclusive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl PixelBox {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }
}

impl Mask {
    /// An empty mask.
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self { width, height, words: vec![0; n.div_ceil(64)] }
    }

    /// A mask from one boolean per pixel, row-major.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when `pixels` does not hold `width·height` values.
    pub fn from_bools(width: u32, height: u32, pixels: &[bool]) -> Result<Self> {
        if pixels.len() != width as usize * height as usize {
            return Err(Error::inconsistent("mask", format!("{} pixels for {width}x{height}", pixels.len())));
        }
        let mut m = Self::new(width, height);
        for (i, _) in pixels.iter().enumerate().filter(|(_, p)| **p) {
            m.words[i / 64] |= 1 << (i % 64);
        }
        Ok(m)
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Whether pixel (u, v) is set; `false` outside the image.
    pub fn get(&self, u: u32, v: u32) -> bool {
        if u >= self.width || v >= self.height {
            return false;
        }
        let i = (v * self.width + u) as usize;
        self.words[i / 64] >> (i % 64) & 1 == 1
    }

    /// Sets or clears pixel (u, v); ignored outside the image.
    pub fn set(&mut self, u: u32, v: u32, on: bool) {
        if u >= self.width || v >= self.height {
            return;
        }
        let i = (v * self.width + u) as usize;
        if on {
            self.words[i / 64] |= 1 << (i % 64);
        } else {
            self.words[i / 64] &= !(1 << (i % 64));
        }
    }

    /// One boolean per pixel, row-major (the inverse of [`Mask::from_bools`]).
    pub fn to_bools(&self) -> Vec<bool> {
        let n = self.width as usize * self.height as usize;
        let mut out = vec![false; self.words.len() * 64];
        for (chunk, &word) in out.chunks_exact_mut(64).zip(&self.words) {
            for (b, px) in chunk.iter_mut().enumerate() {
                *px = word >> b & 1 == 1;
            }
        }
        out.truncate(n);
        out
    }

    /// Number of set pixels.
    pub fn count(&self) -> usize {
        self.words.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// The set pixels as (u, v), row by row.
    pub fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        let w = self.width;
        self.words.iter().enumerate().flat_map(move |(k, &word)| {
            let mut bits = word;
            std::iter::from_fn(move || {
                if bits == 0 {
                    return None;
                }
                let b = bits.trailing_zeros();
                bits &= bits - 1;
                let i = k as u32 * 64 + b;
                Some((i % w, i / w))
            })
        })
    }

    /// The tightest box around the set pixels; `None` for an empty mask.
    pub fn bounding_box(&self) -> Option<PixelBox> {
        let w = self.width as usize;
        let mut b: Option<PixelBox> = None;
        let mut grow = |i: usize| {
            let (u, v) = ((i % w) as u32, (i / w) as u32);
            let bb = b.get_or_insert(PixelBox { x0: u, y0: v, x1: u + 1, y1: v + 1 });
            bb.x0 = bb.x0.min(u);
            bb.y0 = bb.y0.min(v);
            bb.x1 = bb.x1.max(u + 1);
            bb.y1 = bb.y1.max(v + 1);
        };
        for (k, &word) in self.words.iter().enumerate().filter(|(_, w)| **w != 0) {
            let (first, last) =
                (k * 64 + word.trailing_zeros() as usize, k * 64 + 63 - word.leading_zeros() as usize);
            if first / w == last / w {
                // Within one row the word's first and last pixels bound the others.
                grow(first);
                grow(last);
            } else {
                let mut bits = word;
                while bits != 0 {
                    grow(k * 64 + bits.trailing_zeros() as usize);
                    bits &= bits - 1;
                }
            }
        }
        b
    }

    /// Pixels set in both masks, over pixels set in either; 0 when both are empty.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when the masks differ in size.
    pub fn iou(&self, other: &Mask) -> Result<f64> {
        self.check_size(other.width, other.height, "mask")?;
        let (mut inter, mut union) = (0u64, 0u64);
        for (a, b) in self.words.iter().zip(&other.words) {
            inter += (a & b).count_ones() as u64;
            union += (a | b).count_ones() as u64;
        }
        Ok(if union == 0 { 0.0 } else { inter as f64 / union as f64 })
    }

    /// Checks that this mask lies on a `width`×`height` grid.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming `what` when the sizes differ.
    pub fn check_size(&self, width: u32, height: u32, what: &str) -> Result<()> {
        if (self.width, self.height) != (width, height) {
            return Err(Error::inconsistent(
                what,
                format!("mask is {}x{} but the image is {width}x{height}", self.width, self.height),
            ));
        }
        Ok(())
    }

    /// Reads an 8-bit greyscale PNG: every non-zero pixel is set.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file when it is not an 8-bit single-channel PNG.
    pub fn read_png(path: &Path) -> Result<Self> {
        let g = read_grey8(path, "mask")?;
        let bools: Vec<bool> = g.data.iter().map(|&v| v != 0).collect();
        Self::from_bools(g.width, g.height, &bools)
    }

    /// Writes an 8-bit PNG, 255 where set and 0 elsewhere, atomically.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be written.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let mut data = vec![0u8; self.width as usize * self.height as usize];
        for (u, v) in self.pixels() {
            data[(v * self.width + u) as usize] = 255;
        }
        write_grey8(path, self.width, self.height, &data)
    }
}

/// Instance ids per pixel (0 = background), row-major, stored as a 16-bit PNG.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelImage {
    width: u32,
    height: u32,
    ids: Vec<u16>,
}

impl LabelImage {
    /// A label image from row-major ids.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when `ids` does not hold `width·height` values.
    pub fn from_ids(width: u32, height: u32, ids: Vec<u16>) -> Result<Self> {
        if ids.len() != width as usize * height as usize {
            return Err(Error::inconsistent(
                "label image",
                format!("{} ids for {width}x{height}", ids.len()),
            ));
        }
        Ok(Self { width, height, ids })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// All ids, row-major.
    pub fn as_slice(&self) -> &[u16] {
        &self.ids
    }

    /// The id at (u, v), or 0 outside the image.
    pub fn get(&self, u: u32, v: u32) -> u16 {
        if u >= self.width || v >= self.height { 0 } else { self.ids[(v * self.width + u) as usize] }
    }

    /// The distinct non-zero ids, ascending.
    pub fn instance_ids(&self) -> Vec<u16> {
        let mut seen = vec![false; u16::MAX as usize + 1];
        for &id in &self.ids {
            seen[id as usize] = true;
        }
        (1..=u16::MAX).filter(|&id| seen[id as usize]).collect()
    }

    /// The mask of one instance.
    pub fn mask(&self, id: u16) -> Mask {
        let mut m = Mask::new(self.width, self.height);
        for (i, _) in self.ids.iter().enumerate().filter(|(_, v)| **v == id) {
            m.words[i / 64] |= 1 << (i % 64);
        }
        m
    }

    /// Reads a 16-bit label PNG.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file when it is not a 16-bit single-channel PNG or is truncated.
    pub fn read_png(path: &Path) -> Result<Self> {
        let g = read_grey16(path, "label")?;
        Self::from_ids(g.width, g.height, g.data)
    }

    /// Writes a 16-bit label PNG atomically.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be written.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        write_grey16(path, self.width, self.height, &self.ids)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bounding_box_equals_the_brute_force_one_at_widths_that_split_words_and_that_do_not() {
        for (w, h) in [(10u32, 7u32), (64, 5), (128, 3), (97, 11), (640, 4)] {
            for seed in 0..20u64 {
                let mut m = Mask::new(w, h);
                // A few scattered pixels (a cheap deterministic hash of the seed picks them).
                let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
                for _ in 0..(seed % 10) {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    m.set((x % u64::from(w)) as u32, ((x >> 32) % u64::from(h)) as u32, true);
                }
                let px: Vec<(u32, u32)> = m.pixels().collect();
                let brute = (!px.is_empty()).then(|| PixelBox {
                    x0: px.iter().map(|p| p.0).min().unwrap_or(0),
                    y0: px.iter().map(|p| p.1).min().unwrap_or(0),
                    x1: px.iter().map(|p| p.0 + 1).max().unwrap_or(0),
                    y1: px.iter().map(|p| p.1 + 1).max().unwrap_or(0),
                });
                assert_eq!(m.bounding_box(), brute, "{w} x {h}, seed {seed}");
            }
        }
    }

    #[test]
    fn mask_bits_box_and_iou() -> Result<()> {
        let mut a = Mask::new(10, 7);
        for v in 2..5 {
            for u in 3..8 {
                a.set(u, v, true);
            }
        }
        assert_eq!(a.count(), 15);
        assert_eq!(a.bounding_box(), Some(PixelBox { x0: 3, y0: 2, x1: 8, y1: 5 }));
        assert_eq!(a.pixels().count(), 15);
        assert!(a.pixels().all(|(u, v)| (3..8).contains(&u) && (2..5).contains(&v)));
        let mut b = a.clone();
        for v in 2..5 {
            b.set(3, v, false);
        }
        assert!((a.iou(&b)? - 12.0 / 15.0).abs() < 1e-12);
        assert!(a.iou(&Mask::new(5, 5)).is_err());
        let bools = b.to_bools();
        assert_eq!(bools.iter().filter(|&&x| x).count(), 12);
        assert!(bools[2 * 10 + 4] && !bools[2 * 10 + 3]);
        assert_eq!(Mask::from_bools(10, 7, &bools)?, b);
        Ok(())
    }

    #[test]
    fn label_png_round_trip_and_masks() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("labels.png");
        let l = LabelImage::from_ids(4, 2, vec![0, 1, 1, 300, 0, 0, 300, 65535])?;
        l.write_png(&p)?;
        let back = LabelImage::read_png(&p)?;
        assert_eq!(back, l);
        assert_eq!(back.instance_ids(), vec![1, 300, 65535]);
        assert_eq!(back.mask(300).pixels().collect::<Vec<_>>(), vec![(3, 0), (2, 1)]);
        Ok(())
    }

    #[test]
    fn readers_reject_wrong_type_and_truncation() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let eight = dir.path().join("mask.png");
        let mut m = Mask::new(5, 3);
        m.set(1, 1, true);
        m.write_png(&eight)?;
        assert_eq!(Mask::read_png(&eight)?, m);
        let err = LabelImage::read_png(&eight).expect_err("8-bit").to_string();
        assert!(err.contains("mask.png") && err.contains("16-bit"), "{err}");
        let sixteen = dir.path().join("labels.png");
        LabelImage::from_ids(5, 3, vec![1; 15])?.write_png(&sixteen)?;
        let err = Mask::read_png(&sixteen).expect_err("16-bit").to_string();
        assert!(err.contains("8-bit"), "{err}");
        let bytes = std::fs::read(&sixteen).expect("read");
        let cut = dir.path().join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() - 20]).expect("write");
        assert!(LabelImage::read_png(&cut).is_err());
        assert!(LabelImage::from_ids(5, 3, vec![0; 14]).is_err());
        Ok(())
    }
}
