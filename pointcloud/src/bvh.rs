//! Bounding-volume hierarchy over triangles: median split on the longest axis of the centroid box, leaves of at
//! most [`LEAF_SIZE`] triangles; closest-hit ray queries (iterative, nearer child first) and box-overlap queries.
//! The renderer of `heapscan-fixtures` casts rays with it; mesh checks find candidate triangle pairs with it.

use nalgebra::{Point3, Vector3};

/// Most triangles in a leaf.
const LEAF_SIZE: usize = 4;

#[derive(Debug, Clone, Copy)]
struct Aabb {
    min: Point3<f64>,
    max: Point3<f64>,
}

impl Aabb {
    fn empty() -> Self {
        Self { min: Point3::from([f64::INFINITY; 3]), max: Point3::from([f64::NEG_INFINITY; 3]) }
    }

    fn grow(&mut self, p: &Point3<f64>) {
        self.min = self.min.inf(p);
        self.max = self.max.sup(p);
    }

    /// Entry parameter of the ray into the box, if it enters before `t_max`.
    #[inline]
    fn hit(&self, origin: &Point3<f64>, inv_dir: &Vector3<f64>, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for a in 0..3 {
            let ta = (self.min[a] - origin[a]) * inv_dir[a];
            let tb = (self.max[a] - origin[a]) * inv_dir[a];
            let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
            // NaN (0·∞ on a slab face) compares false and leaves the interval unchanged.
            if lo > t0 {
                t0 = lo;
            }
            if hi < t1 {
                t1 = hi;
            }
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    bounds: Aabb,
    /// For a leaf: first index into `order`; for an inner node: index of the left child (right = left + 1).
    start: u32,
    /// Triangles in a leaf; 0 for an inner node.
    count: u32,
}

/// A BVH over a slice of triangles (item `k` is `triangles[k]`).
#[derive(Debug, Clone)]
pub struct TriangleBvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

impl TriangleBvh {
    /// Builds the hierarchy.
    pub fn build(triangles: &[[Point3<f64>; 3]]) -> Self {
        let n = triangles.len();
        let centroids: Vec<Point3<f64>> =
            triangles.iter().map(|t| Point3::from((t[0].coords + t[1].coords + t[2].coords) / 3.0)).collect();
        let mut bvh =
            Self { nodes: Vec::with_capacity(2 * n / LEAF_SIZE + 1), order: (0..n as u32).collect() };
        bvh.nodes.push(Node { bounds: Aabb::empty(), start: 0, count: n as u32 });
        let mut stack = vec![0usize];
        while let Some(ni) = stack.pop() {
            let Node { start, count, .. } = bvh.nodes[ni];
            let range = start as usize..(start + count) as usize;
            let mut bounds = Aabb::empty();
            let mut cbox = Aabb::empty();
            for &k in &bvh.order[range.clone()] {
                for p in &triangles[k as usize] {
                    bounds.grow(p);
                }
                cbox.grow(&centroids[k as usize]);
            }
            bvh.nodes[ni].bounds = bounds;
            if (count as usize) <= LEAF_SIZE {
                continue;
            }
            let ext = cbox.max - cbox.min;
            let axis = if ext.x >= ext.y && ext.x >= ext.z {
                0
            } else if ext.y >= ext.z {
                1
            } else {
                2
            };
            if ext[axis] <= 0.0 {
                continue; // all centroids coincide: keep as a (large) leaf
            }
            let mid = count as usize / 2;
            bvh.order[range.clone()].select_nth_unstable_by(mid, |&a, &b| {
                centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
            });
            let left = bvh.nodes.len();
            bvh.nodes.push(Node { bounds: Aabb::empty(), start, count: mid as u32 });
            bvh.nodes.push(Node {
                bounds: Aabb::empty(),
                start: start + mid as u32,
                count: count - mid as u32,
            });
            bvh.nodes[ni].start = left as u32;
            bvh.nodes[ni].count = 0;
            stack.push(left);
            stack.push(left + 1);
        }
        bvh
    }

    /// The closest hit of the ray `origin + t·dir` with `t` in `(0, t_max)`: its `t` and triangle index.
    pub fn closest_hit(
        &self,
        triangles: &[[Point3<f64>; 3]],
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        t_max: f64,
    ) -> Option<(f64, u32)> {
        if self.order.is_empty() {
            return None;
        }
        let inv = Vector3::new(1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z);
        let mut best_t = t_max;
        let mut best = None;
        let mut stack: [u32; 64] = [0; 64];
        let mut sp = 0usize;
        self.nodes[0].bounds.hit(origin, &inv, best_t)?;
        stack[sp] = 0;
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let node = self.nodes[stack[sp] as usize];
            if node.count > 0 {
                for &k in &self.order[node.start as usize..(node.start + node.count) as usize] {
                    if let Some(t) = intersect_triangle(origin, dir, &triangles[k as usize], 0.0, best_t) {
                        best_t = t;
                        best = Some((t, k));
                    }
                }
                continue;
            }
            let (l, r) = (node.start as usize, node.start as usize + 1);
            let tl = self.nodes[l].bounds.hit(origin, &inv, best_t);
            let tr = self.nodes[r].bounds.hit(origin, &inv, best_t);
            // Push the farther child first so the nearer one is visited first.
            let mut push = |i: usize| {
                if sp < stack.len() {
                    stack[sp] = i as u32;
                    sp += 1;
                }
            };
            match (tl, tr) {
                (Some(a), Some(b)) if a <= b => {
                    push(r);
                    push(l);
                }
                (Some(_), Some(_)) => {
                    push(l);
                    push(r);
                }
                (Some(_), None) => push(l),
                (None, Some(_)) => push(r),
                (None, None) => {}
            }
        }
        best
    }

    /// Indices of the triangles whose bounding boxes overlap the box `[min, max]`, appended to `out`.
    pub fn overlapping(&self, min: &Point3<f64>, max: &Point3<f64>, out: &mut Vec<u32>) {
        if self.order.is_empty() {
            return;
        }
        let mut stack = vec![0u32];
        while let Some(ni) = stack.pop() {
            let node = self.nodes[ni as usize];
            let b = node.bounds;
            if (0..3).any(|a| b.max[a] < min[a] || b.min[a] > max[a]) {
                continue;
            }
            if node.count > 0 {
                out.extend_from_slice(&self.order[node.start as usize..(node.start + node.count) as usize]);
            } else {
                stack.push(node.start);
                stack.push(node.start + 1);
            }
        }
    }
}

/// Möller–Trumbore ray/triangle intersection; the hit parameter if it lies in `(t_min, t_max)`.
#[inline]
pub fn intersect_triangle(
    origin: &Point3<f64>,
    dir: &Vector3<f64>,
    tri: &[Point3<f64>; 3],
    t_min: f64,
    t_max: f64,
) -> Option<f64> {
    let e1 = tri[1] - tri[0];
    let e2 = tri[2] - tri[0];
    let p = dir.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-18 {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin - tri[0];
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = dir.dot(&q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(&q) * inv;
    (t > t_min && t < t_max).then_some(t)
}
