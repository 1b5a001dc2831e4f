//! API tests against a real server on port 0 with a fresh data folder.
//! One binary of topic modules (zero-to-production's layout).

mod helpers;

mod auth;
mod client;
mod clips;
mod collections;
mod errors;
mod hostile;
mod metrics;
mod openapi;
mod playback;
mod restart;
mod search;
mod telemetry;
mod web;
