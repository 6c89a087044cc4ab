//! The output of preprocessing one frame.

use super::floor::FloorStatus;
use super::plane::Plane;
use glam::Vec3;
use serde::Serialize;

/// The segmented, downsampled person of one frame, camera frame (RDF), metres.
///
/// All per-point vectors have the same length, except `normals` (empty when normals are
/// switched off) and `colors` (`None` without colour input).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// Points (voxel centroids), camera frame, metres.
    pub points: Vec<Vec3>,
    /// Unit normals facing the camera, one per point (empty when switched off).
    pub normals: Vec<Vec3>,
    /// Mean colour of each point's voxel, when the frame had colour.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Source pixel (`v·width + u`) of each point: the pixel nearest its voxel centroid;
    /// `u32::MAX` for unorganised clouds, which have no pixels.
    pub pixels: Vec<u32>,
    /// This frame's floor plane, normal pointing up (toward the camera's side; `d` is the
    /// camera's height above it). `None` when no floor was found.
    pub floor: Option<Plane>,
    /// Counts and timings; says why the scan is empty when it is.
    pub stats: PreprocessStats,
    /// Points of the other people in view (several people are tracked), camera frame: the
    /// registration treats template vertices behind them as hidden, so a person partly
    /// hidden by another is not pulled toward the points of what hides them. Empty for one
    /// person.
    pub occluders: Vec<Vec3>,
}

impl Scan {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when no person was found (see `stats.empty_reason`).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Mean of the points; `None` when empty.
    pub fn centroid(&self) -> Option<Vec3> {
        if self.points.is_empty() {
            return None;
        }
        let sum: glam::DVec3 = self.points.iter().map(|p| p.as_dvec3()).sum();
        Some((sum / self.points.len() as f64).as_vec3())
    }

    /// Axis-aligned bounding box (min, max) in the camera frame; `None` when empty.
    pub fn bbox(&self) -> Option<(Vec3, Vec3)> {
        let first = *self.points.first()?;
        Some(
            self.points
                .iter()
                .fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p))),
        )
    }

    /// Empties the per-point data, keeping the point, normal and pixel allocations.
    pub fn clear(&mut self) {
        self.points.clear();
        self.normals.clear();
        self.pixels.clear();
        self.colors = None;
        self.floor = None;
        self.occluders.clear();
        self.stats = PreprocessStats::default();
    }
}

/// Why a scan came out empty. Not an error: the pipeline reports it and carries on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum EmptyReason {
    /// The frame has no valid measurement at all.
    NoValidPoints,
    /// Measurements exist but none lies within the depth range.
    NothingInRange,
    /// Everything in range was floor.
    OnlyFloor,
    /// No connected cluster has the size and extents of a person.
    NoPerson,
}

impl std::fmt::Display for EmptyReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            EmptyReason::NoValidPoints => "no valid depth",
            EmptyReason::NothingInRange => "nothing within the depth range",
            EmptyReason::OnlyFloor => "only floor within the depth range",
            EmptyReason::NoPerson => "no cluster of person size",
        })
    }
}

/// Wall-clock time of each step, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepTimes {
    /// Floor plane (sampling, tracking or RANSAC).
    pub floor_ms: f32,
    /// Back-projection, range and floor removal of every pixel/point.
    pub backproject_ms: f32,
    /// Connected clusters and the choice of the person.
    pub segment_ms: f32,
    /// Voxel downsampling (all passes) and colours.
    pub downsample_ms: f32,
    /// Normals.
    pub normals_ms: f32,
    /// The whole `process` call.
    pub total_ms: f32,
}

/// What preprocessing found in one frame. For organised input the counts are cells of the
/// processing grid (every `pixel_stride`-th pixel in both directions, so a count times
/// `pixel_stride²` estimates frame pixels); for unorganised clouds they are points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PreprocessStats {
    /// Pixels (or points) in the input.
    pub input: usize,
    /// Step of the processing grid, pixels (1 for unorganised clouds).
    pub pixel_stride: usize,
    /// With a measurement (depth > 0, finite point).
    pub valid: usize,
    /// Of those, within the depth range.
    pub in_range: usize,
    /// Of those, removed as floor (on or below the plane).
    pub floor_points: usize,
    /// How the floor plane was obtained.
    pub floor_status: FloorStatus,
    /// Clusters cut into side-by-side people.
    pub split_clusters: usize,
    /// Connected clusters (after splitting) with at least `cluster.min_points` points.
    pub clusters: usize,
    /// Of those, with the extents of a person.
    pub plausible_clusters: usize,
    /// Smaller clusters added to the person as cut-off body parts (hands in front of the
    /// torso and the like).
    pub attached_clusters: usize,
    /// Points of the person (chosen cluster and attached parts), before downsampling.
    pub person_points: usize,
    /// Points in the scan.
    pub output_points: usize,
    /// Voxel edge of the downsampling, metres (0 when the person was kept whole).
    pub voxel_m: f32,
    /// Voxelisation passes the voxel-size search took.
    pub voxel_passes: usize,
    /// Points whose normal fell back to "facing the camera" (no usable neighbourhood).
    pub normal_fallbacks: usize,
    /// Set when the scan is empty.
    pub empty_reason: Option<EmptyReason>,
    /// Per-step wall-clock times.
    pub times: StepTimes,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centroid_and_bbox() {
        let mut s = Scan::default();
        assert!(s.centroid().is_none() && s.bbox().is_none() && s.is_empty());
        s.points = vec![Vec3::new(0.0, 1.0, 2.0), Vec3::new(1.0, -1.0, 4.0)];
        assert_eq!(s.centroid(), Some(Vec3::new(0.5, 0.0, 3.0)));
        assert_eq!(
            s.bbox(),
            Some((Vec3::new(0.0, -1.0, 2.0), Vec3::new(1.0, 1.0, 4.0)))
        );
        assert_eq!(s.len(), 2);
    }
}
