//! Fast-motion regression: a short full-body run (a held-out CMU clip, seen from the side by a
//! camera that follows it, an unseen body shape) rendered and tracked with the default
//! settings. The thresholds are the tracker's measured capability with a margin
//! (`docs/experiments/fast-motion.md` has the figures): a change that breaks fast motion fails
//! here, before the suite (`scripts/fast-motion-suite`) would show it.
//!
//! Needs `../shared/data/mocap`; skips with a message without it.

mod common;

use common::{deformstream, mocap_clip};

#[test]
fn a_full_body_run_seen_from_the_side_is_tracked_without_losing_it() {
    let Some(clip) = mocap_clip("daz_09_02.bvh") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run");
    let json = dir.path().join("run.json");
    let o = deformstream(
        &[
            &["synth", "--motion", clip.to_str().unwrap()][..],
            &["--frames", "24", "--yaw-deg", "90", "--framing", "follow"],
            &["--distance", "3.0", "--height", "1.1", "--wall", "1.6"],
            &["--shape", "gender=0.2,weight=0.6", "--seed", "101"],
            &["--dense-every", "45", "--out", rec.to_str().unwrap(), "-q"],
        ]
        .concat(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = deformstream(&[
        "eval",
        rec.to_str().unwrap(),
        "--modes",
        "warm",
        "-q",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let m = &report["modes"][0];
    let g = &m["geodesic"];
    let (mean, under5) = (
        g["mean_cm"].as_f64().unwrap(),
        g["under_5cm"].as_f64().unwrap(),
    );
    println!(
        "run: geodesic mean {mean:.2} cm, {:.1} % under 5 cm, {} lost, {} re-detections, {:.1} evaluations a frame",
        100.0 * under5,
        m["lost"],
        m["redetections"],
        m["iterations_mean_after_first"].as_f64().unwrap()
    );
    assert_eq!(
        report["no_person_frames"], 0,
        "the camera follows the runner"
    );
    assert_eq!(m["lost"], 0, "the track is never lost");
    assert_eq!(m["cold_starts"], 1, "one cold start, on the first frame");
    assert!(mean < 4.5, "geodesic mean {mean} cm");
    assert!(under5 > 0.70, "{under5} of the points under 5 cm");
}
