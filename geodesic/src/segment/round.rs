//! One round of a seed's classification: endpoints drawn around a centre into angular sectors, each sector's
//! geodesics classified nearest first until its first outside endpoint, and the robust cut.

use std::f32::consts::TAU;

use heapscan_pointcloud::DepthImage;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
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
    endpoints: &mut EndpointStream,
) -> Result<Round> {
    endpoints.advance();
    let EndpointStream { sampler, sectors, rng, current, next, .. } = endpoints;
    // Each sector's answers go to its own part of one buffer (as many places as it has endpoints), so that
    // the parallel part allocates nothing.
    let mut answers = vec![Classified::default(); current.pairs.len()];
    let mut parts: Vec<&mut [Classified]> = Vec::with_capacity(*sectors);
    let mut rest = &mut answers[..];
    for s in 0..*sectors {
        let (part, after) = rest.split_at_mut(current.starts[s + 1] - current.starts[s]);
        parts.push(part);
        rest = after;
    }
    // The next round's endpoints are drawn while this round's are classified (they do not depend on them).
    let (counts, ()) = rayon::join(
        || classify_sectors(net, depth, centre, r, w, h, options, current, parts),
        || draw_endpoints(sampler, *sectors, rng, next),
    );
    endpoints.drawn_ahead = true;
    let counts = counts?;
    let all: Vec<Classified> = (0..endpoints.sectors)
        .flat_map(|s| &answers[endpoints.current.starts[s]..endpoints.current.starts[s] + counts[s]])
        .copied()
        .collect();
    let (kept, score) = robust_inside(&all, options);
    Ok(Round {
        inside: kept.iter().map(|k| k.0).collect(),
        inside_polar: kept.iter().map(|k| k.2).collect(),
        classified: all.into_iter().map(|(e, prob, _)| (e, prob)).collect(),
        score,
    })
}

/// The endpoints of the rounds, one draw after another from a seeded stream; each round's drawn ahead
/// (during the round before), so the rounds get the draws they would get drawn one at a time.
pub(super) struct EndpointStream {
    sampler: EndpointSampler,
    sectors: usize,
    rng: StdRng,
    /// This round's endpoints and the next round's when `drawn_ahead` (two buffers, swapped).
    current: Draws,
    next: Draws,
    drawn_ahead: bool,
}

/// One round's endpoints by sector: sector `s`'s are `pairs[starts[s]..starts[s + 1]]`, in the order drawn,
/// each as (share of the pick disc's area, direction in turns).
#[derive(Default)]
struct Draws {
    pairs: Vec<(f32, f32)>,
    starts: Vec<usize>,
    /// The pairs in the order drawn, before they are grouped.
    drawn: Vec<(f32, f32)>,
}

impl Draws {
    /// Sector `s`'s endpoints.
    fn sector(&self, s: usize) -> &[(f32, f32)] {
        &self.pairs[self.starts[s]..self.starts[s + 1]]
    }
}

impl EndpointStream {
    /// The stream of `options.sampler`'s draws from `options.seed`.
    pub(super) fn new(options: &SegmentOptions) -> Self {
        Self {
            sampler: options.sampler,
            sectors: options.sectors,
            rng: StdRng::seed_from_u64(options.seed),
            current: Draws::default(),
            next: Draws::default(),
            drawn_ahead: false,
        }
    }

    /// Makes the next round's endpoints `current`.
    fn advance(&mut self) {
        if self.drawn_ahead {
            std::mem::swap(&mut self.current, &mut self.next);
            self.drawn_ahead = false;
        } else {
            draw_endpoints(&self.sampler, self.sectors, &mut self.rng, &mut self.current);
        }
    }
}

/// Each sector's endpoints classified nearest first until its first outside block (see [`classify_around`]).
#[allow(clippy::too_many_arguments)]
fn classify_sectors(
    net: &GeodesicNet,
    depth: &DepthImage,
    centre: [f32; 2],
    r: f32,
    w: u32,
    h: u32,
    options: &SegmentOptions,
    draws: &Draws,
    parts: Vec<&mut [Classified]>,
) -> Result<Vec<usize>> {
    let in_image =
        |p: &[f32; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (w - 1) as f32 && p[1] <= (h - 1) as f32;
    let centre_depth = depth_at(depth, centre[0], centre[1]);
    let bins = net.config.features.bins;
    parts
        .into_par_iter()
        .enumerate()
        .map(|(sector, out)| {
            SECTOR_WORK.with_borrow_mut(|work| {
                let SectorWork { block, scratch, nearest } = work;
                block.resize(bins, [0.0; LANES]);
                let mut draws = Nearest::new(draws.sector(sector), nearest).map(|(area, turn)| {
                    let dist = r * area.sqrt();
                    let (sin, cos) = (turn * TAU).sin_cos();
                    ([centre[0] + dist * cos, centre[1] + dist * sin], dist)
                });
                let mut written = 0;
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
                        return Ok(written);
                    }
                    let features = &net.config.features;
                    let ok = profiles_lanes(depth, centre, centre_depth, &ends, filled, features, block);
                    if !ok.contains(&true) {
                        continue;
                    }
                    let probs = net.inside_probability_lanes(block, scratch)?;
                    let mut outside = false;
                    for lane in (0..filled).filter(|&l| ok[l]) {
                        outside |= probs[lane] < options.threshold;
                        // At most one answer per endpoint of the sector: there is room.
                        out[written] = (ends[lane], probs[lane], (sector, dists[lane]));
                        written += 1;
                    }
                    if outside {
                        return Ok(written);
                    }
                }
            })
        })
        .collect()
}

thread_local! {
    /// Each thread's buffers for classifying sectors, kept from round to round.
    static SECTOR_WORK: std::cell::RefCell<SectorWork> = std::cell::RefCell::new(SectorWork::default());
}

/// Buckets of [`Nearest`], by share of the pick disc's area.
const NEAREST_BUCKETS: usize = 16;

/// A sector's draws nearest first, sorted a bucket at a time as they are reached: bucketed by their share of
/// the pick disc's area (so about equal counts for random endpoints), and a sector usually stops in an early
/// bucket, so most of them are never sorted.
struct Nearest<'a> {
    /// The draws (area share, turn), bucket after bucket.
    draws: &'a mut [(f32, f32)],
    /// Where each bucket starts in `draws`, and the end.
    starts: [usize; NEAREST_BUCKETS + 1],
    /// The next draw and the next bucket to sort.
    next: usize,
    bucket: usize,
}

impl<'a> Nearest<'a> {
    /// `draws` nearest first, bucketed into `buffer`.
    fn new(draws: &[(f32, f32)], buffer: &'a mut Vec<(f32, f32)>) -> Self {
        let bucket_of = |area: f32| ((area * NEAREST_BUCKETS as f32) as usize).min(NEAREST_BUCKETS - 1);
        let mut starts = [0usize; NEAREST_BUCKETS + 1];
        for &(area, _) in draws {
            starts[bucket_of(area) + 1] += 1;
        }
        for b in 0..NEAREST_BUCKETS {
            starts[b + 1] += starts[b];
        }
        let mut fill = starts;
        buffer.clear();
        buffer.resize(draws.len(), (0.0, 0.0));
        for &draw in draws {
            let b = bucket_of(draw.0);
            buffer[fill[b]] = draw;
            fill[b] += 1;
        }
        Self { draws: buffer, starts, next: 0, bucket: 0 }
    }
}

impl Iterator for Nearest<'_> {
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
#[derive(Default)]
struct SectorWork {
    /// The profiles of a block, by feature.
    block: LaneBlock,
    /// The forward pass's activations.
    scratch: Scratch,
    /// A sector's draws, bucketed by [`Nearest`].
    nearest: Vec<(f32, f32)>,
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

/// Draws a round's endpoints about its centre into `out`, by angular sector (of `sectors` equal ones,
/// counter-clockwise in image coordinates from the +u axis, as [`crate::star::polar`]): each as its share of
/// the pick disc's area (its distance is `r · √share`) and its direction in turns (of 2π, in [0, 1)).
fn draw_endpoints(sampler: &EndpointSampler, sectors: usize, rng: &mut StdRng, out: &mut Draws) {
    let Draws { pairs, starts, drawn } = out;
    drawn.clear();
    match *sampler {
        EndpointSampler::Random { count } => {
            drawn.extend((0..count).map(|_| {
                let area = rng.random::<f32>();
                (area, rng.random::<f32>())
            }));
        }
        EndpointSampler::Systematic { radii, step_deg } => {
            let angles = (360.0 / step_deg).round().max(1.0) as usize;
            for k in 0..angles {
                let turn = (k as f32 * step_deg / 360.0).rem_euclid(1.0);
                drawn.extend((1..=radii).map(|j| ((j as f32 / radii as f32).powi(2), turn)));
            }
        }
    }
    // Grouped by sector, each sector's in the order drawn (a counting sort).
    let sector_of = |turn: f32| ((turn * sectors as f32) as usize).min(sectors - 1);
    starts.clear();
    starts.resize(sectors + 1, 0);
    for &(_, turn) in drawn.iter() {
        starts[sector_of(turn) + 1] += 1;
    }
    for s in 0..sectors {
        starts[s + 1] += starts[s];
    }
    pairs.clear();
    pairs.resize(drawn.len(), (0.0, 0.0));
    let mut fill = starts[..sectors].to_vec();
    for &pair in drawn.iter() {
        let s = sector_of(pair.1);
        pairs[fill[s]] = pair;
        fill[s] += 1;
    }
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
        let out: Vec<(f32, f32)> = Nearest::new(&draws, &mut Vec::new()).collect();
        assert!(out.windows(2).all(|p| p[0].0 <= p[1].0));
        let bits = |v: &[(f32, f32)]| {
            let mut b: Vec<(u32, u32)> = v.iter().map(|d| (d.0.to_bits(), d.1.to_bits())).collect();
            b.sort_unstable();
            b
        };
        assert_eq!(bits(&out), bits(&draws));
        assert_eq!(Nearest::new(&[], &mut vec![(0.5, 0.5)]).next(), None);
    }

    #[test]
    fn drawing_ahead_gives_each_round_the_draw_it_would_get_drawn_one_at_a_time() {
        let options = SegmentOptions::default();
        let (sampler, sectors) = (options.sampler, options.sectors);
        let mut rng = StdRng::seed_from_u64(options.seed);
        let one_at_a_time: Vec<Draws> = (0..3)
            .map(|_| {
                let mut d = Draws::default();
                draw_endpoints(&sampler, sectors, &mut rng, &mut d);
                d
            })
            .collect();
        let mut stream = EndpointStream::new(&options);
        for (round, expected) in one_at_a_time.iter().enumerate() {
            stream.advance();
            assert_eq!(stream.current.pairs, expected.pairs, "round {round}");
            assert_eq!(stream.current.starts, expected.starts, "round {round}");
            // Drawn ahead after the first round, as `classify_around` does.
            if round > 0 {
                draw_endpoints(&sampler, sectors, &mut stream.rng, &mut stream.next);
                stream.drawn_ahead = true;
            }
        }
        // Grouped by sector in the order drawn.
        let d = &one_at_a_time[0];
        assert_eq!(d.pairs.len(), 4000);
        for s in 0..sectors {
            let in_order: Vec<(f32, f32)> = d
                .drawn
                .iter()
                .copied()
                .filter(|p| ((p.1 * sectors as f32) as usize).min(sectors - 1) == s)
                .collect();
            assert_eq!(d.sector(s), &in_order[..], "sector {s}");
        }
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
        let mut by_sector = Draws::default();
        draw_endpoints(
            &EndpointSampler::Systematic { radii: 15, step_deg: 2.0 },
            36,
            &mut rng,
            &mut by_sector,
        );
        assert_eq!(by_sector.pairs.len(), 15 * 180);
        for s in 0..36 {
            for &(area, turn) in by_sector.sector(s) {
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
            let round = classify_around(
                &net,
                &depth,
                centre,
                r,
                120,
                90,
                &options,
                &mut EndpointStream::new(&options),
            )
            .unwrap();
            // Every endpoint of the same draw classified, then cut.
            let mut all: Vec<Classified> = Vec::new();
            let mut draws = Draws::default();
            draw_endpoints(&sampler, options.sectors, &mut StdRng::seed_from_u64(options.seed), &mut draws);
            for sector in 0..options.sectors {
                for &(area, turn) in draws.sector(sector) {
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
