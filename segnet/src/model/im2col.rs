//! im2col for channel-last convolutions: the patch of each output pixel as one row, `kh` runs of `kw·C` contiguous
//! input values (stride 1), zero outside the image, for a matrix product with the `[K, O]` weights.

use rayon::prelude::*;

/// Most floats in one im2col band (16 MB: larger bands measured no faster on a 2-core Xeon, smaller ones slower).
const BAND_FLOATS: usize = 4 << 20;

/// Sizes of one convolution.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Geometry {
    pub(crate) n: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) c: usize,
    pub(crate) kh: usize,
    pub(crate) kw: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
    pub(crate) oh: usize,
    pub(crate) ow: usize,
}

impl Geometry {
    /// The geometry of `x` `[N, H, W, C]` under a `[O, kh, kw, C]` kernel.
    pub(crate) fn of(x: &[usize], kernel: &[usize], stride: usize, pad: usize) -> candle_core::Result<Self> {
        let (&[n, h, w, c], &[_, kh, kw, ci]) = (x, kernel) else {
            candle_core::bail!("conv2d-nhwc: four-dimensional input and kernel expected");
        };
        let stride = stride.max(1);
        if ci != c {
            candle_core::bail!("conv2d-nhwc: input has {c} channels, weight {ci}");
        }
        if h + 2 * pad < kh || w + 2 * pad < kw {
            candle_core::bail!("conv2d-nhwc: {h}×{w} input too small for a {kh}×{kw} kernel");
        }
        let oh = (h + 2 * pad - kh) / stride + 1;
        let ow = (w + 2 * pad - kw) / stride + 1;
        Ok(Geometry { n, h, w, c, kh, kw, stride, pad, oh, ow })
    }

    /// Values in one patch (`kh · kw · C`).
    pub(crate) fn patch(&self) -> usize {
        self.kh * self.kw * self.c
    }

    /// Output pixels (`N · OH · OW`).
    pub(crate) fn pixels(&self) -> usize {
        self.n * self.oh * self.ow
    }

    /// Whether the convolution is a plain matrix product (1×1, stride 1, no padding).
    pub(crate) fn is_pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.stride == 1 && self.pad == 0
    }

    /// Output pixels per im2col band.
    pub(crate) fn band(&self) -> usize {
        (BAND_FLOATS / self.patch().max(1)).max(1)
    }
}

/// The patches of output pixels `p0..p0 + col.len() / patch` into `col` (`[len, kh·kw·C]`, zero outside the image).
pub(crate) fn im2col(x: &[f32], g: &Geometry, p0: usize, col: &mut [f32]) {
    col.par_chunks_mut(g.patch()).enumerate().for_each(|(i, patch)| patch_of(x, g, p0 + i, patch));
}

/// The patch (`kh·kw·C` values, zero outside the image) of output pixel `q`.
pub(crate) fn patch_of(x: &[f32], g: &Geometry, q: usize, patch: &mut [f32]) {
    let Geometry { h, w, c, kh, kw, stride, pad, oh, ow, .. } = *g;
    let (b, oy, ox) = (q / (oh * ow), (q / ow) % oh, q % ow);
    let image = &x[b * h * w * c..(b + 1) * h * w * c];
    for ky in 0..kh {
        let dst = &mut patch[ky * kw * c..(ky + 1) * kw * c];
        let iy = (oy * stride + ky) as isize - pad as isize;
        if iy < 0 || iy >= h as isize {
            dst.fill(0.0);
            continue;
        }
        let row = &image[iy as usize * w * c..(iy as usize + 1) * w * c];
        let ix0 = (ox * stride) as isize - pad as isize;
        if ix0 >= 0 && ix0 as usize + kw <= w {
            // The whole run of kw pixels lies inside the row: one copy.
            let a = ix0 as usize * c;
            copy_run(dst, &row[a..a + kw * c]);
            continue;
        }
        for kx in 0..kw {
            let ix = ix0 + kx as isize;
            let d = &mut dst[kx * c..(kx + 1) * c];
            if ix < 0 || ix >= w as isize {
                d.fill(0.0);
            } else {
                copy_run(d, &row[ix as usize * c..(ix as usize + 1) * c]);
            }
        }
    }
}

/// `dst.copy_from_slice(src)` for the short runs of a patch row (the stem's 7 × 3 floats, 3 × 16 in the first
/// stage): eight floats at a time by fixed-size moves that the compiler inlines, where `copy_from_slice` calls
/// `memcpy` once per run; long runs go to `memcpy`.
#[inline]
fn copy_run(dst: &mut [f32], src: &[f32]) {
    const LANES: usize = 8;
    if dst.len() >= 16 * LANES || dst.len() != src.len() {
        dst.copy_from_slice(src);
        return;
    }
    let mut d = dst.chunks_exact_mut(LANES);
    let mut s = src.chunks_exact(LANES);
    for (d, s) in (&mut d).zip(&mut s) {
        if let (Ok(d), Ok(s)) = (<&mut [f32; LANES]>::try_from(d), <&[f32; LANES]>::try_from(s)) {
            *d = *s;
        }
    }
    for (d, s) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *d = *s;
    }
}
