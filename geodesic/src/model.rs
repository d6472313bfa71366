//! The classifier: an MLP `[m, 5m, m, m/2, 2]` with ReLU that says whether a geodesic stays inside one item, and
//! its file format (safetensors, with the configuration in the header's metadata).

use std::collections::HashMap;
use std::path::Path;
use std::sync::OnceLock;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder, linear};
use heapscan_pointcloud::io::{read_bytes, write_atomic};
use serde::{Deserialize, Serialize};

use crate::features::FeatureOptions;
use crate::inference::{DenseMlp, LANES, Scratch};
use crate::{Error, Result};

/// Metadata key holding the JSON configuration.
const CONFIG_KEY: &str = "heapscan.geodesic.config";
/// Format version written and accepted.
const FORMAT_VERSION: u32 = 1;

/// Everything a model file carries besides its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// File format version.
    pub format_version: u32,
    /// The features the network was trained on.
    pub features: FeatureOptions,
    /// Pick radius (m) from the annotated instances, when the training images came with intrinsics.
    pub pick_radius_m: Option<f32>,
    /// Pick radius (px) from the annotated instances.
    pub pick_radius_px: f32,
    /// Per-bin mean of the training features (standardisation).
    pub feature_mean: Vec<f32>,
    /// Per-bin standard deviation of the training features.
    pub feature_std: Vec<f32>,
    /// Class the model was trained for, if named.
    pub class: Option<String>,
}

/// The network and its configuration.
pub struct GeodesicNet {
    layers: Vec<Linear>,
    mean: Tensor,
    std: Tensor,
    /// The weights copied out for inference, at the first [`GeodesicNet::inside_probability`] call.
    dense: OnceLock<DenseMlp>,
    /// The configuration.
    pub config: ModelConfig,
}

/// Layer widths for `m` bins: `[m, 5m, m, max(m/2, 2), 2]`.
pub fn layer_sizes(m: usize) -> [usize; 5] {
    [m, 5 * m, m, (m / 2).max(2), 2]
}

impl GeodesicNet {
    /// Builds the layers under `vb` (fresh variables when `vb` comes from a `VarMap`).
    ///
    /// # Errors
    /// [`Error::Model`] when a weight is missing or of the wrong shape.
    pub fn new(vb: VarBuilder, config: ModelConfig) -> Result<Self> {
        let sizes = layer_sizes(config.features.bins);
        let mut layers = Vec::with_capacity(4);
        for i in 0..4 {
            layers.push(linear(sizes[i], sizes[i + 1], vb.pp(format!("fc{i}")))?);
        }
        let m = config.features.bins;
        if config.feature_mean.len() != m || config.feature_std.len() != m {
            return Err(Error::Model(format!(
                "standardisation has {} / {} values for {m} bins",
                config.feature_mean.len(),
                config.feature_std.len()
            )));
        }
        let device = vb.device().clone();
        let mean = Tensor::from_slice(&config.feature_mean, (1, m), &device)?;
        let std = Tensor::from_slice(&config.feature_std, (1, m), &device)?;
        Ok(Self { layers, mean, std, dense: OnceLock::new(), config })
    }

    /// Logits `(n, 2)` for raw features `(n, m)`.
    ///
    /// # Errors
    /// [`Error::Model`] for a tensor of the wrong shape.
    pub fn logits(&self, features: &Tensor) -> Result<Tensor> {
        let mut x = features.broadcast_sub(&self.mean)?.broadcast_div(&self.std)?;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x)?;
            if i + 1 < self.layers.len() {
                x = x.relu()?;
            }
        }
        Ok(x)
    }

    /// Probability that each geodesic stays inside one item, for features given row-major (`n × m`).
    ///
    /// Inference only: the weights are copied out of the tensors at the first call (a network trained on
    /// after that keeps answering with the weights it had then).
    ///
    /// # Errors
    /// [`Error::Model`] when the slice is not a whole number of rows.
    pub fn inside_probability(&self, features: &[f32]) -> Result<Vec<f32>> {
        let m = self.config.features.bins;
        if features.is_empty() {
            return Ok(Vec::new());
        }
        if !features.len().is_multiple_of(m) {
            return Err(Error::Model(format!("{} feature values are not rows of {m}", features.len())));
        }
        let dense = self.dense()?;
        Ok(dense.second_class_probability(features))
    }

    /// Probabilities for [`LANES`] geodesics at once, their features laid out by feature (`x[j][lane]`);
    /// lanes that hold no geodesic give a value to ignore. The same probabilities as
    /// [`GeodesicNet::inside_probability`], whatever the other lanes hold.
    ///
    /// # Errors
    /// [`Error::Model`] when `x` does not hold one row per feature.
    pub(crate) fn inside_probability_lanes(
        &self,
        x: &[[f32; LANES]],
        scratch: &mut Scratch,
    ) -> Result<[f32; LANES]> {
        let dense = self.dense()?;
        if x.len() != dense.inputs() {
            return Err(Error::Model(format!("{} feature rows for {} inputs", x.len(), dense.inputs())));
        }
        Ok(dense.lanes_probability(x, scratch))
    }

    /// The weights copied out for inference, at the first call.
    fn dense(&self) -> Result<&DenseMlp> {
        if let Some(d) = self.dense.get() {
            return Ok(d);
        }
        let layers: Vec<(Tensor, Option<Tensor>)> =
            self.layers.iter().map(|l| (l.weight().clone(), l.bias().cloned())).collect();
        let d = DenseMlp::new(&layers, &self.config.feature_mean, &self.config.feature_std)?;
        Ok(self.dense.get_or_init(|| d))
    }

    /// Reads a model file.
    ///
    /// # Errors
    /// [`Error::ModelFile`] naming the file when it is not a safetensors file of this format, its configuration
    /// is missing or of another version, or a weight is missing or misshapen.
    pub fn load(path: &Path) -> Result<Self> {
        let bad = |reason: String| Error::ModelFile { path: path.to_path_buf(), reason };
        let bytes = read_bytes(path)?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let json = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(CONFIG_KEY))
            .ok_or_else(|| bad(format!("no {CONFIG_KEY} metadata: not a heapscan geodesic model")))?;
        let config: ModelConfig =
            serde_json::from_str(json).map_err(|e| bad(format!("configuration does not parse: {e}")))?;
        if config.format_version != FORMAT_VERSION {
            return Err(bad(format!(
                "format version {} (this build reads {FORMAT_VERSION})",
                config.format_version
            )));
        }
        config.features.validate().map_err(|e| bad(e.to_string()))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| bad(format!("tensors: {e}")))?;
        let sizes = layer_sizes(config.features.bins);
        for i in 0..4 {
            for (name, shape) in [
                (format!("fc{i}.weight"), vec![sizes[i + 1], sizes[i]]),
                (format!("fc{i}.bias"), vec![sizes[i + 1]]),
            ] {
                match tensors.get(&name) {
                    None => return Err(bad(format!("weight {name} is missing"))),
                    Some(t) if t.dims() != shape.as_slice() => {
                        return Err(bad(format!(
                            "weight {name} has shape {:?}, the configuration ({} bins) needs {shape:?}",
                            t.dims(),
                            config.features.bins
                        )));
                    }
                    Some(_) => {}
                }
            }
        }
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        Self::new(vb, config).map_err(|e| bad(e.to_string()))
    }

    /// Writes the model (temporary file, then renamed).
    ///
    /// # Errors
    /// [`Error::Model`] when serialisation fails; file errors name the path.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (i, layer) in self.layers.iter().enumerate() {
            named.push((format!("fc{i}.weight"), layer.weight().clone()));
            if let Some(b) = layer.bias() {
                named.push((format!("fc{i}.bias"), b.clone()));
            }
        }
        let meta = HashMap::from([(
            CONFIG_KEY.to_string(),
            serde_json::to_string(&self.config).map_err(|e| Error::Model(e.to_string()))?,
        )]);
        let bytes = safetensors::serialize(named.iter().map(|(n, t)| (n.as_str(), t)), Some(meta))
            .map_err(|e| Error::Model(format!("safetensors: {e}")))?;
        write_atomic(path, |w| w.write_all(&bytes))?;
        Ok(())
    }

    /// A fresh configuration for `features`, with identity standardisation.
    pub fn config_for(
        features: FeatureOptions,
        pick_radius_px: f32,
        pick_radius_m: Option<f32>,
    ) -> ModelConfig {
        ModelConfig {
            format_version: FORMAT_VERSION,
            features,
            pick_radius_m,
            pick_radius_px,
            feature_mean: vec![0.0; features.bins],
            feature_std: vec![1.0; features.bins],
            class: None,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// A network of 10 bins with weights uniform in ±`weight`, biases uniform in `bias`, and the given
    /// standardisation.
    pub(crate) fn random_net(
        rng: &mut StdRng,
        weight: f32,
        bias: std::ops::Range<f32>,
        mean: Vec<f32>,
        std: Vec<f32>,
    ) -> GeodesicNet {
        let sizes = layer_sizes(10);
        let mut tensors = HashMap::new();
        for i in 0..4 {
            let (o, n) = (sizes[i + 1], sizes[i]);
            let w: Vec<f32> = (0..o * n).map(|_| rng.random_range(-weight..weight)).collect();
            let b: Vec<f32> = (0..o).map(|_| rng.random_range(bias.clone())).collect();
            tensors.insert(format!("fc{i}.weight"), Tensor::from_vec(w, (o, n), &Device::Cpu).unwrap());
            tensors.insert(format!("fc{i}.bias"), Tensor::from_vec(b, o, &Device::Cpu).unwrap());
        }
        let mut config = GeodesicNet::config_for(FeatureOptions::default(), 30.0, None);
        config.feature_mean = mean;
        config.feature_std = std;
        GeodesicNet::new(VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu), config).unwrap()
    }

    /// Probabilities of the inference path and of the training path (candle's softmax) may differ by this.
    const PATHS_AGREE: f32 = 1e-5;

    #[test]
    fn inference_and_training_paths_give_the_same_probabilities() {
        let m = 10;
        let mut rng = StdRng::seed_from_u64(7);
        let net = random_net(
            &mut rng,
            0.8,
            -0.3..0.3,
            (0..m).map(|j| 0.01 * j as f32 - 0.02).collect(),
            (0..m).map(|j| 0.02 + 0.005 * j as f32).collect(),
        );
        let rows = 257;
        let x: Vec<f32> = (0..rows * m).map(|_| rng.random_range(-0.5..0.5)).collect();
        let fast = net.inside_probability(&x).unwrap();
        let t = Tensor::from_slice(&x, (rows, m), &Device::Cpu).unwrap();
        let p = candle_nn::ops::softmax_last_dim(&net.logits(&t).unwrap()).unwrap();
        let slow = p.narrow(1, 1, 1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(fast.len(), rows);
        let worst = fast.iter().zip(&slow).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < PATHS_AGREE, "largest difference {worst}");
        // Both classes occur, so the comparison means something.
        assert!(slow.iter().any(|&p| p < 0.3) && slow.iter().any(|&p| p > 0.7), "{slow:?}");
    }
}
