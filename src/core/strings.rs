//! Motion strings and the weighted Levenshtein distance between them (the paper's section 4).
//!
//! Owns: turning a clip's per-frame pose-cluster labels into a motion string, the edit costs
//! derived from the cluster centres, and the clip-by-clip distance matrix. Must not: perform
//! IO, or know how labels or centres were made.
//!
//! **Motion string.** The sequence of pose clusters a clip passes through, run-length
//! collapsed: `AAAABCC` becomes `ABC`. Runs shorter than `min_run` frames are not symbols: a
//! one-frame visit to a neighbouring cluster is boundary flicker, not a pose the motion passed
//! through. Such a run is dropped, its frames are credited to the kept run before it (after
//! it at the clip's start) so the run lengths still add up to the clip's frames, and kept runs
//! that become adjacent with the same label merge (`AABAA` with `min_run = 2` is `A`). A clip
//! whose runs are all short is its longest run's label (the first, on ties), so every
//! non-empty clip has a non-empty string.
//!
//! **Costs.** Substituting symbol `a` by `b` costs the Euclidean distance between the centres
//! of clusters `a` and `b` (0 when equal), as in the paper. The paper leaves insertion and
//! deletion open; the default here ([`IndelRule::HalfLargestSubstitution`]) is half the
//! largest centre distance. That is the smallest constant for which every substitution costs
//! at most a deletion plus an insertion: so the DP never replaces a substitution by delete +
//! insert and the Euclidean weighting of substitutions is never cut off, while substituting
//! near clusters stays far cheaper than delete + insert. With it the costs on the alphabet
//! plus the empty symbol form a metric, hence so does the raw edit cost ([`edit_cost`]).
//!
//! **Normalisation.** [`weighted_levenshtein`] divides the edit cost by `(len a + len b) *
//! indel`, the cost of deleting one string and inserting the other, which is always an
//! admissible edit; so the value lies in `[0, 1]` whatever the rule (1 for an empty string
//! against a non-empty one, 0 for equal strings) and short and long clips are comparable.
//! The normalised value is not a metric in general (no triangle inequality).

use rayon::prelude::*;

use crate::core::matrix::{Rows, sq_dist};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StringError {
    #[error("min_run must be at least 1 frame")]
    ZeroMinRun,
    #[error("label {label} does not fit a motion-string symbol")]
    LabelTooLarge { label: usize },
    #[error("a clip of {frames} frames is too long for a motion string")]
    TooManyFrames { frames: usize },
    #[error("the cost model needs at least one cluster centre")]
    NoCentres,
    #[error("cluster centre {index} has a non-finite coordinate")]
    NonFiniteCentre { index: usize },
    #[error("the insertion/deletion cost must be finite and positive, not {value}")]
    BadIndel { value: f64 },
    #[error(
        "the substitution matrix must be k x k, symmetric, finite, non-negative, zero on the diagonal"
    )]
    BadSubstitutions,
    #[error("there is no motion string {index}")]
    NoString { index: usize },
    #[error("symbol {symbol} of motion string {string} is not one of the model's {k} clusters")]
    SymbolOutOfRange {
        string: usize,
        symbol: u32,
        k: usize,
    },
}

/// How motion strings are made from labels.
#[derive(Debug, Clone, PartialEq)]
pub struct StringParams {
    /// Runs shorter than this many frames are absorbed (see the module doc). 1 keeps every
    /// run; the default, 2, drops one-frame flickers (1/30 s at the Bandai data's 30 fps).
    pub min_run: usize,
}

impl Default for StringParams {
    fn default() -> Self {
        Self { min_run: 2 }
    }
}

impl StringParams {
    pub fn check(&self) -> Result<CheckedStringParams, StringError> {
        if self.min_run == 0 {
            return Err(StringError::ZeroMinRun);
        }
        Ok(CheckedStringParams {
            min_run: self.min_run,
        })
    }
}

/// Validated [`StringParams`]: `min_run >= 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedStringParams {
    min_run: usize,
}

impl CheckedStringParams {
    pub fn min_run(&self) -> usize {
        self.min_run
    }
}

/// A clip's motion string. Invariant: no two adjacent symbols are equal, every run has at
/// least one frame, and `symbols()` is `runs()`'s labels.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct MotionString {
    symbols: Vec<u32>,
    frames: Vec<u32>,
    runs: Vec<(u32, u32)>,
}

impl MotionString {
    /// The motion string of a clip with per-frame cluster `labels`; empty labels give the
    /// empty string.
    pub fn from_labels(
        labels: &[usize],
        params: &CheckedStringParams,
    ) -> Result<Self, StringError> {
        if u32::try_from(labels.len()).is_err() {
            return Err(StringError::TooManyFrames {
                frames: labels.len(),
            });
        }
        // Raw runs (label, frames); frames fit u32 because the whole clip does.
        let mut raw: Vec<(usize, u32)> = Vec::new();
        for &label in labels {
            match raw.last_mut() {
                Some((l, f)) if *l == label => *f += 1,
                _ => raw.push((label, 1)),
            }
        }
        let symbol =
            |label: usize| u32::try_from(label).map_err(|_| StringError::LabelTooLarge { label });

        let long_enough = |frames: u32| usize::try_from(frames).is_ok_and(|f| f >= params.min_run);
        // Only the labels of kept runs (or of the one run kept when none
        // is long enough) must fit a symbol.
        let mut raw32 = Vec::with_capacity(raw.len());
        for &(label, frames) in &raw {
            let s = if long_enough(frames) {
                symbol(label)?
            } else {
                0
            };
            raw32.push((s, frames));
        }
        let mut runs = keep_long_runs(&raw32, long_enough);
        if runs.is_empty()
            && let Some(&(label, _)) = raw.iter().rev().max_by_key(|(_, frames)| *frames)
        {
            // `rev()` so that max_by_key, which keeps the last maximum, picks the first run.
            let frames = raw.iter().map(|r| r.1).sum();
            runs.push((symbol(label)?, frames));
        }
        Ok(Self::from_runs(runs))
    }

    /// The string as `from_labels` with `min_run` would have made it from
    /// the same labels, for a string made with a smaller one: runs shorter
    /// than `min_run` fold into the run before them (the first kept run,
    /// for those at the start).
    pub fn coarsened(&self, min_run: usize) -> Self {
        let mut runs = keep_long_runs(&self.runs, |f| {
            usize::try_from(f).is_ok_and(|f| f >= min_run)
        });
        if runs.is_empty()
            && let Some(&(s, _)) = self.runs.iter().rev().max_by_key(|(_, f)| *f)
        {
            // No run long enough: the first longest one holds every frame.
            runs.push((s, self.frames.iter().sum()));
        }
        Self::from_runs(runs)
    }

    /// A motion string with the given symbols, one frame each; adjacent equal symbols merge.
    pub fn from_symbols(symbols: &[u32]) -> Self {
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for &s in symbols {
            match runs.last_mut() {
                Some((l, f)) if *l == s => *f = f.saturating_add(1),
                _ => runs.push((s, 1)),
            }
        }
        Self::from_runs(runs)
    }

    fn from_runs(runs: Vec<(u32, u32)>) -> Self {
        let symbols = runs.iter().map(|r| r.0).collect();
        let frames = runs.iter().map(|r| r.1).collect();
        Self {
            symbols,
            frames,
            runs,
        }
    }

    /// The cluster labels, one per symbol.
    pub fn symbols(&self) -> &[u32] {
        &self.symbols
    }

    /// Frames spent in each symbol, in order.
    pub fn frames(&self) -> &[u32] {
        &self.frames
    }

    /// `(label, frames)` per symbol, for duration weighting.
    pub fn runs(&self) -> &[(u32, u32)] {
        &self.runs
    }

    pub fn len(&self) -> usize {
        self.symbols.len()
    }

    pub fn is_empty(&self) -> bool {
        self.symbols.is_empty()
    }
}

/// How the insertion/deletion cost is derived from the centres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IndelRule {
    /// Half the largest distance between two centres (the default; see the module doc).
    HalfLargestSubstitution,
    /// The mean distance over all pairs of distinct centres: substitutions between clusters
    /// farther apart than twice the mean are then cut off at delete + insert.
    MeanSubstitution,
    /// A given value, finite and positive.
    Fixed(f64),
}

/// Edit costs over the `k` cluster symbols: a `(k, k)` substitution matrix and one
/// insertion/deletion cost. Invariant: the matrix is symmetric, finite, non-negative, zero on
/// the diagonal; `indel` is finite and positive.
#[derive(Debug, Clone, PartialEq)]
pub struct CostModel {
    k: usize,
    /// `(k, k)` row-major.
    sub: Vec<f64>,
    indel: f64,
}

impl CostModel {
    /// Costs from cluster centres `(k, dims)` with the default [`IndelRule`].
    pub fn new(centres: &Rows) -> Result<Self, StringError> {
        Self::with_indel(centres, IndelRule::HalfLargestSubstitution)
    }

    /// Costs from cluster centres `(k, dims)`. When all centres coincide (`k = 1`) the
    /// derived rules have nothing to measure and fall back to an indel cost of 1, which only
    /// sets the scale: the normalised distance does not depend on it.
    pub fn with_indel(centres: &Rows, rule: IndelRule) -> Result<Self, StringError> {
        let k = centres.rows();
        if k == 0 {
            return Err(StringError::NoCentres);
        }
        if let Some(index) = centres
            .iter()
            .position(|c| c.iter().any(|v| !v.is_finite()))
        {
            return Err(StringError::NonFiniteCentre { index });
        }
        let mut sub = vec![0.0; k * k];
        for a in 0..k {
            for b in (a + 1)..k {
                // Mirrored rather than recomputed, so the matrix is exactly symmetric.
                let d = sq_dist(centres.row(a), centres.row(b)).sqrt();
                sub[a * k + b] = d;
                sub[b * k + a] = d;
            }
        }
        let pairs = (0..k).flat_map(|a| ((a + 1)..k).map(move |b| (a, b)));
        let indel = match rule {
            IndelRule::HalfLargestSubstitution => {
                0.5 * pairs.map(|(a, b)| sub[a * k + b]).fold(0.0, f64::max)
            }
            IndelRule::MeanSubstitution => {
                let (sum, count) =
                    pairs.fold((0.0, 0.0), |(s, c), (a, b)| (s + sub[a * k + b], c + 1.0));
                if count > 0.0 { sum / count } else { 0.0 }
            }
            IndelRule::Fixed(value) => {
                if !(value.is_finite() && value > 0.0) {
                    return Err(StringError::BadIndel { value });
                }
                value
            }
        };
        let indel = if indel > 0.0 { indel } else { 1.0 };
        Ok(Self { k, sub, indel })
    }

    /// Costs from an explicit `(k, k)` substitution matrix, e.g. one made by hand.
    pub fn from_matrix(sub: Vec<f64>, k: usize, indel: f64) -> Result<Self, StringError> {
        if k == 0 {
            return Err(StringError::NoCentres);
        }
        if !(indel.is_finite() && indel > 0.0) {
            return Err(StringError::BadIndel { value: indel });
        }
        let valid = sub.len() == k * k
            && (0..k).all(|a| {
                sub[a * k + a] == 0.0
                    && (0..k).all(|b| {
                        let v = sub[a * k + b];
                        v.is_finite() && v >= 0.0 && v == sub[b * k + a]
                    })
            });
        if !valid {
            return Err(StringError::BadSubstitutions);
        }
        Ok(Self { k, sub, indel })
    }

    /// Number of cluster symbols.
    pub fn k(&self) -> usize {
        self.k
    }

    /// The insertion/deletion cost.
    pub fn indel(&self) -> f64 {
        self.indel
    }

    /// The cost of substituting `a` by `b`, `None` when either is not a symbol of the model.
    pub fn substitution(&self, a: u32, b: u32) -> Option<f64> {
        let (a, b) = (usize::try_from(a).ok()?, usize::try_from(b).ok()?);
        if a < self.k && b < self.k {
            self.sub.get(a * self.k + b).copied()
        } else {
            None
        }
    }

    fn check(&self, string: usize, s: &MotionString) -> Result<(), StringError> {
        match s
            .symbols
            .iter()
            .find(|&&x| usize::try_from(x).map_or(true, |x| x >= self.k))
        {
            Some(&symbol) => Err(StringError::SymbolOutOfRange {
                string,
                symbol,
                k: self.k,
            }),
            None => Ok(()),
        }
    }
}

/// The raw weighted edit cost: the cheapest sequence of substitutions (Euclidean distance of
/// the centres), insertions and deletions (`model.indel()`) turning `a` into `b`. A metric
/// when the substitutions are one and `indel >= max substitution / 2` (the default rule).
pub fn edit_cost(
    a: &MotionString,
    b: &MotionString,
    model: &CostModel,
) -> Result<f64, StringError> {
    model.check(0, a)?;
    model.check(1, b)?;
    let mut buffers = (Vec::new(), Vec::new());
    Ok(edit_cost_checked(
        &a.symbols,
        &b.symbols,
        model,
        &mut buffers,
    ))
}

/// The weighted Levenshtein distance normalised to `[0, 1]`: [`edit_cost`] divided by
/// `(len a + len b) * indel`; 0 for two empty strings.
pub fn weighted_levenshtein(
    a: &MotionString,
    b: &MotionString,
    model: &CostModel,
) -> Result<f64, StringError> {
    let edit = edit_cost(a, b, model)?;
    Ok(normalise(edit, a.len(), b.len(), model.indel))
}

/// `(n, n)` row-major matrix of [`weighted_levenshtein`] between all pairs of `strings`,
/// symmetric with a zero diagonal. Each unordered pair is computed once, rows in parallel;
/// the entries do not depend on the thread count.
pub fn distance_matrix(
    strings: &[MotionString],
    model: &CostModel,
) -> Result<Vec<f64>, StringError> {
    for (i, s) in strings.iter().enumerate() {
        model.check(i, s)?;
    }
    let n = strings.len();
    // Row i holds the entries (i, j) for j > i.
    let upper: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|i| normalised_row(&strings[i].symbols, &strings[i + 1..], model))
        .collect();
    let mut out = vec![0.0; n * n];
    for (i, row) in upper.iter().enumerate() {
        for (offset, &d) in row.iter().enumerate() {
            let j = i + 1 + offset;
            out[i * n + j] = d;
            out[j * n + i] = d;
        }
    }
    Ok(out)
}

/// [`weighted_levenshtein`] of `a` to each of `strings`, in order (a
/// query against a collection: the batched DP, bit for bit the same values).
pub fn distances_to(
    a: &MotionString,
    strings: &[MotionString],
    model: &CostModel,
) -> Result<Vec<f64>, StringError> {
    model.check(0, a)?;
    for (i, s) in strings.iter().enumerate() {
        model.check(i + 1, s)?;
    }
    Ok(normalised_row(&a.symbols, strings, model))
}

/// [`weighted_levenshtein`] of `a` to `strings[i]` for each `i` of `which`, in that order:
/// the same batched DP and bits as [`distances_to`], for a few clips of many.
pub fn distances_to_some(
    a: &MotionString,
    strings: &[MotionString],
    which: &[usize],
    model: &CostModel,
) -> Result<Vec<f64>, StringError> {
    model.check(0, a)?;
    let mut picked = Vec::with_capacity(which.len());
    for &i in which {
        let s = strings.get(i).ok_or(StringError::NoString { index: i })?;
        model.check(i + 1, s)?;
        picked.push(s);
    }
    Ok(normalised_row(&a.symbols, &picked, model))
}

/// Normalised distances of checked `a` to checked `strings`, `LANES` at a time.
fn normalised_row<S: std::borrow::Borrow<MotionString>>(
    a: &[u32],
    strings: &[S],
    model: &CostModel,
) -> Vec<f64> {
    // A batch runs as wide as its longest string, so the strings go into
    // batches in order of length: lanes of one batch then end close
    // together instead of idling behind one long clip. Each lane's value
    // does not depend on its neighbours, so the order changes no bit.
    let mut by_length: Vec<usize> = (0..strings.len()).collect();
    by_length.sort_by_key(|&i| strings[i].borrow().len());
    let mut scratch = Batch::default();
    let mut row = vec![0.0; strings.len()];
    for chunk in by_length.chunks(LANES) {
        let mut bs: [&[u32]; LANES] = [&[]; LANES];
        for (slot, &i) in bs.iter_mut().zip(chunk) {
            *slot = strings[i].borrow().symbols.as_slice();
        }
        let edits = scratch.edit_costs(a, &bs, model);
        for (&i, &edit) in chunk.iter().zip(&edits) {
            row[i] = normalise(edit, a.len(), strings[i].borrow().len(), model.indel);
        }
    }
    row
}

fn normalise(edit: f64, len_a: usize, len_b: usize, indel: f64) -> f64 {
    if len_a + len_b == 0 {
        return 0.0;
    }
    // Lengths are far below 2^53, so the conversion is exact.
    let worst = (len_a + len_b) as f64 * indel;
    // The delete-all-insert-all edit bounds the cost; `min` absorbs its last-bit rounding.
    (edit / worst).min(1.0)
}

/// The DP's cell rule: the cheapest of substituting, deleting and inserting. One function
/// for the scalar and the batched DP, so both give the same bits.
#[inline(always)]
fn cell(substitute: f64, delete: f64, insert: f64) -> f64 {
    let m = if delete < substitute {
        delete
    } else {
        substitute
    };
    if insert < m { insert } else { m }
}

/// Two-row Wagner-Fischer DP over symbols already checked against the model: `O(len a *
/// len b)` time, `O(min(len a, len b))` memory.
fn edit_cost_checked(
    a: &[u32],
    b: &[u32],
    model: &CostModel,
    buffers: &mut (Vec<f64>, Vec<f64>),
) -> f64 {
    // The longer string runs down the rows, the shorter across a row. The transposed DP adds
    // the same operands in every cell, so the orientation does not change a single bit.
    let (outer, inner) = if a.len() >= b.len() { (a, b) } else { (b, a) };
    let indel = model.indel;
    let k = model.k;
    let (prev, cur) = buffers;
    prev.clear();
    prev.push(0.0);
    for j in 0..inner.len() {
        let last = prev[j];
        prev.push(last + indel);
    }
    cur.clear();
    cur.resize(inner.len() + 1, 0.0);
    for &x in outer {
        // Symbols were checked against k, so this row and its entries exist.
        let x = x as usize;
        let row = &model.sub[x * k..(x + 1) * k];
        cur[0] = prev[0] + indel;
        for (j, &y) in inner.iter().enumerate() {
            cur[j + 1] = cell(
                prev[j] + row[y as usize],
                prev[j + 1] + indel,
                cur[j] + indel,
            );
        }
        std::mem::swap(prev, cur);
    }
    prev[inner.len()]
}

/// Strings compared with one string at once by [`Batch::edit_costs`]. A DP cell waits for
/// its left neighbour (an add and a min), so a single DP is latency-bound; side by side, the
/// lanes' cells are independent and fill the pipeline (and the vector units).
const LANES: usize = 8;

/// Scratch rows for the batched DP, reused across calls.
#[derive(Default)]
struct Batch {
    /// `(width, LANES)`: lane l's symbol j at `[j][l]`, padded with symbol 0.
    symbols: Vec<[u32; LANES]>,
    prev: Vec<[f64; LANES]>,
    cur: Vec<[f64; LANES]>,
}

impl Batch {
    /// The edit cost of `a` against each of `bs` (checked symbols; unused lanes empty).
    /// Bit-for-bit what [`edit_cost_checked`] gives for each pair: every lane runs the same
    /// operations on the same operands. Padding to the longest lane only adds cells to the
    /// right of a lane's last column, which no cell it reads depends on.
    fn edit_costs(&mut self, a: &[u32], bs: &[&[u32]; LANES], model: &CostModel) -> [f64; LANES] {
        let indel = model.indel;
        let k = model.k;
        let width = bs.iter().map(|b| b.len()).max().unwrap_or(0);
        self.symbols.clear();
        self.symbols.resize(width, [0; LANES]);
        for (l, b) in bs.iter().enumerate() {
            for (j, &y) in b.iter().enumerate() {
                self.symbols[j][l] = y;
            }
        }
        let (prev, cur) = (&mut self.prev, &mut self.cur);
        prev.clear();
        prev.push([0.0; LANES]);
        for j in 0..width {
            let last = prev[j];
            prev.push(last.map(|v| v + indel));
        }
        cur.clear();
        cur.resize(width + 1, [0.0; LANES]);
        for &x in a {
            let x = x as usize;
            let row = &model.sub[x * k..(x + 1) * k];
            cur[0] = prev[0].map(|v| v + indel);
            for (j, ys) in self.symbols.iter().enumerate() {
                let (up_left, up, left) = (prev[j], prev[j + 1], cur[j]);
                let mut next = [0.0; LANES];
                for l in 0..LANES {
                    next[l] = cell(
                        up_left[l] + row[ys[l] as usize],
                        up[l] + indel,
                        left[l] + indel,
                    );
                }
                cur[j + 1] = next;
            }
            std::mem::swap(prev, cur);
        }
        let mut out = [0.0; LANES];
        for (l, b) in bs.iter().enumerate() {
            out[l] = prev[b.len()][l];
        }
        out
    }
}

/// The runs `long_enough` keeps, each short run folded into the kept run
/// before it (those before the first kept run into that one), adjacent
/// kept runs of one symbol merged. Empty when no run is kept.
fn keep_long_runs(raw: &[(u32, u32)], long_enough: impl Fn(u32) -> bool) -> Vec<(u32, u32)> {
    let mut runs: Vec<(u32, u32)> = Vec::new();
    let mut leading = 0; // frames of short runs before the first kept run
    for &(s, frames) in raw {
        if long_enough(frames) {
            match runs.last_mut() {
                Some((l, f)) if *l == s => *f += frames,
                _ => runs.push((s, frames)),
            }
        } else if let Some((_, f)) = runs.last_mut() {
            *f += frames;
        } else {
            leading += frames;
        }
    }
    if let Some((_, f)) = runs.first_mut() {
        *f += leading;
    }
    runs
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    const A: u32 = 0;
    const B: u32 = 1;
    const C: u32 = 2;

    /// Three clusters on a line at 0, 1 and 3: sub(A,B) = 1, sub(B,C) = 2, sub(A,C) = 3;
    /// the default indel is 3 / 2.
    fn line_model(rule: IndelRule) -> CostModel {
        let centres = Rows::new(vec![0.0, 1.0, 3.0], 1).unwrap();
        CostModel::with_indel(&centres, rule).unwrap()
    }

    fn s(symbols: &[u32]) -> MotionString {
        MotionString::from_symbols(symbols)
    }

    /// The full `(len a + 1, len b + 1)` DP table, rows over `a`: the textbook recurrence
    /// the two-row version must agree with.
    fn full_table(a: &[u32], b: &[u32], m: &CostModel) -> Vec<Vec<f64>> {
        let mut t = vec![vec![0.0; b.len() + 1]; a.len() + 1];
        for i in 0..=a.len() {
            for j in 0..=b.len() {
                t[i][j] = match (i, j) {
                    (0, _) => j as f64 * m.indel(),
                    (_, 0) => i as f64 * m.indel(),
                    _ => (t[i - 1][j] + m.indel())
                        .min(t[i][j - 1] + m.indel())
                        .min(t[i - 1][j - 1] + m.substitution(a[i - 1], b[j - 1]).unwrap()),
                };
            }
        }
        t
    }

    fn random_string(rng: &mut ChaCha8Rng, k: u32, max_len: usize) -> MotionString {
        let len = rng.gen_range(0..=max_len);
        s(&(0..len).map(|_| rng.gen_range(0..k)).collect::<Vec<_>>())
    }

    fn random_centres(rng: &mut ChaCha8Rng, k: usize, dims: usize) -> Rows {
        Rows::new((0..k * dims).map(|_| rng.r#gen::<f64>()).collect(), dims).unwrap()
    }

    #[test]
    fn hand_computed_tables_for_a_three_cluster_line_match() {
        let m = line_model(IndelRule::HalfLargestSubstitution);
        assert_eq!(m.indel(), 1.5);

        // "AB" -> "CB": substitute A by C (3); keeping nothing in common would cost 6.
        //         e    C    B
        //    e  0.0  1.5  3.0
        //    A  1.5  3.0  2.5
        //    B  3.0  3.5  3.0
        let t = full_table(&[A, B], &[C, B], &m);
        assert_eq!(
            t,
            vec![
                vec![0.0, 1.5, 3.0],
                vec![1.5, 3.0, 2.5],
                vec![3.0, 3.5, 3.0]
            ]
        );
        assert_eq!(edit_cost(&s(&[A, B]), &s(&[C, B]), &m).unwrap(), 3.0);
        assert_eq!(
            weighted_levenshtein(&s(&[A, B]), &s(&[C, B]), &m).unwrap(),
            3.0 / 6.0
        );

        // "ABC" -> "AC": delete B (1.5) beats substituting B by C and deleting C (2 + 1.5).
        //         e    A    C
        //    e  0.0  1.5  3.0
        //    A  1.5  0.0  1.5
        //    B  3.0  1.5  2.0
        //    C  4.5  3.0  1.5
        let t = full_table(&[A, B, C], &[A, C], &m);
        assert_eq!(
            t,
            vec![
                vec![0.0, 1.5, 3.0],
                vec![1.5, 0.0, 1.5],
                vec![3.0, 1.5, 2.0],
                vec![4.5, 3.0, 1.5]
            ]
        );
        assert_eq!(edit_cost(&s(&[A, B, C]), &s(&[A, C]), &m).unwrap(), 1.5);
        assert_eq!(
            weighted_levenshtein(&s(&[A, B, C]), &s(&[A, C]), &m).unwrap(),
            1.5 / 7.5
        );

        // "AC" -> "CA" with indel 1: two substitutions (3 + 3) lose to delete + insert (2).
        //         e    C    A
        //    e  0.0  1.0  2.0
        //    A  1.0  2.0  1.0
        //    C  2.0  1.0  2.0
        let m1 = line_model(IndelRule::Fixed(1.0));
        let t = full_table(&[A, C], &[C, A], &m1);
        assert_eq!(
            t,
            vec![
                vec![0.0, 1.0, 2.0],
                vec![1.0, 2.0, 1.0],
                vec![2.0, 1.0, 2.0]
            ]
        );
        assert_eq!(edit_cost(&s(&[A, C]), &s(&[C, A]), &m1).unwrap(), 2.0);
        assert_eq!(
            weighted_levenshtein(&s(&[A, C]), &s(&[C, A]), &m1).unwrap(),
            0.5
        );
    }

    #[test]
    fn the_two_row_dp_agrees_with_the_full_table_on_random_strings() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..300 {
            let m = CostModel::new(&random_centres(&mut rng, 6, 5)).unwrap();
            let (a, b) = (
                random_string(&mut rng, 6, 12),
                random_string(&mut rng, 6, 12),
            );
            let t = full_table(a.symbols(), b.symbols(), &m);
            let want = t[a.len()][b.len()];
            assert!((edit_cost(&a, &b, &m).unwrap() - want).abs() < 1e-12);
        }
    }

    #[test]
    fn distance_is_symmetric_and_zero_exactly_on_equal_strings() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let m = CostModel::new(&random_centres(&mut rng, 8, 5)).unwrap();
        for _ in 0..500 {
            let (a, b) = (
                random_string(&mut rng, 8, 15),
                random_string(&mut rng, 8, 15),
            );
            let ab = weighted_levenshtein(&a, &b, &m).unwrap();
            assert_eq!(ab, weighted_levenshtein(&b, &a, &m).unwrap());
            assert_eq!(weighted_levenshtein(&a, &a, &m).unwrap(), 0.0);
            // Distinct centres make every edit cost something.
            assert_eq!(ab == 0.0, a == b, "{a:?} {b:?}");
        }
    }

    #[test]
    fn raw_edit_cost_obeys_the_triangle_inequality_with_metric_substitutions() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..40 {
            let m = CostModel::new(&random_centres(&mut rng, 7, 5)).unwrap();
            for _ in 0..50 {
                let a = random_string(&mut rng, 7, 10);
                let b = random_string(&mut rng, 7, 10);
                let c = random_string(&mut rng, 7, 10);
                let ac = edit_cost(&a, &c, &m).unwrap();
                let via = edit_cost(&a, &b, &m).unwrap() + edit_cost(&b, &c, &m).unwrap();
                assert!(ac <= via + 1e-12, "{ac} > {via}");
            }
        }
    }

    #[test]
    fn normalised_distance_lies_in_zero_one_for_every_indel_rule() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let centres = random_centres(&mut rng, 10, 5);
        for rule in [
            IndelRule::HalfLargestSubstitution,
            IndelRule::MeanSubstitution,
            IndelRule::Fixed(0.01),
            IndelRule::Fixed(100.0),
        ] {
            let m = CostModel::with_indel(&centres, rule).unwrap();
            for _ in 0..300 {
                let (a, b) = (
                    random_string(&mut rng, 10, 20),
                    random_string(&mut rng, 10, 20),
                );
                let d = weighted_levenshtein(&a, &b, &m).unwrap();
                assert!((0.0..=1.0).contains(&d), "{rule:?}: {d}");
            }
            let empty = MotionString::default();
            assert_eq!(weighted_levenshtein(&empty, &empty, &m).unwrap(), 0.0);
            assert_eq!(
                weighted_levenshtein(&empty, &s(&[1, 2, 3]), &m).unwrap(),
                1.0
            );
        }
        // Opposite ends of the line, one symbol each: the substitution costs the full 2 indel.
        let m = line_model(IndelRule::HalfLargestSubstitution);
        assert_eq!(weighted_levenshtein(&s(&[A]), &s(&[C]), &m).unwrap(), 1.0);
    }

    /// Coarsening a string of one-frame runs gives what the labels would
    /// have given with the larger `min_run`, runs, frames and all.
    #[test]
    fn a_coarsened_string_is_the_string_of_the_larger_min_run() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        for _ in 0..500 {
            let len = rng.gen_range(0..60);
            let mut labels = Vec::with_capacity(len);
            while labels.len() < len {
                let (label, run) = (rng.gen_range(0..5usize), rng.gen_range(1..5usize));
                labels.extend(std::iter::repeat_n(label, run.min(len - labels.len())));
            }
            let fine =
                MotionString::from_labels(&labels, &StringParams { min_run: 1 }.check().unwrap())
                    .unwrap();
            for min_run in 2..5 {
                let want =
                    MotionString::from_labels(&labels, &StringParams { min_run }.check().unwrap())
                        .unwrap();
                assert_eq!(
                    fine.coarsened(min_run),
                    want,
                    "{labels:?}, min_run {min_run}"
                );
            }
        }
    }

    #[test]
    fn labels_collapse_into_runs_and_short_runs_are_absorbed() {
        let p1 = StringParams { min_run: 1 }.check().unwrap();
        let p2 = StringParams { min_run: 2 }.check().unwrap();
        let p3 = StringParams { min_run: 3 }.check().unwrap();
        let m = MotionString::from_labels(&[0, 0, 0, 0, 1, 2, 2], &p1).unwrap();
        assert_eq!(m.symbols(), &[0, 1, 2]);
        assert_eq!(m.runs(), &[(0, 4), (1, 1), (2, 2)]);
        // The one-frame B is flicker: its frame goes to the run before it.
        let m = MotionString::from_labels(&[0, 0, 0, 0, 1, 2, 2], &p2).unwrap();
        assert_eq!(m.runs(), &[(0, 5), (2, 2)]);
        // AABAA: B dropped, the two A runs merge into one symbol.
        let m = MotionString::from_labels(&[0, 0, 1, 0, 0], &p2).unwrap();
        assert_eq!(m.runs(), &[(0, 5)]);
        // A short run at the start goes to the first kept run.
        let m = MotionString::from_labels(&[1, 0, 0, 2, 2, 2], &p2).unwrap();
        assert_eq!(m.runs(), &[(0, 3), (2, 3)]);
        // All runs short: the first longest run's label stands for the whole clip.
        let m = MotionString::from_labels(&[3, 1, 1, 2, 2, 3], &p3).unwrap();
        assert_eq!(m.runs(), &[(1, 6)]);
        assert_eq!(
            MotionString::from_labels(&[], &p2).unwrap(),
            MotionString::default()
        );
        assert_eq!(
            StringParams { min_run: 0 }.check(),
            Err(StringError::ZeroMinRun)
        );
        assert_eq!(StringParams::default().check().unwrap().min_run(), 2);
    }

    #[test]
    fn run_lengths_always_add_up_to_the_clip() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for min_run in 1..6 {
            let p = StringParams { min_run }.check().unwrap();
            for _ in 0..200 {
                let len = rng.gen_range(1..80);
                let labels: Vec<usize> = (0..len).map(|_| rng.gen_range(0..4)).collect();
                let m = MotionString::from_labels(&labels, &p).unwrap();
                assert!(!m.is_empty());
                assert_eq!(m.frames().iter().sum::<u32>() as usize, len);
                assert!(m.symbols().windows(2).all(|w| w[0] != w[1]));
            }
        }
    }

    #[test]
    fn the_matrix_equals_pairwise_calls_and_is_independent_of_threads() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let m = CostModel::new(&random_centres(&mut rng, 9, 5)).unwrap();
        let strings: Vec<MotionString> = (0..60).map(|_| random_string(&mut rng, 9, 20)).collect();
        let n = strings.len();
        let d = distance_matrix(&strings, &m).unwrap();
        assert_eq!(d.len(), n * n);
        for i in 0..n {
            for j in 0..n {
                assert_eq!(
                    d[i * n + j],
                    weighted_levenshtein(&strings[i], &strings[j], &m).unwrap()
                );
            }
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        assert_eq!(pool.install(|| distance_matrix(&strings, &m).unwrap()), d);
        assert!(distance_matrix(&[], &m).unwrap().is_empty());
    }

    #[test]
    fn one_against_many_equals_pairwise_calls_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let m = CostModel::new(&random_centres(&mut rng, 7, 4)).unwrap();
        // 21 strings: two full batches of lanes and a partial one.
        let strings: Vec<MotionString> = (0..21).map(|_| random_string(&mut rng, 7, 25)).collect();
        let q = random_string(&mut rng, 7, 30);
        let d = distances_to(&q, &strings, &m).unwrap();
        assert_eq!(d.len(), strings.len());
        for (s, &got) in strings.iter().zip(&d) {
            assert_eq!(
                got.to_bits(),
                weighted_levenshtein(&q, s, &m).unwrap().to_bits()
            );
        }
        assert!(distances_to(&q, &[], &m).unwrap().is_empty());
        assert!(matches!(
            distances_to(&q, &[s(&[0, 9])], &m),
            Err(StringError::SymbolOutOfRange {
                string: 1,
                symbol: 9,
                ..
            })
        ));
    }

    #[test]
    fn invalid_models_and_foreign_symbols_are_errors() {
        let m = line_model(IndelRule::HalfLargestSubstitution);
        assert_eq!(
            distance_matrix(&[s(&[0, 1]), s(&[2, 3])], &m),
            Err(StringError::SymbolOutOfRange {
                string: 1,
                symbol: 3,
                k: 3
            })
        );
        assert!(edit_cost(&s(&[7]), &s(&[0]), &m).is_err());
        assert_eq!(m.substitution(0, 3), None);
        assert_eq!(
            CostModel::new(&Rows::with_cols(2).unwrap()),
            Err(StringError::NoCentres)
        );
        let nan = Rows::new(vec![0.0, f64::NAN], 1).unwrap();
        assert_eq!(
            CostModel::new(&nan),
            Err(StringError::NonFiniteCentre { index: 1 })
        );
        let one = Rows::new(vec![0.0, 1.0, 3.0], 1).unwrap();
        assert!(CostModel::with_indel(&one, IndelRule::Fixed(0.0)).is_err());
        assert!(CostModel::from_matrix(vec![0.0, 1.0, 2.0, 0.0], 2, 1.0).is_err());
        assert!(CostModel::from_matrix(vec![0.0, 1.0, 1.0, 0.0], 2, 1.0).is_ok());
        // A single cluster: every non-empty string is the same; the scale falls back to 1.
        let single = CostModel::new(&Rows::new(vec![4.0, 2.0], 2).unwrap()).unwrap();
        assert_eq!(single.indel(), 1.0);
        assert_eq!(
            weighted_levenshtein(&s(&[0]), &s(&[0]), &single).unwrap(),
            0.0
        );
    }
}
