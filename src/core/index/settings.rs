//! A collection's index settings: the JSON a client sends with
//! `PUT /collections/{collection}`, checked once into every stage's valid
//! parameters. Two presets: `default` (chosen by the evaluation, see the
//! README) and `paper` (Sato, Aoki and Nagahashi as published).

use serde::{Deserialize, Serialize};

use crate::core::cluster::ClaraParams;
use crate::core::embed::{EmbedParams, KernelWidth, Method, Metric};
use crate::core::features::{AngleEncoding, Body, FeatureParams};
use crate::core::hmm::HmmParams;
use crate::core::seqdist::{CheckedSeqDistParams, SeqDistParams};
use crate::core::sets::{SetParams, Threshold};
use crate::core::strings::StringParams;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    #[default]
    Default,
    Paper,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmbeddingSettings {
    pub method: Method,
    pub dims: usize,
    pub landmarks: usize,
    pub knn: usize,
    pub kernel: KernelWidth,
    pub nystrom_k: usize,
    /// Frames per second the pose pipeline sees (embedding, clusters,
    /// strings, and the HMMs before `hmm.hz`): every `round(fps / hz)`-th
    /// frame of a clip, its features taken at the full rate first (so
    /// velocities are the clip's own). `None`: every frame (the paper). A
    /// missing field reads as `None`, so indexes stored before the field
    /// existed decode as what they were built with.
    #[serde(default)]
    pub hz: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClusterSettings {
    pub k: usize,
    pub samples: usize,
    pub sample_size: Option<usize>,
    /// Cluster the poses on the leading `dims` coordinates of the embedding
    /// (at most all of them); `None`: on all. Laplacian coordinates come in
    /// order of smoothness over the pose graph, so the leading ones carry
    /// the coarse shape of a motion: pose clusters, strings and sets are
    /// drawn from them, while the HMMs model every coordinate. Missing in
    /// settings stored before it existed, which clustered on all.
    #[serde(default)]
    pub dims: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StringSettings {
    pub min_run: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SetSettings {
    pub max_size: usize,
    /// Each clip's set takes the clips nearer than this quantile of all
    /// clips' nearest-neighbour distances.
    pub quantile: f64,
    pub merge_jaccard: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HmmSettings {
    pub states: usize,
    pub max_iters: usize,
    /// Frames per second the HMMs see, in training and in scoring alike
    /// (every `round(fps / hz)`-th frame); `None`: every frame (the paper).
    pub hz: Option<f64>,
}

/// The second stage of a query: the members of the best-scoring sets are
/// re-ranked by DTW over a second, linear embedding (PCA) of pose features
/// chosen for comparing whole sequences: heading-free joint positions and
/// their velocities, resampled to `hz`. `None` in the paper preset, whose
/// answer is the sets in HMM order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RerankSettings {
    /// Clips taken from the best sets, in set order, to re-rank.
    pub candidates: usize,
    pub features: FeatureParams,
    /// PCA dimensions of the re-ranking sequences.
    pub dims: usize,
    /// Frames per second the sequences are resampled to.
    pub hz: f64,
    pub distance: SeqDistParams,
    /// In a collection whose clips have more than one skeleton, the
    /// re-ranking leaves the room out (`features.origin` off, the pelvis
    /// trajectory on instead); `None`: the features as set, whatever the
    /// skeletons. Missing in settings stored before it existed, which read
    /// with the default.
    pub mixed: Option<MixedRerank>,
}

/// The re-ranking features of a collection of several skeletons: the
/// canonical body's room-origin point replaced by where the pelvis was and
/// will be `trajectory` seconds around each frame (`FeatureParams::
/// trajectory`), and no bone directions (each rig's joints sit elsewhere
/// on its bones: with them the Bandai walks put 46 other clips before the
/// CMU walk in `examples/rig_probe`, docs/EVALUATION.md). A room's origin
/// is where one studio put it: among one studio's takes it carries where
/// and facing what a take of a motion starts (on the Bandai sample it is
/// worth mAP 0.010 and cross-style mAP 0.013 in the re-ranking), across
/// studios it sorts clips by studio (in `examples/rig_probe` the Bandai
/// walks rank the CMU walk behind 21 clips of other contents with it,
/// behind 8 without). One skeleton is taken for one studio: the nearest
/// proxy a collection has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixedRerank {
    /// Seconds before and after each frame; 3 as measured for `trajectory`
    /// (docs/EVALUATION.md, "Proportions, frame rates and the room").
    pub trajectory: f64,
}

impl RerankSettings {
    /// `mixed` where it can apply: only the canonical body's features have
    /// a room origin and a pelvis trajectory to trade.
    pub fn mixed_applied(&self) -> Option<&MixedRerank> {
        self.mixed
            .as_ref()
            .filter(|_| self.features.body == Body::Canonical)
    }
}

/// Whether a collection's clips share one skeleton (`Skeleton::
/// fingerprint`: joint names, tree and channels), which decides
/// `rerank.mixed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Skeletons {
    #[default]
    One,
    Several,
}

impl Skeletons {
    /// The skeletons a build with room-free re-ranking (or without) saw:
    /// what its settings are checked for again when it is loaded.
    pub fn of_room_free(room_free: bool) -> Skeletons {
        if room_free {
            Skeletons::Several
        } else {
            Skeletons::One
        }
    }
}

/// The candidate stage (`core::words`) that keeps a large collection's
/// queries and builds from touching every clip. A collection of no more
/// clips than a limit is scanned whole at that step, exactly as without it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CandidateSettings {
    /// A query scores the HMMs of the sets holding this many clips, the
    /// ones sharing most motion words with it, and the Levenshtein
    /// distance of those sets' members only.
    pub clips: usize,
    /// And the sets holding this many clips nearest to the query by a
    /// summary of the ranking sequence (the re-ranking features, or the
    /// pose embedding without re-ranking): the mean of the whole sequence
    /// and of each half. Motion words are coarse, a summary is not: near
    /// duplicates whose strings a little noise has changed are found by
    /// their summaries.
    pub nearest: usize,
    /// And this many sets whose medoids' summaries are nearest to the
    /// query's: near-duplicates crowd a list of clips, not of sets.
    pub sets: usize,
    /// A build computes each clip's exact Levenshtein distance to this many
    /// clips, picked by motion words, and forms the motion sets from the
    /// nearest of them instead of the clip-by-clip matrix.
    pub neighbours: usize,
}

impl Default for CandidateSettings {
    fn default() -> Self {
        CandidateSettings {
            clips: 200,
            nearest: 300,
            sets: 150,
            neighbours: 200,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IndexSettings {
    pub preset: Preset,
    pub features: FeatureParams,
    pub embedding: EmbeddingSettings,
    pub clusters: ClusterSettings,
    pub strings: StringSettings,
    pub sets: SetSettings,
    pub hmm: HmmSettings,
    pub rerank: Option<RerankSettings>,
    /// Missing in indexes stored before the candidate stage existed: they
    /// read with the defaults.
    pub candidates: CandidateSettings,
    pub seed: u64,
    /// Joint overrides for mapping the collection's skeletons onto the
    /// canonical body, for rigs that neither the name tables nor the
    /// structure map: `{"left_hip": "Bip01 L Thigh", ...}` (canonical joint
    /// -> the skeleton's joint name). Empty: names, else structure.
    #[serde(skip_serializing_if = "crate::core::rig::Overrides::is_empty")]
    pub rig: crate::core::rig::Overrides,
}

impl Default for EmbeddingSettings {
    fn default() -> Self {
        IndexSettings::preset(Preset::Default).embedding
    }
}
impl Default for ClusterSettings {
    fn default() -> Self {
        IndexSettings::preset(Preset::Default).clusters
    }
}
impl Default for StringSettings {
    fn default() -> Self {
        IndexSettings::preset(Preset::Default).strings
    }
}
impl Default for SetSettings {
    fn default() -> Self {
        IndexSettings::preset(Preset::Default).sets
    }
}
impl Default for HmmSettings {
    fn default() -> Self {
        IndexSettings::preset(Preset::Default).hmm
    }
}
impl Default for RerankSettings {
    fn default() -> Self {
        RerankSettings {
            candidates: 100,
            // Bone directions at a quarter weight: on the sample every
            // figure up or level (P@10 0.898 -> 0.902, mAP 0.808 -> 0.815,
            // fine mAP 0.905 -> 0.912, cross-style P@10 0.834 -> 0.846,
            // cross mAP 0.787 -> 0.795), at one extraction for both feature
            // sets (`Index::pose_columns`). Half weight gains a little more
            // on the sample but the direction of a short bone carries its
            // markers' noise: at 64x noisy copies the candidate stage kept
            // 0.9886 of the full scan's top 10 (0.9994 at a quarter). They
            // carry the rig, so a collection of several skeletons leaves
            // them out (`mixed`).
            features: FeatureParams {
                bones: true,
                bone_weight: 0.25,
                ..FeatureParams::canonical()
            },
            dims: 16,
            hz: 10.0,
            // Narrower than the baselines' 10 %: on the sample 7 % found
            // more of a query's content (P@10 0.885 -> 0.898, cross-style
            // P@10 0.819 -> 0.834) for a little of its style (fine mAP
            // 0.910 -> 0.905), and its DTW costs about a fifth less
            // (EVALUATION.md, PERFORMANCE.md).
            distance: SeqDistParams {
                band: 0.07,
                ..SeqDistParams::default()
            },
            mixed: Some(MixedRerank { trajectory: 3.0 }),
        }
    }
}
impl Default for IndexSettings {
    fn default() -> Self {
        IndexSettings::preset(Preset::Default)
    }
}

impl IndexSettings {
    /// The complete settings of a preset.
    pub fn preset(preset: Preset) -> IndexSettings {
        match preset {
            // Chosen by `motiondb eval` on the Bandai sample (README). Poses
            // are heading-free joint positions and their velocities (angles
            // made DTW and the HMMs worse). The LE graph is dense (200
            // neighbours, c = 20 x the median neighbour distance): with 10
            // neighbours, frames of one clip form weakly joined chains and
            // the eigenvectors localise on them (the top 1 % of frames held
            // 20-44 % of a coordinate's mean square), which cost
            // recognition 0.2. The rates and sizes below (8-D, poses at
            // 15 Hz, HMMs at 7.5 Hz, re-ranking 100 clips at 10 Hz) cut a
            // query's CPU from 7.5 to 3 ms at the same P@10 (docs/EVALUATION.md, "What
            // each change bought"); poses at 10 Hz with runs of one row
            // in the strings and HMMs at 5 Hz took a further 7 % off at
            // 64x, the retrieval figures within 0.002, recognition at 3
            // states 0.914 -> 0.929, the segment search's mAP 0.711 ->
            // 0.733 (docs/EVALUATION.md, "Lower rates"); 7.5 Hz poses
            // lost 0.01 of mAP. The positions are the canonical body's
            // (`features.body = canonical`), so a collection takes clips of
            // every rig that maps onto it.
            Preset::Default => IndexSettings {
                preset,
                features: FeatureParams::canonical(),
                embedding: EmbeddingSettings {
                    method: Method::Laplacian,
                    dims: 8,
                    landmarks: 2000,
                    knn: 200,
                    kernel: KernelWidth::MedianKnn(20.0),
                    nystrom_k: 8,
                    hz: Some(10.0),
                },
                clusters: ClusterSettings {
                    k: 40,
                    samples: 50,
                    sample_size: None,
                    dims: None,
                },
                strings: StringSettings { min_run: 1 },
                sets: SetSettings {
                    max_size: 16,
                    quantile: 0.9,
                    merge_jaccard: Some(0.8),
                },
                hmm: HmmSettings {
                    states: 3,
                    max_iters: 10,
                    hz: Some(5.0),
                },
                rerank: Some(RerankSettings::default()),
                candidates: CandidateSettings::default(),
                seed: 0,
                rig: crate::core::rig::Overrides::default(),
            },
            // The paper: raw angles in degrees with the wrapped distance,
            // LE to 5-D with c = 50000, CLARA k = 10 (5 in the paper, for one
            // action type), 3-state HMMs, answers ranked by HMM only. Angles
            // belong to one skeleton: a paper collection holds one rig.
            Preset::Paper => IndexSettings {
                preset,
                features: FeatureParams::paper(),
                embedding: EmbeddingSettings {
                    method: Method::Laplacian,
                    dims: 5,
                    landmarks: 2000,
                    knn: 10,
                    kernel: KernelWidth::Fixed(50_000.0),
                    nystrom_k: 8,
                    hz: None,
                },
                clusters: ClusterSettings {
                    k: 10,
                    samples: 50,
                    sample_size: None,
                    dims: None,
                },
                strings: StringSettings { min_run: 1 },
                sets: SetSettings {
                    max_size: 16,
                    quantile: 0.9,
                    merge_jaccard: Some(0.8),
                },
                hmm: HmmSettings {
                    states: 3,
                    max_iters: 30,
                    hz: None,
                },
                rerank: None,
                candidates: CandidateSettings::default(),
                seed: 0,
                rig: crate::core::rig::Overrides::default(),
            },
        }
    }

    /// Reads settings JSON: the named preset (default `default`) with the
    /// given fields overriding it, so `{"clusters": {"k": 60}}` changes only k.
    pub fn from_json(value: &serde_json::Value) -> Result<IndexSettings, SettingsError> {
        let obj = value
            .as_object()
            .ok_or_else(|| SettingsError::new("", "settings must be a JSON object"))?;
        let preset = match obj.get("preset") {
            None => Preset::Default,
            Some(p) => serde_json::from_value(p.clone()).map_err(|_| {
                SettingsError::new("preset", "preset must be \"default\" or \"paper\"")
            })?,
        };
        let mut base = serde_json::to_value(IndexSettings::preset(preset))
            .map_err(|e| SettingsError::new("", e.to_string()))?;
        merge(&mut base, value);
        let settings: IndexSettings = serde_path_to_error::deserialize(base)
            .map_err(|e| SettingsError::new(&e.path().to_string(), e.inner().to_string()))?;
        settings.check()?;
        Ok(settings)
    }

    /// Whether a collection with these settings holds clips of one
    /// skeleton: the pose or re-ranking features are skeleton-bound
    /// (`features.body = skeleton`, as in the paper preset). Otherwise it
    /// takes every clip whose skeleton maps onto the canonical body.
    pub fn single_rig(&self) -> bool {
        self.features.body == Body::Skeleton
            || self
                .rerank
                .as_ref()
                .is_some_and(|r| r.features.body == Body::Skeleton)
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// Checks every stage's parameters; the error names the field at fault.
    /// The features are those of clips of one skeleton.
    pub fn check(&self) -> Result<CheckedSettings, SettingsError> {
        self.check_for(Skeletons::One)
    }

    /// [`check`](Self::check) for clips of `skeletons`: with several, the
    /// re-ranking features of `rerank.mixed` (where the body is canonical
    /// and the settings say so).
    pub fn check_for(&self, skeletons: Skeletons) -> Result<CheckedSettings, SettingsError> {
        let features = self
            .features
            .check()
            .map_err(|e| SettingsError::new("features", e.to_string()))?
            .with_overrides(&self.rig);
        let e = &self.embedding;
        let embed = EmbedParams {
            method: e.method,
            dims: e.dims,
            landmarks: e.landmarks,
            knn: e.knn,
            kernel: e.kernel,
            nystrom_k: e.nystrom_k,
            metric: match self.features.encoding {
                AngleEncoding::Degrees => Metric::WrappedDegrees,
                AngleEncoding::SinCos => Metric::SqEuclidean,
            },
            seed: self.seed,
        }
        .check()
        .map_err(|err| SettingsError::new("embedding", err.to_string()))?;
        if self.clusters.dims == Some(0) {
            return Err(SettingsError::new(
                "clusters.dims",
                "must be at least 1 (or null for every coordinate)",
            ));
        }
        let clara = ClaraParams {
            k: self.clusters.k,
            samples: self.clusters.samples,
            sample_size: self.clusters.sample_size,
            ..ClaraParams::new(self.clusters.k)
        };
        let clara = ClaraParams {
            seed: self.seed,
            ..clara
        }
        .check()
        .map_err(|err| SettingsError::new("clusters", err.to_string()))?;
        let strings = StringParams {
            min_run: self.strings.min_run,
        }
        .check()
        .map_err(|err| SettingsError::new("strings.min_run", err.to_string()))?;
        if !(self.sets.quantile > 0.0 && self.sets.quantile <= 1.0) {
            return Err(SettingsError::new("sets.quantile", "must be in (0, 1]"));
        }
        let sets = SetParams {
            max_size: self.sets.max_size,
            threshold: Threshold::Quantile(self.sets.quantile),
            merge_jaccard: self.sets.merge_jaccard,
            ..SetParams::default()
        }
        .check()
        .map_err(|err| SettingsError::new("sets", err.to_string()))?;
        let hmm_params = HmmParams {
            states: self.hmm.states,
            max_iters: self.hmm.max_iters,
            seed: self.seed,
            ..HmmParams::default()
        };
        hmm_params
            .check()
            .map_err(|err| SettingsError::new("hmm", err.to_string()))?;
        for (field, hz) in [("embedding.hz", self.embedding.hz), ("hmm.hz", self.hmm.hz)] {
            if hz.is_some_and(|hz| !(hz.is_finite() && hz > 0.0)) {
                return Err(SettingsError::new(field, "must be a positive number"));
            }
        }
        if self.candidates.clips + self.candidates.nearest == 0 {
            return Err(SettingsError::new(
                "candidates",
                "clips and nearest cannot both be 0",
            ));
        }
        if self.candidates.neighbours < self.sets.max_size {
            return Err(SettingsError::new(
                "candidates.neighbours",
                "must be at least sets.max_size",
            ));
        }
        let mut room_free = false;
        let rerank = match &self.rerank {
            None => None,
            Some(r) => {
                if r.candidates == 0 {
                    return Err(SettingsError::new(
                        "rerank.candidates",
                        "must be at least 1",
                    ));
                }
                if !(r.hz.is_finite() && r.hz > 0.0) {
                    return Err(SettingsError::new("rerank.hz", "must be a positive number"));
                }
                if let Some(m) = &r.mixed
                    && !(m.trajectory.is_finite() && m.trajectory > 0.0)
                {
                    return Err(SettingsError::new(
                        "rerank.mixed.trajectory",
                        "must be a positive number of seconds",
                    ));
                }
                let mut features = r.features.clone();
                if let (Skeletons::Several, Some(m)) = (skeletons, r.mixed_applied()) {
                    features.origin = false;
                    features.trajectory = Some(m.trajectory);
                    features.bones = false;
                    room_free = true;
                }
                let features = features
                    .check()
                    .map_err(|err| SettingsError::new("rerank.features", err.to_string()))?
                    .with_overrides(&self.rig);
                let pca = EmbedParams {
                    method: Method::Pca,
                    dims: r.dims,
                    landmarks: 4000,
                    seed: self.seed,
                    ..EmbedParams::default()
                }
                .check()
                .map_err(|err| SettingsError::new("rerank.dims", err.to_string()))?;
                let distance = r
                    .distance
                    .check()
                    .map_err(|err| SettingsError::new("rerank.distance", err.to_string()))?;
                Some(CheckedRerank {
                    features,
                    pca,
                    distance,
                })
            }
        };
        Ok(CheckedSettings {
            settings: self.clone(),
            room_free,
            features,
            embed,
            clara,
            strings,
            sets,
            hmm_params,
            rerank,
        })
    }
}

/// A collection's settings: what its client sent with `PUT
/// /collections/{c}` (overrides of a preset), read once into the settings
/// they mean. The stored form is what the client sent, not the resolved
/// whole, so a later release's better default still reaches every field
/// the client left out (the indexer then rebuilds with it).
///
/// Reading never fails: settings stored by an older release that this one
/// no longer accepts keep their JSON and carry the error, which the indexer
/// reports as the collection's index error and the rig checks treat as
/// single-rig (the stricter rule).
#[derive(Debug, Clone)]
pub struct CollectionSettings {
    given: serde_json::Value,
    resolved: Result<IndexSettings, SettingsError>,
}

impl CollectionSettings {
    /// Settings from a client: a JSON object of preset overrides, refused
    /// (naming the field) when they do not read or do not check.
    pub fn parse(given: serde_json::Value) -> Result<CollectionSettings, SettingsError> {
        let resolved = IndexSettings::from_json(&given)?;
        Ok(CollectionSettings {
            given,
            resolved: Ok(resolved),
        })
    }

    /// What the client sent.
    pub fn given(&self) -> &serde_json::Value {
        &self.given
    }

    /// The settings the overrides mean, or why they no longer read.
    pub fn resolved(&self) -> Result<&IndexSettings, &SettingsError> {
        self.resolved.as_ref()
    }

    /// `IndexSettings::single_rig`; settings that no longer read count as
    /// single-rig.
    pub fn single_rig(&self) -> bool {
        self.resolved
            .as_ref()
            .map_or(true, IndexSettings::single_rig)
    }

    /// The joint overrides (`rig`), if any.
    pub fn rig_overrides(&self) -> Option<&crate::core::rig::Overrides> {
        self.resolved
            .as_ref()
            .ok()
            .map(|s| &s.rig)
            .filter(|o| !o.is_empty())
    }

    /// The whole settings as a client sees them: every field resolved, or
    /// what was sent when it no longer reads.
    pub fn to_json(&self) -> serde_json::Value {
        match &self.resolved {
            Ok(s) => s.to_json(),
            Err(_) => self.given.clone(),
        }
    }
}

impl Default for CollectionSettings {
    /// A new collection's: no overrides, the default preset.
    fn default() -> Self {
        CollectionSettings {
            given: serde_json::Value::Object(Default::default()),
            resolved: Ok(IndexSettings::default()),
        }
    }
}

/// Equal when the client sent the same JSON (what resolves from it follows).
impl PartialEq for CollectionSettings {
    fn eq(&self, other: &Self) -> bool {
        self.given == other.given
    }
}

impl Serialize for CollectionSettings {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.given.serialize(s)
    }
}

impl<'de> Deserialize<'de> for CollectionSettings {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let given = serde_json::Value::deserialize(d)?;
        let resolved = IndexSettings::from_json(&given);
        Ok(CollectionSettings { given, resolved })
    }
}

/// Overlays `patch` on `base`, object by object. A one-key object patched
/// with another one-key object of a different key is replaced, not merged:
/// that is an enum of serde's external tagging changing variant
/// (`{"median_knn": 20}` to `{"fixed": 5}`), and a merge would hold both.
/// (A one-field struct patched with another key is still refused, as an
/// unknown field.)
fn merge(base: &mut serde_json::Value, patch: &serde_json::Value) {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p))
            if b.len() == 1 && p.len() == 1 && b.keys().ne(p.keys()) =>
        {
            *b = p.clone();
        }
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                match b.get_mut(k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, p) => *b = p.clone(),
    }
}

/// Settings that passed every stage's check.
#[derive(Debug, Clone)]
pub struct CheckedSettings {
    pub settings: IndexSettings,
    /// `rerank.mixed` applied: checked for clips of several skeletons, the
    /// re-ranking features without the room origin.
    pub room_free: bool,
    pub features: crate::core::features::CheckedFeatureParams,
    pub embed: crate::core::embed::CheckedEmbedParams,
    pub clara: crate::core::cluster::CheckedClaraParams,
    pub strings: crate::core::strings::CheckedStringParams,
    pub sets: crate::core::sets::CheckedSetParams,
    /// Checked once here; the build sets the variance scale from the data
    /// and checks again.
    pub hmm_params: HmmParams,
    pub rerank: Option<CheckedRerank>,
}

#[derive(Debug, Clone)]
pub struct CheckedRerank {
    pub features: crate::core::features::CheckedFeatureParams,
    pub pca: crate::core::embed::CheckedEmbedParams,
    pub distance: CheckedSeqDistParams,
}

/// A setting that is not valid, with the field at fault (`clusters.k`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("settings field {field:?}: {message}")]
pub struct SettingsError {
    pub field: String,
    pub message: String,
}

impl SettingsError {
    fn new(field: &str, message: impl Into<String>) -> SettingsError {
        SettingsError {
            field: field.to_owned(),
            message: message.into(),
        }
    }
}

#[cfg(test)]
mod merge_tests {
    use super::*;

    #[test]
    fn stored_settings_read_back_equal_and_those_stored_before_the_canonical_body_differ() {
        // The indexer rebuilds a stored generation whose settings differ
        // from the collection's: equal settings must read back equal.
        for (preset, json) in [
            (Preset::Default, serde_json::json!({})),
            (Preset::Paper, serde_json::json!({"preset": "paper"})),
        ] {
            let s = IndexSettings::preset(preset);
            let bytes = serde_json::to_vec(&s).unwrap();
            assert_eq!(serde_json::from_slice::<IndexSettings>(&bytes).unwrap(), s);
            assert_eq!(IndexSettings::from_json(&json).unwrap(), s);
        }
        assert!(!IndexSettings::preset(Preset::Default).single_rig());
        assert!(IndexSettings::preset(Preset::Paper).single_rig());
        // A generation stored before `body` and `origin` existed reads as
        // the skeleton body: single-rig, and not today's default.
        let mut old = serde_json::to_value(IndexSettings::preset(Preset::Default)).unwrap();
        for path in ["/features", "/rerank/features"] {
            let f = old.pointer_mut(path).unwrap().as_object_mut().unwrap();
            f.remove("body");
            f.remove("origin");
        }
        let old: IndexSettings = serde_json::from_value(old).unwrap();
        assert!(old.single_rig());
        assert_ne!(old, IndexSettings::preset(Preset::Default));
    }

    #[test]
    fn collection_settings_store_what_was_sent_and_read_what_it_means() {
        let s = CollectionSettings::parse(serde_json::json!({"clusters": {"k": 60}})).unwrap();
        assert_eq!(s.resolved().unwrap().clusters.k, 60);
        let stored = serde_json::to_string(&s).unwrap();
        assert_eq!(stored, r#"{"clusters":{"k":60}}"#);
        let back: CollectionSettings = serde_json::from_str(&stored).unwrap();
        assert_eq!(back, s);
        assert_eq!(back.resolved().unwrap(), s.resolved().unwrap());
        assert!(!back.single_rig() && back.rig_overrides().is_none());
        assert!(CollectionSettings::parse(serde_json::json!({"clusters": {"k": 0}})).is_err());
        // Stored settings this release no longer accepts still read, keep
        // their JSON and count as single-rig.
        let old: CollectionSettings = serde_json::from_str(r#"{"gone": 1}"#).unwrap();
        assert!(old.resolved().is_err() && old.single_rig());
        assert_eq!(old.to_json(), serde_json::json!({"gone": 1}));
        assert_eq!(serde_json::to_string(&old).unwrap(), r#"{"gone":1}"#);
        let new = CollectionSettings::default();
        assert_eq!(new.resolved().unwrap(), &IndexSettings::default());
        assert_eq!(serde_json::to_string(&new).unwrap(), "{}");
    }

    #[test]
    fn an_override_may_change_the_kernel_to_the_other_variant() {
        let s =
            IndexSettings::from_json(&serde_json::json!({"embedding": {"kernel": {"fixed": 5.0}}}))
                .unwrap();
        assert_eq!(s.embedding.kernel, KernelWidth::Fixed(5.0));
        let s = IndexSettings::from_json(
            &serde_json::json!({"preset": "paper", "embedding": {"kernel": {"median_knn": 3.0}}}),
        )
        .unwrap();
        assert_eq!(s.embedding.kernel, KernelWidth::MedianKnn(3.0));
        // Another field of a one-field struct is still an unknown field.
        assert!(
            IndexSettings::from_json(&serde_json::json!({"strings": {"min_runs": 2}})).is_err()
        );
        // Fields of larger objects still merge.
        let s = IndexSettings::from_json(&serde_json::json!({"clusters": {"k": 60}})).unwrap();
        assert_eq!((s.clusters.k, s.clusters.samples), (60, 50));
    }

    #[test]
    fn several_skeletons_re_rank_without_the_room_origin_where_the_settings_say_so() {
        let default = IndexSettings::default();
        let one = default.check().unwrap();
        let several = default.check_for(Skeletons::Several).unwrap();
        assert!(!one.room_free && several.room_free);
        let (a, b) = (
            one.rerank.as_ref().unwrap().features.params(),
            several.rerank.as_ref().unwrap().features.params(),
        );
        assert!(a.origin && a.trajectory.is_none() && a.bones);
        assert!(!b.origin && b.trajectory == Some(3.0) && !b.bones);
        // Only the re-ranking changes, and the settings stay as given.
        assert_eq!(one.features, several.features);
        assert_eq!(several.settings, default);
        // Off: the same features whatever the skeletons.
        let off =
            IndexSettings::from_json(&serde_json::json!({"rerank": {"mixed": null}})).unwrap();
        let c = off.check_for(Skeletons::Several).unwrap();
        assert!(!c.room_free);
        assert!(c.rerank.unwrap().features.params().origin);
        // The paper preset has no re-ranking; a bad lag names its field.
        let paper = IndexSettings::preset(Preset::Paper);
        assert!(!paper.check_for(Skeletons::Several).unwrap().room_free);
        let err = IndexSettings::from_json(
            &serde_json::json!({"rerank": {"mixed": {"trajectory": 0.0}}}),
        )
        .unwrap_err();
        assert_eq!(err.field, "rerank.mixed.trajectory");
        // Settings stored before the field read with the default.
        let mut old = default.to_json();
        old["rerank"].as_object_mut().unwrap().remove("mixed");
        let old: IndexSettings = serde_json::from_value(old).unwrap();
        assert_eq!(old, default);
    }
}
