//! Subscriptions to the camera's topics, and the frames made of their messages.

use super::{LiveTopics, Ros2Error, Ros2Node, COLOR_KEPT, COLOR_PAIR_S};
use crate::camera::CameraConfig;
use crate::frame::{Frame, FrameData, RgbImage};
use crate::pipeline::channel::DropOldestSender;
use crate::ros2::msgs::{
    decode_camera_info, decode_compressed_image, decode_image, decode_point_cloud2,
    CAMERA_INFO_TYPE, IMAGE_TYPE,
};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

impl Ros2Node {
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

/// A subscription: its newest samples, and the gaps in the publisher's sequence.
pub(super) struct Subscription {
    pub(super) subscriber:
        zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>,
    pub(super) _token: zenoh::liveliness::LivelinessToken,
    pub(super) last_sequence: Option<i64>,
    pub(super) lost: u64,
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
pub(super) fn attachment_sequence(a: &[u8]) -> Option<i64> {
    Some(i64::from_le_bytes(a.get(..8)?.try_into().ok()?))
}

/// The type part of a sample's key (`<domain>/<topic…>/<type>/<hash>`).
pub(super) fn key_type(key: &str) -> &str {
    let mut parts = key.rsplit('/');
    let _hash = parts.next();
    parts.next().unwrap_or("")
}

pub(super) struct ListenState {
    pub(super) camera: Option<CameraConfig>,
    pub(super) camera_fixed: bool,
    pub(super) colors: VecDeque<(f64, RgbImage)>,
    pub(super) warned: u64,
    /// The stamp of the last depth message taken: an older one is refused.
    pub(super) last_stamp: Option<f64>,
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
    pub(super) fn in_order(&mut self, topic: &str, stamp: f64) -> Result<(), String> {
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

fn decode_compressed_image_stamped(
    bytes: &[u8],
) -> Result<(f64, &[u8]), crate::ros2::cdr::CdrError> {
    let stamp = crate::ros2::msgs::decode_header_stamp(bytes)?;
    let (_, data) = decode_compressed_image(bytes)?;
    Ok((stamp, data))
}
