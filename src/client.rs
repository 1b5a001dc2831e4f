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

use std::collections::HashSet;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use futures_util::StreamExt;
use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::service::extract::CollectionName;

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

/// A clip as the listing shows it (the fields the client needs).
#[derive(Debug, Clone, Deserialize)]
pub struct RemoteClip {
    pub id: String,
    pub name: String,
    pub sha256: String,
    pub bytes: u64,
}

#[derive(Deserialize)]
struct Page {
    clips: Vec<RemoteClip>,
    total: u64,
}

/// The API's error body, as far as the client reports it.
#[derive(Debug, Default, Deserialize)]
struct ErrorBody {
    #[serde(default)]
    code: String,
    #[serde(default)]
    message: String,
    line: Option<u64>,
    column: Option<u64>,
}

#[derive(Deserialize)]
struct ErrorEnvelope {
    error: ErrorBody,
}

/// The server and collection a run talks to.
pub struct Remote {
    http: reqwest::Client,
    base: String,
    collection: String,
    api_key: Option<String>,
}

const PAGE: usize = 1000;

impl Remote {
    pub fn new(args: &RemoteArgs) -> Result<Remote, ClientError> {
        CollectionName::parse(&args.collection).map_err(|e| ClientError::Usage(e.body.message))?;
        let base = args.server.trim_end_matches('/').to_owned();
        if !(base.starts_with("http://") || base.starts_with("https://")) {
            return Err(ClientError::Usage(format!(
                "--server {base:?} is not an http:// or https:// URL"
            )));
        }
        let http = reqwest::Client::builder()
            .user_agent(concat!("motiondb/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|source| ClientError::Transport {
                url: base.clone(),
                source,
            })?;
        Ok(Remote {
            http,
            base,
            collection: args.collection.clone(),
            api_key: args.api_key.clone().filter(|k| !k.is_empty()),
        })
    }

    fn url(&self, rest: &str) -> String {
        format!("{}/collections/{}{rest}", self.base, self.collection)
    }

    fn request(&self, method: reqwest::Method, url: &str) -> reqwest::RequestBuilder {
        let r = self.http.request(method, url);
        match &self.api_key {
            Some(k) => r.bearer_auth(k),
            None => r,
        }
    }

    async fn send(
        &self,
        req: reqwest::RequestBuilder,
        url: &str,
    ) -> Result<reqwest::Response, ClientError> {
        req.send().await.map_err(|source| ClientError::Transport {
            url: url.to_owned(),
            source,
        })
    }

    /// A GET answered 200; any other answer is `ClientError::Server`.
    async fn get_ok(&self, url: &str) -> Result<reqwest::Response, ClientError> {
        let resp = self
            .send(self.request(reqwest::Method::GET, url), url)
            .await?;
        if resp.status().as_u16() == 200 {
            Ok(resp)
        } else {
            Err(server_error(format!("GET {url}"), resp).await)
        }
    }

    /// Every clip of the collection in upload order; none when it does not
    /// exist yet.
    pub async fn list_clips(&self) -> Result<Vec<RemoteClip>, ClientError> {
        let mut out = Vec::new();
        loop {
            let url = self.url(&format!("/clips?limit={PAGE}&offset={}", out.len()));
            let resp = match self.get_ok(&url).await {
                Err(ClientError::Server { code, .. })
                    if code == "collection_not_found" && out.is_empty() =>
                {
                    return Ok(out);
                }
                other => other?,
            };
            let page: Page = resp.json().await.map_err(|source| ClientError::Transport {
                url: url.clone(),
                source,
            })?;
            let n = page.clips.len();
            out.extend(page.clips);
            if n == 0 || out.len() as u64 >= page.total {
                return Ok(out);
            }
        }
    }

    /// Uploads one file as a raw body named `name`.
    async fn upload(&self, name: &str, bytes: Vec<u8>) -> Result<Uploaded, ClientError> {
        let url = self.url("/clips");
        let req = self
            .request(reqwest::Method::POST, &url)
            .query(&[("name", name)])
            .header(reqwest::header::CONTENT_TYPE, "application/octet-stream")
            .body(bytes);
        let resp = self.send(req, &url).await?;
        let status = resp.status().as_u16();
        match status {
            201 => Ok(Uploaded::Created),
            200 => Ok(Uploaded::Existing),
            // A refusal about this file; anything else (no access, a server
            // failure) stops the run, which a rerun resumes.
            400 | 413 | 415 | 422 => {
                let e = error_body(resp).await;
                Ok(Uploaded::Rejected(Reason {
                    status,
                    code: e.code,
                    message: e.message,
                    line: e.line,
                    column: e.column,
                }))
            }
            _ => Err(server_error(format!("POST {url}"), resp).await),
        }
    }

    async fn download(&self, clip: &RemoteClip) -> Result<Vec<u8>, ClientError> {
        let url = self.url(&format!("/clips/{}/bvh", clip.id));
        let resp = self.get_ok(&url).await?;
        let bytes = resp
            .bytes()
            .await
            .map_err(|source| ClientError::Transport {
                url: url.clone(),
                source,
            })?;
        if bytes.len() as u64 != clip.bytes || hex::encode(Sha256::digest(&bytes)) != clip.sha256 {
            return Err(ClientError::Checksum {
                id: clip.id.clone(),
                name: clip.name.clone(),
            });
        }
        Ok(bytes.to_vec())
    }
}

/// An answer the client has no use for, as an error that names the request.
async fn server_error(what: String, resp: reqwest::Response) -> ClientError {
    let status = resp.status().as_u16();
    let body = error_body(resp).await;
    ClientError::Server {
        what,
        status,
        code: body.code,
        message: body.message,
    }
}

async fn error_body(resp: reqwest::Response) -> ErrorBody {
    let status = resp.status();
    let text = resp.text().await.unwrap_or_default();
    match serde_json::from_str::<ErrorEnvelope>(&text) {
        Ok(e) => e.error,
        Err(_) => ErrorBody {
            message: format!("{status} {}", text.trim()),
            ..ErrorBody::default()
        },
    }
}

enum Uploaded {
    Created,
    Existing,
    Rejected(Reason),
}

/// Why the server refused a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Reason {
    pub status: u16,
    pub code: String,
    pub message: String,
    pub line: Option<u64>,
    pub column: Option<u64>,
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}: {}", self.status, self.code, self.message)?;
        // The parser's messages name the place already; others may not.
        match (self.line, self.column) {
            (Some(l), _) if self.message.contains(&format!("line {l}")) => Ok(()),
            (Some(l), Some(c)) => write!(f, " (line {l}, column {c})"),
            (Some(l), None) => write!(f, " (line {l})"),
            _ => Ok(()),
        }
    }
}

/// What became of each file of an import, in folder order.
#[derive(Debug, Default)]
pub struct ImportSummary {
    /// Uploaded and stored as new clips.
    pub stored: Vec<PathBuf>,
    /// Already in the collection before this run: not uploaded.
    pub skipped: Vec<PathBuf>,
    /// The same bytes as a file stored earlier in this run (or stored by
    /// another client meanwhile): the server kept one clip.
    pub duplicates: Vec<PathBuf>,
    pub rejected: Vec<(PathBuf, Reason)>,
}

impl ImportSummary {
    fn counts(&self) -> String {
        format!(
            "stored {}, already there {}, duplicate {}, rejected {}",
            self.stored.len(),
            self.skipped.len(),
            self.duplicates.len(),
            self.rejected.len()
        )
    }
}

/// The `.bvh` files below `dir`, sorted by path. Symbolic links to files
/// are followed, links to folders are not (no cycles).
pub fn bvh_files(dir: &Path) -> Result<Vec<PathBuf>, ClientError> {
    let mut out = Vec::new();
    let mut pending = vec![dir.to_owned()];
    while let Some(d) = pending.pop() {
        for entry in std::fs::read_dir(&d).map_err(io_error(&d))? {
            let entry = entry.map_err(io_error(&d))?;
            let path = entry.path();
            if entry.file_name().to_string_lossy().starts_with('.') {
                continue;
            }
            let kind = entry.file_type().map_err(io_error(&path))?;
            if kind.is_dir() {
                pending.push(path);
            } else if (kind.is_file() || (kind.is_symlink() && path.is_file()))
                && path
                    .extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("bvh"))
            {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

enum FileOutcome {
    Stored,
    Skipped,
    Duplicate,
    Rejected(Reason),
}

/// Uploads every `.bvh` file below `dir` that the collection lacks.
pub async fn import(
    remote: &Remote,
    dir: &Path,
    jobs: usize,
    progress: &mut Progress,
) -> Result<ImportSummary, ClientError> {
    if !dir.is_dir() {
        return Err(ClientError::Usage(format!(
            "{} is not a folder",
            dir.display()
        )));
    }
    let files = bvh_files(dir)?;
    let there: HashSet<String> = remote
        .list_clips()
        .await?
        .into_iter()
        .map(|c| c.sha256)
        .collect();
    let seen = std::sync::Mutex::new(HashSet::<String>::new());
    progress.start("import", files.len());
    let there = &there;
    let seen = &seen;
    // `buffered` keeps folder order in the results while `jobs` files are
    // read and uploaded at once; two equal files in flight together are
    // told apart by the server (the second answers `existing`).
    let mut results = futures_util::stream::iter(files.iter())
        .map(|path| async move {
            let bytes = tokio::fs::read(path).await.map_err(io_error(path))?;
            let sha = hex::encode(Sha256::digest(&bytes));
            if there.contains(&sha) {
                return Ok(FileOutcome::Skipped);
            }
            if !seen.lock().unwrap_or_else(|e| e.into_inner()).insert(sha) {
                return Ok(FileOutcome::Duplicate);
            }
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            Ok(match remote.upload(&name, bytes).await? {
                Uploaded::Created => FileOutcome::Stored,
                Uploaded::Existing => FileOutcome::Duplicate,
                Uploaded::Rejected(r) => FileOutcome::Rejected(r),
            })
        })
        .buffered(jobs.max(1));
    let mut summary = ImportSummary::default();
    let mut paths = files.iter();
    while let Some(result) = results.next().await {
        let path = paths.next().cloned().unwrap_or_default();
        match result? {
            FileOutcome::Stored => summary.stored.push(path),
            FileOutcome::Skipped => summary.skipped.push(path),
            FileOutcome::Duplicate => summary.duplicates.push(path),
            FileOutcome::Rejected(r) => summary.rejected.push((path, r)),
        }
        progress.tick(&summary.counts());
    }
    progress.finish();
    Ok(summary)
}

/// What an export did, in listing order.
#[derive(Debug, Default)]
pub struct ExportSummary {
    pub written: Vec<PathBuf>,
    /// Already in the folder with the clip's exact bytes.
    pub unchanged: Vec<PathBuf>,
}

/// A file name for each clip: its name made safe for any file system
/// (no separators, control or reserved characters, no leading dot, a
/// `.bvh` extension), and unique without regard to case (the clip id is
/// added to the second and later of a name).
pub fn export_names(clips: &[RemoteClip]) -> Vec<String> {
    let mut taken: HashSet<String> = HashSet::new();
    clips
        .iter()
        .map(|c| {
            let safe = safe_file_name(&c.name);
            let stem = safe.get(..safe.len() - 4).unwrap_or("clip");
            let mut name = safe.clone();
            // Ids are unique, so the first suffix nearly always does; a clip
            // literally named like another's suffixed name takes a counter.
            let mut n = 1;
            while taken.contains(&name.to_lowercase()) {
                name = if n == 1 {
                    format!("{stem}-{}.bvh", c.id)
                } else {
                    format!("{stem}-{}-{n}.bvh", c.id)
                };
                n += 1;
            }
            taken.insert(name.to_lowercase());
            name
        })
        .collect()
}

fn safe_file_name(name: &str) -> String {
    let cleaned: String = name
        .chars()
        .map(|c| {
            if c.is_control() || matches!(c, '/' | '\\' | ':' | '*' | '?' | '"' | '<' | '>' | '|') {
                '_'
            } else {
                c
            }
        })
        .collect();
    let trimmed = cleaned.trim_matches(|c: char| c == '.' || c.is_whitespace());
    // Long names keep room for an id suffix within 255 bytes.
    let mut base: String = String::new();
    for c in trimmed.chars() {
        if base.len() + c.len_utf8() > 200 {
            break;
        }
        base.push(c);
    }
    if base.is_empty() {
        base.push_str("clip");
    }
    if base.to_ascii_lowercase().ends_with(".bvh") && base.len() > 4 {
        base
    } else {
        format!("{base}.bvh")
    }
}

/// Writes every clip's original bytes into `dir`, checked against its
/// SHA-256. A file already there with other bytes stops the export before
/// anything is written.
pub async fn export(
    remote: &Remote,
    dir: &Path,
    progress: &mut Progress,
) -> Result<ExportSummary, ClientError> {
    let clips = remote.list_clips().await?;
    if clips.is_empty() {
        // An unknown collection lists as empty; say which it is.
        remote.get_ok(&remote.url("")).await?;
    }
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let names = export_names(&clips);
    let mut todo = Vec::new();
    let mut summary = ExportSummary::default();
    let mut conflicts = Vec::new();
    for (clip, name) in clips.iter().zip(&names) {
        let path = dir.join(name);
        match std::fs::read(&path) {
            Ok(old) if hex::encode(Sha256::digest(&old)) == clip.sha256 => {
                summary.unchanged.push(path)
            }
            Ok(_) => conflicts.push(path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => todo.push((clip, path)),
            Err(e) => return Err(ClientError::Io { path, source: e }),
        }
    }
    if !conflicts.is_empty() {
        return Err(ClientError::Conflicts(conflicts));
    }
    progress.start("export", todo.len());
    for (clip, path) in todo {
        let bytes = remote.download(clip).await?;
        // A partial file never carries the final name.
        let part = path.with_extension("bvh.part");
        std::fs::write(&part, &bytes).map_err(io_error(&part))?;
        std::fs::rename(&part, &path).map_err(io_error(&path))?;
        summary.written.push(path);
        progress.tick(&format!(
            "written {}, unchanged {}",
            summary.written.len(),
            summary.unchanged.len()
        ));
    }
    progress.finish();
    Ok(summary)
}

/// A progress bar on standard error (`indicatif`), drawn when standard
/// error is a terminal and silent otherwise (logs and pipes get the summary
/// only).
pub struct Progress {
    enabled: bool,
    bar: indicatif::ProgressBar,
    /// What the bar shows after the position, read when it is drawn (a
    /// message set apart from the position could be drawn a file behind).
    counts: std::sync::Arc<std::sync::Mutex<String>>,
}

impl Progress {
    pub fn stderr() -> Progress {
        Progress {
            enabled: std::io::stderr().is_terminal(),
            ..Progress::hidden()
        }
    }

    pub fn hidden() -> Progress {
        Progress {
            enabled: false,
            bar: indicatif::ProgressBar::hidden(),
            counts: Default::default(),
        }
    }

    fn start(&mut self, label: &'static str, total: usize) {
        let total = u64::try_from(total).unwrap_or(u64::MAX);
        self.bar = if self.enabled && total > 0 {
            indicatif::ProgressBar::with_draw_target(
                Some(total),
                indicatif::ProgressDrawTarget::stderr(),
            )
        } else {
            indicatif::ProgressBar::hidden()
        };
        let counts = self.counts.clone();
        let style = indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} {counts} ({elapsed}, {rate}, {eta} left)",
        )
        .map(|style| {
            style
                .progress_chars("=> ")
                .with_key(
                    "counts",
                    move |_: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = w.write_str(&counts.lock().unwrap_or_else(|e| e.into_inner()));
                    },
                )
                .with_key(
                    "rate",
                    |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.0} files/s", s.per_sec());
                    },
                )
        });
        if let Ok(style) = style {
            self.bar.set_style(style);
        }
        self.bar.set_prefix(label);
    }

    fn tick(&mut self, counts: &str) {
        counts.clone_into(&mut self.counts.lock().unwrap_or_else(|e| e.into_inner()));
        self.bar.inc(1);
    }

    fn finish(&mut self) {
        self.bar.finish();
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

#[cfg(test)]
mod tests {
    use super::*;

    fn clip(id: &str, name: &str) -> RemoteClip {
        RemoteClip {
            id: id.into(),
            name: name.into(),
            sha256: String::new(),
            bytes: 0,
        }
    }

    #[test]
    fn export_names_are_safe_and_unique_regardless_of_case() {
        let clips = [
            clip("0000000000000001", "walk.bvh"),
            clip("0000000000000002", "WALK.BVH"),
            clip("0000000000000003", "../etc/passwd"),
            clip("0000000000000004", "run"),
            clip("0000000000000005", "..."),
            clip("0000000000000006", "a\u{7}b:c.bvh"),
            clip("0000000000000007", ".bvh"),
        ];
        let names = export_names(&clips);
        assert_eq!(
            names,
            [
                "walk.bvh",
                "WALK-0000000000000002.bvh",
                "_etc_passwd.bvh",
                "run.bvh",
                "clip.bvh",
                "a_b_c.bvh",
                "bvh.bvh",
            ]
        );
    }

    #[test]
    fn long_names_are_cut_on_a_character_boundary() {
        let long = "é".repeat(300);
        let name = &export_names(&[clip("0000000000000001", &long)])[0];
        assert!(name.len() <= 255 && name.ends_with(".bvh"), "{name}");
        assert!(name.starts_with('é'));
    }
}
