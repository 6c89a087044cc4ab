//! [`BodyModel`] (the loaded asset) and [`ShapedBody`] (one body shape, ready to pose).

use std::path::Path;
use std::sync::Arc;

use glam::Vec3;

use super::asset::BodyAsset;
use super::pose::Pose;
use super::shape::{label_weights, target_weight, ShapeParams};
use super::skeleton::{bone, BoneTransforms, ContactPoint, Skeleton, BONE_PARENTS};
use super::skinning::Skin;
use super::template::{Template, TemplatePoint};
use super::BodyError;
use crate::geom::TriMesh;

/// The committed body asset, embedded so that the library works from any directory.
const DEFAULT_ASSET: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/body/body.safetensors.gz"
));

/// Floor-contact points of the feet are the foot and toe vertices below this height at rest
/// (metres): the soles, and the sides of the feet, which touch the floor when a foot rolls.
const CONTACT_HEIGHT: f32 = 0.05;

/// The parametric human body: base mesh, rig, skin weights, shape targets, part labels and the
/// registration template.
#[derive(Clone, Debug)]
pub struct BodyModel {
    asset: BodyAsset,
    skin: Arc<Skin>,
    template: Template,
    part_labels: Vec<u16>,
}

/// Shaped vertices and joint points before normalising the frame.
pub(crate) fn shape_geometry(asset: &BodyAsset, params: &ShapeParams) -> (Vec<Vec3>, Vec<Vec3>) {
    let weights = label_weights(&asset.info.settings, params);
    let d = asset.target_offsets.len().saturating_sub(1);
    let mut data_weight = vec![0.0f32; d];
    for t in &asset.info.targets {
        if let Some(w) = data_weight.get_mut(t.data as usize) {
            *w += target_weight(&t.labels, &weights);
        }
    }
    let mut verts = asset.base.clone();
    let mut points = asset.points.clone();
    let p = points.len();
    for (k, &w) in data_weight.iter().enumerate() {
        if w.abs() < 1e-7 {
            continue;
        }
        let s = w * asset.info.delta_unit_m;
        let (lo, hi) = (
            asset.target_offsets[k] as usize,
            asset.target_offsets[k + 1] as usize,
        );
        for (&i, dl) in asset.target_indices[lo..hi]
            .iter()
            .zip(&asset.target_deltas[lo..hi])
        {
            verts[i as usize] += s * Vec3::new(dl[0] as f32, dl[1] as f32, dl[2] as f32);
        }
        for (pt, dp) in points
            .iter_mut()
            .zip(&asset.target_points[k * p..(k + 1) * p])
        {
            *pt += w * *dp;
        }
    }
    (verts, points)
}

/// The shift that puts the lowest vertex on y = 0 and the pelvis joint above the origin.
pub(crate) fn frame_shift(verts: &[Vec3], pelvis: Vec3) -> Vec3 {
    let min_y = verts.iter().map(|v| v.y).fold(f32::INFINITY, f32::min);
    Vec3::new(-pelvis.x, -min_y, -pelvis.z)
}

impl BodyModel {
    /// The committed asset (`assets/body/body.safetensors.gz`), embedded in the library.
    pub fn load_default() -> Result<Self, BodyError> {
        Self::from_bytes(DEFAULT_ASSET)
    }

    /// The committed asset, decoded once per process and shared (the registrar's height
    /// estimate and the ground-truth helpers read it; a second copy would only cost memory).
    pub fn shared_default() -> Result<&'static Self, &'static BodyError> {
        static DEFAULT: std::sync::OnceLock<Result<BodyModel, BodyError>> =
            std::sync::OnceLock::new();
        DEFAULT.get_or_init(Self::load_default).as_ref()
    }

    /// Loads an asset file written by `deformstream body build`.
    pub fn load(path: &Path) -> Result<Self, BodyError> {
        let bytes = std::fs::read(path).map_err(|source| BodyError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes).map_err(|e| match e {
            BodyError::Asset { what } => BodyError::InFile {
                path: path.to_path_buf(),
                what,
            },
            e => e,
        })
    }

    /// Decodes asset bytes (gzip-wrapped safetensors, see [`super::asset`]).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, BodyError> {
        Self::from_asset(BodyAsset::decode(bytes)?)
    }

    /// Wraps a decoded asset.
    pub fn from_asset(asset: BodyAsset) -> Result<Self, BodyError> {
        asset.validate()?;
        let skin = Arc::new(asset.skin.clone());
        let part_labels: Vec<u16> = asset.part_labels.iter().map(|&l| l as u16).collect();
        let mut model = Self {
            asset,
            skin,
            template: Template {
                mesh: TriMesh::default(),
                part_labels: Vec::new(),
                part_names: Vec::new(),
                template_to_full: Vec::new(),
                full_to_template: Vec::new(),
            },
            part_labels,
        };
        let rest = model.shape(&ShapeParams::default()).rest;
        let a = &model.asset;
        let template = Template {
            mesh: TriMesh {
                vertices: a
                    .template_to_full
                    .iter()
                    .map(|&i| rest.vertices[i as usize])
                    .collect(),
                triangles: a.template_triangles.clone(),
            },
            part_labels: a
                .template_to_full
                .iter()
                .map(|&i| a.part_labels[i as usize] as u16)
                .collect(),
            part_names: a.info.parts.clone(),
            template_to_full: a.template_to_full.clone(),
            full_to_template: (0..a.base.len())
                .map(|i| TemplatePoint {
                    vertex: a.from_full_vertex[i],
                    triangle: a.from_full_triangle[i],
                    bary: a.from_full_bary[i],
                })
                .collect(),
        };
        model.template = template;
        Ok(model)
    }

    /// The decoded asset.
    pub fn asset(&self) -> &BodyAsset {
        &self.asset
    }

    /// Number of full-mesh vertices (13,380).
    pub fn vertex_count(&self) -> usize {
        self.asset.base.len()
    }

    /// Triangles of the full body mesh (the ground-truth index space of synthetic recordings).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.asset.triangles
    }

    /// Part label of every full-mesh vertex (index into [`BodyModel::part_names`]).
    pub fn part_labels(&self) -> &[u16] {
        &self.part_labels
    }

    /// Part names.
    pub fn part_names(&self) -> &[String] {
        &self.asset.info.parts
    }

    /// Skin weights of the full mesh.
    pub fn skin(&self) -> &Skin {
        &self.skin
    }

    /// The decimated registration template (default shape, rest pose).
    pub fn template(&self) -> &Template {
        &self.template
    }

    /// Shapes the body: macro targets weighted per [`super::shape`], then the frame normalised
    /// (lowest vertex on y = 0, pelvis joint above the origin), joints from the shaped joint
    /// points.
    pub fn shape(&self, params: &ShapeParams) -> ShapedBody {
        let a = &self.asset;
        let (mut verts, mut points) = shape_geometry(a, params);
        let pelvis = points[a.bone_head[bone::HIPS] as usize];
        let shift = frame_shift(&verts, pelvis);
        for v in verts.iter_mut() {
            *v += shift;
        }
        for p in points.iter_mut() {
            *p += shift;
        }
        let heads: Vec<Vec3> = a.bone_head.iter().map(|&i| points[i as usize]).collect();
        let tails: Vec<Vec3> = a.bone_tail.iter().map(|&i| points[i as usize]).collect();
        // Feet only: hands do touch the floor in cartwheels, but their lengths differ from the
        // capture's, so letting them define the floor would lift the whole clip off its feet.
        let foot_bones = [bone::L_FOOT, bone::L_TOE, bone::R_FOOT, bone::R_TOE];
        let contacts = self
            .skin
            .dominant_bones()
            .iter()
            .zip(&verts)
            .filter(|(b, v)| foot_bones.contains(&(**b as usize)) && v.y < CONTACT_HEIGHT)
            .map(|(&b, &rest)| ContactPoint {
                bone: b as usize,
                rest,
            })
            .collect();
        let skeleton = Skeleton {
            names: a.info.bones.clone(),
            parents: BONE_PARENTS.to_vec(),
            heads: heads.clone(),
            tails,
            contacts,
        };
        ShapedBody {
            params: params.clone(),
            rest: TriMesh {
                vertices: verts,
                triangles: a.triangles.clone(),
            },
            joints: heads,
            skeleton,
            skin: Arc::clone(&self.skin),
        }
    }
}

/// One body shape in its rest pose, ready to be posed by linear blend skinning.
#[derive(Clone, Debug)]
pub struct ShapedBody {
    /// The settings it was shaped with.
    pub params: ShapeParams,
    /// Rest mesh: 13,380 vertices, metres, template frame (Y up, facing +Z, left on +X, feet on
    /// y = 0, pelvis joint above the origin).
    pub rest: TriMesh,
    /// Rest position of each bone's head (= `skeleton.heads`), [`super::BONE_NAMES`] order.
    pub joints: Vec<Vec3>,
    /// The skeleton with this shape's joints.
    pub skeleton: Skeleton,
    /// Skin weights (shared by every shape of a model).
    pub skin: Arc<Skin>,
}

impl ShapedBody {
    /// Linear blend skinning of the rest mesh into `out` (resized to 13,380 vertices):
    /// `v' = Σ_k w_k (Q_{b_k} (v − h_{b_k}) + h'_{b_k})` with `Q`, `h'` from forward kinematics.
    pub fn pose_into(&self, pose: &Pose, out: &mut Vec<Vec3>) {
        let mut t = BoneTransforms::default();
        self.skeleton.forward_into(pose, &mut t);
        self.skin
            .apply(&self.skeleton, &t, &self.rest.vertices, out);
    }

    /// The posed mesh (same triangles as the rest mesh).
    pub fn posed(&self, pose: &Pose) -> TriMesh {
        let mut vertices = Vec::new();
        self.pose_into(pose, &mut vertices);
        TriMesh {
            vertices,
            triangles: self.rest.triangles.clone(),
        }
    }

    /// Posed head position of every bone.
    pub fn posed_joints(&self, pose: &Pose) -> Vec<Vec3> {
        self.skeleton.forward(pose).heads.to_vec()
    }

    /// Standing height (rest-pose vertical extent, metres).
    pub fn height(&self) -> f32 {
        self.rest.bbox().map_or(0.0, |(lo, hi)| hi.y - lo.y)
    }
}
