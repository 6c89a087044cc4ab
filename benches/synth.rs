//! Virtual Kinect speed: one 640×480 frame of the posed body (with floor and wall, all
//! sensor effects), the bare rasteriser, and the PNG encoding of a frame.
//! Target (issue 3): rendering a frame ≤ 10 ms median on one core.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use deformstream::body::{motion, BodyModel, ShapeParams};
use deformstream::synth::human::triangle_colours;
use deformstream::synth::primitives::uv_sphere;
use deformstream::synth::raster::{Culling, Rasteriser, ZBuffer};
use deformstream::synth::tum::{encode_depth_png, encode_rgb_png};
use deformstream::synth::{look_at, Albedo, SceneMesh, SensorPreset, SynthFrame, VirtualKinect};
use glam::Vec3;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let model = BodyModel::load_default().unwrap();
    let body = model.shape(&ShapeParams::default());
    let arms = motion::builtin("arms").unwrap();
    // Arms half raised: a frame with self-occlusion and silhouettes.
    let pose = &arms.frames[arms.frames.len() / 4];
    let mut posed = Vec::new();
    body.pose_into(pose, &mut posed);
    let colours = triangle_colours(&model);
    let preset = SensorPreset::by_name("kinect-v1").unwrap();
    let pixels = preset.camera.intrinsics.pixel_count() as u64;
    let w2c = look_at(Vec3::new(0.0, 1.3, 1.8), Vec3::new(0.0, 1.3, 0.0)).unwrap();

    let mut g = c.benchmark_group("synth");
    g.throughput(Throughput::Elements(pixels));
    let mut kinect = VirtualKinect::new(preset.clone());
    let mut frame = SynthFrame::new(640, 480);
    let mesh = SceneMesh {
        vertices: &posed,
        triangles: &body.rest.triangles,
        albedo: Albedo::PerTriangle(&colours),
    };
    g.bench_function("render_body_640x480", |b| {
        let mut seed = 0;
        b.iter(|| {
            seed += 1;
            kinect.render(&mesh, &w2c, seed, &mut frame).unwrap();
        })
    });
    g.bench_function("pose_and_render_body_640x480", |b| {
        let mut seed = 0;
        let mut verts = Vec::new();
        b.iter(|| {
            seed += 1;
            body.pose_into(pose, &mut verts);
            let m = SceneMesh {
                vertices: &verts,
                triangles: &body.rest.triangles,
                albedo: Albedo::PerTriangle(&colours),
            };
            kinect.render(&m, &w2c, seed, &mut frame).unwrap();
        })
    });

    // The bare scan conversion of the body's 26,756 triangles.
    let cam: Vec<Vec3> = posed.iter().map(|&p| w2c.transform_point3(p)).collect();
    let mut raster = Rasteriser::new();
    let mut zbuf = ZBuffer::new(640, 480);
    g.bench_function("rasterise_body_only", |b| {
        b.iter(|| {
            zbuf.reset(640, 480);
            raster
                .draw_mesh(
                    &preset.camera.intrinsics,
                    &cam,
                    &body.rest.triangles,
                    Culling::BackFaces,
                    &mut zbuf,
                )
                .unwrap()
        })
    });
    for rings in [32u32, 128] {
        let s = uv_sphere(Vec3::new(0.0, 1.3, 0.0), 0.4, rings, 2 * rings);
        let cam: Vec<Vec3> = s
            .vertices
            .iter()
            .map(|&p| w2c.transform_point3(p))
            .collect();
        g.bench_with_input(
            BenchmarkId::new("rasterise_sphere", s.triangles.len()),
            &cam,
            |b, cam| {
                b.iter(|| {
                    zbuf.reset(640, 480);
                    raster
                        .draw_mesh(
                            &preset.camera.intrinsics,
                            cam,
                            &s.triangles,
                            Culling::BackFaces,
                            &mut zbuf,
                        )
                        .unwrap()
                })
            },
        );
    }

    kinect.render(&mesh, &w2c, 7, &mut frame).unwrap();
    g.bench_function("encode_depth_png", |b| {
        b.iter(|| {
            encode_depth_png(Path::new("bench.png"), &frame.depth)
                .unwrap()
                .len()
        })
    });
    g.bench_function("encode_rgb_png", |b| {
        b.iter(|| {
            encode_rgb_png(Path::new("bench.png"), &frame.rgb)
                .unwrap()
                .len()
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
