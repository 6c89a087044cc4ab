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

use super::msgs::{
    decode_camera_info, decode_compressed_image, decode_image, decode_point_cloud2, MsgType,
    CAMERA_INFO_TYPE, IMAGE_TYPE,
};
use super::record::Outlet;
use super::type_hash::rihs01;
use crate::camera::CameraConfig;
use crate::frame::{Frame, FrameData, RgbImage};
use crate::pipeline::channel::DropOldestSender;
use sha2::{Digest, Sha256};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use zenoh::Wait;

/// The endpoint rmw_zenoh's router listens on, which its nodes connect to.
pub const DEFAULT_ROUTER: &str = "tcp/localhost:7447";

/// The liveliness admin space of rmw_zenoh.
const ADMIN_SPACE: &str = "@ros2_lv";
/// QoS in a liveliness token, as rmw_zenoh writes it (fields equal to its defaults left
/// empty): reliable, volatile, keep last 10, for the results.
const RESULT_QOS: &str = "::,10:,:,:,,";
/// Best effort, keep last 5: the sensor-data profile camera subscribers use.
const SENSOR_QOS: &str = "2::,5:,:,:,,";
/// How many colour images wait for their depth image.
const COLOR_KEPT: usize = 8;
/// Colour and depth pair when their stamps are this close (as in a bag).
const COLOR_PAIR_S: f64 = crate::source::mcap_bag::COLOR_PAIR_S;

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

/// A ROS 2 node on rmw_zenoh: one zenoh session and the node's liveliness token.
pub struct Ros2Node {
    session: zenoh::Session,
    domain_id: u32,
    node_name: String,
    zid: String,
    next_entity: AtomicU32,
    _token: zenoh::liveliness::LivelinessToken,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// `/a/b` as `a/b` (a zenoh key has no empty chunks).
fn strip_slashes(topic: &str) -> &str {
    topic.trim_matches('/')
}

/// A name inside a liveliness key: its slashes as `%`.
fn mangle(name: &str) -> String {
    name.replace('/', "%")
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

    fn subscribe(&self, topic: &str, ty: &MsgType, kept: usize) -> Result<Subscription, Ros2Error> {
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

    /// Listens to `topics` until `stop` is set (or `max_frames` came), pushing every depth
    /// message as a frame into `tx` (stamped with its header stamp, intrinsics from the
    /// latest `CameraInfo` unless `camera` overrides them, colour paired by stamp). A
    /// message that does not decode is logged and counted in `rejected`; depth images the
    /// node never got (gaps in the publisher's sequence numbers) count as dropped frames,
    /// and every topic's gaps are logged at the end.
    /// Returns the number of frames received.
    pub fn listen(
        &self,
        topics: &LiveTopics,
        camera: Option<&CameraConfig>,
        tx: DropOldestSender<(Frame, Instant)>,
        stop: &AtomicBool,
        max_frames: Option<usize>,
        rejected: &AtomicU64,
    ) -> Result<u64, Ros2Error> {
        let mut depth = self.subscribe(&topics.depth, &IMAGE_TYPE, 4)?;
        let mut info = self.subscribe(&topics.camera_info, &CAMERA_INFO_TYPE, 4)?;
        let mut color = topics
            .color
            .as_deref()
            .map(|t| self.subscribe(t, &IMAGE_TYPE, COLOR_KEPT))
            .transpose()?;
        let mut state = ListenState {
            camera: camera.cloned(),
            camera_fixed: camera.is_some(),
            colors: VecDeque::new(),
            warned: 0,
            last_stamp: None,
        };
        let mut received = 0u64;
        let bad = |state: &mut ListenState, what: String| {
            rejected.fetch_add(1, Ordering::Relaxed);
            state.warned += 1;
            if state.warned <= 5 || state.warned.is_power_of_two() {
                tracing::warn!(
                    "ROS 2 input: {what} (message skipped; {} so far)",
                    state.warned
                );
            }
        };
        while !stop.load(Ordering::Relaxed) && max_frames.is_none_or(|m| received < m as u64) {
            // What came before this depth image: its intrinsics and colour.
            while let Some(s) = info.try_next() {
                if let Err(e) = state.camera_info(&topics.camera_info, &s) {
                    bad(&mut state, e);
                }
            }
            if let (Some(c), Some(topic)) = (color.as_mut(), topics.color.as_deref()) {
                while let Some(s) = c.try_next() {
                    if let Err(e) = state.color(topic, &s) {
                        bad(&mut state, e);
                    }
                }
            }
            let Some(sample) = depth.next_timeout(Duration::from_millis(100)) else {
                continue;
            };
            let arrived = Instant::now();
            // Intrinsics sent together with the image may have landed meanwhile.
            while let Some(s) = info.try_next() {
                if let Err(e) = state.camera_info(&topics.camera_info, &s) {
                    bad(&mut state, e);
                }
            }
            match state.frame(&topics.depth, &sample, received as usize) {
                Ok(frame) => {
                    received += 1;
                    if tx.send((frame, arrived)).is_err() {
                        break;
                    }
                }
                Err(e) => bad(&mut state, e),
            }
        }
        // Depth images lost before the queue are dropped frames like those the queue drops.
        tx.drop_counter().fetch_add(depth.lost, Ordering::Relaxed);
        for (topic, lost) in [
            (Some(&topics.depth), depth.lost),
            (Some(&topics.camera_info), info.lost),
            (topics.color.as_ref(), color.as_ref().map_or(0, |c| c.lost)),
        ] {
            if let (Some(topic), true) = (topic, lost > 0) {
                tracing::warn!(
                    "ROS 2 input {topic}: {lost} messages lost before the node's queue (gaps in the publisher's sequence numbers: dropped on the way, or overwritten while the node was busy)"
                );
            }
        }
        Ok(received)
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
    fn parse(key: &str) -> Option<Self> {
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

/// A subscription: its newest samples, and the gaps in the publisher's sequence.
struct Subscription {
    subscriber:
        zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>,
    _token: zenoh::liveliness::LivelinessToken,
    last_sequence: Option<i64>,
    lost: u64,
}

impl Subscription {
    fn note(&mut self, s: &zenoh::sample::Sample) {
        let Some(seq) = s
            .attachment()
            .and_then(|a| attachment_sequence(&a.to_bytes()))
        else {
            return;
        };
        if let Some(last) = self.last_sequence {
            if seq > last + 1 {
                self.lost += (seq - last - 1) as u64;
            }
        }
        self.last_sequence = Some(seq);
    }

    fn try_next(&mut self) -> Option<zenoh::sample::Sample> {
        let s = self.subscriber.try_recv().ok().flatten()?;
        self.note(&s);
        Some(s)
    }

    fn next_timeout(&mut self, timeout: Duration) -> Option<zenoh::sample::Sample> {
        let s = self.subscriber.recv_timeout(timeout).ok().flatten()?;
        self.note(&s);
        Some(s)
    }
}

/// The sequence number of an rmw_zenoh attachment (its first 8 bytes, little-endian).
fn attachment_sequence(a: &[u8]) -> Option<i64> {
    Some(i64::from_le_bytes(a.get(..8)?.try_into().ok()?))
}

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

/// The type part of a sample's key (`<domain>/<topic…>/<type>/<hash>`).
fn key_type(key: &str) -> &str {
    let mut parts = key.rsplit('/');
    let _hash = parts.next();
    parts.next().unwrap_or("")
}

struct ListenState {
    camera: Option<CameraConfig>,
    camera_fixed: bool,
    colors: VecDeque<(f64, RgbImage)>,
    warned: u64,
    /// The stamp of the last depth message taken: an older one is refused.
    last_stamp: Option<f64>,
}

impl ListenState {
    fn camera_info(&mut self, topic: &str, s: &zenoh::sample::Sample) -> Result<(), String> {
        if self.camera_fixed {
            return Ok(());
        }
        let bytes = s.payload().to_bytes();
        let ci = decode_camera_info(&bytes)
            .map_err(|e| format!("{topic}: not a sensor_msgs/CameraInfo ({e})"))?;
        let camera = crate::source::mcap_bag::camera_from_info(&ci, topic)
            .ok_or_else(|| format!("{topic}: CameraInfo K has no focal length ({:?})", ci.k))?;
        if self.camera.is_none() {
            tracing::info!(
                "ROS 2 input: intrinsics from {topic}: {}×{}, fx {:.1} fy {:.1}",
                camera.intrinsics.width,
                camera.intrinsics.height,
                camera.intrinsics.fx,
                camera.intrinsics.fy
            );
        }
        self.camera = Some(camera);
        Ok(())
    }

    fn color(&mut self, topic: &str, s: &zenoh::sample::Sample) -> Result<(), String> {
        let bytes = s.payload().to_bytes();
        let ty = key_type(s.key_expr().as_str());
        let (stamp, rgb) = if ty.ends_with("CompressedImage_") {
            let (stamp, data) = decode_compressed_image_stamped(&bytes)
                .map_err(|e| format!("{topic}: not a sensor_msgs/CompressedImage ({e})"))?;
            let rgb = crate::io::rgb_image::decode_rgb(data)
                .map_err(|e| format!("{topic}: colour does not decode ({e})"))?;
            (stamp, rgb)
        } else {
            let img = decode_image(&bytes)
                .map_err(|e| format!("{topic}: not a sensor_msgs/Image ({e})"))?;
            let rgb =
                crate::source::mcap_bag::rgb_image(&img).map_err(|e| format!("{topic}: {e}"))?;
            (img.stamp_s, rgb)
        };
        self.colors.push_back((stamp, rgb));
        while self.colors.len() > COLOR_KEPT {
            self.colors.pop_front();
        }
        Ok(())
    }

    /// Takes `stamp` unless it is older than the last frame's: a late message would move
    /// the track back in time (the same stamp again is taken: a repeated frame).
    fn in_order(&mut self, topic: &str, stamp: f64) -> Result<(), String> {
        if let Some(last) = self.last_stamp.filter(|&l| stamp < l) {
            return Err(format!(
                "{topic}: stamp {stamp:.6} s is {:.1} ms older than the last frame's ({last:.6} s): out of order",
                (last - stamp) * 1e3
            ));
        }
        self.last_stamp = Some(stamp);
        Ok(())
    }

    fn frame(
        &mut self,
        topic: &str,
        s: &zenoh::sample::Sample,
        index: usize,
    ) -> Result<Frame, String> {
        let bytes = s.payload().to_bytes();
        let ty = key_type(s.key_expr().as_str());
        let name = format!("{topic} #{index}");
        if ty.ends_with("PointCloud2_") {
            let c = decode_point_cloud2(&bytes)
                .map_err(|e| format!("{topic}: not a sensor_msgs/PointCloud2 ({e})"))?;
            let stamp = c.stamp_s;
            self.in_order(topic, stamp)?;
            let cloud = crate::source::mcap_bag::cloud_points(&c)
                .map_err(|e| format!("{topic}: expected x, y, z floats, got {e}"))?;
            let (cloud, _) = crate::io::ply::sanitise_cloud(cloud);
            let camera = self.camera.clone().unwrap_or_default();
            return Ok(Frame {
                index,
                timestamp: stamp,
                name,
                camera,
                data: FrameData::Cloud(cloud),
            });
        }
        let img =
            decode_image(&bytes).map_err(|e| format!("{topic}: not a sensor_msgs/Image ({e})"))?;
        let depth =
            crate::source::mcap_bag::depth_image(&img).map_err(|e| format!("{topic}: {e}"))?;
        let Some(camera) = self.camera.clone() else {
            return Err(format!(
                "{topic}: depth image before any CameraInfo (no intrinsics yet; --camera sets them)"
            ));
        };
        let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
        if (depth.width, depth.height) != (w, h) {
            return Err(format!(
                "{topic}: depth image {}×{} but the intrinsics are for {w}×{h}",
                depth.width, depth.height
            ));
        }
        let stamp = img.stamp_s;
        self.in_order(topic, stamp)?;
        let rgb = self
            .colors
            .iter()
            .position(|(t, c)| (t - stamp).abs() <= COLOR_PAIR_S && (c.width, c.height) == (w, h))
            .and_then(|i| self.colors.remove(i))
            .map(|(_, c)| c);
        Ok(Frame {
            index,
            timestamp: stamp,
            name,
            camera,
            data: FrameData::Rgbd { depth, rgb },
        })
    }
}

fn decode_compressed_image_stamped(bytes: &[u8]) -> Result<(f64, &[u8]), super::cdr::CdrError> {
    let stamp = super::msgs::decode_header_stamp(bytes)?;
    let (_, data) = decode_compressed_image(bytes)?;
    Ok((stamp, data))
}

/// A publisher of one topic.
pub struct Publisher {
    topic: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    failures: u64,
    _token: zenoh::liveliness::LivelinessToken,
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

/// The result topics published live (an [`Outlet`] of [`super::record::RosResults`]).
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
            super::msgs::POINT_CLOUD2_TYPE.name,
            super::msgs::MARKER_TYPE.name,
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
pub type Ros2Sink = super::record::RosResults<LiveOutlet>;

#[cfg(test)]
mod tests {
    use super::*;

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
