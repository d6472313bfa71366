//! Every second row and column of a channel-last map (the FPN's P6), and its backward pass.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

use super::{slice, values};

/// Every second row and column (max pooling with a 1×1 kernel and stride 2: the FPN's P6), channel-last.
#[derive(Debug, Clone, Copy)]
pub struct Subsample2;

impl CustomOp1 for Subsample2 {
    fn name(&self) -> &'static str {
        "subsample2-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "subsample input")?;
        let (n, h, w, c) = l.shape().dims4()?;
        let (oh, ow) = (h.div_ceil(2), w.div_ceil(2));
        let mut out = Vec::with_capacity(n * oh * ow * c);
        for b in 0..n {
            for y in 0..oh {
                for xx in 0..ow {
                    let at = ((b * h + 2 * y) * w + 2 * xx) * c;
                    out.extend_from_slice(&x[at..at + c]);
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((n, oh, ow, c))))
    }
    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(backward(x, grad)?))
    }
}

/// Applies [`Subsample2`].
///
/// # Errors
/// Shape mismatch.
pub fn subsample2(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&Subsample2)
}

/// Gradient of taking every second row and column: the output's gradient at the even positions, zero elsewhere.
///
/// # Errors
/// Shape mismatch.
pub(super) fn backward(x: &Tensor, grad: &Tensor) -> Result<Tensor> {
    let (n, h, w, c) = x.dims4()?;
    let (_, oh, ow, _) = grad.dims4()?;
    let gv = values(grad)?;
    let mut out = vec![0.0f32; n * h * w * c];
    for b in 0..n {
        for y in 0..oh {
            for xx in 0..ow {
                let at = ((b * h + 2 * y) * w + 2 * xx) * c;
                out[at..at + c].copy_from_slice(&gv[((b * oh + y) * ow + xx) * c..][..c]);
            }
        }
    }
    Tensor::from_vec(out, x.dims(), x.device())
}
