//! Motion words: the candidate stage that keeps a query's cost from growing
//! with the library.
//!
//! Owns: an inverted index from the 2- and 3-grams of motion-string symbols
//! ("motion words", as in Müller's and Sedmidubsky's retrieval systems) to
//! the clips that contain them, and the ranking of clips by how many rare
//! words they share with a query. Must not: perform IO, or know how the
//! symbols were made.
//!
//! **Why.** A full query scores every motion set's HMM and the weighted
//! Levenshtein distance to every clip: linear in the library. The sets that
//! win a query are sets of clips that pass through the query's poses in the
//! query's order, and such clips share its motion words. So the words pick a
//! few hundred candidate clips, only the sets holding them are scored, and
//! only their members get an edit distance. A build finds each clip's
//! nearest clips the same way, so the motion sets need no clip-by-clip
//! matrix. The stage prunes and is not exact; the index bench measures how
//! often it drops a clip that the full scan would have ranked in the top 10.
//!
//! **Weights.** TF-IDF with a sublinear term frequency, cosine-normalised
//! per clip: a word's weight in a clip is `(1 + ln tf) * ln(1 + N / df)`,
//! where `N` is the number of clips and `df` the clips holding the word. A
//! query's words take the same weights with the index's `df`; words no clip
//! has are ignored. The score of a clip is the dot product of the two
//! vectors divided by the clip's norm (the query's norm is the same for
//! every clip, so it does not change the order).
//!
//! Deterministic: words are kept sorted, postings in clip order, and a
//! query sums its words in sorted order; ties are broken by a priority the
//! caller gives (never by clip order).

/// The longest word: 3 symbols.
pub const MAX_WORD: usize = 3;

/// Symbols must fit 20 bits so that a 3-gram packs into a `u64` key.
const SYMBOL_BITS: u32 = 20;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WordError {
    #[error("symbol {symbol} of clip {clip} does not fit a motion word (at most 2^20 clusters)")]
    SymbolTooLarge { clip: usize, symbol: u32 },
    #[error("an index of {clips} clips needs {clips} priorities, got {got}")]
    Priorities { clips: usize, got: usize },
    #[error("too many words for a 32-bit posting list")]
    TooManyPostings,
}

/// The inverted index of a collection's motion strings. Clip `i` is the
/// `i`-th symbol sequence given to [`WordIndex::build`].
#[derive(Debug, Clone, PartialEq)]
pub struct WordIndex {
    clips: usize,
    /// Every word present, ascending (packed by [`pack`]).
    words: Vec<u64>,
    /// `ln(1 + N / df)` per word.
    idf: Vec<f32>,
    /// Word `w`'s postings are `offsets[w]..offsets[w + 1]` of `postings`.
    offsets: Vec<u32>,
    /// `(clip, weight)`, clips ascending within a word; the weight already
    /// divided by the clip's norm.
    postings: Vec<(u32, f32)>,
}

/// `n`-gram `w` (1 to 3 symbols, each below 2^20) as one key; distinct
/// n-grams give distinct keys.
fn pack(w: &[u32]) -> u64 {
    let mut key = (w.len() as u64) << 60;
    for (i, &s) in w.iter().enumerate() {
        key |= u64::from(s) << (SYMBOL_BITS * (2 - i as u32));
    }
    key
}

/// The words of one symbol sequence with their counts, ascending by key:
/// its 2- and 3-grams, or its one symbol when it has only one. Single
/// symbols of longer strings are left out: their posting lists are the
/// longest (a pose cluster is visited by a large share of all clips) and
/// they say least about a motion, which is a sequence.
fn words_of(symbols: &[u32]) -> Vec<(u64, u32)> {
    let mut keys: Vec<u64> = Vec::with_capacity(symbols.len() * MAX_WORD);
    let shortest = if symbols.len() == 1 { 1 } else { 2 };
    for n in shortest..=MAX_WORD {
        // A window with a symbol too large to pack is no word (the build
        // refuses such symbols, so no clip could share it).
        keys.extend(
            symbols
                .windows(n)
                .filter(|w| w.iter().all(|&x| x >> SYMBOL_BITS == 0))
                .map(pack),
        );
    }
    keys.sort_unstable();
    let mut out: Vec<(u64, u32)> = Vec::with_capacity(keys.len());
    for k in keys {
        match out.last_mut() {
            Some((last, c)) if *last == k => *c += 1,
            _ => out.push((k, 1)),
        }
    }
    out
}

fn tf(count: u32) -> f32 {
    1.0 + (count as f32).ln()
}

impl WordIndex {
    /// Indexes `strings` (each clip's motion-string symbols).
    pub fn build(strings: &[&[u32]]) -> Result<WordIndex, WordError> {
        for (clip, s) in strings.iter().enumerate() {
            if let Some(&symbol) = s.iter().find(|&&x| x >> SYMBOL_BITS != 0) {
                return Err(WordError::SymbolTooLarge { clip, symbol });
            }
        }
        let clips = strings.len();
        let per_clip: Vec<Vec<(u64, u32)>> = strings.iter().map(|s| words_of(s)).collect();
        // (word, clip, count), sorted by word then clip.
        let mut all: Vec<(u64, u32, u32)> = Vec::new();
        for (clip, words) in per_clip.iter().enumerate() {
            let c = u32::try_from(clip).map_err(|_| WordError::TooManyPostings)?;
            all.extend(words.iter().map(|&(w, n)| (w, c, n)));
        }
        all.sort_unstable();
        if u32::try_from(all.len()).is_err() {
            return Err(WordError::TooManyPostings);
        }
        let mut words = Vec::new();
        let mut offsets = vec![0u32];
        for (i, &(w, _, _)) in all.iter().enumerate() {
            if words.last() != Some(&w) {
                if !words.is_empty() {
                    offsets.push(i as u32);
                }
                words.push(w);
            }
        }
        offsets.push(all.len() as u32);
        if words.is_empty() {
            offsets = vec![0];
        }
        let n = clips as f32;
        let idf: Vec<f32> = offsets
            .windows(2)
            .map(|o| (1.0 + n / (o[1] - o[0]) as f32).ln())
            .collect();
        // Raw weights, then each clip's norm.
        let mut postings: Vec<(u32, f32)> = Vec::with_capacity(all.len());
        let mut norm2 = vec![0f64; clips];
        for (w, o) in offsets.windows(2).enumerate() {
            for &(_, clip, count) in &all[o[0] as usize..o[1] as usize] {
                let v = tf(count) * idf[w];
                norm2[clip as usize] += f64::from(v) * f64::from(v);
                postings.push((clip, v));
            }
        }
        for p in &mut postings {
            let norm = norm2[p.0 as usize].sqrt();
            if norm > 0.0 {
                p.1 = (f64::from(p.1) / norm) as f32;
            }
        }
        Ok(WordIndex {
            clips,
            words,
            idf,
            offsets,
            postings,
        })
    }

    /// Every clip sharing a word with `symbols`, with its score, best
    /// first, at most `limit` of them, `exclude` left out. Ties go to the
    /// lower `priority`.
    /// How many clips' strings it indexes.
    pub fn clips(&self) -> usize {
        self.clips
    }

    pub fn rank(
        &self,
        symbols: &[u32],
        limit: usize,
        exclude: Option<usize>,
        priority: &[u64],
    ) -> Result<Vec<(usize, f32)>, WordError> {
        if priority.len() != self.clips {
            return Err(WordError::Priorities {
                clips: self.clips,
                got: priority.len(),
            });
        }
        let mut score = vec![0f32; self.clips];
        let mut touched: Vec<u32> = Vec::new();
        for (w, count) in words_of(symbols) {
            let Ok(i) = self.words.binary_search(&w) else {
                continue;
            };
            let q = tf(count) * self.idf[i];
            for &(clip, v) in &self.postings[self.offsets[i] as usize..self.offsets[i + 1] as usize]
            {
                let s = &mut score[clip as usize];
                if *s == 0.0 {
                    touched.push(clip);
                }
                *s += q * v;
            }
        }
        let mut hits: Vec<(usize, f32)> = touched
            .into_iter()
            .map(|c| c as usize)
            .filter(|&c| Some(c) != exclude && score[c] > 0.0)
            .map(|c| (c, score[c]))
            .collect();
        let order = |a: &(usize, f32), b: &(usize, f32)| {
            b.1.total_cmp(&a.1).then(priority[a.0].cmp(&priority[b.0]))
        };
        if hits.len() > limit && limit > 0 {
            hits.select_nth_unstable_by(limit - 1, order);
            hits.truncate(limit);
        } else if limit == 0 {
            hits.clear();
        }
        hits.sort_unstable_by(order);
        Ok(hits)
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// The score `rank` should give, computed the long way: dense vectors
    /// over every word, cosine without the query's norm.
    fn brute_force(strings: &[Vec<u32>], query: &[u32]) -> Vec<f64> {
        let n = strings.len() as f64;
        let docs: Vec<Vec<(u64, u32)>> = strings.iter().map(|s| words_of(s)).collect();
        let df = |w: u64| docs.iter().filter(|d| d.iter().any(|x| x.0 == w)).count() as f64;
        let weight = |w: u64, c: u32| (1.0 + (c as f64).ln()) * (1.0 + n / df(w)).ln();
        let q = words_of(query);
        docs.iter()
            .map(|d| {
                let norm = d
                    .iter()
                    .map(|&(w, c)| weight(w, c).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let dot: f64 = q
                    .iter()
                    .filter_map(|&(w, qc)| {
                        d.iter()
                            .find(|x| x.0 == w)
                            .map(|&(_, c)| weight(w, qc) * weight(w, c))
                    })
                    .sum();
                if norm > 0.0 { dot / norm } else { 0.0 }
            })
            .collect()
    }

    fn random_strings(n: usize, k: u32, seed: u64) -> Vec<Vec<u32>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let len = rng.gen_range(1..25);
                let mut s: Vec<u32> = Vec::with_capacity(len);
                while s.len() < len {
                    let x = rng.gen_range(0..k);
                    if s.last() != Some(&x) {
                        s.push(x);
                    }
                }
                s
            })
            .collect()
    }

    #[test]
    fn scores_match_a_brute_force_tf_idf_cosine() {
        let strings = random_strings(120, 12, 1);
        let refs: Vec<&[u32]> = strings.iter().map(|s| s.as_slice()).collect();
        let index = WordIndex::build(&refs).unwrap();
        let priority: Vec<u64> = (0..120).collect();
        for q in random_strings(10, 12, 2) {
            let expected = brute_force(&strings, &q);
            let got = index.rank(&q, usize::MAX, None, &priority).unwrap();
            // Every clip with a positive expected score is there, with its score.
            let positive = expected.iter().filter(|&&s| s > 0.0).count();
            assert_eq!(got.len(), positive);
            for &(c, s) in &got {
                assert!(
                    (f64::from(s) - expected[c]).abs() < 1e-4 * expected[c].max(1.0),
                    "clip {c}"
                );
            }
            // Best first.
            assert!(got.windows(2).all(|w| w[0].1 >= w[1].1));
        }
    }

    #[test]
    fn the_limit_keeps_the_best_and_ties_follow_the_priority() {
        // Four identical clips tie; the priority decides which two are kept.
        let strings = [
            vec![1, 2, 3],
            vec![1, 2, 3],
            vec![1, 2, 3],
            vec![1, 2, 3],
            vec![7, 8],
        ];
        let refs: Vec<&[u32]> = strings.iter().map(|s| s.as_slice()).collect();
        let index = WordIndex::build(&refs).unwrap();
        let got = index.rank(&[1, 2, 3], 2, None, &[9, 3, 5, 1, 0]).unwrap();
        assert_eq!(got.iter().map(|h| h.0).collect::<Vec<_>>(), vec![3, 1]);
        let got = index
            .rank(&[1, 2, 3], 10, Some(3), &[9, 3, 5, 1, 0])
            .unwrap();
        assert_eq!(got.iter().map(|h| h.0).collect::<Vec<_>>(), vec![1, 2, 0]);
        // A query sharing no word finds nothing.
        assert!(index.rank(&[20, 21], 10, None, &[0; 5]).unwrap().is_empty());
    }

    #[test]
    fn a_clip_is_its_own_best_match_among_distinct_strings() {
        let strings = random_strings(200, 30, 3);
        let refs: Vec<&[u32]> = strings.iter().map(|s| s.as_slice()).collect();
        let index = WordIndex::build(&refs).unwrap();
        let priority: Vec<u64> = (0..200).collect();
        for (i, s) in strings.iter().enumerate() {
            let top = index.rank(s, 1, None, &priority).unwrap();
            // Another clip can tie only with the same words.
            let j = top[0].0;
            assert!(
                j == i || words_of(&strings[j]) == words_of(s),
                "clip {i} found {j}"
            );
        }
    }

    #[test]
    fn symbols_too_large_for_a_word_are_refused_at_build() {
        let big = 1u32 << 20;
        assert_eq!(
            WordIndex::build(&[&[1, big]]).unwrap_err(),
            WordError::SymbolTooLarge {
                clip: 0,
                symbol: big
            }
        );
    }
}
