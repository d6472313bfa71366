//! The network's channel-last (`[N, H, W, C]`) operations as candle custom ops, each with its backward pass
//! beside its forward one, so that training runs on the same fast kernels as inference: convolution by im2col and
//! faer's matrix product ([`conv`]), the mask head's 2×2 transposed convolution ([`deconv`]), max pooling
//! ([`max_pool`]), the FPN's nearest-neighbour upsample-and-add ([`upsample_add`]) and stride-2 subsampling
//! ([`subsample`]).
//!
//! Channel-last makes im2col cheap: one output pixel's patch is `kh` runs of `kw·C` contiguous values (stride 1),
//! and the matrix product writes the output in place, with the bias and ReLU fused into one pass. On a 2-core
//! AVX-512 Xeon this runs the detector's 3×3 convolutions at about 200 GFLOP/s where candle's own CPU convolution
//! reaches 60–100 (see BENCHMARKS.md). A backward pass takes the op's inputs, its output and the gradient of the
//! output, and returns the gradients of the inputs, computed on plain slices (no graph: second derivatives are
//! never needed).

pub mod conv;
pub mod deconv;
pub mod max_pool;
pub mod subsample;
#[cfg(test)]
mod tests;
pub mod upsample_add;

use candle_core::{CpuStorage, Layout, Result, Tensor};
use faer::{MatMut, MatRef, Par};
use heapscan_pointcloud::simd_state::{clear_upper_simd_state, clear_upper_simd_state_everywhere};
use rayon::prelude::*;

pub use conv::{Conv2dNhwc, conv2d};
pub use deconv::{Deconv2x2Nhwc, deconv2x2};
pub use max_pool::{MaxPool3x3s2, max_pool_3x3_s2};
pub use subsample::{Subsample2, subsample2};
pub use upsample_add::{AddUpsampled, add_upsampled};

/// The contiguous f32 data of a storage.
pub(crate) fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{what}: f32 expected");
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{what}: contiguous tensor expected"),
    }
}

/// `C = A·B` on faer, then the vector registers' upper state cleared where the kernels ran (see
/// [`heapscan_pointcloud::simd_state`]: left dirty, every later libm call pays a state transition).
pub(crate) fn gemm(c: MatMut<'_, f32>, a: MatRef<'_, f32>, b: MatRef<'_, f32>, par: Par) {
    let parallel = matches!(par, Par::Rayon(_));
    faer::linalg::matmul::matmul(c, faer::Accum::Replace, a, b, 1.0, par);
    if parallel {
        clear_upper_simd_state_everywhere();
    } else {
        clear_upper_simd_state();
    }
}

/// Adds the bias to each row of `[rows, O]` and applies ReLU, in parallel.
pub(crate) fn bias_relu(out: &mut [f32], bias: &[f32], relu: bool) {
    let o = bias.len().max(1);
    out.par_chunks_mut(o * 64).for_each(|rows| {
        for row in rows.chunks_mut(o) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
                if relu && *v < 0.0 {
                    *v = 0.0;
                }
            }
        }
    });
}

/// `[N, C, H, W]` → `[N, H, W, C]`.
///
/// # Errors
/// Not four-dimensional.
pub fn to_nhwc(x: &Tensor) -> candle_core::Result<Tensor> {
    x.permute((0, 2, 3, 1))?.contiguous()
}

/// `[N, H, W, C]` → `[N, C, H, W]`.
///
/// # Errors
/// Not four-dimensional.
pub fn to_nchw(x: &Tensor) -> candle_core::Result<Tensor> {
    x.permute((0, 3, 1, 2))?.contiguous()
}

/// The contiguous values of a tensor.
pub(crate) fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// The output gradient with ReLU's mask applied (zero where the output was clamped).
pub(crate) fn through_relu(grad: &Tensor, res: &Tensor, relu: bool) -> Result<Vec<f32>> {
    let mut g = values(grad)?;
    if relu {
        for (gv, r) in g.iter_mut().zip(values(res)?) {
            if r <= 0.0 {
                *gv = 0.0;
            }
        }
    }
    Ok(g)
}

/// Sums the rows of `[rows, o]`.
pub(crate) fn column_sums(g: &[f32], o: usize) -> Vec<f32> {
    let mut s = vec![0.0f32; o];
    for row in g.chunks_exact(o) {
        for (a, v) in s.iter_mut().zip(row) {
            *a += v;
        }
    }
    s
}
