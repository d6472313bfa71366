//! The choice among the heap finders, and a loaded finder behind one call: what a pipeline asks for by name.

use std::path::Path;

use heapscan_pointcloud::ColorImage;

use super::HeapRegion;
use super::cnn::BoxCnn;
use super::detector::HeapDetector;
use super::mlp::PatchMlp;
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
