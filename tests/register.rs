//! Registration on the shipped recordings (recordings/arms, step-turn, arms-close) with their
//! ground truth: convergence from the true state, warm-start iterations, loss and recovery
//! of a teleported subject, empty scans.

use deformstream::deform::ShippedBasis;
use deformstream::eval::hands::{hand_centroids, hand_vertices, scan_hands, scan_hands_check};
use deformstream::model::Prior;
use deformstream::preprocess::{PreprocessConfig, Preprocessor, Scan};
use deformstream::register::{
    correspondence_colors, ground_truth_template_vertices, scan_colors, shipped_basis,
    RegisterConfig, Registrar, RegistrationResult, Solver, TrackState,
};
use deformstream::source;
use deformstream::synth::groundtruth::read_frame_gt;
use deformstream::Intrinsics;
use glam::Vec3;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

fn recording(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(name)
}

fn shipped() -> &'static ShippedBasis {
    static S: OnceLock<ShippedBasis> = OnceLock::new();
    S.get_or_init(|| shipped_basis().expect("shipped basis"))
}

/// The trained default model when it loads, else an untrained one (the tests that need a
/// trained encoder say so and skip).
fn prior() -> (Arc<Prior>, bool) {
    static P: OnceLock<(Arc<Prior>, bool)> = OnceLock::new();
    P.get_or_init(|| match Prior::load_default() {
        Ok(p)
            if p.check_basis(&shipped().template.mesh, &shipped().nodes)
                .is_ok() =>
        {
            (Arc::new(p), true)
        }
        _ => (
            Arc::new(Prior::untrained(7).expect("untrained prior")),
            false,
        ),
    })
    .clone()
}

fn registrar(cfg: RegisterConfig) -> Registrar {
    Registrar::with_shipped(shipped(), prior().0, cfg).expect("registrar")
}

/// Preprocessed scans of frames `indices` (in order; the preprocessor tracks the floor).
fn scans(name: &str, indices: &[usize]) -> (Vec<Scan>, Intrinsics) {
    let rec = source::open(&recording(name), None).expect("recording");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let scans = indices
        .iter()
        .map(|&i| {
            let frame = source::decode(&rec.frames[i], &rec).expect("decode");
            pre.process(&frame).expect("preprocess")
        })
        .collect();
    (scans, rec.camera.intrinsics)
}

/// Starts `reg`'s track at `vertices` (fitted: pose, z, δU) under `scan`'s floor.
fn start_at(reg: &mut Registrar, vertices: &[Vec3], scan: &Scan) {
    let (track, _) = reg.fit_track(vertices, scan.floor.as_ref());
    reg.set_track(track);
}

/// Ground-truth template vertices of frame `index`, camera frame.
fn gt_vertices(name: &str, index: usize) -> Vec<Vec3> {
    ground_truth_template_vertices(&recording(name), index, &shipped().template).expect("gt")
}

#[test]
fn ground_truth_vertices_match_the_recorded_ones() {
    let root = recording("arms");
    let gt = read_frame_gt(&root, 0).unwrap();
    let recorded = gt.vertices.expect("frame 0 has vertices");
    let mut world = Vec::new();
    shipped().template.gather(&recorded, &mut world);
    let ours = gt_vertices("arms", 0);
    let worst = world
        .iter()
        .zip(&ours)
        .map(|(a, b)| gt.world_to_camera.transform_point3(*a).distance(*b))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "posed vertices differ by {worst} m");
}

#[test]
fn registering_from_the_true_state_converges_to_near_zero_residual() {
    for (name, index) in [("arms", 30usize), ("step-turn", 45)] {
        let (scans, cam) = scans(name, &[index]);
        let scan = &scans[0];
        let mut reg = registrar(RegisterConfig::default());
        let verts = gt_vertices(name, index);
        let (track, rms) = reg.fit_track(&verts, scan.floor.as_ref());
        println!("{name} {index}: basis fit RMS {:.1} mm", rms * 1e3);
        reg.set_track(track);
        let res = reg.register(scan, &cam);
        let q = res.quality;
        println!(
            "{name}: energy {:?} timings {:?} du_rms {}",
            res.energy, res.timings, res.delta_u_rms
        );
        println!(
            "{name} {index}: {:?} iterations {} energy {:.3e} → {:.3e}, inliers {:.3}, mean {:.1} median {:.1} p95 {:.1} mm, {:.1} ms",
            res.state, res.iterations, res.initial_energy, res.energy.total(), q.inlier_ratio, q.mean_mm, q.median_mm, q.p95_mm, res.timings.total_ms
        );
        assert_eq!(res.state, Some(TrackState::Tracking));
        assert!(q.inlier_ratio > 0.9, "{name}: {q:?}");
        assert!(q.median_mm < 10.0, "{name}: {q:?}");
        // It stays at the truth: vertices within a few cm of ground truth.
        let err = res
            .vertices
            .iter()
            .zip(&verts)
            .map(|(a, b)| a.distance(*b))
            .sum::<f32>()
            / verts.len() as f32;
        println!(
            "{name} {index}: mean vertex error vs ground truth {:.1} mm",
            err * 1e3
        );
        assert!(err < 0.03, "{name}: mean vertex error {err}");
    }
}

#[test]
fn warm_start_from_the_true_previous_state_needs_few_iterations() {
    for (name, index) in [("arms", 20usize), ("step-turn", 60)] {
        let (scans, cam) = scans(name, &[index - 1, index]);
        let mut reg = registrar(RegisterConfig::default());
        start_at(&mut reg, &gt_vertices(name, index - 1), &scans[0]);
        let res = reg.register(&scans[1], &cam);
        let q = res.quality;
        println!(
            "{name} {index} warm: {:?} iterations {} energy {:.3e} → {:.3e} ({:?}), inliers {:.3}, mean {:.1} median {:.1} p95 {:.1} mm, {:?}",
            res.state, res.iterations, res.initial_energy, res.energy.total(), res.energy, q.inlier_ratio, q.mean_mm, q.median_mm, q.p95_mm, res.timings
        );
        assert_eq!(res.state, Some(TrackState::Tracking));
        // Few iterations: within the cap of a warm frame, far below a cold start's.
        let cfg = RegisterConfig::default();
        let cap = 1 + cfg.max_iterations + 2 * cfg.delta_u_iterations;
        assert!(res.iterations <= cap, "{} iterations", res.iterations);
        assert!(
            res.iterations * 10 <= cfg.adam_steps,
            "{} iterations",
            res.iterations
        );
        assert!(q.inlier_ratio > 0.9 && q.median_mm < 12.0, "{name}: {q:?}");
    }
}

#[test]
fn empty_or_tiny_scans_keep_the_previous_state() {
    let (scans, cam) = scans("arms", &[10, 11]);
    let mut reg = registrar(RegisterConfig::default());
    start_at(&mut reg, &gt_vertices("arms", 10), &scans[0]);
    let first = reg.register(&scans[0], &cam);
    assert_eq!(first.state, Some(TrackState::Tracking));
    let kept = reg.track().cloned().unwrap();
    let mut tiny = scans[1].clone();
    tiny.points.truncate(40);
    tiny.normals.truncate(40);
    tiny.pixels.truncate(40);
    for scan in [Scan::default(), tiny] {
        let res = reg.register(&scan, &cam);
        assert_eq!(res.state, Some(TrackState::Empty));
        assert_eq!(reg.track(), Some(&kept), "state changed on an empty scan");
        assert_eq!(res.pose, first.pose);
        assert_eq!(res.vertices, first.vertices);
        assert_eq!(res.iterations, 0);
        assert!(res.template_to_scan.iter().all(|m| m.is_none()));
        assert_eq!(res.template_to_scan.len(), first.vertices.len());
    }
    // The person comes back: tracking goes on from the kept state.
    let res = reg.register(&scans[1], &cam);
    assert_eq!(res.state, Some(TrackState::Tracking));
    assert!(res.quality.inlier_ratio > 0.9, "{:?}", res.quality);
}

#[test]
fn an_empty_scan_does_not_repeat_the_last_frames_re_detection() {
    // Every warm frame below an inlier ratio of 1.01 tries a re-detection; an empty frame
    // reports the last result again, but not its re-detection (the run summary counts them).
    let (scans, cam) = scans("arms", &[10]);
    let mut reg = registrar(RegisterConfig {
        redetect_below_inlier: 1.01,
        redetect_backoff: 0,
        ..RegisterConfig::default()
    });
    start_at(&mut reg, &gt_vertices("arms", 10), &scans[0]);
    assert!(reg.register(&scans[0], &cam).redetect_tried);
    let res = reg.register(&Scan::default(), &cam);
    assert_eq!(res.state, Some(TrackState::Empty));
    assert!(!res.redetect_tried && !res.redetected);
}

#[test]
fn set_track_forgets_the_old_tracks_last_result() {
    // After `set_track` the last frame's result belongs to another state: an empty scan then
    // reports the new track's pose, and the motion trigger (here: any start energy above a
    // millionth of the last final energy) has nothing to compare the next frame with.
    let (arms, cam) = scans("arms", &[10, 11]);
    let (turn, _) = scans("step-turn", &[45]);
    let mut reg = registrar(RegisterConfig {
        redetect_below_inlier: 0.0,
        redetect_motion_ratio: 1e-6,
        ..RegisterConfig::default()
    });
    start_at(&mut reg, &gt_vertices("arms", 10), &arms[0]);
    let first = reg.register(&arms[0], &cam);
    assert!(!first.redetect_tried, "no last frame yet");
    assert!(reg.register(&arms[1], &cam).redetect_tried);
    let (track, _) = reg.fit_track(&gt_vertices("step-turn", 45), turn[0].floor.as_ref());
    let pose = track.pose;
    reg.set_track(track);
    let empty = reg.register(&Scan::default(), &cam);
    assert_eq!(empty.state, Some(TrackState::Empty));
    assert_eq!(empty.pose.translation, pose.translation);
    assert_eq!(empty.pose.rotation, pose.rotation);
    let next = reg.register(&turn[0], &cam);
    assert_eq!(next.state, Some(TrackState::Tracking));
    assert!(
        !next.redetect_tried,
        "compared with the old track's last frame"
    );
}

#[test]
fn dense_correspondence_and_colours_are_consistent() {
    let (scans, cam) = scans("step-turn", &[45]);
    let scan = &scans[0];
    let mut reg = registrar(RegisterConfig::default());
    start_at(&mut reg, &gt_vertices("step-turn", 45), scan);
    let res = reg.register(scan, &cam);
    let template = &shipped().template;
    let tris = &template.mesh.triangles;
    assert_eq!(res.scan_to_template.len(), scan.len());
    for (p, h) in scan.points.iter().zip(&res.scan_to_template) {
        let t = tris[h.triangle as usize];
        assert!(
            t.contains(&h.vertex),
            "hit triangle not incident to its vertex"
        );
        assert!((h.bary.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        let q = deformstream::register::hit_position(h, tris, &res.vertices);
        assert!((q.distance(*p) - h.distance).abs() < 1e-4);
        // The surface point is at least as near as the nearest vertex.
        assert!(h.distance <= p.distance(res.vertices[h.vertex as usize]) + 1e-5);
    }
    let matched = res.template_to_scan.iter().flatten().count();
    assert!(matched > 500, "only {matched} visible vertices matched");
    assert_eq!(
        matched,
        res.template_to_scan.iter().filter(|m| m.is_some()).count()
    );
    assert!(matched <= res.quality.visible_vertices);
    // Front of the body toward the camera: the matched vertices' normals face the camera.
    let colours = correspondence_colors(template);
    assert_eq!(colours.len(), template.len());
    let mut sc = Vec::new();
    scan_colors(&res.scan_to_template, tris, &colours, &mut sc);
    assert_eq!(sc.len(), scan.len());
    // Colours are a fixed function of rest position: vertices far apart differ.
    let (lo, hi) = template
        .mesh
        .vertices
        .iter()
        .enumerate()
        .fold((0, 0), |(lo, hi), (i, p)| {
            let v = &template.mesh.vertices;
            (
                if p.y < v[lo].y { i } else { lo },
                if p.y > v[hi].y { i } else { hi },
            )
        });
    assert_ne!(colours[lo], colours[hi]);
}

#[test]
fn a_teleported_subject_is_lost_and_recovered_within_three_frames() {
    if !prior().1 {
        eprintln!("skipped: needs the trained default model (models/default) for cold starts");
        return;
    }
    // Standing in front of the camera 3 m away, then suddenly 1.8 m away with the arms moving.
    let (a, cam) = scans("step-turn", &(0..6).collect::<Vec<_>>());
    let (b, _) = scans("arms", &(10..18).collect::<Vec<_>>());
    let mut reg = registrar(RegisterConfig::default());
    let mut states = Vec::new();
    for (i, scan) in a.iter().chain(&b).enumerate() {
        let res = reg.register(scan, &cam);
        println!(
            "frame {i}: {:?} iterations {} inliers {:.2} median {:.1} mm, {:.1} ms",
            res.state,
            res.iterations,
            res.quality.inlier_ratio,
            res.quality.median_mm,
            res.timings.total_ms
        );
        states.push((res.state, res.quality));
    }
    assert_eq!(states[0].0, Some(TrackState::Cold));
    assert!(
        states[1..6]
            .iter()
            .all(|s| s.0 == Some(TrackState::Tracking) && !s.1.bad),
        "{states:?}"
    );
    assert!(
        states[6].1.bad,
        "the teleport frame looks fine: {:?}",
        states[6]
    );
    let lost = states[6..]
        .iter()
        .position(|s| s.0 == Some(TrackState::Lost));
    assert!(lost.is_some(), "never lost: {states:?}");
    let recovered =
        (6..states.len()).find(|&i| states[i].0 == Some(TrackState::Cold) && !states[i].1.bad);
    let recovered = recovered.expect("never recovered");
    assert!(recovered - 6 < 3, "recovered only at frame {recovered}");
    assert!(
        states[recovered + 1..]
            .iter()
            .all(|s| s.0 == Some(TrackState::Tracking) && !s.1.bad),
        "{states:?}"
    );
}

/// The pipeline's keep-up mode: a registrar that defers its searches never re-detects inside
/// a frame. When the subject suddenly stands 30 cm to the side, the warm fit explains too
/// little of the scan: the frame keeps it and asks for a search; a twin resumed from the state
/// the frame started from registers it again, searching (for a fit this poor, a whole cold
/// start), and offered back it is the next frame's start because it fits that scan better;
/// an offer that fits worse is passed by.
#[test]
fn a_deferred_search_runs_on_a_twin_and_its_better_fit_is_taken() {
    if !prior().1 {
        eprintln!("skipped: needs the trained default model (models/default) for cold starts");
        return;
    }
    let (mut scans, cam) = scans("arms", &(0..16).collect::<Vec<_>>());
    for scan in &mut scans[10..] {
        scan.points.iter_mut().for_each(|p| p.x += 0.3);
    }
    let mut reg = registrar(RegisterConfig::default());
    reg.defer_searches(true);
    let mut twin = reg.twin();
    assert!(twin.track().is_none() && twin.needs_cold_start());
    assert_eq!(reg.register(&scans[0], &cam).state, Some(TrackState::Cold));
    for scan in &scans[1..10] {
        let res = reg.register(scan, &cam);
        assert_eq!(res.state, Some(TrackState::Tracking));
        assert!(!res.redetected);
    }
    // The jump: a poor warm fit, no search inside the frame, a search asked for.
    let before = reg.snapshot();
    let pre_jump = reg.track().unwrap().clone();
    let jump = reg.register(&scans[10], &cam);
    println!(
        "jump: {:?} inliers {:.2}, {} evaluations, {:.0} ms",
        jump.state, jump.quality.inlier_ratio, jump.iterations, jump.timings.total_ms
    );
    assert!(
        jump.quality.bad,
        "the jump frame looks fine: {:?}",
        jump.quality
    );
    assert_eq!(jump.state, Some(TrackState::Tracking));
    assert!(!jump.redetect_tried && jump.cold_heading.is_none());
    assert!(reg.search_wanted());
    // The twin redoes the frame from the same state and searches.
    twin.resume(before);
    let redo = twin.register(&scans[10], &cam);
    println!(
        "redone: {:?} inliers {:.2}, {} evaluations, {:.0} ms",
        redo.state, redo.quality.inlier_ratio, redo.iterations, redo.timings.total_ms
    );
    assert!(
        redo.redetected,
        "the twin did not re-detect: {:?}",
        redo.quality
    );
    assert!(!twin.search_wanted());
    // Offered back, it is the next frame's second start, and fits that frame far better.
    assert!(reg.offer(twin.track().unwrap().clone(), &redo));
    let next = reg.register(&scans[11], &cam);
    assert!(
        next.redetected,
        "the offered start was not taken: {:?}",
        next.quality
    );
    assert!(!next.quality.bad, "{:?}", next.quality);
    for scan in &scans[12..15] {
        let res = reg.register(scan, &cam);
        assert_eq!(res.state, Some(TrackState::Tracking), "{:?}", res.quality);
        assert!(!res.quality.bad && !res.redetected, "{:?}", res.quality);
    }
    // An offer that fits worse than the warm start (the state before the jump, 30 cm off) is
    // not taken: the frame goes on from its own track.
    assert!(reg.offer(pre_jump, &redo));
    let res = reg.register(&scans[15], &cam);
    assert!(!res.redetected && !res.quality.bad, "{:?}", res.quality);
    // A search that did not converge is refused outright.
    let mut failed = redo.clone();
    failed.quality.bad = true;
    assert!(!reg.offer(twin.track().unwrap().clone(), &failed));
    // So is a warm frame whose re-detection kept its warm fit: there is nothing new.
    let mut kept = redo.clone();
    kept.redetected = false;
    assert!(!reg.offer(twin.track().unwrap().clone(), &kept));
}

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
            redetect_below_inlier: 0.0,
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

/// Tracks the arm raise of arms-close (frames 6–16) with `cfg`, started from the true state of
/// frame 6 and registered on its own scan first: for each later frame its index, its result and
/// the last frame's final energy before it. Every frame must keep the track.
fn arm_raise(cfg: RegisterConfig) -> Vec<(usize, RegistrationResult, f32)> {
    track_from_truth("arms-close", 6..=16, cfg)
}

/// Tracks `frames` of recording `name` with `cfg` as [`arm_raise`] does, started from the true
/// state of the first.
fn track_from_truth(
    name: &str,
    frames: std::ops::RangeInclusive<usize>,
    cfg: RegisterConfig,
) -> Vec<(usize, RegistrationResult, f32)> {
    let frames: Vec<usize> = frames.collect();
    let (scans, cam) = scans(name, &frames);
    let mut reg = registrar(cfg);
    start_at(&mut reg, &gt_vertices(name, frames[0]), &scans[0]);
    // The true state's energy on its own scan is the first frame's "last final energy".
    let mut last = reg.register(&scans[0], &cam).energy.total();
    let mut out = Vec::new();
    for (&frame, scan) in frames[1..].iter().zip(&scans[1..]) {
        let res = reg.register(scan, &cam);
        assert_eq!(res.state, Some(TrackState::Tracking), "frame {frame}");
        let before = std::mem::replace(&mut last, res.energy.total());
        out.push((frame, res, before));
    }
    out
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
            redetect_below_inlier: 0.0,
            redetect_motion_ratio: motion,
            ..RegisterConfig::default()
        };
        let coarse = cfg.redetect_iterations;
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
            redetect_below_inlier: 0.0,
            guide_motion_ratio: guide,
            redetect_max_shift_m: max_shift,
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
            redetect_below_inlier: 0.0,
            redetect_motion_ratio: 1e-6,
            redetect_iterations: 5,
            delta_u_above_median_mm: 0.0,
            ..RegisterConfig::default()
        };
        let run = |after: usize, ratio: f32| {
            let cfg = RegisterConfig {
                redetect_abandon_after: after,
                redetect_abandon_ratio: ratio,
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
            let cap = (2 + base.max_iterations) + (2 + base.redetect_iterations) + (2 + after) + 1;
            assert!(
                iterations <= cap,
                "{solver:?} frame {frame}: {iterations} evaluations (cap {cap})"
            );
        }
    }
}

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
            gauss_newton_polish: gn,
            redetect_below_inlier: 0.0,
            delta_u_above_median_mm: 0.0,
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
        delta_u: true,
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
