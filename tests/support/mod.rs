//! Helpers shared by the test binaries (`tests/api.rs`, `tests/browser.rs`,
//! `tests/crash.rs`, `tests/request_log.rs`) and `benches/mixed.rs`: the
//! application in the test's own process (`app`), the server binary as a
//! child process (`process`) and the shared BVH data (`data`). Each binary
//! uses a part of them.

#![allow(dead_code)]

pub mod app;
pub mod data;
pub mod process;
