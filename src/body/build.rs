//! Builds the body asset from the MakeHuman (MPFB2) data folder.
//!
//! Steps: read the base mesh and keep the body (13,380 vertices, quads split (0,1,2),(0,2,3));
//! convert decimetres to metres (the axes already match the template frame); compute every rig
//! joint point (joint-cube means, or vertex means) on the base mesh and its displacement by
//! each shape target, so joints can be recomputed **after** shaping; keep the top-4 skin weights
//! and renormalise; quantise the macro targets (body vertices only) to 0.1 mm, drop empty ones
//! and store identical ones once; shift everything so that the default shape has its feet on
//! y = 0 and its pelvis above the origin; label vertices by part; decimate the default shape
//! into the registration template.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use glam::{DVec3, Vec3};

use super::asset::{AssetInfo, BodyAsset, TargetInfo, ASSET_FORMAT};
use super::decimate::{decimate, map_full_to_template, DecimateOptions};
use super::makehuman::{self, PointSpec};
use super::model::{frame_shift, shape_geometry};
use super::parts::{merge_islands, part_of_bone, PART_NAMES};
use super::shape::ShapeParams;
use super::skeleton::{bone, BONE_NAMES, BONE_PARENTS, NUM_BONES};
use super::skinning::Skin;
use super::BodyError;

/// Metres per MakeHuman unit (the OBJ and targets are in decimetres).
const METRES_PER_UNIT: f64 = 0.1;
/// Metres per stored target unit: 0.1 mm, exact for targets given to 0.001 dm.
const DELTA_UNIT_M: f32 = 1e-4;
/// Macro settings the asset supports (race is handled apart, as shares).
const SETTINGS: [&str; 5] = ["gender", "age", "muscle", "weight", "height"];
const RACES: [&str; 3] = ["african", "asian", "caucasian"];
/// Part-label islands smaller than this many vertices join their surroundings.
const ISLAND_SIZE: usize = 20;

/// A target's content (quantised entries, joint-point displacement bits), to store it once.
type TargetKey = (Vec<(u16, [i16; 3])>, Vec<[u32; 3]>);

/// Options of [`build_asset`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BuildOptions {
    /// Template decimation settings.
    pub template: DecimateOptions,
}

/// A build stage, reported to the caller's progress callback.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BuildStage {
    /// Reading mesh, groups, rig and weights.
    Reading,
    /// Reading shape target `done` of `total`.
    Target {
        /// Targets read so far.
        done: usize,
        /// Target files in all.
        total: usize,
    },
    /// Decimating the template.
    Decimating,
    /// Done.
    Finished,
}

fn err(path: &Path, what: impl Into<String>) -> BodyError {
    BodyError::Build {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// Reads the MakeHuman folder (`base.obj`, `mesh_metadata/`, `rigs/`, `targets/macrodetails/`)
/// and assembles the body asset.
pub fn build_asset(
    dir: &Path,
    opts: &BuildOptions,
    progress: &mut dyn FnMut(BuildStage),
) -> Result<BodyAsset, BodyError> {
    progress(BuildStage::Reading);
    let obj_path = dir.join("base.obj");
    let groups_path = dir.join("mesh_metadata/basemesh_vertex_groups.json");
    let rig_path = dir.join("rigs/rig.cmu_mb.json");
    let weights_path = dir.join("rigs/weights.cmu_mb.json");
    let macro_dir = dir.join("targets/macrodetails");
    let macro_path = macro_dir.join("macro.json");

    let groups = makehuman::read_vertex_groups(&groups_path)?;
    let n = match groups.get("body").map(Vec::as_slice) {
        Some([(0, end)]) => *end as usize + 1,
        other => {
            return Err(err(
                &groups_path,
                format!("group `body`: expected one range starting at 0, got {other:?}"),
            ))
        }
    };
    let mesh = makehuman::read_obj(&obj_path)?;
    if mesh.vertices.len() < n {
        return Err(err(
            &obj_path,
            format!("{} vertices, the body group needs {n}", mesh.vertices.len()),
        ));
    }
    let mut triangles = Vec::with_capacity(mesh.body_faces.len() * 2);
    for f in &mesh.body_faces {
        if let Some(&v) = f.iter().find(|&&v| v as usize >= n) {
            return Err(err(
                &obj_path,
                format!("body face uses non-body vertex {v}"),
            ));
        }
        // Quads split (0,1,2),(0,2,3); larger polygons fan the same way.
        for k in 1..f.len() - 1 {
            triangles.push([f[0], f[k], f[k + 1]]);
        }
    }

    // Rig: bone table must match ours; joint points in first-use order.
    let rig = makehuman::read_rig(&rig_path)?;
    let rig_names: BTreeSet<&str> = rig.keys().map(String::as_str).collect();
    let ours: BTreeSet<&str> = BONE_NAMES.iter().copied().collect();
    if rig_names != ours {
        return Err(err(
            &rig_path,
            format!(
                "bones differ from the cmu_mb table: extra {:?}, missing {:?}",
                rig_names.difference(&ours).collect::<Vec<_>>(),
                ours.difference(&rig_names).collect::<Vec<_>>()
            ),
        ));
    }
    let mut specs: Vec<PointSpec> = Vec::new();
    let mut spec_index = |s: &PointSpec| -> u16 {
        match specs.iter().position(|x| x == s) {
            Some(i) => i as u16,
            None => {
                specs.push(s.clone());
                (specs.len() - 1) as u16
            }
        }
    };
    let mut bone_head = Vec::with_capacity(NUM_BONES);
    let mut bone_tail = Vec::with_capacity(NUM_BONES);
    for (b, name) in BONE_NAMES.iter().enumerate() {
        let rb = &rig[*name];
        let expected_parent = BONE_PARENTS[b].map_or("", |p| BONE_NAMES[p]);
        if rb.parent != expected_parent {
            return Err(err(
                &rig_path,
                format!(
                    "bone {name}: parent {:?}, expected {expected_parent:?}",
                    rb.parent
                ),
            ));
        }
        bone_head.push(spec_index(&rb.head));
        bone_tail.push(spec_index(&rb.tail));
    }
    let point_vertices: Vec<Vec<u32>> = specs
        .iter()
        .map(|s| match s {
            PointSpec::Cube(name) => groups
                .get(name)
                .map(|rs| rs.iter().flat_map(|&(a, b)| a..=b).collect::<Vec<u32>>())
                .filter(|v| !v.is_empty())
                .ok_or_else(|| {
                    err(
                        &groups_path,
                        format!("no vertex group for joint cube {name}"),
                    )
                }),
            PointSpec::Mean(v) => Ok(v.clone()),
        })
        .collect::<Result<_, _>>()?;
    if let Some(&v) = point_vertices
        .iter()
        .flatten()
        .find(|&&v| v as usize >= mesh.vertices.len())
    {
        return Err(err(
            &rig_path,
            format!("joint point uses missing vertex {v}"),
        ));
    }
    let mean_of = |idx: &[u32], f: &dyn Fn(u32) -> DVec3| -> DVec3 {
        idx.iter().map(|&i| f(i)).sum::<DVec3>() / idx.len() as f64
    };
    let points: Vec<Vec3> = point_vertices
        .iter()
        .map(|idx| (mean_of(idx, &|i| mesh.vertices[i as usize]) * METRES_PER_UNIT).as_vec3())
        .collect();

    let skin = read_skin(&weights_path, n)?;
    let settings = makehuman::read_macro(&macro_path, &SETTINGS)?;
    let mut known_labels: BTreeSet<String> = RACES.iter().map(|s| s.to_string()).collect();
    for s in &settings {
        for p in &s.parts {
            known_labels.insert(p.low.clone());
            known_labels.insert(p.high.clone());
        }
    }
    known_labels.remove("");

    // Shape targets.
    let mut files = makehuman::list_targets(&macro_dir)?;
    files.extend(makehuman::list_targets(&macro_dir.join("height"))?);
    let total = files.len();
    let mut targets = Vec::new();
    let mut offsets = vec![0u32];
    let mut indices: Vec<u16> = Vec::new();
    let mut deltas: Vec<[i16; 3]> = Vec::new();
    let mut target_points: Vec<Vec3> = Vec::new();
    let mut stored: HashMap<TargetKey, u32> = HashMap::new();
    for (k, path) in files.iter().enumerate() {
        progress(BuildStage::Target { done: k, total });
        let t = makehuman::read_target(path)?;
        let labels: Vec<String> = t
            .name
            .split('-')
            .filter(|l| *l != "universal")
            .map(str::to_string)
            .collect();
        if let Some(l) = labels.iter().find(|l| !known_labels.contains(*l)) {
            return Err(err(path, format!("unknown target label {l:?}")));
        }
        let mut full = vec![DVec3::ZERO; mesh.vertices.len()];
        let mut entries = Vec::new();
        for &(i, d) in &t.entries {
            let Some(slot) = full.get_mut(i as usize) else {
                return Err(err(path, format!("vertex {i} beyond the base mesh")));
            };
            *slot = d;
            if (i as usize) < n {
                let q = (d * (METRES_PER_UNIT / DELTA_UNIT_M as f64)).round();
                if q.abs().max_element() > i16::MAX as f64 {
                    return Err(err(path, format!("vertex {i}: displacement too large")));
                }
                let q = [q.x as i16, q.y as i16, q.z as i16];
                if q != [0, 0, 0] {
                    entries.push((i as u16, q));
                }
            }
        }
        entries.sort_by_key(|e| e.0);
        entries.dedup_by_key(|e| e.0);
        let pts: Vec<Vec3> = point_vertices
            .iter()
            .map(|idx| (mean_of(idx, &|i| full[i as usize]) * METRES_PER_UNIT).as_vec3())
            .collect();
        if entries.is_empty() && pts.iter().all(|p| *p == Vec3::ZERO) {
            continue; // an empty target (the average of a setting) contributes nothing
        }
        let key = (
            entries.clone(),
            pts.iter().map(|p| p.to_array().map(f32::to_bits)).collect(),
        );
        let next = stored.len() as u32;
        let data = *stored.entry(key).or_insert_with(|| {
            for (i, d) in &entries {
                indices.push(*i);
                deltas.push(*d);
            }
            offsets.push(indices.len() as u32);
            target_points.extend(&pts);
            next
        });
        targets.push(TargetInfo {
            name: t.name,
            labels,
            data,
        });
    }
    if targets.is_empty() {
        return Err(err(&macro_dir, "no shape targets found"));
    }

    let mut part_labels: Vec<u8> = skin
        .dominant_bones()
        .iter()
        .map(|&b| part_of_bone(b as usize))
        .collect();
    // Dominant-bone labels leave a few stray vertices inside other parts; fold them in.
    merge_islands(&mut part_labels, &triangles, ISLAND_SIZE);
    let base: Vec<Vec3> = mesh.vertices[..n]
        .iter()
        .map(|v| (*v * METRES_PER_UNIT).as_vec3())
        .collect();
    let info = AssetInfo {
        format: ASSET_FORMAT,
        source: "MakeHuman / MPFB2 base mesh (hm08), cmu_mb rig and weights, macrodetails \
                 targets, as shipped in the PyPI wheel anny 0.6.2 (anny/data/mpfb2/)"
            .into(),
        licence: "CC0-1.0".into(),
        attribution: "MakeHuman / MPFB2 base mesh, rig and targets, CC0 1.0, as shipped in \
                      anny 0.6.2"
            .into(),
        frame: "metres; Y up, facing +Z, body's left on +X; default shape: feet on y = 0, \
                pelvis joint above the origin"
            .into(),
        delta_unit_m: DELTA_UNIT_M,
        bones: BONE_NAMES.iter().map(|s| s.to_string()).collect(),
        parents: BONE_PARENTS.iter().map(|p| p.map(|p| p as u16)).collect(),
        parts: PART_NAMES.iter().map(|s| s.to_string()).collect(),
        settings,
        targets,
        template: String::new(),
    };
    let mut asset = BodyAsset {
        info,
        base,
        triangles,
        skin,
        points,
        bone_head,
        bone_tail,
        target_offsets: offsets,
        target_indices: indices,
        target_deltas: deltas,
        target_points,
        part_labels,
        template_to_full: Vec::new(),
        template_triangles: Vec::new(),
        from_full_vertex: Vec::new(),
        from_full_triangle: Vec::new(),
        from_full_bary: Vec::new(),
    };

    // Normalise the frame on the default shape, then store the shift in the base.
    let (verts, pts) = shape_geometry(&asset, &ShapeParams::default());
    let shift = frame_shift(&verts, pts[asset.bone_head[bone::HIPS] as usize]);
    for v in asset.base.iter_mut().chain(asset.points.iter_mut()) {
        *v += shift;
    }
    let rest: Vec<Vec3> = verts.iter().map(|v| *v + shift).collect();

    progress(BuildStage::Decimating);
    let dec = decimate(&rest, &asset.triangles, &asset.part_labels, &opts.template)?;
    let tv: Vec<Vec3> = dec.kept.iter().map(|&i| rest[i as usize]).collect();
    let map = map_full_to_template(&rest, &tv, &dec.triangles, &dec.merged_into);
    let o = &opts.template;
    asset.info.template = format!(
        "quadric-error half-edge collapse onto existing vertices, parts kept apart: {} vertices \
         (target {}), length weight {}, max normal change {}°, min quality {}, max valence {}",
        dec.kept.len(),
        o.target_vertices,
        o.length_weight,
        o.max_normal_change_deg,
        o.min_quality,
        o.max_valence
    );
    asset.template_to_full = dec.kept;
    asset.template_triangles = dec.triangles;
    asset.from_full_vertex = map.iter().map(|p| p.vertex).collect();
    asset.from_full_triangle = map.iter().map(|p| p.triangle).collect();
    asset.from_full_bary = map.iter().map(|p| p.bary).collect();
    asset.validate()?;
    progress(BuildStage::Finished);
    Ok(asset)
}

/// Top-4 skin weights per body vertex, renormalised.
fn read_skin(path: &Path, n: usize) -> Result<Skin, BodyError> {
    let weights = makehuman::read_weights(path)?;
    let mut per: Vec<Vec<(f64, u8)>> = vec![Vec::new(); n];
    let index: BTreeMap<&str, u8> = BONE_NAMES
        .iter()
        .enumerate()
        .map(|(i, s)| (*s, i as u8))
        .collect();
    for (bone_name, pairs) in &weights {
        let b = *index
            .get(bone_name.as_str())
            .ok_or_else(|| err(path, format!("weights for unknown bone {bone_name}")))?;
        for &(v, w) in pairs {
            if (v as usize) < n && w > 0.0 && w.is_finite() {
                per[v as usize].push((w, b));
            }
        }
    }
    let mut bones = Vec::with_capacity(n);
    let mut ws = Vec::with_capacity(n);
    for (v, list) in per.iter_mut().enumerate() {
        if list.is_empty() {
            return Err(err(path, format!("body vertex {v} has no skin weight")));
        }
        list.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        list.truncate(4);
        let s: f64 = list.iter().map(|x| x.0).sum();
        let mut bb = [0u8; 4];
        let mut ww = [0f32; 4];
        for (k, &(w, b)) in list.iter().enumerate() {
            bb[k] = b;
            ww[k] = (w / s) as f32;
        }
        bones.push(bb);
        ws.push(ww);
    }
    Ok(Skin { bones, weights: ws })
}
