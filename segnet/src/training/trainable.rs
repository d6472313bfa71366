//! The trainable detector: the same architecture that [`Detector`] runs (ResNet of basic blocks, FPN P2–P6,
//! RPN, cascade box heads, mask heads), with its weights as candle variables under the internal names of
//! [`crate::checkpoint`], the forward pass on the channel-last ops that carry backward passes, and an export to an
//! mmdetection-layout weight set that [`Detector::from_weights`] loads.
//!
//! The trunk trains without normalisation: every residual block starts as the identity (its second convolution
//! is zero-initialised), and the export writes each convolution's bias as an identity BatchNorm, which is what the
//! loader folds.

use crate::checkpoint::{Layout, Weights, external_name};
use crate::conventions::Conventions;
use crate::model::channel_last::{AddUpsampled, Conv2dNhwc, Deconv2x2Nhwc, MaxPool3x3s2, Subsample2};
use crate::{Detector, DetectorOptions, Error, Result};
use candle_core::{DType, Device, Tensor, Var};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal, Uniform};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Anchors per RPN location (ratios 0.5, 1, 2 at one scale).
const ANCHORS: usize = 3;
/// Side of the box heads' pooled features.
pub const BOX_POOL: usize = 7;

/// The architecture of a trainable detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Foreground classes.
    pub classes: usize,
    /// Channels of the stem and the four ResNet stages (C2–C5).
    pub widths: [usize; 4],
    /// Basic blocks per stage.
    pub blocks: [usize; 4],
    /// FPN channels.
    pub fpn_channels: usize,
    /// Width of the box heads' two fully connected layers.
    pub fc_features: usize,
    /// 3×3 convolutions in each mask head.
    pub mask_convs: usize,
    /// Channels of the mask heads' convolutions.
    pub mask_channels: usize,
    /// Box stages (3: the cascade).
    pub stages: usize,
    /// Side of the RPN's square anchor on P2, pixels; it doubles level by level (32: mmdetection's `scales=[8]`
    /// at strides 4–64, anchors 32–512).
    #[serde(default = "mmdetection_anchor_size")]
    pub anchor_size: f32,
}

/// mmdetection's P2 anchor side, `scales=[8]` × stride 4.
fn mmdetection_anchor_size() -> f32 {
    32.0
}

impl ModelConfig {
    /// The compact cascade that trains on a 2-core CPU: ResNet-10-style trunk of 16–128 channels, 64-channel FPN,
    /// 256-wide box heads, two 32-channel mask convolutions, three stages.
    pub fn compact(classes: usize) -> Self {
        ModelConfig {
            classes,
            widths: [16, 32, 64, 128],
            blocks: [1, 1, 1, 1],
            fpn_channels: 64,
            fc_features: 256,
            mask_convs: 2,
            mask_channels: 32,
            stages: 3,
            anchor_size: mmdetection_anchor_size(),
        }
    }

    /// The food detector: the compact cascade with a trunk of 32–128 channels and anchors of 16–256 pixels, for
    /// many small items in a 640 × 480 frame (on the `rgbd` fixtures: small items' proposal recall at IoU 0.5
    /// from 0.81 to 0.90 and mask AP from 0.55 to 0.60 halfway through training — BENCHMARKS.md).
    pub fn food(classes: usize) -> Self {
        ModelConfig { widths: [32, 64, 96, 128], anchor_size: 16.0, ..Self::compact(classes) }
    }

    /// The anchor side of each level P2–P6.
    pub fn anchor_sizes(&self) -> Vec<f32> {
        (0..5).map(|l| self.anchor_size * (1u32 << l) as f32).collect()
    }

    /// Rejects architectures the detector cannot run.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self) -> Result<()> {
        let bad = |option, reason: &str| Err(Error::InvalidOption { option, reason: reason.into() });
        if self.classes == 0 {
            return bad("classes", "at least one foreground class");
        }
        if self.widths.contains(&0) || self.blocks.contains(&0) {
            return bad("widths/blocks", "every stage needs channels and at least one block");
        }
        if self.fpn_channels == 0 || self.fc_features == 0 || self.mask_channels == 0 {
            return bad("fpn_channels/fc_features/mask_channels", "must be positive");
        }
        if self.stages == 0 || self.stages > 3 {
            return bad("stages", "1 (Mask R-CNN) to 3 (the cascade)");
        }
        if !(self.anchor_size >= 1.0 && self.anchor_size <= 256.0) {
            return bad("anchor_size", "the P2 anchor side must lie in [1, 256] pixels");
        }
        Ok(())
    }
}

impl ModelConfig {
    /// The architecture of an mmdetection-layout checkpoint of this family (basic-block trunk, FPN, cascade),
    /// read off its weights' shapes.
    ///
    /// # Errors
    /// Another layout, a bottleneck trunk, or missing weights.
    pub fn from_weights(w: &Weights) -> Result<Self> {
        if w.layout() != Layout::Mmdetection {
            return Err(
                w.mismatch("fine-tuning starts from mmdetection-layout checkpoints (heapscan's own models)")
            );
        }
        if w.contains("backbone.layer1.0.conv3.weight") {
            return Err(w.mismatch("only basic-block (ResNet-18-style) trunks train here, not bottlenecks"));
        }
        let dim0 = |name: &str| -> Result<usize> { Ok(w.get(name)?.dim(0)?) };
        let mut widths = [0; 4];
        let mut blocks = [0; 4];
        for s in 0..4 {
            widths[s] = dim0(&format!("backbone.layer{}.0.conv1.weight", s + 1))?;
            blocks[s] = w.count_children(&format!("backbone.layer{}", s + 1));
        }
        let mut mask_convs = 0;
        while w.contains(&format!("mask.0.conv{mask_convs}.weight")) {
            mask_convs += 1;
        }
        let config = ModelConfig {
            classes: dim0("box.0.cls.weight")?.saturating_sub(1),
            widths,
            blocks,
            fpn_channels: dim0("fpn.output.0.weight")?,
            fc_features: dim0("box.0.fc1.weight")?,
            mask_convs,
            mask_channels: if mask_convs > 0 {
                dim0("mask.0.conv0.weight")?
            } else {
                dim0("fpn.output.0.weight")?
            },
            stages: w.count_children("box"),
            anchor_size: mmdetection_anchor_size(),
        };
        config.validate()?;
        Ok(config)
    }
}

/// What one forward pass of the trunk, FPN and RPN gives.
#[derive(Debug, Clone)]
pub struct RpnForward {
    /// P2–P6, channel-last `[1, H, W, C]`.
    pub fpn: Vec<Tensor>,
    /// Objectness logits of every anchor, levels concatenated, location-major `[A_total]`.
    pub objectness: Tensor,
    /// Deltas `[A_total, 4]`.
    pub deltas: Tensor,
    /// `(height, width)` of each level.
    pub sizes: Vec<(usize, usize)>,
}

/// A detector whose weights are candle variables.
#[derive(Debug)]
pub struct TrainableDetector {
    config: ModelConfig,
    vars: BTreeMap<String, Var>,
    conventions: Conventions,
}

impl TrainableDetector {
    /// A detector with seeded initial weights.
    ///
    /// # Errors
    /// An invalid configuration.
    pub fn new(config: ModelConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut init = Init { rng: StdRng::seed_from_u64(seed), vars: BTreeMap::new() };
        let [w0, ..] = config.widths;
        init.conv("backbone.conv1", w0, 7, 3, Fill::Kaiming)?;
        let mut cin = w0;
        for (s, (&width, &blocks)) in config.widths.iter().zip(&config.blocks).enumerate() {
            for b in 0..blocks {
                let p = format!("backbone.layer{}.{b}", s + 1);
                init.conv(&format!("{p}.conv1"), width, 3, cin, Fill::Kaiming)?;
                init.conv(&format!("{p}.conv2"), width, 3, width, Fill::Zero)?;
                if b == 0 && (s > 0 || cin != width) {
                    init.conv(&format!("{p}.downsample.0"), width, 1, cin, Fill::Kaiming)?;
                }
                cin = width;
            }
        }
        let f = config.fpn_channels;
        for (i, &width) in config.widths.iter().enumerate() {
            init.conv(&format!("fpn.lateral.{i}"), f, 1, width, Fill::Xavier)?;
            init.conv(&format!("fpn.output.{i}"), f, 3, f, Fill::Xavier)?;
        }
        init.conv("rpn.conv", f, 3, f, Fill::Kaiming)?;
        init.conv("rpn.cls", ANCHORS, 1, f, Fill::Normal(0.01))?;
        init.conv("rpn.reg", 4 * ANCHORS, 1, f, Fill::Normal(0.01))?;
        let fc = config.fc_features;
        for s in 0..config.stages {
            let p = format!("box.{s}");
            init.linear(&format!("{p}.fc1"), fc, f * BOX_POOL * BOX_POOL, Fill::Xavier)?;
            init.linear(&format!("{p}.fc2"), fc, fc, Fill::Xavier)?;
            init.linear(&format!("{p}.cls"), config.classes + 1, fc, Fill::Normal(0.01))?;
            init.linear(&format!("{p}.reg"), 4, fc, Fill::Normal(0.001))?;
            let p = format!("mask.{s}");
            let mut cin = f;
            for k in 0..config.mask_convs {
                init.conv(&format!("{p}.conv{k}"), config.mask_channels, 3, cin, Fill::Kaiming)?;
                cin = config.mask_channels;
            }
            // The transposed convolution's weight is [C_in, 2, 2, C_out] (channel-last).
            init.tensor(&format!("{p}.upsample.weight"), &[cin, 2, 2, cin], 4 * cin, Fill::Kaiming)?;
            init.tensor(&format!("{p}.upsample.bias"), &[cin], 1, Fill::Zero)?;
            init.conv(&format!("{p}.logits"), config.classes, 1, cin, Fill::Normal(0.01))?;
        }
        let mut conventions = Conventions::for_layout(Layout::Mmdetection, config.stages);
        conventions.anchors.sizes = config.anchor_sizes();
        Ok(TrainableDetector { config, vars: init.vars, conventions })
    }

    /// The architecture.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The conventions the detector trains under (mmdetection's: it exports in that layout).
    pub fn conventions(&self) -> &Conventions {
        &self.conventions
    }

    /// Every variable by internal name.
    pub fn vars(&self) -> &BTreeMap<String, Var> {
        &self.vars
    }

    /// Replaces the weights by those of a training checkpoint (internal names).
    ///
    /// # Errors
    /// A missing or mis-shaped tensor, named.
    pub fn load_vars(&mut self, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        for (name, var) in &self.vars {
            let t = tensors.get(name).ok_or_else(|| Error::InvalidOption {
                option: "checkpoint",
                reason: format!("no tensor {name}"),
            })?;
            if t.dims() != var.dims() {
                return Err(Error::WeightShape {
                    name: name.clone(),
                    expected: var.dims().to_vec(),
                    found: t.dims().to_vec(),
                });
            }
            var.set(t)?;
        }
        Ok(())
    }

    /// Starts from a checkpoint's weights (an mmdetection-layout detector of the same architecture, e.g. a model
    /// this crate exported): the trunk's BatchNorms are folded into its convolutions. The class-dependent layers
    /// (each stage's classifier and mask logits) keep their fresh initialisation when the class count differs:
    /// fine-tuning with new class heads. Returns the names of those re-initialised layers.
    ///
    /// # Errors
    /// A missing weight, or one of another shape than this architecture's (other than the class heads).
    pub fn init_from(&mut self, w: &Weights) -> Result<Vec<String>> {
        let mut fresh = Vec::new();
        for (name, var) in &self.vars {
            let (layer, kind) = name.rsplit_once('.').unwrap_or((name.as_str(), ""));
            let t = if layer.starts_with("backbone.") {
                let (weight, bias) = crate::model::fold_frozen_bn(w, layer, &batch_norm_name(layer))?;
                if kind == "weight" { weight } else { bias }
            } else {
                w.get(name)?
            };
            // PyTorch's [O, C, kh, kw] (and the transposed convolution's [C, O, 2, 2]) to channel-last.
            let t = if t.rank() == 4 { t.permute((0, 2, 3, 1))?.contiguous()? } else { t };
            if t.dims() != var.dims() {
                let class_head = layer.ends_with(".cls") || layer.ends_with(".logits");
                if class_head {
                    fresh.push(name.clone());
                    continue;
                }
                return Err(Error::WeightShape {
                    name: crate::checkpoint::external_name(Layout::Mmdetection, name),
                    expected: var.dims().to_vec(),
                    found: t.dims().to_vec(),
                });
            }
            var.set(&t)?;
        }
        Ok(fresh)
    }

    fn var(&self, name: &str) -> Result<&Tensor> {
        self.vars
            .get(name)
            .map(|v| v.as_tensor())
            .ok_or_else(|| Error::InvalidOption { option: "model", reason: format!("no weight {name}") })
    }

    fn conv(&self, x: &Tensor, name: &str, stride: usize, padding: usize, relu: bool) -> Result<Tensor> {
        let w = self.var(&format!("{name}.weight"))?;
        let b = self.var(&format!("{name}.bias"))?;
        Ok(x.contiguous()?.apply_op3(w, b, Conv2dNhwc { stride, padding, relu })?)
    }

    fn linear(&self, x: &Tensor, name: &str, relu: bool) -> Result<Tensor> {
        let w = self.var(&format!("{name}.weight"))?;
        let b = self.var(&format!("{name}.bias"))?;
        let y = x.matmul(&w.t()?)?.broadcast_add(b)?;
        Ok(if relu { y.relu()? } else { y })
    }

    /// C2–C5 of a channel-last input `[1, H, W, 3]`.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn backbone(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        let stem = self.conv(x, "backbone.conv1", 2, 3, true)?;
        let mut x = stem.apply_op1(MaxPool3x3s2)?;
        let mut out = Vec::with_capacity(4);
        for (s, &blocks) in self.config.blocks.iter().enumerate() {
            for b in 0..blocks {
                let p = format!("backbone.layer{}.{b}", s + 1);
                let stride = if b == 0 && s > 0 { 2 } else { 1 };
                let y = self.conv(&x, &format!("{p}.conv1"), stride, 1, true)?;
                let y = self.conv(&y, &format!("{p}.conv2"), 1, 1, false)?;
                let downsample = format!("{p}.downsample.0");
                let identity = if self.vars.contains_key(&format!("{downsample}.weight")) {
                    self.conv(&x, &downsample, stride, 0, false)?
                } else {
                    x.clone()
                };
                x = (y + identity)?.relu()?;
            }
            out.push(x.clone());
        }
        Ok(out)
    }

    /// P2–P6 from C2–C5.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn fpn(&self, c: &[Tensor]) -> Result<Vec<Tensor>> {
        let n = c.len();
        let mut last = self.conv(&c[n - 1], &format!("fpn.lateral.{}", n - 1), 1, 0, false)?;
        let mut out = vec![self.conv(&last, &format!("fpn.output.{}", n - 1), 1, 1, false)?];
        for i in (0..n - 1).rev() {
            let lateral = self.conv(&c[i], &format!("fpn.lateral.{i}"), 1, 0, false)?;
            last = lateral.apply_op2(&last.contiguous()?, AddUpsampled)?;
            out.insert(0, self.conv(&last, &format!("fpn.output.{i}"), 1, 1, false)?);
        }
        let p6 = out[n - 1].contiguous()?.apply_op1(Subsample2)?;
        out.push(p6);
        Ok(out)
    }

    /// Trunk, FPN and RPN head on a channel-last input `[1, H, W, 3]`.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn rpn_forward(&self, x: &Tensor) -> Result<RpnForward> {
        let fpn = self.fpn(&self.backbone(x)?)?;
        let mut logits = Vec::with_capacity(fpn.len());
        let mut deltas = Vec::with_capacity(fpn.len());
        let mut sizes = Vec::with_capacity(fpn.len());
        for p in &fpn {
            let t = self.conv(p, "rpn.conv", 1, 1, true)?;
            let (_, h, w, _) = t.dims4()?;
            logits.push(self.conv(&t, "rpn.cls", 1, 0, false)?.flatten_all()?);
            deltas.push(self.conv(&t, "rpn.reg", 1, 0, false)?.reshape((h * w * ANCHORS, 4))?);
            sizes.push((h, w));
        }
        Ok(RpnForward { fpn, objectness: Tensor::cat(&logits, 0)?, deltas: Tensor::cat(&deltas, 0)?, sizes })
    }

    /// Class logits `[K, classes + 1]` (background last) and class-agnostic deltas `[K, 4]` of stage `s` from
    /// pooled features `[K, 7, 7, C]`.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn box_head(&self, s: usize, pooled: &Tensor) -> Result<(Tensor, Tensor)> {
        // The checkpoint's first layer reads [C, 7, 7]-ordered features.
        let x = pooled.permute((0, 3, 1, 2))?.flatten_from(1)?;
        let x = self.linear(&x, &format!("box.{s}.fc1"), true)?;
        let x = self.linear(&x, &format!("box.{s}.fc2"), true)?;
        Ok((
            self.linear(&x, &format!("box.{s}.cls"), false)?,
            self.linear(&x, &format!("box.{s}.reg"), false)?,
        ))
    }

    /// Mask logits `[K, 28, 28, classes]` of stage `s` from pooled features `[K, 14, 14, C]`.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn mask_head(&self, s: usize, pooled: &Tensor) -> Result<Tensor> {
        let mut x = pooled.clone();
        for k in 0..self.config.mask_convs {
            x = self.conv(&x, &format!("mask.{s}.conv{k}"), 1, 1, true)?;
        }
        let w = self.var(&format!("mask.{s}.upsample.weight"))?;
        let b = self.var(&format!("mask.{s}.upsample.bias"))?;
        let x = x.contiguous()?.apply_op3(w, b, Deconv2x2Nhwc { relu: true })?;
        self.conv(&x, &format!("mask.{s}.logits"), 1, 0, false)
    }

    /// The weights in mmdetection's layout and PyTorch's shapes, as a checkpoint holds them: convolutions
    /// `[O, C, kh, kw]`, the trunk's biases as identity BatchNorms.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn export(&self) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::with_capacity(self.vars.len() * 2);
        for (name, var) in &self.vars {
            let t = var.as_tensor().detach();
            let t = if t.rank() == 4 { t.permute((0, 3, 1, 2))?.contiguous()? } else { t };
            match (name.strip_prefix("backbone."), name.strip_suffix(".bias")) {
                (Some(_), Some(conv)) => {
                    let bn = batch_norm_name(conv);
                    let n = t.dim(0)?;
                    let ones = Tensor::ones(n, DType::F32, &Device::Cpu)?;
                    out.push((external_name(Layout::Mmdetection, &format!("{bn}.weight")), ones.clone()));
                    out.push((external_name(Layout::Mmdetection, &format!("{bn}.bias")), t));
                    out.push((
                        external_name(Layout::Mmdetection, &format!("{bn}.running_mean")),
                        ones.zeros_like()?,
                    ));
                    // (1 − ε) makes the loader's γ/√(σ² + ε) exactly 1.
                    out.push((
                        external_name(Layout::Mmdetection, &format!("{bn}.running_var")),
                        ones.affine(1.0 - 1e-5, 0.0)?,
                    ));
                }
                _ => out.push((external_name(Layout::Mmdetection, name), t)),
            }
        }
        Ok(out)
    }

    /// The inference detector with the current weights.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn to_detector(&self, options: DetectorOptions) -> Result<Detector> {
        let weights = Weights::from_tensors(Path::new("(training)"), self.export()?)?;
        Detector::from_weights(&weights, options)
    }
}

/// The BatchNorm that follows a trunk convolution: `conv1` → `bn1`, `downsample.0` → `downsample.1`.
fn batch_norm_name(conv: &str) -> String {
    if let Some(p) = conv.strip_suffix("downsample.0") {
        return format!("{p}downsample.1");
    }
    match conv.rsplit_once(".conv") {
        Some((p, k)) => format!("{p}.bn{k}"),
        None => conv.to_string(),
    }
}

/// How a weight starts.
#[derive(Debug, Clone, Copy)]
enum Fill {
    /// Normal with σ = √(2 / fan_in) (He).
    Kaiming,
    /// Uniform in ±√(6 / (fan_in + fan_out)) (Glorot).
    Xavier,
    /// Normal with the given σ.
    Normal(f64),
    /// Zero.
    Zero,
}

struct Init {
    rng: StdRng,
    vars: BTreeMap<String, Var>,
}

impl Init {
    fn tensor(&mut self, name: &str, shape: &[usize], fan_in: usize, fill: Fill) -> Result<()> {
        let bad = |e: String| Error::InvalidOption { option: "initialisation", reason: e };
        let n: usize = shape.iter().product();
        let fan_out = n / fan_in.max(1);
        let values: Vec<f32> = match fill {
            Fill::Zero => vec![0.0; n],
            Fill::Kaiming | Fill::Normal(_) => {
                let sigma = match fill {
                    Fill::Normal(s) => s,
                    _ => (2.0 / fan_in.max(1) as f64).sqrt(),
                };
                let normal = Normal::new(0.0, sigma).map_err(|e| bad(e.to_string()))?;
                (0..n).map(|_| normal.sample(&mut self.rng) as f32).collect()
            }
            Fill::Xavier => {
                let bound = (6.0 / (fan_in + fan_out).max(1) as f64).sqrt();
                let uniform = Uniform::new_inclusive(-bound, bound).map_err(|e| bad(e.to_string()))?;
                (0..n).map(|_| uniform.sample(&mut self.rng) as f32).collect()
            }
        };
        let t = Tensor::from_vec(values, shape, &Device::Cpu)?;
        self.vars.insert(name.to_string(), Var::from_tensor(&t)?);
        Ok(())
    }

    /// A channel-last convolution `[O, k, k, C]` with a zero bias.
    fn conv(&mut self, name: &str, out: usize, k: usize, cin: usize, fill: Fill) -> Result<()> {
        self.tensor(&format!("{name}.weight"), &[out, k, k, cin], k * k * cin, fill)?;
        self.tensor(&format!("{name}.bias"), &[out], 1, Fill::Zero)
    }

    /// A linear layer `[out, in]` with a zero bias.
    fn linear(&mut self, name: &str, out: usize, cin: usize, fill: Fill) -> Result<()> {
        self.tensor(&format!("{name}.weight"), &[out, cin], cin, fill)?;
        self.tensor(&format!("{name}.bias"), &[out], 1, Fill::Zero)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FeatureMaps;
    use crate::model::channel_last::to_nhwc;

    /// The exported detector computes what the trainable one does, to float rounding (the inference path sums
    /// in other orders: Winograd 3×3 convolutions, fused bias).
    const EXPORT_TOL: f32 = 1e-3;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn exported_detector_reproduces_the_trainable_forward_pass() {
        let config = ModelConfig { classes: 2, fc_features: 32, ..ModelConfig::compact(2) };
        let model = TrainableDetector::new(config, 3).unwrap();
        // Perturb every weight (zero-initialised ones included) so that each of them matters.
        for (k, (_, var)) in model.vars().iter().enumerate() {
            let n = var.elem_count();
            let v: Vec<f32> = (0..n).map(|i| (((i * 31 + k * 17) % 97) as f32 / 97.0 - 0.5) * 0.2).collect();
            let noise = Tensor::from_vec(v, var.dims(), &Device::Cpu).unwrap();
            var.set(&(var.as_tensor() + noise).unwrap()).unwrap();
        }
        let detector = model.to_detector(DetectorOptions::default()).unwrap();
        assert_eq!((detector.classes(), detector.stages(), detector.has_masks()), (2, 3, true));
        let x: Vec<f32> = (0..3 * 64 * 96).map(|i| ((i as f32) * 0.01).sin()).collect();
        let x = Tensor::from_vec(x, (1, 3, 64, 96), &Device::Cpu).unwrap();
        let rpn = model.rpn_forward(&to_nhwc(&x).unwrap()).unwrap();
        let (_, fpn) = detector.features(&x).unwrap();
        for (ours, theirs) in rpn.fpn.iter().zip(&fpn) {
            assert!(max_diff(&to_nhwc(theirs).unwrap(), ours) < EXPORT_TOL);
        }
        let rois = [[4.0, 6.0, 40.0, 30.0], [10.0, 2.0, 90.0, 60.0]];
        let conventions = model.conventions();
        let pooled =
            super::super::roi_pool::pool(&rpn.fpn[..4], &rois, &conventions.box_pool, conventions).unwrap();
        let (logits, deltas) = model.box_head(1, &pooled).unwrap();
        let maps = FeatureMaps::new(&rpn.fpn[..4]).unwrap();
        let out = detector.box_stage(1, &maps, &rois).unwrap();
        let want = |v: &Vec<Vec<f32>>| Tensor::new(v.clone(), &Device::Cpu).unwrap();
        assert!(max_diff(&logits, &want(&out.logits)) < EXPORT_TOL);
        assert!(max_diff(&deltas, &want(&out.deltas)) < EXPORT_TOL);
        // The mask heads: the detector averages the three heads' probabilities, so compare that mean.
        let pooled =
            super::super::roi_pool::pool(&rpn.fpn[..4], &rois, &conventions.mask_pool, conventions).unwrap();
        let mut mean: Option<Tensor> = None;
        for s in 0..3 {
            let p = candle_nn::ops::sigmoid(&model.mask_head(s, &pooled).unwrap()).unwrap();
            mean = Some(match mean {
                Some(m) => (m + p).unwrap(),
                None => p,
            });
        }
        let mean = (mean.unwrap() / 3.0).unwrap();
        let probs = detector.mask_probabilities(&maps, &rois, &[1, 0]).unwrap();
        for (k, class) in [1usize, 0].iter().enumerate() {
            let ours = mean.get(k).unwrap().narrow(2, *class, 1).unwrap().flatten_all().unwrap();
            let theirs = Tensor::new(probs[k].as_slice(), &Device::Cpu).unwrap();
            assert!(max_diff(&ours, &theirs) < EXPORT_TOL);
        }
    }

    #[test]
    fn batch_norm_names_follow_the_convolutions() {
        assert_eq!(batch_norm_name("backbone.conv1"), "backbone.bn1");
        assert_eq!(batch_norm_name("backbone.layer2.0.conv2"), "backbone.layer2.0.bn2");
        assert_eq!(batch_norm_name("backbone.layer3.0.downsample.0"), "backbone.layer3.0.downsample.1");
    }
}
