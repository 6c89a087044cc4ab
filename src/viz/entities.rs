//! Entity paths of the rerun layout (docs/design.md §7), in one place so tests and the viewer agree.

/// Root: static `ViewCoordinates` (RDF, camera-centric).
pub const WORLD: &str = "world";
/// Static `Pinhole` of the depth camera.
pub const CAMERA: &str = "world/camera";
/// Per-frame `DepthImage` (meter = the recording's depth scale).
pub const DEPTH: &str = "world/camera/depth";
/// Per-frame colour `Image`.
pub const RGB: &str = "world/camera/rgb";
/// Per-frame segmented, downsampled scan `Points3D`.
pub const SCAN: &str = "world/scan";
/// The deformed template `Mesh3D`: triangles and correspondence colours logged once (static),
/// vertex positions per frame (partial updates).
pub const TEMPLATE: &str = "world/template";
/// Per-frame deformed node positions `Points3D`.
pub const NODES: &str = "world/nodes";
/// Per-frame `LineStrips3D`: a subsample of scan point → matched template point.
pub const CORRESPONDENCES: &str = "world/correspondences";
/// Several people: one subtree per track id, `world/people/<id>/` with `template`, `scan`,
/// `nodes`, `correspondences` and a labelled `box` in the person's colour; each metric of a
/// person under its one-person path, `metrics/<metric>/people/<id>` (the residual view then
/// shows everyone's).
pub const PEOPLE: &str = "world/people";

/// The entity `part` of person `id` (several people).
pub fn person(id: u32, part: &str) -> String {
    format!("{PEOPLE}/{id}/{part}")
}

/// Tracking-state changes and skipped frames (`TextLog`).
pub const LOG: &str = "log";
/// Per-frame floor plane estimate (a flat box).
pub const FLOOR: &str = "world/floor";
/// Prefix of the per-frame `Scalars` metrics.
pub const METRICS: &str = "metrics";
/// Timeline of output sequence numbers.
pub const TIMELINE_FRAME: &str = "frame";
/// Timeline of sensor timestamps.
pub const TIMELINE_SENSOR: &str = "sensor_time";
/// Application id of every recording we write.
pub const APP_ID: &str = "deformstream";
