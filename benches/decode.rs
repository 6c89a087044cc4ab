//! Depth-frame decoding, the first stage of the per-frame hot path (target: decode +
//! preprocess of a 640×480 frame ≤ 5 ms median on one core; this bench measures decode).
//!
//! Uses a real Kinect frame from `../shared/data/kinect` when present (Redwood depth and a
//! Skeltrack frame), and always a synthetic 640×480 frame written by our own encoder, so
//! the bench runs in a fresh clone too.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use deformstream::frame::DepthImage;
use deformstream::io::png_depth::{self, DepthPngReader};
use deformstream::source;
use std::hint::black_box;
use std::path::{Path, PathBuf};

fn synthetic_frame(dir: &Path) -> PathBuf {
    // A smooth body-like blob over a zero background, roughly what a segmented Kinect frame
    // compresses like.
    let (w, h) = (640u32, 480u32);
    let data = (0..w * h)
        .map(|i| {
            let (u, v) = ((i % w) as f32, (i / w) as f32);
            let r2 = ((u - 320.0) / 140.0).powi(2) + ((v - 240.0) / 200.0).powi(2);
            if r2 < 1.0 {
                (1300.0 + 200.0 * r2 + (u * 0.37).sin() * 8.0) as u16
            } else {
                0
            }
        })
        .collect();
    let p = dir.join("synthetic.png");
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

fn bench_decode(c: &mut Criterion) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut inputs = vec![("synthetic_640x480", synthetic_frame(tmp.path()))];
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect");
    for (name, rel) in [
        ("redwood_640x480", "open3d-rgbd/RGBD/depth/00000.png"),
        ("skeltrack_640x480", "skeltrack/depth-data-1028894671.png"),
    ] {
        let p = data.join(rel);
        if p.is_file() {
            inputs.push((name, p));
        } else {
            eprintln!("skipping {name}: {} is absent", p.display());
        }
    }

    let mut group = c.benchmark_group("decode_depth_png");
    group.throughput(Throughput::Elements(640 * 480));
    for (name, path) in &inputs {
        // Steady state of the pipeline's decode thread: file and output buffers reused.
        let mut reader = DepthPngReader::new();
        let mut out = DepthImage {
            width: 0,
            height: 0,
            data: Vec::new(),
        };
        group.bench_function(format!("{name}/reused_buffers"), |b| {
            b.iter(|| reader.read_into(black_box(path), &mut out).expect("decode"))
        });
        // The same decode through `image`'s PNG decoder (png 0.18), for comparison.
        let bytes = std::fs::read(path).expect("read");
        let mut buf16 = vec![0u16; 640 * 480];
        group.bench_function(format!("{name}/image_crate_png018"), |b| {
            b.iter(|| {
                use image::ImageDecoder;
                let d = image::codecs::png::PngDecoder::new(std::io::Cursor::new(black_box(
                    &bytes[..],
                )))
                .expect("png header");
                assert_eq!(d.color_type(), image::ColorType::L16);
                d.read_image(bytemuck::cast_slice_mut(&mut buf16))
                    .expect("decode");
            })
        });
        // What `source::decode` does per frame (fresh output image, owned by the Frame).
        let rec = source::open(path, None).expect("open");
        group.bench_function(format!("{name}/source_decode"), |b| {
            b.iter(|| source::decode(black_box(&rec.frames[0]), &rec).expect("decode"))
        });
    }
    // A whole Redwood frame: 16-bit depth PNG plus its JPEG colour image.
    let redwood = data.join("open3d-rgbd/RGBD");
    if redwood.is_dir() {
        let rec = source::open(&redwood, None).expect("open redwood");
        if let Some(rgb) = rec.frames[0].rgb_path.clone() {
            group.bench_function("redwood_640x480_jpeg_colour_only", |b| {
                b.iter(|| deformstream::io::rgb_image::read_rgb(black_box(&rgb)).expect("jpeg"))
            });
        }
        group.bench_function("redwood_640x480_depth_and_jpeg_colour/source_decode", |b| {
            b.iter(|| source::decode(black_box(&rec.frames[0]), &rec).expect("decode"))
        });
    }
    group.finish();

    let pcd = data.join("pcl-people/five_people.pcd");
    if pcd.is_file() {
        let mut group = c.benchmark_group("decode_pcd");
        group.throughput(Throughput::Elements(640 * 480));
        group.bench_function("five_people_binary_compressed", |b| {
            b.iter(|| deformstream::io::pcd::read_pcd(black_box(&pcd)).expect("pcd"))
        });
        // The LZF stage alone (the payload after `DATA binary_compressed\n`).
        if let Some(payload) = lzf_payload(&pcd) {
            let (csize, usize_) = (le32(&payload[0..4]), le32(&payload[4..8]));
            let compressed = &payload[8..8 + csize];
            group.throughput(Throughput::Bytes(usize_ as u64));
            let mut out = Vec::new();
            group.bench_function("five_people_lzf_only", |b| {
                b.iter(|| {
                    deformstream::io::lzf::decompress_into(black_box(compressed), usize_, &mut out)
                        .expect("lzf")
                })
            });
        }
        group.finish();
    }
}

fn le32(b: &[u8]) -> usize {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize
}

fn lzf_payload(pcd: &Path) -> Option<Vec<u8>> {
    let bytes = std::fs::read(pcd).ok()?;
    let tag = b"DATA binary_compressed\n";
    let at = bytes.windows(tag.len()).position(|w| w == tag)? + tag.len();
    Some(bytes[at..].to_vec())
}

criterion_group!(benches, bench_decode);
criterion_main!(benches);
