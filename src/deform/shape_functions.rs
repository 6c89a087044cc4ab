//! MLS shape functions Φ_i(x) and their exact gradients ∇Φ_i(x) (paper eq. 2 and the
//! supplement's eq. "fullExpansion"; docs/design.md §3), evaluated in f64.
//!
//! Weight w_i(x) = (1 − ‖x − q_i‖²/r²)³ inside the support, linear basis p = [1, x, y, z],
//! moment matrix M(x) = Σ_i w_i(x) p(q_i) p(q_i)ᵀ and Φ_i(x) = p(x)ᵀ M(x)⁻¹ w_i(x) p(q_i).
//!
//! MLS with a complete linear basis is invariant under any invertible affine change of that
//! basis, so each point x₀ is evaluated in the basis p(y) = [1, (y − x₀)/r]: then p(x₀) = e₀,
//! ∂p/∂y_d = e_{d+1}/r and M is dimensionless, which keeps it well scaled in metres and makes
//! its condition number a property of the node layout alone (what the coverage test checks).
//! The basis centre x₀ is a constant when differentiating, so the gradient below is the
//! exact gradient of the same Φ:
//!
//! ∂_dΦ_i = ∂_d pᵀ M⁻¹ p_i w_i − pᵀ M⁻¹ (∂_d M) M⁻¹ p_i w_i + pᵀ M⁻¹ p_i ∂_d w_i,
//! with ∂_d w_i = −6 (x − q_i)_d (1 − d²/r²)²/r² and ∂_d M = Σ_i p_i p_iᵀ ∂_d w_i.

// Index loops below mirror the matrix formulas entry by entry.
#![allow(clippy::needless_range_loop)]

use super::linalg::{sym_condition4, sym_solve4, Mat4d};
use glam::DVec3;

/// Minimum number of supporting nodes for an invertible moment matrix (paper §3).
pub const MIN_SUPPORT: usize = 4;

/// The compactly supported weight w(d²) = (1 − d²/r²)³ for d < r, else 0 (paper eq. 1 as
/// docs/design.md §3 writes it, with r the support radius in metres).
#[inline]
pub fn weight(d2: f64, r2: f64) -> f64 {
    if d2 >= r2 {
        0.0
    } else {
        let s = 1.0 - d2 / r2;
        s * s * s
    }
}

/// ∇_x w for a node at q, given `x − q` (docs/design.md §3: −6 (x − q)(1 − d²/r²)²/r²).
#[inline]
pub fn weight_gradient(x_minus_q: DVec3, r2: f64) -> DVec3 {
    let d2 = x_minus_q.length_squared();
    if d2 >= r2 {
        DVec3::ZERO
    } else {
        let s = 1.0 - d2 / r2;
        x_minus_q * (-6.0 * s * s / r2)
    }
}

/// Shape functions of all nodes supporting one point.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShapeAt {
    /// Supporting node indices, increasing.
    pub nodes: Vec<u32>,
    /// Φ_i(x) for each supporting node.
    pub phi: Vec<f64>,
    /// ∇Φ_i(x) for each supporting node (empty when gradients were not asked for).
    pub grad_phi: Vec<DVec3>,
    /// Spectral condition number of M(x) in the scaled local basis (∞ when singular).
    pub condition: f64,
}

/// Why a point has no shape functions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Unsupported {
    /// Nodes within the radius.
    pub count: usize,
    /// Condition number of M (∞ when singular).
    pub condition: f64,
}

/// The moment matrix at x₀ in the scaled local basis, and the number of supporting nodes.
/// `neighbours` are (node index, node position) pairs with ‖q − x₀‖ < r.
pub fn moment_matrix(x0: DVec3, neighbours: &[(u32, DVec3)], radius: f64) -> Mat4d {
    let r2 = radius * radius;
    let mut m = [[0.0f64; 4]; 4];
    for &(_, q) in neighbours {
        let diff = q - x0;
        let w = weight(diff.length_squared(), r2);
        let p = [1.0, diff.x / radius, diff.y / radius, diff.z / radius];
        for a in 0..4 {
            for b in a..4 {
                m[a][b] += w * p[a] * p[b];
            }
        }
    }
    for a in 0..4 {
        for b in 0..a {
            m[a][b] = m[b][a];
        }
    }
    m
}

/// Condition number of M(x₀) in the scaled local basis (∞ for fewer than 4 nodes or a
/// singular layout).
pub fn moment_condition(x0: DVec3, neighbours: &[(u32, DVec3)], radius: f64) -> f64 {
    if neighbours.len() < MIN_SUPPORT {
        return f64::INFINITY;
    }
    sym_condition4(&moment_matrix(x0, neighbours, radius))
}

/// Evaluates Φ (and ∇Φ when `with_gradient`) at `x0` from its supporting nodes
/// (`neighbours`: node index and position, any order, all with ‖q − x₀‖ < r). Writes into
/// `out` (buffers reused). Fails when M(x₀) is singular or fewer than 4 nodes support x₀.
pub fn shape_at(
    x0: DVec3,
    neighbours: &mut [(u32, DVec3)],
    radius: f64,
    with_gradient: bool,
    out: &mut ShapeAt,
) -> Result<(), Unsupported> {
    neighbours.sort_unstable_by_key(|n| n.0);
    out.nodes.clear();
    out.phi.clear();
    out.grad_phi.clear();
    let count = neighbours.len();
    let m = moment_matrix(x0, neighbours, radius);
    let condition = if count < MIN_SUPPORT {
        f64::INFINITY
    } else {
        sym_condition4(&m)
    };
    out.condition = condition;
    if !condition.is_finite() {
        return Err(Unsupported { count, condition });
    }
    let gamma = sym_solve4(&m, [1.0, 0.0, 0.0, 0.0]).ok_or(Unsupported { count, condition })?;
    let r2 = radius * radius;
    let dot = |p: &[f64; 4], v: &[f64; 4]| p[0] * v[0] + p[1] * v[1] + p[2] * v[2] + p[3] * v[3];

    // ∂_d γ = M⁻¹ (∂_d p − ∂_d M γ), γ = M⁻¹ p(x₀) = M⁻¹ e₀.
    let mut dgamma = [[0.0f64; 4]; 3];
    if with_gradient {
        let mut dm = [[[0.0f64; 4]; 4]; 3];
        for &(_, q) in neighbours.iter() {
            let diff = q - x0;
            let dw = weight_gradient(-diff, r2);
            let p = [1.0, diff.x / radius, diff.y / radius, diff.z / radius];
            for (d, dmd) in dm.iter_mut().enumerate() {
                let g = dw[d];
                for a in 0..4 {
                    for b in 0..4 {
                        dmd[a][b] += g * p[a] * p[b];
                    }
                }
            }
        }
        for d in 0..3 {
            let mut rhs = [0.0f64; 4];
            rhs[d + 1] = 1.0 / radius;
            for (a, r) in rhs.iter_mut().enumerate() {
                *r -= dot(&dm[d][a], &gamma);
            }
            dgamma[d] = sym_solve4(&m, rhs).ok_or(Unsupported { count, condition })?;
        }
    }

    for &(idx, q) in neighbours.iter() {
        let diff = q - x0;
        let w = weight(diff.length_squared(), r2);
        let p = [1.0, diff.x / radius, diff.y / radius, diff.z / radius];
        let pg = dot(&p, &gamma);
        out.nodes.push(idx);
        out.phi.push(w * pg);
        if with_gradient {
            let dw = weight_gradient(-diff, r2);
            out.grad_phi.push(DVec3::new(
                dw.x * pg + w * dot(&p, &dgamma[0]),
                dw.y * pg + w * dot(&p, &dgamma[1]),
                dw.z * pg + w * dot(&p, &dgamma[2]),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<DVec3> {
        // A jittered lattice of nodes, 8 cm apart.
        let mut v = Vec::new();
        for i in -3..=3 {
            for j in -3..=3 {
                for k in -3..=3 {
                    let t = (i * 49 + j * 7 + k) as f64;
                    let jit = DVec3::new(t.sin(), (1.7 * t).cos(), (0.3 * t).sin()) * 0.015;
                    v.push(DVec3::new(i as f64, j as f64, k as f64) * 0.08 + jit);
                }
            }
        }
        v
    }

    fn neighbours(x: DVec3, nodes: &[DVec3], r: f64) -> Vec<(u32, DVec3)> {
        nodes
            .iter()
            .enumerate()
            .filter(|(_, q)| (**q - x).length() < r)
            .map(|(i, q)| (i as u32, *q))
            .collect()
    }

    #[test]
    fn linear_reproduction_and_gradient_identities() {
        let nodes = cloud();
        let r = 0.2;
        let mut out = ShapeAt::default();
        for x in [
            DVec3::ZERO,
            DVec3::new(0.05, -0.11, 0.07),
            DVec3::new(-0.13, 0.02, 0.1),
        ] {
            let mut nb = neighbours(x, &nodes, r);
            shape_at(x, &mut nb, r, true, &mut out).unwrap();
            let sum: f64 = out.phi.iter().sum();
            let lin: DVec3 = out
                .nodes
                .iter()
                .zip(&out.phi)
                .map(|(&i, &p)| nodes[i as usize] * p)
                .sum();
            let gsum: DVec3 = out.grad_phi.iter().copied().sum();
            assert!((sum - 1.0).abs() < 1e-12);
            assert!((lin - x).length() < 1e-12);
            assert!(gsum.length() < 1e-10);
            // Σ q_i ∇Φ_iᵀ = I
            for a in 0..3 {
                for b in 0..3 {
                    let s: f64 = out
                        .nodes
                        .iter()
                        .zip(&out.grad_phi)
                        .map(|(&i, g)| nodes[i as usize][a] * g[b])
                        .sum();
                    assert!((s - if a == b { 1.0 } else { 0.0 }).abs() < 1e-10);
                }
            }
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let nodes = cloud();
        let r = 0.2;
        let x = DVec3::new(0.031, -0.047, 0.018);
        let mut nb = neighbours(x, &nodes, r + 0.01);
        // Include nodes just outside r too: their weight and gradient are zero at x but they
        // enter the support under a finite-difference step; keep only those inside.
        nb.retain(|(_, q)| (*q - x).length() < r);
        let mut at = ShapeAt::default();
        shape_at(x, &mut nb, r, true, &mut at).unwrap();
        let h = 1e-6;
        for d in 0..3 {
            let mut e = DVec3::ZERO;
            e[d] = h;
            let eval = |y: DVec3| {
                let mut nb = neighbours(y, &nodes, r);
                let mut o = ShapeAt::default();
                shape_at(y, &mut nb, r, false, &mut o).unwrap();
                o
            };
            let (p, m) = (eval(x + e), eval(x - e));
            for (k, &i) in at.nodes.iter().enumerate() {
                let fp = p
                    .nodes
                    .iter()
                    .position(|&j| j == i)
                    .map_or(0.0, |t| p.phi[t]);
                let fm = m
                    .nodes
                    .iter()
                    .position(|&j| j == i)
                    .map_or(0.0, |t| m.phi[t]);
                let fd = (fp - fm) / (2.0 * h);
                assert!(
                    (fd - at.grad_phi[k][d]).abs() < 1e-6,
                    "node {i} axis {d}: {fd} vs {}",
                    at.grad_phi[k][d]
                );
            }
        }
    }

    #[test]
    fn coplanar_nodes_are_singular() {
        let nodes: Vec<DVec3> = (0..20)
            .map(|i| DVec3::new((i % 5) as f64 * 0.03, (i / 5) as f64 * 0.03, 0.0))
            .collect();
        let mut nb = neighbours(DVec3::new(0.05, 0.05, 0.0), &nodes, 0.2);
        let mut out = ShapeAt::default();
        let err = shape_at(DVec3::new(0.05, 0.05, 0.0), &mut nb, 0.2, true, &mut out).unwrap_err();
        assert_eq!(err.count, 20);
        assert!(err.condition.is_infinite() || err.condition > 1e12);
    }
}
