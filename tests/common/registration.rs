//! Registration fixtures shared by the registration test files: the shipped basis and model,
//! a registrar on them, preprocessed scans of a shipped recording, a track started from the
//! ground truth.

use deformstream::deform::ShippedBasis;
use deformstream::model::Prior;
use deformstream::preprocess::{PreprocessConfig, Preprocessor, Scan};
use deformstream::register::{
    ground_truth_template_vertices, shipped_basis, RegisterConfig, Registrar, RegistrationResult,
    TrackState,
};
use deformstream::source;
use deformstream::Intrinsics;
use glam::Vec3;
use std::sync::{Arc, OnceLock};

use super::recording;

/// The shipped MLS basis, built once per test binary.
pub fn shipped() -> &'static ShippedBasis {
    static S: OnceLock<ShippedBasis> = OnceLock::new();
    S.get_or_init(|| shipped_basis().expect("shipped basis"))
}

/// The trained default model when it loads, else an untrained one (the tests that need a
/// trained encoder say so and skip).
pub fn prior() -> (Arc<Prior>, bool) {
    static P: OnceLock<(Arc<Prior>, bool)> = OnceLock::new();
    P.get_or_init(|| match Prior::load_default() {
        Ok(p)
            if p.check_basis(&shipped().template.mesh, &shipped().nodes)
                .is_ok() =>
        {
            (Arc::new(p), true)
        }
        _ => (
            Arc::new(Prior::untrained(7).expect("untrained prior")),
            false,
        ),
    })
    .clone()
}

/// A registrar on the shipped basis and model.
pub fn registrar(cfg: RegisterConfig) -> Registrar {
    Registrar::with_shipped(shipped(), prior().0, cfg).expect("registrar")
}

/// Preprocessed scans of frames `indices` (in order; the preprocessor tracks the floor).
pub fn scans(name: &str, indices: &[usize]) -> (Vec<Scan>, Intrinsics) {
    let rec = source::open(&recording(name), None).expect("recording");
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let scans = indices
        .iter()
        .map(|&i| {
            let frame = source::decode(&rec.frames[i], &rec).expect("decode");
            pre.process(&frame).expect("preprocess")
        })
        .collect();
    (scans, rec.camera.intrinsics)
}

/// Starts `reg`'s track at `vertices` (fitted: pose, z, δU) under `scan`'s floor.
pub fn start_at(reg: &mut Registrar, vertices: &[Vec3], scan: &Scan) {
    let (track, _) = reg.fit_track(vertices, scan.floor.as_ref());
    reg.set_track(track);
}

/// Ground-truth template vertices of frame `index`, camera frame.
pub fn gt_vertices(name: &str, index: usize) -> Vec<Vec3> {
    ground_truth_template_vertices(&recording(name), index, &shipped().template).expect("gt")
}

/// Tracks `frames` of recording `name` with `cfg`, started from the true state of the first
/// frame and registered on its own scan first: for each later frame its index, its result and
/// the last frame's final energy before it. Every frame must keep the track.
pub fn track_from_truth(
    name: &str,
    frames: std::ops::RangeInclusive<usize>,
    cfg: RegisterConfig,
) -> Vec<(usize, RegistrationResult, f32)> {
    let frames: Vec<usize> = frames.collect();
    let (scans, cam) = scans(name, &frames);
    let mut reg = registrar(cfg);
    start_at(&mut reg, &gt_vertices(name, frames[0]), &scans[0]);
    // The true state's energy on its own scan is the first frame's "last final energy".
    let mut last = reg.register(&scans[0], &cam).energy.total();
    let mut out = Vec::new();
    for (&frame, scan) in frames[1..].iter().zip(&scans[1..]) {
        let res = reg.register(scan, &cam);
        assert_eq!(res.state, Some(TrackState::Tracking), "frame {frame}");
        let before = std::mem::replace(&mut last, res.energy.total());
        out.push((frame, res, before));
    }
    out
}
