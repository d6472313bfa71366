//! Convolution of a channel-last map by im2col and faer's matrix product, in cache-sized tiles for narrow
//! layers, with bias and ReLU fused; and its backward pass.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::{bias_relu, column_sums, gemm, slice, through_relu, values};
use crate::model::im2col::{Geometry, im2col, patch_of};

/// Most floats of patches in one tile of [`conv_tiled`] (256 KB, half a core's L2 cache).
const TILE_FLOATS: usize = 64 << 10;

/// Largest weight (`kh·kw·C × O` floats, 256 KB) of a convolution run in cache-sized tiles rather than whole
/// bands: the compact model's layers (64 → 64 channels: 36,864), not the released models' 256-channel ones. On one
/// 640 × 480 frame of the compact model (2-core Xeon, best of 5, three runs): trunk + FPN 46–49 ms by bands,
/// 35–45 by tiles; RPN heads 13–17 against 11–14.
const TILED_WEIGHT_FLOATS: usize = 64 << 10;

/// `y = relu?(conv(x, w) + b)` for `x` `[N, H, W, C]`, `w` `[O, kh, kw, C]`, `b` `[O]`; `y` `[N, OH, OW, O]`.
#[derive(Debug, Clone, Copy)]
pub struct Conv2dNhwc {
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (both axes).
    pub padding: usize,
    /// Apply ReLU to the output.
    pub relu: bool,
}

impl CustomOp3 for Conv2dNhwc {
    fn name(&self) -> &'static str {
        "conv2d-nhwc"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s1, l1, "conv input")?;
        let w = slice(s2, l2, "conv weight")?;
        let bias = slice(s3, l3, "conv bias")?;
        let geometry = Geometry::of(l1.dims(), l2.dims(), self.stride, self.padding)?;
        let o = l2.dims()[0];
        if bias.len() != o {
            candle_core::bail!("conv2d-nhwc: {o} filters but {} biases", bias.len());
        }
        let mut out = vec![0.0f32; geometry.pixels() * o];
        conv(x, w, o, &geometry, &mut out);
        bias_relu(&mut out, bias, self.relu);
        Ok((CpuStorage::F32(out), Shape::from((geometry.n, geometry.oh, geometry.ow, o))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (gx, gw, gb) = backward(x, w, res, grad, self.stride, self.padding, self.relu)?;
        Ok((Some(gx), Some(gw), Some(gb)))
    }
}

/// The convolution in tiles of output pixels whose patches fit the core's cache, one tile per task, each
/// patched and multiplied on its own thread: for narrow layers, whose whole-band patches are written to memory
/// and read back for a product too small to hide that.
fn conv_tiled(x: &[f32], wt: MatRef<'_, f32>, o: usize, g: &Geometry, out: &mut [f32]) {
    let k = g.patch();
    let tile = (TILE_FLOATS / k.max(1)).max(16);
    out.par_chunks_mut(tile * o).enumerate().for_each_init(
        || vec![0.0f32; tile * k],
        |col, (t, out)| {
            let len = out.len() / o;
            let col = &mut col[..len * k];
            for (i, patch) in col.chunks_exact_mut(k).enumerate() {
                patch_of(x, g, t * tile + i, patch);
            }
            gemm(
                MatMut::from_row_major_slice_mut(out, len, o),
                MatRef::from_row_major_slice(col, len, k),
                wt,
                Par::Seq,
            );
        },
    );
}

fn conv(x: &[f32], weight: &[f32], o: usize, g: &Geometry, out: &mut [f32]) {
    let (k, pixels, c) = (g.patch(), g.pixels(), g.c);
    // [K, O] view of the [O, K] weights.
    let wt = MatRef::from_row_major_slice(weight, o, k).transpose();
    if g.is_pointwise() {
        gemm(
            MatMut::from_row_major_slice_mut(out, pixels, o),
            MatRef::from_row_major_slice(x, pixels, c),
            wt,
            Par::rayon(0),
        );
        return;
    }
    if k * o <= TILED_WEIGHT_FLOATS {
        conv_tiled(x, wt, o, g, out);
        return;
    }
    let band = g.band();
    let mut col = vec![0.0f32; band.min(pixels) * k];
    let mut p0 = 0;
    while p0 < pixels {
        let p1 = (p0 + band).min(pixels);
        let len = p1 - p0;
        im2col(x, g, p0, &mut col[..len * k]);
        gemm(
            MatMut::from_row_major_slice_mut(&mut out[p0 * o..p1 * o], len, o),
            MatRef::from_row_major_slice(&col[..len * k], len, k),
            wt,
            Par::rayon(0),
        );
        p0 = p1;
    }
}

/// Applies [`Conv2dNhwc`].
///
/// # Errors
/// Shape mismatch.
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    padding: usize,
    relu: bool,
) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &Conv2dNhwc { stride, padding, relu })
}

/// Gradients of `relu?(conv(x, w) + b)` (channel-last `x` `[N, H, W, C]`, `w` `[O, kh, kw, C]`): input, weight,
/// bias.
///
/// # Errors
/// Shape mismatch.
pub(super) fn backward(
    x: &Tensor,
    w: &Tensor,
    res: &Tensor,
    grad: &Tensor,
    stride: usize,
    padding: usize,
    relu: bool,
) -> Result<(Tensor, Tensor, Tensor)> {
    let g = Geometry::of(x.dims(), w.dims(), stride, padding)?;
    let o = w.dims()[0];
    let gout = through_relu(grad, res, relu)?;
    let xv = values(x)?;
    let wv = values(w)?;
    let (k, pixels) = (g.patch(), g.pixels());
    let grad_b = column_sums(&gout, o);
    let mut grad_w = vec![0.0f32; o * k];
    let mut grad_x = vec![0.0f32; xv.len()];
    let w_ok = MatRef::from_row_major_slice(&wv, o, k);
    if g.is_pointwise() {
        // grad_w [O, C] = gᵀ · x; grad_x [P, C] = g · w.
        gemm(
            MatMut::from_row_major_slice_mut(&mut grad_w, o, k),
            MatRef::from_row_major_slice(&gout, pixels, o).transpose(),
            MatRef::from_row_major_slice(&xv, pixels, k),
            Par::rayon(0),
        );
        gemm(
            MatMut::from_row_major_slice_mut(&mut grad_x, pixels, k),
            MatRef::from_row_major_slice(&gout, pixels, o),
            w_ok,
            Par::rayon(0),
        );
    } else {
        let band = g.band();
        let mut col = vec![0.0f32; band.min(pixels) * k];
        let mut p0 = 0;
        while p0 < pixels {
            let p1 = (p0 + band).min(pixels);
            let len = p1 - p0;
            let g_band = MatRef::from_row_major_slice(&gout[p0 * o..p1 * o], len, o);
            im2col(&xv, &g, p0, &mut col[..len * k]);
            faer::linalg::matmul::matmul(
                MatMut::from_row_major_slice_mut(&mut grad_w, o, k),
                Accum::Add,
                g_band.transpose(),
                MatRef::from_row_major_slice(&col[..len * k], len, k),
                1.0,
                Par::rayon(0),
            );
            // The patches' gradients, then added back where each patch came from (col2im).
            gemm(MatMut::from_row_major_slice_mut(&mut col[..len * k], len, k), g_band, w_ok, Par::rayon(0));
            col2im_add(&col[..len * k], &g, p0, &mut grad_x);
            p0 = p1;
        }
    }
    let dev = x.device();
    Ok((
        Tensor::from_vec(grad_x, x.dims(), dev)?,
        Tensor::from_vec(grad_w, w.dims(), dev)?,
        Tensor::from_vec(grad_b, o, dev)?,
    ))
}

/// Adds each patch gradient of `col` (output pixels from `p0`) to the input pixels it was read from.
fn col2im_add(col: &[f32], g: &Geometry, p0: usize, grad_x: &mut [f32]) {
    let Geometry { h, w, c, kh, kw, stride, pad, oh, ow, .. } = *g;
    let k = g.patch();
    for (i, patch) in col.chunks_exact(k).enumerate() {
        let q = p0 + i;
        let (b, oy, ox) = (q / (oh * ow), (q / ow) % oh, q % ow);
        for ky in 0..kh {
            let iy = (oy * stride + ky) as isize - pad as isize;
            if iy < 0 || iy >= h as isize {
                continue;
            }
            for kx in 0..kw {
                let ix = (ox * stride + kx) as isize - pad as isize;
                if ix < 0 || ix >= w as isize {
                    continue;
                }
                let at = ((b * h + iy as usize) * w + ix as usize) * c;
                let src = &patch[(ky * kw + kx) * c..(ky * kw + kx + 1) * c];
                for (d, v) in grad_x[at..at + c].iter_mut().zip(src) {
                    *d += v;
                }
            }
        }
    }
}
