//! Body speed: linear blend skinning of the full 13,380-vertex body (target ≤ 1 ms median on
//! one core), forward kinematics alone, and shaping from macro settings.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use deformstream::body::{motion, BodyModel, ShapeParams};

fn bench(c: &mut Criterion) {
    let model = BodyModel::load_default().unwrap();
    let body = model.shape(&ShapeParams::default());
    let squat = motion::builtin("squat").unwrap();
    // Mid-squat: every bone of legs, trunk and arms rotated.
    let pose = &squat.frames[squat.len() / 4];
    let n = body.rest.vertices.len() as u64;

    let mut g = c.benchmark_group("body");
    g.throughput(Throughput::Elements(n));
    let mut out = Vec::with_capacity(body.rest.vertices.len());
    g.bench_function("skin_13380_vertices", |b| {
        b.iter(|| {
            body.pose_into(std::hint::black_box(pose), &mut out);
            std::hint::black_box(&out);
        })
    });
    g.throughput(Throughput::Elements(body.skeleton.len() as u64));
    g.bench_function("forward_kinematics", |b| {
        b.iter(|| std::hint::black_box(body.skeleton.forward(std::hint::black_box(pose))))
    });
    g.throughput(Throughput::Elements(n));
    let heavy = ShapeParams::parse("male,weight=0.8,height=0.6").unwrap();
    g.bench_function("shape_from_macros", |b| {
        b.iter(|| std::hint::black_box(model.shape(std::hint::black_box(&heavy))))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
