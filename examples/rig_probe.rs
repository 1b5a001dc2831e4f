//! Cross-rig retrieval, quickly (a probe, not a test): one collection of
//! the Bandai sample plus the walks of other rigs in `bvh-corpus`, built
//! with the default settings patched by the JSON in the first argument (if
//! any). Prints, for each foreign walk, the contents of its top 10; and for
//! the Bandai walks as queries, where each foreign walk ranks: its median
//! and worst rank, and how many Bandai clips of other contents rank ahead
//! of it (the issue-14 "reverse" direction). `PROBE_OFFSETS=1` prints the
//! first foreign walk's mean canonical positions against the Bandai walks',
//! `PROBE_ATTACHMENTS=1` the Bandai rig's mean limb attachments
//! (`features::CANONICAL_ATTACHMENTS`), `PROBE_SETS=1` the build figures
//! with sets from the full matrix and from motion-word neighbours.
//!
//! ```text
//! cargo run --release --example rig_probe -- '{"features": {"origin": false}}'
//! ```

#[path = "../tests/support/data.rs"]
#[allow(dead_code)]
mod data;

use motiondb::core::bvh::{Clip, ParseLimits, parse};
use motiondb::core::index::{IndexSettings, build};

/// Walks recorded on other rigs (CMU 12_01 and 02_01, Xia's angry walk).
const FOREIGN_WALKS: [&str; 3] = [
    "pybvh__cmu_12_01_walk.bvh",
    "IClone-CMU-Mocap__002_01.bvh",
    "deep-motion-editing__angry_13_000.bvh",
];
/// More walks on other rigs (PyMO's 120 fps walk, bvh-toolbox's 24 fps
/// one), added with `PROBE_MORE_WALKS=1`: a check on clips the default was
/// not measured on.
const MORE_WALKS: [&str; 2] = [
    "PyMO__AV_8Walk_Meredith_HVHA_Rep1.bvh",
    "bvh-toolbox__walk01.bvh",
];
/// Other-rig clips that are not walks.
const FOREIGN_OTHER: [&str; 2] = ["bvh11__131_01.bvh", "deep-motion-editing__example.bvh"];

fn main() {
    let patch: serde_json::Value = std::env::args()
        .nth(1)
        .map_or(serde_json::json!({}), |j| serde_json::from_str(&j).unwrap());
    let limits = ParseLimits::default();
    let mut names: Vec<String> = data::bandai(usize::MAX)
        .into_iter()
        .map(|(n, _)| n.split('_').nth(1).unwrap_or("").to_owned())
        .collect();
    let mut clips: Vec<Clip> = data::bandai_clips();
    let bandai = clips.len();
    if std::env::var("PROBE_SETS").is_ok() {
        let refs: Vec<&Clip> = clips.iter().collect();
        for n in [349, 60] {
            let mut j = patch.clone();
            j["candidates"] = serde_json::json!({"neighbours": n});
            let st = IndexSettings::from_json(&j).unwrap().check().unwrap();
            let ix = build(&refs, &st, &|_, _| {}).unwrap();
            let sizes: Vec<usize> = ix.sets().iter().map(|s| s.members.len()).collect();
            println!(
                "neighbours {n}: {:?} sets {} mean size {:.2}",
                ix.stats(),
                sizes.len(),
                sizes.iter().sum::<usize>() as f64 / sizes.len() as f64
            );
        }
        return;
    }
    if std::env::var("PROBE_ATTACHMENTS").is_ok() {
        return bandai_attachments(&clips);
    }
    let mut foreign_walks: Vec<&str> = FOREIGN_WALKS.to_vec();
    if std::env::var("PROBE_MORE_WALKS").is_ok() {
        foreign_walks.extend(MORE_WALKS);
    }
    for f in foreign_walks.iter().chain(&FOREIGN_OTHER) {
        clips.push(parse(&data::corpus(f), &limits).unwrap());
        names.push(format!(
            "{}:{f}",
            if foreign_walks.contains(f) {
                "WALK"
            } else {
                "other"
            }
        ));
    }
    let settings = IndexSettings::from_json(&patch).unwrap().check().unwrap();
    let refs: Vec<&Clip> = clips.iter().collect();
    let index = build(&refs, &settings, &|_, _| {}).unwrap();
    let short = |n: &str| n.split(':').next().unwrap_or("").to_owned();
    for (k, f) in foreign_walks.iter().enumerate() {
        let q = bandai + k;
        let a = index.query(&clips[q], Some(q)).unwrap();
        let top: Vec<String> = a
            .clips
            .iter()
            .take(10)
            .map(|h| short(&names[h.clip]))
            .collect();
        let walks = top.iter().filter(|c| *c == "walk").count();
        println!("{f}: {walks} bandai walks in top 10: {top:?}");
    }
    let walks: Vec<usize> = (0..bandai).filter(|&i| names[i] == "walk").collect();
    if std::env::var("PROBE_OFFSETS").is_ok() {
        joint_offsets(&settings.features, &clips, &walks, bandai);
    }
    for (k, f) in foreign_walks.iter().enumerate() {
        let target = bandai + k;
        let mut ranks = Vec::new();
        let mut ahead = Vec::new();
        let mut kinds = std::collections::BTreeMap::<&str, usize>::new();
        for &q in &walks {
            let a = index.query(&clips[q], Some(q)).unwrap();
            let pos = a.clips.iter().position(|h| h.clip == target).unwrap();
            ranks.push(pos + 1);
            for h in &a.clips[..pos] {
                if h.clip < bandai && names[h.clip] != "walk" {
                    *kinds.entry(names[h.clip].as_str()).or_default() += 1;
                }
            }
            ahead.push(
                a.clips[..pos]
                    .iter()
                    .filter(|h| h.clip < bandai && names[h.clip] != "walk")
                    .count(),
            );
        }
        ranks.sort_unstable();
        ahead.sort_unstable();
        println!(
            "reverse {f}: rank median {} worst {}; other contents ahead: median {} worst {} (of {} queries)",
            ranks[ranks.len() / 2],
            ranks[ranks.len() - 1],
            ahead[ahead.len() / 2],
            ahead[ahead.len() - 1],
            ranks.len()
        );
        println!("  ahead, over all queries: {kinds:?}");
    }
}

/// Per canonical joint (and the origin point), the mean over frames of the
/// position block's values: the foreign walk's against the Bandai walks'
/// mean, in units of the Bandai walks' spread of those means.
fn joint_offsets(
    p: &motiondb::core::features::CheckedFeatureParams,
    clips: &[Clip],
    walks: &[usize],
    foreign: usize,
) {
    let mean = |c: &Clip| {
        let rows = p.extract(c).unwrap();
        let d = rows.cols();
        let mut m = vec![0.0; d];
        for r in 0..rows.rows() {
            for (k, v) in rows.row(r).iter().enumerate() {
                m[k] += v / rows.rows() as f64;
            }
        }
        m
    };
    let ms: Vec<Vec<f64>> = walks.iter().map(|&w| mean(&clips[w])).collect();
    let f = mean(&clips[foreign]);
    let d = f.len();
    let avg: Vec<f64> = (0..d)
        .map(|k| ms.iter().map(|m| m[k]).sum::<f64>() / ms.len() as f64)
        .collect();
    let sd: Vec<f64> = (0..d)
        .map(|k| (ms.iter().map(|m| (m[k] - avg[k]).powi(2)).sum::<f64>() / ms.len() as f64).sqrt())
        .collect();
    let names = motiondb::core::rig::CanonicalJoint::ALL;
    for j in 0..d / 6 {
        let name = names.get(j).map_or("origin", |c| c.as_str());
        let z: Vec<String> = (0..3)
            .map(|a| {
                format!(
                    "{:+7.1}({:5.1})",
                    f[3 * j + a] - avg[3 * j + a],
                    sd[3 * j + a]
                )
            })
            .collect();
        println!("{name:>16}: {}", z.join(" "));
    }
}

/// The mean of `features::attachments` over every frame of the Bandai
/// sample: the values `CANONICAL_ATTACHMENTS` holds.
fn bandai_attachments(clips: &[Clip]) {
    use motiondb::core::rig::{canonical_positions, map_clip};
    let mut sum = [[0.0; 3]; 6];
    let mut n = 0.0;
    for c in clips {
        let m = map_clip(c, None).unwrap();
        let all = canonical_positions(c, &m).unwrap();
        for pose in all.chunks_exact(motiondb::core::rig::JOINT_COUNT) {
            if let Some(a) = motiondb::core::features::attachments(pose) {
                for (s, v) in sum.iter_mut().zip(a) {
                    for k in 0..3 {
                        s[k] += v[k];
                    }
                }
                n += 1.0;
            }
        }
    }
    for s in sum {
        println!("[{:.5}, {:.5}, {:.5}],", s[0] / n, s[1] / n, s[2] / n);
    }
}
