//! Visualisation: the rerun sink (docs/design.md §7). One recording per run, application id
//! `deformstream`; timelines `frame` (output sequence) and `sensor_time` (the recording's clock).

pub mod blueprint;
pub mod entities;
pub mod registration;
pub mod rerun_sink;

pub use rerun_sink::{RerunSink, ViewerTarget, VizError, VizOptions};
