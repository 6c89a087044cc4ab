//! `deformstream train`: trains the latent prior on a `deformstream synth shapes` set.

use anyhow::{bail, Context, Result};
use deformstream::deform::{default_basis, BasisCache};
use deformstream::model::data::{CanonicalFrame, Example, TargetFitter};
use deformstream::model::train::{train, TrainConfig, TrainEvent, TrainJob, TrainingRecord};
use deformstream::model::{BasisRef, ModelSizes};
use deformstream::synth::training::{read_sample, read_training_meta};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Arguments of `deformstream train`.
///
/// The shipped model's recipe (docs/experiments/latent-prior.md):
/// `deformstream synth shapes --count 6000 --seed 1 --points 2048 --scan-points 2048 --bvh <13 clips> --out data/shapes`
/// then `deformstream train --data data/shapes --out models/default`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Training set written by `deformstream synth shapes`.
    #[arg(long)]
    data: PathBuf,
    /// Output model folder (`model.safetensors`, `model.json`, `history.json`, `checkpoint/`).
    #[arg(long)]
    out: PathBuf,
    /// Epochs.
    #[arg(long, default_value_t = 20)]
    epochs: usize,
    /// Examples per step.
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Initial learning rate (cosine decay to a tenth).
    #[arg(long, default_value_t = 2e-3)]
    lr: f64,
    /// Points per input cloud.
    #[arg(long, default_value_t = 512)]
    points: usize,
    /// Seed of initialisation, shuffles and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Latent dimension D.
    #[arg(long, default_value_t = 64)]
    latent: usize,
    /// Encoder point-wise widths, comma-separated.
    #[arg(long, default_value = "64,128,128", value_delimiter = ',')]
    encoder: Vec<usize>,
    /// Decoder hidden widths, comma-separated.
    #[arg(long, default_value = "256,512", value_delimiter = ',')]
    decoder: Vec<usize>,
    /// Fourier frequencies per axis.
    #[arg(long, default_value_t = 8)]
    fourier: usize,
    /// Weight of node ARAP.
    #[arg(long, default_value_t = 0.1)]
    lambda_arap: f64,
    /// Weight of node volume.
    #[arg(long, default_value_t = 0.1)]
    lambda_vol: f64,
    /// Weight of the latent-interpolation terms.
    #[arg(long, default_value_t = 0.1)]
    lambda_interp: f64,
    /// Unsupervised: train with the Chamfer distance to the input cloud instead of the
    /// template-ordered correspondences.
    #[arg(long)]
    chamfer: bool,
    /// Fraction of the partial-scan inputs cut off 0.7–1.15 m below their top (upper bodies
    /// close to the camera, as in the Skeltrack frames), placed as the registrar places a
    /// floorless cut-off scan.
    #[arg(long, default_value_t = 0.4)]
    crop_fraction: f32,
    /// Canonical frame of the inputs and outputs: `floor` (turned about the floor's up axis;
    /// the code carries a leaning or inverted body) or `body` (the trunk's own rotation taken
    /// out; the registrar's pose carries it). Recorded in the model; the registrar follows it.
    #[arg(long, value_enum, default_value_t = FrameArg::Floor)]
    frame: FrameArg,
    /// Tilt jitter of the body frame about its sideways and forward axes, ± degrees
    /// (`--frame body`).
    #[arg(long, default_value_t = 10.0)]
    tilt_jitter_deg: f32,
    /// Every N-th sample (by index) is held out for validation.
    #[arg(long, default_value_t = 20)]
    val_every: u32,
    /// Use only the first N samples (quick runs).
    #[arg(long)]
    limit: Option<usize>,
    /// Continue from `OUT/checkpoint` (same sizes, seed and batch). A larger --epochs
    /// extends the run: the cosine schedule is stretched over the new total, so the learning
    /// rate rises again before it decays.
    #[arg(long)]
    resume: bool,
    /// Replace an existing model in --out.
    #[arg(long)]
    force: bool,
    /// Train the trunk-axis network of a body-frame model instead of the prior, into
    /// `--out/axis.safetensors` (beside a `--frame body` model trained on the same data; the
    /// recipe: models/fast-motion/README.md). Uses --data, --epochs, --batch, --lr, --seed.
    #[arg(long)]
    axis_net: bool,
}

/// `--frame` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum FrameArg {
    Floor,
    Body,
}

/// Loads a training set as examples, with a progress bar.
pub fn load_examples(
    dir: &Path,
    limit: Option<usize>,
    basis: &deformstream::deform::Basis,
) -> Result<(u64, Vec<Example>)> {
    let meta = read_training_meta(dir)
        .with_context(|| format!("reading training set {}", dir.display()))?;
    let fitter = TargetFitter::new(basis)?;
    let mut indices: Vec<u32> = meta.samples.iter().map(|s| s.index).collect();
    if let Some(n) = limit {
        indices.truncate(n);
    }
    let bar = super::progress::counter(indices.len() as u64, "samples loaded");
    let loaded: Vec<Result<Option<Example>>> = indices
        .par_iter()
        .map(|&i| {
            let s = read_sample(dir, i)
                .with_context(|| format!("training sample {i} in {}", dir.display()))?;
            bar.inc(1);
            Ok(Example::from_sample(s, basis, &fitter))
        })
        .collect();
    bar.finish_and_clear();
    let mut out = Vec::new();
    let mut mismatched = 0;
    for r in loaded {
        match r? {
            Some(e) => out.push(e),
            None => mismatched += 1,
        }
    }
    if mismatched > 0 {
        bail!(
            "{mismatched} samples of {} have another template vertex count than the shipped template ({}); regenerate the set with this build's `deformstream synth shapes`",
            dir.display(),
            basis.n_vertices()
        );
    }
    Ok((meta.seed, out))
}

/// Runs `deformstream train`.
pub fn run(args: TrainArgs) -> Result<()> {
    if args.out.join("model.json").exists() && !args.resume && !args.force {
        bail!(
            "{} already holds a model; pass --force to replace it or --resume to continue",
            args.out.display()
        );
    }
    let cache = BasisCache::from_env();
    let shipped = default_basis(cache.as_ref()).context("loading the shipped deformation basis")?;
    let basis = &shipped.basis;
    let (data_seed, examples) = load_examples(&args.data, args.limit, basis)?;
    let (val, train_set): (Vec<Example>, Vec<Example>) = examples
        .into_iter()
        .partition(|e| args.val_every > 0 && e.index % args.val_every == 0);
    tracing::info!(
        "{} training and {} validation examples from {}",
        train_set.len(),
        val.len(),
        args.data.display()
    );
    if args.axis_net {
        let file = args.out.join(deformstream::model::axis::AXIS_FILE);
        if file.exists() && !args.force {
            bail!("{} exists (--force replaces it)", file.display());
        }
        std::fs::create_dir_all(&args.out)?;
        deformstream::model::axis::train(
            &train_set,
            &val,
            args.epochs,
            args.batch,
            args.lr,
            args.seed,
            &args.out,
        )?;
        return Ok(());
    }
    let mut sizes = ModelSizes::default_for(basis.n_nodes());
    sizes.latent = args.latent;
    sizes.encoder_widths = args.encoder.clone();
    sizes.decoder_widths = args.decoder.clone();
    sizes.fourier_frequencies = args.fourier;
    sizes.encoder_points = args.points;
    let mut config = TrainConfig::default_for(basis.n_nodes());
    config.sizes = sizes;
    config.epochs = args.epochs;
    config.batch = args.batch;
    config.lr = args.lr;
    config.points = args.points;
    config.seed = args.seed;
    config.lambda_arap = args.lambda_arap;
    config.lambda_vol = args.lambda_vol;
    config.lambda_interp = args.lambda_interp;
    config.chamfer = args.chamfer;
    config.crop_fraction = args.crop_fraction;
    config.frame = match args.frame {
        FrameArg::Floor => CanonicalFrame::Floor,
        FrameArg::Body => CanonicalFrame::Body,
    };
    if config.frame == CanonicalFrame::Body {
        config.tilt_jitter_deg = args.tilt_jitter_deg;
    }
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let record = TrainingRecord {
        command,
        data: args.data.display().to_string(),
        data_seed,
        train_samples: 0,
        val_samples: 0,
        config: config.clone(),
        epochs_done: 0,
        steps: 0,
        elapsed_s: 0.0,
        parameters: 0,
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:25} {pos}/{len} steps (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let epochs = config.epochs;
    let mut last_val = String::new();
    let meta = train(
        TrainJob {
            config,
            train: &train_set,
            val: &val,
            basis,
            basis_ref: BasisRef::of(&shipped.template.mesh, &shipped.nodes),
            out: &args.out,
            resume: args.resume,
            record,
        },
        &mut |ev| match ev {
            TrainEvent::Start {
                steps_per_epoch,
                start_epoch,
                epochs,
            } => {
                bar.set_length((steps_per_epoch * epochs) as u64);
                bar.set_position((steps_per_epoch * start_epoch) as u64);
                bar.reset_eta();
            }
            TrainEvent::Step { epoch, losses, .. } => {
                bar.inc(1);
                bar.set_message(format!(
                    "epoch {}/{epochs} loss {:.3} corr {:.2} cm² arap {:.4} vol {:.4} interp {:.4}{last_val}",
                    epoch + 1,
                    losses.total,
                    losses.corr,
                    losses.arap,
                    losses.vol,
                    losses.interp
                ));
            }
            TrainEvent::Epoch(m) => {
                last_val = format!(
                    " | val {:.2}/{:.2}/{:.2} cm",
                    m.val_partial_mean_cm, m.val_full_mean_cm, m.val_cropped_mean_cm
                );
                bar.suspend(|| {
                    tracing::info!(
                        "epoch {}: train corr {:.2} cm², val mean vertex error partial {:.2} cm (p95 {:.2}), full {:.2} cm (p95 {:.2}), cropped {:.2} cm (p95 {:.2}), lr {:.2e}",
                        m.epoch,
                        m.train.corr,
                        m.val_partial_mean_cm,
                        m.val_partial_p95_cm,
                        m.val_full_mean_cm,
                        m.val_full_p95_cm,
                        m.val_cropped_mean_cm,
                        m.val_cropped_p95_cm,
                        m.lr
                    )
                });
            }
        },
    )?;
    bar.finish_and_clear();
    if let Some(m) = meta.metrics {
        outln!(
            "wrote {}: {} epochs, val mean vertex error partial {:.2} cm, full {:.2} cm, cropped {:.2} cm",
            args.out.display(),
            m.epoch,
            m.val_partial_mean_cm,
            m.val_full_mean_cm,
            m.val_cropped_mean_cm
        );
    }
    Ok(())
}
