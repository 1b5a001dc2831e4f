//! The stage's own symmetric eigensolver: block Lanczos with full
//! reorthogonalisation and thick restarts, for the few largest (algebraic)
//! eigenpairs of a symmetric operator given only as a block mat-vec. Owns the
//! Krylov basis, restarts and the convergence checks; knows nothing of graphs.
//!
//! Why these choices:
//! - Block (default: as many vectors as wanted). A single-vector Krylov
//!   space holds one vector per eigenspace, so on graphs with symmetric
//!   structure (a ring has every eigenvalue twice) single-vector Lanczos
//!   converges happily to one copy and silently returns a lower eigenvalue in
//!   place of the second. A start block of rank `b` finds multiplicities up
//!   to `b`; with `b = nev` every multiplicity inside the wanted window is
//!   found, and a larger one only means the window ends inside one
//!   eigenspace, where any orthonormal basis is correct.
//! - Full reorthogonalisation against the whole basis and the locked
//!   vectors: no ghost copies of converged eigenvectors, so clusters come
//!   out as orthonormal bases. Reading the basis is what the solver spends
//!   its time on, so each new block is first cleaned against the last two
//!   blocks, then gets one classical Gram-Schmidt pass against everything,
//!   and a second only when the first removed much ("twice is enough").
//! - The projected matrix `H = V^T A V` is stored dense and filled from the
//!   orthogonalisation coefficients, so a thick restart (keep the best `p`
//!   Ritz vectors, continue from the residual block) needs no special
//!   arrow-head bookkeeping: the next block's coefficients are the couplings.
//! - Locked vectors: exact eigenvectors known in advance (the trivial
//!   `D^1/2 1` of the normalised affinity) are deflated rather than found,
//!   which also keeps a near-1 second eigenvalue from mixing with the exact 1.
//!
//! Convergence is judged on the Ritz residual estimate `||R z_last||`; after
//! convergence the residual `||A y - theta y||` of every returned pair and the
//! orthogonality of the returned vectors are computed explicitly. If the
//! estimate has drifted from the truth (many restarts), the solver restarts
//! afresh from its best Ritz vectors; out of restarts, it returns
//! `NotConverged` with the figures, never a panic. The own kernels (`dot`,
//! `at_b`, `add_a_c`) sum in a fixed order, and their parallel split is by
//! independent outputs, so results do not depend on the thread count.

use nalgebra::{DMatrix, DMatrixView, DMatrixViewMut, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// A symmetric linear operator on `R^dim`.
pub(super) trait SymOp: Sync {
    fn dim(&self) -> usize;
    /// `y = A x` for a block of vectors: `x` and `y` are `(dim, b)`
    /// column-major with the same `b`.
    fn apply(&self, x: &[f64], y: &mut [f64]);
}

#[derive(Debug, Clone)]
pub(super) struct LanczosConfig {
    /// Eigenpairs wanted (largest algebraic).
    pub nev: usize,
    /// Block size; clamped to `1..=nev`.
    pub block: usize,
    /// Maximum basis size per restart cycle.
    pub max_basis: usize,
    /// Convergence: residual estimate `<= tol * ||A||` (Ritz-value estimate).
    pub tol: f64,
    /// Final explicit residual check, relative to `||A||`.
    pub check_tol: f64,
    /// Final check: `max |V^T V - I|` (returned and locked vectors).
    pub orth_tol: f64,
    pub max_restarts: usize,
    pub seed: u64,
    /// `||A||` when known (1 for a normalised affinity); otherwise the
    /// largest Ritz value magnitude stands in for it.
    pub norm: Option<f64>,
}

impl LanczosConfig {
    /// Defaults measured on kNN graphs of real motion (2,000-6,000 nodes):
    /// a basis of `20 nev + 20` balances restarts against the memory
    /// traffic of reorthogonalising against the basis, which is what the
    /// solver's time goes into. `tol` is a residual of `1e-9 ||A||`: with
    /// eigenvalue gaps of `1e-4` that is eigenvectors to `1e-5`, far below
    /// anything the coordinates are used for; the explicit check allows 100x
    /// for the drift of the estimate over many restarts.
    pub fn new(nev: usize, seed: u64) -> Self {
        Self {
            nev,
            block: nev,
            max_basis: (20 * nev + 20).max(64),
            tol: 1e-9,
            check_tol: 1e-7,
            orth_tol: 1e-10,
            max_restarts: 400,
            seed,
            norm: None,
        }
    }
}

/// Converged eigenpairs, largest first.
#[derive(Debug, Clone)]
pub(super) struct Eigs {
    pub values: Vec<f64>,
    /// `(dim, nev)` column-major, orthonormal, orthogonal to the locked vectors.
    pub vectors: Vec<f64>,
    /// Explicit `||A v - lambda v||` per pair.
    pub residuals: Vec<f64>,
    /// Explicit `max |[U V]^T [U V] - I|` over returned and locked vectors.
    pub orthogonality: f64,
    pub matvecs: usize,
    pub restarts: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum LanczosError {
    /// More eigenpairs asked for than the space orthogonal to the locked
    /// vectors has dimensions.
    TooSmall { nev: usize, available: usize },
    NotConverged {
        wanted: usize,
        converged: usize,
        max_residual: f64,
        tolerance: f64,
        orthogonality: f64,
        matvecs: usize,
        restarts: usize,
    },
}

/// Above this many multiply-adds a kernel below is split across threads.
const PAR_WORK: usize = 1 << 17;
/// Rows per chunk of `add_a_c`: the chunk of every column of `B` stays in L1
/// while the columns of `A` stream past once.
const ROW_CHUNK: usize = 512;

/// Dot product with a fixed association (8 lanes, then a fixed tree), so it
/// vectorises and still gives the same bits on every run.
pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `A^T B`: `a` is `(n, p)`, `b` is `(n, q)`, both column-major; returns
/// `(p, q)` column-major. Each column of `A` is read from memory once (the
/// memory traffic of the basis is what bounds the orthogonalisation).
pub(super) fn at_b(a: &[f64], b: &[f64], n: usize) -> Vec<f64> {
    if n == 0 {
        return vec![];
    }
    let (p, q) = (a.len() / n, b.len() / n);
    // (q, p) row per column of A, transposed at the end.
    let mut ct = vec![0.0; p * q];
    if p == 0 || q == 0 {
        return ct;
    }
    let row = |(aj, out): (&[f64], &mut [f64])| {
        for (o, bc) in out.iter_mut().zip(b.chunks_exact(n)) {
            *o = dot(aj, bc);
        }
    };
    if n * p * q >= PAR_WORK {
        a.par_chunks(n).zip(ct.par_chunks_mut(q)).for_each(row);
    } else {
        a.chunks(n).zip(ct.chunks_mut(q)).for_each(row);
    }
    let mut c = vec![0.0; p * q];
    for j in 0..p {
        for col in 0..q {
            c[j + col * p] = ct[j * q + col];
        }
    }
    c
}

/// `B += alpha A C`: `a` is `(n, p)`, `c` is `(p, q)`, `b` is `(n, q)`,
/// column-major. Row chunks of `B` are independent (and summed over `j` in
/// order), so splitting them across threads changes nothing.
pub(super) fn add_a_c(b: &mut [f64], alpha: f64, a: &[f64], c: &[f64], n: usize) {
    if n == 0 {
        return;
    }
    let (p, q) = (a.len() / n, b.len() / n);
    if p == 0 || q == 0 {
        return;
    }
    let chunks = n.div_ceil(ROW_CHUNK);
    let mut parts: Vec<Vec<&mut [f64]>> = (0..chunks).map(|_| Vec::with_capacity(q)).collect();
    for col in b.chunks_mut(n) {
        for (part, piece) in parts.iter_mut().zip(col.chunks_mut(ROW_CHUNK)) {
            part.push(piece);
        }
    }
    let work = |(r, mut cols): (usize, Vec<&mut [f64]>)| {
        let start = r * ROW_CHUNK;
        for j in 0..p {
            let aj = &a[j * n + start..j * n + start + cols[0].len()];
            for (col, piece) in cols.iter_mut().enumerate() {
                let f = alpha * c[j + col * p];
                for (x, y) in piece.iter_mut().zip(aj) {
                    *x += f * y;
                }
            }
        }
    };
    if n * p * q >= PAR_WORK {
        parts.into_par_iter().enumerate().for_each(work);
    } else {
        parts.into_iter().enumerate().for_each(work);
    }
}

fn norm(x: &[f64]) -> f64 {
    dot(x, x).sqrt()
}

/// Removes from the columns of `w` their components along `locked` and
/// `basis` and returns the coefficients `basis^T w`, `(k, q)`. The basis
/// traffic bounds the whole solver, so: first a pass against the recent
/// columns `basis[local_start..]` (where `A v_j` has its large components in
/// Lanczos), then one classical Gram-Schmidt pass against everything, and a
/// second one only when that pass shrank some column below `1/sqrt(2)` of
/// its norm (Kahan-Parlett "twice is enough": otherwise the column is
/// already orthogonal to working precision). `local_start = 0`: no local
/// pass.
fn orthogonalize(
    w: &mut [f64],
    locked: &[f64],
    basis: &[f64],
    n: usize,
    local_start: usize,
) -> Vec<f64> {
    let k = basis.len() / n;
    let q = w.len() / n;
    let mut coef = vec![0.0; k * q];
    let project = |w: &mut [f64], from: usize, coef: &mut [f64]| {
        if !locked.is_empty() {
            let c = at_b(locked, w, n);
            add_a_c(w, -1.0, locked, &c, n);
        }
        if from < k {
            let sub = &basis[from * n..k * n];
            let c = at_b(sub, w, n);
            add_a_c(w, -1.0, sub, &c, n);
            let rows = k - from;
            for col in 0..q {
                for r in 0..rows {
                    coef[from + r + col * k] += c[r + col * rows];
                }
            }
        }
    };
    if local_start > 0 {
        project(w, local_start.min(k), &mut coef);
    }
    let before: Vec<f64> = w.chunks_exact(n).map(norm).collect();
    project(w, 0, &mut coef);
    let again = w
        .chunks_exact(n)
        .zip(&before)
        .any(|(c, &b)| norm(c) < std::f64::consts::FRAC_1_SQRT_2 * b);
    if again {
        project(w, 0, &mut coef);
    }
    coef
}

/// `A C` for `a` `(n, p)` and `c` `(p, q)`, column-major: matrixmultiply's
/// blocked kernel when nalgebra will use it (every dimension above 5), the
/// streaming loop otherwise.
fn a_c(a: &[f64], c: &[f64], n: usize, q: usize) -> Vec<f64> {
    let p = a.len().checked_div(n).unwrap_or(0);
    let mut out = vec![0.0; n * q];
    if n > 5 && p > 5 && q > 5 {
        let mut ov = DMatrixViewMut::from_slice(&mut out, n, q);
        ov.gemm(
            1.0,
            &DMatrixView::from_slice(a, n, p),
            &DMatrixView::from_slice(c, p, q),
            0.0,
        );
    } else {
        add_a_c(&mut out, 1.0, a, c, n);
    }
    out
}

struct Solver<'a> {
    locked: &'a [f64],
    n: usize,
    /// Dimension of the space orthogonal to `locked`.
    available: usize,
    rng: ChaCha8Rng,
}

impl Solver<'_> {
    /// A random unit vector orthogonal to `locked`, `basis` and `extra`, or
    /// zeros when no such direction is left.
    fn random_orthogonal(&mut self, basis: &[f64], extra: &[f64]) -> Vec<f64> {
        let n = self.n;
        for _ in 0..4 {
            let mut x: Vec<f64> = (0..n).map(|_| self.rng.gen_range(-1.0..1.0)).collect();
            let before = norm(&x);
            orthogonalize(&mut x, self.locked, basis, n, 0);
            orthogonalize(&mut x, &[], extra, n, 0);
            let after = norm(&x);
            if after > 1e-6 * before {
                x.iter_mut().for_each(|v| *v /= after);
                return x;
            }
        }
        vec![0.0; n]
    }

    /// Orthonormalises the columns of `w` (already orthogonal to `locked` and
    /// `basis`) among themselves: `w = Q R`. A column that is (numerically)
    /// dependent gets `R[c][c] = 0` and is replaced by a random direction,
    /// which keeps the Krylov relation exact because its true residual was
    /// zero. `ref_norms[c]` is the column's norm before any orthogonalisation,
    /// the yardstick for "dependent". Returns `R`, `(b, b)` column-major.
    fn block_qr(&mut self, w: &mut [f64], basis: &[f64], ref_norms: &[f64]) -> Vec<f64> {
        let n = self.n;
        let b = w.len() / n;
        let k = basis.len() / n;
        let mut r = vec![0.0; b * b];
        for c in 0..b {
            let (done, rest) = w.split_at_mut(c * n);
            let col = &mut rest[..n];
            for _ in 0..2 {
                for c2 in 0..c {
                    let q2 = &done[c2 * n..(c2 + 1) * n];
                    let d = dot(q2, col);
                    col.iter_mut().zip(q2).for_each(|(x, y)| *x -= d * y);
                    r[c2 + c * b] += d;
                }
            }
            let nrm = norm(col);
            if nrm > 1e-10 * ref_norms[c] && nrm > f64::MIN_POSITIVE {
                r[c + c * b] = nrm;
                col.iter_mut().for_each(|x| *x /= nrm);
            } else {
                let fresh = if k + c < self.available {
                    self.random_orthogonal(basis, done)
                } else {
                    vec![0.0; n]
                };
                col.copy_from_slice(&fresh);
            }
        }
        r
    }
}

/// The `cfg.nev` largest eigenpairs of `op` restricted to the orthogonal
/// complement of `locked` (`(dim, l)` column-major, orthonormal, each an
/// exact eigenvector of `op`).
pub(super) fn largest(
    op: &dyn SymOp,
    locked: &[f64],
    cfg: &LanczosConfig,
) -> Result<Eigs, LanczosError> {
    let n = op.dim();
    let l = locked.len().checked_div(n).unwrap_or(0);
    let available = n.saturating_sub(l);
    let nev = cfg.nev;
    if nev == 0 || nev > available {
        return Err(LanczosError::TooSmall { nev, available });
    }
    let kmax = cfg.max_basis.max(nev + 1).min(available);
    // At least one new column per cycle beyond the kept ones; when the whole
    // space is wanted, one block spanning it is exact.
    let b = if kmax == nev {
        nev
    } else {
        cfg.block.clamp(1, nev).min(kmax - nev)
    };
    let mut s = Solver {
        locked,
        n,
        available,
        rng: ChaCha8Rng::seed_from_u64(cfg.seed),
    };

    let mut v = vec![0.0; n * kmax]; // (n, kmax) basis, column-major
    let mut h = vec![0.0; kmax * kmax]; // (kmax, kmax) projected matrix
    let mut start: Vec<f64> = (0..n * b).map(|_| s.rng.gen_range(-1.0..1.0)).collect();
    let start_norms: Vec<f64> = start.chunks_exact(n).map(norm).collect();
    orthogonalize(&mut start, locked, &[], n, 0);
    s.block_qr(&mut start, &[], &start_norms);
    v[..n * b].copy_from_slice(&start);

    let (mut j, mut k) = (0usize, b);
    let mut fresh = true;
    let (mut matvecs, mut restarts) = (0usize, 0usize);
    loop {
        // Expand the basis block by block until the next block would not fit.
        let (mut q, r) = loop {
            let mut w = vec![0.0; n * b];
            op.apply(&v[j * n..(j + b) * n], &mut w);
            matvecs += b;
            let ref_norms: Vec<f64> = w.chunks_exact(n).map(norm).collect();
            // Right after the start or a restart the block couples to every
            // kept vector; afterwards only to itself and the block before.
            let local_start = if fresh { 0 } else { j - b };
            fresh = false;
            let coef = orthogonalize(&mut w, locked, &v[..k * n], n, local_start); // (k, b)
            for c in 0..b {
                let col = j + c;
                for i in 0..k {
                    let x = coef[i + c * k];
                    h[i + col * kmax] = x;
                    if i < j {
                        h[col + i * kmax] = x;
                    }
                }
            }
            let r = s.block_qr(&mut w, &v[..k * n], &ref_norms);
            if k + b > kmax {
                break (w, r);
            }
            v[k * n..(k + b) * n].copy_from_slice(&w);
            j = k;
            k += b;
        };

        // Rayleigh-Ritz on span(V).
        let mut hk = DMatrix::<f64>::zeros(k, k);
        for c in 0..k {
            for i in 0..k {
                hk[(i, c)] = 0.5 * (h[i + c * kmax] + h[c + i * kmax]);
            }
        }
        let eig = SymmetricEigen::new(hk);
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|&a, &bb| {
            eig.eigenvalues[bb]
                .total_cmp(&eig.eigenvalues[a])
                .then(a.cmp(&bb))
        });
        let theta: Vec<f64> = order.iter().map(|&i| eig.eigenvalues[i]).collect();
        let mut z = vec![0.0; k * k]; // (k, k), columns sorted by theta descending
        for (c, &i) in order.iter().enumerate() {
            z[c * k..(c + 1) * k].copy_from_slice(eig.eigenvectors.column(i).as_slice());
        }
        let scale = cfg
            .norm
            .unwrap_or_else(|| theta.iter().fold(f64::MIN_POSITIVE, |a, t| a.max(t.abs())));
        // Residual of Ritz vector V z: ||R z[k - b..k]||.
        let estimate = |c: usize| -> f64 {
            if k >= available {
                return 0.0;
            }
            let zl = &z[c * k + k - b..(c + 1) * k];
            (0..b)
                .map(|row| {
                    (0..b)
                        .map(|col| r[row + col * b] * zl[col])
                        .sum::<f64>()
                        .powi(2)
                })
                .sum::<f64>()
                .sqrt()
        };
        let estimates: Vec<f64> = (0..nev).map(estimate).collect();
        let converged = estimates
            .iter()
            .take_while(|&&e| e <= cfg.tol * scale)
            .count();

        if converged == nev || restarts >= cfg.max_restarts {
            let y = a_c(&v[..k * n], &z[..k * nev], n, nev);
            let check = explicit_check(op, locked, &y, &theta[..nev]);
            matvecs += nev;
            let ok = check.max_residual() <= cfg.check_tol * scale
                && check.orthogonality <= cfg.orth_tol;
            if ok && converged == nev {
                return Ok(Eigs {
                    values: theta[..nev].to_vec(),
                    vectors: y,
                    residuals: check.residuals,
                    orthogonality: check.orthogonality,
                    matvecs,
                    restarts,
                });
            }
            if restarts >= cfg.max_restarts {
                return Err(LanczosError::NotConverged {
                    wanted: nev,
                    converged,
                    max_residual: check.max_residual(),
                    tolerance: cfg.check_tol * scale,
                    orthogonality: check.orthogonality,
                    matvecs,
                    restarts,
                });
            }
            if converged == nev {
                // The estimates passed but the true residuals did not: the
                // Krylov relation has drifted over many restarts. Start afresh
                // (an exact relation again) from the best Ritz vectors.
                let mut start = y[..b * n].to_vec();
                let norms = vec![1.0; b];
                orthogonalize(&mut start, locked, &[], n, 0);
                s.block_qr(&mut start, &[], &norms);
                v[..b * n].copy_from_slice(&start);
                h.iter_mut().for_each(|x| *x = 0.0);
                j = 0;
                k = b;
                fresh = true;
                restarts += 1;
                continue;
            }
        }

        // Thick restart: keep the best p Ritz vectors, continue from the
        // residual block. p >= nev and p + b <= kmax by the choice of b; p < k
        // because the cycle ended with k + b > kmax.
        let p = nev + (kmax - nev - b) / 2;
        let kept = a_c(&v[..k * n], &z[..k * p], n, p);
        v[..n * p].copy_from_slice(&kept);
        h.iter_mut().for_each(|x| *x = 0.0);
        for (i, t) in theta.iter().take(p).enumerate() {
            h[i + i * kmax] = *t;
        }
        // The residual block is orthogonal to the kept Ritz vectors in exact
        // arithmetic; clean it, and refill columns that were left empty.
        let q_norms = vec![1.0; b];
        orthogonalize(&mut q, locked, &v[..p * n], n, 0);
        s.block_qr(&mut q, &v[..p * n], &q_norms);
        v[p * n..(p + b) * n].copy_from_slice(&q);
        j = p;
        k = p + b;
        fresh = true;
        restarts += 1;
    }
}

/// Explicit residuals and orthogonality of candidate eigenpairs.
struct Check {
    residuals: Vec<f64>,
    orthogonality: f64,
}

impl Check {
    fn max_residual(&self) -> f64 {
        self.residuals.iter().copied().fold(0.0, f64::max)
    }
}

/// `||A y_c - theta_c y_c||` per column of `y` `(n, nev)`, and
/// `max |[U Y]^T [U Y] - I|` with `U` the locked vectors.
fn explicit_check(op: &dyn SymOp, locked: &[f64], y: &[f64], theta: &[f64]) -> Check {
    let n = op.dim();
    let nev = theta.len();
    let mut ay = vec![0.0; n * nev];
    op.apply(y, &mut ay);
    let residuals = (0..nev)
        .map(|c| {
            let (yc, ayc) = (&y[c * n..(c + 1) * n], &ay[c * n..(c + 1) * n]);
            ayc.iter()
                .zip(yc)
                .map(|(a, y)| (a - theta[c] * y).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let gram = at_b(y, y, n);
    let mut orthogonality = (0..nev * nev)
        .map(|i| (gram[i] - if i % nev == i / nev { 1.0 } else { 0.0 }).abs())
        .fold(0.0, f64::max);
    if !locked.is_empty() {
        orthogonality = at_b(locked, y, n)
            .iter()
            .fold(orthogonality, |a, x| a.max(x.abs()));
    }
    Check {
        residuals,
        orthogonality,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::embed::graph::Csr;
    use std::f64::consts::PI;

    /// A dense symmetric matrix as an operator.
    struct Dense(DMatrix<f64>);
    impl SymOp for Dense {
        fn dim(&self) -> usize {
            self.0.nrows()
        }
        fn apply(&self, x: &[f64], y: &mut [f64]) {
            let n = self.dim();
            let xm = DMatrixView::from_slice(x, n, x.len() / n);
            y.copy_from_slice((&self.0 * xm).as_slice());
        }
    }

    /// The normalised affinity of an unweighted graph and its trivial vector.
    fn normalised(n: usize, edges: &[(usize, usize)]) -> (Csr, Vec<f64>) {
        let w: Vec<(usize, usize, f64)> = edges.iter().map(|&(a, b)| (a, b, 1.0)).collect();
        Csr::from_edges(n, &w).normalized()
    }

    fn dense_of(op: &dyn SymOp) -> DMatrix<f64> {
        let n = op.dim();
        let eye = DMatrix::<f64>::identity(n, n);
        let mut out = vec![0.0; n * n];
        op.apply(eye.as_slice(), &mut out);
        DMatrix::from_column_slice(n, n, &out)
    }

    /// `|| P_a - P_b ||_max` for the orthogonal projectors on two subspaces.
    fn projector_gap(a: &[f64], b: &[f64], n: usize) -> f64 {
        let pa = DMatrixView::from_slice(a, n, a.len() / n);
        let pb = DMatrixView::from_slice(b, n, b.len() / n);
        let d = pa * pa.transpose() - pb * pb.transpose();
        d.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    fn assert_checked(e: &Eigs) {
        assert!(
            e.residuals.iter().all(|&r| r < 1e-8),
            "residuals {:?}",
            e.residuals
        );
        assert!(e.orthogonality < 1e-10, "orthogonality {}", e.orthogonality);
    }

    #[test]
    fn lanczos_on_a_path_matches_the_known_spectrum() {
        // Path of n nodes: normalised-affinity eigenvalues are cos(pi k / (n - 1)).
        let n = 300;
        let edges: Vec<_> = (0..n - 1).map(|i| (i, i + 1)).collect();
        let (s, sqrt_d) = normalised(n, &edges);
        let e = largest(&s, &sqrt_d, &LanczosConfig::new(6, 1)).unwrap();
        assert_checked(&e);
        for (t, &lambda) in e.values.iter().enumerate() {
            let exact = (PI * (t + 1) as f64 / (n - 1) as f64).cos();
            assert!((lambda - exact).abs() < 1e-10, "{t}: {lambda} vs {exact}");
        }
    }

    #[test]
    fn lanczos_on_a_ring_returns_whole_eigenspaces_of_the_degenerate_pairs() {
        // Ring of n nodes: eigenvalues cos(2 pi k / n), each k != 0 twice.
        let n = 400;
        let edges: Vec<_> = (0..n).map(|i| (i, (i + 1) % n)).collect();
        let (s, sqrt_d) = normalised(n, &edges);
        let e = largest(&s, &sqrt_d, &LanczosConfig::new(6, 2)).unwrap();
        assert_checked(&e);
        for (t, &lambda) in e.values.iter().enumerate() {
            let exact = (2.0 * PI * (t / 2 + 1) as f64 / n as f64).cos();
            assert!((lambda - exact).abs() < 1e-10, "{t}: {lambda} vs {exact}");
        }
        // Each pair spans the cos/sin eigenspace of its frequency.
        for f in 1..=3 {
            let mut exact = Vec::with_capacity(2 * n);
            for trig in [f64::cos, f64::sin] {
                let col: Vec<f64> = (0..n)
                    .map(|i| trig(2.0 * PI * (f * i) as f64 / n as f64))
                    .collect();
                let nr = norm(&col);
                exact.extend(col.iter().map(|x| x / nr));
            }
            let got = &e.vectors[(2 * f - 2) * n..2 * f * n];
            assert!(projector_gap(got, &exact, n) < 1e-6, "frequency {f}");
        }
    }

    #[test]
    fn lanczos_finds_the_bottleneck_of_two_cliques_joined_by_one_edge() {
        // Two cliques of q nodes joined by one edge: the second eigenvector
        // of S splits them, and its eigenvalue is the only one near 1.
        let q = 40;
        let mut edges = vec![];
        for c in 0..2 {
            for a in 0..q {
                for b in a + 1..q {
                    edges.push((c * q + a, c * q + b));
                }
            }
        }
        edges.push((0, q));
        let (s, sqrt_d) = normalised(2 * q, &edges);
        let e = largest(&s, &sqrt_d, &LanczosConfig::new(3, 3)).unwrap();
        assert_checked(&e);
        let dense = SymmetricEigen::new(dense_of(&s));
        let mut all: Vec<f64> = dense.eigenvalues.iter().copied().collect();
        all.sort_by(|a, b| b.total_cmp(a));
        for t in 0..3 {
            assert!((e.values[t] - all[t + 1]).abs() < 1e-10);
        }
        assert!(e.values[0] > 0.99 && e.values[1] < 0.1);
        let v = &e.vectors[..2 * q];
        assert!(v[..q].iter().all(|&x| x * v[q] < 0.0) && v[q..].iter().all(|&x| x * v[q] > 0.0));
    }

    #[test]
    fn lanczos_agrees_with_dense_symmetric_eigen_on_small_random_graphs() {
        for seed in 0..5u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n = 60 + 30 * seed as usize;
            let mut w = vec![];
            for i in 0..n {
                w.push((i, (i + 1) % n, rng.gen_range(0.1..1.0)));
                for _ in 0..3 {
                    let j = rng.gen_range(0..n);
                    if j != i && j != (i + 1) % n && (j + 1) % n != i {
                        w.push((i.min(j), i.max(j), rng.gen_range(0.1..1.0)));
                    }
                }
            }
            w.sort_by_key(|e| (e.0, e.1));
            w.dedup_by(|a, b| (a.0, a.1) == (b.0, b.1) || (a.0, a.1) == (b.1, b.0));
            let (s, sqrt_d) = Csr::from_edges(n, &w).normalized();
            let nev = 5;
            let e = largest(&s, &sqrt_d, &LanczosConfig::new(nev, seed)).unwrap();
            assert_checked(&e);
            let dense = SymmetricEigen::new(dense_of(&s));
            let mut order: Vec<usize> = (0..n).collect();
            order.sort_by(|&a, &b| dense.eigenvalues[b].total_cmp(&dense.eigenvalues[a]));
            // Skip the trivial top one; compare values, and the subspace of
            // the wanted ones (where the next eigenvalue is separated).
            let mut exact = vec![];
            for t in 0..nev {
                let i = order[t + 1];
                assert!(
                    (e.values[t] - dense.eigenvalues[i]).abs() < 1e-9,
                    "seed {seed}"
                );
                exact.extend(dense.eigenvectors.column(i).iter());
            }
            let gap = dense.eigenvalues[order[nev]] - dense.eigenvalues[order[nev + 1]];
            assert!(
                projector_gap(&e.vectors, &exact, n) < 1e-8 / gap.max(1e-3),
                "seed {seed}"
            );
        }
    }

    #[test]
    fn lanczos_handles_tiny_spaces_and_rank_deficient_operators() {
        // The whole complement wanted, and a rank-2 operator (huge null space).
        let n = 8;
        let (s, sqrt_d) = normalised(n, &(0..n - 1).map(|i| (i, i + 1)).collect::<Vec<_>>());
        let e = largest(&s, &sqrt_d, &LanczosConfig::new(n - 1, 0)).unwrap();
        assert_checked(&e);
        let u = DMatrix::from_fn(50, 2, |i, j| ((i * (j + 1)) as f64).sin());
        let a = Dense(&u * u.transpose());
        let e = largest(&a, &[], &LanczosConfig::new(4, 0)).unwrap();
        assert!(e.residuals.iter().all(|&r| r < 1e-8 * e.values[0]));
        assert!(e.values[2].abs() < 1e-9 * e.values[0]);
        assert!(matches!(
            largest(&s, &sqrt_d, &LanczosConfig::new(n, 0)),
            Err(LanczosError::TooSmall { .. })
        ));
    }

    #[test]
    fn lanczos_is_deterministic_for_a_seed() {
        let n = 200;
        let (s, sqrt_d) = normalised(n, &(0..n - 1).map(|i| (i, i + 1)).collect::<Vec<_>>());
        let a = largest(&s, &sqrt_d, &LanczosConfig::new(4, 9)).unwrap();
        let b = largest(&s, &sqrt_d, &LanczosConfig::new(4, 9)).unwrap();
        assert_eq!(a.vectors, b.vectors);
        assert_eq!(a.values, b.values);
    }

    #[test]
    fn an_impossible_tolerance_is_reported_as_not_converged() {
        let n = 300;
        let (s, sqrt_d) = normalised(n, &(0..n - 1).map(|i| (i, i + 1)).collect::<Vec<_>>());
        let cfg = LanczosConfig {
            tol: 1e-30,
            max_restarts: 3,
            max_basis: 20,
            ..LanczosConfig::new(4, 0)
        };
        assert!(matches!(
            largest(&s, &sqrt_d, &cfg),
            Err(LanczosError::NotConverged { .. })
        ));
    }
}
