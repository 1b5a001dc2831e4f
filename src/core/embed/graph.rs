//! The landmark graph: symmetric k-nearest-neighbour adjacency with
//! heat-kernel weights, its connectivity repair, and the sparse (CSR)
//! normalised affinity `S = D^-1/2 W D^-1/2` the eigensolver works on.
//!
//! Weights are `W_ij = exp(-(d_ij - d_min) / (2c))`, `d_min` the shortest
//! edge: a global factor `exp(d_min / 2c)` that leaves `S`, the generalised
//! eigenvectors and the normalised Nystrom weights unchanged, but keeps a
//! narrow kernel from underflowing every weight to zero. Weights are then
//! floored at `WEIGHT_FLOOR`: an edge that long carries no similarity worth
//! the name, and the floor keeps every degree positive (no `0 / 0` in
//! `D^-1/2`). When more than half of the edges sit on the floor the kernel is
//! too narrow to describe the data, and that is an error, not a silent
//! graph of floor weights.

use rayon::prelude::*;

use super::EmbedError;
use super::knn::LandmarkIndex;
use super::lanczos::SymOp;
use super::params::KernelWidth;

/// Smallest edge weight, relative to the largest (which is 1).
pub(super) const WEIGHT_FLOOR: f64 = 1e-12;

/// A symmetric sparse matrix in compressed sparse row form.
#[derive(Debug, Clone)]
pub(super) struct Csr {
    n: usize,
    ptr: Vec<usize>,
    col: Vec<usize>,
    val: Vec<f64>,
}

impl Csr {
    /// From undirected edges `(i, j, w)`, each pair at most once, `i != j`.
    pub fn from_edges(n: usize, edges: &[(usize, usize, f64)]) -> Self {
        let mut count = vec![0usize; n + 1];
        for &(i, j, _) in edges {
            count[i + 1] += 1;
            count[j + 1] += 1;
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let ptr = count.clone();
        let mut fill = count;
        let mut col = vec![0usize; ptr[n]];
        let mut val = vec![0.0; ptr[n]];
        for &(i, j, w) in edges {
            for (a, b) in [(i, j), (j, i)] {
                col[fill[a]] = b;
                val[fill[a]] = w;
                fill[a] += 1;
            }
        }
        // Sorted columns: a fixed summation order in `apply`.
        for i in 0..n {
            let (s, e) = (ptr[i], ptr[i + 1]);
            let mut row: Vec<(usize, f64)> = col[s..e]
                .iter()
                .copied()
                .zip(val[s..e].iter().copied())
                .collect();
            row.sort_by_key(|&(c, _)| c);
            for (t, (c, v)) in row.into_iter().enumerate() {
                col[s + t] = c;
                val[s + t] = v;
            }
        }
        Self { n, ptr, col, val }
    }

    pub fn degrees(&self) -> Vec<f64> {
        (0..self.n)
            .map(|i| self.val[self.ptr[i]..self.ptr[i + 1]].iter().sum())
            .collect()
    }

    /// `(S, sqrt_d / ||sqrt_d||)`: the normalised affinity and its exact top
    /// eigenvector (eigenvalue 1). Every degree must be positive.
    pub fn normalized(&self) -> (Csr, Vec<f64>) {
        let sqrt_d: Vec<f64> = self.degrees().iter().map(|d| d.sqrt()).collect();
        let mut s = self.clone();
        for i in 0..self.n {
            for t in self.ptr[i]..self.ptr[i + 1] {
                s.val[t] = self.val[t] / (sqrt_d[i] * sqrt_d[self.col[t]]);
            }
        }
        let nrm = sqrt_d.iter().map(|x| x * x).sum::<f64>().sqrt();
        (s, sqrt_d.iter().map(|x| x / nrm).collect())
    }

    /// `y = A x` for one vector.
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        for (i, yi) in y.iter_mut().enumerate() {
            let (s, e) = (self.ptr[i], self.ptr[i + 1]);
            *yi = self.col[s..e]
                .iter()
                .zip(&self.val[s..e])
                .map(|(&c, &v)| v * x[c])
                .sum();
        }
    }
}

impl SymOp for Csr {
    fn dim(&self) -> usize {
        self.n
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        if self.n == 0 {
            return;
        }
        // One vector per task: each is an independent serial sum.
        y.par_chunks_mut(self.n)
            .zip(x.par_chunks(self.n))
            .for_each(|(yc, xc)| self.mul_vec(xc, yc));
    }
}

/// Disjoint sets over `0..n`, by size, with path halving.
struct UnionFind {
    parent: Vec<usize>,
    size: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n).collect(),
            size: vec![1; n],
        }
    }
    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }
    fn union(&mut self, a: usize, b: usize) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a] < self.size[b] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b] = a;
        self.size[a] += self.size[b];
    }
}

/// The weighted landmark graph and what building it found.
#[derive(Debug, Clone)]
pub(super) struct KnnGraph {
    pub weights: Csr,
    /// Connected components of the kNN graph before repair (1 = connected).
    pub components: usize,
    /// Edges added to connect them (`components - 1`).
    pub bridges: usize,
    /// Undirected edges, bridges included.
    pub edges: usize,
    /// Edges whose weight sits on `WEIGHT_FLOOR`.
    pub floored: usize,
    /// The kernel width used.
    pub c: f64,
}

/// Median of the values (upper median), `None` when empty.
fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Builds the symmetric kNN graph on the (distinct) landmarks of `index`.
/// `k` is clamped to `m - 1`.
pub(super) fn build(
    index: &LandmarkIndex,
    k: usize,
    kernel: KernelWidth,
) -> Result<KnnGraph, EmbedError> {
    let m = index.len();
    let nb = index.nearest(index.points(), k, true);
    let mut edges: Vec<(usize, usize, f64)> = Vec::with_capacity(m * nb.k);
    for i in 0..m {
        let (idx, dist) = nb.row(i);
        for (&j, &d) in idx.iter().zip(dist) {
            edges.push((i.min(j), i.max(j), d));
        }
    }
    let c = match kernel {
        KernelWidth::Fixed(c) => c,
        KernelWidth::MedianKnn(scale) => {
            let med = median(&nb.dist).unwrap_or(0.0);
            let med = if med > 0.0 {
                med
            } else {
                // More than half the edges at distance 0 cannot happen with
                // distinct landmarks unless differences underflow; fall back to
                // the mean of the positive ones.
                let pos: Vec<f64> = nb.dist.iter().copied().filter(|&d| d > 0.0).collect();
                if pos.is_empty() {
                    return Err(EmbedError::DegenerateData(
                        "every landmark coincides with its neighbours".into(),
                    ));
                }
                pos.iter().sum::<f64>() / pos.len() as f64
            };
            scale * med
        }
    };
    // Mutual neighbours appear twice with bit-identical distances (the
    // metric is symmetric term by term), so plain dedup suffices.
    edges.sort_by_key(|e| (e.0, e.1));
    edges.dedup_by(|a, b| a.0 == b.0 && a.1 == b.1);

    let mut uf = UnionFind::new(m);
    for &(i, j, _) in &edges {
        uf.union(i, j);
    }
    let roots: Vec<usize> = (0..m).map(|i| uf.find(i)).collect();
    let mut comp_size = vec![0usize; m];
    for &r in &roots {
        comp_size[r] += 1;
    }
    let components = comp_size.iter().filter(|&&s| s > 0).count();
    let mut bridges = 0;
    if components > 1 {
        // Join every other component to the largest by its closest pair.
        let largest = (0..m)
            .max_by_key(|&r| (comp_size[r], std::cmp::Reverse(r)))
            .unwrap_or(0);
        let inside: Vec<usize> = (0..m).filter(|&i| roots[i] == largest).collect();
        let outside: Vec<usize> = (0..m).filter(|&i| roots[i] != largest).collect();
        let target = LandmarkIndex::new(index.points().select(&inside), index.metric());
        let near = target.nearest(&index.points().select(&outside), 1, false);
        let mut best: Vec<Option<(f64, usize, usize)>> = vec![None; m];
        for (t, &i) in outside.iter().enumerate() {
            let (idx, dist) = near.row(t);
            let cand = (dist[0], i, inside[idx[0]]);
            let slot = &mut best[roots[i]];
            if slot.is_none_or(|b| cand.0 < b.0) {
                *slot = Some(cand);
            }
        }
        for (d, a, b) in best.into_iter().flatten() {
            edges.push((a.min(b), a.max(b), d));
            bridges += 1;
        }
    }

    let d_min = edges.iter().map(|e| e.2).fold(f64::INFINITY, f64::min);
    let mut floored = 0;
    let weighted: Vec<(usize, usize, f64)> = edges
        .iter()
        .map(|&(i, j, d)| {
            let w = (-(d - d_min) / (2.0 * c)).exp();
            if w.is_nan() || w < WEIGHT_FLOOR {
                floored += 1;
                (i, j, WEIGHT_FLOOR)
            } else {
                (i, j, w)
            }
        })
        .collect();
    if 2 * floored > weighted.len() {
        return Err(EmbedError::KernelTooNarrow {
            c,
            floored_edges: floored,
            edges: weighted.len(),
        });
    }
    Ok(KnnGraph {
        weights: Csr::from_edges(m, &weighted),
        components,
        bridges,
        edges: weighted.len(),
        floored,
        c,
    })
}

/// Whether every node of the graph is reachable from node 0.
#[cfg(test)]
pub(super) fn is_connected(g: &Csr) -> bool {
    let mut seen = vec![false; g.n];
    let mut stack = vec![0];
    if g.n == 0 {
        return true;
    }
    seen[0] = true;
    while let Some(i) = stack.pop() {
        for &j in &g.col[g.ptr[i]..g.ptr[i + 1]] {
            if !seen[j] {
                seen[j] = true;
                stack.push(j);
            }
        }
    }
    seen.into_iter().all(|s| s)
}

/// Test helper: rows of a matrix as a landmark index.
#[cfg(test)]
pub(super) fn index_of(points: Vec<f64>, cols: usize) -> LandmarkIndex {
    LandmarkIndex::new(
        crate::core::matrix::Rows::new(points, cols).unwrap(),
        super::params::Metric::SqEuclidean,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn has_edge(g: &Csr, i: usize, j: usize) -> bool {
        g.col[g.ptr[i]..g.ptr[i + 1]].contains(&j)
    }

    #[test]
    fn the_knn_graph_is_symmetric_and_contains_every_nearest_neighbour() {
        let pts: Vec<f64> = (0..40)
            .map(|i| ((i * i) % 17) as f64 + 0.01 * i as f64)
            .collect();
        let index = index_of(pts.clone(), 1);
        let g = build(&index, 3, KernelWidth::MedianKnn(1.0)).unwrap();
        let nb = index.nearest(index.points(), 3, true);
        for i in 0..40 {
            for &j in nb.row(i).0 {
                assert!(has_edge(&g.weights, i, j) && has_edge(&g.weights, j, i));
            }
            for t in g.weights.ptr[i]..g.weights.ptr[i + 1] {
                let j = g.weights.col[t];
                let back = (g.weights.ptr[j]..g.weights.ptr[j + 1])
                    .find(|&u| g.weights.col[u] == i)
                    .unwrap();
                assert_eq!(g.weights.val[t], g.weights.val[back]);
            }
        }
    }

    #[test]
    fn a_disconnected_knn_graph_is_detected_and_connected() {
        // Three tight clusters far apart, the middle one largest: the 2-NN
        // graph has three components, each outer one is joined to the middle.
        let mut pts = vec![];
        for (c, size) in [(0.0, 10), (1000.0, 15), (2000.0, 10)] {
            for i in 0..size {
                pts.push(c + i as f64);
                pts.push(0.0);
            }
        }
        let index = index_of(pts, 2);
        let g = build(&index, 2, KernelWidth::MedianKnn(1.0)).unwrap();
        assert_eq!(g.components, 3);
        assert_eq!(g.bridges, 2);
        assert!(is_connected(&g.weights));
        // The closest pairs: x = 9 to x = 1000 (nodes 9, 10), x = 2000 to x = 1014 (25, 24).
        assert!(has_edge(&g.weights, 9, 10) && has_edge(&g.weights, 24, 25));
        // 2-NN on a unit-spaced line: the chain plus one end edge at each end.
        assert_eq!(g.edges, (10 + 1) + (15 + 1) + (10 + 1) + 2);
        assert!(g.weights.degrees().iter().all(|&d| d > 0.0));
    }

    #[test]
    fn a_kernel_so_narrow_that_weights_underflow_is_an_error_not_nan() {
        let pts: Vec<f64> = (0..30).map(|i| (i as f64).powi(2)).collect();
        let index = index_of(pts, 1);
        let err = build(&index, 3, KernelWidth::Fixed(1e-300)).unwrap_err();
        assert!(matches!(err, EmbedError::KernelTooNarrow { .. }));
        // Narrow but usable: the shortest edges keep weight 1, nothing is NaN.
        let g = build(&index, 3, KernelWidth::Fixed(200.0)).unwrap();
        assert!(
            g.weights
                .val
                .iter()
                .all(|w| w.is_finite() && *w >= WEIGHT_FLOOR)
        );
    }
}
