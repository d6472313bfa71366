//! The front: seed triangles, edge pivoting and the bookkeeping of which edges are open.

use std::collections::VecDeque;

use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use rustc_hash::{FxHashMap, FxHashSet};

use super::geometry::ball_centre;
use super::landing::{Ball, Scratch};
use super::neighbourhoods::Neighbourhoods;
use super::team::{Pivot, Team, with_team};

/// Front generations at least this long are shared out to the team (shorter ones cost more to hand out).
const PARALLEL_GENERATION: usize = 64;
/// How many of a sample's nearest neighbours a seed search pairs up.
const SEED_NEIGHBOURS: usize = 24;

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
    nearest: &'a Neighbourhoods<'a>,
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
    pub(crate) fn new(
        points: &'a [Point3<f64>],
        normals: &'a [Vector3<f64>],
        nearest: &'a Neighbourhoods<'a>,
        min_cos: f64,
    ) -> Self {
        Self {
            points,
            normals,
            nearest,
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
        let ball = Ball { points: self.points, rho };
        let land = |&(a, b, c): &Pivot, scratch: &mut Scratch| ball.landing(a, b, c, nbh, scratch);
        let helpers = rayon::current_num_threads().saturating_sub(1);
        with_team(helpers, &land, |team| {
            let mut again: Vec<(u32, u32)> = Vec::new();
            for e in self.edges.values_mut() {
                if e.faces == 1 && e.boundary {
                    e.boundary = false;
                    again.push((e.from, e.to));
                }
            }
            again.sort_unstable();
            self.front.extend(again);
            self.propagate(team);
            let mut seeds = 0;
            for v in 0..self.points.len() as u32 {
                if !self.used[v as usize] && !self.near_the_mesh(v, rho) && self.seed(v, rho, nbh) {
                    seeds += 1;
                    self.propagate(team);
                }
            }
            seeds
        })
    }

    /// Closes every hole of at most `max_edges` boundary edges: three edges with the triangle it misses (its ball
    /// holds a fourth sample, so no pivot makes it), more (where the hole runs through no vertex twice) by clipping ears, the
    /// shortest new edge first, each ear facing the way its corners' normals do on average and adding no edge the
    /// mesh has (at a sharp edge or corner the ball cannot roll over, a hole's triangles lie in one side's plane,
    /// square to the other side's normals). Returns how many holes were closed.
    pub(crate) fn close_small_holes(&mut self, max_edges: usize) -> usize {
        if max_edges < 3 {
            return 0;
        }
        // Three-edge holes first, also where they touch another hole at a vertex.
        let mut closed = self.close_triangle_holes();
        // A boundary edge runs `from → to` in its face; the hole runs the other way.
        let mut hole_next: FxHashMap<u32, Vec<u32>> = FxHashMap::default();
        for e in self.edges.values().filter(|e| e.faces == 1) {
            hole_next.entry(e.to).or_default().push(e.from);
        }
        let mut starts: Vec<u32> = hole_next.keys().copied().collect();
        starts.sort_unstable();
        let mut seen: FxHashSet<u32> = FxHashSet::default();
        for start in starts {
            if !seen.insert(start) {
                continue;
            }
            let mut hole = vec![start];
            let simple = loop {
                let cur = *hole.last().unwrap_or(&start);
                let [next] = hole_next.get(&cur).map_or(&[][..], Vec::as_slice) else { break false };
                if *next == start {
                    break hole.len() >= 3;
                }
                if hole.len() >= max_edges || !seen.insert(*next) {
                    break false;
                }
                hole.push(*next);
            };
            if simple && (self.fill_hole(hole.clone()) || self.unfold_and_fill(hole)) {
                closed += 1;
            }
        }
        self.front.clear();
        closed
    }

    /// A hole that no ear fits because a face folds over it (a face on two of its consecutive edges, its third
    /// edge a diagonal of the hole that the mesh already has): removes that face and fills the smaller hole left.
    fn unfold_and_fill(&mut self, hole: Vec<u32>) -> bool {
        let n = hole.len();
        for i in 0..n {
            let (a, b, c) = (hole[i], hole[(i + 1) % n], hole[(i + 2) % n]);
            // The hole runs a → b → c, so a face on both edges runs c → b → a: the face of boundary edge b → a
            // has c for its third corner.
            let flap = self.edges.get(&key(a, b)).is_some_and(|e| e.faces == 1 && e.opposite == c)
                && self.edges.get(&key(a, c)).is_some_and(|e| e.faces == 2);
            if !flap {
                continue;
            }
            let Some(f) = self
                .faces
                .iter()
                .position(|t| (0..3).any(|r| [t[r], t[(r + 1) % 3], t[(r + 2) % 3]] == [c, b, a]))
            else {
                continue;
            };
            let mut smaller = hole.clone();
            smaller.remove((i + 1) % n);
            let removed = self.faces.swap_remove(f);
            self.remove_face_edges(removed);
            if self.fill_hole(smaller) {
                return true;
            }
            // Put the face back as it was.
            self.add_face(removed);
            let last = self.faces.len() - 1;
            self.faces.swap(f, last);
            return false;
        }
        false
    }

    /// Takes face `tri`'s edges out of the edge table (the face itself is already gone): an edge of two faces keeps
    /// the other one's direction and third corner.
    fn remove_face_edges(&mut self, tri: [u32; 3]) {
        for i in 0..3 {
            let (from, to) = (tri[i], tri[(i + 1) % 3]);
            let k = key(from, to);
            let Some(e) = self.edges.get(&k) else { continue };
            if e.faces <= 1 {
                self.edges.remove(&k);
                self.open[from as usize] -= 1;
                self.open[to as usize] -= 1;
                continue;
            }
            // The other face runs to → from; find its third corner.
            let other = self
                .faces
                .iter()
                .find_map(|t| (0..3).find(|&r| t[r] == to && t[(r + 1) % 3] == from).map(|r| t[(r + 2) % 3]));
            if let (Some(e), Some(opposite)) = (self.edges.get_mut(&k), other) {
                *e = Edge { faces: 1, from: to, to: from, opposite, boundary: true };
                self.open[from as usize] += 1;
                self.open[to as usize] += 1;
            }
        }
    }

    /// Whether `tri` has an area.
    fn is_triangle(&self, tri: [u32; 3]) -> bool {
        let [a, b, c] = tri.map(|i| self.points[i as usize]);
        (b - a).cross(&(c - a)).norm() > 0.0
    }

    /// Closes every hole of three boundary edges with the triangle it misses, found edge by edge (so also where
    /// the hole touches another at a vertex); returns how many. The hole's edges give the triangle its
    /// orientation, so its normals are not asked: at a sharp edge a sliver's normal may face any way.
    fn close_triangle_holes(&mut self) -> usize {
        // Boundary edges run opposite to their face's edge around a hole.
        let mut around_holes: FxHashMap<u32, Vec<u32>> = FxHashMap::default();
        let mut boundary: Vec<(u32, u32)> =
            self.edges.values().filter(|e| e.faces == 1).map(|e| (e.to, e.from)).collect();
        boundary.sort_unstable();
        for &(u, v) in &boundary {
            around_holes.entry(u).or_default().push(v);
        }
        let open = |mesher: &Self, u: u32, v: u32| {
            mesher.edges.get(&key(u, v)).is_some_and(|e| e.faces == 1 && e.from == v && e.to == u)
        };
        let mut closed = 0;
        for &(u, v) in &boundary {
            let Some(next) = around_holes.get(&v) else { continue };
            let third = next.iter().copied().find(|&w| {
                w != u
                    && open(self, u, v)
                    && open(self, v, w)
                    && open(self, w, u)
                    && self.is_triangle([u, v, w])
            });
            if let Some(w) = third {
                self.add_face([u, v, w]);
                closed += 1;
            }
        }
        closed
    }

    /// Triangulates one hole (its vertices in the hole's direction) by clipping ears; false, and nothing added,
    /// when no ear fits.
    fn fill_hole(&mut self, mut ring: Vec<u32>) -> bool {
        let mut faces = Vec::with_capacity(ring.len() - 2);
        while ring.len() > 4 {
            let n = ring.len();
            let ear = (0..n)
                .filter_map(|i| {
                    let tri = [ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]];
                    let fits = self.faces_the_normals(tri) && !self.edges.contains_key(&key(tri[0], tri[2]));
                    fits.then(|| {
                        ((self.points[tri[0] as usize] - self.points[tri[2] as usize]).norm_squared(), i, tri)
                    })
                })
                .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            let Some((_, i, tri)) = ear else { return false };
            faces.push(tri);
            ring.remove(i);
        }
        if ring.len() == 4 {
            // The two ways to split the last four, the shorter diagonal first.
            let splits = [0, 1].map(|s| {
                let [a, b, c, d] = [0, 1, 2, 3].map(|k| ring[(k + s) % 4]);
                let diagonal = (self.points[a as usize] - self.points[c as usize]).norm_squared();
                (diagonal, [[a, b, c], [c, d, a]])
            });
            let mut order = splits;
            order.sort_by(|x, y| x.0.total_cmp(&y.0));
            let fits = |pair: &[[u32; 3]; 2]| {
                pair.iter().all(|&t| self.faces_the_normals(t))
                    && !self.edges.contains_key(&key(pair[0][0], pair[0][2]))
            };
            let Some((_, pair)) = order.iter().find(|(_, pair)| fits(pair)) else { return false };
            faces.extend_from_slice(pair);
        } else {
            let last = [ring[0], ring[1], ring[2]];
            if !self.faces_the_normals(last) {
                return false;
            }
            faces.push(last);
        }
        for tri in faces {
            self.add_face(tri);
        }
        true
    }

    /// Faces, unused samples and boundary edges.
    pub(crate) fn finish(self) -> (Vec<[u32; 3]>, usize, usize) {
        let unused = self.used.iter().filter(|u| !**u).count();
        let boundary = self.edges.values().filter(|e| e.faces == 1).count();
        (self.faces, unused, boundary)
    }

    /// Whether triangle `tri` faces the way its corners' normals do on average (a hole's triangle at a sharp edge
    /// lies in one side's plane, square to the other side's normals, so each corner alone cannot be asked to agree).
    fn faces_the_normals(&self, tri: [u32; 3]) -> bool {
        let [a, b, c] = tri.map(|i| self.points[i as usize]);
        let n = (b - a).cross(&(c - a));
        let mean: Vector3<f64> = tri.iter().map(|&i| self.normals[i as usize]).sum();
        n.norm() > 0.0 && n.dot(&mean) > 0.0
    }

    fn normals_agree(&self, tri: [u32; 3]) -> bool {
        let [a, b, c] = tri.map(|i| self.points[i as usize]);
        let n = (b - a).cross(&(c - a));
        let norm = n.norm();
        norm > 0.0 && tri.iter().all(|&i| n.dot(&self.normals[i as usize]) >= self.min_cos * norm)
    }

    /// Whether one of the nearest samples of `v` (`nearest`) is in the mesh and within `rho` of it: a seed there
    /// would start a second sheet over the mesh (a noisy sample just under the surface), so only samples away
    /// from the mesh seed.
    fn near_the_mesh(&self, v: u32, rho: f64) -> bool {
        let p = self.points[v as usize];
        self.nearest
            .of(v)
            .iter()
            .any(|&j| self.used[j as usize] && (self.points[j as usize] - p).norm_squared() < rho * rho)
    }

    fn seed(&mut self, v: u32, rho: f64, nbh: &Neighbourhoods) -> bool {
        let ball = Ball { points: self.points, rho };
        let p = self.points[v as usize];
        let mut around: Vec<(f64, u32)> =
            nbh.of(v).iter().map(|&j| ((self.points[j as usize] - p).norm_squared(), j)).collect();
        around.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        let around: Vec<u32> = around.into_iter().map(|(_, j)| j).collect();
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
                if ball.is_empty(&centre, &around, tri) {
                    self.add_face(tri);
                    return true;
                }
            }
        }
        false
    }

    /// The edge `a → b` if it is still on the front: one face, not yet found to be boundary, and running this
    /// way in its face; with the face's third corner.
    fn front_edge(&self, a: u32, b: u32) -> Option<u32> {
        let edge = self.edges.get(&key(a, b))?;
        (edge.faces == 1 && !edge.boundary && edge.from == a && edge.to == b).then_some(edge.opposite)
    }

    /// Pivots the front's edges in first-in first-out order until none is left. Where the ball lands depends on
    /// the samples alone, so it is found for a whole generation of edges at once in parallel; whether the face
    /// it makes fits the mesh is then decided edge by edge in the same order as one edge at a time would.
    fn propagate<F>(&mut self, team: &Team<'_, F>)
    where
        F: Fn(&Pivot, &mut Scratch) -> Option<u32> + Sync,
    {
        let mut scratch = Scratch::default();
        while !self.front.is_empty() {
            let pivots: Vec<Pivot> = std::mem::take(&mut self.front)
                .into_iter()
                .filter_map(|(a, b)| self.front_edge(a, b).map(|c| (a, b, c)))
                .collect();
            let landings = if pivots.len() < PARALLEL_GENERATION {
                pivots.iter().map(|p| team.land_alone(p, &mut scratch)).collect()
            } else {
                team.land_all(&pivots, &mut scratch)
            };
            for (&(a, b, _), landing) in pivots.iter().zip(landings) {
                if self.front_edge(a, b).is_none() {
                    continue;
                }
                match landing.filter(|&k| self.can_join([b, a, k])) {
                    Some(k) => self.add_face([b, a, k]),
                    None => {
                        if let Some(e) = self.edges.get_mut(&key(a, b)) {
                            e.boundary = true;
                        }
                    }
                }
            }
        }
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
