//! Connected components on the pixel grid with a depth-discontinuity threshold.
//!
//! Two 4-neighbours are connected when both are active and their depths differ by less
//! than `depth_jump_m + depth_jump_per_m2·z²`. Classic two-pass labelling: the first pass
//! gives each pixel the label of its left or upper neighbour and records label
//! equivalences in a union-find over labels (far fewer than pixels) and accumulates each
//! pixel's statistics under its provisional label; resolving the labels then merges the
//! statistics per label, so the pixels are visited once.
//! O(pixels), no per-pixel allocation, all buffers kept across frames.

use super::config::ClusterConfig;
use super::person::{Axes, ClusterStats};
use glam::Vec3;

/// Label of an inactive pixel.
pub const NONE: u32 = u32::MAX;

/// Reusable state of the grid labelling.
#[derive(Clone, Debug, Default)]
pub struct GridComponents {
    /// Per pixel: provisional label.
    labels: Vec<u32>,
    /// Statistics per provisional label, merged into the clusters afterwards.
    partial: Vec<ClusterStats>,
    /// Union-find forest over provisional labels; a root is its own parent and every
    /// parent is smaller than its child.
    parent: Vec<u32>,
    /// Provisional label → cluster index.
    resolved: Vec<u32>,
    /// Per cluster statistics, indexed by cluster.
    pub clusters: Vec<ClusterStats>,
}

/// Statistics of a run of same-label pixels, in f32 (a run is at most one row long).
struct RunStats {
    label: u32,
    count: usize,
    sum: Vec3,
    lo: Vec3,
    hi: Vec3,
}

impl RunStats {
    fn new(label: u32) -> Self {
        Self {
            label,
            count: 0,
            sum: Vec3::ZERO,
            lo: Vec3::splat(f32::INFINITY),
            hi: Vec3::splat(f32::NEG_INFINITY),
        }
    }

    #[inline]
    fn add(&mut self, p: Vec3, q: Vec3) {
        self.count += 1;
        self.sum += p;
        self.lo = self.lo.min(q);
        self.hi = self.hi.max(q);
    }

    fn flush(&self, partial: &mut [ClusterStats]) {
        if let Some(s) = partial.get_mut(self.label as usize) {
            s.absorb(self.count, self.sum, self.lo, self.hi);
        }
    }
}

#[inline]
fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        // Path halving keeps later finds short.
        parent[x as usize] = parent[p as usize];
        x = p;
    }
    x
}

#[inline]
fn union(parent: &mut [u32], a: u32, b: u32) -> u32 {
    let ra = find(parent, a);
    let rb = find(parent, b);
    let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
    parent[hi as usize] = lo;
    lo
}

impl GridComponents {
    /// Labels the active pixels (z > 0) of a `width × height` grid. `points` and `z` are
    /// the per-pixel buffers of [`fill_grid`](super::backproject::fill_grid); cluster
    /// extents are measured in `axes`.
    pub fn label(
        &mut self,
        points: &[Vec3],
        z: &[f32],
        width: usize,
        height: usize,
        cfg: &ClusterConfig,
        axes: &Axes,
    ) {
        let n = (width * height).min(z.len()).min(points.len());
        self.labels.clear();
        self.labels.resize(n, NONE);
        self.parent.clear();
        self.clusters.clear();
        if width == 0 {
            return;
        }
        self.partial.clear();
        let labels = &mut self.labels;
        let parent = &mut self.parent;
        let partial = &mut self.partial;
        for v in 0..n / width {
            let row = v * width..(v + 1) * width;
            let (zrow, prow) = (&z[row.clone()], &points[row.clone()]);
            let (above, current) = labels.split_at_mut(row.start);
            let lrow = &mut current[..width];
            let (lup, zup): (&[u32], &[f32]) = if v > 0 {
                (
                    &above[row.start - width..],
                    &z[row.start - width..row.start],
                )
            } else {
                (&[], &[])
            };
            let (mut left_l, mut left_z) = (NONE, 0.0f32);
            // Consecutive pixels of a row mostly share a label: their statistics are summed
            // in registers and flushed to the label once per run.
            let mut run = RunStats::new(NONE);
            for u in 0..width {
                let zi = zrow[u];
                if zi <= 0.0 {
                    left_l = NONE;
                    continue;
                }
                let thr = cfg.depth_jump_at(zi);
                let left = if left_l != NONE && (left_z - zi).abs() < thr {
                    left_l
                } else {
                    NONE
                };
                let up = match (lup.get(u), zup.get(u)) {
                    (Some(&l), Some(&zu)) if l != NONE && (zu - zi).abs() < thr => l,
                    _ => NONE,
                };
                let l = match (left, up) {
                    (NONE, NONE) => {
                        let l = parent.len() as u32;
                        parent.push(l);
                        partial.push(ClusterStats::default());
                        l
                    }
                    (l, NONE) | (NONE, l) => l,
                    (l, t) if l == t => l,
                    (l, t) => {
                        union(parent, l, t);
                        l
                    }
                };
                lrow[u] = l;
                (left_l, left_z) = (l, zi);
                if l != run.label {
                    run.flush(partial);
                    run = RunStats::new(l);
                }
                let p = prow[u];
                run.add(p, axes.coords(p));
            }
            run.flush(partial);
        }

        // Resolve provisional labels to dense cluster indices in first-seen order.
        self.resolved.clear();
        self.resolved.resize(self.parent.len(), NONE);
        let mut next = 0u32;
        for l in 0..self.parent.len() {
            let root = find(&mut self.parent, l as u32) as usize;
            if root == l {
                self.resolved[l] = next;
                next += 1;
            } else {
                // root < l, already resolved.
                self.resolved[l] = self.resolved[root];
            }
        }
        self.clusters.resize(next as usize, ClusterStats::default());
        for (l, stats) in self.partial.iter().enumerate() {
            let c = self.resolved[l] as usize;
            self.clusters[c] = self.clusters[c].merged(stats);
        }
    }

    /// The pixel indices of every cluster marked in `selected` (indexed by cluster), into
    /// `out` (cleared first), in input order.
    pub fn members(&self, selected: &[bool], out: &mut Vec<u32>) {
        out.clear();
        out.extend(
            self.labels
                .iter()
                .enumerate()
                .filter(|(_, &l)| {
                    l != NONE
                        && self
                            .resolved
                            .get(l as usize)
                            .and_then(|&c| selected.get(c as usize))
                            .copied()
                            .unwrap_or(false)
                })
                .map(|(i, _)| i as u32),
        );
    }

    /// Cluster index of pixel `i` (`None` for inactive pixels), valid after
    /// [`label`](Self::label).
    pub fn cluster_of(&self, i: usize) -> Option<usize> {
        let l = *self.labels.get(i)?;
        (l != NONE).then(|| self.resolved[l as usize] as usize)
    }
}

/// How far (grid cells along a row or a column) a boundary is looked for across inactive
/// pixels: the sensor leaves a strip without depth beside an occluding edge (the projector's
/// shadow, ≈ 9 pixels for an arm 0.3 m in front of the chest at 1.3 m on a Kinect v1).
pub const BOUNDARY_REACH_CELLS: usize = 8;

/// Where two clusters meet on the pixel grid across a depth jump: pairs of active pixels of
/// clusters `a` < `b`, next to each other along a row or a column or separated only by
/// inactive pixels (at most [`BOUNDARY_REACH_CELLS`] apart), whose depths differ by at
/// least the connection threshold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Boundary {
    /// The cluster with the smaller index.
    pub a: usize,
    /// The other cluster.
    pub b: usize,
    /// Pixel pairs along the boundary.
    pub pairs: usize,
    /// Mean depth difference across it, metres.
    pub mean_gap_m: f32,
}

/// Reusable state of [`BoundaryFinder::find`].
#[derive(Clone, Debug, Default)]
pub struct BoundaryFinder {
    /// Per column: the last active pixel above (row, cluster, depth).
    above: Vec<(usize, u32, f32)>,
    /// Boundary pixel pairs: (cluster pair, depth difference), sorted to group them.
    pairs: Vec<((u32, u32), f32)>,
    /// The boundaries of the last call, ordered by cluster pair.
    pub boundaries: Vec<Boundary>,
}

impl BoundaryFinder {
    /// The depth-jump boundaries between clusters of a `width`-wide grid of depths `z`;
    /// `cluster_of(i)` is pixel `i`'s final cluster (after any split). Pixels of different
    /// clusters that meet without a jump (the cut between two split people) are no boundary.
    pub fn find(
        &mut self,
        z: &[f32],
        width: usize,
        cfg: &ClusterConfig,
        cluster_of: impl Fn(usize) -> Option<usize>,
    ) -> &[Boundary] {
        self.boundaries.clear();
        self.pairs.clear();
        if width == 0 {
            return &self.boundaries;
        }
        let rows = z.len() / width;
        self.above.clear();
        self.above.resize(width, (usize::MAX, NONE, 0.0));
        let reach = BOUNDARY_REACH_CELLS;
        for v in 0..rows {
            let mut left: (usize, u32, f32) = (usize::MAX, NONE, 0.0);
            for u in 0..width {
                let i = v * width + u;
                let Some(c) = cluster_of(i) else { continue };
                let (c, zi) = (c as u32, z[i]);
                let thr = cfg.depth_jump_at(zi);
                let up = self.above[u];
                for (at, (pos, cj, zj)) in [(u, left), (v, up)] {
                    if cj == NONE || cj == c || pos == usize::MAX || at - pos > reach {
                        continue;
                    }
                    let gap = (zj - zi).abs();
                    if gap >= thr {
                        self.pairs.push(((c.min(cj), c.max(cj)), gap));
                    }
                }
                left = (u, c, zi);
                self.above[u] = (v, c, zi);
            }
        }
        self.pairs.sort_unstable_by_key(|&(pair, _)| pair);
        for chunk in self.pairs.chunk_by(|x, y| x.0 == y.0) {
            let ((a, b), _) = chunk[0];
            let sum: f64 = chunk.iter().map(|&(_, g)| g as f64).sum();
            self.boundaries.push(Boundary {
                a: a as usize,
                b: b as usize,
                pairs: chunk.len(),
                mean_gap_m: (sum / chunk.len() as f64) as f32,
            });
        }
        &self.boundaries
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Grid with two rectangles at different depths that touch in the image.
    fn two_blobs(w: usize, h: usize) -> (Vec<Vec3>, Vec<f32>) {
        let mut z = vec![0.0f32; w * h];
        for v in 2..18 {
            for u in 2..10 {
                z[v * w + u] = 1.5;
            }
            // Touches the first blob at u = 10 but is 0.8 m deeper: a separate object.
            for u in 10..30 {
                z[v * w + u] = 2.3;
            }
        }
        let pts = z
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                if d > 0.0 {
                    Vec3::new((i % w) as f32 * 0.01, (i / w) as f32 * 0.01, d)
                } else {
                    Vec3::ZERO
                }
            })
            .collect();
        (pts, z)
    }

    #[test]
    fn depth_jump_separates_touching_blobs() {
        let (w, h) = (32, 20);
        let (pts, z) = two_blobs(w, h);
        let mut cc = GridComponents::default();
        cc.label(
            &pts,
            &z,
            w,
            h,
            &ClusterConfig::default(),
            &Axes::from_up(Vec3::NEG_Y),
        );
        let mut sizes: Vec<usize> = cc.clusters.iter().map(|c| c.count).collect();
        sizes.sort();
        assert_eq!(sizes, vec![16 * 8, 16 * 20]);
        let mut members = Vec::new();
        let big = cc.clusters.iter().position(|c| c.count == 320).unwrap();
        let mut selected = vec![false; cc.clusters.len()];
        selected[big] = true;
        cc.members(&selected, &mut members);
        assert_eq!(members.len(), 320);
        assert!(members.iter().all(|&i| z[i as usize] == 2.3));
    }

    #[test]
    fn boundaries_are_the_depth_jumps_between_clusters() {
        let (w, h) = (32, 20);
        let (pts, z) = two_blobs(w, h);
        let mut cc = GridComponents::default();
        let cfg = ClusterConfig::default();
        cc.label(&pts, &z, w, h, &cfg, &Axes::from_up(Vec3::NEG_Y));
        let mut finder = BoundaryFinder::default();
        let found = finder.find(&z, w, &cfg, |i| cc.cluster_of(i)).to_vec();
        // The blobs meet along 16 rows at u = 9 | 10, 0.8 m apart in depth.
        assert_eq!(found.len(), 1);
        assert_eq!((found[0].a, found[0].b), (0, 1));
        assert_eq!(found[0].pairs, 16);
        assert!((found[0].mean_gap_m - 0.8).abs() < 1e-5);
        // Across a strip without depth (the projector's shadow beside an occluding edge):
        // the same boundary while the strip is narrower than the reach, none beyond it.
        for (strip, expected) in [(3, 16), (BOUNDARY_REACH_CELLS + 1, 0)] {
            let mut zs = z.clone();
            for v in 0..h {
                for u in 10..10 + strip {
                    zs[v * w + u] = 0.0;
                }
            }
            cc.label(&pts, &zs, w, h, &cfg, &Axes::from_up(Vec3::NEG_Y));
            let found = finder.find(&zs, w, &cfg, |i| cc.cluster_of(i));
            assert_eq!(found.iter().map(|b| b.pairs).sum::<usize>(), expected);
        }
        // Cut without a depth jump (as two split people are): no boundary.
        let cut = finder.find(&z, w, &cfg, |i| {
            (z[i] > 0.0).then_some(usize::from(i % w >= 20))
        });
        assert!(cut.is_empty());
    }

    #[test]
    fn u_shape_merges_into_one_cluster() {
        // A "U": two arms joined only at the bottom row, which pass 1 sees last.
        let (w, h) = (12, 10);
        let mut z = vec![0.0f32; w * h];
        for v in 0..10 {
            z[v * w + 1] = 1.0;
            z[v * w + 10] = 1.0;
        }
        for u in 1..11 {
            z[9 * w + u] = 1.0;
        }
        let pts: Vec<Vec3> = z.iter().map(|&d| Vec3::new(0.0, 0.0, d)).collect();
        let mut cc = GridComponents::default();
        cc.label(
            &pts,
            &z,
            w,
            h,
            &ClusterConfig::default(),
            &Axes::from_up(Vec3::NEG_Y),
        );
        assert_eq!(cc.clusters.len(), 1);
        assert_eq!(cc.clusters[0].count, 10 + 10 + 8);
    }
}
