//! The web page at `/`: the static files of `web/`, embedded in the binary
//! at build time so that the release binary alone serves it. The page is a
//! client of the documented API like any other; this module knows its files
//! only by name and type.
//!
//! Caching: the served `index.html` links every asset as
//! `assets/NAME?v=HASH` (the first 16 hex digits of the file's SHA-256). An
//! asset fetched with its current hash may be cached for a year, because a
//! binary with other files links other URLs. The page itself, and an asset
//! fetched without its current hash, is revalidated on every use
//! (`no-cache` with an ETag, answered 304 when unchanged), so an upgraded
//! server is seen at once.

use std::sync::OnceLock;

use axum::body::Body;
use axum::extract::{Path, RawQuery};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

use super::error::{AppError, AppResult};

struct Asset {
    name: &'static str,
    content_type: &'static str,
    body: &'static [u8],
}

macro_rules! asset {
    ($name:literal, $type:expr) => {
        Asset {
            name: $name,
            content_type: $type,
            body: include_bytes!(concat!("../../web/", $name)),
        }
    };
}

const JS: &str = "text/javascript; charset=utf-8";

/// Every file the page may ask for under `assets/`.
const ASSETS: &[Asset] = &[
    asset!("style.css", "text/css; charset=utf-8"),
    asset!("api.js", JS),
    asset!("player.js", JS),
    asset!("plot.js", JS),
    asset!("app.js", JS),
    asset!("favicon.svg", "image/svg+xml"),
];

const INDEX_HTML: &str = include_str!("../../web/index.html");

struct Site {
    index: String,
    index_etag: String,
    /// `ASSETS[i]`'s hash.
    hashes: Vec<String>,
}

fn short_hash(bytes: &[u8]) -> String {
    hex::encode(&Sha256::digest(bytes)[..8])
}

/// Hashed once, on the first request.
fn site() -> &'static Site {
    static SITE: OnceLock<Site> = OnceLock::new();
    SITE.get_or_init(|| {
        let hashes: Vec<String> = ASSETS.iter().map(|a| short_hash(a.body)).collect();
        let mut index = INDEX_HTML.to_owned();
        for (a, h) in ASSETS.iter().zip(&hashes) {
            index = index.replace(
                &format!("\"assets/{}\"", a.name),
                &format!("\"assets/{}?v={h}\"", a.name),
            );
        }
        let index_etag = format!("W/\"{}\"", short_hash(index.as_bytes()));
        Site {
            index,
            index_etag,
            hashes,
        }
    })
}

const REVALIDATE: &str = "no-cache";
const FOREVER: &str = "public, max-age=31536000, immutable";

/// The body, or 304 when the client holds this version already. ETags are
/// weak: the compression layer may send the same version gzipped.
fn respond(
    request: &HeaderMap,
    etag: &str,
    cache: &'static str,
    content_type: &'static str,
    body: Body,
) -> Response {
    let matches = request
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| {
            v.split(',').any(|t| {
                t.trim().trim_start_matches("W/") == etag.trim_start_matches("W/")
                    || t.trim() == "*"
            })
        });
    let mut resp = if matches {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        (StatusCode::OK, body).into_response()
    };
    let h = resp.headers_mut();
    if !matches {
        h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    }
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
    if let Ok(v) = HeaderValue::from_str(etag) {
        h.insert(header::ETAG, v);
    }
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    resp
}

pub async fn index(headers: HeaderMap) -> Response {
    let s = site();
    respond(
        &headers,
        &s.index_etag,
        REVALIDATE,
        "text/html; charset=utf-8",
        Body::from(s.index.clone()),
    )
}

pub async fn asset(
    Path(file): Path<String>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
) -> AppResult<Response> {
    let s = site();
    let (asset, hash) = ASSETS
        .iter()
        .zip(&s.hashes)
        .find(|(a, _)| a.name == file)
        .ok_or_else(|| AppError::not_found("not_found", format!("no asset named {file:?}")))?;
    let asked = query
        .as_deref()
        .unwrap_or("")
        .split('&')
        .find_map(|kv| kv.strip_prefix("v="));
    let cache = if asked == Some(hash.as_str()) {
        FOREVER
    } else {
        REVALIDATE
    };
    Ok(respond(
        &headers,
        &format!("W/\"{hash}\""),
        cache,
        asset.content_type,
        Body::from(asset.body),
    ))
}
