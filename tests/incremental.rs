//! Incremental generations (issue 16) on the real sample: a base built on
//! some clips, others added and removed through `Delta::apply`, queried
//! as one index. Once with the default settings (the sample is small
//! enough that queries score every set) and once with candidate lists
//! small enough that the candidate stage prunes, as in a large library.

mod support;

use motiondb::core::bvh::Clip;
use motiondb::core::index::{Answer, Delta, Depth, Index, IndexSettings, Scan, build};

fn settings(pruning: bool) -> IndexSettings {
    let mut s = IndexSettings::default();
    if pruning {
        s.candidates.clips = 40;
        s.candidates.nearest = 40;
        s.candidates.sets = 30;
        s.candidates.neighbours = 60;
    }
    s
}

fn build_on(clips: &[&Clip], s: &IndexSettings) -> Index {
    build(clips, &s.check().unwrap(), &|_, _| {}).expect("index builds")
}

/// The sample's clips; every seventh is held out of the base.
fn split(all: &[Clip]) -> (Vec<&Clip>, Vec<&Clip>) {
    let base = all.iter().enumerate().filter(|(i, _)| i % 7 != 3);
    let added = all.iter().enumerate().filter(|(i, _)| i % 7 == 3);
    (
        base.map(|(_, c)| c).collect(),
        added.map(|(_, c)| c).collect(),
    )
}

#[test]
fn an_empty_delta_answers_exactly_like_its_base_and_round_trips() {
    let all = support::data::bandai_clips();
    for pruning in [false, true] {
        let s = settings(pruning);
        let (base, _) = split(&all);
        let index = build_on(&base, &s);
        let delta = Delta::empty(&index);
        let stored = Delta::from_bytes(&index, &delta.to_bytes()).unwrap();
        for q in base.iter().step_by(23) {
            for scan in [Scan::Candidates, Scan::Full] {
                let want = index.query_with(q, None, scan).unwrap();
                assert_eq!(delta.query_with(&index, q, None, scan).unwrap(), want);
                assert_eq!(stored.query_with(&index, q, None, scan).unwrap(), want);
            }
        }
    }
}

#[test]
fn added_clips_find_themselves_first_and_removed_clips_never_appear() {
    let all = support::data::bandai_clips();
    for pruning in [false, true] {
        let s = settings(pruning);
        let (base, added) = split(&all);
        let index = build_on(&base, &s);
        let frame_time = |c: usize| base[c].frame_time;
        // Added in steps of a few clips, as uploads come.
        // Stored as the service does: the first step's delta whole, then
        // each step's own changes.
        let mut delta = Delta::empty(&index);
        let mut records: Vec<Vec<u8>> = Vec::new();
        for chunk in added.chunks(7) {
            let next = delta.apply(&index, chunk, &[], &frame_time).unwrap();
            next.check_derived(&index).unwrap();
            records.push(match records.is_empty() {
                true => next.to_bytes(),
                false => next.diff_bytes(&delta).unwrap(),
            });
            delta = next;
        }
        assert_eq!(delta.added(), added.len());
        assert_eq!(delta.alive(), all.len());
        for (i, q) in added.iter().enumerate() {
            let a = delta.query(&index, q, None).unwrap();
            assert_eq!(
                a.clips[0].clip,
                base.len() + i,
                "added clip {i} (pruning {pruning}) is not first in its own answer"
            );
        }
        // Removing: base clips and added ones, in one step.
        let gone = [0, 5, base.len() + 1, base.len() + 9];
        let after = delta.apply(&index, &[], &gone, &frame_time).unwrap();
        after.check_derived(&index).unwrap();
        assert_eq!(after.alive(), all.len() - gone.len());
        for q in base.iter().step_by(11).chain(added.iter().step_by(5)) {
            for scan in [Scan::Candidates, Scan::Full] {
                let a = after.query_with(&index, q, None, scan).unwrap();
                assert!(a.clips.iter().all(|h| !gone.contains(&h.clip)));
                assert!(
                    a.sets
                        .iter()
                        .all(|s| s.members.iter().all(|(c, _)| !gone.contains(c)))
                );
                let mut seen: Vec<usize> = a.clips.iter().map(|h| h.clip).collect();
                seen.sort_unstable();
                seen.dedup();
                assert_eq!(seen.len(), a.clips.len(), "a clip appears twice");
            }
        }
        records.push(after.diff_bytes(&delta).unwrap());
        // The whole record and the steps' records replay into the same
        // delta; a step's record is a small part of the whole.
        let replayed = Delta::replay(&index, records.iter().map(Vec::as_slice)).unwrap();
        assert_eq!(replayed.to_bytes(), after.to_bytes());
        let whole = after.to_bytes().len();
        assert!(
            records[1..].iter().all(|r| r.len() * 3 < whole),
            "step records of {:?} bytes against a whole delta of {whole}",
            records.iter().map(Vec::len).collect::<Vec<_>>()
        );
        // A record left out, or replayed out of order, is refused.
        let skipped = [&records[0][..], &records[2][..]];
        assert!(Delta::replay(&index, skipped).is_err());
        let swapped = [&records[1][..], &records[0][..]];
        assert!(Delta::replay(&index, swapped).is_err());
        // A state the delta did not grow from has no diff.
        assert!(delta.diff_bytes(&after).is_err());
        // The stored form answers the same.
        let stored = Delta::from_bytes(&index, &after.to_bytes()).unwrap();
        assert_eq!(stored.to_bytes(), after.to_bytes());
        for q in added.iter().step_by(6) {
            assert_eq!(
                replayed.query(&index, q, None).unwrap(),
                after.query(&index, q, None).unwrap()
            );
        }
        for q in added.iter().step_by(6) {
            assert_eq!(
                stored.query(&index, q, None).unwrap(),
                after.query(&index, q, None).unwrap()
            );
        }
        // Deterministic: the same steps give the same bytes.
        let mut again = Delta::empty(&index);
        for chunk in added.chunks(7) {
            again = again.apply(&index, chunk, &[], &frame_time).unwrap();
        }
        let again = again.apply(&index, &[], &gone, &frame_time).unwrap();
        assert_eq!(again.to_bytes(), after.to_bytes());
    }
}

/// `short` is what a served query asks for: a prefix of the whole answer,
/// at least as long as asked.
fn assert_prefix(short: &Answer, whole: &Answer, sets: usize, clips: usize, head: usize) {
    assert!(short.sets.len() >= sets.min(whole.sets.len()));
    assert_eq!(short.sets[..], whole.sets[..short.sets.len()]);
    assert!(short.clips.len() >= (head + clips).min(whole.clips.len()));
    assert_eq!(short.clips[..], whole.clips[..short.clips.len()]);
}

#[test]
fn an_answer_to_a_depth_is_a_prefix_of_the_whole_answer() {
    let all = support::data::bandai_clips();
    for pruning in [false, true] {
        let mut s = settings(pruning);
        // A head shorter than the candidates, so the prefix ends early.
        let head = 12;
        s.rerank.as_mut().unwrap().candidates = head;
        let (base, added) = split(&all);
        let index = build_on(&base, &s);
        let frame_time = |c: usize| base[c].frame_time;
        let delta = Delta::empty(&index)
            .apply(&index, &added, &[0, 9], &frame_time)
            .unwrap();
        let mut shorter = 0;
        for (q, exclude) in base
            .iter()
            .step_by(13)
            .map(|q| (*q, None))
            .chain([(base[4], Some(4)), (base[40], Some(40))])
        {
            for (sets, clips) in [(1, 1), (3, 30), (10, 10), (0, 0)] {
                let depth = Depth::Top { sets, clips };
                let whole = index.query(q, exclude).unwrap();
                let short = index
                    .query_ranked(q, exclude, Scan::Candidates, depth)
                    .unwrap();
                assert_prefix(&short, &whole, sets, clips, head);
                shorter += usize::from(short.sets.len() < whole.sets.len());
                let whole = delta.query(&index, q, exclude).unwrap();
                let short = delta
                    .query_ranked(&index, q, exclude, Scan::Candidates, depth)
                    .unwrap();
                assert_prefix(&short, &whole, sets, clips, head);
            }
        }
        assert!(shorter > 0, "no answer was cut short (pruning {pruning})");
    }
}

#[test]
fn a_damaged_delta_is_an_error_not_a_panic() {
    let all = support::data::bandai_clips();
    let s = settings(false);
    let (base, added) = split(&all);
    let index = build_on(&base[..120], &s);
    let frame_time = |c: usize| base[c].frame_time;
    let delta = Delta::empty(&index)
        .apply(&index, &added[..3], &[2], &frame_time)
        .unwrap();
    let bytes = delta.to_bytes();
    for cut in [0, 3, 5, 20, bytes.len() / 2, bytes.len() - 1] {
        assert!(Delta::from_bytes(&index, &bytes[..cut]).is_err());
    }
    let other = build_on(&base[..100], &s);
    assert!(Delta::from_bytes(&other, &bytes).is_err());
}
