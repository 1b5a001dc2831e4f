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
use crate::core::codec::{CodecError, Reader, Writer};
use crate::core::matrix::Rows;

const MAGIC: &[u8; 8] = b"MDBEMBED";
pub(super) const VERSION: u16 = 1;

fn corrupt(msg: impl Into<String>) -> EmbedError {
    EmbedError::Corrupt(msg.into())
}

impl From<CodecError> for EmbedError {
    fn from(e: CodecError) -> Self {
        EmbedError::Corrupt(e.to_string())
    }
}

/// A `rows x cols` matrix of finite floats, row-major.
fn finite_rows(r: &mut Reader, rows: usize, cols: usize, what: &str) -> Result<Rows, EmbedError> {
    let n = rows
        .checked_mul(cols)
        .ok_or_else(|| r.error(format!("{what}: size overflows")))?;
    Ok(Rows::new(r.finite_f64s(n, what)?, cols)?)
}

pub(super) fn encode(e: &Embedding) -> Vec<u8> {
    let mut w = Writer::default();
    w.raw(MAGIC);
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
    w.usize32(e.dims);
    w.usize32(e.index.n_dims());
    w.usize32(e.index.len());
    e.landmark_indices.iter().for_each(|&i| w.usize(i));
    w.f64s(e.index.points().as_slice());
    w.f64s(e.landmark_coords.as_slice());
    match &e.extension {
        Extension::Nystrom { c, k } => {
            w.f64(*c);
            w.usize32(*k);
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
    w.usize32(s.landmarks);
    w.usize32(s.components);
    w.usize32(s.bridges);
    w.usize(s.graph_edges);
    w.usize(s.floored_edges);
    w.u8(u8::from(s.kernel_c.is_some()));
    w.f64(s.kernel_c.unwrap_or(0.0));
    w.usize32(s.eigenvalues.len());
    w.f64s(&s.eigenvalues);
    w.f64s(&s.residuals);
    w.f64(s.orthogonality);
    w.usize(s.matvecs);
    w.usize(s.restarts);
    w.into_bytes()
}

pub(super) fn decode(bytes: &[u8]) -> Result<Embedding, EmbedError> {
    let mut r = Reader::new(bytes);
    r.magic(MAGIC, "an embedding")?;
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
    let (dims, n_dims, m) = (r.value32()?, r.value32()?, r.value32()?);
    if dims == 0 || n_dims == 0 || m == 0 {
        return Err(corrupt("zero dims, feature dims or landmarks"));
    }
    if m.checked_mul(8).is_none_or(|b| b > bytes.len()) {
        return Err(corrupt("landmark count exceeds the data"));
    }
    let landmark_indices = (0..m).map(|_| r.value()).collect::<Result<Vec<_>, _>>()?;
    let points = finite_rows(&mut r, m, n_dims, "landmark points")?;
    let landmark_coords = finite_rows(&mut r, m, dims, "landmark coords")?;
    let extension = match method {
        Method::Laplacian => {
            let c = r.f64()?;
            let k = r.value32()?;
            if !(c.is_finite() && c > 0.0) || k == 0 {
                return Err(corrupt("bad Nystrom kernel width or neighbour count"));
            }
            Extension::Nystrom { c, k }
        }
        Method::Pca => {
            let mean = r.finite_f64s(n_dims, "PCA mean")?;
            let components = finite_rows(&mut r, dims, n_dims, "PCA axes")?;
            Extension::Linear(Pca { mean, components })
        }
        Method::Mds => {
            let pinv = finite_rows(&mut r, dims, m, "MDS triangulation")?;
            let mean_sq = r.finite_f64s(m, "MDS mean distances")?;
            Extension::Landmark(Mds { pinv, mean_sq })
        }
    };
    let landmarks = r.value32()?;
    let components = r.value32()?;
    let bridges = r.value32()?;
    let graph_edges = r.value()?;
    let floored_edges = r.value()?;
    let has_c = r.u8()?;
    let c = r.f64()?;
    let n_eig = r.value32()?;
    let eigenvalues = r.f64s(n_eig)?;
    let residuals = r.f64s(n_eig)?;
    let orthogonality = r.f64()?;
    let matvecs = r.value()?;
    let restarts = r.value()?;
    r.finish()?;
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
