//! `--subject-height`: a subject taller than the template, tracked with and without its known
//! height. Measured on 240-frame `arms` renders of 14 bodies (docs/experiments/body-shape.md):
//! without it the regularisers hold a tall body back toward the template's 1.66 m; with it the
//! tall preset goes from about 4 cm to about 2. Here, on the first 60 frames (the arms' first
//! raise, the hardest part), it measured 5.62 → 2.58 cm (57.5 → 85.1 % under 5 cm); the
//! thresholds leave a margin on those figures.
//!
//! `--subject-height estimate`: the height from the first 30 frames that show the legs. On
//! 29 full-body renders (15 bodies × `arms`, 8 × `step-turn`/`squat`, 6 × `twist`/`arms`
//! turned 30°) it came within 3 cm of the truth on all 29, mean error 0.7 cm; the tall and
//! short presets here measured 1.886 and 1.527 m (truth 1.876, 1.513).

mod common;

use common::{deformstream, read_json, succeed};
use std::path::Path;

/// Geodesic mean (cm) and share under 5 cm of `eval --modes warm` on `rec`, with `extra` args.
fn warm(rec: &Path, tag: &str, extra: &[&str]) -> (f64, f64) {
    let json = rec.with_extension(format!("{tag}.json"));
    succeed(
        &[
            &["eval", rec.to_str().unwrap(), "--modes", "warm", "-q"][..],
            &["--json", json.to_str().unwrap()],
            extra,
        ]
        .concat(),
    );
    let report = read_json(&json);
    let g = &report["modes"][0]["geodesic"];
    let (mean, under5) = (
        g["mean_cm"].as_f64().unwrap(),
        g["under_5cm"].as_f64().unwrap(),
    );
    println!(
        "{tag}: geodesic mean {mean:.2} cm, {:.1} % under 5 cm",
        100.0 * under5
    );
    (mean, under5)
}

#[test]
fn a_tall_subject_is_tracked_better_with_its_height() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("tall");
    // The `tall` preset stands 1.876 m; 60 frames of `arms` raise both arms once.
    succeed(&[
        "synth",
        "--motion",
        "arms",
        "--shape",
        "tall",
        "--seed",
        "1",
        "--frames",
        "60",
        "--out",
        rec.to_str().unwrap(),
        "-q",
    ]);
    let (without, _) = warm(&rec, "template-height", &[]);
    let (with, under5) = warm(&rec, "own-height", &["--subject-height", "1.876"]);
    assert!(
        with < 0.6 * without,
        "with its height {with:.2} cm, without {without:.2} cm"
    );
    assert!(with < 3.2, "with its height: {with:.2} cm");
    assert!(
        under5 > 0.8,
        "with its height: {under5} of the points under 5 cm"
    );
}

/// The error `eval --subject-height VALUE` fails with.
fn refused(value: &str) -> String {
    let o = deformstream(&[
        "eval",
        common::recording("arms").to_str().unwrap(),
        "--frames",
        "1",
        "--subject-height",
        value,
    ]);
    assert!(!o.status.success(), "--subject-height {value} was accepted");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn an_implausible_height_is_refused_by_name() {
    let err = refused("17.5");
    assert!(
        err.contains("--subject-height 17.5") && err.contains("1.0 to 2.5"),
        "{err}"
    );
}

/// `synth` of `shape` doing `arms`, full body (3 m away, camera 1.1 m up), `frames` frames.
fn full_body(dir: &Path, shape: &str, frames: usize) -> std::path::PathBuf {
    let rec = dir.join(format!("full-{shape}"));
    let frames = frames.to_string();
    succeed(&[
        "synth",
        "--motion",
        "arms",
        "--shape",
        shape,
        "--distance",
        "3.0",
        "--height",
        "1.1",
        "--wall",
        "1.6",
        "--seed",
        "1",
        "--frames",
        &frames,
        "--out",
        rec.to_str().unwrap(),
        "-q",
    ]);
    rec
}

/// The height `eval --subject-height estimate` ended with, and where it says it came from.
fn estimated(rec: &Path, frames: usize) -> (Option<f64>, String) {
    let json = rec.with_extension("estimate.json");
    let frames = frames.to_string();
    succeed(&[
        "eval",
        rec.to_str().unwrap(),
        "--modes",
        "warm",
        "--frames",
        &frames,
        "--subject-height",
        "estimate",
        "--json",
        json.to_str().unwrap(),
        "-q",
    ]);
    let m = &read_json(&json)["modes"][0];
    (
        m["subject_height_m"].as_f64(),
        m["subject_height"].as_str().unwrap_or_default().to_string(),
    )
}

#[test]
fn a_tall_and_a_short_subject_converge_to_their_heights() {
    let dir = tempfile::tempdir().unwrap();
    for (shape, truth) in [("tall", 1.876), ("short", 1.513)] {
        let rec = full_body(dir.path(), shape, 34);
        let (h, source) = estimated(&rec, 34);
        println!("{shape}: estimated {h:?} m, truth {truth} m");
        assert_eq!(source, "estimate");
        let h = h.unwrap_or_else(|| panic!("{shape}: no height estimated"));
        assert!(
            (h - truth).abs() < 0.03,
            "{shape}: estimated {h:.3} m, truth {truth} m"
        );
    }
}

#[test]
fn the_estimate_reaches_the_run_summary_and_the_viewer() {
    let dir = tempfile::tempdir().unwrap();
    let rec = full_body(dir.path(), "tall", 34);
    let (rrd, json) = (dir.path().join("tall.rrd"), dir.path().join("run.json"));
    succeed(&[
        "run",
        rec.to_str().unwrap(),
        "--subject-height",
        "estimate",
        "--no-images",
        "-q",
        "--viewer",
        "save",
        rrd.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let h = read_json(&json)["subject_height_m"]
        .as_f64()
        .expect("no height in the run summary");
    assert!((h - 1.876).abs() < 0.03, "run summary: {h:.3} m");
    // The real client reads the stream back: the scalar and the log line when it settled.
    let Some(python) = common::project_python() else {
        return;
    };
    let check = std::process::Command::new(&python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_rrd.py"))
        .arg(&rrd)
        .args([
            "--frames",
            "34",
            "--require",
            "/world/scan",
            "--height",
            "1.876",
        ])
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success() && report.contains("height ok"),
        "{report}{}",
        String::from_utf8_lossy(&check.stderr)
    );
}

/// One recording of `parts` played back to back (the first `n` frames of each), without
/// ground truth: the RGB-D frames renamed to new timestamps 1/30 s apart.
fn splice(out: &Path, parts: &[(&Path, usize)]) {
    for sub in ["rgb", "depth"] {
        std::fs::create_dir_all(out.join(sub)).unwrap();
    }
    std::fs::copy(parts[0].0.join("camera.toml"), out.join("camera.toml")).unwrap();
    let mut list = String::new();
    let mut k = 0;
    for (rec, n) in parts {
        let text = std::fs::read_to_string(rec.join("associations.txt")).unwrap();
        for line in text.lines().filter(|l| !l.starts_with('#')).take(*n) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let t = format!("{:.6}", k as f64 / 30.0);
            std::fs::copy(rec.join(f[1]), out.join(format!("rgb/{t}.png"))).unwrap();
            std::fs::copy(rec.join(f[3]), out.join(format!("depth/{t}.png"))).unwrap();
            list.push_str(&format!("{t} rgb/{t}.png {t} depth/{t}.png\n"));
            k += 1;
        }
    }
    std::fs::write(out.join("associations.txt"), list).unwrap();
}

#[test]
fn a_new_subject_in_the_same_track_gets_a_new_estimate() {
    // A tall subject, then a short one stepping into its place: the track is not lost, so
    // the settled height's checks (every 15 frames, three in a row 5 cm off) restart it.
    let dir = tempfile::tempdir().unwrap();
    let tall = full_body(dir.path(), "tall", 40);
    let short = full_body(dir.path(), "short", 80);
    let rec = dir.path().join("spliced");
    splice(&rec, &[(&tall, 40), (&short, 80)]);
    let json = dir.path().join("spliced.json");
    succeed(&[
        "eval",
        rec.to_str().unwrap(),
        "--modes",
        "warm",
        "--subject-height",
        "estimate",
        "--json",
        json.to_str().unwrap(),
        "-q",
    ]);
    let frames = read_json(&json)["modes"][0]["per_frame"].clone();
    let at = |i: usize| frames[i]["subject_height_m"].as_f64();
    println!(
        "height at frame 39: {:?}, at the end: {:?}",
        at(39),
        at(119)
    );
    let first = at(39).expect("no height for the first subject");
    assert!((first - 1.876).abs() < 0.03, "first subject: {first:.3} m");
    let second = at(119).expect("no height for the second subject");
    assert!(
        (second - 1.513).abs() < 0.03,
        "second subject: {second:.3} m"
    );
}

#[test]
fn from_the_upper_body_the_height_stays_the_templates() {
    // The shipped `arms` recording is cut at the knees: no shin, no estimate.
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("arms");
    std::os::unix::fs::symlink(common::recording("arms"), &rec).unwrap();
    let (h, source) = estimated(&rec, 12);
    assert_eq!(source, "estimate");
    assert_eq!(h, None, "an upper-body view gave a height");
}

#[test]
fn a_height_that_is_neither_a_number_nor_estimate_is_refused() {
    let err = refused("tall");
    assert!(err.contains("estimate") && err.contains("tall"), "{err}");
}
