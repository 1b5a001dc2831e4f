//! motiondb: a motion-capture database that finds BVH clips by what they
//! look like. ARCHITECTURE.md maps the code; in reading order:
//!
//! - `core`: pure code, no IO: BVH parsing and the retrieval pipeline
//!   (features -> embedding -> pose clusters -> motion strings -> motion
//!   sets -> HMMs).
//! - `domain`: the identifiers (collection name, clip id, content digest),
//!   parsed once where they enter and taken by the store and the service.
//! - `store`: the only module that touches sled: collections, clips, and
//!   their durable key layout.
//! - `service`: the axum HTTP API over the store.
//! - `config`: flags and environment variables, checked once.
//! - `keys`: API keys (digests, constant-time compare), parsed by `config`
//!   and checked by `service::auth`.
//! - `client`: `motiondb import` / `export`, an HTTP client of the API.

pub mod client;
pub mod config;
pub mod core;
pub mod domain;
pub mod evaluate;
pub mod keys;
pub mod service;
pub mod store;
