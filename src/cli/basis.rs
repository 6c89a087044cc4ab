//! `deformstream basis`: build and inspect the mesh-free deformation basis (docs/design.md §3).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use deformstream::deform::{
    self, Basis, BasisCache, NodeSamplingConfig, NodeSet, RejectionRule, SamplingTemplate,
};
use deformstream::TriMesh;
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `deformstream basis`.
#[derive(Args, Debug)]
pub struct BasisArgs {
    #[command(subcommand)]
    command: BasisCommand,
}

#[derive(Subcommand, Debug)]
enum BasisCommand {
    /// Sample deformation nodes for a template and write them as a node file (JSON).
    ///
    /// Without TEMPLATE this samples the shipped body template (with its part labels) and
    /// writes assets/deform/nodes_k<K>_r<R>.json, the file the library embeds.
    Build {
        /// Template mesh (PLY). Default: the shipped body template.
        template: Option<PathBuf>,
        #[command(flatten)]
        sampling: SamplingFlags,
        /// Output node file. Default: assets/deform/nodes_k<K>_r<R>.json for the shipped
        /// template, <TEMPLATE>.nodes.json otherwise.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Print the basis of a template: K, r, supporting nodes per vertex, moment-matrix
    /// conditioning; optionally log nodes and supports to a rerun recording.
    Inspect {
        /// Template mesh (PLY). Default: the shipped body template and its committed nodes.
        template: Option<PathBuf>,
        /// Node file for TEMPLATE (default: <TEMPLATE>.nodes.json if it exists, else nodes
        /// are sampled now with the sampling flags).
        #[arg(long, value_name = "FILE")]
        nodes: Option<PathBuf>,
        #[command(flatten)]
        sampling: SamplingFlags,
        /// Save the template coloured by support count, the nodes and their support spheres
        /// to this rerun recording (.rrd).
        #[arg(long, value_name = "FILE.rrd")]
        rrd: Option<PathBuf>,
        /// Skip the on-disk basis cache.
        #[arg(long)]
        no_cache: bool,
    },
}

/// Node sampling parameters (defaults: the paper's K = 300, r = 0.2 m).
#[derive(Args, Debug, Clone)]
struct SamplingFlags {
    /// Nodes placed by farthest-point sampling (K); coverage repair may add a few.
    #[arg(long = "num-nodes", short = 'k', default_value_t = NodeSamplingConfig::default().target_nodes)]
    num_nodes: usize,
    /// Support radius r in metres.
    #[arg(long, short = 'r', default_value_t = NodeSamplingConfig::default().radius)]
    radius: f32,
    /// Candidate rejection rule (auto: part labels when the template has them, else geodesic).
    #[arg(long, value_enum, default_value_t = RuleArg::Auto)]
    rule: RuleArg,
    /// Part rule: most part-graph hops between two parts one node may reach.
    #[arg(long, default_value_t = NodeSamplingConfig::default().max_part_hops)]
    max_part_hops: u8,
    /// Geodesic rule: limit on the geodesic spread of a support, as a fraction of the template
    /// diameter.
    #[arg(long, default_value_t = NodeSamplingConfig::default().geodesic_fraction)]
    geodesic_fraction: f32,
    /// Largest moment-matrix condition number a covered point may have.
    #[arg(long, default_value_t = NodeSamplingConfig::default().max_condition)]
    max_condition: f64,
    /// Hard cap on the node count after coverage repair.
    #[arg(long, default_value_t = NodeSamplingConfig::default().max_nodes)]
    max_nodes: usize,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum RuleArg {
    Auto,
    PartLabels,
    Geodesic,
    None,
}

impl SamplingFlags {
    fn config(&self) -> NodeSamplingConfig {
        NodeSamplingConfig {
            target_nodes: self.num_nodes,
            max_nodes: self.max_nodes.max(self.num_nodes),
            radius: self.radius,
            max_condition: self.max_condition,
            rule: match self.rule {
                RuleArg::Auto => RejectionRule::Auto,
                RuleArg::PartLabels => RejectionRule::PartLabels,
                RuleArg::Geodesic => RejectionRule::Geodesic,
                RuleArg::None => RejectionRule::None,
            },
            geodesic_fraction: self.geodesic_fraction,
            max_part_hops: self.max_part_hops,
            ..NodeSamplingConfig::default()
        }
    }
}

/// A template with optional part labels, loaded from a PLY file or the shipped body.
pub(crate) struct LoadedTemplate {
    pub(crate) mesh: TriMesh,
    pub(crate) part_labels: Option<Vec<u16>>,
    pub(crate) part_names: Option<Vec<String>>,
    /// "the shipped body template" or the file name.
    pub(crate) origin: String,
}

impl LoadedTemplate {
    pub(crate) fn load(path: Option<&Path>) -> anyhow::Result<Self> {
        match path {
            None => {
                let t = deform::shipped::body_template()?;
                Ok(Self {
                    mesh: t.mesh,
                    part_labels: Some(t.part_labels),
                    part_names: Some(t.part_names),
                    origin: "the shipped body template".into(),
                })
            }
            Some(p) => Ok(Self {
                mesh: deformstream::io::ply::read_mesh(p)
                    .with_context(|| format!("reading template {}", p.display()))?,
                part_labels: None,
                part_names: None,
                origin: p.display().to_string(),
            }),
        }
    }

    pub(crate) fn sampling(&self) -> SamplingTemplate<'_> {
        SamplingTemplate {
            mesh: &self.mesh,
            part_labels: self.part_labels.as_deref(),
            part_names: self.part_names.as_deref(),
        }
    }
}

/// The default node file next to a template.
fn sidecar(template: &Path) -> PathBuf {
    let mut s = template.as_os_str().to_owned();
    s.push(".nodes.json");
    PathBuf::from(s)
}

fn spinner(msg: String) -> ProgressBar {
    let pb = ProgressBar::new_spinner();
    pb.set_style(
        ProgressStyle::with_template("{spinner} {msg} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    pb.set_message(msg);
    pb.enable_steady_tick(std::time::Duration::from_millis(120));
    pb
}

/// Samples nodes with a spinner, naming the template in errors.
pub(crate) fn sample(t: &LoadedTemplate, cfg: &NodeSamplingConfig) -> anyhow::Result<NodeSet> {
    let pb = spinner(format!(
        "sampling {} nodes (r = {} m) on {}",
        cfg.target_nodes, cfg.radius, t.origin
    ));
    let res = deform::sample_nodes(&t.sampling(), cfg);
    pb.finish_and_clear();
    res.with_context(|| format!("sampling nodes on {}", t.origin))
}

/// Loads the nodes for a template: an explicit file, the shipped nodes for the shipped
/// template, a sidecar file, or freshly sampled ones.
pub(crate) fn nodes_for(
    t: &LoadedTemplate,
    template: Option<&Path>,
    nodes: Option<&Path>,
    sampling: Option<&NodeSamplingConfig>,
) -> anyhow::Result<(NodeSet, String)> {
    let from_file = |p: &Path| -> anyhow::Result<(NodeSet, String)> {
        let n = NodeSet::load(p)?;
        n.check_template(&t.mesh, p)?;
        Ok((n, p.display().to_string()))
    };
    if let Some(p) = nodes {
        return from_file(p);
    }
    match template {
        None => Ok((
            deform::shipped::shipped_nodes()?,
            deform::shipped::SHIPPED_NODES_FILE.into(),
        )),
        Some(tp) => {
            let side = sidecar(tp);
            if side.is_file() {
                return from_file(&side);
            }
            let cfg = sampling.cloned().unwrap_or_default();
            tracing::info!("no node file {}; sampling nodes now", side.display());
            Ok((sample(t, &cfg)?, "sampled now".into()))
        }
    }
}

/// Runs `deformstream basis`.
pub fn run(args: BasisArgs) -> anyhow::Result<()> {
    match args.command {
        BasisCommand::Build {
            template,
            sampling,
            out,
        } => build(template.as_deref(), &sampling, out),
        BasisCommand::Inspect {
            template,
            nodes,
            sampling,
            rrd,
            no_cache,
        } => inspect(
            template.as_deref(),
            nodes.as_deref(),
            &sampling,
            rrd,
            no_cache,
        ),
    }
}

fn build(
    template: Option<&Path>,
    flags: &SamplingFlags,
    out: Option<PathBuf>,
) -> anyhow::Result<()> {
    let t = LoadedTemplate::load(template)?;
    let cfg = flags.config();
    let t0 = Instant::now();
    let nodes = sample(&t, &cfg)?;
    let elapsed = t0.elapsed().as_secs_f64();
    let out = match (out, template) {
        (Some(o), _) => o,
        (None, None) => PathBuf::from(deform::shipped::shipped_nodes_file_name(
            cfg.target_nodes,
            cfg.radius,
        )),
        (None, Some(tp)) => sidecar(tp),
    };
    nodes.save(&out)?;
    let rep = &nodes.report;
    outln!(
        "{}: {} nodes (FPS {} + repair {}, {} of them relaxed), r = {} m, rule {}; \
         {} candidates, {} rejected, {} only relaxed; {:.2} s",
        t.origin,
        nodes.nodes.len(),
        rep.fps_nodes,
        rep.repair_nodes,
        rep.relaxed_nodes,
        nodes.radius,
        rep.rule,
        rep.candidates,
        rep.rejected,
        rep.relaxed_candidates,
        elapsed
    );
    outln!("wrote {}", out.display());
    Ok(())
}

fn inspect(
    template: Option<&Path>,
    nodes_path: Option<&Path>,
    flags: &SamplingFlags,
    rrd: Option<PathBuf>,
    no_cache: bool,
) -> anyhow::Result<()> {
    let t = LoadedTemplate::load(template)?;
    let cfg = flags.config();
    let (nodes, nodes_origin) = nodes_for(&t, template, nodes_path, Some(&cfg))?;
    let cache = if no_cache {
        None
    } else {
        BasisCache::from_env()
    };
    let t0 = Instant::now();
    let basis = deform::load_or_build(
        &t.mesh.vertices,
        &nodes.nodes,
        nodes.radius,
        nodes.config.max_condition,
        cache.as_ref(),
    )
    .with_context(|| format!("building the basis of {}", t.origin))?;
    let build_ms = t0.elapsed().as_secs_f64() * 1e3;
    let s = basis.stats();
    let part = |v: usize| -> String {
        match (&t.part_labels, &t.part_names) {
            (Some(l), Some(n)) => l
                .get(v)
                .and_then(|&p| n.get(p as usize))
                .map(|n| format!(" [{n}]"))
                .unwrap_or_default(),
            _ => String::new(),
        }
    };
    let at = |p: glam::Vec3| format!("({:.3}, {:.3}, {:.3})", p.x, p.y, p.z);
    let mut conds = basis.vertex_condition.clone();
    conds.sort_by(f32::total_cmp);
    let pct = |q: f64| {
        conds
            .get(((conds.len() as f64 - 1.0) * q) as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let (wv, wvi) = s.worst_vertex_condition;
    let (wn, wni) = s.worst_node_condition;
    outln!(
        "template      {} ({} vertices, {} triangles, hash {:016x})",
        t.origin,
        s.vertices,
        t.mesh.triangles.len(),
        deform::template_hash(&t.mesh)
    );
    outln!(
        "nodes         K = {} from {} (rule {}, {} relaxed)",
        s.nodes,
        nodes_origin,
        nodes.report.rule,
        nodes.report.relaxed_nodes
    );
    outln!("radius        r = {} m", s.radius);
    outln!(
        "supports      per vertex min {} / median {} / max {} (mean {:.1}); per node min {} / max {}",
        s.support_min, s.support_median, s.support_max, s.support_mean, s.node_support_min, s.node_support_max
    );
    outln!(
        "condition     vertices median {:.1}, p90 {:.1}, p99 {:.1}, worst {:.1} at vertex {}{} {}",
        s.median_vertex_condition,
        pct(0.9),
        pct(0.99),
        wv,
        wvi,
        part(wvi),
        at(basis.rest.get(wvi).copied().unwrap_or_default())
    );
    outln!(
        "              nodes worst {:.1} at node {} {} (limit {:.0})",
        wn,
        wni,
        at(basis.nodes.get(wni).copied().unwrap_or_default()),
        nodes.config.max_condition
    );
    outln!(
        "Φ             {} non-zeros ({:.1} MB f32 incl. ∇Φ)",
        basis.phi.nnz(),
        basis.phi.nnz() as f64 * 20.0 / 1e6
    );
    outln!(
        "precompute    {build_ms:.1} ms{}",
        match &cache {
            Some(c) => format!(" (cache {})", c.dir().display()),
            None => " (no cache)".into(),
        }
    );
    if let Some(path) = rrd {
        log_to_rerun(&path, &t, &basis)?;
        outln!("wrote {}", path.display());
    }
    Ok(())
}

/// Logs the template coloured by support count, the nodes and their support spheres.
fn log_to_rerun(path: &Path, t: &LoadedTemplate, basis: &Basis) -> anyhow::Result<()> {
    let rec = rerun::RecordingStreamBuilder::new("deformstream")
        .recording_name("basis")
        .save(path)
        .with_context(|| format!("creating {}", path.display()))?;
    let counts: Vec<usize> = (0..basis.phi.n_rows)
        .map(|i| basis.phi.row_len(i))
        .collect();
    let max = counts.iter().copied().max().unwrap_or(1).max(1) as f32;
    let colors: Vec<rerun::Color> = counts
        .iter()
        .map(|&c| {
            // Blue (few supporting nodes) → red (many).
            let f = c as f32 / max;
            rerun::Color::from_rgb((255.0 * f) as u8, 64, (255.0 * (1.0 - f)) as u8)
        })
        .collect();
    rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Y_UP())?;
    rec.log_static(
        "world/basis/template",
        &rerun::Mesh3D::new(t.mesh.vertices.iter().map(|v| v.to_array()))
            .with_triangle_indices(
                t.mesh
                    .triangles
                    .iter()
                    .map(|&[a, b, c]| rerun::TriangleIndices::from([a, b, c])),
            )
            .with_vertex_colors(colors),
    )?;
    rec.log_static(
        "world/basis/nodes",
        &rerun::Points3D::new(basis.nodes.iter().map(|q| q.to_array()))
            .with_radii([0.008])
            .with_colors([rerun::Color::from_rgb(255, 220, 0)]),
    )?;
    rec.log_static(
        "world/basis/supports",
        &rerun::Ellipsoids3D::from_centers_and_radii(
            basis.nodes.iter().map(|q| q.to_array()),
            std::iter::repeat_n(basis.radius, basis.nodes.len()),
        )
        .with_fill_mode(rerun::FillMode::MajorWireframe)
        .with_colors([rerun::Color::from_unmultiplied_rgba(255, 220, 0, 40)]),
    )?;
    rec.flush_blocking().context("flushing the recording")?;
    Ok(())
}
