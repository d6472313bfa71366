//! Convolution, transposed 2×2 convolution and fully connected layers as candle custom ops on faer's matrix
//! product: im2col in row bands, one GEMM per band, with the bias and ReLU fused into the write-back.
//!
//! candle's CPU convolution reaches about 60–100 GFLOP/s on this workload and PyTorch's about 270; faer's GEMM
//! about 230, so the detector's convolutions and linear layers go through here (see BENCHMARKS.md).

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use faer::{MatMut, MatRef, Par};
use rayon::prelude::*;

/// Most floats in one im2col band (4 MB: measured best on a 2-core Xeon with 2 MB of L2 per core).
const BAND_FLOATS: usize = 1 << 20;

fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{what}: f32 expected");
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{what}: contiguous tensor expected"),
    }
}

fn gemm(c: MatMut<'_, f32>, a: MatRef<'_, f32>, b: MatRef<'_, f32>, par: Par) {
    faer::linalg::matmul::matmul(c, faer::Accum::Replace, a, b, 1.0, par);
}

/// `y = relu?(conv(x, w) + b)` for `x` `[N, C, H, W]`, `w` `[O, C, kh, kw]`, `b` `[O]`.
#[derive(Debug, Clone, Copy)]
pub struct Conv2dGemm {
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (both axes).
    pub padding: usize,
    /// Apply ReLU to the output.
    pub relu: bool,
}

impl CustomOp3 for Conv2dGemm {
    fn name(&self) -> &'static str {
        "conv2d-gemm"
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
        let x = slice(s1, l1, "conv input")?;
        let w = slice(s2, l2, "conv weight")?;
        let bias = slice(s3, l3, "conv bias")?;
        let (n, c, h, wd) = l1.shape().dims4()?;
        let (o, ci, kh, kw) = l2.shape().dims4()?;
        if ci != c || bias.len() != o {
            candle_core::bail!("conv2d-gemm: input has {c} channels, weight {ci}, bias {}", bias.len());
        }
        let (s, p) = (self.stride, self.padding);
        if h + 2 * p < kh || wd + 2 * p < kw {
            candle_core::bail!("conv2d-gemm: {h}×{wd} input too small for a {kh}×{kw} kernel");
        }
        let oh = (h + 2 * p - kh) / s + 1;
        let ow = (wd + 2 * p - kw) / s + 1;
        let out = conv2d(x, [n, c, h, wd], w, [o, kh, kw], bias, s, p, self.relu);
        debug_assert_eq!(out.len(), n * o * oh * ow);
        Ok((CpuStorage::F32(out), Shape::from((n, o, oh, ow))))
    }
}

/// The convolution proper (see [`Conv2dGemm`]). Output rows of all images form one sequence `(image, oy)`, cut
/// into bands whose im2col fits [`BAND_FLOATS`]: a batch of small RoI maps becomes one wide matrix product.
fn conv2d(
    x: &[f32],
    [n, c, h, w]: [usize; 4],
    weight: &[f32],
    [o, kh, kw]: [usize; 3],
    bias: &[f32],
    stride: usize,
    pad: usize,
    relu: bool,
) -> Vec<f32> {
    let oh = (h + 2 * pad - kh) / stride + 1;
    let ow = (w + 2 * pad - kw) / stride + 1;
    let k = c * kh * kw;
    let plane = oh * ow;
    let mut out = vec![0.0f32; n * o * plane];
    let a = MatRef::from_row_major_slice(weight, o, k);
    if n == 1 && kh == 1 && kw == 1 && stride == 1 && pad == 0 {
        // A 1×1 convolution of one image is the product with the input itself.
        gemm(
            MatMut::from_row_major_slice_mut(&mut out, o, plane),
            a,
            MatRef::from_row_major_slice(x, c, plane),
            Par::rayon(0),
        );
        finish(&mut out, bias, plane, relu);
        return out;
    }
    let rows_per_band = (BAND_FLOATS / (k * ow).max(1)).max(1);
    let total_rows = n * oh;
    let mut col = Vec::new();
    let mut tmp = Vec::new();
    let mut g0 = 0;
    while g0 < total_rows {
        let g1 = (g0 + rows_per_band).min(total_rows);
        let len = (g1 - g0) * ow;
        col.resize(k * len, 0.0);
        col.par_chunks_mut(len).enumerate().for_each(|(kk, row)| {
            let (ch, ky, kx) = (kk / (kh * kw), (kk / kw) % kh, kk % kw);
            for (r, g) in (g0..g1).enumerate() {
                let (b, oy) = (g / oh, g % oh);
                let dst = &mut row[r * ow..(r + 1) * ow];
                let iy = (oy * stride + ky) as isize - pad as isize;
                if iy < 0 || iy >= h as isize {
                    dst.fill(0.0);
                    continue;
                }
                let start = (b * c + ch) * h * w + iy as usize * w;
                let line = &x[start..start + w];
                if stride == 1 && kx >= pad && kx - pad + ow <= w {
                    dst.copy_from_slice(&line[kx - pad..kx - pad + ow]);
                    continue;
                }
                for (ox, d) in dst.iter_mut().enumerate() {
                    let ix = (ox * stride + kx) as isize - pad as isize;
                    *d = if ix < 0 || ix >= w as isize { 0.0 } else { line[ix as usize] };
                }
            }
        });
        tmp.resize(o * len, 0.0);
        gemm(
            MatMut::from_row_major_slice_mut(&mut tmp, o, len),
            a,
            MatRef::from_row_major_slice(&col, k, len),
            Par::rayon(0),
        );
        // Row r of the band is output row (b, oy): copy each channel's run of ow values into place.
        let out_ptr = SendPtr(out.as_mut_ptr());
        (0..o).into_par_iter().for_each(|oc| {
            let src = &tmp[oc * len..(oc + 1) * len];
            for (r, g) in (g0..g1).enumerate() {
                let (b, oy) = (g / oh, g % oh);
                let at = (b * o + oc) * plane + oy * ow;
                // Each (image, channel, row) run is written by exactly one task.
                #[allow(unsafe_code)]
                unsafe {
                    std::ptr::copy_nonoverlapping(src[r * ow..].as_ptr(), out_ptr.get().add(at), ow);
                }
            }
        });
        g0 = g1;
    }
    out.par_chunks_mut(o * plane).for_each(|ob| finish_serial(ob, bias, plane, relu));
    out
}

/// A raw pointer that rayon tasks may share, for writes to disjoint ranges.
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
#[allow(unsafe_code)]
unsafe impl Send for SendPtr {}
#[allow(unsafe_code)]
unsafe impl Sync for SendPtr {}
impl SendPtr {
    fn get(self) -> *mut f32 {
        self.0
    }
}

fn finish_serial(out: &mut [f32], bias: &[f32], plane: usize, relu: bool) {
    for (row, &b) in out.chunks_mut(plane).zip(bias) {
        for v in row {
            *v += b;
            if relu && *v < 0.0 {
                *v = 0.0;
            }
        }
    }
}

/// Adds the per-channel bias and applies ReLU to `[O, plane]`.
fn finish(out: &mut [f32], bias: &[f32], plane: usize, relu: bool) {
    out.par_chunks_mut(plane).zip(bias.par_iter()).for_each(|(row, &b)| {
        for v in row {
            *v += b;
            if relu && *v < 0.0 {
                *v = 0.0;
            }
        }
    });
}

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
        out.par_chunks_mut(outp.max(1)).for_each(|row| {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
                if self.relu && *v < 0.0 {
                    *v = 0.0;
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((rows, outp))))
    }
}

/// `y = relu?(conv_transpose(x, w) + b)` for a 2×2 kernel with stride 2 and no padding (the mask head's
/// upsampling): `x` `[N, C, H, W]`, `w` `[C, O, 2, 2]`, output `[N, O, 2H, 2W]`.
#[derive(Debug, Clone, Copy)]
pub struct Deconv2x2Gemm {
    /// Apply ReLU to the output.
    pub relu: bool,
}

impl CustomOp3 for Deconv2x2Gemm {
    fn name(&self) -> &'static str {
        "deconv2x2-gemm"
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
        let x = slice(s1, l1, "deconv input")?;
        let w = slice(s2, l2, "deconv weight")?;
        let bias = slice(s3, l3, "deconv bias")?;
        let (n, c, h, wd) = l1.shape().dims4()?;
        let (ci, o, kh, kw) = l2.shape().dims4()?;
        if ci != c || kh != 2 || kw != 2 || bias.len() != o {
            candle_core::bail!("deconv2x2-gemm: needs a [C, O, 2, 2] kernel for {c} channels");
        }
        let plane = h * wd;
        let mut out = vec![0.0f32; n * o * 4 * plane];
        // [O·4, C] = the kernel seen as [C, O·4], transposed.
        let a = MatRef::from_row_major_slice(w, c, o * 4).transpose();
        out.par_chunks_mut(o * 4 * plane).enumerate().for_each(|(b, ob)| {
            let xb = MatRef::from_row_major_slice(&x[b * c * plane..(b + 1) * c * plane], c, plane);
            let mut tmp = vec![0.0f32; o * 4 * plane];
            gemm(MatMut::from_row_major_slice_mut(&mut tmp, o * 4, plane), a, xb, Par::Seq);
            let (w2, plane4) = (2 * wd, 4 * plane);
            for oc in 0..o {
                for dy in 0..2 {
                    for dx in 0..2 {
                        let src = &tmp[(oc * 4 + dy * 2 + dx) * plane..(oc * 4 + dy * 2 + dx + 1) * plane];
                        let dst = &mut ob[oc * plane4..(oc + 1) * plane4];
                        for y in 0..h {
                            for xx in 0..wd {
                                let mut v = src[y * wd + xx] + bias[oc];
                                if self.relu && v < 0.0 {
                                    v = 0.0;
                                }
                                dst[(2 * y + dy) * w2 + 2 * xx + dx] = v;
                            }
                        }
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, o, 2 * h, 2 * wd))))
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

/// Applies [`Conv2dGemm`].
///
/// # Errors
/// Shape mismatch.
pub fn conv2d_gemm(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    padding: usize,
    relu: bool,
) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &Conv2dGemm { stride, padding, relu })
}

/// Applies [`LinearGemm`].
///
/// # Errors
/// Shape mismatch.
pub fn linear_gemm(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &LinearGemm { relu })
}

/// Applies [`Deconv2x2Gemm`].
///
/// # Errors
/// Shape mismatch.
pub fn deconv2x2_gemm(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &Deconv2x2Gemm { relu })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn convolution_equals_candles_reference() {
        let dev = Device::Cpu;
        for (n, c, h, w, o, k, stride, pad) in [
            (1, 3, 17, 23, 5, 7, 2, 3),
            (3, 4, 9, 8, 6, 3, 1, 1),
            (2, 5, 8, 8, 4, 1, 2, 0),
            (1, 6, 5, 7, 3, 1, 1, 0),
        ] {
            let x = Tensor::randn(0f32, 1.0, (n, c, h, w), &dev).unwrap();
            let wt = Tensor::randn(0f32, 1.0, (o, c, k, k), &dev).unwrap();
            let b = Tensor::randn(0f32, 1.0, o, &dev).unwrap();
            let reference = x
                .conv2d(&wt, pad, stride, 1, 1)
                .unwrap()
                .broadcast_add(&b.reshape((1, o, 1, 1)).unwrap())
                .unwrap();
            let ours = conv2d_gemm(&x, &wt, &b, stride, pad, false).unwrap();
            assert_eq!(ours.dims(), reference.dims());
            assert!(max_diff(&ours, &reference) < 1e-4, "{n} {c} {h} {w} {k}");
            let ours_relu = conv2d_gemm(&x, &wt, &b, stride, pad, true).unwrap();
            assert!(max_diff(&ours_relu, &reference.relu().unwrap()) < 1e-4);
        }
    }

    #[test]
    fn linear_and_deconvolution_equal_the_reference() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (7, 11), &dev).unwrap();
        let w = Tensor::randn(0f32, 1.0, (5, 11), &dev).unwrap();
        let b = Tensor::randn(0f32, 1.0, 5, &dev).unwrap();
        let reference = x.matmul(&w.t().unwrap()).unwrap().broadcast_add(&b).unwrap();
        assert!(max_diff(&linear_gemm(&x, &w, &b, false).unwrap(), &reference) < 1e-4);
        let x = Tensor::randn(0f32, 1.0, (2, 3, 4, 5), &dev).unwrap();
        let w = Tensor::randn(0f32, 1.0, (3, 6, 2, 2), &dev).unwrap();
        let b = Tensor::randn(0f32, 1.0, 6, &dev).unwrap();
        let reference = x
            .conv_transpose2d(&w, 0, 0, 2, 1)
            .unwrap()
            .broadcast_add(&b.reshape((1, 6, 1, 1)).unwrap())
            .unwrap();
        let ours = deconv2x2_gemm(&x, &w, &b, true).unwrap();
        assert_eq!(ours.dims(), &[2, 6, 8, 10]);
        assert!(max_diff(&ours, &reference.relu().unwrap()) < 1e-4);
    }
}
