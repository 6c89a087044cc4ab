//! Organised input (a depth image, or a cloud laid out as an image) turned into a per-pixel
//! point buffer restricted to the working volume, with the floor removed.
//!
//! Back-projection follows docs/design.md §2: `x = (u − cx)·z/fx`, `y = (v − cy)·z/fy`. The factors
//! `(u − cx)/fx` and `(v − cy)/fy` are tabulated once per camera, so a pixel costs a
//! conversion and three multiplications.

use super::plane::Plane;
use crate::camera::Intrinsics;
use glam::Vec3;
use rayon::prelude::*;

/// Rows handed to one rayon task: enough work to amortise the scheduling.
const ROWS_PER_TASK: usize = 16;
/// Grids smaller than this are filled on the calling thread.
const PARALLEL_MIN_CELLS: usize = 60_000;

/// Where the per-pixel points of an organised frame come from.
pub trait PixelSource: Sync {
    /// The measured point of pixel `i` = (`u`, `v`), camera frame, or `None` when the
    /// pixel has no measurement.
    fn point(&self, i: usize, u: usize, v: usize) -> Option<Vec3>;
}

/// Back-projects a raw depth image.
pub struct DepthSource<'a> {
    /// Raw depth samples, row-major.
    pub depth: &'a [u16],
    /// Metres per raw unit.
    pub metres_per_unit: f32,
    /// `(u − cx)/fx` per column.
    pub ray_x: &'a [f32],
    /// `(v − cy)/fy` per row.
    pub ray_y: &'a [f32],
}

impl PixelSource for DepthSource<'_> {
    #[inline]
    fn point(&self, i: usize, u: usize, v: usize) -> Option<Vec3> {
        let raw = self.depth[i];
        if raw == 0 {
            return None;
        }
        let z = raw as f32 * self.metres_per_unit;
        Some(Vec3::new(self.ray_x[u] * z, self.ray_y[v] * z, z))
    }
}

/// Reads an organised point cloud (invalid points are NaN or at z ≤ 0).
pub struct CloudSource<'a> {
    /// One point per pixel, row-major.
    pub points: &'a [Vec3],
}

impl PixelSource for CloudSource<'_> {
    #[inline]
    fn point(&self, i: usize, _u: usize, _v: usize) -> Option<Vec3> {
        let p = self.points[i];
        (p.is_finite() && p.z > 0.0).then_some(p)
    }
}

/// Fills `ray_x`/`ray_y` for a camera (kept by the caller and rebuilt only when the
/// intrinsics change).
pub fn ray_tables(intr: &Intrinsics, ray_x: &mut Vec<f32>, ray_y: &mut Vec<f32>) {
    ray_x.clear();
    ray_x.extend((0..intr.width).map(|u| (u as f32 - intr.cx) / intr.fx));
    ray_y.clear();
    ray_y.extend((0..intr.height).map(|v| (v as f32 - intr.cy) / intr.fy));
}

/// Collects the in-range points of every `stride`-th pixel in both directions (the floor
/// RANSAC sample). Returns how many input pixels one sample point stands for.
pub fn sample_grid<S: PixelSource>(
    src: &S,
    width: usize,
    height: usize,
    stride: usize,
    range: (f32, f32),
    out: &mut Vec<Vec3>,
) -> f32 {
    out.clear();
    let stride = stride.max(1);
    let start = stride / 2;
    for v in (start..height).step_by(stride) {
        for u in (start..width).step_by(stride) {
            if let Some(p) = src.point(v * width + u, u, v) {
                if p.z >= range.0 && p.z <= range.1 {
                    out.push(p);
                }
            }
        }
    }
    (stride * stride) as f32
}

/// Pixel counts of one pass over an organised frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GridCounts {
    /// Pixels with a measurement.
    pub valid: usize,
    /// Of those, inside the depth range.
    pub in_range: usize,
    /// Of those, on or below the floor (removed).
    pub floor: usize,
}

impl GridCounts {
    fn add(self, o: GridCounts) -> GridCounts {
        GridCounts {
            valid: self.valid + o.valid,
            in_range: self.in_range + o.in_range,
            floor: self.floor + o.floor,
        }
    }

    /// Pixels that survive range and floor removal.
    pub fn active(&self) -> usize {
        self.in_range - self.floor
    }
}

/// The processing grid: every `stride`-th pixel of a `width × height` frame in both
/// directions. A 640×480 frame of a person at 1–2 m has 10–30× more pixels than the few
/// thousand points the scan keeps, so stride 2 loses nothing downstream and makes every
/// per-pixel pass four times cheaper.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridSpec {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Sampling step, pixels (≥ 1).
    pub stride: usize,
}

impl GridSpec {
    /// Grid columns.
    pub fn cols(&self) -> usize {
        self.width.div_ceil(self.stride.max(1))
    }

    /// Grid rows.
    pub fn rows(&self) -> usize {
        self.height.div_ceil(self.stride.max(1))
    }

    /// Frame pixel index (`v·width + u`) of grid cell `cell`.
    #[inline]
    pub fn pixel(&self, cell: usize) -> usize {
        let cols = self.cols().max(1);
        (cell / cols) * self.stride * self.width + (cell % cols) * self.stride
    }
}

/// Writes every grid cell's point into `points` and its depth into `z` (and, with
/// `colors`, the pixel's colour into `grid_colors`); cells without a measurement, outside
/// the depth range, or within `clearance` of the floor (or below it) get the zero point and
/// z = 0, which marks them inactive for the later steps. Counts are in grid cells.
#[allow(clippy::too_many_arguments)]
pub fn fill_grid<S: PixelSource>(
    src: &S,
    grid: &GridSpec,
    range: (f32, f32),
    floor: Option<(Plane, f32)>,
    colors: Option<&[[u8; 3]]>,
    points: &mut Vec<Vec3>,
    z: &mut Vec<f32>,
    grid_colors: &mut Vec<[u8; 3]>,
) -> GridCounts {
    let (cols, rows, s, width) = (grid.cols(), grid.rows(), grid.stride.max(1), grid.width);
    let n = cols * rows;
    points.resize(n, Vec3::ZERO);
    z.resize(n, 0.0);
    if colors.is_some() {
        grid_colors.resize(n, [0; 3]);
    }
    if n == 0 {
        return GridCounts::default();
    }
    let row_pass = |gv: usize, prow: &mut [Vec3], zrow: &mut [f32]| {
        let mut c = GridCounts::default();
        let v = gv * s;
        let base = v * width;
        for (gu, (pc, zc)) in prow.iter_mut().zip(zrow.iter_mut()).enumerate() {
            let u = gu * s;
            let mut keep = Vec3::ZERO;
            if let Some(p) = src.point(base + u, u, v) {
                c.valid += 1;
                if p.z >= range.0 && p.z <= range.1 {
                    c.in_range += 1;
                    match floor {
                        Some((plane, clearance)) if plane.signed_distance(p) < clearance => {
                            c.floor += 1
                        }
                        _ => keep = p,
                    }
                }
            }
            *pc = keep;
            *zc = keep.z;
        }
        c
    };
    let counts = if n >= PARALLEL_MIN_CELLS && rayon::current_num_threads() > 1 {
        points
            .par_chunks_mut(cols)
            .zip(z.par_chunks_mut(cols))
            .enumerate()
            .with_min_len(ROWS_PER_TASK)
            .map(|(gv, (prow, zrow))| row_pass(gv, prow, zrow))
            .reduce(GridCounts::default, GridCounts::add)
    } else {
        // Handing a sub-millisecond pass to a pool thread costs a wake-up that, on a busy
        // machine, can take longer than the pass itself.
        points
            .chunks_mut(cols)
            .zip(z.chunks_mut(cols))
            .enumerate()
            .map(|(gv, (prow, zrow))| row_pass(gv, prow, zrow))
            .fold(GridCounts::default(), GridCounts::add)
    };
    if let Some(src_colors) = colors {
        for (cell, out) in grid_colors.iter_mut().enumerate() {
            *out = src_colors.get(grid.pixel(cell)).copied().unwrap_or([0; 3]);
        }
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backprojection_matches_camera_model() {
        let intr = Intrinsics::KINECT_V1;
        let (mut rx, mut ry) = (Vec::new(), Vec::new());
        ray_tables(&intr, &mut rx, &mut ry);
        let (w, h) = (640usize, 480usize);
        let mut depth = vec![0u16; w * h];
        depth[100 * w + 50] = 1500; // 1.5 m
        depth[200 * w + 300] = 9000; // out of range
        depth[479 * w + 639] = 1000;
        let src = DepthSource {
            depth: &depth,
            metres_per_unit: 1e-3,
            ray_x: &rx,
            ray_y: &ry,
        };
        let (mut pts, mut z) = (Vec::new(), Vec::new());
        let floor = Some((
            Plane {
                normal: Vec3::NEG_Y,
                d: 0.47,
            },
            0.03,
        ));
        let grid = GridSpec {
            width: w,
            height: h,
            stride: 1,
        };
        let c = fill_grid(
            &src,
            &grid,
            (0.4, 4.5),
            floor,
            None,
            &mut pts,
            &mut z,
            &mut Vec::new(),
        );
        assert_eq!(
            c,
            GridCounts {
                valid: 3,
                in_range: 2,
                floor: 1
            }
        );
        let expected = intr.backproject(50.0, 100.0, 1.5);
        assert!((pts[100 * w + 50] - expected).length() < 1e-6);
        assert!((z[100 * w + 50] - 1.5).abs() < 1e-6);
        // y = (479 − 239.5)/525 m ≈ 0.456 m below the optical centre, within 3 cm of the
        // floor 0.47 m down: removed.
        assert_eq!(z[479 * w + 639], 0.0);
        assert_eq!(z[200 * w + 300], 0.0);

        // Stride 2: a 320×240 grid of every other pixel.
        let grid = GridSpec {
            width: w,
            height: h,
            stride: 2,
        };
        let c = fill_grid(
            &src,
            &grid,
            (0.4, 4.5),
            None,
            None,
            &mut pts,
            &mut z,
            &mut Vec::new(),
        );
        assert_eq!((grid.cols(), grid.rows(), pts.len()), (320, 240, 320 * 240));
        assert_eq!(
            c.valid, 2,
            "(50, 100) and (300, 200) are on the grid, (639, 479) is not"
        );
        assert_eq!(grid.pixel(50 * 320 + 25), 100 * w + 50);
        assert!((pts[50 * 320 + 25] - expected).length() < 1e-6);
    }
}
