//! Motions: sequences of [`Pose`]s, and the built-in procedural ones.
//!
//! The built-in motions are written here from smooth envelopes (`sin²` bumps and smoothsteps,
//! so poses and velocities are continuous and every motion starts and ends at rest):
//! - `arms`: both arms raise sideways overhead and back, then the right arm waves;
//! - `squat`: two squats with the torso leaning and the arms reaching forward for balance;
//! - `twist`: the torso twists left and right, head steadier, arms slightly lifted;
//! - `step-turn`: steps turning the body 90° to its left, then back (eight steps).
//!
//! Poses live in the template frame: the body faces +Z at rest; turning "left" is positive yaw
//! about +Y (from +Z towards +X). Feet are planted: per frame the root is moved so that the
//! stance foot (or the midpoint of both) keeps its floor position and the lowest contact point
//! touches y = 0.

use std::sync::OnceLock;

use glam::{Quat, Vec2, Vec3};

use super::pose::Pose;
use super::skeleton::{bone, BoneTransforms, Skeleton, BONE_PARENTS, NUM_BONES};
use super::{BodyModel, ShapeParams};

/// A motion: poses sampled at a fixed rate.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// Frames per second.
    pub fps: f32,
    /// One pose per frame.
    pub frames: Vec<Pose>,
}

impl Motion {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True without frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Duration in seconds (frames / fps).
    pub fn duration(&self) -> f32 {
        if self.fps > 0.0 {
            self.frames.len() as f32 / self.fps
        } else {
            0.0
        }
    }

    /// The pose at time `t` seconds, interpolated between frames and clamped to the clip;
    /// `None` for an empty motion.
    pub fn sample(&self, t: f32) -> Option<Pose> {
        let last = self.frames.len().checked_sub(1)?;
        let x = (t * self.fps).clamp(0.0, last as f32);
        let i = (x.floor() as usize).min(last);
        let j = (i + 1).min(last);
        Some(self.frames[i].interpolate(&self.frames[j], x - i as f32))
    }
}

/// Longest motion [`procedural`] generates, in frames (over 9 hours at 30 fps).
const MAX_FRAMES: f32 = 1e6;

/// Names accepted by [`builtin`] and [`procedural`].
pub const BUILTIN_NAMES: &[&str] = &["arms", "squat", "twist", "step-turn"];

/// Default duration of a built-in motion, seconds.
pub fn default_duration(name: &str) -> Option<f32> {
    Some(match name {
        "arms" => 8.0,
        "squat" => 5.0,
        "twist" => 5.0,
        "step-turn" => 8.0,
        _ => return None,
    })
}

/// A built-in motion at its default duration and 30 fps, feet planted for the default body.
pub fn builtin(name: &str) -> Option<Motion> {
    static DEFAULT_SKELETON: OnceLock<Option<Skeleton>> = OnceLock::new();
    let skeleton = DEFAULT_SKELETON.get_or_init(|| {
        BodyModel::load_default()
            .ok()
            .map(|m| m.shape(&ShapeParams::default()).skeleton)
    });
    let duration = default_duration(name)?;
    match skeleton {
        Some(s) => procedural(name, duration, 30.0, s),
        None => {
            let (frames, _) = generate(name, duration, 30.0)?;
            Some(Motion { fps: 30.0, frames })
        }
    }
}

/// A built-in motion with the given duration (s) and rate (fps), feet planted for `skeleton`.
/// `None` for an unknown name, a non-positive duration or rate, or over a million frames.
pub fn procedural(name: &str, duration: f32, fps: f32, skeleton: &Skeleton) -> Option<Motion> {
    let (mut frames, anchors) = generate(name, duration, fps)?;
    plant(&mut frames, &anchors, skeleton);
    Some(Motion { fps, frames })
}

/// Which foot holds its floor position in a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Anchor {
    Both,
    Left,
    Right,
}

/// `sin²` bump: 0 outside [a, b], rising smoothly to 1 at the middle.
fn bump(s: f32, a: f32, b: f32) -> f32 {
    if s <= a || s >= b {
        0.0
    } else {
        let x = std::f32::consts::PI * (s - a) / (b - a);
        x.sin().powi(2)
    }
}

/// Smoothstep from 0 at `a` to 1 at `b`.
fn ramp(s: f32, a: f32, b: f32) -> f32 {
    let x = ((s - a) / (b - a)).clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Plateau: rises over [a, b], holds, falls over [c, d].
fn plateau(s: f32, a: f32, b: f32, c: f32, d: f32) -> f32 {
    ramp(s, a, b) * (1.0 - ramp(s, c, d))
}

fn rx(deg: f32) -> Quat {
    Quat::from_rotation_x(deg.to_radians())
}
fn ry(deg: f32) -> Quat {
    Quat::from_rotation_y(deg.to_radians())
}
fn rz(deg: f32) -> Quat {
    Quat::from_rotation_z(deg.to_radians())
}

/// Local rotations plus optional global overrides, resolved to a pose.
struct Builder {
    local: [Quat; NUM_BONES],
    global: [Option<Quat>; NUM_BONES],
}

impl Builder {
    fn new() -> Self {
        Self {
            local: [Quat::IDENTITY; NUM_BONES],
            global: [None; NUM_BONES],
        }
    }

    fn pose(&self) -> Pose {
        let mut g = [Quat::IDENTITY; NUM_BONES];
        for b in 0..NUM_BONES {
            g[b] = match (self.global[b], BONE_PARENTS[b]) {
                (Some(q), _) => q,
                (None, Some(p)) => g[p] * self.local[b],
                (None, None) => self.local[b],
            };
        }
        Pose::from_global_rotations(&g, Vec3::ZERO)
    }
}

fn generate(name: &str, duration: f32, fps: f32) -> Option<(Vec<Pose>, Vec<Anchor>)> {
    if !(duration > 0.0 && fps > 0.0 && duration * fps <= MAX_FRAMES) {
        return None;
    }
    let n = ((duration * fps).round() as usize).max(1);
    let frame: fn(f32, f32) -> (Pose, Anchor) = match name {
        "arms" => arms,
        "squat" => squat,
        "twist" => twist,
        "step-turn" => step_turn,
        _ => return None,
    };
    let (frames, anchors) = (0..n)
        .map(|i| {
            let t = i as f32 / fps;
            frame(t / duration, t)
        })
        .unzip();
    Some((frames, anchors))
}

/// Arms: a sideways raise overhead with both arms, then a right-hand wave.
fn arms(s: f32, t: f32) -> (Pose, Anchor) {
    let mut p = Builder::new();
    let up = bump(s, 0.02, 0.47);
    // From the A-pose (≈ −50°) to ≈ 70° above horizontal, in the frontal plane.
    p.local[bone::L_ARM] = rz(120.0 * up);
    p.local[bone::R_ARM] = rz(-120.0 * up);
    p.local[bone::L_FORE_ARM] = rz(15.0 * up);
    p.local[bone::R_FORE_ARM] = rz(-15.0 * up);
    let wave = plateau(s, 0.5, 0.66, 0.83, 0.99);
    // Right upper arm to 30° above horizontal, forearm up, waving at 1.2 Hz.
    let swing = 20.0 * (std::f32::consts::TAU * 1.2 * t).sin();
    p.local[bone::R_ARM] *= rz(-80.0 * wave);
    p.local[bone::R_FORE_ARM] *= rz(-(70.0 + swing) * wave);
    p.local[bone::R_HAND] = rz(-0.5 * swing * wave);
    p.local[bone::NECK1] = ry(-12.0 * wave) * rx(-5.0 * up);
    (p.pose(), Anchor::Both)
}

/// Squat: two squats, hips back and down, torso forward, arms forward.
fn squat(s: f32, _t: f32) -> (Pose, Anchor) {
    let mut p = Builder::new();
    let d = bump(s, 0.04, 0.48) + bump(s, 0.52, 0.96);
    let (thigh, shin, lean) = (85.0 * d, 35.0 * d, 30.0 * d);
    p.local[bone::HIPS] = rx(lean);
    p.local[bone::NECK] = rx(-0.6 * lean);
    for (up, leg, foot) in [
        (bone::L_UP_LEG, bone::L_LEG, bone::L_FOOT),
        (bone::R_UP_LEG, bone::R_LEG, bone::R_FOOT),
    ] {
        p.global[up] = Some(rx(-thigh));
        p.global[leg] = Some(rx(shin));
        p.global[foot] = Some(Quat::IDENTITY);
    }
    // Arms reach forward, a little below horizontal and slightly apart: turn the nominal
    // A-pose direction onto that, partially with the squat depth.
    let (c, sn) = (50f32.to_radians().cos(), 50f32.to_radians().sin());
    for (arm, x) in [(bone::L_ARM, 1.0), (bone::R_ARM, -1.0)] {
        let from = Vec3::new(x * c, -sn, 0.0);
        let to = Vec3::new(x * 0.25, -0.2, 1.0).normalize();
        p.global[arm] = Some(Quat::IDENTITY.slerp(Quat::from_rotation_arc(from, to), d));
    }
    (p.pose(), Anchor::Both)
}

/// Twist: torso yaw ±40° twice, spread over the spine, head counter-turning a little.
fn twist(s: f32, _t: f32) -> (Pose, Anchor) {
    let mut p = Builder::new();
    let env = plateau(s, 0.0, 0.12, 0.88, 1.0);
    let yaw = 40.0 * env * (std::f32::consts::TAU * 2.0 * s).sin();
    p.local[bone::LOWER_BACK] = ry(0.3 * yaw);
    p.local[bone::SPINE] = ry(0.35 * yaw);
    p.local[bone::SPINE1] = ry(0.35 * yaw);
    p.local[bone::NECK1] = ry(-0.3 * yaw);
    let lift = 20.0 * env;
    p.local[bone::L_ARM] = rz(lift);
    p.local[bone::R_ARM] = rz(-lift);
    p.local[bone::L_FORE_ARM] = rx(-30.0 * env);
    p.local[bone::R_FORE_ARM] = rx(-30.0 * env);
    (p.pose(), Anchor::Both)
}

/// Pelvis yaw after each step of `step-turn` (degrees, positive = to the body's left).
const STEP_YAW: [f32; 8] = [30.0, 60.0, 90.0, 90.0, 60.0, 30.0, 0.0, 0.0];
/// Which foot swings in each step (true = left): open with the leading foot, close with the
/// other, so the stance foot never lags the pelvis by more than one step.
const STEP_LEFT: [bool; 8] = [true, false, true, false, false, true, false, true];

/// Step-turn: three steps turning 90° to the left, a closing step, three back, a closing step.
fn step_turn(s: f32, _t: f32) -> (Pose, Anchor) {
    let n = STEP_YAW.len();
    let (start, end) = (0.05, 0.95);
    let u_all = ((s - start) / (end - start)).clamp(0.0, 1.0) * n as f32;
    let k = (u_all.floor() as usize).min(n - 1);
    let u = u_all - k as f32;
    // Replay the earlier steps: each swing foot ends at that step's pelvis yaw.
    let mut feet = [0.0f32, 0.0]; // left, right
    let mut pelvis0 = 0.0;
    for j in 0..k {
        feet[usize::from(!STEP_LEFT[j])] = STEP_YAW[j];
        pelvis0 = STEP_YAW[j];
    }
    let e = ramp(u, 0.0, 1.0);
    let yaw = pelvis0 + (STEP_YAW[k] - pelvis0) * e;
    let sw = usize::from(!STEP_LEFT[k]);
    feet[sw] += (STEP_YAW[k] - feet[sw]) * e;
    let lift = bump(u, 0.0, 1.0);
    let mut p = Builder::new();
    p.local[bone::HIPS] = ry(yaw);
    for (side, up, leg, foot) in [
        (0, bone::L_UP_LEG, bone::L_LEG, bone::L_FOOT),
        (1, bone::R_UP_LEG, bone::R_LEG, bone::R_FOOT),
    ] {
        let (hip, knee, toe) = if side == sw {
            (30.0 * lift, 55.0 * lift, 10.0 * lift)
        } else {
            (0.0, 0.0, 0.0)
        };
        let fy = ry(feet[side]);
        p.global[up] = Some(fy * rx(-hip));
        p.global[leg] = Some(fy * rx(knee - hip));
        p.global[foot] = Some(fy * rx(-toe));
    }
    let anchor = match (lift > 0.0, sw) {
        (false, _) => Anchor::Both,
        (true, 0) => Anchor::Right,
        (true, _) => Anchor::Left,
    };
    (p.pose(), anchor)
}

/// Moves each frame's root so that the anchored foot (ankle) keeps its floor position and the
/// lowest contact point touches y = 0.
fn plant(frames: &mut [Pose], anchors: &[Anchor], skeleton: &Skeleton) {
    if skeleton.len() != NUM_BONES || skeleton.heads.len() != NUM_BONES {
        return;
    }
    let ankle = |t: &BoneTransforms, a: Anchor| -> Vec2 {
        let p = match a {
            Anchor::Both => 0.5 * (t.heads[bone::L_FOOT] + t.heads[bone::R_FOOT]),
            Anchor::Left => t.heads[bone::L_FOOT],
            Anchor::Right => t.heads[bone::R_FOOT],
        };
        Vec2::new(p.x, p.z)
    };
    let rest = skeleton.forward(&Pose::rest());
    let mut held = (Anchor::Both, ankle(&rest, Anchor::Both));
    let mut prev: Option<BoneTransforms> = None;
    let mut t = BoneTransforms::default();
    for (pose, &a) in frames.iter_mut().zip(anchors) {
        if a != held.0 {
            // Switching feet: the new anchor holds wherever it stood in the previous frame.
            let at = prev
                .as_ref()
                .map_or_else(|| ankle(&rest, a), |p| ankle(p, a));
            held = (a, at);
        }
        skeleton.forward_into(pose, &mut t);
        let d = held.1 - ankle(&t, a);
        pose.root_translation.x += d.x;
        pose.root_translation.z += d.y;
        skeleton.forward_into(pose, &mut t);
        let low = skeleton.lowest_contact(&t);
        if low.is_finite() {
            pose.root_translation.y -= low;
        }
        skeleton.forward_into(pose, &mut t);
        prev = Some(t.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelopes_are_smooth_and_bounded() {
        for i in 0..=100 {
            let s = i as f32 / 100.0;
            for v in [
                bump(s, 0.2, 0.6),
                ramp(s, 0.1, 0.3),
                plateau(s, 0.1, 0.2, 0.7, 0.9),
            ] {
                assert!((0.0..=1.0).contains(&v));
            }
        }
        assert_eq!(bump(0.4, 0.2, 0.6), 1.0);
        assert_eq!(ramp(0.0, 0.1, 0.3), 0.0);
    }

    #[test]
    fn unknown_or_degenerate_requests_give_none() {
        assert!(generate("moonwalk", 1.0, 30.0).is_none());
        assert!(generate("arms", 0.0, 30.0).is_none());
        assert!(generate("arms", 1.0, f32::NAN).is_none());
        assert!(generate("arms", 1e9, 30.0).is_none());
        for name in BUILTIN_NAMES {
            let (f, a) = generate(name, 2.0, 10.0).unwrap();
            assert_eq!(f.len(), 20);
            assert_eq!(a.len(), 20);
        }
    }

    #[test]
    fn motions_start_at_rest() {
        for name in BUILTIN_NAMES {
            let (f, _) = generate(name, 4.0, 30.0).unwrap();
            for (b, q) in f[0].rotations.iter().enumerate() {
                assert!(q.angle_between(Quat::IDENTITY) < 1e-3, "{name} bone {b}");
            }
        }
    }
}
