//! A uniform hash grid over a fixed point set for fixed-radius neighbour queries: the support
//! queries of the basis all use one radius r, so a grid with cell size r answers each query
//! from 27 cells without allocating.

use glam::DVec3;
use std::collections::HashMap;

/// Points bucketed in cubic cells of edge `cell`.
#[derive(Clone, Debug)]
pub(crate) struct PointGrid {
    points: Vec<DVec3>,
    cell: f64,
    /// Cell key → range into `order`.
    cells: HashMap<(i32, i32, i32), (u32, u32)>,
    /// Point indices sorted by cell.
    order: Vec<u32>,
}

impl PointGrid {
    /// Buckets `points` with cell size `cell` (> 0).
    pub(crate) fn new(points: Vec<DVec3>, cell: f64) -> Self {
        let cell = if cell > 0.0 && cell.is_finite() {
            cell
        } else {
            1.0
        };
        let mut keyed: Vec<((i32, i32, i32), u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (Self::key_of(*p, cell), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut cells = HashMap::new();
        let mut order = Vec::with_capacity(keyed.len());
        let mut start = 0usize;
        for (k, (key, idx)) in keyed.iter().enumerate() {
            order.push(*idx);
            let last = k + 1 == keyed.len() || keyed[k + 1].0 != *key;
            if last {
                cells.insert(*key, (start as u32, (k + 1) as u32));
                start = k + 1;
            }
        }
        Self {
            points,
            cell,
            cells,
            order,
        }
    }

    fn key_of(p: DVec3, cell: f64) -> (i32, i32, i32) {
        let f = |v: f64| (v / cell).floor().clamp(i32::MIN as f64, i32::MAX as f64) as i32;
        (f(p.x), f(p.y), f(p.z))
    }

    /// The indexed points.
    pub(crate) fn points(&self) -> &[DVec3] {
        &self.points
    }

    /// Calls `f(index, squared distance)` for every point with ‖p − x‖ < radius
    /// (radius ≤ cell size), in no particular order.
    #[inline]
    pub(crate) fn for_each_within(&self, x: DVec3, radius: f64, mut f: impl FnMut(u32, f64)) {
        let r2 = radius * radius;
        let (cx, cy, cz) = Self::key_of(x, self.cell);
        let reach = ((radius / self.cell).ceil() as i32).max(1);
        for dx in -reach..=reach {
            for dy in -reach..=reach {
                for dz in -reach..=reach {
                    let key = (
                        cx.saturating_add(dx),
                        cy.saturating_add(dy),
                        cz.saturating_add(dz),
                    );
                    if let Some(&(a, b)) = self.cells.get(&key) {
                        for &i in &self.order[a as usize..b as usize] {
                            let d2 = (self.points[i as usize] - x).length_squared();
                            if d2 < r2 {
                                f(i, d2);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Index and squared distance of the nearest point within `radius`, if any.
    pub(crate) fn nearest_within(&self, x: DVec3, radius: f64) -> Option<(u32, f64)> {
        let mut best: Option<(u32, f64)> = None;
        self.for_each_within(x, radius, |i, d2| {
            if best.is_none_or(|(_, b)| d2 < b) {
                best = Some((i, d2));
            }
        });
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_matches_brute_force() {
        let pts: Vec<DVec3> = (0..500)
            .map(|i| {
                let t = i as f64 * 0.618;
                DVec3::new(t.sin() * 2.0, (t * 1.3).cos(), (t * 0.7).sin() - 0.5)
            })
            .collect();
        let grid = PointGrid::new(pts.clone(), 0.3);
        for q in [
            DVec3::ZERO,
            DVec3::new(1.0, 0.5, -0.2),
            DVec3::new(-1.9, -1.0, 0.4),
        ] {
            let mut got = Vec::new();
            grid.for_each_within(q, 0.3, |i, _| got.push(i));
            got.sort();
            let want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&i| (pts[i as usize] - q).length() < 0.3)
                .collect();
            assert_eq!(got, want);
        }
    }
}
