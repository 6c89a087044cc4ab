//! The decoder as a small hand-written kernel for the per-frame hot path (docs/design.md §4): at
//! batch size 1 candle's per-op overhead costs more than the arithmetic, and registration
//! runs the decoder forward, its vector-Jacobian product (backward to z) and, for
//! Gauss-Newton, its full Jacobian dU/dz. The same weights train in candle
//! ([`super::net::Net`]); a test keeps the two equal.

use glam::Vec3;

/// `y += a·x` and `x·y`, with an AVX2+FMA path picked at run time (the portable loops are
/// the reference; a test keeps them equal).
mod simd {
    #[inline]
    pub fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if has_fma() {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { axpy_fma(a, x, y) };
        }
        axpy_portable(a, x, y)
    }

    #[inline]
    pub fn dot(x: &[f32], y: &[f32]) -> f32 {
        #[cfg(target_arch = "x86_64")]
        if has_fma() {
            // SAFETY: as above.
            return unsafe { dot_fma(x, y) };
        }
        dot_portable(x, y)
    }

    pub fn axpy_portable(a: f32, x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) {
            *y += a * x;
        }
    }

    pub fn dot_portable(x: &[f32], y: &[f32]) -> f32 {
        x.iter().zip(y).map(|(a, b)| a * b).sum()
    }

    #[cfg(target_arch = "x86_64")]
    #[inline]
    fn has_fma() -> bool {
        use std::sync::OnceLock;
        static HAS: OnceLock<bool> = OnceLock::new();
        *HAS.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn axpy_fma(a: f32, x: &[f32], y: &mut [f32]) {
        use std::arch::x86_64::*;
        let n = x.len().min(y.len());
        let va = _mm256_set1_ps(a);
        let mut i = 0;
        while i + 8 <= n {
            let px = x.as_ptr().add(i);
            let py = y.as_mut_ptr().add(i);
            _mm256_storeu_ps(
                py,
                _mm256_fmadd_ps(va, _mm256_loadu_ps(px), _mm256_loadu_ps(py)),
            );
            i += 8;
        }
        while i < n {
            y[i] += a * x[i];
            i += 1;
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn dot_fma(x: &[f32], y: &[f32]) -> f32 {
        use std::arch::x86_64::*;
        let n = x.len().min(y.len());
        let (mut s0, mut s1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let mut i = 0;
        while i + 16 <= n {
            s0 = _mm256_fmadd_ps(
                _mm256_loadu_ps(x.as_ptr().add(i)),
                _mm256_loadu_ps(y.as_ptr().add(i)),
                s0,
            );
            s1 = _mm256_fmadd_ps(
                _mm256_loadu_ps(x.as_ptr().add(i + 8)),
                _mm256_loadu_ps(y.as_ptr().add(i + 8)),
                s1,
            );
            i += 16;
        }
        while i + 8 <= n {
            s0 = _mm256_fmadd_ps(
                _mm256_loadu_ps(x.as_ptr().add(i)),
                _mm256_loadu_ps(y.as_ptr().add(i)),
                s0,
            );
            i += 8;
        }
        let s = _mm256_add_ps(s0, s1);
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), s);
        let mut total: f32 = lanes.iter().sum();
        while i < n {
            total += x[i] * y[i];
            i += 1;
        }
        total
    }

    #[cfg(test)]
    mod tests {
        #[test]
        fn simd_paths_match_portable() {
            let x: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin()).collect();
            let y0: Vec<f32> = (0..37).map(|i| (i as f32 * 0.11).cos()).collect();
            let (mut a, mut b) = (y0.clone(), y0.clone());
            super::axpy(0.7, &x, &mut a);
            super::axpy_portable(0.7, &x, &mut b);
            for (p, q) in a.iter().zip(&b) {
                assert!((p - q).abs() < 1e-6);
            }
            let (d1, d2) = (super::dot(&x, &y0), super::dot_portable(&x, &y0));
            assert!((d1 - d2).abs() < 1e-5, "{d1} vs {d2}");
        }
    }
}

/// One fully connected layer, weights stored input-major (`n_in × n_out`, row-major), the
/// layout candle trains (`y = x·W + b`).
#[derive(Clone, Debug, PartialEq)]
pub struct DenseLayer {
    /// Inputs.
    pub n_in: usize,
    /// Outputs.
    pub n_out: usize,
    /// `n_in × n_out` weights.
    pub w: Vec<f32>,
    /// `n_out` biases.
    pub b: Vec<f32>,
    /// ReLU after the layer.
    pub relu: bool,
}

impl DenseLayer {
    /// `y = act(x·W + b)`.
    #[inline]
    pub fn forward(&self, x: &[f32], y: &mut [f32]) {
        y.copy_from_slice(&self.b);
        for (i, &xi) in x.iter().enumerate() {
            if xi == 0.0 {
                continue;
            }
            simd::axpy(xi, &self.w[i * self.n_out..(i + 1) * self.n_out], y);
        }
        if self.relu {
            y.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }

    /// `gx = W · gy` (the gradient with respect to the layer's input).
    #[inline]
    fn backward(&self, gy: &[f32], gx: &mut [f32]) {
        for (i, g) in gx.iter_mut().enumerate() {
            *g = simd::dot(&self.w[i * self.n_out..(i + 1) * self.n_out], gy);
        }
    }
}

/// The decoder Dec: z ∈ R^D → U ∈ R^{K×3} (row `3·node + axis`), ReLU hidden layers and a
/// linear output scaled by `output_scale` metres.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoder {
    /// The layers, input first.
    pub layers: Vec<DenseLayer>,
    /// Metres per unit of the last layer's output.
    pub output_scale: f32,
}

/// Buffers of one decoder evaluation (reuse across iterations and frames).
#[derive(Clone, Debug)]
pub struct DecoderWork {
    /// `acts[0]` = z, `acts[l + 1]` = output of layer l (after its activation).
    acts: Vec<Vec<f32>>,
    grads: Vec<Vec<f32>>,
    u: Vec<Vec3>,
    jac: [Vec<f32>; 2],
}

impl DecoderWork {
    /// Buffers sized for `decoder`.
    pub fn new(decoder: &Decoder) -> Self {
        let mut acts = vec![vec![0.0; decoder.latent_dim()]];
        acts.extend(decoder.layers.iter().map(|l| vec![0.0; l.n_out]));
        let grads = acts.iter().map(|a| vec![0.0; a.len()]).collect();
        Self {
            acts,
            grads,
            u: vec![Vec3::ZERO; decoder.n_nodes()],
            jac: [Vec::new(), Vec::new()],
        }
    }

    /// U of the last [`Decoder::forward`].
    pub fn u(&self) -> &[Vec3] {
        &self.u
    }

    /// z of the last [`Decoder::forward`].
    pub fn z(&self) -> &[f32] {
        &self.acts[0]
    }
}

impl Decoder {
    /// Latent dimension D.
    pub fn latent_dim(&self) -> usize {
        self.layers.first().map_or(0, |l| l.n_in)
    }

    /// Number of nodes K.
    pub fn n_nodes(&self) -> usize {
        self.layers.last().map_or(0, |l| l.n_out / 3)
    }

    /// Evaluates U = Dec(z) into `ws` (read it with [`DecoderWork::u`]).
    ///
    /// # Panics
    /// If `z` is not D long or `ws` was made for another decoder.
    pub fn forward(&self, z: &[f32], ws: &mut DecoderWork) {
        assert_eq!(z.len(), self.latent_dim(), "latent code length");
        assert_eq!(
            ws.acts.len(),
            self.layers.len() + 1,
            "work buffers of another decoder"
        );
        ws.acts[0].copy_from_slice(z);
        for (l, layer) in self.layers.iter().enumerate() {
            let (head, tail) = ws.acts.split_at_mut(l + 1);
            layer.forward(&head[l], &mut tail[0]);
        }
        let out = ws.acts.last().expect("layers");
        for (u, c) in ws.u.iter_mut().zip(out.chunks_exact(3)) {
            *u = Vec3::new(c[0], c[1], c[2]) * self.output_scale;
        }
    }

    /// Vector-Jacobian product: `grad_z = (dU/dz)ᵀ grad_u` at the z of the last
    /// [`Decoder::forward`] on `ws`.
    pub fn backward(&self, ws: &mut DecoderWork, grad_u: &[Vec3], grad_z: &mut [f32]) {
        assert_eq!(grad_u.len(), self.n_nodes(), "gradient length");
        assert_eq!(grad_z.len(), self.latent_dim(), "latent gradient length");
        let n = self.layers.len();
        {
            let g = &mut ws.grads[n];
            for (c, u) in g.chunks_exact_mut(3).zip(grad_u) {
                c[0] = u.x * self.output_scale;
                c[1] = u.y * self.output_scale;
                c[2] = u.z * self.output_scale;
            }
        }
        for l in (0..n).rev() {
            let layer = &self.layers[l];
            let (head, tail) = ws.grads.split_at_mut(l + 1);
            let gy = &mut tail[0];
            if layer.relu {
                for (g, &a) in gy.iter_mut().zip(&ws.acts[l + 1]) {
                    if a <= 0.0 {
                        *g = 0.0;
                    }
                }
            }
            layer.backward(gy, &mut head[l]);
        }
        grad_z.copy_from_slice(&ws.grads[0]);
    }

    /// The Jacobian dU/dz at the z of the last [`Decoder::forward`], `3K × D` row-major
    /// (row `3·node + axis`), by forward-mode products through the layers.
    pub fn jacobian(&self, ws: &mut DecoderWork, out: &mut [f32]) {
        let d = self.latent_dim();
        assert_eq!(out.len(), 3 * self.n_nodes() * d, "Jacobian buffer length");
        let [cur, next] = &mut ws.jac;
        // J_0 = I (D × D).
        cur.clear();
        cur.resize(d * d, 0.0);
        for i in 0..d {
            cur[i * d + i] = 1.0;
        }
        for (l, layer) in self.layers.iter().enumerate() {
            next.clear();
            next.resize(layer.n_out * d, 0.0);
            let act = &ws.acts[l + 1];
            for i in 0..layer.n_in {
                let src = &cur[i * d..(i + 1) * d];
                if src.iter().all(|&v| v == 0.0) {
                    continue;
                }
                let row = &layer.w[i * layer.n_out..(i + 1) * layer.n_out];
                for (o, &w) in row.iter().enumerate() {
                    if w == 0.0 || (layer.relu && act[o] <= 0.0) {
                        continue;
                    }
                    simd::axpy(w, src, &mut next[o * d..(o + 1) * d]);
                }
            }
            std::mem::swap(cur, next);
        }
        out.copy_from_slice(cur);
        out.iter_mut().for_each(|v| *v *= self.output_scale);
    }
}

/// The encoder's point-wise MLP and max-pool as a kernel (candle's matmul pays thread
/// start-up on every call at these sizes, and loses more when the cores are busy).
#[derive(Clone, Debug, PartialEq)]
pub struct PointEncoder {
    /// Point-wise layers (ReLU).
    pub layers: Vec<DenseLayer>,
    /// Pooled features → z (linear).
    pub out: DenseLayer,
    /// Fourier frequencies.
    pub freqs: Vec<f32>,
}

impl PointEncoder {
    /// z of the cloud `points` (canonical frame, already subsampled).
    pub fn encode(&self, points: &[[f32; 3]]) -> Vec<f32> {
        use rayon::prelude::*;
        let width = self.layers.last().map_or(0, |l| l.n_out);
        let fw = super::fourier::width(self.freqs.len());
        let chunk = points
            .len()
            .div_ceil(rayon::current_num_threads().max(1))
            .max(64);
        let pooled = points
            .par_chunks(chunk)
            .map(|pts| {
                let mut bufs: Vec<Vec<f32>> = std::iter::once(fw)
                    .chain(self.layers.iter().map(|l| l.n_out))
                    .map(|n| vec![0.0; n])
                    .collect();
                let mut best = vec![f32::NEG_INFINITY; width];
                for p in pts {
                    super::fourier::encode_point(*p, &self.freqs, &mut bufs[0]);
                    for (l, layer) in self.layers.iter().enumerate() {
                        let (head, tail) = bufs.split_at_mut(l + 1);
                        layer.forward(&head[l], &mut tail[0]);
                    }
                    for (b, &v) in best.iter_mut().zip(bufs.last().expect("layers")) {
                        *b = b.max(v);
                    }
                }
                best
            })
            .reduce(
                || vec![f32::NEG_INFINITY; width],
                |a, b| a.iter().zip(&b).map(|(x, y)| x.max(*y)).collect(),
            );
        let mut z = vec![0.0; self.out.n_out];
        self.out.forward(&pooled, &mut z);
        z
    }
}
