//! Request parsing: names and ids are parsed once into types that carry
//! their invariants, and every rejection becomes an `AppError` (JSON), never
//! axum's plain-text default.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::AppError;

/// A collection name: 1 to 64 ASCII letters, digits, `-`, `_` or `.`,
/// starting with a letter or digit (so never `.`, `..` or a hidden name).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CollectionName(String);

impl CollectionName {
    pub const MAX_LEN: usize = 64;

    pub fn parse(s: &str) -> Result<CollectionName, AppError> {
        let ok_len = !s.is_empty() && s.len() <= Self::MAX_LEN;
        let ok_first = s.bytes().next().is_some_and(|b| b.is_ascii_alphanumeric());
        let ok_chars = s
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'));
        if ok_len && ok_first && ok_chars {
            Ok(CollectionName(s.to_owned()))
        } else {
            let mut e = AppError::bad_request(
                "invalid_name",
                format!(
                    "collection name {s:?} is not 1-64 ASCII letters, digits, '-', '_' or '.' starting with a letter or digit"
                ),
            );
            e.body.field = Some("collection".into());
            Err(e)
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// A clip id: the store's `u64`, shown as 16 lowercase hex digits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClipId(pub u64);

impl ClipId {
    pub fn parse(s: &str) -> Result<ClipId, AppError> {
        let ok = s.len() == 16
            && s.bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
        match ok.then(|| u64::from_str_radix(s, 16).ok()).flatten() {
            Some(v) => Ok(ClipId(v)),
            None => {
                let mut e = AppError::bad_request(
                    "invalid_id",
                    format!("clip id {s:?} is not 16 lowercase hex digits"),
                );
                e.body.field = Some("id".into());
                Err(e)
            }
        }
    }

    pub fn render(id: u64) -> String {
        format!("{id:016x}")
    }
}

/// The path parameters of a route, validated: `{collection}` and, where the
/// route has one, `{id}`.
#[derive(Debug, Clone)]
pub struct ClipPath {
    pub collection: CollectionName,
    pub id: ClipId,
}

async fn raw_params(parts: &mut Parts) -> Result<Vec<(String, String)>, AppError> {
    let raw = axum::extract::RawPathParams::from_request_parts(parts, &())
        .await
        .map_err(|e| AppError::bad_request("invalid_path", e.body_text()))?;
    Ok(raw
        .iter()
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect())
}

fn param<'a>(params: &'a [(String, String)], name: &str) -> Result<&'a str, AppError> {
    params
        .iter()
        .find(|(k, _)| k == name)
        .map(|(_, v)| v.as_str())
        .ok_or_else(|| AppError::internal("path", format!("route has no {{{name}}} parameter")))
}

impl<S: Send + Sync> FromRequestParts<S> for CollectionName {
    type Rejection = AppError;
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, AppError> {
        let params = raw_params(parts).await?;
        CollectionName::parse(param(&params, "collection")?)
    }
}

impl<S: Send + Sync> FromRequestParts<S> for ClipPath {
    type Rejection = AppError;
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, AppError> {
        let params = raw_params(parts).await?;
        Ok(ClipPath {
            collection: CollectionName::parse(param(&params, "collection")?)?,
            id: ClipId::parse(param(&params, "id")?)?,
        })
    }
}

/// `axum::extract::Query` with JSON rejections naming the parameter.
pub struct Query<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for Query<T> {
    type Rejection = AppError;
    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, AppError> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(v)) => Ok(Query(v)),
            Err(e) => Err(AppError::bad_request("invalid_parameter", e.body_text())),
        }
    }
}
