//! End-to-end tests of the virtual Kinect and the synthetic recordings it writes.

use deformstream::camera::Intrinsics;
use deformstream::geom::TriMesh;
use deformstream::synth::groundtruth::{read_frame_gt, read_meta, read_rest_mesh};
use deformstream::synth::primitives::{axis_box, uv_sphere};
use deformstream::synth::recording::{
    write_recording, FramePose, FrameSource, RecordingSpec, SceneDescription,
};
use deformstream::synth::sensor::{DepthPrinciple, SensorModel};
use deformstream::synth::{
    look_at, Albedo, Room, SceneMesh, SensorPreset, SynthFrame, VirtualKinect,
};
use glam::{Quat, Vec3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn kinect_v1() -> SensorPreset {
    SensorPreset::by_name("kinect-v1").unwrap()
}

fn ideal_kinect() -> VirtualKinect {
    let mut p = kinect_v1();
    p.model = SensorModel::ideal(0.4, 4.5);
    let mut k = VirtualKinect::new(p);
    k.room = Room {
        floor: false,
        back_wall_z: None,
    };
    k
}

/// Camera at the world origin looking down world −Z, so camera z = −world z.
fn camera_looking_down_minus_z() -> glam::Affine3A {
    look_at(Vec3::ZERO, Vec3::new(0.0, 0.0, -1.0)).unwrap()
}

#[test]
fn a_box_face_renders_at_its_analytic_depth() {
    let mut k = ideal_kinect();
    // A box whose front face is the plane world z = −1.5 (camera depth 1.5 m).
    let b = axis_box(Vec3::new(-0.4, -0.3, -2.0), Vec3::new(0.4, 0.3, -1.5));
    let mesh = SceneMesh {
        vertices: &b.vertices,
        triangles: &b.triangles,
        albedo: Albedo::Uniform([200, 100, 50]),
    };
    let mut f = SynthFrame::new(640, 480);
    k.render(&mesh, &camera_looking_down_minus_z(), 1, &mut f)
        .unwrap();
    let i = Intrinsics::KINECT_V1;
    let (half_u, half_v) = (0.4 * i.fx / 1.5, 0.3 * i.fy / 1.5);
    let mut inside = 0;
    for v in 0..480u32 {
        for u in 0..640u32 {
            let d = f.depth.at(u, v);
            let (du, dv) = ((u as f32 - i.cx).abs(), (v as f32 - i.cy).abs());
            if du < half_u - 0.5 && dv < half_v - 0.5 {
                assert_eq!(d, 1500, "pixel {u},{v}");
                inside += 1;
            } else if du > half_u + 0.5 || dv > half_v + 0.5 {
                assert_eq!(d, 0, "pixel {u},{v} is off the box");
            }
        }
    }
    // 0.8 m × 0.6 m at 1.5 m: 280 × 210 pixels.
    assert!((inside as i64 - 280 * 210).abs() < 1000, "{inside}");
    // Every box pixel has ground truth on a front-face triangle (the −z face … its +z face
    // in world terms faces the camera: triangles 10 and 11 of `axis_box`).
    assert_eq!(
        f.correspondence.len(),
        f.depth.data.iter().filter(|&&d| d != 0).count()
    );
    assert!(f
        .correspondence
        .triangles
        .iter()
        .all(|&t| t == 10 || t == 11));
}

#[test]
fn a_floor_plane_renders_at_its_analytic_depth() {
    let mut k = ideal_kinect();
    k.room = Room {
        floor: true,
        back_wall_z: None,
    };
    // A level camera 1.2 m above the floor, looking along world −Z; no mesh.
    let w2c = look_at(Vec3::new(0.0, 1.2, 0.0), Vec3::new(0.0, 1.2, -1.0)).unwrap();
    let empty = TriMesh::default();
    let mesh = SceneMesh {
        vertices: &empty.vertices,
        triangles: &empty.triangles,
        albedo: Albedo::Uniform([0; 3]),
    };
    let mut f = SynthFrame::new(640, 480);
    k.render(&mesh, &w2c, 3, &mut f).unwrap();
    let i = Intrinsics::KINECT_V1;
    let mut checked = 0;
    for v in 0..480u32 {
        // The ray through row v drops (v − cy)/fy per metre of depth: it meets the floor
        // at z = 1.2·fy/(v − cy).
        let dv = (v as f32 - i.cy) / i.fy;
        let z = if dv > 0.0 { 1.2 / dv } else { f32::INFINITY };
        for u in (0..640u32).step_by(13) {
            let d = f.depth.at(u, v);
            if (0.41..=4.49).contains(&z) {
                assert!((d as f32 - z * 1000.0).abs() <= 0.51, "row {v}: {d} vs {z}");
                checked += 1;
            } else if z > 4.5 + 0.01 {
                assert_eq!(d, 0, "row {v} is beyond the range");
            }
        }
    }
    // Rows 380–479 see the floor within range, 50 sampled columns each.
    assert_eq!(checked, 100 * 50);
    assert!(f.correspondence.is_empty(), "the floor is not the body");
}

/// The angle between the sphere's normal and the viewing ray at camera-frame point `p`.
fn sphere_theta(p: Vec3, centre: Vec3) -> f32 {
    let n = (p - centre).normalize();
    n.dot(-p.normalize()).clamp(-1.0, 1.0).acos()
}

#[test]
fn back_projected_pixels_lie_within_the_noise_model_of_their_ground_truth_point() {
    let preset = kinect_v1();
    let model = preset.model.clone();
    let mut k = VirtualKinect::new(preset.clone());
    // Floor and wall on, so the sphere has depth edges against a background.
    k.room = Room {
        floor: true,
        back_wall_z: Some(-3.2),
    };
    let w2c = look_at(Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 1.0, -1.0)).unwrap();
    let centre_world = Vec3::new(0.1, 1.0, -1.8);
    let s = uv_sphere(centre_world, 0.3, 64, 128);
    let mesh = SceneMesh {
        vertices: &s.vertices,
        triangles: &s.triangles,
        albedo: Albedo::Uniform([200, 200, 200]),
    };
    let mut f = SynthFrame::new(640, 480);
    k.render(&mesh, &w2c, 42, &mut f).unwrap();
    let i = preset.camera.intrinsics;
    let cam: Vec<Vec3> = s
        .vertices
        .iter()
        .map(|&p| w2c.transform_point3(p))
        .collect();
    let centre = w2c.transform_point3(centre_world);
    let DepthPrinciple::StructuredLight {
        baseline_m,
        disparity_step_px,
    } = model.principle
    else {
        panic!("kinect-v1 is structured light");
    };
    let c = &f.correspondence;
    assert!(c.len() > 20_000, "{} sphere pixels", c.len());
    let (mut within, mut total) = (0usize, 0usize);
    for k in 0..c.len() {
        let px = c.pixels[k];
        let (u, v) = ((px % i.width) as f32, (px / i.width) as f32);
        let z = preset.camera.depth_m(f.depth.data[px as usize]);
        let measured = i.backproject(u, v, z);
        let truth = c.surface_point(k, &cam, &s.triangles).unwrap();
        let theta = sphere_theta(truth, centre);
        // Axial: 3σz plus half a disparity step (z²·step/(f·b)) and half a millimetre.
        let q = truth.z * truth.z * disparity_step_px / (i.fx * baseline_m);
        let axial_tol = 3.0 * model.sigma_z(truth.z, theta) + 0.5 * q + 0.0005;
        // Lateral: 3σL pixels (plus the pixel's own half-width) at that depth. The jitter
        // uses the displaced pixel's angle, capped at the grazing limit: bound it by the σL
        // there, the largest the sensor uses.
        let sigma_l = model.sigma_lateral_px(model.grazing_max_rad);
        let lateral_tol = (3.0 * sigma_l + 0.75) * truth.z / i.fx;
        let dz = (measured.z - truth.z).abs();
        let dxy = (measured.truncate() * truth.z / measured.z - truth.truncate()).length();
        total += 1;
        if dz <= axial_tol && dxy <= lateral_tol {
            within += 1;
        }
        // Nothing is further off than twice the 3σ band: no wrong-surface ground truth.
        assert!(
            dz <= 2.0 * axial_tol,
            "pixel {u},{v}: dz {dz} > 2·{axial_tol}"
        );
        assert!(dxy <= 2.0 * lateral_tol, "pixel {u},{v}: dxy {dxy}");
    }
    let frac = within as f64 / total as f64;
    assert!(frac > 0.99, "only {frac} of pixels within 3σ");
}

#[test]
fn the_sensor_drops_grazing_edges_and_shadows() {
    let preset = kinect_v1();
    let mut noisy = VirtualKinect::new(preset);
    noisy.room = Room {
        floor: false,
        back_wall_z: Some(-3.0),
    };
    let mut ideal = ideal_kinect();
    ideal.room = noisy.room.clone();
    let w2c = camera_looking_down_minus_z();
    let s = uv_sphere(Vec3::new(0.0, 0.0, -1.5), 0.3, 48, 96);
    let mesh = SceneMesh {
        vertices: &s.vertices,
        triangles: &s.triangles,
        albedo: Albedo::Uniform([200, 200, 200]),
    };
    let (mut a, mut b) = (SynthFrame::new(640, 480), SynthFrame::new(640, 480));
    noisy.render(&mesh, &w2c, 5, &mut a).unwrap();
    ideal.render(&mesh, &w2c, 5, &mut b).unwrap();
    let valid = |f: &SynthFrame| f.depth.data.iter().filter(|&&d| d != 0).count();
    // The noisy sensor loses pixels (edges, grazing rim, shadow, holes) but most survive.
    let (va, vb) = (valid(&a), valid(&b));
    assert!(va < vb && va as f64 > 0.9 * vb as f64, "{va} vs {vb}");
    // The projector sits to the camera's right, so the wall left of the sphere is shadowed:
    // on the centre row, the wall just left of the sphere's silhouette is invalid.
    let row = 240usize * 640;
    let left_edge = (0..640)
        .find(|&u| b.correspondence.dense()[row + u] != u32::MAX)
        .unwrap();
    let shadow = (left_edge - 8..left_edge - 2)
        .filter(|&u| a.depth.data[row + u] == 0)
        .count();
    assert!(shadow >= 5, "no projector shadow left of the sphere");
    let right_edge = (0..640)
        .rev()
        .find(|&u| b.correspondence.dense()[row + u] != u32::MAX)
        .unwrap();
    let lit = (right_edge + 3..right_edge + 9)
        .filter(|&u| a.depth.data[row + u] != 0)
        .count();
    assert!(lit >= 4, "the right side is lit by the projector");
}

/// A sphere bobbing up and down: a body-free motion for recording tests.
struct BobbingSphere {
    mesh: TriMesh,
}

impl FrameSource for BobbingSphere {
    fn frame_count(&self) -> usize {
        12
    }
    fn pose(&self, index: usize, vertices: &mut Vec<Vec3>) -> FramePose {
        let t = Vec3::new(0.0, 0.05 * (index as f32 * 0.7).sin(), 0.0);
        vertices.clear();
        vertices.extend(self.mesh.vertices.iter().map(|&p| p + t));
        FramePose {
            root_translation: t,
            rotations: vec![Quat::from_rotation_y(index as f32 * 0.1)],
        }
    }
}

fn sphere_spec(seed: u64) -> RecordingSpec {
    RecordingSpec {
        sensor: kinect_v1(),
        room: Room::default(),
        eye: Vec3::new(0.0, 1.1, 1.6),
        target: Vec3::new(0.0, 1.0, 0.0),
        camera_path: Vec::new(),
        frames: 6,
        fps: 30.0,
        seed,
        dense_every: 2,
        motion: "bobbing-sphere".into(),
        shape: "r=0.3".into(),
        generator: "tests/synth.rs".into(),
        rgb_format: deformstream::synth::tum::RgbFormat::Png,
        people: Vec::new(),
    }
}

fn write_sphere_recording(dir: &Path, seed: u64) -> (TriMesh, BobbingSphere) {
    let mesh = uv_sphere(Vec3::new(0.0, 1.0, 0.0), 0.3, 32, 64);
    let source = BobbingSphere { mesh: mesh.clone() };
    let bones = vec!["root".to_string()];
    let scene = SceneDescription {
        rest: &mesh,
        albedo: Albedo::Uniform([180, 60, 60]),
        bones: &bones,
    };
    write_recording(dir, &sphere_spec(seed), &scene, &source, &|| {}).unwrap();
    (mesh, source)
}

fn all_files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

#[test]
fn the_same_seed_gives_byte_identical_recordings_and_another_seed_differs() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    write_sphere_recording(a.path(), 11);
    write_sphere_recording(b.path(), 11);
    write_sphere_recording(c.path(), 12);
    let (fa, fb, fc) = (
        all_files(a.path()),
        all_files(b.path()),
        all_files(c.path()),
    );
    // TUM layout: 6 frames of rgb + depth, three indexes, camera.toml, ground truth.
    assert_eq!(fa.keys().filter(|p| p.starts_with("depth")).count(), 6);
    assert_eq!(fa.keys().filter(|p| p.starts_with("rgb/")).count(), 6);
    for f in [
        "rgb.txt",
        "depth.txt",
        "associations.txt",
        "camera.toml",
        "groundtruth/meta.json",
        "groundtruth/README.md",
    ] {
        assert!(fa.contains_key(Path::new(f)), "missing {f}");
    }
    assert_eq!(fa, fb, "same seed, different bytes");
    assert_eq!(fa.keys().collect::<Vec<_>>(), fc.keys().collect::<Vec<_>>());
    let depth_differs = fa
        .iter()
        .filter(|(p, _)| p.starts_with("depth"))
        .all(|(p, bytes)| fc[p] != *bytes);
    assert!(
        depth_differs,
        "another seed must give other noise in every depth frame"
    );
    let camera = std::fs::read_to_string(a.path().join("camera.toml")).unwrap();
    let cfg: deformstream::CameraConfig = toml::from_str(&camera).unwrap();
    assert_eq!(cfg, kinect_v1().camera);
}

#[test]
fn ground_truth_round_trips_and_matches_a_direct_render() {
    let dir = tempfile::tempdir().unwrap();
    let (mesh, source) = write_sphere_recording(dir.path(), 21);
    let meta = read_meta(dir.path()).unwrap();
    assert_eq!(meta.frames.len(), 6);
    assert_eq!(meta.vertex_count as usize, mesh.vertices.len());
    assert_eq!(read_rest_mesh(dir.path()).unwrap(), mesh);
    let spec = sphere_spec(21);
    let w2c = look_at(spec.eye, spec.target).unwrap();
    let mut k = VirtualKinect::new(spec.sensor.clone());
    k.room = spec.room.clone();
    for entry in &meta.frames {
        let gt = read_frame_gt(dir.path(), entry.index).unwrap();
        let mut verts = Vec::new();
        let pose = source.pose(entry.index as usize, &mut verts);
        assert_eq!(gt.root_translation, pose.root_translation);
        assert_eq!(gt.rotations, pose.rotations);
        let p = Vec3::new(0.2, 1.0, -0.3);
        assert!((gt.world_to_camera.transform_point3(p) - w2c.transform_point3(p)).length() < 1e-6);
        // Dense ground truth every second frame (dense_every = 2).
        assert_eq!(gt.vertices.is_some(), entry.index % 2 == 0);
        assert_eq!(gt.correspondence.is_some(), entry.index % 2 == 0);
        if let (Some(v), Some(c)) = (&gt.vertices, &gt.correspondence) {
            assert_eq!(*v, verts);
            let scene = SceneMesh {
                vertices: &verts,
                triangles: &mesh.triangles,
                albedo: Albedo::Uniform([180, 60, 60]),
            };
            let mut f = SynthFrame::new(640, 480);
            k.render(
                &scene,
                &w2c,
                deformstream::synth::recording::frame_seed(21, entry.index as u64),
                &mut f,
            )
            .unwrap();
            assert_eq!(c.pixels, f.correspondence.pixels);
            assert_eq!(c.triangles, f.correspondence.triangles);
            assert_eq!(entry.body_pixels as usize, c.len());
            for (a, b) in c.bary.iter().zip(&f.correspondence.bary) {
                assert!((a[0] - b[0]).abs() < 1e-4 && (a[1] - b[1]).abs() < 1e-4);
            }
            // The listed pixels are exactly the valid ones of the recorded depth PNG.
            let name = format!("{:.6}", entry.timestamp);
            let png = image::open(dir.path().join("depth").join(format!("{name}.png"))).unwrap();
            let png = png.into_luma16();
            let valid_sphere: Vec<u32> = c.pixels.clone();
            for &px in &valid_sphere {
                assert_ne!(png.as_raw()[px as usize], 0);
            }
            assert_eq!(png.as_raw(), &f.depth.data);
        }
    }
    // A corrupt file is an error naming it, not a panic.
    let frame0 = dir.path().join("groundtruth/frames/000000.bin.gz");
    std::fs::write(&frame0, b"garbage").unwrap();
    let e = read_frame_gt(dir.path(), 0).unwrap_err().to_string();
    assert!(e.contains("000000.bin.gz"), "{e}");
}

#[test]
fn the_rgb_image_is_lit_and_registered_to_the_depth() {
    let mut k = VirtualKinect::new(kinect_v1());
    k.room = Room {
        floor: true,
        back_wall_z: Some(-3.0),
    };
    let w2c = look_at(Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 1.0, -1.0)).unwrap();
    let s = uv_sphere(Vec3::new(0.0, 1.0, -1.5), 0.3, 48, 96);
    let albedo = [200, 40, 40];
    let mesh = SceneMesh {
        vertices: &s.vertices,
        triangles: &s.triangles,
        albedo: Albedo::Uniform(albedo),
    };
    let mut f = SynthFrame::new(640, 480);
    k.render(&mesh, &w2c, 1, &mut f).unwrap();
    let rgb = |u: usize, v: usize| {
        let i = 3 * (v * 640 + u);
        [f.rgb.data[i], f.rgb.data[i + 1], f.rgb.data[i + 2]]
    };
    // The wall faces the camera and the light comes from beside the camera: it is lit well
    // above the ambient share (0.35) of its colour.
    let wall = rgb(20, 100);
    let wall_albedo = k.wall_color;
    assert!(wall[0] as f32 > 0.6 * wall_albedo[0] as f32, "{wall:?}");
    // The sphere's centre pixel has the sphere's hue, and its lit upper right is brighter
    // than its lower left (light from the upper right).
    let centre = rgb(320, 240);
    assert!(centre[0] > 3 * centre[1] && centre[0] > 100, "{centre:?}");
    assert!(rgb(360, 200)[0] > rgb(280, 280)[0]);
    // Registered: every pixel with body ground truth shows the sphere's colour.
    for &p in f.correspondence.pixels.iter().step_by(97) {
        let c = rgb(p as usize % 640, p as usize / 640);
        assert!(c[0] > 2 * c[1], "pixel {p}: {c:?}");
    }
}

fn deformstream(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_deformstream"))
        .args(args)
        .output()
        .unwrap()
}

fn stderr_of(args: &[&str]) -> String {
    let out = deformstream(args);
    assert!(!out.status.success(), "{args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn bad_arguments_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let o = out.to_str().unwrap();
    let e = stderr_of(&["synth", "--motion", "moonwalk", "--out", o]);
    assert!(
        e.contains("unknown motion \"moonwalk\"") && e.contains("arms"),
        "{e}"
    );
    let e = stderr_of(&["synth", "--camera", "kinect-v9", "--out", o]);
    assert!(
        e.contains("unknown camera preset") && e.contains("kinect-v2"),
        "{e}"
    );
    let e = stderr_of(&["synth", "--shape", "gender=2", "--out", o]);
    assert!(e.contains("gender") && e.contains("[0, 1]"), "{e}");
    let e = stderr_of(&["synth", "--shape", "gender:0.3", "--out", o]);
    assert!(e.contains("unknown shape preset"), "{e}");
    let e = stderr_of(&["synth", "--shape", "wingspan=0.3", "--out", o]);
    assert!(e.contains("unknown shape setting"), "{e}");
    let e = stderr_of(&["synth", "--frames", "100000", "--out", o]);
    assert!(e.contains("asked for 100000"), "{e}");
    let e = stderr_of(&["synth", "--motion", "missing.bvh", "--out", o]);
    assert!(e.contains("missing.bvh"), "{e}");
    let e = stderr_of(&["synth", "shapes", "--count", "0", "--out", o]);
    assert!(e.contains("--count"), "{e}");
    let e = stderr_of(&["synth"]);
    assert!(e.contains("--out"), "{e}");
    // Nothing was written by the failed runs.
    assert!(!out.join("groundtruth").exists());
}

/// Renders a short body recording with the CLI (QVGA keeps the test quick).
fn render_body(out: &Path, seed: &str, extra: &[&str]) {
    let mut args = vec![
        "synth",
        "--motion",
        "arms",
        "--duration",
        "2",
        "--frames",
        "4",
        "--camera",
        "kinect-v1-qvga",
        "--seed",
        seed,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = deformstream(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn body_recordings_are_reproducible_and_their_pixels_match_the_ground_truth() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    render_body(a.path(), "5", &[]);
    render_body(b.path(), "5", &[]);
    render_body(c.path(), "6", &["--rgb-format", "jpg"]);
    let (fa, fb, fc) = (
        all_files(a.path()),
        all_files(b.path()),
        all_files(c.path()),
    );
    assert_eq!(fa, fb, "same seed, different bytes");
    assert_ne!(fa, fc);
    // JPEG colour images are listed in rgb.txt and decode at the depth's size.
    let rgb_txt = std::fs::read_to_string(c.path().join("rgb.txt")).unwrap();
    let first_jpg = rgb_txt
        .lines()
        .find(|l| !l.starts_with('#'))
        .unwrap()
        .split_whitespace()
        .nth(1)
        .unwrap();
    assert!(first_jpg.ends_with(".jpg"), "{first_jpg}");
    let img = image::open(c.path().join(first_jpg)).unwrap();
    assert_eq!((img.width(), img.height()), (320, 240));
    // Refuses to overwrite without --force, replaces with it.
    let e = stderr_of(&[
        "synth",
        "--frames",
        "1",
        "--out",
        a.path().to_str().unwrap(),
    ]);
    assert!(e.contains("--force"), "{e}");
    render_body(a.path(), "5", &["--force"]);
    assert_eq!(all_files(a.path()), fb);

    let meta = read_meta(a.path()).unwrap();
    assert_eq!(meta.frames.len(), 4);
    assert_eq!(meta.bones.len(), deformstream::body::NUM_BONES);
    let rest = read_rest_mesh(a.path()).unwrap();
    assert_eq!(rest.vertices.len(), meta.vertex_count as usize);
    let preset = SensorPreset::by_name("kinect-v1-qvga").unwrap();
    let model = preset.model.clone();
    let i = preset.camera.intrinsics;
    let (mut within, mut total) = (0usize, 0usize);
    for entry in &meta.frames {
        let gt = read_frame_gt(a.path(), entry.index).unwrap();
        let verts = gt.vertices.unwrap();
        let corr = gt.correspondence.unwrap();
        assert!(corr.len() > 2000, "{} body pixels", corr.len());
        let png = image::open(
            a.path()
                .join("depth")
                .join(format!("{:.6}.png", entry.timestamp)),
        )
        .unwrap()
        .into_luma16();
        let cam: Vec<Vec3> = verts
            .iter()
            .map(|&p| gt.world_to_camera.transform_point3(p))
            .collect();
        for k in 0..corr.len() {
            let px = corr.pixels[k];
            let z = preset.camera.depth_m(png.as_raw()[px as usize]);
            let measured = i.backproject((px % i.width) as f32, (px / i.width) as f32, z);
            let truth = corr.surface_point(k, &cam, &rest.triangles).unwrap();
            // 3σ of the noise model at the grazing limit (the body's angles are unknown
            // here), half a disparity step, and 3σL of lateral jitter plus half a pixel.
            let q = truth.z * truth.z * 0.125 / (i.fx * 0.075);
            let axial = 3.0 * model.sigma_z(truth.z, model.grazing_max_rad) + 0.5 * q + 0.0005;
            let lateral =
                (3.0 * model.sigma_lateral_px(model.grazing_max_rad) + 0.75) * truth.z / i.fx;
            let dxy = (measured.truncate() * truth.z / measured.z - truth.truncate()).length();
            total += 1;
            if (measured.z - truth.z).abs() <= axial && dxy <= lateral {
                within += 1;
            }
        }
    }
    assert!(
        within as f64 > 0.99 * total as f64,
        "{within} of {total} within 3σ"
    );
}

#[test]
fn the_training_set_reads_back_with_consistent_correspondences() {
    let dir = tempfile::tempdir().unwrap();
    let o = deformstream(&[
        "synth",
        "shapes",
        "--count",
        "3",
        "--points",
        "500",
        "--scan-points",
        "800",
        "--camera",
        "kinect-v1-qvga",
        "--seed",
        "3",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (meta, samples) = deformstream::synth::training::read_training_set(dir.path()).unwrap();
    assert_eq!(samples.len(), 3);
    assert_eq!(meta.samples.len(), 3);
    let shapes: std::collections::HashSet<&str> =
        samples.iter().map(|s| s.shape.as_str()).collect();
    assert_eq!(shapes.len(), 3, "every sample has its own shape");
    for s in &samples {
        assert_eq!(s.full.len(), 500);
        assert!(
            s.partial.len() > 100 && s.partial.len() <= 800,
            "{}",
            s.partial.len()
        );
        assert_eq!(
            s.template_vertices.len(),
            meta.template_vertex_count as usize
        );
        // Every point lies near the posed position of its template vertex (the template's
        // spacing is a few centimetres; scans add the sensor noise).
        for set in [&s.full, &s.partial] {
            let near = set
                .points
                .iter()
                .zip(&set.template_vertex)
                .filter(|(p, &t)| (**p - s.template_vertices[t as usize]).length() < 0.06)
                .count();
            assert!(
                near as f64 > 0.97 * set.len() as f64,
                "{near} of {}",
                set.len()
            );
        }
        // The partial scan sees one side: its points face the camera.
        let eye = s.world_to_camera.inverse().transform_point3(Vec3::ZERO);
        let centroid = s.full.points.iter().copied().sum::<Vec3>() / s.full.len() as f32;
        let nearer = s
            .partial
            .points
            .iter()
            .filter(|p| (**p - eye).length() < (centroid - eye).length())
            .count();
        assert!(nearer as f64 > 0.6 * s.partial.len() as f64);
    }
}
