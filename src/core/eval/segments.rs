//! Segment search evaluation: seeded synthetic long takes made of labelled
//! clips, the metrics of a ranked list of ranges against the takes' ground
//! truth, and the exhaustive subsequence-DTW baseline.
//!
//! The protocol (issue 12; kept exactly so that figures compare):
//! - per `label x fine` cell one clip, drawn with the seed, is held out as
//!   a query;
//! - every other clip is shuffled (seeded) and laid end to end into takes
//!   of 8 to 15 clips each (clips of one skeleton and frame time per take),
//!   each clip's root moved horizontally (X and Z, BVH's Y-up) so that its
//!   first frame starts where the previous clip's last frame ended: the
//!   body does not jump across the floor;
//! - the ground truth is each source clip's frame range in its take;
//! - a hit is relevant when its range has IoU >= 0.5 with a ground-truth
//!   range of the query's label not matched by an earlier hit (each range
//!   counts once, so a duplicate hit is not relevant);
//! - P@1, P@10, AP over the first 100 hits (divided by the number of
//!   relevant ranges, at most 100), and the IoU of the top hit with its
//!   best-matching range of the query's label.

use rand::SeedableRng;
use rand::seq::SliceRandom;

use super::Labelled;
use crate::core::bvh::{Channel, Clip};
use crate::core::segments::overlap_too_much;

/// Fewest and most clips of one take.
pub const TAKE_CLIPS: (usize, usize) = (8, 15);
/// Hits scored per query (mAP over the first 100).
pub const DEPTH: usize = 100;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SegmentEvalError {
    #[error("segment evaluation needs at least {min} clips besides the queries, got {got}")]
    TooFewClips { min: usize, got: usize },
    #[error("{clips} clips and {labels} labels")]
    Labels { clips: usize, labels: usize },
}

/// Where one source clip lies in its take: frames `start..end`.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub source: usize,
    pub start: usize,
    pub end: usize,
}

/// The takes and queries of one evaluation.
pub struct SyntheticTakes {
    pub takes: Vec<Clip>,
    /// Per take, its source clips in order.
    pub truth: Vec<Vec<Truth>>,
    /// Held-out clips (indices into the labelled clips), one per cell.
    pub queries: Vec<usize>,
}

/// One hit of a segment search: frames `start..end` of take `take`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeHit {
    pub take: usize,
    pub start: usize,
    pub end: usize,
}

/// The figures of one method.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SegmentOutcome {
    pub method: String,
    pub queries: usize,
    pub takes: usize,
    pub take_frames: usize,
    pub p_at_1: f64,
    pub p_at_10: f64,
    pub map: f64,
    pub top_iou: f64,
    pub median_query_ms: f64,
}

impl SyntheticTakes {
    pub fn new(
        clips: &[Clip],
        labels: &[Labelled],
        seed: u64,
    ) -> Result<SyntheticTakes, SegmentEvalError> {
        if clips.len() != labels.len() {
            return Err(SegmentEvalError::Labels {
                clips: clips.len(),
                labels: labels.len(),
            });
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        // One query per cell, drawn among the cell's clips.
        let mut cells: std::collections::BTreeMap<(&str, Option<&str>), Vec<usize>> =
            std::collections::BTreeMap::new();
        for (i, l) in labels.iter().enumerate() {
            cells
                .entry((l.label.as_str(), l.fine.as_deref()))
                .or_default()
                .push(i);
        }
        let mut queries: Vec<usize> = cells
            .values()
            .map(|members| *members.choose(&mut rng).expect("a cell has a clip"))
            .collect();
        queries.sort_unstable();
        let mut rest: Vec<usize> = (0..clips.len())
            .filter(|i| queries.binary_search(i).is_err())
            .collect();
        rest.shuffle(&mut rng);
        // Takes hold clips of one skeleton and frame time: group the
        // shuffled clips, keeping their order within a group.
        let mut groups: Vec<(String, u64, Vec<usize>)> = Vec::new();
        for i in rest {
            let key = (
                clips[i].skeleton.fingerprint(),
                clips[i].frame_time.to_bits(),
            );
            match groups
                .iter_mut()
                .find(|g| (g.0.as_str(), g.1) == (key.0.as_str(), key.1))
            {
                Some(g) => g.2.push(i),
                None => groups.push((key.0, key.1, vec![i])),
            }
        }
        let mut takes = Vec::new();
        let mut truth = Vec::new();
        for (_, _, members) in &groups {
            if members.len() < TAKE_CLIPS.0 {
                continue;
            }
            for part in take_sizes(members.len(), &mut rng)
                .into_iter()
                .scan(0, |at, size| {
                    let s = *at;
                    *at += size;
                    Some(&members[s..s + size])
                })
            {
                let (take, t) = lay_end_to_end(clips, part);
                takes.push(take);
                truth.push(t);
            }
        }
        if takes.is_empty() {
            return Err(SegmentEvalError::TooFewClips {
                min: TAKE_CLIPS.0,
                got: clips.len() - queries.len(),
            });
        }
        Ok(SyntheticTakes {
            takes,
            truth,
            queries,
        })
    }

    /// Appends `copies` copies of every take with uniform noise of +-0.5
    /// degrees on every rotation channel (seeded), each with its source's
    /// ground truth: a larger library of the same motions.
    pub fn add_noisy_copies(&mut self, copies: usize, seed: u64) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let n = self.takes.len();
        for _ in 0..copies {
            for t in 0..n {
                let copy = self.takes[t].jittered(&mut rng, 0.5);
                self.takes.push(copy);
                self.truth.push(self.truth[t].clone());
            }
        }
    }

    pub fn frames(&self) -> usize {
        self.takes.iter().map(|t| t.frames).sum()
    }

    /// The figures of `hits[q]` (best first) for query `queries[q]`.
    pub fn score(
        &self,
        method: &str,
        labels: &[Labelled],
        hits: &[Vec<RangeHit>],
        query_ms: &mut [f64],
    ) -> SegmentOutcome {
        let n = self.queries.len().max(1) as f64;
        let (mut p1, mut p10, mut map, mut iou) = (0.0, 0.0, 0.0, 0.0);
        for (q, h) in self.queries.iter().zip(hits) {
            let m = self.query_metrics(&labels[*q].label, labels, h);
            p1 += m.0;
            p10 += m.1;
            map += m.2;
            iou += m.3;
        }
        query_ms.sort_by(f64::total_cmp);
        SegmentOutcome {
            method: method.to_owned(),
            queries: self.queries.len(),
            takes: self.takes.len(),
            take_frames: self.frames(),
            p_at_1: p1 / n,
            p_at_10: p10 / n,
            map: map / n,
            top_iou: iou / n,
            median_query_ms: query_ms
                .get(query_ms.len() / 2)
                .copied()
                .unwrap_or(f64::NAN),
        }
    }

    /// (P@1, P@10, AP@100, top-hit IoU) of one query's hits.
    fn query_metrics(
        &self,
        label: &str,
        labels: &[Labelled],
        hits: &[RangeHit],
    ) -> (f64, f64, f64, f64) {
        let same: Vec<(usize, &Truth)> = self
            .truth
            .iter()
            .enumerate()
            .flat_map(|(t, parts)| parts.iter().map(move |p| (t, p)))
            .filter(|(_, p)| labels[p.source].label == label)
            .collect();
        let mut matched = vec![false; same.len()];
        let mut relevant = Vec::with_capacity(hits.len().min(DEPTH));
        for h in hits.iter().take(DEPTH) {
            let best = same
                .iter()
                .enumerate()
                .filter(|(k, (t, _))| !matched[*k] && *t == h.take)
                .map(|(k, (_, p))| (k, iou((h.start, h.end), (p.start, p.end))))
                .filter(|&(_, v)| v >= 0.5)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            relevant.push(best.is_some_and(|(k, _)| {
                matched[k] = true;
                true
            }));
        }
        let at = |k: usize| relevant.iter().take(k).filter(|&&r| r).count() as f64 / k as f64;
        let mut ap = 0.0;
        let mut found = 0;
        for (k, &r) in relevant.iter().enumerate() {
            if r {
                found += 1;
                ap += found as f64 / (k + 1) as f64;
            }
        }
        let ap = ap / same.len().clamp(1, DEPTH) as f64;
        let top = hits.first().map_or(0.0, |h| {
            same.iter()
                .filter(|(t, _)| *t == h.take)
                .map(|(_, p)| iou((h.start, h.end), (p.start, p.end)))
                .fold(0.0, f64::max)
        });
        (at(1), at(10), ap, top)
    }
}

/// Intersection over union of two half-open frame ranges.
pub fn iou(a: (usize, usize), b: (usize, usize)) -> f64 {
    let common = a.1.min(b.1).saturating_sub(a.0.max(b.0));
    let union = a.1.max(b.1) - a.0.min(b.0);
    if union == 0 {
        0.0
    } else {
        common as f64 / union as f64
    }
}

/// Sizes of takes in `TAKE_CLIPS` that add up to `n` (at least the
/// smallest size): as many takes as a mean size of 11.5 gives, each 8
/// clips, the rest spread one clip at a time to random takes not full.
fn take_sizes(n: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<usize> {
    use rand::Rng;
    let (lo, hi) = TAKE_CLIPS;
    let mut t = ((n as f64) / ((lo + hi) as f64 / 2.0)).round().max(1.0) as usize;
    while t * lo > n {
        t -= 1;
    }
    while t * hi < n {
        t += 1;
    }
    let mut sizes = vec![lo; t];
    for _ in 0..n - t * lo {
        let open: Vec<usize> = (0..t).filter(|&k| sizes[k] < hi).collect();
        sizes[open[rng.gen_range(0..open.len())]] += 1;
    }
    sizes
}

/// The clips `part` laid end to end, each moved horizontally so that it
/// starts where the previous one ended.
fn lay_end_to_end(clips: &[Clip], part: &[usize]) -> (Clip, Vec<Truth>) {
    let first = &clips[part[0]];
    let root = &first.skeleton.joints[0];
    let channel = |want: Channel| {
        root.channels
            .iter()
            .position(|&c| c == want)
            .map(|k| root.channel_start + k)
    };
    let (x, z) = (channel(Channel::Xposition), channel(Channel::Zposition));
    let width = first.skeleton.channel_count;
    let mut motion: Vec<f32> = Vec::new();
    let mut truth = Vec::new();
    let mut at = 0;
    for &i in part {
        let c = &clips[i];
        let mut m = c.motion.clone();
        if at > 0 && c.frames > 0 {
            let last = &motion[(at - 1) * width..at * width];
            for ch in [x, z].into_iter().flatten() {
                let shift = last[ch] - m[ch];
                for f in 0..c.frames {
                    m[f * width + ch] += shift;
                }
            }
        }
        motion.extend_from_slice(&m);
        truth.push(Truth {
            source: i,
            start: at,
            end: at + c.frames,
        });
        at += c.frames;
    }
    (
        Clip {
            skeleton: first.skeleton.clone(),
            frame_time: first.frame_time,
            motion,
            frames: at,
        },
        truth,
    )
}

/// The baseline: exhaustive subsequence DTW with free start and end, steps
/// (1, 0), (0, 1) and (1, 1) at the local cost, on the paper's pose
/// distance (the squared difference of every rotation channel, wrapped to
/// +-180 degrees, summed) at `hz` frames per second; hits taken greedily
/// by accumulated cost, skipping those that overlap a taken hit in the
/// same take by more than half of the shorter.
pub struct SubsequenceDtw {
    hz: f64,
    /// Per take: frame indices kept and their rotation channels.
    takes: Vec<(Vec<usize>, Vec<f32>)>,
    channels: usize,
}

impl SubsequenceDtw {
    pub fn new(takes: &[Clip], hz: f64) -> SubsequenceDtw {
        let channels = takes.first().map_or(0, rotation_count);
        SubsequenceDtw {
            hz,
            takes: takes.iter().map(|t| rotations_at(t, hz)).collect(),
            channels,
        }
    }

    pub fn search(&self, query: &Clip, limit: usize) -> Vec<RangeHit> {
        let (_, q) = rotations_at(query, self.hz);
        let c = self.channels;
        if c == 0 || q.is_empty() || rotation_count(query) != c {
            return Vec::new();
        }
        let n = q.len() / c;
        let mut all: Vec<(f64, RangeHit)> = Vec::new();
        for (t, (frames, rows)) in self.takes.iter().enumerate() {
            let m = rows.len() / c;
            let cost = |i: usize, j: usize| -> f64 {
                let (a, b) = (&q[i * c..(i + 1) * c], &rows[j * c..(j + 1) * c]);
                a.iter()
                    .zip(b)
                    .map(|(x, y)| {
                        let d = f64::from(x - y).rem_euclid(360.0);
                        let d = if d > 180.0 { d - 360.0 } else { d };
                        d * d
                    })
                    .sum()
            };
            let mut prev = vec![0.0f64; m];
            let mut prev_start: Vec<usize> = (0..m).collect();
            let mut cur = vec![0.0f64; m];
            let mut cur_start = vec![0usize; m];
            for i in 0..n {
                for j in 0..m {
                    let local = cost(i, j);
                    let (mut best, mut start) = if i == 0 {
                        (0.0, j)
                    } else {
                        (prev[j], prev_start[j])
                    };
                    if i > 0 && j > 0 && prev[j - 1] < best {
                        (best, start) = (prev[j - 1], prev_start[j - 1]);
                    }
                    if j > 0 && cur[j - 1] < best {
                        (best, start) = (cur[j - 1], cur_start[j - 1]);
                    }
                    cur[j] = best + local;
                    cur_start[j] = start;
                }
                std::mem::swap(&mut prev, &mut cur);
                std::mem::swap(&mut prev_start, &mut cur_start);
            }
            for j in 0..m {
                let end = frames.get(j + 1).copied().unwrap_or(frames[m - 1] + 1);
                all.push((
                    prev[j],
                    RangeHit {
                        take: t,
                        start: frames[prev_start[j]],
                        end,
                    },
                ));
            }
        }
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.take.cmp(&b.1.take)));
        let mut taken: Vec<RangeHit> = Vec::new();
        for (_, h) in all {
            if taken.len() == limit {
                break;
            }
            if !taken
                .iter()
                .any(|t| t.take == h.take && overlap_too_much((t.start, t.end), (h.start, h.end)))
            {
                taken.push(h);
            }
        }
        taken
    }
}

fn rotation_count(clip: &Clip) -> usize {
    clip.skeleton
        .joints
        .iter()
        .flat_map(|j| &j.channels)
        .filter(|c| c.is_rotation())
        .count()
}

/// The frames kept at `hz` (every `round(fps / hz)`-th) and their rotation
/// channels, row-major.
fn rotations_at(clip: &Clip, hz: f64) -> (Vec<usize>, Vec<f32>) {
    let step = ((1.0 / clip.frame_time) / hz).round().max(1.0) as usize;
    let rot: Vec<usize> = clip
        .skeleton
        .joints
        .iter()
        .flat_map(|j| {
            j.channels
                .iter()
                .enumerate()
                .filter(|(_, c)| c.is_rotation())
                .map(move |(k, _)| j.channel_start + k)
        })
        .collect();
    let frames: Vec<usize> = (0..clip.frames).step_by(step).collect();
    let mut out = Vec::with_capacity(frames.len() * rot.len());
    for &f in &frames {
        let row = clip.frame(f);
        out.extend(rot.iter().map(|&k| row[k]));
    }
    (frames, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labelled(label: &str, fine: &str) -> Labelled {
        Labelled {
            name: format!("{label}_{fine}"),
            label: label.into(),
            fine: Some(fine.into()),
        }
    }

    #[test]
    fn iou_of_ranges() {
        assert_eq!(iou((0, 10), (0, 10)), 1.0);
        assert_eq!(iou((0, 10), (5, 15)), 5.0 / 15.0);
        assert_eq!(iou((0, 10), (10, 20)), 0.0);
    }

    #[test]
    fn take_sizes_are_in_bounds_and_add_up() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for n in [8, 15, 16, 23, 30, 280, 1000] {
            let s = take_sizes(n, &mut rng);
            assert_eq!(s.iter().sum::<usize>(), n, "{n}");
            assert!(s.iter().all(|&k| (8..=15).contains(&k)), "{n}: {s:?}");
        }
    }

    /// A tiny labelled set: query metrics by hand.
    #[test]
    fn metrics_count_each_truth_range_once() {
        let labels = vec![
            labelled("walk", "a"),
            labelled("walk", "b"),
            labelled("run", "a"),
        ];
        let takes = SyntheticTakes {
            takes: Vec::new(),
            truth: vec![vec![
                Truth {
                    source: 0,
                    start: 0,
                    end: 10,
                },
                Truth {
                    source: 2,
                    start: 10,
                    end: 20,
                },
                Truth {
                    source: 1,
                    start: 20,
                    end: 30,
                },
            ]],
            queries: vec![1],
        };
        let hit = |start, end| RangeHit {
            take: 0,
            start,
            end,
        };
        // Hits: walk range (relevant), the same range again (a duplicate:
        // not relevant), the run range (not relevant), the other walk.
        let hits = [hit(1, 10), hit(0, 9), hit(10, 20), hit(20, 29)];
        let (p1, p10, ap, top) = takes.query_metrics("walk", &labels, &hits);
        assert_eq!(p1, 1.0);
        assert_eq!(p10, 0.2);
        // Relevant at ranks 1 and 4, two walk ranges: (1/1 + 2/4) / 2.
        assert!((ap - 0.75).abs() < 1e-12);
        assert!((top - 0.9).abs() < 1e-12);
    }

    /// A one-joint clip whose root turns through `angles` (degrees about
    /// Y), at 30 frames per second.
    fn turning(angles: &[f64]) -> Clip {
        let mut text = String::from(
            "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\n",
        );
        text.push_str(&format!(
            "Frames: {}\nFrame Time: 0.0333333\n",
            angles.len()
        ));
        for a in angles {
            text.push_str(&format!("0 0 0 0 0 {a}\n"));
        }
        crate::core::bvh::parse(text.as_bytes(), &Default::default()).unwrap()
    }

    #[test]
    fn the_baseline_finds_a_planted_motion_at_its_range_across_the_wrap() {
        // A take: still at 100 degrees, a swing through +-180, still again.
        let swing: Vec<f64> = (0..30).map(|k| 150.0 + 2.0 * k as f64).collect();
        let mut take: Vec<f64> = vec![100.0; 40];
        take.extend(
            swing
                .iter()
                .map(|a| if *a > 180.0 { a - 360.0 } else { *a }),
        );
        take.extend(vec![100.0; 40]);
        let dtw = SubsequenceDtw::new(&[turning(&take)], 15.0);
        let hits = dtw.search(&turning(&swing), 3);
        let top = hits[0];
        assert_eq!(top.take, 0);
        assert!(iou((top.start, top.end), (40, 70)) >= 0.9, "{top:?}");
        for (i, a) in hits.iter().enumerate() {
            for b in &hits[i + 1..] {
                assert!(!overlap_too_much((a.start, a.end), (b.start, b.end)));
            }
        }
    }

    #[test]
    fn takes_hold_every_clip_but_the_queries_once_and_the_root_does_not_jump() {
        let clips: Vec<Clip> = (0..40)
            .map(|k| {
                let mut c = turning(&vec![k as f64; 10 + k]);
                // Walk 1 unit along X per frame, from x = 100 k.
                for f in 0..c.frames {
                    c.motion[f * 6] = (100 * k + f) as f32;
                }
                c
            })
            .collect();
        let labels: Vec<Labelled> = (0..40)
            .map(|k| labelled(["walk", "run"][k % 2], ["a", "b"][k % 4 / 2]))
            .collect();
        let t = SyntheticTakes::new(&clips, &labels, 3).unwrap();
        assert_eq!(t.queries.len(), 4, "one per cell");
        let mut seen: Vec<usize> = t.truth.iter().flatten().map(|p| p.source).collect();
        seen.extend(&t.queries);
        seen.sort_unstable();
        assert_eq!(seen, (0..40).collect::<Vec<_>>());
        for (take, parts) in t.takes.iter().zip(&t.truth) {
            assert!((8..=15).contains(&parts.len()));
            for w in parts.windows(2) {
                assert_eq!(w[0].end, w[1].start);
                // The root's x moves on by about one unit per frame, never jumps.
                let (a, b) = (take.frame(w[1].start - 1)[0], take.frame(w[1].start)[0]);
                assert!((b - a).abs() < 1e-3, "{a} -> {b}");
            }
            for p in parts {
                assert_eq!(p.end - p.start, clips[p.source].frames);
                // The rotations are the source's own.
                assert_eq!(take.frame(p.start)[5], clips[p.source].frame(0)[5]);
            }
        }
        // The same seed, the same takes.
        let again = SyntheticTakes::new(&clips, &labels, 3).unwrap();
        assert_eq!(again.truth, t.truth);
    }
}
