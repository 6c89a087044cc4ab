//! The per-frame preprocess stage: back-project → floor → person → downsample → normals.

use super::backproject::{
    fill_grid, ray_tables, sample_grid, CloudSource, DepthSource, GridSpec, PixelSource,
};
use super::cell_clusters::CellClusters;
use super::components::{Boundary, BoundaryFinder, GridComponents};
use super::config::{ClusterConfig, PreprocessConfig};
use super::downsample::{DownsampleInput, DownsampleOutput, VoxelDownsampler};
use super::error::PreprocessError;
use super::floor::FloorTracker;
use super::normals::{GridView, KnnNormals};
use super::person::{attach, exclusions, rank, Axes, ClusterStats};
use super::plane::Plane;
use super::scan::{EmptyReason, PreprocessStats, Scan};
use super::split::PeopleSplitter;
use crate::camera::{CameraConfig, Intrinsics};
use crate::frame::{Frame, FrameData, PointCloud, RgbImage};
use glam::Vec3;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Turns frames into [`Scan`]s. Owns every per-pixel buffer, so steady-state processing
/// allocates only the returned scan, and carries the state that makes consecutive frames
/// cheaper and steadier: the floor plane, the previous person's centroid and voxel size.
pub struct Preprocessor {
    cfg: PreprocessConfig,
    floor: FloorTracker,
    previous_person: Option<Vec3>,
    /// Frame pixels of the previous organised frame's person (0: none).
    previous_person_pixels: usize,
    rays: Option<(Intrinsics, Vec<f32>, Vec<f32>)>,
    sample: Vec<Vec3>,
    grid_points: Vec<Vec3>,
    grid_z: Vec<f32>,
    grid_colors: Vec<[u8; 3]>,
    components: GridComponents,
    boundaries: BoundaryFinder,
    splitter: PeopleSplitter,
    cells: CellClusters,
    selected: Vec<bool>,
    members: Vec<u32>,
    /// One per person slot, so each keeps its voxel edge from frame to frame.
    downsamplers: Vec<VoxelDownsampler>,
    /// Clusters already given to a person this frame, and those the person being built may
    /// not take.
    taken: Vec<bool>,
    excluded: Vec<bool>,
    /// The one-person vector [`Preprocessor::process_into`] goes through.
    one: Vec<Scan>,
    source: Vec<u32>,
    cloud_points: Vec<Vec3>,
    cloud_colors: Vec<[u8; 3]>,
    member_points: Vec<Vec3>,
    knn: KnnNormals,
}

/// Auto stride 3 (≈ 7 mm on a person at 1.3 m) needs this many grid cells of person per
/// target point, so the voxel centroids still average several measurements.
const COARSE_CELLS_PER_POINT: f32 = 2.5;

/// Fewer normals than this are computed on the calling thread (a pool wake-up costs more).
const PARALLEL_MIN_NORMALS: usize = 1000;

/// Milliseconds since `t`.
fn ms(t: Instant) -> f32 {
    t.elapsed().as_secs_f32() * 1e3
}

impl Preprocessor {
    /// A preprocessor with no history.
    pub fn new(cfg: PreprocessConfig) -> Self {
        Self {
            cfg,
            floor: FloorTracker::default(),
            previous_person: None,
            previous_person_pixels: 0,
            rays: None,
            sample: Vec::new(),
            grid_points: Vec::new(),
            grid_z: Vec::new(),
            grid_colors: Vec::new(),
            components: GridComponents::default(),
            boundaries: BoundaryFinder::default(),
            splitter: PeopleSplitter::default(),
            cells: CellClusters::default(),
            selected: Vec::new(),
            members: Vec::new(),
            downsamplers: Vec::new(),
            taken: Vec::new(),
            excluded: Vec::new(),
            one: Vec::new(),
            source: Vec::new(),
            cloud_points: Vec::new(),
            cloud_colors: Vec::new(),
            member_points: Vec::new(),
            knn: KnnNormals::default(),
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &PreprocessConfig {
        &self.cfg
    }

    /// The floor plane currently tracked (kept across frames where the floor was hidden).
    pub fn tracked_floor(&self) -> Option<Plane> {
        self.floor.plane()
    }

    /// Forgets the history (floor, previous person, voxel size), e.g. after a seek or when
    /// the tracker downstream lost the person.
    pub fn reset(&mut self) {
        self.floor.reset();
        self.previous_person = None;
        self.previous_person_pixels = 0;
        for d in &mut self.downsamplers {
            d.reset();
        }
    }

    /// Preprocesses one frame into a new [`Scan`].
    pub fn process(&mut self, frame: &Frame) -> Result<Scan, PreprocessError> {
        let mut scan = Scan::default();
        self.process_into(frame, &mut scan)?;
        Ok(scan)
    }

    /// Preprocesses one frame into `scan`, reusing its allocations. An empty frame or a
    /// frame without a person is not an error: `scan` is then empty and
    /// `scan.stats.empty_reason` says why.
    pub fn process_into(&mut self, frame: &Frame, scan: &mut Scan) -> Result<(), PreprocessError> {
        let mut people = std::mem::take(&mut self.one);
        people.clear();
        people.push(std::mem::take(scan));
        let result = self.process_people_into(frame, 1, &[], &mut people);
        match (result, people.pop()) {
            (Ok(_), Some(person)) => *scan = person,
            (Ok(view), None) => {
                // Nobody: the frame's figures, its floor and the reason.
                *scan = Scan {
                    stats: view.stats,
                    floor: view.floor,
                    ..Scan::default()
                };
            }
            (Err(e), person) => {
                *scan = person.unwrap_or_default();
                scan.clear();
                self.one = people;
                return Err(e);
            }
        }
        self.one = people;
        Ok(())
    }

    /// Preprocesses one frame into one scan per person, at most `max_people`, into `people`
    /// (its scans' allocations are reused; it is truncated to the people found).
    ///
    /// `seeds` are the tracked people's predicted centroids (empty when one person is
    /// tracked). Each seed takes its nearest person cluster within `cluster.track_gate_m`;
    /// clusters nearer another seed are not attached to it as parts, and a cluster is
    /// split into side-by-side people only when it holds two seeds. Without seeds the first
    /// person is the one nearest the previous frame's first person, else the largest. Other
    /// people follow by size. A body part attached to one person is not offered to the
    /// next. Returns the frame's figures (input,
    /// floor, clusters, timings; `empty_reason` set when nobody was found) and floor. Each
    /// scan's stats repeat those and add its own (points, attached parts, voxel size,
    /// normals).
    pub fn process_people_into(
        &mut self,
        frame: &Frame,
        max_people: usize,
        seeds: &[Vec3],
        people: &mut Vec<Scan>,
    ) -> Result<FrameView, PreprocessError> {
        let t0 = Instant::now();
        self.cfg.validate()?;
        let max_people = max_people.max(1);
        let mut stats = PreprocessStats::default();
        let mut floor = None;
        match &frame.data {
            FrameData::Rgbd { depth, rgb } => {
                let (w, h) = (depth.width as usize, depth.height as usize);
                check_len(frame, "depth", depth.data.len(), w * h)?;
                check_camera(frame, &frame.camera, depth.width, depth.height)?;
                let colors = rgb
                    .as_ref()
                    .map(|rgb| rgb_pixels(frame, rgb, depth.width, depth.height))
                    .transpose()?;
                let intr = frame.camera.intrinsics;
                if self.rays.as_ref().is_none_or(|(i, _, _)| *i != intr) {
                    let (mut rx, mut ry) = (Vec::new(), Vec::new());
                    ray_tables(&intr, &mut rx, &mut ry);
                    self.rays = Some((intr, rx, ry));
                }
                // Taken out for the call so `self` stays borrowable; put back below.
                let Some((ri, rx, ry)) = self.rays.take() else {
                    people.clear();
                    return Ok(FrameView { stats, floor: None });
                };
                let src = DepthSource {
                    depth: &depth.data,
                    metres_per_unit: 1.0 / frame.camera.depth_scale_per_metre,
                    ray_x: &rx,
                    ray_y: &ry,
                };
                let grid = GridInput {
                    width: w,
                    height: h,
                    colors,
                    intr: &intr,
                };
                self.process_grid(
                    &src,
                    &grid,
                    (max_people, seeds),
                    (&mut stats, &mut floor),
                    people,
                );
                self.rays = Some((ri, rx, ry));
            }
            FrameData::Cloud(cloud) => {
                if let Some(c) = &cloud.colors {
                    check_len(frame, "cloud colours", c.len(), cloud.points.len())?;
                }
                match cloud.organised {
                    Some((w, h)) => {
                        check_len(
                            frame,
                            "organised cloud",
                            cloud.points.len(),
                            w as usize * h as usize,
                        )?;
                        let src = CloudSource {
                            points: &cloud.points,
                        };
                        let intr = frame.camera.intrinsics;
                        let grid = GridInput {
                            width: w as usize,
                            height: h as usize,
                            colors: cloud.colors.as_deref(),
                            intr: &intr,
                        };
                        self.process_grid(
                            &src,
                            &grid,
                            (max_people, seeds),
                            (&mut stats, &mut floor),
                            people,
                        );
                    }
                    None => self.process_cloud(
                        cloud,
                        (max_people, seeds),
                        (&mut stats, &mut floor),
                        people,
                    ),
                }
            }
        }
        match people.first() {
            Some(first) => self.previous_person = first.centroid(),
            None => {
                self.previous_person_pixels = 0;
                stats.empty_reason.get_or_insert(EmptyReason::NoPerson);
            }
        }
        let total_ms = ms(t0);
        stats.times.total_ms = total_ms;
        for p in people.iter_mut() {
            p.stats.output_points = p.points.len();
            p.stats.times.total_ms = total_ms;
        }
        Ok(FrameView { stats, floor })
    }

    /// Organised input: depth image or image-shaped cloud.
    fn process_grid<S: PixelSource>(
        &mut self,
        src: &S,
        input: &GridInput<'_>,
        (max_people, seeds): (usize, &[Vec3]),
        (stats, floor_out): (&mut PreprocessStats, &mut Option<Plane>),
        people: &mut Vec<Scan>,
    ) {
        let (w, h, colors, intr) = (input.width, input.height, input.colors, input.intr);
        let cfg = &self.cfg;
        let range = (cfg.min_depth_m, cfg.max_depth_m);
        stats.input = w * h;

        let t = Instant::now();
        let per_sample = sample_grid(
            src,
            w,
            h,
            cfg.floor.sample_stride_px as usize,
            range,
            &mut self.sample,
        );
        let (floor, status) = self.floor.update(&self.sample, per_sample, &cfg.floor);
        stats.floor_status = status;
        *floor_out = floor;
        stats.times.floor_ms = ms(t);

        let t = Instant::now();
        let stride = self.grid_stride(w);
        let grid = GridSpec {
            width: w,
            height: h,
            stride,
        };
        stats.pixel_stride = stride;
        let floor_cut = floor.map(|p| (p, cfg.floor.clearance_m));
        let counts = fill_grid(
            src,
            &grid,
            range,
            floor_cut,
            colors,
            &mut self.grid_points,
            &mut self.grid_z,
            &mut self.grid_colors,
        );
        stats.valid = counts.valid;
        stats.in_range = counts.in_range;
        stats.floor_points = counts.floor;
        stats.times.backproject_ms = ms(t);
        if let Some(reason) = empty_reason(counts.valid, counts.in_range, counts.active()) {
            stats.empty_reason = Some(reason);
            people.truncate(0);
            return;
        }

        let t = Instant::now();
        // Size thresholds are in frame pixels; a grid cell stands for stride² of them.
        let cells_per_pixel = 1.0 / (stride * stride) as f32;
        let cluster_cfg = ClusterConfig {
            min_points: (cfg.cluster.min_points as f32 * cells_per_pixel).ceil() as usize,
            attach_min_points: (cfg.cluster.attach_min_points as f32 * cells_per_pixel).ceil()
                as usize,
            ..cfg.cluster.clone()
        };
        let axes = Axes::from_up(floor.map_or(Vec3::from_array(cfg.floor.up_hint), |p| p.normal));
        let (cols, rows) = (grid.cols(), grid.rows());
        self.components.label(
            &self.grid_points,
            &self.grid_z,
            cols,
            rows,
            &cluster_cfg,
            &axes,
        );
        let mut clusters = std::mem::take(&mut self.components.clusters);
        let components = &self.components;
        stats.split_clusters = self.splitter.split(
            &mut clusters,
            &cluster_cfg,
            &axes,
            &self.grid_points,
            seeds,
            |i| components.cluster_of(i),
        );
        self.components.clusters = clusters;
        let ranking = rank(
            &self.components.clusters,
            &cluster_cfg,
            self.previous_person,
            (seeds, &axes),
        );
        stats.clusters = ranking.candidates;
        stats.plausible_clusters = ranking.plausible;
        if ranking.order.is_empty() {
            stats.empty_reason = Some(EmptyReason::NoPerson);
            stats.times.segment_ms = ms(t);
            people.truncate(0);
            return;
        }
        let (components, splitter, points) = (&self.components, &self.splitter, &self.grid_points);
        let boundaries = self.boundaries.find(&self.grid_z, cols, &cluster_cfg, |i| {
            components
                .cluster_of(i)
                .map(|c| splitter.part_of(c, points[i], &axes))
        });
        stats.times.segment_ms = ms(t);
        // A cell's footprint at depth z is s²·(z/fx)·(z/fy) m² on a surface facing the camera.
        let cell_area = if intr.fx > 0.0 && intr.fy > 0.0 {
            (stride * stride) as f32 / (intr.fx * intr.fy)
        } else {
            0.0
        };
        let view = GridView {
            points: &self.grid_points,
            cols,
            rows,
            jump_m: cfg.cluster.depth_jump_m,
            jump_per_m2: cfg.cluster.depth_jump_per_m2,
        };
        // The normal radius is given in frame pixels.
        let radius = (cfg.normal_radius_px as usize).div_ceil(stride).max(1) as u32;
        self.taken.clear();
        self.taken.resize(self.components.clusters.len(), false);
        let mut found = 0;
        for (&person, &seed) in ranking.order.iter().zip(&ranking.seed_of) {
            if found == max_people {
                break;
            }
            if self.taken[person] {
                continue;
            }
            let t = Instant::now();
            let (attached, _) = pick_person(
                &self.components.clusters,
                (person, seed, seeds, &axes),
                &cluster_cfg,
                boundaries,
                &mut self.taken,
                (&mut self.excluded, &mut self.selected),
            );
            gather_members(
                self.grid_points.len(),
                |i| self.components.cluster_of(i),
                &self.grid_points,
                &self.splitter,
                &axes,
                &self.selected,
                &mut self.members,
            );
            if found == 0 {
                self.previous_person_pixels = self.members.len() * stride * stride;
            }
            let (scan, kept_colors) =
                person_slot(people, &mut self.downsamplers, found, (*stats, floor));
            scan.stats.attached_clusters = attached;
            scan.stats.person_points = self.members.len();
            scan.stats.times.segment_ms += ms(t);

            let t = Instant::now();
            let area: f32 = self
                .members
                .iter()
                .map(|&i| self.grid_z[i as usize].powi(2))
                .sum::<f32>()
                * cell_area;
            let grid_colors = colors.map(|_| &self.grid_colors[..]);
            let mut out_colors = colors.map(|_| kept_colors.unwrap_or_default());
            let ds = self.downsamplers[found].run(
                &DownsampleInput {
                    points: &self.grid_points,
                    members: &self.members,
                    colors: grid_colors,
                    area_hint_m2: area,
                },
                cfg.target_points,
                cfg.target_tolerance,
                DownsampleOutput {
                    points: &mut scan.points,
                    colors: out_colors.as_mut(),
                    source: &mut self.source,
                },
            );
            scan.colors = out_colors;
            scan.pixels.extend(
                self.source
                    .iter()
                    .map(|&cell| grid.pixel(cell as usize) as u32),
            );
            scan.stats.voxel_m = ds.voxel_m;
            scan.stats.voxel_passes = ds.passes;
            scan.stats.times.downsample_ms = ms(t);

            if cfg.normals {
                let t = Instant::now();
                let fallbacks = AtomicUsize::new(0);
                let normal = |(&cell, &p): (&u32, &Vec3)| {
                    view.normal_at(cell as usize, radius).unwrap_or_else(|| {
                        fallbacks.fetch_add(1, Ordering::Relaxed);
                        super::normals::facing_camera(p)
                    })
                };
                if scan.points.len() >= PARALLEL_MIN_NORMALS && rayon::current_num_threads() > 1 {
                    self.source
                        .par_iter()
                        .zip(&scan.points)
                        .map(normal)
                        .collect_into_vec(&mut scan.normals);
                } else {
                    scan.normals
                        .extend(self.source.iter().zip(&scan.points).map(normal));
                }
                scan.stats.normal_fallbacks = fallbacks.into_inner();
                scan.stats.times.normals_ms = ms(t);
            }
            found += 1;
        }
        people.truncate(found);
    }

    /// The processing-grid stride for a frame `width` pixels wide (see
    /// [`PreprocessConfig::pixel_stride`]).
    fn grid_stride(&self, width: usize) -> usize {
        if let Some(s) = self.cfg.pixel_stride {
            return s as usize;
        }
        let target = self.cfg.target_points as f32;
        let cells = |s: usize| (self.previous_person_pixels / (s * s)) as f32;
        match self.previous_person_pixels {
            0 if width >= 640 => 2,
            0 => 1,
            // A close person: coarse, while each output point still averages several cells.
            _ if cells(3) >= COARSE_CELLS_PER_POINT * target => 3,
            // Stride 2 while the person still gets its target count.
            _ if cells(2) >= target => 2,
            _ => 1,
        }
    }

    /// Unorganised cloud: no pixel grid, so clusters come from a cell grid and normals from
    /// nearest neighbours.
    fn process_cloud(
        &mut self,
        cloud: &PointCloud,
        (max_people, seeds): (usize, &[Vec3]),
        (stats, floor_out): (&mut PreprocessStats, &mut Option<Plane>),
        people: &mut Vec<Scan>,
    ) {
        let cfg = &self.cfg;
        stats.input = cloud.points.len();
        stats.pixel_stride = 1;

        let t = Instant::now();
        self.cloud_points.clear();
        self.cloud_colors.clear();
        let mut valid = 0;
        for (i, &p) in cloud.points.iter().enumerate() {
            if !p.is_finite() || p.z <= 0.0 {
                continue;
            }
            valid += 1;
            if p.z >= cfg.min_depth_m && p.z <= cfg.max_depth_m {
                self.cloud_points.push(p);
                if let Some(c) = cloud.colors.as_ref().and_then(|c| c.get(i)) {
                    self.cloud_colors.push(*c);
                }
            }
        }
        let has_colors =
            cloud.colors.is_some() && self.cloud_colors.len() == self.cloud_points.len();
        stats.valid = valid;
        stats.in_range = self.cloud_points.len();
        stats.times.backproject_ms = ms(t);

        let t = Instant::now();
        let n = self.cloud_points.len();
        let step = n.div_ceil(cfg.floor.sample_points.max(1)).max(1);
        self.sample.clear();
        self.sample
            .extend(self.cloud_points.iter().step_by(step).copied());
        let (floor, status) = self.floor.update(&self.sample, step as f32, &cfg.floor);
        stats.floor_status = status;
        *floor_out = floor;
        if let Some(plane) = floor {
            let clearance = cfg.floor.clearance_m;
            let mut k = 0;
            for i in 0..n {
                let p = self.cloud_points[i];
                if plane.signed_distance(p) >= clearance {
                    self.cloud_points[k] = p;
                    if has_colors {
                        self.cloud_colors[k] = self.cloud_colors[i];
                    }
                    k += 1;
                }
            }
            stats.floor_points = n - k;
            self.cloud_points.truncate(k);
            if has_colors {
                self.cloud_colors.truncate(k);
            }
        }
        stats.times.floor_ms = ms(t);
        if let Some(reason) = empty_reason(valid, n, self.cloud_points.len()) {
            stats.empty_reason = Some(reason);
            people.truncate(0);
            return;
        }

        let t = Instant::now();
        let axes = Axes::from_up(floor.map_or(Vec3::from_array(cfg.floor.up_hint), |p| p.normal));
        self.cells.label(&self.cloud_points, &cfg.cluster, &axes);
        let mut clusters = std::mem::take(&mut self.cells.clusters);
        let cells = &self.cells;
        stats.split_clusters = self.splitter.split(
            &mut clusters,
            &cfg.cluster,
            &axes,
            &self.cloud_points,
            seeds,
            |i| cells.cluster_of(i),
        );
        self.cells.clusters = clusters;
        let ranking = rank(
            &self.cells.clusters,
            &cfg.cluster,
            self.previous_person,
            (seeds, &axes),
        );
        stats.clusters = ranking.candidates;
        stats.plausible_clusters = ranking.plausible;
        stats.times.segment_ms = ms(t);
        if ranking.order.is_empty() {
            stats.empty_reason = Some(EmptyReason::NoPerson);
            people.truncate(0);
            return;
        }
        let colors = has_colors.then_some(&self.cloud_colors[..]);
        self.taken.clear();
        self.taken.resize(self.cells.clusters.len(), false);
        let mut found = 0;
        for (&person, &seed) in ranking.order.iter().zip(&ranking.seed_of) {
            if found == max_people {
                break;
            }
            if self.taken[person] {
                continue;
            }
            let t = Instant::now();
            let (attached, union) = pick_person(
                &self.cells.clusters,
                (person, seed, seeds, &axes),
                &cfg.cluster,
                &[],
                &mut self.taken,
                (&mut self.excluded, &mut self.selected),
            );
            let extent = union.extent();
            gather_members(
                self.cloud_points.len(),
                |i| self.cells.cluster_of(i),
                &self.cloud_points,
                &self.splitter,
                &axes,
                &self.selected,
                &mut self.members,
            );
            let (scan, kept_colors) =
                person_slot(people, &mut self.downsamplers, found, (*stats, floor));
            scan.stats.attached_clusters = attached;
            scan.stats.person_points = self.members.len();
            scan.stats.times.segment_ms += ms(t);

            let t = Instant::now();
            // Rough visible area of a person-sized blob: its two largest extents.
            let mut e = extent.to_array();
            e.sort_by(|a, b| b.total_cmp(a));
            let mut out_colors = colors.map(|_| kept_colors.unwrap_or_default());
            let ds = self.downsamplers[found].run(
                &DownsampleInput {
                    points: &self.cloud_points,
                    members: &self.members,
                    colors,
                    area_hint_m2: e[0] * e[1],
                },
                cfg.target_points,
                cfg.target_tolerance,
                DownsampleOutput {
                    points: &mut scan.points,
                    colors: out_colors.as_mut(),
                    source: &mut self.source,
                },
            );
            scan.colors = out_colors;
            scan.pixels.resize(scan.points.len(), u32::MAX);
            scan.stats.voxel_m = ds.voxel_m;
            scan.stats.voxel_passes = ds.passes;
            scan.stats.times.downsample_ms = ms(t);

            if cfg.normals {
                let t = Instant::now();
                self.member_points.clear();
                self.member_points
                    .extend(self.members.iter().map(|&i| self.cloud_points[i as usize]));
                scan.stats.normal_fallbacks = self.knn.compute(
                    &self.member_points,
                    &scan.points,
                    cfg.normal_neighbours,
                    &mut scan.normals,
                );
                scan.stats.times.normals_ms = ms(t);
            }
            found += 1;
        }
        people.truncate(found);
    }
}

/// What [`Preprocessor::process_people_into`] found in the frame as a whole.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameView {
    /// The frame's counts and timings (`empty_reason` set when nobody was found).
    pub stats: PreprocessStats,
    /// This frame's floor plane, as each person's scan has it.
    pub floor: Option<Plane>,
}

/// The organised frame's size, colours and intrinsics.
struct GridInput<'a> {
    width: usize,
    height: usize,
    colors: Option<&'a [[u8; 3]]>,
    intr: &'a Intrinsics,
}

/// Marks in `selected` person cluster `person` (chosen for seed `seed`, if any) and its parts
/// ([`attach`]), leaving out the clusters another person has `taken` and those nearer another
/// seed ([`exclusions`], with `excluded` as scratch), and marks them all taken. Returns the
/// number of attached parts and the person's statistics.
fn pick_person(
    clusters: &[ClusterStats],
    (person, seed, seeds, axes): (usize, Option<usize>, &[Vec3], &Axes),
    cfg: &ClusterConfig,
    boundaries: &[Boundary],
    taken: &mut [bool],
    (excluded, selected): (&mut Vec<bool>, &mut Vec<bool>),
) -> (usize, ClusterStats) {
    exclusions(
        clusters,
        (seeds, axes),
        seed,
        cfg.track_gate_m,
        taken,
        excluded,
    );
    let picked = attach(clusters, person, cfg, boundaries, excluded, selected);
    for (t, &sel) in taken.iter_mut().zip(selected.iter()) {
        *t |= sel;
    }
    picked
}

/// Person slot `k` of `people` and its downsampler (both added when new), cleared for this
/// frame with the frame's `stats` and `floor`, and the colour buffer it kept for reuse.
fn person_slot<'a>(
    people: &'a mut Vec<Scan>,
    downsamplers: &mut Vec<VoxelDownsampler>,
    k: usize,
    (stats, floor): (PreprocessStats, Option<Plane>),
) -> (&'a mut Scan, Option<Vec<[u8; 3]>>) {
    if people.len() == k {
        people.push(Scan::default());
    }
    if downsamplers.len() == k {
        downsamplers.push(VoxelDownsampler::default());
    }
    let scan = &mut people[k];
    let kept_colors = scan.colors.take();
    scan.clear();
    scan.floor = floor;
    scan.stats = stats;
    (scan, kept_colors)
}

/// Indices of the points whose (post-split) cluster is marked in `selected`, into `out`.
fn gather_members(
    n: usize,
    cluster_of: impl Fn(usize) -> Option<usize>,
    points: &[Vec3],
    splitter: &PeopleSplitter,
    axes: &Axes,
    selected: &[bool],
    out: &mut Vec<u32>,
) {
    out.clear();
    let split = splitter.any();
    for (i, &p) in points.iter().enumerate().take(n) {
        let Some(mut c) = cluster_of(i) else { continue };
        if split {
            c = splitter.part_of(c, p, axes);
        }
        if selected.get(c).copied().unwrap_or(false) {
            out.push(i as u32);
        }
    }
}

fn empty_reason(valid: usize, in_range: usize, active: usize) -> Option<EmptyReason> {
    if valid == 0 {
        Some(EmptyReason::NoValidPoints)
    } else if in_range == 0 {
        Some(EmptyReason::NothingInRange)
    } else if active == 0 {
        Some(EmptyReason::OnlyFloor)
    } else {
        None
    }
}

fn check_len(
    frame: &Frame,
    what: &'static str,
    got: usize,
    expected: usize,
) -> Result<(), PreprocessError> {
    if got == expected {
        Ok(())
    } else {
        Err(PreprocessError::BufferSize {
            index: frame.index,
            name: frame.name.clone(),
            what,
            got,
            expected,
        })
    }
}

fn check_camera(
    frame: &Frame,
    cam: &CameraConfig,
    width: u32,
    height: u32,
) -> Result<(), PreprocessError> {
    let i = &cam.intrinsics;
    let why = if !(i.fx.is_finite() && i.fy.is_finite() && i.fx > 0.0 && i.fy > 0.0) {
        Some(format!(
            "focal lengths must be positive, got fx = {}, fy = {}",
            i.fx, i.fy
        ))
    } else if !(i.cx.is_finite() && i.cy.is_finite()) {
        Some(format!(
            "principal point must be finite, got ({}, {})",
            i.cx, i.cy
        ))
    } else if !(cam.depth_scale_per_metre.is_finite() && cam.depth_scale_per_metre > 0.0) {
        Some(format!(
            "depth_scale_per_metre must be positive, got {}",
            cam.depth_scale_per_metre
        ))
    } else if i.width != width || i.height != height {
        Some(format!(
            "intrinsics are for {}×{} images, the depth image is {width}×{height}",
            i.width, i.height
        ))
    } else {
        None
    };
    match why {
        None => Ok(()),
        Some(why) => Err(PreprocessError::Camera {
            index: frame.index,
            name: frame.name.clone(),
            camera: cam.name.clone(),
            why,
        }),
    }
}

/// The colour image as one `[r, g, b]` per pixel, checked against the depth size.
fn rgb_pixels<'a>(
    frame: &Frame,
    rgb: &'a RgbImage,
    width: u32,
    height: u32,
) -> Result<&'a [[u8; 3]], PreprocessError> {
    if rgb.width != width || rgb.height != height {
        return Err(PreprocessError::RgbSizeMismatch {
            index: frame.index,
            name: frame.name.clone(),
            width,
            height,
            rgb_width: rgb.width,
            rgb_height: rgb.height,
        });
    }
    check_len(
        frame,
        "rgb bytes",
        rgb.data.len(),
        width as usize * height as usize * 3,
    )?;
    Ok(bytemuck::cast_slice(&rgb.data))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::DepthImage;

    const W: u32 = 640;
    const H: u32 = 480;

    /// A depth frame (mm) with upright boxes `(u0, u1, v0, v1, depth_mm)` over no background.
    fn frame_with(boxes: &[(u32, u32, u32, u32, u16)], rgb: Option<RgbImage>) -> Frame {
        let mut data = vec![0u16; (W * H) as usize];
        for &(u0, u1, v0, v1, d) in boxes {
            for v in v0..v1 {
                for u in u0..u1 {
                    // A slight bulge so the surface is not a perfect plane.
                    let bulge = (((u - u0) as f32 / (u1 - u0) as f32 - 0.5).powi(2) * 80.0) as u16;
                    data[(v * W + u) as usize] = d + bulge;
                }
            }
        }
        Frame {
            index: 3,
            timestamp: 0.1,
            name: "synthetic.png".into(),
            camera: CameraConfig::kinect_v1_mm(),
            data: FrameData::Rgbd {
                depth: DepthImage {
                    width: W,
                    height: H,
                    data,
                },
                rgb,
            },
        }
    }

    #[test]
    fn preprocessor_can_run_on_its_own_thread() {
        fn assert_send<T: Send + 'static>() {}
        assert_send::<Preprocessor>();
        assert_send::<Scan>();
    }

    #[test]
    fn picks_larger_blob_then_keeps_tracking_it() {
        let mut pre = Preprocessor::new(PreprocessConfig::default());
        // Left "person" 120×300 px at 2 m (0.46 × 1.14 m), right one 80×200 px at 2.5 m.
        let scan = pre
            .process(&frame_with(
                &[(100, 220, 100, 400, 2000), (450, 530, 150, 350, 2500)],
                None,
            ))
            .unwrap();
        assert_eq!(scan.stats.plausible_clusters, 2);
        let c = scan.centroid().unwrap();
        assert!(c.x < 0.0, "larger (left) blob chosen, centroid {c}");
        let n = scan.len() as f32;
        assert!((n / 3000.0 - 1.0).abs() <= 0.1, "{n} points");
        // Next frame the right blob grows larger than the left; the track stays left.
        let scan = pre
            .process(&frame_with(
                &[(105, 225, 100, 400, 2000), (400, 600, 60, 440, 2400)],
                None,
            ))
            .unwrap();
        assert!(scan.centroid().unwrap().x < 0.0, "tracked blob kept");
        // A fresh preprocessor takes the larger one.
        let mut fresh = Preprocessor::new(PreprocessConfig::default());
        let scan = fresh
            .process(&frame_with(
                &[(105, 225, 100, 400, 2000), (400, 600, 60, 440, 2400)],
                None,
            ))
            .unwrap();
        assert!(scan.centroid().unwrap().x > 0.0);
    }

    #[test]
    fn colours_come_from_the_rgb_image() {
        let mut rgb = vec![0u8; (W * H * 3) as usize];
        for px in rgb.chunks_exact_mut(3) {
            px.copy_from_slice(&[10, 200, 30]);
        }
        let frame = frame_with(
            &[(100, 220, 100, 400, 2000)],
            Some(RgbImage {
                width: W,
                height: H,
                data: rgb,
            }),
        );
        let scan = Preprocessor::new(PreprocessConfig::default())
            .process(&frame)
            .unwrap();
        let colors = scan.colors.as_ref().expect("colours");
        assert_eq!(colors.len(), scan.len());
        assert!(colors.iter().all(|c| *c == [10, 200, 30]));
        assert_eq!(scan.normals.len(), scan.len());
        for ((&p, &n), &px) in scan.points.iter().zip(&scan.normals).zip(&scan.pixels) {
            assert!(n.dot(p) < 0.0);
            let (u, v) = (px % W, px / W);
            assert!((100..220).contains(&u) && (100..400).contains(&v));
        }
    }

    #[test]
    fn empty_and_out_of_range_frames_are_empty_scans() {
        let mut pre = Preprocessor::new(PreprocessConfig::default());
        let scan = pre.process(&frame_with(&[], None)).unwrap();
        assert!(scan.is_empty());
        assert_eq!(scan.stats.empty_reason, Some(EmptyReason::NoValidPoints));
        let scan = pre
            .process(&frame_with(&[(100, 220, 100, 400, 6000)], None))
            .unwrap();
        assert_eq!(scan.stats.empty_reason, Some(EmptyReason::NothingInRange));
        // Too small to be a person.
        let scan = pre
            .process(&frame_with(&[(100, 110, 100, 110, 2000)], None))
            .unwrap();
        assert_eq!(scan.stats.empty_reason, Some(EmptyReason::NoPerson));
    }

    #[test]
    fn inconsistent_input_is_an_error() {
        let mut pre = Preprocessor::new(PreprocessConfig::default());
        let small_rgb = RgbImage {
            width: 320,
            height: 240,
            data: vec![0; 320 * 240 * 3],
        };
        let err = pre
            .process(&frame_with(&[(100, 220, 100, 400, 2000)], Some(small_rgb)))
            .unwrap_err();
        assert!(
            matches!(err, PreprocessError::RgbSizeMismatch { .. }),
            "{err}"
        );
        assert!(err.to_string().contains("synthetic.png"), "{err}");

        let mut frame = frame_with(&[], None);
        if let FrameData::Rgbd { depth, .. } = &mut frame.data {
            depth.data.truncate(1000);
        }
        assert!(matches!(
            pre.process(&frame).unwrap_err(),
            PreprocessError::BufferSize { what: "depth", .. }
        ));

        let mut frame = frame_with(&[], None);
        frame.camera.intrinsics.width = 512;
        assert!(matches!(
            pre.process(&frame).unwrap_err(),
            PreprocessError::Camera { .. }
        ));

        let cloud = Frame {
            data: FrameData::Cloud(PointCloud {
                points: vec![Vec3::Z; 4],
                colors: Some(vec![[0; 3]; 3]),
                organised: None,
            }),
            ..frame_with(&[], None)
        };
        assert!(matches!(
            pre.process(&cloud).unwrap_err(),
            PreprocessError::BufferSize {
                what: "cloud colours",
                ..
            }
        ));
    }

    #[test]
    fn unorganised_cloud_segments_and_gets_normals() {
        // Two vertical sheets: a person-sized one at 2 m and a smaller one 1 m to the right.
        let mut points = Vec::new();
        for i in 0..120 {
            for j in 0..300 {
                let x = -0.3 + i as f32 * 0.005;
                points.push(Vec3::new(x, -0.8 + j as f32 * 0.005, 2.0 + x * x));
            }
        }
        for i in 0..40 {
            for j in 0..100 {
                points.push(Vec3::new(1.0 + i as f32 * 0.005, j as f32 * 0.005, 2.2));
            }
        }
        points.push(Vec3::NAN);
        let frame = Frame {
            data: FrameData::Cloud(PointCloud {
                points,
                colors: None,
                organised: None,
            }),
            ..frame_with(&[], None)
        };
        let scan = Preprocessor::new(PreprocessConfig::default())
            .process(&frame)
            .unwrap();
        assert_eq!(scan.stats.valid, 120 * 300 + 40 * 100);
        assert_eq!(scan.stats.person_points, 120 * 300);
        assert!(
            (scan.len() as f32 / 3000.0 - 1.0).abs() <= 0.1,
            "{}",
            scan.len()
        );
        assert!(scan.pixels.iter().all(|&p| p == u32::MAX));
        assert!(scan.colors.is_none());
        for (&p, &n) in scan.points.iter().zip(&scan.normals) {
            assert!(p.x < 0.35);
            // Surface z = 2 + x²: normal ∝ (2x, 0, −1) toward the camera.
            let expected = Vec3::new(2.0 * p.x, 0.0, -1.0).normalize();
            assert!(n.dot(expected) > 0.97, "{n} vs {expected} at {p}");
        }
    }
}
