//! `deformstream match`: dense correspondence between two frames (of one recording or two,
//! or two point-cloud files) composed through the template (paper §4.2).
//!
//! Each frame is registered on its own (a cold start, then warm refinement passes on the same
//! scan). Every scan point lands on a template point; both scans are thereby placed on the
//! rest template, where each point of A takes the point of B whose template point is nearest
//! to its own. The map says, for each index in A, the index in B and that template-space
//! distance (how far apart on the body the two matched points are; large = no counterpart,
//! e.g. a side B does not see).

use anyhow::{bail, Context};
use deformstream::body::BodyModel;
use deformstream::preprocess::{Preprocessor, Scan};
use deformstream::register::{
    correspondence_colors, hit_position, scan_colors, RegisterConfig, RegistrationResult,
};
use deformstream::viz::{rerun_sink::find_viewer_binary, RerunSink, ViewerTarget, VizOptions};
use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Arguments of `deformstream match`.
#[derive(clap::Args, Debug)]
#[command(after_help = "FRAMES:\n  \
    RECORDING#INDEX    frame INDEX (0-based) of a recording (any layout `run` reads)\n  \
    RECORDING          its first frame\n  \
    FILE.ply|FILE.pcd  a point-cloud file\n\n\
OUTPUT (--out): CSV (index_a,index_b,distance_m) or, for a .json name, JSON\n  \
    {\"a\":…, \"b\":…, \"map\": [[index_a, index_b, distance_m], …]}; distance = template-space\n  \
    distance between the two matched points' template positions.\n\n\
EXAMPLES:\n  \
    deformstream match recordings/arms#0 recordings/arms#60 --out arms_0_60.csv\n  \
    deformstream match recordings/arms#10 recordings/step-turn#10 --viewer save match.rrd")]
pub struct MatchArgs {
    /// The first frame: RECORDING#INDEX, RECORDING, or a PLY/PCD file.
    pub a: String,
    /// The second frame, same forms.
    pub b: String,
    /// Write the map A → B to FILE (.csv or .json).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Where the colour transfer goes: spawn | connect [URL] | save [FILE.rrd] | none
    /// (default: spawn when a viewer is installed, else save match.rrd).
    #[arg(long, num_args = 1..=2, value_names = ["MODE", "ARG"])]
    pub viewer: Vec<String>,
    /// Configuration file (TOML): [preprocess] and [register].
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Camera preset or file for both frames (overrides their camera.toml).
    #[arg(long, value_name = "NAME|FILE")]
    pub camera: Option<String>,
    /// Warm refinement passes on each frame after its cold start.
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub refine: usize,
}

/// One side of the match: its scan and registration.
pub struct Side {
    /// What was asked for.
    pub spec: String,
    /// The segmented scan.
    pub scan: Scan,
    /// Its registration.
    pub reg: RegistrationResult,
    /// Template point of every scan point, rest frame.
    pub rest: Vec<Vec3>,
}

/// Splits `PATH#INDEX` (index defaults to 0).
pub fn parse_frame_spec(spec: &str) -> anyhow::Result<(PathBuf, usize)> {
    if let Some((p, i)) = spec.rsplit_once('#') {
        if !Path::new(spec).exists() {
            let idx: usize = i
                .parse()
                .with_context(|| format!("{spec}: '{i}' after # is not a frame index"))?;
            return Ok((PathBuf::from(p), idx));
        }
    }
    Ok((PathBuf::from(spec), 0))
}

/// How each side is read and registered.
struct SideSetup<'a> {
    camera: Option<&'a deformstream::CameraConfig>,
    preprocess: &'a deformstream::preprocess::PreprocessConfig,
    register: &'a RegisterConfig,
    refine: usize,
}

fn load_side(
    spec: &str,
    setup: &SideSetup<'_>,
    factory: &mut super::eval::Factory,
    template: &deformstream::body::Template,
) -> anyhow::Result<Side> {
    let SideSetup {
        camera,
        preprocess: pre,
        register: reg_cfg,
        refine,
    } = *setup;
    let (triangles, rest_vertices) = (&template.mesh.triangles, &template.mesh.vertices);
    let (path, index) = parse_frame_spec(spec)?;
    let rec = super::run::open_recording(&path, camera, &super::BagTopicArgs::default())?;
    let Some(fr) = rec.frames.get(index) else {
        bail!(
            "{}: no frame {index} (the recording has {} frames, 0-based)",
            path.display(),
            rec.frames.len()
        );
    };
    let name = rec.frame_name(fr);
    let frame = deformstream::source::decode(fr, &rec)
        .with_context(|| format!("{}: frame {index} ({name})", path.display()))?;
    let scan = Preprocessor::new(pre.clone())
        .process(&frame)
        .with_context(|| format!("{}: frame {index} ({name}): preprocessing", path.display()))?;
    if scan.is_empty() {
        bail!(
            "{}: frame {index} ({name}): no person found ({})",
            path.display(),
            scan.stats
                .empty_reason
                .map_or("empty".to_string(), |r| r.to_string())
        );
    }
    // Offline, so it can afford a second, wider cold start when the first one is poor (bad, or
    // under 90 % inliers): twice the headings (at least 16); the attempt with the higher
    // inlier ratio is kept.
    let mut wide = reg_cfg.clone();
    wide.cold.headings = (reg_cfg.cold.headings * 2).max(16);
    let mut reg = RegistrationResult::default();
    for (attempt, cfg) in [reg_cfg, &wide].into_iter().enumerate() {
        let mut registrar = factory(cfg).context("setting up the registration")?;
        let mut this = RegistrationResult::default();
        for _ in 0..=refine {
            registrar.register_into(&scan, &frame.camera.intrinsics, &mut this);
        }
        if attempt == 0 || this.quality.inlier_ratio > reg.quality.inlier_ratio {
            reg = this;
        }
        // A wrong heading can fit well enough not to count as lost (inlier ratio above the
        // loss threshold) while most of the body is off: retry below 90 % inliers.
        if attempt == 1 || (!reg.quality.bad && reg.quality.inlier_ratio >= 0.9) {
            break;
        }
        tracing::info!(
            "{spec}: registration poor (inlier ratio {:.2}, median {:.1} mm); trying a wider cold start",
            reg.quality.inlier_ratio,
            reg.quality.median_mm
        );
    }
    if reg.scan_to_template.len() != scan.len() {
        bail!(
            "{}: frame {index}: the registration matched {} of {} scan points",
            path.display(),
            reg.scan_to_template.len(),
            scan.len()
        );
    }
    let rest = reg
        .scan_to_template
        .iter()
        .map(|h| hit_position(h, triangles, rest_vertices))
        .collect();
    tracing::info!(
        "{spec}: {} points, state {:?}, median residual {:.1} mm, {} iterations",
        scan.len(),
        reg.state,
        reg.quality.median_mm,
        reg.iterations
    );
    Ok(Side {
        spec: spec.to_string(),
        scan,
        reg,
        rest,
    })
}

/// For every point of `from` (template positions), the nearest point of `to` on the template
/// and the template-space distance.
pub fn compose(from: &[Vec3], to: &[Vec3]) -> anyhow::Result<Vec<(u32, f32)>> {
    let pts: Vec<[f32; 3]> = to.iter().map(|p| p.to_array()).collect();
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&pts)
        .map_err(|e| anyhow::anyhow!("k-d tree over template points: {e}"))?;
    Ok(from
        .iter()
        .map(|p| {
            let nn = tree
                .query(&p.to_array())
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute();
            (nn.item, nn.distance.sqrt())
        })
        .collect())
}

#[derive(Serialize)]
struct MapJson<'a> {
    a: &'a str,
    b: &'a str,
    map: Vec<(usize, u32, f32)>,
}

fn viewer_target(args: &MatchArgs) -> anyhow::Result<Option<ViewerTarget>> {
    let arg = args.viewer.get(1).cloned();
    Ok(Some(match args.viewer.first().map(String::as_str) {
        None if find_viewer_binary().is_some() => ViewerTarget::Spawn,
        None => {
            eprintln!("no `rerun` viewer found; saving match.rrd — open it with `rerun match.rrd`");
            ViewerTarget::Save(PathBuf::from("match.rrd"))
        }
        Some("spawn") => ViewerTarget::Spawn,
        Some("connect") => {
            ViewerTarget::Connect(arg.unwrap_or_else(|| "rerun+http://127.0.0.1:9876/proxy".into()))
        }
        Some("save") => {
            ViewerTarget::Save(PathBuf::from(arg.unwrap_or_else(|| "match.rrd".into())))
        }
        Some("none") => return Ok(None),
        Some(other) => {
            bail!("--viewer: unknown mode '{other}' (expected spawn, connect [URL], save [FILE.rrd] or none)")
        }
    }))
}

/// Runs `deformstream match`.
pub fn run(args: MatchArgs) -> anyhow::Result<()> {
    let mut cfg = super::eval::base_config(args.config.as_deref())?;
    if let Some(c) = &args.camera {
        cfg.camera = Some(c.clone());
    }
    let camera = cfg.camera.as_deref().map(super::camera_arg).transpose()?;
    let target = viewer_target(&args)?;
    let model = BodyModel::load_default().context("loading the body asset")?;
    let template = model.template();
    let mut factory = super::eval::registrar_factory(None, &cfg.register)?;
    let mut reg_cfg = cfg.register.clone();
    reg_cfg.start = deformstream::register::StartMode::Warm;
    let setup = SideSetup {
        camera: camera.as_ref(),
        preprocess: &cfg.preprocess,
        register: &reg_cfg,
        refine: args.refine,
    };
    let a = load_side(&args.a, &setup, &mut factory, template)?;
    let b = load_side(&args.b, &setup, &mut factory, template)?;
    let a_to_b = compose(&a.rest, &b.rest)?;
    let b_to_a = compose(&b.rest, &a.rest)?;
    let mut d: Vec<f32> = a_to_b.iter().map(|x| x.1).collect();
    d.sort_by(f32::total_cmp);
    let q = |f: f64| d[((d.len() - 1) as f64 * f) as usize] * 100.0;
    outln!(
        "{} ({} points) → {} ({} points): template-space distance median {:.1} cm, p95 {:.1} cm; {:.1} % of A within 5 cm of a B point",
        a.spec,
        a.scan.len(),
        b.spec,
        b.scan.len(),
        q(0.5),
        q(0.95),
        100.0 * d.iter().filter(|&&x| x < 0.05).count() as f64 / d.len().max(1) as f64
    );
    if let Some(out) = &args.out {
        let is_json = out
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        let text = if is_json {
            serde_json::to_string(&MapJson {
                a: &a.spec,
                b: &b.spec,
                map: a_to_b
                    .iter()
                    .enumerate()
                    .map(|(i, &(j, d))| (i, j, d))
                    .collect(),
            })?
        } else {
            let mut s = String::from("index_a,index_b,distance_m\n");
            for (i, (j, d)) in a_to_b.iter().enumerate() {
                s.push_str(&format!("{i},{j},{d:.5}\n"));
            }
            s
        };
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
        eprintln!("wrote {} ({} rows)", out.display(), a_to_b.len());
    }
    if let Some(t) = target {
        log_transfer(&t, template, &a, &b, &b_to_a)?;
        if let ViewerTarget::Save(p) = &t {
            eprintln!(
                "saved {} — open it with `rerun {}`",
                p.display(),
                p.display()
            );
        }
    }
    Ok(())
}

/// Logs A in its correspondence colours and B in the colours transferred from A through the
/// map, side by side (B shifted along +x), with both deformed templates 1 m behind them.
fn log_transfer(
    target: &ViewerTarget,
    template: &deformstream::body::Template,
    a: &Side,
    b: &Side,
    b_to_a: &[(u32, f32)],
) -> anyhow::Result<()> {
    let sink = RerunSink::open(target, "deformstream match", VizOptions::default())?;
    let rec = sink.stream();
    let colours = correspondence_colors(template);
    let mut a_cols = Vec::new();
    scan_colors(
        &a.reg.scan_to_template,
        &template.mesh.triangles,
        &colours,
        &mut a_cols,
    );
    let b_cols: Vec<[u8; 3]> = b_to_a.iter().map(|&(i, _)| a_cols[i as usize]).collect();
    let width = a.scan.bbox().map_or(1.0, |(lo, hi)| hi.x - lo.x).max(0.5);
    let shift = Vec3::X * (width + 0.4);
    let pts = |s: &Scan, off: Vec3| -> Vec<[f32; 3]> {
        s.points.iter().map(|p| (*p + off).to_array()).collect()
    };
    let col = |c: &[[u8; 3]]| -> Vec<rerun::Color> {
        c.iter()
            .map(|c| rerun::Color::from_rgb(c[0], c[1], c[2]))
            .collect()
    };
    let log = |path: &str, e: &dyn rerun::AsComponents| -> anyhow::Result<()> {
        rec.log(path, e)
            .with_context(|| format!("logging {path} to rerun"))
    };
    log(
        "world/match/a/scan",
        &rerun::Points3D::new(pts(&a.scan, Vec3::ZERO))
            .with_colors(col(&a_cols))
            .with_radii([0.004]),
    )?;
    log(
        "world/match/b/scan",
        &rerun::Points3D::new(pts(&b.scan, shift))
            .with_colors(col(&b_cols))
            .with_radii([0.004]),
    )?;
    for (name, side, off) in [("a", a, Vec3::ZERO), ("b", b, shift)] {
        // The deformed templates stand 1 m behind their scans, so they do not hide the
        // transferred colours in the camera's view.
        let off = off + Vec3::Z;
        let v: Vec<[f32; 3]> = side
            .reg
            .vertices
            .iter()
            .map(|p| (*p + off).to_array())
            .collect();
        log(
            &format!("world/match/{name}/template"),
            &rerun::Mesh3D::new(v)
                .with_triangle_indices(
                    template
                        .mesh
                        .triangles
                        .iter()
                        .map(|t| rerun::TriangleIndices::from(*t)),
                )
                .with_vertex_colors(col(&colours)),
        )?;
    }
    // A subsample of match lines A → B.
    let step = (b.scan.len() / 150).max(1);
    let lines: Vec<Vec<[f32; 3]>> = b_to_a
        .iter()
        .enumerate()
        .step_by(step)
        .map(|(j, &(i, _))| {
            vec![
                a.scan.points[i as usize].to_array(),
                (b.scan.points[j] + shift).to_array(),
            ]
        })
        .collect();
    log(
        "world/match/lines",
        &rerun::LineStrips3D::new(lines).with_radii([0.0008]),
    )?;
    rec.flush_blocking().context("flushing the rerun stream")?;
    Ok(())
}
