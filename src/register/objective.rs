//! The data term of one frame (docs/design.md §5): correspondences in both directions, a
//! Geman-McClure kernel with a distance gate, and what the solvers need from them (per-vertex
//! weights and targets, the energy, Φᵀ of the gradient, the Gauss-Newton matrix Φᵀ W Φ).

use super::config::RegisterConfig;
use super::geometry::{ProcrustesAcc, RigidPose};
use super::visibility::ZBuffer;
use crate::camera::Intrinsics;
use crate::deform::Basis;
use crate::geom::vertex_normals_into;
use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// A k-d tree over a point set with the coordinates it was built from.
#[derive(Default)]
pub(crate) struct PointTree {
    pub tree: Option<ImmutableKdTree<f32, 3>>,
    coords: Vec<[f32; 3]>,
}

impl PointTree {
    /// Rebuilds the tree over `points` (reusing the coordinate buffer).
    pub fn rebuild(&mut self, points: &[Vec3]) {
        self.coords.clear();
        self.coords.extend(points.iter().map(|p| p.to_array()));
        self.tree = if self.coords.is_empty() {
            None
        } else {
            ImmutableKdTree::<f32, 3>::new_from_slice(&self.coords).ok()
        };
    }

    /// Nearest point: (index, squared distance); `(u32::MAX, inf)` for an empty tree.
    #[inline]
    pub fn nearest(&self, p: Vec3) -> (u32, f32) {
        match &self.tree {
            Some(t) => {
                let nn = t
                    .query(&p.to_array())
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                (nn.item, nn.distance)
            }
            None => (u32::MAX, f32::INFINITY),
        }
    }
}

/// Robust kernel ρ(e) = σ²e/(σ²+e) on a squared distance e, and its derivative dρ/de.
#[inline]
pub(crate) fn geman_mcclure(e: f32, sigma2: f32) -> (f32, f32) {
    let s = sigma2 + e;
    (sigma2 * e / s, sigma2 * sigma2 / (s * s))
}

/// Energy terms of one evaluation (weighted as in the objective).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct EnergyTerms {
    /// Λ₁ · mean robust scan→model term.
    pub scan_to_model: f32,
    /// Λ₁ · mean robust model→scan term.
    pub model_to_scan: f32,
    /// Λ₂ · mean ARAP over the nodes.
    pub arap: f32,
    /// Λ₃ · mean volume term over the nodes.
    pub volume: f32,
    /// λ_δ · mean ‖δU‖² over the nodes.
    pub delta_u: f32,
}

impl EnergyTerms {
    /// The total energy.
    pub fn total(&self) -> f32 {
        self.scan_to_model + self.model_to_scan + self.arap + self.volume + self.delta_u
    }

    /// The data part.
    pub fn data(&self) -> f32 {
        self.scan_to_model + self.model_to_scan
    }
}

/// Per-frame buffers of the data term, reused across iterations and frames.
#[derive(Default)]
pub(crate) struct DataTerm {
    /// Deformed template, canonical frame (rest + Φ·U).
    pub verts_c: Vec<Vec3>,
    /// Deformed template, camera frame.
    pub verts: Vec<Vec3>,
    /// Vertex normals, camera frame.
    pub normals: Vec<Vec3>,
    /// Visibility of each vertex.
    pub visible: Vec<bool>,
    /// Indices of every visible vertex: the vertices scan points are paired with.
    pub visible_all: Vec<u32>,
    /// The visible vertices of the model→scan term (all of `visible_all`).
    pub visible_idx: Vec<u32>,
    pub zbuffer: ZBuffer,
    pub template_tree: PointTree,
    /// Nearest vertex and squared distance of every scan point.
    pub s2m: Vec<(u32, f32)>,
    /// Nearest scan point and squared distance of every visible vertex (order of `visible_idx`).
    pub m2s: Vec<(u32, f32)>,
    /// Σ of pair weights at each vertex.
    pub weight: Vec<f32>,
    /// Σ weight·target at each vertex (camera frame).
    pub target: Vec<Vec3>,
    /// Vertices with weight > 0.
    pub active: Vec<u32>,
    /// Weighted data energy (s2m, m2s).
    pub energy: (f32, f32),
    /// Inliers of the scan→model direction (nearest-vertex distance within the gate).
    pub gated_s2m: usize,
    /// `template_tree` was built over all of this evaluation's vertices (not only the
    /// visible ones).
    pub tree_fresh: bool,
    /// Positions the template tree was built over when only the visible vertices are.
    tree_points: Vec<Vec3>,
}

/// Nearest-neighbour pairs of both directions: (vertex, d²) per scan point and (scan point,
/// d²) per visible vertex.
pub(crate) type Pairs<'a> = (&'a [(u32, f32)], &'a [(u32, f32)]);

/// A previous evaluation's visibility: (`visible_idx`, `visible_all`).
pub(crate) type Visibility<'a> = (&'a [u32], &'a [u32]);

/// The inputs of one frame the data term refers to.
pub(crate) struct FrameData<'a> {
    /// The scan points of the scan→model term (all of them, or an even subsample).
    pub points: &'a [Vec3],
    /// Every scan point (what `tree` indexes).
    pub all_points: &'a [Vec3],
    pub tree: &'a PointTree,
    pub camera: &'a Intrinsics,
    /// Points of other people in view ([`crate::preprocess::Scan::occluders`]): template
    /// vertices behind them are hidden.
    pub occluders: &'a [Vec3],
}

impl DataTerm {
    /// Deforms (`verts_c` must already hold rest + Φ·U), poses, finds visibility and
    /// correspondences in both directions and accumulates weights and energy.
    pub fn evaluate(
        &mut self,
        frame: &FrameData<'_>,
        pose: &RigidPose,
        triangles: &[[u32; 3]],
        cfg: &RegisterConfig,
        reuse_visibility: Option<Visibility<'_>>,
        reuse_pairs: Option<Pairs<'_>>,
    ) {
        let n = self.verts_c.len();
        self.verts.clear();
        self.verts
            .extend(self.verts_c.iter().map(|&v| pose.apply(v)));
        match reuse_visibility {
            Some((idx, all)) => {
                self.visible_idx.clear();
                self.visible_idx.extend_from_slice(idx);
                self.visible_all.clear();
                self.visible_all.extend_from_slice(all);
            }
            None => {
                vertex_normals_into(&self.verts, triangles, &mut self.normals);
                self.zbuffer.visible_vertices(
                    (&self.verts, &self.normals, triangles),
                    frame.occluders,
                    frame.camera,
                    cfg.zbuffer_downscale,
                    cfg.zbuffer_tolerance_m,
                    &mut self.visible,
                );
                self.take_visibility();
            }
        }
        match reuse_pairs {
            Some((s2m, m2s))
                if s2m.len() == frame.points.len() && m2s.len() == self.visible_idx.len() =>
            {
                // The previous evaluation's pairs, distances updated (an upper bound of the
                // nearest-neighbour energy, so a step accepted on it lowers the true energy).
                let verts = &self.verts;
                self.s2m.clear();
                self.s2m
                    .extend(frame.points.iter().zip(s2m).map(|(p, &(vi, _))| {
                        match verts.get(vi as usize) {
                            Some(v) => (vi, p.distance_squared(*v)),
                            None => (u32::MAX, f32::INFINITY),
                        }
                    }));
                self.m2s.clear();
                self.m2s
                    .extend(self.visible_idx.iter().zip(m2s).map(|(&vi, &(si, _))| {
                        match frame.all_points.get(si as usize) {
                            Some(q) => (si, q.distance_squared(verts[vi as usize])),
                            None => (u32::MAX, f32::INFINITY),
                        }
                    }));
                self.tree_fresh = false;
            }
            _ => {
                // A scan point is an image of visible surface: it pairs with a visible vertex
                // (all of them when nothing passed the test, e.g. a pose far off).
                let visible_only = !self.visible_all.is_empty();
                self.tree_fresh = !visible_only;
                let Self {
                    verts,
                    visible_all: all,
                    visible_idx,
                    template_tree,
                    tree_points,
                    s2m,
                    m2s,
                    ..
                } = self;
                // The template tree's build is sequential: the model→scan queries (on the
                // scan's tree) run beside it, and both directions share the cores after.
                rayon::join(
                    || {
                        if visible_only {
                            tree_points.clear();
                            tree_points.extend(all.iter().map(|&i| verts[i as usize]));
                            template_tree.rebuild(tree_points);
                        } else {
                            template_tree.rebuild(verts);
                        }
                        let tt = &*template_tree;
                        frame
                            .points
                            .par_iter()
                            .map(|&p| match tt.nearest(p) {
                                (j, d2) if visible_only && j != u32::MAX => (all[j as usize], d2),
                                nn => nn,
                            })
                            .collect_into_vec(s2m);
                    },
                    || {
                        visible_idx
                            .par_iter()
                            .map(|&i| frame.tree.nearest(verts[i as usize]))
                            .collect_into_vec(m2s);
                    },
                );
            }
        }
        self.weight.clear();
        self.weight.resize(n, 0.0);
        self.target.clear();
        self.target.resize(n, Vec3::ZERO);
        let sigma2 = cfg.robust_sigma_m * cfg.robust_sigma_m;
        let gate2 = cfg.gate_m * cfg.gate_m;
        let rho_gate = geman_mcclure(gate2, sigma2).0;
        let mut e_s2m = 0.0f64;
        let ws = cfg.w_scan_to_model / frame.points.len().max(1) as f32;
        let mut gated = 0;
        for (p, &(vi, d2)) in frame.points.iter().zip(&self.s2m) {
            if vi == u32::MAX || d2 > gate2 {
                e_s2m += rho_gate as f64;
                continue;
            }
            gated += 1;
            let (rho, w) = geman_mcclure(d2, sigma2);
            e_s2m += rho as f64;
            self.weight[vi as usize] += ws * w;
            self.target[vi as usize] += *p * (ws * w);
        }
        let mut e_m2s = 0.0f64;
        let wm = cfg.w_model_to_scan / self.visible_idx.len().max(1) as f32;
        for (&vi, &(si, d2)) in self.visible_idx.iter().zip(&self.m2s) {
            if si == u32::MAX || d2 > gate2 {
                e_m2s += rho_gate as f64;
                continue;
            }
            let (rho, w) = geman_mcclure(d2, sigma2);
            e_m2s += rho as f64;
            self.weight[vi as usize] += wm * w;
            self.target[vi as usize] += frame.all_points[si as usize] * (wm * w);
        }
        self.active.clear();
        self.active
            .extend((0..n as u32).filter(|&i| self.weight[i as usize] > 0.0));
        self.gated_s2m = gated;
        self.energy = (ws * e_s2m as f32, wm * e_m2s as f32);
    }

    /// `visible_all` and `visible_idx` from `visible` as a fresh visibility test derives them
    /// (for reuse of a test made outside [`DataTerm::evaluate`]).
    pub fn take_visibility(&mut self) {
        self.visible_all.clear();
        self.visible_all
            .extend((0..self.visible.len() as u32).filter(|&i| self.visible[i as usize]));
        self.visible_idx.clone_from(&self.visible_all);
    }

    /// Weighted Procrustes pairs (canonical deformed vertex → its mean camera target).
    pub fn procrustes(&self) -> ProcrustesAcc {
        let mut acc = ProcrustesAcc::default();
        for &i in &self.active {
            let i = i as usize;
            let w = self.weight[i];
            acc.add(self.verts_c[i], self.target[i] / w, w);
        }
        acc
    }

    /// ∂E_data/∂V_c in the canonical frame for the IRLS weights of the last evaluation, given
    /// the (possibly updated) pose: `2 s² W_i (v_c,i − â_i)` with `â_i = pose⁻¹(target/W)`.
    /// Also returns the quadratic model's energy at the current vertices.
    pub fn canonical_gradient(&self, pose: &RigidPose, grad: &mut Vec<Vec3>) -> f32 {
        grad.clear();
        grad.resize(self.verts_c.len(), Vec3::ZERO);
        let s2 = pose.scale * pose.scale;
        let mut e = 0.0f64;
        for &i in &self.active {
            let i = i as usize;
            let w = self.weight[i];
            let a = pose.inverse_apply(self.target[i] / w);
            let r = self.verts_c[i] - a;
            grad[i] = r * (2.0 * s2 * w);
            e += (s2 * w * r.length_squared()) as f64;
        }
        e as f32
    }

    /// `M = Σ_i W_i φ_i φ_iᵀ` (K×K, row-major) over the active vertices, times `scale`.
    pub fn normal_matrix(&self, basis: &Basis, scale: f32, m: &mut Vec<f32>) {
        let k = basis.n_nodes();
        m.clear();
        m.resize(k * k, 0.0);
        for &i in &self.active {
            let w = self.weight[i as usize] * scale;
            let (cols, vals) = basis.phi.row(i as usize);
            for (a, (&ca, &va)) in cols.iter().zip(vals).enumerate() {
                let wa = w * va;
                let row = &mut m[ca as usize * k..(ca as usize + 1) * k];
                for (&cb, &vb) in cols[a..].iter().zip(&vals[a..]) {
                    row[cb as usize] += wa * vb;
                }
            }
        }
        // Mirror the upper triangle (columns were ascending within each row of Φ).
        for r in 0..k {
            for c in 0..r {
                m[r * k + c] = m[c * k + r];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 5×5-vertex square sheet at depth `z` in front of the camera, its triangles wound to
    /// face the camera (`toward`) or away from it; vertex indices start at `first`.
    fn sheet(z: f32, toward: bool, first: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let n = 5u32;
        let verts = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f32, (i / n) as f32);
                Vec3::new(-0.1 + 0.05 * x, -0.1 + 0.05 * y, z)
            })
            .collect();
        let mut tris = Vec::new();
        for y in 0..n - 1 {
            for x in 0..n - 1 {
                let (a, b, c, d) = (
                    y * n + x,
                    y * n + x + 1,
                    (y + 1) * n + x,
                    (y + 1) * n + x + 1,
                );
                // (b − a) × (c − a) is +Z (away from the camera at the origin).
                let (t0, t1) = if toward {
                    ([a, c, b], [b, c, d])
                } else {
                    ([a, b, c], [b, d, c])
                };
                tris.push(t0.map(|i| i + first));
                tris.push(t1.map(|i| i + first));
            }
        }
        (verts, tris)
    }

    /// Scan points just behind the far side of a body are nearer to its hidden vertices than
    /// to the visible ones; they pair with visible vertices only.
    #[test]
    fn scan_points_pair_only_with_visible_vertices() {
        let (mut verts, mut tris) = sheet(1.0, true, 0);
        let (back, back_tris) = sheet(1.1, false, verts.len() as u32);
        let n_front = verts.len() as u32;
        verts.extend(back);
        tris.extend(back_tris);
        let points: Vec<Vec3> = (0..20)
            .map(|i| Vec3::new(-0.08 + 0.008 * i as f32, 0.01, 1.12))
            .collect();
        let mut tree = PointTree::default();
        tree.rebuild(&points);
        let camera = Intrinsics::KINECT_V1;
        let frame = FrameData {
            points: &points,
            all_points: &points,
            tree: &tree,
            camera: &camera,
            occluders: &[],
        };
        let pairs = || {
            let cfg = RegisterConfig::default();
            let mut term = DataTerm {
                verts_c: verts.clone(),
                ..DataTerm::default()
            };
            term.evaluate(&frame, &RigidPose::default(), &tris, &cfg, None, None);
            assert_eq!(term.visible_all, (0..n_front).collect::<Vec<_>>());
            assert!(term.s2m.iter().all(|&(_, d2)| d2 <= 0.2 * 0.2));
            term.s2m.iter().map(|&(v, _)| v).collect::<Vec<_>>()
        };
        assert!(pairs().iter().all(|&v| v < n_front));
        // Over every vertex the hidden sheet, 2 cm away, is nearer than the visible one (12
        // cm): what the pairs would be without the visibility test.
        let nearest = |p: Vec3| {
            (0..verts.len())
                .min_by(|&a, &b| {
                    p.distance_squared(verts[a])
                        .total_cmp(&p.distance_squared(verts[b]))
                })
                .unwrap() as u32
        };
        assert!(points.iter().all(|&p| nearest(p) >= n_front));
    }
}
