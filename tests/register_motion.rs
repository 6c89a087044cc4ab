//! Registration of fast motion on the shipped close-up (the arm raise of `arms-close`): the
//! warm Gauss-Newton track, and when a frame re-detects, takes a guided start or drops a
//! candidate early.

mod common;

use common::registration::{gt_vertices, prior, registrar, scans, start_at, track_from_truth};
use deformstream::register::{
    DeltaUConfig, GuideConfig, RedetectConfig, RegisterConfig, RegistrationResult, Solver,
    TrackState,
};

/// The arms of the close-up clip rise fastest around frames 7–16 (≈ 10 cm a frame at the
/// hands). From the true state of frame 6, a warm track with the default solver (damped
/// Gauss-Newton in z) keeps the scan within a few millimetres of the model, and closer than a
/// warm Adam track with the same evaluations, whose steps (the learning rate per latent
/// dimension) cannot keep up.
#[test]
fn a_warm_gauss_newton_track_keeps_up_with_a_fast_arm_raise() {
    if !prior().1 {
        eprintln!("skipped: needs the trained default model (models/default)");
        return;
    }
    let frames: Vec<usize> = (6..=16).collect();
    let (scans, cam) = scans("arms-close", &frames);
    let gt = gt_vertices("arms-close", 6);
    let run = |cfg: RegisterConfig| {
        let mut reg = registrar(RegisterConfig {
            // The comparison is of the warm solvers alone.
            redetect: RedetectConfig {
                below_inlier: None,
                ..cfg.redetect.clone()
            },
            ..cfg
        });
        start_at(&mut reg, &gt, &scans[0]);
        let mut means = Vec::new();
        for scan in &scans[1..] {
            let res = reg.register(scan, &cam);
            assert_eq!(res.state, Some(TrackState::Tracking));
            means.push(res.quality.mean_mm);
        }
        means
    };
    let gn = run(RegisterConfig::default());
    let adam = run(RegisterConfig {
        solver: deformstream::register::Solver::Adam,
        ..RegisterConfig::default()
    });
    let avg = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    println!("mean scan→model residual per frame (mm): Gauss-Newton {gn:.1?}, Adam {adam:.1?}");
    // Measured (7 evaluations, visible-only pairs): Gauss-Newton 2.4 → 8.4 mm (mean 5.1), Adam
    // 3.0 → 30.8 mm (mean 13.4); before the visible-only pairing 2.4 → 8.8 and 3.0 → 30.6.
    assert!(avg(&gn) < 7.0, "Gauss-Newton: {gn:?}");
    assert!(
        gn.iter().all(|&m| m < 12.0),
        "Gauss-Newton fell behind: {gn:?}"
    );
    assert!(
        avg(&gn) < 0.6 * avg(&adam),
        "Gauss-Newton {gn:?} vs Adam {adam:?}"
    );
}

/// Tracks the arm raise of arms-close (frames 6–16) with `cfg` from the true state of frame 6
/// ([`track_from_truth`]).
fn arm_raise(cfg: RegisterConfig) -> Vec<(usize, RegistrationResult, f32)> {
    track_from_truth("arms-close", 6..=16, cfg)
}

#[test]
fn fast_motion_triggers_a_re_detection_only_with_the_motion_ratio_set() {
    // The arm raise of arms-close: the previous solution fits the next scan more than twice
    // as badly as its own on several of these frames. With `redetect_motion_ratio` a frame
    // whose start energy exceeds that multiple of the last final energy runs a re-detection
    // candidate, whatever its inlier ratio.
    let ratio = 1.8;
    let run = |motion: f32| {
        let cfg = RegisterConfig {
            redetect: RedetectConfig {
                below_inlier: None,
                motion_ratio: Some(motion).filter(|&m| m > 0.0),
                ..RedetectConfig::default()
            },
            ..RegisterConfig::default()
        };
        let coarse = cfg.redetect.iterations;
        let (mut fast, mut tried) = (0, 0);
        for (frame, res, last) in arm_raise(cfg) {
            let is_fast = res.initial_energy > ratio * last;
            let attempted = res.redetect_tried;
            // A candidate costs its coarse steps on top of the warm frame's.
            if attempted {
                assert!(
                    res.iterations > coarse,
                    "frame {frame}: {} evaluations",
                    res.iterations
                );
            }
            fast += usize::from(is_fast);
            tried += usize::from(attempted);
            if motion > 0.0 {
                assert_eq!(
                    attempted, is_fast,
                    "frame {frame}: start energy {:.3e} against last {last:.3e}, {} evaluations",
                    res.initial_energy, res.iterations
                );
            }
        }
        (fast, tried)
    };
    let (fast, tried) = run(ratio);
    println!("motion ratio {ratio}: {fast} fast frames, {tried} re-detections tried");
    assert!(fast >= 2, "the arm raise should have fast frames ({fast})");
    assert_eq!(
        run(0.0).1,
        0,
        "no re-detection without the motion ratio or inlier trigger"
    );
}

#[test]
fn fast_motion_frames_take_a_guided_start_only_within_the_shift_limit() {
    // The arm raise of arms-close, started from the true state: with `guide_motion_ratio`
    // only frames whose start energy exceeds that multiple of the last final energy score
    // guided starts, on several of them one toward the encoder's estimate fits better than
    // the last frame's state, and a shift limit of zero (no start may move the median
    // vertex) keeps every warm start.
    let ratio = 1.5;
    let run = |guide: f32, max_shift: f32| {
        let cfg = RegisterConfig {
            redetect: RedetectConfig {
                below_inlier: None,
                max_shift_m: max_shift,
                ..RedetectConfig::default()
            },
            guide: GuideConfig {
                motion_ratio: Some(guide).filter(|&g| g > 0.0),
                ..GuideConfig::default()
            },
            ..RegisterConfig::default()
        };
        let (mut fast, mut guided) = (0, 0);
        for (frame, res, last) in arm_raise(cfg) {
            let is_fast = res.initial_energy > ratio * last;
            assert!(
                !res.guided || is_fast,
                "frame {frame}: guided with start energy {:.3e} against last {last:.3e}",
                res.initial_energy
            );
            fast += usize::from(is_fast);
            guided += usize::from(res.guided);
        }
        (fast, guided)
    };
    let (fast, guided) = run(ratio, 0.12);
    println!("guide ratio {ratio}: {fast} fast frames, {guided} guided starts");
    assert!(guided >= 2, "{guided} guided starts on {fast} fast frames");
    assert_eq!(run(0.0, 0.12).1, 0, "no guided start without the ratio");
    assert_eq!(run(ratio, 0.0).1, 0, "no guided start past the shift limit");
}

#[test]
fn re_detection_candidates_above_the_abandon_ratio_are_dropped_early() {
    // A candidate on every frame of the arm raise (a motion trigger every start energy
    // exceeds), for both solvers. An abandon ratio no candidate can exceed changes nothing; a
    // ratio of 0 drops every candidate after `redetect_abandon_after` fine steps, so none
    // replaces the warm fit and each costs at most its coarse steps and that many fine ones on
    // top of the warm frame.
    for solver in [Solver::GaussNewton, Solver::Adam] {
        let base = RegisterConfig {
            solver,
            adam_lr: 0.01,
            max_iterations: 10,
            redetect: RedetectConfig {
                below_inlier: None,
                motion_ratio: Some(1e-6),
                iterations: 5,
                ..RedetectConfig::default()
            },
            delta_u: DeltaUConfig {
                above_median_mm: None,
                ..DeltaUConfig::default()
            },
            ..RegisterConfig::default()
        };
        let run = |after: usize, ratio: f32| {
            let cfg = RegisterConfig {
                redetect: RedetectConfig {
                    abandon_after: Some(after).filter(|&a| a > 0),
                    abandon_ratio: ratio,
                    ..base.redetect.clone()
                },
                ..base.clone()
            };
            arm_raise(cfg)
                .into_iter()
                .map(|(frame, r, _)| (frame, r.z, r.iterations, r.redetect_tried, r.redetected))
                .collect::<Vec<_>>()
        };
        let plain = run(0, 1.0);
        assert!(
            plain.iter().all(|f| f.3),
            "{solver:?}: a candidate on every frame"
        );
        assert!(
            plain.iter().any(|f| f.4),
            "{solver:?}: some candidate should win without abandonment"
        );
        assert_eq!(
            run(3, 1e30),
            plain,
            "{solver:?}: an abandon ratio nothing exceeds"
        );
        let after = 3;
        for (frame, _, iterations, tried, kept) in run(after, 0.0) {
            assert!(tried && !kept, "{solver:?} frame {frame}: candidate kept");
            // Warm: start + max_iterations (+1 best re-evaluation); candidate: its encoder
            // start + coarse steps (+1), its fine start + `after` steps (+1), the warm fit again.
            let cap = (2 + base.max_iterations) + (2 + base.redetect.iterations) + (2 + after) + 1;
            assert!(
                iterations <= cap,
                "{solver:?} frame {frame}: {iterations} evaluations (cap {cap})"
            );
        }
    }
}
