//! Fitting a registration state to known template vertices (ground truth): the canonical
//! pose and the least-squares nodal parameters Φ·U ≈ pose⁻¹(V) − rest.

use super::geometry::{ProcrustesAcc, RigidPose};
use super::registrar::{canonical_frame, heading_rotation};
use crate::deform::Basis;
use crate::geom::cholesky_solve;
use crate::preprocess::Plane;
use glam::{Quat, Vec3};

/// Least-squares nodal parameters: `(ΦᵀΦ + ridge·I) U = Φᵀ(targets − rest)`, targets in the
/// canonical (template) frame, one per vertex.
pub fn fit_nodal_parameters(basis: &Basis, targets: &[Vec3], ridge: f64) -> Vec<Vec3> {
    let k = basis.n_nodes();
    let mut a = vec![0.0f64; k * k];
    let mut b = vec![0.0f64; 3 * k];
    for (i, (t, r)) in targets.iter().zip(&basis.rest).enumerate() {
        let (cols, vals) = basis.phi.row(i);
        let d = *t - *r;
        for (&ca, &va) in cols.iter().zip(vals) {
            let (ca, va) = (ca as usize, va as f64);
            for (&cb, &vb) in cols.iter().zip(vals) {
                a[ca * k + cb as usize] += va * vb as f64;
            }
            b[ca] += va * d.x as f64;
            b[k + ca] += va * d.y as f64;
            b[2 * k + ca] += va * d.z as f64;
        }
    }
    let tr = (0..k).map(|i| a[i * k + i]).sum::<f64>() / k.max(1) as f64;
    for i in 0..k {
        a[i * k + i] += ridge * tr + 1e-12;
    }
    if !cholesky_solve(&mut a, k, &mut b) {
        return vec![Vec3::ZERO; k];
    }
    (0..k)
        .map(|i| Vec3::new(b[i] as f32, b[k + i] as f32, b[2 * k + i] as f32))
        .collect()
}

/// The canonical pose of template vertices given in the camera frame and the least-squares U
/// of them: up from `floor` (else −Y), heading from a rigid fit of the rest template, origin
/// on the floor under the vertices' centroid. Returns (pose, U, RMS of rest + Φ·U against the
/// vertices in metres).
pub fn fit_vertices(
    basis: &Basis,
    vertices: &[Vec3],
    floor: Option<&Plane>,
) -> (RigidPose, Vec<Vec3>, f32) {
    let (up, origin) = canonical_frame(vertices, floor);
    let mut acc = ProcrustesAcc::default();
    for (r, v) in basis.rest.iter().zip(vertices) {
        acc.add(*r, *v, 1.0);
    }
    let rigid = acc.solve(false, 1.0).unwrap_or_default();
    // Heading: the rigid fit's forward axis projected on the floor, measured against the
    // direction toward the camera.
    let f = rigid.rotation * Vec3::Z;
    let f = (f - up * f.dot(up)).normalize_or_zero();
    let r0 = heading_rotation(up, 0.0);
    let f0 = r0 * Vec3::Z;
    let theta = f0.cross(f).dot(up).atan2(f0.dot(f));
    let rotation: Quat = heading_rotation(up, theta);
    let pose = RigidPose {
        rotation,
        translation: origin,
        scale: 1.0,
    };
    let targets: Vec<Vec3> = vertices.iter().map(|&v| pose.inverse_apply(v)).collect();
    let u = fit_nodal_parameters(basis, &targets, 1e-6);
    let fitted = basis.deform(&u).unwrap_or_else(|_| basis.rest.clone());
    let n = targets.len().max(1) as f32;
    let rms = (fitted
        .iter()
        .zip(&targets)
        .map(|(a, b)| a.distance_squared(*b))
        .sum::<f32>()
        / n)
        .sqrt();
    (pose, u, rms)
}

/// The ground-truth template vertices of frame `index` of a synthetic recording, camera
/// frame: the recording's body (shape from `meta.json`) posed with the frame's ground-truth
/// pose, gathered to the template's vertices, moved by the frame's world→camera transform.
pub fn ground_truth_template_vertices(
    recording: &std::path::Path,
    index: usize,
    template: &crate::body::Template,
) -> Result<Vec<Vec3>, crate::synth::groundtruth::GtError> {
    use crate::body::{BodyModel, Pose, ShapeParams};
    use crate::synth::groundtruth::{read_frame_gt, read_meta, GtError};
    let body = BodyModel::shared_default().map_err(|_| GtError::Format {
        path: recording.to_path_buf(),
        message: "the shipped body asset does not load".into(),
    })?;
    let meta = read_meta(recording)?;
    let gt = read_frame_gt(recording, index as u32)?;
    let shaped = body.shape(&ShapeParams::parse(&meta.shape).unwrap_or_default());
    let mut full = Vec::new();
    shaped.pose_into(
        &Pose {
            root_translation: gt.root_translation,
            rotations: gt.rotations.clone(),
        },
        &mut full,
    );
    let mut world = Vec::new();
    template.gather(&full, &mut world);
    Ok(world
        .iter()
        .map(|&p| gt.world_to_camera.transform_point3(p))
        .collect())
}
