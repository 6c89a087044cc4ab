//! The command line end to end, through the binary: `eval` (table, JSON, plots, a model
//! folder, the truth export), `bench` (stages, memory, fit), and errors that name the input
//! (a missing recording, bad ground truth, bad configuration values, a closed stdout).

mod common;

use std::path::Path;

/// `eval` end to end on a few frames: the table, the JSON report and both plots; the oracle
/// (ground-truth posed template) scores near zero and finds the raised arms of the arms clip.
#[test]
fn eval_cli_writes_table_json_and_plots() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = common::recording("arms");
    let json = tmp.path().join("eval.json");
    let plots = tmp.path().join("plots");
    let out = common::succeed(&[
        "-q",
        "eval",
        rec.to_str().unwrap(),
        "--modes",
        "oracle",
        "--start",
        "26",
        "--frames",
        "20",
        "--json",
        json.to_str().unwrap(),
        "--plots",
        plots.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("geo mean") && stdout.contains("oracle"),
        "{stdout}"
    );
    let r: serde_json::Value = common::read_json(&json);
    assert_eq!(r["frames"], 20);
    assert_eq!(r["ground_truth"], true);
    assert_eq!(r["dense_truth_frames"], 1, "frame 45 stores dense truth");
    let m = &r["modes"][0];
    assert_eq!(m["mode"], "oracle");
    assert!(m["euclidean"]["mean_cm"].as_f64().unwrap() < 1.0, "{m}");
    assert!(m["geodesic"]["count"].as_u64().unwrap() > 20 * 150);
    assert_eq!(m["per_frame"].as_array().unwrap().len(), 20);
    assert_eq!(m["per_frame"][19]["truth"], "dense");
    assert_eq!(m["per_frame"][0]["truth"], "pose");
    // The arms clip holds the arms overhead until frame 32, then lowers them; the oracle's
    // hands are exact.
    assert_eq!(m["hands_raised_frames"], 7, "{m}");
    assert_eq!(m["hands_raised_frames"], m["hands_matched_frames"]);
    for f in ["error_cdf.png", "per_frame.png"] {
        let bytes = std::fs::read(plots.join(f)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{f}");
    }
}

/// `eval --model DIR` registers with that folder's model: the committed folder gives the
/// embedded default's figures exactly, and a folder without a model is an error naming it.
#[test]
fn eval_takes_a_model_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = common::recording("arms");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let run = |extra: &[&str], json: &Path| {
        let mut args = vec![
            "-q",
            "eval",
            rec.to_str().unwrap(),
            "--modes",
            "warm",
            "--frames",
            "4",
            "--json",
            json.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        common::succeed(&args);
        let r: serde_json::Value = common::read_json(json);
        let m = r["modes"][0].clone();
        (
            m["geodesic"]["mean_cm"].clone(),
            m["per_frame"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| (f["iterations"].clone(), f["energy"].clone()))
                .collect::<Vec<_>>(),
        )
    };
    let embedded = run(&[], &tmp.path().join("a.json"));
    let folder = run(
        &["--model", model.to_str().unwrap()],
        &tmp.path().join("b.json"),
    );
    assert_eq!(embedded, folder);
    let missing = tmp.path().join("no-model");
    std::fs::create_dir_all(&missing).unwrap();
    let out = common::deformstream(&[
        "eval",
        rec.to_str().unwrap(),
        "--frames",
        "2",
        "--model",
        missing.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("no-model"), "{e}");
}

/// Bad input to eval, bench and match is a clear error that names what was wrong.
#[test]
fn eval_bench_match_errors_name_the_input() {
    let out = common::deformstream(&["eval", "/nonexistent/rec"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/rec"));
    let rec = common::recording("arms");
    let out = common::deformstream(&["eval", rec.to_str().unwrap(), "--modes", "warm+bogus"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("bogus") && err.contains("known:"),
        "{err}"
    );
    let out = common::deformstream(&["eval", rec.to_str().unwrap(), "--modes", "paper:0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("paper:0") && err.contains("N ≥ 1"),
        "{err}"
    );
    let out = common::deformstream(&["eval", rec.to_str().unwrap(), "--start", "500"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--start 500"),
        "{err}"
    );
    let out = common::deformstream(&["bench", "/nonexistent/rec"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/rec"));
    let spec = format!("{}#999", rec.display());
    let out = common::deformstream(&["match", &spec, &spec, "--viewer", "none"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("no frame 999"),
        "{err}"
    );
}

/// `bench` on a few frames reports fps, every stage's latency including registration,
/// iterations and memory, as JSON.
#[test]
fn bench_cli_reports_stages_iterations_and_memory() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("bench.json");
    let out = common::succeed(&[
        "-q",
        "bench",
        "--frames",
        "4",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("fps") && stdout.contains("register"),
        "{stdout}"
    );
    let r: serde_json::Value = common::read_json(&json);
    assert_eq!(r["frames"], 4);
    assert!(r["fps"].as_f64().unwrap() > 0.0);
    let stages: Vec<&str> = r["latency"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s[0].as_str().unwrap())
        .filter(|s| !s.contains('.'))
        .collect();
    assert_eq!(stages, ["decode", "preprocess", "register", "end_to_end"]);
    assert!(r["latency"]
        .as_array()
        .unwrap()
        .iter()
        .any(|s| s[0] == "register.solve"));
    assert!(r["iterations"]["mean"].as_f64().unwrap() >= 1.0);
    let (peak, end) = (
        r["peak_rss_mib"].as_f64().unwrap(),
        r["rss_end_mib"].as_f64().unwrap(),
    );
    assert!(peak > 10.0 && end > 10.0 && end <= peak, "{r}");
    // Every registered frame has a fit: the shipped recording is fitted well.
    let fit = &r["fit"];
    assert_eq!(fit["frames"], 4, "{r}");
    assert!(fit["inlier_ratio_mean"].as_f64().unwrap() > 0.9, "{r}");
    assert!(
        fit["median_residual_mm_p50"].as_f64().unwrap() < 15.0,
        "{r}"
    );
    // Too short to have settled: no settled figure to compare the end with.
    assert_eq!(r["rss_settled_mib"], 0.0, "{r}");
}

/// `paper:N` is the paper's refinement with N Adam steps (its error-against-iterations curve);
/// the warm solver switches keep the cold start's own optimiser.
/// Ground truth that would score silently wrong (a triangle the rest mesh does not have) and
/// a config value that would make the solver spin are errors naming the file and what was
/// expected, before any result is printed.
#[test]
fn bad_ground_truth_and_bad_config_values_are_errors_naming_the_file() {
    use deformstream::synth::groundtruth::{read_frame_gt, write_frame_gt};
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("arms");
    common::copy_dir(&common::recording("arms"), &rec);
    let mut gt = read_frame_gt(&rec, 0).unwrap();
    gt.correspondence
        .as_mut()
        .expect("frame 0 is dense")
        .triangles[3] = 99_999;
    write_frame_gt(&rec, &gt).unwrap();
    let out = common::deformstream(&[
        "-q",
        "eval",
        rec.to_str().unwrap(),
        "--modes",
        "oracle",
        "--frames",
        "2",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("000000.bin.gz") && err.contains("triangle 99999"),
        "{err}"
    );
    let cfg = tmp.path().join("spin.toml");
    std::fs::write(&cfg, "[register.gauss_newton]\ndamping = 0.0\n").unwrap();
    let out = common::deformstream(&[
        "eval",
        rec.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("spin.toml")
            && err.contains("gauss_newton.damping must be > 0"),
        "{err}"
    );
    // A model that is not there: named, with the key that asked for it, by eval and run.
    let cfg = tmp.path().join("model.toml");
    std::fs::write(&cfg, "[register]\nmodel = \"no/such/model\"\n").unwrap();
    for cmd in [&["eval"][..], &["run", "--viewer", "none"]] {
        let out = common::deformstream(
            &[
                cmd,
                &[rec.to_str().unwrap(), "--config", cfg.to_str().unwrap()],
                &["--frames", "1"],
            ]
            .concat(),
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success()
                && err.contains("register.model")
                && err.contains("no/such/model/model.json"),
            "{cmd:?}: {err}"
        );
    }
}

/// A reader that closes stdout early (`| head`) neither panics the command nor stops it
/// writing its files.
#[test]
fn closed_stdout_is_not_a_crash_and_files_are_still_written() {
    use std::process::{Command, Stdio};
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("eval.json");
    let rec = common::recording("arms");
    for args in [
        vec!["info", rec.to_str().unwrap()],
        vec![
            "-q",
            "eval",
            rec.to_str().unwrap(),
            "--modes",
            "oracle",
            "--frames",
            "2",
            "--json",
            json.to_str().unwrap(),
        ],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_deformstream"))
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success() && !err.contains("panicked"),
            "{args:?}: {err}"
        );
    }
    let r: serde_json::Value = common::read_json(&json);
    assert_eq!(r["frames"], 2);
}

/// `eval --export-truth` writes what another tracker needs to be scored like deformstream
/// (`scripts/peer-cpd`): the rest template, and per frame the scan, each point's true rest
/// position and the true template in the camera frame. They agree with each other: pairing
/// every scan point with its nearest true template vertex scores within a centimetre, as the
/// oracle does. A recording without ground truth is an error naming it.
#[test]
fn eval_exports_frames_with_their_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("export");
    let rec = common::recording("arms");
    common::succeed(&[
        "-q",
        "eval",
        rec.to_str().unwrap(),
        "--modes",
        "oracle",
        "--frames",
        "2",
        "--export-truth",
        dir.to_str().unwrap(),
    ]);
    let read = |name: &str| -> serde_json::Value { common::read_json(&dir.join(name)) };
    let vec3 = |v: &serde_json::Value| {
        let a: Vec<f32> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        glam::Vec3::new(a[0], a[1], a[2])
    };
    let template = read("template.json");
    let rest: Vec<glam::Vec3> = template["vertices"]
        .as_array()
        .unwrap()
        .iter()
        .map(vec3)
        .collect();
    assert_eq!(rest.len(), 6000);
    assert!(!template["triangles"].as_array().unwrap().is_empty());
    for index in 0..2 {
        let f = read(&format!("frame_{index:06}.json"));
        assert_eq!(f["index"], index);
        let scan: Vec<glam::Vec3> = f["scan"].as_array().unwrap().iter().map(vec3).collect();
        let truth = f["truth_rest"].as_array().unwrap();
        let posed: Vec<glam::Vec3> = f["template_in_camera"]
            .as_array()
            .unwrap()
            .iter()
            .map(vec3)
            .collect();
        assert!(scan.len() > 1000 && truth.len() == scan.len() && posed.len() == rest.len());
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (p, t) in scan.iter().zip(truth) {
            if t.is_null() {
                continue;
            }
            let nearest = (0..posed.len())
                .min_by(|&a, &b| {
                    p.distance_squared(posed[a])
                        .total_cmp(&p.distance_squared(posed[b]))
                })
                .unwrap();
            sum += rest[nearest].distance(vec3(t)) as f64;
            n += 1;
        }
        assert!(
            n > scan.len() * 9 / 10,
            "{n} of {} points have a truth",
            scan.len()
        );
        let mean_cm = 100.0 * sum / n as f64;
        assert!(
            mean_cm < 1.5,
            "frame {index}: nearest true vertex {mean_cm:.2} cm off"
        );
    }
    // Without ground truth there is nothing to export.
    let bare = tmp.path().join("bare");
    common::copy_dir(&rec, &bare);
    std::fs::remove_dir_all(bare.join("groundtruth")).unwrap();
    let out = common::deformstream(&[
        "-q",
        "eval",
        bare.to_str().unwrap(),
        "--modes",
        "warm",
        "--frames",
        "1",
        "--export-truth",
        tmp.path().join("none").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("--export-truth") && stderr.contains("bare"),
        "{stderr}"
    );
}
