//! The network's layers in candle, built from a [`Weights`](crate::checkpoint::Weights) store.

pub mod channel_last;
pub mod fpn;
pub mod gemm_ops;
pub mod heads;
pub(crate) mod im2col;
pub mod resnet;
pub mod winograd;

use crate::Result;
use crate::checkpoint::Weights;
use candle_core::{D, Tensor};

/// Fewest input and output channels at which a 3×3 convolution runs by Winograd's F(2×2, 3×3): below them the
/// transforms cost more than the 2.25× fewer products save (one 640 × 480 frame's P2, 120 × 160, on a 2-core
/// AVX-512 Xeon: 64 → 64 channels 8.5 ms by im2col against 15.9 ms by Winograd, 128 → 128 25.1 against 26.2 ms;
/// 256 → 256 channels on 100 mask RoIs of 14 × 14 118 against 85 ms). `cargo bench -p heapscan-segnet --bench
/// conv` times the 64- and 256-channel cases.
const WINOGRAD_MIN_CHANNELS: usize = 256;

/// A 2-D convolution on channel-last maps, with an optional bias (a frozen BatchNorm folded in, when built with
/// one). The weight is kept as `[O, kh, kw, C]`.
#[derive(Debug, Clone)]
pub struct Conv {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    padding: usize,
    /// The Winograd-transformed filter `[16, C, O]` of a 3×3, stride-1, padding-1 convolution of at least
    /// [`WINOGRAD_MIN_CHANNELS`] channels in and out.
    winograd: Option<Tensor>,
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
        Self::new(weight, bias, stride, padding)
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
        let (weight, bias) = fold_frozen_bn(w, conv, bn)?;
        Self::new(weight, bias, stride, padding)
    }

    /// From a PyTorch-layout weight `[O, C, kh, kw]`.
    fn new(weight: Tensor, bias: Tensor, stride: usize, padding: usize) -> Result<Self> {
        let (o, c, kh, kw) = weight.dims4()?;
        let wide = c >= WINOGRAD_MIN_CHANNELS && o >= WINOGRAD_MIN_CHANNELS;
        let winograd = if wide && (kh, kw, stride, padding) == (3, 3, 1, 1) {
            let u = winograd::transform_filter(&weight.flatten_all()?.to_vec1::<f32>()?, o, c);
            Some(Tensor::from_vec(u, (16, c, o), weight.device())?)
        } else {
            None
        };
        let weight = weight.permute((0, 2, 3, 1))?.contiguous()?;
        Ok(Conv { weight, bias: bias.contiguous()?, stride, padding, winograd })
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.weight.dims()[0]
    }

    /// Input channels.
    pub fn in_channels(&self) -> usize {
        self.weight.dims()[3]
    }

    /// Applies the convolution to `[N, H, W, C]`.
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, false)
    }

    fn apply(&self, x: &Tensor, relu: bool) -> Result<Tensor> {
        Ok(match &self.winograd {
            Some(u) => winograd::conv3x3(x, u, &self.bias, relu)?,
            None => channel_last::conv2d(x, &self.weight, &self.bias, self.stride, self.padding, relu)?,
        })
    }

    /// The convolution followed by ReLU (fused).
    ///
    /// # Errors
    /// Shape mismatch.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, true)
    }
}

/// The weight (`[O, C, kh, kw]`) and bias of a bias-free convolution `conv` followed by the frozen BatchNorm
/// `bn` (eps 1e-5), folded: `w·γ/√(σ²+ε)` and `β − μ·γ/√(σ²+ε)`.
///
/// # Errors
/// Missing or mis-shaped weights.
pub fn fold_frozen_bn(w: &Weights, conv: &str, bn: &str) -> Result<(Tensor, Tensor)> {
    let weight = w.get(&format!("{conv}.weight"))?;
    let out = weight.dim(0)?;
    let gamma = w.get_shaped(&format!("{bn}.weight"), &[out])?;
    let beta = w.get_shaped(&format!("{bn}.bias"), &[out])?;
    let mean = w.get_shaped(&format!("{bn}.running_mean"), &[out])?;
    let var = w.get_shaped(&format!("{bn}.running_var"), &[out])?;
    let scale = gamma.mul(&(var + 1e-5)?.sqrt()?.recip()?)?;
    let weight = weight.broadcast_mul(&scale.reshape((out, 1, 1, 1))?)?;
    let bias = beta.sub(&mean.mul(&scale)?)?;
    Ok((weight, bias))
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
