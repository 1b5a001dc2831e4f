use nalgebra::{DMatrix, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::train::testing::{initial_model, step};
use super::train::{floored_covariance, floored_distribution};
use super::*;
use crate::core::matrix::Rows;

fn rows(data: Vec<f64>, cols: usize) -> Rows {
    Rows::new(data, cols).unwrap()
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller; 1 - u keeps the logarithm's argument in (0, 1].
    let u: f64 = 1.0 - rng.r#gen::<f64>();
    let v: f64 = rng.r#gen::<f64>();
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

fn categorical(p: &[f64], rng: &mut ChaCha8Rng) -> usize {
    let u: f64 = rng.r#gen::<f64>();
    let mut acc = 0.0;
    for (i, pi) in p.iter().enumerate() {
        acc += pi;
        if u < acc {
            return i;
        }
    }
    p.len() - 1
}

/// Draws `len` frames from `model`; returns the frames and the state path.
fn sample(model: &GaussianHmm, len: usize, rng: &mut ChaCha8Rng) -> (Rows, Vec<usize>) {
    let n = model.states();
    let d = model.dims();
    let a = model.transitions();
    let means = model.means();
    let chols: Vec<DMatrix<f64>> = (0..n)
        .map(|j| {
            let c = model.covariance(j).unwrap();
            nalgebra::Cholesky::new(DMatrix::from_row_slice(d, d, c.as_slice()))
                .unwrap()
                .l()
        })
        .collect();
    let mut data = Vec::with_capacity(len * d);
    let mut path = Vec::with_capacity(len);
    let mut s = categorical(model.initial(), rng);
    for t in 0..len {
        if t > 0 {
            s = categorical(a.row(s), rng);
        }
        path.push(s);
        let z = DMatrix::from_fn(d, 1, |_, _| normal(rng));
        let x = &chols[s] * z;
        for k in 0..d {
            data.push(means.row(s)[k] + x[k]);
        }
    }
    (rows(data, d), path)
}

/// A random ergodic model: probabilities away from zero, means spread by
/// `spread`, covariances `B B^T + 0.2 I` with a random `B`.
fn random_model(n: usize, d: usize, spread: f64, rng: &mut ChaCha8Rng) -> GaussianHmm {
    let dist = |rng: &mut ChaCha8Rng, k: usize| {
        let w: Vec<f64> = (0..k).map(|_| 0.2 + rng.r#gen::<f64>()).collect();
        let s: f64 = w.iter().sum();
        w.into_iter().map(|v| v / s).collect::<Vec<f64>>()
    };
    let initial = dist(rng, n);
    let transitions: Vec<f64> = (0..n).flat_map(|_| dist(rng, n)).collect();
    let means: Vec<f64> = (0..n * d).map(|_| spread * normal(rng)).collect();
    let covs: Vec<Rows> = (0..n)
        .map(|_| {
            let b = DMatrix::from_fn(d, d, |_, _| 0.7 * normal(rng));
            let c = &b * b.transpose() + DMatrix::identity(d, d) * 0.2;
            rows((0..d * d).map(|i| c[(i / d, i % d)]).collect(), d)
        })
        .collect();
    GaussianHmm::from_parameters(&initial, &rows(transitions, n), &rows(means, d), &covs).unwrap()
}

fn params(states: usize) -> CheckedHmmParams {
    HmmParams {
        states,
        ..HmmParams::default()
    }
    .check()
    .unwrap()
}

fn min_eigenvalue(c: &Rows) -> f64 {
    let d = c.cols();
    SymmetricEigen::new(DMatrix::from_row_slice(d, d, c.as_slice()))
        .eigenvalues
        .min()
}

fn log_sum(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// The 2-D Gaussian log-density written out, independent of the model's
/// Cholesky code.
fn log_density_2d(x: &[f64], mean: &[f64], c: &Rows) -> f64 {
    let (a, b, d) = (c.row(0)[0], c.row(0)[1], c.row(1)[1]);
    let det = a * d - b * b;
    let (u, v) = (x[0] - mean[0], x[1] - mean[1]);
    let q = (d * u * u - 2.0 * b * u * v + a * v * v) / det;
    -(2.0 * std::f64::consts::PI).ln() - 0.5 * det.ln() - 0.5 * q
}

#[test]
fn forward_log_likelihood_equals_brute_force_sum_over_all_state_paths() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for (n, t_len) in [(2, 4), (3, 5), (3, 4)] {
        let model = random_model(n, 2, 1.5, &mut rng);
        let seq = rows((0..t_len * 2).map(|_| 2.0 * normal(&mut rng)).collect(), 2);
        let a = model.transitions();
        let means = model.means();
        let covs: Vec<Rows> = (0..n).map(|j| model.covariance(j).unwrap()).collect();
        let mut path_logs = Vec::new();
        let total_paths = n.pow(t_len as u32);
        for code in 0..total_paths {
            let path: Vec<usize> = (0..t_len).map(|t| (code / n.pow(t as u32)) % n).collect();
            let mut lp = model.initial()[path[0]].ln();
            for t in 0..t_len {
                if t > 0 {
                    lp += a.row(path[t - 1])[path[t]].ln();
                }
                lp += log_density_2d(seq.row(t), means.row(path[t]), &covs[path[t]]);
            }
            path_logs.push(lp);
        }
        let brute = log_sum(&path_logs);
        let fast = model.log_likelihood(&seq).unwrap();
        let exact = model.log_likelihood_log_space(&seq).unwrap();
        assert!(
            (fast - brute).abs() <= 1e-10 * brute.abs().max(1.0),
            "{fast} vs {brute}"
        );
        assert!(
            (exact - brute).abs() <= 1e-10 * brute.abs().max(1.0),
            "{exact} vs {brute}"
        );
        // The best path's probability is the largest term of the sum.
        let (_, best) = model.viterbi(&seq).unwrap();
        let max_path = path_logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!((best - max_path).abs() <= 1e-10 * max_path.abs().max(1.0));
    }
}

#[test]
fn scaled_forward_matches_the_log_space_forward_on_long_sequences() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..5 {
        let model = random_model(4, 5, 3.0, &mut rng);
        let (seq, _) = sample(&model, 600, &mut rng);
        let fast = model.log_likelihood(&seq).unwrap();
        let exact = model.log_likelihood_log_space(&seq).unwrap();
        assert!(
            (fast - exact).abs() <= 1e-9 * exact.abs(),
            "{fast} vs {exact}"
        );
    }
}

#[test]
fn scoring_matches_the_log_space_pass_for_every_dims_state_count_and_length() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    // Dims 1-16 take the fixed-size kernels, 17 the general one; 1-8 states
    // the scaled pass, 9 the log-space pass.
    for d in [1, 2, 3, 5, 8, 13, 16, 17] {
        for n in [1, 2, 3, 4, 8, 9] {
            let model = random_model(n, d, 2.0, &mut rng);
            for len in [1, 7, 8, 9, 117] {
                let (seq, _) = sample(&model, len, &mut rng);
                let fast = model.log_likelihood(&seq).unwrap();
                let exact = model.log_likelihood_log_space(&seq).unwrap();
                assert!(
                    (fast - exact).abs() <= 1e-10 * exact.abs().max(1.0),
                    "d {d} n {n} len {len}: {fast} vs {exact}"
                );
            }
        }
    }
}

#[test]
fn a_non_finite_query_value_is_reported_at_its_frame() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for n in [3, 9] {
        let model = random_model(n, 5, 1.0, &mut rng);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (mut seq, _) = sample(&model, 30, &mut rng);
            seq.row_mut(20)[3] = bad;
            assert_eq!(
                model.log_likelihood(&seq),
                Err(HmmError::NonFinite {
                    sequence: 0,
                    frame: 20
                })
            );
            assert!(matches!(
                model.viterbi(&seq),
                Err(HmmError::NonFinite { .. })
            ));
        }
    }
}

#[test]
fn one_baum_welch_step_never_lowers_the_likelihood() {
    for seed in 0..8u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let dims = 2 + (seed as usize % 3);
        let truth = random_model(3, dims, 2.0, &mut rng);
        // Half the datasets come from an HMM, half are structureless noise.
        let seqs: Vec<Rows> = (0..4)
            .map(|_| {
                if seed % 2 == 0 {
                    sample(&truth, 40, &mut rng).0
                } else {
                    rows(
                        (0..40 * dims).map(|_| rng.r#gen::<f64>() * 4.0).collect(),
                        dims,
                    )
                }
            })
            .collect();
        let refs: Vec<&Rows> = seqs.iter().collect();
        let p = HmmParams {
            states: 3,
            seed,
            ..HmmParams::default()
        }
        .check()
        .unwrap();
        let mut model = initial_model(&refs, &p);
        let mut prev = f64::NEG_INFINITY;
        for _ in 0..15 {
            let (ll, next, reseeded) = step(&model, &refs, &p);
            assert!(ll >= prev - 1e-9 * ll.abs(), "seed {seed}: {ll} < {prev}");
            assert_eq!(reseeded, 0);
            prev = ll;
            model = next;
        }
    }
}

#[test]
fn training_recovers_the_parameters_of_a_sampled_model() {
    let d = 3;
    let truth = GaussianHmm::from_parameters(
        &[0.6, 0.3, 0.1],
        &rows(vec![0.8, 0.15, 0.05, 0.1, 0.8, 0.1, 0.2, 0.1, 0.7], 3),
        &rows(vec![0.0, 0.0, 0.0, 8.0, 0.0, 0.0, 0.0, 8.0, 4.0], d),
        &[
            rows(vec![1.0, 0.3, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 0.5], d),
            rows(vec![0.5, 0.0, 0.0, 0.0, 1.5, -0.4, 0.0, -0.4, 1.0], d),
            rows(vec![1.0, 0.0, 0.2, 0.0, 1.0, 0.0, 0.2, 0.0, 1.0], d),
        ],
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let samples: Vec<(Rows, Vec<usize>)> = (0..10).map(|_| sample(&truth, 200, &mut rng)).collect();
    let refs: Vec<&Rows> = samples.iter().map(|s| &s.0).collect();
    let (model, report) = train(&refs, &params(3)).unwrap();
    assert!(report.converged, "{report:?}");
    assert!(
        report
            .log_likelihood_history
            .windows(2)
            .all(|w| w[1] >= w[0] - 1e-9 * w[0].abs())
    );

    // perm[true state] = learned state, by nearest mean.
    let (tm, lm) = (truth.means(), model.means());
    let perm: Vec<usize> = (0..3)
        .map(|i| {
            (0..3)
                .min_by(|&a, &b| {
                    crate::core::matrix::sq_dist(tm.row(i), lm.row(a))
                        .total_cmp(&crate::core::matrix::sq_dist(tm.row(i), lm.row(b)))
                })
                .unwrap()
        })
        .collect();
    let mut sorted = perm.clone();
    sorted.sort();
    assert_eq!(sorted, vec![0, 1, 2], "states must match one to one");
    let (ta, la) = (truth.transitions(), model.transitions());
    for i in 0..3 {
        for k in 0..d {
            assert!((tm.row(i)[k] - lm.row(perm[i])[k]).abs() < 0.15, "mean {i}");
        }
        for j in 0..3 {
            let diff = (ta.row(i)[j] - la.row(perm[i])[perm[j]]).abs();
            assert!(diff < 0.05, "transition {i}->{j} off by {diff}");
        }
        let (tc, lc) = (
            truth.covariance(i).unwrap(),
            model.covariance(perm[i]).unwrap(),
        );
        for (a, b) in tc.as_slice().iter().zip(lc.as_slice()) {
            assert!((a - b).abs() < 0.2, "covariance {i}");
        }
    }
    // Decoding recovers the generating path on well-separated states.
    let (seq, path) = &samples[0];
    let (decoded, _) = model.viterbi(seq).unwrap();
    let agree = decoded
        .iter()
        .zip(path)
        .filter(|(d, t)| **d == perm[**t])
        .count();
    assert!(agree * 100 >= path.len() * 98, "{agree} of {}", path.len());
}

#[test]
fn covariance_floor_keeps_identical_frames_finite() {
    // Equal non-zero frames: the floor scales with the data's mean square (11).
    let x = [1.0, 2.0, 3.0, 4.0, 5.0];
    let seq = rows(x.iter().copied().cycle().take(5 * 10).collect(), 5);
    let (model, report) = train(&[&seq], &params(3)).unwrap();
    assert!(report.log_likelihood_history.iter().all(|v| v.is_finite()));
    assert!(model.score(&seq).unwrap().is_finite());
    let other = rows((0..5 * 7).map(|i| i as f64).collect(), 5);
    assert!(model.score(&other).unwrap().is_finite());
    for j in 0..3 {
        let c = model.covariance(j).unwrap();
        assert!((min_eigenvalue(&c) - 1e-3 * 11.0).abs() < 1e-9);
    }
    // All-zero frames: no scale in the data, the floor is relative to 1.
    let zeros = rows(vec![0.0; 5 * 4], 5);
    let (model, _) = train(&[&zeros], &params(3)).unwrap();
    assert!((min_eigenvalue(&model.covariance(0).unwrap()) - 1e-3).abs() < 1e-12);
    assert!(model.score(&zeros).unwrap().is_finite());
}

#[test]
fn covariance_floor_keeps_data_on_a_line_finite() {
    let v = [1.0, -2.0, 0.5, 3.0, 1.5];
    let seqs: Vec<Rows> = (0..3)
        .map(|s| {
            rows(
                (0..40)
                    .flat_map(|t| v.map(|c| c * (t + s) as f64 * 0.1))
                    .collect(),
                5,
            )
        })
        .collect();
    let refs: Vec<&Rows> = seqs.iter().collect();
    let p = params(3);
    let (model, report) = train(&refs, &p).unwrap();
    assert!(report.log_likelihood_history.iter().all(|v| v.is_finite()));
    // The pooled variance per dimension is the floor's scale.
    let all: Vec<&[f64]> = refs.iter().flat_map(|s| s.iter()).collect();
    let n = all.len() as f64;
    let mean: Vec<f64> = (0..5)
        .map(|k| all.iter().map(|x| x[k]).sum::<f64>() / n)
        .collect();
    let var = all
        .iter()
        .map(|x| crate::core::matrix::sq_dist(x, &mean))
        .sum::<f64>()
        / n
        / 5.0;
    for j in 0..3 {
        let c = model.covariance(j).unwrap();
        assert!(min_eigenvalue(&c) >= p.cov_floor() * var * (1.0 - 1e-9));
    }
    for s in &seqs {
        assert!(model.score(s).unwrap().is_finite());
    }
    // Off the line entirely: still finite.
    let off = rows(
        (0..10)
            .flat_map(|t| [t as f64, 1.0, 1.0, -1.0, 0.0])
            .collect(),
        5,
    );
    assert!(model.score(&off).unwrap().is_finite());
}

#[test]
fn a_state_that_explains_no_frames_is_reseeded_at_the_worst_explained_frame() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut data = Vec::new();
    for t in 0..60 {
        let c = if (t / 10) % 2 == 0 { 0.0 } else { 10.0 };
        data.extend([c + 0.5 * normal(&mut rng), 0.5 * normal(&mut rng)]);
    }
    data.extend([5.0, 30.0]); // the outlier no state explains
    let seq = rows(data, 2);
    let eye = rows(vec![1.0, 0.0, 0.0, 1.0], 2);
    let a = rows(vec![0.8, 0.1, 0.1, 0.1, 0.8, 0.1, 0.1, 0.1, 0.8], 3);
    // State 2 sits so far away that its responsibility underflows to zero.
    let model = GaussianHmm::from_parameters(
        &[0.4, 0.4, 0.2],
        &a,
        &rows(vec![0.0, 0.0, 10.0, 0.0, 1e4, 1e4], 2),
        &[eye.clone(), eye.clone(), eye],
    )
    .unwrap();
    let p = params(3);
    let (_, next, reseeded) = step(&model, &[&seq], &p);
    assert_eq!(reseeded, 1);
    assert_eq!(next.means().row(2), &[5.0, 30.0]);
    assert!(
        next.transitions()
            .row(2)
            .iter()
            .all(|v| (v - 1.0 / 3.0).abs() < 1e-15)
    );
    // The re-seeded model is a valid model that trains on.
    let (ll_after, _, _) = step(&next, &[&seq], &p);
    assert!(ll_after.is_finite());
    assert!(next.score(&seq).unwrap().is_finite());
    let restored = GaussianHmm::from_bytes(&next.to_bytes()).unwrap();
    assert_eq!(restored, next);
}

#[test]
fn a_single_short_sequence_trains_with_more_states_than_frames() {
    for frames in 1..=3 {
        let seq = rows(
            (0..frames * 5).map(|i| (i as f64 * 0.37).sin()).collect(),
            5,
        );
        let (model, report) = train(&[&seq], &params(4)).unwrap();
        assert_eq!(model.states(), 4);
        assert_eq!(model.dims(), 5);
        assert!(report.log_likelihood_history.iter().all(|v| v.is_finite()));
        assert!(model.score(&seq).unwrap().is_finite());
    }
    // Two distinct frames repeated, three states: duplicated centres are fine.
    let seq = rows(
        [0.0, 0.0, 1.0, 1.0]
            .iter()
            .copied()
            .cycle()
            .take(2 * 9)
            .collect(),
        2,
    );
    let (model, _) = train(&[&seq], &params(3)).unwrap();
    assert!(model.score(&seq).unwrap().is_finite());
}

#[test]
fn trained_probabilities_never_reach_zero() {
    // Left-to-right data that always starts in the same place: without the
    // floors, most initial and transition probabilities would be zero.
    let seqs: Vec<Rows> = (0..4)
        .map(|s| {
            rows(
                (0..30)
                    .flat_map(|t| [(t / 10) as f64 * 10.0 + 0.01 * (t + s) as f64, 0.0])
                    .collect(),
                2,
            )
        })
        .collect();
    let refs: Vec<&Rows> = seqs.iter().collect();
    let p = params(3);
    let (model, _) = train(&refs, &p).unwrap();
    let floor = p.transition_floor() * (1.0 - 1e-12);
    assert!(
        model
            .initial()
            .iter()
            .all(|v| *v >= p.initial_floor() * (1.0 - 1e-12))
    );
    assert!(model.transitions().as_slice().iter().all(|v| *v >= floor));
    assert!(
        model.initial().iter().any(|v| *v < 2.0 * p.initial_floor()),
        "a floor must have been active"
    );
    // A query entering the states in reverse order is unlikely, not impossible.
    let reversed = rows(
        seqs[0]
            .as_slice()
            .chunks_exact(2)
            .rev()
            .flatten()
            .copied()
            .collect(),
        2,
    );
    assert!(model.score(&reversed).unwrap().is_finite());
}

#[test]
fn bytes_round_trip_gives_bit_identical_scores() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let truth = random_model(3, 5, 2.0, &mut rng);
    let seqs: Vec<Rows> = (0..3).map(|_| sample(&truth, 80, &mut rng).0).collect();
    let refs: Vec<&Rows> = seqs.iter().collect();
    let (model, _) = train(&refs, &params(3)).unwrap();
    let bytes = model.to_bytes();
    let restored = GaussianHmm::from_bytes(&bytes).unwrap();
    assert_eq!(restored, model);
    assert_eq!(restored.to_bytes(), bytes);
    for _ in 0..5 {
        let (q, _) = sample(&random_model(3, 5, 4.0, &mut rng), 117, &mut rng);
        assert_eq!(
            model.score(&q).unwrap().to_bits(),
            restored.score(&q).unwrap().to_bits()
        );
        assert_eq!(
            model.log_likelihood(&q).unwrap().to_bits(),
            restored.log_likelihood(&q).unwrap().to_bits()
        );
    }
}

#[test]
fn corrupt_bytes_are_rejected() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let bytes = random_model(2, 2, 1.0, &mut rng).to_bytes();
    assert!(matches!(
        GaussianHmm::from_bytes(&bytes[..bytes.len() - 1]),
        Err(HmmError::BadBytes(_))
    ));
    assert!(matches!(
        GaussianHmm::from_bytes(&bytes[..10]),
        Err(HmmError::BadBytes(_))
    ));
    let mut wrong_magic = bytes.clone();
    wrong_magic[0] ^= 1;
    assert!(matches!(
        GaussianHmm::from_bytes(&wrong_magic),
        Err(HmmError::BadBytes(_))
    ));
    let set = |i: usize, v: f64| {
        let mut b = bytes.clone();
        b[16 + 8 * i..24 + 8 * i].copy_from_slice(&v.to_le_bytes());
        GaussianHmm::from_bytes(&b)
    };
    assert!(matches!(set(0, f64::NAN), Err(HmmError::InvalidModel(_))));
    assert!(matches!(set(2, 0.0), Err(HmmError::InvalidModel(_)))); // a zero transition
    // Covariance of state 0 starts after 2 + 4 + 4 values; make it indefinite.
    assert!(matches!(
        set(10, -1.0),
        Err(HmmError::CovarianceNotPositiveDefinite { state: Some(0) })
    ));
    let mut huge = bytes.clone();
    huge[8..16].copy_from_slice(&[255; 8]);
    assert!(matches!(
        GaussianHmm::from_bytes(&huge),
        Err(HmmError::BadBytes(_))
    ));
}

#[test]
fn sequences_far_from_the_model_score_finite() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let model = random_model(3, 5, 1.0, &mut rng);
    let (base, _) = sample(&model, 117, &mut rng);
    for offset in [1e3, 1e6, 1e9, 1e12] {
        let far = rows(base.as_slice().iter().map(|v| v + offset).collect(), 5);
        let fast = model.log_likelihood(&far).unwrap();
        let exact = model.log_likelihood_log_space(&far).unwrap();
        assert!(fast.is_finite() && fast < -1e5);
        assert!(
            (fast - exact).abs() <= 1e-9 * exact.abs(),
            "{offset}: {fast} vs {exact}"
        );
        assert!(model.score(&far).unwrap().is_finite());
    }
    // Beyond f64's range the answer is an error, never NaN or a panic.
    let beyond = rows(base.as_slice().iter().map(|v| v + 1e200).collect(), 5);
    assert_eq!(model.score(&beyond), Err(HmmError::ScoreNotFinite));
}

#[test]
fn invalid_params_are_rejected() {
    let bad = [
        HmmParams {
            states: 0,
            ..HmmParams::default()
        },
        HmmParams {
            tol: f64::NAN,
            ..HmmParams::default()
        },
        HmmParams {
            tol: -1.0,
            ..HmmParams::default()
        },
        HmmParams {
            cov_floor: 0.0,
            ..HmmParams::default()
        },
        HmmParams {
            cov_floor: f64::INFINITY,
            ..HmmParams::default()
        },
        HmmParams {
            variance_scale: Some(0.0),
            ..HmmParams::default()
        },
        HmmParams {
            transition_floor: 0.0,
            ..HmmParams::default()
        },
        HmmParams {
            transition_floor: 0.34,
            ..HmmParams::default()
        },
        HmmParams {
            initial_floor: -0.1,
            ..HmmParams::default()
        },
    ];
    for p in bad {
        assert!(
            matches!(p.check(), Err(HmmError::InvalidParam { .. })),
            "{p:?}"
        );
    }
    assert!(HmmParams::default().check().is_ok());
    assert_eq!(HmmParams::default().check().unwrap().states(), 3);
}

#[test]
fn bad_training_sets_and_queries_are_rejected() {
    let p = params(3);
    let a = rows(vec![0.0; 10], 5);
    let b = rows(vec![0.0; 9], 3);
    let empty = Rows::with_cols(5).unwrap();
    assert_eq!(train(&[], &p).unwrap_err(), HmmError::NoSequences);
    assert_eq!(
        train(&[&empty, &empty], &p).unwrap_err(),
        HmmError::NoFrames
    );
    assert_eq!(
        train(&[&a, &b], &p).unwrap_err(),
        HmmError::DimsMismatch {
            sequence: 1,
            expected: 5,
            found: 3
        }
    );
    let mut nan = a.clone();
    nan.row_mut(1)[2] = f64::NAN;
    assert_eq!(
        train(&[&a, &nan], &p).unwrap_err(),
        HmmError::NonFinite {
            sequence: 1,
            frame: 1
        }
    );
    let huge = rows(
        vec![1e300, -1e300, 0.0, 0.0, 0.0, -1e300, 1e300, 0.0, 0.0, 0.0],
        5,
    );
    assert!(matches!(
        train(&[&huge], &p),
        Err(HmmError::CovarianceNotPositiveDefinite { state: None })
    ));

    let (model, _) = train(&[&a, &empty], &p).unwrap();
    assert_eq!(model.score(&empty), Err(HmmError::EmptySequence));
    assert_eq!(
        model.score(&b),
        Err(HmmError::DimsMismatch {
            sequence: 0,
            expected: 5,
            found: 3
        })
    );
    assert_eq!(
        model.score(&nan),
        Err(HmmError::NonFinite {
            sequence: 0,
            frame: 1
        })
    );
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let truth = random_model(3, 4, 2.0, &mut rng);
    let seqs: Vec<Rows> = (0..3).map(|_| sample(&truth, 50, &mut rng).0).collect();
    let refs: Vec<&Rows> = seqs.iter().collect();
    let p = HmmParams {
        seed: 42,
        ..HmmParams::default()
    }
    .check()
    .unwrap();
    let (m1, r1) = train(&refs, &p).unwrap();
    let (m2, r2) = train(&refs, &p).unwrap();
    assert_eq!(m1.to_bytes(), m2.to_bytes());
    assert_eq!(r1, r2);
}

#[test]
fn floored_distribution_maximises_the_weighted_log_likelihood_under_the_floor() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let floor = 0.05;
    for _ in 0..50 {
        let w: Vec<f64> = (0..5)
            .map(|_| {
                if rng.r#gen::<f64>() < 0.4 {
                    0.0
                } else {
                    rng.r#gen::<f64>() * 10.0
                }
            })
            .collect();
        let p = floored_distribution(&w, floor);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(p.iter().all(|v| *v >= floor));
        if w.iter().all(|v| *v == 0.0) {
            continue;
        }
        let objective = |q: &[f64]| w.iter().zip(q).map(|(a, b)| a * b.ln()).sum::<f64>();
        let best = objective(&p);
        for _ in 0..20 {
            // Random feasible point: floor plus a random split of the rest.
            let r: Vec<f64> = (0..5).map(|_| rng.r#gen::<f64>()).collect();
            let s: f64 = r.iter().sum();
            let q: Vec<f64> = r
                .iter()
                .map(|v| floor + (1.0 - 5.0 * floor) * v / s)
                .collect();
            assert!(objective(&q) <= best + 1e-12);
        }
    }
}

#[test]
fn floored_covariance_clips_only_the_eigenvalues_below_the_floor() {
    // Rank one: eigenvalues 14 (along v) and 0, 0 (clipped to the floor).
    let v = [1.0, 2.0, 3.0];
    let scatter: Vec<f64> = (0..9).map(|i| v[i / 3] * v[i % 3]).collect();
    let c = floored_covariance(&scatter, 3, 0.01).unwrap();
    let mut eig: Vec<f64> = SymmetricEigen::new(DMatrix::from_row_slice(3, 3, &c))
        .eigenvalues
        .iter()
        .copied()
        .collect();
    eig.sort_by(f64::total_cmp);
    assert!((eig[0] - 0.01).abs() < 1e-12 && (eig[1] - 0.01).abs() < 1e-12);
    assert!((eig[2] - 14.0).abs() < 1e-12);
    // A scatter above the floor is returned unchanged.
    let ok = vec![2.0, 0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0];
    assert_eq!(floored_covariance(&ok, 3, 0.01).unwrap(), ok);
}

/// Weights far below any float's reach of the floor (a state all but never
/// left, its expected transitions summing to the least subnormal) are
/// still a distribution over the floor: a 64x build failed on such a row.
#[test]
fn floored_distribution_holds_the_floor_for_weights_near_underflow() {
    for w in [
        [0.0, 0.0, 5e-324],
        [1e-320, 0.0, 3e-310],
        [f64::MIN_POSITIVE, f64::MIN_POSITIVE, 0.0],
    ] {
        let p = floored_distribution(&w, 0.001);
        assert!(p.iter().all(|v| *v >= 0.001), "{w:?} -> {p:?}");
        assert!(
            (p.iter().sum::<f64>() - 1.0).abs() < 1e-12,
            "{w:?} -> {p:?}"
        );
    }
    let p = floored_distribution(&[0.0, 0.0, 5e-324], 0.001);
    assert_eq!(&p[..2], &[0.001, 0.001]);
    assert!((p[2] - 0.998).abs() < 1e-15, "{p:?}");
}
