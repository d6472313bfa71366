//! One training step's losses, as mmdetection's Cascade Mask R-CNN defines them: RPN objectness (binary
//! cross-entropy) and box (smooth L1, β = 1/9) on 256 sampled anchors; per stage, proposals plus the ground truth
//! matched at the stage's IoU (0.5, 0.6, 0.7), 512 sampled RoIs (¼ positive), softmax cross-entropy, smooth-L1
//! (β = 1) class-agnostic box loss with the stage's deltas' scales, and the mask head's per-pixel binary
//! cross-entropy on the positives' 28 × 28 targets; the stages weighted 1, ½, ¼; each stage's boxes refined by
//! its own regression (without gradient) for the next.

use super::data::Sample;
use super::roi_pool;
use super::targets::{Assignment, MatcherOptions, mask_target, match_boxes, sample_balanced};
use super::trainable::TrainableDetector;
use crate::boxes::{self, BoxXyxy};
use crate::model::heads::RpnLevelOutput;
use crate::proposals::{ProposalLimits, select_proposals};
use crate::resize::InputTransform;
use crate::{Error, Result};
use candle_core::{D, DType, Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Sampling and loss settings of a step (mmdetection's Cascade Mask R-CNN training config by default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepOptions {
    /// Anchors sampled per image for the RPN loss (256).
    pub rpn_batch: usize,
    /// Their positive fraction (0.5).
    pub rpn_positive_fraction: f64,
    /// Proposals per level before NMS (2000).
    pub rpn_pre_nms_top_n: usize,
    /// Proposals after NMS (2000).
    pub rpn_post_nms_top_n: usize,
    /// RoIs sampled per stage (512).
    pub roi_batch: usize,
    /// Their positive fraction (0.25).
    pub roi_positive_fraction: f64,
    /// Positive IoU of each stage (0.5, 0.6, 0.7).
    pub stage_iou: Vec<f32>,
    /// Loss weight of each stage (1, 0.5, 0.25).
    pub stage_weights: Vec<f32>,
    /// Positives per stage that train the mask head (a random subset when there are more; 0 = all).
    pub mask_rois: usize,
    /// Smooth-L1 β of the RPN box loss (1/9).
    pub rpn_beta: f32,
    /// Smooth-L1 β of the stages' box losses (1).
    pub box_beta: f32,
}

impl Default for StepOptions {
    fn default() -> Self {
        StepOptions {
            rpn_batch: 256,
            rpn_positive_fraction: 0.5,
            rpn_pre_nms_top_n: 2000,
            rpn_post_nms_top_n: 2000,
            roi_batch: 512,
            roi_positive_fraction: 0.25,
            stage_iou: vec![0.5, 0.6, 0.7],
            stage_weights: vec![1.0, 0.5, 0.25],
            mask_rois: 0,
            rpn_beta: 1.0 / 9.0,
            box_beta: 1.0,
        }
    }
}

impl StepOptions {
    /// Rejects settings that make no sense for a model of `stages` box stages.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self, stages: usize) -> Result<()> {
        let bad = |option, reason: &str| Err(Error::InvalidOption { option, reason: reason.into() });
        if self.rpn_batch == 0 || self.roi_batch == 0 {
            return bad("batch", "anchor and RoI batches must be positive");
        }
        if !(0.0..=1.0).contains(&self.rpn_positive_fraction)
            || !(0.0..=1.0).contains(&self.roi_positive_fraction)
        {
            return bad("positive_fraction", "must lie in [0, 1]");
        }
        if self.stage_iou.len() < stages || self.stage_weights.len() < stages {
            return bad("stage_iou/stage_weights", "one value per box stage");
        }
        if self.stage_iou.iter().any(|t| !(0.0..1.0).contains(t)) {
            return bad("stage_iou", "must lie in [0, 1)");
        }
        if self.rpn_beta <= 0.0 || self.box_beta <= 0.0 {
            return bad("beta", "must be positive");
        }
        Ok(())
    }
}

/// The loss terms of one step (before weighting by stage).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    /// RPN objectness.
    pub rpn_cls: f32,
    /// RPN boxes.
    pub rpn_box: f32,
    /// Per stage: classification.
    pub cls: Vec<f32>,
    /// Per stage: boxes.
    pub boxes: Vec<f32>,
    /// Per stage: masks.
    pub masks: Vec<f32>,
    /// The weighted sum that is minimised.
    pub total: f32,
}

/// The weighted total loss of one augmented sample (a tensor to differentiate) and its terms.
///
/// # Errors
/// Tensor failures; an image too small for the network.
pub fn losses<R: Rng>(
    model: &TrainableDetector,
    transform: &InputTransform,
    sample: &Sample,
    options: &StepOptions,
    rng: &mut R,
) -> Result<(Tensor, Losses)> {
    let conventions = model.conventions().clone();
    let (h, w) = (sample.height, sample.width);
    // The sample is already at its training scale: normalise and pad only.
    let t = InputTransform { min_size: h.min(w), max_size: h.max(w), ..transform.clone() };
    let input = t.apply(&sample.rgb, h, w);
    let (ph, pw) = input.padded;
    let plane = ph * pw;
    let hwc: Vec<f32> = (0..plane * 3).map(|i| input.data[(i % 3) * plane + i / 3]).collect();
    let x = Tensor::from_vec(hwc, (1, ph, pw, 3), &Device::Cpu)?;
    let rpn = model.rpn_forward(&x)?;
    let gt = &sample.boxes;
    let mut report = Losses::default();

    // RPN: anchors of every level, matched and sampled.
    let mut anchors = Vec::new();
    for (level, &(fh, fw)) in rpn.sizes.iter().enumerate() {
        anchors.extend(conventions.anchors.grid(level, fh, fw, ph, pw));
    }
    let assigned = match_boxes(gt, &anchors, &MatcherOptions::rpn());
    let (pos, neg) = sample_balanced(&assigned, options.rpn_batch, options.rpn_positive_fraction, rng);
    let sampled = pos.len() + neg.len();
    let idx: Vec<u32> = pos.iter().chain(&neg).map(|&i| i as u32).collect();
    let labels: Vec<f32> = (0..sampled).map(|k| if k < pos.len() { 1.0 } else { 0.0 }).collect();
    let logits = rpn.objectness.index_select(&Tensor::new(idx.as_slice(), &Device::Cpu)?, 0)?;
    let rpn_cls = bce_with_logits(&logits, &Tensor::new(labels.as_slice(), &Device::Cpu)?)?;
    let mut total = rpn_cls.clone();
    report.rpn_cls = rpn_cls.to_scalar::<f32>()?;
    if !pos.is_empty() {
        let targets: Vec<[f32; 4]> = pos
            .iter()
            .map(|&i| match assigned[i] {
                Assignment::Object(g) => conventions.rpn_coder.encode(&anchors[i], &gt[g]),
                _ => [0.0; 4],
            })
            .collect();
        let pred = rpn.deltas.index_select(&Tensor::new(&idx[..pos.len()], &Device::Cpu)?, 0)?;
        let rpn_box = (smooth_l1_sum(&pred, &targets, options.rpn_beta)? / sampled as f64)?;
        report.rpn_box = rpn_box.to_scalar::<f32>()?;
        total = (total + rpn_box)?;
    }

    // Proposals from the current RPN (no gradient).
    let objectness = rpn.objectness.to_vec1::<f32>()?;
    let deltas = rpn.deltas.to_vec2::<f32>()?;
    let mut levels = Vec::with_capacity(rpn.sizes.len());
    let mut at = 0;
    for &(fh, fw) in &rpn.sizes {
        let n = fh * fw * 3;
        levels.push(RpnLevelOutput {
            objectness: objectness[at..at + n].to_vec(),
            deltas: deltas[at..at + n].iter().map(|d| [d[0], d[1], d[2], d[3]]).collect(),
            height: fh,
            width: fw,
        });
        at += n;
    }
    let limits = ProposalLimits {
        pre_nms_top_n: options.rpn_pre_nms_top_n,
        post_nms_top_n: options.rpn_post_nms_top_n,
        nms_threshold: 0.7,
    };
    let mut rois: Vec<BoxXyxy> =
        select_proposals(&conventions, &limits, &levels, input.resized, input.padded)
            .into_iter()
            .map(|p| p.0)
            .collect();

    let classes = model.config().classes;
    let maps = &rpn.fpn[..4];
    for s in 0..model.config().stages {
        let proposals = rois.len();
        let mut candidates = rois.clone();
        candidates.extend_from_slice(gt);
        let assigned = match_boxes(gt, &candidates, &MatcherOptions::heads(options.stage_iou[s]));
        let (pos, neg) = sample_balanced(&assigned, options.roi_batch, options.roi_positive_fraction, rng);
        let chosen: Vec<usize> = pos.iter().chain(&neg).copied().collect();
        let chosen_rois: Vec<BoxXyxy> = chosen.iter().map(|&i| candidates[i]).collect();
        let matched: Vec<Option<usize>> = chosen
            .iter()
            .map(|&i| match assigned[i] {
                Assignment::Object(g) => Some(g),
                _ => None,
            })
            .collect();
        let labels: Vec<u32> =
            matched.iter().map(|m| m.map_or(classes as u32, |g| sample.classes[g] as u32)).collect();
        let pooled = roi_pool::pool(maps, &chosen_rois, &conventions.box_pool, &conventions)?;
        let (cls_logits, box_deltas) = model.box_head(s, &pooled)?;
        let cls_loss =
            candle_nn::loss::cross_entropy(&cls_logits, &Tensor::new(labels.as_slice(), &Device::Cpu)?)?;
        let weight = f64::from(options.stage_weights[s]);
        report.cls.push(cls_loss.to_scalar::<f32>()?);
        total = (total + (cls_loss * weight)?)?;
        let coder = conventions.stage_coders[s];
        if !pos.is_empty() {
            let targets: Vec<[f32; 4]> =
                (0..pos.len()).map(|k| coder.encode(&chosen_rois[k], &gt[matched[k].unwrap_or(0)])).collect();
            let pred = box_deltas.narrow(0, 0, pos.len())?;
            let box_loss = (smooth_l1_sum(&pred, &targets, options.box_beta)? / chosen.len() as f64)?;
            report.boxes.push(box_loss.to_scalar::<f32>()?);
            total = (total + (box_loss * weight)?)?;

            // Masks on (a subset of) the positives.
            let mut mask_pos: Vec<usize> = (0..pos.len()).collect();
            if options.mask_rois > 0 && mask_pos.len() > options.mask_rois {
                rand::seq::SliceRandom::shuffle(mask_pos.as_mut_slice(), rng);
                mask_pos.truncate(options.mask_rois);
                mask_pos.sort_unstable();
            }
            let mask_rois: Vec<BoxXyxy> = mask_pos.iter().map(|&k| chosen_rois[k]).collect();
            let pooled = roi_pool::pool(maps, &mask_rois, &conventions.mask_pool, &conventions)?;
            let logits = model.mask_head(s, &pooled)?;
            let (k, mh, mw, _) = logits.dims4()?;
            let mut onehot = vec![0.0f32; k * classes];
            let mut target = Vec::with_capacity(k * mh * mw);
            for (row, &kk) in mask_pos.iter().enumerate() {
                let g = matched[kk].unwrap_or(0);
                onehot[row * classes + sample.classes[g]] = 1.0;
                target.extend(
                    mask_target(&sample.masks[g], &chosen_rois[kk], mh)
                        .into_iter()
                        .map(|v| if v >= 0.5 { 1.0f32 } else { 0.0 }),
                );
            }
            let onehot = Tensor::from_vec(onehot, (k, 1, 1, classes), &Device::Cpu)?;
            let class_logits = logits.broadcast_mul(&onehot)?.sum(D::Minus1)?.flatten_all()?;
            let mask_loss =
                bce_with_logits(&class_logits, &Tensor::from_vec(target, k * mh * mw, &Device::Cpu)?)?;
            report.masks.push(mask_loss.to_scalar::<f32>()?);
            total = (total + (mask_loss * weight)?)?;
        } else {
            report.boxes.push(0.0);
            report.masks.push(0.0);
        }
        // The next stage starts from this stage's refined boxes, without the ground truth it was given.
        if s + 1 < model.config().stages {
            let d = box_deltas.detach().to_vec2::<f32>()?;
            let (rh, rw) = (input.resized.0 as f32, input.resized.1 as f32);
            rois = chosen
                .iter()
                .zip(&d)
                .filter(|(i, _)| **i < proposals)
                .map(|(&i, d)| boxes::clip(&coder.decode(&candidates[i], &[d[0], d[1], d[2], d[3]]), rw, rh))
                .filter(|b| b[2] > b[0] && b[3] > b[1])
                .collect();
        }
    }
    report.total = total.to_scalar::<f32>()?;
    Ok((total, report))
}

/// Mean binary cross-entropy of logits against 0/1 targets, in the stable form
/// `max(x, 0) − x·z + ln(1 + e^−|x|)`.
///
/// # Errors
/// Shape mismatch.
pub fn bce_with_logits(x: &Tensor, z: &Tensor) -> Result<Tensor> {
    let softplus = (x.abs()?.neg()?.exp()? + 1.0)?.log()?;
    Ok((x.relu()? - (x * z)? + softplus)?.mean_all()?)
}

/// Sum of smooth-L1 distances between predicted deltas `[K, 4]` and targets: `½d²/β` below β, `d − ½β` above.
///
/// # Errors
/// Shape mismatch.
pub fn smooth_l1_sum(pred: &Tensor, targets: &[[f32; 4]], beta: f32) -> Result<Tensor> {
    let flat: Vec<f32> = targets.iter().flatten().copied().collect();
    let t = Tensor::from_vec(flat, (targets.len(), 4), &Device::Cpu)?;
    let d = (pred - t)?.abs()?;
    let small = d.lt(f64::from(beta))?;
    let quadratic = (d.sqr()? * (0.5 / f64::from(beta)))?;
    let linear = (d - 0.5 * f64::from(beta))?;
    Ok(small.where_cond(&quadratic, &linear)?.sum_all()?.to_dtype(DType::F32)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn losses_match_hand_values() {
        let x = Tensor::new(&[0.0f32, 2.0, -3.0], &Device::Cpu).unwrap();
        let z = Tensor::new(&[1.0f32, 0.0, 0.0], &Device::Cpu).unwrap();
        // −ln σ(0) = ln 2; −ln(1 − σ(2)) = ln(1 + e²); −ln(1 − σ(−3)) = ln(1 + e⁻³).
        let want = (2f32.ln() + (1.0 + 2f32.exp()).ln() + (1.0 + (-3f32).exp()).ln()) / 3.0;
        let got = bce_with_logits(&x, &z).unwrap().to_scalar::<f32>().unwrap();
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        // Far-out logits stay finite.
        let big = Tensor::new(&[100.0f32, -100.0], &Device::Cpu).unwrap();
        let zz = Tensor::new(&[0.0f32, 1.0], &Device::Cpu).unwrap();
        assert!((bce_with_logits(&big, &zz).unwrap().to_scalar::<f32>().unwrap() - 100.0).abs() < 1e-3);

        // Smooth L1 with β = 1: |d| = 0.5 → 0.125; 2 → 1.5; 0 → 0; 1 → 0.5.
        let pred = Tensor::new(&[[0.5f32, 2.0, 0.0, -1.0]], &Device::Cpu).unwrap();
        let got = smooth_l1_sum(&pred, &[[0.0; 4]], 1.0).unwrap().to_scalar::<f32>().unwrap();
        assert!((got - (0.125 + 1.5 + 0.0 + 0.5)).abs() < 1e-6, "{got}");
    }
}
