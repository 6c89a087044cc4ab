//! Recording readers on real Kinect-style data (`../shared/data/kinect`, skipped with a
//! message when absent) and on bad inputs written by the tests themselves.

use deformstream::frame::{DepthImage, FrameData, PointCloud};
use deformstream::geom::TriMesh;
use deformstream::io::ply::{self, PlyFormat};
use deformstream::io::{png_depth, raw_depth, rgb_image};
use deformstream::source::depth_stats::DepthStatsAccumulator;
use deformstream::source::{self, CameraSource, RecordingFormat, SourceError};
use deformstream::{CameraConfig, RgbImage};
use glam::Vec3;
use std::path::{Path, PathBuf};

fn kinect_data() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!(
            "skipping: {} is absent (real Kinect test data lives in ../shared)",
            d.display()
        );
        None
    }
}

fn depth_of(frame: &deformstream::Frame) -> &DepthImage {
    match &frame.data {
        FrameData::Rgbd { depth, .. } => depth,
        FrameData::Cloud(_) => panic!("expected a depth frame"),
    }
}

fn median_depth_m(frame: &deformstream::Frame) -> f32 {
    let mut acc = DepthStatsAccumulator::new();
    acc.add(frame, None);
    acc.finish().expect("some valid depth").median_m
}

fn assert_names(err: &SourceError, file: &str) {
    let msg = err.to_string();
    assert!(msg.contains(file), "error should name {file}: {msg}");
}

fn write(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
}

/// A small depth image with a recognisable pattern.
fn pattern(w: u32, h: u32) -> DepthImage {
    DepthImage {
        width: w,
        height: h,
        data: (0..w * h).map(|i| 500 + (i % 97) as u16 * 10).collect(),
    }
}

fn camera(w: u32, h: u32) -> String {
    format!("name = \"test\"\nwidth = {w}\nheight = {h}\nfx = 100\nfy = 100\ncx = {}\ncy = {}\ndepth_scale_per_metre = 1000\n", w / 2, h / 2)
}

// ---------------------------------------------------------------- real data

#[test]
fn tum_single_frame_in_a_tum_layout() {
    let Some(data) = kinect_data() else { return };
    let other = data.join("open3d-rgbd/RGBD/other_formats");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    std::fs::copy(
        other.join("TUM_depth.png"),
        root.join("depth/1305031102.160407.png"),
    )
    .unwrap();
    std::fs::copy(
        other.join("TUM_color.png"),
        root.join("rgb/1305031102.175304.png"),
    )
    .unwrap();
    write(&root.join("depth.txt"), "# depth maps\n# file: 'test'\n# timestamp filename\n1305031102.160407 depth/1305031102.160407.png\n");
    write(
        &root.join("rgb.txt"),
        "# color images\n1305031102.175304 rgb/1305031102.175304.png\n",
    );

    let rec = source::open(root, None).unwrap();
    assert_eq!(rec.format, RecordingFormat::Tum);
    assert_eq!(rec.camera.depth_scale_per_metre, 5000.0);
    assert!(rec.camera_source.is_assumed());
    assert_eq!(rec.frames.len(), 1);
    assert!(rec.warnings.is_empty(), "{:?}", rec.warnings);
    // 0.0149 s apart: associated (gate 0.02 s).
    assert!(rec.frames[0].rgb_path.is_some());
    let frame = source::decode(&rec.frames[0], &rec).unwrap();
    assert!((frame.timestamp - 1305031102.160407).abs() < 1e-6);
    let FrameData::Rgbd {
        depth,
        rgb: Some(rgb),
    } = &frame.data
    else {
        panic!("expected rgb-d")
    };
    assert_eq!((depth.width, depth.height), (640, 480));
    assert_eq!((rgb.width, rgb.height), (640, 480));
    let median = median_depth_m(&frame);
    assert!(
        (median - 2.4).abs() < 0.15,
        "median depth {median} m, expected ≈ 2.4 m at 5000/m"
    );

    // Depth-only TUM (no rgb.txt) is a recording too.
    std::fs::remove_file(root.join("rgb.txt")).unwrap();
    let rec = source::open(root, None).unwrap();
    assert_eq!(rec.frames[0].rgb_path, None);
    assert!(source::decode(&rec.frames[0], &rec).is_ok());
}

#[test]
fn redwood_frames_read_with_colour() {
    let Some(data) = kinect_data() else { return };
    let rec = source::open(&data.join("open3d-rgbd/RGBD"), None).unwrap();
    assert_eq!(rec.format, RecordingFormat::Redwood);
    assert_eq!(rec.frames.len(), 5);
    assert!(rec.camera_source.is_assumed());
    assert_eq!(rec.camera.depth_scale_per_metre, 1000.0);
    assert!((rec.duration() - 4.0 / 30.0).abs() < 1e-9);
    for f in &rec.frames {
        let frame = source::decode(f, &rec).unwrap();
        let FrameData::Rgbd {
            depth,
            rgb: Some(rgb),
        } = &frame.data
        else {
            panic!("{}: expected colour", frame.name)
        };
        assert_eq!((rgb.width, rgb.height), (depth.width, depth.height));
        assert_eq!(rgb.data.len(), 3 * depth.data.len());
        // Colour is a real picture: many distinct values, not one flat colour.
        let mut seen = [false; 256];
        for &b in &rgb.data {
            seen[b as usize] = true;
        }
        assert!(
            seen.iter().filter(|&&s| s).count() > 100,
            "{}: colour looks trivial",
            frame.name
        );
        let valid = depth.data.iter().filter(|&&d| d > 0).count() as f64 / depth.data.len() as f64;
        assert!(valid > 0.5, "{}: only {valid} valid depth", frame.name);
        let median = median_depth_m(&frame);
        assert!(
            (0.4..4.5).contains(&median),
            "{}: median {median} m outside the Kinect range",
            frame.name
        );
    }
}

#[test]
fn five_people_pcd_is_an_organised_kinect_cloud() {
    let Some(data) = kinect_data() else { return };
    let path = data.join("pcl-people/five_people.pcd");
    let rec = source::open(&path, None).unwrap();
    assert_eq!(rec.format, RecordingFormat::Pcd);
    let (frame, report) = source::decode_with_report(&rec.frames[0], &rec).unwrap();
    let FrameData::Cloud(cloud) = &frame.data else {
        panic!("expected a cloud")
    };
    assert_eq!(cloud.organised, Some((640, 480)));
    assert_eq!(cloud.points.len(), 640 * 480);
    let finite = cloud.points.iter().filter(|p| p.is_finite()).count();
    let valid = finite as f64 / cloud.points.len() as f64;
    assert!((valid - 0.778).abs() < 0.005, "valid fraction {valid}");
    let report = report.unwrap();
    assert_eq!(report.non_finite, cloud.points.len() - finite);
    assert_eq!(report.dropped, 0);
    assert!(cloud
        .colors
        .as_ref()
        .is_some_and(|c| c.len() == cloud.points.len()));
    // The cloud is in the camera frame: a finite point projects back onto its own pixel
    // with the Kinect v1 intrinsics the README reports for this file (fx = 525, cx = 319.5).
    let intr = deformstream::Intrinsics::KINECT_V1;
    let mut checked = 0;
    for (i, p) in cloud
        .points
        .iter()
        .enumerate()
        .filter(|(_, p)| p.is_finite())
        .step_by(997)
    {
        let uv = intr.project(*p).unwrap();
        assert!(
            (uv.x - (i % 640) as f32).abs() < 1.5 && (uv.y - (i / 640) as f32).abs() < 1.5,
            "point {i} -> {uv}"
        );
        checked += 1;
    }
    assert!(checked > 100);
}

#[test]
fn skeltrack_pngs_are_640x480_millimetre_depth() {
    let Some(data) = kinect_data() else { return };
    let dir = data.join("skeltrack");
    let rec = source::open(&dir, None).unwrap();
    assert_eq!(rec.format, RecordingFormat::DepthPng);
    assert_eq!(rec.frames.len(), 6);
    for f in &rec.frames {
        // Each file alone is a one-frame recording too.
        let single = source::open(&f.path, None).unwrap();
        assert_eq!(single.frames.len(), 1);
        assert_eq!(single.camera, CameraConfig::kinect_v1_mm());
        assert_eq!(single.camera_source, CameraSource::LayoutDefault);
        let frame = source::decode(&single.frames[0], &single).unwrap();
        let depth = depth_of(&frame);
        assert_eq!((depth.width, depth.height), (640, 480));
        let valid = depth.data.iter().filter(|&&d| d > 0).count();
        assert!(
            (60_000..90_000).contains(&valid),
            "{}: {valid} valid pixels",
            frame.name
        );
        let median = median_depth_m(&frame);
        assert!(
            (1.15..1.45).contains(&median),
            "{}: median {median} m (mm units expected)",
            frame.name
        );
    }
}

#[test]
fn raw_dump_from_a_skeltrack_frame_round_trips() {
    let Some(data) = kinect_data() else { return };
    let png = data.join("skeltrack/depth-data-1028894671.png");
    let original = png_depth::read_depth_png(&png).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // Upstream Skeltrack dumps have no extension; one .raw to show both work.
    raw_depth::write_raw_depth(&dir.path().join("depth-data-1028894671"), &original).unwrap();
    let mut flipped = original.clone();
    flipped.data.reverse();
    raw_depth::write_raw_depth(&dir.path().join("depth-data-1038901490.raw"), &flipped).unwrap();
    write(&dir.path().join("notes.txt"), "not a frame");
    let rec = source::open(dir.path(), None).unwrap();
    assert_eq!(rec.format, RecordingFormat::RawDepth);
    assert_eq!(rec.frames.len(), 2);
    assert_eq!(
        depth_of(&source::decode(&rec.frames[0], &rec).unwrap()),
        &original
    );
    assert_eq!(
        depth_of(&source::decode(&rec.frames[1], &rec).unwrap()),
        &flipped
    );
}

// ---------------------------------------------------------------- synthetic layouts

#[test]
fn raw_dumps_of_another_size_need_a_camera_toml() {
    let dir = tempfile::tempdir().unwrap();
    let img = pattern(320, 240);
    raw_depth::write_raw_depth(&dir.path().join("0001.bin"), &img).unwrap();
    // Without a camera the size is 640×480 and nothing matches.
    let err = source::open(dir.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::UnknownLayout { .. }), "{err}");
    assert!(err.to_string().contains("614400"), "{err}");
    write(&dir.path().join("camera.toml"), &camera(320, 240));
    let rec = source::open(dir.path(), None).unwrap();
    assert_eq!(rec.format, RecordingFormat::RawDepth);
    assert_eq!(
        rec.camera_source,
        CameraSource::RecordingFile(dir.path().join("camera.toml"))
    );
    assert_eq!(
        depth_of(&source::decode(&rec.frames[0], &rec).unwrap()),
        &img
    );
}

#[test]
fn camera_override_beats_camera_toml_beats_default() {
    let dir = tempfile::tempdir().unwrap();
    png_depth::write_depth_png(&dir.path().join("a.png"), &pattern(64, 48)).unwrap();
    write(&dir.path().join("camera.toml"), &camera(64, 48));
    let rec = source::open(dir.path(), None).unwrap();
    assert_eq!(rec.camera.name, "test");
    let mut over = CameraConfig::kinect_v1_mm();
    over.intrinsics.width = 64;
    over.intrinsics.height = 48;
    over.name = "override".into();
    let rec = source::open(dir.path(), Some(&over)).unwrap();
    assert_eq!(
        (rec.camera.name.as_str(), rec.camera_source.clone()),
        ("override", CameraSource::Override)
    );
    assert_eq!(
        source::decode(&rec.frames[0], &rec).unwrap().camera.name,
        "override"
    );
}

/// A `camera.toml` that cannot be read (here a folder) is an error naming it, not a silent
/// fall-back to the layout's default camera.
#[test]
fn an_unreadable_camera_toml_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    png_depth::write_depth_png(&dir.path().join("a.png"), &pattern(64, 48)).unwrap();
    std::fs::create_dir(dir.path().join("camera.toml")).unwrap();
    let err = source::open(dir.path(), None).unwrap_err();
    assert_names(&err, "camera.toml");
}

#[test]
fn tum_association_warnings_and_out_of_order_timestamps() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    write(&root.join("camera.toml"), &camera(16, 12));
    let ts = [1.0, 1.033, 1.066, 1.02, 1.1];
    let mut depth_txt = String::from("# timestamp filename\n");
    let mut rgb_txt = String::new();
    for (i, t) in ts.iter().enumerate() {
        png_depth::write_depth_png(&root.join(format!("depth/{i}.png")), &pattern(16, 12)).unwrap();
        depth_txt.push_str(&format!("{t:.6} depth/{i}.png\n"));
        if i != 2 {
            let rgb = RgbImage {
                width: 16,
                height: 12,
                data: vec![i as u8 * 40; 16 * 12 * 3],
            };
            rgb_image::write_rgb_png(&root.join(format!("rgb/{i}.png")), &rgb).unwrap();
            rgb_txt.push_str(&format!("{:.6} rgb/{i}.png\n", t + 0.005));
        }
    }
    write(&root.join("depth.txt"), &depth_txt);
    write(&root.join("rgb.txt"), &rgb_txt);
    let rec = source::open(root, None).unwrap();
    // 1.02 comes after 1.066: dropped, with a warning naming depth.txt and the line.
    assert_eq!(rec.frames.len(), 4);
    assert!(rec
        .frames
        .windows(2)
        .all(|w| w[1].timestamp > w[0].timestamp));
    let w = rec.warnings.join("\n");
    assert!(
        w.contains("depth.txt:5") && w.contains("depth/3.png"),
        "{w}"
    );
    // Frame 2 has no rgb within 0.02 s: kept, depth-only, counted.
    assert_eq!(rec.frames[2].rgb_path, None);
    assert!(w.contains("1 of 4 depth images have no RGB image"), "{w}");
    assert_eq!(rec.frames[1].rgb_path, Some(root.join("rgb/1.png")));
    let FrameData::Rgbd { rgb: Some(rgb), .. } = source::decode(&rec.frames[1], &rec).unwrap().data
    else {
        panic!()
    };
    assert_eq!(rgb.data[0], 40);
}

#[test]
fn ply_clouds_and_meshes_round_trip_in_both_encodings() {
    let dir = tempfile::tempdir().unwrap();
    let points: Vec<Vec3> = (0..50)
        .map(|i| {
            Vec3::new(
                i as f32 * 0.01,
                -(i as f32) * 0.02,
                1.0 + (i % 7) as f32 * 0.1,
            )
        })
        .collect();
    let colors: Vec<[u8; 3]> = (0..50u8).map(|i| [i, 200 - i, i * 3]).collect();
    let mesh = TriMesh {
        vertices: points[..6].to_vec(),
        triangles: vec![[0, 1, 2], [2, 3, 4], [4, 5, 0]],
    };
    for format in [PlyFormat::Ascii, PlyFormat::Binary] {
        for with_color in [false, true] {
            let cloud = PointCloud {
                points: points.clone(),
                colors: with_color.then(|| colors.clone()),
                organised: None,
            };
            let p = dir.path().join(format!("c-{format:?}-{with_color}.ply"));
            ply::write_cloud_as(&p, &cloud, format).unwrap();
            assert_eq!(
                ply::read_cloud(&p).unwrap(),
                cloud,
                "{format:?} colour={with_color}"
            );
            // A PLY cloud file is a one-frame recording.
            let rec = source::open(&p, None).unwrap();
            assert_eq!(rec.format, RecordingFormat::Ply);
            assert_eq!(
                source::decode(&rec.frames[0], &rec).unwrap().data,
                FrameData::Cloud(cloud)
            );

            let m = dir.path().join(format!("m-{format:?}-{with_color}.ply"));
            let c = with_color.then(|| &colors[..6]);
            ply::write_mesh_as(&m, &mesh, c, format).unwrap();
            let (back, back_colors) = ply::read_mesh_with_colors(&m).unwrap();
            assert_eq!(back, mesh);
            assert_eq!(back_colors.as_deref(), c);
        }
    }
    // Organised clouds keep their grid and NaN points.
    let mut grid = PointCloud {
        points: points[..48].to_vec(),
        colors: None,
        organised: Some((8, 6)),
    };
    grid.points[3] = Vec3::NAN;
    let p = dir.path().join("grid.ply");
    ply::write_cloud(&p, &grid).unwrap();
    let back = ply::read_cloud(&p).unwrap();
    assert_eq!(back.organised, Some((8, 6)));
    assert!(back.points[3].is_nan() && back.points[4] == grid.points[4]);
}

#[test]
fn a_folder_of_ply_frames_is_a_recording_and_reports_nan_points() {
    let dir = tempfile::tempdir().unwrap();
    for i in [2, 10, 1] {
        let mut pts = vec![Vec3::new(0.0, 0.0, i as f32); 5];
        pts[1] = Vec3::new(f32::NAN, 0.0, 1.0);
        pts[2] = Vec3::new(0.0, f32::INFINITY, 1.0);
        let cloud = PointCloud {
            points: pts,
            colors: None,
            organised: None,
        };
        let p = dir.path().join(format!("frame{i}.ply"));
        // Ascii PLY has no NaN spelling the reader accepts: refused, binary keeps them.
        assert!(matches!(
            ply::write_cloud_as(&p, &cloud, PlyFormat::Ascii),
            Err(deformstream::io::FileError::Format { .. })
        ));
        ply::write_cloud(&p, &cloud).unwrap();
    }
    let rec = source::open(dir.path(), None).unwrap();
    assert_eq!(rec.format, RecordingFormat::Ply);
    let names: Vec<String> = rec.frames.iter().map(|f| rec.frame_name(f)).collect();
    assert_eq!(names, ["frame1.ply", "frame2.ply", "frame10.ply"]);
    let (frame, report) = source::decode_with_report(&rec.frames[2], &rec).unwrap();
    let report = report.unwrap();
    assert_eq!(
        (report.declared_points, report.non_finite, report.dropped),
        (5, 2, 2)
    );
    let FrameData::Cloud(c) = frame.data else {
        panic!()
    };
    assert_eq!(c.points, vec![Vec3::new(0.0, 0.0, 10.0); 3]);
}

// ---------------------------------------------------------------- bad input

#[test]
fn missing_directory_is_an_io_error_naming_it() {
    let err = source::open(Path::new("/nonexistent/recording-42"), None).unwrap_err();
    assert!(matches!(err, SourceError::Io { .. }));
    assert_names(&err, "recording-42");
}

#[test]
fn file_listed_in_rgb_txt_that_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    write(&root.join("camera.toml"), &camera(8, 8));
    png_depth::write_depth_png(&root.join("depth/1.png"), &pattern(8, 8)).unwrap();
    write(&root.join("depth.txt"), "1.0 depth/1.png\n");
    write(&root.join("rgb.txt"), "1.001 rgb/gone.png\n");
    let rec = source::open(root, None).unwrap();
    assert!(
        rec.warnings
            .iter()
            .any(|w| w.contains("rgb/gone.png") && w.contains("does not exist")),
        "{:?}",
        rec.warnings
    );
    let err = source::decode(&rec.frames[0], &rec).unwrap_err();
    assert!(
        matches!(
            err,
            SourceError::Missing {
                what: "colour image",
                ..
            }
        ),
        "{err}"
    );
    assert_names(&err, "gone.png");
}

#[test]
fn corrupt_and_truncated_frames_fail_in_decode() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    write(&root.join("camera.toml"), &camera(32, 32));
    png_depth::write_depth_png(&root.join("a0.png"), &pattern(32, 32)).unwrap();
    let good = std::fs::read(root.join("a0.png")).unwrap();
    std::fs::write(root.join("a1.png"), &good[..good.len() / 2]).unwrap();
    let mut garbage = good.clone();
    for b in garbage.iter_mut().skip(60) {
        *b ^= 0x5a;
    }
    std::fs::write(root.join("a2.png"), &garbage).unwrap();
    let rec = source::open(root, None).unwrap();
    assert!(source::decode(&rec.frames[0], &rec).is_ok());
    for (f, name) in rec.frames[1..].iter().zip(["a1.png", "a2.png"]) {
        let err = source::decode(f, &rec).unwrap_err();
        assert!(matches!(err, SourceError::Format { .. }), "{err}");
        assert_names(&err, name);
    }
}

#[test]
fn corrupt_and_truncated_clouds() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = PointCloud {
        points: vec![Vec3::ONE; 100],
        colors: Some(vec![[1, 2, 3]; 100]),
        organised: None,
    };
    let p = dir.path().join("t.ply");
    ply::write_cloud(&p, &cloud).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 37]).unwrap();
    let rec = source::open(&p, None).unwrap();
    let err = source::decode(&rec.frames[0], &rec).unwrap_err();
    assert!(matches!(err, SourceError::Parse { .. }), "{err}");
    assert_names(&err, "t.ply");

    let p = dir.path().join("junk.ply");
    write(
        &p,
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n2\n",
    );
    let err = ply::read_cloud(&p).unwrap_err();
    assert_names(&err, "junk.ply");
    write(&p, "plx\nnot a ply\n");
    assert!(matches!(
        ply::read_cloud(&p).unwrap_err(),
        SourceError::Parse { .. }
    ));

    let p = dir.path().join("t.pcd");
    deformstream::io::pcd::write_pcd(&p, &cloud, deformstream::io::pcd::PcdData::BinaryCompressed)
        .unwrap();
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 100]).unwrap();
    let rec = source::open(&p, None).unwrap();
    let err = source::decode(&rec.frames[0], &rec).unwrap_err();
    assert!(matches!(err, SourceError::Format { .. }), "{err}");
    assert_names(&err, "t.pcd");
}

#[test]
fn eight_bit_or_rgb_depth_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    write(&root.join("camera.toml"), &camera(8, 8));
    let rgb = RgbImage {
        width: 8,
        height: 8,
        data: vec![9; 192],
    };
    // First frame RGB: the whole recording is refused at open.
    rgb_image::write_rgb_png(&root.join("depth/0.png"), &rgb).unwrap();
    let err = source::open(root, None).unwrap_err();
    assert!(matches!(err, SourceError::Format { .. }), "{err}");
    assert!(
        err.to_string().contains("8-bit RGB") && err.to_string().contains("16-bit"),
        "{err}"
    );
    assert_names(&err, "0.png");
    // A later 8-bit grayscale frame in a good recording fails only that frame.
    png_depth::write_depth_png(&root.join("depth/0.png"), &pattern(8, 8)).unwrap();
    image::save_buffer(
        root.join("depth/1.png"),
        &[7u8; 64],
        8,
        8,
        image::ExtendedColorType::L8,
    )
    .unwrap();
    let rec = source::open(root, None).unwrap();
    assert_eq!(rec.format, RecordingFormat::Redwood);
    assert!(source::decode(&rec.frames[0], &rec).is_ok());
    let err = source::decode(&rec.frames[1], &rec).unwrap_err();
    assert!(
        matches!(err, SourceError::Format { .. }) && err.to_string().contains("8-bit grayscale"),
        "{err}"
    );
    assert_names(&err, "1.png");
}

#[test]
fn mismatched_rgb_and_depth_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    std::fs::create_dir_all(root.join("color")).unwrap();
    write(&root.join("camera.toml"), &camera(16, 16));
    png_depth::write_depth_png(&root.join("depth/00000.png"), &pattern(16, 16)).unwrap();
    rgb_image::write_rgb_png(
        &root.join("color/00000.png"),
        &RgbImage {
            width: 8,
            height: 16,
            data: vec![0; 8 * 16 * 3],
        },
    )
    .unwrap();
    let rec = source::open(root, None).unwrap();
    let err = source::decode(&rec.frames[0], &rec).unwrap_err();
    assert!(matches!(err, SourceError::Format { .. }), "{err}");
    assert_names(&err, "color/00000.png");
    assert!(err.to_string().contains("8×16"), "{err}");
}

#[test]
fn depth_size_different_from_the_camera() {
    let dir = tempfile::tempdir().unwrap();
    png_depth::write_depth_png(&dir.path().join("d.png"), &pattern(64, 48)).unwrap();
    // Default camera is 640×480: refused at open, naming the image and both sizes.
    let err = source::open(dir.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::Format { .. }), "{err}");
    assert_names(&err, "d.png");
    assert!(
        err.to_string().contains("640×480") && err.to_string().contains("64×48"),
        "{err}"
    );
    // One odd frame later in a good recording is a decode error.
    write(&dir.path().join("camera.toml"), &camera(64, 48));
    png_depth::write_depth_png(&dir.path().join("e.png"), &pattern(32, 48)).unwrap();
    let rec = source::open(dir.path(), None).unwrap();
    let err = source::decode(&rec.frames[1], &rec).unwrap_err();
    assert!(matches!(err, SourceError::Format { .. }), "{err}");
    assert_names(&err, "e.png");
}

#[test]
fn empty_frames_and_empty_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let err = source::open(dir.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::Empty { .. }), "{err}");
    // A TUM index with only comments.
    write(&dir.path().join("depth.txt"), "# nothing here\n");
    let err = source::open(dir.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::Empty { .. }), "{err}");
    // A Redwood depth/ folder without images.
    let red = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(red.path().join("depth")).unwrap();
    let err = source::open(red.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::Empty { .. }));
    assert_names(&err, "depth");
    // A cloud frame without points, and one whose points are all NaN.
    let p = dir.path().join("empty.ply");
    ply::write_cloud(&p, &PointCloud::default()).unwrap();
    let rec = source::open(&p, None).unwrap();
    let err = source::decode(&rec.frames[0], &rec).unwrap_err();
    assert!(matches!(err, SourceError::Empty { .. }), "{err}");
    assert_names(&err, "empty.ply");
    let p = dir.path().join("nan.pcd");
    let nan = PointCloud {
        points: vec![Vec3::NAN; 4],
        colors: None,
        organised: None,
    };
    deformstream::io::pcd::write_pcd(&p, &nan, deformstream::io::pcd::PcdData::Ascii).unwrap();
    let rec = source::open(&p, None).unwrap();
    let err = source::decode(&rec.frames[0], &rec).unwrap_err();
    assert!(
        matches!(err, SourceError::Empty { .. }) && err.to_string().contains("NaN"),
        "{err}"
    );
}

#[test]
fn unknown_layouts_and_bad_index_files() {
    let dir = tempfile::tempdir().unwrap();
    write(&dir.path().join("readme.md"), "hello");
    write(&dir.path().join("blob.bin"), "123");
    let err = source::open(dir.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::UnknownLayout { .. }), "{err}");
    let p = dir.path().join("cloud.xyz");
    write(&p, "1 2 3");
    assert!(matches!(
        source::open(&p, None),
        Err(SourceError::UnknownLayout { .. })
    ));

    let tum = tempfile::tempdir().unwrap();
    write(&tum.path().join("depth.txt"), "1.0 depth/a.png\nbanana\n");
    let err = source::open(tum.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::Parse { line: 2, .. }), "{err}");
    assert_names(&err, "depth.txt");

    let cam = tempfile::tempdir().unwrap();
    write(&cam.path().join("camera.toml"), "width = \"wide\"\n");
    let err = source::open(cam.path(), None).unwrap_err();
    assert!(matches!(err, SourceError::Parse { .. }), "{err}");
    assert_names(&err, "camera.toml");
}

// ---------------------------------------------------------------- the `info` command

#[test]
fn info_prints_json_for_a_recording_and_fails_clearly() {
    let exe = env!("CARGO_BIN_EXE_deformstream");
    let dir = tempfile::tempdir().unwrap();
    for i in 0..4 {
        let mut d = pattern(64, 48);
        d.data[..(64 * 48 / 4)].fill(0);
        d.data[100] = 3000 + i;
        png_depth::write_depth_png(&dir.path().join(format!("{i}.png")), &d).unwrap();
    }
    write(&dir.path().join("cam.toml"), &camera(64, 48));
    let out = std::process::Command::new(exe)
        .args(["info", "--json", "--sample", "3", "--camera"])
        .arg(dir.path().join("cam.toml"))
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["format"], "DepthPng");
    assert_eq!(j["frames"], 4);
    assert_eq!(
        (j["width"].as_u64(), j["height"].as_u64()),
        (Some(64), Some(48))
    );
    assert_eq!(j["intrinsics_assumed"], false);
    assert_eq!(j["sampled_frames"], 3);
    assert!((j["duration_s"].as_f64().unwrap() - 0.1).abs() < 1e-9);
    assert!(
        (j["depth"]["valid_fraction"].as_f64().unwrap() - 0.75).abs() < 1e-3,
        "{j}"
    );
    assert!(j["depth"]["max_m"].as_f64().unwrap() >= 3.0);

    let text = std::process::Command::new(exe)
        .arg("info")
        .arg(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&text.stderr);
    assert!(!text.status.success());
    assert!(err.contains("0.png") && err.contains("640×480"), "{err}");

    let preset = std::process::Command::new(exe)
        .args(["info", "--camera", "no-such-preset"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!preset.status.success());
    assert!(String::from_utf8_lossy(&preset.stderr).contains("no-such-preset"));

    let missing = std::process::Command::new(exe)
        .args(["info", "/no/such/recording"])
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/no/such/recording"));
}
