//! P2–P5 held as plain channel-last arrays, and multi-level RoIAlign over them: each RoI pooled from the level
//! its size maps to (the framework's rule, [`Conventions::levels`]).

use crate::Result;
use crate::boxes::{self, BoxXyxy};
use crate::conventions::Conventions;
use crate::model::channel_last;
use crate::roi_align::{FeatureMap, RoiAlignOptions, roi_align_hwc};
use candle_core::{Device, Tensor};

/// P2–P5 as plain channel-last arrays for RoIAlign.
#[derive(Debug, Clone)]
pub struct FeatureMaps {
    levels: Vec<(Vec<f32>, usize, usize, usize)>,
}

impl FeatureMaps {
    /// Copies channel-last `[1, H, W, C]` maps out of their tensors.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn new(maps: &[Tensor]) -> Result<Self> {
        let levels = maps
            .iter()
            .map(|t| {
                let (_, h, w, c) = t.dims4()?;
                Ok((t.flatten_all()?.to_vec1::<f32>()?, c, h, w))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(FeatureMaps { levels })
    }

    /// Copies `[1, C, H, W]` maps out of their tensors.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn from_nchw(maps: &[Tensor]) -> Result<Self> {
        let hwc = maps.iter().map(|t| Ok(channel_last::to_nhwc(t)?)).collect::<Result<Vec<_>>>()?;
        Self::new(&hwc)
    }

    /// Multi-level RoIAlign: each RoI pooled from its level (stride 4 · 2^level) into `[K, C, S, S]`, or
    /// `[K, S, S, C]` when `channels_last`.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn pool(
        &self,
        rois: &[BoxXyxy],
        options: &RoiAlignOptions,
        conventions: &Conventions,
        channels_last: bool,
    ) -> Result<Tensor> {
        let (oh, ow) = options.output_size;
        let c = self.levels[0].1;
        let per = c * oh * ow;
        let mut out = vec![0.0f32; rois.len() * per];
        let assigned: Vec<usize> =
            rois.iter().map(|r| conventions.levels.level(boxes::area(r), self.levels.len())).collect();
        for (level, (data, channels, h, w)) in self.levels.iter().enumerate() {
            let idx: Vec<usize> = (0..rois.len()).filter(|&i| assigned[i] == level).collect();
            if idx.is_empty() {
                continue;
            }
            let subset: Vec<BoxXyxy> = idx.iter().map(|&i| rois[i]).collect();
            let o = RoiAlignOptions { spatial_scale: 1.0 / (4u32 << level) as f32, ..*options };
            let map = FeatureMap { data, channels: *channels, height: *h, width: *w };
            let pooled = roi_align_hwc(map, &subset, &o, channels_last);
            for (j, &i) in idx.iter().enumerate() {
                out[i * per..(i + 1) * per].copy_from_slice(&pooled[j * per..(j + 1) * per]);
            }
        }
        let shape = if channels_last { (rois.len(), oh, ow, c) } else { (rois.len(), c, oh, ow) };
        Ok(Tensor::from_vec(out, shape, &Device::Cpu)?)
    }
}
