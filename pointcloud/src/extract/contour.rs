//! The paper's route for clouds that are not registered to the image: the largest closed contour of a mask as a
//! polygon (Moore-neighbour tracing of the outer boundary of the largest 8-connected component, through the
//! boundary pixels' centres, as OpenCV's `findContours` returns it), and a point-in-polygon test that counts
//! points on the boundary as inside (as `pointPolygonTest` ≥ 0).

use std::collections::VecDeque;

use crate::mask::Mask;

/// A closed polygon in pixel coordinates (pixel centres at integers).
#[derive(Debug, Clone, PartialEq)]
pub struct Polygon {
    /// Vertices in order; the last connects back to the first.
    pub vertices: Vec<[f64; 2]>,
    bbox: [f64; 4],
}

/// The eight neighbours clockwise in image coordinates (y down), starting east.
const DIRS: [(i64, i64); 8] = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)];

impl Polygon {
    /// A polygon through `vertices`.
    pub fn new(vertices: Vec<[f64; 2]>) -> Self {
        let mut bbox = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for v in &vertices {
            bbox = [bbox[0].min(v[0]), bbox[1].min(v[1]), bbox[2].max(v[0]), bbox[3].max(v[1])];
        }
        Self { vertices, bbox }
    }

    /// Enclosed area by the shoelace formula (pixels²).
    pub fn area(&self) -> f64 {
        let n = self.vertices.len();
        (0..n)
            .map(|i| {
                let (a, b) = (self.vertices[i], self.vertices[(i + 1) % n]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum::<f64>()
            .abs()
            / 2.0
    }

    /// Whether (x, y) lies inside or on the polygon.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        if x < self.bbox[0] || y < self.bbox[1] || x > self.bbox[2] || y > self.bbox[3] {
            return false;
        }
        let n = self.vertices.len();
        if n == 1 {
            return x == self.vertices[0][0] && y == self.vertices[0][1];
        }
        let mut inside = false;
        for i in 0..n {
            let (a, b) = (self.vertices[i], self.vertices[(i + 1) % n]);
            // On the segment a-b?
            let cross = (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]);
            let within = x >= a[0].min(b[0]) - 1e-12
                && x <= a[0].max(b[0]) + 1e-12
                && y >= a[1].min(b[1]) - 1e-12
                && y <= a[1].max(b[1]) + 1e-12;
            if cross.abs() < 1e-9 && within {
                return true;
            }
            if (a[1] > y) != (b[1] > y) {
                let xc = a[0] + (y - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
                if x < xc {
                    inside = !inside;
                }
            }
        }
        inside
    }
}

/// The outer contour of the mask's largest 8-connected component; `None` for an empty mask.
pub fn largest_contour(mask: &Mask) -> Option<Polygon> {
    let (w, h) = (mask.width() as i64, mask.height() as i64);
    let mut comp = vec![0u32; (w * h) as usize];
    let mut best: Option<(usize, u32, (i64, i64))> = None;
    let mut next = 0u32;
    for (u, v) in mask.pixels() {
        let (u, v) = (u as i64, v as i64);
        if comp[(v * w + u) as usize] != 0 {
            continue;
        }
        next += 1;
        let mut size = 0usize;
        let mut queue = VecDeque::from([(u, v)]);
        comp[(v * w + u) as usize] = next;
        while let Some((x, y)) = queue.pop_front() {
            size += 1;
            for (dx, dy) in DIRS {
                let (nx, ny) = (x + dx, y + dy);
                if nx >= 0
                    && ny >= 0
                    && nx < w
                    && ny < h
                    && comp[(ny * w + nx) as usize] == 0
                    && mask.get(nx as u32, ny as u32)
                {
                    comp[(ny * w + nx) as usize] = next;
                    queue.push_back((nx, ny));
                }
            }
        }
        // Raster order: (u, v) is this component's topmost-leftmost pixel.
        if best.is_none_or(|b| size > b.0) {
            best = Some((size, next, (u, v)));
        }
    }
    let (_, id, start) = best?;
    let inside = |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && comp[(y * w + x) as usize] == id;
    let mut vertices = vec![[start.0 as f64, start.1 as f64]];
    // The pixel west of the start is background: the clockwise search begins just after it.
    let mut cur = start;
    let mut back = 4usize;
    let mut first_move: Option<usize> = None;
    // No foreground neighbour at all: an isolated pixel, a one-vertex contour.
    while let Some(d) =
        (1..=8).map(|k| (back + k) % 8).find(|&d| inside(cur.0 + DIRS[d].0, cur.1 + DIRS[d].1))
    {
        if cur == start {
            // Jacob's stopping criterion: back at the start about to repeat the first move.
            if first_move == Some(d) {
                vertices.pop();
                break;
            }
            first_move.get_or_insert(d);
        }
        // The neighbour examined just before `d` becomes the backtrack, seen from the new pixel.
        let prev = (DIRS[(d + 7) % 8].0 - DIRS[d].0, DIRS[(d + 7) % 8].1 - DIRS[d].1);
        back = DIRS.iter().position(|&x| x == prev).unwrap_or((d + 4) % 8);
        cur = (cur.0 + DIRS[d].0, cur.1 + DIRS[d].1);
        vertices.push([cur.0 as f64, cur.1 as f64]);
    }
    Some(Polygon::new(vertices))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contour_of_a_rectangle_and_largest_component() {
        let mut m = Mask::new(30, 20);
        for v in 3..9 {
            for u in 4..14 {
                m.set(u, v, true);
            }
        }
        m.set(25, 15, true); // a small second component
        let p = largest_contour(&m).expect("contour");
        // Through the boundary pixel centres: a 9 x 5 rectangle of 2·(10 + 6) − 4 = 28 vertices.
        assert_eq!(p.vertices.len(), 28);
        assert!((p.area() - 45.0).abs() < 1e-9);
        assert!(p.contains(4.0, 3.0) && p.contains(13.0, 8.0) && p.contains(8.5, 5.5));
        assert!(!p.contains(3.9, 5.0) && !p.contains(25.0, 15.0) && !p.contains(14.2, 8.0));
        assert!(largest_contour(&Mask::new(5, 5)).is_none());
    }

    #[test]
    fn contour_of_an_l_shape_follows_the_concave_corner() {
        let mut m = Mask::new(10, 10);
        for v in 1..8 {
            m.set(1, v, true);
            m.set(2, v, true);
        }
        for u in 1..7 {
            m.set(u, 6, true);
            m.set(u, 7, true);
        }
        let p = largest_contour(&m).expect("contour");
        // Through the boundary pixel centres, cutting the concave corner diagonally as 8-connected tracing does
        // (the corner pixel (2, 6) has no background 4-neighbour, so it is interior).
        let expect = Polygon::new(vec![
            [1.0, 1.0],
            [2.0, 1.0],
            [2.0, 5.0],
            [3.0, 6.0],
            [6.0, 6.0],
            [6.0, 7.0],
            [1.0, 7.0],
        ]);
        assert!((p.area() - expect.area()).abs() < 1e-9, "{} vs {}", p.area(), expect.area());
        assert!(p.contains(1.5, 4.0) && !p.contains(4.0, 4.0));
    }
}
