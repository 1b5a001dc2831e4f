//! Searching across rigs (issue 14): an index of the Bandai sample (default
//! settings, the canonical body) queried with every sample clip rewritten
//! onto the Mixamo, CMU and iClone rigs (`core::rig::retarget`: other
//! names, finger, toe and end joints, twist bones, bones scaled by
//! 0.8-1.25, random Euler orders, 60-degree rest offsets, Z-up for iClone)
//! finds the source clip first for at least 99 % of the copies, and its
//! P@10 by content is within 0.02 of the sources' own. All 350 clips, each
//! in all three styles: about 1,400 queries. A missing data folder fails
//! the test, never skips it.

#[path = "support/data.rs"]
#[allow(dead_code)]
mod data;

use motiondb::core::bvh::{Clip, ParseLimits, parse};
use motiondb::core::index::{Index, IndexSettings, Preset, build};
use motiondb::core::rig::{NameStyle, RetargetOptions, map_clip, retarget};
use rayon::prelude::*;

/// A copy's style, whether its source came first, and its P@10.
type CopyResult = (NameStyle, bool, f64);

fn content(name: &str) -> &str {
    name.split('_').nth(1).unwrap_or("")
}

/// The share of the top 10 (the query's source left out) of the source's
/// content.
fn p10(index: &Index, query: &Clip, source: usize, labels: &[&str]) -> f64 {
    let answer = index.query(query, Some(source)).expect("query answers");
    let top: Vec<usize> = answer.clips.iter().take(10).map(|h| h.clip).collect();
    assert_eq!(top.len(), 10);
    top.iter().filter(|&&c| labels[c] == labels[source]).count() as f64 / 10.0
}

#[test]
fn retargeted_copies_of_every_sample_clip_find_their_source_first_and_keep_p10() {
    let files = data::bandai(usize::MAX);
    assert_eq!(files.len(), 350);
    let limits = ParseLimits::default();
    let clips: Vec<Clip> = files
        .iter()
        .map(|(n, b)| parse(b, &limits).unwrap_or_else(|e| panic!("{n}: {e}")))
        .collect();
    let labels: Vec<&str> = files.iter().map(|(n, _)| content(n)).collect();
    let refs: Vec<&Clip> = clips.iter().collect();
    let settings = IndexSettings::preset(Preset::Default).check().unwrap();
    let index = build(&refs, &settings, &|_, _| {}).expect("index builds");
    assert!(!index.single_rig());

    // (source first, P@10) per copy, and the sources' own P@10.
    let results: Vec<(f64, Vec<CopyResult>)> = (0..clips.len())
        .into_par_iter()
        .map(|i| {
            let source = &clips[i];
            let mapping = map_clip(source, None).unwrap();
            let own = p10(&index, source, i, &labels);
            let copies = NameStyle::ALL
                .into_iter()
                .map(|style| {
                    let options = RetargetOptions::new(style, 7000 + i as u64);
                    let copy = retarget(source, &mapping, &options)
                        .unwrap_or_else(|e| panic!("{}: {e}", files[i].0))
                        .clip;
                    assert_ne!(copy.skeleton.fingerprint(), source.skeleton.fingerprint());
                    let answer = index.query(&copy, None).expect("a copy is a query");
                    let first = answer.clips.first().map(|h| h.clip) == Some(i);
                    (style, first, p10(&index, &copy, i, &labels))
                })
                .collect();
            (own, copies)
        })
        .collect();

    let n = clips.len() as f64;
    let own = results.iter().map(|r| r.0).sum::<f64>() / n;
    for style in NameStyle::ALL {
        let of_style = || {
            results
                .iter()
                .flat_map(|r| r.1.iter())
                .filter(move |c| c.0 == style)
        };
        let first = of_style().filter(|c| c.1).count() as f64 / n;
        let p = of_style().map(|c| c.2).sum::<f64>() / n;
        eprintln!("{style:?} copies: source first {first:.4}, P@10 {p:.4} (sources: {own:.4})");
        assert!(first >= 0.99, "{style:?}: source first for {first:.4}");
        assert!(
            (p - own).abs() <= 0.02,
            "{style:?}: P@10 {p:.4} against {own:.4}"
        );
    }
    let files = &files;
    let misses: Vec<String> = results
        .iter()
        .enumerate()
        .flat_map(|(i, r)| {
            r.1.iter()
                .filter(|c| !c.1)
                .map(move |c| format!("{} {:?}", files[i].0, c.0))
        })
        .collect();
    eprintln!("copies whose source was not first: {misses:?}");
}
