//! Evaluation against ground truth (docs/design.md §9): the true template point of every scan point
//! of a synthetic recording ([`truth`]), correspondence error on the rest template — Euclidean
//! and geodesic ([`geodesic`]) — residuals and their summaries ([`metrics`]), and PNG plots
//! ([`plots`]). [`surface`] answers nearest-point-on-mesh queries for all of them.
//!
//! The error of a scan point is the distance, on the *rest* template, between the template
//! point the registration matched it to and the template point it truly shows; centimetres
//! for the 1.7 m body. The truth policy is documented in [`truth`].

pub mod geodesic;
pub mod hands;
pub mod metrics;
pub mod people;
pub mod plots;
pub mod report;
pub mod surface;
pub mod truth;

pub use geodesic::{DijkstraScratch, Geodesics};
pub use metrics::{
    error_stats, residual_stats, score_frame, ErrorStats, FrameErrors, ResidualStats,
};
pub use surface::{SurfaceLocator, SurfacePoint};
pub use truth::{EvalError, FrameTruth, RecordingTruth, TruthPoint, TruthPolicy, TruthSource};
