//! Scoring several people (issue 25): a recording rendered with `synth --person …` replayed
//! through the several-people tracker, each track scored against the person it shows.
//!
//! On every frame with the dense per-pixel truth, each scan point of a track names the
//! person it truly shows. A track's frame belongs to the person most of its points show; its
//! points of that person are scored like a one-person frame (geodesic and Euclidean error on
//! the rest template), the points of another person are counted as *merged*. An identity
//! switch is a track whose person changes, or a person whose track changes (a new id for
//! the same person). A person in view (at least [`MIN_VISIBLE_POINTS`] of the frame's scan
//! points show them) without a track on that frame is *missed*.

use super::geodesic::Geodesics;
use super::metrics::{error_stats, score_frame, ErrorStats};
use super::report::hit_point;
use super::truth::{EvalError, FrameTruth, RecordingTruth, TruthPolicy};
use crate::people::{PeopleConfig, PeopleTracker};
use crate::preprocess::{PreprocessConfig, Preprocessor};
use crate::register::{Registrar, VertexTriangles};
use crate::source::{self, Recording};
use serde::Serialize;
use std::collections::BTreeMap;

/// A person counts as in view on a frame when at least this many scan points (of all the
/// frame's people) show them.
pub const MIN_VISIBLE_POINTS: usize = 200;

/// One rendered person's scores.
#[derive(Clone, Debug, Serialize)]
pub struct PersonScore {
    /// Index in the recording's `people` (meta.json).
    pub person: usize,
    /// Its motion and shape.
    pub motion: String,
    /// See `motion`.
    pub shape: String,
    /// The track ids that showed this person, in order of appearance (one when no switch).
    pub ids: Vec<u32>,
    /// Dense frames on which the person was in view.
    pub frames_in_view: usize,
    /// Of those, frames on which a track showed them.
    pub frames_tracked: usize,
    /// Geodesic correspondence error over the scored points.
    pub geodesic: ErrorStats,
    /// Euclidean correspondence error on the rest template.
    pub euclidean: ErrorStats,
}

/// One tracked person on one scored frame.
#[derive(Clone, Debug, Serialize)]
pub struct PersonFrame {
    /// Frame index.
    pub frame: usize,
    /// The rendered person the track showed.
    pub person: usize,
    /// The track's id.
    pub id: u32,
    /// Its scan points.
    pub points: usize,
    /// Mean geodesic error of its scored points, cm (`None` without any).
    pub geodesic_mean_cm: Option<f64>,
    /// Tracking state of the registration.
    pub state: Option<crate::register::TrackState>,
    /// Whether a re-detection replaced the warm fit.
    pub redetected: bool,
}

/// Scores of a several-people replay.
#[derive(Clone, Debug, Serialize)]
pub struct PeopleReport {
    /// The recording.
    pub recording: String,
    /// Frames replayed.
    pub frames: usize,
    /// Frames scored (with the dense truth).
    pub dense_frames: usize,
    /// Per rendered person.
    pub people: Vec<PersonScore>,
    /// Identity switches (see the module documentation).
    pub identity_switches: usize,
    /// Scan points of a track that show another person than the track's.
    pub merged_points: usize,
    /// Scored points in all (for `merged_points`).
    pub scored_points: usize,
    /// Person-frames in view without a track.
    pub missed: usize,
    /// Track ids that never showed a person (a track on no body).
    pub phantom_ids: Vec<u32>,
    /// Frames per second of the replay (decode, preprocess, registration of everyone).
    pub fps: f64,
    /// Every tracked person on every scored frame.
    pub per_frame: Vec<PersonFrame>,
}

/// Replays `recording` (with `truth`, several people or one) through a [`PeopleTracker`]
/// built on `prototype`; `tick` is called once per frame.
pub fn evaluate_people(
    recording: &Recording,
    truth: &RecordingTruth,
    preprocess: &PreprocessConfig,
    people_cfg: &PeopleConfig,
    prototype: Registrar,
    geodesic_samples: usize,
    tick: &mut dyn FnMut(),
) -> Result<PeopleReport, EvalError> {
    let started = std::time::Instant::now();
    let template = truth.template().clone();
    let tris = &template.mesh.triangles;
    let adj = VertexTriangles::new(template.len(), tris);
    let geo = Geodesics::new(&template.mesh);
    let mut tracker =
        PeopleTracker::new(people_cfg.clone(), prototype).map_err(EvalError::Register)?;
    let mut pre = Preprocessor::new(preprocess.clone());
    let n_people = truth.meta.people.len().max(1);
    let mut geodesic: Vec<Vec<f32>> = vec![Vec::new(); n_people];
    let mut euclidean: Vec<Vec<f32>> = vec![Vec::new(); n_people];
    let mut ids_of: Vec<Vec<u32>> = vec![Vec::new(); n_people];
    let mut in_view = vec![0usize; n_people];
    let mut tracked = vec![0usize; n_people];
    let mut person_of_id: BTreeMap<u32, usize> = BTreeMap::new();
    let mut seen_ids: Vec<u32> = Vec::new();
    let (mut switches, mut merged, mut scored, mut missed, mut dense) = (0, 0, 0, 0, 0);
    let mut scans = Vec::new();
    let mut per_frame = Vec::new();
    for (fi, f) in recording.frames.iter().enumerate() {
        let frame = source::decode(f, recording).map_err(|e| EvalError::Frame {
            index: f.index,
            name: f.path.display().to_string(),
            message: e.to_string(),
        })?;
        let seeds = tracker.seeds(f.timestamp);
        pre.process_people_into(&frame, people_cfg.max_people, &seeds, &mut scans)
            .map_err(|e| EvalError::Frame {
                index: f.index,
                name: f.path.display().to_string(),
                message: e.to_string(),
            })?;
        let out = tracker.update(f.timestamp, &mut scans, &frame.camera.intrinsics);
        for p in &out.people {
            if !seen_ids.contains(&p.id) {
                seen_ids.push(p.id);
            }
        }
        tick();
        if !truth.has_dense(fi as u32) {
            continue;
        }
        dense += 1;
        let gt = truth.frame(fi as u32)?;
        let mut visible = vec![0usize; n_people];
        let mut tracked_now = vec![false; n_people];
        // Every scan of the frame, tracked or not, tells who is in view: how many of its
        // points show each person.
        let mut truths: Vec<FrameTruth> = Vec::with_capacity(scans.len());
        let mut votes_of: Vec<Vec<usize>> = Vec::with_capacity(scans.len());
        for s in &scans {
            let t = truth.truth_from(&gt, s, TruthPolicy::Dense)?;
            let mut votes = vec![0usize; n_people];
            for k in t
                .points
                .iter()
                .flatten()
                .filter_map(|p| truth.person_of(&p.full))
            {
                votes[k] += 1;
            }
            for (v, n) in visible.iter_mut().zip(&votes) {
                *v += n;
            }
            truths.push(t);
            votes_of.push(votes);
        }
        for p in &out.people {
            let t = &truths[p.scan];
            let votes = &votes_of[p.scan];
            let Some((k, &own)) = votes.iter().enumerate().max_by_key(|(_, &v)| v) else {
                continue;
            };
            if own == 0 {
                continue;
            }
            let total: usize = votes.iter().sum();
            merged += total - own;
            scored += total;
            tracked_now[k] = true;
            match person_of_id.get(&p.id) {
                Some(&was) if was != k => switches += 1,
                Some(_) => {}
                None => {
                    person_of_id.insert(p.id, k);
                }
            }
            if ids_of[k].last() != Some(&p.id) {
                if !ids_of[k].is_empty() {
                    switches += 1;
                }
                if !ids_of[k].contains(&p.id) {
                    ids_of[k].push(p.id);
                }
            }
            // Only this person's points are scored.
            let mine = FrameTruth {
                index: t.index,
                points: t
                    .points
                    .iter()
                    .map(|q| q.filter(|q| truth.person_of(&q.full) == Some(k)))
                    .collect(),
            };
            let hits = &p.registration.scan_to_template;
            let predicted: Vec<_> = if hits.len() == scans[p.scan].len() {
                hits.iter().map(|h| hit_point(h, &adj, tris)).collect()
            } else {
                vec![None; scans[p.scan].len()]
            };
            let fe = score_frame(&predicted, &mine, &template.mesh, &geo, geodesic_samples);
            let g = error_stats(&fe.geodesic);
            per_frame.push(PersonFrame {
                frame: fi,
                person: k,
                id: p.id,
                points: scans[p.scan].len(),
                geodesic_mean_cm: (g.count > 0).then_some(g.mean_cm),
                state: p.registration.state,
                redetected: p.registration.redetected,
            });
            geodesic[k].extend(fe.geodesic);
            euclidean[k].extend(fe.euclidean);
        }
        for k in 0..n_people {
            if visible[k] >= MIN_VISIBLE_POINTS {
                in_view[k] += 1;
                if tracked_now[k] {
                    tracked[k] += 1;
                } else {
                    missed += 1;
                }
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let people = (0..n_people)
        .map(|k| {
            let meta = truth.meta.people.get(k);
            PersonScore {
                person: k,
                motion: meta.map_or(truth.meta.motion.clone(), |m| m.motion.clone()),
                shape: meta.map_or(truth.meta.shape.clone(), |m| m.shape.clone()),
                ids: ids_of[k].clone(),
                frames_in_view: in_view[k],
                frames_tracked: tracked[k],
                geodesic: error_stats(&geodesic[k]),
                euclidean: error_stats(&euclidean[k]),
            }
        })
        .collect();
    Ok(PeopleReport {
        recording: recording.root.display().to_string(),
        frames: recording.frames.len(),
        dense_frames: dense,
        people,
        identity_switches: switches,
        merged_points: merged,
        scored_points: scored,
        missed,
        phantom_ids: seen_ids
            .into_iter()
            .filter(|id| !person_of_id.contains_key(id))
            .collect(),
        fps: recording.frames.len() as f64 / wall.max(1e-9),
        per_frame,
    })
}
