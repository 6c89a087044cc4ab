//! Command-line interface. Each subcommand lives in its own file with its clap `Args` and a
//! `run` function; this file dispatches and holds the stdout macros.

use clap::{Parser, Subcommand};
use deformstream::register::SubjectHeight;
use std::process::ExitCode;

/// Writes to stdout for the `outln!` / `out!` macros. A reader that has gone away
/// (`deformstream info REC | head`) ends the output, not the command: the files a command
/// writes are still written. Any other write error is reported once on stderr.
pub(crate) fn write_stdout(args: std::fmt::Arguments, newline: bool) {
    use std::io::Write;
    use std::sync::atomic::{AtomicBool, Ordering};
    static REPORTED: AtomicBool = AtomicBool::new(false);
    let mut out = std::io::stdout().lock();
    let written = out.write_fmt(args).and_then(|()| {
        if newline {
            out.write_all(b"\n")
        } else {
            Ok(())
        }
    });
    if let Err(e) = written {
        if e.kind() != std::io::ErrorKind::BrokenPipe && !REPORTED.swap(true, Ordering::Relaxed) {
            eprintln!("warning: could not write to stdout: {e}");
        }
    }
}

/// `println!` that does not panic when stdout is closed (see [`write_stdout`]).
macro_rules! outln {
    () => {
        $crate::cli::write_stdout(format_args!(""), true)
    };
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!($($arg)*), true)
    };
}

/// `print!` that does not panic when stdout is closed (see [`write_stdout`]).
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!($($arg)*), false)
    };
}

mod basis;
mod bench;
mod body;
mod densify;
mod eval;
mod info;
mod matching;
mod model;
mod progress;
mod run;
mod send;
mod synth;
mod train;

/// deformstream: track a deformable human template through Kinect-style RGB-D recordings
/// and stream registration and dense correspondence to the rerun viewer.
#[derive(Parser, Debug)]
#[command(name = "deformstream", version, about, long_about = None)]
struct Cli {
    /// More log output (-v: debug, -vv: trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Only warnings and errors.
    #[arg(short, long, global = true)]
    quiet: bool,
    /// Without a subcommand: `run` on the shipped default recording.
    #[command(subcommand)]
    command: Option<Command>,
}

/// `deformstream` with no subcommand behaves as `deformstream run` with its defaults.
#[derive(Parser, Debug)]
struct RunDefaults {
    #[command(flatten)]
    args: run::RunArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Replay a recording (or listen for live frames) through the pipeline into the rerun viewer.
    Run(run::RunArgs),
    /// Stream a recording to a live node over TCP, paced like the sensor.
    Send(send::SendArgs),
    /// Print a recording's format, frame count, resolution, duration, intrinsics and depth statistics.
    Info(info::InfoArgs),
    /// Build the project's body asset from the MakeHuman data.
    Body(body::BodyArgs),
    /// Render synthetic recordings (or training shapes) with ground truth from a virtual Kinect.
    Synth(synth::SynthArgs),
    /// Build and inspect the deformation basis (nodes, supports, conditioning).
    Basis(basis::BasisArgs),
    /// Sparse-to-dense: deform the template to a target cloud from a few keypoint pairs.
    Densify(densify::DensifyArgs),
    /// Registration accuracy on a recording (vs its ground truth), in several modes side by side.
    Eval(eval::EvalArgs),
    /// Replay a recording as fast as possible and report fps, per-stage latency and memory.
    Bench(bench::BenchArgs),
    /// Dense correspondence between two frames through the template; writes the map.
    Match(matching::MatchArgs),
    /// Train the latent prior (PointNet auto-encoder) on a `synth shapes` set.
    Train(train::TrainArgs),
    /// Inspect and evaluate latent-prior models (held-out reconstruction error).
    Model(model::ModelArgs),
}

/// Parses the command line, sets up logging, runs the subcommand and maps errors to exit codes.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose, cli.quiet);
    let command = cli
        .command
        .unwrap_or_else(|| Command::Run(RunDefaults::parse_from(["deformstream"]).args));
    let result = match command {
        Command::Run(a) => run::run(a),
        Command::Send(a) => send::run(a),
        Command::Info(a) => info::run(a),
        Command::Body(a) => body::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Basis(a) => basis::run(a),
        Command::Densify(a) => densify::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Match(a) => matching::run(a),
        Command::Train(a) => train::run(a),
        Command::Model(a) => model::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The pipeline's several-people option for `--people N`: `None` for one person.
pub fn people_option(n: usize) -> anyhow::Result<Option<deformstream::people::PeopleConfig>> {
    match n {
        0 => anyhow::bail!("--people must be at least 1, got 0"),
        1 => Ok(None),
        n => Ok(Some(deformstream::people::PeopleConfig {
            max_people: n,
            ..Default::default()
        })),
    }
}

/// Resolves a `--camera` argument the same way for every subcommand: an existing file is read
/// by the recording loader (camera TOML or Open3D intrinsics JSON); anything else must be one
/// of the shipped presets.
pub fn camera_arg(spec: &str) -> anyhow::Result<deformstream::CameraConfig> {
    use anyhow::Context;
    let path = std::path::Path::new(spec);
    if path.is_file() {
        return deformstream::source::load_camera_file(path).context("reading --camera");
    }
    deformstream::config::resolve_camera(spec).context("--camera")
}

fn init_logging(verbose: u8, quiet: bool) {
    let level = match (quiet, verbose) {
        (true, _) => "warn",
        (false, 0) => "info",
        (false, 1) => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(format!("deformstream={level},warn"))
    });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

/// What is known about the subject, for the commands that register (flattened into their
/// arguments).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SubjectArgs {
    /// The subject's standing height in metres when known (e.g. 1.88), or `estimate`: the
    /// regularisers then measure the deformation from the template scaled to it
    /// (`register.subject_height_m`). An estimate comes from the first 30 frames that show
    /// the legs and is then held; from the upper body alone the height stays the template's.
    /// Without it the template's 1.66 m body holds a taller or shorter subject back.
    #[arg(long, value_name = "M|estimate")]
    pub subject_height: Option<SubjectHeight>,
}

impl SubjectArgs {
    /// Sets `register.subject_height_m` from `--subject-height` and checks it.
    pub fn apply(&self, cfg: &mut deformstream::config::RunConfig) -> anyhow::Result<()> {
        if let Some(h) = self.subject_height {
            cfg.register.subject_height_m = h;
            cfg.register
                .validate()
                .map_err(|e| anyhow::anyhow!("--subject-height {h}: {e}"))?;
            match h {
                SubjectHeight::Known(h) => tracing::info!(
                    "subject height {h:.3} m (given): ARAP and volume measure from the template scaled to it"
                ),
                SubjectHeight::Estimate => tracing::info!(
                    "subject height: estimated from the first full-body frames of each track"
                ),
                SubjectHeight::Template => {}
            }
        }
        Ok(())
    }
}

/// Which topics of a ROS 2 bag to read, for the commands that read recordings (flattened
/// into their arguments). Unset, each is found by type and encoding (`info` shows which).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct BagTopicArgs {
    /// ROS 2 bags and ros2://: the depth sensor_msgs/Image topic (16UC1 or 32FC1), or a
    /// PointCloud2 topic (live default: /camera/depth/image_raw).
    #[arg(long, value_name = "TOPIC")]
    pub depth_topic: Option<String>,
    /// ROS 2 bags and ros2://: the colour Image topic (rgb8 or bgr8, or a CompressedImage);
    /// `none` reads no colour (live default: /camera/color/image_raw).
    #[arg(long, value_name = "TOPIC")]
    pub color_topic: Option<String>,
    /// ROS 2 bags and ros2://: the sensor_msgs/CameraInfo topic the intrinsics come from
    /// (live default: /camera/depth/camera_info).
    #[arg(long, value_name = "TOPIC")]
    pub camera_info_topic: Option<String>,
}

impl BagTopicArgs {
    /// The library's form.
    pub fn topics(&self) -> deformstream::source::BagTopics {
        deformstream::source::BagTopics {
            depth: self.depth_topic.clone(),
            color: self.color_topic.clone(),
            camera_info: self.camera_info_topic.clone(),
        }
    }
}
