//! Linear blend skinning: `v' = Σ_k w_k (Q_{b_k} (v − h_{b_k}) + h'_{b_k})`.

use glam::{Mat3A, Vec3, Vec3A};

use super::skeleton::{BoneTransforms, Skeleton, NUM_BONES};

/// Skin weights: up to four bones per vertex, weights summing to one.
#[derive(Clone, Debug, PartialEq)]
pub struct Skin {
    /// Bone indices per vertex ([`super::BONE_NAMES`] order); unused slots carry weight 0.
    pub bones: Vec<[u8; 4]>,
    /// Weights per vertex, summing to 1.
    pub weights: Vec<[f32; 4]>,
}

// The 5-bit mask in `Skin::apply` relies on this.
const _: () = assert!(NUM_BONES <= 32);

/// One bone's skinning transform `x ↦ R x + t`, columns kept separate for the blend.
#[derive(Clone, Copy)]
struct Blend {
    x: Vec3A,
    y: Vec3A,
    z: Vec3A,
    t: Vec3A,
}

impl Skin {
    /// Dominant (largest-weight) bone of every vertex.
    pub fn dominant_bones(&self) -> Vec<u8> {
        self.bones
            .iter()
            .zip(&self.weights)
            .map(|(b, w)| {
                let k = (0..4).fold(0, |best, k| if w[k] > w[best] { k } else { best });
                b[k]
            })
            .collect()
    }

    /// Skins `rest` with the posed bone transforms into `out` (resized to `rest.len()`).
    /// Vertices beyond the skin's length are copied unchanged.
    pub fn apply(
        &self,
        skeleton: &Skeleton,
        transforms: &BoneTransforms,
        rest: &[Vec3],
        out: &mut Vec<Vec3>,
    ) {
        // One spare slot so that a bone index masked to 5 bits is always in range.
        let mut blends = [Blend {
            x: Vec3A::X,
            y: Vec3A::Y,
            z: Vec3A::Z,
            t: Vec3A::ZERO,
        }; 32];
        let bones = skeleton.heads.len().min(NUM_BONES);
        for (b, blend) in blends.iter_mut().enumerate().take(bones) {
            let r = Mat3A::from_quat(transforms.rotations[b]);
            let t = Vec3A::from(transforms.heads[b]) - r * Vec3A::from(skeleton.heads[b]);
            *blend = Blend {
                x: r.x_axis,
                y: r.y_axis,
                z: r.z_axis,
                t,
            };
        }
        let n = rest.len().min(self.bones.len()).min(self.weights.len());
        out.clear();
        out.resize(n, Vec3::ZERO);
        for (((o, v), b), w) in out.iter_mut().zip(rest).zip(&self.bones).zip(&self.weights) {
            // Bone indices were validated at load (< NUM_BONES ≤ 32); the mask keeps the
            // lookups free of bounds checks.
            let m0 = &blends[(b[0] & 31) as usize];
            let m1 = &blends[(b[1] & 31) as usize];
            let m2 = &blends[(b[2] & 31) as usize];
            let m3 = &blends[(b[3] & 31) as usize];
            let x = m0.x * w[0] + m1.x * w[1] + m2.x * w[2] + m3.x * w[3];
            let y = m0.y * w[0] + m1.y * w[1] + m2.y * w[2] + m3.y * w[3];
            let z = m0.z * w[0] + m1.z * w[1] + m2.z * w[2] + m3.z * w[3];
            let t = m0.t * w[0] + m1.t * w[1] + m2.t * w[2] + m3.t * w[3];
            *o = Vec3::from(x * v.x + y * v.y + z * v.z + t);
        }
        out.extend_from_slice(&rest[n..]);
    }
}
