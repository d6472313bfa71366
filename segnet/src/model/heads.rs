//! The heads: the RPN's shared 3×3 convolution with objectness and box-delta outputs, the two-layer box head
//! with its classifier and regressor (one per cascade stage), and the FCN mask head.

use super::{Conv, Linear};
use crate::Result;
use crate::checkpoint::Weights;
use candle_core::Tensor;

/// Objectness logits and box deltas of one FPN level, flattened in anchor order (location-major).
#[derive(Debug, Clone)]
pub struct RpnLevelOutput {
    /// `H · W · A` logits.
    pub objectness: Vec<f32>,
    /// `H · W · A` deltas `(dx, dy, dw, dh)`.
    pub deltas: Vec<[f32; 4]>,
    /// Feature height.
    pub height: usize,
    /// Feature width.
    pub width: usize,
}

/// The region proposal network's head, shared by all levels.
#[derive(Debug, Clone)]
pub struct RpnHead {
    conv: Conv,
    cls: Conv,
    reg: Conv,
}

impl RpnHead {
    /// From `rpn.{conv,cls,reg}`.
    ///
    /// # Errors
    /// Missing weights, or a softmax objectness (2 channels per anchor), which is not supported.
    pub fn load(w: &Weights) -> Result<Self> {
        let conv = Conv::load(w, "rpn.conv", 1, 1)?;
        let cls = Conv::load(w, "rpn.cls", 1, 0)?;
        let reg = Conv::load(w, "rpn.reg", 1, 0)?;
        if reg.out_channels() != 4 * cls.out_channels() {
            return Err(w.mismatch("the RPN must have one sigmoid objectness and four deltas per anchor"));
        }
        Ok(RpnHead { conv, cls, reg })
    }

    /// Anchors per location.
    pub fn anchors_per_location(&self) -> usize {
        self.cls.out_channels()
    }

    /// Applies the head to one channel-last level `[1, H, W, C]`.
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward(&self, p: &Tensor) -> Result<RpnLevelOutput> {
        let t = self.conv.forward_relu(p)?;
        let (_, height, width, _) = t.dims4()?;
        // Channel-last outputs are already [H, W, A] and [H, W, A, 4].
        let objectness = self.cls.forward(&t)?.flatten_all()?.to_vec1::<f32>()?;
        let deltas_flat = self.reg.forward(&t)?.flatten_all()?.to_vec1::<f32>()?;
        let deltas = deltas_flat.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
        Ok(RpnLevelOutput { objectness, deltas, height, width })
    }
}

/// Class logits and box deltas of a batch of RoIs.
#[derive(Debug, Clone)]
pub struct BoxHeadOutput {
    /// `[K][classes + 1]` logits, background included (first in torchvision, last in mmdetection).
    pub logits: Vec<Vec<f32>>,
    /// `[K][4]` (class-agnostic) or `[K][4 · classes]` deltas.
    pub deltas: Vec<Vec<f32>>,
}

/// Two shared fully connected layers, a classifier and a box regressor (torchvision's `TwoMLPHead` +
/// `FastRCNNPredictor`, mmdetection's `Shared2FCBBoxHead`).
#[derive(Debug, Clone)]
pub struct BoxHead {
    fc1: Linear,
    fc2: Linear,
    cls: Linear,
    reg: Linear,
}

impl BoxHead {
    /// From `box.{stage}.{fc1,fc2,cls,reg}`.
    ///
    /// # Errors
    /// Missing weights.
    pub fn load(w: &Weights, stage: usize) -> Result<Self> {
        let p = format!("box.{stage}");
        Ok(BoxHead {
            fc1: Linear::load(w, &format!("{p}.fc1"))?,
            fc2: Linear::load(w, &format!("{p}.fc2"))?,
            cls: Linear::load(w, &format!("{p}.cls"))?,
            reg: Linear::load(w, &format!("{p}.reg"))?,
        })
    }

    /// Classifier outputs (classes + background).
    pub fn classifier_outputs(&self) -> usize {
        self.cls.out_features()
    }

    /// Regressor outputs (4 when class-agnostic).
    pub fn regressor_outputs(&self) -> usize {
        self.reg.out_features()
    }

    /// Flattened input features (channels · 7 · 7).
    pub fn in_features(&self) -> usize {
        self.fc1.in_features()
    }

    /// Applies the head to pooled features `[K, C, 7, 7]`.
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward(&self, pooled: &Tensor) -> Result<BoxHeadOutput> {
        let x = pooled.flatten_from(1)?;
        let x = self.fc1.forward_relu(&x)?;
        let x = self.fc2.forward_relu(&x)?;
        Ok(BoxHeadOutput {
            logits: self.cls.forward(&x)?.to_vec2()?,
            deltas: self.reg.forward(&x)?.to_vec2()?,
        })
    }
}

/// Four 3×3 convolutions with ReLU, a 2× transposed convolution with ReLU, and 1×1 logits per class.
#[derive(Debug, Clone)]
pub struct MaskHead {
    convs: Vec<Conv>,
    upsample_weight: Tensor,
    upsample_bias: Tensor,
    logits: Conv,
}

impl MaskHead {
    /// From `mask.{stage}.{conv0..3,upsample,logits}`.
    ///
    /// # Errors
    /// Missing weights.
    pub fn load(w: &Weights, stage: usize) -> Result<Self> {
        let p = format!("mask.{stage}");
        let mut convs = Vec::new();
        while w.contains(&format!("{p}.conv{}.weight", convs.len())) {
            convs.push(Conv::load(w, &format!("{p}.conv{}", convs.len()), 1, 1)?);
        }
        let upsample_weight = w.get(&format!("{p}.upsample.weight"))?;
        let (_, out, kh, kw) = upsample_weight.dims4()?;
        if (kh, kw) != (2, 2) {
            return Err(
                w.mismatch("the mask head's upsampling must be a 2×2 transposed convolution with stride 2")
            );
        }
        // [C, O, 2, 2] → [C, 2, 2, O] for the channel-last product.
        let upsample_weight = upsample_weight.permute((0, 2, 3, 1))?.contiguous()?;
        let upsample_bias = w.get_shaped(&format!("{p}.upsample.bias"), &[out])?;
        let logits = Conv::load(w, &format!("{p}.logits"), 1, 0)?;
        Ok(MaskHead { convs, upsample_weight, upsample_bias, logits })
    }

    /// Mask channels (classes, with background in torchvision).
    pub fn outputs(&self) -> usize {
        self.logits.out_channels()
    }

    /// Mask probabilities `[K, 28, 28, classes]` (sigmoid of the logits) from channel-last pooled features
    /// `[K, 14, 14, C]`.
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward(&self, pooled: &Tensor) -> Result<Tensor> {
        let mut x = pooled.clone();
        for c in &self.convs {
            x = c.forward_relu(&x)?;
        }
        let x = super::channel_last::deconv2x2(&x, &self.upsample_weight, &self.upsample_bias, true)?;
        Ok(candle_nn::ops::sigmoid(&self.logits.forward(&x)?)?)
    }
}
