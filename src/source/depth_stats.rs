//! Depth statistics over a few frames of a recording (`deformstream info`).

use crate::frame::{Frame, FrameData};

/// Accumulates valid-sample counts and depths (metres) over frames.
#[derive(Clone, Debug, Default)]
pub struct DepthStatsAccumulator {
    samples: usize,
    depths_m: Vec<f32>,
    frames: usize,
}

/// The summary `deformstream info` prints.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct DepthStats {
    /// Frames that contributed.
    pub frames: usize,
    /// Fraction of pixels (or declared points) with a valid measurement.
    pub valid_fraction: f64,
    /// Smallest valid depth, metres.
    pub min_m: f32,
    /// Median valid depth, metres.
    pub median_m: f32,
    /// Largest valid depth, metres.
    pub max_m: f32,
}

impl DepthStatsAccumulator {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame. `declared_points` is the point count the file declared (clouds drop
    /// invalid points when unorganised, so the valid fraction needs the original count).
    pub fn add(&mut self, frame: &Frame, declared_points: Option<usize>) {
        self.frames += 1;
        match &frame.data {
            FrameData::Rgbd { depth, .. } => {
                self.samples += depth.data.len();
                let s = frame.camera.depth_scale_per_metre;
                self.depths_m.extend(
                    depth
                        .data
                        .iter()
                        .filter(|&&d| d != 0)
                        .map(|&d| d as f32 / s),
                );
            }
            FrameData::Cloud(c) => {
                self.samples += declared_points
                    .unwrap_or(c.points.len())
                    .max(c.points.len());
                // Camera-frame clouds: depth is z. Points at or behind the camera are not
                // depth measurements.
                self.depths_m.extend(
                    c.points
                        .iter()
                        .filter(|p| p.is_finite() && p.z > 0.0)
                        .map(|p| p.z),
                );
            }
        }
    }

    /// The summary; `None` when no valid sample was seen.
    pub fn finish(mut self) -> Option<DepthStats> {
        let n = self.depths_m.len();
        if n == 0 {
            return None;
        }
        let mid = n / 2;
        let (_, &mut median_m, _) = self.depths_m.select_nth_unstable_by(mid, f32::total_cmp);
        let (min_m, max_m) = self
            .depths_m
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &d| {
                (lo.min(d), hi.max(d))
            });
        Some(DepthStats {
            frames: self.frames,
            valid_fraction: n as f64 / self.samples.max(1) as f64,
            min_m,
            median_m,
            max_m,
        })
    }
}
