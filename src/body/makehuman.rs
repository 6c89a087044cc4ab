//! Readers for the MakeHuman (MPFB2) files the body asset is built from: the base mesh OBJ, the
//! vertex groups, the `cmu_mb` rig and weights, `macro.json` and the gzipped shape targets.
//! Everything here stays in MakeHuman's own units (decimetres); `build` converts.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use glam::DVec3;
use serde_json::Value;

use super::shape::{MacroPart, MacroSetting};
use super::BodyError;

fn build_err(path: &Path, what: impl Into<String>) -> BodyError {
    BodyError::Build {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

fn read_text(path: &Path) -> Result<String, BodyError> {
    std::fs::read_to_string(path).map_err(|source| BodyError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn read_json(path: &Path) -> Result<Value, BodyError> {
    serde_json::from_str(&read_text(path)?).map_err(|e| build_err(path, format!("JSON: {e}")))
}

/// The base mesh: every vertex (decimetres) and the quads of the `body` group.
pub struct BaseMesh {
    /// All OBJ vertices (body, helpers, joint cubes).
    pub vertices: Vec<DVec3>,
    /// Faces of group `body`, as vertex indices (quads, possibly triangles).
    pub body_faces: Vec<Vec<u32>>,
}

/// Reads `base.obj`: `v` lines and the faces of group `body`.
pub fn read_obj(path: &Path) -> Result<BaseMesh, BodyError> {
    let file = std::fs::File::open(path).map_err(|source| BodyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut vertices = Vec::new();
    let mut body_faces = Vec::new();
    let mut group = String::new();
    for (ln, line) in BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|source| BodyError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let c: Vec<f64> = it.take(3).filter_map(|t| t.parse().ok()).collect();
                if c.len() != 3 {
                    return Err(build_err(path, format!("line {}: bad vertex", ln + 1)));
                }
                vertices.push(DVec3::new(c[0], c[1], c[2]));
            }
            Some("g") => group = it.next().unwrap_or("").to_string(),
            Some("f") if group == "body" => {
                let mut face = Vec::new();
                for t in it {
                    let idx: i64 = t
                        .split('/')
                        .next()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| build_err(path, format!("line {}: bad face", ln + 1)))?;
                    if idx < 1 {
                        return Err(build_err(
                            path,
                            format!(
                                "line {}: face index {idx} (relative indices unsupported)",
                                ln + 1
                            ),
                        ));
                    }
                    let idx = u32::try_from(idx - 1).map_err(|_| {
                        build_err(path, format!("line {}: face index too large", ln + 1))
                    })?;
                    face.push(idx);
                }
                if face.len() < 3 {
                    return Err(build_err(
                        path,
                        format!("line {}: face with < 3 vertices", ln + 1),
                    ));
                }
                body_faces.push(face);
            }
            _ => {}
        }
    }
    if body_faces.is_empty() {
        return Err(build_err(path, "no faces in group `body`"));
    }
    Ok(BaseMesh {
        vertices,
        body_faces,
    })
}

/// Named vertex groups: inclusive `[start, end]` ranges.
pub fn read_vertex_groups(path: &Path) -> Result<BTreeMap<String, Vec<(u32, u32)>>, BodyError> {
    let v = read_json(path)?;
    let obj = v
        .as_object()
        .ok_or_else(|| build_err(path, "expected an object of groups"))?;
    let mut out = BTreeMap::new();
    for (name, ranges) in obj {
        let list = ranges
            .as_array()
            .ok_or_else(|| build_err(path, format!("group {name}: expected a list of ranges")))?;
        let mut rs = Vec::new();
        for r in list {
            let pair = r.as_array().filter(|a| a.len() == 2).and_then(|a| {
                let f = |v: &Value| v.as_u64().and_then(|x| u32::try_from(x).ok());
                Some((f(&a[0])?, f(&a[1])?))
            });
            rs.push(pair.ok_or_else(|| build_err(path, format!("group {name}: bad range")))?);
        }
        out.insert(name.clone(), rs);
    }
    Ok(out)
}

/// Where a joint point sits: the mean of a joint cube's vertices or of listed vertices.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum PointSpec {
    /// `strategy: CUBE`, named joint cube.
    Cube(String),
    /// `strategy: MEAN`, vertex indices.
    Mean(Vec<u32>),
}

/// One bone of the rig file.
#[derive(Clone, Debug)]
pub struct RigBone {
    /// Parent name (empty for the root).
    pub parent: String,
    /// Head point.
    pub head: PointSpec,
    /// Tail point.
    pub tail: PointSpec,
}

/// Reads `rig.cmu_mb.json`.
pub fn read_rig(path: &Path) -> Result<BTreeMap<String, RigBone>, BodyError> {
    let v = read_json(path)?;
    let obj = v
        .as_object()
        .ok_or_else(|| build_err(path, "expected an object of bones"))?;
    let spec = |name: &str, end: &str, s: &Value| -> Result<PointSpec, BodyError> {
        let what = || build_err(path, format!("bone {name}: bad `{end}`"));
        match s.get("strategy").and_then(Value::as_str) {
            Some("CUBE") => Ok(PointSpec::Cube(
                s.get("cube_name")
                    .and_then(Value::as_str)
                    .ok_or_else(what)?
                    .to_string(),
            )),
            Some("MEAN") => {
                let idx = s
                    .get("vertex_indices")
                    .and_then(Value::as_array)
                    .ok_or_else(what)?
                    .iter()
                    .map(|i| i.as_u64().and_then(|i| u32::try_from(i).ok()))
                    .collect::<Option<Vec<_>>>()
                    .filter(|v| !v.is_empty())
                    .ok_or_else(what)?;
                Ok(PointSpec::Mean(idx))
            }
            other => Err(build_err(
                path,
                format!("bone {name}: `{end}` strategy {other:?}, expected CUBE or MEAN"),
            )),
        }
    };
    let mut out = BTreeMap::new();
    for (name, b) in obj {
        let head = spec(name, "head", b.get("head").unwrap_or(&Value::Null))?;
        let tail = spec(name, "tail", b.get("tail").unwrap_or(&Value::Null))?;
        let parent = b
            .get("parent")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string();
        out.insert(name.clone(), RigBone { parent, head, tail });
    }
    Ok(out)
}

/// Reads `weights.cmu_mb.json`: per bone, `(vertex, weight)` pairs.
pub fn read_weights(path: &Path) -> Result<BTreeMap<String, Vec<(u32, f64)>>, BodyError> {
    let v = read_json(path)?;
    let obj = v
        .get("weights")
        .and_then(Value::as_object)
        .ok_or_else(|| build_err(path, "expected a `weights` object"))?;
    let mut out = BTreeMap::new();
    for (bone, list) in obj {
        let pairs = list
            .as_array()
            .ok_or_else(|| build_err(path, format!("bone {bone}: expected a list")))?
            .iter()
            .map(|p| {
                let a = p.as_array().filter(|a| a.len() == 2)?;
                Some((u32::try_from(a[0].as_u64()?).ok()?, a[1].as_f64()?))
            })
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| build_err(path, format!("bone {bone}: bad [vertex, weight] pair")))?;
        out.insert(bone.clone(), pairs);
    }
    Ok(out)
}

/// Snaps a macro.json breakpoint (padded by about ±0.01) to the nominal multiple of 1/16.
fn snap(x: f64) -> f32 {
    ((x * 16.0).round() / 16.0).clamp(0.0, 1.0) as f32
}

/// Reads `macro.json`'s settings, keeping those in `wanted` (breakpoints snapped, see
/// [`super::shape`]).
pub fn read_macro(path: &Path, wanted: &[&str]) -> Result<Vec<MacroSetting>, BodyError> {
    let v = read_json(path)?;
    let targets = v
        .get("macrotargets")
        .and_then(Value::as_object)
        .ok_or_else(|| build_err(path, "expected `macrotargets`"))?;
    let mut out = Vec::new();
    for &name in wanted {
        let parts = targets
            .get(name)
            .and_then(|s| s.get("parts"))
            .and_then(Value::as_array)
            .ok_or_else(|| build_err(path, format!("setting {name}: missing `parts`")))?;
        let mut ps = Vec::new();
        for p in parts {
            let f = |k: &str| p.get(k).and_then(Value::as_f64);
            let s = |k: &str| p.get(k).and_then(Value::as_str).map(str::to_string);
            match (f("lowest"), f("highest"), s("low"), s("high")) {
                (Some(lo), Some(hi), Some(low), Some(high)) => ps.push(MacroPart {
                    lo: snap(lo),
                    hi: snap(hi),
                    low,
                    high,
                }),
                _ => return Err(build_err(path, format!("setting {name}: bad part"))),
            }
        }
        out.push(MacroSetting {
            name: name.to_string(),
            parts: ps,
        });
    }
    Ok(out)
}

/// A shape target: its file stem and `(vertex, displacement in decimetres)` entries.
pub struct TargetFile {
    /// File stem without `.target.gz`.
    pub name: String,
    /// Entries in file order.
    pub entries: Vec<(u32, DVec3)>,
}

/// Reads one gzipped `vertex dx dy dz` target file.
pub fn read_target(path: &Path) -> Result<TargetFile, BodyError> {
    let file = std::fs::File::open(path).map_err(|source| BodyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let reader = BufReader::new(flate2::read::GzDecoder::new(file));
    let mut entries = Vec::new();
    for (ln, line) in reader.lines().enumerate() {
        let line = line.map_err(|e| build_err(path, format!("line {}: {e}", ln + 1)))?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let idx: Option<u32> = it.next().and_then(|t| t.parse().ok());
        let d: Vec<f64> = it.filter_map(|t| t.parse().ok()).collect();
        match (idx, d.as_slice()) {
            (Some(i), [x, y, z]) => entries.push((i, DVec3::new(*x, *y, *z))),
            _ => {
                return Err(build_err(
                    path,
                    format!("line {}: expected `vertex dx dy dz`", ln + 1),
                ))
            }
        }
    }
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("")
        .trim_end_matches(".target.gz")
        .to_string();
    Ok(TargetFile { name, entries })
}

/// The `*.target.gz` files of a folder, sorted by name (so builds are reproducible).
pub fn list_targets(dir: &Path) -> Result<Vec<PathBuf>, BodyError> {
    let rd = std::fs::read_dir(dir).map_err(|source| BodyError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with(".target.gz"))
        })
        .collect();
    out.sort();
    Ok(out)
}
