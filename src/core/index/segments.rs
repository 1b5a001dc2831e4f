//! Segment search: the ranges of stored clips that look like a query, for
//! long takes that hold many actions.
//!
//! The same pipeline as a clip search, read at another grain:
//! - **Candidates**: the clips sharing most motion words with the query
//!   (`core::words`) and, in a large collection, those nearest by summary,
//!   as for a clip search; a collection of no more clips than the candidate
//!   lists hold offers every clip.
//! - **Where to look in a clip**: a clip at most `WHOLE_CLIP` times the
//!   query's length is aligned whole. In a longer one only the stretches
//!   around the query's motion words (2-grams of its motion string, where
//!   the clip's string has them) are aligned, each widened by twice the
//!   query's length on both sides: a take of minutes costs what its few
//!   matching moments cost, not what all its frames would. Half the
//!   places come from the strings as built, half from them coarsened
//!   (`COARSE_RUN`): fine words place a take's moments well, coarse ones
//!   survive the noise that flips one-row runs.
//! - **Boundaries and rank**: subsequence DTW (`core::segments`) of the
//!   query's ranking sequence (the re-ranking features, or the pose
//!   embedding without re-ranking) against each stretch places each hit
//!   and gives its `distance`; hits are ranked by it. A hit that covers
//!   most of its clip (`WHOLE_SHARE`) is the whole clip. In frames
//!   (`Index::hit_ranges`), an end near a splice of its clip (a frame
//!   where two recordings were joined, found at build time by
//!   `splice_frames` and stored with the index) moves onto it: the rows
//!   are 10 Hz, a join is a frame.
//! - **Score**: the HMM of the motion set that best explains the query
//!   (among the candidate clips' sets) scores each hit's range: its
//!   log-likelihood per observation says how well the range fits the
//!   query's motion model, on the same scale as a clip search's set scores.

use std::borrow::Cow;
use std::collections::{HashMap, HashSet};

use rayon::prelude::*;

use super::{Index, IndexError, StageClock, every_nth, frame_stride, hmm_stride, pose_stride};
use crate::core::bvh::Clip;
use crate::core::matrix::Rows;
use crate::core::segments::{self, SegmentMatch, overlap_too_much};
use crate::core::strings::MotionString;

/// A clip no longer than this many query lengths is aligned whole.
const WHOLE_CLIP: usize = 4;
/// Half the places aligned in long clips come from the motion words of
/// the strings with runs shorter than this folded away (the rest from the
/// strings as built). A one-row run is what a little noise flips: in 10.6
/// hours of noisy copies the built strings' words alone found mAP 0.859,
/// coarse ones alone 0.888, half of each 0.888 (0.897 with the rates of
/// before); on the sample's 24 takes the coarse words alone lost 0.055
/// of mAP, half of each none (docs/EVALUATION.md, "Lower rates").
const COARSE_RUN: usize = 2;
/// Stretches around a shared motion word reach this many query lengths
/// each way.
const REACH: usize = 2;
/// Places in long clips aligned per hit asked for, and at least.
const WINDOWS_PER_HIT: usize = 2;
const MIN_WINDOWS: usize = 32;
/// The first hits re-ranked by the whole-range DTW (band a tenth of the
/// longer, as the re-ranking of a clip search). On the sample's synthetic
/// takes: top-hit IoU 0.947 -> 0.954, P@10 0.897 -> 0.900; 5 hits gave
/// 0.951, 40 or all 100 the same IoU and a lower mAP.
const RERANKED: usize = 20;
const RERANK_BAND: f64 = 0.1;
/// A hit covering at least this share of its clip is the whole clip.
const WHOLE_SHARE: f64 = 0.8;
/// A frame is a splice when the joints' step into it is this many times
/// the steps before and after (`segments::splices`, on the joint positions
/// in the body root's heading-free frame, every frame).
const SPLICE_RATIO: f64 = 3.0;
/// A hit's ends move to a splice at most this share of its length away.
/// On the sample's synthetic takes (joins of clips): top-hit IoU 0.959 ->
/// 0.980 (an oracle snapping to the true joins: 0.984). Measured first on
/// the canonical positions: ratios 2, 3, 5 gave 0.982, 0.980, 0.978, and
/// a fifth of the length 0.988; a tenth is kept as the smaller move of a
/// boundary that the alignment placed. The sample's 55,617 recorded frames
/// hold no splice (`tests/segments.rs`).
const SNAP_SHARE: f64 = 0.1;

/// What a segment search aligns and scores.
struct SegmentQuery {
    frames: usize,
    /// The ranking sequence (re-ranking features, or the pose embedding).
    sequence: Rows,
    /// The embedded frames at the pose rate.
    coords: Rows,
    string: MotionString,
    /// Pose rows per HMM observation.
    hmm_stride: usize,
}

/// A range (in ranking-sequence rows) of one indexed clip to leave out of
/// an answer: the query's own range when it comes from a stored clip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exclude {
    pub clip: usize,
    pub start: usize,
    pub end: usize,
}

/// One hit: rows `start..end` of clip `clip`'s ranking sequence, which has
/// `rows` rows in all.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentHit {
    pub clip: usize,
    pub start: usize,
    pub end: usize,
    pub rows: usize,
    /// Mean subsequence-DTW cost of the alignment.
    pub distance: f64,
    /// The whole-range DTW distance of the first `RERANKED` hits, which
    /// orders them; the rest keep the order of `distance`.
    pub dtw: Option<f64>,
    /// Log-likelihood per observation of the range under the HMM of
    /// `SegmentAnswer::set`.
    pub score: f64,
}

#[derive(Debug, Clone)]
pub struct SegmentAnswer {
    pub frames: usize,
    pub string: Vec<u32>,
    /// The motion set whose HMM best explains the query.
    pub set: usize,
    /// Its score of the query (log-likelihood per observation).
    pub set_score: f64,
    /// Clips aligned (`None`: every clip was a candidate).
    pub candidates: Option<usize>,
    /// Best first; in one clip no two overlap by more than half of the
    /// shorter one.
    pub hits: Vec<SegmentHit>,
    pub seconds: Vec<(&'static str, f64)>,
}

impl Index {
    /// Frames per row of the sequences segment search aligns, for a clip
    /// of `frame_time` seconds per frame: rows `a..b` are frames
    /// `a * stride..b * stride`.
    pub fn sequence_stride(&self, frame_time: f64) -> usize {
        match &self.rerank {
            Some(r) => frame_stride(frame_time, Some(r.hz)),
            None => pose_stride(&self.settings, frame_time),
        }
    }

    /// Frames `start..end` of hit `hit` in its clip, which has `frames`
    /// frames of `frame_time` seconds. A row samples one frame (row `r`
    /// is frame `r * stride`) and stands for the `stride` frames centred
    /// on it, from `stride / 2` frames before: rows `a..b` are frames
    /// `a * stride - stride / 2..b * stride - stride / 2`, within the
    /// clip. (Read from the sampled frame on, the ranges began and ended
    /// half a stride late: on the sample's synthetic takes top-hit IoU
    /// 0.955 against 0.952 with the cuts' velocities as before.) A hit
    /// from the first row starts at frame 0, one to the last row ends at
    /// the clip's end.
    pub fn hit_frames(&self, hit: &SegmentHit, frame_time: f64, frames: usize) -> (usize, usize) {
        let stride = self.sequence_stride(frame_time);
        let back = stride / 2;
        let at = |row: usize| (row * stride).saturating_sub(back).min(frames);
        let start = if hit.start == 0 { 0 } else { at(hit.start) };
        let end = if hit.end >= hit.rows {
            frames
        } else {
            at(hit.end)
        };
        (start, end.max(start + usize::from(start < frames)))
    }

    /// The frames of each hit (as [`Index::hit_frames`]), with each end
    /// moved to a splice of its clip (a frame where two recordings were
    /// joined) within a tenth of its length, unless that would make it
    /// overlap another hit of the clip, or `exclude` (a clip and its
    /// frames), by more than half of the shorter. `clip_of(k)` gives
    /// the frame time and frames of `hits[k]`'s clip, `None` to leave the
    /// hit out (`None` in the answer: a clip deleted since the build).
    pub fn hit_ranges(
        &self,
        hits: &[SegmentHit],
        exclude: Option<(usize, (usize, usize))>,
        clip_of: impl Fn(usize) -> Option<(f64, usize)>,
    ) -> Vec<Option<(usize, usize)>> {
        let mut out: Vec<Option<(usize, usize)>> = hits
            .iter()
            .enumerate()
            .map(|(k, h)| clip_of(k).map(|(ft, frames)| self.hit_frames(h, ft, frames)))
            .collect();
        for (k, h) in hits.iter().enumerate() {
            let (Some(range), Some(splices)) = (out[k], self.splices.get(h.clip)) else {
                continue;
            };
            let snapped = segments::snap_to_splices(range, splices, SNAP_SHARE);
            let clash = out.iter().zip(hits).enumerate().any(|(j, (r, other))| {
                j != k && other.clip == h.clip && r.is_some_and(|r| overlap_too_much(r, snapped))
            }) || exclude
                .is_some_and(|(c, e)| c == h.clip && overlap_too_much(e, snapped));
            if !clash {
                out[k] = Some(snapped);
            }
        }
        out
    }

    /// Rows of clip `clip`'s ranking sequence.
    pub fn sequence_rows(&self, clip: usize) -> usize {
        let starts = self.sequence_starts();
        starts[clip + 1] - starts[clip]
    }

    fn sequence_starts(&self) -> &[usize] {
        match &self.rerank {
            Some(r) => &r.starts,
            None => &self.clip_start,
        }
    }

    /// The `limit` ranges of indexed clips most like `query`, best first.
    pub fn segments(
        &self,
        query: &Clip,
        exclude: Option<Exclude>,
        limit: usize,
    ) -> Result<SegmentAnswer, IndexError> {
        let mut clock = StageClock::new();
        let front = self.query_front(query, &mut clock)?;
        let hs = hmm_stride(&self.settings, query.frame_time, front.stride);
        let sequence = match front.ranking {
            Some(r) => r,
            None => front.coords.clone(),
        };
        let q = SegmentQuery {
            frames: query.frames,
            sequence,
            coords: front.coords,
            string: front.string,
            hmm_stride: hs,
        };
        self.segments_for(q, exclude, limit, clock)
    }

    /// The `limit` ranges most like frames `start..end` of indexed clip
    /// `clip` (`frame_time` seconds per frame), read from the index's own
    /// rows: the range itself is the first hit unless `exclude_self`.
    pub fn segments_of(
        &self,
        clip: usize,
        (start, end): (usize, usize),
        frame_time: f64,
        exclude_self: bool,
        limit: usize,
    ) -> Result<SegmentAnswer, IndexError> {
        let clock = StageClock::new();
        if clip >= self.clips() || start >= end {
            return Err(IndexError::Query(format!(
                "no range {start}..{end} of indexed clip {clip}"
            )));
        }
        let rows_of = |starts: &[usize], stride: usize| {
            let (a, b) = (starts[clip], starts[clip + 1]);
            let s = (a + start / stride).min(b.saturating_sub(1));
            let e = (a + end.div_ceil(stride)).clamp(s + 1, b);
            (s, e)
        };
        let rs = self.sequence_stride(frame_time);
        let (sa, sb) = rows_of(self.sequence_starts(), rs);
        let all = match &self.rerank {
            Some(r) => &r.coords,
            None => &self.coords,
        };
        let ps = pose_stride(&self.settings, frame_time);
        let (pa, pb) = rows_of(&self.clip_start, ps);
        let coords = self.coords.slice_rows(pa, pb);
        let labels: Vec<usize> = coords.iter().map(|r| self.pose_cluster(r)).collect();
        let string = MotionString::from_labels(&labels, &self.checked_strings()?)?;
        let base = self.sequence_starts()[clip];
        let exclude = exclude_self.then_some(Exclude {
            clip,
            start: sa - base,
            end: sb - base,
        });
        let q = SegmentQuery {
            frames: end - start,
            sequence: all.slice_rows(sa, sb),
            coords,
            string,
            hmm_stride: hmm_stride(&self.settings, frame_time, ps),
        };
        self.segments_for(q, exclude, limit, clock)
    }

    fn segments_for(
        &self,
        front: SegmentQuery,
        exclude: Option<Exclude>,
        limit: usize,
        mut clock: StageClock,
    ) -> Result<SegmentAnswer, IndexError> {
        let sequence = &front.sequence;
        let cols = sequence.cols();
        let all = match &self.rerank {
            Some(r) => &r.coords,
            None => &self.coords,
        };
        let starts = self.sequence_starts();
        let n = sequence.rows();
        if n == 0 {
            return Err(IndexError::Query("the query has no frames".into()));
        }

        // Candidate clips, as a clip search picks them.
        let c = &self.settings.candidates;
        let skip = exclude.map(|e| e.clip);
        let (clips, kept): (Vec<usize>, Option<usize>) = match &self.lookup.summaries {
            None => ((0..self.clips()).collect(), None),
            Some(summaries) => {
                let mut clips = self.word_candidates(front.string.symbols(), c.clips, None)?;
                let (near, _) = summaries.nearest(sequence, c.nearest, 0, None)?;
                clips.extend(near);
                clips.sort_unstable();
                clips.dedup();
                let k = clips.len();
                (clips, Some(k))
            }
        };
        clock.lap("candidates");

        // The query's motion set: the best HMM among the candidates' sets.
        let hmm_view = every_nth(&front.coords, front.hmm_stride);
        let mut sets: Vec<usize> = clips
            .iter()
            .flat_map(|&c| self.lookup.sets_of(c).iter().map(|&s| s as usize))
            .collect();
        sets.sort_unstable();
        sets.dedup();
        if sets.is_empty() {
            sets = (0..self.sets.len()).collect();
        }
        let mut best: Option<(usize, f64)> = None;
        for &s in &sets {
            let score = self.hmms[s]
                .score(&hmm_view)
                .map_err(|e| IndexError::Query(e.to_string()))?;
            if best.is_none_or(|(_, b)| score > b) {
                best = Some((s, score));
            }
        }
        let (set, set_score) =
            best.ok_or_else(|| IndexError::Query("the index has no motion sets".into()))?;
        clock.lap("hmms");

        // Where to align: short clips whole; in long clips, the places
        // richest in the query's words, the best `windows` of them, taken
        // in turn from the fine and the coarse words' lists.
        let windows = WINDOWS_PER_HIT * limit + MIN_WINDOWS;
        let coarse_query = front.string.coarsened(COARSE_RUN);
        let fine = self.places_by_words(&clips, &front.string, n, None);
        let coarse = self.places_by_words(&clips, &coarse_query, n, Some(COARSE_RUN));
        let mut chosen: Vec<(usize, usize)> = Vec::new(); // (clip, row)
        let (mut fine, mut coarse) = (fine.into_iter(), coarse.into_iter());
        let mut from_coarse = false;
        while chosen.len() < windows {
            // Turn about, from the other list when one runs out.
            let next = if from_coarse {
                coarse.next().or_else(|| fine.next())
            } else {
                fine.next().or_else(|| coarse.next())
            };
            let Some((clip, row)) = next else { break };
            from_coarse = !from_coarse;
            // A place within a query length of a kept one adds nothing.
            if !chosen
                .iter()
                .any(|&(c, r)| c == clip && r.abs_diff(row) < n)
            {
                chosen.push((clip, row));
            }
        }
        chosen.sort_unstable();
        // Clips are aligned in parallel (a long take costs far more than a
        // short clip, so one clip per task).
        let per_clip = |clip: usize| -> Vec<SegmentHit> {
            let (a, b) = (starts[clip], starts[clip + 1]);
            let rows = b - a;
            let target = &all.as_slice()[a * cols..b * cols];
            let stretches = if rows <= WHOLE_CLIP * n {
                vec![(0, rows)]
            } else {
                let mut out: Vec<(usize, usize)> = Vec::new();
                let from = chosen.partition_point(|&(c, _)| c < clip);
                for &(_, row) in chosen[from..].iter().take_while(|&&(c, _)| c == clip) {
                    let (s, e) = (row.saturating_sub(REACH * n), (row + REACH * n).min(rows));
                    match out.last_mut() {
                        Some(last) if s <= last.1 => last.1 = last.1.max(e),
                        _ => out.push((s, e)),
                    }
                }
                out
            };
            let mut found: Vec<SegmentMatch> = Vec::new();
            for (s, e) in stretches {
                let part = &target[s * cols..e * cols];
                for m in segments::best_matches(sequence, part, cols, limit) {
                    found.push(SegmentMatch {
                        start: m.start + s,
                        end: m.end + s,
                        distance: m.distance,
                    });
                }
            }
            if found.is_empty() && rows * 2 < n && rows > 0 {
                // A clip under half the query's length has no alignment of
                // the allowed slopes: it can still be a (poor) whole hit.
                found.push(SegmentMatch {
                    start: 0,
                    end: rows,
                    distance: crate::core::seqdist::plain_dtw(sequence, all.view_rows(a, b), 1.0),
                });
            }
            found.sort_by(|x, y| {
                x.distance
                    .total_cmp(&y.distance)
                    .then(x.start.cmp(&y.start))
            });
            let mut taken: Vec<SegmentMatch> = Vec::new();
            for mut m in found {
                if (m.end - m.start) as f64 >= WHOLE_SHARE * rows as f64 {
                    (m.start, m.end) = (0, rows);
                }
                if skip == Some(clip)
                    && exclude.is_some_and(|e| overlap_too_much((m.start, m.end), (e.start, e.end)))
                {
                    continue;
                }
                if taken.iter().any(|t| t.overlaps(&m)) {
                    continue;
                }
                taken.push(m);
                if taken.len() == limit {
                    break;
                }
            }
            taken
                .into_iter()
                .map(|m| SegmentHit {
                    clip,
                    start: m.start,
                    end: m.end,
                    rows,
                    distance: m.distance,
                    dtw: None,
                    score: f64::NAN,
                })
                .collect()
        };
        let mut hits: Vec<SegmentHit> = clips.par_iter().flat_map_iter(|&c| per_clip(c)).collect();
        hits.sort_by(|x, y| {
            x.distance
                .total_cmp(&y.distance)
                .then(self.priority[x.clip].cmp(&self.priority[y.clip]))
                .then(x.start.cmp(&y.start))
        });
        hits.truncate(limit);
        clock.lap("alignment");

        // The head re-ranked by the whole-range DTW, as a clip search's
        // head is: it charges every row of both and keeps the two lengths
        // together, where the alignment left the stretch's length free.
        let head = hits.len().min(RERANKED);
        for h in &mut hits[..head] {
            let a = starts[h.clip];
            h.dtw = Some(crate::core::seqdist::plain_dtw(
                sequence,
                all.view_rows(a + h.start, a + h.end),
                RERANK_BAND,
            ));
        }
        hits[..head].sort_by(|x, y| {
            x.dtw
                .unwrap_or(f64::INFINITY)
                .total_cmp(&y.dtw.unwrap_or(f64::INFINITY))
                .then(self.priority[x.clip].cmp(&self.priority[y.clip]))
                .then(x.start.cmp(&y.start))
        });

        // Each hit's range under the query's motion set.
        let hs = front.hmm_stride;
        for h in &mut hits {
            let (pa, pb) = (self.clip_start[h.clip], self.clip_start[h.clip + 1]);
            let pose_rows = pb - pa;
            let rows = h.rows.max(1);
            let from = (pa + h.start * pose_rows / rows).min(pb - 1);
            let to = (pa + (h.end * pose_rows).div_ceil(rows)).clamp(from + 1, pb);
            let range = self.coords.slice_rows(from, to);
            h.score = self.hmms[set]
                .score(&every_nth(&range, hs))
                .map_err(|e| IndexError::Query(e.to_string()))?;
        }
        clock.lap("scores");
        Ok(SegmentAnswer {
            frames: front.frames,
            string: front.string.symbols().to_vec(),
            set,
            set_score,
            candidates: kept,
            hits,
            seconds: clock.laps,
        })
    }

    /// The places `(clip, row)` of the long clips among `clips` (over
    /// `WHOLE_CLIP` query lengths of `n` rows) where their strings share
    /// the query's motion words, those with the most different words near
    /// them first. `coarse`: the clips' strings coarsened to this
    /// `min_run`, as `query` was.
    fn places_by_words(
        &self,
        clips: &[usize],
        query: &MotionString,
        n: usize,
        coarse: Option<usize>,
    ) -> Vec<(usize, usize)> {
        let starts = self.sequence_starts();
        let words: HashMap<(u32, Option<u32>), usize> = query_words(query.symbols())
            .into_iter()
            .enumerate()
            .map(|(k, w)| (w, k))
            .collect();
        let mut places: Vec<(usize, usize, usize)> = Vec::new(); // (words, clip, row)
        for &clip in clips {
            let rows = starts[clip + 1] - starts[clip];
            if rows > WHOLE_CLIP * n {
                let string = match coarse {
                    Some(min_run) => Cow::Owned(self.strings[clip].coarsened(min_run)),
                    None => Cow::Borrowed(&self.strings[clip]),
                };
                places.extend(
                    self.word_places(&string, &words, n, rows)
                        .into_iter()
                        .map(|(row, count)| (count, clip, row)),
                );
            }
        }
        places.sort_by(|x, y| {
            y.0.cmp(&x.0)
                .then(self.priority[x.1].cmp(&self.priority[y.1]))
                .then(x.2.cmp(&y.2))
        });
        places.into_iter().map(|(_, c, r)| (c, r)).collect()
    }

    /// The places (rows of a clip's ranking sequence, which has `rows`
    /// rows) where its motion string `string` has one of `words`, each with how
    /// many different query words occur within a query length (`n` rows)
    /// of it: a moment like the query shares most of its words, a chance
    /// match one. `words` numbers the query's words `0..words.len()`.
    fn word_places(
        &self,
        string: &MotionString,
        words: &HashMap<(u32, Option<u32>), usize>,
        n: usize,
        rows: usize,
    ) -> Vec<(usize, usize)> {
        let symbols = string.symbols();
        let pose_rows: usize = string.frames().iter().map(|&f| f as usize).sum();
        let single = words.keys().any(|w| w.1.is_none());
        let mut at = 0usize;
        // (row, word) in row order.
        let mut found: Vec<(usize, usize)> = Vec::new();
        for (k, &f) in string.frames().iter().enumerate() {
            let word = if single {
                Some((symbols[k], None))
            } else {
                symbols.get(k + 1).map(|&next| (symbols[k], Some(next)))
            };
            if let Some(&w) = word.and_then(|w| words.get(&w)) {
                found.push((at * rows / pose_rows.max(1), w));
            }
            at += f as usize;
        }
        // The different words within `n` rows of each place: a window that
        // slides over the places (linear, where a scan of all places per
        // place was quadratic in a take's matching moments).
        let mut count = vec![0usize; words.len()];
        let (mut lo, mut hi, mut distinct) = (0, 0, 0);
        found
            .iter()
            .map(|&(row, _)| {
                while hi < found.len() && found[hi].0 <= row + n {
                    distinct += usize::from(count[found[hi].1] == 0);
                    count[found[hi].1] += 1;
                    hi += 1;
                }
                while found[lo].0 + n < row {
                    count[found[lo].1] -= 1;
                    distinct -= usize::from(count[found[lo].1] == 0);
                    lo += 1;
                }
                (row, distinct)
            })
            .collect()
    }
}

/// The frames where `clip` was spliced: [`segments::splices`] of its
/// joint positions in the body root's heading-free frame (any rig: the
/// clip's own skeleton), every frame.
pub fn splice_frames(clip: &Clip) -> Vec<u32> {
    let positions = crate::core::bvh::fk::positions_in_root_frame(clip);
    let cols = positions.len().checked_div(clip.frames).unwrap_or(0);
    if cols == 0 {
        return Vec::new();
    }
    segments::splices(&positions, cols, SPLICE_RATIO)
        .into_iter()
        .filter_map(|f| u32::try_from(f).ok())
        .collect()
}

/// The query's motion words for finding stretches: its 2-grams, or its one
/// symbol when it has no other.
fn query_words(symbols: &[u32]) -> HashSet<(u32, Option<u32>)> {
    if symbols.len() < 2 {
        symbols.iter().map(|&s| (s, None)).collect()
    } else {
        symbols.windows(2).map(|w| (w[0], Some(w[1]))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_words_are_two_grams_or_the_single_symbol() {
        let w = query_words(&[3, 1, 3]);
        assert_eq!(w.len(), 2);
        assert!(w.contains(&(3, Some(1))) && w.contains(&(1, Some(3))));
        let one = query_words(&[7]);
        assert_eq!(one.into_iter().collect::<Vec<_>>(), vec![(7, None)]);
    }
}
