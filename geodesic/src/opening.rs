//! The "opening" that makes a seed pickable: each pixel counts only as tall as the least tall valid pixel in a
//! square window around it (the largest "lowness"), so that thin structures such as a bin's rims do not win.
//! Separable and linear in the image size (van Herk / Gil–Werman block maxima), both passes reading memory in
//! order.

/// Each pixel's value "opened" over a `(2r+1)²` window: the largest valid value in it (NaN when fewer than
/// half the window's pixels are valid, or the pixel itself is invalid), so that a pixel is only as tall as its
/// surroundings.
pub(crate) fn opened(d: &[f32], w: u32, h: u32, r: i64) -> Vec<f32> {
    let (w, h) = (w as usize, h as usize);
    let r = r.max(0) as usize;
    // Separable: window maxima along rows, then along columns (on the transposed image, so that both passes
    // read memory in order), with valid-pixel counts from prefix sums alongside.
    let values: Vec<f32> = d.iter().map(|&z| if z.is_finite() { z } else { f32::NEG_INFINITY }).collect();
    let valid: Vec<u32> = d.iter().map(|z| u32::from(z.is_finite())).collect();
    let (row_max, row_count) = window_rows(&values, &valid, w, h, r);
    let (col_max, col_count) = window_cols(&row_max, &row_count, w, h, r);
    let window = ((2 * r + 1) * (2 * r + 1)) as u32;
    (0..d.len())
        .map(|i| {
            if d[i].is_finite() && 2 * col_count[i] >= window && col_max[i] > f32::NEG_INFINITY {
                col_max[i]
            } else {
                f32::NAN
            }
        })
        .collect()
}

/// The column pass of [`window_rows`], done a whole row at a time so that memory is read in order.
fn window_cols(x: &[f32], count: &[u32], w: usize, h: usize, r: usize) -> (Vec<f32>, Vec<u32>) {
    let k = 2 * r + 1;
    let len = (h + 2 * r).div_ceil(k) * k;
    let row =
        |p: usize| -> Option<&[f32]> { (p >= r && p < r + h).then(|| &x[(p - r) * w..(p - r + 1) * w]) };
    let mut fwd = vec![f32::NEG_INFINITY; len * w];
    let mut bwd = vec![f32::NEG_INFINITY; len * w];
    for b in (0..len).step_by(k) {
        for p in b..b + k {
            let (done, rest) = fwd.split_at_mut(p * w);
            let cur = &mut rest[..w];
            if let Some(src) = row(p) {
                cur.copy_from_slice(src);
            }
            if p > b {
                let prev = &done[(p - 1) * w..p * w];
                cur.iter_mut().zip(prev).for_each(|(c, q)| *c = c.max(*q));
            }
        }
        for p in (b..b + k).rev() {
            let (head, tail) = bwd.split_at_mut((p + 1) * w);
            let cur = &mut head[p * w..];
            if let Some(src) = row(p) {
                cur.copy_from_slice(src);
            }
            if p + 1 < b + k {
                let next = &tail[..w];
                cur.iter_mut().zip(next).for_each(|(c, q)| *c = c.max(*q));
            }
        }
    }
    let mut max = vec![f32::NEG_INFINITY; x.len()];
    for v in 0..h {
        let out = &mut max[v * w..(v + 1) * w];
        let (a, b) = (&bwd[v * w..(v + 1) * w], &fwd[(v + 2 * r) * w..(v + 2 * r + 1) * w]);
        out.iter_mut().zip(a.iter().zip(b)).for_each(|(o, (p, q))| *o = p.max(*q));
    }
    // Column sums of the counts over the window, from running row sums.
    let mut prefix = vec![0u32; (h + 1) * w];
    for v in 0..h {
        for u in 0..w {
            prefix[(v + 1) * w + u] = prefix[v * w + u] + count[v * w + u];
        }
    }
    let mut sum = vec![0u32; x.len()];
    for v in 0..h {
        let (a, b) = (v.saturating_sub(r), (v + r + 1).min(h));
        for u in 0..w {
            sum[v * w + u] = prefix[b * w + u] - prefix[a * w + u];
        }
    }
    (max, sum)
}

/// For each row of a `w × h` image: the maximum within `r` of each position (van Herk / Gil–Werman: block
/// prefix and suffix maxima, three comparisons per pixel) and the sum of `count` over the same window.
fn window_rows(x: &[f32], count: &[u32], w: usize, h: usize, r: usize) -> (Vec<f32>, Vec<u32>) {
    let k = 2 * r + 1;
    let mut max = vec![f32::NEG_INFINITY; x.len()];
    let mut sum = vec![0u32; x.len()];
    // Padded line: r on each side, rounded up to whole blocks.
    let len = (w + 2 * r).div_ceil(k) * k;
    let (mut line, mut fwd, mut bwd) = (vec![f32::NEG_INFINITY; len], vec![0.0f32; len], vec![0.0f32; len]);
    let mut prefix = vec![0u32; w + 1];
    for v in 0..h {
        let row = &x[v * w..(v + 1) * w];
        line.fill(f32::NEG_INFINITY);
        line[r..r + w].copy_from_slice(row);
        for b in (0..len).step_by(k) {
            fwd[b] = line[b];
            for i in b + 1..b + k {
                fwd[i] = fwd[i - 1].max(line[i]);
            }
            bwd[b + k - 1] = line[b + k - 1];
            for i in (b..b + k - 1).rev() {
                bwd[i] = bwd[i + 1].max(line[i]);
            }
        }
        // Window of output u in padded coordinates: [u, u + 2r].
        for u in 0..w {
            max[v * w + u] = bwd[u].max(fwd[u + 2 * r]);
        }
        for u in 0..w {
            prefix[u + 1] = prefix[u] + count[v * w + u];
        }
        for u in 0..w {
            let (a, b) = (u.saturating_sub(r), (u + r + 1).min(w));
            sum[v * w + u] = prefix[b] - prefix[a];
        }
    }
    (max, sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opening_hides_thin_rims() {
        // A floor at 1 m with a one-pixel rim at 0.8 m and a broad top at 0.9 m.
        let (w, h) = (20u32, 10u32);
        let mut d = vec![1.0f32; (w * h) as usize];
        for v in 0..h {
            d[(v * w + 2) as usize] = 0.8;
        }
        for v in 3..8 {
            for u in 10..16 {
                d[(v * w + u) as usize] = 0.9;
            }
        }
        let o = opened(&d, w, h, 1);
        let best =
            (0..o.len()).filter(|&i| o[i].is_finite()).min_by(|&a, &b| o[a].total_cmp(&o[b])).expect("one");
        let (u, v) = (best as u32 % w, best as u32 / w);
        assert!((11..15).contains(&u) && (4..7).contains(&v), "the broad top wins: ({u}, {v})");
    }

    #[test]
    fn window_maxima_match_brute_force() {
        let x = [1.0, f32::NEG_INFINITY, 3.0, 2.0, f32::NEG_INFINITY, f32::NEG_INFINITY, 0.5, 4.0, 1.0];
        let count: Vec<u32> = x.iter().map(|v| u32::from(v.is_finite())).collect();
        for r in 0..4 {
            let (m, c) = window_rows(&x, &count, x.len(), 1, r);
            for i in 0..x.len() {
                let window = &x[i.saturating_sub(r)..(i + r + 1).min(x.len())];
                assert_eq!(c[i] as usize, window.iter().filter(|v| v.is_finite()).count());
                assert_eq!(m[i], window.iter().copied().fold(f32::NEG_INFINITY, f32::max), "r {r} at {i}");
            }
            // Down a column, the same answers.
            let (m2, c2) = window_cols(&x, &count, 1, x.len(), r);
            assert_eq!((m2, c2), window_rows(&x, &count, x.len(), 1, r));
        }
    }
}
