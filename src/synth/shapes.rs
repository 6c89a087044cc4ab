//! Generating the training set ([`super::training`]): random body shapes in poses from the
//! built-in and BVH motions, rotated about the vertical axis, as full surfaces and as
//! single-view partial scans of the virtual Kinect.

use super::kinect::{look_at, Albedo, Room, SceneMesh, SynthFrame, VirtualKinect};
use super::recording::frame_seed;
use super::sensor::SensorPreset;
use super::training::{
    dominant_vertex, sample_file_name, sample_surface, write_sample, write_training_meta, PointSet,
    SampleEntry, TrainingMeta, TrainingSample, TRAINING_FORMAT_VERSION,
};
use super::SynthError;
use crate::body::{BodyModel, Motion, ShapeParams};
use crate::geom::TriMesh;
use glam::{Quat, Vec3};
use rand::rngs::StdRng;
use rand::seq::index::sample as sample_indices;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::path::Path;

/// A named motion to draw poses from.
#[derive(Clone, Debug)]
pub struct PoseSource {
    /// Name written into each sample (`name#frame`).
    pub name: String,
    /// The motion.
    pub motion: Motion,
}

/// How to generate a training set.
#[derive(Clone, Debug)]
pub struct TrainingSpec {
    /// Sensor of the partial scans.
    pub sensor: SensorPreset,
    /// Number of samples.
    pub count: usize,
    /// Seed of everything random (shape, pose, yaw, camera, noise, point subsets).
    pub seed: u64,
    /// Surface samples per full body.
    pub full_points: usize,
    /// Largest number of partial-scan points kept (a random subset when more pixels see the
    /// body).
    pub scan_points: usize,
    /// Camera distance range from the body's vertical axis, metres.
    pub distance_m: (f32, f32),
    /// Camera height range, metres.
    pub camera_height_m: (f32, f32),
    /// Program and version for the metadata.
    pub generator: String,
    /// Fraction of the bodies posed from the built-in motions (the sources named in
    /// [`crate::body::motion::BUILTIN_NAMES`]), the rest from the other sources; `None`: every
    /// source is drawn alike. Many motion-capture clips would otherwise dilute the built-in
    /// poses (the shipped recordings' motions).
    pub builtin_share: Option<f32>,
}

impl TrainingSpec {
    /// Defaults for `count` samples: Kinect v1, 4,096 points each, camera 1.8–3.2 m away at
    /// 0.9–1.5 m height.
    pub fn new(count: usize, seed: u64) -> Self {
        Self {
            sensor: SensorPreset::kinect_v1(),
            count,
            seed,
            full_points: 4096,
            scan_points: 4096,
            distance_m: (1.8, 3.2),
            camera_height_m: (0.9, 1.5),
            generator: String::new(),
            builtin_share: None,
        }
    }
}

/// A random adult shape: gender, muscle uniform in [0, 1], age 0.5–0.875 (25–70 years),
/// weight 0.1–0.9, height 0.15–0.85, race weights a random mix. Returned as the
/// `key=value,…` string (so it can be stored and re-parsed) and the parsed parameters.
pub fn random_shape<R: Rng>(rng: &mut R) -> (String, ShapeParams) {
    let race: [f32; 3] = [rng.random(), rng.random(), rng.random()];
    let sum: f32 = race.iter().sum::<f32>().max(1e-3);
    let text = format!(
        "gender={:.3},age={:.3},muscle={:.3},weight={:.3},height={:.3},african={:.3},asian={:.3},caucasian={:.3}",
        rng.random_range(0.0..=1.0f32),
        rng.random_range(0.5..=0.875f32),
        rng.random_range(0.0..=1.0f32),
        rng.random_range(0.1..=0.9f32),
        rng.random_range(0.15..=0.85f32),
        race[0] / sum,
        race[1] / sum,
        race[2] / sum,
    );
    let params = ShapeParams::parse(&text).unwrap_or_default();
    (text, params)
}

/// Generates the training set into `dir`; `progress` is called once per finished sample.
pub fn write_training_set(
    dir: &Path,
    spec: &TrainingSpec,
    model: &BodyModel,
    sources: &[PoseSource],
    progress: &(dyn Fn() + Sync),
) -> Result<TrainingMeta, SynthError> {
    let sources: Vec<&PoseSource> = sources.iter().filter(|s| !s.motion.is_empty()).collect();
    if sources.is_empty() {
        return Err(SynthError::Spec("no pose source with frames".into()));
    }
    let is_builtin =
        |s: &&PoseSource| crate::body::motion::BUILTIN_NAMES.contains(&s.name.as_str());
    let (builtin, other): (Vec<&PoseSource>, Vec<&PoseSource>) =
        sources.iter().copied().partition(is_builtin);
    if let Some(share) = spec.builtin_share {
        if !(0.0..=1.0).contains(&share) {
            return Err(SynthError::Spec(format!(
                "the built-in share must be in [0, 1], got {share}"
            )));
        }
        if (share > 0.0 && builtin.is_empty()) || (share < 1.0 && other.is_empty()) {
            return Err(SynthError::Spec(format!(
                "a built-in share of {share} needs {} pose sources",
                if builtin.is_empty() {
                    "built-in"
                } else {
                    "other"
                }
            )));
        }
    }
    if spec.count == 0 {
        return Err(SynthError::Spec(
            "the training set needs at least one sample".into(),
        ));
    }
    let ranges_ok = |(a, b): (f32, f32)| a.is_finite() && b.is_finite() && a > 0.0 && a <= b;
    if !ranges_ok(spec.distance_m) || !ranges_ok(spec.camera_height_m) {
        return Err(SynthError::Spec(format!(
            "camera distance {:?} and height {:?} must be positive ranges",
            spec.distance_m, spec.camera_height_m
        )));
    }
    let template = model.template();
    let template_of = |v: u32| {
        template
            .from_full(v as usize)
            .map_or(u32::MAX, |p| p.vertex)
    };
    let intr = spec.sensor.camera.intrinsics;

    let entries: Vec<Result<SampleEntry, SynthError>> = (0..spec.count)
        .into_par_iter()
        .map_init(
            || {
                let mut k = VirtualKinect::new(spec.sensor.clone());
                // Partial scans show the body alone, as after background removal.
                k.room = Room {
                    floor: false,
                    back_wall_z: None,
                };
                (k, SynthFrame::new(intr.width, intr.height), Vec::new())
            },
            |(kinect, frame, posed), i| {
                let mut rng = StdRng::seed_from_u64(frame_seed(spec.seed, i as u64));
                let (shape_text, params) = random_shape(&mut rng);
                let body = model.shape(&params);
                let source = match spec.builtin_share {
                    None => sources[rng.random_range(0..sources.len())],
                    Some(share) => {
                        let pool = if rng.random::<f32>() < share {
                            &builtin
                        } else {
                            &other
                        };
                        pool[rng.random_range(0..pool.len())]
                    }
                };
                let f = rng.random_range(0..source.motion.len());
                let mut pose = source.motion.frames[f].clone();
                let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
                // Centre the body over the origin (motions may walk), then turn it.
                pose.root_translation.x = 0.0;
                pose.root_translation.z = 0.0;
                let q = Quat::from_rotation_y(yaw);
                if let Some(r) = pose.rotations.first_mut() {
                    *r = q * *r;
                }
                body.pose_into(&pose, posed);
                let mesh = TriMesh {
                    vertices: std::mem::take(posed),
                    triangles: body.rest.triangles.clone(),
                };
                let full = sample_surface(&mesh, spec.full_points, &template_of, &mut rng)
                    .ok_or_else(|| SynthError::Spec("posed body has no surface area".into()))?;

                let (lo, hi) = mesh.bbox().unwrap_or((Vec3::ZERO, Vec3::ONE));
                let distance = rng.random_range(spec.distance_m.0..=spec.distance_m.1);
                let height = rng.random_range(spec.camera_height_m.0..=spec.camera_height_m.1);
                let eye = Vec3::new(0.0, height, distance);
                let target = Vec3::new(0.0, 0.5 * (lo.y + hi.y), 0.0);
                let world_to_camera = look_at(eye, target)
                    .ok_or_else(|| SynthError::Spec("degenerate camera placement".into()))?;
                let scene = SceneMesh {
                    vertices: &mesh.vertices,
                    triangles: &mesh.triangles,
                    albedo: Albedo::Uniform([180, 180, 180]),
                };
                kinect.render(&scene, &world_to_camera, rng.random(), frame)?;
                let partial = back_project(
                    frame,
                    &spec.sensor,
                    &world_to_camera,
                    &mesh.triangles,
                    spec.scan_points,
                    &template_of,
                    &mut rng,
                );

                let mut template_vertices = Vec::new();
                template.gather(&mesh.vertices, &mut template_vertices);
                let sample = TrainingSample {
                    index: i as u32,
                    shape: shape_text,
                    source: format!("{}#{f}", source.name),
                    yaw,
                    world_to_camera,
                    full,
                    partial,
                    template_vertices,
                };
                write_sample(dir, &sample)?;
                *posed = mesh.vertices;
                progress();
                Ok(SampleEntry {
                    index: i as u32,
                    file: sample_file_name(i as u32),
                    shape: sample.shape,
                    source: sample.source,
                    full_points: sample.full.len() as u32,
                    partial_points: sample.partial.len() as u32,
                })
            },
        )
        .collect();
    let samples = entries.into_iter().collect::<Result<Vec<_>, _>>()?;
    let meta = TrainingMeta {
        format: "deformstream-synth-training".into(),
        version: TRAINING_FORMAT_VERSION,
        generator: spec.generator.clone(),
        seed: spec.seed,
        sensor: spec.sensor.name.to_string(),
        camera: spec.sensor.camera.clone(),
        vertex_count: model.vertex_count() as u32,
        triangle_count: model.triangles().len() as u32,
        template_vertex_count: template.len() as u32,
        full_points: spec.full_points as u32,
        partial_points: spec.scan_points as u32,
        pose_sources: sources.iter().map(|s| s.name.clone()).collect(),
        samples,
    };
    write_training_meta(dir, &meta)?;
    Ok(meta)
}

/// Back-projects the valid body pixels of `frame` into the world frame, keeping a random
/// subset of at most `max_points` (in pixel order).
fn back_project(
    frame: &SynthFrame,
    sensor: &SensorPreset,
    world_to_camera: &glam::Affine3A,
    triangles: &[[u32; 3]],
    max_points: usize,
    template_of: &dyn Fn(u32) -> u32,
    rng: &mut StdRng,
) -> PointSet {
    let c = &frame.correspondence;
    let intr = sensor.camera.intrinsics;
    let camera_to_world = world_to_camera.inverse();
    let mut keep: Vec<usize> = if c.len() > max_points {
        sample_indices(rng, c.len(), max_points).into_vec()
    } else {
        (0..c.len()).collect()
    };
    keep.sort_unstable();
    let mut out = PointSet::default();
    for k in keep {
        let px = c.pixels[k];
        let Some(&raw) = frame.depth.data.get(px as usize) else {
            continue;
        };
        let z = sensor.camera.depth_m(raw);
        let (u, v) = ((px % intr.width) as f32, (px / intr.width) as f32);
        let p = camera_to_world.transform_point3(intr.backproject(u, v, z));
        let t = c.triangles[k];
        let template_vertex = triangles.get(t as usize).map_or(u32::MAX, |&tri| {
            template_of(dominant_vertex(tri, c.bary[k]))
        });
        out.points.push(p);
        out.triangles.push(t);
        out.bary.push(c.bary[k]);
        out.template_vertex.push(template_vertex);
        out.pixels.push(px);
    }
    out
}
