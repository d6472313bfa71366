//! Detector training in candle, as mmdetection trains a Cascade Mask R-CNN: target assignment
//! ([`targets`]: torchvision's matcher, balanced sampling, mask targets), the losses of one step ([`step`]), a
//! trainable model of the architecture [`crate::Detector`] runs ([`model`]) on channel-last ops with backward
//! passes ([`backward`], [`roi_pool`]), data and augmentation ([`data`]), AdamW with a resumable state
//! ([`optim`]) and the loop with checkpoints ([`trainer`]).

pub(crate) mod backward;
pub mod data;
pub mod model;
pub mod optim;
pub mod roi_pool;
pub mod step;
pub mod targets;
pub mod trainer;

pub use data::{Augment, Dataset, Sample};
pub use model::{ModelConfig, TrainableDetector};
pub use step::{Losses, StepOptions};
pub use trainer::{StepReport, TrainOptions, TrainSummary, Trainer};
