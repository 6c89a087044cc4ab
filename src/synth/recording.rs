//! Rendering a whole synthetic recording: TUM layout plus `groundtruth/`.
//!
//! Frames are independent given the recording seed (each frame's noise comes from its own
//! seed, [`frame_seed`]), so they are rendered and encoded in parallel and the output is
//! byte-identical for a seed whatever the thread count.

use super::groundtruth::{
    self, affine_to_rows, frame_file_name, CameraPlacement, FrameEntry, FrameGroundTruth,
    GroundTruthMeta, FORMAT_VERSION,
};
use super::kinect::{look_at, Albedo, Room, SceneMesh, SynthFrame, VirtualKinect};
use super::sensor::SensorPreset;
use super::tum::{self, timestamp_name, RgbFormat};
use super::SynthError;
use crate::geom::TriMesh;
use glam::{Quat, Vec3};
use rayon::prelude::*;
use std::path::Path;

/// Pose parameters of one frame, as stored in the ground truth.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FramePose {
    /// Root translation, metres.
    pub root_translation: Vec3,
    /// Local rotation of each bone.
    pub rotations: Vec<Quat>,
}

/// What moves in front of the camera: posed world-frame vertices for each frame.
pub trait FrameSource: Sync {
    /// Number of frames available.
    fn frame_count(&self) -> usize;
    /// Writes frame `index`'s posed vertices (world frame) into `vertices` and returns the
    /// pose parameters that produced them.
    fn pose(&self, index: usize, vertices: &mut Vec<Vec3>) -> FramePose;
}

/// The mesh being rendered: its rest pose (the ground-truth index space), colours and
/// bone names.
#[derive(Clone, Copy, Debug)]
pub struct SceneDescription<'a> {
    /// Rest-pose mesh; its triangles are rendered with each frame's posed vertices.
    pub rest: &'a TriMesh,
    /// Per-triangle colours (or one colour).
    pub albedo: Albedo<'a>,
    /// Bone names in the order of [`FramePose::rotations`].
    pub bones: &'a [String],
}

/// How to render a recording.
#[derive(Clone, Debug)]
pub struct RecordingSpec {
    /// The virtual sensor.
    pub sensor: SensorPreset,
    /// Floor and back wall.
    pub room: Room,
    /// Camera centre, world frame.
    pub eye: Vec3,
    /// Point the camera looks at, world frame.
    pub target: Vec3,
    /// Per-frame translation of the camera (eye and target together), world frame; empty for
    /// a static camera. A camera that follows the subject
    /// ([`super::framing::follow_offsets`]) has one entry per frame; the back wall moves
    /// with it in depth (the floor is infinite), so a subject travelling away from the camera
    /// never walks into it.
    pub camera_path: Vec<Vec3>,
    /// Frames to render (at most the source's frame count).
    pub frames: usize,
    /// Frame rate, frames per second (timestamps are `index / fps`).
    pub fps: f32,
    /// Noise seed.
    pub seed: u64,
    /// Store posed vertices and per-pixel correspondence every this many frames
    /// (1 = every frame); pose and camera are stored on every frame.
    pub dense_every: u32,
    /// Motion name for the metadata.
    pub motion: String,
    /// Shape description for the metadata.
    pub shape: String,
    /// Program and version for the metadata.
    pub generator: String,
    /// How the colour images are stored.
    pub rgb_format: RgbFormat,
    /// Several people ([`super::crowd::Crowd::people_meta`]); empty for one.
    pub people: Vec<super::groundtruth::PersonMeta>,
}

impl RecordingSpec {
    /// The room of frame `index`: the back wall moved in depth with the camera path.
    pub fn room_at(&self, index: usize) -> Room {
        let offset = self.camera_path.get(index).copied().unwrap_or(Vec3::ZERO);
        Room {
            floor: self.room.floor,
            back_wall_z: self.room.back_wall_z.map(|z| z + offset.z),
        }
    }

    /// The camera pose of frame `index`: the eye and target moved by the frame's
    /// [`Self::camera_path`] entry (if any).
    pub fn world_to_camera(&self, index: usize) -> Result<glam::Affine3A, SynthError> {
        let offset = self.camera_path.get(index).copied().unwrap_or(Vec3::ZERO);
        let (eye, target) = (self.eye + offset, self.target + offset);
        look_at(eye, target).ok_or_else(|| {
            SynthError::Spec(format!(
                "camera at {eye} cannot look at {target} (same point or straight up/down)"
            ))
        })
    }
}

/// What [`write_recording`] produced.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingSummary {
    /// Frames written.
    pub frames: usize,
    /// Mean number of valid body pixels per frame.
    pub mean_body_pixels: f64,
    /// Mean fraction of all pixels with a valid depth.
    pub mean_valid_fraction: f64,
    /// Valid body pixels of each frame.
    pub body_pixels: Vec<u32>,
}

/// The seed of frame `index`'s noise: a SplitMix64 mix of the recording seed and the index,
/// so neighbouring frames get unrelated streams.
pub fn frame_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed
        ^ index
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Renders `spec.frames` frames of `source` into the TUM layout under `out` (which must
/// exist and be empty of earlier recordings) with ground truth in `out/groundtruth/`.
/// `progress` is called once per finished frame (from worker threads).
pub fn write_recording(
    out: &Path,
    spec: &RecordingSpec,
    scene: &SceneDescription<'_>,
    source: &dyn FrameSource,
    progress: &(dyn Fn() + Sync),
) -> Result<RecordingSummary, SynthError> {
    if spec.fps.is_nan() || spec.fps <= 0.0 {
        return Err(SynthError::Spec(format!(
            "fps must be positive, got {}",
            spec.fps
        )));
    }
    if spec.frames == 0 || spec.frames > source.frame_count() {
        return Err(SynthError::Spec(format!(
            "asked for {} frames, the motion has {}",
            spec.frames,
            source.frame_count()
        )));
    }
    let world_to_camera = spec.world_to_camera(0)?;
    if !spec.camera_path.is_empty() && spec.camera_path.len() < spec.frames {
        return Err(SynthError::Spec(format!(
            "the camera path has {} positions for {} frames",
            spec.camera_path.len(),
            spec.frames
        )));
    }
    let dense_every = spec.dense_every.max(1);
    let triangles = &scene.rest.triangles;
    let timestamps: Vec<f64> = (0..spec.frames)
        .map(|i| i as f64 / spec.fps as f64)
        .collect();

    let entries: Vec<Result<(FrameEntry, usize), SynthError>> = (0..spec.frames)
        .into_par_iter()
        .map_init(
            || {
                let mut k = VirtualKinect::new(spec.sensor.clone());
                k.room = spec.room.clone();
                let i = spec.sensor.camera.intrinsics;
                (k, SynthFrame::new(i.width, i.height), Vec::new())
            },
            |(kinect, frame, vertices), index| {
                let world_to_camera = spec.world_to_camera(index)?;
                kinect.room = spec.room_at(index);
                let pose = source.pose(index, vertices);
                let mesh = SceneMesh {
                    vertices,
                    triangles,
                    albedo: scene.albedo,
                };
                kinect.render(
                    &mesh,
                    &world_to_camera,
                    frame_seed(spec.seed, index as u64),
                    frame,
                )?;
                let name = timestamp_name(timestamps[index]);
                let depth_path = out.join("depth").join(format!("{name}.png"));
                let rgb_path = out
                    .join("rgb")
                    .join(format!("{name}.{}", spec.rgb_format.extension()));
                tum::write_bytes(
                    &depth_path,
                    &tum::encode_depth_png(&depth_path, &frame.depth)?,
                )?;
                tum::write_bytes(
                    &rgb_path,
                    &tum::encode_rgb(&rgb_path, &frame.rgb, spec.rgb_format)?,
                )?;
                let dense = (index as u32).is_multiple_of(dense_every);
                let gt = FrameGroundTruth {
                    index: index as u32,
                    timestamp: timestamps[index],
                    world_to_camera,
                    root_translation: pose.root_translation,
                    rotations: pose.rotations,
                    vertices: dense.then(|| vertices.clone()),
                    correspondence: dense.then(|| frame.correspondence.clone()),
                };
                groundtruth::write_frame_gt(out, &gt)?;
                progress();
                let valid = frame.depth.data.iter().filter(|&&d| d != 0).count();
                Ok((
                    FrameEntry {
                        index: index as u32,
                        timestamp: timestamps[index],
                        file: frame_file_name(index as u32),
                        vertices: dense,
                        pixels: dense,
                        body_pixels: frame.correspondence.len() as u32,
                    },
                    valid,
                ))
            },
        )
        .collect();
    let mut frames = Vec::with_capacity(spec.frames);
    let mut valid_total = 0usize;
    for e in entries {
        let (entry, valid) = e?;
        valid_total += valid;
        frames.push(entry);
    }

    tum::write_indexes(
        out,
        &timestamps,
        spec.rgb_format.extension(),
        &spec.sensor.camera,
        &spec.generator,
    )?;
    let meta = GroundTruthMeta {
        format: "deformstream-synth-groundtruth".into(),
        version: FORMAT_VERSION,
        generator: spec.generator.clone(),
        seed: spec.seed,
        motion: spec.motion.clone(),
        shape: spec.shape.clone(),
        fps: spec.fps,
        sensor: spec.sensor.name.to_string(),
        camera: spec.sensor.camera.clone(),
        placement: CameraPlacement {
            eye: spec.eye.to_array(),
            target: spec.target.to_array(),
            world_to_camera: affine_to_rows(&world_to_camera),
        },
        floor: spec.room.floor,
        back_wall_z: spec.room.back_wall_z,
        vertex_count: scene.rest.vertices.len() as u32,
        triangle_count: triangles.len() as u32,
        bones: scene.bones.to_vec(),
        dense_every,
        frames,
        people: spec.people.clone(),
    };
    groundtruth::write_meta(out, &meta)?;
    groundtruth::write_rest_mesh(out, scene.rest)?;
    groundtruth::write_readme(out)?;
    let n = spec.frames as f64;
    Ok(RecordingSummary {
        frames: spec.frames,
        mean_body_pixels: meta
            .frames
            .iter()
            .map(|f| f.body_pixels as f64)
            .sum::<f64>()
            / n,
        mean_valid_fraction: valid_total as f64
            / n
            / spec.sensor.camera.intrinsics.pixel_count() as f64,
        body_pixels: meta.frames.iter().map(|f| f.body_pixels).collect(),
    })
}
