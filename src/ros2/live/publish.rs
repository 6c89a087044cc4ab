//! The result topics: rmw_zenoh's publishers and their attachment.

use super::Ros2Node;
use crate::ros2::msgs::MsgType;
use crate::ros2::record::Outlet;
use std::time::{SystemTime, UNIX_EPOCH};
use zenoh::Wait;

/// rmw_zenoh's attachment: sequence number, send time (ns since the Unix epoch) and the
/// publisher's id as a length-prefixed (LEB128) byte sequence.
pub fn attachment(sequence: i64, time_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend_from_slice(&sequence.to_le_bytes());
    a.extend_from_slice(&time_ns.to_le_bytes());
    a.push(16);
    a.extend_from_slice(gid);
    a
}

/// A publisher of one topic.
pub struct Publisher {
    pub(super) topic: String,
    pub(super) publisher: zenoh::pubsub::Publisher<'static>,
    pub(super) gid: [u8; 16],
    pub(super) sequence: i64,
    pub(super) failures: u64,
    pub(super) _token: zenoh::liveliness::LivelinessToken,
}

impl Publisher {
    /// Sends one CDR message.
    pub fn put(&mut self, message: &[u8]) {
        self.sequence += 1;
        let now_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let r = self
            .publisher
            .put(message.to_vec())
            .attachment(attachment(self.sequence, now_ns, &self.gid))
            .wait();
        if let Err(e) = r {
            self.failures += 1;
            if self.failures <= 3 {
                tracing::warn!("ROS 2 output {}: {e}", self.topic);
            }
        }
    }
}

/// The result topics published live (an [`Outlet`] of [`crate::ros2::record::RosResults`]).
pub struct LiveOutlet {
    node: std::sync::Arc<Ros2Node>,
    publishers: Vec<Publisher>,
    sent: u64,
}

impl LiveOutlet {
    /// Publishes on `node`.
    pub fn new(node: std::sync::Arc<Ros2Node>) -> Self {
        Self {
            node,
            publishers: Vec::new(),
            sent: 0,
        }
    }

    /// Messages that could not be sent.
    pub fn failures(&self) -> u64 {
        self.publishers.iter().map(|p| p.failures).sum()
    }
}

impl Outlet for LiveOutlet {
    fn open(&mut self, topic: &str, ty: &MsgType) -> Result<u16, String> {
        // Clouds and meshes are bulky; the pose and the diagnostics are not.
        let bulky = [
            crate::ros2::msgs::POINT_CLOUD2_TYPE.name,
            crate::ros2::msgs::MARKER_TYPE.name,
        ];
        let urgent = !bulky.contains(&ty.name);
        let p = self
            .node
            .publisher(topic, ty, urgent)
            .map_err(|e| e.to_string())?;
        self.publishers.push(p);
        Ok((self.publishers.len() - 1) as u16)
    }

    fn send(&mut self, topic: u16, _stamp_s: f64, message: Vec<u8>) -> Vec<u8> {
        if let Some(p) = self.publishers.get_mut(topic as usize) {
            p.put(&message);
            self.sent += 1;
        }
        message
    }

    fn sent(&self) -> u64 {
        self.sent
    }
}

/// The results published live on the ROS 2 graph.
pub type Ros2Sink = crate::ros2::record::RosResults<LiveOutlet>;
