//! Preprocessing of one 640×480 frame, alone and together with decoding (target: decode +
//! preprocess ≤ 5 ms median on one core; run with `RAYON_NUM_THREADS=1` for "one core").
//!
//! Real frames from `../shared/data/kinect` when present: a Skeltrack person frame
//! (millimetres, background removed, Kinect v1 intrinsics assumed) and the TUM office frame
//! (5000 per metre, floor in view). A synthetic person-on-a-floor frame written by our own
//! encoder always runs, so the bench works in a fresh clone too. One `Preprocessor` is
//! reused across iterations, as in a stream: the floor is tracked and the voxel size warm.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use deformstream::camera::CameraConfig;
use deformstream::frame::{DepthImage, FrameData};
use deformstream::io::png_depth;
use deformstream::preprocess::{PreprocessConfig, Preprocessor};
use deformstream::source::{self, FrameRef, Recording};
use std::hint::black_box;
use std::path::{Path, PathBuf};

/// A standing person-like blob 2 m away over a floor 1.2 m below a level camera, in mm.
fn synthetic_frame(dir: &Path) -> PathBuf {
    let cam = CameraConfig::kinect_v1_mm();
    let i = cam.intrinsics;
    let (w, h) = (i.width, i.height);
    let data = (0..w * h)
        .map(|k| {
            let (u, v) = ((k % w) as f32, (k / w) as f32);
            let (rx, ry) = ((u - i.cx) / i.fx, (v - i.cy) / i.fy);
            // Body: an ellipse in the image at 2 m with a rounded depth profile.
            let r2 = ((u - 320.0) / 70.0).powi(2) + ((v - 250.0) / 190.0).powi(2);
            if r2 < 1.0 {
                return (2000.0 - 120.0 * (1.0 - r2).sqrt()) as u16;
            }
            // Floor y = 1.2 m: z = 1.2 / ry below the horizon, up to 4.5 m.
            if ry > 0.0 {
                let z = 1.2 / ry;
                if z < 4.5 && rx.abs() < 1.0 {
                    return (z * 1000.0) as u16;
                }
            }
            0
        })
        .collect();
    let p = dir.join("synthetic_person.png");
    png_depth::write_depth_png(
        &p,
        &DepthImage {
            width: w,
            height: h,
            data,
        },
    )
    .expect("write synthetic frame");
    p
}

fn open_one(path: &Path, camera: Option<&CameraConfig>) -> (Recording, FrameRef) {
    let rec = source::open(path, camera).expect("open frame");
    let frame = rec.frames[0].clone();
    (rec, frame)
}

fn bench_preprocess(c: &mut Criterion) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut inputs = vec![("synthetic", synthetic_frame(tmp.path()), None)];
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect");
    let skeltrack = data.join("skeltrack/depth-data-1038901490.png");
    let tum = data.join("open3d-rgbd/RGBD/other_formats/TUM_depth.png");
    if skeltrack.is_file() && tum.is_file() {
        inputs.push(("skeltrack", skeltrack, None));
        inputs.push(("tum", tum, Some(CameraConfig::tum())));
    } else {
        eprintln!(
            "{} not found: benchmarking the synthetic frame only",
            data.display()
        );
    }

    let mut group = c.benchmark_group("preprocess_640x480");
    group.throughput(Throughput::Elements(640 * 480));
    for (name, path, camera) in &inputs {
        let (rec, fref) = open_one(path, camera.as_ref());
        let frame = source::decode(&fref, &rec).expect("decode");
        assert!(matches!(frame.data, FrameData::Rgbd { .. }));
        let mut pre = Preprocessor::new(PreprocessConfig::default());
        let warm = pre.process(&frame).expect("preprocess");
        eprintln!(
            "{name}: {} points, person {} px, floor {:?}",
            warm.len(),
            warm.stats.person_points,
            warm.stats.floor_status
        );
        group.bench_function(format!("preprocess/{name}"), |b| {
            b.iter(|| black_box(pre.process(black_box(&frame)).expect("preprocess")))
        });
        let mut pre = Preprocessor::new(PreprocessConfig::default());
        group.bench_function(format!("decode+preprocess/{name}"), |b| {
            b.iter(|| {
                let frame = source::decode(black_box(&fref), &rec).expect("decode");
                black_box(pre.process(&frame).expect("preprocess"))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_preprocess);
criterion_main!(benches);
