//! BVH motion-capture import and retargeting onto the `cmu_mb` [`Skeleton`].
//!
//! Four naming families of the CMU conversions are understood (detected from the joint names,
//! not the file name):
//! - **MotionBuilder** (`mb_`): the rig's own names (`Hips`, `LeftUpLeg`, `LeftForeArm`, …; the
//!   fingers are `LFingers` or `LeftHandIndex1`), units 1/0.45 inch;
//! - **3dsMax** (`max_`): `LeftHip` = thigh, `LeftKnee`, `LeftAnkle`, `LeftCollar`,
//!   `LeftShoulder` = upper arm, `Chest`, `Chest2`, `lowerneck`, …; recognised by `LeftCollar`
//!   together with `LeftHip`; arms hang down in its zero pose;
//! - **Daz/Poser** (`daz_`): `hip`, `abdomen`, `chest`, `lCollar`, `lShldr`, `lThigh`, `lShin`,
//!   `lFoot`, finger joints, no toes; roughly centimetres;
//! - **ASF** (`asf_`): the original CMU ASF names as direct ASF/AMC→BVH converters write them
//!   (`hip`, `lhipjoint`, `lfemur`, `ltibia`, `lfoot`, `ltoes`, `lowerback`, `upperback`,
//!   `thorax`, `lowerneck`, `upperneck`, `head`, `lclavicle`, `lhumerus`, `lradius`, `lwrist`,
//!   `lhand`, `lfingers`, `lthumb`): the MotionBuilder skeleton under other names, same units,
//!   no added T-pose frame.
//!
//! All are Y up and face +Z like the template frame. Rotation channels are composed in file
//! order (`R = R_first · R_second · R_third`, degrees); global rotations `G_j = G_parent · R_j`.
//! The MotionBuilder and Daz files begin with an added T-pose frame, skipped by default (Daz
//! files also blend out of it over four more frames, skipped too).
//! Frames are decimated to the target rate (120 → 30 fps keeps every 4th frame).
//!
//! Retargeting (measured on these clips, see `shared/data/README.md`): every rig bone with a BVH
//! counterpart takes that joint's global rotation; bones without one keep their rest pose
//! relative to their parent. MakeHuman rests in an A-pose, the BVH skeletons in a T-pose (or
//! arms down), so **limb bones only** (thigh, shin, foot, upper arm, forearm, hand, fingers)
//! are first turned by the smallest rotation `C_b` taking the MakeHuman rest direction onto the
//! BVH rest direction: `Q_b = G_b · C_b`; trunk, hip-offset, collar, neck, head and toe bones take
//! `Q_b = G_b`. The root path follows the BVH hip-joint midpoint scaled by the leg-length ratio
//! (body / capture) horizontally; vertically the body's lowest ankle or toe base follows the
//! capture's (scaled), because thigh and shin proportions differ between the two skeletons and
//! hip height alone floats or sinks a bent leg by several centimetres. The path is centred on
//! x = z = 0 and the lowest foot point is put on y = 0 by
//! [`Floor::Rolling`] (the default: a slowly varying offset that removes the upward drift of some
//! captures; jumps and flips stay in the air) or [`Floor::Clip`] (one offset per clip). The body
//! then faces where the actor faced (the capture frame's +Z is the template's +Z).

use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};

use super::motion::Motion;
use super::pose::Pose;
use super::skeleton::{bone, BoneTransforms, Skeleton, NUM_BONES};

/// Errors of reading or retargeting a BVH file; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum BvhError {
    /// The file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Unexpected text in the hierarchy or motion header.
    #[error("{file}:{line}: expected {expected}, found {found:?}")]
    Syntax {
        /// File name.
        file: String,
        /// 1-based line.
        line: usize,
        /// What was expected.
        expected: String,
        /// What was there.
        found: String,
    },
    /// No `MOTION` section.
    #[error("{file}: no MOTION section after the hierarchy")]
    MissingMotion {
        /// File name.
        file: String,
    },
    /// A frame line with the wrong number of values.
    #[error("{file}:{line}: frame {frame} has {found} values, the hierarchy declares {expected} channels")]
    ChannelCount {
        /// File name.
        file: String,
        /// 1-based line.
        line: usize,
        /// 0-based frame.
        frame: usize,
        /// Values found.
        found: usize,
        /// Channels declared.
        expected: usize,
    },
    /// Fewer (or more) frame lines than `Frames:` announces.
    #[error("{file}: `Frames: {expected}` but {found} frame lines (file truncated?)")]
    FrameCount {
        /// File name.
        file: String,
        /// Frames announced.
        expected: usize,
        /// Frame lines present.
        found: usize,
    },
    /// A joint name none of the known families uses.
    #[error("{file}: unknown joint {joint:?} for the {family} naming family")]
    UnknownJoint {
        /// File name.
        file: String,
        /// The joint.
        joint: String,
        /// The detected family.
        family: &'static str,
    },
    /// The joints match none of the known families.
    #[error("{file}: joint names match no known BVH family (MotionBuilder: Hips/LHipJoint/LeftUpLeg; 3dsMax: LeftCollar/LeftHip; Daz: hip/lThigh; ASF: lhipjoint/lfemur)")]
    UnknownFamily {
        /// File name.
        file: String,
    },
    /// A joint the retargeting needs is absent.
    #[error("{file}: the {family} skeleton lacks joint {joint:?}")]
    MissingJoint {
        /// File name.
        file: String,
        /// The joint.
        joint: String,
        /// The detected family.
        family: &'static str,
    },
    /// The clip has no frames left to use.
    #[error("{file}: no motion frames")]
    NoFrames {
        /// File name.
        file: String,
    },
    /// A degenerate capture skeleton (zero-length legs) that cannot be scaled to the body.
    #[error("{file}: degenerate capture skeleton: {what}")]
    Degenerate {
        /// File name.
        file: String,
        /// What was wrong.
        what: String,
    },
}

/// A channel of a BVH joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// Translation along an axis (0 = X, 1 = Y, 2 = Z).
    Position(usize),
    /// Rotation about an axis (degrees).
    Rotation(usize),
}

/// One joint of the BVH hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    /// Joint name.
    pub name: String,
    /// Parent joint.
    pub parent: Option<usize>,
    /// Offset from the parent in the zero pose (file units).
    pub offset: Vec3,
    /// Channels in file order.
    pub channels: Vec<Channel>,
    /// End-site offset, if the joint ends a chain.
    pub end_site: Option<Vec3>,
}

/// The naming family of a BVH skeleton.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// MotionBuilder-friendly names (`mb_`), the rig's own.
    MotionBuilder,
    /// 3dsMax-friendly names (`max_`).
    Max,
    /// Daz/Poser-friendly names (`daz_`).
    Daz,
    /// The original CMU ASF joint names (`asf_`).
    Asf,
}

impl Family {
    /// Name for messages.
    pub fn name(self) -> &'static str {
        match self {
            Family::MotionBuilder => "MotionBuilder",
            Family::Max => "3dsMax",
            Family::Daz => "Daz",
            Family::Asf => "ASF",
        }
    }

    /// Whether files of this family start with an added T-pose frame.
    pub fn has_tpose_frame(self) -> bool {
        matches!(self, Family::MotionBuilder | Family::Daz)
    }

    /// Leading frames [`BvhClip::retarget`] skips by default: the added T-pose frame, and for
    /// Daz files also the next four, where the conversion blends out of the T-pose (the feet
    /// rise 3–6 cm within them; measured on all eleven Daz clips).
    pub fn leading_frames(self) -> usize {
        match self {
            Family::MotionBuilder => 1,
            Family::Max | Family::Asf => 0,
            Family::Daz => 5,
        }
    }

    /// BVH joint names (alternatives) for each rig bone, `&[]` where there is none.
    fn mapping(self) -> [&'static [&'static str]; NUM_BONES] {
        match self {
            Family::MotionBuilder => [
                &["Hips"],
                &["LHipJoint"],
                &["LeftUpLeg"],
                &["LeftLeg"],
                &["LeftFoot"],
                &["LeftToeBase"],
                &["RHipJoint"],
                &["RightUpLeg"],
                &["RightLeg"],
                &["RightFoot"],
                &["RightToeBase"],
                &["LowerBack"],
                &["Spine"],
                &["Spine1"],
                &["Neck"],
                &["Neck1"],
                &["Head"],
                &["LeftShoulder"],
                &["LeftArm"],
                &["LeftForeArm"],
                &["LeftHand"],
                &["LeftFingerBase"],
                &["LFingers", "LeftHandIndex1"],
                &["LThumb"],
                &["RightShoulder"],
                &["RightArm"],
                &["RightForeArm"],
                &["RightHand"],
                &["RightFingerBase"],
                &["RFingers", "RightHandIndex1"],
                &["RThumb"],
            ],
            Family::Max => [
                &["Hips"],
                &["LHipJoint"],
                &["LeftHip"],
                &["LeftKnee"],
                &["LeftAnkle"],
                &["LeftToe"],
                &["RHipJoint"],
                &["RightHip"],
                &["RightKnee"],
                &["RightAnkle"],
                &["RightToe"],
                &["lowerback"],
                &["Chest"],
                &["Chest2"],
                &["lowerneck"],
                &["Neck"],
                &["Head"],
                &["LeftCollar"],
                &["LeftShoulder"],
                &["LeftElbow"],
                &["LeftWrist"],
                &["lhand"],
                &["LFingers"],
                &["LThumb"],
                &["RightCollar"],
                &["RightShoulder"],
                &["RightElbow"],
                &["RightWrist"],
                &["rhand"],
                &["RFingers"],
                &["RThumb"],
            ],
            Family::Daz => [
                &["hip"],
                &["lButtock"],
                &["lThigh"],
                &["lShin"],
                &["lFoot"],
                &[],
                &["rButtock"],
                &["rThigh"],
                &["rShin"],
                &["rFoot"],
                &[],
                &["abdomen"],
                &[],
                &["chest"],
                &["neck"],
                &[],
                &["head"],
                &["lCollar"],
                &["lShldr"],
                &["lForeArm"],
                &["lHand"],
                &[],
                &["lMid1"],
                &["lThumb1"],
                &["rCollar"],
                &["rShldr"],
                &["rForeArm"],
                &["rHand"],
                &[],
                &["rMid1"],
                &["rThumb1"],
            ],
            Family::Asf => [
                &["hip"],
                &["lhipjoint"],
                &["lfemur"],
                &["ltibia"],
                &["lfoot"],
                &["ltoes"],
                &["rhipjoint"],
                &["rfemur"],
                &["rtibia"],
                &["rfoot"],
                &["rtoes"],
                &["lowerback"],
                &["upperback"],
                &["thorax"],
                &["lowerneck"],
                &["upperneck"],
                &["head"],
                &["lclavicle"],
                &["lhumerus"],
                &["lradius"],
                &["lwrist"],
                &["lhand"],
                &["lfingers"],
                &["lthumb"],
                &["rclavicle"],
                &["rhumerus"],
                &["rradius"],
                &["rwrist"],
                &["rhand"],
                &["rfingers"],
                &["rthumb"],
            ],
        }
    }

    /// Joints of the family that have no rig counterpart (eyes, finger segments).
    fn ignored(self) -> &'static [&'static str] {
        match self {
            Family::MotionBuilder | Family::Max | Family::Asf => &[],
            Family::Daz => &[
                "leftEye", "rightEye", "lThumb2", "lIndex1", "lIndex2", "lMid2", "lRing1",
                "lRing2", "lPinky1", "lPinky2", "rThumb2", "rIndex1", "rIndex2", "rMid2", "rRing1",
                "rRing2", "rPinky1", "rPinky2",
            ],
        }
    }

    /// Rig bones that must be present for a usable retarget.
    const REQUIRED: [usize; 13] = [
        bone::HIPS,
        bone::L_UP_LEG,
        bone::L_LEG,
        bone::L_FOOT,
        bone::R_UP_LEG,
        bone::R_LEG,
        bone::R_FOOT,
        bone::SPINE1,
        bone::HEAD,
        bone::L_ARM,
        bone::L_FORE_ARM,
        bone::R_ARM,
        bone::R_FORE_ARM,
    ];

    fn detect(joints: &[BvhJoint]) -> Option<Family> {
        let has = |n: &str| joints.iter().any(|j| j.name == n);
        if has("LeftCollar") && has("LeftHip") {
            Some(Family::Max)
        } else if has("LHipJoint") && has("LeftUpLeg") {
            Some(Family::MotionBuilder)
        } else if has("hip") && has("lThigh") {
            Some(Family::Daz)
        } else if has("lhipjoint") && has("lfemur") {
            Some(Family::Asf)
        } else {
            None
        }
    }
}

/// Limb bones: their rest direction is corrected from MakeHuman's A-pose to the capture's.
const LIMBS: [usize; 18] = [
    bone::L_UP_LEG,
    bone::L_LEG,
    bone::L_FOOT,
    bone::R_UP_LEG,
    bone::R_LEG,
    bone::R_FOOT,
    bone::L_ARM,
    bone::L_FORE_ARM,
    bone::L_HAND,
    bone::L_FINGER_BASE,
    bone::L_FINGERS,
    bone::L_THUMB,
    bone::R_ARM,
    bone::R_FORE_ARM,
    bone::R_HAND,
    bone::R_FINGER_BASE,
    bone::R_FINGERS,
    bone::R_THUMB,
];

/// A parsed BVH clip.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhClip {
    /// File name, for messages.
    pub source: String,
    /// Joints, parents before children.
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame.
    pub frame_time: f32,
    /// Channel values, one row per frame.
    pub frames: Vec<Vec<f32>>,
    /// Detected naming family.
    pub family: Family,
}

/// Options of [`load_with`] and [`BvhClip::retarget`].
#[derive(Clone, Debug, PartialEq)]
pub struct BvhOptions {
    /// Output frame rate; frames are decimated by the nearest whole factor (120 → 30: every 4th).
    pub target_fps: f32,
    /// Leading frames to drop; `None` follows [`Family::leading_frames`].
    pub skip_frames: Option<usize>,
    /// Centre the root path's x/z range on the origin.
    pub centre: bool,
    /// How the floor (y = 0) is found.
    pub floor: Floor,
}

/// How [`BvhClip::retarget`] puts the body on the floor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Floor {
    /// Leave heights as retargeted.
    Keep,
    /// One offset per clip: the clip's lowest contact point touches y = 0.
    Clip,
    /// A slowly varying offset: the lowest contact point within a sliding window of `window_s`
    /// seconds, smoothed over half that, touches y = 0. Some captures drift upwards by several
    /// centimetres over a clip (the Daz walks); this keeps their feet on the floor while jumps
    /// and flips shorter than the window stay in the air.
    Rolling {
        /// Window length, seconds.
        window_s: f32,
    },
}

impl Default for BvhOptions {
    fn default() -> Self {
        Self {
            target_fps: 30.0,
            skip_frames: None,
            centre: true,
            floor: Floor::Rolling { window_s: 2.0 },
        }
    }
}

/// Reads and retargets a BVH file with the default options (30 fps, leading frames skipped per
/// family, path centred, feet on a [`Floor::Rolling`] floor).
pub fn load(path: &Path, skeleton: &Skeleton) -> Result<Motion, BvhError> {
    load_with(path, skeleton, &BvhOptions::default())
}

/// Reads and retargets a BVH file.
pub fn load_with(path: &Path, skeleton: &Skeleton, opts: &BvhOptions) -> Result<Motion, BvhError> {
    read(path)?.retarget(skeleton, opts)
}

/// Reads and parses a BVH file.
pub fn read(path: &Path) -> Result<BvhClip, BvhError> {
    let text = std::fs::read_to_string(path).map_err(|source| BvhError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    parse(&text, &name)
}

struct Tokens<'a> {
    file: &'a str,
    items: Vec<(usize, &'a str)>,
    pos: usize,
}

impl<'a> Tokens<'a> {
    fn next(&mut self, expected: &str) -> Result<(usize, &'a str), BvhError> {
        let t = self
            .items
            .get(self.pos)
            .copied()
            .ok_or_else(|| BvhError::Syntax {
                file: self.file.to_string(),
                line: self.items.last().map_or(1, |t| t.0),
                expected: expected.to_string(),
                found: "end of file".into(),
            })?;
        self.pos += 1;
        Ok(t)
    }

    fn expect(&mut self, word: &str) -> Result<usize, BvhError> {
        let (line, t) = self.next(&format!("`{word}`"))?;
        if t == word {
            Ok(line)
        } else {
            Err(self.syntax(line, &format!("`{word}`"), t))
        }
    }

    fn number(&mut self, what: &str) -> Result<f32, BvhError> {
        let (line, t) = self.next(what)?;
        t.parse::<f32>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.syntax(line, what, t))
    }

    fn syntax(&self, line: usize, expected: &str, found: &str) -> BvhError {
        BvhError::Syntax {
            file: self.file.to_string(),
            line,
            expected: expected.to_string(),
            found: found.to_string(),
        }
    }
}

/// Parses BVH text; `source` names the file in errors.
pub fn parse(text: &str, source: &str) -> Result<BvhClip, BvhError> {
    let lines: Vec<&str> = text.lines().collect();
    let motion_line = lines
        .iter()
        .position(|l| l.trim() == "MOTION")
        .ok_or_else(|| BvhError::MissingMotion {
            file: source.to_string(),
        })?;
    let mut tok = Tokens {
        file: source,
        items: lines[..motion_line]
            .iter()
            .enumerate()
            .flat_map(|(i, l)| l.split_whitespace().map(move |t| (i + 1, t)))
            .collect(),
        pos: 0,
    };
    tok.expect("HIERARCHY")?;
    let mut joints: Vec<BvhJoint> = Vec::new();
    // Stack of open braces: Some(joint) for a joint block, None for an End Site block.
    let mut stack: Vec<Option<usize>> = Vec::new();
    let mut pending_end: Option<usize> = None;
    while let Some(&(line, t)) = tok.items.get(tok.pos) {
        tok.pos += 1;
        match t {
            "ROOT" | "JOINT" => {
                if t == "ROOT" && !joints.is_empty() {
                    return Err(tok.syntax(line, "one ROOT", t));
                }
                let parent = stack.iter().rev().flatten().next().copied();
                if t == "JOINT" && parent.is_none() {
                    return Err(tok.syntax(line, "JOINT inside a joint block", t));
                }
                let (_, name) = tok.next("a joint name")?;
                tok.expect("{")?;
                joints.push(BvhJoint {
                    name: name.to_string(),
                    parent,
                    offset: Vec3::ZERO,
                    channels: Vec::new(),
                    end_site: None,
                });
                stack.push(Some(joints.len() - 1));
            }
            "End" => {
                tok.expect("Site")?;
                tok.expect("{")?;
                pending_end = stack.last().copied().flatten();
                if pending_end.is_none() {
                    return Err(tok.syntax(line, "End Site inside a joint", t));
                }
                stack.push(None);
            }
            "OFFSET" => {
                let o = Vec3::new(
                    tok.number("an offset")?,
                    tok.number("an offset")?,
                    tok.number("an offset")?,
                );
                match stack.last() {
                    Some(Some(j)) => joints[*j].offset = o,
                    Some(None) => {
                        if let Some(j) = pending_end {
                            joints[j].end_site = Some(o);
                        }
                    }
                    None => return Err(tok.syntax(line, "OFFSET inside a block", t)),
                }
            }
            "CHANNELS" => {
                let Some(Some(j)) = stack.last().copied() else {
                    return Err(tok.syntax(line, "CHANNELS inside a joint", t));
                };
                let (l, nt) = tok.next("a channel count")?;
                let n: usize = nt
                    .parse()
                    .ok()
                    .filter(|&n| n <= 6)
                    .ok_or_else(|| tok.syntax(l, "a channel count of at most 6", nt))?;
                for _ in 0..n {
                    let (l, c) = tok.next("a channel name")?;
                    let ch = match c {
                        "Xposition" => Channel::Position(0),
                        "Yposition" => Channel::Position(1),
                        "Zposition" => Channel::Position(2),
                        "Xrotation" => Channel::Rotation(0),
                        "Yrotation" => Channel::Rotation(1),
                        "Zrotation" => Channel::Rotation(2),
                        _ => {
                            return Err(tok.syntax(l, "a channel name (Xposition … Zrotation)", c))
                        }
                    };
                    joints[j].channels.push(ch);
                }
            }
            "}" => {
                if stack.pop().is_none() {
                    return Err(tok.syntax(line, "a matching `{`", t));
                }
            }
            _ => return Err(tok.syntax(line, "ROOT, JOINT, End Site, OFFSET, CHANNELS or }", t)),
        }
    }
    if joints.is_empty() || !stack.is_empty() {
        return Err(BvhError::Syntax {
            file: source.to_string(),
            line: motion_line + 1,
            expected: "a closed ROOT hierarchy".into(),
            found: "MOTION".into(),
        });
    }

    // MOTION header: "Frames: N" and "Frame Time: t" on the next two lines.
    let syntax = |line: usize, expected: &str, found: &str| BvhError::Syntax {
        file: source.to_string(),
        line: line + 1,
        expected: expected.to_string(),
        found: found.to_string(),
    };
    let header = |i: usize, key: &str| -> Result<&str, BvhError> {
        let l = lines.get(i).map(|l| l.trim()).unwrap_or("");
        l.strip_prefix(key)
            .map(str::trim)
            .ok_or_else(|| syntax(i, &format!("`{key} …`"), l))
    };
    let fl = motion_line + 1;
    let n_frames: usize = header(fl, "Frames:")?
        .parse()
        .map_err(|_| syntax(fl, "a frame count", lines.get(fl).copied().unwrap_or("")))?;
    let frame_time: f32 = header(fl + 1, "Frame Time:")?
        .parse()
        .ok()
        .filter(|t: &f32| t.is_finite() && *t > 0.0)
        .ok_or_else(|| {
            syntax(
                fl + 1,
                "a positive frame time",
                lines.get(fl + 1).copied().unwrap_or(""),
            )
        })?;
    let n_channels: usize = joints.iter().map(|j| j.channels.len()).sum();
    // `Frames:` comes from the file: never trust it for an allocation.
    let mut frames = Vec::with_capacity(n_frames.min(lines.len()));
    for (i, l) in lines.iter().enumerate().skip(fl + 2) {
        if l.trim().is_empty() {
            continue;
        }
        let mut row = Vec::with_capacity(n_channels);
        for t in l.split_whitespace() {
            let v: f32 = t
                .parse()
                .ok()
                .filter(|v: &f32| v.is_finite())
                .ok_or_else(|| syntax(i, "a number", t))?;
            row.push(v);
        }
        if row.len() != n_channels {
            return Err(BvhError::ChannelCount {
                file: source.to_string(),
                line: i + 1,
                frame: frames.len(),
                found: row.len(),
                expected: n_channels,
            });
        }
        frames.push(row);
    }
    if frames.len() != n_frames {
        return Err(BvhError::FrameCount {
            file: source.to_string(),
            expected: n_frames,
            found: frames.len(),
        });
    }
    let family = Family::detect(&joints).ok_or_else(|| BvhError::UnknownFamily {
        file: source.to_string(),
    })?;
    let mapping = family.mapping();
    for j in &joints {
        let known = mapping.iter().any(|alts| alts.contains(&j.name.as_str()))
            || family.ignored().contains(&j.name.as_str());
        if !known {
            return Err(BvhError::UnknownJoint {
                file: source.to_string(),
                joint: j.name.clone(),
                family: family.name(),
            });
        }
    }
    Ok(BvhClip {
        source: source.to_string(),
        joints,
        frame_time,
        frames,
        family,
    })
}

/// Local rotation of a joint from its channel values (file order, degrees).
fn local_rotation(channels: &[Channel], values: &[f32]) -> (Quat, Vec3) {
    let mut q = Quat::IDENTITY;
    let mut t = Vec3::ZERO;
    for (c, &v) in channels.iter().zip(values) {
        match *c {
            Channel::Position(a) => t[a] = v,
            Channel::Rotation(a) => {
                let r = v.to_radians();
                let axis = [Vec3::X, Vec3::Y, Vec3::Z][a];
                q *= Quat::from_axis_angle(axis, r);
            }
        }
    }
    (q, t)
}

impl BvhClip {
    /// Frames per second of the file.
    pub fn fps(&self) -> f32 {
        1.0 / self.frame_time
    }

    /// Joint index by name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Global rotations and positions of every joint for one frame of channel values.
    pub fn forward(&self, values: &[f32]) -> (Vec<Quat>, Vec<Vec3>) {
        let mut g = Vec::with_capacity(self.joints.len());
        let mut p = Vec::with_capacity(self.joints.len());
        let mut k = 0;
        for j in &self.joints {
            let n = j.channels.len();
            let vals = values.get(k..k + n).unwrap_or(&[]);
            k += n;
            let (r, t) = local_rotation(&j.channels, vals);
            match j.parent {
                Some(pi) if pi < g.len() => {
                    let gp: Quat = g[pi];
                    let pp: Vec3 = p[pi];
                    g.push(gp * r);
                    p.push(pp + gp * j.offset);
                }
                _ => {
                    g.push(r);
                    p.push(j.offset + t);
                }
            }
        }
        (g, p)
    }

    /// Zero-pose joint positions (file units).
    fn rest_positions(&self) -> Vec<Vec3> {
        let mut p: Vec<Vec3> = Vec::with_capacity(self.joints.len());
        for j in &self.joints {
            let base = j
                .parent
                .and_then(|pi| p.get(pi).copied())
                .unwrap_or(Vec3::ZERO);
            p.push(base + j.offset);
        }
        p
    }

    /// First non-zero direction leaving joint `j` in the zero pose: its end site, else down its
    /// first children.
    fn leaving_direction(&self, j: usize) -> Option<Vec3> {
        let mut cur = j;
        let mut acc = Vec3::ZERO;
        for _ in 0..self.joints.len() {
            if let Some(e) = self.joints[cur].end_site {
                if (acc + e).length() > 1e-6 {
                    return Some(acc + e);
                }
            }
            let child = self.joints.iter().position(|c| c.parent == Some(cur))?;
            acc += self.joints[child].offset;
            if acc.length() > 1e-6 {
                return Some(acc);
            }
            cur = child;
        }
        None
    }

    /// Retargets the clip onto `skeleton` (see the module docs).
    pub fn retarget(&self, skeleton: &Skeleton, opts: &BvhOptions) -> Result<Motion, BvhError> {
        let file = || self.source.clone();
        let family = self.family;
        if skeleton.len() != NUM_BONES
            || skeleton.heads.len() != NUM_BONES
            || skeleton.tails.len() != NUM_BONES
            || skeleton.parents.len() != NUM_BONES
        {
            return Err(BvhError::Degenerate {
                file: file(),
                what: format!(
                    "target skeleton has {} bones, expected {NUM_BONES}",
                    skeleton.len()
                ),
            });
        }
        let map: Vec<Option<usize>> = family
            .mapping()
            .iter()
            .map(|alts| alts.iter().find_map(|n| self.joint(n)))
            .collect();
        for &b in &Family::REQUIRED {
            if map[b].is_none() {
                return Err(BvhError::MissingJoint {
                    file: file(),
                    joint: family.mapping()[b].first().unwrap_or(&"?").to_string(),
                    family: family.name(),
                });
            }
        }
        let rest = self.rest_positions();

        // Limb corrections C_b: MakeHuman rest direction → capture rest direction.
        let mut correction = [Quat::IDENTITY; NUM_BONES];
        for &b in &LIMBS {
            let Some(jb) = map[b] else { continue };
            let (mh, cap) = self.rest_directions(skeleton, &map, &rest, b, jb);
            if let (Some(mh), Some(cap)) = (mh.try_normalize(), cap.and_then(Vec3::try_normalize)) {
                correction[b] = Quat::from_rotation_arc(mh, cap);
            }
        }

        // Leg-length ratio (body metres per capture unit).
        let leg = |up: usize, knee: usize, foot: usize| -> Option<f32> {
            let (a, b, c) = (map[up]?, map[knee]?, map[foot]?);
            Some(rest[a].distance(rest[b]) + rest[b].distance(rest[c]))
        };
        let cap_leg = 0.5
            * (leg(bone::L_UP_LEG, bone::L_LEG, bone::L_FOOT).unwrap_or(0.0)
                + leg(bone::R_UP_LEG, bone::R_LEG, bone::R_FOOT).unwrap_or(0.0));
        if cap_leg <= 1e-6 || !cap_leg.is_finite() {
            return Err(BvhError::Degenerate {
                file: file(),
                what: "zero leg length".into(),
            });
        }
        let ratio = skeleton.leg_length() / cap_leg;

        let skip = opts.skip_frames.unwrap_or_else(|| family.leading_frames());
        let step = if opts.target_fps > 0.0 && opts.target_fps.is_finite() {
            ((self.fps() / opts.target_fps).round() as usize).max(1)
        } else {
            1
        };
        let (lup, rup) = (map[bone::L_UP_LEG], map[bone::R_UP_LEG]);
        // Capture points matching the body's ankles and toe bases (a Daz foot's end site is
        // its toe base).
        let feet: Vec<(usize, Option<Vec3>)> =
            [(bone::L_FOOT, bone::L_TOE), (bone::R_FOOT, bone::R_TOE)]
                .iter()
                .flat_map(|&(foot, toe)| {
                    let jf = map[foot];
                    let tip = match map[toe] {
                        Some(jt) => Some((jt, None)),
                        None => jf.and_then(|j| self.joints[j].end_site.map(|e| (j, Some(e)))),
                    };
                    jf.map(|j| (j, None)).into_iter().chain(tip)
                })
                .collect();
        let mut frames = Vec::new();
        let mut mismatch = Vec::new();
        let mut t = BoneTransforms::default();
        for values in self.frames.iter().skip(skip).step_by(step) {
            let (g, p) = self.forward(values);
            let mut q = [Quat::IDENTITY; NUM_BONES];
            for b in 0..NUM_BONES {
                q[b] = match (map[b], skeleton.parents[b]) {
                    (Some(j), _) => (g[j] * correction[b]).normalize(),
                    (None, Some(parent)) if parent < b => q[parent],
                    (None, _) => Quat::IDENTITY,
                };
            }
            let mut pose = Pose::from_global_rotations(&q, Vec3::ZERO);
            // Root path: the hip-joint midpoint follows the capture's, scaled.
            let cap_hips = match (lup, rup) {
                (Some(l), Some(r)) => 0.5 * (p[l] + p[r]),
                _ => p[0],
            };
            skeleton.forward_into(&pose, &mut t);
            let body_hips = 0.5 * (t.heads[bone::L_UP_LEG] + t.heads[bone::R_UP_LEG]);
            pose.root_translation = cap_hips * ratio - body_hips;
            skeleton.forward_into(&pose, &mut t);
            // Vertical mismatch of the lowest foot point between body and capture: thigh and
            // shin proportions differ, so hip height alone would float or sink a bent leg.
            let cap_low = feet
                .iter()
                .map(|&(j, end)| match end {
                    Some(e) => p[j] + g[j] * e,
                    None => p[j],
                })
                .map(|v| v.y * ratio)
                .fold(f32::INFINITY, f32::min);
            let body_low = [bone::L_FOOT, bone::L_TOE, bone::R_FOOT, bone::R_TOE]
                .iter()
                .map(|&b| t.heads[b].y)
                .fold(f32::INFINITY, f32::min);
            mismatch.push(if cap_low.is_finite() {
                body_low - cap_low
            } else {
                0.0
            });
            frames.push(pose);
        }
        // Follow the capture's feet vertically, smoothed over ±2 frames so that the switch
        // between feet does not kink the path.
        let n = mismatch.len();
        for (i, f) in frames.iter_mut().enumerate() {
            let (lo, hi) = (i.saturating_sub(2), (i + 3).min(n));
            let d = mismatch[lo..hi].iter().sum::<f32>() / (hi - lo) as f32;
            f.root_translation.y -= d;
        }
        if frames.is_empty() {
            return Err(BvhError::NoFrames { file: file() });
        }
        if opts.centre {
            let (lo, hi) = frames.iter().fold(
                (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), f| (lo.min(f.root_translation), hi.max(f.root_translation)),
            );
            let c = 0.5 * (lo + hi);
            for f in &mut frames {
                f.root_translation.x -= c.x;
                f.root_translation.z -= c.z;
            }
        }
        let lowest: Vec<f32> = frames
            .iter()
            .map(|f| {
                skeleton.forward_into(f, &mut t);
                skeleton.lowest_contact(&t)
            })
            .collect();
        let fps_out = 1.0 / (self.frame_time * step as f32);
        let floor = floor_offsets(&lowest, opts.floor, fps_out);
        for (f, y) in frames.iter_mut().zip(floor) {
            f.root_translation.y -= y;
        }
        Ok(Motion {
            fps: fps_out,
            frames,
        })
    }

    /// Rest directions of limb bone `b` (capture joint `jb`): MakeHuman's and the capture's,
    /// spanning the same chain of bones (zero-length capture segments are skipped).
    fn rest_directions(
        &self,
        skeleton: &Skeleton,
        map: &[Option<usize>],
        rest: &[Vec3],
        b: usize,
        jb: usize,
    ) -> (Vec3, Option<Vec3>) {
        let mut cur = b;
        for _ in 0..NUM_BONES {
            // The rig child starting at this bone's tail continues the chain.
            let tail = skeleton.tails[cur];
            let child = (0..skeleton.len()).find(|&c| {
                skeleton.parents[c] == Some(cur) && skeleton.heads[c].distance(tail) < 1e-5
            });
            let Some(c) = child else { break };
            if let Some(jc) = map[c] {
                let d = rest[jc] - rest[jb];
                if d.length() > 1e-6 {
                    return (skeleton.heads[c] - skeleton.heads[b], Some(d));
                }
            }
            cur = c;
        }
        (skeleton.rest_direction(b), self.leaving_direction(jb))
    }
}

/// Per-frame height of the floor under the body for the lowest contact heights `lowest`.
fn floor_offsets(lowest: &[f32], mode: Floor, fps: f32) -> Vec<f32> {
    let n = lowest.len();
    let clip_min = lowest
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(f32::INFINITY, f32::min);
    let clip_min = if clip_min.is_finite() { clip_min } else { 0.0 };
    match mode {
        Floor::Keep => vec![0.0; n],
        Floor::Clip => vec![clip_min; n],
        Floor::Rolling { window_s } => {
            let half = ((0.5 * window_s * fps).round() as usize).max(1);
            let clean: Vec<f32> = lowest
                .iter()
                .map(|&v| if v.is_finite() { v } else { clip_min })
                .collect();
            let rolling: Vec<f32> = (0..n)
                .map(|i| {
                    let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(n));
                    clean[lo..hi].iter().copied().fold(f32::INFINITY, f32::min)
                })
                .collect();
            let quarter = (half / 2).max(1);
            (0..n)
                .map(|i| {
                    let (lo, hi) = (i.saturating_sub(quarter), (i + quarter + 1).min(n));
                    rolling[lo..hi].iter().sum::<f32>() / (hi - lo) as f32
                })
                .collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_modes() {
        // A drifting floor with a short jump in the middle.
        let lowest: Vec<f32> = (0..120)
            .map(|i| 0.0005 * i as f32 + if (55..65).contains(&i) { 0.3 } else { 0.0 })
            .collect();
        let clip = floor_offsets(&lowest, Floor::Clip, 30.0);
        assert!(clip.iter().all(|&v| v == 0.0));
        let roll = floor_offsets(&lowest, Floor::Rolling { window_s: 2.0 }, 30.0);
        for (i, (&l, &f)) in lowest.iter().zip(&roll).enumerate() {
            let above = l - f;
            if (55..65).contains(&i) {
                assert!(above > 0.25, "jump kept: frame {i} {above}");
            } else {
                assert!(above.abs() < 0.03, "frame {i} floats {above}");
            }
        }
        assert_eq!(floor_offsets(&lowest, Floor::Keep, 30.0), vec![0.0; 120]);
    }

    #[test]
    fn channels_compose_in_file_order() {
        let (q, t) = local_rotation(
            &[
                Channel::Position(1),
                Channel::Rotation(2),
                Channel::Rotation(0),
            ],
            &[2.0, 90.0, 90.0],
        );
        assert_eq!(t, Vec3::new(0.0, 2.0, 0.0));
        // R = Rz(90°) · Rx(90°): Y → Z → Z and X → X → Y.
        assert!((q * Vec3::Y - Vec3::Z).length() < 1e-5);
        assert!((q * Vec3::X - Vec3::Y).length() < 1e-5);
    }
}
