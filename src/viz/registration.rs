//! Logging of the registration (docs/design.md §7): the deformed template as a `Mesh3D` whose
//! triangles and correspondence colours are logged once (static) and whose vertex positions
//! are a partial update per frame, the deformed nodes, a subsample of correspondence lines,
//! the scan in correspondence colours, and the registration metrics.

use crate::body::Template;
use crate::preprocess::Scan;
use crate::register::{
    correspondence_colors, hit_position, scan_colors, RegistrationResult, TrackState,
};

/// The template's fixed parts: triangles and per-vertex correspondence colours.
#[derive(Clone, Debug)]
pub struct TemplateViz {
    /// Template triangles.
    pub triangles: Vec<[u32; 3]>,
    /// Correspondence colour of every template vertex (rest xyz → RGB).
    pub colors: Vec<[u8; 3]>,
}

impl TemplateViz {
    /// From a template.
    pub fn new(template: &Template) -> Self {
        Self {
            triangles: template.mesh.triangles.clone(),
            colors: correspondence_colors(template),
        }
    }

    /// The shipped body template (what the pipeline's registrar uses); `None` if the embedded
    /// body asset cannot be read.
    pub fn shipped() -> Option<Self> {
        match crate::deform::shipped::body_template() {
            Ok(t) => Some(Self::new(&t)),
            Err(e) => {
                tracing::warn!("no template for the viewer: {e}");
                None
            }
        }
    }
}

/// Numeric code of a tracking state for the `metrics/tracking_state` series:
/// 0 tracking, 1 cold start, 2 lost, 3 empty scan (kept state), 4 searching (a cold start
/// running in the background).
pub fn state_code(state: Option<TrackState>) -> f64 {
    match state {
        Some(TrackState::Tracking) => 0.0,
        Some(TrackState::Cold) => 1.0,
        Some(TrackState::Lost) => 2.0,
        Some(TrackState::Empty) | None => 3.0,
        Some(TrackState::Searching) => 4.0,
    }
}

/// What the registration layer logs per frame, for the sink to send.
pub struct RegistrationLog {
    /// Static template parts (sent once).
    pub template_static: Option<rerun::Mesh3D>,
    /// Vertex positions of the deformed template.
    pub template_positions: rerun::Mesh3D,
    /// Deformed nodes.
    pub nodes: rerun::Points3D,
    /// Correspondence line subsample.
    pub lines: rerun::LineStrips3D,
    /// Scan colours by correspondence (one per scan point), when the hits cover the scan.
    pub scan_colors: Option<Vec<[u8; 3]>>,
    /// `(name under metrics/, value)` pairs.
    pub scalars: Vec<(&'static str, f64)>,
}

/// Builds everything to log for one registered frame. `first` adds the static template parts;
/// `max_lines` caps the correspondence lines.
pub fn build(
    tv: &TemplateViz,
    scan: &Scan,
    r: &RegistrationResult,
    first: bool,
    max_lines: usize,
    node_radius_m: f32,
) -> RegistrationLog {
    let template_static = first.then(|| {
        rerun::Mesh3D::update_fields()
            .with_triangle_indices(
                tv.triangles
                    .iter()
                    .map(|t| rerun::components::TriangleIndices::from(*t)),
            )
            .with_vertex_colors(
                tv.colors
                    .iter()
                    .map(|c| rerun::Color::from_rgb(c[0], c[1], c[2])),
            )
    });
    let template_positions = rerun::Mesh3D::update_fields()
        .with_vertex_positions(r.vertices.iter().map(|v| v.to_array()));
    let nodes = rerun::Points3D::new(r.nodes.iter().map(|v| v.to_array()))
        .with_radii([node_radius_m])
        .with_colors([rerun::Color::from_rgb(250, 250, 250)]);
    let hits = &r.scan_to_template;
    let covered = hits.len() == scan.points.len() && !r.vertices.is_empty();
    let lines = if covered && max_lines > 0 {
        let step = hits.len().div_ceil(max_lines).max(1);
        let strips: Vec<[[f32; 3]; 2]> = hits
            .iter()
            .zip(&scan.points)
            .step_by(step)
            .map(|(h, p)| {
                [
                    p.to_array(),
                    hit_position(h, &tv.triangles, &r.vertices).to_array(),
                ]
            })
            .collect();
        rerun::LineStrips3D::new(strips)
            .with_radii([0.0006])
            .with_colors([rerun::Color::from_unmultiplied_rgba(255, 255, 255, 140)])
    } else {
        rerun::LineStrips3D::new(Vec::<[[f32; 3]; 2]>::new())
    };
    let scan_cols = covered.then(|| {
        let mut out = Vec::new();
        scan_colors(hits, &tv.triangles, &tv.colors, &mut out);
        out
    });
    let q = &r.quality;
    let e = &r.energy;
    let scalars = vec![
        ("energy/total", e.total() as f64),
        ("energy/scan_to_model", e.scan_to_model as f64),
        ("energy/model_to_scan", e.model_to_scan as f64),
        ("energy/arap", e.arap as f64),
        ("energy/volume", e.volume as f64),
        ("residual_mm/mean", q.mean_mm as f64),
        ("residual_mm/median", q.median_mm as f64),
        ("residual_mm/p95", q.p95_mm as f64),
        ("inlier_ratio", q.inlier_ratio as f64),
        ("iterations", r.iterations as f64),
        ("tracking_state", state_code(r.state)),
        ("latency_ms/register", r.timings.total_ms as f64),
    ];
    let mut scalars = scalars;
    if let Some(h) = r.subject_height_m {
        scalars.push(("subject_height_m", h as f64));
    }
    RegistrationLog {
        template_static,
        template_positions,
        nodes,
        lines,
        scan_colors: scan_cols,
        scalars,
    }
}
