//! Detector training in candle, as mmdetection trains a Cascade Mask R-CNN: target assignment
//! ([`targets`]: torchvision's matcher, balanced sampling, mask targets), the losses of one step ([`step`]), a
//! trainable model of the architecture [`crate::Detector`] runs ([`model`]) on channel-last ops with backward
//! passes ([`backward`], [`roi_pool`]), data and augmentation ([`data`]), AdamW with a resumable state
//! ([`optim`]) and the loop with checkpoints ([`trainer`]).

pub mod data;
pub mod optim;
pub mod roi_pool;
pub mod step;
pub mod targets;
pub mod trainable;
pub mod trainer;

pub use data::{Augment, Dataset, Sample};
pub use step::{Losses, StepOptions};
pub use trainable::{ModelConfig, TrainableDetector};
pub use trainer::{StepReport, TrainOptions, TrainSummary, Trainer};
