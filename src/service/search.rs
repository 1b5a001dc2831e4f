//! Index status, rebuilds, similarity search and the pose-space sample.

use axum::Json;
use axum::extract::{Request, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::AppState;
use super::error::{AppError, AppResult};
use super::extract::{ClipId, ClipPath, CollectionName, Query};
use super::indexer::{self, Served, State as IndexState};
use super::upload;
use crate::core::bvh::Clip;
use crate::core::index::Depth;
use crate::store::CollectionRecord;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchParams {
    limit: Option<usize>,
    offset: Option<usize>,
    members: Option<usize>,
    min_score: Option<f64>,
    path: Option<bool>,
}

struct Checked {
    limit: usize,
    offset: usize,
    members: usize,
    min_score: Option<f64>,
    /// Answer the query's embedded frames too (`query.path`), for drawing
    /// its path through the pose space.
    path: bool,
}

pub const MAX_SETS: usize = 100;
pub const MAX_MEMBERS: usize = 100;

impl SearchParams {
    fn check(&self) -> AppResult<Checked> {
        let limit = self.limit.unwrap_or(10);
        if limit == 0 || limit > MAX_SETS {
            return Err(AppError::invalid_parameter(
                "limit",
                format!("limit must be between 1 and {MAX_SETS}"),
            ));
        }
        let members = self.members.unwrap_or(10);
        if members == 0 || members > MAX_MEMBERS {
            return Err(AppError::invalid_parameter(
                "members",
                format!("members must be between 1 and {MAX_MEMBERS}"),
            ));
        }
        if self.min_score.is_some_and(|m| !m.is_finite()) {
            return Err(AppError::invalid_parameter(
                "min_score",
                "min_score must be a finite number",
            ));
        }
        Ok(Checked {
            limit,
            offset: self.offset.unwrap_or(0),
            members,
            min_score: self.min_score,
            path: self.path.unwrap_or(false),
        })
    }
}

/// The served index, or 409 with the collection's state.
pub(super) fn served(state: &AppState, name: &CollectionName) -> AppResult<std::sync::Arc<Served>> {
    state.indexer.current(name).ok_or_else(|| {
        let state_name = state.indexer.status(name).state.as_str();
        AppError::new(
            StatusCode::CONFLICT,
            "index_not_ready",
            format!(
                "collection {:?} has no ready index (state {state_name})",
                name.as_str()
            ),
        )
    })
}

/// The query clip of a request body (`what` names the request in errors),
/// parsed and mapped with the collection's joint overrides, checked against
/// the collection's rigs, and the served index it is asked of.
pub(super) async fn read_query(
    state: &AppState,
    rec: &CollectionRecord,
    name: &CollectionName,
    req: Request,
    what: &str,
) -> AppResult<(Clip, std::sync::Arc<Served>)> {
    let parsed = upload::read_one_clip(
        req,
        what,
        state.config.max_body_bytes,
        state.parse_limits.clone(),
        rec.settings.rig_overrides().cloned(),
    )
    .await?;
    check_query_rig(rec, &parsed.clip, parsed.unmapped.as_deref())?;
    let served = served(state, name)?;
    check_served_rig(rec, &parsed.clip, &served)?;
    Ok((parsed.clip, served))
}

/// Whether a query clip compares with the collection: skeleton-bound
/// settings compare the collection's skeleton only, the canonical body any
/// skeleton that maps onto it (`unmapped`: why it does not).
fn check_query_rig(rec: &CollectionRecord, clip: &Clip, unmapped: Option<&str>) -> AppResult<()> {
    if rec.settings.single_rig() {
        return check_skeleton(rec, clip);
    }
    match unmapped {
        Some(message) => Err(AppError::unmapped(message)),
        None => Ok(()),
    }
}

/// Whether the served generation compares with a query of another rig: one
/// built before the settings became canonical takes its skeleton only.
fn check_served_rig(rec: &CollectionRecord, clip: &Clip, served: &Served) -> AppResult<()> {
    if !rec.settings.single_rig() && served.index.single_rig() {
        return check_skeleton(rec, clip);
    }
    Ok(())
}

/// A query from another skeleton than the collection's, when only that one
/// compares (skeleton-bound features): 422 naming the first differing joint.
fn check_skeleton(rec: &CollectionRecord, clip: &Clip) -> AppResult<()> {
    let Some(s) = &rec.skeleton else {
        return Ok(());
    };
    if s.fingerprint == clip.skeleton.fingerprint() {
        return Ok(());
    }
    let theirs = s.to_skeleton()?;
    let diff = theirs.first_difference(&clip.skeleton);
    let (joint, reason) = diff.map_or_else(
        || (String::new(), "skeleton fingerprints differ".to_owned()),
        |d| (d.joint, d.reason),
    );
    Err(AppError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "skeleton_mismatch",
        format!(
            "the query's skeleton differs from the collection's at joint {joint}: {reason} ({})",
            super::error::SINGLE_RIG
        ),
    )
    .with_joint(joint))
}

/// The search answer (see `openapi.yaml`, `SearchAnswer`). Typed and
/// borrowed rather than built as a `serde_json::Value`: an answer has a few
/// hundred fields, and a tree of maps for each was a visible share of a
/// search's CPU.
#[derive(Serialize)]
struct SearchAnswer<'a> {
    generation: u64,
    query: QueryView<'a>,
    sets: Vec<SetView<'a>>,
    clips: Vec<HitView<'a>>,
}

#[derive(Serialize)]
struct QueryView<'a> {
    frames: usize,
    string: &'a [u32],
    embedding_dims: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    path: Option<Vec<&'a [f64]>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    path_stride: Option<usize>,
}

#[derive(Serialize)]
struct SetView<'a> {
    set: usize,
    rank: usize,
    score: f64,
    size: usize,
    members: Vec<MemberView<'a>>,
}

#[derive(Serialize)]
struct MemberView<'a> {
    id: String,
    name: &'a str,
    distance: f64,
}

/// One clip of an answer's flat ranking (`openapi.yaml`, `SearchAnswer`'s
/// `clips`): a hit, not the clip resource (`routes::ClipView`).
#[derive(Serialize)]
struct HitView<'a> {
    id: String,
    name: &'a str,
    set: usize,
    distance: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    dtw: Option<f64>,
}

/// Runs the query on the query pool and shapes the answer.
async fn answer(
    state: &AppState,
    rec: &CollectionRecord,
    served: std::sync::Arc<Served>,
    clip: Clip,
    exclude: Option<ClipId>,
    p: Checked,
) -> AppResult<Response> {
    // The answer shows `offset + limit` sets and `limit * members` clips,
    // less those deleted since the build: at most one per change since.
    let changed =
        usize::try_from(rec.revision.saturating_sub(served.revision)).unwrap_or(usize::MAX);
    let depth = Depth::Top {
        sets: p.offset.saturating_add(p.limit).saturating_add(changed),
        clips: p.limit.saturating_mul(p.members).saturating_add(changed),
    };
    let s = served.clone();
    let result = state
        .queries
        .run_query(move || {
            let skip = exclude.and_then(|id| s.clip_ids.iter().position(|&c| c == id));
            s.query(&clip, skip, depth)
        })
        .await?;
    // Clips deleted since the build are left out of the answer. Every
    // change bumps the revision, so an unchanged collection needs no lookups.
    let unchanged = rec.revision == served.revision;
    let alive = |i: usize| {
        unchanged
            || state
                .store
                .clip_exists(rec, served.clip_ids[i])
                .unwrap_or(false)
    };
    let member = |c: usize, distance: f64| MemberView {
        id: served.clip_ids[c].to_string(),
        name: &served.names[c],
        distance,
    };
    let sets = result
        .sets
        .iter()
        .filter(|h| p.min_score.is_none_or(|m| h.score >= m))
        .skip(p.offset)
        .take(p.limit)
        .enumerate()
        .map(|(rank, hit)| SetView {
            set: hit.set,
            rank: p.offset + rank + 1,
            score: hit.score,
            size: hit.members.len(),
            members: hit
                .members
                .iter()
                .filter(|(c, _)| alive(*c))
                .take(p.members)
                .map(|&(c, d)| member(c, d))
                .collect(),
        })
        .collect();
    let clips = result
        .clips
        .iter()
        .filter(|h| alive(h.clip))
        .take(p.limit * p.members)
        .map(|h| HitView {
            id: served.clip_ids[h.clip].to_string(),
            name: &served.names[h.clip],
            set: h.set,
            distance: h.distance,
            dtw: h.dtw.filter(|d| d.is_finite()),
        })
        .collect();
    let query = QueryView {
        frames: result.frames,
        string: &result.string,
        embedding_dims: served.index.dims(),
        path: p.path.then(|| result.coords.iter().collect()),
        path_stride: p.path.then_some(result.stride),
    };
    Ok(Json(SearchAnswer {
        generation: served.generation,
        query,
        sets,
        clips,
    })
    .into_response())
}

pub async fn search(
    State(state): State<AppState>,
    name: CollectionName,
    Query(q): Query<SearchParams>,
    req: Request,
) -> AppResult<Response> {
    let p = q.check()?;
    let rec = state.collection(&name)?;
    let (clip, served) = read_query(&state, &rec, &name, req, "a search").await?;
    answer(&state, &rec, served, clip, None, p).await
}

pub async fn similar(
    State(state): State<AppState>,
    path: ClipPath,
    Query(q): Query<SearchParams>,
) -> AppResult<Response> {
    let p = q.check()?;
    let rec = state.collection(&path.collection)?;
    let stored = state
        .store
        .clip(&rec, path.id)?
        .ok_or_else(|| super::routes::clip_not_found(&path))?;
    let served = served(&state, &path.collection)?;
    answer(&state, &rec, served, stored.clip, Some(path.id), p).await
}

pub async fn index_status(
    State(state): State<AppState>,
    name: CollectionName,
) -> AppResult<Json<serde_json::Value>> {
    let rec = state.collection(&name)?;
    let status = state.indexer.status(&name);
    let served = state.indexer.current(&name);
    let stale = served
        .as_ref()
        .map_or(rec.clips > 0, |s| s.revision != rec.revision);
    let stats = served.as_ref().map(|s| s.index.stats().clone());
    // Since the last full build: what came and went, and when the next is
    // due (`indexer::full_build_due`).
    let since_full = served.as_ref().map(|s| {
        serde_json::json!({
            "generation": s.base_generation,
            "built_at": s.base_built_at,
            "clips": s.index.clips(),
            "added": s.delta.added(),
            "removed": s.delta.removed(),
            "steps": s.delta.steps(),
        })
    });
    let next_full = served.as_ref().map(|s| {
        let until = indexer::changes_until_full(s.index.clips(), s.changes());
        serde_json::json!({
            "running": status.full_building,
            "due": state.indexer.full_pending(&name)
                || indexer::full_build_due(s.index.clips(), s.changes(), s.delta.steps()),
            "after_changes": until,
            "after_steps": indexer::REBUILD_STEPS.saturating_sub(s.delta.steps()),
        })
    });
    Ok(Json(serde_json::json!({
        "state": status.state,
        "generation": served.as_ref().map(|s| s.generation),
        "kind": served.as_ref().map(|s| s.kind()),
        "stale": stale,
        "stage": status.stage.filter(|_| status.state == IndexState::Building),
        "progress": if status.state == IndexState::Building { Some(status.progress) } else { None },
        "clips": served.as_ref().map(|s| s.clips()),
        "frames": stats.as_ref().map(|s| s.frames),
        "landmarks": stats.as_ref().map(|s| s.landmarks),
        "clusters": stats.as_ref().map(|s| s.clusters),
        "sets": served.as_ref().map(|s| s.sets()),
        "built_at": served.as_ref().map(|s| s.built_at.clone()),
        "build_seconds": served.as_ref().map(|s| s.build_seconds),
        "peak_bytes": served.as_ref().and_then(|s| s.peak_bytes),
        "room_free": served.as_ref().map(|s| s.index.room_free()),
        "last_error": status.last_error,
        "builds": status.builds,
        "incremental_steps": status.incremental_steps,
        "since_full_build": since_full,
        "next_full_build": next_full,
    })))
}

pub async fn rebuild(
    State(state): State<AppState>,
    name: CollectionName,
) -> AppResult<(StatusCode, Json<serde_json::Value>)> {
    state.collection(&name)?;
    state.indexer.request_full(&name);
    Ok((
        StatusCode::ACCEPTED,
        Json(serde_json::json!({"state": state.indexer.status(&name).state})),
    ))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmbeddingParams {
    sample: Option<usize>,
}

pub const MAX_SAMPLE: usize = 20_000;

pub async fn embedding(
    State(state): State<AppState>,
    name: CollectionName,
    Query(q): Query<EmbeddingParams>,
) -> AppResult<Json<serde_json::Value>> {
    let sample = q.sample.unwrap_or(2000);
    if sample == 0 || sample > MAX_SAMPLE {
        return Err(AppError::invalid_parameter(
            "sample",
            format!("sample must be between 1 and {MAX_SAMPLE}"),
        ));
    }
    state.collection(&name)?;
    let served = served(&state, &name)?;
    let ix = &served.index;
    let rows = ix.embedding().landmark_indices();
    // An even stride over the landmarks keeps every part of the space.
    let step = rows.len().div_ceil(sample).max(1);
    let points: Vec<serde_json::Value> = rows
        .iter()
        .step_by(step)
        .map(|&r| {
            let c = ix.frame_coords(r);
            let clip = ix.clip_of_row(r);
            serde_json::json!({"x": c.first(), "y": c.get(1), "coords": c, "cluster": ix.frame_cluster(r), "clip": served.clip_ids[clip].to_string()})
        })
        .collect();
    Ok(Json(
        serde_json::json!({"generation": served.generation, "dims": ix.dims(), "points": points}),
    ))
}
