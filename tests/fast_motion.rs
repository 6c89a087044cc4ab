//! Fast-motion regression: short full-body renders of held-out CMU clips (a camera that
//! follows the body, unseen body shapes) tracked with the default settings and with the
//! `fast-motion` preset. The thresholds are the trackers' measured capability with a margin
//! (`docs/experiments/fast-motion.md` has the figures): a change that breaks fast motion fails
//! here, before the suite (`scripts/fast-motion-suite`) would show it.
//!
//! Needs `../shared/data/mocap`; skips with a message without it.

mod common;

use common::{deformstream, mocap_clip};
use std::path::Path;

/// Renders `frames` frames of `clip` from `start_s` into `out`: full body at 3 m, the camera
/// following the body.
fn render_full_body(
    clip: &Path,
    start_s: &str,
    frames: &str,
    yaw: &str,
    shape: &str,
    seed: &str,
    out: &Path,
) {
    let o = deformstream(
        &[
            &["synth", "--motion", clip.to_str().unwrap()][..],
            &[
                "--start",
                start_s,
                "--frames",
                frames,
                "--yaw-deg",
                yaw,
                "--framing",
                "follow",
            ],
            &["--distance", "3.0", "--height", "1.1", "--wall", "1.6"],
            &["--shape", shape, "--seed", seed],
            &["--dense-every", "45", "--out", out.to_str().unwrap(), "-q"],
        ]
        .concat(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// What `eval --modes warm` (with `--config config/CONFIG.toml`) reports for `rec`.
struct Tracked {
    mean_cm: f64,
    under_5cm: f64,
    lost: u64,
    cold_starts: u64,
    no_person_frames: u64,
}

fn track(rec: &Path, config: &str) -> Tracked {
    let json = rec.with_extension(format!("{config}.json"));
    let preset = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/{config}.toml"));
    let o = deformstream(&[
        "eval",
        rec.to_str().unwrap(),
        "--modes",
        "warm",
        "--config",
        preset.to_str().unwrap(),
        "-q",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let m = &report["modes"][0];
    let t = Tracked {
        mean_cm: m["geodesic"]["mean_cm"].as_f64().unwrap(),
        under_5cm: m["geodesic"]["under_5cm"].as_f64().unwrap(),
        lost: m["lost"].as_u64().unwrap(),
        cold_starts: m["cold_starts"].as_u64().unwrap(),
        no_person_frames: report["no_person_frames"].as_u64().unwrap(),
    };
    println!(
        "{} with {config}: geodesic mean {:.2} cm, {:.1} % under 5 cm, {} lost, {} re-detections, {:.1} evaluations a frame",
        rec.display(),
        t.mean_cm,
        100.0 * t.under_5cm,
        t.lost,
        m["redetections"],
        m["iterations_mean_after_first"].as_f64().unwrap()
    );
    t
}

#[test]
fn a_full_body_run_seen_from_the_side_is_tracked_without_losing_it() {
    let Some(clip) = mocap_clip("daz_09_02.bvh") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run");
    render_full_body(&clip, "0", "24", "90", "gender=0.2,weight=0.6", "101", &rec);
    for (config, max_mean, min_under5) in [("default", 4.5, 0.70), ("fast-motion", 3.2, 0.85)] {
        let t = track(&rec, config);
        assert_eq!(t.no_person_frames, 0, "the camera follows the runner");
        assert_eq!(t.lost, 0, "{config}: the track is never lost");
        assert_eq!(
            t.cold_starts, 1,
            "{config}: one cold start, on the first frame"
        );
        assert!(
            t.mean_cm < max_mean,
            "{config}: geodesic mean {} cm",
            t.mean_cm
        );
        assert!(
            t.under_5cm > min_under5,
            "{config}: {} of the points under 5 cm",
            t.under_5cm
        );
    }
}

/// A held-out acrobatic clip (`daz_88_04`, CMU subject 88) from 5 s, where the trunk turns
/// over in one second (165° from upright at frame 16) and back: the default prior, in the
/// floor's frame, has to bend its latent code to turn the body over and mostly fails; the
/// fast-motion preset carries the trunk's axis from frame to frame.
#[test]
fn the_fast_motion_preset_follows_a_body_turning_over_better_than_the_default() {
    let Some(clip) = mocap_clip("daz_88_04.bvh") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("acro");
    render_full_body(
        &clip,
        "5.0",
        "30",
        "0",
        "gender=0.45,muscle=0.7",
        "108",
        &rec,
    );
    let default = track(&rec, "default");
    let fast = track(&rec, "fast-motion");
    assert_eq!(fast.no_person_frames, 0, "the camera follows the body");
    // Measured (2026-12-25): default 31.8 cm, fast-motion 18.4 cm; over four other noise
    // seeds default 30.2–35.8, fast-motion 14.8–22.5, the ratio 0.49–0.67. Should the default
    // catch up, the preset has lost its reason to exist.
    assert!(
        fast.mean_cm < 0.75 * default.mean_cm && fast.mean_cm < 24.0,
        "fast-motion {} cm against the default's {} cm",
        fast.mean_cm,
        default.mean_cm
    );
}
