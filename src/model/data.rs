//! Training data for the latent prior: samples of `deformstream synth shapes`, their target
//! nodal parameters, and the augmentation that builds one canonical-frame example.
//!
//! Target: for each sample, U*_w = argmin ‖Φ·U − (V − rest)‖² (least squares over the
//! template vertices V of the posed body, world frame). The MLS basis reproduces affine fields
//! exactly, so the target of the sample moved by a rigid map p ↦ Rᵀ(p − o) is
//! U*_c = Rᵀ(U*_w + q − o) − q at the nodes q: augmentation needs no new solve.
//! The supervised correspondence loss ‖Φ(U − U*_c)‖² / N (the mean squared vertex error up to
//! the constant residual of the projection) is the quadratic form with M = ΦᵀΦ.

use super::ModelError;
use crate::deform::Basis;
use crate::register::geometry::ProcrustesAcc;
use crate::synth::training::TrainingSample;
use glam::{Mat3, Quat, Vec3};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Which frame a model's inputs and outputs are canonical in (recorded with the model).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CanonicalFrame {
    /// Turned about the floor's up axis to the body's heading: a leaning or inverted body is
    /// leaning or inverted in the canonical frame too, and the latent code has to carry it.
    #[default]
    Floor,
    /// The body's own frame: the trunk's rotation (a rigid fit of the template's trunk) is
    /// taken out, so the trunk stands upright in the canonical frame whatever the body does,
    /// and a leaning or inverted body is the pose's to carry, not the code's.
    Body,
}

/// The trunk of a rest template: vertices between 53 % and 85 % of its height, within 9 % of
/// it from the midline (chest, abdomen, upper pelvis; no arms at rest).
pub fn trunk_vertices(rest: &[Vec3]) -> Vec<u32> {
    let (lo, hi) = rest
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| {
            (a.min(p.y), b.max(p.y))
        });
    let h = (hi - lo).max(1e-6);
    let n = rest.len().max(1) as f32;
    let mid = rest.iter().map(|p| p.x).sum::<f32>() / n;
    (0..rest.len() as u32)
        .filter(|&i| {
            let p = rest[i as usize];
            let t = (p.y - lo) / h;
            (0.53..=0.85).contains(&t) && (p.x - mid).abs() <= 0.09 * h
        })
        .collect()
}

/// The rigid map (R, t) that best carries the rest trunk onto the posed vertices `v`:
/// posed trunk ≈ R·rest + t.
pub fn trunk_pose(rest: &[Vec3], trunk: &[u32], v: &[Vec3]) -> (Quat, Vec3) {
    let mut acc = ProcrustesAcc::default();
    for &i in trunk {
        acc.add(rest[i as usize], v[i as usize], 1.0);
    }
    match acc.solve(false, 1.0) {
        Some(p) => (p.rotation, p.translation),
        None => (Quat::IDENTITY, Vec3::ZERO),
    }
}

/// Least-squares fitter of nodal parameters to vertex displacements.
#[derive(Clone, Debug)]
pub struct TargetFitter {
    k: usize,
    /// The rest template's trunk ([`trunk_vertices`]).
    pub trunk: Vec<u32>,
    /// ΦᵀΦ (K×K, row-major), f32, for the loss.
    pub gram: Vec<f32>,
    chol: Vec<f64>,
}

impl TargetFitter {
    /// Builds ΦᵀΦ and its Cholesky factor (with a tiny ridge for nodes that few vertices see).
    pub fn new(basis: &Basis) -> Result<Self, ModelError> {
        let k = basis.n_nodes();
        let mut g = vec![0.0f64; k * k];
        for i in 0..basis.n_vertices() {
            let (cols, vals) = basis.phi.row(i);
            for (a, &ca) in cols.iter().enumerate() {
                for (b, &cb) in cols.iter().enumerate() {
                    g[ca as usize * k + cb as usize] += vals[a] as f64 * vals[b] as f64;
                }
            }
        }
        let mean_diag = (0..k).map(|i| g[i * k + i]).sum::<f64>() / k as f64;
        let mut a = g.clone();
        for i in 0..k {
            a[i * k + i] += 1e-6 * mean_diag;
        }
        let mut chol = a;
        if !crate::geom::cholesky_factor(&mut chol, k) {
            return Err(ModelError::Train(
                "ΦᵀΦ is not positive definite (a node supports no vertex)".into(),
            ));
        }
        Ok(Self {
            k,
            trunk: trunk_vertices(&basis.rest),
            gram: g.iter().map(|&v| v as f32).collect(),
            chol,
        })
    }

    /// U minimising ‖Φ·U − (v − rest)‖² for posed template vertices `v`.
    pub fn fit(&self, basis: &Basis, v: &[Vec3]) -> Vec<Vec3> {
        let k = self.k;
        let mut rhs = vec![[0.0f64; 3]; k];
        for (i, (p, r)) in v.iter().zip(&basis.rest).enumerate() {
            let d = *p - *r;
            let (cols, vals) = basis.phi.row(i);
            for (&c, &w) in cols.iter().zip(vals) {
                let e = &mut rhs[c as usize];
                e[0] += w as f64 * d.x as f64;
                e[1] += w as f64 * d.y as f64;
                e[2] += w as f64 * d.z as f64;
            }
        }
        let mut out = vec![Vec3::ZERO; k];
        for axis in 0..3 {
            let mut b: Vec<f64> = rhs.iter().map(|r| r[axis]).collect();
            crate::geom::cholesky_substitute(&self.chol, k, &mut b);
            for (o, x) in out.iter_mut().zip(b) {
                o[axis] = x as f32;
            }
        }
        out
    }
}

/// Heading of a posed body: the rotation about +Y that best maps the rest template's
/// vertices onto `v` (2-D Procrustes on x, z after removing centroids), radians.
pub fn body_heading(rest: &[Vec3], v: &[Vec3]) -> f32 {
    let n = rest.len().min(v.len()).max(1) as f32;
    let cr = rest.iter().copied().sum::<Vec3>() / n;
    let cv = v.iter().copied().sum::<Vec3>() / n;
    let (mut s, mut c) = (0.0f64, 0.0f64);
    for (a, b) in rest.iter().zip(v) {
        let a = *a - cr;
        let b = *b - cv;
        c += (a.x * b.x + a.z * b.z) as f64;
        s += (a.z * b.x - a.x * b.z) as f64;
    }
    s.atan2(c) as f32
}

/// One training shape, reduced to what training needs.
#[derive(Clone, Debug)]
pub struct Example {
    /// Sample index in its set.
    pub index: u32,
    /// Pose source (`motion#frame`).
    pub source: String,
    /// Shape settings of the body (`key=value,…`, as [`crate::body::ShapeParams::parse`]
    /// reads them).
    pub shape: String,
    /// Single-view partial scan, world frame (floor y = 0).
    pub partial: Vec<Vec3>,
    /// Surface samples of the whole body.
    pub full: Vec<Vec3>,
    /// Posed template vertices, world frame.
    pub vertices: Vec<Vec3>,
    /// Target nodal parameters, world frame.
    pub target_u: Vec<Vec3>,
    /// Body heading (rad).
    pub heading: f32,
    /// The trunk's rigid pose ([`trunk_pose`]): posed trunk ≈ R·rest + t.
    pub trunk: (Quat, Vec3),
}

impl Example {
    /// Reduces a training sample; `None` when its template vertices do not match the basis.
    pub fn from_sample(s: TrainingSample, basis: &Basis, fitter: &TargetFitter) -> Option<Self> {
        if s.template_vertices.len() != basis.n_vertices() {
            return None;
        }
        let target_u = fitter.fit(basis, &s.template_vertices);
        let heading = body_heading(&basis.rest, &s.template_vertices);
        let trunk = trunk_pose(&basis.rest, &fitter.trunk, &s.template_vertices);
        Some(Self {
            index: s.index,
            source: s.source,
            shape: s.shape,
            partial: s.partial.points,
            full: s.full.points,
            vertices: s.template_vertices,
            target_u,
            heading,
            trunk,
        })
    }
}

/// Which cloud of an example is the input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputKind {
    /// The single-view scan.
    Partial,
    /// The single-view scan cut off below a height: an upper body close to the camera (as in
    /// Skeltrack's frames), placed the way the registrar places a floorless cut-off cloud.
    Cropped,
    /// Samples of the whole surface.
    Full,
}

/// Standing height of the shipped template (metres). A floorless cloud shorter than
/// [`CUT_OFF_FRACTION`] of it is taken as cut off below and hangs from its top, this height
/// above the floor: the registrar canonicalises such scans so, and training places its
/// cropped inputs the same way.
pub const TEMPLATE_HEIGHT_M: f32 = 1.70;
/// A floorless cloud shorter than this fraction of the template height is taken as cut off.
pub const CUT_OFF_FRACTION: f32 = 0.7;
/// How far below the top of a scan a cropped input keeps points, metres (drawn uniformly):
/// a Kinect 1.2–1.4 m from a person sees 0.85–1.13 m of it (the Skeltrack frames). The
/// upper end stays under `CUT_OFF_FRACTION × TEMPLATE_HEIGHT_M`, so the cut is recognised.
pub const CROP_KEEP_M: (f32, f32) = (0.7, 1.15);
/// Fewest points a cropped input keeps (else the scan is used whole).
pub const CROP_MIN_POINTS: usize = 64;

/// The points of a world-frame scan (floor y = 0, +Y up) at most `keep` below its top, into
/// `out`. Returns the height the floor is taken at for the kept cloud: its top minus
/// [`TEMPLATE_HEIGHT_M`].
pub fn crop_below_top(points: &[Vec3], keep: f32, out: &mut Vec<Vec3>) -> f32 {
    let top = points.iter().map(|p| p.y).fold(f32::NEG_INFINITY, f32::max);
    out.clear();
    out.extend(points.iter().copied().filter(|p| p.y >= top - keep));
    top - TEMPLATE_HEIGHT_M
}

/// A rigid canonicalisation p_c = Rᵀ(p − o).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Canonical {
    /// R (canonical → world): about +Y in the floor frame.
    pub rotation: Quat,
    /// Origin (world).
    pub origin: Vec3,
}

impl Canonical {
    /// R.
    pub fn rotation(&self) -> Mat3 {
        Mat3::from_quat(self.rotation)
    }

    /// World → canonical.
    pub fn to_canonical(&self, p: Vec3) -> Vec3 {
        self.rotation().transpose() * (p - self.origin)
    }

    /// The target nodal parameters in this frame from world-frame ones (module docs).
    pub fn transform_u(&self, u_w: &[Vec3], nodes: &[Vec3], out: &mut Vec<Vec3>) {
        let rt = self.rotation().transpose();
        out.clear();
        out.extend(
            u_w.iter()
                .zip(nodes)
                .map(|(u, q)| rt * (*u + *q - self.origin) - *q),
        );
    }
}

/// Augmentation ranges.
#[derive(Clone, Copy, Debug)]
pub struct Augment {
    /// Heading jitter about the true heading, ± radians.
    pub heading_jitter: f32,
    /// Horizontal origin jitter, ± metres.
    pub shift_xz: f32,
    /// Vertical origin jitter, ± metres.
    pub shift_y: f32,
    /// Probability of a partial (vs full) input.
    pub partial_fraction: f32,
    /// Tilt jitter of the body frame about the canonical x and z axes, ± radians.
    pub tilt_jitter: f32,
}

/// The canonical frame of `points` (a view of `ex`; `cropped`: cut off below, its floor
/// taken at `floor_y`) with jitter.
///
/// - [`CanonicalFrame::Floor`]: turned to the body's heading about +Y, origin on the floor
///   (at height `floor_y`) under the points' centroid.
/// - [`CanonicalFrame::Body`]: the trunk's rotation, jittered about its own axes; origin such
///   that the points' centroid lies on the canonical up axis at the height it has in the
///   body's own frame. Both place the centroid alike (on the up axis, at its height above the
///   canonical ground), so a cold start, which knows only the floor, canonicalises an
///   upright body the same way for either.
pub fn canonical_frame<R: Rng>(
    points: &[Vec3],
    floor_y: f32,
    cropped: bool,
    ex: &Example,
    frame: CanonicalFrame,
    aug: &Augment,
    rng: &mut R,
) -> Canonical {
    let n = points.len().max(1) as f32;
    let c = points.iter().copied().sum::<Vec3>() / n;
    let j = |r: &mut R, a: f32| if a > 0.0 { r.random_range(-a..a) } else { 0.0 };
    match frame {
        CanonicalFrame::Floor => Canonical {
            rotation: Quat::from_rotation_y(ex.heading + j(rng, aug.heading_jitter)),
            origin: Vec3::new(
                c.x + j(rng, aug.shift_xz),
                floor_y + j(rng, aug.shift_y),
                c.z + j(rng, aug.shift_xz),
            ),
        },
        CanonicalFrame::Body => {
            let (rb, tb) = ex.trunk;
            let heading = j(rng, aug.heading_jitter);
            let shift = Vec3::new(
                j(rng, aug.shift_xz),
                j(rng, aug.shift_y),
                j(rng, aug.shift_xz),
            );
            let tilt = Quat::from_rotation_x(j(rng, aug.tilt_jitter))
                * Quat::from_rotation_z(j(rng, aug.tilt_jitter));
            let rotation = (rb * Quat::from_rotation_y(heading) * tilt).normalize();
            // The centroid's height in the body's own frame; a cropped view hangs from its top
            // (at `floor_y`) as the registrar's cold start places a cut-off cloud.
            let h = if cropped {
                c.y - floor_y
            } else {
                (rb.inverse() * (c - tb)).y
            };
            Canonical {
                rotation,
                origin: c + rotation * Vec3::new(shift.x, shift.y - h, shift.z),
            }
        }
    }
}

/// `count` points drawn from `points` (without replacement when there are enough).
pub fn draw_points<R: Rng>(points: &[Vec3], count: usize, rng: &mut R, out: &mut Vec<Vec3>) {
    out.clear();
    if points.len() >= count {
        out.extend(
            rand::seq::index::sample(rng, points.len(), count)
                .into_iter()
                .map(|i| points[i]),
        );
    } else if !points.is_empty() {
        out.extend_from_slice(points);
        while out.len() < count {
            out.push(points[rng.random_range(0..points.len())]);
        }
    }
}
