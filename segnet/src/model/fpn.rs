//! The feature pyramid (FPN): lateral 1×1 convolutions, a nearest-neighbour top-down path, 3×3 output
//! convolutions, and P6 by max pooling P5 with stride 2 (torchvision's `LastLevelMaxPool`, mmdetection's
//! `num_outs=5` without extra convolutions).

use super::Conv;
use crate::Result;
use crate::checkpoint::Weights;
use candle_core::Tensor;

/// FPN over C2–C5, giving P2–P6.
#[derive(Debug, Clone)]
pub struct Fpn {
    lateral: Vec<Conv>,
    output: Vec<Conv>,
}

impl Fpn {
    /// From `fpn.lateral.{0..3}` and `fpn.output.{0..3}`.
    ///
    /// # Errors
    /// Missing weights.
    pub fn load(w: &Weights) -> Result<Self> {
        let n = w.count_children("fpn.lateral").max(1);
        let lateral =
            (0..n).map(|i| Conv::load(w, &format!("fpn.lateral.{i}"), 1, 0)).collect::<Result<Vec<_>>>()?;
        let output =
            (0..n).map(|i| Conv::load(w, &format!("fpn.output.{i}"), 1, 1)).collect::<Result<Vec<_>>>()?;
        Ok(Fpn { lateral, output })
    }

    /// Output channels (256 in the released models).
    pub fn channels(&self) -> usize {
        self.output[0].out_channels()
    }

    /// Input channels of each lateral convolution.
    pub fn in_channels(&self) -> Vec<usize> {
        self.lateral.iter().map(Conv::in_channels).collect()
    }

    /// P2–P6 from C2–C5 (channel-last).
    ///
    /// # Errors
    /// Shape mismatch (a backbone of other widths than the FPN's).
    pub fn forward(&self, c: &[Tensor]) -> Result<Vec<Tensor>> {
        let n = self.lateral.len();
        let mut last = self.lateral[n - 1].forward(&c[n - 1])?;
        let mut out = vec![self.output[n - 1].forward(&last)?];
        for i in (0..n - 1).rev() {
            let lateral = self.lateral[i].forward(&c[i])?;
            last = super::channel_last::add_upsampled(&lateral, &last)?;
            out.insert(0, self.output[i].forward(&last)?);
        }
        let p6 = super::channel_last::subsample2(&out[n - 1])?;
        out.push(p6);
        Ok(out)
    }
}
