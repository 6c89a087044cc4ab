//! Paced input keeps up with the sensor: a slow frame or a slow cold start never delays the
//! frames after it. `bench --realtime` paces the shipped `arms` recording at 30 Hz with a
//! configuration that makes registration slow on purpose (real solver settings, no test
//! hook), and the figures it reports (JSON) must show the register stage taking the newest
//! frame and the cold start running beside the stream; on the turning `step-turn`, the
//! re-detections run beside it too. The bounds are structural (a frame waits for at most the
//! one in hand), not timings of this machine.

mod common;

use std::path::Path;

/// One paced run at a time: the bounds hold for a node with the machine to itself, not for
/// two that share its cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `deformstream bench recordings/arms --realtime` over `frames` frames with `register` as
/// the `[register]` section; its JSON report.
fn paced_bench(dir: &Path, register: &str, frames: usize) -> serde_json::Value {
    let arms = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/arms");
    paced_bench_of(dir, &arms, register, frames)
}

/// The same on `recording`.
fn paced_bench_of(
    dir: &Path,
    recording: &Path,
    register: &str,
    frames: usize,
) -> serde_json::Value {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = dir.join("slow.toml");
    // Keys of [register] (or, after a table header, of its sub-tables).
    std::fs::write(&cfg, format!("[register]\n{register}\n")).unwrap();
    let out = common::succeed(&[
        "bench",
        recording.to_str().unwrap(),
        "--realtime",
        "--frames",
        &frames.to_string(),
        "--config",
        cfg.to_str().unwrap(),
        "--json",
        "-",
    ]);
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The `(p50, max)` of a latency row of the report, milliseconds.
fn latency(report: &serde_json::Value, stage: &str) -> (f64, f64) {
    let row = report["latency"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r[0] == stage)
        .unwrap_or_else(|| panic!("no {stage} row in {report}"));
    (
        row[1]["p50_ms"].as_f64().unwrap(),
        row[1]["max_ms"].as_f64().unwrap(),
    )
}

/// Nothing vanished: every one of the `frames` that came in reached the sink or was counted
/// as passed over.
fn assert_every_frame_accounted_for(report: &serde_json::Value, frames: u64) {
    let seen = report["frames"].as_u64().unwrap() + report["passed_over"].as_u64().unwrap();
    assert_eq!(seen, frames, "{report}");
}

fn state_count(report: &serde_json::Value, state: &str) -> u64 {
    report["states"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r[0] == state)
        .map_or(0, |r| r[1].as_u64().unwrap())
}

#[test]
fn a_slow_cold_start_does_not_hold_back_the_frames_after_it() {
    let tmp = tempfile::tempdir().unwrap();
    // The whole cold start in the background (not the quick one), and 800 coarse Adam steps
    // instead of 500: a cold start of a second or more (30 frames of input and more), well
    // inside the 10 s of input.
    let r = paced_bench(
        tmp.path(),
        "[register.cold]\ncoarse_steps = 800\nquick_coarse_steps = \"never\"",
        300,
    );
    let (cold_p50, _) = latency(&r, "register.cold_start");
    let (_, e2e_max) = latency(&r, "end_to_end");
    assert_eq!(r["cold_starts"], 1, "{r}");
    // The frames during the cold start went out unregistered, not queued behind it ...
    let searching = state_count(&r, "Searching");
    assert!(searching > 0, "{r}");
    assert!(
        e2e_max < cold_p50,
        "a frame waited {e2e_max:.0} ms, the cold start took {cold_p50:.0} ms"
    );
    // ... and the track took over from it: the later frames are tracked.
    assert!(state_count(&r, "Tracking") > 0, "{r}");
    assert_every_frame_accounted_for(&r, 300);
    assert_eq!(r["searching"].as_u64().unwrap(), searching, "{r}");
    // Over 100 frames: the settled memory is measured, and the peak bounds it.
    let settled = r["rss_settled_mib"].as_f64().unwrap();
    assert!(
        settled > 10.0 && settled <= r["peak_rss_mib"].as_f64().unwrap(),
        "{r}"
    );
}

#[test]
fn slow_frames_are_passed_over_and_latency_stays_bounded() {
    let tmp = tempfile::tempdir().unwrap();
    // Every warm frame runs 60 Gauss-Newton evaluations: slower than the 33 ms frame period.
    let r = paced_bench(tmp.path(), "max_iterations = 60\nrel_tol = 0.0", 90);
    let (reg_p50, reg_max) = latency(&r, "register");
    let (_, e2e_max) = latency(&r, "end_to_end");
    assert!(
        reg_p50 > 34.0,
        "registration is not slower than the sensor: {r}"
    );
    let passed = r["passed_over"].as_u64().unwrap();
    assert!(passed > 0, "{r}");
    assert_every_frame_accounted_for(&r, 90);
    // A frame waits for the one in hand at most, then takes its own turn: latency does not
    // accumulate over the run (a lossless queue would grow by a frame period per frame).
    assert!(
        e2e_max < 2.0 * reg_max + 100.0,
        "end to end {e2e_max:.0} ms, register at most {reg_max:.0} ms"
    );
}

#[test]
fn re_detections_run_beside_the_stream_not_inside_a_frame() {
    let tmp = tempfile::tempdir().unwrap();
    // step-turn turns the subject: a lossless replay re-detects on a third of its frames, each
    // 30 coarse steps and more (a whole cold start, 630 evaluations, when the fit is poor).
    let step_turn = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/step-turn");
    let r = paced_bench_of(tmp.path(), &step_turn, "", 180);
    let max = r["iterations"]["max"].as_f64().unwrap();
    assert!(
        max < 30.0,
        "a frame of the stream searched itself: {max} evaluations; {r}"
    );
    assert_every_frame_accounted_for(&r, 180);
}
