//! Preprocessing of real Kinect data from `../shared/data/kinect` (skipped, with a message,
//! when the shared folder is absent, as in a fresh clone).
//!
//! - Skeltrack: six real Kinect v1 depth frames of one person's upper body, background
//!   already removed, 640×480 millimetres; intrinsics are not shipped, so the Kinect v1
//!   defaults (525/525/319.5/239.5) are assumed, as the data README says.
//! - PCL `five_people.pcd`: an organised 640×480 Kinect cloud of five people in a corridor.
//! - Open3D/TUM `TUM_depth.png`: an office scene (5000 units per metre) whose lower part
//!   is floor, seen from about 1.7 m with the camera pitched down.

use deformstream::camera::CameraConfig;
use deformstream::frame::{Frame, FrameData};
use deformstream::preprocess::{FloorStatus, PreprocessConfig, Preprocessor, Scan};
use deformstream::source;
use glam::Vec3;
use std::path::{Path, PathBuf};

fn kinect_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "skipping: {} not found (shared test data absent)",
            dir.display()
        );
        None
    }
}

/// Every frame of a recording (directory or single file), decoded.
fn frames(path: &Path, camera: Option<&CameraConfig>) -> Vec<Frame> {
    let rec = source::open(path, camera).unwrap();
    rec.frames
        .iter()
        .map(|f| source::decode(f, &rec).unwrap())
        .collect()
}

/// Value at quantile `q` of `xs` (sorted in place).
fn quantile(xs: &mut [f32], q: f32) -> f32 {
    xs.sort_by(f32::total_cmp);
    xs[((xs.len() - 1) as f32 * q).round() as usize]
}

/// Checks that hold for every non-empty scan of an organised frame.
fn check_scan_invariants(scan: &Scan, frame: &Frame) {
    let cfg = PreprocessConfig::default();
    let n = scan.len();
    let target = cfg.target_points as f32;
    assert!(
        (n as f32 / target - 1.0).abs() <= cfg.target_tolerance,
        "{}: {n} points for a target of {target}",
        frame.name
    );
    assert_eq!(scan.normals.len(), n);
    assert_eq!(scan.pixels.len(), n);
    let (w, _) = match &frame.data {
        FrameData::Rgbd { depth, .. } => (depth.width, depth.height),
        FrameData::Cloud(c) => c.organised.unwrap(),
    };
    let cam = &frame.camera;
    for ((&p, &nrm), &px) in scan.points.iter().zip(&scan.normals).zip(&scan.pixels) {
        assert!((nrm.length() - 1.0).abs() < 1e-4);
        assert!(
            nrm.dot(p) < 0.0,
            "{}: normal {nrm} at {p} faces away",
            frame.name
        );
        // The recorded pixel is a real measurement near the point (inside its voxel).
        let source_point = match &frame.data {
            FrameData::Rgbd { depth, .. } => {
                let raw = depth.data[px as usize];
                assert!(raw > 0, "{}: pixel {px} has no depth", frame.name);
                cam.intrinsics
                    .backproject((px % w) as f32, (px / w) as f32, cam.depth_m(raw))
            }
            FrameData::Cloud(c) => c.points[px as usize],
        };
        assert!(
            source_point.distance(p) <= scan.stats.voxel_m * 3f32.sqrt() + 1e-4,
            "{}: pixel {px} at {source_point} is not in the voxel of {p}",
            frame.name
        );
    }
}

#[test]
fn skeltrack_frames_segment_to_one_upper_body() {
    let Some(dir) = kinect_dir() else { return };
    let frames = frames(&dir.join("skeltrack"), None);
    assert_eq!(frames.len(), 6);
    // One preprocessor for the sequence, as the pipeline runs it.
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    for frame in &frames {
        let scan = pre.process(frame).unwrap();
        let s = &scan.stats;
        eprintln!("{}: {s:?}", frame.name);
        assert!(!scan.is_empty(), "{}: {:?}", frame.name, s.empty_reason);
        check_scan_invariants(&scan, frame);
        // The background is already removed, so the person is (nearly) every valid pixel:
        // one cluster, not a fragment.
        assert!(
            s.person_points as f32 >= 0.95 * s.valid as f32,
            "{}: person {} of {} valid pixels",
            frame.name,
            s.person_points,
            s.valid
        );
        // No floor in these frames.
        assert!(
            scan.floor.is_none(),
            "{}: floor {:?}",
            frame.name,
            scan.floor
        );
        // Upper-body extents (0.5–99.5 % quantiles against stray pixels): 0.4–1.4 m wide
        // with arms out, 0.6–1.3 m tall, 1–2 m from the camera.
        let q = |f: fn(&Vec3) -> f32, a: f32| {
            quantile(&mut scan.points.iter().map(f).collect::<Vec<_>>(), a)
        };
        let width = q(|p| p.x, 0.995) - q(|p| p.x, 0.005);
        let height = q(|p| p.y, 0.995) - q(|p| p.y, 0.005);
        let depth = q(|p| p.z, 0.5);
        eprintln!("  width {width:.2} m, height {height:.2} m, median depth {depth:.2} m");
        assert!(
            (0.4..=1.4).contains(&width),
            "{}: width {width}",
            frame.name
        );
        assert!(
            (0.6..=1.3).contains(&height),
            "{}: height {height}",
            frame.name
        );
        assert!(
            (1.0..=2.0).contains(&depth),
            "{}: depth {depth}",
            frame.name
        );
        let (lo, hi) = scan.bbox().unwrap();
        assert!(
            lo.z >= 0.8 && hi.z <= 2.0,
            "{}: bbox {lo}..{hi}",
            frame.name
        );
    }
}

#[test]
fn five_people_cloud_segments_to_one_person() {
    let Some(dir) = kinect_dir() else { return };
    let frames = frames(&dir.join("pcl-people/five_people.pcd"), None);
    let frame = &frames[0];
    match &frame.data {
        FrameData::Cloud(c) => assert_eq!(c.organised, Some((640, 480))),
        other => panic!("expected an organised cloud, got {other:?}"),
    }
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let scan = pre.process(frame).unwrap();
    let s = &scan.stats;
    eprintln!("five_people: {s:?}\n  floor {:?}", scan.floor);
    assert!(!scan.is_empty(), "{:?}", s.empty_reason);
    check_scan_invariants(&scan, frame);
    // Five people, two of them touching side by side (cut apart by the height-profile split).
    assert!(s.plausible_clusters >= 4, "several people in view: {s:?}");
    let floor = scan.floor.expect("the corridor floor is in view");
    // Extents in the floor's frame: height along its normal, width across.
    let up = floor.normal;
    let heights: Vec<f32> = scan
        .points
        .iter()
        .map(|&p| floor.signed_distance(p))
        .collect();
    let (mut hs, mut xs) = (heights.clone(), Vec::new());
    let right = (Vec3::X - up * up.x).normalize();
    xs.extend(scan.points.iter().map(|p| p.dot(right)));
    let top = quantile(&mut hs, 0.995);
    let bottom = quantile(&mut hs, 0.005);
    let width = quantile(&mut xs, 0.995) - quantile(&mut xs, 0.005);
    let forward = right.cross(up);
    let mut zs: Vec<f32> = scan.points.iter().map(|p| p.dot(forward)).collect();
    let depth = quantile(&mut zs, 0.995) - quantile(&mut zs, 0.005);
    eprintln!(
        "  person: top {top:.2} m above the floor, bottom {bottom:.2} m, width {width:.2} m, \
         depth {depth:.2} m, centroid {:?}",
        scan.centroid()
    );
    // One body, not two people merged: the walkers are ≥ 0.4 m apart in depth.
    assert!(depth < 0.7, "depth extent {depth}");
    assert!((1.4..=2.1).contains(&top), "head {top} m above the floor");
    // One walker seen from behind, not two side by side (≈ 1 m together).
    assert!((0.25..=0.8).contains(&width), "width {width}");
    assert!(bottom < 0.8, "legs reach down to {bottom} m");
}

#[test]
fn tum_frame_has_the_floor_plane() {
    let Some(dir) = kinect_dir() else { return };
    let path = dir.join("open3d-rgbd/RGBD/other_formats/TUM_depth.png");
    let frames = frames(&path, Some(&CameraConfig::tum()));
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let first = pre.process(&frames[0]).unwrap();
    eprintln!("TUM: {:?}\n  floor {:?}", first.stats, first.floor);
    assert_eq!(first.stats.floor_status, FloorStatus::Detected);
    let floor = first.floor.expect("floor in view");
    // The camera looks down at a desk scene from standing height: the floor (not the
    // table top, ≈ 0.75 m higher) is ≈ 1.7 m below it, the camera pitched ≈ 28° down.
    let tilt = floor.normal.dot(Vec3::NEG_Y).acos().to_degrees();
    assert!((1.5..=2.0).contains(&floor.d), "camera height {}", floor.d);
    assert!((15.0..=40.0).contains(&tilt), "tilt {tilt}°");
    // Much of the lower image is floor.
    assert!(first.stats.floor_points as f32 > 0.1 * first.stats.in_range as f32);
    // Every remaining point is above the floor.
    assert!(first.points.iter().all(|&p| floor.signed_distance(p) > 0.0));
    // The same view again: the plane is tracked, not searched afresh, and stays put.
    let second = pre.process(&frames[0]).unwrap();
    assert_eq!(second.stats.floor_status, FloorStatus::Tracked);
    let again = second.floor.unwrap();
    assert!(again.normal.dot(floor.normal) > 0.9998 && (again.d - floor.d).abs() < 0.01);
}

/// A body rendered by our virtual Kinect (the committed MakeHuman asset, Kinect v1 noise,
/// floor and a back wall 1.5 m behind) has exact per-pixel ground truth: the scan must be
/// the body, the floor plane the world floor. Needs no shared data.
#[test]
fn synthetic_kinect_body_segments_with_ground_truth() {
    use deformstream::body::{motion, BodyModel, ShapeParams};
    use deformstream::synth::{
        human, look_at, Albedo, SceneMesh, SensorPreset, SynthFrame, VirtualKinect,
    };

    let model = BodyModel::load_default().unwrap();
    let body = model.shape(&ShapeParams::default());
    let arms = motion::builtin("arms").unwrap();
    let colours = human::triangle_colours(&model);
    let preset = SensorPreset::by_name("kinect-v1").unwrap();
    let camera = preset.camera.clone();
    let mut kinect = VirtualKinect::new(preset);
    // Camera 2.6 m in front of the body at 1.3 m height, looking slightly down at it.
    let (eye, target) = (Vec3::new(0.3, 1.3, 2.6), Vec3::new(0.0, 0.9, 0.0));
    let world_to_camera = look_at(eye, target).unwrap();
    let floor_normal = world_to_camera.transform_vector3(Vec3::Y);

    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut vertices = Vec::new();
    let mut out = SynthFrame::new(camera.intrinsics.width, camera.intrinsics.height);
    for (k, t) in [0.0f32, 0.4, 0.8, 1.2].into_iter().enumerate() {
        body.pose_into(&arms.sample(t).unwrap(), &mut vertices);
        let mesh = SceneMesh {
            vertices: &vertices,
            triangles: &body.rest.triangles,
            albedo: Albedo::PerTriangle(&colours),
        };
        kinect
            .render(&mesh, &world_to_camera, 7 + k as u64, &mut out)
            .unwrap();
        let frame = Frame {
            index: k,
            timestamp: t as f64,
            name: format!("synthetic/{k}"),
            camera: camera.clone(),
            data: FrameData::Rgbd {
                depth: out.depth.clone(),
                rgb: Some(out.rgb.clone()),
            },
        };
        let scan = pre.process(&frame).unwrap();
        let s = &scan.stats;
        eprintln!("t = {t}: {s:?}");
        check_scan_invariants(&scan, &frame);

        let floor = scan.floor.expect("the floor is in view");
        let angle = floor
            .normal
            .dot(floor_normal)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        assert!(angle < 1.5, "floor normal off by {angle}°");
        assert!(
            (floor.d - eye.y).abs() < 0.03,
            "camera height {} vs {}",
            floor.d,
            eye.y
        );

        // Every scan point comes from a body pixel (not floor, wall or noise)...
        let truth = out.correspondence.dense();
        let on_body = scan
            .pixels
            .iter()
            .filter(|&&p| truth[p as usize] != u32::MAX)
            .count();
        let precision = on_body as f32 / scan.len() as f32;
        // ...and the person holds (nearly) all body pixels of the processing grid.
        let stride = s.pixel_stride;
        let w = camera.intrinsics.width as usize;
        let body_cells = (0..truth.len())
            .filter(|&i| {
                (i % w).is_multiple_of(stride)
                    && (i / w).is_multiple_of(stride)
                    && truth[i] != u32::MAX
            })
            .count();
        let recall = s.person_points as f32 / body_cells as f32;
        eprintln!(
            "  precision {precision:.4}, person {} of {body_cells} body cells",
            s.person_points
        );
        assert!(precision >= 0.99, "precision {precision}");
        assert!((0.9..=1.02).contains(&recall), "recall {recall}");
        assert!(scan.colors.as_ref().is_some_and(|c| c.len() == scan.len()));
    }
}

/// Renders `frames` frames with the CLI (dense ground truth on each), preprocesses them in
/// order and asserts the person keeps at least 0.9 of the body's grid cells on every one.
fn assert_body_stays_whole(what: &str, synth: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_deformstream"))
        .arg("synth")
        .args(synth)
        .args(["--dense-every", "1", "-q", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success(), "{what}: synth failed");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    for (k, frame) in frames(&out, None).iter().enumerate() {
        let scan = pre.process(frame).unwrap();
        check_scan_invariants(&scan, frame);
        let gt = deformstream::synth::groundtruth::read_frame_gt(&out, k as u32).unwrap();
        let truth = gt
            .correspondence
            .expect("dense ground truth on every frame");
        let (w, stride) = (truth.width as usize, scan.stats.pixel_stride);
        let body_cells = truth
            .pixels
            .iter()
            .filter(|&&p| {
                let p = p as usize;
                (p % w).is_multiple_of(stride) && (p / w).is_multiple_of(stride)
            })
            .count();
        let recall = scan.stats.person_points as f32 / body_cells as f32;
        eprintln!(
            "{what}, frame {k}: person {} of {body_cells} body cells, {} clusters attached",
            scan.stats.person_points, scan.stats.attached_clusters
        );
        assert!(
            recall >= 0.9,
            "{what}, frame {k}: the person holds {recall:.2} of the body"
        );
    }
}

/// An arm across the chest cuts a close-up body in two on the pixel grid: the head and the
/// raised arm in one piece, the torso in another, of similar size and apart only by the
/// arm's depth jump (CMU 14_04, drinking, from 3.5 s: without joining them, 0.58 of the
/// body was left in the scan and the registration failed at 30–40 cm). Needs the shared
/// CMU clips.
#[test]
fn a_body_cut_in_two_by_an_arm_across_it_stays_one_person() {
    let mocap = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/mocap/daz_14_04.bvh");
    if !mocap.is_file() {
        eprintln!(
            "skipping: {} not found (shared test data absent)",
            mocap.display()
        );
        return;
    }
    let clip = mocap.to_str().unwrap();
    assert_body_stays_whole(
        "drinking close-up",
        &[
            "--motion",
            clip,
            "--frames",
            "16",
            "--start",
            "3.5",
            "--distance",
            "1.3",
            "--height",
            "1.3",
            "--wall",
            "3.4",
            "--no-floor",
            "--shape",
            "thin",
            "--seed",
            "15",
        ],
    );
}

/// Seen from the side mid-turn (`recordings/step-turn` frames 37–43), a leg stepping toward
/// the camera meets the torso only across a 0.3–0.6 m depth jump: without joining them the
/// upper body (0.4–0.5 of the person) was dropped.
#[test]
fn a_side_view_split_at_the_hips_stays_one_person() {
    assert_body_stays_whole(
        "step-turn side view",
        &[
            "--motion",
            "step-turn",
            "--duration",
            "4",
            "--start",
            "1.2333",
            "--frames",
            "7",
            "--distance",
            "3.0",
            "--height",
            "1.1",
            "--wall",
            "1.6",
            "--seed",
            "2",
        ],
    );
}

#[test]
fn five_people_cloud_segments_into_several_people() {
    let Some(dir) = kinect_dir() else { return };
    let frames = frames(&dir.join("pcl-people/five_people.pcd"), None);
    let frame = &frames[0];
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut people = Vec::new();
    let view = pre.process_people_into(frame, 8, &[], &mut people).unwrap();
    eprintln!("five_people: {} people, {:?}", people.len(), view.stats);
    let floor = view.floor.expect("the corridor floor is in view");
    let mut centroids = Vec::new();
    for (k, scan) in people.iter().enumerate() {
        // A far person may have fewer cells than the target: all of them are kept.
        if scan.stats.person_points >= PreprocessConfig::default().target_points {
            check_scan_invariants(scan, frame);
        }
        let mut hs: Vec<f32> = scan
            .points
            .iter()
            .map(|&p| floor.signed_distance(p))
            .collect();
        let top = quantile(&mut hs, 0.995);
        let c = scan.centroid().unwrap();
        eprintln!(
            "  person {k}: {} points (of {}), top {top:.2} m, centroid {c:.2}",
            scan.len(),
            scan.stats.person_points
        );
        centroids.push((c, top));
    }
    // Five walkers: the middle pair is cut apart where they touch (and not glued back as a
    // "part"), the left pair stays one cluster (too little dip between the heads for the
    // split); two person-sized wall pieces come too (the tracker rejects them as flat).
    assert_eq!(people.len(), 6, "candidates");
    let walkers: Vec<_> = centroids
        .iter()
        .filter(|(_, top)| (1.4..=2.1).contains(top))
        .collect();
    assert_eq!(walkers.len(), 4, "{centroids:?}");
    for (i, a) in walkers.iter().enumerate() {
        for b in &walkers[i + 1..] {
            assert!(a.0.distance(b.0) >= 0.3, "{a:?} and {b:?}");
        }
    }
    // No pixel is given to two people.
    let mut all: Vec<u32> = people.iter().flat_map(|p| p.pixels.clone()).collect();
    let n = all.len();
    all.sort_unstable();
    all.dedup();
    assert_eq!(all.len(), n, "a pixel in two people");
    // One person asked for: the same as `process`.
    let mut one = Vec::new();
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    pre.process_people_into(frame, 1, &[], &mut one).unwrap();
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    assert_eq!(one[0].points, pre.process(frame).unwrap().points);
}
