//! Latency and throughput bookkeeping (docs/design.md §9: p50/p95/p99 per stage and end to end).

use serde::Serialize;

/// Collects samples (milliseconds) and reports percentiles.
#[derive(Clone, Debug, Default)]
pub struct LatencyRecorder {
    samples_ms: Vec<f64>,
}

/// Percentile summary of one latency series.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Number of samples.
    pub count: usize,
    /// Mean, milliseconds.
    pub mean_ms: f64,
    /// Median, milliseconds.
    pub p50_ms: f64,
    /// 95th percentile, milliseconds.
    pub p95_ms: f64,
    /// 99th percentile, milliseconds.
    pub p99_ms: f64,
    /// Maximum, milliseconds.
    pub max_ms: f64,
}

impl LatencyRecorder {
    /// Adds one sample in milliseconds (non-finite samples are ignored).
    pub fn push(&mut self, ms: f64) {
        if ms.is_finite() {
            self.samples_ms.push(ms);
        }
    }

    /// Summarises the samples so far; all zeros when empty.
    pub fn summary(&self) -> LatencySummary {
        if self.samples_ms.is_empty() {
            return LatencySummary::default();
        }
        let mut s = self.samples_ms.clone();
        s.sort_by(f64::total_cmp);
        LatencySummary {
            count: s.len(),
            mean_ms: s.iter().sum::<f64>() / s.len() as f64,
            p50_ms: percentile_sorted(&s, 0.50),
            p95_ms: percentile_sorted(&s, 0.95),
            p99_ms: percentile_sorted(&s, 0.99),
            max_ms: s[s.len() - 1],
        }
    }
}

/// Linear-interpolated percentile of an ascending slice (`q` in 0..=1). Empty → 0.
pub fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => 0.0,
        1 => sorted[0],
        n => {
            let pos = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            let f = pos - lo as f64;
            sorted[lo] * (1.0 - f) + sorted[hi] * f
        }
    }
}

/// Peak resident set size of this process in MiB (`VmHWM` from `/proc/self/status`);
/// 0 where that file does not exist.
pub fn peak_rss_mib() -> f64 {
    proc_status_mib("VmHWM:")
}

/// Resident set size of this process now, MiB (`VmRSS`); 0 where it cannot be read.
pub fn rss_mib() -> f64 {
    proc_status_mib("VmRSS:")
}

/// A `kB` field of `/proc/self/status` in MiB.
fn proc_status_mib(field: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resident_memory_is_read_and_within_the_peak() {
        let (now, peak) = (rss_mib(), peak_rss_mib());
        if std::path::Path::new("/proc/self/status").exists() {
            assert!(now > 0.0 && now <= peak, "RSS {now} MiB, peak {peak} MiB");
        }
    }

    #[test]
    fn percentiles_of_one_to_hundred() {
        let mut r = LatencyRecorder::default();
        for i in (1..=100).rev() {
            r.push(i as f64);
        }
        r.push(f64::NAN);
        let s = r.summary();
        assert_eq!(s.count, 100);
        assert!((s.p50_ms - 50.5).abs() < 1e-9);
        assert!((s.p99_ms - 99.01).abs() < 1e-9);
        assert_eq!(s.max_ms, 100.0);
        assert!((s.mean_ms - 50.5).abs() < 1e-9);
        assert_eq!(LatencyRecorder::default().summary().count, 0);
    }
}

/// One identity of a several-people run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TrackSummary {
    /// The id.
    pub id: u32,
    /// Frames it was registered in (not the frames it waited for its cold start).
    pub frames: u64,
    /// Output sequence numbers of its first and last frame.
    pub first_seq: u64,
    /// See `first_seq`.
    pub last_seq: u64,
    /// Median over its frames of the scan→model median residual, millimetres.
    pub median_residual_mm: f64,
}

/// The identities of a several-people run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct PeopleSummary {
    /// Every identity, by id.
    pub tracks: Vec<TrackSummary>,
    /// Tracks started.
    pub new: u64,
    /// Tracks that took a person again after going unseen.
    pub reidentified: u64,
    /// Tracks forgotten after `keep_s` unseen.
    pub forgotten: u64,
    /// Most people registered in one frame.
    pub most_at_once: usize,
}

/// Collects a [`PeopleSummary`] frame by frame.
#[derive(Default)]
pub struct PeopleRecorder {
    tracks: std::collections::BTreeMap<u32, (TrackSummary, Vec<f32>)>,
    summary: PeopleSummary,
}

impl PeopleRecorder {
    /// Adds one frame.
    pub fn record(&mut self, out: &super::FrameOutput) {
        use crate::people::IdentityEvent;
        for e in &out.identity_events {
            match e {
                IdentityEvent::New(_) => self.summary.new += 1,
                IdentityEvent::Reidentified(_) => self.summary.reidentified += 1,
                IdentityEvent::Forgotten(_) => self.summary.forgotten += 1,
            }
        }
        self.summary.most_at_once = self.summary.most_at_once.max(out.people.len());
        for p in &out.people {
            if !p.registration.state.is_some_and(|s| s.fitted_this_frame()) {
                continue;
            }
            let (t, residuals) = self.tracks.entry(p.id).or_insert_with(|| {
                (
                    TrackSummary {
                        id: p.id,
                        first_seq: out.seq,
                        ..TrackSummary::default()
                    },
                    Vec::new(),
                )
            });
            t.frames += 1;
            t.last_seq = out.seq;
            residuals.push(p.registration.quality.median_mm);
        }
    }

    /// The summary so far.
    pub fn summary(&self) -> PeopleSummary {
        let mut s = self.summary.clone();
        s.tracks = self
            .tracks
            .values()
            .map(|(t, r)| {
                let mut r = r.clone();
                r.sort_by(f32::total_cmp);
                TrackSummary {
                    median_residual_mm: r.get(r.len() / 2).copied().unwrap_or(0.0) as f64,
                    ..t.clone()
                }
            })
            .collect();
        s
    }
}
