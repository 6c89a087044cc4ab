//! Held-out evaluation of a model (`deformstream model eval`): mean and 95th-percentile
//! template-vertex error of the reconstruction, for partial, full and cropped (upper-body) inputs, straight out of
//! the auto-encoder and after test-time refinement of z (paper eq. 11).
//!
//! Refinement minimises, over z only, the data term of the input cloud X against the decoded
//! template V(z) = rest + Φ·Dec(z): one-sided scan→model ⟨min_v ‖x − v‖²⟩ for partial input
//! (the camera sees one side), symmetric Chamfer for full input, plus λ·(ARAP + volume) at
//! the nodes; Adam on z through the hand-written decoder's VJP.

use super::data::{Example, InputKind};
use super::train::{make_example, mean_p95, TrainConfig};
use super::{DecoderWork, ModelError, Prior};
use crate::deform::Basis;
use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::rngs::StdRng;
use rand::SeedableRng;
use serde::Serialize;

/// Refinement settings.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct RefineConfig {
    /// Adam steps.
    pub steps: usize,
    /// Adam learning rate on z.
    pub lr: f32,
    /// Weight of ARAP + volume (per node mean) against the data term (m²).
    pub lambda_reg: f32,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            steps: 60,
            lr: 2e-2,
            lambda_reg: 1e-4,
        }
    }
}

/// Errors of one input kind.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct KindErrors {
    /// Examples.
    pub examples: usize,
    /// Mean vertex error of Dec(Enc(X)), cm.
    pub mean_cm: f64,
    /// Its 95th percentile, cm.
    pub p95_cm: f64,
    /// Mean vertex error after refinement, cm.
    pub refined_mean_cm: f64,
    /// Its 95th percentile, cm.
    pub refined_p95_cm: f64,
    /// Mean wall time of one refinement, ms.
    pub refine_ms: f64,
}

/// The report of `model eval`.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Where the model came from.
    pub model: String,
    /// What the held-out set is.
    pub set: String,
    /// Partial (single-view) inputs.
    pub partial: KindErrors,
    /// Full-surface inputs.
    pub full: KindErrors,
    /// Single-view inputs cut off below a height (upper bodies close to the camera).
    pub cropped: KindErrors,
    /// Single-view partial inputs by the body's standing height (when the heights are
    /// known): does the prior hold for short and tall bodies alike (issue 22)?
    pub by_height: Vec<HeightBand>,
    /// Refinement used.
    pub refine: RefineConfig,
    /// Latency medians on this machine.
    pub latency: Latency,
}

/// The partial-input errors of the bodies whose standing height lies in one band.
#[derive(Clone, Debug, Default, Serialize)]
pub struct HeightBand {
    /// The band, metres: `[lo, hi)`.
    pub from_m: f32,
    /// Its upper end, metres.
    pub to_m: f32,
    /// Bodies in it.
    pub examples: usize,
    /// Mean vertex error of Dec(Enc(X)), cm.
    pub mean_cm: f64,
    /// Mean vertex error after refinement, cm.
    pub refined_mean_cm: f64,
}

/// The bands of [`EvalReport::by_height`]: adults of 1.5–2.1 m (issue 22's range) in 15 cm
/// steps, the outer two open (0 and 3 m stand for no bound).
pub const HEIGHT_BANDS_M: [f32; 5] = [0.0, 1.6, 1.75, 1.9, 3.0];

/// Median latencies of the model's parts (one thread of the caller).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Latency {
    /// Encoder on a 2,000-point cloud, ms.
    pub encoder_2000_ms: f64,
    /// Decoder forward + backward to z, µs.
    pub decoder_fwd_bwd_us: f64,
    /// Decoder Jacobian dU/dz (with its forward), ms.
    pub decoder_jacobian_ms: f64,
}

fn median_of(mut f: impl FnMut(), runs: usize) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = std::time::Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// Measures [`Latency`] on `cloud` (its first 2,000 points).
pub fn latency(prior: &Prior, cloud: &[Vec3]) -> Result<Latency, ModelError> {
    let pts = &cloud[..cloud.len().min(2000)];
    let z = prior.encoder.encode(pts)?;
    let enc = median_of(|| drop(prior.encoder.encode(pts)), 30);
    let dec = &prior.decoder;
    let mut ws = DecoderWork::new(dec);
    let gu = vec![Vec3::splat(0.01); dec.n_nodes()];
    let mut gz = vec![0.0; dec.latent_dim()];
    let fb = median_of(
        || {
            dec.forward(&z, &mut ws);
            dec.backward(&mut ws, &gu, &mut gz);
        },
        300,
    );
    let mut jac = vec![0.0; 3 * dec.n_nodes() * dec.latent_dim()];
    let jm = median_of(
        || {
            dec.forward(&z, &mut ws);
            dec.jacobian(&mut ws, &mut jac);
        },
        20,
    );
    Ok(Latency {
        encoder_2000_ms: enc * 1e3,
        decoder_fwd_bwd_us: fb * 1e6,
        decoder_jacobian_ms: jm * 1e3,
    })
}

/// Refines z on `input` (canonical frame) from `z0`; returns the refined z.
pub fn refine_z(
    prior: &Prior,
    basis: &Basis,
    input: &[Vec3],
    symmetric: bool,
    z0: &[f32],
    cfg: &RefineConfig,
) -> Result<Vec<f32>, ModelError> {
    let dec = &prior.decoder;
    let mut ws = DecoderWork::new(dec);
    let mut z = z0.to_vec();
    let d = z.len();
    let (mut m, mut v) = (vec![0.0f32; d], vec![0.0f32; d]);
    let mut verts = vec![Vec3::ZERO; basis.n_vertices()];
    let mut gv = vec![Vec3::ZERO; basis.n_vertices()];
    let mut gu = vec![Vec3::ZERO; basis.n_nodes()];
    let mut gz = vec![0.0f32; d];
    let mut vp: Vec<[f32; 3]> = Vec::with_capacity(basis.n_vertices());
    let input_pts: Vec<[f32; 3]> = input.iter().map(|p| p.to_array()).collect();
    let input_tree = ImmutableKdTree::<f32, 3>::new_from_slice(&input_pts)
        .map_err(|e| ModelError::Input(format!("k-d tree over the input: {e}")))?;
    let df = |e: crate::deform::DeformError| ModelError::Input(e.to_string());
    for t in 1..=cfg.steps {
        dec.forward(&z, &mut ws);
        basis.deform_into(ws.u(), &mut verts).map_err(df)?;
        gv.fill(Vec3::ZERO);
        vp.clear();
        vp.extend(verts.iter().map(|p| p.to_array()));
        let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&vp)
            .map_err(|e| ModelError::Input(format!("k-d tree over the template: {e}")))?;
        let wx = 1.0 / input.len() as f32;
        for p in input {
            let nn = tree
                .query(&p.to_array())
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute();
            let i = nn.item as usize;
            gv[i] += (verts[i] - *p) * (2.0 * wx);
        }
        if symmetric {
            let wv = 1.0 / verts.len() as f32;
            for (i, q) in verts.iter().enumerate() {
                let nn = input_tree
                    .query(&q.to_array())
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                gv[i] += (*q - input[nn.item as usize]) * (2.0 * wv);
            }
        }
        basis.phi_transpose_mul_into(&gv, &mut gu).map_err(df)?;
        let w = cfg.lambda_reg / basis.n_nodes() as f32;
        basis
            .regularisers_accumulate(ws.u(), w, w, &mut gu)
            .map_err(df)?;
        dec.backward(&mut ws, &gu, &mut gz);
        let (b1, b2) = (0.9f32, 0.999f32);
        let (c1, c2) = (1.0 - b1.powi(t as i32), 1.0 - b2.powi(t as i32));
        for k in 0..d {
            m[k] = b1 * m[k] + (1.0 - b1) * gz[k];
            v[k] = b2 * v[k] + (1.0 - b2) * gz[k] * gz[k];
            z[k] -= cfg.lr * (m[k] / c1) / ((v[k] / c2).sqrt() + 1e-8);
        }
    }
    Ok(z)
}

/// Evaluates `prior` on `examples` (canonical frames drawn with the training augmentation,
/// seeded per example); `heights` (one per example, metres, or empty) groups the partial
/// inputs' errors by the body's standing height.
pub fn evaluate(
    prior: &Prior,
    basis: &Basis,
    examples: &[Example],
    heights: &[f32],
    set: &str,
    refine: &RefineConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<EvalReport, ModelError> {
    let mut cfg = TrainConfig::default_for(basis.n_nodes());
    cfg.points = prior.meta.sizes.encoder_points;
    // Inputs canonical in the model's own frame, jittered as it was trained.
    if let Some(t) = &prior.meta.training {
        cfg.frame = t.config.frame;
        cfg.tilt_jitter_deg = t.config.tilt_jitter_deg;
    }
    let mut out = [
        KindErrors::default(),
        KindErrors::default(),
        KindErrors::default(),
    ];
    let dec = &prior.decoder;
    let df = |e: crate::deform::DeformError| ModelError::Input(e.to_string());
    // (height, mean error, refined mean error) of each partial input.
    let mut per_example: Vec<(f32, f64, f64)> = Vec::new();
    for (slot, kind) in [InputKind::Partial, InputKind::Full, InputKind::Cropped]
        .into_iter()
        .enumerate()
    {
        let (mut raw, mut refined) = (Vec::new(), Vec::new());
        let mut ms = 0.0;
        for (e, ex) in examples.iter().enumerate() {
            let mut rng = StdRng::seed_from_u64(0x6576_616c ^ ex.index as u64);
            let (mut pts, mut tgt) = (Vec::new(), Vec::new());
            make_example(ex, kind, &cfg, &basis.nodes, &mut rng, &mut pts, &mut tgt);
            let truth = basis.deform(&tgt).map_err(df)?;
            let z0 = prior.encoder.encode(&pts)?;
            let mut ws = DecoderWork::new(dec);
            dec.forward(&z0, &mut ws);
            let v0 = basis.deform(ws.u()).map_err(df)?;
            let before = raw.len();
            raw.extend(v0.iter().zip(&truth).map(|(a, b)| a.distance(*b) * 100.0));
            let t0 = std::time::Instant::now();
            let z1 = refine_z(prior, basis, &pts, kind == InputKind::Full, &z0, refine)?;
            ms += t0.elapsed().as_secs_f64() * 1e3;
            dec.forward(&z1, &mut ws);
            let v1 = basis.deform(ws.u()).map_err(df)?;
            refined.extend(v1.iter().zip(&truth).map(|(a, b)| a.distance(*b) * 100.0));
            if kind == InputKind::Partial {
                if let Some(&h) = heights.get(e) {
                    let mean = |v: &[f32]| {
                        v.iter().map(|&d| d as f64).sum::<f64>() / v.len().max(1) as f64
                    };
                    per_example.push((h, mean(&raw[before..]), mean(&refined[before..])));
                }
            }
            progress();
        }
        let (mean_cm, p95_cm) = mean_p95(&mut raw);
        let (refined_mean_cm, refined_p95_cm) = mean_p95(&mut refined);
        out[slot] = KindErrors {
            examples: examples.len(),
            mean_cm,
            p95_cm,
            refined_mean_cm,
            refined_p95_cm,
            refine_ms: ms / examples.len().max(1) as f64,
        };
    }
    let [partial, full, cropped] = out;
    let by_height = HEIGHT_BANDS_M
        .windows(2)
        .filter_map(|w| {
            let inside: Vec<_> = per_example
                .iter()
                .filter(|(h, _, _)| (w[0]..w[1]).contains(h))
                .collect();
            let n = inside.len();
            (n > 0).then(|| HeightBand {
                from_m: w[0],
                to_m: w[1],
                examples: n,
                mean_cm: inside.iter().map(|e| e.1).sum::<f64>() / n as f64,
                refined_mean_cm: inside.iter().map(|e| e.2).sum::<f64>() / n as f64,
            })
        })
        .collect();
    let latency = match examples.first() {
        Some(ex) => latency(prior, &ex.full)?,
        None => Latency::default(),
    };
    Ok(EvalReport {
        latency,
        model: prior.origin.display().to_string(),
        set: set.to_string(),
        partial,
        full,
        cropped,
        by_height,
        refine: *refine,
    })
}
