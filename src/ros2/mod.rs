//! ROS 2 interop without a ROS install: CDR encoding of the messages the node publishes
//! ([`cdr`], [`msgs`]) and MCAP recordings of its results ([`record`], `run --record`).

pub mod cdr;
pub mod msgs;
pub mod record;

pub use record::{McapSink, RecordError, RecordReport};
