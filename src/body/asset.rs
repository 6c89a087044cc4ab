//! The body asset file: what `deformstream body build` writes and [`super::BodyModel`] reads.
//!
//! # Format (version 1)
//!
//! A gzip stream (mtime 0, so rebuilding gives the same bytes) around one
//! [safetensors](https://github.com/huggingface/safetensors) file. Its `__metadata__` holds a
//! single key, `deformstream.body`, whose value is the JSON of [`AssetInfo`] (format version,
//! provenance and licence, bone and part names, the macro settings and the list of shape
//! targets). All geometry is in the template frame: metres, Y up, facing +Z, the body's left on
//! +X; for the default shape the feet are on y = 0 and the pelvis joint is above the origin.
//! Tensors, all little-endian:
//!
//! | name | dtype | shape | content |
//! |---|---|---|---|
//! | `mesh.base` | F32 | `[N, 3]` | unshaped body vertices (N = 13,380), shifted so the default shape is normalised |
//! | `mesh.triangles` | U16 | `[T, 3]` | CCW outward triangles, quads split (0,1,2),(0,2,3) |
//! | `skin.bones` | U8 | `[N, 4]` | top-4 bones per vertex (`BONE_NAMES` order) |
//! | `skin.weights` | F32 | `[N, 4]` | their weights, renormalised to sum to 1 |
//! | `rig.points` | F32 | `[P, 3]` | joint points on the unshaped mesh (joint-cube means or vertex means) |
//! | `rig.head`, `rig.tail` | U16 | `[B]` | point index of each bone's head and tail |
//! | `targets.offsets` | U32 | `[D + 1]` | entry range of each stored target (D unique targets) |
//! | `targets.indices` | U16 | `[E]` | vertex of each entry |
//! | `targets.deltas` | I16 | `[3, E]` | x, y and z planes of the displacements, units of `delta_unit_m` (0.1 mm, lossless for MakeHuman's 3 decimals of a decimetre) |
//! | `targets.points` | F32 | `[D, P, 3]` | displacement of every joint point by each target (metres) |
//! | `parts.labels` | U8 | `[N]` | part label of every vertex (`AssetInfo::parts`) |
//! | `template.to_full` | U32 | `[M]` | full-mesh vertex of each template vertex |
//! | `template.triangles` | U16 | `[S, 3]` | template triangles (template indices) |
//! | `template.from_full_vertex` | U32 | `[N]` | template vertex each full vertex collapsed into |
//! | `template.from_full_triangle` | U32 | `[N]` | template triangle nearest each full vertex |
//! | `template.from_full_bary` | F32 | `[N, 3]` | barycentric coordinates of that nearest point |
//!
//! Named targets ([`TargetInfo`]) point at stored data by index; identical MakeHuman targets
//! (many height targets are copies) are stored once, and empty ones are dropped.

use std::collections::HashMap;
use std::io::{Read, Write};

use glam::Vec3;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use super::shape::MacroSetting;
use super::skeleton::NUM_BONES;
use super::skinning::Skin;
use super::BodyError;

/// Version of the format this code reads and writes.
pub const ASSET_FORMAT: u32 = 1;
const METADATA_KEY: &str = "deformstream.body";
/// Largest decompressed asset accepted (guards against a corrupt or hostile file).
const MAX_PAYLOAD_BYTES: u64 = 256 << 20;

/// The JSON sidecar stored in the asset's safetensors metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AssetInfo {
    /// [`ASSET_FORMAT`].
    pub format: u32,
    /// Where the data came from.
    pub source: String,
    /// Licence of the data (SPDX id).
    pub licence: String,
    /// Attribution to show beside the data.
    pub attribution: String,
    /// Coordinate-frame convention, in words.
    pub frame: String,
    /// Metres per unit of `targets.deltas`.
    pub delta_unit_m: f32,
    /// Bone names, in tensor order.
    pub bones: Vec<String>,
    /// Parent bone of each bone (`None` for the root).
    pub parents: Vec<Option<u16>>,
    /// Part names, indexed by part label.
    pub parts: Vec<String>,
    /// Macro settings and their piecewise-linear parts.
    pub settings: Vec<MacroSetting>,
    /// Shape targets.
    pub targets: Vec<TargetInfo>,
    /// How the registration template was decimated, in words.
    pub template: String,
}

/// One shape target: its labels and which stored data it uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetInfo {
    /// MakeHuman file stem, e.g. `universal-female-young-maxmuscle-averageweight`.
    pub name: String,
    /// Labels whose weights multiply to the target's weight.
    pub labels: Vec<String>,
    /// Index of the stored data (`targets.offsets` range, `targets.points` row).
    pub data: u32,
}

/// Decoded content of a body asset.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyAsset {
    /// Metadata.
    pub info: AssetInfo,
    /// Unshaped body vertices.
    pub base: Vec<Vec3>,
    /// Body triangles.
    pub triangles: Vec<[u32; 3]>,
    /// Skin weights.
    pub skin: Skin,
    /// Joint points on the unshaped mesh.
    pub points: Vec<Vec3>,
    /// Head point of each bone.
    pub bone_head: Vec<u16>,
    /// Tail point of each bone.
    pub bone_tail: Vec<u16>,
    /// Entry range of each stored target.
    pub target_offsets: Vec<u32>,
    /// Vertex of each target entry.
    pub target_indices: Vec<u16>,
    /// Displacement of each entry, units of `info.delta_unit_m`.
    pub target_deltas: Vec<[i16; 3]>,
    /// Joint-point displacement per stored target (`D × P`, metres).
    pub target_points: Vec<Vec3>,
    /// Part label per vertex.
    pub part_labels: Vec<u8>,
    /// Full-mesh vertex of each template vertex.
    pub template_to_full: Vec<u32>,
    /// Template triangles (template indices).
    pub template_triangles: Vec<[u32; 3]>,
    /// Template vertex each full vertex collapsed into.
    pub from_full_vertex: Vec<u32>,
    /// Nearest template triangle of each full vertex.
    pub from_full_triangle: Vec<u32>,
    /// Barycentric coordinates of that nearest point.
    pub from_full_bary: Vec<[f32; 3]>,
}

fn le_f32(v: impl IntoIterator<Item = f32>) -> Vec<u8> {
    v.into_iter().flat_map(f32::to_le_bytes).collect()
}

fn vec3_bytes(v: &[Vec3]) -> Vec<u8> {
    le_f32(v.iter().flat_map(|p| p.to_array()))
}

fn u16_bytes(v: impl IntoIterator<Item = u32>) -> Result<Vec<u8>, BodyError> {
    let mut out = Vec::new();
    for x in v {
        let x = u16::try_from(x).map_err(|_| BodyError::Asset {
            what: format!("index {x} does not fit the u16 tensor"),
        })?;
        out.extend(x.to_le_bytes());
    }
    Ok(out)
}

impl BodyAsset {
    /// Serialises to the gzip-wrapped safetensors bytes described in the module docs.
    pub fn encode(&self) -> Result<Vec<u8>, BodyError> {
        let payload = self.encode_payload()?;
        let mut gz = flate2::GzBuilder::new()
            .mtime(0)
            .write(Vec::new(), flate2::Compression::best());
        gz.write_all(&payload)
            .and_then(|_| gz.finish())
            .map_err(|e| BodyError::Asset {
                what: format!("compressing: {e}"),
            })
    }

    /// The uncompressed safetensors bytes (deterministic for equal content).
    pub fn encode_payload(&self) -> Result<Vec<u8>, BodyError> {
        let n = self.base.len();
        let tensors: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            ("mesh.base", Dtype::F32, vec![n, 3], vec3_bytes(&self.base)),
            (
                "mesh.triangles",
                Dtype::U16,
                vec![self.triangles.len(), 3],
                u16_bytes(self.triangles.iter().flatten().copied())?,
            ),
            (
                "skin.bones",
                Dtype::U8,
                vec![self.skin.bones.len(), 4],
                self.skin.bones.iter().flatten().copied().collect(),
            ),
            (
                "skin.weights",
                Dtype::F32,
                vec![self.skin.weights.len(), 4],
                le_f32(self.skin.weights.iter().flatten().copied()),
            ),
            (
                "rig.points",
                Dtype::F32,
                vec![self.points.len(), 3],
                vec3_bytes(&self.points),
            ),
            (
                "rig.head",
                Dtype::U16,
                vec![self.bone_head.len()],
                self.bone_head
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "rig.tail",
                Dtype::U16,
                vec![self.bone_tail.len()],
                self.bone_tail
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "targets.offsets",
                Dtype::U32,
                vec![self.target_offsets.len()],
                self.target_offsets
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "targets.indices",
                Dtype::U16,
                vec![self.target_indices.len()],
                self.target_indices
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "targets.deltas",
                Dtype::I16,
                vec![3, self.target_deltas.len()],
                (0..3)
                    .flat_map(|c| {
                        self.target_deltas
                            .iter()
                            .flat_map(move |d| d[c].to_le_bytes())
                    })
                    .collect(),
            ),
            (
                "targets.points",
                Dtype::F32,
                vec![
                    self.target_offsets.len().saturating_sub(1),
                    self.points.len(),
                    3,
                ],
                vec3_bytes(&self.target_points),
            ),
            (
                "parts.labels",
                Dtype::U8,
                vec![self.part_labels.len()],
                self.part_labels.clone(),
            ),
            (
                "template.to_full",
                Dtype::U32,
                vec![self.template_to_full.len()],
                self.template_to_full
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "template.triangles",
                Dtype::U16,
                vec![self.template_triangles.len(), 3],
                u16_bytes(self.template_triangles.iter().flatten().copied())?,
            ),
            (
                "template.from_full_vertex",
                Dtype::U32,
                vec![self.from_full_vertex.len()],
                self.from_full_vertex
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "template.from_full_triangle",
                Dtype::U32,
                vec![self.from_full_triangle.len()],
                self.from_full_triangle
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "template.from_full_bary",
                Dtype::F32,
                vec![self.from_full_bary.len(), 3],
                le_f32(self.from_full_bary.iter().flatten().copied()),
            ),
        ];
        let views = tensors
            .iter()
            .map(|(name, dtype, shape, data)| {
                TensorView::new(*dtype, shape.clone(), data)
                    .map(|v| (*name, v))
                    .map_err(|e| BodyError::Asset {
                        what: format!("tensor {name}: {e}"),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let json = serde_json::to_string(&self.info).map_err(|e| BodyError::Asset {
            what: format!("metadata: {e}"),
        })?;
        let meta = HashMap::from([(METADATA_KEY.to_string(), json)]);
        safetensors::serialize(views, Some(meta)).map_err(|e| BodyError::Asset {
            what: format!("serialising: {e}"),
        })
    }

    /// Decompresses gzip-wrapped asset bytes to the safetensors payload.
    pub fn decompress(bytes: &[u8]) -> Result<Vec<u8>, BodyError> {
        let mut payload = Vec::new();
        flate2::read::GzDecoder::new(bytes)
            .take(MAX_PAYLOAD_BYTES)
            .read_to_end(&mut payload)
            .map_err(|e| BodyError::Asset {
                what: format!("not a gzip stream: {e}"),
            })?;
        Ok(payload)
    }

    /// Decodes and validates gzip-wrapped asset bytes.
    pub fn decode(bytes: &[u8]) -> Result<Self, BodyError> {
        Self::decode_payload(&Self::decompress(bytes)?)
    }

    /// Decodes and validates the safetensors payload.
    pub fn decode_payload(payload: &[u8]) -> Result<Self, BodyError> {
        let bad = |what: String| BodyError::Asset { what };
        let st = SafeTensors::deserialize(payload).map_err(|e| bad(format!("safetensors: {e}")))?;
        let (_, meta) = SafeTensors::read_metadata(payload)
            .map_err(|e| bad(format!("safetensors header: {e}")))?;
        let json = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(METADATA_KEY))
            .ok_or_else(|| bad(format!("no `{METADATA_KEY}` metadata")))?;
        let info: AssetInfo =
            serde_json::from_str(json).map_err(|e| bad(format!("metadata JSON: {e}")))?;
        if info.format != ASSET_FORMAT {
            return Err(bad(format!(
                "format version {}, this build reads {ASSET_FORMAT}",
                info.format
            )));
        }
        let get = |name: &str, dtype: Dtype, cols: Option<usize>| -> Result<Vec<u8>, BodyError> {
            let t = st
                .tensor(name)
                .map_err(|_| bad(format!("missing tensor `{name}`")))?;
            if t.dtype() != dtype {
                return Err(bad(format!(
                    "tensor `{name}`: expected {dtype:?}, found {:?}",
                    t.dtype()
                )));
            }
            let shape = t.shape();
            let ok = match cols {
                None => shape.len() == 1,
                Some(c) => shape.len() == 2 && shape[1] == c,
            };
            if !ok {
                return Err(bad(format!("tensor `{name}`: unexpected shape {shape:?}")));
            }
            Ok(t.data().to_vec())
        };
        let f32s = |b: Vec<u8>| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let u16s = |b: Vec<u8>| -> Vec<u16> {
            b.chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect()
        };
        let u32s = |b: Vec<u8>| -> Vec<u32> {
            b.chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let vec3s = |v: Vec<f32>| -> Vec<Vec3> {
            v.chunks_exact(3)
                .map(|c| Vec3::new(c[0], c[1], c[2]))
                .collect()
        };
        let tris = |v: Vec<u16>| -> Vec<[u32; 3]> {
            v.chunks_exact(3)
                .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
                .collect()
        };

        let base = vec3s(f32s(get("mesh.base", Dtype::F32, Some(3))?));
        let triangles = tris(u16s(get("mesh.triangles", Dtype::U16, Some(3))?));
        let bones: Vec<[u8; 4]> = get("skin.bones", Dtype::U8, Some(4))?
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect();
        let weights: Vec<[f32; 4]> = f32s(get("skin.weights", Dtype::F32, Some(4))?)
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect();
        let points = vec3s(f32s(get("rig.points", Dtype::F32, Some(3))?));
        let bone_head = u16s(get("rig.head", Dtype::U16, None)?);
        let bone_tail = u16s(get("rig.tail", Dtype::U16, None)?);
        let target_offsets = u32s(get("targets.offsets", Dtype::U32, None)?);
        let target_indices = u16s(get("targets.indices", Dtype::U16, None)?);
        let deltas_t = st
            .tensor("targets.deltas")
            .map_err(|_| bad("missing tensor `targets.deltas`".into()))?;
        if deltas_t.dtype() != Dtype::I16 || deltas_t.shape().len() != 2 || deltas_t.shape()[0] != 3
        {
            return Err(bad("tensor `targets.deltas`: expected I16 [3, E]".into()));
        }
        let planes: Vec<i16> = deltas_t
            .data()
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]))
            .collect();
        let e = deltas_t.shape()[1];
        let target_deltas: Vec<[i16; 3]> = (0..e)
            .map(|i| [planes[i], planes[e + i], planes[2 * e + i]])
            .collect();
        let tp = st
            .tensor("targets.points")
            .map_err(|_| bad("missing tensor `targets.points`".into()))?;
        if tp.dtype() != Dtype::F32 || tp.shape().len() != 3 || tp.shape()[2] != 3 {
            return Err(bad("tensor `targets.points`: expected F32 [D, P, 3]".into()));
        }
        let target_points = vec3s(f32s(tp.data().to_vec()));
        let part_labels = get("parts.labels", Dtype::U8, None)?;
        let template_to_full = u32s(get("template.to_full", Dtype::U32, None)?);
        let template_triangles = tris(u16s(get("template.triangles", Dtype::U16, Some(3))?));
        let from_full_vertex = u32s(get("template.from_full_vertex", Dtype::U32, None)?);
        let from_full_triangle = u32s(get("template.from_full_triangle", Dtype::U32, None)?);
        let from_full_bary: Vec<[f32; 3]> =
            f32s(get("template.from_full_bary", Dtype::F32, Some(3))?)
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();

        let asset = Self {
            info,
            base,
            triangles,
            skin: Skin { bones, weights },
            points,
            bone_head,
            bone_tail,
            target_offsets,
            target_indices,
            target_deltas,
            target_points,
            part_labels,
            template_to_full,
            template_triangles,
            from_full_vertex,
            from_full_triangle,
            from_full_bary,
        };
        asset.validate()?;
        Ok(asset)
    }

    /// Checks every index and count against the others, so that later code can index freely.
    pub fn validate(&self) -> Result<(), BodyError> {
        let bad = |what: String| Err(BodyError::Asset { what });
        let n = self.base.len();
        if n == 0 || n > u16::MAX as usize + 1 {
            return bad(format!("{n} body vertices"));
        }
        if self.base.iter().any(|p| !p.is_finite()) {
            return bad("non-finite body vertex".into());
        }
        if self.triangles.iter().flatten().any(|&i| i as usize >= n) {
            return bad("triangle index beyond the vertices".into());
        }
        if self.skin.bones.len() != n || self.skin.weights.len() != n {
            return bad(format!(
                "skin has {} / {} rows for {n} vertices",
                self.skin.bones.len(),
                self.skin.weights.len()
            ));
        }
        if self
            .skin
            .bones
            .iter()
            .flatten()
            .any(|&b| b as usize >= NUM_BONES)
        {
            return bad("skin bone index beyond the rig".into());
        }
        if self
            .skin
            .weights
            .iter()
            .any(|w| w.iter().any(|x| !x.is_finite()) || (w.iter().sum::<f32>() - 1.0).abs() > 1e-3)
        {
            return bad("skin weights not finite or not summing to 1".into());
        }
        if self.info.bones.len() != NUM_BONES
            || self.info.parents.len() != NUM_BONES
            || self.bone_head.len() != NUM_BONES
            || self.bone_tail.len() != NUM_BONES
        {
            return bad(format!("expected {NUM_BONES} bones"));
        }
        let p = self.points.len();
        if self
            .bone_head
            .iter()
            .chain(&self.bone_tail)
            .any(|&i| i as usize >= p)
        {
            return bad("bone joint point beyond `rig.points`".into());
        }
        let d = self.target_offsets.len().saturating_sub(1);
        if self.target_offsets.first() != Some(&0)
            || self.target_offsets.windows(2).any(|w| w[0] > w[1])
            || self.target_offsets.last().map(|&x| x as usize) != Some(self.target_indices.len())
            || self.target_deltas.len() != self.target_indices.len()
        {
            return bad("target offsets do not cover the entries".into());
        }
        if self.target_indices.iter().any(|&i| i as usize >= n) {
            return bad("target entry beyond the vertices".into());
        }
        if self.target_points.len() != d * p || self.target_points.iter().any(|v| !v.is_finite()) {
            return bad("`targets.points` does not match the targets and points".into());
        }
        if self.info.targets.iter().any(|t| t.data as usize >= d) {
            return bad("target refers to missing data".into());
        }
        if self.part_labels.len() != n
            || self
                .part_labels
                .iter()
                .any(|&l| l as usize >= self.info.parts.len())
        {
            return bad("part labels missing or beyond the part names".into());
        }
        let m = self.template_to_full.len();
        if m == 0 || self.template_to_full.iter().any(|&i| i as usize >= n) {
            return bad("template vertices missing or beyond the body".into());
        }
        if self
            .template_triangles
            .iter()
            .flatten()
            .any(|&i| i as usize >= m)
        {
            return bad("template triangle index beyond the template".into());
        }
        let s = self.template_triangles.len();
        if self.from_full_vertex.len() != n
            || self.from_full_triangle.len() != n
            || self.from_full_bary.len() != n
            || self.from_full_vertex.iter().any(|&i| i as usize >= m)
            || self.from_full_triangle.iter().any(|&i| i as usize >= s)
            || self.from_full_bary.iter().flatten().any(|x| !x.is_finite())
        {
            return bad("full → template map does not match the meshes".into());
        }
        Ok(())
    }
}
