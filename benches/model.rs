//! Latent prior speed (issue 5): the encoder on a 2,000-point cloud (≤ 5 ms) and the decoder
//! forward + backward to z (≤ 1 ms), with the committed model's sizes; also the decoder's
//! Jacobian (Gauss-Newton linearisation) and candle's decoder at batch 1 for comparison.

use candle_core::{Device, Tensor, Var};
use criterion::{criterion_group, criterion_main, Criterion};
use deformstream::model::{DecoderWork, Prior};
use glam::Vec3;
use std::hint::black_box;

fn cloud(n: usize) -> Vec<Vec3> {
    // A body-sized cloud: points on a 0.35 × 1.7 × 0.25 m ellipsoid standing on the floor.
    (0..n)
        .map(|i| {
            let t = i as f32 * 2.399_963;
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).sqrt();
            Vec3::new(0.35 * r * t.cos(), 0.85 * (y + 1.0), 0.25 * r * t.sin())
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let prior = Prior::load_default().expect("committed model");
    let pts = cloud(2000);
    c.bench_function("encoder_2000_points", |b| {
        b.iter(|| black_box(prior.encoder.encode(black_box(&pts)).unwrap()))
    });
    let z = prior.encoder.encode(&pts).unwrap();
    let dec = &prior.decoder;
    let mut ws = DecoderWork::new(dec);
    let grad_u: Vec<Vec3> = (0..dec.n_nodes())
        .map(|i| Vec3::splat((i % 7) as f32 * 0.01))
        .collect();
    let mut grad_z = vec![0.0; dec.latent_dim()];
    c.bench_function("decoder_forward_backward", |b| {
        b.iter(|| {
            dec.forward(black_box(&z), &mut ws);
            dec.backward(&mut ws, black_box(&grad_u), &mut grad_z);
            black_box(grad_z[0])
        })
    });
    let mut jac = vec![0.0; 3 * dec.n_nodes() * dec.latent_dim()];
    c.bench_function("decoder_jacobian", |b| {
        b.iter(|| {
            dec.forward(black_box(&z), &mut ws);
            dec.jacobian(&mut ws, &mut jac);
            black_box(jac[0])
        })
    });
    let dev = Device::Cpu;
    let net = prior.net();
    let zt = Tensor::from_slice(&z, (1, z.len()), &dev).unwrap();
    let gu: Vec<f32> = grad_u.iter().flat_map(|v| v.to_array()).collect();
    let gt = Tensor::from_vec(gu, (1, dec.n_nodes(), 3), &dev).unwrap();
    c.bench_function("candle_decoder_forward_backward", |b| {
        b.iter(|| {
            let zv = Var::from_tensor(&zt).unwrap();
            let u = net.decode(zv.as_tensor()).unwrap();
            let l = (u * &gt).unwrap().sum_all().unwrap();
            black_box(l.backward().unwrap().get(&zv).is_some())
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
