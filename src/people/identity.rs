//! Who is who: this frame's people assigned to the tracks of earlier frames.
//!
//! Each track predicts where its person is now (last centroid plus its velocity over the
//! time since). A detection may take a track whose prediction lies within the gate: `gate_m`,
//! widened by `walk_speed_mps` for every second the track has gone unseen (a person hidden
//! behind another walks on). The assignment is greedy on the cost: the nearest pair in the
//! whole frame first, then the nearest of what is left, so two people side by side do not
//! swap because one of them was examined first. A track unseen for longer than `keep_s` is
//! forgotten; a person seen again before that keeps the id (re-identified), after it gets a
//! new one.
//!
//! Distances are measured across the floor, with the difference in distance from the camera
//! counted twice ([`Detection::distance`]): what hides part of a person moves the centroid
//! of what is seen sideways, up or down, hardly in depth. Velocities stay on the floor.
//!
//! The cost adds to the distance the difference of the visible heights, scaled by
//! `height_weight`, so of two people crossing at the same spot, the tall one stays tall. It
//! counts only once a track has been unseen for a while (re-identification), because the
//! visible height of a tracked person changes with their pose and occlusion.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// How identities are kept (`[people]` in the configuration file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IdentityConfig {
    /// Most people tracked at once; further people in view are counted, not tracked.
    pub max_people: usize,
    /// Gate around a track's predicted centroid, metres.
    pub gate_m: f32,
    /// How far an unseen person may have walked per second, metres (widens the gate).
    pub walk_speed_mps: f32,
    /// How long an unseen track is kept for re-identification, seconds.
    pub keep_s: f64,
    /// Weight of the visible-height difference in the re-identification cost.
    pub height_weight: f32,
}

impl Default for IdentityConfig {
    fn default() -> Self {
        Self {
            max_people: 4,
            gate_m: 0.5,
            walk_speed_mps: 1.0,
            keep_s: 3.0,
            height_weight: 1.0,
        }
    }
}

impl IdentityConfig {
    /// The gate of a track unseen for `gone_s` seconds: `gate_m`, widened by how far its
    /// person may have walked meanwhile.
    fn gate(&self, gone_s: f64) -> f32 {
        self.gate_m + self.walk_speed_mps * gone_s.clamp(0.0, self.keep_s) as f32
    }

    /// Checks the values, naming the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        if self.max_people == 0 {
            return Err("people.max_people must be at least 1".into());
        }
        for (name, v) in [
            ("gate_m", self.gate_m as f64),
            ("walk_speed_mps", self.walk_speed_mps as f64),
            ("keep_s", self.keep_s),
            ("height_weight", self.height_weight as f64),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "people.{name} must be a non-negative number, got {v}"
                ));
            }
        }
        Ok(())
    }
}

/// One person found in a frame: where, and how tall it looks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Centroid of the person's scan, camera frame, metres.
    pub centroid: Vec3,
    /// Visible height (extent along the up axis), metres.
    pub height_m: f32,
    /// The up direction (unit) the height was measured along.
    pub up: Vec3,
}

impl Detection {
    /// Distance to `p` across the floor (ignoring the up axis), metres.
    fn across(&self, p: Vec3) -> f32 {
        (self.centroid - p).reject_from_normalized(self.up).length()
    }

    /// How far this person is from a track expecting its person at `p` (camera frame, the
    /// camera at the origin): across the floor, with the difference in distance from the
    /// camera counted [`DEPTH_WEIGHT`] times. What hides part of a person moves the centroid
    /// of what is seen sideways and up or down (only a head above a shoulder, only the legs
    /// below an arm), hardly in depth: the visible surface stays where the person stands.
    fn distance(&self, p: Vec3) -> f32 {
        let a = self.centroid.reject_from_normalized(self.up);
        let b = p.reject_from_normalized(self.up);
        let ray = b.normalize_or_zero();
        let d = a - b;
        let depth = d.dot(ray);
        let side = (d - ray * depth).length();
        side.hypot(DEPTH_WEIGHT * depth)
    }
}

/// Weight of the difference in distance from the camera in [`Detection::distance`]: a piece
/// of someone half a metre nearer than a hidden person counts as a metre away from them.
const DEPTH_WEIGHT: f32 = 2.0;

/// A change of the set of identities (serialised as `{"new": id}`, `{"reidentified": id}`,
/// `{"forgotten": id}`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum IdentityEvent {
    /// A person not seen before (or gone longer than `keep_s`) got this id.
    New(u32),
    /// A track unseen for a while took this frame's person again.
    Reidentified(u32),
    /// A track has gone unseen for longer than `keep_s` and was forgotten.
    Forgotten(u32),
}

/// A track's identity state.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackIdentity {
    /// The id, unique over the run.
    pub id: u32,
    /// Last seen centroid, camera frame.
    pub centroid: Vec3,
    /// Velocity, a running mean of the displacements between sightings, metres per second.
    pub velocity: Vec3,
    /// Last seen visible height, metres.
    pub height_m: f32,
    /// When last seen, seconds.
    pub seen_s: f64,
    /// Last frame this person was one of several in one scan (merged).
    pub merged: bool,
}

impl TrackIdentity {
    /// Where the person is expected at time `t_s`: the velocity is trusted for one second
    /// at most (a hidden person may stop).
    pub fn predict(&self, t_s: f64) -> Vec3 {
        let dt = (t_s - self.seen_s).clamp(0.0, 1.0) as f32;
        self.centroid + self.velocity * dt
    }
}

/// Weight of the latest displacement in a track's velocity (a running mean over about three
/// sightings).
const VELOCITY_SMOOTHING: f32 = 0.3;

/// A track unseen for at most this long, expecting its person within the gate of another
/// track's scan, is taken to be merged into that scan.
const MERGED_WITHIN_S: f64 = 1.0;

/// How far from a merged scan's centroid the tracks in it may go on along their paths,
/// metres (about half a body's width).
const MERGED_SPREAD_M: f32 = 0.3;

/// Unseen for at least this long, a track that takes a person again is "re-identified".
const REIDENTIFY_AFTER_S: f64 = 0.25;

/// The identities of the tracked people (see the module documentation).
#[derive(Clone, Debug, Default)]
pub struct Identities {
    cfg: IdentityConfig,
    tracks: Vec<TrackIdentity>,
    next_id: u32,
}

/// What [`Identities::assign`] decided for one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Assignment {
    /// For each detection, its track's id; `None` when it was not tracked (more people than
    /// `max_people`).
    pub ids: Vec<Option<u32>>,
    /// New, re-identified and forgotten tracks, in that order.
    pub events: Vec<IdentityEvent>,
    /// For each detection left out as a piece of a person tracked in this frame, that
    /// person's id.
    pub piece_of: Vec<Option<u32>>,
    /// Detections that hold several tracked people at once (two passing at one depth), with
    /// their ids: the one the detection was assigned to (`ids`) first, then those carried
    /// inside it.
    pub merged: Vec<(usize, Vec<u32>)>,
}

impl Identities {
    /// No tracks yet; ids start at 1.
    pub fn new(cfg: IdentityConfig) -> Self {
        Self {
            cfg,
            tracks: Vec::new(),
            next_id: 1,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &IdentityConfig {
        &self.cfg
    }

    /// The tracks kept now (seen this frame or unseen for at most `keep_s`).
    pub fn tracks(&self) -> &[TrackIdentity] {
        &self.tracks
    }

    /// Where the tracks seen within the last `recent_s` seconds expect their people at
    /// `t_s`: seeds for the segmentation of the frame at `t_s`.
    pub fn predictions(&self, t_s: f64, recent_s: f64) -> Vec<Vec3> {
        self.tracks
            .iter()
            .filter(|t| t_s - t.seen_s <= recent_s)
            .map(|t| t.predict(t_s))
            .collect()
    }

    /// Whether `det` lies within the gate of `track`'s prediction at `t_s` (the pairs the
    /// assignment considers).
    pub fn within_gate(&self, det: &Detection, track: &TrackIdentity, t_s: f64) -> bool {
        det.distance(track.predict(t_s)) <= self.cfg.gate(t_s - track.seen_s)
    }

    /// Forgets track `id` at once (e.g. its first fit showed it was no person).
    pub fn remove(&mut self, id: u32) {
        self.tracks.retain(|t| t.id != id);
    }

    /// Assigns the detections of the frame at `t_s` (seconds, increasing) to tracks,
    /// starting new ones for the people no track claims while there is room.
    pub fn assign(&mut self, t_s: f64, detections: &[Detection]) -> Assignment {
        self.assign_fitted(t_s, detections, &|_, _| None)
    }

    /// [`Identities::assign`], with `fit(detection, track id)`: how far (metres) the
    /// detection's points lie from that track's last fitted body, moved to its prediction.
    /// It adds to the cost of the tracks that were merged with others (where positions no
    /// longer tell the people apart, the bodies do).
    pub fn assign_fitted(
        &mut self,
        t_s: f64,
        detections: &[Detection],
        fit: &dyn Fn(usize, u32) -> Option<f32>,
    ) -> Assignment {
        let mut out = Assignment {
            ids: vec![None; detections.len()],
            events: Vec::new(),
            piece_of: vec![None; detections.len()],
            merged: Vec::new(),
        };
        let mut taken = vec![false; self.tracks.len()];
        // The people seen a moment ago first, then the pieces of them, and only then what is
        // left to the tracks unseen for a while: a piece of a person hidden behind another
        // must not re-identify someone else.
        self.match_pass(t_s, detections, false, fit, &mut taken, &mut out);
        self.mark_pieces(t_s, detections, &mut out);
        self.match_pass(t_s, detections, true, fit, &mut taken, &mut out);
        self.mark_pieces(t_s, detections, &mut out);
        // Forget what has been unseen too long, then make room for newcomers.
        let keep = self.cfg.keep_s;
        let before: Vec<u32> = self.tracks.iter().map(|t| t.id).collect();
        self.tracks.retain(|t| t_s - t.seen_s <= keep);
        for id in before {
            if !self.tracks.iter().any(|t| t.id == id) {
                out.events.push(IdentityEvent::Forgotten(id));
            }
        }
        for (d, det) in detections.iter().enumerate() {
            if out.ids[d].is_some() || out.piece_of[d].is_some() {
                continue;
            }
            if self.tracks.len() >= self.cfg.max_people {
                continue;
            }
            let id = self.next_id;
            self.next_id += 1;
            self.tracks.push(TrackIdentity {
                id,
                centroid: det.centroid,
                velocity: Vec3::ZERO,
                height_m: det.height_m,
                seen_s: t_s,
                merged: false,
            });
            out.ids[d] = Some(id);
            out.events.push(IdentityEvent::New(id));
        }
        out.events.sort_by_key(|e| match e {
            IdentityEvent::New(_) => 0,
            IdentityEvent::Reidentified(_) => 1,
            IdentityEvent::Forgotten(_) => 2,
        });
        out
    }

    /// Greedy gated matching of the free detections to the free tracks seen within
    /// [`REIDENTIFY_AFTER_S`] (`unseen` false) or unseen for longer (`unseen` true, with the
    /// height in the cost and a `Reidentified` event).
    fn match_pass(
        &mut self,
        t_s: f64,
        detections: &[Detection],
        unseen: bool,
        fit: &dyn Fn(usize, u32) -> Option<f32>,
        taken: &mut [bool],
        out: &mut Assignment,
    ) {
        let cfg = &self.cfg;
        let mut pairs = Vec::new();
        for (d, det) in detections.iter().enumerate() {
            if out.ids[d].is_some() || out.piece_of[d].is_some() {
                continue;
            }
            for (k, tr) in self.tracks.iter().enumerate() {
                let gone = (t_s - tr.seen_s).max(0.0);
                if taken[k] || (gone >= REIDENTIFY_AFTER_S) != unseen {
                    continue;
                }
                let dist = det.distance(tr.predict(t_s));
                if dist > cfg.gate(gone) {
                    continue;
                }
                let height = if unseen {
                    cfg.height_weight * (det.height_m - tr.height_m).abs()
                } else {
                    0.0
                };
                let body = if tr.merged {
                    fit(d, tr.id).unwrap_or(0.0)
                } else {
                    0.0
                };
                pairs.push((dist + height + body, d, k));
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut matched = Vec::new();
        for (_, d, k) in pairs {
            if out.ids[d].is_some() || taken[k] {
                continue;
            }
            taken[k] = true;
            out.ids[d] = Some(self.tracks[k].id);
            if unseen {
                out.events
                    .push(IdentityEvent::Reidentified(self.tracks[k].id));
            }
            matched.push((d, k));
        }
        for (d, k) in matched {
            let det = detections[d];
            // Two people at one depth side by side merge into one scan (walking past each
            // other): the track that took it must not slow to the merged centroid's pace,
            // or the two swap where they part. Both go on along their own paths, kept
            // within `MERGED_SPREAD_M` of the merged scan.
            // The ones merged into it count as seen, so that where the scan parts, all of
            // them compete for the parts nearest first.
            let inside: Vec<usize> = if unseen {
                Vec::new()
            } else {
                (0..self.tracks.len())
                    .filter(|&j| {
                        let o = &self.tracks[j];
                        j != k
                            && !taken[j]
                            && t_s - o.seen_s <= MERGED_WITHIN_S
                            && det.distance(o.predict(t_s)) <= cfg.gate_m
                    })
                    .collect()
            };
            if !inside.is_empty() {
                let ids = std::iter::once(k).chain(inside.iter().copied());
                out.merged
                    .push((d, ids.map(|j| self.tracks[j].id).collect()));
                for j in inside.into_iter().chain([k]) {
                    let tr = &mut self.tracks[j];
                    let ahead = (tr.predict(t_s) - det.centroid).reject_from_normalized(det.up);
                    tr.centroid = det.centroid + ahead.clamp_length_max(MERGED_SPREAD_M);
                    tr.seen_s = t_s;
                    tr.merged = true;
                    taken[j] = true;
                }
                continue;
            }
            let tr = &mut self.tracks[k];
            tr.merged = false;
            let dt = (t_s - tr.seen_s) as f32;
            if dt > 1e-3 {
                // Smoothed: the centroid of a partly hidden person jumps with what is seen.
                // People walk on the floor: what rises or falls is what is seen of them.
                let v = ((det.centroid - tr.centroid) / dt).reject_from_normalized(det.up);
                tr.velocity += VELOCITY_SMOOTHING * (v - tr.velocity);
            }
            tr.centroid = det.centroid;
            tr.height_m = det.height_m;
            tr.seen_s = t_s;
        }
    }

    /// A person of a merged scan was seen at `centroid`, the centroid of the part of the scan
    /// their body explains: their track is there (its velocity goes on unchanged).
    pub fn observe_part(&mut self, id: u32, t_s: f64, centroid: Vec3) {
        if let Some(tr) = self.tracks.iter_mut().find(|t| t.id == id) {
            tr.centroid = centroid;
            tr.seen_s = t_s;
        }
    }

    /// Marks as a piece every free detection within the gate, across the floor, of a person
    /// matched in this frame (an occluded body: its head above the shoulder of the one in
    /// front, its legs below), not a newcomer: unless a track unseen for a while expects its
    /// person nearer still (someone coming out from behind).
    fn mark_pieces(&self, t_s: f64, detections: &[Detection], out: &mut Assignment) {
        let cfg = &self.cfg;
        for (d, det) in detections.iter().enumerate() {
            if out.ids[d].is_some() || out.piece_of[d].is_some() {
                continue;
            }
            let Some((dist, id)) = self
                .tracks
                .iter()
                .filter(|t| t.seen_s == t_s)
                .map(|t| (det.across(t.centroid), t.id))
                .filter(|&(dist, _)| dist <= cfg.gate_m)
                .min_by(|a, b| a.0.total_cmp(&b.0))
            else {
                continue;
            };
            let returning = self.tracks.iter().any(|t| {
                let e = det.distance(t.predict(t_s));
                t.seen_s < t_s && e <= cfg.gate(t_s - t.seen_s) && e < dist
            });
            if !returning {
                out.piece_of[d] = Some(id);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1.0 / 30.0;

    fn det(x: f32, z: f32, h: f32) -> Detection {
        Detection {
            centroid: Vec3::new(x, 0.0, z),
            height_m: h,
            up: Vec3::NEG_Y,
        }
    }

    #[test]
    fn two_people_side_by_side_get_two_lasting_ids() {
        let mut ids = Identities::new(IdentityConfig::default());
        let a = ids.assign(0.0, &[det(-0.6, 3.0, 1.7), det(0.6, 3.0, 1.6)]);
        assert_eq!(a.ids, vec![Some(1), Some(2)]);
        assert_eq!(a.events, vec![IdentityEvent::New(1), IdentityEvent::New(2)]);
        for k in 1..60 {
            let x = k as f32 * 0.005;
            // Listed in the other order: the ids follow the positions, not the order.
            let a = ids.assign(
                k as f64 * DT,
                &[det(0.6 + x, 3.0, 1.6), det(-0.6 - x, 3.0, 1.7)],
            );
            assert_eq!(a.ids, vec![Some(2), Some(1)], "frame {k}");
            assert!(a.events.is_empty());
        }
    }

    #[test]
    fn crossing_paths_keep_their_ids() {
        // Two walkers cross at 1 m/s, 0.3 m apart in depth at the crossing; the one in
        // front hides the other for a few frames around it.
        let mut ids = Identities::new(IdentityConfig::default());
        let mut switched = 0;
        let mut first = None;
        for k in 0..90 {
            let t = k as f64 * DT;
            let x = -1.5 + t as f32;
            let front = det(x, 2.7, 1.75);
            let back = det(-x, 3.0, 1.6);
            let hidden = x.abs() < 0.15;
            let dets: Vec<Detection> = if hidden {
                vec![front]
            } else {
                vec![front, back]
            };
            let a = ids.assign(t, &dets);
            let (f, b) = (a.ids[0], a.ids.get(1).copied().flatten());
            let pair = first.get_or_insert((f, b));
            if f != pair.0 || (!hidden && b != pair.1) {
                switched += 1;
            }
        }
        assert_eq!(switched, 0);
        assert_eq!(ids.tracks().len(), 2);
    }

    #[test]
    fn a_person_who_comes_back_within_the_window_keeps_the_id_after_it_gets_a_new_one() {
        let cfg = IdentityConfig::default();
        let keep = cfg.keep_s;
        let mut ids = Identities::new(cfg);
        ids.assign(0.0, &[det(0.0, 3.0, 1.7)]);
        // Leaves for two seconds, comes back 0.8 m further on.
        assert!(ids.assign(1.0, &[]).events.is_empty());
        let back = ids.assign(2.0, &[det(0.8, 3.0, 1.7)]);
        assert_eq!(back.ids, vec![Some(1)]);
        assert_eq!(back.events, vec![IdentityEvent::Reidentified(1)]);
        // Leaves for longer than the window: forgotten, and a new id on return.
        let gone = ids.assign(2.0 + keep + 0.5, &[]);
        assert_eq!(gone.events, vec![IdentityEvent::Forgotten(1)]);
        let new = ids.assign(2.0 + keep + 1.0, &[det(0.8, 3.0, 1.7)]);
        assert_eq!(new.ids, vec![Some(2)]);
        assert_eq!(new.events, vec![IdentityEvent::New(2)]);
    }

    #[test]
    fn a_newcomer_far_from_every_track_is_new_and_the_cap_holds() {
        let cfg = IdentityConfig {
            max_people: 2,
            ..IdentityConfig::default()
        };
        let mut ids = Identities::new(cfg);
        ids.assign(0.0, &[det(0.0, 3.0, 1.7)]);
        let a = ids.assign(DT, &[det(0.02, 3.0, 1.7), det(2.0, 4.0, 1.8)]);
        assert_eq!(a.ids, vec![Some(1), Some(2)]);
        let b = ids.assign(
            2.0 * DT,
            &[det(0.03, 3.0, 1.7), det(2.0, 4.0, 1.8), det(-2.0, 4.0, 1.6)],
        );
        assert_eq!(
            b.ids,
            vec![Some(1), Some(2), None],
            "the third is over the cap"
        );
    }

    #[test]
    fn the_heights_tell_apart_two_people_back_at_one_spot() {
        // Both unseen for a second, then two people at the same distance from both
        // predictions: the heights decide.
        let mut ids = Identities::new(IdentityConfig::default());
        ids.assign(0.0, &[det(-0.2, 3.0, 1.85), det(0.2, 3.0, 1.55)]);
        let a = ids.assign(1.0, &[det(0.0, 3.3, 1.55), det(0.0, 2.7, 1.85)]);
        assert_eq!(a.ids, vec![Some(2), Some(1)]);
    }

    #[test]
    fn a_piece_above_a_tracked_person_is_theirs_not_a_newcomer() {
        let mut ids = Identities::new(IdentityConfig::default());
        ids.assign(0.0, &[det(0.0, 3.5, 1.7)]);
        // The legs (the tracked centroid moves down) and, 0.8 m above, the head.
        let legs = det(0.02, 3.5, 0.9);
        let head = Detection {
            centroid: Vec3::new(0.05, -0.8, 3.55),
            ..legs
        };
        let a = ids.assign(DT, &[legs, head]);
        assert_eq!(a.ids, vec![Some(1), None]);
        assert_eq!(a.piece_of, vec![None, Some(1)]);
        assert!(a.events.is_empty());
    }

    #[test]
    fn the_head_of_a_person_whose_legs_merged_with_another_keeps_its_id() {
        // The back person's legs joined the scan of the one in front (whose centroid moves
        // toward them); what is left of them is their head and shoulders, 0.65 m above their
        // centroid but at their depth.
        let mut ids = Identities::new(IdentityConfig::default());
        let back = Detection {
            centroid: Vec3::new(1.05, 0.3, 3.85),
            ..det(0.0, 0.0, 1.1)
        };
        ids.assign(0.0, &[det(0.5, 3.4, 1.6), back]);
        let front = Detection {
            centroid: Vec3::new(0.68, 0.17, 3.59),
            ..det(0.0, 0.0, 1.6)
        };
        let head = Detection {
            centroid: Vec3::new(1.12, -0.34, 3.82),
            ..det(0.0, 0.0, 0.5)
        };
        let a = ids.assign(DT, &[front, head]);
        assert_eq!(a.ids, vec![Some(1), Some(2)]);
        assert!(a.events.is_empty(), "no new track: {:?}", a.events);
    }

    #[test]
    fn a_person_coming_out_from_behind_takes_their_own_track_not_the_neighbours() {
        // The back person walks left at 0.6 m/s behind a standing one (0.35 m nearer) and is
        // hidden from 1 s on; at 1.6 s the standing one is hidden in turn and the back one
        // comes out at their side, nearer to the standing one's last centroid in 3D than the
        // gate but at the back one's depth.
        let mut ids = Identities::new(IdentityConfig::default());
        let back_x = |t: f64| 1.2 - 0.6 * t as f32;
        let mut k = 0;
        while (k as f64) * DT < 1.0 {
            let t = k as f64 * DT;
            ids.assign(t, &[det(0.45, 3.5, 1.6), det(back_x(t), 3.85, 1.6)]);
            k += 1;
        }
        while (k as f64) * DT < 1.6 {
            ids.assign(k as f64 * DT, &[det(0.45, 3.5, 1.6)]);
            k += 1;
        }
        let a = ids.assign(k as f64 * DT, &[det(0.1, 3.83, 1.2)]);
        assert_eq!(a.ids, vec![Some(2)]);
        assert_eq!(a.events, vec![IdentityEvent::Reidentified(2)]);
    }

    #[test]
    fn two_people_walking_past_each_other_at_one_depth_keep_their_ids() {
        // 0.6 and 1.0 m/s toward each other at about the same depth: for half a second they
        // are one scan, whose centroid leans to whoever shows more of themselves (first the
        // one coming from the right, then the other), then they part.
        let mut ids = Identities::new(IdentityConfig::default());
        let mut switched = 0;
        for k in 0..75 {
            let t = k as f32 / 30.0;
            let (a, b) = (-0.8 + 0.6 * t, 0.8 - 1.0 * t);
            let dets = if (a - b).abs() < 0.8 {
                let lean = if a < b { 0.25 } else { 0.75 };
                vec![det(lean * a + (1.0 - lean) * b, 2.6, 1.6)]
            } else {
                vec![det(a, 2.6, 1.6), det(b, 2.6, 1.6)]
            };
            let t = k as f64 * DT;
            let a = ids.assign(t, &dets);
            if dets.len() == 2 && a.ids != vec![Some(1), Some(2)] {
                switched += 1;
            }
        }
        assert_eq!(switched, 0);
        assert_eq!(ids.tracks().len(), 2);
    }

    #[test]
    fn inside_a_merged_scan_the_bodies_decide_who_holds_it() {
        // Two people at one depth, 5 cm apart, walking past each other at 0.6 and 0.4 m/s,
        // are one scan for over a second, its centroid between them. Without the bodies the
        // track nearer that centroid holds it, whoever the scan shows; with a fit that says
        // the scan is the first one's body, the first one holds it throughout.
        let run = |fit: &dyn Fn(usize, u32) -> Option<f32>| {
            let mut ids = Identities::new(IdentityConfig::default());
            let mut holders = Vec::new();
            for k in 0..60 {
                let t = k as f32 / 30.0;
                let (a, b) = (-0.5 + 0.6 * t, 0.5 - 0.4 * t);
                let dets = if (a - b).abs() < 0.9 {
                    vec![det(0.5 * (a + b), 2.6, 1.7)]
                } else {
                    vec![det(a, 2.6, 1.7), det(b, 2.65, 1.5)]
                };
                let out = ids.assign_fitted(k as f64 * DT, &dets, fit);
                if dets.len() == 1 {
                    holders.push(out.ids[0]);
                }
            }
            holders
        };
        let front_body = |_: usize, id: u32| Some(if id == 1 { 0.02 } else { 0.12 });
        assert!(run(&front_body).iter().all(|h| *h == Some(1)));
        assert!(
            run(&|_, _| None).contains(&Some(2)),
            "the case must need the bodies"
        );
    }

    #[test]
    fn bad_values_are_named() {
        let bad = IdentityConfig {
            gate_m: f32::NAN,
            ..IdentityConfig::default()
        };
        assert!(bad.validate().unwrap_err().contains("gate_m"));
        let none = IdentityConfig {
            max_people: 0,
            ..IdentityConfig::default()
        };
        assert!(none.validate().unwrap_err().contains("max_people"));
    }
}
