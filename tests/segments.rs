//! Segment search on real clips: long takes made of sample clips played
//! one after another, searched with the clips they hold.

#[path = "support/data.rs"]
#[allow(dead_code)]
mod data;

use motiondb::core::bvh::Clip;
use motiondb::core::index::{Exclude, Index, IndexSettings, SegmentHit, build, splice_frames};

struct Fixture {
    index: Index,
    sample: Vec<Clip>,
    /// Per take: its index clip, and (sample clip, first frame) per part.
    takes: Vec<(usize, Vec<(usize, usize)>)>,
}

/// The 350 sample clips and 20 takes of 4 clips each (parts 87 clips
/// apart in name order, so of different contents).
fn fixture() -> Fixture {
    let sample = data::bandai_clips();
    let mut all: Vec<Clip> = sample.clone();
    let mut takes = Vec::new();
    for t in 0..20 {
        let ids: Vec<usize> = (0..4).map(|k| (t * 3 + k * 87) % sample.len()).collect();
        let parts: Vec<&Clip> = ids.iter().map(|&i| &sample[i]).collect();
        let (take, starts) = data::back_to_back(&parts);
        takes.push((all.len(), ids.into_iter().zip(starts).collect()));
        all.push(take);
    }
    let refs: Vec<&Clip> = all.iter().collect();
    let settings = IndexSettings::default().check().unwrap();
    let index = build(&refs, &settings, &|_, _| {}).expect("index builds");
    Fixture {
        index,
        sample,
        takes,
    }
}

/// Frames of a hit in its clip.
fn frames_of(index: &Index, h: &SegmentHit, clip: &Clip) -> (usize, usize) {
    index.hit_frames(h, clip.frame_time, clip.frames)
}

#[test]
fn each_part_of_a_long_take_is_found_in_it_with_its_boundaries() {
    let f = fixture();
    let mut found = 0;
    let mut errors = Vec::new();
    let mut queries = 0;
    let mut min_iou = 1.0f64;
    for (take, parts) in &f.takes {
        for &(src, at) in parts {
            queries += 1;
            let q = &f.sample[src];
            let a = f.index.segments(q, None, 10).expect("segment search");
            assert!(a.hits.len() <= 10);
            // Best first: the re-ranked head by `dtw`, the rest by `distance`.
            for w in a.hits.windows(2) {
                match (w[0].dtw, w[1].dtw) {
                    (Some(x), Some(y)) => assert!(x <= y, "head by dtw"),
                    (Some(_), None) => {}
                    (None, None) => assert!(w[0].distance <= w[1].distance, "tail by distance"),
                    (None, Some(_)) => panic!("a re-ranked hit after one that is not"),
                }
            }
            // The clip itself is a whole-clip hit at (about) no distance.
            let own = a.hits.iter().find(|h| h.clip == src).expect("own clip");
            assert_eq!((own.start, own.end), (0, own.rows), "whole clip");
            assert!(own.distance < 1e-9, "{}", own.distance);
            assert!(own.dtw.is_some_and(|d| d < 1e-9), "{:?}", own.dtw);
            // And its copy inside the take, at the right place.
            let h = a
                .hits
                .iter()
                .find(|h| h.clip == *take)
                .expect("the take among the hits");
            let take_clip_len = f.index.sequence_rows(*take);
            assert_eq!(h.rows, take_clip_len);
            let stride = f.index.sequence_stride(q.frame_time);
            let (s, e) = (h.start * stride, h.end * stride);
            let err = s.abs_diff(at).max(e.abs_diff(at + q.frames));
            errors.push(err as f64 * q.frame_time);
            let truth = (at, at + q.frames);
            let iou = e.min(truth.1).saturating_sub(s.max(truth.0)) as f64
                / (e.max(truth.1) - s.min(truth.0)) as f64;
            min_iou = min_iou.min(iou);
            if err as f64 * q.frame_time <= 0.25 {
                found += 1;
            }
        }
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    println!(
        "{found} of {queries} parts found in their take within 0.25 s; median boundary error {median:.3} s; least IoU {min_iou:.3}"
    );
    assert!(found * 100 >= queries * 95, "{found} of {queries}");
    assert!(
        min_iou >= 0.8,
        "every planted clip's range has IoU >= 0.8: {min_iou}"
    );
    assert!(median <= 0.1, "median boundary error {median} s");
}

#[test]
fn hits_in_one_clip_overlap_by_at_most_half_and_a_range_query_leaves_its_own_range_out() {
    let f = fixture();
    let (take, parts) = &f.takes[0];
    let take_clip = {
        let ids: Vec<&Clip> = parts.iter().map(|&(i, _)| &f.sample[i]).collect();
        data::back_to_back(&ids).0
    };
    // Query with the take's second part, taken from the take itself.
    let (src, at) = parts[1];
    let len = f.sample[src].frames;
    let c = take_clip.skeleton.channel_count;
    let q = Clip {
        skeleton: take_clip.skeleton.clone(),
        frame_time: take_clip.frame_time,
        motion: take_clip.motion[at * c..(at + len) * c].to_vec(),
        frames: len,
    };
    let stride = f.index.sequence_stride(q.frame_time);
    let exclude = Exclude {
        clip: *take,
        start: at / stride,
        end: (at + len).div_ceil(stride),
    };
    let a = f.index.segments(&q, Some(exclude), 20).unwrap();
    assert_eq!(a.hits[0].clip, src, "the source clip comes first");
    for (i, x) in a.hits.iter().enumerate() {
        if x.clip == *take {
            let (s, e) = frames_of(&f.index, x, &take_clip);
            let common = e.min(at + len).saturating_sub(s.max(at));
            assert!(
                2 * common <= (e - s).min(len),
                "the query's own range is out"
            );
        }
        for y in &a.hits[i + 1..] {
            if x.clip == y.clip {
                let common = x.end.min(y.end).saturating_sub(x.start.max(y.start));
                let shorter = (x.end - x.start).min(y.end - y.start);
                assert!(2 * common <= shorter, "{x:?} {y:?}");
            }
        }
    }
    // Without the exclusion the range itself is among the first hits: the
    // source clip is first (the same frames), and the take's copy samples
    // the motion at another phase of the 10 Hz rows, so another take of
    // the same motion may come between them.
    let b = f.index.segments(&q, None, 5).unwrap();
    assert_eq!(b.hits[0].clip, src);
    let copy = b.hits[..3]
        .iter()
        .find(|h| h.clip == *take)
        .expect("the take in the top 3");
    let (s, e) = frames_of(&f.index, copy, &take_clip);
    let common = e.min(at + len).saturating_sub(s.max(at));
    assert!(
        common * 10 >= len * 9,
        "{s}..{e} against {at}..{}",
        at + len
    );
    for h in &b.hits {
        assert!(h.score.is_finite() && h.distance.is_finite());
    }

    // A range inside the part asked by its place in the index (inside, so
    // that its rows hold none of the jumps between the made-up take's
    // clips): itself first, at no distance; with `exclude_self`, the
    // source clip near the top.
    let (a, b) = (at + 12, at + len - 12);
    let own = f
        .index
        .segments_of(*take, (a, b), q.frame_time, false, 5)
        .unwrap();
    let first = &own.hits[0];
    assert_eq!((first.clip, first.distance), (*take, 0.0));
    let (s, e) = frames_of(&f.index, first, &take_clip);
    let iou = e.min(b).saturating_sub(s.max(a)) as f64 / (e.max(b) - s.min(a)) as f64;
    assert!(iou >= 0.8, "{s}..{e} against {a}..{b}");
    let other = f
        .index
        .segments_of(*take, (a, b), q.frame_time, true, 5)
        .unwrap();
    // The take's rows at the part's edges carry the jump between two clips
    // (a made-up take), so the source is near the top, not always first.
    assert!(
        other.hits[..3].iter().any(|h| h.clip == src),
        "{:?}",
        other.hits
    );
    for h in other.hits.iter().filter(|h| h.clip == *take) {
        let (s, e) = frames_of(&f.index, h, &take_clip);
        let common = e.min(at + len).saturating_sub(s.max(at));
        assert!(
            2 * common <= (e - s).min(len),
            "the query's own range is out"
        );
    }
}

/// The joins of a take made of clips are splices, to the frame, and the
/// recorded clips of the sample hold almost none: where segment hits end.
#[test]
fn the_joins_of_a_take_are_splices_and_recorded_clips_have_few() {
    let sample = data::bandai_clips();
    let frames: usize = sample.iter().map(|c| c.frames).sum();
    let found: usize = sample.iter().map(|c| splice_frames(c).len()).sum();
    println!("{found} splices in {frames} frames of the sample's clips");
    assert!(
        found * 10_000 <= frames,
        "{found} splices in {frames} frames"
    );
    let (mut joins, mut hit) = (0, 0);
    for t in 0..20 {
        let parts: Vec<&Clip> = (0..4)
            .map(|k| &sample[(t * 3 + k * 87) % sample.len()])
            .collect();
        let (take, starts) = data::back_to_back(&parts);
        let s = splice_frames(&take);
        assert!(s.is_sorted() && s.iter().all(|&f| (f as usize) < take.frames));
        for &at in &starts[1..] {
            joins += 1;
            hit += usize::from(s.iter().any(|&f| (f as usize).abs_diff(at) <= 1));
        }
    }
    println!("{hit} of {joins} joins found");
    assert!(hit * 20 >= joins * 19, "{hit} of {joins} joins found");
}
