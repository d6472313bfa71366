//! The FPN's top-down step: a lateral map plus the coarser map upsampled to it (nearest), channel-last, and its
//! backward pass.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{slice, values};

/// `lateral + nearest_upsample(top)` to the lateral's size (PyTorch's `interpolate(mode="nearest")`: source index
/// `floor(dst · in / out)`), channel-last.
#[derive(Debug, Clone, Copy)]
pub struct AddUpsampled;

impl CustomOp2 for AddUpsampled {
    fn name(&self) -> &'static str {
        "add-upsampled-nhwc"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let lat = slice(s1, l1, "lateral")?;
        let top = slice(s2, l2, "top-down")?;
        let (n, h, w, c) = l1.shape().dims4()?;
        let (n2, th, tw, c2) = l2.shape().dims4()?;
        if n != n2 || c != c2 || th == 0 || tw == 0 {
            candle_core::bail!("add-upsampled: shapes {:?} and {:?}", l1.shape(), l2.shape());
        }
        let (sy, sx) = (th as f32 / h as f32, tw as f32 / w as f32);
        let mut out = lat.to_vec();
        out.par_chunks_mut(w * c).enumerate().for_each(|(r, dst)| {
            let (b, y) = (r / h, r % h);
            let ty = ((y as f32 * sy) as usize).min(th - 1);
            for x in 0..w {
                let tx = ((x as f32 * sx) as usize).min(tw - 1);
                let src = &top[((b * th + ty) * tw + tx) * c..][..c];
                for (d, v) in dst[x * c..(x + 1) * c].iter_mut().zip(src) {
                    *d += v;
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
    fn bwd(
        &self,
        lateral: &Tensor,
        top: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (gl, gt) = backward(lateral, top, grad)?;
        Ok((Some(gl), Some(gt)))
    }
}

/// Applies [`AddUpsampled`].
///
/// # Errors
/// Shape mismatch.
pub fn add_upsampled(lateral: &Tensor, top: &Tensor) -> candle_core::Result<Tensor> {
    lateral.contiguous()?.apply_op2_no_bwd(&top.contiguous()?, &AddUpsampled)
}

/// Gradients of `lateral + nearest_upsample(top)`: the lateral's is the output's; the top's sums the output
/// pixels each top pixel was copied to.
///
/// # Errors
/// Shape mismatch.
pub(super) fn backward(lateral: &Tensor, top: &Tensor, grad: &Tensor) -> Result<(Tensor, Tensor)> {
    let (n, h, w, c) = lateral.dims4()?;
    let (_, th, tw, _) = top.dims4()?;
    let gv = values(grad)?;
    let (sy, sx) = (th as f32 / h as f32, tw as f32 / w as f32);
    let mut gt = vec![0.0f32; n * th * tw * c];
    for b in 0..n {
        for y in 0..h {
            let ty = ((y as f32 * sy) as usize).min(th - 1);
            for xx in 0..w {
                let tx = ((xx as f32 * sx) as usize).min(tw - 1);
                let src = &gv[((b * h + y) * w + xx) * c..][..c];
                let at = ((b * th + ty) * tw + tx) * c;
                for (d, v) in gt[at..at + c].iter_mut().zip(src) {
                    *d += v;
                }
            }
        }
    }
    Ok((grad.clone(), Tensor::from_vec(gt, top.dims(), top.device())?))
}
