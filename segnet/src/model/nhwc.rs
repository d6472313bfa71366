//! The network's channel-last (`[N, H, W, C]`) operations as candle custom ops: convolution by im2col and faer's
//! matrix product, the mask head's 2×2 transposed convolution, max pooling, the FPN's nearest-neighbour
//! upsample-and-add, and stride-2 subsampling.
//!
//! Channel-last makes im2col cheap: one output pixel's patch is `kh` runs of `kw·C` contiguous values (stride 1),
//! and the matrix product writes the output in place, with the bias and ReLU fused into one pass. On a 2-core
//! AVX-512 Xeon this runs the detector's 3×3 convolutions at about 200 GFLOP/s where candle's own CPU convolution
//! reaches 60–100 (see BENCHMARKS.md).

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use faer::{MatMut, MatRef, Par};
use heapscan_pointcloud::cpu::{clear_upper_simd_state, clear_upper_simd_state_everywhere};
use rayon::prelude::*;

use super::im2col::{Geometry, im2col, patch_of};

/// Most floats of patches in one tile of [`conv_tiled`] (256 KB, half a core's L2 cache).
const TILE_FLOATS: usize = 64 << 10;

/// Largest weight (`kh·kw·C × O` floats, 256 KB) of a convolution run in cache-sized tiles rather than whole
/// bands: the compact model's layers (64 → 64 channels: 36,864), not the released models' 256-channel ones. On one
/// 640 × 480 frame of the compact model (2-core Xeon, best of 5, three runs): trunk + FPN 46–49 ms by bands,
/// 35–45 by tiles; RPN heads 13–17 against 11–14.
const TILED_WEIGHT_FLOATS: usize = 64 << 10;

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
/// [`heapscan_pointcloud::cpu`]: left dirty, every later libm call pays a state transition).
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

/// `y = relu?(conv(x, w) + b)` for `x` `[N, H, W, C]`, `w` `[O, kh, kw, C]`, `b` `[O]`; `y` `[N, OH, OW, O]`.
#[derive(Debug, Clone, Copy)]
pub struct Conv2dNhwc {
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (both axes).
    pub padding: usize,
    /// Apply ReLU to the output.
    pub relu: bool,
}

impl CustomOp3 for Conv2dNhwc {
    fn name(&self) -> &'static str {
        "conv2d-nhwc"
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
        let geometry = Geometry::of(l1.dims(), l2.dims(), self.stride, self.padding)?;
        let o = l2.dims()[0];
        if bias.len() != o {
            candle_core::bail!("conv2d-nhwc: {o} filters but {} biases", bias.len());
        }
        let mut out = vec![0.0f32; geometry.pixels() * o];
        conv(x, w, o, &geometry, &mut out);
        bias_relu(&mut out, bias, self.relu);
        Ok((CpuStorage::F32(out), Shape::from((geometry.n, geometry.oh, geometry.ow, o))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (gx, gw, gb) =
            crate::training::backward::conv2d(x, w, res, grad, self.stride, self.padding, self.relu)?;
        Ok((Some(gx), Some(gw), Some(gb)))
    }
}

/// The convolution in tiles of output pixels whose patches fit the core's cache, one tile per task, each
/// patched and multiplied on its own thread: for narrow layers, whose whole-band patches are written to memory
/// and read back for a product too small to hide that.
fn conv_tiled(x: &[f32], wt: MatRef<'_, f32>, o: usize, g: &Geometry, out: &mut [f32]) {
    let k = g.patch();
    let tile = (TILE_FLOATS / k.max(1)).max(16);
    out.par_chunks_mut(tile * o).enumerate().for_each_init(
        || vec![0.0f32; tile * k],
        |col, (t, out)| {
            let len = out.len() / o;
            let col = &mut col[..len * k];
            for (i, patch) in col.chunks_exact_mut(k).enumerate() {
                patch_of(x, g, t * tile + i, patch);
            }
            gemm(
                MatMut::from_row_major_slice_mut(out, len, o),
                MatRef::from_row_major_slice(col, len, k),
                wt,
                Par::Seq,
            );
        },
    );
}

fn conv(x: &[f32], weight: &[f32], o: usize, g: &Geometry, out: &mut [f32]) {
    let (k, pixels, c) = (g.patch(), g.pixels(), g.c);
    // [K, O] view of the [O, K] weights.
    let wt = MatRef::from_row_major_slice(weight, o, k).transpose();
    if g.is_pointwise() {
        gemm(
            MatMut::from_row_major_slice_mut(out, pixels, o),
            MatRef::from_row_major_slice(x, pixels, c),
            wt,
            Par::rayon(0),
        );
        return;
    }
    if k * o <= TILED_WEIGHT_FLOATS {
        conv_tiled(x, wt, o, g, out);
        return;
    }
    let band = g.band();
    let mut col = vec![0.0f32; band.min(pixels) * k];
    let mut p0 = 0;
    while p0 < pixels {
        let p1 = (p0 + band).min(pixels);
        let len = p1 - p0;
        im2col(x, g, p0, &mut col[..len * k]);
        gemm(
            MatMut::from_row_major_slice_mut(&mut out[p0 * o..p1 * o], len, o),
            MatRef::from_row_major_slice(&col[..len * k], len, k),
            wt,
            Par::rayon(0),
        );
        p0 = p1;
    }
}

/// `y = relu?(conv_transpose(x, w) + b)` for a 2×2 kernel with stride 2, no padding (the mask head's upsampling):
/// `x` `[N, H, W, C]`, `w` `[C, 2, 2, O]` (PyTorch's `[C, O, 2, 2]` reordered), output `[N, 2H, 2W, O]`.
#[derive(Debug, Clone, Copy)]
pub struct Deconv2x2Nhwc {
    /// Apply ReLU to the output.
    pub relu: bool,
}

impl CustomOp3 for Deconv2x2Nhwc {
    fn name(&self) -> &'static str {
        "deconv2x2-nhwc"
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
        let (n, h, wd, c) = l1.shape().dims4()?;
        let (ci, kh, kw, o) = l2.shape().dims4()?;
        if ci != c || kh != 2 || kw != 2 || bias.len() != o {
            candle_core::bail!("deconv2x2-nhwc: needs a [C, 2, 2, O] kernel for {c} channels");
        }
        let pixels = n * h * wd;
        let mut tmp = vec![0.0f32; pixels * 4 * o];
        gemm(
            MatMut::from_row_major_slice_mut(&mut tmp, pixels, 4 * o),
            MatRef::from_row_major_slice(x, pixels, c),
            MatRef::from_row_major_slice(w, c, 4 * o),
            Par::rayon(0),
        );
        let (oh, ow) = (2 * h, 2 * wd);
        let mut out = vec![0.0f32; n * oh * ow * o];
        // Output row (b, Y) gathers from input row (b, Y / 2), tap dy = Y % 2.
        out.par_chunks_mut(ow * o).enumerate().for_each(|(r, dst)| {
            let (b, yy) = (r / oh, r % oh);
            let (y, dy) = (yy / 2, yy % 2);
            for xx in 0..ow {
                let (xi, dx) = (xx / 2, xx % 2);
                let src = &tmp[((b * h + y) * wd + xi) * 4 * o + (dy * 2 + dx) * o..][..o];
                for ((d, s), bb) in dst[xx * o..(xx + 1) * o].iter_mut().zip(src).zip(bias) {
                    let v = s + bb;
                    *d = if self.relu && v < 0.0 { 0.0 } else { v };
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, oh, ow, o))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (gx, gw, gb) = crate::training::backward::deconv2x2(x, w, res, grad, self.relu)?;
        Ok((Some(gx), Some(gw), Some(gb)))
    }
}

/// Max pooling 3×3, stride 2, padding 1 (with −∞ padding, as PyTorch), channel-last.
#[derive(Debug, Clone, Copy)]
pub struct MaxPool3x3s2;

impl CustomOp1 for MaxPool3x3s2 {
    fn name(&self) -> &'static str {
        "maxpool3x3s2-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "max pool input")?;
        let (n, h, w, c) = l.shape().dims4()?;
        let (oh, ow) = ((h + 2 - 3) / 2 + 1, (w + 2 - 3) / 2 + 1);
        let mut out = vec![f32::NEG_INFINITY; n * oh * ow * c];
        out.par_chunks_mut(ow * c).enumerate().for_each(|(r, dst)| {
            let (b, oy) = (r / oh, r % oh);
            for ky in 0..3 {
                let iy = (2 * oy + ky) as isize - 1;
                if iy < 0 || iy >= h as isize {
                    continue;
                }
                let row = &x[(b * h + iy as usize) * w * c..(b * h + iy as usize + 1) * w * c];
                for ox in 0..ow {
                    for kx in 0..3 {
                        let ix = (2 * ox + kx) as isize - 1;
                        if ix < 0 || ix >= w as isize {
                            continue;
                        }
                        let src = &row[ix as usize * c..(ix as usize + 1) * c];
                        for (d, v) in dst[ox * c..(ox + 1) * c].iter_mut().zip(src) {
                            *d = d.max(*v);
                        }
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, oh, ow, c))))
    }
    fn bwd(&self, x: &Tensor, res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(crate::training::backward::max_pool_3x3_s2(x, res, grad)?))
    }
}

/// `lateral + nearest_upsample(top)` to the lateral's size (PyTorch's `interpolate(mode="nearest")`: source index
/// `floor(dst · in / out)`), channel-last.
#[derive(Debug, Clone, Copy)]
pub struct AddUpsampled;

impl CustomOp2 for AddUpsampled {
    fn name(&self) -> &'static str {
        "add-upsampled-nhwc"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let lat = slice(s1, l1, "lateral")?;
        let top = slice(s2, l2, "top-down")?;
        let (n, h, w, c) = l1.shape().dims4()?;
        let (n2, th, tw, c2) = l2.shape().dims4()?;
        if n != n2 || c != c2 || th == 0 || tw == 0 {
            candle_core::bail!("add-upsampled: shapes {:?} and {:?}", l1.shape(), l2.shape());
        }
        let (sy, sx) = (th as f32 / h as f32, tw as f32 / w as f32);
        let mut out = lat.to_vec();
        out.par_chunks_mut(w * c).enumerate().for_each(|(r, dst)| {
            let (b, y) = (r / h, r % h);
            let ty = ((y as f32 * sy) as usize).min(th - 1);
            for x in 0..w {
                let tx = ((x as f32 * sx) as usize).min(tw - 1);
                let src = &top[((b * th + ty) * tw + tx) * c..][..c];
                for (d, v) in dst[x * c..(x + 1) * c].iter_mut().zip(src) {
                    *d += v;
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
    fn bwd(
        &self,
        lateral: &Tensor,
        top: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (gl, gt) = crate::training::backward::add_upsampled(lateral, top, grad)?;
        Ok((Some(gl), Some(gt)))
    }
}

/// Every second row and column (max pooling with a 1×1 kernel and stride 2: the FPN's P6), channel-last.
#[derive(Debug, Clone, Copy)]
pub struct Subsample2;

impl CustomOp1 for Subsample2 {
    fn name(&self) -> &'static str {
        "subsample2-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "subsample input")?;
        let (n, h, w, c) = l.shape().dims4()?;
        let (oh, ow) = (h.div_ceil(2), w.div_ceil(2));
        let mut out = Vec::with_capacity(n * oh * ow * c);
        for b in 0..n {
            for y in 0..oh {
                for xx in 0..ow {
                    let at = ((b * h + 2 * y) * w + 2 * xx) * c;
                    out.extend_from_slice(&x[at..at + c]);
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((n, oh, ow, c))))
    }
    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(crate::training::backward::subsample2(x, grad)?))
    }
}

/// Applies [`Conv2dNhwc`].
///
/// # Errors
/// Shape mismatch.
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    padding: usize,
    relu: bool,
) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &Conv2dNhwc { stride, padding, relu })
}

/// Applies [`Deconv2x2Nhwc`].
///
/// # Errors
/// Shape mismatch.
pub fn deconv2x2(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(w, b, &Deconv2x2Nhwc { relu })
}

/// Applies [`MaxPool3x3s2`].
///
/// # Errors
/// Shape mismatch.
pub fn max_pool_3x3_s2(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&MaxPool3x3s2)
}

/// Applies [`AddUpsampled`].
///
/// # Errors
/// Shape mismatch.
pub fn add_upsampled(lateral: &Tensor, top: &Tensor) -> candle_core::Result<Tensor> {
    lateral.contiguous()?.apply_op2_no_bwd(&top.contiguous()?, &AddUpsampled)
}

/// Applies [`Subsample2`].
///
/// # Errors
/// Shape mismatch.
pub fn subsample2(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&Subsample2)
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
            (2, 3, 6, 6, 2, 3, 2, 1),
            // Tiles of 455 pixels that straddle the three images.
            (3, 16, 20, 20, 8, 3, 1, 1),
            // A weight past TILED_WEIGHT_FLOATS: whole bands.
            (1, 64, 12, 10, 128, 3, 1, 1),
        ] {
            let x = Tensor::randn(0f32, 1.0, (n, c, h, w), &dev).unwrap();
            let wt = Tensor::randn(0f32, 1.0, (o, c, k, k), &dev).unwrap();
            let b = Tensor::randn(0f32, 1.0, o, &dev).unwrap();
            let reference = x
                .conv2d(&wt, pad, stride, 1, 1)
                .unwrap()
                .broadcast_add(&b.reshape((1, o, 1, 1)).unwrap())
                .unwrap();
            let w_ohwc = wt.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap();
            for relu in [false, true] {
                let ours =
                    to_nchw(&conv2d(&to_nhwc(&x).unwrap(), &w_ohwc, &b, stride, pad, relu).unwrap()).unwrap();
                let want = if relu { reference.relu().unwrap() } else { reference.clone() };
                assert_eq!(ours.dims(), want.dims());
                assert!(max_diff(&ours, &want) < 1e-4, "{n} {c} {h} {w} {k} {stride} {pad}");
            }
        }
    }

    #[test]
    fn deconvolution_pooling_upsampling_equal_the_reference() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (2, 3, 4, 5), &dev).unwrap();
        let w = Tensor::randn(0f32, 1.0, (3, 6, 2, 2), &dev).unwrap();
        let b = Tensor::randn(0f32, 1.0, 6, &dev).unwrap();
        let reference = x
            .conv_transpose2d(&w, 0, 0, 2, 1)
            .unwrap()
            .broadcast_add(&b.reshape((1, 6, 1, 1)).unwrap())
            .unwrap();
        let w_c22o = w.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap();
        let ours = to_nchw(&deconv2x2(&to_nhwc(&x).unwrap(), &w_c22o, &b, true).unwrap()).unwrap();
        assert_eq!(ours.dims(), &[2, 6, 8, 10]);
        assert!(max_diff(&ours, &reference.relu().unwrap()) < 1e-4);

        // Max pooling with −∞ padding on values of both signs: padded candle pooling with a very low fill.
        let x = Tensor::randn(0f32, 1.0, (1, 2, 7, 6), &dev).unwrap();
        let pad = |t: &Tensor| t.pad_with_zeros(2, 1, 1).unwrap().pad_with_zeros(3, 1, 1).unwrap();
        // Inside 0, border −1e9.
        let border = pad(&x.ones_like().unwrap()).affine(1e9, -1e9).unwrap();
        let padded = (pad(&x) + border).unwrap();
        let reference = padded.max_pool2d_with_stride(3, 2).unwrap();
        let ours = to_nchw(&max_pool_3x3_s2(&to_nhwc(&x).unwrap()).unwrap()).unwrap();
        assert_eq!(ours.dims(), reference.dims());
        assert!(max_diff(&ours, &reference) < 1e-6);

        // Upsample-and-add at 2× and at an odd size, and P6 subsampling.
        for (h, w, th, tw) in [(8, 6, 4, 3), (7, 5, 4, 3)] {
            let lat = Tensor::randn(0f32, 1.0, (1, 3, h, w), &dev).unwrap();
            let top = Tensor::randn(0f32, 1.0, (1, 3, th, tw), &dev).unwrap();
            let reference = (lat.clone() + top.upsample_nearest2d(h, w).unwrap()).unwrap();
            let ours =
                to_nchw(&add_upsampled(&to_nhwc(&lat).unwrap(), &to_nhwc(&top).unwrap()).unwrap()).unwrap();
            assert!(max_diff(&ours, &reference) < 1e-6);
        }
        let x = Tensor::randn(0f32, 1.0, (1, 2, 5, 4), &dev).unwrap();
        let reference = x.max_pool2d_with_stride(1, 2).unwrap();
        let ours = to_nchw(&subsample2(&to_nhwc(&x).unwrap()).unwrap()).unwrap();
        assert_eq!(ours.dims(), reference.dims());
        assert!(max_diff(&ours, &reference) < 1e-6);
    }
}
