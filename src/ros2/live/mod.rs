//! Live ROS 2 topics without a ROS install: the node speaks rmw_zenoh's wire (ROS 2's zenoh
//! middleware, `RMW_IMPLEMENTATION=rmw_zenoh_cpp`) through Eclipse's `zenoh` crate.
//!
//! What a stock ROS 2 system (Jazzy or later) sees:
//! - one zenoh session in peer mode, connected to the router that `ros2 run rmw_zenoh_cpp
//!   rmw_zenohd` starts (`tcp/localhost:7447`) or to any peer or router given;
//! - each message a zenoh sample on `<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>`
//!   (the topic without its leading slash, the hash of [`super::type_hash`]), its payload the
//!   CDR message with its 4-byte encapsulation header, its attachment the sequence number,
//!   the send time (ns) and a 16-byte publisher id in zenoh's serialisation format;
//! - a liveliness token for the node (`NN`) and each publisher (`MP`) and subscription
//!   (`MS`) under `@ros2_lv/<domain>/…`, so `ros2 node list` and `ros2 topic list` show it.
//!
//! In: a depth `Image` (16UC1 or 32FC1) or `PointCloud2`, its `CameraInfo`, and optionally
//! a colour `Image` or `CompressedImage`, the type read from each sample's key. Out: the
//! result topics of [`super::record`], the same messages `run --record` writes.
//!
//! The wire format is the one rmw_zenoh's sources on zenoh 1.x describe (its Jazzy and later
//! releases); it is checked here against Eclipse's own Python zenoh, not against a ROS install.

//!
//! `node.rs` is the session and the graph, `listen.rs` the subscriptions that turn messages
//! into frames, `publish.rs` the result topics.

mod listen;
mod node;
mod publish;

pub use node::{GraphEntry, Ros2Node};
pub use publish::{attachment, LiveOutlet, Publisher, Ros2Sink};

/// The endpoint rmw_zenoh's router listens on, which its nodes connect to.
pub const DEFAULT_ROUTER: &str = "tcp/localhost:7447";

/// The liveliness admin space of rmw_zenoh.
pub(super) const ADMIN_SPACE: &str = "@ros2_lv";
/// QoS in a liveliness token, as rmw_zenoh writes it (fields equal to its defaults left
/// empty): reliable, volatile, keep last 10, for the results.
pub(super) const RESULT_QOS: &str = "::,10:,:,:,,";
/// Best effort, keep last 5: the sensor-data profile camera subscribers use.
pub(super) const SENSOR_QOS: &str = "2::,5:,:,:,,";
/// How many colour images wait for their depth image.
pub(super) const COLOR_KEPT: usize = 8;
/// Colour and depth pair when their stamps are this close (as in a bag).
pub(super) const COLOR_PAIR_S: f64 = crate::source::mcap_bag::COLOR_PAIR_S;

/// Errors of the live ROS 2 side.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// The zenoh session could not be configured or opened.
    #[error("ROS 2 (zenoh) session: {0}")]
    Session(String),
    /// A publisher, subscriber or liveliness token could not be declared.
    #[error("ROS 2 topic {topic}: {message}")]
    Declare {
        /// The topic.
        topic: String,
        /// What failed.
        message: String,
    },
}

/// How the node meets the ROS 2 graph.
#[derive(Clone, Debug)]
pub struct Ros2Options {
    /// Endpoints to connect to (routers or peers), e.g. `tcp/localhost:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, for peers that connect to the node.
    pub listen: Vec<String>,
    /// `ROS_DOMAIN_ID`.
    pub domain_id: u32,
    /// The node's name in the graph.
    pub node_name: String,
    /// A zenoh configuration file to start from (rmw_zenoh's `ZENOH_SESSION_CONFIG_URI`).
    pub config_file: Option<std::path::PathBuf>,
}

impl Default for Ros2Options {
    fn default() -> Self {
        Self {
            connect: vec![DEFAULT_ROUTER.into()],
            listen: Vec::new(),
            domain_id: 0,
            node_name: "deformstream".into(),
            config_file: None,
        }
    }
}

/// The topics the node listens to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LiveTopics {
    /// Depth `Image` or `PointCloud2`.
    pub depth: String,
    /// The depth camera's `CameraInfo`.
    pub camera_info: String,
    /// Colour `Image` or `CompressedImage`, if any.
    pub color: Option<String>,
}

impl Default for LiveTopics {
    fn default() -> Self {
        Self {
            depth: super::record::DEPTH_TOPIC.into(),
            camera_info: super::record::CAMERA_INFO_TOPIC.into(),
            color: Some(super::record::COLOR_TOPIC.into()),
        }
    }
}

pub(super) fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// `/a/b` as `a/b` (a zenoh key has no empty chunks).
pub(super) fn strip_slashes(topic: &str) -> &str {
    topic.trim_matches('/')
}

/// A name inside a liveliness key: its slashes as `%`.
pub(super) fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

#[cfg(test)]
mod tests {
    use super::listen::{attachment_sequence, key_type, ListenState};
    use super::*;
    use std::collections::VecDeque;

    #[test]
    fn an_attachment_is_sequence_time_and_a_length_prefixed_id() {
        let a = attachment(7, 1_000_000_001, &[9; 16]);
        assert_eq!(a.len(), 8 + 8 + 1 + 16);
        assert_eq!(attachment_sequence(&a), Some(7));
        assert_eq!(
            i64::from_le_bytes(a[8..16].try_into().unwrap()),
            1_000_000_001
        );
        assert_eq!(a[16], 16);
        assert_eq!(&a[17..], &[9; 16]);
    }

    #[test]
    fn a_depth_message_older_than_the_last_frame_is_refused() {
        let mut state = ListenState {
            camera: None,
            camera_fixed: false,
            colors: VecDeque::new(),
            warned: 0,
            last_stamp: None,
        };
        assert!(state.in_order("/d", 10.0).is_ok());
        assert!(
            state.in_order("/d", 10.0).is_ok(),
            "a repeated frame is taken"
        );
        let e = state.in_order("/d", 9.95).unwrap_err();
        assert!(e.contains("/d") && e.contains("50.0 ms older"), "{e}");
        assert!(state.in_order("/d", 10.1).is_ok());
    }

    #[test]
    fn a_liveliness_key_reads_as_a_graph_entry() {
        let key = "@ros2_lv/0/1f2e/0/11/MP/%/%/camera_driver/%camera%depth%image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_ab/2::,5:,:,:,,";
        assert_eq!(
            GraphEntry::parse(key),
            Some(GraphEntry {
                kind: "publisher",
                topic: "/camera/depth/image_raw".into(),
                msg_type: "sensor_msgs/msg/Image".into(),
                node: "/camera_driver".into(),
                zid: "1f2e".into(),
            })
        );
        assert_eq!(
            GraphEntry::parse("@ros2_lv/0/1f2e/0/0/NN/%/%/camera_driver"),
            None
        );
    }

    #[test]
    fn the_type_is_read_from_a_sample_key() {
        assert_eq!(
            key_type("0/camera/depth/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_ab"),
            "sensor_msgs::msg::dds_::Image_"
        );
        assert_eq!(strip_slashes("/camera/depth/"), "camera/depth");
        assert_eq!(mangle("/camera/depth"), "%camera%depth");
    }
}
