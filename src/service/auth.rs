//! Optional API keys, checked by one middleware before any handler runs.
//!
//! A request is classified by its method and matched route template (never
//! by the raw path), so an unknown path or a method a route lacks is open:
//! it answers 404 or 405 whatever the key, and nothing sits behind it.
//!
//! - **open**: `GET /healthz` (probes carry no secrets), the web page `/`
//!   and its files under `/assets/` (the page asks for a key itself);
//! - **read**: every other `GET`, and `POST /collections/{c}/search`,
//!   `POST /collections/{c}/search/segments` and `POST /positions` (they
//!   store nothing);
//! - **write**: every other `PUT`, `POST` and `DELETE`.
//!
//! With a write key (`MOTIONDB_API_KEY`) writes need it; with a read key
//! (`MOTIONDB_READ_KEY`) reads need either key. The keys themselves
//! (`crate::keys`) are kept only as SHA-256 digests and compared in
//! constant time.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::AppError;
use crate::keys::Keys;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    Open,
    Read,
    Write,
}

/// Routes anyone may `GET`, keys or not.
const OPEN_ROUTES: &[&str] = &["/healthz", "/"];
const OPEN_PREFIX: &str = "/assets/";
/// `POST` routes that only read (their body is a query clip, never stored).
const READ_POSTS: &[&str] = &[
    "/collections/{collection}/search",
    "/collections/{collection}/search/segments",
    "/positions",
];

/// The access a served `(method, route template)` pair needs.
pub fn classify(method: &Method, route: &str) -> Access {
    let is_get = method == Method::GET || method == Method::HEAD;
    if is_get && (OPEN_ROUTES.contains(&route) || route.starts_with(OPEN_PREFIX)) {
        Access::Open
    } else if is_get || (method == Method::POST && READ_POSTS.contains(&route)) {
        Access::Read
    } else {
        Access::Write
    }
}

/// The keys and the served routes: what the middleware decides with.
pub struct Policy {
    keys: Keys,
    routes: Vec<(Method, &'static str)>,
}

impl Policy {
    pub fn new(keys: Keys, routes: &[(&'static str, &'static str)]) -> Policy {
        let routes = routes
            .iter()
            .filter_map(|&(m, p)| Method::from_bytes(m.as_bytes()).ok().map(|m| (m, p)))
            .collect();
        Policy { keys, routes }
    }

    /// Unknown routes, and methods a route does not serve, are open: the
    /// router answers them 404 or 405 and nothing else happens.
    pub fn access(&self, method: &Method, route: Option<&str>) -> Access {
        let Some(route) = route else {
            return Access::Open;
        };
        let served_as = if method == Method::HEAD {
            &Method::GET
        } else {
            method
        };
        if !self
            .routes
            .iter()
            .any(|(m, p)| m == served_as && *p == route)
        {
            return Access::Open;
        }
        classify(method, route)
    }

    pub fn check(
        &self,
        access: Access,
        authorization: Option<&HeaderValue>,
    ) -> Result<(), AppError> {
        let needed = match access {
            Access::Open => None,
            Access::Read => self.keys.read.as_ref(),
            Access::Write => self.keys.write.as_ref(),
        };
        if needed.is_none() {
            return Ok(());
        }
        let token = bearer_token(authorization)?;
        // Both compares always run, so timing does not tell which key matched.
        let is_write = self.keys.write.as_ref().is_some_and(|k| k.matches(token));
        let is_read = self.keys.read.as_ref().is_some_and(|k| k.matches(token));
        match access {
            Access::Read if is_write || is_read => Ok(()),
            Access::Write if is_write => Ok(()),
            Access::Write if is_read => Err(AppError::new(
                StatusCode::FORBIDDEN,
                "forbidden",
                "this key may only read; writes need the API key",
            )
            .with_reason("read_only_key")),
            _ => Err(unauthorized("invalid_key", "the key is not valid")),
        }
    }
}

/// The token of `Authorization: Bearer <token>` (the scheme in any case).
fn bearer_token(value: Option<&HeaderValue>) -> Result<&[u8], AppError> {
    let Some(value) = value else {
        return Err(unauthorized(
            "missing_key",
            "this request needs a key: send Authorization: Bearer <key>",
        ));
    };
    let malformed = || {
        unauthorized(
            "malformed_authorization",
            "the Authorization header is not \"Bearer <key>\"",
        )
    };
    let text = value.to_str().map_err(|_| malformed())?;
    let (scheme, token) = text.trim().split_once(' ').ok_or_else(malformed)?;
    let token = token.trim();
    if !scheme.eq_ignore_ascii_case("bearer") || token.is_empty() || token.contains(' ') {
        return Err(malformed());
    }
    Ok(token.as_bytes())
}

fn unauthorized(reason: &'static str, message: &str) -> AppError {
    AppError::new(StatusCode::UNAUTHORIZED, "unauthorized", message).with_reason(reason)
}

/// The middleware: answers 401 or 403 before the handler (and before any
/// body is read), or passes the request on.
pub async fn require_key(State(policy): State<Arc<Policy>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(MatchedPath::as_str);
    let access = policy.access(req.method(), route);
    match policy.check(access, req.headers().get(header::AUTHORIZATION)) {
        Ok(()) => next.run(req).await,
        Err(e) => {
            let challenge = match e.body.reason {
                Some("invalid_key") => "Bearer realm=\"motiondb\", error=\"invalid_token\"",
                _ => "Bearer realm=\"motiondb\"",
            };
            let is_401 = e.status == StatusCode::UNAUTHORIZED;
            let mut resp = e.into_response();
            if is_401 {
                resp.headers_mut().insert(
                    header::WWW_AUTHENTICATE,
                    HeaderValue::from_static(challenge),
                );
            }
            resp
        }
    }
}

/// Says at start-up what a client needs, and loudly when the server is open.
pub fn announce(keys: &Keys, addr: SocketAddr) {
    match (&keys.write, &keys.read) {
        (None, _) if addr.ip().is_loopback() => tracing::warn!(
            %addr,
            "no API key is set: the server is OPEN, anyone who can connect to {addr} may read, upload and delete (loopback only); set MOTIONDB_API_KEY to protect writes"
        ),
        (None, _) => tracing::error!(
            %addr,
            "no API key is set and {addr} is not a loopback address: the server is OPEN TO THE NETWORK, anyone who reaches it may upload and delete; set MOTIONDB_API_KEY (and MOTIONDB_READ_KEY to protect reads)"
        ),
        (Some(_), None) => {
            tracing::info!(%addr, "writes need the API key; reads are open (set MOTIONDB_READ_KEY to protect them)")
        }
        (Some(_), Some(_)) => {
            tracing::info!(%addr, "writes need the API key; reads need the read key or the API key")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_served_route_has_the_access_the_module_doc_promises() {
        for (method, path) in super::super::routes() {
            let m = Method::from_bytes(method.as_bytes()).unwrap();
            let expected = match (method, path) {
                ("GET", "/healthz" | "/") => Access::Open,
                ("GET", p) if p.starts_with("/assets/") => Access::Open,
                ("GET", _)
                | (
                    "POST",
                    "/collections/{collection}/search"
                    | "/collections/{collection}/search/segments"
                    | "/positions",
                ) => Access::Read,
                _ => Access::Write,
            };
            assert_eq!(classify(&m, path), expected, "{method} {path}");
        }
    }
}
