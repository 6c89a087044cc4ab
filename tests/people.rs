//! Several people at once: PCL's real `five_people.pcd` (five walkers in a corridor, two
//! pairs touching side by side) cut into one scan per person and registered, each with a
//! template of its own.

mod common;

use common::registration::{prior, registrar};
use deformstream::people::{flatness_m, IdentityEvent, PeopleConfig, PeopleTracker, FLAT_M};
use deformstream::preprocess::{PreprocessConfig, Preprocessor};
use deformstream::register::{RegisterConfig, TrackState};
use deformstream::source;
use std::path::{Path, PathBuf};

/// Whether the trained default model is there (cold starts need it); says so when not.
fn trained() -> bool {
    let ok = prior().1;
    if !ok {
        eprintln!("skipped: needs the trained default model (models/default) for cold starts");
    }
    ok
}

#[test]
fn five_people_get_a_template_each() {
    if !trained() {
        return;
    }
    let Some(path) = common::shared_data("kinect/pcl-people/five_people.pcd") else {
        return;
    };
    let rec = source::open(&path, None).expect("five_people.pcd");
    let frame = source::decode(&rec.frames[0], &rec).expect("decode");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut scans = Vec::new();
    pre.process_people_into(&frame, 8, &[], &mut scans).unwrap();
    let mut tracker = PeopleTracker::new(
        PeopleConfig {
            max_people: 8,
            ..PeopleConfig::default()
        },
        registrar(RegisterConfig::default()),
    )
    .unwrap();
    let out = tracker.update(0.0, &mut scans, &rec.camera.intrinsics);
    for p in &out.people {
        let s = &scans[p.scan];
        let q = &p.registration.quality;
        eprintln!(
            "person {}: {} points at {:.2}, flatness {:.0} mm, {:?}, inliers {:.2}, median {:.1} mm",
            p.id,
            s.len(),
            s.centroid().unwrap(),
            flatness_m(s) * 1e3,
            p.registration.state,
            q.inlier_ratio,
            q.median_mm,
        );
    }
    eprintln!("rejected {:?}, untracked {}", out.rejected, out.untracked);
    // Five walkers; the two on the left touch side by side with heads too close in height
    // for the split, so they come as one scan, whose fit is bad: rejected, not a person.
    // The two flat wall pieces of person size are rejected before any fit.
    assert_eq!(scans.len(), 6, "candidates");
    assert_eq!(out.rejected.len(), 3, "{:?}", out.rejected);
    assert_eq!(
        out.people.len(),
        3,
        "one template for each separable walker"
    );
    let ids: Vec<u32> = out.people.iter().map(|p| p.id).collect();
    let news = out
        .events
        .iter()
        .filter(|e| matches!(e, IdentityEvent::New(id) if ids.contains(id)))
        .count();
    assert_eq!(news, 3, "{:?}", out.events);
    for p in &out.people {
        let q = &p.registration.quality;
        assert!(
            q.median_mm <= 20.0,
            "person {}: median residual {:.1} mm",
            p.id,
            q.median_mm
        );
    }
}

#[test]
fn a_person_is_never_flat() {
    // Every frame of the shipped recordings (front, close-up, a turn to the side) and the
    // real Skeltrack close-ups: the people are well above the flatness cut.
    let mut dirs: Vec<PathBuf> = ["arms", "arms-close", "step-turn"]
        .iter()
        .map(|n| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("recordings")
                .join(n)
        })
        .collect();
    dirs.extend(common::shared_data("kinect/skeltrack"));
    for dir in dirs {
        let rec = source::open(&dir, None).expect("recording");
        let mut pre = Preprocessor::new(PreprocessConfig::default());
        let mut lowest = f32::INFINITY;
        for f in rec.frames.iter() {
            let frame = source::decode(f, &rec).expect("decode");
            let scan = pre.process(&frame).expect("preprocess");
            if !scan.is_empty() {
                lowest = lowest.min(flatness_m(&scan));
            }
        }
        eprintln!("{}: flattest person {:.1} mm", dir.display(), lowest * 1e3);
        assert!(lowest >= 1.5 * FLAT_M, "{}: {lowest}", dir.display());
    }
}

/// Renders two people walking towards each other across the room, 0.7 m apart in depth,
/// so that the near one hides the far one as they cross (3 s, 30 fps, full bodies at
/// about 3.3 m), into `out`. Returns the world-to-camera transform and each person's path
/// (torso height) per frame, world frame.
fn render_crossing(out: &Path) -> (glam::Affine3A, Vec<[glam::Vec3; 2]>) {
    use deformstream::body::{motion, BodyModel, Pose, ShapeParams};
    use deformstream::synth::crowd::{Crowd, Walker};
    use deformstream::synth::framing::{Placement, SubjectStart};
    use deformstream::synth::human::{triangle_colours, MotionSource};
    use deformstream::synth::recording::{write_recording, RecordingSpec, SceneDescription};
    use deformstream::synth::tum::RgbFormat;
    use deformstream::synth::{Albedo, Room, SensorPreset};
    use glam::Vec3;

    let fps = 30.0;
    let model = BodyModel::load_default().expect("body asset");
    let near = model.shape(&ShapeParams::parse("default").unwrap());
    let far = model.shape(&ShapeParams::parse("tall").unwrap());
    let arms = motion::procedural("arms", 3.2, fps, &near.skeleton).unwrap();
    let twist = motion::procedural("twist", 3.2, fps, &far.skeleton).unwrap();
    let walker = |body: &'static deformstream::body::ShapedBody,
                  m: &'static deformstream::body::Motion,
                  at: Vec3,
                  v: f32| {
        let rest = SubjectStart::of_pose(body, &Pose::rest());
        let mut placement = Placement::facing_camera(rest, rest, 0.0);
        placement.to = rest.position + at;
        Walker {
            source: MotionSource {
                body,
                motion: m,
                fps,
                start_s: 0.0,
                placement,
            },
            velocity: Vec3::new(v, 0.0, 0.0),
        }
    };
    let (near, far) = (Box::leak(Box::new(near)), Box::leak(Box::new(far)));
    let (arms, twist) = (Box::leak(Box::new(arms)), Box::leak(Box::new(twist)));
    let crowd = Crowd::new(vec![
        walker(near, arms, Vec3::new(-0.9, 0.0, 0.35), 0.6),
        walker(far, twist, Vec3::new(0.9, 0.0, -0.35), -0.6),
    ]);
    let rest = crowd.rest_mesh();
    let mut colours = triangle_colours(&model);
    colours.extend(triangle_colours(&model));
    let bones = near.skeleton.names.clone();
    let frames = 90;
    let spec = RecordingSpec {
        sensor: SensorPreset::kinect_v1(),
        room: Room {
            floor: true,
            back_wall_z: Some(-1.8),
        },
        eye: Vec3::new(0.0, 1.2, 3.3),
        target: Vec3::new(0.0, 1.0, 0.0),
        camera_path: Vec::new(),
        frames,
        fps,
        seed: 7,
        dense_every: 30,
        motion: "arms + twist, crossing".into(),
        shape: "default + tall".into(),
        generator: "tests/people.rs".into(),
        rgb_format: RgbFormat::Jpeg { quality: 80 },
        people: crowd.people_meta(
            &["arms".into(), "twist".into()],
            &["default".into(), "tall".into()],
        ),
    };
    let scene = SceneDescription {
        rest: &rest,
        albedo: Albedo::PerTriangle(&colours),
        bones: &bones,
    };
    std::fs::create_dir_all(out).unwrap();
    write_recording(out, &spec, &scene, &crowd, &|| {}).expect("render");
    let paths = (0..frames)
        .map(|i| [0, 1].map(|k| crowd.position(k, i) + Vec3::Y * 1.0))
        .collect();
    (spec.world_to_camera(0).unwrap(), paths)
}

/// The crossing render, made once per test binary (it is only read).
fn crossing() -> &'static (PathBuf, glam::Affine3A, Vec<[glam::Vec3; 2]>) {
    static R: std::sync::OnceLock<(PathBuf, glam::Affine3A, Vec<[glam::Vec3; 2]>)> =
        std::sync::OnceLock::new();
    R.get_or_init(|| {
        // Under the target directory, replaced on every run (not left in /tmp).
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("people-crossing");
        let _ = std::fs::remove_dir_all(&dir);
        let (to_camera, paths) = render_crossing(&dir);
        (dir, to_camera, paths)
    })
}

/// What tracking the crossing gave.
struct Tracked {
    /// Which rendered person (0 near, 1 far) each id showed first.
    truth_of: std::collections::BTreeMap<u32, usize>,
    /// Frames on which an id showed the other person than at first.
    switches: usize,
    /// Frames with both people tracked.
    both: usize,
    /// Median over person-frames of the median residual, mm.
    median_mm: f32,
    /// Every identity event.
    events: Vec<IdentityEvent>,
}

fn track_crossing(cfg: PeopleConfig) -> Tracked {
    let (dir, to_camera, paths) = crossing();
    let rec = source::open(dir, None).expect("the render");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut tracker = PeopleTracker::new(cfg, registrar(RegisterConfig::default())).unwrap();
    let mut scans = Vec::new();
    let mut t = Tracked {
        truth_of: Default::default(),
        switches: 0,
        both: 0,
        median_mm: 0.0,
        events: Vec::new(),
    };
    let mut medians = Vec::new();
    for (i, f) in rec.frames.iter().enumerate() {
        let frame = source::decode(f, &rec).expect("decode");
        let seeds = tracker.seeds(f.timestamp);
        pre.process_people_into(&frame, 4, &seeds, &mut scans)
            .unwrap();
        let out = tracker.update(f.timestamp, &mut scans, &rec.camera.intrinsics);
        let truth = paths[i].map(|p| to_camera.transform_point3(p));
        let mut line = format!("frame {i:2}: {} scans", scans.len());
        for p in &out.people {
            let c = scans[p.scan].centroid().unwrap();
            let k = usize::from(c.distance(truth[0]) >= c.distance(truth[1]));
            if *t.truth_of.entry(p.id).or_insert(k) != k {
                t.switches += 1;
            }
            let q = &p.registration.quality;
            medians.push(q.median_mm);
            line += &format!(
                "  id {} = person {k} ({:?}, {:.0} mm, {:.2})",
                p.id, p.registration.state, q.median_mm, q.inlier_ratio
            );
        }
        if out.people.len() == 2 {
            t.both += 1;
        }
        eprintln!("{line} {:?}", out.events);
        t.events.extend(out.events);
    }
    medians.sort_by(f32::total_cmp);
    t.median_mm = medians[medians.len() / 2];
    t
}

#[test]
fn two_people_crossing_keep_their_ids() {
    if !trained() {
        return;
    }
    let t = track_crossing(PeopleConfig::default());
    eprintln!(
        "ids {:?}, {} frames with both, median residual {:.1} mm",
        t.truth_of, t.both, t.median_mm
    );
    assert_eq!(t.switches, 0, "identity switches");
    assert_eq!(
        t.truth_of.len(),
        2,
        "exactly two identities: {:?}",
        t.truth_of
    );
    assert!(
        t.both >= 80,
        "both people tracked in {} of 90 frames",
        t.both
    );
    assert!(t.median_mm <= 20.0, "median residual {:.1} mm", t.median_mm);
    assert!(
        !t.events
            .iter()
            .any(|e| matches!(e, IdentityEvent::Forgotten(_))),
        "{:?}",
        t.events
    );
}

#[test]
fn a_person_hidden_longer_than_the_window_comes_back_with_a_new_id() {
    if !trained() {
        return;
    }
    // The far person is wholly hidden for three frames (0.1 s) as they cross: with a window
    // shorter than that, their track is forgotten and they come back as someone new.
    let t = track_crossing(PeopleConfig {
        keep_s: 0.05,
        ..PeopleConfig::default()
    });
    assert_eq!(t.switches, 0, "an id never shows the other person");
    let far: Vec<u32> = t
        .truth_of
        .iter()
        .filter(|(_, &k)| k == 1)
        .map(|(&id, _)| id)
        .collect();
    assert!(
        far.len() >= 2,
        "the far person got a new id: {:?}",
        t.truth_of
    );
    assert!(t
        .events
        .iter()
        .any(|e| matches!(e, IdentityEvent::Forgotten(id) if *id == far[0])));
    assert_eq!(
        t.truth_of.values().filter(|&&k| k == 0).count(),
        1,
        "the near person, never hidden, keeps one id"
    );
}

#[test]
fn background_cold_starts_hand_over_to_the_track() {
    if !trained() {
        return;
    }
    // The crossing's first frame, offered again and again as if live: both people go out
    // `Searching` (no template) until their cold start is in, one at a time, then track.
    let (dir, _, _) = crossing();
    let rec = source::open(dir, None).expect("the render");
    let frame = source::decode(&rec.frames[0], &rec).expect("decode");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut tracker = PeopleTracker::new(
        PeopleConfig::default(),
        registrar(RegisterConfig::default()),
    )
    .unwrap();
    tracker.set_background(true);
    let mut scans = Vec::new();
    let (mut searching, mut tracked_at) = (0, None);
    let start = std::time::Instant::now();
    for k in 0..6000 {
        let t = k as f64 / 30.0;
        let seeds = tracker.seeds(t);
        pre.process_people_into(&frame, 4, &seeds, &mut scans)
            .unwrap();
        let out = tracker.update(t, &mut scans, &rec.camera.intrinsics);
        assert_eq!(
            out.people.len(),
            2,
            "frame {k}: both people are tracks from the start"
        );
        for p in &out.people {
            match p.registration.state {
                Some(TrackState::Searching) => {
                    searching += 1;
                    assert!(p.registration.vertices.is_empty());
                }
                state => {
                    assert!(state.is_some_and(|s| s.fitted_this_frame()), "{state:?}");
                    assert!(p.registration.quality.median_mm <= 20.0);
                }
            }
        }
        if out
            .people
            .iter()
            .all(|p| p.registration.state != Some(TrackState::Searching))
        {
            tracked_at = Some(k);
            break;
        }
        // A liveness bound, not a timing: the two cold starts take about 2 s here.
        assert!(
            start.elapsed().as_secs() < 300,
            "the cold starts never came back"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    eprintln!("both tracked after {tracked_at:?} frames, {searching} person-frames searching");
    assert!(tracked_at.is_some() && searching >= 2);
}

#[test]
fn a_shipped_one_person_recording_gives_exactly_one_track() {
    if !trained() {
        return;
    }
    let rec = source::open(&common::recording("step-turn"), None).expect("step-turn");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut tracker = PeopleTracker::new(
        PeopleConfig::default(),
        registrar(RegisterConfig::default()),
    )
    .unwrap();
    let (mut scans, mut ids) = (Vec::new(), std::collections::BTreeSet::new());
    for f in rec.frames.iter().step_by(2) {
        let frame = source::decode(f, &rec).expect("decode");
        let seeds = tracker.seeds(f.timestamp);
        pre.process_people_into(&frame, 4, &seeds, &mut scans)
            .unwrap();
        let out = tracker.update(f.timestamp, &mut scans, &rec.camera.intrinsics);
        assert!(
            out.people.len() <= 1,
            "frame {}: {} people",
            f.index,
            out.people.len()
        );
        ids.extend(out.people.iter().map(|p| p.id));
    }
    assert_eq!(ids.len(), 1, "ids {ids:?}");
}

#[test]
fn synth_and_run_with_two_people_crossing_end_to_end() {
    if !trained() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("crossing");
    let rec_s = rec.to_str().unwrap();
    common::synth_people(
        &rec,
        &["arms:default:-0.9:0.35:0.6", "twist:tall:0.9:-0.35:-0.6"],
        &["--duration", "3.2", "--frames", "66", "--dense-every", "11"],
    );
    let meta = common::read_json(&rec.join("groundtruth/meta.json"));
    let people = meta["people"].as_array().expect("people in meta.json");
    assert_eq!(people.len(), 2);
    assert_eq!(people[1]["shape"], "tall");
    assert_eq!(
        people[1]["vertex_start"], people[0]["vertex_count"],
        "the second body follows the first in the mesh"
    );

    let rrd = tmp.path().join("people.rrd");
    let json = tmp.path().join("summary.json");
    let export = tmp.path().join("export");
    let mcap = tmp.path().join("people.mcap");
    common::succeed(&[
        "run",
        rec_s,
        "--people",
        "4",
        "-q",
        "--viewer",
        "save",
        rrd.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--export",
        export.to_str().unwrap(),
        "--record",
        mcap.to_str().unwrap(),
        "--record-mesh",
    ]);
    let s = common::read_json(&json);
    let p = &s["people"];
    eprintln!("{p}");
    assert_eq!(
        p["tracks"].as_array().unwrap().len(),
        2,
        "two identities: {p}"
    );
    assert_eq!(p["most_at_once"], 2);
    assert_eq!(p["forgotten"], 0);
    for t in p["tracks"].as_array().unwrap() {
        assert!(t["frames"].as_u64().unwrap() >= 60, "{t}");
        assert!(t["median_residual_mm"].as_f64().unwrap() <= 20.0, "{t}");
    }
    // Paced like the sensor: the cold starts run in the background, frames go out
    // `Searching` meanwhile, and every frame is accounted for. (When the cold starts are in
    // depends on the machine's load: `background_cold_starts_hand_over_to_the_track`.)
    let paced = tmp.path().join("paced.json");
    common::succeed(&[
        "run",
        rec_s,
        "--people",
        "4",
        "--realtime",
        "-q",
        "--viewer",
        "none",
        "--json",
        paced.to_str().unwrap(),
    ]);
    let s = common::read_json(&paced);
    eprintln!("paced: {}", s["people"]);
    assert_eq!(
        s["frames_processed"].as_u64().unwrap() + s["frames_passed_over"].as_u64().unwrap(),
        66
    );
    assert!(
        s["searching_frames"].as_u64().unwrap() > 0,
        "cold starts in the background"
    );
    // How soon each person is tracked, and whether a track is lost on the way, depends on how
    // much CPU the background search gets (it runs below the stream's priority, and the tests
    // beside this one take the rest): `bench --realtime` measures that. Here the stream must
    // have gone on and tracked someone.
    assert!(
        !s["people"]["tracks"].as_array().unwrap().is_empty(),
        "{}",
        s["people"]
    );
    let Some(python) = common::project_python() else {
        return;
    };
    let check = std::process::Command::new(&python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_rrd.py"))
        .arg(&rrd)
        .args(["--frames", "66", "--people", "2"])
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&check.stdout);
    eprintln!("{report}{}", String::from_utf8_lossy(&check.stderr));
    assert!(
        check.status.success() && report.contains("people ok"),
        "{report}"
    );
    // The files and the ROS 2 messages carry both people, read back by numpy and by two
    // independent ROS 2 decoders (each scan against its own person's template).
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts");
    for (script, file, extra) in [
        ("check_export.py", &export, vec![]),
        ("check_mcap.py", &mcap, vec!["--registered", "66"]),
    ] {
        let check = std::process::Command::new(&python)
            .arg(scripts.join(script))
            .arg(file)
            .args(["--frames", "66", "--people", "2", "--max-median-mm", "20"])
            .args(extra)
            .output()
            .unwrap();
        let report = String::from_utf8_lossy(&check.stdout);
        eprintln!("{report}{}", String::from_utf8_lossy(&check.stderr));
        assert!(
            check.status.success() && report.contains("people: ids [1, 2]"),
            "{script}: {report}"
        );
    }
}

#[test]
fn bad_people_options_are_refused_with_a_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let x = tmp.path().join("x");
    let out = common::deformstream(&[
        "synth",
        "--person",
        "arms:default:left",
        "--out",
        x.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("X must be a number"),
        "{err}"
    );
    let out = common::deformstream(&["run", "--people", "0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("at least 1"), "{err}");
}

/// Two people passing each other at one depth are one scan for a while: cut between their
/// bodies, each track registers its own part and follows it, so they part with the ids they
/// came with and neither template is dragged onto the other body. Before the cut this pass (a
/// development scene of `suite/people-heldout4.tsv`) swapped ids 11 times here and put the
/// squatter at 9.9 cm; with it, 0 and 6.9 cm.
#[test]
fn people_passing_at_one_depth_keep_their_ids_and_their_bodies() {
    if !trained() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("slow-pass");
    let rec_s = rec.to_str().unwrap();
    common::synth_people(
        &rec,
        &["arms:muscular:-1.0:0.1:0.5", "squat:female:1.0:0.12:-0.5"],
        &["--duration", "3.2", "--frames", "90", "--dense-every", "6"],
    );
    let json = tmp.path().join("eval.json");
    common::succeed(&[
        "eval",
        rec_s,
        "--people",
        "4",
        "-q",
        "--json",
        json.to_str().unwrap(),
    ]);
    let e = common::read_json(&json);
    eprintln!(
        "switches {}, merged points {} of {}",
        e["identity_switches"], e["merged_points"], e["scored_points"]
    );
    assert_eq!(e["identity_switches"], 0, "{}", e["people"]);
    for p in e["people"].as_array().unwrap() {
        let g = p["geodesic"]["mean_cm"].as_f64().unwrap();
        // Alone, these two are at 2.2 and 3.5 cm.
        assert!(g < 8.0, "person {}: {g:.2} cm", p["person"]);
        assert_eq!(p["ids"].as_array().unwrap().len(), 1, "{p}");
    }
}
