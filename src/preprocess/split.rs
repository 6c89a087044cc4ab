//! Splitting people who stand or walk side by side and touch.
//!
//! Depth discontinuities do not separate two people whose arms or shoulders touch at the
//! same depth (Kinect also smooths depth across such contacts), so one cluster can hold
//! two bodies. Seen along the horizontal `right` axis, a body's height profile (the highest
//! point per 5 cm column) has one maximum, the head; two bodies have two maxima with a dip
//! between the heads (shoulders, the gap). A wide cluster is cut at every valley at least
//! `split_dip_m` deep on both sides, provided each part keeps a real share of the points
//! and the width of a body (so a raised arm, a narrow peak, never becomes a "person").
//! Parts get their own cluster statistics, so the person choice treats them as separate
//! clusters.

use super::config::ClusterConfig;
use super::person::{Axes, ClusterStats};
use glam::Vec3;

/// Width of one height-profile column, metres.
const COLUMN_M: f32 = 0.05;
/// A part must hold at least this fraction of the cluster's points.
const MIN_PART_FRACTION: f32 = 0.15;
/// A part must be at least this wide, metres: a body seen from any side is, a raised arm
/// with a sliver of shoulder is not.
const MIN_PART_WIDTH_M: f32 = 0.25;

/// A seed counts as inside a cluster within this margin of its box, metres (a centroid
/// lies inside its body's box; the prediction may be a few centimetres off).
const SEED_MARGIN_M: f32 = 0.25;

/// One split cluster: its cuts along `right` and the cluster index of each part.
#[derive(Clone, Debug)]
struct Split {
    /// Range in `cuts` (ascending `right` coordinates).
    cuts: std::ops::Range<usize>,
    /// Range in `parts`, one more than `cuts`.
    parts: std::ops::Range<usize>,
}

/// Reusable state of the side-by-side split.
#[derive(Clone, Debug, Default)]
pub struct PeopleSplitter {
    /// For each cluster: (first column in `columns`, column count); count 0 = not examined.
    column_range: Vec<(usize, usize)>,
    columns: Vec<ClusterStats>,
    part_stats: Vec<ClusterStats>,
    splits: Vec<Split>,
    cuts: Vec<f32>,
    parts: Vec<usize>,
    /// Per-cluster index into `splits`, or `usize::MAX`.
    split_of: Vec<usize>,
}

impl PeopleSplitter {
    /// Splits the wide clusters of `clusters` (extended in place with the new parts);
    /// `cluster_of(i)` is the cluster of `points[i]` (`None` for unclustered points).
    /// With `seeds` (the tracked people's predicted centroids, when several are tracked),
    /// only a cluster that holds two or more of them is examined: the valleys of one tracked
    /// body (an arm held out sideways) are left whole. Returns the number of clusters that
    /// were split.
    pub fn split(
        &mut self,
        clusters: &mut Vec<ClusterStats>,
        cfg: &ClusterConfig,
        axes: &Axes,
        points: &[Vec3],
        seeds: &[Vec3],
        cluster_of: impl Fn(usize) -> Option<usize>,
    ) -> usize {
        self.splits.clear();
        self.cuts.clear();
        self.parts.clear();
        self.split_of.clear();
        self.column_range.clear();
        self.columns.clear();
        if !cfg.split_people {
            return 0;
        }
        let n = clusters.len();
        for c in clusters.iter() {
            let e = c.extent();
            // Only clusters that could be people: a wide desk is not examined.
            let seeded = || {
                let inside = |q: Vec3| {
                    (c.lo - Vec3::splat(SEED_MARGIN_M)).cmple(q).all()
                        && q.cmple(c.hi + Vec3::splat(SEED_MARGIN_M)).all()
                };
                seeds.iter().filter(|&&s| inside(axes.coords(s))).count() >= 2
            };
            let examine = c.count >= cfg.min_points.max(1)
                && e.x >= cfg.split_min_width_m
                && e.x <= cfg.max_width_m
                && e.y >= cfg.min_height_m
                && e.y <= cfg.max_height_m
                && (seeds.is_empty() || seeded());
            let cols = if examine {
                (e.x / COLUMN_M) as usize + 1
            } else {
                0
            };
            self.column_range.push((self.columns.len(), cols));
            self.columns
                .resize(self.columns.len() + cols, ClusterStats::default());
        }
        if self.columns.is_empty() {
            return 0;
        }
        for (i, &p) in points.iter().enumerate() {
            let Some(c) = cluster_of(i) else { continue };
            let Some(&(start, cols)) = self.column_range.get(c) else {
                continue;
            };
            if cols == 0 {
                continue;
            }
            let q = axes.coords(p);
            let k = ((q.x - clusters[c].lo.x) / COLUMN_M).max(0.0) as usize;
            self.columns[start + k.min(cols - 1)].add(p, q);
        }
        self.split_of.resize(n, usize::MAX);
        for c in 0..n {
            let (start, cols) = self.column_range[c];
            if cols < 3 {
                continue;
            }
            let profile = &self.columns[start..start + cols];
            let (lo_x, floor_h) = (clusters[c].lo.x, clusters[c].lo.y);
            // Empty columns (a gap between bodies joined lower down) count as floor level.
            let height = |s: &ClusterStats| if s.count > 0 { s.hi.y } else { floor_h };
            let peak = |cols: &[ClusterStats]| cols.iter().map(height).fold(f32::MIN, f32::max);
            let min_part = (clusters[c].count as f32 * MIN_PART_FRACTION) as usize;
            let cut_start = self.cuts.len();
            let (mut from, mut b) = (0, 1);
            while b + 1 < cols {
                let left_peak = peak(&profile[from..b]);
                let deep = |k: usize| {
                    let h = height(&profile[k]);
                    left_peak - h >= cfg.split_dip_m
                        && peak(&profile[k + 1..]) - h >= cfg.split_dip_m
                };
                if !deep(b) {
                    b += 1;
                    continue;
                }
                // The valley runs from b to k. Where two bodies touch, a column holds
                // little (arms, the contact) compared with one through a torso, so the cut
                // goes before the sparsest column (the middle one of a tie).
                let mut k = b + 1;
                while k + 1 < cols && deep(k) {
                    k += 1;
                }
                let sparsest = profile[b..k].iter().map(|s| s.count).min().unwrap_or(0);
                let ties = || (b..k).filter(|&j| profile[j].count == sparsest);
                let best = ties().nth(ties().count() / 2).unwrap_or(b);
                let left: usize = profile[from..best].iter().map(|s| s.count).sum();
                let right: usize = profile[best..].iter().map(|s| s.count).sum();
                let wide = |cols: usize| cols as f32 * COLUMN_M >= MIN_PART_WIDTH_M;
                if left >= min_part && right >= min_part && wide(best - from) && wide(cols - best) {
                    self.cuts.push(lo_x + best as f32 * COLUMN_M);
                    from = best;
                }
                b = k;
            }
            if self.cuts.len() == cut_start {
                continue;
            }
            // Part statistics from the columns; part 0 keeps the cluster's index.
            let cuts = &self.cuts[cut_start..];
            self.part_stats.clear();
            self.part_stats
                .resize(cuts.len() + 1, ClusterStats::default());
            let mut part = 0;
            for (k, col) in profile.iter().enumerate() {
                while part < cuts.len() && lo_x + k as f32 * COLUMN_M >= cuts[part] {
                    part += 1;
                }
                self.part_stats[part] = self.part_stats[part].merged(col);
            }
            let part_start = self.parts.len();
            for (j, &stats) in self.part_stats.iter().enumerate() {
                if j == 0 {
                    clusters[c] = stats;
                    self.parts.push(c);
                } else {
                    self.parts.push(clusters.len());
                    clusters.push(stats);
                }
            }
            self.split_of[c] = self.splits.len();
            self.splits.push(Split {
                cuts: cut_start..self.cuts.len(),
                parts: part_start..self.parts.len(),
            });
        }
        self.splits.len()
    }

    /// The cluster a point of (pre-split) cluster `cluster` belongs to after the split.
    #[inline]
    pub fn part_of(&self, cluster: usize, p: Vec3, axes: &Axes) -> usize {
        match self.split_of.get(cluster) {
            Some(&s) if s != usize::MAX => {
                let split = &self.splits[s];
                let r = axes.right.dot(p);
                let k = self.cuts[split.cuts.clone()]
                    .iter()
                    .filter(|&&cut| r >= cut)
                    .count();
                self.parts[split.parts.start + k]
            }
            _ => cluster,
        }
    }

    /// Whether any cluster was split in the last [`split`](Self::split).
    pub fn any(&self) -> bool {
        !self.splits.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points of a schematic standing person seen from the front, 1 cm apart, feet at
    /// height 0 (camera y = 1 − height), `x0` its centre, at depth `z`.
    fn person(x0: f32, z: f32, arms_up: bool, out: &mut Vec<Vec3>) {
        let mut rect = |x: (f32, f32), h: (f32, f32)| {
            let mut xi = x.0;
            while xi < x.1 {
                let mut hi = h.0;
                while hi < h.1 {
                    out.push(Vec3::new(x0 + xi, 1.0 - hi, z));
                    hi += 0.01;
                }
                xi += 0.01;
            }
        };
        rect((-0.2, 0.2), (0.0, 1.45)); // legs and torso
        rect((-0.1, 0.1), (1.45, 1.75)); // head
        let arms = if arms_up { (1.2, 2.1) } else { (0.75, 1.45) };
        rect((-0.3, -0.2), arms);
        rect((0.2, 0.3), arms);
    }

    fn run(points: &[Vec3]) -> (PeopleSplitter, Vec<ClusterStats>, Axes) {
        let axes = Axes::from_up(Vec3::NEG_Y);
        let mut whole = ClusterStats::default();
        for &p in points {
            whole.add(p, axes.coords(p));
        }
        let mut clusters = vec![whole];
        let mut splitter = PeopleSplitter::default();
        splitter.split(
            &mut clusters,
            &ClusterConfig::default(),
            &axes,
            points,
            &[],
            |_| Some(0),
        );
        (splitter, clusters, axes)
    }

    #[test]
    fn two_touching_people_are_split() {
        let mut pts = Vec::new();
        // Arms touch at x = 0.
        person(-0.3, 2.5, false, &mut pts);
        let first = pts.len();
        person(0.3, 2.5, false, &mut pts);
        let (splitter, clusters, axes) = run(&pts);
        assert_eq!(clusters.len(), 2, "{clusters:?}");
        assert!(splitter.any());
        for (i, &p) in pts.iter().enumerate() {
            // The arms touch at x = 0: the cut must be there, to within one 5 cm column.
            if p.x.abs() > 0.06 {
                let part = splitter.part_of(0, p, &axes);
                assert_eq!(part, usize::from(i >= first), "point {p}");
            }
        }
        // One 5 cm column of arm may go either way.
        let tolerance = pts.len() / 20;
        assert!(clusters[0].count.abs_diff(first) <= tolerance);
        assert_eq!(clusters[0].count + clusters[1].count, pts.len());
        assert!((clusters[0].centroid().x + 0.3).abs() < 0.02);
    }

    #[test]
    fn one_person_is_not_split() {
        for arms_up in [false, true] {
            let mut pts = Vec::new();
            person(0.0, 2.0, arms_up, &mut pts);
            let (splitter, clusters, axes) = run(&pts);
            assert_eq!(clusters.len(), 1, "arms up: {arms_up}");
            assert!(!splitter.any());
            assert_eq!(splitter.part_of(0, pts[0], &axes), 0);
        }
        // Arms stretched out sideways (1.6 m wide): a single head, no split either.
        let mut pts = Vec::new();
        person(0.0, 2.0, false, &mut pts);
        for k in 0..60 {
            for j in 0..8 {
                let (x, h) = (0.2 + k as f32 * 0.01, 1.35 + j as f32 * 0.01);
                pts.push(Vec3::new(x + 0.1, 1.0 - h, 2.0));
                pts.push(Vec3::new(-x - 0.1, 1.0 - h, 2.0));
            }
        }
        assert_eq!(run(&pts).1.len(), 1);
    }
}
