//! Evaluation against ground truth on the shipped recordings (they ship with the repository,
//! so these tests need nothing from ../shared): the two truths agree, the posed body matches
//! the stored vertices, a perfect registration scores near zero, geodesics behave.

mod common;

use deformstream::body::BodyModel;
use deformstream::eval::{
    error_stats, score_frame, Geodesics, RecordingTruth, SurfaceLocator, SurfacePoint, TruthPolicy,
    TruthSource,
};
use deformstream::preprocess::{PreprocessConfig, Preprocessor, Scan};
use deformstream::source;
use std::path::{Path, PathBuf};

fn recording(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(name)
}

fn scan_of(rec: &Path, index: usize) -> Scan {
    let r = source::open(rec, None).unwrap();
    let frame = source::decode(&r.frames[index], &r).unwrap();
    Preprocessor::new(PreprocessConfig::default())
        .process(&frame)
        .unwrap()
}

/// Dense per-pixel truth and the pose-derived truth name the same template points on the
/// frames that store both (0 and 45), up to sensor noise.
#[test]
fn dense_and_pose_truth_agree_on_dense_frames() {
    let model = BodyModel::load_default().unwrap();
    for name in ["arms", "step-turn"] {
        let rec = recording(name);
        let truth = RecordingTruth::open(&rec, &model).unwrap();
        assert!(truth.has_dense(0) && truth.has_dense(45) && !truth.has_dense(1));
        for index in [0u32, 45] {
            let scan = scan_of(&rec, index as usize);
            assert!(
                scan.len() > 500,
                "{name} frame {index}: {} points",
                scan.len()
            );
            let dense = truth.truth(index, &scan, TruthPolicy::Dense).unwrap();
            let pose = truth.truth(index, &scan, TruthPolicy::Pose).unwrap();
            let n_dense = dense.count(TruthSource::Dense);
            assert!(
                n_dense as f64 > 0.95 * scan.len() as f64,
                "{name} frame {index}: dense truth for {n_dense} of {} points",
                scan.len()
            );
            assert_eq!(pose.count(TruthSource::Pose), scan.len());
            let diffs: Vec<f32> = dense
                .points
                .iter()
                .zip(&pose.points)
                .filter_map(|(a, b)| Some((a.as_ref()?.rest - b.as_ref()?.rest).length()))
                .collect();
            let s = error_stats(&diffs);
            eprintln!(
                "{name} frame {index}: dense vs pose truth on the rest template: mean {:.2} cm, median {:.2} cm, p95 {:.2} cm, {:.1} % under 5 cm ({} points)",
                s.mean_cm, s.median_cm, s.p95_cm, s.under_5cm * 100.0, s.count
            );
            assert!(s.median_cm < 1.0, "{name} {index}: {s:?}");
            assert!(s.mean_cm < 2.0, "{name} {index}: {s:?}");
            assert!(s.under_5cm > 0.97, "{name} {index}: {s:?}");
            // Scan points lie on the true surface up to the sensor noise.
            let mut noise: Vec<f32> = pose
                .points
                .iter()
                .flatten()
                .map(|t| t.scan_distance)
                .collect();
            noise.sort_by(f32::total_cmp);
            let med = noise[noise.len() / 2];
            assert!(med < 0.01, "{name} {index}: median scan-to-truth {med} m");
            // Auto takes the dense truth here.
            let auto = truth.truth(index, &scan, TruthPolicy::Auto).unwrap();
            assert_eq!(auto.count(TruthSource::Dense), n_dense);
        }
    }
}

/// Posing the ground-truth body from the stored pose reproduces the stored posed vertices.
#[test]
fn posed_body_matches_stored_vertices() {
    let model = BodyModel::load_default().unwrap();
    let rec = recording("arms");
    let truth = RecordingTruth::open(&rec, &model).unwrap();
    let gt = truth.frame(45).unwrap();
    let stored = gt.vertices.clone().unwrap();
    let posed = truth.posed_in_camera(&gt);
    let worst = stored
        .iter()
        .zip(&posed)
        .map(|(w, c)| (gt.world_to_camera.transform_point3(*w) - *c).length())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "worst vertex {worst} m");
}

/// A registration that is the ground truth itself (the template posed by the GT pose, each
/// scan point matched to its nearest deformed-template point) scores near zero; one that
/// is shifted along the body scores clearly worse; geodesic ≥ Euclidean.
#[test]
fn perfect_registration_scores_near_zero() {
    let model = BodyModel::load_default().unwrap();
    let rec = recording("step-turn");
    let truth = RecordingTruth::open(&rec, &model).unwrap();
    let template = truth.template().mesh.clone();
    let geo = Geodesics::new(&template);
    for index in [20u32, 45] {
        let scan = scan_of(&rec, index as usize);
        let gt = truth.frame(index).unwrap();
        let ft = truth.truth_from(&gt, &scan, TruthPolicy::Auto).unwrap();
        let deformed = truth.template_in_camera(&gt);
        let loc = SurfaceLocator::with_vertices(&template.triangles, &deformed).unwrap();
        let pred: Vec<Option<SurfacePoint>> = scan
            .points
            .iter()
            .map(|&p| loc.nearest(p).map(|x| x.0))
            .collect();
        let e = score_frame(&pred, &ft, &template, &geo, 200);
        let (se, sg) = (error_stats(&e.euclidean), error_stats(&e.geodesic));
        eprintln!(
            "step-turn frame {index}, perfect registration: Euclidean mean {:.2} cm median {:.2} cm; geodesic mean {:.2} cm ({} samples)",
            se.mean_cm, se.median_cm, sg.mean_cm, sg.count
        );
        assert!(se.count > 500 && sg.count >= 150 && sg.count <= 200);
        assert!(se.mean_cm < 1.5 && se.median_cm < 1.0, "{se:?}");
        assert!(sg.mean_cm < 2.5, "{sg:?}");
        // Every prediction moved to the scan point's neighbour 40 points later: much worse.
        let shifted: Vec<Option<SurfacePoint>> = (0..pred.len())
            .map(|i| pred[(i + 40) % pred.len()])
            .collect();
        let be = score_frame(&shifted, &ft, &template, &geo, 100);
        let (bad, bad_g) = (error_stats(&be.euclidean), error_stats(&be.geodesic));
        assert!(
            bad.mean_cm > 2.0 && bad.mean_cm > 3.0 * se.mean_cm,
            "{bad:?} vs {se:?}"
        );
        assert!(bad_g.mean_cm >= 0.95 * bad.mean_cm, "{bad_g:?} vs {bad:?}");
    }
}

/// Geodesics on the template: between the two hands they are much longer than the straight
/// line when the arms hang down (the path runs over the shoulders).
#[test]
fn geodesic_between_hands_runs_over_the_shoulders() {
    let model = BodyModel::load_default().unwrap();
    let t = model.template();
    let geo = Geodesics::new(&t.mesh);
    let hand = |side: &str| {
        let part = t
            .part_names
            .iter()
            .position(|n| n.contains("hand") && n.contains(side))
            .unwrap() as u16;
        let v = (0..t.len()).find(|&i| t.part_labels[i] == part).unwrap() as u32;
        let tri = t
            .mesh
            .triangles
            .iter()
            .position(|tr| tr.contains(&v))
            .unwrap();
        let k = t.mesh.triangles[tri].iter().position(|&x| x == v).unwrap();
        let mut bary = [0.0; 3];
        bary[k] = 1.0;
        SurfacePoint {
            triangle: tri as u32,
            bary,
        }
    };
    let (l, r) = (hand("left"), hand("right"));
    let mut s = Default::default();
    let g = geo.distance(&l, &r, &mut s).unwrap();
    let e = (l.position(&t.mesh.triangles, &t.mesh.vertices).unwrap()
        - r.position(&t.mesh.triangles, &t.mesh.vertices).unwrap())
    .length();
    eprintln!("hand to hand: geodesic {g:.3} m, straight {e:.3} m");
    assert!(g > 1.5 * e && g < 3.0, "geodesic {g}, straight {e}");
}

/// A registered replay logs docs/design.md §7's whole layout: the template's triangles and colours
/// once (static), its vertex positions, the nodes, correspondence lines and the registration
/// metrics every frame; read back (and rendered) by the real rerun client when .venv has it.
#[test]
fn registered_replay_logs_the_full_layout() {
    use deformstream::pipeline::{self, PipelineOptions};
    use deformstream::register::RegisterConfig;
    use deformstream::viz::{RerunSink, ViewerTarget, VizOptions};
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;
    let rec = source::open(&recording("arms"), None).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let rrd = tmp.path().join("registered.rrd");
    let n = 6;
    let opts = PipelineOptions {
        max_frames: Some(n),
        register: Some(RegisterConfig::default()),
        ..Default::default()
    };
    {
        let mut sink = RerunSink::open(
            &ViewerTarget::Save(rrd.clone()),
            "registered replay",
            VizOptions::default(),
        )
        .unwrap();
        let s = pipeline::run_recording(&rec, &opts, &mut sink, Arc::new(AtomicBool::new(false)))
            .unwrap();
        assert_eq!(s.frames_processed, n as u64);
        assert_eq!(s.register.count, n);
    }
    let Some(python) = common::project_python() else {
        return;
    };
    let shot = tmp.path().join("registered.png");
    let check = std::process::Command::new(&python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_rrd.py"))
        .arg(&rrd)
        .args(["--frames", &n.to_string(), "--registration", "--screenshot"])
        .arg(&shot)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&check.stdout);
    eprintln!("{report}{}", String::from_utf8_lossy(&check.stderr));
    assert!(check.status.success(), "real-client check failed: {report}");
    assert!(
        report.contains("registration ok")
            && report.contains("eye ok")
            && report.contains("screenshot ok")
    );
    if let Some(dir) = std::env::var_os("DEFORMSTREAM_KEEP_SCREENSHOT") {
        let _ = std::fs::copy(&shot, Path::new(&dir).join("registered-screenshot.png"));
    }
}

/// `match` on two renders of one pose (the shipped arms frame 0, and the same pose rendered
/// again from 20 cm farther with other sensor noise) returns a near-identity correspondence:
/// each point of A is mapped to a point of B that shows the same body point (by both
/// recordings' ground truth).
#[test]
fn match_of_two_renders_of_one_pose_is_near_identity() {
    let tmp = tempfile::tempdir().unwrap();
    let b_rec = tmp.path().join("arms-again");
    let bin = env!("CARGO_BIN_EXE_deformstream");
    let out = std::process::Command::new(bin)
        .args([
            "-q",
            "synth",
            "--motion",
            "arms",
            "--frames",
            "1",
            "--distance",
            "2.0",
        ])
        .args(["--height", "1.3", "--wall", "3.0", "--seed", "7", "--out"])
        .arg(&b_rec)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "synth: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let a_rec = recording("arms");
    let map_path = tmp.path().join("map.csv");
    let out = std::process::Command::new(bin)
        .arg("match")
        .arg(format!("{}#0", a_rec.display()))
        .arg(format!("{}#0", b_rec.display()))
        .arg("--out")
        .arg(&map_path)
        .args(["--viewer", "none"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "match: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{stdout}");
    let text = std::fs::read_to_string(&map_path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("index_a,index_b,distance_m"));
    let map: Vec<(usize, usize)> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[1].parse().unwrap())
        })
        .collect();
    let (scan_a, scan_b) = (scan_of(&a_rec, 0), scan_of(&b_rec, 0));
    assert_eq!(map.len(), scan_a.len());
    assert!(map
        .iter()
        .all(|&(i, j)| i < scan_a.len() && j < scan_b.len()));
    let model = BodyModel::load_default().unwrap();
    let ta = RecordingTruth::open(&a_rec, &model)
        .unwrap()
        .truth(0, &scan_a, TruthPolicy::Auto)
        .unwrap();
    let tb = RecordingTruth::open(&b_rec, &model)
        .unwrap()
        .truth(0, &scan_b, TruthPolicy::Auto)
        .unwrap();
    let errs: Vec<f32> = map
        .iter()
        .filter_map(|&(i, j)| Some((ta.points[i]?.rest - tb.points[j]?.rest).length()))
        .collect();
    let s = error_stats(&errs);
    eprintln!(
        "match A→B vs truth: mean {:.2} cm, median {:.2} cm, {:.1} % under 5 cm, {:.1} % under 10 cm",
        s.mean_cm,
        s.median_cm,
        s.under_5cm * 100.0,
        s.under_10cm * 100.0
    );
    assert!(s.count as f64 > 0.9 * map.len() as f64);
    // Each side carries its own registration error; the bar of issue 6 is a mean error of at
    // most 5 cm per recording, so the composed map is held to a 5 cm median.
    assert!(s.median_cm < 5.0, "{s:?}");
    assert!(s.under_10cm > 0.8, "{s:?}");
}

/// The hands check's scan-hand estimate on the real Skeltrack frames: frames 1–4 raise the
/// hands above the shoulders (one fist beside the head, both fists beside the head, both arms
/// overhead, both fists beside the shoulders), frames 0 and 5 hold them low or forward.
#[test]
fn scan_hands_find_the_raised_arm_frames_of_skeltrack() {
    let skel = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect/skeltrack");
    if !skel.is_dir() {
        eprintln!(
            "skipping: {} is absent (a fresh clone has no shared/)",
            skel.display()
        );
        return;
    }
    let rec = source::open(&skel, None).unwrap();
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let raised: Vec<bool> = rec
        .frames
        .iter()
        .map(|f| {
            let scan = pre.process(&source::decode(f, &rec).unwrap()).unwrap();
            let hands = deformstream::eval::hands::scan_hands(&scan);
            assert!(
                hands.iter().all(Option::is_some),
                "{}: a hand is missing",
                f.path.display()
            );
            hands.iter().flatten().any(|h| h.1)
        })
        .collect();
    assert_eq!(raised, [false, true, true, true, true, false]);
}

#[test]
fn paper_modes_take_a_step_count() {
    use deformstream::eval::report::parse_mode;
    use deformstream::register::{RegisterConfig, Solver, StartMode};
    let base = RegisterConfig::default();
    let p = parse_mode("paper", &base).unwrap().config;
    assert_eq!(
        (p.start, p.solver, p.cold.coarse_steps),
        (StartMode::Cold, Solver::Adam, 300)
    );
    assert_eq!(
        (p.adam_lr, p.cold.adam_lr, p.cold.fine_steps),
        (1e-3, 1e-3, 0)
    );
    assert_eq!(
        parse_mode("paper:40", &base)
            .unwrap()
            .config
            .cold
            .coarse_steps,
        40
    );
    for bad in ["paper:0", "paper:x", "paper:"] {
        assert!(parse_mode(bad, &base).is_err(), "{bad}");
    }
    let adam = parse_mode("warm+adam", &base).unwrap().config;
    assert_eq!(adam.solver, Solver::Adam);
}
