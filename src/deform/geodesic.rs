//! Geodesic distances along the template's edge graph (Dijkstra), bounded: what node sampling
//! needs to reject a node whose support spans geodesically distant surface (paper supplement,
//! "Positioning of nodes": no two covered points more than 20 % of the diameter apart).
//!
//! Edge-graph distances overestimate true surface geodesics by a few per cent on a regular
//! triangulation; for a rejection threshold that is harmless and keeps it exact and cheap.

use crate::geom::TriMesh;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Vertex adjacency with edge lengths, CSR layout (shared with `eval::geodesic`).
#[derive(Clone, Debug)]
pub struct EdgeGraph {
    offsets: Vec<u32>,
    neighbours: Vec<(u32, f32)>,
}

impl EdgeGraph {
    /// Builds the graph from the triangles (indices already validated).
    pub fn new(mesh: &TriMesh) -> Self {
        let n = mesh.vertices.len();
        let mut edges: Vec<(u32, u32)> = Vec::with_capacity(mesh.triangles.len() * 6);
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if a != b {
                    edges.push((a, b));
                    edges.push((b, a));
                }
            }
        }
        edges.sort_unstable();
        edges.dedup();
        let mut offsets = vec![0u32; n + 1];
        for &(a, _) in &edges {
            offsets[a as usize + 1] += 1;
        }
        for i in 0..n {
            offsets[i + 1] += offsets[i];
        }
        let neighbours = edges
            .iter()
            .map(|&(a, b)| {
                let d = (mesh.vertices[a as usize] - mesh.vertices[b as usize]).length();
                (b, d)
            })
            .collect();
        Self {
            offsets,
            neighbours,
        }
    }

    /// Vertex count.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// True without vertices.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Neighbours of `v` with edge lengths.
    pub fn neighbours_of(&self, v: u32) -> &[(u32, f32)] {
        let a = self.offsets[v as usize] as usize;
        let b = self.offsets[v as usize + 1] as usize;
        &self.neighbours[a..b]
    }
}

/// A Dijkstra heap entry (distance, vertex), ordered as a min-heap on distance.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct Entry(pub f32, pub u32);

impl Eq for Entry {}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Entry {
    // Min-heap on distance.
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

/// Reusable Dijkstra buffers (one per thread); generation stamps avoid clearing per query.
pub(crate) struct DijkstraScratch {
    dist: Vec<f32>,
    seen: Vec<u32>,
    target: Vec<u32>,
    generation: u32,
    heap: BinaryHeap<Entry>,
}

impl DijkstraScratch {
    pub(crate) fn new(n: usize) -> Self {
        Self {
            dist: vec![f32::INFINITY; n],
            seen: vec![0; n],
            target: vec![0; n],
            generation: 0,
            heap: BinaryHeap::new(),
        }
    }

    fn next_generation(&mut self) -> u32 {
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.seen.fill(0);
            self.target.fill(0);
            self.generation = 1;
        }
        self.generation
    }
}

/// Runs Dijkstra from `source` until every vertex of `targets` is settled or the frontier
/// passes `limit`. Returns `Some(farthest target)` when all targets lie within `limit`,
/// `None` otherwise (including targets in another connected component).
pub(crate) fn reach_all_within(
    graph: &EdgeGraph,
    source: u32,
    targets: &[u32],
    limit: f32,
    s: &mut DijkstraScratch,
) -> Option<u32> {
    if s.dist.len() != graph.len() {
        *s = DijkstraScratch::new(graph.len());
    }
    let g = s.next_generation();
    let mut remaining = 0usize;
    for &t in targets {
        if s.target[t as usize] != g {
            s.target[t as usize] = g;
            remaining += 1;
        }
    }
    s.heap.clear();
    s.dist[source as usize] = 0.0;
    s.seen[source as usize] = g;
    s.heap.push(Entry(0.0, source));
    let mut farthest = source;
    // A settled vertex has `target` stamped g + 0 and `seen` g; mark settled by bumping its
    // target stamp so duplicates in the heap are skipped.
    while let Some(Entry(d, v)) = s.heap.pop() {
        if d > s.dist[v as usize] {
            continue;
        }
        if d > limit {
            return None;
        }
        if s.target[v as usize] == g {
            s.target[v as usize] = g.wrapping_sub(1);
            remaining -= 1;
            farthest = v;
            if remaining == 0 {
                return Some(farthest);
            }
        }
        for &(w, len) in graph.neighbours_of(v) {
            let nd = d + len;
            let wi = w as usize;
            if s.seen[wi] != g || nd < s.dist[wi] {
                s.seen[wi] = g;
                s.dist[wi] = nd;
                if nd <= limit {
                    s.heap.push(Entry(nd, w));
                }
            }
        }
    }
    if remaining == 0 {
        Some(farthest)
    } else {
        None
    }
}

/// Whether the geodesic spread (largest pairwise edge-graph distance) of `covered` stays
/// within `limit`, by a double sweep from `start` (a covered vertex): the second sweep starts
/// at the farthest covered vertex of the first. The double sweep is a lower bound of the
/// spread that is exact on path-like and convex patches, which is what node supports are.
pub(crate) fn spread_within(
    graph: &EdgeGraph,
    start: u32,
    covered: &[u32],
    limit: f32,
    s: &mut DijkstraScratch,
) -> bool {
    match reach_all_within(graph, start, covered, limit, s) {
        None => false,
        Some(far) => reach_all_within(graph, far, covered, limit, s).is_some(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    /// A strip of unit squares along x, two triangles each.
    fn strip(n: usize) -> TriMesh {
        let mut vertices = Vec::new();
        for i in 0..=n {
            vertices.push(Vec3::new(i as f32, 0.0, 0.0));
            vertices.push(Vec3::new(i as f32, 1.0, 0.0));
        }
        let mut triangles = Vec::new();
        for i in 0..n as u32 {
            let (a, b, c, d) = (2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1);
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
        TriMesh {
            vertices,
            triangles,
        }
    }

    #[test]
    fn spread_along_a_strip() {
        let m = strip(10);
        let g = EdgeGraph::new(&m);
        let mut s = DijkstraScratch::new(m.vertices.len());
        // Bottom vertices 0, 2, .., 10 (x = 0..5): spread 5.
        let covered: Vec<u32> = (0..=5).map(|i| 2 * i).collect();
        assert!(spread_within(&g, 4, &covered, 5.01, &mut s));
        assert!(!spread_within(&g, 4, &covered, 4.9, &mut s));
        assert_eq!(reach_all_within(&g, 0, &[20], 100.0, &mut s), Some(20));
    }

    #[test]
    fn disconnected_targets_are_out_of_reach() {
        let mut m = strip(2);
        let base = m.vertices.len() as u32;
        m.vertices.extend([
            Vec3::new(0.0, 5.0, 0.0),
            Vec3::new(1.0, 5.0, 0.0),
            Vec3::new(0.0, 6.0, 0.0),
        ]);
        m.triangles.push([base, base + 1, base + 2]);
        let g = EdgeGraph::new(&m);
        let mut s = DijkstraScratch::new(m.vertices.len());
        assert!(!spread_within(&g, 0, &[0, base], 1e9, &mut s));
    }
}
