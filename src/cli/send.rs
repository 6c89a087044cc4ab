//! `deformstream send`: stream a recording's frames to a live `deformstream run tcp://…` node,
//! paced like the sensor (a stand-in for a Kinect driver, and the live path's test harness).

use anyhow::Context;
use deformstream::frame::FrameData;
use deformstream::live::protocol;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Arguments of `deformstream send`.
#[derive(clap::Args, Debug)]
pub struct SendArgs {
    /// Recording to send (any layout `run` reads that has depth images).
    pub recording: PathBuf,
    /// Address of the listening node (`deformstream run tcp://0.0.0.0:7000`).
    #[arg(long, default_value = "127.0.0.1:7000")]
    pub to: String,
    /// Frames per second to send at (default: the recording's own timestamps).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Send as fast as the socket takes them (stress test of the drop-oldest queue).
    #[arg(long, conflicts_with = "fps")]
    pub flood: bool,
    /// Start over at the end.
    #[arg(long = "loop")]
    pub looping: bool,
    /// Send at most N frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Stamp each frame with the wall clock as it is sent (Unix seconds, as a camera driver
    /// stamps its frames) instead of the recording's time: the node then also reports latency
    /// from the sensor stamp.
    #[arg(long)]
    pub stamp_now: bool,
    /// Camera preset or TOML file overriding the recording's.
    #[arg(long)]
    pub camera: Option<String>,
    #[command(flatten)]
    pub topics: super::BagTopicArgs,
}

/// Runs `deformstream send`.
pub fn run(args: SendArgs) -> anyhow::Result<()> {
    let camera = args.camera.as_deref().map(super::camera_arg).transpose()?;
    // The same opening as `run`, so the recording's warnings (dropped index entries) are logged.
    let rec = super::run::open_recording(&args.recording, camera.as_ref(), &args.topics)?;
    let mut stream = std::net::TcpStream::connect(&args.to).with_context(|| {
        format!(
            "connecting to {} (is `deformstream run tcp://{}` listening?)",
            args.to, args.to
        )
    })?;
    stream.set_nodelay(true).ok();
    let mut buf = Vec::new();
    let started = Instant::now();
    let t0 = rec.frames.first().map_or(0.0, |f| f.timestamp);
    let span = rec.duration() + 1.0 / 30.0;
    let mut sent = 0usize;
    'outer: for lap in 0.. {
        for fr in &rec.frames {
            if args.frames.is_some_and(|m| sent >= m) {
                break 'outer;
            }
            let frame = match deformstream::source::decode(fr, &rec) {
                Ok(f) => f,
                Err(e) => {
                    tracing::warn!("skipping frame {}: {e}", fr.index);
                    continue;
                }
            };
            let FrameData::Rgbd { depth, rgb } = &frame.data else {
                anyhow::bail!(
                    "{}: point-cloud frames cannot be sent; send depth recordings",
                    fr.path.display()
                );
            };
            let rel = match args.fps {
                Some(fps) => sent as f64 / fps,
                None => fr.timestamp - t0 + lap as f64 * span,
            };
            if !args.flood {
                if let Some(wait) = (started + Duration::from_secs_f64(rel.max(0.0)))
                    .checked_duration_since(Instant::now())
                {
                    std::thread::sleep(wait);
                }
            }
            let stamp = if args.stamp_now {
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64())
            } else {
                fr.timestamp + lap as f64 * span
            };
            protocol::encode(stamp, &frame.camera, depth, rgb.as_ref(), &mut buf);
            if let Err(e) = stream.write_all(&buf) {
                eprintln!("the node closed the connection after {sent} frames: {e}");
                break 'outer;
            }
            sent += 1;
        }
        if !args.looping {
            break;
        }
    }
    eprintln!(
        "sent {sent} frames in {:.2} s",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
