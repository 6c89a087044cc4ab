//! `run --record OUT.mcap`: the node's results as ROS 2 messages in an MCAP file (profile
//! `ros2`, CDR messages, `ros2msg` schemas embedded), which Foxglove, rerun, the Python
//! `mcap-ros2-support` decoder and `rosbags` read without a ROS install.
//!
//! Topics (all stamped with the frame's sensor time, in the camera's optical frame
//! `camera`: x right, y down, z forward):
//!
//! | topic | type | content |
//! |---|---|---|
//! | `/deformstream/scan` | `sensor_msgs/msg/PointCloud2` | the segmented scan: `x y z` (m), `rgb` (its correspondence colour, packed as PCL does), `vertex` (nearest template vertex), `distance` (m, to the template surface) |
//! | `/deformstream/template` | `sensor_msgs/msg/PointCloud2` | the deformed template's vertices in template order: `x y z`, `rgb` |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | `camera` → `deformstream/template`: the canonical template frame (scale left out; it is 1 unless `scale` is on) |
//! | `/deformstream/template_mesh` | `visualization_msgs/msg/Marker` | with `--record-mesh` only (about 1.4 MB a frame before compression): the deformed template as a `TRIANGLE_LIST` in correspondence colours |
//! | `/deformstream/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | tracking state (level OK tracking, WARN cold/lost, STALE empty/searching, ERROR a skipped frame, with the reason), inlier ratio, residuals, evaluations |
//!
//! Frames without a registration (empty scans, `Searching`) get their diagnostics only.
//!
//! With several people ([`Topics::people`], `run --people N`) the same topics carry everyone
//! registered in the frame:
//!
//! - the scan and template clouds hold each person's points one after the other, with a
//!   `person` field (`uint32`, the track's id) after the fields above;
//! - `/tf` holds one transform per person, `camera` → `deformstream/template/<id>`;
//! - the mesh is one marker per person, its `id` the track's id;
//! - the diagnostics hold a status of the frame first (`deformstream: people`: the ids in
//!   view and the identity events), then one per person (`deformstream: person <id>`).
//!
//! With the inputs ([`McapSink::create`]'s `inputs`, `run --record-inputs`) every frame also
//! goes out as it came in, on the topics a bag is read from: `/camera/depth/image_raw`
//! (`Image`, 16UC1 millimetres), `/camera/depth/camera_info`, `/camera/color/image_raw`
//! (rgb8) where there is colour, or `/camera/depth/points` (`PointCloud2`) for cloud frames.
//! Such a recording replays through the node like any bag.

use super::cdr::CdrWriter;
use super::msgs::{
    camera_info, diagnostic_array, image, point_cloud2, point_cloud2_grid, tf_message,
    triangle_list_marker, Level, MsgType, PointFieldDef, PointType, Status, Transform,
    CAMERA_INFO_TYPE, DIAGNOSTIC_ARRAY_TYPE, IMAGE_TYPE, MARKER_TYPE, POINT_CLOUD2_TYPE,
    TF_MESSAGE_TYPE,
};
use crate::frame::FrameData;
use crate::people::IdentityEvent;
use crate::pipeline::{FrameOutput, FrameSink, LiveStats, SkippedFrame};
use crate::register::{scan_colors, RegistrationResult, TrackState};
use crate::viz::registration::TemplateViz;
use glam::Vec3;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The camera's frame id.
pub const CAMERA_FRAME: &str = "camera";
/// The template's canonical frame id.
pub const TEMPLATE_FRAME: &str = "deformstream/template";

/// Topic names.
pub const SCAN_TOPIC: &str = "/deformstream/scan";
/// The namespace of every result topic (a bag reader does not take them for inputs).
pub const RESULTS_PREFIX: &str = "/deformstream/";
/// The deformed template.
pub const TEMPLATE_TOPIC: &str = "/deformstream/template";
/// The pose.
pub const TF_TOPIC: &str = "/tf";
/// Tracking state and fit.
pub const DIAGNOSTICS_TOPIC: &str = "/deformstream/diagnostics";
/// The deformed template as a mesh (`--record-mesh`).
pub const MESH_TOPIC: &str = "/deformstream/template_mesh";

const SCAN_FIELDS: [PointFieldDef; 6] = [
    ("x", 0, PointType::F32),
    ("y", 4, PointType::F32),
    ("z", 8, PointType::F32),
    ("rgb", 12, PointType::F32),
    ("vertex", 16, PointType::U32),
    ("distance", 20, PointType::F32),
];
const TEMPLATE_FIELDS: [PointFieldDef; 4] = [
    ("x", 0, PointType::F32),
    ("y", 4, PointType::F32),
    ("z", 8, PointType::F32),
    ("rgb", 12, PointType::F32),
];
/// The scan's fields with several people: the person's id after the others.
const PEOPLE_SCAN_FIELDS: [PointFieldDef; 7] = [
    SCAN_FIELDS[0],
    SCAN_FIELDS[1],
    SCAN_FIELDS[2],
    SCAN_FIELDS[3],
    SCAN_FIELDS[4],
    SCAN_FIELDS[5],
    ("person", 24, PointType::U32),
];
/// The template's fields with several people.
const PEOPLE_TEMPLATE_FIELDS: [PointFieldDef; 5] = [
    TEMPLATE_FIELDS[0],
    TEMPLATE_FIELDS[1],
    TEMPLATE_FIELDS[2],
    TEMPLATE_FIELDS[3],
    ("person", 16, PointType::U32),
];

/// What goes out besides the results every recording has.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Topics {
    /// The frames as they came in, on the input topics (`run --record-inputs`).
    pub inputs: bool,
    /// The deformed template as a `visualization_msgs/Marker` triangle list on
    /// [`MESH_TOPIC`] (`run --record-mesh`).
    pub mesh: bool,
    /// Several people tracked (`run --people N`): the layout of the module documentation.
    pub people: bool,
}

/// Errors of a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created or written.
    #[error("MCAP recording {path}: {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
}

/// What a recording wrote.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RecordReport {
    /// Messages written, all topics.
    pub messages: u64,
    /// Frames with a registration on the point-cloud and tf topics.
    pub registered: u64,
}

/// Where the result messages go: an MCAP file ([`McapFile`]) or live topics
/// (`ros2::live`). Topics are opened once, then messages are sent on them.
pub trait Outlet {
    /// Opens `topic` for messages of type `ty`; the handle [`Outlet::send`] takes.
    fn open(&mut self, topic: &str, ty: &MsgType) -> Result<u16, String>;
    /// Sends one CDR message stamped `stamp_s` (sensor time, seconds) on `topic`; hands
    /// the buffer back for the next message. A failure is the outlet's to report.
    fn send(&mut self, topic: u16, stamp_s: f64, message: Vec<u8>) -> Vec<u8>;
    /// Messages sent so far, all topics.
    fn sent(&self) -> u64;
}

/// A [`FrameSink`] turning every frame into the messages of the module documentation and
/// handing them to an [`Outlet`].
pub struct RosResults<O: Outlet> {
    outlet: O,
    template: TemplateViz,
    channels: Channels,
    people: bool,
    registered: u64,
    last_stamp_s: f64,
    colors: Vec<[u8; 3]>,
    data: Vec<u8>,
    template_data: Vec<u8>,
    msg: Vec<u8>,
}

/// One registration of a frame to send: the person's id (several people), scan and fit.
struct Fitted<'a> {
    person: Option<u32>,
    scan: &'a [Vec3],
    r: &'a RegistrationResult,
}

/// The results recorded into an MCAP file (`run --record`).
pub type McapSink = RosResults<McapFile>;

/// An MCAP file being written (profile `ros2`, `ros2msg` schemas, CDR messages).
pub struct McapFile {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    sequence: u32,
    messages: u64,
    first_error: Option<String>,
}

#[derive(Clone, Copy)]
struct Channels {
    scan: u16,
    template: u16,
    tf: u16,
    diagnostics: u16,
    inputs: Option<InputChannels>,
    mesh: Option<u16>,
}

#[derive(Clone, Copy)]
struct InputChannels {
    depth: u16,
    info: u16,
    color: u16,
    points: u16,
}

/// The input topics of a recording with its inputs (those a bag is read from).
pub const DEPTH_TOPIC: &str = "/camera/depth/image_raw";
/// The intrinsics of the recorded depth.
pub const CAMERA_INFO_TOPIC: &str = "/camera/depth/camera_info";
/// Recorded colour.
pub const COLOR_TOPIC: &str = "/camera/color/image_raw";
/// Recorded cloud frames.
pub const POINTS_TOPIC: &str = "/camera/depth/points";

impl McapFile {
    /// Creates `path`, replacing a file there.
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        let err = |message: String| RecordError::Write {
            path: path.to_path_buf(),
            message,
        };
        let file = File::create(path).map_err(|e| err(e.to_string()))?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("deformstream ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| err(e.to_string()))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            sequence: 0,
            messages: 0,
            first_error: None,
        })
    }
}

impl Outlet for McapFile {
    fn open(&mut self, topic: &str, ty: &MsgType) -> Result<u16, String> {
        let w = self.writer.as_mut().ok_or("the file is closed")?;
        let schema = w
            .add_schema(ty.name, "ros2msg", ty.schema().as_bytes())
            .map_err(|e| e.to_string())?;
        w.add_channel(schema, topic, "cdr", &BTreeMap::new())
            .map_err(|e| e.to_string())
    }

    fn send(&mut self, channel: u16, stamp_s: f64, message: Vec<u8>) -> Vec<u8> {
        let Some(w) = self.writer.as_mut() else {
            return message;
        };
        let time = (stamp_s.max(0.0) * 1e9) as u64;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: time,
            publish_time: time,
        };
        match w.write_to_known_channel(&header, &message) {
            Ok(()) => self.messages += 1,
            Err(e) => {
                // The stream is unusable after a failed write: stop, and say so at the end.
                tracing::warn!(
                    "MCAP recording {}: {e}; no more messages are written",
                    self.path.display()
                );
                self.first_error.get_or_insert(e.to_string());
                self.writer = None;
            }
        }
        message
    }

    fn sent(&self) -> u64 {
        self.messages
    }
}

impl McapSink {
    /// Creates `path` (replacing a file there) for frames registered on `template`, with
    /// the extra `topics`.
    pub fn create(path: &Path, template: TemplateViz, topics: Topics) -> Result<Self, RecordError> {
        RosResults::new(McapFile::create(path)?, template, topics).map_err(|message| {
            RecordError::Write {
                path: path.to_path_buf(),
                message,
            }
        })
    }

    /// Writes the summary and closes the file. Fails when any message could not be written.
    pub fn finish(self) -> Result<RecordReport, RecordError> {
        let registered = self.registered;
        let mut file = self.outlet;
        if let Some(mut w) = file.writer.take() {
            if let Err(e) = w.finish() {
                file.first_error.get_or_insert(e.to_string());
            }
        }
        match file.first_error {
            None => Ok(RecordReport {
                messages: file.messages,
                registered,
            }),
            Some(message) => Err(RecordError::Write {
                path: file.path,
                message,
            }),
        }
    }
}

impl<O: Outlet> RosResults<O> {
    /// Opens the result topics on `outlet` for frames registered on `template`, with the
    /// extra `topics`.
    pub fn new(mut outlet: O, template: TemplateViz, topics: Topics) -> Result<Self, String> {
        let Topics {
            inputs,
            mesh,
            people,
        } = topics;
        let mut channel = |topic: &str, ty: &MsgType| outlet.open(topic, ty);
        let mut channels = Channels {
            scan: channel(SCAN_TOPIC, &POINT_CLOUD2_TYPE)?,
            template: channel(TEMPLATE_TOPIC, &POINT_CLOUD2_TYPE)?,
            tf: channel(TF_TOPIC, &TF_MESSAGE_TYPE)?,
            diagnostics: channel(DIAGNOSTICS_TOPIC, &DIAGNOSTIC_ARRAY_TYPE)?,
            inputs: None,
            mesh: None,
        };
        if mesh {
            channels.mesh = Some(channel(MESH_TOPIC, &MARKER_TYPE)?);
        }
        if inputs {
            channels.inputs = Some(InputChannels {
                depth: channel(DEPTH_TOPIC, &IMAGE_TYPE)?,
                info: channel(CAMERA_INFO_TOPIC, &CAMERA_INFO_TYPE)?,
                color: channel(COLOR_TOPIC, &IMAGE_TYPE)?,
                points: channel(POINTS_TOPIC, &POINT_CLOUD2_TYPE)?,
            });
        }
        Ok(Self {
            outlet,
            template,
            channels,
            people,
            registered: 0,
            last_stamp_s: 0.0,
            colors: Vec::new(),
            data: Vec::new(),
            template_data: Vec::new(),
            msg: Vec::new(),
        })
    }

    /// The outlet, for what it reports.
    pub fn outlet(&self) -> &O {
        &self.outlet
    }

    /// Frames with a registration sent so far.
    pub fn registered(&self) -> u64 {
        self.registered
    }

    fn write(&mut self, channel: u16, stamp_s: f64, message: Vec<u8>) -> Vec<u8> {
        self.outlet.send(channel, stamp_s, message)
    }

    /// The frame as it came in, on the input topics.
    fn input(&mut self, out: &FrameOutput, ch: InputChannels) {
        let t = out.sensor_time;
        let cam = &out.frame.camera;
        match &out.frame.data {
            FrameData::Rgbd { depth, rgb } => {
                // Millimetres, whatever the recording's raw units.
                let to_mm = 1000.0 / cam.depth_scale_per_metre.max(f32::MIN_POSITIVE);
                self.data.clear();
                for &d in &depth.data {
                    let mm = if to_mm == 1.0 {
                        d
                    } else {
                        (d as f32 * to_mm).round().min(u16::MAX as f32) as u16
                    };
                    self.data.extend_from_slice(&mm.to_le_bytes());
                }
                let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
                image(
                    &mut w,
                    t,
                    CAMERA_FRAME,
                    depth.width,
                    depth.height,
                    "16UC1",
                    2 * depth.width,
                    &self.data,
                );
                self.msg = self.write(ch.depth, t, w.finish());
                if let Some(rgb) = rgb {
                    let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
                    image(
                        &mut w,
                        t,
                        CAMERA_FRAME,
                        rgb.width,
                        rgb.height,
                        "rgb8",
                        3 * rgb.width,
                        &rgb.data,
                    );
                    self.msg = self.write(ch.color, t, w.finish());
                }
            }
            FrameData::Cloud(c) => {
                self.data.clear();
                for (i, p) in c.points.iter().enumerate() {
                    for v in p.to_array() {
                        self.data.extend_from_slice(&v.to_le_bytes());
                    }
                    let col = c
                        .colors
                        .as_ref()
                        .and_then(|cs| cs.get(i))
                        .copied()
                        .unwrap_or([255; 3]);
                    self.data.extend_from_slice(&packed_rgb(col).to_le_bytes());
                }
                let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
                let grid = c.organised.unwrap_or((c.points.len() as u32, 1));
                point_cloud2_grid(
                    &mut w,
                    t,
                    CAMERA_FRAME,
                    &TEMPLATE_FIELDS,
                    16,
                    grid,
                    &self.data,
                );
                self.msg = self.write(ch.points, t, w.finish());
            }
        }
        let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
        camera_info(&mut w, t, CAMERA_FRAME, &cam.intrinsics);
        self.msg = self.write(ch.info, t, w.finish());
    }

    /// The clouds, meshes and transforms of this frame's registrations (one, or one per
    /// registered person); nothing when there is none.
    fn send_registrations(&mut self, t: f64, fitted: &[Fitted]) {
        if fitted.is_empty() {
            return;
        }
        let n_vertices = self.template.colors.len();
        // The scans with their correspondence, and the deformed templates.
        self.data.clear();
        self.template_data.clear();
        let (mut scans, mut templates) = (0, 0);
        for f in fitted {
            let hits = &f.r.scan_to_template;
            if hits.len() == f.scan.len() {
                let tv = &self.template;
                scan_colors(hits, &tv.triangles, &tv.colors, &mut self.colors);
                for ((p, h), c) in f.scan.iter().zip(hits).zip(&self.colors) {
                    for v in p.to_array() {
                        self.data.extend_from_slice(&v.to_le_bytes());
                    }
                    self.data.extend_from_slice(&packed_rgb(*c).to_le_bytes());
                    self.data.extend_from_slice(&h.vertex.to_le_bytes());
                    self.data.extend_from_slice(&h.distance.to_le_bytes());
                    if let Some(id) = f.person {
                        self.data.extend_from_slice(&id.to_le_bytes());
                    }
                }
                scans += 1;
            }
            if f.r.vertices.len() == n_vertices {
                for (p, c) in f.r.vertices.iter().zip(&self.template.colors) {
                    for v in p.to_array() {
                        self.template_data.extend_from_slice(&v.to_le_bytes());
                    }
                    self.template_data
                        .extend_from_slice(&packed_rgb(*c).to_le_bytes());
                    if let Some(id) = f.person {
                        self.template_data.extend_from_slice(&id.to_le_bytes());
                    }
                }
                templates += 1;
            }
        }
        let (scan_fields, template_fields): (&[PointFieldDef], &[PointFieldDef]) = if self.people {
            (&PEOPLE_SCAN_FIELDS, &PEOPLE_TEMPLATE_FIELDS)
        } else {
            (&SCAN_FIELDS, &TEMPLATE_FIELDS)
        };
        let step = |fields: &[PointFieldDef]| 4 * fields.len() as u32;
        if scans > 0 {
            let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
            let data = std::mem::take(&mut self.data);
            point_cloud2(
                &mut w,
                t,
                CAMERA_FRAME,
                scan_fields,
                step(scan_fields),
                &data,
            );
            self.data = data;
            self.msg = self.write(self.channels.scan, t, w.finish());
        }
        if templates > 0 {
            let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
            let data = std::mem::take(&mut self.template_data);
            point_cloud2(
                &mut w,
                t,
                CAMERA_FRAME,
                template_fields,
                step(template_fields),
                &data,
            );
            self.template_data = data;
            self.msg = self.write(self.channels.template, t, w.finish());
        }
        if let Some(ch) = self.channels.mesh {
            for f in fitted.iter().filter(|f| f.r.vertices.len() == n_vertices) {
                let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
                triangle_list_marker(
                    &mut w,
                    t,
                    CAMERA_FRAME,
                    ("deformstream/template", f.person.unwrap_or(0) as i32),
                    &f.r.vertices,
                    &self.template.triangles,
                    &self.template.colors,
                );
                self.msg = self.write(ch, t, w.finish());
            }
        }
        let children: Vec<String> = fitted
            .iter()
            .map(|f| match f.person {
                Some(id) => format!("{TEMPLATE_FRAME}/{id}"),
                None => TEMPLATE_FRAME.to_string(),
            })
            .collect();
        let transforms: Vec<Transform> = fitted
            .iter()
            .zip(&children)
            .map(|(f, child)| Transform {
                child,
                rotation: f.r.pose.rotation,
                translation: f.r.pose.translation,
            })
            .collect();
        let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
        tf_message(&mut w, t, CAMERA_FRAME, &transforms);
        self.msg = self.write(self.channels.tf, t, w.finish());
        self.registered += 1;
    }

    fn send_diagnostics(&mut self, t: f64, statuses: &[Status]) {
        let mut w = CdrWriter::reusing(std::mem::take(&mut self.msg));
        diagnostic_array(&mut w, t, CAMERA_FRAME, statuses);
        self.msg = self.write(self.channels.diagnostics, t, w.finish());
    }

    /// A frame of one person: its registration and one status.
    fn one_person(&mut self, out: &FrameOutput, live: &LiveStats) {
        let t = out.sensor_time;
        let r = out.registration.as_ref();
        let fitted: Vec<Fitted> = r
            .filter(|r| r.state.is_some_and(TrackState::fitted_this_frame))
            .map(|r| Fitted {
                person: None,
                scan: &out.scan.points,
                r,
            })
            .into_iter()
            .collect();
        self.send_registrations(t, &fitted);
        let (level, message) = state_level(r.and_then(|r| r.state));
        let mut values = vec![
            ("frame", out.frame.name.clone()),
            ("scan_points", out.scan.points.len().to_string()),
            ("passed_over", out.passed_over.to_string()),
            ("skipped_so_far", live.skipped.to_string()),
        ];
        if let Some(r) = r.filter(|_| level != Level::Stale) {
            values.extend(fit_values(r));
        }
        let status = Status {
            level,
            name: "deformstream: registration",
            message,
            values: &values,
        };
        self.send_diagnostics(t, &[status]);
    }

    /// A frame of several people: everyone registered, a status of the frame and one per
    /// person.
    fn several_people(&mut self, out: &FrameOutput, live: &LiveStats) {
        let t = out.sensor_time;
        let fitted: Vec<Fitted> = out
            .people
            .iter()
            .filter(|p| {
                p.registration
                    .state
                    .is_some_and(TrackState::fitted_this_frame)
            })
            .map(|p| Fitted {
                person: Some(p.id),
                scan: &p.scan.points,
                r: &p.registration,
            })
            .collect();
        self.send_registrations(t, &fitted);
        let levels: Vec<(Level, &str)> = out
            .people
            .iter()
            .map(|p| state_level(p.registration.state))
            .collect();
        let level = if levels.is_empty() {
            Level::Stale
        } else if levels.iter().any(|(l, _)| *l == Level::Warn) {
            Level::Warn
        } else if levels.iter().any(|(l, _)| *l == Level::Ok) {
            Level::Ok
        } else {
            Level::Stale
        };
        let ids: Vec<String> = out.people.iter().map(|p| p.id.to_string()).collect();
        let message = match ids.len() {
            0 => "no person in view".to_string(),
            1 => "1 person".to_string(),
            n => format!("{n} people"),
        };
        let events: Vec<String> = out
            .identity_events
            .iter()
            .map(|e| match e {
                IdentityEvent::New(id) => format!("new {id}"),
                IdentityEvent::Reidentified(id) => format!("re-identified {id}"),
                IdentityEvent::Forgotten(id) => format!("forgotten {id}"),
            })
            .collect();
        let scan_points: usize = out.people.iter().map(|p| p.scan.points.len()).sum();
        let frame_values = vec![
            ("frame", out.frame.name.clone()),
            ("people", ids.join(" ")),
            ("identity_events", events.join(", ")),
            ("scan_points", scan_points.to_string()),
            ("passed_over", out.passed_over.to_string()),
            ("skipped_so_far", live.skipped.to_string()),
        ];
        let names: Vec<String> = out
            .people
            .iter()
            .map(|p| format!("deformstream: person {}", p.id))
            .collect();
        let person_values: Vec<Vec<(&str, String)>> = out
            .people
            .iter()
            .zip(&levels)
            .map(|(p, (level, _))| {
                let mut v = vec![
                    ("id", p.id.to_string()),
                    ("scan_points", p.scan.points.len().to_string()),
                ];
                if *level != Level::Stale {
                    v.extend(fit_values(&p.registration));
                }
                v
            })
            .collect();
        let mut statuses = vec![Status {
            level,
            name: "deformstream: people",
            message: &message,
            values: &frame_values,
        }];
        for ((name, (level, message)), values) in names.iter().zip(&levels).zip(&person_values) {
            statuses.push(Status {
                level: *level,
                name,
                message,
                values,
            });
        }
        self.send_diagnostics(t, &statuses);
    }
}

/// The diagnostics level and message of a tracking state.
fn state_level(state: Option<TrackState>) -> (Level, &'static str) {
    match state {
        Some(TrackState::Tracking) => (Level::Ok, "tracking"),
        Some(TrackState::Cold) => (Level::Warn, "cold start"),
        Some(TrackState::Lost) => (Level::Warn, "track lost"),
        Some(TrackState::Empty) => (Level::Stale, "no person in view"),
        Some(TrackState::Searching) => (Level::Stale, "searching"),
        None => (Level::Stale, "not registered"),
    }
}

/// The fit figures of a registration's status.
fn fit_values(r: &RegistrationResult) -> [(&'static str, String); 7] {
    let q = r.quality;
    [
        ("inlier_ratio", format!("{:.4}", q.inlier_ratio)),
        ("median_residual_mm", format!("{:.2}", q.median_mm)),
        ("p95_residual_mm", format!("{:.2}", q.p95_mm)),
        ("evaluations", r.iterations.to_string()),
        ("energy", format!("{:.6e}", r.energy.total())),
        ("redetected", r.redetected.to_string()),
        ("register_ms", format!("{:.2}", r.timings.total_ms)),
    ]
}

/// An RGB colour as PCL packs it into a `float32` field: the bits of `0x00RRGGBB`.
pub fn packed_rgb(c: [u8; 3]) -> f32 {
    f32::from_bits(((c[0] as u32) << 16) | ((c[1] as u32) << 8) | c[2] as u32)
}

impl<O: Outlet> FrameSink for RosResults<O> {
    fn frame(&mut self, out: &FrameOutput, live: &LiveStats) {
        self.last_stamp_s = out.sensor_time;
        if let Some(ch) = self.channels.inputs {
            self.input(out, ch);
        }
        if self.people {
            self.several_people(out, live);
        } else {
            self.one_person(out, live);
        }
    }

    fn skipped(&mut self, skip: &SkippedFrame) {
        // A skipped frame has no sensor time of its own: it goes out at the last one.
        let t = self.last_stamp_s;
        let values = [
            ("frame", skip.name.clone()),
            ("index", skip.index.to_string()),
        ];
        let message = format!("frame skipped: {}", skip.reason);
        let name = if self.people {
            "deformstream: people"
        } else {
            "deformstream: registration"
        };
        let status = Status {
            level: Level::Error,
            name,
            message: &message,
            values: &values,
        };
        self.send_diagnostics(t, &[status]);
    }
}
