//! The classifier's forward pass for inference, on faer's matrix product: one call per round of endpoints
//! (about a thousand rows of `m` values), where candle's per-operation overhead would cost more than the
//! arithmetic. The standardisation is folded into the first layer; the two-way softmax is a logistic of the
//! logit difference. [`GeodesicNet::logits`](crate::GeodesicNet::logits) stays the training path; both give
//! the same probabilities (tested).

use candle_core::Tensor;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use heapscan_pointcloud::simd_state::clear_upper_simd_state;

use crate::Result;

/// One fully connected layer: `y = x · w + b`, with `w` stored `in × out`.
#[derive(Debug, Clone)]
struct Dense {
    w: Mat<f32>,
    b: Vec<f32>,
}

/// The network's weights, copied out of the tensors, ready for row batches.
#[derive(Debug, Clone)]
pub(crate) struct DenseMlp {
    layers: Vec<Dense>,
    inputs: usize,
}

impl DenseMlp {
    /// From the `(out, in)` weights and `(out)` biases of the layers, first to last, and the standardisation
    /// `(x − mean) / std` of the inputs.
    ///
    /// # Errors
    /// [`crate::Error::Model`] when a tensor cannot be read as f32.
    pub(crate) fn new(layers: &[(Tensor, Option<Tensor>)], mean: &[f32], std: &[f32]) -> Result<Self> {
        let mut out = Vec::with_capacity(layers.len());
        for (k, (weight, bias)) in layers.iter().enumerate() {
            let rows: Vec<Vec<f32>> = weight.to_vec2::<f32>()?;
            let (n_out, n_in) = (rows.len(), rows.first().map_or(0, Vec::len));
            let mut b = match bias {
                Some(t) => t.to_vec1::<f32>()?,
                None => vec![0.0; n_out],
            };
            let mut w = Mat::from_fn(n_in, n_out, |i, o| rows[o][i]);
            if k == 0 {
                // w·(x − μ)/σ + b = (w/σ)·x + (b − (w/σ)·μ)
                for o in 0..n_out {
                    for i in 0..n_in {
                        let scaled = w[(i, o)] / std[i];
                        w[(i, o)] = scaled;
                        b[o] -= scaled * mean[i];
                    }
                }
            }
            out.push(Dense { w, b });
        }
        let inputs = out.first().map_or(0, |l| l.w.nrows());
        Ok(Self { layers: out, inputs })
    }

    /// The probability of the second class (softmax over the last layer's two outputs) for each row of the
    /// row-major `n × inputs` features.
    pub(crate) fn second_class_probability(&self, features: &[f32]) -> Vec<f32> {
        let n = features.len() / self.inputs.max(1);
        let mut x: Vec<f32> = Vec::new();
        let mut width = self.inputs;
        let last = self.layers.len().saturating_sub(1);
        for (k, layer) in self.layers.iter().enumerate() {
            let outputs = layer.w.ncols();
            let mut y = vec![0.0f32; n * outputs];
            faer::linalg::matmul::matmul(
                MatMut::from_row_major_slice_mut(&mut y, n, outputs),
                Accum::Replace,
                MatRef::from_row_major_slice(if k == 0 { features } else { &x }, n, width),
                layer.w.as_ref(),
                1.0,
                Par::Seq,
            );
            clear_upper_simd_state();
            let relu = k < last;
            for row in y.chunks_exact_mut(outputs) {
                for (v, b) in row.iter_mut().zip(&layer.b) {
                    *v += b;
                    if relu {
                        *v = v.max(0.0);
                    }
                }
            }
            x = y;
            width = outputs;
        }
        // Clamped: past ±30 the probability is 0 or 1 to f32 precision, and exp never overflows.
        x.chunks_exact(width).map(|l| 1.0 / (1.0 + (l[0] - l[width - 1]).clamp(-30.0, 30.0).exp())).collect()
    }
}
