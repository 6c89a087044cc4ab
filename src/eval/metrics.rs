//! The measures of docs/design.md §9: correspondence error on the rest template (Euclidean and
//! geodesic), registration residuals, and the per-frame scoring that feeds them.

use super::geodesic::{DijkstraScratch, Geodesics};
use super::surface::SurfacePoint;
use super::truth::FrameTruth;
use crate::geom::TriMesh;
use crate::pipeline::stats::percentile_sorted;
use rayon::prelude::*;
use serde::Serialize;

/// Summary of correspondence errors (centimetres; fractions in 0..=1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Number of scored points.
    pub count: usize,
    /// Mean error, cm.
    pub mean_cm: f64,
    /// Median error, cm.
    pub median_cm: f64,
    /// 95th percentile, cm.
    pub p95_cm: f64,
    /// Fraction of points with error under 5 cm.
    pub under_5cm: f64,
    /// Fraction under 10 cm.
    pub under_10cm: f64,
}

/// Summarises errors given in metres.
pub fn error_stats(errors_m: &[f32]) -> ErrorStats {
    let mut s: Vec<f64> = errors_m
        .iter()
        .filter(|e| e.is_finite())
        .map(|&e| e as f64 * 100.0)
        .collect();
    if s.is_empty() {
        return ErrorStats::default();
    }
    s.sort_by(f64::total_cmp);
    let n = s.len() as f64;
    ErrorStats {
        count: s.len(),
        mean_cm: s.iter().sum::<f64>() / n,
        median_cm: percentile_sorted(&s, 0.5),
        p95_cm: percentile_sorted(&s, 0.95),
        under_5cm: s.iter().filter(|&&e| e < 5.0).count() as f64 / n,
        under_10cm: s.iter().filter(|&&e| e < 10.0).count() as f64 / n,
    }
}

/// Summary of scan→model distances (millimetres).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ResidualStats {
    /// Number of distances.
    pub count: usize,
    /// Mean, mm.
    pub mean_mm: f64,
    /// Median, mm.
    pub median_mm: f64,
    /// 95th percentile, mm.
    pub p95_mm: f64,
}

/// Summarises distances given in metres.
pub fn residual_stats(d_m: &[f32]) -> ResidualStats {
    let mut s: Vec<f64> = d_m
        .iter()
        .filter(|e| e.is_finite())
        .map(|&e| e as f64 * 1e3)
        .collect();
    if s.is_empty() {
        return ResidualStats::default();
    }
    s.sort_by(f64::total_cmp);
    ResidualStats {
        count: s.len(),
        mean_mm: s.iter().sum::<f64>() / s.len() as f64,
        median_mm: percentile_sorted(&s, 0.5),
        p95_mm: percentile_sorted(&s, 0.95),
    }
}

/// The empirical CDF of errors (metres in, cm out): `(error_cm, fraction ≤ error)` at
/// `steps + 1` evenly spaced errors from 0 to `max_cm`.
pub fn cdf(errors_m: &[f32], max_cm: f64, steps: usize) -> Vec<(f64, f64)> {
    let mut s: Vec<f64> = errors_m
        .iter()
        .filter(|e| e.is_finite())
        .map(|&e| e as f64 * 100.0)
        .collect();
    s.sort_by(f64::total_cmp);
    let n = s.len().max(1) as f64;
    (0..=steps)
        .map(|k| {
            let x = max_cm * k as f64 / steps.max(1) as f64;
            let below = s.partition_point(|&e| e <= x);
            (x, below as f64 / n)
        })
        .collect()
}

/// Correspondence errors of one frame, metres.
#[derive(Clone, Debug, Default)]
pub struct FrameErrors {
    /// Euclidean distance on the rest template, one per scan point with both a prediction
    /// and a truth.
    pub euclidean: Vec<f32>,
    /// Geodesic distance on the rest template, on a subsample of those points.
    pub geodesic: Vec<f32>,
    /// Scan points without a prediction (unmatched) among those with a truth.
    pub unpredicted: usize,
}

/// Scores predicted template points (one per scan point, on `template`'s triangles) against
/// the truth. Geodesics are computed on at most `geodesic_samples` evenly spread points.
pub fn score_frame(
    predicted: &[Option<SurfacePoint>],
    truth: &FrameTruth,
    template: &TriMesh,
    geodesics: &Geodesics,
    geodesic_samples: usize,
) -> FrameErrors {
    let pairs: Vec<(SurfacePoint, SurfacePoint, f32)> = predicted
        .iter()
        .zip(&truth.points)
        .filter_map(|(p, t)| {
            let (p, t) = (p.as_ref()?, t.as_ref()?);
            let rest = p.position(&template.triangles, &template.vertices)?;
            Some((*p, t.template, (rest - t.rest).length()))
        })
        .collect();
    let with_truth = truth.points.iter().filter(|t| t.is_some()).count();
    let euclidean: Vec<f32> = pairs.iter().map(|x| x.2).collect();
    let step = if geodesic_samples == 0 {
        usize::MAX
    } else {
        pairs.len().div_ceil(geodesic_samples).max(1)
    };
    let geodesic: Vec<f32> = if geodesic_samples == 0 {
        Vec::new()
    } else {
        pairs
            .par_iter()
            .step_by(step)
            .map_init(DijkstraScratch::default, |s, (p, t, e)| {
                geodesics.distance(p, t, s).unwrap_or(*e)
            })
            .collect()
    };
    FrameErrors {
        euclidean,
        geodesic,
        unpredicted: with_truth.saturating_sub(pairs.len()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_known_errors() {
        // 1.5, 2.5, …, 10.5 cm: no value on a threshold.
        let e: Vec<f32> = (1..=10).map(|i| i as f32 * 0.01 + 0.005).collect();
        let s = error_stats(&e);
        assert_eq!(s.count, 10);
        assert!((s.mean_cm - 6.0).abs() < 1e-4);
        assert!((s.median_cm - 6.0).abs() < 1e-4);
        assert!((s.under_5cm - 0.4).abs() < 1e-9);
        assert!((s.under_10cm - 0.9).abs() < 1e-9);
        let c = cdf(&e, 10.0, 10);
        assert_eq!(c.len(), 11);
        assert!((c[5].1 - 0.4).abs() < 1e-9 && (c[10].1 - 0.9).abs() < 1e-9);
        let r = residual_stats(&[0.001, 0.002, 0.003, f32::NAN]);
        assert_eq!(r.count, 3);
        assert!((r.median_mm - 2.0).abs() < 1e-4);
        assert_eq!(error_stats(&[]).count, 0);
    }
}
