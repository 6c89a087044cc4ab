//! Body-part segmentation: each vertex's dominant skinning bone, merged into 19 parts.
//!
//! The deformation basis (DESIGN §3) rejects node supports that span different parts, so the
//! parts follow the joints a body bends at: fingers, palm and thumb are one hand; toes join the
//! foot; the hip-offset bones join the pelvis; the two neck bones form the neck.

use super::skeleton::{bone, NUM_BONES};

/// Part names, indexed by part label.
pub const PART_NAMES: [&str; 19] = [
    "head",
    "neck",
    "chest",
    "abdomen",
    "pelvis",
    "left_shoulder",
    "left_upper_arm",
    "left_forearm",
    "left_hand",
    "right_shoulder",
    "right_upper_arm",
    "right_forearm",
    "right_hand",
    "left_thigh",
    "left_shin",
    "left_foot",
    "right_thigh",
    "right_shin",
    "right_foot",
];

/// Part label of a bone (index into [`PART_NAMES`]).
pub fn part_of_bone(b: usize) -> u8 {
    use bone::*;
    match b {
        HEAD => 0,
        NECK | NECK1 => 1,
        SPINE1 => 2,
        SPINE | LOWER_BACK => 3,
        HIPS | L_HIP_JOINT | R_HIP_JOINT => 4,
        L_SHOULDER => 5,
        L_ARM => 6,
        L_FORE_ARM => 7,
        L_HAND | L_FINGER_BASE | L_FINGERS | L_THUMB => 8,
        R_SHOULDER => 9,
        R_ARM => 10,
        R_FORE_ARM => 11,
        R_HAND | R_FINGER_BASE | R_FINGERS | R_THUMB => 12,
        L_UP_LEG => 13,
        L_LEG => 14,
        L_FOOT | L_TOE => 15,
        R_UP_LEG => 16,
        R_LEG => 17,
        R_FOOT | R_TOE => 18,
        _ => 4,
    }
}

/// Part labels of all bones.
pub fn bone_parts() -> [u8; NUM_BONES] {
    std::array::from_fn(part_of_bone)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_has_a_bone_and_sides_mirror() {
        let parts = bone_parts();
        for p in 0..PART_NAMES.len() as u8 {
            assert!(
                parts.contains(&p),
                "part {} has no bone",
                PART_NAMES[p as usize]
            );
        }
        for (b, name) in super::super::skeleton::BONE_NAMES.iter().enumerate() {
            let part = PART_NAMES[parts[b] as usize];
            if name.starts_with("Left") || name.starts_with("LT") || name.starts_with("LH") {
                assert!(
                    part.starts_with("left") || part == "pelvis",
                    "{name} → {part}"
                );
            }
            if name.starts_with("Right") || name.starts_with("RT") || name.starts_with("RH") {
                assert!(
                    part.starts_with("right") || part == "pelvis",
                    "{name} → {part}"
                );
            }
        }
    }
}
