//! Segment search: `POST .../search/segments` with a query clip and
//! `GET .../clips/{id}/segments/similar?start&end` with a range of a
//! stored one. The index answers in rows of its ranking sequences
//! (`Index::segments`); this module turns rows into frames and seconds of
//! each stored clip and leaves out clips deleted since the build.

use axum::Json;
use axum::extract::{Request, State};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::AppState;
use super::error::{AppError, AppResult};
use super::extract::{ClipId, ClipPath, CollectionName, Query};
use super::indexer::Served;
use super::search::{read_query, served};
use crate::core::bvh::Clip;
use crate::store::CollectionRecord;

pub const MAX_SEGMENTS: usize = 100;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentParams {
    limit: Option<usize>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeParams {
    start: Option<usize>,
    end: Option<usize>,
    limit: Option<usize>,
    /// Leave out hits overlapping the query's own range by more than half
    /// (by default the range itself is the first hit, at distance 0).
    exclude_self: Option<bool>,
}

fn checked_limit(limit: Option<usize>) -> AppResult<usize> {
    let limit = limit.unwrap_or(10);
    if limit == 0 || limit > MAX_SEGMENTS {
        return Err(AppError::invalid_parameter(
            "limit",
            format!("limit must be between 1 and {MAX_SEGMENTS}"),
        ));
    }
    Ok(limit)
}

#[derive(Serialize)]
struct SegmentsAnswer<'a> {
    generation: u64,
    query: QueryView<'a>,
    segments: Vec<SegmentView<'a>>,
}

#[derive(Serialize)]
struct QueryView<'a> {
    frames: usize,
    string: &'a [u32],
    /// The motion set whose HMM best explains the query, and its score.
    set: usize,
    set_score: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    id: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    start: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    end: Option<usize>,
}

#[derive(Serialize)]
struct SegmentView<'a> {
    id: String,
    name: &'a str,
    start: u64,
    end: u64,
    start_s: f64,
    end_s: f64,
    score: f64,
    distance: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    dtw: Option<f64>,
}

/// What a segment search aligns.
enum QueryOf {
    /// An uploaded clip.
    Clip(Clip),
    /// A range of a clip the served index holds: read from its rows.
    Indexed {
        clip: usize,
        range: (usize, usize),
        frame_time: f64,
        exclude_self: bool,
    },
    /// A range of a clip stored after the served index was built.
    Range { clip: Clip, range: (usize, usize) },
}

/// Where a range query comes from.
struct Source {
    id: ClipId,
    start: usize,
    end: usize,
}

async fn answer(
    state: &AppState,
    rec: &CollectionRecord,
    served: std::sync::Arc<Served>,
    query: QueryOf,
    source: Option<Source>,
    limit: usize,
) -> AppResult<Response> {
    let s = served.clone();
    // Clips deleted since the full build are dropped below: ask for a few
    // more. Segment search reads the full generation only (clips added
    // incrementally are not in its rows yet).
    let unchanged = rec.revision == served.base_revision;
    let asked = if unchanged { limit } else { limit * 2 };
    // A range query that leaves its own range out: no hit may end up
    // overlapping it by more than half when its ends move to splices.
    let excluded = match &query {
        QueryOf::Indexed {
            clip,
            range,
            exclude_self: true,
            ..
        } => Some((*clip, *range)),
        _ => None,
    };
    let result = state
        .queries
        .run_query(move || match query {
            QueryOf::Clip(clip) => s.index.segments(&clip, None, asked),
            QueryOf::Indexed {
                clip,
                range,
                frame_time,
                exclude_self,
            } => s
                .index
                .segments_of(clip, range, frame_time, exclude_self, asked),
            // A clip stored after the build: its frames are not in the
            // index, so its own range is never a hit.
            QueryOf::Range { clip, range } => {
                s.index.segments(&clip.range(range.0, range.1), None, asked)
            }
        })
        .await?;
    // Frames and frame time from the stored clip: the index keeps rows.
    let mut metas = Vec::with_capacity(result.hits.len());
    for h in &result.hits {
        metas.push(state.store.clip_meta(rec, served.clip_ids[h.clip])?);
    }
    let ranges = served.index.hit_ranges(&result.hits, excluded, |k| {
        metas[k].as_ref().map(|m| {
            (
                m.frame_time,
                usize::try_from(m.frames).unwrap_or(usize::MAX),
            )
        })
    });
    let mut segments = Vec::with_capacity(limit);
    for ((h, meta), range) in result.hits.iter().zip(&metas).zip(ranges) {
        if segments.len() == limit {
            break;
        }
        let id = served.clip_ids[h.clip];
        let (Some(meta), Some((start, end))) = (meta, range) else {
            continue;
        };
        let (start, end) = (
            u64::try_from(start).unwrap_or(meta.frames),
            u64::try_from(end).unwrap_or(meta.frames),
        );
        segments.push(SegmentView {
            id: id.to_string(),
            name: &served.names[h.clip],
            start,
            end,
            start_s: start as f64 * meta.frame_time,
            end_s: end as f64 * meta.frame_time,
            score: h.score,
            distance: h.distance,
            dtw: h.dtw.filter(|d| d.is_finite()),
        });
    }
    Ok(Json(SegmentsAnswer {
        generation: served.generation,
        query: QueryView {
            frames: result.frames,
            string: &result.string,
            set: result.set,
            set_score: result.set_score,
            id: source.as_ref().map(|s| s.id.to_string()),
            start: source.as_ref().map(|s| s.start),
            end: source.as_ref().map(|s| s.end),
        },
        segments,
    })
    .into_response())
}

pub async fn search_segments(
    State(state): State<AppState>,
    name: CollectionName,
    Query(q): Query<SegmentParams>,
    req: Request,
) -> AppResult<Response> {
    let limit = checked_limit(q.limit)?;
    let rec = state.collection(&name)?;
    let (clip, served) = read_query(&state, &rec, &name, req, "a segment search").await?;
    answer(&state, &rec, served, QueryOf::Clip(clip), None, limit).await
}

pub async fn similar_segments(
    State(state): State<AppState>,
    path: ClipPath,
    Query(q): Query<RangeParams>,
) -> AppResult<Response> {
    let limit = checked_limit(q.limit)?;
    let rec = state.collection(&path.collection)?;
    let meta = state
        .store
        .clip_meta(&rec, path.id)?
        .ok_or_else(|| super::routes::clip_not_found(&path))?;
    let frames = usize::try_from(meta.frames).unwrap_or(usize::MAX);
    let start = q.start.unwrap_or(0);
    let end = q.end.unwrap_or(frames);
    if end > frames {
        return Err(AppError::invalid_parameter(
            "end",
            format!("end must be at most the clip's {frames} frames, got {end}"),
        ));
    }
    if start >= end {
        return Err(AppError::invalid_parameter(
            "start",
            format!("start must be below end ({end}), got {start}"),
        ));
    }
    let served = served(&state, &path.collection)?;
    let exclude_self = q.exclude_self.unwrap_or(false);
    let in_base = served.clip_ids[..served.index.clips()]
        .iter()
        .position(|&c| c == path.id);
    let query = match in_base {
        Some(clip) => QueryOf::Indexed {
            clip,
            range: (start, end),
            frame_time: meta.frame_time,
            exclude_self,
        },
        None => {
            let stored = state
                .store
                .clip(&rec, path.id)?
                .ok_or_else(|| super::routes::clip_not_found(&path))?;
            QueryOf::Range {
                clip: stored.clip,
                range: (start, end),
            }
        }
    };
    let source = Source {
        id: path.id,
        start,
        end,
    };
    answer(&state, &rec, served, query, Some(source), limit).await
}
