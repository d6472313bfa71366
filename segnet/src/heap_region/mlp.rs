//! The paper's second heap finder: an MLP (1024-512-2) classifies 32 × 32 grey patches of a sliding window as
//! heap or not; the largest connected group of heap windows is the region.

use super::{
    HeapPhoto, HeapRegion, downscale, grey, load_model, region_from_windows, save_model, seeded_init,
};
use crate::{Error, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Linear, Module, Optimizer, ParamsAdamW, VarBuilder, VarMap, linear};
use heapscan_pointcloud::ColorImage;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use std::path::Path;

/// Options of the sliding-window MLP.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MlpOptions {
    /// Width the photo is reduced to (px).
    pub working_width: usize,
    /// Patch side (px): the paper's 32 (1024 inputs).
    pub patch: usize,
    /// Window step (px).
    pub stride: usize,
    /// Hidden units: the paper's 512.
    pub hidden: usize,
    /// A training patch is heap when at least this share of its pixels is.
    pub positive_share: f64,
    /// Training epochs.
    pub epochs: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Random seed.
    pub seed: u64,
}

impl Default for MlpOptions {
    fn default() -> Self {
        MlpOptions {
            working_width: 320,
            patch: 32,
            stride: 16,
            hidden: 512,
            positive_share: 0.5,
            epochs: 8,
            learning_rate: 1e-3,
            seed: 1,
        }
    }
}

/// A trained patch classifier.
#[derive(Debug)]
pub struct PatchMlp {
    options: MlpOptions,
    fc1: Linear,
    fc2: Linear,
}

/// Patches of one photo at the working width: features (`patch²` grey values − 0.5 each) and the window grid.
fn patches(image: &ColorImage, o: &MlpOptions) -> (Vec<f32>, (usize, usize), f64) {
    let (chw, w, h) = downscale(image, o.working_width);
    let g = grey(&chw, w, h);
    let gw = if w >= o.patch { (w - o.patch) / o.stride + 1 } else { 0 };
    let gh = if h >= o.patch { (h - o.patch) / o.stride + 1 } else { 0 };
    let mut feats = Vec::with_capacity(gw * gh * o.patch * o.patch);
    for gy in 0..gh {
        for gx in 0..gw {
            for y in 0..o.patch {
                let row = (gy * o.stride + y) * w + gx * o.stride;
                feats.extend(g[row..row + o.patch].iter().map(|v| v - 0.5));
            }
        }
    }
    (feats, (gw, gh), image.width() as f64 / w as f64)
}

impl PatchMlp {
    fn build(vb: VarBuilder<'_>, o: &MlpOptions) -> Result<(Linear, Linear)> {
        let n = o.patch * o.patch;
        Ok((linear(n, o.hidden, vb.pp("fc1"))?, linear(o.hidden, 2, vb.pp("fc2"))?))
    }

    /// Trains on photos with true masks, with classes balanced by weighting; reports the loss per epoch.
    ///
    /// # Errors
    /// No photo with a mask, bad options, tensor failures.
    pub fn train(photos: &[HeapPhoto], o: &MlpOptions, progress: &dyn Fn(usize, f32)) -> Result<Self> {
        if o.patch == 0 || o.stride == 0 || o.hidden == 0 || o.epochs == 0 {
            return Err(Error::InvalidOption {
                option: "mlp",
                reason: "patch, stride, hidden and epochs must be positive".into(),
            });
        }
        let mut feats = Vec::new();
        let mut labels = Vec::new();
        for p in photos {
            let Some(truth) = &p.truth else { continue };
            let (f, (gw, gh), scale) = patches(&p.image, o);
            feats.extend(f);
            for gy in 0..gh {
                for gx in 0..gw {
                    let x0 = ((gx * o.stride) as f64 * scale) as u32;
                    let y0 = ((gy * o.stride) as f64 * scale) as u32;
                    let side = (o.patch as f64 * scale) as u32;
                    let (mut on, mut all) = (0usize, 0usize);
                    for v in (y0..(y0 + side).min(truth.height())).step_by(2) {
                        for u in (x0..(x0 + side).min(truth.width())).step_by(2) {
                            all += 1;
                            on += usize::from(truth.get(u, v));
                        }
                    }
                    labels.push(u32::from(all > 0 && on as f64 >= o.positive_share * all as f64));
                }
            }
        }
        let n = labels.len();
        if n == 0 {
            return Err(Error::InvalidOption {
                option: "photos",
                reason: "no training photo has a heap mask".into(),
            });
        }
        let positives = labels.iter().filter(|&&l| l == 1).count().max(1);
        let weights = [n as f32 / (2.0 * (n - positives).max(1) as f32), n as f32 / (2.0 * positives as f32)];
        let dim = o.patch * o.patch;
        let x = Tensor::from_vec(feats, (n, dim), &Device::Cpu)?;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let (fc1, fc2) = Self::build(vb, o)?;
        seeded_init(&varmap, o.seed)?;
        let mut opt = AdamW::new(
            varmap.all_vars(),
            ParamsAdamW { lr: o.learning_rate, weight_decay: 0.0, ..Default::default() },
        )?;
        let mut rng = rand::rngs::StdRng::seed_from_u64(o.seed);
        let mut order: Vec<u32> = (0..n as u32).collect();
        for epoch in 0..o.epochs {
            order.shuffle(&mut rng);
            let mut total = 0.0f32;
            for chunk in order.chunks(256) {
                let idx = Tensor::from_slice(chunk, chunk.len(), &Device::Cpu)?;
                let xb = x.index_select(&idx, 0)?;
                let yb: Vec<u32> = chunk.iter().map(|&i| labels[i as usize]).collect();
                let wb: Vec<f32> = yb.iter().map(|&l| weights[l as usize]).collect();
                let logits = fc2.forward(&fc1.forward(&xb)?.relu()?)?;
                let logp = candle_nn::ops::log_softmax(&logits, 1)?;
                let picked =
                    logp.gather(&Tensor::from_vec(yb, (chunk.len(), 1), &Device::Cpu)?, 1)?.squeeze(1)?;
                let loss = (picked * Tensor::from_vec(wb, chunk.len(), &Device::Cpu)?)?.mean_all()?.neg()?;
                opt.backward_step(&loss)?;
                total += loss.to_scalar::<f32>()? * chunk.len() as f32;
            }
            progress(epoch + 1, total / n as f32);
        }
        Ok(PatchMlp { options: o.clone(), fc1, fc2 })
    }

    /// Probability of heap for each window, and the grid.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn window_scores(&self, image: &ColorImage) -> Result<(Vec<f32>, (usize, usize), f64)> {
        let (f, grid, scale) = patches(image, &self.options);
        let dim = self.options.patch * self.options.patch;
        if f.is_empty() {
            return Ok((Vec::new(), grid, scale));
        }
        let x = Tensor::from_vec(f, (grid.0 * grid.1, dim), &Device::Cpu)?;
        let p = candle_nn::ops::softmax(&self.fc2.forward(&self.fc1.forward(&x)?.relu()?)?, 1)?;
        Ok((p.narrow(1, 1, 1)?.flatten_all()?.to_vec1()?, grid, scale))
    }

    /// Finds the heap: windows with probability > ½, their largest connected group.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn find(&self, image: &ColorImage) -> Result<Option<HeapRegion>> {
        let (scores, grid, scale) = self.window_scores(image)?;
        let kept: Vec<bool> = scores.iter().map(|&p| p > 0.5).collect();
        Ok(region_from_windows(
            &kept,
            grid,
            self.options.stride,
            self.options.patch,
            scale,
            (image.width(), image.height()),
        ))
    }

    /// Writes the model (safetensors with its options in the metadata).
    ///
    /// # Errors
    /// File errors.
    pub fn save(&self, path: &Path) -> Result<()> {
        let t = vec![
            ("fc1.weight".to_string(), self.fc1.weight().clone()),
            (
                "fc1.bias".to_string(),
                self.fc1
                    .bias()
                    .cloned()
                    .ok_or_else(|| Error::InvalidOption { option: "fc1", reason: "no bias".into() })?,
            ),
            ("fc2.weight".to_string(), self.fc2.weight().clone()),
            (
                "fc2.bias".to_string(),
                self.fc2
                    .bias()
                    .cloned()
                    .ok_or_else(|| Error::InvalidOption { option: "fc2", reason: "no bias".into() })?,
            ),
        ];
        save_model(path, &t, &serde_json::json!({"kind": "mlp", "options": self.options}))
    }

    /// Reads a model written by [`PatchMlp::save`].
    ///
    /// # Errors
    /// [`Error::Checkpoint`] naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let (config, tensors) = load_model(path)?;
        let bad = |reason: &str| Error::Checkpoint { path: path.to_path_buf(), reason: reason.into() };
        if config["kind"] != "mlp" {
            return Err(bad("not a sliding-window MLP heap model"));
        }
        let options: MlpOptions =
            serde_json::from_value(config["options"].clone()).map_err(|e| bad(&e.to_string()))?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let (fc1, fc2) = Self::build(vb, &options).map_err(|e| bad(&e.to_string()))?;
        Ok(PatchMlp { options, fc1, fc2 })
    }
}
