//! Framing the subject of a synthetic recording: a motion-capture clip that starts away from
//! the capture origin and faces away is aimed at and turned to the camera, a subject that runs
//! out of view is named frame by frame (and a following camera keeps it in view), and `eval`
//! counts frames without a person and refuses a recording with nothing to score.
//!
//! Needs the CMU clips in `../shared/data/mocap`; the tests skip with a message without them.

use deformstream::body::{BodyModel, Pose, ShapeParams};
use deformstream::synth::framing::{placed_pose, Placement, SubjectStart};
use deformstream::synth::groundtruth::{read_frame_gt, read_meta};
mod common;

use common::{deformstream, mocap_clip as mocap};
use std::path::Path;
use std::process::Output;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Renders `motion` into `out` with QVGA depth (quick) and the extra arguments; returns stderr.
fn synth(motion: &str, out: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "synth",
        "--motion",
        motion,
        "--camera",
        "kinect-v1-qvga",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = deformstream(&args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    stderr(&o)
}

fn body_pixels(rec: &Path) -> Vec<u32> {
    read_meta(rec)
        .unwrap()
        .frames
        .iter()
        .map(|f| f.body_pixels)
        .collect()
}

/// The subject of frame `index` of a rendered recording, from its ground-truth pose.
fn rendered_subject(rec: &Path, index: u32) -> SubjectStart {
    let model = BodyModel::load_default().unwrap();
    let meta = read_meta(rec).unwrap();
    let body = model.shape(&ShapeParams::parse(&meta.shape).unwrap());
    let gt = read_frame_gt(rec, index).unwrap();
    let pose = Pose {
        root_translation: gt.root_translation,
        rotations: gt.rotations,
    };
    SubjectStart::of_pose(&body, &pose)
}

fn angle_deg(a: f32) -> f32 {
    let d = a.to_degrees().rem_euclid(360.0);
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

#[test]
fn an_offset_turned_clip_renders_with_the_subject_in_view_and_facing_the_camera() {
    // The cartwheel starts 1.4 m from its path's centre facing 140° away from +Z (checked
    // below): a camera aimed at the origin would see its back at the edge of the view.
    let Some(clip) = mocap("daz_88_07.bvh") else {
        return;
    };
    let model = BodyModel::load_default().unwrap();
    let body = model.shape(&ShapeParams::default());
    let motion = deformstream::body::bvh::load(&clip, &body.skeleton).unwrap();
    let raw = SubjectStart::of_pose(
        &body,
        &placed_pose(&body, &motion, &Placement::IDENTITY, 0.0),
    );
    assert!(
        raw.position.length() > 0.5 && angle_deg(raw.heading).abs() > 90.0,
        "premise: the clip starts away from the origin, facing away ({raw:?})"
    );

    let dir = tempfile::tempdir().unwrap();
    let (facing, back) = (dir.path().join("facing"), dir.path().join("back"));
    let e = synth(clip.to_str().unwrap(), &facing, &["--frames", "3"]);
    assert!(!e.contains("out of view"), "{e}");
    synth(
        clip.to_str().unwrap(),
        &back,
        &["--frames", "3", "--yaw-deg", "180"],
    );
    // Placed where the rest body stands, turned as it faces (the camera).
    let rest = SubjectStart::of_pose(&body, &Pose::rest());
    for rec in [&facing, &back] {
        let px = body_pixels(rec);
        assert!(px.iter().all(|&p| p > 1500), "body pixels {px:?}");
        let s = rendered_subject(rec, 0);
        assert!(
            s.position.distance(rest.position) < 0.001,
            "starts at {} (rest body: {})",
            s.position,
            rest.position
        );
    }
    let (h_facing, h_back) = (
        angle_deg(rendered_subject(&facing, 0).heading - rest.heading),
        angle_deg(rendered_subject(&back, 0).heading - rest.heading),
    );
    assert!(h_facing.abs() < 1.0, "faces the camera: {h_facing}°");
    assert!(
        h_back.abs() > 179.0,
        "--yaw-deg 180 shows its back: {h_back}°"
    );
}

#[test]
fn a_subject_that_runs_out_of_view_is_named_by_frame_and_a_following_camera_keeps_it() {
    // A run seen from the side crosses the 3 m-wide view within a second.
    let Some(clip) = mocap("daz_09_02.bvh") else {
        return;
    };
    let clip = clip.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (fixed, follow) = (dir.path().join("fixed"), dir.path().join("follow"));
    let side = ["--yaw-deg", "90", "--distance", "3.0", "--height", "1.1"];
    let e = synth(clip, &fixed, &side);
    let px = body_pixels(&fixed);
    let last = px.len() - 1;
    let line = e
        .lines()
        .find(|l| l.contains("the subject is out of view"))
        .unwrap_or_else(|| panic!("no out-of-view warning: {e}"));
    assert!(
        line.contains(&format!("–{last} (try --framing follow")),
        "the warning names the frames up to the last ({last}): {line}"
    );
    // The frames it names as wholly out of view show at most a trailing limb (a third of the
    // body pixels of the first frame), and none by the end.
    let first_out: usize = line
        .split(": ")
        .nth(2)
        .and_then(|r| r.split(['–', ',', ' ']).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame number in {line}"));
    assert!(first_out > 0 && first_out < last, "{line}");
    assert!(px[0] > 1500, "starts in view: {px:?}");
    assert!(
        px[first_out..].iter().all(|&p| 3 * p < px[0]) && px[last] == 0,
        "frames {first_out}.. out of view: {px:?}"
    );

    let e = synth(
        clip,
        &follow,
        &[&side[..], &["--framing", "follow"]].concat(),
    );
    assert!(!e.contains("out of view"), "{e}");
    let px = body_pixels(&follow);
    assert!(px.iter().all(|&p| p > 1500), "followed: {px:?}");
}

#[test]
fn eval_counts_frames_without_a_person_and_refuses_a_recording_of_an_empty_room() {
    let dir = tempfile::tempdir().unwrap();
    let far = dir.path().join("far");
    // 9 m away: beyond the sensor's 4.5 m, so no pixel shows the body.
    let e = synth("arms", &far, &["--frames", "4", "--distance", "9"]);
    assert!(e.contains("in 4 of 4 frames: 0–3"), "{e}");
    assert!(body_pixels(&far).iter().all(|&p| p == 0));
    let o = deformstream(&["eval", far.to_str().unwrap(), "--modes", "warm"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("4 of 4 frames show no person") && e.contains("first: 0, 1, 2, 3"),
        "{e}"
    );

    // A run that leaves the view after some frames: those are counted, not scored.
    let Some(clip) = mocap("daz_09_02.bvh") else {
        return;
    };
    let run = dir.path().join("run");
    synth(
        clip.to_str().unwrap(),
        &run,
        &["--yaw-deg", "90", "--distance", "3.0", "--height", "1.1"],
    );
    let px = body_pixels(&run);
    let empty = px.iter().filter(|&&p| p < 1000).count();
    assert!(empty > 0 && 2 * empty <= px.len(), "premise: {px:?}");
    let json = dir.path().join("run.json");
    let o = deformstream(&[
        "eval",
        run.to_str().unwrap(),
        "--modes",
        "warm",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains(&format!(
            "{empty} frames show no person (under 1000 body pixels)"
        )),
        "{text}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["no_person_frames"], empty);
    for (f, &p) in report["modes"][0]["per_frame"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&px)
    {
        assert_eq!(f["person"], p >= 1000, "{f}");
        if p < 1000 {
            assert!(
                f["geodesic_mean_cm"].is_null() && f["scored_points"] == 0,
                "{f}"
            );
        }
    }
}
