//! Seeded, stratified splits: which fold holds each clip, which clips are
//! queries when only a subset is asked for, and the tie-breaking priority.
//!
//! A stratum is a `(label, fine)` cell (just the label when there is no
//! fine label). Each cell's clips are shuffled and dealt round-robin over
//! the folds, continuing where the previous cell stopped, so every cell and
//! every label is spread as evenly as its size allows and fold sizes differ
//! by at most one. On the Bandai sample (5 takes per content x style cell,
//! 5 folds) every cell has exactly one take in each fold, so a query's other
//! takes are always in the database.

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::labels::Labelled;

/// Stream ids so the three uses of one seed draw independent numbers.
const FOLD_STREAM: u64 = 1;
const SUBSET_STREAM: u64 = 2;
const PRIORITY_STREAM: u64 = 3;

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// Clip indices grouped by `(label, fine)`, in key order, each group in
/// index order.
fn strata(labels: &[Labelled]) -> Vec<Vec<usize>> {
    let mut groups: BTreeMap<(&str, Option<&str>), Vec<usize>> = BTreeMap::new();
    for (i, l) in labels.iter().enumerate() {
        groups
            .entry((l.label.as_str(), l.fine.as_deref()))
            .or_default()
            .push(i);
    }
    groups.into_values().collect()
}

/// The fold (`0..k`) of every clip. `k >= 1`.
pub fn stratified_folds(labels: &[Labelled], k: usize, seed: u64) -> Vec<usize> {
    let k = k.max(1);
    let mut rng = rng(seed, FOLD_STREAM);
    let mut fold_of = vec![0; labels.len()];
    let mut next = 0;
    for mut group in strata(labels) {
        group.shuffle(&mut rng);
        for clip in group {
            fold_of[clip] = next;
            next = (next + 1) % k;
        }
    }
    fold_of
}

/// `n` clip indices (all of them when `n >= labels.len()`), sorted, drawn
/// so that every stratum gives one clip before any gives a second.
pub fn stratified_subset(labels: &[Labelled], n: usize, seed: u64) -> Vec<usize> {
    let mut rng = rng(seed, SUBSET_STREAM);
    let mut groups = strata(labels);
    groups.shuffle(&mut rng);
    for g in &mut groups {
        g.shuffle(&mut rng);
    }
    let longest = groups.iter().map(Vec::len).max().unwrap_or(0);
    let mut picked: Vec<usize> = (0..longest)
        .flat_map(|round| groups.iter().filter_map(move |g| g.get(round).copied()))
        .take(n)
        .collect();
    picked.sort_unstable();
    picked
}

/// A random permutation of `0..n`: clip `i`'s tie-breaking priority.
pub fn tie_priorities(n: usize, seed: u64) -> Vec<u64> {
    let mut p: Vec<u64> = (0..n as u64).collect();
    p.shuffle(&mut rng(seed, PRIORITY_STREAM));
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bandai_like_labels() -> Vec<Labelled> {
        let mut out = Vec::new();
        for content in 0..10 {
            for style in 0..7 {
                for take in 0..5 {
                    out.push(Labelled {
                        name: format!("d_{content}_{style}_{take}"),
                        label: format!("c{content}"),
                        fine: Some(format!("s{style}")),
                    });
                }
            }
        }
        out
    }

    #[test]
    fn every_cell_puts_one_take_in_each_fold() {
        let labels = bandai_like_labels();
        let folds = stratified_folds(&labels, 5, 7);
        assert_eq!(folds.len(), 350);
        for cell in labels.chunks(5).zip(folds.chunks(5)) {
            let mut f = cell.1.to_vec();
            f.sort_unstable();
            assert_eq!(f, vec![0, 1, 2, 3, 4], "{:?}", cell.0[0]);
        }
        for fold in 0..5 {
            assert_eq!(folds.iter().filter(|&&f| f == fold).count(), 70);
        }
        // A different seed deals the takes differently.
        assert_ne!(folds, stratified_folds(&labels, 5, 8));
        assert_eq!(folds, stratified_folds(&labels, 5, 7));
    }

    #[test]
    fn labels_are_spread_evenly_when_cells_do_not_divide_by_k() {
        // 3 labels of 7 clips, no fine label, 3 folds: each fold gets 2 or 3
        // of each label, and fold sizes are 7 each.
        let labels: Vec<Labelled> = (0..21)
            .map(|i| Labelled {
                name: i.to_string(),
                label: format!("l{}", i % 3),
                fine: None,
            })
            .collect();
        let folds = stratified_folds(&labels, 3, 1);
        for fold in 0..3 {
            assert_eq!(folds.iter().filter(|&&f| f == fold).count(), 7);
            for l in 0..3 {
                let n = (0..21).filter(|&i| i % 3 == l && folds[i] == fold).count();
                assert!((2..=3).contains(&n), "label {l} fold {fold}: {n}");
            }
        }
    }

    #[test]
    fn a_query_subset_takes_one_clip_per_cell_before_a_second() {
        let labels = bandai_like_labels();
        let sub = stratified_subset(&labels, 100, 3);
        assert_eq!(sub.len(), 100);
        assert!(sub.windows(2).all(|w| w[0] < w[1]));
        let mut per_cell = [0usize; 70];
        for &i in &sub {
            per_cell[i / 5] += 1;
        }
        assert!(per_cell.iter().all(|&c| (1..=2).contains(&c)));
        assert_eq!(stratified_subset(&labels, 1000, 3).len(), 350);
    }

    #[test]
    fn priorities_are_a_seeded_permutation() {
        let mut p = tie_priorities(50, 4);
        assert_eq!(p, tie_priorities(50, 4));
        assert_ne!(p, (0..50).collect::<Vec<u64>>());
        p.sort_unstable();
        assert_eq!(p, (0..50).collect::<Vec<u64>>());
    }
}
