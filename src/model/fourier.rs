//! Fourier-feature encoding of input points (the reference code's positional encoding):
//! per axis and frequency ω_k, `sin(ω_k·x)` and `cos(ω_k·x)`, scaled to unit norm.
//!
//! Frequencies are geometric from a period of 4 m (longer than a body, so the coarsest
//! feature is monotone over the whole canonical frame) down to `min_period_m`.

/// Frequencies ω_k (radians per metre) for `count` features per axis.
pub fn frequencies(count: usize, min_period_m: f32) -> Vec<f32> {
    let max_period = 4.0f32;
    if count == 1 {
        return vec![std::f32::consts::TAU / max_period];
    }
    let ratio = (max_period / min_period_m).powf(1.0 / (count - 1) as f32);
    (0..count)
        .map(|k| std::f32::consts::TAU / max_period * ratio.powi(k as i32))
        .collect()
}

/// Width of the encoding for `count` frequencies per axis: 3 axes × sin/cos.
pub fn width(count: usize) -> usize {
    6 * count
}

/// Writes the encoding of `p` into `out` (`width(freqs.len())` values): for each axis, for
/// each frequency, sin then cos; the whole vector has unit norm.
#[inline]
pub fn encode_point(p: [f32; 3], freqs: &[f32], out: &mut [f32]) {
    let scale = 1.0 / ((3 * freqs.len()) as f32).sqrt();
    let mut o = 0;
    for x in p {
        for &w in freqs {
            let (s, c) = (w * x).sin_cos();
            out[o] = s * scale;
            out[o + 1] = c * scale;
            o += 2;
        }
    }
}

/// Encodes many points into a row-major `points.len() × width` buffer.
pub fn encode_points(points: &[[f32; 3]], freqs: &[f32], out: &mut Vec<f32>) {
    let w = width(freqs.len());
    out.clear();
    out.resize(points.len() * w, 0.0);
    for (p, row) in points.iter().zip(out.chunks_exact_mut(w)) {
        encode_point(*p, freqs, row);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_norm_and_periods() {
        let f = frequencies(8, 0.08);
        assert_eq!(f.len(), 8);
        assert!((std::f32::consts::TAU / f[0] - 4.0).abs() < 1e-4);
        assert!((std::f32::consts::TAU / f[7] - 0.08).abs() < 1e-4);
        let mut out = vec![0.0; width(8)];
        encode_point([0.3, 1.2, -0.4], &f, &mut out);
        let n: f32 = out.iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-5, "norm² {n}");
    }
}
