//! A body pose: root translation plus one local rotation per bone.

use glam::{Quat, Vec3};

use super::skeleton::{BONE_PARENTS, NUM_BONES};

/// A pose of the `cmu_mb` skeleton.
///
/// Pose space is the template frame: Y up, the body **facing +Z**, its left on +X. With
/// `root_translation = 0` and every rotation the identity the body stands in its rest pose, feet
/// on y = 0, pelvis above the origin.
#[derive(Clone, Debug, PartialEq)]
pub struct Pose {
    /// Displacement of the root joint (pelvis) from its rest position, metres.
    pub root_translation: Vec3,
    /// Local rotation of each bone relative to its parent's posed frame, in
    /// [`super::BONE_NAMES`] order (bone frames are aligned with the template axes at rest).
    pub rotations: Vec<Quat>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::rest()
    }
}

impl Pose {
    /// The rest pose: no translation, identity rotations.
    pub fn rest() -> Self {
        Self {
            root_translation: Vec3::ZERO,
            rotations: vec![Quat::IDENTITY; NUM_BONES],
        }
    }

    /// The pose whose bones end up with the given global rotations: `L_b = Q_parent⁻¹ · Q_b`.
    pub fn from_global_rotations(globals: &[Quat; NUM_BONES], root_translation: Vec3) -> Self {
        let rotations = (0..NUM_BONES)
            .map(|b| match BONE_PARENTS[b] {
                Some(p) => (globals[p].inverse() * globals[b]).normalize(),
                None => globals[b].normalize(),
            })
            .collect();
        Self {
            root_translation,
            rotations,
        }
    }

    /// Global rotation of every bone (`Q_b = Q_parent · L_b`); missing rotations are identities.
    pub fn global_rotations(&self) -> [Quat; NUM_BONES] {
        let mut g = [Quat::IDENTITY; NUM_BONES];
        for b in 0..NUM_BONES {
            let local = self.rotations.get(b).copied().unwrap_or(Quat::IDENTITY);
            g[b] = match BONE_PARENTS[b] {
                Some(p) => (g[p] * local).normalize(),
                None => local.normalize(),
            };
        }
        g
    }

    /// Interpolates two poses (linear translation, per-bone slerp), `t` in [0, 1].
    pub fn interpolate(&self, other: &Pose, t: f32) -> Pose {
        let n = self.rotations.len().max(other.rotations.len());
        let get = |p: &Pose, b: usize| p.rotations.get(b).copied().unwrap_or(Quat::IDENTITY);
        Pose {
            root_translation: self.root_translation.lerp(other.root_translation, t),
            rotations: (0..n)
                .map(|b| get(self, b).slerp(get(other, b), t))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globals_round_trip_through_locals() {
        let mut g = [Quat::IDENTITY; NUM_BONES];
        for (b, q) in g.iter_mut().enumerate() {
            *q = Quat::from_euler(glam::EulerRot::ZYX, 0.1 * b as f32, -0.05 * b as f32, 0.3);
        }
        let pose = Pose::from_global_rotations(&g, Vec3::X);
        let back = pose.global_rotations();
        for b in 0..NUM_BONES {
            assert!(back[b].angle_between(g[b]) < 2e-3, "bone {b}");
        }
    }
}
