//! The mask head's 2×2 transposed convolution with stride 2, channel-last, and its backward pass.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use faer::{MatMut, MatRef, Par};
use rayon::prelude::*;

use super::{column_sums, gemm, slice, through_relu, values};

/// `y = relu?(conv_transpose(x, w) + b)` for a 2×2 kernel with stride 2, no padding (the mask head's upsampling):
/// `x` `[N, H, W, C]`, `w` `[C, 2, 2, O]` (PyTorch's `[C, O, 2, 2]` reordered), output `[N, 2H, 2W, O]`.
#[derive(Debug, Clone, Copy)]
pub struct Deconv2x2Nhwc {
    /// Apply ReLU to the output.
    pub relu: bool,
}

impl CustomOp3 for Deconv2x2Nhwc {
    fn name(&self) -> &'static str {
        "deconv2x2-nhwc"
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
        let x = slice(s1, l1, "deconv input")?;
        let w = slice(s2, l2, "deconv weight")?;
        let bias = slice(s3, l3, "deconv bias")?;
        let (n, h, wd, c) = l1.shape().dims4()?;
        let (ci, kh, kw, o) = l2.shape().dims4()?;
        if ci != c || kh != 2 || kw != 2 || bias.len() != o {
            candle_core::bail!("deconv2x2-nhwc: needs a [C, 2, 2, O] kernel for {c} channels");
        }
        let pixels = n * h * wd;
        let mut tmp = vec![0.0f32; pixels * 4 * o];
        gemm(
            MatMut::from_row_major_slice_mut(&mut tmp, pixels, 4 * o),
            MatRef::from_row_major_slice(x, pixels, c),
            MatRef::from_row_major_slice(w, c, 4 * o),
            Par::rayon(0),
        );
        let (oh, ow) = (2 * h, 2 * wd);
        let mut out = vec![0.0f32; n * oh * ow * o];
        // Output row (b, Y) gathers from input row (b, Y / 2), tap dy = Y % 2.
        out.par_chunks_mut(ow * o).enumerate().for_each(|(r, dst)| {
            let (b, yy) = (r / oh, r % oh);
            let (y, dy) = (yy / 2, yy % 2);
            for xx in 0..ow {
                let (xi, dx) = (xx / 2, xx % 2);
                let src = &tmp[((b * h + y) * wd + xi) * 4 * o + (dy * 2 + dx) * o..][..o];
                for ((d, s), bb) in dst[xx * o..(xx + 1) * o].iter_mut().zip(src).zip(bias) {
                    let v = s + bb;
                    *d = if self.relu && v < 0.0 { 0.0 } else { v };
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, oh, ow, o))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (gx, gw, gb) = backward(x, w, res, grad, self.relu)?;
        Ok((Some(gx), Some(gw), Some(gb)))
    }
}

/// Applies [`Deconv2x2Nhwc`].
///
/// # Errors
/// Shape mismatch.
pub fn deconv2x2(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &Deconv2x2Nhwc { relu })
}

/// Gradients of `relu?(conv_transpose_2x2_stride2(x, w) + b)` (`x` `[N, H, W, C]`, `w` `[C, 2, 2, O]`).
///
/// # Errors
/// Shape mismatch.
pub(super) fn backward(
    x: &Tensor,
    w: &Tensor,
    res: &Tensor,
    grad: &Tensor,
    relu: bool,
) -> Result<(Tensor, Tensor, Tensor)> {
    let (n, h, wd, c) = x.dims4()?;
    let o = w.dims4()?.3;
    let gout = through_relu(grad, res, relu)?;
    let grad_b = column_sums(&gout, o);
    let pixels = n * h * wd;
    // Gather the output gradient back into [P, 4·O] (tap dy·2 + dx of input pixel (b, y, x)).
    let mut gt = vec![0.0f32; pixels * 4 * o];
    for (p, dst) in gt.chunks_exact_mut(4 * o).enumerate() {
        let (b, y, xx) = (p / (h * wd), (p / wd) % h, p % wd);
        for dy in 0..2 {
            for dx in 0..2 {
                let at = ((b * 2 * h + 2 * y + dy) * 2 * wd + 2 * xx + dx) * o;
                dst[(dy * 2 + dx) * o..(dy * 2 + dx + 1) * o].copy_from_slice(&gout[at..at + o]);
            }
        }
    }
    let xv = values(x)?;
    let wv = values(w)?;
    let mut grad_x = vec![0.0f32; pixels * c];
    let mut grad_w = vec![0.0f32; c * 4 * o];
    let gt_m = MatRef::from_row_major_slice(&gt, pixels, 4 * o);
    gemm(
        MatMut::from_row_major_slice_mut(&mut grad_x, pixels, c),
        gt_m,
        MatRef::from_row_major_slice(&wv, c, 4 * o).transpose(),
        Par::rayon(0),
    );
    gemm(
        MatMut::from_row_major_slice_mut(&mut grad_w, c, 4 * o),
        MatRef::from_row_major_slice(&xv, pixels, c).transpose(),
        gt_m,
        Par::rayon(0),
    );
    let dev = x.device();
    Ok((
        Tensor::from_vec(grad_x, x.dims(), dev)?,
        Tensor::from_vec(grad_w, w.dims(), dev)?,
        Tensor::from_vec(grad_b, o, dev)?,
    ))
}
