//! The "opening" that makes a seed pickable: each pixel counts only as tall as the least tall valid pixel in a
//! square window around it (the largest "lowness"), so that thin structures such as a bin's rims do not win.
//! Separable and linear in the image size (van Herk / Gil–Werman block maxima), both passes reading memory in
//! order: rows in parallel, then columns in parallel strips.

use heapscan_pointcloud::mask::PixelBox;
use rayon::prelude::*;

/// Columns per strip of the column pass (a strip's buffers stay in cache).
const STRIP: usize = 64;

/// Each pixel's value "opened" over a `(2r+1)²` window: the largest valid value in it (NaN when fewer than
/// half the window's pixels are valid, or the pixel itself is invalid), so that a pixel is only as tall as its
/// surroundings.
pub(crate) fn opened(d: &[f32], w: u32, h: u32, r: i64) -> Vec<f32> {
    let (w, h) = (w as usize, h as usize);
    let r = r.max(0) as usize;
    let values: Vec<f32> = d.iter().map(|&z| if z.is_finite() { z } else { f32::NEG_INFINITY }).collect();
    let valid: Vec<u32> = d.iter().map(|z| u32::from(z.is_finite())).collect();
    let (row_max, row_count) = window_rows(&values, &valid, w, h, r);
    let strips: Vec<(usize, usize)> = (0..w).step_by(STRIP).map(|u0| (u0, (u0 + STRIP).min(w))).collect();
    let columns: Vec<(Vec<f32>, Vec<u32>)> =
        strips.par_iter().map(|&(u0, u1)| window_cols(&row_max, &row_count, w, h, r, u0..u1)).collect();
    let window = ((2 * r + 1) * (2 * r + 1)) as u32;
    let mut out = vec![f32::NAN; d.len()];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(v, row)| {
        for (&(u0, u1), (max, count)) in strips.iter().zip(&columns) {
            let sw = u1 - u0;
            for u in u0..u1 {
                let (m, c) = (max[v * sw + u - u0], count[v * sw + u - u0]);
                if d[v * w + u].is_finite() && 2 * c >= window && m > f32::NEG_INFINITY {
                    row[u] = m;
                }
            }
        }
    });
    out
}

/// [`opened`] of the pixels in `region` of a row-major image `w` wide, NaN elsewhere; equal to [`opened`] at
/// every pixel at least `r` inside the region (the windows of the others are cut at its edge).
pub(crate) fn opened_in(d: &[f32], w: u32, region: PixelBox, r: i64) -> Vec<f32> {
    let (cw, ch) = (region.width() as usize, region.height() as usize);
    let (x0, y0, w) = (region.x0 as usize, region.y0 as usize, w as usize);
    let crop: Vec<f32> =
        (0..ch).flat_map(|v| d[(y0 + v) * w + x0..(y0 + v) * w + x0 + cw].iter().copied()).collect();
    let inner = opened(&crop, cw as u32, ch as u32, r);
    let mut out = vec![f32::NAN; d.len()];
    for (v, row) in inner.chunks(cw.max(1)).enumerate() {
        out[(y0 + v) * w + x0..(y0 + v) * w + x0 + cw].copy_from_slice(row);
    }
    out
}

/// The column pass of [`window_rows`] over the columns `cols` of a row-major `w × h` image, done a strip row
/// at a time so that memory is read in order; the results are the strip's own `h × cols.len()` arrays.
fn window_cols(
    x: &[f32],
    count: &[u32],
    w: usize,
    h: usize,
    r: usize,
    cols: std::ops::Range<usize>,
) -> (Vec<f32>, Vec<u32>) {
    let sw = cols.len();
    let k = 2 * r + 1;
    let len = (h + 2 * r).div_ceil(k) * k;
    let row = |p: usize| -> Option<&[f32]> {
        (p >= r && p < r + h).then(|| &x[(p - r) * w + cols.start..(p - r) * w + cols.end])
    };
    let mut fwd = vec![f32::NEG_INFINITY; len * sw];
    let mut bwd = vec![f32::NEG_INFINITY; len * sw];
    for b in (0..len).step_by(k) {
        for p in b..b + k {
            let (done, rest) = fwd.split_at_mut(p * sw);
            let cur = &mut rest[..sw];
            if let Some(src) = row(p) {
                cur.copy_from_slice(src);
            }
            if p > b {
                let prev = &done[(p - 1) * sw..p * sw];
                cur.iter_mut().zip(prev).for_each(|(c, q)| *c = c.max(*q));
            }
        }
        for p in (b..b + k).rev() {
            let (head, tail) = bwd.split_at_mut((p + 1) * sw);
            let cur = &mut head[p * sw..];
            if let Some(src) = row(p) {
                cur.copy_from_slice(src);
            }
            if p + 1 < b + k {
                let next = &tail[..sw];
                cur.iter_mut().zip(next).for_each(|(c, q)| *c = c.max(*q));
            }
        }
    }
    let mut max = vec![f32::NEG_INFINITY; h * sw];
    for v in 0..h {
        let out = &mut max[v * sw..(v + 1) * sw];
        let (a, b) = (&bwd[v * sw..(v + 1) * sw], &fwd[(v + 2 * r) * sw..(v + 2 * r + 1) * sw]);
        out.iter_mut().zip(a.iter().zip(b)).for_each(|(o, (p, q))| *o = p.max(*q));
    }
    // Column sums of the counts over the window, from running sums down the strip.
    let mut prefix = vec![0u32; (h + 1) * sw];
    for v in 0..h {
        for j in 0..sw {
            prefix[(v + 1) * sw + j] = prefix[v * sw + j] + count[v * w + cols.start + j];
        }
    }
    let mut sum = vec![0u32; h * sw];
    for v in 0..h {
        let (a, b) = (v.saturating_sub(r), (v + r + 1).min(h));
        for j in 0..sw {
            sum[v * sw + j] = prefix[b * sw + j] - prefix[a * sw + j];
        }
    }
    (max, sum)
}

/// For each row of a `w × h` image (rows in parallel): the maximum within `r` of each position and the sum of
/// `count` over the same window. The maxima by doubling (the maximum over 2s positions from two of s, then the
/// window from two overlapping powers of two): ⌈log₂(2r+1)⌉ passes that vectorise, where a running maximum
/// along the row would be one long chain of dependent comparisons.
fn window_rows(x: &[f32], count: &[u32], w: usize, h: usize, r: usize) -> (Vec<f32>, Vec<u32>) {
    debug_assert_eq!(x.len(), w * h);
    let k = 2 * r + 1;
    let mut max = vec![f32::NEG_INFINITY; x.len()];
    let mut sum = vec![0u32; x.len()];
    // Padded line: r on each side.
    let len = w + 2 * r;
    let scratch = || (vec![f32::NEG_INFINITY; len], vec![f32::NEG_INFINITY; len], vec![0u32; w + 1]);
    max.par_chunks_mut(w.max(1)).zip(sum.par_chunks_mut(w.max(1))).enumerate().for_each_init(
        scratch,
        |(cur, next, prefix), (v, (max, sum))| {
            cur.fill(f32::NEG_INFINITY);
            cur[r..r + w].copy_from_slice(&x[v * w..(v + 1) * w]);
            // cur[i] = max of the `span` positions from i.
            let mut span = 1;
            while 2 * span <= k {
                let n = len - span;
                next[..n].iter_mut().zip(cur[..n].iter().zip(&cur[span..])).for_each(|(o, (a, b))| {
                    *o = if a > b { *a } else { *b };
                });
                next[n..].copy_from_slice(&cur[n..]);
                std::mem::swap(cur, next);
                span *= 2;
            }
            // Window of output u in padded coordinates: [u, u + 2r] = [u, u + span) ∪ [u + k − span, u + k).
            max.iter_mut().zip(cur.iter().zip(&cur[k - span..])).for_each(|(o, (a, b))| {
                *o = if a > b { *a } else { *b };
            });
            for u in 0..w {
                prefix[u + 1] = prefix[u] + count[v * w + u];
            }
            for (u, s) in sum.iter_mut().enumerate() {
                let (a, b) = (u.saturating_sub(r), (u + r + 1).min(w));
                *s = prefix[b] - prefix[a];
            }
        },
    );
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
    fn opening_a_region_matches_the_whole_image_inside_it() {
        let (w, h, r) = (23u32, 17u32, 2i64);
        let d: Vec<f32> =
            (0..w * h).map(|i| if i % 11 == 3 { f32::NAN } else { ((i * 37) % 19) as f32 * 0.01 }).collect();
        let whole = opened(&d, w, h, r);
        let region = PixelBox { x0: 3, y0: 2, x1: 19, y1: 14 };
        let part = opened_in(&d, w, region, r);
        for v in 0..h {
            for u in 0..w {
                let i = (v * w + u) as usize;
                let inner =
                    u >= region.x0 + 2 && u + 2 < region.x1 && v >= region.y0 + 2 && v + 2 < region.y1;
                let outside = u < region.x0 || u >= region.x1 || v < region.y0 || v >= region.y1;
                if inner {
                    assert!(part[i] == whole[i] || (part[i].is_nan() && whole[i].is_nan()), "({u}, {v})");
                } else if outside {
                    assert!(part[i].is_nan());
                }
            }
        }
        assert!(part.iter().filter(|x| x.is_finite()).count() > 50);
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
            let (m2, c2) = window_cols(&x, &count, 1, x.len(), r, 0..1);
            assert_eq!((m2, c2), window_rows(&x, &count, x.len(), 1, r));
            // A strip of columns of a wider image gives its own columns' answers.
            let wide: Vec<f32> = x.iter().flat_map(|&v| [0.25, v, -1.0]).collect();
            let wide_count: Vec<u32> = wide.iter().map(|v| u32::from(v.is_finite())).collect();
            let (m3, c3) = window_cols(&wide, &wide_count, 3, x.len(), r, 1..2);
            assert_eq!((m3, c3), window_rows(&x, &count, x.len(), 1, r));
        }
    }
}
