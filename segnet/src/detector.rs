//! The whole detector: backbone, FPN, RPN, one or three box stages, mask heads, and the test-time logic
//! (proposal selection, cascade refinement, per-class NMS, mask paste-back) of the framework a checkpoint came from.

use crate::boxes::{self, BoxXyxy};
use crate::checkpoint::{Layout, Weights};
use crate::conventions::Conventions;
use crate::feature_maps::FeatureMaps;
use crate::model::channel_last;
use crate::model::fpn::Fpn;
use crate::model::heads::{BoxHead, BoxHeadOutput, MaskHead, RpnHead, RpnLevelOutput};
use crate::model::resnet::ResNet;
use crate::nms::batched_nms;
use crate::paste::{SoftMask, paste_mask};
use crate::proposals::{ProposalLimits, select_proposals};
use crate::resize::{InputTransform, NetworkInput};
use crate::{Error, Result};
use candle_core::{Device, Tensor};
use heapscan_pointcloud::ColorImage;
use std::path::Path;

/// Side of the mask heads' output.
pub const MASK_SIZE: usize = 28;

/// Test-time settings, defaulted to mmdetection's and torchvision's (they agree).
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorOptions {
    /// Input normalisation and resizing.
    pub transform: InputTransform,
    /// Proposals kept per level before NMS (1000).
    pub rpn_pre_nms_top_n: usize,
    /// Proposals kept after NMS (1000).
    pub rpn_post_nms_top_n: usize,
    /// RPN NMS IoU (0.7).
    pub rpn_nms_threshold: f32,
    /// Detections need a class score above this (0.05).
    pub score_threshold: f32,
    /// Per-class NMS IoU (0.5).
    pub nms_threshold: f32,
    /// Detections kept per image (100).
    pub max_detections: usize,
    /// Mask probability at which a pixel is in the mask (0.5).
    pub mask_threshold: f32,
}

impl Default for DetectorOptions {
    fn default() -> Self {
        DetectorOptions {
            transform: InputTransform::default(),
            rpn_pre_nms_top_n: 1000,
            rpn_post_nms_top_n: 1000,
            rpn_nms_threshold: 0.7,
            score_threshold: 0.05,
            nms_threshold: 0.5,
            max_detections: 100,
            mask_threshold: 0.5,
        }
    }
}

impl DetectorOptions {
    /// Rejects settings that make no sense.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self) -> Result<()> {
        let bad = |option, reason: &str| Err(Error::InvalidOption { option, reason: reason.into() });
        if self.transform.min_size == 0 || self.transform.max_size < self.transform.min_size {
            return bad("min_size", "must be positive and at most max_size");
        }
        if self.transform.std.iter().any(|s| *s <= 0.0) {
            return bad("std", "must be positive");
        }
        for (option, v) in
            [("rpn_nms_threshold", self.rpn_nms_threshold), ("nms_threshold", self.nms_threshold)]
        {
            if !(0.0..=1.0).contains(&v) {
                return bad(option, "must lie in [0, 1]");
            }
        }
        if !(0.0..=1.0).contains(&self.mask_threshold) || !(0.0..=1.0).contains(&self.score_threshold) {
            return bad("score_threshold/mask_threshold", "must lie in [0, 1]");
        }
        if self.rpn_pre_nms_top_n == 0 || self.rpn_post_nms_top_n == 0 || self.max_detections == 0 {
            return bad("top_n", "proposal and detection counts must be positive");
        }
        Ok(())
    }
}

/// One detected instance, in original image pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Box `[x1, y1, x2, y2]`.
    pub bbox: BoxXyxy,
    /// Class probability.
    pub score: f32,
    /// Foreground class, 0-based (torchvision's label minus one).
    pub class_index: usize,
    /// The pasted soft mask (when the model has a mask head).
    pub mask: Option<SoftMask>,
}

/// A detection before its mask, in the pixels the final NMS ran in.
#[derive(Debug, Clone, Copy)]
struct RawDetection {
    bbox: BoxXyxy,
    score: f32,
    class_index: usize,
}

/// A box stage's input and output, kept for parity checks.
#[derive(Debug, Clone)]
pub struct StageTrace {
    /// The RoIs the stage pooled (resized-image pixels).
    pub rois: Vec<BoxXyxy>,
    /// Its head's outputs.
    pub output: BoxHeadOutput,
}

/// Intermediate results of one image.
#[derive(Debug, Clone)]
pub struct Trace {
    /// The transformed input.
    pub input: NetworkInput,
    /// C2–C5, channel-last `[1, H, W, C]`.
    pub backbone: Vec<Tensor>,
    /// P2–P6, channel-last.
    pub fpn: Vec<Tensor>,
    /// RPN proposals (resized-image pixels) and their objectness probabilities.
    pub proposals: Vec<(BoxXyxy, f32)>,
    /// Each box stage.
    pub stages: Vec<StageTrace>,
}

/// A Mask R-CNN or Cascade Mask R-CNN loaded from a checkpoint.
#[derive(Debug)]
pub struct Detector {
    layout: Layout,
    conventions: Conventions,
    options: DetectorOptions,
    backbone: ResNet,
    fpn: Fpn,
    rpn: RpnHead,
    box_heads: Vec<BoxHead>,
    mask_heads: Vec<MaskHead>,
    classes: usize,
    class_agnostic: bool,
}

impl Detector {
    /// Loads a checkpoint (`.pth` or `.safetensors`) in torchvision's or mmdetection's layout.
    ///
    /// # Errors
    /// Unreadable files, unknown layouts, and missing, unexpected or mis-shaped weights, naming the file.
    pub fn load(path: &Path, options: DetectorOptions) -> Result<Self> {
        let mut detector = Self::from_weights(&Weights::read(path)?, options)?;
        if let Some(sizes) = crate::checkpoint::detector_metadata(path)?.and_then(|m| m.anchor_sizes) {
            detector.set_anchor_sizes(sizes).map_err(|e| Error::Checkpoint {
                path: path.to_path_buf(),
                reason: format!("anchor sizes in its metadata: {e}"),
            })?;
        }
        Ok(detector)
    }

    /// Replaces the RPN's anchor side on each level (finest first), for a model trained with other anchors than
    /// its layout's; heapscan-trained models carry theirs in their metadata, which [`Detector::load`] applies.
    ///
    /// # Errors
    /// [`Error::InvalidOption`]: not one positive, finite side per FPN level.
    pub fn set_anchor_sizes(&mut self, sizes: Vec<f32>) -> Result<()> {
        let levels = self.conventions.anchors.sizes.len();
        if sizes.len() != levels || sizes.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(Error::InvalidOption {
                option: "anchor_sizes",
                reason: format!("{levels} positive sides expected, got {sizes:?}"),
            });
        }
        self.conventions.anchors.sizes = sizes;
        Ok(())
    }

    /// Builds the detector from a weight store; the architecture (depth, widths, stages, classes) is read off it.
    ///
    /// # Errors
    /// As [`Detector::load`].
    pub fn from_weights(w: &Weights, options: DetectorOptions) -> Result<Self> {
        options.validate()?;
        let layout = w.layout();
        // Build every part so that the error lists all missing keys, not just the first.
        let backbone = ResNet::load(w);
        let fpn = Fpn::load(w);
        let rpn = RpnHead::load(w);
        let stages = w.count_children("box").max(1);
        let box_heads: Result<Vec<BoxHead>> = (0..stages).map(|s| BoxHead::load(w, s)).collect();
        let mask_stages = w.count_children("mask");
        let mask_heads: Result<Vec<MaskHead>> = (0..mask_stages).map(|s| MaskHead::load(w, s)).collect();
        let (backbone, fpn, rpn, box_heads, mask_heads) = match (backbone, fpn, rpn, box_heads, mask_heads) {
            (Ok(a), Ok(b), Ok(c), Ok(d), Ok(e)) => (a, b, c, d, e),
            (a, b, c, d, e) => {
                // A mis-shaped weight (or a tensor failure) is reported as it is; missing keys all together.
                let errors = [a.err(), b.err(), c.err(), d.err(), e.err()];
                if let Some(other) =
                    errors.into_iter().flatten().find(|e| !matches!(e, Error::KeyMismatch { .. }))
                {
                    return Err(other);
                }
                return Err(w.mismatch("weights are missing"));
            }
        };
        w.finish()?;
        let outputs = box_heads[0].classifier_outputs();
        if outputs < 2 {
            return Err(w.mismatch("the classifier needs background and at least one class"));
        }
        let classes = outputs - 1;
        let reg = box_heads[0].regressor_outputs();
        let class_agnostic = reg == 4;
        let reg_classes = if layout == Layout::Torchvision { classes + 1 } else { classes };
        if !class_agnostic && reg != 4 * reg_classes {
            return Err(w.mismatch(&format!("box regressor has {reg} outputs for {classes} classes")));
        }
        for (s, h) in box_heads.iter().enumerate() {
            if h.classifier_outputs() != outputs || h.regressor_outputs() != reg {
                return Err(w.mismatch(&format!("box stage {s} has other class counts than stage 0")));
            }
        }
        let mask_outputs = if layout == Layout::Torchvision { classes + 1 } else { classes };
        if let Some(m) = mask_heads.iter().find(|m| m.outputs() != mask_outputs) {
            return Err(
                w.mismatch(&format!("mask head has {} outputs, expected {mask_outputs}", m.outputs()))
            );
        }
        if fpn.in_channels().len() != 4 {
            return Err(w.mismatch("the FPN must take the four ResNet stages"));
        }
        let conventions = Conventions::for_layout(layout, box_heads.len());
        if rpn.anchors_per_location() != conventions.anchors.per_location() {
            return Err(w.mismatch("the RPN must have three anchors (ratios 0.5, 1, 2) per location"));
        }
        Ok(Detector {
            layout,
            conventions,
            options,
            backbone,
            fpn,
            rpn,
            box_heads,
            mask_heads,
            classes,
            class_agnostic,
        })
    }

    /// C2–C5 and P2–P6 (`[1, C, H, W]`) of a transformed input `[1, 3, H, W]`.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn features(&self, x: &Tensor) -> Result<(Vec<Tensor>, Vec<Tensor>)> {
        let (c, p) = self.features_nhwc(&channel_last::to_nhwc(x)?)?;
        let to_nchw =
            |v: Vec<Tensor>| v.iter().map(|t| Ok(channel_last::to_nchw(t)?)).collect::<Result<Vec<_>>>();
        Ok((to_nchw(c)?, to_nchw(p)?))
    }

    /// C2–C5 and P2–P6 (channel-last) of a channel-last input `[1, H, W, 3]`.
    fn features_nhwc(&self, x: &Tensor) -> Result<(Vec<Tensor>, Vec<Tensor>)> {
        let backbone = self.backbone.forward(x)?;
        let fpn = self.fpn.forward(&backbone)?;
        Ok((backbone, fpn))
    }

    /// The RPN head on every level `[1, C, H, W]`.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn rpn_outputs(&self, fpn: &[Tensor]) -> Result<Vec<RpnLevelOutput>> {
        fpn.iter().map(|p| self.rpn.forward(&channel_last::to_nhwc(p)?)).collect()
    }

    /// 28 × 28 mask probabilities of each box (resized-image pixels) for its class, averaged over the mask heads
    /// (mmdetection's cascade averages its three stages' sigmoid outputs).
    ///
    /// # Errors
    /// Tensor failures, or a model without mask heads.
    pub fn mask_probabilities(
        &self,
        maps: &FeatureMaps,
        rois: &[BoxXyxy],
        classes: &[usize],
    ) -> Result<Vec<Vec<f32>>> {
        if self.mask_heads.is_empty() {
            return Err(Error::InvalidOption {
                option: "masks",
                reason: "the model has no mask head".into(),
            });
        }
        if rois.is_empty() {
            return Ok(Vec::new());
        }
        let pooled = maps.pool(rois, &self.conventions.mask_pool, &self.conventions, true)?;
        let mut sum: Option<Tensor> = None;
        for head in &self.mask_heads {
            let p = head.forward(&pooled)?;
            sum = Some(match sum {
                Some(acc) => (acc + p)?,
                None => p,
            });
        }
        let Some(sum) = sum else { return Ok(Vec::new()) };
        // [K, 28, 28, classes], channel-last.
        let (_, mh, mw, channels) = sum.dims4()?;
        let probs = (sum / self.mask_heads.len() as f64)?.flatten_all()?.to_vec1::<f32>()?;
        let offset = usize::from(self.conventions.background_first);
        let per = mh * mw * channels;
        Ok(classes
            .iter()
            .enumerate()
            .map(|(k, c)| {
                probs[k * per..(k + 1) * per].iter().skip(c + offset).step_by(channels).copied().collect()
            })
            .collect())
    }

    /// The checkpoint's layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Foreground classes.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Box stages (1 for Mask R-CNN, 3 for the cascade).
    pub fn stages(&self) -> usize {
        self.box_heads.len()
    }

    /// Whether the model predicts masks.
    pub fn has_masks(&self) -> bool {
        !self.mask_heads.is_empty()
    }

    /// Blocks per ResNet stage.
    pub fn backbone_depths(&self) -> Vec<usize> {
        self.backbone.depths()
    }

    /// The test-time settings.
    pub fn options(&self) -> &DetectorOptions {
        &self.options
    }

    /// The framework conventions in use.
    pub fn conventions(&self) -> &Conventions {
        &self.conventions
    }

    /// Detects instances in an RGB image.
    ///
    /// # Errors
    /// An image too small for the network, or a tensor failure.
    pub fn detect(&self, image: &ColorImage) -> Result<Vec<Detection>> {
        Ok(self.detect_traced(image)?.0)
    }

    /// As [`Detector::detect`], with the intermediate results.
    ///
    /// # Errors
    /// As [`Detector::detect`].
    pub fn detect_traced(&self, image: &ColorImage) -> Result<(Vec<Detection>, Trace)> {
        let (w, h) = (image.width() as usize, image.height() as usize);
        if w < 2 || h < 2 {
            return Err(Error::InvalidImage {
                what: "input".into(),
                reason: format!("{w}×{h} is too small"),
            });
        }
        let mut rgb = vec![0.0f32; 3 * w * h];
        for (i, p) in image.as_slice().iter().enumerate() {
            for c in 0..3 {
                rgb[c * w * h + i] = p[c] as f32 / 255.0;
            }
        }
        self.detect_normalised(&rgb, h, w)
    }

    /// Detects in a `[3, h, w]` RGB image with values in [0, 1].
    ///
    /// # Errors
    /// As [`Detector::detect`].
    pub fn detect_normalised(&self, rgb: &[f32], h: usize, w: usize) -> Result<(Vec<Detection>, Trace)> {
        let input = self.options.transform.apply(rgb, h, w);
        let (ph, pw) = input.padded;
        let plane = ph * pw;
        let hwc: Vec<f32> = (0..plane * 3).map(|i| input.data[(i % 3) * plane + i / 3]).collect();
        let x = Tensor::from_vec(hwc, (1, ph, pw, 3), &Device::Cpu)?;
        let (backbone, fpn) = self.features_nhwc(&x)?;
        let rpn: Vec<RpnLevelOutput> = fpn.iter().map(|p| self.rpn.forward(p)).collect::<Result<_>>()?;
        let proposals = self.proposals(&rpn, &input);
        let maps = FeatureMaps::new(&fpn[..4])?;
        let (raw, stages) = self.box_stages(&maps, &proposals, &input)?;
        let detections = self.finish_detections(&maps, raw, &input)?;
        Ok((detections, Trace { input, backbone, fpn, proposals, stages }))
    }

    /// RPN proposals from the heads' outputs: per-level top-k, decoding, clipping, small-box removal, NMS per
    /// level, the best `rpn_post_nms_top_n` overall.
    pub fn proposals(&self, rpn: &[RpnLevelOutput], input: &NetworkInput) -> Vec<(BoxXyxy, f32)> {
        let limits = ProposalLimits {
            pre_nms_top_n: self.options.rpn_pre_nms_top_n,
            post_nms_top_n: self.options.rpn_post_nms_top_n,
            nms_threshold: self.options.rpn_nms_threshold,
        };
        select_proposals(&self.conventions, &limits, rpn, input.resized, input.padded)
    }

    /// Runs one box stage on RoIs.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn box_stage(&self, stage: usize, maps: &FeatureMaps, rois: &[BoxXyxy]) -> Result<BoxHeadOutput> {
        let pooled = maps.pool(rois, &self.conventions.box_pool, &self.conventions, false)?;
        self.box_heads[stage].forward(&pooled)
    }

    /// The class logit columns (foreground classes in order) and the background column.
    fn columns(&self) -> (usize, usize) {
        if self.conventions.background_first { (1, 0) } else { (0, self.classes) }
    }

    /// Deltas of class `c` (0-based foreground) from a row.
    fn class_deltas(&self, row: &[f32], c: usize) -> [f32; 4] {
        let j = if self.class_agnostic {
            0
        } else if self.conventions.background_first {
            c + 1
        } else {
            c
        };
        [row[4 * j], row[4 * j + 1], row[4 * j + 2], row[4 * j + 3]]
    }

    /// The box stages: the cascade refines RoIs stage by stage with the stage's argmax class; the final scores
    /// are the softmax of the stages' mean logits (mmdetection), the final boxes the last stage's decoding.
    /// Returns detections (before masks) in resized-image pixels, or original pixels when rescaled before NMS.
    fn box_stages(
        &self,
        maps: &FeatureMaps,
        proposals: &[(BoxXyxy, f32)],
        input: &NetworkInput,
    ) -> Result<(Vec<RawDetection>, Vec<StageTrace>)> {
        let (rh, rw) = (input.resized.0 as f32, input.resized.1 as f32);
        let mut rois: Vec<BoxXyxy> = proposals.iter().map(|p| p.0).collect();
        let mut traces = Vec::with_capacity(self.box_heads.len());
        let (first, _) = self.columns();
        let n_stages = self.box_heads.len();
        let mut mean_logits = vec![vec![0.0f32; self.classes + 1]; rois.len()];
        for s in 0..n_stages {
            let out = if rois.is_empty() {
                BoxHeadOutput { logits: Vec::new(), deltas: Vec::new() }
            } else {
                self.box_stage(s, maps, &rois)?
            };
            for (acc, l) in mean_logits.iter_mut().zip(&out.logits) {
                for (a, v) in acc.iter_mut().zip(l) {
                    *a += v / n_stages as f32;
                }
            }
            let stage_rois = rois.clone();
            if s + 1 < n_stages {
                let coder = self.conventions.stage_coders[s];
                rois = stage_rois
                    .iter()
                    .zip(out.logits.iter().zip(&out.deltas))
                    .map(|(r, (l, d))| {
                        let label = argmax(&l[first..first + self.classes]);
                        boxes::clip(&coder.decode(r, &self.class_deltas(d, label)), rw, rh)
                    })
                    .collect();
            }
            traces.push(StageTrace { rois: stage_rois, output: out });
        }
        // mmdetection averages the stages' raw logits (sum / n, as above); a single stage is its own mean.
        let last = &traces[n_stages - 1];
        let coder = self.conventions.stage_coders[n_stages - 1];
        let (sx, sy) = scale_to_original(input);
        let mut cand_boxes = Vec::new();
        let mut cand_scores = Vec::new();
        let mut cand_classes = Vec::new();
        for (i, r) in last.rois.iter().enumerate() {
            let probs = softmax(&mean_logits[i]);
            for c in 0..self.classes {
                let score = probs[first + c];
                let mut b =
                    boxes::clip(&coder.decode(r, &self.class_deltas(&last.output.deltas[i], c)), rw, rh);
                if self.conventions.rescale_before_nms {
                    b = [b[0] / sx, b[1] / sy, b[2] / sx, b[3] / sy];
                }
                if score <= self.options.score_threshold {
                    continue;
                }
                if let Some(m) = self.conventions.min_detection_size
                    && !(b[2] - b[0] >= m && b[3] - b[1] >= m)
                {
                    continue;
                }
                cand_boxes.push(b);
                cand_scores.push(score);
                cand_classes.push(c);
            }
        }
        let mut keep = batched_nms(&cand_boxes, &cand_scores, &cand_classes, self.options.nms_threshold);
        keep.truncate(self.options.max_detections);
        let raw = keep
            .into_iter()
            .map(|i| RawDetection {
                bbox: cand_boxes[i],
                score: cand_scores[i],
                class_index: cand_classes[i],
            })
            .collect();
        Ok((raw, traces))
    }

    /// Masks for the final boxes and the boxes in original pixels.
    fn finish_detections(
        &self,
        maps: &FeatureMaps,
        raw: Vec<RawDetection>,
        input: &NetworkInput,
    ) -> Result<Vec<Detection>> {
        let (sx, sy) = scale_to_original(input);
        // Boxes in resized pixels (for pooling) and in original pixels (for the result).
        let (resized, original): (Vec<BoxXyxy>, Vec<BoxXyxy>) = raw
            .iter()
            .map(|d| {
                if self.conventions.rescale_before_nms {
                    (boxes::scale(&d.bbox, sx, sy), d.bbox)
                } else {
                    (d.bbox, self.to_original(&d.bbox, input))
                }
            })
            .unzip();
        let masks = if self.mask_heads.is_empty() || raw.is_empty() {
            vec![None; raw.len()]
        } else {
            let classes: Vec<usize> = raw.iter().map(|d| d.class_index).collect();
            let probs = self.mask_probabilities(maps, &resized, &classes)?;
            let (oh, ow) = input.original;
            probs
                .iter()
                .zip(&original)
                .map(|(p, b)| Some(paste_mask(p, MASK_SIZE, b, ow, oh, self.conventions.paste)))
                .collect()
        };
        Ok(raw
            .into_iter()
            .zip(original)
            .zip(masks)
            .map(|((d, bbox), mask)| Detection { bbox, score: d.score, class_index: d.class_index, mask })
            .collect())
    }

    /// torchvision's `resize_boxes`: x times original / resized width, y likewise.
    fn to_original(&self, b: &BoxXyxy, input: &NetworkInput) -> BoxXyxy {
        let rx = input.original.1 as f32 / input.resized.1 as f32;
        let ry = input.original.0 as f32 / input.resized.0 as f32;
        boxes::scale(b, rx, ry)
    }
}

/// mmdetection's scale factor (resized / original, per axis).
fn scale_to_original(input: &NetworkInput) -> (f32, f32) {
    (input.resized.1 as f32 / input.original.1 as f32, input.resized.0 as f32 / input.original.0 as f32)
}

fn softmax(x: &[f32]) -> Vec<f32> {
    let m = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = x.iter().map(|v| (v - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.into_iter().map(|v| v / s).collect()
}

/// Index of the largest value, the first on ties (as `torch.argmax`).
fn argmax(x: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in x.iter().enumerate() {
        if *v > x[best] {
            best = i;
        }
    }
    best
}
