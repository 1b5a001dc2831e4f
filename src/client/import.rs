//! Import: a folder's `.bvh` files, uploaded when the collection lacks
//! their SHA-256 (that check is what lets a rerun resume without local state).

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use futures_util::StreamExt;

use super::progress::Progress;
use super::remote::{Reason, Remote, Uploaded};
use super::{ClientError, io_error};
use crate::domain::Digest;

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
    pub(super) fn counts(&self) -> String {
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
    let there: HashSet<Digest> = remote
        .list_clips()
        .await?
        .into_iter()
        .map(|c| c.sha256)
        .collect();
    let seen = std::sync::Mutex::new(HashSet::<Digest>::new());
    progress.start("import", files.len());
    let there = &there;
    let seen = &seen;
    // `buffered` keeps folder order in the results while `jobs` files are
    // read and uploaded at once; two equal files in flight together are
    // told apart by the server (the second answers `existing`).
    let mut results = futures_util::stream::iter(files.iter())
        .map(|path| async move {
            let bytes = tokio::fs::read(path).await.map_err(io_error(path))?;
            let sha = Digest::of(&bytes);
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
