//! The zenoh session as a ROS 2 node: its liveliness tokens, its publishers and
//! subscriptions, and the graph of the others.

use super::listen::Subscription;
use super::publish::Publisher;
use super::{
    json_list, mangle, strip_slashes, Ros2Error, Ros2Options, ADMIN_SPACE, RESULT_QOS, SENSOR_QOS,
};
use crate::ros2::msgs::MsgType;
use crate::ros2::type_hash::rihs01;
use sha2::{Digest, Sha256};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// A ROS 2 node on rmw_zenoh: one zenoh session and the node's liveliness token.
pub struct Ros2Node {
    pub(super) session: zenoh::Session,
    pub(super) domain_id: u32,
    node_name: String,
    zid: String,
    next_entity: AtomicU32,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Ros2Node {
    /// Opens the session and announces the node.
    pub fn open(opts: &Ros2Options) -> Result<Self, Ros2Error> {
        let err = |e: zenoh::Error| Ros2Error::Session(e.to_string());
        let mut config = match &opts.config_file {
            Some(p) => zenoh::Config::from_file(p)
                .map_err(|e| Ros2Error::Session(format!("{}: {e}", p.display())))?,
            None => zenoh::Config::default(),
        };
        if opts.config_file.is_none() {
            // rmw_zenoh's session defaults: a peer that finds the others through the router.
            config.insert_json5("mode", "\"peer\"").map_err(err)?;
            config
                .insert_json5("scouting/multicast/enabled", "false")
                .map_err(err)?;
            // A frame's clouds (a quarter of a megabyte and more) in the send queue at once:
            // zenoh's default of two 64 KiB batches makes them wait for the socket, and a
            // message behind them that cannot wait (1 ms) is dropped.
            config
                .insert_json5("transport/link/tx/queue/size/data", "16")
                .map_err(err)?;
        }
        if !opts.connect.is_empty() {
            config
                .insert_json5("connect/endpoints", &json_list(&opts.connect))
                .map_err(err)?;
        }
        if !opts.listen.is_empty() {
            config
                .insert_json5("listen/endpoints", &json_list(&opts.listen))
                .map_err(err)?;
        }
        let session = zenoh::open(config).wait().map_err(err)?;
        let zid = session.zid().to_string();
        let key = format!(
            "{ADMIN_SPACE}/{}/{zid}/0/0/NN/%/%/{}",
            opts.domain_id,
            mangle(&opts.node_name)
        );
        let token = session
            .liveliness()
            .declare_token(key)
            .wait()
            .map_err(err)?;
        Ok(Self {
            session,
            domain_id: opts.domain_id,
            node_name: opts.node_name.clone(),
            zid,
            next_entity: AtomicU32::new(1),
            _token: token,
        })
    }

    /// The session's zenoh id, as the graph shows it.
    pub fn zid(&self) -> &str {
        &self.zid
    }

    /// Whether a router or peer is connected.
    pub fn connected(&self) -> bool {
        let info = self.session.info();
        info.routers_zid().wait().next().is_some() || info.peers_zid().wait().next().is_some()
    }

    /// Waits up to `timeout` for a router or peer; says whether one came.
    pub fn wait_connected(&self, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if self.connected() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.connected()
    }

    /// The ROS 2 graph as rmw_zenoh announces it: every publisher and subscription of every
    /// node in the domain (the node's own included), from the liveliness tokens that answer
    /// within `timeout`.
    pub fn graph(&self, timeout: Duration) -> Result<Vec<GraphEntry>, Ros2Error> {
        let replies = self
            .session
            .liveliness()
            .get(format!("{ADMIN_SPACE}/{}/**", self.domain_id))
            .timeout(timeout)
            .wait()
            .map_err(|e| Ros2Error::Session(e.to_string()))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                out.extend(GraphEntry::parse(sample.key_expr().as_str()));
            }
        }
        out.sort_by(|a, b| (&a.topic, &a.kind, &a.node).cmp(&(&b.topic, &b.kind, &b.node)));
        Ok(out)
    }

    /// The key samples of `topic` in type `ty` travel on.
    pub fn topic_key(&self, topic: &str, ty: &MsgType) -> Result<String, Ros2Error> {
        let hash = rihs01(ty).map_err(|message| Ros2Error::Declare {
            topic: topic.into(),
            message,
        })?;
        Ok(format!(
            "{}/{}/{}/{hash}",
            self.domain_id,
            strip_slashes(topic),
            ty.dds_name()
        ))
    }

    /// Announces a publisher (`MP`) or subscription (`MS`) of `topic` in the graph.
    fn entity_token(
        &self,
        kind: &str,
        topic: &str,
        ty: &MsgType,
        qos: &str,
    ) -> Result<(zenoh::liveliness::LivelinessToken, String), Ros2Error> {
        let declare = |message: String| Ros2Error::Declare {
            topic: topic.into(),
            message,
        };
        let hash = rihs01(ty).map_err(declare)?;
        let id = self.next_entity.fetch_add(1, Ordering::Relaxed);
        let key = format!(
            "{ADMIN_SPACE}/{}/{}/0/{id}/{kind}/%/%/{}/{}/{}/{hash}/{qos}",
            self.domain_id,
            self.zid,
            mangle(&self.node_name),
            mangle(&format!("/{}", strip_slashes(topic))),
            ty.dds_name()
        );
        let token = self
            .session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(|e| declare(e.to_string()))?;
        Ok((token, key))
    }

    /// A publisher of `topic` in type `ty`. Small messages (`urgent`: the pose, the tracking
    /// state) go at a higher zenoh priority, in a send queue of their own, so a burst of
    /// clouds never holds them up or gets them dropped.
    pub fn publisher(
        &self,
        topic: &str,
        ty: &MsgType,
        urgent: bool,
    ) -> Result<Publisher, Ros2Error> {
        let key = self.topic_key(topic, ty)?;
        let (token, token_key) = self.entity_token("MP", topic, ty, RESULT_QOS)?;
        let priority = if urgent {
            zenoh::qos::Priority::DataHigh
        } else {
            zenoh::qos::Priority::Data
        };
        let publisher = self
            .session
            .declare_publisher(key)
            .priority(priority)
            .wait()
            .map_err(|e| Ros2Error::Declare {
                topic: topic.into(),
                message: e.to_string(),
            })?;
        // Any 16 bytes that name this publisher alone do; rmw_zenoh hashes its token too.
        let digest = Sha256::digest(token_key.as_bytes());
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&digest[..16]);
        Ok(Publisher {
            topic: topic.into(),
            publisher,
            gid,
            sequence: 0,
            failures: 0,
            _token: token,
        })
    }

    pub(super) fn subscribe(
        &self,
        topic: &str,
        ty: &MsgType,
        kept: usize,
    ) -> Result<Subscription, Ros2Error> {
        let declare = |message: String| Ros2Error::Declare {
            topic: topic.into(),
            message,
        };
        let (token, _) = self.entity_token("MS", topic, ty, SENSOR_QOS)?;
        // Any type and hash: the type is read from each sample's key.
        let key = format!("{}/{}/*/*", self.domain_id, strip_slashes(topic));
        let subscriber = self
            .session
            .declare_subscriber(key)
            .with(zenoh::handlers::RingChannel::new(kept))
            .wait()
            .map_err(|e| declare(e.to_string()))?;
        Ok(Subscription {
            subscriber,
            _token: token,
            last_sequence: None,
            lost: 0,
        })
    }
}

/// A publisher or subscription in the ROS 2 graph.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct GraphEntry {
    /// `publisher` or `subscription`.
    pub kind: &'static str,
    /// The topic, with its leading slash.
    pub topic: String,
    /// `package/msg/Type`.
    pub msg_type: String,
    /// The node's fully qualified name.
    pub node: String,
    /// The zenoh session it lives in.
    pub zid: String,
}

impl GraphEntry {
    /// A liveliness key of rmw_zenoh's (`@ros2_lv/<domain>/<zid>/<nid>/<id>/<MP|MS>/<enclave>/
    /// <namespace>/<node>/<topic>/<type>/<hash>/<qos>`); `None` for nodes and services.
    pub(super) fn parse(key: &str) -> Option<Self> {
        let parts: Vec<&str> = key.split('/').collect();
        if parts.len() < 13 || parts[0] != ADMIN_SPACE {
            return None;
        }
        let kind = match parts[5] {
            "MP" => "publisher",
            "MS" => "subscription",
            _ => return None,
        };
        let demangle = |s: &str| s.replace('%', "/");
        let namespace = demangle(parts[7]);
        let node = format!("{}/{}", namespace.trim_end_matches('/'), demangle(parts[8]));
        // `sensor_msgs::msg::dds_::Image_` as `sensor_msgs/msg/Image`.
        let dds = demangle(parts[10]);
        let msg_type = dds
            .trim_end_matches('_')
            .replace("::dds_::", "/")
            .replace("::", "/");
        Some(Self {
            kind,
            topic: demangle(parts[9]),
            msg_type,
            node,
            zid: parts[2].to_string(),
        })
    }
}
