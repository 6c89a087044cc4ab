//! `deformstream model`: inspect and evaluate latent-prior models.

use super::progress::counter;
use anyhow::{Context, Result};
use clap::Subcommand;
use deformstream::body::{bvh, BodyModel, ShapeParams};
use deformstream::deform::{default_basis, BasisCache};
use deformstream::model::eval::{evaluate, RefineConfig};
use deformstream::model::Prior;
use deformstream::synth::shapes::{write_training_set, PoseSource, TrainingSpec};
use std::path::{Path, PathBuf};

/// Arguments of `deformstream model`.
#[derive(clap::Args, Debug)]
pub struct ModelArgs {
    #[command(subcommand)]
    command: ModelCommand,
}

#[derive(Subcommand, Debug)]
enum ModelCommand {
    /// Print a model's sizes, basis, training record and final metrics.
    Info {
        /// Model folder (default: the committed model embedded in the binary).
        #[arg(long)]
        model: Option<PathBuf>,
    },
    /// Reconstruction error on held-out synthetic shapes, without and with test-time
    /// refinement of z (paper eq. 11), for partial, full and cropped (upper-body) inputs.
    Eval(EvalArgs),
}

/// Arguments of `deformstream model eval`.
#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// Model folder (default: the committed model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// A `synth shapes` set to evaluate on (default: the built-in held-out set: seed
    /// 20261213, poses from the held-out clips of suite/mocap-split.txt (runs, jumps,
    /// acrobatics, dance, walks) that no training set may use, generated on first use into
    /// the system temp folder).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Shapes in the built-in held-out set.
    #[arg(long, default_value_t = 96)]
    count: usize,
    /// Folder of the held-out BVH clips.
    #[arg(long, default_value = "../shared/data/mocap")]
    mocap: PathBuf,
    /// Refinement steps (0 = none).
    #[arg(long, default_value_t = RefineConfig::default().steps)]
    steps: usize,
    /// Write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// The mocap split: `held-out FILE KIND` lines name the clips no training set may use.
const MOCAP_SPLIT: &str = include_str!("../../suite/mocap-split.txt");
const HELD_OUT_SEED: u64 = 20_261_213;

/// The held-out clips of [`MOCAP_SPLIT`], in file order.
pub fn held_out_clips() -> Vec<&'static str> {
    MOCAP_SPLIT
        .lines()
        .filter_map(|l| l.strip_prefix("held-out "))
        .filter_map(|l| l.split_whitespace().next())
        .collect()
}

/// Runs `deformstream model`.
pub fn run(args: ModelArgs) -> Result<()> {
    match args.command {
        ModelCommand::Info { model } => info(model.as_deref()),
        ModelCommand::Eval(a) => eval(a),
    }
}

fn load(model: Option<&Path>) -> Result<Prior> {
    match model {
        Some(p) => Prior::load(p).with_context(|| format!("loading model {}", p.display())),
        None => Prior::load_default().context("loading the committed model"),
    }
}

fn info(model: Option<&Path>) -> Result<()> {
    let prior = load(model)?;
    outln!("{}", serde_json::to_string_pretty(&prior.meta)?);
    Ok(())
}

/// The built-in held-out set: generated once into the temp folder.
fn held_out_set(count: usize, mocap: &Path) -> Result<(PathBuf, String)> {
    let body = BodyModel::load_default().context("loading the body model")?;
    let default_body = body.shape(&deformstream::body::ShapeParams::default());
    let mut sources = Vec::new();
    let clips = held_out_clips();
    for clip in &clips {
        let p = mocap.join(clip);
        if p.is_file() {
            let m = bvh::load(&p, &default_body.skeleton)
                .with_context(|| format!("reading {}", p.display()))?;
            sources.push(PoseSource {
                name: clip.to_string(),
                motion: m,
            });
        }
    }
    let what = if sources.is_empty() {
        eprintln!(
            "note: held-out clips not found in {}; using the built-in motions with an unseen seed instead",
            mocap.display()
        );
        for name in ["squat", "twist"] {
            if let Some(m) = deformstream::body::motion::builtin(name) {
                sources.push(PoseSource {
                    name: name.into(),
                    motion: m,
                });
            }
        }
        format!("{count} shapes, seed {HELD_OUT_SEED}, built-in squat/twist poses")
    } else {
        format!(
            "{count} shapes, seed {HELD_OUT_SEED}, held-out clips {}",
            clips.join(", ")
        )
    };
    let dir =
        std::env::temp_dir().join(format!("deformstream-heldout-v2-{count}-{}", sources.len()));
    if !dir.join("meta.json").is_file() {
        let mut spec = TrainingSpec::new(count, HELD_OUT_SEED);
        spec.full_points = 2048;
        spec.scan_points = 2048;
        spec.generator = format!(
            "deformstream {} (model eval held-out set)",
            env!("CARGO_PKG_VERSION")
        );
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let bar = counter(count as u64, "held-out shapes rendered");
        write_training_set(&dir, &spec, &body, &sources, &|| bar.inc(1))
            .with_context(|| format!("writing the held-out set into {}", dir.display()))?;
        bar.finish_and_clear();
    }
    Ok((dir, what))
}

fn eval(a: EvalArgs) -> Result<()> {
    let prior = load(a.model.as_deref())?;
    let cache = BasisCache::from_env();
    let shipped = default_basis(cache.as_ref()).context("loading the shipped deformation basis")?;
    prior.check_basis(&shipped.template.mesh, &shipped.nodes)?;
    let (dir, what) = match &a.data {
        Some(d) => (d.clone(), format!("{}", d.display())),
        None => held_out_set(a.count, &a.mocap)?,
    };
    let (_, examples) = super::train::load_examples(&dir, None, &shipped.basis)?;
    let refine = RefineConfig {
        steps: a.steps,
        ..RefineConfig::default()
    };
    // Each body's standing height, from its shape settings.
    let body = BodyModel::load_default().context("loading the body model")?;
    let heights: Vec<f32> = examples
        .iter()
        .map(|e| {
            ShapeParams::parse(&e.shape)
                .map(|p| body.shape(&p).height())
                .with_context(|| format!("sample {}: shape '{}'", e.index, e.shape))
        })
        .collect::<Result<_>>()?;
    let b = counter(2 * examples.len() as u64, "reconstructions");
    let report = evaluate(
        &prior,
        &shipped.basis,
        &examples,
        &heights,
        &what,
        &refine,
        &|| b.inc(1),
    )?;
    b.finish_and_clear();
    outln!("model {} on {}", report.model, report.set);
    outln!(
        "{:<9} {:>9} {:>9} {:>11} {:>11} {:>10}",
        "input",
        "mean cm",
        "p95 cm",
        "refined",
        "refined p95",
        "refine ms"
    );
    for (name, k) in [
        ("partial", &report.partial),
        ("full", &report.full),
        ("cropped", &report.cropped),
    ] {
        outln!(
            "{name:<9} {:>9.2} {:>9.2} {:>11.2} {:>11.2} {:>10.1}",
            k.mean_cm,
            k.p95_cm,
            k.refined_mean_cm,
            k.refined_p95_cm,
            k.refine_ms
        );
    }
    if !report.by_height.is_empty() {
        outln!("partial inputs by standing height:");
        for band in &report.by_height {
            let range = match (band.from_m > 0.0, band.to_m < 3.0) {
                (false, _) => format!("below {:.2} m", band.to_m),
                (true, false) => format!("{:.2} m and up", band.from_m),
                (true, true) => format!("{:.2}–{:.2} m", band.from_m, band.to_m),
            };
            outln!(
                "  {range:<15} {:>4} bodies {:>9.2} {:>21.2}",
                band.examples,
                band.mean_cm,
                band.refined_mean_cm
            );
        }
    }
    let l = &report.latency;
    outln!(
        "latency (medians, one thread): encoder on 2,000 points {:.2} ms, decoder forward+backward {:.0} µs, decoder Jacobian {:.2} ms",
        l.encoder_2000_ms, l.decoder_fwd_bwd_us, l.decoder_jacobian_ms
    );
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
