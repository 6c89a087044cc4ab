//! Online registration of the deformable template to each frame's scan (docs/design.md §5) and dense
//! correspondence (docs/design.md §6).
//!
//! # API (stable; the eval, bench, match and viewer code build on it)
//!
//! ```text
//! use deformstream::register::{Registrar, RegisterConfig, correspondence_colors};
//! let mut reg = Registrar::with_default_model(RegisterConfig::default())?; // shipped basis + model
//! // or Registrar::new(Box::new(prior), Arc::new(basis), template.mesh.triangles.clone(), cfg)
//! let res = reg.register(&scan, &camera.intrinsics);     // one call per frame, in order
//! res.state        // Some(Tracking | Cold | Lost | Empty)
//! res.pose         // RigidPose: canonical → camera, p = s·R·x + t
//! res.z, res.u     // latent code, nodal parameters U = Dec(z) + δU (canonical frame)
//! res.vertices     // deformed template, camera frame, template vertex order
//! res.nodes        // deformed nodes D(q_i), camera frame
//! res.scan_to_template[j]  // SurfaceHit { triangle, bary, vertex, distance } per scan point
//! res.template_to_scan[i]  // Option<u32>: nearest scan point of each visible vertex
//! res.quality      // inlier_ratio, mean_mm, median_mm, p95_mm, visible_vertices, bad
//! res.energy, res.initial_energy, res.iterations, res.timings, res.bad_streak
//! reg.reset();     // forget the track: the next frame cold-starts
//! reg.track(), reg.set_track(track) // the carried state (pose, z, δU)
//! let (track, rms) = reg.fit_track(&gt_vertices_camera, scan.floor.as_ref()); // state from
//! // known vertices, e.g. ground_truth_template_vertices(recording, frame, &template)
//! // The pipeline: PipelineOptions { register: Some(cfg), .. } builds it on the shipped model,
//! // pipeline::run_with_registrar takes your own; FrameOutput::registration holds the result.
//! let colours = correspondence_colors(&template); // per template vertex, rest xyz → RGB
//! scan_colors(&res.scan_to_template, &template.mesh.triangles, &colours, &mut out);
//! ```
//!
//! # Method
//!
//! State per track ([`Track`]): rigid pose (R, t, optional scale), latent z, nodal residual δU;
//! the deformed template is `V = s·R·(rest + Φ·(Dec(z) + δU)) + t`.
//!
//! - **Cold start** (first frame, after a loss, or `start = "cold"`): up axis from the floor
//!   plane (else −Y of the camera), origin = the scan centroid projected onto the floor, and
//!   `cold.headings` candidate headings about the up axis (0 = template facing the camera). For each,
//!   the scan is mapped to the canonical frame, `z₀ = Enc(scan)`, and the data term evaluated;
//!   the lowest wins, then `cold.coarse_steps` Adam steps. The
//!   heading search and that solve run *coarse* (`cold.sigma_m`, `cold.gate_m`,
//!   `cold.adam_lr`: a wide kernel pulls limbs far from their scan points), then
//!   `cold.fine_steps` run at the configured settings. With a body-frame model
//!   (`register.model = "fast-motion"`) the up axis is the trunk's instead: carried on from
//!   the track's last two good fits (the trunk's last turn repeated, its centre moved on in a
//!   straight line), else the model's trunk-axis network's ([`crate::model::axis`]), else the
//!   floor's; a re-detection turns the track's rotation onto the same axis.
//! - **Re-detection** (warm frames whose inlier ratio is below `redetect.below_inlier`, or,
//!   with `redetect.motion_ratio`, whose start energy exceeds that multiple of the last final
//!   energy — fast motion; `config/accurate.toml` sets it): the
//!   encoder's code for the scan at the track's rotation, refined the same coarse-to-fine way,
//!   replaces the warm fit when its energy is lower and its median vertex stays within
//!   `redetect.max_shift_m` of the warm fit's (a limb moved, the body was not re-identified).
//!   A warm fit below `cold.accept_inlier_ratio` is tried against a whole cold start instead,
//!   kept on lower energy alone. With `redetect.abandon_after`, a candidate still above
//!   `redetect.abandon_ratio` times the warm fit's energy that many fine steps in is dropped
//!   there (most losing candidates stay above the warm fit from their first fine steps).
//! - **Warm start**: the previous frame's (pose, z, δU), optionally extrapolated with constant
//!   velocity. **Guided start** (with `guide.motion_ratio`, on fast-motion frames as above;
//!   `config/guided.toml` sets it): `guide.starts` starts on the way from that state toward the
//!   encoder's estimate for the scan (pose and code together, up to `guide.reach` of the way)
//!   are scored too, and the refinement begins at the lowest that keeps the median vertex
//!   within `redetect.max_shift_m`.
//! - **Objective**: scan→model over every scan point (its nearest *visible* deformed vertex:
//!   a scan point images visible surface, and the nearest vertex on the far
//!   side of an arm or the torso is a wrong pair; measured better for every mode, e.g. the
//!   paper's refinement 1.04 → 0.90 cm on `arms`) and model→scan over the visible template
//!   vertices (inside the image, front-facing, unoccluded in a z-buffer of the deformed
//!   template at 1/`zbuffer_downscale` resolution) to their nearest scan point; each
//!   direction is the mean Geman-McClure ρ(d²) = σ²d²/(σ²+d²) with pairs beyond `gate_m`
//!   ignored (they cost ρ(gate²)). Point-to-point distances: the
//!   Gauss-Newton matrix is then isotropic, Φᵀ W Φ ⊗ I₃, which makes the latent Hessian a
//!   cheap K×K·(3K×D) product. Plus Λ₂·ARAP and Λ₃·volume (means over the nodes, through
//!   `Basis::regularisers_accumulate`) and λ_δ·mean‖δU‖².
//! - **Gauss-Newton** (`solver = "gauss-newton"`, the default on warm frames): the decoder
//!   Jacobian dU/dz is taken once per frame; every iteration finds new correspondences, takes
//!   a weighted Procrustes pose step, and solves `(Jᵀ(2s²ΦᵀWΦ⊗I)J + μ·h̄·I) Δz = −∂E/∂z`
//!   (D×D; h̄ the mean diagonal of the latent Hessian; ∂E/∂z by the decoder's exact backward
//!   pass of Φᵀ∂E/∂V + regulariser gradients). Levenberg: a step that does not lower the
//!   energy (evaluated with fresh correspondences) is rejected and μ raised. Identity damping
//!   bounds the step in every latent direction alike; damping by JᵀJ let z run off along
//!   directions the linearised decoder barely moves (measured: most steps rejected).
//! - **Adam** (`solver = "adam"`, and always after a cold start's heading
//!   search): the paper's refinement with the same pose step every iteration; lr `adam_lr`
//!   (3e-3), `max_iterations` steps a warm frame, `cold.coarse_steps` (500, coarse) +
//!   `cold.fine_steps` (100) after a cold start. On warm frames its steps are bounded by the
//!   learning rate in every dimension and a moving subject outruns them (see
//!   `Solver::GaussNewton`).
//!   With `gauss_newton_polish`, a warm frame's Adam steps and a re-detection candidate's
//!   fine ones are followed by that many Gauss-Newton evaluations from Adam's result (the
//!   decoder linearised there): Adam finds the basin, Gauss-Newton settles in it, lower
//!   than as many more Adam steps would (a test).
//! - **δU polish** (`[register.delta_u] enabled = true`): a few damped Gauss-Newton steps on δU directly (K×K
//!   solve shared by the axes), smoothed by ARAP/volume and kept small by the δU prior.
//! - Stop on a relative decrease below `rel_tol` or the iteration cap. Iteration counts are
//!   energy evaluations.
//! - **Cost per warm frame**: the solve uses an even subsample of the scan (`solve_points`),
//!   the visibility of the warm start for the whole frame, and new nearest
//!   neighbours every `correspondence_every`-th evaluation (in between the pairs are kept and
//!   their distances updated: an upper bound of the energy, so an accepted step is still a
//!   descent step); the decoder Jacobian is computed once per frame, at its start (the
//!   gradient is always the decoder's exact backward pass). The dense correspondence and the
//!   quality at the end use every scan point, a fresh visibility test and fresh trees (the
//!   correspondence over every vertex: restricted to the visible ones it measured better on
//!   `arms` and far worse on the turning `step-turn`).
//! - **Measured defaults** (`deformstream eval`, shipped recordings, first trained models):
//!   point-to-point pairs (point-to-plane weighting lowered the residual but raised the
//!   correspondence error), σ = 6 cm, δU polish off (it fits the
//!   surface to ~5 mm and matches raised hands, but the template slides along the surface and
//!   the correspondence error grows by 1–4 cm; turn it on with `delta_u.enabled = true` where the
//!   surface fit matters more than the correspondence).
//! - **Quality**: point-to-surface scan→model distances (nearest vertex, then the best of its
//!   triangles): inlier ratio, mean/median/p95. A frame is bad when the inlier ratio is below
//!   `track.bad_inlier_ratio` or the median above `track.bad_median_m`; `track.lost_after` bad frames in a row
//!   mark the track [`TrackState::Lost`] and the next frame cold-starts. A scan with fewer than
//!   `min_points` points keeps the state and reports [`TrackState::Empty`] with the previous
//!   result. State changes are logged with `tracing`.
//!
//! Frames: camera RDF (metres); canonical frame per the model (metres, +Y up, template facing
//! +Z; origin on the floor under the scan centroid, or for a body-frame model
//! ([`crate::model::data::CanonicalFrame::Body`]) under it along the body's own axis, where a
//! warm frame's re-detection places the scan at the track's rotation).

pub mod config;
pub mod correspond;
pub mod fit;
pub mod geometry;
pub mod height;
pub mod latent;
pub mod model_prior;
pub(crate) mod objective;
pub mod registrar;
mod visibility;

pub use config::{
    ColdConfig, DeltaUConfig, GaussNewtonConfig, GuideConfig, RedetectConfig, RegisterConfig,
    Solver, StartMode, SubjectHeight, TrackConfig,
};
pub use correspond::{
    correspondence_colors, hit_position, rest_colors, scan_colors, SurfaceHit, VertexTriangles,
};
pub use fit::{fit_nodal_parameters, fit_vertices, ground_truth_template_vertices};
pub use geometry::RigidPose;
pub use latent::{LatentPrior, LinearPrior};
pub use model_prior::{shipped_basis, ModelPrior};
pub use objective::EnergyTerms;
pub use registrar::{
    canonical_frame, heading_rotation, template_height, Quality, RegisterError, RegisterTimings,
    Registrar, RegistrationResult, Track, TrackSnapshot, TrackState,
};
