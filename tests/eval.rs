//! Evaluation against ground truth on the shipped recordings (they ship with the repository,
//! so these tests need nothing from ../shared): the two truths agree, the posed body matches
//! the stored vertices, a perfect registration scores near zero, geodesics behave.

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
