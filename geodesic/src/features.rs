//! Depth geodesics: the depth profile along the straight image line between two pixels, as the network sees it.
//!
//! The line from `a` to `b` is sampled at `bins` equally spaced points, both ends included (the orthographic
//! assumption of the paper: image lines stand for straight lines across the pile). Depth at a sub-pixel point is
//! bilinear over the four surrounding pixels, with the weights of invalid pixels (holes) dropped and the rest
//! renormalised; a sample with no valid pixel around it is filled by linear interpolation between its nearest
//! valid samples along the line (the nearest one at the ends). A profile with fewer than two valid samples is
//! not a feature.

use heapscan_pointcloud::DepthImage;
use serde::{Deserialize, Serialize};

use crate::inference::LANES;
use crate::{Error, Result};

/// How a profile is made to show shape rather than absolute height.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// Depths as measured (m).
    Raw,
    /// Depths relative to the start (seed) pixel's.
    Start,
    /// Depths relative to the straight chord between the two ends: a convex item bulges toward the camera
    /// (negative values), a gap between two items dips away from it (the default).
    #[default]
    Chord,
}

impl Normalisation {
    /// Every normalisation, for ablations.
    pub const ALL: [Normalisation; 3] = [Normalisation::Raw, Normalisation::Start, Normalisation::Chord];

    /// Name as written in model files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Normalisation::Raw => "raw",
            Normalisation::Start => "start",
            Normalisation::Chord => "chord",
        }
    }

    /// The normalisation called `name`.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for an unknown name.
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL.into_iter().find(|n| n.name() == name).ok_or_else(|| Error::InvalidOption {
            option: "normalisation",
            reason: format!("unknown {name:?}; one of raw, start, chord"),
        })
    }
}

/// What a geodesic feature is made of.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FeatureOptions {
    /// Samples along the line, ends included (m in the paper; default 10).
    pub bins: usize,
    /// How the profile is normalised (default [`Normalisation::Chord`]).
    pub normalisation: Normalisation,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        Self { bins: 10, normalisation: Normalisation::Chord }
    }
}

impl FeatureOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for fewer than 3 or more than [`MAX_BINS`] bins.
    pub fn validate(&self) -> Result<()> {
        if !(3..=MAX_BINS).contains(&self.bins) {
            return Err(Error::InvalidOption {
                option: "bins",
                reason: format!("{} is outside 3..={MAX_BINS}", self.bins),
            });
        }
        Ok(())
    }
}

/// The most bins a profile may have.
pub const MAX_BINS: usize = 256;

/// `x.floor()` as an integer without a libm call (`floorf` needs SSE4.1 to be inlined on baseline x86-64).
fn floor_i64(x: f32) -> i64 {
    let t = x as i64;
    if (t as f32) > x { t - 1 } else { t }
}

/// Depth at a sub-pixel position: bilinear over the valid pixels among the four around it.
#[inline]
pub fn depth_at(depth: &DepthImage, u: f32, v: f32) -> Option<f32> {
    let (w, h) = (depth.width() as i64, depth.height() as i64);
    let (u0, v0) = (floor_i64(u), floor_i64(v));
    let (fu, fv) = (u - u0 as f32, v - v0 as f32);
    // Inside the image with all four valid (nearly every sample): the plain bilinear blend.
    if u0 >= 0 && v0 >= 0 && u0 + 1 < w && v0 + 1 < h {
        let d = depth.as_slice();
        let i = (v0 * w + u0) as usize;
        let (a, b, c, e) = (d[i], d[i + 1], d[i + w as usize], d[i + w as usize + 1]);
        if a.is_finite() && b.is_finite() && c.is_finite() && e.is_finite() {
            return Some((a * (1.0 - fu) + b * fu) * (1.0 - fv) + (c * (1.0 - fu) + e * fu) * fv);
        }
    }
    let mut sum = 0.0f32;
    let mut weight = 0.0f32;
    for (du, dv, wgt) in
        [(0, 0, (1.0 - fu) * (1.0 - fv)), (1, 0, fu * (1.0 - fv)), (0, 1, (1.0 - fu) * fv), (1, 1, fu * fv)]
    {
        let (x, y) = (u0 + du, v0 + dv);
        if wgt <= 0.0 || x < 0 || y < 0 || x >= w || y >= h {
            continue;
        }
        if let Some(d) = depth.get(x as u32, y as u32) {
            sum += wgt * d;
            weight += wgt;
        }
    }
    (weight > 1e-6).then(|| sum / weight)
}

/// The normalised profile from pixel `a` to pixel `b` into `out` (`bins` values); `false` when the line has
/// fewer than two valid samples.
pub fn profile_into(
    depth: &DepthImage,
    a: [f32; 2],
    b: [f32; 2],
    options: &FeatureOptions,
    out: &mut [f32],
) -> bool {
    profile_from(depth, a, depth_at(depth, a[0], a[1]), b, options, out)
}

/// [`profile_into`] with the depth at `a` given (`a_depth`, as [`depth_at`] gives it): the geodesics of a
/// round all start at its centre.
pub(crate) fn profile_from(
    depth: &DepthImage,
    a: [f32; 2],
    a_depth: Option<f32>,
    b: [f32; 2],
    options: &FeatureOptions,
    out: &mut [f32],
) -> bool {
    let m = options.bins;
    debug_assert_eq!(out.len(), m);
    let mut valid = 0;
    let step = 1.0 / (m - 1) as f32;
    for (i, o) in out.iter_mut().enumerate() {
        let t = i as f32 * step;
        let d = if i == 0 {
            a_depth
        } else {
            depth_at(depth, a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
        };
        match d {
            Some(d) => {
                *o = d;
                valid += 1;
            }
            None => *o = f32::NAN,
        }
    }
    finish_profile(out, valid, options)
}

/// Fills the gaps of raw samples (NaN where invalid; `valid` of them are not) and normalises them; `false`
/// when fewer than two are valid.
fn finish_profile(out: &mut [f32], valid: usize, options: &FeatureOptions) -> bool {
    let m = out.len();
    let step = 1.0 / (m - 1) as f32;
    if valid < 2 {
        return false;
    }
    if valid < m {
        fill_gaps(out);
    }
    match options.normalisation {
        Normalisation::Raw => {}
        Normalisation::Start => {
            let d0 = out[0];
            out.iter_mut().for_each(|d| *d -= d0);
        }
        Normalisation::Chord => {
            let (d0, d1) = (out[0], out[m - 1]);
            for (i, d) in out.iter_mut().enumerate() {
                *d -= d0 + i as f32 * step * (d1 - d0);
            }
        }
    }
    true
}

/// The profiles from `a` (its depth `a_depth`, as [`depth_at`] gives it) to the first `count` of `ends`, one
/// per lane, into `out[j][lane]` (`bins` rows); per lane whether it is a feature. The same values as
/// [`profile_into`] for each, bit for bit: on AVX2 the sample positions, fractions and bilinear blends of the
/// eight lanes are computed together (the pixel reads stay one by one), and a sample without four valid
/// pixels around it takes [`depth_at`]'s path.
pub(crate) fn profiles_lanes(
    depth: &DepthImage,
    a: [f32; 2],
    a_depth: Option<f32>,
    ends: &[[f32; 2]; LANES],
    count: usize,
    options: &FeatureOptions,
    out: &mut [[f32; LANES]],
) -> [bool; LANES] {
    let m = options.bins;
    debug_assert_eq!(out.len(), m);
    let count = count.min(LANES);
    let mut ok = [false; LANES];
    // On the stack for every model `validate` accepts.
    let (mut stack, mut heap) = ([0.0f32; MAX_BINS], Vec::new());
    let buf: &mut [f32] = if m <= MAX_BINS {
        &mut stack[..m]
    } else {
        heap.resize(m, 0.0);
        &mut heap
    };
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        pulp::Simd::vectorize(simd, SampleLanes { simd, depth, a, ends, out });
        for (lane, ok) in ok.iter_mut().enumerate().take(count) {
            let mut valid = 0;
            for (j, b) in buf.iter_mut().enumerate() {
                *b = if j == 0 { a_depth.unwrap_or(f32::NAN) } else { out[j][lane] };
                valid += usize::from(b.is_finite());
            }
            *ok = finish_profile(buf, valid, options);
            for (row, &b) in out.iter_mut().zip(buf.iter()) {
                row[lane] = b;
            }
        }
        return ok;
    }
    for (lane, ok) in ok.iter_mut().enumerate().take(count) {
        *ok = profile_from(depth, a, a_depth, ends[lane], options, buf);
        for (row, &b) in out.iter_mut().zip(buf.iter()) {
            row[lane] = b;
        }
    }
    ok
}

/// The raw samples 1.. of [`profiles_lanes`] (NaN where invalid), eight lanes at a time on AVX2.
#[cfg(target_arch = "x86_64")]
struct SampleLanes<'a> {
    simd: pulp::x86::V3,
    depth: &'a DepthImage,
    a: [f32; 2],
    ends: &'a [[f32; 2]; LANES],
    out: &'a mut [[f32; LANES]],
}

#[cfg(target_arch = "x86_64")]
impl pulp::WithSimd for SampleLanes<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        use pulp::{Simd, cast, f32x8};
        let s = self.simd;
        let (w, h) = (self.depth.width() as i64, self.depth.height() as i64);
        let d = self.depth.as_slice();
        let m = self.out.len();
        let step = 1.0 / (m - 1) as f32;
        let eu: f32x8 = cast(self.ends.map(|e| e[0]));
        let ev: f32x8 = cast(self.ends.map(|e| e[1]));
        let (au, av) = (s.splat_f32s(self.a[0]), s.splat_f32s(self.a[1]));
        let (du, dv) = (s.sub_f32s(eu, au), s.sub_f32s(ev, av));
        let one = s.splat_f32s(1.0);
        let infinity = s.splat_f32s(f32::INFINITY);
        for (j, row) in self.out.iter_mut().enumerate().skip(1) {
            let t = s.splat_f32s(j as f32 * step);
            let u = s.add_f32s(au, s.mul_f32s(t, du));
            let v = s.add_f32s(av, s.mul_f32s(t, dv));
            let (us, vs): ([f32; LANES], [f32; LANES]) = (cast(u), cast(v));
            // floor as `floor_i64` gives it (exact); a lane past i32's range converts to i32::MIN and takes
            // the slow path below.
            let (uf, vf) = (s.floor_f32x8(u), s.floor_f32x8(v));
            let (fu, fv) = (s.sub_f32s(u, uf), s.sub_f32s(v, vf));
            let u0: [i32; LANES] = cast(s.convert_f32x8_to_i32x8(uf));
            let v0: [i32; LANES] = cast(s.convert_f32x8_to_i32x8(vf));
            let (u0, v0) = (u0.map(i64::from), v0.map(i64::from));
            // The four pixels around each sample, NaN where they leave the image (the slow path then decides).
            let mut corners = [[f32::NAN; LANES]; 4];
            for l in 0..LANES {
                if u0[l] >= 0 && v0[l] >= 0 && u0[l] + 1 < w && v0[l] + 1 < h {
                    let i = (v0[l] * w + u0[l]) as usize;
                    let wu = w as usize;
                    corners[0][l] = d[i];
                    corners[1][l] = d[i + 1];
                    corners[2][l] = d[i + wu];
                    corners[3][l] = d[i + wu + 1];
                }
            }
            let [ca, cb, cc, ce]: [f32x8; 4] = corners.map(cast);
            let finite = |x: f32x8| s.less_than_f32s(s.abs_f32s(x), infinity);
            let all = s.and_m32s(s.and_m32s(finite(ca), finite(cb)), s.and_m32s(finite(cc), finite(ce)));
            let (gu, gv) = (s.sub_f32s(one, fu), s.sub_f32s(one, fv));
            let top = s.add_f32s(s.mul_f32s(ca, gu), s.mul_f32s(cb, fu));
            let bottom = s.add_f32s(s.mul_f32s(cc, gu), s.mul_f32s(ce, fu));
            let blend: [f32; LANES] = cast(s.add_f32s(s.mul_f32s(top, gv), s.mul_f32s(bottom, fv)));
            let all: [u32; LANES] = cast(all);
            for l in 0..LANES {
                row[l] = if all[l] != 0 {
                    blend[l]
                } else {
                    depth_at(self.depth, us[l], vs[l]).unwrap_or(f32::NAN)
                };
            }
        }
    }
}

/// Replaces NaN samples by linear interpolation between the nearest valid ones (the nearest at the ends).
fn fill_gaps(p: &mut [f32]) {
    let valid: Vec<usize> = (0..p.len()).filter(|&i| p[i].is_finite()).collect();
    let (Some(&first), Some(&last)) = (valid.first(), valid.last()) else { return };
    for i in 0..first {
        p[i] = p[first];
    }
    for i in last + 1..p.len() {
        p[i] = p[last];
    }
    for w in valid.windows(2) {
        let (a, b) = (w[0], w[1]);
        for i in a + 1..b {
            let t = (i - a) as f32 / (b - a) as f32;
            p[i] = p[a] + t * (p[b] - p[a]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: u32, h: u32) -> DepthImage {
        // depth = 1 + 0.01 u: a plane tilted along u.
        let d = (0..h).flat_map(|_| (0..w).map(|u| 1.0 + 0.01 * u as f32)).collect();
        DepthImage::from_metres(w, h, d).expect("depth")
    }

    #[test]
    fn integer_floor_matches_the_float_floor() {
        for x in [-2.5f32, -2.0, -0.25, -0.0, 0.0, 0.75, 1.0, 3.999, 639.5, -1e-7] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }

    #[test]
    fn bilinear_depth_is_exact_on_a_plane_and_skips_holes() {
        let mut d = ramp(8, 4).as_slice().to_vec();
        assert!((depth_at(&ramp(8, 4), 2.25, 1.5).expect("valid") - 1.0225).abs() < 1e-6);
        d[8 + 3] = f32::NAN; // (3, 1)
        let holed = DepthImage::from_metres(8, 4, d).expect("depth");
        // Between u = 2 and 3 at v = 1 only: the hole's weight is dropped.
        assert!((depth_at(&holed, 2.5, 1.0).expect("valid") - 1.02).abs() < 1e-6);
        assert!(depth_at(&holed, 3.0, 1.0).is_none());
    }

    #[test]
    fn a_plane_has_a_flat_chord_profile_and_a_linear_start_profile() {
        let depth = ramp(32, 8);
        let mut out = vec![0.0; 5];
        let chord = FeatureOptions { bins: 5, normalisation: Normalisation::Chord };
        assert!(profile_into(&depth, [2.0, 3.0], [22.0, 3.0], &chord, &mut out));
        assert!(out.iter().all(|v| v.abs() < 1e-6), "{out:?}");
        let start = FeatureOptions { bins: 5, normalisation: Normalisation::Start };
        assert!(profile_into(&depth, [2.0, 3.0], [22.0, 3.0], &start, &mut out));
        for (i, v) in out.iter().enumerate() {
            assert!((v - 0.05 * i as f32).abs() < 1e-5, "{out:?}");
        }
    }

    #[test]
    fn gaps_are_filled_along_the_line() {
        let mut p = [f32::NAN, 1.0, f32::NAN, f32::NAN, 4.0, f32::NAN];
        fill_gaps(&mut p);
        assert_eq!(p, [1.0, 1.0, 2.0, 3.0, 4.0, 4.0]);
    }

    #[test]
    fn lane_profiles_equal_single_ones_bit_for_bit() {
        // A bumpy surface with holes, so that samples take both the four-pixel path and the hole path.
        let (w, h) = (40u32, 30u32);
        let d: Vec<f32> = (0..w * h)
            .map(|i| {
                let (u, v) = ((i % w) as f32, (i / w) as f32);
                if i % 13 == 0 || (u > 20.0 && u < 23.0) {
                    f32::NAN
                } else {
                    1.0 + 0.01 * (0.3 * u).sin() * v
                }
            })
            .collect();
        let depth = DepthImage::from_metres(w, h, d).expect("depth");
        let a = [17.3, 12.6];
        let ends: [[f32; 2]; LANES] = [
            [0.0, 0.0],
            [39.0, 29.0],
            [25.5, 3.25],
            [21.7, 14.1],
            [5.0, 28.9],
            [17.3, 12.6],
            [30.2, 20.0],
            [38.9, 0.1],
        ];
        for normalisation in Normalisation::ALL {
            let options = FeatureOptions { bins: 10, normalisation };
            for count in [LANES, 5] {
                let mut out = vec![[0.0f32; LANES]; 10];
                let ok =
                    profiles_lanes(&depth, a, depth_at(&depth, a[0], a[1]), &ends, count, &options, &mut out);
                for lane in 0..count {
                    let mut one = vec![0.0f32; 10];
                    assert_eq!(
                        ok[lane],
                        profile_into(&depth, a, ends[lane], &options, &mut one),
                        "lane {lane}"
                    );
                    if ok[lane] {
                        let col: Vec<u32> = out.iter().map(|r| r[lane].to_bits()).collect();
                        assert_eq!(col, one.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), "lane {lane}");
                    }
                }
                assert!(ok[count..].iter().all(|&o| !o));
            }
        }
    }
}
