//! Live ingest: frames arrive over TCP (the [`protocol`] wire format) from a sensor driver or
//! `deformstream send`. The network side runs on tokio; frames enter the pipeline through a
//! drop-oldest queue, so a slow consumer sees the newest frames and the drops are counted.

pub mod protocol;
pub mod server;

pub use server::{serve, LiveError};
