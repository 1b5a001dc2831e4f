//! Motion sets: groups of similar clips built from the clip-by-clip distance matrix (the
//! weighted Levenshtein distance of their motion strings). Each set later gets its own HMM,
//! and a query is answered with sets in order of likelihood.
//!
//! Owns: the grouping rule, its threshold, deduplication and merging, each set's medoid. Must
//! not: perform IO or know how the distances were made.
//!
//! **The paper's rule** (section 4): "similar motions are merged together to produce motion
//! sets; similarity is the Levenshtein distance weighted by the Euclidean distance between the
//! pose clusters' centroids; in this merging a single motion is allowed to belong to several
//! motion sets." It says no more: not what "similar" means numerically, how merging proceeds,
//! or how large a set may grow.
//!
//! **What this module does where the paper is vague.**
//! 1. Every clip `i` seeds one set: `i` and its nearest clips `j` with `d(i, j) <= threshold`,
//!    nearest first (ties by index), at most `max_size` members in all. A set is a seed's
//!    neighbourhood, not a clique: two members may be farther apart than the threshold. This
//!    is what lets a clip belong to several sets (it is in its own set and in the sets of the
//!    clips it is near), and every clip is in at least its own.
//! 2. The threshold is given ([`Threshold::Fixed`]) or derived from the data
//!    ([`Threshold::Quantile`]): the q-quantile of the clips' nearest-neighbour distances, so
//!    about a fraction q of the clips have at least one neighbour within it, whatever the
//!    scale of the distances.
//! 3. A seed whose set is smaller than `min_size` takes its nearest clips regardless of the
//!    threshold until it has `min_size` members (an isolated clip still gets a set with enough
//!    sequences to train a model on, if asked for; the default 1 leaves it alone, so outliers
//!    stay out of other clips' sets).
//! 4. Identical sets are merged (kept once). With `merge_jaccard = Some(j)`, sets whose
//!    Jaccard overlap is at least `j` are merged into their union, but only while the union
//!    fits `max_size`; this repeats until nothing merges. A set contained in another is kept:
//!    it is the tighter neighbourhood of its seed.
//! 5. Each set's medoid is the member with the smallest sum of distances to the other members
//!    (ties to the lower index). Sets come out sorted by their member lists.
//!
//! All of it is deterministic (ties by index) and independent of the thread count.

use std::collections::BTreeSet;

use rayon::prelude::*;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetError {
    #[error("max_size must be at least 1")]
    ZeroMaxSize,
    #[error("min_size ({min}) must be between 1 and max_size ({max})")]
    BadMinSize { min: usize, max: usize },
    #[error("the threshold quantile must be in [0, 1], not {q}")]
    BadQuantile { q: f64 },
    #[error("a fixed threshold must be finite and non-negative, not {d}")]
    BadThreshold { d: f64 },
    #[error("the merge Jaccard overlap must be in (0, 1], not {j}")]
    BadJaccard { j: f64 },
    #[error("a distance matrix for {n} clips needs {n}^2 entries, not {len}")]
    BadShape { n: usize, len: usize },
    #[error("the distance between clips {i} and {j} is not a finite non-negative number")]
    BadDistance { i: usize, j: usize },
    #[error("the distance matrix is not symmetric at clips {i} and {j}")]
    Asymmetric { i: usize, j: usize },
    #[error("clip {i} lists clip {j} as a neighbour: not another clip of the collection")]
    BadNeighbour { i: usize, j: usize },
    #[error("clip {i}'s neighbours are not sorted nearest first (ties by index)")]
    Unsorted { i: usize },
}

/// Which distances count as "similar".
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Threshold {
    /// The q-quantile (`0 <= q <= 1`, linear interpolation) of every clip's distance to its
    /// nearest other clip.
    Quantile(f64),
    /// A distance given directly (the string distances are normalised to `[0, 1]`).
    Fixed(f64),
}

/// How motion sets are built; [`SetParams::check`] validates once.
#[derive(Debug, Clone, PartialEq)]
pub struct SetParams {
    /// Largest number of clips in a set.
    pub max_size: usize,
    pub threshold: Threshold,
    /// Smallest number of clips in a seed's set (see the module doc, step 3).
    pub min_size: usize,
    /// Merge sets overlapping at least this much (Jaccard), when their union fits.
    pub merge_jaccard: Option<f64>,
}

impl Default for SetParams {
    fn default() -> Self {
        Self {
            max_size: 16,
            threshold: Threshold::Quantile(0.9),
            min_size: 1,
            merge_jaccard: Some(0.8),
        }
    }
}

impl SetParams {
    pub fn check(&self) -> Result<CheckedSetParams, SetError> {
        if self.max_size == 0 {
            return Err(SetError::ZeroMaxSize);
        }
        if self.min_size == 0 || self.min_size > self.max_size {
            return Err(SetError::BadMinSize {
                min: self.min_size,
                max: self.max_size,
            });
        }
        match self.threshold {
            Threshold::Quantile(q) if !(0.0..=1.0).contains(&q) => {
                return Err(SetError::BadQuantile { q });
            }
            Threshold::Fixed(d) if !(d.is_finite() && d >= 0.0) => {
                return Err(SetError::BadThreshold { d });
            }
            _ => {}
        }
        if let Some(j) = self.merge_jaccard
            && !(j > 0.0 && j <= 1.0)
        {
            return Err(SetError::BadJaccard { j });
        }
        Ok(CheckedSetParams {
            max_size: self.max_size,
            threshold: self.threshold,
            min_size: self.min_size,
            merge_jaccard: self.merge_jaccard,
        })
    }
}

/// Validated [`SetParams`]: `1 <= min_size <= max_size`, a quantile in `[0, 1]` or a finite
/// non-negative distance, a Jaccard overlap in `(0, 1]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedSetParams {
    max_size: usize,
    threshold: Threshold,
    min_size: usize,
    merge_jaccard: Option<f64>,
}

impl CheckedSetParams {
    pub fn max_size(&self) -> usize {
        self.max_size
    }
    pub fn threshold(&self) -> Threshold {
        self.threshold
    }
    pub fn min_size(&self) -> usize {
        self.min_size
    }
    pub fn merge_jaccard(&self) -> Option<f64> {
        self.merge_jaccard
    }
}

/// A group of similar clips.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct MotionSet {
    /// Clip indices, ascending, distinct, non-empty.
    pub members: Vec<usize>,
    /// The member with the smallest sum of distances to the other members.
    pub medoid: usize,
}

/// Builds the motion sets of `n` clips from their `(n, n)` row-major distance matrix `dist`
/// (symmetric up to rounding, finite, non-negative; the diagonal is ignored). Every clip is in
/// at least one set; no two sets are equal; none has more than `max_size` members.
pub fn build_sets(
    dist: &[f64],
    n: usize,
    params: &CheckedSetParams,
) -> Result<Vec<MotionSet>, SetError> {
    let d = Distances::new(dist, n)?;
    Ok(sets_from(&d, n, params))
}

/// Each clip's nearest other clips, as a build finds them without the full matrix:
/// `(distance, clip)` nearest first, ties by index, the seed itself left out.
pub type Neighbours = Vec<Vec<(f64, usize)>>;

/// [`build_sets`] from each clip's nearest neighbours instead of the full matrix, with
/// `pair(i, j)` for the distances a medoid needs between members. Each list must hold at
/// least the `max_size - 1` (and `min_size - 1`) nearest clips, nearest first; when each is
/// the true head of its row of the matrix, the sets are exactly those of [`build_sets`]
/// (the quantile threshold needs only each clip's nearest distance, a seed's set only its
/// nearest clips, and merging only the sets). A shorter list is taken as all there is.
pub fn build_sets_from_neighbours(
    neighbours: &[Vec<(f64, usize)>],
    params: &CheckedSetParams,
    pair: &(dyn Fn(usize, usize) -> f64 + Sync),
) -> Result<Vec<MotionSet>, SetError> {
    let n = neighbours.len();
    for (i, list) in neighbours.iter().enumerate() {
        for &(d, j) in list {
            if j >= n || j == i {
                return Err(SetError::BadNeighbour { i, j });
            }
            if !(d.is_finite() && d >= 0.0) {
                return Err(SetError::BadDistance { i, j });
            }
        }
        let sorted = list
            .windows(2)
            .all(|w| w[0].0.total_cmp(&w[1].0).then(w[0].1.cmp(&w[1].1)).is_lt());
        if !sorted {
            return Err(SetError::Unsorted { i });
        }
    }
    let d = Sparse { neighbours, pair };
    Ok(sets_from(&d, n, params))
}

/// What the grouping rule needs to know of the distances.
trait Source: Sync {
    /// Each clip's distance to its nearest other clip; empty for a single clip.
    fn nearest_neighbour_distances(&self) -> Vec<f64>;
    /// The seed's set: the seed and its nearest clips within `threshold` (at least
    /// `min_size`, at most `max_size` members in all), ascending.
    fn neighbourhood(&self, seed: usize, threshold: f64, params: &CheckedSetParams) -> Vec<usize>;
    fn get(&self, i: usize, j: usize) -> f64;

    /// The member with the smallest sum of distances to the others; ties to the lower index.
    fn medoid(&self, members: &[usize]) -> usize {
        let mut best = members.first().copied().unwrap_or(0);
        let mut best_sum = f64::INFINITY;
        for &m in members {
            let sum: f64 = members.iter().map(|&o| self.get(m, o)).sum();
            if sum < best_sum {
                best_sum = sum;
                best = m;
            }
        }
        best
    }
}

/// How many of a seed's sorted neighbours join its set.
fn take_count(within: usize, available: usize, params: &CheckedSetParams) -> usize {
    within
        .min(params.max_size - 1)
        .max(params.min_size - 1)
        .min(available)
}

fn sets_from(d: &dyn Source, n: usize, params: &CheckedSetParams) -> Vec<MotionSet> {
    if n == 0 {
        return Vec::new();
    }
    let threshold = match params.threshold {
        Threshold::Fixed(t) => t,
        Threshold::Quantile(q) => quantile(&d.nearest_neighbour_distances(), q),
    };

    let mut sets: Vec<Vec<usize>> = (0..n)
        .into_par_iter()
        .map(|seed| d.neighbourhood(seed, threshold, params))
        .collect();
    sets.sort_unstable();
    sets.dedup();
    if let Some(j) = params.merge_jaccard {
        sets = merge_overlapping(sets, j, params.max_size, n);
    }

    sets.into_par_iter()
        .map(|members| {
            let medoid = d.medoid(&members);
            MotionSet { members, medoid }
        })
        .collect()
}

/// Neighbour lists and a pair distance: the sets of a large collection.
struct Sparse<'a> {
    neighbours: &'a [Vec<(f64, usize)>],
    pair: &'a (dyn Fn(usize, usize) -> f64 + Sync),
}

impl Source for Sparse<'_> {
    fn nearest_neighbour_distances(&self) -> Vec<f64> {
        if self.neighbours.len() < 2 {
            return Vec::new();
        }
        self.neighbours
            .iter()
            .map(|l| l.first().map_or(f64::INFINITY, |x| x.0))
            .collect()
    }

    fn neighbourhood(&self, seed: usize, threshold: f64, params: &CheckedSetParams) -> Vec<usize> {
        let list = &self.neighbours[seed];
        let within = list.iter().take_while(|(d, _)| *d <= threshold).count();
        let take = take_count(within, list.len(), params);
        let mut members: Vec<usize> = list.iter().take(take).map(|&(_, j)| j).collect();
        members.push(seed);
        members.sort_unstable();
        members
    }

    fn get(&self, i: usize, j: usize) -> f64 {
        if i == j {
            return 0.0;
        }
        // Symmetric by construction, whatever `pair` does with the order.
        let (a, b) = if i < j { (i, j) } else { (j, i) };
        (self.pair)(a, b)
    }
}

/// A validated distance matrix; `get` reads the upper triangle for both orders, so any
/// rounding asymmetry the input had cannot make `d(i, j)` and `d(j, i)` disagree here.
struct Distances<'a> {
    dist: &'a [f64],
    n: usize,
}

impl<'a> Distances<'a> {
    fn new(dist: &'a [f64], n: usize) -> Result<Self, SetError> {
        if n.checked_mul(n) != Some(dist.len()) {
            return Err(SetError::BadShape { n, len: dist.len() });
        }
        for i in 0..n {
            for j in (i + 1)..n {
                let (a, b) = (dist[i * n + j], dist[j * n + i]);
                if !(a.is_finite() && a >= 0.0) {
                    return Err(SetError::BadDistance { i, j });
                }
                if !(b.is_finite() && b >= 0.0) {
                    return Err(SetError::BadDistance { i: j, j: i });
                }
                if (a - b).abs() > 1e-9 * a.max(b).max(1.0) {
                    return Err(SetError::Asymmetric { i, j });
                }
            }
        }
        Ok(Self { dist, n })
    }
}

impl Source for Distances<'_> {
    fn get(&self, i: usize, j: usize) -> f64 {
        if i == j {
            0.0
        } else {
            let (a, b) = if i < j { (i, j) } else { (j, i) };
            self.dist[a * self.n + b]
        }
    }

    fn nearest_neighbour_distances(&self) -> Vec<f64> {
        if self.n < 2 {
            return Vec::new();
        }
        (0..self.n)
            .map(|i| {
                (0..self.n)
                    .filter(|&j| j != i)
                    .map(|j| self.get(i, j))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    fn neighbourhood(&self, seed: usize, threshold: f64, params: &CheckedSetParams) -> Vec<usize> {
        let mut others: Vec<(f64, usize)> = (0..self.n)
            .filter(|&j| j != seed)
            .map(|j| (self.get(seed, j), j))
            .collect();
        let within = others.iter().filter(|(d, _)| *d <= threshold).count();
        let take = take_count(within, others.len(), params);
        // Nearest first by (distance, index): within-threshold clips all come before the rest.
        let by_distance =
            |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if take < others.len() && take > 0 {
            others.select_nth_unstable_by(take - 1, by_distance);
        }
        let mut members: Vec<usize> = others.iter().take(take).map(|&(_, j)| j).collect();
        members.push(seed);
        members.sort_unstable();
        members
    }
}

/// The q-quantile of `values` with linear interpolation between order statistics; 0 when
/// there are none.
pub(crate) fn quantile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_unstable_by(f64::total_cmp);
    let Some(last) = sorted.len().checked_sub(1) else {
        return 0.0;
    };
    // Counts of clips are far below 2^53: the conversions are exact.
    let pos = q * last as f64;
    let lo = pos.floor();
    let frac = pos - lo;
    let lo = (lo as usize).min(last);
    let hi = (lo + 1).min(last);
    sorted[lo] + frac * (sorted[hi] - sorted[lo])
}

fn jaccard(a: &[usize], b: &[usize]) -> (f64, usize) {
    // Both sorted: a linear merge counts the intersection.
    let (mut i, mut j, mut common) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                common += 1;
                i += 1;
                j += 1;
            }
        }
    }
    let union = a.len() + b.len() - common;
    // Sets are never both empty, so the union is positive; sizes are far below 2^53.
    (common as f64 / union as f64, union)
}

/// Greedy merging of sets whose Jaccard overlap is at least `min_jaccard` and whose union
/// fits `max_size`, repeated until a pass merges nothing. Each pass visits the sets largest
/// first (then by member list) and merges each into the first earlier kept set (in kept
/// order) that qualifies. Every merge removes a set, so there are at most `len` passes.
fn merge_overlapping(
    mut sets: Vec<Vec<usize>>,
    min_jaccard: f64,
    max_size: usize,
    n: usize,
) -> Vec<Vec<usize>> {
    loop {
        sets.sort_unstable_by(|a, b| b.len().cmp(&a.len()).then_with(|| a.cmp(b)));
        let before = sets.len();
        let mut kept: Vec<Vec<usize>> = Vec::with_capacity(sets.len());
        // For each clip, the kept sets it belongs to (ascending), to find overlapping ones.
        let mut holding: Vec<Vec<usize>> = vec![Vec::new(); n];
        for set in sets {
            let candidates: BTreeSet<usize> = set
                .iter()
                .flat_map(|&m| holding[m].iter().copied())
                .collect();
            let target = candidates.into_iter().find(|&c| {
                let (j, union) = jaccard(&kept[c], &set);
                j >= min_jaccard && union <= max_size
            });
            match target {
                Some(c) => {
                    let merged: BTreeSet<usize> = kept[c].iter().chain(&set).copied().collect();
                    for &m in &merged {
                        if !holding[m].contains(&c) {
                            holding[m].push(c);
                            holding[m].sort_unstable();
                        }
                    }
                    kept[c] = merged.into_iter().collect();
                }
                None => {
                    let id = kept.len();
                    for &m in &set {
                        holding[m].push(id);
                    }
                    kept.push(set);
                }
            }
        }
        kept.sort_unstable();
        kept.dedup();
        sets = kept;
        if sets.len() == before {
            return sets;
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn params(
        max_size: usize,
        threshold: Threshold,
        min_size: usize,
        merge: Option<f64>,
    ) -> CheckedSetParams {
        SetParams {
            max_size,
            threshold,
            min_size,
            merge_jaccard: merge,
        }
        .check()
        .unwrap()
    }

    /// A symmetric `(n, n)` matrix from a function of the unordered pair.
    fn matrix(n: usize, mut f: impl FnMut(usize, usize) -> f64) -> Vec<f64> {
        let mut m = vec![0.0; n * n];
        for i in 0..n {
            for j in (i + 1)..n {
                let v = f(i, j);
                m[i * n + j] = v;
                m[j * n + i] = v;
            }
        }
        m
    }

    fn random_matrix(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        matrix(n, |_, _| rng.r#gen::<f64>())
    }

    /// Groups of the given sizes: within-group distances near 0.1, between near 0.8.
    fn planted(sizes: &[usize], noise: f64, seed: u64) -> (Vec<f64>, Vec<Vec<usize>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut group = Vec::new();
        let mut groups = Vec::new();
        for (g, &s) in sizes.iter().enumerate() {
            groups.push((group.len()..group.len() + s).collect::<Vec<_>>());
            group.extend(std::iter::repeat_n(g, s));
        }
        let m = matrix(group.len(), |i, j| {
            let base = if group[i] == group[j] { 0.1 } else { 0.8 };
            base + noise * rng.r#gen::<f64>()
        });
        (m, groups)
    }

    fn members(sets: &[MotionSet]) -> Vec<Vec<usize>> {
        sets.iter().map(|s| s.members.clone()).collect()
    }

    #[test]
    fn every_clip_is_in_at_least_one_set_and_sizes_are_bounded() {
        for seed in 0..20 {
            let n = 5 + seed as usize * 3;
            let dist = random_matrix(n, seed);
            for p in [
                params(4, Threshold::Quantile(0.5), 1, None),
                params(6, Threshold::Quantile(1.0), 3, Some(0.5)),
                params(1, Threshold::Fixed(0.9), 1, Some(0.9)),
                params(10, Threshold::Fixed(0.0), 10, None),
            ] {
                let sets = build_sets(&dist, n, &p).unwrap();
                let mut covered = vec![false; n];
                for s in &sets {
                    assert!(!s.members.is_empty() && s.members.len() <= p.max_size());
                    assert!(s.members.windows(2).all(|w| w[0] < w[1]));
                    assert!(s.members.contains(&s.medoid));
                    for &m in &s.members {
                        covered[m] = true;
                    }
                }
                assert!(covered.iter().all(|&c| c), "n={n} {p:?}");
                // Without merging, every seed's set has at least min_size members.
                if p.merge_jaccard().is_none() {
                    assert!(sets.iter().all(|s| s.members.len() >= p.min_size().min(n)));
                }
            }
        }
    }

    #[test]
    fn identical_sets_are_kept_once() {
        // Constant blocks: every clip of a group seeds the very same set.
        let (dist, groups) = planted(&[4, 4, 4], 0.0, 1);
        let sets = build_sets(&dist, 12, &params(10, Threshold::Fixed(0.2), 1, None)).unwrap();
        assert_eq!(members(&sets), groups);
        let mut unique = members(&sets);
        unique.dedup();
        assert_eq!(unique.len(), sets.len());
    }

    #[test]
    fn planted_groups_in_a_block_diagonal_matrix_come_out_as_the_groups() {
        let (dist, groups) = planted(&[3, 5, 4, 6, 2], 0.05, 2);
        let n = 20;
        let sets = build_sets(&dist, n, &params(8, Threshold::Fixed(0.3), 1, None)).unwrap();
        assert_eq!(members(&sets), groups);
        // The data-derived threshold finds them too when the blocks are uniform.
        let (flat, groups) = planted(&[3, 5, 4, 6, 2], 0.0, 2);
        let sets = build_sets(&flat, n, &params(8, Threshold::Quantile(0.5), 1, None)).unwrap();
        assert_eq!(members(&sets), groups);
    }

    #[test]
    fn a_clip_between_two_others_belongs_to_several_sets() {
        // 0 - 1 - 2 in a chain (0.2 apart, 0 and 2 are 0.9 apart); 3 and 4 far from all.
        let near = [(0, 1), (1, 2)];
        let dist = matrix(5, |i, j| if near.contains(&(i, j)) { 0.2 } else { 0.9 });
        let sets = build_sets(&dist, 5, &params(5, Threshold::Fixed(0.3), 1, Some(0.8))).unwrap();
        assert_eq!(
            members(&sets),
            vec![vec![0, 1], vec![0, 1, 2], vec![1, 2], vec![3], vec![4]]
        );
        assert_eq!(sets.iter().filter(|s| s.members.contains(&1)).count(), 3);
        assert_eq!(sets[1].medoid, 1);
    }

    #[test]
    fn highly_overlapping_sets_merge_only_while_the_union_fits() {
        // Clips 0..=4 are all close; clip 5 is close to 4 only, so seed 4's and seed 5's
        // sets differ from the others'. Jaccard {0..4} vs {0..5} is 5/6.
        let dist = matrix(6, |i, j| if j <= 4 || (i, j) == (4, 5) { 0.1 } else { 0.9 });
        let unmerged = build_sets(&dist, 6, &params(6, Threshold::Fixed(0.2), 1, None)).unwrap();
        assert_eq!(
            members(&unmerged),
            vec![vec![0, 1, 2, 3, 4], vec![0, 1, 2, 3, 4, 5], vec![4, 5]]
        );
        let merged = build_sets(&dist, 6, &params(6, Threshold::Fixed(0.2), 1, Some(0.8))).unwrap();
        assert_eq!(members(&merged), vec![vec![0, 1, 2, 3, 4, 5], vec![4, 5]]);
        // With max_size 5, seed 4's set is capped to its nearest (0..=3 by index among ties)
        // and no union of six may form.
        let capped = build_sets(&dist, 6, &params(5, Threshold::Fixed(0.2), 1, Some(0.5))).unwrap();
        assert!(capped.iter().all(|s| s.members.len() <= 5));
    }

    #[test]
    fn a_full_set_keeps_the_nearest_clips_and_min_size_reaches_past_the_threshold() {
        // Clip 0's distances grow with the index; everything else is far apart.
        let dist = matrix(8, |i, j| if i == 0 { 0.1 * j as f64 } else { 5.0 });
        let sets = build_sets(&dist, 8, &params(3, Threshold::Fixed(1.0), 1, None)).unwrap();
        assert!(members(&sets).contains(&vec![0, 1, 2]));
        let lonely = build_sets(&dist, 8, &params(3, Threshold::Fixed(0.0), 3, None)).unwrap();
        // Clip 7's own set: itself and its two nearest, clips 0 (0.7) and 1 (5.0, lowest index).
        assert!(members(&lonely).contains(&vec![0, 1, 7]));
    }

    #[test]
    fn the_medoid_has_the_smallest_distance_sum_with_ties_to_the_lower_index() {
        let dist = matrix(3, |i, j| match (i, j) {
            (0, 1) => 0.3,
            (0, 2) => 0.3,
            _ => 0.1,
        });
        let d = Distances::new(&dist, 3).unwrap();
        assert_eq!(d.medoid(&[0, 1, 2]), 1); // sums 0.6, 0.4, 0.4
        assert_eq!(d.medoid(&[2]), 2);
    }

    #[test]
    fn sets_are_deterministic_and_independent_of_the_thread_count() {
        let dist = random_matrix(200, 9);
        let p = SetParams::default().check().unwrap();
        let sets = build_sets(&dist, 200, &p).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        assert_eq!(pool.install(|| build_sets(&dist, 200, &p).unwrap()), sets);
        assert_eq!(build_sets(&dist, 200, &p).unwrap(), sets);
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.0), 1.0);
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 1.0), 3.0);
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.75), 2.5);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }

    #[test]
    fn bad_parameters_and_bad_matrices_are_errors() {
        let p = |max_size, threshold, min_size, merge_jaccard| {
            SetParams {
                max_size,
                threshold,
                min_size,
                merge_jaccard,
            }
            .check()
        };
        assert_eq!(
            p(0, Threshold::Fixed(0.1), 1, None),
            Err(SetError::ZeroMaxSize)
        );
        assert_eq!(
            p(3, Threshold::Fixed(0.1), 4, None),
            Err(SetError::BadMinSize { min: 4, max: 3 })
        );
        assert_eq!(
            p(3, Threshold::Fixed(0.1), 0, None),
            Err(SetError::BadMinSize { min: 0, max: 3 })
        );
        assert!(p(3, Threshold::Quantile(1.5), 1, None).is_err());
        assert!(p(3, Threshold::Fixed(f64::NAN), 1, None).is_err());
        assert!(p(3, Threshold::Fixed(0.1), 1, Some(0.0)).is_err());
        let ok = params(3, Threshold::Fixed(0.1), 1, None);
        assert_eq!(
            build_sets(&[0.0; 5], 2, &ok),
            Err(SetError::BadShape { n: 2, len: 5 })
        );
        assert_eq!(
            build_sets(&[0.0, -1.0, -1.0, 0.0], 2, &ok),
            Err(SetError::BadDistance { i: 0, j: 1 })
        );
        assert_eq!(
            build_sets(&[0.0, 0.1, 0.5, 0.0], 2, &ok),
            Err(SetError::Asymmetric { i: 0, j: 1 })
        );
        assert_eq!(build_sets(&[], 0, &ok), Ok(Vec::new()));
        let one = build_sets(&[0.0], 1, &params(3, Threshold::Quantile(0.5), 2, None)).unwrap();
        assert_eq!(
            one,
            vec![MotionSet {
                members: vec![0],
                medoid: 0
            }]
        );
    }

    /// Each row's nearest `keep` other clips, as the sparse builder takes them.
    fn heads(dist: &[f64], n: usize, keep: usize) -> Neighbours {
        (0..n)
            .map(|i| {
                let mut row: Vec<(f64, usize)> = (0..n)
                    .filter(|&j| j != i)
                    .map(|j| (dist[i.min(j) * n + i.max(j)], j))
                    .collect();
                row.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                row.truncate(keep);
                row
            })
            .collect()
    }

    #[test]
    fn sets_from_the_true_nearest_neighbours_equal_the_sets_from_the_full_matrix() {
        for (seed, n, max_size, min_size, merge) in [
            (1, 60, 8, 1, Some(0.8)),
            (2, 90, 16, 1, Some(0.5)),
            (3, 40, 5, 3, None),
            (4, 120, 16, 1, Some(0.8)),
        ] {
            let dist = random_matrix(n, seed);
            for threshold in [
                Threshold::Quantile(0.9),
                Threshold::Quantile(0.3),
                Threshold::Fixed(0.4),
            ] {
                let p = params(max_size, threshold, min_size, merge);
                let full = build_sets(&dist, n, &p).unwrap();
                let pair = |i: usize, j: usize| dist[i * n + j];
                // Exactly the heads the rule needs, and longer lists: the same sets.
                for keep in [max_size.max(min_size) - 1, max_size + 7, n] {
                    let sparse =
                        build_sets_from_neighbours(&heads(&dist, n, keep), &p, &pair).unwrap();
                    assert_eq!(sparse, full, "seed {seed}, keep {keep}, {threshold:?}");
                }
            }
        }
    }

    #[test]
    fn neighbour_lists_must_be_sorted_and_name_other_clips() {
        let p = params(4, Threshold::Quantile(0.5), 1, None);
        let pair = |_: usize, _: usize| 0.5;
        assert_eq!(
            build_sets_from_neighbours(&[vec![(0.2, 1)], vec![(0.2, 1)]], &p, &pair),
            Err(SetError::BadNeighbour { i: 1, j: 1 })
        );
        assert_eq!(
            build_sets_from_neighbours(&[vec![(0.3, 1), (0.2, 2)], vec![], vec![]], &p, &pair),
            Err(SetError::Unsorted { i: 0 })
        );
        assert_eq!(
            build_sets_from_neighbours(&[vec![(f64::NAN, 1)], vec![]], &p, &pair),
            Err(SetError::BadDistance { i: 0, j: 1 })
        );
    }
}
