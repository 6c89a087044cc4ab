//! The learned latent prior (paper §4, docs/design.md §4): a PointNet auto-encoder whose encoder maps
//! a point cloud in the canonical frame to a latent code z ∈ R^D and whose decoder maps z to
//! the nodal parameters U ∈ R^{K×3} of the deformation basis ([`crate::deform`]).
//!
//! **Canonical frame** (what the encoder sees and the decoder answers in): metres, +Y up,
//! the input points' centroid on the up axis, the template facing +Z. The model is trained
//! *equivariantly*: its output lies where its input lies, for headings within
//! ±[`train::HEADING_JITTER_DEG`] of the body's true heading, so a cold start tries a few
//! headings about the up axis and keeps the best. Which up axis is the model's
//! [`data::CanonicalFrame`]: the floor's (origin on the floor; a leaning or inverted body is
//! so in the canonical frame too) or the body's own (the trunk's rotation taken out, the
//! centroid at its height in the body's frame), recorded in `model.json`.
//!
//! - [`net`]: the network in candle (training);
//! - [`kernel`]: the decoder as a hand-written kernel (forward, backward to z, Jacobian) for
//!   the per-frame hot path, tested equal to candle;
//! - [`train`]: data, losses (supervised correspondence, ARAP, volume, latent interpolation),
//!   the training loop with checkpoints;
//! - [`eval`]: held-out reconstruction error with and without test-time refinement.
//!
//! A model is a folder with `model.safetensors` and the sidecar `model.json` ([`ModelMeta`]).

pub mod axis;
pub mod data;
pub mod eval;
pub mod fourier;
pub mod kernel;
pub mod net;
pub mod sizes;
pub mod train;

pub use kernel::{Decoder, DecoderWork};
pub use net::Net;
pub use sizes::ModelSizes;

use crate::deform::cache::template_hash;
use crate::deform::NodeSet;
use crate::geom::TriMesh;
use candle_core::{Device, Tensor};
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Repository folder of the committed default model.
pub const DEFAULT_MODEL_DIR: &str = "models/default";
/// Weights file inside a model folder.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// Sidecar file inside a model folder.
pub const SIDECAR_FILE: &str = "model.json";
/// `format` of a sidecar.
pub const MODEL_FORMAT: &str = "deformstream-latent-prior";

const DEFAULT_WEIGHTS: &[u8] = include_bytes!("../../models/default/model.safetensors");
const DEFAULT_SIDECAR: &str = include_str!("../../models/default/model.json");

/// Repository folder of the committed fast-motion model (a body-frame prior with its
/// trunk-axis network; the `fast-motion` preset).
pub const FAST_MOTION_MODEL_DIR: &str = "models/fast-motion";
const FAST_WEIGHTS: &[u8] = include_bytes!("../../models/fast-motion/model.safetensors");
const FAST_SIDECAR: &str = include_str!("../../models/fast-motion/model.json");
const FAST_AXIS: &[u8] = include_bytes!("../../models/fast-motion/axis.safetensors");

/// Errors of loading, checking and training models.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A model file is malformed.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The model was made for another template or node set.
    #[error("{path}: {message}")]
    Mismatch {
        /// The sidecar.
        path: PathBuf,
        /// What differs.
        message: String,
    },
    /// Bad input (empty cloud, wrong lengths).
    #[error("{0}")]
    Input(String),
    /// Training failed.
    #[error("training: {0}")]
    Train(String),
    /// A tensor operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

/// What the template and nodes of a model were.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasisRef {
    /// [`template_hash`] of the template mesh, hex.
    pub template_hash: String,
    /// Template vertex count.
    pub template_vertices: usize,
    /// [`nodes_hash`] of the node positions and radius, hex.
    pub nodes_hash: String,
    /// Node count K.
    pub nodes: usize,
    /// Support radius r, metres.
    pub radius: f32,
}

impl BasisRef {
    /// The reference of `mesh` with `nodes`.
    pub fn of(mesh: &TriMesh, nodes: &NodeSet) -> Self {
        Self {
            template_hash: format!("{:016x}", template_hash(mesh)),
            template_vertices: mesh.vertices.len(),
            nodes_hash: format!("{:016x}", nodes_hash(&nodes.nodes, nodes.radius)),
            nodes: nodes.nodes.len(),
            radius: nodes.radius,
        }
    }
}

/// FNV-1a over the bits of the node positions and the radius.
pub fn nodes_hash(nodes: &[Vec3], radius: f32) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |v: f32| {
        for b in v.to_bits().to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    nodes.iter().for_each(|n| {
        eat(n.x);
        eat(n.y);
        eat(n.z)
    });
    eat(radius);
    h
}

/// The sidecar `model.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Always [`MODEL_FORMAT`].
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Network sizes.
    pub sizes: ModelSizes,
    /// Template and nodes the decoder's U belongs to.
    pub basis: BasisRef,
    /// How it was trained (absent for untrained models).
    pub training: Option<train::TrainingRecord>,
    /// Final validation metrics.
    pub metrics: Option<train::EpochMetrics>,
}

impl ModelMeta {
    /// The canonical frame the model answers in (the floor's for untrained models and
    /// sidecars written before the choice existed).
    pub fn frame(&self) -> data::CanonicalFrame {
        self.training
            .as_ref()
            .map(|t| t.config.frame)
            .unwrap_or_default()
    }
}

/// The encoder for inference (candle; its matrices are large enough for gemm to pay).
#[derive(Clone, Debug)]
pub struct Encoder {
    net: Net,
    kernel: kernel::PointEncoder,
}

impl Encoder {
    /// Encodes a cloud in the canonical frame to z (subsampled evenly to the model's
    /// `encoder_points`).
    pub fn encode(&self, canonical_points: &[Vec3]) -> Result<Vec<f32>, ModelError> {
        if canonical_points.is_empty() {
            return Err(ModelError::Input(
                "cannot encode an empty point cloud".into(),
            ));
        }
        let p = self.net.sizes.encoder_points;
        let pts = subsample_even(canonical_points, p);
        Ok(self.kernel.encode(&pts))
    }

    /// The same through candle (what training computes; tests compare the two).
    pub fn encode_candle(&self, canonical_points: &[Vec3]) -> Result<Vec<f32>, ModelError> {
        if canonical_points.is_empty() {
            return Err(ModelError::Input(
                "cannot encode an empty point cloud".into(),
            ));
        }
        let pts = subsample_even(canonical_points, self.net.sizes.encoder_points);
        let mut feats = Vec::new();
        fourier::encode_points(&pts, &self.net.sizes.frequencies(), &mut feats);
        let t = Tensor::from_vec(
            feats,
            (1, pts.len(), self.net.sizes.feature_width()),
            &Device::Cpu,
        )?;
        Ok(self.net.encode(&t)?.flatten_all()?.to_vec1()?)
    }
}

/// At most `max` points taken evenly through the slice (all when it has fewer).
pub fn subsample_even(points: &[Vec3], max: usize) -> Vec<[f32; 3]> {
    let n = points.len();
    if n <= max {
        return points.iter().map(|p| p.to_array()).collect();
    }
    (0..max).map(|i| points[(i * n) / max].to_array()).collect()
}

/// The trunk-axis network in `bytes` (read from `path`, for messages).
fn parse_axis(bytes: &[u8], path: &Path) -> Result<axis::AxisNet, ModelError> {
    axis::AxisNet::from_bytes(bytes).map_err(|e| ModelError::Format {
        path: path.to_path_buf(),
        message: format!("not a trunk-axis network: {e}"),
    })
}

/// A loaded model: encoder, decoder kernel and sidecar.
#[derive(Clone, Debug)]
pub struct Prior {
    /// Enc.
    pub encoder: Encoder,
    /// Dec.
    pub decoder: Decoder,
    /// The sidecar.
    pub meta: ModelMeta,
    /// Where it came from (for messages).
    pub origin: PathBuf,
    /// A body-frame model's trunk-axis network ([`axis`]), from `axis.safetensors` beside
    /// the weights: a track's first start places the body by it.
    pub axis: Option<axis::AxisNet>,
}

impl Prior {
    /// The committed default model (embedded in the binary).
    pub fn load_default() -> Result<Self, ModelError> {
        let origin = Path::new(DEFAULT_MODEL_DIR);
        Self::from_bytes(DEFAULT_WEIGHTS, DEFAULT_SIDECAR, origin)
    }

    /// The committed fast-motion model with its axis network (embedded in the binary).
    pub fn load_fast_motion() -> Result<Self, ModelError> {
        let origin = Path::new(FAST_MOTION_MODEL_DIR);
        let mut prior = Self::from_bytes(FAST_WEIGHTS, FAST_SIDECAR, origin)?;
        prior.axis = Some(parse_axis(FAST_AXIS, &origin.join(axis::AXIS_FILE))?);
        Ok(prior)
    }

    /// A model by name, as `register.model` gives it: `default` and `fast-motion` are the
    /// embedded ones, anything else a model folder.
    pub fn load_named(name: &str) -> Result<Self, ModelError> {
        match name {
            "default" => Self::load_default(),
            "fast-motion" => Self::load_fast_motion(),
            path => Self::load(Path::new(path)),
        }
    }

    /// A model folder (or its `model.json` / `model.safetensors`).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let dir = if path.is_file() {
            path.parent().unwrap_or(Path::new(".")).to_path_buf()
        } else {
            path.to_path_buf()
        };
        let side = dir.join(SIDECAR_FILE);
        let weights = dir.join(WEIGHTS_FILE);
        let text = std::fs::read_to_string(&side).map_err(|source| ModelError::Io {
            path: side.clone(),
            source,
        })?;
        let bytes = std::fs::read(&weights).map_err(|source| ModelError::Io {
            path: weights.clone(),
            source,
        })?;
        let mut prior = Self::from_bytes(&bytes, &text, &dir)?;
        let axis_path = dir.join(axis::AXIS_FILE);
        if axis_path.is_file() {
            let bytes = std::fs::read(&axis_path).map_err(|source| ModelError::Io {
                path: axis_path.clone(),
                source,
            })?;
            prior.axis = Some(parse_axis(&bytes, &axis_path)?);
        }
        Ok(prior)
    }

    /// Parses weights and sidecar.
    pub fn from_bytes(weights: &[u8], sidecar: &str, origin: &Path) -> Result<Self, ModelError> {
        let side = origin.join(SIDECAR_FILE);
        let meta: ModelMeta = serde_json::from_str(sidecar).map_err(|e| ModelError::Format {
            path: side.clone(),
            message: format!("not a model sidecar: {e}"),
        })?;
        if meta.format != MODEL_FORMAT || meta.version != 1 {
            return Err(ModelError::Format {
                path: side,
                message: format!(
                    "format {:?} version {} (expected {MODEL_FORMAT:?} version 1)",
                    meta.format, meta.version
                ),
            });
        }
        meta.sizes
            .validate()
            .map_err(|message| ModelError::Format {
                path: side.clone(),
                message,
            })?;
        if meta.sizes.nodes != meta.basis.nodes {
            return Err(ModelError::Format {
                path: side,
                message: format!(
                    "sizes say {} nodes, the basis reference {}",
                    meta.sizes.nodes, meta.basis.nodes
                ),
            });
        }
        let wpath = origin.join(WEIGHTS_FILE);
        let tensors: BTreeMap<String, Tensor> =
            candle_core::safetensors::load_buffer(weights, &Device::Cpu)
                .map_err(|e| ModelError::Format {
                    path: wpath.clone(),
                    message: format!("not safetensors: {e}"),
                })?
                .into_iter()
                .collect();
        let net = Net::from_tensors(&meta.sizes, &tensors, &Device::Cpu).map_err(|message| {
            ModelError::Format {
                path: wpath,
                message,
            }
        })?;
        Self::from_net(net, meta, origin)
    }

    /// Wraps a candle net (e.g. straight out of training).
    pub fn from_net(net: Net, meta: ModelMeta, origin: &Path) -> Result<Self, ModelError> {
        let decoder = net.decoder_kernel()?;
        let kernel = net.encoder_kernel()?;
        Ok(Self {
            encoder: Encoder { net, kernel },
            decoder,
            meta,
            origin: origin.to_path_buf(),
            axis: None,
        })
    }

    /// A randomly initialised model of the default sizes for the shipped basis (tests).
    pub fn untrained(seed: u64) -> Result<Self, ModelError> {
        let template = crate::deform::shipped::body_template()
            .map_err(|e| ModelError::Input(e.to_string()))?;
        let nodes = crate::deform::shipped::shipped_nodes()
            .map_err(|e| ModelError::Input(e.to_string()))?;
        let sizes = ModelSizes::default_for(nodes.nodes.len());
        let net = Net::new(&sizes, seed, &Device::Cpu)?;
        let meta = ModelMeta {
            format: MODEL_FORMAT.into(),
            version: 1,
            sizes,
            basis: BasisRef::of(&template.mesh, &nodes),
            training: None,
            metrics: None,
        };
        Self::from_net(net, meta, Path::new("(untrained)"))
    }

    /// Latent dimension D.
    pub fn latent_dim(&self) -> usize {
        self.meta.sizes.latent
    }

    /// Node count K.
    pub fn n_nodes(&self) -> usize {
        self.meta.sizes.nodes
    }

    /// The candle net (for training, refinement through candle, saving).
    pub fn net(&self) -> &Net {
        &self.encoder.net
    }

    /// Refuses a model whose sidecar names another template or node set than `mesh` and
    /// `nodes`.
    pub fn check_basis(&self, mesh: &TriMesh, nodes: &NodeSet) -> Result<(), ModelError> {
        let want = BasisRef::of(mesh, nodes);
        let have = &self.meta.basis;
        let path = self.origin.join(SIDECAR_FILE);
        if have.template_hash != want.template_hash
            || have.template_vertices != want.template_vertices
        {
            return Err(ModelError::Mismatch {
                path,
                message: format!(
                    "the model was trained for template {} ({} vertices), this template is {} ({} vertices); retrain it with `deformstream train`",
                    have.template_hash, have.template_vertices, want.template_hash, want.template_vertices
                ),
            });
        }
        if have.nodes_hash != want.nodes_hash
            || have.nodes != want.nodes
            || have.radius != want.radius
        {
            return Err(ModelError::Mismatch {
                path,
                message: format!(
                    "the model was trained for node set {} (K = {}, r = {} m), these nodes are {} (K = {}, r = {} m); retrain it with `deformstream train`",
                    have.nodes_hash, have.nodes, have.radius, want.nodes_hash, want.nodes, want.radius
                ),
            });
        }
        Ok(())
    }

    /// Writes `model.safetensors` and `model.json` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        save_model(self.net(), &self.meta, dir)
    }
}

/// Writes a net and its sidecar into `dir` (created).
pub fn save_model(net: &Net, meta: &ModelMeta, dir: &Path) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|source| ModelError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let wpath = dir.join(WEIGHTS_FILE);
    let tmp = dir.join(format!("{WEIGHTS_FILE}.tmp"));
    candle_core::safetensors::save(&hashed(net.tensors()), &tmp)?;
    std::fs::rename(&tmp, &wpath).map_err(|source| ModelError::Io {
        path: wpath.clone(),
        source,
    })?;
    let side = dir.join(SIDECAR_FILE);
    let text = serde_json::to_string_pretty(meta).expect("sidecar serialises");
    std::fs::write(&side, text + "\n").map_err(|source| ModelError::Io { path: side, source })
}

/// candle's safetensors writer takes a HashMap (the file orders tensors itself).
pub(crate) fn hashed(t: BTreeMap<String, Tensor>) -> std::collections::HashMap<String, Tensor> {
    t.into_iter().collect()
}
