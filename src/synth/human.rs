//! The human in front of the virtual Kinect: a shaped MakeHuman body driven by a motion,
//! dressed in clothing-like colours per body part.

use super::framing::{placed_pose, Placement};
use super::recording::{FramePose, FrameSource};
use crate::body::{BodyModel, Motion, Pose, ShapedBody};
use glam::Vec3;

/// Skin, shirt, trousers and shoes: the colours the RGB image dresses the body parts in.
const SKIN: [u8; 3] = [214, 168, 136];
const SHIRT: [u8; 3] = [46, 112, 160];
const TROUSERS: [u8; 3] = [58, 60, 84];
const SHOES: [u8; 3] = [36, 32, 30];
const HAIR_FALLBACK: [u8; 3] = SKIN;

/// Clothing colour of a body part, by the part names of [`crate::body::parts::PART_NAMES`]:
/// a short-sleeved shirt over chest, abdomen, shoulders and upper arms, trousers from the
/// pelvis to the shins, shoes on the feet, skin elsewhere.
pub fn part_colour(part_name: &str) -> [u8; 3] {
    let n = part_name;
    if n.contains("foot") {
        SHOES
    } else if n.contains("thigh") || n.contains("shin") || n.contains("pelvis") {
        TROUSERS
    } else if n.contains("chest")
        || n.contains("abdomen")
        || n.contains("shoulder")
        || n.contains("upper_arm")
    {
        SHIRT
    } else if n.contains("head")
        || n.contains("neck")
        || n.contains("hand")
        || n.contains("forearm")
    {
        SKIN
    } else {
        HAIR_FALLBACK
    }
}

/// One colour per full-mesh triangle: the [`part_colour`] of the part most of its vertices
/// belong to (its first vertex's part when all three differ).
pub fn triangle_colours(model: &BodyModel) -> Vec<[u8; 3]> {
    let labels = model.part_labels();
    let names = model.part_names();
    let colour_of = |v: u32| {
        labels
            .get(v as usize)
            .and_then(|&l| names.get(l as usize))
            .map_or(SKIN, |n| part_colour(n))
    };
    model
        .triangles()
        .iter()
        .map(|&[a, b, c]| {
            let (ca, cb, cc) = (colour_of(a), colour_of(b), colour_of(c));
            if cb == cc && cb != ca {
                cb
            } else {
                ca
            }
        })
        .collect()
}

/// A shaped body playing a motion, resampled at `fps` from `start_s` on.
#[derive(Debug, Clone, Copy)]
pub struct MotionSource<'a> {
    /// The body.
    pub body: &'a ShapedBody,
    /// Its motion.
    pub motion: &'a Motion,
    /// Output frame rate.
    pub fps: f32,
    /// Motion time of frame 0, seconds.
    pub start_s: f32,
    /// Where the subject is put in the world ([`Placement::facing_camera`] frames it).
    pub placement: Placement,
}

impl MotionSource<'_> {
    /// Frames available from `start_s` to the end of the motion at `fps`.
    pub fn available_frames(&self) -> usize {
        if self.motion.is_empty() || self.fps.is_nan() || self.fps <= 0.0 || self.motion.fps <= 0.0
        {
            return 0;
        }
        let last_t = (self.motion.len() - 1) as f32 / self.motion.fps;
        let span = last_t - self.start_s;
        if span < 0.0 {
            0
        } else {
            (span * self.fps + 1e-3).floor() as usize + 1
        }
    }

    /// The placed pose of frame `index`.
    pub fn placed_pose(&self, index: usize) -> Pose {
        let t = self.start_s + index as f32 / self.fps;
        placed_pose(self.body, self.motion, &self.placement, t)
    }
}

impl FrameSource for MotionSource<'_> {
    fn frame_count(&self) -> usize {
        self.available_frames()
    }

    fn pose(&self, index: usize, vertices: &mut Vec<Vec3>) -> FramePose {
        let pose = self.placed_pose(index);
        self.body.pose_into(&pose, vertices);
        FramePose {
            root_translation: pose.root_translation,
            rotations: pose.rotations,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_get_clothing_colours() {
        assert_eq!(part_colour("left_foot"), SHOES);
        assert_eq!(part_colour("right_thigh"), TROUSERS);
        assert_eq!(part_colour("chest"), SHIRT);
        assert_eq!(part_colour("left_upper_arm"), SHIRT);
        assert_eq!(part_colour("right_forearm"), SKIN);
        assert_eq!(part_colour("head"), SKIN);
    }
}
