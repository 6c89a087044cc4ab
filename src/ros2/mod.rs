//! ROS 2 interop without a ROS install: CDR encoding of the messages the node publishes
//! ([`cdr`], [`msgs`]) and MCAP recordings of its results ([`record`], `run --record`).

pub mod cdr;
pub mod live;
pub mod msgs;
pub mod record;
pub mod type_hash;

pub use record::{McapSink, Outlet, RecordError, RecordReport, RosResults, Topics};
