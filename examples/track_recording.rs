//! The library without the pipeline: open a recording, segment and register its frames one
//! after another, and print where a few scan points land on the rest template.
//!
//! ```sh
//! cargo run --release --example track_recording                 # recordings/arms, 10 frames
//! cargo run --release --example track_recording -- DIR 30       # any recording `run` reads
//! ```

use deformstream::preprocess::{PreprocessConfig, Preprocessor};
use deformstream::register::{shipped_basis, RegisterConfig, Registrar};
use deformstream::source;
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = args.next().map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("recordings/arms"),
        PathBuf::from,
    );
    let frames: usize = args.next().map_or(Ok(10), |n| n.parse())?;

    // A recording lists its frames lazily; each is decoded on demand.
    let recording = source::open(&path, None)?;
    // The preprocessor keeps state between frames (the tracked floor): one per stream.
    let mut preprocess = Preprocessor::new(PreprocessConfig::default());
    // The registrar carries the track from frame to frame: the shipped template and basis and
    // the committed model. The first frame cold-starts, the others warm-start.
    let mut registrar = Registrar::with_default_model(RegisterConfig::default())?;
    let template = shipped_basis()?.template;

    for frame_ref in recording.frames.iter().take(frames) {
        let frame = source::decode(frame_ref, &recording)?;
        let scan = preprocess.process(&frame)?;
        let result = registrar.register(&scan, &frame.camera.intrinsics);
        println!(
            "frame {:3}: {:?}, {} scan points, {} evaluations, {:.1} ms, inlier ratio {:.2}",
            frame_ref.index,
            result.state,
            scan.points.len(),
            result.iterations,
            result.timings.total_ms,
            result.quality.inlier_ratio
        );
        // Dense correspondence: every scan point has a point on the template surface (a
        // triangle and barycentric coordinates); here, its position on the rest template.
        let step = (scan.points.len() / 3).max(1);
        for (j, hit) in result.scan_to_template.iter().enumerate().step_by(step) {
            let [a, b, c] = template.mesh.triangles[hit.triangle as usize];
            let v = |i: u32| template.mesh.vertices[i as usize];
            let rest = v(a) * hit.bary[0] + v(b) * hit.bary[1] + v(c) * hit.bary[2];
            let p = scan.points[j];
            println!(
                "    scan point {j:4} at ({:+.2}, {:+.2}, {:.2}) m -> rest template ({:+.2}, {:.2}, {:+.2}) m, {:.1} mm off the surface",
                p.x,
                p.y,
                p.z,
                rest.x,
                rest.y,
                rest.z,
                hit.distance * 1e3
            );
        }
    }
    Ok(())
}
