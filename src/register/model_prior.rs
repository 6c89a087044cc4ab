//! The trained latent prior (`crate::model::Prior`) behind the [`LatentPrior`] interface, and
//! the registrar built on the shipped template, basis and model.

use super::config::RegisterConfig;
use super::latent::LatentPrior;
use super::registrar::{RegisterError, Registrar};
use crate::deform::{default_basis, BasisCache, ShippedBasis};
use crate::model::{DecoderWork, Prior};
use glam::Vec3;
use std::sync::Arc;

/// A [`Prior`] with its decoder work buffers.
pub struct ModelPrior {
    prior: Arc<Prior>,
    ws: DecoderWork,
}

impl ModelPrior {
    /// Wraps a loaded model.
    pub fn new(prior: Arc<Prior>) -> Self {
        let ws = DecoderWork::new(&prior.decoder);
        Self { prior, ws }
    }

    /// The model.
    pub fn prior(&self) -> &Prior {
        &self.prior
    }
}

impl LatentPrior for ModelPrior {
    fn latent_dim(&self) -> usize {
        self.prior.latent_dim()
    }

    fn n_nodes(&self) -> usize {
        self.prior.n_nodes()
    }

    fn encode(&mut self, canonical_points: &[Vec3]) -> Vec<f32> {
        match self.prior.encoder.encode(canonical_points) {
            Ok(z) => z,
            Err(e) => {
                tracing::warn!("encoder failed ({e}); starting from z = 0");
                vec![0.0; self.latent_dim()]
            }
        }
    }

    fn decode(&mut self, z: &[f32], u: &mut [Vec3]) {
        self.prior.decoder.forward(z, &mut self.ws);
        u.copy_from_slice(self.ws.u());
    }

    fn backward(&mut self, grad_u: &[Vec3], grad_z: &mut [f32]) {
        self.prior.decoder.backward(&mut self.ws, grad_u, grad_z);
    }

    fn frame(&self) -> crate::model::data::CanonicalFrame {
        self.prior.meta.frame()
    }

    fn trunk_axis(&self, points: &[Vec3]) -> Option<(Vec3, Vec3)> {
        self.prior.axis.as_ref()?.predict(points)
    }

    fn jacobian(&mut self, jac: &mut [f32]) {
        self.prior.decoder.jacobian(&mut self.ws, jac);
    }

    fn boxed_clone(&self) -> Box<dyn LatentPrior> {
        Box::new(Self::new(self.prior.clone()))
    }
}

impl Registrar {
    /// A registrar on the shipped template and basis (basis cache from the environment) with
    /// the model `prior`, after checking the model was made for them.
    pub fn with_prior(prior: Arc<Prior>, cfg: RegisterConfig) -> Result<Self, RegisterError> {
        let shipped = shipped_basis()?;
        Self::with_shipped(&shipped, prior, cfg)
    }

    /// [`Registrar::with_prior`] with an already loaded shipped basis.
    pub fn with_shipped(
        shipped: &ShippedBasis,
        prior: Arc<Prior>,
        cfg: RegisterConfig,
    ) -> Result<Self, RegisterError> {
        prior
            .check_basis(&shipped.template.mesh, &shipped.nodes)
            .map_err(|e| RegisterError::Setup(e.to_string()))?;
        Registrar::new(
            Box::new(ModelPrior::new(prior)),
            Arc::new(shipped.basis.clone()),
            shipped.template.mesh.triangles.clone(),
            cfg,
        )
    }

    /// A registrar on the shipped template, basis and default model (`models/default`).
    ///
    /// ```
    /// use deformstream::register::{RegisterConfig, Registrar};
    /// let registrar = Registrar::with_default_model(RegisterConfig::default())?;
    /// // No track yet: the first frame with enough points cold-starts.
    /// assert!(registrar.track().is_none() && registrar.needs_cold_start());
    /// # Ok::<(), deformstream::register::RegisterError>(())
    /// ```
    pub fn with_default_model(cfg: RegisterConfig) -> Result<Self, RegisterError> {
        let prior = Prior::load_default().map_err(|e| RegisterError::Setup(e.to_string()))?;
        Self::with_prior(Arc::new(prior), cfg)
    }

    /// A registrar on the shipped template and basis and the model `cfg.model` names
    /// ([`Prior::load_named`]).
    pub fn with_configured_model(cfg: RegisterConfig) -> Result<Self, RegisterError> {
        let prior = Prior::load_named(&cfg.model)
            .map_err(|e| RegisterError::Setup(format!("register.model {:?}: {e}", cfg.model)))?;
        Self::with_prior(Arc::new(prior), cfg)
    }
}

/// The shipped template and basis (basis cache from the environment).
pub fn shipped_basis() -> Result<ShippedBasis, RegisterError> {
    let cache = BasisCache::from_env();
    default_basis(cache.as_ref()).map_err(|e| RegisterError::Setup(e.to_string()))
}
