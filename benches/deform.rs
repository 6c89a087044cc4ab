//! Criterion benches of the deformation basis hot paths (issue 4 speed targets, for a 5–7k
//! vertex template and K = 300): Φ·U ≤ 0.2 ms, ARAP + volume with gradients ≤ 0.1 ms,
//! precomputation ≤ 2 s, cached load ≤ 50 ms.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use deformstream::deform::{
    sample_nodes, Basis, BasisCache, NodeSamplingConfig, SamplingTemplate, DEFAULT_MAX_CONDITION,
};
use deformstream::TriMesh;
use glam::Vec3;
use std::hint::black_box;

/// The shipped body template (6,000 vertices) with its committed K = 300 nodes.
fn setup() -> (deformstream::deform::ShippedBasis, TriMesh) {
    let shipped = deformstream::deform::default_basis(None).expect("shipped basis");
    let s = shipped.basis.stats();
    eprintln!(
        "bench template: N = {}, K = {}, r = {} m, supports/vertex min {} median {} max {} (mean {:.1}), nnz {}",
        s.vertices,
        s.nodes,
        s.radius,
        s.support_min,
        s.support_median,
        s.support_max,
        s.support_mean,
        shipped.basis.phi.nnz()
    );
    let mesh = shipped.template.mesh.clone();
    (shipped, mesh)
}

fn smooth_u(basis: &Basis) -> Vec<Vec3> {
    basis
        .nodes
        .iter()
        .map(|q| Vec3::new((3.0 * q.y).sin(), (2.0 * q.x).cos(), (q.z + q.y).sin()) * 0.02)
        .collect()
}

fn benches(c: &mut Criterion) {
    let (shipped, mesh) = setup();
    let basis = &shipped.basis;
    let u = smooth_u(basis);
    let n = basis.n_vertices();
    let k = basis.n_nodes();

    let mut g = c.benchmark_group("deform");
    g.throughput(Throughput::Elements(n as u64));
    let mut out = vec![Vec3::ZERO; n];
    g.bench_function(BenchmarkId::new("deform_into", n), |b| {
        b.iter(|| basis.deform_into(black_box(&u), &mut out).unwrap())
    });
    let gv: Vec<Vec3> = basis.rest.iter().map(|p| *p * 0.1).collect();
    let mut gu = vec![Vec3::ZERO; k];
    g.bench_function(BenchmarkId::new("phi_transpose_mul_into", n), |b| {
        b.iter(|| {
            basis
                .phi_transpose_mul_into(black_box(&gv), &mut gu)
                .unwrap()
        })
    });
    g.finish();

    let mut g = c.benchmark_group("regularisers");
    g.throughput(Throughput::Elements(k as u64));
    let mut grad = vec![Vec3::ZERO; k];
    g.bench_function(BenchmarkId::new("arap_into+volume_into", k), |b| {
        b.iter(|| {
            let a = basis.arap_into(black_box(&u), &mut grad).unwrap();
            let v = basis.volume_into(black_box(&u), &mut grad).unwrap();
            a + v
        })
    });
    g.bench_function(BenchmarkId::new("regularisers_accumulate", k), |b| {
        b.iter(|| {
            grad.fill(Vec3::ZERO);
            basis
                .regularisers_accumulate(black_box(&u), 1.0, 1.0, &mut grad)
                .unwrap()
        })
    });
    let mut jac = vec![glam::Mat3::IDENTITY; k];
    g.bench_function(BenchmarkId::new("node_jacobians_into", k), |b| {
        b.iter(|| basis.node_jacobians_into(black_box(&u), &mut jac).unwrap())
    });
    g.finish();

    let mut g = c.benchmark_group("precompute");
    g.sample_size(10);
    let t = &shipped.template;
    let st = SamplingTemplate {
        mesh: &t.mesh,
        part_labels: Some(&t.part_labels),
        part_names: Some(&t.part_names),
    };
    g.bench_function(BenchmarkId::new("sample_nodes", n), |b| {
        b.iter(|| sample_nodes(&st, &NodeSamplingConfig::default()).unwrap())
    });
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function(BenchmarkId::new("basis_build", n), |b| {
        b.iter(|| {
            Basis::build(
                &mesh.vertices,
                &basis.nodes,
                basis.radius,
                DEFAULT_MAX_CONDITION,
            )
            .unwrap()
        })
    });
    let dir = std::env::temp_dir().join(format!("deformstream-bench-cache-{}", std::process::id()));
    let cache = BasisCache::new(&dir);
    cache.store(basis, DEFAULT_MAX_CONDITION).unwrap();
    g.bench_function(BenchmarkId::new("cache_load", n), |b| {
        b.iter(|| {
            cache
                .load(
                    &mesh.vertices,
                    &basis.nodes,
                    basis.radius,
                    DEFAULT_MAX_CONDITION,
                )
                .unwrap()
                .unwrap()
        })
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(deform_benches, benches);
criterion_main!(deform_benches);
