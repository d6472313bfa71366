//! Training the classifier: Adam on class-weighted softmax cross-entropy, early stopping on held-out geodesics.

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::dataset::{AnnotatedDepth, PairOptions, Pairs, image_pairs, pick_radius};
use crate::features::FeatureOptions;
use crate::model::GeodesicNet;
use crate::{Error, Result};

/// Options of [`train`], defaulting to the paper's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    /// Features (bins, normalisation).
    pub features: FeatureOptions,
    /// How geodesics are drawn.
    pub pairs: PairOptions,
    /// Most epochs (default 500).
    pub epochs: usize,
    /// Adam learning rate (default 1e-3).
    pub learning_rate: f64,
    /// Pairs per minibatch (default 2048).
    pub batch_size: usize,
    /// Stop when the validation accuracy has not improved for this many epochs (default 40); the best epoch's
    /// weights are kept.
    pub patience: usize,
    /// Share of the training pairs held out for validation when no validation image is given (default 0.1).
    pub holdout: f64,
    /// Seed of the weights and the shuffling.
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            features: FeatureOptions::default(),
            pairs: PairOptions::default(),
            epochs: 500,
            learning_rate: 1e-3,
            batch_size: 2048,
            patience: 40,
            holdout: 0.1,
            seed: 1,
        }
    }
}

/// One epoch, for progress reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpochReport {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean training loss.
    pub loss: f64,
    /// Class-balanced accuracy on the validation geodesics.
    pub validation_accuracy: f64,
}

/// What [`train`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainReport {
    /// Training geodesics (positives, negatives).
    pub train_pairs: (usize, usize),
    /// Validation geodesics (positives, negatives).
    pub validation_pairs: (usize, usize),
    /// Epochs run.
    pub epochs: usize,
    /// The epoch whose weights were kept.
    pub best_epoch: usize,
    /// Its class-balanced validation accuracy.
    pub best_validation_accuracy: f64,
    /// Pick radius (px, m).
    pub pick_radius: (f32, Option<f32>),
}

fn counts(p: &Pairs) -> (usize, usize) {
    let pos = p.labels.iter().filter(|&&l| l == 1).count();
    (pos, p.len() - pos)
}

/// Trains a model on annotated images; `validation` images (may be empty) drive early stopping.
///
/// # Errors
/// [`Error::Input`] when the images give no usable geodesics of both kinds; [`Error::Model`] for tensor errors.
pub fn train(
    images: &[AnnotatedDepth],
    validation: &[AnnotatedDepth],
    options: &TrainOptions,
    mut progress: impl FnMut(&EpochReport),
) -> Result<(GeodesicNet, TrainReport)> {
    options.features.validate()?;
    if images.is_empty() {
        return Err(Error::Input { what: "training".into(), reason: "no training image".into() });
    }
    let pick = pick_radius(images)?;
    let mut train = Pairs::default();
    for (k, image) in images.iter().enumerate() {
        let p = image_pairs(image, &options.features, &options.pairs, pick, options.pairs.seed + k as u64);
        train.features.extend(p.features);
        train.labels.extend(p.labels);
    }
    let m = options.features.bins;
    let mut valid = Pairs::default();
    if validation.is_empty() {
        // Hold out a seeded share of the pairs.
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut StdRng::seed_from_u64(options.seed ^ 0x5eed));
        let cut = ((train.len() as f64) * options.holdout).round() as usize;
        let mut rest = Pairs::default();
        for (k, &i) in order.iter().enumerate() {
            let target = if k < cut { &mut valid } else { &mut rest };
            target.features.extend_from_slice(&train.features[i * m..(i + 1) * m]);
            target.labels.push(train.labels[i]);
        }
        train = rest;
    } else {
        for (k, image) in validation.iter().enumerate() {
            let p = image_pairs(
                image,
                &options.features,
                &options.pairs,
                pick,
                options.pairs.seed + 1000 + k as u64,
            );
            valid.features.extend(p.features);
            valid.labels.extend(p.labels);
        }
    }
    let (pos, neg) = counts(&train);
    if pos == 0 || neg == 0 || valid.is_empty() {
        return Err(Error::Input {
            what: "training".into(),
            reason: format!(
                "{pos} same-item and {neg} cross-item geodesics, {} for validation: need both kinds",
                valid.len()
            ),
        });
    }

    // Standardisation from the training features.
    let n = train.len();
    let mut mean = vec![0.0f64; m];
    let mut var = vec![0.0f64; m];
    for row in train.features.chunks(m) {
        row.iter().enumerate().for_each(|(j, &x)| mean[j] += f64::from(x));
    }
    mean.iter_mut().for_each(|x| *x /= n as f64);
    for row in train.features.chunks(m) {
        row.iter().enumerate().for_each(|(j, &x)| var[j] += (f64::from(x) - mean[j]).powi(2));
    }
    let mut config = GeodesicNet::config_for(options.features, pick.0, pick.1);
    config.feature_mean = mean.iter().map(|&x| x as f32).collect();
    config.feature_std = var.iter().map(|&v| ((v / n as f64).sqrt() as f32).max(1e-6)).collect();

    let device = Device::Cpu;
    let varmap = VarMap::new();
    let net = GeodesicNet::new(VarBuilder::from_varmap(&varmap, DType::F32, &device), config)?;
    seeded_init(&varmap, options.seed)?;
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW { lr: options.learning_rate, weight_decay: 0.0, ..ParamsAdamW::default() },
    )?;
    // Class weights: each class contributes half of the loss.
    let class_weight = [n as f32 / (2.0 * neg as f32), n as f32 / (2.0 * pos as f32)];
    let x_all = Tensor::from_slice(&train.features, (n, m), &device)?;
    let y_all = Tensor::from_slice(&train.labels, n, &device)?;
    let w_all = Tensor::from_iter(train.labels.iter().map(|&l| class_weight[l as usize]), &device)?;
    let xv = Tensor::from_slice(&valid.features, (valid.len(), m), &device)?;

    let mut rng = StdRng::seed_from_u64(options.seed);
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut best = (f64::NEG_INFINITY, 0usize, Vec::<Tensor>::new());
    let mut epochs = 0;
    for epoch in 1..=options.epochs {
        epochs = epoch;
        order.shuffle(&mut rng);
        let mut total = 0.0;
        for chunk in order.chunks(options.batch_size.max(1)) {
            let idx = Tensor::from_slice(chunk, chunk.len(), &device)?;
            let (x, y, w) =
                (x_all.index_select(&idx, 0)?, y_all.index_select(&idx, 0)?, w_all.index_select(&idx, 0)?);
            let logp = candle_nn::ops::log_softmax(&net.logits(&x)?, 1)?;
            let picked = logp.gather(&y.unsqueeze(1)?, 1)?.squeeze(1)?;
            let loss = (picked * &w)?.neg()?.mean_all()?;
            opt.backward_step(&loss)?;
            total += f64::from(loss.to_scalar::<f32>()?) * chunk.len() as f64;
        }
        let acc = balanced_accuracy(&net, &xv, &valid.labels)?;
        let report = EpochReport { epoch, loss: total / n as f64, validation_accuracy: acc };
        progress(&report);
        if acc > best.0 + 1e-6 {
            best = (acc, epoch, snapshot(&varmap)?);
        } else if epoch - best.1 >= options.patience {
            break;
        }
    }
    restore(&varmap, &best.2)?;
    let report = TrainReport {
        train_pairs: (pos, neg),
        validation_pairs: counts(&valid),
        epochs,
        best_epoch: best.1,
        best_validation_accuracy: best.0,
        pick_radius: pick,
    };
    Ok((net, report))
}

/// Copies of the variables, in name order.
fn snapshot(varmap: &VarMap) -> Result<Vec<Tensor>> {
    let data = varmap.data().lock().map_err(|_| Error::Model("variable map lock poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    Ok(names.into_iter().map(|n| data[n].as_tensor().copy()).collect::<candle_core::Result<_>>()?)
}

/// Sets the variables, in name order, to a snapshot.
fn restore(varmap: &VarMap, values: &[Tensor]) -> Result<()> {
    let data = varmap.data().lock().map_err(|_| Error::Model("variable map lock poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for (n, v) in names.into_iter().zip(values) {
        data[n].set(v)?;
    }
    Ok(())
}

/// Re-draws every weight from a seeded generator (candle's CPU generator cannot be seeded): uniform in
/// `±1/√fan_in`, as PyTorch initialises linear layers.
fn seeded_init(varmap: &VarMap, seed: u64) -> Result<()> {
    let data = varmap.data().lock().map_err(|_| Error::Model("variable map lock poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = StdRng::seed_from_u64(seed);
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        // Weights are (out, in); biases (out) share the layer's fan-in, found from the weight beside them.
        let fan_in = if dims.len() == 2 {
            dims[1]
        } else {
            data.get(&name.replace(".bias", ".weight")).map_or(dims[0], |w| w.dims()[1])
        };
        let bound = 1.0 / (fan_in as f32).sqrt();
        let values: Vec<f32> = (0..var.elem_count()).map(|_| rng.random_range(-bound..bound)).collect();
        var.set(&Tensor::from_vec(values, dims, var.device())?)?;
    }
    Ok(())
}

/// Mean of the per-class accuracies at probability ½.
fn balanced_accuracy(net: &GeodesicNet, x: &Tensor, labels: &[u32]) -> Result<f64> {
    let predicted = net.logits(x)?.argmax(1)?.to_vec1::<u32>()?;
    let mut hit = [0usize; 2];
    let mut all = [0usize; 2];
    for (&p, &l) in predicted.iter().zip(labels) {
        all[l as usize] += 1;
        hit[l as usize] += usize::from(p == l);
    }
    let per: Vec<f64> = (0..2).filter(|&c| all[c] > 0).map(|c| hit[c] as f64 / all[c] as f64).collect();
    Ok(per.iter().sum::<f64>() / per.len().max(1) as f64)
}
