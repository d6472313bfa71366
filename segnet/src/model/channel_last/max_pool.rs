//! Max pooling 3×3, stride 2, padding 1, channel-last (the ResNet stem's), and its backward pass.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{slice, values};

/// Max pooling 3×3, stride 2, padding 1 (with −∞ padding, as PyTorch), channel-last.
#[derive(Debug, Clone, Copy)]
pub struct MaxPool3x3s2;

impl CustomOp1 for MaxPool3x3s2 {
    fn name(&self) -> &'static str {
        "maxpool3x3s2-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "max pool input")?;
        let (n, h, w, c) = l.shape().dims4()?;
        let (oh, ow) = ((h + 2 - 3) / 2 + 1, (w + 2 - 3) / 2 + 1);
        let mut out = vec![f32::NEG_INFINITY; n * oh * ow * c];
        out.par_chunks_mut(ow * c).enumerate().for_each(|(r, dst)| {
            let (b, oy) = (r / oh, r % oh);
            for ky in 0..3 {
                let iy = (2 * oy + ky) as isize - 1;
                if iy < 0 || iy >= h as isize {
                    continue;
                }
                let row = &x[(b * h + iy as usize) * w * c..(b * h + iy as usize + 1) * w * c];
                for ox in 0..ow {
                    for kx in 0..3 {
                        let ix = (2 * ox + kx) as isize - 1;
                        if ix < 0 || ix >= w as isize {
                            continue;
                        }
                        let src = &row[ix as usize * c..(ix as usize + 1) * c];
                        for (d, v) in dst[ox * c..(ox + 1) * c].iter_mut().zip(src) {
                            *d = d.max(*v);
                        }
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, oh, ow, c))))
    }
    fn bwd(&self, x: &Tensor, res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(backward(x, res, grad)?))
    }
}

/// Applies [`MaxPool3x3s2`].
///
/// # Errors
/// Shape mismatch.
pub fn max_pool_3x3_s2(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&MaxPool3x3s2)
}

/// Gradient of 3×3 / stride 2 / padding 1 max pooling: each output's gradient goes to the first input of its
/// window that holds the maximum (PyTorch's choice).
///
/// # Errors
/// Shape mismatch.
pub(super) fn backward(x: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Tensor> {
    let (n, h, w, c) = x.dims4()?;
    let (_, oh, ow, _) = res.dims4()?;
    let xv = values(x)?;
    let rv = values(res)?;
    let gv = values(grad)?;
    let mut out = vec![0.0f32; xv.len()];
    for b in 0..n {
        for oy in 0..oh {
            for ox in 0..ow {
                let o_at = ((b * oh + oy) * ow + ox) * c;
                for ch in 0..c {
                    let target = rv[o_at + ch];
                    'window: for ky in 0..3 {
                        let iy = (2 * oy + ky) as isize - 1;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for kx in 0..3 {
                            let ix = (2 * ox + kx) as isize - 1;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            let at = ((b * h + iy as usize) * w + ix as usize) * c + ch;
                            if xv[at] == target {
                                out[at] += gv[o_at + ch];
                                break 'window;
                            }
                        }
                    }
                }
            }
        }
    }
    Tensor::from_vec(out, x.dims(), x.device())
}
