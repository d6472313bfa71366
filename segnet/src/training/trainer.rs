//! The training loop: one augmented image per step in a seeded order, AdamW with warm-up and cosine decay,
//! checkpoints (weights, optimiser moments, step) written atomically every so many steps so that an interrupted
//! run resumes where it stopped, and the export of the trained detector for [`crate::Detector::load`].

use super::data::{Augment, Dataset};
use super::optim::{AdamW, AdamWOptions, learning_rate};
use super::step::{Losses, StepOptions, losses};
use super::trainable::{ModelConfig, TrainableDetector};
use crate::checkpoint::{DETECTOR_KEY, DetectorMetadata, read_safetensors, write_safetensors};
use crate::resize::InputTransform;
use crate::{Error, Result};
use candle_core::Tensor;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The metadata key of a training checkpoint.
pub const CHECKPOINT_KEY: &str = "heapscan.training";

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Steps (one image each).
    pub iterations: usize,
    /// Peak learning rate (2e-3).
    pub learning_rate: f64,
    /// Linear warm-up steps (100).
    pub warmup: usize,
    /// AdamW's constants.
    pub adamw: AdamWOptions,
    /// Short side images are scaled to before augmentation (their own size when 0).
    pub min_size: usize,
    /// Augmentation.
    pub augment: Augment,
    /// Sampling and losses.
    pub step: StepOptions,
    /// Seed of the weights, the image order and the augmentation.
    pub seed: u64,
    /// A checkpoint every this many steps (and at the end).
    pub checkpoint_every: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            iterations: 3000,
            learning_rate: 2e-3,
            warmup: 100,
            adamw: AdamWOptions::default(),
            min_size: 0,
            augment: Augment::default(),
            step: StepOptions { mask_rois: 64, ..StepOptions::default() },
            seed: 1,
            checkpoint_every: 100,
        }
    }
}

impl TrainOptions {
    /// Rejects settings that make no sense for `config`.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self, config: &ModelConfig) -> Result<()> {
        let bad = |option, reason: &str| Err(Error::InvalidOption { option, reason: reason.into() });
        if self.iterations == 0 {
            return bad("iterations", "must be positive");
        }
        if !(self.learning_rate > 0.0 && self.learning_rate < 1.0) {
            return bad("learning_rate", "must lie in (0, 1)");
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "must be positive");
        }
        self.augment.validate()?;
        self.step.validate(config.stages)
    }
}

/// Progress of one step, for a progress bar.
#[derive(Debug, Clone)]
pub struct StepReport {
    /// Steps done (1-based).
    pub step: usize,
    /// Of how many.
    pub of: usize,
    /// The step's losses.
    pub losses: Losses,
    /// Its learning rate.
    pub learning_rate: f64,
    /// The gradients' norm before clipping.
    pub grad_norm: f64,
}

/// What a finished training run reports.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Steps taken in all (including those before a resume).
    pub steps: usize,
    /// Step the run started from (0 unless resumed).
    pub resumed_from: usize,
    /// Mean losses over the last 10 % of the steps run.
    pub final_losses: Losses,
    /// Wall seconds of this run.
    pub seconds: f64,
}

/// A training run: the model, its optimiser and where it stands.
#[derive(Debug)]
pub struct Trainer {
    model: TrainableDetector,
    optimizer: AdamW,
    options: TrainOptions,
    class_names: Vec<String>,
}

impl Trainer {
    /// A fresh run.
    ///
    /// # Errors
    /// Invalid options.
    pub fn new(config: ModelConfig, class_names: Vec<String>, options: TrainOptions) -> Result<Self> {
        options.validate(&config)?;
        if class_names.len() != config.classes {
            return Err(Error::InvalidOption {
                option: "classes",
                reason: format!("{} class names for {} classes", class_names.len(), config.classes),
            });
        }
        let model = TrainableDetector::new(config, options.seed)?;
        Ok(Trainer { model, optimizer: AdamW::new(options.adamw.clone()), options, class_names })
    }

    /// A fresh run that starts from a detector checkpoint's weights (its architecture read off it) for a data set
    /// with `class_names`: fine-tuning, with new class heads when the class count differs. Returns the trainer and
    /// the layers that start afresh.
    ///
    /// # Errors
    /// An unreadable checkpoint, or one this family cannot start from.
    pub fn fine_tune(
        init: &Path,
        class_names: Vec<String>,
        options: TrainOptions,
    ) -> Result<(Self, Vec<String>)> {
        let weights = crate::Weights::read(init)?;
        // The anchors the model was trained with, when it says.
        let anchor_size = crate::checkpoint::detector_metadata(init)?
            .and_then(|m| m.anchor_sizes)
            .and_then(|s| s.first().copied());
        let mut config = ModelConfig { classes: class_names.len(), ..ModelConfig::from_weights(&weights)? };
        if let Some(a) = anchor_size {
            config.anchor_size = a;
        }
        let mut trainer = Trainer::new(config, class_names, options)?;
        let fresh = trainer.model.init_from(&weights)?;
        Ok((trainer, fresh))
    }

    /// Continues the run saved in a checkpoint, with its options (a larger `iterations` extends it).
    ///
    /// # Errors
    /// A file that is not a heapscan training checkpoint, or whose tensors do not fit its configuration.
    pub fn resume(path: &Path, iterations: Option<usize>) -> Result<Self> {
        let (meta, tensors) = read_safetensors(path, CHECKPOINT_KEY, "a heapscan training checkpoint")?;
        let bad = |reason: String| Error::Checkpoint { path: path.to_path_buf(), reason };
        let state: CheckpointState =
            serde_json::from_value(meta).map_err(|e| bad(format!("{CHECKPOINT_KEY}: {e}")))?;
        let mut options = state.options;
        if let Some(n) = iterations {
            options.iterations = n;
        }
        let mut trainer = Trainer::new(state.config, state.class_names, options)?;
        let tensors: BTreeMap<String, Tensor> = tensors.into_iter().collect();
        let params: BTreeMap<String, Tensor> = tensors
            .iter()
            .filter_map(|(k, t)| Some((k.strip_prefix("param.")?.to_string(), t.clone())))
            .collect();
        trainer.model.load_vars(&params).map_err(|e| bad(e.to_string()))?;
        trainer
            .optimizer
            .restore(state.steps, &tensors, trainer.model.vars())
            .map_err(|e| bad(e.to_string()))?;
        Ok(trainer)
    }

    /// Steps taken.
    pub fn steps(&self) -> usize {
        self.optimizer.steps()
    }

    /// The model being trained.
    pub fn model(&self) -> &TrainableDetector {
        &self.model
    }

    /// The run's options.
    pub fn options(&self) -> &TrainOptions {
        &self.options
    }

    /// Trains until `iterations` steps are done, writing a checkpoint to `checkpoint` (when given) every
    /// `checkpoint_every` steps and at the end; `progress` sees every step.
    ///
    /// # Errors
    /// A data set of other classes than the model's, tensor failures, or a checkpoint that cannot be written.
    pub fn train(
        &mut self,
        data: &Dataset,
        checkpoint: Option<&Path>,
        progress: impl FnMut(&StepReport),
    ) -> Result<TrainSummary> {
        self.train_for(data, checkpoint, usize::MAX, progress)
    }

    /// As [`Trainer::train`], stopping after at most `max_steps` steps of this run (an interruption, as far as
    /// the checkpoint is concerned, when it comes before `iterations`).
    ///
    /// # Errors
    /// As [`Trainer::train`].
    pub fn train_for(
        &mut self,
        data: &Dataset,
        checkpoint: Option<&Path>,
        max_steps: usize,
        mut progress: impl FnMut(&StepReport),
    ) -> Result<TrainSummary> {
        if data.class_names != self.class_names {
            return Err(Error::InvalidOption {
                option: "classes",
                reason: format!(
                    "the data set's categories ({}) differ from the model's ({})",
                    data.class_names.join(", "),
                    self.class_names.join(", ")
                ),
            });
        }
        let start = std::time::Instant::now();
        let resumed_from = self.steps();
        let total = self.options.iterations;
        let n = data.samples.len();
        let transform = InputTransform::default();
        let mut tail: Vec<Losses> = Vec::new();
        while self.steps() < total && self.steps() - resumed_from < max_steps {
            let step = self.steps();
            // The order of each epoch and the augmentation of each step depend on the seed and the step only, so
            // a resumed run draws what the uninterrupted one would have.
            let epoch = step / n;
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(&mut StdRng::seed_from_u64(self.options.seed ^ (0x9e37_79b9 + epoch as u64)));
            let sample = &data.samples[order[step % n]];
            let mut rng = StdRng::seed_from_u64(self.options.seed.wrapping_mul(1_000_003) ^ step as u64);
            let base = if self.options.min_size == 0 {
                1.0
            } else {
                self.options.min_size as f32 / sample.height.min(sample.width) as f32
            };
            let augmented = self.options.augment.apply(sample, base, &mut rng);
            let lr = learning_rate(self.options.learning_rate, step, self.options.warmup, total);
            if augmented.boxes.is_empty() {
                // The augmentation lost every instance: the step counts (a resumed run stays in step) but changes
                // nothing.
                self.optimizer.skip();
                continue;
            }
            let (loss, terms) = losses(&self.model, &transform, &augmented, &self.options.step, &mut rng)?;
            if !terms.total.is_finite() {
                return Err(Error::InvalidOption {
                    option: "learning_rate",
                    reason: format!("the loss diverged at step {} (lower the learning rate)", step + 1),
                });
            }
            let grads = loss.backward()?;
            let grad_norm = self.optimizer.step(self.model.vars(), &grads, lr)?;
            if (total - self.steps()) * 10 < (total - resumed_from).max(10) {
                tail.push(terms.clone());
            }
            progress(&StepReport {
                step: self.steps(),
                of: total,
                losses: terms,
                learning_rate: lr,
                grad_norm,
            });
            if let Some(path) = checkpoint
                && (self.steps().is_multiple_of(self.options.checkpoint_every) || self.steps() == total)
            {
                self.save_checkpoint(path)?;
            }
        }
        Ok(TrainSummary {
            steps: self.steps(),
            resumed_from,
            final_losses: mean_losses(&tail),
            seconds: start.elapsed().as_secs_f64(),
        })
    }

    /// Writes weights, optimiser moments and the step (atomically).
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let mut tensors: Vec<(String, Tensor)> =
            self.model.vars().iter().map(|(k, v)| (format!("param.{k}"), v.as_tensor().detach())).collect();
        tensors.extend(self.optimizer.state());
        let state = CheckpointState {
            steps: self.steps(),
            config: self.model.config().clone(),
            options: self.options.clone(),
            class_names: self.class_names.clone(),
        };
        let meta = serde_json::to_value(&state).map_err(|e| Error::Checkpoint {
            path: path.to_path_buf(),
            reason: format!("checkpoint state: {e}"),
        })?;
        write_safetensors(path, &tensors, CHECKPOINT_KEY, &meta)
    }

    /// Writes the trained detector in mmdetection's layout with its class names and training size, for
    /// [`crate::Detector::load`] and `heapscan detect`.
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn export(&self, path: &Path, min_size: usize, max_size: usize) -> Result<()> {
        let meta = DetectorMetadata {
            class_names: self.class_names.clone(),
            min_size,
            max_size,
            anchor_sizes: Some(self.model.config().anchor_sizes()),
        };
        let value = serde_json::to_value(&meta)
            .map_err(|e| Error::Checkpoint { path: path.to_path_buf(), reason: e.to_string() })?;
        write_safetensors(path, &self.model.export()?, DETECTOR_KEY, &value)
    }
}

/// The training state kept in a checkpoint's metadata.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    steps: usize,
    config: ModelConfig,
    options: TrainOptions,
    class_names: Vec<String>,
}

fn mean_losses(all: &[Losses]) -> Losses {
    let Some(first) = all.first() else { return Losses::default() };
    let n = all.len() as f32;
    let mean = |f: &dyn Fn(&Losses) -> f32| all.iter().map(f).sum::<f32>() / n;
    let per_stage = |f: &dyn Fn(&Losses) -> &Vec<f32>| {
        (0..f(first).len())
            .map(|s| all.iter().map(|l| f(l).get(s).copied().unwrap_or(0.0)).sum::<f32>() / n)
            .collect()
    };
    Losses {
        rpn_cls: mean(&|l| l.rpn_cls),
        rpn_box: mean(&|l| l.rpn_box),
        cls: per_stage(&|l| &l.cls),
        boxes: per_stage(&|l| &l.boxes),
        masks: per_stage(&|l| &l.masks),
        total: mean(&|l| l.total),
    }
}
