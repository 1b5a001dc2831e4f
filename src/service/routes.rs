//! HTTP handlers. Each one extracts, calls one store or state function, and
//! maps the result to a response; nothing here knows sled or the pipeline.

use std::collections::BTreeMap;

use axum::Json;
use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::AppState;
use super::body::WholeBody;
use super::error::{AppError, AppResult};
use super::extract::{ClipPath, CollectionName, Query};
use super::upload::{self, UploadKind};
use crate::core::bvh::Skeleton;
use crate::core::index::CollectionSettings;
use crate::core::rig::{self, RigMapping};
use crate::domain::Digest;
use crate::store::{ClipMeta, CollectionRecord, Inserted};

// ---- response types -------------------------------------------------

#[derive(Serialize)]
pub struct ClipView {
    pub id: String,
    pub name: String,
    pub frames: u64,
    pub frame_time: f64,
    pub joints: u64,
    pub duration_s: f64,
    pub sha256: Digest,
    pub created_at: String,
    pub bytes: u64,
}

impl From<&ClipMeta> for ClipView {
    fn from(m: &ClipMeta) -> Self {
        ClipView {
            id: m.id.to_string(),
            name: m.name.clone(),
            frames: m.frames,
            frame_time: m.frame_time,
            joints: m.joints,
            duration_s: m.duration_s,
            sha256: m.sha256,
            created_at: m.created_at.clone(),
            bytes: m.bytes,
        }
    }
}

/// `GET .../clips/{id}`: the clip and its rig.
#[derive(Serialize)]
pub struct ClipDetails {
    #[serde(flatten)]
    pub clip: ClipView,
    /// `None` when the skeleton does not map (a paper-preset collection
    /// may hold such clips); `rig_error` then says why.
    pub rig: Option<RigView>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rig_error: Option<String>,
}

/// How a clip's skeleton maps onto the canonical body (`core::rig`).
#[derive(Serialize)]
pub struct RigView {
    pub family: &'static str,
    pub method: &'static str,
    pub up_axis: &'static str,
    pub sides: &'static str,
    /// Joints of the clip's own skeleton.
    pub joints: usize,
    /// Canonical joint -> the skeleton joint it is; the optional canonical
    /// joints a skeleton lacks are left out.
    pub mapped: BTreeMap<&'static str, String>,
}

impl RigView {
    pub fn new(mapping: &RigMapping, skeleton: &Skeleton) -> RigView {
        RigView {
            family: mapping.family.as_str(),
            method: mapping.method.as_str(),
            up_axis: mapping.up_axis.as_str(),
            sides: mapping.sides.as_str(),
            joints: skeleton.joints.len(),
            mapped: mapping
                .joint_names(skeleton)
                .into_iter()
                .filter_map(|(c, name)| Some((c.as_str(), name?.to_owned())))
                .collect(),
        }
    }
}

/// An upload's answer for one clip: the clip and whether it was new.
#[derive(Serialize)]
pub struct UploadedClip {
    #[serde(flatten)]
    pub clip: ClipView,
    /// `created`, or `existing` when the same bytes were already stored.
    pub status: &'static str,
}

#[derive(Serialize)]
pub struct SkeletonView {
    pub joints: usize,
    pub names: Vec<String>,
    pub fingerprint: String,
}

#[derive(Serialize)]
pub struct CollectionView {
    pub name: CollectionName,
    pub created_at: String,
    pub clips: u64,
    pub frames: u64,
    pub skeleton: Option<SkeletonView>,
    pub settings: serde_json::Value,
}

impl From<&CollectionRecord> for CollectionView {
    fn from(r: &CollectionRecord) -> Self {
        CollectionView {
            name: r.name.clone(),
            created_at: r.created_at.clone(),
            clips: r.clips,
            frames: r.frames,
            skeleton: r.skeleton.as_ref().map(|s| SkeletonView {
                joints: s.joints.len(),
                names: s.joints.iter().map(|j| j.name.clone()).collect(),
                fingerprint: s.fingerprint.clone(),
            }),
            settings: r.settings.to_json(),
        }
    }
}

// ---- handlers -------------------------------------------------------

pub async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({ "status": "ok", "version": env!("CARGO_PKG_VERSION") }))
}

pub async fn list_collections(State(state): State<AppState>) -> AppResult<Json<serde_json::Value>> {
    let all = state.store.collections()?;
    let views: Vec<CollectionView> = all.iter().map(CollectionView::from).collect();
    Ok(Json(serde_json::json!({ "collections": views })))
}

pub async fn get_collection(
    State(state): State<AppState>,
    name: CollectionName,
) -> AppResult<Json<CollectionView>> {
    let rec = state.collection(&name)?;
    Ok(Json(CollectionView::from(&rec)))
}

pub async fn put_collection(
    State(state): State<AppState>,
    name: CollectionName,
    WholeBody(body): WholeBody,
) -> AppResult<Response> {
    let settings = if body.iter().all(u8::is_ascii_whitespace) {
        None
    } else {
        let v: serde_json::Value = serde_json::from_slice(&body).map_err(|e| {
            let mut err =
                AppError::bad_request("invalid_json", format!("settings are not valid JSON: {e}"));
            err.body.line = Some(e.line());
            err.body.column = Some(e.column());
            err
        })?;
        if !v.is_object() {
            return Err(AppError::bad_request(
                "invalid_settings",
                "settings must be a JSON object",
            ));
        }
        // Validate now (400 naming the field), store what the client sent:
        // the overrides of a preset, so a later default still reaches the
        // fields it left out.
        Some(CollectionSettings::parse(v).map_err(|e| {
            let mut err = AppError::bad_request("invalid_settings", e.to_string());
            err.body.field = Some(e.field.clone());
            err
        })?)
    };
    let changed = settings.is_some();
    let (rec, created) = state.store.put_collection(&name, settings).await?;
    if changed && rec.clips > 0 {
        // New settings mean new landmarks, clusters and sets: never an
        // incremental step.
        state.indexer.request_full(&name);
    }
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(CollectionView::from(&rec))).into_response())
}

pub async fn delete_collection(
    State(state): State<AppState>,
    name: CollectionName,
) -> AppResult<StatusCode> {
    if state.store.delete_collection(&name).await? {
        state.indexer.forget(&name);
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(collection_not_found(&name))
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UploadQuery {
    name: Option<String>,
}

pub async fn upload_clips(
    State(state): State<AppState>,
    name: CollectionName,
    Query(q): Query<UploadQuery>,
    req: Request,
) -> AppResult<Response> {
    let (kind, files) =
        upload::read_upload(req, q.name.as_deref(), state.config.max_body_bytes).await?;
    // A collection's joint overrides map its rigs; a new collection has none.
    let overrides = state
        .store
        .collection(&name)?
        .and_then(|rec| rec.settings.rig_overrides().cloned());
    let new = upload::parse_files(files, state.parse_limits.clone(), overrides).await?;
    let names: Vec<String> = new.iter().map(|p| p.name.clone()).collect();
    let inserted = state
        .store
        .insert_clips(&name, new)
        .await
        .map_err(|e| match e {
            crate::store::StoreError::SkeletonMismatch { index, .. }
            | crate::store::StoreError::Unmapped { index, .. } => {
                let file = names.get(index).cloned().unwrap_or_default();
                AppError::from(e).with_file(file)
            }
            other => AppError::from(other),
        })?;
    let any_created = inserted.iter().any(|i| matches!(i, Inserted::Created(_)));
    if any_created {
        state.indexer.mark_stale(&name);
    }
    let status = if any_created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    let views: Vec<UploadedClip> = inserted
        .iter()
        .map(|i| UploadedClip {
            clip: ClipView::from(i.meta()),
            status: if matches!(i, Inserted::Created(_)) {
                "created"
            } else {
                "existing"
            },
        })
        .collect();
    let body = match (kind, views.len()) {
        (UploadKind::Raw, 1) => serde_json::to_value(&views[0]),
        _ => serde_json::to_value(serde_json::json!({ "clips": views })),
    }
    .map_err(|e| AppError::internal("serialise", e))?;
    let mut resp = (status, Json(body)).into_response();
    if let (UploadKind::Raw, Some(first)) = (kind, inserted.first()) {
        let location = format!("/collections/{}/clips/{}", name.as_str(), first.meta().id);
        if let Ok(v) = header::HeaderValue::from_str(&location) {
            resp.headers_mut().insert(header::LOCATION, v);
        }
    }
    Ok(resp)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Page {
    limit: Option<usize>,
    offset: Option<usize>,
    /// Only clips whose name contains this (case ignored).
    name: Option<String>,
}

pub const DEFAULT_PAGE: usize = 50;
pub const MAX_PAGE: usize = 1000;

pub async fn list_clips(
    State(state): State<AppState>,
    name: CollectionName,
    Query(page): Query<Page>,
) -> AppResult<Json<serde_json::Value>> {
    let limit = page.limit.unwrap_or(DEFAULT_PAGE);
    if limit == 0 || limit > MAX_PAGE {
        return Err(AppError::invalid_parameter(
            "limit",
            format!("limit must be between 1 and {MAX_PAGE}"),
        ));
    }
    let offset = page.offset.unwrap_or(0);
    let rec = state.collection(&name)?;
    let (clips, total) = match page
        .name
        .as_deref()
        .map(str::trim)
        .filter(|n| !n.is_empty())
    {
        None => (state.store.list_clips(&rec, limit, offset)?, rec.clips),
        Some(needle) => state.store.find_clips(&rec, needle, limit, offset)?,
    };
    let views: Vec<ClipView> = clips.iter().map(ClipView::from).collect();
    Ok(Json(
        serde_json::json!({ "clips": views, "total": total, "limit": limit, "offset": offset }),
    ))
}

/// The clip's metadata and its rig, mapped from the stored clip now (the
/// pose data read and a few frames posed, on the blocking pool).
pub async fn get_clip(
    State(state): State<AppState>,
    path: ClipPath,
) -> AppResult<Json<ClipDetails>> {
    let rec = state.collection(&path.collection)?;
    let store = state.store.clone();
    let id = path.id;
    let details = tokio::task::spawn_blocking(move || -> AppResult<Option<ClipDetails>> {
        let Some(stored) = store.clip(&rec, id)? else {
            return Ok(None);
        };
        let overrides = rec.settings.rig_overrides();
        let (rig, rig_error) = match rig::map_clip(&stored.clip, overrides) {
            Ok(m) => (Some(RigView::new(&m, &stored.clip.skeleton)), None),
            Err(e) => (None, Some(e.to_string())),
        };
        Ok(Some(ClipDetails {
            clip: ClipView::from(&stored.meta),
            rig,
            rig_error,
        }))
    })
    .await
    .map_err(|e| AppError::internal("clip task", e))??;
    Ok(Json(details.ok_or_else(|| clip_not_found(&path))?))
}

pub async fn get_clip_bvh(State(state): State<AppState>, path: ClipPath) -> AppResult<Response> {
    let rec = state.collection(&path.collection)?;
    let meta = state
        .store
        .clip_meta(&rec, path.id)?
        .ok_or_else(|| clip_not_found(&path))?;
    let bytes = state
        .store
        .clip_bvh(&rec, path.id)?
        .ok_or_else(|| clip_not_found(&path))?;
    let file = meta.name.replace(['"', '\\'], "_");
    let file = if file.to_ascii_lowercase().ends_with(".bvh") {
        file
    } else {
        format!("{file}.bvh")
    };
    let disposition = format!(
        "attachment; filename=\"{}\"",
        file.replace(|c: char| !c.is_ascii() || c.is_ascii_control(), "_")
    );
    Ok((
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        Body::from(bytes),
    )
        .into_response())
}

pub async fn delete_clip(State(state): State<AppState>, path: ClipPath) -> AppResult<StatusCode> {
    if state.store.delete_clip(&path.collection, path.id).await? {
        state.indexer.mark_stale(&path.collection);
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(clip_not_found(&path))
    }
}

pub fn collection_not_found(name: &CollectionName) -> AppError {
    AppError::not_found(
        "collection_not_found",
        format!("no collection named {:?}", name.as_str()),
    )
}

pub fn clip_not_found(path: &ClipPath) -> AppError {
    AppError::not_found(
        "clip_not_found",
        format!(
            "no clip {} in collection {:?}",
            path.id,
            path.collection.as_str()
        ),
    )
}
