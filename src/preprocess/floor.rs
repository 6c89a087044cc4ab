//! Floor plane: RANSAC over a subsample of the frame, kept from frame to frame.
//!
//! A static or slowly moving camera sees the same floor in every frame, so the previous
//! plane is re-verified on the new sample first and, when it still has most of its support,
//! only refined by least squares on its inliers. Full RANSAC runs on the first frame and
//! whenever tracking fails.
//!
//! A hypothesis must be roughly horizontal (its normal within `max_tilt_deg` of the camera's
//! up guess) and is scored by its inliers minus a penalty for every point clearly *below*
//! it: nothing is under a floor, whereas a table top or a seat has the floor and chair legs
//! under it. That one physical rule tells the floor from the other large horizontal planes
//! of a room. The winner must also stretch at least `min_extent_m` both away from the
//! camera and across the view, which a torso (that can look horizontal enough to a camera
//! looking down at it) does not.

use super::config::FloorConfig;
use super::eigen::Moments;
use super::person::Axes;
use super::plane::Plane;
use crate::geom::quantile;
use glam::Vec3;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// How this frame's floor plane came about.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum FloorStatus {
    /// Floor detection is switched off in the configuration.
    #[default]
    Disabled,
    /// The previous frame's plane still fitted and was refined.
    Tracked,
    /// Found by a full RANSAC search.
    Detected,
    /// No plane satisfied the constraints (no floor in view, or too little of it).
    NotFound,
}

/// RANSAC hypotheses scored on the whole sample after a first cut on a small subset.
const FINALISTS: usize = 8;
/// Size of the subset every hypothesis is first scored on.
const PRESCORE_POINTS: usize = 256;
/// Least-squares refinement rounds (refit on the inliers of the previous fit).
const REFINE_ROUNDS: usize = 2;

/// Inlier and below-the-plane counts of one plane on a point set.
#[derive(Clone, Copy, Debug, Default)]
struct Support {
    inliers: usize,
    below: usize,
}

impl Support {
    fn score(&self, cfg: &FloorConfig) -> f32 {
        self.inliers as f32 - cfg.below_penalty * self.below as f32
    }
}

fn support(plane: &Plane, points: &[Vec3], cfg: &FloorConfig) -> Support {
    let mut s = Support::default();
    for &p in points {
        let dist = plane.signed_distance(p);
        if dist.abs() < cfg.inlier_m {
            s.inliers += 1;
        } else if dist < -cfg.below_margin_m {
            s.below += 1;
        }
    }
    s
}

/// Keeps the floor plane between frames and re-estimates it per frame.
#[derive(Clone, Debug)]
pub struct FloorTracker {
    plane: Option<Plane>,
    /// Sample inliers of `plane` when it was last accepted.
    support: usize,
    rng: SmallRng,
    prescore: Vec<Vec3>,
    along: Vec<f32>,
    across: Vec<f32>,
}

impl Default for FloorTracker {
    fn default() -> Self {
        Self {
            plane: None,
            support: 0,
            rng: SmallRng::seed_from_u64(0x000f_1002),
            prescore: Vec::with_capacity(PRESCORE_POINTS),
            along: Vec::new(),
            across: Vec::new(),
        }
    }
}

impl FloorTracker {
    /// The plane accepted in the latest frame that had one.
    pub fn plane(&self) -> Option<Plane> {
        self.plane
    }

    /// Forgets the tracked plane (the next frame runs a full search).
    pub fn reset(&mut self) {
        self.plane = None;
        self.support = 0;
    }

    /// Estimates this frame's floor from `sample` (in-range points, camera frame), where
    /// every sample point stands for `points_per_sample` input points (the support threshold
    /// `min_inliers` is in input points). Returns the plane oriented up (camera side
    /// positive) and how it was found.
    pub fn update(
        &mut self,
        sample: &[Vec3],
        points_per_sample: f32,
        cfg: &FloorConfig,
    ) -> (Option<Plane>, FloorStatus) {
        if !cfg.enabled {
            return (None, FloorStatus::Disabled);
        }
        let limits = Limits {
            up: Vec3::from_array(cfg.up_hint).normalize_or(Vec3::NEG_Y),
            cos_tilt: cfg.max_tilt_deg.to_radians().cos(),
            min_inliers: (cfg.min_inliers as f32 / points_per_sample.max(1e-6)).max(3.0),
        };

        if let Some(prev) = self.plane {
            let s = support(&prev, sample, cfg);
            if s.inliers as f32 >= cfg.track_min_fraction * self.support as f32 {
                let refined = refine(prev, sample, cfg);
                let turn = refined
                    .normal
                    .dot(prev.normal)
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees();
                if turn <= cfg.track_max_turn_deg {
                    if let Some(s2) = self.accept(&refined, sample, cfg, &limits) {
                        self.plane = Some(refined);
                        self.support = s2.inliers;
                        return (self.plane, FloorStatus::Tracked);
                    }
                }
            }
        }

        // The old plane stays as the first guess for the next frame when nothing is found
        // now: the floor is often only hidden for a moment (someone walks through the view).
        let mut finalists = [None; FINALISTS];
        self.search(sample, &limits, cfg, &mut finalists);
        for plane in finalists.into_iter().flatten() {
            let refined = refine(plane, sample, cfg);
            if let Some(s) = self.accept(&refined, sample, cfg, &limits) {
                self.plane = Some(refined);
                self.support = s.inliers;
                return (self.plane, FloorStatus::Detected);
            }
        }
        (None, FloorStatus::NotFound)
    }

    /// The plane's support when it passes every floor test, else `None`.
    fn accept(
        &mut self,
        plane: &Plane,
        sample: &[Vec3],
        cfg: &FloorConfig,
        limits: &Limits,
    ) -> Option<Support> {
        if plane.normal.dot(limits.up) < limits.cos_tilt || plane.d <= 0.0 {
            return None;
        }
        let s = support(plane, sample, cfg);
        if (s.inliers as f32) < limits.min_inliers || s.score(cfg) <= 0.0 {
            return None;
        }
        // A floor stretches away from the camera and across the view; a torso or a seat,
        // however flat, is well under a metre in one direction.
        let axes = Axes::from_up(plane.normal);
        self.along.clear();
        self.across.clear();
        for &p in sample {
            if plane.signed_distance(p).abs() < cfg.inlier_m {
                self.along.push(axes.forward.dot(p));
                self.across.push(axes.right.dot(p));
            }
        }
        let spread = |xs: &mut Vec<f32>| quantile(xs, 0.98) - quantile(xs, 0.02);
        let extent = spread(&mut self.along).min(spread(&mut self.across));
        (extent >= cfg.min_extent_m).then_some(s)
    }

    /// Full RANSAC search: the best horizontal hypotheses by full-sample score, best first,
    /// in `finalists` (unrefined).
    fn search(
        &mut self,
        sample: &[Vec3],
        limits: &Limits,
        cfg: &FloorConfig,
        finalists: &mut [Option<Plane>; FINALISTS],
    ) {
        if sample.len() < 3 {
            return;
        }
        // Evenly strided subset: the sample is in scan order, so this spreads over the image.
        self.prescore.clear();
        let step = (sample.len() / PRESCORE_POINTS).max(1);
        self.prescore.extend(sample.iter().step_by(step).copied());

        let mut best: [(f32, Option<Plane>); FINALISTS] = [(f32::NEG_INFINITY, None); FINALISTS];
        let n = sample.len();
        for _ in 0..cfg.ransac_iterations {
            let i = self.rng.random_range(0..n);
            let j = self.rng.random_range(0..n);
            let k = self.rng.random_range(0..n);
            if i == j || j == k || i == k {
                continue;
            }
            let Some(plane) = Plane::through(sample[i], sample[j], sample[k]) else {
                continue;
            };
            let plane = plane.facing(Vec3::ZERO);
            if plane.normal.dot(limits.up) < limits.cos_tilt {
                continue;
            }
            let score = support(&plane, &self.prescore, cfg).score(cfg);
            // Replace the weakest finalist.
            let worst = (0..FINALISTS)
                .min_by(|&a, &b| best[a].0.total_cmp(&best[b].0))
                .unwrap_or(0);
            if score > best[worst].0 {
                best[worst] = (score, Some(plane));
            }
        }
        let mut scored: [(f32, Option<Plane>); FINALISTS] = best.map(|(_, p)| {
            let score = p.map_or(f32::NEG_INFINITY, |p| support(&p, sample, cfg).score(cfg));
            (score, p)
        });
        scored.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (slot, (_, p)) in finalists.iter_mut().zip(scored) {
            *slot = p;
        }
    }
}

/// Per-frame acceptance limits derived from the configuration.
struct Limits {
    up: Vec3,
    cos_tilt: f32,
    /// Smallest number of sample inliers.
    min_inliers: f32,
}

/// Least-squares refit on the inliers, a few rounds; keeps the camera on the positive side.
fn refine(mut plane: Plane, sample: &[Vec3], cfg: &FloorConfig) -> Plane {
    for _ in 0..REFINE_ROUNDS {
        let mut m = Moments::default();
        for &p in sample {
            if plane.signed_distance(p).abs() < cfg.inlier_m {
                m.add(p);
            }
        }
        match Plane::fit(&m) {
            Some(fit) => plane = fit.facing(Vec3::ZERO),
            None => break,
        }
    }
    plane
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    /// A floor 1.5 m under a camera tilted 25° down, a table top 0.75 m above the floor
    /// (horizontal too, with floor under it), a box of clutter and uniform outliers.
    fn room(seed: u64) -> (Plane, Vec<Vec3>) {
        let tilt = 25f32.to_radians();
        // Camera frame up for a camera pitched down by `tilt`.
        let up = Vec3::new(0.0, -tilt.cos(), -tilt.sin());
        let truth = Plane { normal: up, d: 1.5 };
        let (t1, t2) = up.any_orthonormal_pair();
        let mut rng = SmallRng::seed_from_u64(seed);
        let noise = Normal::new(0.0f32, 0.005).unwrap();
        let mut pts = Vec::new();
        let foot = truth.project(Vec3::new(0.0, 0.0, 2.5));
        // Less floor than table in view, so inlier count alone would pick the table.
        for _ in 0..1500 {
            let (a, b) = (
                rng.random_range(-2.0..2.0f32),
                rng.random_range(-1.5..1.5f32),
            );
            pts.push(foot + t1 * a + t2 * b + up * noise.sample(&mut rng));
        }
        let table = foot + up * 0.75;
        for _ in 0..2500 {
            let (a, b) = (
                rng.random_range(-0.6..0.6f32),
                rng.random_range(-0.4..0.4f32),
            );
            pts.push(table + t1 * a + t2 * b + up * noise.sample(&mut rng));
        }
        for _ in 0..1000 {
            pts.push(Vec3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.0),
                rng.random_range(1.0..4.0),
            ));
        }
        // Keep only what is above the floor, as a real sensor would see.
        pts.retain(|p| truth.signed_distance(*p) > -0.02);
        (truth, pts)
    }

    #[test]
    fn ransac_finds_floor_not_table() {
        for seed in 0..5 {
            let (truth, pts) = room(seed);
            let mut tracker = FloorTracker::default();
            let (plane, status) = tracker.update(
                &pts,
                1.0,
                &FloorConfig {
                    min_inliers: 1000,
                    ..Default::default()
                },
            );
            let plane = plane.expect("floor found");
            assert_eq!(status, FloorStatus::Detected);
            let angle = plane
                .normal
                .dot(truth.normal)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            assert!(angle < 1.0, "seed {seed}: normal off by {angle}°");
            assert!(
                (plane.d - truth.d).abs() < 0.01,
                "seed {seed}: d {} vs {}",
                plane.d,
                truth.d
            );
        }
    }

    #[test]
    fn tracking_refines_previous_plane() {
        let (truth, pts) = room(7);
        let cfg = FloorConfig {
            min_inliers: 1000,
            ..Default::default()
        };
        let mut tracker = FloorTracker::default();
        assert_eq!(tracker.update(&pts, 1.0, &cfg).1, FloorStatus::Detected);
        let (plane, status) = tracker.update(&pts, 1.0, &cfg);
        assert_eq!(status, FloorStatus::Tracked);
        assert!((plane.unwrap().d - truth.d).abs() < 0.01);
    }

    #[test]
    fn vertical_wall_is_not_a_floor() {
        // Only a wall facing the camera: horizontal constraint rejects it.
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                pts.push(Vec3::new(i as f32 * 0.05 - 1.5, j as f32 * 0.05 - 1.5, 3.0));
            }
        }
        let mut tracker = FloorTracker::default();
        let (plane, status) = tracker.update(&pts, 1.0, &FloorConfig::default());
        assert!(plane.is_none());
        assert_eq!(status, FloorStatus::NotFound);
    }
}
