//! Configuration from command-line flags and environment variables, checked
//! once into `Config`. Every setting has a default that needs nothing else:
//! `127.0.0.1:8080` and `./data`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// `motiondb serve` flags; each also reads an environment variable.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "MOTIONDB_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Folder of the embedded sled store (created when missing).
    #[arg(long, env = "MOTIONDB_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// Largest accepted request body in bytes (a 50 MB clip plus multipart overhead fits the default).
    #[arg(long, env = "MOTIONDB_MAX_BODY_BYTES", default_value_t = 64 * 1024 * 1024)]
    pub max_body_bytes: usize,
    /// Origins allowed by CORS, comma separated; `*` allows any. Empty: no CORS headers.
    #[arg(long, env = "MOTIONDB_CORS_ORIGINS", value_delimiter = ',', default_value = "")]
    pub cors_origins: Vec<String>,
    /// Seconds a request may go without sending body data before it is dropped (an idle timeout, so a large upload that keeps sending is never cut off).
    #[arg(long, env = "MOTIONDB_BODY_IDLE_TIMEOUT_S", default_value_t = 30)]
    pub body_idle_timeout_s: u64,
    /// Seconds a request without a large body (reads, listings) may take.
    #[arg(long, env = "MOTIONDB_REQUEST_TIMEOUT_S", default_value_t = 60)]
    pub request_timeout_s: u64,
    /// Milliseconds without a change before a stale collection is rebuilt (coalesces bursts of uploads).
    #[arg(long, env = "MOTIONDB_REBUILD_DEBOUNCE_MS", default_value_t = 1000)]
    pub rebuild_debounce_ms: u64,
    /// Once listening, write the bound address (`127.0.0.1:41234`) to this file, so a supervisor or test that passes port 0 learns the port.
    #[arg(long, env = "MOTIONDB_ADDR_FILE")]
    pub addr_file: Option<PathBuf>,
}

/// Which origins may call the API from a browser.
#[derive(Debug, Clone, PartialEq)]
pub enum Cors {
    Off,
    Any,
    Origins(Vec<axum::http::HeaderValue>),
}

#[derive(Debug, Clone)]
pub struct Config {
    pub addr: SocketAddr,
    pub data_dir: PathBuf,
    pub max_body_bytes: usize,
    pub cors: Cors,
    pub body_idle_timeout: Duration,
    pub request_timeout: Duration,
    pub rebuild_debounce: Duration,
    pub addr_file: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("CORS origin {0:?} is not a valid header value")]
    BadOrigin(String),
    #[error("{0} must be greater than zero")]
    Zero(&'static str),
}

impl ServeArgs {
    pub fn check(self) -> Result<Config, ConfigError> {
        let origins: Vec<&str> = self.cors_origins.iter().map(|s| s.trim()).filter(|s| !s.is_empty()).collect();
        let cors = if origins.is_empty() {
            Cors::Off
        } else if origins.contains(&"*") {
            Cors::Any
        } else {
            Cors::Origins(
                origins
                    .iter()
                    .map(|o| axum::http::HeaderValue::from_str(o).map_err(|_| ConfigError::BadOrigin((*o).to_owned())))
                    .collect::<Result<_, _>>()?,
            )
        };
        if self.max_body_bytes == 0 {
            return Err(ConfigError::Zero("max_body_bytes"));
        }
        if self.body_idle_timeout_s == 0 {
            return Err(ConfigError::Zero("body_idle_timeout_s"));
        }
        if self.request_timeout_s == 0 {
            return Err(ConfigError::Zero("request_timeout_s"));
        }
        Ok(Config {
            addr: self.addr,
            data_dir: self.data_dir,
            max_body_bytes: self.max_body_bytes,
            cors,
            body_idle_timeout: Duration::from_secs(self.body_idle_timeout_s),
            request_timeout: Duration::from_secs(self.request_timeout_s),
            rebuild_debounce: Duration::from_millis(self.rebuild_debounce_ms),
            addr_file: self.addr_file,
        })
    }
}

impl Config {
    /// Defaults for a test or an embedding program: the given data folder,
    /// port 0 on loopback.
    pub fn for_data_dir(data_dir: PathBuf) -> Config {
        Config {
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            data_dir,
            max_body_bytes: 64 * 1024 * 1024,
            cors: Cors::Off,
            body_idle_timeout: Duration::from_secs(30),
            request_timeout: Duration::from_secs(60),
            rebuild_debounce: Duration::from_millis(200),
            addr_file: None,
        }
    }
}
