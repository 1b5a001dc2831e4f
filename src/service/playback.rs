//! Playback positions: a clip posed by forward kinematics (`core::playback`)
//! at the frame rate the client asks for, so a browser only projects and
//! draws. A stored clip by id, or a clip in the request body (a search
//! query that is not stored).

use axum::Json;
use axum::extract::{Request, State};
use serde::{Deserialize, Serialize, Serializer};

use super::AppState;
use super::error::{AppError, AppResult};
use super::extract::{ClipId, ClipPath, Query};
use super::upload;
use crate::core::bvh::Clip;
use crate::core::playback::{self, DEFAULT_FPS, MAX_FPS, MIN_FPS, Playback};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaybackParams {
    /// Read as text so that a bad value is a 400 naming `fps`, whatever it is.
    fps: Option<String>,
}

impl PlaybackParams {
    fn fps(&self) -> AppResult<u32> {
        let Some(raw) = &self.fps else {
            return Ok(DEFAULT_FPS);
        };
        match raw.trim().parse::<u32>() {
            Ok(v) if (MIN_FPS..=MAX_FPS).contains(&v) => Ok(v),
            _ => Err(AppError::invalid_parameter(
                "fps",
                format!("fps must be a whole number from {MIN_FPS} to {MAX_FPS}, got {raw:?}"),
            )),
        }
    }
}

/// The answer: `positions[f][3 * j..3 * j + 3]` is joint `j` in shown frame `f`.
#[derive(Serialize)]
pub struct PositionsView {
    #[serde(skip_serializing_if = "Option::is_none")]
    id: Option<String>,
    name: String,
    joints: Vec<String>,
    parents: Vec<Option<usize>>,
    end_sites: Vec<usize>,
    source_frames: usize,
    source_frame_time: f64,
    stride: usize,
    frame_time: f64,
    frames: usize,
    positions: Frames,
    end_site_positions: Frames,
}

/// Row-major values written as one array per frame.
struct Frames {
    values: Vec<f32>,
    width: usize,
    frames: usize,
}

impl Serialize for Frames {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.width {
            // `chunks(0)` would panic; a clip without End Sites has empty rows.
            0 => s.collect_seq(std::iter::repeat_n([0f32; 0], self.frames)),
            w => s.collect_seq(self.values.chunks(w)),
        }
    }
}

impl PositionsView {
    fn new(id: Option<ClipId>, name: String, p: Playback) -> PositionsView {
        let frames = p.frames();
        PositionsView {
            id: id.map(|id| id.to_string()),
            name,
            source_frames: p.source_frames,
            source_frame_time: p.source_frame_time,
            stride: p.stride,
            frame_time: p.frame_time,
            frames,
            positions: Frames {
                values: p.positions,
                width: p.joints.len() * 3,
                frames,
            },
            end_site_positions: Frames {
                values: p.end_sites,
                width: p.end_site_parents.len() * 3,
                frames,
            },
            joints: p.joints,
            parents: p.parents,
            end_sites: p.end_site_parents,
        }
    }
}

/// Forward kinematics over a long clip is milliseconds of arithmetic: the
/// blocking pool, like parsing.
async fn pose(clip: Clip, fps: u32) -> AppResult<Playback> {
    tokio::task::spawn_blocking(move || playback::playback(&clip, fps))
        .await
        .map_err(|e| AppError::internal("playback task", e))
}

pub async fn clip_positions(
    State(state): State<AppState>,
    path: ClipPath,
    Query(q): Query<PlaybackParams>,
) -> AppResult<Json<PositionsView>> {
    let fps = q.fps()?;
    let rec = state.collection(&path.collection)?;
    let stored = state
        .store
        .clip(&rec, path.id)?
        .ok_or_else(|| super::routes::clip_not_found(&path))?;
    let posed = pose(stored.clip, fps).await?;
    Ok(Json(PositionsView::new(
        Some(stored.meta.id),
        stored.meta.name,
        posed,
    )))
}

/// `POST /positions`: the same for a clip in the body, which is not stored.
pub async fn body_positions(
    State(state): State<AppState>,
    Query(q): Query<PlaybackParams>,
    req: Request,
) -> AppResult<Json<PositionsView>> {
    let fps = q.fps()?;
    let parsed = upload::read_one_clip(
        req,
        "a playback request",
        state.config.max_body_bytes,
        state.parse_limits.clone(),
        None,
    )
    .await?;
    let posed = pose(parsed.clip, fps).await?;
    let name = parsed
        .name
        .unwrap_or_else(|| upload::content_name(&crate::domain::Digest::of(&parsed.bytes)));
    Ok(Json(PositionsView::new(None, name, posed)))
}
