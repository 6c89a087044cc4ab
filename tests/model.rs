//! The latent prior (issue 5): shapes, gradients, the hand-written decoder against candle,
//! save/load, a short training run, and refusal of models made for another basis.

mod common;

use candle_core::{Device, Tensor, Var};
use deformstream::body::{motion, BodyModel};
use deformstream::deform::{default_basis, shipped::shipped_nodes, ShippedBasis};
use deformstream::model::data::{Canonical, Example, TargetFitter};
use deformstream::model::train::{train, TrainConfig, TrainEvent, TrainJob, TrainingRecord};
use deformstream::model::{BasisRef, DecoderWork, ModelError, ModelSizes, Net, Prior};
use deformstream::synth::shapes::{write_training_set, PoseSource, TrainingSpec};
use deformstream::synth::training::read_training_set;
use glam::Vec3;
use std::sync::OnceLock;

fn shipped() -> &'static ShippedBasis {
    static B: OnceLock<ShippedBasis> = OnceLock::new();
    B.get_or_init(|| default_basis(None).expect("shipped basis"))
}

fn tiny_sizes() -> ModelSizes {
    ModelSizes {
        fourier_frequencies: 3,
        fourier_min_period_m: 0.2,
        encoder_widths: vec![8, 16],
        latent: 6,
        decoder_widths: vec![12, 10],
        nodes: 5,
        output_scale: 0.5,
        encoder_points: 64,
    }
}

fn lcg_values(n: usize, seed: u32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(12345);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        })
        .collect()
}

#[test]
fn forward_shapes() {
    let dev = Device::Cpu;
    let s = tiny_sizes();
    let net = Net::new(&s, 1, &dev).unwrap();
    let f = Tensor::from_vec(
        lcg_values(2 * 40 * s.feature_width(), 3),
        (2, 40, s.feature_width()),
        &dev,
    )
    .unwrap();
    let z = net.encode(&f).unwrap();
    assert_eq!(z.dims(), &[2, s.latent]);
    let u = net.decode(&z).unwrap();
    assert_eq!(u.dims(), &[2, s.nodes, 3]);
}

#[test]
fn kernel_matches_candle_forward_backward_and_jacobian() {
    let dev = Device::Cpu;
    let s = tiny_sizes();
    let net = Net::new(&s, 7, &dev).unwrap();
    let dec = net.decoder_kernel().unwrap();
    let z: Vec<f32> = lcg_values(s.latent, 11);
    let mut ws = DecoderWork::new(&dec);
    dec.forward(&z, &mut ws);
    let zv = Var::from_tensor(&Tensor::from_slice(&z, (1, s.latent), &dev).unwrap()).unwrap();
    let u = net.decode(zv.as_tensor()).unwrap();
    let uc: Vec<f32> = u.flatten_all().unwrap().to_vec1().unwrap();
    for (a, b) in ws.u().iter().flat_map(|v| v.to_array()).zip(&uc) {
        assert!((a - b).abs() < 1e-5, "forward {a} vs candle {b}");
    }
    // Backward: a fixed linear functional of U.
    let r = lcg_values(3 * s.nodes, 5);
    let rt = Tensor::from_slice(&r, (1, s.nodes, 3), &dev).unwrap();
    let loss = (u * rt).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let gz: Vec<f32> = grads
        .get(&zv)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let gu: Vec<Vec3> = r.chunks(3).map(|c| Vec3::new(c[0], c[1], c[2])).collect();
    let mut mine = vec![0.0; s.latent];
    dec.backward(&mut ws, &gu, &mut mine);
    for (a, b) in mine.iter().zip(&gz) {
        assert!(
            (a - b).abs() < 1e-5 * (1.0 + b.abs()),
            "backward {a} vs candle {b}"
        );
    }
    // Jacobian: Jᵀ r equals the backward.
    let mut jac = vec![0.0; 3 * s.nodes * s.latent];
    dec.jacobian(&mut ws, &mut jac);
    for d in 0..s.latent {
        let jr: f32 = (0..3 * s.nodes)
            .map(|row| jac[row * s.latent + d] * r[row])
            .sum();
        assert!(
            (jr - mine[d]).abs() < 1e-5 * (1.0 + jr.abs()),
            "Jᵀr {jr} vs backward {}",
            mine[d]
        );
    }
}

#[test]
fn gradients_reach_z_and_weights_by_finite_differences() {
    let dev = Device::Cpu;
    let s = tiny_sizes();
    let net = Net::new(&s, 3, &dev).unwrap();
    let f = Tensor::from_vec(
        lcg_values(30 * s.feature_width(), 9),
        (1, 30, s.feature_width()),
        &dev,
    )
    .unwrap();
    let r = Tensor::from_vec(lcg_values(3 * s.nodes, 4), (1, s.nodes, 3), &dev).unwrap();
    let loss_of = |net: &Net| -> Tensor {
        let u = net.decode(&net.encode(&f).unwrap()).unwrap();
        (u * &r).unwrap().sqr().unwrap().sum_all().unwrap()
    };
    let loss = loss_of(&net);
    let grads = loss.backward().unwrap();
    let mut checked = 0;
    for (name, var) in net.named_vars() {
        let g: Vec<f32> = grads
            .get(var)
            .unwrap_or_else(|| panic!("no gradient reaches {name}"))
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let base: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        // Largest-gradient entry of each parameter, central differences in f64-ish steps.
        let (i, gi) = g
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
            .unwrap();
        if gi.abs() < 1e-4 {
            continue;
        }
        let eps = 1e-3f32;
        let eval = |delta: f32| -> f32 {
            let mut w = base.clone();
            w[i] += delta;
            var.set(&Tensor::from_vec(w, var.dims(), &dev).unwrap())
                .unwrap();
            let l = loss_of(&net).to_scalar::<f32>().unwrap();
            var.set(&Tensor::from_vec(base.clone(), var.dims(), &dev).unwrap())
                .unwrap();
            l
        };
        let fd = (eval(eps) - eval(-eps)) / (2.0 * eps);
        assert!(
            (fd - gi).abs() <= 2e-2 * gi.abs().max(1e-2),
            "{name}[{i}]: analytic {gi}, finite difference {fd}"
        );
        checked += 1;
    }
    assert!(
        checked >= 6,
        "only {checked} parameters had a usable gradient"
    );
    // And to z, through the kernel.
    let dec = net.decoder_kernel().unwrap();
    let z = lcg_values(s.latent, 21);
    let mut ws = DecoderWork::new(&dec);
    let w: Vec<Vec3> = (0..s.nodes)
        .map(|i| Vec3::new(1.0, -0.5, 0.25) * (i as f32 + 1.0))
        .collect();
    let e = |z: &[f32], ws: &mut DecoderWork| -> f32 {
        dec.forward(z, ws);
        ws.u().iter().zip(&w).map(|(u, w)| u.dot(*w)).sum()
    };
    e(&z, &mut ws);
    let mut gz = vec![0.0; s.latent];
    dec.backward(&mut ws, &w, &mut gz);
    for d in 0..s.latent {
        let (mut zp, mut zm) = (z.clone(), z.clone());
        zp[d] += 1e-3;
        zm[d] -= 1e-3;
        let fd = (e(&zp, &mut ws) - e(&zm, &mut ws)) / 2e-3;
        assert!(
            (fd - gz[d]).abs() < 1e-2 * (1.0 + fd.abs()),
            "dE/dz[{d}]: {} vs {fd}",
            gz[d]
        );
    }
}

#[test]
fn save_then_load_gives_identical_outputs() {
    let prior = Prior::untrained(5).unwrap();
    let dir = tempfile::tempdir().unwrap();
    prior.save(dir.path()).unwrap();
    let back = Prior::load(dir.path()).unwrap();
    assert_eq!(back.meta, prior.meta);
    let pts: Vec<Vec3> = lcg_values(3 * 700, 2)
        .chunks(3)
        .map(|c| Vec3::new(c[0], c[1] + 1.0, c[2]))
        .collect();
    let za = prior.encoder.encode(&pts).unwrap();
    let zb = back.encoder.encode(&pts).unwrap();
    assert_eq!(za, zb);
    // The encoder kernel computes what candle computes.
    let zc = prior.encoder.encode_candle(&pts).unwrap();
    for (a, c) in za.iter().zip(&zc) {
        assert!(
            (a - c).abs() < 1e-4 * (1.0 + c.abs()),
            "kernel {a} vs candle {c}"
        );
    }
    let (mut wa, mut wb) = (
        DecoderWork::new(&prior.decoder),
        DecoderWork::new(&back.decoder),
    );
    prior.decoder.forward(&za, &mut wa);
    back.decoder.forward(&zb, &mut wb);
    assert_eq!(wa.u(), wb.u());
    assert!(matches!(
        prior.encoder.encode(&[]),
        Err(ModelError::Input(_))
    ));
}

#[test]
fn committed_model_fits_the_shipped_basis_and_others_are_refused() {
    let b = shipped();
    let prior = Prior::load_default().expect("the committed model loads");
    assert_eq!(prior.n_nodes(), b.nodes.nodes.len());
    prior
        .check_basis(&b.template.mesh, &b.nodes)
        .expect("made for the shipped basis");
    // Another node set: one node moved.
    let mut nodes = shipped_nodes().unwrap();
    nodes.nodes[0].x += 0.01;
    let err = prior.check_basis(&b.template.mesh, &nodes).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, ModelError::Mismatch { .. })
            && msg.contains("node set")
            && msg.contains("deformstream train"),
        "{msg}"
    );
    // Another template: one vertex moved.
    let mut mesh = b.template.mesh.clone();
    mesh.vertices[10].y += 0.01;
    let msg = prior.check_basis(&mesh, &b.nodes).unwrap_err().to_string();
    assert!(msg.contains("template"), "{msg}");
    // A sidecar naming another basis is refused at check time, and a broken one at load.
    let dir = tempfile::tempdir().unwrap();
    let mut other = prior.clone();
    other.meta.basis = BasisRef::of(&mesh, &b.nodes);
    other.save(dir.path()).unwrap();
    let loaded = Prior::load(dir.path()).unwrap();
    assert!(loaded.check_basis(&b.template.mesh, &b.nodes).is_err());
    std::fs::write(
        dir.path().join("model.json"),
        "{\"format\": \"something else\"}",
    )
    .unwrap();
    let msg = Prior::load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("model.json"), "{msg}");
}

#[test]
fn targets_reproduce_rigid_motions_of_the_template() {
    let b = shipped();
    let basis = &b.basis;
    let fitter = TargetFitter::new(basis).unwrap();
    // A posed body: rest turned by 30° and moved.
    let frame = Canonical {
        rotation: glam::Quat::from_rotation_y(0.5),
        origin: Vec3::new(0.3, 0.02, -0.4),
    };
    let r = frame.rotation();
    let posed: Vec<Vec3> = basis.rest.iter().map(|p| r * *p + frame.origin).collect();
    let u = fitter.fit(basis, &posed);
    let v = basis.deform(&u).unwrap();
    let worst = v
        .iter()
        .zip(&posed)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "affine field reproduced to {worst} m");
    // Its target in the canonical frame of that motion is the rest shape.
    let mut uc = Vec::new();
    frame.transform_u(&u, &basis.nodes, &mut uc);
    let vc = basis.deform(&uc).unwrap();
    let worst = vc
        .iter()
        .zip(&basis.rest)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "canonical target off by {worst} m");
}

fn tiny_training_set() -> &'static Vec<Example> {
    static E: OnceLock<Vec<Example>> = OnceLock::new();
    E.get_or_init(|| {
        let b = shipped();
        let model = BodyModel::load_default().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut spec = TrainingSpec::new(24, 77);
        spec.full_points = 600;
        spec.scan_points = 600;
        let sources = vec![PoseSource {
            name: "arms".into(),
            motion: motion::builtin("arms").unwrap(),
        }];
        write_training_set(dir.path(), &spec, &model, &sources, &|| {}).unwrap();
        let (_, samples) = read_training_set(dir.path()).unwrap();
        let fitter = TargetFitter::new(&b.basis).unwrap();
        samples
            .into_iter()
            .filter_map(|s| Example::from_sample(s, &b.basis, &fitter))
            .collect()
    })
}

fn tiny_config(chamfer: bool) -> TrainConfig {
    let mut cfg = TrainConfig::default_for(shipped().basis.n_nodes());
    cfg.sizes.encoder_widths = vec![16, 32];
    cfg.sizes.decoder_widths = vec![32];
    cfg.sizes.latent = 8;
    cfg.sizes.encoder_points = 128;
    cfg.points = 128;
    cfg.batch = 8;
    cfg.epochs = 12;
    cfg.lr = 3e-3;
    cfg.chamfer = chamfer;
    cfg
}

fn record(cfg: &TrainConfig) -> TrainingRecord {
    TrainingRecord {
        command: "test".into(),
        data: "tmp".into(),
        data_seed: 77,
        train_samples: 0,
        val_samples: 0,
        config: cfg.clone(),
        epochs_done: 0,
        steps: 0,
        elapsed_s: 0.0,
        parameters: 0,
    }
}

#[test]
fn unsupervised_chamfer_training_lowers_its_loss() {
    let b = shipped();
    let examples = tiny_training_set();
    let mut cfg = tiny_config(true);
    cfg.epochs = 8;
    let out = tempfile::tempdir().unwrap();
    let mut totals = Vec::new();
    train(
        TrainJob {
            record: record(&cfg),
            config: cfg,
            train: &examples[..20],
            val: &[],
            basis: &b.basis,
            basis_ref: BasisRef::of(&b.template.mesh, &b.nodes),
            out: out.path(),
            resume: false,
        },
        &mut |ev| {
            if let TrainEvent::Step { losses, .. } = ev {
                totals.push(losses.total);
            }
        },
    )
    .unwrap();
    let first: f64 = totals[..3].iter().sum::<f64>() / 3.0;
    let last: f64 = totals[totals.len() - 3..].iter().sum::<f64>() / 3.0;
    assert!(
        last < 0.8 * first,
        "Chamfer loss {first:.1} → {last:.1} did not fall"
    );
}

#[test]
fn a_few_dozen_training_steps_lower_the_loss() {
    let b = shipped();
    let examples = tiny_training_set();
    assert_eq!(examples.len(), 24);
    let cfg = tiny_config(false);
    let out = tempfile::tempdir().unwrap();
    let mut step_losses = Vec::new();
    let meta = train(
        TrainJob {
            config: cfg.clone(),
            train: &examples[..20],
            val: &examples[20..],
            basis: &b.basis,
            basis_ref: BasisRef::of(&b.template.mesh, &b.nodes),
            out: out.path(),
            resume: false,
            record: record(&cfg),
        },
        &mut |ev| {
            if let TrainEvent::Step { losses, .. } = ev {
                step_losses.push(losses.corr);
            }
        },
    )
    .unwrap();
    assert_eq!(step_losses.len(), 36);
    let first: f64 = step_losses[..3].iter().sum::<f64>() / 3.0;
    let last: f64 = step_losses[33..].iter().sum::<f64>() / 3.0;
    assert!(
        last < 0.8 * first,
        "correspondence loss {first:.1} → {last:.1} cm² did not fall"
    );
    let m = meta.metrics.unwrap();
    assert!(m.val_full_mean_cm.is_finite() && m.val_partial_mean_cm.is_finite());
    // The written model loads and resumes.
    let back = Prior::load(out.path()).unwrap();
    assert_eq!(back.meta.sizes.latent, 8);
    assert!(out.path().join("checkpoint/state.json").is_file());
    // Resuming for two more epochs continues the step count and the history.
    let mut more = tiny_config(false);
    more.epochs = 14;
    let mut resumed_steps = 0;
    let meta2 = train(
        TrainJob {
            record: record(&more),
            config: more,
            train: &examples[..20],
            val: &examples[20..],
            basis: &b.basis,
            basis_ref: BasisRef::of(&b.template.mesh, &b.nodes),
            out: out.path(),
            resume: true,
        },
        &mut |ev| {
            if let TrainEvent::Step { .. } = ev {
                resumed_steps += 1;
            }
        },
    )
    .unwrap();
    assert_eq!(resumed_steps, 6, "only the two new epochs run");
    let rec = meta2.training.unwrap();
    assert_eq!((rec.epochs_done, rec.steps), (14, 42));
    let history: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("history.json")).unwrap())
            .unwrap();
    assert_eq!(history.len(), 14);
    // Another seed cannot resume this checkpoint.
    let mut other = tiny_config(false);
    other.seed = 9;
    let err = train(
        TrainJob {
            record: record(&other),
            config: other,
            train: &examples[..20],
            val: &[],
            basis: &b.basis,
            basis_ref: BasisRef::of(&b.template.mesh, &b.nodes),
            out: out.path(),
            resume: true,
        },
        &mut |_| {},
    )
    .unwrap_err();
    assert!(matches!(err, ModelError::Mismatch { .. }), "{err}");
}

#[test]
fn model_eval_reports_the_held_out_error_by_standing_height() {
    // `model eval` on a small held-out set: every body lands in one height band, and each
    // band's errors are real numbers (the shipped model on held-out poses: centimetres).
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("eval.json");
    let out = common::succeed(&[
        "model",
        "eval",
        "--count",
        "12",
        "--steps",
        "2",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("partial inputs by standing height"),
        "{stdout}"
    );
    let r = common::read_json(&json);
    let bands = r["by_height"].as_array().unwrap();
    let bodies: u64 = bands.iter().map(|b| b["examples"].as_u64().unwrap()).sum();
    assert_eq!(bodies, 12, "{r}");
    assert!(
        bands.len() >= 2,
        "the random shapes span more than one band: {r}"
    );
    for b in bands {
        let (lo, hi) = (b["from_m"].as_f64().unwrap(), b["to_m"].as_f64().unwrap());
        assert!(lo < hi, "{b}");
        for key in ["mean_cm", "refined_mean_cm"] {
            let cm = b[key].as_f64().unwrap();
            assert!(cm > 0.5 && cm < 50.0, "{key} {cm}: {b}");
        }
    }
}

#[test]
fn the_body_frame_stands_an_inverted_body_upright_and_the_floor_frame_does_not() {
    use deformstream::model::data::{canonical_frame, Augment, CanonicalFrame};
    use rand::SeedableRng;
    let b = shipped();
    let basis = &b.basis;
    let fitter = TargetFitter::new(basis).unwrap();
    assert!(
        fitter.trunk.len() > 200,
        "trunk of {} vertices",
        fitter.trunk.len()
    );
    // The rest body turned upside down (a handstand's trunk) and moved.
    let turn = glam::Quat::from_rotation_z(std::f32::consts::PI) * glam::Quat::from_rotation_y(0.7);
    let shift = Vec3::new(0.4, 1.7, -2.0);
    let posed: Vec<Vec3> = basis.rest.iter().map(|p| turn * *p + shift).collect();
    let ex = Example {
        index: 0,
        source: "test".into(),
        shape: String::new(),
        partial: posed.clone(),
        full: posed.clone(),
        vertices: posed.clone(),
        target_u: fitter.fit(basis, &posed),
        heading: deformstream::model::data::body_heading(&basis.rest, &posed),
        trunk: deformstream::model::data::trunk_pose(&basis.rest, &fitter.trunk, &posed),
    };
    let still = Augment {
        heading_jitter: 0.0,
        shift_xz: 0.0,
        shift_y: 0.0,
        partial_fraction: 1.0,
        tilt_jitter: 0.0,
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let canonical_target = |frame: CanonicalFrame, rng: &mut rand::rngs::StdRng| {
        let c = canonical_frame(&posed, 0.0, false, &ex, frame, &still, rng);
        let mut u = Vec::new();
        c.transform_u(&ex.target_u, &basis.nodes, &mut u);
        basis.deform(&u).unwrap()
    };
    // Body frame: the canonical body is the rest body, moved only across the floor (its
    // centroid on the up axis).
    let v = canonical_target(CanonicalFrame::Body, &mut rng);
    let n = v.len() as f32;
    let d = (v.iter().sum::<Vec3>() - basis.rest.iter().sum::<Vec3>()) / n;
    assert!(d.y.abs() < 1e-3, "vertical offset {d}");
    let worst = v
        .iter()
        .zip(&basis.rest)
        .map(|(a, r)| a.distance(*r + d))
        .fold(0.0f32, f32::max);
    assert!(
        worst < 2e-3,
        "body-frame target off the rest body by {worst} m"
    );
    // Floor frame: still upside down (head below the feet).
    let v = canonical_target(CanonicalFrame::Floor, &mut rng);
    let top = basis.rest.iter().map(|p| p.y).fold(f32::MIN, f32::max);
    let head = basis.rest.iter().position(|p| p.y == top).unwrap();
    let foot = (0..v.len())
        .min_by(|&a, &c| basis.rest[a].y.total_cmp(&basis.rest[c].y))
        .unwrap();
    assert!(
        v[head].y < v[foot].y,
        "the floor frame turned the body over"
    );
}

#[test]
fn the_fast_motion_model_loads_by_name_with_its_axis_network_and_a_broken_one_is_named() {
    use deformstream::model::data::CanonicalFrame;
    let b = shipped();
    let embedded = Prior::load_named("fast-motion").expect("the embedded fast-motion model");
    assert_eq!(embedded.meta.frame(), CanonicalFrame::Body);
    embedded
        .check_basis(&b.template.mesh, &b.nodes)
        .expect("made for the shipped basis");
    assert!(embedded.axis.is_some(), "with its trunk-axis network");
    let default = Prior::load_named("default").unwrap();
    assert_eq!(default.meta.frame(), CanonicalFrame::Floor);
    assert!(default.axis.is_none());
    // The repository folder is the same model.
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/fast-motion");
    let folder = Prior::load_named(repo.to_str().unwrap()).unwrap();
    assert!(folder.axis.is_some() && folder.meta.frame() == CanonicalFrame::Body);

    // The network tells a body's up axis from its shape, whichever way up it is: the rest
    // template's whole surface (the floor's up as +Y, the centroid at the origin) upright,
    // on its side and upside down.
    let net = embedded.axis.as_ref().unwrap();
    let rest = &b.basis.rest;
    let c = rest.iter().sum::<Vec3>() / rest.len() as f32;
    for (name, turn) in [
        ("upright", glam::Quat::from_rotation_y(0.8)),
        (
            "on its side",
            glam::Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
        ),
        (
            "upside down",
            glam::Quat::from_rotation_x(std::f32::consts::PI),
        ),
    ] {
        let pts: Vec<Vec3> = rest.iter().map(|p| turn * (*p - c)).collect();
        let (axis, _) = net.predict(&pts).expect("a prediction");
        let truth = turn * Vec3::Y;
        let deg = axis.dot(truth).clamp(-1.0, 1.0).acos().to_degrees();
        println!("{name}: predicted axis {deg:.1}° from the truth");
        assert!(deg < 30.0, "{name}: predicted axis {deg:.1}° off");
    }

    // A broken network beside a model is an error naming the file; a missing folder too.
    let dir = tempfile::tempdir().unwrap();
    default.save(dir.path()).unwrap();
    std::fs::write(dir.path().join("axis.safetensors"), b"not weights").unwrap();
    let msg = Prior::load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("axis.safetensors"), "{msg}");
    let missing = dir.path().join("no-such-model");
    let msg = Prior::load_named(missing.to_str().unwrap())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("no-such-model"), "{msg}");
}

#[test]
fn the_axis_network_trains_saves_and_loads_the_same() {
    use deformstream::model::axis::{make_input, train as train_axis, AxisNet, Kind, AXIS_FILE};
    use rand::SeedableRng;
    let examples = tiny_training_set();
    let out = tempfile::tempdir().unwrap();
    // The mean axis error (degrees) over the examples' single-view scans, upright.
    let error = |net: &AxisNet| {
        let mut sum = 0.0;
        for ex in examples {
            let mut rng = rand::rngs::StdRng::seed_from_u64(ex.index as u64);
            let mut pts = Vec::new();
            let (truth, _) = make_input(ex, Kind::Partial, false, &mut rng, &mut pts);
            let (a, _) = net.predict(&pts).expect("a prediction");
            sum += a
                .dot(truth.normalize())
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
        }
        sum / examples.len() as f32
    };
    let untrained = AxisNet::new(5, &Device::Cpu).unwrap();
    let net = train_axis(examples, &examples[..4], 8, 8, 3e-3, 5, out.path()).unwrap();
    let (before, after) = (error(&untrained), error(&net));
    println!(
        "axis error on the training scans: {before:.1}° untrained, {after:.1}° after 8 epochs"
    );
    assert!(after < 0.5 * before, "{before:.1}° → {after:.1}°");
    let back = AxisNet::load(&out.path().join(AXIS_FILE)).unwrap();
    assert_eq!(error(&back), after, "the saved network is the trained one");
}
