//! The HTTP service: state, router, middleware and start-up.
//!
//! Threading contract: handlers run on tokio's worker threads and never
//! block them for long: BVH parsing and multi-megabyte store transactions
//! go to the blocking pool (`upload::parse_files`, `Store::insert_clips`).

pub mod allocator;
pub mod auth;
pub mod body;
mod compute;
pub mod error;
pub mod extract;
pub mod indexer;
pub mod metrics;
mod playback;
mod routes;
mod search;
mod segments;
pub mod telemetry;
pub mod upload;
mod web;

use std::sync::Arc;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodFilter, MethodRouter, on};
use tokio::net::TcpListener;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::timeout::{RequestBodyTimeoutLayer, TimeoutLayer};

use crate::config::{Config, Cors};
use crate::core::bvh::ParseLimits;
use crate::store::{CollectionRecord, Store};
use error::AppError;
use extract::CollectionName;

/// Shared by every handler; cheap to clone.
#[derive(Clone)]
pub struct AppState {
    pub store: Store,
    pub indexer: Arc<indexer::Indexer>,
    pub config: Arc<Config>,
    pub parse_limits: ParseLimits,
    pub metrics: Arc<metrics::Metrics>,
    /// Where queries run (not the blocking pool; see `compute`).
    pub queries: Arc<compute::QueryPool>,
}

impl AppState {
    pub fn collection(&self, name: &CollectionName) -> Result<CollectionRecord, AppError> {
        self.store
            .collection(name)?
            .ok_or_else(|| routes::collection_not_found(name))
    }
}

/// Every route of the API as `(method, path)`, in the order `openapi.yaml`
/// lists them; the router is built from the same table, so a test can hold
/// the two against each other.
pub struct RouteTable {
    router: Router<AppState>,
    pub entries: Vec<(&'static str, &'static str)>,
}

impl RouteTable {
    fn new() -> Self {
        RouteTable {
            router: Router::new(),
            entries: Vec::new(),
        }
    }

    fn add<H, T>(mut self, method: &'static str, path: &'static str, handler: H) -> Self
    where
        H: axum::handler::Handler<T, AppState>,
        T: 'static,
    {
        let filter = match method {
            "GET" => MethodFilter::GET,
            "PUT" => MethodFilter::PUT,
            "POST" => MethodFilter::POST,
            "DELETE" => MethodFilter::DELETE,
            other => panic!("route table: unsupported method {other}"),
        };
        let route: MethodRouter<AppState> = on(filter, handler);
        self.router = self.router.route(path, route);
        self.entries.push((method, path));
        self
    }
}

/// The API's routes. Routes whose body may be a large upload are marked
/// `large` and get no total-time limit, only the body idle timeout.
pub fn route_table() -> (RouteTable, RouteTable) {
    let small = RouteTable::new()
        .add("GET", "/", web::index)
        .add("GET", "/assets/{file}", web::asset)
        .add("GET", "/healthz", routes::healthz)
        .add("GET", "/metrics", metrics::metrics)
        .add("GET", "/collections", routes::list_collections)
        .add("GET", "/collections/{collection}", routes::get_collection)
        .add("PUT", "/collections/{collection}", routes::put_collection)
        .add(
            "DELETE",
            "/collections/{collection}",
            routes::delete_collection,
        )
        .add("GET", "/collections/{collection}/clips", routes::list_clips)
        .add(
            "GET",
            "/collections/{collection}/clips/{id}",
            routes::get_clip,
        )
        .add(
            "GET",
            "/collections/{collection}/clips/{id}/bvh",
            routes::get_clip_bvh,
        )
        .add(
            "GET",
            "/collections/{collection}/clips/{id}/positions",
            playback::clip_positions,
        )
        .add(
            "DELETE",
            "/collections/{collection}/clips/{id}",
            routes::delete_clip,
        )
        .add(
            "GET",
            "/collections/{collection}/clips/{id}/similar",
            search::similar,
        )
        .add(
            "GET",
            "/collections/{collection}/clips/{id}/segments/similar",
            segments::similar_segments,
        )
        .add(
            "GET",
            "/collections/{collection}/index",
            search::index_status,
        )
        .add(
            "POST",
            "/collections/{collection}/index/rebuild",
            search::rebuild,
        )
        .add(
            "GET",
            "/collections/{collection}/index/embedding",
            search::embedding,
        );
    let large = RouteTable::new()
        .add(
            "POST",
            "/collections/{collection}/clips",
            routes::upload_clips,
        )
        .add("POST", "/collections/{collection}/search", search::search)
        .add(
            "POST",
            "/collections/{collection}/search/segments",
            segments::search_segments,
        )
        .add("POST", "/positions", playback::body_positions);
    (small, large)
}

/// All `(method, path)` pairs the router serves.
pub fn routes() -> Vec<(&'static str, &'static str)> {
    let (small, large) = route_table();
    small.entries.into_iter().chain(large.entries).collect()
}

pub fn router(state: AppState) -> Router {
    let config = state.config.clone();
    let (small, large) = route_table();
    let served: Vec<_> = small
        .entries
        .iter()
        .chain(&large.entries)
        .copied()
        .collect();
    let policy = Arc::new(auth::Policy::new(config.keys.clone(), &served));
    let small = small.router.layer(TimeoutLayer::with_status_code(
        StatusCode::REQUEST_TIMEOUT,
        config.request_timeout,
    ));
    let app = small
        .merge(large.router)
        .fallback(unknown_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(config.max_body_bytes))
        .layer(RequestBodyTimeoutLayer::new(config.body_idle_timeout))
        .layer(middleware::from_fn_with_state(policy, auth::require_key))
        .layer(middleware::from_fn(json_errors))
        .layer(CompressionLayer::new());
    let app = match &config.cors {
        Cors::Off => app,
        Cors::Any => app.layer(cors_layer(AllowOrigin::any())),
        Cors::Origins(list) => app.layer(cors_layer(AllowOrigin::list(list.clone()))),
    };
    // Outermost, so CORS answers and every error carry the request id too.
    app.layer(middleware::from_fn_with_state(
        state.metrics.clone(),
        telemetry::track,
    ))
    .with_state(state)
}

fn cors_layer(origin: AllowOrigin) -> CorsLayer {
    CorsLayer::new()
        .allow_origin(origin)
        .allow_methods([Method::GET, Method::PUT, Method::POST, Method::DELETE])
        .allow_headers([
            header::CONTENT_TYPE,
            header::AUTHORIZATION,
            telemetry::REQUEST_ID,
        ])
        .expose_headers([header::LOCATION, telemetry::REQUEST_ID])
}

async fn unknown_route(uri: axum::http::Uri) -> AppError {
    AppError::not_found("not_found", format!("no route for {}", uri.path()))
}

async fn method_not_allowed(method: Method, uri: axum::http::Uri) -> AppError {
    AppError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{method} is not allowed on {}", uri.path()),
    )
}

/// Layers below the handlers (body limit, timeouts) answer in plain text;
/// this turns any error response that is not JSON into the API's error shape.
async fn json_errors(req: axum::extract::Request, next: Next) -> Response {
    let resp = next.run(req).await;
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return resp;
    }
    let (code, message) = match status {
        StatusCode::PAYLOAD_TOO_LARGE => (
            "payload_too_large",
            "request body is larger than the server's limit".to_owned(),
        ),
        StatusCode::REQUEST_TIMEOUT => (
            "timeout",
            "the request took too long or its body stopped arriving".to_owned(),
        ),
        s => (
            "http_error",
            s.canonical_reason().unwrap_or("error").to_owned(),
        ),
    };
    let mut out = AppError::new(status, code, message).into_response();
    // Keep headers such as `Allow` that the lower layer set.
    for (k, v) in resp.headers() {
        if k != header::CONTENT_TYPE && k != header::CONTENT_LENGTH {
            out.headers_mut().insert(k.clone(), v.clone());
        }
    }
    out
}

/// A bound, not yet serving, application (zero-to-production's shape):
/// tests build it on port 0 and ask for the port.
pub struct Application {
    listener: TcpListener,
    state: AppState,
}

#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("cannot open the data folder {path}: {source}")]
    Store {
        path: String,
        source: crate::store::StoreError,
    },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot write the address file {path}: {source}")]
    AddrFile {
        path: String,
        source: std::io::Error,
    },
}

/// Writes `addr` to a sibling temporary file and renames it into place, so
/// a reader polling for the file never sees it half-written. The listener
/// is bound already: a client that reads the file may connect at once.
fn write_addr_file(path: &std::path::Path, addr: std::net::SocketAddr) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, format!("{addr}\n"))?;
    std::fs::rename(&tmp, path)
}

impl Application {
    pub async fn build(config: Config) -> Result<Application, StartError> {
        std::fs::create_dir_all(&config.data_dir).map_err(|e| StartError::Store {
            path: config.data_dir.display().to_string(),
            source: crate::store::StoreError::Task(e.to_string()),
        })?;
        let store = Store::open(&config.data_dir).map_err(|source| StartError::Store {
            path: config.data_dir.display().to_string(),
            source,
        })?;
        let listener = TcpListener::bind(config.addr)
            .await
            .map_err(|source| StartError::Bind {
                addr: config.addr,
                source,
            })?;
        auth::announce(&config.keys, listener.local_addr().unwrap_or(config.addr));
        let indexer = indexer::Indexer::start(
            store.clone(),
            config.rebuild_debounce,
            indexer::BuildPool::new(config.build_threads, config.build_nice),
        );
        let state = AppState {
            store,
            indexer,
            config: Arc::new(config),
            parse_limits: ParseLimits::default(),
            metrics: Arc::default(),
            queries: Arc::default(),
        };
        let app = Application { listener, state };
        if let Some(path) = &app.state.config.addr_file {
            write_addr_file(path, app.local_addr()).map_err(|source| StartError::AddrFile {
                path: path.display().to_string(),
                source,
            })?;
        }
        Ok(app)
    }

    pub fn local_addr(&self) -> std::net::SocketAddr {
        self.listener.local_addr().unwrap_or(self.state.config.addr)
    }

    /// The index worker, for tests that drive it step by step
    /// (`try_execute_task`) with a long `rebuild_debounce`.
    pub fn indexer(&self) -> Arc<indexer::Indexer> {
        self.state.indexer.clone()
    }

    pub fn port(&self) -> u16 {
        self.local_addr().port()
    }

    /// Serves until `shutdown` resolves, then finishes in-flight requests.
    pub async fn run_until(
        self,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let app = router(self.state.clone());
        let worker = tokio::spawn(self.state.indexer.clone().run());
        axum::serve(self.listener, app)
            .with_graceful_shutdown(shutdown)
            .await?;
        // A build in flight is abandoned: its generation was not switched in,
        // and the collection is still stale, so the next start queues it.
        worker.abort();
        let _ = worker.await;
        // Everything acknowledged was flushed already; this makes the final
        // state of the log durable too before the process exits.
        if let Err(e) = self.state.store.flush_now() {
            tracing::warn!(%e, "final flush failed");
        }
        Ok(())
    }
}

/// Resolves on ctrl-c or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutting down");
}
