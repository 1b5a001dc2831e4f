//! The IO side of `motiondb eval`: reads a folder of BVH files, labels the
//! clips from their file names, runs the selected methods through the pure
//! harness (`core::eval`), prints an aligned table and writes the JSON
//! report. Everything numeric happens in `core::eval`; this module only
//! reads, selects and prints.
//!
//! Pipeline methods plug in by name in [`registry`]: the one place that
//! lists every method the command can run.

use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;

use crate::core::bvh::{Clip, ParseError, ParseLimits, parse};
use crate::core::eval::segments::{
    DEPTH, RangeHit, SegmentOutcome, SubsequenceDtw, SyntheticTakes,
};
use crate::core::eval::{
    Classifier, Dataset, Descriptor, DescriptorParams, Dtw, DtwAngles, DtwParams, EvalError,
    EvalParams, LabelError, LabelRule, Labelled, Plan, RecognitionOutcome, Report,
    RetrievalOutcome, Retriever,
};
use crate::core::index::IndexSettings;

/// What the `eval` command was asked to do.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// A folder of `.bvh` files, read in file-name order.
    pub dir: PathBuf,
    /// 1-based `_`-separated field of the file stem holding the label
    /// (Bandai `dataset-2_walk_normal_001`: field 2 is the content `walk`).
    pub label_field: Option<usize>,
    /// Alternatively, a pattern whose one capture group is the label.
    pub label_regex: Option<String>,
    /// 1-based field holding the fine label (Bandai: 3, the style).
    pub fine_label_field: Option<usize>,
    /// Method names (retrievers and classifier families); empty runs every
    /// registered method.
    pub methods: Vec<String>,
    pub folds: usize,
    pub max_queries: Option<usize>,
    pub seed: u64,
    /// Where to write the JSON report.
    pub json: Option<PathBuf>,
    /// The settings of the `default`, `pca`, `mds` and recognition methods
    /// (the default preset, or overrides as for `PUT /collections/{c}`).
    pub settings: IndexSettings,
    /// Evaluate segment search on synthetic long takes instead
    /// (`run_segments`).
    pub segments: bool,
    /// With `segments`: the takes and `scale - 1` noisy copies of them (the
    /// scaling bench's +-0.5 degrees), for query times in a large library.
    pub scale: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("."),
            label_field: None,
            label_regex: None,
            fine_label_field: None,
            methods: Vec::new(),
            folds: 5,
            max_queries: None,
            seed: 0,
            json: None,
            settings: IndexSettings::default(),
            segments: false,
            scale: 1,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    #[error("--settings: {0}")]
    Settings(String),
    #[error("{0}: no such folder")]
    MissingDir(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}: holds no .bvh files")]
    NoClips(PathBuf),
    #[error("{path}: {source}")]
    Parse {
        path: PathBuf,
        #[source]
        source: ParseError,
    },
    #[error("{0}: the file name is not valid UTF-8")]
    NonUtf8(PathBuf),
    #[error("no label rule: give a label field (1-based, e.g. 2) or a label regex")]
    NoLabelRule,
    #[error("give a label field or a label regex, not both")]
    TwoLabelRules,
    #[error("bad label rule: {0}")]
    LabelRule(#[source] LabelError),
    #[error("{path}: {source}")]
    Label {
        path: PathBuf,
        #[source]
        source: LabelError,
    },
    #[error("unknown method {name:?}; available: {available}")]
    UnknownMethod { name: String, available: String },
    #[error(transparent)]
    Eval(#[from] EvalError),
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

/// The methods `eval` can run, by name.
pub struct MethodRegistry {
    retrievers: Vec<Box<dyn Retriever>>,
    /// Family name -> its variants (e.g. `le` -> HMMs of 1..6 states).
    classifiers: Vec<(String, Vec<Box<dyn Classifier>>)>,
}

impl MethodRegistry {
    pub fn empty() -> Self {
        Self {
            retrievers: Vec::new(),
            classifiers: Vec::new(),
        }
    }

    /// The baselines: `dtw` and `descriptor` on sin/cos of every rotation
    /// angle as in the file (heading kept, the better choice measured on
    /// the Bandai sample), `dtw-noheading` and `descriptor-noheading` with
    /// the heading dropped, and `dtw-positions` with the heading dropped and
    /// heading-free joint positions added; `dtw-angles`, the independent
    /// DTW on the file's rotation channels in degrees (`eval::DtwAngles`).
    pub fn baselines() -> Self {
        let mut r = Self::empty();
        let dtw = DtwParams::default();
        let mut dtw_noheading = DtwParams::default();
        dtw_noheading.features.drop_heading = true;
        let mut dtw_positions = dtw_noheading.clone();
        dtw_positions.features.positions = true;
        let desc = DescriptorParams::default();
        let mut desc_noheading = DescriptorParams::default();
        desc_noheading.features.drop_heading = true;
        // Defaults with booleans flipped always pass their checks; a
        // baseline that did not would be left out rather than panic.
        for (name, params) in [
            ("dtw", dtw),
            ("dtw-noheading", dtw_noheading),
            ("dtw-positions", dtw_positions),
        ] {
            if let Ok(m) = Dtw::new(name, &params) {
                r.add_retriever(Box::new(m));
            }
        }
        r.add_retriever(Box::new(DtwAngles));
        for (name, params) in [
            ("descriptor", desc),
            ("descriptor-noheading", desc_noheading),
        ] {
            if let Ok(m) = Descriptor::new(name, &params) {
                r.add_retriever(Box::new(m));
            }
        }
        r
    }

    /// Adds (or replaces, by name) a retrieval method.
    pub fn add_retriever(&mut self, method: Box<dyn Retriever>) {
        self.retrievers.retain(|m| m.name() != method.name());
        self.retrievers.push(method);
    }

    /// Adds (or replaces) a classifier family and its variants.
    pub fn add_classifiers(&mut self, family: &str, variants: Vec<Box<dyn Classifier>>) {
        self.classifiers.retain(|(f, _)| f != family);
        self.classifiers.push((family.to_owned(), variants));
    }

    /// Every method name, retrievers first, in registration order.
    pub fn names(&self) -> Vec<String> {
        let r = self.retrievers.iter().map(|m| m.name().to_owned());
        r.chain(self.classifiers.iter().map(|(f, _)| f.clone()))
            .collect()
    }
}

/// Every method `eval` knows. EXTENSION POINT: the pipeline methods
/// (`default`, `paper`, `pca`, `mds`) and the HMM classifier families
/// (`le`, `pca`, `mds`, one variant per state count) are registered here,
/// e.g. `r.add_retriever(Box::new(pipeline::Method::new("default", ..)))`
/// and `r.add_classifiers("le", (1..=6).map(..).collect())`.
pub fn registry(default_settings: &IndexSettings) -> MethodRegistry {
    use crate::core::embed;
    use crate::core::index::methods::{HmmClassifier, PipelineRetriever};
    let mut r = MethodRegistry::baselines();
    for m in PipelineRetriever::standard(default_settings) {
        r.add_retriever(Box::new(m));
    }
    r.add_classifiers(
        "le",
        HmmClassifier::family("le", default_settings, embed::Method::Laplacian),
    );
    r.add_classifiers(
        "pca",
        HmmClassifier::family("pca", default_settings, embed::Method::Pca),
    );
    r.add_classifiers(
        "mds",
        HmmClassifier::family("mds", default_settings, embed::Method::Mds),
    );
    r
}

/// Runs `opts` with every method of [`registry`], printing to stdout.
pub fn run(opts: &EvalOptions) -> Result<Report, EvaluateError> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    run_with(opts, &registry(&opts.settings), &mut out)
}

/// Loads the clips, runs the selected methods of `registry`, writes the
/// table (and progress lines) to `out` and the JSON to `opts.json`.
pub fn run_with(
    opts: &EvalOptions,
    registry: &MethodRegistry,
    out: &mut dyn Write,
) -> Result<Report, EvaluateError> {
    let (retrievers, classifiers) = select(opts, registry)?;
    let started = Instant::now();
    let (clips, labels) = load(opts)?;
    let _ = writeln!(
        out,
        "read {} clips from {} in {:.1} s",
        clips.len(),
        opts.dir.display(),
        started.elapsed().as_secs_f64()
    );
    let data = Dataset::new(&clips, &labels)?;
    let params = EvalParams {
        folds: opts.folds,
        max_queries: opts.max_queries,
        seed: opts.seed,
        ..EvalParams::default()
    };
    let plan = Plan::new(&data, &params.check()?)?;
    let _ = writeln!(
        out,
        "{} folds, {} queries, seed {}",
        plan.folds(),
        plan.n_queries(),
        opts.seed
    );

    let mut report = Report::default();
    let mut rows = Vec::new();
    for method in retrievers {
        let started = Instant::now();
        let outcome = crate::core::eval::evaluate_retrieval(&data, &plan, method)?;
        let total = started.elapsed().as_secs_f64();
        let _ = writeln!(out, "{}: {:.1} s", outcome.method, total);
        if outcome.method == "default" {
            report.build_seconds = Some(outcome.mean_build_seconds());
            report.query_ms_median = outcome.median_query_ms();
        }
        report
            .retrieval
            .insert(outcome.method.clone(), outcome.metrics.clone());
        rows.push((outcome, total));
    }
    let mut recognition = Vec::new();
    for classifier in classifiers {
        let outcome = crate::core::eval::evaluate_recognition(&data, &plan, classifier)?;
        report
            .recognition
            .entry(outcome.family.clone())
            .or_default()
            .insert(outcome.variant.clone(), outcome.rate);
        recognition.push(outcome);
    }
    let _ = out.write_all(retrieval_table(&rows).as_bytes());
    if !recognition.is_empty() {
        let _ = out.write_all(recognition_table(&recognition).as_bytes());
    }
    if let Some(path) = &opts.json {
        write_json(path, &report)?;
        let _ = writeln!(out, "wrote {}", path.display());
    }
    Ok(report)
}

/// The segment methods `eval --segments` runs.
pub const SEGMENT_METHODS: [&str; 2] = ["default", "subsequence-dtw"];

/// `eval --segments`: builds the synthetic takes of `opts.dir`'s clips
/// (`core::eval::segments`), runs the default pipeline's segment search
/// and the exhaustive subsequence-DTW baseline over them, prints a table to
/// `out` and writes the figures as JSON to `opts.json`.
pub fn run_segments(
    opts: &EvalOptions,
    out: &mut dyn Write,
) -> Result<Vec<SegmentOutcome>, EvaluateError> {
    let methods: Vec<&str> = if opts.methods.is_empty() {
        SEGMENT_METHODS.to_vec()
    } else {
        for m in &opts.methods {
            if !SEGMENT_METHODS.contains(&m.as_str()) {
                return Err(EvaluateError::UnknownMethod {
                    name: m.clone(),
                    available: SEGMENT_METHODS.join(", "),
                });
            }
        }
        opts.methods.iter().map(String::as_str).collect()
    };
    let settings = &opts.settings;
    let (clips, labels) = load(opts)?;
    let mut takes = SyntheticTakes::new(&clips, &labels, opts.seed)
        .map_err(|e| EvaluateError::Settings(e.to_string()))?;
    takes.add_noisy_copies(opts.scale.saturating_sub(1), opts.seed);
    let _ = writeln!(
        out,
        "{} takes of {} frames ({:.1} min) from {} clips, {} queries, seed {}",
        takes.takes.len(),
        takes.frames(),
        takes.frames() as f64 * clips[0].frame_time / 60.0,
        clips.len() - takes.queries.len(),
        takes.queries.len(),
        opts.seed
    );
    let mut outcomes = Vec::new();
    for method in methods {
        let started = Instant::now();
        let mut ms = Vec::with_capacity(takes.queries.len());
        let mut hits = Vec::with_capacity(takes.queries.len());
        match method {
            "default" => {
                let checked = settings
                    .check()
                    .map_err(|e| EvaluateError::Settings(e.to_string()))?;
                let refs: Vec<&Clip> = takes.takes.iter().collect();
                let index = crate::core::index::build(&refs, &checked, &|_, _| {})
                    .map_err(|e| EvaluateError::Settings(format!("index build: {e}")))?;
                let _ = writeln!(
                    out,
                    "default: index of the takes built in {:.1} s",
                    started.elapsed().as_secs_f64()
                );
                // Where a query's time goes, summed over the queries.
                let mut stages: Vec<(&'static str, f64)> = Vec::new();
                for &q in &takes.queries {
                    let t = Instant::now();
                    let a = index
                        .segments(&clips[q], None, DEPTH)
                        .map_err(|e| EvaluateError::Settings(format!("segment search: {e}")))?;
                    for &(stage, secs) in &a.seconds {
                        match stages.iter_mut().find(|(s, _)| *s == stage) {
                            Some((_, total)) => *total += secs,
                            None => stages.push((stage, secs)),
                        }
                    }
                    // Inside the timing: a search's answer is in frames.
                    let ranges = index.hit_ranges(&a.hits, None, |k| {
                        let take = &takes.takes[a.hits[k].clip];
                        Some((take.frame_time, take.frames))
                    });
                    ms.push(t.elapsed().as_secs_f64() * 1e3);
                    hits.push(
                        a.hits
                            .iter()
                            .zip(ranges)
                            .filter_map(|(h, r)| {
                                r.map(|(start, end)| RangeHit {
                                    take: h.clip,
                                    start,
                                    end,
                                })
                            })
                            .collect(),
                    );
                }
                let per_query = 1e3 / takes.queries.len().max(1) as f64;
                let laps: Vec<String> = stages
                    .iter()
                    .map(|(s, secs)| format!("{s} {:.2}", secs * per_query))
                    .collect();
                let _ = writeln!(out, "default: query stages (ms, mean): {}", laps.join(", "));
            }
            _ => {
                let dtw = SubsequenceDtw::new(&takes.takes, 15.0);
                for &q in &takes.queries {
                    let t = Instant::now();
                    hits.push(dtw.search(&clips[q], DEPTH));
                    ms.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let outcome = takes.score(method, &labels, &hits, &mut ms);
        let _ = writeln!(out, "{method}: {:.1} s", started.elapsed().as_secs_f64());
        outcomes.push(outcome);
    }
    let _ = out.write_all(segment_table(&outcomes).as_bytes());
    if let Some(path) = &opts.json {
        let text =
            serde_json::to_string_pretty(&outcomes).map_err(|source| EvaluateError::Json {
                path: path.clone(),
                source,
            })?;
        std::fs::write(path, text + "\n").map_err(|source| EvaluateError::Io {
            path: path.clone(),
            source,
        })?;
        let _ = writeln!(out, "wrote {}", path.display());
    }
    Ok(outcomes)
}

/// One row per segment method.
pub fn segment_table(rows: &[SegmentOutcome]) -> String {
    let width = rows
        .iter()
        .map(|o| o.method.len())
        .max()
        .unwrap_or(6)
        .max(6);
    let mut s = format!("{:<width$}", "method");
    for c in ["p1", "p10", "map", "top_iou", "query_ms"] {
        let _ = write!(s, " {c:>9}");
    }
    s.push('\n');
    for o in rows {
        let _ = writeln!(
            s,
            "{:<width$} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.2}",
            o.method, o.p_at_1, o.p_at_10, o.map, o.top_iou, o.median_query_ms
        );
    }
    s
}

type Selected<'r> = (Vec<&'r dyn Retriever>, Vec<&'r dyn Classifier>);

/// The methods named in `opts` (all when none is named), in registry order.
fn select<'r>(
    opts: &EvalOptions,
    registry: &'r MethodRegistry,
) -> Result<Selected<'r>, EvaluateError> {
    let wanted = |name: &str| opts.methods.is_empty() || opts.methods.iter().any(|m| m == name);
    let names = registry.names();
    if let Some(unknown) = opts.methods.iter().find(|m| !names.contains(m)) {
        return Err(EvaluateError::UnknownMethod {
            name: unknown.clone(),
            available: names.join(", "),
        });
    }
    let retrievers = registry
        .retrievers
        .iter()
        .filter(|m| wanted(m.name()))
        .map(|m| m.as_ref())
        .collect();
    let classifiers = registry
        .classifiers
        .iter()
        .filter(|(f, _)| wanted(f))
        .flat_map(|(_, v)| v.iter().map(|c| c.as_ref()))
        .collect();
    Ok((retrievers, classifiers))
}

/// Every `.bvh` file of `opts.dir` (sorted by name), parsed and labelled.
pub fn load(opts: &EvalOptions) -> Result<(Vec<Clip>, Vec<Labelled>), EvaluateError> {
    let rule = match (opts.label_field, &opts.label_regex) {
        (Some(_), Some(_)) => return Err(EvaluateError::TwoLabelRules),
        (Some(f), None) => LabelRule::field(f),
        (None, Some(p)) => LabelRule::regex(p),
        (None, None) => return Err(EvaluateError::NoLabelRule),
    }
    .map_err(EvaluateError::LabelRule)?;
    let fine_rule = opts
        .fine_label_field
        .map(LabelRule::field)
        .transpose()
        .map_err(EvaluateError::LabelRule)?;
    let paths = bvh_files(&opts.dir)?;
    let labels = paths
        .iter()
        .map(|path| {
            let stem = path
                .file_stem()
                .and_then(|s| s.to_str())
                .ok_or_else(|| EvaluateError::NonUtf8(path.clone()))?;
            let label_err = |source| EvaluateError::Label {
                path: path.clone(),
                source,
            };
            Ok(Labelled {
                name: stem.to_owned(),
                label: rule.apply(stem).map_err(label_err)?,
                fine: fine_rule
                    .as_ref()
                    .map(|r| r.apply(stem))
                    .transpose()
                    .map_err(label_err)?,
            })
        })
        .collect::<Result<Vec<_>, EvaluateError>>()?;
    let clips = paths
        .par_iter()
        .map(|path| {
            let bytes = std::fs::read(path).map_err(|source| EvaluateError::Io {
                path: path.clone(),
                source,
            })?;
            parse(&bytes, &ParseLimits::default()).map_err(|source| EvaluateError::Parse {
                path: path.clone(),
                source,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((clips, labels))
}

fn bvh_files(dir: &Path) -> Result<Vec<PathBuf>, EvaluateError> {
    if !dir.is_dir() {
        return Err(EvaluateError::MissingDir(dir.to_owned()));
    }
    let io = |source| EvaluateError::Io {
        path: dir.to_owned(),
        source,
    };
    let mut paths = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let is_bvh = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("bvh"));
        if is_bvh && path.is_file() {
            paths.push(path);
        }
    }
    if paths.is_empty() {
        return Err(EvaluateError::NoClips(dir.to_owned()));
    }
    paths.sort();
    Ok(paths)
}

fn write_json(path: &Path, report: &Report) -> Result<(), EvaluateError> {
    let text = serde_json::to_string_pretty(report).map_err(|source| EvaluateError::Json {
        path: path.to_owned(),
        source,
    })?;
    std::fs::write(path, text + "\n").map_err(|source| EvaluateError::Io {
        path: path.to_owned(),
        source,
    })
}

/// One row per method: the metrics, then mean build seconds per fold,
/// median query milliseconds and the method's total seconds.
pub fn retrieval_table(rows: &[(RetrievalOutcome, f64)]) -> String {
    let width = rows
        .iter()
        .map(|(o, _)| o.method.len())
        .max()
        .unwrap_or(6)
        .max(6);
    let cols = [
        "p1",
        "p5",
        "p10",
        "map",
        "p10_fine",
        "map_fine",
        "cross_p1",
        "cross_p10",
        "cross_map",
        "build_s",
        "query_ms",
        "total_s",
    ];
    let mut s = format!("{:<width$}", "method");
    for c in cols {
        let _ = write!(s, " {c:>9}");
    }
    s.push('\n');
    let opt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"));
    for (o, total) in rows {
        let m = &o.metrics;
        let cross = m.cross.as_ref();
        let cells = [
            format!("{:.3}", m.p1),
            format!("{:.3}", m.p5),
            format!("{:.3}", m.p10),
            format!("{:.3}", m.map),
            opt(m.p10_fine),
            opt(m.map_fine),
            opt(cross.map(|c| c.p1)),
            opt(cross.map(|c| c.p10)),
            opt(cross.map(|c| c.map)),
            format!("{:.2}", o.mean_build_seconds()),
            o.median_query_ms()
                .map_or_else(|| "-".to_owned(), |v| format!("{v:.2}")),
            format!("{total:.1}"),
        ];
        let _ = write!(s, "{:<width$}", o.method);
        for c in cells {
            let _ = write!(s, " {c:>9}");
        }
        s.push('\n');
    }
    s
}

/// One row per classifier family, one column per variant.
pub fn recognition_table(outcomes: &[RecognitionOutcome]) -> String {
    let mut s = String::from("recognition rate\n");
    let mut families: Vec<&str> = outcomes.iter().map(|o| o.family.as_str()).collect();
    families.dedup();
    for family in families {
        let _ = write!(s, "{family:<8}");
        for o in outcomes.iter().filter(|o| o.family == family) {
            let _ = write!(s, " {}:{:.3}", o.variant, o.rate);
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_folder_is_a_clear_error() {
        let opts = EvalOptions {
            dir: PathBuf::from("/no/such/folder"),
            label_field: Some(2),
            ..EvalOptions::default()
        };
        let err = load(&opts).unwrap_err();
        assert!(matches!(err, EvaluateError::MissingDir(_)));
        assert_eq!(err.to_string(), "/no/such/folder: no such folder");
    }

    #[test]
    fn an_unknown_method_names_the_available_ones() {
        let opts = EvalOptions {
            methods: vec!["nope".into()],
            label_field: Some(2),
            ..EvalOptions::default()
        };
        let registry = MethodRegistry::baselines();
        let err = select(&opts, &registry).map(|_| ()).unwrap_err();
        assert!(
            err.to_string()
                .contains("dtw, dtw-noheading, dtw-positions, dtw-angles, descriptor"),
            "{err}"
        );
    }

    #[test]
    fn a_label_rule_is_required_and_unique() {
        let dir = tempfile::tempdir().unwrap();
        let opts = EvalOptions {
            dir: dir.path().to_owned(),
            ..EvalOptions::default()
        };
        assert!(matches!(load(&opts), Err(EvaluateError::NoLabelRule)));
        let opts = EvalOptions {
            label_field: Some(2),
            label_regex: Some("(x)".into()),
            ..opts
        };
        assert!(matches!(load(&opts), Err(EvaluateError::TwoLabelRules)));
        let opts = EvalOptions {
            label_regex: None,
            ..opts
        };
        assert!(matches!(load(&opts), Err(EvaluateError::NoClips(_))));
    }
}
