//! The precomputed basis of one template: Φ at the vertices (sparse N×K), ∇Φ at the vertices
//! and at the nodes (docs/design.md §3 "Precompute, per template"). Computed in f64, stored in f32
//! for the per-frame products.

use super::csr::Csr;
use super::error::DeformError;
use super::grid::PointGrid;
use super::shape_functions::{shape_at, ShapeAt, Unsupported};
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// Default upper bound on the moment-matrix condition number (scaled local basis) that a
/// supported point may have. Measured on the shipped template with K = 300, r = 0.2 m: the
/// median vertex has ~40, the worst ~330. Supports that are one-sided (a vertex at a part
/// boundary seen only by nodes of its own part) reach 10³–10⁴; there the field extrapolates
/// and sparse-to-dense errors grow several-fold, so sampling adds nodes until every point is
/// below this bound.
pub const DEFAULT_MAX_CONDITION: f64 = 500.0;

/// The mesh-free deformation basis of one template (paper §3, eq. 2–5).
///
/// `D(x) = x + Σ_i Φ_i(x) u_i` at every template vertex is `rest + phi · U`; the Jacobian at
/// node i is `J_i = I + Σ_j u_j ∇Φ_j(q_i)ᵀ` from `grad_phi_nodes`.
#[derive(Clone, Debug)]
pub struct Basis {
    /// Node positions q_i (template frame, metres).
    pub nodes: Vec<Vec3>,
    /// Support radius r (metres), shared by all nodes.
    pub radius: f32,
    /// Template rest vertices (the evaluation points of `phi`).
    pub rest: Vec<Vec3>,
    /// Φ at the vertices, N×K.
    pub phi: Csr<f32>,
    /// Φᵀ, K×N, for ∂E/∂U = Φᵀ ∂E/∂V.
    pub phi_transpose: Csr<f32>,
    /// ∇Φ at the vertices, same pattern as `phi`.
    pub grad_phi_vertices: Csr<Vec3>,
    /// Φ at the nodes, K×K (for deformed node positions D(q_i)).
    pub phi_nodes: Csr<f32>,
    /// ∇Φ at the nodes, K×K: row i holds ∇Φ_j(q_i) for the nodes j supporting q_i.
    pub grad_phi_nodes: Csr<Vec3>,
    /// Moment-matrix condition number at each vertex.
    pub vertex_condition: Vec<f32>,
    /// Moment-matrix condition number at each node.
    pub node_condition: Vec<f32>,
}

/// Summary numbers of a basis (what `deformstream basis inspect` prints).
#[derive(Clone, Debug, PartialEq)]
pub struct BasisStats {
    /// Number of nodes K.
    pub nodes: usize,
    /// Number of template vertices N.
    pub vertices: usize,
    /// Support radius (metres).
    pub radius: f32,
    /// Supporting nodes per vertex: min, median, max.
    pub support_min: usize,
    /// Median supporting nodes per vertex.
    pub support_median: usize,
    /// Most supporting nodes of any vertex.
    pub support_max: usize,
    /// Mean supporting nodes per vertex (the mean row length of Φ).
    pub support_mean: f32,
    /// Worst moment-matrix condition number over the vertices, and which vertex.
    pub worst_vertex_condition: (f32, usize),
    /// Worst moment-matrix condition number over the nodes, and which node.
    pub worst_node_condition: (f32, usize),
    /// Median vertex condition number.
    pub median_vertex_condition: f32,
    /// Supporting nodes per node: min and max.
    pub node_support_min: usize,
    /// Most supporting nodes of any node.
    pub node_support_max: usize,
}

/// One evaluated row (for points that fail: the reason).
type RowResult = Result<ShapeAt, Unsupported>;

impl Basis {
    /// Precomputes Φ and ∇Φ of `nodes` with support `radius` at every `rest` vertex and at
    /// every node (f64, in parallel). Fails, naming the worst points, when any vertex or node
    /// is not supported by ≥ 4 nodes with a moment-matrix condition ≤ `max_condition`.
    pub fn build(
        rest: &[Vec3],
        nodes: &[Vec3],
        radius: f32,
        max_condition: f64,
    ) -> Result<Self, DeformError> {
        if rest.is_empty() {
            return Err(DeformError::BadTemplate("no vertices".into()));
        }
        if nodes.is_empty() {
            return Err(DeformError::Config("no nodes".into()));
        }
        if !(radius > 0.0 && radius.is_finite()) {
            return Err(DeformError::Config(format!(
                "support radius must be positive, got {radius}"
            )));
        }
        if rest.iter().chain(nodes).any(|p| !p.is_finite()) {
            return Err(DeformError::BadTemplate(
                "non-finite vertex or node coordinate".into(),
            ));
        }
        let r = radius as f64;
        let grid = PointGrid::new(nodes.iter().map(|p| p.as_dvec3()).collect(), r);
        let vertex_rows = eval_rows(&grid, rest, r);
        let node_rows = eval_rows(&grid, nodes, r);
        check_rows(&vertex_rows, rest, "vertex", max_condition)?;
        check_rows(&node_rows, nodes, "node", max_condition)?;
        let k = nodes.len();
        let (phi, grad_phi_vertices, vertex_condition) = assemble(&vertex_rows, k);
        let (phi_nodes, grad_phi_nodes, node_condition) = assemble(&node_rows, k);
        let phi_transpose = phi.transpose();
        Ok(Self {
            nodes: nodes.to_vec(),
            radius,
            rest: rest.to_vec(),
            phi,
            phi_transpose,
            grad_phi_vertices,
            phi_nodes,
            grad_phi_nodes,
            vertex_condition,
            node_condition,
        })
    }

    /// Number of nodes K.
    pub fn n_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// Number of template vertices N.
    pub fn n_vertices(&self) -> usize {
        self.rest.len()
    }

    /// Exact f64 shape functions and gradients at an arbitrary point (not cached): used for
    /// keypoints that are not vertices and by the tests.
    pub fn shape_at(&self, x: Vec3) -> Result<ShapeAt, DeformError> {
        let x = x.as_dvec3();
        let r = self.radius as f64;
        let mut nb: Vec<(u32, DVec3)> = self
            .nodes
            .iter()
            .enumerate()
            .map(|(i, q)| (i as u32, q.as_dvec3()))
            .filter(|(_, q)| (*q - x).length_squared() < r * r)
            .collect();
        let mut out = ShapeAt::default();
        shape_at(x, &mut nb, r, true, &mut out).map_err(|u| DeformError::Unsupported {
            x: x.x,
            y: x.y,
            z: x.z,
            count: u.count,
            condition: u.condition,
        })?;
        Ok(out)
    }

    /// Support counts and condition numbers.
    pub fn stats(&self) -> BasisStats {
        let mut counts: Vec<usize> = (0..self.phi.n_rows).map(|i| self.phi.row_len(i)).collect();
        counts.sort_unstable();
        let node_counts: Vec<usize> = (0..self.phi_nodes.n_rows)
            .map(|i| self.phi_nodes.row_len(i))
            .collect();
        let worst = |c: &[f32]| {
            c.iter().enumerate().fold(
                (0.0f32, 0usize),
                |acc, (i, &v)| if v > acc.0 { (v, i) } else { acc },
            )
        };
        let mut conds = self.vertex_condition.clone();
        conds.sort_by(f32::total_cmp);
        BasisStats {
            nodes: self.n_nodes(),
            vertices: self.n_vertices(),
            radius: self.radius,
            support_min: counts.first().copied().unwrap_or(0),
            support_median: counts.get(counts.len() / 2).copied().unwrap_or(0),
            support_max: counts.last().copied().unwrap_or(0),
            support_mean: self.phi.nnz() as f32 / self.n_vertices().max(1) as f32,
            worst_vertex_condition: worst(&self.vertex_condition),
            worst_node_condition: worst(&self.node_condition),
            median_vertex_condition: conds.get(conds.len() / 2).copied().unwrap_or(0.0),
            node_support_min: node_counts.iter().copied().min().unwrap_or(0),
            node_support_max: node_counts.iter().copied().max().unwrap_or(0),
        }
    }
}

/// Evaluates shape functions and gradients at each point, in parallel.
fn eval_rows(grid: &PointGrid, points: &[Vec3], r: f64) -> Vec<RowResult> {
    points
        .par_iter()
        .map_init(
            || Vec::with_capacity(64),
            |nb: &mut Vec<(u32, DVec3)>, p| {
                let x = p.as_dvec3();
                nb.clear();
                grid.for_each_within(x, r, |i, _| nb.push((i, grid.points()[i as usize])));
                let mut out = ShapeAt::default();
                shape_at(x, nb, r, true, &mut out).map(|()| out)
            },
        )
        .collect()
}

/// Fails with a description of the unsupported points when any row is missing or too badly
/// conditioned.
fn check_rows(
    rows: &[RowResult],
    points: &[Vec3],
    what: &str,
    max_condition: f64,
) -> Result<(), DeformError> {
    let bad: Vec<(usize, usize, f64)> = rows
        .iter()
        .enumerate()
        .filter_map(|(i, r)| match r {
            Ok(s) if s.condition <= max_condition => None,
            Ok(s) => Some((i, s.nodes.len(), s.condition)),
            Err(u) => Some((i, u.count, u.condition)),
        })
        .collect();
    if bad.is_empty() {
        return Ok(());
    }
    Err(DeformError::Uncovered(describe_uncovered(
        what,
        points,
        &bad,
        max_condition,
        None,
    )))
}

/// A human-readable account of unsupported points: how many, their bounding box, the worst
/// few with positions (and part names when known).
pub(crate) fn describe_uncovered(
    what: &str,
    points: &[Vec3],
    bad: &[(usize, usize, f64)],
    max_condition: f64,
    part_of: Option<&dyn Fn(usize) -> String>,
) -> String {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for &(i, _, _) in bad {
        if let Some(p) = points.get(i) {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
    }
    let mut worst: Vec<&(usize, usize, f64)> = bad.iter().collect();
    worst.sort_by(|a, b| a.1.cmp(&b.1).then(b.2.total_cmp(&a.2)));
    let examples: Vec<String> = worst
        .iter()
        .take(5)
        .map(|&&(i, count, cond)| {
            let p = points.get(i).copied().unwrap_or(Vec3::NAN);
            let part = part_of.map(|f| format!(" [{}]", f(i))).unwrap_or_default();
            format!(
                "{what} {i}{part} at ({:.3}, {:.3}, {:.3}) m: {count} nodes, condition {cond:.2e}",
                p.x, p.y, p.z
            )
        })
        .collect();
    format!(
        "{} {what}(s) not supported by ≥ 4 non-coplanar nodes with moment-matrix condition \
         ≤ {max_condition:.0e}, within x {:.3}..{:.3}, y {:.3}..{:.3}, z {:.3}..{:.3} m; worst: {}",
        bad.len(),
        lo.x,
        hi.x,
        lo.y,
        hi.y,
        lo.z,
        hi.z,
        examples.join("; ")
    )
}

/// Packs evaluated rows into f32 CSR matrices.
fn assemble(rows: &[RowResult], k: usize) -> (Csr<f32>, Csr<Vec3>, Vec<f32>) {
    let nnz: usize = rows
        .iter()
        .map(|r| r.as_ref().map_or(0, |s| s.nodes.len()))
        .sum();
    let mut phi = Csr::with_capacity(k, rows.len(), nnz);
    let mut grad = Csr::with_capacity(k, rows.len(), nnz);
    let mut cond = Vec::with_capacity(rows.len());
    let mut vals: Vec<f32> = Vec::new();
    let mut gvals: Vec<Vec3> = Vec::new();
    for r in rows {
        match r {
            Ok(s) => {
                vals.clear();
                vals.extend(s.phi.iter().map(|&v| v as f32));
                gvals.clear();
                gvals.extend(s.grad_phi.iter().map(|g| g.as_vec3()));
                phi.push_row(&s.nodes, &vals);
                grad.push_row(&s.nodes, &gvals);
                cond.push(s.condition as f32);
            }
            Err(_) => {
                phi.push_row(&[], &[]);
                grad.push_row(&[], &[]);
                cond.push(f32::INFINITY);
            }
        }
    }
    (phi, grad, cond)
}
