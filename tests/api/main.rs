//! API tests against a real server on port 0 with a fresh data folder.
//! One binary of topic modules (zero-to-production's layout).

mod helpers;

mod client;
mod clips;
mod collections;
mod errors;
mod openapi;
mod restart;
mod search;
