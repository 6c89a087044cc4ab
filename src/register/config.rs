//! Registration parameters (the `[register]` section of `config/default.toml`).

use serde::{Deserialize, Serialize};

/// Which optimiser refines the latent code.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Solver {
    /// Gauss-Newton / Levenberg in z with the decoder linearised once per frame (a D×D solve
    /// per iteration). The default for warm frames: Adam's steps are bounded by its learning
    /// rate in every latent dimension (8 steps of 3e-3 moved every dimension by the full
    /// 0.024 on nearly every frame of a moving subject, where independent fits differ by
    /// 0.1–0.2), so a warm Adam track lags; damped Gauss-Newton steps are not bounded that
    /// way (geodesic error at 7 evaluations a frame, against the Adam track of the last
    /// stop: arms-close 1.93 → 1.13 cm, arms 1.68 → 1.29, step-turn 3.02 → 2.79).
    GaussNewton,
    /// Adam on z (the paper's test-time refinement: lr 1e-3, hundreds of steps; here lr 3e-3).
    /// The default after a cold start's heading search, where its small steps from the
    /// encoder's code settle better than large ones on the first, far-off correspondences.
    Adam,
}

/// How each frame's optimisation starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartMode {
    /// From the previous frame's pose and latent code.
    Warm,
    /// From the previous frame extrapolated with constant velocity (pose and z).
    ConstantVelocity,
    /// Cold start (canonicalise, encode, try headings) on every frame.
    Cold,
}

/// Registration parameters. Weights follow docs/design.md §5: `E = Λ₁·E_data + Λ₂·ARAP + Λ₃·vol
/// (+ λ_δ‖δU‖²)`, with E_data the mean robust squared distance of each direction (m²) and the
/// regularisers the mean over the nodes. The top level is the warm frame; the sub-tables are
/// the Gauss-Newton solver, the cold start, the tracking state, the re-detection, the guided
/// starts and the δU polish. A mechanism that can be off is an `Option` (`"never"` in TOML).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegisterConfig {
    /// The latent prior: `default` (the shipped model, in the floor's frame), `fast-motion`
    /// (a prior in the body's own frame with its trunk-axis network, for running, jumping and
    /// turning over: docs/experiments/fast-motion.md), both embedded in the binary, or a path to
    /// a model folder. `eval --model` overrides it.
    pub model: String,
    /// The subject's standing height, metres, when it is known (`run`/`eval`/`bench
    /// --subject-height`): the ARAP and volume terms then measure the deformation from the
    /// template scaled to that height instead of from the template's own 1.66 m, which they
    /// otherwise hold a taller or shorter body back toward (docs/experiments/body-shape.md).
    /// `"never"`: the template's height. `"estimate"`: each track estimates its subject's
    /// height from its first 30 full-body frames ([`super::height`]) and holds it; from the
    /// upper body alone the height stays the template's.
    pub subject_height_m: SubjectHeight,
    /// Latent optimiser of warm frames (a cold start refines with Adam after its heading
    /// search: Gauss-Newton's large latent steps on the first, far-off pairs settle in poorer
    /// states, measured).
    pub solver: Solver,
    /// Warm, constant-velocity or cold start.
    pub start: StartMode,
    /// Iteration cap of a warm frame (Gauss-Newton iterations; each one new correspondences).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the energy by less than this fraction.
    pub rel_tol: f32,
    /// Adam learning rate of warm frames and of a cold start's fine phase (paper: 1e-3; 3e-3
    /// measured best here; the coarse phase uses `cold.adam_lr`).
    pub adam_lr: f32,
    /// Adam refinements of warm frames and of re-detection candidates end with this many
    /// Gauss-Newton evaluations (the decoder linearised at Adam's result). Adam's small steps
    /// find the basin, Gauss-Newton settles in it: at a given number of evaluations the last
    /// few are worth more as Gauss-Newton steps than as Adam ones.
    #[serde(with = "crate::config::never")]
    pub gauss_newton_polish: Option<usize>,
    /// Λ₁ of the scan→model direction (every scan point to its nearest deformed vertex).
    pub w_scan_to_model: f32,
    /// Λ₁ of the model→scan direction (visible template vertices to their nearest scan point).
    /// Half the scan→model weight. The reason is our reading, not a measurement: vertices the
    /// visibility test keeps near silhouettes and the image border have few or no scan points
    /// there, and at full weight they pull the template toward wrong ones. Measured over 9
    /// neighbouring re-detection settings, 1.0 → 0.5: `arms` 1.21 → 1.14 cm, `arms-close`
    /// 1.09 → 1.02, `step-turn` 2.38 → 2.24 (every weight from 0.25 to 0.7 was better than 1.0
    /// on all three).
    pub w_model_to_scan: f32,
    /// Λ₂: ARAP at the nodes (mean over nodes; paper: 1e-4).
    pub w_arap: f32,
    /// Λ₃: volume at the nodes (mean over nodes; paper: 1e-3).
    pub w_volume: f32,
    /// Geman-McClure scale σ of the data term, metres.
    pub robust_sigma_m: f32,
    /// Pairs farther apart than this are ignored, metres.
    pub gate_m: f32,
    /// The z-buffer of the visibility test is the image downscaled by this factor.
    pub zbuffer_downscale: u32,
    /// A vertex counts as unoccluded within this depth of the z-buffer, metres.
    pub zbuffer_tolerance_m: f32,
    /// Scan points of the scan→model term at most (an even subsample; the dense
    /// correspondence and the quality always use every point).
    pub solve_points: usize,
    /// New nearest neighbours every this many evaluations of a warm frame (in between, the
    /// pairs are kept and only their distances updated: no tree build, no queries).
    pub correspondence_every: usize,
    /// Scans with fewer points keep the previous state and report `Empty`.
    pub min_points: usize,
    /// The damped Gauss-Newton solver in z.
    pub gauss_newton: GaussNewtonConfig,
    /// Cold starts: the first frame, and after a loss.
    pub cold: ColdConfig,
    /// When a frame is bad and when the track is lost.
    pub track: TrackConfig,
    /// Re-detection: a warm frame that fits poorly also tries the encoder's code for the scan.
    pub redetect: RedetectConfig,
    /// Guided starts: on fast motion, more starts toward the encoder's estimate.
    pub guide: GuideConfig,
    /// The nodal residual polish δU (U = Dec(z) + δU).
    pub delta_u: DeltaUConfig,
}

/// `[register.gauss_newton]`: the latent Levenberg-Marquardt solver.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaussNewtonConfig {
    /// Initial Levenberg damping μ of a Gauss-Newton frame: μ times the mean diagonal of the
    /// latent Hessian is added to its diagonal (÷3 after an accepted step, ×4 after a rejected
    /// one).
    pub damping: f32,
    /// The damping never drops below this (a trust region in z for the nonlinear decoder).
    pub damping_min: f32,
    /// Scale of the regularisers' curvature proxy in the Gauss-Newton matrices (0: data term
    /// only; 1: the small-strain bound (8Λ₂ + 6Λ₃)/K · Σ_i ‖∇δu(q_i)‖²).
    pub reg_curvature: f32,
}

/// `[register.cold]`: a cold start (canonicalise, encode at several headings, refine coarse to
/// fine).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColdConfig {
    /// Headings about the up axis tried.
    pub headings: usize,
    /// Of those, the ones with the lowest data term that get a short refinement before one is
    /// picked (1: pick by the initial data term alone).
    pub candidates: usize,
    /// Gauss-Newton iterations of each candidate's refinement.
    pub candidate_iterations: usize,
    /// A cold start is kept only with at least this inlier ratio (else the next frame
    /// cold-starts again).
    pub accept_inlier_ratio: f32,
    /// Geman-McClure scale of the coarse phase (heading search and the `coarse_steps`), metres.
    pub sigma_m: f32,
    /// Distance gate of the coarse phase, metres.
    pub gate_m: f32,
    /// Adam learning rate of the coarse phase.
    pub adam_lr: f32,
    /// Adam steps of the coarse phase (paper: hundreds, at lr 1e-3).
    pub coarse_steps: usize,
    /// Steps of the fine phase, with `robust_sigma_m`, `gate_m` and `adam_lr`.
    pub fine_steps: usize,
    /// In the Adam phases (and a re-detection's), the visibility test runs on every this-many-th
    /// step only; the steps in between keep it and, per `correspondence_every`, their pairs
    /// (1: every step, as the solve of a warm frame's first step).
    pub visibility_every: usize,
    /// With paced and live input, where a cold start runs in the background while the
    /// frames go out `Searching`: a quick one with this many coarse steps (and a fifth as
    /// many fine ones), the whole one only when it does not converge ("never": the whole one
    /// always). A lossless replay (`eval`, `bench` without `--realtime`) always runs the whole
    /// one: on a track a quick start settles a slightly different body, `arms` 1.13 → 1.23 cm
    /// (docs/experiments/live-latency.md), while live the person is tracked 0.6–1.2 s sooner.
    #[serde(with = "crate::config::never")]
    pub quick_coarse_steps: Option<usize>,
}

impl ColdConfig {
    /// The quick cold start of [`ColdConfig::quick_coarse_steps`], if any.
    pub fn quick(&self) -> Option<Self> {
        self.quick_coarse_steps.map(|n| Self {
            coarse_steps: n,
            fine_steps: n / 5,
            ..self.clone()
        })
    }
}

/// `[register.track]`: the tracking state's thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackConfig {
    /// A scan point within this distance of the model is an inlier, metres.
    pub inlier_m: f32,
    /// A frame with a smaller inlier ratio is bad.
    pub bad_inlier_ratio: f32,
    /// A frame with a larger median scan→model residual is bad, metres.
    pub bad_median_m: f32,
    /// Bad frames in a row that mark the track lost (the next frame cold-starts).
    pub lost_after: usize,
    /// A frame with an inlier ratio below this loses the track at once (the subject jumped).
    pub lost_inlier_ratio: f32,
}

/// `[register.redetect]`: re-detection of a warm frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RedetectConfig {
    /// A warm frame whose fit leaves a smaller inlier ratio also tries the encoder's code for
    /// this scan at the track's pose (refined for `iterations`); the lower energy wins. It
    /// catches limbs that moved beyond the gate between frames, which a warm start cannot
    /// follow.
    #[serde(with = "crate::config::never")]
    pub below_inlier: Option<f32>,
    /// A candidate replaces the warm fit only when, besides a lower energy, its median vertex
    /// lies within this distance of the warm fit's, metres (limbs may move, the body may not
    /// be re-identified, e.g. mirrored), or the warm fit is poorer than
    /// `cold.accept_inlier_ratio`.
    pub max_shift_m: f32,
    /// Coarse steps of a candidate with the warm solver (then `max_iterations` fine ones); a
    /// warm fit below `cold.accept_inlier_ratio` is tried against a whole cold start instead
    /// (heading search included).
    pub iterations: usize,
    /// After a re-detection that did not beat a warm fit of at least
    /// `cold.accept_inlier_ratio`, this many frames skip it (a subject the model fits loosely,
    /// e.g. a real person in clothes, would otherwise pay for one on every frame).
    pub backoff: usize,
    /// A warm frame whose start energy exceeds this multiple of the last frame's final energy
    /// (fast motion) tries a re-detection whatever its inlier ratio.
    #[serde(with = "crate::config::never")]
    pub motion_ratio: Option<f32>,
    /// A candidate whose lowest energy after this many of its fine steps is still above
    /// `abandon_ratio` times the warm fit's final energy is dropped there, not refined to the
    /// end (never: every candidate runs its `max_iterations` fine steps).
    #[serde(with = "crate::config::never")]
    pub abandon_after: Option<usize>,
    /// See `abandon_after`.
    pub abandon_ratio: f32,
}

/// `[register.guide]`: guided starts on fast motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuideConfig {
    /// A warm frame whose start energy exceeds this multiple of the last frame's final energy
    /// (fast motion) scores `starts` more starts before its refinement.
    #[serde(with = "crate::config::never")]
    pub motion_ratio: Option<f32>,
    /// Starts on the way from the warm start toward the encoder's estimate for the scan (its
    /// code at the track's rotation, the origin as in a cold start), evenly spaced up to
    /// `reach` of the way; the refinement begins at the lowest energy among them and the warm
    /// start (one whose median vertex moves more than `redetect.max_shift_m` is not taken).
    pub starts: usize,
    /// How far toward the encoder's estimate the farthest guided start lies (1 = all the way).
    pub reach: f32,
}

/// `[register.delta_u]`: the nodal residual polish after the latent solve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeltaUConfig {
    /// Polish every frame.
    pub enabled: bool,
    /// Gauss-Newton steps of the polish.
    pub iterations: usize,
    /// With `enabled` off, polish anyway on a frame whose latent fit leaves a median
    /// scan→model residual above this (mm): a subject the latent space cannot explain (a real
    /// person, unusual clothing) gets the nodal residual, well-explained frames keep the
    /// correspondence of the latent fit.
    #[serde(with = "crate::config::never")]
    pub above_median_mm: Option<f32>,
    /// Prior weight λ_δ on the mean ‖δU‖² per node (m⁻² relative to the data term).
    pub weight: f32,
}

/// Whether a warm frame's start energy marks fast motion: over `ratio` times the last frame's
/// final energy (never without a ratio or a last frame).
pub fn fast_motion(ratio: Option<f32>, start_energy: f32, last_energy: Option<f32>) -> bool {
    ratio.is_some_and(|r| last_energy.is_some_and(|l| start_energy > r * l))
}

impl RegisterConfig {
    /// Checks every number for its range (a zero damping or step count, a negative or NaN
    /// scale would make the solver spin or every fit fail); the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        use crate::config::{first_out_of_range, Range::*};
        let unit = Closed(0.0, 1.0);
        let count = |n: usize| n as f32;
        let one_or_more = Closed(1.0, f32::INFINITY);
        // An option that is off has nothing to check.
        let or_ok = |v: Option<f32>| v.unwrap_or(0.0);
        let (gn, cold, track, re, guide, du) = (
            &self.gauss_newton,
            &self.cold,
            &self.track,
            &self.redetect,
            &self.guide,
            &self.delta_u,
        );
        let checks = [
            ("adam_lr", self.adam_lr, Positive),
            ("cold.adam_lr", cold.adam_lr, Positive),
            ("gauss_newton.damping", gn.damping, Positive),
            ("gauss_newton.damping_min", gn.damping_min, NonNegative),
            ("gauss_newton.reg_curvature", gn.reg_curvature, NonNegative),
            ("rel_tol", self.rel_tol, NonNegative),
            ("w_scan_to_model", self.w_scan_to_model, NonNegative),
            ("w_model_to_scan", self.w_model_to_scan, NonNegative),
            ("w_arap", self.w_arap, NonNegative),
            ("w_volume", self.w_volume, NonNegative),
            ("delta_u.weight", du.weight, NonNegative),
            ("robust_sigma_m", self.robust_sigma_m, Positive),
            ("gate_m", self.gate_m, Positive),
            ("cold.sigma_m", cold.sigma_m, Positive),
            ("cold.gate_m", cold.gate_m, Positive),
            ("track.inlier_m", track.inlier_m, Positive),
            ("track.bad_median_m", track.bad_median_m, Positive),
            ("zbuffer_tolerance_m", self.zbuffer_tolerance_m, Positive),
            ("redetect.max_shift_m", re.max_shift_m, NonNegative),
            (
                "delta_u.above_median_mm",
                or_ok(du.above_median_mm),
                NonNegative,
            ),
            ("track.bad_inlier_ratio", track.bad_inlier_ratio, unit),
            ("track.lost_inlier_ratio", track.lost_inlier_ratio, unit),
            ("cold.accept_inlier_ratio", cold.accept_inlier_ratio, unit),
            ("redetect.below_inlier", or_ok(re.below_inlier), unit),
            ("guide.reach", guide.reach, NonNegative),
            ("redetect.motion_ratio", or_ok(re.motion_ratio), NonNegative),
            ("guide.motion_ratio", or_ok(guide.motion_ratio), NonNegative),
            ("redetect.abandon_ratio", re.abandon_ratio, NonNegative),
            ("cold.headings", count(cold.headings), one_or_more),
            ("solve_points", count(self.solve_points), one_or_more),
            ("cold.candidates", count(cold.candidates), one_or_more),
            (
                "correspondence_every",
                count(self.correspondence_every),
                one_or_more,
            ),
            (
                "cold.visibility_every",
                count(cold.visibility_every),
                one_or_more,
            ),
            ("track.lost_after", count(track.lost_after), one_or_more),
            ("min_points", count(self.min_points), one_or_more),
            (
                "zbuffer_downscale",
                self.zbuffer_downscale as f32,
                Closed(1.0, 64.0),
            ),
        ];
        if let Some(e) = first_out_of_range("[register] ", &checks) {
            return Err(e);
        }
        if let SubjectHeight::Known(h) = self.subject_height_m {
            if !(1.0..=2.5).contains(&h) {
                return Err(format!(
                    "[register] subject_height_m = {h}: expected a standing height in metres, 1.0 to 2.5"
                ));
            }
        }
        if self.w_scan_to_model + self.w_model_to_scan <= 0.0 {
            return Err(
                "[register] w_scan_to_model and w_model_to_scan are both 0: no data term".into(),
            );
        }
        Ok(())
    }

    /// The settings of a cold start's coarse phase: `cold.sigma_m`, `cold.gate_m` and
    /// `cold.adam_lr` in place of the fine ones.
    pub fn coarse(&self) -> Self {
        Self {
            robust_sigma_m: self.cold.sigma_m,
            gate_m: self.cold.gate_m,
            adam_lr: self.cold.adam_lr,
            ..self.clone()
        }
    }
}

impl Default for RegisterConfig {
    fn default() -> Self {
        Self {
            model: "default".into(),
            subject_height_m: SubjectHeight::Template,
            solver: Solver::GaussNewton,
            start: StartMode::Warm,
            max_iterations: 7,
            rel_tol: 1e-4,
            adam_lr: 3e-3,
            gauss_newton_polish: None,
            w_scan_to_model: 1.0,
            w_model_to_scan: 0.5,
            w_arap: 1e-4,
            w_volume: 1e-3,
            robust_sigma_m: 0.06,
            gate_m: 0.2,
            zbuffer_downscale: 4,
            zbuffer_tolerance_m: 0.03,
            solve_points: 1500,
            correspondence_every: 2,
            min_points: 150,
            gauss_newton: GaussNewtonConfig::default(),
            cold: ColdConfig::default(),
            track: TrackConfig::default(),
            redetect: RedetectConfig::default(),
            guide: GuideConfig::default(),
            delta_u: DeltaUConfig::default(),
        }
    }
}

impl Default for GaussNewtonConfig {
    fn default() -> Self {
        Self {
            damping: 1.0,
            damping_min: 0.3,
            reg_curvature: 1.0,
        }
    }
}

impl Default for ColdConfig {
    fn default() -> Self {
        Self {
            headings: 8,
            candidates: 3,
            candidate_iterations: 5,
            accept_inlier_ratio: 0.75,
            sigma_m: 0.15,
            gate_m: 0.4,
            adam_lr: 0.01,
            coarse_steps: 500,
            fine_steps: 100,
            visibility_every: 2,
            quick_coarse_steps: Some(60),
        }
    }
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            inlier_m: 0.03,
            bad_inlier_ratio: 0.6,
            bad_median_m: 0.04,
            lost_after: 2,
            lost_inlier_ratio: 0.25,
        }
    }
}

impl Default for RedetectConfig {
    fn default() -> Self {
        Self {
            below_inlier: Some(0.97),
            max_shift_m: 0.12,
            iterations: 30,
            backoff: 4,
            motion_ratio: None,
            abandon_after: None,
            abandon_ratio: 1.05,
        }
    }
}

impl Default for GuideConfig {
    fn default() -> Self {
        Self {
            motion_ratio: None,
            starts: 4,
            reach: 0.4,
        }
    }
}

impl Default for DeltaUConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            iterations: 2,
            above_median_mm: Some(15.0),
            weight: 0.05,
        }
    }
}

/// The subject's standing height the regularisers measure the deformation against
/// (`register.subject_height_m`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum SubjectHeight {
    /// The template's own (`"never"`).
    #[default]
    Template,
    /// A known height, metres.
    Known(f32),
    /// Estimated by each track from its first full-body frames (`"estimate"`).
    Estimate,
}

impl std::str::FromStr for SubjectHeight {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "never" => Ok(Self::Template),
            "estimate" => Ok(Self::Estimate),
            _ => s.parse::<f32>().map(Self::Known).map_err(|_| {
                format!("expected a height in metres, \"estimate\" or \"never\", got \"{s}\"")
            }),
        }
    }
}

impl std::fmt::Display for SubjectHeight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Template => f.write_str("never"),
            Self::Known(h) => write!(f, "{h}"),
            Self::Estimate => f.write_str("estimate"),
        }
    }
}

impl Serialize for SubjectHeight {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Known(h) => s.serialize_f32(*h),
            other => s.serialize_str(&other.to_string()),
        }
    }
}

impl<'de> Deserialize<'de> for SubjectHeight {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Number(f32),
            Word(String),
        }
        match Raw::deserialize(d)? {
            Raw::Number(h) => Ok(Self::Known(h)),
            Raw::Word(w) => w.parse().map_err(serde::de::Error::custom),
        }
    }
}
