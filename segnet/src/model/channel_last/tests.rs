//! The channel-last ops against candle's own operations: forward values, and gradients against candle's
//! autograd.
#![allow(clippy::unwrap_used)]

mod forward {
    use crate::model::channel_last::*;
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

mod backward {
    use crate::model::channel_last::{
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
