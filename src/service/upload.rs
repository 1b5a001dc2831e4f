//! Turns an upload request (a raw body or `multipart/form-data`) into named
//! files, then into parsed clips. Parsing runs on the blocking pool: a 50 MB
//! clip takes a quarter of a second, too long for an async worker thread.

use axum::body::Bytes;
use axum::extract::multipart::MultipartError;
use axum::extract::{FromRequest, Multipart, Request};
use axum::http::{StatusCode, header};

use super::body;
use super::error::AppError;
use crate::core::bvh::{self, Clip, ParseLimits};
use crate::core::rig;
use crate::domain::Digest;
use crate::store::NewClip;

/// One uploaded file, not yet parsed. `name` is `None` for a raw body sent
/// without `?name=`: an upload then names it after its content
/// (`content_name`), and a search, which stores nothing, never hashes it.
pub struct UploadFile {
    pub name: Option<String>,
    pub bytes: Bytes,
}

/// The name of a clip uploaded without one: `clip-` and the first 12 hex
/// digits of its SHA-256, so re-uploading the same bytes gives the same name.
pub fn content_name(sha256: &Digest) -> String {
    format!("clip-{}", &sha256.to_string()[..12])
}

/// The body's shape, which decides the answer's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UploadKind {
    Raw,
    Multipart,
}

/// Content types accepted as a raw BVH body. curl's `--data-binary` without
/// `-H` sends `application/x-www-form-urlencoded`, so that is accepted too.
const RAW_TYPES: &[&str] = &[
    "application/octet-stream",
    "text/plain",
    "application/x-bvh",
    "text/x-bvh",
    "application/x-www-form-urlencoded",
];

pub const MAX_NAME_LEN: usize = 255;

/// Cleans a client-given clip name: the last path component of a file name,
/// no control characters, at most `MAX_NAME_LEN` bytes.
pub fn clip_name(raw: &str, field: &str) -> Result<String, AppError> {
    let base = raw.rsplit(['/', '\\']).next().unwrap_or(raw).trim();
    if base.is_empty() || base == "." || base == ".." {
        return Err(AppError::invalid_parameter(
            field,
            format!("clip name {raw:?} is empty"),
        ));
    }
    if base.len() > MAX_NAME_LEN {
        return Err(AppError::invalid_parameter(
            field,
            format!(
                "clip name is {} bytes long; the limit is {MAX_NAME_LEN}",
                base.len()
            ),
        ));
    }
    if base.chars().any(char::is_control) {
        return Err(AppError::invalid_parameter(
            field,
            "clip name contains control characters",
        ));
    }
    Ok(base.to_owned())
}

/// Reads the files of an upload. `name` (the query parameter) names a raw
/// upload, or the single file of a multipart one.
pub async fn read_upload(
    req: Request,
    name: Option<&str>,
    limit: usize,
) -> Result<(UploadKind, Vec<UploadFile>), AppError> {
    let content_type = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    let mime = content_type
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    body::check_declared_length(req.headers(), limit)?;
    if mime == "multipart/form-data" {
        let files = read_multipart(req, limit).await?;
        let files = match (name, files.len()) {
            (Some(n), 1) => {
                let n = clip_name(n, "name")?;
                files
                    .into_iter()
                    .map(|f| UploadFile {
                        name: Some(n.clone()),
                        bytes: f.bytes,
                    })
                    .collect()
            }
            _ => files,
        };
        return Ok((UploadKind::Multipart, files));
    }
    if !mime.is_empty() && !RAW_TYPES.contains(&mime.as_str()) {
        return Err(AppError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            format!(
                "content type {mime:?} is not accepted: send the BVH file as application/octet-stream or as multipart/form-data"
            ),
        ));
    }
    let bytes = Bytes::from_request(req, &()).await.map_err(|e| {
        body::read_error(&e, e.status(), limit, || {
            AppError::bad_request("invalid_body", e.body_text())
        })
    })?;
    let name = name.map(|n| clip_name(n, "name")).transpose()?;
    Ok((UploadKind::Raw, vec![UploadFile { name, bytes }]))
}

async fn read_multipart(req: Request, limit: usize) -> Result<Vec<UploadFile>, AppError> {
    let mut mp = Multipart::from_request(req, &())
        .await
        .map_err(|e| AppError::bad_request("invalid_multipart", e.body_text()))?;
    let mut files = Vec::new();
    loop {
        let field = match mp.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => return Err(multipart_error(&e, limit)),
        };
        // Plain form fields (no file name, not named `file`) are not clips.
        let file_name = field.file_name().map(str::to_owned);
        if file_name.is_none() && field.name() != Some("file") {
            continue;
        }
        let index = files.len() + 1;
        let bytes = field
            .bytes()
            .await
            .map_err(|e| multipart_error(&e, limit))?;
        let name = match file_name {
            Some(f) => clip_name(&f, "filename").map_err(|e| e.with_file(f.clone()))?,
            None => format!("file-{index}"),
        };
        files.push(UploadFile {
            name: Some(name),
            bytes,
        });
    }
    if files.is_empty() {
        return Err(AppError::bad_request(
            "invalid_multipart",
            "the multipart body holds no file field (send files as -F file=@clip.bvh)",
        ));
    }
    Ok(files)
}

fn multipart_error(e: &MultipartError, limit: usize) -> AppError {
    body::read_error(e, e.status(), limit, || {
        AppError::bad_request("invalid_multipart", e.body_text())
    })
}

/// A clip sent with a request that does not store it (a search, a
/// playback query): parsed, never hashed.
pub struct OneClip {
    pub name: Option<String>,
    pub bytes: Bytes,
    pub clip: Clip,
    /// As `NewClip::unmapped`.
    pub unmapped: Option<String>,
}

/// Reads and parses a body that must hold exactly one clip (a search or a
/// playback query); `what` names the request in the error.
pub async fn read_one_clip(
    req: Request,
    what: &str,
    max_body_bytes: usize,
    limits: ParseLimits,
    overrides: Option<rig::Overrides>,
) -> Result<OneClip, AppError> {
    let (_, mut files) = read_upload(req, None, max_body_bytes).await?;
    if files.len() != 1 {
        return Err(AppError::bad_request(
            "invalid_body",
            format!("{what} takes one clip, got {}", files.len()),
        ));
    }
    let UploadFile { name, bytes } = files
        .pop()
        .ok_or_else(|| AppError::internal("read body", "one file counted, none there"))?;
    tokio::task::spawn_blocking(move || {
        let clip = parse_file(&bytes, &limits, name.as_deref())?;
        let unmapped = rig::map_clip(&clip, overrides.as_ref())
            .err()
            .map(|e| e.to_string());
        Ok(OneClip {
            name,
            bytes,
            clip,
            unmapped,
        })
    })
    .await
    .map_err(|e| AppError::internal("parse task", e))?
}

/// Parses one file; a failure names the file when it has a name.
fn parse_file(bytes: &[u8], limits: &ParseLimits, name: Option<&str>) -> Result<Clip, AppError> {
    bvh::parse(bytes, limits).map_err(|e| {
        let err = AppError::invalid_bvh(&e);
        match name {
            Some(n) => err.with_file(n),
            None => err,
        }
    })
}

/// Parses every file on the blocking pool and maps its skeleton (with the
/// collection's `overrides`) into what the store takes; the first failure
/// names its file.
pub async fn parse_files(
    files: Vec<UploadFile>,
    limits: ParseLimits,
    overrides: Option<rig::Overrides>,
) -> Result<Vec<NewClip>, AppError> {
    tokio::task::spawn_blocking(move || {
        files
            .into_iter()
            .map(|f| {
                let sha256 = Digest::of(&f.bytes);
                let name = f.name.unwrap_or_else(|| content_name(&sha256));
                let clip = parse_file(&f.bytes, &limits, Some(&name))?;
                let unmapped = rig::map_clip(&clip, overrides.as_ref())
                    .err()
                    .map(|e| e.to_string());
                Ok(NewClip {
                    name,
                    bytes: f.bytes,
                    clip,
                    sha256,
                    unmapped,
                })
            })
            .collect()
    })
    .await
    .map_err(|e| AppError::internal("parse task", e))?
}
