//! Fully connected layers on faer's matrix product (with the bias and ReLU fused) and the residual add + ReLU,
//! as candle custom ops.

use super::channel_last::{bias_relu, gemm, slice};
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use faer::{MatMut, MatRef, Par};
use rayon::prelude::*;

/// `y = relu?(x·Wᵀ + b)` for `x` `[K, in]`, `W` `[out, in]`, `b` `[out]`.
#[derive(Debug, Clone, Copy)]
pub struct LinearGemm {
    /// Apply ReLU to the output.
    pub relu: bool,
}

impl CustomOp3 for LinearGemm {
    fn name(&self) -> &'static str {
        "linear-gemm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s1, l1, "linear input")?;
        let w = slice(s2, l2, "linear weight")?;
        let bias = slice(s3, l3, "linear bias")?;
        let (rows, inp) = l1.shape().dims2()?;
        let (outp, win) = l2.shape().dims2()?;
        if win != inp || bias.len() != outp {
            candle_core::bail!("linear-gemm: input {inp}, weight {win}, bias {}", bias.len());
        }
        let mut out = vec![0.0f32; rows * outp];
        gemm(
            MatMut::from_row_major_slice_mut(&mut out, rows, outp),
            MatRef::from_row_major_slice(x, rows, inp),
            MatRef::from_row_major_slice(w, outp, inp).transpose(),
            Par::rayon(0),
        );
        bias_relu(&mut out, bias, self.relu);
        Ok((CpuStorage::F32(out), Shape::from((rows, outp))))
    }
}

/// `relu(a + b)` for two tensors of one shape (a residual block's end), in parallel.
#[derive(Debug, Clone, Copy)]
pub struct AddRelu;

impl candle_core::CustomOp2 for AddRelu {
    fn name(&self) -> &'static str {
        "add-relu"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let a = slice(s1, l1, "add-relu lhs")?;
        let b = slice(s2, l2, "add-relu rhs")?;
        if l1.shape() != l2.shape() {
            candle_core::bail!("add-relu: shapes {:?} and {:?}", l1.shape(), l2.shape());
        }
        let mut out = vec![0.0f32; a.len()];
        out.par_chunks_mut(1 << 14).zip(a.par_chunks(1 << 14).zip(b.par_chunks(1 << 14))).for_each(
            |(o, (x, y))| {
                for ((o, x), y) in o.iter_mut().zip(x).zip(y) {
                    *o = (x + y).max(0.0);
                }
            },
        );
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Applies [`AddRelu`].
///
/// # Errors
/// Shape mismatch.
pub fn add_relu(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    a.contiguous()?.apply_op2_no_bwd(&b.contiguous()?, &AddRelu)
}

/// Applies [`LinearGemm`].
///
/// # Errors
/// Shape mismatch.
pub fn linear_gemm(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &LinearGemm { relu })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn linear_and_add_relu_equal_the_reference() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (7, 11), &dev).unwrap();
        let w = Tensor::randn(0f32, 1.0, (5, 11), &dev).unwrap();
        let b = Tensor::randn(0f32, 1.0, 5, &dev).unwrap();
        let reference = x.matmul(&w.t().unwrap()).unwrap().broadcast_add(&b).unwrap();
        assert!(max_diff(&linear_gemm(&x, &w, &b, false).unwrap(), &reference) < 1e-4);
        assert!(max_diff(&linear_gemm(&x, &w, &b, true).unwrap(), &reference.relu().unwrap()) < 1e-4);
        let y = Tensor::randn(0f32, 1.0, (7, 11), &dev).unwrap();
        assert!(max_diff(&add_relu(&x, &y).unwrap(), &(&x + &y).unwrap().relu().unwrap()) < 1e-6);
    }
}
