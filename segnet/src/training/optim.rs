//! AdamW (decoupled weight decay) whose moments can be saved and restored, so that an interrupted training resumes
//! exactly where it stopped (candle-nn's optimisers keep their state private), and the learning-rate schedule:
//! linear warm-up, then cosine decay.

use crate::{Error, Result};
use candle_core::{Tensor, Var, backprop::GradStore};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// AdamW's constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdamWOptions {
    /// β₁ (0.9).
    pub beta1: f64,
    /// β₂ (0.999).
    pub beta2: f64,
    /// ε (1e-8).
    pub eps: f64,
    /// Decoupled weight decay, applied to weights of rank ≥ 2 only (not to biases) (1e-4).
    pub weight_decay: f64,
    /// Gradients are scaled down to this global L2 norm when above it (10; 0 = no clipping).
    pub max_grad_norm: f64,
}

impl Default for AdamWOptions {
    fn default() -> Self {
        AdamWOptions { beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 1e-4, max_grad_norm: 10.0 }
    }
}

/// AdamW over named variables.
#[derive(Debug)]
pub struct AdamW {
    options: AdamWOptions,
    /// Steps taken.
    steps: usize,
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
}

impl AdamW {
    /// A fresh optimiser.
    pub fn new(options: AdamWOptions) -> Self {
        AdamW { options, steps: 0, m: BTreeMap::new(), v: BTreeMap::new() }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Counts a step without an update.
    pub fn skip(&mut self) {
        self.steps += 1;
    }

    /// One update at learning rate `lr`; returns the gradients' global norm before clipping.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn step(&mut self, vars: &BTreeMap<String, Var>, grads: &GradStore, lr: f64) -> Result<f64> {
        let o = &self.options;
        let mut sq = 0.0f64;
        for var in vars.values() {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
            }
        }
        let norm = sq.sqrt();
        let clip = if o.max_grad_norm > 0.0 && norm > o.max_grad_norm { o.max_grad_norm / norm } else { 1.0 };
        self.steps += 1;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - o.beta1.powi(t), 1.0 - o.beta2.powi(t));
        for (name, var) in vars {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let g = (g * clip)?;
            let m_prev = match self.m.get(name) {
                Some(m) => m.clone(),
                None => g.zeros_like()?,
            };
            let v_prev = match self.v.get(name) {
                Some(v) => v.clone(),
                None => g.zeros_like()?,
            };
            let m = ((m_prev * o.beta1)? + (&g * (1.0 - o.beta1))?)?;
            let v = ((v_prev * o.beta2)? + (g.sqr()? * (1.0 - o.beta2))?)?;
            let update = ((&m / c1)? / ((&v / c2)?.sqrt()? + o.eps)?)?;
            let w = var.as_tensor();
            let decayed = if w.rank() >= 2 { (w * (1.0 - lr * o.weight_decay))? } else { w.clone() };
            var.set(&(decayed - (update * lr)?)?)?;
            self.m.insert(name.clone(), m);
            self.v.insert(name.clone(), v);
        }
        Ok(norm)
    }

    /// The moments as named tensors (`adam_m.<name>`, `adam_v.<name>`).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let m = self.m.iter().map(|(k, t)| (format!("adam_m.{k}"), t.clone()));
        let v = self.v.iter().map(|(k, t)| (format!("adam_v.{k}"), t.clone()));
        m.chain(v).collect()
    }

    /// Restores the moments saved by [`AdamW::state`] after `steps` steps.
    ///
    /// # Errors
    /// A moment whose variable does not exist or has another shape.
    pub fn restore(
        &mut self,
        steps: usize,
        tensors: &BTreeMap<String, Tensor>,
        vars: &BTreeMap<String, Var>,
    ) -> Result<()> {
        self.steps = steps;
        for (key, t) in tensors {
            let (slot, name) = if let Some(n) = key.strip_prefix("adam_m.") {
                (&mut self.m, n)
            } else if let Some(n) = key.strip_prefix("adam_v.") {
                (&mut self.v, n)
            } else {
                continue;
            };
            let var = vars.get(name).ok_or_else(|| Error::InvalidOption {
                option: "checkpoint",
                reason: format!("optimiser state for an unknown weight {name}"),
            })?;
            if var.dims() != t.dims() {
                return Err(Error::WeightShape {
                    name: key.clone(),
                    expected: var.dims().to_vec(),
                    found: t.dims().to_vec(),
                });
            }
            slot.insert(name.to_string(), t.clone());
        }
        Ok(())
    }
}

/// Learning rate at `step` of `total`: linear warm-up from 0.1 % over `warmup` steps, then a cosine from `peak`
/// down to 5 % of it.
pub fn learning_rate(peak: f64, step: usize, warmup: usize, total: usize) -> f64 {
    if step < warmup {
        let f = (step + 1) as f64 / warmup as f64;
        return peak * (0.001 + 0.999 * f);
    }
    let span = total.saturating_sub(warmup).max(1) as f64;
    let progress = ((step - warmup) as f64 / span).min(1.0);
    let floor = 0.05 * peak;
    floor + (peak - floor) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn schedule_warms_up_then_decays_by_a_cosine() {
        assert!((learning_rate(1.0, 0, 10, 110) - (0.001 + 0.0999)).abs() < 1e-12);
        assert!((learning_rate(1.0, 9, 10, 110) - 1.0).abs() < 1e-12);
        assert!((learning_rate(1.0, 10, 10, 110) - 1.0).abs() < 1e-12);
        // Half-way through the decay: the mean of the peak and the 5 % floor.
        assert!((learning_rate(1.0, 60, 10, 110) - 0.525).abs() < 1e-12);
        assert!((learning_rate(1.0, 110, 10, 110) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn one_step_equals_the_hand_computed_update() {
        // Loss Σ w² at w = (1, −2) for a weight matrix (decayed) and b = 3 (not decayed): gradients 2w.
        let w = Var::from_tensor(&Tensor::new(&[[1.0f32, -2.0]], &Device::Cpu).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::new(&[3.0f32], &Device::Cpu).unwrap()).unwrap();
        let vars = BTreeMap::from([("w".to_string(), w.clone()), ("b".to_string(), b.clone())]);
        let loss = (w.sqr().unwrap().sum_all().unwrap() + b.sqr().unwrap().sum_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let o = AdamWOptions { weight_decay: 0.1, max_grad_norm: 0.0, ..AdamWOptions::default() };
        let mut adam = AdamW::new(o);
        let norm = adam.step(&vars, &grads, 0.01).unwrap();
        assert!((norm - (4.0f64 + 16.0 + 36.0).sqrt()).abs() < 1e-5);
        // First step: m̂ = g, v̂ = g², update = g / (|g| + ε) = sign(g); w ← w (1 − lr·wd) − lr·sign(g).
        let w_new = w.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!((w_new[0] - (1.0 * (1.0 - 0.001) - 0.01)).abs() < 1e-6);
        assert!((w_new[1] - (-2.0 * (1.0 - 0.001) + 0.01)).abs() < 1e-6);
        let b_new = b.as_tensor().to_vec1::<f32>().unwrap();
        assert!((b_new[0] - (3.0 - 0.01)).abs() < 1e-6);
        // The state round-trips.
        let state: BTreeMap<String, Tensor> = adam.state().into_iter().collect();
        let mut again = AdamW::new(AdamWOptions::default());
        again.restore(adam.steps(), &state, &vars).unwrap();
        assert_eq!(again.steps(), 1);
        assert_eq!(again.state().len(), 4);
    }
}
