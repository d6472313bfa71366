//! The matching cost of PatchMatch: the bilaterally weighted normalised cross-correlation of a reference pixel's
//! window with its image in a source view under a plane-induced homography (Bleyer et al. 2011; COLMAP's
//! `PatchMatchCuda`). The window's weights and weighted grey levels are computed once per pixel and pass
//! ([`Window::fill`]); the source image is stored as horizontal pairs of grey levels with a replicated last row
//! and column ([`PairImage`]), so a bilinear sample is two loads and no clamping; the sample loop has no
//! branches (samples that fall outside the source weigh zero) and runs `LANES` samples at a time, so that
//! the compiler uses the CPU's vector instructions (pulp dispatches to the best the CPU has; AVX2 here).
//!
//! The window is a square without its four corner samples, which weigh least: 5 × 5 − 4 = 21 samples fill
//! three vectors of 8 where the full square needs four (the dense test's accuracy is the same either way).

/// Samples processed together (f32 lanes of an AVX2 vector); the window is padded with samples of weight zero
/// to a multiple of it.
pub(super) const LANES: usize = 8;

/// The window's sample offsets on the reference grid and their spatial weights.
#[derive(Debug, Clone)]
pub(super) struct Grid {
    /// Offsets (px) as integers, for reading the reference image.
    offset: Vec<(i32, i32)>,
    /// The largest offset (px).
    reach: usize,
    /// Offsets (px) as floats, for the homography.
    dx: Vec<f32>,
    dy: Vec<f32>,
    /// Spatial weights (0 for padding).
    spatial: Vec<f32>,
}

impl Grid {
    /// A square of `2·(radius/step) + 1` samples a side, `step` px apart, less its four corners when it is
    /// at least 5 samples a side, weighted by a Gaussian of spread `sigma_spatial` (px).
    pub(super) fn new(radius: usize, step: usize, sigma_spatial: f32) -> Self {
        let n = (radius / step.max(1)) as i64;
        let step = step as f32;
        let inv2s = 1.0 / (2.0 * sigma_spatial * sigma_spatial);
        let (mut offset, mut dx, mut dy, mut spatial) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for j in -n..=n {
            for i in -n..=n {
                if n >= 2 && i.abs() == n && j.abs() == n {
                    continue;
                }
                let (fx, fy) = (i as f32 * step, j as f32 * step);
                offset.push((fx as i32, fy as i32));
                dx.push(fx);
                dy.push(fy);
                spatial.push((-(fx * fx + fy * fy) * inv2s).exp());
            }
        }
        let padded = dx.len().div_ceil(LANES) * LANES;
        offset.resize(padded, (0, 0));
        dx.resize(padded, 0.0);
        dy.resize(padded, 0.0);
        spatial.resize(padded, 0.0);
        let reach = (n as usize) * step as usize;
        Self { offset, reach, dx, dy, spatial }
    }

    /// Samples in the window, padding included.
    pub(super) fn len(&self) -> usize {
        self.dx.len()
    }
}

/// One reference pixel's window: bilateral weights `w`, and `w·g`, `w·g²` of its grey levels `g` (zero where a
/// sample leaves the image), with the weights' sum.
#[derive(Debug, Clone)]
pub(super) struct Window {
    w: Vec<f32>,
    wg: Vec<f32>,
    wgg: Vec<f32>,
    total: f32,
}

impl Window {
    /// An empty window for `grid`.
    pub(super) fn new(grid: &Grid) -> Self {
        let n = grid.len();
        Self { w: vec![0.0; n], wg: vec![0.0; n], wgg: vec![0.0; n], total: 0.0 }
    }

    /// Fills the window around (x, y) of the grey image `gray` (`width` × `height`); false when it is
    /// textureless (weighted grey-level variance under `min_variance`: sky, flat paint), where no hypothesis
    /// can score. Inlined, so that a vectorised caller computes the weights' exponentials in vectors.
    #[inline(always)]
    pub(super) fn fill(
        &mut self,
        grid: &Grid,
        gray: &[f32],
        (width, height): (usize, usize),
        (x, y): (usize, usize),
        (sigma_color, min_variance): (f32, f32),
    ) -> bool {
        let centre = gray[y * width + x];
        let inv2c = 1.0 / (2.0 * sigma_color * sigma_color);
        let n = grid.len();
        // The grey levels (0 with zero weight outside the image) ...
        let reach = grid.reach;
        if x >= reach && y >= reach && x + reach < width && y + reach < height {
            let centre_at = (y * width + x) as isize;
            self.w.copy_from_slice(&grid.spatial);
            for (g, &(ox, oy)) in self.wg.iter_mut().zip(&grid.offset) {
                *g = gray[(centre_at + oy as isize * width as isize + ox as isize) as usize];
            }
        } else {
            let (x, y) = (x as isize, y as isize);
            for k in 0..n {
                let (xx, yy) = (x + grid.offset[k].0 as isize, y + grid.offset[k].1 as isize);
                let inside = xx >= 0 && yy >= 0 && (xx as usize) < width && (yy as usize) < height;
                (self.w[k], self.wg[k]) = if inside {
                    (grid.spatial[k], gray[yy as usize * width + xx as usize])
                } else {
                    (0.0, 0.0)
                };
            }
        }
        // ... then the bilateral weights, `LANES` at a time.
        let (mut sw, mut sg, mut sgg) = ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
        let chunks = self.w.chunks_exact_mut(LANES).zip(self.wg.chunks_exact_mut(LANES));
        for ((w_out, wg_out), wgg_out) in chunks.zip(self.wgg.chunks_exact_mut(LANES)) {
            let (mut w, mut g) = ([0.0f32; LANES], [0.0f32; LANES]);
            w.copy_from_slice(w_out);
            g.copy_from_slice(wg_out);
            let (mut wg, mut wgg) = ([0.0f32; LANES], [0.0f32; LANES]);
            for l in 0..LANES {
                let d = g[l] - centre;
                w[l] *= exp_nonpositive(-d * d * inv2c);
                wg[l] = w[l] * g[l];
                wgg[l] = wg[l] * g[l];
                sw[l] += w[l];
                sg[l] += wg[l];
                sgg[l] += wgg[l];
            }
            w_out.copy_from_slice(&w);
            wg_out.copy_from_slice(&wg);
            wgg_out.copy_from_slice(&wgg);
        }
        let (sw, sg, sgg) = (total(sw), total(sg), total(sgg));
        self.total = sw;
        sw > 0.0 && sgg / sw - (sg / sw).powi(2) >= min_variance
    }
}

/// e^x for x ≤ 0 (x under −87 gives e^−87), within a few parts in 10⁷, in operations that vectorise: x =
/// n·ln 2 + r with |r| ≤ ½ ln 2, e^r by its Taylor polynomial of degree 6, 2ⁿ through the exponent bits.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = if x > -87.0 { x } else { -87.0 };
    let t = x * std::f32::consts::LOG2_E + ROUNDING;
    let n = t.to_bits() as i32 - ROUNDING_BITS;
    let nf = t - ROUNDING;
    let r = nf.mul_add(-LN2_LO, nf.mul_add(-LN2_HI, x));
    let p = (1.0f32 / 720.0).mul_add(r, 1.0 / 120.0);
    let p = p.mul_add(r, 1.0 / 24.0);
    let p = p.mul_add(r, 1.0 / 6.0);
    let p = p.mul_add(r, 0.5);
    let p = p.mul_add(r, 1.0);
    let p = p.mul_add(r, 1.0);
    p * f32::from_bits(((n + 127) << 23) as u32)
}

/// 1.5·2²³: a float of magnitude under 2²² plus this has its integer part in the low mantissa bits.
const ROUNDING: f32 = 12_582_912.0;
/// The bits of [`ROUNDING`] as an integer.
const ROUNDING_BITS: i32 = ROUNDING.to_bits() as i32;

/// A source view's grey levels as `[g(x, y), g(x + 1, y)]` pairs, with the last column and row replicated.
#[derive(Debug, Clone)]
pub(super) struct PairImage {
    width: usize,
    height: usize,
    pairs: Vec<[f32; 2]>,
}

impl PairImage {
    /// Pairs of `gray` (`width` × `height`, both at least 1).
    pub(super) fn new(gray: &[f32], width: usize, height: usize) -> Self {
        let mut pairs = Vec::with_capacity(width * (height + 1));
        for y in 0..=height {
            let row = &gray[y.min(height - 1) * width..][..width];
            for x in 0..width {
                pairs.push([row[x], row[(x + 1).min(width - 1)]]);
            }
        }
        Self { width, height, pairs }
    }
}

/// The sum of the lanes, pairwise (the lanes halve each step), inlined into the vectorised caller.
#[inline(always)]
fn total<const L: usize>(mut lanes: [f32; L]) -> f32 {
    let mut width = L;
    while width > 1 {
        width /= 2;
        for i in 0..width {
            lanes[i] += lanes[i + width];
        }
    }
    lanes[0]
}

/// 1 − the weighted NCC of `win` (around reference pixel (x, y)) against `src` under the homography `h`
/// (row-major, reference pixel → source pixel); `invalid` where fewer than half the window's weight lands in
/// the source or either side is textureless (variance under `min_variance`).
#[inline(always)]
pub(super) fn cost(
    src: &PairImage,
    h: &[f32; 9],
    (x, y): (f32, f32),
    grid: &Grid,
    win: &Window,
    min_variance: f32,
    invalid: f32,
) -> f32 {
    let bx = h[0] * x + h[1] * y + h[2];
    let by = h[3] * x + h[4] * y + h[5];
    let bz = h[6] * x + h[7] * y + h[8];
    let (umax, vmax) = ((src.width - 1) as f32, (src.height - 1) as f32);
    let stride = src.width as i32;
    let pairs = &src.pairs[..];
    let n = grid.len();
    let lanes = |v: &[f32], c: usize| -> [f32; LANES] {
        let mut out = [0.0; LANES];
        out.copy_from_slice(&v[c * LANES..][..LANES]);
        out
    };
    let mut acc = [[0.0f32; LANES]; 6];
    for c in 0..n / LANES {
        let (dx, dy) = (lanes(&grid.dx, c), lanes(&grid.dy, c));
        let (ww, wg, wgg) = (lanes(&win.w, c), lanes(&win.wg, c), lanes(&win.wgg, c));
        // Where each sample lands in the source, and whether inside it.
        let mut index = [0i32; LANES];
        let mut frac_x = [0.0f32; LANES];
        let mut frac_y = [0.0f32; LANES];
        let mut mask = [0.0f32; LANES];
        for l in 0..LANES {
            let px = h[1].mul_add(dy[l], h[0].mul_add(dx[l], bx));
            let py = h[4].mul_add(dy[l], h[3].mul_add(dx[l], by));
            let pz = h[7].mul_add(dy[l], h[6].mul_add(dx[l], bz));
            let inv = 1.0 / pz;
            let (u, v) = (px * inv, py * inv);
            let inside = pz > 0.0 && u >= 0.0 && v >= 0.0 && u <= umax && v <= vmax;
            let (u, v) = if inside { (u, v) } else { (0.0, 0.0) };
            // The sample's top-left neighbour: round(u − ½) by adding 1.5·2²³, which leaves the integer in
            // the mantissa's low bits (a float-to-integer cast saturates, which costs ten times more). On an
            // integer u it may give u − 1 with a fraction of 1, the same bilinear value.
            let (xr, yr) = ((u - 0.5) + ROUNDING, (v - 0.5) + ROUNDING);
            let x0 = xr.to_bits() as i32 - ROUNDING_BITS;
            let y0 = yr.to_bits() as i32 - ROUNDING_BITS;
            index[l] = y0 * stride + x0;
            frac_x[l] = u - (xr - ROUNDING);
            frac_y[l] = v - (yr - ROUNDING);
            mask[l] = if inside { 1.0 } else { 0.0 };
        }
        // The four neighbours of each sample (two pairs).
        let mut top = [[0.0f32; 2]; LANES];
        let mut bottom = [[0.0f32; 2]; LANES];
        for l in 0..LANES {
            let i = index[l] as usize;
            top[l] = pairs[i];
            bottom[l] = pairs[i + src.width];
        }
        for l in 0..LANES {
            let t = (top[l][1] - top[l][0]).mul_add(frac_x[l], top[l][0]);
            let b = (bottom[l][1] - bottom[l][0]).mul_add(frac_x[l], bottom[l][0]);
            let s = (b - t).mul_add(frac_y[l], t);
            let w = ww[l] * mask[l];
            let wr = wg[l] * mask[l];
            acc[0][l] += w;
            acc[1][l] += wr;
            acc[2][l] += wgg[l] * mask[l];
            let ws = w * s;
            acc[3][l] += ws;
            acc[4][l] = ws.mul_add(s, acc[4][l]);
            acc[5][l] = wr.mul_add(s, acc[5][l]);
        }
    }
    let (sw, sr, srr) = (total(acc[0]), total(acc[1]), total(acc[2]));
    let (ss, sss, srs) = (total(acc[3]), total(acc[4]), total(acc[5]));
    if sw < 0.5 * win.total || sw <= 0.0 {
        return invalid;
    }
    let (mr, ms) = (sr / sw, ss / sw);
    let (vr, vs) = (srr / sw - mr * mr, sss / sw - ms * ms);
    if vr < min_variance || vs < min_variance {
        return invalid;
    }
    let ncc = (srs / sw - mr * ms) / (vr * vs).sqrt();
    (1.0 - ncc).clamp(0.0, invalid)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A horizontal grey ramp with a sine texture, `width` × `height`.
    fn texture(width: usize, height: usize) -> Vec<f32> {
        (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f32, (i / width) as f32);
                0.5 + 0.2 * (0.7 * x).sin() + 0.2 * (0.45 * y + 0.3 * x).cos()
            })
            .collect()
    }

    #[test]
    fn the_identity_homography_matches_perfectly_and_a_shift_does_not() {
        let (w, h) = (40, 30);
        let gray = texture(w, h);
        let grid = Grid::new(4, 2, 4.0);
        let mut win = Window::new(&grid);
        assert!(win.fill(&grid, &gray, (w, h), (20, 15), (0.2, 1e-5)));
        let src = PairImage::new(&gray, w, h);
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let c = cost(&src, &identity, (20.0, 15.0), &grid, &win, 1e-5, 2.0);
        assert!(c < 1e-4, "{c}");
        let shifted = [1.0, 0.0, 3.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(cost(&src, &shifted, (20.0, 15.0), &grid, &win, 1e-5, 2.0) > 0.1);
    }

    #[test]
    fn a_half_pixel_shift_samples_bilinearly_and_the_image_edge_weighs_nothing() {
        // A linear ramp is reproduced exactly by bilinear sampling, so a half-pixel shift of it is a perfect
        // affine match (NCC is invariant to the added offset).
        let (w, h) = (20, 20);
        let gray: Vec<f32> = (0..w * h).map(|i| 0.02 * (i % w) as f32 + 0.01 * (i / w) as f32).collect();
        let grid = Grid::new(4, 2, 4.0);
        let mut win = Window::new(&grid);
        assert!(win.fill(&grid, &gray, (w, h), (10, 10), (10.0, 1e-6)));
        let src = PairImage::new(&gray, w, h);
        let half = [1.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(cost(&src, &half, (10.0, 10.0), &grid, &win, 1e-6, 2.0) < 1e-4);
        // Shifted so that the window's right two columns (2 of 5) leave the source: still scored.
        let edge = [1.0, 0.0, 7.5, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(cost(&src, &edge, (10.0, 10.0), &grid, &win, 1e-6, 2.0) < 1e-4);
        // Shifted off the source entirely: invalid.
        let off = [1.0, 0.0, 40.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(cost(&src, &off, (10.0, 10.0), &grid, &win, 1e-6, 2.0), 2.0);
    }

    #[test]
    fn the_vectorisable_exponential_matches_the_library() {
        for i in 0..=1740 {
            let x = -0.05 * i as f32;
            let (ours, libm) = (exp_nonpositive(x), x.exp());
            assert!((ours - libm).abs() <= 4e-7 * libm, "{x}: {ours} vs {libm}");
        }
        assert!(exp_nonpositive(-1000.0) > 0.0 && exp_nonpositive(-1000.0) < 1e-37);
    }

    #[test]
    fn a_flat_window_is_textureless() {
        let gray = vec![0.5; 100];
        let grid = Grid::new(2, 1, 2.0);
        let mut win = Window::new(&grid);
        assert!(!win.fill(&grid, &gray, (10, 10), (5, 5), (0.2, 1e-5)));
    }
}
