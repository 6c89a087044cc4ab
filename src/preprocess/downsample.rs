//! Voxel downsampling to a target point count.
//!
//! The voxel edge is searched per frame: a surface of area A leaves about A/v² occupied
//! voxels of edge v, so the first guess is the previous frame's edge (or √(A/target) from
//! the pixel footprints), and each further pass rescales v by √(count/target), kept inside
//! the bracket of edges already known to give too many or too few voxels. A pass that
//! would produce far more voxels than wanted stops early. Each output point is the
//! centroid of its voxel (averaging Kinect noise); its source index is the member nearest
//! that centroid, and its colour the members' mean.

use super::voxel_map::{cell_of, pack, VoxelMap};
use glam::Vec3;

/// Voxel-edge passes per frame before settling for the closest count.
const MAX_PASSES: usize = 6;
/// A pass aborts once it holds this many times the wanted count.
const OVERFLOW_FACTOR: f32 = 2.0;
/// Occupied voxels per unit of (area / edge²) on a person: surfaces are seen obliquely, so a
/// little more than one.
const OBLIQUE_FACTOR: f32 = 1.3;

#[derive(Clone, Copy, Debug, Default)]
struct VoxelAcc {
    sum: Vec3,
    count: u32,
    rgb: [u32; 3],
    best_d2: f32,
    best: u32,
}

/// What one downsampling produced.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Downsampled {
    /// Voxel edge used, metres (0 when the input was already small enough to keep whole).
    pub voxel_m: f32,
    /// Voxelisation passes run.
    pub passes: usize,
}

/// The points to downsample.
pub struct DownsampleInput<'a> {
    /// All points (members index into this).
    pub points: &'a [Vec3],
    /// Indices of the points to downsample.
    pub members: &'a [u32],
    /// Optional colour per point of `points`.
    pub colors: Option<&'a [[u8; 3]]>,
    /// Estimated surface area of the members, m² (first guess of the voxel edge when no
    /// previous frame's is known); ≤ 0 when unknown.
    pub area_hint_m2: f32,
}

/// Where the result goes (cleared first).
pub struct DownsampleOutput<'a> {
    /// Voxel centroids.
    pub points: &'a mut Vec<Vec3>,
    /// Mean member colour per voxel, when the input had colours.
    pub colors: Option<&'a mut Vec<[u8; 3]>>,
    /// Index (into the input points) of the member nearest each centroid.
    pub source: &'a mut Vec<u32>,
}

/// Adaptive voxel grid with buffers kept across frames.
#[derive(Clone, Debug, Default)]
pub struct VoxelDownsampler {
    map: VoxelMap,
    acc: Vec<VoxelAcc>,
    member_voxel: Vec<u32>,
    last_voxel_m: Option<f32>,
}

impl VoxelDownsampler {
    /// Forgets the previous frame's voxel edge.
    pub fn reset(&mut self) {
        self.last_voxel_m = None;
    }

    /// One voxelisation at edge `v`; `None` when it would exceed `cap` voxels.
    fn pass(&mut self, input: &DownsampleInput, v: f32, cap: usize) -> Option<usize> {
        let inv = 1.0 / v;
        self.map.reset(cap);
        self.acc.clear();
        self.member_voxel.clear();
        // Members come in scan order, so runs of them share a voxel: skip the hash then.
        let (mut last_key, mut last_j) = (u64::MAX, 0u32);
        for &m in input.members {
            let p = input.points[m as usize];
            let key = pack(cell_of(p, inv));
            let j = if key == last_key {
                last_j
            } else {
                let (j, new) = self.map.get_or_insert(key)?;
                if new {
                    self.acc.push(VoxelAcc::default());
                }
                (last_key, last_j) = (key, j);
                j
            };
            let a = &mut self.acc[j as usize];
            a.sum += p;
            a.count += 1;
            self.member_voxel.push(j);
        }
        Some(self.acc.len())
    }

    /// Downsamples `input.members` to about `target` points (within ±`tolerance`, relative).
    pub fn run(
        &mut self,
        input: &DownsampleInput,
        target: usize,
        tolerance: f32,
        out: DownsampleOutput,
    ) -> Downsampled {
        let DownsampleOutput {
            points: out_points,
            colors: mut out_colors,
            source: out_source,
        } = out;
        out_points.clear();
        out_source.clear();
        if let Some(c) = out_colors.as_deref_mut() {
            c.clear();
        }
        let n = input.members.len();
        let target = target.max(1);
        let hi = (target as f32 * (1.0 + tolerance)).floor() as usize;
        let lo = (target as f32 * (1.0 - tolerance)).ceil() as usize;
        if n <= hi {
            // Already small enough: keep every point.
            for &m in input.members {
                out_points.push(input.points[m as usize]);
                out_source.push(m);
                if let (Some(c), Some(src)) = (out_colors.as_deref_mut(), input.colors) {
                    c.push(src[m as usize]);
                }
            }
            return Downsampled {
                voxel_m: 0.0,
                passes: 0,
            };
        }

        let cap = ((hi as f32 * OVERFLOW_FACTOR) as usize).max(hi + 1);
        let first_guess = if input.area_hint_m2 > 0.0 {
            (OBLIQUE_FACTOR * input.area_hint_m2 / target as f32).sqrt()
        } else {
            0.02
        };
        let mut v = self
            .last_voxel_m
            .filter(|v| v.is_finite() && *v > 0.0)
            .unwrap_or(first_guess)
            .max(1e-4);
        // Bracket: edges known to give too many (`too_fine`) or too few (`too_coarse`) voxels.
        let mut too_fine = 0.0f32;
        let mut too_coarse = f32::INFINITY;
        // Closest in-cap result so far: (|log ratio|, edge, count).
        let mut best: Option<(f32, f32, usize)> = None;
        let mut last: Option<(f32, usize)> = None;
        let mut passes = 0;
        for _ in 0..MAX_PASSES {
            passes += 1;
            let count = self.pass(input, v, cap);
            let ratio = match count {
                Some(c) => {
                    last = Some((v, c));
                    let err = (c as f32 / target as f32).ln().abs();
                    if best.is_none_or(|(e, _, _)| err < e) {
                        best = Some((err, v, c));
                    }
                    if (lo..=hi).contains(&c) {
                        break;
                    }
                    c as f32 / target as f32
                }
                None => {
                    last = None;
                    // At least OVERFLOW_FACTOR times too many.
                    2.0 * OVERFLOW_FACTOR
                }
            };
            if ratio > 1.0 {
                too_fine = too_fine.max(v);
            } else {
                too_coarse = too_coarse.min(v);
            }
            let mut next = v * ratio.sqrt();
            if next <= too_fine || next >= too_coarse {
                next = if too_coarse.is_finite() && too_fine > 0.0 {
                    (too_fine * too_coarse).sqrt()
                } else if too_coarse.is_finite() {
                    too_coarse * 0.7
                } else {
                    too_fine * 1.4
                };
            }
            v = next;
        }
        // Make sure the accumulators hold the best pass.
        let (voxel_m, count) = match (best, last) {
            (Some((_, bv, bc)), Some((lv, _))) if bv != lv => {
                self.pass(input, bv, bc.max(1));
                (bv, bc)
            }
            (Some((_, bv, bc)), None) => {
                self.pass(input, bv, bc.max(1));
                (bv, bc)
            }
            (_, Some((lv, lc))) => (lv, lc),
            (None, None) => {
                // Every pass overflowed (pathological spread): one last, unbounded try.
                let c = self.pass(input, v, n).unwrap_or(0);
                (v, c)
            }
        };
        self.last_voxel_m = Some(voxel_m);

        // Second pass: the member nearest each centroid, and the colour sums.
        for a in &mut self.acc[..count] {
            a.sum /= a.count.max(1) as f32;
            a.best_d2 = f32::INFINITY;
        }
        for (&m, &j) in input.members.iter().zip(&self.member_voxel) {
            let p = input.points[m as usize];
            let a = &mut self.acc[j as usize];
            let d2 = p.distance_squared(a.sum);
            if d2 < a.best_d2 {
                a.best_d2 = d2;
                a.best = m;
            }
            if let Some(src) = input.colors {
                let c = src[m as usize];
                a.rgb[0] += c[0] as u32;
                a.rgb[1] += c[1] as u32;
                a.rgb[2] += c[2] as u32;
            }
        }
        // More voxels than allowed even at the best edge: keep an even subset.
        let keep = count.min(hi);
        for (j, a) in self.acc[..count].iter().enumerate() {
            if keep < count && (j * keep) / count == ((j + 1) * keep) / count {
                continue;
            }
            out_points.push(a.sum);
            out_source.push(a.best);
            if let (Some(c), true) = (out_colors.as_deref_mut(), input.colors.is_some()) {
                let k = a.count.max(1);
                c.push([
                    (a.rgb[0] / k) as u8,
                    (a.rgb[1] / k) as u8,
                    (a.rgb[2] / k) as u8,
                ]);
            }
        }
        Downsampled { voxel_m, passes }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::SmallRng;
    use rand::{Rng, SeedableRng};

    /// A dense, noisy curved sheet (a half cylinder, like a torso seen from the front).
    fn sheet(n: usize) -> Vec<Vec3> {
        let mut rng = SmallRng::seed_from_u64(3);
        (0..n)
            .map(|_| {
                let a = rng.random_range(-1.4..1.4f32);
                let y = rng.random_range(-0.5..0.5f32);
                Vec3::new(0.2 * a.sin(), y, 1.5 - 0.2 * a.cos())
                    + Vec3::splat(rng.random_range(-0.002..0.002))
            })
            .collect()
    }

    #[test]
    fn hits_target_count_within_tolerance() {
        let pts = sheet(80_000);
        let members: Vec<u32> = (0..pts.len() as u32).collect();
        let colors: Vec<[u8; 3]> = (0..pts.len()).map(|i| [(i % 256) as u8, 7, 200]).collect();
        let mut ds = VoxelDownsampler::default();
        for target in [500, 2000, 4000] {
            ds.reset();
            let (mut p, mut c, mut s) = (Vec::new(), Vec::new(), Vec::new());
            let r = ds.run(
                &DownsampleInput {
                    points: &pts,
                    members: &members,
                    colors: Some(&colors),
                    area_hint_m2: 0.0,
                },
                target,
                0.1,
                DownsampleOutput {
                    points: &mut p,
                    colors: Some(&mut c),
                    source: &mut s,
                },
            );
            let rel = (p.len() as f32 / target as f32 - 1.0).abs();
            assert!(
                rel <= 0.1,
                "target {target}: got {} points ({r:?})",
                p.len()
            );
            assert_eq!(c.len(), p.len());
            assert_eq!(s.len(), p.len());
            // Every output point is a voxel centroid: its nearest member lies in the same voxel.
            for (q, &src) in p.iter().zip(&s) {
                assert!(q.distance(pts[src as usize]) < r.voxel_m * 3f32.sqrt());
            }
            assert!(c.iter().all(|c| c[1] == 7 && c[2] == 200));
        }
    }

    #[test]
    fn warm_start_needs_one_pass() {
        let pts = sheet(40_000);
        let members: Vec<u32> = (0..pts.len() as u32).collect();
        let mut ds = VoxelDownsampler::default();
        let (mut p, mut s) = (Vec::new(), Vec::new());
        let mut run = |ds: &mut VoxelDownsampler| {
            ds.run(
                &DownsampleInput {
                    points: &pts,
                    members: &members,
                    colors: None,
                    area_hint_m2: 0.0,
                },
                3000,
                0.1,
                DownsampleOutput {
                    points: &mut p,
                    colors: None,
                    source: &mut s,
                },
            )
        };
        let first = run(&mut ds);
        let second = run(&mut ds);
        assert_eq!(second.passes, 1, "first {first:?}, second {second:?}");
        assert_eq!(first.voxel_m, second.voxel_m);
    }

    #[test]
    fn small_input_is_kept_whole() {
        let pts = sheet(100);
        let members: Vec<u32> = (0..100).collect();
        let (mut p, mut s) = (Vec::new(), Vec::new());
        let r = VoxelDownsampler::default().run(
            &DownsampleInput {
                points: &pts,
                members: &members,
                colors: None,
                area_hint_m2: 0.1,
            },
            3000,
            0.1,
            DownsampleOutput {
                points: &mut p,
                colors: None,
                source: &mut s,
            },
        );
        assert_eq!(p, pts);
        assert_eq!(r.voxel_m, 0.0);
    }
}
