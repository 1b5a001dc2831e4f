//! The whole pipeline on real clips: build, query, store and load.

use std::path::Path;

use motiondb::core::bvh::{Clip, ParseLimits, parse};
use motiondb::core::index::{Index, IndexSettings, Preset, Scan, build};
use rand::SeedableRng;

/// The Bandai sample's 350 files, in name order.
fn sample_files() -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample");
    assert!(
        dir.is_dir(),
        "test data folder {} is missing",
        dir.display()
    );
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
}

fn read_clip(f: &Path) -> Clip {
    parse(&std::fs::read(f).unwrap(), &ParseLimits::default()).unwrap()
}

/// Two takes of every content x style cell of the Bandai sample (140 clips),
/// with their content labels.
fn sample() -> (Vec<Clip>, Vec<String>) {
    let mut clips = Vec::new();
    let mut labels = Vec::new();
    for f in sample_files() {
        let stem = f.file_stem().unwrap().to_string_lossy().into_owned();
        let fields: Vec<&str> = stem.split('_').collect();
        if !(fields[3] == "001" || fields[3] == "002") {
            continue;
        }
        clips.push(read_clip(&f));
        labels.push(fields[1].to_owned());
    }
    assert_eq!(clips.len(), 140);
    (clips, labels)
}

fn build_with(clips: &[Clip], preset: Preset) -> Index {
    let refs: Vec<&Clip> = clips.iter().collect();
    build(
        &refs,
        &IndexSettings::preset(preset).check().unwrap(),
        &|_, _| {},
    )
    .expect("index builds")
}

#[test]
fn clips_of_the_same_content_share_motion_sets_more_often_than_clips_of_different_content() {
    let (clips, labels) = sample();
    let index = build_with(&clips, Preset::Default);
    let n = clips.len();
    let mut together = vec![false; n * n];
    for set in index.sets() {
        for &a in &set.members {
            for &b in &set.members {
                together[a * n + b] = true;
            }
        }
    }
    let (mut same, mut same_pairs, mut diff, mut diff_pairs) = (0usize, 0usize, 0usize, 0usize);
    for a in 0..n {
        for b in 0..n {
            if a == b {
                continue;
            }
            if labels[a] == labels[b] {
                same_pairs += 1;
                same += usize::from(together[a * n + b]);
            } else {
                diff_pairs += 1;
                diff += usize::from(together[a * n + b]);
            }
        }
    }
    let (p_same, p_diff) = (
        same as f64 / same_pairs as f64,
        diff as f64 / diff_pairs as f64,
    );
    assert!(
        p_same > 3.0 * p_diff,
        "same content shares a set {p_same:.3} of the time, different content {p_diff:.3}"
    );
    // Every clip is in some set.
    for c in 0..n {
        assert!(
            index.sets().iter().any(|s| s.members.contains(&c)),
            "clip {c} is in no set"
        );
    }
}

#[test]
fn an_answer_ranks_every_set_and_every_clip_once_with_finite_numbers() {
    let (clips, _) = sample();
    for preset in [Preset::Default, Preset::Paper] {
        let index = build_with(&clips[..clips.len() - 1], preset);
        let query = &clips[clips.len() - 1];
        let a = index.query(query, None).unwrap();
        assert_eq!(a.frames, query.frames);
        assert!(!a.string.is_empty());
        assert_eq!(a.sets.len(), index.sets().len());
        assert!(
            a.sets.windows(2).all(|w| w[0].score >= w[1].score),
            "{preset:?}: sets by score"
        );
        for s in &a.sets {
            assert!(s.score.is_finite());
            assert!(
                s.members.windows(2).all(|w| w[0].1 <= w[1].1),
                "members by distance"
            );
            assert!(
                s.members
                    .iter()
                    .all(|m| m.1.is_finite() && (0.0..=1.0).contains(&m.1))
            );
        }
        let mut seen: Vec<usize> = a.clips.iter().map(|c| c.clip).collect();
        seen.sort();
        assert_eq!(
            seen,
            (0..index.clips()).collect::<Vec<_>>(),
            "{preset:?}: every clip once"
        );
        // Leaving a clip out removes it and nothing else.
        let b = index.query(query, Some(3)).unwrap();
        assert_eq!(b.clips.len(), index.clips() - 1);
        assert!(b.clips.iter().all(|c| c.clip != 3));
    }
}

#[test]
fn the_same_clips_and_settings_give_the_same_index_and_a_stored_index_answers_the_same() {
    let (clips, _) = sample();
    let a = build_with(&clips, Preset::Default);
    let b = build_with(&clips, Preset::Default);
    // Deterministic for a seed (the stored build timings aside).
    assert!(a.sets() == b.sets(), "same motion sets");
    for c in 0..a.clips() {
        assert!(
            a.string(c) == b.string(c) && a.clip_coords(c) == b.clip_coords(c),
            "clip {c} differs between builds"
        );
    }
    let bytes = a.to_bytes();
    let loaded = Index::from_bytes(&bytes).unwrap();
    assert!(
        loaded.to_bytes() == bytes,
        "a loaded index stores back to the same bytes"
    );
    for q in [0, 57, 139] {
        let (x, y, z) = (
            a.query(&clips[q], Some(q)).unwrap(),
            b.query(&clips[q], Some(q)).unwrap(),
            loaded.query(&clips[q], Some(q)).unwrap(),
        );
        assert!(x == y && x == z, "query {q} answers differ");
    }
    // An index stored before the room-free flag (version 2: no flag byte
    // after the settings) loads as one with the room origin, as it was
    // built; one stored before the splice frames (version 1, which also
    // ends where their section begins) still loads and answers the same.
    assert!(!a.room_free(), "one skeleton keeps the room origin");
    let flag = 5 + 8 + serde_json::to_vec(a.settings()).unwrap().len();
    assert_eq!(bytes[flag], 0);
    let mut v2 = bytes.clone();
    v2.remove(flag);
    v2[4] = 2;
    let old = Index::from_bytes(&v2).expect("a version 2 index loads");
    assert!(!old.room_free());
    assert!(old.query(&clips[57], Some(57)).unwrap() == a.query(&clips[57], Some(57)).unwrap());
    let mut damaged = bytes.clone();
    damaged[flag] = 2;
    assert!(Index::from_bytes(&damaged).is_err(), "a flag of 2 loads");
    let section = 8 + clips
        .iter()
        .map(|c| 8 + 4 * motiondb::core::index::splice_frames(c).len())
        .sum::<usize>();
    let mut v1 = v2[..v2.len() - section].to_vec();
    v1[4] = 1;
    let old = Index::from_bytes(&v1).expect("a version 1 index loads");
    assert!(old.query(&clips[57], Some(57)).unwrap() == a.query(&clips[57], Some(57)).unwrap());
    v1[4] = 4;
    assert!(Index::from_bytes(&v1).is_err(), "an unknown version loads");
    // A damaged index is an error, never a panic.
    for cut in [0, 3, 5, 100, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            Index::from_bytes(&bytes[..cut]).is_err(),
            "prefix of {cut} bytes loaded"
        );
    }
}

fn corpus_clip(file: &str) -> Clip {
    read_clip(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/bvh-corpus")
            .join(file),
    )
}

#[test]
fn a_query_with_another_skeleton_is_an_error_for_the_paper_preset_only() {
    let (clips, _) = sample();
    let other = corpus_clip("bvh11__131_01.bvh");
    // The paper's angles belong to one skeleton.
    let paper = build_with(&clips[..20], Preset::Paper);
    assert!(paper.single_rig());
    assert!(paper.query(&other, None).is_err());
    // The default preset's canonical body takes any rig that maps...
    let index = build_with(&clips[..20], Preset::Default);
    assert!(!index.single_rig());
    let answer = index.query(&other, None).unwrap();
    assert_eq!(answer.clips.len(), 20);
    // ... and refuses one that does not, naming the joints it lacks.
    let crab = corpus_clip("bvh_anim__test_simple.bvh");
    let err = index.query(&crab, None).unwrap_err().to_string();
    assert!(err.contains("left_knee"), "{err}");
}

#[test]
fn an_index_spans_rigs_with_the_default_preset_and_not_with_the_paper_s() {
    let (clips, _) = sample();
    let mut mixed: Vec<Clip> = clips[..12].to_vec();
    mixed.push(corpus_clip("bvh11__131_01.bvh"));
    mixed.push(corpus_clip("pybvh__cmu_12_01_walk.bvh"));
    let refs: Vec<&Clip> = mixed.iter().collect();
    let settings = IndexSettings::preset(Preset::Default).check().unwrap();
    let index = build(&refs, &settings, &|_, _| {}).expect("a mixed-rig index builds");
    assert_eq!(index.query(&mixed[13], None).unwrap().clips.len(), 14);
    let paper = IndexSettings::preset(Preset::Paper).check().unwrap();
    let err = build(&refs, &paper, &|_, _| {})
        .err()
        .expect("paper refuses")
        .to_string();
    assert!(err.contains("one skeleton"), "{err}");
}

/// Every clip of the Bandai sample (350), in file order.
fn whole_sample() -> Vec<Clip> {
    sample_files().iter().map(|f| read_clip(f)).collect()
}

fn build_json(clips: &[Clip], json: serde_json::Value) -> Index {
    let refs: Vec<&Clip> = clips.iter().collect();
    let settings = IndexSettings::from_json(&json).unwrap().check().unwrap();
    build(&refs, &settings, &|_, _| {}).expect("index builds")
}

#[test]
fn motion_sets_from_motion_word_neighbours_agree_with_the_sets_from_the_full_matrix() {
    let clips = whole_sample();
    // 349 neighbours cover every other clip: the full matrix. 60 leave the
    // words to find each clip's 15 nearest among 349.
    let full = build_json(
        &clips,
        serde_json::json!({"candidates": {"neighbours": 349}}),
    );
    let sparse = build_json(
        &clips,
        serde_json::json!({"candidates": {"neighbours": 60}}),
    );
    let a: std::collections::HashSet<&Vec<usize>> =
        full.sets().iter().map(|s| &s.members).collect();
    let same = sparse
        .sets()
        .iter()
        .filter(|s| a.contains(&s.members))
        .count();
    let share = same as f64 / full.sets().len().max(sparse.sets().len()) as f64;
    // Where the words miss a few clips' nearest neighbour, the threshold
    // (the 0.9-quantile of nearest-neighbour distances) comes out a little
    // higher and many sets gain a member: not identical, but nearly the
    // same. Each set of the matrix against its closest set from the
    // neighbours (Jaccard), averaged.
    let jaccard = |a: &[usize], b: &[usize]| {
        let common = a.iter().filter(|x| b.binary_search(x).is_ok()).count();
        common as f64 / (a.len() + b.len() - common) as f64
    };
    let overlap = full
        .sets()
        .iter()
        .map(|f| {
            sparse
                .sets()
                .iter()
                .map(|s| jaccard(&f.members, &s.members))
                .fold(0.0, f64::max)
        })
        .sum::<f64>()
        / full.sets().len() as f64;
    println!(
        "sets: {} from the matrix, {} from neighbours, {same} identical ({share:.3}), mean best Jaccard {overlap:.3}",
        full.sets().len(),
        sparse.sets().len()
    );
    assert!(overlap >= 0.9, "the sets overlap by only {overlap:.3}");
    assert!(share >= 0.5, "only {share:.3} of the sets are identical");
    // Every clip still has a set.
    for c in 0..clips.len() {
        assert!(
            sparse.sets().iter().any(|s| s.members.contains(&c)),
            "clip {c} is in no set"
        );
    }
}

#[test]
fn a_twice_the_sample_collection_builds_and_its_candidate_answers_keep_the_full_scans_top_10() {
    // 700 clips: more than the 200 word candidates and the 201 clips a
    // build's neighbour lists cover, so both the sets and the queries go
    // through the candidate stage.
    let sample = whole_sample();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut clips = sample.clone();
    clips.extend(sample.iter().map(|c| c.jittered(&mut rng, 0.5)));
    let index = build_json(&clips, serde_json::json!({}));
    assert_eq!(index.clips(), 700);
    let (mut kept, mut total) = (0, 0);
    for q in (0..350).step_by(7) {
        let a = index.query(&clips[q], Some(q)).unwrap();
        let f = index.query_with(&clips[q], Some(q), Scan::Full).unwrap();
        assert!(
            a.candidates.is_some_and(|c| c <= 300),
            "query {q} went through the candidates"
        );
        assert!(a.sets.len() < f.sets.len(), "query {q} scored fewer sets");
        assert!(
            a.clips.iter().all(|h| h.clip != q),
            "query {q} left itself out"
        );
        let top: Vec<usize> = a.clips.iter().take(10).map(|h| h.clip).collect();
        for h in f.clips.iter().take(10) {
            total += 1;
            kept += usize::from(top.contains(&h.clip));
        }
    }
    let recall = kept as f64 / total as f64;
    println!("recall of the full scan's top 10: {recall:.4} ({kept} of {total})");
    assert!(recall >= 0.98, "recall {recall:.4}");
}

#[test]
fn a_collection_no_larger_than_the_candidate_limit_is_scanned_whole() {
    let (clips, _) = sample();
    let index = build_with(&clips, Preset::Default);
    for q in [0, 70] {
        let a = index.query(&clips[q], Some(q)).unwrap();
        assert_eq!(a.candidates, None);
        assert!(a == index.query_with(&clips[q], Some(q), Scan::Full).unwrap());
    }
}

/// Issue 14's mixed rigs: the sample plus the CMU-rig clips of the corpus
/// in one default collection, re-ranked without the room origin (several
/// skeletons, `rerank.mixed`). A CMU walk (CMU 12_01, 120 fps, 31 joints)
/// finds Bandai walks: all of its top 10 when measured (9 and a run with
/// the origin). The reverse is weaker: Bandai walks rank that CMU walk
/// 43rd of 353 (median) with 8 clips of other contents ahead, mostly runs
/// (57th and 21 with the origin; 99th and 63 before poses were rebuilt on
/// the canonical proportions and velocities taken over 1/30 s;
/// docs/EVALUATION.md).
#[test]
fn a_cmu_walk_finds_bandai_walks_in_a_mixed_rig_collection() {
    let files = sample_files();
    let mut names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let mut clips: Vec<Clip> = files.iter().map(|f| read_clip(f)).collect();
    for f in [
        "bvh11__131_01.bvh",
        "deep-motion-editing__angry_13_000.bvh",
        "deep-motion-editing__example.bvh",
        "pybvh__cmu_12_01_walk.bvh",
    ] {
        names.push(format!("cmu_{f}"));
        clips.push(corpus_clip(f));
    }
    let walk = clips.len() - 1;
    let refs: Vec<&Clip> = clips.iter().collect();
    let settings = IndexSettings::preset(Preset::Default).check().unwrap();
    let index = build(&refs, &settings, &|_, _| {}).expect("a mixed-rig index builds");
    assert!(index.room_free(), "several skeletons: re-ranked room-free");
    let stored = Index::from_bytes(&index.to_bytes()).unwrap();
    assert!(stored.room_free(), "the stored index says so too");
    let answer = index.query(&clips[walk], Some(walk)).unwrap();
    assert!(answer == stored.query(&clips[walk], Some(walk)).unwrap());
    let top: Vec<&str> = answer
        .clips
        .iter()
        .take(10)
        .map(|h| names[h.clip].split('_').nth(1).unwrap_or(""))
        .collect();
    let walks = top.iter().filter(|c| **c == "walk").count();
    assert!(walks >= 9, "top 10 of the CMU walk: {top:?}");
    // The reverse: how many Bandai clips of other contents each Bandai
    // walk ranks before the CMU walk (median 8 when measured; 21 with the
    // room origin; 63 before the canonical proportions and the 1/30 s
    // velocities, when every query put it behind all 35 runs).
    let content = |i: usize| names[i].split('_').nth(1).unwrap_or("");
    let mut ahead: Vec<usize> = (0..files.len())
        .filter(|&q| content(q) == "walk")
        .map(|q| {
            let a = index.query(&clips[q], Some(q)).unwrap();
            a.clips
                .iter()
                .take_while(|h| h.clip != walk)
                .filter(|h| h.clip < files.len() && content(h.clip) != "walk")
                .count()
        })
        .collect();
    ahead.sort_unstable();
    let median = ahead[ahead.len() / 2];
    println!("other contents before the CMU walk: median {median}, {ahead:?}");
    assert!(
        median <= 15,
        "Bandai walks rank {median} other clips before the CMU walk"
    );
}

/// `clusters.dims`: pose clusters drawn from the leading coordinates of a
/// wider embedding. The index builds, labels every frame, survives its byte
/// format and answers a clip with itself first; 0 is refused.
#[test]
fn pose_clusters_on_the_leading_coordinates_of_a_wider_embedding() {
    let (clips, _) = sample();
    let refs: Vec<&Clip> = clips.iter().collect();
    let json = serde_json::json!({"embedding": {"dims": 16}, "clusters": {"dims": 8}});
    let settings = IndexSettings::from_json(&json).unwrap();
    let index = build(&refs, &settings.check().unwrap(), &|_, _| {}).expect("index builds");
    assert_eq!(index.frame_coords(0).len(), 16);
    let k = index.stats().clusters;
    assert!((0..100).all(|row| index.frame_cluster(row) < k));
    let back = Index::from_bytes(&index.to_bytes()).expect("round trip");
    for q in [0, 33, 77] {
        let a = index.query(&clips[q], None).unwrap();
        assert_eq!(a.clips[0].clip, q, "clip {q} first for itself");
        assert!(a == back.query(&clips[q], None).unwrap());
    }
    let zero = serde_json::json!({"clusters": {"dims": 0}});
    let err = IndexSettings::from_json(&zero).unwrap_err();
    assert_eq!(err.field, "clusters.dims");
}
