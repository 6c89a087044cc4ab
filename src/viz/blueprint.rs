//! The default viewer layout: the 3D scene large on the left (scan, deformed template, nodes,
//! correspondence lines); depth, colour and the time series (latency, residual, iterations and
//! tracking state, fps) stacked on the right. Sent as the application's *default* blueprint, so a user's own
//! layout in the viewer is kept until they reset it.

use super::entities as ent;
use rerun::blueprint::{
    Blueprint, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, TimeSeriesView, Vertical,
};

/// Builds the default blueprint of docs/design.md §7's layout.
pub fn default_blueprint() -> Blueprint {
    // The depth image would also show in 3D as a dense cloud under the pinhole and hide the
    // segmented scan; it has its own 2D view.
    let scene: ContainerLike = Spatial3DView::new("scene")
        .with_origin(format!("/{}", ent::WORLD))
        .with_contents([
            format!("+ /{}/**", ent::WORLD),
            format!("- /{}", ent::DEPTH),
            format!("- /{}", ent::RGB),
        ])
        .into();
    let depth: ContainerLike = Spatial2DView::new("depth")
        .with_origin(format!("/{}", ent::CAMERA))
        .with_contents([format!("/{}", ent::DEPTH)])
        .into();
    let rgb: ContainerLike = Spatial2DView::new("colour")
        .with_origin(format!("/{}", ent::CAMERA))
        .with_contents([format!("/{}", ent::RGB)])
        .into();
    let latency: ContainerLike = TimeSeriesView::new("latency (ms)")
        .with_origin(format!("/{}/latency_ms", ent::METRICS))
        .into();
    let rate: ContainerLike = TimeSeriesView::new("fps")
        .with_origin(format!("/{}", ent::METRICS))
        .with_contents([format!("/{}/fps", ent::METRICS)])
        .into();
    let residual: ContainerLike = TimeSeriesView::new("residual (mm)")
        .with_origin(format!("/{}/residual_mm", ent::METRICS))
        .into();
    let tracking: ContainerLike = TimeSeriesView::new("iterations · tracking state")
        .with_origin(format!("/{}", ent::METRICS))
        .with_contents([
            format!("/{}/iterations", ent::METRICS),
            format!("/{}/tracking_state", ent::METRICS),
        ])
        .into();
    let side: ContainerLike = Vertical::new([depth, rgb, latency, residual, tracking, rate]).into();
    Blueprint::new(Horizontal::new([scene, side]).with_column_shares([3.0, 1.0]))
}
