//! Body-part segmentation: each vertex's dominant skinning bone, merged into 19 parts.
//!
//! The deformation basis (docs/design.md §3) rejects node supports that span different parts, so the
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

/// Reassigns small islands of a part label (connected components of fewer than `min_size`
/// vertices that are not their label's largest) to the label most of their neighbours carry,
/// so that every part is one connected patch. Returns the number of vertices relabelled.
pub fn merge_islands(labels: &mut [u8], triangles: &[[u32; 3]], min_size: usize) -> usize {
    let n = labels.len();
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
            if a < n && b < n {
                adj[a].push(b as u32);
                adj[b].push(a as u32);
            }
        }
    }
    let mut changed = 0;
    for _ in 0..8 {
        let mut comp = vec![u32::MAX; n];
        let mut comps: Vec<Vec<u32>> = Vec::new();
        for s in 0..n {
            if comp[s] != u32::MAX {
                continue;
            }
            let id = comps.len() as u32;
            let mut members = vec![s as u32];
            comp[s] = id;
            let mut i = 0;
            while i < members.len() {
                let v = members[i] as usize;
                i += 1;
                for &u in &adj[v] {
                    if comp[u as usize] == u32::MAX && labels[u as usize] == labels[s] {
                        comp[u as usize] = id;
                        members.push(u);
                    }
                }
            }
            comps.push(members);
        }
        let mut largest = [0usize; 256];
        for c in &comps {
            let l = labels[c[0] as usize] as usize;
            largest[l] = largest[l].max(c.len());
        }
        let mut any = false;
        for c in &comps {
            let l = labels[c[0] as usize];
            if c.len() >= min_size || c.len() == largest[l as usize] {
                continue;
            }
            let mut votes = [0usize; 256];
            for &v in c {
                for &u in &adj[v as usize] {
                    if labels[u as usize] != l {
                        votes[labels[u as usize] as usize] += 1;
                    }
                }
            }
            let best = (0..256).max_by_key(|&k| (votes[k], std::cmp::Reverse(k)));
            if let Some(b) = best.filter(|&b| votes[b] > 0) {
                for &v in c {
                    labels[v as usize] = b as u8;
                }
                changed += c.len();
                any = true;
            }
        }
        if !any {
            break;
        }
    }
    changed
}

/// Part labels of all bones.
pub fn bone_parts() -> [u8; NUM_BONES] {
    std::array::from_fn(part_of_bone)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn islands_join_their_surroundings() {
        // A strip of quads: top row 0..=10, bottom row 11..=21.
        let mut tris = Vec::new();
        for i in 0..10u32 {
            tris.push([i, i + 11, i + 12]);
            tris.push([i, i + 12, i + 1]);
        }
        let mut labels = vec![0u8; 22];
        for v in [0, 1, 11, 12] {
            labels[v] = 1; // part 1's main patch
        }
        labels[5] = 1; // and a stray island of part 1 inside part 0
        labels[16] = 1;
        for v in [8, 9, 10, 19, 20, 21] {
            labels[v] = 2;
        }
        let changed = merge_islands(&mut labels, &tris, 3);
        assert_eq!(changed, 2);
        assert_eq!((labels[5], labels[16]), (0, 0));
        assert_eq!((labels[0], labels[12], labels[20]), (1, 1, 2));
        assert_eq!(merge_islands(&mut labels, &tris, 3), 0, "stable");
    }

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
