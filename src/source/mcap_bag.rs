//! ROS 2 bags in MCAP storage: a `.mcap` file, or a rosbag2 folder (`metadata.yaml` beside
//! its `.mcap` files; a split bag's parts read as one, their messages merged by topic name
//! and log time). Frames are the depth `sensor_msgs/msg/Image` messages (`16UC1` in
//! millimetres or `32FC1` in metres, REP 118), in log-time order; the intrinsics are the
//! first `sensor_msgs/msg/CameraInfo`'s K; colour is the `rgb8`/`bgr8` Image nearest in log
//! time (within 20 ms), when the bag has one (a JPEG/PNG `CompressedImage` where there is no
//! raw colour). A bag without depth images but with one
//! `sensor_msgs/msg/PointCloud2` topic (or one named by `--depth-topic`) gives point-cloud
//! frames: float `x y z` in metres, colour from an `rgb`/`rgba` field packed as PCL packs it.
//!
//! Topics are found by type and encoding: the one depth Image topic (where there are several,
//! the one named `depth`), the CameraInfo topic sharing most of its name, the colour topic.
//! Listing reads only the file's summary and message indexes; [`decode`] seeks one message
//! (decompressing its chunk) per frame, so a bag is never held in memory. A bag without a
//! summary (not closed, truncated) is an error naming the file; a damaged chunk or message is
//! an error of that frame, which the pipeline counts as a skip.

use super::{BagTopics, CameraSource, FrameRef, Recording, RecordingFormat, SourceError};
use crate::camera::{CameraConfig, Intrinsics};
use crate::frame::{DepthImage, FrameData, PointCloud, RgbImage};
use crate::ros2::msgs::{
    decode_camera_info, decode_compressed_image, decode_image, decode_point_cloud2, CameraInfo,
    Image, PointCloud2,
};
use glam::Vec3;
use mcap::records::{ChunkIndex, MessageIndexEntry};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Colour within this many seconds of a depth frame pairs with it (as TUM's association).
pub const COLOR_PAIR_S: f64 = 0.02;

/// One topic of a bag, for `info`.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct TopicInfo {
    /// Topic name.
    pub name: String,
    /// Message type (`sensor_msgs/msg/Image`).
    pub msg_type: String,
    /// Messages in the bag.
    pub count: u64,
    /// What the node uses it for, if anything.
    pub role: Option<&'static str>,
}

/// Where a message is: file, chunk and the chunk's index entry.
#[derive(Clone, Copy, Debug)]
struct Loc {
    file: usize,
    chunk: usize,
    entry: MessageIndexEntry,
}

#[derive(Clone, Copy, Debug)]
struct BagFrame {
    depth: Loc,
    color: Option<Loc>,
}

/// One mapped `.mcap` file of a bag and its summary.
struct BagFile {
    path: PathBuf,
    map: memmap2::Mmap,
    summary: mcap::Summary,
    /// Each chunk's CRC check, done once (a frame's depth and colour often share a chunk).
    crc_checked: Vec<std::sync::OnceLock<Result<(), String>>>,
}

/// An opened bag: its mapped files, their summaries and where each frame's messages are.
pub struct Bag {
    /// The `.mcap` files, in order (one, or the parts of a split rosbag2 bag).
    pub files: Vec<PathBuf>,
    /// Every topic, with its type, count and role.
    pub topics: Vec<TopicInfo>,
    /// The depth topic the frames come from.
    pub depth_topic: String,
    /// The colour topic, if one pairs with the depth.
    pub color_topic: Option<String>,
    /// The frames are `PointCloud2` messages, not depth images.
    pub clouds: bool,
    /// The colour topic is a `CompressedImage` (JPEG/PNG).
    pub color_compressed: bool,
    mapped: Vec<BagFile>,
    frames: Vec<BagFrame>,
}

impl std::fmt::Debug for Bag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bag")
            .field("files", &self.files)
            .field("depth_topic", &self.depth_topic)
            .field("color_topic", &self.color_topic)
            .field("frames", &self.frames.len())
            .finish()
    }
}

impl Bag {
    /// Whether frame `index` has a colour image paired with its depth.
    pub fn has_colour(&self, index: usize) -> bool {
        self.frames.get(index).is_some_and(|f| f.color.is_some())
    }

    /// Whether `path` is one of the bag's files (which are read in place: writing one would
    /// pull it from under the reader).
    pub fn reads(&self, path: &Path) -> bool {
        let canon = |p: &Path| std::fs::canonicalize(p).ok();
        let target = canon(path);
        target.is_some() && self.files.iter().any(|f| canon(f) == target)
    }
}

/// Whether `path` is a bag: a `.mcap` file, or a folder with `metadata.yaml` and a `.mcap`.
pub fn is_bag(path: &Path) -> bool {
    if path.is_file() {
        return crate::io::extension_lowercase(path).as_deref() == Some("mcap");
    }
    path.join("metadata.yaml").is_file() && mcap_files(path).is_ok_and(|f| !f.is_empty())
}

fn mcap_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && crate::io::extension_lowercase(p).as_deref() == Some("mcap"))
        .collect();
    // rosbag2 numbers the parts of a split bag: NAME_0.mcap, NAME_1.mcap, …, NAME_10.mcap.
    super::natural_order::sort_paths(&mut v);
    Ok(v)
}

fn format_error(path: &Path, expected: impl Into<String>, got: impl Into<String>) -> SourceError {
    SourceError::format(path, expected, got)
}

/// Opens a bag as a [`Recording`] of format [`RecordingFormat::Mcap`]. `camera_override`
/// beats the bag's CameraInfo, which beats the Kinect v1 default (reported as assumed);
/// `topics` names topics instead of finding them.
pub fn open(
    path: &Path,
    camera_override: Option<&CameraConfig>,
    topics: &BagTopics,
) -> Result<Recording, SourceError> {
    let index = Index::open(path, &bag_files(path)?)?;
    let mut warnings = Vec::new();
    let chosen = choose_topics(&index, topics, &mut warnings)?;
    let (camera, camera_source) = match (
        camera_override,
        camera_info(&index, &chosen, &mut warnings),
    ) {
        (Some(c), _) => (c.clone(), CameraSource::Override),
        (None, Some((c, topic))) => (c, CameraSource::Topic(topic)),
        (None, None) => {
            warnings.push("no sensor_msgs/msg/CameraInfo in the bag: Kinect v1 intrinsics assumed (--camera sets them)".into());
            (CameraConfig::kinect_v1_mm(), CameraSource::LayoutDefault)
        }
    };
    // The depth is converted to millimetres whatever the camera file says.
    let camera = CameraConfig {
        depth_scale_per_metre: 1000.0,
        ..camera
    };
    let (frames, refs) = pair_frames(&index, &chosen, &mut warnings);
    let topics = index.topic_table(&chosen);
    let bag = Bag {
        files: index.files.iter().map(|f| f.path.clone()).collect(),
        topics,
        depth_topic: chosen.depth,
        color_topic: chosen.color,
        clouds: chosen.clouds,
        color_compressed: chosen.color_compressed,
        mapped: index.files,
        frames,
    };
    Ok(Recording {
        root: path.to_path_buf(),
        format: RecordingFormat::Mcap,
        camera,
        camera_source,
        frames: refs,
        warnings,
        bag: Some(Arc::new(bag)),
    })
}

/// The `.mcap` files of a bag: the file itself, or every `.mcap` of a rosbag2 folder in
/// their numbered order (a bag recorded with a size or duration limit is split in parts).
fn bag_files(path: &Path) -> Result<Vec<PathBuf>, SourceError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let files = mcap_files(path).map_err(|e| SourceError::io(path, e))?;
    if files.is_empty() {
        return Err(format_error(
            path,
            "a rosbag2 folder with a .mcap file",
            "none",
        ));
    }
    Ok(files)
}

/// A channel of the bag: topic and message type (the same topic in every file of a split
/// bag is one channel here, whatever its id in each file).
type Channel = (String, String);

/// A mapped bag and where its messages are: what listing reads, and all it reads.
struct Index {
    /// The bag as opened (a file or a folder), for errors about the whole.
    path: PathBuf,
    files: Vec<BagFile>,
    /// Every channel, by topic name.
    channels: Vec<Channel>,
    /// Messages per topic, from the statistics where the files have them.
    counts: BTreeMap<String, u64>,
    /// Every message of every topic, over all files, in log-time order.
    locations: BTreeMap<String, Vec<Loc>>,
}

impl BagFile {
    /// Maps `file` and reads its summary (not its messages).
    fn open(file: &Path) -> Result<Self, SourceError> {
        const MAGIC: &[u8] = b"\x89MCAP0\r\n";
        let handle = std::fs::File::open(file).map_err(|e| SourceError::io(file, e))?;
        // Safety: the map is read-only and the file is not expected to change while it is
        // read; a bag rewritten under the node is outside what any reader can guard against
        // (`run --record` refuses to write into the bag it replays).
        let map = unsafe { memmap2::Mmap::map(&handle) }.map_err(|e| SourceError::io(file, e))?;
        if !map.starts_with(MAGIC) {
            return Err(format_error(
                file,
                "an MCAP file (magic 89 4D 43 41 50 30)",
                "another kind of file",
            ));
        }
        if !map.ends_with(MAGIC) {
            return Err(format_error(
                file,
                "an MCAP file ending in its footer",
                "a file cut off (truncated, or still being written; `mcap recover` can rebuild it)",
            ));
        }
        let summary = match mcap::Summary::read(&map) {
            Ok(Some(s)) => s,
            Ok(None) => return Err(format_error(
                file,
                "an MCAP file with a summary section",
                "none (the recording was not closed or is truncated; `mcap recover` can rebuild it)",
            )),
            Err(e) => return Err(format_error(file, "an MCAP file", e.to_string())),
        };
        Ok(Self {
            path: file.to_path_buf(),
            crc_checked: (0..summary.chunk_indexes.len())
                .map(|_| std::sync::OnceLock::new())
                .collect(),
            map,
            summary,
        })
    }
}

impl Index {
    /// Maps every file of the bag at `path` and reads their summaries and message indexes.
    fn open(path: &Path, paths: &[PathBuf]) -> Result<Self, SourceError> {
        let files = paths
            .iter()
            .map(|p| BagFile::open(p))
            .collect::<Result<Vec<_>, _>>()?;
        let mut types: BTreeMap<String, String> = BTreeMap::new();
        let mut counts: BTreeMap<String, u64> = BTreeMap::new();
        let mut locations: BTreeMap<String, Vec<Loc>> = BTreeMap::new();
        for (f, file) in files.iter().enumerate() {
            let summary = &file.summary;
            let topic_of = |id: u16| summary.channels.get(&id).map(|c| c.topic.clone());
            for c in summary.channels.values() {
                let ty = c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                types.entry(c.topic.clone()).or_insert(ty);
            }
            if let Some(stats) = &summary.stats {
                for (id, n) in &stats.channel_message_counts {
                    if let Some(t) = topic_of(*id) {
                        *counts.entry(t).or_default() += n;
                    }
                }
            }
            for (chunk, index) in summary.chunk_indexes.iter().enumerate() {
                let indexes = summary
                    .read_message_indexes(&file.map, index)
                    .map_err(|e| {
                        format_error(&file.path, "readable message indexes", e.to_string())
                    })?;
                for (channel, entries) in indexes {
                    locations.entry(channel.topic.clone()).or_default().extend(
                        entries.into_iter().map(|entry| Loc {
                            file: f,
                            chunk,
                            entry,
                        }),
                    );
                }
            }
        }
        for v in locations.values_mut() {
            v.sort_by_key(|l| l.entry.log_time);
        }
        Ok(Self {
            path: path.to_path_buf(),
            files,
            channels: types.into_iter().collect(),
            counts,
            locations,
        })
    }

    /// The topics of message type `ty`.
    fn of_type(&self, ty: &str) -> Vec<String> {
        self.channels
            .iter()
            .filter(|c| c.1 == ty)
            .map(|c| c.0.clone())
            .collect()
    }

    /// A topic named on the command line (`flag`): it must exist with type `ty`.
    fn named(&self, topic: &str, ty: &str, flag: &str) -> Result<String, SourceError> {
        let all = self.of_type(ty);
        all.iter().find(|t| *t == topic).cloned().ok_or_else(|| {
            format_error(
                &self.path,
                format!("{flag} {topic}: a {ty} topic"),
                format!(
                    "none by that name (the bag's {ty} topics: {})",
                    all.join(", ")
                ),
            )
        })
    }

    /// The data of a topic's first message, if it reads.
    fn first_message(&self, topic: &str) -> Option<Vec<u8>> {
        let loc = self.locations.get(topic)?.first()?;
        self.files[loc.file].seek(loc, "a first message").ok()
    }

    /// Every topic with its type, count and what the node reads from it.
    fn topic_table(&self, chosen: &Chosen) -> Vec<TopicInfo> {
        let is = |t: &Option<String>, name: &str| t.as_deref() == Some(name);
        self.channels
            .iter()
            .map(|(name, ty)| TopicInfo {
                name: name.clone(),
                msg_type: ty.clone(),
                count: self
                    .counts
                    .get(name)
                    .copied()
                    .unwrap_or_else(|| self.locations.get(name).map_or(0, |v| v.len() as u64)),
                role: if *name == chosen.depth {
                    Some("depth")
                } else if is(&chosen.color, name) {
                    Some("colour")
                } else if is(&chosen.info, name) {
                    Some("intrinsics")
                } else {
                    None
                },
            })
            .collect()
    }
}

/// The topics a bag's frames are read from.
struct Chosen {
    /// Depth images, or point clouds when `clouds`.
    depth: String,
    clouds: bool,
    color: Option<String>,
    /// The colour topic is a `CompressedImage`.
    color_compressed: bool,
    info: Option<String>,
}

/// The depth (or cloud), colour and CameraInfo topics: those named in `topics`, else found
/// by type and the encoding of their first message.
fn choose_topics(
    index: &Index,
    topics: &BagTopics,
    warnings: &mut Vec<String>,
) -> Result<Chosen, SourceError> {
    let file = &index.path;
    // Depth and colour Image topics by their first message's encoding.
    let mut depth_topics = Vec::new();
    let mut color_topics = Vec::new();
    for topic in index.of_type("sensor_msgs/msg/Image") {
        let Some(msg) = index.first_message(&topic) else {
            continue;
        };
        match decode_image(&msg) {
            Ok(img) if matches!(img.encoding, "16UC1" | "32FC1" | "mono16") => {
                depth_topics.push(topic)
            }
            Ok(img) if matches!(img.encoding, "rgb8" | "bgr8") => color_topics.push(topic),
            Ok(img) => warnings.push(format!(
                "{topic}: Image encoding {} is neither depth (16UC1, 32FC1) nor colour (rgb8, bgr8); left out",
                img.encoding
            )),
            Err(e) => warnings.push(format!("{topic}: first message does not decode ({e}); left out")),
        }
    }
    let named_depth: Vec<String> = depth_topics
        .iter()
        .filter(|t| t.contains("depth"))
        .cloned()
        .collect();
    // deformstream's own results (`run --record`) are not inputs.
    let clouds_of: Vec<String> = index
        .of_type("sensor_msgs/msg/PointCloud2")
        .into_iter()
        .filter(|t| !t.starts_with(crate::ros2::record::RESULTS_PREFIX))
        .collect();
    let several = |what: &str, list: &[String]| {
        format_error(
            file,
            format!("one {what} topic (or --depth-topic)"),
            format!("several: {}", list.join(", ")),
        )
    };
    let (depth, clouds) = match (
        &topics.depth,
        depth_topics.as_slice(),
        named_depth.as_slice(),
    ) {
        (Some(t), _, _) => match clouds_of.iter().find(|c| *c == t) {
            Some(c) => (c.clone(), true),
            None => (
                index.named(t, "sensor_msgs/msg/Image", "--depth-topic")?,
                false,
            ),
        },
        (None, [one], _) | (None, _, [one]) => (one.clone(), false),
        (None, [], _) if clouds_of.len() == 1 => (clouds_of[0].clone(), true),
        (None, [], _) if clouds_of.len() > 1 => return Err(several("PointCloud2", &clouds_of)),
        (None, [], _) => {
            let list: Vec<String> = index
                .channels
                .iter()
                .map(|c| format!("{} ({})", c.0, c.1))
                .collect();
            return Err(format_error(
                file,
                "a sensor_msgs/msg/Image topic with depth (16UC1 or 32FC1) or a PointCloud2 topic",
                format!("topics: {}", list.join(", ")),
            ));
        }
        (None, many, _) => return Err(several("depth Image", many)),
    };
    // Compressed colour (JPEG/PNG) where the bag has no raw colour, or where it is named.
    let compressed = index.of_type("sensor_msgs/msg/CompressedImage");
    if color_topics.is_empty() {
        color_topics.extend(compressed.iter().filter(|t| !t.contains("depth")).cloned());
    }
    let color = match (topics.color.as_deref(), color_topics.as_slice()) {
        // A cloud carries its own colour.
        _ if clouds => None,
        (Some("none"), _) | (None, []) => None,
        (Some(t), _) => Some(match compressed.iter().find(|c| *c == t) {
            Some(c) => c.clone(),
            None => index.named(t, "sensor_msgs/msg/Image", "--color-topic")?,
        }),
        (None, [one]) => Some(one.clone()),
        // The one sharing most of the depth topic's name.
        (None, many) => many
            .iter()
            .max_by_key(|t| common_prefix(t, &depth))
            .cloned(),
    };
    let info = match &topics.camera_info {
        Some(t) => Some(index.named(t, "sensor_msgs/msg/CameraInfo", "--camera-info-topic")?),
        None => index
            .of_type("sensor_msgs/msg/CameraInfo")
            .into_iter()
            .max_by_key(|t| common_prefix(t, &depth)),
    };
    let color_compressed = color.as_ref().is_some_and(|c| compressed.contains(c));
    Ok(Chosen {
        depth,
        clouds,
        color,
        color_compressed,
        info,
    })
}

/// The intrinsics of the first CameraInfo on the chosen topic, and that topic; `None` (with a
/// warning where there is a message that does not serve) otherwise.
fn camera_info(
    index: &Index,
    chosen: &Chosen,
    warnings: &mut Vec<String>,
) -> Option<(CameraConfig, String)> {
    let topic = chosen.info.as_ref()?;
    match decode_camera_info(&index.first_message(topic)?) {
        Ok(ci) => match camera_from_info(&ci, topic) {
            Some(c) => Some((c, topic.clone())),
            None => {
                warnings.push(format!(
                    "{topic}: CameraInfo K has no focal length ({:?}); intrinsics assumed",
                    ci.k
                ));
                None
            }
        },
        Err(e) => {
            warnings.push(format!("{topic}: CameraInfo does not decode ({e})"));
            None
        }
    }
}

/// The camera a `CameraInfo` on `topic` describes (depth in millimetres); `None` when its K
/// has no focal length.
pub(crate) fn camera_from_info(ci: &CameraInfo, topic: &str) -> Option<CameraConfig> {
    (ci.k[0] > 0.0 && ci.k[4] > 0.0).then(|| CameraConfig {
        name: format!("CameraInfo {topic}"),
        intrinsics: Intrinsics {
            width: ci.width,
            height: ci.height,
            fx: ci.k[0] as f32,
            fy: ci.k[4] as f32,
            cx: ci.k[2] as f32,
            cy: ci.k[5] as f32,
        },
        depth_scale_per_metre: 1000.0,
    })
}

/// One frame per depth (or cloud) message in log-time order, each with the colour message
/// nearest in log time within [`COLOR_PAIR_S`].
fn pair_frames(
    index: &Index,
    chosen: &Chosen,
    warnings: &mut Vec<String>,
) -> (Vec<BagFrame>, Vec<FrameRef>) {
    let none = Vec::new();
    let depth_locs = index.locations.get(&chosen.depth).unwrap_or(&none);
    let color_locs = chosen
        .color
        .as_ref()
        .and_then(|t| index.locations.get(t))
        .unwrap_or(&none);
    let mut frames = Vec::with_capacity(depth_locs.len());
    let mut refs = Vec::with_capacity(depth_locs.len());
    let mut unpaired = 0usize;
    for (i, d) in depth_locs.iter().enumerate() {
        let t = d.entry.log_time;
        let color = nearest_by_time(color_locs, t)
            .filter(|c| (c.entry.log_time.abs_diff(t) as f64) * 1e-9 <= COLOR_PAIR_S);
        if chosen.color.is_some() && color.is_none() {
            unpaired += 1;
        }
        frames.push(BagFrame { depth: *d, color });
        refs.push(FrameRef {
            index: i,
            timestamp: t as f64 * 1e-9,
            path: index.files[d.file].path.clone(),
            rgb_path: None,
        });
    }
    if unpaired > 0 {
        warnings.push(format!(
            "{unpaired} depth frames have no colour within {:.0} ms",
            COLOR_PAIR_S * 1e3
        ));
    }
    (frames, refs)
}

fn common_prefix(a: &str, b: &str) -> usize {
    a.bytes().zip(b.bytes()).take_while(|(x, y)| x == y).count()
}

fn nearest_by_time(locs: &[Loc], t: u64) -> Option<Loc> {
    let i = locs.partition_point(|l| l.entry.log_time < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| locs.get(j))
        .min_by_key(|l| l.entry.log_time.abs_diff(t))
        .copied()
}

impl BagFile {
    /// The data of the message at `loc` (in this file); `what` names it in errors (topic and
    /// number).
    fn seek(&self, loc: &Loc, what: &str) -> Result<Vec<u8>, SourceError> {
        let index: &ChunkIndex = &self.summary.chunk_indexes[loc.chunk];
        let at = index.chunk_start_offset;
        let checked = self.crc_checked[loc.chunk].get_or_init(|| check_chunk_crc(&self.map, index));
        checked.clone().map_err(|got| {
            format_error(
                &self.path,
                format!("{what}: its chunk at byte {at} to match its CRC"),
                got,
            )
        })?;
        let msg = self
            .summary
            .seek_message(&self.map, index, &loc.entry)
            .map_err(|e| {
                format_error(
                    &self.path,
                    format!("{what}: a readable message in the chunk at byte {at}"),
                    e.to_string(),
                )
            })?;
        Ok(msg.data.into_owned())
    }
}

/// Checks an uncompressed chunk's records against the CRC its header states (a compressed
/// chunk is checked by its decompressor). A damaged chunk is an error, not corrupt depth.
fn check_chunk_crc(map: &[u8], index: &ChunkIndex) -> Result<(), String> {
    let start = index.chunk_start_offset as usize;
    let end = start.saturating_add(index.chunk_length as usize);
    let chunk = map
        .get(start..end)
        .ok_or("a chunk past the end of the file")?;
    // opcode (1), record length (8), start and end time (16), uncompressed size (8), CRC (4),
    // compression (u32 length + name), records (u64 length + bytes).
    let u32_at = |at: usize| {
        chunk
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
    };
    let u64_at = |at: usize| {
        chunk
            .get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap()))
    };
    let crc = u32_at(33).ok_or("a cut-off chunk header")?;
    let name_len = u32_at(37).ok_or("a cut-off chunk header")? as usize;
    if name_len != 0 || crc == 0 {
        return Ok(());
    }
    let len = u64_at(41).ok_or("a cut-off chunk header")? as usize;
    let records = chunk
        .get(49..49 + len)
        .ok_or("records past the end of the chunk")?;
    let actual = crc32fast::hash(records);
    if actual == crc {
        Ok(())
    } else {
        Err(format!(
            "CRC {actual:08x}, the header says {crc:08x} (the chunk is damaged)"
        ))
    }
}

/// Decodes frame `frame` of a bag: its depth message (and colour, when paired). Errors
/// name the part of the bag, the topic and the message number.
pub fn decode(frame: &FrameRef, rec: &Recording, bag: &Bag) -> Result<FrameData, SourceError> {
    let f = bag.frames.get(frame.index).ok_or_else(|| {
        format_error(
            &frame.path,
            format!("frame {}", frame.index),
            "no such frame",
        )
    })?;
    let what = |topic: &str| format!("{topic} message {}", frame.index);
    let read = |loc: &Loc, topic: &str| bag.mapped[loc.file].seek(loc, &what(topic));
    // The message at `loc` on `topic` is not `expected` but `got`.
    let bad = |loc: &Loc, topic: &str, expected: &str, got: String| {
        format_error(
            &bag.mapped[loc.file].path,
            format!("{expected} on {}", what(topic)),
            got,
        )
    };
    let (d, depth_topic) = (&f.depth, bag.depth_topic.as_str());
    let raw = read(d, depth_topic)?;
    if bag.clouds {
        let msg = decode_point_cloud2(&raw)
            .map_err(|e| bad(d, depth_topic, "a sensor_msgs/PointCloud2", e.to_string()))?;
        let cloud = cloud_points(&msg).map_err(|got| bad(d, depth_topic, "x, y, z floats", got))?;
        let (cloud, report) = crate::io::ply::sanitise_cloud(cloud);
        if report.non_finite > 0 {
            tracing::trace!("{}: {}", what(depth_topic), report.summary());
        }
        return Ok(FrameData::Cloud(cloud));
    }
    let img = decode_image(&raw)
        .map_err(|e| bad(d, depth_topic, "a sensor_msgs/Image", e.to_string()))?;
    let depth = depth_image(&img).map_err(|got| bad(d, depth_topic, "depth", got))?;
    super::check_depth_size(rec, &bag.mapped[d.file].path, depth.width, depth.height)?;
    let rgb = match (&f.color, &bag.color_topic) {
        (Some(c), Some(topic)) => {
            let raw = read(c, topic)?;
            let rgb = if bag.color_compressed {
                let (_, bytes) = decode_compressed_image(&raw)
                    .map_err(|e| bad(c, topic, "a sensor_msgs/CompressedImage", e.to_string()))?;
                crate::io::rgb_image::decode_rgb(bytes)
                    .map_err(|got| bad(c, topic, "JPEG or PNG colour", got))?
            } else {
                let img = decode_image(&raw)
                    .map_err(|e| bad(c, topic, "a sensor_msgs/Image", e.to_string()))?;
                rgb_image(&img).map_err(|got| bad(c, topic, "colour", got))?
            };
            if (rgb.width, rgb.height) != (depth.width, depth.height) {
                let expected = format!(
                    "colour of the depth's size {}×{}",
                    depth.width, depth.height
                );
                return Err(bad(
                    c,
                    topic,
                    &expected,
                    format!("{}×{}", rgb.width, rgb.height),
                ));
            }
            Some(rgb)
        }
        _ => None,
    };
    Ok(FrameData::Rgbd { depth, rgb })
}

/// A depth Image as millimetres: `16UC1`/`mono16` as they are, `32FC1` metres rounded to
/// millimetres (NaN, infinite and non-positive values are no measurement: 0).
pub(crate) fn depth_image(img: &Image<'_>) -> Result<DepthImage, String> {
    let (w, h) = (img.width as usize, img.height as usize);
    let bytes_per = match img.encoding {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        other => return Err(format!("encoding {other} (expected 16UC1 or 32FC1)")),
    };
    let step = img.step as usize;
    if step < w * bytes_per || img.data.len() < step * h.saturating_sub(1) + w * bytes_per {
        return Err(format!(
            "{} bytes for {w}×{h} {} with step {step}",
            img.data.len(),
            img.encoding
        ));
    }
    let mut data = Vec::with_capacity(w * h);
    for row in 0..h {
        let r = &img.data[row * step..row * step + w * bytes_per];
        if bytes_per == 2 {
            data.extend(r.chunks_exact(2).map(|b| {
                let b = [b[0], b[1]];
                if img.is_bigendian {
                    u16::from_be_bytes(b)
                } else {
                    u16::from_le_bytes(b)
                }
            }));
        } else {
            data.extend(r.chunks_exact(4).map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                let m = if img.is_bigendian {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                };
                if m.is_finite() && m > 0.0 {
                    (m * 1000.0).round().min(u16::MAX as f32) as u16
                } else {
                    0
                }
            }));
        }
    }
    Ok(DepthImage {
        width: img.width,
        height: img.height,
        data,
    })
}

/// A PointCloud2's points (FLOAT32 or FLOAT64 `x y z`, metres) and, where it has an
/// `rgb`/`rgba` field, colours. An organised cloud (height > 1) keeps its grid.
pub(crate) fn cloud_points(c: &PointCloud2<'_>) -> Result<PointCloud, String> {
    let field = |name: &str| {
        c.fields
            .iter()
            .find(|f| f.0 == name)
            .map(|f| (f.1 as usize, f.2))
    };
    let (Some(x), Some(y), Some(z)) = (field("x"), field("y"), field("z")) else {
        let names: Vec<&str> = c.fields.iter().map(|f| f.0).collect();
        return Err(format!("fields {}", names.join(", ")));
    };
    let step = c.point_step as usize;
    let (w, h) = (c.width as usize, c.height as usize);
    let row = c.row_step as usize;
    for (name, (off, t)) in [("x", x), ("y", y), ("z", z)] {
        let s = match t {
            7 => 4,
            8 => 8,
            _ => {
                return Err(format!(
                    "{name} of datatype {t} (expected FLOAT32 or FLOAT64)"
                ))
            }
        };
        if off + s > step {
            return Err(format!("{name} at offset {off} past the point step {step}"));
        }
    }
    if row < step * w || c.data.len() < row * h.saturating_sub(1) + step * w {
        return Err(format!(
            "{} bytes for {w}×{h} points of {step} bytes",
            c.data.len()
        ));
    }
    let big = c.is_bigendian;
    let read = |p: &[u8], (off, t): (usize, u8)| -> f32 {
        if t == 7 {
            let b: [u8; 4] = p[off..off + 4].try_into().expect("checked");
            if big {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            }
        } else {
            let b: [u8; 8] = p[off..off + 8].try_into().expect("checked");
            (if big {
                f64::from_be_bytes(b)
            } else {
                f64::from_le_bytes(b)
            }) as f32
        }
    };
    let rgb = field("rgb")
        .or(field("rgba"))
        .filter(|&(off, t)| matches!(t, 6 | 7) && off + 4 <= step);
    let mut points = Vec::with_capacity(w * h);
    let mut colors = rgb.map(|_| Vec::with_capacity(w * h));
    for r in 0..h {
        for i in 0..w {
            let at = r * row + i * step;
            let p = &c.data[at..at + step];
            points.push(Vec3::new(read(p, x), read(p, y), read(p, z)));
            if let (Some((off, _)), Some(cs)) = (rgb, colors.as_mut()) {
                let b: [u8; 4] = p[off..off + 4].try_into().expect("checked");
                let v = if big {
                    u32::from_be_bytes(b)
                } else {
                    u32::from_le_bytes(b)
                };
                cs.push([(v >> 16) as u8, (v >> 8) as u8, v as u8]);
            }
        }
    }
    Ok(PointCloud {
        points,
        colors,
        organised: (h > 1).then_some((c.width, c.height)),
    })
}

/// A colour Image as RGB bytes.
pub(crate) fn rgb_image(img: &Image<'_>) -> Result<RgbImage, String> {
    let (w, h) = (img.width as usize, img.height as usize);
    let bgr = match img.encoding {
        "rgb8" => false,
        "bgr8" => true,
        other => return Err(format!("encoding {other} (expected rgb8 or bgr8)")),
    };
    let step = img.step as usize;
    if step < w * 3 || img.data.len() < step * h.saturating_sub(1) + w * 3 {
        return Err(format!(
            "{} bytes for {w}×{h} {} with step {step}",
            img.data.len(),
            img.encoding
        ));
    }
    let mut data = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        let r = &img.data[row * step..row * step + w * 3];
        if bgr {
            data.extend(r.chunks_exact(3).flat_map(|p| [p[2], p[1], p[0]]));
        } else {
            data.extend_from_slice(r);
        }
    }
    Ok(RgbImage {
        width: img.width,
        height: img.height,
        data,
    })
}
