//! Configuration: camera presets (`config/cameras/*.toml`, embedded in the binary so they work
//! from any directory) and pipeline parameters (`config/default.toml` documents every key).
//! Precedence, lowest first: built-in defaults < `--config FILE` < command-line flags.

use crate::camera::CameraConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The configuration of `deformstream run` (`--config FILE`; `config/default.toml` lists
/// every key with its default).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Camera preset name or camera TOML path; unset = the recording's own camera.
    pub camera: Option<String>,
    /// Threading and pacing.
    pub pipeline: PipelineConfig,
    /// Back-projection, floor removal, segmentation, downsampling, normals.
    pub preprocess: crate::preprocess::PreprocessConfig,
    /// What is logged to the viewer.
    pub viewer: ViewerConfig,
    /// Registration of the template to each scan (src/register/config.rs).
    pub register: crate::register::RegisterConfig,
}

/// Threading and pacing of the pipeline.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Frames each inter-stage channel holds (replay blocks when full: lossless).
    pub channel_capacity: usize,
    /// Pace frames by their timestamps.
    pub realtime: bool,
    /// A bad frame stops the run.
    pub strict: bool,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            channel_capacity: 4,
            realtime: false,
            strict: false,
        }
    }
}

/// What is logged to the viewer.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewerConfig {
    /// Log the depth image every frame.
    pub depth_image: bool,
    /// Log the colour image every frame.
    pub rgb_image: bool,
    /// Radius of the scan points, metres.
    pub point_radius_m: f32,
    /// Colour registered scans by their template correspondence (false: keep RGB / normals).
    pub correspondence_colors: bool,
    /// Correspondence lines (scan point → template point) logged per frame, a subsample.
    pub correspondence_lines: usize,
}

impl Default for ViewerConfig {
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

/// Camera presets shipped with the crate: `(name, TOML text)`.
pub const CAMERA_PRESETS: &[(&str, &str)] = &[
    (
        "kinect-v1",
        include_str!("../config/cameras/kinect-v1.toml"),
    ),
    ("tum", include_str!("../config/cameras/tum.toml")),
    (
        "kinect-v2",
        include_str!("../config/cameras/kinect-v2.toml"),
    ),
    (
        "azure-nfov-unbinned",
        include_str!("../config/cameras/azure-nfov-unbinned.toml"),
    ),
    (
        "azure-nfov-binned",
        include_str!("../config/cameras/azure-nfov-binned.toml"),
    ),
];

/// Errors reading configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The offending path.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The TOML did not parse or had unexpected keys/values.
    #[error("{what}: {message}")]
    Toml {
        /// The file or preset name.
        what: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A camera was named that is neither a preset nor a file.
    #[error("unknown camera '{0}': not a preset ({presets}) and no such file", presets = preset_names().join(", "))]
    UnknownCamera(String),
    /// A value is out of its valid range.
    #[error("{what}: {message}")]
    Invalid {
        /// The key or file.
        what: String,
        /// What was expected.
        message: String,
    },
}

/// Names of the shipped camera presets.
pub fn preset_names() -> Vec<&'static str> {
    CAMERA_PRESETS.iter().map(|(n, _)| *n).collect()
}

/// Parses camera TOML text (`name`, `width`, `height`, `fx`, `fy`, `cx`, `cy`,
/// `depth_scale_per_metre`) and checks it is physically sensible.
pub fn parse_camera(text: &str, what: &str) -> Result<CameraConfig, ConfigError> {
    let mut cam: CameraConfig = toml::from_str(text).map_err(|e| ConfigError::Toml {
        what: what.to_string(),
        message: e.to_string(),
    })?;
    if cam.name.is_empty() {
        cam.name = what.to_string();
    }
    validate_camera(&cam, what)?;
    Ok(cam)
}

/// Checks a camera model for values that would make back-projection meaningless.
pub fn validate_camera(cam: &CameraConfig, what: &str) -> Result<(), ConfigError> {
    let k = &cam.intrinsics;
    let bad = |message: String| ConfigError::Invalid {
        what: what.to_string(),
        message,
    };
    if k.width == 0 || k.height == 0 || k.width > 16384 || k.height > 16384 {
        return Err(bad(format!(
            "expected a resolution of 1..=16384 pixels a side, got {}x{}",
            k.width, k.height
        )));
    }
    for (name, v) in [("fx", k.fx), ("fy", k.fy)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(bad(format!("expected {name} > 0 pixels, got {v}")));
        }
    }
    for (name, v) in [("cx", k.cx), ("cy", k.cy)] {
        if !v.is_finite() {
            return Err(bad(format!("expected a finite {name}, got {v}")));
        }
    }
    if !(cam.depth_scale_per_metre.is_finite() && cam.depth_scale_per_metre > 0.0) {
        return Err(bad(format!(
            "expected depth_scale_per_metre > 0, got {}",
            cam.depth_scale_per_metre
        )));
    }
    Ok(())
}

/// Resolves `--camera`: a preset name, or a path to a camera TOML file.
pub fn resolve_camera(spec: &str) -> Result<CameraConfig, ConfigError> {
    if let Some((name, text)) = CAMERA_PRESETS.iter().find(|(n, _)| *n == spec) {
        return parse_camera(text, name);
    }
    let path = Path::new(spec);
    if path.is_file() {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        return parse_camera(&text, &path.display().to_string());
    }
    Err(ConfigError::UnknownCamera(spec.to_string()))
}

/// Reads a TOML configuration file into `T` (unknown keys are errors, so typos are caught).
pub fn load_toml<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    toml::from_str(&text).map_err(|e| ConfigError::Toml {
        what: path.display().to_string(),
        message: e.to_string(),
    })
}

/// An optional number in TOML, which has no null: the number, or a word for `None`.
fn deserialize_or_word<'de, T, D>(d: D, word: &str) -> Result<Option<T>, D::Error>
where
    T: Deserialize<'de>,
    D: serde::Deserializer<'de>,
{
    use serde::de::Error;
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum NumberOrWord<T> {
        Number(T),
        Word(String),
    }
    match NumberOrWord::<T>::deserialize(d)? {
        NumberOrWord::Number(v) => Ok(Some(v)),
        NumberOrWord::Word(w) if w == word => Ok(None),
        NumberOrWord::Word(w) => Err(D::Error::custom(format!(
            "expected a number or \"{word}\", got \"{w}\""
        ))),
    }
}

fn serialize_or_word<T: Serialize, S: serde::Serializer>(
    v: &Option<T>,
    s: S,
    word: &str,
) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => v.serialize(s),
        None => s.serialize_str(word),
    }
}

/// `#[serde(with = "crate::config::never")]`: a mechanism's number, or `"never"` (off).
pub(crate) mod never {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<T: Serialize, S: Serializer>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
        super::serialize_or_word(v, s, "never")
    }

    pub fn deserialize<'de, T: Deserialize<'de>, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<T>, D::Error> {
        super::deserialize_or_word(d, "never")
    }
}

/// `#[serde(with = "crate::config::auto")]`: a fixed number, or `"auto"` (chosen as it goes).
pub(crate) mod auto {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<T: Serialize, S: Serializer>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
        super::serialize_or_word(v, s, "auto")
    }

    pub fn deserialize<'de, T: Deserialize<'de>, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<T>, D::Error> {
        super::deserialize_or_word(d, "auto")
    }
}

/// The range a configuration number must lie in (NaN lies in none).
#[derive(Clone, Copy, Debug)]
pub enum Range {
    /// Finite and > 0.
    Positive,
    /// Finite and ≥ 0.
    NonNegative,
    /// Finite and in [lo, hi] (either bound may be infinite).
    Closed(f32, f32),
    /// In (lo, hi).
    Open(f32, f32),
}

impl Range {
    /// Whether `v` lies in the range.
    pub fn holds(self, v: f32) -> bool {
        match self {
            Range::Positive => v.is_finite() && v > 0.0,
            Range::NonNegative => v.is_finite() && v >= 0.0,
            Range::Closed(lo, hi) => v.is_finite() && (lo..=hi).contains(&v),
            Range::Open(lo, hi) => v > lo && v < hi,
        }
    }
}

impl std::fmt::Display for Range {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Range::Positive => write!(f, "> 0"),
            Range::NonNegative => write!(f, "≥ 0"),
            Range::Closed(lo, hi) if hi == f32::INFINITY => write!(f, "≥ {lo}"),
            Range::Closed(lo, hi) if lo == f32::NEG_INFINITY => write!(f, "finite and ≤ {hi}"),
            Range::Closed(lo, hi) => write!(f, "in [{lo}, {hi}]"),
            Range::Open(lo, hi) => write!(f, "in ({lo}, {hi})"),
        }
    }
}

/// The first `(key, value, range)` whose value lies outside its range, as
/// "{prefix}{key} must be {range}, got {value}".
pub fn first_out_of_range(prefix: &str, checks: &[(&str, f32, Range)]) -> Option<String> {
    checks
        .iter()
        .find(|(_, v, r)| !r.holds(*v))
        .map(|(key, v, r)| format!("{prefix}{key} must be {r}, got {v}"))
}

impl RunConfig {
    /// Checks every section's values for their ranges; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.pipeline.channel_capacity == 0 {
            return Err("[pipeline] channel_capacity must be at least 1, got 0".into());
        }
        let r = self.viewer.point_radius_m;
        if !(r.is_finite() && r > 0.0) {
            return Err(format!("[viewer] point_radius_m must be > 0, got {r}"));
        }
        self.preprocess.validate().map_err(|e| e.to_string())?;
        self.register.validate()
    }
}

/// Reads a `--config` file: unknown keys and out-of-range values are errors naming the file
/// and the key, before any frame is read.
pub fn load_run_config(path: &Path) -> Result<RunConfig, ConfigError> {
    let cfg: RunConfig = load_toml(path).map_err(|e| match e {
        ConfigError::Toml { what, message } => ConfigError::Toml {
            message: with_new_register_name(message),
            what,
        },
        other => other,
    })?;
    cfg.validate().map_err(|message| ConfigError::Invalid {
        what: path.display().to_string(),
        message,
    })?;
    Ok(cfg)
}

/// The `[register]` keys of before the sub-tables (2026-12-21), and where each went.
const RENAMED_REGISTER_KEYS: &[(&str, &str)] = &[
    (
        "cold_solver",
        "retired: a cold start refines with Adam (docs/experiments/retired-options.md)",
    ),
    (
        "cold_iterations",
        "retired with cold_solver, whose Gauss-Newton it capped (docs/experiments/retired-options.md)",
    ),
    ("adam_steps", "[register.cold] coarse_steps"),
    ("lm_damping", "[register.gauss_newton] damping"),
    ("lm_damping_min", "[register.gauss_newton] damping_min"),
    ("reg_curvature", "[register.gauss_newton] reg_curvature"),
    ("delta_u", "[register.delta_u] enabled"),
    ("delta_u_iterations", "[register.delta_u] iterations"),
    (
        "delta_u_above_median_mm",
        "[register.delta_u] above_median_mm",
    ),
    ("w_delta_u", "[register.delta_u] weight"),
    ("headings", "[register.cold] headings"),
    ("cold_candidates", "[register.cold] candidates"),
    (
        "cold_candidate_iterations",
        "[register.cold] candidate_iterations",
    ),
    ("inlier_m", "[register.track] inlier_m"),
    ("bad_inlier_ratio", "[register.track] bad_inlier_ratio"),
    ("bad_median_m", "[register.track] bad_median_m"),
    ("lost_after", "[register.track] lost_after"),
    ("lost_inlier_ratio", "[register.track] lost_inlier_ratio"),
    (
        "cold_accept_inlier_ratio",
        "[register.cold] accept_inlier_ratio",
    ),
    ("cold_sigma_m", "[register.cold] sigma_m"),
    ("cold_gate_m", "[register.cold] gate_m"),
    ("cold_adam_lr", "[register.cold] adam_lr"),
    ("cold_fine_steps", "[register.cold] fine_steps"),
    ("cold_visibility_every", "[register.cold] visibility_every"),
    ("redetect_below_inlier", "[register.redetect] below_inlier"),
    ("redetect_max_shift_m", "[register.redetect] max_shift_m"),
    ("redetect_iterations", "[register.redetect] iterations"),
    ("redetect_backoff", "[register.redetect] backoff"),
    ("redetect_motion_ratio", "[register.redetect] motion_ratio"),
    (
        "redetect_abandon_after",
        "[register.redetect] abandon_after",
    ),
    (
        "redetect_abandon_ratio",
        "[register.redetect] abandon_ratio",
    ),
    ("guide_motion_ratio", "[register.guide] motion_ratio"),
    ("guide_starts", "[register.guide] starts"),
    ("guide_reach", "[register.guide] reach"),
    (
        "scan_to_visible",
        "always on (retired; docs/experiments/retired-options.md)",
    ),
    (
        "scale",
        "retired: the template keeps its size (measured in docs/experiments/body-shape.md)",
    ),
];

/// A TOML error about an unknown `[register]` key that was renamed, with its new place
/// (and `"never"` for the old 0 = off).
fn with_new_register_name(message: String) -> String {
    let renamed = RENAMED_REGISTER_KEYS
        .iter()
        .find(|(old, _)| message.contains(&format!("unknown field `{old}`")));
    match renamed {
        Some((old, new)) => format!(
            "{message}\n`{old}` is now {new} (the [register] keys were grouped in sub-tables; a mechanism that was off at 0 is now off with \"never\"; see config/default.toml)"
        ),
        None => message,
    }
}

/// Serialises a configuration back to TOML (for `--print-config` and run summaries).
pub fn to_toml<T: Serialize>(value: &T) -> String {
    toml::to_string_pretty(value).unwrap_or_else(|e| format!("# could not serialise: {e}\n"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mechanism_is_turned_off_with_never_and_old_keys_say_where_they_went() {
        let off: RunConfig =
            toml::from_str("[register.redetect]\nbelow_inlier = \"never\"\nmotion_ratio = 2\n")
                .unwrap();
        assert_eq!(off.register.redetect.below_inlier, None);
        assert_eq!(off.register.redetect.motion_ratio, Some(2.0));
        let fixed: RunConfig = toml::from_str("[preprocess]\npixel_stride = 3\n").unwrap();
        assert_eq!(fixed.preprocess.pixel_stride, Some(3));
        let zero: RunConfig = toml::from_str("[preprocess]\npixel_stride = 0\n").unwrap();
        let e = zero.validate().unwrap_err();
        assert!(
            e.contains("pixel_stride must be \"auto\" or 1 to 16"),
            "{e}"
        );
        let word: Result<RunConfig, _> =
            toml::from_str("[register]\ngauss_newton_polish = \"off\"\n");
        let e = word.unwrap_err().to_string();
        assert!(e.contains("expected a number or \"never\""), "{e}");
        let dir = std::env::temp_dir().join(format!("ds-old-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("old.toml");
        std::fs::write(&path, "[register]\nredetect_below_inlier = 0\n").unwrap();
        let e = load_run_config(&path).unwrap_err().to_string();
        assert!(
            e.contains("old.toml")
                && e.contains("[register.redetect] below_inlier")
                && e.contains("never"),
            "{e}"
        );
        // A retired key says so and where its measurements are.
        std::fs::write(&path, "[register]\nscale = true\n").unwrap();
        let e = load_run_config(&path).unwrap_err().to_string();
        assert!(
            e.contains("`scale` is now retired") && e.contains("body-shape.md"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bad_run_configs_are_refused_at_load_naming_the_key() {
        assert_eq!(RunConfig::default().validate(), Ok(()));
        let dir = std::env::temp_dir().join(format!("ds-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (text, key) in [
            (
                "[register.gauss_newton]\ndamping = 0.0\n",
                "gauss_newton.damping",
            ),
            ("[register]\nrobust_sigma_m = nan\n", "robust_sigma_m"),
            ("[register]\ngate_m = -1.0\n", "gate_m"),
            ("[register.cold]\nheadings = 0\n", "cold.headings"),
            (
                "[register]\nzbuffer_downscale = 100000\n",
                "zbuffer_downscale",
            ),
            (
                "[register.track]\nbad_inlier_ratio = 5.0\n",
                "track.bad_inlier_ratio",
            ),
            ("[pipeline]\nchannel_capacity = 0\n", "channel_capacity"),
            ("[viewer]\npoint_radius_m = -1.0\n", "point_radius_m"),
            ("[preprocess]\ntarget_points = 0\n", "target_points"),
            (
                "[preprocess.floor]\nsample_points = 0\n",
                "floor.sample_points",
            ),
            ("[preprocess.floor]\nenable = false\n", "enable"),
        ] {
            let path = dir.join("c.toml");
            std::fs::write(&path, text).unwrap();
            let e = load_run_config(&path).unwrap_err().to_string();
            assert!(e.contains("c.toml") && e.contains(key), "{text}: {e}");
        }
        // The shipped presets load.
        for preset in ["default", "guided", "accurate"] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/{preset}.toml"));
            load_run_config(&path).unwrap_or_else(|e| panic!("{preset}: {e}"));
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn ranges_refuse_nan_and_say_what_they_want() {
        use Range::*;
        for r in [Positive, NonNegative, Closed(0.0, 1.0), Open(0.0, 90.0)] {
            assert!(!r.holds(f32::NAN), "{r}");
        }
        assert!(!Closed(1.0, f32::INFINITY).holds(f32::INFINITY));
        let checks = [
            ("a", 1.0, Positive),
            ("b", 0.5, Closed(f32::NEG_INFINITY, 0.4)),
        ];
        assert_eq!(
            first_out_of_range("x.", &checks).as_deref(),
            Some("x.b must be finite and ≤ 0.4, got 0.5")
        );
        assert_eq!(first_out_of_range("x.", &checks[..1]), None);
    }

    #[test]
    fn every_preset_parses_and_is_valid() {
        for (name, text) in CAMERA_PRESETS {
            let cam = parse_camera(text, name).unwrap();
            assert_eq!(&cam.name, name);
        }
        let tum = resolve_camera("tum").unwrap();
        assert_eq!(tum.depth_scale_per_metre, 5000.0);
        assert_eq!(tum.intrinsics, crate::Intrinsics::KINECT_V1);
        let v2 = resolve_camera("kinect-v2").unwrap();
        assert_eq!((v2.intrinsics.width, v2.intrinsics.height), (512, 424));
    }

    #[test]
    fn bad_cameras_are_refused_with_reasons() {
        let e = resolve_camera("no-such-camera").unwrap_err().to_string();
        assert!(
            e.contains("no-such-camera") && e.contains("kinect-v1"),
            "{e}"
        );
        let e = parse_camera("width = 640\nheight = 480\nfx = -1.0\nfy = 525.0\ncx = 1.0\ncy = 1.0\ndepth_scale_per_metre = 1000.0", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("fx > 0"), "{e}");
        let e = parse_camera("width = 640", "y.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("y.toml"), "{e}");
    }
}

#[cfg(test)]
mod default_file_tests {
    use super::*;

    /// `config/default.toml` documents the defaults: it must parse and say exactly what the
    /// code's defaults are.
    #[test]
    fn default_toml_matches_the_built_in_defaults() {
        let text = include_str!("../config/default.toml");
        let parsed: RunConfig = toml::from_str(text).unwrap();
        if std::env::var_os("PRINT_DEFAULT_CONFIG").is_some() {
            println!("{}", to_toml(&RunConfig::default()));
        }
        assert_eq!(to_toml(&parsed), to_toml(&RunConfig::default()));
        let typo: Result<RunConfig, _> = toml::from_str("[pipline]\nstrict = true\n");
        assert!(typo.unwrap_err().to_string().contains("pipline"));
    }

    /// A preset file's registration settings, after checking it overrides registration keys
    /// only (everything else stays default).
    fn preset_register(text: &str) -> crate::register::RegisterConfig {
        let parsed: RunConfig = toml::from_str(text).unwrap();
        let base = RunConfig::default();
        assert_eq!(
            to_toml(&RunConfig {
                register: base.register.clone(),
                ..parsed.clone()
            }),
            to_toml(&base)
        );
        parsed.register
    }

    #[test]
    fn the_accurate_preset_changes_only_the_registration() {
        let r = preset_register(include_str!("../config/accurate.toml"));
        let d = RunConfig::default().register;
        assert_eq!(r.solver, crate::register::Solver::Adam);
        assert!(r.max_iterations > d.max_iterations);
        assert!(
            r.redetect.motion_ratio.is_some_and(|m| m > 1.0) && d.redetect.motion_ratio.is_none()
        );
        assert!(r.gauss_newton_polish.is_some_and(|n| n > 0));
    }

    #[test]
    fn the_fast_motion_preset_changes_only_the_model() {
        let r = preset_register(include_str!("../config/fast-motion.toml"));
        let d = RunConfig::default().register;
        assert_eq!(
            (d.model.as_str(), r.model.as_str()),
            ("default", "fast-motion")
        );
        assert_eq!(
            crate::register::RegisterConfig {
                model: d.model.clone(),
                ..r
            },
            d,
            "every other registration key as the default's"
        );
    }

    #[test]
    fn the_guided_preset_changes_only_the_registration() {
        let r = preset_register(include_str!("../config/guided.toml"));
        let d = RunConfig::default().register;
        assert_eq!(r.solver, crate::register::Solver::Adam);
        assert!(r.guide.motion_ratio.is_some_and(|m| m > 1.0) && d.guide.motion_ratio.is_none());
        assert!(r.gauss_newton_polish.is_some_and(|n| n > 0) && d.gauss_newton_polish.is_none());
        assert!(
            r.redetect.abandon_after.is_some_and(|n| n > 0) && d.redetect.abandon_after.is_none()
        );
        assert_eq!(
            r.redetect.motion_ratio, None,
            "no motion-triggered candidates"
        );
    }
}
