//! One round of a seed's classification: endpoints drawn around a centre into angular sectors, each sector's
//! geodesics classified nearest first until its first outside endpoint, and the robust cut.

use std::f32::consts::TAU;

use heapscan_pointcloud::DepthImage;
use rand::Rng;
use rand::rngs::StdRng;
use rayon::prelude::*;

use super::{EndpointSampler, SegmentOptions};
use crate::Result;
use crate::features::{depth_at, profiles_lanes};
use crate::inference::{LANES, LaneBlock, Scratch};
use crate::model::GeodesicNet;

/// Classifies the geodesics from `centre` to endpoints around it; returns them with their probabilities, the
/// inside ones kept by the robust cut, and those ones' mean probability.
///
/// The robust cut keeps, in each sector, the inside endpoints nearer than the sector's nearest outside one; so
/// each sector's endpoints are classified nearest first, [`LANES`] at a time, and the sector stops at the
/// first block with an outside endpoint: the endpoints beyond it could not be kept nor move the cut, and are
/// not classified (on a typical item most of the pick disc lies beyond its outline). Sectors run in parallel;
/// a geodesic's probability does not depend on the lanes beside it, so the answers are those of classifying
/// every endpoint, on any number of threads.
#[allow(clippy::too_many_arguments)]
pub(super) fn classify_around(
    net: &GeodesicNet,
    depth: &DepthImage,
    centre: [f32; 2],
    r: f32,
    w: u32,
    h: u32,
    options: &SegmentOptions,
    rng: &mut StdRng,
) -> Result<Round> {
    let by_sector = draw_endpoints(&options.sampler, options.sectors, rng);
    let in_image =
        |p: &[f32; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (w - 1) as f32 && p[1] <= (h - 1) as f32;
    let centre_depth = depth_at(depth, centre[0], centre[1]);
    let sectors: Vec<Vec<Classified>> = by_sector
        .into_par_iter()
        .enumerate()
        .map_init(
            || SectorWork::new(net.config.features.bins),
            |work, (sector, draws)| {
                let mut draws = Nearest::new(&draws).map(|(area, turn)| {
                    let dist = r * area.sqrt();
                    let (sin, cos) = (turn * TAU).sin_cos();
                    ([centre[0] + dist * cos, centre[1] + dist * sin], dist)
                });
                let mut out: Vec<Classified> = Vec::new();
                loop {
                    // The next endpoints in the image, one per lane; those whose line has too few valid
                    // samples are left out of the block's answers.
                    let mut ends = [centre; LANES];
                    let mut dists = [0.0f32; LANES];
                    let mut filled = 0;
                    for (e, dist) in draws.by_ref() {
                        if in_image(&e) {
                            (ends[filled], dists[filled]) = (e, dist);
                            filled += 1;
                            if filled == LANES {
                                break;
                            }
                        }
                    }
                    if filled == 0 {
                        return Ok(out);
                    }
                    let features = &net.config.features;
                    let ok =
                        profiles_lanes(depth, centre, centre_depth, &ends, filled, features, &mut work.block);
                    if !ok.contains(&true) {
                        continue;
                    }
                    let probs = net.inside_probability_lanes(&work.block, &mut work.scratch)?;
                    let mut outside = false;
                    for lane in (0..filled).filter(|&l| ok[l]) {
                        outside |= probs[lane] < options.threshold;
                        out.push((ends[lane], probs[lane], (sector, dists[lane])));
                    }
                    if outside {
                        return Ok(out);
                    }
                }
            },
        )
        .collect::<Result<_>>()?;
    let all: Vec<Classified> = sectors.into_iter().flatten().collect();
    let (kept, score) = robust_inside(&all, options);
    Ok(Round {
        inside: kept.iter().map(|k| k.0).collect(),
        inside_polar: kept.iter().map(|k| k.2).collect(),
        classified: all.into_iter().map(|(e, prob, _)| (e, prob)).collect(),
        score,
    })
}

/// Buckets of [`Nearest`], by share of the pick disc's area.
const NEAREST_BUCKETS: usize = 16;

/// A sector's draws nearest first, sorted a bucket at a time as they are reached: bucketed by their share of
/// the pick disc's area (so about equal counts for random endpoints), and a sector usually stops in an early
/// bucket, so most of them are never sorted.
struct Nearest {
    /// The draws (area share, turn), bucket after bucket.
    draws: Vec<(f32, f32)>,
    /// Where each bucket starts in `draws`, and the end.
    starts: [usize; NEAREST_BUCKETS + 1],
    /// The next draw and the next bucket to sort.
    next: usize,
    bucket: usize,
}

impl Nearest {
    fn new(draws: &[(f32, f32)]) -> Self {
        let bucket_of = |area: f32| ((area * NEAREST_BUCKETS as f32) as usize).min(NEAREST_BUCKETS - 1);
        let mut starts = [0usize; NEAREST_BUCKETS + 1];
        for &(area, _) in draws {
            starts[bucket_of(area) + 1] += 1;
        }
        for b in 0..NEAREST_BUCKETS {
            starts[b + 1] += starts[b];
        }
        let mut fill = starts;
        let mut sorted = vec![(0.0f32, 0.0f32); draws.len()];
        for &draw in draws {
            let b = bucket_of(draw.0);
            sorted[fill[b]] = draw;
            fill[b] += 1;
        }
        Self { draws: sorted, starts, next: 0, bucket: 0 }
    }
}

impl Iterator for Nearest {
    type Item = (f32, f32);

    fn next(&mut self) -> Option<(f32, f32)> {
        while self.bucket < NEAREST_BUCKETS && self.next == self.starts[self.bucket] {
            // Entering a bucket: sort it (area shares are in [0, 1]: their bits sort as they do).
            let (a, b) = (self.starts[self.bucket], self.starts[self.bucket + 1]);
            self.draws[a..b].sort_unstable_by_key(|d| d.0.to_bits());
            self.bucket += 1;
        }
        let d = self.draws.get(self.next).copied();
        self.next += 1;
        d
    }
}

/// A thread's buffers for classifying sectors.
struct SectorWork {
    /// The profiles of a block, by feature.
    block: LaneBlock,
    /// The forward pass's activations.
    scratch: Scratch,
}

impl SectorWork {
    fn new(bins: usize) -> Self {
        Self { block: vec![[0.0; LANES]; bins], scratch: Scratch::default() }
    }
}

/// An endpoint, its inside probability, and its sector and distance about the round's centre.
type Classified = ([f32; 2], f32, (usize, f32));

/// One round of classification around a centre.
pub(super) struct Round {
    /// Endpoints classified, with their inside probabilities.
    pub(super) classified: Vec<([f32; 2], f32)>,
    /// The inside endpoints the robust cut keeps.
    pub(super) inside: Vec<[f32; 2]>,
    /// Their sectors and distances about the round's centre.
    pub(super) inside_polar: Vec<(usize, f32)>,
    /// Their mean probability.
    pub(super) score: f32,
}

/// The endpoints of a round about its centre, per angular sector (of `sectors` equal ones, counter-clockwise
/// in image coordinates from the +u axis, as [`crate::star::polar`]): each as its share of the pick disc's
/// area (its distance is `r · √share`) and its direction in turns (of 2π, in [0, 1)).
fn draw_endpoints(sampler: &EndpointSampler, sectors: usize, rng: &mut StdRng) -> Vec<Vec<(f32, f32)>> {
    let total = match *sampler {
        EndpointSampler::Random { count } => count,
        EndpointSampler::Systematic { radii, step_deg } => {
            radii * (360.0 / step_deg).round().max(1.0) as usize
        }
    };
    let mut out: Vec<Vec<(f32, f32)>> =
        (0..sectors).map(|_| Vec::with_capacity(total / sectors * 5 / 4 + 8)).collect();
    let sector_of = |turn: f32| ((turn * sectors as f32) as usize).min(sectors - 1);
    match *sampler {
        EndpointSampler::Random { count } => {
            for _ in 0..count {
                let area = rng.random::<f32>();
                let turn = rng.random::<f32>();
                out[sector_of(turn)].push((area, turn));
            }
        }
        EndpointSampler::Systematic { radii, step_deg } => {
            let angles = (360.0 / step_deg).round().max(1.0) as usize;
            for k in 0..angles {
                let turn = (k as f32 * step_deg / 360.0).rem_euclid(1.0);
                for j in 1..=radii {
                    out[sector_of(turn)].push(((j as f32 / radii as f32).powi(2), turn));
                }
            }
        }
    }
    out
}

/// The inside endpoints (with their sector and distance about the round's centre), cut per angular sector at
/// the nearest outside endpoint, and their mean probability.
fn robust_inside(classified: &[Classified], options: &SegmentOptions) -> (Vec<Classified>, f32) {
    let mut nearest_out = vec![f32::INFINITY; options.sectors];
    for &(_, prob, (s, d)) in classified {
        if prob < options.threshold {
            nearest_out[s] = nearest_out[s].min(d);
        }
    }
    let kept: Vec<_> = classified
        .iter()
        .filter(|&&(_, prob, (s, d))| prob >= options.threshold && d < nearest_out[s])
        .copied()
        .collect();
    let score = if kept.is_empty() { 0.0 } else { kept.iter().map(|k| k.1).sum::<f32>() / kept.len() as f32 };
    (kept, score)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::profile_into;
    use crate::star::polar;
    use rand::SeedableRng;

    #[test]
    fn nearest_gives_every_draw_once_in_distance_order() {
        let mut rng = StdRng::seed_from_u64(9);
        let draws: Vec<(f32, f32)> = (0..300).map(|_| (rng.random::<f32>(), rng.random::<f32>())).collect();
        let out: Vec<(f32, f32)> = Nearest::new(&draws).collect();
        assert!(out.windows(2).all(|p| p[0].0 <= p[1].0));
        let bits = |v: &[(f32, f32)]| {
            let mut b: Vec<(u32, u32)> = v.iter().map(|d| (d.0.to_bits(), d.1.to_bits())).collect();
            b.sort_unstable();
            b
        };
        assert_eq!(bits(&out), bits(&draws));
        assert_eq!(Nearest::new(&[]).next(), None);
    }

    #[test]
    fn the_robust_hull_stops_at_the_first_outside_endpoint() {
        let c = [50.0, 50.0];
        let along = |r: f32, p: f32| {
            let e = [50.0 + r, 50.0];
            (e, p, polar(c, e, 36).unwrap())
        };
        let classified = [along(5.0, 0.9), along(10.0, 0.2), along(15.0, 0.9)];
        let (kept, score) = robust_inside(&classified, &SegmentOptions::fast());
        assert_eq!(kept.iter().map(|k| k.0).collect::<Vec<_>>(), vec![[55.0, 50.0]]);
        assert!((score - 0.9).abs() < 1e-6);
    }

    #[test]
    fn systematic_endpoints_are_beta_times_angles_in_their_sectors() {
        let mut rng = StdRng::seed_from_u64(0);
        let by_sector =
            draw_endpoints(&EndpointSampler::Systematic { radii: 15, step_deg: 2.0 }, 36, &mut rng);
        assert_eq!(by_sector.iter().map(Vec::len).sum::<usize>(), 15 * 180);
        for (s, draws) in by_sector.iter().enumerate() {
            for &(area, turn) in draws {
                let dist = 20.0 * area.sqrt();
                let (sin, cos) = (turn * TAU).sin_cos();
                let e = [100.0 + dist * cos, 100.0 + dist * sin];
                let (sector, d) = polar([100.0, 100.0], e, 36).unwrap();
                // A direction on a sector's edge may round into its neighbour.
                assert!(sector == s || (sector + 1) % 36 == s || (s + 1) % 36 == sector, "{s} {sector}");
                assert!((d - dist).abs() < 1e-4);
            }
        }
    }

    /// A random network (any classifier will do) and a depth image of a few domes on a plane.
    fn random_net_and_domes() -> (GeodesicNet, DepthImage) {
        let net = crate::model::tests::random_net(
            &mut StdRng::seed_from_u64(3),
            1.0,
            -0.2..0.4,
            vec![0.0; 10],
            vec![0.005; 10],
        );
        let (w, h) = (120u32, 90u32);
        let domes = [(40.0f32, 40.0f32, 18.0f32), (80.0, 50.0, 14.0), (60.0, 70.0, 10.0)];
        let depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let (u, v) = ((i % w) as f32, (i / w) as f32);
                let bulge = domes
                    .iter()
                    .map(|&(cu, cv, r)| {
                        let q = 1.0 - ((u - cu).powi(2) + (v - cv).powi(2)) / (r * r);
                        0.03 * q.max(0.0).sqrt()
                    })
                    .fold(0.0, f32::max);
                if i % 97 == 0 { f32::NAN } else { 1.0 - bulge }
            })
            .collect();
        (net, DepthImage::from_metres(w, h, depth).unwrap())
    }

    #[test]
    fn stopping_each_sector_at_its_first_outside_block_keeps_what_classifying_everything_keeps() {
        let (net, depth) = random_net_and_domes();
        for (centre, sampler) in [
            ([40.0, 40.0], EndpointSampler::Random { count: 3000 }),
            ([81.5, 49.0], EndpointSampler::Random { count: 1000 }),
            ([60.0, 70.0], EndpointSampler::Systematic { radii: 15, step_deg: 2.0 }),
        ] {
            let options = SegmentOptions { sampler, ..SegmentOptions::default() };
            let r = 30.0;
            let round =
                classify_around(&net, &depth, centre, r, 120, 90, &options, &mut StdRng::seed_from_u64(5))
                    .unwrap();
            // Every endpoint of the same draw classified, then cut.
            let mut all: Vec<Classified> = Vec::new();
            let draws = draw_endpoints(&sampler, options.sectors, &mut StdRng::seed_from_u64(5));
            for (sector, draws) in draws.into_iter().enumerate() {
                for (area, turn) in draws {
                    let dist = r * area.sqrt();
                    let (sin, cos) = (turn * TAU).sin_cos();
                    let e = [centre[0] + dist * cos, centre[1] + dist * sin];
                    let mut buf = vec![0.0; 10];
                    if e[0] >= 0.0
                        && e[1] >= 0.0
                        && e[0] <= 119.0
                        && e[1] <= 89.0
                        && profile_into(&depth, centre, e, &net.config.features, &mut buf)
                    {
                        let p = net.inside_probability(&buf).unwrap()[0];
                        all.push((e, p, (sector, dist)));
                    }
                }
            }
            let (kept, score) = robust_inside(&all, &options);
            let sorted = |mut v: Vec<[f32; 2]>| {
                v.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
                v
            };
            assert!(!kept.is_empty() && kept.len() < all.len(), "{} of {}", kept.len(), all.len());
            assert_eq!(sorted(round.inside.clone()), sorted(kept.iter().map(|k| k.0).collect()));
            assert!((round.score - score).abs() < 1e-5, "{} {score}", round.score);
            // Fewer geodesics than endpoints were classified.
            assert!(round.classified.len() < all.len(), "{} of {}", round.classified.len(), all.len());
        }
    }
}
