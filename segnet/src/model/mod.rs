//! The network's layers in candle, built from a [`Weights`](crate::checkpoint::Weights) store.

pub mod fpn;
pub mod gemm_ops;
pub mod heads;
pub mod resnet;

use crate::Result;
use crate::checkpoint::Weights;
use candle_core::{D, Tensor};

/// A 2-D convolution with an optional bias (a frozen BatchNorm folded in, when built with one).
#[derive(Debug, Clone)]
pub struct Conv {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    padding: usize,
}

impl Conv {
    /// A convolution from `name.weight` and, when present, `name.bias`.
    ///
    /// # Errors
    /// A missing weight.
    pub fn load(w: &Weights, name: &str, stride: usize, padding: usize) -> Result<Self> {
        let weight = w.get(&format!("{name}.weight"))?;
        let bias_key = format!("{name}.bias");
        let out = weight.dim(0)?;
        let bias = if w.contains(&bias_key) {
            w.get_shaped(&bias_key, &[out])?
        } else {
            Tensor::zeros(out, candle_core::DType::F32, weight.device())?
        };
        Ok(Conv { weight: weight.contiguous()?, bias, stride, padding })
    }

    /// A bias-free convolution `conv` followed by the frozen BatchNorm `bn` (torchvision's `FrozenBatchNorm2d`,
    /// eps 1e-5), folded into one convolution: `w·γ/√(σ²+ε)`, bias `β − μ·γ/√(σ²+ε)`.
    ///
    /// # Errors
    /// Missing or mis-shaped weights.
    pub fn load_with_frozen_bn(
        w: &Weights,
        conv: &str,
        bn: &str,
        stride: usize,
        padding: usize,
    ) -> Result<Self> {
        let weight = w.get(&format!("{conv}.weight"))?;
        let out = weight.dim(0)?;
        let gamma = w.get_shaped(&format!("{bn}.weight"), &[out])?;
        let beta = w.get_shaped(&format!("{bn}.bias"), &[out])?;
        let mean = w.get_shaped(&format!("{bn}.running_mean"), &[out])?;
        let var = w.get_shaped(&format!("{bn}.running_var"), &[out])?;
        let scale = gamma.mul(&(var + 1e-5)?.sqrt()?.recip()?)?;
        let weight = weight.broadcast_mul(&scale.reshape((out, 1, 1, 1))?)?.contiguous()?;
        let bias = beta.sub(&mean.mul(&scale)?)?;
        Ok(Conv { weight, bias, stride, padding })
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.weight.dims()[0]
    }

    /// Input channels.
    pub fn in_channels(&self) -> usize {
        self.weight.dims()[1]
    }

    /// Applies the convolution to `[N, C, H, W]`.
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(gemm_ops::conv2d_gemm(x, &self.weight, &self.bias, self.stride, self.padding, false)?)
    }

    /// The convolution followed by ReLU (fused).
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        Ok(gemm_ops::conv2d_gemm(x, &self.weight, &self.bias, self.stride, self.padding, true)?)
    }
}

/// A fully connected layer `y = x·Wᵀ + b`.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    /// From `name.weight` (`[out, in]`) and `name.bias`.
    ///
    /// # Errors
    /// Missing weights.
    pub fn load(w: &Weights, name: &str) -> Result<Self> {
        let weight = w.get(&format!("{name}.weight"))?;
        let out = weight.dim(0)?;
        let bias = w.get_shaped(&format!("{name}.bias"), &[out])?;
        Ok(Linear { weight: weight.contiguous()?, bias })
    }

    /// Output features.
    pub fn out_features(&self) -> usize {
        self.weight.dims()[0]
    }

    /// Input features.
    pub fn in_features(&self) -> usize {
        self.weight.dims()[1]
    }

    /// Applies the layer to `[K, in]`.
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(gemm_ops::linear_gemm(x, &self.weight, &self.bias, false)?)
    }

    /// The layer followed by ReLU (fused).
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        Ok(gemm_ops::linear_gemm(x, &self.weight, &self.bias, true)?)
    }
}

/// Row-wise softmax of `[K, C]`.
///
/// # Errors
/// Shape mismatch.
pub fn softmax_rows(x: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::ops::softmax(x, D::Minus1)?)
}
