//! `Embedding` to bytes and back, for the store. Owns the layout; never
//! touches storage itself.
//!
//! Version 1, all integers and floats little-endian, floats as IEEE-754
//! binary64, counts as u32 unless noted:
//!
//! ```text
//! magic      8 bytes  "MDBEMBED"
//! version    u16      1
//! method     u8       0 Laplacian, 1 Pca, 2 Mds
//! metric     u8       0 SqEuclidean, 1 WrappedDegrees
//! dims, n_dims, m     u32 x 3
//! landmark indices    u64 x m
//! landmark points     f64 x (m * n_dims), row-major
//! landmark coords     f64 x (m * dims), row-major
//! extension           Laplacian: c f64, k u32
//!                     Pca: mean f64 x n_dims, axes f64 x (dims * n_dims)
//!                     Mds: pinv f64 x (dims * m), mean_sq f64 x m
//! stats               landmarks u32, components u32, bridges u32,
//!                     graph_edges u64, floored_edges u64,
//!                     has_c u8, c f64, n_eig u32, eigenvalues f64 x n_eig,
//!                     residuals f64 x n_eig, orthogonality f64,
//!                     matvecs u64, restarts u64
//! ```
//!
//! Nothing else follows. Decoding checks every count against the bytes left
//! before allocating, and every float that feeds the model for finiteness.

use super::knn::LandmarkIndex;
use super::mds::Mds;
use super::params::{Method, Metric};
use super::pca::Pca;
use super::{EmbedError, EmbedStats, Embedding, Extension};
use crate::core::matrix::Rows;

const MAGIC: &[u8; 8] = b"MDBEMBED";
pub(super) const VERSION: u16 = 1;

struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u16(&mut self, v: u16) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// Counts are bounded far below u32::MAX by the checked parameters.
    fn u32(&mut self, v: usize) {
        self.0
            .extend_from_slice(&u32::try_from(v).unwrap_or(u32::MAX).to_le_bytes());
    }
    fn u64(&mut self, v: usize) {
        self.0
            .extend_from_slice(&u64::try_from(v).unwrap_or(u64::MAX).to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        v.iter().for_each(|&x| self.f64(x));
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

fn corrupt(msg: impl Into<String>) -> EmbedError {
    EmbedError::Corrupt(msg.into())
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], EmbedError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| corrupt("truncated"))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], EmbedError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, EmbedError> {
        Ok(self.array::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, EmbedError> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    fn u32(&mut self) -> Result<usize, EmbedError> {
        usize::try_from(u32::from_le_bytes(self.array()?)).map_err(|_| corrupt("count too large"))
    }
    fn u64(&mut self) -> Result<usize, EmbedError> {
        usize::try_from(u64::from_le_bytes(self.array()?)).map_err(|_| corrupt("count too large"))
    }
    fn f64(&mut self) -> Result<f64, EmbedError> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    /// `a * b` floats, checked against the bytes left before allocating.
    fn f64s(&mut self, a: usize, b: usize, what: &str) -> Result<Vec<f64>, EmbedError> {
        let n = a
            .checked_mul(b)
            .ok_or_else(|| corrupt(format!("{what}: size overflows")))?;
        if n.checked_mul(8)
            .is_none_or(|bytes| bytes > self.bytes.len() - self.at)
        {
            return Err(corrupt(format!("{what}: truncated")));
        }
        (0..n).map(|_| self.f64()).collect()
    }
    fn finite(&mut self, a: usize, b: usize, what: &str) -> Result<Vec<f64>, EmbedError> {
        let v = self.f64s(a, b, what)?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(corrupt(format!("{what}: non-finite value")));
        }
        Ok(v)
    }
}

pub(super) fn encode(e: &Embedding) -> Vec<u8> {
    let mut w = Writer(Vec::new());
    w.0.extend_from_slice(MAGIC);
    w.u16(VERSION);
    w.u8(match e.method {
        Method::Laplacian => 0,
        Method::Pca => 1,
        Method::Mds => 2,
    });
    w.u8(match e.index.metric() {
        Metric::SqEuclidean => 0,
        Metric::WrappedDegrees => 1,
    });
    w.u32(e.dims);
    w.u32(e.index.n_dims());
    w.u32(e.index.len());
    e.landmark_indices.iter().for_each(|&i| w.u64(i));
    w.f64s(e.index.points().as_slice());
    w.f64s(e.landmark_coords.as_slice());
    match &e.extension {
        Extension::Nystrom { c, k } => {
            w.f64(*c);
            w.u32(*k);
        }
        Extension::Linear(p) => {
            w.f64s(&p.mean);
            w.f64s(p.components.as_slice());
        }
        Extension::Landmark(m) => {
            w.f64s(m.pinv.as_slice());
            w.f64s(&m.mean_sq);
        }
    }
    let s = &e.stats;
    w.u32(s.landmarks);
    w.u32(s.components);
    w.u32(s.bridges);
    w.u64(s.graph_edges);
    w.u64(s.floored_edges);
    w.u8(u8::from(s.kernel_c.is_some()));
    w.f64(s.kernel_c.unwrap_or(0.0));
    w.u32(s.eigenvalues.len());
    w.f64s(&s.eigenvalues);
    w.f64s(&s.residuals);
    w.f64(s.orthogonality);
    w.u64(s.matvecs);
    w.u64(s.restarts);
    w.0
}

pub(super) fn decode(bytes: &[u8]) -> Result<Embedding, EmbedError> {
    let mut r = Reader { bytes, at: 0 };
    if r.take(MAGIC.len())? != MAGIC {
        return Err(corrupt("not an embedding (bad magic)"));
    }
    let version = r.u16()?;
    if version != VERSION {
        return Err(EmbedError::UnsupportedVersion(version));
    }
    let method = match r.u8()? {
        0 => Method::Laplacian,
        1 => Method::Pca,
        2 => Method::Mds,
        x => return Err(corrupt(format!("unknown method {x}"))),
    };
    let metric = match r.u8()? {
        0 => Metric::SqEuclidean,
        1 => Metric::WrappedDegrees,
        x => return Err(corrupt(format!("unknown metric {x}"))),
    };
    let (dims, n_dims, m) = (r.u32()?, r.u32()?, r.u32()?);
    if dims == 0 || n_dims == 0 || m == 0 {
        return Err(corrupt("zero dims, feature dims or landmarks"));
    }
    if m.checked_mul(8).is_none_or(|b| b > bytes.len()) {
        return Err(corrupt("landmark count exceeds the data"));
    }
    let landmark_indices = (0..m).map(|_| r.u64()).collect::<Result<Vec<_>, _>>()?;
    let points = Rows::new(r.finite(m, n_dims, "landmark points")?, n_dims)?;
    let landmark_coords = Rows::new(r.finite(m, dims, "landmark coords")?, dims)?;
    let extension = match method {
        Method::Laplacian => {
            let c = r.f64()?;
            let k = r.u32()?;
            if !(c.is_finite() && c > 0.0) || k == 0 {
                return Err(corrupt("bad Nystrom kernel width or neighbour count"));
            }
            Extension::Nystrom { c, k }
        }
        Method::Pca => {
            let mean = r.finite(n_dims, 1, "PCA mean")?;
            let components = Rows::new(r.finite(dims, n_dims, "PCA axes")?, n_dims)?;
            Extension::Linear(Pca { mean, components })
        }
        Method::Mds => {
            let pinv = Rows::new(r.finite(dims, m, "MDS triangulation")?, m)?;
            let mean_sq = r.finite(m, 1, "MDS mean distances")?;
            Extension::Landmark(Mds { pinv, mean_sq })
        }
    };
    let landmarks = r.u32()?;
    let components = r.u32()?;
    let bridges = r.u32()?;
    let graph_edges = r.u64()?;
    let floored_edges = r.u64()?;
    let has_c = r.u8()?;
    let c = r.f64()?;
    let n_eig = r.u32()?;
    let eigenvalues = r.f64s(n_eig, 1, "eigenvalues")?;
    let residuals = r.f64s(n_eig, 1, "residuals")?;
    let orthogonality = r.f64()?;
    let matvecs = r.u64()?;
    let restarts = r.u64()?;
    if r.at != bytes.len() {
        return Err(corrupt("trailing bytes"));
    }
    let stats = EmbedStats {
        landmarks,
        components,
        bridges,
        graph_edges,
        floored_edges,
        kernel_c: (has_c != 0).then_some(c),
        eigenvalues,
        residuals,
        orthogonality,
        matvecs,
        restarts,
    };
    Ok(Embedding {
        method,
        dims,
        landmark_indices,
        index: LandmarkIndex::new(points, metric),
        landmark_coords,
        extension,
        stats,
    })
}

impl Embedding {
    /// The model as bytes (layout: see this module's documentation).
    pub fn to_bytes(&self) -> Vec<u8> {
        encode(self)
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, EmbedError> {
        decode(bytes)
    }
}
