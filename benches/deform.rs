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

/// The benchmark template: a closed bent tube of 100 × 60 = 6,000 vertices (+2 caps), 1.7 m
/// long and 15 cm in radius, so a 0.2 m support holds about as many nodes as on a body.
fn template() -> TriMesh {
    let (rings, segs, rho) = (100usize, 60usize, 0.15f32);
    let centre = |t: f32| Vec3::new(0.3 * (t * 3.0).sin(), 1.7 * t, 0.1 * (t * 2.0).cos());
    let mut vertices = Vec::new();
    for k in 0..rings {
        let t = k as f32 / (rings - 1) as f32;
        let tan = (centre((t + 1e-3).min(1.0)) - centre((t - 1e-3).max(0.0))).normalize();
        let n = tan.cross(Vec3::Z).normalize();
        let b = tan.cross(n);
        for j in 0..segs {
            let th = j as f32 / segs as f32 * std::f32::consts::TAU;
            vertices.push(centre(t) + (n * th.cos() + b * th.sin()) * rho);
        }
    }
    let mut triangles = Vec::new();
    for k in 0..rings as u32 - 1 {
        for j in 0..segs as u32 {
            let a = k * segs as u32 + j;
            let b = k * segs as u32 + (j + 1) % segs as u32;
            triangles.push([a, b, b + segs as u32]);
            triangles.push([a, b + segs as u32, a + segs as u32]);
        }
    }
    let (s, e) = (vertices.len() as u32, vertices.len() as u32 + 1);
    vertices.push(centre(0.0));
    vertices.push(centre(1.0));
    let last = (rings as u32 - 1) * segs as u32;
    for j in 0..segs as u32 {
        let jn = (j + 1) % segs as u32;
        triangles.push([s, jn, j]);
        triangles.push([e, last + j, last + jn]);
    }
    let mut mesh = TriMesh {
        vertices,
        triangles,
    };
    let n = mesh.vertex_normals();
    if n[0].dot(mesh.vertices[0] - centre(0.0)) < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    mesh
}

fn setup() -> (TriMesh, Basis) {
    let mesh = template();
    let t = SamplingTemplate {
        mesh: &mesh,
        part_labels: None,
        part_names: None,
    };
    let cfg = NodeSamplingConfig {
        rule: deformstream::deform::RejectionRule::None,
        ..NodeSamplingConfig::default()
    };
    let nodes = sample_nodes(&t, &cfg).expect("benchmark template must be coverable");
    let basis = Basis::build(
        &mesh.vertices,
        &nodes.nodes,
        nodes.radius,
        DEFAULT_MAX_CONDITION,
    )
    .expect("basis");
    let s = basis.stats();
    eprintln!(
        "bench template: N = {}, K = {}, r = {} m, supports/vertex min {} median {} max {} (mean {:.1}), nnz {}",
        s.vertices,
        s.nodes,
        s.radius,
        s.support_min,
        s.support_median,
        s.support_max,
        s.support_mean,
        basis.phi.nnz()
    );
    (mesh, basis)
}

fn smooth_u(basis: &Basis) -> Vec<Vec3> {
    basis
        .nodes
        .iter()
        .map(|q| Vec3::new((3.0 * q.y).sin(), (2.0 * q.x).cos(), (q.z + q.y).sin()) * 0.02)
        .collect()
}

fn benches(c: &mut Criterion) {
    let (mesh, basis) = setup();
    let u = smooth_u(&basis);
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
    cache.store(&basis, DEFAULT_MAX_CONDITION).unwrap();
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
