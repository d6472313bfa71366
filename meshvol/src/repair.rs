//! Mesh repair: merge duplicate vertices, drop unreferenced vertices, degenerate and duplicate faces, orient each
//! component consistently (outward for closed ones), and optionally keep only the largest component.

use std::collections::{HashMap, HashSet, VecDeque};

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::KnnIndex;
use serde::Serialize;

use crate::topology::{edge_groups, edge_uses};

/// Options of [`repair`].
#[derive(Debug, Clone, Copy)]
pub struct RepairOptions {
    /// Merge duplicate vertices (STL stores each face's corners separately, often rounded differently).
    pub merge_duplicate_vertices: bool,
    /// Vertices closer than this fraction of the bounding-box diagonal are duplicates; 0 merges only
    /// bit-identical ones. The default, 1e-6, is about ten times the rounding of single-precision files.
    pub merge_tolerance_rel: f64,
    /// Faces with less area than this (m²) are degenerate.
    pub min_face_area_m2: f64,
    /// Flip faces so that neighbours agree, and closed components face outward.
    pub orient: bool,
    /// Keep only the component with the most faces.
    pub keep_largest_component: bool,
    /// Close boundary loops of at most this many edges (0: leave holes open): a triangle for three edges, a fan
    /// around the loop's centroid for more.
    pub fill_holes_max_edges: usize,
}

impl Default for RepairOptions {
    fn default() -> Self {
        Self {
            merge_duplicate_vertices: true,
            merge_tolerance_rel: 1e-6,
            min_face_area_m2: 0.0,
            orient: true,
            keep_largest_component: false,
            fill_holes_max_edges: 0,
        }
    }
}

/// What [`repair`] changed.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct RepairReport {
    /// Vertices merged into an identical one.
    pub merged_vertices: usize,
    /// Unreferenced vertices removed.
    pub unreferenced_vertices: usize,
    /// Faces with a repeated corner or too little area removed.
    pub degenerate_faces: usize,
    /// Faces with the same corners as an earlier face removed.
    pub duplicate_faces: usize,
    /// Faces flipped to agree with their neighbours or to face outward.
    pub flipped_faces: usize,
    /// Faces removed with the smaller components.
    pub removed_component_faces: usize,
    /// Boundary loops closed.
    pub filled_holes: usize,
}

/// Repairs `mesh` in place and reports what changed.
pub fn repair(mesh: &mut TriangleMesh, options: &RepairOptions) -> RepairReport {
    let mut report = RepairReport::default();
    if options.merge_duplicate_vertices {
        let remap = merge_map(&mesh.vertices, options.merge_tolerance_rel);
        report.merged_vertices = remap.iter().enumerate().filter(|&(i, &r)| r as usize != i).count();
        mesh.faces.iter_mut().for_each(|f| *f = f.map(|i| remap[i as usize]));
    }
    let mut seen: HashSet<[u32; 3]> = HashSet::with_capacity(mesh.faces.len());
    let before = mesh.faces.len();
    let mut degenerate = 0;
    let vertices = &mesh.vertices;
    mesh.faces.retain(|f| {
        if f[0] == f[1] || f[1] == f[2] || f[0] == f[2] {
            degenerate += 1;
            return false;
        }
        let [a, b, c] = f.map(|i| vertices[i as usize]);
        if (b - a).cross(&(c - a)).norm() * 0.5 <= options.min_face_area_m2 && options.min_face_area_m2 > 0.0
        {
            degenerate += 1;
            return false;
        }
        let mut key = *f;
        key.sort_unstable();
        seen.insert(key)
    });
    report.degenerate_faces = degenerate;
    report.duplicate_faces = before - mesh.faces.len() - degenerate;
    if options.orient {
        report.flipped_faces = orient(mesh);
    }
    if options.keep_largest_component {
        report.removed_component_faces = keep_largest(mesh);
    }
    if options.fill_holes_max_edges >= 3 {
        report.filled_holes = fill_holes(mesh, options.fill_holes_max_edges);
    }
    report.unreferenced_vertices = compact(mesh);
    report
}

/// For each vertex, the smallest index of the vertices it merges with: bit-identical ones, and (with a
/// tolerance) those within `tol_rel` of the bounding-box diagonal, transitively.
fn merge_map(vertices: &[Point3<f64>], tol_rel: f64) -> Vec<u32> {
    let mut first: HashMap<[u64; 3], u32> = HashMap::with_capacity(vertices.len());
    let mut remap: Vec<u32> = vertices
        .iter()
        .enumerate()
        .map(|(i, v)| *first.entry([v.x.to_bits(), v.y.to_bits(), v.z.to_bits()]).or_insert(i as u32))
        .collect();
    if tol_rel <= 0.0 || vertices.is_empty() {
        return remap;
    }
    let (lo, hi) = vertices.iter().fold((vertices[0], vertices[0]), |(lo, hi), v| (lo.inf(v), hi.sup(v)));
    let tol = tol_rel * (hi - lo).norm();
    if tol.is_nan() || tol <= 0.0 {
        return remap;
    }
    // Neighbours within the tolerance, on the distinct positions only.
    let reps: Vec<u32> = (0..vertices.len() as u32).filter(|&i| remap[i as usize] == i).collect();
    let pts: Vec<Point3<f32>> = reps.iter().map(|&i| vertices[i as usize].cast::<f32>()).collect();
    let Ok(index) = KnnIndex::new(&pts) else { return remap };
    let mut parent: Vec<u32> = (0..reps.len() as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    for (k, p) in pts.iter().enumerate() {
        for nb in index.within(p, tol as f32) {
            let d = (vertices[reps[k] as usize] - vertices[reps[nb.index as usize] as usize]).norm();
            if d <= tol {
                let (a, b) = (find(&mut parent, k as u32), find(&mut parent, nb.index));
                if a != b {
                    parent[a.max(b) as usize] = a.min(b);
                }
            }
        }
    }
    let rep_of: Vec<u32> = (0..reps.len() as u32).map(|k| reps[find(&mut parent, k) as usize]).collect();
    let slot: HashMap<u32, usize> = reps.iter().enumerate().map(|(k, &i)| (i, k)).collect();
    for r in remap.iter_mut() {
        *r = rep_of[slot[r]];
    }
    remap
}

/// Face adjacency over edges shared by exactly two faces: (neighbour, this face runs the edge forward,
/// the neighbour runs it forward); and whether each face touches an edge not shared by exactly two faces.
#[allow(clippy::type_complexity)]
fn adjacency(mesh: &TriangleMesh) -> (Vec<Vec<(u32, bool, bool)>>, Vec<bool>) {
    let uses = edge_uses(mesh);
    let mut adj: Vec<Vec<(u32, bool, bool)>> = vec![Vec::with_capacity(3); mesh.faces.len()];
    let mut open = vec![false; mesh.faces.len()];
    for g in edge_groups(&uses) {
        if g.len() == 2 {
            adj[g[0].face as usize].push((g[1].face, g[0].forward, g[1].forward));
            adj[g[1].face as usize].push((g[0].face, g[1].forward, g[0].forward));
        } else {
            g.iter().for_each(|u| open[u.face as usize] = true);
        }
    }
    (adj, open)
}

/// Face components (breadth-first over the adjacency).
fn components(adj: &[Vec<(u32, bool, bool)>]) -> Vec<Vec<u32>> {
    let mut seen = vec![false; adj.len()];
    let mut out = Vec::new();
    for s in 0..adj.len() {
        if seen[s] {
            continue;
        }
        seen[s] = true;
        let mut comp = vec![s as u32];
        let mut q = VecDeque::from([s as u32]);
        while let Some(f) = q.pop_front() {
            for &(g, _, _) in &adj[f as usize] {
                if !seen[g as usize] {
                    seen[g as usize] = true;
                    comp.push(g);
                    q.push_back(g);
                }
            }
        }
        out.push(comp);
    }
    out
}

/// Breadth-first orientation: neighbours must run their shared edge in opposite directions. Then each closed
/// component with negative volume is flipped whole.
fn orient(mesh: &mut TriangleMesh) -> usize {
    let (adj, open) = adjacency(mesh);
    let mut flipped = vec![false; mesh.faces.len()];
    let comps = components(&adj);
    let mut visited = vec![false; mesh.faces.len()];
    for comp in &comps {
        let mut q = VecDeque::from([comp[0]]);
        visited[comp[0] as usize] = true;
        while let Some(f) = q.pop_front() {
            for &(g, f_fwd, g_fwd) in &adj[f as usize] {
                if visited[g as usize] {
                    continue;
                }
                visited[g as usize] = true;
                if (f_fwd ^ flipped[f as usize]) == (g_fwd ^ flipped[g as usize]) {
                    flipped[g as usize] = !flipped[g as usize];
                }
                q.push_back(g);
            }
        }
    }
    for (f, &fl) in flipped.iter().enumerate() {
        if fl {
            mesh.faces[f].swap(1, 2);
        }
    }
    for comp in &comps {
        if comp.iter().any(|&f| open[f as usize]) {
            continue;
        }
        let volume: f64 = comp
            .iter()
            .map(|&f| {
                let [a, b, c] = mesh.triangle(f as usize);
                a.coords.dot(&b.coords.cross(&c.coords))
            })
            .sum();
        if volume < 0.0 {
            for &f in comp {
                mesh.faces[f as usize].swap(1, 2);
                flipped[f as usize] = !flipped[f as usize];
            }
        }
    }
    flipped.iter().filter(|&&x| x).count()
}

/// Closes boundary loops of at most `max_edges` edges; loops through a vertex with several boundary successors
/// (pinched boundaries) are left open. New faces run each boundary edge against its face, so the orientation
/// stays consistent.
fn fill_holes(mesh: &mut TriangleMesh, max_edges: usize) -> usize {
    let uses = edge_uses(mesh);
    // For a boundary edge that its face runs x → y, the hole runs y → x.
    let mut succ: HashMap<u32, u32> = HashMap::new();
    let mut pinched: HashSet<u32> = HashSet::new();
    for g in edge_groups(&uses).filter(|g| g.len() == 1) {
        let (x, y) = if g[0].forward { (g[0].a, g[0].b) } else { (g[0].b, g[0].a) };
        if succ.insert(y, x).is_some() {
            pinched.insert(y);
        }
    }
    let mut visited: HashSet<u32> = HashSet::new();
    let mut starts: Vec<u32> = succ.keys().copied().collect();
    starts.sort_unstable();
    let mut filled = 0;
    for start in starts {
        if visited.contains(&start) {
            continue;
        }
        let mut lp = vec![start];
        let mut ok = !pinched.contains(&start);
        visited.insert(start);
        let mut cur = start;
        loop {
            let Some(&next) = succ.get(&cur) else {
                ok = false;
                break;
            };
            if next == start {
                break;
            }
            if !visited.insert(next) || pinched.contains(&next) || lp.len() > max_edges {
                ok = false;
                break;
            }
            lp.push(next);
            cur = next;
        }
        if !ok || lp.len() < 3 || lp.len() > max_edges {
            continue;
        }
        if lp.len() == 3 {
            mesh.faces.push([lp[0], lp[1], lp[2]]);
        } else {
            let centroid = lp.iter().fold(Point3::origin(), |c: Point3<f64>, &v| {
                c + mesh.vertices[v as usize].coords / lp.len() as f64
            });
            let c = mesh.vertices.len() as u32;
            mesh.vertices.push(centroid);
            for i in 0..lp.len() {
                mesh.faces.push([lp[i], lp[(i + 1) % lp.len()], c]);
            }
        }
        filled += 1;
    }
    filled
}

fn keep_largest(mesh: &mut TriangleMesh) -> usize {
    let comps = components(&adjacency(mesh).0);
    let Some(best) = comps.iter().max_by_key(|c| c.len()) else { return 0 };
    let keep: HashSet<u32> = best.iter().copied().collect();
    let before = mesh.faces.len();
    let mut i = 0u32;
    mesh.faces.retain(|_| {
        let k = keep.contains(&i);
        i += 1;
        k
    });
    before - mesh.faces.len()
}

/// Removes the components (over manifold edges) with fewer faces than `min_fraction` of the largest one's, and
/// the vertices left unused; returns the number of faces removed.
pub(crate) fn drop_small_components(mesh: &mut TriangleMesh, min_fraction: f64) -> usize {
    let comps = components(&adjacency(mesh).0);
    let largest = comps.iter().map(Vec::len).max().unwrap_or(0);
    let mut keep = vec![false; mesh.faces.len()];
    for c in comps.iter().filter(|c| c.len() as f64 >= min_fraction * largest as f64) {
        c.iter().for_each(|&f| keep[f as usize] = true);
    }
    let before = mesh.faces.len();
    let mut k = keep.into_iter();
    mesh.faces.retain(|_| k.next().unwrap_or(false));
    compact(mesh);
    before - mesh.faces.len()
}

/// Drops unreferenced vertices, renumbering faces; returns how many went.
fn compact(mesh: &mut TriangleMesh) -> usize {
    let before = mesh.vertices.len();
    remove_unused_vertices(mesh);
    before - mesh.vertices.len()
}

/// Drops the vertices no face uses, renumbering the faces; returns each old vertex's new index (`u32::MAX` for
/// the removed ones), for carrying per-vertex data along.
pub fn remove_unused_vertices(mesh: &mut TriangleMesh) -> Vec<u32> {
    let mut new_index = vec![u32::MAX; mesh.vertices.len()];
    let mut vertices = Vec::with_capacity(mesh.vertices.len());
    for f in mesh.faces.iter_mut() {
        for i in f.iter_mut() {
            if new_index[*i as usize] == u32::MAX {
                new_index[*i as usize] = vertices.len() as u32;
                vertices.push(mesh.vertices[*i as usize]);
            }
            *i = new_index[*i as usize];
        }
    }
    mesh.vertices = vertices;
    new_index
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topology::topology;
    use heapscan_pointcloud::nalgebra::Point3;

    /// A cube as STL stores it: every face with its own three corners.
    fn soup() -> TriangleMesh {
        let cube = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 2.0, 3.0));
        let mut m = TriangleMesh::default();
        for k in 0..cube.faces.len() {
            let base = m.vertices.len() as u32;
            m.vertices.extend(cube.triangle(k));
            m.faces.push([base, base + 1, base + 2]);
        }
        m
    }

    #[test]
    fn a_triangle_soup_becomes_a_closed_outward_cube() {
        let mut m = soup();
        assert!(!topology(&m).watertight);
        // Scramble: flip some faces, add a duplicate and a degenerate face.
        m.faces[3].swap(1, 2);
        m.faces[7].swap(0, 1);
        m.faces.push(m.faces[0]);
        m.faces.push([0, 0, 1]);
        let r = repair(&mut m, &RepairOptions::default());
        assert_eq!(r.merged_vertices, 36 - 8);
        // Corners rounded differently (as single-precision exporters do) still merge under the tolerance.
        let mut jittered = soup();
        jittered.vertices.iter_mut().enumerate().for_each(|(i, v)| v.x += (i % 3) as f64 * 1e-9);
        let r2 = repair(&mut jittered, &RepairOptions::default());
        assert_eq!(r2.merged_vertices, 36 - 8);
        let exact_only =
            repair(&mut soup(), &RepairOptions { merge_tolerance_rel: 0.0, ..Default::default() });
        assert_eq!(exact_only.merged_vertices, 36 - 8, "bit-identical corners merge without a tolerance");
        assert_eq!((r.duplicate_faces, r.degenerate_faces), (1, 1));
        assert_eq!(r.flipped_faces, 2);
        assert_eq!(m.vertices.len(), 8);
        let t = topology(&m);
        assert!(t.watertight, "{t:?}");
        assert!((m.signed_volume() - 6.0).abs() < 1e-12);
        // All inward: flipped back outward as a whole.
        m.faces.iter_mut().for_each(|f| f.swap(1, 2));
        let r = repair(&mut m, &RepairOptions::default());
        assert_eq!(r.flipped_faces, 12);
        assert!((m.signed_volume() - 6.0).abs() < 1e-12);
    }

    #[test]
    fn small_holes_are_closed_with_consistent_orientation() {
        let opts = RepairOptions { fill_holes_max_edges: 8, ..Default::default() };
        // A triangle missing: a 3-edge hole.
        let mut m = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        m.faces.remove(5);
        assert_eq!(repair(&mut m, &opts).filled_holes, 1);
        assert!(topology(&m).watertight);
        assert!((m.signed_volume() - 1.0).abs() < 1e-12);
        // A whole side missing: a 4-edge hole, fanned around its centre.
        let mut m = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(2.0, 1.0, 1.0));
        m.faces.drain(4..6);
        let r = repair(&mut m, &opts);
        assert_eq!(r.filled_holes, 1);
        assert!(topology(&m).watertight, "{:?}", topology(&m));
        assert!((m.signed_volume() - 2.0).abs() < 1e-12);
        // Holes larger than the limit stay open: bottom and one side gone leave one 6-edge hole.
        let mut m = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        m.faces =
            m.faces.iter().enumerate().filter(|(i, _)| ![0, 1, 4, 5].contains(i)).map(|(_, f)| *f).collect();
        assert_eq!(topology(&m).boundary_edges, 6);
        let r = repair(&mut m, &RepairOptions { fill_holes_max_edges: 4, ..Default::default() });
        assert_eq!(r.filled_holes, 0);
        assert!(!topology(&m).watertight);
    }

    #[test]
    fn keeps_the_largest_component() {
        let mut m = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        let small = TriangleMesh {
            vertices: vec![
                Point3::new(5.0, 0.0, 0.0),
                Point3::new(6.0, 0.0, 0.0),
                Point3::new(5.0, 1.0, 0.0),
            ],
            faces: vec![[0, 1, 2]],
        };
        m.append(&small);
        let r = repair(&mut m, &RepairOptions { keep_largest_component: true, ..Default::default() });
        assert_eq!((r.removed_component_faces, r.unreferenced_vertices), (1, 3));
        assert_eq!(m.faces.len(), 12);
    }
}
