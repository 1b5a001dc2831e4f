//! Configuration from command-line flags and environment variables, checked
//! once into `Config`. Every setting has a default that needs nothing else:
//! `127.0.0.1:8080` and `./data`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use crate::keys::{ApiKey, KeyError, Keys};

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
    #[arg(
        long,
        env = "MOTIONDB_CORS_ORIGINS",
        value_delimiter = ',',
        default_value = ""
    )]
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
    /// Threads of full index builds; 0: one per core. Searches run on their own threads either way.
    #[arg(long, env = "MOTIONDB_BUILD_THREADS", default_value_t = 0)]
    pub build_threads: usize,
    /// Nice value (0-19) of the full builds' threads on Linux: above 0, searches take the cores first while a build runs in the background, and an idle server builds at full speed.
    #[arg(long, env = "MOTIONDB_BUILD_NICE", default_value_t = 10, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub build_nice: i32,
    /// Once listening, write the bound address (`127.0.0.1:41234`) to this file, so a supervisor or test that passes port 0 learns the port.
    #[arg(long, env = "MOTIONDB_ADDR_FILE")]
    pub addr_file: Option<PathBuf>,
    /// Key that writes need as `Authorization: Bearer <key>` (at least 16 visible ASCII characters). Prefer the variable or the file: a flag shows in `ps`.
    #[arg(long, env = "MOTIONDB_API_KEY", hide_env_values = true)]
    pub api_key: Option<Secret>,
    /// File holding the write key (a trailing newline is ignored).
    #[arg(long, env = "MOTIONDB_API_KEY_FILE")]
    pub api_key_file: Option<PathBuf>,
    /// Read-only key: when set, reads need it or the write key. Needs a write key.
    #[arg(long, env = "MOTIONDB_READ_KEY", hide_env_values = true)]
    pub read_key: Option<Secret>,
    /// File holding the read-only key (a trailing newline is ignored).
    #[arg(long, env = "MOTIONDB_READ_KEY_FILE")]
    pub read_key_file: Option<PathBuf>,
    /// Log lines as human-readable text or as one JSON object per line.
    #[arg(long, env = "MOTIONDB_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

/// A key as given on the command line or in the environment; `Debug`
/// never shows it.
#[derive(Clone)]
pub struct Secret(String);

impl std::str::FromStr for Secret {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Secret(s.to_owned()))
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(..)")
    }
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
    /// Full builds' threads (0: one per core) and their nice value.
    pub build_threads: usize,
    pub build_nice: i32,
    pub addr_file: Option<PathBuf>,
    pub keys: Keys,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("CORS origin {0:?} is not a valid header value")]
    BadOrigin(String),
    #[error("{0} must be greater than zero")]
    Zero(&'static str),
    #[error("{0} and {0}_FILE are both set; set one")]
    KeyTwice(&'static str),
    #[error("cannot read {name}_FILE {path}: {source}")]
    KeyFile {
        name: &'static str,
        path: String,
        source: std::io::Error,
    },
    #[error("{name} {source}")]
    BadKey {
        name: &'static str,
        source: KeyError,
    },
    #[error(
        "MOTIONDB_READ_KEY is set without MOTIONDB_API_KEY: writes would stay open while reads need a key"
    )]
    ReadKeyWithoutWriteKey,
    #[error("MOTIONDB_READ_KEY equals MOTIONDB_API_KEY: the read key would also write")]
    SameKeys,
}

/// A key from its variable or its file (`name` is the variable's name).
fn key(
    name: &'static str,
    value: Option<Secret>,
    file: Option<PathBuf>,
) -> Result<Option<ApiKey>, ConfigError> {
    let secret = match (value, file) {
        (Some(_), Some(_)) => return Err(ConfigError::KeyTwice(name)),
        (Some(Secret(s)), None) => s,
        (None, Some(path)) => {
            let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::KeyFile {
                name,
                path: path.display().to_string(),
                source,
            })?;
            text.trim_end_matches(['\n', '\r']).to_owned()
        }
        (None, None) => return Ok(None),
    };
    ApiKey::parse(&secret)
        .map(Some)
        .map_err(|source| ConfigError::BadKey { name, source })
}

impl ServeArgs {
    pub fn check(self) -> Result<Config, ConfigError> {
        let origins: Vec<&str> = self
            .cors_origins
            .iter()
            .map(|s| s.trim())
            .filter(|s| !s.is_empty())
            .collect();
        let cors = if origins.is_empty() {
            Cors::Off
        } else if origins.contains(&"*") {
            Cors::Any
        } else {
            Cors::Origins(
                origins
                    .iter()
                    .map(|o| {
                        axum::http::HeaderValue::from_str(o)
                            .map_err(|_| ConfigError::BadOrigin((*o).to_owned()))
                    })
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
        let write = key("MOTIONDB_API_KEY", self.api_key, self.api_key_file)?;
        let read = key("MOTIONDB_READ_KEY", self.read_key, self.read_key_file)?;
        match (&write, &read) {
            (None, Some(_)) => return Err(ConfigError::ReadKeyWithoutWriteKey),
            (Some(w), Some(r)) if w == r => return Err(ConfigError::SameKeys),
            _ => {}
        }
        Ok(Config {
            addr: self.addr,
            data_dir: self.data_dir,
            max_body_bytes: self.max_body_bytes,
            cors,
            body_idle_timeout: Duration::from_secs(self.body_idle_timeout_s),
            request_timeout: Duration::from_secs(self.request_timeout_s),
            rebuild_debounce: Duration::from_millis(self.rebuild_debounce_ms),
            build_threads: self.build_threads,
            build_nice: self.build_nice,
            addr_file: self.addr_file,
            keys: Keys { write, read },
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
            // A test's builds race the other tests', not searches.
            build_threads: 0,
            build_nice: 0,
            addr_file: None,
            keys: Keys::default(),
        }
    }
}
