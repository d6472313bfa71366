//! ResNet backbones (torchvision's v1.5 layout: the stride sits on the 3×3 convolution of a bottleneck) with
//! frozen BatchNorm, as detection checkpoints hold them. Depth and widths are read from the checkpoint.

use super::Conv;
use crate::Result;
use crate::checkpoint::Weights;
use candle_core::Tensor;

/// One residual block.
#[derive(Debug, Clone)]
enum Block {
    /// Two 3×3 convolutions (ResNet-18/34).
    Basic { conv1: Conv, conv2: Conv, downsample: Option<Conv> },
    /// 1×1, 3×3, 1×1 (ResNet-50/101).
    Bottleneck { conv1: Conv, conv2: Conv, conv3: Conv, downsample: Option<Conv> },
}

impl Block {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (out, downsample) = match self {
            Block::Basic { conv1, conv2, downsample } => {
                (conv2.forward(&conv1.forward(x)?.relu()?)?, downsample)
            }
            Block::Bottleneck { conv1, conv2, conv3, downsample } => {
                let y = conv1.forward(x)?.relu()?;
                let y = conv2.forward(&y)?.relu()?;
                (conv3.forward(&y)?, downsample)
            }
        };
        let identity = match downsample {
            Some(d) => d.forward(x)?,
            None => x.clone(),
        };
        Ok(super::gemm_ops::add_relu(&out, &identity)?)
    }
}

/// A ResNet trunk returning the outputs of its four stages (C2–C5, strides 4–32).
#[derive(Debug, Clone)]
pub struct ResNet {
    stem: Conv,
    stages: Vec<Vec<Block>>,
}

impl ResNet {
    /// Builds the trunk from `backbone.*`; block type and count per stage come from the keys.
    ///
    /// # Errors
    /// Missing weights, or no stages.
    pub fn load(w: &Weights) -> Result<Self> {
        let stem = Conv::load_with_frozen_bn(w, "backbone.conv1", "backbone.bn1", 2, 3)?;
        let mut stages = Vec::new();
        for s in 1..=4 {
            let prefix = format!("backbone.layer{s}");
            let n = w.count_children(&prefix);
            if n == 0 {
                let _ = w.get(&format!("{prefix}.0.conv1.weight"))?;
            }
            let first_stride = if s == 1 { 1 } else { 2 };
            let mut blocks = Vec::with_capacity(n);
            for b in 0..n {
                let p = format!("{prefix}.{b}");
                let stride = if b == 0 { first_stride } else { 1 };
                let downsample = if w.contains(&format!("{p}.downsample.0.weight")) {
                    Some(Conv::load_with_frozen_bn(
                        w,
                        &format!("{p}.downsample.0"),
                        &format!("{p}.downsample.1"),
                        stride,
                        0,
                    )?)
                } else {
                    None
                };
                let block = if w.contains(&format!("{p}.conv3.weight")) {
                    Block::Bottleneck {
                        conv1: Conv::load_with_frozen_bn(
                            w,
                            &format!("{p}.conv1"),
                            &format!("{p}.bn1"),
                            1,
                            0,
                        )?,
                        conv2: Conv::load_with_frozen_bn(
                            w,
                            &format!("{p}.conv2"),
                            &format!("{p}.bn2"),
                            stride,
                            1,
                        )?,
                        conv3: Conv::load_with_frozen_bn(
                            w,
                            &format!("{p}.conv3"),
                            &format!("{p}.bn3"),
                            1,
                            0,
                        )?,
                        downsample,
                    }
                } else {
                    Block::Basic {
                        conv1: Conv::load_with_frozen_bn(
                            w,
                            &format!("{p}.conv1"),
                            &format!("{p}.bn1"),
                            stride,
                            1,
                        )?,
                        conv2: Conv::load_with_frozen_bn(
                            w,
                            &format!("{p}.conv2"),
                            &format!("{p}.bn2"),
                            1,
                            1,
                        )?,
                        downsample,
                    }
                };
                blocks.push(block);
            }
            stages.push(blocks);
        }
        Ok(ResNet { stem, stages })
    }

    /// Blocks per stage (`[3, 4, 6, 3]` for ResNet-50).
    pub fn depths(&self) -> Vec<usize> {
        self.stages.iter().map(Vec::len).collect()
    }

    /// C2–C5 (channel-last) of a `[1, H, W, 3]` input.
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        let mut x = super::channel_last::max_pool_3x3_s2(&self.stem.forward_relu(x)?)?;
        let mut out = Vec::with_capacity(4);
        for stage in &self.stages {
            for block in stage {
                x = block.forward(&x)?;
            }
            out.push(x.clone());
        }
        Ok(out)
    }
}
