//! `deformstream densify`: sparse-to-dense correspondence (paper eq. 12). From a few keypoint
//! pairs between the template and a target cloud, solve for the nodal parameters U with the
//! ARAP and volume regularisers, deform the whole template and write it as PLY.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use deformstream::deform::{self, DensifyConfig, Keypoint};
use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::basis::{nodes_for, LoadedTemplate};

/// Arguments of `deformstream densify`.
#[derive(Args, Debug)]
pub struct DensifyArgs {
    /// Target point cloud (PLY; faces, if any, are ignored).
    #[arg(long, value_name = "FILE.ply")]
    target: PathBuf,
    /// Keypoint pairs, one per line: `TEMPLATE_VERTEX TARGET_POINT` (indices into the template
    /// and the target cloud) or `TEMPLATE_VERTEX X Y Z` (an explicit target position, metres).
    /// Separators: spaces, tabs or commas; `#` starts a comment.
    #[arg(long, value_name = "FILE")]
    pairs: PathBuf,
    /// Output: the deformed template (PLY, coloured by rest position so it reads as a
    /// correspondence map).
    #[arg(long, short, value_name = "FILE.ply")]
    out: PathBuf,
    /// Template mesh (PLY). Default: the shipped body template.
    #[arg(long, value_name = "FILE.ply")]
    template: Option<PathBuf>,
    /// Node file for --template (default: <TEMPLATE>.nodes.json, else sampled now).
    #[arg(long, value_name = "FILE")]
    nodes: Option<PathBuf>,
    /// Weight of the keypoint term λ₁.
    #[arg(long, default_value_t = DensifyConfig::default().w_data)]
    w_data: f64,
    /// Weight of ARAP λ₂.
    #[arg(long, default_value_t = DensifyConfig::default().w_arap)]
    w_arap: f64,
    /// Weight of the volume term λ₃.
    #[arg(long, default_value_t = DensifyConfig::default().w_volume)]
    w_volume: f64,
    /// Levenberg–Marquardt iteration cap.
    #[arg(long, default_value_t = DensifyConfig::default().max_iterations)]
    iterations: usize,
    /// Also write the dense map target → template: one line per target point with the
    /// nearest deformed template vertex and the distance (metres).
    #[arg(long, value_name = "FILE.txt")]
    correspondence: Option<PathBuf>,
}

/// One parsed line of the pairs file.
enum Pair {
    Indices(usize, usize),
    Position(usize, Vec3),
}

fn parse_pairs(path: &Path) -> anyhow::Result<Vec<Pair>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|f| !f.is_empty())
            .collect();
        let bad = || {
            anyhow::anyhow!(
                "{}:{}: expected `TEMPLATE_VERTEX TARGET_POINT` or `TEMPLATE_VERTEX X Y Z`, got {line:?}",
                path.display(),
                n + 1
            )
        };
        let index = |s: &str| s.parse::<usize>().map_err(|_| bad());
        let coord = |s: &str| {
            s.parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(bad)
        };
        match fields.as_slice() {
            [v, t] => out.push(Pair::Indices(index(v)?, index(t)?)),
            [v, x, y, z] => out.push(Pair::Position(
                index(v)?,
                Vec3::new(coord(x)?, coord(y)?, coord(z)?),
            )),
            _ => return Err(bad()),
        }
    }
    if out.is_empty() {
        bail!("{}: no keypoint pairs", path.display());
    }
    Ok(out)
}

/// Colour of a template vertex: its normalised rest position as RGB (docs/design.md §6).
fn rest_colours(vertices: &[Vec3]) -> Vec<[u8; 3]> {
    let (lo, hi) = vertices.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), v| (lo.min(*v), hi.max(*v)),
    );
    let ext = (hi - lo).max(Vec3::splat(1e-6));
    vertices
        .iter()
        .map(|v| {
            let c = (*v - lo) / ext * 255.0;
            [c.x as u8, c.y as u8, c.z as u8]
        })
        .collect()
}

/// Runs `deformstream densify`.
pub fn run(args: DensifyArgs) -> anyhow::Result<()> {
    let t = LoadedTemplate::load(args.template.as_deref())?;
    let (nodes, origin) = nodes_for(&t, args.template.as_deref(), args.nodes.as_deref(), None)?;
    let basis = deform::load_or_build(
        &t.mesh.vertices,
        &nodes.nodes,
        nodes.radius,
        nodes.config.max_condition,
        deform::BasisCache::from_env().as_ref(),
    )
    .with_context(|| format!("building the basis of {}", t.origin))?;
    if deformstream::io::extension_lowercase(&args.target).as_deref() != Some("ply") {
        bail!(
            "--target {}: densify reads PLY point clouds (a .ply file), whose vertex indices the pairs name",
            args.target.display()
        );
    }
    // Indexed: pairs and the written map name points by their index in the file.
    let (cloud, report) = deformstream::io::ply::read_cloud_indexed(&args.target)
        .with_context(|| format!("reading target {}", args.target.display()))?;
    if report.non_finite > 0 {
        tracing::warn!(
            "{}: {} of {} points have NaN/Inf coordinates: no pair may name them and the map skips them",
            args.target.display(),
            report.non_finite,
            report.declared_points
        );
    }
    let pairs = parse_pairs(&args.pairs)?;
    let n = t.mesh.vertices.len();
    let mut keys = Vec::with_capacity(pairs.len());
    for (l, p) in pairs.iter().enumerate() {
        let (v, target) = match *p {
            Pair::Indices(v, i) => {
                let target = cloud.points.get(i).copied().filter(|q| q.is_finite());
                let Some(target) = target else {
                    bail!(
                        "{}: pair {}: target point {i} does not exist or is invalid ({} points)",
                        args.pairs.display(),
                        l + 1,
                        cloud.points.len()
                    );
                };
                (v, target)
            }
            Pair::Position(v, q) => (v, q),
        };
        let Some(&template) = t.mesh.vertices.get(v) else {
            bail!(
                "{}: pair {}: template vertex {v} does not exist ({n} vertices)",
                args.pairs.display(),
                l + 1
            );
        };
        keys.push(Keypoint { template, target });
    }
    let cfg = DensifyConfig {
        w_data: args.w_data,
        w_arap: args.w_arap,
        w_volume: args.w_volume,
        max_iterations: args.iterations,
        ..DensifyConfig::default()
    };
    let t0 = Instant::now();
    let res = deform::densify(&basis, &keys, &cfg)?;
    let solve_s = t0.elapsed().as_secs_f64();
    let mesh = deformstream::TriMesh {
        vertices: res.deformed.clone(),
        triangles: t.mesh.triangles.clone(),
    };
    deformstream::io::ply::write_mesh(&args.out, &mesh, Some(&rest_colours(&t.mesh.vertices)))
        .with_context(|| format!("writing {}", args.out.display()))?;
    outln!(
        "{} keypoints on {} (K = {} nodes from {origin}): {} iterations in {:.2} s, keypoint RMS {:.2} mm, \
         energy data {:.3e} arap {:.3e} volume {:.3e}",
        keys.len(),
        t.origin,
        basis.n_nodes(),
        res.iterations,
        solve_s,
        res.keypoint_rms * 1e3,
        res.energy.data,
        res.energy.arap,
        res.energy.volume
    );
    // Dense map: each target point to its nearest deformed template vertex.
    let pts: Vec<[f32; 3]> = res.deformed.iter().map(|p| p.to_array()).collect();
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&pts)
        .map_err(|e| anyhow::anyhow!("k-d tree over the deformed template: {e}"))?;
    let finite: Vec<(usize, Vec3)> = cloud
        .points
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, p)| p.is_finite())
        .collect();
    let nearest: Vec<(usize, u32, f32)> = finite
        .iter()
        .map(|&(i, p)| {
            let nn = tree
                .query(&p.to_array())
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute();
            (i, nn.item as u32, nn.distance.sqrt())
        })
        .collect();
    if !nearest.is_empty() {
        let mut d: Vec<f32> = nearest.iter().map(|x| x.2).collect();
        d.sort_by(f32::total_cmp);
        outln!(
            "target → deformed template: median {:.1} mm, 95th percentile {:.1} mm over {} points",
            d[d.len() / 2] * 1e3,
            d[(d.len() - 1) * 95 / 100] * 1e3,
            d.len()
        );
    }
    if let Some(path) = &args.correspondence {
        let mut text = String::from("# target_point template_vertex distance_m\n");
        for (i, v, d) in &nearest {
            text.push_str(&format!("{i} {v} {d:.6}\n"));
        }
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        outln!("wrote {}", path.display());
    }
    outln!("wrote {}", args.out.display());
    Ok(())
}
