//! Node sampling (paper §4.4 "Node Sampling", supplement "Positioning of nodes";
//! docs/design.md §3): candidates on and below the template surface, rejection of candidates whose
//! support spans different body parts (or too much geodesic distance), farthest-point
//! sampling, then coverage repair until every vertex and every node is supported by ≥ 4
//! nodes with a well-conditioned moment matrix.
//!
//! Part rule. A partition of a connected mesh always has vertices on a part boundary whose
//! every supporting node also reaches the neighbouring part, so "support touches only one
//! part" cannot be met literally. We therefore reject a candidate whose support reaches two
//! parts that are **not adjacent** on the mesh (no edge joins them): a node may blend the
//! upper arm with the shoulder it is attached to, never the arm with the chest beside it in
//! the A-pose, or a hand with the thigh.

use super::basis::describe_uncovered;
use super::cache::template_hash;
use super::error::DeformError;
use super::geodesic::{spread_within, DijkstraScratch, EdgeGraph};
use super::grid::PointGrid;
use super::shape_functions::{moment_condition, MIN_SUPPORT};
use crate::geom::TriMesh;
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// How candidates whose support spans unrelated surface are rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RejectionRule {
    /// Part labels when the template has them, else the geodesic rule.
    Auto,
    /// Reject when the support reaches two parts that share no mesh edge.
    PartLabels,
    /// Reject when two covered vertices are farther apart along the surface than
    /// `geodesic_fraction` × the template diameter.
    Geodesic,
    /// Keep every candidate (plain farthest-point sampling; the paper's "Uniform" baseline).
    None,
}

/// Parameters of node sampling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeSamplingConfig {
    /// Number of nodes farthest-point sampling places before coverage repair (K).
    pub target_nodes: usize,
    /// Hard cap on K after coverage repair; more needed is an error.
    pub max_nodes: usize,
    /// Support radius r in metres.
    pub radius: f32,
    /// Largest moment-matrix condition number a covered point may have.
    pub max_condition: f64,
    /// Candidate rejection rule.
    pub rule: RejectionRule,
    /// Geodesic-spread limit as a fraction of the template diameter (bounding-box diagonal).
    pub geodesic_fraction: f32,
    /// Part rule: the most part-graph hops two parts reached by one node may be apart
    /// (1 = only parts that share an edge).
    pub max_part_hops: u8,

    /// Inward offsets of the candidate layers below each vertex, as fractions of r
    /// (0 = on the surface).
    pub depths: Vec<f32>,
    /// Candidate thinning: at most one candidate per cube of this edge, as a fraction of r.
    pub candidate_spacing: f32,
}

impl Default for NodeSamplingConfig {
    /// The paper's ablation optimum: K = 300 with r = 0.2 on its normalised body, which the
    /// reference code runs as r = 0.20 m on a 1.7 m body.
    fn default() -> Self {
        Self {
            target_nodes: 300,
            max_nodes: 600,
            radius: 0.20,
            max_condition: super::basis::DEFAULT_MAX_CONDITION,
            rule: RejectionRule::Auto,
            geodesic_fraction: 0.2,
            max_part_hops: 2,
            depths: vec![0.0, 0.1, 0.25, 0.5],
            candidate_spacing: 0.1,
        }
    }
}

/// A template as node sampling sees it.
#[derive(Clone, Copy, Debug)]
pub struct SamplingTemplate<'a> {
    /// The template mesh (template frame, metres).
    pub mesh: &'a TriMesh,
    /// Per-vertex part labels, if the template has a segmentation.
    pub part_labels: Option<&'a [u16]>,
    /// Names of the parts (indexed by label), for error messages.
    pub part_names: Option<&'a [String]>,
}

/// What node sampling did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SamplingReport {
    /// The rule that was applied.
    pub rule: String,
    /// Candidates generated (after thinning).
    pub candidates: usize,
    /// Candidates rejected by the rule (even relaxed).
    pub rejected: usize,
    /// Candidates that pass only the relaxed rule.
    pub relaxed_candidates: usize,
    /// Nodes placed by farthest-point sampling.
    pub fps_nodes: usize,
    /// Nodes added by coverage repair.
    pub repair_nodes: usize,
    /// Of those, nodes that pass only the relaxed rule (placed where no strict candidate
    /// could cover a vertex).
    pub relaxed_nodes: usize,
    /// Geodesic-spread limit in metres (geodesic rule only).
    pub geodesic_limit: Option<f32>,
}

/// A sampled node set and the template it belongs to.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeSet {
    /// Node positions q_i.
    pub nodes: Vec<Vec3>,
    /// Support radius r (metres).
    pub radius: f32,
    /// [`template_hash`] of the template the nodes were sampled for.
    pub template_hash: u64,
    /// Vertex count of that template.
    pub template_vertices: usize,
    /// The configuration used.
    pub config: NodeSamplingConfig,
    /// What sampling did.
    pub report: SamplingReport,
}

/// The JSON layout of a node file (`assets/deform/nodes_*.json`).
#[derive(Serialize, Deserialize)]
struct NodeFile {
    format: String,
    version: u32,
    template_hash: String,
    template_vertices: usize,
    radius: f32,
    config: NodeSamplingConfig,
    report: SamplingReport,
    nodes: Vec<[f32; 3]>,
}

/// Largest number of distinct part labels the part rule accepts.
const MAX_PARTS: usize = 1024;

/// Rejection levels of a candidate.
const LEVEL_STRICT: u8 = 0;
const LEVEL_RELAXED: u8 = 1;
const LEVEL_REJECTED: u8 = 2;

const NODE_FILE_FORMAT: &str = "deformstream-nodes";
const NODE_FILE_VERSION: u32 = 1;

impl NodeSet {
    /// Serialises to the node-file JSON.
    pub fn to_json(&self) -> String {
        let f = NodeFile {
            format: NODE_FILE_FORMAT.into(),
            version: NODE_FILE_VERSION,
            template_hash: format!("{:016x}", self.template_hash),
            template_vertices: self.template_vertices,
            radius: self.radius,
            config: self.config.clone(),
            report: self.report.clone(),
            nodes: self.nodes.iter().map(|p| p.to_array()).collect(),
        };
        serde_json::to_string_pretty(&f).unwrap_or_default()
    }

    /// Parses node-file JSON; `origin` names the source in errors.
    pub fn from_json(text: &str, origin: &Path) -> Result<Self, DeformError> {
        let bad = |message: String| DeformError::BadFile {
            path: origin.to_path_buf(),
            message,
        };
        let f: NodeFile =
            serde_json::from_str(text).map_err(|e| bad(format!("not a node file: {e}")))?;
        if f.format != NODE_FILE_FORMAT || f.version != NODE_FILE_VERSION {
            return Err(bad(format!(
                "expected format {NODE_FILE_FORMAT} version {NODE_FILE_VERSION}, got {} {}",
                f.format, f.version
            )));
        }
        let template_hash = u64::from_str_radix(&f.template_hash, 16)
            .map_err(|e| bad(format!("template_hash {:?}: {e}", f.template_hash)))?;
        if f.nodes.is_empty() {
            return Err(bad("no nodes".into()));
        }
        if !(f.radius > 0.0 && f.radius.is_finite()) {
            return Err(bad(format!("radius must be positive, got {}", f.radius)));
        }
        let nodes: Vec<Vec3> = f.nodes.iter().map(|a| Vec3::from_array(*a)).collect();
        if nodes.iter().any(|p| !p.is_finite()) {
            return Err(bad("non-finite node coordinate".into()));
        }
        Ok(Self {
            nodes,
            radius: f.radius,
            template_hash,
            template_vertices: f.template_vertices,
            config: f.config,
            report: f.report,
        })
    }

    /// Writes the node file.
    pub fn save(&self, path: &Path) -> Result<(), DeformError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| DeformError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        std::fs::write(path, self.to_json()).map_err(|source| DeformError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads a node file.
    pub fn load(path: &Path) -> Result<Self, DeformError> {
        let text = std::fs::read_to_string(path).map_err(|source| DeformError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text, path)
    }

    /// Fails unless these nodes were sampled for `mesh` (same vertex count and hash).
    pub fn check_template(&self, mesh: &TriMesh, origin: &Path) -> Result<(), DeformError> {
        let h = template_hash(mesh);
        if h != self.template_hash || mesh.vertices.len() != self.template_vertices {
            return Err(DeformError::BadFile {
                path: origin.to_path_buf(),
                message: format!(
                    "nodes were sampled for template {:016x} ({} vertices), this template is \
                     {h:016x} ({} vertices); rebuild them with `deformstream basis build`",
                    self.template_hash,
                    self.template_vertices,
                    mesh.vertices.len()
                ),
            });
        }
        Ok(())
    }
}

/// Validates the mesh and the labels.
fn check_template(t: &SamplingTemplate<'_>) -> Result<(), DeformError> {
    let n = t.mesh.vertices.len();
    if n == 0 {
        return Err(DeformError::BadTemplate("no vertices".into()));
    }
    if let Some(tri) = t
        .mesh
        .triangles
        .iter()
        .find(|tri| tri.iter().any(|&i| i as usize >= n))
    {
        return Err(DeformError::BadTemplate(format!(
            "triangle {tri:?} names a vertex ≥ {n}"
        )));
    }
    if t.mesh.vertices.iter().any(|v| !v.is_finite()) {
        return Err(DeformError::BadTemplate(
            "non-finite vertex coordinate".into(),
        ));
    }
    if let Some(l) = t.part_labels {
        if l.len() != n {
            return Err(DeformError::BadTemplate(format!(
                "{} part labels for {n} vertices",
                l.len()
            )));
        }
        // The part rule keeps a parts × parts hop table.
        if let Some(&big) = l.iter().find(|&&p| p as usize >= MAX_PARTS) {
            return Err(DeformError::BadTemplate(format!(
                "part label {big}: at most {MAX_PARTS} parts are supported"
            )));
        }
    }
    Ok(())
}

/// Candidate node positions: each vertex and points below it along the inward normal at the
/// configured depths, dropping a point that has crossed a thin part (some other surface
/// vertex nearer than 0.8 × its depth), thinned to one per cube of `candidate_spacing · r`.
fn candidates(mesh: &TriMesh, grid: &PointGrid, cfg: &NodeSamplingConfig) -> Vec<DVec3> {
    let r = cfg.radius as f64;
    let normals = mesh.vertex_normals();
    let raw: Vec<Vec<DVec3>> = mesh
        .vertices
        .par_iter()
        .zip(&normals)
        .map(|(v, n)| {
            let v = v.as_dvec3();
            let n = n.as_dvec3();
            let mut out = Vec::with_capacity(cfg.depths.len());
            for &f in &cfg.depths {
                let depth = f as f64 * r;
                if depth <= 0.0 {
                    out.push(v);
                    continue;
                }
                if n == DVec3::ZERO {
                    continue;
                }
                let c = v - n * depth;
                if grid.nearest_within(c, 0.8 * depth).is_none() {
                    out.push(c);
                }
            }
            out
        })
        .collect();
    let cell = (cfg.candidate_spacing as f64 * r).max(1e-6);
    let mut taken: HashMap<(i64, i64, i64), ()> = HashMap::new();
    let mut out = Vec::new();
    for c in raw.into_iter().flatten() {
        let key = (
            (c.x / cell).floor() as i64,
            (c.y / cell).floor() as i64,
            (c.z / cell).floor() as i64,
        );
        if taken.insert(key, ()).is_none() {
            out.push(c);
        }
    }
    out
}

/// Hop distances between parts in the part-adjacency graph (two parts are adjacent when a
/// mesh edge joins them): `hops[a * p + b]`, `u8::MAX` when unconnected.
fn part_hops(mesh: &TriMesh, labels: &[u16]) -> (usize, Vec<u8>) {
    let p = labels.iter().map(|&l| l as usize + 1).max().unwrap_or(1);
    let mut adj = vec![false; p * p];
    for t in &mesh.triangles {
        for k in 0..3 {
            let a = labels[t[k] as usize] as usize;
            let b = labels[t[(k + 1) % 3] as usize] as usize;
            adj[a * p + b] = true;
            adj[b * p + a] = true;
        }
    }
    let mut hops = vec![u8::MAX; p * p];
    for s in 0..p {
        hops[s * p + s] = 0;
        let mut frontier = vec![s];
        let mut d = 0u8;
        while !frontier.is_empty() && d < u8::MAX - 1 {
            d += 1;
            let mut next = Vec::new();
            for &a in &frontier {
                for b in 0..p {
                    if adj[a * p + b] && hops[s * p + b] == u8::MAX {
                        hops[s * p + b] = d;
                        next.push(b);
                    }
                }
            }
            frontier = next;
        }
    }
    (p, hops)
}

/// The effective rule for this template.
fn effective_rule(
    t: &SamplingTemplate<'_>,
    cfg: &NodeSamplingConfig,
) -> Result<RejectionRule, DeformError> {
    match (cfg.rule, t.part_labels.is_some()) {
        (RejectionRule::Auto, true) => Ok(RejectionRule::PartLabels),
        (RejectionRule::Auto, false) => Ok(RejectionRule::Geodesic),
        (RejectionRule::PartLabels, false) => Err(DeformError::Config(
            "rejection rule `part-labels` needs a template with part labels".into(),
        )),
        (rule, _) => Ok(rule),
    }
}

/// Coverage bookkeeping: for each evaluation point (vertices, then nodes as they are added)
/// the supporting node indices and the moment-matrix condition.
struct Coverage {
    points: Vec<DVec3>,
    support: Vec<Vec<u32>>,
    condition: Vec<f64>,
}

impl Coverage {
    fn is_bad(&self, i: usize, max_condition: f64) -> bool {
        let c = self.condition[i];
        self.support[i].len() < MIN_SUPPORT || c.is_nan() || c > max_condition
    }

    fn recompute(&mut self, i: usize, nodes: &[DVec3], r: f64) {
        let nb: Vec<(u32, DVec3)> = self.support[i]
            .iter()
            .map(|&j| (j, nodes[j as usize]))
            .collect();
        self.condition[i] = moment_condition(self.points[i], &nb, r);
    }
}

/// Samples nodes for a template (paper §4.4): candidates, rejection, farthest-point sampling
/// to `target_nodes`, then coverage repair until every vertex and node has ≥ 4 supporting
/// nodes with condition ≤ `max_condition`. A template that cannot be covered is an error
/// naming the uncovered vertices, their region and parts.
pub fn sample_nodes(
    t: &SamplingTemplate<'_>,
    cfg: &NodeSamplingConfig,
) -> Result<NodeSet, DeformError> {
    check_template(t)?;
    if !(cfg.radius > 0.0 && cfg.radius.is_finite()) {
        return Err(DeformError::Config(format!(
            "radius must be positive, got {}",
            cfg.radius
        )));
    }
    if cfg.target_nodes < MIN_SUPPORT || cfg.max_nodes < cfg.target_nodes {
        return Err(DeformError::Config(format!(
            "need 4 ≤ target_nodes ≤ max_nodes, got {} and {}",
            cfg.target_nodes, cfg.max_nodes
        )));
    }
    let mesh = t.mesh;
    let r = cfg.radius as f64;
    let rule = effective_rule(t, cfg)?;
    let vgrid = PointGrid::new(mesh.vertices.iter().map(|v| v.as_dvec3()).collect(), r);
    let cands = candidates(mesh, &vgrid, cfg);

    // Rejection, in two levels: a candidate passing the rule as configured is strict; one
    // that passes only the relaxed rule (one more part hop, or 1.5 × the geodesic limit) may
    // be used by coverage repair where no strict candidate can cover a vertex (the base of
    // the neck, where head, chest and both shoulders lie within one support radius).
    let geodesic_limit =
        (rule == RejectionRule::Geodesic).then(|| cfg.geodesic_fraction * mesh.diameter());
    let level: Vec<u8> = match rule {
        RejectionRule::PartLabels => {
            let labels = t.part_labels.unwrap_or(&[]);
            let (p, hops) = part_hops(mesh, labels);
            let max_hops = cfg.max_part_hops;
            cands
                .par_iter()
                .map_init(Vec::new, |seen: &mut Vec<u16>, &c| {
                    seen.clear();
                    let mut worst = 0u8;
                    let mut any = false;
                    vgrid.for_each_within(c, r, |i, _| {
                        any = true;
                        let l = labels[i as usize];
                        if !seen.contains(&l) {
                            for &s in seen.iter() {
                                worst = worst.max(hops[s as usize * p + l as usize]);
                            }
                            seen.push(l);
                        }
                    });
                    match (any, worst) {
                        (false, _) => LEVEL_REJECTED,
                        (true, h) if h <= max_hops => LEVEL_STRICT,
                        (true, h) if h <= max_hops.saturating_add(1) => LEVEL_RELAXED,
                        _ => LEVEL_REJECTED,
                    }
                })
                .collect()
        }
        RejectionRule::Geodesic => {
            let graph = EdgeGraph::new(mesh);
            let limit = geodesic_limit.unwrap_or(f32::INFINITY);
            cands
                .par_iter()
                .map_init(
                    || (DijkstraScratch::new(mesh.vertices.len()), Vec::new()),
                    |(scratch, covered): &mut (DijkstraScratch, Vec<u32>), &c| {
                        covered.clear();
                        let mut nearest = (u32::MAX, f64::INFINITY);
                        vgrid.for_each_within(c, r, |i, d2| {
                            covered.push(i);
                            if d2 < nearest.1 {
                                nearest = (i, d2);
                            }
                        });
                        if covered.is_empty() {
                            LEVEL_REJECTED
                        } else if spread_within(&graph, nearest.0, covered, limit, scratch) {
                            LEVEL_STRICT
                        } else if spread_within(&graph, nearest.0, covered, 1.5 * limit, scratch) {
                            LEVEL_RELAXED
                        } else {
                            LEVEL_REJECTED
                        }
                    },
                )
                .collect()
        }
        RejectionRule::None | RejectionRule::Auto => cands
            .par_iter()
            .map(|&c| {
                if vgrid.nearest_within(c, r).is_some() {
                    LEVEL_STRICT
                } else {
                    LEVEL_REJECTED
                }
            })
            .collect(),
    };
    let (accepted, relaxed): (Vec<DVec3>, Vec<bool>) = cands
        .iter()
        .zip(&level)
        .filter(|(_, &l)| l != LEVEL_REJECTED)
        .map(|(c, &l)| (*c, l == LEVEL_RELAXED))
        .unzip();
    let rejected = cands.len() - accepted.len();
    let relaxed_candidates = relaxed.iter().filter(|&&r| r).count();
    tracing::debug!(
        candidates = cands.len(),
        rejected,
        relaxed_candidates,
        rule = ?rule,
        "node candidates"
    );
    // Farthest-point sampling, started at the accepted candidate nearest the centroid.
    let centroid =
        mesh.vertices.iter().map(|v| v.as_dvec3()).sum::<DVec3>() / mesh.vertices.len() as f64;
    let mut min_d2: Vec<f64> = vec![f64::INFINITY; accepted.len()];
    let mut used = vec![false; accepted.len()];
    let first = accepted
        .iter()
        .enumerate()
        .filter(|(i, _)| !relaxed[*i])
        .min_by(|a, b| {
            (*a.1 - centroid)
                .length_squared()
                .total_cmp(&(*b.1 - centroid).length_squared())
        })
        .map_or(0, |(i, _)| i);
    let mut nodes: Vec<DVec3> = Vec::with_capacity(cfg.max_nodes);
    let add = |idx: usize, nodes: &mut Vec<DVec3>, min_d2: &mut [f64], used: &mut [bool]| {
        let q = accepted[idx];
        used[idx] = true;
        nodes.push(q);
        min_d2.par_iter_mut().zip(&accepted).for_each(|(m, c)| {
            let d = (*c - q).length_squared();
            if d < *m {
                *m = d;
            }
        });
    };
    let strict_count = accepted.len() - relaxed_candidates;
    if strict_count > 0 {
        add(first, &mut nodes, &mut min_d2, &mut used);
    }
    while nodes.len() < cfg.target_nodes.min(strict_count) {
        let next = min_d2
            .iter()
            .enumerate()
            .filter(|(i, _)| !used[*i] && !relaxed[*i])
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i);
        match next {
            Some(i) => add(i, &mut nodes, &mut min_d2, &mut used),
            None => break,
        }
    }
    let fps_nodes = nodes.len();

    // Coverage of vertices and nodes.
    let mut cov = Coverage {
        points: vgrid.points().to_vec(),
        support: vec![Vec::new(); mesh.vertices.len()],
        condition: vec![f64::INFINITY; mesh.vertices.len()],
    };
    let n_vertices = mesh.vertices.len();
    for q in nodes.clone() {
        cov.points.push(q);
        cov.support.push(Vec::new());
        cov.condition.push(f64::INFINITY);
    }
    let r2 = r * r;
    {
        let ngrid = PointGrid::new(nodes.clone(), r);
        let (pts, sup) = (&cov.points, &mut cov.support);
        sup.par_iter_mut().enumerate().for_each(|(i, s)| {
            ngrid.for_each_within(pts[i], r, |j, _| s.push(j));
            s.sort_unstable();
        });
    }
    let total = cov.points.len();
    let conds: Vec<f64> = (0..total)
        .into_par_iter()
        .map(|i| {
            let nb: Vec<(u32, DVec3)> = cov.support[i]
                .iter()
                .map(|&j| (j, nodes[j as usize]))
                .collect();
            moment_condition(cov.points[i], &nb, r)
        })
        .collect();
    cov.condition = conds;

    // Coverage repair: for the worst uncovered point, add the unused accepted candidate
    // within r that best conditions its moment matrix (ignoring candidates nearly on top of
    // an existing node, which would only duplicate it).
    let cgrid = PointGrid::new(accepted.clone(), r);
    let min_sep2 = (0.15 * r) * (0.15 * r);
    let mut hopeless = vec![false; total];
    let mut repair_nodes = 0usize;
    let mut relaxed_nodes = 0usize;
    loop {
        let worst = (0..cov.points.len())
            .filter(|&i| !hopeless[i] && cov.is_bad(i, cfg.max_condition))
            .min_by(|&a, &b| {
                cov.support[a]
                    .len()
                    .cmp(&cov.support[b].len())
                    .then(cov.condition[b].total_cmp(&cov.condition[a]))
                    .then(a.cmp(&b))
            });
        let Some(p) = worst else { break };
        if nodes.len() >= cfg.max_nodes {
            break;
        }
        let x = cov.points[p];
        let mut base: Vec<(u32, DVec3)> = cov.support[p]
            .iter()
            .map(|&j| (j, nodes[j as usize]))
            .collect();
        // Best strict and best relaxed candidate: (too close, cond, −fps distance, index).
        let mut best: [Option<(bool, f64, f64, usize)>; 2] = [None, None];
        cgrid.for_each_within(x, r, |ci, _| {
            let ci = ci as usize;
            if used[ci] {
                return;
            }
            let c = accepted[ci];
            base.push((u32::MAX, c));
            let cond = moment_condition(x, &base, r);
            base.pop();
            let key = (min_d2[ci] < min_sep2, cond, -min_d2[ci], ci);
            let slot = &mut best[usize::from(relaxed[ci])];
            if slot.is_none_or(|b| (key.0, key.1, key.2) < (b.0, b.1, b.2)) {
                *slot = Some(key);
            }
        });
        // A candidate helps when it raises a support below 4 or lowers the condition; prefer
        // a strict one.
        let helps = |b: &(bool, f64, f64, usize)| {
            cov.support[p].len() < MIN_SUPPORT || b.1 < cov.condition[p]
        };
        let choice = best[0]
            .filter(helps)
            .map(|b| (b.3, false))
            .or_else(|| best[1].filter(helps).map(|b| (b.3, true)));
        let Some((ci, is_relaxed)) = choice else {
            hopeless[p] = true;
            continue;
        };
        relaxed_nodes += usize::from(is_relaxed);
        add(ci, &mut nodes, &mut min_d2, &mut used);
        repair_nodes += 1;
        let j = (nodes.len() - 1) as u32;
        let q = nodes[j as usize];
        // The new node supports the points within r of it, and is an evaluation point itself.
        let mut touched: Vec<usize> = Vec::new();
        vgrid.for_each_within(q, r, |i, _| touched.push(i as usize));
        for (k, pt) in cov.points[n_vertices..].iter().enumerate() {
            if (*pt - q).length_squared() < r2 {
                touched.push(n_vertices + k);
            }
        }
        for &i in &touched {
            cov.support[i].push(j);
        }
        let own: Vec<u32> = nodes
            .iter()
            .enumerate()
            .filter(|(_, n)| (**n - q).length_squared() < r2)
            .map(|(k, _)| k as u32)
            .collect();
        cov.points.push(q);
        cov.support.push(own);
        cov.condition.push(f64::INFINITY);
        hopeless.push(false);
        touched.push(cov.points.len() - 1);
        for &i in &touched {
            cov.recompute(i, &nodes, r);
        }
    }

    let bad: Vec<(usize, usize, f64)> = (0..cov.points.len())
        .filter(|&i| cov.is_bad(i, cfg.max_condition))
        .map(|i| (i, cov.support[i].len(), cov.condition[i]))
        .collect();
    if !bad.is_empty() {
        let points: Vec<Vec3> = cov.points.iter().map(|p| p.as_vec3()).collect();
        let part_of = |i: usize| -> String {
            if i >= n_vertices {
                return "node".into();
            }
            match (t.part_labels, t.part_names) {
                (Some(l), names) => {
                    let label = l[i];
                    names
                        .and_then(|n| n.get(label as usize).cloned())
                        .unwrap_or_else(|| format!("part {label}"))
                }
                _ => "no part labels".into(),
            }
        };
        let why = if nodes.len() >= cfg.max_nodes {
            format!("node budget max_nodes = {} is spent", cfg.max_nodes)
        } else {
            format!("no unused candidate passing the {rule:?} rule can improve them")
        };
        return Err(DeformError::Uncovered(format!(
            "template cannot be covered with r = {:.3} m ({why}): {}",
            cfg.radius,
            describe_uncovered("point", &points, &bad, cfg.max_condition, Some(&part_of))
        )));
    }

    Ok(NodeSet {
        nodes: nodes.iter().map(|q| q.as_vec3()).collect(),
        radius: cfg.radius,
        template_hash: template_hash(mesh),
        template_vertices: mesh.vertices.len(),
        config: cfg.clone(),
        report: SamplingReport {
            rule: format!("{rule:?}"),
            candidates: cands.len(),
            rejected,
            relaxed_candidates,
            fps_nodes,
            repair_nodes,
            relaxed_nodes,
            geodesic_limit,
        },
    })
}
