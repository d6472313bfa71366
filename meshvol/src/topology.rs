//! Topology of a triangle mesh from its directed edges: boundary edges (used by one face), non-manifold edges
//! (used by three or more), edges whose two faces traverse them the same way (inconsistent orientation),
//! non-manifold vertices (whose faces form more than one fan), connected components and the Euler characteristic.

use heapscan_pointcloud::TriangleMesh;
use rayon::prelude::*;
use serde::Serialize;

/// What [`topology`] finds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Topology {
    /// Vertices referenced by at least one face.
    pub vertices: usize,
    /// Undirected edges.
    pub edges: usize,
    /// Faces.
    pub faces: usize,
    /// Edges used by exactly one face.
    pub boundary_edges: usize,
    /// Edges used by three or more faces.
    pub nonmanifold_edges: usize,
    /// Two-face edges whose faces traverse them in the same direction.
    pub inconsistent_edges: usize,
    /// Vertices whose incident faces form more than one edge-connected fan.
    pub nonmanifold_vertices: usize,
    /// Edge-connected components of faces.
    pub components: usize,
    /// V − E + F over referenced vertices.
    pub euler_characteristic: i64,
    /// Closed 2-manifold, consistently oriented: no boundary, non-manifold or inconsistent edges and no
    /// non-manifold vertices.
    pub watertight: bool,
}

pub(crate) struct UnionFind(Vec<u32>);

impl UnionFind {
    pub(crate) fn new(n: usize) -> Self {
        Self((0..n as u32).collect())
    }
    pub(crate) fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            self.0[x as usize] = self.0[self.0[x as usize] as usize];
            x = self.0[x as usize];
        }
        x
    }
    pub(crate) fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.0[ra.max(rb) as usize] = ra.min(rb);
        }
    }
}

/// One face's use of an undirected edge `a < b`, and whether the face runs a → b.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct EdgeUse {
    pub a: u32,
    pub b: u32,
    pub face: u32,
    pub forward: bool,
}

/// Every face's three edge uses, sorted by edge: the uses of one edge are adjacent.
pub(crate) fn edge_uses(mesh: &TriangleMesh) -> Vec<EdgeUse> {
    let mut uses: Vec<EdgeUse> = mesh
        .faces
        .par_iter()
        .enumerate()
        .flat_map_iter(|(f, tri)| {
            (0..3).map(move |k| {
                let (x, y) = (tri[k], tri[(k + 1) % 3]);
                EdgeUse { a: x.min(y), b: x.max(y), face: f as u32, forward: x < y }
            })
        })
        .collect();
    uses.par_sort_unstable_by_key(|e| ((e.a as u64) << 32 | e.b as u64, e.face));
    uses
}

/// The uses grouped by edge.
pub(crate) fn edge_groups(uses: &[EdgeUse]) -> impl Iterator<Item = &[EdgeUse]> {
    uses.chunk_by(|x, y| x.a == y.a && x.b == y.b)
}

/// Computes the topology of `mesh` (indices must be valid: see [`TriangleMesh::validate`]).
pub fn topology(mesh: &TriangleMesh) -> Topology {
    let uses = edge_uses(mesh);
    let nf = mesh.faces.len();
    let corner = |f: u32, v: u32| {
        let tri = mesh.faces[f as usize];
        3 * f
            + if tri[0] == v {
                0
            } else if tri[1] == v {
                1
            } else {
                2
            }
    };
    let (mut edges, mut boundary, mut nonmanifold, mut inconsistent) = (0, 0, 0, 0);
    let mut faces_uf = UnionFind::new(nf);
    // Corners (face, vertex) joined across shared edges: the corners of one vertex that end up in different
    // sets belong to different fans, which makes the vertex non-manifold.
    let mut corners_uf = UnionFind::new(3 * nf);
    for group in edge_groups(&uses) {
        edges += 1;
        match group.len() {
            1 => boundary += 1,
            2 => inconsistent += (group[0].forward == group[1].forward) as usize,
            _ => nonmanifold += 1,
        }
        for w in group.windows(2) {
            faces_uf.union(w[0].face, w[1].face);
            for v in [w[0].a, w[0].b] {
                corners_uf.union(corner(w[0].face, v), corner(w[1].face, v));
            }
        }
    }
    let nv = mesh.vertices.len();
    let mut first_root = vec![u32::MAX; nv];
    let mut pinched = vec![false; nv];
    for (f, tri) in mesh.faces.iter().enumerate() {
        for (k, &v) in tri.iter().enumerate() {
            let root = corners_uf.find(3 * f as u32 + k as u32);
            match first_root[v as usize] {
                u32::MAX => first_root[v as usize] = root,
                r if r != root => pinched[v as usize] = true,
                _ => {}
            }
        }
    }
    let vertices = first_root.iter().filter(|&&r| r != u32::MAX).count();
    let nonmanifold_vertices = pinched.iter().filter(|&&p| p).count();
    let components = (0..nf as u32).filter(|&f| faces_uf.find(f) == f).count();
    let euler = vertices as i64 - edges as i64 + nf as i64;
    Topology {
        vertices,
        edges,
        faces: nf,
        boundary_edges: boundary,
        nonmanifold_edges: nonmanifold,
        inconsistent_edges: inconsistent,
        nonmanifold_vertices,
        components,
        euler_characteristic: euler,
        watertight: nf > 0
            && boundary == 0
            && nonmanifold == 0
            && inconsistent == 0
            && nonmanifold_vertices == 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use heapscan_pointcloud::nalgebra::Point3;

    #[test]
    fn closed_open_and_pinched_meshes() {
        let cube = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        let t = topology(&cube);
        assert!(t.watertight);
        assert_eq!((t.vertices, t.edges, t.faces, t.euler_characteristic, t.components), (8, 18, 12, 2, 1));
        let mut open = cube.clone();
        open.faces.pop();
        let t = topology(&open);
        assert!(!t.watertight);
        assert_eq!(t.boundary_edges, 3);
        let mut flipped = cube.clone();
        flipped.faces[0].swap(1, 2);
        let t = topology(&flipped);
        assert_eq!(t.inconsistent_edges, 3);
        assert!(!t.watertight);
        // Two cubes sharing one corner vertex: a non-manifold vertex, two components.
        let mut two = cube.clone();
        let other = TriangleMesh::cuboid(Point3::new(1.0, 1.0, 1.0), Point3::new(2.0, 2.0, 2.0));
        two.append(&other);
        let last = two.vertices.len() as u32 - 8; // other's (0,0,0) corner is at (1,1,1): remap it onto cube's vertex 7
        for f in two.faces.iter_mut() {
            for i in f.iter_mut() {
                if *i == last {
                    *i = 7;
                }
            }
        }
        let t = topology(&two);
        assert_eq!(t.nonmanifold_vertices, 1);
        assert_eq!(t.components, 2);
        assert!(!t.watertight);
    }
}
