//! Framing a motion's subject for the virtual camera.
//!
//! Motion-capture clips start wherever the actor stood in the capture volume and face any
//! way. A recording is framed on the subject instead of the capture's origin:
//!
//! - [`SubjectStart`]: where the subject stands (the hip joints' midpoint on the floor) and
//!   which way it faces (perpendicular to the line from the right to the left hip joint) at
//!   the first rendered frame;
//! - [`Placement`]: the rigid motion about the vertical axis that moves that start to where the
//!   rest body stands (hips above the origin) facing +Z, as the rest body does (the camera of
//!   `synth` stands on +Z looking back), turned by a yaw;
//! - [`follow_offsets`]: a camera path that keeps the subject's smoothed horizontal path in
//!   the middle of the view (a camera dolly);
//! - [`torso_in_view`]: whether the pelvis, chest, neck and head project into the image
//!   within the sensor's depth range, so that a recording whose subject walks out of view
//!   can say so frame by frame.
//!
//! The built-in motions start where the rest body stands, facing +Z, so their placement is the
//! identity apart from the yaw.

use crate::body::skeleton::bone;
use crate::body::{BoneTransforms, Motion, Pose, ShapedBody};
use crate::camera::Intrinsics;
use glam::{Affine3A, Quat, Vec3};

/// Where a subject stands and which way it faces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SubjectStart {
    /// The hip joints' midpoint, projected onto the floor (y = 0), metres.
    pub position: Vec3,
    /// Heading about +Y, radians: 0 faces +Z, positive turns towards +X (the body's left at
    /// heading 0).
    pub heading: f32,
}

impl SubjectStart {
    /// The subject of `pose`: hip midpoint and heading from the posed hip joints. A pose
    /// whose hip line is vertical (lying on its side) keeps heading 0.
    pub fn of_pose(body: &ShapedBody, pose: &Pose) -> Self {
        let t = body.skeleton.forward(pose);
        Self::of_transforms(&t)
    }

    fn of_transforms(t: &BoneTransforms) -> Self {
        let (l, r) = (t.heads[bone::L_UP_LEG], t.heads[bone::R_UP_LEG]);
        let mid = 0.5 * (l + r);
        // Facing +Z with the left hip on +X: (left − right) × up = +Z.
        let forward = (l - r).cross(Vec3::Y);
        let heading = if forward.x.abs() + forward.z.abs() > 1e-6 {
            forward.x.atan2(forward.z)
        } else {
            0.0
        };
        Self {
            position: Vec3::new(mid.x, 0.0, mid.z),
            heading,
        }
    }
}

/// A rigid motion about the vertical axis applied to every frame of a motion:
/// `p_world = R_y(yaw) · (p − from) + to`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// Floor point the subject is moved away from, metres.
    pub from: Vec3,
    /// Where that point lands, metres.
    pub to: Vec3,
    /// Rotation about +Y about that point, radians (positive: the subject turns to its left).
    pub yaw: f32,
}

impl Placement {
    /// No move, no turn.
    pub const IDENTITY: Placement = Placement {
        from: Vec3::ZERO,
        to: Vec3::ZERO,
        yaw: 0.0,
    };

    /// The placement that puts `start` where `rest` (the rest body's [`SubjectStart`]) stands
    /// and turns it to `rest`'s heading (facing the camera), then `yaw` radians further to its
    /// left.
    pub fn facing_camera(start: SubjectStart, rest: SubjectStart, yaw: f32) -> Self {
        let mut p = Self {
            from: start.position,
            to: rest.position,
            yaw: yaw - (start.heading - rest.heading),
        };
        // A start within a micrometre and a microradian of the rest body's is left as it is
        // (the built-in motions), so their recordings do not move by rounding.
        if p.from.distance(p.to) < 1e-6 {
            p.to = p.from;
        }
        if p.yaw.abs() < 1e-6 {
            p.yaw = 0.0;
        }
        p
    }

    /// Whether this placement moves nothing.
    pub fn is_identity(&self) -> bool {
        self.from == self.to && self.yaw == 0.0
    }

    /// Applies the placement to `pose` of a skeleton whose root rests at `root_rest`: the
    /// root rotation is turned and the root translation chosen so that the posed root
    /// joint lands where the placement takes it.
    pub fn apply(&self, root_rest: Vec3, pose: &mut Pose) {
        if self.is_identity() {
            return;
        }
        let q = Quat::from_rotation_y(self.yaw);
        if let Some(r) = pose.rotations.first_mut() {
            *r = q * *r;
        }
        let posed_root = root_rest + pose.root_translation;
        pose.root_translation = q * (posed_root - self.from) + self.to - root_rest;
    }
}

/// Per-frame horizontal camera offsets that follow the subject: the placed hip midpoint of
/// each frame relative to frame 0, smoothed by a centred moving average over `smooth_s`
/// seconds (a dolly, not a camera locked to the pelvis: the body still sways in the view).
/// `poses` are the placed poses of the frames, `fps` their rate.
pub fn follow_offsets(body: &ShapedBody, poses: &[Pose], fps: f32, smooth_s: f32) -> Vec<Vec3> {
    let path: Vec<Vec3> = poses
        .iter()
        .map(|p| SubjectStart::of_pose(body, p).position)
        .collect();
    if path.is_empty() {
        return Vec::new();
    }
    let half = (0.5 * smooth_s * fps).round().max(0.0) as usize;
    let n = path.len();
    let mean = |i: usize| {
        let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(n));
        path[lo..hi].iter().copied().sum::<Vec3>() / (hi - lo) as f32
    };
    // Frame 0's camera is the unmoved one: offsets are relative to the smoothed start.
    let base = mean(0);
    (0..n).map(|i| mean(i) - base).collect()
}

/// How much of a subject's torso a camera sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TorsoView {
    /// Torso joints (pelvis, chest, neck, head) inside the image and the depth range.
    pub visible: u8,
    /// Torso joints checked.
    pub of: u8,
}

impl TorsoView {
    /// The whole torso is in view.
    pub fn full(&self) -> bool {
        self.visible == self.of
    }

    /// None of it is.
    pub fn none(&self) -> bool {
        self.visible == 0
    }
}

/// Which of the posed torso joints of `pose` the camera `world_to_camera` with `intrinsics`
/// sees within `min_depth_m..=max_depth_m` (occlusion is not considered).
pub fn torso_in_view(
    body: &ShapedBody,
    pose: &Pose,
    world_to_camera: &Affine3A,
    intrinsics: &Intrinsics,
    depth_range_m: (f32, f32),
) -> TorsoView {
    const TORSO: [usize; 4] = [bone::HIPS, bone::SPINE1, bone::NECK, bone::HEAD];
    let t = body.skeleton.forward(pose);
    let (w, h) = (intrinsics.width as f32, intrinsics.height as f32);
    let visible = TORSO
        .iter()
        .filter(|&&b| {
            let c = world_to_camera.transform_point3(t.heads[b]);
            let in_range = c.z >= depth_range_m.0 && c.z <= depth_range_m.1;
            in_range
                && intrinsics
                    .project(c)
                    .is_some_and(|uv| uv.x >= 0.0 && uv.x < w && uv.y >= 0.0 && uv.y < h)
        })
        .count() as u8;
    TorsoView {
        visible,
        of: TORSO.len() as u8,
    }
}

/// The placed pose of a motion at time `t` (clamped to the clip).
pub fn placed_pose(body: &ShapedBody, motion: &Motion, placement: &Placement, t: f32) -> Pose {
    let mut pose = motion.sample(t).unwrap_or_default();
    placement.apply(body.skeleton.heads[bone::HIPS], &mut pose);
    pose
}

/// Frame ranges of a sorted list of frame indices, written `3–7, 12, 20–21`.
pub fn frame_ranges(frames: &[u32]) -> String {
    let mut out = Vec::new();
    let mut i = 0;
    while i < frames.len() {
        let start = frames[i];
        let mut end = start;
        while i + 1 < frames.len() && frames[i + 1] == end + 1 {
            i += 1;
            end = frames[i];
        }
        out.push(if start == end {
            start.to_string()
        } else {
            format!("{start}–{end}")
        });
        i += 1;
    }
    out.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges_join_runs() {
        assert_eq!(frame_ranges(&[]), "");
        assert_eq!(frame_ranges(&[4]), "4");
        assert_eq!(frame_ranges(&[0, 1, 2, 5, 7, 8]), "0–2, 5, 7–8");
    }

    #[test]
    fn a_placement_moves_the_posed_root_rigidly() {
        let root_rest = Vec3::new(0.02, 0.9, -0.01);
        let mut pose = Pose::rest();
        pose.root_translation = Vec3::new(2.0, 0.05, -3.0);
        let before = root_rest + pose.root_translation;
        let p = Placement {
            from: Vec3::new(2.0, 0.0, -3.0),
            to: Vec3::new(0.01, 0.0, -0.02),
            yaw: std::f32::consts::FRAC_PI_2,
        };
        p.apply(root_rest, &mut pose);
        let after = root_rest + pose.root_translation;
        let expect = Quat::from_rotation_y(p.yaw) * (before - p.from) + p.to;
        assert!((after - expect).length() < 1e-5, "{after} vs {expect}");
        let q = Quat::from_rotation_y(p.yaw);
        assert!(
            pose.rotations[0].dot(q).abs() > 1.0 - 1e-6,
            "root turned by the yaw: {}",
            pose.rotations[0]
        );
    }
}
