//! What a point-cloud reader found besides the points.

/// Counts a cloud reader reports alongside the [`crate::frame::PointCloud`] it returns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CloudReport {
    /// Points the file declared.
    pub declared_points: usize,
    /// Points with a NaN or infinite coordinate.
    pub non_finite: usize,
    /// Of those, how many were dropped (unorganised clouds drop them; organised clouds keep
    /// them as NaN so indices stay pixel indices).
    pub dropped: usize,
}

impl CloudReport {
    /// One-line summary for logs and `deformstream info`.
    pub fn summary(&self) -> String {
        if self.non_finite == 0 {
            format!("{} points, all finite", self.declared_points)
        } else if self.dropped > 0 {
            format!(
                "{} points, {} with NaN/Inf coordinates dropped",
                self.declared_points, self.dropped
            )
        } else {
            format!(
                "{} points, {} NaN/Inf (kept as NaN: organised cloud)",
                self.declared_points, self.non_finite
            )
        }
    }
}
