//! Multi-level RoIAlign with a backward pass: the same sampling as inference ([`crate::roi_align`]), as a candle
//! op whose gradient scatters each bin's gradient back onto the four neighbours of each of its samples with the
//! bilinear weights (torchvision's `roi_align_backward`).

use crate::boxes::{self, BoxXyxy};
use crate::conventions::Conventions;
use crate::model::channel_last::slice;
use crate::roi_align::{FeatureMap, RoiAlignOptions, roi_align_hwc, roi_taps};
use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;

/// RoIAlign of one channel-last level `[1, H, W, C]` into `[K, PH, PW, C]`.
#[derive(Debug, Clone)]
struct RoiAlignLevel {
    rois: Vec<BoxXyxy>,
    options: RoiAlignOptions,
}

impl CustomOp1 for RoiAlignLevel {
    fn name(&self) -> &'static str {
        "roi-align-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "roi-align input")?;
        let (n, h, w, c) = l.shape().dims4()?;
        if n != 1 {
            candle_core::bail!("roi-align: one image per level expected, got {n}");
        }
        let map = FeatureMap { data: x, channels: c, height: h, width: w };
        let out = roi_align_hwc(map, &self.rois, &self.options, true);
        let (ph, pw) = self.options.output_size;
        Ok((CpuStorage::F32(out), Shape::from((self.rois.len(), ph, pw, c))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (_, h, w, c) = x.dims4()?;
        let g = grad.flatten_all()?.to_vec1::<f32>()?;
        let (ph, pw) = self.options.output_size;
        let bins = ph * pw;
        let taps: Vec<_> = self.rois.iter().map(|r| roi_taps(r, &self.options, h, w)).collect();
        let mut out = vec![0.0f32; h * w * c];
        // Channel blocks in parallel: each thread owns its channels of every pixel, so no two threads write the
        // same value.
        let threads = rayon::current_num_threads().max(1);
        let block = c.div_ceil(threads).max(1);
        let mut columns: Vec<Vec<f32>> =
            (0..c.div_ceil(block)).map(|_| vec![0.0f32; h * w * block]).collect();
        columns.par_iter_mut().enumerate().for_each(|(bi, acc)| {
            let (c0, c1) = (bi * block, ((bi + 1) * block).min(c));
            for (k, (roi_taps, per_bin, count)) in taps.iter().enumerate() {
                for bin in 0..bins {
                    let src = &g[(k * bins + bin) * c..(k * bins + bin + 1) * c];
                    for t in &roi_taps[bin * per_bin..(bin + 1) * per_bin] {
                        for j in 0..4 {
                            let wgt = t.w[j] / count;
                            if wgt == 0.0 {
                                continue;
                            }
                            let dst = &mut acc[t.pos[j] * block..t.pos[j] * block + (c1 - c0)];
                            for (d, v) in dst.iter_mut().zip(&src[c0..c1]) {
                                *d += wgt * v;
                            }
                        }
                    }
                }
            }
        });
        for (bi, acc) in columns.iter().enumerate() {
            let (c0, c1) = (bi * block, ((bi + 1) * block).min(c));
            for p in 0..h * w {
                out[p * c + c0..p * c + c1].copy_from_slice(&acc[p * block..p * block + (c1 - c0)]);
            }
        }
        Ok(Some(Tensor::from_vec(out, x.dims(), x.device())?))
    }
}

/// Multi-level RoIAlign of channel-last levels `[1, H, W, C]` (strides 4 · 2^level) with gradients: each RoI
/// from the level its size maps to, the result `[K, S, S, C]` in the RoIs' order.
///
/// # Errors
/// Tensor failures, or no RoIs.
pub fn pool(
    levels: &[Tensor],
    rois: &[BoxXyxy],
    options: &RoiAlignOptions,
    conventions: &Conventions,
) -> candle_core::Result<Tensor> {
    if rois.is_empty() {
        candle_core::bail!("roi-align: no RoIs");
    }
    let assigned: Vec<usize> =
        rois.iter().map(|r| conventions.levels.level(boxes::area(r), levels.len())).collect();
    let mut parts = Vec::new();
    let mut order = Vec::with_capacity(rois.len());
    for (level, map) in levels.iter().enumerate() {
        let idx: Vec<usize> = (0..rois.len()).filter(|&i| assigned[i] == level).collect();
        if idx.is_empty() {
            continue;
        }
        let op = RoiAlignLevel {
            rois: idx.iter().map(|&i| rois[i]).collect(),
            options: RoiAlignOptions { spatial_scale: 1.0 / (4u32 << level) as f32, ..*options },
        };
        parts.push(map.contiguous()?.apply_op1(op)?);
        order.extend(idx);
    }
    let stacked = Tensor::cat(&parts, 0)?;
    // Row j of `stacked` is RoI order[j]; put RoI i back at row i.
    let mut inverse = vec![0u32; rois.len()];
    for (j, &i) in order.iter().enumerate() {
        inverse[i] = j as u32;
    }
    let index = Tensor::from_vec(inverse, rois.len(), stacked.device())?;
    stacked.index_select(&index, 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::Layout;
    use candle_core::{Device, Var};

    #[test]
    fn pooling_equals_inference_and_its_gradient_equals_central_differences() {
        let conventions = Conventions::for_layout(Layout::Mmdetection, 3);
        // Two levels (strides 4 and 8) of a 32 × 24 image with 3 channels; values vary smoothly and not linearly.
        let level = |h: usize, w: usize, k: f32| {
            let v: Vec<f32> = (0..h * w * 3).map(|i| ((i as f32) * 0.37 * k).sin()).collect();
            Tensor::from_vec(v, (1, h, w, 3), &Device::Cpu).unwrap()
        };
        let maps = [level(6, 8, 1.0), level(3, 4, 1.3)];
        // One box per level by mmdetection's rule (√area < 112 → P2); the second one is large enough for P3.
        let rois = [[2.0, 3.0, 20.0, 15.0], [0.0, 0.0, 130.0, 120.0], [5.5, 1.5, 9.0, 7.25]];
        let options =
            RoiAlignOptions { output_size: (2, 2), spatial_scale: 1.0, sampling_ratio: 0, aligned: true };
        let pooled = pool(&maps, &rois, &options, &conventions).unwrap();
        let inference =
            crate::FeatureMaps::new(&maps).unwrap().pool(&rois, &options, &conventions, true).unwrap();
        let diff = (&pooled - &inference).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap();
        assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0);

        let r: Vec<f32> = (0..pooled.elem_count()).map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0).collect();
        let r = Tensor::from_vec(r, pooled.dims(), &Device::Cpu).unwrap();
        let vars: Vec<Var> = maps.iter().map(|m| Var::from_tensor(m).unwrap()).collect();
        let tensors: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let grads = (pool(&tensors, &rois, &options, &conventions).unwrap() * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for (l, var) in vars.iter().enumerate() {
            let analytic = grads.get(var).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let base = maps[l].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for (i, a) in analytic.iter().enumerate() {
                let loss = |d: f32| {
                    let mut shifted = maps.to_vec();
                    let mut v = base.clone();
                    v[i] += d;
                    shifted[l] = Tensor::from_vec(v, maps[l].dims(), &Device::Cpu).unwrap();
                    let p = pool(&shifted, &rois, &options, &conventions).unwrap();
                    (p * &r).unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap()
                };
                let numeric = (loss(1e-2) - loss(-1e-2)) / 2e-2;
                assert!((numeric - a).abs() < 1e-3, "level {l} value {i}: {numeric} vs {a}");
            }
        }
    }
}
