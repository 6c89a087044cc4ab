//! Mesh decimation by quadric-error half-edge collapse (Garland & Heckbert 1997), restricted to
//! existing vertices so that every template vertex is a full-mesh vertex.
//!
//! A collapse `w → x` removes `w` and moves its triangles onto `x`. Its cost is the quadric error
//! of `x` under the summed plane quadrics of `w` and `x` (normalised by the mean face area, so it
//! reads as a squared distance) plus `length_weight · |w − x|²`, which favours short edges and
//! so keeps the template's sampling roughly uniform (registration wants even coverage more than
//! fine detail in fingers and ears). Collapses are refused when they would break the manifold
//! (link condition), drop a vertex's valence below 3, flip or badly rotate a triangle, create a
//! sliver, or join two different body parts. The input must be a closed, consistently oriented
//! triangle mesh; the output is one too, with the same orientation.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use glam::{DVec3, Vec3};

use super::template::TemplatePoint;
use crate::geom::closest_point_on_triangle;

/// Knobs of [`decimate`].
#[derive(Clone, Debug, PartialEq)]
pub struct DecimateOptions {
    /// Stop when this many vertices remain.
    pub target_vertices: usize,
    /// Weight of the squared edge length in a collapse's cost (dimensionless).
    pub length_weight: f64,
    /// Largest rotation of a triangle's normal a collapse may cause (degrees).
    pub max_normal_change_deg: f64,
    /// Smallest triangle quality `4√3·area / Σ edge²` (1 for equilateral) a collapse may create.
    pub min_quality: f64,
    /// Largest vertex valence a collapse may create.
    pub max_valence: usize,
}

impl Default for DecimateOptions {
    fn default() -> Self {
        Self {
            target_vertices: 6000,
            length_weight: 0.5,
            max_normal_change_deg: 45.0,
            min_quality: 0.2,
            max_valence: 10,
        }
    }
}

/// Result of [`decimate`].
#[derive(Clone, Debug, PartialEq)]
pub struct Decimated {
    /// Full-mesh indices of the kept vertices, ascending: template vertex `i` is `kept[i]`.
    pub kept: Vec<u32>,
    /// Triangles in template indices, CCW as the input.
    pub triangles: Vec<[u32; 3]>,
    /// For every full-mesh vertex, the template vertex it was collapsed into (itself if kept).
    pub merged_into: Vec<u32>,
}

/// Why decimation could not run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecimateError {
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle} refers to vertex {vertex}, but the mesh has {count} vertices")]
    BadIndex {
        /// Triangle index.
        triangle: usize,
        /// The bad vertex index.
        vertex: u32,
        /// Number of vertices.
        count: usize,
    },
    /// Labels do not match the vertices.
    #[error("{labels} labels for {vertices} vertices")]
    LabelCount {
        /// Labels given.
        labels: usize,
        /// Vertices given.
        vertices: usize,
    },
}

/// Symmetric 4×4 plane quadric, upper triangle: a², ab, ac, ad, b², bc, bd, c², cd, d².
#[derive(Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    fn plane(n: DVec3, d: f64, weight: f64) -> Self {
        let (a, b, c) = (n.x, n.y, n.z);
        Self(
            [
                a * a,
                a * b,
                a * c,
                a * d,
                b * b,
                b * c,
                b * d,
                c * c,
                c * d,
                d * d,
            ]
            .map(|x| x * weight),
        )
    }

    fn add(&mut self, o: &Quadric) {
        for (a, b) in self.0.iter_mut().zip(o.0) {
            *a += b;
        }
    }

    fn eval_sum(&self, o: &Quadric, p: DVec3) -> f64 {
        let q: [f64; 10] = std::array::from_fn(|i| self.0[i] + o.0[i]);
        let (x, y, z) = (p.x, p.y, p.z);
        q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9]
    }
}

/// A candidate collapse in the priority queue (cheapest first).
struct Candidate {
    cost: f64,
    from: u32,
    to: u32,
    version: u32,
}

impl PartialEq for Candidate {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Candidate {}
impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Candidate {
    fn cmp(&self, other: &Self) -> Ordering {
        // Reversed for a min-heap; ties broken by index so the result is deterministic.
        other
            .cost
            .total_cmp(&self.cost)
            .then_with(|| other.from.cmp(&self.from))
            .then_with(|| other.to.cmp(&self.to))
    }
}

struct State<'a> {
    p: Vec<DVec3>,
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    vfaces: Vec<Vec<u32>>,
    quadric: Vec<Quadric>,
    alive: Vec<bool>,
    version: Vec<u32>,
    merged: Vec<u32>,
    labels: &'a [u8],
    area_scale: f64,
    opts: &'a DecimateOptions,
    min_normal_dot: f64,
}

fn face_normal(a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    (b - a).cross(c - a)
}

fn quality(a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let area2 = face_normal(a, b, c).length();
    let s = (b - a).length_squared() + (c - b).length_squared() + (a - c).length_squared();
    if s <= 0.0 {
        0.0
    } else {
        // 4√3·area / Σl² with area = area2 / 2.
        2.0 * 3f64.sqrt() * area2 / s
    }
}

impl State<'_> {
    fn neighbours(&self, v: u32, out: &mut Vec<u32>) {
        out.clear();
        for &f in &self.vfaces[v as usize] {
            for &u in &self.faces[f as usize] {
                if u != v && !out.contains(&u) {
                    out.push(u);
                }
            }
        }
    }

    /// Whether `w → x` keeps the mesh a good closed manifold.
    fn valid(&self, w: u32, x: u32, nw: &[u32], nx: &mut Vec<u32>) -> bool {
        if self.labels[w as usize] != self.labels[x as usize] {
            return false;
        }
        self.neighbours(x, nx);
        let mut common = 0;
        for &c in nw {
            if nx.contains(&c) {
                common += 1;
                // The two vertices opposite the edge lose one edge each.
                if self.vfaces[c as usize].len() < 4 {
                    return false;
                }
            }
        }
        if common != 2 {
            return false;
        }
        if nw.len() + nx.len() - 4 > self.opts.max_valence {
            return false;
        }
        let px = self.p[x as usize];
        for &f in &self.vfaces[w as usize] {
            let t = self.faces[f as usize];
            if t.contains(&x) {
                continue;
            }
            let [a, b, c] = t.map(|i| self.p[i as usize]);
            let moved = t.map(|i| if i == w { px } else { self.p[i as usize] });
            let n0 = face_normal(a, b, c);
            let n1 = face_normal(moved[0], moved[1], moved[2]);
            let (l0, l1) = (n0.length(), n1.length());
            if l1 <= 0.0 || l0 <= 0.0 || n0.dot(n1) < self.min_normal_dot * l0 * l1 {
                return false;
            }
            if quality(moved[0], moved[1], moved[2]) < self.opts.min_quality {
                return false;
            }
        }
        true
    }

    /// Cheapest valid collapse out of `w`.
    fn best(&self, w: u32, nw: &mut Vec<u32>, nx: &mut Vec<u32>) -> Option<(f64, u32)> {
        self.neighbours(w, nw);
        let pw = self.p[w as usize];
        let mut best: Option<(f64, u32)> = None;
        for &x in nw.iter() {
            if !self.valid(w, x, nw, nx) {
                continue;
            }
            let px = self.p[x as usize];
            let cost = self.quadric[w as usize].eval_sum(&self.quadric[x as usize], px)
                / self.area_scale
                + self.opts.length_weight * pw.distance_squared(px);
            if best.is_none_or(|(c, bx)| cost < c || (cost == c && x < bx)) {
                best = Some((cost, x));
            }
        }
        best
    }

    fn collapse(&mut self, w: u32, x: u32) {
        let fan = std::mem::take(&mut self.vfaces[w as usize]);
        for f in fan {
            let t = &mut self.faces[f as usize];
            if t.contains(&x) {
                self.face_alive[f as usize] = false;
                let others = *t;
                for v in others {
                    if v != w {
                        self.vfaces[v as usize].retain(|&g| g != f);
                    }
                }
            } else {
                for v in t.iter_mut() {
                    if *v == w {
                        *v = x;
                    }
                }
                self.vfaces[x as usize].push(f);
            }
        }
        self.alive[w as usize] = false;
        self.merged[w as usize] = x;
        let qw = self.quadric[w as usize];
        self.quadric[x as usize].add(&qw);
    }
}

/// Decimates a closed triangle mesh to `opts.target_vertices` vertices (or as far as the
/// constraints allow), keeping vertices at their original positions.
pub fn decimate(
    vertices: &[Vec3],
    triangles: &[[u32; 3]],
    labels: &[u8],
    opts: &DecimateOptions,
) -> Result<Decimated, DecimateError> {
    let n = vertices.len();
    if labels.len() != n {
        return Err(DecimateError::LabelCount {
            labels: labels.len(),
            vertices: n,
        });
    }
    for (ti, t) in triangles.iter().enumerate() {
        if let Some(&v) = t.iter().find(|&&v| v as usize >= n) {
            return Err(DecimateError::BadIndex {
                triangle: ti,
                vertex: v,
                count: n,
            });
        }
    }
    let p: Vec<DVec3> = vertices.iter().map(|v| v.as_dvec3()).collect();
    let mut vfaces = vec![Vec::new(); n];
    let mut quadric = vec![Quadric::default(); n];
    let mut total_area = 0.0;
    for (fi, t) in triangles.iter().enumerate() {
        let [a, b, c] = t.map(|i| p[i as usize]);
        let nrm = face_normal(a, b, c);
        let area = 0.5 * nrm.length();
        total_area += area;
        if let Some(unit) = nrm.try_normalize() {
            let q = Quadric::plane(unit, -unit.dot(a), area);
            for &v in t {
                quadric[v as usize].add(&q);
            }
        }
        for &v in t {
            vfaces[v as usize].push(fi as u32);
        }
    }
    let area_scale = (total_area / triangles.len().max(1) as f64).max(f64::MIN_POSITIVE);
    let mut st = State {
        p,
        faces: triangles.to_vec(),
        face_alive: vec![true; triangles.len()],
        vfaces,
        quadric,
        alive: (0..n).map(|_| true).collect(),
        version: vec![0; n],
        merged: (0..n as u32).collect(),
        labels,
        area_scale,
        opts,
        min_normal_dot: opts.max_normal_change_deg.to_radians().cos(),
    };
    for v in 0..n {
        if st.vfaces[v].is_empty() {
            st.alive[v] = false; // isolated vertices cannot be part of the template
        }
    }

    let mut heap = BinaryHeap::new();
    let (mut nw, mut nx, mut ring) = (Vec::new(), Vec::new(), Vec::new());
    for w in 0..n as u32 {
        if st.alive[w as usize] {
            if let Some((cost, to)) = st.best(w, &mut nw, &mut nx) {
                heap.push(Candidate {
                    cost,
                    from: w,
                    to,
                    version: 0,
                });
            }
        }
    }
    let mut remaining = st.alive.iter().filter(|&&a| a).count();
    while remaining > opts.target_vertices {
        let Some(c) = heap.pop() else { break };
        let (w, x) = (c.from, c.to);
        if !st.alive[w as usize] || c.version != st.version[w as usize] {
            continue;
        }
        st.neighbours(w, &mut nw);
        if !st.alive[x as usize] || !nw.contains(&x) || !st.valid(w, x, &nw, &mut nx) {
            // Stale: the neighbourhood changed since this entry was queued; re-queue `w`.
            st.version[w as usize] += 1;
            if let Some((cost, to)) = st.best(w, &mut nw, &mut nx) {
                heap.push(Candidate {
                    cost,
                    from: w,
                    to,
                    version: st.version[w as usize],
                });
            }
            continue;
        }
        st.collapse(w, x);
        remaining -= 1;
        st.neighbours(x, &mut ring);
        ring.push(x);
        for &v in &ring {
            st.version[v as usize] += 1;
            if let Some((cost, to)) = st.best(v, &mut nw, &mut nx) {
                heap.push(Candidate {
                    cost,
                    from: v,
                    to,
                    version: st.version[v as usize],
                });
            }
        }
    }

    let mut local = vec![u32::MAX; n];
    let mut kept = Vec::with_capacity(remaining);
    for (v, slot) in local.iter_mut().enumerate() {
        if st.alive[v] {
            *slot = kept.len() as u32;
            kept.push(v as u32);
        }
    }
    let triangles_out: Vec<[u32; 3]> = st
        .faces
        .iter()
        .zip(&st.face_alive)
        .filter(|(_, &a)| a)
        .map(|(t, _)| t.map(|v| local[v as usize]))
        .collect();
    let merged_into = (0..n)
        .map(|v| {
            let mut r = v as u32;
            // Collapse chains end at a live vertex; each step goes to a vertex alive at the time.
            for _ in 0..n {
                if st.alive[r as usize] || st.merged[r as usize] == r {
                    break;
                }
                r = st.merged[r as usize];
            }
            local[r as usize]
        })
        .map(|l| if l == u32::MAX { 0 } else { l })
        .collect();
    Ok(Decimated {
        kept,
        triangles: triangles_out,
        merged_into,
    })
}

/// Maps every full-mesh vertex onto the template: nearest point among the triangles around the
/// template vertex it was merged into (two rings, so the point stays on the same part of the
/// body even where surfaces touch, e.g. between the thighs).
pub fn map_full_to_template(
    full: &[Vec3],
    template_vertices: &[Vec3],
    template_triangles: &[[u32; 3]],
    merged_into: &[u32],
) -> Vec<TemplatePoint> {
    let m = template_vertices.len();
    let mut vfaces = vec![Vec::new(); m];
    for (fi, t) in template_triangles.iter().enumerate() {
        for &v in t {
            if let Some(list) = vfaces.get_mut(v as usize) {
                list.push(fi as u32);
            }
        }
    }
    let tv: Vec<DVec3> = template_vertices.iter().map(|v| v.as_dvec3()).collect();
    let mut cand: Vec<u32> = Vec::new();
    full.iter()
        .enumerate()
        .map(|(i, p)| {
            let r = merged_into.get(i).copied().unwrap_or(0);
            cand.clear();
            if let Some(fan) = vfaces.get(r as usize) {
                for &f in fan {
                    for &u in &template_triangles[f as usize] {
                        for &g in &vfaces[u as usize] {
                            if !cand.contains(&g) {
                                cand.push(g);
                            }
                        }
                    }
                }
            }
            if cand.is_empty() {
                cand.extend(0..template_triangles.len() as u32);
            }
            let q = p.as_dvec3();
            let mut best = (f64::INFINITY, 0u32, [1.0f64, 0.0, 0.0]);
            for &f in &cand {
                let [a, b, c] = template_triangles[f as usize].map(|v| tv[v as usize]);
                let (bary, d2) = closest_point_on_triangle(q, a, b, c);
                if d2 < best.0 || (d2 == best.0 && f < best.1) {
                    best = (d2, f, bary);
                }
            }
            TemplatePoint {
                vertex: r,
                triangle: best.1,
                bary: best.2.map(|x| x as f32),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A UV sphere: closed, CCW outward.
    fn sphere(rings: u32, segs: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let mut v = vec![Vec3::Y];
        for r in 1..rings {
            let th = std::f32::consts::PI * r as f32 / rings as f32;
            for s in 0..segs {
                let ph = std::f32::consts::TAU * s as f32 / segs as f32;
                v.push(Vec3::new(
                    th.sin() * ph.cos(),
                    th.cos(),
                    -th.sin() * ph.sin(),
                ));
            }
        }
        v.push(-Vec3::Y);
        let south = v.len() as u32 - 1;
        let idx = |r: u32, s: u32| 1 + (r - 1) * segs + s % segs;
        let mut t = Vec::new();
        for s in 0..segs {
            t.push([0, idx(1, s), idx(1, s + 1)]);
            t.push([south, idx(rings - 1, s + 1), idx(rings - 1, s)]);
        }
        for r in 1..rings - 1 {
            for s in 0..segs {
                t.push([idx(r, s), idx(r + 1, s), idx(r + 1, s + 1)]);
                t.push([idx(r, s), idx(r + 1, s + 1), idx(r, s + 1)]);
            }
        }
        (v, t)
    }

    fn signed_volume(v: &[Vec3], t: &[[u32; 3]]) -> f32 {
        t.iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| v[i as usize]);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn decimated_sphere_stays_closed_and_outward() {
        let (v, t) = sphere(40, 60);
        let labels = vec![0u8; v.len()];
        let opts = DecimateOptions {
            target_vertices: 500,
            ..Default::default()
        };
        let d = decimate(&v, &t, &labels, &opts).unwrap();
        assert_eq!(d.kept.len(), 500);
        // Closed genus-0 surface: F = 2V − 4, every directed edge once, its twin once.
        assert_eq!(d.triangles.len(), 2 * 500 - 4);
        let mut edges = std::collections::HashSet::new();
        for tri in &d.triangles {
            for k in 0..3 {
                assert!(
                    edges.insert((tri[k], tri[(k + 1) % 3])),
                    "duplicate directed edge"
                );
            }
        }
        for &(a, b) in &edges {
            assert!(edges.contains(&(b, a)), "open edge");
        }
        let tv: Vec<Vec3> = d.kept.iter().map(|&i| v[i as usize]).collect();
        let vol = signed_volume(&tv, &d.triangles);
        assert!(vol > 0.9 * signed_volume(&v, &t), "volume {vol}");
        let map = map_full_to_template(&v, &tv, &d.triangles, &d.merged_into);
        for (i, tp) in map.iter().enumerate() {
            let tri = d.triangles[tp.triangle as usize];
            let q: Vec3 = (0..3).map(|k| tv[tri[k] as usize] * tp.bary[k]).sum();
            assert!(
                q.distance(v[i]) < 0.05,
                "vertex {i} maps {} away",
                q.distance(v[i])
            );
        }
        for (ti, &full) in d.kept.iter().enumerate() {
            assert_eq!(d.merged_into[full as usize], ti as u32);
        }
    }

    #[test]
    fn labels_are_never_merged() {
        let (v, t) = sphere(20, 30);
        let labels: Vec<u8> = v.iter().map(|p| u8::from(p.x > 0.0)).collect();
        let d = decimate(
            &v,
            &t,
            &labels,
            &DecimateOptions {
                target_vertices: 100,
                ..Default::default()
            },
        )
        .unwrap();
        for (full, &tv) in d.merged_into.iter().enumerate() {
            assert_eq!(labels[full], labels[d.kept[tv as usize] as usize]);
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let v = vec![Vec3::ZERO; 3];
        let e = decimate(&v, &[[0, 1, 5]], &[0; 3], &DecimateOptions::default()).unwrap_err();
        assert!(matches!(e, DecimateError::BadIndex { vertex: 5, .. }));
        let e = decimate(&v, &[[0, 1, 2]], &[0; 2], &DecimateOptions::default()).unwrap_err();
        assert!(matches!(e, DecimateError::LabelCount { .. }));
    }
}
