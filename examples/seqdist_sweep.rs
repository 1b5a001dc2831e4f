//! Sweep of sequence distances for the re-ranking stage, on a folder of
//! labelled BVH files, through the evaluation harness (`core::eval`):
//!
//! ```text
//! cargo run --release --example seqdist_sweep -- /work/shared/data/bandai-sample \
//!     [--only SUBSTRING] [--seeds 0,1,2] [--proper]
//! ```
//!
//! Each variant is a feature set (column blocks of one extraction, each with
//! a weight, optionally standardised per block or projected by PCA), a
//! resampling rate and `core::seqdist` parameters. For speed, the full
//! clip-by-clip distance matrix is computed once per variant (cached in
//! /tmp/seqdist_cache) and the harness's folds look distances up in it, so
//! several seeds cost nothing more. Per-block variances and PCA bases are
//! then fitted on all clips' frames (unsupervised, no labels); `--proper`
//! instead re-runs the listed variants as ordinary retrievers that fit them
//! on each fold's database only. Combinations with a clip-level speed
//! descriptor are formed from cached matrices.
//!
//! Bandai Namco Research Motion Dataset (CC BY-NC 4.0) when run on the
//! shared sample: name it with any numbers you publish.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use motiondb::core::bvh::Clip;
use motiondb::core::eval::{
    Dataset, EvalParams, MethodError, Plan, Ranking, RetrievalIndex, RetrievalMetrics, Retriever,
    evaluate_retrieval,
};
use motiondb::core::features::{AngleEncoding, FeatureParams};
use motiondb::core::matrix::Rows;
use motiondb::core::seqdist::{SeqDistParams, distance};
use motiondb::evaluate::{EvalOptions, load};
use nalgebra::{DMatrix, SymmetricEigen};
use rayon::prelude::*;

/// Which extraction the blocks come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Base {
    /// Sin/cos angles with the heading kept (the `dtw` baseline's poses).
    Heading,
    /// Heading dropped, heading-free positions (the default features).
    NoHeading,
}

/// Blocks of a `velocities: true, root_motion: true` extraction with unit
/// weights: angles, positions, angle velocities, position velocities, root
/// motion (the last three per second).
const N_BLOCKS: usize = 5;

#[derive(Debug, Clone)]
struct Variant {
    name: String,
    base: Base,
    /// Weight of each block; 0 leaves it out. Without `standardise`,
    /// velocities are per second, so 0.1 is the features' velocity_weight.
    weights: [f64; N_BLOCKS],
    /// Divide each block by the square root of its total variance first.
    standardise: bool,
    pca: Option<usize>,
    hz: f64,
    dist: SeqDistParams,
}

impl Variant {
    fn new(name: &str, base: Base, weights: [f64; N_BLOCKS]) -> Self {
        Self {
            name: name.to_owned(),
            base,
            weights,
            standardise: false,
            pca: None,
            hz: 15.0,
            dist: SeqDistParams::default(),
        }
    }
    fn std(mut self) -> Self {
        self.standardise = true;
        self
    }
    fn pca(mut self, k: usize) -> Self {
        self.pca = Some(k);
        self
    }
    fn band(mut self, b: f64) -> Self {
        self.dist.band = b;
        self
    }
    fn pen(mut self, p: f64) -> Self {
        self.dist.step_penalty = p;
        self
    }
    fn charged(mut self) -> Self {
        self.dist.charge_length = true;
        self
    }
    fn tempo(mut self, t: f64) -> Self {
        self.dist.tempo_weight = t;
        self
    }
    fn hz(mut self, hz: f64) -> Self {
        self.hz = hz;
        self
    }
    /// Everything that changes the matrix (not the name).
    fn key(&self) -> String {
        // Without root motion, the key of the first sweeps (4 blocks), so
        // their cached matrices stay valid.
        let w = if self.weights[4] == 0.0 {
            format!("{:?}", &self.weights[..4])
        } else {
            format!("{:?}", self.weights)
        };
        format!(
            "{:?}-{}-{}-{:?}-{}-{:?}",
            self.base, w, self.standardise, self.pca, self.hz, self.dist
        )
    }
}

/// Per clip: the full-rate extraction `(frames, dims)` and block bounds.
struct Extraction {
    rows: Vec<Rows>,
    frame_time: Vec<f64>,
    bounds: [usize; N_BLOCKS + 1],
}

fn extract(clips: &[Clip], base: Base) -> Extraction {
    let params = FeatureParams {
        encoding: AngleEncoding::SinCos,
        drop_heading: base == Base::NoHeading,
        positions: true,
        velocities: true,
        velocity_weight: 1.0,
        root_motion: true,
        root_motion_weight: 1.0,
        ..FeatureParams::default()
    }
    .check()
    .expect("valid features");
    let layout = params.layout(&clips[0].skeleton).expect("layout");
    let (a, p) = (layout.angle_dims(), layout.position_dims());
    let rows = clips
        .par_iter()
        .map(|c| params.extract_with(&layout, c).expect("features"))
        .collect();
    Extraction {
        rows,
        frame_time: clips.iter().map(|c| c.frame_time).collect(),
        bounds: [0, a, a + p, 2 * a + p, 2 * a + 2 * p, 2 * a + 2 * p + 4],
    }
}

/// Frame indices nearest to `k / hz` (as `eval::dtw` resamples).
fn resample_indices(frames: usize, frame_time: f64, hz: f64) -> Vec<usize> {
    let step = 1.0 / (hz * frame_time);
    if step <= 1.0 || frames == 0 {
        return (0..frames).collect();
    }
    let last = frames - 1;
    let mut out = Vec::new();
    let mut t = 0.0_f64;
    while t <= last as f64 + 1e-9 {
        out.push((t.round() as usize).min(last));
        t += step;
    }
    out
}

/// A fitted map from an extraction row to a variant's row.
struct Transform {
    /// `(dims,)` column scale (0 drops the column).
    scale: Vec<f64>,
    keep: Vec<usize>,
    /// Mean `(kept,)` and basis `(kept, k)` when projecting.
    pca: Option<(Vec<f64>, DMatrix<f64>)>,
}

fn fit(v: &Variant, ex: &Extraction, clips: &[usize]) -> Transform {
    let dims = ex.bounds[N_BLOCKS];
    let mut scale = vec![0.0; dims];
    for b in 0..N_BLOCKS {
        let (lo, hi) = (ex.bounds[b], ex.bounds[b + 1]);
        let s = if v.weights[b] == 0.0 {
            0.0
        } else if v.standardise {
            // Total variance of the block over every frame of the clips.
            let (mut n, mut sum, mut sq) = (0.0, vec![0.0; hi - lo], vec![0.0; hi - lo]);
            for &c in clips {
                for r in ex.rows[c].iter() {
                    n += 1.0;
                    for k in lo..hi {
                        sum[k - lo] += r[k];
                        sq[k - lo] += r[k] * r[k];
                    }
                }
            }
            let var: f64 = (0..hi - lo)
                .map(|k| sq[k] / n - (sum[k] / n) * (sum[k] / n))
                .sum();
            if clips.len() == ex.rows.len() {
                eprintln!("block {b}: {} dims, total variance {var:.1}", hi - lo);
            }
            v.weights[b] / var.max(1e-12).sqrt()
        } else {
            v.weights[b]
        };
        scale[lo..hi].iter_mut().for_each(|x| *x = s);
    }
    let keep: Vec<usize> = (0..dims).filter(|&k| scale[k] != 0.0).collect();
    let pca = v.pca.map(|k| {
        // Covariance of every 2nd frame of the clips, `(kept, kept)`.
        let d = keep.len();
        let mut mean = vec![0.0; d];
        let mut cov = DMatrix::<f64>::zeros(d, d);
        let mut n = 0.0;
        let mut x = vec![0.0; d];
        for &c in clips {
            for (t, r) in ex.rows[c].iter().enumerate() {
                if t % 2 != 0 {
                    continue;
                }
                for (i, &col) in keep.iter().enumerate() {
                    x[i] = r[col] * scale[col];
                }
                n += 1.0;
                for i in 0..d {
                    mean[i] += x[i];
                    for j in i..d {
                        cov[(i, j)] += x[i] * x[j];
                    }
                }
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        for i in 0..d {
            for j in i..d {
                let c = cov[(i, j)] / n - mean[i] * mean[j];
                cov[(i, j)] = c;
                cov[(j, i)] = c;
            }
        }
        let eig = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..d).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut basis = DMatrix::<f64>::zeros(d, k);
        for (o, &e) in order.iter().take(k).enumerate() {
            basis.set_column(o, &eig.eigenvectors.column(e));
        }
        (mean, basis)
    });
    Transform { scale, keep, pca }
}

fn apply(t: &Transform, v: &Variant, ex: &Extraction, c: usize) -> Rows {
    let rows = &ex.rows[c];
    let idx = resample_indices(rows.rows(), ex.frame_time[c], v.hz);
    let width = t.pca.as_ref().map_or(t.keep.len(), |(_, b)| b.ncols());
    let mut out = Vec::with_capacity(idx.len() * width);
    let mut x = vec![0.0; t.keep.len()];
    for &f in &idx {
        let r = rows.row(f);
        for (i, &col) in t.keep.iter().enumerate() {
            x[i] = r[col] * t.scale[col];
        }
        match &t.pca {
            None => out.extend_from_slice(&x),
            Some((mean, basis)) => {
                for j in 0..basis.ncols() {
                    out.push((0..x.len()).map(|i| (x[i] - mean[i]) * basis[(i, j)]).sum());
                }
            }
        }
    }
    Rows::new(out, width).expect("width > 0")
}

/// The full `(n, n)` distance matrix, row-major.
fn matrix(seqs: &[Rows], v: &Variant) -> Vec<f64> {
    let p = v.dist.check().expect("valid seqdist");
    let n = seqs.len();
    let upper: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|i| {
            (i + 1..n)
                .map(|j| distance(&seqs[i], &seqs[j], &p))
                .collect()
        })
        .collect();
    let mut m = vec![0.0; n * n];
    for (i, row) in upper.iter().enumerate() {
        for (o, &d) in row.iter().enumerate() {
            let j = i + 1 + o;
            m[i * n + j] = d;
            m[j * n + i] = d;
        }
    }
    m
}

fn cache_path(key: &str) -> PathBuf {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    key.hash(&mut h);
    PathBuf::from(format!("/tmp/seqdist_cache/{:016x}.bin", h.finish()))
}

fn load_cached(key: &str, n: usize) -> Option<Vec<f64>> {
    let bytes = std::fs::read(cache_path(key)).ok()?;
    if bytes.len() != n * n * 8 {
        return None;
    }
    Some(
        bytes
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect(),
    )
}

fn store_cached(key: &str, m: &[f64]) {
    let _ = std::fs::create_dir_all("/tmp/seqdist_cache");
    let bytes: Vec<u8> = m.iter().flat_map(|v| v.to_le_bytes()).collect();
    let _ = std::fs::write(cache_path(key), bytes);
}

/// Ranks by a precomputed matrix: clips are found by address in the
/// dataset's slice, which is where the harness's `&Clip`s point.
struct MatrixMethod {
    name: String,
    base: usize,
    n: usize,
    m: Arc<Vec<f64>>,
}

impl MatrixMethod {
    fn index_of(&self, c: &Clip) -> usize {
        let i = (c as *const Clip as usize - self.base) / std::mem::size_of::<Clip>();
        assert!(i < self.n);
        i
    }
}

struct MatrixIndex {
    db: Vec<usize>,
    n: usize,
    m: Arc<Vec<f64>>,
    method: Arc<MatrixMethod>,
}

struct Shared(Arc<MatrixMethod>);

impl Retriever for Shared {
    fn name(&self) -> &str {
        &self.0.name
    }
    fn build(
        &self,
        database: &[&Clip],
        _seed: u64,
    ) -> Result<Box<dyn RetrievalIndex>, MethodError> {
        Ok(Box::new(MatrixIndex {
            db: database.iter().map(|c| self.0.index_of(c)).collect(),
            n: self.0.n,
            m: self.0.m.clone(),
            method: self.0.clone(),
        }))
    }
}

impl RetrievalIndex for MatrixIndex {
    fn query(&self, query: &Clip) -> Result<Ranking, MethodError> {
        let q = self.method.index_of(query);
        Ok(Ranking::Scores(
            self.db.iter().map(|&d| self.m[q * self.n + d]).collect(),
        ))
    }
}

/// A retriever that fits the variant's transform on each fold's database.
struct Proper {
    v: Variant,
    ex: Arc<Extraction>,
    base: usize,
    n: usize,
}

struct ProperIndex {
    v: Variant,
    ex: Arc<Extraction>,
    t: Transform,
    db: Vec<Rows>,
    base: usize,
}

impl Retriever for Proper {
    fn name(&self) -> &str {
        &self.v.name
    }
    fn build(
        &self,
        database: &[&Clip],
        _seed: u64,
    ) -> Result<Box<dyn RetrievalIndex>, MethodError> {
        let ids: Vec<usize> = database
            .iter()
            .map(|c| (*c as *const Clip as usize - self.base) / std::mem::size_of::<Clip>())
            .collect();
        assert!(ids.iter().all(|&i| i < self.n));
        let t = fit(&self.v, &self.ex, &ids);
        let db = ids
            .iter()
            .map(|&c| apply(&t, &self.v, &self.ex, c))
            .collect();
        Ok(Box::new(ProperIndex {
            v: self.v.clone(),
            ex: self.ex.clone(),
            t,
            db,
            base: self.base,
        }))
    }
}

impl RetrievalIndex for ProperIndex {
    fn query(&self, query: &Clip) -> Result<Ranking, MethodError> {
        let c = (query as *const Clip as usize - self.base) / std::mem::size_of::<Clip>();
        let q = apply(&self.t, &self.v, &self.ex, c);
        let p = self.v.dist.check()?;
        Ok(Ranking::Scores(
            self.db.iter().map(|d| distance(&q, d, &p)).collect(),
        ))
    }
}

/// Mean metrics over seeds, and the spread (max - min) of P@10.
fn evaluate(
    data: &Dataset<'_>,
    method: &dyn Retriever,
    seeds: &[u64],
) -> (RetrievalMetrics, f64, f64) {
    let mut all = Vec::new();
    for &seed in seeds {
        let params = EvalParams {
            seed,
            ..EvalParams::default()
        }
        .check()
        .expect("eval params");
        let plan = Plan::new(data, &params).expect("plan");
        all.push(
            evaluate_retrieval(data, &plan, method)
                .expect("eval")
                .metrics,
        );
    }
    let n = all.len() as f64;
    let mean = |f: &dyn Fn(&RetrievalMetrics) -> f64| all.iter().map(f).sum::<f64>() / n;
    let cross = |m: &RetrievalMetrics| m.cross.clone().expect("fine labels");
    let mut m = all[0].clone();
    m.p1 = mean(&|m| m.p1);
    m.p5 = mean(&|m| m.p5);
    m.p10 = mean(&|m| m.p10);
    m.map = mean(&|m| m.map);
    m.p10_fine = Some(mean(&|m| m.p10_fine.unwrap_or(0.0)));
    m.map_fine = Some(mean(&|m| m.map_fine.unwrap_or(0.0)));
    if let Some(c) = m.cross.as_mut() {
        c.p1 = mean(&|m| cross(m).p1);
        c.p10 = mean(&|m| cross(m).p10);
        c.map = mean(&|m| cross(m).map);
    }
    let p10s: Vec<f64> = all.iter().map(|m| m.p10).collect();
    let crs: Vec<f64> = all.iter().map(|m| cross(m).p10).collect();
    let spread = |v: &[f64]| {
        v.iter().copied().fold(f64::MIN, f64::max) - v.iter().copied().fold(f64::MAX, f64::min)
    };
    (m, spread(&p10s), spread(&crs))
}

fn row(name: &str, m: &RetrievalMetrics, sp: f64, sc: f64, extra: &str) -> String {
    let c = m.cross.clone().expect("fine labels");
    let mut s = format!("{name:<34}");
    for v in [m.p1, m.p10, m.map, m.p10_fine.unwrap_or(0.0), c.p10, c.map] {
        let _ = write!(s, " {v:>7.3}");
    }
    let _ = write!(s, "   ±{sp:.3} ±{sc:.3} {extra}");
    s
}

/// Clip-level speed descriptor: log of the mean speed of every joint (from
/// the position-velocity block), `(n_joints,)` per clip.
fn speed_descriptor(ex: &Extraction, c: usize) -> Vec<f64> {
    let (lo, hi) = (ex.bounds[3], ex.bounds[4]);
    let joints = (hi - lo) / 3;
    let rows = &ex.rows[c];
    let n = rows.rows().max(1) as f64;
    (0..joints)
        .map(|j| {
            let s: f64 = rows
                .iter()
                .map(|r| {
                    let v = &r[lo + 3 * j..lo + 3 * j + 3];
                    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
                })
                .sum();
            (s / n + 1.0).ln()
        })
        .collect()
}

fn median_offdiag(m: &[f64], n: usize) -> f64 {
    let mut v: Vec<f64> = (0..n)
        .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
        .map(|(i, j)| m[i * n + j])
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut dir = None;
    let mut only: Vec<String> = Vec::new();
    let mut seeds = vec![0_u64, 1, 2];
    let mut proper = false;
    // Serial cost per pair of each listed variant instead of metrics.
    let mut bench = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--only" => {
                only = args
                    .next()
                    .expect("value")
                    .split(',')
                    .map(str::to_owned)
                    .collect()
            }
            "--seeds" => {
                seeds = args
                    .next()
                    .expect("value")
                    .split(',')
                    .map(|s| s.parse().expect("seed"))
                    .collect()
            }
            "--proper" => proper = true,
            "--bench" => bench = true,
            other => dir = Some(PathBuf::from(other)),
        }
    }
    let opts = EvalOptions {
        dir: dir.expect("usage: seqdist_sweep DIR"),
        label_field: Some(2),
        fine_label_field: Some(3),
        ..EvalOptions::default()
    };
    let (clips, labels) = load(&opts).expect("load");
    let data = Dataset::new(&clips, &labels).expect("dataset");
    let n = clips.len();
    let base_addr = clips.as_ptr() as usize;
    let mut extractions: HashMap<Base, Arc<Extraction>> = HashMap::new();
    let mut matrices: HashMap<String, Arc<Vec<f64>>> = HashMap::new();

    use Base::{Heading as H, NoHeading as NH};
    let pos = [1.0, 1.0, 0.0, 0.0, 0.0];
    let posvel = |w: f64| [1.0, 1.0, w, w, 0.0];
    let mut variants = vec![
        Variant::new("dtw (angles, heading)", H, [1.0, 0.0, 0.0, 0.0, 0.0]),
        Variant::new("dtw-positions", NH, pos),
        Variant::new("posvel w0.05", NH, posvel(0.05)),
        Variant::new("posvel w0.1", NH, posvel(0.1)),
        Variant::new("posvel w0.2", NH, posvel(0.2)),
        Variant::new("posvel w0.3", NH, posvel(0.3)),
        Variant::new("std pos", NH, pos).std(),
        Variant::new("std posvel 1", NH, [1.0, 1.0, 1.0, 1.0, 0.0]).std(),
        Variant::new("std posvel 0.5", NH, [1.0, 1.0, 0.5, 0.5, 0.0]).std(),
        Variant::new("std posvel 1.5", NH, [1.0, 1.0, 1.5, 1.5, 0.0]).std(),
        Variant::new("std vel only (ddtw)", NH, [0.0, 0.0, 1.0, 1.0, 0.0]).std(),
        Variant::new("std pos+posvel", NH, [1.0, 1.0, 0.0, 1.0, 0.0]).std(),
        Variant::new("std posonly+posvel", NH, [0.0, 1.0, 0.0, 1.0, 0.0]).std(),
    ];
    for b in [0.02, 0.05, 0.2] {
        variants.push(
            Variant::new(
                &format!("std posvel 1 band{b}"),
                NH,
                [1.0, 1.0, 1.0, 1.0, 0.0],
            )
            .std()
            .band(b),
        );
    }
    for p in [0.05, 0.1, 0.2, 0.5, 1.0] {
        variants.push(
            Variant::new(
                &format!("std posvel 1 pen{p}"),
                NH,
                [1.0, 1.0, 1.0, 1.0, 0.0],
            )
            .std()
            .pen(p),
        );
        variants.push(
            Variant::new(&format!("std pos pen{p}"), NH, pos)
                .std()
                .pen(p),
        );
    }
    for t in [0.5, 1.0, 2.0, 4.0] {
        variants.push(
            Variant::new(
                &format!("std posvel 1 tempo{t}"),
                NH,
                [1.0, 1.0, 1.0, 1.0, 0.0],
            )
            .std()
            .tempo(t),
        );
        variants.push(
            Variant::new(&format!("std pos tempo{t}"), NH, pos)
                .std()
                .tempo(t),
        );
    }
    for k in [8, 12, 16] {
        variants.push(Variant::new(&format!("pca{k} dtw-positions"), NH, pos).pca(k));
        variants.push(
            Variant::new(
                &format!("pca{k} std posvel 1"),
                NH,
                [1.0, 1.0, 1.0, 1.0, 0.0],
            )
            .std()
            .pca(k),
        );
    }
    // Positions and their velocities only (no angles): `P` with the
    // position-velocity weight `w` in seconds, unstandardised.
    let pv = |w: f64, r: f64| [0.0, 1.0, 0.0, w, r];
    for w in [0.25, 0.35, 0.5, 0.7, 1.0] {
        variants.push(Variant::new(&format!("P+V w{w}"), NH, pv(w, 0.0)));
    }
    variants.push(Variant::new("P only", NH, pv(0.0, 0.0)));
    variants.push(Variant::new(
        "V only (ddtw on positions)",
        NH,
        [0.0, 0.0, 0.0, 1.0, 0.0],
    ));
    for r in [0.1, 0.25, 0.5] {
        variants.push(Variant::new(&format!("P+V w0.5 root{r}"), NH, pv(0.5, r)));
    }
    for b in [0.05, 0.2] {
        variants.push(Variant::new(&format!("P+V w0.5 band{b}"), NH, pv(0.5, 0.0)).band(b));
    }
    for p in [100.0, 300.0, 1000.0] {
        variants.push(Variant::new(&format!("P+V w0.5 pen{p}"), NH, pv(0.5, 0.0)).pen(p));
    }
    for p in [2000.0, 4000.0] {
        variants.push(Variant::new(&format!("P+V w0.5 pen{p}"), NH, pv(0.5, 0.0)).pen(p));
    }
    for w in [0.25, 0.35, 0.7, 1.0] {
        variants.push(Variant::new(&format!("P+V w{w} pen1000"), NH, pv(w, 0.0)).pen(1000.0));
    }
    variants.push(
        Variant::new("P+V w0.5 pen1000 band0.2", NH, pv(0.5, 0.0))
            .pen(1000.0)
            .band(0.2),
    );
    variants.push(
        Variant::new("P+V w0.5 pen1000 band0.05", NH, pv(0.5, 0.0))
            .pen(1000.0)
            .band(0.05),
    );
    variants.push(Variant::new("P+V w0.5 pen1000 root2", NH, pv(0.5, 2.0)).pen(1000.0));
    variants.push(Variant::new("P only pen1000", NH, pv(0.0, 0.0)).pen(1000.0));
    variants.push(Variant::new("dtw-positions pen1000", NH, pos).pen(1000.0));
    for k in [8, 12, 16] {
        variants.push(
            Variant::new(&format!("pca{k} P+V w0.5 pen1000"), NH, pv(0.5, 0.0))
                .pca(k)
                .pen(1000.0),
        );
    }
    for t in [0.5, 2.0] {
        variants.push(Variant::new(&format!("P+V w0.5 tempo{t}"), NH, pv(0.5, 0.0)).tempo(t));
    }
    for k in [8, 12, 16] {
        variants.push(Variant::new(&format!("pca{k} P+V w0.5"), NH, pv(0.5, 0.0)).pca(k));
    }
    for hz in [10.0, 30.0] {
        variants.push(Variant::new(&format!("P+V w0.5 {hz}Hz"), NH, pv(0.5, 0.0)).hz(hz));
    }
    // The final sweep (names start with "F "): step penalties charging
    // only excess steps (the default) against charging the length
    // difference too.
    for p in [0.0, 300.0, 1000.0, 2000.0, 4000.0, 8000.0] {
        variants.push(Variant::new(&format!("F P+V w0.5 pen{p}"), NH, pv(0.5, 0.0)).pen(p));
    }
    for p in [1000.0, 4000.0] {
        variants.push(
            Variant::new(&format!("F P+V w0.5 pen{p} charged"), NH, pv(0.5, 0.0))
                .pen(p)
                .charged(),
        );
    }
    for w in [0.25, 0.35, 0.7, 1.0] {
        variants.push(Variant::new(&format!("F P+V w{w} pen2000"), NH, pv(w, 0.0)).pen(2000.0));
    }
    variants.push(Variant::new("F P only pen2000", NH, pv(0.0, 0.0)).pen(2000.0));
    variants.push(Variant::new("F dtw-positions pen2000", NH, pos).pen(2000.0));
    variants.push(
        Variant::new("F P+V w0.5 pen2000 band0.05", NH, pv(0.5, 0.0))
            .pen(2000.0)
            .band(0.05),
    );
    variants.push(
        Variant::new("F P+V w0.5 pen2000 band0.2", NH, pv(0.5, 0.0))
            .pen(2000.0)
            .band(0.2),
    );
    variants.push(
        Variant::new("F P+V w0.5 pen2000 10Hz", NH, pv(0.5, 0.0))
            .pen(2000.0)
            .hz(10.0),
    );
    for k in [8, 12, 16] {
        variants.push(Variant::new(&format!("F pca{k} P+V w0.5"), NH, pv(0.5, 0.0)).pca(k));
        variants.push(
            Variant::new(&format!("F pca{k} P+V w0.5 pen2000"), NH, pv(0.5, 0.0))
                .pca(k)
                .pen(2000.0),
        );
    }
    let all1 = [1.0, 1.0, 1.0, 1.0];
    for r in [0.25, 0.5, 1.0, 2.0] {
        let w = [all1[0], all1[1], all1[2], all1[3], r];
        variants.push(Variant::new(&format!("std posvel 1 root{r}"), NH, w).std());
        variants.push(Variant::new(&format!("std pos root{r}"), NH, [1.0, 1.0, 0.0, 0.0, r]).std());
    }
    for w in [0.05, 0.1, 0.2] {
        variants.push(Variant::new(
            &format!("posvel w0.1 root{w}"),
            NH,
            [1.0, 1.0, 0.1, 0.1, w],
        ));
    }
    variants.push(
        Variant::new("std posvel 1 10Hz", NH, [1.0, 1.0, 1.0, 1.0, 0.0])
            .std()
            .hz(10.0),
    );
    variants.push(
        Variant::new("std posvel 1 30Hz", NH, [1.0, 1.0, 1.0, 1.0, 0.0])
            .std()
            .hz(30.0),
    );
    let variants: Vec<Variant> = variants
        .into_iter()
        .filter(|v| only.is_empty() || only.iter().any(|o| v.name.contains(o.as_str())))
        .collect();

    println!(
        "{:<34} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7}   spread(p10, cross_p10) over seeds {seeds:?}",
        "variant", "p1", "p10", "map", "p10_fi", "x_p10", "x_map"
    );
    let all: Vec<usize> = (0..n).collect();
    for v in &variants {
        let ex = extractions
            .entry(v.base)
            .or_insert_with(|| Arc::new(extract(&clips, v.base)))
            .clone();
        if bench {
            let t = fit(v, &ex, &all);
            let seqs: Vec<Rows> = (0..n).map(|c| apply(&t, v, &ex, c)).collect();
            let p = v.dist.check().expect("valid seqdist");
            let started = Instant::now();
            let mut pairs = 0_usize;
            let mut acc = 0.0;
            // 10 queries spread over the clips against every clip, serially.
            for q in (0..n).step_by(n / 10) {
                for d in &seqs {
                    acc += distance(&seqs[q], d, &p);
                    pairs += 1;
                }
            }
            let us = 1e6 * started.elapsed().as_secs_f64() / pairs as f64;
            let frames: f64 = seqs.iter().map(|s| s.rows() as f64).sum::<f64>() / n as f64;
            println!(
                "{:<34} {} dims, mean {frames:.0} frames: {us:.1} us/pair serial, 120 candidates {:.2} ms ({acc:.3e})",
                v.name,
                seqs[0].cols(),
                120.0 * us / 1e3
            );
            continue;
        }
        if proper {
            let method = Proper {
                v: v.clone(),
                ex,
                base: base_addr,
                n,
            };
            let started = Instant::now();
            let (m, sp, sc) = evaluate(&data, &method, &seeds);
            let extra = format!("proper {:.0}s", started.elapsed().as_secs_f64());
            println!("{}", row(&v.name, &m, sp, sc, &extra));
            continue;
        }
        let key = v.key();
        let (m, extra) = match load_cached(&key, n) {
            Some(m) => (m, "cached".to_owned()),
            None => {
                let t = fit(v, &ex, &all);
                let seqs: Vec<Rows> = (0..n).map(|c| apply(&t, v, &ex, c)).collect();
                let started = Instant::now();
                let m = matrix(&seqs, v);
                let secs = started.elapsed().as_secs_f64();
                store_cached(&key, &m);
                let pairs = (n * (n - 1) / 2) as f64;
                let dims = seqs[0].cols();
                (
                    m,
                    format!(
                        "{dims}d {:.1}s {:.0}us/pair(2 threads)",
                        secs,
                        1e6 * secs / pairs
                    ),
                )
            }
        };
        let m = Arc::new(m);
        matrices.insert(v.name.clone(), m.clone());
        let method = Shared(Arc::new(MatrixMethod {
            name: v.name.clone(),
            base: base_addr,
            n,
            m,
        }));
        let (r, sp, sc) = evaluate(&data, &method, &seeds);
        println!("{}", row(&v.name, &r, sp, sc, &extra));
    }

    // The ceiling of each metric under this protocol: same cell first, then
    // same label, then the rest.
    let oracle: Vec<f64> = (0..n * n)
        .map(|k| {
            let (a, b) = (&labels[k / n], &labels[k % n]);
            match (a.label == b.label, a.fine == b.fine) {
                (true, true) => 0.0,
                (true, false) => 1.0,
                _ => 2.0,
            }
        })
        .collect();
    if only.is_empty() || only.iter().any(|o| o == "oracle") {
        let method = Shared(Arc::new(MatrixMethod {
            name: "oracle (labels)".into(),
            base: base_addr,
            n,
            m: Arc::new(oracle),
        }));
        let (r, sp, sc) = evaluate(&data, &method, &seeds);
        println!("{}", row("oracle (labels)", &r, sp, sc, ""));
    }

    // How far clip length alone goes: |ln(n / m)|.
    let len_m: Vec<f64> = (0..n * n)
        .map(|k| {
            (clips[k / n].frames as f64 / clips[k % n].frames as f64)
                .ln()
                .abs()
        })
        .collect();
    let method = Shared(Arc::new(MatrixMethod {
        name: "length ratio alone".into(),
        base: base_addr,
        n,
        m: Arc::new(len_m),
    }));
    let (r, sp, sc) = evaluate(&data, &method, &seeds);
    println!("{}", row("length ratio alone", &r, sp, sc, ""));

    // Combinations with the per-joint speed descriptor: D = dtw / med(dtw)
    // + alpha * desc / med(desc), both medians over all pairs.
    if proper {
        return;
    }
    let ex = extractions
        .entry(NH)
        .or_insert_with(|| Arc::new(extract(&clips, NH)))
        .clone();
    let desc: Vec<Vec<f64>> = (0..n).map(|c| speed_descriptor(&ex, c)).collect();
    let mut dm = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            dm[i * n + j] = desc[i]
                .iter()
                .zip(&desc[j])
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                / desc[i].len() as f64;
        }
    }
    let dmed = median_offdiag(&dm, n);
    let speed_only = Shared(Arc::new(MatrixMethod {
        name: "speed descriptor alone".into(),
        base: base_addr,
        n,
        m: Arc::new(dm.clone()),
    }));
    let (r, sp, sc) = evaluate(&data, &speed_only, &seeds);
    println!("{}", row("speed descriptor alone", &r, sp, sc, ""));
    let combine_with: Vec<String> = ["dtw-positions", "std pos", "std posvel 1", "std posvel 0.5"]
        .iter()
        .map(|s| s.to_string())
        .filter(|s| matrices.contains_key(s))
        .collect();
    for base in combine_with {
        let bm = matrices[&base].clone();
        let bmed = median_offdiag(&bm, n);
        for alpha in [0.1, 0.25, 0.5, 1.0] {
            let m: Vec<f64> = bm
                .iter()
                .zip(&dm)
                .map(|(a, d)| a / bmed + alpha * d / dmed)
                .collect();
            let name = format!("{base} + {alpha} speed");
            let method = Shared(Arc::new(MatrixMethod {
                name: name.clone(),
                base: base_addr,
                n,
                m: Arc::new(m),
            }));
            let (r, sp, sc) = evaluate(&data, &method, &seeds);
            println!("{}", row(&name, &r, sp, sc, ""));
        }
    }
}
