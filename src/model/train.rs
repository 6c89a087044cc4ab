//! Training the auto-encoder (paper eq. 6, docs/design.md §4) on `deformstream synth shapes` sets.
//!
//! Per batch: B examples, each a partial or full cloud of `points` points in a jittered
//! canonical frame ([`super::data`]); losses
//! - `corr`: supervised correspondence, the mean squared template-vertex error ‖Φ(U − U*)‖²/N
//!   in cm²;
//! - `arap`, `vol`: ARAP ‖JᵀJ − I‖²_F and volume (det J − 1)² at the nodes, mean per node;
//! - `interp`: ARAP + volume of decodes of α·z_a + (1 − α)·z_b for pairs in the batch.
//!
//! Adam with cosine learning-rate decay; a checkpoint (weights, Adam moments, epoch) after
//! every epoch, from which `--resume` continues with the same shuffles.

use super::data::{
    canonical_frame, crop_below_top, draw_points, Augment, Canonical, CanonicalFrame, Example,
    InputKind, TargetFitter, CROP_KEEP_M, CROP_MIN_POINTS,
};
use super::net::Net;
use super::{fourier, save_model, BasisRef, ModelError, ModelMeta, ModelSizes, MODEL_FORMAT};
use crate::deform::Basis;
use candle_core::{DType, Device, Tensor, Var};
use glam::Vec3;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Heading jitter of the augmentation, ± degrees. A cold start whose heading candidates are
/// at most twice this apart always has one inside the trained range; the registrar's default
/// 8 headings (45°) rely on refining the best candidates for the last few degrees.
pub const HEADING_JITTER_DEG: f32 = 15.0;

/// Template vertices used by the Chamfer term: every this many.
pub const CHAMFER_VERTEX_STRIDE: usize = 6;

/// Training settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainConfig {
    /// Network sizes.
    pub sizes: ModelSizes,
    /// Epochs.
    pub epochs: usize,
    /// Examples per step.
    pub batch: usize,
    /// Initial learning rate (cosine decay to a tenth).
    pub lr: f64,
    /// Points per input cloud.
    pub points: usize,
    /// Seed of initialisation, shuffles and augmentation.
    pub seed: u64,
    /// Weight of the node ARAP term.
    pub lambda_arap: f64,
    /// Weight of the node volume term.
    pub lambda_vol: f64,
    /// Weight of the latent-interpolation terms.
    pub lambda_interp: f64,
    /// Heading jitter, ± degrees.
    pub heading_jitter_deg: f32,
    /// Origin jitter, ± metres (horizontal).
    pub shift_xz_m: f32,
    /// Origin jitter, ± metres (vertical).
    pub shift_y_m: f32,
    /// Fraction of partial-scan inputs.
    pub partial_fraction: f32,
    /// Unsupervised: Chamfer distance to the input cloud (one-sided scan→model for partial
    /// inputs) instead of the supervised correspondence term.
    #[serde(default)]
    pub chamfer: bool,
    /// Fraction of the partial-scan inputs cut off below a height (upper-body close-ups,
    /// [`InputKind::Cropped`]). 0 in sidecars written before it existed.
    #[serde(default)]
    pub crop_fraction: f32,
    /// The canonical frame of inputs and outputs (the floor's in sidecars written before it
    /// existed); the registrar reads it from the model.
    #[serde(default)]
    pub frame: CanonicalFrame,
    /// Tilt jitter of the body frame, ± degrees (`frame = body` only; 0 before it existed).
    #[serde(default)]
    pub tilt_jitter_deg: f32,
}

impl TrainConfig {
    /// The shipped recipe for K nodes.
    pub fn default_for(nodes: usize) -> Self {
        Self {
            sizes: ModelSizes::default_for(nodes),
            epochs: 20,
            batch: 32,
            lr: 2e-3,
            points: 512,
            seed: 0,
            lambda_arap: 0.1,
            lambda_vol: 0.1,
            lambda_interp: 0.1,
            heading_jitter_deg: HEADING_JITTER_DEG,
            shift_xz_m: 0.03,
            shift_y_m: 0.01,
            partial_fraction: 0.7,
            chamfer: false,
            crop_fraction: 0.4,
            frame: CanonicalFrame::Floor,
            tilt_jitter_deg: 0.0,
        }
    }

    fn augment(&self) -> Augment {
        Augment {
            heading_jitter: self.heading_jitter_deg.to_radians(),
            shift_xz: self.shift_xz_m,
            shift_y: self.shift_y_m,
            partial_fraction: self.partial_fraction,
            tilt_jitter: self.tilt_jitter_deg.to_radians(),
        }
    }
}

/// How a model was trained (sidecar).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainingRecord {
    /// The command line.
    pub command: String,
    /// The training-set folder.
    pub data: String,
    /// Its generator seed.
    pub data_seed: u64,
    /// Examples trained on.
    pub train_samples: usize,
    /// Examples validated on.
    pub val_samples: usize,
    /// Settings.
    pub config: TrainConfig,
    /// Epochs done.
    pub epochs_done: usize,
    /// Steps done.
    pub steps: usize,
    /// Wall time of all sessions (s).
    pub elapsed_s: f64,
    /// Parameter count.
    pub parameters: usize,
}

/// Loss terms of a step or an epoch's mean.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Losses {
    /// Weighted total.
    pub total: f64,
    /// Mean squared vertex error, cm².
    pub corr: f64,
    /// ARAP per node.
    pub arap: f64,
    /// Volume per node.
    pub vol: f64,
    /// Interpolation ARAP + volume per node.
    pub interp: f64,
}

/// Validation after an epoch.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct EpochMetrics {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Mean training losses.
    pub train: Losses,
    /// Validation: mean vertex error for partial inputs, cm.
    pub val_partial_mean_cm: f64,
    /// 95th percentile, partial, cm.
    pub val_partial_p95_cm: f64,
    /// Mean vertex error for full inputs, cm.
    pub val_full_mean_cm: f64,
    /// 95th percentile, full, cm.
    pub val_full_p95_cm: f64,
    /// Mean vertex error for cropped partial inputs (upper bodies), cm; 0 in histories
    /// written before it was measured.
    #[serde(default)]
    pub val_cropped_mean_cm: f64,
    /// 95th percentile, cropped, cm.
    #[serde(default)]
    pub val_cropped_p95_cm: f64,
    /// Learning rate at the end of the epoch.
    pub lr: f64,
}

/// What the training loop reports.
pub enum TrainEvent<'a> {
    /// Training starts (`start_epoch` > 0 when resumed).
    Start {
        /// Steps per epoch.
        steps_per_epoch: usize,
        /// First epoch to run (0-based).
        start_epoch: usize,
        /// Last epoch.
        epochs: usize,
    },
    /// A step finished.
    Step {
        /// Epoch (0-based).
        epoch: usize,
        /// Step within it.
        step: usize,
        /// Its losses.
        losses: &'a Losses,
    },
    /// An epoch finished and was validated.
    Epoch(&'a EpochMetrics),
}

/// Dense tensors of the basis for the losses.
pub struct LossTensors {
    /// ΦᵀΦ, K×K.
    gram: Tensor,
    /// ∂Φ_j/∂x_c at node i, three K×K matrices.
    grad: [Tensor; 3],
    n_vertices: usize,
    /// Φ at every 6th template vertex (S×K) and their rest positions (S×3), for Chamfer.
    phi_sub: Tensor,
    rest_sub: Tensor,
}

impl LossTensors {
    /// From the basis and its fitter.
    pub fn new(basis: &Basis, fitter: &TargetFitter, dev: &Device) -> Result<Self, ModelError> {
        let k = basis.n_nodes();
        let gram = Tensor::from_slice(&fitter.gram, (k, k), dev)?;
        let mut g = [
            vec![0.0f32; k * k],
            vec![0.0f32; k * k],
            vec![0.0f32; k * k],
        ];
        for i in 0..k {
            let (cols, vals) = basis.grad_phi_nodes.row(i);
            for (&j, v) in cols.iter().zip(vals) {
                g[0][i * k + j as usize] = v.x;
                g[1][i * k + j as usize] = v.y;
                g[2][i * k + j as usize] = v.z;
            }
        }
        let [gx, gy, gz] = g;
        let sub: Vec<usize> = (0..basis.n_vertices())
            .step_by(CHAMFER_VERTEX_STRIDE)
            .collect();
        let mut phi = vec![0.0f32; sub.len() * k];
        for (r, &i) in sub.iter().enumerate() {
            let (cols, vals) = basis.phi.row(i);
            for (&c, &v) in cols.iter().zip(vals) {
                phi[r * k + c as usize] = v;
            }
        }
        let rest: Vec<f32> = sub.iter().flat_map(|&i| basis.rest[i].to_array()).collect();
        let phi_sub = Tensor::from_vec(phi, (sub.len(), k), dev)?;
        let rest_sub = Tensor::from_vec(rest, (sub.len(), 3), dev)?;
        Ok(Self {
            phi_sub,
            rest_sub,
            gram,
            grad: [
                Tensor::from_vec(gx, (k, k), dev)?,
                Tensor::from_vec(gy, (k, k), dev)?,
                Tensor::from_vec(gz, (k, k), dev)?,
            ],
            n_vertices: basis.n_vertices(),
        })
    }

    /// Mean squared vertex error in cm² of U against targets, both (B, K, 3).
    pub fn corr(&self, u: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
        let d = (u - target)?;
        let md = self.gram.broadcast_matmul(&d)?;
        let b = u.dim(0)?;
        (d * md)?.sum_all()? * (1e4 / (b * self.n_vertices) as f64)
    }

    /// Chamfer term in cm²: mean squared distance of each input point to the nearest decoded
    /// template vertex (subsampled), plus, for full inputs, of each vertex to the nearest
    /// input point. `points` (B, N, 3), `full` (B, 1).
    pub fn chamfer(
        &self,
        u: &Tensor,
        points: &Tensor,
        full: &Tensor,
    ) -> candle_core::Result<Tensor> {
        let v = self
            .phi_sub
            .broadcast_matmul(u)?
            .broadcast_add(&self.rest_sub)?; // (B, S, 3)
        let x2 = points.sqr()?.sum_keepdim(2)?; // (B, N, 1)
        let v2 = v.sqr()?.sum_keepdim(2)?.transpose(1, 2)?; // (B, 1, S)
        let xv = points.matmul(&v.transpose(1, 2)?.contiguous()?)?; // (B, N, S)
        let d2 = (x2.broadcast_add(&v2)? - (xv * 2.0)?)?.relu()?;
        let s2m = d2.min(2)?.mean(1)?; // (B)
        let m2s = d2.min(1)?.mean(1)?; // (B)
        let per = (s2m + (m2s * full.squeeze(1)?)?)?;
        per.mean_all()? * 1e4
    }

    /// ARAP and volume, mean per node, of U (B, K, 3).
    pub fn regularisers(&self, u: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let (b, k, _) = u.dims3()?;
        // J[b, i, a, c] = δ_ac + Σ_j ∂_cΦ_j(q_i) U[b, j, a].
        let cols = self
            .grad
            .iter()
            .map(|g| g.broadcast_matmul(u))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let eye = Tensor::eye(3, DType::F32, u.device())?;
        let j = Tensor::stack(&cols, 3)?.broadcast_add(&eye)?;
        let jtj = j.transpose(2, 3)?.contiguous()?.matmul(&j)?;
        let arap = jtj.broadcast_sub(&eye)?.sqr()?.sum_all()? / (b * k) as f64;
        let f = j.reshape((b, k, 9))?;
        let e = |i: usize| f.narrow(2, i, 1);
        let (j0, j1, j2, j3, j4, j5, j6, j7, j8) = (
            e(0)?,
            e(1)?,
            e(2)?,
            e(3)?,
            e(4)?,
            e(5)?,
            e(6)?,
            e(7)?,
            e(8)?,
        );
        let det = ((&j0 * ((&j4 * &j8)? - (&j5 * &j7)?)?)?
            - (&j1 * ((&j3 * &j8)? - (&j5 * &j6)?)?)?
            + (&j2 * ((&j3 * &j7)? - (&j4 * &j6)?)?)?)?;
        let vol = (det - 1.0)?.sqr()?.sum_all()? / (b * k) as f64;
        Ok((arap?, vol?))
    }
}

/// Adam on candle vars with its state kept so a checkpoint can resume it.
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken.
    pub t: usize,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    /// Fresh state for `vars`.
    pub fn new(vars: Vec<(String, Var)>) -> candle_core::Result<Self> {
        let m = vars
            .iter()
            .map(|(_, v)| v.zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| v.zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self {
            vars,
            m,
            v,
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        })
    }

    /// One step on `loss` with learning rate `lr`.
    pub fn step(&mut self, loss: &Tensor, lr: f64) -> candle_core::Result<()> {
        let grads = loss.backward()?;
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var) else { continue };
            // Detached throughout: no step may keep the previous steps' graphs alive.
            let g = g.detach();
            let m = ((&self.m[i] * self.beta1)? + (&g * (1.0 - self.beta1))?)?.detach();
            let v = ((&self.v[i] * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?.detach();
            let upd = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + self.eps)?)?;
            let next = (var.as_tensor().detach() - (upd * lr)?)?.detach();
            var.set(&next)?;
            self.m[i] = m;
            self.v[i] = v;
        }
        Ok(())
    }

    /// The moments as named tensors.
    pub fn state(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (i, (n, _)) in self.vars.iter().enumerate() {
            out.insert(format!("m.{n}"), self.m[i].clone());
            out.insert(format!("v.{n}"), self.v[i].clone());
        }
        out
    }

    /// Restores moments saved by [`Adam::state`].
    pub fn restore(&mut self, state: &BTreeMap<String, Tensor>, t: usize) -> Result<(), String> {
        for (i, (n, var)) in self.vars.iter().enumerate() {
            let m = state
                .get(&format!("m.{n}"))
                .ok_or_else(|| format!("checkpoint lacks m.{n}"))?;
            let v = state
                .get(&format!("v.{n}"))
                .ok_or_else(|| format!("checkpoint lacks v.{n}"))?;
            if m.dims() != var.dims() || v.dims() != var.dims() {
                return Err(format!("checkpoint moments of {n} have another shape"));
            }
            self.m[i] = m.clone();
            self.v[i] = v.clone();
        }
        self.t = t;
        Ok(())
    }
}

/// A batch in tensors.
pub struct Batch {
    /// (B, N, F) Fourier features.
    pub features: Tensor,
    /// (B, K, 3) targets.
    pub target: Tensor,
    /// (B, N, 3) input points (canonical frame).
    pub points: Tensor,
    /// (B, 1): 1 for full-surface inputs, 0 for partial scans.
    pub full: Tensor,
}

/// Builds one canonical-frame example: input points and target U.
pub fn make_example(
    ex: &Example,
    kind: InputKind,
    cfg: &TrainConfig,
    nodes: &[Vec3],
    rng: &mut StdRng,
    points: &mut Vec<Vec3>,
    target: &mut Vec<Vec3>,
) -> Canonical {
    let mut cropped = Vec::new();
    let (cloud, floor_y, is_cropped) = match kind {
        InputKind::Cropped if !ex.partial.is_empty() => {
            let keep = rng.random_range(CROP_KEEP_M.0..CROP_KEEP_M.1);
            let floor_y = crop_below_top(&ex.partial, keep, &mut cropped);
            if cropped.len() >= CROP_MIN_POINTS {
                (&cropped, floor_y, true)
            } else {
                (&ex.partial, 0.0, false)
            }
        }
        InputKind::Partial | InputKind::Cropped if !ex.partial.is_empty() => {
            (&ex.partial, 0.0, false)
        }
        _ => (&ex.full, 0.0, false),
    };
    let frame = canonical_frame(
        cloud,
        floor_y,
        is_cropped,
        ex,
        cfg.frame,
        &cfg.augment(),
        rng,
    );
    draw_points(cloud, cfg.points, rng, points);
    for p in points.iter_mut() {
        *p = frame.to_canonical(*p);
    }
    frame.transform_u(&ex.target_u, nodes, target);
    frame
}

fn batch_tensors(
    items: &[(usize, InputKind, u64)],
    examples: &[Example],
    cfg: &TrainConfig,
    nodes: &[Vec3],
    freqs: &[f32],
    dev: &Device,
) -> Result<Batch, ModelError> {
    let fw = fourier::width(freqs.len());
    let per: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = items
        .par_iter()
        .map(|&(i, kind, seed)| {
            let mut rng = StdRng::seed_from_u64(seed);
            let (mut pts, mut tgt) = (Vec::new(), Vec::new());
            make_example(&examples[i], kind, cfg, nodes, &mut rng, &mut pts, &mut tgt);
            let arr: Vec<[f32; 3]> = pts.iter().map(|p| p.to_array()).collect();
            let mut f = Vec::new();
            fourier::encode_points(&arr, freqs, &mut f);
            let flat: Vec<f32> = arr.iter().flatten().copied().collect();
            (f, tgt.iter().flat_map(|v| v.to_array()).collect(), flat)
        })
        .collect();
    let b = items.len();
    let mut feats = Vec::with_capacity(b * cfg.points * fw);
    let mut tg = Vec::with_capacity(b * nodes.len() * 3);
    let mut pts = Vec::with_capacity(b * cfg.points * 3);
    for (f, t, p) in per {
        feats.extend(f);
        tg.extend(t);
        pts.extend(p);
    }
    let full: Vec<f32> = items
        .iter()
        .map(|&(_, k, _)| if k == InputKind::Full { 1.0 } else { 0.0 })
        .collect();
    Ok(Batch {
        features: Tensor::from_vec(feats, (b, cfg.points, fw), dev)?,
        target: Tensor::from_vec(tg, (b, nodes.len(), 3), dev)?,
        points: Tensor::from_vec(pts, (b, cfg.points, 3), dev)?,
        full: Tensor::from_vec(full, (b, 1), dev)?,
    })
}

fn item_seed(seed: u64, epoch: usize, index: usize) -> u64 {
    crate::synth::recording::frame_seed(
        seed ^ 0x0074_7261_696e,
        ((epoch as u64) << 32) | index as u64,
    )
}

/// Losses of one batch (graph kept for backward).
pub fn batch_losses(
    net: &Net,
    batch: &Batch,
    lt: &LossTensors,
    cfg: &TrainConfig,
    alphas: &[f32],
) -> Result<(Tensor, Losses), ModelError> {
    let z = net.encode(&batch.features)?;
    let u = net.decode(&z)?;
    let corr = lt.corr(&u, &batch.target)?;
    let (arap, vol) = lt.regularisers(&u)?;
    let b = z.dim(0)?;
    // The data term: supervised correspondence, or Chamfer when unsupervised (the supervised
    // error is then only reported).
    let data = if cfg.chamfer {
        lt.chamfer(&u, &batch.points, &batch.full)?
    } else {
        corr.clone()
    };
    let mut total = ((&data + (&arap * cfg.lambda_arap)?)? + (&vol * cfg.lambda_vol)?)?;
    let mut interp_v = 0.0;
    if cfg.lambda_interp > 0.0 && b > 1 {
        let zb = Tensor::cat(&[z.narrow(0, 1, b - 1)?, z.narrow(0, 0, 1)?], 0)?;
        let a = Tensor::from_slice(alphas, (b, 1), z.device())?;
        let one_minus = (a.ones_like()? - &a)?;
        let zm = (z.broadcast_mul(&a)? + zb.broadcast_mul(&one_minus)?)?;
        let um = net.decode(&zm)?;
        let (ia, iv) = lt.regularisers(&um)?;
        let interp = (ia + iv)?;
        interp_v = interp.to_scalar::<f32>()? as f64;
        total = (total + (interp * cfg.lambda_interp)?)?;
    }
    let losses = Losses {
        total: total.to_scalar::<f32>()? as f64,
        corr: corr.to_scalar::<f32>()? as f64,
        arap: arap.to_scalar::<f32>()? as f64,
        vol: vol.to_scalar::<f32>()? as f64,
        interp: interp_v,
    };
    Ok((total, losses))
}

/// Validation: fixed canonical frames (seeded per example), partial, full and cropped inputs
/// (in that order); mean and p95 template-vertex error in cm.
pub fn validate(
    net: &Net,
    examples: &[Example],
    basis: &Basis,
    cfg: &TrainConfig,
) -> Result<[(f64, f64); 3], ModelError> {
    let dev = Device::Cpu;
    let freqs = net.sizes.frequencies();
    let decoder = net.decoder_kernel()?;
    let mut out = [(0.0, 0.0); 3];
    let mut vcfg = cfg.clone();
    vcfg.points = net.sizes.encoder_points;
    for (slot, kind) in [InputKind::Partial, InputKind::Full, InputKind::Cropped]
        .into_iter()
        .enumerate()
    {
        let mut errs: Vec<f32> = Vec::new();
        for chunk in examples.chunks(16) {
            let items: Vec<(usize, InputKind, u64)> = (0..chunk.len())
                .map(|i| {
                    (
                        i,
                        kind,
                        item_seed(cfg.seed ^ 0x76616c, 0, chunk[i].index as usize),
                    )
                })
                .collect();
            let batch = batch_tensors(&items, chunk, &vcfg, &basis.nodes, &freqs, &dev)?;
            let z = net.encode(&batch.features)?;
            let zs: Vec<Vec<f32>> = z.to_vec2()?;
            let targets: Vec<Vec<f32>> = batch.target.flatten_from(1)?.to_vec2()?;
            let mut ws = super::DecoderWork::new(&decoder);
            let mut pred = vec![Vec3::ZERO; basis.n_vertices()];
            let mut truth = vec![Vec3::ZERO; basis.n_vertices()];
            for (z, t) in zs.iter().zip(&targets) {
                decoder.forward(z, &mut ws);
                let tu: Vec<Vec3> = t
                    .chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2]))
                    .collect();
                basis
                    .deform_into(ws.u(), &mut pred)
                    .map_err(|e| ModelError::Train(e.to_string()))?;
                basis
                    .deform_into(&tu, &mut truth)
                    .map_err(|e| ModelError::Train(e.to_string()))?;
                errs.extend(pred.iter().zip(&truth).map(|(a, b)| a.distance(*b) * 100.0));
            }
        }
        out[slot] = mean_p95(&mut errs);
    }
    Ok(out)
}

/// Mean and 95th percentile.
pub fn mean_p95(v: &mut [f32]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    let k = ((v.len() - 1) as f64 * 0.95).round() as usize;
    let (_, p, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    (mean, *p as f64)
}

/// Training state on disk (`checkpoint/` inside the output folder).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct CheckpointState {
    epochs_done: usize,
    steps: usize,
    elapsed_s: f64,
    config: TrainConfig,
    history: Vec<EpochMetrics>,
}

/// Inputs of a training run.
pub struct TrainJob<'a> {
    /// Settings.
    pub config: TrainConfig,
    /// Training examples.
    pub train: &'a [Example],
    /// Validation examples.
    pub val: &'a [Example],
    /// The basis the decoder's U belongs to.
    pub basis: &'a Basis,
    /// Its template/nodes reference for the sidecar.
    pub basis_ref: BasisRef,
    /// Output folder.
    pub out: &'a Path,
    /// Continue from `out/checkpoint`.
    pub resume: bool,
    /// The sidecar's training record template (command, data); counts filled in here.
    pub record: TrainingRecord,
}

/// Trains and writes `out/model.safetensors` + `out/model.json` (and `out/checkpoint/` after
/// every epoch). Returns the final sidecar.
pub fn train(
    job: TrainJob<'_>,
    report: &mut dyn FnMut(TrainEvent<'_>),
) -> Result<ModelMeta, ModelError> {
    let dev = Device::Cpu;
    let cfg = &job.config;
    cfg.sizes.validate().map_err(ModelError::Train)?;
    if job.train.is_empty() {
        return Err(ModelError::Train("no training examples".into()));
    }
    if cfg.batch == 0 || cfg.points == 0 || cfg.epochs == 0 {
        return Err(ModelError::Train(
            "batch, points and epochs must be positive".into(),
        ));
    }
    let fitter = TargetFitter::new(job.basis)?;
    let lt = LossTensors::new(job.basis, &fitter, &dev)?;
    let ckpt = job.out.join("checkpoint");
    let mut net = Net::new(&cfg.sizes, cfg.seed, &dev)?;
    let mut adam;
    let mut state = CheckpointState {
        epochs_done: 0,
        steps: 0,
        elapsed_s: 0.0,
        config: cfg.clone(),
        history: Vec::new(),
    };
    if job.resume {
        let side = ckpt.join("state.json");
        let text = std::fs::read_to_string(&side).map_err(|source| ModelError::Io {
            path: side.clone(),
            source,
        })?;
        state = serde_json::from_str(&text).map_err(|e| ModelError::Format {
            path: side.clone(),
            message: e.to_string(),
        })?;
        if state.config.sizes != cfg.sizes
            || state.config.seed != cfg.seed
            || state.config.batch != cfg.batch
        {
            return Err(ModelError::Mismatch {
                path: side,
                message: "the checkpoint was made with other sizes, seed or batch; resume with the same settings".into(),
            });
        }
        let load = |name: &str| -> Result<BTreeMap<String, Tensor>, ModelError> {
            let p = ckpt.join(name);
            Ok(candle_core::safetensors::load(&p, &dev)
                .map_err(|e| ModelError::Format {
                    path: p.clone(),
                    message: e.to_string(),
                })?
                .into_iter()
                .collect())
        };
        net = Net::from_tensors(&cfg.sizes, &load(super::WEIGHTS_FILE)?, &dev).map_err(
            |message| ModelError::Format {
                path: ckpt.join(super::WEIGHTS_FILE),
                message,
            },
        )?;
        adam = Adam::new(
            net.named_vars()
                .into_iter()
                .map(|(n, v)| (n, v.clone()))
                .collect(),
        )?;
        adam.restore(&load("adam.safetensors")?, state.steps)
            .map_err(|message| ModelError::Format {
                path: ckpt.join("adam.safetensors"),
                message,
            })?;
    } else {
        adam = Adam::new(
            net.named_vars()
                .into_iter()
                .map(|(n, v)| (n, v.clone()))
                .collect(),
        )?;
    }
    let freqs = cfg.sizes.frequencies();
    let steps_per_epoch = job.train.len().div_ceil(cfg.batch);
    let total_steps = steps_per_epoch * cfg.epochs;
    report(TrainEvent::Start {
        steps_per_epoch,
        start_epoch: state.epochs_done,
        epochs: cfg.epochs,
    });
    let started = Instant::now();
    let elapsed_before = state.elapsed_s;
    let mut lr = cfg.lr;
    for epoch in state.epochs_done..cfg.epochs {
        let mut order: Vec<usize> = (0..job.train.len()).collect();
        let mut rng = StdRng::seed_from_u64(item_seed(cfg.seed, epoch, usize::MAX >> 1));
        order.shuffle(&mut rng);
        let mut sum = Losses::default();
        for (step, chunk) in order.chunks(cfg.batch).enumerate() {
            let items: Vec<(usize, InputKind, u64)> = chunk
                .iter()
                .map(|&i| {
                    let kind = if rng.random::<f32>() < cfg.partial_fraction {
                        if rng.random::<f32>() < cfg.crop_fraction {
                            InputKind::Cropped
                        } else {
                            InputKind::Partial
                        }
                    } else {
                        InputKind::Full
                    };
                    (i, kind, item_seed(cfg.seed, epoch, i))
                })
                .collect();
            let alphas: Vec<f32> = (0..chunk.len()).map(|_| rng.random::<f32>()).collect();
            let batch = batch_tensors(&items, job.train, cfg, &job.basis.nodes, &freqs, &dev)?;
            let (loss, losses) = batch_losses(&net, &batch, &lt, cfg, &alphas)?;
            if !losses.total.is_finite() {
                return Err(ModelError::Train(format!(
                    "loss became {} at epoch {} step {step}",
                    losses.total,
                    epoch + 1
                )));
            }
            let progress = (state.steps as f64) / total_steps.max(1) as f64;
            lr = cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()));
            adam.step(&loss, lr)?;
            state.steps += 1;
            sum.total += losses.total;
            sum.corr += losses.corr;
            sum.arap += losses.arap;
            sum.vol += losses.vol;
            sum.interp += losses.interp;
            report(TrainEvent::Step {
                epoch,
                step,
                losses: &losses,
            });
        }
        let n = steps_per_epoch as f64;
        let train_mean = Losses {
            total: sum.total / n,
            corr: sum.corr / n,
            arap: sum.arap / n,
            vol: sum.vol / n,
            interp: sum.interp / n,
        };
        let [(pm, pp), (fm, fp), (cm, cp)] = if job.val.is_empty() {
            [(f64::NAN, f64::NAN); 3]
        } else {
            validate(&net, job.val, job.basis, cfg)?
        };
        let metrics = EpochMetrics {
            epoch: epoch + 1,
            train: train_mean,
            val_partial_mean_cm: pm,
            val_partial_p95_cm: pp,
            val_full_mean_cm: fm,
            val_full_p95_cm: fp,
            val_cropped_mean_cm: cm,
            val_cropped_p95_cm: cp,
            lr,
        };
        state.history.push(metrics);
        state.epochs_done = epoch + 1;
        state.elapsed_s = elapsed_before + started.elapsed().as_secs_f64();
        // Checkpoint.
        std::fs::create_dir_all(&ckpt).map_err(|source| ModelError::Io {
            path: ckpt.clone(),
            source,
        })?;
        candle_core::safetensors::save(
            &super::hashed(net.tensors()),
            ckpt.join(super::WEIGHTS_FILE),
        )?;
        candle_core::safetensors::save(
            &super::hashed(adam.state()),
            ckpt.join("adam.safetensors"),
        )?;
        let sp = ckpt.join("state.json");
        std::fs::write(
            &sp,
            serde_json::to_string_pretty(&state).expect("state serialises"),
        )
        .map_err(|source| ModelError::Io { path: sp, source })?;
        std::fs::write(
            job.out.join("history.json"),
            serde_json::to_string_pretty(&state.history).expect("history serialises"),
        )
        .map_err(|source| ModelError::Io {
            path: job.out.join("history.json"),
            source,
        })?;
        report(TrainEvent::Epoch(&metrics));
    }
    let mut record = job.record;
    record.train_samples = job.train.len();
    record.val_samples = job.val.len();
    record.config = cfg.clone();
    record.epochs_done = state.epochs_done;
    record.steps = state.steps;
    record.elapsed_s = state.elapsed_s;
    record.parameters = net.parameter_count();
    let meta = ModelMeta {
        format: MODEL_FORMAT.into(),
        version: 1,
        sizes: cfg.sizes.clone(),
        basis: job.basis_ref,
        training: Some(record),
        metrics: state.history.last().copied(),
    };
    save_model(&net, &meta, job.out)?;
    Ok(meta)
}
