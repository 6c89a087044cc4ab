//! The mesh-free MLS deformation basis (docs/design.md §3, paper §3–4 and supplement).
//!
//! K fixed nodes q_i around the template, one support radius r, and for every template vertex
//! the moving-least-squares shape functions Φ_i with their exact gradients. A deformation is
//! the K×3 matrix of nodal parameters U: the template deforms to D(v) = v + Φ(v)·U and the
//! Jacobian at node i is J_i = I + Σ_j u_j ∇Φ_j(q_i)ᵀ, on which the ARAP and volume
//! regularisers act.
//!
//! - [`nodes`]: node sampling (candidates, part/geodesic rejection, farthest-point sampling,
//!   coverage repair) and the node file format;
//! - [`shape_functions`]: Φ and ∇Φ at a point (f64);
//! - [`basis`]: the precomputed [`Basis`] of a template (sparse Φ, ∇Φ at vertices and nodes);
//! - [`field`]: applying U — deformed vertices, Jacobians, Φᵀ·g;
//! - [`regularisers`]: ARAP and volume energies with analytic gradients;
//! - [`densify`](mod@densify): sparse-to-dense from keypoints (paper eq. 12);
//! - [`cache`]: the on-disk cache of precomputed bases;
//! - [`shipped`]: the body template with its committed nodes (`default_basis`).
//!
//! Frame: the template frame (metres, Y up, feet on y = 0).

pub mod basis;
pub mod cache;
pub mod csr;
pub mod densify;
pub mod error;
pub mod field;
pub mod geodesic;
mod grid;
mod kernels;
mod linalg;
pub mod nodes;
pub mod regularisers;
mod scratch;
pub mod shape_functions;
pub mod shipped;

pub use basis::{Basis, BasisStats, DEFAULT_MAX_CONDITION};
pub use cache::{load_or_build, template_hash, BasisCache};
pub use csr::Csr;
pub use densify::{densify, DensifyConfig, DensifyResult, Keypoint};
pub use error::DeformError;
pub use nodes::{sample_nodes, NodeSamplingConfig, NodeSet, RejectionRule, SamplingTemplate};
pub use regularisers::RegulariserEnergy;
pub use shipped::{default_basis, ShippedBasis};
