//! The true template point of every scan point of a synthetic recording's frame.
//!
//! Two sources, one answer (a test checks they agree on the frames that store both):
//!
//! - **Dense** (frames whose `groundtruth/frames/N.bin.gz` holds the per-pixel
//!   correspondence, frames 0 and 45 of the shipped recordings): a scan point's source pixel
//!   names the full-mesh triangle and barycentric point the sensor saw. When that exact pixel
//!   is not listed (a voxel centroid whose nearest pixel is just off the silhouette) the listed
//!   pixel of its 3×3 neighbourhood whose surface point is nearest the scan point is used.
//! - **Pose** (every frame: the ground truth stores the pose and the camera on all frames):
//!   the ground-truth body (meta's shape, the frame's root translation and bone rotations) is
//!   posed by the same skinning the renderer used and moved into the camera frame; the
//!   nearest posed surface point of each scan point is its truth.
//!
//! [`TruthPolicy::Auto`] (the default of `eval`) takes Dense where stored and Pose elsewhere,
//! so every frame is scored the same way up to the sensor noise (a few millimetres).
//!
//! Either way the truth is a point of the full mesh (triangle + barycentric). It is mapped to
//! the registration template through the template's `full_to_template` map (each full vertex's
//! position on the template's rest mesh, blended with the same weights), and then snapped to
//! the nearest template surface point, whose triangle the geodesic distance starts from.

use super::surface::{LocatorError, SurfaceLocator, SurfacePoint};
use crate::body::{BodyModel, Pose, ShapeParams, ShapedBody, Template};
use crate::geom::TriMesh;
use crate::preprocess::Scan;
use crate::synth::groundtruth::{self, FrameGroundTruth, GroundTruthMeta, GtError};
use glam::Vec3;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Errors of ground-truth evaluation; each names the recording or frame.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Reading the ground-truth files failed.
    #[error(transparent)]
    GroundTruth(#[from] GtError),
    /// The recording has no `groundtruth/` folder.
    #[error("{}: no groundtruth/ folder (only synthetic recordings written by `deformstream synth` carry ground truth)", path.display())]
    NoGroundTruth {
        /// The recording.
        path: PathBuf,
    },
    /// The ground truth does not fit the body asset.
    #[error("{}: {message}", path.display())]
    Mismatch {
        /// The recording.
        path: PathBuf,
        /// What does not fit.
        message: String,
    },
    /// A mesh could not be indexed for nearest-point queries.
    #[error("{what}: {source}")]
    Locator {
        /// Which mesh.
        what: String,
        /// Why.
        source: LocatorError,
    },
    /// A frame could not be read or processed.
    #[error("frame {index} ({name}): {message}")]
    Frame {
        /// Index in the recording.
        index: usize,
        /// Its file.
        name: String,
        /// What failed.
        message: String,
    },
    /// Most frames of the recording show no person: there is nothing to score.
    #[error("{recording}: {empty} of {frames} frames show no person ({criterion}; first: {first}); nothing to score: re-render with the subject in view (synth --framing follow, --distance, --yaw-deg)")]
    NoPerson {
        /// The recording.
        recording: String,
        /// Frames without a person.
        empty: usize,
        /// Frames evaluated.
        frames: usize,
        /// The first few of them.
        first: String,
        /// What counted as no person.
        criterion: String,
    },
    /// The registration could not be set up.
    #[error("registration: {0}")]
    Register(String),
    /// Writing an output (plot, JSON) failed.
    #[error("{}: {message}", path.display())]
    Output {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
}

/// Which ground truth to use for a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TruthPolicy {
    /// Dense per-pixel truth where stored, pose-derived elsewhere.
    #[default]
    Auto,
    /// Only the dense per-pixel truth (frames without it get no truth).
    Dense,
    /// Always derived from the ground-truth pose.
    Pose,
}

/// Where a truth point came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TruthSource {
    /// The per-pixel correspondence of the renderer.
    Dense,
    /// The nearest surface point of the posed ground-truth body.
    Pose,
}

/// The true template point of one scan point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthPoint {
    /// The point on the full ground-truth mesh.
    pub full: SurfacePoint,
    /// Its position on the rest template (template frame, metres).
    pub rest: Vec3,
    /// The nearest template surface point to `rest` (for geodesics).
    pub template: SurfacePoint,
    /// Distance from the scan point to the posed true surface point (sensor noise), metres.
    pub scan_distance: f32,
    /// Which ground truth gave it.
    pub source: TruthSource,
}

/// The truth of every point of one frame's scan.
#[derive(Clone, Debug, Default)]
pub struct FrameTruth {
    /// Frame index.
    pub index: u32,
    /// One entry per scan point; `None` where no truth could be given.
    pub points: Vec<Option<TruthPoint>>,
}

impl FrameTruth {
    /// Points with a truth from the given source.
    pub fn count(&self, source: TruthSource) -> usize {
        self.points
            .iter()
            .filter(|p| p.is_some_and(|t| t.source == source))
            .count()
    }
}

/// The ground truth of one synthetic recording, ready to score frames.
pub struct RecordingTruth {
    root: PathBuf,
    /// `groundtruth/meta.json`.
    pub meta: GroundTruthMeta,
    /// The ground-truth rest mesh (full mesh, the recording's body shape).
    pub rest: TriMesh,
    body: ShapedBody,
    template: Template,
    /// Every full-mesh vertex's position on the template's rest mesh.
    full_on_template: Vec<Vec3>,
    template_locator: SurfaceLocator,
}

impl RecordingTruth {
    /// Reads `recording/groundtruth/` and shapes the body it was rendered from.
    pub fn open(recording: &Path, model: &BodyModel) -> Result<Self, EvalError> {
        let root = recording.to_path_buf();
        if !groundtruth::groundtruth_dir(recording).is_dir() {
            return Err(EvalError::NoGroundTruth { path: root });
        }
        let meta = groundtruth::read_meta(recording)?;
        let rest = groundtruth::read_rest_mesh(recording)?;
        let mismatch = |message: String| EvalError::Mismatch {
            path: root.clone(),
            message,
        };
        // Several people: the rest mesh holds one body per person, in turn; each maps onto
        // the template like a single body (the map goes by vertex, whatever the shape).
        let bodies = meta.people.len().max(1);
        let first_shape = meta.people.first().map_or(&meta.shape, |p| &p.shape);
        let params = ShapeParams::parse(first_shape)
            .map_err(|e| mismatch(format!("shape '{first_shape}' in meta.json: {e}")))?;
        let body = model.shape(&params);
        let (nv, nt) = (body.rest.vertices.len(), body.rest.triangles.len());
        if rest.vertices.len() != nv * bodies || rest.triangles.len() != nt * bodies {
            return Err(mismatch(format!(
                "ground truth has {} vertices / {} triangles, {bodies} bodies of the asset {} / {} (re-render the recording)",
                rest.vertices.len(),
                rest.triangles.len(),
                nv * bodies,
                nt * bodies
            )));
        }
        if let Some(k) =
            meta.people.iter().enumerate().position(|(k, p)| {
                p.vertex_count as usize != nv || p.vertex_start as usize != k * nv
            })
        {
            return Err(mismatch(format!(
                "person {k} of meta.json does not span one body's vertices ({nv} from {})",
                k * nv
            )));
        }
        let template = model.template().clone();
        let one: Vec<Vec3> = template
            .full_to_template
            .iter()
            .map(|tp| {
                template
                    .position(tp, &template.mesh.vertices)
                    .unwrap_or(Vec3::ZERO)
            })
            .collect();
        if one.len() != nv {
            return Err(mismatch(format!(
                "template maps {} full vertices, a body has {nv}",
                one.len()
            )));
        }
        let full_on_template: Vec<Vec3> = (0..bodies).flat_map(|_| one.iter().copied()).collect();
        let template_locator =
            SurfaceLocator::new(&template.mesh).map_err(|source| EvalError::Locator {
                what: "rest template".into(),
                source,
            })?;
        Ok(Self {
            root,
            meta,
            rest,
            body,
            template,
            full_on_template,
            template_locator,
        })
    }

    /// The recording folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The registration template the truth is mapped onto.
    pub fn template(&self) -> &Template {
        &self.template
    }

    /// Number of frames with ground truth.
    pub fn frame_count(&self) -> usize {
        self.meta.frames.len()
    }

    /// Whether frame `index` stores the dense per-pixel correspondence.
    pub fn has_dense(&self, index: u32) -> bool {
        self.meta
            .frames
            .get(index as usize)
            .is_some_and(|f| f.pixels)
    }

    /// Reads frame `index`'s ground-truth file.
    pub fn frame(&self, index: u32) -> Result<FrameGroundTruth, EvalError> {
        let gt = groundtruth::read_frame_gt(&self.root, index)?;
        let mismatch = |message: String| EvalError::Mismatch {
            path: groundtruth::groundtruth_dir(&self.root)
                .join(groundtruth::frame_file_name(index)),
            message,
        };
        let nt = self.rest.triangles.len();
        if let Some(c) = &gt.correspondence {
            if let Some(i) = c.triangles.iter().position(|&t| t as usize >= nt) {
                return Err(mismatch(format!(
                    "pixel correspondence {i} names triangle {} of the rest mesh's {nt}",
                    c.triangles[i]
                )));
            }
        }
        Ok(gt)
    }

    /// Whether several people were rendered together (`people` in meta.json).
    pub fn is_crowd(&self) -> bool {
        !self.meta.people.is_empty()
    }

    /// The person a full-mesh surface point belongs to (0 for one person).
    pub fn person_of(&self, p: &SurfacePoint) -> Option<usize> {
        let v = self.rest.triangles.get(p.triangle as usize)?[0];
        self.meta.person_of(v).map(|(k, _)| k)
    }

    /// The ground-truth body of `gt` posed and moved into the camera frame (full mesh). With
    /// several people only the stored posed vertices give every body (the stored pose is the
    /// first person's): empty on a frame without them.
    pub fn posed_in_camera(&self, gt: &FrameGroundTruth) -> Vec<Vec3> {
        if self.is_crowd() {
            return gt.vertices.as_ref().map_or_else(Vec::new, |v| {
                v.iter()
                    .map(|&p| gt.world_to_camera.transform_point3(p))
                    .collect()
            });
        }
        let pose = Pose {
            root_translation: gt.root_translation,
            rotations: gt.rotations.clone(),
        };
        let mut world = Vec::new();
        self.body.pose_into(&pose, &mut world);
        world
            .iter()
            .map(|&v| gt.world_to_camera.transform_point3(v))
            .collect()
    }

    /// The ground-truth registration template in the camera frame: the posed full mesh at the
    /// template's vertices (what a perfect registration would output).
    pub fn template_in_camera(&self, gt: &FrameGroundTruth) -> Vec<Vec3> {
        let full = self.posed_in_camera(gt);
        let mut out = Vec::new();
        self.template.gather(&full, &mut out);
        out
    }

    /// Rest-template position of a full-mesh surface point.
    pub fn full_point_on_template(&self, p: &SurfacePoint) -> Option<Vec3> {
        p.position(&self.rest.triangles, &self.full_on_template)
    }

    fn make_point(
        &self,
        full: SurfacePoint,
        scan_distance: f32,
        source: TruthSource,
    ) -> Option<TruthPoint> {
        let rest = self.full_point_on_template(&full)?;
        let (template, _) = self.template_locator.nearest(rest)?;
        Some(TruthPoint {
            full,
            rest,
            template,
            scan_distance,
            source,
        })
    }

    /// The truth of every point of `scan`, which must come from frame `index` of this recording.
    pub fn truth(
        &self,
        index: u32,
        scan: &Scan,
        policy: TruthPolicy,
    ) -> Result<FrameTruth, EvalError> {
        let gt = self.frame(index)?;
        self.truth_from(&gt, scan, policy)
    }

    /// As [`Self::truth`], from an already read ground-truth frame.
    pub fn truth_from(
        &self,
        gt: &FrameGroundTruth,
        scan: &Scan,
        policy: TruthPolicy,
    ) -> Result<FrameTruth, EvalError> {
        let use_dense = gt.correspondence.is_some() && policy != TruthPolicy::Pose;
        let posed = self.posed_in_camera(gt);
        let mut points = if use_dense {
            self.dense_truth(gt, scan, &posed)
        } else {
            vec![None; scan.points.len()]
        };
        if policy == TruthPolicy::Pose || (policy == TruthPolicy::Auto && !use_dense) {
            let loc =
                SurfaceLocator::with_vertices(&self.rest.triangles, &posed).map_err(|source| {
                    EvalError::Locator {
                        what: format!("{}: posed body of frame {}", self.root.display(), gt.index),
                        source,
                    }
                })?;
            points = scan
                .points
                .par_iter()
                .map(|&p| {
                    let (sp, d) = loc.nearest(p)?;
                    self.make_point(sp, d, TruthSource::Pose)
                })
                .collect();
        } else if policy == TruthPolicy::Auto {
            // Dense frame: points without a listed pixel fall back to the pose.
            if points.iter().any(Option::is_none) {
                let loc = SurfaceLocator::with_vertices(&self.rest.triangles, &posed).map_err(
                    |source| EvalError::Locator {
                        what: format!("{}: posed body of frame {}", self.root.display(), gt.index),
                        source,
                    },
                )?;
                for (slot, &p) in points.iter_mut().zip(&scan.points) {
                    if slot.is_none() {
                        *slot = loc
                            .nearest(p)
                            .and_then(|(sp, d)| self.make_point(sp, d, TruthSource::Pose));
                    }
                }
            }
        }
        Ok(FrameTruth {
            index: gt.index,
            points,
        })
    }

    fn dense_truth(
        &self,
        gt: &FrameGroundTruth,
        scan: &Scan,
        posed: &[Vec3],
    ) -> Vec<Option<TruthPoint>> {
        let Some(c) = gt.correspondence.as_ref() else {
            return vec![None; scan.points.len()];
        };
        let (w, h) = (c.width as i64, c.height as i64);
        let tris = &self.rest.triangles;
        let lookup = |px: i64| -> Option<usize> {
            let px = u32::try_from(px).ok()?;
            c.pixels.binary_search(&px).ok()
        };
        scan.points
            .par_iter()
            .enumerate()
            .map(|(i, &p)| {
                let px = *scan.pixels.get(i)?;
                if px == u32::MAX || w == 0 {
                    return None;
                }
                let (u, v) = (px as i64 % w, px as i64 / w);
                let mut best: Option<(usize, f32)> = None;
                let candidates: Vec<usize> = match lookup(px as i64) {
                    Some(k) => vec![k],
                    None => (-1..=1)
                        .flat_map(|dv| (-1..=1).map(move |du| (du, dv)))
                        .filter(|&(du, dv)| {
                            let (uu, vv) = (u + du, v + dv);
                            uu >= 0 && vv >= 0 && uu < w && vv < h
                        })
                        .filter_map(|(du, dv)| lookup((v + dv) * w + u + du))
                        .collect(),
                };
                for k in candidates {
                    if let Some(q) = c.surface_point(k, posed, tris) {
                        let d = (q - p).length();
                        if best.is_none_or(|(_, bd)| d < bd) {
                            best = Some((k, d));
                        }
                    }
                }
                let (k, d) = best?;
                let [b1, b2] = c.bary[k];
                let full = SurfacePoint {
                    triangle: c.triangles[k],
                    bary: [1.0 - b1 - b2, b1, b2],
                };
                self.make_point(full, d, TruthSource::Dense)
            })
            .collect()
    }
}
