//! On-disk cache of precomputed bases, keyed by (template, nodes, r), so that start-up loads
//! a basis instead of building it (docs/design.md §3).
//!
//! Location: `$DEFORMSTREAM_CACHE_DIR`, else `$XDG_CACHE_HOME/deformstream`, else
//! `$HOME/.cache/deformstream`. One file per key, `basis-<key>.bin`, little-endian binary
//! with a trailing FNV-1a checksum. A file that is truncated, corrupt, from another format
//! version or for other inputs is ignored with a warning and rebuilt; the cache never fails
//! a run (a read-only cache directory only costs the rebuild).

use super::basis::Basis;
use super::csr::Csr;
use super::error::DeformError;
use crate::geom::TriMesh;
use glam::Vec3;
use std::io::Write;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"DSBASIS\0";
/// Bump when the layout or the math of the precomputation changes.
const VERSION: u32 = 1;

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// 64-bit FNV-1a, continued from `h`.
fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(FNV_PRIME);
    }
    h
}

fn hash_vec3s(h: u64, v: &[Vec3]) -> u64 {
    v.iter().fold(h, |h, p| {
        fnv1a(
            h,
            &[p.x.to_le_bytes(), p.y.to_le_bytes(), p.z.to_le_bytes()].concat(),
        )
    })
}

/// A stable 64-bit hash of a template mesh (vertex coordinates bit for bit, then triangles).
/// Node files record it so nodes are never applied to a template they were not made for.
pub fn template_hash(mesh: &TriMesh) -> u64 {
    let mut h = fnv1a(FNV_OFFSET, &(mesh.vertices.len() as u64).to_le_bytes());
    h = hash_vec3s(h, &mesh.vertices);
    h = fnv1a(h, &(mesh.triangles.len() as u64).to_le_bytes());
    for t in &mesh.triangles {
        for i in t {
            h = fnv1a(h, &i.to_le_bytes());
        }
    }
    h
}

/// The cache key of a basis: template vertices, nodes, radius, condition limit and the
/// format version.
pub fn basis_key(rest: &[Vec3], nodes: &[Vec3], radius: f32, max_condition: f64) -> u64 {
    let mut h = fnv1a(FNV_OFFSET, &VERSION.to_le_bytes());
    h = fnv1a(h, &(rest.len() as u64).to_le_bytes());
    h = hash_vec3s(h, rest);
    h = fnv1a(h, &(nodes.len() as u64).to_le_bytes());
    h = hash_vec3s(h, nodes);
    h = fnv1a(h, &radius.to_le_bytes());
    fnv1a(h, &max_condition.to_le_bytes())
}

/// A directory of cached bases.
#[derive(Clone, Debug)]
pub struct BasisCache {
    dir: PathBuf,
}

impl BasisCache {
    /// A cache in `dir` (created on first store).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The default location from the environment (see the module docs); `None` when neither
    /// `DEFORMSTREAM_CACHE_DIR`, `XDG_CACHE_HOME` nor `HOME` is set.
    pub fn from_env() -> Option<Self> {
        let var = |k: &str| {
            std::env::var_os(k)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        };
        var("DEFORMSTREAM_CACHE_DIR")
            .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("deformstream")))
            .or_else(|| var("HOME").map(|d| d.join(".cache").join("deformstream")))
            .map(Self::new)
    }

    /// The cache directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The file that holds the basis with this key.
    pub fn path_for(&self, key: u64) -> PathBuf {
        self.dir.join(format!("basis-{key:016x}.bin"))
    }

    /// Loads the cached basis for these inputs; `Ok(None)` when there is none, `Err` (to be
    /// logged, then rebuilt) when the file exists but is unusable.
    pub fn load(
        &self,
        rest: &[Vec3],
        nodes: &[Vec3],
        radius: f32,
        max_condition: f64,
    ) -> Result<Option<Basis>, DeformError> {
        let key = basis_key(rest, nodes, radius, max_condition);
        let path = self.path_for(key);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(DeformError::Io { path, source }),
        };
        let bad = |message: String| DeformError::BadFile {
            path: path.clone(),
            message,
        };
        let basis = decode(&bytes, key).map_err(bad)?;
        if basis.rest != rest || basis.nodes != nodes || basis.radius != radius {
            return Err(DeformError::BadFile {
                path,
                message: "cached basis is for other inputs (hash collision?)".into(),
            });
        }
        Ok(Some(basis))
    }

    /// Writes a basis (atomically: temporary file, then rename).
    pub fn store(&self, basis: &Basis, max_condition: f64) -> Result<PathBuf, DeformError> {
        let key = basis_key(&basis.rest, &basis.nodes, basis.radius, max_condition);
        let path = self.path_for(key);
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| DeformError::Io { path, source }
        };
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        let tmp = self
            .dir
            .join(format!("basis-{key:016x}.{}.tmp", std::process::id()));
        let bytes = encode(basis, key);
        let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
        f.write_all(&bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        Ok(path)
    }
}

/// Builds the basis, or loads it from `cache` when a valid entry exists. A corrupt entry is
/// reported with a warning and replaced; a failing store is a warning too.
pub fn load_or_build(
    rest: &[Vec3],
    nodes: &[Vec3],
    radius: f32,
    max_condition: f64,
    cache: Option<&BasisCache>,
) -> Result<Basis, DeformError> {
    if let Some(c) = cache {
        match c.load(rest, nodes, radius, max_condition) {
            Ok(Some(b)) => {
                tracing::debug!(dir = %c.dir().display(), "basis loaded from cache");
                return Ok(b);
            }
            Ok(None) => {}
            Err(e) => tracing::warn!("ignoring basis cache entry: {e}; recomputing"),
        }
    }
    let basis = Basis::build(rest, nodes, radius, max_condition)?;
    if let Some(c) = cache {
        if let Err(e) = c.store(&basis, max_condition) {
            tracing::warn!("could not write basis cache: {e}");
        }
    }
    Ok(basis)
}

// ---- binary layout ----

struct Writer(Vec<u8>);

impl Writer {
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32s(&mut self, v: impl IntoIterator<Item = f32>) {
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn vec3s(&mut self, v: &[Vec3]) {
        self.u64(v.len() as u64);
        self.f32s(v.iter().flat_map(|p| p.to_array()));
    }
    fn csr_f32(&mut self, m: &Csr<f32>) {
        self.csr_head(m);
        self.f32s(m.values.iter().copied());
    }
    fn csr_vec3(&mut self, m: &Csr<Vec3>) {
        self.csr_head(m);
        self.f32s(m.values.iter().flat_map(|p| p.to_array()));
    }
    fn csr_head<T>(&mut self, m: &Csr<T>) {
        self.u64(m.n_rows as u64);
        self.u64(m.n_cols as u64);
        self.u64(m.col_idx.len() as u64);
        for &v in &m.row_ptr {
            self.u32(v);
        }
        for &v in &m.col_idx {
            self.u32(v);
        }
    }
}

fn encode(b: &Basis, key: u64) -> Vec<u8> {
    let mut w = Writer(Vec::with_capacity(16 + b.phi.nnz() * 40));
    w.0.extend_from_slice(MAGIC);
    w.u32(VERSION);
    w.u64(key);
    w.f32s([b.radius]);
    w.vec3s(&b.rest);
    w.vec3s(&b.nodes);
    w.csr_f32(&b.phi);
    w.csr_vec3(&b.grad_phi_vertices);
    w.csr_f32(&b.phi_nodes);
    w.csr_vec3(&b.grad_phi_nodes);
    w.u64(b.vertex_condition.len() as u64);
    w.f32s(b.vertex_condition.iter().copied());
    w.u64(b.node_condition.len() as u64);
    w.f32s(b.node_condition.iter().copied());
    let sum = fnv1a(FNV_OFFSET, &w.0);
    w.u64(sum);
    w.0
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(e) => {
                let s = &self.buf[self.pos..e];
                self.pos = e;
                Ok(s)
            }
            None => Err(format!("truncated at byte {}", self.pos)),
        }
    }
    fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, String> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    fn len(&mut self, elem_bytes: usize) -> Result<usize, String> {
        let n = self.u64()?;
        let n = usize::try_from(n).map_err(|_| "length overflows".to_string())?;
        if n.checked_mul(elem_bytes).is_none_or(|b| b > self.buf.len()) {
            return Err(format!("implausible length {n} at byte {}", self.pos));
        }
        Ok(n)
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, String> {
        let b = self.take(n * 4)?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    fn u32s(&mut self, n: usize) -> Result<Vec<u32>, String> {
        let b = self.take(n * 4)?;
        Ok(b.chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    fn vec3s(&mut self) -> Result<Vec<Vec3>, String> {
        let n = self.len(12)?;
        Ok(self
            .f32s(n * 3)?
            .chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect())
    }
    fn csr_head(&mut self) -> Result<(usize, usize, Vec<u32>, Vec<u32>), String> {
        let rows = self.len(4)?;
        let cols = self.u64()? as usize;
        let nnz = self.len(4)?;
        let row_ptr = self.u32s(rows + 1)?;
        let col_idx = self.u32s(nnz)?;
        Ok((rows, cols, row_ptr, col_idx))
    }
    fn csr_f32(&mut self) -> Result<Csr<f32>, String> {
        let (n_rows, n_cols, row_ptr, col_idx) = self.csr_head()?;
        let values = self.f32s(col_idx.len())?;
        let m = Csr {
            n_rows,
            n_cols,
            row_ptr,
            col_idx,
            values,
        };
        m.validate()?;
        Ok(m)
    }
    fn csr_vec3(&mut self) -> Result<Csr<Vec3>, String> {
        let (n_rows, n_cols, row_ptr, col_idx) = self.csr_head()?;
        let values = self
            .f32s(col_idx.len() * 3)?
            .chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect();
        let m = Csr {
            n_rows,
            n_cols,
            row_ptr,
            col_idx,
            values,
        };
        m.validate()?;
        Ok(m)
    }
}

fn decode(bytes: &[u8], key: u64) -> Result<Basis, String> {
    if bytes.len() < MAGIC.len() + 12 + 8 {
        return Err("file too short".into());
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    let mut t = [0u8; 8];
    t.copy_from_slice(tail);
    if fnv1a(FNV_OFFSET, body) != u64::from_le_bytes(t) {
        return Err("checksum mismatch (corrupt or partly written)".into());
    }
    let mut r = Reader { buf: body, pos: 0 };
    if r.take(MAGIC.len())? != MAGIC {
        return Err("not a deformstream basis cache file".into());
    }
    let version = r.u32()?;
    if version != VERSION {
        return Err(format!("format version {version}, expected {VERSION}"));
    }
    if r.u64()? != key {
        return Err("key mismatch".into());
    }
    let radius = r.f32s(1)?[0];
    let rest = r.vec3s()?;
    let nodes = r.vec3s()?;
    let phi = r.csr_f32()?;
    let grad_phi_vertices = r.csr_vec3()?;
    let phi_nodes = r.csr_f32()?;
    let grad_phi_nodes = r.csr_vec3()?;
    let n = r.len(4)?;
    let vertex_condition = r.f32s(n)?;
    let n = r.len(4)?;
    let node_condition = r.f32s(n)?;
    let (nv, k) = (rest.len(), nodes.len());
    let shapes_ok = phi.n_rows == nv
        && phi.n_cols == k
        && grad_phi_vertices.n_rows == nv
        && grad_phi_vertices.col_idx == phi.col_idx
        && phi_nodes.n_rows == k
        && phi_nodes.n_cols == k
        && grad_phi_nodes.n_rows == k
        && grad_phi_nodes.n_cols == k
        && vertex_condition.len() == nv
        && node_condition.len() == k;
    if !shapes_ok {
        return Err("matrix shapes disagree with the vertex and node counts".into());
    }
    let phi_transpose = phi.transpose();
    Ok(Basis {
        nodes,
        radius,
        rest,
        phi,
        phi_transpose,
        grad_phi_vertices,
        phi_nodes,
        grad_phi_nodes,
        vertex_condition,
        node_condition,
    })
}
