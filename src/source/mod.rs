//! Recording readers: a [`Recording`] lists its frames lazily as [`FrameRef`]s (paths and
//! timestamps, no pixel data) and [`decode`] reads one frame from disk. Splitting listing
//! from decoding lets the pipeline run decoding on its own thread and never hold a whole
//! recording in memory.
//!
//! Layouts recognised by [`open`], in this order:
//! - TUM RGB-D: `depth.txt` (+ optional `rgb.txt`) or `associations.txt` ([`tum`]);
//! - Redwood / Open3D: a `depth/` folder with optional `color/` ([`redwood`]);
//! - a folder of `.ply` or of `.pcd` point-cloud frames;
//! - a folder of 16-bit depth `.png` images (millimetres unless a camera says otherwise);
//! - a folder of headerless little-endian `u16` depth dumps, recognised by their size
//!   (`2·width·height` bytes for the camera's resolution, 640×480 by default);
//! - a single `.png`, `.ply`, `.pcd` or raw dump file, as a one-frame recording.
//!
//! Camera precedence: the explicit override (CLI `--camera`) beats a `camera.toml` in the
//! recording (for a single file: beside it), which beats the layout default
//! (TUM → [`CameraConfig::tum`], others → [`CameraConfig::kinect_v1_mm`], reported as
//! assumed). Layouts without timestamps get them synthesised at [`SYNTH_FPS`].
//!
//! Bad input: problems with the recording as a whole (missing folder, unknown layout,
//! unparsable index, depth resolution ≠ camera) are errors from [`open`]; problems with one
//! frame (missing, corrupt or truncated file, wrong bit depth, RGB/depth size mismatch) are
//! errors from [`decode`] that the pipeline counts as a skipped frame; out-of-order
//! timestamps and unpaired images are listed in [`Recording::warnings`].

pub mod camera_file;
pub mod depth_stats;
pub mod mcap_bag;
pub mod natural_order;
pub mod redwood;
pub mod tum;

use crate::camera::CameraConfig;
use crate::frame::{DepthImage, Frame, FrameData};
use crate::io::png_depth::{self, DepthPngReader};
use crate::io::{self, CloudReport, FileError};
use std::cell::RefCell;
use std::path::{Path, PathBuf};

pub use camera_file::{load_camera_file, CAMERA_FILE};

/// Frame rate used to synthesise timestamps for layouts that have none.
pub const SYNTH_FPS: f64 = 30.0;

/// Timestamp of frame `index` in a layout without timestamps.
pub fn synth_timestamp(index: usize) -> f64 {
    index as f64 / SYNTH_FPS
}

/// Everything that can go wrong reading a recording: the same enum as the file readers'
/// [`FileError`] (every variant names the file), so errors pass through without conversion.
pub use crate::io::FileError as SourceError;

/// The layout a recording was recognised as.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum RecordingFormat {
    /// TUM RGB-D benchmark layout.
    Tum,
    /// Redwood / Open3D `color/` + `depth/` layout.
    Redwood,
    /// Headerless little-endian u16 depth dumps.
    RawDepth,
    /// A directory of 16-bit depth PNGs (or a single one).
    DepthPng,
    /// A directory of PLY point-cloud frames.
    Ply,
    /// A directory of PCD point-cloud frames.
    Pcd,
    /// A ROS 2 bag in MCAP storage (a `.mcap` file or a rosbag2 folder).
    Mcap,
}

impl RecordingFormat {
    /// Short human-readable name.
    pub fn describe(&self) -> &'static str {
        match self {
            Self::Tum => "TUM RGB-D",
            Self::Redwood => "Redwood/Open3D (color/ + depth/)",
            Self::RawDepth => "raw little-endian u16 depth dumps",
            Self::DepthPng => "16-bit depth PNG images",
            Self::Ply => "PLY point clouds",
            Self::Pcd => "PCD point clouds",
            Self::Mcap => "ROS 2 bag (MCAP)",
        }
    }

    /// True for layouts whose frames are depth images (not point clouds).
    pub fn is_depth(&self) -> bool {
        !matches!(self, Self::Ply | Self::Pcd)
    }
}

/// Where a recording's camera came from.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub enum CameraSource {
    /// The caller's explicit override (`--camera`).
    Override,
    /// A camera file belonging to the recording.
    RecordingFile(PathBuf),
    /// The layout's default intrinsics: assumed, not known.
    LayoutDefault,
    /// A bag's `sensor_msgs/msg/CameraInfo` topic.
    Topic(String),
}

impl CameraSource {
    /// True when the intrinsics are a guess (no camera file, no override).
    pub fn is_assumed(&self) -> bool {
        matches!(self, Self::LayoutDefault)
    }
}

/// Where one frame lives on disk; decoded by [`decode`].
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRef {
    /// 0-based position in the recording.
    pub index: usize,
    /// Sensor timestamp in seconds (synthesised at 30 Hz for layouts without timestamps).
    pub timestamp: f64,
    /// The depth image, raw dump or point-cloud file.
    pub path: PathBuf,
    /// The colour image, when the layout pairs one with the depth.
    pub rgb_path: Option<PathBuf>,
}

/// An opened recording: its layout, camera and frame list.
#[derive(Clone, Debug)]
pub struct Recording {
    /// The directory (or single file) that was opened.
    pub root: PathBuf,
    /// Recognised layout.
    pub format: RecordingFormat,
    /// Camera model: the override, else `camera.toml` in the recording, else the layout default.
    pub camera: CameraConfig,
    /// Where [`Recording::camera`] came from (so callers can say when it is assumed).
    pub camera_source: CameraSource,
    /// Frames in timestamp order.
    pub frames: Vec<FrameRef>,
    /// Non-fatal problems found while listing (e.g. an unmatched depth image, an
    /// out-of-order timestamp whose entry was dropped, a file that does not exist).
    pub warnings: Vec<String>,
    /// The opened bag of an MCAP recording (its index of frames), `None` otherwise.
    pub bag: Option<std::sync::Arc<mcap_bag::Bag>>,
}

impl Recording {
    /// Duration from first to last timestamp, seconds.
    pub fn duration(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) => b.timestamp - a.timestamp,
            _ => 0.0,
        }
    }

    /// Whether `frame` has a colour image to go with its depth.
    pub fn has_colour(&self, frame: &FrameRef) -> bool {
        match &self.bag {
            Some(bag) => bag.has_colour(frame.index),
            None => frame.rgb_path.is_some(),
        }
    }

    /// The frame's path relative to the recording root (for names and messages); for a
    /// bag, its depth topic and message number.
    pub fn frame_name(&self, frame: &FrameRef) -> String {
        if let Some(bag) = &self.bag {
            return format!("{} #{}", bag.depth_topic, frame.index);
        }
        match frame.path.strip_prefix(&self.root) {
            Ok(rel) if !rel.as_os_str().is_empty() => rel.display().to_string(),
            // A single-file recording: its root is the file itself.
            _ => frame.path.file_name().map_or_else(
                || frame.path.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
        }
    }
}

/// Which topics of a ROS 2 bag to read; `None` finds each by type and encoding.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BagTopics {
    /// The depth `sensor_msgs/msg/Image` topic.
    pub depth: Option<String>,
    /// The colour `Image` topic; `Some("none")` leaves colour out.
    pub color: Option<String>,
    /// The `sensor_msgs/msg/CameraInfo` topic.
    pub camera_info: Option<String>,
}

/// [`open`] with a choice of a bag's topics (ignored by the other layouts).
pub fn open_with(
    path: &Path,
    camera_override: Option<&CameraConfig>,
    topics: &BagTopics,
) -> Result<Recording, SourceError> {
    if mcap_bag::is_bag(path) {
        let recording = mcap_bag::open(path, camera_override, topics)?;
        check_first_frame(&recording)?;
        return Ok(recording);
    }
    open(path, camera_override)
}

/// Opens a recording directory (or a single frame file), recognising its layout.
/// `camera_override` (the CLI's `--camera`) beats the recording's own `camera.toml`, which
/// beats the layout default.
///
/// ```
/// use deformstream::source;
/// let arms = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/arms");
/// let recording = source::open(&arms, None)?;
/// assert_eq!(recording.frames.len(), 90);
/// // Frames are listed, not read: decode one when it is needed.
/// let frame = source::decode(&recording.frames[0], &recording)?;
/// assert_eq!(frame.camera.intrinsics.width, 640);
/// # Ok::<(), deformstream::source::SourceError>(())
/// ```
pub fn open(path: &Path, camera_override: Option<&CameraConfig>) -> Result<Recording, SourceError> {
    let meta = std::fs::metadata(path).map_err(|e| SourceError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    if mcap_bag::is_bag(path) {
        let recording = mcap_bag::open(path, camera_override, &BagTopics::default())?;
        check_first_frame(&recording)?;
        return Ok(recording);
    }
    let camera_dir = if meta.is_dir() {
        path.to_path_buf()
    } else {
        path.parent().map(Path::to_path_buf).unwrap_or_default()
    };
    let own_camera = camera_dir.join(CAMERA_FILE);
    // Anything at that name that is not a file (a folder, a broken link) is an error, not
    // silently the layout's default camera.
    let own = match std::fs::metadata(&own_camera) {
        Ok(_) => Some(load_camera_file(&own_camera)?),
        Err(e)
            if e.kind() == std::io::ErrorKind::NotFound
                && own_camera.symlink_metadata().is_err() =>
        {
            None
        }
        Err(e) => {
            return Err(SourceError::Io {
                path: own_camera,
                source: e,
            })
        }
    };
    // The camera matters for detection: raw dumps are recognised by their size.
    let pick = |default: CameraConfig| -> (CameraConfig, CameraSource) {
        match (camera_override, &own) {
            (Some(c), _) => (c.clone(), CameraSource::Override),
            (None, Some(c)) => (c.clone(), CameraSource::RecordingFile(own_camera.clone())),
            (None, None) => (default, CameraSource::LayoutDefault),
        }
    };
    let mut warnings = Vec::new();
    let (format, frames) = if meta.is_dir() {
        let (raw_cam, _) = pick(CameraConfig::kinect_v1_mm());
        list_directory(path, &raw_cam, &mut warnings)?
    } else {
        let (raw_cam, _) = pick(CameraConfig::kinect_v1_mm());
        let format = single_file_format(path, &raw_cam)?;
        let frame = FrameRef {
            index: 0,
            timestamp: 0.0,
            path: path.to_path_buf(),
            rgb_path: None,
        };
        (format, vec![frame])
    };
    let (camera, camera_source) = pick(match format {
        RecordingFormat::Tum => CameraConfig::tum(),
        _ => CameraConfig::kinect_v1_mm(),
    });
    let recording = Recording {
        root: path.to_path_buf(),
        format,
        camera,
        camera_source,
        frames,
        warnings,
        bag: None,
    };
    check_first_frame(&recording)?;
    Ok(recording)
}

fn single_file_format(path: &Path, cam: &CameraConfig) -> Result<RecordingFormat, SourceError> {
    match io::extension_lowercase(path).as_deref() {
        Some("png") => Ok(RecordingFormat::DepthPng),
        Some("ply") => Ok(RecordingFormat::Ply),
        Some("pcd") => Ok(RecordingFormat::Pcd),
        _ => {
            let len = std::fs::metadata(path)
                .map_err(|e| SourceError::Io {
                    path: path.to_path_buf(),
                    source: e,
                })?
                .len();
            if len == raw_frame_bytes(cam) {
                Ok(RecordingFormat::RawDepth)
            } else {
                Err(SourceError::UnknownLayout {
                    path: path.to_path_buf(),
                    why: format!(
                        "a single frame must be .png, .ply or .pcd, or a raw u16 dump of {} bytes ({}×{}); this file has {len} bytes",
                        raw_frame_bytes(cam),
                        cam.intrinsics.width,
                        cam.intrinsics.height
                    ),
                })
            }
        }
    }
}

fn raw_frame_bytes(cam: &CameraConfig) -> u64 {
    2 * u64::from(cam.intrinsics.width) * u64::from(cam.intrinsics.height)
}

/// Extensions that are never raw depth dumps (index files, images, clouds, metadata).
const NOT_RAW: [&str; 16] = [
    "png", "jpg", "jpeg", "ppm", "pgm", "ply", "pcd", "txt", "toml", "json", "md", "log", "match",
    "csv", "yaml", "yml",
];

fn list_directory(
    root: &Path,
    raw_cam: &CameraConfig,
    warnings: &mut Vec<String>,
) -> Result<(RecordingFormat, Vec<FrameRef>), SourceError> {
    if root.join("depth.txt").is_file() || root.join("associations.txt").is_file() {
        return Ok((RecordingFormat::Tum, tum::list_frames(root, warnings)?));
    }
    if redwood::detect(root) {
        return Ok((
            RecordingFormat::Redwood,
            redwood::list_frames(root, warnings)?,
        ));
    }
    let files = regular_files(root)?;
    let with_ext = |ext: &str| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = files
            .iter()
            .filter(|p| io::extension_lowercase(p).as_deref() == Some(ext))
            .cloned()
            .collect();
        natural_order::sort_paths(&mut v);
        v
    };
    let (ply, pcd, png) = (with_ext("ply"), with_ext("pcd"), with_ext("png"));
    let numbered = |paths: Vec<PathBuf>| -> Vec<FrameRef> {
        paths
            .into_iter()
            .enumerate()
            .map(|(index, path)| FrameRef {
                index,
                timestamp: synth_timestamp(index),
                path,
                rgb_path: None,
            })
            .collect()
    };
    match (ply.is_empty(), pcd.is_empty()) {
        (false, false) => {
            return Err(SourceError::UnknownLayout {
                path: root.to_path_buf(),
                why: format!(
                    "mixes {} .ply and {} .pcd files; a cloud recording holds one format",
                    ply.len(),
                    pcd.len()
                ),
            })
        }
        (false, true) => return Ok((RecordingFormat::Ply, numbered(ply))),
        (true, false) => return Ok((RecordingFormat::Pcd, numbered(pcd))),
        (true, true) => {}
    }
    if !png.is_empty() {
        return Ok((RecordingFormat::DepthPng, numbered(png)));
    }
    let want = raw_frame_bytes(raw_cam);
    let mut raw = Vec::new();
    let mut rejected = 0usize;
    for p in &files {
        let hidden = p
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'));
        let known = io::extension_lowercase(p).is_some_and(|e| NOT_RAW.contains(&e.as_str()));
        if hidden || known {
            continue;
        }
        let len = std::fs::metadata(p)
            .map_err(|e| SourceError::Io {
                path: p.clone(),
                source: e,
            })?
            .len();
        if len == want {
            raw.push(p.clone());
        } else {
            rejected += 1;
            warnings.push(format!(
                "{}: {len} bytes, not a {}×{} raw u16 depth dump ({want} bytes); skipped",
                p.display(),
                raw_cam.intrinsics.width,
                raw_cam.intrinsics.height
            ));
        }
    }
    if !raw.is_empty() {
        natural_order::sort_paths(&mut raw);
        return Ok((RecordingFormat::RawDepth, numbered(raw)));
    }
    if files.is_empty() && rejected == 0 {
        return Err(SourceError::Empty {
            path: root.to_path_buf(),
            what: "the directory holds no frame files".into(),
        });
    }
    Err(SourceError::UnknownLayout {
        path: root.to_path_buf(),
        why: format!(
            "looked for depth.txt/associations.txt (TUM), depth/ (Redwood), .ply, .pcd or .png frames, \
             or raw u16 dumps of {want} bytes ({}×{}; set another size in {CAMERA_FILE}); {} files matched none",
            raw_cam.intrinsics.width,
            raw_cam.intrinsics.height,
            files.len()
        ),
    })
}

/// Regular files directly inside `dir`.
fn regular_files(dir: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let rd = std::fs::read_dir(dir).map_err(|e| SourceError::Io {
        path: dir.to_path_buf(),
        source: e,
    })?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| SourceError::Io {
            path: dir.to_path_buf(),
            source: e,
        })?;
        let p = entry.path();
        if p.is_file() {
            out.push(p);
        }
    }
    Ok(out)
}

/// Regular files in `dir` with one of `exts` (lower case, no dot).
pub(crate) fn files_with_ext(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>, SourceError> {
    Ok(regular_files(dir)?
        .into_iter()
        .filter(|p| io::extension_lowercase(p).is_some_and(|e| exts.contains(&e.as_str())))
        .collect())
}

/// A recording whose depth images do not match its camera cannot be back-projected at all,
/// so that is an `open` error, found by reading only the first image's PNG header.
fn check_first_frame(rec: &Recording) -> Result<(), SourceError> {
    if !matches!(
        rec.format,
        RecordingFormat::Tum | RecordingFormat::Redwood | RecordingFormat::DepthPng
    ) {
        return Ok(());
    }
    let Some(first) = rec.frames.iter().find(|f| f.path.is_file()) else {
        return Ok(());
    };
    let header = png_depth::probe_png(&first.path)?;
    if !header.is_depth16() {
        return Err(SourceError::Format {
            path: first.path.clone(),
            expected: "a 16-bit grayscale depth PNG".into(),
            got: header.describe(),
        });
    }
    check_depth_size(rec, &first.path, header.width, header.height)
}

pub(super) fn check_depth_size(
    rec: &Recording,
    path: &Path,
    width: u32,
    height: u32,
) -> Result<(), SourceError> {
    let i = &rec.camera.intrinsics;
    if (width, height) != (i.width, i.height) {
        return Err(SourceError::Format {
            path: path.to_path_buf(),
            expected: format!(
                "{}×{} depth to match the camera `{}` (give another with a camera.toml or --camera)",
                i.width, i.height, rec.camera.name
            ),
            got: format!("{width}×{height}"),
        });
    }
    Ok(())
}

thread_local! {
    /// Each decoding thread keeps its compressed-file buffer between frames.
    static PNG_READER: RefCell<DepthPngReader> = RefCell::new(DepthPngReader::new());
}

/// Reads and decodes one frame.
pub fn decode(frame: &FrameRef, recording: &Recording) -> Result<Frame, SourceError> {
    let (f, report) = decode_with_report(frame, recording)?;
    if let Some(r) = report.filter(|r| r.non_finite > 0) {
        tracing::debug!("{}: {}", frame.path.display(), r.summary());
    }
    Ok(f)
}

/// Reads and decodes one frame; for point-cloud frames also returns what the reader found
/// (NaN/Inf points counted and dropped or kept).
pub fn decode_with_report(
    frame: &FrameRef,
    rec: &Recording,
) -> Result<(Frame, Option<CloudReport>), SourceError> {
    let missing = |e: FileError, what: &'static str| -> SourceError {
        match e {
            FileError::Io { path, source } if source.kind() == std::io::ErrorKind::NotFound => {
                SourceError::Missing { path, what }
            }
            other => other,
        }
    };
    let mut report = None;
    let data = match rec.format {
        RecordingFormat::Mcap => match &rec.bag {
            Some(bag) => mcap_bag::decode(frame, rec, bag)?,
            None => {
                return Err(SourceError::format(
                    &frame.path,
                    "an opened bag",
                    "a recording of format MCAP without one",
                ))
            }
        },
        RecordingFormat::Tum | RecordingFormat::Redwood | RecordingFormat::DepthPng => {
            let mut depth = DepthImage {
                width: 0,
                height: 0,
                data: Vec::new(),
            };
            PNG_READER
                .with(|r| r.borrow_mut().read_into(&frame.path, &mut depth))
                .map_err(|e| missing(e, "depth image"))?;
            check_depth_size(rec, &frame.path, depth.width, depth.height)?;
            let rgb = match &frame.rgb_path {
                Some(p) => {
                    let rgb = io::rgb_image::read_rgb(p).map_err(|e| missing(e, "colour image"))?;
                    if (rgb.width, rgb.height) != (depth.width, depth.height) {
                        return Err(SourceError::Format {
                            path: p.clone(),
                            expected: format!(
                                "a colour image of the depth image's size {}×{} ({})",
                                depth.width,
                                depth.height,
                                frame.path.display()
                            ),
                            got: format!("{}×{}", rgb.width, rgb.height),
                        });
                    }
                    Some(rgb)
                }
                None => None,
            };
            FrameData::Rgbd { depth, rgb }
        }
        RecordingFormat::RawDepth => {
            let i = &rec.camera.intrinsics;
            let depth = io::raw_depth::read_raw_depth(&frame.path, i.width, i.height)
                .map_err(|e| missing(e, "raw depth dump"))?;
            FrameData::Rgbd { depth, rgb: None }
        }
        RecordingFormat::Ply | RecordingFormat::Pcd => {
            let (cloud, r) =
                io::read_point_cloud(&frame.path).map_err(|e| missing(e, "point cloud"))?;
            report = Some(r);
            FrameData::Cloud(cloud)
        }
    };
    Ok((
        Frame {
            index: frame.index,
            timestamp: frame.timestamp,
            name: rec.frame_name(frame),
            camera: rec.camera.clone(),
            data,
        },
        report,
    ))
}
