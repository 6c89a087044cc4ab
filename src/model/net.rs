//! The auto-encoder in candle, for training (docs/design.md §4): Fourier features → point-wise MLP →
//! max-pool → z; z → MLP → U. Weights are candle `Var`s initialised from a seeded generator
//! (candle's CPU initialisers are not seedable), stored input-major so `y = x·W + b`.

use super::kernel::{Decoder, DenseLayer};
use super::sizes::ModelSizes;
use candle_core::{DType, Device, Result, Tensor, Var};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;

/// A trainable fully connected layer.
#[derive(Clone, Debug)]
pub struct Layer {
    /// `n_in × n_out`.
    pub w: Var,
    /// `n_out`.
    pub b: Var,
}

impl Layer {
    pub(crate) fn new(n_in: usize, n_out: usize, rng: &mut StdRng, dev: &Device) -> Result<Self> {
        // He-uniform for ReLU layers.
        let bound = (6.0 / n_in as f32).sqrt();
        let w: Vec<f32> = (0..n_in * n_out)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        Ok(Self {
            w: Var::from_tensor(&Tensor::from_vec(w, (n_in, n_out), dev)?)?,
            b: Var::from_tensor(&Tensor::zeros(n_out, DType::F32, dev)?)?,
        })
    }

    /// `x·W + b` for `x` of shape `(…, n_in)` flattened to 2-D by the caller.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(self.w.as_tensor())?
            .broadcast_add(self.b.as_tensor())
    }
}

/// The auto-encoder's trainable parameters.
#[derive(Clone, Debug)]
pub struct Net {
    /// Sizes.
    pub sizes: ModelSizes,
    /// Point-wise encoder layers (ReLU after each).
    pub enc: Vec<Layer>,
    /// Pooled features → z (linear).
    pub enc_out: Layer,
    /// Decoder layers (ReLU after all but the last).
    pub dec: Vec<Layer>,
}

impl Net {
    /// Random initial weights from `seed`.
    pub fn new(sizes: &ModelSizes, seed: u64, dev: &Device) -> Result<Self> {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut enc = Vec::new();
        let mut n_in = sizes.feature_width();
        for &w in &sizes.encoder_widths {
            enc.push(Layer::new(n_in, w, &mut rng, dev)?);
            n_in = w;
        }
        let enc_out = Layer::new(n_in, sizes.latent, &mut rng, dev)?;
        let mut dec = Vec::new();
        let mut n_in = sizes.latent;
        for &w in sizes.decoder_widths.iter().chain([3 * sizes.nodes].iter()) {
            dec.push(Layer::new(n_in, w, &mut rng, dev)?);
            n_in = w;
        }
        // Start the output near zero displacement.
        if let Some(last) = dec.last_mut() {
            let t = (last.w.as_tensor() * 0.1)?;
            last.w.set(&t)?;
        }
        Ok(Self {
            sizes: sizes.clone(),
            enc,
            enc_out,
            dec,
        })
    }

    /// All parameters with their safetensors names.
    pub fn named_vars(&self) -> Vec<(String, &Var)> {
        let mut v = Vec::new();
        for (i, l) in self.enc.iter().enumerate() {
            v.push((format!("enc.{i}.w"), &l.w));
            v.push((format!("enc.{i}.b"), &l.b));
        }
        v.push(("enc.out.w".into(), &self.enc_out.w));
        v.push(("enc.out.b".into(), &self.enc_out.b));
        for (i, l) in self.dec.iter().enumerate() {
            v.push((format!("dec.{i}.w"), &l.w));
            v.push((format!("dec.{i}.b"), &l.b));
        }
        v
    }

    /// Parameter count.
    pub fn parameter_count(&self) -> usize {
        self.named_vars().iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// Encodes `features` of shape `(B, N, F)` (Fourier features of B clouds of N points) to
    /// z of shape `(B, D)`.
    pub fn encode(&self, features: &Tensor) -> Result<Tensor> {
        let (b, n, f) = features.dims3()?;
        let mut x = features.reshape((b * n, f))?;
        for l in &self.enc {
            x = l.forward(&x)?.relu()?;
        }
        let w = x.dim(1)?;
        let pooled = x.reshape((b, n, w))?.max(1)?;
        self.enc_out.forward(&pooled)
    }

    /// Decodes z `(B, D)` to U `(B, K, 3)` in metres.
    pub fn decode(&self, z: &Tensor) -> Result<Tensor> {
        let mut x = z.clone();
        let last = self.dec.len() - 1;
        for (i, l) in self.dec.iter().enumerate() {
            x = l.forward(&x)?;
            if i < last {
                x = x.relu()?;
            }
        }
        let b = x.dim(0)?;
        (x * self.sizes.output_scale as f64)?.reshape((b, self.sizes.nodes, 3))
    }

    /// The weights as named tensors (what `model.safetensors` holds).
    pub fn tensors(&self) -> BTreeMap<String, Tensor> {
        self.named_vars()
            .into_iter()
            .map(|(n, v)| (n, v.as_tensor().clone()))
            .collect()
    }

    /// Loads weights into a net of `sizes`; every tensor must be present with its shape.
    pub fn from_tensors(
        sizes: &ModelSizes,
        tensors: &BTreeMap<String, Tensor>,
        dev: &Device,
    ) -> std::result::Result<Self, String> {
        let net = Self::new(sizes, 0, dev).map_err(|e| e.to_string())?;
        for (name, var) in net.named_vars() {
            let t = tensors
                .get(&name)
                .ok_or_else(|| format!("missing tensor {name:?}"))?;
            if t.dims() != var.dims() {
                return Err(format!(
                    "tensor {name:?} has shape {:?}, the sizes say {:?}",
                    t.dims(),
                    var.dims()
                ));
            }
            let t = t.to_dtype(DType::F32).map_err(|e| e.to_string())?;
            var.set(&t).map_err(|e| e.to_string())?;
        }
        Ok(net)
    }

    /// The encoder as the hand-written kernel.
    pub fn encoder_kernel(&self) -> Result<super::kernel::PointEncoder> {
        let dense = |l: &Layer, relu: bool| -> Result<DenseLayer> {
            let (n_in, n_out) = l.w.dims2()?;
            Ok(DenseLayer {
                n_in,
                n_out,
                w: l.w.as_tensor().flatten_all()?.to_vec1()?,
                b: l.b.as_tensor().to_vec1()?,
                relu,
            })
        };
        Ok(super::kernel::PointEncoder {
            layers: self
                .enc
                .iter()
                .map(|l| dense(l, true))
                .collect::<Result<Vec<_>>>()?,
            out: dense(&self.enc_out, false)?,
            freqs: self.sizes.frequencies(),
        })
    }

    /// The decoder as the hand-written kernel.
    pub fn decoder_kernel(&self) -> Result<Decoder> {
        let last = self.dec.len() - 1;
        let layers = self
            .dec
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let (n_in, n_out) = l.w.dims2()?;
                Ok(DenseLayer {
                    n_in,
                    n_out,
                    w: l.w.as_tensor().flatten_all()?.to_vec1()?,
                    b: l.b.as_tensor().to_vec1()?,
                    relu: i < last,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Decoder {
            layers,
            output_scale: self.sizes.output_scale,
        })
    }
}
