//! `deformstream synth`: render a synthetic Kinect recording of the MakeHuman body with
//! ground truth, or (`synth shapes`) a training set of posed bodies.

use anyhow::{bail, Context, Result};
use deformstream::body::motion::{self, BUILTIN_NAMES};
use deformstream::body::{bvh, BodyModel, Motion, ShapeParams};
use deformstream::synth::framing::{
    follow_offsets, frame_ranges, placed_pose, torso_in_view, Placement, SubjectStart,
};
use deformstream::synth::human::{triangle_colours, MotionSource};
use deformstream::synth::recording::{write_recording, RecordingSpec, SceneDescription};
use deformstream::synth::shapes::{write_training_set, PoseSource, TrainingSpec};
use deformstream::synth::tum::RgbFormat;
use deformstream::synth::{Albedo, FrameSource, Room, SensorPreset, SENSOR_PRESET_NAMES};
use glam::Vec3;
use std::path::{Path, PathBuf};

/// Arguments of `deformstream synth`.
///
/// Renders a recording in TUM RGB-D layout (`rgb/`, `depth/` 16-bit PNG in millimetres,
/// `rgb.txt`, `depth.txt`, `associations.txt`, `camera.toml`) plus `groundtruth/` (posed
/// vertices, pose, camera pose and, per valid depth pixel, the body triangle and barycentric
/// point it shows; layout in `groundtruth/README.md`). The camera is aimed at the subject: its
/// start position and heading (a motion-capture clip starts wherever the actor stood) are
/// moved to where the rest body stands, facing the camera, which stands `--distance` metres
/// in front of it at `--height` metres; `--yaw-deg` turns the subject from there and
/// `--framing follow` moves the camera with it. Frames where the subject's torso leaves the
/// view are named in a warning. Same arguments and seed give byte-identical files.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SynthArgs {
    #[command(subcommand)]
    command: Option<SynthCommand>,
    #[command(flatten)]
    recording: RecordingArgs,
}

#[derive(clap::Subcommand, Debug)]
enum SynthCommand {
    /// Write a training set: random body shapes in built-in and BVH poses, turned about the
    /// vertical axis, as full surfaces and single-view partial scans with correspondences.
    Shapes(ShapesArgs),
}

#[derive(clap::Args, Debug)]
struct RecordingArgs {
    /// Motion: a built-in name (arms, squat, twist, step-turn) or a BVH file (CMU `mb_`,
    /// `max_`, `daz_` or `asf_` naming).
    #[arg(long, default_value = "arms")]
    motion: String,
    /// Body shape: a preset (default, female, male, heavy, thin, muscular, tall, short, old),
    /// `key=value` settings in [0, 1] (gender, age, muscle, weight, height, african, asian,
    /// caucasian), or both: "male,weight=0.7".
    #[arg(long, default_value = "default")]
    shape: String,
    /// Camera preset: kinect-v1, kinect-v1-qvga, kinect-v2, azure-nfov-unbinned,
    /// azure-nfov-binned.
    #[arg(long, default_value = "kinect-v1")]
    camera: String,
    /// Horizontal distance from the camera to the body's vertical axis, metres.
    #[arg(long, default_value_t = 1.8)]
    distance: f32,
    /// Camera height above the floor, metres.
    #[arg(long, default_value_t = 1.3)]
    height: f32,
    /// Height of the point on the body's axis the camera looks at (default: --height, a
    /// level camera).
    #[arg(long)]
    look_at_height: Option<f32>,
    /// Turn the subject about the vertical axis, degrees, from facing the camera at its first
    /// frame (positive: to its left; 90 shows its right side, 180 its back).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    yaw_deg: f32,
    /// Camera framing: `start` aims at the subject's first frame and stays put; `follow`
    /// moves the camera with the subject's path (smoothed over half a second), so a run or a
    /// walk stays in view.
    #[arg(long, value_enum, default_value_t = Framing::Start)]
    framing: Framing,
    /// Frames to render (default: the whole motion from --start).
    #[arg(long)]
    frames: Option<usize>,
    /// Frame rate of the recording; the motion is resampled to it.
    #[arg(long, default_value_t = 30.0)]
    fps: f32,
    /// Duration of a built-in motion, seconds (it plays faster or slower to fit; default:
    /// its natural length). Ignored for BVH files.
    #[arg(long)]
    duration: Option<f32>,
    /// Motion time of the first frame, seconds.
    #[arg(long, default_value_t = 0.0)]
    start: f32,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// No floor (y = 0).
    #[arg(long)]
    no_floor: bool,
    /// Distance of the back wall behind the body, metres.
    #[arg(long, default_value_t = 1.5)]
    wall: f32,
    /// No back wall.
    #[arg(long)]
    no_wall: bool,
    /// Scale of the axial and lateral noise (0 = noise-free depth, dropouts stay).
    #[arg(long, default_value_t = 1.0)]
    noise_scale: f32,
    /// Store posed vertices and per-pixel correspondence every N-th frame (pose and camera
    /// are stored on every frame); larger N keeps shipped recordings small.
    #[arg(long, default_value_t = 1)]
    dense_every: u32,
    /// Colour image format: png (lossless, as TUM) or jpg (a third of the size).
    #[arg(long, value_enum, default_value_t = RgbFileFormat::Png)]
    rgb_format: RgbFileFormat,
    /// JPEG quality for --rgb-format jpg, 1–100.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: u8,
    /// Replace an existing recording in --out.
    #[arg(long)]
    force: bool,
    /// Several people instead of one: `MOTION[:SHAPE[:X[:Z[:VX]]]]`, once per person. Each
    /// stands X m to the right of the rest body's spot and Z m nearer the camera, faces the
    /// camera (turned by --yaw-deg), and moves VX m/s to the right (negative: left) on top of
    /// its motion. `--person arms:default:-0.9:0.35:0.6 --person twist:tall:0.9:-0.35:-0.6`
    /// renders two people crossing, the near one hiding the far one. The ground truth names
    /// each person's part of the mesh (`people` in meta.json); --motion and --shape are then
    /// not used.
    #[arg(long, value_name = "SPEC")]
    person: Vec<String>,
    /// Output folder.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
}

/// One `--person` of a several-people recording.
#[derive(Clone, Debug, PartialEq)]
struct PersonSpec {
    motion: String,
    shape: String,
    at: Vec3,
    vx: f32,
}

impl PersonSpec {
    /// Parses `MOTION[:SHAPE[:X[:Z[:VX]]]]`.
    fn parse(spec: &str) -> Result<Self> {
        let parts: Vec<&str> = spec.split(':').collect();
        if parts.len() > 5 || parts[0].is_empty() {
            bail!("--person {spec:?}: expected MOTION[:SHAPE[:X[:Z[:VX]]]]");
        }
        let num = |i: usize, name: &str| -> Result<f32> {
            match parts.get(i) {
                None | Some(&"") => Ok(0.0),
                Some(v) => v
                    .parse::<f32>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .with_context(|| {
                        format!("--person {spec:?}: {name} must be a number, got {v:?}")
                    }),
            }
        };
        Ok(Self {
            motion: parts[0].to_string(),
            shape: parts
                .get(1)
                .filter(|s| !s.is_empty())
                .unwrap_or(&"default")
                .to_string(),
            at: Vec3::new(num(2, "X")?, 0.0, num(3, "Z")?),
            vx: num(4, "VX")?,
        })
    }
}

/// How the camera frames the subject.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Framing {
    /// Aimed at the subject's start, static.
    Start,
    /// Moves with the subject's smoothed path.
    Follow,
}

/// Seconds the following camera's path is smoothed over.
const FOLLOW_SMOOTHING_S: f32 = 0.5;

/// Colour image file format.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum RgbFileFormat {
    /// Lossless PNG.
    Png,
    /// JPEG.
    Jpg,
}

/// Arguments of `deformstream synth shapes`.
#[derive(clap::Args, Debug)]
struct ShapesArgs {
    /// Number of posed bodies.
    #[arg(long)]
    count: usize,
    /// Output folder (`meta.json`, `README.md`, `samples/NNNNNN.bin.gz`).
    #[arg(long)]
    out: PathBuf,
    /// Seed of everything random.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Surface samples per body.
    #[arg(long, default_value_t = 4096)]
    points: usize,
    /// Most partial-scan points per body (a random subset of the body's depth pixels).
    #[arg(long, default_value_t = 4096)]
    scan_points: usize,
    /// Camera preset of the partial scans.
    #[arg(long, default_value = "kinect-v1")]
    camera: String,
    /// BVH files or folders of them to draw poses from, besides the built-in motions
    /// (e.g. ../shared/data/mocap).
    #[arg(long = "bvh")]
    bvh: Vec<PathBuf>,
    /// Fraction of the bodies posed from the built-in motions, the rest from the BVH clips
    /// (default: every pose source alike; many clips then dilute the built-in poses).
    #[arg(long, value_name = "F")]
    builtin_share: Option<f32>,
    /// Replace an existing training set in --out.
    #[arg(long)]
    force: bool,
}

/// Runs `deformstream synth`.
pub fn run(args: SynthArgs) -> Result<()> {
    match args.command {
        Some(SynthCommand::Shapes(a)) => run_shapes(a),
        None => run_recording(args.recording),
    }
}

fn sensor(name: &str) -> Result<SensorPreset> {
    SensorPreset::by_name(name).with_context(|| {
        format!(
            "unknown camera preset {name:?} (known: {})",
            SENSOR_PRESET_NAMES.join(", ")
        )
    })
}

/// Removes what an earlier recording or training set left in `out` (only the names these
/// tools write), or refuses without `--force`.
fn prepare_out(out: &Path, names: &[&str], force: bool) -> Result<()> {
    let existing: Vec<&str> = names
        .iter()
        .copied()
        .filter(|n| out.join(n).exists())
        .collect();
    if !existing.is_empty() {
        if !force {
            bail!(
                "{} already holds output ({}); pass --force to replace it",
                out.display(),
                existing.join(", ")
            );
        }
        for n in existing {
            let p = out.join(n);
            let r = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            r.with_context(|| format!("removing {}", p.display()))?;
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))
}

fn generator() -> String {
    format!("deformstream {} synth", env!("CARGO_PKG_VERSION"))
}

fn run_recording(a: RecordingArgs) -> Result<()> {
    let out = a.out.clone().context("--out DIR is required")?;
    let mut preset = sensor(&a.camera)?;
    if a.noise_scale.is_nan() || a.noise_scale < 0.0 {
        bail!("--noise-scale must be ≥ 0, got {}", a.noise_scale);
    }
    preset.model.axial_noise_scale *= a.noise_scale;
    preset.model.lateral_noise_scale *= a.noise_scale;
    if a.fps.is_nan() || a.fps <= 0.0 || a.fps > 1000.0 {
        bail!("--fps must be in (0, 1000], got {}", a.fps);
    }
    let positive = |x: f32| x.is_finite() && x > 0.0;
    let geometry_ok = positive(a.distance)
        && a.height.is_finite()
        && positive(a.wall)
        && a.start.is_finite()
        && a.start >= 0.0;
    if !geometry_ok {
        bail!("--distance and --wall must be positive, --height finite and --start ≥ 0");
    }
    if !a.person.is_empty() {
        return run_crowd(a, out, preset);
    }
    let params = ShapeParams::parse(&a.shape).with_context(|| format!("--shape {:?}", a.shape))?;
    let model = BodyModel::load_default().context("loading the body asset")?;
    let body = model.shape(&params);
    let motion = load_motion(&a.motion, a.duration, a.fps, &body.skeleton)?;
    if !a.yaw_deg.is_finite() {
        bail!("--yaw-deg must be finite, got {}", a.yaw_deg);
    }
    let start_pose = placed_pose(&body, &motion, &Placement::IDENTITY, a.start);
    let start = SubjectStart::of_pose(&body, &start_pose);
    let rest = SubjectStart::of_pose(&body, &deformstream::body::Pose::rest());
    let source = MotionSource {
        body: &body,
        motion: &motion,
        fps: a.fps,
        start_s: a.start,
        placement: Placement::facing_camera(start, rest, a.yaw_deg.to_radians()),
    };
    tracing::debug!(
        "subject starts at ({:.2}, {:.2}) m facing {:.0}°; placed facing the camera, turned {:.0}°",
        start.position.x,
        start.position.z,
        start.heading.to_degrees(),
        a.yaw_deg
    );
    let available = source.frame_count();
    let frames = a.frames.unwrap_or(available);
    if frames == 0 || frames > available {
        bail!(
            "motion {:?} gives {available} frames at {} fps from {} s; asked for {frames}",
            a.motion,
            a.fps,
            a.start
        );
    }
    prepare_out(&out, &RECORDING_FILES, a.force)?;
    let colours = triangle_colours(&model);
    let bones = body.skeleton.names.clone();
    let scene = SceneDescription {
        rest: &body.rest,
        albedo: Albedo::PerTriangle(&colours),
        bones: &bones,
    };
    let poses: Vec<_> = (0..frames).map(|i| source.placed_pose(i)).collect();
    let camera_path = match a.framing {
        Framing::Start => Vec::new(),
        Framing::Follow => follow_offsets(&body, &poses, a.fps, FOLLOW_SMOOTHING_S),
    };
    let spec = RecordingSpec {
        camera_path,
        ..recording_spec(&a, preset, frames)
    };
    let bar = super::progress::counter(frames as u64, "frames");
    let summary = write_recording(&out, &spec, &scene, &source, &|| bar.inc(1))
        .with_context(|| format!("writing the recording to {}", out.display()))?;
    bar.finish_and_clear();
    warn_out_of_view(&body, &poses, &spec, &summary.body_pixels, a.framing)?;
    outln!(
        "{}: {} frames of {:?} ({}), {} at {:.2} m; {:.0} body pixels and {:.1} % valid depth per frame",
        out.display(),
        summary.frames,
        a.motion,
        a.shape,
        spec.sensor.name,
        a.distance,
        summary.mean_body_pixels,
        100.0 * summary.mean_valid_fraction
    );
    Ok(())
}

/// The recording the arguments ask for, of `frames` frames from `preset`: static camera, one
/// person, motion and shape as given (callers replace what differs).
fn recording_spec(a: &RecordingArgs, preset: SensorPreset, frames: usize) -> RecordingSpec {
    RecordingSpec {
        sensor: preset,
        room: Room {
            floor: !a.no_floor,
            back_wall_z: (!a.no_wall).then_some(-a.wall),
        },
        eye: Vec3::new(0.0, a.height, a.distance),
        target: Vec3::new(0.0, a.look_at_height.unwrap_or(a.height), 0.0),
        camera_path: Vec::new(),
        frames,
        fps: a.fps,
        seed: a.seed,
        dense_every: a.dense_every.max(1),
        motion: a.motion.clone(),
        shape: a.shape.clone(),
        generator: generator(),
        rgb_format: match a.rgb_format {
            RgbFileFormat::Png => RgbFormat::Png,
            RgbFileFormat::Jpg => RgbFormat::Jpeg {
                quality: a.jpeg_quality,
            },
        },
        people: Vec::new(),
    }
}

/// The files a recording writes into its folder.
const RECORDING_FILES: [&str; 7] = [
    "rgb",
    "depth",
    "groundtruth",
    "rgb.txt",
    "depth.txt",
    "associations.txt",
    "camera.toml",
];

/// `synth --person …`: several people in one recording ([`deformstream::synth::crowd`]).
fn run_crowd(a: RecordingArgs, out: PathBuf, preset: SensorPreset) -> Result<()> {
    use deformstream::synth::crowd::{Crowd, Walker};
    if a.framing == Framing::Follow {
        bail!("--framing follow follows one subject; with --person the camera stays put");
    }
    if !a.yaw_deg.is_finite() {
        bail!("--yaw-deg must be finite, got {}", a.yaw_deg);
    }
    let specs: Vec<PersonSpec> = a
        .person
        .iter()
        .map(|s| PersonSpec::parse(s))
        .collect::<Result<_>>()?;
    let model = BodyModel::load_default().context("loading the body asset")?;
    let mut bodies = Vec::new();
    for p in &specs {
        let params = ShapeParams::parse(&p.shape)
            .with_context(|| format!("--person shape {:?}", p.shape))?;
        bodies.push(model.shape(&params));
    }
    let mut motions = Vec::new();
    for (p, body) in specs.iter().zip(&bodies) {
        motions.push(load_motion(&p.motion, a.duration, a.fps, &body.skeleton)?);
    }
    let walkers: Vec<Walker> = specs
        .iter()
        .zip(bodies.iter().zip(&motions))
        .map(|(p, (body, motion))| {
            let start_pose = placed_pose(body, motion, &Placement::IDENTITY, a.start);
            let start = SubjectStart::of_pose(body, &start_pose);
            let rest = SubjectStart::of_pose(body, &deformstream::body::Pose::rest());
            let mut placement = Placement::facing_camera(start, rest, a.yaw_deg.to_radians());
            placement.to += p.at;
            Walker {
                source: MotionSource {
                    body,
                    motion,
                    fps: a.fps,
                    start_s: a.start,
                    placement,
                },
                velocity: Vec3::new(p.vx, 0.0, 0.0),
            }
        })
        .collect();
    let crowd = Crowd::new(walkers);
    let available = crowd.frame_count();
    let frames = a.frames.unwrap_or(available);
    if frames == 0 || frames > available {
        bail!(
            "the shortest motion gives {available} frames at {} fps from {} s; asked for {frames}",
            a.fps,
            a.start
        );
    }
    prepare_out(&out, &RECORDING_FILES, a.force)?;
    let rest = crowd.rest_mesh();
    let one = triangle_colours(&model);
    let colours: Vec<[u8; 3]> = specs.iter().flat_map(|_| one.iter().copied()).collect();
    let bones = bodies[0].skeleton.names.clone();
    let scene = SceneDescription {
        rest: &rest,
        albedo: Albedo::PerTriangle(&colours),
        bones: &bones,
    };
    let names = |f: fn(&PersonSpec) -> &String| -> Vec<String> {
        specs.iter().map(|p| f(p).clone()).collect()
    };
    let (motion_names, shape_names) = (names(|p| &p.motion), names(|p| &p.shape));
    let spec = RecordingSpec {
        motion: motion_names.join(" + "),
        shape: shape_names.join(" + "),
        people: crowd.people_meta(&motion_names, &shape_names),
        ..recording_spec(&a, preset, frames)
    };
    let bar = super::progress::counter(frames as u64, "frames");
    let summary = write_recording(&out, &spec, &scene, &crowd, &|| bar.inc(1))
        .with_context(|| format!("writing the recording to {}", out.display()))?;
    bar.finish_and_clear();
    outln!(
        "{}: {} frames of {} people ({}), {} at {:.2} m; {:.0} body pixels and {:.1} % valid depth per frame",
        out.display(),
        summary.frames,
        specs.len(),
        spec.motion,
        spec.sensor.name,
        a.distance,
        summary.mean_body_pixels,
        100.0 * summary.mean_valid_fraction
    );
    Ok(())
}

/// Warns, naming the frames, where the subject's torso (pelvis, chest, neck, head) is partly
/// or wholly outside the image or the sensor's depth range, or no pixel shows the body.
fn warn_out_of_view(
    body: &deformstream::body::ShapedBody,
    poses: &[deformstream::body::Pose],
    spec: &RecordingSpec,
    body_pixels: &[u32],
    framing: Framing,
) -> Result<()> {
    let range = (spec.sensor.model.min_depth_m, spec.sensor.model.max_depth_m);
    let intr = &spec.sensor.camera.intrinsics;
    let (mut partly, mut outside) = (Vec::new(), Vec::new());
    for (i, pose) in poses.iter().enumerate() {
        let view = torso_in_view(body, pose, &spec.world_to_camera(i)?, intr, range);
        if view.none() || body_pixels.get(i) == Some(&0) {
            outside.push(i as u32);
        } else if !view.full() {
            partly.push(i as u32);
        }
    }
    let hint = match framing {
        Framing::Start => "(try --framing follow, a larger --distance or another --yaw-deg)",
        Framing::Follow => "(try a larger --distance or another --yaw-deg)",
    };
    if !outside.is_empty() {
        eprintln!(
            "warning: the subject is out of view (its torso outside the image or the depth range, or no body pixel) in {} of {} frames: {} {hint}",
            outside.len(),
            poses.len(),
            frame_ranges(&outside)
        );
    }
    if !partly.is_empty() {
        eprintln!(
            "warning: the subject's torso is partly out of view in {} of {} frames: {}{}",
            partly.len(),
            poses.len(),
            frame_ranges(&partly),
            if outside.is_empty() {
                format!(" {hint}")
            } else {
                String::new()
            }
        );
    }
    Ok(())
}

/// A built-in motion (generated for this body's skeleton so its feet stay planted) or a BVH
/// file retargeted onto it.
fn load_motion(
    name: &str,
    duration: Option<f32>,
    fps: f32,
    skeleton: &deformstream::body::Skeleton,
) -> Result<Motion> {
    if BUILTIN_NAMES.contains(&name) {
        let d = match duration {
            Some(d) if d > 0.0 && d.is_finite() => d,
            Some(d) => bail!("--duration must be positive, got {d}"),
            None => motion::default_duration(name).unwrap_or(5.0),
        };
        return motion::procedural(name, d, fps, skeleton)
            .with_context(|| format!("generating motion {name:?}"));
    }
    let path = Path::new(name);
    let is_bvh = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("bvh"));
    if !is_bvh {
        bail!(
            "unknown motion {name:?}: expected a built-in motion ({}) or a .bvh file",
            BUILTIN_NAMES.join(", ")
        );
    }
    let opts = bvh::BvhOptions {
        target_fps: fps,
        ..Default::default()
    };
    bvh::load_with(path, skeleton, &opts)
        .with_context(|| format!("loading motion {}", path.display()))
}

fn run_shapes(a: ShapesArgs) -> Result<()> {
    if a.count == 0 {
        bail!("--count must be at least 1");
    }
    if a.points == 0 || a.scan_points == 0 {
        bail!("--points and --scan-points must be at least 1");
    }
    let preset = sensor(&a.camera)?;
    let model = BodyModel::load_default().context("loading the body asset")?;
    let default_body = model.shape(&ShapeParams::default());
    let mut sources = Vec::new();
    for name in BUILTIN_NAMES {
        let m = motion::builtin(name).with_context(|| format!("generating motion {name:?}"))?;
        sources.push(PoseSource {
            name: name.to_string(),
            motion: m,
        });
    }
    for p in &a.bvh {
        for file in bvh_files(p)? {
            let m = bvh::load(&file, &default_body.skeleton)
                .with_context(|| format!("loading motion {}", file.display()))?;
            let name = file.file_name().map_or_else(
                || file.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            sources.push(PoseSource { name, motion: m });
        }
    }
    if a.bvh.is_empty() {
        eprintln!("note: poses from the built-in motions only; add --bvh DIR for motion capture");
    }
    prepare_out(&a.out, &["samples", "meta.json", "README.md"], a.force)?;
    let spec = TrainingSpec {
        sensor: preset,
        full_points: a.points,
        scan_points: a.scan_points,
        generator: generator(),
        builtin_share: a.builtin_share,
        ..TrainingSpec::new(a.count, a.seed)
    };
    let bar = super::progress::counter(a.count as u64, "bodies");
    let meta = write_training_set(&a.out, &spec, &model, &sources, &|| bar.inc(1))
        .with_context(|| format!("writing the training set to {}", a.out.display()))?;
    bar.finish_and_clear();
    let mean_partial = meta
        .samples
        .iter()
        .map(|s| s.partial_points as f64)
        .sum::<f64>()
        / meta.samples.len() as f64;
    outln!(
        "{}: {} bodies from {} pose sources, {} surface points and {:.0} scan points each",
        a.out.display(),
        meta.samples.len(),
        meta.pose_sources.len(),
        meta.full_points,
        mean_partial
    );
    Ok(())
}

/// A BVH file, or the `.bvh` files of a folder (sorted, so the set is reproducible).
fn bvh_files(p: &Path) -> Result<Vec<PathBuf>> {
    if p.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(p)
            .with_context(|| format!("reading {}", p.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|f| f.extension().is_some_and(|e| e.eq_ignore_ascii_case("bvh")))
            .collect();
        files.sort();
        if files.is_empty() {
            bail!("{} holds no .bvh files", p.display());
        }
        Ok(files)
    } else if p.is_file() {
        Ok(vec![p.to_path_buf()])
    } else {
        bail!("--bvh {}: no such file or folder", p.display())
    }
}
