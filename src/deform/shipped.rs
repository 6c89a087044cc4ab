//! The shipped basis: the body engineer's registration template with the nodes committed in
//! `assets/deform/nodes_k300_r0.20.json` (written by `deformstream basis build`, embedded here
//! so every run, from any working directory, uses the same basis).

use super::basis::Basis;
use super::cache::{load_or_build, BasisCache};
use super::error::DeformError;
use super::nodes::NodeSet;
use crate::body::{BodyModel, Template};
use std::path::Path;

/// Repository path of the committed node file.
pub const SHIPPED_NODES_FILE: &str = "assets/deform/nodes_k300_r0.20.json";

const SHIPPED_NODES_JSON: &str = include_str!("../../assets/deform/nodes_k300_r0.20.json");

/// The repository path `deformstream basis build` writes for K nodes of radius r.
pub fn shipped_nodes_file_name(k: usize, radius: f32) -> String {
    format!("assets/deform/nodes_k{k}_r{radius:.2}.json")
}

/// The body's registration template (default shape, rest pose, template frame).
pub fn body_template() -> Result<Template, DeformError> {
    let model = BodyModel::load_default()
        .map_err(|e| DeformError::BadTemplate(format!("shipped body asset: {e}")))?;
    Ok(model.template().clone())
}

/// The committed nodes of the shipped template.
pub fn shipped_nodes() -> Result<NodeSet, DeformError> {
    NodeSet::from_json(SHIPPED_NODES_JSON, Path::new(SHIPPED_NODES_FILE))
}

/// The shipped template, its nodes and its basis.
#[derive(Clone, Debug)]
pub struct ShippedBasis {
    /// The body's registration template.
    pub template: Template,
    /// The committed nodes.
    pub nodes: NodeSet,
    /// The precomputed basis (Φ, ∇Φ) of those nodes on the template.
    pub basis: Basis,
}

/// Loads the shipped template and nodes and builds (or loads from `cache`) their basis.
/// Fails if the committed nodes were sampled for another template (the body asset changed:
/// rebuild them with `deformstream basis build`).
pub fn default_basis(cache: Option<&BasisCache>) -> Result<ShippedBasis, DeformError> {
    let template = body_template()?;
    let nodes = shipped_nodes()?;
    nodes.check_template(&template.mesh, Path::new(SHIPPED_NODES_FILE))?;
    let basis = load_or_build(
        &template.mesh.vertices,
        &nodes.nodes,
        nodes.radius,
        nodes.config.max_condition,
        cache,
    )?;
    Ok(ShippedBasis {
        template,
        nodes,
        basis,
    })
}
