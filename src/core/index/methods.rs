//! The pipeline as methods of the evaluation harness: retrieval by a built
//! index (`default`, `paper`, `pca`, `mds`) and recognition by one HMM per
//! label (the paper's figures 3 and 7) over an embedding of the training
//! clips.

use rayon::prelude::*;

use super::settings::{IndexSettings, Preset};
use super::{Index, build};
use crate::core::bvh::Clip;
use crate::core::embed;
use crate::core::eval::{
    Classifier, MethodError, Ranking, RetrievalIndex, Retriever, TrainedClassifier,
};
use crate::core::hmm::{self, GaussianHmm, HmmParams};
use crate::core::matrix::Rows;

/// Retrieval with the pipeline under the given settings.
pub struct PipelineRetriever {
    name: String,
    settings: IndexSettings,
}

impl PipelineRetriever {
    pub fn new(name: impl Into<String>, settings: IndexSettings) -> Self {
        PipelineRetriever {
            name: name.into(),
            settings,
        }
    }

    /// The methods the evaluation reports: the default settings, the
    /// paper's, and the default with PCA or MDS in place of LE.
    /// `default` is `default_settings` (normally the default preset; the
    /// evaluation command can override fields to measure a change).
    pub fn standard(default_settings: &IndexSettings) -> Vec<PipelineRetriever> {
        let default = default_settings.clone();
        let with = |m: embed::Method| {
            let mut s = default.clone();
            s.embedding.method = m;
            s
        };
        vec![
            PipelineRetriever::new("default", default.clone()),
            PipelineRetriever::new("paper", IndexSettings::preset(Preset::Paper)),
            PipelineRetriever::new("pca", with(embed::Method::Pca)),
            PipelineRetriever::new("mds", with(embed::Method::Mds)),
        ]
    }
}

struct Built(Index);

impl Retriever for PipelineRetriever {
    fn name(&self) -> &str {
        &self.name
    }

    fn build(&self, database: &[&Clip], seed: u64) -> Result<Box<dyn RetrievalIndex>, MethodError> {
        let settings = IndexSettings {
            seed,
            ..self.settings.clone()
        }
        .check()?;
        Ok(Box::new(Built(build(database, &settings, &|_, _| {})?)))
    }
}

impl RetrievalIndex for Built {
    fn query(&self, query: &Clip) -> Result<Ranking, MethodError> {
        let answer = self.0.query(query, None)?;
        Ok(Ranking::Order(
            answer.clips.iter().map(|c| c.clip).collect(),
        ))
    }
}

/// Recognition: the embedding is fitted on the training clips, one
/// Gaussian HMM of `states` states is trained per label on its clips'
/// embedded frames, and a clip gets the label whose HMM scores it highest.
pub struct HmmClassifier {
    family: String,
    variant: String,
    settings: IndexSettings,
    states: usize,
}

impl HmmClassifier {
    /// States 1 to 6 for the family's embedding method (`le`, `pca`, `mds`).
    pub fn family(
        family: &str,
        base: &IndexSettings,
        method: embed::Method,
    ) -> Vec<Box<dyn Classifier>> {
        (1..=6)
            .map(|states| {
                let mut settings = base.clone();
                settings.embedding.method = method;
                Box::new(HmmClassifier {
                    family: family.to_owned(),
                    variant: states.to_string(),
                    settings,
                    states,
                }) as Box<dyn Classifier>
            })
            .collect()
    }
}

struct TrainedHmms {
    labels: Vec<String>,
    models: Vec<GaussianHmm>,
    settings: IndexSettings,
    features: crate::core::features::CheckedFeatureParams,
    embedding: embed::Embedding,
}

impl Classifier for HmmClassifier {
    fn family(&self) -> &str {
        &self.family
    }
    fn variant(&self) -> &str {
        &self.variant
    }

    fn train(
        &self,
        by_label: &[(String, Vec<&Clip>)],
        seed: u64,
    ) -> Result<Box<dyn TrainedClassifier>, MethodError> {
        let checked = IndexSettings {
            seed,
            ..self.settings.clone()
        }
        .check()?;
        let clips: Vec<&Clip> = by_label
            .iter()
            .flat_map(|(_, c)| c.iter().copied())
            .collect();
        let first = clips.first().ok_or("no training clips")?;
        let layout = checked.features.layout(&first.skeleton)?;
        // The served pipeline's rates: poses at `embedding.hz`, HMMs at `hmm.hz`.
        let per_clip: Vec<Rows> = clips
            .par_iter()
            .map(|c| super::pose_rows(&checked.settings, &checked.features, &layout, c))
            .collect::<Result<_, _>>()?;
        let mut all = Vec::new();
        for f in &per_clip {
            all.extend_from_slice(f.as_slice());
        }
        let features = Rows::new(all, layout.n_dims())?;
        let fitted = embed::fit(&features, &checked.embed)?;
        let mut start = 0;
        let mut embedded = Vec::with_capacity(per_clip.len());
        for (f, c) in per_clip.iter().zip(&clips) {
            let stride = super::hmm_stride(
                &checked.settings,
                c.frame_time,
                super::pose_stride(&checked.settings, c.frame_time),
            );
            embedded.push(super::every_nth_owned(
                fitted.coords.slice_rows(start, start + f.rows()),
                stride,
            ));
            start += f.rows();
        }
        let params = HmmParams {
            states: self.states,
            seed,
            ..checked.hmm_params.clone()
        }
        .check()?;
        let mut offset = 0;
        let mut groups = Vec::with_capacity(by_label.len());
        for (_, members) in by_label {
            groups.push(offset..offset + members.len());
            offset += members.len();
        }
        let models: Vec<GaussianHmm> = groups
            .par_iter()
            .map(|g| {
                let seqs: Vec<&Rows> = embedded[g.clone()].iter().collect();
                hmm::train(&seqs, &params).map(|(m, _)| m)
            })
            .collect::<Result<_, _>>()?;
        Ok(Box::new(TrainedHmms {
            labels: by_label.iter().map(|(l, _)| l.clone()).collect(),
            models,
            settings: checked.settings,
            features: checked.features,
            embedding: fitted.embedding,
        }))
    }
}

impl TrainedClassifier for TrainedHmms {
    fn classify(&self, query: &Clip) -> Result<String, MethodError> {
        let layout = self.features.layout(&query.skeleton)?;
        let coords = self.embedding.embed(&super::pose_rows(
            &self.settings,
            &self.features,
            &layout,
            query,
        )?)?;
        let ft = query.frame_time;
        let coords = super::every_nth_owned(
            coords,
            super::hmm_stride(&self.settings, ft, super::pose_stride(&self.settings, ft)),
        );
        let mut best: Option<(f64, usize)> = None;
        for (i, m) in self.models.iter().enumerate() {
            let s = m.score(&coords)?;
            if best.is_none_or(|(b, _)| s > b) {
                best = Some((s, i));
            }
        }
        let (_, i) = best.ok_or("no models")?;
        Ok(self.labels[i].clone())
    }
}
