//! The paper's third heap finder: a small CNN regresses the heap's box from the whole photo reduced to 128 × 96
//! (four 3×3 convolution + max-pool stages, two fully connected layers, a sigmoid box `(x0, y0, x1, y1)` in
//! fractions of the photo), trained with L1 loss and horizontal flips.

use super::{HeapPhoto, HeapRegion, box_mask, downscale, load_model, save_model, seeded_init};
use crate::resize::resize_bilinear;
use crate::{Error, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::{
    AdamW, Conv2d, Conv2dConfig, Linear, Module, Optimizer, ParamsAdamW, VarBuilder, VarMap, conv2d, linear,
};
use heapscan_pointcloud::ColorImage;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// Network input width and height.
pub const INPUT: (usize, usize) = (128, 96);
const CHANNELS: [usize; 5] = [3, 16, 32, 64, 64];

/// Options of box-regression training.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CnnOptions {
    /// Training epochs.
    pub epochs: usize,
    /// Photos per step.
    pub batch: usize,
    /// AdamW learning rate.
    pub learning_rate: f64,
    /// Random seed (initial weights, order, flips).
    pub seed: u64,
}

impl Default for CnnOptions {
    fn default() -> Self {
        CnnOptions { epochs: 150, batch: 16, learning_rate: 1e-3, seed: 1 }
    }
}

/// The box regressor.
#[derive(Debug)]
pub struct BoxCnn {
    convs: Vec<Conv2d>,
    fc1: Linear,
    fc2: Linear,
}

/// The photo as the network's `[3, 96, 128]` input (values − 0.5), optionally mirrored.
fn input(image: &ColorImage, flip: bool) -> Vec<f32> {
    let (chw, w, h) = downscale(image, INPUT.0 * 2);
    let (iw, ih) = INPUT;
    let mut x = resize_bilinear(&chw, 3, h, w, ih, iw);
    if flip {
        for c in 0..3 {
            for y in 0..ih {
                x[(c * ih + y) * iw..(c * ih + y + 1) * iw].reverse();
            }
        }
    }
    x.iter_mut().for_each(|v| *v -= 0.5);
    x
}

impl BoxCnn {
    fn build(vb: VarBuilder<'_>) -> Result<Self> {
        let cfg = Conv2dConfig { padding: 1, ..Default::default() };
        let convs = (0..4)
            .map(|i| conv2d(CHANNELS[i], CHANNELS[i + 1], 3, cfg, vb.pp(format!("conv{i}"))))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let flat = CHANNELS[4] * (INPUT.0 / 16) * (INPUT.1 / 16);
        Ok(BoxCnn { convs, fc1: linear(flat, 128, vb.pp("fc1"))?, fc2: linear(128, 4, vb.pp("fc2"))? })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = x.clone();
        for c in &self.convs {
            x = c.forward(&x)?.relu()?.max_pool2d(2)?;
        }
        let x = self.fc1.forward(&x.flatten_from(1)?)?.relu()?;
        candle_nn::ops::sigmoid(&self.fc2.forward(&x)?)
    }

    /// Trains on photos with true masks; reports the mean L1 loss per epoch.
    ///
    /// # Errors
    /// No photo with a heap, bad options, tensor failures.
    pub fn train(photos: &[HeapPhoto], o: &CnnOptions, progress: &dyn Fn(usize, f32)) -> Result<Self> {
        if o.epochs == 0 || o.batch == 0 {
            return Err(Error::InvalidOption {
                option: "cnn",
                reason: "epochs and batch must be positive".into(),
            });
        }
        // (input, mirrored input, box, mirrored box) per photo.
        let mut data = Vec::new();
        for p in photos {
            let Some([x, y, w, h]) = p.truth_box() else { continue };
            let (fw, fh) = (p.image.width() as f32, p.image.height() as f32);
            let b = [x as f32 / fw, y as f32 / fh, (x + w) as f32 / fw, (y + h) as f32 / fh];
            let mirrored = [1.0 - b[2], b[1], 1.0 - b[0], b[3]];
            data.push((input(&p.image, false), input(&p.image, true), b, mirrored));
        }
        if data.is_empty() {
            return Err(Error::InvalidOption {
                option: "photos",
                reason: "no training photo has a heap mask".into(),
            });
        }
        let varmap = VarMap::new();
        let net = Self::build(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
        seeded_init(&varmap, o.seed)?;
        let mut opt = AdamW::new(
            varmap.all_vars(),
            ParamsAdamW { lr: o.learning_rate, weight_decay: 1e-4, ..Default::default() },
        )?;
        let mut rng = rand::rngs::StdRng::seed_from_u64(o.seed);
        let mut order: Vec<usize> = (0..data.len()).collect();
        let (iw, ih) = INPUT;
        for epoch in 0..o.epochs {
            order.shuffle(&mut rng);
            let mut total = 0.0f32;
            for chunk in order.chunks(o.batch) {
                let mut xs = Vec::with_capacity(chunk.len() * 3 * iw * ih);
                let mut ys = Vec::with_capacity(chunk.len() * 4);
                for &i in chunk {
                    let flip = rng.random_bool(0.5);
                    let (x, xm, b, bm) = &data[i];
                    xs.extend_from_slice(if flip { xm } else { x });
                    ys.extend_from_slice(if flip { bm } else { b });
                }
                let x = Tensor::from_vec(xs, (chunk.len(), 3, ih, iw), &Device::Cpu)?;
                let y = Tensor::from_vec(ys, (chunk.len(), 4), &Device::Cpu)?;
                let loss = (net.forward(&x)? - y)?.abs()?.mean_all()?;
                opt.backward_step(&loss)?;
                total += loss.to_scalar::<f32>()? * chunk.len() as f32;
            }
            progress(epoch + 1, total / data.len() as f32);
        }
        Ok(net)
    }

    /// The heap's box in the photo.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn find(&self, image: &ColorImage) -> Result<Option<HeapRegion>> {
        let (iw, ih) = INPUT;
        let x = Tensor::from_vec(input(image, false), (1, 3, ih, iw), &Device::Cpu)?;
        let b = self.forward(&x)?.flatten_all()?.to_vec1::<f32>()?;
        let (w, h) = (image.width() as f32, image.height() as f32);
        let x0 = (b[0].min(b[2]) * w).round().clamp(0.0, w) as u32;
        let x1 = (b[0].max(b[2]) * w).round().clamp(0.0, w) as u32;
        let y0 = (b[1].min(b[3]) * h).round().clamp(0.0, h) as u32;
        let y1 = (b[1].max(b[3]) * h).round().clamp(0.0, h) as u32;
        if x1 <= x0 || y1 <= y0 {
            return Ok(None);
        }
        let bbox = [x0, y0, x1 - x0, y1 - y0];
        Ok(Some(HeapRegion { bbox, mask: box_mask(bbox, image.width(), image.height()) }))
    }

    /// Writes the model (safetensors with its kind in the metadata).
    ///
    /// # Errors
    /// File errors.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut t = Vec::new();
        for (i, c) in self.convs.iter().enumerate() {
            t.push((format!("conv{i}.weight"), c.weight().clone()));
            if let Some(b) = c.bias() {
                t.push((format!("conv{i}.bias"), b.clone()));
            }
        }
        for (name, l) in [("fc1", &self.fc1), ("fc2", &self.fc2)] {
            t.push((format!("{name}.weight"), l.weight().clone()));
            if let Some(b) = l.bias() {
                t.push((format!("{name}.bias"), b.clone()));
            }
        }
        save_model(path, &t, &serde_json::json!({"kind": "cnn", "input": [INPUT.0, INPUT.1]}))
    }

    /// Reads a model written by [`BoxCnn::save`].
    ///
    /// # Errors
    /// [`Error::Checkpoint`] naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let (config, tensors) = load_model(path)?;
        let bad = |reason: String| Error::Checkpoint { path: path.to_path_buf(), reason };
        if config["kind"] != "cnn" {
            return Err(bad("not a box-regression CNN heap model".into()));
        }
        Self::build(VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu))
            .map_err(|e| bad(e.to_string()))
    }
}
