//! Request parsing: names and ids are parsed once into types that carry
//! their invariants, and every rejection becomes an `AppError` (JSON), never
//! axum's plain-text default.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::AppError;
use crate::domain::IdError;
pub use crate::domain::{ClipId, CollectionName};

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
        Ok(CollectionName::parse(param(&params, "collection")?)?)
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

/// A name or id in a URL that does not parse: 400 naming the parameter.
impl From<IdError> for AppError {
    fn from(e: IdError) -> AppError {
        let (code, field) = match e {
            IdError::CollectionName(_) => ("invalid_name", "collection"),
            IdError::ClipId(_) => ("invalid_id", "id"),
            IdError::Digest(_) => ("invalid_digest", "sha256"),
        };
        let mut err = AppError::bad_request(code, e.to_string());
        err.body.field = Some(field.into());
        err
    }
}
