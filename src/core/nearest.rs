//! Exact nearest neighbours among a fixed set of points (squared Euclidean
//! distance) that reads a small part of them per query: the points are
//! grouped into about `sqrt(n)` cells by a few rounds of k-means, and each
//! cell keeps its centre and radius (the distance of its farthest member).
//! No member of a cell is nearer to `q` than `|q - centre| - radius`, so a
//! query visits cells in the order of that bound and stops at the first
//! whose bound is past its `k`-th distance so far: the answer is the brute
//! force's, and its cost is the `sqrt(n)` centres plus the cells it opens.
//!
//! The candidate stage of an index searches the clips' sequence summaries
//! (16 principal axes) with it; on those the bound is tight enough that a
//! query opens a few percent of the points.

use rayon::prelude::*;

use crate::core::matrix::{Rows, sq_dist};

/// Rounds of k-means: the cells only need to be compact, not optimal.
const ROUNDS: usize = 8;

pub struct NearestPoints {
    dims: usize,
    /// `(cells, dims)` row-major.
    centres: Vec<f64>,
    /// Per cell, the largest Euclidean distance of a member to its centre.
    radius: Vec<f64>,
    /// Cell `c`'s members are `ids[start[c]..start[c + 1]]`, and their
    /// coordinates `points[start[c] * dims..]`: stored in cell order, so a
    /// cell is read contiguously.
    start: Vec<usize>,
    ids: Vec<u32>,
    points: Vec<f64>,
}

impl NearestPoints {
    /// `points`: `(n, d)`, finite (callers check: a non-finite point would
    /// have no meaningful cell). Deterministic: the cells depend only on
    /// the points.
    pub fn new(points: Rows) -> NearestPoints {
        let (n, d) = (points.rows(), points.cols());
        if n == 0 || d == 0 {
            return NearestPoints {
                dims: d,
                centres: Vec::new(),
                radius: Vec::new(),
                start: vec![0],
                ids: Vec::new(),
                points: Vec::new(),
            };
        }
        let cells = (n as f64).sqrt().round().max(1.0) as usize;
        // Evenly spaced points as the first centres: deterministic, and
        // spread over the collection's order (clips arrive in batches).
        let mut centres: Vec<f64> = (0..cells)
            .flat_map(|c| points.row(c * n / cells).iter().copied())
            .collect();
        let mut assign = vec![0usize; n];
        let assign_all = |centres: &[f64], assign: &mut [usize]| {
            assign
                .par_iter_mut()
                .enumerate()
                .with_min_len(1024)
                .for_each(|(i, a)| *a = nearest_centre(centres, d, points.row(i)));
        };
        for _ in 0..ROUNDS {
            assign_all(&centres, &mut assign);
            let mut sum = vec![0.0; cells * d];
            let mut count = vec![0usize; cells];
            for (i, &a) in assign.iter().enumerate() {
                count[a] += 1;
                for (s, v) in sum[a * d..(a + 1) * d].iter_mut().zip(points.row(i)) {
                    *s += v;
                }
            }
            for c in 0..cells {
                // An empty cell keeps its centre; it holds nothing anyway.
                if count[c] > 0 {
                    let inv = 1.0 / count[c] as f64;
                    for (m, s) in centres[c * d..(c + 1) * d]
                        .iter_mut()
                        .zip(&sum[c * d..(c + 1) * d])
                    {
                        *m = s * inv;
                    }
                }
            }
        }
        // The final assignment to the final centres (the radii hold for it).
        assign_all(&centres, &mut assign);
        let mut start = vec![0usize; cells + 1];
        for &a in &assign {
            start[a + 1] += 1;
        }
        for c in 0..cells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut ids = vec![0u32; n];
        let mut radius = vec![0.0f64; cells];
        for (i, &a) in assign.iter().enumerate() {
            ids[fill[a]] = i as u32;
            fill[a] += 1;
            let r = sq_dist(points.row(i), &centres[a * d..(a + 1) * d]).sqrt();
            radius[a] = radius[a].max(r);
        }
        let mut stored = Vec::with_capacity(n * d);
        for &i in &ids {
            stored.extend_from_slice(points.row(i as usize));
        }
        NearestPoints {
            dims: d,
            centres,
            radius,
            start,
            ids,
            points: stored,
        }
    }

    /// The `k` points nearest to `q` (`skip` left out), nearest first, ties
    /// to the lower index, with their squared distances: exactly what a
    /// scan of every point answers.
    pub fn nearest(&self, q: &[f64], k: usize, skip: Option<usize>) -> Vec<(usize, f64)> {
        let d = self.dims;
        let cells = self.radius.len();
        if k == 0 || cells == 0 || q.len() != d {
            return Vec::new();
        }
        // Each cell's lower bound on its members' Euclidean distance to q.
        // Rounding can put the bound a hair above a member's true distance;
        // the slack (far above that error) keeps such a member in.
        let mut order: Vec<(f64, usize)> = (0..cells)
            .filter(|&c| self.start[c + 1] > self.start[c])
            .map(|c| {
                let to_centre = sq_dist(q, &self.centres[c * d..(c + 1) * d]).sqrt();
                let slack = 1e-9 * (to_centre + self.radius[c]);
                ((to_centre - self.radius[c] - slack).max(0.0), c)
            })
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // The best `k` so far, sorted by (distance, index).
        let mut best: Vec<(usize, f64)> = Vec::with_capacity(k + 1);
        for &(bound, c) in &order {
            if best.len() == k {
                let worst = best[k - 1].1;
                // Past the k-th distance: this cell and every later one
                // hold nothing nearer. (Equal distances could still win a
                // tie on the index, so only a strictly larger bound stops.)
                if bound * bound > worst {
                    break;
                }
            }
            for slot in self.start[c]..self.start[c + 1] {
                let id = self.ids[slot] as usize;
                if Some(id) == skip {
                    continue;
                }
                let dist = sq_dist(q, &self.points[slot * d..(slot + 1) * d]);
                let better = |&(j, e): &(usize, f64)| dist < e || (dist == e && id < j);
                if best.len() == k && !better(&best[k - 1]) {
                    continue;
                }
                let pos = best.partition_point(|e| !better(e));
                best.insert(pos, (id, dist));
                best.truncate(k);
            }
        }
        best
    }
}

/// The index of the centre (rows of `centres`, `d` columns) nearest to `x`,
/// the lowest on ties.
fn nearest_centre(centres: &[f64], d: usize, x: &[f64]) -> usize {
    let mut best = (f64::INFINITY, 0);
    for (c, centre) in centres.chunks_exact(d).enumerate() {
        let e = sq_dist(x, centre);
        if e < best.0 {
            best = (e, c);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn brute(points: &Rows, q: &[f64], k: usize, skip: Option<usize>) -> Vec<(usize, f64)> {
        let mut all: Vec<(usize, f64)> = (0..points.rows())
            .filter(|&i| Some(i) != skip)
            .map(|i| (i, sq_dist(q, points.row(i))))
            .collect();
        all.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        all.truncate(k);
        all
    }

    /// Points around `centres` random centres (a library of near-copies is
    /// clustered like this), or uniform when `centres` is 0.
    fn cloud(n: usize, d: usize, centres: usize, seed: u64) -> Rows {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let hubs: Vec<Vec<f64>> = (0..centres)
            .map(|_| (0..d).map(|_| rng.gen_range(-10.0..10.0)).collect())
            .collect();
        let mut data = Vec::with_capacity(n * d);
        for i in 0..n {
            let hub = hubs.get(i % centres.max(1));
            for k in 0..d {
                let base = hub.map_or(0.0, |h| h[k]);
                data.push(base + rng.gen_range(-1.0..1.0));
            }
        }
        Rows::new(data, d).unwrap()
    }

    #[test]
    fn answers_what_a_full_scan_answers() {
        for (n, d, hubs) in [
            (1, 3, 0),
            (7, 2, 0),
            (500, 4, 0),
            (2000, 16, 30),
            (3000, 8, 3),
        ] {
            let points = cloud(n, d, hubs, n as u64);
            let index = NearestPoints::new(points.clone());
            let queries = cloud(20, d, hubs, 99);
            for i in 0..queries.rows() {
                let q = queries.row(i);
                for k in [1, 10, 201, n + 5] {
                    assert_eq!(index.nearest(q, k, None), brute(&points, q, k, None));
                }
                // A stored point asking for its neighbours, itself left out.
                let own = i % n;
                assert_eq!(
                    index.nearest(points.row(own), 10, Some(own)),
                    brute(&points, points.row(own), 10, Some(own))
                );
            }
        }
    }

    #[test]
    fn ties_go_to_the_lower_index() {
        // Duplicates: every distance appears several times.
        let base = cloud(50, 3, 0, 5);
        let mut data = Vec::new();
        for _ in 0..4 {
            data.extend_from_slice(base.as_slice());
        }
        let points = Rows::new(data, 3).unwrap();
        let index = NearestPoints::new(points.clone());
        for i in 0..10 {
            let q = base.row(i);
            assert_eq!(index.nearest(q, 13, None), brute(&points, q, 13, None));
        }
    }

    #[test]
    fn empty_and_mismatched_inputs_answer_nothing() {
        let index = NearestPoints::new(Rows::new(Vec::new(), 3).unwrap());
        assert!(index.nearest(&[0.0; 3], 5, None).is_empty());
        let index = NearestPoints::new(cloud(10, 3, 0, 1));
        assert!(index.nearest(&[0.0; 2], 5, None).is_empty());
        assert!(index.nearest(&[0.0; 3], 0, None).is_empty());
    }
}
