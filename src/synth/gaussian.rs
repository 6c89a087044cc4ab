//! Fast standard-normal samples for the per-pixel axial noise: 16-bit quantiles of N(0, 1),
//! four per 64-bit word of the seeded `StdRng`.
//!
//! A 640×480 frame needs ~300,000 normal samples; `rand_distr::StandardNormal` (ziggurat)
//! costs ~20 ns each on the project's machine, more than everything else in the frame.
//! Inverse-transform sampling from a table of the 65,536 midpoint quantiles
//! `Φ⁻¹((k + ½)/65536)` costs a table load per sample and uses a quarter of the random bits.
//! The distribution is N(0, 1) quantised to 1/65536 of probability mass and truncated at
//! ±4.2σ — far below what a 16-bit depth image or the noise model's accuracy can show.

use rand::RngCore;
use std::sync::OnceLock;

const TABLE_BITS: u32 = 16;
const TABLE_LEN: usize = 1 << TABLE_BITS;

/// Φ⁻¹(p), the standard normal quantile, by Acklam's rational approximation (relative error
/// below 1.2·10⁻⁹ on (0, 1)); ±∞ at 0 and 1.
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - P_LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

fn table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..TABLE_LEN)
            .map(|k| normal_quantile((k as f64 + 0.5) / TABLE_LEN as f64) as f32)
            .collect()
    })
}

/// Draws N(0, 1) samples (quantised as described in the module docs) from an RNG, 16 bits
/// at a time.
#[derive(Debug)]
pub struct QuantileNormal {
    table: &'static [f32],
    bits: u64,
    left: u32,
}

impl Default for QuantileNormal {
    fn default() -> Self {
        Self::new()
    }
}

impl QuantileNormal {
    /// A sampler with no buffered bits (the table is built once per process, ~2 ms).
    pub fn new() -> Self {
        Self {
            table: table(),
            bits: 0,
            left: 0,
        }
    }

    /// The next sample; takes a new 64-bit word from `rng` every fourth call.
    #[inline]
    pub fn sample<R: RngCore>(&mut self, rng: &mut R) -> f32 {
        if self.left == 0 {
            self.bits = rng.next_u64();
            self.left = 64 / TABLE_BITS;
        }
        let k = (self.bits as usize) & (TABLE_LEN - 1);
        self.bits >>= TABLE_BITS;
        self.left -= 1;
        self.table[k]
    }
}

/// Spatially correlated N(0, 1) noise over a `width × height` image: independent samples on
/// a grid with `spacing` pixels between nodes, interpolated bilinearly and rescaled so every
/// pixel's marginal variance is exactly 1 (bilinear weights `w` shrink it by `Σw²`).
///
/// The field is kept interpolated along x only (one row per grid row); [`Self::row`] gives
/// the two rows and weights that make an image row, so a caller streams through the image
/// without materialising it.
#[derive(Debug, Default)]
pub struct CorrelatedField {
    width: usize,
    /// Grid rows interpolated along x: `grid_rows × width`.
    x_rows: Vec<f32>,
    /// Per image row: first grid row and the two normalised weights.
    y_weights: Vec<(usize, f32, f32)>,
    grid: Vec<f32>,
}

impl CorrelatedField {
    /// An empty field (call [`Self::generate`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// Draws a new field from `rng` (grid nodes in raster order).
    pub fn generate<R: RngCore>(
        &mut self,
        width: usize,
        height: usize,
        spacing: usize,
        rng: &mut R,
        sampler: &mut QuantileNormal,
    ) {
        let s = spacing.max(1);
        let gw = width / s + 2;
        let gh = height / s + 2;
        // Grid index and the two weights along one axis, normalised to unit sum of squares.
        let axis = |n: usize| -> Vec<(usize, f32, f32)> {
            (0..n)
                .map(|x| {
                    let f = (x % s) as f32 / s as f32;
                    let (w0, w1) = (1.0 - f, f);
                    let norm = 1.0 / (w0 * w0 + w1 * w1).sqrt();
                    (x / s, w0 * norm, w1 * norm)
                })
                .collect()
        };
        let cols = axis(width);
        self.y_weights = axis(height);
        self.width = width;
        self.grid.clear();
        self.grid.extend((0..gw * gh).map(|_| sampler.sample(rng)));
        self.x_rows.clear();
        for j in 0..gh {
            let g = &self.grid[j * gw..(j + 1) * gw];
            self.x_rows
                .extend(cols.iter().map(|&(i0, w0, w1)| w0 * g[i0] + w1 * g[i0 + 1]));
        }
    }

    /// Image row `y` as `w0·a[x] + w1·b[x]`.
    #[inline]
    pub fn row(&self, y: usize) -> (f32, &[f32], f32, &[f32]) {
        let (j0, w0, w1) = self.y_weights[y];
        let w = self.width;
        (
            w0,
            &self.x_rows[j0 * w..(j0 + 1) * w],
            w1,
            &self.x_rows[(j0 + 1) * w..(j0 + 2) * w],
        )
    }

    /// The value at pixel (x, y).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        let (j0, w0, w1) = self.y_weights[y];
        let w = self.width;
        w0 * self.x_rows[j0 * w + x] + w1 * self.x_rows[(j0 + 1) * w + x]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn quantiles_match_known_values() {
        assert!(normal_quantile(0.5).abs() < 1e-12);
        assert!((normal_quantile(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((normal_quantile(0.001) + 3.090_232_306).abs() < 1e-8);
        assert!((normal_quantile(0.8413447461) - 1.0).abs() < 1e-7);
        assert_eq!(normal_quantile(0.0), f64::NEG_INFINITY);
    }

    #[test]
    fn samples_have_unit_variance_and_gaussian_tails() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let mut g = QuantileNormal::new();
        let n = 400_000;
        let (mut sum, mut sq, mut beyond2) = (0.0f64, 0.0f64, 0usize);
        for _ in 0..n {
            let x = g.sample(&mut rng) as f64;
            sum += x;
            sq += x * x;
            beyond2 += (x.abs() > 2.0) as usize;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.01, "{var}");
        // P(|x| > 2) = 4.55 %.
        let p = beyond2 as f64 / n as f64;
        assert!((p - 0.0455).abs() < 0.002, "{p}");
    }
    #[test]
    fn the_correlated_field_has_unit_variance_and_smooth_neighbours() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let mut g = QuantileNormal::new();
        let mut f = CorrelatedField::new();
        let (mut sq, mut lag1, mut count) = (0.0f64, 0.0f64, 0usize);
        for _ in 0..20 {
            f.generate(160, 120, 4, &mut rng, &mut g);
            for y in 0..120 {
                let (w0, a, w1, b) = f.row(y);
                for x in 0..159 {
                    let p = (w0 * a[x] + w1 * b[x]) as f64;
                    assert_eq!(p as f32, f.at(x, y));
                    let q = f.at(x + 1, y) as f64;
                    sq += p * p;
                    lag1 += p * q;
                    count += 1;
                }
            }
        }
        let var = sq / count as f64;
        let corr = lag1 / sq;
        assert!((var - 1.0).abs() < 0.03, "{var}");
        // Neighbours one pixel apart on a 4-pixel grid are strongly correlated.
        assert!(corr > 0.6 && corr < 0.95, "{corr}");
    }
}
