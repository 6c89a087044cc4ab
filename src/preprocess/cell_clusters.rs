//! Euclidean clusters of an unorganised cloud, through a grid of cells.
//!
//! Points are binned into cubic cells of edge `cloud_link_m`; occupied cells that touch
//! (26-neighbourhood) are joined by union-find. Two points in touching cells are at most
//! 2·√3 cells apart and two points closer than one cell always land in touching cells, so
//! this links everything within `cloud_link_m` at O(points) cost instead of a radius search
//! per point.

use super::config::ClusterConfig;
use super::person::{Axes, ClusterStats};
use super::voxel_map::{cell_of, pack, VoxelMap};
use glam::{IVec3, Vec3};

/// Reusable state of the cloud clustering.
#[derive(Clone, Debug, Default)]
pub struct CellClusters {
    map: VoxelMap,
    cells: Vec<IVec3>,
    parent: Vec<u32>,
    /// Root cell → dense cluster index.
    resolved: Vec<u32>,
    /// Cell of each point, then cluster of each point.
    point_label: Vec<u32>,
    /// Per cluster statistics, indexed by cluster.
    pub clusters: Vec<ClusterStats>,
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        parent[x as usize] = parent[p as usize];
        x = p;
    }
    x
}

impl CellClusters {
    /// Clusters `points` (all assumed valid); statistics measured in `axes`.
    pub fn label(&mut self, points: &[Vec3], cfg: &ClusterConfig, axes: &Axes) {
        let inv = 1.0 / cfg.cloud_link_m;
        self.map.reset(points.len());
        self.cells.clear();
        self.point_label.clear();
        for &p in points {
            let c = cell_of(p, inv);
            // The map is sized for one cell per point, so it cannot run full.
            let (idx, new) = self.map.get_or_insert(pack(c)).unwrap_or((0, false));
            if new {
                self.cells.push(c);
            }
            self.point_label.push(idx);
        }
        self.parent.clear();
        self.parent.extend(0..self.cells.len() as u32);
        for (ci, &c) in self.cells.iter().enumerate() {
            // Each touching pair is seen from both sides; half the neighbourhood suffices.
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        if (dz, dy, dx) <= (0, 0, 0) {
                            continue;
                        }
                        if let Some(nj) = self.map.get(pack(c + IVec3::new(dx, dy, dz))) {
                            let ra = find(&mut self.parent, ci as u32);
                            let rb = find(&mut self.parent, nj);
                            if ra != rb {
                                let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
                                self.parent[hi as usize] = lo;
                            }
                        }
                    }
                }
            }
        }
        // Dense cluster index per root cell.
        let resolved = &mut self.resolved;
        resolved.clear();
        resolved.resize(self.cells.len(), u32::MAX);
        let mut next = 0u32;
        for ci in 0..self.cells.len() {
            let r = find(&mut self.parent, ci as u32) as usize;
            if resolved[r] == u32::MAX {
                resolved[r] = next;
                next += 1;
            }
            resolved[ci] = resolved[r];
        }
        self.clusters.clear();
        self.clusters.resize(next as usize, ClusterStats::default());
        for (label, &p) in self.point_label.iter_mut().zip(points) {
            let c = resolved[*label as usize];
            *label = c;
            self.clusters[c as usize].add(p, axes.coords(p));
        }
    }

    /// Cluster of point `i`, valid after [`label`](Self::label).
    pub fn cluster_of(&self, i: usize) -> Option<usize> {
        self.point_label.get(i).map(|&c| c as usize)
    }

    /// The indices (into the clustered points) of every cluster marked in `selected`
    /// (indexed by cluster), into `out` (cleared first), in input order.
    pub fn members(&self, selected: &[bool], out: &mut Vec<u32>) {
        out.clear();
        out.extend(
            self.point_label
                .iter()
                .enumerate()
                .filter(|(_, &l)| selected.get(l as usize).copied().unwrap_or(false))
                .map(|(i, _)| i as u32),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separates_blobs_further_apart_than_the_link() {
        let mut pts = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                pts.push(Vec3::new(i as f32 * 0.02, j as f32 * 0.02, 2.0));
                // 0.3 m behind: its own cluster.
                pts.push(Vec3::new(i as f32 * 0.02, j as f32 * 0.02, 2.3));
            }
        }
        for k in 0..10 {
            // A thin chain linking a third blob to the first at 3 cm spacing.
            pts.push(Vec3::new(0.4 + k as f32 * 0.03, 0.0, 2.0));
        }
        let mut cc = CellClusters::default();
        cc.label(&pts, &ClusterConfig::default(), &Axes::from_up(Vec3::NEG_Y));
        let mut sizes: Vec<usize> = cc.clusters.iter().map(|c| c.count).collect();
        sizes.sort();
        assert_eq!(sizes, vec![400, 410]);
        let mut m = Vec::new();
        let near = cc.clusters.iter().position(|c| c.count == 410).unwrap();
        let mut selected = vec![false; cc.clusters.len()];
        selected[near] = true;
        cc.members(&selected, &mut m);
        assert!(m.iter().all(|&i| pts[i as usize].z == 2.0));
    }
}
