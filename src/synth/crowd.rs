//! Several people in one recording: each a shaped body playing its own motion, carried
//! along its own straight path, rendered together so that they occlude one another.
//!
//! The rendered mesh is the union of the bodies' meshes, person after person, so the ground
//! truth's vertex indices name the person too: vertex `v` belongs to the person whose range
//! of [`Crowd::vertex_ranges`] holds it. The ground truth's pose parameters are the first
//! person's.

use super::groundtruth::PersonMeta;
use super::human::MotionSource;
use super::recording::{FramePose, FrameSource};
use crate::geom::TriMesh;
use glam::Vec3;
use std::ops::Range;

/// One person of a [`Crowd`]: a placed motion and a walk along a straight line.
#[derive(Clone, Copy, Debug)]
pub struct Walker<'a> {
    /// The body, its motion and where it starts.
    pub source: MotionSource<'a>,
    /// Velocity of the whole body along its path, world frame, metres per second.
    pub velocity: Vec3,
}

/// People rendered together (see the module documentation).
#[derive(Clone, Debug)]
pub struct Crowd<'a> {
    walkers: Vec<Walker<'a>>,
    ranges: Vec<Range<u32>>,
}

impl<'a> Crowd<'a> {
    /// The crowd of `walkers`, in that vertex order.
    pub fn new(walkers: Vec<Walker<'a>>) -> Self {
        let mut start = 0u32;
        let ranges = walkers
            .iter()
            .map(|w| {
                let n = w.source.body.rest.vertices.len() as u32;
                let r = start..start + n;
                start += n;
                r
            })
            .collect();
        Self { walkers, ranges }
    }

    /// The vertex range of each person in the union mesh.
    pub fn vertex_ranges(&self) -> &[Range<u32>] {
        &self.ranges
    }

    /// The ground truth's description of the people, with `motions` and `shapes` as given
    /// (one per person).
    pub fn people_meta(&self, motions: &[String], shapes: &[String]) -> Vec<PersonMeta> {
        self.ranges
            .iter()
            .enumerate()
            .map(|(k, r)| PersonMeta {
                vertex_start: r.start,
                vertex_count: r.end - r.start,
                motion: motions.get(k).cloned().unwrap_or_default(),
                shape: shapes.get(k).cloned().unwrap_or_default(),
            })
            .collect()
    }

    /// The person vertex `v` of the union mesh belongs to.
    pub fn person_of(&self, v: u32) -> Option<usize> {
        self.ranges.iter().position(|r| r.contains(&v))
    }

    /// The union of the people's rest meshes, with their triangles re-indexed.
    pub fn rest_mesh(&self) -> TriMesh {
        let mut mesh = TriMesh::default();
        for (w, r) in self.walkers.iter().zip(&self.ranges) {
            let rest = &w.source.body.rest;
            mesh.vertices.extend_from_slice(&rest.vertices);
            mesh.triangles
                .extend(rest.triangles.iter().map(|t| t.map(|i| i + r.start)));
        }
        mesh
    }

    /// Where person `k` stands at frame `index` (its placement's target moved along the
    /// path), world frame.
    pub fn position(&self, k: usize, index: usize) -> Vec3 {
        let w = &self.walkers[k];
        w.source.placement.to + w.velocity * (index as f32 / w.source.fps)
    }

    /// Person `k`'s motion source at frame `index`: its placement moved along the path.
    fn source_at(&self, k: usize, index: usize) -> MotionSource<'a> {
        let mut s = self.walkers[k].source;
        s.placement.to = self.position(k, index);
        s
    }
}

impl FrameSource for Crowd<'_> {
    fn frame_count(&self) -> usize {
        self.walkers
            .iter()
            .map(|w| w.source.available_frames())
            .min()
            .unwrap_or(0)
    }

    fn pose(&self, index: usize, vertices: &mut Vec<Vec3>) -> FramePose {
        vertices.clear();
        let mut first = None;
        let mut one = Vec::new();
        for k in 0..self.walkers.len() {
            let pose = self.source_at(k, index).pose(index, &mut one);
            vertices.extend_from_slice(&one);
            first.get_or_insert(pose);
        }
        first.unwrap_or_default()
    }
}
