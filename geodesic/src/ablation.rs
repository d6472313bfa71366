//! The paper's ablations (§V): one setting varied at a time — the samples per geodesic, the number of training
//! images, the systematic sampler's circles (β), the profile normalisation — each trained afresh and scored on
//! held-out scenes by the paper's mean IoU.

use std::time::Instant;

use serde::Serialize;

use crate::segment::{EndpointSampler, SegmentOptions};
use crate::{
    AnnotatedDepth, Error, FeatureOptions, Method, Normalisation, PairOptions, Result, TrainOptions,
    evaluate, train,
};

/// What an ablation varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Ablation {
    /// Samples per geodesic: 5, 10, 20, 40.
    Bins,
    /// Training images: 1 to 5.
    Images,
    /// The systematic sampler's circles (β): 5, 10, 15, 20, 30 (ζ = 2°).
    Beta,
    /// Profile normalisation: each of [`Normalisation::ALL`].
    Normalisation,
}

/// One setting's result.
#[derive(Debug, Clone, Serialize)]
pub struct AblationRow {
    /// The setting (`bins 10`).
    pub run: String,
    /// The paper's mean IoU on the held-out scenes.
    pub mean_iou: f64,
    /// Mean one-to-one matched IoU.
    pub matched_iou: f64,
    /// COCO mask AP.
    pub mask_ap: f64,
    /// Instances segmented.
    pub instances: usize,
    /// Training time (s).
    pub train_seconds: f64,
    /// Milliseconds per instance.
    pub ms_per_instance: f64,
}

/// One setting to train and score: its label, training options, training images, inference options.
struct Setting {
    label: String,
    train: TrainOptions,
    images: usize,
    segment: SegmentOptions,
}

fn settings(vary: Ablation, images: usize, seed: u64) -> Vec<Setting> {
    let base = TrainOptions {
        pairs: PairOptions { seed, ..PairOptions::default() },
        seed,
        ..TrainOptions::default()
    };
    let plain = SegmentOptions::fast();
    let setting = |label: String, train: TrainOptions, images: usize, segment: SegmentOptions| Setting {
        label,
        train,
        images,
        segment,
    };
    match vary {
        Ablation::Bins => [5, 10, 20, 40]
            .map(|bins| {
                let o = TrainOptions { features: FeatureOptions { bins, ..base.features }, ..base.clone() };
                setting(format!("bins {bins}"), o, images, plain)
            })
            .into(),
        Ablation::Images => (1..=5).map(|n| setting(format!("images {n}"), base.clone(), n, plain)).collect(),
        Ablation::Beta => [5, 10, 15, 20, 30]
            .map(|beta| {
                let s = SegmentOptions {
                    sampler: EndpointSampler::Systematic { radii: beta, step_deg: 2.0 },
                    ..plain
                };
                setting(format!("beta {beta}"), base.clone(), images, s)
            })
            .into(),
        Ablation::Normalisation => Normalisation::ALL
            .iter()
            .map(|&n| {
                let o = TrainOptions {
                    features: FeatureOptions { normalisation: n, ..base.features },
                    ..base.clone()
                };
                setting(format!("normalisation {}", n.name()), o, images, plain)
            })
            .collect(),
    }
}

/// Runs the ablation `vary` on `train_all` (its last scene kept for early stopping; `images` training scenes
/// where they are not what varies) and scores each setting on `test`; `progress(done, total)` after each.
///
/// # Errors
/// [`Error::Input`] with too few training scenes for the ablation; training and evaluation errors.
pub fn ablate(
    vary: Ablation,
    train_all: &[AnnotatedDepth],
    test: &[AnnotatedDepth],
    images: usize,
    seed: u64,
    progress: &dyn Fn(usize, usize),
) -> Result<Vec<AblationRow>> {
    let runs = settings(vary, images, seed);
    let most = runs.iter().map(|r| r.images).max().unwrap_or(0);
    if train_all.len() < most + 1 {
        return Err(Error::Input {
            what: "training scenes".into(),
            reason: format!(
                "{} given: this ablation needs {} (the last one is for early stopping)",
                train_all.len(),
                most + 1
            ),
        });
    }
    let validation = &train_all[train_all.len() - 1..];
    let mut rows = Vec::with_capacity(runs.len());
    for (k, s) in runs.iter().enumerate() {
        let t = Instant::now();
        let (net, _) = train(&train_all[..s.images], validation, &s.train, |_| {})?;
        let train_seconds = t.elapsed().as_secs_f64();
        let r = evaluate(Method::Geodesic, Some(&net), test, &s.segment)?;
        rows.push(AblationRow {
            run: s.label.clone(),
            mean_iou: r.mean_iou,
            matched_iou: r.matched_iou,
            mask_ap: r.mask_ap.ap,
            instances: r.instances,
            train_seconds,
            ms_per_instance: r.ms_per_instance,
        });
        progress(k + 1, runs.len());
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_ablation_varies_one_setting_and_asks_for_enough_scenes() {
        let labels = |v| settings(v, 3, 1).into_iter().map(|s| s.label).collect::<Vec<_>>();
        assert_eq!(labels(Ablation::Bins), ["bins 5", "bins 10", "bins 20", "bins 40"]);
        assert_eq!(labels(Ablation::Images).len(), 5);
        assert_eq!(labels(Ablation::Beta)[0], "beta 5");
        assert_eq!(labels(Ablation::Normalisation).len(), Normalisation::ALL.len());
        let bins: Vec<usize> = settings(Ablation::Bins, 3, 1).iter().map(|s| s.train.features.bins).collect();
        assert_eq!(bins, [5, 10, 20, 40]);
        let images: Vec<usize> = settings(Ablation::Images, 3, 1).iter().map(|s| s.images).collect();
        assert_eq!(images, [1, 2, 3, 4, 5]);
        // Five training images and one for early stopping: two scenes are too few.
        let e = ablate(Ablation::Images, &[], &[], 3, 1, &|_, _| {})
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("needs 6"), "{e}");
    }
}
