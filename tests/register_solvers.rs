//! The solvers of a warm frame against each other on the shipped recordings: the
//! Gauss-Newton polish after Adam, reused visibility, Adam and the δU polish from the true
//! state.

mod common;

use common::registration::{gt_vertices, registrar, scans, start_at};
use deformstream::register::{DeltaUConfig, RedetectConfig, RegisterConfig, Solver, TrackState};
use glam::Vec3;

#[test]
fn a_gauss_newton_polish_ends_adam_lower_than_more_adam_steps() {
    // Frames of the arm raise of arms-close, each registered from the true state of the frame
    // before, its latent part (so every configuration starts from the same point and moves as
    // a warm track does): Adam for `adam` steps, then
    // `polish` Gauss-Newton evaluations. Gauss-Newton keeps only steps that lower the energy,
    // so the polished fit is never above Adam's own and stays within its evaluations; and the
    // same evaluations spent as Adam steps end higher on most frames.
    let (adam, polish) = (12, 4);
    let frames: Vec<usize> = (10..=18).collect();
    let (scans, cam) = scans("arms-close", &frames);
    let run = |steps: usize, gn: usize| {
        let cfg = RegisterConfig {
            solver: Solver::Adam,
            adam_lr: 0.01,
            max_iterations: steps,
            gauss_newton_polish: Some(gn).filter(|&n| n > 0),
            redetect: RedetectConfig {
                below_inlier: None,
                ..RedetectConfig::default()
            },
            delta_u: DeltaUConfig {
                above_median_mm: None,
                ..DeltaUConfig::default()
            },
            ..RegisterConfig::default()
        };
        let mut reg = registrar(cfg);
        frames[1..]
            .iter()
            .zip(&scans[1..])
            .map(|(&frame, scan)| {
                // The truth's latent part (δU dropped, as a latent track has none).
                let (mut track, _) =
                    reg.fit_track(&gt_vertices("arms-close", frame - 1), scan.floor.as_ref());
                track.delta_u.iter_mut().for_each(|d| *d = Vec3::ZERO);
                reg.set_track(track);
                let res = reg.register(scan, &cam);
                assert_eq!(res.state, Some(TrackState::Tracking), "frame {frame}");
                (frame, res.energy.total(), res.iterations)
            })
            .collect::<Vec<_>>()
    };
    let plain = run(adam, 0);
    let polished = run(adam, polish);
    let longer = run(adam + polish, 0);
    let (mut lower, mut beats_adam) = (0, 0);
    for ((p, q), l) in plain.iter().zip(&polished).zip(&longer) {
        let frame = p.0;
        println!(
            "frame {frame}: Adam {} {:.4e} ({}), + Gauss-Newton {:.4e} ({}), Adam {} {:.4e} ({})",
            adam,
            p.1,
            p.2,
            q.1,
            q.2,
            adam + polish,
            l.1,
            l.2
        );
        assert!(q.1 <= p.1, "frame {frame}: the polish raised the energy");
        assert!(
            q.2 <= p.2 + polish,
            "frame {frame}: {} evaluations (Adam alone {})",
            q.2,
            p.2
        );
        lower += usize::from(q.1 < p.1 * 0.999);
        beats_adam += usize::from(q.1 < l.1);
    }
    let n = plain.len();
    assert!(lower == n, "the polish lowered {lower} of {n} frames");
    assert!(
        beats_adam * 3 >= n * 2,
        "the polish beat {} more Adam steps on {beats_adam} of {n} frames",
        polish
    );
}

#[test]
fn reusing_the_last_frames_visibility_changes_nothing() {
    // A warm start from the unchanged track reuses the previous frame's final visibility test
    // instead of running it again; `set_config` drops it, so the second run tests afresh.
    let frames: Vec<usize> = (6..=12).collect();
    let (scans, cam) = scans("arms-close", &frames);
    let gt = gt_vertices("arms-close", 6);
    let run = |fresh: bool| {
        let mut reg = registrar(RegisterConfig::default());
        start_at(&mut reg, &gt, &scans[0]);
        let mut out = Vec::new();
        for scan in &scans[1..] {
            if fresh {
                reg.set_config(reg.config().clone());
            }
            let res = reg.register(scan, &cam);
            out.push((res.pose, res.z, res.quality.mean_mm, res.iterations));
        }
        out
    };
    let (reused, fresh) = (run(false), run(true));
    for (i, (a, b)) in reused.iter().zip(&fresh).enumerate() {
        assert_eq!(a.0.rotation, b.0.rotation, "frame {i}: rotation");
        assert_eq!(a.0.translation, b.0.translation, "frame {i}: translation");
        assert_eq!(a.1, b.1, "frame {i}: z");
        assert_eq!((a.2, a.3), (b.2, b.3), "frame {i}: residual, iterations");
    }
}

#[test]
fn adam_and_the_delta_u_polish_also_hold_the_true_state() {
    let (scans, cam) = scans("step-turn", &[59, 60]);
    let cfg = RegisterConfig {
        solver: deformstream::register::Solver::Adam,
        delta_u: DeltaUConfig {
            enabled: true,
            ..DeltaUConfig::default()
        },
        ..RegisterConfig::default()
    };
    let mut reg = registrar(cfg);
    start_at(&mut reg, &gt_vertices("step-turn", 59), &scans[0]);
    for scan in &scans {
        let res = reg.register(scan, &cam);
        assert_eq!(res.state, Some(TrackState::Tracking));
        assert!(res.energy.total() <= res.initial_energy, "energy rose");
        assert!(
            res.quality.inlier_ratio > 0.9 && res.quality.median_mm < 12.0,
            "{:?}",
            res.quality
        );
    }
}
