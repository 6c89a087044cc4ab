//! Streams pipeline output to rerun: spawn a local viewer, connect to a running one over gRPC,
//! serve the web viewer, or save an `.rrd` file. Logging never stops the run: when the viewer
//! goes away the SDK drops data with a warning and the pipeline carries on. A viewer that never
//! starts is the exception (measured: spawned without a display it exits, and the stream to it
//! blocks the run), so spawning needs a display.

use super::entities as ent;
use super::registration::TemplateViz;
use crate::camera::CameraConfig;
use crate::frame::FrameData;
use crate::pipeline::{FrameOutput, FrameSink, LiveStats, SkippedFrame};
use crate::register::{RegistrationResult, TrackState};
use std::path::{Path, PathBuf};

/// Where the rerun stream goes.
#[derive(Clone, Debug, PartialEq)]
pub enum ViewerTarget {
    /// Spawn a local viewer process (`rerun` from PATH or the project's `.venv`).
    Spawn,
    /// Connect to a running viewer at this gRPC URL (`rerun+http://HOST:PORT/proxy`).
    Connect(String),
    /// Host a gRPC server and the web viewer in this process.
    Serve {
        /// Port of the web viewer's HTTP server.
        web_port: u16,
        /// Port of the gRPC server the web viewer connects to.
        grpc_port: u16,
    },
    /// Write an `.rrd` file.
    Save(PathBuf),
}

/// What to log besides the scan.
#[derive(Clone, Debug)]
pub struct VizOptions {
    /// Log the depth image every frame.
    pub depth_image: bool,
    /// Log the colour image every frame.
    pub rgb_image: bool,
    /// Radius of scan points, metres.
    pub point_radius_m: f32,
    /// Colour a registered scan by its template correspondence (false: RGB / normal shading).
    pub correspondence_colors: bool,
    /// Correspondence lines logged per registered frame (a subsample; 0: none).
    pub correspondence_lines: usize,
}

impl Default for VizOptions {
    fn default() -> Self {
        Self {
            depth_image: true,
            rgb_image: true,
            point_radius_m: 0.004,
            correspondence_colors: true,
            correspondence_lines: 200,
        }
    }
}

/// Errors setting up the viewer stream.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// The rerun SDK refused to create the stream (bad URL, unwritable file, no viewer binary).
    #[error("rerun ({target}): {message}")]
    Stream {
        /// Which target was asked for.
        target: String,
        /// The SDK's message.
        message: String,
    },
}

/// A rerun recording stream plus the web-viewer server guard when serving.
pub struct RerunSink {
    rec: rerun::RecordingStream,
    opts: VizOptions,
    camera_logged: Option<CameraConfig>,
    log_errors: u64,
    /// Template triangles and colours (loaded on the first registered frame).
    template: Option<TemplateViz>,
    template_logged: bool,
    last_state: Option<TrackState>,
    /// The last frame's subject height was settled (a log line when it settles).
    height_settled: bool,
    /// Several people: the ids whose static template parts were logged.
    people_logged: std::collections::BTreeSet<u32>,
    /// Keeps the web-viewer HTTP server alive while the sink lives.
    _web: Option<Box<dyn std::any::Any>>,
}

/// Finds a `rerun` viewer binary: PATH first, then the project's `.venv` (scripts/setup-viewer-check.sh).
pub fn find_viewer_binary() -> Option<PathBuf> {
    let exe = "rerun";
    if let Some(paths) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&paths) {
            let p = dir.join(exe);
            if p.is_file() {
                return Some(p);
            }
        }
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(".venv/bin")
        .join(exe);
    venv.is_file().then_some(venv)
}

/// Whether a spawned viewer can open a window. On Linux and the BSDs that needs an X11 or
/// Wayland display: without one the viewer exits at start-up and the stream to it blocks.
pub fn display_available() -> bool {
    display_in(|name| std::env::var_os(name))
}

/// [`display_available`] with the environment looked up by `var`.
fn display_in(var: impl Fn(&str) -> Option<std::ffi::OsString>) -> bool {
    if cfg!(any(target_os = "macos", target_os = "windows")) {
        return true;
    }
    ["DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"]
        .iter()
        .any(|name| var(name).is_some_and(|v| !v.is_empty()))
}

impl RerunSink {
    /// Opens the stream. `recording_name` labels the recording in the viewer.
    pub fn open(
        target: &ViewerTarget,
        recording_name: &str,
        opts: VizOptions,
    ) -> Result<Self, VizError> {
        let builder =
            rerun::RecordingStreamBuilder::new(ent::APP_ID).recording_name(recording_name);
        let err = |what: &str, e: &dyn std::fmt::Display| VizError::Stream {
            target: what.to_string(),
            message: e.to_string(),
        };
        let mut web = None;
        let rec = match target {
            ViewerTarget::Save(path) => builder
                .save(path)
                .map_err(|e| err(&format!("save {}", path.display()), &e))?,
            ViewerTarget::Connect(url) => builder
                .connect_grpc_opts(url.clone())
                .map_err(|e| err(&format!("connect {url}"), &e))?,
            ViewerTarget::Spawn => {
                let bin = find_viewer_binary().ok_or_else(|| VizError::Stream {
                    target: "spawn".into(),
                    message: "no `rerun` viewer on PATH or in .venv; install it with \
                              `pip install rerun-sdk==0.36.3`, or use --viewer save FILE.rrd"
                        .into(),
                })?;
                if !display_available() {
                    return Err(VizError::Stream {
                        target: "spawn".into(),
                        message: "no display (DISPLAY and WAYLAND_DISPLAY are unset), so a \
                                  viewer cannot open a window; use --viewer save FILE.rrd, or \
                                  --viewer serve for the web viewer"
                            .into(),
                    });
                }
                let opts = rerun::SpawnOptions {
                    executable_path: Some(bin.display().to_string()),
                    ..Default::default()
                };
                builder.spawn_opts(&opts).map_err(|e| err("spawn", &e))?
            }
            ViewerTarget::Serve {
                web_port,
                grpc_port,
            } => {
                let rec = builder
                    .serve_grpc_opts("0.0.0.0", *grpc_port, Default::default())
                    .map_err(|e| err(&format!("serve grpc :{grpc_port}"), &e))?;
                let server = rerun::serve_web_viewer(rerun::web_viewer::WebViewerConfig {
                    connect_to: vec![format!("rerun+http://127.0.0.1:{grpc_port}/proxy")],
                    web_port: (*web_port).into(),
                    open_browser: false,
                    ..Default::default()
                })
                .map_err(|e| err(&format!("serve web :{web_port}"), &e))?;
                tracing::info!(
                    "web viewer: http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
                );
                web = Some(Box::new(server) as Box<dyn std::any::Any>);
                rec
            }
        };
        super::blueprint::send_default_blueprint(&rec).map_err(|e| err("blueprint", &e))?;
        rec.log_static(ent::WORLD, &rerun::ViewCoordinates::RDF())
            .map_err(|e| err("log", &e))?;
        Ok(Self {
            rec,
            opts,
            camera_logged: None,
            log_errors: 0,
            template: None,
            template_logged: false,
            last_state: None,
            height_settled: false,
            people_logged: Default::default(),
            _web: web,
        })
    }

    /// Uses `template` (its triangles and correspondence colours) for registered frames instead
    /// of the shipped body template.
    pub fn set_template(&mut self, template: &crate::body::Template) {
        self.template = Some(TemplateViz::new(template));
        self.template_logged = false;
    }

    /// Logs one frame's registration (template, nodes, correspondence lines, metrics) and
    /// returns the scan's correspondence colours when it has them.
    fn log_registration(
        &mut self,
        scan: &crate::preprocess::Scan,
        r: &RegistrationResult,
    ) -> Option<Vec<[u8; 3]>> {
        if self.template.is_none() {
            self.template = TemplateViz::shipped();
        }
        if r.state == Some(TrackState::Searching) {
            // No template this frame: a cold start runs in the background.
            self.log_state_change(r);
            self.scalar("tracking_state", super::registration::state_code(r.state));
            return None;
        }
        let tv = self.template.as_ref()?;
        if r.vertices.len() != tv.colors.len() {
            if self.log_errors == 0 {
                tracing::warn!(
                    "registration has {} vertices, the viewer's template {}: not logging the template",
                    r.vertices.len(),
                    tv.colors.len()
                );
            }
            self.log_errors += 1;
            return None;
        }
        let log = super::registration::build(
            tv,
            scan,
            r,
            !self.template_logged,
            self.opts.correspondence_lines,
            self.opts.point_radius_m * 2.0,
        );
        if let Some(st) = &log.template_static {
            let res = self.rec.log_static(ent::TEMPLATE, st);
            self.check(res);
            self.template_logged = true;
        }
        let res = self.rec.log(ent::TEMPLATE, &log.template_positions);
        self.check(res);
        let res = self.rec.log(ent::NODES, &log.nodes);
        self.check(res);
        let res = self.rec.log(ent::CORRESPONDENCES, &log.lines);
        self.check(res);
        for (name, v) in &log.scalars {
            self.scalar(name, *v);
        }
        self.log_state_change(r);
        if r.subject_height_settled && !self.height_settled {
            if let Some(h) = r.subject_height_m {
                let res = self.rec.log(
                    ent::LOG,
                    &rerun::TextLog::new(format!(
                        "subject height settled at {h:.3} m: the regularisers measure from the template scaled to it"
                    ))
                    .with_level(rerun::TextLogLevel::INFO),
                );
                self.check(res);
            }
        }
        self.height_settled = r.subject_height_settled;
        if r.redetected {
            let res = self.rec.log(
                ent::LOG,
                &rerun::TextLog::new(format!(
                    "re-detected: the encoder's fit of this scan replaced the warm one (inlier ratio {:.2}, median residual {:.1} mm)",
                    r.quality.inlier_ratio, r.quality.median_mm
                ))
                .with_level(rerun::TextLogLevel::INFO),
            );
            self.check(res);
        }
        log.scan_colors
    }

    /// A text log line when the tracking state changes.
    fn log_state_change(&mut self, r: &RegistrationResult) {
        if r.state == self.last_state {
            return;
        }
        let level = match r.state {
            Some(TrackState::Lost) => rerun::TextLogLevel::WARN,
            _ => rerun::TextLogLevel::INFO,
        };
        let line = match r.state {
            Some(TrackState::Searching) => format!(
                "tracking state: {:?} -> Searching (a cold start runs in the background; frames pass unregistered)",
                self.last_state
            ),
            _ => format!(
                "tracking state: {:?} -> {:?} (inlier ratio {:.2}, median residual {:.1} mm)",
                self.last_state, r.state, r.quality.inlier_ratio, r.quality.median_mm
            ),
        };
        let res = self
            .rec
            .log(ent::LOG, &rerun::TextLog::new(line).with_level(level));
        self.check(res);
        self.last_state = r.state;
    }

    /// Logs every tracked person of a several-people frame under `world/people/<id>/`, and a
    /// log line for each new, re-identified or forgotten track.
    fn log_people(&mut self, out: &crate::pipeline::FrameOutput) {
        use crate::people::IdentityEvent;
        for e in &out.identity_events {
            let (level, line) = match e {
                IdentityEvent::New(id) => {
                    (rerun::TextLogLevel::INFO, format!("person {id}: new track"))
                }
                IdentityEvent::Reidentified(id) => (
                    rerun::TextLogLevel::INFO,
                    format!("person {id}: seen again, same identity"),
                ),
                IdentityEvent::Forgotten(id) => (
                    rerun::TextLogLevel::WARN,
                    format!("person {id}: lost (unseen for too long), identity forgotten"),
                ),
            };
            let res = self
                .rec
                .log(ent::LOG, &rerun::TextLog::new(line).with_level(level));
            self.check(res);
            if let IdentityEvent::Forgotten(id) = e {
                let res = self
                    .rec
                    .log(format!("{}/{id}", ent::PEOPLE), &rerun::Clear::recursive());
                self.check(res);
            }
        }
        if self.template.is_none() {
            self.template = TemplateViz::shipped();
        }
        for p in &out.people {
            let r = &p.registration;
            let res = self.rec.log(
                format!("{}/tracking_state/people/{}", ent::METRICS, p.id),
                &rerun::Scalars::single(super::registration::state_code(r.state)),
            );
            self.check(res);
            let Some(tv) = self.template.as_ref() else {
                return;
            };
            if r.vertices.len() != tv.colors.len() {
                continue;
            }
            let first = !self.people_logged.contains(&p.id);
            let log = super::registration::build(
                tv,
                &p.scan,
                r,
                first,
                self.opts.correspondence_lines,
                self.opts.point_radius_m * 2.0,
            );
            if let Some(st) = &log.template_static {
                let res = self.rec.log_static(ent::person(p.id, "template"), st);
                self.check(res);
                self.people_logged.insert(p.id);
            }
            let res = self
                .rec
                .log(ent::person(p.id, "template"), &log.template_positions);
            self.check(res);
            let res = self.rec.log(ent::person(p.id, "nodes"), &log.nodes);
            self.check(res);
            let res = self
                .rec
                .log(ent::person(p.id, "correspondences"), &log.lines);
            self.check(res);
            let pts = p.scan.points.iter().map(|v| v.to_array());
            let mut points = rerun::Points3D::new(pts).with_radii([self.opts.point_radius_m]);
            if let Some(colors) = &log.scan_colors {
                points = points.with_colors(
                    colors
                        .iter()
                        .map(|c| rerun::Color::from_rgb(c[0], c[1], c[2])),
                );
            }
            let res = self.rec.log(ent::person(p.id, "scan"), &points);
            self.check(res);
            if let Some((lo, hi)) = p.scan.bbox() {
                let c = person_colour(p.id);
                let b =
                    rerun::Boxes3D::from_mins_and_sizes([lo.to_array()], [(hi - lo).to_array()])
                        .with_labels([format!("person {}", p.id)])
                        .with_colors([rerun::Color::from_rgb(c[0], c[1], c[2])]);
                let res = self.rec.log(ent::person(p.id, "box"), &b);
                self.check(res);
            }
            // Under each metric, so the default views that show a metric show everyone's.
            for (name, v) in &log.scalars {
                let res = self.rec.log(
                    format!("{}/{name}/people/{}", ent::METRICS, p.id),
                    &rerun::Scalars::single(*v),
                );
                self.check(res);
            }
        }
    }

    /// The underlying stream, for stages that log their own entities.
    pub fn stream(&self) -> &rerun::RecordingStream {
        &self.rec
    }

    /// Logs the camera's pinhole (static; again only if the camera changes).
    pub fn log_camera(&mut self, cam: &CameraConfig) {
        if self.camera_logged.as_ref() == Some(cam) {
            return;
        }
        let k = &cam.intrinsics;
        let pinhole = rerun::Pinhole::from_focal_length_and_resolution(
            [k.fx, k.fy],
            [k.width as f32, k.height as f32],
        )
        .with_principal_point([k.cx, k.cy])
        .with_image_plane_distance(0.5);
        let r = self.rec.log_static(ent::CAMERA, &pinhole);
        self.check(r);
        self.camera_logged = Some(cam.clone());
    }

    fn check(&mut self, r: rerun::RecordingStreamResult<()>) {
        if let Err(e) = r {
            self.log_errors += 1;
            if self.log_errors <= 3 {
                tracing::warn!("rerun logging failed (the run goes on): {e}");
            }
        }
    }

    fn set_time(&self, seq: u64, sensor_time: f64) {
        self.rec.set_time_sequence(ent::TIMELINE_FRAME, seq as i64);
        // TUM timestamps are Unix seconds; synthetic and Redwood ones start near zero.
        if sensor_time > 1e8 {
            self.rec
                .set_timestamp_secs_since_epoch(ent::TIMELINE_SENSOR, sensor_time);
        } else {
            self.rec
                .set_duration_secs(ent::TIMELINE_SENSOR, sensor_time);
        }
    }

    /// Logs one scalar under `metrics/NAME`.
    pub fn scalar(&mut self, name: &str, value: f64) {
        let r = self.rec.log(
            format!("{}/{name}", ent::METRICS),
            &rerun::Scalars::single(value),
        );
        self.check(r);
    }

    /// Flushes everything to the sink (file or viewer); errors are logged, not returned.
    pub fn flush(&mut self) {
        if let Err(e) = self.rec.flush_blocking() {
            tracing::warn!("rerun flush failed: {e}");
        }
    }
}

/// A colour per person id, from a fixed palette of well-separated hues.
fn person_colour(id: u32) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 6] = [
        [230, 80, 60],
        [60, 170, 230],
        [240, 200, 40],
        [120, 210, 90],
        [200, 90, 220],
        [250, 140, 40],
    ];
    PALETTE[(id as usize).wrapping_sub(1) % PALETTE.len()]
}

impl FrameSink for RerunSink {
    fn frame(&mut self, out: &FrameOutput, live: &LiveStats) {
        self.set_time(out.seq, out.sensor_time);
        self.log_camera(&out.frame.camera);
        if let FrameData::Rgbd { depth, rgb } = &out.frame.data {
            if self.opts.depth_image {
                let img = rerun::DepthImage::from_gray16(
                    bytemuck::cast_slice::<u16, u8>(&depth.data).to_vec(),
                    [depth.width, depth.height],
                )
                .with_meter(out.frame.camera.depth_scale_per_metre);
                let r = self.rec.log(ent::DEPTH, &img);
                self.check(r);
            }
            if let (true, Some(rgb)) = (self.opts.rgb_image, rgb) {
                let img = rerun::Image::from_rgb24(rgb.data.clone(), [rgb.width, rgb.height]);
                let r = self.rec.log(ent::RGB, &img);
                self.check(r);
            }
        }
        if !out.people.is_empty() || !out.identity_events.is_empty() {
            self.log_people(out);
        }
        let scan = &out.scan;
        let corr_colors = match &out.registration {
            Some(r) => self.log_registration(scan, r),
            None => None,
        };
        let pts: Vec<[f32; 3]> = scan.points.iter().map(|p| p.to_array()).collect();
        let mut points = rerun::Points3D::new(pts).with_radii([self.opts.point_radius_m]);
        if let (true, Some(colors)) = (self.opts.correspondence_colors, &corr_colors) {
            points = points.with_colors(
                colors
                    .iter()
                    .map(|c| rerun::Color::from_rgb(c[0], c[1], c[2])),
            );
        } else if let Some(colors) = &scan.colors {
            points = points.with_colors(
                colors
                    .iter()
                    .map(|c| rerun::Color::from_rgb(c[0], c[1], c[2])),
            );
        } else if scan.normals.len() == scan.points.len() {
            // No colour camera: shade by the surface normal so the shape reads in 3D.
            points = points.with_colors(scan.normals.iter().map(|n| {
                let c = (*n * 0.5 + glam::Vec3::splat(0.5)) * 255.0;
                rerun::Color::from_rgb(c.x as u8, c.y as u8, c.z as u8)
            }));
        }
        let r = self.rec.log(ent::SCAN, &points);
        self.check(r);
        let t = out.timings;
        for (name, v) in [
            ("fps", live.fps),
            ("latency_ms/decode", t.decode_ms),
            ("latency_ms/preprocess", t.preprocess_ms),
            ("latency_ms/end_to_end", t.end_to_end_ms),
            ("scan_points", scan.points.len() as f64),
            ("skipped_frames", live.skipped as f64),
            ("passed_over_frames", live.passed_over as f64),
        ] {
            self.scalar(name, v);
        }
    }

    fn skipped(&mut self, skip: &SkippedFrame) {
        let r = self.rec.log(
            ent::LOG,
            &rerun::TextLog::new(format!(
                "skipped frame {} ({}): {}",
                skip.index, skip.name, skip.reason
            ))
            .with_level(rerun::TextLogLevel::WARN),
        );
        self.check(r);
    }
}

impl Drop for RerunSink {
    fn drop(&mut self) {
        self.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::display_in;
    use std::ffi::OsString;

    #[test]
    fn a_display_is_an_x11_or_wayland_variable() {
        let env = |set: &'static [(&'static str, &'static str)]| {
            move |name: &str| {
                set.iter()
                    .find(|(k, _)| *k == name)
                    .map(|(_, v)| OsString::from(v))
            }
        };
        assert!(display_in(env(&[("DISPLAY", ":0")])));
        assert!(display_in(env(&[("WAYLAND_DISPLAY", "wayland-0")])));
        let headless = !cfg!(any(target_os = "macos", target_os = "windows"));
        assert_eq!(display_in(env(&[])), !headless);
        assert_eq!(display_in(env(&[("DISPLAY", "")])), !headless);
    }
}
