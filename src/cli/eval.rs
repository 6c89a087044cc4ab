//! `deformstream eval`: registration accuracy and behaviour on a recording, in several modes
//! side by side (docs/design.md §9).

use anyhow::Context;
use deformstream::body::BodyModel;
use deformstream::config::{self, RunConfig};
use deformstream::eval::report::{self, EvalOptions, EvalReport, Mode, MODE_SWITCHES};
use deformstream::eval::{RecordingTruth, TruthPolicy};
use deformstream::model::Prior;
use deformstream::register::{RegisterConfig, Registrar};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::sync::Arc;

/// Arguments of `deformstream eval`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "MODES (comma-separated; each a +-joined list of switches on the configured registration):\n  \
    warm | cold | cv     start from the previous frame, cold-start every frame, constant velocity\n  \
    gn | adam            warm frames by Gauss-Newton in z (the default) or Adam (the paper's optimiser)\n  \
    delta-u | no-delta-u with or without the nodal residual polish\n  \
    paper, paper:N       the paper's refinement: cold start, Adam, lr 1e-3, 300 (N) steps\n  \
    gt-init              start the track from the first frame's ground truth (no cold start)\n  \
    oracle               no registration: the ground-truth posed template (the measure's floor)\n\n\
MEASURES (docs/design.md §9):\n  \
    correspondence error = distance on the rest template between the template point a scan point\n  \
    was matched to and the one it truly shows (Euclidean on all points, geodesic on a subsample);\n  \
    residual = scan→model point-to-surface distance; iterations; tracking state; speed.\n  \
    Recordings without groundtruth/ (e.g. real Kinect frames) get residuals, tracking state and a\n  \
    hands check (deformed template hands vs the scan's extremities in raised-arm frames).\n\n\
EXAMPLES:\n  \
    deformstream eval recordings/arms\n  \
    deformstream eval recordings/step-turn --modes warm,paper --json step-turn.json --plots plots/\n  \
    deformstream eval ../shared/data/kinect/skeltrack --modes warm,cold"
)]
pub struct EvalArgs {
    /// Recording to evaluate (with groundtruth/ for correspondence errors). Default: the
    /// shipped recording `recordings/arms`.
    pub recording: Option<PathBuf>,
    /// Modes to compare, comma-separated (see MODES below).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "warm,cold,adam,no-delta-u"
    )]
    pub modes: Vec<String>,
    /// Write the report as JSON to FILE (`-` = stdout; the table then goes to stderr).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write PNG plots (error CDF, per-frame error, iterations and residual) into DIR.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Evaluate at most N frames.
    #[arg(long, value_name = "N")]
    pub frames: Option<usize>,
    /// Skip the first N frames.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub start: usize,
    /// Configuration file (TOML, see config/default.toml): its [preprocess] and [register]
    /// sections are the base every mode starts from. Presets: config/guided.toml (a tenth of
    /// the paper's iterations), config/accurate.toml (below the paper's error), README "Presets".
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub subject: super::SubjectArgs,
    /// Camera preset or file (overrides the recording's camera.toml).
    #[arg(long, value_name = "NAME|FILE")]
    pub camera: Option<String>,
    #[command(flatten)]
    pub topics: super::BagTopicArgs,
    /// Ground truth to score against: auto (dense per-pixel where stored, else from the pose),
    /// dense (only frames that store it), pose (always from the ground-truth pose).
    #[arg(long, default_value = "auto", value_parser = ["auto", "dense", "pose"])]
    pub truth: String,
    /// Latent prior to register with: a model folder written by `deformstream train`
    /// (default: the configuration's `register.model`, normally the committed model,
    /// models/default).
    #[arg(long, value_name = "DIR")]
    pub model: Option<PathBuf>,
    /// Geodesic errors on at most N points per frame (0: Euclidean only).
    #[arg(long, value_name = "N", default_value_t = 200)]
    pub geodesic_samples: usize,
    /// Also write the evaluated frames with their truth into DIR, for another tracker to be
    /// scored the same way (`scripts/peer-cpd`): `template.json` (the rest template's
    /// vertices and triangles) and `frame_NNNNNN.json` per frame (its scan points, each
    /// point's true rest-template position or null, and the true template posed in the
    /// camera frame). Needs ground truth.
    #[arg(long, value_name = "DIR")]
    pub export_truth: Option<PathBuf>,
    /// Several people: replay through the several-people tracker (up to N people) and score
    /// each rendered person against the track that shows them (identity switches, merged
    /// points, missed frames), on the frames with the dense truth. A recording rendered with
    /// `synth --person` needs it; --modes, --start and --frames are not used.
    #[arg(long, value_name = "N")]
    pub people: Option<usize>,
}

/// One evaluated frame as `--export-truth` writes it (metres, camera frame).
#[derive(serde::Serialize)]
struct ExportedFrame {
    index: usize,
    scan: Vec<[f32; 3]>,
    truth_rest: Vec<Option<[f32; 3]>>,
    template_in_camera: Vec<[f32; 3]>,
}

/// Writes `value` as JSON to `dir/name`.
fn write_json(
    dir: &std::path::Path,
    name: &str,
    value: &impl serde::Serialize,
) -> anyhow::Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string(value)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes `--export-truth`: the template once, then every frame with its truth.
fn export_truth(
    dir: &std::path::Path,
    frames: &[report::LoadedFrame],
    truth: &RecordingTruth,
    policy: TruthPolicy,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mesh = &truth.template().mesh;
    let template = serde_json::json!({
        "vertices": mesh.vertices.iter().map(|v| v.to_array()).collect::<Vec<_>>(),
        "triangles": mesh.triangles,
    });
    write_json(dir, "template.json", &template)?;
    for f in frames {
        let gt = truth.frame(f.index as u32)?;
        let ft = truth.truth_from(&gt, &f.scan, policy)?;
        let frame = ExportedFrame {
            index: f.index,
            scan: f.scan.points.iter().map(|p| p.to_array()).collect(),
            truth_rest: ft
                .points
                .iter()
                .map(|t| t.map(|t| t.rest.to_array()))
                .collect(),
            template_in_camera: truth
                .template_in_camera(&gt)
                .iter()
                .map(|v| v.to_array())
                .collect(),
        };
        write_json(dir, &format!("frame_{:06}.json", f.index), &frame)?;
    }
    eprintln!(
        "wrote {} frames and the template to {}",
        frames.len(),
        dir.display()
    );
    Ok(())
}

fn bar(total: u64, what: &str) -> ProgressBar {
    let b = ProgressBar::new(total);
    b.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b.set_message(what.to_string());
    b
}

/// The `--config` file (range-checked) or the defaults: the base of run, eval, bench and match.
pub fn base_config(path: Option<&std::path::Path>) -> anyhow::Result<RunConfig> {
    Ok(match path {
        Some(p) => config::load_run_config(p)?,
        None => RunConfig::default(),
    })
}

/// Builds a registrar for a configuration.
pub type Factory =
    dyn FnMut(&RegisterConfig) -> Result<Registrar, deformstream::register::RegisterError>;

/// Loads the shipped basis and a model once (`model`, a folder, else the configuration's
/// `register.model`: [`Prior::load_named`]) and returns a registrar factory.
pub fn registrar_factory(
    model: Option<&std::path::Path>,
    cfg: &RegisterConfig,
) -> anyhow::Result<
    impl FnMut(&RegisterConfig) -> Result<Registrar, deformstream::register::RegisterError>,
> {
    let shipped = deformstream::register::shipped_basis().context("loading the shipped basis")?;
    let prior = Arc::new(match model {
        Some(p) => Prior::load(p).with_context(|| format!("loading the model {}", p.display()))?,
        None => Prior::load_named(&cfg.model)
            .with_context(|| format!("loading the model register.model = {:?}", cfg.model))?,
    });
    Ok(move |cfg: &RegisterConfig| Registrar::with_shipped(&shipped, prior.clone(), cfg.clone()))
}

/// Runs `deformstream eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let path = args
        .recording
        .clone()
        .unwrap_or_else(super::run::default_recording);
    let mut cfg = base_config(args.config.as_deref())?;
    args.subject.apply(&mut cfg)?;
    if let Some(c) = &args.camera {
        cfg.camera = Some(c.clone());
    }
    let camera = cfg.camera.as_deref().map(super::camera_arg).transpose()?;
    let modes: Vec<Mode> = args
        .modes
        .iter()
        .map(|m| report::parse_mode(m, &cfg.register))
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("--modes: {e}"))?;
    if modes.is_empty() {
        anyhow::bail!("--modes: give at least one of {}", MODE_SWITCHES.join(", "));
    }
    let recording = super::run::open_recording(&path, camera.as_ref(), &args.topics)?;
    let model = BodyModel::load_default().context("loading the body asset")?;
    let has_gt = deformstream::synth::groundtruth::groundtruth_dir(&recording.root).is_dir();
    let truth = if has_gt {
        Some(RecordingTruth::open(&recording.root, &model)?)
    } else {
        tracing::info!(
            "{}: no groundtruth/ — reporting residuals, tracking state and the hands check only",
            path.display()
        );
        None
    };
    if let Some(n) = args.people {
        let Some(truth) = &truth else {
            anyhow::bail!(
                "--people scores against ground truth; {} has no groundtruth/ folder",
                path.display()
            );
        };
        let people_cfg = super::people_option(n)?.unwrap_or(deformstream::people::PeopleConfig {
            max_people: 1,
            ..Default::default()
        });
        let mut factory = registrar_factory(args.model.as_deref(), &cfg.register)?;
        let prototype = factory(&cfg.register)?;
        let b = bar(recording.frames.len() as u64, "replay, several people");
        let report = deformstream::eval::people::evaluate_people(
            &recording,
            truth,
            &cfg.preprocess,
            &people_cfg,
            prototype,
            args.geodesic_samples,
            &mut || b.inc(1),
        )?;
        b.finish_and_clear();
        out!("{}", format_people(&report));
        if let Some(p) = &args.json {
            let text = serde_json::to_string_pretty(&report)?;
            if p.as_os_str() == "-" {
                outln!("{text}");
            } else {
                std::fs::write(p, text).with_context(|| format!("writing {}", p.display()))?;
                eprintln!("wrote {}", p.display());
            }
        }
        return Ok(());
    }
    if truth.as_ref().is_some_and(|t| t.is_crowd()) {
        anyhow::bail!(
            "{} shows {} people (synth --person): score it with --people N",
            path.display(),
            truth.as_ref().map_or(0, |t| t.meta.people.len())
        );
    }
    if let Some(m) = modes
        .iter()
        .find(|m| (m.oracle || m.gt_init) && truth.is_none())
    {
        anyhow::bail!(
            "mode '{}' needs ground truth; {} has no groundtruth/ folder",
            m.name,
            path.display()
        );
    }
    let n_avail = recording.frames.len().saturating_sub(args.start);
    let n = args.frames.map_or(n_avail, |f| f.min(n_avail));
    if n == 0 {
        anyhow::bail!(
            "{}: --start {} leaves no frames (the recording has {})",
            path.display(),
            args.start,
            recording.frames.len()
        );
    }
    let b = bar(n as u64, "decode + preprocess");
    let frames = report::load_frames(
        &recording,
        &cfg.preprocess,
        args.start,
        Some(n),
        &mut || b.inc(1),
    )?;
    b.finish_and_clear();
    let needs_registrar = modes.iter().any(|m| !m.oracle);
    let mut factory: Box<Factory> = if needs_registrar {
        Box::new(registrar_factory(args.model.as_deref(), &cfg.register)?)
    } else {
        Box::new(|_: &RegisterConfig| {
            Err(deformstream::register::RegisterError::Setup(
                "no registrar needed".into(),
            ))
        })
    };
    let opts = EvalOptions {
        truth: match args.truth.as_str() {
            "dense" => TruthPolicy::Dense,
            "pose" => TruthPolicy::Pose,
            _ => TruthPolicy::Auto,
        },
        geodesic_samples: args.geodesic_samples,
        ..Default::default()
    };
    if let Some(dir) = &args.export_truth {
        let Some(truth) = &truth else {
            anyhow::bail!(
                "--export-truth: {} has no groundtruth/ folder",
                path.display()
            );
        };
        export_truth(dir, &frames, truth, opts.truth)?;
    }
    let b = bar((n * modes.len()) as u64, "");
    let name = path.display().to_string();
    let report = report::evaluate(
        report::EvalSubject {
            recording: &name,
            frames: &frames,
            truth: truth.as_ref(),
            template: model.template(),
        },
        &modes,
        &opts,
        &mut *factory,
        &mut |mode, _| {
            b.set_message(format!("mode {mode}"));
            b.inc(1);
        },
    )?;
    b.finish_and_clear();
    let table = format_table(&report);
    let json_stdout = args.json.as_deref().is_some_and(|p| p.as_os_str() == "-");
    if json_stdout {
        eprint!("{table}");
    } else {
        out!("{table}");
    }
    if let Some(dir) = &args.plots {
        for p in report::write_plots(&report, dir)? {
            eprintln!("wrote {}", p.display());
        }
    }
    if let Some(p) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        if json_stdout {
            outln!("{text}");
        } else {
            std::fs::write(p, text).with_context(|| format!("writing {}", p.display()))?;
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(())
}

/// The per-person table of `eval --people`.
pub fn format_people(r: &deformstream::eval::people::PeopleReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {} frames, {} scored (dense truth), {:.1} fps",
        r.recording, r.frames, r.dense_frames, r.fps
    );
    let _ = writeln!(
        s,
        "  {:<3} {:<28} {:>8} {:>8} {:>7} {:>7}  {:<8} ids",
        "#", "motion / shape", "geo cm", "med cm", "<5cm %", "<10cm %", "tracked"
    );
    for p in &r.people {
        let ids: Vec<String> = p.ids.iter().map(|i| i.to_string()).collect();
        let _ = writeln!(
            s,
            "  {:<3} {:<28} {:>8.2} {:>8.2} {:>7.1} {:>7.1}  {:<8} {}",
            p.person,
            format!("{} / {}", p.motion, p.shape),
            p.geodesic.mean_cm,
            p.geodesic.median_cm,
            100.0 * p.geodesic.under_5cm,
            100.0 * p.geodesic.under_10cm,
            format!("{}/{}", p.frames_tracked, p.frames_in_view),
            if ids.is_empty() {
                "-".into()
            } else {
                ids.join(",")
            }
        );
    }
    let _ = writeln!(
        s,
        "  identity switches {}, merged points {} of {} ({:.2} %), missed person-frames {}, tracks on no person {:?}",
        r.identity_switches,
        r.merged_points,
        r.scored_points,
        100.0 * r.merged_points as f64 / r.scored_points.max(1) as f64,
        r.missed,
        r.phantom_ids
    );
    s
}

/// The side-by-side table of an evaluation.
pub fn format_table(r: &EvalReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {} frames, {:.0} scan points per frame, {}",
        r.recording,
        r.frames,
        r.mean_scan_points,
        if r.ground_truth {
            format!(
                "ground truth ({} frames dense per-pixel, the rest from the pose)",
                r.dense_truth_frames
            )
        } else {
            "no ground truth".to_string()
        }
    );
    let _ = writeln!(
        s,
        "decode p50 {:.1} ms, preprocess p50 {:.1} ms",
        r.decode.p50_ms, r.preprocess.p50_ms
    );
    if r.no_person_frames > 0 {
        let _ = writeln!(
            s,
            "{} frames show no person ({}) and are not scored",
            r.no_person_frames,
            if r.ground_truth {
                format!("under {} body pixels", r.min_body_pixels)
            } else {
                "no segmented person".to_string()
            }
        );
    }
    if r.ground_truth {
        let _ = writeln!(
            s,
            "{:<18} {:>8} {:>8} {:>6} {:>6} {:>8} {:>8} {:>6} {:>6} {:>8} {:>8} {:>6} {:>4} {:>5} {:>5} {:>7} {:>7} {:>6}",
            "mode", "geo mean", "geo med", "<5cm", "<10cm", "euc mean", "euc med", "<5cm", "<10cm",
            "res mean", "res p95", "iters", "lost", "cold", "redet", "reg p50", "reg fps", "hands"
        );
        let _ = writeln!(
            s,
            "{:<18} {:>8} {:>8} {:>6} {:>6} {:>8} {:>8} {:>6} {:>6} {:>8} {:>8} {:>6} {:>4} {:>5} {:>5} {:>7} {:>7} {:>6}",
            "", "cm", "cm", "%", "%", "cm", "cm", "%", "%", "mm", "mm", "/frame", "", "", "", "ms", "", "ok"
        );
    } else {
        let _ = writeln!(
            s,
            "{:<18} {:>8} {:>8} {:>8} {:>6} {:>4} {:>5} {:>5} {:>7} {:>7} {:>8}",
            "mode",
            "res mean",
            "res med",
            "res p95",
            "iters",
            "lost",
            "cold",
            "redet",
            "reg p50",
            "reg fps",
            "hands ok"
        );
    }
    for m in &r.modes {
        let med_res = {
            let mut v: Vec<f64> = m.per_frame.iter().map(|f| f.residual_median_mm).collect();
            v.sort_by(f64::total_cmp);
            deformstream::pipeline::stats::percentile_sorted(&v, 0.5)
        };
        let hands = format!("{}/{}", m.hands_matched_frames, m.hands_raised_frames);
        // The columns both tables end with: iterations, lost, cold, redet, reg p50, reg fps.
        let tail = format!(
            "{:>6.1} {:>4} {:>5} {:>5} {:>7.1} {:>7.1}",
            m.iterations_mean,
            m.lost,
            m.cold_starts,
            m.redetections,
            m.register_ms.p50_ms,
            m.register_fps
        );
        if let (Some(g), Some(e)) = (m.geodesic, m.euclidean) {
            let _ = writeln!(
                s,
                "{:<18} {:>8.2} {:>8.2} {:>6.1} {:>6.1} {:>8.2} {:>8.2} {:>6.1} {:>6.1} {:>8.1} {:>8.1} {tail} {hands:>6}",
                m.mode,
                g.mean_cm,
                g.median_cm,
                g.under_5cm * 100.0,
                g.under_10cm * 100.0,
                e.mean_cm,
                e.median_cm,
                e.under_5cm * 100.0,
                e.under_10cm * 100.0,
                m.residual.mean_mm,
                m.residual.p95_mm,
            );
        } else {
            let _ = writeln!(
                s,
                "{:<18} {:>8.1} {:>8.1} {:>8.1} {tail} {hands:>8}",
                m.mode, m.residual.mean_mm, med_res, m.residual.p95_mm,
            );
        }
    }
    if r.ground_truth {
        let _ = writeln!(
            s,
            "geo/euc: correspondence error on the rest template; res: scan→model residual; redet: warm \
             frames a re-detection replaced; hands ok: \
             raised-arm frames with both hands within 10 cm of the truth / raised-arm frames"
        );
    } else {
        let _ = writeln!(
            s,
            "res: scan→model residual (res med = median over frames of the per-frame median); redet: warm \
             frames a re-detection replaced; hands ok: \
             raised-arm frames with both scan hands within 10 cm of a deformed template hand / raised-arm frames"
        );
    }
    s
}
