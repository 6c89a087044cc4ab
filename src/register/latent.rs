//! What registration needs from the latent prior (docs/design.md §4): encode a canonical cloud, decode
//! z to nodal parameters U, the vector-Jacobian product and the Jacobian dU/dz.
//!
//! [`LatentPrior`] is implemented for the trained model (`crate::model::Prior`, see
//! [`ModelPrior`](super::ModelPrior)) and for [`LinearPrior`], a closed-form linear decoder used where no trained
//! model is wanted (tests of the solver, a "no prior" baseline). Each implementation owns its
//! scratch buffers, so the methods take `&mut self`.

use crate::model::data::CanonicalFrame;
use glam::Vec3;

/// A latent deformation prior: `U = Dec(z)` in the canonical frame (metres, +Y up, origin on
/// the floor under the input's centroid, template facing +Z).
pub trait LatentPrior: Send {
    /// Latent size D.
    fn latent_dim(&self) -> usize;
    /// Number of nodes K (U has K entries).
    fn n_nodes(&self) -> usize;
    /// z = Enc(points) of a cloud in the canonical frame.
    fn encode(&mut self, canonical_points: &[Vec3]) -> Vec<f32>;
    /// U = Dec(z) into `u` (K entries). Later `backward`/`jacobian` calls refer to this z.
    fn decode(&mut self, z: &[f32], u: &mut [Vec3]);
    /// ∂E/∂z from ∂E/∂U at the z of the last `decode` (overwrites `grad_z`, D entries).
    fn backward(&mut self, grad_u: &[Vec3], grad_z: &mut [f32]);
    /// dU/dz at the z of the last `decode`: (3K × D) row-major, row = 3·node + axis.
    fn jacobian(&mut self, jac: &mut [f32]);
    /// The same prior with work buffers of its own (a second registrar on another thread).
    fn boxed_clone(&self) -> Box<dyn LatentPrior>;
    /// The canonical frame the prior answers in (where a warm frame's re-detection places
    /// the scan for the encoder).
    fn frame(&self) -> CanonicalFrame {
        CanonicalFrame::Floor
    }
    /// A body-frame prior's estimate of the trunk's unit up axis and its origin's offset from
    /// the points' centroid, for `points` with the floor's up as +Y and the centroid at the
    /// origin ([`crate::model::axis`]); none when the prior has no such network.
    fn trunk_axis(&self, _points: &[Vec3]) -> Option<(Vec3, Vec3)> {
        None
    }
}

/// A linear prior `U = A·z + b` (A: 3K×D). With `A = I` (D = 3K) it is "no prior": z is U.
#[derive(Clone, Debug)]
pub struct LinearPrior {
    /// Row-major 3K×D.
    pub a: Vec<f32>,
    /// 3K offsets.
    pub b: Vec<f32>,
    k: usize,
    d: usize,
}

impl LinearPrior {
    /// `U = A·z + b`; `a` is row-major (3K × D).
    pub fn new(k: usize, d: usize, a: Vec<f32>, b: Vec<f32>) -> Self {
        assert_eq!(a.len(), 3 * k * d, "A must be 3K×D");
        assert_eq!(b.len(), 3 * k, "b must have 3K entries");
        Self { a, b, k, d }
    }

    /// The identity prior: z is U itself (D = 3K), Enc gives zero.
    pub fn identity(k: usize) -> Self {
        let n = 3 * k;
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            a[i * n + i] = 1.0;
        }
        Self::new(k, n, a, vec![0.0; n])
    }
}

impl LatentPrior for LinearPrior {
    fn latent_dim(&self) -> usize {
        self.d
    }
    fn n_nodes(&self) -> usize {
        self.k
    }
    fn encode(&mut self, _canonical_points: &[Vec3]) -> Vec<f32> {
        vec![0.0; self.d]
    }
    fn decode(&mut self, z: &[f32], u: &mut [Vec3]) {
        for (node, out) in u.iter_mut().enumerate().take(self.k) {
            let mut v = [0.0f32; 3];
            for (axis, val) in v.iter_mut().enumerate() {
                let r = 3 * node + axis;
                let row = &self.a[r * self.d..(r + 1) * self.d];
                *val = self.b[r] + row.iter().zip(z).map(|(a, z)| a * z).sum::<f32>();
            }
            *out = Vec3::from(v);
        }
    }
    fn backward(&mut self, grad_u: &[Vec3], grad_z: &mut [f32]) {
        grad_z.fill(0.0);
        for (node, g) in grad_u.iter().enumerate().take(self.k) {
            for (axis, gv) in g.to_array().into_iter().enumerate() {
                if gv == 0.0 {
                    continue;
                }
                let r = 3 * node + axis;
                let row = &self.a[r * self.d..(r + 1) * self.d];
                for (o, a) in grad_z.iter_mut().zip(row) {
                    *o += gv * a;
                }
            }
        }
    }
    fn jacobian(&mut self, jac: &mut [f32]) {
        jac.copy_from_slice(&self.a);
    }
    fn boxed_clone(&self) -> Box<dyn LatentPrior> {
        Box::new(self.clone())
    }
}
