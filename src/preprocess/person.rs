//! Choosing the person among the connected clusters of a frame.
//!
//! A cluster is *plausible* when it is big enough and its extents fit a person: along the
//! up axis (floor normal, else the camera's up guess) between `min_height_m` and
//! `max_height_m`, horizontally at most `max_width_m` in both directions. Walls, corridors
//! and long furniture fail the width test; small clutter fails the size or height test.
//! Among the plausible clusters the one whose centroid is within `track_gate_m` of the
//! previous frame's person (the nearest such) wins, so a second, larger person walking
//! into view does not steal the track; without a previous person, the largest wins.
//!
//! Self-occlusion splits a body on the pixel grid: hands held in front of the torso are
//! separated from it by a depth jump all round, and an arm across the chest of a close-up
//! can cut it into two pieces of similar size (the head with the raised arm, the torso).
//! [`attach`] adds such parts back: clusters that meet the person along a shallow depth
//! jump on the grid (a [`Boundary`]), whatever their size, and clusters much smaller than
//! the person whose bounding box nearly touches the person's — in both cases only while
//! the union still has a person's extents.

use super::components::Boundary;
use super::config::ClusterConfig;
use glam::{DVec3, Vec3};

/// Orthonormal measuring frame: `up`, and two horizontal axes (`right` follows the camera's
/// x axis, `forward` completes the frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Axes {
    /// Horizontal, along the camera's x axis as far as possible.
    pub right: Vec3,
    /// Up (unit).
    pub up: Vec3,
    /// Horizontal, roughly along the viewing direction.
    pub forward: Vec3,
}

impl Axes {
    /// Frame for a given up direction (need not be unit length).
    pub fn from_up(up: Vec3) -> Axes {
        let up = up.normalize_or(Vec3::NEG_Y);
        let mut right = Vec3::X - up * up.x;
        if right.length_squared() < 1e-6 {
            right = Vec3::Z - up * up.z;
        }
        let right = right.normalize();
        let forward = right.cross(up);
        Axes { right, up, forward }
    }

    /// Coordinates of `p` in this frame: (right, up, forward).
    #[inline]
    pub fn coords(&self, p: Vec3) -> Vec3 {
        Vec3::new(self.right.dot(p), self.up.dot(p), self.forward.dot(p))
    }
}

/// Running size, centroid and extents of one cluster.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClusterStats {
    /// Points (pixels) in the cluster.
    pub count: usize,
    sum: DVec3,
    /// Minimum of the points' [`Axes::coords`].
    pub lo: Vec3,
    /// Maximum of the points' [`Axes::coords`].
    pub hi: Vec3,
}

impl Default for ClusterStats {
    fn default() -> Self {
        Self {
            count: 0,
            sum: DVec3::ZERO,
            lo: Vec3::splat(f32::INFINITY),
            hi: Vec3::splat(f32::NEG_INFINITY),
        }
    }
}

impl ClusterStats {
    /// Adds point `p` whose measuring-frame coordinates are `q`.
    #[inline]
    pub fn add(&mut self, p: Vec3, q: Vec3) {
        self.count += 1;
        self.sum += p.as_dvec3();
        self.lo = self.lo.min(q);
        self.hi = self.hi.max(q);
    }

    /// Mean position, camera frame.
    pub fn centroid(&self) -> Vec3 {
        if self.count == 0 {
            return Vec3::ZERO;
        }
        (self.sum / self.count as f64).as_vec3()
    }

    /// Extents (right, up, forward), metres.
    pub fn extent(&self) -> Vec3 {
        (self.hi - self.lo).max(Vec3::ZERO)
    }

    /// Adds `count` points with coordinate sum `sum` and measuring-frame box `lo..hi`.
    #[inline]
    pub fn absorb(&mut self, count: usize, sum: Vec3, lo: Vec3, hi: Vec3) {
        self.count += count;
        self.sum += sum.as_dvec3();
        self.lo = self.lo.min(lo);
        self.hi = self.hi.max(hi);
    }

    /// Statistics of the union of two clusters.
    pub fn merged(&self, o: &ClusterStats) -> ClusterStats {
        ClusterStats {
            count: self.count + o.count,
            sum: self.sum + o.sum,
            lo: self.lo.min(o.lo),
            hi: self.hi.max(o.hi),
        }
    }

    /// Whether the size and extents fit a person.
    pub fn plausible(&self, cfg: &ClusterConfig) -> bool {
        let e = self.extent();
        self.count >= cfg.min_points.max(1)
            && e.y >= cfg.min_height_m
            && e.y <= cfg.max_height_m
            && e.x <= cfg.max_width_m
            && e.z <= cfg.max_width_m
    }
}

/// Outcome of [`choose`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Choice {
    /// Index of the chosen cluster.
    pub chosen: Option<usize>,
    /// Clusters with at least `min_points` points.
    pub candidates: usize,
    /// Of those, the ones whose extents fit a person.
    pub plausible: usize,
}

/// Picks the person cluster (see the module documentation).
pub fn choose(clusters: &[ClusterStats], cfg: &ClusterConfig, previous: Option<Vec3>) -> Choice {
    let mut choice = Choice::default();
    let mut largest: Option<(usize, usize)> = None;
    let mut nearest: Option<(f32, usize)> = None;
    for (i, c) in clusters.iter().enumerate() {
        if c.count < cfg.min_points.max(1) {
            continue;
        }
        choice.candidates += 1;
        if !c.plausible(cfg) {
            continue;
        }
        choice.plausible += 1;
        if largest.is_none_or(|(n, _)| c.count > n) {
            largest = Some((c.count, i));
        }
        if let Some(prev) = previous {
            let d = c.centroid().distance(prev);
            if d <= cfg.track_gate_m && nearest.is_none_or(|(best, _)| d < best) {
                nearest = Some((d, i));
            }
        }
    }
    choice.chosen = nearest.map(|(_, i)| i).or(largest.map(|(_, i)| i));
    choice
}

/// Outcome of [`rank`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Ranking {
    /// The plausible clusters, best first (see [`rank`]).
    pub order: Vec<usize>,
    /// For each entry of `order`, the seed it was chosen for.
    pub seed_of: Vec<Option<usize>>,
    /// Clusters with at least `min_points` points.
    pub candidates: usize,
    /// Of those, the ones whose extents fit a person.
    pub plausible: usize,
}

/// Orders the plausible clusters for several people. Without `seeds`, the one [`choose`]
/// picks (the tracked person, else the largest) comes first; with seeds (the tracked
/// people's predicted centroids), each seed's nearest plausible cluster within
/// `track_gate_m`, in seed order, measured across the floor ([`across`]). The other
/// plausible clusters follow from the largest down.
pub fn rank(
    clusters: &[ClusterStats],
    cfg: &ClusterConfig,
    previous: Option<Vec3>,
    (seeds, axes): (&[Vec3], &Axes),
) -> Ranking {
    let choice = choose(clusters, cfg, previous);
    let person =
        |i: usize| clusters[i].count >= cfg.min_points.max(1) && clusters[i].plausible(cfg);
    let (mut order, mut seed_of) = (Vec::new(), Vec::new());
    if seeds.is_empty() {
        order.extend(choice.chosen);
        seed_of.extend(choice.chosen.map(|_| None));
    }
    for (j, &s) in seeds.iter().enumerate() {
        let nearest = (0..clusters.len())
            .filter(|&i| person(i) && !order.contains(&i))
            .map(|i| (across(axes, clusters[i].centroid(), s), i))
            .filter(|&(d, _)| d <= cfg.track_gate_m)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((_, i)) = nearest {
            order.push(i);
            seed_of.push(Some(j));
        }
    }
    let mut rest: Vec<usize> = (0..clusters.len())
        .filter(|&i| person(i) && !order.contains(&i))
        .collect();
    rest.sort_by_key(|&i| std::cmp::Reverse(clusters[i].count));
    seed_of.extend(rest.iter().map(|_| None));
    order.extend(rest);
    Ranking {
        order,
        seed_of,
        candidates: choice.candidates,
        plausible: choice.plausible,
    }
}

/// Marks in `excluded` (resized to `clusters.len()`) the clusters a person built for seed
/// `own` (`None`: an unseeded person) may not take as parts: those `taken` already, and
/// those that belong to another seed, being within `gate_m` of it and nearer to it than to
/// `own`, measured across the floor ([`across`]: an occluded person's head seen above the
/// shoulder of the one in front is far from its body's centroid, but not across).
pub fn exclusions(
    clusters: &[ClusterStats],
    (seeds, axes): (&[Vec3], &Axes),
    own: Option<usize>,
    gate_m: f32,
    taken: &[bool],
    excluded: &mut Vec<bool>,
) {
    excluded.clear();
    excluded.extend((0..clusters.len()).map(|i| taken.get(i).copied().unwrap_or(false)));
    if seeds.is_empty() {
        return;
    }
    for (i, c) in clusters.iter().enumerate() {
        let p = c.centroid();
        let mine = own.map_or(f32::INFINITY, |j| across(axes, p, seeds[j]));
        let other = seeds.iter().enumerate().any(|(k, &s)| {
            let d = across(axes, p, s);
            Some(k) != own && d <= gate_m && d < mine
        });
        excluded[i] |= other;
    }
}

/// Whether `other` is a second body standing beside `person` rather than a piece of it: at
/// least half the person's height and overlapping it across (along `right`) by less than a
/// third of the narrower one. Pieces of one body cut by self-occlusion (the head with a
/// raised arm above the torso, a forearm in front of it) overlap it across or are short.
fn side_by_side(person: &ClusterStats, other: &ClusterStats) -> bool {
    let (p, o) = (person.extent(), other.extent());
    let overlap = person.hi.x.min(other.hi.x) - person.lo.x.max(other.lo.x);
    o.y >= 0.5 * p.y && overlap < p.x.min(o.x) / 3.0
}

/// Distance between `a` and `b` across the floor (ignoring the up axis), metres: a body's
/// parts stand around one vertical axis, however tall it is.
pub fn across(axes: &Axes, a: Vec3, b: Vec3) -> f32 {
    let d = a - b;
    let up = axes.up.dot(d);
    (d - axes.up * up).length()
}

/// Distance between two clusters' bounding boxes in the measuring frame (0 when they
/// overlap).
fn box_gap(a: &ClusterStats, b: &ClusterStats) -> f32 {
    (a.lo - b.hi).max(b.lo - a.hi).max(Vec3::ZERO).length()
}

/// Marks in `selected` (resized to `clusters.len()`) the person cluster `chosen` and the
/// body parts attached to it (see the module documentation): first every cluster that
/// meets the person across one of `boundaries` (the grid's depth jumps; empty for
/// unorganised clouds) with a mean depth gap of at most `attach_boundary_gap_m`, whatever
/// its size, and then the clusters those meet; then the clusters smaller than
/// `attach_max_fraction` of the person whose bounding box comes within `attach_gap_m` of
/// its box. Each only while the union keeps a person's extents; `attach_gap_m = 0` attaches
/// nothing. Clusters marked in `taken` (another person's, when several are segmented; may be
/// empty) are never attached. Returns the number of attached clusters and the combined
/// statistics.
pub fn attach(
    clusters: &[ClusterStats],
    chosen: usize,
    cfg: &ClusterConfig,
    boundaries: &[Boundary],
    taken: &[bool],
    selected: &mut Vec<bool>,
) -> (usize, ClusterStats) {
    let is_taken = |i: usize| taken.get(i).copied().unwrap_or(false);
    selected.clear();
    selected.resize(clusters.len(), false);
    let Some(&person) = clusters.get(chosen) else {
        return (0, ClusterStats::default());
    };
    selected[chosen] = true;
    let mut union = person;
    let mut attached = 0;
    if cfg.attach_gap_m <= 0.0 {
        return (0, union);
    }
    // An arm across the chest or a leg stepping toward the camera can cut the body in two
    // pieces of any size: parts that meet the person along a shallow depth jump.
    let min_points = cfg.attach_min_points.max(1);
    loop {
        let mut grew = false;
        for b in boundaries {
            let other = match (selected.get(b.a), selected.get(b.b)) {
                (Some(true), Some(false)) => b.b,
                (Some(false), Some(true)) => b.a,
                _ => continue,
            };
            let c = &clusters[other];
            if is_taken(other)
                || c.count < min_points
                || b.mean_gap_m > cfg.attach_boundary_gap_m
                || side_by_side(&person, c)
            {
                continue;
            }
            let merged = union.merged(c);
            if merged.plausible(cfg) {
                union = merged;
                selected[other] = true;
                attached += 1;
                grew = true;
            }
        }
        if !grew {
            break;
        }
    }
    let max_count = (person.count as f32 * cfg.attach_max_fraction) as usize;
    for (i, c) in clusters.iter().enumerate() {
        if selected[i]
            || is_taken(i)
            || c.count < min_points
            || c.count > max_count
            || box_gap(&person, c) > cfg.attach_gap_m
        {
            continue;
        }
        let merged = union.merged(c);
        if merged.plausible(cfg) {
            union = merged;
            selected[i] = true;
            attached += 1;
        }
    }
    (attached, union)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(centre: Vec3, half: Vec3, n: usize, axes: &Axes) -> ClusterStats {
        let mut s = ClusterStats::default();
        let side = (n as f32).sqrt().ceil() as usize;
        for k in 0..n {
            let (a, b) = (
                (k % side) as f32 / side as f32,
                (k / side) as f32 / side as f32,
            );
            let p = centre + Vec3::new((a * 2.0 - 1.0) * half.x, (b * 2.0 - 1.0) * half.y, 0.0);
            s.add(p, axes.coords(p));
        }
        s
    }

    #[test]
    fn largest_plausible_wins_without_history() {
        let axes = Axes::from_up(Vec3::NEG_Y);
        let cfg = ClusterConfig::default();
        let small = blob(
            Vec3::new(-0.8, 0.0, 2.0),
            Vec3::new(0.2, 0.5, 0.0),
            2000,
            &axes,
        );
        let big = blob(
            Vec3::new(0.8, 0.0, 2.5),
            Vec3::new(0.3, 0.8, 0.0),
            5000,
            &axes,
        );
        let wall = blob(
            Vec3::new(0.0, 0.0, 4.0),
            Vec3::new(2.0, 1.0, 0.0),
            20000,
            &axes,
        );
        let c = choose(&[small, big, wall], &cfg, None);
        assert_eq!(c.chosen, Some(1));
        assert_eq!(c.candidates, 3);
        assert_eq!(c.plausible, 2, "the 4 m wide wall is not a person");
    }

    #[test]
    fn previous_person_beats_larger_newcomer() {
        let axes = Axes::from_up(Vec3::NEG_Y);
        let cfg = ClusterConfig::default();
        let tracked = blob(
            Vec3::new(-0.8, 0.0, 2.0),
            Vec3::new(0.2, 0.5, 0.0),
            2000,
            &axes,
        );
        let newcomer = blob(
            Vec3::new(0.8, 0.0, 1.5),
            Vec3::new(0.3, 0.8, 0.0),
            8000,
            &axes,
        );
        let prev = Some(Vec3::new(-0.7, 0.05, 2.1));
        assert_eq!(choose(&[tracked, newcomer], &cfg, prev).chosen, Some(0));
        // Far from both: back to the largest.
        let far = Some(Vec3::new(5.0, 0.0, 5.0));
        assert_eq!(choose(&[tracked, newcomer], &cfg, far).chosen, Some(1));
    }

    #[test]
    fn hands_in_front_are_attached_but_not_a_neighbour() {
        let axes = Axes::from_up(Vec3::NEG_Y);
        let cfg = ClusterConfig::default();
        let body = blob(
            Vec3::new(0.0, 0.0, 1.25),
            Vec3::new(0.4, 0.45, 0.0),
            60000,
            &axes,
        );
        // Hands 0.25 m in front of the torso, cut off by the depth jump.
        let hand_l = blob(
            Vec3::new(-0.3, 0.2, 1.0),
            Vec3::new(0.06, 0.05, 0.0),
            2500,
            &axes,
        );
        let hand_r = blob(
            Vec3::new(0.3, 0.2, 1.0),
            Vec3::new(0.06, 0.05, 0.0),
            2500,
            &axes,
        );
        // A second person beside: too large to be a part.
        let other = blob(
            Vec3::new(0.9, 0.0, 1.4),
            Vec3::new(0.25, 0.45, 0.0),
            30000,
            &axes,
        );
        // A small object 1 m to the side: too far.
        let cup = blob(
            Vec3::new(-1.5, 0.2, 1.2),
            Vec3::new(0.05, 0.05, 0.0),
            500,
            &axes,
        );
        let clusters = [body, hand_l, other, hand_r, cup];
        let mut selected = Vec::new();
        let (n, union) = attach(&clusters, 0, &cfg, &[], &[], &mut selected);
        assert_eq!(n, 2);
        assert_eq!(selected, vec![true, true, false, true, false]);
        assert_eq!(union.count, 65000);
        let off = ClusterConfig {
            attach_gap_m: 0.0,
            ..cfg
        };
        assert_eq!(attach(&clusters, 0, &off, &[], &[], &mut selected).0, 0);
    }

    #[test]
    fn pieces_meeting_across_a_shallow_depth_jump_join_whatever_their_size() {
        let axes = Axes::from_up(Vec3::NEG_Y);
        let cfg = ClusterConfig::default();
        // A close-up cut by an arm across the chest: the torso, the head with the raised
        // arm (nearly as large), and the hand, which meets only the head piece.
        let torso = blob(
            Vec3::new(0.0, 0.2, 1.3),
            Vec3::new(0.2, 0.25, 0.0),
            6800,
            &axes,
        );
        let head_arm = blob(
            Vec3::new(0.05, -0.25, 1.15),
            Vec3::new(0.15, 0.2, 0.0),
            5000,
            &axes,
        );
        let hand = blob(
            Vec3::new(-0.1, -0.1, 1.05),
            Vec3::new(0.05, 0.05, 0.0),
            600,
            &axes,
        );
        // A cabinet 0.9 m behind the body, seen beside it.
        let cabinet = blob(
            Vec3::new(0.5, 0.0, 2.2),
            Vec3::new(0.2, 0.5, 0.0),
            4000,
            &axes,
        );
        let clusters = [torso, head_arm, hand, cabinet];
        let edge = |a, b, gap| Boundary {
            a,
            b,
            pairs: 40,
            mean_gap_m: gap,
        };
        let boundaries = [edge(0, 1, 0.15), edge(1, 2, 0.12), edge(0, 3, 0.9)];
        let mut selected = Vec::new();
        let (n, union) = attach(&clusters, 0, &cfg, &boundaries, &[], &mut selected);
        assert_eq!(selected, vec![true, true, true, false]);
        assert_eq!((n, union.count), (2, 12400));
        // Followed from the other piece (the track chose it), the same person.
        attach(&clusters, 1, &cfg, &boundaries, &[], &mut selected);
        assert_eq!(selected, vec![true, true, true, false]);
        // Without the boundaries the head piece is too large to be a part, and the hand,
        // 0.25 m in front of the torso's box, joins on its own.
        attach(&clusters, 0, &cfg, &[], &[], &mut selected);
        assert_eq!(selected, vec![true, false, true, false]);
    }

    #[test]
    fn axes_are_orthonormal_for_tilted_up() {
        let a = Axes::from_up(Vec3::new(0.1, -0.85, -0.5));
        for (u, v) in [(a.right, a.up), (a.up, a.forward), (a.right, a.forward)] {
            assert!(u.dot(v).abs() < 1e-5);
        }
        for v in [a.right, a.up, a.forward] {
            assert!((v.length() - 1.0).abs() < 1e-5);
        }
    }
}
