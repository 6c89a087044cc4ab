//! The `cmu_mb` skeleton: bone table, rest joints and forward kinematics.
//!
//! Bones are numbered in a fixed topological order ([`BONE_NAMES`], parents before children), the
//! same for every shape, so motions written against the table work on any [`Skeleton`]. Bone
//! frames are aligned with the template-frame axes at rest; a bone's local rotation is relative
//! to its parent's (posed) frame, so with every rotation the identity the body stands in its rest
//! pose (MakeHuman's A-pose, arms about 50° below horizontal).

use glam::{Quat, Vec3};

use super::pose::Pose;

/// Number of bones in the `cmu_mb` rig.
pub const NUM_BONES: usize = 31;

/// Bone names, in the topological order every [`Pose`] uses.
pub const BONE_NAMES: [&str; NUM_BONES] = [
    "Hips",
    "LHipJoint",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
    "RHipJoint",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
    "LowerBack",
    "Spine",
    "Spine1",
    "Neck",
    "Neck1",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "LeftFingerBase",
    "LeftHandFinger1",
    "LThumb",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "RightFingerBase",
    "RightHandFinger1",
    "RThumb",
];

/// Parent of each bone of [`BONE_NAMES`] (`None` for the root, `Hips`).
pub const BONE_PARENTS: [Option<usize>; NUM_BONES] = [
    None,
    Some(bone::HIPS),
    Some(bone::L_HIP_JOINT),
    Some(bone::L_UP_LEG),
    Some(bone::L_LEG),
    Some(bone::L_FOOT),
    Some(bone::HIPS),
    Some(bone::R_HIP_JOINT),
    Some(bone::R_UP_LEG),
    Some(bone::R_LEG),
    Some(bone::R_FOOT),
    Some(bone::HIPS),
    Some(bone::LOWER_BACK),
    Some(bone::SPINE),
    Some(bone::SPINE1),
    Some(bone::NECK),
    Some(bone::NECK1),
    Some(bone::SPINE1),
    Some(bone::L_SHOULDER),
    Some(bone::L_ARM),
    Some(bone::L_FORE_ARM),
    Some(bone::L_HAND),
    Some(bone::L_FINGER_BASE),
    Some(bone::L_HAND),
    Some(bone::SPINE1),
    Some(bone::R_SHOULDER),
    Some(bone::R_ARM),
    Some(bone::R_FORE_ARM),
    Some(bone::R_HAND),
    Some(bone::R_FINGER_BASE),
    Some(bone::R_HAND),
];

/// Indices into [`BONE_NAMES`], for code that poses particular bones.
pub mod bone {
    /// Pelvis, the root.
    pub const HIPS: usize = 0;
    /// Pelvis → left hip joint offset.
    pub const L_HIP_JOINT: usize = 1;
    /// Left thigh.
    pub const L_UP_LEG: usize = 2;
    /// Left shin.
    pub const L_LEG: usize = 3;
    /// Left foot (ankle → toes).
    pub const L_FOOT: usize = 4;
    /// Left toes.
    pub const L_TOE: usize = 5;
    /// Pelvis → right hip joint offset.
    pub const R_HIP_JOINT: usize = 6;
    /// Right thigh.
    pub const R_UP_LEG: usize = 7;
    /// Right shin.
    pub const R_LEG: usize = 8;
    /// Right foot.
    pub const R_FOOT: usize = 9;
    /// Right toes.
    pub const R_TOE: usize = 10;
    /// Lower back.
    pub const LOWER_BACK: usize = 11;
    /// Middle spine.
    pub const SPINE: usize = 12;
    /// Upper spine (chest).
    pub const SPINE1: usize = 13;
    /// Lower neck.
    pub const NECK: usize = 14;
    /// Upper neck.
    pub const NECK1: usize = 15;
    /// Head.
    pub const HEAD: usize = 16;
    /// Left collar bone.
    pub const L_SHOULDER: usize = 17;
    /// Left upper arm.
    pub const L_ARM: usize = 18;
    /// Left forearm.
    pub const L_FORE_ARM: usize = 19;
    /// Left hand.
    pub const L_HAND: usize = 20;
    /// Left palm (knuckle line).
    pub const L_FINGER_BASE: usize = 21;
    /// Left fingers.
    pub const L_FINGERS: usize = 22;
    /// Left thumb.
    pub const L_THUMB: usize = 23;
    /// Right collar bone.
    pub const R_SHOULDER: usize = 24;
    /// Right upper arm.
    pub const R_ARM: usize = 25;
    /// Right forearm.
    pub const R_FORE_ARM: usize = 26;
    /// Right hand.
    pub const R_HAND: usize = 27;
    /// Right palm.
    pub const R_FINGER_BASE: usize = 28;
    /// Right fingers.
    pub const R_FINGERS: usize = 29;
    /// Right thumb.
    pub const R_THUMB: usize = 30;
}

/// A point of a foot, attached rigidly to its bone; the lowest one is what touches the floor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactPoint {
    /// Bone the point moves with.
    pub bone: usize,
    /// Rest position (template frame, metres).
    pub rest: Vec3,
}

/// The skeleton of one shaped body: bone table and rest joints (template frame, metres).
#[derive(Clone, Debug, PartialEq)]
pub struct Skeleton {
    /// Bone names ([`BONE_NAMES`]).
    pub names: Vec<String>,
    /// Parent of each bone (`None` for the root).
    pub parents: Vec<Option<usize>>,
    /// Rest position of each bone's head (its joint with the parent).
    pub heads: Vec<Vec3>,
    /// Rest position of each bone's tail.
    pub tails: Vec<Vec3>,
    /// Floor-contact points: the foot and toe vertices within 5 cm of the floor at rest (soles
    /// and lower sides).
    pub contacts: Vec<ContactPoint>,
}

/// Global (posed) bone transforms: rotation of each bone frame and position of each head.
#[derive(Clone, Debug, PartialEq)]
pub struct BoneTransforms {
    /// Global rotation of each bone (rest frame → posed frame).
    pub rotations: [Quat; NUM_BONES],
    /// Posed head position of each bone.
    pub heads: [Vec3; NUM_BONES],
}

impl Default for BoneTransforms {
    fn default() -> Self {
        Self {
            rotations: [Quat::IDENTITY; NUM_BONES],
            heads: [Vec3::ZERO; NUM_BONES],
        }
    }
}

impl BoneTransforms {
    /// Maps a rest-frame point rigidly attached to `bone` to its posed position (unchanged for
    /// a bone the skeleton does not have).
    #[inline]
    pub fn transform_point(&self, skeleton: &Skeleton, bone: usize, rest: Vec3) -> Vec3 {
        match (skeleton.heads.get(bone), self.rotations.get(bone)) {
            (Some(&h), Some(&q)) => q * (rest - h) + self.heads[bone],
            _ => rest,
        }
    }
}

impl Skeleton {
    /// Number of bones.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// True for a skeleton without bones.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Index of the bone called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Forward kinematics: global rotations `Q_b = Q_parent · L_b` and posed heads
    /// `h'_b = h'_parent + Q_parent (h_b − h_parent)`, root head `h_root + root_translation`.
    /// Missing rotations (a pose shorter than the skeleton) count as the identity.
    pub fn forward_into(&self, pose: &Pose, out: &mut BoneTransforms) {
        let n = self.heads.len().min(NUM_BONES);
        for b in 0..n {
            let local = pose.rotations.get(b).copied().unwrap_or(Quat::IDENTITY);
            match self.parents.get(b).copied().flatten() {
                Some(p) if p < b => {
                    let qp = out.rotations[p];
                    out.rotations[b] = (qp * local).normalize();
                    out.heads[b] = out.heads[p] + qp * (self.heads[b] - self.heads[p]);
                }
                _ => {
                    out.rotations[b] = local.normalize();
                    out.heads[b] = self.heads[b] + pose.root_translation;
                }
            }
        }
    }

    /// [`Skeleton::forward_into`] into a fresh value.
    pub fn forward(&self, pose: &Pose) -> BoneTransforms {
        let mut t = BoneTransforms::default();
        self.forward_into(pose, &mut t);
        t
    }

    /// Lowest posed contact point (y, metres) for transforms from [`Skeleton::forward`].
    pub fn lowest_contact(&self, transforms: &BoneTransforms) -> f32 {
        self.contacts
            .iter()
            .map(|s| transforms.transform_point(self, s.bone, s.rest).y)
            .fold(f32::INFINITY, f32::min)
    }

    /// Mean of the two legs' hip → knee → ankle lengths (metres); scales motion-capture paths.
    /// 0 for a skeleton without the leg bones.
    pub fn leg_length(&self) -> f32 {
        let leg = |up: usize, knee: usize, foot: usize| -> Option<f32> {
            let (a, b, c) = (
                self.heads.get(up)?,
                self.heads.get(knee)?,
                self.heads.get(foot)?,
            );
            Some(a.distance(*b) + b.distance(*c))
        };
        match (
            leg(bone::L_UP_LEG, bone::L_LEG, bone::L_FOOT),
            leg(bone::R_UP_LEG, bone::R_LEG, bone::R_FOOT),
        ) {
            (Some(l), Some(r)) => 0.5 * (l + r),
            _ => 0.0,
        }
    }

    /// Unit rest direction (head → tail) of a bone; `Vec3::Y` for a degenerate or missing bone.
    pub fn rest_direction(&self, b: usize) -> Vec3 {
        match (self.heads.get(b), self.tails.get(b)) {
            (Some(h), Some(t)) => (*t - *h).try_normalize().unwrap_or(Vec3::Y),
            _ => Vec3::Y,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bone_table_is_topological_and_consistent() {
        for (b, p) in BONE_PARENTS.iter().enumerate() {
            match p {
                None => assert_eq!(b, 0),
                Some(p) => assert!(*p < b, "{} before its parent", BONE_NAMES[b]),
            }
        }
        assert_eq!(BONE_NAMES[bone::L_FINGERS], "LeftHandFinger1");
        assert_eq!(BONE_NAMES[bone::R_THUMB], "RThumb");
        assert_eq!(BONE_NAMES[bone::HEAD], "Head");
    }
}
