//! TUM RGB-D layout: `rgb.txt` and `depth.txt` (`timestamp path` lines, `#` comments),
//! optionally `associations.txt`; depth PNGs at 5000 units per metre.
//!
//! Without `associations.txt`, RGB and depth are paired the way TUM's `associate.py` does:
//! every (rgb, depth) pair closer than [`MAX_ASSOCIATION_GAP_S`] is a candidate, candidates
//! are taken greedily by increasing time gap, each image used at most once. Depth images
//! that find no RGB partner stay in the recording as depth-only frames (geometry drives
//! tracking) and are counted in a warning.
//!
//! Out-of-order timestamps are a recording-level warning: each list keeps its longest run of
//! strictly increasing timestamps (so one wrong line costs that line, not every line after
//! it) and the entries outside it are dropped and listed in `Recording::warnings`.

use crate::source::{FrameRef, SourceError};
use std::path::{Path, PathBuf};

/// Largest RGB↔depth time gap that still pairs two images (associate.py's default).
pub const MAX_ASSOCIATION_GAP_S: f64 = 0.02;

/// One line of a TUM list file.
#[derive(Clone, Debug, PartialEq)]
pub struct ListEntry {
    /// Timestamp, seconds.
    pub timestamp: f64,
    /// Path relative to the recording root, as written.
    pub file: String,
    /// 1-based line number in the list file.
    pub line: usize,
}

/// Parses a `timestamp path [...]` list. Malformed lines are errors naming file and line;
/// out-of-order entries are dropped with a warning.
pub fn parse_list(
    text: &str,
    path: &Path,
    warnings: &mut Vec<String>,
) -> Result<Vec<ListEntry>, SourceError> {
    let mut out: Vec<ListEntry> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tok = line.split_whitespace();
        let (Some(ts), Some(file)) = (tok.next(), tok.next()) else {
            return Err(parse_err(
                path,
                i + 1,
                format!("expected `timestamp path`, got `{line}`"),
            ));
        };
        let timestamp = parse_ts(ts, path, i + 1)?;
        out.push(ListEntry {
            timestamp,
            file: file.to_string(),
            line: i + 1,
        });
    }
    retain_increasing(
        &mut out,
        |e| e.timestamp,
        |e| {
            warnings.push(format!(
                "{}:{}: timestamp {:.6} is out of order with its neighbours; entry {} dropped",
                path.display(),
                e.line,
                e.timestamp,
                e.file
            ))
        },
    );
    Ok(out)
}

/// Keeps the items whose times form the longest strictly increasing run
/// ([`longest_increasing`]), calling `dropped` on each of the others.
fn retain_increasing<T>(items: &mut Vec<T>, time: impl Fn(&T) -> f64, mut dropped: impl FnMut(&T)) {
    let keep = longest_increasing(&items.iter().map(&time).collect::<Vec<_>>());
    let mut k = keep.into_iter();
    items.retain(|item| {
        let kept = k.next().unwrap_or(true);
        if !kept {
            dropped(item);
        }
        kept
    });
}

/// Which entries form the longest strictly increasing subsequence of `ts`: the most entries
/// a consistent clock can keep, and among those the earliest lines. O(n log n): the length
/// of the longest run starting at each entry (patience sorting from the end), then a greedy
/// pass from the start.
pub fn longest_increasing(ts: &[f64]) -> Vec<bool> {
    let n = ts.len();
    // tails[k]: −(the largest first timestamp of a run of length k + 1 seen so far).
    let mut tails: Vec<f64> = Vec::new();
    let mut run = vec![0usize; n];
    for i in (0..n).rev() {
        let v = -ts[i];
        let k = tails.partition_point(|&x| x < v);
        if k == tails.len() {
            tails.push(v);
        } else {
            tails[k] = v;
        }
        run[i] = k + 1;
    }
    let mut need = tails.len();
    let mut last = f64::NEG_INFINITY;
    let mut keep = vec![false; n];
    for i in 0..n {
        if need > 0 && run[i] == need && ts[i] > last {
            keep[i] = true;
            last = ts[i];
            need -= 1;
        }
    }
    keep
}

fn parse_ts(s: &str, path: &Path, line: usize) -> Result<f64, SourceError> {
    match s.parse::<f64>() {
        Ok(t) if t.is_finite() => Ok(t),
        _ => Err(parse_err(
            path,
            line,
            format!("`{s}` is not a finite timestamp in seconds"),
        )),
    }
}

fn parse_err(path: &Path, line: usize, message: String) -> SourceError {
    SourceError::Parse {
        path: path.to_path_buf(),
        line,
        message,
    }
}

/// Pairs each depth entry with at most one RGB entry (associate.py's greedy rule).
/// Returns, per depth entry, the index of its RGB partner. Both lists must be sorted.
pub fn associate(rgb: &[ListEntry], depth: &[ListEntry], max_gap_s: f64) -> Vec<Option<usize>> {
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (di, d) in depth.iter().enumerate() {
        let lo = rgb.partition_point(|r| r.timestamp < d.timestamp - max_gap_s);
        for (ri, r) in rgb.iter().enumerate().skip(lo) {
            let gap = (r.timestamp - d.timestamp).abs();
            if r.timestamp > d.timestamp + max_gap_s {
                break;
            }
            if gap < max_gap_s {
                candidates.push((gap, ri, di));
            }
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)));
    let mut rgb_used = vec![false; rgb.len()];
    let mut pair = vec![None; depth.len()];
    for (_, ri, di) in candidates {
        if !rgb_used[ri] && pair[di].is_none() {
            rgb_used[ri] = true;
            pair[di] = Some(ri);
        }
    }
    pair
}

/// Lists the frames of a TUM recording rooted at `root`.
pub fn list_frames(root: &Path, warnings: &mut Vec<String>) -> Result<Vec<FrameRef>, SourceError> {
    let read = |name: &str| -> Result<Option<(PathBuf, String)>, SourceError> {
        let p = root.join(name);
        match std::fs::read_to_string(&p) {
            Ok(t) => Ok(Some((p, t))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(SourceError::Io { path: p, source: e }),
        }
    };
    let mut pairs: Vec<(f64, PathBuf, Option<PathBuf>, PathBuf, usize)> = Vec::new();
    if let Some((apath, text)) = read("associations.txt")? {
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let tok: Vec<&str> = line.split_whitespace().collect();
            let [t1, f1, t2, f2, ..] = tok[..] else {
                return Err(parse_err(
                    &apath,
                    i + 1,
                    format!("expected `timestamp rgb timestamp depth`, got `{line}`"),
                ));
            };
            let (t1, t2) = (parse_ts(t1, &apath, i + 1)?, parse_ts(t2, &apath, i + 1)?);
            // associate.py writes the first list given first; `rgb.txt depth.txt` is the
            // usual order, but accept depth-first files too.
            let depth_first = Path::new(f1).components().next().is_some_and(|c| {
                c.as_os_str()
                    .to_string_lossy()
                    .to_ascii_lowercase()
                    .starts_with("depth")
            });
            let (td, fd, fr) = if depth_first {
                (t1, f1, f2)
            } else {
                (t2, f2, f1)
            };
            pairs.push((td, root.join(fd), Some(root.join(fr)), apath.clone(), i + 1));
        }
        retain_increasing(
            &mut pairs,
            |p| p.0,
            |p| {
                warnings.push(format!(
                    "{}:{}: depth timestamp {:.6} is out of order with its neighbours; dropped",
                    apath.display(),
                    p.4,
                    p.0
                ))
            },
        );
    } else {
        let Some((dpath, dtext)) = read("depth.txt")? else {
            return Err(SourceError::UnknownLayout {
                path: root.to_path_buf(),
                why: "TUM layout needs depth.txt or associations.txt".into(),
            });
        };
        let depth = parse_list(&dtext, &dpath, warnings)?;
        let rgb = match read("rgb.txt")? {
            Some((rpath, rtext)) => Some((rpath.clone(), parse_list(&rtext, &rpath, warnings)?)),
            None => None,
        };
        let partner = match &rgb {
            Some((_, r)) => associate(r, &depth, MAX_ASSOCIATION_GAP_S),
            None => vec![None; depth.len()],
        };
        if let Some((rpath, r)) = &rgb {
            let unmatched = partner.iter().filter(|p| p.is_none()).count();
            if unmatched > 0 {
                warnings.push(format!(
                    "{unmatched} of {} depth images have no RGB image in {} within {MAX_ASSOCIATION_GAP_S} s; kept without colour",
                    depth.len(),
                    rpath.display()
                ));
            }
            let unused = r.len().saturating_sub(depth.len() - unmatched);
            if unused > 0 {
                warnings.push(format!(
                    "{unused} RGB images in {} have no depth partner; unused",
                    rpath.display()
                ));
            }
        }
        for (d, p) in depth.iter().zip(partner) {
            let rgb_path = p
                .and_then(|ri| rgb.as_ref().and_then(|(_, r)| r.get(ri)))
                .map(|r| root.join(&r.file));
            pairs.push((
                d.timestamp,
                root.join(&d.file),
                rgb_path,
                dpath.clone(),
                d.line,
            ));
        }
    }
    if pairs.is_empty() {
        return Err(SourceError::Empty {
            path: root.to_path_buf(),
            what: "no frames listed in the TUM index".into(),
        });
    }
    let mut frames = Vec::with_capacity(pairs.len());
    for (index, (timestamp, path, rgb_path, listed_in, line)) in pairs.into_iter().enumerate() {
        for p in std::iter::once(&path).chain(rgb_path.as_ref()) {
            if !p.is_file() {
                warnings.push(format!(
                    "{}:{line}: {} does not exist; that frame will fail to decode",
                    listed_in.display(),
                    p.display()
                ));
            }
        }
        frames.push(FrameRef {
            index,
            timestamp,
            path,
            rgb_path,
        });
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(ts: &[f64]) -> Vec<ListEntry> {
        ts.iter()
            .enumerate()
            .map(|(i, &t)| ListEntry {
                timestamp: t,
                file: format!("{i}.png"),
                line: i + 1,
            })
            .collect()
    }

    #[test]
    fn parses_comments_and_drops_out_of_order_lines() {
        let text = "# color images\n# file: 'x.bag'\n# timestamp filename\n1.0 rgb/1.png\n\n1.5 rgb/2.png extra\n1.2 rgb/3.png\n2.0 rgb/4.png\n";
        let mut w = Vec::new();
        let e = parse_list(text, Path::new("rgb.txt"), &mut w).unwrap();
        assert_eq!(
            e.iter().map(|x| x.file.as_str()).collect::<Vec<_>>(),
            ["rgb/1.png", "rgb/2.png", "rgb/4.png"]
        );
        assert_eq!(e[2].line, 8);
        assert_eq!(w.len(), 1);
        assert!(
            w[0].contains("rgb.txt:7") && w[0].contains("rgb/3.png"),
            "{}",
            w[0]
        );
        let err = parse_list("1.0\n", Path::new("depth.txt"), &mut w).unwrap_err();
        assert!(err.to_string().starts_with("depth.txt:1:"), "{err}");
        assert!(parse_list("nan x.png\n", Path::new("d.txt"), &mut w).is_err());
    }

    #[test]
    fn one_wrong_timestamp_costs_one_line_not_the_rest() {
        // Line 3 jumps a day ahead: keeping it would drop every later line.
        let text = "0.0 d/0.png\n0.033 d/1.png\n100000.0 d/2.png\n0.1 d/3.png\n0.133 d/4.png\n0.166 d/5.png\n";
        let mut w = Vec::new();
        let e = parse_list(text, Path::new("depth.txt"), &mut w).unwrap();
        assert_eq!(
            e.iter().map(|x| x.file.as_str()).collect::<Vec<_>>(),
            ["d/0.png", "d/1.png", "d/3.png", "d/4.png", "d/5.png"]
        );
        assert_eq!(w.len(), 1);
        assert!(
            w[0].contains("depth.txt:3") && w[0].contains("d/2.png"),
            "{}",
            w[0]
        );
        assert_eq!(longest_increasing(&[]), Vec::<bool>::new());
        assert_eq!(longest_increasing(&[3.0, 1.0, 2.0]), [false, true, true]);
        assert_eq!(longest_increasing(&[1.0, 1.0, 2.0]), [true, false, true]);
    }

    #[test]
    fn association_is_greedy_unique_and_gated() {
        // rgb at 0.000, 0.033, 0.066; depth at 0.010 (closest rgb 0.000), 0.030 (0.033),
        // 0.040 (0.033 is taken and closer to 0.030; 0.066 is 0.026 away > 0.02), 0.2 (none).
        let rgb = entries(&[0.0, 0.033, 0.066]);
        let depth = entries(&[0.010, 0.030, 0.040, 0.2]);
        assert_eq!(
            associate(&rgb, &depth, 0.02),
            vec![Some(0), Some(1), None, None]
        );
        // The closest pair wins even when it comes later in the list.
        let rgb = entries(&[1.0]);
        let depth = entries(&[0.985, 0.995]);
        assert_eq!(associate(&rgb, &depth, 0.02), vec![None, Some(0)]);
    }
}
