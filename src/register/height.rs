//! The subject's standing height, estimated from the tracker's own fits
//! (`register.subject_height_m = "estimate"`; the method and its measurements:
//! docs/experiments/body-shape.md, "A height from the bones").
//!
//! A frame's dense matches (scan point → point on the template surface) name, through the
//! template's skin, the bone each scan point lies on. For a body of some macro shape (gender,
//! age, weight, height: the body asset's targets) the matched points' rest positions move to
//! that shape's surface; each bone's points are then explained by one rigid motion
//! (Procrustes), and the summed residual says how well the shape's bones fit the scan. The
//! shape that fits best gives the frame's height; the median over the first
//! [`HEIGHT_FRAMES`] full-body frames is held for the track.
//!
//! Two details carry the method:
//! - The residual is measured in the shape's own units (divided by its scale squared). The
//!   matches are noisy along the surface, and a least-squares fit of noisy points shrinks
//!   them: the plain residual picked bodies up to 3 cm too short on nearly every body measured.
//! - Only frames that see the legs count (a thigh and a shin): from the upper body the height
//!   is a guess, so it stays the template's.
//!
//! A settled height is checked now and then ([`HeightEstimate::check`]): another subject can
//! step into a track without it being lost.

use std::sync::OnceLock;

use glam::Vec3;

use super::correspond::SurfaceHit;
use super::geometry::ProcrustesAcc;
use crate::body::skeleton::bone;
use crate::body::{BodyModel, ShapeParams, NUM_BONES};

/// Full-body frames whose median height is held for the track.
pub const HEIGHT_FRAMES: usize = 30;

/// A settled height is measured again every this many good frames ([`HeightEstimate::check`]).
pub const CHECK_EVERY: usize = 15;
/// A check disagrees when it differs from the held height by more than this (metres): the
/// estimates of one body move by 1–2 cm from frame to frame, two adults by far more.
pub const NEW_SUBJECT_M: f32 = 0.05;
/// Disagreeing checks in a row that mean another subject.
pub const CHECKS_TO_RESTART: usize = 3;

/// A scan point further than this from the fitted template is not used (metres).
const MATCH_GATE_M: f32 = 0.03;
/// A bone needs this many matched points to count.
const MIN_BONE_POINTS: usize = 30;

/// The default body model and the dominant bone of every template vertex (loaded once).
struct Bones {
    model: &'static BodyModel,
    dominant: Vec<u8>,
    /// The default shape's standing height (the template's), metres.
    height: f32,
}

fn bones() -> Option<&'static Bones> {
    static BONES: OnceLock<Option<Bones>> = OnceLock::new();
    BONES
        .get_or_init(|| {
            let model = match BodyModel::shared_default() {
                Ok(m) => m,
                Err(e) => {
                    tracing::warn!(
                        "subject height: the body model does not load ({e}): no estimate"
                    );
                    return None;
                }
            };
            let full = model.skin().dominant_bones();
            let dominant = model
                .template()
                .template_to_full
                .iter()
                .map(|&f| full.get(f as usize).copied().unwrap_or(u8::MAX))
                .collect();
            let height = model.shape(&ShapeParams::default()).height();
            Some(Bones {
                model,
                dominant,
                height,
            })
        })
        .as_ref()
}

/// One frame's best-fitting body shape.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeFit {
    /// The macro settings.
    pub params: ShapeParams,
    /// That body's standing height, metres.
    pub height_m: f32,
    /// RMS of the per-bone rigid residual, metres (in the shape's own units).
    pub rms_m: f32,
    /// Scan points used.
    pub points: usize,
}

/// The best-fitting macro shape for one frame's fit, or `None` when the frame does not show
/// the legs (or the template is not the body asset's). `start` seeds the search: with
/// `wide`, two passes over each setting's whole range; without, one pass near `start`.
pub fn fit_shape(
    triangles: &[[u32; 3]],
    points: &[Vec3],
    hits: &[SurfaceHit],
    start: &ShapeParams,
    wide: bool,
) -> Option<ShapeFit> {
    let b = bones()?;
    // (bone, triangle, barycentric, scan point), triangles wholly on one bone only
    let mut matches: Vec<(usize, [u32; 3], [f32; 3], Vec3)> = Vec::with_capacity(points.len());
    for (p, h) in points.iter().zip(hits) {
        let Some(t) = triangles.get(h.triangle as usize) else {
            continue;
        };
        // (a NaN distance is no match either)
        if h.distance.is_nan() || h.distance >= MATCH_GATE_M {
            continue;
        }
        let Some(&d0) = b.dominant.get(t[0] as usize) else {
            return None; // another template
        };
        if b.dominant.get(t[1] as usize) != Some(&d0) || b.dominant.get(t[2] as usize) != Some(&d0)
        {
            continue;
        }
        if (d0 as usize) < NUM_BONES {
            matches.push((d0 as usize, *t, h.bary, *p));
        }
    }
    let mut count = [0usize; NUM_BONES];
    for m in &matches {
        count[m.0] += 1;
    }
    let seen = |a: usize, c: usize| count[a] >= MIN_BONE_POINTS || count[c] >= MIN_BONE_POINTS;
    if !(seen(bone::L_UP_LEG, bone::R_UP_LEG) && seen(bone::L_LEG, bone::R_LEG)) {
        return None;
    }
    matches.retain(|m| count[m.0] >= MIN_BONE_POINTS);
    // Buffers reused by every shape the search tries: its template vertices and the matched
    // points' rest positions on it.
    let (mut verts, mut rest) = (Vec::new(), Vec::with_capacity(matches.len()));
    let mut cost = |p: &ShapeParams| -> (f64, f32) {
        let body = b.model.shape(p);
        b.model.template().gather(&body.rest.vertices, &mut verts);
        rest.clear();
        rest.extend(matches.iter().map(|(_, t, w, _)| {
            verts[t[0] as usize] * w[0] + verts[t[1] as usize] * w[1] + verts[t[2] as usize] * w[2]
        }));
        let mut acc: [ProcrustesAcc; NUM_BONES] = std::array::from_fn(|_| ProcrustesAcc::default());
        for ((k, _, _, p), x) in matches.iter().zip(&rest) {
            acc[*k].add(*x, *p, 1.0);
        }
        let poses = acc.each_ref().map(|a| a.solve(false, 1.0));
        let mut res = 0.0f64;
        for ((k, _, _, p), x) in matches.iter().zip(&rest) {
            if let Some(pose) = &poses[*k] {
                res += (pose.apply(*x) - *p).length_squared() as f64;
            }
        }
        let h = body.height();
        let s = (h / b.height) as f64;
        (res / (s * s), h)
    };
    let mut best_p = start.clone();
    let mut best = cost(&best_p);
    let mut try_value = |k: usize, v: f32, best_p: &mut ShapeParams, best: &mut (f64, f32)| {
        let mut q = best_p.clone();
        let v = v.clamp(0.0, 1.0);
        match k {
            0 => q.height = v,
            1 => q.gender = v,
            2 => q.age = 0.5 + 0.5 * v,
            _ => q.weight = v,
        }
        let c = cost(&q);
        if c.0 < best.0 {
            *best = c;
            *best_p = q;
        }
    };
    let setting = |p: &ShapeParams, k: usize| match k {
        0 => p.height,
        1 => p.gender,
        2 => (p.age - 0.5) * 2.0,
        _ => p.weight,
    };
    if wide {
        for _pass in 0..2 {
            for k in 0..4 {
                for i in 0..=20 {
                    try_value(k, i as f32 * 0.05, &mut best_p, &mut best);
                }
            }
        }
    } else {
        for k in 0..4 {
            let c = setting(&best_p, k);
            for i in -4..=4 {
                try_value(k, c + i as f32 * 0.025, &mut best_p, &mut best);
            }
        }
    }
    // the height finer
    let c = best_p.height;
    for i in -5..=5 {
        try_value(0, c + i as f32 * 0.01, &mut best_p, &mut best);
    }
    Some(ShapeFit {
        params: best_p,
        height_m: best.1,
        rms_m: (best.0 / matches.len().max(1) as f64).sqrt() as f32,
        points: matches.len(),
    })
}

/// The height estimate of one track: the frames' best shapes, their median once
/// [`HEIGHT_FRAMES`] full-body frames were seen.
#[derive(Clone, Debug, Default)]
pub struct HeightEstimate {
    heights: Vec<f32>,
    /// Good frames since the last check (settled only).
    since_check: usize,
    /// Checks in a row that disagreed with the held height.
    disagreeing: usize,
    last: Option<ShapeFit>,
    settled: Option<f32>,
}

impl HeightEstimate {
    /// Adds one good frame's fit; returns the current estimate (the median so far) when the
    /// frame showed the legs and the estimate is not yet settled.
    pub fn observe(
        &mut self,
        triangles: &[[u32; 3]],
        points: &[Vec3],
        hits: &[SurfaceHit],
    ) -> Option<f32> {
        if self.settled.is_some() {
            return None;
        }
        let start = self.last.as_ref().map(|f| f.params.clone());
        let wide = start.is_none();
        let fit = fit_shape(triangles, points, hits, &start.unwrap_or_default(), wide)?;
        self.heights.push(fit.height_m);
        self.last = Some(fit);
        let h = self.current()?;
        if self.heights.len() >= HEIGHT_FRAMES {
            self.settled = Some(h);
        }
        Some(h)
    }

    /// Once settled, every [`CHECK_EVERY`]th good frame measures the body again. When
    /// [`CHECKS_TO_RESTART`] checks in a row disagree with the held height by more than
    /// [`NEW_SUBJECT_M`], another subject is in the track (a person swapped in without the
    /// track being lost): returns that last measurement, and the caller restarts.
    pub fn check(
        &mut self,
        triangles: &[[u32; 3]],
        points: &[Vec3],
        hits: &[SurfaceHit],
    ) -> Option<f32> {
        let held = self.settled?;
        self.since_check += 1;
        if self.since_check < CHECK_EVERY {
            return None;
        }
        let start = self
            .last
            .as_ref()
            .map(|f| f.params.clone())
            .unwrap_or_default();
        let fit = fit_shape(triangles, points, hits, &start, false)?;
        self.since_check = 0;
        let h = fit.height_m;
        self.disagreeing = if (h - held).abs() > NEW_SUBJECT_M {
            self.disagreeing + 1
        } else {
            0
        };
        (self.disagreeing >= CHECKS_TO_RESTART).then_some(h)
    }

    /// The held height once settled, else the median of the frames' heights so far.
    pub fn current(&self) -> Option<f32> {
        if self.settled.is_some() || self.heights.is_empty() {
            return self.settled;
        }
        let mut h = self.heights.clone();
        h.sort_by(f32::total_cmp);
        Some(h[(h.len() - 1) / 2])
    }

    /// The held height, once settled.
    pub fn settled(&self) -> Option<f32> {
        self.settled
    }

    /// Full-body frames used so far.
    pub fn frames(&self) -> usize {
        self.heights.len()
    }

    /// The last frame's best shape.
    pub fn last_fit(&self) -> Option<&ShapeFit> {
        self.last.as_ref()
    }

    /// Forgets everything (a new subject may follow).
    pub fn restart(&mut self) {
        *self = Self::default();
    }
}
