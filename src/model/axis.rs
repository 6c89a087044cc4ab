//! The trunk-axis network of a body-frame model (issue 21): from a scan, the trunk's up axis
//! and the trunk's origin relative to the scan's centroid, so that a track's first start can
//! place a leaning or inverted body without searching orientations the depth energy cannot
//! tell apart. Later starts take the axis from the track itself (the registrar's carried
//! trunk); the network stands in where there is no history. Saved beside the prior as
//! `axis.safetensors` (`deformstream train --axis-net`).
//!
//! Input frame: the floor's up axis as +Y, the scan's centroid at the origin, any heading
//! (trained with uniform headings). Output: the trunk's up axis `a` (unnormalised) and
//! `d = t − c` (trunk origin minus centroid, metres), both in the input frame.

use super::data::{crop_below_top, draw_points, Example, CROP_KEEP_M, CROP_MIN_POINTS};
use super::fourier;
use super::net::Layer;
use super::subsample_even;
use super::train::Adam;
use candle_core::{Device, Tensor, Var};
use glam::{Quat, Vec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::path::Path;

/// Points per input cloud.
pub const POINTS: usize = 512;
const FREQS: usize = 8;
const MIN_PERIOD_M: f32 = 0.08;
const ENC: [usize; 3] = [64, 128, 256];
const HEAD: usize = 128;
/// The file of a model folder that holds the network.
pub const AXIS_FILE: &str = "axis.safetensors";

/// Share of the training inputs turned over about a random horizontal axis.
const TUMBLE_SHARE: f32 = 0.5;
/// Weight of the offset term (metres²) against the axis term.
const OFFSET_WEIGHT: f64 = 4.0;

/// The network.
#[derive(Clone, Debug)]
pub struct AxisNet {
    enc: Vec<Layer>,
    head: Vec<Layer>,
    freqs: Vec<f32>,
}

impl AxisNet {
    /// Random weights from `seed`.
    pub fn new(seed: u64, dev: &Device) -> candle_core::Result<Self> {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut enc = Vec::new();
        let mut n = fourier::width(FREQS);
        for w in ENC {
            enc.push(Layer::new(n, w, &mut rng, dev)?);
            n = w;
        }
        let head = vec![
            Layer::new(n, HEAD, &mut rng, dev)?,
            Layer::new(HEAD, 6, &mut rng, dev)?,
        ];
        Ok(Self {
            enc,
            head,
            freqs: fourier::frequencies(FREQS, MIN_PERIOD_M),
        })
    }

    fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v = Vec::new();
        for (i, l) in self.enc.iter().enumerate() {
            v.push((format!("enc.{i}.w"), l.w.clone()));
            v.push((format!("enc.{i}.b"), l.b.clone()));
        }
        for (i, l) in self.head.iter().enumerate() {
            v.push((format!("head.{i}.w"), l.w.clone()));
            v.push((format!("head.{i}.b"), l.b.clone()));
        }
        v
    }

    /// `(B, N, F)` features → `(B, 6)`: axis (3), offset (3).
    pub fn forward(&self, feats: &Tensor) -> candle_core::Result<Tensor> {
        let (b, n, f) = feats.dims3()?;
        let mut x = feats.reshape((b * n, f))?;
        for l in &self.enc {
            x = l.forward(&x)?.relu()?;
        }
        let w = x.dim(1)?;
        let pooled = x.reshape((b, n, w))?.max(1)?;
        let h = self.head[0].forward(&pooled)?.relu()?;
        self.head[1].forward(&h)
    }

    /// The trunk's unit up axis and offset `t − c` for `points` in the input frame.
    pub fn predict(&self, points: &[Vec3]) -> Option<(Vec3, Vec3)> {
        if points.is_empty() {
            return None;
        }
        let pts = subsample_even(points, POINTS);
        let mut feats = Vec::new();
        fourier::encode_points(&pts, &self.freqs, &mut feats);
        let t =
            Tensor::from_vec(feats, (1, pts.len(), fourier::width(FREQS)), &Device::Cpu).ok()?;
        let o: Vec<f32> = self.forward(&t).ok()?.flatten_all().ok()?.to_vec1().ok()?;
        let a = Vec3::new(o[0], o[1], o[2]);
        (a.length() > 1e-6).then(|| (a.normalize(), Vec3::new(o[3], o[4], o[5])))
    }

    /// Saves the weights (safetensors).
    pub fn save(&self, path: &Path) -> candle_core::Result<()> {
        let t: std::collections::HashMap<String, Tensor> = self
            .named_vars()
            .into_iter()
            .map(|(n, v)| (n, v.as_tensor().clone()))
            .collect();
        candle_core::safetensors::save(&t, path)
    }

    /// Loads weights saved by [`AxisNet::save`].
    pub fn load(path: &Path) -> candle_core::Result<Self> {
        Self::from_bytes(&std::fs::read(path)?)
    }

    /// Parses weights saved by [`AxisNet::save`].
    pub fn from_bytes(bytes: &[u8]) -> candle_core::Result<Self> {
        let net = Self::new(0, &Device::Cpu)?;
        let t = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)?;
        for (n, v) in net.named_vars() {
            let x = t
                .get(&n)
                .ok_or_else(|| candle_core::Error::Msg(format!("missing {n}")))?;
            v.set(x)?;
        }
        Ok(net)
    }
}

/// Input kinds, as the prior's training draws them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Single-view scan.
    Partial,
    /// Whole surface.
    Full,
    /// Single-view scan cut off below.
    Cropped,
}

/// One input in the input frame and its target (axis, offset).
pub fn make_input(
    ex: &Example,
    kind: Kind,
    tumble: bool,
    rng: &mut StdRng,
    out: &mut Vec<Vec3>,
) -> (Vec3, Vec3) {
    let mut cropped = Vec::new();
    let cloud = match kind {
        Kind::Cropped if !ex.partial.is_empty() => {
            let keep = rng.random_range(CROP_KEEP_M.0..CROP_KEEP_M.1);
            crop_below_top(&ex.partial, keep, &mut cropped);
            if cropped.len() >= CROP_MIN_POINTS {
                &cropped
            } else {
                &ex.partial
            }
        }
        Kind::Partial | Kind::Cropped if !ex.partial.is_empty() => &ex.partial,
        _ => &ex.full,
    };
    let c = cloud.iter().copied().sum::<Vec3>() / cloud.len().max(1) as f32;
    let mut qi = Quat::from_rotation_y(rng.random_range(0.0..std::f32::consts::TAU)).inverse();
    if tumble && kind != Kind::Cropped {
        // The whole body turned over about a horizontal axis: the trunk's axis must come from
        // the body's shape, not from which way the floor is.
        let phi = rng.random_range(0.0..std::f32::consts::TAU);
        let axis = Vec3::new(phi.cos(), 0.0, phi.sin());
        let angle = rng.random_range(0.0..std::f32::consts::PI);
        qi = Quat::from_axis_angle(axis, angle) * qi;
    }
    draw_points(cloud, POINTS, rng, out);
    for p in out.iter_mut() {
        *p = qi * (*p - c);
    }
    let (r, t) = ex.trunk;
    (qi * (r * Vec3::Y), qi * (t - c))
}

fn batch_tensors(
    items: &[(&Example, Kind, bool, u64)],
    freqs: &[f32],
) -> candle_core::Result<(Tensor, Tensor)> {
    let w = fourier::width(FREQS);
    let rows: Vec<(Vec<f32>, [f32; 6])> = items
        .par_iter()
        .map(|(ex, kind, tumble, seed)| {
            let mut rng = StdRng::seed_from_u64(*seed);
            let mut pts = Vec::new();
            let (a, d) = make_input(ex, *kind, *tumble, &mut rng, &mut pts);
            let arr: Vec<[f32; 3]> = pts.iter().map(|p| p.to_array()).collect();
            let mut f = Vec::new();
            fourier::encode_points(&arr, freqs, &mut f);
            (f, [a.x, a.y, a.z, d.x, d.y, d.z])
        })
        .collect();
    let b = rows.len();
    let mut feats = Vec::with_capacity(b * POINTS * w);
    let mut tgt = Vec::with_capacity(b * 6);
    for (f, t) in rows {
        feats.extend(f);
        tgt.extend(t);
    }
    Ok((
        Tensor::from_vec(feats, (b, POINTS, w), &Device::Cpu)?,
        Tensor::from_vec(tgt, (b, 6), &Device::Cpu)?,
    ))
}

fn loss(pred: &Tensor, tgt: &Tensor) -> candle_core::Result<Tensor> {
    let da = (pred.narrow(1, 0, 3)? - tgt.narrow(1, 0, 3)?)?
        .sqr()?
        .sum(1)?;
    let dd = (pred.narrow(1, 3, 3)? - tgt.narrow(1, 3, 3)?)?
        .sqr()?
        .sum(1)?;
    (da + (dd * OFFSET_WEIGHT)?)?.mean_all()
}

/// Validation errors of one kind: axis angle (degrees) and the centroid's height along the
/// axis (cm), mean / median / p95.
pub fn validate(net: &AxisNet, val: &[Example], kind: Kind) -> String {
    let errs: Vec<(f32, f32)> = val
        .par_iter()
        .map(|ex| {
            let mut rng = StdRng::seed_from_u64(7_000_000 + ex.index as u64);
            let mut pts = Vec::new();
            let (a, d) = make_input(ex, kind, false, &mut rng, &mut pts);
            match net.predict(&pts) {
                Some((pa, pd)) => {
                    let ang = pa.dot(a.normalize()).clamp(-1.0, 1.0).acos().to_degrees();
                    (ang, (pa.dot(pd) - a.dot(d)).abs() * 100.0)
                }
                None => (180.0, 100.0),
            }
        })
        .collect();
    let stats = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        let n = v.len().max(1);
        let mean = v.iter().sum::<f32>() / n as f32;
        (mean, v[n / 2], v[(n * 95 / 100).min(n - 1)])
    };
    let (am, amed, a95) = stats(errs.iter().map(|e| e.0).collect());
    let (hm, hmed, h95) = stats(errs.iter().map(|e| e.1).collect());
    let over30 = errs.iter().filter(|e| e.0 > 30.0).count() as f32 / errs.len().max(1) as f32;
    format!(
        "{kind:?}: axis {am:.1}/{amed:.1}/{a95:.1}° (>30°: {:.1} %), height {hm:.1}/{hmed:.1}/{h95:.1} cm",
        100.0 * over30
    )
}

/// Trains the net; writes `out/axis.safetensors` after every epoch and logs validation.
pub fn train(
    train_set: &[Example],
    val: &[Example],
    epochs: usize,
    batch: usize,
    lr: f64,
    seed: u64,
    out: &Path,
) -> candle_core::Result<AxisNet> {
    use rand::seq::SliceRandom;
    let dev = Device::Cpu;
    let net = AxisNet::new(seed, &dev)?;
    let mut adam = Adam::new(net.named_vars())?;
    let mut rng = StdRng::seed_from_u64(seed ^ 0xA515);
    let steps_per_epoch = train_set.len().div_ceil(batch);
    let total = (epochs * steps_per_epoch).max(1);
    let mut order: Vec<usize> = (0..train_set.len()).collect();
    for epoch in 0..epochs {
        let t0 = std::time::Instant::now();
        order.shuffle(&mut rng);
        let mut sum = 0.0;
        for (s, chunk) in order.chunks(batch).enumerate() {
            let items: Vec<(&Example, Kind, bool, u64)> = chunk
                .iter()
                .map(|&i| {
                    let kind = if rng.random::<f32>() < 0.7 {
                        if rng.random::<f32>() < 0.4 {
                            Kind::Cropped
                        } else {
                            Kind::Partial
                        }
                    } else {
                        Kind::Full
                    };
                    let tumble = rng.random::<f32>() < TUMBLE_SHARE;
                    (&train_set[i], kind, tumble, rng.random::<u64>())
                })
                .collect();
            let (x, y) = batch_tensors(&items, &net.freqs)?;
            let l = loss(&net.forward(&x)?, &y)?;
            sum += l.to_scalar::<f32>()? as f64;
            let step = epoch * steps_per_epoch + s;
            let lr_t = lr
                * (0.1
                    + 0.9
                        * 0.5
                        * (1.0 + (std::f64::consts::PI * step as f64 / total as f64).cos()));
            adam.step(&l, lr_t)?;
        }
        net.save(&out.join(AXIS_FILE))?;
        eprintln!(
            "epoch {}/{epochs}: loss {:.4} ({:.0} s)",
            epoch + 1,
            sum / steps_per_epoch as f64,
            t0.elapsed().as_secs_f64()
        );
        for kind in [Kind::Partial, Kind::Full, Kind::Cropped] {
            eprintln!("  {}", validate(&net, val, kind));
        }
    }
    Ok(net)
}
