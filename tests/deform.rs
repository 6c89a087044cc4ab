//! End-to-end tests of the deformation basis (docs/design.md §3): node sampling on procedural limbs
//! and on the shipped template, MLS invariants, regularisers, sparse-to-dense, cache, errors.

use deformstream::deform::{
    self, densify, sample_nodes, Basis, BasisCache, DeformError, DensifyConfig, Keypoint,
    NodeSamplingConfig, NodeSet, RejectionRule, SamplingTemplate, DEFAULT_MAX_CONDITION,
};
use deformstream::TriMesh;
use glam::{Mat3, Quat, Vec3};

/// A closed tube of radius `rho` around the curve `centre(t)`, t ∈ [0, 1], with `rings` rings
/// of `segs` vertices and a fan cap at each end, CCW outward. Labels: thirds of t.
fn tube(centre: impl Fn(f32) -> Vec3, rho: f32, rings: usize, segs: usize) -> (TriMesh, Vec<u16>) {
    let mut vertices = Vec::new();
    let mut labels = Vec::new();
    let frame = |t: f32| {
        let h = 1e-3;
        let tan = (centre((t + h).min(1.0)) - centre((t - h).max(0.0))).normalize();
        let n = tan.cross(Vec3::Z).normalize();
        (tan, n, tan.cross(n))
    };
    for k in 0..rings {
        let t = k as f32 / (rings - 1) as f32;
        let (_, n, b) = frame(t);
        for j in 0..segs {
            let th = j as f32 / segs as f32 * std::f32::consts::TAU;
            vertices.push(centre(t) + (n * th.cos() + b * th.sin()) * rho);
            labels.push(((t * 3.0) as u16).min(2));
        }
    }
    let mut triangles = Vec::new();
    for k in 0..rings as u32 - 1 {
        for j in 0..segs as u32 {
            let a = k * segs as u32 + j;
            let b = k * segs as u32 + (j + 1) % segs as u32;
            let (c, d) = (a + segs as u32, b + segs as u32);
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    let start = vertices.len() as u32;
    vertices.push(centre(0.0) - frame(0.0).0 * (0.5 * rho));
    labels.push(0);
    vertices.push(centre(1.0) + frame(1.0).0 * (0.5 * rho));
    labels.push(2);
    let last = (rings as u32 - 1) * segs as u32;
    for j in 0..segs as u32 {
        let jn = (j + 1) % segs as u32;
        triangles.push([start, jn, j]);
        triangles.push([start + 1, last + j, last + jn]);
    }
    let mut mesh = TriMesh {
        vertices,
        triangles,
    };
    // Orient outward: normals must point away from the curve.
    let normals = mesh.vertex_normals();
    let outward: f32 = (0..rings * segs)
        .map(|i| {
            let t = (i / segs) as f32 / (rings - 1) as f32;
            normals[i].dot(mesh.vertices[i] - centre(t))
        })
        .sum();
    if outward < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    (mesh, labels)
}

/// A bent "limb": 1.2 m long, 8 cm radius, ~1.2k vertices.
fn limb() -> (TriMesh, Vec<u16>) {
    tube(
        |t| Vec3::new(0.25 * (t * std::f32::consts::PI).sin(), 1.2 * t, 0.05 * t),
        0.08,
        49,
        24,
    )
}

fn limb_basis() -> (TriMesh, Vec<u16>, NodeSet, Basis) {
    let (mesh, labels) = limb();
    let t = SamplingTemplate {
        mesh: &mesh,
        part_labels: Some(&labels),
        part_names: None,
    };
    let cfg = NodeSamplingConfig {
        target_nodes: 120,
        ..NodeSamplingConfig::default()
    };
    let nodes = sample_nodes(&t, &cfg).unwrap();
    let basis = Basis::build(
        &mesh.vertices,
        &nodes.nodes,
        nodes.radius,
        DEFAULT_MAX_CONDITION,
    )
    .unwrap();
    (mesh, labels, nodes, basis)
}

#[test]
fn sampled_nodes_cover_every_vertex_and_node() {
    let (mesh, _, nodes, basis) = limb_basis();
    assert!(nodes.nodes.len() >= 120 && nodes.nodes.len() <= 600);
    let s = basis.stats();
    assert!(s.support_min >= 4, "{s:?}");
    assert!(s.node_support_min >= 4, "{s:?}");
    assert!(s.worst_vertex_condition.0 as f64 <= DEFAULT_MAX_CONDITION);
    assert!(s.worst_node_condition.0 as f64 <= DEFAULT_MAX_CONDITION);
    // Nodes lie on or inside the limb (within 1 mm outside).
    for q in &nodes.nodes {
        let d = mesh
            .vertices
            .iter()
            .map(|v| (*v - *q).length())
            .fold(f32::INFINITY, f32::min);
        assert!(d < 0.2 + 1e-3);
    }
    // Deterministic.
    let (_, _, again, _) = limb_basis();
    assert_eq!(again.nodes, nodes.nodes);
}

#[test]
fn part_rule_keeps_supports_within_adjacent_parts() {
    let (mesh, labels, nodes, _) = limb_basis();
    let r = nodes.radius;
    for q in &nodes.nodes {
        let parts: std::collections::BTreeSet<u16> = mesh
            .vertices
            .iter()
            .zip(&labels)
            .filter(|(v, _)| (**v - *q).length() < r)
            .map(|(_, &l)| l)
            .collect();
        // Parts 0 and 2 are not adjacent: no node may reach both.
        assert!(
            !(parts.contains(&0) && parts.contains(&2)),
            "node {q} spans {parts:?}"
        );
    }
}

#[test]
fn partition_of_unity_and_linear_reproduction() {
    let (mesh, _, _, basis) = limb_basis();
    let nodes = &basis.nodes;
    // Exact (f64) shape functions at every vertex: to 1e-6.
    for v in &mesh.vertices {
        let s = basis.shape_at(*v).unwrap();
        let q = |j: u32| nodes[j as usize].as_dvec3();
        let sum: f64 = s.phi.iter().sum();
        let lin: glam::DVec3 = s.nodes.iter().zip(&s.phi).map(|(&j, &p)| q(j) * p).sum();
        let gsum: glam::DVec3 = s.grad_phi.iter().copied().sum();
        assert!((sum - 1.0).abs() < 1e-6);
        assert!((lin - v.as_dvec3()).length() < 1e-6);
        assert!(gsum.length() < 1e-6);
        for a in 0..3 {
            for b in 0..3 {
                let m: f64 = s
                    .nodes
                    .iter()
                    .zip(&s.grad_phi)
                    .map(|(&j, g)| q(j)[a] * g[b])
                    .sum();
                assert!(
                    (m - f64::from(a == b)).abs() < 1e-6,
                    "Σ q ∇Φᵀ [{a}][{b}] = {m}"
                );
            }
        }
    }
    // The stored f32 matrices keep the identities to f32 rounding.
    for i in 0..basis.n_vertices() {
        let (cols, phi) = basis.phi.row(i);
        let (_, grads) = basis.grad_phi_vertices.row(i);
        let sum: f32 = phi.iter().sum();
        let lin: Vec3 = cols
            .iter()
            .zip(phi)
            .map(|(&j, &p)| nodes[j as usize] * p)
            .sum();
        let gsum: Vec3 = grads.iter().copied().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        assert!((lin - mesh.vertices[i]).length() < 1e-5);
        assert!(gsum.length() < 1e-3);
    }
    for i in 0..basis.n_nodes() {
        let (cols, grads) = basis.grad_phi_nodes.row(i);
        let mut m = Mat3::ZERO;
        for (&j, g) in cols.iter().zip(grads) {
            m += Mat3::from_cols(
                nodes[j as usize] * g.x,
                nodes[j as usize] * g.y,
                nodes[j as usize] * g.z,
            );
        }
        assert!(
            (m - Mat3::IDENTITY).abs_diff_eq(Mat3::ZERO, 1e-3),
            "node {i}: {m}"
        );
    }
}

#[test]
fn grad_phi_matches_central_differences_on_the_limb() {
    let (mesh, _, _, basis) = limb_basis();
    let h = 1e-5f64;
    for (k, v) in mesh.vertices.iter().enumerate().step_by(97) {
        // A point slightly off the surface, inside the support.
        let x = *v + Vec3::new(0.003, -0.002, 0.004) * (k % 3) as f32;
        let Ok(s) = basis.shape_at(x) else { continue };
        for d in 0..3 {
            let mut e = Vec3::ZERO;
            e[d] = h as f32;
            let xp = x.as_dvec3() + e.as_dvec3();
            let xm = x.as_dvec3() - e.as_dvec3();
            // shape_at takes f32 points: evaluate with the f64 offsets folded in by hand.
            let sp = basis.shape_at(xp.as_vec3()).unwrap();
            let sm = basis.shape_at(xm.as_vec3()).unwrap();
            let step = xp[d] as f32 as f64 - xm[d] as f32 as f64;
            for (t, &j) in s.nodes.iter().enumerate() {
                let f = |z: &deform::shape_functions::ShapeAt| {
                    z.nodes
                        .iter()
                        .position(|&n| n == j)
                        .map_or(0.0, |p| z.phi[p])
                };
                let fd = (f(&sp) - f(&sm)) / step;
                let an = s.grad_phi[t][d];
                assert!(
                    (fd - an).abs() < 1e-3 * (1.0 + an.abs()),
                    "vertex {k} node {j} axis {d}: fd {fd} vs {an}"
                );
            }
        }
    }
}

fn rigid_u(basis: &Basis, rot: Quat, t: Vec3) -> Vec<Vec3> {
    basis.nodes.iter().map(|q| rot * *q + t - *q).collect()
}

#[test]
fn rigid_motion_costs_nothing_and_moves_vertices_rigidly() {
    let (mesh, _, _, basis) = limb_basis();
    let rot = Quat::from_axis_angle(Vec3::new(0.3, 1.0, -0.2).normalize(), 0.7);
    let t = Vec3::new(0.1, -0.3, 0.25);
    let u = rigid_u(&basis, rot, t);
    let (ea, ga) = basis.arap(&u).unwrap();
    let (ev, gv) = basis.volume(&u).unwrap();
    assert!(ea < 1e-6 && ev < 1e-6, "arap {ea} vol {ev}");
    assert!(ga.iter().chain(&gv).all(|g| g.length() < 1e-3));
    let d = basis.deform(&u).unwrap();
    for (p, v) in d.iter().zip(&mesh.vertices) {
        assert!((*p - (rot * *v + t)).length() < 1e-5);
    }
    for j in basis.node_jacobians(&u).unwrap() {
        assert!(j.abs_diff_eq(Mat3::from_quat(rot), 1e-4));
    }
}

#[test]
fn uniform_scale_gives_the_expected_energies() {
    let (_, _, _, basis) = limb_basis();
    let k = basis.n_nodes() as f32;
    for s in [0.9f32, 1.05, 1.2] {
        let u: Vec<Vec3> = basis.nodes.iter().map(|q| *q * (s - 1.0)).collect();
        let (ev, _) = basis.volume(&u).unwrap();
        let (ea, _) = basis.arap(&u).unwrap();
        let want_v = k * (s.powi(3) - 1.0).powi(2);
        let want_a = k * 3.0 * (s * s - 1.0).powi(2);
        assert!(
            (ev - want_v).abs() < 1e-3 * want_v,
            "scale {s}: vol {ev} vs {want_v}"
        );
        assert!(
            (ea - want_a).abs() < 1e-3 * want_a,
            "scale {s}: arap {ea} vs {want_a}"
        );
    }
}

/// A smooth nonrigid field with a few cm of amplitude.
fn wobble(basis: &Basis, amp: f32) -> Vec<Vec3> {
    basis
        .nodes
        .iter()
        .map(|q| {
            Vec3::new(
                (3.0 * q.y).sin() + 0.5 * (5.0 * q.x).cos(),
                (2.0 * q.x + q.z).cos(),
                (4.0 * q.y + 2.0 * q.x).sin(),
            ) * amp
        })
        .collect()
}

#[test]
fn regulariser_gradients_match_finite_differences() {
    let (_, _, _, basis) = limb_basis();
    let u = wobble(&basis, 0.03);
    let dir = wobble(&basis, 1.0)
        .iter()
        .enumerate()
        .map(|(i, v)| Vec3::new(v.z, -v.x, v.y) * (1.0 + (i % 5) as f32 * 0.1))
        .collect::<Vec<_>>();
    type Reg = fn(&Basis, &[Vec3]) -> Result<(f32, Vec<Vec3>), DeformError>;
    for (name, f) in [
        ("arap", Basis::arap as Reg),
        ("volume", Basis::volume as Reg),
    ] {
        let (e0, g) = f(&basis, &u).unwrap();
        assert!(e0 > 1e-3, "{name} energy {e0} too small to test");
        let h = 1e-3f32;
        let shifted =
            |s: f32| -> Vec<Vec3> { u.iter().zip(&dir).map(|(a, d)| *a + *d * s).collect() };
        let fd = (f(&basis, &shifted(h)).unwrap().0 as f64
            - f(&basis, &shifted(-h)).unwrap().0 as f64)
            / (2.0 * h as f64);
        let an: f64 = g.iter().zip(&dir).map(|(a, b)| a.dot(*b) as f64).sum();
        assert!(
            (fd - an).abs() < 2e-3 * an.abs().max(1.0),
            "{name}: fd {fd} vs analytic {an}"
        );
    }
    // The one-pass accumulation equals the weighted sum of the two.
    let mut acc = vec![Vec3::ONE; basis.n_nodes()];
    let e = basis
        .regularisers_accumulate(&u, 0.5, 2.0, &mut acc)
        .unwrap();
    let (ea, ga) = basis.arap(&u).unwrap();
    let (ev, gv) = basis.volume(&u).unwrap();
    assert!((e.arap - ea).abs() < 1e-5 * ea && (e.volume - ev).abs() < 1e-5 * ev);
    for i in 0..acc.len() {
        assert!(
            (acc[i] - (Vec3::ONE + ga[i] * 0.5 + gv[i] * 2.0)).length()
                < 1e-3 * (1.0 + acc[i].length())
        );
    }
}

#[test]
fn phi_transpose_is_the_adjoint_of_phi() {
    let (_, _, _, basis) = limb_basis();
    let u = wobble(&basis, 1.0);
    let g: Vec<Vec3> = (0..basis.n_vertices())
        .map(|i| Vec3::new((i as f32 * 0.37).sin(), (i as f32 * 0.11).cos(), 0.3))
        .collect();
    let mut disp = vec![Vec3::ZERO; basis.n_vertices()];
    basis.displacement_into(&u, &mut disp).unwrap();
    let lhs: f64 = disp.iter().zip(&g).map(|(a, b)| a.dot(*b) as f64).sum();
    let back = basis.phi_transpose_mul(&g).unwrap();
    let rhs: f64 = u.iter().zip(&back).map(|(a, b)| a.dot(*b) as f64).sum();
    assert!(
        (lhs - rhs).abs() < 1e-4 * lhs.abs().max(1.0),
        "{lhs} vs {rhs}"
    );
}

#[test]
fn wrong_buffer_lengths_are_errors_not_panics() {
    let (_, _, _, basis) = limb_basis();
    let u = vec![Vec3::ZERO; basis.n_nodes() - 1];
    let mut out = vec![Vec3::ZERO; basis.n_vertices()];
    assert!(matches!(
        basis.deform_into(&u, &mut out),
        Err(DeformError::Dimension { .. })
    ));
    assert!(basis.arap(&u).is_err());
    assert!(basis.phi_transpose_mul(&out[1..]).is_err());
}

/// A smooth deformation with several cm of amplitude on a body: bend about z (0.05 rad/m),
/// twist about the vertical axis (0.08 rad/m), 1–2 % anisotropic scale and a small shift.
fn smooth_map(p: Vec3) -> Vec3 {
    let bend = Quat::from_rotation_z(0.05 * p.y);
    let twist = Quat::from_rotation_y(0.08 * p.y);
    let scaled = p * Vec3::new(1.02, 0.99, 1.02);
    twist * (bend * scaled) + Vec3::new(0.01, 0.02, -0.01)
}

fn check_densify(mesh: &TriMesh, basis: &Basis, n_keys: usize) -> f32 {
    let n = mesh.vertices.len();
    // Spread keypoints by farthest-point order over the vertices.
    let mut chosen = vec![0usize];
    let mut dmin: Vec<f32> = mesh
        .vertices
        .iter()
        .map(|v| (*v - mesh.vertices[0]).length())
        .collect();
    while chosen.len() < n_keys {
        let (i, _) = dmin
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        chosen.push(i);
        for (d, v) in dmin.iter_mut().zip(&mesh.vertices) {
            *d = d.min((*v - mesh.vertices[i]).length());
        }
    }
    let keys: Vec<Keypoint> = chosen
        .iter()
        .map(|&i| Keypoint {
            template: mesh.vertices[i],
            target: smooth_map(mesh.vertices[i]),
        })
        .collect();
    let res = densify(basis, &keys, &DensifyConfig::default()).unwrap();
    let errs: Vec<f32> = res
        .deformed
        .iter()
        .zip(&mesh.vertices)
        .map(|(d, v)| (*d - smooth_map(*v)).length())
        .collect();
    let mean = errs.iter().sum::<f32>() / n as f32;
    let max = errs.iter().copied().fold(0.0, f32::max);
    let moved = mesh
        .vertices
        .iter()
        .map(|v| (smooth_map(*v) - *v).length())
        .sum::<f32>()
        / n as f32;
    println!(
        "densify: {} keypoints, {} iterations, keypoint rms {:.2} mm, dense mean {:.2} mm, max {:.2} mm (mean motion {:.1} mm)",
        n_keys,
        res.iterations,
        res.keypoint_rms * 1e3,
        mean * 1e3,
        max * 1e3,
        moved * 1e3
    );
    assert!(moved > 0.02, "test deformation too small");
    mean
}

#[test]
fn densify_recovers_a_smooth_deformation_of_the_limb() {
    let (mesh, _, _, basis) = limb_basis();
    let mean = check_densify(&mesh, &basis, 30);
    assert!(mean < 0.01, "mean dense error {mean} m");
}

#[test]
fn two_close_rods_of_different_parts_cannot_be_covered() {
    // Two parallel 3 cm rods 5 cm apart, labelled as different (non-adjacent) parts: every
    // candidate near one rod reaches the other.
    let (a, _) = tube(|t| Vec3::new(0.0, t, 0.0), 0.03, 30, 12);
    let (b, _) = tube(|t| Vec3::new(0.11, t, 0.0), 0.03, 30, 12);
    let mut mesh = a.clone();
    let off = mesh.vertices.len() as u32;
    mesh.vertices.extend(&b.vertices);
    mesh.triangles
        .extend(b.triangles.iter().map(|t| t.map(|i| i + off)));
    let labels: Vec<u16> = (0..mesh.vertices.len())
        .map(|i| u16::from(i >= off as usize))
        .collect();
    let names = vec!["left_rod".to_string(), "right_rod".to_string()];
    let t = SamplingTemplate {
        mesh: &mesh,
        part_labels: Some(&labels),
        part_names: Some(&names),
    };
    let err = sample_nodes(&t, &NodeSamplingConfig::default()).unwrap_err();
    let msg = err.to_string();
    println!("{msg}");
    assert!(matches!(err, DeformError::Uncovered(_)));
    assert!(msg.contains("cannot be covered"), "{msg}");
    // With plain farthest-point sampling the same mesh is coverable.
    let cfg = NodeSamplingConfig {
        rule: RejectionRule::None,
        target_nodes: 60,
        ..NodeSamplingConfig::default()
    };
    sample_nodes(&t, &cfg).unwrap();
}

#[test]
fn collinear_template_is_reported_where_it_fails() {
    // A degenerate "mesh": points on a line (zero-area triangles, no normals): every node
    // candidate is collinear, so no moment matrix is invertible.
    let vertices: Vec<Vec3> = (0..40)
        .map(|i| Vec3::new(0.0, i as f32 * 0.02, 0.0))
        .collect();
    let triangles = (0..38u32).map(|i| [i, i + 1, i + 2]).collect();
    let mesh = TriMesh {
        vertices,
        triangles,
    };
    let t = SamplingTemplate {
        mesh: &mesh,
        part_labels: None,
        part_names: None,
    };
    let cfg = NodeSamplingConfig {
        rule: RejectionRule::None,
        target_nodes: 10,
        ..NodeSamplingConfig::default()
    };
    let msg = sample_nodes(&t, &cfg).unwrap_err().to_string();
    println!("{msg}");
    assert!(
        msg.contains("not supported by ≥ 4 non-coplanar nodes") && msg.contains("y 0.000..0.780"),
        "{msg}"
    );
    // Building a basis on the same line fails the same way.
    let err = Basis::build(
        &mesh.vertices,
        &mesh.vertices[..8],
        0.2,
        DEFAULT_MAX_CONDITION,
    )
    .unwrap_err();
    assert!(matches!(err, DeformError::Uncovered(_)));
}

#[test]
fn geodesic_rule_keeps_supports_off_a_nearby_limb() {
    // A hairpin: two legs 16 cm apart (< r) joined by a bend 0.8 m away along the surface.
    let (mesh, _) = tube(
        |t| {
            let s = t * (2.0 + std::f32::consts::PI * 0.08);
            if s < 1.0 {
                Vec3::new(-0.08, 1.0 - s, 0.0)
            } else if s < 1.0 + std::f32::consts::PI * 0.08 {
                let a = (s - 1.0) / 0.08;
                Vec3::new(-0.08 * a.cos(), -0.08 * a.sin(), 0.0)
            } else {
                Vec3::new(0.08, s - 1.0 - std::f32::consts::PI * 0.08, 0.0)
            }
        },
        0.035,
        120,
        16,
    );
    let t = SamplingTemplate {
        mesh: &mesh,
        part_labels: None,
        part_names: None,
    };
    let spans = |nodes: &NodeSet| {
        nodes
            .nodes
            .iter()
            .filter(|q| q.y > 0.35)
            .filter(|q| {
                let near = |sign: f32| {
                    mesh.vertices.iter().any(|v| {
                        v.y > 0.3 && v.x * sign > 0.0 && (*v - **q).length() < nodes.radius
                    })
                };
                near(1.0) && near(-1.0)
            })
            .count()
    };
    // A 7 cm thick tube seen by nodes along one leg only is inherently ill-conditioned
    // across it (~10³), so this test allows more than the body's default.
    let base = NodeSamplingConfig {
        target_nodes: 80,
        radius: 0.15,
        max_condition: 5e3,
        ..NodeSamplingConfig::default()
    };
    let geo = sample_nodes(
        &t,
        &NodeSamplingConfig {
            rule: RejectionRule::Geodesic,
            geodesic_fraction: 0.35,
            ..base.clone()
        },
    )
    .unwrap();
    let plain = sample_nodes(
        &t,
        &NodeSamplingConfig {
            rule: RejectionRule::None,
            ..base
        },
    )
    .unwrap();
    assert!(
        spans(&plain) > 0,
        "the uniform baseline should bridge the legs"
    );
    assert_eq!(spans(&geo), 0, "geodesic rule let a node bridge the legs");
    assert!(geo.report.rejected > 0);
}

#[test]
fn node_file_round_trips_and_refuses_another_template() {
    let (mesh, _, nodes, _) = limb_basis();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nodes.json");
    nodes.save(&p).unwrap();
    let back = NodeSet::load(&p).unwrap();
    assert_eq!(back, nodes);
    back.check_template(&mesh, &p).unwrap();
    let mut other = mesh.clone();
    other.vertices[0].x += 1e-4;
    let msg = back.check_template(&other, &p).unwrap_err().to_string();
    assert!(msg.contains("rebuild"), "{msg}");
    std::fs::write(&p, "{\"format\": 3}").unwrap();
    assert!(matches!(
        NodeSet::load(&p),
        Err(DeformError::BadFile { .. })
    ));
}

#[test]
fn cache_round_trips_and_survives_corruption() {
    let (mesh, _, nodes, basis) = limb_basis();
    let dir = tempfile::tempdir().unwrap();
    let cache = BasisCache::new(dir.path());
    let r = nodes.radius;
    assert!(cache
        .load(&mesh.vertices, &nodes.nodes, r, DEFAULT_MAX_CONDITION)
        .unwrap()
        .is_none());
    let path = cache.store(&basis, DEFAULT_MAX_CONDITION).unwrap();
    let back = cache
        .load(&mesh.vertices, &nodes.nodes, r, DEFAULT_MAX_CONDITION)
        .unwrap()
        .unwrap();
    assert_eq!(back.phi, basis.phi);
    assert_eq!(back.phi_transpose, basis.phi_transpose);
    assert_eq!(back.grad_phi_nodes, basis.grad_phi_nodes);
    assert_eq!(back.grad_phi_vertices, basis.grad_phi_vertices);
    // Flip one byte in the middle: the load reports it, load_or_build recomputes and rewrites.
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x55;
    std::fs::write(&path, &bytes).unwrap();
    assert!(matches!(
        cache.load(&mesh.vertices, &nodes.nodes, r, DEFAULT_MAX_CONDITION),
        Err(DeformError::BadFile { .. })
    ));
    let rebuilt = deform::load_or_build(
        &mesh.vertices,
        &nodes.nodes,
        r,
        DEFAULT_MAX_CONDITION,
        Some(&cache),
    )
    .unwrap();
    assert_eq!(rebuilt.phi, basis.phi);
    assert!(cache
        .load(&mesh.vertices, &nodes.nodes, r, DEFAULT_MAX_CONDITION)
        .unwrap()
        .is_some());
    // A truncated file too.
    std::fs::write(&path, &bytes[..100]).unwrap();
    assert!(cache
        .load(&mesh.vertices, &nodes.nodes, r, DEFAULT_MAX_CONDITION)
        .is_err());
    // A different radius is a different key.
    assert!(cache
        .load(&mesh.vertices, &nodes.nodes, r * 1.1, DEFAULT_MAX_CONDITION)
        .unwrap()
        .is_none());
}

// ---- The shipped basis on the body template ----

fn shipped() -> deform::ShippedBasis {
    deform::default_basis(None).expect("the committed nodes must match the shipped body template")
}

#[test]
fn shipped_basis_covers_the_body_template() {
    let s = shipped();
    let st = s.basis.stats();
    println!("{st:?}");
    assert_eq!(s.basis.n_vertices(), s.template.mesh.vertices.len());
    assert!(st.vertices >= 5000 && st.vertices <= 7000);
    assert!((280..=400).contains(&st.nodes), "K = {}", st.nodes);
    assert!(st.support_min >= 4 && st.node_support_min >= 4);
    assert!(st.worst_vertex_condition.0 as f64 <= s.nodes.config.max_condition);
    assert!(st.worst_node_condition.0 as f64 <= s.nodes.config.max_condition);
    // Linear reproduction on the real template, with the stored f32 Φ.
    for i in (0..st.vertices).step_by(7) {
        let (cols, phi) = s.basis.phi.row(i);
        let lin: Vec3 = cols
            .iter()
            .zip(phi)
            .map(|(&j, &p)| s.basis.nodes[j as usize] * p)
            .sum();
        assert!((lin - s.template.mesh.vertices[i]).length() < 1e-5);
    }
    // Part rule (2 hops on the body's part graph): no node reaches parts three or more hops
    // apart, such as a hand and the chest or a thigh, the head and the abdomen, a foot and
    // the pelvis, or the two shins.
    let names = &s.template.part_names;
    let r = s.nodes.radius;
    for q in &s.basis.nodes {
        let parts: std::collections::BTreeSet<&str> = s
            .template
            .mesh
            .vertices
            .iter()
            .zip(&s.template.part_labels)
            .filter(|(v, _)| (**v - *q).length() < r)
            .map(|(_, &l)| names[l as usize].as_str())
            .collect();
        for (a, b) in [
            ("left_hand", "chest"),
            ("right_hand", "chest"),
            ("left_hand", "left_thigh"),
            ("right_hand", "right_thigh"),
            ("head", "abdomen"),
            ("left_foot", "pelvis"),
            ("right_foot", "pelvis"),
            ("left_shin", "right_shin"),
        ] {
            assert!(
                !(parts.contains(a) && parts.contains(b)),
                "node {q} reaches {a} and {b}"
            );
        }
    }
}

#[test]
fn shipped_nodes_are_reproducible_from_the_template() {
    // `deformstream basis build` with the defaults must give exactly the committed file.
    let s = shipped();
    let st = SamplingTemplate {
        mesh: &s.template.mesh,
        part_labels: Some(&s.template.part_labels),
        part_names: Some(&s.template.part_names),
    };
    let again = sample_nodes(&st, &NodeSamplingConfig::default()).unwrap();
    assert_eq!(again.nodes, s.nodes.nodes);
    assert_eq!(again.template_hash, s.nodes.template_hash);
}

#[test]
fn densify_recovers_a_smooth_deformation_of_the_body() {
    let s = shipped();
    let mean = check_densify(&s.template.mesh, &s.basis, 30);
    assert!(mean < 0.01, "mean dense error {mean} m");
}

fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_deformstream"))
}

#[test]
fn cli_densify_deforms_the_body_onto_a_target_cloud() {
    let s = shipped();
    let dir = tempfile::tempdir().unwrap();
    let target: Vec<Vec3> = s
        .template
        .mesh
        .vertices
        .iter()
        .map(|v| smooth_map(*v))
        .collect();
    let cloud = deformstream::PointCloud {
        points: target.clone(),
        colors: None,
        organised: None,
    };
    let cloud_path = dir.path().join("target.ply");
    deformstream::io::ply::write_cloud(&cloud_path, &cloud).unwrap();
    // 30 keypoints spread over the body; half by index, half by explicit position.
    let n = target.len();
    let mut pairs = String::from("# template_vertex target\n");
    for k in 0..30 {
        let v = (k * 7919) % n;
        if k % 2 == 0 {
            pairs.push_str(&format!("{v} {v}\n"));
        } else {
            let p = target[v];
            pairs.push_str(&format!("{v}, {}, {}, {}\n", p.x, p.y, p.z));
        }
    }
    let pairs_path = dir.path().join("pairs.txt");
    std::fs::write(&pairs_path, pairs).unwrap();
    let out = dir.path().join("deformed.ply");
    let corr = dir.path().join("corr.txt");
    let o = bin()
        .args(["densify", "--target"])
        .arg(&cloud_path)
        .arg("--pairs")
        .arg(&pairs_path)
        .arg("--out")
        .arg(&out)
        .arg("--correspondence")
        .arg(&corr)
        .env("DEFORMSTREAM_CACHE_DIR", dir.path().join("cache"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success());
    let mesh = deformstream::io::ply::read_mesh(&out).unwrap();
    assert_eq!(mesh.triangles, s.template.mesh.triangles);
    let mean = mesh
        .vertices
        .iter()
        .zip(&target)
        .map(|(a, b)| (*a - *b).length())
        .sum::<f32>()
        / n as f32;
    assert!(mean < 0.01, "mean error {mean} m");
    let lines = std::fs::read_to_string(&corr)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .count();
    assert_eq!(lines, n);
}

#[test]
fn cli_densify_names_a_bad_pairs_line() {
    let dir = tempfile::tempdir().unwrap();
    let cloud_path = dir.path().join("target.ply");
    let pairs_path = dir.path().join("pairs.txt");
    // densify TARGET with `pairs`: (success, stderr).
    let densify = |target: &std::path::Path, pairs: &str| {
        std::fs::write(&pairs_path, pairs).unwrap();
        let o = bin()
            .args(["densify", "--target"])
            .arg(target)
            .arg("--pairs")
            .arg(&pairs_path)
            .arg("--out")
            .arg(dir.path().join("x.ply"))
            .env("DEFORMSTREAM_CACHE_DIR", dir.path().join("cache"))
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let write_cloud = |points: Vec<Vec3>| {
        let cloud = deformstream::PointCloud {
            points,
            colors: None,
            organised: None,
        };
        deformstream::io::ply::write_cloud(&cloud_path, &cloud).unwrap();
    };
    write_cloud(vec![Vec3::ZERO; 3]);
    let (ok, err) = densify(&cloud_path, "0 1\n5 nonsense\n");
    assert!(!ok && err.contains("pairs.txt:2"), "{err}");
    let (ok, err) = densify(&cloud_path, "0 7\n");
    assert!(
        !ok && err.contains("target point 7 does not exist"),
        "{err}"
    );
    // Points keep their index in the file: a NaN point 0 is not renumbered away, so a pair
    // naming it is an error rather than a pair with the file's point 1.
    write_cloud(vec![Vec3::NAN, Vec3::ZERO, Vec3::X]);
    let (ok, err) = densify(&cloud_path, "0 0\n");
    assert!(
        !ok && err.contains("target point 0 does not exist or is invalid (3 points)"),
        "{err}"
    );
    let (ok, err) = densify(&dir.path().join("target.pcd"), "0 0\n");
    assert!(!ok && err.contains("densify reads PLY"), "{err}");
}

#[test]
fn cli_basis_inspect_reports_the_shipped_basis() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("basis.rrd");
    let o = bin()
        .args(["basis", "inspect", "--rrd"])
        .arg(&rrd)
        .env("DEFORMSTREAM_CACHE_DIR", dir.path().join("cache"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success());
    let s = shipped();
    assert!(
        stdout.contains(&format!("K = {}", s.basis.n_nodes())),
        "{stdout}"
    );
    assert!(stdout.contains("r = 0.2 m"));
    let st = s.basis.stats();
    assert!(stdout.contains(&format!(
        "per vertex min {} / median {} / max {}",
        st.support_min, st.support_median, st.support_max
    )));
    assert!(std::fs::metadata(&rrd).unwrap().len() > 10_000);
    // A second run hits the cache the first one wrote.
    assert!(std::fs::read_dir(dir.path().join("cache")).unwrap().count() == 1);
}

#[test]
fn cli_basis_build_and_inspect_a_ply_template() {
    let (mesh, _) = limb();
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("limb.ply");
    deformstream::io::ply::write_mesh(&ply, &mesh, None).unwrap();
    let o = bin()
        .args(["basis", "build", "--rule", "none", "-k", "100"])
        .arg(&ply)
        .output()
        .unwrap();
    println!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success());
    let side = dir.path().join("limb.ply.nodes.json");
    let nodes = NodeSet::load(&side).unwrap();
    assert!(nodes.nodes.len() >= 100);
    let o = bin()
        .args(["basis", "inspect", "--no-cache"])
        .arg(&ply)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains(&format!("K = {}", nodes.nodes.len())),
        "{stdout}"
    );
    assert!(stdout.contains("limb.ply.nodes.json"));
}

#[test]
fn bad_templates_and_configs_are_errors() {
    let cfg = NodeSamplingConfig::default();
    let empty = TriMesh::default();
    let t = SamplingTemplate {
        mesh: &empty,
        part_labels: None,
        part_names: None,
    };
    assert!(matches!(
        sample_nodes(&t, &cfg),
        Err(DeformError::BadTemplate(_))
    ));
    let (mesh, labels) = limb();
    let t = SamplingTemplate {
        mesh: &mesh,
        part_labels: Some(&labels[1..]),
        part_names: None,
    };
    assert!(sample_nodes(&t, &cfg)
        .unwrap_err()
        .to_string()
        .contains("part labels for"));
    let mut broken = mesh.clone();
    broken.triangles.push([0, 1, 1_000_000]);
    let t = SamplingTemplate {
        mesh: &broken,
        part_labels: None,
        part_names: None,
    };
    assert!(sample_nodes(&t, &cfg)
        .unwrap_err()
        .to_string()
        .contains("names a vertex"));
    let t = SamplingTemplate {
        mesh: &mesh,
        part_labels: None,
        part_names: None,
    };
    let bad = NodeSamplingConfig {
        radius: -1.0,
        ..cfg.clone()
    };
    assert!(matches!(
        sample_nodes(&t, &bad),
        Err(DeformError::Config(_))
    ));
    let bad = NodeSamplingConfig {
        rule: RejectionRule::PartLabels,
        ..cfg
    };
    assert!(matches!(
        sample_nodes(&t, &bad),
        Err(DeformError::Config(_))
    ));
    assert!(Basis::build(&mesh.vertices, &[], 0.2, DEFAULT_MAX_CONDITION).is_err());
    assert!(densify(&limb_basis().3, &[], &DensifyConfig::default()).is_err());
}

#[test]
fn regularisers_about_a_rest_scale_cost_nothing_at_that_scale() {
    let (_, _, _, basis) = limb_basis();
    let k = basis.n_nodes();
    let s = 1.13f32;
    // The template scaled by s, then turned: a rotation of the reference shape.
    let rot = Quat::from_axis_angle(Vec3::new(0.2, 1.0, 0.4).normalize(), 0.9);
    let u: Vec<Vec3> = basis.nodes.iter().map(|q| rot * (*q * s) - *q).collect();
    let mut g = vec![Vec3::ZERO; k];
    let about = basis
        .regularisers_accumulate_about(&u, 1.0, 1.0, &mut g, Some(s))
        .unwrap();
    assert!(about.arap < 1e-5 && about.volume < 1e-5, "{about:?}");
    assert!(g.iter().all(|v| v.length() < 1e-3));
    // The same state about the template's own shape: the scale is penalised as deformation.
    let plain = basis
        .regularisers_accumulate(&u, 1.0, 1.0, &mut vec![Vec3::ZERO; k])
        .unwrap();
    let kf = k as f32;
    assert!((plain.volume - kf * (s.powi(3) - 1.0).powi(2)).abs() < 1e-2 * plain.volume);
    // Scale 1 is the plain terms.
    let w = wobble(&basis, 0.03);
    let (mut ga, mut gb) = (vec![Vec3::ZERO; k], vec![Vec3::ZERO; k]);
    let a = basis
        .regularisers_accumulate(&w, 0.5, 2.0, &mut ga)
        .unwrap();
    let b = basis
        .regularisers_accumulate_about(&w, 0.5, 2.0, &mut gb, Some(1.0))
        .unwrap();
    assert!(
        (a.arap - b.arap).abs() < 1e-6 * a.arap && (a.volume - b.volume).abs() < 1e-6 * a.volume
    );
    assert!(ga.iter().zip(&gb).all(|(x, y)| (*x - *y).length() < 1e-5));
}

#[test]
fn regulariser_gradients_about_a_rest_scale_match_finite_differences() {
    let (_, _, _, basis) = limb_basis();
    let k = basis.n_nodes();
    let scale = Some(1.13f32);
    let u = wobble(&basis, 0.03);
    let dir: Vec<Vec3> = wobble(&basis, 1.0)
        .iter()
        .map(|v| Vec3::new(v.y, v.z, -v.x))
        .collect();
    let energy = |s: f32| -> f64 {
        let x: Vec<Vec3> = u.iter().zip(&dir).map(|(a, d)| *a + *d * s).collect();
        let mut g = vec![Vec3::ZERO; k];
        let e = basis
            .regularisers_accumulate_about(&x, 1.0, 1.0, &mut g, scale)
            .unwrap();
        (0.5 * e.arap + 2.0 * e.volume) as f64
    };
    let mut g = vec![Vec3::ZERO; k];
    basis
        .regularisers_accumulate_about(&u, 0.5, 2.0, &mut g, scale)
        .unwrap();
    let h = 1e-3f32;
    let fd = (energy(h) - energy(-h)) / (2.0 * h as f64);
    let an: f64 = g.iter().zip(&dir).map(|(a, b)| a.dot(*b) as f64).sum();
    assert!(energy(0.0) > 1e-3);
    assert!(
        (fd - an).abs() < 2e-3 * an.abs().max(1.0),
        "fd {fd} vs analytic {an}"
    );
}

#[test]
fn a_rest_scale_that_is_not_positive_is_refused() {
    let (_, _, _, basis) = limb_basis();
    let k = basis.n_nodes();
    let u = vec![Vec3::ZERO; k];
    for bad in [0.0f32, -1.1, f32::NAN] {
        let mut g = vec![Vec3::ZERO; k];
        assert!(basis
            .regularisers_accumulate_about(&u, 1.0, 1.0, &mut g, Some(bad))
            .is_err());
    }
}
