//! Virtual depth sensors: camera presets and the Kinect v1 noise model (docs/design.md §2).
//!
//! The noise model is Nguyen, Izadi & Lovell (2012), measured on a Kinect v1:
//! axial σz(z, θ) = 0.0012 + 0.0019·(z − 0.4)² + 0.0001/√z · θ²/(π/2 − θ)² metres and
//! lateral σL(θ) ≈ 0.8 + 0.035·θ/(π/2 − θ) pixels, θ the angle between the surface normal
//! and the viewing ray. The time-of-flight presets (Kinect v2, Azure Kinect) reuse it as an
//! approximation, without the structured-light effects (projector shadow, disparity steps).

use crate::camera::{CameraConfig, Intrinsics};
use std::f32::consts::FRAC_PI_2;

/// Depth units written by the virtual sensors: millimetres, as the Kinect SDK, OpenNI and raw
/// Kinect dumps store them (each recording's `camera.toml` says so).
pub const DEPTH_SCALE_PER_METRE: f32 = 1000.0;

/// How a sensor measures depth, which decides its systematic artefacts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthPrinciple {
    /// Triangulation against a projected pattern (Kinect v1): depth is quantised in disparity
    /// steps and the projector, `baseline_m` to the camera's +x, casts shadows left of objects.
    StructuredLight {
        /// Projector–camera baseline, metres (Kinect v1: 0.075).
        baseline_m: f32,
        /// Disparity resolution, pixels (Kinect v1: 1/8).
        disparity_step_px: f32,
    },
    /// Time of flight (Kinect v2, Azure Kinect): no shadow, no disparity steps.
    TimeOfFlight,
}

/// Parameters of the virtual sensor's artefacts; [`SensorModel::kinect_v1`] gives the
/// docs/design.md §2 values.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorModel {
    /// Nearest valid depth, metres.
    pub min_depth_m: f32,
    /// Farthest valid depth, metres.
    pub max_depth_m: f32,
    /// Scale of the axial σz (1 = the published Kinect v1 model, 0 = noise-free depth).
    pub axial_noise_scale: f32,
    /// Scale of the lateral σL (1 = published model, 0 = no lateral jitter at edges).
    pub lateral_noise_scale: f32,
    /// Angle between normal and viewing ray (radians) beyond which a pixel starts to drop out.
    pub grazing_start_rad: f32,
    /// Angle beyond which every pixel is invalid.
    pub grazing_max_rad: f32,
    /// Probability that a pixel next to a depth discontinuity is invalid.
    pub edge_dropout: f32,
    /// Relative depth jump (fraction of depth) that counts as a discontinuity.
    pub edge_jump_rel: f32,
    /// Expected number of random hole blobs per 100,000 pixels.
    pub holes_per_100k_px: f32,
    /// Largest hole radius, pixels.
    pub hole_max_radius_px: f32,
    /// Spacing (pixels) of the grid on which the axial noise is drawn, then interpolated
    /// bilinearly at unit variance: structured light finds each disparity by matching a
    /// window of about 9×9 pixels, so its errors are correlated over a few pixels.
    /// 1 = independent per pixel (time of flight).
    pub noise_correlation_px: u32,
    /// Measuring principle and its artefacts.
    pub principle: DepthPrinciple,
}

impl SensorModel {
    /// The Kinect v1 model of docs/design.md §2: valid 0.4–4.5 m, structured light with a 7.5 cm
    /// baseline and 1/8-pixel disparity steps.
    pub fn kinect_v1() -> Self {
        Self {
            min_depth_m: 0.4,
            max_depth_m: 4.5,
            axial_noise_scale: 1.0,
            lateral_noise_scale: 1.0,
            grazing_start_rad: 74f32.to_radians(),
            grazing_max_rad: 85f32.to_radians(),
            edge_dropout: 0.35,
            edge_jump_rel: 0.04,
            holes_per_100k_px: 6.0,
            hole_max_radius_px: 3.0,
            noise_correlation_px: 4,
            principle: DepthPrinciple::StructuredLight {
                baseline_m: 0.075,
                disparity_step_px: 0.125,
            },
        }
    }

    /// A time-of-flight sensor with the given range (Kinect v2, Azure Kinect).
    pub fn time_of_flight(min_depth_m: f32, max_depth_m: f32) -> Self {
        Self {
            min_depth_m,
            max_depth_m,
            noise_correlation_px: 1,
            principle: DepthPrinciple::TimeOfFlight,
            ..Self::kinect_v1()
        }
    }

    /// No noise and no dropouts: the rasterised depth, only range-limited and quantised.
    pub fn ideal(min_depth_m: f32, max_depth_m: f32) -> Self {
        Self {
            min_depth_m,
            max_depth_m,
            axial_noise_scale: 0.0,
            lateral_noise_scale: 0.0,
            grazing_start_rad: FRAC_PI_2,
            grazing_max_rad: FRAC_PI_2,
            edge_dropout: 0.0,
            edge_jump_rel: 0.04,
            holes_per_100k_px: 0.0,
            hole_max_radius_px: 0.0,
            noise_correlation_px: 1,
            principle: DepthPrinciple::TimeOfFlight,
        }
    }

    /// Axial standard deviation σz(z, θ) in metres (docs/design.md §2, Nguyen et al. 2012), times
    /// [`Self::axial_noise_scale`]. θ is clamped below π/2 so the model stays finite.
    #[inline]
    pub fn sigma_z(&self, z: f32, theta: f32) -> f32 {
        let theta = theta.clamp(0.0, FRAC_PI_2 - 1e-3);
        let g = theta / (FRAC_PI_2 - theta);
        let dz = z - 0.4;
        self.axial_noise_scale * (0.0012 + 0.0019 * dz * dz + 0.0001 / z.max(1e-3).sqrt() * g * g)
    }

    /// Lateral standard deviation σL(θ) in pixels (docs/design.md §2), times
    /// [`Self::lateral_noise_scale`].
    #[inline]
    pub fn sigma_lateral_px(&self, theta: f32) -> f32 {
        let theta = theta.clamp(0.0, FRAC_PI_2 - 1e-3);
        self.lateral_noise_scale * (0.8 + 0.035 * theta / (FRAC_PI_2 - theta))
    }
}

/// A named virtual sensor: intrinsics, depth units and artefact model.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorPreset {
    /// Preset name as given on the command line.
    pub name: &'static str,
    /// One-line description for `--help` and errors.
    pub description: &'static str,
    /// Intrinsics and depth scale written to `camera.toml`.
    pub camera: CameraConfig,
    /// Artefact model.
    pub model: SensorModel,
}

/// Names accepted by [`SensorPreset::by_name`].
pub const SENSOR_PRESET_NAMES: &[&str] = &[
    "kinect-v1",
    "kinect-v1-qvga",
    "kinect-v2",
    "azure-nfov-unbinned",
    "azure-nfov-binned",
];

impl SensorPreset {
    /// The default sensor: Kinect v1 at 640×480 (`kinect-v1`).
    pub fn kinect_v1() -> Self {
        Self {
            name: "kinect-v1",
            description: "Kinect v1, 640×480, 525/525/319.5/239.5, structured light, 0.4–4.5 m",
            camera: CameraConfig {
                name: "kinect-v1".to_string(),
                intrinsics: Intrinsics::KINECT_V1,
                depth_scale_per_metre: DEPTH_SCALE_PER_METRE,
            },
            model: SensorModel::kinect_v1(),
        }
    }

    /// Looks a preset up by name (see [`SENSOR_PRESET_NAMES`]).
    pub fn by_name(name: &str) -> Option<Self> {
        let p = |name: &'static str, description: &'static str, i: Intrinsics, model| Self {
            name,
            description,
            camera: CameraConfig {
                name: name.to_string(),
                intrinsics: i,
                depth_scale_per_metre: DEPTH_SCALE_PER_METRE,
            },
            model,
        };
        let intr = |width, height, f, cx, cy| Intrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx,
            cy,
        };
        Some(match name {
            "kinect-v1" => Self::kinect_v1(),
            "kinect-v1-qvga" => p(
                "kinect-v1-qvga",
                "Kinect v1 QVGA mode, 320×240, 262.5/262.5/159.5/119.5, 0.4–4.5 m",
                intr(320, 240, 262.5, 159.5, 119.5),
                SensorModel::kinect_v1(),
            ),
            "kinect-v2" => p(
                "kinect-v2",
                "Kinect v2, 512×424, ≈365/365/256/208, time of flight, 0.5–4.5 m",
                intr(512, 424, 365.0, 256.0, 208.0),
                SensorModel::time_of_flight(0.5, 4.5),
            ),
            // Nominal values from the published fields of view; each device's factory
            // calibration differs by a few pixels.
            "azure-nfov-unbinned" => p(
                "azure-nfov-unbinned",
                "Azure Kinect NFOV unbinned, 640×576, ≈504/504/319.5/287.5, ToF, 0.5–3.86 m",
                intr(640, 576, 504.0, 319.5, 287.5),
                SensorModel::time_of_flight(0.5, 3.86),
            ),
            "azure-nfov-binned" => p(
                "azure-nfov-binned",
                "Azure Kinect NFOV 2×2 binned, 320×288, ≈252/252/159.5/143.5, ToF, 0.5–5.46 m",
                intr(320, 288, 252.0, 159.5, 143.5),
                SensorModel::time_of_flight(0.5, 5.46),
            ),
            _ => return None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigma_z_matches_the_published_model_at_normal_incidence() {
        let m = SensorModel::kinect_v1();
        // At 0.4 m and θ = 0 only the constant term remains.
        assert!((m.sigma_z(0.4, 0.0) - 0.0012).abs() < 1e-7);
        // At 2 m: 0.0012 + 0.0019·1.6² = 0.006064.
        assert!((m.sigma_z(2.0, 0.0) - 0.006064).abs() < 1e-6);
        // Grazing angles only add noise, and σ grows with depth.
        assert!(m.sigma_z(2.0, 1.2) > m.sigma_z(2.0, 0.0));
        assert!(m.sigma_z(3.0, 0.3) > m.sigma_z(1.0, 0.3));
        assert!(m.sigma_z(2.0, std::f32::consts::FRAC_PI_2).is_finite());
        assert!((m.sigma_lateral_px(0.0) - 0.8).abs() < 1e-6);
    }

    #[test]
    fn every_listed_preset_exists_and_is_consistent() {
        for name in SENSOR_PRESET_NAMES {
            let p = SensorPreset::by_name(name).unwrap();
            assert_eq!(p.name, *name);
            let i = p.camera.intrinsics;
            // The principal point sits near the image centre (Kinect v2's is 4 px high).
            assert!((i.cx - i.width as f32 / 2.0).abs() < 5.0, "{name}");
            assert!((i.cy - i.height as f32 / 2.0).abs() < 5.0, "{name}");
            assert!(p.model.min_depth_m < p.model.max_depth_m);
        }
        assert!(SensorPreset::by_name("kinect-v3").is_none());
    }
}
