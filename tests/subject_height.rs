//! `--subject-height`: a subject taller than the template, tracked with and without its known
//! height. Measured on 240-frame `arms` renders of 14 bodies (docs/experiments/body-shape.md):
//! without it the regularisers hold a tall body back toward the template's 1.66 m; with it the
//! tall preset goes from about 4 cm to about 2. Here, on the first 60 frames (the arms' first
//! raise, the hardest part), it measured 5.62 → 2.58 cm (57.5 → 85.1 % under 5 cm); the
//! thresholds leave a margin on those figures.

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

#[test]
fn an_implausible_height_is_refused_by_name() {
    let o = deformstream(&[
        "eval",
        common::recording("arms").to_str().unwrap(),
        "--frames",
        "1",
        "--subject-height",
        "17.5",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--subject-height 17.5") && err.contains("1.0 to 2.5"),
        "{err}"
    );
}
