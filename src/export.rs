//! `run --export DIR`: every frame's registration as files that tools without rerun read.
//!
//! Per registered frame `N` (the output sequence number, zero-padded to six digits):
//!
//! - `frame_N.ply`: the deformed template in the camera frame (metres), its triangles and
//!   vertex colours = the correspondence colours the viewer shows (a template vertex has
//!   the same colour in every frame, so colours match across frames and bodies).
//! - `frame_N.npy`: the scan→template map, one record per scan point: `xyz` (the scan
//!   point, camera frame, metres), `vertex` (nearest template vertex), `triangle` and `bary`
//!   (the nearest point on the template surface: triangle index and barycentric
//!   coordinates), `distance_m` (scan point to that surface point).
//!
//! And `frames.jsonl`, one JSON object per line for every frame that came out of the
//! pipeline, registered or not, and every skipped one: sequence number, recording index and
//! file, sensor time, tracking state, the files written, pose (canonical → camera: rotation
//! quaternion `[x, y, z, w]`, translation in metres, scale), latent code, fit quality,
//! energy, evaluations and timings. Nothing is dropped silently: a frame whose files could
//! not be written is named in a warning, and [`ExportSink::finish`] fails with the count.
//!
//! With several people (`run --people N`) each registered person gets the two files, named
//! `frame_N_person_ID.ply` and `.npy` (`ID` the track's id), and a frame's line holds no
//! registration of its own but `people`: one object per tracked person with its `id`, its
//! `scan_points` and the registration fields above, and `identity_events` (new,
//! re-identified and forgotten ids).

use crate::io::npy::{self, Field};
use crate::io::ply::write_mesh_parts;
use crate::pipeline::{FrameOutput, FrameSink, LiveStats, SkippedFrame};
use crate::register::{RegistrationResult, TrackState};
use crate::viz::registration::TemplateViz;
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors of an export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The directory could not be made or already holds an export.
    #[error("export directory {path}: {message}")]
    Directory {
        /// The directory.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Frames whose files could not be written.
    #[error("export to {path}: {failed} frame(s) could not be written (first: {first})")]
    Write {
        /// The directory.
        path: PathBuf,
        /// Frames that failed.
        failed: u64,
        /// The first error.
        first: String,
    },
}

/// The record layout of `frame_N.npy`.
pub const SCAN_MAP_FIELDS: [Field; 5] = [
    Field::array("xyz", "<f4", 3),
    Field::scalar("vertex", "<u4"),
    Field::scalar("triangle", "<u4"),
    Field::array("bary", "<f4", 3),
    Field::scalar("distance_m", "<f4"),
];

/// What an export wrote.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExportReport {
    /// Lines of `frames.jsonl` (frames out of the pipeline plus skipped frames).
    pub lines: u64,
    /// Frames with a template and a scan map on disk (several people: at least one
    /// person's).
    pub registered: u64,
}

/// A [`FrameSink`] writing the files described in the module documentation.
pub struct ExportSink {
    dir: PathBuf,
    template: TemplateViz,
    people: bool,
    jsonl: std::io::BufWriter<std::fs::File>,
    report: ExportReport,
    failed: u64,
    first_error: Option<String>,
    records: Vec<u8>,
}

impl ExportSink {
    /// Creates `dir` (and its parents) for an export of frames registered on `template`,
    /// with `people` the several-people layout of the module documentation. A directory
    /// that already holds `frames.jsonl` is refused: an earlier export is not overwritten
    /// file by file.
    pub fn create(dir: &Path, template: TemplateViz, people: bool) -> Result<Self, ExportError> {
        let err = |message: String| ExportError::Directory {
            path: dir.to_path_buf(),
            message,
        };
        std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
        let lines = dir.join("frames.jsonl");
        if lines.exists() {
            return Err(err(
                "holds an earlier export (frames.jsonl); remove it or choose another directory"
                    .into(),
            ));
        }
        let file =
            std::fs::File::create(&lines).map_err(|e| err(format!("{}: {e}", lines.display())))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            template,
            people,
            jsonl: std::io::BufWriter::new(file),
            report: ExportReport::default(),
            failed: 0,
            first_error: None,
            records: Vec::new(),
        })
    }

    /// Flushes `frames.jsonl`. Fails when any frame's files could not be written.
    pub fn finish(mut self) -> Result<ExportReport, ExportError> {
        if let Err(e) = self.jsonl.flush() {
            self.fail(format!("{}: {e}", self.dir.join("frames.jsonl").display()));
        }
        match self.first_error {
            None => Ok(self.report),
            Some(first) => Err(ExportError::Write {
                path: self.dir,
                failed: self.failed,
                first,
            }),
        }
    }

    fn fail(&mut self, message: String) {
        tracing::warn!("export: {message}");
        self.failed += 1;
        self.first_error.get_or_insert(message);
    }

    fn line(&mut self, value: &Value) {
        let written = serde_json::to_writer(&mut self.jsonl, value)
            .map_err(std::io::Error::from)
            .and_then(|_| self.jsonl.write_all(b"\n"));
        match written {
            Ok(()) => self.report.lines += 1,
            Err(e) => self.fail(format!("{}: {e}", self.dir.join("frames.jsonl").display())),
        }
    }

    /// The template and scan map of a registered frame; `None` when there is nothing to
    /// write (no template this frame) or writing failed (counted).
    fn write_files(
        &mut self,
        out: &FrameOutput,
        points: &[glam::Vec3],
        r: &RegistrationResult,
        person: Option<u32>,
    ) -> Option<Value> {
        let registered = r.state.is_some_and(TrackState::fitted_this_frame);
        if !registered || r.vertices.len() != self.template.colors.len() {
            return None;
        }
        let stem = match person {
            None => format!("frame_{:06}", out.seq),
            Some(id) => format!("frame_{:06}_person_{id}", out.seq),
        };
        let ply = self.dir.join(format!("{stem}.ply"));
        if let Err(e) = write_mesh_parts(
            &ply,
            &r.vertices,
            &self.template.triangles,
            Some(&self.template.colors),
        ) {
            self.fail(format!("frame {} ({}): {e}", out.seq, out.frame.name));
            return None;
        }
        let hits = &r.scan_to_template;
        let mut map = Value::Null;
        if hits.len() == points.len() {
            self.records.clear();
            for (p, h) in points.iter().zip(hits) {
                for v in p.to_array() {
                    self.records.extend_from_slice(&v.to_le_bytes());
                }
                self.records.extend_from_slice(&h.vertex.to_le_bytes());
                self.records.extend_from_slice(&h.triangle.to_le_bytes());
                for b in h.bary {
                    self.records.extend_from_slice(&b.to_le_bytes());
                }
                self.records.extend_from_slice(&h.distance.to_le_bytes());
            }
            let npy_path = self.dir.join(format!("{stem}.npy"));
            let records = std::mem::take(&mut self.records);
            let written = npy::write_records(&npy_path, &SCAN_MAP_FIELDS, hits.len(), &records);
            self.records = records;
            if let Err(e) = written {
                self.fail(format!("frame {} ({}): {e}", out.seq, out.frame.name));
                return None;
            }
            map = json!(format!("{stem}.npy"));
        } else {
            self.fail(format!(
                "frame {} ({}): {} scan points but {} correspondences; no scan map written",
                out.seq,
                out.frame.name,
                points.len(),
                hits.len()
            ));
        }
        Some(json!({ "template": format!("{stem}.ply"), "scan_map": map }))
    }

    /// A registration's fields of a line, with its files written.
    fn registration(
        &mut self,
        out: &FrameOutput,
        points: &[glam::Vec3],
        r: &RegistrationResult,
        person: Option<u32>,
    ) -> serde_json::Map<String, Value> {
        let files = self.write_files(out, points, r, person);
        let q = r.pose.rotation;
        let fields = json!({
            "state": r.state,
            "files": files,
            "pose": {
                "rotation_xyzw": [q.x, q.y, q.z, q.w],
                "translation_m": r.pose.translation.to_array(),
                "scale": r.pose.scale,
            },
            "latent": r.z,
            "quality": r.quality,
            "energy": r.energy.total(),
            "evaluations": r.iterations,
            "redetected": r.redetected,
            "timings_ms": r.timings,
        });
        match fields {
            Value::Object(m) => m,
            _ => unreachable!("a json! object"),
        }
    }
}

impl FrameSink for ExportSink {
    fn frame(&mut self, out: &FrameOutput, _live: &LiveStats) {
        let mut line = json!({
            "seq": out.seq,
            "index": out.frame.index,
            "name": out.frame.name,
            "sensor_time_s": out.sensor_time,
            "scan_points": out.scan.points.len(),
            "passed_over": out.passed_over,
        });
        if self.people {
            let mut people = Vec::with_capacity(out.people.len());
            let mut registered = false;
            for p in &out.people {
                let mut fields =
                    self.registration(out, &p.scan.points, &p.registration, Some(p.id));
                fields.insert("id".into(), json!(p.id));
                fields.insert("scan_points".into(), json!(p.scan.points.len()));
                registered |= !fields["files"].is_null();
                people.push(Value::Object(fields));
            }
            if let Value::Object(line) = &mut line {
                line.insert("people".into(), Value::Array(people));
                line.insert("identity_events".into(), json!(out.identity_events));
            }
            self.report.registered += registered as u64;
        } else if let Some(r) = &out.registration {
            let fields = self.registration(out, &out.scan.points, r, None);
            self.report.registered += !fields["files"].is_null() as u64;
            if let Value::Object(line) = &mut line {
                line.extend(fields);
            }
        }
        self.line(&line);
    }

    fn skipped(&mut self, skip: &SkippedFrame) {
        let line = json!({
            "index": skip.index,
            "name": skip.name,
            "skipped": skip.reason,
        });
        self.line(&line);
    }
}
