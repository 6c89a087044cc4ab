//! Parameters of the preprocess stage. Every struct is `#[serde(default, deny_unknown_fields)]`: a TOML
//! `[preprocess]` section (with optional `[preprocess.floor]` / `[preprocess.cluster]`
//! sub-tables) only names what it changes, and a misspelt key is an error.

use super::error::PreprocessError;
use serde::{Deserialize, Serialize};

/// Everything the [`Preprocessor`](super::Preprocessor) needs to know.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessConfig {
    /// Nearest depth kept, metres along the optical axis (Kinect v1 measures from ≈ 0.4 m).
    pub min_depth_m: f32,
    /// Farthest depth kept, metres (Kinect v1's useful range ends at ≈ 4.5 m).
    pub max_depth_m: f32,
    /// Number of points the downsampled person should have; the voxel size is chosen per
    /// frame to hit it.
    pub target_points: usize,
    /// Accepted relative deviation from `target_points` (0.1 = ±10 %) before the voxel
    /// size search stops.
    pub target_tolerance: f32,
    /// Organised input is processed on every n-th pixel in both directions. `"auto"`: chosen
    /// per frame from the previous frame's person: 3 while it would keep 2.5 grid cells per target
    /// point (a person close to the camera), else 2 while it would keep one, else 1 (a
    /// person far away); without history 2 for frames 640 or more pixels wide, else 1.
    #[serde(with = "crate::config::auto")]
    pub pixel_stride: Option<u32>,
    /// Compute per-point normals (oriented toward the camera). Off: `Scan::normals` is empty.
    pub normals: bool,
    /// Organised input: the normal at a pixel is taken from a ring of neighbours this many
    /// pixels away (1 = the 8-neighbourhood; rounded up to whole processing-grid cells).
    /// Larger radii average out depth quantisation.
    pub normal_radius_px: u32,
    /// Unorganised clouds: neighbours used for a PCA normal.
    pub normal_neighbours: usize,
    /// Floor-plane detection and tracking.
    pub floor: FloorConfig,
    /// Person segmentation.
    pub cluster: ClusterConfig,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self {
            min_depth_m: 0.4,
            max_depth_m: 4.5,
            target_points: 3000,
            target_tolerance: 0.1,
            pixel_stride: None,
            normals: true,
            normal_radius_px: 2,
            normal_neighbours: 12,
            floor: FloorConfig::default(),
            cluster: ClusterConfig::default(),
        }
    }
}

/// Floor plane: RANSAC on a subsample, then tracked from frame to frame (the previous
/// plane is re-verified and refined first; RANSAC runs only when it no longer fits).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FloorConfig {
    /// Look for a floor at all.
    pub enabled: bool,
    /// The camera's guess of "up" in the camera frame (RDF: y points down, so up is −y).
    /// Need not be unit length.
    pub up_hint: [f32; 3],
    /// Largest angle between the floor normal and `up_hint`, degrees (camera tilt).
    pub max_tilt_deg: f32,
    /// A point within this distance of a plane hypothesis is an inlier, metres.
    pub inlier_m: f32,
    /// Points closer to the floor than this (or below it) are removed, metres. A little
    /// more than `inlier_m`, so the noisy rim of the floor goes too.
    pub clearance_m: f32,
    /// Nothing can be under a floor: points more than this below a hypothesis count against it,
    /// metres. This is what tells the floor from a table top.
    pub below_margin_m: f32,
    /// Weight of one point below a hypothesis against one inlier in the RANSAC score.
    pub below_penalty: f32,
    /// RANSAC hypotheses per full search.
    pub ransac_iterations: usize,
    /// Organised input: the RANSAC sample takes every n-th pixel in both directions.
    pub sample_stride_px: u32,
    /// Unorganised input: at most this many points go into the RANSAC sample.
    pub sample_points: usize,
    /// Smallest floor accepted, in input points (pixels of an organised frame).
    pub min_inliers: usize,
    /// The floor's inliers must span at least this much along both in-plane directions
    /// (2–98 % quantiles), metres.
    pub min_extent_m: f32,
    /// The tracked plane is kept while it still has this fraction of its previous support.
    pub track_min_fraction: f32,
    /// Largest change of the floor normal accepted by tracking, degrees; beyond it RANSAC
    /// searches afresh.
    pub track_max_turn_deg: f32,
}

impl Default for FloorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            up_hint: [0.0, -1.0, 0.0],
            max_tilt_deg: 45.0,
            inlier_m: 0.02,
            clearance_m: 0.03,
            below_margin_m: 0.05,
            below_penalty: 2.0,
            ransac_iterations: 200,
            sample_stride_px: 8,
            sample_points: 5000,
            min_inliers: 4000,
            min_extent_m: 1.0,
            track_min_fraction: 0.5,
            track_max_turn_deg: 5.0,
        }
    }
}

/// Person segmentation: connected clusters, then the plausible one that is nearest the
/// previous frame's person, else the largest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClusterConfig {
    /// Two neighbouring pixels belong together when their depths differ by less than
    /// `depth_jump_m + depth_jump_per_m2 · z²` metres. The z² term follows Kinect's
    /// disparity quantisation, whose depth step grows with the square of the depth.
    pub depth_jump_m: f32,
    /// See `depth_jump_m`; per square metre of depth.
    pub depth_jump_per_m2: f32,
    /// Unorganised clouds: points closer than this belong together, metres (cell size of
    /// the connectivity grid).
    pub cloud_link_m: f32,
    /// Smallest cluster considered, in input points (pixels of an organised frame).
    pub min_points: usize,
    /// Largest extent along the up axis that still looks like a person, metres.
    pub max_height_m: f32,
    /// Smallest extent along the up axis that still looks like (part of) a person, metres.
    pub min_height_m: f32,
    /// Largest horizontal extent (either horizontal axis) of a person, metres; walls and
    /// furniture runs are longer.
    pub max_width_m: f32,
    /// A cluster whose centroid is this close to the previous frame's person is preferred
    /// over a larger one, metres.
    pub track_gate_m: f32,
    /// Self-occlusion cuts body parts off the body on the pixel grid (hands held in front
    /// of the torso, an arm across it). Smaller clusters whose bounding box comes within
    /// this distance of the person's are added to it, metres; 0 switches attaching off.
    pub attach_gap_m: f32,
    /// Clusters of any size that meet the person on the grid across a depth jump of at most
    /// this much on average are added to it, metres (0: none): an arm across the chest can
    /// cut a close-up in two, a leg stepping toward the camera a side view (gaps measured
    /// 0.32–0.63 m there; a wall or furniture behind the person lies further back).
    pub attach_boundary_gap_m: f32,
    /// Only clusters of at least this many points are attached (smaller ones are mostly
    /// flying pixels along depth edges).
    pub attach_min_points: usize,
    /// Only clusters smaller than this fraction of the person are attached by bounding-box
    /// distance, so a second person standing close by is not.
    pub attach_max_fraction: f32,
    /// Cut clusters holding several people side by side at the valleys of their height
    /// profile (see `preprocess::split`).
    pub split_people: bool,
    /// Only clusters at least this wide are examined for a split, metres.
    pub split_min_width_m: f32,
    /// A valley between two heads must be at least this much lower than both, metres.
    pub split_dip_m: f32,
}

impl ClusterConfig {
    /// The depth difference at depth `z` from which two neighbouring pixels no longer belong
    /// together: `depth_jump_m + depth_jump_per_m2 · z²`.
    #[inline]
    pub fn depth_jump_at(&self, z: f32) -> f32 {
        self.depth_jump_m + self.depth_jump_per_m2 * z * z
    }
}

impl Default for ClusterConfig {
    fn default() -> Self {
        Self {
            depth_jump_m: 0.02,
            depth_jump_per_m2: 0.008,
            cloud_link_m: 0.05,
            min_points: 1500,
            max_height_m: 2.4,
            min_height_m: 0.3,
            max_width_m: 2.0,
            track_gate_m: 0.5,
            attach_gap_m: 0.3,
            attach_boundary_gap_m: 0.7,
            attach_min_points: 150,
            attach_max_fraction: 0.25,
            split_people: true,
            split_min_width_m: 0.7,
            split_dip_m: 0.2,
        }
    }
}

impl PreprocessConfig {
    /// Checks that the numbers make sense together; `process` calls it on every frame.
    pub fn validate(&self) -> Result<(), PreprocessError> {
        let bad = |what: String| Err(PreprocessError::Config { what });
        let finite_pos = |x: f32| x.is_finite() && x > 0.0;
        let non_neg = |x: f32| x.is_finite() && x >= 0.0;
        if !non_neg(self.min_depth_m)
            || !finite_pos(self.max_depth_m)
            || self.min_depth_m >= self.max_depth_m
        {
            return bad(format!(
                "depth range must satisfy 0 ≤ min_depth_m < max_depth_m, got {} .. {}",
                self.min_depth_m, self.max_depth_m
            ));
        }
        if self.target_points == 0 {
            return bad("target_points must be at least 1".into());
        }
        if !finite_pos(self.target_tolerance) {
            return bad(format!(
                "target_tolerance must be > 0, got {}",
                self.target_tolerance
            ));
        }
        if let Some(s) = self.pixel_stride.filter(|s| !(1..=16).contains(s)) {
            return bad(format!("pixel_stride must be \"auto\" or 1 to 16, got {s}"));
        }
        if self.normal_radius_px == 0 || self.normal_neighbours < 3 {
            return bad(format!(
                "normal_radius_px must be ≥ 1 and normal_neighbours ≥ 3, got {} and {}",
                self.normal_radius_px, self.normal_neighbours
            ));
        }
        let f = &self.floor;
        let up = glam::Vec3::from_array(f.up_hint);
        if !up.is_finite() || up.length() < 1e-6 {
            return bad(format!(
                "floor.up_hint must be a non-zero vector, got {:?}",
                f.up_hint
            ));
        }
        use crate::config::{first_out_of_range, Range::*};
        let at_least = |n: f32| Closed(n, f32::INFINITY);
        let floor = [
            ("inlier_m", f.inlier_m, Positive),
            ("clearance_m", f.clearance_m, NonNegative),
            ("below_margin_m", f.below_margin_m, NonNegative),
            ("below_penalty", f.below_penalty, NonNegative),
            ("max_tilt_deg", f.max_tilt_deg, Open(0.0, 90.0)),
            ("track_max_turn_deg", f.track_max_turn_deg, NonNegative),
            ("track_min_fraction", f.track_min_fraction, NonNegative),
            ("min_extent_m", f.min_extent_m, NonNegative),
            ("sample_stride_px", f.sample_stride_px as f32, at_least(1.0)),
            ("sample_points", f.sample_points as f32, at_least(3.0)),
        ];
        if let Some(e) = first_out_of_range("floor.", &floor) {
            return bad(e);
        }
        let c = &self.cluster;
        let cluster = [
            ("depth_jump_m", c.depth_jump_m, NonNegative),
            ("depth_jump_per_m2", c.depth_jump_per_m2, NonNegative),
            ("cloud_link_m", c.cloud_link_m, Positive),
            ("max_height_m", c.max_height_m, Positive),
            (
                "min_height_m",
                c.min_height_m,
                Closed(f32::NEG_INFINITY, c.max_height_m),
            ),
            ("max_width_m", c.max_width_m, Positive),
            ("track_gate_m", c.track_gate_m, NonNegative),
            ("attach_gap_m", c.attach_gap_m, NonNegative),
            (
                "attach_boundary_gap_m",
                c.attach_boundary_gap_m,
                NonNegative,
            ),
            ("attach_max_fraction", c.attach_max_fraction, NonNegative),
            ("split_min_width_m", c.split_min_width_m, NonNegative),
            ("split_dip_m", c.split_dip_m, Positive),
        ];
        if let Some(e) = first_out_of_range("cluster.", &cluster) {
            return bad(e);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_toml_keeps_defaults() {
        let cfg: PreprocessConfig =
            toml::from_str("target_points = 2000\n[floor]\ninlier_m = 0.03\n").unwrap();
        assert_eq!(cfg.target_points, 2000);
        assert_eq!(cfg.floor.inlier_m, 0.03);
        assert_eq!(cfg.floor.clearance_m, FloorConfig::default().clearance_m);
        assert_eq!(cfg.cluster, ClusterConfig::default());
        assert!(cfg.validate().is_ok());
    }

    #[test]
    fn inverted_depth_range_is_rejected() {
        let cfg = PreprocessConfig {
            min_depth_m: 3.0,
            max_depth_m: 1.0,
            ..Default::default()
        };
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("min_depth_m"), "{err}");
    }

    #[test]
    fn bad_floor_and_cluster_values_name_their_key() {
        let mut cfg = PreprocessConfig::default();
        cfg.floor.sample_stride_px = 0;
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("floor.sample_stride_px must be ≥ 1"), "{err}");
        let mut cfg = PreprocessConfig::default();
        cfg.floor.max_tilt_deg = -45.0;
        let err = cfg.validate().unwrap_err().to_string();
        assert!(
            err.contains("floor.max_tilt_deg") && err.contains("-45"),
            "{err}"
        );
        let mut cfg = PreprocessConfig::default();
        cfg.cluster.split_dip_m = f32::NAN;
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("cluster.split_dip_m"), "{err}");
    }

    #[test]
    fn misspelt_keys_are_errors_in_every_section() {
        for text in [
            "target_point = 100\n",
            "[floor]\nenable = false\n",
            "[cluster]\nmin_point = 10\n",
        ] {
            let err = toml::from_str::<PreprocessConfig>(text)
                .unwrap_err()
                .to_string();
            assert!(err.contains("unknown field"), "{text}: {err}");
        }
    }
}
