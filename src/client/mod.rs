//! `motiondb import` and `motiondb export`: bulk upload of a folder of BVH
//! files and download of a collection's original files, through the public
//! HTTP API only, so they work against any server (local or remote) and go
//! through its limits and access control like any other client.
//!
//! Import is resumable without local state: it lists the collection's clips
//! first and skips every file whose SHA-256 is already there, so a second
//! run uploads only what the first did not store. Files are uploaded one per
//! request (a raw body), so one broken file is rejected alone. Export checks
//! every download against the clip's SHA-256 before it writes the file.

mod export;
mod import;
mod progress;
mod remote;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub use export::{ExportSummary, export, export_names};
pub use import::{ImportSummary, bvh_files, import};
pub use progress::Progress;
pub use remote::{Reason, Remote, RemoteClip};

/// `motiondb import` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ImportArgs {
    /// Folder to upload: every `.bvh` file in it and its subfolders (any
    /// case of the extension; hidden files and folders are left out).
    pub dir: PathBuf,
    #[command(flatten)]
    pub remote: RemoteArgs,
    /// Uploads in flight at once (default: this machine's available
    /// parallelism, from 2 to 8).
    #[arg(long, default_value_t = default_jobs(), value_parser = clap::value_parser!(u16).range(1..=64))]
    pub jobs: u16,
}

/// `--jobs` when not given: one upload per core, so that reading and
/// hashing files here and parsing them on the server overlap; at least 2
/// (one request is parsed while another is stored), at most 8 (a server
/// stores one transaction at a time, so more in flight only waits).
pub fn default_jobs() -> u16 {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    u16::try_from(cores.clamp(2, 8)).unwrap_or(2)
}

/// `motiondb export` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// Folder to write the files into (created when missing).
    pub dir: PathBuf,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RemoteArgs {
    /// The collection to fill or to read.
    #[arg(long)]
    pub collection: String,
    /// Base URL of the motiondb server.
    #[arg(long, env = "MOTIONDB_SERVER", default_value = "http://127.0.0.1:8080")]
    pub server: String,
    /// Sent as `Authorization: Bearer <key>` when the server wants a key.
    #[arg(long, env = "MOTIONDB_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("{0}")]
    Usage(String),
    #[error("cannot reach the server at {url}: {source}")]
    Transport { url: String, source: reqwest::Error },
    #[error("the server answered {status} to {what}: {message}")]
    Server {
        what: String,
        status: u16,
        /// The API's error code (empty when the body was not the API's).
        code: String,
        message: String,
    },
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("clip {id} ({name}) arrived with other bytes than its SHA-256 says")]
    Checksum { id: String, name: String },
    #[error("refusing to overwrite files that differ from the clips to export: {}", list_paths(.0))]
    Conflicts(Vec<PathBuf>),
}

fn list_paths(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ClientError + '_ {
    move |source| ClientError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Exit status of `motiondb import`: 0 when every file is in the
/// collection, 1 when some were rejected (the rest are stored), 2 when the
/// run could not finish (usage, the server unreachable or refusing access,
/// a server error); a rerun resumes it.
pub fn run_import(args: ImportArgs) -> ExitCode {
    run(|rt| {
        let remote = Remote::new(&args.remote)?;
        let summary = rt.block_on(import(
            &remote,
            &args.dir,
            usize::from(args.jobs),
            &mut Progress::stderr(),
        ))?;
        println!(
            "{}: {} files; {}",
            args.dir.display(),
            summary.stored.len()
                + summary.skipped.len()
                + summary.duplicates.len()
                + summary.rejected.len(),
            summary.counts()
        );
        for (path, reason) in &summary.rejected {
            println!("rejected {}: {reason}", path.display());
        }
        Ok(if summary.rejected.is_empty() {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        })
    })
}

/// Exit status of `motiondb export`: 0 when every clip is in the folder,
/// 2 when the export could not finish.
pub fn run_export(args: ExportArgs) -> ExitCode {
    run(|rt| {
        let remote = Remote::new(&args.remote)?;
        let summary = rt.block_on(export(&remote, &args.dir, &mut Progress::stderr()))?;
        println!(
            "{}: written {}, unchanged {}",
            args.dir.display(),
            summary.written.len(),
            summary.unchanged.len()
        );
        Ok(ExitCode::SUCCESS)
    })
}

fn run(f: impl FnOnce(&tokio::runtime::Runtime) -> Result<ExitCode, ClientError>) -> ExitCode {
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("motiondb: cannot start the runtime: {e}");
            return ExitCode::from(2);
        }
    };
    f(&rt).unwrap_or_else(|e| {
        eprintln!("motiondb: {e}");
        ExitCode::from(2)
    })
}
