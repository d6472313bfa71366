//! The classifier's forward pass for inference: [`LANES`] geodesics at a time, one per lane of an AVX2
//! register (pulp's safe wrappers; plain loops where the CPU has no AVX2, with the same operations in the
//! same order, so the same bits). The network is
//! tiny (`m → 5m → m → m/2 → 2`, some 1,000 multiply–adds per geodesic), so a general matrix product's set-up
//! would cost more than the arithmetic; and each lane does the same operations in the same order whatever the
//! other lanes hold, so a geodesic's probability does not depend on which others it was batched with (rounds
//! stop early per sector, [`crate::segment`]). The standardisation is folded into the first layer; the two-way
//! softmax is a logistic of the logit difference. [`GeodesicNet::logits`](crate::GeodesicNet::logits) stays the
//! training path; both give the same probabilities (tested).

use candle_core::Tensor;

use crate::Result;

/// Geodesics classified together: the f32 lanes of an AVX2 vector.
pub(crate) const LANES: usize = 8;

/// Features of [`LANES`] geodesics, laid out by feature: `x[j][lane]` is feature `j` of that lane's geodesic.
pub(crate) type LaneBlock = Vec<[f32; LANES]>;

/// One fully connected layer: `y = w · x + b`, with `w` stored `out × in`, row-major.
#[derive(Debug, Clone)]
struct Dense {
    w: Vec<f32>,
    /// `w` again for the AVX2 sums: block after block of `blocks`, each input by input (the block's weights
    /// of input 0, then of input 1, …).
    blocked: Vec<f32>,
    /// The outputs summed together on AVX2 ([`output_blocks`]).
    blocks: Vec<OutputBlock>,
    b: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

impl Dense {
    /// The layer of weights `w` (`outputs × inputs`, row-major) and biases `b`.
    fn new(w: Vec<f32>, b: Vec<f32>, inputs: usize, outputs: usize) -> Self {
        let blocks = output_blocks(outputs, inputs);
        let blocked = blocks
            .iter()
            .flat_map(|k| (0..inputs).flat_map(move |i| (k.first..k.first + k.size).map(move |r| (r, i))))
            .map(|(r, i)| w[r * inputs + i])
            .collect();
        Self { w, blocked, blocks, b, inputs, outputs }
    }
}

/// Outputs summed together on AVX2.
#[derive(Debug, Clone, Copy)]
struct OutputBlock {
    /// The first output.
    first: usize,
    /// How many: [`OUTPUT_BLOCK`], 4, 2 or 1.
    size: usize,
    /// Where its weights start in [`Dense::blocked`].
    at: usize,
}

/// The outputs in blocks of [`OUTPUT_BLOCK`], then one each of 4, 2 and 1 as the rest needs.
fn output_blocks(outputs: usize, inputs: usize) -> Vec<OutputBlock> {
    let mut blocks = Vec::new();
    let (mut first, mut at) = (0, 0);
    let mut push = |size: usize| {
        blocks.push(OutputBlock { first, size, at });
        (first, at) = (first + size, at + size * inputs);
    };
    for _ in 0..outputs / OUTPUT_BLOCK {
        push(OUTPUT_BLOCK);
    }
    // The rest, under OUTPUT_BLOCK = 8, by its binary digits.
    const { assert!(OUTPUT_BLOCK == 8) };
    for size in [4, 2, 1] {
        if (outputs % OUTPUT_BLOCK) & size != 0 {
            push(size);
        }
    }
    blocks
}

/// The network's weights, copied out of the tensors, ready for blocks of lanes.
#[derive(Debug, Clone)]
pub(crate) struct DenseMlp {
    layers: Vec<Dense>,
    inputs: usize,
    widest: usize,
}

/// Activations of one block between layers, reused from block to block.
#[derive(Debug, Clone, Default)]
pub(crate) struct Scratch {
    a: LaneBlock,
    b: LaneBlock,
}

impl DenseMlp {
    /// From the `(out, in)` weights and `(out)` biases of the layers, first to last, and the standardisation
    /// `(x − mean) / std` of the inputs.
    ///
    /// # Errors
    /// [`crate::Error::Model`] when a tensor cannot be read as f32 or the layers do not chain.
    pub(crate) fn new(layers: &[(Tensor, Option<Tensor>)], mean: &[f32], std: &[f32]) -> Result<Self> {
        let mut out: Vec<Dense> = Vec::with_capacity(layers.len());
        for (k, (weight, bias)) in layers.iter().enumerate() {
            let rows: Vec<Vec<f32>> = weight.to_vec2::<f32>()?;
            let (outputs, inputs) = (rows.len(), rows.first().map_or(0, Vec::len));
            let chained = out.last().is_none_or(|l: &Dense| l.outputs == inputs);
            if !chained || (k == 0 && (mean.len() != inputs || std.len() != inputs)) {
                return Err(crate::Error::Model(format!("layer {k} of {inputs} inputs does not fit")));
            }
            let mut b = match bias {
                Some(t) => t.to_vec1::<f32>()?,
                None => vec![0.0; outputs],
            };
            let mut w: Vec<f32> = rows.concat();
            if k == 0 {
                // w·(x − μ)/σ + b = (w/σ)·x + (b − (w/σ)·μ)
                for o in 0..outputs {
                    for i in 0..inputs {
                        let scaled = w[o * inputs + i] / std[i];
                        w[o * inputs + i] = scaled;
                        b[o] -= scaled * mean[i];
                    }
                }
            }
            out.push(Dense::new(w, b, inputs, outputs));
        }
        let inputs = out.first().map_or(0, |l| l.inputs);
        let widest = out.iter().map(|l| l.outputs).max().unwrap_or(0);
        Ok(Self { layers: out, inputs, widest })
    }

    /// Features per geodesic.
    pub(crate) fn inputs(&self) -> usize {
        self.inputs
    }

    /// The probability of the second class for each lane of `x` (`inputs` rows of lanes); lanes that hold no
    /// geodesic give a value to ignore.
    pub(crate) fn lanes_probability(&self, x: &[[f32; LANES]], scratch: &mut Scratch) -> [f32; LANES] {
        scratch.a.resize(self.widest, [0.0; LANES]);
        scratch.b.resize(self.widest, [0.0; LANES]);
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = pulp::x86::V3::try_new() {
            return pulp::Simd::vectorize(simd, Forward { mlp: self, x, scratch, simd: Avx2(simd) });
        }
        Forward { mlp: self, x, scratch, simd: Plain }.run()
    }

    /// The probability of the second class for each row of the row-major `n × inputs` features.
    pub(crate) fn second_class_probability(&self, features: &[f32]) -> Vec<f32> {
        let m = self.inputs.max(1);
        let mut scratch = Scratch::default();
        let mut x: LaneBlock = vec![[0.0; LANES]; m];
        let mut out = Vec::with_capacity(features.len() / m);
        for block in features.chunks(m * LANES) {
            let rows = block.len() / m;
            for (lane, row) in block.chunks_exact(m).enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    x[j][lane] = v;
                }
            }
            out.extend_from_slice(&self.lanes_probability(&x, &mut scratch)[..rows]);
        }
        out
    }
}

/// How a layer's sums are computed: on AVX2 registers or in plain loops, with the same operations in the same
/// order: each term a fused multiply–add (one rounding; `f32::mul_add` in the plain loops rounds the same
/// way, in hardware or not).
trait LaneOps: Copy {
    /// `output = w · input + b` per lane, then the ReLU when `relu`; each output's sum runs over the inputs in
    /// order.
    fn dense(self, layer: &Dense, input: &[[f32; LANES]], output: &mut [[f32; LANES]], relu: bool);
}

/// Plain loops.
#[derive(Clone, Copy)]
struct Plain;

impl LaneOps for Plain {
    #[inline(always)]
    fn dense(self, layer: &Dense, input: &[[f32; LANES]], output: &mut [[f32; LANES]], relu: bool) {
        for ((out, w_row), &bias) in output.iter_mut().zip(layer.w.chunks_exact(layer.inputs)).zip(&layer.b) {
            let mut acc = [0.0f32; LANES];
            for (x, &w) in input.iter().zip(w_row) {
                for l in 0..LANES {
                    acc[l] = w.mul_add(x[l], acc[l]);
                }
            }
            for (o, a) in out.iter_mut().zip(acc) {
                let v = a + bias;
                *o = if relu && (v.is_nan() || v <= 0.0) { 0.0 } else { v };
            }
        }
    }
}

/// AVX2 registers, [`OUTPUT_BLOCK`] outputs summed side by side so that their additions overlap (one
/// output's sum alone is a chain of additions, each waiting for the one before).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx2(pulp::x86::V3);

/// Outputs summed together on AVX2.
const OUTPUT_BLOCK: usize = 8;

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    /// The `K` outputs of `block` in `layer`.
    #[inline(always)]
    fn outputs<const K: usize>(
        self,
        layer: &Dense,
        block: OutputBlock,
        input: &[[f32; LANES]],
        output: &mut [[f32; LANES]],
        relu: bool,
    ) {
        use pulp::{Simd, cast, f32x8};
        let s = self.0;
        let (o, at) = (block.first, block.at);
        let (weights, _) = layer.blocked[at..at + layer.inputs * K].as_chunks::<K>();
        let mut acc = [s.splat_f32s(0.0); K];
        for (x, w) in input.iter().zip(weights) {
            let x: f32x8 = cast(*x);
            for (acc, &w) in acc.iter_mut().zip(w) {
                *acc = s.mul_add_f32s(s.splat_f32s(w), x, *acc);
            }
        }
        for (k, acc) in acc.into_iter().enumerate() {
            let v = s.add_f32s(acc, s.splat_f32s(layer.b[o + k]));
            // max(NaN, 0) is 0, as in the plain loops.
            output[o + k] = cast(if relu { s.max_f32s(v, s.splat_f32s(0.0)) } else { v });
        }
    }
}

#[cfg(target_arch = "x86_64")]
impl LaneOps for Avx2 {
    #[inline(always)]
    fn dense(self, layer: &Dense, input: &[[f32; LANES]], output: &mut [[f32; LANES]], relu: bool) {
        for &block in &layer.blocks {
            match block.size {
                OUTPUT_BLOCK => self.outputs::<OUTPUT_BLOCK>(layer, block, input, output, relu),
                4 => self.outputs::<4>(layer, block, input, output, relu),
                2 => self.outputs::<2>(layer, block, input, output, relu),
                _ => self.outputs::<1>(layer, block, input, output, relu),
            }
        }
    }
}

/// One block's forward pass.
struct Forward<'a, Ops> {
    mlp: &'a DenseMlp,
    x: &'a [[f32; LANES]],
    scratch: &'a mut Scratch,
    simd: Ops,
}

impl<Ops: LaneOps> Forward<'_, Ops> {
    #[inline(always)]
    fn run(self) -> [f32; LANES] {
        let Scratch { a, b } = self.scratch;
        let last = self.mlp.layers.len().saturating_sub(1);
        for (k, layer) in self.mlp.layers.iter().enumerate() {
            let (input, output): (&[[f32; LANES]], &mut [[f32; LANES]]) = match k {
                0 => (self.x, &mut a[..]),
                _ if !k.is_multiple_of(2) => (&a[..], &mut b[..]),
                _ => (&b[..], &mut a[..]),
            };
            self.simd.dense(layer, &input[..layer.inputs], &mut output[..layer.outputs], k < last);
        }
        let logits = if last.is_multiple_of(2) { &a[..] } else { &b[..] };
        let outputs = self.mlp.layers.get(last).map_or(0, |l| l.outputs);
        let mut p = [0.0f32; LANES];
        if outputs == 0 {
            return p;
        }
        for (lane, p) in p.iter_mut().enumerate() {
            // Clamped: past ±30 the probability is 0 or 1 to f32 precision, and exp never overflows.
            let diff = logits[0][lane] - logits[outputs - 1][lane];
            *p = 1.0 / (1.0 + diff.clamp(-30.0, 30.0).exp());
        }
        p
    }
}

#[cfg(target_arch = "x86_64")]
impl pulp::WithSimd for Forward<'_, Avx2> {
    type Output = [f32; LANES];

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> [f32; LANES] {
        self.run()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avx2_and_plain_loops_give_the_same_bits() {
        // Layers 10 → 50 → 10 → 5 → 2 with weights and inputs from a fixed sequence.
        let mut seq = (1u32..).map(|i| ((i.wrapping_mul(2_654_435_761) >> 8) % 2001) as f32 / 1000.0 - 1.0);
        let sizes = [10usize, 50, 10, 5, 2];
        let layers: Vec<Dense> = sizes
            .windows(2)
            .map(|io| {
                let w = (0..io[0] * io[1]).map(|_| seq.next().unwrap_or(0.0) * 0.5).collect();
                Dense::new(w, (0..io[1]).map(|_| seq.next().unwrap_or(0.0) * 0.1).collect(), io[0], io[1])
            })
            .collect();
        let mlp = DenseMlp { layers, inputs: 10, widest: 50 };
        let x: LaneBlock = (0..10).map(|_| std::array::from_fn(|_| seq.next().unwrap_or(0.0))).collect();
        let mut scratch = Scratch { a: vec![[0.0; LANES]; 50], b: vec![[0.0; LANES]; 50] };
        let plain = Forward { mlp: &mlp, x: &x, scratch: &mut scratch, simd: Plain }.run();
        assert!(plain.iter().any(|&p| p < 0.5) && plain.iter().any(|&p| p > 0.5), "{plain:?}");
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = pulp::x86::V3::try_new() {
            let avx = pulp::Simd::vectorize(
                simd,
                Forward { mlp: &mlp, x: &x, scratch: &mut scratch, simd: Avx2(simd) },
            );
            assert_eq!(avx.map(f32::to_bits), plain.map(f32::to_bits));
        }
        // A lane's answer does not depend on the others.
        let mut alone: LaneBlock = vec![[0.0; LANES]; 10];
        for (row, full) in alone.iter_mut().zip(&x) {
            row[3] = full[3];
        }
        assert_eq!(mlp.lanes_probability(&alone, &mut scratch)[3].to_bits(), plain[3].to_bits());
    }

    #[test]
    fn output_blocks_tile_the_outputs_and_hold_their_weights() {
        for outputs in 0..=27 {
            let blocks = output_blocks(outputs, 3);
            let mut next = 0;
            for b in &blocks {
                assert!([OUTPUT_BLOCK, 4, 2, 1].contains(&b.size) && b.first == next && b.at == next * 3);
                next += b.size;
            }
            assert_eq!(next, outputs);
            // Weights numbered by (row, input) come back block by block, input by input.
            let w: Vec<f32> = (0..outputs * 3).map(|k| k as f32).collect();
            let layer = Dense::new(w, vec![0.0; outputs], 3, outputs);
            for b in &blocks {
                for i in 0..3 {
                    for k in 0..b.size {
                        assert_eq!(layer.blocked[b.at + i * b.size + k], ((b.first + k) * 3 + i) as f32);
                    }
                }
            }
        }
    }
}
