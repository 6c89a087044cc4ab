//! Registration on the shipped recordings with their ground truth, the track's state:
//! convergence from the true state, warm-start iterations, empty scans, dense
//! correspondence, loss and recovery of a teleported subject, deferred searches.

mod common;

use common::recording;
use common::registration::{gt_vertices, prior, registrar, scans, shipped, start_at};
use deformstream::preprocess::Scan;
use deformstream::register::{
    correspondence_colors, scan_colors, template_height, RedetectConfig, RegisterConfig, TrackState,
};
use deformstream::synth::groundtruth::read_frame_gt;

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
        let cap = 1 + cfg.max_iterations + 2 * cfg.delta_u.iterations;
        assert!(res.iterations <= cap, "{} iterations", res.iterations);
        assert!(
            res.iterations * 10 <= cfg.cold.coarse_steps,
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
        redetect: RedetectConfig {
            below_inlier: Some(1.01),
            backoff: 0,
            ..RedetectConfig::default()
        },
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
        redetect: RedetectConfig {
            below_inlier: None,
            motion_ratio: Some(1e-6),
            ..RedetectConfig::default()
        },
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

#[test]
fn the_template_stands_as_tall_as_the_default_body() {
    // `register.subject_height_m` scales the regularisers' reference by the subject's height
    // over this one; the default body (`deformstream body info`) stands 1.659 m.
    let h = template_height(&shipped().basis);
    println!("template height {h:.4} m");
    assert!((h - 1.659).abs() < 0.005, "{h}");
}
