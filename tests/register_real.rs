//! Registration on real frames: the Skeltrack upper bodies (median residual, hands matched)
//! and the hands check against the close-up's ground truth.

mod common;

use common::registration::{gt_vertices, prior, registrar, scans, shipped};
use deformstream::eval::hands::{hand_centroids, hand_vertices, scan_hands, scan_hands_check};
use deformstream::preprocess::{PreprocessConfig, Preprocessor};
use deformstream::register::{RegisterConfig, TrackState};
use deformstream::source;
use glam::Vec3;

#[test]
fn real_skeltrack_upper_bodies_register_under_2_cm_with_the_arms_matched() {
    if !prior().1 {
        eprintln!("skipped: needs the trained default model (models/default) for cold starts");
        return;
    }
    let dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect/skeltrack");
    if !dir.is_dir() {
        eprintln!("skipping: {} is absent", dir.display());
        return;
    }
    let rec = source::open(&dir, None).expect("skeltrack frames");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut reg = registrar(RegisterConfig::default());
    let hands_idx = hand_vertices(&shipped().template);
    let (mut medians, mut raised, mut matched) = (Vec::new(), Vec::new(), 0);
    for (i, f) in rec.frames.iter().enumerate() {
        let frame = source::decode(f, &rec).expect("decode");
        let scan = pre.process(&frame).expect("preprocess");
        // Upper bodies close to the camera: no floor in view, so the template hangs from the
        // top of the cloud instead of standing on its lowest point.
        assert!(scan.floor.is_none());
        let res = reg.register(&scan, &rec.camera.intrinsics);
        assert_ne!(res.state, Some(TrackState::Lost));
        medians.push(res.quality.median_mm);
        // Arms matched: in the raised-arm frames (1: one fist up, 2: both fists up, 3: both
        // arms up in a V, 4: both fists beside the shoulders) both scan hands lie within
        // 10 cm of a deformed template hand.
        let hands = scan_hands_check(&scan, &hand_centroids(&res.vertices, &hands_idx));
        if hands.raised {
            raised.push(i);
            if hands.matched(0.10) {
                matched += 1;
            } else {
                eprintln!(
                    "frame {i}: hands {:?} / {:?} m",
                    hands.left_m, hands.right_m
                );
            }
        }
    }
    medians.sort_by(f32::total_cmp);
    let median = medians[medians.len() / 2];
    assert!(
        median <= 20.0,
        "median scan→model residual {median:.1} mm over frames {medians:?}"
    );
    assert_eq!(raised, [1, 2, 3, 4], "the raised-arm frames");
    assert_eq!(
        matched,
        raised.len(),
        "raised-arm frames with both hands matched"
    );
}

/// The hands check's scan-hand estimate against the ground truth of the close-up recording
/// (the Skeltrack framing): on every 5th frame whose true hands are both inside the image
/// (arms down, raised, in the wave), the scan hands lie a median 6 cm or less from a true
/// hand (the centroid of the posed template's hand vertices) and none beyond 15 cm. (The
/// synthetic hands are flat and thin and the sensor model drops their edges, so a scan's arm
/// can end short of the true hand's centre; an elbow or hip — what a straight-line distance
/// from the torso picked — lies 25 cm or more away.)
#[test]
fn scan_hands_find_the_true_hands_of_a_close_up() {
    let frames: Vec<usize> = (0..90).step_by(5).collect();
    let (scans, cam) = scans("arms-close", &frames);
    let hands_idx = hand_vertices(&shipped().template);
    let inside = |p: Vec3| {
        let (u, v) = (cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy);
        let m = 40.0; // a hand is about 50 px across at this distance
        p.z > 0.0 && u > m && v > m && u < cam.width as f32 - m && v < cam.height as f32 - m
    };
    let (mut checked, mut dists) = (0, Vec::new());
    for (scan, &i) in scans.iter().zip(&frames) {
        let truth = hand_centroids(&gt_vertices("arms-close", i), &hands_idx);
        if !truth.iter().all(|t| t.is_some_and(inside)) {
            continue;
        }
        checked += 1;
        let found = scan_hands(scan);
        assert!(
            found.iter().all(Option::is_some),
            "frame {i}: a hand is missing"
        );
        for (p, _) in found.iter().flatten() {
            let d = truth
                .iter()
                .flatten()
                .map(|t| t.distance(*p))
                .fold(f32::INFINITY, f32::min);
            assert!(
                d < 0.15,
                "frame {i}: scan hand {p} is {d:.3} m from the true hands {truth:?}"
            );
            dists.push(d);
        }
    }
    assert!(
        checked >= 6,
        "only {checked} frames have both hands in view"
    );
    dists.sort_by(f32::total_cmp);
    let median = dists[dists.len() / 2];
    assert!(
        median <= 0.06,
        "median {median:.3} m over {checked} frames: {dists:?}"
    );
}
