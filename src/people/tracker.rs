//! A registrar per person: every tracked person keeps their own pose, latent code and δU,
//! and the people of a frame are registered side by side on the thread pool.
//!
//! A candidate becomes a track only if it looks like a person. A wall or door piece of a
//! person's size is nearly flat ([`flatness_m`] under [`FLAT_M`]) and is not offered. A new
//! track's first frame is a cold start; when that first fit counts as bad (the registrar's
//! own `track.bad_inlier_ratio`: two people merged into one scan, furniture), the track is
//! dropped. Either way the spot is remembered for `keep_s`, so the same object is not
//! examined again on every frame.

use super::identity::{Detection, Identities, IdentityConfig, IdentityEvent, TrackIdentity};

/// Several-people tracking (`[people]` in the configuration file): the identities.
pub type PeopleConfig = IdentityConfig;
use crate::camera::Intrinsics;
use crate::geom::quantile;
use crate::pipeline::BackgroundSearcher;
use crate::preprocess::eigen::{smallest_eigenvector, Moments};
use crate::preprocess::Scan;
use crate::register::objective::PointTree;
use crate::register::{Registrar, RegistrationResult, Track, TrackSnapshot, TrackState};
use glam::Vec3;
use rayon::prelude::*;

/// A candidate whose points lie closer than this to their best-fitting plane (RMS) is a
/// flat object, not a person. Measured on real frames: wall pieces of `five_people.pcd`
/// 10 and 18 mm, its people 49–79 mm; see docs/experiments/several-people.md.
pub const FLAT_M: f32 = 0.025;

/// RMS distance of a scan's points to their best-fitting plane (the smallest principal
/// standard deviation), metres; 0 for fewer than three points.
pub fn flatness_m(scan: &Scan) -> f32 {
    let mut m = Moments::default();
    for &p in &scan.points {
        m.add(p);
    }
    if m.count() < 3 {
        return 0.0;
    }
    m.mean_cov()
        .and_then(|(_, cov)| smallest_eigenvector(cov))
        .map_or(0.0, |(_, l)| l.max(0.0).sqrt() as f32)
}

/// One tracked person's outcome in a frame.
#[derive(Clone, Debug)]
pub struct PersonResult {
    /// The track's id.
    pub id: u32,
    /// Index of the person's scan in the frame's scans.
    pub scan: usize,
    /// The registration.
    pub registration: RegistrationResult,
}

/// What [`PeopleTracker::update`] did with one frame.
#[derive(Clone, Debug, Default)]
pub struct PeopleFrame {
    /// The tracked people, by id.
    pub people: Vec<PersonResult>,
    /// New, re-identified and forgotten tracks.
    pub events: Vec<IdentityEvent>,
    /// Candidates found to be no person this frame (flat, or a bad first fit), their spots.
    pub rejected: Vec<Vec3>,
    /// Scans not tracked: beyond the cap, or at a spot rejected recently.
    pub untracked: usize,
    /// A background cold start ([`PeopleTracker::set_background`]) finished before this
    /// frame: how long it took, ms (taken or not).
    pub background_cold_ms: Option<f64>,
}

/// A search for the worker: the person's id, scan and camera, and the state to start from
/// (`None`: a cold start; else a re-detection of that frame).
type SearchJob = (u32, Scan, Intrinsics, Option<TrackSnapshot>);

/// A search's outcome: the id, the track found, the result, whether it was a cold start,
/// and how long it took (ms).
type SearchDone = (u32, Option<Track>, RegistrationResult, bool, f64);

/// Searches on a thread of their own (live input): a new or lost person's cold start, or a
/// tracked person's re-detection, one at a time.
struct Searcher {
    jobs: crossbeam_channel::Sender<SearchJob>,
    done: crossbeam_channel::Receiver<SearchDone>,
    /// The id whose search runs now.
    busy: Option<u32>,
    /// The centroid of that person's scan the search started from.
    from: Option<Vec3>,
}

impl Searcher {
    /// Starts the worker on a twin of `prototype`, below the stream's priority.
    fn start(prototype: &Registrar) -> Self {
        let (jobs, job_rx) = crossbeam_channel::bounded::<SearchJob>(1);
        let (done_tx, done) = crossbeam_channel::bounded(1);
        let mut searcher =
            BackgroundSearcher::new(prototype.search_twin(), "people-cold-start-work");
        let spawned = std::thread::Builder::new()
            .name("people-cold-start".into())
            .spawn(move || {
                for (id, scan, camera, start) in job_rx {
                    let cold = start.is_none();
                    let t = std::time::Instant::now();
                    let (track, res) = searcher.search(&scan, &camera, start);
                    let ms = t.elapsed().as_secs_f64() * 1e3;
                    if done_tx.send((id, track, res, cold, ms)).is_err() {
                        break;
                    }
                }
            });
        if let Err(e) = spawned {
            tracing::warn!("no background cold starts for new people ({e}): they start in line");
        }
        Self {
            jobs,
            done,
            busy: None,
            from: None,
        }
    }
}

/// Tracks every person in view (see the module documentation).
pub struct PeopleTracker {
    cfg: PeopleConfig,
    identities: Identities,
    prototype: Registrar,
    /// Registrars of the current tracks, by id.
    registrars: Vec<(u32, Registrar)>,
    /// Spots whose candidate was no person, and when.
    rejected: Vec<(Vec3, f64)>,
    /// With live input: new people's cold starts run here, and the ids waiting for theirs.
    searcher: Option<Searcher>,
    searching: std::collections::BTreeSet<u32>,
    /// Each track's usual visible size: the most person points (before downsampling) it
    /// showed lately, a maximum that decays by [`VISIBLE_DECAY`] a frame (a person walking
    /// away shrinks slowly; an occluder hides them within a few frames).
    visible: std::collections::BTreeMap<u32, f32>,
    /// Each track's scan centroid on the frame of its last registration.
    fitted_at: std::collections::BTreeMap<u32, Vec3>,
}

/// A track showing fewer person points than this fraction of its usual count is hidden
/// (occluded by someone in front) and is not re-detected.
const HIDDEN_FRACTION: f32 = 0.6;
/// Per-frame decay of a track's usual visible size (1 % a frame: a third in a second).
const VISIBLE_DECAY: f32 = 0.01;

/// Scan points (at most) whose distances to a merged track's body tell whose body a scan
/// shows.
const FIT_POINTS: usize = 256;

/// A track seeds the segmentation while it was seen within this many seconds.
const SEED_RECENT_S: f64 = 0.5;

/// The visible height of a scan: its extent along `up`.
pub fn visible_height(scan: &Scan) -> f32 {
    let up = scan.floor.map_or(Vec3::NEG_Y, |f| f.normal);
    let (lo, hi) = crate::geom::extent_along(&scan.points, up);
    (hi - lo).max(0.0)
}

impl PeopleTracker {
    /// A tracker whose people are registered by twins of `prototype` (its configuration,
    /// prior and template).
    pub fn new(cfg: PeopleConfig, prototype: Registrar) -> Result<Self, String> {
        cfg.validate()?;
        Ok(Self {
            identities: Identities::new(cfg.clone()),
            cfg,
            prototype,
            registrars: Vec::new(),
            rejected: Vec::new(),
            searcher: None,
            searching: Default::default(),
            visible: Default::default(),
            fitted_at: Default::default(),
        })
    }

    /// Live input: searches run on a thread of their own below the stream's priority, one
    /// at a time. A new person's (or a lost track's) cold start, about a second: the person is
    /// `Searching` until it is done. A tracked person's re-detection: the frame keeps its
    /// warm fit, the worker registers it again from the same state, and the person's
    /// registrar takes the result only if it fits better.
    /// Off (the default), everything runs in line, as a replay may.
    pub fn set_background(&mut self, on: bool) {
        match (on, self.searcher.is_some()) {
            (true, false) => self.searcher = Some(Searcher::start(&self.prototype)),
            (false, true) => {
                self.searcher = None;
                self.searching.clear();
            }
            _ => {}
        }
    }

    /// Takes over the background cold starts that finished: the person's registrar gets the
    /// track, or, when the fit was no person, the track is dropped and its spot remembered.
    fn adopt_searches(&mut self, t_s: f64, frame: &mut PeopleFrame, dropped: &mut Vec<u32>) {
        let Some(searcher) = self.searcher.as_mut() else {
            return;
        };
        while let Ok((id, track, res, cold, ms)) = searcher.done.try_recv() {
            searcher.busy = None;
            // The person walked on while the search ran: move its pose along.
            let moved = match (
                searcher.from.take(),
                self.identities.tracks().iter().find(|t| t.id == id),
            ) {
                (Some(from), Some(now)) => now.centroid - from,
                _ => Vec3::ZERO,
            };
            let track = track.map(|mut t| {
                t.pose.translation += moved;
                t
            });
            let reg = self.registrars.iter_mut().find(|(r, _)| *r == id);
            if !cold {
                // A re-detection: taken only if it fits better (the registrar decides).
                if let (Some(track), Some((_, reg))) = (track, reg) {
                    reg.offer(track, &res);
                }
                continue;
            }
            self.searching.remove(&id);
            frame.background_cold_ms = Some(ms);
            let person = res.state == Some(TrackState::Cold) && !res.quality.bad;
            match (person, track, reg) {
                (true, Some(track), Some((_, reg))) => reg.set_track(track),
                (_, _, Some(_)) => {
                    let spot = self.identities.tracks().iter().find(|t| t.id == id);
                    let spot = spot.map_or(Vec3::ZERO, |t| t.centroid);
                    self.rejected.push((spot, t_s));
                    frame.rejected.push(spot);
                    self.identities.remove(id);
                    self.registrars.retain(|(r, _)| *r != id);
                    dropped.push(id);
                }
                // Forgotten meanwhile.
                _ => {}
            }
        }
    }

    /// The identities kept now.
    pub fn identities(&self) -> &Identities {
        &self.identities
    }

    /// Seeds for the segmentation of the frame at `t_s`: where the tracks seen within the
    /// last half second expect their people (for
    /// [`crate::preprocess::Preprocessor::process_people_into`]). None while at most one
    /// person is tracked: one person's segmentation needs no seeds.
    pub fn seeds(&self, t_s: f64) -> Vec<Vec3> {
        let seeds = self.identities.predictions(t_s, SEED_RECENT_S);
        if seeds.len() < 2 {
            Vec::new()
        } else {
            seeds
        }
    }

    /// Registers the people of the frame at `t_s` (seconds): `scans` as the preprocessor's
    /// [`crate::preprocess::Preprocessor::process_people_into`] gives them, seeded with
    /// [`PeopleTracker::seeds`].
    ///
    /// A scan that is a piece of a person tracked in this frame (an occluded body seen above
    /// and below the one in front, see [`Identities::assign`]) is merged into that person's
    /// scan, in place: the person's scan gets its points, the piece is left empty.
    pub fn update(&mut self, t_s: f64, scans: &mut Vec<Scan>, camera: &Intrinsics) -> PeopleFrame {
        let keep = self.cfg.keep_s;
        let gate = self.cfg.gate_m;
        self.rejected.retain(|&(_, at)| t_s - at <= keep);
        let known: Vec<Vec3> = self
            .identities
            .tracks()
            .iter()
            .map(|t| t.centroid)
            .collect();
        // A scan at a rejected spot, and far from every track, is not offered again.
        let mut offered = Vec::new();
        let mut detections = Vec::new();
        let mut untracked = 0;
        let mut frame_rejected = Vec::new();
        for (i, s) in scans.iter().enumerate() {
            let Some(c) = s.centroid() else { continue };
            let near_rejected = self.rejected.iter().any(|(p, _)| p.distance(c) <= gate);
            let near_track = known.iter().any(|p| p.distance(c) <= gate);
            if !near_track {
                if near_rejected {
                    untracked += 1;
                    continue;
                }
                if flatness_m(s) < FLAT_M {
                    self.rejected.push((c, t_s));
                    frame_rejected.push(c);
                    untracked += 1;
                    continue;
                }
            }
            offered.push(i);
            detections.push(Detection {
                centroid: c,
                height_m: visible_height(s),
                up: s.floor.map_or(Vec3::NEG_Y, |f| f.normal),
            });
        }
        let fits = self.merged_body_distances(t_s, scans, &offered, &detections);
        let fit = |d: usize, id: u32| {
            fits.iter()
                .find(|&&(dd, k, _)| dd == d && k == id)
                .map(|f| f.2)
        };
        let assignment = self.identities.assign_fitted(t_s, &detections, &fit);
        if tracing::enabled!(tracing::Level::DEBUG) {
            for (d, det) in detections.iter().enumerate() {
                let c = det.centroid;
                let who = match (assignment.ids[d], assignment.piece_of[d]) {
                    (Some(id), _) => format!("person {id}"),
                    (None, Some(id)) => format!("a piece of person {id}"),
                    (None, None) => "not tracked".into(),
                };
                tracing::debug!(
                    "people at {t_s:.2} s: candidate {d} at ({:.2}, {:.2}, {:.2}), {:.2} m tall, {} points: {who}",
                    c.x,
                    c.y,
                    c.z,
                    det.height_m,
                    scans[offered[d]].len()
                );
            }
        }
        for (d, piece_of) in assignment.piece_of.iter().enumerate() {
            let Some(owner) = piece_of else { continue };
            if let Some(o) = assignment.ids.iter().position(|id| id == &Some(*owner)) {
                Self::merge(scans, offered[o], offered[d]);
            }
        }
        // Who registers which scan: the assigned detections, and the parts of merged ones.
        let mut targets: Vec<(u32, usize)> = assignment
            .ids
            .iter()
            .enumerate()
            .filter_map(|(d, id)| id.map(|id| (id, offered[d])))
            .collect();
        for (d, ids) in &assignment.merged {
            for (id, part) in self.split_merged(t_s, scans, offered[*d], ids) {
                // The part's centroid is where the person is: their track follows it through
                // the merge, not only their prediction.
                if let Some(c) = scans[part].centroid() {
                    self.identities.observe_part(id, t_s, c);
                }
                if part != offered[*d] {
                    targets.push((id, part));
                }
            }
        }
        // Everyone else in view may hide part of each person.
        for i in 0..scans.len() {
            let mut occ = std::mem::take(&mut scans[i].occluders);
            occ.clear();
            for (j, other) in scans.iter().enumerate() {
                if j != i {
                    occ.extend_from_slice(&other.points);
                }
            }
            scans[i].occluders = occ;
        }
        let scans: &[Scan] = scans;
        let untracked_detections = assignment
            .ids
            .iter()
            .zip(&assignment.piece_of)
            .filter(|(id, piece)| id.is_none() && piece.is_none())
            .count();
        untracked += untracked_detections;
        for e in &assignment.events {
            if let IdentityEvent::Forgotten(id) = e {
                self.registrars.retain(|(r, _)| r != id);
                self.visible.remove(id);
                self.fitted_at.remove(id);
            }
        }
        let mut frame = PeopleFrame {
            untracked: 0,
            rejected: frame_rejected,
            ..PeopleFrame::default()
        };
        let mut dropped = Vec::new();
        self.adopt_searches(t_s, &mut frame, &mut dropped);
        // Take out the registrar of each assigned person (a twin for a new one).
        let mut jobs: Vec<(u32, usize, bool, Registrar)> = Vec::new();
        let mut waiting: Vec<(u32, usize, Registrar)> = Vec::new();
        for (id, scan) in targets {
            if dropped.contains(&id) {
                untracked += 1;
                continue;
            }
            let (new, mut reg) = match self.registrars.iter().position(|(r, _)| *r == id) {
                Some(k) => (false, self.registrars.swap_remove(k).1),
                None => (true, self.prototype.twin()),
            };
            // A person much less visible than usual is hidden behind someone: their track
            // goes on warm, without re-detections, which the few pieces in view would mislead.
            let seen = scans[scan].stats.person_points as f32;
            let usual = self.visible.get(&id).copied();
            let hidden = usual.is_some_and(|u| seen < HIDDEN_FRACTION * u);
            reg.defer_searches(hidden);
            let u = usual.map_or(seen, |u| seen.max(u * (1.0 - VISIBLE_DECAY)));
            self.visible.insert(id, u);
            if let Some(searcher) = self.searcher.as_mut() {
                reg.defer_searches(true);
                // A new person, or one whose track was lost, waits for a cold start.
                if new || reg.needs_cold_start() {
                    self.searching.insert(id);
                }
                if self.searching.contains(&id) {
                    // Handed to the worker when it is free.
                    if searcher.busy.is_none()
                        && searcher
                            .jobs
                            .try_send((id, scans[scan].clone(), *camera, None))
                            .is_ok()
                    {
                        searcher.busy = Some(id);
                        searcher.from = scans[scan].centroid();
                    }
                    waiting.push((id, scan, reg));
                    continue;
                }
            }
            jobs.push((id, scan, new, reg));
        }
        // The states the frame starts from, for a re-detection the worker may redo.
        let idle = self.searcher.as_ref().is_some_and(|s| s.busy.is_none());
        let starts: Vec<Option<TrackSnapshot>> = jobs
            .iter()
            .map(|(_, _, _, reg)| idle.then(|| reg.snapshot()))
            .collect();
        let results: Vec<RegistrationResult> = jobs
            .par_iter_mut()
            .map(|(_, scan, _, reg)| reg.register(&scans[*scan], camera))
            .collect();
        if let Some(searcher) = self.searcher.as_mut() {
            for ((id, scan, _, reg), start) in jobs.iter().zip(starts) {
                let Some(start) = start.filter(|_| reg.search_wanted()) else {
                    continue;
                };
                if searcher.busy.is_none()
                    && searcher
                        .jobs
                        .try_send((*id, scans[*scan].clone(), *camera, Some(start)))
                        .is_ok()
                {
                    searcher.busy = Some(*id);
                    searcher.from = scans[*scan].centroid();
                }
            }
        }
        for (id, scan, reg) in waiting {
            self.registrars.push((id, reg));
            frame.people.push(PersonResult {
                id,
                scan,
                registration: RegistrationResult {
                    state: Some(TrackState::Searching),
                    ..RegistrationResult::default()
                },
            });
        }
        for ((id, scan, new, reg), registration) in jobs.into_iter().zip(results) {
            let no_person =
                new && (registration.state != Some(TrackState::Cold) || registration.quality.bad);
            if no_person {
                let spot = scans[scan].centroid().unwrap_or(Vec3::ZERO);
                self.rejected.push((spot, t_s));
                frame.rejected.push(spot);
                self.identities.remove(id);
                dropped.push(id);
                continue;
            }
            if let Some(c) = scans[scan].centroid() {
                self.fitted_at.insert(id, c);
            }
            self.registrars.push((id, reg));
            frame.people.push(PersonResult {
                id,
                scan,
                registration,
            });
        }
        frame.untracked = untracked;
        frame.events = assignment
            .events
            .into_iter()
            .filter(|e| !matches!(e, IdentityEvent::New(id) if dropped.contains(id)))
            .collect();
        frame.people.sort_by_key(|p| p.id);
        frame
    }

    /// Where people merged into one scan last frame, whose body each candidate shows: for
    /// every merged track and every candidate within its gate, the median distance of (at
    /// most [`FIT_POINTS`] of) the candidate's points to the track's last good fitted
    /// template, moved across the floor by how far its prediction went since that fit.
    /// Returns (candidate, track id, metres).
    fn merged_body_distances(
        &self,
        t_s: f64,
        scans: &[Scan],
        offered: &[usize],
        detections: &[Detection],
    ) -> Vec<(usize, u32, f32)> {
        let mut fits = Vec::new();
        let Some(up) = detections.first().map(|d| d.up) else {
            return fits;
        };
        let mut tree = PointTree::default();
        let mut dist = Vec::new();
        for t in self.identities.tracks().iter().filter(|t| t.merged) {
            let Some((verts, shift)) = self.moved_body(t, t_s, up) else {
                continue;
            };
            tree.rebuild(verts);
            for (d, det) in detections.iter().enumerate() {
                if !self.identities.within_gate(det, t, t_s) {
                    continue;
                }
                let pts = &scans[offered[d]].points;
                let stride = pts.len().div_ceil(FIT_POINTS).max(1);
                dist.clear();
                dist.extend(
                    pts.iter()
                        .step_by(stride)
                        .map(|&p| tree.nearest(p - shift).1.sqrt()),
                );
                if dist.is_empty() {
                    continue;
                }
                let median = quantile(&mut dist, 0.5);
                tracing::debug!(
                    "people at {t_s:.2} s: candidate {d} lies {:.1} cm from merged person {}'s body",
                    median * 100.0,
                    t.id
                );
                fits.push((d, t.id, median));
            }
        }
        fits
    }

    /// A track's last good fitted template (camera frame) and how far, across the floor
    /// (`up`), its prediction for `t_s` has gone since that fit: the template stays where it
    /// was fitted, so a point is compared with it moved back by that shift.
    fn moved_body(&self, track: &TrackIdentity, t_s: f64, up: Vec3) -> Option<(&[Vec3], Vec3)> {
        let verts = self
            .registrars
            .iter()
            .find(|(r, _)| *r == track.id)
            .and_then(|(_, reg)| reg.last_good_vertices())?;
        let at = self.fitted_at.get(&track.id)?;
        Some((verts, (track.predict(t_s) - *at).reject_from_normalized(up)))
    }

    /// Cuts scan `merged`, which holds the people `ids` at once (two passing at one depth),
    /// between their bodies: each point goes to the person whose last fitted body, moved to
    /// their track's position, lies nearest. The first person keeps the scan's slot, the
    /// others' parts are appended to `scans`. Returns each person's part; nothing (the scan
    /// stays whole, for the first person) when a body is missing.
    fn split_merged(
        &self,
        t_s: f64,
        scans: &mut Vec<Scan>,
        merged: usize,
        ids: &[u32],
    ) -> Vec<(u32, usize)> {
        let up = scans[merged].floor.map_or(Vec3::NEG_Y, |f| f.normal);
        let mut bodies = Vec::with_capacity(ids.len());
        for &id in ids {
            let track = self.identities.tracks().iter().find(|t| t.id == id);
            let Some((verts, shift)) = track.and_then(|t| self.moved_body(t, t_s, up)) else {
                return Vec::new();
            };
            let mut tree = PointTree::default();
            tree.rebuild(verts);
            bodies.push((tree, shift));
        }
        let whole = std::mem::take(&mut scans[merged]);
        let owner: Vec<usize> = whole
            .points
            .iter()
            .map(|&p| {
                bodies
                    .iter()
                    .map(|(tree, shift)| tree.nearest(p - *shift).1)
                    .enumerate()
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map_or(0, |(b, _)| b)
            })
            .collect();
        let mut parts = Vec::with_capacity(ids.len());
        for (b, &id) in ids.iter().enumerate() {
            let part = Self::part_of(&whole, &owner, b);
            tracing::debug!(
                "people at {t_s:.2} s: merged scan cut between the bodies, {} of {} points to person {id}",
                part.len(),
                whole.len()
            );
            let slot = if b == 0 {
                scans[merged] = part;
                merged
            } else {
                scans.push(part);
                scans.len() - 1
            };
            parts.push((id, slot));
        }
        parts
    }

    /// The points of `whole` whose `owner` is `b`, as a scan of their own.
    fn part_of(whole: &Scan, owner: &[usize], b: usize) -> Scan {
        let keep = |i: &usize| owner[*i] == b;
        let pick = |n: usize| (0..n).filter(keep);
        let n = whole.points.len();
        let mut stats = whole.stats;
        let points: Vec<Vec3> = pick(n).map(|i| whole.points[i]).collect();
        stats.output_points = points.len();
        stats.person_points =
            (whole.stats.person_points as f64 * points.len() as f64 / n.max(1) as f64) as usize;
        Scan {
            normals: if whole.normals.len() == n {
                pick(n).map(|i| whole.normals[i]).collect()
            } else {
                Vec::new()
            },
            colors: whole
                .colors
                .as_ref()
                .map(|c| pick(n).map(|i| c[i]).collect()),
            pixels: if whole.pixels.len() == n {
                pick(n).map(|i| whole.pixels[i]).collect()
            } else {
                Vec::new()
            },
            points,
            floor: whole.floor,
            stats,
            occluders: Vec::new(),
        }
    }

    /// Appends scan `piece` to scan `into` and leaves `piece` empty (its stats kept).
    fn merge(scans: &mut [Scan], into: usize, piece: usize) {
        let p = std::mem::take(&mut scans[piece]);
        let to = &mut scans[into];
        to.points.extend_from_slice(&p.points);
        if to.normals.len() + p.normals.len() == to.points.len() {
            to.normals.extend_from_slice(&p.normals);
        } else {
            to.normals.clear();
        }
        to.pixels.extend_from_slice(&p.pixels);
        match (&mut to.colors, &p.colors) {
            (Some(c), Some(pc)) => c.extend_from_slice(pc),
            (c, _) => *c = None,
        }
        to.stats.person_points += p.stats.person_points;
        to.stats.output_points = to.points.len();
        scans[piece].stats = p.stats;
        scans[piece].stats.output_points = 0;
    }
}
