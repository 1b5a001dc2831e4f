//! Where in a long sequence a short one recurs: subsequence DTW and the
//! choice of non-overlapping matches, for segment search in long takes.
//!
//! Owns the alignment of a query sequence (`n` rows) against any stretch
//! of a target sequence (`m` rows), both in the same feature space, and
//! the ranking of the stretches. Must not: know clips, indexes or frames
//! (the caller maps rows to frames), or perform IO.
//!
//! **Alignment.** Open-begin, open-end DTW with an asymmetric step pattern
//! of slope constraint 1: every step moves one row of the query and one of
//! the target, or one of one and two of the other,
//!
//! ```text
//! D(i, j) = min( D(i-1, j-1) + c(i, j),
//!                D(i-1, j-2) + c(i, j),
//!                D(i-2, j-1) + c(i-1, j) + c(i, j) )
//! ```
//!
//! with `c` the squared Euclidean distance of two rows and a virtual row
//! `D(-1, j) = 0` before the query, so a match may start at any target row
//! (by a diagonal or a `(2, 1)` step: a stretch starts at its first matched
//! row, never at one stepped over).
//! Every query row is charged exactly once, so `D / n` is the mean cost per
//! query row whatever the matched stretch's length: the minimum over paths
//! ending at a row is also the minimum of the mean, and stretches of
//! different lengths compare. (A symmetric pattern charges `n + L` for a
//! stretch of `L` rows: its raw minimum prefers the shortest stretch, and
//! on the sample's synthetic takes hits began late wherever a clip starts
//! still.) The slope bound keeps a match between half and twice the
//! query's length; without it a whole query could collapse onto one
//! target row at the same mean cost.
//!
//! **Choice.** Every end row gives its best match; matches are taken best
//! first, skipping one that overlaps an already taken match by more than
//! half of the shorter of the two.

use crate::core::matrix::{Rows, centred_columns, row_mean, sq_dist, sq_dists_by_gemm};

/// One stretch of the target: rows `start..end` and its mean alignment cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentMatch {
    pub start: usize,
    pub end: usize,
    pub distance: f64,
}

impl SegmentMatch {
    /// Whether two stretches overlap by more than half of the shorter one.
    pub fn overlaps(&self, other: &SegmentMatch) -> bool {
        overlap_too_much((self.start, self.end), (other.start, other.end))
    }
}

/// Whether `a` and `b` (half-open ranges) overlap by more than half of the
/// shorter one.
pub fn overlap_too_much(a: (usize, usize), b: (usize, usize)) -> bool {
    let common = a.1.min(b.1).saturating_sub(a.0.max(b.0));
    let shorter = (a.1 - a.0).min(b.1 - b.0);
    2 * common > shorter
}

/// Query rows whose costs against the target are computed by one gemm.
const COST_BLOCK: usize = 32;

/// A gemm cost at most this share of the two squared norms is recomputed
/// directly: far above the trick's relative rounding error (about
/// `cols * 1e-16`); pairs that close are rare (a range found in itself, a
/// pose held still), so the direct distances cost nothing measurable.
const NEAR: f64 = 1e-9;

/// The local costs `c(i, j)` (squared Euclidean distances) of a query
/// against a target, a block of query rows at a time, by
/// `matrix::sq_dists_by_gemm` with both sides centred on the query's mean:
/// the hot loop of segment search, about four times as fast as a distance
/// per pair. A cost near zero against the norms is recomputed directly
/// (`NEAR`), so identical rows cost exactly 0.
struct Costs<'a> {
    query: &'a Rows,
    /// The target as given, row-major `(m, cols)`.
    raw: &'a [f64],
    /// The target centred on `mean`, column-major `(m, cols)`, and the
    /// squared norms of its rows.
    centred: Vec<f64>,
    norms: Vec<f64>,
    mean: Vec<f64>,
    /// Row-major `(rows, m)`: the costs of query rows `from..from + rows`.
    block: Vec<f64>,
    from: usize,
    rows: usize,
}

impl<'a> Costs<'a> {
    fn new(query: &'a Rows, target: &'a [f64], cols: usize) -> Costs<'a> {
        let mean = row_mean(query.as_slice(), cols);
        let (centred, norms) = centred_columns(target, cols, &mean);
        Costs {
            query,
            raw: target,
            centred,
            norms,
            mean,
            block: Vec::new(),
            from: 0,
            rows: 0,
        }
    }

    /// The costs of query row `i` against every target row.
    fn row(&mut self, i: usize) -> &[f64] {
        let m = self.norms.len();
        if i < self.from || i >= self.from + self.rows {
            let (cols, n) = (self.mean.len(), self.query.rows());
            self.from = i;
            self.rows = COST_BLOCK.min(n - i);
            self.block.clear();
            self.block.resize(self.rows * m, 0.0);
            let (query, raw) = (self.query, self.raw);
            let queries = &query.as_slice()[i * cols..(i + self.rows) * cols];
            sq_dists_by_gemm(
                &self.centred,
                &self.norms,
                &self.mean,
                queries,
                &mut self.block,
                // Where the distance is tiny against the norms the trick's
                // rounding is largest relatively: such pairs (a range found
                // in itself) get the direct distance.
                |r, j, v, scale| {
                    if v <= NEAR * scale {
                        sq_dist(query.row(i + r), &raw[j * cols..(j + 1) * cols])
                    } else {
                        v
                    }
                },
            );
        }
        let r = i - self.from;
        &self.block[r * m..(r + 1) * m]
    }
}

/// For every target row `j`, the best match of the query ending there:
/// `Some((start, cost))` with `cost = D(n-1, j) / n`, or
/// `None` where no path of the allowed slopes ends (the target before `j`
/// is shorter than half the query). `target` is `(m, cols)` row-major.
pub fn end_costs(query: &Rows, target: &[f64], cols: usize) -> Vec<Option<(usize, f64)>> {
    let n = query.rows();
    let m = target.len().checked_div(cols).unwrap_or(0);
    if n == 0 || m == 0 || query.cols() != cols {
        return vec![None; m];
    }
    let inf = f64::INFINITY;
    // Rows i-2, i-1, i of D and of the match starts; the cost rows i-1, i.
    // The virtual row -1 is never stored: steps from it are written out.
    let mut d2 = vec![inf; m];
    let mut d1 = vec![inf; m];
    let mut s2 = vec![0usize; m];
    let mut s1 = vec![0usize; m];
    let mut c1 = vec![0.0; m];
    let mut first = true;
    let mut d0 = vec![inf; m];
    let mut s0 = vec![0usize; m];
    let mut c0 = vec![0.0; m];
    let mut costs = Costs::new(query, target, cols);
    for i in 0..n {
        c0.copy_from_slice(costs.row(i));
        if first {
            // From the virtual row: every match starts where it is.
            d0.copy_from_slice(&c0);
            s0.iter_mut().enumerate().for_each(|(j, s)| *s = j);
        } else {
            // Candidates (cost, start) of cell j; on equal costs the
            // earlier start wins, so a hit's range never depends on the
            // order of steps. Selects, not branches: which step wins is
            // data-dependent and unpredictable.
            let pick = |(v, s): (f64, usize), (w, t): (f64, usize)| {
                let take = w < v || (w == v && t < s);
                (if take { w } else { v }, if take { t } else { s })
            };
            // The step from (i - 2, j - 1) through (i - 1, j); row i - 2 is
            // the virtual row when i == 1 (the match starts at j).
            let third = |j: usize, c: f64| {
                if i == 1 {
                    (c1[j] + c, j)
                } else {
                    (d2[j - 1] + c1[j] + c, s2[j - 1])
                }
            };
            // Cells 0 and 1, where steps leave the grid: such a step costs
            // infinity, which never wins.
            let none = (inf, 0usize);
            if m > 0 {
                (d0[0], s0[0]) = if i == 1 { (c1[0] + c0[0], 0) } else { none };
            }
            if m > 1 {
                let c = c0[1];
                (d0[1], s0[1]) = pick((d1[0] + c, s1[0]), third(1, c));
            }
            // Every step exists from j = 2 on: the hot loop.
            for j in 2..m {
                let c = c0[j];
                let best = pick((d1[j - 1] + c, s1[j - 1]), (d1[j - 2] + c, s1[j - 2]));
                (d0[j], s0[j]) = pick(best, third(j, c));
            }
        }
        std::mem::swap(&mut d2, &mut d1);
        std::mem::swap(&mut s2, &mut s1);
        std::mem::swap(&mut d1, &mut d0);
        std::mem::swap(&mut s1, &mut s0);
        std::mem::swap(&mut c1, &mut c0);
        first = false;
    }
    (0..m)
        .map(|j| {
            let (d, s) = (d1[j], s1[j]);
            d.is_finite().then(|| (s, d / n as f64))
        })
        .collect()
}

/// The rows of `rows` (`(n, cols)` row-major, one per frame) where a
/// sequence was spliced: row `j` starts a new piece when the step into it
/// (`|r_j - r_(j-1)|^2`) is more than `ratio^2` times both the step before
/// and the step after. A recorded motion changes smoothly from frame to
/// frame, so a step that stands out from both of its neighbours is a
/// join of two recordings (or a dropped stretch), not a movement; the
/// rows are ascending.
pub fn splices(rows: &[f64], cols: usize, ratio: f64) -> Vec<usize> {
    let n = rows.len().checked_div(cols).unwrap_or(0);
    if n < 4 {
        return Vec::new();
    }
    let row = |j: usize| &rows[j * cols..(j + 1) * cols];
    let steps: Vec<f64> = (1..n).map(|j| sq_dist(row(j), row(j - 1))).collect();
    let r2 = ratio * ratio;
    // steps[k] is the step into row k + 1.
    (1..steps.len() - 1)
        .filter(|&k| steps[k] > r2 * steps[k - 1] && steps[k] > r2 * steps[k + 1])
        .map(|k| k + 1)
        .collect()
}

/// `range` (half-open frames) with each end moved to the nearest splice
/// (`splices`, ascending) within `share` of the range's length, when the
/// range keeps at least one frame: a hit found next to a splice ends on
/// it, as the moment it matched does.
pub fn snap_to_splices(range: (usize, usize), splices: &[u32], share: f64) -> (usize, usize) {
    let reach = ((range.1 - range.0) as f64 * share).floor() as usize;
    let nearest = |x: usize| {
        let from = splices.partition_point(|&s| s as usize + reach < x);
        splices[from..]
            .iter()
            .map(|&s| s as usize)
            .take_while(|&s| s <= x + reach)
            .min_by_key(|&s| s.abs_diff(x))
    };
    let start = nearest(range.0).unwrap_or(range.0);
    let end = nearest(range.1).unwrap_or(range.1);
    if end > start { (start, end) } else { range }
}

/// Up to `k` matches of `query` in `target`, best first, no two
/// overlapping by more than half of the shorter one. Ties go to the
/// earlier stretch.
pub fn best_matches(query: &Rows, target: &[f64], cols: usize, k: usize) -> Vec<SegmentMatch> {
    let mut ends: Vec<SegmentMatch> = end_costs(query, target, cols)
        .into_iter()
        .enumerate()
        .filter_map(|(j, e)| {
            e.map(|(start, distance)| SegmentMatch {
                start,
                end: j + 1,
                distance,
            })
        })
        .collect();
    ends.sort_by(|a, b| {
        a.distance
            .total_cmp(&b.distance)
            .then(a.start.cmp(&b.start))
    });
    let mut taken: Vec<SegmentMatch> = Vec::new();
    for e in ends {
        if taken.len() == k {
            break;
        }
        if !taken.iter().any(|t| t.overlaps(&e)) {
            taken.push(e);
        }
    }
    taken
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(v: &[f64]) -> Rows {
        Rows::new(v.to_vec(), 1).unwrap()
    }

    /// Every monotone path of the step pattern from any (0, s) to
    /// (n - 1, j), by exhaustive recursion: the reference for `end_costs`.
    fn brute(q: &[f64], t: &[f64], j: usize) -> Option<(usize, f64)> {
        let n = q.len();
        let c = |i: usize, j: usize| (q[i] - t[j]) * (q[i] - t[j]);
        // best(i, j) = min over paths from the virtual row ending at (i, j),
        // as (raw cost, start).
        fn best(
            i: isize,
            j: isize,
            c: &dyn Fn(usize, usize) -> f64,
            out: &mut Vec<(f64, usize)>,
            acc: f64,
        ) {
            if i == -1 {
                out.push((acc, (j + 1) as usize));
                return;
            }
            if j < 0 {
                return;
            }
            let (iu, ju) = (i as usize, j as usize);
            best(i - 1, j - 1, c, out, acc + c(iu, ju));
            if i >= 1 && j >= 2 {
                best(i - 1, j - 2, c, out, acc + c(iu, ju));
            }
            if i >= 1 {
                best(i - 2, j - 1, c, out, acc + c(iu - 1, ju) + c(iu, ju));
            }
        }
        let mut all = Vec::new();
        best(n as isize - 1, j as isize, &c, &mut all, 0.0);
        // A path from the virtual row must enter it at a real column.
        all.retain(|&(_, s)| s <= j);
        all.into_iter()
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
            .map(|(cost, s)| (s, cost / n as f64))
    }

    #[test]
    fn end_costs_equal_an_exhaustive_search_of_paths() {
        let q = [0.0, 1.0, 3.0, 2.0];
        let t = [5.0, 0.0, 0.5, 1.0, 3.5, 2.0, 2.0, 0.0, 1.0, 3.0];
        let got = end_costs(&rows(&q), &t, 1);
        for (j, g) in got.iter().enumerate() {
            let want = brute(&q, &t, j);
            match (g, want) {
                (None, None) => {}
                (Some((gs, gc)), Some((ws, wc))) => {
                    assert!((gc - wc).abs() < 1e-12, "end {j}: {gc} vs {wc}");
                    assert_eq!(*gs, ws, "end {j}");
                }
                other => panic!("end {j}: {other:?}"),
            }
        }
    }

    /// The gemm costs are the pairwise squared distances, also for rows
    /// far from the origin (where `|q|^2 + |t|^2 - 2 q.t` would cancel
    /// without the centring) and across a block boundary.
    #[test]
    fn gemm_costs_equal_the_pairwise_distances_far_from_the_origin() {
        let cols = 7;
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let n = COST_BLOCK + 5;
        let q: Vec<f64> = (0..n * cols).map(|_| 1e4 + next()).collect();
        let mut t: Vec<f64> = (0..40 * cols).map(|_| 1e4 + next()).collect();
        // Target row 5 is query row 3: their cost is exactly 0.
        t[5 * cols..6 * cols].copy_from_slice(&q[3 * cols..4 * cols]);
        let query = Rows::new(q, cols).unwrap();
        let mut costs = Costs::new(&query, &t, cols);
        for i in [0, 1, COST_BLOCK - 1, COST_BLOCK, n - 1, 3] {
            let row = costs.row(i).to_vec();
            for (j, got) in row.iter().enumerate() {
                let want = sq_dist(query.row(i), &t[j * cols..(j + 1) * cols]);
                assert!(
                    (got - want).abs() <= 1e-9 * want.max(1.0),
                    "({i}, {j}): {got} vs {want}"
                );
            }
        }
        assert_eq!(costs.row(3)[5], 0.0);
    }

    #[test]
    fn a_planted_copy_is_found_at_cost_zero_and_exact_bounds() {
        let q = [1.0, 2.0, 4.0, 7.0, 4.0];
        let mut t = vec![9.0; 6];
        t.extend(q);
        t.extend([9.0; 5]);
        let m = best_matches(&rows(&q), &t, 1, 1);
        assert_eq!(
            m,
            vec![SegmentMatch {
                start: 6,
                end: 11,
                distance: 0.0
            }]
        );
    }

    #[test]
    fn a_copy_played_at_half_speed_is_still_found() {
        let q = [0.0, 2.0, 4.0, 6.0, 8.0];
        // The same ramp, twice as many rows.
        let slow: Vec<f64> = (0..9).map(f64::from).collect();
        let mut t = vec![20.0; 4];
        t.extend(&slow);
        t.extend([20.0; 4]);
        let m = best_matches(&rows(&q), &t, 1, 1)[0];
        assert_eq!((m.start, m.end), (4, 13));
        // The in-between rows are 1 off the query's; the exhaustive search
        // agrees on the cost.
        let want = brute(&q, &t, m.end - 1).unwrap();
        assert_eq!((want.0, m.distance), (m.start, want.1));
        assert!(m.distance < 0.5, "{m:?}");
    }

    #[test]
    fn two_occurrences_give_two_hits_that_do_not_overlap() {
        let q = [0.0, 3.0, 6.0, 3.0];
        let mut t = vec![10.0; 3];
        t.extend(q);
        t.extend([10.0; 6]);
        t.extend(q.iter().map(|v| v + 0.1));
        t.extend([10.0; 2]);
        let m = best_matches(&rows(&q), &t, 1, 5);
        assert_eq!((m[0].start, m[0].end), (3, 7));
        assert_eq!((m[1].start, m[1].end), (13, 17));
        for (a, b) in m.iter().zip(m.iter().skip(1)) {
            assert!(a.distance <= b.distance);
        }
        for (i, a) in m.iter().enumerate() {
            for b in &m[i + 1..] {
                assert!(!a.overlaps(b), "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn no_match_is_shorter_than_half_the_query() {
        let q = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let t = [0.0, 5.0];
        assert!(best_matches(&rows(&q), &t, 1, 3).is_empty());
        let t = [0.0, 3.0, 5.0];
        let m = best_matches(&rows(&q), &t, 1, 3);
        assert!(m.iter().all(|m| 2 * (m.end - m.start) >= q.len()));
    }

    #[test]
    fn a_step_that_stands_out_from_both_neighbours_is_a_splice() {
        // A ramp of steps 1 with a jump of 10 into row 6, and a fast but
        // steady stretch (steps 3) that is not one.
        let mut v = vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        v.extend([15.0, 16.0, 17.0, 20.0, 23.0, 26.0, 29.0, 30.0]);
        assert_eq!(splices(&v, 1, 3.0), vec![6]);
        // Two columns: the same jump in one of them.
        let two: Vec<f64> = v.iter().flat_map(|&x| [x, 0.5]).collect();
        assert_eq!(splices(&two, 2, 3.0), vec![6]);
        assert!(splices(&v[..3], 1, 3.0).is_empty());
    }

    #[test]
    fn a_range_snaps_to_the_nearest_splice_within_its_share() {
        let s = [10, 95, 104, 300];
        // Length 100, a tenth (10 frames) each way: 10 is 2 from 12, 104
        // is 8 from 112, 95 out of reach.
        assert_eq!(snap_to_splices((12, 112), &s, 0.1), (10, 104));
        assert_eq!(snap_to_splices((12, 112), &s, 0.01), (12, 112));
        assert_eq!(snap_to_splices((40, 60), &s, 0.5), (40, 60));
        // A range that would collapse stays as it was.
        assert_eq!(snap_to_splices((100, 103), &[101], 1.0), (100, 103));
    }

    #[test]
    fn overlap_is_more_than_half_of_the_shorter() {
        assert!(!overlap_too_much((0, 10), (5, 15)));
        assert!(overlap_too_much((0, 10), (4, 15)));
        assert!(overlap_too_much((0, 100), (10, 12)));
        assert!(!overlap_too_much((0, 4), (4, 8)));
    }
}
