//! The front: seed triangles, edge pivoting and the bookkeeping of which edges are open.

use std::collections::VecDeque;

use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::KnnIndex;
use rayon::prelude::*;
use rustc_hash::FxHashMap;

use super::geometry::{ball_centre, pivot_angle};

/// How many of a sample's nearest neighbours a seed search pairs up.
const SEED_NEIGHBOURS: usize = 24;
/// Relative slack of the empty-ball test, so that the ball's own three samples (on its sphere) never count.
const EMPTY_BALL_SLACK: f64 = 1e-7;

/// Every sample within a radius of each sample, nearest first (compressed rows).
pub(crate) struct Neighbourhoods {
    offsets: Vec<usize>,
    items: Vec<u32>,
}

impl Neighbourhoods {
    pub(crate) fn new(index: &KnnIndex, points: &[Point3<f32>], radius: f64) -> Self {
        let lists: Vec<Vec<u32>> = points
            .par_iter()
            .map(|p| {
                let mut found = index.within(p, radius as f32);
                found.sort_by(|a, b| a.dist2.total_cmp(&b.dist2).then(a.index.cmp(&b.index)));
                found.into_iter().map(|n| n.index).collect()
            })
            .collect();
        let mut offsets = Vec::with_capacity(lists.len() + 1);
        offsets.push(0);
        for l in &lists {
            offsets.push(offsets[offsets.len() - 1] + l.len());
        }
        Self { offsets, items: lists.concat() }
    }

    fn of(&self, i: u32) -> &[u32] {
        &self.items[self.offsets[i as usize]..self.offsets[i as usize + 1]]
    }
}

/// One mesh edge: how many faces use it, and its direction and opposite corner in the first face.
struct Edge {
    faces: u8,
    from: u32,
    to: u32,
    opposite: u32,
    boundary: bool,
}

/// The growing mesh.
pub(crate) struct Mesher<'a> {
    points: &'a [Point3<f64>],
    normals: &'a [Vector3<f64>],
    min_cos: f64,
    faces: Vec<[u32; 3]>,
    edges: FxHashMap<(u32, u32), Edge>,
    used: Vec<bool>,
    /// Edges with one face at each vertex: a used vertex with none is inside the mesh.
    open: Vec<u32>,
    front: VecDeque<(u32, u32)>,
}

fn key(a: u32, b: u32) -> (u32, u32) {
    if a < b { (a, b) } else { (b, a) }
}

impl<'a> Mesher<'a> {
    pub(crate) fn new(points: &'a [Point3<f64>], normals: &'a [Vector3<f64>], min_cos: f64) -> Self {
        Self {
            points,
            normals,
            min_cos,
            faces: Vec::new(),
            edges: FxHashMap::default(),
            used: vec![false; points.len()],
            open: vec![0; points.len()],
            front: VecDeque::new(),
        }
    }

    /// Whether a larger ball could add anything: unused samples or boundary edges remain.
    pub(crate) fn has_work(&self) -> bool {
        self.used.iter().any(|u| !*u) || self.edges.values().any(|e| e.faces == 1)
    }

    pub(crate) fn face_count(&self) -> usize {
        self.faces.len()
    }

    /// One radius: the boundary edges of earlier radii pivot again, then seeds grow over the unused samples.
    /// Returns the number of seed triangles.
    pub(crate) fn run(&mut self, rho: f64, nbh: &Neighbourhoods) -> usize {
        let mut again: Vec<(u32, u32)> = Vec::new();
        for e in self.edges.values_mut() {
            if e.faces == 1 && e.boundary {
                e.boundary = false;
                again.push((e.from, e.to));
            }
        }
        again.sort_unstable();
        self.front.extend(again);
        self.propagate(rho, nbh);
        let mut seeds = 0;
        for v in 0..self.points.len() as u32 {
            if !self.used[v as usize] && self.seed(v, rho, nbh) {
                seeds += 1;
                self.propagate(rho, nbh);
            }
        }
        seeds
    }

    /// Faces, unused samples and boundary edges.
    pub(crate) fn finish(self) -> (Vec<[u32; 3]>, usize, usize) {
        let unused = self.used.iter().filter(|u| !**u).count();
        let boundary = self.edges.values().filter(|e| e.faces == 1).count();
        (self.faces, unused, boundary)
    }

    fn normals_agree(&self, tri: [u32; 3]) -> bool {
        let [a, b, c] = tri.map(|i| self.points[i as usize]);
        let n = (b - a).cross(&(c - a));
        let norm = n.norm();
        norm > 0.0 && tri.iter().all(|&i| n.dot(&self.normals[i as usize]) >= self.min_cos * norm)
    }

    fn ball_is_empty(&self, centre: &Point3<f64>, rho: f64, around: &[u32], skip: [u32; 3]) -> bool {
        let limit = (rho * (1.0 - EMPTY_BALL_SLACK)).powi(2);
        around
            .iter()
            .all(|&p| skip.contains(&p) || (self.points[p as usize] - centre).norm_squared() >= limit)
    }

    fn seed(&mut self, v: u32, rho: f64, nbh: &Neighbourhoods) -> bool {
        let around = nbh.of(v);
        let close: Vec<u32> = around
            .iter()
            .copied()
            .filter(|&j| j != v && !self.used[j as usize])
            .take(SEED_NEIGHBOURS)
            .collect();
        for (x, &j) in close.iter().enumerate() {
            for &k in &close[x + 1..] {
                let (p, q, r) = (self.points[v as usize], self.points[j as usize], self.points[k as usize]);
                let n = (q - p).cross(&(r - p));
                let tri = if n.dot(&self.normals[v as usize]) >= 0.0 { [v, j, k] } else { [v, k, j] };
                if !self.normals_agree(tri) {
                    continue;
                }
                let [a, b, c] = tri.map(|i| self.points[i as usize]);
                let Some(centre) = ball_centre(&a, &b, &c, rho) else { continue };
                if self.ball_is_empty(&centre, rho, around, tri) {
                    self.add_face(tri);
                    return true;
                }
            }
        }
        false
    }

    fn propagate(&mut self, rho: f64, nbh: &Neighbourhoods) {
        while let Some((a, b)) = self.front.pop_front() {
            let Some(edge) = self.edges.get(&key(a, b)) else { continue };
            if edge.faces != 1 || edge.boundary || edge.from != a || edge.to != b {
                continue;
            }
            let c = edge.opposite;
            match self.pivot(a, b, c, rho, nbh) {
                Some(k) => self.add_face([b, a, k]),
                None => {
                    if let Some(e) = self.edges.get_mut(&key(a, b)) {
                        e.boundary = true;
                    }
                }
            }
        }
    }

    /// The sample the ball touches first when it pivots about edge `a → b` of face `(a, b, c)`, if the triangle
    /// it makes can join the mesh.
    fn pivot(&self, a: u32, b: u32, c: u32, rho: f64, nbh: &Neighbourhoods) -> Option<u32> {
        let (pa, pb, pc) = (self.points[a as usize], self.points[b as usize], self.points[c as usize]);
        let start = ball_centre(&pa, &pb, &pc, rho)?;
        let m = Point3::from((pa.coords + pb.coords) / 2.0);
        let axis = (pb - pa).normalize();
        let away = m - pc;
        let forward = away - axis * axis.dot(&away);
        let around = nbh.of(a);
        let mut candidates: Vec<(f64, u32, Point3<f64>)> = around
            .iter()
            .copied()
            .filter(|&k| k != a && k != b && k != c)
            .filter_map(|k| {
                let centre = ball_centre(&pb, &pa, &self.points[k as usize], rho)?;
                Some((pivot_angle(&m, &axis, &forward, &start, &centre), k, centre))
            })
            .collect();
        candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        let (_, k, _) = candidates
            .into_iter()
            .find(|(_, k, centre)| self.ball_is_empty(centre, rho, around, [a, b, *k]))?;
        self.can_join([b, a, k]).then_some(k)
    }

    /// Whether face `tri` (its new corner last) fits the mesh: the corner is not inside the mesh, the normals
    /// agree, and its two new edges are either new or open and run the other way in their face.
    fn can_join(&self, tri: [u32; 3]) -> bool {
        let [b, a, k] = tri;
        if self.used[k as usize] && self.open[k as usize] == 0 {
            return false;
        }
        if !self.normals_agree(tri) {
            return false;
        }
        // New directed edges a → k and k → b; an existing edge must run k → a (resp. b → k).
        for (from, to) in [(a, k), (k, b)] {
            if let Some(e) = self.edges.get(&key(from, to))
                && (e.faces != 1 || e.from != to || e.to != from)
            {
                return false;
            }
        }
        true
    }

    fn add_face(&mut self, tri: [u32; 3]) {
        self.faces.push(tri);
        for i in 0..3 {
            let (from, to, opposite) = (tri[i], tri[(i + 1) % 3], tri[(i + 2) % 3]);
            self.used[from as usize] = true;
            match self.edges.get_mut(&key(from, to)) {
                Some(e) => {
                    e.faces += 1;
                    self.open[from as usize] -= 1;
                    self.open[to as usize] -= 1;
                }
                None => {
                    self.edges.insert(key(from, to), Edge { faces: 1, from, to, opposite, boundary: false });
                    self.open[from as usize] += 1;
                    self.open[to as usize] += 1;
                    self.front.push_back((from, to));
                }
            }
        }
    }
}
