//! The decimated registration template and its maps to and from the full body mesh.
//!
//! Every template vertex *is* a full-mesh vertex (`template_to_full`), so a template deformed by
//! registration can be compared with ground truth given in full-mesh indices, and a full-mesh
//! point maps onto the template through `full_to_template` (nearest template triangle and
//! barycentric coordinates, plus the template vertex the full vertex was collapsed into).

use glam::Vec3;

use crate::geom::TriMesh;

/// Where a full-mesh vertex lies on the template.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TemplatePoint {
    /// Template vertex the full vertex was merged into by decimation (the same part).
    pub vertex: u32,
    /// Template triangle holding the nearest point.
    pub triangle: u32,
    /// Barycentric coordinates of the nearest point in that triangle.
    pub bary: [f32; 3],
}

/// The registration template: a decimated rest body (default shape) with part labels.
#[derive(Clone, Debug, PartialEq)]
pub struct Template {
    /// Decimated rest mesh (template frame, metres), closed, CCW outward triangles.
    pub mesh: TriMesh,
    /// Part label of every template vertex (index into `part_names`).
    pub part_labels: Vec<u16>,
    /// Part names.
    pub part_names: Vec<String>,
    /// Full-mesh vertex index of every template vertex.
    pub template_to_full: Vec<u32>,
    /// Position of every full-mesh vertex on the template.
    pub full_to_template: Vec<TemplatePoint>,
}

impl Template {
    /// Number of template vertices.
    pub fn len(&self) -> usize {
        self.mesh.vertices.len()
    }

    /// True for an empty template.
    pub fn is_empty(&self) -> bool {
        self.mesh.vertices.is_empty()
    }

    /// Where full-mesh vertex `full` lies on the template (`None` beyond the full mesh).
    pub fn from_full(&self, full: usize) -> Option<TemplatePoint> {
        self.full_to_template.get(full).copied()
    }

    /// Position of a template point on `vertices` (the template's own rest positions, or a
    /// deformed copy with the same indexing). `None` if the point's triangle is out of range.
    pub fn position(&self, p: &TemplatePoint, vertices: &[Vec3]) -> Option<Vec3> {
        let t = self.mesh.triangles.get(p.triangle as usize)?;
        let mut acc = Vec3::ZERO;
        for (k, &i) in t.iter().enumerate() {
            acc += *vertices.get(i as usize)? * p.bary[k];
        }
        Some(acc)
    }

    /// The template's vertices taken from a full-mesh vertex array (another shape, or a posed
    /// body): `out[i] = full[template_to_full[i]]`. Indices beyond `full` give `Vec3::ZERO`.
    pub fn gather(&self, full: &[Vec3], out: &mut Vec<Vec3>) {
        out.clear();
        out.extend(
            self.template_to_full
                .iter()
                .map(|&i| full.get(i as usize).copied().unwrap_or(Vec3::ZERO)),
        );
    }

    /// The template mesh with vertex positions from a full-mesh vertex array.
    pub fn mesh_from_full(&self, full: &[Vec3]) -> TriMesh {
        let mut vertices = Vec::new();
        self.gather(full, &mut vertices);
        TriMesh {
            vertices,
            triangles: self.mesh.triangles.clone(),
        }
    }
}
