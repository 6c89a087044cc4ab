//! The default viewer layout: the 3D scene large on the left (scan, deformed template, nodes,
//! correspondence lines); depth, colour and the time series (latency, residual, iterations and
//! tracking state, fps) stacked on the right. Sent as the application's *default* blueprint, so a user's own
//! layout in the viewer is kept until they reset it. The 3D view's eye starts at the sensor
//! (see [`send_default_blueprint`]).

use super::entities as ent;
use rerun::blueprint::components::ViewClass;
use rerun::blueprint::{
    Blueprint, BlueprintActivation, ContainerLike, Horizontal, Spatial2DView, Spatial3DView,
    TimeSeriesView, Vertical,
};
use rerun::external::re_log_types::BlueprintActivationCommand;
use rerun::external::re_sdk_types::blueprint::archetypes::{EyeControls3D, ViewBlueprint};
use rerun::log::{Chunk, LogMsg};
use rerun::{EntityPath, RecordingStream, RecordingStreamBuilder, RecordingStreamResult};

/// Where the 3D view's eye starts (the `world` frame is the camera's, RDF): 1.5 m behind and 0.4 m above the
/// sensor, looking along its optical axis at a subject 2.5 m away, the image's up (−Y) up,
/// so the scene opens as the sensor sees it.
pub const EYE_POSITION: [f32; 3] = [0.0, -0.4, -1.5];
/// What the eye looks at.
pub const EYE_LOOK_TARGET: [f32; 3] = [0.0, 0.1, 2.5];
/// The eye's up direction.
pub const EYE_UP: [f32; 3] = [0.0, -1.0, 0.0];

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
            // Several people: each one's series under the one-person path.
            format!("/{}/iterations/people/**", ent::METRICS),
            format!("/{}/tracking_state/people/**", ent::METRICS),
        ])
        .into();
    let side: ContainerLike = Vertical::new([depth, rgb, latency, residual, tracking, rate]).into();
    Blueprint::new(Horizontal::new([scene, side]).with_column_shares([3.0, 1.0]))
}

/// Sends [`default_blueprint`] to `rec` as the application's default (and active) blueprint,
/// with the 3D view's eye at the sensor ([`EYE_POSITION`]).
///
/// rerun 0.36's Rust blueprint builder has no setter for a 3D view's eye (Python's
/// `eye_controls`), so the blueprint is built into memory, the 3D view found by its class,
/// and its `EyeControls3D` property added to the same blueprint store before it is sent.
pub fn send_default_blueprint(rec: &RecordingStream) -> RecordingStreamResult<()> {
    let (msgs, activation) = default_blueprint_messages()?;
    rec.send_blueprint(msgs, activation);
    Ok(())
}

/// The messages of [`send_default_blueprint`]: the blueprint store's, the eye's property
/// among them, and the command that activates it.
pub fn default_blueprint_messages(
) -> RecordingStreamResult<(Vec<LogMsg>, BlueprintActivationCommand)> {
    let (scratch, storage) = RecordingStreamBuilder::new(ent::APP_ID).memory()?;
    default_blueprint().send(
        &scratch,
        BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )?;
    let mut msgs: Vec<LogMsg> = storage
        .take()
        .into_iter()
        .filter(|m| {
            m.store_id().is_blueprint() && !matches!(m, LogMsg::BlueprintActivationCommand(_))
        })
        .collect();
    let blueprint_id = msgs
        .first()
        .map(|m| m.store_id().clone())
        .expect("a blueprint has messages");
    let scene = msgs.iter().find_map(|m| match m {
        LogMsg::ArrowMsg(_, arrow) => Chunk::from_arrow_msg(arrow)
            .ok()
            .filter(is_3d_view)
            .map(|c| c.entity_path().clone()),
        _ => None,
    });
    if let Some(scene) = scene {
        let (eye_rec, eye_storage) = RecordingStreamBuilder::new(ent::APP_ID)
            .recording_id(blueprint_id.recording_id().clone())
            .blueprint()
            .memory()?;
        eye_rec.set_time_sequence("blueprint", 0);
        eye_rec.log(
            eye_controls_path(&scene),
            &EyeControls3D::new()
                .with_position(EYE_POSITION)
                .with_look_target(EYE_LOOK_TARGET)
                .with_eye_up(EYE_UP),
        )?;
        // Its own store announcement repeats the blueprint's: only the data goes along.
        msgs.extend(
            eye_storage
                .take()
                .into_iter()
                .filter(|m| matches!(m, LogMsg::ArrowMsg(..)) && *m.store_id() == blueprint_id),
        );
    } else {
        tracing::warn!("viewer: the default blueprint has no 3D view; its eye is the viewer's");
    }
    let activation = BlueprintActivationCommand {
        blueprint_id,
        make_active: true,
        make_default: true,
    };
    Ok((msgs, activation))
}

/// The entity path of a view's eye property (the view's properties are logged under its
/// blueprint path, one entity per property archetype).
fn eye_controls_path(view: &EntityPath) -> String {
    format!("{view}/EyeControls3D")
}

/// Whether a blueprint chunk declares a 3D view.
fn is_3d_view(chunk: &Chunk) -> bool {
    chunk
        .iter_component::<ViewClass>(ViewBlueprint::descriptor_class_identifier().component)
        .any(|classes| classes.as_slice().iter().any(|c| c.as_str() == "3D"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rerun::components::Position3D;

    /// The eye property lands in the blueprint's own store, under the 3D view (not one of the
    /// 2D or time-series views), at the sensor; the activation names that store.
    #[test]
    fn the_default_blueprint_puts_the_3d_views_eye_at_the_sensor() {
        let (msgs, activation) = default_blueprint_messages().unwrap();
        assert!(activation.make_active && activation.make_default);
        assert!(msgs
            .iter()
            .all(|m| *m.store_id() == activation.blueprint_id));
        let chunks: Vec<Chunk> = msgs
            .iter()
            .filter_map(|m| match m {
                LogMsg::ArrowMsg(_, a) => Chunk::from_arrow_msg(a).ok(),
                _ => None,
            })
            .collect();
        let views: Vec<&EntityPath> = chunks
            .iter()
            .filter(|c| is_3d_view(c))
            .map(|c| c.entity_path())
            .collect();
        assert_eq!(views.len(), 1, "one 3D view: {views:?}");
        let eye_path = eye_controls_path(views[0]);
        let eyes: Vec<&Chunk> = chunks
            .iter()
            .filter(|c| c.entity_path().to_string().ends_with("/EyeControls3D"))
            .collect();
        assert_eq!(eyes.len(), 1);
        assert_eq!(eyes[0].entity_path().to_string(), eye_path);
        let position: Vec<Position3D> = eyes[0]
            .iter_component::<Position3D>(EyeControls3D::descriptor_position().component)
            .flat_map(|p| p.as_slice().to_vec())
            .collect();
        assert_eq!(position, vec![Position3D::from(EYE_POSITION)]);
    }
}
