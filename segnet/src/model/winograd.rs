//! 3×3 stride-1 convolution by Winograd's minimal filtering F(2×2, 3×3) (Lavin & Gray, "Fast Algorithms for
//! Convolutional Neural Networks", 2016), channel-last: each 2×2 output tile comes from a 4×4 input tile through
//! `Y = Aᵀ[(G g Gᵀ) ⊙ (Bᵀ d B)]A`, and the element-wise product over channels becomes 16 matrix products on faer.
//! 2.25× fewer multiplications than the direct convolution; the transforms use only ±1 and ½, so rounding stays
//! at the level of a direct f32 convolution (the parity tests against PyTorch hold at their tolerances).

use super::channel_last::{gemm, slice};
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use faer::{MatMut, MatRef, Par};
use rayon::prelude::*;

/// Most floats of transformed input held at once (16 MB).
const BAND_FLOATS: usize = 4 << 20;

/// The transformed filter `U = G g Gᵀ` of a `[O, C, 3, 3]` weight, laid out `[16, C, O]`.
pub fn transform_filter(weight: &[f32], o: usize, c: usize) -> Vec<f32> {
    const G: [[f32; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
    let mut u = vec![0.0f32; 16 * c * o];
    for oc in 0..o {
        for ci in 0..c {
            let g = &weight[(oc * c + ci) * 9..(oc * c + ci + 1) * 9];
            // t = G g (4×3), then U = t Gᵀ (4×4).
            let mut t = [[0.0f32; 3]; 4];
            for (i, gi) in G.iter().enumerate() {
                for j in 0..3 {
                    t[i][j] = gi[0] * g[j] + gi[1] * g[3 + j] + gi[2] * g[6 + j];
                }
            }
            for i in 0..4 {
                for (j, gj) in G.iter().enumerate() {
                    let v = t[i][0] * gj[0] + t[i][1] * gj[1] + t[i][2] * gj[2];
                    u[((i * 4 + j) * c + ci) * o + oc] = v;
                }
            }
        }
    }
    u
}

/// `y = relu?(conv3x3(x, w, padding 1) + b)` with `x` `[N, H, W, C]`, `U` `[16, C, O]` from [`transform_filter`],
/// `b` `[O]`; `y` `[N, H, W, O]`.
#[derive(Debug, Clone, Copy)]
pub struct Winograd3x3 {
    /// Apply ReLU to the output.
    pub relu: bool,
}

/// A raw pointer that rayon tasks may share, for writes to disjoint ranges.
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
#[allow(unsafe_code)]
// SAFETY: only used for writes to disjoint output pixels, one task per tile.
unsafe impl Send for SendPtr {}
#[allow(unsafe_code)]
// SAFETY: as above.
unsafe impl Sync for SendPtr {}
impl SendPtr {
    fn get(self) -> *mut f32 {
        self.0
    }
}

impl CustomOp3 for Winograd3x3 {
    fn name(&self) -> &'static str {
        "winograd3x3-nhwc"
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
        let x = slice(s1, l1, "winograd input")?;
        let u = slice(s2, l2, "winograd filter")?;
        let bias = slice(s3, l3, "winograd bias")?;
        let (n, h, w, c) = l1.shape().dims4()?;
        let (sixteen, uc, o) = l2.shape().dims3()?;
        if sixteen != 16 || uc != c || bias.len() != o {
            candle_core::bail!("winograd3x3: filter {:?} for {c} channels", l2.shape());
        }
        let (th, tw) = (h.div_ceil(2), w.div_ceil(2));
        let tiles = n * th * tw;
        let mut out = vec![0.0f32; n * h * w * o];
        let out_ptr = SendPtr(out.as_mut_ptr());
        let band = (BAND_FLOATS / (16 * c.max(o))).max(1);
        let mut v = vec![0.0f32; band.min(tiles) * 16 * c];
        let mut m = vec![0.0f32; band.min(tiles) * 16 * o];
        let mut t0 = 0;
        while t0 < tiles {
            let t1 = (t0 + band).min(tiles);
            let len = t1 - t0;
            // Input transform V = Bᵀ d B per tile, laid out [tile][16][C].
            v[..len * 16 * c].par_chunks_mut(16 * c).enumerate().for_each_init(
                || (vec![0.0f32; 16 * c], vec![0.0f32; 16 * c]),
                |(d, e), (i, vt)| {
                    let t = t0 + i;
                    let (b, ty, tx) = (t / (th * tw), (t / tw) % th, t % tw);
                    let image = &x[b * h * w * c..(b + 1) * h * w * c];
                    d.fill(0.0);
                    for r in 0..4 {
                        let iy = (2 * ty + r) as isize - 1;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for q in 0..4 {
                            let ix = (2 * tx + q) as isize - 1;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            let at = (iy as usize * w + ix as usize) * c;
                            d[(r * 4 + q) * c..(r * 4 + q + 1) * c].copy_from_slice(&image[at..at + c]);
                        }
                    }
                    // Rows: e = Bᵀ d with Bᵀ = [[1,0,-1,0],[0,1,1,0],[0,-1,1,0],[0,1,0,-1]]; then columns: V = e B.
                    let row = |r: usize, q: usize| (r * 4 + q) * c..(r * 4 + q + 1) * c;
                    for q in 0..4 {
                        let (d0, d1, d2, d3) = (&d[row(0, q)], &d[row(1, q)], &d[row(2, q)], &d[row(3, q)]);
                        for k in 0..c {
                            e[q * c + k] = d0[k] - d2[k];
                            e[(4 + q) * c + k] = d1[k] + d2[k];
                            e[(8 + q) * c + k] = d2[k] - d1[k];
                            e[(12 + q) * c + k] = d1[k] - d3[k];
                        }
                    }
                    for r in 0..4 {
                        let (e0, e1, e2, e3) = (&e[row(r, 0)], &e[row(r, 1)], &e[row(r, 2)], &e[row(r, 3)]);
                        let out = &mut vt[r * 4 * c..(r + 1) * 4 * c];
                        let (o0, rest) = out.split_at_mut(c);
                        let (o1, rest) = rest.split_at_mut(c);
                        let (o2, o3) = rest.split_at_mut(c);
                        for k in 0..c {
                            o0[k] = e0[k] - e2[k];
                            o1[k] = e1[k] + e2[k];
                            o2[k] = e2[k] - e1[k];
                            o3[k] = e1[k] - e3[k];
                        }
                    }
                },
            );
            // M_ξν = V_ξν · U_ξν: 16 products [len × C] · [C × O], rows strided through the [tile][16][·] layouts.
            for xi in 0..16 {
                let a = MatRef::from_row_major_slice_with_stride(&v[xi * c..len * 16 * c], len, c, 16 * c);
                let bm = MatRef::from_row_major_slice(&u[xi * c * o..(xi + 1) * c * o], c, o);
                // (faer 0.24.4's `from_row_major_slice_with_stride_mut` swaps the strides, so build the transpose of a
                // column-major view instead.)
                let cm = MatMut::from_column_major_slice_with_stride_mut(
                    &mut m[xi * o..len * 16 * o],
                    o,
                    len,
                    16 * o,
                )
                .transpose_mut();
                gemm(cm, a, bm, Par::rayon(0));
            }
            // Output transform Y = Aᵀ M A, Aᵀ = [[1,1,1,0],[0,1,-1,-1]], plus bias and ReLU, vectorised over O.
            m[..len * 16 * o].par_chunks(16 * o).enumerate().for_each_init(
                || vec![0.0f32; 10 * o],
                |buf, (i, mt)| {
                    let t = t0 + i;
                    let (b, ty, tx) = (t / (th * tw), (t / tw) % th, t % tw);
                    let at = |r: usize, q: usize| &mt[(r * 4 + q) * o..(r * 4 + q + 1) * o];
                    // s0_q = M0q + M1q + M2q, s1_q = M1q − M2q − M3q (q = 0..3), then y from them.
                    let (s0, rest) = buf.split_at_mut(4 * o);
                    let (s1, y) = rest.split_at_mut(4 * o);
                    for q in 0..4 {
                        let (m0, m1, m2, m3) = (at(0, q), at(1, q), at(2, q), at(3, q));
                        for k in 0..o {
                            s0[q * o + k] = m0[k] + m1[k] + m2[k];
                            s1[q * o + k] = m1[k] - m2[k] - m3[k];
                        }
                    }
                    for (r, sr) in [&*s0, &*s1].into_iter().enumerate() {
                        let oy = 2 * ty + r;
                        if oy >= h {
                            continue;
                        }
                        for k in 0..o {
                            let a0 = sr[k] + sr[o + k] + sr[2 * o + k] + bias[k];
                            let a1 = sr[o + k] - sr[2 * o + k] - sr[3 * o + k] + bias[k];
                            y[k] = if self.relu { a0.max(0.0) } else { a0 };
                            y[o + k] = if self.relu { a1.max(0.0) } else { a1 };
                        }
                        for dx in 0..2 {
                            let ox = 2 * tx + dx;
                            if ox >= w {
                                continue;
                            }
                            #[allow(unsafe_code)]
                            // SAFETY: pixel (b, oy, ox) belongs to this tile alone, and `y` holds `2·o` values.
                            unsafe {
                                std::ptr::copy_nonoverlapping(
                                    y[dx * o..].as_ptr(),
                                    out_ptr.get().add(((b * h + oy) * w + ox) * o),
                                    o,
                                );
                            }
                        }
                    }
                },
            );
            t0 = t1;
        }
        Ok((CpuStorage::F32(out), Shape::from((n, h, w, o))))
    }
}

/// Applies [`Winograd3x3`].
///
/// # Errors
/// Shape mismatch.
pub fn conv3x3(x: &Tensor, u: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(u, b, &Winograd3x3 { relu })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn winograd_equals_the_direct_convolution() {
        let dev = Device::Cpu;
        for (n, c, h, w, o) in [(1, 3, 7, 9, 4), (2, 5, 6, 6, 3), (3, 2, 1, 4, 2)] {
            let x = Tensor::randn(0f32, 1.0, (n, c, h, w), &dev).unwrap();
            let wt = Tensor::randn(0f32, 1.0, (o, c, 3, 3), &dev).unwrap();
            let b = Tensor::randn(0f32, 1.0, o, &dev).unwrap();
            let reference =
                x.conv2d(&wt, 1, 1, 1, 1).unwrap().broadcast_add(&b.reshape((1, o, 1, 1)).unwrap()).unwrap();
            let u = transform_filter(&wt.flatten_all().unwrap().to_vec1::<f32>().unwrap(), o, c);
            let u = Tensor::from_vec(u, (16, c, o), &dev).unwrap();
            let x_nhwc = x.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap();
            for relu in [false, true] {
                let ours = conv3x3(&x_nhwc, &u, &b, relu).unwrap().permute((0, 3, 1, 2)).unwrap();
                let want = if relu { reference.relu().unwrap() } else { reference.clone() };
                let diff = (ours - want)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .max(0)
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap();
                assert!(diff < 1e-4, "{n} {c} {h} {w}: {diff}");
            }
        }
    }
}
