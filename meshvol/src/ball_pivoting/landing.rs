//! Where a pivoting ball lands.

use heapscan_pointcloud::nalgebra::Point3;

use super::geometry::{ball_centre, turn};
use super::neighbourhoods::Neighbourhoods;

/// Relative slack of the empty-ball test, so that the ball's own three samples (on its sphere) never count.
const EMPTY_BALL_SLACK: f64 = 1e-7;
/// Relative slack of the test that a sample is within reach of a pivoting ball (rounding only).
const TOUCH_SLACK: f64 = 1e-9;

/// A sample the pivoting ball can touch: its turn (pseudo-angle) and where on the circle (`(cos θ, sin θ) · l2`).
struct Candidate {
    turn: f64,
    k: u32,
    x: f64,
    y: f64,
    l2: f64,
}

/// Buffers that [`Ball::landing`] reuses from one pivot to the next.
#[derive(Default)]
pub(crate) struct Scratch {
    reach: Vec<u32>,
    candidates: Vec<Candidate>,
}

/// A ball of radius `rho` among the samples.
pub(crate) struct Ball<'p> {
    pub points: &'p [Point3<f64>],
    pub rho: f64,
}

impl Ball<'_> {
    /// Whether no sample of `around` but those of `skip` lies inside the ball centred at `centre`.
    pub(crate) fn is_empty(&self, centre: &Point3<f64>, around: &[u32], skip: [u32; 3]) -> bool {
        let limit = (self.rho * (1.0 - EMPTY_BALL_SLACK)).powi(2);
        around
            .iter()
            .all(|&p| skip.contains(&p) || (self.points[p as usize] - centre).norm_squared() >= limit)
    }

    /// The sample the ball touches first when it pivots about edge `a → b` of face `(a, b, c)`, its ball empty.
    ///
    /// The ball's centre runs on the circle `C` of radius `r_c` about the edge's midpoint `m`, in the plane
    /// across the edge, starting at the centre of the ball on `(a, b, c)`: with `e1` toward that start and
    /// `e2 = axis × e1`, a centre is `m + r_c (cos θ e1 + sin θ e2)`. For a sample at `q` from `m`, with
    /// `A = q · e1` and `B = q · e2`, the ball touches it where `A cos θ + B sin θ = D = (r_c² + |q|² - ρ²) / 2 r_c`:
    /// no solution when `D > √(A² + B²)` (out of reach), every ball holds it when `D < -√(A² + B²)`, and
    /// otherwise the ball on the outer side of the face `(b, a, sample)` is at
    /// `cos θ = (A D + B s) / (A² + B²)`, `sin θ = (B D - A s) / (A² + B²)`, `s = √(A² + B² - D²)`.
    pub(crate) fn landing(
        &self,
        a: u32,
        b: u32,
        c: u32,
        nbh: &Neighbourhoods,
        scratch: &mut Scratch,
    ) -> Option<u32> {
        let rho = self.rho;
        let (pa, pb, pc) = (self.points[a as usize], self.points[b as usize], self.points[c as usize]);
        let start = ball_centre(&pa, &pb, &pc, rho)?;
        let m = Point3::from((pa.coords + pb.coords) / 2.0);
        let axis = (pb - pa).normalize();
        let to_start = start - m;
        let r_c = to_start.norm();
        if r_c.is_nan() || r_c <= 0.0 {
            return None;
        }
        let e1 = to_start / r_c;
        let e2 = axis.cross(&e1);
        // Pivot forward, away from `c`: positive θ when e2 points that way.
        let forward = if e2.dot(&(m - pc)) < 0.0 { -1.0 } else { 1.0 };
        let inv = 1.0 / (2.0 * r_c);
        let (offset, slack) = ((r_c * r_c - rho * rho) * inv, rho * rho * TOUCH_SLACK * inv);
        // The samples within ρ of `C`: all that a ball on it can touch or hold. The emptiness tests look at these
        // and at `c`, which the ball may pass over.
        let Scratch { reach, candidates } = scratch;
        reach.clear();
        candidates.clear();
        reach.push(c);
        for &k in nbh.of(a) {
            if k == a || k == b || k == c {
                continue;
            }
            let q = self.points[k as usize] - m;
            let (ca, cb) = (q.dot(&e1), q.dot(&e2));
            let l2 = ca * ca + cb * cb;
            let d = q.norm_squared() * inv + offset;
            let d_reach = d - slack;
            if d_reach > 0.0 && d_reach * d_reach > l2 {
                continue;
            }
            reach.push(k);
            let disc = l2 - d * d;
            if disc < 0.0 || l2 == 0.0 {
                continue;
            }
            let s = disc.sqrt();
            // (cos θ, sin θ) · l2; the pseudo-angle needs no normalisation.
            let (x, y) = (ca * d + cb * s, cb * d - ca * s);
            candidates.push(Candidate { turn: turn(x, forward * y), k, x, y, l2 });
        }
        // The first touched: the least turn whose ball is empty (usually the least turn of all).
        while !candidates.is_empty() {
            let first = (0..candidates.len())
                .min_by(|&x, &y| {
                    let (x, y) = (&candidates[x], &candidates[y]);
                    x.turn.total_cmp(&y.turn).then(x.k.cmp(&y.k))
                })
                .unwrap_or(0);
            let Candidate { k, x, y, l2, .. } = candidates.swap_remove(first);
            let centre = m + (e1 * x + e2 * y) * (r_c / l2);
            if self.is_empty(&centre, reach, [a, b, k]) {
                return Some(k);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use heapscan_pointcloud::ops::KnnIndex;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    use super::*;
    use crate::ball_pivoting::neighbourhoods::Around;

    /// The landing as the paper states it: every neighbour's ball centre, the angle it turns by, the least
    /// angle whose ball is empty.
    fn landing_by_angles(ball: &Ball, a: u32, b: u32, c: u32, around: &[u32]) -> Option<u32> {
        let p = |i: u32| ball.points[i as usize];
        let start = ball_centre(&p(a), &p(b), &p(c), ball.rho)?;
        let m = Point3::from((p(a).coords + p(b).coords) / 2.0);
        let axis = (p(b) - p(a)).normalize();
        let away = m - p(c);
        let forward = away - axis * axis.dot(&away);
        let mut found: Vec<(f64, u32, Point3<f64>)> = around
            .iter()
            .filter(|&&k| k != a && k != b && k != c)
            .filter_map(|&k| {
                let centre = ball_centre(&p(b), &p(a), &p(k), ball.rho)?;
                let (u, v) = (start - m, centre - m);
                let mut sin = axis.dot(&u.cross(&v));
                if axis.cross(&u).dot(&forward) < 0.0 {
                    sin = -sin;
                }
                let angle = sin.atan2(u.dot(&v)).rem_euclid(std::f64::consts::TAU);
                Some((angle, k, centre))
            })
            .collect();
        found.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        found.into_iter().find(|(_, k, centre)| ball.is_empty(centre, around, [a, b, *k])).map(|f| f.1)
    }

    #[test]
    fn closed_form_landings_match_the_angle_search() {
        // A jittered grid on a gently curved sheet; every edge of a fan around each sample, both ways.
        let mut rng = StdRng::seed_from_u64(11);
        let mut points32 = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) =
                    (f64::from(i) + rng.random_range(-0.3..0.3), f64::from(j) + rng.random_range(-0.3..0.3));
                let z = 0.02 * (x - 10.0).powi(2) + rng.random_range(-0.1..0.1);
                points32.push(Point3::new(x as f32, y as f32, z as f32));
            }
        }
        let points: Vec<Point3<f64>> = points32.iter().map(|p| p.cast::<f64>()).collect();
        let index = KnnIndex::new(&points32).unwrap();
        let ball = Ball { points: &points, rho: 2.0 };
        let nbh = Neighbourhoods::new(&index, &points32, Around::Within(4.0));
        let (mut compared, mut landed) = (0, 0);
        for a in (0..points.len() as u32).step_by(7) {
            let near: Vec<u32> = index.nearest(&points32[a as usize], 4).iter().map(|n| n.index).collect();
            for &b in &near[1..] {
                for &c in &near[1..] {
                    if c == b {
                        continue;
                    }
                    let expected = landing_by_angles(&ball, a, b, c, nbh.of(a));
                    assert_eq!(
                        ball.landing(a, b, c, &nbh, &mut Scratch::default()),
                        expected,
                        "edge {a} -> {b}, opposite {c}"
                    );
                    compared += 1;
                    landed += usize::from(expected.is_some());
                }
            }
        }
        assert!(compared > 200 && landed > compared / 2, "{compared} edges, {landed} landed");
    }
}
