//! The hands check (issue 6's arms bar): where the scan's hands are, where the deformed
//! template's are, and whether they match in the frames with raised arms.

use crate::body::Template;
use crate::deform::geodesic::Entry;
use crate::preprocess::Scan;
use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BinaryHeap;
use std::num::NonZero;

/// Hand positions of one frame (camera frame) and their distances, metres.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct HandsFrame {
    /// Whether the frame counts as arms-raised (a scan hand above the shoulders).
    pub raised: bool,
    /// Distance of the deformed template's left / right hand to the reference hand, metres
    /// (`None` where no reference hand was found).
    pub left_m: Option<f32>,
    /// Right hand.
    pub right_m: Option<f32>,
    /// The reference: `"truth"` (ground-truth posed template) or `"scan"` (the scan's
    /// extremities).
    pub reference: &'static str,
}

impl HandsFrame {
    /// Both reference hands found and each within `tolerance_m` of a deformed hand.
    pub fn matched(&self, tolerance_m: f32) -> bool {
        matches!((self.left_m, self.right_m), (Some(l), Some(r)) if l.max(r) <= tolerance_m)
    }
}

/// Template vertices of the left and right hand (part names containing `hand` and the side).
pub fn hand_vertices(template: &Template) -> [Vec<u32>; 2] {
    let of = |side: &str| -> Vec<u32> {
        let parts: Vec<u16> = template
            .part_names
            .iter()
            .enumerate()
            .filter(|(_, n)| n.contains("hand") && n.contains(side))
            .map(|(i, _)| i as u16)
            .collect();
        (0..template.len() as u32)
            .filter(|&v| parts.contains(&template.part_labels[v as usize]))
            .collect()
    };
    [of("left"), of("right")]
}

fn centroid(vertices: &[Vec3], idx: &[u32]) -> Option<Vec3> {
    if idx.is_empty() {
        return None;
    }
    let s: Vec3 = idx
        .iter()
        .filter_map(|&i| vertices.get(i as usize))
        .copied()
        .sum();
    Some(s / idx.len() as f32)
}

/// Neighbours per scan point in the graph of [`scan_hands`].
const GRAPH_NEIGHBOURS: usize = 8;
/// Longest edge of that graph, metres (a depth jump between a hand held in front of the body
/// and the body is not bridged).
const GRAPH_EDGE_M: f32 = 0.06;
/// Separate parts of the scan joined to the graph at most (the rest stay unreached).
const MAX_BRIDGES: usize = 16;
/// Fewest scan points averaged into one hand.
const HAND_POINTS: usize = 20;
/// How much of the arm's end counts as the hand, metres along the graph (a fist's length).
const HAND_LENGTH_M: f32 = 0.10;

/// The scan's hands as its extremities, the way Skeltrack finds them: geodesic extrema of the
/// scan's surface graph. With `up` the floor normal (else −Y of the camera) and the side axis
/// camera +x made horizontal: the head top is the highest scan point within 12 cm of the
/// centroid sideways and the shoulder point lies 25 cm below it above the centroid. Distances
/// run along a k-nearest-neighbour graph of the scan (8 neighbours, edges up to 6 cm; a part
/// the graph does not reach joins it through its point nearest to it) from the point nearest
/// the shoulder point. For each side, among the points more than 15 cm to that side, the
/// hand is the centroid of the arm's last 10 cm along the graph (at least 20 points): the
/// end of the arm wherever it is bent (a straight-line distance from the torso would pick an
/// elbow held out), and a centroid like the template hand's it is compared with. A hand is *raised* when it is above the shoulder point. (Camera +x is the
/// subject's left when it faces the camera; the caller matches each scan hand to the nearer
/// template hand.)
pub fn scan_hands(scan: &Scan) -> [Option<(Vec3, bool)>; 2] {
    let up = scan
        .floor
        .map_or(-Vec3::Y, |f| f.normal)
        .normalize_or_zero();
    let Some(c) = scan.centroid() else {
        return [None, None];
    };
    let pts = &scan.points;
    let side_axis = (Vec3::X - up * Vec3::X.dot(up)).normalize_or_zero();
    let head_top = pts
        .iter()
        .filter(|p| (**p - c).dot(side_axis).abs() < 0.12)
        .map(|p| (*p - c).dot(up))
        .fold(f32::MIN, f32::max);
    if head_top == f32::MIN || pts.len() < 2 * HAND_POINTS {
        return [None, None];
    }
    let shoulder = c + up * (head_top - 0.25);
    let dist = geodesic_from(pts, shoulder);
    let pick = |sign: f32| -> Option<(Vec3, bool)> {
        let cand: Vec<(f32, Vec3)> = pts
            .iter()
            .zip(&dist)
            .filter(|(p, d)| d.is_finite() && (**p - c).dot(side_axis) * sign > 0.15)
            .map(|(&p, &d)| (d, p))
            .collect();
        if cand.len() < HAND_POINTS {
            return None;
        }
        // The arm's end: the last HAND_LENGTH_M of it along the graph (at least HAND_POINTS
        // points), whose centroid compares with the template hand's vertex centroid.
        let far = cand.iter().map(|x| x.0).fold(f32::MIN, f32::max);
        let mut hand: Vec<(f32, Vec3)> = cand
            .iter()
            .copied()
            .filter(|x| x.0 >= far - HAND_LENGTH_M)
            .collect();
        if hand.len() < HAND_POINTS {
            hand = cand;
            hand.select_nth_unstable_by(HAND_POINTS - 1, |a, b| b.0.total_cmp(&a.0));
            hand.truncate(HAND_POINTS);
        }
        let centre = hand.iter().map(|x| x.1).sum::<Vec3>() / hand.len() as f32;
        Some((centre, (centre - shoulder).dot(up) > 0.0))
    };
    [pick(1.0), pick(-1.0)]
}

/// Graph distances over `points` (k-nearest-neighbour graph, edges up to [`GRAPH_EDGE_M`])
/// from the point nearest `source`, with up to [`MAX_BRIDGES`] unreached parts joined;
/// points still unreached get infinity.
fn geodesic_from(points: &[Vec3], source: Vec3) -> Vec<f32> {
    let mut dist = vec![f32::INFINITY; points.len()];
    let coords: Vec<[f32; 3]> = points.iter().map(|p| p.to_array()).collect();
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(&coords) else {
        return dist;
    };
    let knn = NonZero::new(GRAPH_NEIGHBOURS + 1).expect("non-zero");
    let knn_of: Vec<Vec<(u32, f32)>> = coords
        .par_iter()
        .map(|q| {
            tree.query(q)
                .nearest_n::<SquaredEuclidean<f32>>(knn)
                .execute()
                .into_iter()
                .filter(|n| n.distance > 0.0 && n.distance <= GRAPH_EDGE_M * GRAPH_EDGE_M)
                .map(|n| (n.item, n.distance.sqrt()))
                .collect()
        })
        .collect();
    // The k-nearest relation is not symmetric: walk every edge both ways (each list's own
    // k entries come first; the reversed ones are appended behind them).
    let mut neighbours = knn_of;
    let own: Vec<usize> = neighbours.iter().map(Vec::len).collect();
    for (i, &n) in own.iter().enumerate() {
        for k in 0..n {
            let (j, w) = neighbours[i][k];
            neighbours[j as usize].push((i as u32, w));
        }
    }
    let start = tree
        .query(&source.to_array())
        .nearest_one::<SquaredEuclidean<f32>>()
        .execute()
        .item as usize;
    let mut heap = BinaryHeap::new();
    dist[start] = 0.0;
    heap.push(Entry(0.0, start as u32));
    // Parts the graph does not reach (a hand held in front of the body, separated from it
    // by a depth jump) join through their point nearest to the reached set, one at a time.
    for _ in 0..MAX_BRIDGES {
        while let Some(Entry(d, i)) = heap.pop() {
            if d > dist[i as usize] {
                continue;
            }
            for &(j, w) in &neighbours[i as usize] {
                let nd = d + w;
                if nd < dist[j as usize] {
                    dist[j as usize] = nd;
                    heap.push(Entry(nd, j));
                }
            }
        }
        let reached: Vec<u32> = (0..points.len() as u32)
            .filter(|&i| dist[i as usize].is_finite())
            .collect();
        if reached.len() == points.len() {
            break;
        }
        let rc: Vec<[f32; 3]> = reached.iter().map(|&i| coords[i as usize]).collect();
        let Ok(rt) = ImmutableKdTree::<f32, 3>::new_from_slice(&rc) else {
            break;
        };
        let bridge = (0..points.len())
            .filter(|&u| !dist[u].is_finite())
            .map(|u| {
                let n = rt
                    .query(&coords[u])
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                (u, reached[n.item as usize] as usize, n.distance.sqrt())
            })
            .min_by(|a, b| a.2.total_cmp(&b.2));
        let Some((u, r, d)) = bridge else { break };
        dist[u] = dist[r] + d;
        heap.push(Entry(dist[u], u as u32));
    }
    dist
}

/// The hands check against the scan (no ground truth): the scan's hands ([`scan_hands`]),
/// each matched to the nearer of the deformed template's hands `pred_hands` (camera +x is the
/// subject's left only when it faces the camera, so a turned subject is not penalised).
pub fn scan_hands_check(scan: &Scan, pred_hands: &[Option<Vec3>; 2]) -> HandsFrame {
    let sh = scan_hands(scan);
    let raised = sh.iter().flatten().any(|h| h.1);
    let mut dist = [None, None];
    for (k, s) in sh.iter().enumerate() {
        if let Some((p, _)) = s {
            dist[k] = pred_hands
                .iter()
                .flatten()
                .map(|h| (*h - *p).length())
                .reduce(f32::min);
        }
    }
    HandsFrame {
        raised,
        left_m: dist[0],
        right_m: dist[1],
        reference: "scan",
    }
}

/// The centroids of the two hands' vertices (indices from [`hand_vertices`]) in `vertices`.
pub fn hand_centroids(vertices: &[Vec3], hands: &[Vec<u32>; 2]) -> [Option<Vec3>; 2] {
    [centroid(vertices, &hands[0]), centroid(vertices, &hands[1])]
}
