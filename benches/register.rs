//! Criterion benches of registration (issue 6: the whole node ≥ 30 fps on a 640×480 shipped
//! recording on 2 cores, so registration ≲ 20 ms a warm frame).
//!
//! A frame of `recordings/arms` and one of `recordings/step-turn`, registered warm from the
//! ground-truth state of the previous frame (reset before every iteration, so each iteration
//! does the same work), with Gauss-Newton and the default settings; then the same frame from
//! a cold start (heading search + cold iterations).

use criterion::{criterion_group, criterion_main, Criterion};
use deformstream::model::Prior;
use deformstream::preprocess::{PreprocessConfig, Preprocessor, Scan};
use deformstream::register::{
    ground_truth_template_vertices, shipped_basis, RegisterConfig, Registrar, Track,
};
use deformstream::{source, Intrinsics};
use std::hint::black_box;
use std::path::PathBuf;
use std::sync::Arc;

fn frames(name: &str, a: usize, b: usize) -> (PathBuf, Vec<Scan>, Intrinsics) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(name);
    let rec = source::open(&root, None).expect("recording");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let scans = [a, b]
        .iter()
        .map(|&i| {
            pre.process(&source::decode(&rec.frames[i], &rec).unwrap())
                .unwrap()
        })
        .collect();
    (root, scans, rec.camera.intrinsics)
}

fn benches(c: &mut Criterion) {
    let shipped = shipped_basis().expect("basis");
    let prior = match Prior::load_default() {
        Ok(p)
            if p.check_basis(&shipped.template.mesh, &shipped.nodes)
                .is_ok() =>
        {
            Arc::new(p)
        }
        _ => {
            eprintln!("no trained default model: benchmarking with an untrained one");
            Arc::new(Prior::untrained(7).unwrap())
        }
    };
    let mut g = c.benchmark_group("register");
    for (name, prev, cur) in [("arms", 29usize, 30usize), ("step-turn", 44, 45)] {
        let (root, scans, cam) = frames(name, prev, cur);
        let mut reg = Registrar::with_shipped(&shipped, prior.clone(), RegisterConfig::default())
            .expect("registrar");
        let verts = ground_truth_template_vertices(&root, prev, &shipped.template).unwrap();
        let (track, _): (Track, f32) = reg.fit_track(&verts, scans[0].floor.as_ref());
        reg.set_track(track.clone());
        let r = reg.register(&scans[1], &cam);
        eprintln!(
            "{name} frame {cur}: {} scan points, {} iterations, median {:.1} mm, {:?}",
            scans[1].len(),
            r.iterations,
            r.quality.median_mm,
            r.timings
        );
        g.bench_function(format!("warm_frame/{name}"), |b| {
            b.iter(|| {
                reg.set_track(track.clone());
                black_box(reg.register(black_box(&scans[1]), &cam))
            })
        });
        g.bench_function(format!("cold_frame/{name}"), |b| {
            b.iter(|| {
                reg.reset();
                black_box(reg.register(black_box(&scans[1]), &cam))
            })
        });
    }
    g.finish();
}

criterion_group! {
    name = register;
    config = Criterion::default().sample_size(10);
    targets = benches
}
criterion_main!(register);
