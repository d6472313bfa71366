//! Backward passes of the channel-last custom ops in [`crate::model::nhwc`], so that training runs on the same
//! fast kernels as inference. Each takes the op's inputs, its output and the gradient of the output, and returns
//! the gradients of the inputs, computed on plain slices (no graph: second derivatives are never needed).

use crate::model::im2col::{Geometry, im2col};
use crate::model::nhwc::gemm;
use candle_core::{Result, Tensor};
use faer::{Accum, MatMut, MatRef, Par};

/// The contiguous values of a tensor.
fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// The output gradient with ReLU's mask applied (zero where the output was clamped).
fn through_relu(grad: &Tensor, res: &Tensor, relu: bool) -> Result<Vec<f32>> {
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
fn column_sums(g: &[f32], o: usize) -> Vec<f32> {
    let mut s = vec![0.0f32; o];
    for row in g.chunks_exact(o) {
        for (a, v) in s.iter_mut().zip(row) {
            *a += v;
        }
    }
    s
}

/// Gradients of `relu?(conv(x, w) + b)` (channel-last `x` `[N, H, W, C]`, `w` `[O, kh, kw, C]`): input, weight,
/// bias.
///
/// # Errors
/// Shape mismatch.
pub(crate) fn conv2d(
    x: &Tensor,
    w: &Tensor,
    res: &Tensor,
    grad: &Tensor,
    stride: usize,
    padding: usize,
    relu: bool,
) -> Result<(Tensor, Tensor, Tensor)> {
    let g = Geometry::of(x.dims(), w.dims(), stride, padding)?;
    let o = w.dims()[0];
    let gout = through_relu(grad, res, relu)?;
    let xv = values(x)?;
    let wv = values(w)?;
    let (k, pixels) = (g.patch(), g.pixels());
    let grad_b = column_sums(&gout, o);
    let mut grad_w = vec![0.0f32; o * k];
    let mut grad_x = vec![0.0f32; xv.len()];
    let w_ok = MatRef::from_row_major_slice(&wv, o, k);
    if g.is_pointwise() {
        // grad_w [O, C] = gᵀ · x; grad_x [P, C] = g · w.
        gemm(
            MatMut::from_row_major_slice_mut(&mut grad_w, o, k),
            MatRef::from_row_major_slice(&gout, pixels, o).transpose(),
            MatRef::from_row_major_slice(&xv, pixels, k),
            Par::rayon(0),
        );
        gemm(
            MatMut::from_row_major_slice_mut(&mut grad_x, pixels, k),
            MatRef::from_row_major_slice(&gout, pixels, o),
            w_ok,
            Par::rayon(0),
        );
    } else {
        let band = g.band();
        let mut col = vec![0.0f32; band.min(pixels) * k];
        let mut p0 = 0;
        while p0 < pixels {
            let p1 = (p0 + band).min(pixels);
            let len = p1 - p0;
            let g_band = MatRef::from_row_major_slice(&gout[p0 * o..p1 * o], len, o);
            im2col(&xv, &g, p0, &mut col[..len * k]);
            faer::linalg::matmul::matmul(
                MatMut::from_row_major_slice_mut(&mut grad_w, o, k),
                Accum::Add,
                g_band.transpose(),
                MatRef::from_row_major_slice(&col[..len * k], len, k),
                1.0,
                Par::rayon(0),
            );
            // The patches' gradients, then added back where each patch came from (col2im).
            gemm(MatMut::from_row_major_slice_mut(&mut col[..len * k], len, k), g_band, w_ok, Par::rayon(0));
            col2im_add(&col[..len * k], &g, p0, &mut grad_x);
            p0 = p1;
        }
    }
    let dev = x.device();
    Ok((
        Tensor::from_vec(grad_x, x.dims(), dev)?,
        Tensor::from_vec(grad_w, w.dims(), dev)?,
        Tensor::from_vec(grad_b, o, dev)?,
    ))
}

/// Adds each patch gradient of `col` (output pixels from `p0`) to the input pixels it was read from.
fn col2im_add(col: &[f32], g: &Geometry, p0: usize, grad_x: &mut [f32]) {
    let Geometry { h, w, c, kh, kw, stride, pad, oh, ow, .. } = *g;
    let k = g.patch();
    for (i, patch) in col.chunks_exact(k).enumerate() {
        let q = p0 + i;
        let (b, oy, ox) = (q / (oh * ow), (q / ow) % oh, q % ow);
        for ky in 0..kh {
            let iy = (oy * stride + ky) as isize - pad as isize;
            if iy < 0 || iy >= h as isize {
                continue;
            }
            for kx in 0..kw {
                let ix = (ox * stride + kx) as isize - pad as isize;
                if ix < 0 || ix >= w as isize {
                    continue;
                }
                let at = ((b * h + iy as usize) * w + ix as usize) * c;
                let src = &patch[(ky * kw + kx) * c..(ky * kw + kx + 1) * c];
                for (d, v) in grad_x[at..at + c].iter_mut().zip(src) {
                    *d += v;
                }
            }
        }
    }
}

/// Gradients of `relu?(conv_transpose_2x2_stride2(x, w) + b)` (`x` `[N, H, W, C]`, `w` `[C, 2, 2, O]`).
///
/// # Errors
/// Shape mismatch.
pub(crate) fn deconv2x2(
    x: &Tensor,
    w: &Tensor,
    res: &Tensor,
    grad: &Tensor,
    relu: bool,
) -> Result<(Tensor, Tensor, Tensor)> {
    let (n, h, wd, c) = x.dims4()?;
    let o = w.dims4()?.3;
    let gout = through_relu(grad, res, relu)?;
    let grad_b = column_sums(&gout, o);
    let pixels = n * h * wd;
    // Gather the output gradient back into [P, 4·O] (tap dy·2 + dx of input pixel (b, y, x)).
    let mut gt = vec![0.0f32; pixels * 4 * o];
    for (p, dst) in gt.chunks_exact_mut(4 * o).enumerate() {
        let (b, y, xx) = (p / (h * wd), (p / wd) % h, p % wd);
        for dy in 0..2 {
            for dx in 0..2 {
                let at = ((b * 2 * h + 2 * y + dy) * 2 * wd + 2 * xx + dx) * o;
                dst[(dy * 2 + dx) * o..(dy * 2 + dx + 1) * o].copy_from_slice(&gout[at..at + o]);
            }
        }
    }
    let xv = values(x)?;
    let wv = values(w)?;
    let mut grad_x = vec![0.0f32; pixels * c];
    let mut grad_w = vec![0.0f32; c * 4 * o];
    let gt_m = MatRef::from_row_major_slice(&gt, pixels, 4 * o);
    gemm(
        MatMut::from_row_major_slice_mut(&mut grad_x, pixels, c),
        gt_m,
        MatRef::from_row_major_slice(&wv, c, 4 * o).transpose(),
        Par::rayon(0),
    );
    gemm(
        MatMut::from_row_major_slice_mut(&mut grad_w, c, 4 * o),
        MatRef::from_row_major_slice(&xv, pixels, c).transpose(),
        gt_m,
        Par::rayon(0),
    );
    let dev = x.device();
    Ok((
        Tensor::from_vec(grad_x, x.dims(), dev)?,
        Tensor::from_vec(grad_w, w.dims(), dev)?,
        Tensor::from_vec(grad_b, o, dev)?,
    ))
}

/// Gradient of 3×3 / stride 2 / padding 1 max pooling: each output's gradient goes to the first input of its
/// window that holds the maximum (PyTorch's choice).
///
/// # Errors
/// Shape mismatch.
pub(crate) fn max_pool_3x3_s2(x: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Tensor> {
    let (n, h, w, c) = x.dims4()?;
    let (_, oh, ow, _) = res.dims4()?;
    let xv = values(x)?;
    let rv = values(res)?;
    let gv = values(grad)?;
    let mut out = vec![0.0f32; xv.len()];
    for b in 0..n {
        for oy in 0..oh {
            for ox in 0..ow {
                let o_at = ((b * oh + oy) * ow + ox) * c;
                for ch in 0..c {
                    let target = rv[o_at + ch];
                    'window: for ky in 0..3 {
                        let iy = (2 * oy + ky) as isize - 1;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for kx in 0..3 {
                            let ix = (2 * ox + kx) as isize - 1;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            let at = ((b * h + iy as usize) * w + ix as usize) * c + ch;
                            if xv[at] == target {
                                out[at] += gv[o_at + ch];
                                break 'window;
                            }
                        }
                    }
                }
            }
        }
    }
    Tensor::from_vec(out, x.dims(), x.device())
}

/// Gradients of `lateral + nearest_upsample(top)`: the lateral's is the output's; the top's sums the output
/// pixels each top pixel was copied to.
///
/// # Errors
/// Shape mismatch.
pub(crate) fn add_upsampled(lateral: &Tensor, top: &Tensor, grad: &Tensor) -> Result<(Tensor, Tensor)> {
    let (n, h, w, c) = lateral.dims4()?;
    let (_, th, tw, _) = top.dims4()?;
    let gv = values(grad)?;
    let (sy, sx) = (th as f32 / h as f32, tw as f32 / w as f32);
    let mut gt = vec![0.0f32; n * th * tw * c];
    for b in 0..n {
        for y in 0..h {
            let ty = ((y as f32 * sy) as usize).min(th - 1);
            for xx in 0..w {
                let tx = ((xx as f32 * sx) as usize).min(tw - 1);
                let src = &gv[((b * h + y) * w + xx) * c..][..c];
                let at = ((b * th + ty) * tw + tx) * c;
                for (d, v) in gt[at..at + c].iter_mut().zip(src) {
                    *d += v;
                }
            }
        }
    }
    Ok((grad.clone(), Tensor::from_vec(gt, top.dims(), top.device())?))
}

/// Gradient of taking every second row and column: the output's gradient at the even positions, zero elsewhere.
///
/// # Errors
/// Shape mismatch.
pub(crate) fn subsample2(x: &Tensor, grad: &Tensor) -> Result<Tensor> {
    let (n, h, w, c) = x.dims4()?;
    let (_, oh, ow, _) = grad.dims4()?;
    let gv = values(grad)?;
    let mut out = vec![0.0f32; n * h * w * c];
    for b in 0..n {
        for y in 0..oh {
            for xx in 0..ow {
                let at = ((b * h + 2 * y) * w + 2 * xx) * c;
                out[at..at + c].copy_from_slice(&gv[((b * oh + y) * ow + xx) * c..][..c]);
            }
        }
    }
    Tensor::from_vec(out, x.dims(), x.device())
}

#[cfg(test)]
mod tests {
    use crate::model::nhwc::{
        AddUpsampled, Conv2dNhwc, Deconv2x2Nhwc, MaxPool3x3s2, Subsample2, to_nchw, to_nhwc,
    };
    use candle_core::{Device, Tensor, Var};

    /// Gradients agree with candle's own autograd to this (f32 sums of a few hundred terms).
    const GRAD_TOL: f32 = 1e-4;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    /// Deterministic values in [-1, 1] (candle's CPU generator cannot be seeded).
    fn values(shape: &[usize], seed: u32) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n)
            .map(|i| {
                let h = (i as u32 ^ seed.wrapping_mul(0x9e37_79b9)).wrapping_mul(2_654_435_761);
                (h >> 8) as f32 / (1u32 << 23) as f32 - 1.0
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// Compares an analytic gradient of `loss` at `x` with central differences.
    fn numeric_check(x: &Tensor, analytic: &[f32], loss: impl Fn(&Tensor) -> f32, what: &str) {
        let base = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let eps = 1e-3f32;
        for (i, a) in analytic.iter().enumerate() {
            let shifted = |d: f32| {
                let mut v = base.clone();
                v[i] += d;
                loss(&Tensor::from_vec(v, x.dims(), &Device::Cpu).unwrap())
            };
            let numeric = (shifted(eps) - shifted(-eps)) / (2.0 * eps);
            assert!((numeric - a).abs() < 1e-2, "{what} input {i}: {numeric} vs {a}");
        }
    }

    #[test]
    fn convolution_gradients_equal_candles_autograd() {
        for (n, c, h, w, o, k, stride, pad, relu) in [
            (2, 5, 9, 8, 6, 3, 1, 1, true),
            (1, 3, 11, 11, 4, 7, 2, 3, true),
            (1, 4, 6, 6, 5, 1, 1, 0, false),
            (2, 3, 7, 7, 2, 1, 2, 0, false),
            (1, 4, 9, 9, 3, 3, 2, 1, false),
        ] {
            let x = Var::from_tensor(&values(&[n, c, h, w], 1)).unwrap();
            let wt = Var::from_tensor(&values(&[o, c, k, k], 2)).unwrap();
            let b = Var::from_tensor(&values(&[o], 3)).unwrap();
            let pre = x
                .conv2d(&wt, pad, stride, 1, 1)
                .unwrap()
                .broadcast_add(&b.reshape((1, o, 1, 1)).unwrap())
                .unwrap();
            let y = if relu { pre.relu().unwrap() } else { pre };
            let r = values(y.dims(), 4);
            let g_ref = (y * &r).unwrap().sum_all().unwrap().backward().unwrap();

            let xn = Var::from_tensor(&to_nhwc(&x).unwrap()).unwrap();
            let wn = Var::from_tensor(&wt.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap()).unwrap();
            let bn = Var::from_tensor(b.as_tensor()).unwrap();
            let ours = xn.apply_op3(&wn, &bn, Conv2dNhwc { stride, padding: pad, relu }).unwrap();
            let g = (to_nchw(&ours).unwrap() * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gx = to_nchw(g.get(&xn).unwrap()).unwrap();
            let gw = g.get(&wn).unwrap().permute((0, 3, 1, 2)).unwrap();
            let case = format!("{n} {c} {h}×{w} → {o}, k {k}, s {stride}, p {pad}");
            assert!(max_diff(&gx, g_ref.get(&x).unwrap()) < GRAD_TOL, "input {case}");
            assert!(max_diff(&gw, g_ref.get(&wt).unwrap()) < GRAD_TOL, "weight {case}");
            assert!(max_diff(g.get(&bn).unwrap(), g_ref.get(&b).unwrap()) < GRAD_TOL, "bias {case}");
        }
    }

    #[test]
    fn deconvolution_pool_upsample_subsample_gradients_equal_candles_autograd() {
        // Transposed 2×2 convolution with stride 2 and ReLU.
        let x = Var::from_tensor(&values(&[2, 3, 4, 5], 5)).unwrap();
        let w = Var::from_tensor(&values(&[3, 6, 2, 2], 6)).unwrap();
        let b = Var::from_tensor(&values(&[6], 7)).unwrap();
        let y = x
            .conv_transpose2d(&w, 0, 0, 2, 1)
            .unwrap()
            .broadcast_add(&b.reshape((1, 6, 1, 1)).unwrap())
            .unwrap();
        let y = y.relu().unwrap();
        let r = values(y.dims(), 8);
        let g_ref = (y * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let xn = Var::from_tensor(&to_nhwc(&x).unwrap()).unwrap();
        let wn = Var::from_tensor(&w.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap()).unwrap();
        let bn = Var::from_tensor(b.as_tensor()).unwrap();
        let ours = xn.apply_op3(&wn, &bn, Deconv2x2Nhwc { relu: true }).unwrap();
        let g = (to_nchw(&ours).unwrap() * &r).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(max_diff(&to_nchw(g.get(&xn).unwrap()).unwrap(), g_ref.get(&x).unwrap()) < GRAD_TOL);
        let gw = g.get(&wn).unwrap().permute((0, 3, 1, 2)).unwrap();
        assert!(max_diff(&gw, g_ref.get(&w).unwrap()) < GRAD_TOL);
        assert!(max_diff(g.get(&bn).unwrap(), g_ref.get(&b).unwrap()) < GRAD_TOL);

        // Max pooling 3×3 / 2 / pad 1 (candle has no backward for it): central differences on distinct values.
        let x = values(&[1, 7, 6, 2], 9);
        let r = values(&[1, 4, 3, 2], 10);
        let loss = |t: &Tensor| {
            (t.apply_op1_no_bwd(&MaxPool3x3s2).unwrap() * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        let xv = Var::from_tensor(&x).unwrap();
        let g = (xv.apply_op1(MaxPool3x3s2).unwrap() * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let analytic = g.get(&xv).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        numeric_check(&x, &analytic, loss, "max pool");

        // Upsample-and-add at an odd size (candle has no backward there): central differences on the top map.
        let lat = to_nhwc(&values(&[1, 3, 7, 5], 16)).unwrap();
        let top = to_nhwc(&values(&[1, 3, 4, 3], 17)).unwrap();
        let r = values(&[1, 7, 5, 3], 18);
        let tv = Var::from_tensor(&top).unwrap();
        let g =
            (lat.apply_op2(&tv, AddUpsampled).unwrap() * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let analytic = g.get(&tv).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let loss = |t: &Tensor| {
            (lat.apply_op2_no_bwd(t, &AddUpsampled).unwrap() * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        numeric_check(&top, &analytic, loss, "upsample");

        // Upsample-and-add at 2× and stride-2 subsampling against candle.
        for (h, w, th, tw) in [(8, 6, 4, 3), (12, 10, 6, 5)] {
            let lat = Var::from_tensor(&values(&[1, 3, h, w], 11)).unwrap();
            let top = Var::from_tensor(&values(&[1, 3, th, tw], 12)).unwrap();
            let reference = (lat.as_tensor() + top.upsample_nearest2d(h, w).unwrap()).unwrap();
            let r = values(reference.dims(), 13);
            let g_ref = (reference * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let ln = Var::from_tensor(&to_nhwc(&lat).unwrap()).unwrap();
            let tn = Var::from_tensor(&to_nhwc(&top).unwrap()).unwrap();
            let ours = to_nchw(&ln.apply_op2(&tn, AddUpsampled).unwrap()).unwrap();
            let g = (ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
            assert!(max_diff(&to_nchw(g.get(&ln).unwrap()).unwrap(), g_ref.get(&lat).unwrap()) < GRAD_TOL);
            assert!(max_diff(&to_nchw(g.get(&tn).unwrap()).unwrap(), g_ref.get(&top).unwrap()) < GRAD_TOL);
        }
        // Subsampling (odd height): central differences.
        let x = to_nhwc(&values(&[1, 2, 5, 4], 14)).unwrap();
        let r = values(&[1, 3, 2, 2], 15);
        let xv = Var::from_tensor(&x).unwrap();
        let g = (xv.apply_op1(Subsample2).unwrap() * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let analytic = g.get(&xv).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let loss = |t: &Tensor| {
            (t.apply_op1_no_bwd(&Subsample2).unwrap() * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        numeric_check(&x, &analytic, loss, "subsample");
    }
}
