//! Compressed sparse row matrices: Φ (N×K) and ∇Φ (same pattern, one 3-vector per entry).

/// A sparse matrix in CSR layout. Row `i` holds the entries
/// `col_idx[row_ptr[i]..row_ptr[i + 1]]` with values `values[row_ptr[i]..row_ptr[i + 1]]`,
/// columns strictly increasing within a row.
#[derive(Clone, Debug, PartialEq)]
pub struct Csr<T> {
    /// Number of rows.
    pub n_rows: usize,
    /// Number of columns.
    pub n_cols: usize,
    /// Row start offsets, `n_rows + 1` entries, the last is `nnz`.
    pub row_ptr: Vec<u32>,
    /// Column of each stored entry.
    pub col_idx: Vec<u32>,
    /// Value of each stored entry.
    pub values: Vec<T>,
}

impl<T: Copy> Csr<T> {
    /// An empty matrix with `n_cols` columns, rows appended with [`Csr::push_row`].
    pub fn with_capacity(n_cols: usize, rows: usize, nnz: usize) -> Self {
        let mut row_ptr = Vec::with_capacity(rows + 1);
        row_ptr.push(0);
        Self {
            n_rows: 0,
            n_cols,
            row_ptr,
            col_idx: Vec::with_capacity(nnz),
            values: Vec::with_capacity(nnz),
        }
    }

    /// Appends one row given as (column, value) pairs sorted by column.
    pub fn push_row(&mut self, cols: &[u32], vals: &[T]) {
        self.col_idx.extend_from_slice(cols);
        self.values.extend_from_slice(vals);
        self.row_ptr.push(self.col_idx.len() as u32);
        self.n_rows += 1;
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.col_idx.len()
    }

    /// Columns and values of row `i` (empty for `i` out of range).
    #[inline]
    pub fn row(&self, i: usize) -> (&[u32], &[T]) {
        match (self.row_ptr.get(i), self.row_ptr.get(i + 1)) {
            (Some(&a), Some(&b)) => {
                let (a, b) = (a as usize, b as usize);
                (&self.col_idx[a..b], &self.values[a..b])
            }
            _ => (&[], &[]),
        }
    }

    /// Number of entries in row `i`.
    pub fn row_len(&self, i: usize) -> usize {
        self.row(i).0.len()
    }

    /// The transpose (`n_cols × n_rows`), rows again sorted by column.
    pub fn transpose(&self) -> Self {
        let mut counts = vec![0u32; self.n_cols + 1];
        for &c in &self.col_idx {
            counts[c as usize + 1] += 1;
        }
        for i in 0..self.n_cols {
            counts[i + 1] += counts[i];
        }
        let row_ptr = counts.clone();
        let mut next = counts;
        let nnz = self.nnz();
        let mut col_idx = vec![0u32; nnz];
        let mut values: Vec<T> = Vec::with_capacity(nnz);
        // Fill positions in row order of the source, so every transposed row comes out sorted.
        let mut slots = vec![0usize; nnz];
        for i in 0..self.n_rows {
            let (cols, _) = self.row(i);
            let start = self.row_ptr[i] as usize;
            for (k, &c) in cols.iter().enumerate() {
                let dst = next[c as usize] as usize;
                next[c as usize] += 1;
                col_idx[dst] = i as u32;
                slots[dst] = start + k;
            }
        }
        values.extend(slots.iter().map(|&s| self.values[s]));
        Self {
            n_rows: self.n_cols,
            n_cols: self.n_rows,
            row_ptr,
            col_idx,
            values,
        }
    }

    /// Checks the structural invariants (for matrices read from disk): offsets monotone and in
    /// range, columns in range and increasing within each row.
    pub fn validate(&self) -> Result<(), String> {
        if self.row_ptr.len() != self.n_rows + 1 {
            return Err(format!(
                "row_ptr has {} entries, expected {}",
                self.row_ptr.len(),
                self.n_rows + 1
            ));
        }
        if self.row_ptr.first() != Some(&0) {
            return Err("row_ptr does not start at 0".into());
        }
        if self.col_idx.len() != self.values.len()
            || self.row_ptr.last().map(|&l| l as usize) != Some(self.col_idx.len())
        {
            return Err("row_ptr, col_idx and values disagree on the entry count".into());
        }
        for i in 0..self.n_rows {
            let (a, b) = (self.row_ptr[i], self.row_ptr[i + 1]);
            if a > b {
                return Err(format!("row_ptr decreases at row {i}"));
            }
            let cols = &self.col_idx[a as usize..b as usize];
            if cols.iter().any(|&c| c as usize >= self.n_cols) {
                return Err(format!("row {i} has a column ≥ {}", self.n_cols));
            }
            if cols.windows(2).any(|w| w[0] >= w[1]) {
                return Err(format!("row {i} has unsorted or repeated columns"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_round_trips_and_keeps_rows_sorted() {
        let mut m = Csr::with_capacity(4, 3, 6);
        m.push_row(&[0, 2], &[1.0f32, 2.0]);
        m.push_row(&[], &[]);
        m.push_row(&[1, 2, 3], &[3.0, 4.0, 5.0]);
        let t = m.transpose();
        assert_eq!(t.n_rows, 4);
        assert_eq!(t.row(2), (&[0u32, 2][..], &[2.0f32, 4.0][..]));
        t.validate().unwrap();
        assert_eq!(t.transpose(), m);
        assert_eq!(m.row(7).0.len(), 0);
    }

    #[test]
    fn validate_rejects_broken_structure() {
        let mut m = Csr::with_capacity(2, 1, 2);
        m.push_row(&[1, 0], &[1.0f32, 2.0]);
        assert!(m.validate().is_err());
        let mut m = Csr::with_capacity(2, 1, 1);
        m.push_row(&[5], &[1.0f32]);
        assert!(m.validate().is_err());
    }
}
