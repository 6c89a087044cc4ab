//! Redwood / Open3D layout: `depth/NNNNN.png` (16-bit, millimetres) with colour in
//! `color/` (or `image/`, `rgb/`) as JPEG or PNG. Timestamps are synthesised at
//! [`SYNTH_FPS`](crate::source::SYNTH_FPS).
//!
//! Pairing: `rgbd.match` (`depth/x.png color/x.jpg` lines) when present, else by file stem,
//! else by position when both folders hold the same number of images. Depth images without
//! colour stay as depth-only frames, counted in a warning.

use crate::source::{files_with_ext, natural_order, synth_timestamp, FrameRef, SourceError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Names the colour folder may have, in order of preference.
pub const COLOR_DIRS: [&str; 3] = ["color", "image", "rgb"];

/// True when `root` looks like a Redwood recording (it has a `depth/` folder).
pub fn detect(root: &Path) -> bool {
    root.join("depth").is_dir()
}

/// Lists the frames of a Redwood recording.
pub fn list_frames(root: &Path, warnings: &mut Vec<String>) -> Result<Vec<FrameRef>, SourceError> {
    let depth_dir = root.join("depth");
    let mut depth = files_with_ext(&depth_dir, &["png"])?;
    natural_order::sort_paths(&mut depth);
    if depth.is_empty() {
        return Err(SourceError::Empty {
            path: depth_dir,
            what: "no .png depth images".into(),
        });
    }
    let color_dir = COLOR_DIRS.iter().map(|d| root.join(d)).find(|d| d.is_dir());
    let mut color = match &color_dir {
        Some(d) => files_with_ext(d, &["jpg", "jpeg", "png"])?,
        None => Vec::new(),
    };
    natural_order::sort_paths(&mut color);

    let partner: Vec<Option<PathBuf>> = if let Some(m) = read_match_file(root, warnings)? {
        depth.iter().map(|d| m.get(d).cloned()).collect()
    } else {
        let stem = |p: &PathBuf| p.file_stem().map(|s| s.to_string_lossy().into_owned());
        let by_stem: HashMap<String, &PathBuf> =
            color.iter().filter_map(|c| Some((stem(c)?, c))).collect();
        let matched: Vec<Option<PathBuf>> = depth
            .iter()
            .map(|d| stem(d).and_then(|s| by_stem.get(&s)).map(|c| (*c).clone()))
            .collect();
        if matched.iter().all(Option::is_none) && color.len() == depth.len() && !color.is_empty() {
            warnings.push(format!(
                "colour and depth file names differ; paired {} images by position",
                depth.len()
            ));
            color.iter().cloned().map(Some).collect()
        } else {
            matched
        }
    };
    let missing = partner.iter().filter(|p| p.is_none()).count();
    if missing > 0 {
        warnings.push(match &color_dir {
            Some(d) => format!(
                "{missing} of {} depth images have no colour image in {}; kept without colour",
                depth.len(),
                d.display()
            ),
            None => format!(
                "no colour folder ({}); frames are depth-only",
                COLOR_DIRS.join("/")
            ),
        });
    }
    Ok(depth
        .into_iter()
        .zip(partner)
        .enumerate()
        .map(|(index, (path, rgb_path))| FrameRef {
            index,
            timestamp: synth_timestamp(index),
            path,
            rgb_path,
        })
        .collect())
}

/// Reads `rgbd.match` into depth path → colour path, when the file exists.
fn read_match_file(
    root: &Path,
    warnings: &mut Vec<String>,
) -> Result<Option<HashMap<PathBuf, PathBuf>>, SourceError> {
    let p = root.join("rgbd.match");
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(SourceError::Io { path: p, source: e }),
    };
    let mut m = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut t = line.split_whitespace();
        let (Some(d), Some(c)) = (t.next(), t.next()) else {
            return Err(SourceError::Parse {
                path: p,
                line: i + 1,
                message: format!("expected `depth/file color/file`, got `{line}`"),
            });
        };
        let (d, c) = (root.join(d), root.join(c));
        if !c.is_file() {
            warnings.push(format!(
                "{}:{}: {} does not exist; that frame will fail to decode",
                p.display(),
                i + 1,
                c.display()
            ));
        }
        m.insert(d, c);
    }
    Ok(Some(m))
}
