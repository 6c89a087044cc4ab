//! End-to-end checks of the body: the committed asset, shaping, skinning, the template, the
//! built-in motions, BVH import of every clip in `../shared/data/mocap`, and rebuilding the
//! asset from `../shared/data/makehuman`.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use deformstream::body::build::{build_asset, BuildOptions};
use deformstream::body::bvh::{self, BvhError, BvhOptions, Family};
use deformstream::body::skeleton::bone;
use deformstream::body::{motion, BodyModel, Pose, ShapeParams, ShapedBody};
use glam::{Quat, Vec3};

fn shared_data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if p.is_dir() {
        Some(p)
    } else {
        println!("skipping: {} is absent", p.display());
        None
    }
}

fn model() -> BodyModel {
    BodyModel::load_default().expect("embedded body asset loads")
}

fn signed_volume(v: &[Vec3], t: &[[u32; 3]]) -> f32 {
    t.iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| v[i as usize]);
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

#[test]
fn default_body_is_a_166_m_human_in_the_template_frame() {
    let m = model();
    let body = m.shape(&ShapeParams::default());
    assert_eq!(body.rest.vertices.len(), 13_380);
    assert_eq!(body.rest.triangles.len(), 26_756);
    let (lo, hi) = body.rest.bbox().unwrap();
    let h = hi.y - lo.y;
    assert!((h - 1.66).abs() < 0.02, "height {h}");
    assert!(lo.y.abs() < 1e-5, "feet on y = 0, lowest at {}", lo.y);
    let pelvis = body.joints[bone::HIPS];
    assert!(
        pelvis.x.abs() < 1e-5 && pelvis.z.abs() < 1e-5,
        "pelvis at {pelvis}"
    );
    assert!((0.8..1.1).contains(&pelvis.y), "pelvis height {}", pelvis.y);
    // Facing +Z: the nose (front-most point of the head) is in front of the back of the head.
    let head: Vec<Vec3> = body
        .rest
        .vertices
        .iter()
        .copied()
        .filter(|v| v.y > 1.5)
        .collect();
    let front = head.iter().map(|v| v.z).fold(f32::MIN, f32::max);
    let back = head.iter().map(|v| v.z).fold(f32::MAX, f32::min);
    assert!(
        front - pelvis.z > pelvis.z - back,
        "face should point to +Z"
    );
    // Left on +X: the left hand's joint is at positive x.
    assert!(
        body.joints[bone::L_HAND].x > 0.3,
        "left hand at {}",
        body.joints[bone::L_HAND]
    );
    assert!(body.joints[bone::R_HAND].x < -0.3);
    // Closed, outward: positive volume of a plausible human (≈ 55–75 litres).
    let vol = signed_volume(&body.rest.vertices, &body.rest.triangles);
    assert!((0.045..0.09).contains(&vol), "volume {vol} m³");
    // Joints lie inside the body's extent and are ordered along the leg.
    assert!(body.joints[bone::L_UP_LEG].y > body.joints[bone::L_LEG].y);
    assert!(body.joints[bone::L_LEG].y > body.joints[bone::L_FOOT].y);
    assert!(body.joints[bone::HEAD].y > body.joints[bone::NECK].y);
}

#[test]
fn skinning_the_rest_pose_reproduces_the_rest_mesh() {
    let m = model();
    for preset in ["default", "female", "heavy"] {
        let body = m.shape(&ShapeParams::preset(preset).unwrap());
        let mut out = Vec::new();
        body.pose_into(&Pose::rest(), &mut out);
        assert_eq!(out.len(), body.rest.vertices.len());
        let worst = out
            .iter()
            .zip(&body.rest.vertices)
            .map(|(a, b)| a.distance(*b))
            .fold(0.0, f32::max);
        assert!(
            worst < 1e-5,
            "{preset}: rest skinning moved a vertex by {worst} m"
        );
    }
}

#[test]
fn a_rigid_pose_moves_the_body_rigidly() {
    let body = model().shape(&ShapeParams::default());
    let q = Quat::from_rotation_y(0.7);
    let mut rotations = vec![Quat::IDENTITY; deformstream::body::NUM_BONES];
    rotations[0] = q;
    let t = Vec3::new(0.3, 0.1, -0.2);
    let pose = Pose {
        root_translation: t,
        rotations,
    };
    let mut out = Vec::new();
    body.pose_into(&pose, &mut out);
    let pelvis = body.joints[bone::HIPS];
    for (p, v) in out.iter().zip(&body.rest.vertices) {
        let expect = q * (*v - pelvis) + pelvis + t;
        assert!(p.distance(expect) < 1e-4);
    }
}

#[test]
fn shape_presets_change_size_in_the_expected_direction() {
    let m = model();
    let shaped = |name: &str| m.shape(&ShapeParams::preset(name).unwrap());
    let vol = |b: &ShapedBody| signed_volume(&b.rest.vertices, &b.rest.triangles);
    let (d, f, male) = (shaped("default"), shaped("female"), shaped("male"));
    assert!(male.height() > d.height() && d.height() > f.height());
    let (tall, short) = (shaped("tall"), shaped("short"));
    assert!(tall.height() > d.height() + 0.1, "tall {}", tall.height());
    assert!(
        short.height() < d.height() - 0.08,
        "short {}",
        short.height()
    );
    let (heavy, thin) = (shaped("heavy"), shaped("thin"));
    assert!(
        vol(&heavy) > 1.08 * vol(&d),
        "heavy {} vs {}",
        vol(&heavy),
        vol(&d)
    );
    assert!(
        vol(&thin) < 0.95 * vol(&d),
        "thin {} vs {}",
        vol(&thin),
        vol(&d)
    );
    // Taller bodies have longer legs; the skeleton follows the shape.
    assert!(tall.skeleton.leg_length() > d.skeleton.leg_length() * 1.05);
    // Every shape stays in the template frame.
    for b in [&tall, &short, &heavy, &thin, &male, &f] {
        let (lo, _) = b.rest.bbox().unwrap();
        assert!(lo.y.abs() < 1e-5);
        assert!(b.joints[bone::HIPS].x.abs() < 1e-5 && b.joints[bone::HIPS].z.abs() < 1e-5);
    }
    let p = ShapeParams::parse("gender=0.2,weight=0.7").unwrap();
    let mid = m.shape(&p);
    assert!(mid.height() < d.height() && mid.height() > f.height());
}

#[test]
fn template_is_a_closed_labelled_surface_of_full_mesh_vertices() {
    let m = model();
    let t = m.template();
    let n = t.len();
    assert!((5000..=7000).contains(&n), "{n} template vertices");
    assert_eq!(t.mesh.triangles.len(), 2 * n - 4, "closed genus-0 surface");
    let mut edges = HashSet::new();
    for tri in &t.mesh.triangles {
        assert!(tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2]);
        for k in 0..3 {
            assert!(
                edges.insert((tri[k], tri[(k + 1) % 3])),
                "non-manifold edge"
            );
        }
    }
    assert!(
        edges.iter().all(|&(a, b)| edges.contains(&(b, a))),
        "open edge"
    );
    let rest = m.shape(&ShapeParams::default()).rest;
    let vol_t = signed_volume(&t.mesh.vertices, &t.mesh.triangles);
    let vol_f = signed_volume(&rest.vertices, &rest.triangles);
    assert!(
        vol_t > 0.0 && (vol_t / vol_f - 1.0).abs() < 0.05,
        "volume {vol_t} vs {vol_f}"
    );
    // Every template vertex is a full vertex with that vertex's position and part.
    let full_labels = m.part_labels();
    for (i, &f) in t.template_to_full.iter().enumerate() {
        assert_eq!(t.mesh.vertices[i], rest.vertices[f as usize]);
        assert_eq!(t.part_labels[i], full_labels[f as usize]);
        assert_eq!(t.from_full(f as usize).unwrap().vertex, i as u32);
    }
    assert!(t
        .part_labels
        .iter()
        .all(|&l| (l as usize) < t.part_names.len()));
    let parts: HashSet<u16> = t.part_labels.iter().copied().collect();
    assert_eq!(
        parts.len(),
        t.part_names.len(),
        "every part keeps template vertices"
    );
    // Full vertices map to nearby template points of their own part.
    let mut worst = 0.0f32;
    let mut sum = 0.0f32;
    for (i, v) in rest.vertices.iter().enumerate() {
        let tp = t.from_full(i).unwrap();
        let q = t.position(&tp, &t.mesh.vertices).unwrap();
        worst = worst.max(q.distance(*v));
        sum += q.distance(*v);
        assert_eq!(
            t.part_labels[tp.vertex as usize], full_labels[i],
            "vertex {i} changes part"
        );
    }
    let mean = sum / rest.vertices.len() as f32;
    assert!(
        worst < 0.02 && mean < 0.002,
        "full → template distance: mean {mean}, max {worst}"
    );
    // Roughly even sampling: no template edge is much longer than the typical one.
    let mut lengths: Vec<f32> = t
        .mesh
        .triangles
        .iter()
        .flat_map(|tri| (0..3).map(move |k| (tri[k], tri[(k + 1) % 3])))
        .map(|(a, b)| t.mesh.vertices[a as usize].distance(t.mesh.vertices[b as usize]))
        .collect();
    lengths.sort_by(f32::total_cmp);
    let median = lengths[lengths.len() / 2];
    let p99 = lengths[lengths.len() * 99 / 100];
    assert!(
        p99 < 4.0 * median,
        "edge lengths: median {median}, p99 {p99}"
    );
}

fn fingertip_reach(body: &ShapedBody, frames: &[Pose]) -> (f32, f32, f32) {
    // Largest distance of any vertex from the posed pelvis, lowest and highest per-frame minimum y.
    let mut out = Vec::new();
    let (mut reach, mut low, mut high) = (0.0f32, f32::MAX, f32::MIN);
    for pose in frames {
        body.pose_into(pose, &mut out);
        let pelvis = body.posed_joints(pose)[bone::HIPS];
        let min_y = out.iter().map(|v| v.y).fold(f32::MAX, f32::min);
        reach = reach.max(out.iter().map(|v| v.distance(pelvis)).fold(0.0, f32::max));
        low = low.min(min_y);
        high = high.max(min_y);
    }
    (reach, low, high)
}

#[test]
fn builtin_motions_are_smooth_human_and_planted() {
    let body = model().shape(&ShapeParams::default());
    assert_eq!(motion::BUILTIN_NAMES.len(), 4);
    for name in motion::BUILTIN_NAMES {
        let m = motion::builtin(name).unwrap();
        assert_eq!(m.fps, 30.0);
        assert!(m.duration() >= 4.0, "{name}: {} s", m.duration());
        let (reach, low, high) = fingertip_reach(&body, &m.frames);
        assert!(reach < 1.4, "{name}: a vertex {reach} m from the pelvis");
        assert!(
            low > -0.01 && high < 0.02,
            "{name}: feet between {low} and {high}"
        );
        // Smooth: no vertex moves more than 8 cm between frames (2.4 m/s).
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let mut worst = 0.0f32;
        for w in m.frames.windows(2) {
            body.pose_into(&w[0], &mut a);
            body.pose_into(&w[1], &mut b);
            worst = worst.max(
                a.iter()
                    .zip(&b)
                    .map(|(p, q)| p.distance(*q))
                    .fold(0.0, f32::max),
            );
        }
        assert!(
            worst < 0.08,
            "{name}: a vertex jumps {worst} m in one frame"
        );
        // And it actually moves.
        let first = body.posed(&m.frames[0]);
        let mid = body.posed(&m.frames[m.len() / 4]);
        let moved = first
            .vertices
            .iter()
            .zip(&mid.vertices)
            .map(|(p, q)| p.distance(*q))
            .fold(0.0, f32::max);
        assert!(moved > 0.2, "{name}: only {moved} m of motion");
    }
    assert!(motion::builtin("moonwalk").is_none());
    let custom = motion::procedural("squat", 2.0, 15.0, &body.skeleton).unwrap();
    assert_eq!(custom.len(), 30);
    assert_eq!(custom.fps, 15.0);
}

#[test]
fn squat_lowers_the_pelvis_and_step_turn_turns_left() {
    let body = model().shape(&ShapeParams::default());
    let squat = motion::builtin("squat").unwrap();
    let pelvis_y: Vec<f32> = squat
        .frames
        .iter()
        .map(|p| body.posed_joints(p)[bone::HIPS].y)
        .collect();
    let rest_y = body.joints[bone::HIPS].y;
    let lowest = pelvis_y.iter().copied().fold(f32::MAX, f32::min);
    assert!(
        lowest < rest_y - 0.25,
        "squat pelvis {lowest} vs standing {rest_y}"
    );
    let turn = motion::builtin("step-turn").unwrap();
    let heading = |p: &Pose| {
        let f = p.global_rotations()[bone::HIPS] * Vec3::Z;
        f.x.atan2(f.z).to_degrees()
    };
    let most = turn.frames.iter().map(heading).fold(f32::MIN, f32::max);
    assert!((85.0..95.0).contains(&most), "turns {most}°");
    assert!(
        heading(turn.frames.last().unwrap()).abs() < 1.0,
        "returns to facing +Z"
    );
    // The stance foot does not slide: each ankle moves little while the other foot swings.
    let ankles: Vec<[Vec3; 2]> = turn
        .frames
        .iter()
        .map(|p| {
            let j = body.posed_joints(p);
            [j[bone::L_FOOT], j[bone::R_FOOT]]
        })
        .collect();
    let travel = |side: usize| {
        ankles
            .windows(2)
            .map(|w| w[1][side].distance(w[0][side]))
            .sum::<f32>()
    };
    assert!(
        travel(0) < 2.0 && travel(1) < 2.0,
        "feet travel {} / {}",
        travel(0),
        travel(1)
    );
}

#[test]
fn the_asset_rebuilds_from_the_makehuman_data() {
    let Some(data) = shared_data() else { return };
    let asset = build_asset(
        &data.join("makehuman"),
        &BuildOptions::default(),
        &mut |_| {},
    )
    .expect("build");
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/body/body.safetensors.gz");
    let bytes = std::fs::read(&committed).unwrap();
    let committed = deformstream::body::asset::BodyAsset::decode(&bytes).unwrap();
    assert_eq!(
        asset.info, committed.info,
        "metadata differs from the committed asset"
    );
    assert!(
        asset == committed,
        "rebuilt asset content differs from the committed asset"
    );
    assert_eq!(
        asset.encode_payload().unwrap(),
        deformstream::body::asset::BodyAsset::decompress(&bytes).unwrap()
    );
    assert!(bytes.len() < 5_000_000, "asset is {} bytes", bytes.len());
}

#[test]
fn default_joints_match_the_rig_fallback_positions() {
    // The rig's `default_position`s (metres, Blender frame (x, −z, y)) describe the default
    // human; our joints come from shaped joint cubes and must agree to a few millimetres
    // (up to the frame's translation, taken from the pelvis).
    let Some(data) = shared_data() else { return };
    let text = std::fs::read_to_string(data.join("makehuman/rigs/rig.cmu_mb.json")).unwrap();
    let rig: HashMap<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
    let pos = |name: &str| {
        let p = rig[name]["head"]["default_position"].as_array().unwrap();
        let f = |i: usize| p[i].as_f64().unwrap() as f32;
        Vec3::new(f(0), f(2), -f(1))
    };
    let body = model().shape(&ShapeParams::default());
    let offset = body.joints[bone::HIPS] - pos("Hips");
    for (b, name) in deformstream::body::BONE_NAMES.iter().enumerate() {
        let d = (body.joints[b] - offset).distance(pos(name));
        assert!(d < 0.004, "{name}: {d} m from the rig's default position");
    }
}

fn mocap_files(data: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(data.join("mocap"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_mocap_clip_imports_and_stays_human() {
    let Some(data) = shared_data() else { return };
    let body = model().shape(&ShapeParams::default());
    let files = mocap_files(&data);
    assert!(files.len() >= 10);
    // Every clip is checked and every failure reported together.
    let mut failures: Vec<String> = Vec::new();
    macro_rules! check {
        ($c:expr, $($m:tt)+) => {
            let ok: bool = $c;
            if !ok {
                failures.push(format!($($m)+));
            }
        };
    }
    macro_rules! check_eq {
        ($a:expr, $b:expr, $($m:tt)+) => {
            if $a != $b {
                failures.push(format!("{}: {} ≠ {}", format!($($m)+), $a, $b));
            }
        };
    }
    // Clips whose actor stands on raised ground for seconds (uneven terrain, a platform):
    // the floor follows the lowest foot over a 2 s window, so their feet sit above y = 0 for
    // most frames (measured: median lowest vertex 0.14–0.34 m).
    let raised = ["daz_03_01", "daz_03_02", "daz_09_10", "daz_14_21"];
    // Tumbling acrobatics (flips on the hands): the body's arms are not the actor's, so a hand
    // or the head dips into the floor in a handstand (measured: down to 0.22 m) and a flip may
    // end crouched.
    let tumbling = ["daz_88_04", "daz_88_05", "daz_88_08", "daz_88_09"];
    for f in &files {
        let m = bvh::load(f, &body.skeleton).unwrap_or_else(|e| panic!("{e}"));
        let name = f.file_name().unwrap().to_string_lossy();
        let stem = name.trim_end_matches(".bvh");
        let (raised, tumbling) = (raised.contains(&stem), tumbling.contains(&stem));
        check!((m.fps - 30.0).abs() < 0.1, "{name}: {} fps", m.fps);
        let clip = bvh::read(f).unwrap();
        let skip = clip.family.leading_frames();
        let step = (clip.fps() / 30.0).round() as usize;
        check_eq!(m.len(), (clip.frames.len() - skip).div_ceil(step), "{name}");
        let (reach, low, _) = fingertip_reach(&body, &m.frames);
        check!(reach < 1.4, "{name}: a vertex {reach} m from the pelvis");
        // Feet never sink; a hand planted on the floor (cartwheels) may dip a few centimetres,
        // as the body's arms are not the actor's.
        let sink = if tumbling { -0.25 } else { -0.07 };
        check!(low > sink, "{name}: the body sinks {low} m into the floor");
        let lowest_foot = m
            .frames
            .iter()
            .map(|p| body.skeleton.lowest_contact(&body.skeleton.forward(p)))
            .fold(f32::MAX, f32::min);
        check!(
            lowest_foot > -0.02,
            "{name}: a foot sinks {lowest_foot} m into the floor"
        );
        // Feet near the floor: in most frames the lowest vertex is within 6 cm of it.
        let mut out = Vec::new();
        let mut mins: Vec<f32> = m
            .frames
            .iter()
            .map(|p| {
                body.pose_into(p, &mut out);
                out.iter().map(|v| v.y).fold(f32::MAX, f32::min)
            })
            .collect();
        mins.sort_by(f32::total_cmp);
        let median = mins[mins.len() / 2];
        let near = if raised || tumbling { 0.4 } else { 0.06 };
        check!(
            median.abs() < near,
            "{name}: median lowest vertex at {median} m"
        );
        // Starts and ends upright (even the backflip and the cartwheel): head above pelvis.
        // A tumbling clip may start or end mid-flip: it is upright in some frame and upside
        // down in another.
        let head_up = |p: &Pose| {
            let j = body.posed_joints(p);
            j[bone::HEAD].y - j[bone::HIPS].y
        };
        if tumbling {
            let (lo, hi) = m
                .frames
                .iter()
                .map(head_up)
                .fold((f32::MAX, f32::MIN), |(a, b), h| (a.min(h), b.max(h)));
            check!(
                hi > 0.4 && lo < 0.0,
                "{name}: head above pelvis {lo}–{hi} m"
            );
        } else {
            for p in [&m.frames[0], &m.frames[m.len() - 1]] {
                check!(head_up(p) > 0.4, "{name}: not upright");
            }
        }
        // Limbs keep their lengths (skinning is rigid per bone): the posed forearm length.
        let j0 = body.posed_joints(&m.frames[m.len() / 2]);
        let fore = j0[bone::L_FORE_ARM].distance(j0[bone::L_HAND]);
        let rest = body.joints[bone::L_FORE_ARM].distance(body.joints[bone::L_HAND]);
        check!((fore - rest).abs() < 1e-4, "{name}");
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn a_bvh_t_pose_frame_gives_a_t_pose() {
    let Some(data) = shared_data() else { return };
    let body = model().shape(&ShapeParams::default());
    let opts = BvhOptions {
        target_fps: 1000.0,
        skip_frames: Some(0),
        ..Default::default()
    };
    let mut checked = 0;
    for f in mocap_files(&data) {
        let clip = bvh::read(&f).unwrap();
        if !clip.family.has_tpose_frame() {
            continue;
        }
        let m = clip.retarget(&body.skeleton, &opts).unwrap();
        let j = body.posed_joints(&m.frames[0]);
        for (sh, hand) in [(bone::L_ARM, bone::L_HAND), (bone::R_ARM, bone::R_HAND)] {
            let d = (j[hand] - j[sh]).normalize();
            let elevation = d.y.asin().to_degrees();
            assert!(
                elevation.abs() < 12.0,
                "{}: arm at {elevation}° from horizontal",
                clip.source
            );
            assert!(d.x.abs() > 0.95, "{}: arm not sideways {d}", clip.source);
        }
        // The rest pose has the arms well below horizontal (A-pose).
        let r = body.joints[bone::L_HAND] - body.joints[bone::L_ARM];
        assert!(r.normalize().y < -0.5);
        checked += 1;
    }
    assert!(checked >= 3);

    // An all-zero frame is the capture skeleton's own zero pose: exactly a T-pose for `mb_`.
    let text = std::fs::read_to_string(data.join("mocap/mb_12_03.bvh")).unwrap();
    let header = &text[..text.find("MOTION").unwrap()];
    let channels: usize = header
        .lines()
        .filter_map(|l| l.trim().strip_prefix("CHANNELS "))
        .filter_map(|l| l.split_whitespace().next()?.parse::<usize>().ok())
        .sum();
    let zero = format!(
        "{header}MOTION\nFrames: 1\nFrame Time: 0.0333333\n{}\n",
        vec!["0"; channels].join(" ")
    );
    let clip = bvh::parse(&zero, "zero.bvh").unwrap();
    let m = clip.retarget(&body.skeleton, &opts).unwrap();
    let j = body.posed_joints(&m.frames[0]);
    for (sh, el, hand) in [
        (bone::L_ARM, bone::L_FORE_ARM, bone::L_HAND),
        (bone::R_ARM, bone::R_FORE_ARM, bone::R_HAND),
    ] {
        for (a, b) in [(sh, el), (el, hand)] {
            let d = (j[b] - j[a]).normalize();
            assert!(
                d.y.abs() < 0.03 && d.x.abs() > 0.99,
                "zero pose arm segment {d}"
            );
        }
    }
}

fn parse_err(text: &str) -> BvhError {
    bvh::parse(text, "bad.bvh").unwrap_err()
}

#[test]
fn bad_bvh_files_give_clear_errors() {
    let header = [
        "HIERARCHY",
        "ROOT hip",
        "{",
        " OFFSET 0 0 0",
        " CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        " JOINT lThigh",
        " {",
        "  OFFSET 8 -2 0",
        "  CHANNELS 3 Zrotation Xrotation Yrotation",
        "  JOINT lShin",
        "  {",
        "   OFFSET 0 -40 0",
        "   CHANNELS 3 Zrotation Xrotation Yrotation",
        "   End Site",
        "   {",
        "    OFFSET 0 -40 0",
        "   }",
        "  }",
        " }",
        "}",
        "",
    ]
    .join("\n");
    let row = |v: f32| format!("{v} 90 0 0 0 0 0 0 0 0 0 0");
    let good = format!(
        "{header}MOTION\nFrames: 2\nFrame Time: 0.0083333\n{}\n{}\n",
        row(0.0),
        row(1.0)
    );
    let clip = bvh::parse(&good, "ok.bvh").unwrap();
    assert_eq!(clip.frames.len(), 2);
    assert_eq!(clip.joints.len(), 3);

    let e = parse_err(&header);
    assert!(matches!(e, BvhError::MissingMotion { .. }), "{e}");
    assert!(e.to_string().contains("bad.bvh") && e.to_string().contains("MOTION"));

    let short_row = row(1.0).rsplit_once(' ').unwrap().0.to_string();
    let e = parse_err(&good.replace(&row(1.0), &short_row));
    assert!(
        matches!(
            e,
            BvhError::ChannelCount {
                found: 11,
                expected: 12,
                frame: 1,
                line: 25,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("bad.bvh:25"), "{e}");

    let e = parse_err(&good.replace(&format!("{}\n", row(1.0)), ""));
    assert!(
        matches!(
            e,
            BvhError::FrameCount {
                expected: 2,
                found: 1,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("truncated"));

    // A lying frame count is reported, not allocated.
    let e = parse_err(&good.replace("Frames: 2", "Frames: 999999999999"));
    assert!(matches!(e, BvhError::FrameCount { found: 2, .. }), "{e}");

    let e = parse_err(&good.replace("JOINT lShin", "JOINT lTentacle"));
    assert!(
        matches!(e, BvhError::UnknownJoint { ref joint, .. } if joint == "lTentacle"),
        "{e}"
    );
    assert!(e.to_string().contains("lTentacle"));

    let e = parse_err(&good.replace("ROOT hip", "ROOT Pelvis"));
    assert!(matches!(e, BvhError::UnknownFamily { .. }), "{e}");

    let e = parse_err(&good.replacen(
        "Zrotation Xrotation Yrotation",
        "Zrotation Xrotation Wrotation",
        1,
    ));
    assert!(
        matches!(e, BvhError::Syntax { line: 5, ref found, .. } if found == "Wrotation"),
        "{e}"
    );

    let e = parse_err(&good.replace(&row(0.0), &row(0.0).replacen(" 0 ", " zero ", 1)));
    assert!(matches!(e, BvhError::Syntax { line: 24, .. }), "{e}");

    let e = parse_err(&good.replace("Frames: 2", "Frames: two"));
    assert!(matches!(e, BvhError::Syntax { line: 22, .. }), "{e}");

    // Truncated inside the hierarchy: a block left open.
    let e = parse_err(&good.replace(" }\n}\nMOTION", " }\nMOTION"));
    assert!(matches!(e, BvhError::Syntax { .. }), "{e}");

    // Parsed, but the retarget needs more joints than a hip and one leg.
    let body = model().shape(&ShapeParams::default());
    let e = clip
        .retarget(&body.skeleton, &BvhOptions::default())
        .unwrap_err();
    assert!(matches!(e, BvhError::MissingJoint { .. }), "{e}");

    let e = bvh::load(Path::new("/nonexistent/clip.bvh"), &body.skeleton).unwrap_err();
    assert!(matches!(e, BvhError::Io { .. }) && e.to_string().contains("/nonexistent/clip.bvh"));
}

#[test]
fn corrupt_assets_are_rejected_with_a_message() {
    let e = BodyModel::from_bytes(b"not an asset").unwrap_err();
    assert!(e.to_string().contains("body asset"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("broken.safetensors.gz");
    std::fs::write(&p, b"\x1f\x8b\x08\x00garbage").unwrap();
    let e = BodyModel::load(&p).unwrap_err();
    assert!(e.to_string().contains("broken.safetensors.gz"), "{e}");
    // A valid container whose indices are out of range is refused, not trusted.
    let good = model();
    let mut asset = good.asset().clone();
    asset.triangles[0][1] = 60_000;
    assert!(BodyModel::from_asset(asset).is_err());
}

#[test]
fn parts_are_connected_patches() {
    let m = model();
    let labels = m.part_labels();
    let n = labels.len();
    let mut adj = vec![Vec::new(); n];
    for t in m.triangles() {
        for k in 0..3 {
            let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
            adj[a].push(b);
            adj[b].push(a);
        }
    }
    let mut seen = vec![false; n];
    let mut components: HashMap<u16, Vec<usize>> = HashMap::new();
    for s in 0..n {
        if seen[s] {
            continue;
        }
        seen[s] = true;
        let (mut stack, mut size) = (vec![s], 0);
        while let Some(v) = stack.pop() {
            size += 1;
            for &u in &adj[v] {
                if !seen[u] && labels[u] == labels[s] {
                    seen[u] = true;
                    stack.push(u);
                }
            }
        }
        components.entry(labels[s]).or_default().push(size);
    }
    assert_eq!(components.len(), m.part_names().len());
    for (label, sizes) in &components {
        let name = &m.part_names()[*label as usize];
        // The chest is two patches (upper back, and upper front below the neck); no part has
        // stray islands.
        assert!(sizes.len() <= 2, "{name}: {sizes:?}");
        assert!(sizes.iter().all(|&s| s >= 20), "{name}: {sizes:?}");
    }
}

#[test]
fn the_cli_builds_the_same_bytes_and_exports_meshes() {
    let exe = env!("CARGO_BIN_EXE_deformstream");
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("squat.obj");
    let out = std::process::Command::new(exe)
        .args([
            "body", "export", "--shape", "male", "--motion", "squat", "--time", "1.2",
        ])
        .arg("--out")
        .arg(&obj)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&obj).unwrap();
    assert_eq!(text.lines().filter(|l| l.starts_with("v ")).count(), 13_380);
    assert_eq!(text.lines().filter(|l| l.starts_with("f ")).count(), 26_756);
    let bad = std::process::Command::new(exe)
        .args(["body", "export", "--motion", "moonwalk"])
        .arg("--out")
        .arg(&obj)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("moonwalk"));

    let Some(data) = shared_data() else { return };
    let out = std::process::Command::new(exe)
        .args(["body", "build", "--makehuman"])
        .arg(data.join("makehuman"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let built = std::fs::read(dir.path().join("body.safetensors.gz")).unwrap();
    let committed = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/body/body.safetensors.gz"),
    )
    .unwrap();
    assert!(
        built == committed,
        "`body build` output differs from the committed asset"
    );
}

#[test]
fn asf_named_clips_import_as_the_motionbuilder_skeleton_under_its_asf_names() {
    let Some(data) = shared_data() else { return };
    let body = model().shape(&ShapeParams::default());
    // The two ASF clips: 30 fps jumps, no added T-pose frame, every frame kept.
    for name in ["asf_16_01.bvh", "asf_16_02.bvh"] {
        let clip = bvh::read(&data.join("mocap").join(name)).unwrap();
        assert_eq!(clip.family, Family::Asf, "{name}");
        assert!(
            (clip.fps() - 30.0).abs() < 0.1,
            "{name}: {} fps",
            clip.fps()
        );
        let m = clip
            .retarget(&body.skeleton, &BvhOptions::default())
            .unwrap();
        assert_eq!(m.len(), clip.frames.len(), "{name}");
        // Jumps: the pelvis rises well above its standing height in some frames.
        let pelvis: Vec<f32> = m
            .frames
            .iter()
            .map(|p| body.posed_joints(p)[bone::HIPS].y)
            .collect();
        let mut sorted = pelvis.clone();
        sorted.sort_by(f32::total_cmp);
        let (median, top) = (sorted[sorted.len() / 2], sorted[sorted.len() - 1]);
        assert!(top > median + 0.15, "{name}: pelvis {median} → {top} m");
    }
    // The ASF names are the MotionBuilder skeleton's: an `mb_` clip with its joints renamed
    // retargets to the same motion.
    let text = std::fs::read_to_string(data.join("mocap/mb_12_03.bvh")).unwrap();
    let names = [
        ("Hips", "hip"),
        ("LHipJoint", "lhipjoint"),
        ("LeftUpLeg", "lfemur"),
        ("LeftLeg", "ltibia"),
        ("LeftFoot", "lfoot"),
        ("LeftToeBase", "ltoes"),
        ("RHipJoint", "rhipjoint"),
        ("RightUpLeg", "rfemur"),
        ("RightLeg", "rtibia"),
        ("RightFoot", "rfoot"),
        ("RightToeBase", "rtoes"),
        ("LowerBack", "lowerback"),
        ("Spine", "upperback"),
        ("Spine1", "thorax"),
        ("Neck", "lowerneck"),
        ("Neck1", "upperneck"),
        ("Head", "head"),
        ("LeftShoulder", "lclavicle"),
        ("LeftArm", "lhumerus"),
        ("LeftForeArm", "lradius"),
        ("LeftHand", "lwrist"),
        ("LeftFingerBase", "lhand"),
        ("LeftHandIndex1", "lfingers"),
        ("LThumb", "lthumb"),
        ("RightShoulder", "rclavicle"),
        ("RightArm", "rhumerus"),
        ("RightForeArm", "rradius"),
        ("RightHand", "rwrist"),
        ("RightFingerBase", "rhand"),
        ("RightHandIndex1", "rfingers"),
        ("RThumb", "rthumb"),
    ];
    let renamed: String = text
        .lines()
        .map(|l| {
            let t = l.trim_start();
            for kw in ["ROOT ", "JOINT "] {
                if let Some(n) = t.strip_prefix(kw) {
                    if let Some((_, asf)) = names.iter().find(|(mb, _)| *mb == n.trim()) {
                        return format!("{}{kw}{asf}", &l[..l.len() - t.len()]);
                    }
                    panic!("joint {n} has no ASF name here");
                }
            }
            l.to_string()
        })
        .collect::<Vec<_>>()
        .join("\n");
    let opts = BvhOptions {
        skip_frames: Some(1),
        ..Default::default()
    };
    let mb = bvh::parse(&text, "mb_12_03.bvh").unwrap();
    let asf = bvh::parse(&renamed, "renamed.bvh").unwrap();
    assert_eq!(
        (mb.family, asf.family),
        (Family::MotionBuilder, Family::Asf)
    );
    let (a, b) = (
        mb.retarget(&body.skeleton, &opts).unwrap(),
        asf.retarget(&body.skeleton, &opts).unwrap(),
    );
    assert_eq!(a, b);
}
