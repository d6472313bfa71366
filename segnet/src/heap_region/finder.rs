//! The choice among the heap finders, and a loaded finder behind one call: what a pipeline asks for by name.

use std::path::{Path, PathBuf};
use std::time::Instant;

use heapscan_pointcloud::ColorImage;

use super::cnn::{BoxCnn, CnnOptions};
use super::detector::{DetectorFinderOptions, HeapDetector};
use super::mlp::{MlpOptions, PatchMlp};
use super::{HeapPhoto, HeapRegion, box_iou};
use crate::{Error, Result};

/// The heap finders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FinderKind {
    /// Canny edge density in 100 × 100 windows (no training; needs the `opencv` feature).
    Edges,
    /// Sliding-window MLP on 32 × 32 patches (a trained model).
    Mlp,
    /// Box-regression CNN (a trained model).
    Cnn,
    /// The compact Cascade Mask R-CNN trained on the one class `heap` (a trained model).
    Detector,
}

impl FinderKind {
    /// `edges`, `mlp`, `cnn` or `detector`.
    pub fn name(self) -> &'static str {
        match self {
            FinderKind::Edges => "edges",
            FinderKind::Mlp => "mlp",
            FinderKind::Cnn => "cnn",
            FinderKind::Detector => "detector",
        }
    }

    /// Epochs (MLP, CNN) or steps (detector) a training runs by default; 0 for edge density, which learns
    /// nothing.
    pub fn default_epochs(self) -> usize {
        match self {
            FinderKind::Edges => 0,
            FinderKind::Mlp => 8,
            FinderKind::Cnn => 150,
            FinderKind::Detector => 1500,
        }
    }

    /// Whether the finder needs a trained model file.
    pub fn needs_model(self) -> bool {
        self != FinderKind::Edges
    }
}

impl std::fmt::Display for FinderKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A loaded heap finder.
pub enum Finder {
    /// Edge density with its options.
    #[cfg(feature = "opencv")]
    Edges(super::edges::EdgeDensityOptions),
    /// The sliding-window MLP.
    Mlp(PatchMlp),
    /// The box CNN.
    Cnn(BoxCnn),
    /// The heap detector.
    Detector(Box<HeapDetector>),
}

impl Finder {
    /// Loads the finder of `kind`, with its trained `model` where it has one.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] when a learned finder has no model (or edge density is asked for without the
    /// `opencv` feature); the model's own loading errors.
    pub fn load(kind: FinderKind, model: Option<&Path>) -> Result<Self> {
        Ok(match (kind, model) {
            #[cfg(feature = "opencv")]
            (FinderKind::Edges, _) => Finder::Edges(super::edges::EdgeDensityOptions::default()),
            #[cfg(not(feature = "opencv"))]
            (FinderKind::Edges, _) => {
                return Err(Error::InvalidOption {
                    option: "finder",
                    reason: "edge density needs heapscan-segnet's `opencv` feature".into(),
                });
            }
            (FinderKind::Mlp, Some(m)) => Finder::Mlp(PatchMlp::load(m)?),
            (FinderKind::Cnn, Some(m)) => Finder::Cnn(BoxCnn::load(m)?),
            (FinderKind::Detector, Some(m)) => Finder::Detector(Box::new(HeapDetector::load(m)?)),
            (_, None) => {
                return Err(Error::InvalidOption {
                    option: "finder",
                    reason: format!(
                        "the {kind} finder needs a trained model (train one with `heapscan heap-region train`)"
                    ),
                });
            }
        })
    }

    /// The heap in `image`, if found.
    ///
    /// # Errors
    /// Those of the finder (an image too small for its windows, a tensor error).
    pub fn find(&self, image: &ColorImage) -> Result<Option<HeapRegion>> {
        match self {
            #[cfg(feature = "opencv")]
            Finder::Edges(o) => super::edges::find(image, o),
            Finder::Mlp(m) => m.find(image),
            Finder::Cnn(m) => m.find(image),
            Finder::Detector(m) => m.find(image),
        }
    }
}

/// A finder scored by box IoU against the true heap extent.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FinderEvaluation {
    /// Photos scored (those with a true heap mask).
    pub photos: usize,
    /// Photos without a true heap mask, left out.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy_seq")]
    pub skipped: Vec<PathBuf>,
    /// Mean box IoU (a photo where nothing is found scores 0).
    pub mean_iou: f64,
    /// Median box IoU.
    pub median_iou: f64,
    /// Share of photos with IoU ≥ 0.5.
    pub iou_at_least_0_5: f64,
    /// Milliseconds per photo.
    pub ms_per_photo: f64,
}

impl Finder {
    /// Scores the finder on `photos` by box IoU with their true heap extent; `progress(done, total)` per photo.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] when no photo has a true heap mask; the finder's own errors.
    pub fn evaluate(
        &self,
        photos: &[HeapPhoto],
        progress: &dyn Fn(usize, usize),
    ) -> Result<FinderEvaluation> {
        let started = Instant::now();
        let mut ious = Vec::new();
        let mut skipped = Vec::new();
        for (k, p) in photos.iter().enumerate() {
            match p.truth_box() {
                Some(truth) => ious.push(self.find(&p.image)?.map_or(0.0, |r| box_iou(&r.bbox, &truth))),
                None => skipped.push(p.path.clone()),
            }
            progress(k + 1, photos.len());
        }
        if ious.is_empty() {
            return Err(Error::InvalidOption {
                option: "photos",
                reason: "no photo with a true heap mask to score against".into(),
            });
        }
        let n = ious.len() as f64;
        let mut sorted = ious.clone();
        sorted.sort_by(f64::total_cmp);
        Ok(FinderEvaluation {
            photos: ious.len(),
            skipped,
            mean_iou: ious.iter().sum::<f64>() / n,
            median_iou: sorted[sorted.len() / 2],
            iou_at_least_0_5: ious.iter().filter(|&&v| v >= 0.5).count() as f64 / n,
            ms_per_photo: 1e3 * started.elapsed().as_secs_f64() / n,
        })
    }
}

/// What training a finder did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FinderTraining {
    /// The finder.
    pub kind: FinderKind,
    /// Photos trained on.
    pub photos: usize,
    /// Epochs (MLP, CNN) or steps (detector).
    pub epochs: usize,
    /// The last epoch's or step's loss.
    pub final_loss: f32,
    /// Wall time (s).
    pub seconds: f64,
    /// The model written.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub model: PathBuf,
}

/// Trains the learned finder `kind` on `photos` and writes its model to `out`: `epochs` epochs or steps for the
/// detector ([`FinderKind::default_epochs`] when `None`); `progress(epoch or step, loss)`.
///
/// # Errors
/// [`Error::InvalidOption`] for edge density, which learns nothing; training and writing errors.
pub fn train_finder(
    kind: FinderKind,
    photos: &[HeapPhoto],
    epochs: Option<usize>,
    seed: u64,
    out: &Path,
    progress: &dyn Fn(usize, f32),
) -> Result<FinderTraining> {
    let started = Instant::now();
    let last = std::cell::Cell::new(0.0f32);
    let track = |e: usize, loss: f32| {
        last.set(loss);
        progress(e, loss);
    };
    let epochs = epochs.unwrap_or(kind.default_epochs());
    let (epochs, final_loss) = match kind {
        FinderKind::Edges => {
            return Err(Error::InvalidOption {
                option: "finder",
                reason: "edge density has nothing to train".into(),
            });
        }
        FinderKind::Mlp => {
            let o = MlpOptions { epochs, seed, ..Default::default() };
            PatchMlp::train(photos, &o, &track)?.save(out)?;
            (o.epochs, last.get())
        }
        FinderKind::Cnn => {
            let o = CnnOptions { epochs, seed, ..Default::default() };
            BoxCnn::train(photos, &o, &track)?.save(out)?;
            (o.epochs, last.get())
        }
        FinderKind::Detector => {
            let o = DetectorFinderOptions { iterations: epochs, seed, ..Default::default() };
            let summary = HeapDetector::train(photos, &o, out, &track)?;
            (o.iterations, summary.final_losses.total)
        }
    };
    Ok(FinderTraining {
        kind,
        photos: photos.len(),
        epochs,
        final_loss,
        seconds: started.elapsed().as_secs_f64(),
        model: out.to_path_buf(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learned_finders_need_a_model_and_names_round_trip() {
        for kind in [FinderKind::Mlp, FinderKind::Cnn, FinderKind::Detector] {
            let e = Finder::load(kind, None).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains(kind.name()) && e.contains("trained model"), "{e}");
            let json = serde_json::to_string(&kind).unwrap_or_default();
            assert_eq!(json, format!("\"{}\"", kind.name()));
        }
    }
}
