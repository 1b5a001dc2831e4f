//! End-to-end tests of `fit` / `embed` on planted structures.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

use super::*;

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller; good enough for test data.
    let u: f64 = rng.gen_range(1e-12..1.0);
    let v: f64 = rng.r#gen();
    (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
}

/// A random orthonormal `(d, 2)` frame for embedding planar data in `R^d`.
fn plane(d: usize, rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
    let mut a: Vec<f64> = (0..d).map(|_| normal(rng)).collect();
    let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    a.iter_mut().for_each(|x| *x /= na);
    let mut b: Vec<f64> = (0..d).map(|_| normal(rng)).collect();
    let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    b.iter_mut().zip(&a).for_each(|(x, y)| *x -= dot * y);
    let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    b.iter_mut().for_each(|x| *x /= nb);
    (a, b)
}

/// `n` points on a noisy circle in `R^d`, in order of their angle.
fn noisy_circle(n: usize, d: usize, noise: f64, seed: u64) -> (Rows, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (a, b) = plane(d, &mut rng);
    let mut data = Vec::with_capacity(n * d);
    let mut angles = Vec::with_capacity(n);
    for i in 0..n {
        let t = 2.0 * PI * i as f64 / n as f64;
        angles.push(t);
        for k in 0..d {
            data.push(t.cos() * a[k] + t.sin() * b[k] + noise * normal(&mut rng));
        }
    }
    (Rows::new(data, d).unwrap(), angles)
}

fn blobs(per: usize, d: usize, centres: &[f64], seed: u64) -> Rows {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = vec![];
    for &c in centres {
        for _ in 0..per {
            for k in 0..d {
                data.push(if k == 0 { c } else { 0.0 } + normal(&mut rng));
            }
        }
    }
    Rows::new(data, d).unwrap()
}

fn le(landmarks: usize, dims: usize) -> CheckedEmbedParams {
    EmbedParams {
        landmarks,
        dims,
        ..Default::default()
    }
    .check()
    .unwrap()
}

/// Angle (radians, `[0, 2 pi)`) of the first two coordinates.
fn angle_of(row: &[f64]) -> f64 {
    row[1].atan2(row[0]).rem_euclid(2.0 * PI)
}

#[test]
fn laplacian_eigenmaps_separate_two_gaussian_blobs_on_the_first_coordinate() {
    let points = blobs(200, 8, &[-6.0, 6.0], 1);
    let fitted = fit(&points, &le(300, 3)).unwrap();
    let first: Vec<f64> = fitted.coords.iter().map(|r| r[0]).collect();
    let (a, b) = first.split_at(200);
    let sa = a[0].signum();
    assert!(a.iter().all(|x| x.signum() == sa) && b.iter().all(|x| x.signum() == -sa));
    assert!(
        fitted.stats().eigenvalues[1] > 0.95,
        "{:?}",
        fitted.stats().eigenvalues
    );
}

#[test]
fn laplacian_eigenmaps_unroll_a_noisy_closed_curve_into_a_circle() {
    let (points, angles) = noisy_circle(1200, 20, 0.01, 2);
    let fitted = fit(&points, &le(400, 4)).unwrap();
    let st = fitted.stats();
    assert_eq!(st.components, 1);
    assert!(
        st.residuals.iter().all(|&r| r < 1e-8) && st.orthogonality < 1e-10,
        "{st:?}"
    );
    // The first two coordinates are the circle's cos/sin pair: constant radius,
    // and the angle advances with the curve (up to rotation and reflection).
    let radii: Vec<f64> = fitted.coords.iter().map(|r| r[0].hypot(r[1])).collect();
    let mean_r = radii.iter().sum::<f64>() / radii.len() as f64;
    let spread = radii.iter().map(|r| (r - mean_r).abs()).fold(0.0, f64::max);
    assert!(spread < 0.1 * mean_r, "radius {mean_r} +- {spread}");
    let phi: Vec<f64> = fitted.coords.iter().map(angle_of).collect();
    let direction = {
        let d = (phi[10] - phi[0]).rem_euclid(2.0 * PI);
        if d < PI { 1.0 } else { -1.0 }
    };
    for i in 0..angles.len() {
        let offset = (direction * phi[i] - angles[i]).rem_euclid(2.0 * PI);
        let offset0 = (direction * phi[0] - angles[0]).rem_euclid(2.0 * PI);
        let err = (offset - offset0 + PI).rem_euclid(2.0 * PI) - PI;
        assert!(err.abs() < 0.1, "frame {i}: angle off by {err}");
    }
}

#[test]
fn nystrom_re_embeds_landmarks_near_their_own_coordinates() {
    let (points, _) = noisy_circle(2000, 12, 0.02, 3);
    let fitted = fit(&points, &le(500, 5)).unwrap();
    let e = &fitted.embedding;
    let again = e.embed(&e.landmark_points().clone()).unwrap();
    let own = e.landmark_coords();
    let mut err = 0.0;
    let mut size = 0.0;
    for (a, b) in again.iter().zip(own.iter()) {
        err += crate::core::matrix::sq_dist(a, b);
        size += b.iter().map(|x| x * x).sum::<f64>();
    }
    let rel = (err / size).sqrt();
    // With nystrom_k = 8 a landmark is averaged with its 7 next landmarks:
    // a few percent of the coordinates' scale (measured: about 0.02 here).
    assert!(rel < 0.05, "relative RMS displacement {rel}");
}

#[test]
fn fit_is_deterministic_and_embed_reproduces_the_fitted_coordinates() {
    let (points, _) = noisy_circle(700, 9, 0.05, 4);
    let params = le(150, 5);
    let a = fit(&points, &params).unwrap();
    let b = fit(&points, &params).unwrap();
    assert_eq!(a.coords, b.coords);
    assert_eq!(
        a.embedding.landmark_indices(),
        b.embedding.landmark_indices()
    );
    assert_eq!(a.embedding.embed(&points).unwrap(), a.coords);
    // A frame embedded on its own (a one-frame query) lands exactly where it
    // did inside the whole batch.
    for i in [0, 333, 699] {
        let alone = a.embedding.embed(&points.select(&[i])).unwrap();
        assert_eq!(alone.row(0), a.coords.row(i));
    }
    let other = fit(
        &points,
        &EmbedParams {
            seed: 1,
            landmarks: 150,
            ..Default::default()
        }
        .check()
        .unwrap(),
    );
    assert_ne!(
        other.unwrap().embedding.landmark_indices(),
        a.embedding.landmark_indices()
    );
}

#[test]
fn coordinates_have_unit_mean_square_and_no_nan_with_outliers_and_duplicates() {
    let (mut points, _) = noisy_circle(600, 6, 0.02, 5);
    // Repeat frames (runs of identical poses) and add a far outlier.
    for i in 0..100 {
        let row = points.row(i % 7).to_vec();
        points.push_row(&row);
    }
    points.push_row(&[50.0, -50.0, 50.0, 0.0, 0.0, 0.0]);
    let fitted = fit(&points, &le(300, 4)).unwrap();
    assert!(fitted.coords.as_slice().iter().all(|x| x.is_finite()));
    let lc = fitted.embedding.landmark_coords();
    for d in 0..4 {
        let ms = lc.iter().map(|r| r[d] * r[d]).sum::<f64>() / lc.rows() as f64;
        // pi-weighted mean square is 1; the plain mean is close for a near-regular graph.
        assert!(ms > 0.3 && ms < 3.0, "dim {d}: mean square {ms}");
    }
}

#[test]
fn a_dataset_of_separate_clusters_reports_its_components_and_still_embeds() {
    let points = blobs(40, 3, &[0.0, 1000.0, 2000.0], 6);
    let params = EmbedParams {
        landmarks: 120,
        knn: 4,
        dims: 3,
        ..Default::default()
    }
    .check()
    .unwrap();
    let fitted = fit(&points, &params).unwrap();
    assert_eq!(fitted.stats().components, 3);
    assert_eq!(fitted.stats().bridges, 2);
    assert!(fitted.coords.as_slice().iter().all(|x| x.is_finite()));
}

#[test]
fn wrapped_degrees_close_a_circle_of_angles_that_crosses_zero() {
    // One joint sweeping a full turn (plus two noisy ones): with the wrapped
    // metric 359 and 1 degrees are neighbours and the embedding is a loop.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let n = 720;
    let mut data = vec![];
    for i in 0..n {
        data.push(i as f64 * 0.5);
        data.push(10.0 * normal(&mut rng).tanh());
        data.push(350.0 + 5.0 * normal(&mut rng).tanh());
    }
    let points = Rows::new(data, 3).unwrap();
    let params = EmbedParams {
        landmarks: 360,
        dims: 2,
        metric: Metric::WrappedDegrees,
        kernel: KernelWidth::Fixed(500.0),
        ..Default::default()
    }
    .check()
    .unwrap();
    let fitted = fit(&points, &params).unwrap();
    let radii: Vec<f64> = fitted.coords.iter().map(|r| r[0].hypot(r[1])).collect();
    let mean_r = radii.iter().sum::<f64>() / n as f64;
    assert!(
        radii.iter().all(|r| (r - mean_r).abs() < 0.25 * mean_r),
        "not a loop"
    );
    let a0 = angle_of(fitted.coords.row(0));
    let a_end = angle_of(fitted.coords.row(n - 1));
    let gap = (a0 - a_end + PI).rem_euclid(2.0 * PI) - PI;
    assert!(
        gap.abs() < 0.1,
        "359.5 and 0 degrees should be neighbours, gap {gap}"
    );
}

#[test]
fn pca_recovers_the_principal_axis_of_an_anisotropic_gaussian() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let d = 6;
    let axis: Vec<f64> = {
        let a: Vec<f64> = (0..d).map(|k| 1.0 + k as f64).collect();
        let n = a.iter().map(|x| x * x).sum::<f64>().sqrt();
        a.iter().map(|x| x / n).collect()
    };
    let mut data = vec![];
    for _ in 0..3000 {
        let t = 10.0 * normal(&mut rng);
        for a in &axis {
            data.push(5.0 + t * a + normal(&mut rng));
        }
    }
    let points = Rows::new(data, d).unwrap();
    let params = EmbedParams {
        method: Method::Pca,
        dims: 2,
        ..Default::default()
    }
    .check()
    .unwrap();
    let fitted = fit(&points, &params).unwrap();
    let Extension::Linear(model) = &fitted.embedding.extension else {
        panic!("not PCA")
    };
    let cos: f64 = model
        .components
        .row(0)
        .iter()
        .zip(&axis)
        .map(|(a, b)| a * b)
        .sum();
    assert!(cos.abs() > 0.995, "cos to the true axis {cos}");
    let ev = &fitted.stats().eigenvalues;
    assert!((ev[0] - 101.0).abs() < 10.0 && ev[1] < 1.3, "{ev:?}");
    // The extension is the projection: exact for every frame.
    let first = fitted.coords.row(0)[0];
    let direct: f64 = points
        .row(0)
        .iter()
        .zip(&model.mean)
        .zip(model.components.row(0))
        .map(|((x, m), e)| (x - m) * e)
        .sum();
    assert!((first - direct).abs() < 1e-12);
}

#[test]
fn mds_of_low_dimensional_euclidean_points_reproduces_their_distances() {
    // 3-D points placed in R^10 by a random isometry: MDS to 3 dims must keep
    // every distance, for landmarks and out-of-sample frames alike.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let d = 10;
    let (a, b) = plane(d, &mut rng);
    let mut c: Vec<f64> = (0..d).map(|_| normal(&mut rng)).collect();
    for basis in [&a, &b] {
        let dot: f64 = c.iter().zip(basis.iter()).map(|(x, y)| x * y).sum();
        c.iter_mut()
            .zip(basis.iter())
            .for_each(|(x, y)| *x -= dot * y);
    }
    let nc = c.iter().map(|x| x * x).sum::<f64>().sqrt();
    c.iter_mut().for_each(|x| *x /= nc);
    let mut data = vec![];
    for _ in 0..600 {
        let p = [
            3.0 * normal(&mut rng),
            2.0 * normal(&mut rng),
            normal(&mut rng),
        ];
        for k in 0..d {
            data.push(7.0 + p[0] * a[k] + p[1] * b[k] + p[2] * c[k]);
        }
    }
    let points = Rows::new(data, d).unwrap();
    let params = EmbedParams {
        method: Method::Mds,
        dims: 3,
        landmarks: 100,
        ..Default::default()
    }
    .check()
    .unwrap();
    let fitted = fit(&points, &params).unwrap();
    let y = &fitted.coords;
    for (i, j) in [(0, 1), (5, 400), (123, 599), (300, 301)] {
        let din = crate::core::matrix::sq_dist(points.row(i), points.row(j)).sqrt();
        let dout = crate::core::matrix::sq_dist(y.row(i), y.row(j)).sqrt();
        assert!(
            (din - dout).abs() < 1e-6 * (1.0 + din),
            "{i},{j}: {din} vs {dout}"
        );
    }
    // Landmarks come back exactly on their own coordinates.
    let e = &fitted.embedding;
    let again = e.embed(e.landmark_points()).unwrap();
    for (p, q) in again.as_slice().iter().zip(e.landmark_coords().as_slice()) {
        assert!((p - q).abs() < 1e-6);
    }
}

#[test]
fn embeddings_survive_a_byte_round_trip_unchanged() {
    let (points, _) = noisy_circle(500, 7, 0.05, 10);
    let queries = noisy_circle(50, 7, 0.1, 11).0;
    for method in [Method::Laplacian, Method::Pca, Method::Mds] {
        let params = EmbedParams {
            method,
            landmarks: 120,
            dims: 3,
            ..Default::default()
        }
        .check()
        .unwrap();
        let fitted = fit(&points, &params).unwrap();
        let bytes = fitted.embedding.to_bytes();
        let back = Embedding::from_bytes(&bytes).unwrap();
        assert_eq!(back.to_bytes(), bytes);
        assert_eq!(
            back.embed(&queries).unwrap(),
            fitted.embedding.embed(&queries).unwrap()
        );
        assert_eq!(back.stats(), fitted.stats());
        assert_eq!(back.landmark_indices(), fitted.embedding.landmark_indices());
        // Damage is an error, never a panic.
        for cut in [0, 7, 9, 30, bytes.len() / 2, bytes.len() - 1] {
            assert!(matches!(
                Embedding::from_bytes(&bytes[..cut]),
                Err(EmbedError::Corrupt(_))
            ));
        }
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert_eq!(
            Embedding::from_bytes(&v2).unwrap_err(),
            EmbedError::UnsupportedVersion(2)
        );
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            Embedding::from_bytes(&longer),
            Err(EmbedError::Corrupt(_))
        ));
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let params = le(50, 5);
    assert_eq!(
        fit(&Rows::with_cols(3).unwrap(), &params).unwrap_err(),
        EmbedError::Empty
    );
    let mut points = noisy_circle(100, 3, 0.1, 12).0;
    points.row_mut(42)[1] = f64::NAN;
    assert_eq!(
        fit(&points, &params).unwrap_err(),
        EmbedError::NonFinite { row: 42 }
    );
    let same = Rows::new(vec![1.0; 300], 3).unwrap();
    assert!(matches!(
        fit(&same, &params),
        Err(EmbedError::TooFewPoints { distinct: 1, .. })
    ));
    let ok = fit(&noisy_circle(100, 3, 0.1, 12).0, &params).unwrap();
    assert!(matches!(
        ok.embedding.embed(&Rows::zeros(2, 4).unwrap()),
        Err(EmbedError::DimensionMismatch {
            expected: 3,
            got: 4
        })
    ));
    assert_eq!(
        ok.embedding
            .embed(&Rows::with_cols(3).unwrap())
            .unwrap()
            .rows(),
        0
    );
    let pca = EmbedParams {
        method: Method::Pca,
        dims: 4,
        ..Default::default()
    }
    .check()
    .unwrap();
    assert!(matches!(
        fit(&points.slice_rows(0, 40), &pca),
        Err(EmbedError::DimsExceedFeatures { .. })
    ));
}

#[test]
fn results_do_not_depend_on_the_number_of_threads() {
    // Big enough that every parallel kernel splits its work.
    let (points, _) = noisy_circle(1500, 10, 0.05, 13);
    for method in [Method::Laplacian, Method::Mds] {
        let params = EmbedParams {
            method,
            landmarks: 700,
            dims: 4,
            ..Default::default()
        }
        .check()
        .unwrap();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let three = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let a = one.install(|| fit(&points, &params)).unwrap();
        let b = three.install(|| fit(&points, &params)).unwrap();
        assert_eq!(a.coords, b.coords);
        assert_eq!(a.embedding.to_bytes(), b.embedding.to_bytes());
    }
}
